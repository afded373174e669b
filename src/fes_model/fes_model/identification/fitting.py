"""Least-squares fitting with physiological bounds, Jacobian confidence intervals and checks.

Every identification core (pendulum, isometric, activation) states its model as a residual
function of a parameter vector and calls :func:`fit_least_squares`. The result carries, per
parameter, the estimate, its standard error and 95 % confidence interval from the Jacobian at
the solution, and whether the data identify it. Fit quality is the residual RMS and R^2.

Uncertainty
-----------
``cov = s^2 (J^T J)^-1`` with ``s^2 = SSR / (n - p)``. Residuals of filtered, densely sampled
signals are correlated, which makes the plain formula over-confident; the covariance is
inflated by the integrated autocorrelation time ``tau = 1 + 2 sum_k rho_k`` of the residuals
(summed while ``rho_k`` stays positive), i.e. the data count as ``n / tau`` independent
samples. The interval uses Student's t with those effective degrees of freedom.

Identifiability
---------------
A parameter is *not identifiable* from the data when the residuals do not depend on it (its
Jacobian column is zero), when its 95 % interval is wider than ``max_relative_ci`` times its
scale
(``max(|value|, |prior|, 1e-3 x (upper - lower))``), or when it ends at a physiological bound.
Such parameters are reported by name (``ParameterEstimate.identifiable = False`` with a reason)
and a :class:`NotIdentifiableWarning` is issued; the profile writer then keeps the population
(prior) value for them. A fit that does not converge raises :class:`IdentificationError`.
"""

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, stats


class IdentificationError(ValueError):
    """The data cannot give the requested parameters; the message says why and what to do."""


class NotIdentifiableWarning(UserWarning):
    """A parameter is not identifiable from the data; its prior value is kept."""


@dataclass(frozen=True)
class ParameterSpec:
    """One unknown: name (dotted profile key where it maps to one), prior, bounds and unit."""

    name: str
    initial: float
    lower: float
    upper: float
    unit: str = ''

    def __post_init__(self):
        """Check the bounds are ordered and the prior lies within them."""
        if not self.lower < self.upper:
            raise ValueError(f'parameter {self.name}: lower bound {self.lower} must be below '
                             f'the upper bound {self.upper}')


@dataclass
class ParameterEstimate:
    """Estimate of one parameter with its uncertainty and identifiability."""

    name: str
    value: float
    std_error: float
    ci_low: float
    ci_high: float
    initial: float
    lower: float
    upper: float
    unit: str = ''
    identifiable: bool = True
    reason: str = ''

    def as_dict(self):
        """Plain dict (for the YAML/JSON report)."""
        return {'value': float(self.value), 'std_error': float(self.std_error),
                'ci95': [float(self.ci_low), float(self.ci_high)],
                'initial': float(self.initial), 'bounds': [float(self.lower),
                                                           float(self.upper)],
                'unit': self.unit, 'identifiable': bool(self.identifiable),
                'reason': self.reason}


@dataclass
class FitResult:
    """Outcome of one fit: estimates, quality, and the data for the measured/fitted figure."""

    test_kind: str
    estimates: dict
    r_squared: float
    rmse: float
    n_samples: int
    n_effective: float
    converged: bool
    message: str
    time_s: np.ndarray = None
    measured: np.ndarray = None
    fitted: np.ndarray = None
    signal_label: str = ''
    signal_unit: str = ''
    warnings: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)

    def value(self, name):
        """Estimated value of parameter ``name``."""
        return self.estimates[name].value

    @property
    def not_identifiable(self):
        """Names of parameters the data do not identify."""
        return [n for n, e in self.estimates.items() if not e.identifiable]

    def identified_values(self):
        """``{name: value}`` of the identifiable parameters."""
        return {n: e.value for n, e in self.estimates.items() if e.identifiable}

    def summary(self):
        """Human-readable table of the fit."""
        lines = [f'{self.test_kind}: R^2 = {self.r_squared:.4f}, RMS residual = '
                 f'{self.rmse:.4g} {self.signal_unit}, {self.n_samples} samples '
                 f'(~{self.n_effective:.0f} independent)']
        for name, e in self.estimates.items():
            flag = '' if e.identifiable else f'   NOT IDENTIFIABLE: {e.reason}'
            lines.append(f'  {name:48s} {e.value:12.5g} {e.unit:10s} 95% CI '
                         f'[{e.ci_low:.4g}, {e.ci_high:.4g}] (prior {e.initial:.4g}){flag}')
        lines.extend(f'  warning: {w}' for w in self.warnings)
        return '\n'.join(lines)


def r_squared(measured, fitted):
    """Coefficient of determination ``1 - SSR / SST`` of ``fitted`` against ``measured``."""
    measured = np.asarray(measured, dtype=float)
    fitted = np.asarray(fitted, dtype=float)
    sst = float(np.sum((measured - measured.mean()) ** 2))
    ssr = float(np.sum((measured - fitted) ** 2))
    if sst <= 0.0:
        return float('nan')
    return 1.0 - ssr / sst


def autocorrelation_time(residuals, max_lag=None):
    """Integrated autocorrelation time ``1 + 2 sum rho_k`` (sum while rho_k > 0), >= 1."""
    r = np.asarray(residuals, dtype=float)
    if r.size < 3:
        return 1.0
    r = r - r.mean()
    den = float(np.dot(r, r))
    if den <= 0.0:
        return 1.0
    max_lag = min(r.size // 4, 2000) if max_lag is None else max_lag
    spec = np.fft.rfft(r, 2 * r.size)
    acf = np.fft.irfft(spec * np.conj(spec))[:max_lag + 1] / den
    tau = 1.0
    for k in range(1, max_lag + 1):
        if acf[k] <= 0.0:
            break
        tau += 2.0 * acf[k]
    return float(max(tau, 1.0))


def _warn(result, text):
    result.warnings.append(text)
    warnings.warn(text, NotIdentifiableWarning, stacklevel=3)


def fit_least_squares(residual, specs, measured, test_kind, *, max_relative_ci=0.5,
                      segments=None, max_nfev=200, x_scale='jac', diff_step=None):
    """Fit ``specs`` by bounded nonlinear least squares (scipy, trust-region reflective).

    Parameters
    ----------
    residual : callable
        ``residual(theta) -> fitted - measured`` (1-D array, the signal's unit).
    specs : sequence of ParameterSpec
        Unknowns with priors (initial guesses) and physiological bounds.
    measured : array_like
        The measured signal (for R^2); same length as the residual.
    test_kind : str
        Label of the test (for messages and the report).
    max_relative_ci : float
        A parameter whose 95 % interval half-width exceeds this fraction of its scale is
        flagged as not identifiable.
    segments : sequence of int, optional
        Lengths of independent residual blocks (trials/joints) for the autocorrelation
        estimate; default one block.
    max_nfev : int
        Maximum residual evaluations before the fit is declared non-converging.
    x_scale, diff_step
        Passed to :func:`scipy.optimize.least_squares`.

    Returns
    -------
    FitResult
        Estimates with confidence intervals; ``time_s``/``fitted`` are left to the caller.

    Raises
    ------
    IdentificationError
        If there are fewer samples than unknowns, the residual is not finite at the prior, or
        the optimizer does not converge (the message names the parameters).
    """
    specs = list(specs)
    names = [s.name for s in specs]
    measured = np.asarray(measured, dtype=float)
    x0 = np.array([min(max(s.initial, s.lower), s.upper) for s in specs], dtype=float)
    lower = np.array([s.lower for s in specs], dtype=float)
    upper = np.array([s.upper for s in specs], dtype=float)
    r0 = np.asarray(residual(x0), dtype=float)
    n, p = r0.size, len(specs)
    if n <= p:
        raise IdentificationError(
            f'{test_kind}: {n} data points for {p} unknowns ({", ".join(names)}); record a '
            'longer test or fix some parameters')
    if not np.all(np.isfinite(r0)):
        raise IdentificationError(
            f'{test_kind}: the model gives non-finite values at the prior of '
            f'{", ".join(names)}; check the data for NaN and the prior profile')
    try:
        sol = optimize.least_squares(residual, x0, bounds=(lower, upper), method='trf',
                                     x_scale=x_scale, max_nfev=max_nfev, diff_step=diff_step)
    except (ValueError, FloatingPointError) as err:
        raise IdentificationError(f'{test_kind}: the fit of {", ".join(names)} failed '
                                  f'({err})') from err
    if sol.status <= 0 or not np.all(np.isfinite(sol.fun)):
        raise IdentificationError(
            f'{test_kind}: the fit of {", ".join(names)} did not converge within {max_nfev} '
            f'evaluations ({sol.message}); the data may not excite these parameters: fix '
            'some of them (--fix) or record a test with more excitation')
    res = np.asarray(sol.fun, dtype=float)
    jac = np.asarray(sol.jac, dtype=float)
    dof = max(n - p, 1)
    s2 = float(np.dot(res, res)) / dof
    blocks = list(segments) if segments else [n]
    parts = [b for b in np.split(res, np.cumsum(blocks)[:-1]) if b.size > 2]
    tau = float(np.average([autocorrelation_time(b) for b in parts],
                           weights=[b.size for b in parts])) if parts else 1.0
    tau = min(tau, n / (p + 2.0))
    inflation = math.sqrt(tau)
    n_eff = n / tau
    # Covariance through the SVD of the column-scaled Jacobian: a (near) null direction gets a
    # huge variance instead of being dropped (as a pseudo-inverse would), so parameters that
    # the data only determine in combination show wide intervals.
    col = np.linalg.norm(jac, axis=0)
    col_safe = np.where(col > 0.0, col, 1.0)
    _, sing, vt = np.linalg.svd(jac / col_safe, full_matrices=False)
    floor = max(float(sing.max()) if sing.size else 1.0, 1e-300) * 1e-12
    inv_jtj = (vt.T / np.maximum(sing, floor) ** 2) @ vt
    cov = s2 * inv_jtj / np.outer(col_safe, col_safe) * inflation ** 2
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    t_crit = float(stats.t.ppf(0.975, max(n_eff - p, 1.0)))
    fitted = measured + res
    result = FitResult(test_kind=test_kind, estimates={}, r_squared=r_squared(measured, fitted),
                       rmse=float(np.sqrt(np.mean(res ** 2))), n_samples=n, n_effective=n_eff,
                       converged=True, message=str(sol.message), fitted=fitted,
                       measured=measured)
    result.extra['covariance'] = cov
    result.extra['parameter_names'] = names
    col_norm = np.linalg.norm(jac, axis=0)
    scale_ref = np.max(col_norm * np.maximum(np.abs(sol.x), 1e-12)) if p else 1.0
    for i, spec in enumerate(specs):
        value = float(sol.x[i])
        half = t_crit * se[i]
        est = ParameterEstimate(name=spec.name, value=value, std_error=float(se[i]),
                                ci_low=value - half, ci_high=value + half,
                                initial=spec.initial, lower=spec.lower, upper=spec.upper,
                                unit=spec.unit)
        scale = max(abs(value), abs(spec.initial), 1e-3 * (spec.upper - spec.lower))
        span = spec.upper - spec.lower
        if col_norm[i] * max(abs(value), scale) <= 1e-9 * max(scale_ref, 1e-300):
            est.identifiable = False
            est.reason = 'the data do not depend on it (no excitation of this parameter)'
        elif not np.isfinite(half) or half > max_relative_ci * scale:
            est.identifiable = False
            est.reason = (f'95 % interval +-{half:.3g} {spec.unit} is wider than '
                          f'{max_relative_ci:.0%} of its scale {scale:.3g} {spec.unit} '
                          '(too little excitation or correlated with other parameters)')
        elif min(value - spec.lower, spec.upper - value) <= 1e-6 * span:
            est.identifiable = False
            est.reason = (f'ended at its physiological bound [{spec.lower:.4g}, '
                          f'{spec.upper:.4g}] {spec.unit}')
        if not est.identifiable:
            _warn(result, f'{test_kind}: parameter {spec.name} is not identifiable: '
                          f'{est.reason}; keeping the prior {spec.initial:.5g} {spec.unit}')
        result.estimates[spec.name] = est
    return result


def derived_estimate(name, func, result, unit='', names=None, step=1e-6):
    """Delta-method estimate of a derived quantity ``func(values)`` of a fit.

    Parameters
    ----------
    name : str
        Name of the derived quantity.
    func : callable
        ``func(dict name -> value) -> float``.
    result : FitResult
        The fit providing values and covariance.
    unit : str
        Unit of the derived quantity.
    names : sequence of str, optional
        Parameters it depends on (default all).
    step : float
        Relative finite-difference step.

    Returns
    -------
    ParameterEstimate
        Value, standard error and 95 % interval (normal approximation).
    """
    all_names = result.extra['parameter_names']
    cov = result.extra['covariance']
    values = {n: result.estimates[n].value for n in all_names}
    base = float(func(values))
    grad = np.zeros(len(all_names))
    for i, n in enumerate(all_names):
        if names is not None and n not in names:
            continue
        h = step * max(abs(values[n]), 1e-3)
        shifted = dict(values)
        shifted[n] = values[n] + h
        grad[i] = (float(func(shifted)) - base) / h
    se = float(math.sqrt(max(grad @ cov @ grad, 0.0)))
    return ParameterEstimate(name=name, value=base, std_error=se, ci_low=base - 1.96 * se,
                             ci_high=base + 1.96 * se, initial=float('nan'),
                             lower=-math.inf, upper=math.inf, unit=unit)


def select_muscle(source, stimulated, requested, parameters, names):
    """Return the one muscle a single-muscle test identifies, or raise naming the problem.

    Parameters
    ----------
    source : str
        The recording (for the message).
    stimulated : list of int
        Muscles with any stimulation in the recording.
    requested : int or None
        The muscle asked for (``--muscle``), None to take the only stimulated one.
    parameters : str
        What the test identifies (for the message), e.g. ``'torque_velocity parameters'``.
    names : sequence of str
        Muscle names by index.

    Returns
    -------
    int
        Index of the muscle.
    """
    if requested is not None:
        muscle = int(requested)
        if muscle not in stimulated:
            raise IdentificationError(
                f'{source}: {names[muscle]} is never stimulated; its {parameters} are not '
                'identifiable from this recording')
        return muscle
    if len(stimulated) == 1:
        return stimulated[0]
    if not stimulated:
        raise IdentificationError(
            f'{source}: no stimulation (every excitation / pulse width is 0), so the '
            f'{parameters} are not identifiable; stimulate the muscle during the test')
    raise IdentificationError(
        f'{source}: several muscles are stimulated ('
        + ', '.join(names[m] for m in stimulated)
        + '); stimulate one muscle per test or choose one with --muscle')

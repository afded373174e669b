"""Stimulation ramps and steps: activation dynamics (eq. 4) and the recruitment curve.

The test: the joint is clamped; one muscle gets pulse-width (or current) steps and ramps, the
joint torque is measured. Model of the torque at the clamped angle::

    q(t)   = pulse_width x current of the delivered command (ZOH), nC
    u(t)   = clip((q - q_threshold) / (q_saturation - q_threshold), 0, 1)    (recruitment)
    a(t)   = critically damped 2nd-order low pass of u(t - delay), pole 2 pi pole_hz (eq. 4)
    tau(t) = baseline + sign x gain x a(t)

``gain`` (N m, the torque at full activation at this angle, = max_torque f(phi)) and
``baseline`` (gravity and passive moment at the clamped angle) are fitted with the profile
parameters ``activation.pole_hz``, ``activation.delay_s``, ``recruitment.threshold_us`` and
``recruitment.saturation_us`` (pulse-width modulation, current fixed) or
``recruitment.threshold_ma`` / ``saturation_ma`` (current modulation). The filter is evaluated
exactly for the held input on a 1 ms grid (scipy ``lfilter`` of the ZOH discretisation) and
the delay by interpolation, so the residual is smooth in every parameter.

Identifiability checks beyond the Jacobian: the threshold needs pulses below and above it, the
saturation needs pulses beyond it (a ramp past saturation); otherwise the parameter is
reported not identifiable with the way out.
"""

from dataclasses import dataclass

import numpy as np
from scipy import signal

from fes_model.conventions import MUSCLE_JOINT, MUSCLE_NAMES, MUSCLE_SIGN, NUM_MUSCLES
from fes_model.identification.fitting import (IdentificationError, ParameterSpec,
                                              fit_least_squares, _warn, select_muscle)
from fes_model.identification.recording import hold_values
from fes_model.identification.signals import check_sampling

GRID_DT_S = 0.001


@dataclass
class ActivationSettings:
    """Settings of the activation/recruitment identification.

    Attributes
    ----------
    muscle : int or None
        Muscle index to identify; None = the single stimulated muscle.
    fix_gain_nm : float or None
        Use this torque at full activation instead of fitting it (e.g. from an isometric
        test); None = fit it.
    max_relative_ci : float
        Identifiability threshold.
    """

    muscle: int = None
    fix_gain_nm: float = None
    max_relative_ci: float = 0.5


def _filter_coefficients(pole_hz, dt):
    om = 2.0 * np.pi * pole_hz
    num, den, _ = signal.cont2discrete(([om * om], [1.0, 2.0 * om, om * om]), dt, method='zoh')
    return np.asarray(num).reshape(-1), np.asarray(den).reshape(-1)


def activation_response(grid_t, q_grid, sample_t, pole_hz, delay_s, q_th, q_sat):
    """Activation at ``sample_t`` for charges ``q_grid`` held on the uniform grid ``grid_t``."""
    width = max(q_sat - q_th, 1e-9)
    u = np.clip((q_grid - q_th) / width, 0.0, 1.0)
    u[q_grid <= 0.0] = 0.0
    b, a = _filter_coefficients(pole_hz, grid_t[1] - grid_t[0])
    y = signal.lfilter(b, a, u)
    return np.interp(sample_t - delay_s, grid_t, y, left=0.0)


def identify_activation(recording, prior, settings=None):
    """Identify pole frequency, delay, recruitment threshold and saturation of one muscle.

    Parameters
    ----------
    recording : Recording
        Clamped-joint test with ``stimulation`` and the measured joint torque.
    prior : SubjectProfile
        Initial guesses and bounds' context.
    settings : ActivationSettings, optional
        Muscle selection and thresholds.

    Returns
    -------
    FitResult
        Estimates keyed by dotted profile names plus ``<muscle>.gain_nm`` and
        ``<muscle>.baseline_nm`` (nuisance parameters, not written to the profile).

    Raises
    ------
    IdentificationError
        Missing stimulation or torque, no or several stimulated muscles, or no convergence.
    """
    settings = settings or ActivationSettings()
    rec = recording
    check_sampling(rec.time_s, rec.source)
    stim = rec.stimulation
    if stim is None or stim.time_s.size == 0:
        raise IdentificationError(
            f'{rec.source}: no delivered stimulation (/fes/stimulation/delivered) in the '
            'recording: activation.pole_hz, activation.delay_s and the recruitment curve are '
            'not identifiable; record the bridge output')
    q = stim.charge_nc()
    stimulated = [m for m in range(NUM_MUSCLES) if np.any(q[:, m] > 0.0)]
    muscle = select_muscle(rec.source, stimulated, settings.muscle,
                           'activation.pole_hz, activation.delay_s and recruitment.* parameters',
                           MUSCLE_NAMES)
    name = MUSCLE_NAMES[muscle]
    joint = MUSCLE_JOINT[muscle]
    torque = rec.joint_torque('hip' if joint == 0 else 'knee')
    if torque is None:
        raise IdentificationError(f'{rec.source}: no measured {("hip", "knee")[joint]} torque; '
                                  'the test needs the dynamometer torque in LegState')
    on = q[:, muscle] > 0.0
    pw_on = stim.pulse_width_us[on, muscle]
    cur_on = stim.current_ma[on, muscle]
    if np.ptp(cur_on) <= 1e-6 * max(np.max(cur_on), 1.0):
        modulation, fixed, unit = 'pulse_width', float(np.median(cur_on)), 'us'
    elif np.ptp(pw_on) <= 1e-6 * max(np.max(pw_on), 1.0):
        modulation, fixed, unit = 'current', float(np.median(pw_on)), 'mA'
    else:
        raise IdentificationError(
            f'{rec.source}: both pulse width and current vary while {name} is stimulated; '
            'keep one fixed so the recruitment curve has one modulated variable')
    cal = prior.muscles[muscle].recruitment
    mus = prior.muscles[muscle]
    t0 = rec.time_s[0]
    ts = rec.time_s - t0
    grid = np.arange(0.0, ts[-1] + GRID_DT_S, GRID_DT_S)
    q_grid = hold_values(grid, stim.time_s - t0, q[:, muscle])
    levels = q[on, muscle] / fixed
    if modulation == 'pulse_width':
        th0, sat0 = cal.threshold_us, cal.saturation_us
        lim = (0.0, 500.0)
        keys = ('threshold_us', 'saturation_us')
    else:
        th0, sat0 = cal.threshold_ma, cal.saturation_ma
        lim = (0.0, 130.0)
        keys = ('threshold_ma', 'saturation_ma')
    sign = MUSCLE_SIGN[muscle]
    rest = ts < max(stim.time_s[np.argmax(on)] - t0, ts[1])
    baseline0 = float(np.mean(torque[rest])) if np.any(rest) else float(torque[0])
    gain0 = max(float(np.max(sign * (torque - baseline0))), 1.0)
    base = f'muscles.{name}'
    specs = [ParameterSpec(f'{base}.activation.pole_hz', mus.pole_hz, 0.2, 10.0, 'Hz'),
             ParameterSpec(f'{base}.activation.delay_s', mus.delay_s, 0.0, 0.2, 's'),
             ParameterSpec(f'{base}.recruitment.{keys[0]}', min(th0, levels.max() * 0.9),
                           lim[0], lim[1], unit),
             ParameterSpec(f'{base}.recruitment.{keys[1]}', sat0, lim[0] + 1.0, lim[1], unit),
             ParameterSpec(f'{name}.baseline_nm', baseline0, baseline0 - 500.0,
                           baseline0 + 500.0, 'N m')]
    if settings.fix_gain_nm is None:
        specs.append(ParameterSpec(f'{name}.gain_nm', gain0, 0.0, 1000.0, 'N m'))

    def predict(theta):
        pole, delay, th, sat, baseline = theta[:5]
        gain = theta[5] if settings.fix_gain_nm is None else settings.fix_gain_nm
        act = activation_response(grid, q_grid, ts, pole, delay, th * fixed,
                                  max(sat, th + 1e-6) * fixed)
        return baseline + sign * gain * act

    result = fit_least_squares(lambda th: predict(th) - torque, specs, torque, 'activation',
                               max_relative_ci=settings.max_relative_ci,
                               diff_step=1e-4)
    result.time_s = ts
    result.measured = np.asarray(torque, dtype=float)
    result.fitted = predict(np.array([result.estimates[s.name].value for s in specs]))
    result.signal_label = f'{("hip", "knee")[joint]} torque ({name} stimulated)'
    result.signal_unit = 'N m'
    result.extra.update({'muscle': muscle, 'modulation': modulation,
                         'fixed_current_ma' if modulation == 'pulse_width'
                         else 'fixed_pulse_width_us': fixed})
    th_est = result.estimates[f'{base}.recruitment.{keys[0]}']
    sat_est = result.estimates[f'{base}.recruitment.{keys[1]}']
    if th_est.identifiable and not np.any((levels > 0.0) & (levels < th_est.value)):
        th_est.identifiable = False
        th_est.reason = (f'no pulse below the fitted threshold {th_est.value:.4g} {unit}; '
                         'start the ramp from a smaller value')
        _warn(result, f'activation: parameter {th_est.name} is not identifiable: '
                      f'{th_est.reason}; keeping the prior {th_est.initial:.5g} {unit}')
    if sat_est.identifiable and not np.any(levels > sat_est.value):
        sat_est.identifiable = False
        sat_est.reason = (f'no pulse above the fitted saturation {sat_est.value:.4g} {unit}; '
                          'ramp beyond saturation (the torque must plateau)')
        _warn(result, f'activation: parameter {sat_est.name} is not identifiable: '
                      f'{sat_est.reason}; keeping the prior {sat_est.initial:.5g} {unit}')
    return result

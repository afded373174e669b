"""Isometric tests: maximum torque and torque-angle shape (eq. 5) of each equivalent muscle.

The test: the joint is clamped by a dynamometer at several angles; at each angle the muscle
rests (baseline), then a contraction is held (stimulation, ideally supramaximal so the
excitation is 1, or a maximal voluntary contraction with ``assume_full_excitation``). The
active torque of a plateau is its mean torque minus the mean torque of the rest just before it
at the same angle (this removes gravity and passive moments). The plateau value uses the last
``settle_fraction`` of the hold, when the activation has settled.

Model: ``active_joint_torque = sum_m sign_m u_m max(p0 + p1 phi + p2 phi^2, 0)`` over the
muscles of the joint (sign +1 flexor, -1 extensor), ``p = max_torque_nm x (a0, a1, a2)``; the
curve is normalised to a peak of 1 (the paper's ``F_max = a0 - a1^2 / (4 a2)`` at
``phi_max = -a1 / (2 a2)``), so ``max_torque_nm`` is the peak isometric torque. With fewer than
three distinct angles only ``max_torque_nm`` is fitted (the prior shape kept, with a warning).
"""

from dataclasses import dataclass

import numpy as np

from fes_model.conventions import MUSCLE_JOINT, MUSCLE_NAMES, MUSCLE_SIGN, NUM_MUSCLES
from fes_model.identification.fitting import (IdentificationError, ParameterEstimate,
                                              ParameterSpec, derived_estimate,
                                              fit_least_squares, _warn)
from fes_model.identification.recording import hold_values
from fes_model.identification.signals import check_sampling
from fes_model.recruitment import excitation_from_stimulation

JOINT_NAMES = ('hip', 'knee')


@dataclass
class IsometricSettings:
    """Settings of the isometric identification.

    Attributes
    ----------
    min_hold_s : float
        Shortest contraction or rest accepted as a plateau, s.
    settle_fraction : float
        Final fraction of each plateau that is averaged.
    angle_tolerance_rad : float
        Rest and contraction count as the same angle within this, rad.
    min_angle_spacing_rad : float
        Angles closer than this count as one angle for the shape fit, rad.
    assume_full_excitation : bool
        Voluntary test: excitation 1 wherever the muscle is marked active.
    max_relative_ci : float
        Identifiability threshold.
    """

    min_hold_s: float = 0.8
    settle_fraction: float = 0.5
    angle_tolerance_rad: float = 0.05
    min_angle_spacing_rad: float = 0.1
    assume_full_excitation: bool = False
    max_relative_ci: float = 0.5


def excitation_of(recording, prior):
    """Excitation per sample and muscle, (n, 4): from the excitation topic or the stimulation.

    The delivered stimulation is converted with the prior profile's recruitment calibration.

    Raises
    ------
    IdentificationError
        If the recording has neither.
    """
    if recording.excitation is not None:
        return np.clip(np.nan_to_num(recording.excitation), 0.0, 1.0)
    stim = recording.stimulation
    if stim is None or stim.time_s.size == 0:
        raise IdentificationError(
            f'{recording.source}: no stimulation (/fes/stimulation/delivered) and no excitation '
            '(/fes/excitation) recorded, so the muscle activity is unknown; record one of them')
    u_cmd = np.array([excitation_from_stimulation(stim.pulse_width_us[i], stim.current_ma[i],
                                                  stim.frequency_hz[i], prior)
                      for i in range(stim.time_s.size)])
    return hold_values(recording.time_s, stim.time_s, u_cmd)


def _segments(u):
    change = np.any(np.abs(np.diff(u, axis=0)) > 1e-9, axis=1)
    edges = np.concatenate([[0], np.nonzero(change)[0] + 1, [u.shape[0]]])
    return list(zip(edges[:-1], edges[1:]))


def plateaus(recording, u, settings):
    """Active-torque plateaus: list of dicts (time, joint angles, excitation, active torques)."""
    t = recording.time_s
    segs = _segments(u)
    out = []
    last_rest = None
    for start, stop in segs:
        if t[stop - 1] - t[start] < settings.min_hold_s:
            continue
        k0 = start + int((stop - start) * (1.0 - settings.settle_fraction))
        window = slice(k0, stop)
        level = u[start]
        mean = {'hip_angle': float(np.mean(recording.hip_angle[window])),
                'knee_angle': float(np.mean(recording.knee_angle[window])),
                'hip_torque': float(np.mean(recording.hip_torque[window])),
                'knee_torque': float(np.mean(recording.knee_torque[window]))}
        if np.all(level <= 0.0):
            last_rest = mean
            continue
        if last_rest is None or max(abs(last_rest['hip_angle'] - mean['hip_angle']),
                                    abs(last_rest['knee_angle'] - mean['knee_angle'])) \
                > settings.angle_tolerance_rad:
            raise IdentificationError(
                f'{recording.source}: the contraction at t = {t[start]:.2f} s has no rest '
                'segment before it at the same joint angles, so its baseline (gravity and '
                f'passive moment) is unknown; record >= {settings.min_hold_s} s of rest before '
                'each contraction')
        out.append({'time_s': float(t[start]), 'hip_angle': mean['hip_angle'],
                    'knee_angle': mean['knee_angle'], 'excitation': level.copy(),
                    'active': (mean['hip_torque'] - last_rest['hip_torque'],
                               mean['knee_torque'] - last_rest['knee_torque'])})
    return out


def _distinct(values, spacing):
    values = np.sort(np.asarray(values, dtype=float))
    count, last = 0, -np.inf
    for v in values:
        if v - last >= spacing:
            count += 1
            last = v
    return count


def identify_isometric(recordings, prior, settings=None):
    """Identify max torque and torque-angle coefficients of the stimulated muscles.

    Parameters
    ----------
    recordings : Recording or sequence of Recording
        Isometric trials with measured torques and stimulation (or excitation).
    prior : SubjectProfile
        Population profile: initial guesses, recruitment calibration, prior shapes.
    settings : IsometricSettings, optional
        Plateau detection and thresholds.

    Returns
    -------
    FitResult
        Estimates keyed ``muscles.<name>.max_torque_nm`` and
        ``muscles.<name>.torque_angle.<a0|a1_per_rad|a2_per_rad2>``; the raw polynomial
        coefficients ``<name>.p0_nm`` etc. are in ``extra['polynomial']``.

    Raises
    ------
    IdentificationError
        Missing torque or stimulation, no contraction, or a non-converging fit.
    """
    settings = settings or IsometricSettings()
    if not isinstance(recordings, (list, tuple)):
        recordings = [recordings]
    points = []
    for rec in recordings:
        check_sampling(rec.time_s, rec.source)
        if rec.hip_torque is None or rec.knee_torque is None:
            raise IdentificationError(
                f'{rec.source}: no measured joint torque; the isometric test needs the '
                'dynamometer torque in LegState.hip_net_torque_nm / knee_net_torque_nm')
        u = excitation_of(rec, prior)
        if settings.assume_full_excitation:
            u = (u > 0.0).astype(float)
        points.extend(plateaus(rec, u, settings))
    if not points:
        raise IdentificationError(
            f'{recordings[0].source}: no held contraction found (stimulation held >= '
            f'{settings.min_hold_s} s after a rest): muscles.*.max_torque_nm and '
            'muscles.*.torque_angle are not identifiable from this recording')
    exc = np.array([p['excitation'] for p in points])
    angles = np.array([[p['hip_angle'], p['knee_angle']] for p in points])
    active = np.array([p['active'] for p in points])
    stimulated = [m for m in range(NUM_MUSCLES) if np.any(exc[:, m] > 0.0)]
    specs, shape_free = [], {}
    for m in stimulated:
        name = MUSCLE_NAMES[m]
        mus = prior.muscles[m]
        n_angles = _distinct(angles[exc[:, m] > 0.0, MUSCLE_JOINT[m]],
                             settings.min_angle_spacing_rad)
        shape_free[m] = n_angles >= 3
        f0 = mus.max_torque_nm
        if shape_free[m]:
            specs += [ParameterSpec(f'{name}.p0_nm', f0 * mus.a0, -5000.0, 5000.0, 'N m'),
                      ParameterSpec(f'{name}.p1_nm_per_rad', f0 * mus.a1_per_rad, -5000.0,
                                    5000.0, 'N m/rad'),
                      ParameterSpec(f'{name}.p2_nm_per_rad2', f0 * mus.a2_per_rad2, -5000.0,
                                    0.0, 'N m/rad^2')]
        else:
            specs.append(ParameterSpec(f'muscles.{name}.max_torque_nm', f0, 0.0, 1000.0, 'N m'))
    joints = sorted({MUSCLE_JOINT[m] for m in stimulated})

    def curves(theta):
        values = dict(zip([s.name for s in specs], theta))
        pred = np.zeros((len(points), 2))
        for m in stimulated:
            name, mus = MUSCLE_NAMES[m], prior.muscles[m]
            phi = angles[:, MUSCLE_JOINT[m]]
            if shape_free[m]:
                f = (values[f'{name}.p0_nm'] + values[f'{name}.p1_nm_per_rad'] * phi
                     + values[f'{name}.p2_nm_per_rad2'] * phi ** 2)
            else:
                peak = _peak(mus.a0, mus.a1_per_rad, mus.a2_per_rad2)
                f = values[f'muscles.{name}.max_torque_nm'] / peak * (
                    mus.a0 + mus.a1_per_rad * phi + mus.a2_per_rad2 * phi ** 2)
            pred[:, MUSCLE_JOINT[m]] += MUSCLE_SIGN[m] * exc[:, m] * np.maximum(f, 0.0)
        return pred[:, joints].T.reshape(-1)

    measured = active[:, joints].T.reshape(-1)
    result = fit_least_squares(lambda th: curves(th) - measured, specs, measured, 'isometric',
                               max_relative_ci=settings.max_relative_ci)
    result.signal_label = 'active joint torque of the plateaus'
    result.signal_unit = 'N m'
    result.time_s = np.tile(np.array([p['time_s'] for p in points]), len(joints))
    result.extra['plateaus'] = points
    result.extra['joints'] = [JOINT_NAMES[j] for j in joints]
    poly = {}
    final = {}
    for m in stimulated:
        name = MUSCLE_NAMES[m]
        if not shape_free[m]:
            final[f'muscles.{name}.max_torque_nm'] = result.estimates[
                f'muscles.{name}.max_torque_nm']
            _warn(result, f'isometric: muscles.{name}.torque_angle (a0, a1_per_rad, '
                          f'a2_per_rad2) is not identifiable: contractions at fewer than 3 '
                          f'angles >= {settings.min_angle_spacing_rad} rad apart; the prior '
                          'shape is kept and only max_torque_nm is fitted')
            continue
        keys = (f'{name}.p0_nm', f'{name}.p1_nm_per_rad', f'{name}.p2_nm_per_rad2')
        poly.update({k: result.estimates[k] for k in keys})
        ok = all(result.estimates[k].identifiable for k in keys)

        def peak_of(v, keys=keys):
            return _peak(v[keys[0]], v[keys[1]], v[keys[2]])

        est = {f'muscles.{name}.max_torque_nm': derived_estimate(
            f'muscles.{name}.max_torque_nm', peak_of, result, 'N m')}
        for key, src, unit in (('a0', keys[0], '1'), ('a1_per_rad', keys[1], '1/rad'),
                               ('a2_per_rad2', keys[2], '1/rad^2')):
            est[f'muscles.{name}.torque_angle.{key}'] = derived_estimate(
                f'muscles.{name}.torque_angle.{key}',
                lambda v, src=src, keys=keys: v[src] / peak_of(v, keys), result, unit)
        mus = prior.muscles[m]
        priors = (mus.max_torque_nm, mus.a0, mus.a1_per_rad, mus.a2_per_rad2)
        for (key, e), p in zip(est.items(), priors):
            e.initial = p
            if not ok:
                e.identifiable = False
                e.reason = 'the torque-angle polynomial is not identifiable (see p0..p2)'
        p2 = result.estimates[keys[2]].value
        phi_peak = -result.estimates[keys[1]].value / (2.0 * p2) if p2 < 0.0 else np.nan
        tested = angles[exc[:, m] > 0.0, MUSCLE_JOINT[m]]
        if not (np.isfinite(phi_peak) and tested.min() - 0.1 <= phi_peak <= tested.max() + 0.1):
            e = est[f'muscles.{name}.max_torque_nm']
            result.warnings.append(
                f'isometric: muscles.{name}.max_torque_nm is extrapolated: the fitted peak at '
                f'{phi_peak:.2f} rad lies outside the tested angles [{tested.min():.2f}, '
                f'{tested.max():.2f}] rad; test angles around the peak')
        result.extra[f'{name}.peak_angle_rad'] = float(phi_peak)
        final.update(est)
    result.extra['polynomial'] = poly
    result.estimates = {**final}
    for e in final.values():
        if isinstance(e, ParameterEstimate) and not e.identifiable and e.reason and \
                not any(e.name in w for w in result.warnings):
            _warn(result, f'isometric: parameter {e.name} is not identifiable: {e.reason}')
    return result


def _peak(a0, a1, a2):
    if a2 >= 0.0:
        raise IdentificationError(
            'isometric: the fitted torque-angle curve is not a downward parabola (a2 >= 0), '
            'so muscles.*.torque_angle.a2_per_rad2 is not identifiable; test more angles on '
            'both sides of the peak')
    return a0 - a1 * a1 / (4.0 * a2)

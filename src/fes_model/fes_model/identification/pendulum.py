"""Pendulum test: passive joint moments (eq. 6) and damping from a free swing.

The test: no stimulation, hip fixed in space (subject standing on the other leg on a step, or
lying on the side), the leg lifted (hip flexed, knee extended) and dropped; it swings freely
until rest. Both joints may move; a joint whose range of motion is below ``min_range_rad``
is taken to be clamped and its parameters are not identified (with a warning naming them).

Method (equation error). The recorded angles and velocities are low-pass filtered (zero phase,
4th-order Butterworth) and differentiated; inverse dynamics of the leg (the equation of motion
of :mod:`fes_model.conventions`) gives the joint torque that produced the motion. With no
muscle activity that torque is the passive moment of eq. 6 (flexion positive, plus the extra
hyperextension exponential ``c7 exp(c8 phi)``) minus ``damping x velocity``:

    tau_id(t; J) = c1 exp(c2 phi) - c3 exp(c4 phi) + c5 + c6 phi + c7 exp(c8 phi) - K phi'

The unknowns (any subset of these coefficients, the damping K and, optionally, the segment
inertias J) are fitted by bounded least squares on the torque residual, starting from the
prior (population) profile. Segment masses, lengths and centres of mass are taken from the
prior (anthropometric tables): the free swing cannot separate them from the inertia.
"""

from dataclasses import dataclass

import numpy as np

from fes_model.identification.fitting import (IdentificationError, ParameterSpec,
                                              _warn, fit_least_squares, r_squared)
from fes_model.identification.signals import check_sampling, smooth_kinematics

JOINTS = ('hip', 'knee')
PASSIVE_KEYS = ('c1_nm', 'c2_per_rad', 'c3_nm', 'c4_per_rad', 'c5_nm', 'c6_nm_per_rad',
                'c7_nm', 'c8_per_rad', 'damping_nm_s_per_rad')
# Physiological bounds of each coefficient (flexion-positive moments; the exponential limiters
# have fixed signs: c1, c3, c7 >= 0, c2 < 0 (extension stop), c4 > 0 (flexion stop), c8 < 0).
PASSIVE_BOUNDS = {
    'c1_nm': (0.0, 200.0, 'N m'),
    'c2_per_rad': (-30.0, -0.01, '1/rad'),
    'c3_nm': (0.0, 200.0, 'N m'),
    'c4_per_rad': (0.01, 30.0, '1/rad'),
    'c5_nm': (-60.0, 60.0, 'N m'),
    'c6_nm_per_rad': (-100.0, 100.0, 'N m/rad'),
    'c7_nm': (0.0, 200.0, 'N m'),
    'c8_per_rad': (-40.0, -0.01, '1/rad'),
    'damping_nm_s_per_rad': (0.0, 20.0, 'N m s/rad'),
}
INERTIA_KEYS = {'thigh': 'segments.thigh.inertia_com_kg_m2',
                'shank_foot': 'segments.shank_foot.inertia_com_kg_m2'}
# Amplitudes and damping are free by default; the exponents are kept at the population values
# (a single swing rarely separates an exponent from its amplitude; free them with ``free=``).
# The knee's flexion stop (c3 exp(c4 phi), < 1 N m below 70 deg) is not reached by a free
# swing and stays at its prior unless freed.
DEFAULT_FREE = {
    'hip': ('c1_nm', 'c3_nm', 'c5_nm', 'damping_nm_s_per_rad'),
    'knee': ('c1_nm', 'c5_nm', 'c7_nm', 'damping_nm_s_per_rad'),
}


@dataclass
class PendulumSettings:
    """Settings of the pendulum identification.

    Attributes
    ----------
    cutoff_hz : float
        Low-pass cut-off of the zero-phase filter, Hz.
    min_range_rad : float
        Minimum range of motion for a joint to be identified, rad.
    free : sequence of str or None
        Dotted parameter names to fit (``'passive.knee.c1_nm'``,
        ``'segments.shank_foot.inertia_com_kg_m2'``); None = the defaults of every moving joint.
    fix : sequence of str
        Dotted names removed from the free set.
    fit_inertia : bool
        Add the inertias of the moving segments to the unknowns.
    release_velocity_rad_s : float
        The swing starts where a joint speed first exceeds this, rad/s.
    max_relative_ci : float
        Identifiability threshold (see :func:`fit_least_squares`).
    """

    cutoff_hz: float = 8.0
    min_range_rad: float = 0.15
    free: tuple = None
    fix: tuple = ()
    fit_inertia: bool = False
    release_velocity_rad_s: float = 0.1
    max_relative_ci: float = 0.5


def inverse_dynamics(profile, thigh, thigh_vel, thigh_acc, knee, knee_vel, knee_acc,
                     inertia_thigh=None, inertia_shank=None):
    """Joint torques (hip, knee; flexion positive) that produce the motion, fixed hip, N m.

    The equation of motion of :mod:`fes_model.conventions` solved for the torques, vectorized,
    with no ground reaction force and no hip acceleration. Inertias about the centres of mass
    default to the profile's.
    """
    th, thd, thdd = thigh, thigh_vel, thigh_acc
    k, kd, kdd = knee, knee_vel, knee_acc
    seg_t, seg_s = profile.thigh, profile.shank_foot
    m_t, l_t, d_t = seg_t.mass_kg, seg_t.length_m, seg_t.com_from_proximal_m
    m_s, d_s = seg_s.mass_kg, seg_s.com_from_proximal_m
    j_t = seg_t.inertia_com_kg_m2 if inertia_thigh is None else inertia_thigh
    j_s = seg_s.inertia_com_kg_m2 if inertia_shank is None else inertia_shank
    g = profile.gravity_m_s2
    cos_k, sin_k = np.cos(k), np.sin(k)
    s = th - k
    m11 = m_t * d_t ** 2 + j_t + m_s * (l_t ** 2 + d_s ** 2 + 2.0 * l_t * d_s * cos_k) + j_s
    m12 = m_s * (d_s ** 2 + l_t * d_s * cos_k) + j_s
    m22 = m_s * d_s ** 2 + j_s
    h = m_s * l_t * d_s * sin_k
    g1 = g * (m_t * d_t * np.sin(th) + m_s * (l_t * np.sin(th) + d_s * np.sin(s)))
    g2 = m_s * g * d_s * np.sin(s)
    tau_hip = m11 * thdd - m12 * kdd + h * (kd ** 2 - 2.0 * thd * kd) + g1
    tau_knee = -m12 * thdd + m22 * kdd + h * thd ** 2 - g2
    return tau_hip, tau_knee


def passive_moment(coeffs, angle, velocity):
    """Eq. 6 (+ hyperextension term) passive moment, flexion positive, N m.

    ``coeffs`` maps the keys of :data:`PASSIVE_KEYS` to values.
    """
    c = coeffs
    return (c['c1_nm'] * np.exp(c['c2_per_rad'] * angle)
            - c['c3_nm'] * np.exp(c['c4_per_rad'] * angle)
            + c['c5_nm'] + c['c6_nm_per_rad'] * angle
            + c['c7_nm'] * np.exp(c['c8_per_rad'] * angle)
            - c['damping_nm_s_per_rad'] * velocity)


def _passive_dict(profile, joint):
    pj = profile.hip_passive if joint == 'hip' else profile.knee_passive
    return {key: float(getattr(pj, key)) for key in PASSIVE_KEYS}


def _release_window(time_s, speeds, threshold, skip_s, tail_s, source):
    moving = np.nonzero(np.max(np.abs(speeds), axis=0) > threshold)[0]
    if moving.size == 0:
        raise IdentificationError(
            f'{source}: the leg never moves faster than {threshold} rad/s: no swing in the '
            'recording; passive parameters (passive.hip.*, passive.knee.*) are not '
            'identifiable. Drop the leg from extension and record until it rests')
    t_start = time_s[moving[0]] + skip_s
    t_end = time_s[-1] - tail_s
    keep = (time_s >= t_start) & (time_s <= t_end)
    if np.count_nonzero(keep) < 30:
        raise IdentificationError(f'{source}: the swing is too short ({t_end - t_start:.2f} s '
                                  'after the release); record at least 2 s of free swing')
    return keep


def _prepare(recording, profile, settings):
    rate = check_sampling(recording.time_s, recording.source)
    fc = settings.cutoff_hz
    t = recording.time_s - recording.time_s[0]
    thigh_angle = recording.hip_angle - recording.trunk_angle
    hip_vel = recording.hip_velocity
    th, thd, thdd = smooth_kinematics(t, thigh_angle, hip_vel, rate, fc)
    k, kd, kdd = smooth_kinematics(t, recording.knee_angle, recording.knee_velocity, rate, fc)
    trunk = recording.trunk_angle
    keep = _release_window(t, np.vstack([thd, kd]), settings.release_velocity_rad_s,
                           1.0 / fc, 1.0 / fc, recording.source)
    data = {'t': t[keep], 'th': th[keep], 'thd': thd[keep], 'thdd': thdd[keep],
            'k': k[keep], 'kd': kd[keep], 'kdd': kdd[keep], 'trunk': trunk[keep]}
    data['hip'] = data['th'] + data['trunk']
    data['hip_vel'] = data['thd']
    ranges = {'hip': float(np.ptp(data['hip'])), 'knee': float(np.ptp(data['k']))}
    return data, ranges


def identify_pendulum(recordings, prior, settings=None):
    """Identify passive moments and damping (and optionally inertias) from free swings.

    Parameters
    ----------
    recordings : Recording or sequence of Recording
        One or more drops (trials); no stimulation.
    prior : SubjectProfile
        Population profile: initial guesses and the fixed segment geometry.
    settings : PendulumSettings, optional
        Filter, free parameters and thresholds.

    Returns
    -------
    FitResult
        Estimates keyed by dotted profile names (``passive.knee.damping_nm_s_per_rad``);
        ``extra['joint_ranges_rad']`` holds the range of motion per joint and trial.

    Raises
    ------
    IdentificationError
        No swing, no joint moving enough, or a non-converging fit.
    """
    settings = settings or PendulumSettings()
    if not isinstance(recordings, (list, tuple)):
        recordings = [recordings]
    trials = [_prepare(r, prior, settings) for r in recordings]
    moving = [j for j in JOINTS if max(rng[j] for _, rng in trials) >= settings.min_range_rad]
    notes = []
    for j in JOINTS:
        if j not in moving:
            best = max(rng[j] for _, rng in trials)
            notes.append(f'pendulum: {j} joint moved only {best:.3f} rad (< '
                         f'{settings.min_range_rad} rad): parameters passive.{j}.* are not '
                         'identifiable from this test; the prior values are kept')
    if not moving:
        raise IdentificationError(
            f'{recordings[0].source}: neither joint moved {settings.min_range_rad} rad; '
            'passive.hip.* and passive.knee.* are not identifiable: drop the leg from a larger '
            'angle')
    free = list(settings.free) if settings.free is not None else [
        f'passive.{j}.{key}' for j in moving for key in DEFAULT_FREE[j]]
    if settings.fit_inertia and settings.free is None:
        if 'hip' in moving:
            free.append(INERTIA_KEYS['thigh'])
        free.append(INERTIA_KEYS['shank_foot'])
    free = [n for n in free if n not in set(settings.fix)]
    specs = []
    for name in free:
        parts = name.split('.')
        if len(parts) == 3 and parts[0] == 'passive' and parts[1] in JOINTS \
                and parts[2] in PASSIVE_BOUNDS:
            lo, hi, unit = PASSIVE_BOUNDS[parts[2]]
            if parts[1] not in moving:
                raise IdentificationError(
                    f'parameter {name} is not identifiable: the {parts[1]} joint did not move '
                    f'{settings.min_range_rad} rad in the pendulum test; remove it from --free')
            init = _passive_dict(prior, parts[1])[parts[2]]
        elif name in INERTIA_KEYS.values():
            seg = prior.thigh if 'thigh' in name else prior.shank_foot
            init = seg.inertia_com_kg_m2
            lo, hi, unit = 0.25 * init, 4.0 * init, 'kg m^2'
        else:
            raise IdentificationError(
                f'unknown pendulum parameter {name!r}; use passive.<hip|knee>.<'
                + '|'.join(PASSIVE_KEYS) + '> or ' + ' or '.join(INERTIA_KEYS.values()))
        specs.append(ParameterSpec(name, init, lo, hi, unit))
    if not specs:
        raise IdentificationError('pendulum: no parameter left to fit (all fixed)')
    base = {j: _passive_dict(prior, j) for j in JOINTS}
    measured_parts, lengths = [], []
    for data, _ in trials:
        for j in moving:
            lengths.append(data['t'].size)
            measured_parts.append(np.zeros(data['t'].size))
    measured = np.concatenate(measured_parts)

    def unpack(theta):
        coeffs = {j: dict(base[j]) for j in JOINTS}
        inertia = {'thigh': None, 'shank_foot': None}
        for spec, value in zip(specs, theta):
            parts = spec.name.split('.')
            if parts[0] == 'passive':
                coeffs[parts[1]][parts[2]] = value
            else:
                inertia[parts[1]] = value
        return coeffs, inertia

    def model_parts(theta):
        coeffs, inertia = unpack(theta)
        out_id, out_pas = [], []
        for data, _ in trials:
            tau_h, tau_k = inverse_dynamics(prior, data['th'], data['thd'], data['thdd'],
                                            data['k'], data['kd'], data['kdd'],
                                            inertia['thigh'], inertia['shank_foot'])
            for j in moving:
                if j == 'hip':
                    out_id.append(tau_h)
                    out_pas.append(passive_moment(coeffs['hip'], data['hip'], data['hip_vel']))
                else:
                    out_id.append(tau_k)
                    out_pas.append(passive_moment(coeffs['knee'], data['k'], data['kd']))
        return np.concatenate(out_id), np.concatenate(out_pas)

    def residual(theta):
        tau_id, tau_pas = model_parts(theta)
        return tau_pas - tau_id

    # R^2 against the torque signal itself: measured = inverse-dynamics torque.
    result = fit_least_squares(residual, specs, measured, 'pendulum',
                               max_relative_ci=settings.max_relative_ci, segments=lengths)
    theta = np.array([result.estimates[s.name].value for s in specs])
    tau_id, tau_pas = model_parts(theta)
    result.measured = tau_id
    result.fitted = tau_pas
    result.r_squared = r_squared(tau_id, tau_pas)
    result.time_s = np.concatenate([d['t'] for d, _ in trials for _ in moving])
    result.signal_label = 'joint torque from inverse dynamics (' + ', '.join(moving) + ')'
    result.signal_unit = 'N m'
    result.extra['joints'] = moving
    result.extra['joint_ranges_rad'] = [rng for _, rng in trials]
    result.extra['segment_lengths'] = lengths
    for note in notes:
        _warn(result, note)
    return result

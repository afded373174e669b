"""Isokinetic tests: the torque-velocity factor of a muscle (slope ``b1``, eccentric bound).

The test: a dynamometer drives the muscle's joint at several constant velocities (shortening,
concentric, and lengthening, eccentric) with supramaximal stimulation held from before each
sweep (the activation has settled), and again without stimulation over the same angles at the
same velocities (the passive reference). Model (the profile's torque-velocity block)::

    G(v) = clip(1 + b1 v, 0, max_factor),   v = shortening velocity = sign x joint velocity
    active(phi, v) = stimulated torque - passive torque at the same angle and velocity
                   = sign x u x s x max_torque_nm x f(phi) x G(v)

with ``f`` the prior's torque-angle factor (eq. 5; identify it first with the isometric test
and pass that profile as the prior) and ``s`` a strength scale fitted as a nuisance parameter
(1 when the prior's strength is right; it is reported, not written). Subtracting the passive
sweep removes gravity, the passive moment and the damping (same velocity), so nothing else
about the subject is needed. The settled stimulated holds before the sweeps (v = 0, minus the
rest before them) anchor ``G(0) = 1``.

Windows: runs of samples where the filtered joint velocity stays within ``velocity_tolerance``
of its median (constant velocity), trimmed by ``trim_s`` at both ends; a stimulated window is
used only where the excitation has been constant for ``settle_s``. The passive torque of the
matching passive window (same velocity within ``velocity_tolerance``) is a polynomial in the
angle (degree ``passive_degree``) evaluated inside its angle range.

Identifiability: ``b1`` needs sweeps at shortening speeds of at least ``min_speed_rad_s``
(slower sweeps change the torque by less than the noise); ``max_factor`` needs lengthening
sweeps faster than ``(max_factor - 1) / |b1|``, where the eccentric plateau starts. Without
lengthening sweeps ``max_factor`` is not fitted (warning, prior kept).
"""

from dataclasses import dataclass

import numpy as np

from fes_model.conventions import MUSCLE_JOINT, MUSCLE_NAMES, MUSCLE_SIGN, NUM_MUSCLES
from fes_model.dynamics import torque_angle_factor
from fes_model.identification.fitting import (IdentificationError, ParameterSpec,
                                              fit_least_squares, _warn, select_muscle)
from fes_model.identification.isometric import excitation_of
from fes_model.identification.signals import check_sampling, lowpass

JOINT_NAMES = ('hip', 'knee')


class _ArrayOps:
    fmax = staticmethod(np.maximum)


@dataclass
class IsokineticSettings:
    """Settings of the isokinetic identification.

    Attributes
    ----------
    muscle : int or None
        Muscle index to identify; None = the single stimulated muscle.
    moving_speed_rad_s : float
        Joint speed above which a sample counts as moving, rad/s.
    velocity_tolerance : float
        Relative deviation from the window's median velocity still counted as isokinetic (and
        the tolerance of matching a passive window to a stimulated one).
    trim_s : float
        Time cut at both ends of each constant-velocity window, s.
    settle_s : float
        The excitation must have been constant this long before a sample is used, s (the
        activation has settled: about 1.5 periods of a 2-3 Hz pole).
    min_window_s : float
        Shortest window (after trimming) used, s.
    min_speed_rad_s : float
        ``b1`` is not identifiable without a stimulated shortening sweep at least this fast.
    passive_degree : int
        Degree of the polynomial of the passive torque in the angle.
    velocity_cutoff_hz : float
        Low-pass cut-off of the measured velocity for the window detection, Hz.
    max_relative_ci : float
        Identifiability threshold of :func:`fit_least_squares`.
    """

    muscle: int = None
    moving_speed_rad_s: float = 0.15
    velocity_tolerance: float = 0.1
    trim_s: float = 0.05
    settle_s: float = 0.5
    min_window_s: float = 0.1
    min_speed_rad_s: float = 0.5
    passive_degree: int = 5
    velocity_cutoff_hz: float = 10.0
    max_relative_ci: float = 0.5


def _runs(mask):
    """``(start, stop)`` of the runs of True in ``mask``."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    d = np.diff(m.astype(int))
    return list(zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]))


def _windows(t, angle, velocity, rate, settings):
    """Constant-velocity moving windows and still windows of one recording."""
    vel = lowpass(velocity, rate, min(settings.velocity_cutoff_hz, 0.4 * rate))
    trim = int(round(settings.trim_s * rate))
    out = []
    for start, stop in _runs(np.abs(vel) > settings.moving_speed_rad_s):
        s, e = start + trim, stop - trim
        if e - s < 3:
            continue
        v_med = float(np.median(vel[s:e]))
        ok = np.abs(vel[s:e] - v_med) <= settings.velocity_tolerance * abs(v_med)
        for a, b in _runs(ok):
            a, b = a + s, b + s
            if t[b - 1] - t[a] >= settings.min_window_s:
                out.append({'slice': slice(a, b), 'velocity': float(np.median(velocity[a:b])),
                            'moving': True})
    for start, stop in _runs(np.abs(vel) <= 0.5 * settings.moving_speed_rad_s):
        s, e = start + trim, stop - trim
        if e - s >= 3:
            out.append({'slice': slice(s, e), 'velocity': 0.0, 'moving': False})
    return out


def _constant_for(t, u_m):
    """Time since the excitation ``u_m`` last changed, per sample, s."""
    change = np.concatenate([[True], np.abs(np.diff(u_m)) > 1e-9])
    last = np.maximum.accumulate(np.where(change, np.arange(t.size), 0))
    return t - t[last]


def identify_isokinetic(recordings, prior, settings=None):
    """Identify the torque-velocity factor (``b1``, ``max_factor``) of the stimulated muscle.

    Parameters
    ----------
    recordings : Recording or sequence of Recording
        Isokinetic trials: the joint driven at constant velocities by a dynamometer, the
        measured joint torque, and the delivered stimulation (or excitation).
    prior : SubjectProfile
        Strength and torque-angle shape (ideally identified by the isometric test),
        recruitment calibration, initial guesses.
    settings : IsokineticSettings, optional
        Window detection and thresholds.

    Returns
    -------
    FitResult
        Estimates ``muscles.<name>.torque_velocity.b1_s_per_rad`` and (with lengthening
        sweeps) ``.max_factor``, plus the nuisance ``<name>.strength_scale``.

    Raises
    ------
    IdentificationError
        Missing torque or stimulation, no or several stimulated muscles, no stimulated
        constant-velocity sweep, no passive sweep to subtract, or no convergence.
    """
    settings = settings or IsokineticSettings()
    if not isinstance(recordings, (list, tuple)):
        recordings = [recordings]
    source = recordings[0].source
    data = []
    for rec in recordings:
        check_sampling(rec.time_s, rec.source)
        u = excitation_of(rec, prior)
        data.append((rec, u))
    stimulated = sorted({m for _, u in data for m in range(NUM_MUSCLES) if np.any(u[:, m] > 0)})
    muscle = select_muscle(source, stimulated, settings.muscle,
                           'torque_velocity.b1_s_per_rad and max_factor parameters',
                           MUSCLE_NAMES)
    name = MUSCLE_NAMES[muscle]
    joint = MUSCLE_JOINT[muscle]
    sign = MUSCLE_SIGN[muscle]
    mus = prior.muscles[muscle]
    key = f'muscles.{name}.torque_velocity'
    rows = {'angle': [], 'v_short': [], 'u': [], 'active': [], 'time': [], 'block': []}
    n_passive_missing = []
    for rec, u in data:
        torque = rec.joint_torque(JOINT_NAMES[joint])
        if torque is None:
            raise IdentificationError(
                f'{rec.source}: no measured {JOINT_NAMES[joint]} torque; the isokinetic test '
                f'needs the dynamometer torque in LegState.{JOINT_NAMES[joint]}_net_torque_nm')
        t = rec.time_s
        angle = rec.joint_angle(JOINT_NAMES[joint])
        vel = rec.hip_velocity if joint == 0 else rec.knee_velocity
        rate = rec.sample_rate_hz
        wins = _windows(t, angle, vel, rate, settings)
        u_m = u[:, muscle]
        steady = _constant_for(t, u_m) >= settings.settle_s
        passive = [w for w in wins if w['moving'] and np.all(u_m[w['slice']] <= 0.0)]
        rests = [w for w in wins if not w['moving'] and np.all(u_m[w['slice']] <= 0.0)]
        for w in wins:
            sl = w['slice']
            use = steady[sl] & (u_m[sl] > 0.0)
            if not np.any(use):
                continue
            idx = np.arange(sl.start, sl.stop)[use]
            if t[idx[-1]] - t[idx[0]] < settings.min_window_s:
                continue
            if w['moving']:
                match = [p for p in passive if abs(p['velocity'] - w['velocity'])
                         <= settings.velocity_tolerance * abs(w['velocity'])]
                best, overlap = None, 0.0
                for p in match:
                    pa = angle[p['slice']]
                    lo = max(pa.min(), angle[idx].min())
                    hi = min(pa.max(), angle[idx].max())
                    if hi - lo > overlap:
                        best, overlap = p, hi - lo
                if best is None:
                    n_passive_missing.append(w['velocity'])
                    continue
                pa, pt = angle[best['slice']], torque[best['slice']]
                deg = min(settings.passive_degree, max(pa.size // 10, 1))
                centre = 0.5 * (pa.min() + pa.max())
                coeff = np.polyfit(pa - centre, pt, deg)
                inside = (angle[idx] >= pa.min()) & (angle[idx] <= pa.max())
                idx = idx[inside]
                base = np.polyval(coeff, angle[idx] - centre)
            else:
                # Baseline: the unstimulated part of the same still run before the contraction
                # (its last half), else an earlier rest at the same angle.
                pre = np.arange(sl.start, idx[0])
                pre = pre[u_m[pre] <= 0.0]
                if pre.size and t[pre[-1]] - t[pre[0]] >= settings.min_window_s:
                    pre = pre[pre.size // 2:]
                    base_value = float(np.mean(torque[pre]))
                else:
                    before = [r for r in rests if r['slice'].stop <= sl.start and abs(
                        np.mean(angle[r['slice']]) - np.mean(angle[idx])) < 0.05]
                    if not before:
                        continue
                    r = before[-1]['slice']
                    half = r.start + (r.stop - r.start) // 2
                    base_value = float(np.mean(torque[half:r.stop]))
                base = np.full(idx.size, base_value)
            rows['angle'].append(angle[idx])
            rows['v_short'].append(np.full(idx.size, sign * w['velocity']))
            rows['u'].append(u_m[idx])
            rows['active'].append(torque[idx] - base)
            rows['time'].append(t[idx])
            rows['block'].append(idx.size)
    moving_blocks = [v[0] for v in rows['v_short'] if v[0] != 0.0]
    if not moving_blocks:
        if n_passive_missing:
            speeds = ', '.join(f'{v:+.2f}' for v in sorted(set(np.round(n_passive_missing, 2))))
            raise IdentificationError(
                f'{source}: no passive sweep (no stimulation) at the velocities of the '
                f'stimulated sweeps ({speeds} rad/s) over the same angles, so gravity, the '
                f'passive moment and damping cannot be removed and {key}.b1_s_per_rad is not '
                'identifiable; record each sweep also without stimulation')
        raise IdentificationError(
            f'{source}: no stimulated constant-velocity sweep found (joint speed > '
            f'{settings.moving_speed_rad_s} rad/s with the stimulation held >= '
            f'{settings.settle_s} s): {key}.b1_s_per_rad is not identifiable; drive the joint '
            'with the dynamometer at constant velocities during the contraction')
    angle_all = np.concatenate(rows['angle'])
    v_all = np.concatenate(rows['v_short'])
    u_all = np.concatenate(rows['u'])
    measured = np.concatenate(rows['active'])
    time_all = np.concatenate(rows['time'])
    strength = mus.max_torque_nm * torque_angle_factor(mus, angle_all, _ArrayOps)
    has_eccentric = bool(np.any(v_all < 0.0))
    specs = [ParameterSpec(f'{key}.b1_s_per_rad', mus.b1_s_per_rad, -2.0, 0.0, 's/rad'),
             ParameterSpec(f'{name}.strength_scale', 1.0, 0.2, 5.0, '1')]
    if has_eccentric:
        specs.append(ParameterSpec(f'{key}.max_factor', mus.max_factor, 1.0, 2.0, '1'))

    def predict(theta):
        b1, scale = theta[0], theta[1]
        top = theta[2] if has_eccentric else mus.max_factor
        g = np.clip(1.0 + b1 * v_all, 0.0, top)
        return sign * u_all * scale * strength * g

    result = fit_least_squares(lambda th: predict(th) - measured, specs, measured, 'isokinetic',
                               max_relative_ci=settings.max_relative_ci,
                               segments=rows['block'], diff_step=1e-4)
    result.time_s = time_all
    result.signal_label = f'active {JOINT_NAMES[joint]} torque ({name} stimulated - passive)'
    result.signal_unit = 'N m'
    speeds = sorted({round(float(v), 3) for v in moving_blocks})
    result.extra.update({'muscle': muscle, 'shortening_speeds_rad_s': speeds,
                         'passive_missing_rad_s': sorted(set(n_passive_missing))})
    if n_passive_missing:
        result.warnings.append(
            f'isokinetic: {len(n_passive_missing)} stimulated sweep(s) without a passive sweep '
            'at the same velocity were left out')
    b1 = result.estimates[f'{key}.b1_s_per_rad']
    fastest = max((v for v in moving_blocks if v > 0.0), default=0.0)
    if b1.identifiable and fastest < settings.min_speed_rad_s:
        b1.identifiable = False
        b1.reason = (f'the fastest shortening sweep is {fastest:.2f} rad/s, below '
                     f'{settings.min_speed_rad_s} rad/s: the torque changes by less than the '
                     'noise; sweep faster')
        _warn(result, f'isokinetic: parameter {b1.name} is not identifiable: {b1.reason}; '
                      f'keeping the prior {b1.initial:.5g} s/rad')
    if has_eccentric:
        mf = result.estimates[f'{key}.max_factor']
        knee_point = (mf.value - 1.0) / max(abs(b1.value), 1e-9)
        if not np.any(-v_all > knee_point * (1.0 + 0.05)):
            mf.identifiable = False
            mf.reason = (f'no lengthening sweep faster than (max_factor - 1) / |b1| = '
                         f'{knee_point:.2f} rad/s, where the eccentric plateau starts (fastest '
                         f'{max(-v_all.min(), 0.0):.2f} rad/s); sweep faster when lengthening')
            if not any(mf.name in w for w in result.warnings):
                _warn(result, f'isokinetic: parameter {mf.name} is not identifiable: '
                              f'{mf.reason}; keeping the prior {mf.initial:.5g}')
    else:
        _warn(result, f'isokinetic: {key}.max_factor is not identifiable: no lengthening '
                      '(eccentric) sweep; the prior is kept')
    scale = result.estimates[f'{name}.strength_scale'].value
    if abs(scale - 1.0) > 0.15:
        result.warnings.append(
            f"isokinetic: the active torque at v = 0 is {scale:.2f} x the prior's "
            'max_torque_nm x f(phi); identify strength and torque-angle first (isometric test) '
            'and pass that profile as --prior')
    return result

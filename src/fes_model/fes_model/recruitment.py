"""Recruitment: delivered stimulation (pulse width, current, frequency) to excitation and back.

The model (docs/model.md): excitation u in [0, 1] is a threshold-saturation function of the
pulse charge q = pulse_width_us * current_ma (nC), linear between the threshold and the
saturation charge of the subject's calibration::

    u = clip((q - q_threshold) / (q_saturation - q_threshold), 0, 1)

With ``modulation='pulse_width'`` the calibration charges are ``threshold_us * current_ma`` and
``saturation_us * current_ma``; with ``modulation='current'`` they are
``threshold_ma * pulse_width_us`` and ``saturation_ma * pulse_width_us``. A frequency of 0 Hz
(or less) means no pulses, u = 0. Any other frequency is taken to have the calibrated effect
(no force-frequency relation is modelled; the calibration's ``frequency_hz`` is what the
inverse commands).

The inverse :func:`stimulation_from_excitation` commands the calibrated current (or pulse
width) and the pulse width (or current) that gives exactly u, except u == 0 which gives a pulse
width of 0 us and a current of 0 mA: never a threshold pulse.
"""

import math

import numpy as np

from fes_model.conventions import NUM_MUSCLES


def _calibrations(calibration):
    """Normalise ``calibration`` to a tuple of per-muscle RecruitmentCalibration."""
    if hasattr(calibration, 'recruitment') and hasattr(calibration, 'muscles'):
        return tuple(calibration.recruitment)
    if hasattr(calibration, 'modulation'):
        return (calibration,)
    cals = tuple(calibration)
    if not cals or not all(hasattr(c, 'modulation') for c in cals):
        raise TypeError('calibration must be a RecruitmentCalibration, a sequence of them or '
                        'a SubjectProfile')
    return cals


def _charges(cal):
    if cal.modulation == 'pulse_width':
        return cal.threshold_us * cal.current_ma, cal.saturation_us * cal.current_ma
    if cal.modulation == 'current':
        return cal.threshold_ma * cal.pulse_width_us, cal.saturation_ma * cal.pulse_width_us
    raise ValueError(f'unknown modulation {cal.modulation!r}; use pulse_width or current')


def _broadcast(cals, n):
    if len(cals) == 1:
        return cals * n
    if len(cals) != n:
        raise ValueError(f'{len(cals)} calibrations for {n} channels; give one per muscle '
                         f'({NUM_MUSCLES}) or a single one')
    return cals


def excitation_from_stimulation(pulse_width_us, current_ma, frequency_hz, calibration):
    """Excitation in [0, 1] produced by the delivered stimulation.

    Parameters
    ----------
    pulse_width_us : float or array_like
        Pulse width per muscle, us (0 = no pulse).
    current_ma : float or array_like
        Pulse amplitude per muscle, mA.
    frequency_hz : float or array_like
        Stimulation frequency, Hz (<= 0 = no stimulation).
    calibration : RecruitmentCalibration, sequence of them, or SubjectProfile
        One calibration for all values or one per muscle.

    Returns
    -------
    numpy.ndarray or float
        Excitation, dimensionless in [0, 1]; NaN inputs give 0 (no stimulation assumed).
    """
    pw = np.atleast_1d(np.asarray(pulse_width_us, dtype=float))
    cur = np.atleast_1d(np.asarray(current_ma, dtype=float))
    freq = np.atleast_1d(np.asarray(frequency_hz, dtype=float))
    n = max(pw.size, cur.size, freq.size)
    pw, cur, freq = (np.broadcast_to(v, (n,)) for v in (pw, cur, freq))
    cals = _broadcast(_calibrations(calibration), n)
    u = np.zeros(n)
    for i, cal in enumerate(cals):
        q_th, q_sat = _charges(cal)
        q = pw[i] * cur[i]
        if not np.isfinite(q) or not np.isfinite(freq[i]) or freq[i] <= 0.0 or pw[i] <= 0.0:
            continue
        u[i] = min(max((q - q_th) / (q_sat - q_th), 0.0), 1.0)
    if np.ndim(pulse_width_us) == 0 and np.ndim(current_ma) == 0 and n == 1:
        return float(u[0])
    return u


def stimulation_from_excitation(u, calibration):
    """Pulse width and current that deliver excitation ``u`` (the exact inverse).

    Parameters
    ----------
    u : float or array_like
        Excitation per muscle, clipped to [0, 1]; NaN is treated as 0.
    calibration : RecruitmentCalibration, sequence of them, or SubjectProfile
        One calibration for all values or one per muscle.

    Returns
    -------
    tuple of numpy.ndarray (or floats for scalar input)
        ``(pulse_width_us, current_ma)``; u == 0 gives (0 us, 0 mA).
    """
    if type(u) is float and hasattr(calibration, 'modulation'):
        return _stimulation_of_one(u, calibration)  # the bridge's path: one channel per call
    uu = np.atleast_1d(np.asarray(u, dtype=float))
    cals = _broadcast(_calibrations(calibration), uu.size)
    pw = np.zeros(uu.size)
    cur = np.zeros(uu.size)
    for i, cal in enumerate(cals):
        pw[i], cur[i] = _stimulation_of_one(float(uu[i]), cal)
    if np.ndim(u) == 0:
        return float(pw[0]), float(cur[0])
    return pw, cur


def _stimulation_of_one(u, cal):
    """(pulse width us, current mA) of one excitation ``u`` (a float) under ``cal``."""
    if not math.isfinite(u) or u <= 0.0:
        return 0.0, 0.0
    q_th, q_sat = _charges(cal)
    q = q_th + min(u, 1.0) * (q_sat - q_th)
    if cal.modulation == 'pulse_width':
        return q / cal.current_ma, float(cal.current_ma)
    return float(cal.pulse_width_us), q / cal.pulse_width_us


def calibrated_frequency_hz(calibration):
    """Stimulation frequency of the calibration(s), Hz (one value per calibration)."""
    return np.array([c.frequency_hz for c in _calibrations(calibration)])


def stimulation_to_excitation(msg, profile):
    """Excitation per muscle from a fes_msgs/StimulationCommand (recruitment curves).

    What the muscles receive from the delivered stimulation: the plant's input in stimulation
    mode, and the controller's record of what its command became after the bridge's limits.
    ``msg`` needs ``muscle``, ``channel``, ``pulse_width_us``, ``current_ma`` and
    ``frequency_hz`` (any object with them); ``profile`` is a SubjectProfile.

    Returns ``(excitation(4), problems)`` where ``problems`` lists channels that were ignored.
    Muscles no channel drives get 0.
    """
    u = np.zeros(NUM_MUSCLES)
    problems = []
    for i in range(len(msg.muscle)):
        muscle = int(msg.muscle[i])
        if muscle >= NUM_MUSCLES:
            problems.append(f'channel {msg.channel[i]} drives muscle index {muscle} '
                            f'(valid 0-{NUM_MUSCLES - 1}); ignored')
            continue
        value = excitation_from_stimulation(float(msg.pulse_width_us[i]),
                                            float(msg.current_ma[i]), float(msg.frequency_hz),
                                            profile.muscles[muscle].recruitment)
        u[muscle] = max(u[muscle], value)
    return u, problems

"""Signal conditioning for identification: zero-phase low-pass filtering and derivatives."""

import numpy as np
from scipy import signal

from fes_model.identification.fitting import IdentificationError


def check_sampling(time_s, source, min_rate_hz=50.0, min_samples=20):
    """Return the median sample rate, raising if the data are too short or too slow."""
    t = np.asarray(time_s, dtype=float)
    if t.size < min_samples:
        raise IdentificationError(f'{source}: only {t.size} samples; record at least '
                                  f'{min_samples} (a few seconds at >= {min_rate_hz:.0f} Hz)')
    rate = float(1.0 / np.median(np.diff(t)))
    if rate < min_rate_hz:
        raise IdentificationError(f'{source}: sample rate {rate:.1f} Hz is below '
                                  f'{min_rate_hz:.0f} Hz; record the leg state faster')
    return rate


def lowpass(values, rate_hz, cutoff_hz, order=4):
    """Zero-phase Butterworth low-pass (filtfilt) of ``values`` along axis 0."""
    nyquist = 0.5 * rate_hz
    if not 0.0 < cutoff_hz < 0.9 * nyquist:
        raise IdentificationError(f'filter cut-off {cutoff_hz} Hz must be in (0, '
                                  f'{0.9 * nyquist:.1f}) Hz for data sampled at '
                                  f'{rate_hz:.1f} Hz; lower --cutoff-hz')
    sos = signal.butter(order, cutoff_hz / nyquist, output='sos')
    values = np.asarray(values, dtype=float)
    padlen = min(3 * (2 * len(sos) + 1) * 3, values.shape[0] - 1)
    return signal.sosfiltfilt(sos, values, axis=0, padlen=padlen)


def smooth_kinematics(time_s, angle, velocity, rate_hz, cutoff_hz):
    """Return the filtered angle, velocity and acceleration.

    The velocity is the filtered measured velocity when every sample is finite (gyroscope or
    simulator), otherwise the derivative of the filtered angle; the acceleration is the
    derivative of the filtered velocity.
    """
    t = np.asarray(time_s, dtype=float)
    ang = lowpass(angle, rate_hz, cutoff_hz)
    velocity = np.asarray(velocity, dtype=float)
    if velocity.size == t.size and np.all(np.isfinite(velocity)):
        vel = lowpass(velocity, rate_hz, cutoff_hz)
    else:
        vel = np.gradient(ang, t)
    acc = np.gradient(vel, t)
    return ang, vel, acc

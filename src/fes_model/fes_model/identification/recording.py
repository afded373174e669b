"""The recorded test as arrays: leg state, measured torques and the delivered stimulation.

Bag convention (documented in docs/identification.md)
-----------------------------------------------------
- ``/fes/leg_state`` (fes_msgs/LegState): joint angles and velocities (rad, rad/s, flexion
  positive) and the trunk angle. For isometric and stimulation tests the **measured joint
  torque** of the dynamometer is carried in ``hip_net_torque_nm`` / ``knee_net_torque_nm``
  (flexion positive: the torque the leg exerts about the joint, N m). Pendulum tests need no
  torque.
- ``/fes/stimulation/delivered`` (fes_msgs/StimulationCommand): pulse width (us), current (mA)
  and frequency (Hz) per channel, with ``muscle[i]`` naming the muscle each channel drives.
  Alternatively ``/fes/excitation`` (fes_msgs/MuscleExcitation) gives the excitation directly
  (voluntary or already-calibrated tests).
"""

from dataclasses import dataclass

import numpy as np

from fes_model.conventions import NUM_MUSCLES


@dataclass
class StimulationRecord:
    """Delivered stimulation commands in time order (one row per command)."""

    time_s: np.ndarray
    pulse_width_us: np.ndarray
    current_ma: np.ndarray
    frequency_hz: np.ndarray

    def __post_init__(self):
        """Coerce to arrays of shape (n,), (n, 4), (n, 4), (n,)."""
        self.time_s = np.asarray(self.time_s, dtype=float).reshape(-1)
        n = self.time_s.size
        self.pulse_width_us = np.asarray(self.pulse_width_us, dtype=float).reshape(n, NUM_MUSCLES)
        self.current_ma = np.asarray(self.current_ma, dtype=float).reshape(n, NUM_MUSCLES)
        self.frequency_hz = np.broadcast_to(
            np.asarray(self.frequency_hz, dtype=float), (n,)).copy()

    def charge_nc(self):
        """Pulse charge per command and muscle, nC (0 where there is no pulse)."""
        q = self.pulse_width_us * self.current_ma
        off = (self.pulse_width_us <= 0.0) | (self.frequency_hz[:, None] <= 0.0)
        return np.where(off | ~np.isfinite(q), 0.0, q)


@dataclass
class Recording:
    """One recorded test, resampled to the leg-state time stamps.

    Attributes
    ----------
    time_s : numpy.ndarray
        Sample times, s, starting at 0.
    hip_angle, hip_velocity, knee_angle, knee_velocity, trunk_angle : numpy.ndarray
        Joint kinematics, rad and rad/s (conventions of fes_model.conventions).
    hip_torque, knee_torque : numpy.ndarray or None
        Measured joint torques, N m, flexion positive (None when not recorded).
    excitation : numpy.ndarray or None
        Excitation per muscle, (n, 4), dimensionless, from a MuscleExcitation topic.
    stimulation : StimulationRecord or None
        Delivered stimulation commands.
    source : str
        Where the data came from (bag path), for messages.
    """

    time_s: np.ndarray
    hip_angle: np.ndarray
    hip_velocity: np.ndarray
    knee_angle: np.ndarray
    knee_velocity: np.ndarray
    trunk_angle: np.ndarray = None
    hip_torque: np.ndarray = None
    knee_torque: np.ndarray = None
    excitation: np.ndarray = None
    stimulation: StimulationRecord = None
    source: str = '<arrays>'

    def __post_init__(self):
        """Coerce to float arrays of equal length; the trunk defaults to upright."""
        self.time_s = np.asarray(self.time_s, dtype=float).reshape(-1)
        n = self.time_s.size
        for name in ('hip_angle', 'hip_velocity', 'knee_angle', 'knee_velocity'):
            setattr(self, name, _column(getattr(self, name), n, name, self.source))
        self.trunk_angle = (np.zeros(n) if self.trunk_angle is None
                            else _column(self.trunk_angle, n, 'trunk_angle', self.source))
        for name in ('hip_torque', 'knee_torque'):
            value = getattr(self, name)
            if value is not None:
                setattr(self, name, _column(value, n, name, self.source))
        if self.excitation is not None:
            self.excitation = np.asarray(self.excitation, dtype=float).reshape(n, NUM_MUSCLES)
        if n >= 2 and np.any(np.diff(self.time_s) <= 0.0):
            raise ValueError(f'{self.source}: sample times are not strictly increasing; '
                             'sort the messages by time or remove duplicates')

    @property
    def sample_rate_hz(self):
        """Median sample rate, Hz."""
        if self.time_s.size < 2:
            return 0.0
        return float(1.0 / np.median(np.diff(self.time_s)))

    def joint_angle(self, joint):
        """Joint angle array of ``'hip'`` or ``'knee'``."""
        return self.hip_angle if joint == 'hip' else self.knee_angle

    def joint_torque(self, joint):
        """Measured torque array of ``'hip'`` or ``'knee'`` (None if not recorded)."""
        return self.hip_torque if joint == 'hip' else self.knee_torque


def _column(value, n, name, source):
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size != n:
        raise ValueError(f'{source}: {name} has {arr.size} samples, expected {n} (one per time '
                         'stamp)')
    return arr


def hold_values(sample_times_s, command_times_s, values, before=0.0):
    """Zero-order hold: value of the latest command at or before each sample time.

    Parameters
    ----------
    sample_times_s : array_like
        Query times, s.
    command_times_s : array_like
        Increasing command times, s.
    values : array_like
        Command values, first axis along the commands.
    before : float
        Value before the first command.

    Returns
    -------
    numpy.ndarray
        Held values at the sample times.
    """
    values = np.asarray(values, dtype=float)
    idx = np.searchsorted(np.asarray(command_times_s, dtype=float),
                          np.asarray(sample_times_s, dtype=float), side='right') - 1
    out = values[np.clip(idx, 0, None)].copy()
    out[idx < 0] = before
    return out

"""A gait trajectory: the desired hip and knee angles and the model's exogenous inputs.

Pure data container (no rclpy). Sign conventions are those of :mod:`fes_model.conventions`:
angles in rad, hip angle = thigh relative to trunk (flexion positive), knee angle = knee flexion
(positive), trunk angle = forward lean from the vertical (positive), world axes x forward, y up,
forces in N acting on the leg, centre of pressure relative to the hip joint in world axes (m).

The exogenous input vector ``w`` that the model takes has the fixed order of ``W_NAMES``.
"""

from dataclasses import dataclass, field

import numpy as np

# Order of the exogenous input vector w of the model (fes_model.dynamics).
W_NAMES = (
    'trunk_angle_rad',
    'trunk_velocity_rad_s',
    'hip_acceleration_x_m_s2',
    'hip_acceleration_y_m_s2',
    'grf_x_n',
    'grf_y_n',
    'cop_x_m',
    'cop_y_m',
)
W_TRUNK_ANGLE, W_TRUNK_VELOCITY, W_HIP_ACC_X, W_HIP_ACC_Y = 0, 1, 2, 3
W_GRF_X, W_GRF_Y, W_COP_X, W_COP_Y = 4, 5, 6, 7
NW = len(W_NAMES)

EVENT_HEEL_STRIKE = 1
EVENT_TOE_OFF = 2


@dataclass
class GaitTrajectory:
    """Sampled gait: desired joint angles and exogenous inputs, all arrays of length N."""

    time_s: np.ndarray
    hip_angle_rad: np.ndarray
    hip_velocity_rad_s: np.ndarray
    knee_angle_rad: np.ndarray
    knee_velocity_rad_s: np.ndarray
    trunk_angle_rad: np.ndarray
    trunk_velocity_rad_s: np.ndarray
    hip_acceleration_x_m_s2: np.ndarray
    hip_acceleration_y_m_s2: np.ndarray
    grf_x_n: np.ndarray
    grf_y_n: np.ndarray
    cop_x_m: np.ndarray
    cop_y_m: np.ndarray
    in_stance: np.ndarray
    events: np.ndarray
    source: str = ''
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        """Convert fields to arrays and check they share one length and finite values."""
        n = len(self.time_s)
        for name in self.array_names():
            value = np.asarray(getattr(self, name))
            if value.shape != (n,):
                raise ValueError(
                    f'GaitTrajectory.{name} has shape {value.shape}, expected ({n},)')
            if value.dtype.kind == 'f' and not np.all(np.isfinite(value)):
                raise ValueError(f'GaitTrajectory.{name} contains NaN or inf')
            setattr(self, name, value)
        if n < 2 or np.any(np.diff(self.time_s) <= 0):
            raise ValueError('GaitTrajectory.time_s must have >= 2 strictly increasing samples')

    @staticmethod
    def array_names():
        """Names of the per-sample array fields, in declaration order."""
        return ('time_s', 'hip_angle_rad', 'hip_velocity_rad_s', 'knee_angle_rad',
                'knee_velocity_rad_s', 'trunk_angle_rad', 'trunk_velocity_rad_s',
                'hip_acceleration_x_m_s2', 'hip_acceleration_y_m_s2', 'grf_x_n', 'grf_y_n',
                'cop_x_m', 'cop_y_m', 'in_stance', 'events')

    @property
    def duration_s(self) -> float:
        """Time span of the trajectory, s."""
        return float(self.time_s[-1] - self.time_s[0])

    @property
    def hip_angle_max_rad(self) -> float:
        """Maximum absolute desired hip angle (eq. 8 normalizer), rad."""
        return float(np.max(np.abs(self.hip_angle_rad)))

    @property
    def knee_angle_max_rad(self) -> float:
        """Maximum absolute desired knee angle (eq. 8 normalizer), rad."""
        return float(np.max(np.abs(self.knee_angle_rad)))

    def inputs_w(self) -> np.ndarray:
        """Exogenous inputs as an (N, NW) array in the order of ``W_NAMES``."""
        return np.column_stack([getattr(self, name) for name in W_NAMES])

    def sample(self, t_s) -> dict:
        """Linearly interpolated values at time(s) ``t_s`` (clamped to the ends).

        Returns a dict of field name to value (float or array); ``in_stance`` and ``events``
        are taken from the nearest earlier sample, not interpolated.
        """
        t = np.asarray(t_s, dtype=float)
        out = {}
        for name in self.array_names()[1:]:
            values = getattr(self, name)
            if name in ('in_stance', 'events'):
                idx = np.clip(np.searchsorted(self.time_s, t, side='right') - 1,
                              0, len(self.time_s) - 1)
                out[name] = values[idx]
            else:
                out[name] = np.interp(t, self.time_s, values)
        return out

    def resample(self, step_s: float) -> 'GaitTrajectory':
        """Return the trajectory resampled on a uniform grid of ``step_s``."""
        t = np.arange(self.time_s[0], self.time_s[-1] + 1e-9, step_s)
        values = self.sample(t)
        return GaitTrajectory(time_s=t, source=self.source, metadata=dict(self.metadata),
                              **values)

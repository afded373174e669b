"""Test fixtures of fes_controller: a tiny stand-in leg and synthetic gait (tests only).

For the node's tests: a private ROS domain per module (``ros_domain``) and the node's inputs of
one instant (``node_inputs``: a gait window and a leg state away from it, so it stimulates).

The stand-in follows the ``fes_model.dynamics.LegModel`` contract (state layout, CasADi function
signatures, ``delay_s`` and ``pole_hz``) with a simple two-link pendulum. It exists so the
optimizer can be tested against a model it does not own and whose answers are known here; the
shipped code always predicts with ``fes_model``.
"""

import casadi as ca
from fes_common.testing import private_ros_domain
from fes_msgs.msg import GaitReference, GaitSample, LegState
import numpy as np
import pytest

from fes_model.gait import GaitTrajectory, NW

GRAVITY_M_S2 = 9.81


class StandinLegModel:
    """Two-link pendulum leg with four torque actuators and second-order activations."""

    NX_MECH = 4
    NX_FULL = 12

    def __init__(self, strength_scale=1.0, delay_s=0.03, pole_hz=2.0):
        self.delay_s = np.full(4, delay_s)
        self.pole_hz = np.full(4, pole_hz)
        max_torque_nm = strength_scale * np.array([146.0, 207.0, 112.0, 210.0])
        x = ca.SX.sym('x', 4)
        a = ca.SX.sym('a', 4)
        w = ca.SX.sym('w', NW)
        m_t, d_t, l_t, j_t = 7.5, 0.186, 0.429, 0.144
        m_s, d_s, j_s = 4.58, 0.261, 0.147
        thigh, thigh_vel, knee, knee_vel = x[0], x[1], x[2], x[3]
        shank = thigh - knee
        shank_vel = thigh_vel - knee_vel
        hip = thigh + w[0]
        hip_vel = thigh_vel + w[1]
        tau_hip = (max_torque_nm[0] * a[0] - max_torque_nm[1] * a[1]
                   - 5.0 * hip - 1.0 * hip_vel)
        tau_knee = (max_torque_nm[2] * a[2] - max_torque_nm[3] * a[3]
                    - 3.0 * knee - 0.4 * knee_vel + 9.207 * ca.exp(-8.594 * knee))
        g_x = -w[2]
        g_y = -GRAVITY_M_S2 - w[3]
        c = ca.cos(knee)
        s = ca.sin(knee)
        mass = ca.vertcat(ca.horzcat(j_t + m_t * d_t ** 2 + m_s * l_t ** 2, m_s * l_t * d_s * c),
                          ca.horzcat(m_s * l_t * d_s * c, j_s + m_s * d_s ** 2))
        q_thigh = ((m_t * d_t + m_s * l_t) * (g_x * ca.cos(thigh) + g_y * ca.sin(thigh))
                   - m_s * l_t * d_s * s * shank_vel ** 2 + tau_hip + tau_knee)
        q_shank = (m_s * d_s * (g_x * ca.cos(shank) + g_y * ca.sin(shank))
                   + m_s * l_t * d_s * s * thigh_vel ** 2 - tau_knee)
        acc = ca.solve(mass, ca.vertcat(q_thigh, q_shank))
        xdot = ca.vertcat(thigh_vel, acc[0], knee_vel, acc[0] - acc[1])
        self.f_mech = ca.Function('f_mech', [x, a, w], [xdot], ['x', 'a', 'w'], ['xdot'])
        xf = ca.SX.sym('x', 12)
        u = ca.SX.sym('u', 4)
        omega = 2 * np.pi * self.pole_hz
        act = xf[4::2]
        act_vel = xf[5::2]
        act_acc = omega ** 2 * (u - act) - 2 * omega * act_vel
        mech_dot = self.f_mech(xf[:4], act, w)
        parts = [mech_dot]
        for i in range(4):
            parts += [act_vel[i], act_acc[i]]
        self.f_full = ca.Function('f_full', [xf, u, w], [ca.vertcat(*parts)],
                                  ['x', 'u', 'w'], ['xdot'])


class StandinPlant:
    """Numeric plant over the stand-in model: RK4 at ``physics_rate_hz`` with a delay buffer."""

    def __init__(self, model, physics_rate_hz=1000.0):
        self.model = model
        self.dt_s = 1.0 / physics_rate_hz
        self.reset()

    def reset(self, thigh_angle_rad=0.0, knee_angle_rad=0.0):
        """Rest at the given angles, no activation, empty delay buffer."""
        self.state = np.zeros(12)
        self.state[0] = thigh_angle_rad
        self.state[2] = knee_angle_rad
        self.time_s = 0.0
        self._queue = []

    def step(self, excitation, w, duration_s):
        """Advance by ``duration_s`` with excitation applied after the model's delay."""
        self._queue.append((self.time_s + float(self.model.delay_s[0]),
                            np.clip(np.asarray(excitation, float), 0, 1)))
        n = int(round(duration_s / self.dt_s))
        for _ in range(n):
            u = np.zeros(4)
            for t_on, value in self._queue:
                if t_on <= self.time_s + 1e-12:
                    u = value
            f = self.model.f_full
            h = self.dt_s
            x = self.state
            k1 = np.asarray(f(x, u, w)).ravel()
            k2 = np.asarray(f(x + h / 2 * k1, u, w)).ravel()
            k3 = np.asarray(f(x + h / 2 * k2, u, w)).ravel()
            k4 = np.asarray(f(x + h * k3, u, w)).ravel()
            self.state = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            self.time_s += h


def synthetic_gait(duration_s=2.4, rate_hz=100.0, cycle_s=1.2):
    """Smooth walking-like hip and knee trajectory with a still trunk and no ground contact."""
    t = np.arange(0.0, duration_s + 1e-9, 1.0 / rate_hz)
    phase = 2 * np.pi * t / cycle_s
    hip = np.deg2rad(8.0 + 14.0 * np.sin(phase))
    hip_vel = np.deg2rad(14.0) * 2 * np.pi / cycle_s * np.cos(phase)
    knee = np.deg2rad(30.0 - 24.0 * np.cos(phase + 0.6))
    knee_vel = np.deg2rad(24.0) * 2 * np.pi / cycle_s * np.sin(phase + 0.6)
    zero = np.zeros_like(t)
    return GaitTrajectory(
        time_s=t, hip_angle_rad=hip, hip_velocity_rad_s=hip_vel, knee_angle_rad=knee,
        knee_velocity_rad_s=knee_vel, trunk_angle_rad=zero, trunk_velocity_rad_s=zero,
        hip_acceleration_x_m_s2=zero, hip_acceleration_y_m_s2=zero, grf_x_n=zero,
        grf_y_n=zero, cop_x_m=zero, cop_y_m=zero, in_stance=np.zeros_like(t, dtype=bool),
        events=np.zeros_like(t, dtype=np.uint8), source='synthetic')


@pytest.fixture(scope='session')
def standin_model():
    """Able-bodied-strength stand-in leg."""
    return StandinLegModel()


@pytest.fixture(scope='session')
def gait():
    """Synthetic smooth gait of two cycles."""
    return synthetic_gait()


@pytest.fixture(scope='module')
def ros_domain():
    """Run the module's tests on a private ROS domain (FES_TEST_DOMAINS), rclpy initialised."""
    with private_ros_domain():
        yield


def _node_inputs(stamp):
    reference = GaitReference(preview_step_s=0.02, hip_angle_max_rad=0.4,
                              knee_angle_max_rad=0.9)
    reference.header.stamp = stamp
    for k in range(31):
        reference.sample.append(GaitSample(time_from_stamp_s=0.02 * k, hip_angle_rad=0.2,
                                           knee_angle_rad=0.4 + 0.01 * k))
    # Away from the reference (knee extended), so the controller stimulates.
    leg = LegState(hip_angle_rad=0.1, thigh_angle_rad=0.1, knee_angle_rad=0.2)
    leg.header.stamp = stamp
    return reference, leg


@pytest.fixture(scope='session')
def node_inputs():
    """Return ``inputs(stamp)``: the node's gait window and leg state stamped ``stamp``."""
    return _node_inputs

"""The paper's leg model (eqs. 1-7) as one definition: CasADi symbolic and NumPy numeric.

Sign conventions and the derivation of the equation of motion: :mod:`fes_model.conventions`.

States and inputs
-----------------
- ``x_mech`` (NX_MECH = 4): thigh angle, thigh velocity, knee angle, knee velocity (rad, rad/s).
- ``x_full`` (NX_FULL = 12): ``x_mech`` then, per muscle i in the suite's order, activation
  ``a_i`` at ``x_full[4 + 2 i]`` and its derivative ``da_i`` at ``x_full[5 + 2 i]``.
- ``a`` (4): activations (the reduced model's control), ``u`` (4): excitations already delayed
  by the transport delay (the delay is a buffer in :mod:`fes_model.plant`, not in the ODE).
- ``w`` (NW = 8): exogenous inputs in the order of :data:`fes_model.gait.W_NAMES`.

One expression builder (:func:`model_terms`) runs on NumPy floats (the numeric path) or CasADi
SX (the symbolic path), so the controller and the plant use the same model.
"""

import math
import os
import tempfile

import casadi as ca
import numpy as np

from fes_model.conventions import (HIP_EXTENSOR, HIP_FLEXOR, KNEE_EXTENSOR, KNEE_FLEXOR,
                                   MUSCLE_JOINT, MUSCLE_SIGN, NUM_MUSCLES)
from fes_model.gait import NW

NX_MECH = 4
NX_FULL = 4 + 2 * NUM_MUSCLES
# The plant's discrete state: x_full then the fitness of each muscle (fatigue, 1 = fresh).
NZ_PLANT = NX_FULL + NUM_MUSCLES

INTEGRATORS = ('rk4', 'rk2')
JIT_OPTIONS = {'jit': True, 'compiler': 'shell', 'jit_name': 'fes_plant',
               'jit_options': {'flags': ['-O3', '-ffast-math'], 'verbose': False}}


def jit_options():
    """Return the JIT options, with the temporary C and object files in a private temp dir."""
    directory = os.path.join(tempfile.gettempdir(), f'fes_model_jit_{os.getuid()}')
    os.makedirs(directory, exist_ok=True)
    opts = dict(JIT_OPTIONS)
    opts['jit_options'] = dict(JIT_OPTIONS['jit_options'], directory=directory)
    return opts


class _NumpyOps:
    sin = staticmethod(math.sin)
    cos = staticmethod(math.cos)
    exp = staticmethod(math.exp)
    fmax = staticmethod(max)
    fmin = staticmethod(min)

    @staticmethod
    def vec(items):
        return np.array([float(v) for v in items])


class _CasadiOps:
    sin = staticmethod(ca.sin)
    cos = staticmethod(ca.cos)
    exp = staticmethod(ca.exp)
    fmax = staticmethod(ca.fmax)
    fmin = staticmethod(ca.fmin)

    @staticmethod
    def vec(items):
        return ca.vertcat(*items)


def _passive(ops, pj, angle, velocity):
    # Terms with a zero coefficient are left out (fewer exponentials in compiled code).
    tau = pj.c5_nm + pj.c6_nm_per_rad * angle - pj.damping_nm_s_per_rad * velocity
    for coeff, rate in ((pj.c1_nm, pj.c2_per_rad), (-pj.c3_nm, pj.c4_per_rad),
                        (pj.c7_nm, pj.c8_per_rad)):
        if coeff != 0.0:
            tau = tau + coeff * ops.exp(rate * angle)
    return tau


def torque_angle_factor(muscle, angle_rad, ops=_NumpyOps):
    """Eq. 5: normalized torque-angle factor ``max(a0 + a1 phi + a2 phi^2, 0)``."""
    return ops.fmax(muscle.a0 + muscle.a1_per_rad * angle_rad
                    + muscle.a2_per_rad2 * angle_rad * angle_rad, 0.0)


def torque_velocity_factor(muscle, shortening_velocity_rad_s, ops=_NumpyOps):
    """Piecewise-linear bounded torque-velocity factor ``clip(1 + b1 v, 0, max_factor)``."""
    return ops.fmin(ops.fmax(1.0 + muscle.b1_s_per_rad * shortening_velocity_rad_s, 0.0),
                    muscle.max_factor)


def model_terms(profile, x, a, w, ops=_NumpyOps):
    """Evaluate every term of the model (eqs. 1-3, 5, 6) for one state.

    Parameters
    ----------
    profile : SubjectProfile
        The subject.
    x : sequence of 4
        Mechanical state (thigh angle, thigh velocity, knee angle, knee velocity).
    a : sequence of 4
        Activations in muscle order.
    w : sequence of 8
        Exogenous inputs in the order of ``W_NAMES``.
    ops : class
        ``_NumpyOps`` (floats) or ``_CasadiOps`` (SX).

    Returns
    -------
    dict
        ``xdot`` (4), ``tau_active`` (2), ``tau_passive`` (2), ``tau_net`` (2),
        ``muscle_torque`` (4), ``tau_grf`` (2, generalised forces of the GRF), as vectors.
    """
    th, thd, k, kd = x[0], x[1], x[2], x[3]
    trunk, trunk_vel, acc_x, acc_y = w[0], w[1], w[2], w[3]
    grf_x, grf_y, cop_x, cop_y = w[4], w[5], w[6], w[7]
    thigh, shank = profile.thigh, profile.shank_foot
    m_t, l_t, d_t, j_t = thigh.mass_kg, thigh.length_m, thigh.com_from_proximal_m, \
        thigh.inertia_com_kg_m2
    m_s, d_s, j_s = shank.mass_kg, shank.com_from_proximal_m, shank.inertia_com_kg_m2
    g = profile.gravity_m_s2

    hip = th + trunk
    hip_vel = thd + trunk_vel
    joint_angle = (hip, k)
    joint_vel = (hip_vel, kd)

    muscle_torque = []
    for i, muscle in enumerate(profile.muscles):
        j = MUSCLE_JOINT[i]
        shortening = MUSCLE_SIGN[i] * joint_vel[j]
        muscle_torque.append(muscle.max_torque_nm * a[i]
                             * torque_angle_factor(muscle, joint_angle[j], ops)
                             * torque_velocity_factor(muscle, shortening, ops))
    tau_act_hip = muscle_torque[HIP_FLEXOR] - muscle_torque[HIP_EXTENSOR]
    tau_act_knee = muscle_torque[KNEE_FLEXOR] - muscle_torque[KNEE_EXTENSOR]
    tau_pas_hip = _passive(ops, profile.hip_passive, hip, hip_vel)
    tau_pas_knee = _passive(ops, profile.knee_passive, k, kd)
    tau_hip = tau_act_hip + tau_pas_hip
    tau_knee = tau_act_knee + tau_pas_knee

    sin_th, cos_th = ops.sin(th), ops.cos(th)
    sin_k, cos_k = ops.sin(k), ops.cos(k)
    # Shank angle s = th - k by the angle-difference identities (fewer trig calls).
    sin_s = sin_th * cos_k - cos_th * sin_k
    cos_s = cos_th * cos_k + sin_th * sin_k

    # Ground reaction force through the Jacobian of the shank point at the CoP.
    knee_x = l_t * sin_th
    knee_y = -l_t * cos_th
    q_hip = cop_x * grf_y - cop_y * grf_x
    q_knee = -((cop_x - knee_x) * grf_y - (cop_y - knee_y) * grf_x)

    m11 = m_t * d_t * d_t + j_t + m_s * (l_t * l_t + d_s * d_s + 2.0 * l_t * d_s * cos_k) + j_s
    m12 = m_s * (d_s * d_s + l_t * d_s * cos_k) + j_s
    m22 = m_s * d_s * d_s + j_s
    h = m_s * l_t * d_s * sin_k
    g_eff = g + acc_y
    # Gravity plus the moving-base term: g sin(phi) -> (g + a_y) sin(phi) + a_x cos(phi).
    grav_th = g_eff * sin_th + acc_x * cos_th
    grav_s = g_eff * sin_s + acc_x * cos_s
    g1 = m_t * d_t * grav_th + m_s * (l_t * grav_th + d_s * grav_s)
    g2 = m_s * d_s * grav_s
    r1 = tau_hip + q_hip - h * (kd * kd - 2.0 * thd * kd) - g1
    r2 = tau_knee + q_knee - h * thd * thd + g2
    det = m11 * m22 - m12 * m12
    thdd = (m22 * r1 + m12 * r2) / det
    kdd = (m12 * r1 + m11 * r2) / det
    return {
        'xdot': ops.vec([thd, thdd, kd, kdd]),
        'tau_active': ops.vec([tau_act_hip, tau_act_knee]),
        'tau_passive': ops.vec([tau_pas_hip, tau_pas_knee]),
        'tau_net': ops.vec([tau_hip, tau_knee]),
        'muscle_torque': ops.vec(muscle_torque),
        'tau_grf': ops.vec([q_hip, q_knee]),
    }


def mechanical_energy(profile, x_mech):
    """Kinetic plus potential energy of the leg with a fixed hip, J (for tests)."""
    th, thd, k, kd = (float(v) for v in x_mech)
    thigh, shank = profile.thigh, profile.shank_foot
    s, sd = th - k, thd - kd
    g = profile.gravity_m_s2
    l_t, d_s = thigh.length_m, shank.com_from_proximal_m
    v_s2 = (l_t * thd) ** 2 + (d_s * sd) ** 2 + 2.0 * l_t * d_s * thd * sd * math.cos(th - s)
    kinetic = 0.5 * (thigh.mass_kg * thigh.com_from_proximal_m ** 2
                     + thigh.inertia_com_kg_m2) * thd ** 2
    kinetic += 0.5 * shank.mass_kg * v_s2 + 0.5 * shank.inertia_com_kg_m2 * sd ** 2
    potential = -g * ((thigh.mass_kg * thigh.com_from_proximal_m + shank.mass_kg * l_t)
                      * math.cos(th) + shank.mass_kg * d_s * math.cos(s))
    return kinetic + potential


def activation_transition(pole_hz, t_s):
    """Exact transition of the critically damped 2nd-order low pass over ``t_s`` (eq. 4).

    Returns the 2x2 matrix E with ``s(t) = E s0 + (I - E) [u, 0]`` for a constant input u,
    s = (a, da).
    """
    om = 2.0 * math.pi * pole_hz
    e = math.exp(-om * t_s)
    return np.array([[e * (1.0 + om * t_s), e * t_s],
                     [-e * om * om * t_s, e * (1.0 - om * t_s)]])


def activation_step_response(pole_hz, t_s):
    """Activation after a unit excitation step at t = 0 from rest (no delay), dimensionless."""
    om = 2.0 * math.pi * pole_hz
    t = np.maximum(np.asarray(t_s, dtype=float), 0.0)
    return 1.0 - np.exp(-om * t) * (1.0 + om * t)


class LegModel:
    """CasADi functions of the model for one subject, built once.

    Attributes
    ----------
    f_mech : casadi.Function
        ``['x', 'a', 'w'] -> ['xdot']``, reduced model with activations as control.
    f_full : casadi.Function
        ``['x', 'u', 'w'] -> ['xdot']``, 12 states, u = delayed excitation.
    control_affine : casadi.Function
        ``['x', 'w'] -> ['P', 'G']`` with ``xdot_mech = P + G @ a`` (eq. 7).
    torques : casadi.Function
        ``['x', 'a', 'w'] -> ['tau_active', 'tau_passive', 'tau_net', 'muscle_torque']``.
    delay_s, pole_hz : numpy.ndarray
        Per muscle transport delay (s) and activation pole frequency (Hz).
    """

    def __init__(self, profile):
        """Build the symbolic functions of ``profile``."""
        self.profile = profile
        self.delay_s = np.array([m.delay_s for m in profile.muscles])
        self.pole_hz = np.array([m.pole_hz for m in profile.muscles])
        self.omega_rad_s = 2.0 * np.pi * self.pole_hz
        x = ca.SX.sym('x', NX_MECH)
        a = ca.SX.sym('a', NUM_MUSCLES)
        w = ca.SX.sym('w', NW)
        terms = model_terms(profile, x, a, w, _CasadiOps)
        self.f_mech = ca.Function('f_mech', [x, a, w], [terms['xdot']],
                                  ['x', 'a', 'w'], ['xdot'])
        self.torques = ca.Function(
            'torques', [x, a, w],
            [terms['tau_active'], terms['tau_passive'], terms['tau_net'],
             terms['muscle_torque']],
            ['x', 'a', 'w'], ['tau_active', 'tau_passive', 'tau_net', 'muscle_torque'])
        xdot0 = ca.substitute(terms['xdot'], a, ca.DM.zeros(NUM_MUSCLES))
        g_mat = ca.jacobian(terms['xdot'], a)
        self.control_affine = ca.Function('control_affine', [x, w], [xdot0, g_mat],
                                          ['x', 'w'], ['P', 'G'])
        xf = ca.SX.sym('x', NX_FULL)
        u = ca.SX.sym('u', NUM_MUSCLES)
        act = xf[4::2]
        dact = xf[5::2]
        mech = self.f_mech(xf[:NX_MECH], act, w)
        om = self.omega_rad_s
        rows = [mech]
        for i in range(NUM_MUSCLES):
            rows.append(dact[i])
            rows.append(om[i] ** 2 * (u[i] - act[i]) - 2.0 * om[i] * dact[i])
        self.f_full = ca.Function('f_full', [xf, u, w], [ca.vertcat(*rows)],
                                  ['x', 'u', 'w'], ['xdot'])
        self._step_cache = {}

    # -- numeric helpers -------------------------------------------------------------------
    def xdot_mech_numeric(self, x_mech, a, w):
        """Mechanical state derivative by the pure NumPy path (no CasADi)."""
        return model_terms(self.profile, x_mech, a, w)['xdot']

    def terms_numeric(self, x_mech, a, w):
        """Every model term by the NumPy path (see :func:`model_terms`)."""
        return model_terms(self.profile, x_mech, a, w)

    def xdot_full_numeric(self, x_full, u, w):
        """Full 12-state derivative by the NumPy path."""
        x_full = np.asarray(x_full, dtype=float)
        out = np.empty(NX_FULL)
        out[:NX_MECH] = self.xdot_mech_numeric(x_full[:NX_MECH], x_full[4::2], w)
        om = self.omega_rad_s
        out[4::2] = x_full[5::2]
        out[5::2] = om ** 2 * (np.asarray(u, dtype=float) - x_full[4::2]) \
            - 2.0 * om * x_full[5::2]
        return out

    @staticmethod
    def hip_angle(x_mech, w):
        """Hip joint angle (thigh relative to trunk, flexion positive), rad."""
        return x_mech[0] + w[0]

    @staticmethod
    def hip_velocity(x_mech, w):
        """Hip joint angular velocity, rad/s."""
        return x_mech[1] + w[1]

    @staticmethod
    def state_from_joint_angles(hip_angle_rad, hip_velocity_rad_s, knee_angle_rad,
                                knee_velocity_rad_s, w=None):
        """Mechanical state from joint angles, given the trunk angle and velocity in ``w``."""
        trunk = 0.0 if w is None else float(w[0])
        trunk_vel = 0.0 if w is None else float(w[1])
        return np.array([hip_angle_rad - trunk, hip_velocity_rad_s - trunk_vel,
                         knee_angle_rad, knee_velocity_rad_s], dtype=float)

    # -- discrete plant step ----------------------------------------------------------------
    def discrete_step(self, dt_s, fatigue=False, integrator='rk4'):
        """One physics step as a casadi.Function ``['z', 'u', 'w'] -> ['z_next']``.

        ``z`` (NZ_PLANT = 16) is x_full followed by the fitness of each muscle. Activation is
        discretised exactly for an input held over the step; the mechanics use RK4 (or the
        explicit midpoint rule, ``integrator='rk2'``) with the exact activation at the stage
        times; effective activation = activation x fitness.
        Fitness (Riener form) is advanced exactly with the activation held at the step start.
        """
        if integrator not in INTEGRATORS:
            raise ValueError(f'unknown integrator {integrator!r}; use one of '
                             + ', '.join(INTEGRATORS))
        key = ('step', float(dt_s), bool(fatigue), integrator)
        if key in self._step_cache:
            return self._step_cache[key]
        z = ca.SX.sym('z', NZ_PLANT)
        u = ca.SX.sym('u', NUM_MUSCLES)
        w = ca.SX.sym('w', NW)
        x = z[:NX_MECH]
        fit = z[NX_FULL:]
        act_states = []
        for t in (0.5 * dt_s, dt_s):
            acts = []
            for i in range(NUM_MUSCLES):
                e = activation_transition(self.pole_hz[i], t)
                a0, da0 = z[4 + 2 * i], z[5 + 2 * i]
                a_t = e[0, 0] * a0 + e[0, 1] * da0 + (1.0 - e[0, 0]) * u[i]
                da_t = e[1, 0] * a0 + e[1, 1] * da0 - e[1, 0] * u[i]
                acts.append((a_t, da_t))
            act_states.append(acts)
        a_start = z[4:NX_FULL:2] * fit
        a_half = ca.vertcat(*[s[0] for s in act_states[0]]) * fit
        a_end = ca.vertcat(*[s[0] for s in act_states[1]]) * fit
        k1 = self.f_mech(x, a_start, w)
        k2 = self.f_mech(x + 0.5 * dt_s * k1, a_half, w)
        if integrator == 'rk2':
            x_next = x + dt_s * k2
        else:
            k3 = self.f_mech(x + 0.5 * dt_s * k2, a_half, w)
            k4 = self.f_mech(x + dt_s * k3, a_end, w)
            x_next = x + dt_s / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        rows = [x_next]
        for i in range(NUM_MUSCLES):
            rows.extend(act_states[1][i])
        if fatigue:
            fat = self.profile.fatigue
            a_c = ca.fmin(ca.fmax(z[4:NX_FULL:2], 0.0), 1.0)
            rate = a_c / fat.fatigue_time_constant_s + (1.0 - a_c) / fat.recovery_time_constant_s
            fit_inf = (a_c * fat.fitness_min / fat.fatigue_time_constant_s
                       + (1.0 - a_c) / fat.recovery_time_constant_s) / rate
            rows.append(fit_inf + (fit - fit_inf) * ca.exp(-rate * dt_s))
        else:
            rows.append(fit)
        step = ca.Function('plant_step', [z, u, w], [ca.vertcat(*rows)],
                           ['z', 'u', 'w'], ['z_next'])
        self._step_cache[key] = step
        return step

    def step_chunk(self, dt_s, n_steps, fatigue=False, jit=None, integrator='rk4'):
        """``n_steps`` physics steps: ``['z0', 'U'(4 x n), 'W'(8 x n)] -> ['Z'(16 x n)]``.

        Compiled with CasADi JIT (gcc) unless ``jit`` is False or the environment variable
        ``FES_MODEL_NO_JIT`` is set; falls back to the CasADi virtual machine when compiling
        fails.
        """
        if jit is None:
            jit = not os.environ.get('FES_MODEL_NO_JIT')
        key = ('chunk', float(dt_s), int(n_steps), bool(fatigue), bool(jit), integrator)
        if key in self._step_cache:
            return self._step_cache[key]
        step = self.discrete_step(dt_s, fatigue, integrator)
        acc = step.mapaccum('plant_chunk', int(n_steps))
        z0 = ca.MX.sym('z0', NZ_PLANT)
        u_seq = ca.MX.sym('U', NUM_MUSCLES, int(n_steps))
        w_seq = ca.MX.sym('W', NW, int(n_steps))
        expr = acc(z0, u_seq, w_seq)
        func = None
        if jit:
            try:
                func = ca.Function(f'plant_chunk_{n_steps}', [z0, u_seq, w_seq], [expr],
                                   ['z0', 'U', 'W'], ['Z'], jit_options())
            except RuntimeError:
                func = None
        if func is None:
            func = ca.Function(f'plant_chunk_{n_steps}', [z0, u_seq, w_seq], [expr],
                               ['z0', 'U', 'W'], ['Z'])
        self._step_cache[key] = func
        return func

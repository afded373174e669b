"""Simulated identification tests: the model with known parameters plus realistic noise.

Used by the tests and to make the example bags in ``bags/simulated/`` (labelled simulated).

- Pendulum: :class:`fes_model.plant.Plant` from a held pose, no stimulation, hip fixed.
- Isometric and stimulation tests: the joint is clamped (the plant has no clamp), so only the
  activation dynamics evolve; they are advanced with the model's exact discretisation
  (:func:`fes_model.dynamics.activation_transition`) behind the plant's transport delay
  (rounded to the physics step), and the torque the dynamometer reads is the model's net joint
  torque (:meth:`LegModel.terms_numeric`, active + passive) plus the gravity moment of the
  segments at the clamped angle.

Noise (defaults; stated as realistic for a lab set-up): angle 0.3 deg RMS (goniometer or
IMU), angular velocity 0.03 rad/s RMS (gyroscope), torque 0.5 N m RMS (dynamometer), white,
sampled at 240 Hz (the paper's gait laboratory rate).
"""

import math
from dataclasses import dataclass

import numpy as np

from fes_model.conventions import MUSCLE_JOINT, NUM_MUSCLES
from fes_model.dynamics import LegModel, activation_transition
from fes_model.identification.recording import Recording, StimulationRecord, hold_values
from fes_model.recruitment import excitation_from_stimulation


@dataclass
class Noise:
    """White measurement noise standard deviations."""

    angle_rad: float = math.radians(0.3)
    velocity_rad_s: float = 0.03
    torque_nm: float = 0.5


NO_NOISE = Noise(0.0, 0.0, 0.0)


def _sample_times(duration_s, rate_hz):
    return np.arange(int(math.floor(duration_s * rate_hz + 1e-9)) + 1) / rate_hz


def simulate_pendulum(profile, hip_angle0_rad=0.9, knee_angle0_rad=0.0, duration_s=5.0,
                      rate_hz=240.0, hold_s=0.5, noise=None, seed=0, plant=None):
    """Drop the leg from a held pose and record the free swing (no stimulation).

    Parameters
    ----------
    profile : SubjectProfile
        The simulated subject (the 'true' parameters).
    hip_angle0_rad, knee_angle0_rad : float
        Pose the leg is held in before the release, rad (trunk upright).
    duration_s : float
        Recording length after the release, s.
    rate_hz : float
        Sample rate of the recording, Hz.
    hold_s : float
        Recorded time before the release (the leg held still), s.
    noise : Noise, optional
        Measurement noise (default :class:`Noise`).
    seed : int
        Noise seed.
    plant : Plant, optional
        A plant of ``profile`` to reuse (compiled once).

    Returns
    -------
    Recording
        Angles and velocities at ``rate_hz``; no torque, no stimulation.
    """
    from fes_model.plant import Plant

    noise = Noise() if noise is None else noise
    plant = plant or Plant(profile)
    physics = plant.physics_rate_hz
    per = int(round(physics / rate_hz))
    if abs(per * rate_hz - physics) > 1e-6 * physics:
        per = None
    w = np.zeros(8)
    x0 = LegModel.state_from_joint_angles(hip_angle0_rad, 0.0, knee_angle0_rad, 0.0, w)
    plant.reset(x_mech=x0)
    n = int(math.floor(duration_s * physics + 1e-9))
    z = plant.advance(np.zeros((NUM_MUSCLES, n)), np.zeros((8, n)))
    t_phys = np.arange(n + 1) / physics
    xs = np.vstack([x0, z[:, :4]])
    t_rec = _sample_times(duration_s, rate_hz)
    x_rec = np.column_stack([np.interp(t_rec, t_phys, xs[:, i]) for i in range(4)])
    n_hold = int(round(hold_s * rate_hz))
    t_all = np.concatenate([np.arange(n_hold) / rate_hz, t_rec + n_hold / rate_hz])
    x_all = np.vstack([np.repeat(x0[None, :], n_hold, axis=0), x_rec])
    rng = np.random.default_rng(seed)
    m = t_all.size
    return Recording(
        time_s=t_all,
        hip_angle=x_all[:, 0] + rng.normal(0.0, noise.angle_rad, m),
        hip_velocity=x_all[:, 1] + rng.normal(0.0, noise.velocity_rad_s, m),
        knee_angle=x_all[:, 2] + rng.normal(0.0, noise.angle_rad, m),
        knee_velocity=x_all[:, 3] + rng.normal(0.0, noise.velocity_rad_s, m),
        trunk_angle=np.zeros(m), source='simulated pendulum test')


def gravity_moment(profile, hip_angle_rad, knee_angle_rad):
    """Generalised gravity forces on (hip, knee) at rest, trunk upright, N m (flexion +)."""
    seg_t, seg_s = profile.thigh, profile.shank_foot
    g = profile.gravity_m_s2
    th, s = hip_angle_rad, hip_angle_rad - knee_angle_rad
    g1 = g * (seg_t.mass_kg * seg_t.com_from_proximal_m * math.sin(th)
              + seg_s.mass_kg * (seg_t.length_m * math.sin(th)
                                 + seg_s.com_from_proximal_m * math.sin(s)))
    g2 = seg_s.mass_kg * g * seg_s.com_from_proximal_m * math.sin(s)
    return -g1, g2


def clamped_response(profile, command_times_s, pulse_width_us, current_ma, frequency_hz,
                     hip_angle_rad, knee_angle_rad, sample_times_s, physics_rate_hz=1000.0):
    """Torque the dynamometer reads with both joints clamped, for delivered stimulation.

    Parameters
    ----------
    profile : SubjectProfile
        The simulated subject.
    command_times_s : array_like (n,)
        Times of the stimulation commands, s (held until the next one).
    pulse_width_us, current_ma : array_like (n, 4)
        Delivered stimulation per muscle.
    frequency_hz : array_like (n,)
        Stimulation frequency, Hz.
    hip_angle_rad, knee_angle_rad : float or array_like (n_samples,)
        Clamped joint angles at the sample times (piecewise constant).
    sample_times_s : array_like
        Times at which the torque is sampled, s.
    physics_rate_hz : float
        Step of the activation simulation, Hz.

    Returns
    -------
    tuple of numpy.ndarray
        ``(hip_torque_nm, knee_torque_nm, activation (n_samples, 4))``.
    """
    model = LegModel(profile)
    dt = 1.0 / physics_rate_hz
    t_end = float(np.max(sample_times_s))
    n = int(math.ceil(t_end / dt)) + 2
    t_grid = np.arange(n) * dt
    cmd = StimulationRecord(command_times_s, pulse_width_us, current_ma, frequency_hz)
    u_cmd = np.array([excitation_from_stimulation(cmd.pulse_width_us[i], cmd.current_ma[i],
                                                  cmd.frequency_hz[i], profile)
                      for i in range(cmd.time_s.size)])
    u_grid = hold_values(t_grid, cmd.time_s, u_cmd)
    delay_steps = np.rint(model.delay_s * physics_rate_hz).astype(int)
    act = np.zeros((n, NUM_MUSCLES))
    for i in range(NUM_MUSCLES):
        e = activation_transition(model.pole_hz[i], dt)
        u_del = np.concatenate([np.zeros(delay_steps[i]), u_grid[:, i]])[:n]
        s = np.zeros(2)
        for step in range(1, n):
            u = u_del[step - 1]
            s = e @ s + np.array([(1.0 - e[0, 0]) * u, -e[1, 0] * u])
            act[step, i] = s[0]
    ts = np.asarray(sample_times_s, dtype=float)
    a_s = np.column_stack([np.interp(ts, t_grid, act[:, i]) for i in range(NUM_MUSCLES)])
    hip = np.broadcast_to(np.asarray(hip_angle_rad, dtype=float), ts.shape)
    knee = np.broadcast_to(np.asarray(knee_angle_rad, dtype=float), ts.shape)
    tau = np.zeros((ts.size, 2))
    w = np.zeros(8)
    for idx in range(ts.size):
        x = np.array([hip[idx], 0.0, knee[idx], 0.0])
        terms = model.terms_numeric(x, a_s[idx], w)
        grav = gravity_moment(profile, hip[idx], knee[idx])
        tau[idx] = np.asarray(terms['tau_net']) + np.asarray(grav)
    return tau[:, 0], tau[:, 1], a_s


def _stim_arrays(times, muscle, pulse_width, current_ma, frequency_hz):
    pw = np.zeros((times.size, NUM_MUSCLES))
    cur = np.zeros((times.size, NUM_MUSCLES))
    pw[:, muscle] = pulse_width
    cur[:, muscle] = np.where(np.asarray(pulse_width) > 0.0, current_ma, 0.0)
    return pw, cur, np.full(times.size, frequency_hz)


def simulate_isometric(profile, muscle, angles_rad, pulse_width_us=500.0, current_ma=None,
                       frequency_hz=None, rest_s=2.0, contraction_s=2.0, other_angle_rad=0.3,
                       rate_hz=240.0, command_rate_hz=50.0, noise=None, seed=0):
    """Isometric test: at each clamped angle rest, then a held contraction of ``muscle``.

    The other joint is clamped at ``other_angle_rad``. Returns a Recording with the measured
    torques and the delivered stimulation (commands at ``command_rate_hz``).
    """
    noise = Noise() if noise is None else noise
    cal = profile.muscles[muscle].recruitment
    current_ma = cal.current_ma if current_ma is None else current_ma
    frequency_hz = cal.frequency_hz if frequency_hz is None else frequency_hz
    joint = MUSCLE_JOINT[muscle]
    period = rest_s + contraction_s
    duration = period * len(angles_rad) + rest_s
    t_cmd = np.arange(int(duration * command_rate_hz)) / command_rate_hz
    on = ((t_cmd % period) >= rest_s) & (t_cmd < period * len(angles_rad))
    pw, cur, freq = _stim_arrays(t_cmd, muscle, np.where(on, pulse_width_us, 0.0), current_ma,
                                 frequency_hz)
    ts = _sample_times(duration - 1.0 / command_rate_hz, rate_hz)
    blk = np.minimum((ts // period).astype(int), len(angles_rad) - 1)
    angle = np.asarray(angles_rad, dtype=float)[blk]
    hip = angle if joint == 0 else np.full(ts.size, other_angle_rad)
    knee = angle if joint == 1 else np.full(ts.size, other_angle_rad)
    tau_h, tau_k, _ = clamped_response(profile, t_cmd, pw, cur, freq, hip, knee, ts)
    return _noisy_clamped(ts, hip, knee, tau_h, tau_k, t_cmd, pw, cur, freq, noise, seed,
                          'simulated isometric test')


def _noisy_clamped(ts, hip, knee, tau_h, tau_k, t_cmd, pw, cur, freq, noise, seed, source):
    rng = np.random.default_rng(seed)
    m = ts.size
    return Recording(
        time_s=ts, hip_angle=hip + rng.normal(0.0, noise.angle_rad, m),
        hip_velocity=rng.normal(0.0, noise.velocity_rad_s, m),
        knee_angle=knee + rng.normal(0.0, noise.angle_rad, m),
        knee_velocity=rng.normal(0.0, noise.velocity_rad_s, m), trunk_angle=np.zeros(m),
        hip_torque=tau_h + rng.normal(0.0, noise.torque_nm, m),
        knee_torque=tau_k + rng.normal(0.0, noise.torque_nm, m),
        stimulation=StimulationRecord(t_cmd, pw, cur, freq), source=source)


def ramp_step_protocol(max_pulse_width_us=500.0, step_levels_us=(200.0, 300.0, 400.0),
                       step_s=1.5, rest_s=1.5, ramp_s=6.0, command_rate_hz=50.0):
    """Pulse-width protocol: rest, steps to each level with rests, then a ramp 0 -> max.

    Returns ``(command_times_s, pulse_width_us)``.
    """
    parts_t, parts_pw = [], []
    t = 0.0
    dt = 1.0 / command_rate_hz

    def add(duration, value_fn):
        nonlocal t
        k = int(round(duration * command_rate_hz))
        times = t + np.arange(k) * dt
        parts_t.append(times)
        parts_pw.append(value_fn(np.arange(k) / max(k, 1)))
        t += k * dt

    add(rest_s, lambda s: np.zeros_like(s))
    for level in step_levels_us:
        add(step_s, lambda s, level=level: np.full_like(s, level))
        add(rest_s, lambda s: np.zeros_like(s))
    add(ramp_s, lambda s: s * max_pulse_width_us)
    add(1.0, lambda s: np.full_like(s, max_pulse_width_us))
    add(rest_s, lambda s: np.zeros_like(s))
    return np.concatenate(parts_t), np.concatenate(parts_pw)


def simulate_stimulation_test(profile, muscle, joint_angle_rad=1.0, other_angle_rad=0.3,
                              protocol=None, current_ma=None, frequency_hz=None,
                              rate_hz=240.0, noise=None, seed=0):
    """Ramps and steps of pulse width to ``muscle`` at a clamped angle; torque recorded."""
    noise = Noise() if noise is None else noise
    cal = profile.muscles[muscle].recruitment
    current_ma = cal.current_ma if current_ma is None else current_ma
    frequency_hz = cal.frequency_hz if frequency_hz is None else frequency_hz
    t_cmd, pw_levels = protocol if protocol is not None else ramp_step_protocol()
    pw, cur, freq = _stim_arrays(t_cmd, muscle, pw_levels, current_ma, frequency_hz)
    ts = _sample_times(float(t_cmd[-1]), rate_hz)
    joint = MUSCLE_JOINT[muscle]
    hip = np.full(ts.size, joint_angle_rad if joint == 0 else other_angle_rad)
    knee = np.full(ts.size, joint_angle_rad if joint == 1 else other_angle_rad)
    tau_h, tau_k, _ = clamped_response(profile, t_cmd, pw, cur, freq, hip, knee, ts)
    return _noisy_clamped(ts, hip, knee, tau_h, tau_k, t_cmd, pw, cur, freq, noise, seed,
                          'simulated stimulation ramp/step test')

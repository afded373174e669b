"""Offline closed loop and whole-trial optimal control (pure, no ROS).

- :func:`run_closed_loop`: the numeric plant (``fes_model.plant.Plant``, one subject profile)
  driven by the MPC (:class:`fes_controller.controller.MpcController`, possibly another
  profile: model mismatch) over a gait trajectory; full time series and metrics.
- :func:`solve_whole_trial`: the paper's formulation, one optimal control problem over the
  whole trajectory with the same cost, model, discretisation and delay (IPOPT), replayed open
  loop on the plant to give its metrics on the same footing as the closed loop.
"""

from dataclasses import replace
import math
import time

import numpy as np

from fes_model.dynamics import LegModel
from fes_model.gait import NW
from fes_model.plant import PlannedInput, Plant, StaleInputPolicy
from fes_model.profile import load_profile, SubjectProfile

from .controller import MpcController, STATUS_OK
from .metrics import compute_metrics, feasibility_verdict
from .ocp import IpoptSolver, MpcSettings, NU, PredictionModel, ProblemData


def _profile(value):
    if isinstance(value, (SubjectProfile, LegModel)):
        return value
    return load_profile(value)


def _leg_model(value):
    value = _profile(value)
    return value if isinstance(value, LegModel) else LegModel(value)


def _interp_w(trajectory, times):
    w_all = trajectory.inputs_w()
    return np.column_stack([np.interp(times, trajectory.time_s, w_all[:, j])
                            for j in range(NW)])


def _settings(settings, options):
    settings = settings or MpcSettings()
    known = set(MpcSettings.__dataclass_fields__)
    unknown = set(options) - known
    if unknown:
        raise TypeError(f'unknown option(s) {sorted(unknown)}; known: {sorted(known)}')
    return replace(settings, **options).validate()


def initial_state(trajectory):
    """Mechanical state at the trajectory's first sample (desired angles and velocities)."""
    w0 = trajectory.inputs_w()[0]
    return LegModel.state_from_joint_angles(
        trajectory.hip_angle_rad[0], trajectory.hip_velocity_rad_s[0],
        trajectory.knee_angle_rad[0], trajectory.knee_velocity_rad_s[0], w0)


def run_closed_loop(plant_profile, controller_profile, trajectory, duration_s=None,
                    physics_rate_hz=1000.0, settings=None, controller=None, plant=None,
                    stall=None, command_delay_s=0.0, seed=0, **options):
    """Run the MPC against the numeric plant over ``trajectory``.

    Parameters
    ----------
    plant_profile, controller_profile : str, SubjectProfile or LegModel
        The simulated subject and the controller's model of it ('able_bodied',
        'paraplegic_t10', a path, or a profile); different profiles give model mismatch.
    trajectory : GaitTrajectory
        Desired hip and knee angles and the gait inputs.
    duration_s : float, optional
        Length of the run (default: the whole trajectory less one horizon step).
    physics_rate_hz : float
        Plant physics rate, Hz.
    settings : MpcSettings, optional
        Base settings; keyword ``options`` (any MpcSettings field: solver, model,
        horizon_steps, step_s, lambda1, lambda2, ...) override them.
    controller, plant : optional
        Prebuilt MpcController / Plant to reuse (their profiles are then ignored).
    stall : dict, optional
        A controller stall: ``start_s`` (trial time of its start), ``duration_s`` and
        ``plan_hold_max_s``. The control steps in it are skipped; the plant gets what the
        receivers of the commands give it (:class:`fes_model.plant.PlannedInput`: the plan
        sent with the last command for up to ``plan_hold_max_s``, then the stale policy,
        ``input_timeout_s`` 0.1 s and decay 0.05 s as shipped); the next step accounts for the
        missed ones (:meth:`MpcController.elapse`).
    command_delay_s : float or (float, float)
        How late each control step's input reaches the plant, s: the plant keeps the input of
        the step before for that long (the command path across processes: the controller's
        solve, two DDS hops and the bridge, 2-15 ms on the development machines). A pair
        draws it uniformly per step from ``[lo, hi]`` (the path's jitter), with ``seed``.
        The model's own assumption is ``command_latency_s`` (an MpcSettings field).
    seed : int
        Seed of those draws.
    **options
        MpcSettings fields.

    Returns
    -------
    dict
        Time series at the control samples (``time_s``, ``hip_des``, ``hip``, ``knee_des``,
        ``knee``, ``excitation`` (n, 4), ``activation`` (n, 4), ``solve_time_s``, ``status``,
        ``predicted_cost``), ``metrics`` (:func:`fes_controller.metrics.compute_metrics`),
        ``verdict``, ``wall_time_s``, ``realtime_factor`` and ``settings``.
    """
    if controller is None:
        controller = MpcController(_leg_model(controller_profile),
                                   _settings(settings, options))
    else:
        controller.reset()
    s = controller.settings
    if plant is None:
        plant = Plant(_profile(plant_profile), physics_rate_hz=physics_rate_hz)
    h = s.step_s
    n_h = s.horizon_steps
    t0 = float(trajectory.time_s[0])
    total = trajectory.duration_s if duration_s is None else float(duration_s)
    n_steps = int(math.floor(total / h + 1e-9))
    if n_steps < 1:
        raise ValueError(f'duration {total} s is shorter than one control step ({h} s)')
    hip_max, knee_max = trajectory.hip_angle_max_rad, trajectory.knee_angle_max_rad
    plant.reset(x_mech=initial_state(trajectory), time_s=t0)
    per = int(round(h * plant.physics_rate_hz))
    out = {key: [] for key in ('time_s', 'hip_des', 'hip', 'knee_des', 'knee', 'excitation',
                               'activation', 'solve_time_s', 'status', 'predicted_cost')}
    wall = time.perf_counter()
    # Every sample's horizon inputs and every physics step's gait inputs, interpolated at once
    # (the same times as sample by sample: t_k + h j and t_k + j dt).
    t_k = t0 + np.arange(n_steps) * h
    times = t_k[:, None] + h * np.arange(n_h + 1)
    w_all = _interp_w(trajectory, times.ravel()).reshape(n_steps, n_h + 1, NW)
    ref_all = np.stack([np.interp(times, trajectory.time_s, trajectory.hip_angle_rad),
                        np.interp(times, trajectory.time_s, trajectory.knee_angle_rad)], axis=2)
    t_phys = t_k[:, None] + np.arange(per) * plant.dt_s
    w_phys = _interp_w(trajectory, t_phys.ravel()).reshape(n_steps, per, NW).transpose(0, 2, 1)
    stalled = np.zeros(n_steps, dtype=bool)
    received = None
    if stall is not None:
        first = int(round(stall['start_s'] / h))
        stalled[first + 1:first + 1 + int(round(stall['duration_s'] / h))] = True
        received = PlannedInput(StaleInputPolicy(0.1, 0.05), stall['plan_hold_max_s'])
    delay = _command_delays(command_delay_s, n_steps, plant.dt_s, per, seed)
    held = np.zeros(NU)        # the input in force at the end of the last step

    def advance(u, k):
        """Advance the plant over control step ``k`` with ``u`` (4, per), come late."""
        nonlocal held
        u = np.array(u, dtype=float)
        u[:, :delay[k]] = held[:, None]
        held = u[:, -1].copy()
        plant.advance(u, w_phys[k])

    missed = 0
    for k in range(n_steps):
        w_h = w_all[k]
        ref = ref_all[k]
        x_mech = plant.x_mech
        if stalled[k]:
            missed += 1
            advance(_received(received, t_k[k], h, per), k)
            continue
        if missed:
            controller.elapse(missed, x_mech, w_h[0], w_h[1],
                              int(stall['plan_hold_max_s'] / h + 1e-9))
            missed = 0
        step = controller.step(x_mech, w_h, ref[1:], (hip_max, knee_max), ref[0])
        out['time_s'].append(t_k[k])
        out['hip_des'].append(ref[0, 0])
        out['knee_des'].append(ref[0, 1])
        out['hip'].append(x_mech[0] + w_h[0, 0])
        out['knee'].append(x_mech[2])
        out['excitation'].append(step.excitation)
        out['activation'].append(plant.activation)
        out['solve_time_s'].append(step.result.solve_time_s if step.result else 0.0)
        out['status'].append(step.status)
        out['predicted_cost'].append(step.result.cost_total if step.result else np.nan)
        if received is not None:
            received.command(step.excitation, k, t_k[k])
            if step.plan is not None:
                received.offer_plan(k, h, len(step.plan), step.plan.ravel())
        advance(np.repeat(step.excitation[:, None], per, axis=1), k)
    wall = time.perf_counter() - wall
    series = {key: np.asarray(value) for key, value in out.items()}
    metrics = compute_metrics(series['time_s'], series['hip_des'], series['hip'],
                              series['knee_des'], series['knee'], series['excitation'],
                              hip_max=hip_max, knee_max=knee_max, lambda1=s.lambda1,
                              lambda2=s.lambda2)
    series.update({
        'metrics': metrics, 'verdict': feasibility_verdict(metrics), 'wall_time_s': wall,
        'realtime_factor': n_steps * h / wall if wall > 0 else float('inf'),
        'settings': s,
        'failures': int(np.sum(series['status'] != STATUS_OK)),
    })
    return series


def _command_delays(command_delay_s, n_steps, dt_s, n_physics, seed):
    """Physics steps each control step's input comes late by (see run_closed_loop), (n,)."""
    lo, hi = ((command_delay_s, command_delay_s) if np.isscalar(command_delay_s)
              else (float(command_delay_s[0]), float(command_delay_s[1])))
    if not (0.0 <= lo <= hi <= n_physics * dt_s):
        raise ValueError(f'command_delay_s {command_delay_s!r} must be within one control '
                         f'step, 0-{n_physics * dt_s:g} s, low to high')
    seconds = (np.full(n_steps, lo) if hi == lo else
               np.random.default_rng(seed).uniform(lo, hi, n_steps))
    return np.rint(seconds / dt_s).astype(int)


def _received(received, t_s, step_s, n_physics):
    """Excitation per physics step (4, n) over one control step, as a receiver gives it."""
    u = np.zeros((NU, n_physics))
    start = 0
    t = t_s
    for excitation, piece_s in received.pieces(t_s, step_s):
        t += piece_s
        end = min(n_physics, int(round((t - t_s) * n_physics / step_s)))
        u[:, start:end] = np.asarray(excitation)[:, None]
        start = max(start, end)
    u[:, start:] = received.value(t_s + step_s)[:, None]
    return u


def solve_whole_trial(profile, trajectory, duration_s=None, plant_profile=None,
                      physics_rate_hz=1000.0, settings=None, **options):
    """One optimal control problem over the whole trajectory (the paper's formulation).

    Same cost (eq. 8), model, step and delay as the MPC, solved by IPOPT over
    ``duration_s / step_s`` steps from the trajectory's initial state with no commands before
    the start; the optimal excitation is then replayed open loop on the plant.

    Parameters
    ----------
    profile : str, SubjectProfile or LegModel
        The model the optimum is computed with.
    trajectory : GaitTrajectory
        Desired angles and gait inputs.
    duration_s : float, optional
        Length (default: the whole trajectory).
    plant_profile : optional
        Plant of the replay (default: ``profile``).
    physics_rate_hz : float
        Plant physics rate of the replay, Hz.
    settings : MpcSettings, optional
        Base settings (model, step, weights, substeps); ``options`` override fields.
    **options
        MpcSettings fields.

    Returns
    -------
    dict
        ``time_s``, ``excitation`` (n, 4), predicted ``hip``/``knee``, ``objective`` (the
        optimum's eq. 8 value), ``return_status``, ``solve_time_s``, and ``replay`` with the
        plant's time series, ``metrics`` and ``verdict`` on the control samples.
    """
    s = _settings(settings, options)
    leg = _leg_model(profile)
    h = s.step_s
    t0 = float(trajectory.time_s[0])
    total = trajectory.duration_s if duration_s is None else float(duration_s)
    n = int(math.floor(total / h + 1e-9))
    model = PredictionModel.from_leg_model(leg, s.model, h, s.substeps, s.command_latency_s)
    whole = replace(s, horizon_steps=n, solver='ipopt',
                    ipopt_max_iter=max(s.ipopt_max_iter, 1000))
    solver = IpoptSolver(model, whole)
    times = t0 + h * np.arange(n + 1)
    w = _interp_w(trajectory, times)
    ref = np.column_stack([np.interp(times, trajectory.time_s, trajectory.hip_angle_rad),
                           np.interp(times, trajectory.time_s, trajectory.knee_angle_rad)])
    x0 = np.zeros(model.nx)
    x0[:4] = initial_state(trajectory)
    data = ProblemData(x0=x0, past_excitation=np.zeros((NU, model.max_delay)), w=w,
                       reference=ref[1:], angle_max_rad=(trajectory.hip_angle_max_rad,
                                                         trajectory.knee_angle_max_rad))
    x_guess = np.tile(x0, (n + 1, 1))
    x_guess[:, 0] = ref[:, 0] - w[:, 0]
    x_guess[:, 2] = ref[:, 1]
    result = solver.solve(data, np.full((n, NU), 0.05), x_guess)
    replay_plant = Plant(_profile(plant_profile or profile), physics_rate_hz=physics_rate_hz)
    replay_plant.reset(x_mech=initial_state(trajectory), time_s=t0)
    per = int(round(h * replay_plant.physics_rate_hz))
    hip, knee = [], []
    for k in range(n):
        x = replay_plant.x_mech
        hip.append(x[0] + w[k, 0])
        knee.append(x[2])
        t_phys = times[k] + np.arange(per) * replay_plant.dt_s
        replay_plant.advance(np.repeat(result.excitation[k][:, None], per, axis=1),
                             _interp_w(trajectory, t_phys).T)
    metrics = compute_metrics(times[:n], ref[:n, 0], hip, ref[:n, 1], knee, result.excitation,
                              hip_max=trajectory.hip_angle_max_rad,
                              knee_max=trajectory.knee_angle_max_rad, lambda1=s.lambda1,
                              lambda2=s.lambda2)
    return {
        'time_s': times[:n], 'excitation': result.excitation,
        'hip': result.states[:, 0] + w[:, 0], 'knee': result.states[:, 2],
        'objective': result.cost_total, 'success': result.success,
        'return_status': result.return_status, 'iterations': result.iterations,
        'solve_time_s': result.solve_time_s,
        'replay': {'hip': np.asarray(hip), 'knee': np.asarray(knee), 'metrics': metrics,
                   'verdict': feasibility_verdict(metrics)},
    }

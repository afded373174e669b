"""Benchmarks of fes_controller (``make bench`` calls :func:`run_benchmarks`).

Solve times per control step of the fast path (real-time iteration) and of IPOPT on the same
problems (those met by the fast controller in its closed loop on the real gait, so both solve
exactly the same horizon problems with the same warm start), for the full (12-state) and the
reduced (4-state) model (on the same problems from the mechanical state), horizon 25 x 20 ms;
closed-loop tracking of both subjects; the MPC's
closed-loop cost over the whole-trial optimum's (able-bodied, same cost and model).

``controller_solve_p99_offline_paced_ms``: the same warm problems as ``mpc_fast_full_*``, one
every 20 ms with the process idle in between (the loop's cadence, no ROS, idle CPUs polling as
the loop runs them: :func:`fes_common.realtime.low_latency_idle`); back to back the solver's data
stays in the caches, at the loop's cadence it does not.

``offline_loop_realtime_factor``: simulated seconds per wall second of the offline closed loop
(MPC and 1 kHz plant in one thread, able-bodied, the whole reference gait).
``new_subject_first_solve_s``: with the model structure built (the able-bodied loop ran), the
time from a never-seen subject profile (every muscle's strength scaled by a random factor) to
its first MPC solve: its model, controller and plant, and the first control step (a cold start,
10 Gauss-Newton iterations). Nothing is compiled: the subject is an input of the code.
"""

import argparse
from dataclasses import replace
import json
import time

from fes_common.realtime import low_latency_idle
from fes_model.dynamics import LegModel
from fes_model.gait_reference import load_reference_gait
from fes_model.profile import load_profile
import numpy as np

from fes_model.plant import Plant
from fes_model.profile import scaled_profile

from .controller import MpcController, STATUS_OK
from .ocp import FastSolver, IpoptSolver, MpcSettings, PredictionModel
from .offline import _interp_w, initial_state, run_closed_loop, solve_whole_trial


class _Capture:
    """Solver wrapper recording every problem and warm start it is given, and its iterations."""

    def __init__(self, inner):
        self.inner = inner
        self.problems = []
        self.iterations = []

    def solve(self, data, u_guess, x_guess=None, cold=False, previous_cost=None):
        self.problems.append((data, np.array(u_guess), None if x_guess is None
                              else np.array(x_guess), cold))
        result = self.inner.solve(data, u_guess, x_guess, cold, previous_cost)
        self.iterations.append(int(result.iterations))
        return result


def _percentiles_ms(times_s):
    arr = np.asarray(times_s, dtype=float) * 1e3
    return float(np.median(arr)), float(np.percentile(arr, 99))


def _loop(subject, kind, trajectory, duration_s):
    ctrl = MpcController(LegModel(load_profile(subject)), MpcSettings(model=kind))
    capture = _Capture(ctrl.solver)
    ctrl.solver = capture
    run = run_closed_loop(subject, None, trajectory, duration_s=duration_s, controller=ctrl)
    return run, capture, ctrl


def _reduced(problems):
    """Return the same problems for the 4-state model (from the mechanical state alone)."""
    return [(replace(data, x0=data.x0[:4]), guess, None if x_guess is None else
             x_guess[:, :4], cold) for data, guess, x_guess, cold in problems]


def _warm(problems, count=None):
    """Return the warm-started problems (``count`` of them evenly spread; all when None)."""
    warm = [p for p in problems if not p[3]]
    idx = np.arange(len(warm)) if count is None else np.unique(
        np.linspace(0, len(warm) - 1, count).astype(int))
    return [warm[i] for i in idx]


def _solve_times(solver, problems, count=None):
    """Solve times (s) of ``solver`` on warm-started problems (``count`` evenly spread)."""
    return [solver.solve(data, u, x).solve_time_s for data, u, x, _ in _warm(problems, count)]


def _paced_solve_times(solver, problems, period_s=0.02, count=None):
    """Solve times (s) of the warm problems, one every ``period_s`` (idle in between)."""
    times = []
    with low_latency_idle():
        due = time.monotonic()
        for data, u, x, _ in _warm(problems, count):
            due += period_s
            time.sleep(max(0.0, due - time.monotonic()))
            times.append(solver.solve(data, u, x).solve_time_s)
    return times


# A previous cost below zero puts every warm start above the tail-recovery threshold
# (TAIL_RECOVERY_FACTOR * previous + TAIL_RECOVERY_MARGIN < 0 <= any cost): the solver then
# runs its recovery schedule (4 Gauss-Newton iterations) on the problem.
_ALWAYS_RECOVER = -1.0


def _recovery_solve_times(solver, problems, count=None):
    """Solve times (s) of the warm problems with the tail recovery forced on each.

    Only solves that ran more than one iteration count (a recovery can stop early when a step
    is not accepted); none at all means the threshold no longer works as described above.
    """
    results = [solver.solve(data, u, x, previous_cost=_ALWAYS_RECOVER)
               for data, u, x, _ in _warm(problems, count)]
    times = [r.solve_time_s for r in results if r.iterations > 1]
    if not times:
        raise RuntimeError('no forced tail recovery ran more than one iteration: the recovery '
                           'threshold of FastSolver changed; update _ALWAYS_RECOVER')
    return times


def new_subject_first_solve_s(trajectory, rng=None):
    """Seconds from a never-seen profile to its first MPC solve (structure already built)."""
    rng = rng or np.random.default_rng()
    start = time.perf_counter()
    subject = scaled_profile(load_profile('able_bodied'), torque_scale=rng.uniform(0.5, 0.9),
                             name='never_seen')
    controller = MpcController(LegModel(subject), MpcSettings())
    Plant(subject)
    n, h = controller.horizon_steps, controller.settings.step_s
    times = trajectory.time_s[0] + h * np.arange(n + 1)
    reference = np.column_stack([np.interp(times, trajectory.time_s, trajectory.hip_angle_rad),
                                 np.interp(times, trajectory.time_s,
                                           trajectory.knee_angle_rad)])
    step = controller.step(initial_state(trajectory), _interp_w(trajectory, times),
                           reference[1:], (trajectory.hip_angle_max_rad,
                                           trajectory.knee_angle_max_rad), reference[0])
    elapsed = time.perf_counter() - start
    if step.status != STATUS_OK:
        raise RuntimeError(f'the first solve of the new subject failed: {step.status_text}')
    return elapsed


def run_benchmarks(quick=False):
    """Run the benchmarks; returns {figure: {'value': float, 'unit': str}}."""
    gait = load_reference_gait()
    duration = 1.2 if quick else gait.duration_s - 0.02
    n_ipopt = 6 if quick else 30
    out = {}
    able, cap_full, ctrl_full = _loop('able_bodied', 'full', gait, duration)
    warm_fast = [t for t, s in zip(able['solve_time_s'], cap_full.problems) if not s[3]]
    p50, p99 = _percentiles_ms(warm_fast)
    out['mpc_fast_full_p50_ms'] = {'value': p50, 'unit': 'ms'}
    out['mpc_fast_full_p99_ms'] = {'value': p99, 'unit': 'ms'}
    # The node's solver and horizon (fast, full, 25 steps), offline: the reference of the
    # loop benchmark's controller_solve_p99_ros_ms (solves inside ROS, same bench run).
    out['controller_solve_p99_offline_ms'] = {'value': p99, 'unit': 'ms'}
    # The same by kind of solve, as the loop benchmark splits the solves inside ROS: the
    # real-time iteration (one Gauss-Newton iteration) and the tail recovery (four; forced
    # here on the same warm problems, since the offline loop seldom needs one), with the share
    # of warm solves that recovered.
    warm_iterations = np.array([n for n, s in zip(cap_full.iterations, cap_full.problems)
                                if not s[3]])
    one = [t for t, n in zip(warm_fast, warm_iterations) if n == 1]
    out['controller_solve_one_iteration_p99_offline_ms'] = {
        'value': _percentiles_ms(one)[1], 'unit': 'ms'}
    out['controller_solve_tail_recovery_share_offline'] = {
        'value': float(100.0 * np.mean(warm_iterations > 1)), 'unit': '% of solves'}
    out['controller_solve_tail_recovery_p50_offline_ms'] = {
        'value': _percentiles_ms(_recovery_solve_times(cap_full.inner, cap_full.problems,
                                                       10 if quick else 60))[0],
        'unit': 'ms'}
    out['controller_solve_p99_offline_paced_ms'] = {
        'value': _percentiles_ms(_paced_solve_times(cap_full.inner, cap_full.problems,
                                                    count=30 if quick else 200))[1],
        'unit': 'ms'}
    ipopt_full = IpoptSolver(ctrl_full.prediction, MpcSettings(solver='ipopt'))
    p50, p99 = _percentiles_ms(_solve_times(ipopt_full, cap_full.problems, n_ipopt))
    out['mpc_ipopt_full_p50_ms'] = {'value': p50, 'unit': 'ms'}
    out['mpc_ipopt_full_p99_ms'] = {'value': p99, 'unit': 'ms'}
    # The 4-state model is timed on the same closed-loop problems (its own closed loop does
    # not track: it ignores the activation lag; see the report).
    reduced = PredictionModel.from_leg_model(ctrl_full.leg_model, 'reduced', 0.02,
                                             ctrl_full.settings.substeps)
    problems = _reduced(cap_full.problems)
    fast_red = FastSolver(reduced, MpcSettings(model='reduced'))
    out['mpc_fast_reduced_p99_ms'] = {
        'value': _percentiles_ms(_solve_times(fast_red, problems))[1], 'unit': 'ms'}
    ipopt_red = IpoptSolver(reduced, MpcSettings(model='reduced', solver='ipopt'))
    out['mpc_ipopt_reduced_p99_ms'] = {
        'value': _percentiles_ms(_solve_times(ipopt_red, problems, n_ipopt))[1], 'unit': 'ms'}
    whole = solve_whole_trial('able_bodied', gait, duration_s=duration)
    out['mpc_cost_ratio_to_whole_trial'] = {
        'value': float(able['metrics']['cost_total'] / whole['objective']), 'unit': 'ratio'}
    out['able_bodied_rms_hip_deg'] = {'value': able['metrics']['rms_hip_deg'], 'unit': 'deg'}
    out['able_bodied_rms_knee_deg'] = {'value': able['metrics']['rms_knee_deg'],
                                       'unit': 'deg'}
    para = run_closed_loop('paraplegic_t10', 'paraplegic_t10', gait, duration_s=duration)
    out['paraplegic_t10_rms_hip_deg'] = {'value': para['metrics']['rms_hip_deg'],
                                         'unit': 'deg'}
    out['paraplegic_t10_rms_knee_deg'] = {'value': para['metrics']['rms_knee_deg'],
                                          'unit': 'deg'}
    out['offline_loop_realtime_factor'] = {'value': float(able['realtime_factor']),
                                           'unit': 'x real time'}
    out['new_subject_first_solve_s'] = {'value': new_subject_first_solve_s(gait), 'unit': 's'}
    return out


def main(argv=None):
    """Print the benchmark figures as JSON (``--quick`` for a short run)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='short run (one gait cycle)')
    args = parser.parse_args(argv)
    start = time.perf_counter()
    figures = run_benchmarks(quick=args.quick)
    print(json.dumps(figures, indent=2))
    print(f'# {time.perf_counter() - start:.1f} s')


if __name__ == '__main__':
    main()

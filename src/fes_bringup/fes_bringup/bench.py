"""Run every benchmark of the suite and write ``bench/results.json`` (``make bench``).

Each package contributes a ``run_benchmarks(quick=False) -> {figure: {'value', 'unit'}}``
function; this module calls them in one process run, so ratios between figures are comparable,
prints a table and writes the figures with the machine, versions and date of the run.
"""

import argparse
import datetime
import json
import math
from pathlib import Path
import sys
import time
import traceback

from fes_bags import bench as bags_bench
from fes_controller import bench as controller_bench
from fes_model import bench as model_bench
from fes_stimulator_bridge import bench as bridge_bench

from fes_bringup import atlas_bench, loop_bench, stall_bench
from fes_bringup.machine import machine_info

# (module, description) in the order they run; each has run_benchmarks(quick=False).
BENCH_MODULES = (
    (model_bench, 'plant'),
    (controller_bench, 'controller'),
    (bridge_bench, 'stimulator bridge'),
    (bags_bench, 'recorder and player'),
    (loop_bench, 'closed loop across processes, and in one process'),
    (stall_bench, 'closed loop with a 300 ms controller stall'),
    (atlas_bench, 'feasibility atlas on Dask'),
)


def run_all(quick=False, only=None):
    """Run the benchmarks; return (figures, errors, durations)."""
    figures, errors, durations = {}, {}, {}
    for module, label in BENCH_MODULES:
        module_name = module.__name__
        if only and not any(o in module_name for o in only):
            continue
        print(f'[bench] {label} ({module_name}) ...', flush=True)
        start = time.monotonic()
        try:
            result = module.run_benchmarks(quick=quick)
            for name, fig in result.items():
                figures[name] = {'value': float(fig['value']), 'unit': str(fig['unit'])}
        except Exception as exc:  # noqa: BLE001 - a failing benchmark is reported, not fatal
            errors[module_name] = f'{type(exc).__name__}: {exc}'
            traceback.print_exc()
        durations[module_name] = round(time.monotonic() - start, 2)
    figures.update(solve_ratios(figures))
    return figures, errors, durations


# (ROS figure, offline figure, ratio figure). The issue-16 goal: p99 of all solves inside ROS
# at most 1.5 times the offline one (both from this one run); the same against the offline
# solves at the loop's cadence (what ROS adds beyond it); and kind by kind, the same work on
# both sides (the real-time iteration's p99, the tail recovery's median).
SOLVE_RATIOS = (
    ('controller_solve_p99_ros_ms', 'controller_solve_p99_offline_ms',
     'controller_solve_p99_ros_over_offline'),
    ('controller_solve_p99_ros_ms', 'controller_solve_p99_offline_paced_ms',
     'controller_solve_p99_ros_over_offline_paced'),
    ('controller_solve_one_iteration_p99_ros_ms', 'controller_solve_one_iteration_p99_offline_ms',
     'controller_solve_one_iteration_p99_ros_over_offline'),
    ('controller_solve_tail_recovery_p50_ros_ms', 'controller_solve_tail_recovery_p50_offline_ms',
     'controller_solve_tail_recovery_p50_ros_over_offline'),
)


def solve_ratios(figures):
    """Return the ratios of :data:`SOLVE_RATIOS` whose two figures are there (and finite)."""
    out = {}
    for ros_name, offline_name, ratio_name in SOLVE_RATIOS:
        ros, offline = figures.get(ros_name), figures.get(offline_name)
        if (ros and offline and offline['value'] > 0.0
                and math.isfinite(ros['value']) and math.isfinite(offline['value'])):
            out[ratio_name] = {'value': ros['value'] / offline['value'], 'unit': 'ratio'}
    return out


def main(argv=None) -> int:
    """Command line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='short runs (smoke test)')
    parser.add_argument('--only', nargs='*', help='run only modules whose name contains these')
    parser.add_argument('--output', default='bench/results.json', help='results file')
    args = parser.parse_args(argv)
    figures, errors, durations = run_all(args.quick, args.only)
    results = {
        'date': datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds'),
        'quick': args.quick,
        'machine': machine_info(),
        'figures': figures,
        'errors': errors,
        'durations_s': durations,
    }
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2, sort_keys=True) + '\n')
    width = max([len(k) for k in figures] + [10])
    print(f'\n{"figure":<{width}}  {"value":>12}  unit')
    for name in sorted(figures):
        fig = figures[name]
        print(f'{name:<{width}}  {fig["value"]:>12.4g}  {fig["unit"]}')
    m = results['machine']
    print(f'\nmachine: {m["cpu"]} x{m["cpu_count"]}, cpuidle driver '
          f'{m.get("cpuidle_driver") or "none"}, python {m["versions"]["python"]}, '
          f'casadi {m["versions"]["casadi"]}, rclpy {m["versions"]["rclpy"]}')
    for name, err in errors.items():
        print(f'[bench] FAILED {name}: {err}', file=sys.stderr)
    print(f'written: {out}')
    return 1 if errors else 0


if __name__ == '__main__':
    sys.exit(main())

"""The solve figures of ``make bench``: inside ROS split by kind of solve, and their ratios."""

import math

from fes_bringup.bench import solve_ratios
from fes_bringup.loop_bench import solve_figures
import numpy as np
import pytest


def _fig(value, unit='ms'):
    return {'value': value, 'unit': unit}


def test_solves_inside_ros_are_split_by_their_iterations():
    # 98 real-time iterations of 0.3-0.4 ms and 2 tail recoveries of 1.5 ms: the recoveries
    # set the p99 of all solves, not that of the one-iteration solves.
    one = np.linspace(0.3e-3, 0.4e-3, 98)
    rows = [(t, 1) for t in one] + [(1.5e-3, 4), (1.6e-3, 4)]
    figures = solve_figures(rows)
    assert figures['controller_solve_p99_ros_ms']['value'] == pytest.approx(
        np.percentile([r[0] for r in rows], 99) * 1e3)
    assert figures['controller_solve_p99_ros_ms']['value'] > 1.0
    assert figures['controller_solve_one_iteration_p99_ros_ms']['value'] == pytest.approx(
        np.percentile(one, 99) * 1e3)
    assert figures['controller_solve_tail_recovery_share_ros']['value'] == pytest.approx(2.0)
    assert figures['controller_solve_tail_recovery_p50_ros_ms']['value'] == pytest.approx(1.55)


def test_a_run_without_recoveries_reports_none_and_no_median():
    figures = solve_figures([(0.3e-3, 1), (0.4e-3, 1)])
    assert figures['controller_solve_tail_recovery_share_ros']['value'] == 0.0
    assert math.isnan(figures['controller_solve_tail_recovery_p50_ros_ms']['value'])
    assert math.isnan(solve_figures([])['controller_solve_p99_ros_ms']['value'])


def test_ratios_pair_each_ros_figure_with_its_offline_one():
    figures = {
        'controller_solve_p99_ros_ms': _fig(1.6),
        'controller_solve_p99_offline_ms': _fig(0.4),
        'controller_solve_p99_offline_paced_ms': _fig(0.8),
        'controller_solve_one_iteration_p99_ros_ms': _fig(0.5),
        'controller_solve_one_iteration_p99_offline_ms': _fig(0.4),
        'controller_solve_tail_recovery_p50_ros_ms': _fig(float('nan')),
        'controller_solve_tail_recovery_p50_offline_ms': _fig(1.2),
    }
    ratios = solve_ratios(figures)
    assert ratios['controller_solve_p99_ros_over_offline']['value'] == pytest.approx(4.0)
    assert ratios['controller_solve_p99_ros_over_offline_paced']['value'] == pytest.approx(2.0)
    assert ratios['controller_solve_one_iteration_p99_ros_over_offline']['value'] == (
        pytest.approx(1.25))
    # No recovery inside ROS (NaN median): no ratio rather than a NaN one.
    assert 'controller_solve_tail_recovery_p50_ros_over_offline' not in ratios
    assert solve_ratios({}) == {}

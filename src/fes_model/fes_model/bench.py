"""Benchmarks of the plant: simulated seconds per wall second at the default physics rate.

``plant_realtime_factor``: the plant alone (able-bodied profile, 1 kHz physics, RK4, fatigue
off) driven by a time-varying excitation and time-varying gait inputs given per physics step,
after the one-off JIT compilation. ``plant_realtime_factor_control_step_20ms``: the same, but
stepped the way the closed loop does it, one 20 ms control interval per call.
"""

import argparse
import math
import time

import numpy as np

from fes_model.gait import NW
from fes_model.plant import Plant
from fes_model.profile import load_profile


def _inputs(n, dt_s):
    t = np.arange(n) * dt_s
    phase = 2.0 * np.pi * t / 1.2
    u = np.clip(0.5 + 0.5 * np.vstack([np.sin(phase + k * math.pi / 2) for k in range(4)]),
                0.0, 1.0)
    w = np.zeros((NW, n))
    w[0] = 0.05 * np.sin(phase)
    w[1] = 0.05 * 2.0 * np.pi / 1.2 * np.cos(phase)
    w[2] = 0.5 * np.sin(2 * phase)
    w[3] = 1.0 * np.cos(2 * phase)
    return u, w


def plant_realtime_factor(simulated_s=30.0, repeats=3):
    """Return the best-of-``repeats`` simulated seconds per wall second."""
    plant = Plant(load_profile('able_bodied'))
    n = int(round(simulated_s * plant.physics_rate_hz))
    u, w = _inputs(n, plant.dt_s)
    plant.advance(u[:, :1111], w[:, :1111])  # compile every chunk size once
    best = math.inf
    for _ in range(repeats):
        plant.reset(x_mech=[0.2, 0.0, 0.3, 0.0])
        start = time.perf_counter()
        plant.advance(u, w)
        best = min(best, time.perf_counter() - start)
    return simulated_s / best


def control_step_realtime_factor(simulated_s=10.0, control_step_s=0.02):
    """Return simulated seconds per wall second, stepping one control interval per call."""
    plant = Plant(load_profile('able_bodied'))
    steps = int(round(simulated_s / control_step_s))
    per = int(round(control_step_s * plant.physics_rate_hz))
    u, w = _inputs(steps * per, plant.dt_s)
    plant.step(u[:, 0], w[:, 0], control_step_s)  # compile
    plant.reset(x_mech=[0.2, 0.0, 0.3, 0.0])
    start = time.perf_counter()
    for k in range(steps):
        plant.step(u[:, k * per], w[:, k * per], control_step_s)
    return simulated_s / (time.perf_counter() - start)


def run_benchmarks(quick=False):
    """Return the plant figures ``{name: {'value': float, 'unit': str}}``."""
    sim_s = 5.0 if quick else 30.0
    return {
        'plant_realtime_factor': {'value': float(plant_realtime_factor(sim_s)),
                                  'unit': 'x real time'},
        'plant_realtime_factor_control_step_20ms': {
            'value': float(control_step_realtime_factor(2.0 if quick else 10.0)),
            'unit': 'x real time'},
    }


def main(argv=None):
    """Print the figures (``python -m fes_model.bench [--quick]``)."""
    parser = argparse.ArgumentParser(description='Benchmark the simulated plant.')
    parser.add_argument('--quick', action='store_true', help='shorter runs')
    args = parser.parse_args(argv)
    for name, fig in run_benchmarks(quick=args.quick).items():
        print(f'{name}: {fig["value"]:.1f} {fig["unit"]}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

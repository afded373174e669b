"""Benchmarks of the stimulator bridge (called by ``make bench`` through fes_bringup.bench).

Path measured: an excitation vector handed to the bridge core (validation, recruitment inverse,
rate limiting) until its StartChannelListMode frame is written to the link, with the mock
transport (in-process RehaStim2 model, real ScienceMode2 codec, every update acknowledged
before the next). Commands are issued on a fixed schedule; a command is *dropped* when it produced
no frame and *late* when its frame left after the next command was due; both are counted in the
``bridge_dropped_frames_*`` figures. ``host_late_wakeups_1khz``: the same 1 kHz schedule for
the same time with no bridge, the wake-ups later than a period: the machine's floor under the
bridge's figure. A pause of a few milliseconds makes the commands due during it late, and the
next few while the schedule catches up (each takes 0.1-0.3 ms).
``bridge_dropped_frames_1khz_one_cpu``: the 1 kHz run again with the process on one CPU (its
transport threads inherit it), so the command, the transport's reader and the device model
hand over on one CPU (``_on_one_cpu``).
"""

import gc
import os
import time

from fes_common.realtime import (LOOP_NICENESS, LOOP_RT_PRIORITY, loop_priority,
                                 low_latency_idle)
from fes_model.profile import RecruitmentCalibration
import numpy as np

from fes_stimulator_bridge import core, safety, transport


def _calibration():
    return RecruitmentCalibration('pulse_width', 60.0, 350.0, 60.0, 15.0, 80.0, 300.0, 33.0)


def _wait_until_ns(due_ns):
    """Sleep until ``due_ns`` (monotonic), the last 0.3 ms in short yields."""
    while True:
        left = due_ns - time.monotonic_ns()
        if left <= 0:
            return
        time.sleep(min(left, 200_000) / 1e9 if left > 300_000 else 0)


def _host_late_wakeups(rate_hz, duration_s):
    """Count the wake-ups of the same schedule, with no bridge, later than one period.

    The machine's own floor under ``bridge_dropped_frames_*``: a command whose frame left more
    than a period after it was due is late there; a wake-up that late here was late before
    any bridge work.
    """
    period_ns = int(1e9 / rate_hz)
    start = time.monotonic_ns() + period_ns
    late = 0
    for k in range(int(rate_hz * duration_s)):
        due = start + k * period_ns
        _wait_until_ns(due)
        if time.monotonic_ns() > due + period_ns:
            late += 1
    return late


def _on_one_cpu(run):
    """Return ``run()`` with this thread, and the threads it starts, on one CPU (then undone).

    The bridge's transport threads (reader, watch) are started by ``configure`` and inherit
    the affinity: the caller, the reader and the device model's answers then hand over on one
    CPU instead of waking one another across the two.
    """
    if not hasattr(os, 'sched_setaffinity'):
        return run()
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {max(before)})
    try:
        return run()
    finally:
        os.sched_setaffinity(0, before)


#: Packets the bench's stand-in device keeps. A real stimulator's record of what it received is
#: not in the bridge's process; the mock's default history (4096 packets) would be: at 1 kHz its
#: objects made a middle-generation pass of the garbage collector last about 1 ms within the
#: run's 3000 commands, one late frame a real device does not cause.
BENCH_DEVICE_HISTORY = 64


def _run(rate_hz, duration_s, device_history=BENCH_DEVICE_HISTORY):
    frames = []

    def on_frame(direction, command, pn, data, t_ns):
        if direction == transport.DIRECTION_TO_DEVICE and command == 'StartChannelListMode':
            frames.append(t_ns)

    limits = safety.SafetyLimits([400.0] * 4, [70.0] * 4, [1e6] * 4, [1e6] * 4, 0.5)
    cfg = core.BridgeConfig(limits, (_calibration(),) * 4, frequency_hz=33.0)
    bridge = core.BridgeCore(cfg, lambda: transport.make_mock_transport(
        on_frame, device_history=device_history))
    bridge.configure()
    bridge.activate()
    period_ns = int(1e9 / rate_hz)
    n = int(rate_hz * duration_s)
    latencies, bad = [], 0
    rng = np.random.default_rng(0)
    start = time.monotonic_ns() + period_ns
    try:
        for k in range(n):
            due = start + k * period_ns
            _wait_until_ns(due)
            before = len(frames)
            t_in = time.monotonic_ns()
            delivered, reason = bridge.handle_excitation(list(rng.uniform(0.0, 1.0, 4)))
            if delivered is None or len(frames) == before:
                bad += 1
                continue
            latencies.append((frames[before] - t_in) / 1e6)
            if frames[before] > due + period_ns:
                bad += 1
    finally:
        bridge.cleanup()
    return np.array(latencies), bad


def run_benchmarks(quick=False) -> dict:
    """Run the bridge benchmarks.

    Parameters
    ----------
    quick : bool
        Shorter runs (for CI smoke tests).

    Returns
    -------
    dict
        ``{figure_name: {'value': float, 'unit': str}}``.
    """
    # At the loop's priority, as the bridge runs in make demo (real-time round robin where
    # permitted): at the default priority other sessions' work on a shared 2-core machine
    # made 227 of 3000 frames late at 1 kHz.
    # And with the garbage collector's heap frozen, as the node's main() does (run_node_main
    # freeze_gc): a full collection over the models and codecs is a pause of milliseconds.
    # Idle CPUs polling too, as make demo runs the loop (fes_common.realtime.low_latency_idle).
    gc.collect()
    gc.freeze()
    with loop_priority(LOOP_NICENESS, LOOP_RT_PRIORITY), low_latency_idle():
        lat50, bad50 = _run(50.0, 2.0 if quick else 10.0)
        _, bad1k = _run(1000.0, 0.5 if quick else 3.0)
        host1k = _host_late_wakeups(1000.0, 0.5 if quick else 3.0)
        one_cpu = _on_one_cpu(lambda: _run(1000.0, 0.5 if quick else 3.0)[1])
    return {
        'bridge_latency_p50_ms': {'value': float(np.percentile(lat50, 50)), 'unit': 'ms'},
        'bridge_latency_p99_ms': {'value': float(np.percentile(lat50, 99)), 'unit': 'ms'},
        'bridge_dropped_frames_50hz': {'value': float(bad50), 'unit': 'frames'},
        'bridge_dropped_frames_1khz': {'value': float(bad1k), 'unit': 'frames'},
        'host_late_wakeups_1khz': {'value': float(host1k), 'unit': 'wake-ups'},
        'bridge_dropped_frames_1khz_one_cpu': {'value': float(one_cpu), 'unit': 'frames'},
    }


if __name__ == '__main__':
    for name, fig in run_benchmarks().items():
        print(f'{name}: {fig["value"]:.4g} {fig["unit"]}')

"""End-to-end loop latency across processes (``make bench``, figures ``loop_latency_*``).

Starts plant, stimulator bridge (mock device), controller and the gait player (looping) as
separate processes and measures, for every delivered stimulation command, the time from the
leg state the controller solved on to the command being delivered: the controller stamps its
excitation with the leg state's stamp and the bridge stamps the delivered command with the
excitation's stamp, so the stamp names the leg state. (Leg-state stamps are the simulated
instant, not the wall clock, so the stamp itself is not subtracted.) The controller steps on
the first leg state of each 20 ms control instant, so the figure is what such a leg state costs
until stimulation reflects it.

The instants are the middleware's own, on the machine's clock: the leg state's
``source_timestamp`` (the plant wrote it) and the delivered command's ``received_timestamp``
in this process (which stands in for the plant, in another process); the hops come from the
excitation's and the delivered command's ``source_timestamp`` (the controller and the bridge
wrote them). ``loop_latency_probe_callbacks_*`` are the same path timed by this process's own
callbacks (its receptions of the leg state and of the delivered command), the figures before
issue 16's last change: a Python callback's start is late by however long this process waits
for a core, and its reception of a leg state came after the controller had already answered
it in some runs, so those figures moved by 1-3 ms between runs of the same code while the
path written-to-written did not (checked against times taken inside the plant, the
controller and the bridge).

Two modes: ``processes`` (each node its own process, as ``ros2 run`` and the launch files start
them) and ``single`` (plant, bridge and controller in one process on one executor,
:mod:`fes_bringup.single_process`). The controller's solve times inside ROS come from its
diagnostics during the same run (``controller_solve_p99_ros_ms``), next to the offline figure of
the controller benchmark (``controller_solve_p99_offline_ms``, same solver and horizon); and by
kind of solve (:func:`solve_figures`), since the loop's solves inside ROS are not the offline
loop's mix: 1-5 % of them are tail recoveries (four Gauss-Newton iterations, 1.2-1.8 ms) at
one phase of every looped gait cycle, which the offline trial never needs, and they alone set
the p99 of all solves.
"""

import os
import random
import sys
import tempfile
import time

from fes_common import qos, topics
from fes_common.realtime import (LOOP_NICENESS, LOOP_RT_PRIORITY, loop_priority,
                                 low_latency_idle)
from fes_model.gait_reference import default_gait_bag, load_reference_gait
from fes_msgs.msg import ControllerDiagnostics, LegState, MuscleExcitation, StimulationCommand
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor

from fes_bringup import system
from fes_bringup.launch import ProcessGroup, wait_for_nodes


MODES = ('processes', 'single')


def measure_loop_latency(duration_s=10.0, subject='able_bodied', mode='processes'):
    """Run the loop for ``duration_s``; return latencies of delivered commands and solves, s.

    Returns
    -------
    dict of numpy.ndarray
        ``latency``: leg state written (by the plant) -> delivered command received here, of
        each delivered command; ``hops`` (n, 3): leg state written -> excitation written (DDS
        to the controller, its solve), excitation written -> delivered command written (DDS to
        the bridge, checks, mapping, rate limits, the mock device) and delivered command
        written -> received here (DDS); ``probe_callbacks``: the same path from this
        process's callback on the leg state to its callback on the delivered command;
        ``solves``: the controller's solve times of the same run (its diagnostics), s.
    """
    if mode not in MODES:
        raise ValueError(f'mode {mode!r}: use one of {", ".join(MODES)}')
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.randint(201, 230)))
    # The loop's priority as make demo starts it, this process (standing in for the plant)
    # too: real-time round robin where permitted, else niceness -10, else unchanged
    # (fes_common.realtime.loop_priority). Entered before rclpy starts, so the middleware's
    # threads of this process have it as well (they inherit it when the node creates them;
    # started at the default priority, they waited 1-2 ms for a core behind the loop). And
    # with idle CPUs polling, as make demo runs the loop (fes_common.realtime.low_latency_idle).
    with loop_priority(LOOP_NICENESS, LOOP_RT_PRIORITY) as applied, \
            low_latency_idle() as polling:
        run = _probe_the_loop(duration_s, system.params_file(subject), mode)
    print(f'[bench] loop ({mode}): priority {applied or "default"}, idle CPUs '
          f'{"polling" if polling else "may sleep"}', flush=True)
    return run


def _probe_the_loop(duration_s, params, mode):
    """Start the loop, probe it for ``duration_s``; return :func:`measure_loop_latency`'s dict."""
    latencies, solves, hops, callbacks = [], [], [], []
    leg_seen = {}         # stamp -> (written, ns; reception by this process's callback, s)
    exc_written = {}      # stamp -> written, ns
    rclpy.init()
    probe = rclpy.create_node('loop_latency_probe')
    # A single-threaded executor: the middleware's time stamps come with the message info,
    # which rclpy's events executor does not pass (Jazzy: SystemError).
    executor = SingleThreadedExecutor()

    def stamp_ns(msg):
        return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec

    def remember(table, key, value):
        table[key] = value
        if len(table) > 2000:
            for old in sorted(table)[:1000]:
                del table[old]

    def on_leg_state(msg, info):
        remember(leg_seen, stamp_ns(msg), (info['source_timestamp'], time.monotonic()))

    def on_excitation(msg, info):
        remember(exc_written, stamp_ns(msg), info['source_timestamp'])

    def on_delivered(msg, info):
        now = time.monotonic()
        seen = leg_seen.get(stamp_ns(msg))
        excitation = exc_written.get(stamp_ns(msg))
        if seen is None or excitation is None:
            return    # a stop, a dead-man zero or a plan step: no leg state of its own
        written, received = seen
        latencies.append((info['received_timestamp'] - written) * 1e-9)
        hops.append(((excitation - written) * 1e-9,
                     (info['source_timestamp'] - excitation) * 1e-9,
                     (info['received_timestamp'] - info['source_timestamp']) * 1e-9))
        callbacks.append(now - received)

    def on_diagnostics(msg):
        if msg.solve_time_s > 0.0:
            solves.append((msg.solve_time_s, msg.iterations))

    probe.create_subscription(ControllerDiagnostics, topics.CONTROLLER_DIAGNOSTICS,
                              on_diagnostics, qos.STATE_QOS)
    probe.create_subscription(LegState, topics.LEG_STATE, on_leg_state, qos.STATE_QOS)
    probe.create_subscription(StimulationCommand, topics.STIMULATION_DELIVERED, on_delivered,
                              qos.COMMAND_QOS)
    probe.create_subscription(MuscleExcitation, topics.EXCITATION, on_excitation,
                              qos.COMMAND_QOS)
    # The leg starts where the looped gait does (its first sample, in swing: the player plays
    # the recording's lead-in once), as make demo starts it. From the default posture, with
    # the loop starting at a heel strike, the knee collapsed in the first 0.3 s into the
    # plant's blow-up reset, and the controller's activation estimate was off for 0.4 s more.
    start = system.gait_start_state(load_reference_gait(default_gait_bag()))
    with tempfile.TemporaryDirectory() as tmp, ProcessGroup(tmp) as group:
        if mode == 'single':
            initial = [a for name, value in system.plant_initial_parameters(start)
                       for a in ('-p', f'plant:{name}:={value!r}')]
            group.start('single_process', [sys.executable, '-m', 'fes_bringup.single_process',
                                           '--ros-args', '--params-file', str(params)]
                        + initial)
        else:
            for spec in system.loop_nodes(params, 'mock', initial_state=start):
                group.start_spec(spec)
        wait_for_nodes(probe, system.LOOP_NODE_NAMES, 60.0, group)
        executor.add_node(probe)
        group.start_spec(system.gait_player(loop=True))
        # Let the loop settle (JIT, discovery), then measure.
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        for kept in (latencies, solves, hops, callbacks):
            kept.clear()
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            group.check_alive()
            executor.spin_once(timeout_sec=0.05)
    executor.remove_node(probe)
    executor.shutdown(timeout_sec=0.0)
    probe.destroy_node()
    rclpy.try_shutdown()
    return {'latency': np.array(latencies), 'hops': np.array(hops).reshape(-1, 3),
            'probe_callbacks': np.array(callbacks),
            'solves': np.array(solves, dtype=float).reshape(-1, 2)}


def run_benchmarks(quick=False):
    """Return the loop latency figures of both modes (median and p99, ms), the solve in ROS."""
    out = {}

    def ms(value):
        return {'value': float(value * 1e3), 'unit': 'ms'}

    for mode, prefix in (('processes', 'loop_latency'), ('single', 'loop_latency_single')):
        run = measure_loop_latency(4.0 if quick else 12.0, mode=mode)
        lat, hops = run['latency'], run['hops']
        if lat.size == 0:
            raise RuntimeError(f'no stimulation command was delivered ({mode}): the loop did '
                               'not close')
        out[f'{prefix}_p50_ms'] = ms(np.median(lat))
        out[f'{prefix}_p99_ms'] = ms(np.percentile(lat, 99))
        for i, hop in enumerate(('controller', 'bridge', 'delivery')):
            out[f'{prefix}_hop_{hop}_p50_ms'] = ms(np.median(hops[:, i]))
        out[f'{prefix}_probe_callbacks_p50_ms'] = ms(np.median(run['probe_callbacks']))
        out[f'{prefix}_probe_callbacks_p99_ms'] = ms(np.percentile(run['probe_callbacks'], 99))
        if mode == 'processes':
            out['loop_delivered_commands'] = {'value': float(lat.size), 'unit': 'commands'}
            out.update(solve_figures(run['solves']))
    return out


def solve_figures(solves):
    """Figures of the controller's solves inside ROS from (solve time s, iterations) rows.

    ``controller_solve_p99_ros_ms`` of all of them, and by kind as the controller benchmark
    times them offline: the real-time iteration (one Gauss-Newton iteration) and the tail
    recovery (more than one; :class:`fes_controller.ocp.FastSolver`), with its share.
    """
    solves = np.asarray(solves, dtype=float).reshape(-1, 2)
    times, iterations = solves[:, 0], solves[:, 1]
    one, recovered = times[iterations <= 1], times[iterations > 1]

    def ms(values, q):
        return {'value': float(np.percentile(values, q) * 1e3) if values.size else float('nan'),
                'unit': 'ms'}

    return {
        'controller_solve_p99_ros_ms': ms(times, 99),
        'controller_solve_one_iteration_p99_ros_ms': ms(one, 99),
        'controller_solve_tail_recovery_share_ros': {
            'value': float(100.0 * recovered.size / times.size) if times.size else float('nan'),
            'unit': '% of solves'},
        'controller_solve_tail_recovery_p50_ros_ms': ms(recovered, 50),
    }

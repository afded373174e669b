"""The main job (``make demo``): the closed loop on the real gait bag for every subject profile.

For each subject every node runs as its own process (player -> controller -> stimulator bridge
-> plant -> controller, plus the recorder), the run is recorded to a bag, then a report is made
from the bag. The runs go to ``runs/<name>/<subject>/``; ``runs/<name>/summary.json`` holds the
metrics keyed by profile name and ``runs/latest`` points at the newest run.

The bridge runs on its mock device by default; ``--transport serial_emulator`` puts it on its
ScienceMode2 serial transport talking to the RehaStim2 emulator over a pseudo-terminal (the
hardware-in-the-loop path without hardware); ``--transport serial --serial-port /dev/ttyUSB0``
talks to a real RehaStim2 (read the README's hardware section first).
"""

import argparse
import contextlib
import datetime
import json
import os
import random
import sys
import time
from pathlib import Path

from fes_bags.reference_gait import default_gait_bag
from fes_common import qos, topics
from fes_common.realtime import (LOOP_NICENESS, LOOP_RT_PRIORITY, loop_children_priority,
                                 low_latency_idle)
from fes_model.gait_reference import load_reference_gait
from fes_msgs.msg import ControllerDiagnostics
from fes_msgs.srv import ResetLeg
import rclpy

from fes_bringup import system
from fes_bringup.launch import LaunchError, ProcessGroup, wait_for_message, wait_for_nodes
from fes_bringup.report import make_report, summary_table, write_comparison
from fes_bringup.system import params_file, repo_root, SUBJECTS
# How long the controller may take to become ready (the first run of a configuration compiles
# its generated C code, about a minute on a loaded 2-core machine), s.
CONTROLLER_READY_TIMEOUT_S = 300.0


def _progress(msg):
    print(f'[demo] {msg}', flush=True)


def _reset_plant(probe, trajectory, timeout_s=10.0):
    """Put the plant on the first sample of the trajectory (ResetLeg service)."""
    client = probe.create_client(ResetLeg, topics.PLANT_RESET_SERVICE)
    if not client.wait_for_service(timeout_sec=timeout_s):
        raise LaunchError(f'plant reset service {topics.PLANT_RESET_SERVICE} not available')
    req = ResetLeg.Request(
        hip_angle_rad=float(trajectory.hip_angle_rad[0]),
        hip_velocity_rad_s=float(trajectory.hip_velocity_rad_s[0]),
        knee_angle_rad=float(trajectory.knee_angle_rad[0]),
        knee_velocity_rad_s=float(trajectory.knee_velocity_rad_s[0]))
    future = client.call_async(req)
    rclpy.spin_until_future_complete(probe, future, timeout_sec=timeout_s)
    if not future.done() or not future.result().success:
        raise LaunchError(f'plant reset failed: {future.result() if future.done() else "timeout"}')
    probe.destroy_client(client)


class ClosedLoopRun:
    """One closed-loop run of one subject, every node its own process.

    ``start()`` starts recorder, (emulator,) plant, bridge and controller and puts the plant on
    the first gait sample; ``play()`` plays the gait once; ``stop()`` stops everything in
    reverse order (controller first, then the bridge, which sends its stop, then the plant, the
    recorder last, so the recording holds the stop).
    """

    def __init__(self, subject, run_dir, gait_bag, probe, transport='mock', serial_port='',
                 preview_horizon_s=0.6, preview_step_s=None, niceness=LOOP_NICENESS,
                 lead_in_s=0.5, rt_priority=LOOP_RT_PRIORITY, player_waits_for=()):
        self.subject = subject
        self.run_dir = Path(run_dir)
        self.bag_dir = self.run_dir / 'bag'
        self.params = str(params_file(subject))
        self.gait_bag = Path(gait_bag)
        self.trajectory = load_reference_gait(gait_bag)
        self.probe = probe
        self.transport = transport
        self.serial_port = serial_port
        self.preview_horizon_s = preview_horizon_s
        # Plant and controller interpolate the preview at their own instants; at the player's
        # default 20 ms spacing that tracks as well offline as the 10 ms recording itself, at
        # half the message cost.
        self.preview_step_s = preview_step_s
        self.group = ProcessGroup(self.run_dir / 'logs')
        self.niceness = niceness
        self.rt_priority = rt_priority
        # The first gait window goes out this long before the trial starts at its stamp: the
        # controller solves its first (cold) problem while the leg is held, so the first
        # command is there when the leg moves (100 ms late, the knee collapses in stance).
        self.lead_in_s = lead_in_s
        # The system, as the launch files start it (fes_bringup.system): the gait player last.
        self.nodes = system.closed_loop(
            subject, transport, serial_port, gait_bag, record=True, run_dir=self.run_dir,
            preview_horizon_s=preview_horizon_s, preview_step_s=preview_step_s,
            lead_in_s=lead_in_s, trajectory=self.trajectory, player_waits_for=player_waits_for)
        self.codes = {}

    def start(self):
        """Start the nodes and wait until they are up; reset the plant to the gait's start."""
        with loop_children_priority(self.niceness, self.rt_priority):
            self._start_nodes()
        wait_for_nodes(self.probe, [*system.LOOP_NODE_NAMES, 'recorder'], 60.0, self.group)
        _reset_plant(self.probe, self.trajectory)
        # The controller's node is in the graph before its optimizer is built; the first run
        # of a configuration compiles its C code (about a minute). Its first diagnostics (on
        # the held leg's states) say it is ready.
        wait_for_message(self.probe, ControllerDiagnostics, topics.CONTROLLER_DIAGNOSTICS,
                         qos.STATE_QOS, CONTROLLER_READY_TIMEOUT_S, self.group,
                         'the controller never became ready: see its log')

    def _start_nodes(self):
        self.group.start_specs([n for n in self.nodes if n.name != 'gait_player'])

    def play(self, on_tick=None):
        """Play the gait once (``gait_player``) and wait for its end.

        ``on_tick(elapsed_s)`` is called about every 0.1 s while it plays (progress, or a test
        injecting a failure).
        """
        group = self.group
        with loop_children_priority(self.niceness, self.rt_priority):
            player = group.start_spec(next(n for n in self.nodes if n.name == 'gait_player'))
        # The player ends by itself: check_alive() must not take its exit for a crash (it
        # could end between alive() and check_alive()); its exit code is checked below.
        player.stop_signal = 'exits at the end of the gait'
        start = time.monotonic()
        while player.alive():
            group.check_alive()
            if on_tick is not None:
                on_tick(time.monotonic() - start)
            time.sleep(0.1)
        if player.popen.returncode != 0:
            raise LaunchError(f'gait_player exited with {player.popen.returncode}: '
                              f'{player.log_tail()}')
        player.stop_signal = 'exited'
        time.sleep(0.3)

    def stop(self):
        """Stop every process in reverse start order; return ``{name: exit code}``."""
        self.codes = self.group.stop_all()
        return self.codes


def run_subject(subject, run_dir, gait_bag, probe, transport='mock', serial_port='',
                niceness=LOOP_NICENESS, rt_priority=LOOP_RT_PRIORITY):
    """Run the closed loop for one subject; return the path of the recorded bag.

    ``niceness`` and ``rt_priority`` are the priority the loop's processes start with
    (:func:`fes_common.realtime.loop_children_priority`: set up at ``niceness``, then
    real-time).

    Raises
    ------
    LaunchError
        When a node does not start, dies during the run or the recording is missing.
    """
    run = ClosedLoopRun(subject, run_dir, gait_bag, probe, transport, serial_port,
                        niceness=niceness, rt_priority=rt_priority)
    duration = run.trajectory.duration_s

    shown = []

    def progress(elapsed):
        # Counted from the player's start (its lead-in included); past the gait's length it
        # waits for the player to finish. Printed only when the text changes.
        text = (f'{elapsed:5.1f} s / {duration:.1f} s' if elapsed <= duration
                else f'{duration:5.1f} s / {duration:.1f} s, finishing')
        if not shown or shown[-1] != text:
            shown.append(text)
            print(f'\r[demo] {subject}: {text}', end='', flush=True)

    try:
        run.start()
        _progress(f'{subject}: nodes up ({transport}), playing {gait_bag} ({duration:.2f} s)')
        run.play(progress)
        print(flush=True)
    finally:
        codes = run.stop()
    bad = {k: v for k, v in codes.items() if v not in (0, None) and k != 'gait_player'}
    if bad:
        _progress(f'{subject}: warning: exit codes {bad} (logs in {run.group.log_dir})')
    if not (run.bag_dir / 'metadata.yaml').is_file():
        raise LaunchError(f'the recorder wrote no finished bag at {run.bag_dir}; see '
                          f'{run.group.log_dir / "recorder.log"}')
    return run.bag_dir


def main(argv=None) -> int:
    """Command line entry point of the main job."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--subjects', nargs='+', default=list(SUBJECTS),
                        help='subject profiles (config/params/<name>.yaml)')
    parser.add_argument('--transport', choices=('mock', 'serial_emulator', 'serial'),
                        default='mock', help='stimulator bridge transport')
    parser.add_argument('--serial-port', default='', help='serial device for --transport serial')
    parser.add_argument('--gait-bag', default=None, help='gait bag (default: bags/reference_gait)')
    parser.add_argument('--runs-dir', default=str(repo_root() / 'runs'))
    parser.add_argument('--name', default=None, help='run name (default: date and time)')
    parser.add_argument('--niceness', type=int, default=LOOP_NICENESS,
                        help='niceness of the loop processes (-20..19, default '
                             f'{LOOP_NICENESS}; raising needs CAP_SYS_NICE, else unchanged)')
    parser.add_argument('--rt-priority', type=int, default=LOOP_RT_PRIORITY,
                        help='round-robin real-time priority of the loop processes (1-99, 0: '
                             f'none; default {LOOP_RT_PRIORITY}; tried before --niceness)')
    parser.add_argument('--let-idle-cpus-sleep', action='store_true',
                        help='do not hold /dev/cpu_dma_latency at 0 during the run (by '
                             'default idle CPUs poll while the loop runs, where permitted)')
    args = parser.parse_args(argv)
    if args.transport == 'serial' and not args.serial_port:
        parser.error('--transport serial needs --serial-port (e.g. /dev/ttyUSB0)')

    gait_bag = Path(args.gait_bag) if args.gait_bag else default_gait_bag()
    name = args.name or datetime.datetime.now().strftime('%Y%m%d-%H%M%S')
    run_root = Path(args.runs_dir) / name
    run_root.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.randint(110, 200)))
    _progress(f'run {name}: subjects {", ".join(args.subjects)}, transport {args.transport}, '
              f'ROS_DOMAIN_ID={os.environ["ROS_DOMAIN_ID"]}')
    rclpy.init()
    probe = rclpy.create_node('demo_probe')
    summaries = {}
    # Idle CPUs poll while the loop runs (fes_common.realtime.low_latency_idle), unless asked.
    idle = contextlib.nullcontext() if args.let_idle_cpus_sleep else low_latency_idle()
    try:
        with idle:
            for subject in args.subjects:
                bag = run_subject(subject, run_root / subject, gait_bag, probe, args.transport,
                                  args.serial_port, niceness=args.niceness,
                                  rt_priority=args.rt_priority)
                _progress(f'{subject}: recorded {bag}; making the report')
                summaries[subject] = make_report(bag, run_root / subject, subject)
    except (LaunchError, FileNotFoundError) as err:
        print(f'\n[demo] error: {err}', file=sys.stderr)
        return 1
    finally:
        probe.destroy_node()
        rclpy.try_shutdown()
    summary = {s: {k: v for k, v in d.items() if k not in ('onset_offset', 'topic_counts')}
               for s, d in summaries.items()}
    (run_root / 'summary.json').write_text(json.dumps(summary, indent=2, default=str) + '\n')
    write_comparison(summaries, run_root)
    latest = Path(args.runs_dir) / 'latest'
    if latest.is_symlink() or latest.exists():
        latest.unlink()
    latest.symlink_to(name)
    print()
    print(summary_table(summaries))
    print(f'\n[demo] report: {run_root / "comparison.md"} (runs/latest -> {name})')
    return 0


if __name__ == '__main__':
    sys.exit(main())

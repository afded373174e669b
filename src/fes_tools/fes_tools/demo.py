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
import datetime
import json
import os
import random
import sys
import time
from pathlib import Path

from fes_tools import topics
from fes_tools.launch import LaunchError, ProcessGroup, wait_for_nodes

SUBJECTS = ('able_bodied', 'paraplegic_t10')


def repo_root() -> Path:
    """The repository root (where ``config/`` lives), found by walking up from here."""
    for parent in Path(__file__).resolve().parents:
        if (parent / 'config' / 'params').is_dir():
            return parent
    return Path.cwd()


def params_file(subject) -> Path:
    """The per-subject ROS parameter file, ``config/params/<subject>.yaml``."""
    path = repo_root() / 'config' / 'params' / f'{subject}.yaml'
    if not path.is_file():
        raise FileNotFoundError(f'parameter file {path} not found; subjects available: '
                                f'{", ".join(p.stem for p in path.parent.glob("*.yaml"))}')
    return path


def _progress(msg):
    print(f'[demo] {msg}', flush=True)


def _reset_plant(probe, trajectory, timeout_s=10.0):
    """Put the plant on the first sample of the trajectory (ResetLeg service)."""
    import rclpy
    from fes_msgs.srv import ResetLeg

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


def run_subject(subject, run_dir, gait_bag, transport='mock', serial_port='', probe=None,
                preview_horizon_s=0.6):
    """Run the closed loop for one subject; return the path of the recorded bag.

    Raises
    ------
    LaunchError
        When a node does not start, dies during the run or the loop does not close.
    """
    from fes_tools.gait_data import load_reference_gait

    run_dir = Path(run_dir)
    bag_dir = run_dir / 'bag'
    params = str(params_file(subject))
    trajectory = load_reference_gait(gait_bag)
    group = ProcessGroup(run_dir / 'logs')
    emulator_link = run_dir / 'sciencemode2_pty'
    bridge_transport = 'mock' if transport == 'mock' else 'serial'
    bridge_args = ['--ros-args', '--params-file', params, '-p', f'transport:={bridge_transport}']
    try:
        recorder = group.start_node('recorder', 'fes_tools', 'recorder',
                                    ['--output', str(bag_dir)])
        if transport == 'serial_emulator':
            group.start_node('emulator', 'fes_stimulator_bridge', 'sciencemode2_emulator',
                             ['--link', str(emulator_link)])
            _wait_for_path(emulator_link, group)
            bridge_args += ['-p', f'serial_port:={emulator_link}']
        elif transport == 'serial':
            bridge_args += ['-p', f'serial_port:={serial_port}']
        group.start_node('plant', 'fes_model', 'plant',
                         ['--ros-args', '--params-file', params, '-p', 'input_mode:=stimulation'])
        group.start_node('stimulator_bridge', 'fes_stimulator_bridge', 'stimulator_bridge',
                         bridge_args)
        group.start_node('controller', 'fes_controller', 'controller',
                         ['--ros-args', '--params-file', params])
        wait_for_nodes(probe, ['plant', 'stimulator_bridge', 'controller'], 60.0, group)
        _reset_plant(probe, trajectory)
        _progress(f'{subject}: nodes up, playing {gait_bag or "the reference gait"} '
                  f'({trajectory.duration_s:.2f} s)')
        player = group.start_node('player', 'fes_tools', 'gait_player', [
            '--ros-args', '-p', f'bag:={gait_bag}', '-p', 'exit_at_end:=true',
            '-p', f'preview_horizon_s:={preview_horizon_s}'])
        start = time.monotonic()
        while player.alive():
            group.check_alive()
            elapsed = time.monotonic() - start
            print(f'\r[demo] {subject}: {elapsed:5.1f} s / {trajectory.duration_s:.1f} s',
                  end='', flush=True)
            time.sleep(0.25)
        print(flush=True)
        if player.popen.returncode != 0:
            raise LaunchError(f'player exited with {player.popen.returncode}: '
                              f'{player.log_tail()}')
        player.stop_signal = 'exited'
        time.sleep(0.3)
    finally:
        codes = group.stop_all()
    bad = {k: v for k, v in codes.items() if v not in (0, None) and k != 'player'}
    if bad:
        _progress(f'{subject}: warning: exit codes {bad} (logs in {group.log_dir})')
    if not (bag_dir / 'metadata.yaml').is_file():
        raise LaunchError(f'the recorder wrote no finished bag at {bag_dir}; see '
                          f'{recorder.log_path}')
    return bag_dir


def _wait_for_path(path, group, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        group.check_alive()
        if os.path.exists(path):
            return
        time.sleep(0.05)
    raise LaunchError(f'{path} did not appear (the emulator did not start)')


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
    args = parser.parse_args(argv)
    if args.transport == 'serial' and not args.serial_port:
        parser.error('--transport serial needs --serial-port (e.g. /dev/ttyUSB0)')

    import rclpy

    from fes_tools.gait_data import default_gait_bag
    from fes_tools.report import make_report, summary_table, write_comparison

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
    try:
        for subject in args.subjects:
            bag = run_subject(subject, run_root / subject, gait_bag, args.transport,
                              args.serial_port, probe)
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

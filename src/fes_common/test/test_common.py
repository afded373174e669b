"""The bottom floor: names, QoS, the start/stop helpers of executables, the test helpers."""

import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
from types import SimpleNamespace

from fes_common import qos, realtime, topics
from fes_common.node_main import _race_report_filtered, split_ros_args, StopRequest
from fes_common import testing
from fes_common.testing import child_env, private_ros_domain, stop_process, ros_domain_range
from fes_common.throttle import ThrottledLog
import pytest
import rclpy
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

# A child that initialises rclpy with init_with_stop_request and waits for the request.
STOPPABLE = textwrap.dedent("""
    import time
    import rclpy
    from fes_common.node_main import init_with_stop_request
    stop = init_with_stop_request(['prog', '--ros-args', '-r', '__node:=child'])
    print('ready', flush=True)
    deadline = time.monotonic() + 20.0
    while not stop.requested and time.monotonic() < deadline:
        time.sleep(0.01)
    # rclpy's context is still up: the program's own loop decides how to end
    print('stopped', stop.signal, 'ok', rclpy.ok(), flush=True)
    rclpy.try_shutdown()
""")


def test_split_ros_args_keeps_bare_remaps_ours():
    ours, ros = split_ros_args(['prog', 'bag', '--remap', '/a:=/b', '--ros-args', '-p', 'x:=1'])
    assert ours == ['bag', '--remap', '/a:=/b']
    assert ros == ['prog', '--ros-args', '-p', 'x:=1']
    assert split_ros_args(['prog', '-o', 'out']) == (['-o', 'out'], ['prog'])


def test_stop_request_records_the_signal():
    stop = StopRequest()
    assert not stop.requested
    stop(signal.SIGTERM, None)
    assert stop.requested and stop.signal == signal.SIGTERM


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_init_with_stop_request_leaves_rclpy_up_on_a_signal(sig):
    proc = subprocess.Popen([sys.executable, '-c', STOPPABLE], env=child_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert proc.stdout.readline().strip() == 'ready'
        code, out = stop_process(proc, sig, timeout_s=20.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 0, out
    assert f'stopped {int(sig)} ok True' in out


def test_qos_profiles_keep_their_documented_policies():
    assert qos.COMMAND_QOS.depth == 1 and qos.REFERENCE_QOS.depth == 1
    assert qos.STATE_QOS.depth == 10 and qos.LOG_QOS.depth == 100
    assert qos.RECORDER_QOS.depth == 4000
    assert qos.STATUS_QOS.durability == DurabilityPolicy.TRANSIENT_LOCAL
    for profile in (qos.COMMAND_QOS, qos.STATE_QOS, qos.REFERENCE_QOS, qos.LOG_QOS,
                    qos.STATUS_QOS, qos.RECORDER_QOS):
        assert profile.reliability == ReliabilityPolicy.RELIABLE


def test_topic_names_live_under_the_namespace():
    names = {k: v for k, v in vars(topics).items() if k.isupper() and k != 'NAMESPACE'}
    assert len(set(names.values())) == len(names), 'two names share a topic'
    for key, name in names.items():
        if key not in ('JOINT_STATES', 'CLOCK'):
            assert name.startswith(topics.NAMESPACE + '/'), key


def test_private_ros_domain_sets_a_domain_and_shuts_rclpy_down(monkeypatch):
    monkeypatch.setenv('ROS_DOMAIN_ID', '7')
    with private_ros_domain(31, 33):
        assert rclpy.ok()
        assert 31 <= int(os.environ['ROS_DOMAIN_ID']) <= 33
    assert not rclpy.ok()
    assert os.environ['ROS_DOMAIN_ID'] == '7'      # the next module is not left on it


def test_domains_are_handed_out_unused_first_then_least_recently_used(monkeypatch):
    monkeypatch.setenv('ROS_DOMAIN_ID', '202')
    monkeypatch.setattr(testing, '_DOMAIN_LAST_USE', {})
    first = [testing._pick_domain(201, 204, '202') for _ in range(3)]
    assert sorted(first) == [201, 203, 204]          # each unused one once, never the one in force
    assert testing._pick_domain(201, 204, '202') == first[0]     # then the least recently used
    assert testing._pick_domain(201, 204, '202') == first[1]
    with private_ros_domain(201, 204):
        assert os.environ['ROS_DOMAIN_ID'] == str(first[2])


def test_domain_range_from_the_environment(monkeypatch):
    monkeypatch.setenv('FES_TEST_DOMAINS', '41-60')
    assert ros_domain_range() == (41, 60)
    with private_ros_domain():
        assert 41 <= int(os.environ['ROS_DOMAIN_ID']) <= 60
    monkeypatch.setenv('FES_TEST_DOMAINS', '60-41')
    with pytest.raises(ValueError, match='FES_TEST_DOMAINS'):
        ros_domain_range()
    monkeypatch.delenv('FES_TEST_DOMAINS')
    assert ros_domain_range() == (1, 100)


# A child whose main() is run_node_main around a node that takes BUILD_S to build.
RUN_NODE_MAIN = textwrap.dedent("""
    import sys, time
    import rclpy.node
    from fes_common.node_main import run_node_main
    build_s, interruptible, fail = float(sys.argv[1]), sys.argv[2] == '1', sys.argv[3] == '1'

    def make():
        print('building', flush=True)
        time.sleep(build_s)
        if fail:
            raise ValueError('parameter x is 3, expected 1-2')
        return rclpy.node.Node('child')

    def finish(node, stop):
        print('finished after signal', stop.signal, 'count', stop.count, flush=True)

    sys.exit(run_node_main('child', make, ['child'], finish=finish,
                           errors=((ValueError, 2),), interruptible_start=interruptible))
""")


def _run_node_main_child(build_s, interruptible, fail=False):
    return subprocess.Popen([sys.executable, '-c', RUN_NODE_MAIN, str(build_s),
                             '1' if interruptible else '0', '1' if fail else '0'],
                            env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def test_run_node_main_interrupts_a_long_build_at_once():
    proc = _run_node_main_child(30.0, interruptible=True)
    try:
        assert proc.stdout.readline().strip() == 'building'
        start = time.monotonic()
        proc.send_signal(signal.SIGINT)
        proc.send_signal(signal.SIGINT)
        code, out = stop_process(proc, signal.SIGINT, timeout_s=20.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 0, out
    assert time.monotonic() - start < 10.0, 'the build was not interrupted'
    assert 'Traceback' not in out and 'finished' not in out, out  # no node: nothing to finish


def test_run_node_main_lets_a_protected_start_finish_then_shuts_down():
    proc = _run_node_main_child(1.5, interruptible=False)
    try:
        assert proc.stdout.readline().strip() == 'building'
        # The first SIGINT alone, then the mixed burst: sent back to back, a SIGTERM taken by
        # one of the child's threads could be handled before a SIGINT taken by another that
        # was not running (seen once in a fresh-clone CI run on this 2-core machine).
        proc.send_signal(signal.SIGINT)
        time.sleep(0.2)
        for _ in range(5):
            proc.send_signal(signal.SIGTERM)
            proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    # The first signal is kept (signals of one kind pending together arrive as one).
    assert f'finished after signal {int(signal.SIGINT)} count ' in out, out
    assert 'Traceback' not in out, out


def test_run_node_main_names_an_expected_error_and_its_exit_code():
    proc = _run_node_main_child(0.0, interruptible=True, fail=True)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 2, out
    assert 'child: error: parameter x is 3, expected 1-2' in out, out
    assert 'Traceback' not in out, out


def test_throttled_log_keeps_one_line_per_kind_and_counts_the_rest(monkeypatch):
    lines = []

    class Logger:
        def warning(self, text):
            lines.append(('warning', text))

        def error(self, text):
            lines.append(('error', text))

    clock = [100.0]
    monkeypatch.setattr('fes_common.throttle.time.monotonic', lambda: clock[0])
    log = ThrottledLog(Logger(), period_s=1.0)
    assert log.log('gait', 'gait A')
    assert not log.log('gait', 'gait B')          # same kind within the period: left out
    assert log.log('command', 'command A', error=True)   # another kind is not hidden
    clock[0] += 0.5
    assert not log.log('gait', 'gait C')
    clock[0] += 0.6
    assert log.log('gait', 'gait D')
    assert lines == [('warning', 'gait A'), ('error', 'command A'),
                     ('warning', 'gait D (2 more like it in the last 1.1 s)')]


def test_the_ignored_signal_race_report_alone_is_dropped():
    passed = []
    hook = _race_report_filtered(passed.append)
    race = SimpleNamespace(exc_value=OSError('Signal 2 ignored due to race condition'))
    other = SimpleNamespace(exc_value=OSError('disk full'))
    hook(race)
    hook(other)
    assert passed == [other]


def test_low_latency_idle_holds_a_zero_request_for_the_block_only(tmp_path, capsys):
    """The PM QoS request is a 32-bit 0 written to the device, held open until the block ends."""
    device = tmp_path / 'cpu_dma_latency'
    device.write_bytes(b'')
    driver = tmp_path / 'current_driver'
    driver.write_text('intel_idle\n')
    opened = []
    real_close = os.close

    def close(fd):
        opened.remove(fd)
        real_close(fd)
    real_open = os.open

    def open_(path, flags, *args):
        fd = real_open(path, flags, *args)
        opened.append(fd)
        return fd
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(realtime.os, 'open', open_)
        mp.setattr(realtime.os, 'close', close)
        with realtime.low_latency_idle(str(device), str(driver)) as held:
            assert held and len(opened) == 1
            assert device.read_bytes() == struct.pack('i', 0)
        assert opened == []                     # released with the block
        with realtime.low_latency_idle(str(tmp_path / 'missing' / 'device'),
                                       str(driver)) as held:
            assert not held and opened == []
    assert 'cannot hold' in capsys.readouterr().out


@pytest.mark.parametrize('content', ['none\n', '', None])
def test_low_latency_idle_without_a_cpuidle_driver_says_the_cpus_halt(
        tmp_path, capsys, content):
    """Without a cpuidle driver the request acts on nothing: not held, not said to be, a note.

    (The AMD EPYC VM of 2026-12-25: driver "none", the same wake-ups with the request held.)
    """
    device = tmp_path / 'cpu_dma_latency'
    device.write_bytes(b'')
    driver = tmp_path / 'current_driver'
    if content is not None:
        driver.write_text(content)
    assert realtime.cpuidle_driver(str(driver)) is None
    with realtime.low_latency_idle(str(device), str(driver)) as held:
        assert not held
        assert device.read_bytes() == b''       # nothing requested
    note = capsys.readouterr().out
    assert 'no cpuidle driver' in note and 'idle CPUs halt' in note
    driver.write_text('haltpoll\n')
    assert realtime.cpuidle_driver(str(driver)) == 'haltpoll'


# A child reporting its scheduling at its start, then entering the loop's priority with two
# threads running (the middleware's stand-in) and reporting every thread's scheduling.
PRIORITY_CHILD = textwrap.dedent("""
    import os, sys, threading, time
    from fes_common.realtime import enter_loop_priority
    print('start', os.sched_getscheduler(0), flush=True)
    done = threading.Event()
    threads = [threading.Thread(target=done.wait) for _ in range(2)]
    for t in threads:
        t.start()
    print('entered', enter_loop_priority(above_loop=int(sys.argv[1])), flush=True)
    for tid in sorted(int(n) for n in os.listdir('/proc/self/task')):
        print('thread', os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority,
              flush=True)
    done.set()
    """)


def _priority_child(above_loop=0):
    out = subprocess.run([sys.executable, '-c', PRIORITY_CHILD, str(above_loop)],
                         env=child_env(), text=True, capture_output=True, timeout=60,
                         check=True)
    lines = [line.split() for line in out.stdout.splitlines()]
    return lines, out.stderr


def test_loop_children_start_at_the_default_policy_and_enter_real_time_once_set_up():
    """The loop's processes start outside real-time scheduling, then enter it on every thread.

    Started inside a real-time block (loop_priority with rt_priority) a child would inherit
    real-time scheduling for its whole start, the imports included, which starves the
    kernel's tty workers on a small machine (loop_children_priority). Where this machine does
    not permit real-time scheduling the block says so and the children ask for nothing.
    """
    permitted = realtime._realtime_permitted(7)
    before = os.environ.get(realtime.LOOP_RT_PRIORITY_ENV)
    with realtime.loop_children_priority(None, 7) as applied:
        lines, err = _priority_child()
    assert os.environ.get(realtime.LOOP_RT_PRIORITY_ENV) == before   # restored
    assert os.sched_getscheduler(0) == os.SCHED_OTHER                  # this thread untouched
    assert lines[0] == ['start', str(os.SCHED_OTHER)]
    threads = [line[1:] for line in lines if line[0] == 'thread']
    assert len(threads) >= 3
    if permitted:
        assert applied == 'realtime'
        assert lines[1] == ['entered', '7']
        assert threads == [[str(os.SCHED_RR), '7']] * len(threads)
    else:
        assert applied is None
        assert lines[1] == ['entered', 'None']
        assert all(t[0] == str(os.SCHED_OTHER) for t in threads)


def test_the_bridge_enters_one_above_the_loop_asked_or_inherited():
    """A process asked to be above the loop (the bridge) takes that many priorities more.

    Asked with ``FES_LOOP_RT_PRIORITY`` (make demo, the system tests, ros2 launch) or, with the
    variable unset, above the real-time priority it inherited (the benchmarks start the loop
    inside loop_priority), on every thread. Not asked and not inherited: nothing changes.
    """
    with realtime.loop_children_priority(None, 7) as applied:
        lines, _ = _priority_child(above_loop=realtime.BRIDGE_ABOVE_LOOP)
    assert lines[0] == ['start', str(os.SCHED_OTHER)]
    if applied != 'realtime':           # not permitted here: nothing asked, nothing entered
        assert not realtime._realtime_permitted(8) and lines[1] == ['entered', 'None']
        return
    assert lines[1] == ['entered', '8']
    threads = [line[1:] for line in lines if line[0] == 'thread']
    assert len(threads) >= 3 and threads == [[str(os.SCHED_RR), '8']] * len(threads)
    with realtime.loop_priority(None, 7) as applied:     # inherited, no variable
        assert applied == 'realtime'
        assert os.environ.get(realtime.LOOP_RT_PRIORITY_ENV) is None
        lines, _ = _priority_child(above_loop=realtime.BRIDGE_ABOVE_LOOP)
        kept, _ = _priority_child()
    assert lines[0] == ['start', str(os.SCHED_RR)] and lines[1] == ['entered', '8']
    assert all(line[1:] == [str(os.SCHED_RR), '8'] for line in lines if line[0] == 'thread')
    assert kept[1] == ['entered', 'None']
    assert all(line[1:] == [str(os.SCHED_RR), '7'] for line in kept if line[0] == 'thread')
    lines, _ = _priority_child(above_loop=realtime.BRIDGE_ABOVE_LOOP)   # neither
    assert lines[1] == ['entered', 'None']
    assert all(line[1] == str(os.SCHED_OTHER) for line in lines if line[0] == 'thread')
    assert realtime.EMULATOR_ABOVE_LOOP > realtime.BRIDGE_ABOVE_LOOP > 0


def test_enter_loop_priority_asks_nothing_without_the_variable_and_names_bad_values(capsys):
    assert realtime.enter_loop_priority(environ={}) is None
    for bad in ('0', '100', 'high'):
        assert realtime.enter_loop_priority(
            environ={realtime.LOOP_RT_PRIORITY_ENV: bad}) is None
        assert f'{realtime.LOOP_RT_PRIORITY_ENV}={bad!r} is not a priority' in (
            capsys.readouterr().err)
    assert realtime.enter_loop_priority(environ={realtime.LOOP_RT_PRIORITY_ENV: '5'},
                                        task_dir='/nonexistent/task') is None
    assert 'cannot list the threads' in capsys.readouterr().err
    assert os.sched_getscheduler(0) == os.SCHED_OTHER

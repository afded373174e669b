"""Black box: every stop condition ends stimulation on the device.

The bridge runs as its own process (``python -m fes_stimulator_bridge.bridge_node``) with the
shipped ``config/params/able_bodied.yaml`` (limits 400 us / 70 mA, calibration saturation
350 us at 60 mA, dead-man 0.1 s) against the emulator of its protocol on a pseudo-terminal in
this process, and each test is judged by what reached the device: the emulator's log of its
output (on/off with time) and the updates it received. The tests taking ``serial_protocol`` run
for ScienceMode2 (RehaStim2 emulator) and ScienceMode1 (RehaStim emulator, no device watchdog).

Where a condition cannot be made from outside a process (a stalled executor, a link that fails
once), the node or the transport runs in this process, still judged at the device.
"""

import os
from pathlib import Path
import signal
import subprocess
import time

from fes_common import qos, topics
from fes_common.realtime import _realtime_permitted, BRIDGE_ABOVE_LOOP, LOOP_RT_PRIORITY_ENV
from fes_model.profile import load_profile
from fes_msgs.msg import ExcitationPlan, MuscleExcitation, StimulatorStatus
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
import pytest
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from std_msgs.msg import Bool
from std_srvs.srv import Trigger
import yaml

from fes_stimulator_bridge import core, safety
from fes_stimulator_bridge import sciencemode2 as sm2
from fes_stimulator_bridge import transport as tp
from fes_stimulator_bridge import transport_sm1 as tp1
from fes_stimulator_bridge.bridge_node import host_deadman_s
from fes_stimulator_bridge.device import RehaStim2Device
from fes_stimulator_bridge.emulator_sm1 import RehaStimDevice

pytestmark = pytest.mark.usefixtures('ros_context')

PARAMS = Path(__file__).resolve().parents[3] / 'config' / 'params' / 'able_bodied.yaml'
DEADMAN_S = 0.1                      # able_bodied.yaml
HOST_DEADMAN_S = host_deadman_s(DEADMAN_S)
#: Slack of a check on the device's output: the bridge's 5 ms tick, one ack round trip, the
#: emulator's 10 ms poll and scheduling of three processes on two cores.
SLACK_S = 0.15
PW_STEP_US = 100                     # 5000 us/s x 0.02 s (able_bodied.yaml)
SATURATION = (350, 60)               # able_bodied calibration at excitation 1.0


class BridgeProcess:
    """The bridge as a process against the protocol's emulator on a pty (see the module doc)."""

    def __init__(self, tmp_path, protocol, peer, executor, bridge_command, params=(),
                 params_files=(PARAMS,)):
        self.protocol, self.peer, self.executor = protocol, peer, executor
        link = str(tmp_path / 'stimulator')
        self.emu = protocol.emulator(link)
        self.emu.start()
        self.log_path = tmp_path / 'bridge.log'
        self._log = open(self.log_path, 'w')
        cmd = bridge_command(f'transport:={protocol.transport}', f'serial_port:={link}',
                             *params, params_files=params_files)
        self.proc = subprocess.Popen(cmd, env=dict(os.environ), stdout=self._log,
                                     stderr=subprocess.STDOUT)

    @property
    def device(self):
        return self.emu.device

    def output(self) -> str:
        """The bridge's log so far."""
        self._log.flush()
        return self.log_path.read_text()

    def spin(self, seconds: float) -> None:
        """Spin the peer for ``seconds`` without publishing (the controller is silent)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.005)

    def drive(self, seconds: float, u: float = 1.0) -> float:
        """Publish ``u`` on every muscle at 50 Hz for ``seconds``; return the last send time."""
        start, sent, last = time.monotonic(), 0, time.monotonic()
        while time.monotonic() - start < seconds:
            target = start + 0.02 * sent
            while time.monotonic() < target:
                self.executor.spin_once(timeout_sec=max(0.0, target - time.monotonic()))
            self.peer.send([u] * 4)
            last = time.monotonic()
            sent += 1
        return last

    def drive_with_plan(self, seconds: float, u: float, plan_rows) -> float:
        """As :meth:`drive`, each command with its plan (same stamp); return the last time."""
        # One plan publisher for the test, matched before the first plan and kept: a reliable
        # message written just before its publisher is destroyed may never arrive, and the
        # last command's plan is the one the test is about (it was lost now and then: no row
        # played).
        pub = getattr(self, '_plan_pub', None)
        if pub is None:
            pub = self._plan_pub = self.peer.node.create_publisher(
                ExcitationPlan, topics.EXCITATION_PLAN, qos.COMMAND_QOS)
            deadline = time.monotonic() + 10.0
            while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
                self.executor.spin_once(timeout_sec=0.05)
            assert pub.get_subscription_count() >= 1, 'the bridge never subscribed to plans'
        start, sent, last = time.monotonic(), 0, time.monotonic()
        while time.monotonic() - start < seconds:
            target = start + 0.02 * sent
            while time.monotonic() < target:
                self.executor.spin_once(timeout_sec=max(0.0, target - time.monotonic()))
            stamp = self.peer.node.get_clock().now().to_msg()
            plan = ExcitationPlan()
            plan.header.stamp = stamp
            plan.step_s = 0.02
            plan.num_steps = len(plan_rows)
            plan.excitation = [float(v) for row in plan_rows for v in row]
            pub.publish(plan)
            msg = MuscleExcitation()
            msg.header.stamp = stamp
            msg.excitation = [float(u)] * 4
            self.peer.pub.publish(msg)
            last = time.monotonic()
            sent += 1
        return last

    def status(self):
        return self.peer.status[-1] if self.peer.status else None

    def wait_state(self, state: int, timeout_s: float = 20.0) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)
            if self.status() is not None and self.status().state == state:
                return True
            if self.proc.poll() is not None:
                return False
        return False

    def start_stimulating(self, seconds: float = 0.6) -> None:
        """Wait until active, then drive at full excitation until the device is at saturation."""
        assert self.wait_state(StimulatorStatus.STATE_ACTIVE), self.output()
        end = time.monotonic() + 10.0
        while time.monotonic() < end:
            self.drive(0.1)
            pulses = self.device.pulses
            if pulses and all((pw, cur) == SATURATION for _, pw, cur in pulses):
                break
        self.drive(seconds)
        assert self.device.stimulating, f'{self.traffic()}\n{self.output()}'

    def traffic(self) -> str:
        """What the device received, for a failure's message: count, span, the largest gap.

        A host dead-man stop while the test drove the bridge means 200 ms without an
        acknowledged update: a gap as long in what the device received says the bridge sent
        nothing (or the emulator read nothing) meanwhile; short gaps, that the acks came late.
        """
        times = [t for t, _ in self.device.received]
        if len(times) < 2:
            return f'the device received {len(times)} command(s)'
        gaps = [b - a for a, b in zip(times, times[1:])]
        k = max(range(len(gaps)), key=gaps.__getitem__)
        now = time.monotonic()
        return (f'the device received {self.device.received.count} commands, the kept ones '
                f'from {times[0] - now:+.3f} s to {times[-1] - now:+.3f} s; largest gap '
                f'{gaps[k] * 1e3:.0f} ms from {times[k] - now:+.3f} s')

    def call(self, srv_type, name: str, request, timeout_s: float = 5.0):
        client = self.peer.node.create_client(srv_type, name)
        try:
            assert client.wait_for_service(timeout_sec=timeout_s), name
            future = client.call_async(request)
            end = time.monotonic() + timeout_s
            while not future.done() and time.monotonic() < end:
                self.executor.spin_once(timeout_sec=0.01)
            assert future.done(), f'{name} did not answer'
            return future.result()
        finally:
            self.peer.node.destroy_client(client)

    def signal(self, *signals, interval_s: float = 0.01, timeout_s: float = 10.0) -> int:
        """Send the signals in turn, ``interval_s`` apart; return the exit status."""
        for sig in signals:
            if self.proc.poll() is None:
                self.proc.send_signal(sig)
            time.sleep(interval_s)
        return self.proc.wait(timeout=timeout_s)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        self.emu.stop()
        if getattr(self, '_plan_pub', None) is not None:
            self.peer.node.destroy_publisher(self._plan_pub)  # the next test's bridge must not
            self._plan_pub = None                             # see a second plan publisher

    def assert_off_from(self, start_s: float, end_s: float = None) -> None:
        """The device's output was off for the whole of [start_s, end_s]."""
        end_s = time.monotonic() if end_s is None else end_s
        assert not self.emu.stimulating_during(start_s, end_s), (
            self.emu.output_log, self.output())


@pytest.fixture
def bridge_process(tmp_path, peer, executor, bridge_command):
    """Return ``start(protocol, params=(), params_files=(PARAMS,))`` -> :class:`BridgeProcess`."""
    started = []

    def start(protocol, params=(), params_files=(PARAMS,)):
        started.append(BridgeProcess(tmp_path, protocol, peer, executor, bridge_command,
                                     params, params_files))
        return started[-1]

    yield start
    for bridge in started:
        bridge.close()


# -- 1. reset ----------------------------------------------------------------------------------
def test_reset_while_stimulating_stops_the_device(serial_protocol, bridge_process):
    bridge = bridge_process(serial_protocol)
    bridge.start_stimulating()
    response = bridge.call(Trigger, topics.RESET_SERVICE, Trigger.Request())
    answered = time.monotonic()
    assert response.success, response.message
    bridge.spin(2.0)                               # the controller goes silent
    bridge.assert_off_from(answered)
    assert serial_protocol.stopped_by_host(bridge.device)
    assert bridge.status().state == StimulatorStatus.STATE_ACTIVE
    assert list(bridge.status().pulse_width_us) == [0.0] * 4


# -- 2. use_sim_time ---------------------------------------------------------------------------
def _silence_stops_within_the_dead_man(bridge):
    last = bridge.drive(0.3)
    bridge.spin(2.0)
    bridge.assert_off_from(last + DEADMAN_S + SLACK_S)
    off = bridge.emu.last_off_s()
    assert off is not None and off - last <= DEADMAN_S + SLACK_S, (off - last)


def test_use_sim_time_set_at_run_time_is_refused_and_cannot_stall_the_dead_man(
        serial_protocol, bridge_process):
    bridge = bridge_process(serial_protocol)
    bridge.start_stimulating()
    request = SetParameters.Request()
    request.parameters = [Parameter('use_sim_time', value=True).to_parameter_msg()]
    result = bridge.call(SetParameters, '/stimulator_bridge/set_parameters', request)
    assert not result.results[0].successful
    assert 'steady clock' in result.results[0].reason
    _silence_stops_within_the_dead_man(bridge)


def test_started_with_use_sim_time_and_no_clock_the_dead_man_still_stops(serial_protocol,
                                                                         bridge_process):
    bridge = bridge_process(serial_protocol, params=('use_sim_time:=true',))
    bridge.start_stimulating()
    _silence_stops_within_the_dead_man(bridge)


# -- 3. a stalled control path (node in this process: its executor stops) ----------------------
def test_stalled_executor_transport_stops_the_device_without_keepalive(
        tmp_path, serial_protocol, make_bridge, peer, executor, spin_until):
    emu = serial_protocol.emulator(str(tmp_path / 'stimulator'))
    emu.start()
    try:
        node = make_bridge(transport=serial_protocol.transport,
                           serial_port=str(tmp_path / 'stimulator'),
                           deadman_timeout_s=DEADMAN_S)
        executor.add_node(node)
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS, node._fail_reason
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
        assert spin_until(executor, lambda: peer.pub.get_subscription_count() > 0)

        def stimulating():
            peer.send([1.0] * 4)
            return emu.device.stimulating
        assert spin_until(executor, stimulating)
        for _ in range(20):
            peer.send([1.0] * 4)
            spin_until(executor, lambda: False, 0.02)
        last = time.monotonic()
        received_before = emu.device.received.count
        time.sleep(3.0)                    # the executor stalls: no tick, no callbacks
        off = emu.last_off_s()
        assert off is not None and off - last <= HOST_DEADMAN_S + SLACK_S, emu.output_log
        assert not emu.stimulating_during(last + HOST_DEADMAN_S + SLACK_S, time.monotonic())
        if serial_protocol.transport == 'serial':      # no Watchdog fed the stalled output
            later = [p.command for _, p in emu.device.received.since(received_before)]
            assert sm2.WATCHDOG not in later, later
        assert node.core.transport.fault().code == safety.FAULT_DEADMAN_TIMEOUT
        spin_until(executor, lambda: False, 0.2)
        assert node.core.gate.latched_fault
    finally:
        emu.stop()


# -- 4. a fault on a link that still works -----------------------------------------------------
class FlakyLink(tp.DeviceLink):
    """The in-process device link, with reads or writes that fail on demand."""

    def __init__(self, device=None):
        super().__init__(device)
        self.fail_reads = 0
        self.fail_writes_until_s = 0.0

    def read(self, timeout_s):
        if self.fail_reads:
            self.fail_reads -= 1
            raise OSError('read failed (injected)')
        return super().read(timeout_s)

    def write(self, data):
        if time.monotonic() < self.fail_writes_until_s:
            raise OSError('write timed out (injected)')
        super().write(data)


def _flaky(protocol_name):
    if protocol_name == 'sciencemode2':
        link = FlakyLink(RehaStim2Device(lambda data: None, time.monotonic()))
        return tp.ScienceMode2Transport(link, 'flaky', host_deadman_s=HOST_DEADMAN_S), link
    link = FlakyLink(RehaStimDevice(lambda data: None, time.monotonic()))
    return tp1.ScienceMode1Transport(link, 'flaky', host_deadman_s=HOST_DEADMAN_S), link


CFG = sm2.ChannelListConfig((1, 2, 3, 4), sm2.main_time_code(0.03), sm2.inter_pulse_code(0.008))
PULSES = [(0, 350, 60)] * 4


@pytest.mark.parametrize('protocol_name', ['sciencemode2', 'sciencemode1'])
@pytest.mark.parametrize('failure', ['one_read_error', 'one_write_timeout',
                                     'writes_fail_for_0.3_s'])
def test_fault_on_a_working_link_sends_stop(protocol_name, failure, wait_until):
    transport, link = _flaky(protocol_name)
    transport.open(CFG)
    try:
        transport.update(PULSES)
        device = link.device
        assert device.stimulating
        start = time.monotonic()
        if failure == 'one_read_error':
            link.fail_reads = 1
        else:
            link.fail_writes_until_s = start + (0.3 if failure.startswith('writes') else 0.0)
            if failure == 'one_write_timeout':
                link.fail_writes_until_s = float('inf')
            with pytest.raises(tp.TransportFault):
                transport.update(PULSES)
            if failure == 'one_write_timeout':
                link.fail_writes_until_s = 0.0       # the next write gets through
        assert wait_until(lambda: transport.fault() is not None, 1.0)
        budget = 0.3 + 2 * tp.STOP_RETRY_S if failure.startswith('writes') else 0.1
        assert wait_until(lambda: not device.stimulating, budget + 0.2), transport.fault()
        assert time.monotonic() - start <= budget + 0.2
        assert transport.stops_after_fault >= 1
    finally:
        transport.close()


@pytest.mark.parametrize('protocol_name', ['sciencemode2', 'sciencemode1'])
def test_stop_requests_after_a_fault_reach_the_device_again(protocol_name, wait_until):
    """A faulted transport: every later stop request (e-stop, deactivate) writes a stop."""
    transport, link = _flaky(protocol_name)
    limits = safety.SafetyLimits([400.0] * 4, [70.0] * 4, [1e6] * 4, [1e6] * 4, DEADMAN_S)
    cfg = core.BridgeConfig(limits, tuple(load_profile('able_bodied').recruitment),
                            frequency_hz=33.0)
    bridge = core.BridgeCore(cfg, lambda: transport)
    bridge.configure()
    bridge.activate()
    try:
        bridge.handle_excitation([1.0] * 4)
        link.fail_reads = 1                          # fault: stop sent and reached the device
        assert wait_until(lambda: transport.fault() is not None, 1.0)
        assert wait_until(lambda: not link.device.stimulating, 0.2)
        sent = transport.stops_after_fault
        bridge.emergency_stop('test')
        assert transport.stops_after_fault == sent + 1
        bridge.deactivate()
        assert transport.stops_after_fault == sent + 2
    finally:
        bridge.cleanup()


# -- 5. signals --------------------------------------------------------------------------------
@pytest.mark.parametrize('signals', [
    (signal.SIGHUP,), (signal.SIGQUIT,), (signal.SIGINT, signal.SIGINT),
    (signal.SIGINT,) * 30, (signal.SIGTERM, signal.SIGINT, signal.SIGHUP, signal.SIGINT)],
    ids=['sighup', 'sigquit', 'double_sigint', 'sigint_burst', 'mixed'])
def test_signals_end_the_node_with_the_stop_on_the_device(serial_protocol, bridge_process,
                                                          signals):
    bridge = bridge_process(serial_protocol)
    bridge.start_stimulating(0.3)
    rc = bridge.signal(*signals, interval_s=0.005)
    assert rc == 0, bridge.output()
    assert 'Traceback' not in bridge.output(), bridge.output()
    commands = serial_protocol.commands(bridge.device)
    last_update = max(i for i, c in enumerate(commands) if c == serial_protocol.update)
    assert serial_protocol.stop in commands[last_update:], commands[-5:]
    assert serial_protocol.stopped_by_host(bridge.device)
    bridge.assert_off_from(time.monotonic())


def test_the_bridge_runs_one_above_the_loop_priority_and_still_stops(sciencemode2_protocol,
                                                                     bridge_process,
                                                                     monkeypatch):
    """Asked for the loop's real-time priority, every thread of the bridge takes one above it.

    So a command, a stop or a dead-man tick does not wait for a CPU behind the controller's
    solve (fes_common.realtime.BRIDGE_ABOVE_LOOP). Where real-time scheduling is not
    permitted the bridge says so and runs on. Either way SIGINT still ends it with the stop on
    the device.
    """
    monkeypatch.setenv(LOOP_RT_PRIORITY_ENV, '7')
    bridge = bridge_process(sciencemode2_protocol)
    bridge.start_stimulating(0.3)
    pid = bridge.proc.pid
    threads = []
    for tid in sorted(int(n) for n in os.listdir(f'/proc/{pid}/task')):
        try:
            threads.append((os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority))
        except ProcessLookupError:
            continue                               # a thread that ended meanwhile
    assert len(threads) >= 3                       # the executor's and the middleware's
    if _realtime_permitted(7 + BRIDGE_ABOVE_LOOP):
        assert threads == [(os.SCHED_RR, 7 + BRIDGE_ABOVE_LOOP)] * len(threads), threads
    else:
        assert 'cannot enter real-time scheduling' in bridge.output(), bridge.output()
    rc = bridge.signal(signal.SIGINT)
    assert rc == 0, bridge.output()
    assert sciencemode2_protocol.stopped_by_host(bridge.device)
    bridge.assert_off_from(time.monotonic())


# -- 6, 7. onsets are one rate step, on the wire -----------------------------------------------
def _first_nonzero_after(updates, t0):
    for t, pulses in updates:
        if t >= t0 and any(pw > 0 for _, pw, _ in pulses):
            return pulses
    return None


def _assert_rate_limited_on_the_wire(updates):
    """Every update raises a channel by at most 100 us from the previous one (zero included)."""
    previous = None
    for t, pulses in updates:
        widths = [pw for _, pw, _ in pulses]
        base = previous if previous is not None else [0] * len(widths)
        assert all(w - b <= PW_STEP_US for w, b in zip(widths, base)), (base, widths)
        previous = widths


def test_onsets_after_activation_deadman_and_estop_are_one_rate_step(serial_protocol,
                                                                     bridge_process):
    bridge = bridge_process(serial_protocol)
    assert bridge.wait_state(StimulatorStatus.STATE_ACTIVE), bridge.output()
    t0 = time.monotonic()
    bridge.start_stimulating(0.2)
    first = _first_nonzero_after(serial_protocol.updates(bridge.device), t0)
    assert first and max(pw for _, pw, _ in first) <= PW_STEP_US, first
    # dead-man stop, then excitation again
    bridge.spin(DEADMAN_S + SLACK_S + 0.1)
    assert not bridge.device.stimulating
    t1 = time.monotonic()
    bridge.drive(0.3)
    first = _first_nonzero_after(serial_protocol.updates(bridge.device), t1)
    assert first and max(pw for _, pw, _ in first) <= PW_STEP_US, first
    # emergency stop on the topic, reset, excitation again
    estop = bridge.peer.node.create_publisher(Bool, topics.EMERGENCY_STOP, qos.COMMAND_QOS)
    end = time.monotonic() + 5.0
    while bridge.device.stimulating and time.monotonic() < end:
        estop.publish(Bool(data=True))
        bridge.drive(0.02)
    assert not bridge.device.stimulating
    assert bridge.call(Trigger, topics.RESET_SERVICE, Trigger.Request()).success
    t2 = time.monotonic()
    bridge.drive(0.3)
    first = _first_nonzero_after(serial_protocol.updates(bridge.device), t2)
    assert first and max(pw for _, pw, _ in first) <= PW_STEP_US, first
    _assert_rate_limited_on_the_wire(serial_protocol.updates(bridge.device))


# -- 8. charge limits --------------------------------------------------------------------------
def test_triplets_beyond_the_charge_per_second_limit_refuse_to_configure(
        sciencemode2_protocol, bridge_process):
    bridge = bridge_process(sciencemode2_protocol, params=(
        'pulse_modes:=[triplet, triplet, triplet, triplet]', 'frequency_hz:=41.0'))
    assert bridge.wait_state(StimulatorStatus.STATE_UNCONFIGURED, 20.0)
    end = time.monotonic() + 10.0
    while 'max_charge_per_s_uc' not in bridge.status().fault_reason and time.monotonic() < end:
        bridge.spin(0.05)
    assert 'max_charge_per_s_uc' in bridge.status().fault_reason, bridge.output()
    assert '2583 uC/s' in bridge.status().fault_reason        # 21 uC x 3 x 41 Hz
    bridge.drive(0.5)
    assert not bridge.emu.stimulating_during(0.0, time.monotonic())


# -- 9. the emergency stop latch survives lifecycle transitions --------------------------------
def _transition(bridge, transition_id):
    request = ChangeState.Request()
    request.transition.id = transition_id
    response = bridge.call(ChangeState, '/stimulator_bridge/change_state', request)
    assert response.success, transition_id


def test_emergency_stop_latch_survives_lifecycle_transitions_until_reset(
        serial_protocol, bridge_process):
    bridge = bridge_process(serial_protocol)
    bridge.start_stimulating(0.2)
    response = bridge.call(Trigger, topics.EMERGENCY_STOP_SERVICE, Trigger.Request())
    latched = time.monotonic()
    assert response.success
    for transition in (Transition.TRANSITION_DEACTIVATE, Transition.TRANSITION_CLEANUP,
                       Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
        _transition(bridge, transition)
        bridge.drive(0.2)
    bridge.drive(0.5)
    bridge.assert_off_from(latched)
    assert bridge.status().emergency_stop_latched
    assert bridge.status().state == StimulatorStatus.STATE_EMERGENCY_STOP
    assert bridge.call(Trigger, topics.RESET_SERVICE, Trigger.Request()).success
    bridge.drive(0.5)
    assert bridge.device.stimulating         # only the reset service cleared it


# -- 10. the limits in force: shown, and never silently another file's -------------------------
def test_status_and_log_carry_the_limits_in_force(sciencemode2_protocol, bridge_process):
    bridge = bridge_process(sciencemode2_protocol)
    bridge.start_stimulating(0.1)
    status = bridge.status()
    assert list(status.max_pulse_width_us) == [400.0] * 4
    assert list(status.max_current_ma) == [70.0] * 4
    assert list(status.max_charge_per_pulse_uc) == [28.0] * 4
    assert list(status.max_charge_per_s_uc) == [1000.0] * 4
    assert status.deadman_timeout_s == DEADMAN_S
    assert status.host_deadman_timeout_s == pytest.approx(HOST_DEADMAN_S)
    assert status.rate_limit_period_s == 0.02
    assert status.command_source_node == bridge.peer.node.get_name()
    assert 'max_current_ma [70, 70, 70, 70]' in bridge.output()


@pytest.mark.parametrize('second,words', [
    ("max_current_ma: ['50', '50', '50', '50']", "'max_current_ma' is ['50', '50', '50', '50']"),
    ('max_current_ma: [50, 50, 50, 50]', 'expected double array'),
    ('deadman_timeout_s: 1', "'deadman_timeout_s' is 1 (integer)"),
    ('max_curent_ma: [50.0, 50.0, 50.0, 50.0]', "unknown parameter 'max_curent_ma'")],
    ids=['strings', 'integers', 'integer_for_double', 'misspelt'])
def test_a_wrong_value_in_any_parameter_file_refuses_configure_by_name(
        tmp_path, sciencemode2_protocol, bridge_process, second, words):
    extra = tmp_path / 'second.yaml'
    extra.write_text(f'stimulator_bridge:\n  ros__parameters:\n    {second}\n')
    bridge = bridge_process(sciencemode2_protocol, params_files=(PARAMS, extra))
    end = time.monotonic() + 20.0
    while time.monotonic() < end and not (bridge.status() and words in
                                          bridge.status().fault_reason):
        bridge.spin(0.05)
    assert bridge.status() and words in bridge.status().fault_reason, bridge.output()
    assert str(extra) in bridge.status().fault_reason
    assert bridge.status().state == StimulatorStatus.STATE_UNCONFIGURED
    bridge.drive(0.5)
    assert not bridge.emu.stimulating_during(0.0, time.monotonic())


# -- 11. no input ends the ScienceMode2 reader -------------------------------------------------
def test_unknown_command_without_data_is_a_fault_at_once_and_stops(sciencemode2_protocol,
                                                                   bridge_process):
    bridge = bridge_process(sciencemode2_protocol)
    bridge.start_stimulating(0.2)
    sent = time.monotonic()
    bridge.emu._send(sm2.encode(0, sm2.UNKNOWN_COMMAND, b''))
    end = time.monotonic() + 2.0
    while time.monotonic() < end and \
            bridge.status().fault != StimulatorStatus.FAULT_TRANSPORT_ERROR:
        bridge.drive(0.02)
    assert bridge.status().fault == StimulatorStatus.FAULT_TRANSPORT_ERROR, bridge.output()
    assert 'UnknownCommand without data' in bridge.status().fault_reason
    off = bridge.emu.last_off_s()
    assert off is not None and off - sent <= SLACK_S, (off - sent)
    # The reader survived the frame (no TypeError in its thread) and the device stays off.
    bridge.drive(0.3)
    assert not bridge.device.stimulating
    assert 'TypeError' not in bridge.output()


# -- 12. who may command it --------------------------------------------------------------------
def test_a_second_publisher_stops_the_device_and_is_named(serial_protocol, bridge_process):
    bridge = bridge_process(serial_protocol)
    bridge.start_stimulating(0.3)
    intruder = rclpy.create_node('forgotten_topic_pub')
    pub = intruder.create_publisher(MuscleExcitation, topics.EXCITATION, qos.COMMAND_QOS)
    bridge.executor.add_node(intruder)
    try:
        appeared = time.monotonic()
        end = appeared + 5.0
        while time.monotonic() < end and bridge.status().fault != \
                StimulatorStatus.FAULT_COMMAND_SOURCE:
            bridge.drive(0.02)             # the configured source goes on commanding
        flagged = time.monotonic()
        assert bridge.status().fault == StimulatorStatus.FAULT_COMMAND_SOURCE, bridge.output()
        while time.monotonic() < flagged + 5.0 and '/forgotten_topic_pub' not in \
                bridge.status().fault_reason:     # named once DDS announced its node
            bridge.drive(0.02)
        status = bridge.status()
        assert '/forgotten_topic_pub' in status.fault_reason, status.fault_reason
        assert status.state == StimulatorStatus.STATE_FAULT
        bridge.drive(1.0)
        bridge.assert_off_from(flagged + SLACK_S)
        # Reset is refused while the other publisher is there; it works once it is gone.
        assert not bridge.call(Trigger, topics.RESET_SERVICE, Trigger.Request()).success
        intruder.destroy_publisher(pub)
        pub = None
        end = time.monotonic() + 5.0
        while time.monotonic() < end:
            bridge.spin(0.1)
            if bridge.call(Trigger, topics.RESET_SERVICE, Trigger.Request()).success:
                break
        bridge.drive(0.5)
        assert bridge.device.stimulating
    finally:
        bridge.executor.remove_node(intruder)
        intruder.destroy_node()


def test_commands_from_a_node_that_is_not_the_source_are_refused(sciencemode2_protocol,
                                                                 bridge_process):
    bridge = bridge_process(sciencemode2_protocol, params=('command_source_node:=controller',))
    end = time.monotonic() + 20.0
    while time.monotonic() < end and not (bridge.status() and bridge.status().fault ==
                                          StimulatorStatus.FAULT_COMMAND_SOURCE):
        bridge.drive(0.02)
    assert bridge.status().fault == StimulatorStatus.FAULT_COMMAND_SOURCE, bridge.output()
    assert f'/{bridge.peer.node.get_name()}' in bridge.status().fault_reason
    assert "'controller'" in bridge.status().fault_reason
    bridge.drive(0.5)
    assert not bridge.emu.stimulating_during(0.0, time.monotonic())


# -- plan hold (the controller's plan played while its next command is late) -------------------
PLAN_HOLD_S = yaml.safe_load(PARAMS.read_text())['stimulator_bridge']['ros__parameters'][
    'plan_hold_max_s']                 # able_bodied.yaml


def test_a_late_command_plays_the_plan_then_the_dead_man_stops(serial_protocol, bridge_process):
    bridge = bridge_process(serial_protocol)
    bridge.start_stimulating(0.2)
    rows = [[max(0.0, 1.0 - 0.04 * k)] * 4 for k in range(25)]   # a ramp down: no rate limit
    last = bridge.drive_with_plan(0.4, 1.0, rows)
    bridge.spin(1.0)                                              # the controller stalls
    played = [(t, pulses) for t, pulses in serial_protocol.updates(bridge.device)
              if t > last + 0.01]
    widths = [max(pw for _, pw, _ in pulses) for _, pulses in played]
    during = [w for (t, _), w in zip(played, widths) if w > 0]
    assert len(set(during)) >= 5, widths                          # plan rows, one by one
    assert during == sorted(during, reverse=True) and max(during) < 350
    lit = [(round(t - last, 3), w) for (t, _), w in zip(played, widths) if w > 0]
    print('non-zero updates after the last command (s after it, us):', lit)
    assert all(t <= PLAN_HOLD_S + SLACK_S for t, _ in lit), lit
    off = bridge.emu.last_off_s()
    assert off is not None and off - last <= PLAN_HOLD_S + DEADMAN_S + SLACK_S, off - last
    bridge.assert_off_from(last + PLAN_HOLD_S + DEADMAN_S + SLACK_S)
    status = bridge.status()
    assert status.plan_steps_played >= 5 and status.plan_hold_max_s == PLAN_HOLD_S
    assert 'plan hold ended' in status.plan_hold_reason


def test_a_plan_from_another_node_stops_the_device(sciencemode2_protocol, bridge_process):
    bridge = bridge_process(sciencemode2_protocol)
    bridge.start_stimulating(0.3)
    intruder = rclpy.create_node('stray_planner')
    pub = intruder.create_publisher(ExcitationPlan, topics.EXCITATION_PLAN, qos.COMMAND_QOS)
    try:
        end = time.monotonic() + 5.0
        while time.monotonic() < end and bridge.status().fault != \
                StimulatorStatus.FAULT_COMMAND_SOURCE:
            bridge.drive(0.02)
        assert bridge.status().fault == StimulatorStatus.FAULT_COMMAND_SOURCE, bridge.output()
        assert topics.EXCITATION_PLAN in bridge.status().fault_reason
        flagged = time.monotonic()
        bridge.drive(0.5)
        bridge.assert_off_from(flagged + SLACK_S)
    finally:
        intruder.destroy_publisher(pub)
        intruder.destroy_node()

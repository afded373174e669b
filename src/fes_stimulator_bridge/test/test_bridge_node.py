"""The stimulator_bridge lifecycle node: transitions, topics, services, SIGTERM sends stop.

Fixtures (``peer``, ``make_bridge``, ``spin_until``, ``serial_protocol``) are in conftest.py;
the tests taking ``serial_protocol`` run for ScienceMode2 and ScienceMode1.
"""

import os
import signal
import subprocess

from fes_common import qos, topics
from fes_msgs.msg import MuscleExcitation, StimulationCommand, StimulatorStatus
from fes_stimulator_bridge import bridge_node, safety
import pytest
import rclpy
from rclpy.lifecycle import TransitionCallbackReturn
from std_srvs.srv import Trigger


def test_lifecycle_transitions_gate_output(make_bridge, peer, executor, spin_until):
    node = make_bridge()
    executor.add_node(node)
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    device = node.core.transport.link.device
    assert spin_until(executor, lambda: peer.pub.get_subscription_count() > 0)
    peer.send([0.5] * 4)                         # configured, not active: nothing sent
    spin_until(executor, lambda: False, 0.2)
    assert not device.stimulating and node.core.commands_received >= 1
    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS

    def stimulating():
        peer.send([0.5] * 4)
        return device.stimulating and any(m.pulse_width_us[0] > 0 for m in peer.delivered)
    assert spin_until(executor, stimulating)
    last = peer.delivered[-1]
    assert list(last.channel) == [1, 2, 3, 4] and last.frequency_hz == 33.0
    assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    assert not device.stimulating
    assert spin_until(executor, lambda: list(peer.delivered[-1].pulse_width_us) == [0.0] * 4)
    assert spin_until(executor, lambda: peer.status and peer.status[-1].state
                      == StimulatorStatus.STATE_INACTIVE)
    assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
    assert node.core is None


@pytest.mark.parametrize('kind,params,words', [
    ('serial', dict(serial_port='/nonexistent/tty', init_timeout_s=0.2),
     'cannot open serial port'),
    ('mock_sciencemode1', dict(max_current_ma=[100.0, 100.0, 100.0, 130.0]),
     'RehaStim maximum of 126 mA'),
    ('mock_sciencemode1', dict(pulse_modes=['triplet', 'single', 'single', 'single'],
                               frequency_hz=40.0, max_charge_per_s_uc=[5000.0] * 4),
     'shorter than 3 pulse'),
    ('mock', dict(pulse_modes=['triplet', 'single', 'single', 'single'], frequency_hz=40.0),
     'beyond max_charge_per_s_uc'),
    ('serial_sciencemode1', dict(serial_port='/nonexistent/tty'), 'cannot open serial port'),
])
def test_configure_failures_are_clean_and_name_the_reason(make_bridge, peer, executor, spin_until,
                                                          kind, params, words):
    node = make_bridge(transport=kind, **params)
    executor.add_node(node)
    assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
    assert spin_until(executor, lambda: peer.status and words in peer.status[-1].fault_reason)
    assert peer.status[-1].state == StimulatorStatus.STATE_UNCONFIGURED


def test_emergency_stop_service_latches_and_reset_clears(make_bridge, peer, executor, spin_until):
    node = make_bridge()
    executor.add_node(node)
    estop = peer.node.create_client(Trigger, topics.EMERGENCY_STOP_SERVICE)
    reset = peer.node.create_client(Trigger, topics.RESET_SERVICE)
    node.trigger_configure()
    node.trigger_activate()
    device = node.core.transport.link.device
    assert spin_until(executor, lambda: estop.service_is_ready() and reset.service_is_ready())

    def stimulating():
        peer.send([0.5] * 4)
        return device.stimulating
    assert spin_until(executor, stimulating)
    future = estop.call_async(Trigger.Request())
    assert spin_until(executor, future.done) and future.result().success
    assert not device.stimulating
    assert not spin_until(executor, stimulating, 0.3)     # latched
    assert peer.status[-1].emergency_stop_latched
    future = reset.call_async(Trigger.Request())
    assert spin_until(executor, future.done) and future.result().success
    assert spin_until(executor, stimulating)


@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGINT])
def test_signal_sends_stop_before_exit(tmp_path, sig, serial_protocol, peer, executor,
                                       spin_until, bridge_command):
    link = str(tmp_path / 'stimulator')
    emu = serial_protocol.emulator(link)
    emu.start()
    proc = subprocess.Popen(
        bridge_command(f'transport:={serial_protocol.transport}', f'serial_port:={link}',
                       'deadman_timeout_s:=1.0'),
        env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        def stimulating():
            peer.send([0.5] * 4)
            return emu.device.stimulating
        assert spin_until(executor, stimulating, 15.0), proc.stdout.read1().decode()
        proc.send_signal(sig)
        rc = proc.wait(timeout=10.0)
        assert rc == 0, proc.stdout.read().decode()
        commands = serial_protocol.commands(emu.device)
        last_update = max(i for i, c in enumerate(commands) if c == serial_protocol.update)
        assert serial_protocol.stop in commands[last_update:]
        assert serial_protocol.stopped_by_host(emu.device)
    finally:
        if proc.poll() is None:
            proc.kill()
        emu.stop()


def test_commands_skip_the_graph_query_only_while_the_source_is_verified(
        make_bridge, peer, executor, spin_until):
    """The source check is cheap per command; any change of the publishers queries the graph.

    A command from the verified source takes no ``get_publishers_info_by_topic`` (0.3 ms each
    under load, the larger part of the bridge's time per command); a second publisher, or a
    verification older than ``SOURCE_VERIFIED_MAX_AGE_S``, makes the next command query it,
    and the second publisher latches the command-source fault at that command.
    """
    node = make_bridge()
    executor.add_node(node)
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    device = node.core.transport.link.device
    assert spin_until(executor, lambda: peer.pub.get_subscription_count() > 0)

    def stimulating():
        peer.send([0.5] * 4)
        return device.stimulating
    assert spin_until(executor, stimulating)
    queries = []
    real_query = node.get_publishers_info_by_topic

    def counted(topic, *args, **kwargs):
        queries.append(topic)
        return real_query(topic, *args, **kwargs)
    node.get_publishers_info_by_topic = counted
    node._tick_timer.cancel()                    # only the commands query now
    node._check_source()                         # verified now
    queries.clear()
    received = node.core.commands_received
    for _ in range(5):
        peer.send([0.5] * 4)
        spin_until(executor, lambda: node.core.commands_received > received, 1.0)
        received = node.core.commands_received
    assert queries == [] and node.core.commands_received >= received
    # An old verification: the next command queries the graph again (and verifies anew).
    node._source_verified_s -= 2.0 * bridge_node.SOURCE_VERIFIED_MAX_AGE_S
    peer.send([0.5] * 4)
    assert spin_until(executor, lambda: len(queries) >= 2, 2.0), queries
    queries.clear()
    # A second publisher: the first command after DDS matched it queries and latches.
    intruder = rclpy.create_node('second_commander')
    pub = intruder.create_publisher(MuscleExcitation, topics.EXCITATION, qos.COMMAND_QOS)
    try:
        def faulted():
            peer.send([0.5] * 4)
            return node.core.gate.latched_fault
        assert spin_until(executor, faulted, 5.0), node.core.status()
        assert queries, 'the fault was latched without a graph query'
        assert node.core.gate.fault == safety.FAULT_COMMAND_SOURCE, node.core.gate.fault_reason
        assert '2 publishers on' in node.core.gate.fault_reason, node.core.gate.fault_reason
        assert spin_until(executor, lambda: not device.stimulating, 1.0)
    finally:
        intruder.destroy_publisher(pub)
        intruder.destroy_node()


def test_a_limited_command_is_repeated_on_the_limited_topic_only_then(
        make_bridge, peer, executor, spin_until):
    """A command the rate limits cut goes out on /fes/stimulation/limited as delivered, same stamp.

    The controller takes it as what its command became; a command delivered as asked (the
    steady path) sends nothing there.
    """
    limited = []
    peer.node.create_subscription(StimulationCommand, topics.STIMULATION_LIMITED,
                                  limited.append, qos.COMMAND_QOS)
    node = make_bridge()
    executor.add_node(node)
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    assert spin_until(executor, lambda: peer.pub.get_subscription_count() > 0
                      and node.pub_limited.get_subscription_count() > 0)
    # An onset to 0.5 everywhere is one rate step: limited, with the command's stamp.
    msg = MuscleExcitation(excitation=[0.5] * 4)
    msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 345
    peer.pub.publish(msg)

    def answer():
        return [d for d in peer.delivered if (d.header.stamp.sec, d.header.stamp.nanosec)
                == (12, 345)]
    assert spin_until(executor, lambda: limited and answer(), 2.0)
    first = limited[0]
    assert (first.header.stamp.sec, first.header.stamp.nanosec) == (12, 345)
    assert list(first.pulse_width_us) == list(answer()[0].pulse_width_us)
    assert 0.0 < max(first.pulse_width_us) < 205.0   # u = 0.5 is 205 us on the shipped curves
    # Zero is delivered as asked: nothing more on the limited topic.
    count, delivered = len(limited), len(peer.delivered)
    peer.send([0.0] * 4)
    assert spin_until(executor, lambda: len(peer.delivered) > delivered, 2.0)
    spin_until(executor, lambda: len(limited) > count, 0.3)
    assert len(limited) == count

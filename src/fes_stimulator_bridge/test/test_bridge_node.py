"""The stimulator_bridge lifecycle node: transitions, topics, services, SIGTERM sends stop."""

import os
import random
import signal
import subprocess
import sys
import time

from fes_msgs.msg import MuscleExcitation, StimulationCommand, StimulatorStatus
from fes_tools import qos, topics
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from fes_stimulator_bridge import sciencemode2 as sm2
from fes_stimulator_bridge.bridge_node import StimulatorBridgeNode
from fes_stimulator_bridge.emulator import Emulator


@pytest.fixture(scope='module', autouse=True)
def ros_context():
    os.environ['ROS_DOMAIN_ID'] = str(random.randint(1, 100))
    rclpy.init()
    yield
    rclpy.try_shutdown()


def _spin_until(executor, predicate, timeout_s=5.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not predicate():
        executor.spin_once(timeout_sec=0.01)
    return predicate()


class Peer:
    """Helper node publishing excitations and recording the bridge's outputs."""

    def __init__(self):
        self.node = rclpy.create_node(f'bridge_peer_{random.randint(0, 10**6)}')
        self.pub = self.node.create_publisher(MuscleExcitation, topics.EXCITATION,
                                              qos.COMMAND_QOS)
        self.delivered, self.status = [], []
        self.node.create_subscription(StimulationCommand, topics.STIMULATION_DELIVERED,
                                      self.delivered.append, qos.COMMAND_QOS)
        self.node.create_subscription(StimulatorStatus, topics.STIMULATOR_STATUS,
                                      self.status.append, qos.STATUS_QOS)

    def send(self, u):
        msg = MuscleExcitation()
        msg.excitation = [float(v) for v in u]
        self.pub.publish(msg)


def _bridge(**params):
    overrides = [Parameter('autostart', value=False)] + [
        Parameter(k, value=v) for k, v in params.items()]
    return StimulatorBridgeNode(parameter_overrides=overrides)


def test_lifecycle_transitions_gate_output():
    node, peer = _bridge(), Peer()
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    ex.add_node(peer.node)
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        device = node.core.transport.link.device
        assert _spin_until(ex, lambda: peer.pub.get_subscription_count() > 0)
        peer.send([0.5] * 4)                         # configured, not active: nothing sent
        _spin_until(ex, lambda: False, 0.2)
        assert not device.stimulating and node.core.commands_received >= 1
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS

        def stimulating():
            peer.send([0.5] * 4)
            return device.stimulating and any(m.pulse_width_us[0] > 0 for m in peer.delivered)
        assert _spin_until(ex, stimulating)
        last = peer.delivered[-1]
        assert list(last.channel) == [1, 2, 3, 4] and last.frequency_hz == 33.0
        assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        assert not device.stimulating
        assert _spin_until(ex, lambda: list(peer.delivered[-1].pulse_width_us) == [0.0] * 4)
        assert _spin_until(ex, lambda: peer.status and peer.status[-1].state
                           == StimulatorStatus.STATE_INACTIVE)
        assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
        assert node.core is None
    finally:
        node.destroy_node()
        peer.node.destroy_node()


def test_configure_failure_is_a_clean_failure():
    node = _bridge(transport='serial', serial_port='/nonexistent/tty', init_timeout_s=0.2)
    peer = Peer()
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    ex.add_node(peer.node)
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
        assert _spin_until(ex, lambda: peer.status and 'cannot open serial port'
                           in peer.status[-1].fault_reason)
        assert peer.status[-1].state == StimulatorStatus.STATE_UNCONFIGURED
    finally:
        node.destroy_node()
        peer.node.destroy_node()


def test_emergency_stop_service_latches_and_reset_clears():
    node, peer = _bridge(), Peer()
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    ex.add_node(peer.node)
    estop = peer.node.create_client(Trigger, topics.EMERGENCY_STOP_SERVICE)
    reset = peer.node.create_client(Trigger, topics.RESET_SERVICE)
    try:
        node.trigger_configure()
        node.trigger_activate()
        device = node.core.transport.link.device
        assert _spin_until(ex, lambda: estop.service_is_ready() and reset.service_is_ready())

        def stimulating():
            peer.send([0.5] * 4)
            return device.stimulating
        assert _spin_until(ex, stimulating)
        future = estop.call_async(Trigger.Request())
        assert _spin_until(ex, future.done) and future.result().success
        assert not device.stimulating
        assert not _spin_until(ex, stimulating, 0.3)     # latched
        assert peer.status[-1].emergency_stop_latched
        future = reset.call_async(Trigger.Request())
        assert _spin_until(ex, future.done) and future.result().success
        assert _spin_until(ex, stimulating)
    finally:
        node.destroy_node()
        peer.node.destroy_node()


@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGINT])
def test_signal_sends_stop_before_exit(tmp_path, sig):
    link = str(tmp_path / 'rehastim2')
    emu = Emulator(link)
    emu.start()
    env = dict(os.environ)
    proc = subprocess.Popen(
        [sys.executable, '-m', 'fes_stimulator_bridge.bridge_node', '--ros-args',
         '-p', 'transport:=serial', '-p', f'serial_port:={link}', '-p', 'deadman_timeout_s:=1.0'],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    peer = Peer()
    ex = SingleThreadedExecutor()
    ex.add_node(peer.node)
    try:
        def stimulating():
            peer.send([0.5] * 4)
            return emu.device.stimulating
        assert _spin_until(ex, stimulating, 15.0), proc.stdout.read1().decode()
        proc.send_signal(sig)
        rc = proc.wait(timeout=10.0)
        assert rc == 0, proc.stdout.read().decode()
        commands = [p.command for _, p in emu.device.received]
        last_start = max(i for i, c in enumerate(commands) if c == sm2.START_CHANNEL_LIST_MODE)
        assert sm2.STOP_CHANNEL_LIST_MODE in commands[last_start:]
        assert not emu.device.stimulating and emu.device.watchdog_expirations == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        peer.node.destroy_node()
        emu.stop()

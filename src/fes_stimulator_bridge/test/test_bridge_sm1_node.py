"""The stimulator_bridge node with the ScienceMode1 transports: lifecycle stops, clean configure
failures, and SIGINT/SIGTERM send a stop to the (watchdog-less) RehaStim before exit.
"""

import os
import random
import signal
import subprocess
import sys
import time

from fes_msgs.msg import MuscleExcitation, StimulatorStatus
from fes_tools import qos, topics
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter

from fes_stimulator_bridge import sciencemode1 as sm1
from fes_stimulator_bridge.bridge_node import StimulatorBridgeNode
from fes_stimulator_bridge.emulator_sm1 import Sm1Emulator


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
    """Publishes excitations and records the bridge status."""

    def __init__(self):
        self.node = rclpy.create_node(f'sm1_peer_{random.randint(0, 10**6)}')
        self.pub = self.node.create_publisher(MuscleExcitation, topics.EXCITATION,
                                              qos.COMMAND_QOS)
        self.status = []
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


def test_lifecycle_over_mock_sciencemode1_stops_on_deactivate():
    node, peer = _bridge(transport='mock_sciencemode1'), Peer()
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    ex.add_node(peer.node)
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        transport = node.core.transport
        assert transport.name == 'mock_sciencemode1'
        assert transport.host_deadman_s == pytest.approx(1.2)
        device = transport.link.device
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
        assert _spin_until(ex, lambda: peer.pub.get_subscription_count() > 0)

        def stimulating():
            peer.send([0.5] * 4)
            return device.stimulating
        assert _spin_until(ex, stimulating)
        assert _spin_until(ex, lambda: peer.status and peer.status[-1].transport
                           == 'mock_sciencemode1')
        assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        assert not device.running and device.received[-1][1].ident == sm1.IDENT_STOP
        assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
    finally:
        node.destroy_node()
        peer.node.destroy_node()


@pytest.mark.parametrize('params,words', [
    (dict(max_current_ma=[100.0, 100.0, 100.0, 130.0]), 'RehaStim maximum of 126 mA'),
    (dict(pulse_modes=['triplet', 'single', 'single', 'single'], frequency_hz=40.0),
     'shorter than 3 pulse'),
    (dict(serial_port='/nonexistent/tty'), 'cannot open serial port'),
])
def test_configure_failures_are_clean_and_name_the_reason(params, words):
    kind = 'serial_sciencemode1' if 'serial_port' in params else 'mock_sciencemode1'
    node, peer = _bridge(transport=kind, **params), Peer()
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    ex.add_node(peer.node)
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
        assert _spin_until(ex, lambda: peer.status and words in peer.status[-1].fault_reason)
        assert peer.status[-1].state == StimulatorStatus.STATE_UNCONFIGURED
    finally:
        node.destroy_node()
        peer.node.destroy_node()


@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGINT])
def test_signal_sends_stop_to_the_rehastim_before_exit(tmp_path, sig):
    link = str(tmp_path / 'rehastim')
    emu = Sm1Emulator(link)
    emu.start()
    proc = subprocess.Popen(
        [sys.executable, '-m', 'fes_stimulator_bridge.bridge_node', '--ros-args',
         '-p', 'transport:=serial_sciencemode1', '-p', f'serial_port:={link}',
         '-p', 'deadman_timeout_s:=1.0'],
        env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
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
        idents = [c.ident for _, c in emu.device.received]
        last_update = max(i for i, c in enumerate(idents) if c == sm1.IDENT_UPDATE)
        assert sm1.IDENT_STOP in idents[last_update:]
        assert not emu.device.running
    finally:
        if proc.poll() is None:
            proc.kill()
        peer.node.destroy_node()
        emu.stop()

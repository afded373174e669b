"""The controller node takes what the bridge delivered for its last command (rclpy, in process).

The node runs in this process on a private ROS domain; a probe node plays the gait player and
the plant (100 Hz) and answers one command as the stimulator bridge would, on
``/fes/stimulation/limited`` with the command's stamp: cut to zero by a rate limit, then as
commanded (the exact pulses of the recruitment curves), then for another stamp.
"""

import time

from fes_common import qos, topics
from fes_model.profile import load_profile
from fes_model.recruitment import stimulation_from_excitation
from fes_msgs.msg import GaitReference, LegState, MuscleExcitation, StimulationCommand
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from fes_controller.controller_node import ControllerNode


def _delivered(stamp, excitation, profile):
    """A StimulationCommand as the bridge sends it: pulses of ``excitation`` per muscle."""
    msg = StimulationCommand(frequency_hz=33.0)
    msg.header.stamp = stamp
    for i, u in enumerate(excitation):
        pw, cur = (stimulation_from_excitation(u, profile.muscles[i].recruitment)
                   if u > 0.0 else (0.0, 0.0))
        msg.channel[i], msg.muscle[i] = i + 1, i
        msg.pulse_width_us[i], msg.current_ma[i] = float(pw), float(cur)
        msg.excitation[i] = float(u)
    return msg


class _Rig:
    """The controller node and a probe publishing its inputs, on one executor."""

    def __init__(self, node_inputs, **params):
        self.node_inputs = node_inputs
        # No zero for a stale state while the test answers (the leg states stop after the
        # command it answers; that zero would be a push of its own).
        params.setdefault('state_timeout_s', 5.0)
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        self.node = ControllerNode(parameter_overrides=overrides)
        self.probe = rclpy.create_node('delivered_probe')
        self.commands = []
        self.probe.create_subscription(MuscleExcitation, topics.EXCITATION,
                                       self.commands.append, qos.COMMAND_QOS)
        self.leg_pub = self.probe.create_publisher(LegState, topics.LEG_STATE, qos.STATE_QOS)
        self.ref_pub = self.probe.create_publisher(GaitReference, topics.GAIT_REFERENCE,
                                                   qos.REFERENCE_QOS)
        self.delivered_pub = self.probe.create_publisher(
            StimulationCommand, topics.STIMULATION_LIMITED, qos.COMMAND_QOS)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.executor.add_node(self.probe)

    def spin(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.002)

    def play_until_stimulating(self, timeout_s=30.0):
        """Play reference and leg states at 100 Hz until a non-zero command comes back.

        The command returned is the node's last pushed one (its stamp is the pushed stamp): a
        command the timer repeats goes out with the newest leg state's stamp and pushes
        nothing, and the answers to it were ignored (2 of 5 runs alone, and a whole-suite run).
        """
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            stamp = self.probe.get_clock().now().to_msg()
            reference, leg = self.node_inputs(stamp)
            self.ref_pub.publish(reference)
            self.leg_pub.publish(leg)
            self.spin(0.01)
            if not self.commands or max(self.commands[-1].excitation) <= 0.02:
                continue
            last = self.commands[-1].header.stamp
            if (last.sec, last.nanosec) == self.node._pushed_stamp:
                return self.commands[-1]
        raise AssertionError('the controller never stimulated')

    def close(self):
        self.executor.shutdown(timeout_sec=0.0)
        self.node.destroy_node()
        self.probe.destroy_node()


@pytest.fixture
def rig(ros_domain, node_inputs):
    made = []

    def make(**params):
        made.append(_Rig(node_inputs, **params))
        return made[-1]

    yield make
    for item in made:
        item.close()


def _wait(rig, predicate, timeout_s=2.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not predicate():
        rig.spin(0.005)
    return predicate()


def test_the_delivered_answer_to_the_last_command_replaces_it(rig):
    r = rig()
    profile = load_profile('able_bodied')
    command = r.play_until_stimulating()
    # The leg states stop here, so no further step pushes a command (the timer repeats this
    # instant's command, which pushes nothing, for state_timeout_s).
    sent = np.array(command.excitation)
    np.testing.assert_array_equal(r.node.core.past[:, -1], sent)
    # Delivered as commanded (whole microseconds): nothing to correct.
    r.delivered_pub.publish(_delivered(command.header.stamp, sent, profile))
    r.spin(0.05)
    assert r.node.delivered_corrections == 0
    # Another command's stamp: not this command's answer, ignored.
    other = command.header.stamp
    other = type(other)(sec=other.sec, nanosec=(other.nanosec + 1000) % 10**9)
    r.delivered_pub.publish(_delivered(other, np.zeros(4), profile))
    r.spin(0.05)
    assert r.node.delivered_corrections == 0
    np.testing.assert_array_equal(r.node.core.past[:, -1], sent)
    # Cut to zero (a rate limit at an onset): the core's past holds what was delivered.
    r.delivered_pub.publish(_delivered(command.header.stamp, np.zeros(4), profile))
    assert _wait(r, lambda: r.node.delivered_corrections == 1)
    np.testing.assert_array_equal(r.node.core.past[:, -1], np.zeros(4))


def test_without_use_delivered_stimulation_nothing_is_subscribed(rig):
    r = rig(use_delivered_stimulation=False)
    command = r.play_until_stimulating()
    r.delivered_pub.publish(_delivered(command.header.stamp, np.zeros(4),
                                       load_profile('able_bodied')))
    r.spin(0.1)
    assert r.delivered_pub.get_subscription_count() == 0
    assert r.node.delivered_corrections == 0
    np.testing.assert_array_equal(r.node.core.past[:, -1], command.excitation)

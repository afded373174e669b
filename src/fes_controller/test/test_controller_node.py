"""The controller node: publishes at its rate, solves on leg state, stops on a stale state."""

import random
import threading
import time

from fes_msgs.msg import ControllerDiagnostics, GaitReference, GaitSample, LegState, \
    MuscleExcitation
from fes_tools import qos, topics
import pytest
import rclpy
from rclpy.executors import MultiThreadedExecutor

from fes_controller.controller_node import ControllerNode


@pytest.fixture
def ros():
    rclpy.init(domain_id=random.randint(1, 100))
    yield
    rclpy.try_shutdown()


def _reference(node, n=31, step_s=0.02):
    msg = GaitReference()
    msg.header.stamp = node.get_clock().now().to_msg()
    msg.preview_step_s = step_s
    msg.hip_angle_max_rad = 0.4
    msg.knee_angle_max_rad = 1.1
    for k in range(n):
        s = GaitSample()
        s.time_from_stamp_s = k * step_s
        s.hip_angle_rad = 0.2
        s.knee_angle_rad = 0.3 + 0.01 * k
        msg.sample.append(s)
    return msg


def test_node_publishes_at_its_rate_and_stops_on_stale_state(ros):
    ctrl = ControllerNode(parameter_overrides=[
        rclpy.parameter.Parameter('horizon_steps', value=10),
        rclpy.parameter.Parameter('state_timeout_s', value=0.2)])
    probe = rclpy.create_node('controller_probe')
    got, diags = [], []
    probe.create_subscription(MuscleExcitation, topics.EXCITATION,
                              lambda m: got.append((time.monotonic(), m)), qos.COMMAND_QOS)
    probe.create_subscription(ControllerDiagnostics, topics.CONTROLLER_DIAGNOSTICS,
                              diags.append, qos.STATE_QOS)
    pub_leg = probe.create_publisher(LegState, topics.LEG_STATE, qos.STATE_QOS)
    pub_ref = probe.create_publisher(GaitReference, topics.GAIT_REFERENCE, qos.REFERENCE_QOS)
    executor = MultiThreadedExecutor(num_threads=3)
    executor.add_node(ctrl)
    executor.add_node(probe)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 10
        while (pub_leg.get_subscription_count() < 1 or pub_ref.get_subscription_count() < 1
               or not got) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert pub_leg.get_subscription_count() >= 1 and got
        pub_ref.publish(_reference(probe))
        stamp = None
        start = time.monotonic()
        got.clear()
        diags.clear()
        while time.monotonic() - start < 1.5:
            leg = LegState()
            leg.header.stamp = probe.get_clock().now().to_msg()
            stamp = leg.header.stamp
            leg.thigh_angle_rad = 0.15
            leg.hip_angle_rad = 0.15
            leg.knee_angle_rad = 0.35
            pub_leg.publish(leg)
            time.sleep(0.01)
        window = [t for t, _ in got if t >= start + 0.5]
        rate_hz = (len(window) - 1) / (window[-1] - window[0])
        assert 40.0 <= rate_hz <= 60.0, rate_hz
        solved = [d for d in diags if d.status == 0]
        assert solved and all(d.solver == 'fast' for d in solved)
        assert any(any(v > 0 for v in m.excitation) for _, m in got)
        # The command carries the stamp of the leg state it was computed from.
        assert got[-1][1].header.stamp.sec <= stamp.sec
        # Leg state stops: within the timeout (+ one period) commands go to zero, stale status.
        stop = time.monotonic()
        time.sleep(0.6)
        late = [m for t, m in got if t > stop + 0.3]
        assert late and all(all(v == 0.0 for v in m.excitation) for m in late)
        assert diags[-1].status == ControllerDiagnostics.STATUS_STALE_STATE
        assert 'stale' in diags[-1].status_text
    finally:
        executor.shutdown()
        thread.join(timeout=5)
        ctrl.destroy_node()
        probe.destroy_node()

"""The plant node across processes: publishes at its rate, reacts to inputs, resets."""

import os
import signal
import time

import numpy as np
import pytest
import rclpy
from fes_msgs.msg import ExcitationPlan, GaitReference, GaitSample, LegState, \
    MuscleExcitation, StimulationCommand
from fes_msgs.srv import ResetLeg
from fes_common import qos, topics
from fes_common.testing import random_ros_domain, start_executable, wait_for_publishers, \
    wait_for_subscribers, wait_until
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from fes_model.plant import Plant
from fes_model.plant_node import gait_reference_to_w, gait_sample_to_w, PlantNode
from fes_model.profile import load_profile
from fes_model.recruitment import stimulation_from_excitation, stimulation_to_excitation


@pytest.fixture
def domain(monkeypatch):
    monkeypatch.setenv('ROS_DOMAIN_ID', str(random_ros_domain()))


@pytest.fixture
def probe(domain):
    rclpy.init()
    node = rclpy.create_node('plant_test_probe')
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _start(*ros_args):
    return start_executable('fes_model', 'plant', ['--ros-args', *ros_args],
                            env={'ROS_DOMAIN_ID': os.environ['ROS_DOMAIN_ID']})


def _stop(proc):
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except Exception:  # noqa: BLE001 - make sure the child goes away
            proc.kill()
            proc.wait()
    return proc.returncode


class _Collector:
    def __init__(self, node):
        self.states = []
        self.joints = []
        self.subscription = node.create_subscription(
            LegState, topics.LEG_STATE, lambda m: self.states.append((time.monotonic(), m)),
            qos.STATE_QOS)
        node.create_subscription(JointState, topics.JOINT_STATES, self.joints.append,
                                 qos.STATE_QOS)


def _spin_for(node, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.01)


def test_node_publishes_at_rate_reacts_and_resets(probe):
    proc = _start('-p', 'publish_rate_hz:=100.0', '-p', 'subject_profile:=able_bodied',
                  '-p', 'initial_knee_angle_rad:=0.6')
    try:
        got = _Collector(probe)
        exc_pub = probe.create_publisher(MuscleExcitation, topics.EXCITATION, qos.COMMAND_QOS)
        sub = got.subscription
        assert wait_for_publishers(sub, probe, timeout_s=20.0), 'plant never published'
        assert wait_for_subscribers(exc_pub, probe, timeout_s=10.0)
        assert wait_until(lambda: len(got.states) > 5, 10.0, probe)
        # Rate: count messages over a wall-clock window.
        got.states.clear()
        _spin_for(probe, 1.5)
        stamps = np.array([t for t, _ in got.states])
        rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
        assert rate == pytest.approx(100.0, rel=0.25)  # wall clock on a shared machine
        rest = got.states[-1][1]
        assert got.joints[-1].name == ['hip', 'knee']
        assert all(a == 0.0 for a in rest.activation)
        # Held until the trial starts: the initial state, unchanged.
        assert rest.knee_angle_rad == pytest.approx(0.6, abs=1e-12)
        # Knee extensor on: activation rises and the knee extends.
        msg = MuscleExcitation()
        msg.excitation = [0.0, 0.0, 0.0, 0.8]
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            exc_pub.publish(msg)
            _spin_for(probe, 0.05)
        active = got.states[-1][1]
        assert active.activation[3] > 0.3
        assert active.knee_active_torque_nm < -10.0
        assert active.knee_angle_rad < rest.knee_angle_rad - 0.05
        # Stale input: after the hold time the excitation decays and activation falls.
        _spin_for(probe, 1.5)
        assert got.states[-1][1].activation[3] < 0.5 * active.activation[3]
        # Reset service.
        client = probe.create_client(ResetLeg, topics.PLANT_RESET_SERVICE)
        assert client.wait_for_service(timeout_sec=10.0)
        request = ResetLeg.Request(hip_angle_rad=0.5, knee_angle_rad=0.9)
        future = client.call_async(request)
        rclpy.spin_until_future_complete(probe, future, timeout_sec=10.0)
        assert future.result().success, future.result().message
        # States published before the reset may still be queued at the probe behind the
        # service's answer (the executor takes them in any order): the reset state must come,
        # within the few the plant's 10-deep queue can hold, and stay (held until a trial).
        got.states.clear()

        def reset_seen():
            return any(abs(m.knee_angle_rad - 0.9) < 1e-9 for _, m in got.states)
        assert wait_until(reset_seen, 5.0, probe), [m.knee_angle_rad for _, m in got.states]
        index = next(i for i, (_, m) in enumerate(got.states)
                     if abs(m.knee_angle_rad - 0.9) < 1e-9)
        assert index <= 10, f'{index} states before the reset state'
        _spin_for(probe, 0.2)
        held = [m for _, m in got.states[index:]]
        assert len(held) >= 5
        for first in held:
            assert first.hip_angle_rad == pytest.approx(0.5, abs=0.05)
            assert first.knee_angle_rad == pytest.approx(0.9, abs=1e-9)
            assert all(a == 0.0 for a in first.activation)
        bad = client.call_async(ResetLeg.Request(hip_angle_rad=float('nan')))
        rclpy.spin_until_future_complete(probe, bad, timeout_sec=10.0)
        assert not bad.result().success
        # NaN excitation never crashes the node.
        msg.excitation = [float('nan')] * 4
        exc_pub.publish(msg)
        _spin_for(probe, 0.3)
        assert proc.poll() is None
    finally:
        code = _stop(proc)
    assert code == 0


def test_node_stimulation_mode_and_gait_inputs(probe):
    proc = _start('-p', 'input_mode:=stimulation', '-p', 'publish_rate_hz:=100.0',
                  '-p', 'initial_hip_angle_rad:=0.3')
    profile = load_profile('able_bodied')
    try:
        got = _Collector(probe)
        stim_pub = probe.create_publisher(StimulationCommand, topics.STIMULATION_DELIVERED,
                                          qos.COMMAND_QOS)
        gait_pub = probe.create_publisher(GaitReference, topics.GAIT_REFERENCE,
                                          qos.REFERENCE_QOS)
        assert wait_for_subscribers(stim_pub, probe, timeout_s=20.0)
        assert wait_for_subscribers(gait_pub, probe, timeout_s=10.0)
        pw, cur = stimulation_from_excitation([0.9, 0.0, 0.0, 0.0], profile)
        cmd = StimulationCommand(channel=[1, 2, 3, 4], muscle=[0, 1, 2, 3],
                                 pulse_width_us=list(pw), current_ma=list(cur),
                                 frequency_hz=33.0)
        ref = GaitReference()
        ref.sample = [GaitSample(trunk_angle_rad=0.2, grf_y_n=0.0)]
        # The gait input starts the trial: sent until the plant's states show its trunk angle
        # (a command first would start it instead, with the trunk still at 0). The plant's
        # reader can match the probe's writer after that writer saw the match, and drops what
        # comes from a writer it does not know yet: a fixed 0.3 s of gait input was once not
        # received under load, the stimulation then started the trial.
        end = time.monotonic() + 10.0
        while time.monotonic() < end and not any(m.trunk_angle_rad == 0.2
                                                 for _, m in got.states):
            gait_pub.publish(ref)
            _spin_for(probe, 0.05)
        assert any(m.trunk_angle_rad == 0.2 for _, m in got.states), 'no gait input received'
        end = time.monotonic() + 1.2
        while time.monotonic() < end:
            stim_pub.publish(cmd)
            gait_pub.publish(ref)
            _spin_for(probe, 0.05)
        state = got.states[-1][1]
        # The held initial hip angle is re-applied relative to the first trunk angle received.
        first_with_trunk = next(m for _, m in got.states if m.trunk_angle_rad == 0.2)
        assert first_with_trunk.hip_angle_rad == pytest.approx(0.3, abs=0.01)
        assert state.activation[0] > 0.3
        assert state.activation[1] == 0.0
        assert state.trunk_angle_rad == pytest.approx(0.2)
        assert state.hip_angle_rad == pytest.approx(state.thigh_angle_rad + 0.2)
        assert state.hip_active_torque_nm > 10.0
    finally:
        code = _stop(proc)
    assert code == 0


def test_bad_parameters_exit_non_zero(domain):
    proc = _start('-p', 'input_mode:=telepathy')
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 2
    assert 'input_mode' in out and 'excitation, stimulation' in out


def test_message_mapping_helpers():
    profile = load_profile('able_bodied')
    sample = GaitSample(trunk_angle_rad=0.1, hip_acceleration_x_m_s2=0.3,
                        hip_acceleration_y_m_s2=0.4, grf_x_n=5.0, grf_y_n=600.0, cop_x_m=0.1,
                        cop_y_m=-0.9)
    assert np.allclose(gait_sample_to_w(sample), [0.1, 0.0, 0.3, 0.4, 5.0, 600.0, 0.1, -0.9])
    ref = GaitReference(preview_step_s=0.02, sample=[sample, GaitSample(trunk_angle_rad=0.104)])
    assert gait_reference_to_w(ref)[1] == pytest.approx(0.2)
    pw, cur = stimulation_from_excitation([0.1, 0.2, 0.3, 0.4], profile)
    # Channels wired to muscles in a different order.
    cmd = StimulationCommand(channel=[1, 2, 3, 4], muscle=[3, 2, 1, 0],
                             pulse_width_us=list(pw[::-1]), current_ma=list(cur[::-1]),
                             frequency_hz=33.0)
    u, problems = stimulation_to_excitation(cmd, profile)
    assert np.allclose(u, [0.1, 0.2, 0.3, 0.4]) and not problems
    cmd.muscle = [9, 2, 1, 0]
    u, problems = stimulation_to_excitation(cmd, profile)
    assert u[3] == 0.0 and 'muscle index 9' in problems[0]


def test_lock_step_matches_offline_plant(probe):
    """Lock-step: one 20 ms step per command, stamped in sim time, equal to the core plant."""
    proc = _start('-p', 'lock_step:=true', '-p', 'publish_clock:=true',
                  '-p', 'lock_step_period_s:=0.02')
    try:
        got = _Collector(probe)
        clocks = []
        probe.create_subscription(Clock, topics.CLOCK, clocks.append, qos.STATE_QOS)
        exc_pub = probe.create_publisher(MuscleExcitation, topics.EXCITATION, qos.COMMAND_QOS)
        assert wait_for_subscribers(exc_pub, probe, timeout_s=20.0)
        assert wait_until(lambda: len(got.states) > 0, 10.0, probe)
        first = got.states[-1][1]
        assert first.header.stamp.sec == 0 and first.header.stamp.nanosec == 0
        offline = Plant(load_profile('able_bodied'))
        rng = np.random.default_rng(7)
        for k in range(25):
            u = rng.uniform(0.0, 1.0, 4)
            got.states.clear()
            exc_pub.publish(MuscleExcitation(excitation=list(u)))
            stamp_ns = round((k + 1) * 0.02 * 1e9)

            def arrived():
                return any(m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec == stamp_ns
                           for _, m in got.states)
            assert wait_until(arrived, 10.0, probe), f'no state for command {k}'
            state = [m for _, m in got.states
                     if m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec == stamp_ns][0]
            offline.step(u, np.zeros(8), 0.02)
            assert state.knee_angle_rad == offline.x_mech[2]
            assert state.hip_angle_rad == offline.x_mech[0]
            assert list(state.activation) == list(offline.activation)
        assert clocks, '/clock was not published'
    finally:
        code = _stop(proc)
    assert code == 0


def test_trial_starts_at_the_first_gait_stamp_and_inputs_follow_the_preview(probe):
    """A window sent ahead holds the leg until its stamp; then w is taken at each instant."""
    proc = _start('-p', 'publish_rate_hz:=100.0', '-p', 'initial_hip_angle_rad:=0.3')
    try:
        got = _Collector(probe)
        gait_pub = probe.create_publisher(GaitReference, topics.GAIT_REFERENCE,
                                          qos.REFERENCE_QOS)
        assert wait_for_subscribers(gait_pub, probe, timeout_s=20.0)
        assert wait_until(lambda: len(got.states) > 0, 10.0, probe)
        start_ns = probe.get_clock().now().nanoseconds + 400_000_000
        ref = GaitReference(preview_step_s=0.02)
        ref.header.stamp.sec, ref.header.stamp.nanosec = divmod(start_ns, 10**9)
        # The trunk leans at 0.5 rad/s over the window: w must follow it between messages.
        ref.sample = [GaitSample(time_from_stamp_s=0.02 * k, trunk_angle_rad=0.1 + 0.01 * k,
                                 hip_angle_rad=0.3, knee_angle_rad=0.2) for k in range(31)]
        gait_pub.publish(ref)
        _spin_for(probe, 0.7)

        def stamp_ns(m):
            return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
        held = [m for _, m in got.states if stamp_ns(m) < start_ns - 5_000_000]
        moving = [m for _, m in got.states if stamp_ns(m) >= start_ns]
        anchored = [m for m in held if m.trunk_angle_rad == pytest.approx(0.1)]
        assert len(anchored) >= 10, 'the leg was not held until the stamp of the first window'
        assert all(m.hip_angle_rad == pytest.approx(0.3) for m in anchored)
        assert len(moving) >= 10
        for m in moving:
            t = (stamp_ns(m) - start_ns) * 1e-9
            assert m.trunk_angle_rad == pytest.approx(0.1 + 0.5 * t, abs=1e-6)
    finally:
        code = _stop(proc)
    assert code == 0


def test_leg_states_come_at_fixed_instants_while_commands_act_on_arrival(probe):
    """A sampled sensor: states one period apart on the simulated clock, whatever the ticks.

    The controller takes a step every 20 ms of leg-state stamps; states stamped at whatever
    physics step a late tick reached made 19 and 21 ms steps, and its warm starts then
    needed the solver's tail recovery (README, the solve inside ROS).
    """
    proc = _start('-p', 'publish_rate_hz:=100.0', '-p', 'initial_hip_angle_rad:=0.3')
    try:
        got = _Collector(probe)
        gait_pub = probe.create_publisher(GaitReference, topics.GAIT_REFERENCE,
                                          qos.REFERENCE_QOS)
        exc_pub = probe.create_publisher(MuscleExcitation, topics.EXCITATION, qos.COMMAND_QOS)
        assert wait_for_subscribers(gait_pub, probe, timeout_s=20.0)
        assert wait_for_subscribers(exc_pub, probe, timeout_s=20.0)
        assert wait_until(lambda: len(got.states) > 0, 10.0, probe)
        start_ns = probe.get_clock().now().nanoseconds + 200_000_000
        ref = GaitReference(preview_step_s=0.02)
        ref.header.stamp.sec, ref.header.stamp.nanosec = divmod(start_ns, 10**9)
        ref.sample = [GaitSample(time_from_stamp_s=0.02 * k, trunk_angle_rad=0.1,
                                 hip_angle_rad=0.3, knee_angle_rad=0.2) for k in range(100)]
        gait_pub.publish(ref)
        # Commands every 7 ms, out of phase with the 10 ms ticks: each makes the plant catch
        # up to its arrival, between two instants.
        end = time.monotonic() + 1.2
        k = 0
        while time.monotonic() < end:
            msg = MuscleExcitation(excitation=[0.0, 0.0, 0.0, 0.3 * (k % 2)])
            msg.header.stamp = probe.get_clock().now().to_msg()
            exc_pub.publish(msg)
            k += 1
            _spin_for(probe, 0.007)
    finally:
        code = _stop(proc)
    assert code == 0
    stamps = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                       for _, m in got.states], dtype=np.int64)
    moving = stamps[stamps > start_ns + 20_000_000]
    assert len(moving) >= 60
    spacing_ms = np.diff(moving) * 1e-6
    periods = np.round(spacing_ms / 10.0)
    whole = np.abs(spacing_ms - 10.0 * periods) < 2e-3
    # Whole periods apart, but where a tick fired earlier in its period than every one before
    # (the instants move back to it, by less than half a period: one such spacing in a CI run
    # of this test, 7 ms after a first tick 3 ms late).
    assert np.all(spacing_ms > 5.0), f'a leg state stamped twice or out of order: {spacing_ms}'
    assert np.count_nonzero(~whole) <= 3, f'stamps off the instants: {spacing_ms}'
    assert np.mean(whole & (periods == 1)) >= 0.9, f'instants skipped: {spacing_ms}'
    # The knee moved: the commands acted (the knee extensor on every other one).
    knees = [m.knee_angle_rad for _, m in got.states[-50:]]
    assert np.ptp(knees) > 1e-3


def test_sample_instants_follow_the_earliest_tick_and_skip_none(domain):
    """The instants move back to a tick that fires earlier than the one that set them.

    In process, the node's simulation driven by hand (a tick = advance to its end, publish).
    Set by a first tick 3 ms late, instants 3 ms after each period would make every tick on
    time fall short of its instant and publish the one before, a period old.
    """
    rclpy.init(args=['--ros-args', '-p', 'publish_rate_hz:=100.0'])
    try:
        node = PlantNode()
        published_ms = []
        node._publish = lambda w, held_stamp_s=None: published_ms.append(
            round((node.plant.time_s - t0_s) * 1e3, 6))
        node._release(0.0)
        t0_s = node.plant.time_s

        def to_ms(end_ms, tick=True):
            node._simulate_sampled(t0_s + end_ms * 1e-3 - node.plant.time_s, publish_end=tick)
        to_ms(3.0)              # the first tick after the start, 3 ms late: sets the instants
        to_ms(11.0)             # on time but 1 ms late: the instants move back to it
        to_ms(21.0)
        to_ms(25.0, tick=False)   # a command's catch-up between two instants
        to_ms(31.0)
        to_ms(43.0)             # a late tick: the instant it passed, stamped with it
        to_ms(47.0, tick=False)
        to_ms(51.0)
        to_ms(53.0, tick=False)
        to_ms(64.0, tick=False)   # a catch-up across an instant publishes it
        to_ms(71.0)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    assert published_ms == [3.0, 11.0, 21.0, 31.0, 41.0, 51.0, 61.0, 71.0]


@pytest.mark.parametrize('hold_s', [0.3, 0.0])
def test_excitation_mode_plays_the_plan_of_a_late_command(probe, hold_s):
    # One command (a little hip flexor: releases the held leg) with its plan (full knee
    # extensor from row 1 on), then silence: with a plan hold the extensor rows are played
    # from two steps after the command, so the knee extensor activates; without, the plant
    # holds the command (no extensor at all) until its stale policy decays it.
    proc = _start('-p', 'publish_rate_hz:=100.0', '-p', f'plan_hold_max_s:={hold_s}')
    try:
        got = _Collector(probe)
        exc_pub = probe.create_publisher(MuscleExcitation, topics.EXCITATION, qos.COMMAND_QOS)
        plan_pub = probe.create_publisher(ExcitationPlan, topics.EXCITATION_PLAN,
                                          qos.COMMAND_QOS)
        assert wait_for_publishers(got.subscription, probe, timeout_s=20.0)
        assert wait_for_subscribers(exc_pub, probe, timeout_s=10.0)
        assert wait_for_subscribers(plan_pub, probe, timeout_s=10.0)
        command = MuscleExcitation()
        command.header.stamp = probe.get_clock().now().to_msg()
        command.excitation = [0.05, 0.0, 0.0, 0.0]
        plan = ExcitationPlan()
        plan.header.stamp = command.header.stamp
        plan.step_s = 0.02
        plan.num_steps = 25
        plan.excitation = [0.05, 0.0, 0.0, 0.0] + [0.0, 0.0, 0.0, 1.0] * 24
        plan_pub.publish(plan)   # either order pairs them; the plan first, to be sure it is in
        _spin_for(probe, 0.05)
        exc_pub.publish(command)
        _spin_for(probe, 0.5)
        extensor = max(m.activation[3] for _, m in got.states)
        if hold_s > 0.0:
            assert extensor > 0.3, extensor
        else:
            assert extensor == 0.0, extensor
        assert proc.poll() is None
    finally:
        code = _stop(proc)
    assert code == 0

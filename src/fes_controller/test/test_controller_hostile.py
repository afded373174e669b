"""Black box: the controller node under hostile input and time jumps (issue 14, items 4-7).

The controller runs as its own process (``ros2 run fes_controller controller``) with the
shipped ``config/params/able_bodied.yaml`` on a private ROS domain. This test process plays the
rest of the loop from its own nodes: a gait player (reference windows at 100 Hz, 0.6 s preview),
a plant (leg states at 100 Hz near the reference), where a test needs it a /clock and a second
gait publisher, and judges by what the controller publishes: its excitations and its
diagnostics (status code and text), and whether it keeps publishing at all.
"""

import math
from pathlib import Path
import time

from builtin_interfaces.msg import Time
from fes_common import qos, topics
from fes_common.testing import NodeProcess, wait_until
from fes_msgs.msg import ControllerDiagnostics, GaitReference, GaitSample, LegState, \
    MuscleExcitation
import pytest
import rclpy
from rosgraph_msgs.msg import Clock

D = ControllerDiagnostics
PARAMS = Path(__file__).resolve().parents[3] / 'config' / 'params' / 'able_bodied.yaml'
PERIOD_S = 0.01          # the player's and the plant's rate here: 100 Hz
PREVIEW = 31             # samples 20 ms apart: 0.6 s, more than the 0.5 s horizon
COLD_ITERATIONS = 8      # a cold start takes 10 Gauss-Newton iterations, a warm step 1-4


def _time_msg(t_s):
    sec = math.floor(t_s)
    return Time(sec=int(sec), nanosec=min(int(round((t_s - sec) * 1e9)), 999999999))


def desired(t_s):
    """Desired hip and knee angles of the test's gait, rad."""
    return (0.2 + 0.1 * math.sin(2.0 * math.pi * t_s / 1.2),
            0.4 + 0.3 * math.sin(2.0 * math.pi * t_s / 1.2 + 0.5))


class Loop(NodeProcess):
    """The controller as a process and this process as the rest of the loop."""

    def __init__(self, tmp_path, *params):
        super().__init__(tmp_path / 'controller.log', 'fes_controller', 'controller', params,
                         [PARAMS], probe_name='gait_player')
        self.second = None        # the second gait publisher's node, made when a test uses it
        self.exc, self.diag = [], []
        self.exc_sub = self.node.create_subscription(
            MuscleExcitation, topics.EXCITATION,
            lambda m: self.exc.append((time.monotonic(), m)), qos.COMMAND_QOS)
        self.node.create_subscription(ControllerDiagnostics, topics.CONTROLLER_DIAGNOSTICS,
                                      lambda m: self.diag.append((time.monotonic(), m)),
                                      qos.STATE_QOS)
        self.leg_pub = self.node.create_publisher(LegState, topics.LEG_STATE, qos.STATE_QOS)
        self.ref_pub = self.node.create_publisher(GaitReference, topics.GAIT_REFERENCE,
                                                  qos.REFERENCE_QOS)
        self.ref_pub2 = None
        self.clock_pub = self.node.create_publisher(Clock, topics.CLOCK, qos.STATE_QOS)
        self.sim_time_s = None          # set: /clock is published and stamps use it
        self.t0 = time.monotonic()

    # -- clock and messages ----------------------------------------------------------------------
    def now_s(self):
        if self.sim_time_s is not None:
            return self.sim_time_s
        return self.node.get_clock().now().nanoseconds * 1e-9

    def reference(self, stamp_s, t_s=None, n=PREVIEW, step_s=0.02, **extra):
        """A window stamped ``stamp_s`` of the gait at ``t_s`` (default: time since start)."""
        t_s = time.monotonic() - self.t0 if t_s is None else t_s
        msg = GaitReference(preview_step_s=step_s, hip_angle_max_rad=0.3,
                            knee_angle_max_rad=0.7)
        msg.header.stamp = _time_msg(stamp_s)
        for k in range(n):
            hip, knee = desired(t_s + k * step_s)
            msg.sample.append(GaitSample(time_from_stamp_s=k * step_s, hip_angle_rad=hip,
                                         knee_angle_rad=knee))
        for name, value in extra.items():
            setattr(msg, name, value)
        return msg

    def leg(self, stamp_s, **fields):
        """A leg state near the reference (it moves, so every solve differs)."""
        t_s = time.monotonic() - self.t0
        hip, knee = desired(t_s)
        msg = LegState(hip_angle_rad=hip - 0.03, thigh_angle_rad=hip - 0.03,
                       knee_angle_rad=knee + 0.05, hip_velocity_rad_s=0.1,
                       knee_velocity_rad_s=-0.2)
        msg.header.stamp = _time_msg(stamp_s)
        for name, value in fields.items():
            setattr(msg, name, value)
        return msg

    # -- running ---------------------------------------------------------------------------------
    def spin(self, seconds):
        super().spin(seconds, period_s=0.002)

    def run(self, seconds, leg=True, ref=True, second=None):
        """Play the loop for ``seconds`` at 100 Hz.

        ``leg`` and ``ref``: True (good messages), False (none) or a function ``f(k, now_s)``
        returning the message to publish (None: none). ``second`` the same for the second gait
        publisher. With ``sim_time_s`` set, /clock advances with the wall clock.
        """
        if second is not None and self.second is None:
            self.second = rclpy.create_node('second_gait_player')
            self.ref_pub2 = self.second.create_publisher(GaitReference, topics.GAIT_REFERENCE,
                                                         qos.REFERENCE_QOS)
        start = time.monotonic()
        k = 0
        while time.monotonic() - start < seconds:
            target = start + k * PERIOD_S
            self.spin(max(0.0, target - time.monotonic()))
            if self.sim_time_s is not None:
                self.sim_time_s += PERIOD_S
                self.clock_pub.publish(Clock(clock=_time_msg(self.sim_time_s)))
            now = self.now_s()
            for pub, make, default in ((self.ref_pub, ref, self.reference),
                                       (self.leg_pub, leg, self.leg)):
                if make is True:
                    pub.publish(default(now))
                elif callable(make):
                    msg = make(k, now)
                    if msg is not None:
                        pub.publish(msg)
            if second is not None:   # half a period later, as an independent player would
                self.spin(max(0.0, target + 0.5 * PERIOD_S - time.monotonic()))
                msg = second(k, self.now_s())
                if msg is not None:
                    self.ref_pub2.publish(msg)
            k += 1

    def wait_up(self, timeout_s=90.0):
        """Until the controller answers (it may compile its solver on the first run)."""
        def up():
            self.run(0.05)
            return bool(self.exc) or self.proc.poll() is not None
        assert wait_until(up, timeout_s), self.output()
        assert self.proc.poll() is None, self.output()

    def since(self, t):
        return [d for ts, d in self.diag if ts >= t]

    def commands_since(self, t):
        return [m for ts, m in self.exc if ts >= t]

    def output(self):
        return super().output(last_chars=4000)

    def set_parameter(self, name, value, timeout_s=10.0):
        return self.set_parameter_request(name, value, timeout_s)

    def close(self):
        super().close()
        if self.second is not None:
            self.second.destroy_node()


@pytest.fixture
def loop(ros_domain, tmp_path):
    """Return ``start(*'name:=value', sim_time_s=None)`` -> :class:`Loop`, up and running."""
    started = []

    def start(*params, sim_time_s=None):
        started.append(Loop(tmp_path, *params))
        started[-1].sim_time_s = sim_time_s
        started[-1].wait_up()
        return started[-1]

    yield start
    for item in started:
        item.close()


#: A command is repeated at most until the last good state is state_timeout_s (0.1 s) old.
MAX_REPEATS = 5


def _longest_repeat_run(diags):
    """Longest run of consecutive 'command of this control instant repeated' diagnostics."""
    best = run = 0
    for d in diags:
        run = run + 1 if 'repeated' in d.status_text else 0
        best = max(best, run)
    return best


def _solved(diags):
    return [d for d in diags if d.iterations > 0]


# -- 4. time jumps -------------------------------------------------------------------------------
def test_use_sim_time_set_at_run_time_is_refused_and_commands_continue(loop):
    """use_sim_time:=true at run time stopped every command; back to false, the worker hung."""
    c = loop()
    c.run(1.0)
    result = c.set_parameter('use_sim_time', True)
    assert not result.successful and 'use_sim_time' in result.reason, result.reason
    changed = time.monotonic()
    c.run(2.0)
    assert c.set_parameter('use_sim_time', False).successful   # no change
    c.run(1.0)
    commands = c.commands_since(changed)
    assert len(commands) >= 90, (len(commands), c.output())     # 150 at 50 Hz
    assert c.since(changed)[-1].status == D.STATUS_OK, c.since(changed)[-1].status_text
    assert c.proc.poll() is None


def test_started_with_use_sim_time_and_no_clock_it_commands_zero_and_says_why(loop):
    c = loop('use_sim_time:=true')
    c.run(1.0)
    last = c.diag[-1][1]
    assert last.status == D.STATUS_NO_CLOCK and '/clock' in last.status_text, last.status_text
    assert all(v == 0.0 for v in c.exc[-1][1].excitation)
    assert len(c.commands_since(time.monotonic() - 0.8)) >= 20   # 40 at 50 Hz


def test_a_clock_step_is_bounded_and_reported(loop):
    """/clock jumps 1e6 s while the player stalls: 5e7 control steps to 'elapse' hung it.

    Reported whichever arrives first: a window sent before the jump and taken after the new
    /clock is restamped to the new time (it reads as a new trial, and the stamps then show no
    jump); the clock's own jump callback names it then (2 of 10 runs before it did not).
    """
    c = loop('use_sim_time:=true', sim_time_s=1000.0)
    c.run(1.5)
    assert c.diag[-1][1].status == D.STATUS_OK, c.diag[-1][1].status_text
    c.sim_time_s += 1e6
    jumped = time.monotonic()
    c.run(0.3, ref=False)                        # the player stalls over the jump
    c.run(1.0)
    diags = c.since(jumped)
    assert any(d.status == D.STATUS_TIME_JUMP and 'jumped' in d.status_text for d in diags), \
        [(d.status, d.status_text[:80]) for d in diags[:8]]
    assert len(c.commands_since(jumped)) >= 30, c.output()     # 65 at 50 Hz
    assert c.diag[-1][1].status == D.STATUS_OK, c.diag[-1][1].status_text
    assert c.proc.poll() is None


# -- 5. bad stamps -------------------------------------------------------------------------------
def test_one_state_stamped_ahead_does_not_freeze_the_command(loop):
    """A state stamped now + 0.9 s among good ones gave 46 identical commands."""
    c = loop()
    c.run(1.0)
    start = time.monotonic()
    c.run(1.5, leg=lambda k, now: c.leg(now + 0.9 if k == 20 else now))
    diags = c.since(start)
    assert _longest_repeat_run(diags) <= 2, [d.status_text for d in diags]
    assert any(d.status == D.STATUS_BAD_STATE and 'ahead' in d.status_text for d in diags)
    assert len(_solved(diags)) >= 30             # 75 at 50 Hz; fewer on a loaded machine


def test_stamps_jumping_back_do_not_freeze_the_command(loop):
    """From one state on, every stamp 0.6 s earlier: 28 identical commands."""
    c = loop()
    c.run(1.0)
    start = time.monotonic()
    c.run(1.5, leg=lambda k, now: c.leg(now - 0.6 if k >= 20 else now))
    diags = c.since(start)
    assert _longest_repeat_run(diags) <= MAX_REPEATS, [d.status_text for d in diags]
    repeated = [d for d in diags if 'repeated' in d.status_text]
    assert all(d.status == D.STATUS_BAD_STATE for d in repeated), [d.status for d in repeated]
    late = c.since(start + 0.6)
    assert late and all(d.status == D.STATUS_BAD_STATE for d in late), \
        {d.status_text for d in late}
    assert 'before its arrival' in late[-1].status_text
    assert all(all(v == 0.0 for v in m.excitation) for m in c.commands_since(start + 0.6))


def test_a_state_stamped_in_the_past_is_not_fresh(loop):
    """state_timeout_s looked only at the arrival: a state 0.5 s old by its stamp was used."""
    c = loop()
    c.run(1.0)
    start = time.monotonic()
    c.run(1.0, leg=lambda k, now: c.leg(now - 0.5))
    late = c.since(start + 0.3)
    assert late and all(d.status == D.STATUS_BAD_STATE for d in late)
    assert 'max_state_age_s' in late[-1].status_text
    assert not _solved(late)


# -- 6. two gait sources, stamps going back ------------------------------------------------------
def test_a_second_reference_publisher_is_named_and_does_not_restart_the_trial(loop):
    """57 of 86 steps were cold starts, the diagnostics said OK."""
    c = loop()
    c.run(1.0)
    start = time.monotonic()
    c.run(3.0, second=lambda k, now: c.reference(now - 0.3))
    diags = c.since(start)
    cold = [d for d in diags if d.iterations >= COLD_ITERATIONS]
    assert len(cold) <= 1, len(cold)
    named = [d for d in diags if d.status == D.STATUS_REFERENCE_CONFLICT]
    assert named and '/gait_player' in named[-1].status_text \
        and '/second_gait_player' in named[-1].status_text, named[-1:]
    assert sum(d.deadline_missed for d in diags) <= 3
    assert max(max(m.excitation) for m in c.commands_since(start)) < 0.99


def test_reference_stamps_going_back_do_not_restart_the_trial(loop):
    c = loop()
    c.run(1.0)
    start = time.monotonic()
    c.run(2.0, ref=lambda k, now: c.reference(now - 0.3 if k % 2 else now))
    diags = c.since(start)
    assert len([d for d in diags if d.iterations >= COLD_ITERATIONS]) <= 1
    assert any(d.status == D.STATUS_BAD_REFERENCE and 'before the newest' in d.status_text
               for d in diags)


# -- 7. bad parameters and bad input -------------------------------------------------------------
def test_lambda2_zero_solves(loop):
    """lambda2 = 0 (in the declared range) made every solve fail and commanded zero."""
    c = loop('lambda2:=0.0')
    start = time.monotonic()
    c.run(1.5)
    diags = _solved(c.since(start))
    assert diags and all(d.status in (D.STATUS_OK, D.STATUS_DEADLINE_MISSED) for d in diags), \
        {d.status_text for d in diags}
    assert any(max(m.excitation) > 0.0 for m in c.commands_since(start))


def test_no_reference_times_out_to_zero_and_says_so(loop):
    """3 s without a reference gave 150 commands with status OK."""
    c = loop()
    c.run(1.0)
    stop = time.monotonic()
    c.run(1.5, ref=False)
    late = c.since(stop + 0.7)
    assert late and all(d.status == D.STATUS_NO_REFERENCE for d in late)
    assert 'reference_timeout_s' in late[-1].status_text
    assert all(all(v == 0.0 for v in m.excitation) for m in c.commands_since(stop + 0.7))
    c.run(1.0)                                       # the player comes back
    assert c.diag[-1][1].status == D.STATUS_OK, c.diag[-1][1].status_text


@pytest.fixture(scope='module')
def shared_loop(ros_domain, tmp_path_factory):
    """One controller process for the cases that each begin with a good stream."""
    item = Loop(tmp_path_factory.mktemp('controller'))
    item.wait_up()
    yield item
    item.close()


@pytest.mark.parametrize('case, make, named', [
    ('empty', lambda c, now: c.reference(now, n=0), 'without samples'),
    ('nan', lambda c, now: _with_sample(c.reference(now), 3, knee_angle_rad=math.nan),
     'knee_angle_rad = nan'),
    ('short', lambda c, now: c.reference(now, n=3), 'preview covers 0.040 s'),
    ('step_zero', lambda c, now: c.reference(now, step_s=0.0), 'preview_step_s = 0.0'),
    ('step_negative', lambda c, now: c.reference(now, step_s=-0.02), 'preview_step_s = -0.02'),
    ('normaliser_inf', lambda c, now: c.reference(now, hip_angle_max_rad=math.inf),
     'hip_angle_max_rad = inf'),
    ('normaliser_negative', lambda c, now: c.reference(now, knee_angle_max_rad=-0.7),
     'knee_angle_max_rad = -0.7'),
    ('grf', lambda c, now: _with_sample(c.reference(now), 0, grf_y_n=1e6), 'max_grf_n'),
])
def test_bad_reference_windows_get_a_status_naming_them(shared_loop, case, make, named):
    c = shared_loop
    c.run(0.8)
    start = time.monotonic()
    c.run(1.2, ref=lambda k, now: make(c, now))
    diags = c.since(start)
    hits = [d for d in diags if d.status == D.STATUS_BAD_REFERENCE and named in d.status_text]
    assert hits, {d.status_text for d in diags}
    assert named in c.output()
    if case != 'short':    # rejected: after reference_timeout_s nothing is commanded
        assert all(v == 0.0 for v in c.exc[-1][1].excitation)


def _with_sample(msg, k, **fields):
    for name, value in fields.items():
        setattr(msg.sample[k], name, value)
    return msg


@pytest.mark.parametrize('field, value', [
    ('knee_velocity_rad_s', math.nan), ('hip_velocity_rad_s', 1e6), ('knee_angle_rad', 1e6),
    ('thigh_angle_rad', math.inf)])
def test_bad_leg_states_are_rejected_by_name(shared_loop, field, value):
    """NaN or 1e6 states were used: the plan reused, NaN errors in 100 of 101 diagnostics."""
    c = shared_loop
    c.run(0.8)
    start = time.monotonic()
    # Every other state bad: the good ones keep the loop going, the bad ones are named.
    c.run(1.0, leg=lambda k, now: c.leg(now, **{field: value}) if k % 2 else c.leg(now))
    # Then only bad ones: zero after state_timeout_s, and the status says why.
    c.run(0.6, leg=lambda k, now: c.leg(now, **{field: value}))
    diags = c.since(start)
    assert any(d.status == D.STATUS_BAD_STATE and field in d.status_text for d in diags), \
        {d.status_text for d in diags}
    assert all(math.isfinite(d.hip_error_rad) and math.isfinite(d.knee_error_rad)
               for d in diags)
    assert not any('non-finite' in d.status_text for d in diags)
    assert len(_solved(diags)) >= 15             # the good half kept the loop going
    last = c.diag[-1][1]
    assert last.status == D.STATUS_BAD_STATE and 'no valid leg state' in last.status_text
    assert all(v == 0.0 for v in c.exc[-1][1].excitation)

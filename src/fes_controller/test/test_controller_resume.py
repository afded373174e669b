"""The controller node resuming from a suspension of its process (rclpy, in process).

After SIGSTOP and SIGCONT (or a descheduled VM) the leg states queued meanwhile arrive in a
burst, and the node's overdue timer fires among them. The node must step on none of the queued
states: a step on each sends commands for control instants long gone, each in force for a
millisecond. The callbacks are called here by hand in the orders a resume can bring them (the
executor is not spun, so the node runs only when the test calls it, as a stopped process), and
every command published is checked against the time it was published at.
"""

import collections
import time

import numpy as np
import pytest
from rclpy.parameter import Parameter

from fes_controller.controller_node import ControllerNode, RESUME_MAX_STATE_AGE_STEPS

PLANT_PERIOD_S = 0.01      # the plant's leg states, 100 Hz
STATE_QUEUE_DEPTH = 10     # fes_common.qos.STATE_QOS: what is queued for the stopped node
SUSPENSION_S = 0.3


def _seconds(stamp):
    return stamp.sec + stamp.nanosec * 1e-9


def _ticks(seconds):
    """Yield every PLANT_PERIOD_S (on a schedule, not drifting) for ``seconds``."""
    due = start = time.monotonic()
    while due - start < seconds:
        time.sleep(max(0.0, due - time.monotonic()))
        yield
        due += PLANT_PERIOD_S


class _Resume:
    """The controller node fed by hand: 100 Hz states, a suspension, a resume."""

    def __init__(self, node_inputs):
        self.node_inputs = node_inputs
        self.node = ControllerNode(parameter_overrides=[Parameter('state_timeout_s',
                                                                  value=0.1)])
        self.published = []   # (node clock at the publish, s; the command's stamp, s)
        publish = self.node.pub_exc.publish

        def record(msg):
            self.published.append((self._now_s(), _seconds(msg.header.stamp)))
            publish(msg)

        self.node.pub_exc.publish = record
        self.steps = []       # stamps (s) of the leg states the node solved for
        step = self.node.core.step

        def solved(*args, **kwargs):
            self.steps.append(self.node._leg_stamp_s)
            return step(*args, **kwargs)

        self.node.core.step = solved

    def _now_s(self):
        return self.node.get_clock().now().nanoseconds * 1e-9

    def _state(self):
        return self.node_inputs(self.node.get_clock().now().to_msg())

    def run(self, seconds):
        """Deliver states and windows at 100 Hz as they are made (the node running)."""
        for _ in _ticks(seconds):
            ref, leg = self._state()
            self.node._on_ref(ref)
            self.node._on_leg(leg)

    def suspend(self, seconds):
        """Make states for ``seconds`` without delivering them; return the queued ones."""
        queued = collections.deque(maxlen=STATE_QUEUE_DEPTH)
        for _ in _ticks(seconds):
            queued.append(self._state())
        return list(queued)

    def close(self):
        self.node.destroy_node()


@pytest.fixture
def resume(ros_domain, node_inputs):
    made = _Resume(node_inputs)
    yield made
    made.close()


def _deliver(node, queued):
    for ref, leg in queued:
        node._on_ref(ref)
        node._on_leg(leg)


def _wake_in_order(node, queued, order):
    """Run the node's callbacks on waking: its timer and the queued states, in ``order``.

    'timer_first': the overdue timer, then the queued states; 'timer_amid_the_burst': the
    timer after the third queued state; 'states_first': the timer after them all.
    """
    if order == 'timer_first':
        node._on_tick()
        _deliver(node, queued)
    elif order == 'timer_amid_the_burst':
        _deliver(node, queued[:3])
        node._on_tick()
        _deliver(node, queued[3:])
    else:
        _deliver(node, queued)
        node._on_tick()


@pytest.mark.parametrize('order', ['timer_first', 'timer_amid_the_burst', 'states_first'])
def test_a_resumed_node_steps_on_no_state_queued_while_it_was_stopped(resume, order):
    node = resume.node
    resume.run(1.0)
    assert len(resume.steps) >= 20, 'the node did not step on the 100 Hz states'
    # Running, the commands go out on time (the bound of the resumed ones below: a loaded
    # machine's solve may take 12 ms, which is not what this test is about).
    assert all(now - stamp <= 0.025 for now, stamp in resume.published[-20:])
    before_steps, before_published = len(resume.steps), len(resume.published)
    last_stamp = resume.steps[-1]
    queued = resume.suspend(SUSPENSION_S)
    resumed_s = resume._now_s()
    _wake_in_order(node, queued, order)
    # The queued states are all too old to resume on (RESUME_MAX_STATE_AGE_STEPS), but perhaps
    # the newest one.
    queued_stamps = [_seconds(leg.header.stamp) for _, leg in queued]
    max_age_s = RESUME_MAX_STATE_AGE_STEPS * node.settings.step_s
    stale = [s for s in queued_stamps if resumed_s - s > max_age_s]
    assert len(stale) >= STATE_QUEUE_DEPTH - 2
    resume.run(0.2)
    steps = resume.steps[before_steps:]
    commands = resume.published[before_published:]
    # No step, and no command, for a state queued too long before the resume.
    assert not [s for s in steps if s in stale], (
        f'stepped on {len([s for s in steps if s in stale])} states queued while stopped')
    late = [(round(now - stamp, 3)) for now, stamp in commands if now - stamp > 0.025]
    assert not late, f'commands published this long (s) after their stamps: {late}'
    # The loop resumed: steps one step apart again, the first one accounting for the gap.
    assert len(steps) >= 8
    assert steps[0] - last_stamp >= SUSPENSION_S - 0.02
    assert np.all(np.diff(steps[1:]) == pytest.approx(node.settings.step_s, abs=0.005))


@pytest.mark.parametrize('order', ['timer_first', 'timer_amid_the_burst', 'states_first'])
def test_a_starting_node_skips_the_states_queued_during_its_start_and_says_it_starts(
        resume, order):
    """The time from the node's creation to its first callback is a start, not a suspension.

    The executor starts spinning only once the node is built, its heap frozen and real-time
    scheduling entered (fes_common.node_main.run_node_main): the leg states the plant sent
    meanwhile are queued. The first steps skip them as a resume does, and the log says the
    node starts (it said 'controller did not run for 0.28 s' at every start).
    """
    node = resume.node
    said = []
    node._log.log = lambda kind, text, error=False: said.append(text)
    info = node.get_logger().info
    node.get_logger().info = lambda text, *a, **k: (said.append(text), info(text, *a, **k))
    queued = resume.suspend(SUSPENSION_S)     # the start: states queued, no callback
    resumed_s = resume._now_s()
    _wake_in_order(node, queued, order)
    max_age_s = RESUME_MAX_STATE_AGE_STEPS * node.settings.step_s
    stale = [_seconds(leg.header.stamp) for _, leg in queued
             if resumed_s - _seconds(leg.header.stamp) > max_age_s]
    assert len(stale) >= STATE_QUEUE_DEPTH - 2
    resume.run(0.3)
    assert not [s for s in resume.steps if s in stale], 'stepped on states queued at the start'
    assert len(resume.steps) >= 8, 'the node did not step once started'
    assert not [t for t in said if 'did not run' in t], said
    # The timer's first step took the third queued state: skipped, and said why (once).
    skips = [t for t in said if 'queued while the controller started' in t]
    assert len(skips) <= 1, said
    if order == 'timer_amid_the_burst':
        assert skips, said


def test_a_long_step_is_said_as_such_and_a_suspension_as_one(resume):
    """The time a step itself took (a long solve) is no time the process did not run.

    A step that holds the executor for 0.15 s (a long solve: the first problem's cold solve
    before the trial on a loaded machine, say) leaves the states of that time queued: they are
    skipped as after a suspension, and the log names the long step; it said "did not run"
    before. A real suspension after it is said as one, with the time the node did not run.
    """
    node = resume.node
    said = []
    log = node._log.log
    node._log.log = lambda kind, text, error=False: (said.append(text), log(kind, text, error))
    resume.run(0.5)
    step = node.core.step
    queued = []

    def long_step(*args, **kwargs):
        node.core.step = step
        queued.extend(resume.suspend(0.15))   # the states sent while the step ran
        return step(*args, **kwargs)

    node.core.step = long_step
    for _ in _ticks(0.1):          # the next states, until one starts the long step
        ref, leg = resume._state()
        node._on_ref(ref)
        node._on_leg(leg)
        if queued:
            break
    assert queued, 'no step ran long'
    steps_before = len(resume.steps)
    # Once the step returned, the executor runs the overdue timer and the queued states.
    _wake_in_order(node, queued, 'timer_first')
    resume.run(0.2)
    long_said = [t for t in said if 'last step took' in t]
    assert long_said and not [t for t in said if 'did not run' in t], said
    assert float(long_said[0].split('took ')[1].split(' s')[0]) >= 0.13  # 15 ticks: 0.14 s
    assert len(resume.steps) > steps_before, 'the loop did not go on after the long step'
    queued = resume.suspend(SUSPENSION_S)
    _wake_in_order(node, queued, 'timer_first')
    resume.run(0.1)
    suspended = [t for t in said if 'did not run for' in t]
    assert suspended, said
    assert float(suspended[0].split('for ')[1].split(' s')[0]) >= SUSPENSION_S - 0.01


def test_a_step_stopped_midway_sends_nothing_and_is_undone(resume):
    """A stop that lands inside a step: its command, computed on a state that old, is not sent.

    Sent, the bridge took it as new (it plays a plan from the arrival of its command) and began
    its plan hold again from that old plan's first row, and the controller's delay buffer held
    a command for an instant long gone. The step is undone instead (delay buffer, activation
    estimate, warm start and the served instant as before it), the diagnostics say why, and
    the next fresh state resumes the loop as after a suspension between two steps.
    """
    node = resume.node
    diagnostics = []
    publish_diag = node.pub_diag.publish
    node.pub_diag.publish = lambda msg: (diagnostics.append(msg), publish_diag(msg))
    resume.run(0.5)
    assert len(resume.steps) >= 10
    step = node.core.step
    seen = {}

    def stopped_step(*args, **kwargs):
        node.core.step = step
        seen['stamp'] = node._leg_stamp_s
        seen['before'] = (node.core.past.copy(), node.core.activation_state.copy(),
                          node.core.plan.copy(), node.core.sent_plan.copy())
        result = step(*args, **kwargs)
        seen['queued'] = resume.suspend(SUSPENSION_S)  # SIGSTOP after the solve, SIGCONT
        return result

    node.core.step = stopped_step
    served_before = node._instants.served_s
    published_before = len(resume.published)
    for _ in _ticks(0.1):
        ref, leg = resume._state()
        node._on_ref(ref)
        node._on_leg(leg)
        if 'queued' in seen:
            break
        served_before = node._instants.served_s
    assert 'queued' in seen, 'the stopped step did not run'
    # Nothing sent for it, and undone.
    assert not [s for _, s in resume.published[published_before:]
                if s == pytest.approx(seen['stamp'], abs=1e-6)], 'the stale command was sent'
    past, activation, plan, sent_plan = seen['before']
    assert np.array_equal(node.core.past, past)
    assert np.array_equal(node.core.activation_state, activation)
    assert np.array_equal(node.core.plan, plan) and np.array_equal(node.core.sent_plan,
                                                                   sent_plan)
    assert node._instants.served_s == served_before != seen['stamp']
    said = diagnostics[-1]
    assert said.status == 5 and 'is not sent' in said.status_text, said.status_text
    # The loop resumes on the next fresh state, on time, accounting for the whole gap.
    steps_before = len(resume.steps)
    _wake_in_order(node, seen['queued'], 'timer_first')
    resume.run(0.2)
    steps = resume.steps[steps_before:]
    assert len(steps) >= 8, 'the loop did not resume'
    assert steps[0] - served_before >= SUSPENSION_S
    late = [round(now - s, 3) for now, s in resume.published[published_before:]
            if now - s > 0.025]
    assert not late, f'commands published this long (s) after their stamps: {late}'

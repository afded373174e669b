"""ROS 2 node ``controller``: the receding-horizon controller of eq. 8 at the control rate.

Subscribes to the leg state and the gait reference (with its preview window), publishes
MuscleExcitation at ``control_rate_hz`` (COMMAND_QOS), its whole plan (ExcitationPlan, same
stamp, right after it: the plan hold of the bridge and the plant) and ControllerDiagnostics.
During a trial the first leg state of each control instant (one ``step_s`` after the last
step's state, by stamp, whatever the phase of the plant's samples: :mod:`fes_controller.instants`)
is solved on in its own callback, so the state is fresh, the steps regular and nothing waits for
a hand-off; before the trial, or when the plant falls silent, the timer
steps. The executor is single-threaded (rclpy's EventsExecutor, see ``run_node_main``): the
solve (about 1 ms) holds the other callbacks that long. A worker thread cost the hand-off and
competed with the executor for the GIL (7.6 ms p99 solve inside ROS against 1.5 ms offline,
issue 16); with rclpy's MultiThreadedExecutor the rate fell to 10-15 Hz. A leg state older than
``state_timeout_s`` stops commanding (zero excitation, STATUS_STALE_STATE). The excitation is
stamped with the stamp of the leg state it was computed from (end-to-end latency can be
measured downstream).

Time alignment: the reference and the gait inputs of the horizon are taken for the instant
the leg state describes (its stamp), from the preview windows received
(:class:`fes_model.preview.GaitPreviewBuffer`), as the offline loop takes them for the plant's
time; the newest GaitReference alone is 0-10 ms (its period) plus transport delay off that
instant, and a whole stall off after one, which costs degrees of tracking in stance. Stamps
that are zero or more than 1 s from this node's clock are taken as the arrival time.

Hostile input and time (README, "Hostile input and time jumps"): the timers run on the steady
clock and a change of ``use_sim_time`` is refused, so neither a missing /clock
(``STATUS_NO_CLOCK``) nor a clock step stops the commands and diagnostics. A leg state is
rejected on arrival when it is stamped more than ``max_stamp_ahead_s`` after or
``max_state_age_s`` before this node's clock, or a joint value is NaN, inf or beyond
:class:`fes_model.input_bounds.InputBounds`; a reference window when it is malformed
(:func:`fes_model.preview.gait_reference_window`), beyond the bounds, has a bad eq. 8
normaliser, or is stamped before the newest window (a second publisher: the publishers are
named, ``STATUS_REFERENCE_CONFLICT``). The command comes from the last good input; without one
for ``state_timeout_s`` or ``reference_timeout_s`` it is zero. Each rejection is named in a
log line (throttled per kind) and in the next diagnostics (``STATUS_BAD_STATE``,
``STATUS_BAD_REFERENCE``). Leg stamps that jump back, or ahead by more than the horizon, drop
the plan and start cold at the new time (``STATUS_TIME_JUMP``) instead of "elapsing" every
control step in between.

What was delivered: the controller subscribes to ``/fes/stimulation/limited``, where the
bridge repeats its delivered stimulation when its limits changed the command (nothing on the
steady path: a message per step to the controller cost the loop 0.1-0.3 ms p50 on 2 cores).
When one answers its last command (the same stamp), the excitation the muscles received (the
pulses through the subject's recruitment curves) replaces that command in the delay buffer and
the activation estimate
(:meth:`fes_controller.controller.MpcController.account_delivered`): the bridge's rate limits
cut a command that jumps (after a stall, the resumed controller's first commands), and
predicting from the command instead made the loop chase a muscle it believed active
(``use_delivered_stimulation``; without a bridge nothing arrives and nothing changes).

Start of a trial: the first window of a playback may arrive ahead of its stamp (the gait
player's ``lead_in_s``); the plant holds the leg until that stamp. Until the leg state reaches
it the controller commands zero and solves the first problem once ahead of time
(:meth:`fes_controller.controller.MpcController.prepare`: the cold start's extra iterations,
30-80 ms on a loaded machine), so its first command is ready when the leg starts to move. A
first command 100 ms late misses the knee extensor's pre-activation before weight acceptance
and the knee collapses in the first stance (offline as in ROS).
"""

import threading
import time

from fes_model.dynamics import LegModel
from fes_model.input_bounds import BOUND_DESCRIPTIONS, InputBounds
from fes_model.preview import (gait_reference_window, GaitPreviewBuffer, NEW_TIMELINE,
                               OLDER_IGNORED, stamp_s)
from fes_model.profile import load_profile, ProfileError
from fes_model.recruitment import stimulation_to_excitation
from fes_msgs.msg import (ControllerDiagnostics, ExcitationPlan, GaitReference, LegState,
                          MuscleExcitation, StimulationCommand)
from fes_common import qos, topics
from fes_common.node_main import (run_node_main, spin_events_until_stopped,
                                  use_sim_time_change_refused)
from fes_common.throttle import ThrottledLog
import numpy as np
from rclpy._rclpy_pybind11 import RCLError
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType, JumpThreshold
from rclpy.duration import Duration
from rclpy.node import Node
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)

from .controller import (MpcController, STATUS_BAD_REFERENCE, STATUS_BAD_STATE,
                         STATUS_DEADLINE_MISSED, STATUS_NO_CLOCK, STATUS_NO_REFERENCE,
                         STATUS_OK, STATUS_REFERENCE_CONFLICT, STATUS_STALE_STATE,
                         STATUS_TIME_JUMP)
from .instants import ControlInstants
from .ocp import ControllerConfigError, MpcSettings


# Stamps of one playback are 10 ms apart (scheduled, even after a stall of the player), but a
# subscriber that stalls loses windows (keep-last-1): a gap alone is no new trial unless the
# window is announced ahead of its stamp (the player's lead-in) or the gap is this long.
NEW_TRIAL_GAP_S = 1.0
AHEAD_S = 0.02


def _starts_new_trial(latest_s, stamp_s_, now_s):
    """Whether a window stamped ``stamp_s_`` starts a new playback after ``latest_s``."""
    if latest_s is None or stamp_s_ < latest_s:
        return True
    gap = stamp_s_ - latest_s
    return gap > NEW_TRIAL_GAP_S or (gap > 0.1 and stamp_s_ > now_s + AHEAD_S)


def _float_range(lo, hi):
    return [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]


def _int_range(lo, hi):
    return [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]


# Longest horizon that tracked the real gait offline in the tests (50 x 20 ms), s.
LONGEST_TESTED_HORIZON_S = 1.0
#: How often the publishers of the gait reference are counted (graph query, not per message), s.
GRAPH_CHECK_PERIOD_S = 0.5
#: Smallest eq. 8 normaliser accepted from a GaitReference, rad (0 means: not given).
MIN_NORMALISER_RAD = 0.01


def reference_window(msg, horizon_steps, step_s):
    """Resample a GaitReference preview onto the horizon grid t_0..t_N.

    Returns
    -------
    tuple
        ``w`` (N + 1, 8) gait inputs, ``ref`` (N + 1, 2) desired hip and knee angles, rad.
        Beyond the end of the preview the last sample is held.
    """
    samples = msg.sample
    t = np.array([s.time_from_stamp_s for s in samples], dtype=float)
    grid = step_s * np.arange(horizon_steps + 1)
    trunk = np.array([s.trunk_angle_rad for s in samples])
    trunk_vel = np.gradient(trunk, t) if len(t) > 1 else np.zeros_like(trunk)
    cols = [trunk, trunk_vel,
            [s.hip_acceleration_x_m_s2 for s in samples],
            [s.hip_acceleration_y_m_s2 for s in samples],
            [s.grf_x_n for s in samples], [s.grf_y_n for s in samples],
            [s.cop_x_m for s in samples], [s.cop_y_m for s in samples]]
    w = np.column_stack([np.interp(grid, t, np.asarray(c, float)) for c in cols])
    ref = np.column_stack([np.interp(grid, t, [s.hip_angle_rad for s in samples]),
                           np.interp(grid, t, [s.knee_angle_rad for s in samples])])
    return w, ref


#: Resuming from a suspension of the process (ControllerNode._backlog), a leg state older than
#: this many control steps starts no step, steps. After SIGCONT the first command is the one the
#: knee feels: the resumed optimum brakes the knee hard, and offline (the same stall emulated,
#: deterministic) each millisecond the first command comes late after its state costs the knee:
#: 5.33 deg RMS on time, 5.79 / 6.27 / 7.11 / 8.13 deg 2 / 4 / 8 / 16 ms late. Across processes
#: (300 ms stall from 0.22 s, interleaved runs, 2026-12-22) the stalled knee RMS by the median
#: was 6.7 deg at 0.5 step, 7.2 at one step and 8.1 at 0.3 step (waiting for the next live
#: state costs more than taking a queued one 5-10 ms old).
RESUME_MAX_STATE_AGE_STEPS = 0.5
#: More than this many control periods without a step is a suspension of the process (or a
#: step that itself took that long), periods: the queued states are skipped on resuming
#: (``_backlog``), and a warm step that took longer than this from its start to its command
#: (the process was stopped or starved during it: a SIGSTOP that lands inside a step) does not
#: send that command. It answers a leg state that old; sent, the bridge delivered it as new and
#: began its plan hold again from that old plan's first row. The 300 ms stall benchmark stops
#: the controller at 0.22 s, next to the step of that instant, and a traced run (2026-12-25) had
#: the stop land between the step's preview and its solve: the command for a leg state 300 ms
#: old went out 1.4 ms after SIGCONT. Not sending it did not move the stall figure: in 10
#: interleaved pairs each (2026-12-25) the stalled knee RMS was +3.16 deg over the unstalled
#: run with it and +2.19 without by the median, both spread over 1.5-4 deg; it is kept because
#: such a command must not reach the muscles.
SUSPENSION_PERIODS = 3.0


class ControllerNode(Node):
    """The controller node (thin layer over :class:`fes_controller.controller.MpcController`)."""

    def __init__(self, **kwargs):
        super().__init__('controller', **kwargs)
        d = self.declare_parameter
        d('subject_profile', 'able_bodied', ParameterDescriptor(
            description="Subject profile of the controller's model (name or YAML path)",
            read_only=True))
        d('solver', 'fast', ParameterDescriptor(
            description="Solver: 'fast' (real-time iteration, condensed Gauss-Newton QP) or "
                        "'ipopt' (to convergence)", read_only=True))
        d('model', 'full', ParameterDescriptor(
            description="Prediction model: 'full' (12 states with activation dynamics) or "
                        "'reduced' (4 states, activations as control)", read_only=True))
        d('horizon_steps', 25, ParameterDescriptor(
            description='Horizon length, steps', integer_range=_int_range(2, 200),
            read_only=True))
        d('step_s', 0.02, ParameterDescriptor(
            description='Prediction step, s', floating_point_range=_float_range(0.005, 0.1),
            read_only=True))
        d('substeps', 4, ParameterDescriptor(
            description='RK4 substeps per prediction step', integer_range=_int_range(1, 20),
            read_only=True))
        d('command_latency_s', 0.0, ParameterDescriptor(
            description='Latency of the command path (controller -> bridge -> stimulator -> '
                        "muscle) added to each muscle's delay in the prediction, s; measure it "
                        "(loop_latency benchmark, or the stimulator's frames against the "
                        'excitation stamps)',
            floating_point_range=_float_range(0.0, 0.2), read_only=True))
        d('lambda1', 0.5, ParameterDescriptor(
            description='Eq. 8 weight of the normalised hip tracking error (dimensionless)',
            floating_point_range=_float_range(0.0, 1000.0)))
        d('lambda2', 0.5, ParameterDescriptor(
            description='Eq. 8 weight of the squared excitations (dimensionless; below 1e-6 '
                        'the fast solver damps its step by 1e-6, see ocp.LAMBDA2_DAMPING)',
            floating_point_range=_float_range(0.0, 1000.0)))
        d('control_rate_hz', 50.0, ParameterDescriptor(
            description='Rate of the excitation commands, Hz',
            floating_point_range=_float_range(1.0, 500.0), read_only=True))
        d('max_consecutive_failures', 5, ParameterDescriptor(
            description='Consecutive solver failures after which zero excitation is commanded',
            integer_range=_int_range(1, 1000), read_only=True))
        d('state_timeout_s', 0.1, ParameterDescriptor(
            description='Leg state that arrived longer ago than this stops commanding (zero '
                        'excitation), s',
            floating_point_range=_float_range(0.001, 10.0), read_only=True))
        d('max_state_age_s', 0.25, ParameterDescriptor(
            description='Leg state stamped longer than this before its arrival (by the '
                        "node's clock) is rejected as too old, s",
            floating_point_range=_float_range(0.001, 10.0), read_only=True))
        d('max_stamp_ahead_s', 0.05, ParameterDescriptor(
            description='Leg state stamped more than this after its arrival (by the '
                        "node's clock) is rejected, s",
            floating_point_range=_float_range(0.0, 1.0), read_only=True))
        d('reference_timeout_s', 0.5, ParameterDescriptor(
            description='No gait reference window for this long (counted from its arrival, or '
                        'from its stamp when it came ahead) stops commanding (zero '
                        'excitation), s',
            floating_point_range=_float_range(0.01, 60.0), read_only=True))
        d('use_delivered_stimulation', True, ParameterDescriptor(
            description='Take the excitation the bridge delivered for the last command when '
                        'its limits changed it (/fes/stimulation/limited, through the '
                        'recruitment curves) as the command sent, in the delay buffer and the '
                        'activation estimate',
            read_only=True))
        d('plan_hold_max_s', 0.2, ParameterDescriptor(
            description='Plan hold of the receivers (the bridge, the plant: their '
                        'plan_hold_max_s): steps missed after a stall are accounted with the '
                        'plan rows they played for this long, s (0: the last command held)',
            floating_point_range=_float_range(0.0, 2.0), read_only=True))
        defaults = InputBounds()
        for name, (desc, lo, hi) in BOUND_DESCRIPTIONS.items():
            d(name, getattr(defaults, name), ParameterDescriptor(
                description=desc, floating_point_range=_float_range(lo, hi), read_only=True))
        p = self.get_parameter
        profile_name = p('subject_profile').value
        settings = MpcSettings(
            horizon_steps=p('horizon_steps').value, step_s=p('step_s').value,
            lambda1=p('lambda1').value, lambda2=p('lambda2').value, model=p('model').value,
            solver=p('solver').value, substeps=p('substeps').value,
            command_latency_s=p('command_latency_s').value,
            max_consecutive_failures=p('max_consecutive_failures').value)
        try:
            settings.validate()
            self._profile = load_profile(profile_name)
            self.core = MpcController(LegModel(self._profile), settings)
            self.bounds = InputBounds(**{name: p(name).value for name in BOUND_DESCRIPTIONS})
        except (ControllerConfigError, ProfileError, FileNotFoundError, ValueError) as exc:
            raise SystemExit(f'controller: {exc}') from exc
        self.settings = settings
        self.state_timeout_s = float(p('state_timeout_s').value)
        self.max_state_age_s = float(p('max_state_age_s').value)
        self.max_stamp_ahead_s = float(p('max_stamp_ahead_s').value)
        self.reference_timeout_s = float(p('reference_timeout_s').value)
        self._max_slot_gap = int(settings.horizon_steps)
        self._hold_steps = int(float(p('plan_hold_max_s').value) / settings.step_s + 1e-9)
        self._horizon_s = settings.horizon_steps * settings.step_s
        self._thigh_max_rad = self.bounds.max_joint_angle_rad + self.bounds.max_trunk_angle_rad
        self._use_sim_time = bool(p('use_sim_time').value)
        self._lock = threading.Lock()
        self._leg = None
        self._leg_time = None
        self._leg_stamp_s = None
        self._ref = None
        self._ref_deadline = None
        self._preview = GaitPreviewBuffer(max_messages=256)  # 2.5 s of windows at 100 Hz
        self._trial_start_s = None
        self._new_trial = False
        self._instants = ControlInstants(settings.step_s)
        self._last_state_wake = -np.inf
        self._log = ThrottledLog(self.get_logger(), 1.0)
        self._last_command = np.zeros(4)
        self._last_w = np.zeros((2, 8))
        # Bad input since the last step (text naming it), and a second reference source.
        self._state_problem = None
        self._ref_problem = None
        # The newest rejection (monotonic time, text), kept: why there is no valid input.
        self._state_rejected = None
        self._ref_rejected = None
        self._ref_time = None
        self._conflict = None
        # Monotonic time of the last step, s; None until the first one (the time from here to
        # the executor's first callback, gc.freeze and entering real-time scheduling
        # included, is a start, not a suspension of the process).
        self._last_step_s = None
        # How long the last step took, s: a step that took long (the first problem's cold
        # solve before the trial, on a loaded machine) is no time the process did not run.
        self._last_step_took_s = 0.0
        # Whether a queued leg state skipped (after the start or a suspension) was said: once
        # for the node's life, at info; each suspension itself is warned about (throttled).
        self._said_queued_skip = False
        # Until this monotonic time (s) the node is resuming from a suspension of its process
        # (_backlog): set when a step finds it did not run, one period on.
        self._resuming_until_s = -np.inf
        self.ticks = 0
        # A step of this node's clock (/clock with use_sim_time) beyond the horizon forward or
        # a step back, seen by the clock itself: the stamps alone may not show it, since a
        # window sent before the step and taken after it is restamped to the new time
        # (preview.stamp_s) and reads as a new trial. Reported by the next solved step.
        self._clock_jump_s = None
        self._jump_handle = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=Duration(seconds=self._horizon_s),
                          min_backward=Duration(seconds=-settings.step_s),
                          on_clock_change=False),
            post_callback=self._on_clock_jump)
        self.pub_exc = self.create_publisher(MuscleExcitation, topics.EXCITATION,
                                             qos.COMMAND_QOS)
        # One message object per publisher, refilled each step (publish serialises it at
        # once): no construction on the path from the leg state to u_0.
        self._exc_msg = MuscleExcitation()
        # The plan goes out right after its excitation (never delaying u_0), same stamp.
        self.pub_plan = self.create_publisher(ExcitationPlan, topics.EXCITATION_PLAN,
                                              qos.COMMAND_QOS)
        self._plan_msg = ExcitationPlan()
        self._plan_msg.step_s = float(settings.step_s)
        self.pub_diag = self.create_publisher(ControllerDiagnostics,
                                              topics.CONTROLLER_DIAGNOSTICS, qos.STATE_QOS)
        inputs = MutuallyExclusiveCallbackGroup()
        self.create_subscription(LegState, topics.LEG_STATE,
                                 lambda m: self._guarded(self._on_leg, m), qos.STATE_QOS,
                                 callback_group=inputs)
        self._ref_sub = self.create_subscription(GaitReference, topics.GAIT_REFERENCE,
                                                 lambda m: self._guarded(self._on_ref, m),
                                                 qos.REFERENCE_QOS, callback_group=inputs)
        # The stamp of the leg state of the last command pushed to the core's past, (s, ns);
        # None when that command had no leg state.
        self._pushed_stamp = None
        self.delivered_corrections = 0
        if bool(p('use_delivered_stimulation').value):
            self.create_subscription(StimulationCommand, topics.STIMULATION_LIMITED,
                                     lambda m: self._guarded(self._on_delivered, m),
                                     qos.COMMAND_QOS, callback_group=inputs)
        self.add_on_set_parameters_callback(self._on_params)
        self.period_s = 1.0 / float(p('control_rate_hz').value)
        # The timers run on the steady clock: use_sim_time without /clock (or a clock that
        # jumps) must not stop the commands and the diagnostics.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        timers = MutuallyExclusiveCallbackGroup()
        self._timer = self.create_timer(self.period_s, self._on_tick, callback_group=timers,
                                        clock=steady)
        self._graph_timer = self.create_timer(
            GRAPH_CHECK_PERIOD_S, lambda: self._guarded(self._check_sources),
            callback_group=timers, clock=steady)
        self.get_logger().info(
            f"controller up: profile '{profile_name}', solver {settings.solver}, model "
            f'{settings.model}, horizon {settings.horizon_steps} x {settings.step_s} s')
        if settings.horizon_steps * settings.step_s > LONGEST_TESTED_HORIZON_S + 1e-9:
            self.get_logger().warning(
                f'horizon {settings.horizon_steps * settings.step_s:.2f} s is longer than '
                f'the longest that tracked in the tests ({LONGEST_TESTED_HORIZON_S} s); '
                'without tail recovery a 1 s horizon let the knee collapse offline '
                '(src/fes_controller/README.md): check it with the feasibility command first')

    def _on_params(self, params):
        refused = use_sim_time_change_refused(
            self, params, 'its stamps, trial and control instants are on the clock it started '
            'with; its timers run on the steady clock')
        if refused is not None:
            return refused
        for param in params:
            if param.name in ('lambda1', 'lambda2'):
                setattr(self.core.settings, param.name, float(param.value))
        return SetParametersResult(successful=True)

    def _now_s(self):
        return self.get_clock().now().nanoseconds * 1e-9

    def _guarded(self, callback, *args):
        """Run an executor callback; an exception is logged (throttled), never ends the node."""
        try:
            callback(*args)
        except RCLError:
            if self.context.ok():
                self._log.log('callback', f'{callback.__name__} failed (rcl)', error=True)
        except Exception as exc:  # noqa: B902 - no input may stop the controller
            self._log.log('callback', f'{callback.__name__} failed: {type(exc).__name__}: '
                          f'{exc}; input ignored', error=True)

    def _on_leg(self, msg):
        now = self._now_s()
        stamp = stamp_s(msg.header.stamp, now)
        problem = None
        lead = stamp - now
        if lead > self.max_stamp_ahead_s:
            kind = 'ahead'
            problem = (f"leg state stamped {lead:.3f} s ahead of this node's clock (more "
                       f'than max_stamp_ahead_s = {self.max_stamp_ahead_s:g} s)')
        elif -lead > self.max_state_age_s:
            kind = 'old'
            problem = (f'leg state stamped {-lead:.3f} s before its arrival (older than '
                       f'max_state_age_s = {self.max_state_age_s:g} s)')
        else:
            bad = self.bounds.state_problem(msg.hip_angle_rad, msg.hip_velocity_rad_s,
                                            msg.knee_angle_rad, msg.knee_velocity_rad_s)
            if bad is None and not abs(msg.thigh_angle_rad) <= self._thigh_max_rad:
                bad = f'thigh_angle_rad = {msg.thigh_angle_rad:.6g} is not plausible'
            if bad is not None:
                kind, problem = 'implausible', f'leg state with {bad}'
        if problem is not None:
            problem += ': rejected'
            with self._lock:
                self._state_problem = problem
                self._state_rejected = (time.monotonic(), problem)
            self._log.log(kind, problem)
            return
        with self._lock:
            self._leg = msg
            self._leg_time = time.monotonic()
            self._leg_stamp_s = stamp
            self._instants.observe(stamp)
            start = self._trial_start_s
            if start is None or stamp < start - 0.5 * self.settings.step_s:
                return
            if self._backlog(stamp, now) or not self._instants.wakes(stamp):
                return
        # The first state of a new control instant starts its step at once (state-triggered:
        # the state is fresh and the steps one step apart, fes_controller.instants); the timer
        # only covers the time before the trial and a silent plant.
        self._last_state_wake = time.monotonic()
        self._step()

    def _backlog(self, stamp, now):
        """Whether a leg state stamped ``stamp`` is one queued while this process did not run.

        After a stall of the controller's own process (SIGSTOP, a descheduled VM) the states
        the plant sent meanwhile arrive in a burst. A step on each of them sends commands for
        instants long gone, each in force for a millisecond, which the delay buffer and the
        activation estimate then take for a whole step each. While the last step is more than
        three periods ago, and for one period after a step found the node suspended (that
        step ran, so the last step is no longer long ago, but the queued states may still be
        arriving), a state older than ``RESUME_MAX_STATE_AGE_STEPS`` steps starts no step; the
        first fresh one does (or the timer, after that period, with the newest). The same
        before the first step: the states queued while the node started (said once, at info
        level: a start is no suspension).
        """
        return self._resuming(time.monotonic()) and self._queued_while_suspended(stamp, now)

    def _resuming(self, monotonic_s):
        """Whether the node is resuming from a suspension of its process (see _backlog)."""
        return (self._last_step_s is None
                or monotonic_s - self._last_step_s > SUSPENSION_PERIODS * self.period_s
                or monotonic_s < self._resuming_until_s)

    def _queued_while_suspended(self, stamp, now):
        """Whether a leg state stamped ``stamp`` is too old at ``now`` to resume on (s)."""
        return now - stamp > RESUME_MAX_STATE_AGE_STEPS * self.settings.step_s

    def _on_delivered(self, msg):
        """Account the delivered stimulation answering the last command (see the module doc)."""
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        if self._pushed_stamp is None or stamp != self._pushed_stamp:
            return  # a stop, a plan row, or an answer to an older command
        excitation, problems = stimulation_to_excitation(msg, self._profile)
        if problems:
            self._log.log('delivered', f'delivered stimulation not accounted: '
                          f'{"; ".join(problems)}')
            return
        if self.core.account_delivered(excitation):
            self.delivered_corrections += 1

    def _reference_problem(self, msg, window):
        """Return why an otherwise well-formed window cannot be used, or None."""
        problem = self.bounds.gait_problem(window[1], window[2])
        if problem is not None:
            return f'gait reference with {problem} (physical bounds)'
        for name in ('hip_angle_max_rad', 'knee_angle_max_rad'):
            value = getattr(msg, name)
            if value != 0.0 and not MIN_NORMALISER_RAD <= value <= self.bounds.max_joint_angle_rad:
                return (f'gait reference with {name} = {value:.6g}: an eq. 8 normaliser must be '
                        f'0 (not given: taken from the preview) or in [{MIN_NORMALISER_RAD:g}, '
                        f'max_joint_angle_rad = {self.bounds.max_joint_angle_rad:g}] rad')
        return None

    def _on_clock_jump(self, jump):
        delta_s = jump.delta.nanoseconds * 1e-9
        before_ns = self.get_clock().now().nanoseconds - jump.delta.nanoseconds
        if before_ns <= 0:
            return  # the first /clock: the clock starts, it does not jump
        with self._lock:
            if self._instants.served_s is not None or self._trial_start_s is not None:
                self._clock_jump_s = delta_s

    def _on_ref(self, msg):
        try:
            window = gait_reference_window(msg)
            problem = self._reference_problem(msg, window)
        except ValueError as exc:
            problem = str(exc)
        if problem is not None:
            self._reject_ref('rejected', problem + ': rejected')
            return
        now = self._now_s()
        stamp = stamp_s(msg.header.stamp, now)
        latest = self._preview.latest_stamp_s
        # Going back: a new timeline only if there is one publisher (graph query, only here).
        single = (latest is None or stamp >= latest
                  or self._ref_sub.get_publisher_count() <= 1)
        with self._lock:
            try:
                outcome = self._preview.offer(stamp, *window, new_timeline=single)
            except ValueError as exc:
                problem, kind = f'gait reference rejected: {exc}', 'rejected'
            else:
                if outcome == OLDER_IGNORED:
                    kind = 'older'
                    problem = (f'gait reference stamped {latest - stamp:.3f} s before the '
                               'newest window: ignored (stamps must increase; a second '
                               'publisher or a bad stamp)')
                else:
                    if outcome == NEW_TIMELINE or _starts_new_trial(latest, stamp, now):
                        self._trial_start_s = stamp
                        self._new_trial = True
                    self._ref = msg
                    self._ref_time = time.monotonic()
                    self._ref_deadline = (time.monotonic() + max(0.0, stamp - now)
                                          + self.reference_timeout_s)
                    if window[0][-1] < self._horizon_s - 1e-9:
                        kind = 'short'
                        problem = (f'gait reference preview covers {window[0][-1]:.3f} s of '
                                   f'the {self._horizon_s:.3f} s horizon: its last sample is '
                                   'held beyond')
                    if outcome == NEW_TIMELINE:
                        kind = 'timeline'
                        problem = (f'gait reference stamps went back to {stamp:.3f} s for '
                                   'good: a new trial')
        if problem is not None:
            self._reject_ref(kind, problem)

    def _reject_ref(self, kind, problem):
        with self._lock:
            self._ref_problem = problem
            if kind not in ('short', 'timeline'):  # used windows, said so
                self._ref_rejected = (time.monotonic(), problem)
        self._log.log(kind, problem)

    def _check_sources(self):
        """Name the publishers of the gait reference when there is more than one."""
        infos = self.get_publishers_info_by_topic(topics.GAIT_REFERENCE)
        if len(infos) <= 1:
            self._conflict = None
            return
        names = ', '.join(sorted(i.node_namespace.rstrip('/') + '/' + i.node_name
                                 for i in infos))
        text = (f'{len(infos)} publishers of {topics.GAIT_REFERENCE} ({names}): run one gait '
                'source; windows older than the newest are ignored, so one timeline is '
                'followed')
        self._log.log('conflict', text)
        self._conflict = text

    def _on_tick(self):
        self.ticks += 1
        if time.monotonic() - self._last_state_wake < 1.5 * self.period_s:
            return  # the leg states are triggering the steps
        self._step()

    def _step(self):
        """One control step; a failure commands zero and is logged, never ends the node."""
        start = time.monotonic()
        try:
            self._control_step()
        except RCLError:
            if self.context.ok():
                raise
        except Exception as exc:  # noqa: B902 - keep commanding zero, never die silently
            self.get_logger().error(f'control step failed: {exc}')
            self._publish(np.zeros(4), None, STATUS_STALE_STATE, f'internal error: {exc}')
        finally:
            self._last_step_took_s = time.monotonic() - start

    def _hold_zero(self, leg, status, text):
        """Command zero without solving (stale state, no reference, no clock)."""
        x = np.zeros(4) if leg is None else self._x_mech(leg, 0.0)
        step = self.core.hold_zero(x, self._last_w[0], self._last_w[1], status, text)
        self._pushed_stamp = self._stamp_of(leg)
        self._instants.reset()
        self._last_command = np.zeros(4)
        self._publish(step.excitation, leg, step.status, step.status_text)

    def _control_step(self):
        with self._lock:
            leg, leg_time, ref = self._leg, self._leg_time, self._ref
            leg_stamp = self._leg_stamp_s
            trial_start = self._trial_start_s
            ref_deadline = self._ref_deadline
            new_trial, self._new_trial = self._new_trial, False
            state_problem, self._state_problem = self._state_problem, None
            ref_problem, self._ref_problem = self._ref_problem, None
            state_rejected, ref_rejected = self._state_rejected, self._ref_rejected
            ref_time = self._ref_time
            clock_jump_s = self._clock_jump_s
        if new_trial:
            self._instants.reset()
            if not self.core.cold:
                self.core.reset()  # a new playback: forget the last trial's plan and commands
        now = time.monotonic()
        starting = self._last_step_s is None
        suspended_s = 0.0 if starting else now - self._last_step_s
        resuming = self._resuming(now)
        self._last_step_s = now
        if starting:
            # One period of a resume's rules: the states queued during the start may still
            # be arriving, whatever this first step did (a timer step without a state too).
            self._resuming_until_s = now + self.period_s
        stale = leg is None or now - leg_time > self.state_timeout_s or (
            ref is not None and now > ref_deadline)
        backlog = (leg is not None and resuming
                   and self._queued_while_suspended(leg_stamp, self._now_s()))
        suspension_s = SUSPENSION_PERIODS * self.period_s
        if leg is not None and backlog or (
                stale and leg is not None and suspended_s > max(self.state_timeout_s,
                                                                suspension_s)):
            # This process did not run (SIGSTOP, a descheduled VM): its inputs look old only
            # because it did not read them, or are the backlog queued meanwhile (_backlog). The
            # next fresh state starts a step; one period later the rules below apply again.
            if suspended_s > suspension_s:
                self._resuming_until_s = now + self.period_s
                idle_s = suspended_s - self._last_step_took_s
                if idle_s > suspension_s:
                    self._log.log('suspended', f'controller did not run for {idle_s:.3f} s: '
                                  'waiting one period for the queued inputs')
                else:  # its own last step held the executor (a long solve), not a stop
                    self._log.log('long_step', "controller's last step took "
                                  f'{self._last_step_took_s:.3f} s: waiting one period for '
                                  'the inputs queued meanwhile')
            elif not self._said_queued_skip:
                # Within the period after the start or a suspension: a queued state, skipped.
                # Said once (the suspension itself is warned about above, each time).
                self._said_queued_skip = True
                self.get_logger().info('skipping the leg states queued while the controller '
                                       'started (or was stopped)')
            return
        if self._use_sim_time and self.get_clock().now().nanoseconds == 0:
            self._hold_zero(leg, STATUS_NO_CLOCK,
                            'use_sim_time is true and no /clock has arrived: zero excitation; '
                            'start the /clock source or restart with use_sim_time:=false')
            return
        if leg is None or now - leg_time > self.state_timeout_s:
            age = 'no leg state yet' if leg is None else f'leg state {now - leg_time:.3f} s old'
            if state_rejected is not None and (leg is None or state_rejected[0] > leg_time):
                self._hold_zero(leg, STATUS_BAD_STATE,
                                f'no valid leg state ({age}): {state_rejected[1]}; zero '
                                'excitation')
            else:
                self._hold_zero(leg, STATUS_STALE_STATE,
                                f'stale state ({age} > {self.state_timeout_s} s): '
                                'zero excitation')
            return
        if ref is None or now > ref_deadline:
            what = ('no gait reference yet' if ref is None else
                    f'no gait reference for {now - ref_deadline + self.reference_timeout_s:.3f}'
                    f' s (reference_timeout_s = {self.reference_timeout_s:g} s)')
            if ref_rejected is not None and (ref is None or ref_rejected[0] > ref_time):
                self._hold_zero(leg, STATUS_BAD_REFERENCE,
                                f'{what}: {ref_rejected[1]}; zero excitation')
            else:
                self._hold_zero(leg, STATUS_NO_REFERENCE, f'{what}: zero excitation')
            return
        s = self.core.settings
        waiting = trial_start is not None and leg_stamp < trial_start - 0.5 * s.step_s
        times = (trial_start if waiting else leg_stamp) + s.step_s * np.arange(
            s.horizon_steps + 1)
        with self._lock:
            w, r = self._preview.sample(times)
        x = self._x_mech(leg, w[0, 1])
        norms = (ref.hip_angle_max_rad or float(np.max(np.abs(r[:, 0]))) or 1.0,
                 ref.knee_angle_max_rad or float(np.max(np.abs(r[:, 1]))) or 1.0)
        if waiting:
            # The leg is held until the trial starts: prepare the first solve, command zero.
            if self.core.cold:
                result = self.core.prepare(x, w, r[1:], norms)
                if result is not None:
                    self.get_logger().info(
                        f'first problem solved ahead of the trial start in '
                        f'{result.solve_time_s * 1e3:.1f} ms')
            self._publish(np.zeros(4), leg, STATUS_NO_REFERENCE,
                          f'waiting for the trial start ({trial_start - leg_stamp:.3f} s)')
            return
        self._last_w = w[:2]
        # What this step changes, to undo if its command comes too late to be sent.
        checkpoint = self.core.checkpoint()
        served_s = self._instants.served_s
        # Control instants one step apart by the leg states' stamps (fes_controller.instants):
        # the delay buffer and the warm start advance by the steps that really passed.
        gap = self._instants.steps_since_served(leg_stamp)
        jump = None
        if gap is not None:
            if gap == 0:  # this control instant is already served (timer jitter)
                self._publish(self._last_command, leg, *self._with_problems(
                    STATUS_OK, 'command of this control instant repeated', None,
                    state_problem, ref_problem))
                return
            if 0 < gap <= self._max_slot_gap:
                self.core.elapse(gap - 1, x, w[0], w[1], self._hold_steps)
            else:
                # A clock step (the stamps went back, or ahead by more than the horizon):
                # nothing of the plan or the delay buffer fits the new time; start cold there.
                jump = (f'leg state stamps jumped {gap * s.step_s:+.3f} s from the last control'
                        ' instant: plan dropped, cold start at the new time')
                self._log.log('jump', jump)
                self.core.reset()
        if clock_jump_s is not None:
            with self._lock:
                if self._clock_jump_s == clock_jump_s:   # not a newer jump meanwhile
                    self._clock_jump_s = None
            if jump is None:
                jump = (f'the clock jumped {clock_jump_s:+.3f} s: plan dropped, cold start at '
                        'the new time')
                self._log.log('jump', jump)
                if not self.core.cold:
                    self.core.reset()
        self._instants.serve(leg_stamp)
        warm = not self.core.cold
        step = self.core.step(x, w, r[1:], norms, r[0])
        took_s = time.monotonic() - now
        if warm and took_s > suspension_s:
            # Stopped or starved during the step: not sent, as if the step had not run (the
            # receivers go on with the plan sent before it; the next fresh state steps).
            self.core.restore(checkpoint)
            self._instants.served_s = served_s
            text = (f'control step took {took_s:.3f} s (the process was stopped or starved '
                    'during it): its command, that late, is not sent; the receivers play the '
                    'plan sent before it')
            self._log.log('stale_step', text)
            self._publish(self._last_command, leg, STATUS_DEADLINE_MISSED, text, step,
                          send=False)
            return
        self._pushed_stamp = self._stamp_of(leg)
        self._last_command = np.asarray(step.excitation, dtype=float).copy()
        status, text = self._with_problems(step.status, step.status_text, jump, state_problem,
                                           ref_problem)
        self._publish(step.excitation, leg, status, text, step)

    def _with_problems(self, status, text, jump, state_problem, ref_problem):
        """Return (status, text) naming the bad input that did not stop the step.

        The first of: a time jump, a second reference source, a rejected leg state, a
        rejected or short reference window. A solver failure keeps its own status; the text
        names the input too.
        """
        for code, problem in ((STATUS_TIME_JUMP, jump),
                              (STATUS_REFERENCE_CONFLICT, self._conflict),
                              (STATUS_BAD_STATE, state_problem),
                              (STATUS_BAD_REFERENCE, ref_problem)):
            if problem is not None:
                return (code if status == STATUS_OK else status), f'{problem}; {text}'
        return status, text

    @staticmethod
    def _stamp_of(leg):
        """Return the stamp of ``leg`` as (s, ns), the one its command is published with.

        None without a leg state: that zero command is stamped with the time of its publish,
        and there is nothing of it for the bridge's limits to cut.
        """
        return None if leg is None else (leg.header.stamp.sec, leg.header.stamp.nanosec)

    @staticmethod
    def _x_mech(leg, trunk_velocity):
        return np.array([leg.thigh_angle_rad, leg.hip_velocity_rad_s - trunk_velocity,
                         leg.knee_angle_rad, leg.knee_velocity_rad_s])

    def _publish(self, excitation, leg, status, text, step=None, send=True):
        """Publish the command and its plan (unless not ``send``), then the diagnostics."""
        if not self.context.ok():
            return  # shutting down: the publishers are gone
        if send:
            msg = self._exc_msg
            if leg is not None:
                msg.header.stamp = leg.header.stamp
            else:
                msg.header.stamp = self.get_clock().now().to_msg()
            msg.excitation = [min(max(float(v), 0.0), 1.0) for v in excitation]
            self.pub_exc.publish(msg)
            if step is not None and step.plan is not None:
                plan = self._plan_msg
                plan.header.stamp = msg.header.stamp
                plan.num_steps = int(step.plan.shape[0])
                plan.excitation = step.plan.ravel().tolist()
                self.pub_plan.publish(plan)
        diag = ControllerDiagnostics()
        diag.header.stamp = self.get_clock().now().to_msg()
        diag.status = int(status)
        diag.status_text = text
        diag.solver = self.core.settings.solver
        diag.consecutive_failures = int(self.core.consecutive_failures)
        diag.saturated = [bool(v >= 0.99) for v in excitation]
        if step is not None and step.result is not None:
            res = step.result
            diag.solver_return_status = str(res.return_status)
            diag.iterations = int(res.iterations)
            diag.solve_time_s = float(res.solve_time_s)
            diag.deadline_missed = bool(res.solve_time_s > self.period_s)
            for name in ('cost_hip', 'cost_knee', 'cost_excitation'):
                if not np.isfinite(getattr(res, name)):
                    break
            else:
                diag.cost_hip_tracking = float(res.cost_hip)
                diag.cost_knee_tracking = float(res.cost_knee)
                diag.cost_excitation = float(res.cost_excitation)
                diag.cost_total = float(res.cost_total)
            diag.hip_error_rad = float(step.hip_error_rad)
            diag.knee_error_rad = float(step.knee_error_rad)
            if diag.deadline_missed and status == STATUS_OK:
                diag.status = 5
        self.pub_diag.publish(diag)


def main(args=None):
    """Run the controller node until a stop signal (exit 0)."""
    return run_node_main('controller', ControllerNode, args, freeze_gc=True,
                         run=spin_events_until_stopped)


if __name__ == '__main__':
    raise SystemExit(main())

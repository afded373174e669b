"""ROS 2 node ``plant``: the simulated leg driven by excitations or delivered stimulation.

Subscribes
----------
- ``fes_common.topics.EXCITATION`` (fes_msgs/MuscleExcitation) when ``input_mode`` is
  ``excitation``, or ``fes_common.topics.STIMULATION_DELIVERED`` (fes_msgs/StimulationCommand,
  mapped through the subject's recruitment curves) when it is ``stimulation``.
- ``fes_common.topics.GAIT_REFERENCE`` (fes_msgs/GaitReference): the trunk angle and velocity,
  the hip acceleration, the ground reaction force and the centre of pressure (the model's
  exogenous inputs w) of the moment and of the preview window that follows it.

Publishes (at ``publish_rate_hz``)
----------------------------------
- ``fes_common.topics.LEG_STATE`` (fes_msgs/LegState) and ``fes_common.topics.JOINT_STATES``
  (sensor_msgs/JointState, joints ``hip`` and ``knee``: position rad, velocity rad/s, effort =
  net joint torque N m).
- ``/clock`` with the simulation time when ``publish_clock`` is true (sim-time mode: other
  nodes started with ``use_sim_time:=true`` follow the plant).

- ``fes_common.topics.PLANT_STATUS`` (fes_msgs/PlantStatus, latched) at 2 Hz on the steady
  clock: the worst level and the newest problem since the previous status (a rejected or
  clipped input, a blow-up reset, a missing /clock), counters since the start.

Service ``fes_common.topics.PLANT_RESET_SERVICE`` (fes_msgs/srv/ResetLeg) resets to a state
(angles within the ``initial_*`` ranges, velocities within +-20 rad/s; anything else is refused
with a message naming the value).

Stale, missing or bad input (the documented policy)
---------------------------------------------------
Every input is checked on arrival; a bad one is named (value and bound) in a log line,
throttled to one per kind and second with a count of the ones left out, and in the next
``PlantStatus``. The node never dies of its input: every callback, the timer included, is
guarded, and a failure there is reported and resets the simulation.

- Excitation: held for ``input_timeout_s`` of simulation time after the last message, then
  decays exponentially to zero with ``stale_decay_time_constant_s``; zero before the first
  message. When the controller's plan of that message (``fes_common.topics.EXCITATION_PLAN``,
  fes_msgs/ExcitationPlan, same stamp) has arrived and the next message is late by more than
  one period, the plan is played forward as the stimulator bridge plays it
  (:class:`fes_model.plant.PlannedInput`, :mod:`fes_common.plan`): row ``floor(late / step)``
  at the simulation time it falls due, for at most ``plan_hold_max_s`` (read-only); each row is
  held like a message, so the hold and decay above follow the last row. NaN entries are
  treated as 0 (no stimulation), values outside [0, 1] (+-inf included) are clipped; both
  are reported.
- Stimulation (``input_mode: stimulation``): a command with a pulse width, current or frequency
  that is not finite, negative or beyond ``max_pulse_width_us``, ``max_current_ma`` or
  ``max_frequency_hz`` (read-only; no stimulator delivers more) is rejected as a whole: the
  previous command stays in force under the stale policy.
- Gait inputs: a window without samples, with NaN or inf, with ``preview_step_s <= 0`` or
  offsets that do not increase, or with a value beyond the physical bounds of
  :class:`fes_model.input_bounds.InputBounds` (read-only parameters of the same names:
  ``max_grf_n``, ``max_hip_acceleration_m_s2``, ``max_cop_offset_m``, ``max_trunk_angle_rad``,
  ``max_trunk_velocity_rad_s``, ``max_joint_angle_rad``) is rejected. A window stamped before
  the newest one is ignored (two publishers, one bad stamp) unless three in a row go back
  consistently: a new timeline (:meth:`fes_model.preview.GaitPreviewBuffer.offer`). The last
  sample is held for ``gait_timeout_s``; after that (and before the first message) the hip is
  fixed (no hip acceleration), no ground reaction force acts and the trunk keeps its last
  angle with zero velocity.
- ``input_timeout_s``, ``stale_decay_time_constant_s`` and ``gait_timeout_s`` can be set at run
  time and apply at once; the other parameters are read-only, ``use_sim_time`` included (the
  pacing ties the simulation to the clock it started with). With ``use_sim_time`` true the
  simulation follows /clock; while none arrives nothing advances or is published but the
  status, which says so (level ERROR) every 0.5 s.
- Ground reaction force: with ``grf_point: world`` (default) the measured force acts at the
  recorded centre of pressure as is (the paper's measured force distribution; its moment about
  the hip is the recorded one whatever the leg does, and it is what the controller's model
  predicts with). ``body_fixed`` takes that point as a point of the shank-foot in the
  reference posture of the same sample (desired hip and knee angles) and carries it with the
  shank into the current posture: the force then follows the foot, which makes stance unstable
  (inverted-pendulum feedback) as soon as the leg deviates from the reference.
- A simulation that blows up (a non-finite state, or a hip or knee angle or velocity beyond
  ``max_joint_angle_rad`` or ``max_joint_velocity_rad_s``) is reported and the plant is reset
  to the initial state (the ``initial_*`` parameters).

Each timer tick advances the plant by ``1 / publish_rate_hz`` of simulation time. With
``catch_up`` (default, real time) each tick advances exactly to the wall clock instead (a late
tick, on a loaded machine, by the whole lag up to ``max_catch_up_s``; a longer lag means the
whole machine stalled, every process of the loop with it, and is waited out: the simulated
person pauses too and its gait time runs that much behind the player's clock, up to
``MAX_GAIT_LAG_S`` (0.2 s, less than the controller's ``max_state_age_s``, so its leg states
are never too old for it), beyond which its gait inputs skip ahead with a warning), and a
command advances the simulation to its arrival before it takes effect, so the simulated person
keeps pace with the wall-clock gait player and controller and commands act when they arrive,
not at the next tick; set
``catch_up: false`` for exactly one period per tick (deterministic for the same sequence of
inputs per tick), or use lock-step mode.

Fixed sample instants (``fixed_sample_instants``, default true, real-time mode): the leg state
is a sampled sensor's. The first tick after the trial starts sets the instants, one period
apart on the simulation clock, and a tick that fires earlier in its period moves them back to
its own end (the timer's least lateness, so a tick on time never falls short of its instant);
a tick, or a command's catch-up to its arrival, that reaches an instant integrates to it,
publishes the state of that instant stamped with it, and integrates on to the wall clock. So
the stamps are exact multiples of the period apart whatever the timer's lateness (with
``false`` a tick publishes the physics step it reached: 9, 10 or 11 ms apart at 100 Hz; the
controller's 20 ms steps then came 19 or 21 ms apart in a third of the steps, and its warm
starts needed the solver's tail recovery twice as often: 2.3 % of solves against 1.0 % by the
median of four interleaved pairs of the loop benchmark).

Time alignment of the gait inputs (wall-clock mode): the simulation time is tied to the clock
of the gait messages' stamps at the trial start (the stamp of the first gait input), and every
physics step takes the gait inputs of its own instant from the preview windows received
(:class:`fes_model.preview.GaitPreviewBuffer`), not the newest message's first sample: the
ground reaction force then acts on the leg at the time it was recorded, whatever the transport
delay, the 10 ms message period or a stall of the player or of this node (up to the preview
length). Leg states are stamped with the instant they describe on that clock, so the controller
can take its reference for exactly that instant. Lock-step mode uses the newest message's first
sample, as its timing follows the commands, not a clock. Messages without a stamp (zero) or
with one more than 1 s from this node's clock are taken as stamped on arrival.

Hold until start (``hold_until_start``, default true): after start-up and after every reset
the leg is held still (published, not integrated, simulation time stopped) until the trial
starts: at the stamp of the first gait input (a player with a lead-in sends its first window
ahead of time, so the controller can prepare its first command while the leg is held), or with
the first non-zero command. The requested hip angle is re-applied relative to the trunk angle
of the first gait input as soon as it arrives (the reset itself may come before any trunk angle
is known).

Lock-step mode (``lock_step: true``): the plant advances by ``lock_step_period_s`` each time a
command (excitation or stimulation) arrives and then publishes, so a state-triggered controller
and the plant alternate deterministically and as fast as they can; until the first command the
timer republishes the initial state. With ``publish_clock`` the messages are stamped with the
simulation time, which is also published on ``/clock``.
"""

import math
import time

import numpy as np
from fes_msgs.msg import ExcitationPlan, GaitReference, LegState, MuscleExcitation, \
    PlantStatus, StimulationCommand
from fes_msgs.srv import ResetLeg
from fes_common import qos, topics
from fes_common.node_main import (run_node_main, spin_events_until_stopped,
                                  use_sim_time_change_refused)
from fes_common.throttle import ThrottledLog
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy._rclpy_pybind11 import RCLError
from rclpy.clock import Clock as RclpyClock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from fes_model.conventions import JOINT_NAMES
from fes_model.dynamics import carry_point_with_shank
from fes_model.gait import NW
from fes_model.input_bounds import BOUND_DESCRIPTIONS, InputBounds
from fes_model.plant import PlannedInput, Plant, RealTimePacer, StaleInputPolicy
from fes_model.preview import (gait_reference_window, GaitPreviewBuffer, NEW_TIMELINE,
                               OLDER_IGNORED, stamp_s, WINDOWS_FOR_NEW_TIMELINE)
from fes_model.profile import ProfileError, load_profile
from fes_model.recruitment import stimulation_to_excitation

INPUT_MODES = ('excitation', 'stimulation')
# Gait previews kept (2.5 s at 100 Hz): the plant's gait time may run behind the newest window
# by the stalls it waited out, at most MAX_GAIT_LAG_S (below the controller's default
# max_state_age_s, 0.25 s, so its leg states are never rejected as too old).
PREVIEW_HISTORY = 256
MAX_GAIT_LAG_S = 0.2
GRF_POINTS = ('world', 'body_fixed')
#: Largest joint velocity a reset may request, rad/s (the range of initial_*_velocity_rad_s).
MAX_RESET_VELOCITY_RAD_S = 20.0
#: Status period on the steady clock, s, and the time without /clock that is reported.
STATUS_PERIOD_S = 0.5
NO_CLOCK_REPORT_S = 1.0
#: At most one log line per kind of problem in this time, s (the rest counted in the next).
LOG_THROTTLE_S = 1.0
#: Parameters applied when set at run time (all others are read-only).
RUN_TIME_PARAMETERS = ('input_timeout_s', 'stale_decay_time_constant_s', 'gait_timeout_s')
#: Stimulation limits (read-only parameters): beyond them no stimulator delivers, so a
#: command asking for more is no delivered stimulation and is rejected.
STIMULATION_LIMITS = {
    'max_pulse_width_us': (1000.0, 'Largest pulse width accepted as delivered, us', 1.0, 1e4),
    'max_current_ma': (150.0, 'Largest current accepted as delivered, mA', 1.0, 1000.0),
    'max_frequency_hz': (1000.0, 'Largest stimulation frequency accepted as delivered, Hz',
                         1.0, 1e4),
}


def _float_descriptor(description, lo, hi, read_only=False):
    return ParameterDescriptor(
        description=description, read_only=read_only,
        floating_point_range=[FloatingPointRange(from_value=float(lo), to_value=float(hi))])


def _stamp_ns(stamp):
    """Return a builtin_interfaces/Time as integer ns (pairs a command with its plan)."""
    return int(stamp.sec) * 1000000000 + int(stamp.nanosec)


def _time_msg(time_s):
    """Return seconds as a builtin_interfaces/Time (nanoseconds rounded, at most 999999999)."""
    sec = int(math.floor(time_s))
    return Time(sec=sec, nanosec=min(int(round((time_s - sec) * 1e9)), 999999999))


def gait_sample_to_w(sample, trunk_velocity_rad_s=0.0):
    """Exogenous input vector w (order of ``W_NAMES``) from a fes_msgs/GaitSample.

    GaitSample carries no trunk velocity; pass it in (see :func:`gait_reference_to_w`).
    """
    return np.array([sample.trunk_angle_rad, trunk_velocity_rad_s,
                     sample.hip_acceleration_x_m_s2, sample.hip_acceleration_y_m_s2,
                     sample.grf_x_n, sample.grf_y_n, sample.cop_x_m, sample.cop_y_m],
                    dtype=float)


def gait_reference_to_w(msg):
    """Exogenous inputs w from ``sample[0]`` of a fes_msgs/GaitReference.

    The trunk velocity is the forward difference to ``sample[1]`` over ``preview_step_s``
    (0 when the message has a single sample).
    """
    trunk_vel = 0.0
    if len(msg.sample) >= 2 and msg.preview_step_s > 0.0:
        trunk_vel = (msg.sample[1].trunk_angle_rad - msg.sample[0].trunk_angle_rad) \
            / msg.preview_step_s
    return gait_sample_to_w(msg.sample[0], trunk_vel)


def stimulation_problem(msg, max_pulse_width_us, max_current_ma, max_frequency_hz):
    """Return why a fes_msgs/StimulationCommand cannot have been delivered, or None.

    Pulse widths, currents and the frequency must be finite, >= 0 and within the limits.
    """
    f = float(msg.frequency_hz)
    pw = np.asarray(msg.pulse_width_us, dtype=float)
    cur = np.asarray(msg.current_ma, dtype=float)
    if (0.0 <= f <= max_frequency_hz and ((pw >= 0.0) & (pw <= max_pulse_width_us)).all()
            and ((cur >= 0.0) & (cur <= max_current_ma)).all()):
        return None
    if not 0.0 <= f <= max_frequency_hz:
        return (f'stimulation with frequency_hz = {f:.6g}, outside [0, max_frequency_hz = '
                f'{max_frequency_hz:g}]')
    for name, values, bound, bound_name in (
            ('pulse_width_us', pw, max_pulse_width_us, 'max_pulse_width_us'),
            ('current_ma', cur, max_current_ma, 'max_current_ma')):
        bad = ~((values >= 0.0) & (values <= bound))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            return (f'stimulation with {name} = {values[i]:.6g} on channel '
                    f'{int(msg.channel[i]) if i < len(msg.channel) else i}, outside [0, '
                    f'{bound_name} = {bound:g}]')
    return None  # pragma: no cover - one of the checks above failed


class PlantNode(Node):
    """The simulated person as a ROS 2 node (see the module docstring)."""

    def __init__(self):
        """Declare parameters, load the subject profile and start the simulation timer."""
        super().__init__('plant')
        p = self.declare_parameter(
            'subject_profile', 'able_bodied', ParameterDescriptor(
                description='Subject profile name (config/subjects/<name>.yaml) or YAML path '
                            'of the simulated person', read_only=True)).value
        physics_rate = self.declare_parameter(
            'physics_rate_hz', 1000.0, _float_descriptor(
                'Physics (integration) step rate, Hz', 50.0, 100000.0, True)).value
        publish_rate = self.declare_parameter(
            'publish_rate_hz', 200.0, _float_descriptor(
                'Simulation tick and publishing rate of leg state and joint states, Hz',
                1.0, 2000.0, True)).value
        mode = self.declare_parameter(
            'input_mode', 'excitation', ParameterDescriptor(
                description="Drive input: 'excitation' (MuscleExcitation, dimensionless) or "
                            "'stimulation' (StimulationCommand, us and mA through the "
                            'recruitment curves)', read_only=True)).value
        timeout = self.declare_parameter(
            'input_timeout_s', 0.1, _float_descriptor(
                'Hold time of the last excitation before it decays, s', 0.0, 10.0)).value
        decay = self.declare_parameter(
            'stale_decay_time_constant_s', 0.05, _float_descriptor(
                'Time constant of the decay of a stale excitation to zero, s',
                0.001, 10.0)).value
        plan_hold_max = self.declare_parameter(
            'plan_hold_max_s', 0.2, _float_descriptor(
                'Excitation-input mode: longest time after an excitation during which the plan '
                'sent with it is played while the next one is late, s (0: hold the '
                'excitation only)', 0.0, 2.0, True)).value
        self._gait_timeout_s = self.declare_parameter(
            'gait_timeout_s', 0.5, _float_descriptor(
                'Hold time of the last gait input before the fixed-hip fallback, s',
                0.0, 60.0)).value
        fatigue = self.declare_parameter(
            'fatigue', False, ParameterDescriptor(
                description='Simulate muscle fatigue (Riener-form fitness), off by default',
                read_only=True)).value
        v_max = MAX_RESET_VELOCITY_RAD_S
        self._initial = [self.declare_parameter(name, 0.0, _float_descriptor(desc, lo, hi, True))
                         .value for name, desc, lo, hi in (
                             ('initial_hip_angle_rad', 'Initial hip angle (start and after a '
                              'blow-up; at run time use the reset service), rad', -1.5, 2.5),
                             ('initial_hip_velocity_rad_s', 'Initial hip velocity, rad/s',
                              -v_max, v_max),
                             ('initial_knee_angle_rad', 'Initial knee angle, rad', -0.3, 2.5),
                             ('initial_knee_velocity_rad_s', 'Initial knee velocity, rad/s',
                              -v_max, v_max))]
        defaults = InputBounds()
        self._bounds = InputBounds(**{
            name: self.declare_parameter(name, getattr(defaults, name), _float_descriptor(
                desc, lo, hi, True)).value
            for name, (desc, lo, hi) in BOUND_DESCRIPTIONS.items()})
        self._stim_limits = tuple(
            self.declare_parameter(name, default, _float_descriptor(desc, lo, hi, True)).value
            for name, (default, desc, lo, hi) in STIMULATION_LIMITS.items())
        self._publish_clock = self.declare_parameter(
            'publish_clock', False, ParameterDescriptor(
                description='Publish /clock with the simulation time (sim-time mode)',
                read_only=True)).value
        self._lock_step = self.declare_parameter(
            'lock_step', False, ParameterDescriptor(
                description='Lock-step mode: advance by lock_step_period_s on each received '
                            'command instead of on a timer (deterministic, as fast as the '
                            'controller answers)', read_only=True)).value
        self._lock_step_period_s = self.declare_parameter(
            'lock_step_period_s', 0.02, _float_descriptor(
                'Simulation time advanced per command in lock-step mode, s', 0.001, 1.0,
                True)).value
        self._grf_point = self.declare_parameter(
            'grf_point', 'world', ParameterDescriptor(
                description="Where the measured GRF acts: 'world' (the recorded centre of "
                            "pressure as is, as the paper and the controller's model do) or "
                            "'body_fixed' (that point carried with the shank-foot from the "
                            'reference posture into the current one)',
                read_only=True)).value
        self._hold_until_start = self.declare_parameter(
            'hold_until_start', True, ParameterDescriptor(
                description='After start-up and after every reset, hold the leg still (not '
                            'integrated, still published) until the trial starts: the first '
                            'gait input or the first non-zero command', read_only=True)).value
        self._catch_up = self.declare_parameter(
            'catch_up', True, ParameterDescriptor(
                description='Real-time mode: after late ticks advance by the lag (at most '
                            '0.1 s) so the simulation keeps pace with the wall clock',
                read_only=True)).value
        self._fixed_instants = self.declare_parameter(
            'fixed_sample_instants', True, ParameterDescriptor(
                description='Real-time mode: publish the leg state at fixed instants one '
                            'period apart (a sampled sensor: the state of the last such instant '
                            'a tick or a command reached, stamped with it), not at whatever '
                            'physics step a tick reached (stamps jittering by how late the timer '
                            'fired)', read_only=True)).value
        rtf = self.declare_parameter(
            'real_time_factor', 1.0, _float_descriptor(
                'Simulated seconds per wall second of the tick timer (and playback rate '
                'assumed for the gait previews)', 0.01, 100.0, True)).value
        max_catch_up = self.declare_parameter(
            'max_catch_up_s', 0.05, _float_descriptor(
                'Longest lag a late tick catches up, s; a longer one (the whole machine stalled) '
                'is waited out: the simulation pauses with the loop', 0.0, 5.0, True)).value
        if self._grf_point not in GRF_POINTS:
            raise ValueError(f'parameter grf_point = {self._grf_point!r} is invalid; use one '
                             'of: ' + ', '.join(GRF_POINTS))
        if mode not in INPUT_MODES:
            raise ValueError(f'parameter input_mode = {mode!r} is invalid; use one of: '
                             + ', '.join(INPUT_MODES))
        self.profile = load_profile(p)
        self.input_mode = mode
        self.plant = Plant(self.profile, physics_rate_hz=physics_rate, fatigue=fatigue)
        self._period_s = 1.0 / publish_rate
        self._policy = StaleInputPolicy(timeout, decay)
        self._input = PlannedInput(self._policy, plan_hold_max)
        self._plan_end_reported = False
        self._pacer = RealTimePacer(self._period_s, rtf, max_catch_up)
        self._preview = GaitPreviewBuffer(max_messages=PREVIEW_HISTORY, time_scale=rtf)
        self._gait_origin = None
        self._w = np.zeros(NW)
        self._w_time_s = None
        self._stale_warned = False
        self._gait_stale_warned = False
        self._held = False
        self._pending_reset = None
        self._start_at_s = None
        # Simulation time of the first fixed sample instant (fixed_sample_instants; None: not
        # set since the release, the next tick sets it) and of the newest one published.
        self._sample_origin_s = None
        self._sampled_s = None
        self._counts = dict.fromkeys(('gait', 'command', 'clip', 'blow_up'), 0)
        self._status_level = PlantStatus.LEVEL_OK
        self._status_message = ''
        self._log = ThrottledLog(self.get_logger(), LOG_THROTTLE_S)
        self._last_ros_ns = None
        self._publisher_names = None
        self._ros_still_s = 0.0
        self._waiting_for_clock = False
        self._reset_to(*self._initial)

        if mode == 'excitation':
            self.create_subscription(MuscleExcitation, topics.EXCITATION,
                                     lambda m: self._guarded(self._on_excitation, m),
                                     qos.COMMAND_QOS)
            self.create_subscription(ExcitationPlan, topics.EXCITATION_PLAN,
                                     lambda m: self._guarded(self._on_plan, m),
                                     qos.COMMAND_QOS)
        else:
            self.create_subscription(StimulationCommand, topics.STIMULATION_DELIVERED,
                                     lambda m: self._guarded(self._on_stimulation, m),
                                     qos.COMMAND_QOS)
        self._gait_sub = self.create_subscription(
            GaitReference, topics.GAIT_REFERENCE, lambda m: self._guarded(self._on_gait, m),
            qos.REFERENCE_QOS)
        self._leg_pub = self.create_publisher(LegState, topics.LEG_STATE, qos.STATE_QOS)
        self._joint_pub = self.create_publisher(JointState, topics.JOINT_STATES, qos.STATE_QOS)
        self._clock_pub = (self.create_publisher(Clock, topics.CLOCK, qos.STATE_QOS)
                           if self._publish_clock else None)
        self._status_pub = self.create_publisher(PlantStatus, topics.PLANT_STATUS,
                                                 qos.STATUS_QOS)
        self.create_service(ResetLeg, topics.PLANT_RESET_SERVICE, self._on_reset_guarded)
        self._received_command = False
        self.add_on_set_parameters_callback(self._on_params)
        # Every chunk size: a catch-up tick advances by any number of steps, and compiling a
        # chunk on first use would stall the loop right when it is already late.
        self.plant.warm_up()
        self._timer = self.create_timer(self._period_s / rtf, self._guarded_tick)
        # The status on the steady clock: it must come also when use_sim_time has no /clock.
        self._status_timer = self.create_timer(
            STATUS_PERIOD_S, self._publish_status, clock=RclpyClock(
                clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f'plant: subject {self.profile.name} ({self.profile.source}), physics '
            f'{physics_rate:g} Hz, publishing {publish_rate:g} Hz, input {mode}, fatigue '
            f'{"on" if fatigue else "off"}')

    # -- problems and status ------------------------------------------------------------------
    def _problem(self, kind, level, text, counter=None):
        """Report a problem: the next status carries it, a log line (throttled per kind).

        ``counter`` (default ``kind``): the status counter it adds to, if it is one.
        """
        counter = kind if counter is None else counter
        if counter in self._counts:
            self._counts[counter] += 1
        self._status_level = max(self._status_level, level)
        self._status_message = text
        self._log.log(kind, text, error=level >= PlantStatus.LEVEL_ERROR)

    def _on_params(self, params):
        refused = use_sim_time_change_refused(
            self, params, 'its pacing ties the simulation to the clock it started with')
        if refused is not None:
            return refused
        for param in params:
            if param.name == 'input_timeout_s':
                self._policy.timeout_s = float(param.value)
            elif param.name == 'stale_decay_time_constant_s':
                self._policy.decay_time_constant_s = float(param.value)
            elif param.name == 'gait_timeout_s':
                self._gait_timeout_s = float(param.value)
        return SetParametersResult(successful=True)

    def _publish_status(self):
        try:
            self._check_clock()
            msg = PlantStatus()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.level = self._status_level
            msg.message = self._status_message
            msg.simulating = not (self._held or self._waiting_for_clock)
            msg.simulation_time_s = float(self.plant.time_s)
            msg.gait_inputs_rejected = self._counts['gait']
            msg.commands_rejected = self._counts['command']
            msg.commands_clipped = self._counts['clip']
            msg.blow_up_resets = self._counts['blow_up']
            if self.context.ok():
                self._status_pub.publish(msg)
        except RCLError:
            if self.context.ok():
                raise
        self._status_level = PlantStatus.LEVEL_OK
        self._status_message = ''

    def _check_clock(self):
        """Report a ROS clock that does not advance while use_sim_time is on (no /clock)."""
        if not self.get_parameter('use_sim_time').value:
            return
        now_ns = self.get_clock().now().nanoseconds
        if now_ns == self._last_ros_ns:
            self._ros_still_s += STATUS_PERIOD_S
        else:
            self._ros_still_s = 0.0
        self._last_ros_ns = now_ns
        self._waiting_for_clock = self._ros_still_s >= NO_CLOCK_REPORT_S
        if self._waiting_for_clock:
            since = 'has arrived' if now_ns == 0 else 'has advanced the time'
            self._problem('clock', PlantStatus.LEVEL_ERROR,
                          f'use_sim_time is true and no /clock {since} for '
                          f'{self._ros_still_s:.1f} s: the simulation waits and publishes no '
                          'leg state; start the /clock source (a simulator, or this plant '
                          'with publish_clock and lock_step) or restart with '
                          'use_sim_time:=false')

    # -- inputs ------------------------------------------------------------------------------
    def _guarded(self, callback, msg):
        try:
            callback(msg)
        except Exception as exc:  # noqa: BLE001 - bad input must never stop the plant
            self._problem('input', PlantStatus.LEVEL_WARN,
                          f'input message ignored: {type(exc).__name__}: {exc}')

    def _on_excitation(self, msg):
        raw = np.asarray(msg.excitation, dtype=float)
        self._sync_before_command()
        n_bad = self._input.command(raw, _stamp_ns(msg.header.stamp), self.plant.time_s)
        if n_bad or not ((raw >= 0.0) & (raw <= 1.0)).all():
            self._problem('clip', PlantStatus.LEVEL_WARN,
                          f'excitation {np.array2string(raw, precision=4)} received: NaN '
                          'treated as 0 (no stimulation), values outside [0, 1] (+-inf '
                          'included) clipped')
        self._stale_warned = False
        self._after_command(raw)

    def _on_plan(self, msg):
        problem = self._input.offer_plan(_stamp_ns(msg.header.stamp), msg.step_s,
                                         msg.num_steps, msg.excitation)
        if problem is not None:
            self._problem('plan', PlantStatus.LEVEL_WARN, f'{problem}: plan ignored',
                          counter='command')

    def _on_stimulation(self, msg):
        problem = stimulation_problem(msg, *self._stim_limits)
        if problem is not None:
            self._problem('command', PlantStatus.LEVEL_WARN,
                          f'{problem}: rejected (no stimulator delivers it); the previous '
                          'command stays in force')
            return
        u, problems = stimulation_to_excitation(msg, self.profile)
        for problem in problems:
            self._problem('command', PlantStatus.LEVEL_WARN, problem)
        self._sync_before_command()
        self._policy.update(u, self.plant.time_s)
        self._stale_warned = False
        self._after_command(u)

    def _after_command(self, u):
        self._received_command = True
        if self._held and np.any(np.nan_to_num(np.asarray(u, dtype=float)) > 0.0):
            self._release()
        if self._lock_step:
            self._advance(self._lock_step_period_s)

    def _now_s(self):
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_gait(self, msg):
        try:
            offsets, w, ref = gait_reference_window(msg)
        except ValueError as exc:
            self._problem('gait_malformed', PlantStatus.LEVEL_WARN, f'{exc}: rejected',
                          counter='gait')
            return
        problem = self._bounds.gait_problem(w)
        if problem is not None:
            self._problem('gait', PlantStatus.LEVEL_WARN,
                          f'gait reference with {problem}: rejected (physical bounds, '
                          'read-only parameters)')
            return
        stamp = stamp_s(msg.header.stamp, self._now_s())
        latest = self._preview.latest_stamp_s
        publishers = None
        if latest is not None and stamp < latest:
            # Going back: a new timeline only with one publisher (graph query, only here).
            publishers = self._gait_publishers()
        outcome = self._preview.offer(stamp, offsets, w, ref, new_timeline=publishers is None)
        if outcome == OLDER_IGNORED:
            why = (f'{publishers}: run one gait source' if publishers is not None
                   else 'a bad stamp, or a second publisher')
            self._problem('gait_older', PlantStatus.LEVEL_WARN,
                          f'gait reference stamped {latest - stamp:.3f} s before the newest '
                          f'one: ignored ({why})', counter='gait')
            return
        if outcome == NEW_TIMELINE:
            # The stamps went back for good (a new playback, a clock step): the simulation
            # time of now is tied to the new timeline.
            self._start_at_s = None
            if self._gait_origin is not None:
                self._gait_origin = (stamp, self.plant.time_s)
            self._problem('timeline', PlantStatus.LEVEL_WARN,
                          f'gait reference stamps went back to {stamp:.3f} s for '
                          f'{WINDOWS_FOR_NEW_TIMELINE} windows in a row: following the new '
                          'timeline')
        self._w = w[0]
        self._w_time_s = self.plant.time_s
        self._gait_stale_warned = False
        if self._held:
            self._reanchor()
            if self._start_at_s is None:
                self._start_at_s = stamp
            if self._start_at_s <= self._now_s():
                self._release(self._start_at_s)

    def _gait_publishers(self):
        """Name the publishers of the gait reference when there is more than one, else None.

        The names are looked up at most once a second (a graph query).
        """
        if self._gait_sub.get_publisher_count() <= 1:
            return None
        now = time.monotonic()
        if self._publisher_names is None or now - self._publisher_names[0] > 1.0:
            infos = self.get_publishers_info_by_topic(topics.GAIT_REFERENCE)
            names = ', '.join(sorted(i.node_namespace.rstrip('/') + '/' + i.node_name
                                     for i in infos))
            self._publisher_names = (now, f'{len(infos)} publishers of '
                                          f'{topics.GAIT_REFERENCE} ({names})')
        return self._publisher_names[1]

    def _reanchor(self):
        """Re-apply the requested joint angles of the pending reset with the known trunk."""
        if self._pending_reset is not None:
            x = self.plant.model.state_from_joint_angles(*self._pending_reset, self._current_w())
            self.plant.reset(x_mech=x, time_s=self.plant.time_s)

    def _release(self, wall_s=None):
        """End the hold; the simulation time of this moment is tied to ``wall_s``.

        ``wall_s`` is the stamp of the gait input that starts the trial (default now).
        """
        self._held = False
        self._start_at_s = None
        wall_s = self._now_s() if wall_s is None else wall_s
        self._pacer.restart(wall_s, self.plant.time_s)
        self._gait_origin = (wall_s, self.plant.time_s)
        self._sample_origin_s = None
        self._reanchor()
        self._pending_reset = None
        self.get_logger().info(f'trial start at t = {self.plant.time_s:.3f} s: simulating')

    def _gait_times(self, sim_times_s):
        """Clock times (of the gait stamps) of simulation times; the newest stamp if untied."""
        sim_times_s = np.atleast_1d(np.asarray(sim_times_s, dtype=float))
        origin = None if self._lock_step else self._gait_origin
        if origin is None:
            return np.full(sim_times_s.shape, self._preview.latest_stamp_s)
        return origin[0] + (sim_times_s - origin[1]) / self._pacer.real_time_factor

    def _w_at(self, sim_times_s):
        """Gait inputs (m, 8) at simulation times (preview, stale policy, GRF point)."""
        sim_times_s = np.atleast_1d(np.asarray(sim_times_s, dtype=float))
        t = self.plant.time_s
        if self._w_time_s is not None and t - self._w_time_s <= self._gait_timeout_s:
            w, ref = self._preview.sample(self._gait_times(sim_times_s))
            if self._grf_point == 'body_fixed':
                loaded = (w[:, 4] != 0.0) | (w[:, 5] != 0.0)
                x_now = self.plant.x_mech
                for i in np.flatnonzero(loaded):
                    x_ref = np.array([ref[i, 0] - w[i, 0], 0.0, ref[i, 1], 0.0])
                    w[i, 6:8] = carry_point_with_shank(self.profile, w[i, 6:8], x_ref, x_now)
            return w
        if self._w_time_s is not None and not self._gait_stale_warned:
            self.get_logger().warning(
                f'no gait input for {self._gait_timeout_s:g} s: hip fixed, no ground reaction '
                'force, trunk angle held')
            self._gait_stale_warned = True
        fallback = np.zeros((sim_times_s.size, NW))
        fallback[:, 0] = self._w[0]
        return fallback

    def _current_w(self):
        return self._w_at(self.plant.time_s)[0]

    # -- simulation --------------------------------------------------------------------------
    def _reset_to(self, hip, hip_vel, knee, knee_vel):
        w = self._current_w()
        x = self.plant.model.state_from_joint_angles(hip, hip_vel, knee, knee_vel, w)
        self.plant.reset(x_mech=x, time_s=self.plant.time_s)
        self._input.clear()
        self._held = self._hold_until_start
        self._sample_origin_s = None
        self._pending_reset = (hip, hip_vel, knee, knee_vel) if self._held else None
        self._start_at_s = None
        self._pacer.restart()

    def _on_reset_guarded(self, request, response):
        try:
            return self._on_reset(request, response)
        except Exception as exc:  # noqa: BLE001 - a request must never stop the plant
            response.success = False
            response.message = f'reset failed: {type(exc).__name__}: {exc}'
            self._problem('reset', PlantStatus.LEVEL_ERROR, response.message)
            return response

    def _on_reset(self, request, response):
        values = (request.hip_angle_rad, request.hip_velocity_rad_s, request.knee_angle_rad,
                  request.knee_velocity_rad_s)
        v_max = MAX_RESET_VELOCITY_RAD_S
        for name, value, lo, hi, unit in (
                ('hip_angle_rad', values[0], -1.5, 2.5, 'rad'),
                ('hip_velocity_rad_s', values[1], -v_max, v_max, 'rad/s'),
                ('knee_angle_rad', values[2], -0.3, 2.5, 'rad'),
                ('knee_velocity_rad_s', values[3], -v_max, v_max, 'rad/s')):
            if not lo <= value <= hi:
                response.success = False
                response.message = (f'reset rejected: {name} = {value:.6g} {unit} is outside '
                                    f'[{lo:g}, {hi:g}] {unit}')
                self._problem('reset', PlantStatus.LEVEL_WARN, response.message)
                return response
        self._reset_to(*values)
        response.success = True
        response.message = (f'plant reset at t = {self.plant.time_s:.3f} s to hip '
                            f'{values[0]:.3f} rad, knee {values[2]:.3f} rad')
        self.get_logger().info(response.message)
        return response

    def _guarded_tick(self):
        try:
            self._tick()
        except RCLError:
            if self.context.ok():
                raise
        except Exception as exc:  # noqa: BLE001 - nothing may stop the simulation's timer
            self._problem('tick', PlantStatus.LEVEL_ERROR,
                          f'simulation tick failed ({type(exc).__name__}: {exc}); resetting '
                          'the plant to its initial state', counter='blow_up')
            self._reset_to(*self._initial)

    def _tick(self):
        if self._lock_step:
            # Lock-step: the timer only announces the initial state until the first command.
            if not self._received_command:
                self._publish(self._current_w())
            return
        duration = self._period_s
        # One reading of the clock for the release and the stamp of a held state: read twice,
        # a state published still held could be stamped after the trial's start.
        now_s = self._now_s()
        if self._held and self._start_at_s is not None and self._start_at_s <= now_s:
            self._release(self._start_at_s)  # the first gait input came ahead of its time
        if self._held:
            pass
        elif self._catch_up:
            duration = self._lag_to_now()
        self._advance(duration, now_s)

    def _lag_to_now(self):
        """Return the simulation time to advance to reach the wall clock now (real time).

        A lag beyond ``max_catch_up_s`` is dropped (logged) down to one period.
        """
        now, sim = self._now_s(), self.plant.time_s
        lag = self._pacer.lag_s(now, sim)
        if lag > self._pacer.max_catch_up_s:
            # The machine stalled (a virtual machine's vCPU paused, every process of the loop
            # with it): the simulated person waits too, as the gait player's previews and the
            # stamps let it. Its gait time then runs behind the wall clock by what was dropped.
            self._pacer.drop_lag(now, sim)
            lag = 0.0
            behind = now - float(self._gait_times(sim)[0])
            if behind > MAX_GAIT_LAG_S:
                self._gait_origin = (now, sim)
                self.get_logger().warning(
                    f'plant fell {behind:.3f} s behind the gait player (machine overloaded): '
                    'its gait inputs skip ahead', throttle_duration_sec=1.0)
        return max(lag, 0.0)

    def _sync_before_command(self):
        """Advance to now with the previous command, so a new one acts from its arrival.

        Without this a command would wait for the next tick (up to one period late).
        """
        if self._held or self._lock_step or not self._catch_up or self._pacer.origin is None:
            return
        duration = self._lag_to_now()
        if duration > 0.0:
            self._simulate_sampled(duration, publish_end=False)

    def _advance(self, duration_s, now_s=None):
        """Advance (or, held, publish the held state, stamped ``now_s`` if given)."""
        if self._held:
            self._publish(self._current_w(), now_s)
            return
        self._simulate_sampled(duration_s, publish_end=True)

    def _sampling(self):
        """Whether leg states go out at fixed sample instants (see fixed_sample_instants)."""
        return (self._fixed_instants and self._catch_up and not self._lock_step
                and not self._publish_clock)

    def _simulate_sampled(self, duration_s, publish_end):
        """Advance ``duration_s``; publish the state of the newest sample instant it reaches.

        Without fixed sample instants (or before the first tick after a release has set them)
        a tick publishes the state it ends at (``publish_end``) and a command's catch-up
        publishes nothing. With them the state of the last instant ``origin + m period`` in
        ``(t, t + duration_s]`` is published, stamped with that instant: the simulation is
        integrated to it, published, and integrated on to the end, so commands still act
        from their arrival. A tick that reaches no new instant (a command's catch-up already
        published it) publishes nothing.
        """
        if not self._sampling() or self._sample_origin_s is None:
            self._simulate(duration_s)
            if publish_end:
                if self._sampling() and not self._held:
                    self._sample_origin_s = self._sampled_s = self.plant.time_s
                self._publish(self._current_w())
            return
        dt_s = self.plant.dt_s
        t_s = self.plant.time_s
        end_s = t_s + duration_s
        m = math.floor((end_s - self._sample_origin_s) / self._period_s + 1e-6)
        sample_s = self._sample_origin_s + m * self._period_s
        done_s = max(t_s, self._sampled_s) + 0.5 * dt_s
        if sample_s <= done_s:
            # No new instant reached. A tick short of the next one by less than half a period
            # fired earlier than the tick that set the instants (that one was late): the
            # instants move back to this tick's end, or every tick on time would fall short.
            next_s = sample_s + self._period_s
            shift_s = round((next_s - end_s) / dt_s) * dt_s
            if not publish_end or shift_s >= 0.5 * self._period_s or next_s - shift_s <= done_s:
                self._simulate(duration_s)
                return
            self._sample_origin_s -= shift_s
            sample_s = next_s - shift_s
        self._simulate(sample_s - t_s)
        if self._held or self._sample_origin_s is None:
            return  # the simulation was reset on the way (a blow-up): it publishes itself
        self._sampled_s = sample_s
        self._publish(self._current_w())
        rest_s = end_s - self.plant.time_s
        if rest_s > 0.0:
            self._simulate(rest_s)

    def _simulate(self, duration_s):
        t = self.plant.time_s
        if self._policy.is_stale(t) and self._policy.age_s(t) < math.inf \
                and not self._stale_warned:
            self.get_logger().warning(
                f'excitation stale for more than {self._policy.timeout_s:g} s; decaying to zero')
            self._stale_warned = True
        try:
            self._step_with_plan(t, duration_s)
        except FloatingPointError as exc:
            self._problem('blow_up', PlantStatus.LEVEL_ERROR,
                          f'{exc}; resetting the plant to its initial state')
            self._reset_to(*self._initial)
            return
        problem = self._bounds.state_problem(*self.plant.joint_state())
        if problem is not None:
            self._problem('blow_up', PlantStatus.LEVEL_ERROR,
                          f'plant state implausible at t = {self.plant.time_s:.4f} s ({problem}):'
                          ' the inputs drove the model out of its valid range; resetting the '
                          'plant to its initial state')
            self._reset_to(*self._initial)

    def _step_with_plan(self, t_s, duration_s):
        """Advance ``duration_s`` from ``t_s``; rows of a plan take effect when they fall due."""
        for excitation, piece_s in self._input.pieces(t_s, duration_s):
            self.plant.step(excitation, self._w_at, piece_s)
        ended = self._input.hold.ended
        if ended and not self._plan_end_reported:
            self._problem('plan', PlantStatus.LEVEL_WARN, self._input.hold.reason)
        self._plan_end_reported = ended

    def _publish(self, w, held_stamp_s=None):
        if not self.context.ok():
            return  # shutting down (SIGINT): nothing to publish to
        out = self.plant.outputs(w)
        if self._clock_pub is not None:
            clock = Clock()
            sec = int(math.floor(out['time_s']))
            clock.clock.sec = sec
            clock.clock.nanosec = int(round((out['time_s'] - sec) * 1e9)) % 1000000000
            self._clock_pub.publish(clock)
        if self._clock_pub is not None:
            stamp = clock.clock
        elif not self._held and not self._lock_step and self._gait_origin is not None:
            # The instant the state describes, on the clock of the gait stamps.
            stamp = _time_msg(float(self._gait_times(out['time_s'])[0]))
        elif held_stamp_s is not None:
            stamp = _time_msg(held_stamp_s)
        else:
            stamp = self.get_clock().now().to_msg()
        msg = LegState()
        msg.header.stamp = stamp
        msg.header.frame_id = 'hip'
        msg.hip_angle_rad = float(out['hip_angle_rad'])
        msg.hip_velocity_rad_s = float(out['hip_velocity_rad_s'])
        msg.knee_angle_rad = float(out['knee_angle_rad'])
        msg.knee_velocity_rad_s = float(out['knee_velocity_rad_s'])
        msg.thigh_angle_rad = float(out['thigh_angle_rad'])
        msg.trunk_angle_rad = float(out['trunk_angle_rad'])
        msg.activation = [float(v) for v in out['activation']]
        msg.muscle_torque_nm = [float(v) for v in out['muscle_torque_nm']]
        msg.fitness = [float(v) for v in out['fitness']]
        msg.hip_active_torque_nm, msg.knee_active_torque_nm = (
            float(v) for v in out['tau_active_nm'])
        msg.hip_passive_torque_nm, msg.knee_passive_torque_nm = (
            float(v) for v in out['tau_passive_nm'])
        msg.hip_net_torque_nm, msg.knee_net_torque_nm = (float(v) for v in out['tau_net_nm'])
        msg.grf_applied = bool(w[4] != 0.0 or w[5] != 0.0)
        msg.grf_x_n, msg.grf_y_n = float(w[4]), float(w[5])
        msg.grf_point_x_m, msg.grf_point_y_m = float(w[6]), float(w[7])
        self._leg_pub.publish(msg)
        joints = JointState()
        joints.header.stamp = stamp
        joints.name = list(JOINT_NAMES)
        joints.position = [msg.hip_angle_rad, msg.knee_angle_rad]
        joints.velocity = [msg.hip_velocity_rad_s, msg.knee_velocity_rad_s]
        joints.effort = [msg.hip_net_torque_nm, msg.knee_net_torque_nm]
        self._joint_pub.publish(joints)


def main(args=None):
    """Run the plant node until a stop signal (exit 0); exit 2 on a bad profile or parameter."""
    return run_node_main('plant', PlantNode, args, freeze_gc=True,
                         run=spin_events_until_stopped,
                         errors=(((ProfileError, ValueError, ParameterException), 2),))


if __name__ == '__main__':
    raise SystemExit(main())

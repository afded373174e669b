"""ROS 2 lifecycle node ``stimulator_bridge``: excitations in, safe stimulation out.

A thin shell around :class:`fes_stimulator_bridge.core.BridgeCore`:

- configure checks the parameter files and opens the transport (failure -> FAILURE with the
  reason in the log and the status; the limits in force are logged and published in the
  status), activate enables output, deactivate / cleanup / shutdown send stop;
- subscribes to ``topics.EXCITATION`` and accepts it from one node only, the read-only
  ``command_source_node``: another publisher on the topic, or a single publisher of another
  node, stops the output and latches a fault naming them;
- publishes the delivered ``StimulationCommand`` at every stimulation update (and the zero after
  every stop), ``StimulatorStatus`` (latched) and every frame on the wire as
  ``StimulatorFrame``;
- emergency stop on ``topics.EMERGENCY_STOP`` (std_msgs/Bool, True) and the
  ``topics.EMERGENCY_STOP_SERVICE`` service: latched in the node until the
  ``topics.RESET_SERVICE`` service clears it, whatever lifecycle transitions happen between;
  reset sends stop and clears latches (and reconnects a faulted transport);
- its timers run on the steady clock: ``use_sim_time`` cannot stall its safety timing (and
  changing it at run time is refused);
- with ``autostart`` (default true) it configures and activates itself at start;
- SIGINT, SIGTERM, SIGHUP and SIGQUIT, any number of them: stop is sent and the transport closed
  before exit (exit status 0).
"""

import collections
import dataclasses
import sys
import time

from fes_model.profile import load_profile
from fes_msgs.msg import ExcitationPlan, MuscleExcitation, StimulationCommand, StimulatorFrame, \
    StimulatorStatus
from fes_common import qos, topics
from fes_common.node_main import run_node_main, spin_events_until_stopped
from fes_common.realtime import BRIDGE_ABOVE_LOOP
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.lifecycle import Node, State, TransitionCallbackReturn
from rclpy.parameter import Parameter
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from fes_stimulator_bridge import (core, param_files, safety, sciencemode1, transport,
                                   transport_sm1)

NODE_NAME = 'stimulator_bridge'

#: How often the publishers of the command topics are checked (graph query, on the tick), s.
SOURCE_CHECK_PERIOD_S = 0.05
#: A command is taken without a graph query while the last check that found only the source is
#: at most this old and the topics' publisher counts are what it saw, s.
SOURCE_VERIFIED_MAX_AGE_S = 2.0 * SOURCE_CHECK_PERIOD_S

_KINDS = {Parameter.Type.BOOL: 'bool', Parameter.Type.INTEGER: 'integer',
          Parameter.Type.DOUBLE: 'double', Parameter.Type.STRING: 'string',
          Parameter.Type.BOOL_ARRAY: 'bool_array', Parameter.Type.INTEGER_ARRAY: 'integer_array',
          Parameter.Type.DOUBLE_ARRAY: 'double_array',
          Parameter.Type.STRING_ARRAY: 'string_array', Parameter.Type.BYTE_ARRAY: 'byte_array'}


def _stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def host_deadman_s(deadman_timeout_s: float) -> float:
    """Return the transport's host dead-man time-out for the bridge's dead-man, s.

    It must not fire before the bridge's own dead-man has zeroed the output (its tick runs every
    few ms), and it must stop a stalled bridge soon after: twice the dead-man, at least 0.1 s
    beyond it.
    """
    return max(2.0 * deadman_timeout_s, deadman_timeout_s + 0.1)


def _descriptor(description, read_only=False, lo=None, hi=None):
    d = ParameterDescriptor(description=description, read_only=read_only)
    if lo is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi),
                                                     step=0.0)]
    return d


class StimulatorBridgeNode(Node):
    """Lifecycle node of the stimulator bridge (see the module docstring)."""

    def __init__(self, argv=None, **kwargs):
        # Problems found while declaring (a value of the wrong type): configure refuses.
        self._declare_problems = []
        super().__init__(NODE_NAME, **kwargs)
        # argv: the command line whose --params-file files are checked at configure (None:
        # this process's command line).
        self._argv = sys.argv if argv is None else list(argv)
        ro = True
        self.declare_parameter('subject_profile', 'able_bodied', _descriptor(
            'Subject profile whose recruitment calibration maps excitation to pulses '
            '(config/subjects/<name>.yaml)', ro))
        self.declare_parameter('transport', 'mock', _descriptor(
            "Stimulator transport: 'mock' (in-process RehaStim2 model), 'serial' "
            "(ScienceMode2 over serial_port), 'serial_sciencemode1' (RehaStim, ScienceMode1 "
            "over serial_port; no device watchdog) or 'mock_sciencemode1' (in-process "
            'RehaStim model)', ro))
        self.declare_parameter('serial_port', '', _descriptor(
            'Serial device of the RehaStim2 (e.g. /dev/ttyUSB0) or the emulator pty path', ro))
        self.declare_parameter('autostart', True, _descriptor(
            'Configure and activate at start (no lifecycle manager needed)'))
        self.declare_parameter('channel_numbers', [1, 2, 3, 4], _descriptor(
            '1-based stimulator channel of bridge channels 0-3 (distinct, 1-8)', ro))
        self.declare_parameter('channel_muscles', [0, 1, 2, 3], _descriptor(
            'MuscleExcitation index (0 hip flexor, 1 hip extensor, 2 knee flexor, 3 knee '
            'extensor) driven by each bridge channel', ro))
        self.declare_parameter('max_pulse_width_us', [500.0] * 4, _descriptor(
            'Per-channel maximum pulse width, us (0-500); commands beyond it are rejected', ro))
        self.declare_parameter('max_current_ma', [100.0] * 4, _descriptor(
            'Per-channel maximum current, mA (0-130); commands beyond it are rejected', ro))
        self.declare_parameter('max_pulse_width_rate_us_per_s', [5000.0] * 4, _descriptor(
            'Per-channel maximum increase of pulse width, us/s (decreases act at once)', ro))
        self.declare_parameter('max_current_rate_ma_per_s', [2000.0] * 4, _descriptor(
            'Per-channel maximum increase of current, mA/s (decreases act at once)', ro))
        self.declare_parameter('rate_limit_period_s', 0.02, _descriptor(
            'Longest time one delivered update is credited by the rate limits, s: an update '
            'raises a channel by at most rate x min(time since the previous update, this), an '
            'onset by rate x this (default one 20 ms control period)', ro, 0.001, 1.0))
        self.declare_parameter('max_charge_per_pulse_uc', [50.0] * 4, _descriptor(
            'Per-channel maximum charge of one pulse phase (pulse width x current), uC; checked '
            'at configure for full excitation and on every update', ro))
        self.declare_parameter('max_charge_per_s_uc', [2500.0] * 4, _descriptor(
            'Per-channel maximum charge per second (charge per pulse x pulses per group x '
            'frequency), uC/s; checked at configure for full excitation and on every update',
            ro))
        self.declare_parameter('command_source_node', 'controller', _descriptor(
            'The only node whose excitations are accepted (name, or /namespace/name); another '
            'publisher on the excitation topic stops the output and latches a fault', ro))
        self.declare_parameter('plan_hold_max_s', 0.2, _descriptor(
            'Longest time after the last excitation during which the plan sent with it '
            f'({topics.EXCITATION_PLAN}) is played forward when the next one is late by more '
            'than one period, s (0: never); every limit still applies, then the dead-man stops',
            ro, 0.0, 1.0))
        self.declare_parameter('deadman_timeout_s', 0.04, _descriptor(
            'Output goes to zero when no valid excitation arrived for this long, s (default '
            'two 20 ms control periods)', ro, 0.001, 1.0))
        self.declare_parameter('frequency_hz', 0.0, _descriptor(
            'Stimulation frequency, Hz (1-50); 0 = the calibration frequency of the subject',
            ro, 0.0, 50.0))
        self.declare_parameter('pulse_modes', ['single'] * 4, _descriptor(
            'Pulse mode per channel: single, doublet or triplet', ro))
        self.declare_parameter('inter_pulse_interval_s', 0.008, _descriptor(
            'Inter-pulse interval of doublets/triplets, s (>= 8 ms on RehaStim2)',
            ro, 0.008, 0.129))
        self.declare_parameter('ack_timeout_s', 0.1, _descriptor(
            'Time-out of each device acknowledgement, s (device maximum response 0.1 s)',
            ro, 0.005, 1.0))
        self.declare_parameter('init_timeout_s', 2.0, _descriptor(
            'How long configure waits for the device Init, s', ro, 0.1, 10.0))
        self.declare_parameter('status_period_s', 0.1, _descriptor(
            'Period of status publication, s', ro, 0.01, 10.0))
        self.core = None
        self._frames = collections.deque()
        # Emergency stop latched in the node (survives cleanup/configure; only reset clears it).
        self._estop_reason = ''
        self._last_source_check_s = 0.0
        # Endpoint ids of the command source's publishers, once identified by node name.
        self._source_gids = set()
        # Publisher counts (excitations, plans) of the last graph check that found only the
        # source, and when it ran (time.monotonic, s): the hot path's cheap check.
        self._source_verified_counts = None
        self._source_verified_s = 0.0
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.pub_delivered = self.create_publisher(StimulationCommand,
                                                   topics.STIMULATION_DELIVERED,
                                                   qos.COMMAND_QOS)
        # Only when the limits changed a command: the controller's record of what it became
        # (no message, and no work in the controller, on the loop's steady path).
        self.pub_limited = self.create_publisher(StimulationCommand,
                                                 topics.STIMULATION_LIMITED, qos.COMMAND_QOS)
        # One message refilled per command (publish serialises it at once); its configuration
        # fields are set again when the configuration changes (configure).
        self._delivered_msg = StimulationCommand()
        self._delivered_config = None
        self.pub_status = self.create_publisher(StimulatorStatus, topics.STIMULATOR_STATUS,
                                                qos.STATUS_QOS)
        self.pub_frames = self.create_publisher(StimulatorFrame, topics.STIMULATOR_FRAMES,
                                                qos.LOG_QOS)
        self._command_subs = (
            self.create_subscription(MuscleExcitation, topics.EXCITATION, self._on_excitation,
                                     qos.COMMAND_QOS),
            self.create_subscription(ExcitationPlan, topics.EXCITATION_PLAN, self._on_plan,
                                     qos.COMMAND_QOS))
        self.create_subscription(Bool, topics.EMERGENCY_STOP, self._on_estop_topic,
                                 qos.COMMAND_QOS)
        self.create_service(Trigger, topics.EMERGENCY_STOP_SERVICE, self._on_estop_service)
        self.create_service(Trigger, topics.RESET_SERVICE, self._on_reset)
        p = self.get_parameter
        # Safety timing on the steady clock: use_sim_time (settable) must not stall it.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._tick_timer = self.create_timer(
            min(0.005, p('deadman_timeout_s').value / 4.0), self._on_tick, clock=steady)
        self._status_timer = self.create_timer(p('status_period_s').value, self._publish_status,
                                               clock=steady)
        self._fail_reason = ''
        self._publish_status(force=True)
        if p('autostart').value:
            result = self.trigger_configure()
            if result == TransitionCallbackReturn.SUCCESS:
                self.trigger_activate()
                self.get_logger().info('autostart: configured and activated')
            else:
                self.get_logger().error(f'autostart: configure failed: {self._fail_reason}')

    # -- parameters -----------------------------------------------------------------------------
    def declare_parameter(self, name, value=None, descriptor=None, ignore_override=False):
        """Declare as rclpy does; a given value of the wrong type is noted, not fatal.

        The default stays in force and :meth:`on_configure` refuses with the parameter's name
        (rclpy would raise out of the constructor with a traceback).
        """
        try:
            return super().declare_parameter(name, value, descriptor, ignore_override)
        except InvalidParameterTypeException as exc:
            self._declare_problems.append(
                f'parameter {name!r}: {exc.args[0] if exc.args else exc} '
                f'({param_files.TYPE_HINT})')
            return super().declare_parameter(name, value, descriptor, ignore_override=True)

    def _on_set_parameters(self, params):
        # The read-only ones are refused by rclpy; use_sim_time is not read-only in rclpy, but
        # the bridge's time source is fixed at start (its safety timing is on the steady clock).
        for param in params:
            if param.name == 'use_sim_time' and param.value != self.get_parameter(
                    'use_sim_time').value:
                return SetParametersResult(
                    successful=False,
                    reason='use_sim_time cannot change while the stimulator bridge runs (its '
                           'safety timing uses the steady clock); restart the node with '
                           '-p use_sim_time:=true to stamp messages with simulated time')
        return SetParametersResult(successful=True)

    def _parameter_problems(self):
        declared = {name: _KINDS[param.type_] for name, param in self._parameters.items()
                    if param.type_ in _KINDS}
        return list(self._declare_problems) + param_files.problems(
            param_files.params_files(self._argv), self.get_fully_qualified_name(), declared)

    # -- building -------------------------------------------------------------------------------
    def _build_config(self) -> core.BridgeConfig:
        p = lambda name: self.get_parameter(name).value  # noqa: E731
        problems = self._parameter_problems()
        if problems:
            raise core.ConfigurationError('; '.join(problems))
        profile = load_profile(p('subject_profile'))
        muscles = [int(m) for m in p('channel_muscles')]
        if any(not 0 <= m < safety.NUM_CHANNELS for m in muscles):
            raise core.ConfigurationError(f'channel_muscles {muscles} must be 0-3')
        cals = tuple(profile.recruitment[m] for m in muscles)
        freq = float(p('frequency_hz'))
        if freq == 0.0:
            freqs = {float(c.frequency_hz) for c in cals}
            if len(freqs) != 1:
                raise core.ConfigurationError(
                    f'calibrations use different frequencies {sorted(freqs)}; one channel list '
                    f'has one frequency: set frequency_hz')
            freq = freqs.pop()
        modes = []
        for name in p('pulse_modes'):
            if name not in core.PULSE_MODES:
                raise core.ConfigurationError(f'pulse mode {name!r}; use single, doublet or '
                                              f'triplet')
            modes.append(core.PULSE_MODES[name])
        limits = safety.SafetyLimits(p('max_pulse_width_us'), p('max_current_ma'),
                                     p('max_pulse_width_rate_us_per_s'),
                                     p('max_current_rate_ma_per_s'), p('deadman_timeout_s'),
                                     p('rate_limit_period_s'), p('max_charge_per_pulse_uc'),
                                     p('max_charge_per_s_uc'))
        return core.BridgeConfig(limits, cals, tuple(int(c) for c in p('channel_numbers')),
                                 tuple(muscles), tuple(modes), freq,
                                 p('inter_pulse_interval_s'),
                                 plan_hold_max_s=p('plan_hold_max_s'))

    def _transport_factory(self):
        p = lambda name: self.get_parameter(name).value  # noqa: E731
        kind = p('transport')
        kwargs = dict(on_frame=self._on_frame, ack_timeout_s=p('ack_timeout_s'),
                      init_timeout_s=p('init_timeout_s'),
                      host_deadman_s=host_deadman_s(p('deadman_timeout_s')))
        if kind == 'mock':
            return transport.make_mock_transport(**kwargs)
        if kind == 'serial':
            return transport.make_serial_transport(p('serial_port'), **kwargs)
        if kind in ('serial_sciencemode1', 'mock_sciencemode1'):
            return self._sciencemode1_transport(kind, kwargs)
        raise transport.TransportError(f"transport {kind!r} unknown; use 'mock', 'serial', "
                                       f"'serial_sciencemode1' or 'mock_sciencemode1'")

    def _sciencemode1_transport(self, kind, kwargs):
        # The RehaStim has no watchdog: the transport's own dead-man (as for ScienceMode2)
        # stops it when updates cease while stimulating.
        p = lambda name: self.get_parameter(name).value  # noqa: E731
        too_high = [c for c in p('max_current_ma') if c > sciencemode1.MAX_CURRENT_MA]
        if too_high:
            raise transport.TransportError(
                f'max_current_ma {list(p("max_current_ma"))} exceeds the RehaStim maximum of '
                f'{sciencemode1.MAX_CURRENT_MA} mA; lower it')
        kwargs = dict(kwargs, pulse_modes=[core.PULSE_MODES[m] for m in p('pulse_modes')])
        if kind == 'mock_sciencemode1':
            return transport_sm1.make_mock_sciencemode1_transport(**kwargs)
        return transport_sm1.make_sciencemode1_transport(p('serial_port'), **kwargs)

    # -- lifecycle ------------------------------------------------------------------------------
    def on_configure(self, state: State) -> TransitionCallbackReturn:
        """Build the configuration and open the transport."""
        try:
            config = self._build_config()
            bridge = core.BridgeCore(config, self._transport_factory)
            bridge.configure()
        except (core.ConfigurationError, transport.TransportError, ValueError, OSError,
                TypeError, KeyError) as exc:
            self._fail_reason = f'{type(exc).__name__}: {exc}'
            self.get_logger().error(f'configure failed: {self._fail_reason}')
            self._publish_status(force=True)
            return TransitionCallbackReturn.FAILURE
        self.core = bridge
        self._fail_reason = ''
        if self._estop_reason:
            self.core.gate.latch_emergency_stop(self._estop_reason)
        cfg = self.core.config
        self.get_logger().info(
            f'configured: transport {self.core.transport_name}, {cfg.frequency_hz:.1f} Hz, '
            f'channels {list(cfg.channel_numbers)}, pulse modes {list(cfg.pulse_modes)}, '
            f'commands accepted from node {self._source_name()!r}; limits in force: '
            f'{cfg.limits.as_text()}; transport dead-man '
            f'{getattr(self.core.transport, "host_deadman_s", 0.0):g} s'
            + ('; EMERGENCY STOP LATCHED: call the reset service' if self._estop_reason else ''))
        self._publish_status(force=True)
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: State) -> TransitionCallbackReturn:
        """Enable output."""
        self.core.activate()
        self._publish_status(force=True)
        return super().on_activate(state)

    def on_deactivate(self, state: State) -> TransitionCallbackReturn:
        """Send stop and disable output."""
        self._publish_delivered(self.core.deactivate())
        self._publish_status(force=True)
        return super().on_deactivate(state)

    def on_cleanup(self, state: State) -> TransitionCallbackReturn:
        """Send stop and close the transport."""
        self.shutdown_output()
        self.core = None
        self._publish_status(force=True)
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: State) -> TransitionCallbackReturn:
        """Send stop and close the transport."""
        self.shutdown_output()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: State) -> TransitionCallbackReturn:
        """Send stop (best effort)."""
        self.shutdown_output()
        return TransitionCallbackReturn.SUCCESS

    def shutdown_output(self) -> None:
        """Send stop and close the transport (safe to call any time, also after rclpy ended)."""
        if self.core is not None:
            delivered = self.core.cleanup()
            if rclpy.ok():
                self._publish_delivered(delivered)
                self._drain_frames()

    # -- callbacks ------------------------------------------------------------------------------
    def _on_frame(self, direction, command, packet_number, data, monotonic_ns):
        self._frames.append((direction, command, packet_number, bytes(data), monotonic_ns))

    def _drain_frames(self):
        stamp = self.get_clock().now().to_msg()
        while self._frames:
            direction, command, pn, data, t_ns = self._frames.popleft()
            msg = StimulatorFrame()
            msg.header.stamp = stamp
            msg.monotonic_ns = t_ns
            msg.direction = direction
            msg.command = command
            msg.packet_number = pn
            msg.data = list(data)
            self.pub_frames.publish(msg)

    def _publish_delivered(self, delivered, source_stamp=None):
        # The stamp is that of the data the command derives from (the excitation's stamp, which
        # the controller sets to the leg state it solved on); stops and dead-man zeros carry now.
        if delivered is None or self.core is None:
            return
        cfg = self.core.config
        msg = self._delivered_msg
        if self._delivered_config is not cfg:
            # The configuration's fields once per configure, not on every command.
            msg.channel = [int(c) for c in cfg.channel_numbers]
            msg.muscle = [int(m) for m in cfg.channel_muscles]
            msg.pulse_mode = [int(m) for m in cfg.pulse_modes]
            msg.frequency_hz = float(cfg.frequency_hz)
            self._delivered_config = cfg
        if source_stamp is not None and (source_stamp.sec or source_stamp.nanosec):
            msg.header.stamp = source_stamp
        else:
            msg.header.stamp = self.get_clock().now().to_msg()
        msg.pulse_width_us = [float(v) for v in delivered.pulse_width_us]
        msg.current_ma = [float(v) for v in delivered.current_ma]
        msg.excitation = [float(v) for v in delivered.excitation]
        self.pub_delivered.publish(msg)

    def _publish_status(self, force=False):
        msg = StimulatorStatus()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.command_source_node = self._source_name()
        if self.core is None:
            msg.state = StimulatorStatus.STATE_UNCONFIGURED
            msg.transport = self.get_parameter('transport').value
            msg.emergency_stop_latched = bool(self._estop_reason)
            if self._fail_reason:
                msg.fault = StimulatorStatus.FAULT_TRANSPORT_ERROR
                msg.fault_reason = 'configure failed: ' + self._fail_reason
            elif self._estop_reason:
                msg.state = StimulatorStatus.STATE_EMERGENCY_STOP
                msg.fault_reason = self._estop_reason
        else:
            status = self.core.status()
            for field in dataclasses.fields(status):   # named as in StimulatorStatus
                setattr(msg, field.name, getattr(status, field.name))
        self.pub_status.publish(msg)

    # -- who may command -------------------------------------------------------------------------
    def _source_name(self):
        return self.get_parameter('command_source_node').value

    def _is_source(self, info):
        want = self._source_name()
        fqn = (info.node_namespace.rstrip('/') + '/' + info.node_name)
        return info.node_name == want if '/' not in want else fqn == '/' + want.strip('/')

    def _source_problem(self):
        """Return (fault reason or None, identified): who else commands the stimulator.

        Each command topic (excitations, plans) may have one publisher, of the configured node.
        ``identified`` is False while a publisher's node is not yet known (DDS announces node
        names after the endpoints); commands are then not taken.
        """
        problems, identified, counts = [], True, []
        for topic in (topics.EXCITATION, topics.EXCITATION_PLAN):
            infos = self.get_publishers_info_by_topic(topic)
            counts.append(len(infos))
            foreign, names = [], []
            for info in infos:
                gid = tuple(info.endpoint_gid)
                unknown = info.node_name.startswith('_NODE_NAME_UNKNOWN')
                names.append('(a node not identified yet)' if unknown else
                             info.node_namespace.rstrip('/') + '/' + info.node_name)
                if not unknown and self._is_source(info):
                    self._source_gids.add(gid)
                elif unknown and gid in self._source_gids:
                    # The source's own publisher while DDS re-announces its node (a node
                    # created or destroyed in the same process): the name is briefly unknown.
                    pass
                elif unknown:
                    identified = False
                else:
                    foreign.append(names[-1])
            if len(infos) > 1:
                problems.append(f'{len(infos)} publishers on {topic} ({", ".join(sorted(names))})')
            elif foreign:
                problems.append(f'{topic} published by node {foreign[0]}, not by the configured '
                                f'command_source_node {self._source_name()!r}')
        if problems:
            self._source_verified_counts = None
            return (f'{"; ".join(problems)}: only {self._source_name()!r} may command the '
                    f'stimulator; stop the others, then call the reset service', True)
        if identified:
            self._source_verified_counts = tuple(counts)
            self._source_verified_s = time.monotonic()
        else:
            self._source_verified_counts = None
        return None, identified

    def _command_refused(self):
        """Return why a command is not taken now (None: taken), cheaply on the hot path.

        The graph query of :meth:`_check_source` (two ``get_publishers_info_by_topic``, 0.3 ms
        each on a loaded 2-core machine, the larger part of the bridge's time per command)
        runs on the tick every :data:`SOURCE_CHECK_PERIOD_S`; a command runs it too unless
        the last check found only the source at most :data:`SOURCE_VERIFIED_MAX_AGE_S` ago
        and the command topics' publisher counts are still what that check saw. So a second
        publisher is found on the first command after DDS matched it, as before; a source
        replaced by another node in between two checks (same count) is found by the next
        check, within :data:`SOURCE_CHECK_PERIOD_S` (every limit applies meanwhile).
        """
        verified = self._source_verified_counts
        if (verified is not None
                and time.monotonic() - self._source_verified_s <= SOURCE_VERIFIED_MAX_AGE_S
                and tuple(sub.get_publisher_count() for sub in self._command_subs) == verified):
            return None
        return self._check_source()

    def _check_source(self):
        """Latch a fault (and stop) when another node publishes excitations.

        Returns
        -------
        str or None
            Why excitations are not taken now, or None when they are.
        """
        reason, identified = self._source_problem()
        if reason is None:
            return None if identified else (
                f'the node publishing on {topics.EXCITATION} is not identified yet (DDS '
                f'discovery); only {self._source_name()!r} may command')
        if self.core is None:
            return reason
        gate = self.core.gate
        if not gate.latched_fault:
            self._publish_delivered(self.core.latch_fault(safety.FAULT_COMMAND_SOURCE, reason))
            self._drain_frames()
            self.get_logger().error(reason)
            self._publish_status(force=True)
        elif gate.fault == safety.FAULT_COMMAND_SOURCE and gate.fault_reason != reason:
            gate.fault_reason = reason           # the publishers changed or got their names
            self.get_logger().error(reason)
            self._publish_status(force=True)
        return reason

    def _on_excitation(self, msg):
        if self.core is None:
            return
        refused = self._command_refused()
        if refused:
            self.core.commands_received += 1
            self.core.commands_rejected += 1
            self.get_logger().warning(f'excitation ignored: {refused}',
                                      throttle_duration_sec=1.0)
            return
        before = (self.core.gate.fault, self.core.gate.latched_fault)
        delivered, reason = self.core.handle_excitation(list(msg.excitation),
                                                        stamp_ns=_stamp_ns(msg.header.stamp))
        # What was delivered first (the plant and the loop wait for it), the wire log after.
        self._publish_delivered(delivered, msg.header.stamp)
        if delivered is not None and delivered.limited:
            self.pub_limited.publish(self._delivered_msg)
        self._drain_frames()
        if reason and (self.core.gate.fault, self.core.gate.latched_fault) != before:
            self.get_logger().warning(reason)
            self._publish_status(force=True)

    def _on_plan(self, msg):
        if self.core is None or self._command_refused():
            return
        refused = self.core.offer_plan(_stamp_ns(msg.header.stamp), msg.step_s, msg.num_steps,
                                       msg.excitation)
        if refused:
            self.get_logger().warning(f'plan ignored: {refused}', throttle_duration_sec=1.0)

    def _on_tick(self):
        if self.core is None:
            return
        now = time.monotonic()
        if now - self._last_source_check_s >= SOURCE_CHECK_PERIOD_S:
            self._last_source_check_s = now
            self._check_source()
        before = (self.core.gate.fault, self.core.gate.latched_fault)
        delivered = self.core.tick()
        if delivered is not None:
            self._publish_delivered(delivered)
        self._drain_frames()
        if (self.core.gate.fault, self.core.gate.latched_fault) != before:
            if self.core.gate.fault_reason:
                self.get_logger().warning(self.core.gate.fault_reason)
            self._publish_status(force=True)

    def _estop(self, why):
        self._estop_reason = f'{why}; call the reset service to clear it'
        if self.core is not None:
            self._publish_delivered(self.core.emergency_stop(why))
            self._drain_frames()
        self.get_logger().warning(f'emergency stop latched ({why})')
        self._publish_status(force=True)
        return True

    def _on_estop_topic(self, msg):
        if msg.data:
            self._estop('emergency stop topic')

    def _on_estop_service(self, request, response):
        response.success = self._estop('emergency stop service')
        response.message = ('emergency stop latched; call the reset service to clear it'
                            + ('' if self.core is not None else
                               ' (bridge not configured: it stays latched through configure)'))
        return response

    def _on_reset(self, request, response):
        if self.core is None:
            response.success = bool(self._estop_reason)
            response.message = ('emergency stop latch cleared; bridge not configured'
                                if self._estop_reason
                                else 'bridge not configured; configure it first')
            self._estop_reason = ''
            self._publish_status(force=True)
            return response
        reason, _ = self._source_problem()
        if reason is not None:
            self._publish_delivered(self.core.stop('reset refused'))
            self._drain_frames()
            response.success, response.message = False, 'reset refused: ' + reason
            self.get_logger().error(response.message)
            return response
        response.success, response.message = self.core.reset()
        if response.success:
            self._estop_reason = ''
        self._publish_delivered(self.core.output())     # zero: reset sent a stop
        self._drain_frames()
        self.get_logger().info(f'reset: {response.message}')
        self._publish_status(force=True)
        return response


def main(args=None):
    """Run the bridge until SIGINT, SIGTERM, SIGHUP or SIGQUIT; stop is sent before exit.

    The signals only record the request (:func:`fes_common.node_main.run_node_main`), so the
    stop, its acknowledgement and closing the port complete however many signals arrive, and the
    exit status is 0; an unexpected error exits 1 after the same stop. A signal while the bridge
    starts (autostart opens the device) lets the start finish, then the stop is sent.
    Asked for the loop's real-time priority (``FES_LOOP_RT_PRIORITY``), the bridge takes one
    above it (:data:`fes_common.realtime.BRIDGE_ABOVE_LOOP`): commands, stops and dead-man
    ticks do not wait for a CPU behind the controller's solve.
    """
    return run_node_main('stimulator_bridge', lambda: StimulatorBridgeNode(argv=args), args,
                         finish=_send_stop, errors=((Exception, 1),), interruptible_start=False,
                         run=spin_events_until_stopped, freeze_gc=True,
                         priority_above_loop=BRIDGE_ABOVE_LOOP)


def _send_stop(node, stop):
    node.shutdown_output()
    if stop.requested:
        print(f'stimulator_bridge: stopped on signal {stop.signal}; stimulation stop sent',
              file=sys.stderr, flush=True)


if __name__ == '__main__':
    sys.exit(main())

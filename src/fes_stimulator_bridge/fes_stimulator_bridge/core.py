"""Bridge core: excitation -> safe pulses -> transport, with status (pure; no rclpy).

One :class:`BridgeCore` holds the configuration, the :class:`~fes_stimulator_bridge.safety.
SafetyGate` and a transport. The ROS node is a thin shell around it; the benchmark and the tests
drive it directly.

Mapping: channel ``i`` (hardware channel ``channel_numbers[i]``) drives muscle
``channel_muscles[i]`` with the subject's recruitment calibration, through
``fes_model.recruitment.stimulation_from_excitation`` (the exact inverse of the plant's
recruitment curve; u = 0 gives 0 us). The delivered pulse width and current are integers (device
units), never above the request.
"""

from dataclasses import dataclass, field
import math
import threading
import time
from typing import Callable, List, Optional, Sequence, Tuple

from fes_model.recruitment import stimulation_from_excitation

from fes_stimulator_bridge import safety
from fes_stimulator_bridge import sciencemode2 as sm2
from fes_common.plan import PlanHold
from fes_stimulator_bridge.transport import Transport, TransportError, TransportFault

PULSE_MODES = {'single': sm2.PULSE_SINGLE, 'doublet': sm2.PULSE_DOUBLET,
               'triplet': sm2.PULSE_TRIPLET}

# Bridge states: the same numbers as fes_msgs/StimulatorStatus STATE_* (checked by a test).
STATE_UNCONFIGURED = 0
STATE_INACTIVE = 1
STATE_ACTIVE = 2
STATE_FAULT = 3
STATE_EMERGENCY_STOP = 4


class ConfigurationError(ValueError):
    """The bridge configuration is unusable (the message names the problem and the way out)."""


def default_stimulation_fn(u: float, calibration) -> Tuple[float, float]:
    """``fes_model.recruitment.stimulation_from_excitation``."""
    return stimulation_from_excitation(u, calibration)


@dataclass(frozen=True)
class BridgeConfig:
    """Everything the bridge needs, fixed at configuration.

    Attributes
    ----------
    limits : safety.SafetyLimits
        Per-channel limits and the dead-man time-out.
    calibrations : tuple
        One recruitment calibration per channel (passed to ``stimulation_fn``).
    channel_numbers : tuple of int
        1-based hardware channel of each of the 4 bridge channels (distinct, 1-8).
    channel_muscles : tuple of int
        MuscleExcitation index (0-3) driven by each channel.
    pulse_modes : tuple of int
        sciencemode2.PULSE_* per channel.
    frequency_hz : float
        Stimulation frequency (1 / main stimulation interval), Hz.
    inter_pulse_interval_s : float
        t2 for doublets and triplets, s.
    stimulation_fn : callable(u, calibration) -> (pulse_width_us, current_ma)
        The recruitment inverse.
    plan_hold_max_s : float
        Longest time after the last command during which its plan is played forward, s
        (0: never; see :mod:`fes_common.plan`).
    """

    limits: safety.SafetyLimits
    calibrations: tuple
    channel_numbers: Tuple[int, ...] = (1, 2, 3, 4)
    channel_muscles: Tuple[int, ...] = (0, 1, 2, 3)
    pulse_modes: Tuple[int, ...] = (0, 0, 0, 0)
    frequency_hz: float = 33.0
    inter_pulse_interval_s: float = 0.008
    stimulation_fn: Callable = field(default=default_stimulation_fn, compare=False)
    plan_hold_max_s: float = 0.0

    def __post_init__(self):
        n = safety.NUM_CHANNELS
        for name in ('calibrations', 'channel_numbers', 'channel_muscles', 'pulse_modes'):
            value = tuple(getattr(self, name))
            object.__setattr__(self, name, value)
            if len(value) != n:
                raise ConfigurationError(f'{name} needs {n} entries (one per channel), got '
                                         f'{len(value)}')
        if len(set(self.channel_numbers)) != n or not all(
                1 <= c <= sm2.NUM_DEVICE_CHANNELS for c in self.channel_numbers):
            raise ConfigurationError(f'channel_numbers {list(self.channel_numbers)} must be '
                                     f'{n} distinct channels within 1-8')
        if not all(0 <= m < n for m in self.channel_muscles):
            raise ConfigurationError(f'channel_muscles {list(self.channel_muscles)} must be '
                                     f'muscle indices 0-{n - 1}')
        if not all(m in sm2.PULSES_PER_GROUP for m in self.pulse_modes):
            raise ConfigurationError('pulse_modes must be single, doublet or triplet')
        if not (math.isfinite(self.frequency_hz) and 1.0 <= self.frequency_hz <= 50.0):
            raise ConfigurationError(f'frequency_hz {self.frequency_hz} outside the RehaStim2 '
                                     f'range 1-50 Hz')
        problem = sm2.timing_problem(1.0 / self.frequency_hz, self.inter_pulse_interval_s,
                                     self.pulse_modes, self.channel_numbers)
        if problem:
            raise ConfigurationError(problem)
        for i, cal in enumerate(self.calibrations):
            pw, cur = self.stimulation_fn(1.0, cal)
            if pw > self.limits.max_pulse_width_us[i] or cur > self.limits.max_current_ma[i]:
                raise ConfigurationError(
                    f'channel index {i}: full excitation needs {pw:.0f} us at {cur:.0f} mA, '
                    f'beyond its limits {self.limits.max_pulse_width_us[i]:.0f} us / '
                    f'{self.limits.max_current_ma[i]:.0f} mA; lower the calibration saturation '
                    f'or raise the limits')
            charge = safety.charge_uc(pw, cur)
            if charge > self.limits.max_charge_per_pulse_uc[i]:
                raise ConfigurationError(
                    f'channel index {i}: full excitation ({pw:.0f} us at {cur:.0f} mA) is '
                    f'{charge:.2f} uC per pulse, beyond max_charge_per_pulse_uc '
                    f'{self.limits.max_charge_per_pulse_uc[i]:.2f} uC; lower the calibration '
                    f'or raise the limit with the clinician')
            per_s = charge * self.pulses_per_s[i]
            if per_s > self.limits.max_charge_per_s_uc[i]:
                mode = {v: k for k, v in PULSE_MODES.items()}[self.pulse_modes[i]]
                raise ConfigurationError(
                    f'channel index {i}: full excitation ({charge:.2f} uC per pulse, {mode} '
                    f'pulses at {self.frequency_hz:g} Hz = {self.pulses_per_s[i]:g} pulses/s) is '
                    f'{per_s:.0f} uC/s, beyond max_charge_per_s_uc '
                    f'{self.limits.max_charge_per_s_uc[i]:.0f} uC/s; use fewer pulses per group, '
                    f'a lower frequency_hz, or raise the limit with the clinician')
            pw0, cur0 = self.stimulation_fn(0.0, cal)
            if pw0 != 0.0:
                raise ConfigurationError(f'channel index {i}: excitation 0 maps to {pw0} us; '
                                         f'it must map to no pulse (0 us)')

    @property
    def pulses_per_s(self) -> Tuple[float, ...]:
        """Pulses per second of each channel (pulses per group x frequency)."""
        return tuple(sm2.PULSES_PER_GROUP[m] * self.frequency_hz for m in self.pulse_modes)

    def channel_list(self) -> sm2.ChannelListConfig:
        """Return the InitChannelListMode parameters of this configuration."""
        return sm2.ChannelListConfig(tuple(sorted(self.channel_numbers)),
                                     sm2.main_time_code(1.0 / self.frequency_hz),
                                     sm2.inter_pulse_code(self.inter_pulse_interval_s))

    def stimulation_for(self, excitation: Sequence[float]) -> Tuple[List[float], List[float]]:
        """Return the pulse width (us) and current (mA) per channel for a muscle excitation."""
        pws, curs = [], []
        for i in range(safety.NUM_CHANNELS):
            pw, cur = self.stimulation_fn(float(excitation[self.channel_muscles[i]]),
                                          self.calibrations[i])
            pws.append(float(pw))
            curs.append(float(cur))
        return pws, curs


#: Pulses go out in whole microseconds and milliamperes: a delivered value this far from the
#: mapped one is the wire's rounding, not a limit.
WIRE_RESOLUTION = 1.0


@dataclass
class Delivered:
    """Stimulation actually sent (or zero after a stop), per bridge channel.

    ``limited``: a command (or plan row) whose pulses the safety gate changed by more than the
    wire's resolution (1 us, 1 mA): a rate limit, a ceiling. The command's sender then did not
    get what it asked for (the bridge node says so on ``/fes/stimulation/limited``).
    """

    pulse_width_us: List[int]
    current_ma: List[int]
    excitation: List[float]
    monotonic_ns: int
    limited: bool = False


@dataclass
class Status:
    """Snapshot of the bridge status (fields as in fes_msgs/StimulatorStatus)."""

    state: int
    fault: int
    fault_reason: str
    transport: str
    output_enabled: bool
    emergency_stop_latched: bool
    frames_sent: int
    frames_acknowledged: int
    frames_rejected: int
    commands_received: int
    commands_rejected: int
    pulse_width_us: List[float]
    current_ma: List[float]
    max_pulse_width_us: List[float]
    max_current_ma: List[float]
    max_pulse_width_rate_us_per_s: List[float]
    max_current_rate_ma_per_s: List[float]
    rate_limit_period_s: float
    max_charge_per_pulse_uc: List[float]
    max_charge_per_s_uc: List[float]
    deadman_timeout_s: float
    host_deadman_timeout_s: float
    plan_hold_max_s: float
    plan_steps_played: int
    plans_rejected: int
    plan_hold_reason: str


class BridgeCore:
    """Configuration, safety state and transport of the stimulator bridge.

    Parameters
    ----------
    config : BridgeConfig
        The fixed configuration.
    transport_factory : callable() -> Transport
        Builds a fresh transport (at configure and at every reset after a fault).
    clock : callable() -> float
        Monotonic clock, s.
    """

    def __init__(self, config: BridgeConfig, transport_factory: Callable[[], Transport],
                 clock: Callable[[], float] = time.monotonic):
        self.config = config
        self._factory = transport_factory
        self._clock = clock
        self.gate = safety.SafetyGate(config.limits, config.pulses_per_s)
        self.plan = PlanHold(config.plan_hold_max_s)
        self.transport: Optional[Transport] = None
        self.transport_name = ''
        self.configured = False
        self.output_enabled = False
        self.commands_received = 0
        self.commands_rejected = 0
        self.frames_rejected = 0
        self.delivered_pw = [0] * safety.NUM_CHANNELS
        self.delivered_cur = [0] * safety.NUM_CHANNELS
        self.last_excitation = [0.0] * safety.NUM_CHANNELS
        self._lock = threading.RLock()
        # hardware channel order for the wire
        self._order = sorted(range(safety.NUM_CHANNELS),
                             key=lambda i: config.channel_numbers[i])

    # -- lifecycle ------------------------------------------------------------------------------
    def configure(self) -> None:
        """Open the transport; raise TransportError (with the reason) on failure."""
        with self._lock:
            transport = self._factory()
            self.transport_name = transport.name
            transport.open(self.config.channel_list())
            self.transport = transport
            self.configured = True
            self.gate.reset()

    def activate(self) -> None:
        """Enable output."""
        with self._lock:
            self.output_enabled = True

    def deactivate(self) -> Optional[Delivered]:
        """Disable output and send stop."""
        with self._lock:
            self.output_enabled = False
            return self.stop('output disabled (deactivated)')

    def cleanup(self) -> Optional[Delivered]:
        """Send stop and close the transport."""
        with self._lock:
            self.output_enabled = False
            delivered = self.stop('cleanup')
            if self.transport is not None:
                self.transport.close()
            self.transport = None
            self.configured = False
            return delivered

    # -- output ---------------------------------------------------------------------------------
    def _zero(self) -> Delivered:
        self.delivered_pw = [0] * safety.NUM_CHANNELS
        self.delivered_cur = [0] * safety.NUM_CHANNELS
        self.last_excitation = [0.0] * safety.NUM_CHANNELS
        return Delivered(list(self.delivered_pw), list(self.delivered_cur),
                         [0.0] * safety.NUM_CHANNELS, time.monotonic_ns())

    def stop(self, why: str = '') -> Optional[Delivered]:
        """Send StopChannelListMode (best effort on a faulted transport); output is zero.

        Returns
        -------
        Delivered or None
            The zero output, or None when no transport is open.
        """
        with self._lock:
            self.gate.limiter.zero()
            self.plan.clear()
            if self.transport is None:
                return None
            try:
                if self.transport.fault() is None:
                    self.transport.stop()
                else:
                    # A faulted link may still reach the device: try a stop on it anyway.
                    self.transport.stop_best_effort()
            except TransportFault as exc:
                self._latch(exc)
                self.transport.stop_best_effort()
            return self._zero()

    def _latch(self, exc: TransportFault) -> None:
        self.gate.latch_fault(exc.code, exc.reason)

    def _send(self, pulses: List[Tuple[int, int]]) -> bool:
        wire = [(self.config.pulse_modes[i], pulses[i][0], pulses[i][1]) for i in self._order]
        try:
            self.transport.update(wire)
        except TransportFault as exc:
            self._latch(exc)
            self.stop()
            return False
        except ValueError as exc:  # a codec range check: cannot happen after the gate
            self.frames_rejected += 1
            self.gate.latch_fault(safety.FAULT_TRANSPORT_ERROR, f'frame refused: {exc}')
            self.stop()
            return False
        self.delivered_pw = [p[0] for p in pulses]
        self.delivered_cur = [p[1] for p in pulses]
        return True

    def handle_excitation(self, excitation: Sequence[float], now_s: Optional[float] = None,
                          stamp_ns: int = 0) -> Tuple[Optional[Delivered], Optional[str]]:
        """Validate, map, rate-limit and send one excitation vector.

        Parameters
        ----------
        excitation : sequence of float
            Per muscle, [0, 1].
        now_s : float or None
            Monotonic time, s (the core's clock if None).
        stamp_ns : int
            The command's stamp (its plan carries the same one, see :mod:`plan`).

        Returns
        -------
        (Delivered or None, str or None)
            What was sent, or None and the reason nothing was sent.
        """
        with self._lock:
            now_s = self._clock() if now_s is None else now_s
            self.commands_received += 1
            if not self.configured or not self.output_enabled:
                return None, 'output not enabled (bridge not active)'
            delivered, reason = self._deliver(excitation, now_s)
            if reason is None:
                self.plan.command_received(stamp_ns, now_s)
            return delivered, reason

    def offer_plan(self, stamp_ns: int, step_s: float, num_steps: int,
                   values: Sequence[float]) -> Optional[str]:
        """Take the plan sent with the command of ``stamp_ns``; return why it was refused."""
        with self._lock:
            return self.plan.offer(stamp_ns, step_s, num_steps, values)

    def _deliver(self, excitation: Sequence[float],
                 now_s: float) -> Tuple[Optional[Delivered], Optional[str]]:
        """Check, map, rate-limit and send (a command, or a row of its plan)."""
        with self._lock:
            self.check_transport()
            reason = safety.check_excitation(excitation)
            if reason is None:
                try:
                    pws, curs = self.config.stimulation_for(excitation)
                except (ValueError, TypeError, ArithmeticError) as exc:
                    pws, curs, reason = None, None, f'recruitment mapping failed: {exc}'
            if reason is not None:
                self.commands_rejected += 1
                if self.gate.may_stimulate:
                    self.gate.note_problem(safety.FAULT_COMMAND_REJECTED,
                                           'command rejected: ' + reason)
                return None, reason
            pulses, reason = self.gate.process(pws, curs, now_s)
            if pulses is None:
                self.commands_rejected += 1
                return None, reason
            if not self._send(pulses):
                return self._zero(), self.gate.fault_reason
            self.last_excitation = [float(excitation[m]) for m in self.config.channel_muscles]
            limited = (any(abs(d - r) > WIRE_RESOLUTION for d, r in zip(self.delivered_pw, pws))
                       or any(abs(d - r) > WIRE_RESOLUTION
                              for d, r in zip(self.delivered_cur, curs)))
            return Delivered(list(self.delivered_pw), list(self.delivered_cur),
                             list(self.last_excitation), time.monotonic_ns(), limited), None

    def check_transport(self) -> Optional[Delivered]:
        """Latch an asynchronous transport fault (device error, lost device) and stop."""
        with self._lock:
            if self.transport is None or self.gate.latched_fault:
                return None
            fault = self.transport.fault()
            if fault is None:
                return None
            self._latch(fault)
            return self.stop()

    def tick(self, now_s: Optional[float] = None) -> Optional[Delivered]:
        """Periodic check: transport faults, the plan hold and the dead-man timer.

        Returns
        -------
        Delivered or None
            What was sent: a row of the plan while the command is late, or the zero output
            when stimulation was just stopped or zeroed; else None.
        """
        with self._lock:
            now_s = self._clock() if now_s is None else now_s
            stopped = self.check_transport()
            if stopped is not None:
                return stopped
            if self.transport is None or not self.output_enabled:
                return None
            due = self.plan.due(now_s) if self.gate.may_stimulate else None
            if due is not None:
                delivered, _ = self._deliver(due[1], now_s)
                return delivered
            if self.gate.deadman_expired(now_s):
                if not self.gate.may_stimulate:
                    return None
                zero = [(0, 0)] * safety.NUM_CHANNELS
                if self._send(zero):
                    return self._zero()
                return self._zero()
            return None

    def latch_fault(self, code: int, reason: str) -> Optional[Delivered]:
        """Latch a fault found outside the core (e.g. a foreign command source) and stop."""
        with self._lock:
            self.gate.latch_fault(code, reason)
            return self.stop(reason)

    def output(self) -> Delivered:
        """Return what the device was last told to deliver (zero after a stop)."""
        with self._lock:
            return Delivered(list(self.delivered_pw), list(self.delivered_cur),
                             list(self.last_excitation), time.monotonic_ns())

    def emergency_stop(self, reason: str = 'emergency stop requested') -> Optional[Delivered]:
        """Latch the emergency stop and send stop at once."""
        with self._lock:
            self.gate.latch_emergency_stop(reason + '; call the reset service to clear it')
            return self.stop(reason)

    def reset(self) -> Tuple[bool, str]:
        """Clear the latches; re-open the transport if it faulted (reconnect only here).

        Returns
        -------
        (bool, str)
            Success and a message.
        """
        with self._lock:
            if not self.configured:
                self.gate.reset()
                return False, 'bridge not configured; configure it first'
            # A reset never leaves the device stimulating: stop first, whatever the state.
            self.stop('reset')
            if self.transport is None or self.transport.fault() is not None:
                if self.transport is not None:
                    self.transport.close()
                self.transport = None
                try:
                    transport = self._factory()
                    self.transport_name = transport.name
                    transport.open(self.config.channel_list())
                except TransportError as exc:
                    self.gate.latch_fault(safety.FAULT_TRANSPORT_ERROR,
                                          f'reconnect failed: {exc}')
                    return False, str(exc)
                self.transport = transport
            self.gate.reset()
            self._zero()
            return True, 'reset: latches cleared, output zero until new excitations arrive'

    # -- status ---------------------------------------------------------------------------------
    def status(self) -> Status:
        """Return a snapshot of the current status."""
        with self._lock:
            if self.gate.emergency_stop_latched:
                state = STATE_EMERGENCY_STOP
            elif self.gate.latched_fault:
                state = STATE_FAULT
            elif not self.configured:
                state = STATE_UNCONFIGURED
            elif self.output_enabled:
                state = STATE_ACTIVE
            else:
                state = STATE_INACTIVE
            t = self.transport
            lim = self.config.limits
            return Status(state=state, fault=self.gate.fault, fault_reason=self.gate.fault_reason,
                          transport=self.transport_name,
                          output_enabled=self.output_enabled and self.gate.may_stimulate,
                          emergency_stop_latched=self.gate.emergency_stop_latched,
                          frames_sent=getattr(t, 'frames_sent', 0),
                          frames_acknowledged=getattr(t, 'frames_acknowledged', 0),
                          frames_rejected=self.frames_rejected,
                          commands_received=self.commands_received,
                          commands_rejected=self.commands_rejected,
                          pulse_width_us=[float(v) for v in self.delivered_pw],
                          current_ma=[float(v) for v in self.delivered_cur],
                          max_pulse_width_us=list(lim.max_pulse_width_us),
                          max_current_ma=list(lim.max_current_ma),
                          max_pulse_width_rate_us_per_s=list(lim.pulse_width_rate_us_per_s),
                          max_current_rate_ma_per_s=list(lim.current_rate_ma_per_s),
                          rate_limit_period_s=lim.rate_limit_period_s,
                          max_charge_per_pulse_uc=list(lim.max_charge_per_pulse_uc),
                          max_charge_per_s_uc=list(lim.max_charge_per_s_uc),
                          deadman_timeout_s=lim.deadman_timeout_s,
                          host_deadman_timeout_s=float(getattr(t, 'host_deadman_s', 0.0)),
                          plan_hold_max_s=self.plan.hold_max_s,
                          plan_steps_played=self.plan.steps_played,
                          plans_rejected=self.plan.plans_rejected,
                          plan_hold_reason=self.plan.reason)

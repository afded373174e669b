"""Safety layer of the stimulator bridge: validation, rate limiting, dead-man, latches (pure).

Nothing here clamps a bad command into range: a command that is out of range, non-finite or has
the wrong number of channels is *rejected* with a reason, and the previous output stays until the
dead-man timer zeros it. Increases of pulse width and current are rate-limited per channel;
decreases and stops act at once. Emergency stop and faults latch until an explicit reset.
"""

from dataclasses import dataclass, field
import math
from typing import List, Optional, Sequence, Tuple

from fes_stimulator_bridge import sciencemode2 as sm2

NUM_CHANNELS = 4

# Fault codes: the same numbers as fes_msgs/StimulatorStatus FAULT_* (checked by a test).
FAULT_NONE = 0
FAULT_COMMAND_REJECTED = 1
FAULT_DEADMAN_TIMEOUT = 2
FAULT_NO_ACK = 3
FAULT_NEGATIVE_ACK = 4
FAULT_ELECTRODE_ERROR = 5
FAULT_DEVICE_EMERGENCY_STOP = 6
FAULT_DEVICE_LOST = 7
FAULT_GARBAGE_RESPONSE = 8
FAULT_TRANSPORT_ERROR = 9

#: Faults that latch (stimulation stopped until an explicit reset).
LATCHING_FAULTS = (FAULT_NO_ACK, FAULT_NEGATIVE_ACK, FAULT_ELECTRODE_ERROR,
                   FAULT_DEVICE_EMERGENCY_STOP, FAULT_DEVICE_LOST, FAULT_GARBAGE_RESPONSE,
                   FAULT_TRANSPORT_ERROR)


def _four(name: str, values: Sequence[float]) -> Tuple[float, ...]:
    values = tuple(float(v) for v in values)
    if len(values) != NUM_CHANNELS:
        raise ValueError(f'{name} needs {NUM_CHANNELS} values (one per channel), got '
                         f'{len(values)}')
    return values


@dataclass(frozen=True)
class SafetyLimits:
    """Per-channel limits fixed at configuration (read-only parameters of the node).

    Attributes
    ----------
    max_pulse_width_us : tuple of 4 float
        Largest pulse width a channel may deliver, microseconds (<= 500).
    max_current_ma : tuple of 4 float
        Largest current a channel may deliver, milliamperes (<= 130).
    pulse_width_rate_us_per_s : tuple of 4 float
        Largest increase of pulse width per second, us/s (> 0).
    current_rate_ma_per_s : tuple of 4 float
        Largest increase of current per second, mA/s (> 0).
    deadman_timeout_s : float
        Output goes to zero when no valid command arrived for this long, s (> 0).
    """

    max_pulse_width_us: Tuple[float, ...]
    max_current_ma: Tuple[float, ...]
    pulse_width_rate_us_per_s: Tuple[float, ...]
    current_rate_ma_per_s: Tuple[float, ...]
    deadman_timeout_s: float = 0.04

    def __post_init__(self):
        for name in ('max_pulse_width_us', 'max_current_ma', 'pulse_width_rate_us_per_s',
                     'current_rate_ma_per_s'):
            object.__setattr__(self, name, _four(name, getattr(self, name)))
        problem = self.problem()
        if problem:
            raise ValueError(problem)

    def problem(self) -> Optional[str]:
        """Return what is wrong with the limits (and the way out), or None."""
        for i in range(NUM_CHANNELS):
            pw, cur = self.max_pulse_width_us[i], self.max_current_ma[i]
            if not (math.isfinite(pw) and 0.0 <= pw <= sm2.MAX_PULSE_WIDTH_US):
                return (f'max_pulse_width_us[{i}] = {pw} must be within 0-'
                        f'{sm2.MAX_PULSE_WIDTH_US} us (device range)')
            if not (math.isfinite(cur) and 0.0 <= cur <= sm2.MAX_CURRENT_MA):
                return (f'max_current_ma[{i}] = {cur} must be within 0-{sm2.MAX_CURRENT_MA} mA '
                        f'(device range)')
            for name in ('pulse_width_rate_us_per_s', 'current_rate_ma_per_s'):
                rate = getattr(self, name)[i]
                if not (math.isfinite(rate) and rate > 0.0):
                    return f'{name}[{i}] = {rate} must be a finite positive rate'
        if not (math.isfinite(self.deadman_timeout_s) and self.deadman_timeout_s > 0.0):
            return f'deadman_timeout_s = {self.deadman_timeout_s} must be positive'
        return None


def check_excitation(excitation: Sequence[float]) -> Optional[str]:
    """Return why an excitation vector is unacceptable, or None.

    Parameters
    ----------
    excitation : sequence of float
        One value per muscle, dimensionless, each in [0, 1].

    Returns
    -------
    str or None
        The reason naming the problem, or None if valid.
    """
    try:
        values = [float(v) for v in excitation]
    except (TypeError, ValueError):
        return 'excitation is not a sequence of numbers'
    if len(values) != NUM_CHANNELS:
        return f'excitation has {len(values)} entries; exactly {NUM_CHANNELS} are required'
    for i, u in enumerate(values):
        if not math.isfinite(u):
            return f'excitation[{i}] = {u} is not finite'
        if not 0.0 <= u <= 1.0:
            return f'excitation[{i}] = {u} is outside [0, 1]'
    return None


def check_stimulation(pulse_width_us: Sequence[float], current_ma: Sequence[float],
                      limits: SafetyLimits) -> Optional[str]:
    """Return why a per-channel stimulation command is unacceptable, or None.

    Parameters
    ----------
    pulse_width_us : sequence of float
        Per channel, microseconds.
    current_ma : sequence of float
        Per channel, milliamperes.
    limits : SafetyLimits
        The configured limits.

    Returns
    -------
    str or None
        The reason (never clamped and passed on), or None if valid.
    """
    try:
        pws = [float(v) for v in pulse_width_us]
        curs = [float(v) for v in current_ma]
    except (TypeError, ValueError):
        return 'stimulation command is not a sequence of numbers'
    if len(pws) != NUM_CHANNELS or len(curs) != NUM_CHANNELS:
        return (f'stimulation command has {len(pws)} pulse widths and {len(curs)} currents; '
                f'exactly {NUM_CHANNELS} of each are required')
    for i in range(NUM_CHANNELS):
        pw, cur = pws[i], curs[i]
        if not math.isfinite(pw):
            return f'pulse width on channel index {i} is {pw}, not finite'
        if not math.isfinite(cur):
            return f'current on channel index {i} is {cur}, not finite'
        if pw < 0.0 or cur < 0.0:
            return f'negative pulse width or current on channel index {i} ({pw} us, {cur} mA)'
        if pw > limits.max_pulse_width_us[i]:
            return (f'pulse width {pw:.1f} us on channel index {i} exceeds its limit '
                    f'{limits.max_pulse_width_us[i]:.1f} us')
        if cur > limits.max_current_ma[i]:
            return (f'current {cur:.1f} mA on channel index {i} exceeds its limit '
                    f'{limits.max_current_ma[i]:.1f} mA')
    return None


def to_device_units(pulse_width_us: float, current_ma: float) -> Tuple[int, int]:
    """Quantize one channel to the device's integer units, never above the request.

    The device turns a pulse width below 20 us into 20 us (protocol section 4.3) and would still
    pulse at 0 us with a current set, so "no pulse" is sent as 0 us *and* 0 mA, and a pulse width
    below 20 us is sent as no pulse rather than as a longer pulse than asked for.

    Parameters
    ----------
    pulse_width_us : float
        Non-negative pulse width, us.
    current_ma : float
        Non-negative current, mA.

    Returns
    -------
    (int, int)
        Pulse width (0 or 20-500 us) and current (mA) as sent.
    """
    pw = int(math.floor(pulse_width_us))
    cur = int(math.floor(current_ma))
    if pw < sm2.MIN_DEVICE_PULSE_WIDTH_US or cur <= 0:
        return 0, 0
    return pw, cur


@dataclass
class RateLimiter:
    """Per-channel limit on increases (us/s, mA/s); decreases pass at once.

    The allowed step is ``rate * dt`` with ``dt`` the time since the previous update, capped at
    ``max_dt_s`` (so a long silence does not bank a large jump).
    """

    pulse_width_rate_us_per_s: Tuple[float, ...]
    current_rate_ma_per_s: Tuple[float, ...]
    max_dt_s: float
    pulse_width_us: List[float] = field(default_factory=lambda: [0.0] * NUM_CHANNELS)
    current_ma: List[float] = field(default_factory=lambda: [0.0] * NUM_CHANNELS)
    last_time_s: Optional[float] = None

    def zero(self) -> None:
        """Forget the state: the next output ramps up from zero."""
        self.pulse_width_us = [0.0] * NUM_CHANNELS
        self.current_ma = [0.0] * NUM_CHANNELS
        self.last_time_s = None

    def apply(self, pulse_width_us: Sequence[float], current_ma: Sequence[float],
              now_s: float) -> Tuple[List[float], List[float]]:
        """Limit the increase of each channel and return the limited command.

        Parameters
        ----------
        pulse_width_us, current_ma : sequence of float
            Validated target per channel.
        now_s : float
            Monotonic time, s.

        Returns
        -------
        (list of float, list of float)
            Limited pulse widths (us) and currents (mA).
        """
        if self.last_time_s is None:
            dt = self.max_dt_s
        else:
            dt = min(max(now_s - self.last_time_s, 0.0), self.max_dt_s)
        self.last_time_s = now_s
        for i in range(NUM_CHANNELS):
            self.pulse_width_us[i] = min(float(pulse_width_us[i]),
                                         self.pulse_width_us[i]
                                         + self.pulse_width_rate_us_per_s[i] * dt)
            self.current_ma[i] = min(float(current_ma[i]),
                                     self.current_ma[i] + self.current_rate_ma_per_s[i] * dt)
        return list(self.pulse_width_us), list(self.current_ma)


class SafetyGate:
    """State of the safety layer: what may be sent now, and why not.

    Parameters
    ----------
    limits : SafetyLimits
        Configured limits.
    """

    def __init__(self, limits: SafetyLimits):
        self.limits = limits
        self.limiter = RateLimiter(limits.pulse_width_rate_us_per_s, limits.current_rate_ma_per_s,
                                   max_dt_s=limits.deadman_timeout_s)
        self.emergency_stop_latched = False
        self.fault = FAULT_NONE
        self.fault_reason = ''
        self.latched_fault = False
        self.last_valid_command_s: Optional[float] = None
        self.deadman_tripped = False

    @property
    def may_stimulate(self) -> bool:
        """True when neither an emergency stop nor a fault is latched."""
        return not (self.emergency_stop_latched or self.latched_fault)

    def note_problem(self, code: int, reason: str) -> None:
        """Record a non-latching problem (a rejected command, a dead-man time-out)."""
        self.fault = code
        self.fault_reason = reason

    def latch_fault(self, code: int, reason: str) -> None:
        """Latch a fault: output zero until :meth:`reset`."""
        self.fault = code
        self.fault_reason = reason
        self.latched_fault = True
        self.limiter.zero()

    def latch_emergency_stop(self, reason: str) -> None:
        """Latch the emergency stop until :meth:`reset`."""
        self.emergency_stop_latched = True
        self.fault_reason = reason
        self.limiter.zero()

    def reset(self) -> None:
        """Clear the latches (the caller re-opens the transport when it faulted)."""
        self.emergency_stop_latched = False
        self.latched_fault = False
        self.fault = FAULT_NONE
        self.fault_reason = ''
        self.deadman_tripped = False
        self.last_valid_command_s = None
        self.limiter.zero()

    def process(self, pulse_width_us: Sequence[float], current_ma: Sequence[float],
                now_s: float) -> Tuple[Optional[List[Tuple[int, int]]], Optional[str]]:
        """Validate and rate-limit one command.

        Parameters
        ----------
        pulse_width_us, current_ma : sequence of float
            Requested per channel.
        now_s : float
            Monotonic time, s.

        Returns
        -------
        (list of (int, int) or None, str or None)
            The per-channel (pulse width us, current mA) to send and None, or None and the
            reason the command was not accepted.
        """
        if self.emergency_stop_latched:
            return None, 'emergency stop latched; call the reset service to clear it'
        if self.latched_fault:
            return None, f'fault latched ({self.fault_reason}); call the reset service'
        reason = check_stimulation(pulse_width_us, current_ma, self.limits)
        if reason:
            self.note_problem(FAULT_COMMAND_REJECTED, 'command rejected: ' + reason)
            return None, reason
        self.last_valid_command_s = now_s
        if self.deadman_tripped or self.fault in (FAULT_COMMAND_REJECTED,
                                                  FAULT_DEADMAN_TIMEOUT):
            self.deadman_tripped = False
            self.fault = FAULT_NONE
            self.fault_reason = ''
        pws, curs = self.limiter.apply(pulse_width_us, current_ma, now_s)
        return [to_device_units(pws[i], curs[i]) for i in range(NUM_CHANNELS)], None

    def deadman_expired(self, now_s: float) -> bool:
        """Trip the dead-man (once) when the last valid command is older than the time-out.

        Returns
        -------
        bool
            True exactly when it trips now (the caller then sends zero output).
        """
        if self.deadman_tripped or self.last_valid_command_s is None:
            return False
        age = now_s - self.last_valid_command_s
        if age > self.limits.deadman_timeout_s:
            self.deadman_tripped = True
            self.limiter.zero()
            if self.may_stimulate:
                self.note_problem(FAULT_DEADMAN_TIMEOUT,
                                  f'no valid excitation for {age * 1e3:.0f} ms (dead-man '
                                  f'time-out {self.limits.deadman_timeout_s * 1e3:.0f} ms); '
                                  f'output is zero until excitations arrive again')
            return True
        return False

"""ScienceMode1 (Hasomed RehaStim) codec: bit-packed 7-bit frames, additive checks, 1-byte acks.

Pure module (no ROS, no I/O). Source: T. Schauer, N.-O. Negaard, C. Behling, "ScienceMode -
RehaStim Stimulation Device, Description and Protocol", 21 September 2009
(``shared/reference/ScienceMode1_RehaStim_protocol_200909.pdf``), section 5.

Frames (section 5.2): every byte carries 7 bits of payload; the first byte of a frame has bit 7
set and every other byte bit 7 clear, so a receiver finds frame starts without delimiters. The
first byte holds a 2-bit command identifier ``Ident`` and an additive check field:

======================  =====  ===============  =======================================
command                 Ident  length (bytes)   check
======================  =====  ===============  =======================================
channel list init       0      6                (N + Stim + Lf + Group + Main) mod 8
channel list update     1      1 + 3 x active   sum of (mode + width + current) mod 32
channel list stop       2      1                0 (the frame is always ``C0``)
single pulse            3      4                (channel - 1 + width + current) mod 32
======================  =====  ===============  =======================================

Field layouts are tables 5, 7, 9 and 11 of the document; bits the document marks ``X`` are sent
as 0 and ignored on receipt. Multi-bit fields are sent MSB first. The device answers each command
with one byte (table 12): bits 7-6 the Ident of the command, bit 0 1 = OK / 0 = error; bits 5-1
are not described (the document's examples show them 0, and this codec requires 0 so that noise
is not taken for an ack). The ack of an init (Ident 0) therefore has bit 7 *clear*.

The document's printed examples (section 5.8) are reproduced byte for byte by the tests. Its
text has three slips the bytes themselves do not share: single pulse example 2 adds "51" where it
means the current 55, initialisation example 2 writes the sum 214 as "141", and the update example
writes the checksum 27 (binary 11011) as "1+2+8+16 = 28".

Limits of the protocol that callers must know:

- the check fields are sums: a flipped bit whose weight is a multiple of the modulus (for the
  init: any bit above bit 2 of a field, e.g. the ``Channel Stim`` bit of channel 4; for updates and
  single pulses: pulse-width bits 5-8 and current bits 5-6) is *not* detected. The USB link of the
  device has its own CRC, but nothing in this protocol protects those bits;
- there is no packet number, no device watchdog and no unsolicited error message: an update stays
  in force until the next update or a stop, whatever the host does. The host's dead-man timer is
  the only protection (see :mod:`fes_stimulator_bridge.transport_sm1`).
"""

from dataclasses import dataclass
import numbers
from typing import Dict, List, Optional, Sequence, Tuple

from fes_stimulator_bridge.codec_common import (  # noqa: F401 - re-exported for callers
    busiest_module_channels, CHANNEL_SLOT_S, channel_mask, channels_from_mask,
    max_pulses_per_group, NUM_DEVICE_CHANNELS, PULSE_DOUBLET, PULSE_SINGLE, PULSE_TRIPLET,
    PULSES_PER_GROUP)

#: Serial settings (table 2): 115200 baud, 8 data bits, no parity, 2 stop bits, RTS/CTS.
BAUD_RATE = 115200

# Command identifiers (table 3).
IDENT_INIT = 0
IDENT_UPDATE = 1
IDENT_STOP = 2
IDENT_SINGLE_PULSE = 3

COMMAND_NAMES: Dict[int, str] = {
    IDENT_INIT: 'ChannelListModeInit', IDENT_UPDATE: 'ChannelListModeUpdate',
    IDENT_STOP: 'ChannelListModeStop', IDENT_SINGLE_PULSE: 'SinglePulse',
}
ACK_NAME = 'Ack'

START_BIT = 0x80
PAYLOAD_MASK = 0x7F
#: The whole channel list stop command (Ident 2, check 0).
STOP_FRAME = bytes((0xC0,))
INIT_FRAME_BYTES = 6
SINGLE_PULSE_FRAME_BYTES = 4
BYTES_PER_UPDATE_CHANNEL = 3

# Pulse group modes (table 6), the channel count and the 1.5 ms channel slot of each module
# (section 4, equation 1) are those of ScienceMode2: see codec_common.

# Ranges.
MAX_PULSE_WIDTH_US = 500
#: Smallest non-zero pulse width of the protocol field (tables 6 and 10: "0, 10..500").
MIN_FIELD_PULSE_WIDTH_US = 10
#: Smallest non-zero pulse width of the device (table 1: "0, 20...500 us").
MIN_DEVICE_PULSE_WIDTH_US = 20
#: Device maximum current (table 1: "0...126 mA in 2 mA steps"); the 7-bit field would allow 127.
MAX_CURRENT_MA = 126
CURRENT_STEP_MA = 2
MAX_N_FACTOR = 7
MAX_GROUP_TIME_CODE = 31
MAX_MAIN_TIME_CODE = 2047
#: Main processor to module communication per list cycle (equation 2).
LIST_COMMUNICATION_S = 0.0015
#: Documented ranges of t1 and t2 (section 4).
MIN_MAIN_PERIOD_S = 0.003
MAX_MAIN_PERIOD_S = 1.0235
MIN_GROUP_TIME_S = 0.003
MAX_GROUP_TIME_S = 0.016


class FrameError(ValueError):
    """A byte sequence is not a valid ScienceMode1 frame (the reason says what is wrong)."""


def main_time_code(period_s: float) -> int:
    """Return Main_Time for a main period: t1 = code * 0.5 ms + 1 ms (table 4)."""
    code = round((period_s * 1000.0 - 1.0) / 0.5)
    if not 0 <= code <= MAX_MAIN_TIME_CODE:
        raise ValueError(f'main period {period_s * 1e3:.2f} ms outside 1-1024.5 ms')
    return code


def group_time_code(interval_s: float) -> int:
    """Return Group_Time for an inter-pulse time: t2 = code * 0.5 ms + 1.5 ms (table 4)."""
    code = round((interval_s * 1000.0 - 1.5) / 0.5)
    if not 0 <= code <= MAX_GROUP_TIME_CODE:
        raise ValueError(f'inter-pulse time {interval_s * 1e3:.2f} ms outside 1.5-17 ms')
    return code


def main_period_s(code: int) -> float:
    """Return the main period t1 of a Main_Time code, s."""
    return code * 0.0005 + 0.001


def group_time_s(code: int) -> float:
    """Return the inter-pulse time t2 of a Group_Time code, s."""
    return code * 0.0005 + 0.0015


@dataclass(frozen=True)
class InitParams:
    """Fields of the channel list mode initialisation command (table 4).

    Attributes
    ----------
    channel_stim : int
        Mask of active channels (bit 0 = channel 1), 1-255.
    main_time : int
        Main_Time code, t1 = code * 0.5 ms + 1 ms, 0-2047.
    group_time : int
        Group_Time code, t2 = code * 0.5 ms + 1.5 ms, 0-31.
    n_factor : int
        Skip count of the low-frequency channels, 0-7.
    channel_lf : int
        Mask of low-frequency channels (only bits also set in ``channel_stim`` act), 0-255.
    """

    channel_stim: int
    main_time: int
    group_time: int
    n_factor: int = 0
    channel_lf: int = 0

    def problem(self) -> Optional[str]:
        """Return what is out of range (and the way out), or None."""
        if not 1 <= self.channel_stim <= 0xFF:
            return f'Channel_Stim {self.channel_stim} must select 1-8 channels (mask 1-255)'
        if not 0 <= self.channel_lf <= 0xFF:
            return f'Channel_Lf {self.channel_lf} outside the 8-bit mask range 0-255'
        if not 0 <= self.n_factor <= MAX_N_FACTOR:
            return f'N_Factor {self.n_factor} outside 0-{MAX_N_FACTOR}'
        if not 0 <= self.group_time <= MAX_GROUP_TIME_CODE:
            return f'Group_Time {self.group_time} outside 0-{MAX_GROUP_TIME_CODE}'
        if not 0 <= self.main_time <= MAX_MAIN_TIME_CODE:
            return f'Main_Time {self.main_time} outside 0-{MAX_MAIN_TIME_CODE}'
        return None

    @property
    def active_channels(self) -> Tuple[int, ...]:
        """1-based active channels, increasing (the order of the update's channel blocks)."""
        return channels_from_mask(self.channel_stim)

    @property
    def low_frequency_channels(self) -> Tuple[int, ...]:
        """1-based low-frequency channels that are also active."""
        return channels_from_mask(self.channel_lf & self.channel_stim)

    @property
    def checksum(self) -> int:
        """The 3-bit check of the frame."""
        return (self.n_factor + self.channel_stim + self.channel_lf + self.group_time
                + self.main_time) % 8

    @classmethod
    def from_channels(cls, active_channels: Sequence[int], main_time: int, group_time: int,
                      n_factor: int = 0, low_frequency_channels: Sequence[int] = ()
                      ) -> 'InitParams':
        """Build from 1-based channel lists (low-frequency channels must be active ones)."""
        extra = set(low_frequency_channels) - set(active_channels)
        if extra:
            raise ValueError(f'low-frequency channels {sorted(extra)} are not active channels')
        return cls(channel_mask(active_channels), main_time, group_time, n_factor,
                   channel_mask(low_frequency_channels))


def _check_first(frame: bytes, ident: int, length: int) -> None:
    if len(frame) != length:
        raise FrameError(f'{COMMAND_NAMES[ident]} frame has {len(frame)} bytes, expected '
                         f'{length}')
    if not frame[0] & START_BIT:
        raise FrameError(f'first byte 0x{frame[0]:02X} lacks the start bit 7')
    if (frame[0] >> 5) & 0x3 != ident:
        raise FrameError(f'first byte 0x{frame[0]:02X} carries Ident {(frame[0] >> 5) & 0x3}, '
                         f'not {ident} ({COMMAND_NAMES[ident]})')
    for i, byte in enumerate(frame[1:], start=1):
        if byte & START_BIT:
            raise FrameError(f'byte {i} (0x{byte:02X}) has bit 7 set; only the first byte '
                             f'may')


def _check_pulse(mode: int, pulse_width_us: int, current_ma: int) -> None:
    for name, value in (('pulse mode', mode), ('pulse width', pulse_width_us),
                        ('current', current_ma)):
        if not isinstance(value, numbers.Integral) or isinstance(value, bool):
            raise ValueError(f'{name} {value!r} must be an integer (device units)')
    if mode not in PULSES_PER_GROUP:
        raise ValueError(f'pulse mode {mode} is not 0 (single), 1 (doublet) or 2 (triplet)')
    if not (pulse_width_us == 0
            or MIN_FIELD_PULSE_WIDTH_US <= pulse_width_us <= MAX_PULSE_WIDTH_US):
        raise ValueError(f'pulse width {pulse_width_us} us is not 0 or '
                         f'{MIN_FIELD_PULSE_WIDTH_US}-{MAX_PULSE_WIDTH_US} us')
    if not 0 <= current_ma <= MAX_CURRENT_MA:
        raise ValueError(f'current {current_ma} mA outside the RehaStim range '
                         f'0-{MAX_CURRENT_MA} mA')


def _pulse_bytes(high_bits: int, pulse_width_us: int, current_ma: int) -> bytes:
    """Three bytes ``0 hhh XX ww``, ``0 wwwwwww``, ``0 ccccccc`` (w: pulse width, c: current).

    ``hhh`` (bits 6-4) is ``mode << 1`` for an update (mode in bits 6-5, bit 4 unused) and the
    0-based channel number for a single pulse.
    """
    return bytes(((high_bits << 4) | (pulse_width_us >> 7), pulse_width_us & PAYLOAD_MASK,
                  current_ma & PAYLOAD_MASK))


def _unpack_pulse(block: bytes) -> Tuple[int, int, int]:
    """Inverse of :func:`_pulse_bytes`: (high bits, pulse width, current); X bits ignored."""
    return (block[0] >> 4) & 0x7, ((block[0] & 0x3) << 7) | block[1], block[2]


# ---- Encoders (host to device) ---------------------------------------------------------------

def init_channel_list_mode(params: InitParams) -> bytes:
    """Build the channel list mode initialisation command (table 5, 6 bytes).

    Raises
    ------
    ValueError
        Naming the field that is out of range.
    """
    problem = params.problem()
    if problem:
        raise ValueError(problem)
    n, stim, lf = params.n_factor, params.channel_stim, params.channel_lf
    group, main = params.group_time, params.main_time
    return bytes((
        START_BIT | (IDENT_INIT << 5) | (params.checksum << 2) | (n >> 1),
        ((n & 0x1) << 6) | (stim >> 2),
        ((stim & 0x3) << 5) | (lf >> 3),
        ((lf & 0x7) << 4) | (group >> 3),
        ((group & 0x7) << 4) | (main >> 7),
        main & PAYLOAD_MASK,
    ))


def update_channel_list_mode(pulses: Sequence[Tuple[int, int, int]]) -> bytes:
    """Build the channel list mode update command (table 7).

    Parameters
    ----------
    pulses : sequence of (mode, pulse_width_us, current_ma)
        One integer triple per active channel, in increasing channel order.

    Returns
    -------
    bytes
        1 + 3 x len(pulses) bytes.

    Raises
    ------
    ValueError
        On a value out of range or a channel count outside 1-8.
    """
    pulses = list(pulses)
    if not 1 <= len(pulses) <= NUM_DEVICE_CHANNELS:
        raise ValueError(f'{len(pulses)} channel blocks; an update carries 1-8 (one per active '
                         f'channel)')
    body = bytearray()
    total = 0
    for mode, pulse_width_us, current_ma in pulses:
        _check_pulse(mode, pulse_width_us, current_ma)
        body += _pulse_bytes(mode << 1, pulse_width_us, current_ma)
        total += mode + pulse_width_us + current_ma
    return bytes((START_BIT | (IDENT_UPDATE << 5) | (total % 32),)) + bytes(body)


def stop_channel_list_mode() -> bytes:
    """Build the channel list mode stop command (table 9): the single byte ``C0``."""
    return STOP_FRAME


def single_pulse(channel: int, pulse_width_us: int, current_ma: int) -> bytes:
    """Build the single pulse command (table 11); ``channel`` is 1-based, sent as 0-7."""
    if not isinstance(channel, int) or not 1 <= channel <= NUM_DEVICE_CHANNELS:
        raise ValueError(f'channel {channel!r} outside 1-{NUM_DEVICE_CHANNELS}')
    _check_pulse(PULSE_SINGLE, pulse_width_us, current_ma)
    number = channel - 1
    check = (number + pulse_width_us + current_ma) % 32
    return (bytes((START_BIT | (IDENT_SINGLE_PULSE << 5) | check,))
            + _pulse_bytes(number, pulse_width_us, current_ma))


# ---- Decoders -----------------------------------------------------------------------------

def ident_of(first_byte: int) -> int:
    """Command identifier (bits 6-5) of a frame's first byte."""
    return (first_byte >> 5) & 0x3


def decode_init(frame: bytes) -> InitParams:
    """Decode an initialisation frame, checking the start bits, length and check field."""
    _check_first(frame, IDENT_INIT, INIT_FRAME_BYTES)
    b = frame
    params = InitParams(
        channel_stim=((b[1] & 0x3F) << 2) | ((b[2] >> 5) & 0x3),
        main_time=((b[4] & 0xF) << 7) | b[5],
        group_time=((b[3] & 0x3) << 3) | ((b[4] >> 4) & 0x7),
        n_factor=((b[0] & 0x3) << 1) | ((b[1] >> 6) & 0x1),
        channel_lf=((b[2] & 0x1F) << 3) | ((b[3] >> 4) & 0x7))
    check = (b[0] >> 2) & 0x7
    if check != params.checksum:
        raise FrameError(f'init check {check} does not match computed {params.checksum}')
    if params.channel_stim == 0:
        raise FrameError('init selects no channel (Channel_Stim 0)')
    return params


def decode_update(frame: bytes, active_channels: int) -> List[Tuple[int, int, int]]:
    """Decode an update frame for a channel list of ``active_channels`` channels.

    Returns
    -------
    list of (mode, pulse_width_us, current_ma)
        One per active channel, increasing channel order.

    Raises
    ------
    FrameError
        On framing, length, check or range errors.
    """
    _check_first(frame, IDENT_UPDATE, 1 + BYTES_PER_UPDATE_CHANNEL * active_channels)
    pulses = []
    for i in range(active_channels):
        high, pw, cur = _unpack_pulse(frame[1 + 3 * i:4 + 3 * i])
        pulses.append((high >> 1, pw, cur))
    total = sum(m + pw + cur for m, pw, cur in pulses) % 32
    if total != frame[0] & 0x1F:
        raise FrameError(f'update check {frame[0] & 0x1F} does not match computed {total}')
    for mode, pw, cur in pulses:
        try:
            _check_pulse(mode, pw, cur)
        except ValueError as exc:
            raise FrameError(f'update out of range: {exc}')
    return pulses


def decode_single_pulse(frame: bytes) -> Tuple[int, int, int]:
    """Decode a single pulse frame into (1-based channel, pulse_width_us, current_ma)."""
    _check_first(frame, IDENT_SINGLE_PULSE, SINGLE_PULSE_FRAME_BYTES)
    number, pw, cur = _unpack_pulse(frame[1:])
    check = (number + pw + cur) % 32
    if check != frame[0] & 0x1F:
        raise FrameError(f'single pulse check {frame[0] & 0x1F} does not match computed '
                         f'{check}')
    try:
        _check_pulse(PULSE_SINGLE, pw, cur)
    except ValueError as exc:
        raise FrameError(f'single pulse out of range: {exc}')
    return number + 1, pw, cur


def decode_stop(frame: bytes) -> None:
    """Check a stop frame (``C0``)."""
    _check_first(frame, IDENT_STOP, 1)
    if frame[0] & 0x1F:
        raise FrameError(f'stop check {frame[0] & 0x1F} is not 0')


@dataclass(frozen=True)
class Command:
    """A decoded host command.

    Attributes
    ----------
    ident : int
        IDENT_*.
    init : InitParams or None
        Fields of an initialisation.
    pulses : tuple of (mode, pulse_width_us, current_ma)
        Channel blocks of an update.
    single : tuple (channel, pulse_width_us, current_ma) or None
        Fields of a single pulse (1-based channel).
    """

    ident: int
    init: Optional[InitParams] = None
    pulses: Tuple[Tuple[int, int, int], ...] = ()
    single: Optional[Tuple[int, int, int]] = None

    @property
    def name(self) -> str:
        """Command name."""
        return COMMAND_NAMES[self.ident]


def decode(frame: bytes, active_channels: Optional[int] = None) -> Command:
    """Decode any host command; an update needs the channel count of the current list.

    Raises
    ------
    FrameError
        On any problem (an update without ``active_channels`` included).
    """
    if not frame:
        raise FrameError('empty frame')
    ident = ident_of(frame[0])
    if ident == IDENT_INIT:
        return Command(ident, init=decode_init(frame))
    if ident == IDENT_UPDATE:
        if not active_channels:
            raise FrameError('update received before a channel list was initialised')
        return Command(ident, pulses=tuple(decode_update(frame, active_channels)))
    if ident == IDENT_STOP:
        decode_stop(frame)
        return Command(ident)
    return Command(ident, single=decode_single_pulse(frame))


def frame_length(first_byte: int, active_channels: Optional[int]) -> Optional[int]:
    """Length of the frame started by ``first_byte`` (None for an update of unknown size)."""
    ident = ident_of(first_byte)
    if ident == IDENT_INIT:
        return INIT_FRAME_BYTES
    if ident == IDENT_UPDATE:
        return 1 + BYTES_PER_UPDATE_CHANNEL * active_channels if active_channels else None
    if ident == IDENT_STOP:
        return 1
    return SINGLE_PULSE_FRAME_BYTES


# ---- Acknowledgement ----------------------------------------------------------------------

def ack(ident: int, ok: bool = True) -> bytes:
    """Build the device's acknowledgement byte (table 12): ``Ident << 6 | ok``."""
    if ident not in COMMAND_NAMES:
        raise ValueError(f'Ident {ident} outside 0-3')
    return bytes(((ident << 6) | (1 if ok else 0),))


def decode_ack(byte: int) -> Tuple[int, bool]:
    """Decode an acknowledgement byte into (Ident, ok).

    Raises
    ------
    FrameError
        When any of the undescribed bits 5-1 is set (not an ack this codec understands).
    """
    if not 0 <= byte <= 0xFF:
        raise FrameError(f'{byte} is not a byte')
    if byte & 0x3E:
        raise FrameError(f'0x{byte:02X} is not an acknowledgement (bits 5-1 must be 0)')
    return byte >> 6, bool(byte & 0x1)


class FrameParser:
    """Incremental parser of host commands (the device side, for the emulator).

    A byte with bit 7 set starts a frame, whose length follows from its Ident (an update's from
    the number of active channels of the last accepted initialisation, :attr:`active_channels`).
    A start byte inside an unfinished frame discards the partial frame (reported); bytes with
    bit 7 clear outside a frame are counted in :attr:`garbage_bytes`.
    """

    def __init__(self, active_channels: Optional[int] = None):
        self.active_channels = active_channels
        self.garbage_bytes = 0
        self._buffer = bytearray()
        self._expected: Optional[int] = None

    def feed(self, data: bytes) -> List[Tuple[Optional[Command], bytes, Optional[str]]]:
        """Feed received bytes.

        Returns
        -------
        list of (Command or None, bytes, str or None)
            Per frame: the command (None if invalid), the raw bytes and why it is invalid.
        """
        out = []
        for byte in data:
            if byte & START_BIT:
                if self._buffer:
                    out.append((None, bytes(self._buffer),
                                'start byte inside an unfinished frame (frame discarded)'))
                self._buffer = bytearray((byte,))
                self._expected = frame_length(byte, self.active_channels)
                if self._expected is None:
                    raw = bytes(self._buffer)
                    self._buffer = bytearray()
                    out.append((None, raw, 'update received before a channel list was '
                                           'initialised'))
                    self._expected = 0       # skip its channel bytes
            elif self._buffer:
                self._buffer.append(byte)
            else:
                self.garbage_bytes += 1
                continue
            if self._buffer and len(self._buffer) == self._expected:
                raw = bytes(self._buffer)
                self._buffer = bytearray()
                try:
                    command = decode(raw, self.active_channels)
                    out.append((command, raw, None))
                except FrameError as exc:
                    out.append((None, raw, str(exc)))
        return out


# ---- Timing feasibility -------------------------------------------------------------------

def timing_problem(period_s: float, group_time_s_: float, pulse_modes: Sequence[int],
                   channels: Sequence[int]) -> Optional[str]:
    """Check a channel list against section 4 of the document, returning the problem or None.

    Equation (1): t2 >= 1.5 ms x max(channels of module A (1-4), of module B (5-8)); equation
    (2): t1 >= pulses-per-group x t2 + 1.5 ms; t1 within 3-1023.5 ms, t2 within 3-16 ms.

    Parameters
    ----------
    period_s : float
        Main period t1, s.
    group_time_s_ : float
        Inter-pulse time t2 of doublets and triplets, s.
    pulse_modes : sequence of int
        PULSE_* per channel.
    channels : sequence of int
        1-based active channels.

    Returns
    -------
    str or None
        The problem and the way out, or None when feasible.
    """
    eps = 1e-9
    if not MIN_GROUP_TIME_S - eps <= group_time_s_ <= MAX_GROUP_TIME_S + eps:
        return (f'inter-pulse time {group_time_s_ * 1e3:.1f} ms outside the RehaStim range '
                f'3-16 ms')
    if not MIN_MAIN_PERIOD_S - eps <= period_s <= MAX_MAIN_PERIOD_S + eps:
        return f'main period {period_s * 1e3:.1f} ms outside the RehaStim range 3-1023.5 ms'
    busiest = busiest_module_channels(channels)
    need_t2 = busiest * CHANNEL_SLOT_S
    if group_time_s_ + eps < need_t2:
        return (f'inter-pulse time {group_time_s_ * 1e3:.1f} ms is below 1.5 ms x '
                f'{busiest} channels of one module = {need_t2 * 1e3:.1f} ms; '
                f'raise it or spread the channels over both modules')
    groups = max_pulses_per_group(pulse_modes)
    need_t1 = groups * group_time_s_ + LIST_COMMUNICATION_S
    if period_s + eps < need_t1:
        return (f'main period {period_s * 1e3:.1f} ms is shorter than {groups} pulse(s) per '
                f'group x {group_time_s_ * 1e3:.1f} ms + 1.5 ms = {need_t1 * 1e3:.1f} ms; lower '
                f'the frequency, the pulse mode or the inter-pulse time')
    return None

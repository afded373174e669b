"""A RehaStim2 device model speaking ScienceMode2 (pure; no I/O, no threads).

Used in-process by the mock transport and over a pseudo-terminal by the emulator. It follows the
protocol document: it sends Init every 500 ms until answered by InitAck, acknowledges every command
with the echoed packet number, stops stimulation and resets its modes when no valid packet arrives
for 1200 ms (watchdog), answers transfer errors, wrong modes and bad parameters with the document's
result codes, and sends StimulationError on an emergency switch or electrode error.

Faults can be injected (:meth:`RehaStim2Device.inject`): ``no_ack`` (commands are processed but
not acknowledged), ``negative_ack`` (acks carry a result code, default busy error), ``garbage``
(answers are random bytes), ``electrode_error`` and ``emergency_stop`` (StimulationError now),
``silent`` (nothing is answered and nothing processed).
"""

import collections
import random
from typing import Callable, Iterator, List, Optional, Tuple

from fes_stimulator_bridge import sciencemode2 as sm2

FAULTS = ('no_ack', 'negative_ack', 'garbage', 'electrode_error', 'emergency_stop', 'silent')

#: Packets a device model keeps in its ``received`` history (the newest; 80 s of a 50 Hz loop
#: with its acknowledged keep-alives). Unbounded, the history grew for as long as a mock
#: bridge ran, and at 1 kHz its objects made the garbage collector's middle generation pass
#: last about 1 ms within the first 3000 commands (one late frame per run).
RECEIVED_HISTORY = 4096


class ReceivedHistory:
    """The newest packets a device model received, as ``(time_s, packet)``, and their count.

    Iterates, indexes and measures (``len``) like the list it replaces, over the packets kept;
    :attr:`count` counts every packet ever appended, so :meth:`since` finds the ones after a
    moment even when older ones were dropped.

    Parameters
    ----------
    maxlen : int
        Packets kept (>= 1); the oldest is dropped first.
    """

    def __init__(self, maxlen: int = RECEIVED_HISTORY):
        if maxlen < 1:
            raise ValueError(f'a received history keeps at least 1 packet, not {maxlen}')
        self._items = collections.deque(maxlen=int(maxlen))
        self.count = 0

    def append(self, item) -> None:
        """Keep ``item`` (dropping the oldest when full) and count it."""
        self._items.append(item)
        self.count += 1

    def since(self, count: int) -> list:
        """Return the kept items appended after the first ``count`` (oldest first)."""
        new = self.count - int(count)
        if new <= 0:
            return []
        items = list(self._items)
        return items[-new:] if new < len(items) else items

    def __iter__(self) -> Iterator:
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __getitem__(self, index):
        return self._items[index]


class RehaStim2Device:
    """State machine of a RehaStim2 in ScienceMode2.

    Parameters
    ----------
    send : callable(bytes)
        Called with every frame (or garbage) the device sends to the PC.
    now_s : float
        Initial time, s (the caller passes its monotonic clock to :meth:`receive` and
        :meth:`poll`).
    history : int
        Valid packets kept in :attr:`received` (a :class:`ReceivedHistory`), the newest.
    """

    def __init__(self, send: Callable[[bytes], None], now_s: float = 0.0,
                 history: int = RECEIVED_HISTORY):
        self._send = send
        self._parser = sm2.FrameParser()
        self.connected = False
        self.mode = sm2.MODE_START
        self.config: Optional[sm2.ChannelListConfig] = None
        self.pulses: List[Tuple[int, int, int]] = []
        self.last_valid_rx_s = now_s
        self._last_init_s: Optional[float] = None
        self._own_pn = 0
        self.faults = {}
        self.received = ReceivedHistory(history)
        self.watchdog_expirations = 0
        self.transfer_errors = 0

    # -- fault injection ------------------------------------------------------------------------
    def inject(self, fault: str, value: int = sm2.RESULT_BUSY_ERROR, now_s: float = 0.0) -> None:
        """Inject a fault (see the module docstring); ``value`` is the negative ack's code."""
        if fault not in FAULTS:
            raise ValueError(f'unknown fault {fault!r}; choose one of {", ".join(FAULTS)}')
        if fault == 'electrode_error':
            self._stimulation_error(sm2.STIM_ERROR_ELECTRODE)
        elif fault == 'emergency_stop':
            self._stimulation_error(sm2.STIM_ERROR_EMERGENCY_SWITCH)
        else:
            self.faults[fault] = value

    def clear_faults(self) -> None:
        """Remove all injected standing faults."""
        self.faults.clear()

    @property
    def stimulating(self) -> bool:
        """True when channel list mode is started with a non-zero pulse on some channel."""
        return (self.mode == sm2.MODE_STARTED
                and any(pw > 0 and cur > 0 for _, pw, cur in self.pulses))

    # -- protocol -------------------------------------------------------------------------------
    def _next_pn(self) -> int:
        pn = self._own_pn
        self._own_pn = (self._own_pn + 1) & 0xFF
        return pn

    def _emit(self, frame: bytes) -> None:
        if 'garbage' in self.faults:
            self._send(bytes(random.getrandbits(8) for _ in range(len(frame))).replace(
                bytes((sm2.START_BYTE,)), b'\x00'))
        else:
            self._send(frame)

    def _reset_modes(self) -> None:
        self.mode = sm2.MODE_START
        self.pulses = []
        self.config = None

    def _stimulation_error(self, code: int) -> None:
        self._reset_modes()
        self._emit(sm2.stimulation_error(self._next_pn(), code))

    def poll(self, now_s: float) -> None:
        """Advance time: watchdog time-out and Init repetition."""
        if self.connected and now_s - self.last_valid_rx_s > sm2.WATCHDOG_TIMEOUT_S:
            self.connected = False
            self.watchdog_expirations += 1
            self._reset_modes()
            self._last_init_s = None
        if not self.connected and 'silent' not in self.faults:
            if self._last_init_s is None or now_s - self._last_init_s >= \
                    sm2.INIT_REPETITION_TIME_S:
                self._last_init_s = now_s
                self._emit(sm2.init(self._next_pn()))

    def receive(self, data: bytes, now_s: float) -> None:
        """Process bytes received from the PC."""
        for packet, raw, problem in self._parser.feed(data):
            if 'silent' in self.faults:
                continue
            if packet is None:
                self.transfer_errors += 1
                # A corrupted frame is answered with a transfer error when its packet number
                # and command can still be read (section 5.2).
                try:
                    payload = sm2.unstuff(raw[5:-1])
                except sm2.FrameError:
                    continue
                if len(payload) >= 2 and payload[1] in sm2.ACK_OF:
                    self._emit(sm2.ack(payload[0], payload[1], sm2.RESULT_TRANSFER_ERROR))
                continue
            self.last_valid_rx_s = now_s
            self.received.append((now_s, packet))
            self._handle(packet)

    def _answer(self, packet: sm2.Packet, result: int, extra: bytes = b'') -> None:
        if 'no_ack' in self.faults:
            return
        if 'negative_ack' in self.faults and result == sm2.RESULT_OK:
            result = self.faults['negative_ack']
            extra = b''
        self._emit(sm2.ack(packet.packet_number, packet.command, result, extra))

    def _handle(self, packet: sm2.Packet) -> None:
        cmd = packet.command
        if cmd == sm2.INIT_ACK:
            self.connected = packet.result == sm2.RESULT_OK
            return
        if cmd == sm2.WATCHDOG:
            return
        if cmd not in sm2.ACK_OF:
            self._emit(sm2.unknown_command(packet.packet_number, cmd))
            return
        if cmd == sm2.GET_STIMULATION_MODE:
            self._answer(packet, sm2.RESULT_OK, bytes((self.mode,)))
        elif cmd == sm2.GET_MOTOMED_MODE:
            self._answer(packet, sm2.RESULT_MOTOMED_CONNECTION_ERROR)
        elif cmd == sm2.INIT_CHANNEL_LIST_MODE:
            self._handle_init_clm(packet)
        elif cmd == sm2.START_CHANNEL_LIST_MODE:
            self._handle_start(packet)
        elif cmd == sm2.STOP_CHANNEL_LIST_MODE:
            if self.mode != sm2.MODE_START:
                self.mode = sm2.MODE_INITIALIZED if self.config else sm2.MODE_START
            self.pulses = []
            self._answer(packet, sm2.RESULT_OK)
        elif cmd == sm2.SINGLE_PULSE:
            ok = (self.mode == sm2.MODE_START and len(packet.data) == 4
                  and packet.data[0] < 8 and ((packet.data[1] << 8) | packet.data[2]) <= 500
                  and packet.data[3] <= sm2.MAX_CURRENT_MA)
            self._answer(packet, sm2.RESULT_OK if ok else sm2.RESULT_PARAMETER_ERROR)

    def _handle_init_clm(self, packet: sm2.Packet) -> None:
        if self.mode != sm2.MODE_START:
            self._answer(packet, sm2.RESULT_WRONG_MODE_ERROR)
            return
        try:
            config = sm2.ChannelListConfig.from_data(packet.data)
        except ValueError:
            self._answer(packet, sm2.RESULT_PARAMETER_ERROR)
            return
        t1 = config.main_time_code * 0.0005 + 0.001
        t2 = config.inter_pulse_code * 0.0005 + 0.0015
        if (not config.active_channels or config.low_frequency_factor > 7
                or (config.main_time_code and t1 < sm2.MIN_FIRMWARE_INTERVAL_S)
                or t2 < sm2.MIN_FIRMWARE_INTERVAL_S):
            self._answer(packet, sm2.RESULT_PARAMETER_ERROR)
            return
        self.config = config
        self.mode = sm2.MODE_INITIALIZED
        self._answer(packet, sm2.RESULT_OK)

    def _handle_start(self, packet: sm2.Packet) -> None:
        if self.mode == sm2.MODE_START or self.config is None:
            self._answer(packet, sm2.RESULT_WRONG_MODE_ERROR)
            return
        try:
            pulses = sm2.parse_start_data(packet.data)
        except ValueError:
            self._answer(packet, sm2.RESULT_PARAMETER_ERROR)
            return
        if len(pulses) != len(self.config.active_channels) or any(
                mode > 2 or pw > sm2.MAX_PULSE_WIDTH_US or cur > sm2.MAX_CURRENT_MA
                for mode, pw, cur in pulses):
            self._answer(packet, sm2.RESULT_PARAMETER_ERROR)
            return
        self.pulses = pulses
        self.mode = sm2.MODE_STARTED
        self._answer(packet, sm2.RESULT_OK)

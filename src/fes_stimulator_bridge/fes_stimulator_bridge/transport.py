"""Transports of the bridge: a strategy interface, the ScienceMode2 host and its links (no ROS).

- :class:`Transport` is the interface the bridge core uses: ``open``, ``update``, ``stop``,
  ``close``, ``fault``.
- :class:`ScienceMode2Transport` speaks ScienceMode2 Channel List Mode over a byte :class:`Link`:
  it waits for the device's Init and answers InitAck, sends InitChannelListMode, then
  StartChannelListMode (start and update) and StopChannelListMode, each acknowledged with the
  echoed packet number within the device's 100 ms response time; a keep-alive thread sends
  Watchdog whenever nothing was sent for ``keepalive_s`` (default 0.5 s, below half of the
  device's 1.2 s time-out); a reader thread parses every frame. A missing or negative ack, a
  StimulationError, garbage, an unexpected Init (the device reset) or a link error is a fault:
  a StopChannelListMode is sent at once without waiting for its ack (best effort) and the
  transport stops working until it is closed and opened again (reconnect only by an explicit
  reset of the bridge); ``close`` also sends a stop while stimulating.
- Time-outs measure the device, not this host's scheduling: a serial write fails only when
  bytes are still unaccepted or queued in the driver at its deadline (see :class:`SerialLink`),
  and a missing ack is declared only after the reader has parsed everything that had arrived by
  the ack's deadline (at most ``READER_GRACE_S`` later on a loaded machine).
- :class:`SerialLink` is pyserial (460800 baud, 8E1); :class:`DeviceLink` connects to an
  in-process :class:`~fes_stimulator_bridge.device.RehaStim2Device`.
- :func:`make_mock_transport` (the ``mock`` transport) and :func:`make_serial_transport`.
"""

import collections
import fcntl
import os
import select
import struct
import termios
import threading
import time
from typing import Callable, List, Optional, Sequence, Tuple

from fes_stimulator_bridge import safety
from fes_stimulator_bridge import sciencemode2 as sm2
from fes_stimulator_bridge.device import RECEIVED_HISTORY, RehaStim2Device

DIRECTION_TO_DEVICE = 0
DIRECTION_FROM_DEVICE = 1

#: Longest extra wait for the reader thread to parse what had arrived by an ack's deadline
#: (host scheduling on a loaded machine), s; well below the device's 1.2 s watchdog.
READER_GRACE_S = 0.5

#: How long a stop after a fault waits for a write in progress to finish, s.
STOP_LOCK_TIMEOUT_S = 0.2

#: Deadline of one serial write (accepted by and drained from the driver), s. At 460800 baud
#: the longest ScienceMode2 frame takes under 2 ms on the wire.
WRITE_TIMEOUT_S = 0.1

#: Default host dead-man time-out, s (the bridge passes its own, see bridge_node).
DEFAULT_HOST_DEADMAN_S = 1.2

#: Period of the transport's watch thread, s.
WATCH_PERIOD_S = 0.01

#: Interval between attempts to write an owed stop, s.
STOP_RETRY_S = 0.05

#: on_frame(direction, command_name, packet_number, raw_bytes, monotonic_ns)
FrameCallback = Callable[[int, str, int, bytes, int], None]


class TransportError(RuntimeError):
    """A transport could not be opened (reason in the message)."""


class TransportFault(RuntimeError):
    """A transport fault: ``code`` is a safety.FAULT_* value, the message the reason."""

    def __init__(self, code: int, reason: str):
        super().__init__(reason)
        self.code = code
        self.reason = reason


class Transport:
    """Interface of a stimulator transport (strategy)."""

    name = 'abstract'

    def open(self, config: sm2.ChannelListConfig) -> None:
        """Connect and initialise channel list mode; raise TransportError on failure."""
        raise NotImplementedError

    def update(self, pulses: Sequence[Tuple[int, int, int]]) -> None:
        """Start or update stimulation: (mode, pulse_width_us, current_ma) per active channel."""
        raise NotImplementedError

    def stop(self) -> None:
        """Stop stimulation (raise TransportFault when the device did not confirm)."""
        raise NotImplementedError

    def close(self) -> None:
        """Release the link (idempotent)."""
        raise NotImplementedError

    def fault(self) -> Optional[TransportFault]:
        """Return the latched fault, or None."""
        raise NotImplementedError

    def stop_best_effort(self) -> None:
        """Send a stop on whatever link remains, ignoring every failure (after a fault).

        The default sends a confirmed :meth:`stop` and ignores its fault.
        """
        try:
            self.stop()
        except (TransportFault, OSError):
            pass


class Link:
    """A byte link to a device."""

    def open(self) -> None:
        """Open the link (raise OSError or TransportError on failure)."""
        raise NotImplementedError

    def write(self, data: bytes) -> None:
        """Write all bytes (raise OSError when the device is gone)."""
        raise NotImplementedError

    def read(self, timeout_s: float) -> bytes:
        """Read what is available within the time-out (raise OSError when the device is gone)."""
        raise NotImplementedError

    def close(self) -> None:
        """Close (idempotent)."""
        raise NotImplementedError


def _output_queue_bytes(fd: int) -> int:
    """Return the bytes still queued for output in the tty driver (``TIOCOUTQ``)."""
    return struct.unpack('i', fcntl.ioctl(fd, termios.TIOCOUTQ, b'\0\0\0\0'))[0]


class SerialLink(Link):
    """ScienceMode2 serial link over pyserial (460800 baud, 8 data bits, even parity, 1 stop).

    The line settings are class attributes (``baud_rate``, ``parity``, ``stop_bits``,
    ``rtscts``; pyserial's values) so that another protocol's link only overrides them (see
    :class:`fes_stimulator_bridge.transport_sm1.ScienceMode1SerialLink`); opening, the bounded
    write, reading and closing are the same for every protocol.

    :meth:`write` does not use pyserial's ``Serial.write`` + ``flush``: ``Serial.write`` raises
    ``Write timeout`` after ``os.write`` has already taken every byte whenever the calling thread
    was not scheduled for longer than the time-out (a loaded machine, or another thread holding
    the GIL), and ``flush`` (``tcdrain``) blocks without any time-out. Here a write fails only
    when bytes are still not accepted by the driver, or still queued in it, at the deadline.

    Parameters
    ----------
    port : str
        Device path, e.g. ``/dev/ttyUSB0`` or a pty slave.
    write_timeout_s : float
        Deadline of one :meth:`write` (accepted and drained), s.
    clock : callable() -> float
        Monotonic clock, s.
    """

    #: Line settings (pyserial values: ``serial.PARITY_EVEN`` is 'E', ``STOPBITS_ONE`` is 1).
    baud_rate = sm2.BAUD_RATE
    parity = 'E'
    stop_bits = 1
    rtscts = False
    #: What to check is connected, named in the error of a failed open.
    device_name = 'device'

    def __init__(self, port: str, write_timeout_s: float = WRITE_TIMEOUT_S,
                 clock: Callable[[], float] = time.monotonic):
        if not write_timeout_s > 0.0:
            raise ValueError(f'write_timeout_s must be positive, got {write_timeout_s}')
        self.port = port
        self.write_timeout_s = write_timeout_s
        self._clock = clock
        self._serial = None

    def open(self) -> None:
        """Open the port."""
        import serial  # pyserial, imported here so the pure parts do not need it
        port = serial.Serial()
        port.port = self.port
        # Opened at 9600 baud first, then switched: a pty that a previous session left at
        # another setting (e.g. 460800 8E1) rejects pyserial's one-step configuration (EINVAL);
        # real ports accept both.
        port.baudrate = 9600
        port.bytesize = serial.EIGHTBITS
        port.parity = self.parity
        port.stopbits = self.stop_bits
        port.timeout = 0.02
        port.write_timeout = self.write_timeout_s  # unused: write() is our own
        port.rtscts = self.rtscts
        port.xonxoff = False
        try:
            port.open()
            port.baudrate = self.baud_rate
            port.reset_input_buffer()
        except (serial.SerialException, OSError, ValueError, termios.error) as exc:
            port.close()
            raise TransportError(f'cannot open serial port {self.port!r}: {exc}; check the '
                                 f'serial_port parameter and that the {self.device_name} is '
                                 f'connected')
        self._serial = port

    def write(self, data: bytes) -> None:
        """Write all bytes and wait until the driver has sent them, within the write time-out.

        Raises
        ------
        OSError
            When the port is closed or gone, or bytes are still unaccepted or queued in the
            driver when ``write_timeout_s`` has passed (a real write time-out).
        """
        if self._serial is None or not self._serial.is_open:
            raise OSError(f'write to {self.port} failed: port not open')
        fd = self._serial.fd
        deadline = self._clock() + self.write_timeout_s
        pending = memoryview(bytes(data))
        try:
            while pending:
                try:
                    pending = pending[os.write(fd, pending):]
                    continue
                except (BlockingIOError, InterruptedError):
                    pass
                # Not writable now: wait for room until the deadline. select() only reports
                # "not ready" once its time-out has run out, so this is a real time-out even
                # when this thread was descheduled for a while.
                _, ready, _ = select.select([], [fd], [], max(0.0, deadline - self._clock()))
                if not ready:
                    break
            # Bounded drain (tcdrain has no time-out): poll the driver's output queue. The
            # queue is read after the clock, so "queued at the deadline" is never stale.
            queued = 0
            while not pending:
                now = self._clock()
                queued = _output_queue_bytes(fd)
                if queued == 0:
                    return
                if now >= deadline:
                    break
                time.sleep(0.0002)
        except (OSError, ValueError) as exc:  # ValueError: select() on a closed descriptor
            raise OSError(f'write to {self.port} failed: {exc}')
        if pending:
            raise OSError(f'write to {self.port} timed out: {len(pending)} of {len(data)} bytes '
                          f'not accepted within {self.write_timeout_s * 1e3:.0f} ms')
        raise OSError(f'write to {self.port} timed out: {queued} bytes still queued in the '
                      f'driver after {self.write_timeout_s * 1e3:.0f} ms')

    def read(self, timeout_s: float) -> bytes:
        """Read available bytes (at least one, or none after the port's 20 ms time-out)."""
        import serial
        try:
            first = self._serial.read(1)
            if not first:
                return b''
            waiting = self._serial.in_waiting
            return first + (self._serial.read(waiting) if waiting else b'')
        except (serial.SerialException, OSError, AttributeError, TypeError) as exc:
            raise OSError(f'read from {self.port} failed: {exc}')

    def close(self) -> None:
        """Close the port."""
        if self._serial is not None:
            try:
                self._serial.close()
            except Exception:  # noqa: BLE001 - closing a vanished port may fail any way
                pass
            self._serial = None


class DeviceLink(Link):
    """In-process link to a :class:`RehaStim2Device` (the mock stimulator).

    Parameters
    ----------
    device : RehaStim2Device or None
        The device; a new one if None.
    """

    def __init__(self, device: Optional[RehaStim2Device] = None):
        self._rx = collections.deque()
        self._cond = threading.Condition()
        self._lock = threading.Lock()
        self.device = device or RehaStim2Device(self._deliver, time.monotonic())
        self.device._send = self._deliver
        self.unplugged = False

    def _deliver(self, data: bytes) -> None:
        with self._cond:
            self._rx.append(bytes(data))
            self._cond.notify_all()

    def open(self) -> None:
        """Open (fails when unplugged)."""
        if self.unplugged:
            raise TransportError('mock device is unplugged; plug it in (mock) and reset')

    def unplug(self) -> None:
        """Simulate a vanished device: every further read and write fails."""
        self.unplugged = True
        with self._cond:
            self._cond.notify_all()

    def write(self, data: bytes) -> None:
        """Hand the bytes to the device."""
        if self.unplugged:
            raise OSError('mock device unplugged')
        with self._lock:
            self.device.receive(data, time.monotonic())

    def read(self, timeout_s: float) -> bytes:
        """Return the device's output, advancing its clock."""
        if self.unplugged:
            raise OSError('mock device unplugged')
        with self._lock:
            self.device.poll(time.monotonic())
        with self._cond:
            if not self._rx:
                self._cond.wait(timeout_s)
            if self.unplugged:
                raise OSError('mock device unplugged')
            out = b''.join(self._rx)
            self._rx.clear()
        return out

    def close(self) -> None:
        """Nothing to release."""


class HostTransport(Transport):
    """What every protocol host here does alike over a :class:`Link` (template for subclasses).

    Shared: the first fault latches (:meth:`fault`; only closing and opening again clears it), a
    reader thread reads the link in a loop (a read error is a lost device; no byte the device
    sends and no error in parsing it ends the reader: a parsing error is a fault), a watch
    thread runs beside it, a write error is a lost device, :meth:`close` sends a stop when the
    protocol needs one (a confirmed stop, or one without waiting for its ack when already
    faulted), then stops the threads and closes the link; every frame is logged through
    ``on_frame``.

    The watch thread is the transport's own protection against a stalled caller, independent of
    the caller's timers and clock:

    - **host dead-man**: while the output is non-zero and no update came for
      ``host_deadman_s``, it latches a ``FAULT_DEADMAN_TIMEOUT`` fault, which sends a stop;
    - **stop until it is out**: after every fault a stop is sent on whatever link remains
      (without waiting for an ack); while none could be written, it is tried again every
      ``STOP_RETRY_S``;
    - the protocol's periodic work (``_periodic``: the ScienceMode2 keep-alive, which is sent
      only while the output is zero or the last update is younger than ``host_deadman_s``, so a
      stalled caller never keeps the device's own watchdog fed).

    Subclasses supply the protocol:

    - ``_process(data)``: parse the bytes of one read (reader thread);
    - ``_on_fault(code, first)``: wake the waiting caller after a fault;
    - ``_stop_without_ack()``: write a stop that does not wait for an ack (raise OSError when
      it could not be written);
    - ``_stop_needed_on_close()``: whether :meth:`close` must send a stop;
    - optional ``_periodic(now_s)`` (watch thread) and ``_on_close()`` (after the threads
      stopped, before the link closes).

    Shared for the protocols' acknowledgements: :meth:`_wait_for_ack` tells an ack that the
    device sent in time but a loaded host parsed late from one that did not come.

    Parameters
    ----------
    link : Link
        The byte link.
    name : str
        Transport name reported in the status.
    on_frame : FrameCallback or None
        Called for every frame written or read.
    ack_timeout_s : float
        Time-out of each acknowledgement, s.
    host_deadman_s : float
        The host dead-man time-out (see above), s.
    """

    def __init__(self, link: Link, name: str, on_frame: Optional[FrameCallback],
                 ack_timeout_s: float, host_deadman_s: float = DEFAULT_HOST_DEADMAN_S):
        if not host_deadman_s > 0.0:
            raise ValueError(f'host_deadman_s {host_deadman_s} must be positive')
        self.link = link
        self.name = name
        self.on_frame = on_frame
        self.ack_timeout_s = ack_timeout_s
        self.host_deadman_s = host_deadman_s
        self._last_update_s = 0.0
        # A stop is owed to the device: a fault happened and no stop could be written since.
        self._stop_owed = False
        self.stops_after_fault = 0
        self._cmd_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._write_lock = threading.Lock()
        self._fault: Optional[TransportFault] = None
        self._running = False
        self._opened = False
        self._stimulating = False
        self._threads: List[threading.Thread] = []
        # Monotonic time at which the reader's last completed pass started its read: every byte
        # that had arrived by then has been parsed and handled (acks set their events).
        self._reader_pass_s = 0.0
        self._reader_cond = threading.Condition()
        self.frames_sent = 0
        self.frames_acknowledged = 0
        self.frames_received = 0

    # -- protocol hooks -------------------------------------------------------------------------
    def _process(self, data: bytes) -> None:
        raise NotImplementedError

    def _on_fault(self, code: int, first: bool) -> None:
        raise NotImplementedError

    def _stop_without_ack(self) -> None:
        raise NotImplementedError

    def _stop_needed_on_close(self) -> bool:
        raise NotImplementedError

    def _on_close(self) -> None:
        """Run by :meth:`close` after the threads stopped, before the link is closed."""

    def _periodic(self, now_s: float) -> None:
        """Protocol work of the watch thread, every ``WATCH_PERIOD_S``."""

    # -- shared ---------------------------------------------------------------------------------
    def _emit_frame(self, direction: int, name: str, packet_number: int, raw: bytes) -> None:
        if self.on_frame is not None:
            self.on_frame(direction, name, packet_number, raw, time.monotonic_ns())

    def fault(self) -> Optional[TransportFault]:
        """Return the latched fault, or None."""
        return self._fault

    def _set_fault(self, code: int, reason: str) -> None:
        """Latch the first fault; wake the waiters (``_on_fault``) and send a stop."""
        with self._state_lock:
            first = self._fault is None
            if first:
                self._fault = TransportFault(code, reason)
                self._stop_owed = True
        with self._reader_cond:
            self._reader_cond.notify_all()
        self._on_fault(code, first)
        if first:
            self.stop_best_effort()

    def stop_best_effort(self) -> None:
        """Send a stop without waiting for its ack, on whatever link remains; never raises.

        Sent on every fault and by the bridge on every stop request while faulted. When it
        cannot be written (a write error or time-out, another write holding the link), it stays
        owed and the watch thread tries again every ``STOP_RETRY_S`` until one is written.
        """
        if not self._link_usable():
            return
        try:
            self._stop_without_ack()
        except OSError:
            with self._state_lock:
                self._stop_owed = True
            return
        with self._state_lock:
            self._stop_owed = False
        self._stimulating = False
        self.stops_after_fault += 1

    def _link_usable(self) -> bool:
        """Return whether the link is open (between a successful link open and close)."""
        return self._running

    def _watch(self) -> None:
        """Host dead-man, owed stops and the protocol's periodic work (see the class doc)."""
        last_retry_s = 0.0
        while self._running:
            time.sleep(WATCH_PERIOD_S)
            now = time.monotonic()
            if (self._opened and self._stimulating and self._fault is None
                    and now - self._last_update_s > self.host_deadman_s):
                self._set_fault(safety.FAULT_DEADMAN_TIMEOUT,
                                f'host dead-man: no update for more than '
                                f'{self.host_deadman_s * 1e3:.0f} ms while stimulating (the '
                                f'bridge stalled); stop sent, call the reset service')
            if self._stop_owed and now - last_retry_s >= STOP_RETRY_S:
                last_retry_s = now
                self.stop_best_effort()
            if self._fault is None:
                self._periodic(now)

    def _note_update(self, pulses: Sequence[Tuple[int, int, int]]) -> None:
        """Record an acknowledged update: its time and whether the output is non-zero."""
        self._last_update_s = time.monotonic()
        self._stimulating = any(pw > 0 and cur > 0 for _, pw, cur in pulses)

    def _fresh(self, now_s: float) -> bool:
        """Return whether the output is zero or the last update younger than the dead-man."""
        return not self._stimulating or now_s - self._last_update_s <= self.host_deadman_s

    def _reader_pass_done(self, started_s: float) -> None:
        """Record that every byte that had arrived by ``started_s`` has been handled."""
        with self._reader_cond:
            self._reader_pass_s = started_s
            self._reader_cond.notify_all()

    def _wait_for_ack(self, event: threading.Event) -> bool:
        """Wait ``ack_timeout_s`` for ``event`` (set by the reader on the ack); True if it came.

        The ack time-out measures the device, not this process: on a loaded host the reader
        thread may not have run for a while, leaving the ack unparsed in the driver's buffer.
        An ack missing at the deadline is waited for (at most ``READER_GRACE_S``) until the
        reader has completed a pass that started reading at or after the deadline; an ack
        still missing then did not arrive in time. A reader that does not complete such a pass
        within the grace is a missing ack too. False also when a fault latched meanwhile.
        """
        deadline_s = time.monotonic() + self.ack_timeout_s
        if event.wait(self.ack_timeout_s):
            return True
        with self._reader_cond:
            self._reader_cond.wait_for(
                lambda: (self._reader_pass_s >= deadline_s or event.is_set()
                         or self._fault is not None or not self._running),
                timeout=READER_GRACE_S)
        return event.is_set() and self._fault is None

    def _device_lost(self, exc: OSError) -> None:
        self._set_fault(safety.FAULT_DEVICE_LOST,
                        f'device lost: {exc}; reconnect it and call the reset service')

    def _reader(self) -> None:
        while self._running:
            started_s = time.monotonic()
            try:
                data = self.link.read(0.02)
            except OSError as exc:
                if self._running:
                    self._device_lost(exc)
                return
            if data:
                try:
                    self._process(data)
                except Exception as exc:  # noqa: BLE001 - no input may end the reader
                    self._set_fault(safety.FAULT_GARBAGE_RESPONSE,
                                    f'unintelligible data from the device ({type(exc).__name__}:'
                                    f' {exc}); stop sent, check the device, then reset')
            self._reader_pass_done(started_s)

    def _start_threads(self) -> None:
        """Start the reader thread and the watch thread."""
        self._running = True
        self._threads = [threading.Thread(target=self._reader, daemon=True,
                                          name=f'{self.name}-reader'),
                         threading.Thread(target=self._watch, daemon=True,
                                          name=f'{self.name}-watch')]
        for thread in self._threads:
            thread.start()

    def close(self) -> None:
        """Send a stop if the protocol needs one, stop the threads and close the link."""
        if self._opened and self._stop_needed_on_close():
            try:
                if self._fault is None:
                    self.stop()
                else:
                    self.stop_best_effort()
            except TransportFault:
                pass
        self._running = False
        self._opened = False
        for thread in self._threads:
            if thread is not threading.current_thread():
                thread.join(timeout=1.0)
        self._threads = []
        self._on_close()
        self.link.close()


class ScienceMode2Transport(HostTransport):
    """ScienceMode2 host over a :class:`Link` (see the module docstring).

    Parameters
    ----------
    link, name, on_frame
        As for :class:`HostTransport` (``on_frame`` runs in the caller's or the reader thread).
    ack_timeout_s : float
        Time-out of each acknowledgement, s (the document's MaxResponseTime is 0.1 s).
    init_timeout_s : float
        How long to wait for the device's Init when opening, s.
    keepalive_s : float
        Send Watchdog when nothing was sent for this long, s (<= half of 1.2 s); only while
        the output is zero or the last update is younger than ``host_deadman_s``.
    host_deadman_s : float
        Stop and fault when the output is non-zero and no update came for this long, s (see
        :class:`HostTransport`).
    """

    def __init__(self, link: Link, name: str, on_frame: Optional[FrameCallback] = None,
                 ack_timeout_s: float = sm2.MAX_RESPONSE_TIME_S, init_timeout_s: float = 2.0,
                 keepalive_s: float = 0.5, host_deadman_s: float = DEFAULT_HOST_DEADMAN_S):
        if keepalive_s > sm2.WATCHDOG_TIMEOUT_S / 2:
            raise ValueError(f'keepalive_s {keepalive_s} s exceeds half the device watchdog '
                             f'time-out ({sm2.WATCHDOG_TIMEOUT_S / 2} s)')
        super().__init__(link, name, on_frame, ack_timeout_s, host_deadman_s)
        self.init_timeout_s = init_timeout_s
        self.keepalive_s = keepalive_s
        self._pn = 0
        self._acks = {}
        self._ack_events = {}
        self._init_event = threading.Event()
        self._init_pn = 0
        self._last_tx_s = 0.0
        self._parser = sm2.FrameParser()
        self.device_version: Optional[int] = None
        self.keepalive_times: List[float] = []

    # -- helpers --------------------------------------------------------------------------------
    def _log(self, direction: int, raw: bytes, packet: Optional[sm2.Packet]) -> None:
        if packet is None:
            self._emit_frame(direction, 'Invalid', 0, raw)
        else:
            self._emit_frame(direction, packet.name, packet.packet_number, raw)

    def _on_fault(self, code: int, first: bool) -> None:
        """Wake every waiter (the base class then sends a stop)."""
        for event in list(self._ack_events.values()):
            event.set()
        self._init_event.set()

    def _stop_without_ack(self) -> None:
        """Write StopChannelListMode without waiting for its ack (OSError when not written).

        Sent after every fault (and by :meth:`close` while faulted): the device's 1.2 s
        watchdog would stop it too, but a device that can still hear us stops at once.
        """
        if not self._write_lock.acquire(timeout=STOP_LOCK_TIMEOUT_S):
            raise OSError('the link is held by another write')
        try:
            packet_number = self._pn
            self._pn = (self._pn + 1) & 0xFF
            frame = sm2.encode(packet_number, sm2.STOP_CHANNEL_LIST_MODE)
            self.link.write(frame)
            self.frames_sent += 1
            self._last_tx_s = time.monotonic()
        finally:
            self._write_lock.release()
        self._log(DIRECTION_TO_DEVICE, frame,
                  sm2.Packet(packet_number, sm2.STOP_CHANNEL_LIST_MODE, b''))

    def _stop_needed_on_close(self) -> bool:
        """Stop on close only while stimulating (the device's watchdog is the backstop)."""
        return self._stimulating

    def _write(self, command: int, data: bytes = b'', packet_number: Optional[int] = None
               ) -> int:
        if packet_number is None:
            packet_number = self._pn
            self._pn = (self._pn + 1) & 0xFF
        frame = sm2.encode(packet_number, command, data)
        failure = None
        with self._write_lock:
            try:
                self.link.write(frame)
                self._last_tx_s = time.monotonic()
                self.frames_sent += 1
            except OSError as exc:
                failure = exc
        if failure is not None:  # outside the write lock: the fault sends a stop
            self._device_lost(failure)
            raise self._fault
        self._log(DIRECTION_TO_DEVICE, frame, sm2.Packet(packet_number, command, data))
        return packet_number

    def _command(self, command: int, data: bytes = b'') -> sm2.Packet:
        """Send a command and wait for its ack (one outstanding command at a time)."""
        if self._fault is not None:
            raise self._fault
        with self._cmd_lock:
            event = threading.Event()
            pn = self._pn
            self._ack_events[pn] = event
            self._acks.pop(pn, None)
            try:
                self._write(command, data)
                if not self._wait_for_ack(event):
                    self._set_fault(safety.FAULT_NO_ACK,
                                    f'no {sm2.COMMAND_NAMES[sm2.ACK_OF[command]]} for packet '
                                    f'{pn} within {self.ack_timeout_s * 1e3:.0f} ms; '
                                    f'stimulation stopped, check the device and reset')
                if self._fault is not None:
                    raise self._fault
                packet = self._acks.pop(pn)
            finally:
                self._ack_events.pop(pn, None)
        if packet.command != sm2.ACK_OF[command]:
            self._set_fault(safety.FAULT_GARBAGE_RESPONSE,
                            f'packet {pn} answered with {packet.name}, expected '
                            f'{sm2.COMMAND_NAMES[sm2.ACK_OF[command]]}')
            raise self._fault
        if packet.result != sm2.RESULT_OK:
            result = packet.result
            self._set_fault(safety.FAULT_NEGATIVE_ACK,
                            f'{packet.name} result {result} '
                            f'({sm2.RESULT_NAMES.get(result, "unknown code")}); stimulation '
                            f'stopped, reset to retry')
            raise self._fault
        self.frames_acknowledged += 1
        return packet

    # -- threads --------------------------------------------------------------------------------
    def _process(self, data: bytes) -> None:
        garbage_before = self._parser.garbage_bytes
        for packet, raw, problem in self._parser.feed(data):
            self.frames_received += 1
            self._log(DIRECTION_FROM_DEVICE, raw, packet)
            if packet is None:
                self._set_fault(safety.FAULT_GARBAGE_RESPONSE,
                                f'invalid frame from the device ({problem}); check the '
                                f'cable and port, then reset')
                continue
            self._handle(packet)
        if self._parser.garbage_bytes > garbage_before:
            self._set_fault(safety.FAULT_GARBAGE_RESPONSE,
                            f'{self._parser.garbage_bytes - garbage_before} bytes outside '
                            f'any frame from the device (wrong port or baud rate?); reset '
                            f'after checking the connection')

    def _handle(self, packet: sm2.Packet) -> None:
        cmd = packet.command
        if cmd == sm2.INIT:
            self.device_version = packet.data[0] if packet.data else None
            try:
                self._write(sm2.INIT_ACK, bytes((sm2.RESULT_OK,)), packet.packet_number)
            except TransportFault:
                return
            if self._opened:
                self._set_fault(safety.FAULT_DEVICE_LOST,
                                'device sent Init again: it reset (watchdog or power); '
                                'stimulation stopped, call the reset service')
            self._init_event.set()
        elif cmd == sm2.STIMULATION_ERROR:
            error = packet.result
            code = {sm2.STIM_ERROR_EMERGENCY_SWITCH: safety.FAULT_DEVICE_EMERGENCY_STOP,
                    sm2.STIM_ERROR_ELECTRODE: safety.FAULT_ELECTRODE_ERROR}.get(
                        error, safety.FAULT_TRANSPORT_ERROR)
            self._set_fault(code, f'device StimulationError {error} '
                                  f'({sm2.STIM_ERROR_NAMES.get(error, "unknown")}); fix it, '
                                  f'then call the reset service')
        elif cmd == sm2.UNKNOWN_COMMAND:
            what = (f'command {packet.data[0]}' if packet.data
                    else 'a command (UnknownCommand without data)')
            self._set_fault(safety.FAULT_TRANSPORT_ERROR,
                            f'device did not know {what}; stop sent, check the protocol '
                            f'version of the device, then reset')
        elif packet.packet_number in self._ack_events:
            self._acks[packet.packet_number] = packet
            self._ack_events[packet.packet_number].set()
        # Any other packet (ActualValues of a MOTOmed, stale acks) is logged and ignored.

    def _periodic(self, now_s: float) -> None:
        """Keep-alive: Watchdog when nothing was sent for ``keepalive_s``, only while fresh."""
        if not self._opened or now_s - self._last_tx_s < self.keepalive_s:
            return
        if not self._fresh(now_s):
            return      # a stalled caller: let the host dead-man (and the device) stop it
        if self._cmd_lock.acquire(timeout=0.05):
            try:
                now_s = time.monotonic()
                if now_s - self._last_tx_s >= self.keepalive_s and self._fresh(now_s):
                    self._write(sm2.WATCHDOG)
                    self.keepalive_times.append(time.monotonic())
            except TransportFault:
                pass
            finally:
                self._cmd_lock.release()

    # -- interface ------------------------------------------------------------------------------
    def open(self, config: sm2.ChannelListConfig) -> None:
        """Handshake (Init/InitAck) and InitChannelListMode; raise TransportError on failure."""
        self.close()
        self._fault = None
        self._parser = sm2.FrameParser()
        self._init_event.clear()
        self.link.open()
        self._start_threads()
        if not self._init_event.wait(self.init_timeout_s) or self._fault is not None:
            reason = (self._fault.reason if self._fault else
                      f'no Init from the device within {self.init_timeout_s:.1f} s')
            self.close()
            raise TransportError(f'{self.name}: {reason}; check that the stimulator is on, in '
                                 f'ScienceMode2, and on this port')
        self._opened = True
        try:
            self._command(sm2.INIT_CHANNEL_LIST_MODE, config.data())
        except TransportFault as exc:
            self.close()
            raise TransportError(f'{self.name}: InitChannelListMode failed: {exc.reason}')

    def update(self, pulses: Sequence[Tuple[int, int, int]]) -> None:
        """Send StartChannelListMode with (mode, pulse_width_us, current_ma) per active channel."""
        data = bytearray()
        for mode, pulse_width_us, current_ma in pulses:
            sm2.start_channel_list_mode(0, [(mode, pulse_width_us, current_ma)])  # range check
            data += bytes((mode, pulse_width_us >> 8, pulse_width_us & 0xFF, current_ma))
        self._command(sm2.START_CHANNEL_LIST_MODE, bytes(data))
        self._note_update(pulses)

    def stop(self) -> None:
        """Send StopChannelListMode and wait for its ack."""
        self._stimulating = False
        self._command(sm2.STOP_CHANNEL_LIST_MODE)


def make_mock_transport(on_frame: Optional[FrameCallback] = None,
                        device_history: int = RECEIVED_HISTORY,
                        **kwargs) -> ScienceMode2Transport:
    """Build the ``mock`` transport: ScienceMode2 host talking to an in-process device model.

    The device is ``transport.link.device`` (inject faults there) and
    ``transport.link.unplug()`` makes it vanish; it keeps the newest ``device_history``
    packets it received (``device.received``).
    """
    device = RehaStim2Device(lambda data: None, time.monotonic(), history=device_history)
    return ScienceMode2Transport(DeviceLink(device), 'mock', on_frame, **kwargs)


def make_serial_transport(port: str, on_frame: Optional[FrameCallback] = None,
                          **kwargs) -> ScienceMode2Transport:
    """Build the ``serial`` transport: ScienceMode2 over pyserial on ``port``."""
    if not port:
        raise TransportError('serial transport needs the serial_port parameter (e.g. '
                             '/dev/ttyUSB0, or the pty path of the emulator)')
    return ScienceMode2Transport(SerialLink(port), 'serial_sciencemode2', on_frame, **kwargs)

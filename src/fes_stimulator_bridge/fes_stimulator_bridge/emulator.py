"""RehaStim2 emulator speaking ScienceMode2 over a pseudo-terminal (no hardware needed).

Command line (console script ``sciencemode2_emulator``, or ``python -m
fes_stimulator_bridge.emulator``)::

    sciencemode2_emulator [--link /tmp/rehastim2] [--fault FAULT --fault-after-s S]
                          [--vanish-after-s S] [--duration-s S] [--normal-priority]

The **first line on stdout is the pty slave path** (flushed at once); with ``--link PATH`` a
symbolic link PATH to the slave is also created (and removed at exit). Point the bridge's
``serial_port`` parameter at either. It runs until SIGINT/SIGTERM (or ``--duration-s``).
Faults: ``no_ack``, ``negative_ack``, ``garbage``, ``silent``, ``electrode_error``,
``emergency_stop`` (injected ``--fault-after-s`` seconds after start), and ``--vanish-after-s``
closes the pty as an unplugged USB cable would.

In-process::

    emu = Emulator(link_path=None)
    port = emu.start()          # pty slave path
    emu.inject('no_ack')        # thread-safe fault injection
    emu.vanish()                # device disappears
    emu.output_log              # every change of the output: (monotonic time, stimulating)
    emu.stop()
"""

import argparse
import os
import select
import signal
import sys
import threading
import time
import tty
from typing import List, Optional

from fes_common.realtime import EMULATOR_ABOVE_LOOP, priority_above_loop

from fes_stimulator_bridge import sciencemode2 as sm2
from fes_stimulator_bridge.device import FAULTS, RehaStim2Device


class Emulator:
    """A RehaStim2 on a pty, run by a background thread.

    The device model is built from the class attribute ``device_class`` (called with the send
    function and the start time); another device's emulator only overrides it.

    Parameters
    ----------
    link_path : str or None
        If given, a symbolic link to the pty slave is created there.
    """

    device_class = RehaStim2Device

    def __init__(self, link_path: Optional[str] = None):
        self.link_path = link_path
        self._master = None
        self._slave = None
        self.slave_path = ''
        self._lock = threading.Lock()
        self._running = False
        self._thread = None
        self.device = self.device_class(self._send, time.monotonic())
        self.rx_log: List[tuple] = []
        # Every change of the device's output: (monotonic time, stimulating), first the start.
        self.output_log: List[tuple] = [(time.monotonic(), False)]

    def _send(self, data: bytes) -> None:
        if self._master is None:
            return
        try:
            os.write(self._master, data)
        except OSError:
            pass

    def start(self) -> str:
        """Create the pty and start serving; returns the slave path."""
        self._master, self._slave = os.openpty()
        tty.setraw(self._master)
        tty.setraw(self._slave)
        self.slave_path = os.ttyname(self._slave)
        if self.link_path:
            if os.path.islink(self.link_path) or os.path.exists(self.link_path):
                os.unlink(self.link_path)
            os.symlink(self.slave_path, self.link_path)
        self._running = True
        self._thread = threading.Thread(target=self._serve, daemon=True, name='rehastim2-emu')
        self._thread.start()
        return self.slave_path

    def _serve(self) -> None:
        while self._running:
            master = self._master
            if master is None:
                return
            try:
                ready, _, _ = select.select([master], [], [], 0.01)
                data = os.read(master, 4096) if ready else b''
            except (OSError, ValueError):
                data = b''
                if not self._running:
                    return
            with self._lock:
                now = time.monotonic()
                if data:
                    self.rx_log.append((now, data))
                    self.device.receive(data, now)
                self.device.poll(now)
                stimulating = self.device.stimulating
                if stimulating != self.output_log[-1][1]:
                    self.output_log.append((now, stimulating))

    def stimulating_during(self, start_s: float, end_s: float) -> bool:
        """Return whether the output was on at any time within [start_s, end_s] (monotonic)."""
        with self._lock:
            log = list(self.output_log)
        at_start = [state for t, state in log if t <= start_s]
        return bool(at_start and at_start[-1]) or any(
            state for t, state in log if start_s <= t <= end_s)

    def last_off_s(self) -> Optional[float]:
        """Monotonic time the output last went off (None while it is on or never was on)."""
        with self._lock:
            t, state = self.output_log[-1]
            return None if state or len(self.output_log) == 1 else t

    def inject(self, fault: str, value: Optional[int] = None) -> None:
        """Inject a device fault (thread-safe); see :mod:`fes_stimulator_bridge.device`."""
        with self._lock:
            if value is None:
                self.device.inject(fault)
            else:
                self.device.inject(fault, value)

    def clear_faults(self) -> None:
        """Remove injected standing faults (thread-safe)."""
        with self._lock:
            self.device.clear_faults()

    def vanish(self) -> None:
        """Close the pty as if the USB cable were pulled."""
        self._running = False
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None

    def stop(self) -> None:
        """Stop serving, close the pty and remove the link."""
        self.vanish()
        if self.link_path and os.path.islink(self.link_path):
            os.unlink(self.link_path)


def raise_priority() -> str:
    """Give this process (and threads started later) a real-time or raised priority.

    A RehaStim2 has its own processor and answers within 100 ms whatever the PC does; an
    emulator sharing a loaded PC with the bridge and the rest of the loop may not be scheduled
    for longer than that, and its late answers then are (correctly) missing-ack faults of the
    bridge. Round-robin real-time at ``EMULATOR_ABOVE_LOOP`` (two) above the loop's priority
    (FES_LOOP_RT_PRIORITY, or an inherited real-time priority), one above the bridge's, else at
    the lowest one, if allowed; else nice -10; else unchanged. The emulator sleeps between
    packets, so this costs the other processes next to nothing.

    Returns
    -------
    str
        What was obtained, for the log.
    """
    try:
        # Above the loop's processes (they enter real-time at the asked priority once set up,
        # fes_common.realtime.loop_children_priority) and the bridge's; or, inherited (a
        # benchmark runs the loop at a real-time priority), above it, or a busy loop process at
        # the same priority holds a CPU for a whole 100 ms RR slice. Neither: the lowest.
        priority = priority_above_loop(EMULATOR_ABOVE_LOOP) or 1
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(priority))
        return f'real-time round robin, priority {priority}'
    except (OSError, AttributeError):
        pass
    try:
        os.nice(-10)
        return f'nice {os.nice(0)}'
    except OSError:
        return 'normal (no permission to raise it)'


def run_script(emu, args, stop, on_tick=None):
    """Serve until ``stop`` is set, applying the command line's scripted faults.

    Shared by the emulators' command lines: ``--fault`` after ``--fault-after-s``,
    ``--vanish-after-s``, ``--duration-s``; ``on_tick(elapsed_s)`` runs every 10 ms.
    The emulator is stopped at the end.
    """
    start = time.monotonic()
    fault_pending = args.fault is not None
    vanish_after_s = args.vanish_after_s
    try:
        while not stop.is_set():
            elapsed = time.monotonic() - start
            if on_tick is not None:
                on_tick(elapsed)
            if fault_pending and elapsed >= args.fault_after_s:
                emu.inject(args.fault)
                fault_pending = False
                print(f'injected {args.fault}', file=sys.stderr, flush=True)
            if vanish_after_s is not None and elapsed >= vanish_after_s:
                emu.vanish()
                print('vanished', file=sys.stderr, flush=True)
                vanish_after_s = None
            if args.duration_s is not None and elapsed >= args.duration_s:
                break
            stop.wait(0.01)
    finally:
        emu.stop()


def argument_parser(description: str, faults) -> argparse.ArgumentParser:
    """Return the options both emulators' command lines share (``--link``, faults, times).

    Parameters
    ----------
    description : str
        The command line's description.
    faults : sequence of str
        The choices of ``--fault`` (what the emulated device can do wrong).
    """
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument('--link', help='create a symbolic link to the pty slave here')
    parser.add_argument('--fault', choices=faults, help='fault to inject')
    parser.add_argument('--fault-after-s', type=float, default=0.0,
                        help='seconds after start to inject --fault (default 0)')
    parser.add_argument('--vanish-after-s', type=float, default=None,
                        help='close the pty after this many seconds (the device disappears '
                             'like an unplugged cable)')
    parser.add_argument('--duration-s', type=float, default=None,
                        help='exit after this many seconds')
    return parser


def parse_arguments(parser: argparse.ArgumentParser, argv: Optional[List[str]]):
    """Parse and check the command line (exit status 2 with the reason on a bad value)."""
    args = parser.parse_args(argv)
    if args.fault_after_s < 0:
        parser.error('--fault-after-s must not be negative')
    return args


def serve_command_line(emu, args, on_tick=None) -> int:
    """Start ``emu`` on its pty, print the slave path, serve the script until SIGINT/SIGTERM.

    Returns
    -------
    int
        The exit status: 0, or 1 when the pty or the link cannot be created.
    """
    stop = threading.Event()

    def _on_signal(signum, frame):
        stop.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    try:
        path = emu.start()
    except OSError as exc:
        print(f'cannot create the pty or link: {exc}', file=sys.stderr)
        return 1
    print(path, flush=True)
    run_script(emu, args, stop, on_tick)
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    """Run the emulator until SIGINT/SIGTERM; print the pty slave path first."""
    parser = argument_parser('RehaStim2 ScienceMode2 emulator on a pty', FAULTS)
    parser.add_argument('--normal-priority', action='store_true',
                        help='do not raise the scheduling priority (see raise_priority)')
    args = parse_arguments(parser, argv)
    if not args.normal_priority:
        print(f'scheduling: {raise_priority()}', file=sys.stderr, flush=True)
    emu = Emulator(args.link)
    state = {'stimulating': False, 'watchdog_count': 0}

    def report_output(elapsed):
        # Report every change of the device's output (the run's log shows when it stopped).
        with emu._lock:
            stimulating = emu.device.stimulating
            expirations = emu.device.watchdog_expirations
        if expirations != state['watchdog_count']:
            state['watchdog_count'] = expirations
            print(f'{elapsed:.3f} s: watchdog expired (no valid packet for '
                  f'{sm2.WATCHDOG_TIMEOUT_S:.1f} s)', file=sys.stderr, flush=True)
        if stimulating != state['stimulating']:
            state['stimulating'] = stimulating
            print(f'{elapsed:.3f} s: stimulation {"on" if stimulating else "off"}',
                  file=sys.stderr, flush=True)

    return serve_command_line(emu, args, report_output)


if __name__ == '__main__':
    sys.exit(main())

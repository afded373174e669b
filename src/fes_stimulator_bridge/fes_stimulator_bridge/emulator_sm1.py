"""RehaStim (ScienceMode1) device model and its emulator over a pseudo-terminal.

:class:`RehaStimDevice` is pure (no I/O, no threads): it parses the host's bit-packed commands,
answers each with the one-byte acknowledgement of section 5.7 (OK, or error for a corrupted
frame, a value out of range, an infeasible timing or a command in the wrong state) and keeps the
last channel list update running until a stop - the real device has no watchdog, and neither has
the model. Injectable faults: ``no_ack``, ``negative_ack``, ``garbage`` (answers random bytes),
``silent`` (nothing processed, nothing answered).

Command line (``python -m fes_stimulator_bridge.emulator_sm1``)::

    python -m fes_stimulator_bridge.emulator_sm1 [--link /tmp/rehastim] [--fault FAULT
        --fault-after-s S] [--vanish-after-s S] [--duration-s S]

The first line on stdout is the pty slave path; point the bridge at it with
``transport:=serial_sciencemode1 serial_port:=<path>``. In-process: ``Sm1Emulator`` has the
interface of :class:`fes_stimulator_bridge.emulator.Emulator` (``start``, ``inject``,
``clear_faults``, ``vanish``, ``stop``, ``device``).
"""

import random
import sys
from typing import Callable, List, Optional, Tuple

from fes_stimulator_bridge import sciencemode1 as sm1
from fes_stimulator_bridge.device import RECEIVED_HISTORY, ReceivedHistory
from fes_stimulator_bridge.emulator import (argument_parser, Emulator, parse_arguments,
                                            serve_command_line)

FAULTS = ('no_ack', 'negative_ack', 'garbage', 'silent')


class RehaStimDevice:
    """State machine of a RehaStim in ScienceMode (protocol of 2009).

    Parameters
    ----------
    send : callable(bytes)
        Called with every byte the device sends to the PC.
    now_s : float
        Initial time, s.
    history : int
        Valid commands kept in :attr:`received` (a
        :class:`fes_stimulator_bridge.device.ReceivedHistory`), the newest.
    """

    def __init__(self, send: Callable[[bytes], None], now_s: float = 0.0,
                 history: int = RECEIVED_HISTORY):
        self._send = send
        self._parser = sm1.FrameParser()
        self.init: Optional[sm1.InitParams] = None
        self.running = False
        self.pulses: List[Tuple[int, int, int]] = []
        self.single_pulses: List[Tuple[float, Tuple[int, int, int]]] = []
        self.faults = {}
        self.received = ReceivedHistory(history)
        self.errors: List[Tuple[float, str]] = []
        self.last_rx_s = now_s

    # -- fault injection ------------------------------------------------------------------------
    def inject(self, fault: str, value: int = 0, now_s: float = 0.0) -> None:
        """Inject a standing fault (see the module docstring)."""
        if fault not in FAULTS:
            raise ValueError(f'unknown fault {fault!r}; choose one of {", ".join(FAULTS)}')
        self.faults[fault] = value

    def clear_faults(self) -> None:
        """Remove all injected faults."""
        self.faults.clear()

    @property
    def stimulating(self) -> bool:
        """True when the channel list runs with a non-zero pulse on some channel."""
        return self.running and any(pw > 0 and cur > 0 for _, pw, cur in self.pulses)

    # -- protocol -------------------------------------------------------------------------------
    def poll(self, now_s: float) -> None:
        """Advance time: nothing happens (the RehaStim has no watchdog)."""

    def _answer(self, ident: int, ok: bool) -> None:
        if 'no_ack' in self.faults:
            return
        if 'garbage' in self.faults:
            self._send(bytes((random.getrandbits(8) | 0x3E,)))   # never a valid ack
            return
        if 'negative_ack' in self.faults:
            ok = False
        self._send(sm1.ack(ident, ok))

    def receive(self, data: bytes, now_s: float) -> None:
        """Process bytes received from the PC."""
        for command, raw, problem in self._parser.feed(data):
            if 'silent' in self.faults:
                continue
            self.last_rx_s = now_s
            if command is None:
                self.errors.append((now_s, problem))
                if raw and raw[0] & sm1.START_BIT:
                    self._answer(sm1.ident_of(raw[0]), False)
                continue
            self.received.append((now_s, command))
            problem = self._handle(command, now_s)
            if problem:
                self.errors.append((now_s, problem))
            self._answer(command.ident, problem is None)

    def _handle(self, command: sm1.Command, now_s: float) -> Optional[str]:
        if command.ident == sm1.IDENT_INIT:
            if self.running:
                return 'init while the channel list runs (stop it first)'
            params = command.init
            problem = sm1.timing_problem(sm1.main_period_s(params.main_time),
                                         sm1.group_time_s(params.group_time),
                                         [sm1.PULSE_SINGLE], params.active_channels)
            if problem:
                return problem
            self.init = params
            self._parser.active_channels = len(params.active_channels)
            return None
        if command.ident == sm1.IDENT_UPDATE:
            if self.init is None:
                return 'update before init'
            problem = sm1.timing_problem(sm1.main_period_s(self.init.main_time),
                                         sm1.group_time_s(self.init.group_time),
                                         [m for m, _, _ in command.pulses],
                                         self.init.active_channels)
            if problem:
                return problem
            self.pulses = list(command.pulses)
            self.running = True
            return None
        if command.ident == sm1.IDENT_STOP:
            self.running = False
            self.pulses = []
            self.init = None
            self._parser.active_channels = None
            return None
        if self.running:
            return 'single pulse while the channel list runs'
        self.single_pulses.append((now_s, command.single))
        return None


class Sm1Emulator(Emulator):
    """A RehaStim on a pty: the RehaStim2 :class:`Emulator` serving a :class:`RehaStimDevice`.

    Same interface and parameter (``link_path``) as :class:`Emulator`.
    """

    device_class = RehaStimDevice


def main(argv: Optional[List[str]] = None) -> int:
    """Run the emulator until SIGINT/SIGTERM; print the pty slave path first."""
    parser = argument_parser('RehaStim ScienceMode1 emulator on a pty', FAULTS)
    args = parse_arguments(parser, argv)
    return serve_command_line(Sm1Emulator(args.link), args)


if __name__ == '__main__':
    sys.exit(main())

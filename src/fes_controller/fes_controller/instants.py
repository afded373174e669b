"""Control instants from the leg states' stamps (pure, no rclpy).

The plant publishes its state faster than the controller steps (100 Hz against a 20 ms step in
the parameter files). :class:`ControlInstants` says which state starts a step and how many
steps passed since the last one, from the stamps alone:

- a state starts a step when it is stamped at least one step, less half the plant's sample
  spacing, after the state of the last step (or before it: the stamps went back). The steps are
  then one step apart whatever the phase of the plant's samples, and the sample after the
  one that is due never takes its place;
- the sample spacing is the median of the last :data:`SPACING_SAMPLES` positive gaps between
  stamps (one step until two states were seen: half a step then, as rounding decided before);
- the steps that passed are the gap to the last step's stamp in steps, rounded (half up); a
  state that would not start a step is 0 steps on (the timer, stepping when the plant falls
  silent, then repeats the instant's command instead of pushing a new one).

Before, a grid of ``step_s`` from the trial start decided by rounding: the plant's 100 Hz states
fell on the grid and half-way between its instants (its timer runs from its own start), and
their jitter of about 1 ms put a half-way state on either side. In a 12 s run of the loop
benchmark 28 of 600 steps came 10 or 30 ms after the one before, each pushed into the delay
buffer and the warm start as a whole step.
"""

import collections
import math
from typing import Optional

#: Positive stamp gaps the sample spacing is the median of.
SPACING_SAMPLES = 16


class ControlInstants:
    """Which leg states start a control step (see the module docstring).

    Parameters
    ----------
    step_s : float
        The control step, s.
    """

    def __init__(self, step_s: float):
        if not (math.isfinite(step_s) and step_s > 0.0):
            raise ValueError(f'step_s {step_s} must be a positive finite time')
        self.step_s = float(step_s)
        self._gaps = collections.deque(maxlen=SPACING_SAMPLES)
        self._last_state_s: Optional[float] = None
        self._woken_s: Optional[float] = None
        self.served_s: Optional[float] = None

    @property
    def sample_spacing_s(self) -> float:
        """The plant's sample spacing, s: the median recent gap, at most one step."""
        if not self._gaps:
            return self.step_s
        gaps = sorted(self._gaps)
        return min(gaps[len(gaps) // 2], self.step_s)

    @property
    def min_spacing_s(self) -> float:
        """Least time from the last step's state to the state of the next step, s."""
        return self.step_s - 0.5 * self.sample_spacing_s

    def observe(self, stamp_s: float) -> None:
        """Note a leg state's stamp (every state, before :meth:`wakes`)."""
        if self._last_state_s is not None and stamp_s > self._last_state_s:
            self._gaps.append(stamp_s - self._last_state_s)
        self._last_state_s = stamp_s

    def wakes(self, stamp_s: float) -> bool:
        """Whether the state stamped ``stamp_s`` starts a step (each state wakes at most once)."""
        last = self._woken_s
        if last is not None and 0.0 <= stamp_s - last < self.min_spacing_s:
            return False
        self._woken_s = stamp_s
        return True

    def steps_since_served(self, stamp_s: float) -> Optional[int]:
        """Return the steps from the last served state to ``stamp_s`` (None before the first).

        A state that would not wake (:meth:`wakes`: less than :attr:`min_spacing_s` after the
        served one) is 0 steps on: the same instant, as the timer finds it when the plant
        falls silent right after it.
        """
        if self.served_s is None:
            return None
        elapsed = stamp_s - self.served_s
        if 0.0 <= elapsed < self.min_spacing_s:
            return 0
        steps = int(math.floor(elapsed / self.step_s + 0.5))
        return max(steps, 1) if elapsed > 0.0 else steps

    def serve(self, stamp_s: float) -> None:
        """Note that a step was solved on the state stamped ``stamp_s``."""
        self.served_s = stamp_s

    def reset(self) -> None:
        """Forget the last served step (a new trial, a zero hold); the next step counts no gap.

        The last wake and the sample spacing are kept: a state within one step of the last
        wake still starts no step (as the grid's woken slot outlived a reset before).
        """
        self.served_s = None

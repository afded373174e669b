"""Control instants from the leg states' stamps (fes_controller.instants, pure)."""

import numpy as np
import pytest

from fes_controller.instants import ControlInstants

STEP_S = 0.02


def _woken(stamps, instants=None):
    instants = instants or ControlInstants(STEP_S)
    out = []
    for stamp in stamps:
        instants.observe(stamp)
        if instants.wakes(stamp):
            gap = instants.steps_since_served(stamp)
            instants.serve(stamp)
            out.append((stamp, gap))
    return out


@pytest.mark.parametrize('phase_s', [0.0, 0.0025, 0.005, 0.0075, 0.01])
def test_100_hz_states_with_jitter_give_steps_one_step_apart_at_any_phase(phase_s):
    """The old grid rounding put a half-way state on either side: steps 10 or 30 ms apart."""
    rng = np.random.default_rng(7)
    stamps = phase_s + 0.01 * np.arange(400) + rng.uniform(-0.001, 0.001, 400)
    woken = _woken(stamps)
    spacing = np.diff([s for s, _ in woken])
    assert np.all(np.abs(spacing - STEP_S) <= 0.0021), sorted(spacing)[:3]
    assert [gap for _, gap in woken[1:]] == [1] * (len(woken) - 1)
    assert len(woken) in (199, 200, 201)


def test_grid_rounding_would_have_made_irregular_steps_on_the_same_stamps():
    """The defect the class removes, shown on the stamps of the test above (phase 0)."""
    rng = np.random.default_rng(7)
    stamps = 0.01 * np.arange(400) + rng.uniform(-0.001, 0.001, 400)
    slots, woken = set(), []
    for stamp in stamps:
        slot = int(round(stamp / STEP_S))
        if slot not in slots:
            slots.add(slot)
            woken.append(stamp)
    spacing = np.round(np.diff(woken) * 1e3)
    assert np.any(spacing <= 11) and np.any(spacing >= 29)


def test_states_at_the_step_rate_each_start_a_step_and_1_khz_states_every_twentieth():
    assert len(_woken(0.02 * np.arange(50) + 0.0003)) == 50
    woken = _woken(0.001 * np.arange(1000))
    spacing = np.diff([s for s, _ in woken])
    assert np.allclose(spacing, STEP_S)


def test_a_gap_in_the_states_counts_the_steps_that_passed():
    instants = ControlInstants(STEP_S)
    stamps = list(0.01 * np.arange(20)) + list(0.48 + 0.01 * np.arange(10))   # 300 ms stall
    woken = _woken(stamps, instants)
    gaps = [gap for _, gap in woken]
    assert gaps[0] is None and 15 in gaps and all(g == 1 for g in gaps[1:] if g != 15)
    assert instants.sample_spacing_s == pytest.approx(0.01)


def test_stamps_going_back_start_a_step_and_reset_forgets_the_last_one():
    instants = ControlInstants(STEP_S)
    _woken([1.0, 1.01, 1.02], instants)
    instants.observe(0.5)
    assert instants.wakes(0.5)                     # a new timeline
    assert instants.steps_since_served(0.5) < 0    # the caller's jump rule takes it
    instants.serve(0.5)
    instants.reset()
    assert instants.steps_since_served(0.5) is None
    assert instants.sample_spacing_s == pytest.approx(0.01)   # the plant's rate is kept
    instants.observe(0.51)
    assert not instants.wakes(0.51)                # the last wake outlives a reset
    instants.observe(0.52)
    assert instants.wakes(0.52)


def test_a_state_that_does_not_wake_is_the_same_instant_for_the_timer():
    """The timer steps on the newest state when the plant falls silent: no new step then.

    Rounding its 11.5 ms to one step pushed a second command for the instant (the node's
    test of the delivered stimulation caught it in a whole-suite run).
    """
    instants = ControlInstants(STEP_S)
    _woken(0.0115 * np.arange(30), instants)
    served = instants.served_s
    later = served + 0.0115
    instants.observe(later)
    assert not instants.wakes(later)
    assert instants.steps_since_served(later) == 0
    assert instants.steps_since_served(served + 0.0175) == 1    # past min_spacing_s
    assert instants.steps_since_served(served - 0.005) == 0     # just before: the same instant


def test_a_bad_step_is_refused():
    for bad in (0.0, -0.02, float('nan')):
        with pytest.raises(ValueError, match='step_s'):
            ControlInstants(bad)

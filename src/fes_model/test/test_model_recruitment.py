"""Recruitment curve and its exact inverse (used by the stimulator bridge)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from fes_model.profile import load_profile, profile_with_overrides
from fes_model.recruitment import excitation_from_stimulation, stimulation_from_excitation

PROFILE = load_profile('able_bodied')
CURRENT = profile_with_overrides(PROFILE, {
    f'muscles.{m.name}.recruitment.modulation': 'current' for m in PROFILE.muscles})


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4))
def test_round_trip_pulse_width(u):
    pw, cur = stimulation_from_excitation(u, PROFILE)
    back = excitation_from_stimulation(pw, cur, 33.0, PROFILE)
    assert np.allclose(back, u, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4))
def test_round_trip_current(u):
    pw, cur = stimulation_from_excitation(u, CURRENT)
    back = excitation_from_stimulation(pw, cur, 33.0, CURRENT)
    assert np.allclose(back, u, atol=1e-12)
    for i, value in enumerate(u):
        if value > 0:
            assert pw[i] == CURRENT.muscles[i].recruitment.pulse_width_us


def test_zero_excitation_is_no_pulse():
    pw, cur = stimulation_from_excitation(np.zeros(4), PROFILE)
    assert np.all(pw == 0.0) and np.all(cur == 0.0)
    assert stimulation_from_excitation(0.0, PROFILE.muscles[0].recruitment) == (0.0, 0.0)


def test_threshold_and_saturation():
    cal = PROFILE.muscles[0].recruitment
    mid = 0.5 * (cal.threshold_us + cal.saturation_us)
    assert excitation_from_stimulation(cal.threshold_us, cal.current_ma, 33, cal) == 0.0
    assert excitation_from_stimulation(cal.saturation_us, cal.current_ma, 33, cal) == 1.0
    assert excitation_from_stimulation(500.0, cal.current_ma, 33, cal) == 1.0
    assert excitation_from_stimulation(mid, cal.current_ma, 33, cal) == pytest.approx(0.5)
    # Pulse charge: half the current needs twice the pulse width for the same excitation.
    assert excitation_from_stimulation(2 * mid, 0.5 * cal.current_ma, 33, cal) == \
        pytest.approx(0.5)
    pw, cur = stimulation_from_excitation(0.25, cal)
    assert cur == cal.current_ma
    assert pw == pytest.approx(cal.threshold_us + 0.25 * (cal.saturation_us - cal.threshold_us))


def test_no_frequency_or_nan_is_no_excitation():
    cal = PROFILE.muscles[0].recruitment
    assert excitation_from_stimulation(300.0, 60.0, 0.0, cal) == 0.0
    assert excitation_from_stimulation(math.nan, 60.0, 33.0, cal) == 0.0
    pw, cur = stimulation_from_excitation([math.nan, -1.0, 2.0, 0.5], PROFILE)
    assert pw[0] == 0.0 and pw[1] == 0.0
    assert pw[2] == PROFILE.muscles[2].recruitment.saturation_us


def test_calibration_count_must_match():
    with pytest.raises(ValueError, match='calibrations for'):
        excitation_from_stimulation([1, 2, 3], [1, 2, 3], 33, PROFILE)

"""Isokinetic test simulated through the Plant (dynamometer mode): torque-velocity recovered.

Tolerances (stated): with 0.3 deg angle, 0.03 rad/s velocity and 0.5 N m torque noise at
240 Hz and the strength/shape from an isometric test as prior - b1 within 2 %, max_factor
within 0.02, strength scale within 1 % of 1. With the population prior (wrong strength and
shape) b1 within 10 % and a warning naming the isometric test. The reported intervals ignore
the noise of the measured angle in f(phi) (errors in variables), so coverage of the true value
is not claimed.
"""

import warnings

import numpy as np
import pytest

from fes_model.conventions import KNEE_EXTENSOR
from fes_model.identification.examples import TRUE_OVERRIDES
from fes_model.identification.fitting import IdentificationError, NotIdentifiableWarning
from fes_model.identification.isokinetic import identify_isokinetic
from fes_model.identification.recording import Recording, StimulationRecord
from fes_model.identification.simulate import (isokinetic_protocol, simulate_isokinetic,
                                               simulate_isometric)
from fes_model.plant import Plant
from fes_model.profile import profile_with_overrides

KEY = 'muscles.knee_extensor.torque_velocity'
B1 = TRUE_OVERRIDES[f'{KEY}.b1_s_per_rad']
MAX_FACTOR = TRUE_OVERRIDES[f'{KEY}.max_factor']


@pytest.fixture(scope='module')
def plant(truth):
    return Plant(truth)


@pytest.fixture(scope='module')
def isometric_prior(prior, truth):
    """The prior after an isometric test: the true strength and torque-angle shape."""
    m = truth.muscles[KNEE_EXTENSOR]
    base = 'muscles.knee_extensor'
    return profile_with_overrides(prior, {
        f'{base}.max_torque_nm': m.max_torque_nm, f'{base}.torque_angle.a0': m.a0,
        f'{base}.torque_angle.a1_per_rad': m.a1_per_rad,
        f'{base}.torque_angle.a2_per_rad2': m.a2_per_rad2})


@pytest.fixture(scope='module')
def recording(truth, plant):
    return simulate_isokinetic(truth, KNEE_EXTENSOR, seed=40, plant=plant)


def test_true_values_differ_from_the_prior(prior):
    m = prior.muscles[KNEE_EXTENSOR]
    assert abs(m.b1_s_per_rad - B1) > 0.05 and abs(m.max_factor - MAX_FACTOR) > 0.05


@pytest.mark.parametrize('seed', [41, 42])
def test_isokinetic_recovers_slope_and_eccentric_bound(truth, plant, isometric_prior, seed):
    rec = simulate_isokinetic(truth, KNEE_EXTENSOR, seed=seed, plant=plant)
    with warnings.catch_warnings():
        warnings.simplefilter('error', NotIdentifiableWarning)
        res = identify_isokinetic(rec, isometric_prior)
    assert res.value(f'{KEY}.b1_s_per_rad') == pytest.approx(B1, rel=0.02)
    assert res.value(f'{KEY}.max_factor') == pytest.approx(MAX_FACTOR, abs=0.02)
    assert res.value('knee_extensor.strength_scale') == pytest.approx(1.0, abs=0.01)
    assert res.r_squared > 0.99
    assert not res.not_identifiable and not res.warnings
    assert res.extra['shortening_speeds_rad_s'][-1] == pytest.approx(3.0, rel=0.05)
    assert res.extra['shortening_speeds_rad_s'][0] < 0.0  # eccentric sweeps used


def test_population_prior_still_gives_the_slope_and_warns(recording, prior):
    res = identify_isokinetic(recording, prior)
    assert res.value(f'{KEY}.b1_s_per_rad') == pytest.approx(B1, rel=0.1)
    assert any('isometric test' in w for w in res.warnings)


def test_slow_sweeps_leave_b1_not_identifiable(truth, plant, isometric_prior):
    protocol = isokinetic_protocol(KNEE_EXTENSOR, speeds_rad_s=(0.25, 0.35))
    rec = simulate_isokinetic(truth, KNEE_EXTENSOR, protocol=protocol, seed=43, plant=plant)
    with pytest.warns(NotIdentifiableWarning, match='b1_s_per_rad is not identifiable'):
        res = identify_isokinetic(rec, isometric_prior)
    assert f'{KEY}.b1_s_per_rad' in res.not_identifiable
    assert 'sweep faster' in res.estimates[f'{KEY}.b1_s_per_rad'].reason


def test_slow_eccentric_sweeps_leave_max_factor_not_identifiable(truth, plant,
                                                                 isometric_prior):
    # Lengthening at <= 1 rad/s never reaches the plateau at (1.4 - 1) / 0.22 = 1.8 rad/s.
    protocol = isokinetic_protocol(KNEE_EXTENSOR, speeds_rad_s=(0.5, 1.0))
    rec = simulate_isokinetic(truth, KNEE_EXTENSOR, protocol=protocol, seed=44, plant=plant)
    with pytest.warns(NotIdentifiableWarning, match='max_factor is not identifiable'):
        res = identify_isokinetic(rec, isometric_prior)
    assert res.not_identifiable == [f'{KEY}.max_factor']
    assert 'eccentric plateau' in res.estimates[f'{KEY}.max_factor'].reason
    assert res.value(f'{KEY}.b1_s_per_rad') == pytest.approx(B1, rel=0.03)


def test_concentric_only_fits_b1_and_names_max_factor(truth, plant, isometric_prior):
    protocol = isokinetic_protocol(KNEE_EXTENSOR, speeds_rad_s=(1.0, 2.0), eccentric=False)
    rec = simulate_isokinetic(truth, KNEE_EXTENSOR, protocol=protocol, seed=45, plant=plant)
    with pytest.warns(NotIdentifiableWarning, match='no lengthening'):
        res = identify_isokinetic(rec, isometric_prior)
    assert f'{KEY}.max_factor' not in res.estimates
    assert res.value(f'{KEY}.b1_s_per_rad') == pytest.approx(B1, rel=0.03)


def test_every_sweep_stimulated_is_an_error_naming_the_passive_sweep(recording, prior):
    stim = recording.stimulation
    pw = stim.pulse_width_us.copy()
    pw[:, KNEE_EXTENSOR] = 500.0  # stimulated throughout: no passive reference
    cur = np.where(pw > 0.0, stim.current_ma.max(), 0.0)
    rec = Recording(recording.time_s, recording.hip_angle, recording.hip_velocity,
                    recording.knee_angle, recording.knee_velocity,
                    hip_torque=recording.hip_torque, knee_torque=recording.knee_torque,
                    stimulation=StimulationRecord(stim.time_s, pw, cur, stim.frequency_hz))
    with pytest.raises(IdentificationError, match='no passive sweep'):
        identify_isokinetic(rec, prior)


def test_missing_torque_stimulation_or_motion_are_errors(recording, prior, truth, plant):
    r = recording
    no_torque = Recording(r.time_s, r.hip_angle, r.hip_velocity, r.knee_angle, r.knee_velocity,
                          stimulation=r.stimulation)
    with pytest.raises(IdentificationError, match='knee_net_torque_nm'):
        identify_isokinetic(no_torque, prior)
    no_stim = Recording(r.time_s, r.hip_angle, r.hip_velocity, r.knee_angle, r.knee_velocity,
                        hip_torque=r.hip_torque, knee_torque=r.knee_torque)
    with pytest.raises(IdentificationError, match='/fes/stimulation/delivered'):
        identify_isokinetic(no_stim, prior)
    still = simulate_isometric(truth, KNEE_EXTENSOR, (0.5, 1.0), seed=46, plant=plant)
    with pytest.raises(IdentificationError, match='no stimulated constant-velocity sweep'):
        identify_isokinetic(still, prior)

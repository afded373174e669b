"""Each test kind simulated with known parameters and noise: parameters recovered.

Tolerances (stated): pendulum with 0.3 deg / 0.03 rad/s noise at 240 Hz - hip coefficients
and both dampings within 10 %, knee amplitudes within 15 %, passive knee and hip moment over
the swept range within 0.5 N m RMS; isometric with 0.5 N m torque noise - peak torque within
1 %, torque-angle coefficients within 0.02; ramps/steps - pole within 3 %, delay within 3 ms,
threshold and saturation within 5 us. And the true value lies in the reported 95 % interval
for the parameters that carry no model error.
"""

import warnings

import numpy as np
import pytest

from fes_model.conventions import KNEE_EXTENSOR
from fes_model.identification.activation import identify_activation
from fes_model.identification.examples import ISOMETRIC_ANGLES_RAD, TRUE_OVERRIDES
from fes_model.identification.fitting import IdentificationError, NotIdentifiableWarning
from fes_model.identification.isometric import identify_isometric
from fes_model.identification.pendulum import identify_pendulum, passive_moment, PASSIVE_KEYS
from fes_model.identification.recording import Recording, StimulationRecord
from fes_model.identification.simulate import (ramp_step_protocol, simulate_isometric,
                                               simulate_pendulum, simulate_stimulation_test)


@pytest.fixture(scope='module')
def pendulum_fit(prior, truth):
    rec = simulate_pendulum(truth, hip_angle0_rad=0.9, seed=11)
    with warnings.catch_warnings():
        warnings.simplefilter('error', NotIdentifiableWarning)
        return rec, identify_pendulum(rec, prior)


def _coeffs(profile, joint):
    pj = profile.hip_passive if joint == 'hip' else profile.knee_passive
    return {k: getattr(pj, k) for k in PASSIVE_KEYS}


def test_pendulum_recovers_passive_coefficients_and_damping(pendulum_fit, truth):
    _, res = pendulum_fit
    for key, rel in (('passive.hip.c1_nm', 0.1), ('passive.hip.c3_nm', 0.1),
                     ('passive.hip.c5_nm', 0.1), ('passive.hip.damping_nm_s_per_rad', 0.1),
                     ('passive.knee.damping_nm_s_per_rad', 0.1), ('passive.knee.c1_nm', 0.15),
                     ('passive.knee.c5_nm', 0.15), ('passive.knee.c7_nm', 0.15)):
        assert res.value(key) == pytest.approx(TRUE_OVERRIDES[key], rel=rel), key
        e = res.estimates[key]
        assert e.ci_low <= TRUE_OVERRIDES[key] <= e.ci_high, key
    assert res.r_squared > 0.98


def test_pendulum_passive_moment_curve_matches_truth(pendulum_fit, prior, truth):
    rec, res = pendulum_fit
    for joint, angle in (('hip', rec.hip_angle), ('knee', rec.knee_angle)):
        phi = np.linspace(angle.min(), angle.max(), 100)
        fitted = _coeffs(prior, joint)
        for k in PASSIVE_KEYS:
            name = f'passive.{joint}.{k}'
            if name in res.estimates:
                fitted[k] = res.value(name)
        err = passive_moment(fitted, phi, 0.0) - passive_moment(_coeffs(truth, joint), phi, 0.0)
        prior_err = passive_moment(_coeffs(prior, joint), phi, 0.0) - passive_moment(
            _coeffs(truth, joint), phi, 0.0)
        assert np.sqrt(np.mean(err ** 2)) < 0.5
        assert np.sqrt(np.mean(err ** 2)) < 0.3 * np.sqrt(np.mean(prior_err ** 2))


def test_pendulum_with_clamped_hip_names_hip_parameters(prior, pendulum_fit):
    rec, _ = pendulum_fit
    clamped = Recording(rec.time_s, np.full(rec.time_s.size, 0.4), np.zeros(rec.time_s.size),
                        rec.knee_angle, rec.knee_velocity)
    with pytest.warns(NotIdentifiableWarning, match=r'passive\.hip\.\* are not identifiable'):
        res = identify_pendulum(clamped, prior)
    assert res.extra['joints'] == ['knee']
    assert not any(name.startswith('passive.hip') for name in res.estimates)


def test_pendulum_without_swing_is_an_error(prior):
    n = 500
    t = np.arange(n) / 240.0
    rec = Recording(t, np.full(n, 0.3), np.zeros(n), np.zeros(n), np.zeros(n))
    with pytest.raises(IdentificationError, match='no swing'):
        identify_pendulum(rec, prior)


def test_isometric_recovers_peak_torque_and_shape(prior, truth):
    rec = simulate_isometric(truth, KNEE_EXTENSOR, ISOMETRIC_ANGLES_RAD, seed=5)
    res = identify_isometric(rec, prior)
    m = truth.muscles[KNEE_EXTENSOR]
    peak = m.a0 - m.a1_per_rad ** 2 / (4.0 * m.a2_per_rad2)
    base = 'muscles.knee_extensor'
    assert res.value(base + '.max_torque_nm') == pytest.approx(m.max_torque_nm * peak, rel=0.01)
    assert res.value(base + '.torque_angle.a0') == pytest.approx(m.a0 / peak, abs=0.02)
    assert res.value(base + '.torque_angle.a1_per_rad') == pytest.approx(m.a1_per_rad / peak,
                                                                         abs=0.02)
    assert res.value(base + '.torque_angle.a2_per_rad2') == pytest.approx(
        m.a2_per_rad2 / peak, abs=0.02)
    assert res.r_squared > 0.999
    assert not res.not_identifiable


def test_isometric_two_angles_names_torque_angle(prior, truth):
    rec = simulate_isometric(truth, KNEE_EXTENSOR, (0.6, 1.0), seed=6)
    with pytest.warns(NotIdentifiableWarning, match='knee_extensor.torque_angle'):
        res = identify_isometric(rec, prior)
    m = truth.muscles[KNEE_EXTENSOR]
    assert 'muscles.knee_extensor.torque_angle.a0' not in res.estimates
    # The prior shape is kept: the strength fit absorbs the shape mismatch but stays close.
    peak = m.a0 - m.a1_per_rad ** 2 / (4.0 * m.a2_per_rad2)
    assert res.value('muscles.knee_extensor.max_torque_nm') == pytest.approx(
        m.max_torque_nm * peak, rel=0.1)


def test_isometric_without_stimulation_topic_or_torque_is_an_error(prior, truth):
    rec = simulate_isometric(truth, KNEE_EXTENSOR, ISOMETRIC_ANGLES_RAD, seed=7)
    no_stim = Recording(rec.time_s, rec.hip_angle, rec.hip_velocity, rec.knee_angle,
                        rec.knee_velocity, hip_torque=rec.hip_torque,
                        knee_torque=rec.knee_torque)
    with pytest.raises(IdentificationError, match='/fes/stimulation/delivered'):
        identify_isometric(no_stim, prior)
    no_torque = Recording(rec.time_s, rec.hip_angle, rec.hip_velocity, rec.knee_angle,
                          rec.knee_velocity, stimulation=rec.stimulation)
    with pytest.raises(IdentificationError, match='knee_net_torque_nm'):
        identify_isometric(no_torque, prior)


def test_ramps_and_steps_recover_activation_and_recruitment(prior, truth):
    rec = simulate_stimulation_test(truth, KNEE_EXTENSOR, joint_angle_rad=1.0, seed=8)
    res = identify_activation(rec, prior)
    base = 'muscles.knee_extensor'
    assert res.value(base + '.activation.pole_hz') == pytest.approx(2.2, rel=0.03)
    assert res.value(base + '.activation.delay_s') == pytest.approx(0.03, abs=0.003)
    assert res.value(base + '.recruitment.threshold_us') == pytest.approx(100.0, abs=5.0)
    assert res.value(base + '.recruitment.saturation_us') == pytest.approx(380.0, abs=5.0)
    for key, true in ((base + '.activation.pole_hz', 2.2),
                      (base + '.recruitment.threshold_us', 100.0)):
        assert res.estimates[key].ci_low <= true <= res.estimates[key].ci_high
    assert res.r_squared > 0.99
    assert res.extra['modulation'] == 'pulse_width'


def test_ramp_below_saturation_names_saturation(prior, truth):
    protocol = ramp_step_protocol(max_pulse_width_us=300.0, step_levels_us=(150.0, 250.0))
    rec = simulate_stimulation_test(truth, KNEE_EXTENSOR, protocol=protocol, seed=9)
    with pytest.warns(NotIdentifiableWarning, match='saturation_us'):
        res = identify_activation(rec, prior)
    assert 'muscles.knee_extensor.recruitment.saturation_us' in res.not_identifiable
    assert res.value('muscles.knee_extensor.recruitment.threshold_us') == pytest.approx(
        100.0, abs=5.0)


def test_stimulation_test_without_pulses_is_an_error(prior, truth):
    rec = simulate_stimulation_test(truth, KNEE_EXTENSOR, seed=10)
    off = StimulationRecord(rec.stimulation.time_s, np.zeros_like(rec.stimulation.pulse_width_us),
                            rec.stimulation.current_ma, rec.stimulation.frequency_hz)
    rec.stimulation = off
    with pytest.raises(IdentificationError, match='activation.pole_hz'):
        identify_activation(rec, prior)

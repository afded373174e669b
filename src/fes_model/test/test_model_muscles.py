"""Muscles: torque-angle (eq. 5), torque-velocity, activation (eq. 4), fatigue."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from fes_model.conventions import MUSCLE_NAMES
from fes_model.dynamics import (LegModel, activation_step_response, torque_angle_factor,
                                torque_velocity_factor)
from fes_model.plant import Plant
from fes_model.profile import load_profile

# Anderson et al. 2007 (docs/model.md): angle of maximum isometric torque, deg, and the maximum.
TABULATED = {'hip_flexor': (-12.0, 146.0), 'hip_extensor': (53.0, 207.0),
             'knee_flexor': (30.0, 112.0), 'knee_extensor': (65.0, 210.0)}


@pytest.fixture(scope='module')
def profile():
    return load_profile('able_bodied')


def test_torque_angle_maxima_at_tabulated_angles(profile):
    angles = np.radians(np.linspace(-60.0, 140.0, 200001))
    for muscle in profile.muscles:
        factors = np.array([torque_angle_factor(muscle, a) for a in angles[::100]])
        fine = angles[::100]
        best = fine[np.argmax(factors)]
        angle_deg, torque = TABULATED[muscle.name]
        assert math.degrees(best) == pytest.approx(angle_deg, abs=1.0), muscle.name
        # The normalized curve peaks near 1 there, so the peak torque is the tabulated one.
        assert muscle.max_torque_nm * factors.max() == pytest.approx(torque, rel=0.03)


def test_torque_angle_clipped_at_zero(profile):
    ke = profile.muscles[MUSCLE_NAMES.index('knee_extensor')]
    # 0.133 + 1.495 phi - 0.660 phi^2 < 0 for phi < -0.085 rad (hyperextension).
    assert torque_angle_factor(ke, -0.5) == 0.0
    assert torque_angle_factor(ke, 0.0) == pytest.approx(0.133)


def test_torque_velocity_factor(profile):
    m = profile.muscles[0]
    assert torque_velocity_factor(m, 0.0) == 1.0
    assert torque_velocity_factor(m, 2.0) == pytest.approx(1.0 + m.b1_s_per_rad * 2.0)
    assert torque_velocity_factor(m, 1e3) == 0.0
    assert torque_velocity_factor(m, -1e3) == m.max_factor


def test_extensor_weaker_when_shortening(profile):
    """Direction of shortening: a knee extensor extending (knee velocity < 0) loses torque."""
    model = LegModel(profile)
    a = np.array([0.0, 0.0, 0.0, 1.0])
    w = np.zeros(8)
    iso = model.terms_numeric([0.0, 0.0, 1.0, 0.0], a, w)['muscle_torque'][3]
    conc = model.terms_numeric([0.0, 0.0, 1.0, -2.0], a, w)['muscle_torque'][3]
    ecc = model.terms_numeric([0.0, 0.0, 1.0, 2.0], a, w)['muscle_torque'][3]
    assert conc < iso < ecc
    tau = model.terms_numeric([0.0, 0.0, 1.0, 0.0], a, w)['tau_active']
    assert tau[1] == pytest.approx(-iso)  # extensor torque is negative (flexion positive)


def _rise_time_constant():
    """10-90 % rise time of 1 - exp(-x)(1 + x), in units of 1/omega (hand computation)."""
    def f(level):
        return brentq(lambda x: 1.0 - math.exp(-x) * (1.0 + x) - level, 1e-9, 50.0)
    return f(0.9) - f(0.1)


@pytest.mark.parametrize('name', ['able_bodied', 'paraplegic_t10'])
def test_activation_step_response(name):
    profile = load_profile(name)
    plant = Plant(profile)
    n = 1500
    zs = plant.advance(np.ones((4, n)), np.zeros((8, n)))
    t = (np.arange(n) + 1) * plant.dt_s
    for i, muscle in enumerate(profile.muscles):
        act = zs[:, 4 + 2 * i]
        delay = muscle.delay_s
        # Delay: nothing before it (to the physics step), something right after.
        assert np.all(act[t <= delay + 1e-12] == 0.0)
        assert act[np.searchsorted(t, delay + 2e-3)] > 0.0
        # No overshoot, monotonic.
        assert np.max(act) <= 1.0 + 1e-12
        assert np.all(np.diff(act) >= -1e-15)
        # Rise time 10-90 % = 3.358 / omega.
        t10 = t[np.argmax(act >= 0.1)]
        t90 = t[np.argmax(act >= 0.9)]
        expected = _rise_time_constant() / (2.0 * math.pi * muscle.pole_hz)
        assert t90 - t10 == pytest.approx(expected, abs=2 * plant.dt_s)
        # Exact discretisation: the samples equal the closed-form response.
        assert np.allclose(act, activation_step_response(muscle.pole_hz, t - delay),
                           atol=1e-12)


def test_fatigue_off_by_default_and_riener_decay(profile):
    plant = Plant(profile)
    plant.step(np.ones(4), np.zeros(8), 2.0)
    assert np.all(plant.fitness == 1.0)
    tired = Plant(profile, fatigue=True)
    tired.reset(activation=np.ones(4))
    duration = 30.0
    tired.step(np.ones(4), np.zeros(8), duration)
    fat = profile.fatigue
    # Activation stays 1 (start at 1, excitation 1): d fit/dt = (fit_min - fit) / T_fat.
    expected = fat.fitness_min + (1.0 - fat.fitness_min) * math.exp(
        -duration / fat.fatigue_time_constant_s)
    assert np.allclose(tired.fitness, expected, rtol=1e-6)
    # Rest: fitness recovers toward 1 with T_rec.
    before = tired.fitness.copy()
    tired.step(np.zeros(4), np.zeros(8), 60.0)
    assert np.all(tired.fitness > before)
    # Fatigue lowers the muscle torque at the same activation.
    out = tired.outputs()
    assert np.all(out['effective_activation'] <= out['activation'] + 1e-15)

"""Dynamometer mode of the plant (Plant.clamp): prescribed motion and the reaction torque.

Known answers written out here by hand from the model's definitions (segment parameters of the
profile, eq. 5 and 6, the torque-velocity factor), not through the plant's own functions:
a clamped leg at rest reads gravity + passive moment; a settled supramaximal contraction
changes the reading by the active torque; a joint moved at constant velocity follows
``q0 + v t`` exactly and reads gravity, passive (with damping), the velocity-scaled active
torque and, at the hip, the centripetal term of the moving shank; a free knee under a
clamped hip swings as the hand-written shank pendulum.
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fes_model.conventions import KNEE_EXTENSOR
from fes_model.plant import Plant
from fes_model.profile import load_profile, profile_with_overrides


@pytest.fixture(scope='module')
def profile():
    return profile_with_overrides(load_profile('paraplegic_t10'), {
        'muscles.knee_extensor.torque_velocity.b1_s_per_rad': -0.2,
        'muscles.knee_extensor.torque_velocity.max_factor': 1.4})


@pytest.fixture(scope='module')
def plant(profile):
    return Plant(profile)


def _gravity(p, hip, knee):
    """Generalised gravity forces (hip, knee), flexion positive, trunk upright."""
    t, s = p.thigh, p.shank_foot
    g = p.gravity_m_s2
    shank = hip - knee
    hip_g = -g * (t.mass_kg * t.com_from_proximal_m * math.sin(hip)
                  + s.mass_kg * (t.length_m * math.sin(hip)
                                 + s.com_from_proximal_m * math.sin(shank)))
    knee_g = g * s.mass_kg * s.com_from_proximal_m * math.sin(shank)
    return hip_g, knee_g


def _passive(pj, q, qd):
    return (pj.c1_nm * math.exp(pj.c2_per_rad * q) - pj.c3_nm * math.exp(pj.c4_per_rad * q)
            + pj.c5_nm + pj.c6_nm_per_rad * q + pj.c7_nm * math.exp(pj.c8_per_rad * q)
            - pj.damping_nm_s_per_rad * qd)


def _knee_extensor_torque(p, knee, knee_vel):
    m = p.muscles[KNEE_EXTENSOR]
    f = max(m.a0 + m.a1_per_rad * knee + m.a2_per_rad2 * knee ** 2, 0.0)
    g = min(max(1.0 - m.b1_s_per_rad * knee_vel, 0.0), m.max_factor)  # shortening = -knee_vel
    return m.max_torque_nm * f * g


def _advance(plant, seconds, u=None):
    n = int(round(seconds * plant.physics_rate_hz))
    u_seq = np.zeros((4, n)) if u is None else np.repeat(np.asarray(u, float)[:, None], n, 1)
    return plant.advance(u_seq, np.zeros((8, n)))


@pytest.mark.parametrize('hip, knee', [(0.3, 1.0), (0.0, 0.2), (1.2, 1.6)])
def test_clamped_at_rest_reads_gravity_plus_passive(plant, profile, hip, knee):
    plant.reset()
    plant.clamp('hip', hip)
    plant.clamp('knee', knee)
    _advance(plant, 0.3)
    assert plant.x_mech == pytest.approx([hip, 0.0, knee, 0.0], abs=1e-12)
    grav = _gravity(profile, hip, knee)
    expected = (grav[0] + _passive(profile.hip_passive, hip, 0.0),
                grav[1] + _passive(profile.knee_passive, knee, 0.0))
    assert plant.dynamometer_torque() == pytest.approx(expected, abs=1e-9)


def test_settled_contraction_changes_the_reading_by_the_active_torque(plant, profile):
    plant.reset()
    plant.clamp('hip', 0.3)
    plant.clamp('knee', 0.9)
    _advance(plant, 0.2)
    rest = plant.dynamometer_torque()
    u = np.zeros(4)
    u[KNEE_EXTENSOR] = 1.0
    _advance(plant, 3.0, u)  # pole 3 Hz, delay 40 ms: settled to < 1e-9
    assert plant.activation[KNEE_EXTENSOR] == pytest.approx(1.0, abs=1e-9)
    active = plant.dynamometer_torque() - rest
    expected = -_knee_extensor_torque(profile, 0.9, 0.0)  # extensor: extension torque
    assert active[1] == pytest.approx(expected, rel=1e-8)
    assert active[0] == pytest.approx(0.0, abs=1e-9)
    assert abs(expected) > 40.0


@pytest.mark.parametrize('velocity', [-2.5, -0.8, 1.0, 3.0])
def test_isokinetic_motion_and_reaction(plant, profile, velocity):
    hip, knee0 = 0.3, 0.9
    u = np.zeros(4)
    u[KNEE_EXTENSOR] = 1.0
    plant.reset(activation=u)  # settled contraction from the start
    plant.clamp('hip', hip)
    plant.clamp('knee', knee0, velocity_rad_s=velocity)
    z = _advance(plant, 0.2, u)
    times = np.arange(1, z.shape[0] + 1) * plant.dt_s
    assert z[:, 2] == pytest.approx(knee0 + velocity * times, abs=1e-12)
    assert z[:, 3] == pytest.approx(np.full(times.size, velocity), abs=1e-12)
    assert z[:, 0] == pytest.approx(np.full(times.size, hip), abs=1e-12)
    reaction = plant.dynamometer_torque(z)
    s = profile.shank_foot
    h = s.mass_kg * profile.thigh.length_m * s.com_from_proximal_m
    for k in (0, 57, z.shape[0] - 1):
        q = z[k, 2]
        grav = _gravity(profile, hip, q)
        knee_expected = (grav[1] + _passive(profile.knee_passive, q, velocity)
                         - _knee_extensor_torque(profile, q, velocity))
        hip_expected = (grav[0] + _passive(profile.hip_passive, hip, 0.0)
                        - h * math.sin(q) * velocity ** 2)
        assert reaction[k] == pytest.approx((hip_expected, knee_expected), abs=1e-8)


def test_eccentric_plateau_and_concentric_zero(plant, profile):
    # Lengthening (knee flexing) faster than (max_factor - 1) / |b1| = 2 rad/s: G = 1.4;
    # shortening faster than 1 / |b1| = 5 rad/s: G = 0.
    u = np.zeros(4)
    u[KNEE_EXTENSOR] = 1.0
    for velocity, factor in ((3.0, 1.4), (-6.0, 0.0), (1.0, 1.2)):
        readings = []
        for act in (np.zeros(4), u):
            plant.reset(activation=act)
            plant.clamp('hip', 0.3)
            plant.clamp('knee', 0.5, velocity_rad_s=velocity)
            z = _advance(plant, 0.05, act)
            readings.append(plant.dynamometer_torque(z[-1])[1])
        m = profile.muscles[KNEE_EXTENSOR]
        q = 0.5 + velocity * 0.05
        f = m.a0 + m.a1_per_rad * q + m.a2_per_rad2 * q * q
        assert readings[1] - readings[0] == pytest.approx(-m.max_torque_nm * f * factor,
                                                          abs=1e-8)


def test_free_knee_under_clamped_hip_is_the_shank_pendulum(plant, profile):
    hip, knee0 = 0.4, 0.2
    plant.reset(x_mech=[hip, 0.0, knee0, 0.0])
    plant.clamp('hip')  # held where it is; the knee stays free
    assert plant.clamped == (True, False)
    z = _advance(plant, 1.0)
    s = profile.shank_foot
    g = profile.gravity_m_s2
    inertia = s.mass_kg * s.com_from_proximal_m ** 2 + s.inertia_com_kg_m2

    def rhs(_, y):
        q, qd = y
        tau = _passive(profile.knee_passive, q, qd) + g * s.mass_kg * s.com_from_proximal_m \
            * math.sin(hip - q)
        return [qd, tau / inertia]

    sol = solve_ivp(rhs, (0.0, 1.0), [knee0, 0.0], method='DOP853', rtol=1e-11, atol=1e-11,
                    dense_output=True)
    times = np.arange(1, z.shape[0] + 1) * plant.dt_s
    ref = sol.sol(times)
    assert np.max(np.abs(z[:, 2] - ref[0])) < 1e-7
    assert np.ptp(z[:, 2]) > 0.1  # it swung
    assert np.all(z[:, 0] == hip) and np.all(z[:, 1] == 0.0)
    # Hip reaction: r1 + m12 kdd with the hand-written terms.
    k = 400
    q, qd = ref[0][k], ref[1][k]
    kdd = rhs(0.0, [q, qd])[1]
    t = profile.thigh
    m12 = s.mass_kg * (s.com_from_proximal_m ** 2 + t.length_m * s.com_from_proximal_m
                       * math.cos(q)) + s.inertia_com_kg_m2
    h = s.mass_kg * t.length_m * s.com_from_proximal_m * math.sin(q)
    expected_hip = (_gravity(profile, hip, q)[0] + _passive(profile.hip_passive, hip, 0.0)
                    - h * qd * qd + m12 * kdd)
    reaction = plant.dynamometer_torque(z[k])
    assert reaction[0] == pytest.approx(expected_hip, abs=1e-4)
    assert math.isnan(reaction[1])


def test_release_returns_to_the_free_plant_bit_identically(profile, plant):
    plant.reset()
    plant.clamp('knee', 0.7)
    plant.clamp('hip', 0.5)
    _advance(plant, 0.1)
    plant.release()
    assert plant.clamped == (False, False)
    start = plant.x_mech
    z_released = _advance(plant, 0.5)
    free = Plant(profile)
    free.reset(x_mech=start)
    z_free = _advance(free, 0.5)
    assert np.array_equal(z_released, z_free)
    assert np.all(np.isnan(plant.dynamometer_torque()))


def test_reset_releases_and_bad_joint_is_named(plant):
    plant.clamp('knee', 0.7)
    plant.reset()
    assert plant.clamped == (False, False)
    with pytest.raises(ValueError, match="unknown joint 'ankle'"):
        plant.clamp('ankle', 0.1)
    with pytest.raises(ValueError, match='velocity_rad_s must be finite'):
        plant.clamp('knee', 0.1, velocity_rad_s=float('nan'))

"""Offline closed loop on the real real_gait and the whole-trial optimum (same cost)."""

from fes_model.gait_reference import load_reference_gait
from fes_model.profile import load_profile, scaled_profile
import numpy as np
import pytest

from fes_controller.controller import STATUS_OK
from fes_controller.offline import _command_delays, run_closed_loop, solve_whole_trial


@pytest.fixture(scope='module')
def real_gait():
    return load_reference_gait()


@pytest.fixture(scope='module')
def able_loop(real_gait):
    return run_closed_loop('able_bodied', 'able_bodied', real_gait, duration_s=1.2)


def test_able_bodied_tracks_the_real_gait_with_low_excitation(real_gait, able_loop):
    m = able_loop['metrics']
    assert np.all(able_loop['status'] == STATUS_OK)
    assert m['rms_hip_deg'] < 5.0 and m['rms_knee_deg'] < 8.0
    assert m['mean_excitation'] < 0.2
    assert all(v == 0.0 for v in m['saturation_fraction'].values())
    exc = able_loop['excitation']
    assert exc.shape == (60, 4) and np.all((exc >= 0) & (exc <= 1))
    # Without stimulation the same leg does not follow the real_gait: the controller does the work.
    lazy = run_closed_loop('able_bodied', 'able_bodied', real_gait, duration_s=1.2, lambda2=1e3)
    assert lazy['metrics']['mean_excitation'] < 0.2 * m['mean_excitation']
    assert lazy['metrics']['rms_knee_deg'] > 1.5 * m['rms_knee_deg']


def test_whole_trial_optimum_is_no_worse_than_the_mpc(real_gait, able_loop):
    whole = solve_whole_trial('able_bodied', real_gait, duration_s=0.6)
    assert whole['success'], whole['return_status']
    mpc = run_closed_loop('able_bodied', 'able_bodied', real_gait, duration_s=0.6)
    # Same cost, same model: knowing the whole trial can only help (5 % for discretisation:
    # the MPC's cost is measured on the 1 kHz plant, the optimum's on its prediction).
    assert whole['objective'] <= 1.05 * mpc['metrics']['cost_total']
    assert whole['excitation'].shape == (30, 4)


def test_model_mismatch_runs_and_degrades_tracking(real_gait, able_loop):
    weak = scaled_profile(load_profile('able_bodied'), torque_scale=0.5)
    run = run_closed_loop(weak, 'able_bodied', real_gait, duration_s=1.2)
    assert np.all((run['excitation'] >= 0) & (run['excitation'] <= 1))
    assert run['metrics']['cost_total'] > able_loop['metrics']['cost_total']


def test_unknown_option_is_named(real_gait):
    with pytest.raises(TypeError, match='horizon'):
        run_closed_loop('able_bodied', 'able_bodied', real_gait, horizon=10)


# Stalls of the controller in the first stance (0.18-0.98 s of the real gait), offline: the
# plant gets what the bridge and the plant give it (fes_model.plant.PlannedInput). With the
# plan played (plan_hold_max_s 0.3 s as shipped) RMS hip and knee stay within 1 deg of the
# unstalled loop; holding the last command instead costs the knee 3-8 deg (measured: 150 ms at
# 0.26 s 9.2 deg, 300 ms at 0.22 s 13.1 deg, against 5.6 deg). A 300 ms stall from 0.4 s on
# collapses the knee with or without the plan (38-47 deg: open loop through mid-stance).
@pytest.mark.parametrize('stall_s, start_s', [(0.15, 0.26), (0.3, 0.22)])
def test_a_stall_in_stance_is_bridged_by_the_plan_and_not_without(real_gait, stall_s, start_s):
    def rms(hold_s=None):
        stall = None if hold_s is None else dict(start_s=start_s, duration_s=stall_s,
                                                 plan_hold_max_s=hold_s)
        m = run_closed_loop('able_bodied', 'able_bodied', real_gait, duration_s=1.6,
                            command_latency_s=0.005, stall=stall)['metrics']
        return np.array([m['rms_hip_deg'], m['rms_knee_deg']])
    base, planned, held = rms(), rms(0.3), rms(0.0)
    assert np.all(np.abs(planned - base) <= 1.0), (planned, base)
    assert held[1] > base[1] + 3.0, (held, base)


def test_a_late_command_path_holds_the_previous_input_that_long(real_gait):
    np.testing.assert_array_equal(_command_delays(0.004, 3, 0.001, 20, 0), [4, 4, 4])
    drawn = _command_delays((0.006, 0.015), 500, 0.001, 20, 7)
    assert drawn.min() >= 6 and drawn.max() <= 15 and len(set(drawn.tolist())) == 10
    np.testing.assert_array_equal(drawn, _command_delays((0.006, 0.015), 500, 0.001, 20, 7))
    for bad in (-0.001, 0.021, (0.01, 0.005)):
        with pytest.raises(ValueError, match='command_delay_s'):
            _command_delays(bad, 3, 0.001, 20, 0)
    # No delay is the loop as before; a delay changes what the plant got, not the commands'
    # count or bounds.
    plain = run_closed_loop('able_bodied', 'able_bodied', real_gait, duration_s=0.4)
    same = run_closed_loop('able_bodied', 'able_bodied', real_gait, duration_s=0.4,
                           command_delay_s=0.0)
    late = run_closed_loop('able_bodied', 'able_bodied', real_gait, duration_s=0.4,
                           command_delay_s=0.01)
    np.testing.assert_array_equal(plain['knee'], same['knee'])
    assert not np.allclose(plain['knee'], late['knee'])
    assert late['excitation'].shape == plain['excitation'].shape


# The command path across processes on a slow 2-core host: 6-15 ms from a leg state to its
# stimulation (the loop_latency benchmark's p50 to p99 on the AMD EPYC VM of 2026-12-25), drawn
# per step. A 300 ms stall from 0.22 s, then the resume: modelled at 5 ms the controller counts
# on a brake that comes later than it plans, and the knee extends through in terminal stance
# (past full extension, as across processes: README, "The real-time loop"); modelled at 10 ms
# (the parameter files) it rarely does. 30 draws each: +3.24 deg knee RMS over the unstalled
# run by the median, every draw past full extension, against +0.58 deg (19 within 1 deg), two.
def test_a_stall_needs_the_command_path_modelled_at_its_upper_latency(real_gait):
    stall = dict(start_s=0.22, duration_s=0.3, plan_hold_max_s=0.3)

    def outcome(modelled_s, seed):
        runs = [run_closed_loop('able_bodied', 'able_bodied', real_gait, duration_s=1.6,
                                command_latency_s=modelled_s, command_delay_s=(0.006, 0.015),
                                seed=seed, stall=st) for st in (None, stall)]
        t = runs[1]['time_s'] - real_gait.time_s[0]
        terminal = (t > 0.5) & (t < 0.8)
        gap = runs[1]['metrics']['rms_knee_deg'] - runs[0]['metrics']['rms_knee_deg']
        return gap, float(np.degrees(runs[1]['knee'][terminal].min()))
    seeds = range(8)
    modelled = [outcome(0.010, seed) for seed in seeds]
    short = [outcome(0.005, seed) for seed in seeds]
    # Past full extension after the resume: nearly every draw modelled short, few modelled.
    assert sum(k < 0.0 for _, k in short) >= 7, short
    assert sum(k < 0.0 for _, k in modelled) <= 2, modelled
    # Draw by draw (the same path latencies) the stall costs less with the path modelled.
    assert sum(m[0] < s[0] for m, s in zip(modelled, short)) >= 7, (modelled, short)
    assert np.median([g for g, _ in short]) - np.median([g for g, _ in modelled]) >= 1.0

"""The feasibility atlas in one process: study schema, points, evaluation, bisection, Monte Carlo.

The cluster across processes (local default, an external scheduler and workers, a killed
worker) is tested in ``test_atlas_cluster.py``; here the Dask layer runs on an in-process
cluster (one worker thread), which executes the same :class:`fes_bringup.atlas_cli.StudyRunner`.
"""

import json
import logging
import math
from pathlib import Path

from dask.distributed import Client, LocalCluster
from fes_controller.metrics import feasibility_verdict
from fes_controller.offline import run_closed_loop
from fes_model.gait import EVENT_HEEL_STRIKE
from fes_model.gait_reference import load_reference_gait
from fes_model.profile import load_profile, scaled_profile
import numpy as np
import pytest
import yaml

from fes_bringup import atlas, atlas_cli
from fes_bringup.atlas_report import make_report


def _study(tmp_path, body, name='study.yaml'):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(body))
    return path


@pytest.fixture(scope='module')
def client():
    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                           dashboard_address=None, silence_logs=logging.ERROR)
    with Client(cluster) as c:
        yield c
    cluster.close()


@pytest.fixture(scope='module')
def gait():
    return load_reference_gait()


# --- the study schema --------------------------------------------------------------------------

BAD_STUDIES = [
    ({'subject': 'paraplegic_t10', 'gird': []}, "'gird'", 'allowed keys here: name, subject'),
    ({'subject': 'paraplegic_t10', 'grid': [{'axis': 'strenght', 'values': [1]}]},
     "'grid[0].axis'", 'allowed: strength_scale, activation_delay_s'),
    ({'subject': 'paraplegic_t10',
      'grid': [{'axis': 'strength_scale', 'muscles': 'quads', 'values': [1]}]},
     "'grid[0].muscles'", 'allowed: all, hip, knee, flexors, extensors, hip_flexor'),
    ({'subject': 'paraplegic_t10',
      'grid': [{'axis': 'strength_scale', 'applies_to': 'model', 'values': [1]}]},
     "'grid[0].applies_to'", 'not one of: both, plant, controller'),
    ({'subject': 'paraplegic_t10', 'grid': [{'axis': 'activation_delay_s', 'values': [0.5]}]},
     "'grid[0].values[0]'", 'outside the allowed range [0, 0.2] s'),
    ({'subject': 'paraplegic_t10',
      'grid': [{'axis': 'fatigue_time_constant_s', 'values': [50]}]},
     "'fatigue'", 'needs fatigue: true'),
    ({'subject': 'paraplegic_t10', 'settings': {'horizon': 30},
      'grid': [{'axis': 'lambda2', 'values': [1]}]},
     "'settings.horizon'", 'allowed keys here: horizon_steps'),
    ({'subject': 'nobody', 'grid': [{'axis': 'lambda2', 'values': [1]}]},
     "'subject'", 'available: able_bodied, paraplegic_t10'),
    ({'subject': 'paraplegic_t10', 'monte_carlo': {'samples': 10}},
     "'monte_carlo.parameters'", "no 'uncertainty' section"),
    ({'subject': 'paraplegic_t10',
      'search': {'axis': 'strength_scale', 'low': 0.5, 'high': 0.2}},
     "'search.high'", 'must be greater than low'),
    ({'subject': 'paraplegic_t10',
      'search': {'axis': 'strength_scale', 'low': 0.2, 'high': 1.0, 'criterion': 'speed'}},
     "'search.criterion'", 'not one of: verdict, tracking'),
]


@pytest.mark.parametrize('body, key, allowed', BAD_STUDIES,
                         ids=[case[1].strip("'") for case in BAD_STUDIES])
def test_bad_study_exits_2_naming_the_key_and_the_allowed_values(tmp_path, capsys, body, key,
                                                                 allowed):
    path = _study(tmp_path, body)
    status = atlas_cli.main(['run', str(path), '--out', str(tmp_path / 'out')])
    err = capsys.readouterr().err
    assert status == 2
    assert key in err and allowed in err, err
    assert not (tmp_path / 'out' / 'results.csv').exists()


def test_grid_points_are_every_combination_with_stable_ids(tmp_path):
    study = atlas.load_study(_study(tmp_path, {
        'subject': 'paraplegic_t10',
        'grid': [{'axis': 'strength_scale', 'muscles': 'knee_extensor',
                  'range': {'start': 0.5, 'stop': 1.0, 'num': 3}},
                 {'axis': 'activation_delay_s', 'applies_to': 'plant', 'values': [0.03, 0.05]}],
    }))
    points = atlas.grid_points(study)
    assert [p.values for p in points] == [
        (('strength_scale[knee_extensor]', a), ('activation_delay_s[all]@plant', b))
        for a in (0.5, 0.75, 1.0) for b in (0.03, 0.05)]
    assert len({p.point_id for p in points}) == 6
    assert atlas.grid_points(atlas.load_study(tmp_path / 'study.yaml'))[3].point_id == \
        points[3].point_id
    # Mismatch: the delay goes to the plant only; the knee extensor scale to both.
    plant, controller, _ = atlas.realize(study, points[1])
    base = load_profile('paraplegic_t10')
    assert [m.delay_s for m in plant.muscles] == [0.05] * 4
    assert [m.delay_s for m in controller.muscles] == [m.delay_s for m in base.muscles]
    for prof in (plant, controller):
        assert prof.muscles[3].max_torque_nm == pytest.approx(0.5 * base.muscles[3].max_torque_nm)
        assert prof.muscles[0].max_torque_nm == base.muscles[0].max_torque_nm
    # Two points of another controller delay are another structure; a plant delay is not.
    assert atlas.structure_key(study, points[0]) == atlas.structure_key(study, points[1])


def test_stiffness_scales_the_elastic_moment_not_the_damping(tmp_path):
    study = atlas.study_from_dict({'subject': 'paraplegic_t10', 'grid': [
        {'axis': 'passive_stiffness_scale', 'joints': 'knee', 'values': [2.0]}]})
    plant, _, _ = atlas.realize(study, atlas.grid_points(study)[0])
    base = load_profile('paraplegic_t10')
    for term in atlas.ELASTIC_TERMS:
        assert getattr(plant.knee_passive, term) == pytest.approx(
            2 * getattr(base.knee_passive, term))
    assert plant.knee_passive.damping_nm_s_per_rad == base.knee_passive.damping_nm_s_per_rad
    assert plant.hip_passive == base.hip_passive


# --- one point -------------------------------------------------------------------------------

def test_point_equals_the_closed_loop_run_by_hand(gait):
    study = atlas.study_from_dict({'subject': 'paraplegic_t10', 'duration_s': 1.5, 'grid': [
        {'axis': 'strength_scale', 'values': [0.3]}, {'axis': 'lambda2', 'values': [1.0]}]})
    # A study warms each model structure up first (atlas.warm_up); its points then compile
    # nothing. (Without it the count depended on what earlier tests had left in the caches:
    # 3 gcc runs with empty ones, the first CI on a machine.)
    atlas.warm_up(study, atlas.grid_points(study))
    row = atlas.evaluate_point(study, atlas.grid_points(study)[0])
    weak = scaled_profile(load_profile('paraplegic_t10'), torque_scale=0.3)
    run = run_closed_loop(weak, weak, gait, duration_s=1.5, lambda2=1.0)
    m = run['metrics']
    assert row['status'] == 'ok'
    for key in ('rms_hip_deg', 'rms_knee_deg', 'max_hip_deg', 'max_knee_deg', 'cost_total'):
        assert row[key] == pytest.approx(m[key], rel=1e-12, abs=1e-12), key
    assert row['feasible'] == int(run['verdict']['feasible'])
    assert row['compiles'] == 0


def test_a_point_that_diverges_is_a_row_with_its_error(monkeypatch, gait):
    study = atlas.study_from_dict({'subject': 'paraplegic_t10', 'duration_s': 0.5,
                                   'grid': [{'axis': 'strength_scale', 'values': [1.0]}]})

    def nan_run(*args, **kwargs):
        run = run_closed_loop(*args, **kwargs)
        run['knee'][5:] = np.nan
        return run

    monkeypatch.setattr(atlas, 'run_closed_loop', nan_run)
    row = atlas.evaluate_point(study, atlas.grid_points(study)[0])
    assert row['status'] == 'error'
    assert 'diverged: the knee is not finite from t = 0.10 s' in row['error']


def test_limiting_and_first_saturated_muscle_of_a_weak_subject():
    study = atlas.study_from_dict({'subject': 'paraplegic_t10',
                                   'grid': [{'axis': 'strength_scale', 'values': [0.3]}]})
    row = atlas.evaluate_point(study, atlas.grid_points(study)[0])
    assert row['feasible'] == 0
    # The verdict names the saturated muscle of the joint beyond its bound: the limiting one.
    assert row['limiting_muscle'] in row['reason']
    assert row[f'saturation_{row["limiting_muscle"]}'] > 0.10
    exc_first = float(row['first_saturation_time_s'])
    assert exc_first >= 0 and row['first_saturated_muscle']


def test_repeated_gait_has_the_cycles_and_wraps_onto_the_recording(gait):
    rep = atlas.repeat_gait(gait, 5)
    strikes = gait.time_s[(gait.events & EVENT_HEEL_STRIKE) > 0]
    heel = rep.time_s[(rep.events & EVENT_HEEL_STRIKE) > 0]
    assert len(heel) == 6 and heel[0] == strikes[0]
    # Two cycles per recorded unit (first to last heel strike): the recording, again, and
    # its first cycle once more.
    unit = strikes[-1] - strikes[0]
    assert heel[-1] - heel[0] == pytest.approx(2 * unit + strikes[1] - strikes[0], abs=1e-9)
    assert rep.time_s[-1] == pytest.approx(heel[-1])
    lead = gait.time_s < strikes[0]
    np.testing.assert_array_equal(rep.knee_angle_rad[:lead.sum()], gait.knee_angle_rad[lead])
    mask = (gait.time_s >= strikes[0]) & (gait.time_s < strikes[-1])
    n, k = int(mask.sum()), int(lead.sum())
    np.testing.assert_array_equal(rep.knee_angle_rad[k + n:k + 2 * n], gait.knee_angle_rad[mask])
    assert np.all(np.diff(rep.time_s) > 0)


def test_fatigue_over_cycles_lowers_fitness_and_reports_each_cycle():
    common = {'subject': 'paraplegic_t10', 'cycles': 4,
              'grid': [{'axis': 'strength_scale', 'values': [1.0]}]}
    fresh = atlas.study_from_dict(common)
    tired = atlas.study_from_dict(dict(common, fatigue=True, grid=common['grid'] + [
        {'axis': 'fatigue_time_constant_s', 'values': [1.0]}]))
    row_fresh = atlas.evaluate_point(fresh, atlas.grid_points(fresh)[0])
    row_tired = atlas.evaluate_point(tired, atlas.grid_points(tired)[0])
    assert row_fresh['cycles_run'] == row_tired['cycles_run'] == 4
    fresh_cycles = json.loads(row_fresh['cycle_rms_knee_deg'])
    tired_cycles = json.loads(row_tired['cycle_rms_knee_deg'])
    assert len(tired_cycles) == 4
    for m in atlas.MUSCLE_NAMES:
        assert row_fresh[f'fitness_{m}'] == 1.0
    assert row_tired['fitness_hip_extensor'] < 0.8
    # Without fatigue the gait is tracked after the start (cycles 2-4 within 5 deg); with a
    # 1 s fatigue time constant the error grows cycle by cycle and tracking is lost.
    assert max(fresh_cycles[1:]) < 5.0 and row_fresh['failure_cycle'] == ''
    assert all(b > a for a, b in zip(tired_cycles, tired_cycles[1:]))
    assert tired_cycles[-1] > 3 * fresh_cycles[-1]
    assert row_tired['failure_cycle'] == row_tired['tracking_lost_cycle'] != ''


def test_searches_per_group_and_criterion_and_their_combinations():
    study = atlas.study_from_dict({
        'subject': 'paraplegic_t10',
        'grid': [{'axis': 'strength_scale', 'values': [1.0, 0.5]},
                 {'axis': 'activation_delay_s', 'values': [0.03, 0.05]}],
        'search': {'axis': 'strength_scale', 'muscles': ['all', 'knee_extensor'],
                   'criterion': ['verdict', 'tracking'], 'low': 0.1, 'high': 1.0}})
    tasks = atlas.search_tasks(study)
    # 2 groups x 2 criteria, each once per delay (not per grid strength).
    assert len(tasks) == 8
    assert {(s.axis.label, s.criterion) for s, _ in tasks} == {
        (f'strength_scale[{g}]', c) for g in ('all', 'knee_extensor')
        for c in ('verdict', 'tracking')}
    delays = {combo for _, combo in tasks}
    assert delays == {(('activation_delay_s[all]', 0.03),), (('activation_delay_s[all]', 0.05),)}
    assert all(s.feasible_end == 'high' for s in study.searches)
    row = {'status': 'ok', 'feasible': '1', 'tracking_within_bounds': '0'}
    assert atlas.row_feasible(row) is True
    assert atlas.row_feasible(row, 'tracking') is False
    assert atlas.row_feasible({'status': 'error'}) is None


# --- bisection -------------------------------------------------------------------------------

@pytest.mark.parametrize('per_round', [1, 3])
def test_bisection_converges_on_a_synthetic_monotone_case(per_round):
    edge = 0.3737
    search = atlas.bisect(lambda x: (x >= edge, {'limiting_muscle': 'knee_extensor'}),
                          0.05, 1.0, 0.01, per_round)
    r = search.result()
    assert r['status'] == 'found' and r['monotone']
    lo, hi = r['bracket']
    assert lo < edge <= hi and hi - lo <= 0.01 + 1e-12
    assert abs(r['boundary'] - edge) <= 0.005
    assert r['limiting_muscle'] == 'knee_extensor'
    # The scan (11 values) then about log_(k+1) of (0.095 / 0.01) rounds.
    assert r['evaluations'] <= 11 + per_round * math.ceil(math.log(9.5, per_round + 1))


def test_bisection_feasible_at_low_end_and_no_boundary_cases():
    r = atlas.bisect(lambda x: (x <= 0.07, None), 0.0, 0.2, 0.001, feasible_end='low').result()
    assert r['status'] == 'found' and r['bracket'][0] <= 0.07 < r['bracket'][1]
    assert atlas.bisect(lambda x: (True, None), 0, 1, 0.01).result()['status'] == \
        'feasible_over_range'
    assert atlas.bisect(lambda x: (False, None), 0, 1, 0.01).result()['status'] == \
        'infeasible_over_range'


def test_bisection_takes_the_change_nearest_the_feasible_end():
    """Infeasible in [0.2, 0.4), "feasible" again below (a collapsed leg): boundary at 0.4."""
    r = atlas.bisect(lambda x: (x >= 0.4 or x < 0.2, None), 0.05, 1.0, 0.01).result()
    assert r['status'] == 'found' and not r['monotone']
    assert r['bracket'][0] < 0.4 <= r['bracket'][1]


def test_boundary_search_on_the_real_gait(client, tmp_path, gait):
    study = atlas.load_study(_study(tmp_path, {
        'subject': 'paraplegic_t10',
        'search': {'axis': 'strength_scale', 'low': 0.1, 'high': 1.0, 'tolerance': 0.01}}))
    runner = atlas_cli.StudyRunner(client, study, tmp_path, show_progress=False)
    try:
        results = runner.run_searches(per_round=2)
    finally:
        runner.close()
    (r,) = results
    assert r['status'] == 'found'
    lo, hi = r['bracket']
    assert hi - lo <= 0.01 + 1e-12
    # Checked on the closed loop itself: infeasible at the bracket's low end, feasible at its
    # high end, and the limiting muscle is the one the verdict names.
    base = load_profile('paraplegic_t10')
    below = run_closed_loop(scaled_profile(base, torque_scale=lo),
                            scaled_profile(base, torque_scale=lo), gait)
    above = run_closed_loop(scaled_profile(base, torque_scale=hi),
                            scaled_profile(base, torque_scale=hi), gait)
    assert not below['verdict']['feasible'] and above['verdict']['feasible']
    assert r['limiting_muscle'] == atlas.limiting_muscle(below['metrics'])
    assert r['limiting_muscle'] in feasibility_verdict(below['metrics'])['reason']
    rows = atlas.read_results(tmp_path / atlas.RESULTS_FILE)
    assert len(rows) == r['evaluations']


# --- the runner: rows as they arrive, failures, resume --------------------------------------

def test_runner_records_a_failing_point_and_resume_skips_done_points(client, tmp_path,
                                                                     monkeypatch):
    path = _study(tmp_path, {'subject': 'paraplegic_t10', 'duration_s': 0.4, 'grid': [
        {'axis': 'strength_scale', 'values': [1.0, 0.8, 0.6]}]})
    study = atlas.load_study(path)
    points = atlas.grid_points(study)
    real = atlas.run_closed_loop

    def flaky(*args, **kwargs):
        if kwargs['plant'].profile.muscles[0].max_torque_nm < 50:
            raise FloatingPointError('plant state became non-finite (injected)')
        return real(*args, **kwargs)

    monkeypatch.setattr(atlas, 'run_closed_loop', flaky)
    runner = atlas_cli.StudyRunner(client, study, tmp_path, show_progress=False)
    assert runner.run_points(points) == 3
    runner.close()
    rows = atlas.read_results(tmp_path / atlas.RESULTS_FILE)
    assert len(rows) == 3
    failed = rows[points[2].point_id]
    assert failed['status'] == 'error' and 'injected' in failed['error']
    # A row cut by a crash is ignored and the table stays readable.
    with open(tmp_path / atlas.RESULTS_FILE, 'a') as handle:
        handle.write(f'"{points[0].point_id}",grid,1.0,ok,,1')
    assert len(atlas.read_results(tmp_path / atlas.RESULTS_FILE)) == 3
    # Resume: the two done points are skipped, the failed one runs again (now it works).
    monkeypatch.setattr(atlas, 'run_closed_loop', real)
    runner = atlas_cli.StudyRunner(client, study, tmp_path, show_progress=False)
    assert runner.run_points(points) == 1
    runner.close()
    rows = atlas.read_results(tmp_path / atlas.RESULTS_FILE)
    assert rows[points[2].point_id]['status'] == 'ok'
    assert all(r['status'] == 'ok' for r in rows.values())


@pytest.mark.parametrize('n,workers', [(1, 1), (7, 1), (40, 2), (41, 3), (5, 8)])
def test_guided_chunks_cover_every_point_once_and_end_with_single_points(n, workers):
    chunks = atlas.guided_chunks(range(n), workers)
    assert [i for c in chunks for i in c] == list(range(n))
    sizes = [len(c) for c in chunks]
    assert all(a >= b for a, b in zip(sizes, sizes[1:])) and sizes[-1] == 1
    assert sizes[0] == max(1, n // (2 * workers))
    assert sizes[-min(n, workers):] == [1] * min(n, workers)


def test_a_lost_chunk_is_an_error_row_for_each_of_its_points(client, tmp_path):
    study = atlas.load_study(_study(tmp_path, {'subject': 'paraplegic_t10', 'grid': [
        {'axis': 'strength_scale', 'values': [1.0, 0.8]}]}))
    points = atlas.grid_points(study)

    def lost(*_):
        raise OSError('worker went away (injected)')

    rows = atlas_cli.StudyRunner._rows_of(client.submit(lost, pure=False), points)
    assert [r['point_id'] for r in rows] == [p.point_id for p in points]
    assert all(r['status'] == 'error' and 'OSError: worker went away' in r['error']
               for r in rows)


def test_a_table_of_another_study_is_refused(tmp_path):
    a = atlas.study_from_dict({'subject': 'paraplegic_t10',
                               'grid': [{'axis': 'lambda2', 'values': [1.0]}]})
    b = atlas.study_from_dict({'subject': 'paraplegic_t10',
                               'grid': [{'axis': 'lambda1', 'values': [1.0]}]})
    atlas.ResultsTable(tmp_path / 'r.csv', atlas.result_columns(a)).close()
    with pytest.raises(atlas.StudyError, match='another --out'):
        atlas.ResultsTable(tmp_path / 'r.csv', atlas.result_columns(b))


# --- Monte Carlo ---------------------------------------------------------------------------

def test_wilson_interval_known_answer():
    lo, hi = atlas.wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    assert atlas.wilson_interval(0, 20)[0] == 0.0


def test_monte_carlo_draws_follow_the_identified_intervals(tmp_path):
    identified = 'bags/simulated/example_output/subject.yaml'
    profile = load_profile(identified)
    key = 'muscles.knee_extensor.max_torque_nm'
    interval = profile.intervals()[key]
    study = atlas.study_from_dict({'subject': str(_repo() / identified), 'monte_carlo': {
        'samples': 4000, 'seed': 3, 'parameters': [key],
        'intervals': {'passive.knee.c1_nm': [5.0, 9.0]}}})
    assert study.monte_carlo.parameters == (key,)
    points = atlas.monte_carlo_points(study)
    values = np.array([dict(p.values)[key] for p in points])
    assert values.mean() == pytest.approx(profile.muscles[3].max_torque_nm,
                                          abs=4 * interval.std_error / math.sqrt(4000))
    assert values.std() == pytest.approx(interval.std_error, rel=0.05)
    assert [p.point_id for p in atlas.monte_carlo_points(study)[:5]] == \
        [p.point_id for p in points[:5]]
    plant, controller, _ = atlas.realize(study, points[0])
    assert plant.muscles[3].max_torque_nm == dict(points[0].values)[key]
    assert controller.muscles[3].max_torque_nm == profile.muscles[3].max_torque_nm


def test_monte_carlo_summary_counts_failures_as_not_feasible():
    rows = [{'kind': 'montecarlo', 'status': 'ok', 'feasible': str(int(i < 6)),
             'rms_hip_deg': str(i), 'rms_knee_deg': str(2 * i), 'max_hip_deg': '1',
             'max_knee_deg': '1', 'mean_excitation': '0.1',
             'limiting_muscle': '' if i < 6 else 'hip_extensor'} for i in range(9)]
    rows.append({'kind': 'montecarlo', 'status': 'error', 'error': 'diverged'})
    s = atlas.monte_carlo_summary(rows)
    assert s['samples'] == 10 and s['failed_points'] == 1 and s['feasible'] == 6
    assert s['probability_feasible'] == 0.6
    assert s['quantiles']['rms_knee_deg']['q50'] == 8.0
    assert s['limiting_muscles'] == {'hip_extensor': 3}


def test_report_of_a_grid_study_draws_the_heat_map(client, tmp_path):
    path = _study(tmp_path, {'subject': 'paraplegic_t10', 'duration_s': 0.4, 'grid': [
        {'axis': 'strength_scale', 'values': [1.0, 0.5]}, {'axis': 'lambda2',
                                                           'values': [0.5, 1.0]}]})
    study = atlas.load_study(path)
    json_path, record = atlas_cli._start_study_json(tmp_path, study, resume=False)
    atlas_cli._write_json(json_path, record)
    runner = atlas_cli.StudyRunner(client, study, tmp_path, show_progress=False)
    runner.run_points(atlas.grid_points(study))
    runner.close()
    report = make_report(tmp_path).read_text()
    assert (tmp_path / 'atlas_heatmap.png').stat().st_size > 10000
    assert '![strength_scale[all] x lambda2](atlas_heatmap.png)' in report
    assert report.count('| ok |') == 4


def _repo():
    return Path(__file__).resolve().parents[3]

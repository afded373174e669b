"""The atlas on clusters of processes: the local default, an external cluster, a killed worker.

- ``atlas run --workers 2`` (a local cluster of two worker processes) gives the table of a
  hand loop over ``run_closed_loop``; its failing points are rows with their error.
- A cluster started here as processes (``dask scheduler`` and two ``dask worker``, with empty
  compile caches) gives the same table through ``--scheduler``, and compiles each library of
  the study's two model structures once, not once per worker or per point.
- A worker killed (SIGKILL, nanny and worker) while the study runs: its points are rerun on
  the other worker and the table is complete.
"""

import csv
import json
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time

from dask.distributed import Client
from fes_common.testing import child_env, executable_path
from fes_controller.offline import run_closed_loop
from fes_model.gait_reference import load_reference_gait
from fes_model.conventions import MUSCLE_NAMES
from fes_model.profile import load_profile, profile_with_overrides, scaled_profile
import pytest
import yaml

from fes_bringup import atlas

METRICS = ('status', 'feasible', 'rms_hip_deg', 'rms_knee_deg', 'max_hip_deg', 'max_knee_deg',
           'mean_excitation', 'cost_total', 'saturation_hip_extensor', 'limiting_muscle',
           'first_saturated_muscle', 'solver_failures')
TINY = {
    'name': 'tiny', 'subject': 'able_bodied', 'duration_s': 1.2,
    # 5 x the able-bodied hip extensor (1035 N m) is outside the profile's range: those points
    # fail (a row with the error) and the study goes on. Two delays: two model structures.
    'grid': [{'axis': 'strength_scale', 'values': [0.5, 0.15, 5.0]},
             {'axis': 'activation_delay_s', 'values': [0.03, 0.04]},
             {'axis': 'lambda2', 'values': [1.0]}],
}
TIMEOUT_S = 240


def _atlas(args, env=None, timeout=TIMEOUT_S):
    proc = subprocess.run([executable_path('fes_bringup', 'atlas'), *args], env=child_env(env),
                          capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def _table(out):
    with open(Path(out) / atlas.RESULTS_FILE, newline='') as handle:
        rows = list(csv.DictReader(handle))
    return {r['point_id']: r for r in rows}


@pytest.fixture(scope='module')
def tiny_study(tmp_path_factory):
    path = tmp_path_factory.mktemp('study') / 'tiny.yaml'
    path.write_text(yaml.safe_dump(TINY))
    return path


@pytest.fixture(scope='module')
def local_table(tiny_study, tmp_path_factory):
    out = tmp_path_factory.mktemp('local')
    _atlas(['run', str(tiny_study), '--out', str(out), '--workers', '2', '--no-progress'])
    return out


def test_tiny_study_on_the_local_default_equals_a_hand_loop(local_table):
    table = _table(local_table)
    assert len(table) == 6
    gait = load_reference_gait()
    base = load_profile('able_bodied')
    for row in table.values():
        scale = float(row['strength_scale[all]'])
        if scale == 5.0:
            assert row['status'] == 'error'
            assert "'muscles.hip_extensor.max_torque_nm'" in row['error']
            assert 'allowed range' in row['error']
            continue
        delay = float(row['activation_delay_s[all]'])
        person = profile_with_overrides(scaled_profile(base, torque_scale=scale), {
            f'muscles.{m}.activation.delay_s': delay for m in MUSCLE_NAMES})
        run = run_closed_loop(person, person, gait, duration_s=1.2,
                              lambda2=float(row['lambda2']))
        m = run['metrics']
        assert row['status'] == 'ok'
        for key in ('rms_hip_deg', 'rms_knee_deg', 'max_hip_deg', 'max_knee_deg',
                    'mean_excitation', 'cost_total'):
            assert float(row[key]) == pytest.approx(m[key], rel=1e-9, abs=1e-12), key
        assert int(row['feasible']) == int(run['verdict']['feasible'])
        assert row['compiles'] == '0'
    # Both workers took points; the report was made.
    assert len({r['worker'] for r in table.values()}) == 2
    assert (Path(local_table) / 'report.md').is_file()


class DaskCluster:
    """``dask scheduler`` and ``dask worker`` processes, each in its own process group."""

    def __init__(self, folder, n_workers, env):
        self.folder = Path(folder)
        self.env = child_env(env)
        self.dask = shutil.which('dask', path=os.path.dirname(sys.executable)) or 'dask'
        self.file = self.folder / 'scheduler.json'
        self.scheduler = self._start(['scheduler', '--port', '0', '--no-dashboard',
                                      '--scheduler-file', str(self.file)], 'scheduler')
        self.address = self._scheduler_address(60.0)
        self.workers = [self._start(['worker', self.address, '--nthreads', '1',
                                     '--no-dashboard'], f'worker{i}') for i in range(n_workers)]
        self._wait_workers(n_workers)

    def _scheduler_address(self, timeout_s):
        """Read the scheduler's address from its file once the file is whole.

        The scheduler writes the file after creating it: read as soon as it existed, it was
        once empty (a JSONDecodeError in a whole-suite run), so it is read until it parses.
        """
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                return json.loads(self.file.read_text())['address']
            except (OSError, ValueError, KeyError):
                if self.scheduler.poll() is not None:
                    break
                time.sleep(0.1)
        log = (self.folder / 'scheduler.log').read_text()
        raise AssertionError(f'the dask scheduler wrote no address to {self.file} '
                             f'(exit code {self.scheduler.poll()}):\n{log}')

    def _start(self, args, name):
        log = open(self.folder / f'{name}.log', 'w')
        return subprocess.Popen([self.dask, *args], env=self.env, stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True)

    def _wait_workers(self, n):
        with Client(self.address, timeout='30s') as client:
            client.wait_for_workers(n, timeout=60)

    def kill_group(self, proc):
        """SIGKILL a process group (the nanny and its worker)."""
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)

    def close(self):
        """Stop every process of the cluster."""
        for proc in self.workers + [self.scheduler]:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in self.workers + [self.scheduler]:
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)


@pytest.fixture(scope='module')
def external(tmp_path_factory):
    folder = tmp_path_factory.mktemp('cluster')
    # Empty compile caches shared by the two workers (one machine, one disk).
    caches = {'FES_MODEL_CACHE_DIR': str(folder / 'model_cache'),
              'FES_CONTROLLER_CACHE': str(folder / 'controller_cache')}
    cluster = DaskCluster(folder, 2, caches)
    yield cluster
    cluster.close()


def test_external_cluster_gives_the_same_table_and_compiles_once(tiny_study, local_table,
                                                                 external, tmp_path):
    out = tmp_path / 'external'
    _atlas(['run', str(tiny_study), '--out', str(out), '--scheduler', external.address,
            '--no-progress', '--no-report'])
    local, remote = _table(local_table), _table(out)
    assert sorted(local) == sorted(remote)
    for pid, row in local.items():
        for key in METRICS:
            assert remote[pid][key] == row[key], (pid, key)
        assert remote[pid]['error'] == row['error']
    assert len({r['worker'] for r in remote.values()}) == 2
    run = json.loads((out / 'study.json').read_text())['runs'][-1]
    # Two model structures (the delays), compiled from empty caches: each library once (by
    # the warm-up tasks), none twice by the two workers, none by a point. The structures share
    # the plant chunk and the C kernels and have their own prediction functions.
    assert run['compiles'] == len(run['compiled_libraries'])
    names = [lib.rsplit('_', 1)[0] for lib in run['compiled_libraries']]
    assert names.count('plant_chunk_20') == 1 and names.count('fes_box_qp') == 1
    assert names.count('fes_mpc_lin_full') == 2 and names.count('fes_mpc_roll_full') == 2
    assert all(r['compiles'] == '0' for r in remote.values())


def test_a_killed_worker_still_gives_the_whole_table(external, tmp_path):
    study = tmp_path / 'kill.yaml'
    n = 24
    study.write_text(yaml.safe_dump({
        'name': 'kill', 'subject': 'paraplegic_t10',
        'grid': [{'axis': 'strength_scale', 'range': {'start': 1.0, 'stop': 0.25, 'num': n}}]}))
    out = tmp_path / 'out'
    proc = subprocess.Popen([executable_path('fes_bringup', 'atlas'), 'run', str(study),
                             '--out', str(out), '--scheduler', external.address,
                             '--no-progress', '--no-report'], env=child_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + TIMEOUT_S
        victim = None
        while victim is None and time.monotonic() < deadline and proc.poll() is None:
            rows = atlas.read_results(out / atlas.RESULTS_FILE)
            if len(rows) >= 2:
                pids = {int(r['worker'].rsplit(':', 1)[1]) for r in rows.values()}
                for worker in external.workers:
                    if any(_group(pid) == worker.pid for pid in pids):
                        victim = worker
                        break
            time.sleep(0.05)
        assert victim is not None, 'no row from a worker arrived before the study ended'
        done_before_kill = len(atlas.read_results(out / atlas.RESULTS_FILE))
        external.kill_group(victim)
        output, _ = proc.communicate(timeout=TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, output[-3000:]
    assert done_before_kill < n, 'the study ended before the worker was killed'
    rows = atlas.read_results(out / atlas.RESULTS_FILE)
    assert len(rows) == n
    assert all(r['status'] == 'ok' for r in rows.values()), [
        r['error'] for r in rows.values() if r['status'] != 'ok']


def _group(pid):
    try:
        return os.getpgid(pid)
    except ProcessLookupError:
        return None

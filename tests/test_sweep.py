"""``rwbike sweep``: configurations, the same table on 1 or 2 local workers and on a Dask
cluster, and resuming after a worker was killed.

Needs the sourced workspace (``bash scripts/ws.sh python -m pytest tests/test_sweep.py``).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time

import pytest
import yaml

from rwbike_bringup import cli
from rwbike_bringup.sweep import plots
from rwbike_bringup.sweep.config import ConfigError, build_cases, case_count, load, parse
from rwbike_bringup.sweep.executor import DaskExecutor, LocalExecutor, check_scheduler_address
from rwbike_bringup.sweep.runner import run_sweep
from rwbike_bringup.sweep.table import LOST_FILE, RESULTS_FILE, WORKERS_FILE, read_results

#: A small sweep: 12 short cases over the three strategies and both sensings.
SMALL = {
    'mode': 'grid', 'seed': 5, 'duration_s': 3.0, 'strategies': ['lqr', 'lmpc', 'nmpc'],
    'sensing': ['ideal', 'imu'], 'initial_state': {'tilt_deg': [1.0, 3.05]},
    'model_errors': {'wheel_inertia_kgm2': 0.1},
}
#: How long a test waits for a process (s): a loaded machine is slow.
WAIT_S = 120.0


def _write(tmp_path, data, name='small.yaml'):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope='module')
def reference(tmp_path_factory):
    """The small sweep on one local worker: (config file, its results.csv text)."""
    folder = tmp_path_factory.mktemp('sweep')
    config_file = _write(folder, SMALL)
    with LocalExecutor(1) as executor:
        result = run_sweep(load(str(config_file)), folder / 'one', executor)
    assert result.complete and result.ran == 12
    return config_file, (folder / 'one' / RESULTS_FILE).read_text()


def test_the_table_has_a_row_per_case_in_case_order(reference):
    _, text = reference
    rows = read_results_text(text)
    assert [int(r['case']) for r in rows] == list(range(12))
    assert {r['strategy'] for r in rows} == {'lqr', 'lmpc', 'nmpc'}
    by_tilt = {(r['tilt_deg'], r['sensing'], r['strategy']): r['outcome'] for r in rows}
    assert all(by_tilt[('1.0', s, g)] == 'recovered' for s in ('ideal', 'imu')
               for g in ('lqr', 'lmpc', 'nmpc'))
    assert all(r['error_wheel_inertia_kgm2'] == '0.1' for r in rows)


def read_results_text(text):
    import csv
    import io
    return list(csv.DictReader(io.StringIO(text)))


def test_two_local_workers_give_the_same_table(reference, tmp_path):
    config_file, text = reference
    with LocalExecutor(2) as executor:
        result = run_sweep(load(str(config_file)), tmp_path / 'two', executor, plot=False)
        # One BLAS thread per worker: any module-level function runs there, os.getenv too.
        seen = {}
        executor.run(os.getenv, [(0, 'OPENBLAS_NUM_THREADS'), (1, 'OMP_NUM_THREADS')],
                     seen.__setitem__, seen.__setitem__)
    assert seen == {0: '1', 1: '1'}
    assert result.complete
    assert (tmp_path / 'two' / RESULTS_FILE).read_text() == text


def test_a_dask_cluster_with_two_workers_gives_the_same_table(reference, tmp_path):
    from distributed import LocalCluster

    config_file, text = reference
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host='127.0.0.1',
                      dashboard_address=None) as cluster:
        with DaskExecutor(cluster.scheduler_address) as executor:
            assert executor.workers == 2
            # One BLAS thread per worker (Dask's nanny sets it before the worker starts).
            threads = executor.client.run(lambda: os.environ.get('OPENBLAS_NUM_THREADS'))
            assert set(threads.values()) == {'1'}
            result = run_sweep(load(str(config_file)), tmp_path / 'dask', executor,
                               plot=False)
    assert result.complete
    assert (tmp_path / 'dask' / RESULTS_FILE).read_text() == text


def test_there_is_a_figure_per_varying_axis(tmp_path):
    config = parse({'mode': 'monte_carlo', 'samples': 12, 'strategies': ['lqr', 'nmpc'],
                    'initial_state': {'tilt_deg': {'min': 1.0, 'max': 3.0}},
                    'model_errors': {'bike_mass_kg': [-0.2, 0.2], 'gear_ratio': 0.1}})
    cases = build_cases(config)
    # Outcomes made up for the drawing only: every other case recovered.
    results = {c.index: {'outcome': 'recovered' if c.index % 2 else 'fell'} for c in cases}
    paths = plots.draw(config, cases, results, tmp_path)
    assert [p.name for p in paths] == ['recovery_rate.png', 'recovered_vs_tilt_deg.png',
                                       'recovered_vs_error_bike_mass_kg.png']
    assert all(p.stat().st_size > 1000 for p in paths)


def test_the_bundled_robustness_example_has_100_cases_over_three_strategies():
    config = load('robustness')
    cases = build_cases(config)
    assert case_count(config) == len(cases) >= 100
    assert {c.task.strategy for c in cases} == {'lqr', 'lmpc', 'nmpc'}
    assert cases == build_cases(load('robustness'))  # the same draws every time
    masses = {c.task.plant.params().bike_mass_kg for c in cases}
    assert len(masses) == config.samples
    assert all(20.1 * 0.8 <= m <= 20.1 * 1.2 for m in masses)
    # Every strategy and sensing is run on the same draws.
    first = [c for c in cases if c.sample == 0]
    assert len({(c.task.x0, c.task.plant, c.task.noise_seed) for c in first}) == 1


@pytest.mark.parametrize('change,match', [
    ({'speed': 3}, r"unknown key\(s\) \['speed'\]"),
    ({'strategies': ['lqr', 'pid']}, "strategies: unknown value 'pid'"),
    ({'initial_state': {'tilt_deg': {'min': 3.0, 'max': 1.0, 'steps': 3}}},
     r'initial_state.tilt_deg: impossible range: min 3.0 > max 1.0'),
    ({'initial_state': {'tilt_deg': []}}, 'initial_state.tilt_deg: empty list'),
    ({'initial_state': {'tilt_deg': {'min': 1.0, 'max': 2.0}}},
     'initial_state.tilt_deg: a grid range needs steps'),
    ({'initial_state': {'tilt_deg': 95.0}}, 'initial_state.tilt_deg: 95.0 is out of range'),
    ({'initial_state': {'tilt': 1.0}}, r"initial_state: unknown key\(s\) \['tilt'\]"),
    ({'model_errors': {'mass': 0.1}}, r"model_errors: unknown parameter\(s\) \['mass'\]"),
    ({'model_errors': {'bike_mass_kg': -1.0}}, 'model_errors.bike_mass_kg: -1.0 is out'),
    ({'mode': 'random'}, "mode: unknown mode 'random'"),
    ({'samples': 10}, 'samples: is for mode monte_carlo'),
    ({'duration_s': 0.5}, 'duration_s: must be from 1 to 60 s'),
    ({'delay_ticks': []}, 'delay_ticks: empty list'),
    ({'sensing': []}, 'sensing: must be a non-empty list'),
])
def test_bad_configurations_name_the_key(change, match):
    with pytest.raises(ConfigError, match=match):
        parse({**SMALL, **change})


def test_monte_carlo_ranges_have_no_steps():
    with pytest.raises(ConfigError, match='steps is for a grid'):
        parse({'mode': 'monte_carlo', 'initial_state': {
            'tilt_deg': {'min': 1.0, 'max': 2.0, 'steps': 3}}})


def test_an_unknown_file_lists_the_bundled_examples():
    with pytest.raises(ConfigError, match=r"bundled examples: \['robustness'\]"):
        load('no-such-sweep')


@pytest.mark.parametrize('address', ['127.0.0.1:8786', 'http://host:1', 'tcp://host',
                                     'tcp://:8786'])
def test_a_malformed_scheduler_address_is_refused(address):
    with pytest.raises(ValueError, match='must be a Dask scheduler address'):
        check_scheduler_address(address)


def test_an_unreachable_scheduler_is_reported_before_any_work(tmp_path, capsys):
    out = tmp_path / 'never'
    # Port 9 (discard) on the loopback: nothing listens there.
    code = cli.main(['sweep', str(_write(tmp_path, SMALL)), '--out', str(out),
                     '--scheduler', 'tcp://127.0.0.1:9'])
    assert code == 2
    assert 'cannot reach the Dask scheduler at tcp://127.0.0.1:9' in capsys.readouterr().err
    assert not out.exists()


def test_a_bad_file_is_reported_before_any_work(tmp_path, capsys):
    out = tmp_path / 'never'
    code = cli.main(['sweep', str(_write(tmp_path, {**SMALL, 'samples': 0})), '--out',
                     str(out), '--workers', '1'])
    assert code == 2
    assert 'samples' in capsys.readouterr().err
    assert not out.exists()


def test_an_occupied_folder_needs_resume(reference, tmp_path):
    config_file, _ = reference
    (tmp_path / 'x').write_text('')
    with LocalExecutor(1) as executor:
        with pytest.raises(ValueError, match='already holds other files'):
            run_sweep(load(str(config_file)), tmp_path, executor)
        with pytest.raises(ValueError, match='--resume: .* holds no sweep'):
            run_sweep(load(str(config_file)), tmp_path, executor, resume=True)


def _poll(predicate, what: str, timeout_s: float = WAIT_S):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.02)
    pytest.fail(f'timed out waiting for {what}')


def _workers_file(folder):
    try:
        return json.loads((folder / WORKERS_FILE).read_text())
    except (OSError, ValueError):
        return {}


def _held(folder, pid: int):
    """``(case,)`` the sweep says worker ``pid`` holds, or None."""
    case = _workers_file(folder).get(str(pid))
    return None if case is None else (case,)


def _journal(folder) -> set:
    """The cases in the journal (a line being written is skipped)."""
    try:
        lines = (folder / 'journal.jsonl').read_text().splitlines()
    except OSError:
        return set()
    cases = set()
    for line in lines:
        try:
            cases.add(json.loads(line)['case'])
        except ValueError:
            pass
    return cases


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_a_killed_worker_loses_only_its_case_and_resume_runs_just_it(reference, tmp_path):
    config_file, text = reference
    rwbike = shutil.which('rwbike')
    assert rwbike, 'run the tests in the sourced workspace (bash scripts/ws.sh ...)'
    out = tmp_path / 'killed'
    argv = [rwbike, 'sweep', str(config_file), '--out', str(out), '--workers', '2',
            '--no-plots']
    sweep = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    victim = None
    try:
        # Freeze a worker once it has a case. What the sweep says it holds may be a case it
        # finished just before it froze (its answer not read yet), so watch until two more
        # cases are finished by the other worker: by then the sweep has read everything the
        # frozen one had sent, and a case still held is one it can never finish.
        pid = int(_poll(lambda: next((p for p, c in _workers_file(out).items()
                                      if c is not None), None), 'a worker with a case'))
        victim = pid
        os.kill(pid, signal.SIGSTOP)
        while True:
            (case,) = _poll(lambda: _held(out, pid), 'a case for the frozen worker')
            target = len(_journal(out)) + 2
            _poll(lambda n=target: len(_journal(out)) >= n, 'two more finished cases')
            if _held(out, pid) == (case,) and case not in _journal(out):
                break
        os.kill(pid, signal.SIGKILL)
        _, err = sweep.communicate(timeout=WAIT_S)
    finally:
        if sweep.poll() is None:
            sweep.kill()
            sweep.wait(timeout=10)
        for p in _workers_file(out):
            if _alive(int(p)):
                os.kill(int(p), signal.SIGKILL)
    assert sweep.returncode == 1, err
    assert f'case {case}: worker pid {victim} died (signal 9)' in err
    lost = json.loads((out / LOST_FILE).read_text())
    assert [entry['case'] for entry in lost] == [case]
    rows = read_results(out / RESULTS_FILE)
    assert [int(r['case']) for r in rows] == [i for i in range(12) if i != case]

    code = cli.main(['sweep', str(config_file), '--out', str(out), '--workers', '1',
                     '--resume', '--json', '--no-plots'])
    assert code == 0
    assert (out / RESULTS_FILE).read_text() == text
    assert not (out / LOST_FILE).exists()
    assert _journal(out) == set(range(12))

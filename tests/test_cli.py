"""The installed ``rwbike`` console script, run as a subprocess (offline subcommands).

Needs the sourced workspace (``bash scripts/ws.sh python -m pytest tests/test_cli.py``), so
that ``rwbike`` is on PATH exactly as a user has it.
"""

from __future__ import annotations

import csv
import json
import math
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

# The paper's printed numbers (Kanjanawanishkul 2015), as expected values.
EQ12_A = [[0, 1, 0, 0], [22.4350, 0, 0, 0.1670], [0, 0, 0, 1], [-22.4350, 0, 0, -9.0445]]
EQ12_B = [0, -0.2918, 0, 15.7983]
EIGENVALUES = [0.0, 4.7077, -4.6458, -9.1064]
PAPER_K = [-435.5414, -92.4958, -0.0095, -1.1245]
TABLES = {  # tilt_deg -> strategy -> (MAE, max overshoot, settling time)
    1.0: {'lqr': (0.0017, 0.0043, 1.42), 'lmpc': (0.0017, 0.0043, 1.42),
          'nmpc': (0.0018, 0.0043, 1.45)},
    3.0: {'lqr': (0.0133, 0.0205, 2.16), 'lmpc': (0.0133, 0.0205, 2.16),
          'nmpc': (0.0132, 0.0202, 2.20)},
}
CRITERIA = ('mae_rad', 'max_overshoot_rad', 'settling_time_s')
STRATEGIES = ('lqr', 'lmpc', 'nmpc')


@pytest.fixture(scope='module')
def rwbike():
    path = shutil.which('rwbike')
    if path is None:
        pytest.fail('the rwbike console script is not on PATH; run the tests in the sourced '
                    'workspace: bash scripts/ws.sh python -m pytest tests/test_cli.py')
    return path


def run(exe: str, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([exe, *args], capture_output=True, text=True, timeout=timeout)


def strict_json(text: str):
    """Parse JSON, refusing NaN/Infinity (which strict JSON does not have)."""
    def refuse(name):
        raise ValueError(f'non-strict JSON constant {name}')
    return json.loads(text, parse_constant=refuse)


def run_json(exe: str, *args: str, expect_code: int = 0):
    proc = run(exe, *args, '--json')
    assert proc.returncode == expect_code, proc.stderr
    assert 'Traceback' not in proc.stderr
    return strict_json(proc.stdout)


# --- rwbike model -------------------------------------------------------------------------

def test_model_paper_reproduces_eq12_and_eigenvalues(rwbike):
    info = run_json(rwbike, 'model', '--preset', 'paper')
    np.testing.assert_allclose(np.round(info['A'], 4), EQ12_A, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.round(info['B'], 4), EQ12_B, rtol=0, atol=1e-12)
    np.testing.assert_allclose(sorted(info['eigenvalues']), sorted(EIGENVALUES), atol=1e-3)
    assert info['controllability_rank'] == 4 and info['controllable'] is True


@pytest.mark.parametrize('preset', ['paper', 'table1'])
def test_model_matrices_follow_the_lumped_constants(rwbike, preset):
    info = run_json(rwbike, 'model', '--preset', preset)
    a, b = info['a_kgm2'], info['b_nm']
    assert b == pytest.approx((20.1 * 0.25 + 3.7 * 0.35) * 9.81)
    assert info['A'][1][0] == pytest.approx(b / a)
    assert info['A'][3][0] == pytest.approx(-b / a)
    eig = np.linalg.eigvals(np.array(info['A']))
    np.testing.assert_allclose(sorted(eig.real), sorted(info['eigenvalues']), atol=1e-9)
    assert max(info['eigenvalues']) > 0  # open loop unstable for both presets


# --- rwbike design ------------------------------------------------------------------------

def test_design_default_is_the_papers_gain(rwbike):
    info = run_json(rwbike, 'design', 'lqr')
    assert info['design'] == 'discrete' and info['dt_s'] == 0.01
    K = np.array(info['K'])
    # Within 0.5 %, or within the paper's printed rounding (4 decimals: -0.0095 is -0.00955).
    tolerance = np.maximum(0.005 * np.abs(PAPER_K), 5e-5)
    assert np.all(np.abs(K - PAPER_K) <= tolerance), K


@pytest.mark.parametrize('extra', [[], ['--discretisation', 'zoh'], ['--continuous'],
                                   ['--preset', 'table1'], ['--q', '100,100,0.0001,0',
                                                            '--r', '0.01']])
def test_design_closed_loop_is_stable(rwbike, extra):
    info = run_json(rwbike, 'design', 'lqr', *extra)
    eig = [complex(v['real'], v['imag']) for v in info['closed_loop_eigenvalues']]
    assert len(eig) == 4
    if info['eigenvalue_domain'] == 's':
        assert all(v.real < 0 for v in eig)
    else:
        assert all(abs(v) < 1 for v in eig)
    assert info['closed_loop_stable'] is True


def test_design_continuous_differs_from_discrete(rwbike):
    discrete = run_json(rwbike, 'design', 'lqr')['K']
    continuous = run_json(rwbike, 'design', 'lqr', '--continuous')['K']
    assert abs(continuous[0] - discrete[0]) > 1.0  # CARE gives about -445.6 against -435.5


# --- rwbike simulate ----------------------------------------------------------------------

@pytest.mark.parametrize('strategy', STRATEGIES)
def test_simulate_reports_finite_criteria_within_the_limit(rwbike, strategy):
    info = run_json(rwbike, 'simulate', '--strategy', strategy, '--tilt-deg', '1',
                    '--duration', '3')
    assert info['strategy'] == strategy
    for name in CRITERIA:
        assert isinstance(info['criteria'][name], float) and math.isfinite(
            info['criteria'][name]), info['criteria']
    assert 0 < info['max_abs_voltage_v'] <= 12.0
    assert info['control_ticks'] == 300
    assert info['solver_failures'] == 0
    assert abs(info['final_state'][0]) < 1e-3  # upright again
    assert info['fell'] is False


@pytest.mark.parametrize('estimator', ['kalman', 'complementary'])
def test_simulate_with_imu_sensing_reports_the_true_criteria_and_the_estimator_error(
        rwbike, estimator):
    info = run_json(rwbike, 'simulate', '--sensing', 'imu', '--estimator', estimator,
                    '--tilt-deg', '1', '--seed', '4', '--hold', '1.0')
    assert info['sensing'] == 'imu' and info['control_ticks'] == 300
    e = info['estimate']
    assert e['estimator'] == estimator and e['hold_s'] == pytest.approx(1.0)
    assert e['rejected_samples'] == 0
    assert 0 < e['mean_abs_error_rad'] < e['max_abs_error_rad'] < 0.02
    assert abs(e['gyro_bias_estimate_at_end_rad_s'] - 0.01) < 0.005  # the plant's 0.01
    assert math.isfinite(info['criteria']['mae_rad']) and info['fell'] is False
    ideal = run_json(rwbike, 'simulate', '--tilt-deg', '1')
    assert ideal['estimate'] is None and ideal['sensing'] == 'ideal'
    assert info['criteria']['mae_rad'] > ideal['criteria']['mae_rad']


def test_simulate_says_when_the_bike_falls(rwbike):
    info = run_json(rwbike, 'simulate', '--tilt-deg', '10', '--duration', '1.5')
    assert info['fell'] is True and info['max_abs_tilt_rad'] > math.pi / 2
    assert info['criteria']['settling_time_s'] is None  # not settled: null in strict JSON


@pytest.mark.parametrize('strategy, solver', [('nmpc', 'ipopt'), ('lmpc', 'osqp')])
def test_simulate_solver_option_reaches_the_mpc(rwbike, strategy, solver):
    default = run_json(rwbike, 'simulate', '--strategy', strategy, '--duration', '0.3')
    chosen = run_json(rwbike, 'simulate', '--strategy', strategy, '--duration', '0.3',
                      '--solver', solver)
    assert chosen['solver'] == solver and default['solver'] is None
    assert chosen['max_abs_voltage_v'] == pytest.approx(default['max_abs_voltage_v'],
                                                        rel=1e-3)


def test_simulate_csv_is_written_and_not_overwritten(rwbike, tmp_path):
    target = tmp_path / 'run.csv'
    proc = run(rwbike, 'simulate', '--strategy', 'lqr', '--duration', '0.5', '--csv',
               str(target))
    assert proc.returncode == 0, proc.stderr
    with open(target, newline='') as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 501
    t = [float(r['t_s']) for r in rows]
    assert t[0] == 0.0 and t[-1] == pytest.approx(0.5) and all(np.diff(t) > 0)
    assert float(rows[0]['tilt_rad']) == pytest.approx(math.radians(1.0))
    assert all(abs(float(r['voltage_v'])) <= 12.0 for r in rows)
    before = target.read_text()

    again = run(rwbike, 'simulate', '--duration', '0.2', '--csv', str(target))
    assert again.returncode != 0 and 'Traceback' not in again.stderr
    assert re.search(re.escape(str(target)) + '.*exists.*--force', again.stderr)
    assert target.read_text() == before

    forced = run(rwbike, 'simulate', '--duration', '0.2', '--csv', str(target), '--force')
    assert forced.returncode == 0, forced.stderr
    assert len(target.read_text().splitlines()) == 1 + 201


# --- rwbike paper (rwbike demo, the study over ROS 2: tests/test_demo.py) --------------

@pytest.fixture(scope='module')
def paper(rwbike):
    return run_json(rwbike, 'paper')


def test_paper_has_every_row_with_the_papers_values(paper):
    rows = {(r['tilt_deg'], r['strategy'], r['criterion']): r for r in paper['rows']}
    assert len(rows) == len(paper['rows']) == 2 * 3 * 3
    for tilt, table in TABLES.items():
        for strategy, values in table.items():
            for name, expected in zip(CRITERIA, values):
                row = rows[(tilt, strategy, name)]
                assert row['paper_value'] == expected
                assert row['difference_pct'] == pytest.approx(
                    100 * (row['value'] - expected) / expected)
                assert row['exceeds_tolerance'] == (abs(row['difference_pct']) > 10)


def test_paper_required_rows_are_within_ten_percent(paper):
    required = [r for r in paper['rows'] if r['required']]
    assert {(r['tilt_deg'], r['criterion']) for r in required} == (
        {(1.0, c) for c in CRITERIA} | {(3.0, 'max_overshoot_rad')})
    assert len(required) == 3 * 4
    for row in required:
        assert abs(row['difference_pct']) <= 10, row
    assert paper['required_ok'] is True


@pytest.mark.parametrize('option, solver', [('--nmpc-solver', s) for s in
                                            ('sqp', 'rti', 'rti_c', 'ipopt')]
                         + [('--lmpc-solver', s) for s in ('osqp', 'daqp')])
def test_paper_is_reproduced_by_every_solver(rwbike, option, solver):
    strategy = 'nmpc' if option == '--nmpc-solver' else 'lmpc'
    result = run_json(rwbike, 'paper', '--strategy', strategy, option, solver)
    assert result['settings']['strategy_options'] == {strategy: {'solver': solver}}
    required = [r for r in result['rows'] if r['required']]
    assert len(required) == 4 and result['required_ok'] is True
    for row in required:
        assert abs(row['difference_pct']) <= 10, row


def test_paper_runs_match_rows_and_respect_the_limit(paper):
    for r in paper['runs']:
        assert r['max_abs_voltage_v'] <= 12.0
        for name in CRITERIA:
            (row,) = [x for x in paper['rows'] if (x['tilt_deg'], x['strategy'],
                                                   x['criterion']) ==
                      (r['tilt_deg'], r['strategy'], name)]
            assert row['value'] == r['criteria'][name]
    at_1 = [r for r in paper['runs'] if r['tilt_deg'] == 1.0]
    at_3 = [r for r in paper['runs'] if r['tilt_deg'] == 3.0]
    assert all(r['max_abs_voltage_v'] < 12.0 for r in at_1)  # Table 2: no saturation
    assert all(r['max_abs_voltage_v'] == 12.0 for r in at_3)  # Table 3: saturated


# --- bad input ----------------------------------------------------------------------------

@pytest.mark.parametrize('argv, bad', [
    (['model', '--preset', 'tabel1'], 'tabel1'),
    (['design', 'lqr', '--preset', 'real'], 'real'),
    (['design', 'pid'], 'pid'),
    (['design', 'lqr', '--dt', '0'], "'0'"),
    (['design', 'lqr', '--dt', '-0.01'], '-0.01'),
    (['design', 'lqr', '--r', 'nan'], 'nan'),
    (['design', 'lqr', '--q', '1000,0,0.001'], '1000,0,0.001'),
    (['design', 'lqr', '--q', '1000,-1,0,0'], '1000,-1,0,0'),
    (['simulate', '--strategy', 'pid'], 'pid'),
    (['simulate', '--duration', '0'], "'0'"),
    (['simulate', '--duration', '-3'], '-3'),
    (['simulate', '--duration', 'inf'], 'inf'),
    (['simulate', '--horizon', '0'], "'0'"),
    (['simulate', '--horizon', '2.5'], '2.5'),
    (['simulate', '--tilt-deg', 'nan'], 'nan'),
    (['simulate', '--tilt-deg', '95'], '95'),
    (['simulate', '--strategy', 'lqr', '--solver', 'ipopt'], 'ipopt'),
    (['simulate', '--strategy', 'nmpc', '--solver', 'snopt'], 'snopt'),
    (['simulate', '--strategy', 'lmpc', '--solver', 'ipopt'], "unknown LMPC solver 'ipopt'"),
    (['paper', '--nmpc-solver', 'sqpmethod'], 'sqpmethod'),
    (['paper', '--lmpc-solver', 'gurobi'], 'gurobi'),
    (['simulate', '--csv', '/nonexistent-dir/run.csv'], '/nonexistent-dir'),
    (['simulate', '--sensing', 'gps'], 'gps'),
    (['simulate', '--sensing', 'imu', '--estimator', 'ekf'], 'ekf'),
    (['simulate', '--sensing', 'imu', '--hold', '-1'], '-1'),
    (['simulate', '--sensing', 'imu', '--seed', '-3'], '-3'),
    (['simulate', '--seed', '3'], '--seed applies to --sensing imu only'),
    (['simulate', '--estimator', 'kalman', '--hold', '1'],
     '--estimator, --hold apply to --sensing imu only'),
    (['layout', 'vlc'], 'vlc'),
    (['layout', 'foxglove', '--namespace', '/bike1/'], '/bike1/'),
    (['paper', '--mae-window-s', '-1'], '-1'),
    (['paper', '--strategy', 'mpc'], 'mpc'),
])
def test_bad_input_is_one_clear_line(rwbike, argv, bad):
    proc = run(rwbike, *argv)
    assert proc.returncode != 0
    assert 'Traceback' not in proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith(f'rwbike {argv[0]}: error:'), proc.stderr
    assert bad in last, proc.stderr


# --- make bench ---------------------------------------------------------------------------

#: The solvers of each MPC, as the core bench names its rows.
SOLVER_ITEMS = {'lmpc': ('osqp', 'daqp'), 'nmpc': ('sqp', 'rti', 'rti_c', 'ipopt')}


def test_bench_core_section_lists_every_variant_and_the_references():
    proc = subprocess.run([sys.executable, '-m', 'rwbike_bringup.bench', '--only', 'core',
                           '--ticks', '20', '--json'],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    (core,) = [s for s in strict_json(proc.stdout)['sections'] if s['name'] == 'core']
    rows = {r['item']: r for r in core['rows']}
    expected = ['lqr'] + [f'{s}/{solver} N={n}' for s, solvers in SOLVER_ITEMS.items()
                          for solver in solvers for n in (5, 20, 50)]
    assert [i for i in rows if not i.startswith('reference:')] == expected
    assert any('mat-vec' in i for i in rows)
    for item, row in rows.items():
        assert row['ticks'] == 20 and row['failures'] == 0
        assert 0 < row['median_us'] <= row['p99_us'] <= row['max_us']
        if not item.startswith('reference:'):
            assert row['median_x_lqr'] > 0
            # Accuracy, not speed: every solver's first input is that of the converged
            # problem to 1e-3 V on the same states.
            assert 0 <= row['max_diff_v'] <= 1e-3, row

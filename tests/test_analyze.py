"""``rwbike analyze`` / ``rwbike compare`` and the figures, on bags of known trajectories.

The trajectories are real offline closed-loop runs (``rwbike_control.closed_loop``); the
bag is written from them, and the analysis of the bag must give what the criteria give on
the trajectory itself.
"""

from __future__ import annotations

import json
import math
import subprocess

import matplotlib.image
import numpy as np
import pytest

from rwbike_bringup import cli, plots
from rwbike_bringup.analysis import analyze_bag, contract_run_topics
from rwbike_control import closed_loop
from rwbike_control.criteria import evaluate
from rwbike_msgs_py import bag, contract, convert

TOPICS = contract_run_topics()
CONTROL_LOOP = 'controller: control loop'


def _status(strategy: str, fault: str = '', level: int = 0) -> bag.StatusSpec:
    return bag.StatusSpec(CONTROL_LOOP, level, 'msg', 'controller',
                          {contract.DIAG_KEY_STRATEGY: strategy, contract.DIAG_KEY_FAULT: fault})


DIAGNOSTICS = [(0.0, [_status('lqr')]), (1.0, [_status('lmpc')]),
               (1.5, [_status('lmpc', 'stale_input', 1)]), (2.0, [_status('lqr', '')])]


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    """Bags of three real closed-loop runs: (name, trajectory, bag path)."""
    out = []
    for strategy, tilt_deg in (('lqr', 1.0), ('lqr', 3.0), ('lmpc', 3.0)):
        traj = closed_loop.simulate(strategy, closed_loop.initial_state(tilt_deg), 3.0)
        path = tmp_path_factory.mktemp('bags') / f'{strategy}_{tilt_deg:g}deg'
        bag.write_trajectory_bag(path, TOPICS, traj.t, traj.x, traj.t_control,
                                 traj.v_control, diagnostics=DIAGNOSTICS)
        out.append((path.name, traj, path))
    return out


@pytest.mark.parametrize('index', [0, 1, 2], ids=['lqr_1deg', 'lqr_3deg', 'lmpc_3deg'])
def test_analysis_equals_criteria_of_the_trajectory(runs, index):
    _, traj, path = runs[index]
    report, series = analyze_bag(path)
    direct = evaluate(traj.t, traj.tilt, window_s=3.0)
    assert report['criteria']['mae_rad'] == pytest.approx(direct.mae_rad, abs=1e-9)
    assert report['criteria']['max_overshoot_rad'] == pytest.approx(direct.max_overshoot_rad,
                                                                    abs=1e-9)
    assert report['criteria']['settling_time_s'] == pytest.approx(direct.settling_time_s,
                                                                  abs=1e-9)
    assert series.t_tilt_s == pytest.approx(traj.t, abs=1e-9)
    assert report['voltage']['max_abs_v'] == pytest.approx(traj.max_abs_voltage(), abs=1e-12)
    at_limit = np.abs(traj.v_control) >= 12.0 * (1 - 1e-6)
    assert report['voltage']['time_at_limit_s'] == pytest.approx(0.01 * at_limit.sum(),
                                                                 abs=1e-9)
    assert report['strategies'] == ['lqr', 'lmpc']
    assert [(s['t_s'], s['from'], s['to']) for s in report['strategy_switches']] == [
        (1.0, 'lqr', 'lmpc'), (2.0, 'lmpc', 'lqr')]
    assert [(f['t_s'], f['fault']) for f in report['faults']] == [(1.5, 'stale_input')]


@pytest.mark.parametrize('release_s', [None, 0.0, 1.5])
def test_the_run_starts_at_the_release_of_the_held_bike(tmp_path, capsys, release_s):
    # A bag as the plant writes it: the held bike (constant, commands ignored) from 0 s, the
    # release in the plant's diagnostics, then the run. The criteria are the run's from the
    # release; a bag without a release (older bags) starts at its first sample.
    held = 0.0 if release_s is None else release_s
    traj = closed_loop.simulate('lqr', closed_loop.initial_state(2.0), 3.0)
    n_held = int(round(held / 0.01))
    t = np.concatenate([np.arange(n_held) * 0.01, held + traj.t])
    x = np.concatenate([np.tile(traj.x[0], (n_held, 1)), traj.x])
    tc = np.concatenate([np.arange(n_held) * 0.01, held + traj.t_control])
    vc = np.concatenate([np.full(n_held, 12.0), traj.v_control])
    diagnostics = []
    if release_s is not None:
        release_ns = 1_000_000_000 + int(round(held * 1e9))
        plant = bag.StatusSpec('plant: simulated plant', 0, 'let go', 'rwbike_sim', {
            'report': 'release', contract.DIAG_KEY_RELEASED_AT: convert.exact_s(release_ns)})
        holding = bag.StatusSpec('plant: simulated plant', 0, 'holding', 'rwbike_sim', {
            contract.DIAG_KEY_RELEASED_AT: ''})
        diagnostics = [(0.0, [holding]), (held, [plant])]
        if held:   # the controller before t_0: not armed while the filter calibrates
            diagnostics[1:1] = [(0.0, [_status('none', 'not_ready:imu', 1)]),
                                (held - 0.5, [_status('lqr')])]
    path = tmp_path / 'held'
    bag.write_trajectory_bag(path, TOPICS, t, x, tc, vc, diagnostics=diagnostics)
    report, series = analyze_bag(path)
    direct = evaluate(traj.t, traj.tilt, window_s=3.0).as_dict()
    for key, value in direct.items():
        assert report['criteria'][key] == pytest.approx(value, abs=1e-9), key
    assert series.t_tilt_s == pytest.approx(traj.t, abs=1e-9)
    assert series.t_voltage_s == pytest.approx(traj.t_control, abs=1e-9)
    assert report['voltage']['max_abs_v'] == pytest.approx(traj.max_abs_voltage(), abs=1e-12)
    assert report['t0_source'] == ('first sample' if release_s is None else 'release')
    assert report['held_s'] == pytest.approx(held, abs=1e-9)
    assert report['t0_s'] == pytest.approx(1.0 + held)
    if release_s:   # the diagnostics before t_0 are kept, at negative times ...
        assert [e.t_s for e in series.diagnostics] == pytest.approx([-held, -held, -0.5, 0.0])
        # ... but the run's strategies, switches and faults are those from t_0 on.
        assert report['strategies'] == ['lqr'] and report['faults'] == []
        assert report['strategy_switches'] == []
    assert cli.main(['analyze', str(path)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith('t_0:'))
    assert ('release of the held bike' in line) == (release_s is not None), line


def test_saturated_run_spends_time_at_the_limit(runs):
    report_1deg, _ = analyze_bag(runs[0][2])
    report_3deg, _ = analyze_bag(runs[1][2])
    assert report_1deg['voltage']['time_at_limit_s'] == 0.0  # the paper's unsaturated case
    assert report_3deg['voltage']['time_at_limit_s'] > 0.1
    assert report_3deg['voltage']['max_abs_v'] == pytest.approx(12.0)


def test_analyze_command_json(runs, capsys):
    name, traj, path = runs[1]
    assert cli.main(['analyze', str(path), '--json']) == 0
    report = json.loads(capsys.readouterr().out)
    direct = evaluate(traj.t, traj.tilt)
    assert report['criteria']['mae_rad'] == pytest.approx(direct.mae_rad, abs=1e-9)
    assert report['tilt_topic'] == '/state/true'
    assert report['samples'] == traj.t.size


def test_installed_command_prints_the_criteria(runs):
    _, traj, path = runs[0]
    done = subprocess.run(['rwbike', 'analyze', str(path)], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    direct = evaluate(traj.t, traj.tilt)
    assert f'{direct.mae_rad:.4f} rad' in done.stdout
    assert f'{direct.settling_time_s:.2f} s' in done.stdout
    assert 'lqr -> lmpc' in done.stdout and 'stale_input' in done.stdout


def test_window_and_source_options(runs, tmp_path, capsys):
    _, traj, path = runs[1]
    assert cli.main(['analyze', str(path), '--json', '--window', '1.0']) == 0
    report = json.loads(capsys.readouterr().out)
    assert report['criteria']['mae_rad'] == pytest.approx(
        evaluate(traj.t, traj.tilt, window_s=1.0).mae_rad, abs=1e-9)
    # A bag with only the estimate: --source auto falls back to it, --source true refuses.
    estimate = tmp_path / 'estimate'
    topics = bag.RunTopics(**{**TOPICS.__dict__, 'true_state': contract.ESTIMATE_TOPIC})
    bag.write_trajectory_bag(estimate, topics, traj.t, traj.x)
    assert cli.main(['analyze', str(estimate), '--json']) == 0
    report = json.loads(capsys.readouterr().out)
    assert report['tilt_topic'] == '/state/estimate' and report['voltage'] is None
    assert cli.main(['analyze', str(estimate), '--source', 'true']) == 2
    assert "has no topic 'state/true'" in capsys.readouterr().err


def test_not_settled_run_reports_inf_as_null(tmp_path, capsys):
    t = np.arange(0, 1.0, 0.01)
    x = np.zeros((t.size, 4))
    x[:, 0] = 0.05 * np.cos(3 * t)  # still swinging at the end
    bag.write_trajectory_bag(tmp_path / 'swing', TOPICS, t, x)
    assert cli.main(['analyze', str(tmp_path / 'swing'), '--json']) == 0
    assert json.loads(capsys.readouterr().out)['criteria']['settling_time_s'] is None
    assert cli.main(['analyze', str(tmp_path / 'swing')]) == 0
    assert 'not settled' in capsys.readouterr().out
    report, _ = analyze_bag(tmp_path / 'swing')
    assert math.isinf(report['criteria']['settling_time_s'])


@pytest.mark.parametrize('argv, message', [
    (['analyze', 'no/such/bag'], 'no such bag'),
    (['compare', 'no/such/bag'], 'no such bag'),
])
def test_bad_bag_is_a_one_line_error(argv, message, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and 'Traceback' not in err


def test_compare_labels_must_match_the_bags(runs, capsys):
    assert cli.main(['compare', str(runs[0][2]), str(runs[1][2]), '--labels', 'only']) == 2
    assert '--labels needs 2' in capsys.readouterr().err


def test_compare_table_and_json(runs, capsys):
    paths = [str(p) for _, _, p in runs]
    assert cli.main(['compare', *paths, '--json']) == 0
    result = json.loads(capsys.readouterr().out)
    assert [r['label'] for r in result['runs']] == [name for name, _, _ in runs]
    for r, (_, traj, _) in zip(result['runs'], runs):
        assert r['criteria']['mae_rad'] == pytest.approx(evaluate(traj.t, traj.tilt).mae_rad,
                                                         abs=1e-9)
    assert cli.main(['compare', *paths, '--labels', 'A,B,C']) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split()[:2] == ['run', 'MAE'] and [row.split()[0] for row in
                                                      table[2:]] == ['A', 'B', 'C']


# --- figures ---------------------------------------------------------------------------------

def _png_ok(path):
    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 300
    assert image.std() > 0.01  # not a blank canvas


def test_figure_has_the_three_panels_and_one_line_per_run(runs):
    series = [(name, bag.run_series(path, TOPICS)) for name, _, path in runs]
    fig = plots.run_figure(series, voltage_limit_v=12.0)
    assert len(fig.axes) == 3
    labels = [name for name, _ in series]
    for ax, title, ylabel in zip(fig.axes, plots.PANEL_TITLES, plots.Y_LABELS):
        assert ax.get_title(loc='left') == title and ax.get_ylabel() == ylabel
        run_lines = [line for line in ax.get_lines() if not line.get_label().startswith('_')]
        assert [line.get_label() for line in run_lines] == labels
        assert [t.get_text() for t in ax.get_legend().get_texts()] == labels
    assert fig.axes[2].get_xlabel() == 'time (s)'
    tilt_line = fig.axes[0].get_lines()[1]
    np.testing.assert_allclose(tilt_line.get_ydata(), runs[1][1].tilt)
    limits = [line for line in fig.axes[2].get_lines() if line.get_label() == plots.LIMIT_LABEL]
    assert sorted(line.get_ydata()[0] for line in limits) == [-12.0, 12.0]


def test_figure_needs_a_run():
    with pytest.raises(ValueError, match='at least one run'):
        plots.run_figure([])


def test_analyze_and_compare_write_pngs(runs, tmp_path, capsys):
    name, _, path = runs[0]
    assert cli.main(['analyze', str(path), '--plot', str(tmp_path / 'one'), '--json']) == 0
    report = json.loads(capsys.readouterr().out)
    assert report['plots'] == [str(tmp_path / 'one' / f'{name}.png')]
    _png_ok(report['plots'][0])
    paths = [str(p) for _, _, p in runs]
    assert cli.main(['compare', *paths, '--plot', str(tmp_path / 'all'), '--json']) == 0
    result = json.loads(capsys.readouterr().out)
    assert result['plots'] == [str(tmp_path / 'all' / 'compare.png')]
    _png_ok(result['plots'][0])

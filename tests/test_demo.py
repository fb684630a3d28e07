"""``rwbike demo``: the paper's study over ROS 2, and the reference bags it wrote in ``bags/``.

The study tests run the installed ``rwbike`` command as a user would (a reduced study: LQR
from 1° with ideal and with IMU sensing), with the real node processes and the recorder in
this session's ROS domain; the bags are read back with rosbags and mcap as outside tools
would. The reference-bag tests read the committed bags of ``rwbike demo --reference-bags``.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from rwbike_bag.reader import bag_info
from rwbike_bringup.analysis import analyze_bag
from rwbike_bringup.cli import main as rwbike_main
from rwbike_bringup.study import spec

WORKSPACE = Path(__file__).resolve().parents[1]
REFERENCE = WORKSPACE / 'bags' / 'reference'
#: Table 2 of the paper (initial tilt 1°): MAE (rad), absolute maximum overshoot (rad),
#: settling time (s).
TABLE2 = {'lqr': (0.0017, 0.0043, 1.42), 'lmpc': (0.0017, 0.0043, 1.42),
          'nmpc': (0.0018, 0.0043, 1.45)}
CRITERIA = ('mae_rad', 'max_overshoot_rad', 'settling_time_s')
TOLERANCE = 0.10
PNG_MAGIC = b'\x89PNG\r\n\x1a\n'
STUDY_TIMEOUT_S = 240
#: state/true samples of a 3 s run: the held bike from 1 s (1.5 s, the plant's minimum hold),
#: then the run from t_0 = 2.5 s, at 100 Hz, both ends included.
TRUTH_SAMPLES = int(round((spec.MIN_HOLD_S + 3.0) * 100)) + 1
PERIODS = int(round((spec.MIN_HOLD_S + 3.0) * 100))


@pytest.fixture(scope='module')
def rwbike():
    path = shutil.which('rwbike')
    if path is None:
        pytest.fail('the rwbike console script is not on PATH; run the tests in the sourced '
                    'workspace: bash scripts/ws.sh python -m pytest tests/test_demo.py')
    return path


def _domain() -> str:
    # conftest gives the session its own domain; the study uses it and the next one.
    return str(int(os.environ['ROS_DOMAIN_ID']))


def _demo(rwbike, out: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([rwbike, 'demo', '--out', str(out), '--domain-id', _domain(), *args],
                          capture_output=True, text=True, timeout=STUDY_TIMEOUT_S,
                          stdin=subprocess.DEVNULL)


def _assert_gone(pids: dict) -> None:
    for name, pid in pids.items():
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            continue
        # A zombie would still answer; the study waited for its children, so none is left.
        status = Path(f'/proc/{pid}/status')
        state = status.read_text() if status.exists() else ''
        pytest.fail(f'process {name} (pid {pid}) of the study is still running: {state[:80]}')


def _within(value: float, paper: float) -> bool:
    return value is not None and abs(value - paper) <= TOLERANCE * abs(paper)


def _open_with_outside_tools(bag_dir: Path) -> dict[str, int]:
    """Message counts per topic as rosbags' AnyReader sees them; the mcap summary agrees."""
    with AnyReader([bag_dir]) as reader:
        counts: dict[str, int] = {}
        for conn in reader.connections:
            counts[conn.topic] = counts.get(conn.topic, 0) + conn.msgcount
        first = next(reader.messages())
        assert reader.deserialize(first[2], first[0].msgtype) is not None
    mcap_files = sorted(bag_dir.glob('*.mcap'))
    assert len(mcap_files) == 1, mcap_files
    with open(mcap_files[0], 'rb') as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == sum(counts.values())
    assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
    return counts


# --- the reduced study through the real command ---------------------------------------------

@pytest.fixture(scope='module')
def reduced_study(rwbike, tmp_path_factory):
    out = tmp_path_factory.mktemp('runs')
    proc = _demo(rwbike, out, '--name', 'small', '--strategies', 'lqr', '--tilts', '1',
                 '--sensing', 'ideal,imu')
    folder = out / 'small'
    results = json.loads((folder / 'results.json').read_text()) \
        if (folder / 'results.json').exists() else None
    return proc, folder, results


@pytest.mark.system
def test_reduced_study_succeeds_and_prints_the_tables(reduced_study):
    proc, folder, results = reduced_study
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'Table 2 (initial tilt 1 deg)' in proc.stdout
    assert f'report: {folder / "report.md"}' in proc.stdout
    # No terminal: one progress line per finished run on stderr.
    progress = [line for line in proc.stderr.splitlines() if re.match(r'^\[\d/2\] ', line)]
    assert len(progress) == 2, proc.stderr
    assert [r['status'] for r in results['runs']] == ['ok', 'ok'], results['failed']
    for run in results['runs']:
        _assert_gone(run['pids'])


@pytest.mark.system
@pytest.mark.parametrize('run', ['lqr-ideal-1deg', 'lqr-imu-1deg'])
def test_reduced_study_bags_open_with_rosbags_and_mcap(reduced_study, run):
    _, folder, results = reduced_study
    counts = _open_with_outside_tools(folder / run)
    # The whole run is in the bag: the held bike from the start, then 3 s of truth at 100 Hz
    # from t_0, a command per period.
    assert counts['/state/true'] == TRUTH_SAMPLES
    assert counts['/motor/voltage_cmd'] >= PERIODS
    if 'ideal' in run:
        assert counts['/imu/data_raw'] > 0 and counts['/wheel/joint_states'] > 0
    else:  # the plant's start condition of IMU runs counts their subscribers: not recorded
        assert not {'/imu/data_raw', '/wheel/joint_states', '/imu/data'} & set(counts)
    assert counts['/state/estimate'] >= PERIODS
    info = bag_info(folder / run)
    assert info.message_count == sum(counts.values())
    entry = next(r for r in results['runs'] if r['name'] == run)
    assert entry['bag'] == run and entry['outcome'] in ('settled', 'upright', 'fell')
    assert entry['analysis']['t0_source'] == 'release'
    # An IMU run starts from a calibrated filter: it learnt the bias on the held bike.
    cal = entry['filter_calibration']
    if 'imu' in run:
        # (its last report at or before t_0: one can fall on t_0 itself)
        assert cal['state'] == 'done' and cal['t_s'] <= 0.0
        # The last report before t_0 comes at a wall-clock moment, any time after the
        # filter called itself calibrated: the bias it gives must agree with the plant's
        # within 3 of the standard deviations the filter claims (≤ 0.002 rad/s when 'done').
        # The plant's noise is seed 0's in every run, and the filter reads all of it: offline
        # its bias error stays within 1.5 of them from 'done' to t_0. (A filter that left the
        # rotation correction's noise out of its model once gave 0.0133 ± 0.0010 here.)
        std = cal['gyro_bias_std_rad_s']   # None (JSON) for an estimator with none
        tolerance = 0.002 if std is None else 3.0 * std
        assert std is None or std <= 0.002, cal
        assert cal['gyro_bias_x_rad_s'] == pytest.approx(spec.PLANT_GYRO_BIAS_RAD_S,
                                                        abs=tolerance), cal
    else:
        assert cal is None


@pytest.mark.system
def test_reduced_study_ideal_lqr_agrees_with_table_2(reduced_study):
    _, _, results = reduced_study
    entry = next(r for r in results['runs'] if r['name'] == 'lqr-ideal-1deg')
    criteria = entry['analysis']['criteria']
    for name, paper in zip(CRITERIA, TABLE2['lqr']):
        assert _within(criteria[name], paper), (name, criteria[name], paper)
    assert entry['outcome'] == 'settled'
    assert results['required_ok'] is True


@pytest.mark.system
def test_reduced_study_report_has_the_tables_and_the_figures(reduced_study):
    _, folder, results = reduced_study
    report = (folder / 'report.md').read_text()
    assert '## Table 2: initial tilt 1°' in report
    assert '| strategy | criterion | paper | offline | ROS ideal | diff % | ROS imu | diff % |' \
        in report
    assert re.search(r'\| lqr \| MAE \(rad\) \| 0\.00170 \| 0\.0016\d \| 0\.001\d\d \|', report)
    for word in ('## Environment', 'rclpy', 'casadi', 'osqp', 'rosbags', 'mcap', 'rmw'):
        assert word in report
    assert 'Every IMU run started from a calibrated filter: 1 of 1' in report
    assert re.search(r'\| lqr-imu-1deg \| [^\n]*\| done, bias 0\.0\d{3} ± 0\.00\d\d rad/s \|',
                     report)
    assert '## Tilt estimator error over time (IMU runs)' in report
    assert re.search(r'\| lqr-imu-1deg \| [+-]\d\.\d\d / \d\.\d\d \|', report)
    imu = next(e for e in results['runs'] if e['name'] == 'lqr-imu-1deg')
    windows = imu['estimator_error']
    assert [(w['from_s'], w['to_s']) for w in windows] == [(0.0, 0.5), (0.5, 1.0), (1.0, 2.0),
                                                           (2.0, 3.0)]
    for w in windows:   # the complementary filter without bias tracking: 4-5.5 mrad
        assert w['samples'] > 0 and abs(w['mean_rad']) < 0.002, w
    assert all(e['estimator_error'] is None for e in results['runs'] if 'ideal' in e['name'])
    links = re.findall(r'!\[[^\]]*\]\((figures/[^)]+\.png)\)', report)
    assert len(links) == 4, links  # Fig. 6 and Fig. 10 style, for each sensing
    assert sorted(links) == sorted(f['file'] for f in results['figures'])
    for link in links:
        assert (folder / link).read_bytes()[:8] == PNG_MAGIC


@pytest.mark.system
def test_reduced_study_rows_are_what_rwbike_analyze_gives(rwbike, reduced_study):
    _, folder, results = reduced_study
    for entry in results['runs']:
        out = subprocess.run([rwbike, 'analyze', '--json', str(folder / entry['bag'])],
                             capture_output=True, text=True, timeout=60, check=True)
        assert json.loads(out.stdout)['criteria'] == entry['analysis']['criteria']


@pytest.mark.system
def test_failed_runs_are_reported_with_logs_and_the_study_goes_on(rwbike, tmp_path):
    # A wall-clock limit far below what a run needs: every attempt fails for real.
    proc = _demo(rwbike, tmp_path, '--name', 'late', '--strategies', 'lqr,lmpc', '--tilts',
                 '1', '--sensing', 'ideal', '--run-timeout', '0.5', '--retries', '0',
                 '--no-offline')
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert '2 of 2 runs failed: lqr-ideal-1deg, lmpc-ideal-1deg' in proc.stderr
    folder = tmp_path / 'late'
    results = json.loads((folder / 'results.json').read_text())
    assert results['failed'] == ['lqr-ideal-1deg', 'lmpc-ideal-1deg']
    report = (folder / 'report.md').read_text()
    assert '## Failed runs' in report
    for entry in results['runs']:
        assert entry['status'] == 'failed' and entry['bag'] is None
        assert 'did not finish the run within 0.5 s' in entry['error']
        assert re.search(r'--- plant \(pid \d+, exit code', entry['error'])  # its log's tail
        assert re.search(r'--- record \(pid \d+, exit code', entry['error'])
        _assert_gone(entry['pids'])


# --- arguments (no processes) --------------------------------------------------------------

@pytest.mark.parametrize('args, message', [
    (['--strategies', 'pid'], 'must be a comma-separated list of lqr, lmpc, nmpc'),
    (['--sensing', 'ideal,ideal'], 'lists an entry twice'),
    (['--tilts', '1,95'], 'strictly between -90 and 90'),
    (['--jobs', '0'], 'must be an integer >= 1'),
    (['--duration', '-1'], 'must be a finite number > 0'),
])
def test_bad_arguments_are_refused_by_argparse(capsys, args, message):
    with pytest.raises(SystemExit) as exc:
        rwbike_main(['demo', *args])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize('kwargs, message', [
    ({'duration_s': 0.015}, 'positive multiple of the control period'),
    ({'tilts_deg': (1.0, 1.0)}, 'must be distinct'),
    ({'sensings': ('gps',)}, "unknown sensing 'gps'"),
    ({'strategies': ()}, 'no strategy to run'),
])
def test_study_runs_refuses_bad_scenarios(kwargs, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        spec.study_runs(**kwargs)


@pytest.mark.parametrize('kwargs, message', [
    ({'name': '../elsewhere'}, 'study name must be one folder name'),
    ({'jobs': 2, 'domain_id': 232}, 'domain_id must be an integer from 0 to 231'),
    ({'topics': 'some'}, 'topics must be one of full, analysis'),
])
def test_study_settings_refuse_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        spec.StudySettings(**kwargs)


def test_a_folder_that_is_not_a_study_is_not_replaced(capsys, tmp_path):
    (tmp_path / 'mine').mkdir()
    (tmp_path / 'mine' / 'notes.txt').write_text('keep me')
    code = rwbike_main(['demo', '--out', str(tmp_path), '--name', 'mine', '--tilts', '1',
                        '--strategies', 'lqr', '--sensing', 'ideal'])
    assert code == 2
    assert 'is not a study (no study.json)' in capsys.readouterr().err
    assert (tmp_path / 'mine' / 'notes.txt').read_text() == 'keep me'


def test_the_study_runs_every_scenario_once():
    runs = spec.study_runs()
    assert len(runs) == 18 and len({r.name for r in runs}) == 18
    assert runs[0].name == 'lqr-ideal-1deg' and runs[-1].name == 'nmpc-imu-3deg'
    assert all(r.periods == 300 for r in runs)


# --- the reference bags in bags/ -------------------------------------------------------------

@pytest.fixture(scope='module')
def reference_results():
    path = REFERENCE / 'results.json'
    if not path.exists():
        pytest.fail(f'{path} is missing: write the reference bags with '
                    f'`rwbike demo --reference-bags`')
    return json.loads(path.read_text())


@pytest.mark.parametrize('strategy', ['lqr', 'lmpc', 'nmpc'])
def test_reference_bags_open_with_rosbags_and_mcap(strategy):
    counts = _open_with_outside_tools(REFERENCE / f'{strategy}-ideal-1deg')
    assert counts['/state/true'] == TRUTH_SAMPLES and counts['/motor/voltage_cmd'] >= PERIODS


@pytest.mark.parametrize('strategy', ['lqr', 'lmpc', 'nmpc'])
def test_reference_bags_agree_with_table_2(reference_results, strategy):
    report, _ = analyze_bag(REFERENCE / f'{strategy}-ideal-1deg')
    assert report['t0_source'] == 'release' and report['held_s'] == pytest.approx(
        spec.MIN_HOLD_S)   # measured from the release of the held bike
    for name, paper in zip(CRITERIA, TABLE2[strategy]):
        assert _within(report['criteria'][name], paper), (name, report['criteria'][name])


@pytest.mark.parametrize('strategy', ['lqr', 'lmpc', 'nmpc'])
def test_rwbike_analyze_gives_the_criteria_the_study_recorded(rwbike, reference_results,
                                                             strategy):
    run = f'{strategy}-ideal-1deg'
    entry = next(r for r in reference_results['runs'] if r['name'] == run)
    out = subprocess.run([rwbike, 'analyze', '--json', str(REFERENCE / entry['bag'])],
                         capture_output=True, text=True, timeout=60, check=True)
    criteria = json.loads(out.stdout)['criteria']
    for name in CRITERIA:
        assert math.isclose(criteria[name], entry['analysis']['criteria'][name],
                            rel_tol=0.0, abs_tol=1e-9), name


def test_reference_bags_are_small_and_complete(reference_results):
    assert reference_results['failed'] == [] and reference_results['required_ok']
    size = sum(p.stat().st_size for p in REFERENCE.rglob('*') if p.is_file())
    assert size < 4 * 2**20, f'bags/reference holds {size / 2**20:.1f} MiB'

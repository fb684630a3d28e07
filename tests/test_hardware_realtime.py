"""The realtime comparison's own arithmetic (rwbike_bringup.hardware_realtime): the table of
medians, the runs it leaves out, the bootstrap interval, the saved runs, the refused
arguments. No process is started here (test_hardware_stack.py runs the comparison)."""

from __future__ import annotations

import math
import re

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rwbike_bringup import hardware_realtime as hr


def make_run(stack: str, seed: int, mae: float, settling: float = 1.5, faults=()):
    return hr.RealtimeRun(stack, 'lqr', 2.0, seed,
                          {'mae_rad': mae, 'max_overshoot_rad': 0.01,
                           'settling_time_s': settling},
                          0.01, 2.0, tuple(faults))


def rows_by_criterion(runs):
    return {row['criterion']: row for row in hr.summary(runs)}


def test_the_table_compares_medians_and_leaves_out_the_runs_the_host_cut_off():
    runs = [make_run('link', s, 0.0040 + 0.0001 * s) for s in range(5)]
    runs += [make_run('simulated plant', s, 0.0040) for s in range(5)]
    runs.append(make_run('simulated plant', 5, 4.57, math.inf, ['+0.01 s: stale:imu']))
    row = rows_by_criterion(runs)['mae_rad']
    assert row['link'] == pytest.approx(0.0042)
    assert row['simulated_plant'] == pytest.approx(0.0040)   # the fallen run left out
    assert row['diff_pct'] == pytest.approx(5.0)
    assert row['left_out'] == {'link': 0, 'simulated plant': 1}
    assert row['simulated_range'] == (pytest.approx(0.0040), pytest.approx(0.0040))
    lo, hi = row['diff_interval_pct']
    assert lo <= row['diff_pct'] <= hi


def test_both_stacks_not_settled_is_the_same_outcome():
    runs = [make_run(stack, s, 0.004, math.inf) for stack in hr.STACKS for s in range(3)]
    row = rows_by_criterion(runs)['settling_time_s']
    assert row['diff_pct'] == 0.0


@given(value=st.floats(0.001, 0.01), n_link=st.integers(2, 12),
       n_simulated=st.integers(2, 12), scale=st.floats(0.5, 2.0))
def test_the_bootstrap_interval_of_constant_runs_is_a_point(value, n_link, n_simulated,
                                                            scale):
    """Every resample of runs that all gave the same figure has that median: the
    interval is the one difference."""
    lo, hi = hr.bootstrap_interval([value * scale] * n_link, [value] * n_simulated)
    assert lo == pytest.approx((scale - 1) * 100, abs=1e-6)
    assert hi == pytest.approx((scale - 1) * 100, abs=1e-6)


@given(values=st.lists(st.floats(0.001, 0.01), min_size=2, max_size=12))
def test_the_same_runs_on_both_sides_give_an_interval_around_zero(values):
    """The two sides are exchangeable: a difference above zero is as likely as one below,
    so zero is inside the 90 % interval."""
    lo, hi = hr.bootstrap_interval(values, values)
    assert lo <= 0.0 <= hi


def test_the_bootstrap_interval_needs_two_runs_a_side():
    assert all(math.isnan(v) for v in hr.bootstrap_interval([1.0], [1.0, 2.0]))


def test_saved_runs_read_back_the_same(tmp_path):
    runs = [make_run('link', 0, 0.004), make_run('simulated plant', 0, 0.005, math.inf,
                                                 ['+0.50 s: stale:imu'])]
    hr.save_runs(runs, tmp_path / 'new' / 'runs.json')   # a folder that is not there yet
    assert hr.load_runs(tmp_path / 'new' / 'runs.json') == runs


def test_runs_of_several_files_read_back_as_one_set(tmp_path):
    first = [make_run(stack, 0, 0.004) for stack in hr.STACKS]
    later = [make_run(stack, 1, 0.005) for stack in hr.STACKS]
    hr.save_runs(first, tmp_path / 'a.json')
    hr.save_runs(later, tmp_path / 'b.json')
    runs = hr.load_runs(tmp_path / 'a.json', tmp_path / 'b.json')
    assert runs == first + later
    assert rows_by_criterion(runs)['mae_rad']['pairs'] == 2


def test_the_same_run_in_two_files_is_refused(tmp_path):
    hr.save_runs([make_run('link', 3, 0.004)], tmp_path / 'a.json')
    hr.save_runs([make_run('link', 3, 0.005)], tmp_path / 'b.json')
    with pytest.raises(ValueError, match=r'b.json and .*a.json both hold the link run of '
                                         r'lqr from 2° with seed 3'):
        hr.load_runs(tmp_path / 'a.json', tmp_path / 'b.json')


def test_a_file_that_is_not_runs_is_refused(tmp_path):
    bad = tmp_path / 'bad.json'
    bad.write_text('{"stack": 1}')
    with pytest.raises(ValueError, match='bad.json is not a file of realtime runs'):
        hr.load_runs(bad)


def test_a_save_path_that_is_a_folder_is_refused_before_any_run(tmp_path, capsys):
    assert hr.main(['--save', str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f'cannot write the runs to {tmp_path}: it is a folder' in err
    assert 'Traceback' not in err


@pytest.mark.parametrize('argv, message', [
    (['--runs', '0'], 'runs must be at least 1, got 0'),
    (['--first-seed', '-1'], 'first_seed must be 0 or more, got -1'),
    (['--strategies', 'foo'], "unknown strategy 'foo'; allowed: \\['lqr', 'lmpc', 'nmpc'\\]"),
    (['--window-s', 'nan'], 'window_s must be a positive number of seconds, got nan'),
    (['--load', '/nonexistent/runs.json'], 'is not a file of realtime runs'),
])
def test_bad_arguments_are_refused_with_what_is_allowed(argv, message, capsys):
    assert hr.main(argv) == 2
    err = capsys.readouterr().err
    assert 'Traceback' not in err
    assert re.search(message, err), err


def test_paired_runs_show_a_constant_offset_that_the_seed_spread_hides():
    """Seeds spread the settling time widely on both stacks; the link is 0.05 s slower on
    every seed. The unpaired interval spans the spread, the paired one is the offset."""
    spread = [1.2, 2.9, 1.7, 2.4, 1.9, 2.6, 1.4, 2.2]
    runs = [make_run('simulated plant', s, 0.004, t) for s, t in enumerate(spread)]
    runs += [make_run('link', s, 0.004, t + 0.05) for s, t in enumerate(spread)]
    row = rows_by_criterion(runs)['settling_time_s']
    scale = row['simulated_plant']
    assert row['pairs'] == len(spread)
    assert row['paired_pct'] == pytest.approx(0.05 / scale * 100)
    lo, hi = row['paired_interval_pct']
    assert lo == pytest.approx(row['paired_pct']) and hi == pytest.approx(row['paired_pct'])
    un_lo, un_hi = row['diff_interval_pct']
    assert un_hi - un_lo > 10 * (hi - lo + 1e-9)


def test_a_seed_with_a_fault_on_either_stack_is_no_pair():
    runs = [make_run('link', 0, 0.004), make_run('simulated plant', 0, 0.005),
            make_run('link', 1, 0.004, faults=['+0.20 s: stale:imu']),
            make_run('simulated plant', 1, 0.005), make_run('link', 2, 0.004)]
    assert hr.paired_differences(runs, 'lqr', 2.0, 'mae_rad') == [pytest.approx(-0.001)]


def test_a_pair_where_neither_settled_is_no_difference():
    runs = [make_run(stack, 0, 0.004, math.inf) for stack in hr.STACKS]
    assert hr.paired_differences(runs, 'lqr', 2.0, 'settling_time_s') == [0.0]


@given(offsets=st.lists(st.floats(-0.01, 0.01), min_size=2, max_size=12))
def test_the_paired_interval_holds_the_median_offset(offsets):
    lo, hi = hr.paired_interval(offsets, 0.01)
    median = float(sorted(offsets)[len(offsets) // 2] if len(offsets) % 2 else
                   (sorted(offsets)[len(offsets) // 2 - 1]
                    + sorted(offsets)[len(offsets) // 2]) / 2) / 0.01 * 100
    assert lo - 1e-9 <= median <= hi + 1e-9

"""``make bench``: the shape of its output and the statistics behind the ROS figures.

No timing is asserted anywhere (the machine is noisy): the smoke tests run
``python -m rwbike_bringup.bench --only <section> --quick --json`` as a user would and check
that every table has its columns and that its figures are finite positive numbers; the
statistics are checked on synthetic stamps.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rwbike_bringup.bench.stats import interval_stats, match_commands

MS = 1_000_000  # ns

#: Per smoke-tested section: for each of its tables (in order), the columns that must hold
#: a finite number > 0 in every row, and the columns that must hold an integer >= 0.
FIGURES = {
    'core': [(('ticks', 'median_us', 'p99_us', 'max_us', 'median_x_lqr'),
              ('failures',))],
    'bags': [(('value',), ()),
             (('rate_hz', 'published', 'recorded', 'publish_rate_hz'), ('dropped',))],
}


def run_bench(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'rwbike_bringup.bench', *args],
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize('section', sorted(FIGURES))
def test_quick_json_output_has_every_figure(section):
    done = run_bench('--only', section, '--quick', '--json')
    assert done.returncode == 0, done.stderr[-3000:]
    try:
        out = json.loads(done.stdout)
    except json.JSONDecodeError as exc:   # say what else reached stdout
        pytest.fail(f'--json printed more than JSON ({exc}): stdout {done.stdout[:2000]!r} '
                    f'stderr {done.stderr[-2000:]!r}')
    assert {'python', 'numpy', 'platform'} <= set(out['machine'])
    tables = out['sections']
    assert len(tables) == len(FIGURES[section])
    for table, (positive, counts) in zip(tables, FIGURES[section]):
        assert table['name'] == section and table['title'] and table['notes']
        assert table['rows'], table['title']
        assert set(positive) | set(counts) <= set(table['columns'])
        for row in table['rows']:
            assert set(row) <= set(table['columns'])
            for column in positive:
                value = row[column]
                assert isinstance(value, (int, float)) and math.isfinite(value) and value > 0, \
                    (table['title'], column, row)
            for column in counts:
                assert isinstance(row[column], int) and row[column] >= 0, (column, row)


def test_text_output_names_what_was_measured():
    done = run_bench('--only', 'core', '--quick', '--strategy', 'lqr')
    assert done.returncode == 0, done.stderr[-3000:]
    assert '== core: one control computation' in done.stdout
    assert '\nlqr ' in done.stdout and 'perf_counter' in done.stdout


def test_core_rows_can_be_chosen_and_lqr_is_always_there():
    done = run_bench('--only', 'core', '--ticks', '5', '--strategy', 'nmpc', '--solver', 'rti',
                     '--solver', 'sqp', '--horizon', '3', '--json')
    assert done.returncode == 0, done.stderr[-3000:]
    (core,) = json.loads(done.stdout)['sections']
    items = [r['item'] for r in core['rows'] if not r['item'].startswith('reference:')]
    assert items == ['lqr', 'nmpc/sqp N=3', 'nmpc/rti N=3']


@pytest.mark.parametrize('args,match', [
    (('--only', 'core,foo'),
     r"unknown section\(s\) \['foo'\]; allowed: \['core', 'ros', 'bags', 'sweep'\]"),
    (('--only', ','), 'needs section names separated by commas'),
    (('--lockstep-duration-s', 'nan'), "must be a number of seconds from 0.5 to 600, got 'nan'"),
    (('--realtime-duration-s', '0.1'), "must be a number of seconds from 0.5 to 600, got '0.1'"),
    (('--solver', 'qpoases'), "argument --solver: invalid choice: 'qpoases'"),
    (('--horizon', '0'), r"argument --horizon: must be an integer in \[1, 50\], got '0'"),
])
def test_bad_options_are_refused_with_a_reason(args, match):
    done = run_bench(*args)
    assert done.returncode == 2
    assert re.search(match, done.stderr), done.stderr
    assert 'Traceback' not in done.stderr


# --- statistics of the ros section -------------------------------------------------------------

def test_interval_stats_counts_missed_periods_and_deviations():
    stamps = [0, 10 * MS, 20 * MS, 40 * MS, 50 * MS + 300_000]  # one slot missed, one late
    stats = interval_stats(stamps, 0.01)
    assert stats['intervals'] == 4 and stats['missed'] == 1
    assert stats['median_ms'] == pytest.approx(10.15)
    assert stats['max_ms'] == pytest.approx(20.0)
    assert stats['dev_max_us'] == pytest.approx(10_000.0)
    assert stats['dev_median_us'] == pytest.approx(150.0)  # of 0, 0, 300 us, 10 ms


@given(st.lists(st.integers(-2 * MS, 2 * MS), min_size=2, max_size=200))
def test_interval_stats_on_a_jittered_grid_misses_nothing(jitter_ns):
    stamps = [k * 10 * MS + j for k, j in enumerate(jitter_ns)]
    stats = interval_stats(stamps, 0.01)
    assert stats['intervals'] == len(stamps) - 1 and stats['missed'] == 0
    assert stats['dev_max_us'] <= 4_000.0 + 1e-6
    assert stats['dev_median_us'] <= stats['dev_p99_us'] <= stats['dev_max_us'] + 1e-9


def test_interval_stats_of_one_stamp_is_not_a_number():
    stats = interval_stats([5], 0.01)
    assert stats['intervals'] == 0 and math.isnan(stats['median_ms'])


@pytest.mark.parametrize('stamps,period,match', [
    ([0, 10], 0.0, 'period_s must be a positive finite number of seconds, got 0.0'),
    ([0, 10], math.inf, 'period_s must be a positive finite number'),
    ([10, 0], 0.01, 'stamps_ns must not decrease'),
])
def test_interval_stats_refuses_bad_input(stamps, period, match):
    with pytest.raises(ValueError, match=match):
        interval_stats(stamps, period)


def _tick_chain(offset_ns: int):
    """Samples every 10 ms; ticks ``offset_ns`` later; command 0.2 ms after the tick,
    received 0.1 ms after that; the estimate 0.05 ms after the command."""
    samples, estimates, commands = {}, [], []
    for k in range(5):
        sample = k * 10 * MS
        values = (0.01 * k, 0.0, 0.0, 0.0)
        samples.setdefault(values, []).append(sample)
        tick = sample + offset_ns
        commands.append((tick + 200_000, tick + 300_000))
        estimates.append((tick + 250_000, tick, values))
    return samples, estimates, commands


@pytest.mark.parametrize('offset_ns', [0, 3 * MS, 9 * MS])
def test_match_commands_splits_each_latency_into_its_stages(offset_ns):
    chain = match_commands(*_tick_chain(offset_ns))
    assert chain.unmatched == 0
    assert chain.total == [offset_ns + 300_000] * 5
    assert chain.tick_wait == [offset_ns] * 5
    assert chain.compute == [200_000] * 5
    assert chain.transport == [100_000] * 5


def test_match_commands_takes_the_newest_sample_with_those_values_before_the_tick():
    samples, estimates, commands = _tick_chain(3 * MS)
    # The same state published again later (a bike at rest): the later tick used the later
    # sample, the earlier tick the earlier one.
    values = estimates[1][2]
    samples[values].append(35 * MS)
    estimates.append((45 * MS + 250_000, 45 * MS, values))
    commands.append((45 * MS + 200_000, 45 * MS + 300_000))
    chain = match_commands(samples, estimates, commands)
    assert chain.unmatched == 0
    assert chain.tick_wait[1] == 3 * MS and chain.tick_wait[-1] == 10 * MS


def test_match_commands_counts_what_it_cannot_pair():
    samples, estimates, commands = _tick_chain(3 * MS)
    estimates.append((60 * MS, 59 * MS, (9.0, 9.0, 9.0, 9.0)))   # no such sample
    del commands[2]                                             # tick 2's command lost
    chain = match_commands(samples, estimates, commands)
    assert chain.unmatched == 2 and len(chain.total) == 4

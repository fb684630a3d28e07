"""The hardware loop in real time: the processes through the serial link against the
simulated plant, with the same filter and controller.

:mod:`rwbike_bringup.hardware_loop` compares the two in virtual time, where the only
difference is the link. This module runs the installed executables, each at its defaults
(no params file; the strategy and the initial tilt are the only choices), in real time:

- **through the link**: ``fake_mcu --link PATH --tilt-deg D --noise-seed N
  --noise-from-release --log-csv F`` + ``driver -p port:=PATH`` + ``complementary_filter`` +
  ``controller``; the truth is the fake MCU's CSV (its clock);
- **simulated plant**: ``sim -p initial_tilt_deg:=D -p noise_seed:=N -p
  noise_from_release:=true`` + the same filter and controller (imu sensing, the default);
  the truth is ``state/true`` (its stamps), the release the plant's ``released_at_s`` in
  ``/diagnostics``.

Both plants restart their IMU noise at the release from the seed's release stream, so run
``N`` of each stack reads the same noise while the bike is free, however long each hold
took: the runs of one seed are a pair.

Each run is a new set of processes. The bike is held while the filter calibrates and let go
once the controller is ready; the criteria are the paper's over ``window_s`` from the
release. The runs of one case alternate between the two stacks, so that a change of the
host's load falls on both. Each run also records the longest gap between two motor
commands (the fake MCU's record; the probe's arrivals for the simulated plant), which says
how much the host held the loop up.

``python -m rwbike_bringup.hardware_realtime`` prints, per strategy and tilt, the median of
each criterion over the runs of each stack, their spread, the difference of the medians
and its 90 % bootstrap interval (how much of the difference the choice of runs alone
explains), and the median of the per-seed differences with its own interval
(docs/hardware.md, In real time). Real time on a loaded machine moves the criteria: run it
on a quiet one.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from rwbike_bringup.probe import Probe, deep
from rwbike_bringup.processes import ProcessGroup, isolate_dds
from rwbike_control import criteria
from rwbike_control.strategies import STRATEGIES
from rwbike_msgs_py import contract, convert
from rwbike_plant.fake_mcu import command_gaps_s, released_rows, run_time_s

#: ROS domain of the runs when ``ROS_DOMAIN_ID`` is not set.
DEFAULT_DOMAIN_ID = 93
STACKS = ('link', 'simulated plant')
#: Longest wait for one run (discovery, the hold, the window) in wall seconds.
RUN_TIMEOUT_S = 60.0
#: Margin after the window before a run is stopped (s of the run's clock).
TAIL_S = 0.3
CRITERIA = tuple(criteria.Criteria.__dataclass_fields__)
#: Resamples of the bootstrap interval of a difference of medians (:func:`summary`); its
#: generator's seed is fixed, so one set of runs always gives the same interval.
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 0


class RealtimeError(RuntimeError):
    """A run could not be measured (a process ended, the bike was never let go)."""


@dataclass(frozen=True)
class RealtimeRun:
    """One realtime run: the paper's criteria over the window, and how the host did."""

    stack: str                 # one of STACKS
    strategy: str
    tilt_deg: float
    seed: int
    criteria: dict             # criteria.Criteria.as_dict()
    max_command_gap_s: float   # longest gap between two motor commands in the window
    peak_tilt_deg: float       # largest |tilt| in the window
    #: The controller's faults in the window (``'+0.01 s: stale:imu'``): the loop was cut
    #: off (0 V) by the host, not by itself; such a run is left out of :func:`summary`.
    faults: tuple = ()


def _criteria(t_s: np.ndarray, tilt_rad: np.ndarray, window_s: float) -> dict:
    keep = t_s <= window_s + 1e-9
    return criteria.evaluate(t_s[keep], tilt_rad[keep]).as_dict()


def _alive(group: ProcessGroup) -> None:
    ended = group.ended()
    if ended:
        raise RealtimeError(f'a process ended during the run: {ended}\n'
                            f'{group.log_tails(1500)}')


class _Diagnostics:
    """The probe's view of ``/diagnostics`` during one run: the plant's release instant and
    the controller's fault reports (stamp ns, fault text)."""

    def __init__(self, probe: Probe):
        self.released_ns: int | None = None
        self.faults: list = []
        probe.subscribe(DiagnosticArray, contract.DIAGNOSTICS_TOPIC, self._on_diag,
                        contract.DIAGNOSTICS_QOS)

    def _on_diag(self, msg) -> None:
        for status in msg.status:
            values = convert.diagnostic_values(status)
            at = values.get(contract.DIAG_KEY_RELEASED_AT, '')
            if at and self.released_ns is None:
                self.released_ns = round(float(at) * 1e9)
            if values.get('report') == 'change' and values.get(contract.DIAG_KEY_FAULT):
                self.faults.append((convert.stamp_to_ns(msg.header.stamp),
                                    values[contract.DIAG_KEY_FAULT]))

    def faults_in(self, release_ns: int, window_s: float) -> tuple:
        end = release_ns + round(window_s * 1e9)
        return tuple(f'+{(t - release_ns) * 1e-9:.2f} s: {text}' for t, text in self.faults
                     if release_ns <= t <= end)


def run_link(probe: Probe, folder: Path, strategy: str, tilt_deg: float, seed: int,
             window_s: float) -> RealtimeRun:
    """One run through ``fake_mcu`` + ``driver`` + filter + controller (their defaults)."""
    link, truth = folder / 'tty', folder / 'truth.csv'
    diagnostics = _Diagnostics(probe)
    try:
        rows = _run_link(probe, folder, strategy, tilt_deg, seed, window_s, link, truth)
    finally:
        probe.unsubscribe_all()
    t = np.array([float(r['time_s']) for r in rows])
    t -= t[0]
    tilt = np.array([float(r['tilt_rad']) for r in rows])
    window = [r for r, ti in zip(rows, t) if ti <= window_s + 1e-9]
    gaps = command_gaps_s(window)
    release_ns = round(float(rows[0]['host_time_s']) * 1e9)
    return RealtimeRun('link', strategy, tilt_deg, seed, _criteria(t, tilt, window_s),
                       max(gaps) if gaps else math.nan,
                       math.degrees(np.abs(tilt[t <= window_s + 1e-9]).max()),
                       diagnostics.faults_in(release_ns, window_s))


def _run_link(probe, folder, strategy, tilt_deg, seed, window_s, link, truth) -> list:
    with ProcessGroup(folder) as group:
        group.start('rwbike_plant', 'driver', params={'port': str(link)})
        group.start('rwbike_imu', 'complementary_filter')
        group.start('rwbike_control', 'controller', params={'strategy': strategy})
        group.start('rwbike_plant', 'fake_mcu', '--link', str(link), '--tilt-deg',
                    str(tilt_deg), '--noise-seed', str(seed), '--noise-from-release',
                    '--log-csv', str(truth))
        end = time.monotonic() + RUN_TIMEOUT_S
        while run_time_s(truth) < window_s + TAIL_S:
            _alive(group)
            if time.monotonic() > end:
                raise RealtimeError(f'through the link, {strategy} from {tilt_deg:g}°: '
                                    f'the run did not last {window_s:g} s after a release '
                                    f'within {RUN_TIMEOUT_S:g} s\n{group.log_tails(1500)}')
            probe.spin_for(0.2)
    return released_rows(truth)


def run_simulated(probe: Probe, folder: Path, strategy: str, tilt_deg: float, seed: int,
                  window_s: float) -> RealtimeRun:
    """One run of the simulated plant (realtime, imu sensing) + filter + controller."""
    samples: list = []       # (stamp_ns, tilt_rad)
    commands: list = []      # arrival (monotonic s)
    diagnostics = _Diagnostics(probe)
    probe.subscribe(JointState, contract.TRUE_STATE_TOPIC,
                    lambda m: samples.append((convert.stamp_to_ns(m.header.stamp),
                                              m.position[0])),
                    deep(contract.STREAM_QOS))
    probe.subscribe(Float64, contract.VOLTAGE_TOPIC,
                    lambda _m: commands.append((time.monotonic(), len(samples))),
                    deep(contract.COMMAND_QOS))

    def run_s() -> float:
        released = diagnostics.released_ns
        return (samples[-1][0] - released) * 1e-9 if released and samples else 0.0
    try:
        with ProcessGroup(folder) as group:
            group.start('rwbike_plant', 'sim', params={'initial_tilt_deg': float(tilt_deg),
                                                       'noise_seed': seed,
                                                       'noise_from_release': True})
            # The plant first, until the probe has its held samples: a best-effort reader
            # loses what comes before it has matched the writer (discovery takes up to
            # seconds here), and the plant holds the bike until the controller is ready.
            if not probe.wait(lambda: samples or group.ended(), RUN_TIMEOUT_S) \
                    or not samples:
                raise RealtimeError(f'no state/true sample from the simulated plant\n'
                                    f'{group.log_tails(1500)}')
            group.start('rwbike_imu', 'complementary_filter')
            group.start('rwbike_control', 'controller', params={'strategy': strategy})
            end = time.monotonic() + RUN_TIMEOUT_S
            while run_s() < window_s + TAIL_S:
                _alive(group)
                if time.monotonic() > end:
                    raise RealtimeError(
                        f'simulated plant, {strategy} from {tilt_deg:g}°: the run did not '
                        f'last {window_s:g} s after a release within {RUN_TIMEOUT_S:g} s\n'
                        f'{group.log_tails(1500)}')
                probe.spin_once()
    finally:
        probe.unsubscribe_all()
    stamps = np.array([s[0] for s in samples])
    tilt = np.array([s[1] for s in samples])
    order = np.argsort(stamps, kind='stable')
    stamps, tilt = stamps[order], tilt[order]
    released = diagnostics.released_ns
    if stamps[0] >= released:
        raise RealtimeError('the probe had no held sample before the release')
    free = stamps >= released
    t = (stamps[free] - released) * 1e-9
    tilt = tilt[free]
    # As the fake MCU's, the truth from the release on, for a look at the run.
    np.savetxt(folder / 'truth.csv', np.column_stack([t, tilt]), delimiter=',',
               header='time_s,tilt_rad', comments='', fmt='%.9g')
    # The window's commands: those that arrived while its samples were arriving.
    first = int(np.argmax(free))
    last = first + int(np.count_nonzero(t <= window_s + 1e-9))
    arrivals = [a for a, n in commands if first <= n <= last]
    gaps = np.diff(arrivals)
    return RealtimeRun('simulated plant', strategy, tilt_deg, seed,
                       _criteria(t, tilt, window_s),
                       float(gaps.max()) if len(gaps) else math.nan,
                       math.degrees(np.abs(tilt[t <= window_s + 1e-9]).max()),
                       diagnostics.faults_in(released, window_s))


def compare(strategies=STRATEGIES, tilts_deg=(2.0, 3.0), runs: int = 5,
            window_s: float = 3.0, log_dir: str | None = None, progress=None,
            first_seed: int = 0) -> list[RealtimeRun]:
    """``runs`` realtime runs of each stack per strategy and tilt (seeds ``first_seed`` …
    ``first_seed + runs - 1``, the two stacks alternating); every run, in the order made.
    A later call with ``first_seed`` past the seeds of an earlier one adds new pairs to it
    (:func:`load_runs` of both files).

    Raises
    ------
    ValueError
        For an unknown strategy, fewer than one run, a negative first seed or a bad
        window.
    RealtimeError
        When a run cannot be measured.
    """
    for strategy in strategies:
        if strategy not in STRATEGIES:
            raise ValueError(f'unknown strategy {strategy!r}; allowed: {list(STRATEGIES)}')
    if runs < 1:
        raise ValueError(f'runs must be at least 1, got {runs}')
    if first_seed < 0:
        raise ValueError(f'first_seed must be 0 or more, got {first_seed}')
    if not (math.isfinite(window_s) and window_s > 0):
        raise ValueError(f'window_s must be a positive number of seconds, got {window_s}')
    isolate_dds(DEFAULT_DOMAIN_ID)
    out: list[RealtimeRun] = []
    with tempfile.TemporaryDirectory(prefix='rwbike-hw-rt-') as tmp:
        root = Path(log_dir or tmp)
        with Probe('hardware_realtime_probe') as probe:
            for strategy in strategies:
                for tilt in tilts_deg:
                    for seed in range(first_seed, first_seed + runs):
                        makers = (run_link, run_simulated)
                        for make in makers if seed % 2 == 0 else makers[::-1]:
                            folder = root / f'{strategy}-{tilt:g}-{seed}-{make.__name__}'
                            folder.mkdir(parents=True, exist_ok=True)
                            out.append(make(probe, folder, strategy, tilt, seed, window_s))
                            if progress is not None:
                                progress(out[-1])
    return out


def _diff_pct(link: float, ref: float) -> float:
    if ref and math.isfinite(ref):
        return (link - ref) / ref * 100
    return 0.0 if link == ref else math.nan   # (both not settled: the same outcome)


def bootstrap_interval(link: list, simulated: list, level: float = 0.9) -> tuple:
    """The ``level`` interval (%) of the difference of the two medians, by resampling each
    stack's runs (:data:`BOOTSTRAP_RESAMPLES` times, seeded): how far the difference moves
    by the choice of runs alone. ``(nan, nan)`` with fewer than two runs on a side."""
    if len(link) < 2 or len(simulated) < 2:
        return (math.nan, math.nan)
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    a, b = np.asarray(link, float), np.asarray(simulated, float)
    med_a = np.median(rng.choice(a, (BOOTSTRAP_RESAMPLES, len(a))), axis=1)
    med_b = np.median(rng.choice(b, (BOOTSTRAP_RESAMPLES, len(b))), axis=1)
    diffs = np.array([_diff_pct(x, y) for x, y in zip(med_a, med_b)])
    diffs = diffs[np.isfinite(diffs)]
    if len(diffs) < BOOTSTRAP_RESAMPLES / 2:
        return (math.nan, math.nan)
    tail = (1 - level) / 2 * 100
    return tuple(float(q) for q in np.percentile(diffs, [tail, 100 - tail]))


def paired_interval(differences: list, scale: float, level: float = 0.9) -> tuple:
    """The ``level`` interval (% of ``scale``) of the median of paired differences, by
    resampling the pairs (:data:`BOOTSTRAP_RESAMPLES` times, seeded). ``(nan, nan)`` with
    fewer than two pairs or no usable scale."""
    d = np.asarray(differences, float)
    if len(d) < 2 or not (math.isfinite(scale) and scale):
        return (math.nan, math.nan)
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    medians = np.median(rng.choice(d, (BOOTSTRAP_RESAMPLES, len(d))), axis=1) / scale * 100
    tail = (1 - level) / 2 * 100
    # Resampled medians themselves, not interpolated: a pair where one stack did not settle
    # is an infinite difference, and inf - inf has no meaning.
    return tuple(float(q) for q in np.percentile(medians, [tail, 100 - tail],
                                                 method='inverted_cdf'))


def paired_differences(runs: list[RealtimeRun], strategy: str, tilt_deg: float,
                       key: str) -> list[float]:
    """Criterion ``key`` through the link minus the simulated plant's, one per seed both
    stacks ran without a fault (the same noise after the release: ``--noise-from-release``);
    0 where neither settled, ``±inf`` where only one did."""
    by_seed: dict = {}
    for r in runs:
        if (r.strategy, r.tilt_deg) == (strategy, tilt_deg) and not r.faults:
            by_seed.setdefault(r.seed, {})[r.stack] = r.criteria[key]
    out = []
    for pair in by_seed.values():
        if len(pair) == len(STACKS):
            a, b = pair['link'], pair['simulated plant']
            out.append(0.0 if a == b else a - b)
    return out


def summary(runs: list[RealtimeRun]) -> list[dict]:
    """Per strategy, tilt and criterion: each stack's median, min and max over its runs
    without a fault in the window, the difference of the medians (%, the link's against the
    simulated plant's), how many runs of each stack were left out (``left_out``), and, over
    the seeds both stacks ran, the median of the paired differences (``paired_pct``, % of
    the simulated plant's median) with its bootstrap interval and the number of pairs."""
    cases = sorted({(r.strategy, r.tilt_deg) for r in runs},
                   key=lambda c: (STRATEGIES.index(c[0]), c[1]))
    rows = []
    for strategy, tilt in cases:
        for key in CRITERIA:
            case = {s: [r for r in runs
                        if (r.stack, r.strategy, r.tilt_deg) == (s, strategy, tilt)]
                    for s in STACKS}
            by_stack = {s: [r.criteria[key] for r in v if not r.faults] or [math.nan]
                        for s, v in case.items()}
            med = {s: statistics.median(v) for s, v in by_stack.items()}
            ref = med['simulated plant']
            diff = _diff_pct(med['link'], ref)
            rows.append({'strategy': strategy, 'tilt_deg': tilt, 'criterion': key,
                         'link': med['link'], 'simulated_plant': ref, 'diff_pct': diff,
                         'diff_interval_pct': bootstrap_interval(by_stack['link'],
                                                                 by_stack['simulated plant']),
                         'link_range': (min(by_stack['link']), max(by_stack['link'])),
                         'simulated_range': (min(by_stack['simulated plant']),
                                             max(by_stack['simulated plant'])),
                         'left_out': {s: sum(1 for r in v if r.faults)
                                      for s, v in case.items()},
                         **_paired(runs, strategy, tilt, key, ref)})
    return rows


def _paired(runs, strategy, tilt, key, scale) -> dict:
    d = paired_differences(runs, strategy, tilt, key)
    pct = (float(np.median(d)) / scale * 100 if d and math.isfinite(scale) and scale
           else math.nan)
    return {'pairs': len(d), 'paired_pct': pct,
            'paired_interval_pct': paired_interval(d, scale)}


def save_runs(runs: list[RealtimeRun], path: str | Path) -> None:
    """Write the runs to a JSON file (:func:`load_runs` reads it back), making its folder
    when there is none."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps([dataclasses.asdict(r) for r in runs], indent=1))


def check_writable(path: str | Path) -> None:
    """Make the folder of ``path`` if there is none; ValueError when a file could not be
    written there (the folder is not writable, or the path is a folder)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.is_dir() or not os.access(path.parent, os.W_OK):
        raise ValueError(f'cannot write the runs to {path}: '
                         + ('it is a folder' if path.is_dir() else 'its folder is not writable'))


def load_runs(*paths: str | Path) -> list[RealtimeRun]:
    """The runs of the files :func:`save_runs` wrote, in the order given.

    Raises
    ------
    ValueError
        When a file is not such a list of runs, or when two files hold a run of the same
        stack, case and seed (a pair must be one run of each stack).
    """
    out: list[RealtimeRun] = []
    where: dict = {}
    for path in paths:
        try:
            items = json.loads(Path(path).read_text())
            runs = [RealtimeRun(**{**item, 'faults': tuple(item.get('faults', ()))})
                    for item in items]
        except (OSError, TypeError, json.JSONDecodeError) as err:
            raise ValueError(f'{path} is not a file of realtime runs: {err}') from None
        for r in runs:
            key = (r.stack, r.strategy, r.tilt_deg, r.seed)
            if key in where:
                raise ValueError(f'{path} and {where[key]} both hold the {r.stack} run of '
                                 f'{r.strategy} from {r.tilt_deg:g}° with seed {r.seed}; '
                                 'give each file its own seeds (--first-seed)')
            where[key] = path
        out += runs
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m rwbike_bringup.hardware_realtime``: run and print the comparison."""
    parser = argparse.ArgumentParser(prog='python -m rwbike_bringup.hardware_realtime',
                                     description=__doc__.split('\n\n')[0])
    parser.add_argument('--strategies', default=','.join(STRATEGIES))
    parser.add_argument('--tilts', default='2,3', help='initial tilts (deg), comma-separated')
    parser.add_argument('--runs', type=int, default=5, help='runs of each stack per case')
    parser.add_argument('--first-seed', type=int, default=0,
                        help='noise seed of the first run of a case (the next runs count up)')
    parser.add_argument('--window-s', type=float, default=3.0,
                        help='seconds after the release the criteria cover')
    parser.add_argument('--log-dir', default=None,
                        help='keep each run\'s logs and CSV here (default: a temporary dir)')
    parser.add_argument('--save', default=None, help='also write the runs to this JSON file')
    parser.add_argument('--load', nargs='+', default=None, metavar='FILE',
                        help='print the table of the runs in these JSON files (no new runs)')
    args = parser.parse_args(argv)

    def progress(r: RealtimeRun) -> None:
        c = r.criteria
        print(f'  {r.strategy:<5} {r.tilt_deg:g}° seed {r.seed} {r.stack:<15}  '
              f'mae {c["mae_rad"]:.5f} rad  overshoot {c["max_overshoot_rad"]:.5f} rad  '
              f'settling {c["settling_time_s"]:.2f} s  peak {r.peak_tilt_deg:.2f}°  '
              f'longest command gap {r.max_command_gap_s * 1e3:.0f} ms'
              + (f'  LEFT OUT, faults: {"; ".join(r.faults)}' if r.faults else ''), flush=True)
    try:
        strategies = [s for s in args.strategies.split(',') if s]
        tilts = [float(t) for t in args.tilts.split(',') if t]
        if args.load:
            runs = load_runs(*args.load)
        else:
            if args.save:
                check_writable(args.save)   # now, not after the runs
            runs = compare(strategies, tilts, args.runs, args.window_s, args.log_dir,
                           progress, args.first_seed)
        if args.save:
            save_runs(runs, args.save)
    except (ValueError, OSError, RealtimeError) as err:
        print(f'{parser.prog}: error: {err}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    counts = sorted({sum(1 for q in runs if (q.stack, q.strategy, q.tilt_deg)
                         == (r.stack, r.strategy, r.tilt_deg)) for r in runs})
    print(f'\nmedian of {"/".join(map(str, counts))} realtime runs per stack (min-max), '
          f'criteria over '
          f'{args.window_s:g} s from the release; runs in which the controller reported a '
          'fault (the host cut the loop off) left out')
    print(f'{"strategy":<8}  {"tilt":<4}  {"criterion":<17}  {"through the link":<27}  '
          f'{"simulated plant":<27}  diff %  (90 % bootstrap)  paired %  (90 %)  pairs')
    for row in summary(runs):
        cells = [f'{row[k]:<8.4g} ({lo:.4g}-{hi:.4g})'
                 for k, (lo, hi) in (('link', row['link_range']),
                                     ('simulated_plant', row['simulated_range']))]
        out = row['left_out']
        lo_pct, hi_pct = row['diff_interval_pct']
        left = (f'  (left out: {out["link"]} link, {out["simulated plant"]} simulated)'
                if any(out.values()) and row['criterion'] == CRITERIA[0] else '')
        p_lo, p_hi = row['paired_interval_pct']
        print(f'{row["strategy"]:<8}  {row["tilt_deg"]:<4g}  {row["criterion"]:<17}  '
              f'{cells[0]:<27}  {cells[1]:<27}  {row["diff_pct"]:+6.1f}  '
              f'({lo_pct:+.0f} .. {hi_pct:+.0f})'.ljust(122)
              + f'  {row["paired_pct"]:+6.1f}  ({p_lo:+.0f} .. {p_hi:+.0f})  {row["pairs"]}{left}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

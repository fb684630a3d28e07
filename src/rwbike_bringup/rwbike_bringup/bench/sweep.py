"""The bench's ``sweep`` section: the robustness sweep on 1 vs 2 local workers, and Dask.

The bundled ``robustness`` sweep (:mod:`rwbike_bringup.sweep`) runs three times into
fresh folders: on 1 local worker process, on 2, and on a ``distributed.LocalCluster`` of
2 worker processes (one thread each) on 127.0.0.1. The figure is the wall time of the
cases (workers already started; their start-up is given apart), the speed-up is the
1-worker time over the others, measured in the same run; the three ``results.csv`` must
be identical (reported, not asserted). On a 2-core machine the issue asks for ≥ 1.6x.

docs/benchmarks.md (sweep) has the figures measured here.
"""

from __future__ import annotations

import dataclasses
import io
import tempfile
import time
from pathlib import Path

from rwbike_bringup.bench.framework import Section
from rwbike_bringup.sweep.config import case_count, load
from rwbike_bringup.sweep.executor import DaskExecutor, LocalExecutor
from rwbike_bringup.sweep.runner import run_sweep
from rwbike_bringup.sweep.table import RESULTS_FILE

#: Monte-Carlo draws with ``--quick`` (the bundled example has 20).
QUICK_SAMPLES = 4


def _run(config, folder: Path, make) -> dict:
    start = time.perf_counter()
    with make() as executor:
        started = time.perf_counter() - start
        result = run_sweep(config, folder, executor, plot=False,
                           progress_stream=io.StringIO())
    return {'executor': executor.description, 'startup_s': started, 'wall_s': result.wall_s,
            'lost': len(result.lost), 'table': (folder / RESULTS_FILE).read_bytes()}


def sweep_section(options) -> list:
    """Run the robustness sweep on 1 and 2 local workers and a 2-worker Dask cluster.

    ``options.quick`` draws fewer Monte-Carlo samples.
    """
    # distributed takes a second to import: only when this section runs.
    from distributed import LocalCluster

    config = load('robustness')
    if options.quick:
        config = dataclasses.replace(config, samples=QUICK_SAMPLES)
    rows = []
    with tempfile.TemporaryDirectory(prefix='rwbike-bench-sweep-') as tmp:
        tmp = Path(tmp)
        runs = [('local, 1 worker', _run(config, tmp / 'one', lambda: LocalExecutor(1))),
                ('local, 2 workers', _run(config, tmp / 'two', lambda: LocalExecutor(2)))]
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                          host='127.0.0.1', dashboard_address=None) as cluster:
            runs.append(('dask LocalCluster, 2 workers',
                         _run(config, tmp / 'dask',
                              lambda: DaskExecutor(cluster.scheduler_address))))
    reference = runs[0][1]
    for name, run in runs:
        rows.append({'item': name, 'cases': case_count(config), 'wall_s': run['wall_s'],
                     'speedup_vs_1': reference['wall_s'] / run['wall_s'],
                     'startup_s': run['startup_s'], 'lost': run['lost'],
                     'same_results_csv': run['table'] == reference['table']})
    notes = [f'sweep {config.name}: {case_count(config)} cases (offline closed loop, 6 s '
             f'each); wall_s is the cases only, startup_s starting the workers.',
             'speedup_vs_1: 1-worker wall_s / this wall_s, same run; the issue asks for '
             '>= 1.6 with 2 workers on 2 cores.']
    return [Section(name='sweep', title='sweep: the robustness example on 1 and 2 workers',
                    columns=['item', 'cases', 'wall_s', 'speedup_vs_1', 'startup_s', 'lost',
                             'same_results_csv'], rows=rows, notes=notes)]

"""``rwbike recoverable``: the physical limit against an independent bang-bang search, LQR's
figure against direct closed-loop runs, never above the limit; bad input.

One quick run of the command (resolution 1e-3°, LQR only) is shared by the checks. Needs
the sourced workspace (``bash scripts/ws.sh python -m pytest tests/test_recoverable.py``).
"""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess

import numpy as np
import pytest

from rwbike_bringup import cli
from rwbike_control import closed_loop
from rwbike_control.strategies import StrategyConfig, make_strategy
from rwbike_plant.model import dynamics, preset, rk4_step

#: The limit measured independently for issue 11 (CasADi, RK4, 4 s, terminal rest).
INDEPENDENT_LIMIT_DEG = 3.10


@pytest.fixture(scope='module')
def report():
    rwbike = shutil.which('rwbike')
    assert rwbike, 'run the tests in the sourced workspace (bash scripts/ws.sh ...)'
    done = subprocess.run([rwbike, 'recoverable', '--preset', 'paper', '--json', '--quick',
                           '--strategies', 'lqr', '--workers', '2'], capture_output=True,
                          text=True,
                          timeout=900)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def bang_bang_catch_limit_deg(params, voltage_v: float = 12.0, horizon_s: float = 6.0,
                              resolution_deg: float = 1e-4) -> float:
    """The largest tilt from rest from which full voltage brings the tilt back to zero.

    Independent of the rest problem: no optimiser, the numpy model, RK4 at 1 ms. Bringing
    the tilt back to zero is necessary for coming to rest, and from rest nothing beats full
    voltage at once (it is what the optimum does), so this is the limit seen from above.
    """
    def caught(tilt_deg: float) -> bool:
        x = np.radians([tilt_deg, 0.0, 0.0, 0.0])
        for _ in range(int(horizon_s / 0.001)):
            x = rk4_step(lambda s: dynamics(params, s, voltage_v), x, 0.001)
            if x[0] <= 0.0:
                return True
            if x[0] > 0.5:
                return False
        return False

    lo, hi = 0.0, 9.0
    while hi - lo > resolution_deg:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if caught(mid) else (lo, mid)
    return lo


def test_the_physical_limit_is_the_independently_measured_one(report):
    assert report['physical_limit_deg'] == pytest.approx(INDEPENDENT_LIMIT_DEG, abs=0.05)
    lo, hi = report['physical_limit_bracket_deg']
    assert lo == report['physical_limit_deg'] and 0 < hi - lo <= 1e-3


def test_the_physical_limit_agrees_with_a_bang_bang_search(report):
    bang_bang = bang_bang_catch_limit_deg(preset('paper'))
    assert report['physical_limit_deg'] == pytest.approx(bang_bang, abs=2e-3)


def test_lqr_recovers_practically_all_of_it_and_never_more(report):
    lqr = report['strategies']['lqr']
    assert lqr['fraction_of_limit'] >= 0.98
    assert lqr['not_above_limit'] is True
    assert lqr['recoverable_deg'] <= report['physical_limit_deg']
    # With IMU sensing the worse of the two directions is the figure.
    both = lqr['imu_by_direction_deg']
    assert lqr['imu_recoverable_deg'] == min(both['positive'], both['negative'])
    assert 0.85 <= lqr['imu_fraction_of_limit'] <= 1.0


def test_lqr_figure_matches_direct_closed_loop_runs(report):
    lo, hi = report['strategies']['lqr']['bracket_deg']
    lqr = make_strategy('lqr', StrategyConfig())
    runs = {tilt: closed_loop.simulate(lqr, closed_loop.initial_state(tilt), duration_s=6.0)
            for tilt in (lo, hi)}
    assert np.max(np.abs(runs[lo].tilt[-1000:])) < math.radians(0.25)   # back upright
    assert np.max(np.abs(runs[hi].tilt)) > math.radians(25.0)           # fell


def test_each_tick_of_delay_costs_recoverable_tilt(report):
    delay = report['delay']['lqr']
    figures = [p['recoverable_deg'] for p in delay['points']]
    assert [p['ticks'] for p in delay['points']] == [0, 1, 2, 3, 4, 5]
    assert all(a > b for a, b in zip(figures, figures[1:]))
    assert 1.0 < delay['loss_per_tick_pct'] < 20.0


@pytest.mark.parametrize('argv,match', [
    (['--set', 'bogus=1'], "unknown model parameter.*'bogus'"),
    (['--set', 'gear_ratio=-3'], 'gear_ratio must be a finite number > 0'),
    (['--strategies', 'pid'], 'must be a comma-separated list of lqr, lmpc, nmpc'),
    (['--scheduler', 'localhost'], 'must be a Dask scheduler address'),
    (['--voltage-limit', '0'], 'must be a finite number > 0'),
])
def test_bad_input_is_refused_with_its_name(argv, match, capsys):
    try:
        code = cli.main(['recoverable', *argv])
    except SystemExit as exc:  # argparse's own refusals
        code = exc.code
    assert code == 2
    assert re.search(match, capsys.readouterr().err)

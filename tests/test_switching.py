"""Strategy switching and off-path rebuilds (the controller's switching core)."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rwbike_control.strategies import (
    DEFAULT_LMPC_SOLVER,
    DEFAULT_NMPC_SOLVER,
    STRATEGIES,
    StrategyConfig,
    make_strategy,
)
from rwbike_control.switching import (
    StrategySettings,
    StrategySwitcher,
    build_generation,
    check_strategy,
)

X = np.array([math.radians(1.0), 0.05, 0.2, 2.0])


@pytest.fixture(scope='module')
def paper_generation():
    return build_generation(StrategySettings())


def test_settings_give_the_strategy_config_and_options():
    s = StrategySettings(horizon=8, nmpc_solver='ipopt', voltage_limit_v=6.0)
    config = s.config()
    assert isinstance(config, StrategyConfig)
    assert (config.horizon, config.voltage_limit_v, config.q_diag) == (8, 6.0,
                                                                       (1000.0, 0.0, 0.001, 0.0))
    assert s.options('nmpc') == {'solver': 'ipopt'} and s.options('lqr') == {}
    assert s.options('lmpc') == {'solver': DEFAULT_LMPC_SOLVER}
    assert StrategySettings().options('nmpc') == {'solver': DEFAULT_NMPC_SOLVER}
    assert s.with_changes({'q_diag': [1, 2, 3, 4], 'strategy': 'nmpc'}).q_diag == (1.0, 2.0,
                                                                                  3.0, 4.0)


@pytest.mark.parametrize('changes,match', [
    ({'horizon': 0}, r'horizon must be an integer in \[1, 50\], got 0'),
    ({'horizon': 51}, 'horizon .* got 51'),
    ({'voltage_limit_v': 0.0}, r'voltage_limit_v must be in \(0, 24\] V, got 0.0'),
    ({'voltage_limit_v': 25.0}, 'got 25.0'),
    ({'nmpc_solver': 'qpoases'},
     "unknown nmpc_solver 'qpoases'; allowed: \\['sqp', 'rti', 'rti_c', 'ipopt'\\]"),
    ({'lmpc_solver': 'qpoases'}, "unknown lmpc_solver 'qpoases'; allowed: \\['osqp', 'daqp'\\]"),
    ({'preset': 'mars'}, "unknown preset 'mars'"),
    ({'q_diag': (1.0, -1.0, 0.0, 0.0)}, 'q_diag must be 4 finite numbers >= 0'),
    ({'r': 0.0}, 'r must be'),
])
def test_bad_settings_are_refused_naming_the_value(changes, match):
    with pytest.raises(ValueError, match=match):
        StrategySettings().with_changes(changes).validate()


def test_unknown_strategy_is_refused_naming_the_allowed_ones():
    with pytest.raises(ValueError, match=r"unknown strategy 'foo'; allowed: \['lqr', 'lmpc'"):
        check_strategy('foo')


@pytest.mark.parametrize('before,after', [(a, b) for a in STRATEGIES for b in STRATEGIES
                                          if a != b])
def test_switch_is_bumpless_and_applied_at_the_next_tick(before, after):
    switcher = StrategySwitcher(before, StrategySettings())
    x = X.copy()
    for _ in range(5):
        v = switcher.at_tick(x, 0.0).compute(x).voltage
    switcher.request_strategy(after)
    assert switcher.active.name == before and switcher.wanted == after
    incoming = switcher.at_tick(x, v)
    assert incoming.name == after and switcher.switches == 1
    # Exactly what the new strategy, started from this state and the last command, gives.
    reference = make_strategy(after, StrategyConfig(), **StrategySettings().options(after))
    reference.reset(x, v)
    assert incoming.compute(x).voltage == pytest.approx(reference.compute(x).voltage,
                                                        abs=1e-9)


def test_rebuild_runs_off_the_control_path_and_is_swapped_in_at_a_tick(paper_generation):
    release = threading.Event()
    built = []

    def slow_build(settings):
        if built:  # the start-up build is synchronous; the rebuild waits to be released
            assert release.wait(10.0)
        built.append(settings)
        return build_generation(settings) if len(built) > 1 else paper_generation

    switcher = StrategySwitcher('lqr', StrategySettings(), build=slow_build)
    old = switcher.active
    limited = StrategySettings(voltage_limit_v=1.0)
    switcher.request_settings(limited)
    # The build is blocked: ticks go on with the old set-up, without waiting.
    for _ in range(3):
        assert switcher.at_tick(X, 0.0) is old
    assert switcher.rebuild_pending and switcher.rebuilds == 0
    release.set()
    assert switcher.wait_idle(10.0)
    new = switcher.at_tick(X, 0.0)
    assert new is not old and switcher.rebuilds == 1 and switcher.settings == limited
    assert abs(new.compute(X * 3).voltage) == pytest.approx(1.0)
    assert not switcher.rebuild_pending
    switcher.close()


def test_a_newer_request_supersedes_one_being_built():
    gate = threading.Event()
    calls = []

    def build(settings):
        calls.append(settings)
        if len(calls) == 2:
            assert gate.wait(10.0)
        return build_generation(settings)

    switcher = StrategySwitcher('lqr', StrategySettings(), build=build)
    switcher.request_settings(StrategySettings(horizon=3))
    while len(calls) < 2:
        time.sleep(0.001)
    switcher.request_settings(StrategySettings(horizon=7))
    gate.set()
    assert switcher.wait_idle(10.0)
    switcher.at_tick(X, 0.0)
    assert switcher.settings.horizon == 7 and switcher.rebuilds == 1
    switcher.close()


def test_a_failed_build_keeps_the_old_set_up_and_says_why():
    def build(settings):
        if settings.horizon == 9:
            raise ValueError('no stabilising solution for these weights')
        return build_generation(settings)

    switcher = StrategySwitcher('lmpc', StrategySettings(), build=build)
    old = switcher.active
    switcher.request_settings(StrategySettings(horizon=9))
    assert switcher.wait_idle(10.0)
    assert switcher.at_tick(X, 0.0) is old
    assert 'no stabilising solution' in switcher.build_error and 'horizon=9' in \
        switcher.build_error
    switcher.close()


def test_compiled_solver_without_a_compiler_is_refused_by_validation(monkeypatch):
    monkeypatch.setenv('CC', '/nonexistent/bin/cc')
    with pytest.raises(ValueError, match=r"nmpc_solver 'rti_c' is not available: rti_c needs "
                                         r"a C compiler: no C compiler: '/nonexistent/bin/cc' "
                                         r"not found \(from CC="):
        StrategySettings(nmpc_solver='rti_c').validate()
    # The other solvers need no compiler.
    StrategySettings(nmpc_solver='rti').validate()


def test_a_compiler_that_fails_keeps_the_old_set_up_and_says_why(monkeypatch, tmp_path):
    # ``false`` is found (validation cannot tell) but fails: the build is refused with its
    # reason and the running generation stays.
    monkeypatch.setenv('RWBIKE_CACHE_DIR', str(tmp_path))
    monkeypatch.setenv('CC', 'false')
    switcher = StrategySwitcher('nmpc', StrategySettings())
    old = switcher.active
    settings = StrategySettings(nmpc_solver='rti_c').validate()
    switcher.request_settings(settings)
    assert switcher.wait_idle(60.0)
    assert switcher.at_tick(X, 0.0) is old and switcher.settings.nmpc_solver == 'rti'
    assert "nmpc_solver='rti_c'" in switcher.build_error
    assert 'the C compiler failed (exit status 1)' in switcher.build_error
    assert old.compute(X).success
    switcher.close()


@pytest.mark.parametrize('field, value', [('lmpc_solver', 'osqp'), ('nmpc_solver', 'sqp')])
def test_a_solver_change_is_a_rebuild(field, value):
    switcher = StrategySwitcher('lmpc' if field == 'lmpc_solver' else 'nmpc',
                                StrategySettings())
    old = switcher.active
    switcher.request_settings(StrategySettings().with_changes({field: value}))
    assert switcher.wait_idle(60.0) and not switcher.build_error
    new = switcher.at_tick(X, 0.0)
    assert new is not old and new.solver_name == value and switcher.rebuilds == 1
    switcher.close()


def test_fallback_is_the_lqr_of_the_active_set_up():
    switcher = StrategySwitcher('nmpc', StrategySettings())
    assert switcher.fallback().name == 'lqr'
    switcher.close()


@settings(max_examples=25, deadline=None)
@given(st.lists(st.sampled_from(STRATEGIES), min_size=1, max_size=12),
       st.floats(-0.05, 0.05), st.floats(-12.0, 12.0))
def test_property_the_active_strategy_is_the_last_requested(paper_generation, names, tilt,
                                                            last_v):
    switcher = StrategySwitcher('lqr', StrategySettings(), build=lambda s: paper_generation)
    x = np.array([tilt, 0.0, 0.0, 0.0])
    for name in names:
        switcher.request_strategy(name)
        active = switcher.at_tick(x, last_v)
        assert active.name == name
        assert abs(active.compute(x).voltage) <= 12.0
    changes = sum(1 for a, b in zip(['lqr', *names], names) if a != b)
    assert switcher.switches == changes

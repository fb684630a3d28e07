"""Which strategy the controller runs: bumpless switching and off-path rebuilds (no ROS).

The controller holds a *generation*: one built instance of every strategy (LQR, LMPC, NMPC)
for one set of :class:`StrategySettings`. Switching ``strategy`` picks another instance of
the same generation at the next tick; the incoming strategy is ``reset`` from the measured
state and the last command, so it starts from where the loop is (bumpless; the MPCs seed
their warm start from it). Changing a setting that needs a new set-up (weights, horizon,
preset, voltage limit, LMPC or NMPC solver) builds a new generation on a worker thread; the
tick that finds it finished swaps it in, so a control tick never waits for a build. A
build that fails (e.g. the compiled NMPC without a C compiler) leaves the generation in use
as it was and says why in :attr:`StrategySwitcher.build_error`.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

from rwbike_msgs_py.timing import CONTROL_PERIOD_S
from rwbike_plant.model import linear_model

from .strategies import (
    DEFAULT_LMPC_SOLVER,
    DEFAULT_NMPC_SOLVER,
    SOLVERS,
    STRATEGIES,
    Strategy,
    StrategyConfig,
    make_strategy,
    solver_problem,
)
from .strategies.base import PAPER_HORIZON, PAPER_Q_DIAG, PAPER_R, PAPER_VOLTAGE_LIMIT_V
from .strategies.lqr import design_lqr

#: Largest allowed voltage limit (V): twice the paper's 12 V motor supply.
MAX_VOLTAGE_LIMIT_V = 24.0


def check_strategy(name: str) -> str:
    """Return ``name`` if it is one of :data:`STRATEGIES`; ValueError otherwise."""
    if name not in STRATEGIES:
        raise ValueError(f'unknown strategy {name!r}; allowed: {list(STRATEGIES)}')
    return name


@dataclass(frozen=True)
class StrategySettings:
    """Everything a strategy set-up depends on (a change means a rebuild).

    Attributes
    ----------
    preset : str
        Design model preset ('paper' or 'table1').
    q_diag : tuple of 4 floats
        Diagonal of Q (≥ 0).
    r : float
        R (> 0).
    horizon : int
        MPC prediction horizon N (:func:`~rwbike_control.strategies.base.check_horizon`).
    control_period_s : float
        Control period δ (s), > 0 (the strategies' ``dt_s``).
    voltage_limit_v : float
        Input bound (V), in (0, :data:`MAX_VOLTAGE_LIMIT_V`].
    lmpc_solver : str
        One of :data:`rwbike_control.strategies.LMPC_SOLVERS`.
    nmpc_solver : str
        One of :data:`rwbike_control.strategies.NMPC_SOLVERS`.
    """

    preset: str = 'paper'
    q_diag: tuple = PAPER_Q_DIAG
    r: float = PAPER_R
    horizon: int = PAPER_HORIZON
    control_period_s: float = CONTROL_PERIOD_S
    voltage_limit_v: float = PAPER_VOLTAGE_LIMIT_V
    lmpc_solver: str = DEFAULT_LMPC_SOLVER
    nmpc_solver: str = DEFAULT_NMPC_SOLVER

    def config(self) -> StrategyConfig:
        """The :class:`StrategyConfig` of these settings (validates them).

        Raises
        ------
        ValueError
            Naming the first setting that is not allowed.
        """
        for strategy, names in SOLVERS.items():
            solver = getattr(self, f'{strategy}_solver')
            if solver not in names:
                raise ValueError(f'unknown {strategy}_solver {solver!r}; allowed: {list(names)}')
        limit = self.voltage_limit_v
        if not (isinstance(limit, (int, float)) and math.isfinite(limit)
                and 0 < limit <= MAX_VOLTAGE_LIMIT_V):
            raise ValueError(f'voltage_limit_v must be in (0, {MAX_VOLTAGE_LIMIT_V:g}] V, '
                             f'got {limit!r}')
        return StrategyConfig(preset=self.preset, q_diag=tuple(self.q_diag), r=self.r,
                              horizon=self.horizon, dt_s=self.control_period_s,
                              voltage_limit_v=limit)

    def options(self, name: str) -> dict:
        """Strategy-specific options of :func:`make_strategy` for strategy ``name``."""
        return {'solver': getattr(self, f'{name}_solver')} if name in SOLVERS else {}

    def validate(self) -> StrategySettings:
        """Check that a strategy can be designed with these settings; return them.

        Cheap and free of side effects (an on-set parameter callback may call it): builds
        the config and the LQR gain, whose Riccati equation every strategy solves, and
        asks whether the chosen solvers can be set up here as far as that is cheaply known
        (a compiled solver needs a C compiler; whether its build succeeds shows only when
        it is built, :attr:`StrategySwitcher.build_error`).

        Raises
        ------
        ValueError
            A setting out of its range, an unknown preset or solver, a solver that cannot
            be set up on this machine, or weights for which the Riccati equation has no
            stabilising solution.
        """
        config = self.config()
        for strategy in SOLVERS:
            solver = getattr(self, f'{strategy}_solver')
            problem = solver_problem(solver)
            if problem:
                raise ValueError(f'{strategy}_solver {solver!r} is not available: {problem}')
        A, B = linear_model(config.params)
        design_lqr(A, B, config.Q, config.R, config.dt_s)   # a check: no strategy is kept
        return self

    def with_changes(self, changes: Mapping[str, object]) -> StrategySettings:
        """A copy with the fields in ``changes`` replaced (other keys are ignored)."""
        fields = {k: v for k, v in changes.items() if k in _FIELDS}
        if 'q_diag' in fields:
            fields['q_diag'] = tuple(float(v) for v in fields['q_diag'])
        return replace(self, **fields)


_FIELDS = tuple(StrategySettings.__dataclass_fields__)
#: The settings whose change needs a rebuild (all of them).
SETTING_NAMES = _FIELDS


def build_generation(settings: StrategySettings) -> dict[str, Strategy]:
    """One instance of every strategy for ``settings`` (this is the slow part: MPC set-up).

    Raises
    ------
    ValueError
        If a strategy cannot be built with these settings.
    """
    config = settings.config()
    return {name: make_strategy(name, config, **settings.options(name)) for name in STRATEGIES}


class StrategySwitcher:
    """The active strategy; switches at ticks; rebuilds on a worker thread.

    Parameters
    ----------
    name : str
        The strategy to start with (one of :data:`STRATEGIES`).
    settings : StrategySettings
        The settings to start with; their generation is built here, before the first tick.
    build : callable, optional
        ``build(settings) -> {name: Strategy}``; :func:`build_generation` by default.

    Notes
    -----
    :meth:`request_strategy`, :meth:`request_settings` and :meth:`at_tick` are called from
    the control thread; only the build runs on the worker thread, and it never touches the
    instances in use.
    """

    def __init__(self, name: str, settings: StrategySettings,
                 build: Callable[[StrategySettings], Mapping[str, Strategy]] = build_generation):
        self._build = build
        self.settings = settings
        self._generation = dict(build(settings))
        self._wanted = check_strategy(name)
        self.active: Strategy = self._generation[name]
        self._active_is_new = True  # reset before its first compute
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._requested: StrategySettings | None = None  # waiting for the worker
        self._building: StrategySettings | None = None   # on the worker now
        self._built: tuple[StrategySettings, dict] | None = None  # done, not swapped in yet
        self._worker: threading.Thread | None = None
        self._closed = False
        #: Completed swaps of strategy (name changes) and of generations (rebuilds).
        self.switches = 0
        self.rebuilds = 0
        #: The last build failure (``settings: message``), '' if none.
        self.build_error = ''
        self.last_build_s = 0.0

    # --- requests (control thread, from the post-set parameter callback) ----------------
    @property
    def wanted(self) -> str:
        """The strategy requested last (active from the next tick, if built)."""
        return self._wanted

    def request_strategy(self, name: str) -> None:
        """Run strategy ``name`` from the next tick on."""
        self._wanted = check_strategy(name)

    def request_settings(self, settings: StrategySettings) -> None:
        """Build a new generation for ``settings`` off the control path; swap it in when done.

        A newer request replaces one the worker has not started yet.
        """
        with self._lock:
            if self._closed:
                return
            self._requested = settings
            if self._worker is None:
                self._worker = threading.Thread(target=self._work, name='strategy-build',
                                                daemon=True)
                self._worker.start()
            self._wake.notify()

    @property
    def rebuild_pending(self) -> bool:
        """Whether a requested generation is not swapped in yet."""
        with self._lock:
            return (self._requested is not None or self._building is not None
                    or self._built is not None)

    # --- the tick (control thread) -----------------------------------------------------
    def at_tick(self, state, last_voltage: float) -> Strategy:
        """The strategy to compute this tick; swaps in a finished build or a new name.

        Never waits for a build. The strategy that takes over is ``reset(state,
        last_voltage)`` first (when a state is known).
        """
        with self._lock:
            built, self._built = self._built, None
        if built is not None:
            self.settings, self._generation = built
            self.rebuilds += 1
        incoming = self._generation[self._wanted]
        if incoming is not self.active:
            if incoming.name != self.active.name:
                self.switches += 1
            self.active = incoming
            self._active_is_new = True
        if self._active_is_new and state is not None:
            self.active.reset(state, float(last_voltage))
            self._active_is_new = False
        return self.active

    def fallback(self) -> Strategy:
        """The LQR of the active generation (what to use when the active strategy fails)."""
        return self._generation['lqr']

    # --- the worker ----------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            with self._lock:
                while self._requested is None and not self._closed:
                    self._wake.wait()
                if self._closed:
                    return
                settings, self._requested = self._requested, None
                self._building = settings
            start = time.perf_counter()
            try:
                generation = dict(self._build(settings))
                error = ''
            except ValueError as exc:
                generation, error = None, f'{settings}: {exc}'
            with self._lock:
                self._building = None
                self.last_build_s = time.perf_counter() - start
                self.build_error = error
                # A newer request supersedes this result.
                if generation is not None and self._requested is None:
                    self._built = (settings, generation)

    def wait_idle(self, timeout_s: float = 10.0) -> bool:
        """Wait (tests, shutdown) until no build is queued or running; ``True`` if idle."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with self._lock:
                if self._requested is None and self._building is None:
                    return True
            time.sleep(0.005)
        return False

    def close(self) -> None:
        """Stop the worker (a build in progress is abandoned; the thread is a daemon)."""
        with self._lock:
            self._closed = True
            self._requested = None
            self._wake.notify_all()

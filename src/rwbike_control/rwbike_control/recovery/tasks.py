"""Recoverability work as plain descriptions, and the functions a worker runs on them.

A study (``rwbike recoverable``, ``rwbike sweep``) sends its work to worker processes,
local or on a Dask cluster, as frozen dataclasses of numbers and names: a :class:`LimitTask`
(one bisection) or a :class:`CaseTask` (one closed-loop run). They pickle by value and
carry everything that decides the result, so a task gives the same answer on any worker.
The solvers (CasADi, OSQP) do not travel: each worker builds them on first use and keeps
them (:func:`cached_strategy`, :func:`cached_ocp`; one cache per thread, since a solver
object must not be used by two threads at once).
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from rwbike_msgs_py.timing import CONTROL_PERIOD_S
from rwbike_plant.model import BikeParameters, preset

from ..strategies import STRATEGIES, Strategy, StrategyConfig, make_strategy
from .bisection import DEFAULT_RESOLUTION_DEG, bisect
from .closed import DEFAULT_DURATION_S, run_case
from .physical import (
    DEFAULT_HORIZON_S,
    DEFAULT_SUBSTEPS,
    MAX_ITER,
    RestOcp,
    static_tilt_bound_deg,
)

#: Kinds of :class:`LimitTask`.
KINDS = ('physical', 'strategy')


@dataclass(frozen=True)
class ModelSpec:
    """A model: a preset and changed parameters.

    Attributes
    ----------
    preset : str
        ``'paper'`` or ``'table1'``.
    overrides : tuple of (str, float)
        Parameters of :class:`rwbike_plant.model.BikeParameters` that differ from the
        preset's, sorted by name.
    """

    preset: str = 'paper'
    overrides: tuple = ()

    @classmethod
    def of(cls, preset_name: str = 'paper', **overrides: float) -> ModelSpec:
        """A spec from keyword overrides (validated now: unknown names are refused)."""
        spec = cls(preset_name, tuple(sorted((k, float(v)) for k, v in overrides.items())))
        spec.params()
        return spec

    def params(self) -> BikeParameters:
        """The model's parameters."""
        base = preset(self.preset)
        return base.replace(**dict(self.overrides)) if self.overrides else base

    def scaled(self, **factors: float) -> ModelSpec:
        """This model with some parameters multiplied by ``factors`` (model errors).

        ``pivot_inertia_kgm2`` scales ``a`` (the ``paper`` preset sets it; for ``table1``
        it is the value computed from the masses).
        """
        base = self.params()
        names = {f.name for f in dataclasses.fields(BikeParameters)}
        values = dict(self.overrides)
        for name, factor in factors.items():
            if name not in names:
                raise ValueError(f'unknown model parameter {name!r}; allowed: {sorted(names)}')
            value = base.a if name == 'pivot_inertia_kgm2' else getattr(base, name)
            values[name] = float(value) * float(factor)
        return ModelSpec.of(self.preset, **values)


@dataclass(frozen=True)
class LimitTask:
    """One bisection of the tilt along a line of initial states.

    The initial state is ``base`` with the tilt replaced by the bisected value (°); the
    bracket is ``[lo_deg, hi_deg]`` (default: from 0 to the static bound of the plant).

    Attributes
    ----------
    kind : {'physical', 'strategy'}
        The rest problem (any admissible voltage) or a strategy's closed loop.
    plant : ModelSpec
    controller : ModelSpec or None
        The strategy's design model (default: the plant's).
    strategy : str or None
    sensing : {'ideal', 'imu'}
    voltage_limit_v : float
    delay_ticks : int
    horizon_s : float
        The rest problem's horizon (physical).
    substeps, max_iter : int
        The rest problem's RK4 steps per control period and IPOPT iteration limit.
    duration_s : float
        The closed-loop run's length (strategy).
    resolution_deg : float
    base : tuple of 4 floats
        ``(ignored, tilt_rate, wheel_angle, wheel_speed)`` of the initial states.
    lo_deg, hi_deg : float or None
    direction : {1, -1}
        The sign of the tilt: the bisected magnitude is tilted this way (with IMU sensing
        the two directions differ: the gyro's bias is not symmetric).
    noise_seed : int
    label : str
        What the result is for (the caller's key).
    """

    kind: str
    plant: ModelSpec = ModelSpec()
    controller: ModelSpec | None = None
    strategy: str | None = None
    sensing: str = 'ideal'
    voltage_limit_v: float = 12.0
    delay_ticks: int = 0
    horizon_s: float = DEFAULT_HORIZON_S
    substeps: int = DEFAULT_SUBSTEPS
    max_iter: int = MAX_ITER
    duration_s: float = DEFAULT_DURATION_S
    resolution_deg: float = DEFAULT_RESOLUTION_DEG
    base: tuple = (0.0, 0.0, 0.0, 0.0)
    lo_deg: float | None = None
    hi_deg: float | None = None
    direction: int = 1
    noise_seed: int = 0
    label: str = ''

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f'unknown task kind {self.kind!r}; allowed: {list(KINDS)}')
        if self.direction not in (1, -1):
            raise ValueError(f'direction must be 1 or -1, got {self.direction!r}')
        if self.kind == 'strategy' and self.strategy not in STRATEGIES:
            raise ValueError(f'unknown strategy {self.strategy!r}; allowed: {list(STRATEGIES)}')


@dataclass(frozen=True)
class CaseTask:
    """One closed-loop run (a case of a sweep).

    Attributes
    ----------
    strategy : str
    sensing : {'ideal', 'imu'}
    x0 : tuple of 4 floats
        Initial state (rad, rad/s).
    plant : ModelSpec
        The plant (with its model errors).
    controller : ModelSpec
        The strategy's design model.
    duration_s, voltage_limit_v : float
    delay_ticks : int
    noise_seed : int
        IMU noise seed.
    """

    strategy: str
    sensing: str
    x0: tuple
    plant: ModelSpec = ModelSpec()
    controller: ModelSpec = ModelSpec()
    duration_s: float = DEFAULT_DURATION_S
    voltage_limit_v: float = 12.0
    delay_ticks: int = 0
    noise_seed: int = 0


# --- the worker's solvers ------------------------------------------------------------------

_local = threading.local()


def _cache() -> dict:
    if not hasattr(_local, 'solvers'):
        _local.solvers = {}
    return _local.solvers


def cached_strategy(name: str, controller: ModelSpec, voltage_limit_v: float) -> Strategy:
    """The strategy ``name`` designed on ``controller``, built once per thread."""
    key = ('strategy', name, controller, float(voltage_limit_v))
    cache = _cache()
    if key not in cache:
        config = StrategyConfig(preset=controller.preset, params=controller.params(),
                                dt_s=CONTROL_PERIOD_S, voltage_limit_v=voltage_limit_v)
        cache[key] = make_strategy(name, config)
    return cache[key]


def cached_ocp(plant: ModelSpec, voltage_limit_v: float, horizon_s: float,
               substeps: int = DEFAULT_SUBSTEPS, max_iter: int = MAX_ITER) -> RestOcp:
    """The rest problem of ``plant``, built once per thread."""
    key = ('ocp', plant, float(voltage_limit_v), float(horizon_s), int(substeps),
           int(max_iter))
    cache = _cache()
    if key not in cache:
        cache[key] = RestOcp(plant.params(), voltage_limit_v, horizon_s, CONTROL_PERIOD_S,
                             substeps, max_iter)
    return cache[key]


def solvers_built() -> int:
    """How many solvers this thread has built (the worker's cache size)."""
    return len(_cache())


# --- running the tasks ---------------------------------------------------------------------

def _state(task: LimitTask, tilt_deg: float) -> np.ndarray:
    base = task.base
    return np.array([math.radians(task.direction * tilt_deg), base[1], base[2], base[3]],
                    dtype=float)


def run_limit_task(task: LimitTask) -> dict:
    """Bisect ``task``; the bracket and what it took.

    Returns
    -------
    dict
        ``label``, ``lo_deg``, ``hi_deg``, ``tests``, ``lo_tested``, ``hi_tested``,
        ``wall_s`` (the bisection's wall time; not a result).
    """
    plant = task.plant.params()
    lo = 0.0 if task.lo_deg is None else float(task.lo_deg)
    hi = (static_tilt_bound_deg(plant, task.voltage_limit_v) if task.hi_deg is None
          else float(task.hi_deg))
    start = time.perf_counter()
    if task.kind == 'physical':
        ocp = cached_ocp(task.plant, task.voltage_limit_v, task.horizon_s, task.substeps,
                         task.max_iter)

        def predicate(tilt_deg: float) -> bool:
            return ocp.recoverable(_state(task, tilt_deg))
    else:
        strategy = cached_strategy(task.strategy, task.controller or task.plant,
                                   task.voltage_limit_v)

        def predicate(tilt_deg: float) -> bool:
            return run_case(strategy, _state(task, tilt_deg), plant, task.sensing,
                            task.duration_s, task.voltage_limit_v, task.delay_ticks,
                            task.noise_seed).recovered
    check_ends = task.lo_deg is not None
    bracket = bisect(predicate, lo, hi, task.resolution_deg, check_ends=check_ends)
    return {'label': task.label, 'lo_deg': bracket.lo, 'hi_deg': bracket.hi,
            'tests': bracket.tests, 'lo_tested': bracket.lo_tested,
            'hi_tested': bracket.hi_tested, 'wall_s': time.perf_counter() - start}


def run_case_task(case: CaseTask) -> dict:
    """Run one case; its outcome and figures (plain numbers, the same on any worker)."""
    strategy = cached_strategy(case.strategy, case.controller, case.voltage_limit_v)
    run = run_case(strategy, np.asarray(case.x0, dtype=float), case.plant.params(),
                   case.sensing, case.duration_s, case.voltage_limit_v, case.delay_ticks,
                   case.noise_seed)
    return {'outcome': run.outcome, 'max_abs_tilt_deg': run.max_abs_tilt_deg,
            'final_tilt_deg': run.final_tilt_deg,
            'final_wheel_speed_rad_s': run.final_wheel_speed_rad_s,
            'max_abs_voltage_v': run.max_abs_voltage_v, 'solver_failures': run.failures}


"""The paper's published numbers, and this project's values computed beside them.

Kanjanawanishkul (2015) prints eq. (12), the open-loop eigenvalues, the LQR gain K of
Section 4.1 and, in Tables 2 and 3, three criteria (MAE, absolute maximum overshoot,
settling time) for LQR, LMPC and NMPC from initial tilts of 1° and 3°. They are kept here
as data, in one place; :func:`reproduce` runs the same scenarios offline (nonlinear plant,
100 Hz zero-order-hold control, ±12 V) and lists each value beside the paper's.

No ROS dependency: the ``rwbike paper``/``demo`` commands and the reports use it.

docs/reproduction.md discusses every difference.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass

from rwbike_control import closed_loop
from rwbike_control.strategies import STRATEGIES, StrategyConfig, make_strategy
from rwbike_msgs_py.timing import CONTROL_PERIOD_S
from rwbike_plant.model import preset as model_preset

# ---------------------------------------------------------------------------------------
# The paper's numbers (as printed).

#: Eq. (12): A and B of the linear model with the paper's numbers, to 4 decimals.
PAPER_EQ12_A = (
    (0.0, 1.0, 0.0, 0.0),
    (22.4350, 0.0, 0.0, 0.1670),
    (0.0, 0.0, 0.0, 1.0),
    (-22.4350, 0.0, 0.0, -9.0445),
)
PAPER_EQ12_B = (0.0, -0.2918, 0.0, 15.7983)
#: Section 2.2: the open-loop eigenvalues as printed (λ4 = -9.1065; to 4 decimals the
#: eq. (12) matrix gives -9.1065 too, -9.10647 before rounding).
PAPER_OPEN_LOOP_EIGENVALUES = (0.0, 4.7077, -4.6458, -9.1065)
#: Section 4.1: the LQR gain for Q = diag(1000, 0, 0.001, 0), R = 10.
PAPER_LQR_GAIN = (-435.5414, -92.4958, -0.0095, -1.1245)

#: The criteria of Tables 2 and 3, named as :class:`rwbike_control.criteria.Criteria`.
CRITERIA = ('mae_rad', 'max_overshoot_rad', 'settling_time_s')
#: How the tables name them.
CRITERION_LABELS = {
    'mae_rad': 'MAE (rad)',
    'max_overshoot_rad': 'Absolute maximum overshoot (rad)',
    'settling_time_s': 'Settling time (s)',
}

#: Tables 2 (1°) and 3 (3°): initial tilt (deg) -> strategy -> criterion -> value.
PAPER_TABLES: dict[float, dict[str, dict[str, float]]] = {
    1.0: {
        'lqr': {'mae_rad': 0.0017, 'max_overshoot_rad': 0.0043, 'settling_time_s': 1.42},
        'lmpc': {'mae_rad': 0.0017, 'max_overshoot_rad': 0.0043, 'settling_time_s': 1.42},
        'nmpc': {'mae_rad': 0.0018, 'max_overshoot_rad': 0.0043, 'settling_time_s': 1.45},
    },
    3.0: {
        'lqr': {'mae_rad': 0.0133, 'max_overshoot_rad': 0.0205, 'settling_time_s': 2.16},
        'lmpc': {'mae_rad': 0.0133, 'max_overshoot_rad': 0.0205, 'settling_time_s': 2.16},
        'nmpc': {'mae_rad': 0.0132, 'max_overshoot_rad': 0.0202, 'settling_time_s': 2.20},
    },
}
#: Which table entries this project must reproduce within :data:`TOLERANCE_PCT`: at 1° all
#: three criteria; at 3° (the input saturates, at the edge of what the bike can recover
#: from) the maximum overshoot.
REQUIRED: dict[float, tuple[str, ...]] = {
    1.0: CRITERIA,
    3.0: ('max_overshoot_rad',),
}
#: Largest accepted relative difference from the paper (%).
TOLERANCE_PCT = 10.0

#: The paper's simulation as this project runs it (Section 4): duration of the figures (s),
#: RK4 step of the nonlinear plant (s), voltage limit (V); the control period δ is the
#: loop's, :data:`rwbike_msgs_py.timing.CONTROL_PERIOD_S`.
DURATION_S = 3.0
PHYSICS_STEP_S = 0.001
VOLTAGE_LIMIT_V = 12.0
#: Window of the MAE (s): the paper gives none; its figures span 3 s.
MAE_WINDOW_S = 3.0


def difference_pct(value: float, paper_value: float) -> float:
    """Relative difference of ``value`` from ``paper_value`` in %, signed.

    ``100 (value - paper_value) / |paper_value|``; ``inf``/``nan`` propagate (a run that does
    not settle has an infinite settling time).

    Raises
    ------
    ValueError
        If ``paper_value`` is zero (no relative difference exists).
    """
    if paper_value == 0:
        raise ValueError('paper_value must be non-zero for a relative difference')
    return 100.0 * (float(value) - paper_value) / abs(paper_value)


@dataclass(frozen=True)
class Row:
    """One table entry: this project's value beside the paper's.

    Attributes
    ----------
    strategy : str
        'lqr', 'lmpc' or 'nmpc'.
    tilt_deg : float
        Initial tilt (deg): 1 (Table 2) or 3 (Table 3).
    criterion : str
        One of :data:`CRITERIA`.
    value : float
        This project's value (rad or s; ``inf`` when the run did not settle).
    paper_value : float
        The paper's value.
    difference_pct : float
        ``100 (value - paper_value) / |paper_value|``.
    exceeds_tolerance : bool
        ``|difference_pct| > TOLERANCE_PCT`` (or not finite).
    required : bool
        Whether this entry must be within the tolerance (:data:`REQUIRED`).
    """

    strategy: str
    tilt_deg: float
    criterion: str
    value: float
    paper_value: float
    difference_pct: float
    exceeds_tolerance: bool
    required: bool

    @property
    def ok(self) -> bool:
        """False only for a required entry outside the tolerance."""
        return not (self.required and self.exceeds_tolerance)


@dataclass(frozen=True)
class Run:
    """One simulated scenario behind the rows.

    Attributes
    ----------
    strategy : str
    tilt_deg : float
    criteria : dict
        ``mae_rad``, ``max_overshoot_rad``, ``settling_time_s``.
    max_abs_voltage_v : float
        Largest |V| applied (V).
    max_abs_tilt_rad : float
        Largest |tilt| of the run (rad); beyond π/2 the bike fell.
    """

    strategy: str
    tilt_deg: float
    criteria: dict
    max_abs_voltage_v: float
    max_abs_tilt_rad: float


@dataclass(frozen=True)
class Reproduction:
    """The reproduction of Tables 2 and 3: the rows, the runs and the settings used."""

    rows: tuple[Row, ...]
    runs: tuple[Run, ...]
    settings: dict

    @property
    def required_ok(self) -> bool:
        """True when every required entry is within the tolerance."""
        return all(row.ok for row in self.rows)

    def as_dict(self) -> dict:
        """Plain data for JSON output."""
        return {
            'settings': dict(self.settings),
            'tolerance_pct': TOLERANCE_PCT,
            'required_ok': self.required_ok,
            'rows': [{**asdict(r), 'ok': r.ok} for r in self.rows],
            'runs': [asdict(r) for r in self.runs],
        }


def compare(strategy: str, tilt_deg: float, criteria: dict) -> list[Row]:
    """The rows of one scenario: each criterion beside the paper's value.

    Parameters
    ----------
    strategy : str
        A key of the paper's tables ('lqr', 'lmpc', 'nmpc').
    tilt_deg : float
        1.0 or 3.0 (the paper's scenarios).
    criteria : dict
        This project's values, keyed by :data:`CRITERIA`.

    Raises
    ------
    ValueError
        If the paper has no value for this strategy and tilt.
    """
    try:
        paper = PAPER_TABLES[float(tilt_deg)][strategy]
    except KeyError:
        raise ValueError(f'the paper has no table for strategy {strategy!r} at {tilt_deg!r}°; '
                         f'it has {list(STRATEGIES)} at {sorted(PAPER_TABLES)}°') from None
    rows = []
    for name in CRITERIA:
        value = float(criteria[name])
        diff = difference_pct(value, paper[name])
        rows.append(Row(
            strategy=strategy, tilt_deg=float(tilt_deg), criterion=name, value=value,
            paper_value=paper[name], difference_pct=diff,
            exceeds_tolerance=not (math.isfinite(diff) and abs(diff) <= TOLERANCE_PCT),
            required=name in REQUIRED[float(tilt_deg)]))
    return rows


def reproduce(strategies: Sequence[str] = STRATEGIES,
              tilts_deg: Iterable[float] = tuple(PAPER_TABLES),
              preset: str = 'paper', horizon: int | None = None,
              strategy_options: dict[str, dict] | None = None,
              plant_preset: str | None = None,
              mae_window_s: float = MAE_WINDOW_S) -> Reproduction:
    """Run the paper's scenarios and put each criterion beside the paper's value.

    Each run starts from ``[tilt, 0, 0, 0]`` and lasts :data:`DURATION_S` on the nonlinear
    plant (RK4, :data:`PHYSICS_STEP_S`), with the command held over each control period
    :data:`CONTROL_PERIOD_S` and limited to ±:data:`VOLTAGE_LIMIT_V`; the strategies use the
    paper's weights (Q = diag(1000, 0, 0.001, 0), R = 10, N = 5).

    Parameters
    ----------
    strategies : sequence of str
        Which strategies (default all three).
    tilts_deg : iterable of float
        Initial tilts (deg), among the paper's 1 and 3.
    preset : str
        Model preset of the design (default ``'paper'``), and of the plant unless
        ``plant_preset`` is given.
    horizon : int or None
        MPC horizon N; ``None`` is the paper's 5.
    strategy_options : dict, optional
        Per-strategy keyword options for :func:`make_strategy`, e.g.
        ``{'nmpc': {'solver': 'ipopt'}}``.
    plant_preset : str or None
        Model preset of the simulated plant; ``None``: the same as ``preset``.
    mae_window_s : float
        Window of the MAE (s), from the start of the run; the paper does not state it
        (default :data:`MAE_WINDOW_S`, the span of its figures).

    Returns
    -------
    Reproduction

    Raises
    ------
    ValueError
        Unknown strategy or preset, a tilt the paper has no table for, a bad horizon.
    """
    strategies = tuple(strategies)
    for name in strategies:
        if name not in STRATEGIES:
            raise ValueError(f'unknown strategy {name!r}; allowed: {list(STRATEGIES)}')
    tilts = tuple(float(t) for t in tilts_deg)
    for tilt in tilts:
        if tilt not in PAPER_TABLES:
            raise ValueError(f'the paper has tables for initial tilts {sorted(PAPER_TABLES)}°, '
                             f'not {tilt}°')
    config_kwargs = {'preset': preset, 'dt_s': CONTROL_PERIOD_S,
                     'voltage_limit_v': VOLTAGE_LIMIT_V}
    if horizon is not None:
        config_kwargs['horizon'] = horizon
    config = StrategyConfig(**config_kwargs)
    plant_name = preset if plant_preset is None else plant_preset
    plant = model_preset(plant_name)
    options = strategy_options or {}
    rows: list[Row] = []
    runs: list[Run] = []
    for tilt in tilts:
        for name in strategies:
            strategy = make_strategy(name, config, **options.get(name, {}))
            trajectory = closed_loop.simulate(
                strategy, closed_loop.initial_state(tilt), duration_s=DURATION_S,
                params=plant, control_period_s=CONTROL_PERIOD_S,
                physics_step_s=PHYSICS_STEP_S, voltage_limit_v=VOLTAGE_LIMIT_V)
            criteria = trajectory.criteria(window_s=mae_window_s).as_dict()
            runs.append(Run(strategy=name, tilt_deg=tilt, criteria=criteria,
                            max_abs_voltage_v=float(trajectory.max_abs_voltage()),
                            max_abs_tilt_rad=float(abs(trajectory.tilt).max())))
            rows.extend(compare(name, tilt, criteria))
    settings = {
        'preset': preset, 'plant_preset': plant_name, 'duration_s': DURATION_S,
        'mae_window_s': float(mae_window_s), 'control_period_s': CONTROL_PERIOD_S,
        'physics_step_s': PHYSICS_STEP_S, 'voltage_limit_v': VOLTAGE_LIMIT_V,
        'q_diag': list(config.q_diag), 'r': config.r, 'horizon': config.horizon,
        'strategy_options': {k: dict(v) for k, v in options.items()},
    }
    return Reproduction(rows=tuple(rows), runs=tuple(runs), settings=settings)

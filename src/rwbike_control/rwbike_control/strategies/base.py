"""The interface every control strategy implements (no ROS dependency).

A strategy maps the measured state to a motor voltage and says what its solve reported.
All three (LQR, LMPC, NMPC) share :class:`StrategyConfig`, built from the paper's values.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field

import numpy as np

from rwbike_msgs_py.timing import CONTROL_PERIOD_S
from rwbike_plant.model import BikeParameters, check_positive, check_state, preset

#: The paper's weights, horizon and voltage limit (Section 4.1/4.2); its sampling time δ is
#: the loop's control period, :data:`rwbike_msgs_py.timing.CONTROL_PERIOD_S`.
PAPER_Q_DIAG = (1000.0, 0.0, 0.001, 0.0)
PAPER_R = 10.0
PAPER_HORIZON = 5
PAPER_VOLTAGE_LIMIT_V = 12.0
#: Allowed prediction horizons N (inclusive): every layer (node parameter, CLI, settings)
#: leaves the check to :func:`check_horizon`.
HORIZON_RANGE = (1, 50)
#: The rule of :func:`check_horizon` in words (for messages that name the text given).
HORIZON_RULE = f'an integer in [{HORIZON_RANGE[0]}, {HORIZON_RANGE[1]}]'


def check_horizon(value) -> int:
    """Return ``value`` as an int if it is a prediction horizon in :data:`HORIZON_RANGE`.

    Raises
    ------
    ValueError
        If it is not an integer (a bool is not one) or is out of the range.
    """
    lo, hi = HORIZON_RANGE
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) \
            or not lo <= value <= hi:
        raise ValueError(f'horizon must be {HORIZON_RULE}, got {value!r}')
    return int(value)


@dataclass(frozen=True)
class StrategyConfig:
    """Settings shared by every strategy.

    Attributes
    ----------
    preset : str
        Model preset used for design ('paper' or 'table1').
    q_diag : tuple of 4 floats
        Diagonal of the state weight Q (≥ 0).
    r : float
        Input weight R (> 0).
    horizon : int
        Prediction horizon N (MPC only), in :data:`HORIZON_RANGE`.
    dt_s : float
        Sampling time δ (s), > 0.
    voltage_limit_v : float
        Symmetric input bound: |V| ≤ voltage_limit_v, > 0.
    params : BikeParameters or None
        Model parameters; ``None`` means those of ``preset``.
    """

    preset: str = 'paper'
    q_diag: tuple = PAPER_Q_DIAG
    r: float = PAPER_R
    horizon: int = PAPER_HORIZON
    dt_s: float = CONTROL_PERIOD_S
    voltage_limit_v: float = PAPER_VOLTAGE_LIMIT_V
    params: BikeParameters | None = field(default=None, compare=False)

    def __post_init__(self):
        if self.params is None:
            object.__setattr__(self, 'params', preset(self.preset))
        q = tuple(float(v) for v in self.q_diag)
        if len(q) != 4 or not all(math.isfinite(v) and v >= 0 for v in q):
            raise ValueError(f'q_diag must be 4 finite numbers >= 0, got {self.q_diag!r}')
        object.__setattr__(self, 'q_diag', q)
        object.__setattr__(self, 'r', check_positive(self.r, 'r'))
        object.__setattr__(self, 'horizon', check_horizon(self.horizon))
        object.__setattr__(self, 'dt_s', check_positive(self.dt_s, 'dt_s'))
        object.__setattr__(self, 'voltage_limit_v',
                           check_positive(self.voltage_limit_v, 'voltage_limit_v'))

    @property
    def Q(self) -> np.ndarray:
        """The state weight matrix Q = diag(q_diag)."""
        return np.diag(self.q_diag)

    @property
    def R(self) -> np.ndarray:
        """The input weight matrix R (1×1)."""
        return np.array([[self.r]])


@dataclass(frozen=True)
class ControlResult:
    """What one control computation produced.

    Attributes
    ----------
    voltage : float
        The command (V), finite and within ±voltage_limit_v.
    success : bool
        False when the solver reported a failure (the voltage is then the strategy's best
        effort, still finite and within the limit; the supervisor decides what to apply).
    status : str
        The solver's own word for the outcome ('solved', 'Solve_Succeeded', 'saturated', …).
    solve_time_s : float
        Time spent in the computation (s), measured with ``time.perf_counter``.
    iterations : int
        Solver iterations (0 for LQR).
    """

    voltage: float
    success: bool = True
    status: str = 'ok'
    solve_time_s: float = 0.0
    iterations: int = 0


class Strategy(abc.ABC):
    """A control law ``V = κ(x)``, with warm-start state for the MPC strategies."""

    #: Short name used by the ``strategy`` parameter and the CLI ('lqr', 'lmpc', 'nmpc').
    name: str = ''

    def __init__(self, config: StrategyConfig):
        self.config = config

    @abc.abstractmethod
    def compute(self, state) -> ControlResult:
        """Compute the command for the measured ``state`` (shape (4,), finite).

        Raises
        ------
        ValueError
            If the state does not have 4 finite entries.
        """

    def reset(self, state=None, last_voltage: float = 0.0) -> None:
        """Forget the warm start; re-seed it from ``state`` and the last applied voltage.

        Called when this strategy takes over from another (bumpless switching) or when time
        jumps backwards. The default (stateless strategies) does nothing.
        """

    def _checked(self, state) -> np.ndarray:
        return check_state(state)

    def _clip(self, voltage: float) -> float:
        lim = self.config.voltage_limit_v
        return float(min(lim, max(-lim, voltage)))

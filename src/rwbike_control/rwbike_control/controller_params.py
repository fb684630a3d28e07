"""The controller node's parameters: names, defaults, descriptors (``docs/nodes.md``).

Declared through :mod:`rwbike_msgs_py.params` (descriptor, range, read-only flag); the
checks across parameters (a strategy that can be designed, supervisor limits that fit
together) are :func:`rwbike_control.control_loop.check_parameters`, and the loop applies the
changes (:meth:`rwbike_control.control_loop.ControlLoop.apply`).
"""

from __future__ import annotations

from rwbike_msgs_py import contract
from rwbike_msgs_py.params import ParameterRules
from rwbike_plant.model import PRESETS

from .fault_injection import FAULT_INJECTION_MODES
from .sensing import SENSING_MODES
from .strategies import SOLVERS, STRATEGIES, solvers
from .strategies.base import (
    HORIZON_RULE,
    PAPER_HORIZON,
    PAPER_Q_DIAG,
    PAPER_R,
    PAPER_VOLTAGE_LIMIT_V,
)
from .supervisor_config import SupervisorConfig
from .switching import MAX_VOLTAGE_LIMIT_V


def _check_q_diag(value) -> str | None:
    return None if len(value) == 4 else f'needs 4 entries (Q = diag(q_diag)), got {len(value)}'


def declare(p: ParameterRules) -> None:
    """Declare every parameter of the controller node on ``p`` (its ``params.rules``)."""
    p.declare('strategy', 'lqr', 'Control strategy; switchable at run time (bumpless, '
              'applied at the next tick).', choices=STRATEGIES)
    p.declare('sensing', 'imu', 'State source: imu = imu/data (tilt, tilt rate) + '
              'wheel/joint_states (wheel angle, speed); ideal = state/true.',
              choices=SENSING_MODES, read_only=True)
    p.declare(contract.CONTROL_PERIOD_PARAM, contract.CONTROL_PERIOD_S, 'Control period δ '
              '(s) on the node clock: one tick, one command; the strategies are designed for '
              'it. The same parameter as the plant\'s (a lockstep plant refuses to start on '
              'another value).', range=contract.CONTROL_PERIOD_RANGE_S, min_exclusive=True,
              read_only=True)
    p.declare('preset', 'paper', 'Model preset the strategies are designed with.',
              choices=tuple(PRESETS))
    p.declare('q_diag', [float(v) for v in PAPER_Q_DIAG],
              'Diagonal of the state weight Q for [tilt, tilt_rate, wheel_angle, '
              'wheel_speed] (each >= 0).', range=(0.0, None), check=_check_q_diag)
    p.declare('r', PAPER_R, 'Input weight R (> 0, per V²).', range=(0.0, None),
              min_exclusive=True)
    p.declare('horizon', PAPER_HORIZON, f'MPC prediction horizon N (steps of δ): '
              f'{HORIZON_RULE}.')
    p.declare('voltage_limit_v', PAPER_VOLTAGE_LIMIT_V,
              'Motor voltage bound |V| <= voltage_limit_v (V).',
              range=(0.0, MAX_VOLTAGE_LIMIT_V), min_exclusive=True)
    for strategy, names in SOLVERS.items():   # lmpc_solver, nmpc_solver
        p.declare(f'{strategy}_solver', solvers.DEFAULT_SOLVERS[strategy],
                  solvers.SOLVER_HELP[strategy] + ' Switchable at run time (rebuilt off '
                  'the control path).', choices=names)
    p.declare('lockstep_wait_timeout_s', 0.5, 'Lockstep only: longest wall-clock wait (s) '
              'of a tick for its samples; then it is computed with what is there (counted '
              'in stale_ticks; the supervisor judges how old that is, on sim time).',
              range=(0.0, 60.0), min_exclusive=True)
    defaults = SupervisorConfig()
    # The fall limit first: the arm and recoverable limits must be below it.
    p.declare('fall_tilt_limit_deg', defaults.fall_tilt_limit_deg, '|tilt| beyond this '
              '(deg) for longer than fall_time_s is a fall: FALLEN, 0 V until re-armed.',
              range=(0.0, 89.0), min_exclusive=True, read_only=True)
    p.declare('fall_time_s', defaults.fall_time_s, 'How long |tilt| must stay beyond '
              'fall_tilt_limit_deg to count as a fall (s).', range=(0.0, 10.0),
              min_exclusive=True, read_only=True)
    p.declare('auto_arm', defaults.auto_arm, 'Arm by itself once the data is fresh and '
              '|tilt| < arm_tilt_limit_deg; otherwise only the ~/arm service arms.',
              read_only=True)
    p.declare('arm_tilt_limit_deg', defaults.arm_tilt_limit_deg, 'Arming (auto or '
              '~/arm) needs |tilt| below this (deg).', range=(0.0, 89.0),
              min_exclusive=True, read_only=True)
    p.declare('recoverable_tilt_deg', defaults.recoverable_tilt_deg, 'A stale-input fault '
              'clears by itself only while |tilt| <= this (deg): the bike can still be '
              'caught.', range=(0.0, 89.0), min_exclusive=True, read_only=True)
    p.declare('stale_timeout_s', defaults.stale_timeout_s, 'Input older than this (s, on '
              'the node clock: sim time in lockstep) gives 0 V and a stale fault.',
              range=(0.0, 60.0), min_exclusive=True, read_only=True)
    p.declare('solve_budget_fraction', 0.7, 'A solve longer than this fraction of the '
              'control period is a deadline overrun: the LQR command is applied instead '
              '(CPU time in lockstep, wall time in realtime).', range=(0.0, 1.0),
              min_exclusive=True, read_only=True)
    p.declare('fault_injection', 'none', 'TEST AND DIAGNOSTIC TOOL: none; fail = every '
              'solve of the strategy reports failure; slow = every solve takes longer '
              'than the budget. Switchable at run time.', choices=FAULT_INJECTION_MODES)
    p.declare('diagnostics_period_s', 1.0, 'Period (s, wall clock) of /diagnostics.',
              range=(0.0, 3600.0), min_exclusive=True, read_only=True)

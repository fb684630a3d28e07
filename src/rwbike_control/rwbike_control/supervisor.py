"""Safety supervisor around a control strategy: arming, faults, fallback, output guard.

A pure core: no ROS, and no clock reads. Every method takes the node's current time
``now_s`` (seconds on the node's clock: sim time in lockstep, system time in realtime), so
a run is deterministic and every rule can be tested with explicit times. Internally times
are integer nanoseconds, so ``1.05 - 1.00`` is exactly 50 ms.

Rules
-----
- **Arming.** The motor is driven only while ``ARMED``; otherwise the output is 0 V. The
  supervisor starts ``DISARMED`` and arms by itself (``auto_arm``) on the first tick with
  fresh sensing and ``|tilt| < arm_tilt_limit_deg``, or on :meth:`Supervisor.request_arm`
  (the node's ``arm`` service), which refuses with a reason when the bike is not near
  upright or the data is stale. After :meth:`Supervisor.request_disarm` (or a fall) only an
  explicit request arms again.
- **Stale input.** Each required source (``imu`` and ``wheel``, or ``true_state`` for ideal
  sensing) must have delivered an accepted sample within ``stale_timeout_s`` (measured on
  arrival, on the node's clock). Otherwise the tick gives 0 V and ``FAULT`` with
  ``stale:<source>``. The fault clears by itself once the data is fresh again and
  ``|tilt| <= recoverable_tilt_deg`` (a bike beyond it is taken as lost; see the
  attribute for how it compares with the physical limit, docs/recoverability.md).
- **Inputs not ready.** A source whose newest sample is fresh but flagged *not yet valid*
  (``imu/data`` while the filter calibrates) is passed to :meth:`Supervisor.tick` in
  ``not_ready``: the tick gives 0 V with ``not_ready:<source>``, nothing arms (an ``ARMED``
  supervisor goes to ``FAULT``, which clears as a stale fault does).
- **Bad samples.** A sample the node could not decode, or with non-finite or impossible
  values (see :func:`sample_problem`), or with a stamp that repeats or goes back a little,
  is dropped and counted as ``input_rejected:<source>:<reason>``. A jump *back in time*
  (the node's clock, or a stamp more than ``stamp_reset_s`` back: a bag replayed with
  ``--loop``) is not an error: the sample is kept and the tick reports ``reset=True`` so
  the node resets its filter; the supervisor resets the strategies' warm starts itself.
- **Solver failure or deadline overrun.** ``success=False``, an exception from
  ``compute``, a non-finite voltage, or ``solve_time_s > solve_budget_s`` (default 70 % of
  the control period): that tick applies the fallback LQR command. After
  ``latch_after_failures`` (3) failures in a row the fallback is latched; the selected
  strategy keeps being solved as a shadow (its output unused) and takes over again only
  after ``resume_after_good`` (50) good shadow solves in a row. Exceptions from a strategy
  never propagate.
- **Fall.** ``|tilt| > fall_tilt_limit_deg`` for more than ``fall_time_s`` while armed (or
  in a fault) latches ``FALLEN``: 0 V (the motor coasts) until re-armed by request, which
  is refused while the bike is not upright.
- **Output guard.** Whatever happens above, the voltage is finite and within
  ``±voltage_limit_v``.

How to integrate (controller node)
----------------------------------
::

    from rwbike_control.supervisor import (
        REASON_DECODE, SOURCE_TRUE_STATE, BurstLog, Supervisor, SupervisorConfig,
        sources_for_sensing, state_problem)
    from rwbike_msgs_py.contract import DIAG_KEY_FAULT, DIAG_KEY_STRATEGY

    # set-up (parameters -> config)
    self.supervisor = Supervisor(
        SupervisorConfig(required_sources=sources_for_sensing(sensing),
                         control_period_s=dt, voltage_limit_v=voltage_limit),
        make_strategy(name, strategy_config))          # LQR fallback built from its config
    self.rejections = BurstLog(quiet_s=1.0)

    # every sensor callback (here: state/true)
    now_s = self.get_clock().now().nanoseconds * 1e-9
    try:
        x = convert.joint_state_to_state(msg)
        reason, detail = state_problem(x)
    except ValueError as exc:
        reason, detail = REASON_DECODE, str(exc)
    verdict = self.supervisor.input_sample(
        SOURCE_TRUE_STATE, convert.stamp_to_s(msg.header.stamp), now_s,
        ok=not reason, reason=reason)
    if verdict.reset:
        self.filter.reset()                            # (imu sensing) time went back
    if not verdict.accepted:
        if self.rejections.event(verdict.counter, now_s):
            self.get_logger().warn(f'dropped {verdict.counter}: {detail}')
        return
    self.latest_state = x

    # every control tick
    out = self.supervisor.tick(now_s, self.latest_state)   # never raises for bad data
    self.voltage_pub.publish(convert.voltage_msg(out.voltage))

    # `strategy` parameter changed (validated in the on-set callback): the next tick
    # starts the new strategy bumpless from the measured state and the last voltage
    self.supervisor.set_strategy(make_strategy(new_name, strategy_config))

    # std_srvs/Trigger `arm` (and `disarm`)
    response.success, response.message = self.supervisor.request_arm(now_s)

    # /diagnostics (and log the bursts that ended)
    values = {DIAG_KEY_STRATEGY: out.active, DIAG_KEY_FAULT: out.fault_text,
              **out.diagnostic_values()}
    status = convert.diagnostic_status(name, hw_id, out.level, out.message, values)
    for summary in self.rejections.poll(now_s):
        self.get_logger().warn(summary.message)
"""

from __future__ import annotations

import dataclasses
import enum
import math
import types
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from rwbike_control.strategies.base import (
    PAPER_DT_S,
    PAPER_VOLTAGE_LIMIT_V,
    ControlResult,
    Strategy,
)
from rwbike_control.strategies.lqr import LqrStrategy
from rwbike_plant.model import check_positive

# --- input sources and rejection reasons ---------------------------------------------------

SOURCE_IMU = 'imu'                  # imu/data (filtered tilt and rate)
SOURCE_WHEEL = 'wheel'              # wheel/joint_states (encoder)
SOURCE_TRUE_STATE = 'true_state'    # state/true (ideal sensing)
SOURCES = (SOURCE_IMU, SOURCE_WHEEL, SOURCE_TRUE_STATE)

#: Required sources of each ``sensing`` mode of the controller.
SENSING_SOURCES = {'ideal': (SOURCE_TRUE_STATE,), 'imu': (SOURCE_IMU, SOURCE_WHEEL)}

REASON_DECODE = 'decode'                    # the message could not be converted
REASON_NON_FINITE = 'non_finite'            # NaN or Inf in a value
REASON_OUT_OF_RANGE = 'out_of_range'        # a value no sensor of this robot can produce
REASON_STAMP_NOT_FINITE = 'stamp_not_finite'
REASON_STAMP_OUT_OF_RANGE = 'stamp_out_of_range'   # negative, or beyond builtin_interfaces/Time
REASON_STAMP_REPEATED = 'stamp_repeated'    # the same stamp as the last accepted sample
REASON_STAMP_BACKWARDS = 'stamp_backwards'  # older than the last accepted sample
REASON_INVALID = 'invalid'                  # ok=False without a reason

# Plausibility limits: beyond these a value is a glitch, not a measurement.
#: Accelerometer: ±16 g, the largest range of common MEMS IMUs (m/s²).
ACCEL_LIMIT_MPS2 = 16 * 9.80665
#: Gyro and tilt rate: ±2000 °/s, the largest common gyro range (rad/s).
RATE_LIMIT_RAD_S = math.radians(2000.0)
#: Tilt: an angle beyond ±π is not an angle (rad).
TILT_LIMIT_RAD = math.pi
#: Wheel speed: about 20× the motor's no-load speed at 12 V (≈ 21 rad/s) (rad/s).
WHEEL_SPEED_LIMIT_RAD_S = 500.0

# Faults reported in SupervisorOutput.faults (besides 'stale:<source>' and
# 'strategy_failure:<reason>').
FAULT_INVALID_STATE = 'invalid_state'
FAULT_NOT_READY = 'not_ready'       # 'not_ready:<source>': a fresh sample, not yet valid
FAULT_TILT_UNRECOVERABLE = 'tilt_beyond_recoverable'
FAULT_FALLEN = 'fallen'
FAULT_FALLBACK_LATCHED = 'fallback_latched'
FAULT_FALLBACK_FAILED = 'fallback_failed'


def sources_for_sensing(sensing: str) -> tuple[str, ...]:
    """The required input sources of a sensing mode.

    Parameters
    ----------
    sensing : {'ideal', 'imu'}
        ``'ideal'``: the controller reads ``state/true``; ``'imu'``: the filtered IMU and
        the wheel encoder.

    Returns
    -------
    tuple of str

    Raises
    ------
    ValueError
        If ``sensing`` is not a known mode.
    """
    try:
        return SENSING_SOURCES[sensing]
    except (KeyError, TypeError):
        raise ValueError(f'unknown sensing {sensing!r}; allowed: {sorted(SENSING_SOURCES)}'
                         ) from None


def sample_problem(values: Mapping[str, object], limits: Mapping[str, float]
                   ) -> tuple[str, str]:
    """Check named values for finiteness and plausibility.

    Parameters
    ----------
    values : mapping of str to float or array_like
        E.g. ``{'linear_acceleration': accel, 'angular_velocity': gyro}``.
    limits : mapping of str to float
        Largest allowed absolute value per name; a name without a limit is only checked
        for finiteness.

    Returns
    -------
    (reason, detail) : tuple of str
        ``('', '')`` when every value is fine, else :data:`REASON_NON_FINITE` or
        :data:`REASON_OUT_OF_RANGE` and a sentence naming the value and what is allowed.
    """
    for name, value in values.items():
        try:
            arr = np.asarray(value, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            return REASON_NON_FINITE, f'{name} is not a number: {value!r}'
        if not np.all(np.isfinite(arr)):
            return REASON_NON_FINITE, f'{name} is not finite: {arr.tolist()}'
        limit = limits.get(name)
        if limit is not None and arr.size and float(np.max(np.abs(arr))) > limit:
            return REASON_OUT_OF_RANGE, (f'{name} = {arr.tolist()} is beyond ±{limit:g}, '
                                         f'which no sensor of this robot produces')
    return '', ''


def state_problem(state) -> tuple[str, str]:
    """:func:`sample_problem` for a state ``[tilt, tilt_rate, wheel_angle, wheel_speed]``.

    The wheel angle is only checked for finiteness (it accumulates without bound).
    """
    arr = np.asarray(state, dtype=float).reshape(-1)
    if arr.shape != (4,):
        return REASON_DECODE, f'state must have 4 entries, got {arr.size}'
    return sample_problem(
        {'tilt': arr[0], 'tilt_rate': arr[1], 'wheel_angle': arr[2], 'wheel_speed': arr[3]},
        {'tilt': TILT_LIMIT_RAD, 'tilt_rate': RATE_LIMIT_RAD_S,
         'wheel_speed': WHEEL_SPEED_LIMIT_RAD_S})


def imu_raw_problem(accel, gyro) -> tuple[str, str]:
    """:func:`sample_problem` for a raw IMU sample (accelerometer m/s², gyro rad/s)."""
    return sample_problem({'linear_acceleration': accel, 'angular_velocity': gyro},
                          {'linear_acceleration': ACCEL_LIMIT_MPS2,
                           'angular_velocity': RATE_LIMIT_RAD_S})


#: Times are within ``[0, 2**31)`` s: ``builtin_interfaces/Time.sec`` is an int32.
MAX_TIME_S = float(2 ** 31)

# --- configuration --------------------------------------------------------------------------

def _ns(t_s: float) -> int:
    return int(round(t_s * 1e9))


def _count(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f'{name} must be an integer >= 1, got {value!r}')
    return int(value)


@dataclass(frozen=True)
class SupervisorConfig:
    """Limits and timeouts of the supervisor.

    Attributes
    ----------
    required_sources : tuple of str
        Inputs that must be fresh to drive the motor (:data:`SENSING_SOURCES`).
    control_period_s : float
        The control period δ (s), > 0.
    voltage_limit_v : float
        Output bound: ``|V| <= voltage_limit_v`` (V), > 0.
    auto_arm : bool
        Arm by itself at start-up once the data is fresh and the bike is near upright.
    arm_tilt_limit_deg : float
        Arming needs ``|tilt| < arm_tilt_limit_deg`` (°). Default 5°: the paper's cases
        start at up to 3°.
    recoverable_tilt_deg : float
        A fault clears by itself only while ``|tilt| <= recoverable_tilt_deg`` (°);
        default 3.5°. Not the physical limit: from rest that is 3.10° (``rwbike
        recoverable``), but a bike moving back towards upright is recoverable from further
        out (the recoverable states are a strip around the stable manifold, not a tilt
        band), and resuming control of a lost bike costs no more than the 0 V it gets
        otherwise, so the threshold is kept generous (docs/recoverability.md).
    stale_timeout_s : float
        A required source whose last accepted sample arrived longer ago than this is
        stale (s).
    fall_tilt_limit_deg : float
        Tilt beyond which the bike is falling (°).
    fall_time_s : float
        The tilt must stay beyond ``fall_tilt_limit_deg`` longer than this to count as a
        fall (s).
    solve_budget_s : float or None
        A solve reporting a longer ``solve_time_s`` is a deadline overrun (s); ``None``:
        70 % of ``control_period_s``.
    latch_after_failures : int
        Consecutive failures after which the LQR fallback is latched.
    resume_after_good : int
        Consecutive good shadow solves after which the selected strategy takes over again.
    stamp_reset_s : float
        A sample stamped more than this before the previous one of its source is a
        restart of time (a looped replay): kept, and a reset is reported (s). A smaller
        step back is an out-of-order sample and dropped.
    """

    required_sources: tuple = SENSING_SOURCES['ideal']
    control_period_s: float = PAPER_DT_S
    voltage_limit_v: float = PAPER_VOLTAGE_LIMIT_V
    auto_arm: bool = True
    arm_tilt_limit_deg: float = 5.0
    recoverable_tilt_deg: float = 3.5
    stale_timeout_s: float = 0.05
    fall_tilt_limit_deg: float = 25.0
    fall_time_s: float = 0.1
    solve_budget_s: float | None = None
    latch_after_failures: int = 3
    resume_after_good: int = 50
    stamp_reset_s: float = 1.0

    def __post_init__(self):
        sources = self.required_sources
        if isinstance(sources, str):
            sources = (sources,)
        sources = tuple(sources)
        unknown = [s for s in sources if s not in SOURCES]
        if not sources or unknown or len(set(sources)) != len(sources):
            raise ValueError(f'required_sources must be distinct names from {list(SOURCES)}, '
                             f'got {self.required_sources!r}')
        object.__setattr__(self, 'required_sources', sources)
        for name in ('control_period_s', 'voltage_limit_v', 'arm_tilt_limit_deg',
                     'recoverable_tilt_deg', 'stale_timeout_s', 'fall_tilt_limit_deg',
                     'fall_time_s', 'stamp_reset_s'):
            object.__setattr__(self, name, check_positive(getattr(self, name), name))
        if not isinstance(self.auto_arm, (bool, np.bool_)):
            raise ValueError(f'auto_arm must be true or false, got {self.auto_arm!r}')
        object.__setattr__(self, 'auto_arm', bool(self.auto_arm))
        if self.fall_tilt_limit_deg >= 90.0:
            raise ValueError(f'fall_tilt_limit_deg must be < 90, got {self.fall_tilt_limit_deg}')
        for name in ('arm_tilt_limit_deg', 'recoverable_tilt_deg'):
            if getattr(self, name) >= self.fall_tilt_limit_deg:
                raise ValueError(f'{name} ({getattr(self, name)}) must be below '
                                 f'fall_tilt_limit_deg ({self.fall_tilt_limit_deg})')
        budget = self.solve_budget_s
        budget = 0.7 * self.control_period_s if budget is None else \
            check_positive(budget, 'solve_budget_s')
        object.__setattr__(self, 'solve_budget_s', budget)
        object.__setattr__(self, 'latch_after_failures',
                           _count(self.latch_after_failures, 'latch_after_failures'))
        object.__setattr__(self, 'resume_after_good',
                           _count(self.resume_after_good, 'resume_after_good'))


# --- output ---------------------------------------------------------------------------------

class SupervisorState(str, enum.Enum):
    """What the supervisor lets the motor do."""

    DISARMED = 'DISARMED'   # 0 V; waiting for auto-arm or an arm request
    ARMED = 'ARMED'         # the strategy (or its LQR fallback) drives the motor
    FAULT = 'FAULT'         # 0 V; stale or invalid input; clears by itself
    FALLEN = 'FALLEN'       # 0 V; latched until an arm request while upright


@dataclass(frozen=True)
class SampleVerdict:
    """What :meth:`Supervisor.input_sample` decided about one sample.

    Attributes
    ----------
    accepted : bool
        True: use the sample. False: drop it (it was counted).
    reason : str
        Why it was dropped ('' when accepted).
    reset : bool
        Time jumped back (looped replay): reset the filter before using the sample.
    counter : str
        The counter the rejection was counted in, ``input_rejected:<source>:<reason>``
        ('' when accepted); a good key for :class:`BurstLog`.
    """

    accepted: bool
    reason: str = ''
    reset: bool = False
    counter: str = ''


@dataclass(frozen=True)
class SupervisorOutput:
    """The result of one :meth:`Supervisor.tick`.

    Attributes
    ----------
    voltage : float
        The command to publish (V): finite, within ±voltage_limit_v, 0 unless ARMED.
    state : SupervisorState
    active : str
        The strategy whose command is applied ('lqr', 'lmpc', 'nmpc'), or 'none'.
    selected : str
        The strategy chosen by the ``strategy`` parameter (active unless falling back).
    fallback : bool
        True when the LQR fallback's command is applied instead of the selected one.
    faults : tuple of str
        The conditions present at this tick, e.g. ``('stale:imu',)``; empty when all is well.
    reset : bool
        Time jumped back since the last tick (the strategies' warm starts were reset).
    result : ControlResult or None
        What the selected strategy returned this tick (also as a shadow), or None.
    detail : str
        A sentence about this tick's failure, if any (e.g. the exception), for the log.
    counters : mapping of str to int
        Totals since start: ``input_rejected:<source>:<reason>``,
        ``strategy_failure:<name>:<reason>``, ``shadow_failure:<name>:<reason>``,
        ``fallback_ticks``, ``fallback_latched``, ``fallback_released``, ``arms``,
        ``arm_refused``, ``faults``, ``recoveries``, ``falls``, ``time_resets``,
        ``output_guard:non_finite``, ``output_guard:clamped``.
    """

    voltage: float
    state: SupervisorState
    active: str
    selected: str
    fallback: bool
    faults: tuple = ()
    reset: bool = False
    result: ControlResult | None = None
    detail: str = ''
    counters: Mapping[str, int] = field(default_factory=dict, hash=False, compare=False)

    @property
    def fault_text(self) -> str:
        """The faults as one comma-separated string ('' when none)."""
        return ','.join(self.faults)

    @property
    def level(self) -> str:
        """Diagnostic level: 'OK', 'WARN' (falling back, or disarmed with faults) or 'ERROR'."""
        if self.state in (SupervisorState.FAULT, SupervisorState.FALLEN):
            return 'ERROR'
        if self.fallback or self.faults:
            return 'WARN'
        return 'OK'

    @property
    def message(self) -> str:
        """A one-line summary for ``DiagnosticStatus.message``."""
        if self.state is SupervisorState.ARMED:
            text = f'armed, {self.active}'
            if self.fallback:
                text += f' fallback for {self.selected}'
        elif self.state is SupervisorState.FALLEN:
            text = 'fallen: motor off until re-armed upright'
        elif self.state is SupervisorState.FAULT:
            text = 'fault: motor off'
        else:
            text = 'disarmed: motor off'
        return f'{text} ({self.fault_text})' if self.faults else text

    def diagnostic_values(self) -> dict[str, object]:
        """Key/value pairs for ``/diagnostics`` besides the strategy and fault keys.

        The node adds ``DIAG_KEY_STRATEGY: active`` and ``DIAG_KEY_FAULT: fault_text`` from
        ``rwbike_msgs_py.contract`` (this core does not import ROS).
        """
        values: dict[str, object] = {
            'supervisor_state': self.state.value,
            'selected_strategy': self.selected,
            'fallback': 'true' if self.fallback else 'false',
            'voltage_v': self.voltage,
        }
        if self.result is not None:
            values['solve_time_s'] = self.result.solve_time_s
            values['solver_status'] = self.result.status
            values['solver_iterations'] = self.result.iterations
        values.update(sorted(self.counters.items()))
        return values


# --- the supervisor -------------------------------------------------------------------------

class Supervisor:
    """Arming, fault handling, LQR fallback and output guard around a strategy.

    Parameters
    ----------
    config : SupervisorConfig
        Limits and timeouts.
    strategy : Strategy
        The selected strategy (LQR, LMPC or NMPC).
    fallback : Strategy, optional
        The fallback law; by default an :class:`LqrStrategy` with ``strategy.config``
        (rebuilt by :meth:`set_strategy` when the configuration changes).

    Raises
    ------
    ValueError
        If ``config`` or a strategy has the wrong type.
    """

    def __init__(self, config: SupervisorConfig, strategy: Strategy,
                 fallback: Strategy | None = None):
        if not isinstance(config, SupervisorConfig):
            raise ValueError(f'config must be a SupervisorConfig, got {type(config).__name__}')
        self.config = config
        self._limit = config.voltage_limit_v
        self._stale_ns = _ns(config.stale_timeout_s)
        self._fall_ns = _ns(config.fall_time_s)
        self._stamp_reset_ns = _ns(config.stamp_reset_s)
        self._arm_rad = math.radians(config.arm_tilt_limit_deg)
        self._recoverable_rad = math.radians(config.recoverable_tilt_deg)
        self._fall_rad = math.radians(config.fall_tilt_limit_deg)

        self._strategy: Strategy
        self._fallback: Strategy
        self._own_fallback = fallback is None
        self._install(strategy, fallback)

        self._mode = SupervisorState.DISARMED
        self._arm_inhibited = not config.auto_arm
        self._counters: Counter[str] = Counter()
        self._last_now_ns: int | None = None
        self._fresh_ns: dict[str, int] = {}      # arrival time of the last accepted sample
        self._stamp_ns: dict[str, int] = {}      # stamp of the last accepted sample
        self._pending_reset = False              # reported by the next tick
        self._need_strategy_reset = True         # reset warm starts before the next solve
        self._last_voltage = 0.0
        self._last_state: np.ndarray | None = None   # the last tick's state, if valid
        self._not_ready: tuple = ()                  # the last tick's sources not ready
        self._over_since_ns: int | None = None
        self._consecutive_failures = 0
        self._latched = False
        self._shadow_good = 0

    # -- strategy selection --

    def _install(self, strategy: Strategy, fallback: Strategy | None) -> None:
        if not isinstance(strategy, Strategy):
            raise ValueError(f'strategy must be a Strategy, got {type(strategy).__name__}')
        if fallback is not None:
            if not isinstance(fallback, Strategy):
                raise ValueError(f'fallback must be a Strategy, got {type(fallback).__name__}')
            self._fallback = fallback
            self._own_fallback = False
        elif self._own_fallback and (not hasattr(self, '_fallback')
                                     or self._fallback.config != strategy.config):
            self._fallback = LqrStrategy(strategy.config)
        self._strategy = strategy

    @property
    def strategy(self) -> Strategy:
        """The selected strategy."""
        return self._strategy

    @property
    def fallback(self) -> Strategy:
        """The fallback strategy (LQR)."""
        return self._fallback

    @property
    def state(self) -> SupervisorState:
        """The current supervisor state."""
        return self._mode

    def counters(self) -> dict[str, int]:
        """A copy of the counters (see :class:`SupervisorOutput`)."""
        return dict(self._counters)

    def set_strategy(self, strategy: Strategy, fallback: Strategy | None = None) -> None:
        """Select another strategy; it takes over at the next tick, bumpless.

        Before its first solve it is reset from that tick's measured state and the last
        applied voltage; failure counts and a latched fallback are cleared.

        Parameters
        ----------
        strategy : Strategy
        fallback : Strategy, optional
            A new fallback; by default the supervisor's own LQR, rebuilt when
            ``strategy.config`` differs from its configuration.

        Raises
        ------
        ValueError
            If an argument is not a Strategy (or the LQR design fails for its config).
        """
        self._install(strategy, fallback)
        self._need_strategy_reset = True
        self._consecutive_failures = 0
        self._latched = False
        self._shadow_good = 0

    def set_voltage_limit(self, voltage_limit_v: float) -> None:
        """Change the output bound (the controller's ``voltage_limit_v`` was changed).

        Raises
        ------
        ValueError
            If it is not a finite number > 0.
        """
        limit = check_positive(voltage_limit_v, 'voltage_limit_v')
        self.config = dataclasses.replace(self.config, voltage_limit_v=limit)
        self._limit = limit

    # -- time --

    def _observe_now(self, now_s: float) -> int:
        try:
            now = float(now_s)
        except (TypeError, ValueError):
            raise ValueError(f'now_s must be a number of seconds, got {now_s!r}') from None
        if not math.isfinite(now) or not 0.0 <= now < MAX_TIME_S:
            raise ValueError(f'now_s must be finite, within [0, 2**31) s, got {now_s!r}')
        now_ns = _ns(now)
        last = self._last_now_ns
        if last is not None and now_ns < last:
            # The clock went back (a looped replay with --clock): keep the ages of the
            # samples, forget the stamps, restart warm starts and the fall timer.
            shift = now_ns - last
            self._fresh_ns = {k: v + shift for k, v in self._fresh_ns.items()}
            self._time_reset()
        self._last_now_ns = now_ns
        return now_ns

    def _time_reset(self) -> None:
        self._stamp_ns.clear()
        self._pending_reset = True
        self._need_strategy_reset = True
        self._over_since_ns = None
        self._counters['time_resets'] += 1

    # -- inputs --

    def input_sample(self, source: str, stamp_s: float, now_s: float, ok: bool = True,
                     reason: str = '') -> SampleVerdict:
        """Judge one sample of ``source`` and remember when the last good one arrived.

        Parameters
        ----------
        source : str
            One of :data:`SOURCES`.
        stamp_s : float
            The sample's header stamp (s).
        now_s : float
            The node's clock at arrival (s).
        ok : bool
            False when the node found the values bad (decode error, :func:`sample_problem`).
        reason : str
            Why not ok (a ``REASON_*`` constant); counted as
            ``input_rejected:<source>:<reason>``.

        Returns
        -------
        SampleVerdict

        Raises
        ------
        ValueError
            Unknown ``source`` or non-finite ``now_s`` (programming errors, not data).
        """
        if source not in SOURCES:
            raise ValueError(f'unknown input source {source!r}; allowed: {list(SOURCES)}')
        resets_before = self._counters['time_resets']
        now_ns = self._observe_now(now_s)
        why = ''
        stamp_ns = None
        if not ok:
            why = str(reason) if reason else REASON_INVALID
        else:
            try:
                stamp = float(stamp_s)
            except (TypeError, ValueError):
                stamp = math.nan
            if not math.isfinite(stamp):
                why = REASON_STAMP_NOT_FINITE
            elif not 0.0 <= stamp < MAX_TIME_S:
                why = REASON_STAMP_OUT_OF_RANGE
            else:
                stamp_ns = _ns(stamp)
                last = self._stamp_ns.get(source)
                if last is not None and stamp_ns == last:
                    why = REASON_STAMP_REPEATED
                elif last is not None and last - stamp_ns > self._stamp_reset_ns:
                    self._time_reset()   # the source restarted its time: keep the sample
                elif last is not None and stamp_ns < last:
                    why = REASON_STAMP_BACKWARDS
        reset = self._counters['time_resets'] != resets_before
        if why:
            counter = f'input_rejected:{source}:{why}'
            self._counters[counter] += 1
            return SampleVerdict(accepted=False, reason=why, reset=reset, counter=counter)
        self._stamp_ns[source] = stamp_ns
        self._fresh_ns[source] = now_ns
        return SampleVerdict(accepted=True, reset=reset)

    def _stale_sources(self, now_ns: int) -> list[str]:
        stale = []
        for source in self.config.required_sources:
            fresh = self._fresh_ns.get(source)
            if fresh is None or now_ns - fresh > self._stale_ns:
                stale.append(source)
        return stale

    def source_ages_s(self, now_s: float) -> dict[str, float | None]:
        """Age (s) of the last accepted sample of each required source (None: never)."""
        now_ns = self._observe_now(now_s)
        return {s: (None if s not in self._fresh_ns else (now_ns - self._fresh_ns[s]) * 1e-9)
                for s in self.config.required_sources}

    # -- arming --

    def request_arm(self, now_s: float) -> tuple[bool, str]:
        """Arm on request (the ``arm`` service); also clears a latched FALLEN.

        Parameters
        ----------
        now_s : float
            The node's clock (s).

        Returns
        -------
        (success, message) : tuple of (bool, str)
            Refused, with the reason, when a required source is stale, no valid state has
            been seen, or ``|tilt| >= arm_tilt_limit_deg``.
        """
        now_ns = self._observe_now(now_s)
        stale = self._stale_sources(now_ns)
        refusal = ''
        if stale:
            refusal = (f'refused: no fresh data from {", ".join(stale)} (needed within '
                       f'{self.config.stale_timeout_s:g} s)')
        elif self._not_ready:
            refusal = (f'refused: {", ".join(self._not_ready)} not valid yet (the filter is '
                       'still calibrating)')
        elif self._last_state is None:
            refusal = 'refused: no valid state received yet'
        else:
            tilt_deg = math.degrees(abs(float(self._last_state[0])))
            if tilt_deg >= self.config.arm_tilt_limit_deg:
                refusal = (f'refused: tilt {tilt_deg:.2f} deg is not near upright (arming '
                           f'needs |tilt| < {self.config.arm_tilt_limit_deg:g} deg)')
        if refusal:
            self._counters['arm_refused'] += 1
            return False, refusal
        self._arm_inhibited = False
        if self._mode is SupervisorState.ARMED:
            return True, 'already armed'
        previous = self._mode
        self._arm()
        return True, f'armed (was {previous.value.lower()})'

    def request_disarm(self, now_s: float) -> tuple[bool, str]:
        """Disarm (0 V) until the next arm request; auto-arm does not re-arm.

        Returns
        -------
        (success, message) : tuple of (bool, str)
        """
        self._observe_now(now_s)
        self._arm_inhibited = True
        if self._mode is SupervisorState.DISARMED:
            return True, 'already disarmed'
        self._mode = SupervisorState.DISARMED
        self._last_voltage = 0.0
        return True, 'disarmed'

    def _arm(self) -> None:
        self._mode = SupervisorState.ARMED
        self._counters['arms'] += 1
        self._after_motor_off()

    def _after_motor_off(self) -> None:
        # The motor was off: the strategies restart from the state and 0 V.
        self._last_voltage = 0.0
        self._need_strategy_reset = True
        self._over_since_ns = None

    # -- the tick --

    def tick(self, now_s: float, state, not_ready=()) -> SupervisorOutput:
        """Decide the command for this control period.

        Parameters
        ----------
        now_s : float
            The node's clock (s).
        state : array_like, shape (4,), or None
            The measured state ``[tilt, tilt_rate, wheel_angle, wheel_speed]``; None or a
            non-finite state is a fault, never an exception.
        not_ready : iterable of str
            Required sources whose newest sample is not yet valid (``not_ready:<source>``
            faults: 0 V, no arming).

        Returns
        -------
        SupervisorOutput

        Raises
        ------
        ValueError
            Only for a non-finite ``now_s`` (a programming error).
        """
        now_ns = self._observe_now(now_s)
        reset, self._pending_reset = self._pending_reset, False
        faults = [f'stale:{s}' for s in self._stale_sources(now_ns)]
        self._not_ready = tuple(str(s) for s in not_ready)
        faults += [f'{FAULT_NOT_READY}:{s}' for s in self._not_ready]
        x = self._valid_state(state)
        if x is None:
            faults.append(FAULT_INVALID_STATE)
        self._last_state = x
        data_ok = not faults

        voltage, active, fallback, result, detail = 0.0, 'none', False, None, ''
        if self._mode is SupervisorState.FALLEN:
            faults.append(FAULT_FALLEN)
        elif not data_ok:
            self._over_since_ns = None
            if self._mode is SupervisorState.ARMED:
                self._mode = SupervisorState.FAULT
                self._counters['faults'] += 1
        else:
            tilt = abs(float(x[0]))
            if self._mode is SupervisorState.DISARMED:
                self._over_since_ns = None
                if not self._arm_inhibited and tilt < self._arm_rad:
                    self._arm()
            elif self._falling(now_ns, tilt):
                self._mode = SupervisorState.FALLEN
                self._counters['falls'] += 1
                faults.append(FAULT_FALLEN)
            elif self._mode is SupervisorState.FAULT:
                if tilt <= self._recoverable_rad:
                    self._mode = SupervisorState.ARMED
                    self._counters['recoveries'] += 1
                    self._after_motor_off()
                else:
                    faults.append(FAULT_TILT_UNRECOVERABLE)
            if self._mode is SupervisorState.ARMED:
                voltage, active, fallback, result, detail, more = self._control(x)
                faults.extend(more)

        voltage = self._guard(voltage)
        self._last_voltage = voltage
        return SupervisorOutput(
            voltage=voltage, state=self._mode, active=active, selected=self._strategy.name,
            fallback=fallback, faults=tuple(faults), reset=reset, result=result,
            detail=detail, counters=types.MappingProxyType(dict(self._counters)))

    @staticmethod
    def _valid_state(state) -> np.ndarray | None:
        if state is None:
            return None
        try:
            x = np.array(state, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            return None
        if x.shape != (4,) or not np.all(np.isfinite(x)):
            return None
        return x

    def _falling(self, now_ns: int, tilt: float) -> bool:
        if tilt <= self._fall_rad:
            self._over_since_ns = None
            return False
        if self._over_since_ns is None:
            self._over_since_ns = now_ns
        return now_ns - self._over_since_ns > self._fall_ns

    def _solve(self, strategy: Strategy, x: np.ndarray
               ) -> tuple[ControlResult | None, str, str]:
        """Run ``strategy`` at ``x``: (result, failure reason or '', detail)."""
        name = strategy.name or type(strategy).__name__
        try:
            result = strategy.compute(x.copy())
        except Exception as exc:  # noqa: BLE001 - a strategy's exception must never propagate
            return None, 'exception', f'{name} raised {type(exc).__name__}: {exc}'
        if not isinstance(result, ControlResult):
            return None, 'bad_result', f'{name} returned {type(result).__name__}'
        try:
            v = float(result.voltage)
            solve_time = float(result.solve_time_s)
        except (TypeError, ValueError):
            return result, 'bad_result', f'{name} returned a non-numeric voltage or time'
        if not math.isfinite(v):
            return result, 'non_finite', f'{name} returned voltage {v}'
        if not result.success:
            return result, 'failed', f'{name} reported failure ({result.status})'
        if not math.isfinite(solve_time) or solve_time > self.config.solve_budget_s:
            return result, 'overrun', (f'{name} took {solve_time * 1e3:.2f} ms, budget '
                                       f'{self.config.solve_budget_s * 1e3:.2f} ms')
        return result, '', ''

    def _reset_strategy(self, strategy: Strategy, x: np.ndarray, voltage: float) -> str:
        try:
            strategy.reset(x.copy(), float(voltage))
        except Exception as exc:  # noqa: BLE001 - never propagate
            self._counters[f'strategy_failure:{strategy.name}:reset_exception'] += 1
            return f'{strategy.name}.reset raised {type(exc).__name__}: {exc}'
        return ''

    def _fallback_command(self, x: np.ndarray) -> tuple[float, str]:
        result, why, detail = self._solve(self._fallback, x)
        if why:
            self._counters[f'strategy_failure:{self._fallback.name}:{why}'] += 1
        if why and why != 'overrun':   # a slow LQR command is still the best there is
            return 0.0, detail
        return float(result.voltage), ''

    def _control(self, x: np.ndarray):
        """Armed: the selected strategy, or the fallback, for this tick."""
        details = []
        if self._need_strategy_reset:
            self._need_strategy_reset = False
            for strategy in (self._strategy, self._fallback):
                note = self._reset_strategy(strategy, x, self._last_voltage)
                if note:
                    details.append(note)
        name = self._strategy.name
        result, why, detail = self._solve(self._strategy, x)
        if detail:
            details.append(detail)
        faults = []
        if not self._latched and not why:
            self._consecutive_failures = 0
            return float(result.voltage), name, False, result, '; '.join(details), faults

        voltage, fb_detail = self._fallback_command(x)
        if fb_detail:
            details.append(fb_detail)
            faults.append(FAULT_FALLBACK_FAILED)
        self._counters['fallback_ticks'] += 1
        if not self._latched:
            self._counters[f'strategy_failure:{name}:{why}'] += 1
            faults.append(f'strategy_failure:{why}')
            self._consecutive_failures += 1
            if self._consecutive_failures >= self.config.latch_after_failures:
                self._latched = True
                self._shadow_good = 0
                self._counters['fallback_latched'] += 1
                # Give the shadow a fresh start from here rather than the warm start that
                # kept failing.
                note = self._reset_strategy(self._strategy, x, voltage)
                if note:
                    details.append(note)
        elif why:
            self._counters[f'shadow_failure:{name}:{why}'] += 1
            self._shadow_good = 0
        else:
            self._shadow_good += 1
            if self._shadow_good >= self.config.resume_after_good:
                self._latched = False   # the selected strategy is applied from next tick
                self._consecutive_failures = 0
                self._counters['fallback_released'] += 1
        if self._latched:
            faults.append(FAULT_FALLBACK_LATCHED)
        active = 'none' if fb_detail else self._fallback.name
        return voltage, active, True, result, '; '.join(details), faults

    def _guard(self, voltage) -> float:
        try:
            v = float(voltage)
        except (TypeError, ValueError):
            v = math.nan
        if not math.isfinite(v):
            self._counters['output_guard:non_finite'] += 1
            return 0.0
        if v > self._limit or v < -self._limit:
            self._counters['output_guard:clamped'] += 1
            return math.copysign(self._limit, v)
        return v


# --- log once per burst --------------------------------------------------------------------

@dataclass(frozen=True)
class BurstSummary:
    """A burst of events of one key that has ended.

    Attributes
    ----------
    key : str
    count : int
        Events in the burst (the first one was logged when it happened).
    first_s, last_s : float
        Times of the first and last event (s).
    """

    key: str
    count: int
    first_s: float
    last_s: float

    @property
    def message(self) -> str:
        """A log line for the burst."""
        return (f'{self.key}: {self.count} in {self.last_s - self.first_s:.3f} s '
                f'(from t={self.first_s:.3f} s); {self.count - 1} not logged')


class BurstLog:
    """Log the first event of a burst, then one summary when the burst is over.

    Events of the same key less than ``quiet_s`` apart form one burst. Pure: the caller
    passes the time.

    Parameters
    ----------
    quiet_s : float
        A burst ends after this long without an event of its key (s), > 0.
    """

    def __init__(self, quiet_s: float = 1.0):
        self.quiet_s = check_positive(quiet_s, 'quiet_s')
        self._bursts: dict[str, list[float]] = {}   # key -> [first_s, last_s, count]
        self._ended: list[BurstSummary] = []

    def event(self, key: str, now_s: float) -> bool:
        """Record one event; True when it should be logged now (the first of a burst)."""
        burst = self._bursts.get(key)
        if burst is not None and self._over(burst, now_s):
            self._end(key)
            burst = None
        if burst is None:
            self._bursts[key] = [now_s, now_s, 1]
            return True
        burst[1] = now_s
        burst[2] += 1
        return False

    def poll(self, now_s: float) -> tuple[BurstSummary, ...]:
        """The bursts that have ended by ``now_s`` and had more than one event."""
        for key in [k for k, b in self._bursts.items() if self._over(b, now_s)]:
            self._end(key)
        ended, self._ended = tuple(self._ended), []
        return ended

    def _over(self, burst: list[float], now_s: float) -> bool:
        gap = now_s - burst[1]
        return gap > self.quiet_s or gap < 0   # a clock that went back ends a burst too

    def _end(self, key: str) -> None:
        first, last, count = self._bursts.pop(key)
        if count > 1:
            self._ended.append(BurstSummary(key, int(count), first, last))

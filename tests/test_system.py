"""System tests: plant, IMU filter and controller as separate processes (the executables
``ros2 run`` starts, with the installed params files), observed from the test process.

Lockstep runs are short (a few simulated seconds) and run on sim time, so they are
deterministic and as fast as the machine allows; nothing here asserts a wall-clock time
(lockstep is "faster than real time" by its CPU time per simulated second; the wall-clock
real-time factor is printed at the end of the session). Runs are started through
``rwbike_bringup.loop``, the same code a user without ``ros2`` runs.

A lockstep run starts the plant first and waits until the test's subscription is connected
to it (the plant waits for the controller, so nothing is lost meanwhile), then starts the
filter and the controller: the test sees every ``state/true`` sample from the plant's start
on. The plant holds the bike still for its minimum hold (1.5 s: the filter calibrates, the
controller answers every period) and lets go at ``t_0 = start + min_hold_s``; times in the
tests are from ``t_0``.
"""

from __future__ import annotations

import copy
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from rwbike_bringup.loop import prepare_loop
from rwbike_control import closed_loop, criteria
from rwbike_control.strategies import STRATEGIES, StrategyConfig, make_strategy
from rwbike_control.strategies.compiled import compiler_problem
from rwbike_msgs_py import contract, convert
from rwbike_plant.hold import DEFAULT_MIN_HOLD_S

pytestmark = pytest.mark.system

START_TIME_S = 1.0            # the plant's default start_time_s (plant.yaml)
RELEASE_S = START_TIME_S + DEFAULT_MIN_HOLD_S   # t_0: the plant lets go of the held bike
HELD_PERIODS = int(round(DEFAULT_MIN_HOLD_S / 0.01))
PERIOD_S = 0.01               # control period of plant.yaml / controller.yaml
SETTLED_DEG = 0.2             # |tilt| at the end of a run that has settled
#: How long the test waits (wall clock) for things that normally take a second or two.
WAIT_S = 30.0
#: The controller's lockstep_wait_timeout_s in these runs (s, wall clock): no tick may be
#: computed without its samples, so it is far beyond any wait seen on a loaded machine.
LOCKSTEP_WAIT_S = 10.0

#: Wall-clock time spent in each lockstep run, reported at the end of the session.
RUN_TIMES: list[tuple[str, float, float, float, float]] = []


@dataclass
class Run:
    """What the test process saw of one run."""

    truth_t_ns: np.ndarray
    truth: np.ndarray                 # (K, 4)
    estimates: list = field(default_factory=list)  # (t_ns, state) in arrival order
    voltages: list = field(default_factory=list)   # volts in arrival order
    diagnostics: dict = field(default_factory=dict)  # status name -> values (latest)
    sim_s: float = 0.0
    wall_s: float = 0.0
    cpu_sim_s: float = 0.0            # simulated time over which cpu_s was measured
    cpu_s: float = 0.0                # CPU time of the loop's processes over cpu_sim_s
    logs: str = ''

    @property
    def t_s(self) -> np.ndarray:
        """Time since t_0, the release of the held bike (s; negative while held)."""
        return (self.truth_t_ns - convert.s_to_ns(RELEASE_S)) * 1e-9

    @property
    def free(self) -> np.ndarray:
        """Which state/true samples are from t_0 on (the run proper)."""
        return self.t_s >= 0.0

    @property
    def tilt_deg(self) -> np.ndarray:
        return np.degrees(self.truth[:, 0])

    def controller_diag(self) -> dict:
        """The controller's last diagnostics values."""
        return next(v for k, v in self.diagnostics.items() if 'control loop' in k)

    def plant_diag(self) -> dict:
        """The plant's last diagnostics values."""
        return next(v for k, v in self.diagnostics.items() if 'simulated plant' in k)


class Observer:
    """Subscriptions of the test process on the loop's topics."""

    def __init__(self, probe):
        self.probe = probe
        node = probe.node
        self.truth: list = []
        self.truth_wall: list = []
        self.estimates: list = []
        self.voltages: list = []
        self.diagnostics: dict = {}
        self.matched = {}  # topic -> publishers connected to the test's subscription
        deep = copy.copy(contract.STREAM_QOS)
        deep.depth = 20000  # the test must not lose a sample when it falls behind
        # /diagnostics too: all nodes publish on it, and a burst of one node's reports while
        # the test is busy would overwrite another's (e.g. the plant's final one) at depth 10.
        diag_qos = copy.copy(contract.DIAGNOSTICS_QOS)
        diag_qos.depth = 1000

        def watch(topic):
            self.matched[topic] = 0

            def on_matched(info):
                self.matched[topic] = info.current_count
            return SubscriptionEventCallbacks(matched=on_matched)

        self.subscriptions = [
            node.create_subscription(JointState, contract.TRUE_STATE_TOPIC, self._on_truth,
                                     deep, event_callbacks=watch(contract.TRUE_STATE_TOPIC)),
            node.create_subscription(JointState, contract.ESTIMATE_TOPIC, self._on_estimate,
                                     deep, event_callbacks=watch(contract.ESTIMATE_TOPIC)),
            node.create_subscription(Float64, contract.VOLTAGE_TOPIC,
                                     lambda m: self.voltages.append(m.data), deep,
                                     event_callbacks=watch(contract.VOLTAGE_TOPIC)),
            node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS_TOPIC,
                                     self._on_diag, diag_qos),
        ]

    def close(self):
        """Stop listening (a later run in the same test must not add to this one)."""
        for sub in self.subscriptions:
            self.probe.node.destroy_subscription(sub)

    def _on_truth(self, msg):
        self.truth.append((convert.stamp_to_ns(msg.header.stamp),
                           convert.joint_state_to_state(msg)))
        self.truth_wall.append(time.monotonic())

    def _on_estimate(self, msg):
        self.estimates.append((convert.stamp_to_ns(msg.header.stamp),
                               convert.joint_state_to_state(msg)))

    def _on_diag(self, msg):
        for status in msg.status:
            self.diagnostics[status.name] = convert.diagnostic_values(status)

    def t_s(self) -> float:
        """Simulated time of the newest state/true sample (s), 0 before the first."""
        return self.truth[-1][0] * 1e-9 if self.truth else 0.0


def set_parameter(probe, name: str, value, node: str = contract.CONTROLLER_NODE):
    """Set one parameter of ``node`` through its parameter service; the SetParametersResult."""
    client = AsyncParameterClient(probe.node, node)
    assert client.wait_for_services(timeout_sec=WAIT_S), f'{node} parameter services'
    future = client.set_parameters([Parameter(name, value=value)])
    probe.spin_until(future.done, timeout=WAIT_S, what=f'setting {name}')
    return future.result().results[0]


def get_parameter(probe, name: str, node: str = contract.CONTROLLER_NODE):
    client = AsyncParameterClient(probe.node, node)
    assert client.wait_for_services(timeout_sec=WAIT_S)
    future = client.get_parameters([name])
    probe.spin_until(future.done, timeout=WAIT_S, what=f'getting {name}')
    return parameter_value_to_python(future.result().values[0])


def cpu_time_s(pid: int) -> float | None:
    """CPU time (user + system, s) a live process has used; None once it has ended."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')   # utime, stime


def run_lockstep(tmp_path, probe, strategy: str, sensing: str, tilt_deg: float,
                 duration_s: float, *, plant_ready=None, during=None, label: str = '',
                 **options) -> Run:
    """One lockstep run to its end, seen completely by the test.

    The start is staged (as ``rwbike_bringup.loop.Loop.start`` explains): the plant (and
    the filter) first; once the test is connected to the plant, ``plant_ready(observer)``
    is called (simulated time has not started), the plant is paused, the controller started;
    once the test is connected to the controller, the plant goes on and starts the run.
    ``during(observer, loop)`` is called repeatedly while the run goes on.
    """
    obs = Observer(probe)
    # These runs must be the lockstep runs, whatever the load on the machine. A tick waits
    # (wall clock) at most lockstep_wait_timeout_s for its samples, then is computed from
    # what is there: 0.5 s in controller.yaml, which a filter descheduled on a loaded
    # machine can exceed. A solve over the budget (CPU time in lockstep; 0.7 of the period
    # in controller.yaml, and an NMPC solve can take 6 ms) gives the LQR command instead:
    # the whole period leaves a margin for a CPU slowed by the others' load.
    options['controller_params'] = {'lockstep_wait_timeout_s': LOCKSTEP_WAIT_S,
                                    'solve_budget_fraction': 1.0,
                                    **options.get('controller_params', {})}
    loop = prepare_loop('lockstep', sensing, strategy, tilt_deg, duration_s,
                        log_dir=tmp_path, **options)
    end_ns = convert.s_to_ns(RELEASE_S + duration_s)
    cpu = {}   # 'first', 'last': (newest state/true stamp, CPU time of the loop's processes)

    def measure_cpu():
        if not obs.truth or cpu.get('last', (None,))[0] == obs.truth[-1][0]:
            return
        times = [cpu_time_s(p.pid) for p in loop.processes.values()]
        if None not in times:   # (None: the plant has ended)
            cpu.setdefault('first', (obs.truth[-1][0], sum(times)))
            cpu['last'] = (obs.truth[-1][0], sum(times))

    def over():
        measure_cpu()
        if during is not None:
            during(obs, loop)
        return ((obs.truth and obs.truth[-1][0] >= end_ns)
                or loop.processes['plant'].poll() is not None)

    t_start = time.monotonic()
    try:
        loop.start(*[n for n in loop.commands if n != 'controller'])
        probe.spin_until(lambda: obs.matched[contract.TRUE_STATE_TOPIC] >= 1,
                         timeout=WAIT_S, what='the test connected to the plant')
        if plant_ready is not None:
            plant_ready(obs)
        loop.pause('plant')
        loop.start('controller')
        probe.spin_until(lambda: obs.matched[contract.ESTIMATE_TOPIC] >= 1
                         and obs.matched[contract.VOLTAGE_TOPIC] >= 1,
                         timeout=WAIT_S, what='the test connected to the controller')
        loop.resume('plant')
        probe.spin_until(over, timeout=WAIT_S + 10 * duration_s, what='the run')
        assert loop.wait_plant(timeout_s=WAIT_S) == 0, loop.log_text('plant')
        # The plant has ended; the last tick's estimate and command, and the plant's final
        # report, can come a good while later on a loaded machine: wait for them (the
        # assertions below say what is missing if they never come).
        probe.wait(lambda: obs.truth and obs.truth[-1][0] >= end_ns
                   and obs.estimates and obs.estimates[-1][0] >= end_ns
                   and len(obs.voltages) >= len(obs.estimates)
                   and any('simulated plant' in k and v.get('phase') == 'finished'
                           for k, v in obs.diagnostics.items()), timeout=WAIT_S)
    finally:
        codes = loop.stop()
        obs.close()
        logs = '\n'.join(f'--- {n} ---\n{loop.log_text(n)[-3000:]}' for n in loop.processes)
    total_s = time.monotonic() - t_start
    assert all(c == 0 for c in codes.values()), f'exit codes {codes}\n{logs}'
    assert obs.truth, f'no state/true received\n{logs}'
    t_ns = np.array([t for t, _ in obs.truth])
    run = Run(truth_t_ns=t_ns, truth=np.array([x for _, x in obs.truth]),
              estimates=obs.estimates, voltages=obs.voltages, diagnostics=obs.diagnostics,
              sim_s=(t_ns[-1] - t_ns[0]) * 1e-9,
              wall_s=obs.truth_wall[-1] - obs.truth_wall[0], logs=logs)
    if cpu:
        (t_first, cpu_first), (t_last, cpu_last) = cpu['first'], cpu['last']
        run.cpu_sim_s, run.cpu_s = (t_last - t_first) * 1e-9, cpu_last - cpu_first
    RUN_TIMES.append((label or f'{strategy}/{sensing}/{tilt_deg:g}deg', run.sim_s, run.wall_s,
                      total_s, run.cpu_sim_s / max(run.cpu_s, 1e-9)))
    # The whole run: a state/true sample and a tick at every period boundary, from the
    # plant's start (the held bike) on.
    periods = HELD_PERIODS + int(round(duration_s / PERIOD_S))
    grid = convert.s_to_ns(START_TIME_S) + np.arange(periods + 1) * convert.s_to_ns(PERIOD_S)
    truth_hz = options.get('plant_params', {}).get('truth_rate_hz', 1.0 / PERIOD_S)
    samples = int(round((DEFAULT_MIN_HOLD_S + duration_s) * truth_hz))
    truth_grid = convert.s_to_ns(START_TIME_S) + np.arange(samples + 1) * convert.s_to_ns(
        1.0 / truth_hz)
    for what, seen, grid_ in (('state/true', t_ns, truth_grid),
                              ('state/estimate', [t for t, _ in obs.estimates], grid)):
        assert np.array_equal(seen, grid_), (
            f'{what}: {len(seen)} samples, expected {len(grid_)} from {grid_[0]} ns evenly '
            f'spaced; missing {sorted(set(grid_.tolist()) - set(np.asarray(seen).tolist()))}, '
            f'extra {sorted(set(np.asarray(seen).tolist()) - set(grid_.tolist()))}\n{logs}')
    # Exactly one command per tick: the plant got one per period (its last report, at the
    # end, comes before the command of the last tick, which the test also sees).
    assert len(obs.voltages) == len(grid), (len(obs.voltages), len(grid))
    plant = run.plant_diag()
    assert plant['phase'] == 'finished' and int(plant['period']) == periods, plant
    assert convert.exact_s_to_ns(plant[contract.DIAG_KEY_RELEASED_AT]) == convert.s_to_ns(
        RELEASE_S), plant
    # Held until t_0: the bike at its initial state.
    held = run.truth[~run.free]
    assert len(held) and np.all(held == held[0]) and held[0][1] == 0.0
    assert int(plant['commands_received']) == periods and plant['commands_rejected'] == '0', \
        plant
    assert plant['commands_ignored'] == '0', plant
    # Every tick had its samples: none was computed after a timeout.
    diag = run.controller_diag()
    assert diag['stale_ticks'] == '0' and diag['rejected_total'] == '0', diag
    return run


#: Runs shared by the tests that look at the same scenario (they are the expensive part).
_RUN_CACHE: dict = {}


def cached_run(tmp_path_factory, probe, strategy: str, sensing: str, tilt_deg: float,
               duration_s: float) -> Run:
    """The lockstep run of a scenario, made once per session."""
    key = (strategy, sensing, tilt_deg, duration_s)
    if key not in _RUN_CACHE:
        log_dir = tmp_path_factory.mktemp(f'{strategy}-{sensing}-{tilt_deg:g}deg')
        _RUN_CACHE[key] = run_lockstep(log_dir, probe, strategy, sensing, tilt_deg, duration_s)
    return _RUN_CACHE[key]


@pytest.fixture(scope='session', autouse=True)
def report_run_times(request):
    """At the end of the session: how long the lockstep runs took (wall) for their sim time."""
    yield
    reporter = request.config.pluginmanager.get_plugin('terminalreporter')
    capture = request.config.pluginmanager.get_plugin('capturemanager')
    if not RUN_TIMES or reporter is None or capture is None:
        return
    sim = sum(r[1] for r in RUN_TIMES)
    loop_wall = sum(r[2] for r in RUN_TIMES)
    total = sum(r[3] for r in RUN_TIMES)
    with capture.global_and_fixture_disabled():
        reporter.write_line('')
        reporter.write_line(f'lockstep runs: {len(RUN_TIMES)}, {sim:.1f} s simulated in '
                            f'{loop_wall:.1f} s of loop wall time ({sim / loop_wall:.1f}x real '
                            f'time); {total:.1f} s with start-up and discovery')
        for label, s, w, t, per_cpu in RUN_TIMES:
            reporter.write_line(f'  {label}: {s:.2f} s simulated in {w:.2f} s ({s / w:.1f}x), '
                                f'{t:.1f} s in all; {per_cpu:.1f} simulated s per CPU s')


# --- the closed loop settles -----------------------------------------------------------------

SETTLE_CASES = [(s, sensing, tilt) for s in STRATEGIES for sensing in ('ideal', 'imu')
                for tilt in (1.0, 2.0)] + [(s, 'ideal', 3.0) for s in STRATEGIES]


@pytest.mark.parametrize('strategy,sensing,tilt_deg', SETTLE_CASES)
def test_lockstep_loop_settles(tmp_path_factory, ros_node, strategy, sensing, tilt_deg):
    duration = 4.0 if tilt_deg >= 3.0 else 3.0
    run = cached_run(tmp_path_factory, ros_node, strategy, sensing, tilt_deg, duration)
    tail = np.abs(run.tilt_deg[run.t_s >= duration - 0.5])
    assert tail.max() < SETTLED_DEG, (
        f'{strategy}/{sensing} from {tilt_deg}°: |tilt| up to {tail.max():.3f}° in the last '
        f'0.5 s\n{run.logs}')
    assert run.controller_diag()[contract.DIAG_KEY_STRATEGY] == strategy


def test_lockstep_imu_run_starts_from_a_calibrated_filter(tmp_path_factory, ros_node):
    # The filter calibrates on the held bike (the Kalman filter of the loop's params file
    # learns its bias in about 0.5 s of samples; the complementary filter takes 1 s):
    # meanwhile its output is not valid, the controller gives 0 V and does not arm; then it
    # arms and commands (the bike still held) until t_0, where the estimate is the true tilt.
    run = cached_run(tmp_path_factory, ros_node, 'lqr', 'imu', 2.0, 3.0)
    volts = np.array(run.voltages)
    calibration_ticks = int(np.flatnonzero(volts != 0.0)[0])
    assert 0 < calibration_ticks < HELD_PERIODS - 10, calibration_ticks
    assert np.all(volts[:calibration_ticks] == 0.0), volts[:calibration_ticks]
    assert np.all(np.abs(volts[calibration_ticks:HELD_PERIODS + 1]) > 1.0)
    t_est = np.array([t for t, _ in run.estimates])
    est = np.array([x for _, x in run.estimates])
    k0 = int(np.flatnonzero(t_est == convert.s_to_ns(RELEASE_S))[0])
    assert k0 == HELD_PERIODS
    x0 = run.truth[run.free][0]
    assert abs(est[k0][0] - x0[0]) < np.radians(0.1), (est[k0], x0)
    filt = next(v for k, v in run.diagnostics.items() if 'complementary filter' in k)
    assert filt['estimator'] == 'kalman', filt
    assert filt['calibration'] == 'done' and filt.get('calibration_refusals', '0') == '0', filt
    assert float(filt['gyro_bias_x_rad_s']) == pytest.approx(0.01, abs=0.002)   # the plant's


# --- the ROS loop equals the offline loop ------------------------------------------------------

@pytest.mark.parametrize('strategy', STRATEGIES)
def test_lockstep_criteria_equal_offline_simulation(tmp_path, ros_node, strategy):
    # state/true at the physics step (1 kHz), as the offline loop records it.
    duration = 3.0
    run = run_lockstep(tmp_path, ros_node, strategy, 'ideal', 1.0, duration,
                       plant_params={'truth_rate_hz': 1000.0}, label=f'criteria {strategy}')
    offline = closed_loop.simulate(strategy, closed_loop.initial_state(1.0), duration)
    t, truth = run.t_s[run.free], run.truth[run.free]
    ros = criteria.evaluate(t, truth[:, 0]).as_dict()
    ref = offline.criteria().as_dict()
    for key, value in ros.items():
        assert value == pytest.approx(ref[key], rel=0.01), (key, value, ref[key])
    # The trajectories themselves agree from t_0: the same model, RK4 step and zero-order
    # hold (the held period before it changes nothing).
    np.testing.assert_allclose(t, offline.t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(truth, offline.x, rtol=0, atol=1e-6)


def assert_equals_offline_loop(run, strategy: str, solver: str, tilt_deg: float,
                               duration_s: float) -> None:
    """The lockstep run's true state from t_0 on (the held samples before it are the initial
    state, checked by run_lockstep) equals the offline loop's with the same strategy and
    solver: its physics steps (1 ms) at the run's 100 Hz samples."""
    offline = closed_loop.simulate(make_strategy(strategy, StrategyConfig(), solver=solver),
                                   closed_loop.initial_state(tilt_deg), duration_s)
    samples = np.rint(run.t_s[run.free] / 0.001).astype(int)
    np.testing.assert_allclose(run.truth[run.free], offline.x[samples], rtol=0, atol=1e-6)


#: The solver variants besides each strategy's default, in a lockstep run equal to the
#: offline loop. ``ipopt`` has a test of its own below: its solves take up to several ms of
#: CPU at N = 5, past the supervisor's budget on a loaded machine, and the LQR fallback on
#: those ticks would make the run differ from the offline loop by chance.
LOCKSTEP_SOLVERS = [('lmpc', 'osqp'), ('nmpc', 'sqp'), pytest.param('nmpc', 'rti_c',
                    marks=pytest.mark.skipif(bool(compiler_problem()),
                                             reason=compiler_problem()))]


@pytest.mark.parametrize('strategy, solver', LOCKSTEP_SOLVERS)
def test_lockstep_with_another_solver_equals_its_offline_simulation(tmp_path, ros_node,
                                                                    strategy, solver):
    duration = 2.0
    run = run_lockstep(tmp_path, ros_node, strategy, 'ideal', 3.0, duration,
                       controller_params={f'{strategy}_solver': solver},
                       label=f'{strategy}/{solver}')
    diag = run.controller_diag()
    assert diag[f'{strategy}_solver'] == solver and diag.get('fallback_ticks', '0') == '0', diag
    assert_equals_offline_loop(run, strategy, solver, 3.0, duration)


def test_lockstep_with_ipopt_answers_every_tick_and_balances(tmp_path, ros_node):
    # IPOPT's solves take milliseconds of CPU (docs/benchmarks.md): a tick past the solve
    # budget gets the LQR command (fallback_ticks), on a loaded machine now and then. So the
    # equality with the offline loop is asked only of a run without one; what must hold
    # whatever the load is that of every lockstep run (run_lockstep: one command per tick,
    # every tick from its samples), IPOPT in charge, and the bike brought back.
    duration = 2.0
    run = run_lockstep(tmp_path, ros_node, 'nmpc', 'ideal', 3.0, duration,
                       controller_params={'nmpc_solver': 'ipopt'}, label='nmpc/ipopt')
    diag = run.controller_diag()
    assert diag['nmpc_solver'] == 'ipopt', diag
    late = run.t_s >= duration - 0.5
    assert np.abs(run.tilt_deg[late]).max() < 0.5, np.abs(run.tilt_deg[late]).max()
    if diag.get('fallback_ticks', '0') == '0':
        assert_equals_offline_loop(run, 'nmpc', 'ipopt', 3.0, duration)


# --- switching while the loop runs --------------------------------------------------------------

def replay(name: str, estimates, start: int, last_voltage: float) -> list[float]:
    """The commands strategy ``name`` gives from tick ``start`` on, started bumpless there."""
    strategy = make_strategy(name, StrategyConfig())
    strategy.reset(estimates[start][1], last_voltage)
    return [strategy.compute(x).voltage for _, x in estimates[start:]]


@pytest.mark.parametrize('before,after', [('lqr', 'nmpc'), ('lqr', 'lmpc'), ('nmpc', 'lqr'),
                                          ('lmpc', 'nmpc')])
def test_switching_mid_run_is_bumpless(tmp_path, ros_node, before, after):
    switched = []

    def during(obs, loop):
        if switched or obs.t_s() < RELEASE_S + 0.5:
            return
        # Freeze simulated time (the plant), let every tick so far reach the test, switch
        # through the parameter service, go on: the switch is at the next tick.
        loop.pause('plant')
        counts = []

        def quiet():  # (the plant may be frozen before the /clock of its last samples)
            counts.append((len(obs.truth), len(obs.voltages), len(obs.estimates)))
            return (len(counts) > 10 and len(set(counts[-10:])) == 1
                    and len(obs.voltages) == len(obs.estimates))
        ros_node.spin_until(quiet, timeout=WAIT_S, what='the ticks before the pause')
        t_p = obs.estimates[-1][0]  # the last tick computed before the switch
        result = set_parameter(ros_node, 'strategy', after)
        loop.resume('plant')
        switched.append((result, t_p))

    # 5 s: the switch is at 0.5 s of the test's view of the run, which can lag the loop by
    # more than a second of simulated time on a loaded machine (with 2 s, the plant had
    # ended before the test paused it, and there was no tick left after the switch).
    run = run_lockstep(tmp_path, ros_node, before, 'ideal', 2.0, 5.0, during=during,
                       label=f'switch {before}->{after}')
    assert switched and switched[0][1] < run.estimates[-1][0], (
        f'the switch came after the last tick: {switched}')
    assert switched and switched[0][0].successful, switched
    est, volts = run.estimates, run.voltages
    # Ideal sensing: the state used at t_k is the true state at t_k.
    np.testing.assert_array_equal(np.array([x for _, x in est]), run.truth)
    k = [t for t, _ in est].index(switched[0][1]) + 1
    # Up to the switch: the first strategy's commands, from the start.
    np.testing.assert_allclose(volts[:k], replay(before, est, 0, 0.0)[:k], rtol=0, atol=1e-9)
    # From the switch on: exactly what the new strategy commands from the measured state and
    # the last voltage (bumpless start), and then with its own warm start.
    np.testing.assert_allclose(volts[k:], replay(after, est, k, volts[k - 1]), rtol=0,
                               atol=1e-9)
    assert run.controller_diag()[contract.DIAG_KEY_STRATEGY] == after
    assert np.abs(run.tilt_deg[-50:]).max() < SETTLED_DEG


# --- push, determinism, speed -------------------------------------------------------------------

PUSH_TORQUE_NM = 4.0   # over push_duration_s = 0.1 s: a kick of about 0.14 rad/s
PUSH_AT_S = 1.5        # after t_0


@pytest.mark.parametrize('strategy', STRATEGIES)
def test_push_is_recovered(tmp_path, ros_node, strategy):
    pub = ros_node.node.create_publisher(type(convert.push_msg(0.0)),
                                         contract.DISTURBANCE_TOPIC, contract.STREAM_QOS)

    def received(obs):
        return any('simulated plant' in k and v.get('pushes_received') == '1'
                   for k, v in obs.diagnostics.items())

    def push(obs):  # before t_0, stamped with the simulated time it must start at
        ros_node.spin_until(lambda: pub.get_subscription_count() >= 1, timeout=WAIT_S,
                            what='the plant subscribed to the push topic')
        # The writer sees the match a moment before the plant's reader does, and a sample
        # sent in between is dropped (seen once in ~30 runs): send again until the plant's
        # /diagnostics (every second) count it. The run's last report says it came once.
        for _ in range(3):
            pub.publish(convert.push_msg(PUSH_TORQUE_NM,
                                         convert.s_to_ns(RELEASE_S + PUSH_AT_S)))
            if ros_node.wait(lambda: received(obs), timeout=5.0):
                return
        raise AssertionError('the plant did not count the push in /diagnostics')

    run = run_lockstep(tmp_path, ros_node, strategy, 'ideal', 0.0, 4.0, plant_ready=push,
                       label=f'push {strategy}')
    assert run.plant_diag()['pushes_received'] == '1', run.plant_diag()
    tilt = np.abs(run.tilt_deg)
    assert tilt[run.t_s < PUSH_AT_S].max() == 0.0
    peak = tilt[run.t_s >= PUSH_AT_S].max()
    assert peak > 0.5, f'the push did not move the bike (peak {peak:.3f}°)'
    assert tilt[run.t_s >= 3.5].max() < SETTLED_DEG, (peak, tilt[run.t_s >= 3.5].max())


def test_two_lockstep_runs_are_identical(tmp_path, tmp_path_factory, ros_node):
    # IMU sensing: the sensor noise (seeded), the filter and the NMPC's warm starts all
    # take part.
    runs = [cached_run(tmp_path_factory, ros_node, 'nmpc', 'imu', 2.0, 3.0),
            run_lockstep(tmp_path, ros_node, 'nmpc', 'imu', 2.0, 3.0, label='nmpc/imu/2deg again')]
    np.testing.assert_array_equal(runs[0].truth_t_ns, runs[1].truth_t_ns)
    np.testing.assert_array_equal(runs[0].truth, runs[1].truth)
    np.testing.assert_array_equal(runs[0].voltages, runs[1].voltages)


@pytest.mark.parametrize('strategy', STRATEGIES)
def test_lockstep_is_faster_than_real_time(tmp_path_factory, ros_node, strategy):
    # Lockstep waits for nothing but the loop itself, so it runs faster than real time
    # whenever the loop needs less than one CPU second per simulated second. That ratio is
    # asserted: CPU time of the three processes over the run, which other load on the
    # machine changes little (3-4 idle, 2 with two suites and two busy loops on 2 cores:
    # timers and DDS heartbeats cost CPU per wall second). The wall-clock ratio changes
    # with load (0.3x was seen): it is printed at the end of the session, and measured by
    # `make bench`.
    run = cached_run(tmp_path_factory, ros_node, strategy, 'ideal', 1.0, 3.0)
    # (Measured from the first to the last state/true the test took while the plant ran:
    # the test cannot lag the loop by more than the writers' depth, 1 s of samples.)
    assert run.cpu_sim_s >= 1.0, run.cpu_sim_s
    assert run.cpu_sim_s / run.cpu_s > 1.0, (run.cpu_sim_s, run.cpu_s, run.sim_s / run.wall_s)


# --- realtime ----------------------------------------------------------------------------------

def test_realtime_balances_while_switching_strategies(tmp_path, ros_node):
    obs = Observer(ros_node)
    loop = prepare_loop('realtime', 'ideal', 'lqr', 2.0, 0.0, log_dir=tmp_path)
    try:
        loop.start('controller')
        ros_node.spin_until(lambda: ros_node.node.count_publishers(contract.VOLTAGE_TOPIC) >= 1,
                            timeout=WAIT_S, what='the controller')
        loop.start('plant')
        ros_node.spin_until(lambda: len(obs.truth) >= 10, timeout=WAIT_S, what='the plant')
        def in_charge(name):
            """The controller runs ``name``: applied, or replaced by the LQR fallback because
            its solves overran their wall-clock budget (realtime on a loaded machine: the
            supervisor's job, not a fault of the switch; a failed solve does not count)."""
            v = next((v for k, v in obs.diagnostics.items() if 'control loop' in k), {})
            return (v.get('selected_strategy') == name
                    and (v.get(contract.DIAG_KEY_STRATEGY) == name
                         or (v.get('fallback') == 'true'
                             and int(v.get(f'strategy_failure:{name}:overrun', 0)) > 0
                             and int(v.get(f'strategy_failure:{name}:failed', 0)) == 0)))

        for name in ('nmpc', 'lmpc', 'lqr'):
            ros_node.spin_for(1.0)
            result = set_parameter(ros_node, 'strategy', name)
            assert result.successful, result.reason
            assert ros_node.wait(lambda n=name: in_charge(n), timeout=WAIT_S), (
                f'{name} not in charge: {obs.diagnostics}')
        refused = set_parameter(ros_node, 'strategy', 'foo')
        assert not refused.successful and 'lqr' in refused.reason and 'foo' in refused.reason
        assert get_parameter(ros_node, 'strategy') == 'lqr'
        ros_node.spin_for(1.0)
    finally:
        codes = loop.stop()
        logs = '\n'.join(f'--- {n} ---\n{loop.log_text(n)[-3000:]}' for n in loop.processes)
    assert all(c == 0 for c in codes.values()), f'{codes}\n{logs}'
    tilt = np.degrees(np.array([x[0] for _, x in obs.truth]))
    assert np.abs(tilt).max() < 3.0, f'max |tilt| {np.abs(tilt).max():.2f}°\n{logs}'
    assert np.abs(tilt[-100:]).max() < 0.5, f'end |tilt| {np.abs(tilt[-100:]).max():.2f}°'

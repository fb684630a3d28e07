"""The simulated plant: ``ros2 run rwbike_plant sim`` (node ``plant``).

It integrates the nonlinear model (:mod:`rwbike_plant.plant_core`) and publishes what the
robot's sensors would: ``imu/data_raw`` (:mod:`rwbike_plant.sensors`),
``wheel/joint_states`` (the encoder), ``state/true`` (ground truth) and ``/diagnostics``;
it applies ``motor/voltage_cmd`` (clipped to ``supply_voltage_v``, zero-order hold) and
pushes from ``disturbance/push`` (``convert.push_msg``: ``torque.x`` in N m, starting at the
header stamp or on receipt, lasting ``push_duration_s``).

``mode:=realtime`` (default): the model follows the wall clock; a steady timer at the IMU
rate integrates the elapsed time, a command is applied from its receipt, and the command
watchdog (:class:`rwbike_plant.watchdog.CommandWatchdog`) applies 0 V from the instant no
command has come for ``command_timeout_s`` (default 0.1 s) until the next one; the
diagnostics say so (``watchdog_active``, the plant-clock times ``last_command_time_s`` and
``watchdog_tripped_at_s``). With
``hold_until_controller:=true`` the bike is held still at its initial state until the
controller is on the graph (as in lockstep, ``wait_for``), then let go: without it, a bike
started tilted falls before the controller has even been discovered.

``mode:=lockstep``: the plant owns time and publishes ``/clock`` (docs/architecture.md): it
waits for the controller on the graph (``wait_for``), publishes the samples stamped ``t_k``
then ``/clock = t_k``, waits for one voltage command (re-publishing ``/clock`` every 50 ms of
wall time), integrates the period publishing the samples inside it (each followed by its
``/clock``), and repeats; ``duration_s > 0`` ends the run cleanly after that much simulated
time. Every stream has a sample at each period boundary. A push in lockstep starts at the
period integrated next (or at its stamp, if later).

The ``~/reset`` service (``std_srvs/Trigger``) puts the bike back into its initial state
(``initial_*`` parameters) at the current time, as a hand setting it upright: time goes on,
pending pushes are dropped. In lockstep it takes effect from the period integrated next.

Design: everything runs in callbacks of one single-threaded executor on the main thread —
steady-clock timers (immune to ``use_sim_time``: the plant drives sim time, it must not wait
on it) and the command subscription, which integrates a period when the command arrives.
Nothing blocks, so a stop request is served at once. Ctrl-C and SIGTERM go through
:mod:`rwbike_msgs_py.shutdown`: rclpy 7.1's own handlers (installed for both signals) shut
the context down from another thread and break a callback that is publishing at that
moment; here a signal completes the future ``main`` spins on, between callbacks, and the
process exits with status 0.

Parameters are declared with descriptors (``ros2 param describe plant <name>``). Read-only
at run time: ``mode``, ``preset``, the initial state, the rates, the physics step, the
lockstep timing, ``duration_s``, ``noise_seed``, ``encoder_counts_per_rev``, ``wait_for``,
``hold_until_controller`` and ``diagnostics_period_s``. Changeable at run time (validated
first, applied from the next integration step): the model parameters,
``supply_voltage_v``, ``push_duration_s``, ``command_timeout_s`` and the IMU's height, bias
and noise.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from rwbike_msgs_py import contract, convert, params, shutdown
from rwbike_plant import model, sensors
from rwbike_plant.plant_core import (
    LockstepPlant,
    PlantCore,
    RealtimePlant,
    Samples,
)

MODES = ('realtime', 'lockstep')
#: Which sensor topics need a matched subscriber before a lockstep run starts (besides a
#: publisher on motor/voltage_cmd): ``ideal`` state/true; ``imu`` imu/data_raw and
#: wheel/joint_states, and imu/data with a publisher and a subscriber on the graph (the
#: filter and the controller); ``auto`` either of the two.
WAIT_FOR = ('auto', 'ideal', 'imu')
#: Wall time between re-published /clock messages while a lockstep period waits (s).
CLOCK_REPUBLISH_S = 0.05
#: Once the controller is matched, wait this long (wall) before t_0, so the first samples
#: find every link connected: the plant sees only its own matches, and the links between
#: the other nodes (filter -> controller) may take a few hundred ms more to match under
#: load (a t_0 sample lost there stalls the controller's first tick).
SETTLE_S = 1.0
#: At the end of a run, wait at most this long (wall) for subscribers to acknowledge.
FINAL_LINGER_S = 0.5
#: In realtime, a longer stall of the process is skipped over rather than integrated.
MAX_CATCH_UP_S = 0.5

_MODEL_FIELDS = [f.name for f in dataclasses.fields(model.BikeParameters)]
_MODEL_DOC = {
    'bike_mass_kg': 'm1, mass of the bicycle (kg)',
    'wheel_mass_kg': 'm2, mass of the reaction wheel (kg)',
    'bike_com_height_m': 'L1, height of the bicycle centre of mass (m)',
    'wheel_com_height_m': 'L2, height of the reaction wheel centre of mass (m)',
    'bike_inertia_kgm2': 'I1, bicycle inertia about its centre of mass (kg m^2)',
    'wheel_inertia_kgm2': 'I2, reaction wheel inertia about its axle (kg m^2)',
    'motor_resistance_ohm': 'R_m, motor armature resistance (ohm)',
    'torque_constant_nm_per_a': 'K_t, motor torque constant (N m/A)',
    'back_emf_constant_vs_per_rad': 'K_e, motor back-EMF constant (V s/rad)',
    'gear_ratio': 'N_g, gear ratio between motor and wheel',
    'gravity_m_s2': 'g, gravitational acceleration (m/s^2)',
    'pivot_inertia_kgm2': 'a = m1 L1^2 + m2 L2^2 + I1 used by the model (kg m^2); '
                          '0 = computed from the masses (the paper preset sets 2.7635)',
}


def bike_parameters(values: dict) -> model.BikeParameters:
    """``BikeParameters`` from the node's parameter values (pivot inertia 0 = computed).

    Raises
    ------
    ValueError
        If a value is not allowed (the message names it).
    """
    fields = {name: values[name] for name in _MODEL_FIELDS}
    if fields['pivot_inertia_kgm2'] == 0.0:
        fields['pivot_inertia_kgm2'] = None
    return model.BikeParameters(**fields)


class PlantNode(Node):
    """The simulated plant node (see the module docstring)."""

    def __init__(self):
        super().__init__(contract.PLANT_NODE)
        self._declare_parameters()
        p = params.rules(self).values()
        self.mode = p['mode']
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)

        rng = np.random.default_rng(p['noise_seed'])
        imu = sensors.ImuModel(p['imu_height_m'], p['gravity_m_s2'], p['gyro_bias_rad_s'],
                               p['gyro_noise_std_rad_s'], p['accel_noise_std_m_s2'], rng)
        encoder = sensors.EncoderModel(p['encoder_counts_per_rev'],
                                       nominal_period_s=1.0 / p['encoder_rate_hz'])
        x0 = [math.radians(p['initial_tilt_deg']), p['initial_tilt_rate_rad_s'],
              p['initial_wheel_angle_rad'], p['initial_wheel_speed_rad_s']]
        self._initial_state = x0
        self.resets = 0
        if self.mode == 'lockstep':
            start_ns = convert.s_to_ns(p['start_time_s'])
        else:
            start_ns = self.get_clock().now().nanoseconds
        self.core = PlantCore(
            bike_parameters(p), x0, start_ns, imu=imu, encoder=encoder,
            rates_hz={'imu': p['imu_rate_hz'], 'encoder': p['encoder_rate_hz'],
                      'truth': p['truth_rate_hz']},
            physics_step_s=p['physics_step_s'], voltage_limit_v=p['supply_voltage_v'],
            push_duration_s=p['push_duration_s'])
        if self.mode == 'lockstep':
            self.lockstep = LockstepPlant(self.core, p['control_period_s'], p['duration_s'])
            self.realtime = None
        else:
            self.lockstep = None
            self.realtime = RealtimePlant(self.core, p['command_timeout_s'], MAX_CATCH_UP_S,
                                          p['duration_s'])
        self._accel_var = p['accel_noise_std_m_s2'] ** 2
        self._gyro_var = p['gyro_noise_std_rad_s'] ** 2
        self._wait_for = p['wait_for']

        qos = contract.STREAM_QOS
        self._imu_pub = self.create_publisher(Imu, contract.IMU_RAW_TOPIC, qos)
        self._wheel_pub = self.create_publisher(JointState, contract.WHEEL_TOPIC, qos)
        self._truth_pub = self.create_publisher(JointState, contract.TRUE_STATE_TOPIC, qos)
        self._diag_pub = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS_TOPIC,
                                               contract.DIAGNOSTICS_QOS)
        self._clock_pub = (self.create_publisher(ClockMsg, contract.CLOCK_TOPIC,
                                                 contract.CLOCK_QOS)
                           if self.mode == 'lockstep' else None)
        self._voltage_sub = self.create_subscription(Float64, contract.VOLTAGE_TOPIC,
                                                     self._on_voltage, contract.COMMAND_QOS)
        self.create_subscription(WrenchStamped, contract.DISTURBANCE_TOPIC, self._on_push,
                                 contract.STREAM_QOS)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.add_post_set_parameters_callback(self._apply_parameters)

        #: Done when a run with ``duration_s > 0`` is over; ``main`` spins until then.
        self.finished = Future()
        # Realtime with hold_until_controller: the bike is held still (a hand on it) until
        # the controller is on the graph, then let go.
        self._hold = self.mode == 'realtime' and p['hold_until_controller']
        self._duration_s = p['duration_s']
        self.phase = ('waiting for controller' if self.mode == 'lockstep' or self._hold
                      else 'running')
        self.commands_ignored = 0
        self._matched_since: float | None = None
        self._clock_ns: int | None = None
        self._last_clock_wall = 0.0
        self._diag_last = (time.monotonic(), self.core.t_ns)
        self._rtf = math.nan

        if self.mode == 'lockstep':
            self.create_timer(CLOCK_REPUBLISH_S, self._on_lockstep_timer, clock=self._steady)
        else:
            if not self._hold:
                self._publish(self.realtime.start())
            self.create_timer(1.0 / p['imu_rate_hz'], self._on_realtime_timer,
                              clock=self._steady)
        self.create_timer(p['diagnostics_period_s'], self._publish_diagnostics,
                          clock=self._steady)
        self.get_logger().info(
            f'plant: {self.mode}, preset {p["preset"]}, tilt {p["initial_tilt_deg"]:g} deg, '
            f'IMU {p["imu_rate_hz"]:g} Hz, encoder {p["encoder_rate_hz"]:g} Hz'
            + (f', period {p["control_period_s"]:g} s from t = {p["start_time_s"]:g} s'
               if self.mode == 'lockstep' else ''))

    # --- parameters -------------------------------------------------------------------------

    def _declare_parameters(self) -> None:
        r = params.rules(self)
        positive = {'range': (0.0, None), 'min_exclusive': True}
        r.declare('mode', 'realtime', 'realtime: follow the wall clock; lockstep: own the '
                  'simulated time, one control period per command (/clock)',
                  choices=MODES, read_only=True)
        name = r.declare('preset', 'paper', 'Model parameter preset (paper: reproduces '
                         'eq. (12); table1: Table 1 as printed); overridden field by field '
                         'by the model parameters', choices=tuple(model.PRESETS),
                         read_only=True)
        base = model.preset(name)
        for field in _MODEL_FIELDS:
            default = getattr(base, field)
            if field == 'pivot_inertia_kgm2':
                r.declare(field, float(default or 0.0), _MODEL_DOC[field], range=(0.0, None))
            else:
                r.declare(field, float(default), _MODEL_DOC[field], **positive)
        r.add_check(lambda v: bike_parameters(v) and None)
        r.declare('initial_tilt_deg', 2.0, 'Initial tilt (deg)', range=(-90.0, 90.0),
                  read_only=True)
        r.declare('initial_tilt_rate_rad_s', 0.0, 'Initial tilt rate (rad/s)',
                  range=(-50.0, 50.0), read_only=True)
        r.declare('initial_wheel_angle_rad', 0.0, 'Initial wheel angle (rad)',
                  range=(-1e6, 1e6), read_only=True)
        r.declare('initial_wheel_speed_rad_s', 0.0, 'Initial wheel speed (rad/s)',
                  range=(-1e4, 1e4), read_only=True)
        r.declare('physics_step_s', 0.001, 'Largest RK4 step of the integration (s)',
                  range=(0.0, 0.01), min_exclusive=True, read_only=True)
        for stream, rate, what in (('imu', sensors.DEFAULT_IMU_RATE_HZ, 'imu/data_raw'),
                                   ('encoder', sensors.DEFAULT_ENCODER_RATE_HZ,
                                    'wheel/joint_states'),
                                   ('truth', 100.0, 'state/true')):
            r.declare(f'{stream}_rate_hz', rate, f'Sample rate of {what} (Hz); in lockstep '
                      'there is also a sample at every control period boundary',
                      range=(0.0, 10000.0), min_exclusive=True, read_only=True)
        r.declare('control_period_s', 0.01, 'Lockstep: control period (s), one command each',
                  range=(0.0, 1.0), min_exclusive=True, read_only=True)
        r.declare('start_time_s', 1.0, 'Lockstep: simulated time of the first period (s)',
                  range=(0.0, 1e6), read_only=True)
        r.declare('duration_s', 0.0, 'Stop cleanly after this much simulated time (s); '
                  '0 = run until stopped', range=(0.0, 1e6), read_only=True)
        r.declare('command_timeout_s', 0.1, 'Realtime watchdog: 0 V when no command came for '
                  'this long (s); 0 = off. (Lockstep waits for the command instead.)',
                  range=(0.0, 10.0))
        r.declare('supply_voltage_v', 12.0, 'Motor supply: commands are clipped to ± this (V)',
                  range=(0.0, 100.0), min_exclusive=True)
        r.declare('push_duration_s', 0.1, 'How long a push on disturbance/push lasts (s)',
                  range=(0.0, 10.0), min_exclusive=True)
        r.declare('imu_height_m', sensors.DEFAULT_IMU_HEIGHT_M,
                  'Height of the IMU above the ground line (m)', range=(0.0, 2.0))
        r.declare('gyro_bias_rad_s', sensors.DEFAULT_GYRO_BIAS_RAD_S,
                  'Constant bias of the gyro x axis (rad/s)', range=(-1.0, 1.0))
        r.declare('gyro_noise_std_rad_s', sensors.DEFAULT_GYRO_NOISE_STD_RAD_S,
                  'White noise on each gyro axis, standard deviation (rad/s)',
                  range=(0.0, 1.0))
        r.declare('accel_noise_std_m_s2', sensors.DEFAULT_ACCEL_NOISE_STD_M_S2,
                  'White noise on each accelerometer axis, standard deviation (m/s^2)',
                  range=(0.0, 10.0))
        r.declare('noise_seed', 0, 'Seed of the sensor noise (same seed, same noise)',
                  range=(0, 2 ** 31 - 1), read_only=True)
        r.declare('encoder_counts_per_rev', sensors.DEFAULT_ENCODER_COUNTS_PER_REV,
                  'Encoder counts per wheel revolution (64 per motor rev x 25:1 gear)',
                  range=(1, 10_000_000), read_only=True)
        r.declare('wait_for', 'auto', 'Lockstep: sensor subscribers needed before t_0 '
                  '(ideal: state/true; imu: imu/data_raw and wheel/joint_states, and '
                  'imu/data on the graph; auto: either), besides a motor/voltage_cmd '
                  'publisher',
                  choices=WAIT_FOR, read_only=True)
        r.declare('diagnostics_period_s', 1.0, 'Period of /diagnostics (wall clock, s)',
                  range=(0.05, 60.0), read_only=True)
        r.declare('hold_until_controller', False, 'Realtime: hold the bike still at its '
                  'initial state (as a hand would, no samples published) until the '
                  'controller is on the graph (wait_for), then let go; duration_s counts from '
                  'then and skipped_s includes the hold', read_only=True)

    def _apply_parameters(self, changed) -> None:
        values = params.changed(changed)
        if not hasattr(self, 'core'):  # declaration time: the constructor reads them
            return
        if set(values) & set(_MODEL_FIELDS):
            self.core.params = bike_parameters(params.rules(self).values())
        imu = self.core.imu
        for name in ('imu_height_m', 'gyro_bias_rad_s', 'gyro_noise_std_rad_s',
                     'accel_noise_std_m_s2'):
            if name in values:
                setattr(imu, name, float(values[name]))
        if 'gravity_m_s2' in values:
            imu.gravity_m_s2 = float(values['gravity_m_s2'])
        self._accel_var = imu.accel_noise_std_m_s2 ** 2
        self._gyro_var = imu.gyro_noise_std_rad_s ** 2
        if 'supply_voltage_v' in values:
            self.core.voltage_limit_v = float(values['supply_voltage_v'])
        if 'push_duration_s' in values:
            self.core.push_duration_s = float(values['push_duration_s'])
        if 'command_timeout_s' in values and self.realtime is not None:
            self.realtime.command_timeout_s = float(values['command_timeout_s'])
        self.get_logger().info(f'parameters changed: {values}')

    # --- publishing -------------------------------------------------------------------------

    def _publish(self, samples: Samples) -> None:
        t = samples.stamp_ns
        if samples.imu is not None:
            self._imu_pub.publish(convert.raw_imu(
                samples.imu.accel, samples.imu.gyro, t, contract.IMU_FRAME,
                accel_variance=self._accel_var, gyro_variance=self._gyro_var))
        if samples.encoder is not None:
            self._wheel_pub.publish(convert.wheel_to_joint_state(
                samples.encoder.angle, samples.encoder.speed, t))
        if samples.truth is not None:
            self._truth_pub.publish(convert.state_to_joint_state(samples.truth, t))
        if self._clock_pub is not None:
            self._publish_clock(t)

    def _publish_clock(self, t_ns: int) -> None:
        self._clock_pub.publish(convert.clock_msg(t_ns))
        self._clock_ns = t_ns
        self._last_clock_wall = time.monotonic()

    # --- lockstep ---------------------------------------------------------------------------

    def _controller_present(self) -> bool:
        if self._voltage_sub.get_publisher_count() < 1:
            return False
        ideal = self._truth_pub.get_subscription_count() >= 1
        # imu sensing: the filter takes imu/data_raw, the controller wheel/joint_states, and
        # the filter -> controller link (imu/data) must be on the graph too, else the
        # filtered t_0 sample could be lost.
        imu = (self._imu_pub.get_subscription_count() >= 1
               and self._wheel_pub.get_subscription_count() >= 1
               and self.count_publishers(contract.IMU_TOPIC) >= 1
               and self.count_subscribers(contract.IMU_TOPIC) >= 1)
        return {'ideal': ideal, 'imu': imu, 'auto': ideal or imu}[self._wait_for]

    def _controller_settled(self, now: float) -> bool:
        """Whether the controller has been on the graph for ``SETTLE_S`` (wall clock)."""
        if not self._controller_present():
            self._matched_since = None
            return False
        if self._matched_since is None:
            self._matched_since = now
        return now - self._matched_since >= SETTLE_S

    def _on_lockstep_timer(self) -> None:
        now = time.monotonic()
        if self.phase == 'waiting for controller':
            if self._controller_settled(now):
                self.phase = 'running'
                self._publish(self.lockstep.start())
        elif self.phase == 'running' and now - self._last_clock_wall >= CLOCK_REPUBLISH_S:
            self._publish_clock(self._clock_ns)

    def _step_lockstep(self, voltage: float) -> None:
        if self.phase != 'running':
            self.commands_ignored += 1  # before t_0 or after the end: not an answer
            return
        try:
            samples = self.lockstep.step(voltage)
        except ValueError as err:
            self.get_logger().warning(f'command refused: {err}', throttle_duration_sec=1.0)
            return
        for s in samples:
            self._publish(s)
        if self.lockstep.finished:
            self._finish()

    # --- realtime ---------------------------------------------------------------------------

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_realtime_timer(self) -> None:
        if self.phase == 'waiting for controller' and self._controller_settled(time.monotonic()):
            # Let go of the held bike: time restarts now, from the initial state.
            self.core.skip_to(self._now_ns())
            self.realtime = RealtimePlant(self.core, self.realtime.command_timeout_s,
                                          MAX_CATCH_UP_S, self._duration_s)
            self.phase = 'running'
            self._publish(self.realtime.start())
        if self.phase != 'running':
            return
        for s in self.realtime.tick(self._now_ns()):
            self._publish(s)
        if self.realtime.finished:
            self._finish()

    # --- inputs -----------------------------------------------------------------------------

    def _on_voltage(self, msg: Float64) -> None:
        if self.lockstep is not None:
            self._step_lockstep(msg.data)
            return
        if self.phase != 'running':
            self.commands_ignored += 1
            return
        rejected = self.core.counters.commands_rejected
        for s in self.realtime.command(msg.data, self._now_ns()):
            self._publish(s)
        if self.core.counters.commands_rejected > rejected:
            self.get_logger().warning(f'command refused: {self.core.counters.last_rejection}',
                                      throttle_duration_sec=1.0)

    def _on_reset(self, request, response):
        """``~/reset``: the initial state from now on (time goes on)."""
        if self.phase == 'finished':
            response.success, response.message = False, 'refused: the run is over'
            return response
        if self.realtime is not None and self.phase == 'running':
            for s in self.realtime.tick(self._now_ns()):
                self._publish(s)
        self.core.reset_state(self._initial_state)
        self.resets += 1
        tilt_deg = math.degrees(self._initial_state[0])
        response.success = True
        response.message = (f'reset to the initial state (tilt {tilt_deg:g} deg) at t = '
                            f'{self.core.t_ns * 1e-9:.3f} s')
        self.get_logger().info(response.message)
        return response

    def _on_push(self, msg: WrenchStamped) -> None:
        try:
            torque, start = convert.push_from_msg(msg)
        except ValueError as err:
            self.core.counters.pushes_received += 1
            self.core.counters.pushes_rejected += 1
            self.core.counters.last_rejection = str(err)
            self.get_logger().warning(f'push refused: {err}', throttle_duration_sec=1.0)
            return
        if self.realtime is not None:
            for s in self.realtime.push(torque, start, self._now_ns()):
                self._publish(s)
        else:
            self.core.push(torque, start)
        self.get_logger().info(f'push of {torque:g} N m at t = '
                               f'{max(start or 0, self.core.t_ns) * 1e-9:.3f} s')

    # --- end and diagnostics ----------------------------------------------------------------

    def _finish(self) -> None:
        self.phase = 'finished'
        self._publish_diagnostics()
        # Let the last samples reach their (reliable) subscribers before the process ends.
        # Acknowledgements may only come with the writer's next heartbeat, so the wait is
        # bounded as a whole: the data itself has been sent by then.
        deadline = time.monotonic() + FINAL_LINGER_S
        for pub in (self._truth_pub, self._wheel_pub, self._imu_pub, self._diag_pub):
            left = deadline - time.monotonic()
            if left <= 0 or not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                break
        t0 = (self.lockstep or self.realtime).t0_ns
        self.get_logger().info(f'finished at t = {self.core.t_ns * 1e-9:.3f} s '
                               f'({(self.core.t_ns - t0) * 1e-9:.3f} s simulated)')
        self.finished.set_result(True)

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        wall0, sim0 = self._diag_last
        if now > wall0:
            self._rtf = (self.core.t_ns - sim0) * 1e-9 / (now - wall0)
        self._diag_last = (now, self.core.t_ns)
        c = self.core.counters
        x = self.core.state
        status = self.realtime.watchdog_status() if self.realtime is not None else None
        watchdog = self.realtime is not None and self.realtime.watchdog_active
        level, message = 'OK', self.phase
        if self.mode == 'lockstep' and self.phase == 'running':
            message = f'running, waiting for the command at t = {self.core.t_ns * 1e-9:.3f} s'
        if watchdog and status.tripped:
            level = 'WARN'
            message = status.message
        elif watchdog:
            message = 'running, no command yet (0 V applied)'
        values = {
            'mode': self.mode, 'phase': self.phase,
            # Full precision as text (in realtime this is the wall clock's epoch time).
            'sim_time_s': f'{self.core.t_ns * 1e-9:.6f}',
            'elapsed_s': (self.core.t_ns - (self.lockstep or self.realtime).t0_ns) * 1e-9,
            'real_time_factor': self._rtf,
            'commands_received': c.commands_received, 'commands_rejected': c.commands_rejected,
            'commands_ignored': self.commands_ignored,
            'commanded_voltage_v': self.core.commanded_v,
            'applied_voltage_v': self.core.applied_v,
            'watchdog_active': watchdog, 'watchdog_trips': c.watchdog_trips,
            'pushes_received': c.pushes_received, 'pushes_rejected': c.pushes_rejected,
            'disturbance_torque_nm': self.core.disturbance_nm(),
            'skipped_s': c.skipped_s, 'last_rejection': c.last_rejection,
            'tilt_rad': x[0], 'tilt_rate_rad_s': x[1], 'wheel_angle_rad': x[2],
            'wheel_speed_rad_s': x[3],
        }
        if self.lockstep is not None:
            values['period'] = self.lockstep.k
        else:
            wd = status.values()
            values.update({k: wd[k] for k in ('watchdog_timeout_s', 'command_age_s',
                                              'last_command_time_s', 'watchdog_tripped_at_s')})
        values['resets'] = self.resets
        diag = convert.diagnostic_status(f'{self.get_name()}: simulated plant', 'rwbike_sim',
                                         level, message, values)
        array = DiagnosticArray(status=[diag])
        array.header.stamp = convert.ns_to_stamp(self.core.t_ns)
        self._diag_pub.publish(array)


def main(args=None):
    """Entry point of ``ros2 run rwbike_plant sim``; returns the exit status."""
    shutdown.init(args)  # rclpy without its signal handlers: see rwbike_msgs_py.shutdown
    node = None
    try:
        try:
            node = PlantNode()
        except ValueError as err:  # a refused start-up parameter: say which, no traceback
            get_logger(contract.PLANT_NODE).fatal(str(err))
            return 2
        rclpy.spin_until_future_complete(node, shutdown.stop_on_signals(node, node.finished))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

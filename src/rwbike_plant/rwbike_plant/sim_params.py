"""The simulated plant's parameters: names, defaults, descriptors (``docs/nodes.md``).

Declared through :mod:`rwbike_msgs_py.params`; :func:`bike_parameters` turns the model
parameters into :class:`rwbike_plant.model.BikeParameters` (and is the cross-check that
refuses a set that does not make a model).
"""

from __future__ import annotations

import dataclasses

from rwbike_msgs_py import contract
from rwbike_msgs_py.params import ParameterRules
from rwbike_plant import model, sensors
from rwbike_plant.hold import DEFAULT_MIN_HOLD_S

MODES = ('realtime', 'lockstep')
#: Which sensor topics need a matched subscriber before a lockstep run starts (besides a
#: publisher on motor/voltage_cmd): ``ideal`` state/true; ``imu`` imu/data_raw and
#: wheel/joint_states, and imu/data with a publisher and a subscriber on the graph (the
#: filter and the controller); ``auto`` either of the two.
WAIT_FOR = ('auto', 'ideal', 'imu')

MODEL_FIELDS = [f.name for f in dataclasses.fields(model.BikeParameters)]
MODEL_DOC = {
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
    fields = {name: values[name] for name in MODEL_FIELDS}
    if fields['pivot_inertia_kgm2'] == 0.0:
        fields['pivot_inertia_kgm2'] = None
    return model.BikeParameters(**fields)


def declare(r: ParameterRules) -> None:
    """Declare every parameter of the plant node on ``r`` (its ``params.rules``)."""
    positive = {'range': (0.0, None), 'min_exclusive': True}
    r.declare('mode', 'realtime', 'realtime: follow the wall clock; lockstep: own the '
              'simulated time, one control period per command (/clock)',
              choices=MODES, read_only=True)
    name = r.declare('preset', 'paper', 'Model parameter preset (paper: reproduces '
                     'eq. (12); table1: Table 1 as printed); overridden field by field '
                     'by the model parameters', choices=tuple(model.PRESETS),
                     read_only=True)
    base = model.preset(name)
    for field in MODEL_FIELDS:
        default = getattr(base, field)
        if field == 'pivot_inertia_kgm2':
            r.declare(field, float(default or 0.0), MODEL_DOC[field], range=(0.0, None))
        else:
            r.declare(field, float(default), MODEL_DOC[field], **positive)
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
    r.declare(contract.CONTROL_PERIOD_PARAM, contract.CONTROL_PERIOD_S, 'Lockstep: control '
              'period δ (s), one command each. The same parameter as the controller\'s: '
              'before the first period the plant checks that the controller has the same '
              'value, and does not start otherwise', range=contract.CONTROL_PERIOD_RANGE_S,
              min_exclusive=True, read_only=True)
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
    r.declare('noise_from_release', False, 'Restart the IMU noise from a stream of its seed '
              'when the bike is let go: the same seed gives the same noise after the release '
              'however long the hold took (paired realtime comparisons)', read_only=True)
    r.declare('encoder_counts_per_rev', sensors.DEFAULT_ENCODER_COUNTS_PER_REV,
              'Encoder counts per wheel revolution (64 per motor rev x 25:1 gear)',
              range=(1, 10_000_000), read_only=True)
    r.declare('wait_for', 'auto', 'Lockstep: sensor subscribers needed before the first '
              'period (ideal: state/true; imu: imu/data_raw and wheel/joint_states, and '
              'imu/data on the graph; auto: either), besides a motor/voltage_cmd '
              'publisher',
              choices=WAIT_FOR, read_only=True)
    r.declare('diagnostics_period_s', 1.0, 'Period of /diagnostics (wall clock, s)',
              range=(0.05, 60.0), read_only=True)
    r.declare('hold_until_controller', True, 'Hold the bike still at its initial state '
              '(a hand on it; the samples of a bike at rest are published, time goes on) '
              'until the controller is ready (controller/ready true, then a command) and '
              'for at least min_hold_s, then let go; duration_s counts from then. false: '
              'let go at once', read_only=True)
    r.declare('min_hold_s', DEFAULT_MIN_HOLD_S, 'Shortest hold (s): the IMU filter '
              'calibrates meanwhile (1 s); lockstep lets go at start_time_s + min_hold_s '
              'when the controller is ready by then', range=(0.0, 3600.0),
              read_only=True)

"""The IMU filter: ``ros2 run rwbike_imu complementary_filter`` (node ``imu_filter``).

Subscribes ``imu/data_raw`` and publishes ``imu/data`` (``convert.roll_imu``: orientation =
roll θ about x, angular velocity = bias-corrected gyro x) with the input's stamp and frame,
one output per accepted input. The algorithm is :mod:`rwbike_imu.complementary`.

- Samples are refused — counted by reason in ``/diagnostics``, nothing published, the node
  keeps running — when they are not finite, beyond the sensor's range, not after the
  previous stamp, unusable to initialise from, or in another frame than
  ``expected_frame_id`` (default ``imu_link``; empty accepts any frame).
- A stamp more than ``stamp_reset_s`` (default 1 s) before the previous one is a restart of
  time (a bag replayed with ``--loop``): the filter resets and starts again from that
  sample (``resets`` in ``/diagnostics``, logged once per reset).
- Nothing non-finite is ever published: an estimate that is not finite (the core rules it
  out for accepted samples; this is the last guard) is dropped and counted
  (``dropped_non_finite_output``).
- The start-up calibration (``calibration_duration_s``, default 1 s, on a robot held
  still: the simulated plant holds the bike until the controller is ready) learns the gyro
  bias; on a moving robot a window is refused and the next one starts (each refusal
  logged with its reason), so the calibration never finishes on a moving robot. Meanwhile
  the filter publishes its running estimate flagged *not yet valid*
  (``orientation_covariance[0] =`` ``rwbike_msgs_py.convert.CALIBRATING_ROLL_VARIANCE_RAD2``,
  ``convert.imu_estimate_valid``), which the controller does not act on; afterwards the
  variance is ``roll_variance_rad2``. Each change of the calibration (a window refused,
  done) is logged and reported at once on ``/diagnostics`` (``report: change``, stamped
  with the sample's stamp), so a recorded bag has it even when the run is short.
  ``calibration_duration_s:=0`` skips the calibration: the first sample is passed straight
  through (roll from its accelerometer). A filter restarted while the robot balances
  calibrates again: its estimates are not valid meanwhile, so the controller stops driving
  the motor (``not_ready:imu``) until it is done; restarted on purpose under a balancing
  robot it should skip the calibration — see ``docs/nodes.md``.
- Every setting of :class:`rwbike_imu.complementary.FilterConfig` is a parameter of the same
  name, changeable at run time (validated in the on-set callback, applied from the next
  sample, the filter state kept).
"""

from __future__ import annotations

import dataclasses
import math

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import Imu

from rwbike_imu.complementary import (
    REJECT_REASONS,
    ComplementaryFilter,
    FilterConfig,
    RejectedSampleError,
)
from rwbike_msgs_py import contract, convert, entry, params

_DESCRIPTIONS = {
    'time_constant_s': ('Crossover time constant between gyro and accelerometer (s); the '
                        'accelerometer weight per update is dt / (tau + dt)', (0.0, 100.0),
                        True),
    'adaptive_gain': ('Lower the accelerometer weight when |a| departs from g (1 within '
                      '10 %, 0 beyond 20 %)', None, False),
    'gravity_m_s2': ('g (m/s^2)', (0.0, 100.0), True),
    'calibration_duration_s': ('Start-up calibration window at rest (s), repeated until the '
                               'robot is still; 0 = none, the first sample passes straight '
                               'through', (0.0, 60.0), False),
    'initial_gyro_bias_rad_s': ('Gyro x bias assumed until calibrated or tracked (rad/s); '
                                'setting it at run time resets the estimate', (-1.0, 1.0),
                                False),
    'estimate_bias': ('Track the gyro bias while the robot is at rest', None, False),
    'bias_time_constant_s': ('Time constant of the bias tracking (s)', (0.0, 1000.0), True),
    'rest_gyro_threshold_rad_s': ('Rest test: bias-corrected gyro below this (rad/s)',
                                  (0.0, 10.0), True),
    'rest_accel_threshold_m_s2': ('Rest test: | |a| - g | below this (m/s^2)', (0.0, 50.0),
                                  True),
    'rest_duration_s': ('Rest test must hold this long before the bias moves (s)',
                        (0.0, 60.0), False),
    'rest_tilt_drift_rad_s': ('Calibration: the accelerometer tilt may drift by at most this '
                              'rate over a window (rad/s), else the robot moved and the '
                              'window is refused', (0.0, 10.0), True),
    'max_gap_s': ('A longer gap between stamps re-initialises the roll (s)', (0.0, 10.0),
                  True),
    'max_accel_m_s2': ('Readings beyond this (per axis) are absurd and refused (m/s^2)',
                       (0.0, 10000.0), True),
    'max_gyro_rad_s': ('Readings beyond this (per axis) are absurd and refused (rad/s)',
                       (0.0, 1000.0), True),
    'stamp_reset_s': ('A stamp more than this before the previous sample is a restart of '
                      'time (looped replay): the filter resets and starts again from it (s); '
                      'a smaller step back is refused', (0.0, 3600.0), True),
}
_CONFIG_FIELDS = [f.name for f in dataclasses.fields(FilterConfig)]


def _check_roll_variance(value) -> str | None:
    if value < convert.CALIBRATING_ROLL_VARIANCE_RAD2:
        return None
    return (f'must be below {convert.CALIBRATING_ROLL_VARIANCE_RAD2:g} rad^2 (that value and '
            f'above mean "not yet valid"), got {value!r}')


def filter_config(values: dict) -> FilterConfig:
    """``FilterConfig`` from the node's parameter values; ValueError naming a bad value."""
    return FilterConfig(**{name: values[name] for name in _CONFIG_FIELDS})


class FilterNode(Node):
    """The complementary filter node (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__(contract.FILTER_NODE, **kwargs)
        rules = params.rules(self)
        defaults = FilterConfig()
        for name in _CONFIG_FIELDS:
            description, bounds, exclusive = _DESCRIPTIONS[name]
            default = getattr(defaults, name)
            rules.declare(name, float(default) if bounds else bool(default), description,
                          range=bounds, min_exclusive=exclusive)
        rules.add_check(lambda v: filter_config(v) and None)
        rules.declare('expected_frame_id', contract.IMU_FRAME,
                      'Frame the raw samples must be in; other frames are refused (empty: '
                      'accept any)')
        rules.declare('roll_variance_rad2', 1e-4, 'orientation_covariance[0] of imu/data once '
                      f'calibrated (rad^2); below {convert.CALIBRATING_ROLL_VARIANCE_RAD2:g}, '
                      'which means "not yet valid"', range=(0.0, None),
                      check=_check_roll_variance)
        rules.declare('diagnostics_period_s', 1.0, 'Period of /diagnostics (wall clock, s)',
                      range=(0.05, 60.0), read_only=True)
        values = rules.values()
        self.filter = ComplementaryFilter(filter_config(values))
        self.expected_frame_id = values['expected_frame_id']
        self.roll_variance = values['roll_variance_rad2']
        self.wrong_frame = 0
        self.non_finite_output = 0
        self._rejected_at_last_diag = 0

        self._pub = self.create_publisher(Imu, contract.IMU_TOPIC, contract.STREAM_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS_TOPIC,
                                               contract.DIAGNOSTICS_QOS)
        self.create_subscription(Imu, contract.IMU_RAW_TOPIC, self._on_raw, contract.STREAM_QOS)
        self.add_post_set_parameters_callback(self._apply_parameters)
        # Wall clock: diagnostics keep coming while a lockstep simulation waits.
        self.create_timer(values['diagnostics_period_s'], self._publish_diagnostics,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        cfg = self.filter.config
        self.get_logger().info(
            f'complementary filter: tau {cfg.time_constant_s:g} s, calibration '
            f'{cfg.calibration_duration_s:g} s, frame {self.expected_frame_id or "(any)"}')

    def _apply_parameters(self, changed) -> None:
        values = params.changed(changed)
        all_values = params.rules(self).values()
        if set(values) & set(_CONFIG_FIELDS):
            self.filter.config = filter_config(all_values)
        self.expected_frame_id = all_values['expected_frame_id']
        self.roll_variance = all_values['roll_variance_rad2']
        self.get_logger().info(f'parameters changed: {values}')

    @property
    def rejected_total(self) -> int:
        """Samples refused so far, for any reason."""
        return sum(self.filter.rejected.values()) + self.wrong_frame

    def _on_raw(self, msg: Imu) -> None:
        frame = msg.header.frame_id
        if self.expected_frame_id and frame != self.expected_frame_id:
            self.wrong_frame += 1
            self.filter.last_rejection = (f'frame_id {frame!r} is not the expected '
                                          f'{self.expected_frame_id!r}')
            self.get_logger().warning(f'sample refused: {self.filter.last_rejection}',
                                      throttle_duration_sec=1.0)
            return
        a, w = msg.linear_acceleration, msg.angular_velocity
        resets = self.filter.resets
        calibration = (self.filter.calibration.state, self.filter.calibration.refusals)
        try:
            est = self.filter.update(convert.stamp_to_ns(msg.header.stamp),
                                     (a.x, a.y, a.z), (w.x, w.y, w.z))
        except RejectedSampleError as err:
            self.get_logger().warning(f'sample refused ({err.reason}): {err}',
                                      throttle_duration_sec=1.0)
            return
        finally:
            if self.filter.resets != resets:
                self.get_logger().info(
                    f'time went back to {msg.header.stamp.sec}.{msg.header.stamp.nanosec:09d} '
                    f's: filter reset ({self.filter.resets} so far)')
        if not (math.isfinite(est.roll) and math.isfinite(est.roll_rate)):
            self.non_finite_output += 1
            self.get_logger().error(f'estimate not finite, not published: {est}',
                                    throttle_duration_sec=1.0)
            return
        self._pub.publish(convert.roll_imu(est.roll, est.roll_rate, est.stamp_ns, frame,
                                           roll_variance=self.roll_variance,
                                           valid=est.calibrated))
        if (self.filter.calibration.state, self.filter.calibration.refusals) != calibration:
            self._calibration_changed(est.stamp_ns, calibration[1])

    def _calibration_changed(self, stamp_ns: int, refusals_before: int) -> None:
        """Log a refused window or the end of the calibration; report it on /diagnostics."""
        cal = self.filter.calibration
        when = f'at {convert.exact_s(stamp_ns)} s'
        if cal.state == 'done':
            self.get_logger().info(
                f'calibrated {when} after {cal.windows} window(s): gyro bias '
                f'{self.filter.gyro_bias[0]:.5f} rad/s, tilt {self.filter.roll:.4f} rad '
                f'(gyro std {cal.gyro_std_rad_s:.4f} rad/s); estimates valid from now on')
        elif cal.refusals > refusals_before:
            self.get_logger().warning(
                f'calibration window {cal.windows} refused {when}: {cal.last_refusal}; '
                'trying again (estimates stay not valid until the robot is still)')
        self._publish_diagnostics(report='change', stamp_ns=stamp_ns)

    def _publish_diagnostics(self, report: str = 'periodic', stamp_ns: int | None = None
                             ) -> None:
        f = self.filter
        cal = f.calibration
        total = self.rejected_total
        level, message = 'OK', 'filtering'
        if not f.initialised:
            message = 'waiting for a usable sample'
        elif not f.calibrated:
            message = 'calibrating: estimates not valid yet'
            if cal.refusals:
                level = 'WARN'
                message += (f' ({cal.refusals} window(s) refused, the robot moved; last: '
                            f'{cal.last_refusal})')
        if report == 'periodic':
            if total > self._rejected_at_last_diag:
                level = 'WARN'
                message += f'; {total - self._rejected_at_last_diag} sample(s) refused'
            self._rejected_at_last_diag = total
        values = {'report': report, 'accepted': f.accepted, 'rejected': total,
                  'rejected_wrong_frame': self.wrong_frame}
        values.update({f'rejected_{reason}': f.rejected[reason] for reason in REJECT_REASONS})
        bias = f.gyro_bias
        values.update({
            'reinitialisations': f.reinitialisations, 'resets': f.resets,
            'dropped_non_finite_output': self.non_finite_output,
            'gyro_bias_x_rad_s': float(bias[0]), 'gyro_bias_y_rad_s': float(bias[1]),
            'gyro_bias_z_rad_s': float(bias[2]),
            'calibration': cal.state, 'calibration_samples': cal.samples,
            'calibration_windows': cal.windows, 'calibration_refusals': cal.refusals,
            'calibration_last_refusal': cal.last_refusal,
            'calibration_gyro_std_rad_s': cal.gyro_std_rad_s,
            'calibration_tilt_drift_rad_s': cal.tilt_drift_rad_s,
            'at_rest': f.at_rest,
            'roll_rad': f.roll if f.roll is not None else float('nan'),
            'last_rejection': f.last_rejection,
        })
        status = convert.diagnostic_status(f'{self.get_name()}: complementary filter',
                                           'rwbike_imu', level, message, values)
        array = DiagnosticArray(status=[status])
        array.header.stamp = (self.get_clock().now().to_msg() if stamp_ns is None
                              else convert.ns_to_stamp(stamp_ns))
        self._diag_pub.publish(array)


def main(args=None) -> int:
    """``ros2 run rwbike_imu complementary_filter``: :func:`rwbike_msgs_py.entry.run_node`."""
    return entry.run_node(FilterNode, args)


if __name__ == '__main__':
    raise SystemExit(main())

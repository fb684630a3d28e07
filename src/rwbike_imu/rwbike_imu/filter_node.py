"""The IMU filter: ``ros2 run rwbike_imu complementary_filter`` (node ``imu_filter``).

Subscribes ``imu/data_raw`` and publishes ``imu/data`` (``convert.roll_imu``: orientation =
roll θ about x, angular velocity = bias-corrected gyro x) with the input's stamp and frame,
one output per accepted input. The tilt estimator is the parameter ``estimator``
(:mod:`rwbike_imu.estimators`): ``kalman`` (the default, :mod:`rwbike_imu.kalman`; the
executable keeps its historical name) or ``complementary`` (:mod:`rwbike_imu.complementary`).
Set at run time, the new estimator takes over from the next sample with the current tilt,
bias and stamp (a valid estimate stays valid: the output does not jump), reported at once on
``/diagnostics`` (``report: change``, ``estimator``).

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
- The complementary filter's start-up calibration (``calibration_duration_s``, default 1 s,
  on a robot held still: the simulated plant holds the bike until the controller is ready)
  learns the gyro bias; on a moving robot a window is refused and the next one starts (each
  refusal logged with its reason), so the calibration never finishes on a moving robot.
  Meanwhile the filter publishes its running estimate flagged *not yet valid*
  (``orientation_covariance[0] =``
  ``rwbike_msgs_py.convert.CALIBRATING_ROLL_VARIANCE_RAD2``,
  ``convert.imu_estimate_valid``), which the controller does not act on; afterwards the
  variance is ``roll_variance_rad2``. Each change of the calibration (a window refused,
  done) is logged and reported at once on ``/diagnostics`` (``report: change``, stamped
  with the sample's stamp), so a recorded bag has it even when the run is short.
  ``calibration_duration_s:=0`` skips the calibration: the first sample is passed straight
  through (roll from its accelerometer). A filter restarted while the robot balances
  calibrates again: its estimates are not valid meanwhile, so the controller stops driving
  the motor (``not_ready:imu``) until it is done; restarted on purpose under a balancing
  robot it should skip the calibration — see ``docs/nodes.md``. The Kalman filter's
  estimates are not valid until its bias estimate is certain (``calibrated_bias_std_rad_s``;
  about 0.65 s of samples, at rest or moving); ``calibration`` is ``running`` until then.
- Every setting of either estimator is a parameter of the same name
  (:mod:`rwbike_imu.filter_params`), changeable at run time (validated against both
  estimators in the on-set callback, applied from the next sample, the state kept).
"""

from __future__ import annotations

import math

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from sensor_msgs.msg import Imu

from rwbike_imu import filter_params
from rwbike_imu.estimate import REJECT_REASONS, RejectedSampleError
from rwbike_imu.estimators import (
    ESTIMATORS,
    estimator_name,
    estimator_status,
    make_estimator,
    switch_estimator,
)
from rwbike_msgs_py import contract, convert, entry, params


def _check_roll_variance(value) -> str | None:
    if value < convert.CALIBRATING_ROLL_VARIANCE_RAD2:
        return None
    return (f'must be below {convert.CALIBRATING_ROLL_VARIANCE_RAD2:g} rad^2 (that value and '
            f'above mean "not yet valid"), got {value!r}')


def _progress(estimator) -> tuple:
    """What changes when the estimate becomes valid (or not) or a window is refused."""
    cal = getattr(estimator, 'calibration', None)
    return (estimator.calibrated, cal.state if cal else '', cal.refusals if cal else 0)


class FilterNode(Node):
    """The IMU filter node (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__(contract.FILTER_NODE, **kwargs)
        rules = params.rules(self)
        rules.declare('estimator', filter_params.DEFAULT_ESTIMATOR,
                      filter_params.ESTIMATOR_DESCRIPTION, choices=ESTIMATORS)
        for name, (description, bounds, exclusive) in filter_params.PARAMETERS.items():
            default = filter_params.default(name)
            rules.declare(name, float(default) if bounds else bool(default), description,
                          range=bounds, min_exclusive=exclusive)
        rules.add_check(filter_params.check)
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
        filter_params.check(values)   # the rules across settings, at start-up too
        name = values['estimator']
        self.filter = make_estimator(
            name, **{n: values[n] for n in filter_params.config_fields(name)})
        self.expected_frame_id = values['expected_frame_id']
        self.roll_variance = values['roll_variance_rad2']
        self.wrong_frame = 0
        self.non_finite_output = 0
        self._rejected_at_last_diag = 0

        self._pub = self.create_publisher(Imu, contract.IMU_TOPIC, contract.STREAM_QOS,
                                          event_callbacks=PublisherEventCallbacks(
                                              matched=self._on_output_matched))
        self._diag_pub = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS_TOPIC,
                                               contract.DIAGNOSTICS_QOS)
        # In lockstep the plant starts the run once it sees a subscriber of imu/data_raw and
        # of imu/data on its own view of the graph. That view can be seconds ahead of this
        # node's: an estimate published while this node's publisher has not yet matched the
        # controller's subscription is lost, and the lockstep chain waits for it for ever.
        # So imu/data_raw is subscribed only once imu/data is connected (the controller does
        # the same with its command topic), and the plant's t_0 sample finds a path through.
        self._raw_sub = None
        if not bool(self.get_parameter('use_sim_time').value):
            self._subscribe_raw()
        self.add_post_set_parameters_callback(self._apply_parameters)
        # Wall clock: diagnostics keep coming while a lockstep simulation waits.
        self.create_timer(values['diagnostics_period_s'], self._publish_diagnostics,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f'complementary filter: the {name} tilt estimator, frame '
            f'{self.expected_frame_id or "(any)"}'
            + (f', tau {values["time_constant_s"]:g} s, calibration '
               f'{values["calibration_duration_s"]:g} s' if name == 'complementary' else
               f', IMU height {values["imu_height_m"]:g} m'))

    def _subscribe_raw(self) -> None:
        self._raw_sub = self.create_subscription(Imu, contract.IMU_RAW_TOPIC, self._on_raw,
                                                 contract.STREAM_QOS)

    def _on_output_matched(self, info) -> None:
        if info.current_count >= 1 and self._raw_sub is None:
            self.get_logger().info(f'{contract.IMU_TOPIC} connected: subscribing '
                                   f'{contract.IMU_RAW_TOPIC}')
            self._subscribe_raw()

    def _apply_parameters(self, changed) -> None:
        values = params.changed(changed)
        all_values = params.rules(self).values()
        name, old = all_values['estimator'], estimator_name(self.filter)
        config = filter_params.estimator_config(name, all_values)
        if name != old:
            self.filter = switch_estimator(self.filter, name, config)
            roll = self.filter.roll
            self.get_logger().info(
                f'estimator switched from {old} to {name}: going on from tilt '
                f'{"(none yet)" if roll is None else f"{roll:.4f} rad"}, gyro bias '
                f'{self.filter.gyro_bias_rad_s:.5f} rad/s; estimates '
                f'{"valid" if self.filter.calibrated else "not valid yet"}')
        elif set(values) & set(filter_params.config_fields(name)):
            self.filter.config = config
        self.expected_frame_id = all_values['expected_frame_id']
        self.roll_variance = all_values['roll_variance_rad2']
        self.get_logger().info(f'parameters changed: {values}')
        if name != old:
            self._publish_diagnostics(report='change')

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
        progress = _progress(self.filter)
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
        if _progress(self.filter) != progress:
            self._calibration_changed(est.stamp_ns, progress)

    def _calibration_changed(self, stamp_ns: int, before: tuple) -> None:
        """Log the estimate becoming valid (or not) or a refused window; report it."""
        f = self.filter
        cal = getattr(f, 'calibration', None)
        when = f'at {convert.exact_s(stamp_ns)} s'
        if f.calibrated and not before[0]:
            how = (f'after {cal.windows} window(s)' if cal else
                   f'(bias learnt: std {f.bias_std_rad_s:.5f} rad/s)')
            spread = f' (gyro std {cal.gyro_std_rad_s:.4f} rad/s)' if cal else ''
            self.get_logger().info(
                f'calibrated {when} {how}: gyro bias {f.gyro_bias_rad_s:.5f} rad/s, tilt '
                f'{f.roll:.4f} rad{spread}; estimates valid from now on')
        elif cal and cal.refusals > before[2]:
            self.get_logger().warning(
                f'calibration window {cal.windows} refused {when}: {cal.last_refusal}; '
                'trying again (estimates stay not valid until the robot is still)')
        elif before[0] and not f.calibrated and f.initialised:
            self.get_logger().warning(f'estimates not valid any more {when}: the gyro bias '
                                      'is being learnt again')
        self._publish_diagnostics(report='change', stamp_ns=stamp_ns)

    def _publish_diagnostics(self, report: str = 'periodic', stamp_ns: int | None = None
                             ) -> None:
        f = self.filter
        cal = getattr(f, 'calibration', None)
        total = self.rejected_total
        level, message = 'OK', 'filtering'
        if not f.initialised:
            message = 'waiting for a usable sample'
        elif not f.calibrated:
            message = 'calibrating: estimates not valid yet'
            if cal and cal.refusals:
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
        values.update({'reinitialisations': f.reinitialisations, 'resets': f.resets,
                       'dropped_non_finite_output': self.non_finite_output})
        values.update(estimator_status(f))
        values['last_rejection'] = f.last_rejection
        values[contract.diag_key_publishers(contract.IMU_RAW_TOPIC)] = (
            self._raw_sub.get_publisher_count() if self._raw_sub is not None else 0)
        if self._raw_sub is None:
            message = (f'lockstep: waiting for a subscriber of {contract.IMU_TOPIC} before '
                       f'subscribing {contract.IMU_RAW_TOPIC}')
        # The status keeps its name (tools and layouts look for it); 'estimator' says which.
        status = convert.diagnostic_status(f'{self.get_name()}: complementary filter',
                                           'rwbike_imu', level, message, values)
        array = DiagnosticArray(status=[status])
        array.header.stamp = (self.get_clock().now().to_msg() if stamp_ns is None
                              else convert.ns_to_stamp(stamp_ns))
        self._diag_pub.publish(array)


def main(args=None) -> int:
    """``ros2 run rwbike_imu complementary_filter``: :func:`rwbike_msgs_py.entry.run_node`."""
    return entry.run_node(FilterNode, args, events_executor=True)


if __name__ == '__main__':
    raise SystemExit(main())

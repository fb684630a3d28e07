"""The closed loop through the serial link, in virtual time: what the link itself changes.

A realtime run of ``fake_mcu`` + ``driver`` + filter + controller differs from a realtime
run of the simulated plant by the link (the MinIMU-9's and the encoder's resolution, the
frames, the clock mapping, the duty) *and* by the timing of the moment (the host's load,
the scheduler), which makes the two noisy to compare. This module takes the timing out:
the same cores the processes run — :class:`rwbike_plant.fake_mcu_core.FakeMcu` (the
simulated plant's physics and sensors), :class:`rwbike_plant.driver_core.DriverCore`, the
filter node's default estimator with its default settings
(:data:`rwbike_imu.filter_params.DEFAULT_ESTIMATOR`, the Kalman filter; ``estimator=`` picks
another) and a strategy — are driven by one virtual clock, so a run is deterministic.
``link=True`` passes every byte through the protocol (with a transport delay each way);
``link=False`` hands the same samples to the filter in SI units at their true instants and
the voltage straight to the motor, as the simulated plant does.

Both start alike: the bike is held at its initial tilt (samples of a bike at rest) until
the filter has calibrated; the controller is "ready" from the first tick after that
(``controller/ready``), and the MCU is armed by the next command. The criteria are those
of the paper over ``duration_s`` from the release. ``python -m rwbike_bringup.hardware_loop``
prints the comparison for the three strategies from 2° and 3° (docs/hardware.md).
"""

from __future__ import annotations

import argparse
import heapq
import itertools
import math
import sys
from dataclasses import dataclass

import numpy as np

from rwbike_control import criteria
from rwbike_control.strategies import STRATEGIES, StrategyConfig, make_strategy
from rwbike_imu.estimators import make_estimator
from rwbike_imu.filter_params import DEFAULT_ESTIMATOR
from rwbike_msgs_py.timing import CONTROL_PERIOD_S
from rwbike_plant import model, protocol, sensors
from rwbike_plant.driver_core import DriverConfig, DriverCore, ImuReading
from rwbike_plant.fake_mcu_core import FakeMcu

#: The ROS time of the MCU's start (ns): an epoch time, as on the robot.
EPOCH_NS = 1_797_000_000_000_000_000
CONTROL_PERIOD_NS = round(CONTROL_PERIOD_S * 1e9)
#: The ticks fall this long after the sample instants (the controller's timer is not
#: synchronised with the MCU's sampling).
TICK_PHASE_NS = 2_500_000
#: Longest hold before the filter must have calibrated (s).
MAX_HOLD_S = 5.0


@dataclass(frozen=True)
class LoopRun:
    """One run: the true state from the release on and what the loop counted."""

    t_s: np.ndarray          # time since the release (s), at the truth rate (100 Hz)
    x: np.ndarray            # (K, 4) true state
    release_s: float         # when the bike was let go (s since the MCU's start)
    ticks: int
    link_errors: int         # frames the driver refused (0 on a clean link)

    def criteria(self, window_s: float = 3.0) -> criteria.Criteria:
        """The paper's criteria over the first ``window_s`` after the release."""
        m = self.t_s <= window_s + 1e-9
        return criteria.evaluate(self.t_s[m], self.x[m, 0])


def run(strategy: str, tilt_deg: float, duration_s: float = 3.0, *, link: bool = True,
        delay_s: float = 0.0005, seed: int = 0, estimator: str = DEFAULT_ESTIMATOR
        ) -> LoopRun:
    """One closed-loop run in virtual time (see the module docstring).

    Parameters
    ----------
    strategy : {'lqr', 'lmpc', 'nmpc'}
    tilt_deg : float
        Initial (held) tilt (°).
    duration_s : float
        How long to run after the release (s).
    link : bool
        Through the serial protocol (True) or straight, as the simulated plant (False).
    delay_s : float
        Transport delay of the link, each way (s).
    seed : int
        Seed of the sensor noise (the same in both paths).
    estimator : {'kalman', 'complementary'}
        The tilt estimator, with the filter node's default settings.

    Raises
    ------
    ValueError
        For an unknown strategy or estimator or a bad number; RuntimeError if the filter
        never calibrates (the bike is never let go).
    """
    params = model.preset('paper')
    imu = sensors.ImuModel(0.25, params.gravity_m_s2, sensors.DEFAULT_GYRO_BIAS_RAD_S,
                           sensors.DEFAULT_GYRO_NOISE_STD_RAD_S,
                           sensors.DEFAULT_ACCEL_NOISE_STD_M_S2, np.random.default_rng(seed))
    encoder = sensors.EncoderModel(sensors.DEFAULT_ENCODER_COUNTS_PER_REV,
                                   nominal_period_s=1.0 / protocol.ENCODER_RATE_HZ)
    direct: list = []
    mcu = FakeMcu(params, [math.radians(tilt_deg), 0.0, 0.0, 0.0], 0, imu=imu,
                  encoder=encoder, sample_log=None if link else direct.append)
    driver = DriverCore(DriverConfig()) if link else None
    filt = make_estimator(estimator)
    control = make_strategy(strategy, StrategyConfig())
    delay_ns = int(round(delay_s * 1e9))
    state = {'estimate': None, 'wheel': None, 'ready': False, 'started': False}
    events: list = []
    order = itertools.count()

    def at(t_ns: int, kind: str, payload=None) -> None:
        heapq.heappush(events, (int(t_ns), next(order), kind, payload))

    def host_samples(readings) -> None:
        for r in readings:
            if isinstance(r, ImuReading):
                state['estimate'] = filt.update(r.stamp_ns, r.accel, r.gyro)
            else:
                state['wheel'] = (r.angle, r.speed)

    def direct_samples() -> None:
        for s in direct:
            if s.imu is not None:
                state['estimate'] = filt.update(EPOCH_NS + s.stamp_ns, s.imu.accel, s.imu.gyro)
            if s.encoder is not None:
                state['wheel'] = (s.encoder.angle, s.encoder.speed)
        direct.clear()

    if link:
        at(0, 'to_mcu', driver.connect(EPOCH_NS))
    at(TICK_PHASE_NS, 'tick')
    at(0, 'mcu')
    end_ns = None
    ticks = 0
    rows = []
    while events:
        t, _, kind, payload = heapq.heappop(events)
        if end_ns is not None and t > end_ns:
            break
        if kind == 'mcu':
            mcu.advance(t)
            rows += mcu.take_rows()
            out = mcu.take_output()
            if link and out:
                at(t + delay_ns, 'to_host', out)
            elif not link:
                direct_samples()
            at(max(mcu.next_due_ns(), t + 1), 'mcu')
        elif kind == 'to_host':
            host_samples(driver.receive(payload, EPOCH_NS + t))
        elif kind == 'to_mcu':
            mcu.receive(payload, t)
            rows += mcu.take_rows()
            if link:
                at(t + 1, 'mcu')   # what the command made due (samples up to now)
        elif kind == 'tick':
            at(t + CONTROL_PERIOD_NS, 'tick')
            ticks += 1
            est, wheel = state['estimate'], state['wheel']
            if link and ticks % 10 == 0:
                at(t + delay_ns, 'to_mcu', driver.poll(EPOCH_NS + t))
            if est is None or wheel is None:
                continue
            x = np.array([est.roll, est.roll_rate, wheel[0], wheel[1]])
            if not state['started']:
                control.reset(x, 0.0)
                state['started'] = True
            volts = control.compute(x).voltage
            ready = est.calibrated
            if link:
                out = b''
                if ready != state['ready']:
                    out += driver.set_ready(ready, EPOCH_NS + t)
                at(t + delay_ns, 'to_mcu', out + driver.voltage_command(volts, EPOCH_NS + t))
            else:
                if ready and not state['ready']:
                    mcu.arm(t)
                mcu.apply_voltage(volts, t)
                direct_samples()
            state['ready'] = ready
        if end_ns is None and not mcu.held:
            end_ns = mcu.rt.t0_ns + int(round(duration_s * 1e9))
        if end_ns is None and t > MAX_HOLD_S * 1e9:
            raise RuntimeError(f'the filter did not calibrate within {MAX_HOLD_S:g} s of hold')
    released = [r for r in rows if not r.held]
    if not released:
        raise RuntimeError('the bike was never let go')
    t0 = released[0].t_ns
    return LoopRun(t_s=np.array([(r.t_ns - t0) * 1e-9 for r in released]),
                   x=np.array([r.state for r in released]), release_s=t0 * 1e-9,
                   ticks=ticks,
                   link_errors=sum(driver.counters.errors.values()) if link else 0)


def compare(strategies=STRATEGIES, tilts_deg=(2.0, 3.0), duration_s: float = 3.0
            ) -> list[dict]:
    """Criteria through the link and straight, for each strategy and tilt."""
    out = []
    for strategy in strategies:
        for tilt in tilts_deg:
            with_link = run(strategy, tilt, duration_s, link=True).criteria().as_dict()
            straight = run(strategy, tilt, duration_s, link=False).criteria().as_dict()
            out.append({'strategy': strategy, 'tilt_deg': tilt, 'link': with_link,
                        'simulated_plant': straight})
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m rwbike_bringup.hardware_loop``: print the comparison table."""
    parser = argparse.ArgumentParser(prog='python -m rwbike_bringup.hardware_loop',
                                     description=__doc__.split('\n\n')[0])
    parser.add_argument('--strategies', default=','.join(STRATEGIES))
    parser.add_argument('--tilts', default='2,3', help='initial tilts (deg), comma-separated')
    args = parser.parse_args(argv)
    try:
        strategies = [s for s in args.strategies.split(',') if s]
        tilts = [float(t) for t in args.tilts.split(',') if t]
        rows = compare(strategies, tilts)
    except ValueError as err:
        print(f'{parser.prog}: error: {err}', file=sys.stderr)
        return 2
    print('strategy  tilt  criterion          through the link  simulated plant  diff %')
    for row in rows:
        for key, value in row['link'].items():
            ref = row['simulated_plant'][key]
            diff = (value - ref) / ref * 100 if ref and math.isfinite(ref) else math.nan
            print(f'{row["strategy"]:<8}  {row["tilt_deg"]:<4g}  {key:<17}  {value:<16.5g}  '
                  f'{ref:<15.5g}  {diff:+.1f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

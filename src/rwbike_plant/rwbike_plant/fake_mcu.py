"""``ros2 run rwbike_plant fake_mcu --link PATH``: a simulated microcontroller on a pty.

A plain program (not a ROS node) for running and testing the hardware driver without the
robot. It creates a pseudo-terminal, links its device at ``PATH`` (so
``ros2 run rwbike_plant driver --ros-args -p port:=PATH`` opens it like ``/dev/ttyACM0``),
and speaks the protocol of ``docs/protocol.md`` with the simulated bike behind it
(:class:`rwbike_plant.fake_mcu_core.FakeMcu`: the simulated plant's physics and sensor
models, the MinIMU-9's resolution, the encoder's counts, the MCU's watchdogs). The bike is
held still at ``--tilt-deg`` until the driver arms the MCU.

``--log-csv FILE`` writes the true state at 100 Hz: ``time_s`` (since the start),
``host_time_s`` (the host's system clock, as ROS stamps), ``mcu_time_us``, ``tilt_rad``,
``tilt_deg``, ``tilt_rate_rad_s``, ``wheel_angle_rad``, ``wheel_speed_rad_s``,
``applied_voltage_v`` (from that instant on), ``supply_voltage_v``, ``armed``, ``held``,
``watchdog_tripped``, ``last_command_s`` (``time_s`` of the newest motor command). The
fault options inject link faults (dropped, corrupted, garbage bytes, another protocol
version); ``--log-frames FILE`` lists every sample frame with its fate. Ctrl-C or SIGTERM
ends it cleanly (the link is removed); ``--duration-s`` ends it after that long.
"""

from __future__ import annotations

import argparse
import csv
import errno
import math
import os
import select
import signal
import sys
import time
import tty
from pathlib import Path

from rwbike_plant import model, protocol, sensors
from rwbike_plant.fake_mcu_core import FakeMcu, FaultPlan, TruthRow

CSV_COLUMNS = ('time_s', 'host_time_s', 'mcu_time_us', 'tilt_rad', 'tilt_deg',
               'tilt_rate_rad_s', 'wheel_angle_rad', 'wheel_speed_rad_s', 'applied_voltage_v',
               'supply_voltage_v', 'armed', 'held', 'watchdog_tripped', 'last_command_s')
FRAME_COLUMNS = ('fate', 'seq', 'type', 't_us', 'c0', 'c1', 'c2', 'c3', 'c4', 'c5')
#: Longest wait of the loop (s): how soon a stop request is noticed at the latest.
MAX_WAIT_S = 0.05
#: The CSV files are flushed this often (s), so that a reader sees the run as it goes.
FLUSH_PERIOD_S = 0.2


def read_truth_csv(path: str | os.PathLike) -> list[dict]:
    """The complete rows of a ``--log-csv`` file, as strings by column name (a line being
    written is left out; ``[]`` when the file does not exist yet)."""
    path = Path(path)
    if not path.exists():
        return []
    text = path.read_text()
    if not text.endswith('\n'):
        text = text[:text.rfind('\n') + 1]
    return list(csv.DictReader(text.splitlines()))


def released_rows(path: str | os.PathLike) -> list[dict]:
    """The rows of a ``--log-csv`` file after the bike was let go (``held`` 0)."""
    return [r for r in read_truth_csv(path) if r['held'] == '0']


def run_time_s(path: str | os.PathLike) -> float:
    """Seconds of the run since the release, by the file's ``time_s`` (0 while held)."""
    rows = released_rows(path)
    return float(rows[-1]['time_s']) - float(rows[0]['time_s']) if rows else 0.0


def command_gaps_s(rows: list[dict]) -> list[float]:
    """The time between successive motor commands the MCU got (s, its clock), from
    ``--log-csv`` rows."""
    times = sorted({float(r['last_command_s']) for r in rows if r['last_command_s']})
    return [b - a for a, b in zip(times, times[1:])]


def _number(lo: float | None = None, hi: float | None = None, low_open: bool = False):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
        too_low = lo is not None and (value < lo or (low_open and value == lo))
        if not math.isfinite(value) or too_low or (hi is not None and value > hi):
            left = '(' if low_open else '['
            raise argparse.ArgumentTypeError(
                f'{text} is outside {left}{"-inf" if lo is None else f"{lo:g}"}, '
                f'{"inf" if hi is None else f"{hi:g}"}]')
        return value
    return parse


def parser() -> argparse.ArgumentParser:
    """The command line of ``fake_mcu``."""
    p = argparse.ArgumentParser(
        prog='fake_mcu', description='A simulated rwbike microcontroller on a pseudo-terminal '
        '(docs/protocol.md); the bike is held at its initial tilt until the driver arms it.')
    p.add_argument('--link', required=True, type=Path,
                   help='where to link the pty device (the driver\'s port parameter)')
    p.add_argument('--tilt-deg', type=_number(-90.0, 90.0), default=2.0,
                   help='initial tilt (deg), held until armed (default 2)')
    p.add_argument('--log-csv', type=Path, help='write the true state to this CSV file')
    p.add_argument('--log-frames', type=Path,
                   help='write every sample frame sent (and its fate) to this CSV file')
    p.add_argument('--preset', choices=sorted(model.PRESETS), default='paper',
                   help='model parameter preset (default paper)')
    p.add_argument('--supply-v', type=_number(0.0, 60.0, low_open=True), default=12.0,
                   help='motor supply voltage (V) reported to the host (default 12)')
    p.add_argument('--imu-height-m', type=_number(0.0, 2.0), default=0.25,
                   help='height of the IMU above the ground line (m, default 0.25)')
    p.add_argument('--gyro-bias-rad-s', type=_number(-1.0, 1.0),
                   default=sensors.DEFAULT_GYRO_BIAS_RAD_S, help='gyro x bias (rad/s)')
    p.add_argument('--noise-seed', type=int, default=0, help='seed of the sensor noise')
    p.add_argument('--noise-from-release', action='store_true',
                   help='restart the IMU noise from a stream of its seed at the release (the '
                        'same seed, the same noise after it, however long the hold took)')
    p.add_argument('--clock-drift-ppm', type=_number(-10000.0, 10000.0), default=0.0,
                   help='how much faster the MCU clock runs than the host\'s (ppm)')
    p.add_argument('--clock-start-us', type=int, default=0,
                   help='the MCU clock at start (µs; near 4294967295 to see it wrap)')
    p.add_argument('--drop-fraction', type=_number(0.0, 1.0), default=0.0,
                   help='share of frames not sent (fault injection)')
    p.add_argument('--corrupt-fraction', type=_number(0.0, 1.0), default=0.0,
                   help='share of frames sent with a burst error (fault injection)')
    p.add_argument('--garbage-hz', type=_number(0.0, 10000.0), default=0.0,
                   help='mean rate of bursts of random bytes (fault injection)')
    p.add_argument('--fault-seed', type=int, default=0, help='seed of the injected faults')
    p.add_argument('--protocol-version', type=int, default=protocol.VERSION,
                   help=f'version byte of the frames sent (default {protocol.VERSION})')
    p.add_argument('--duration-s', type=_number(0.0, None), default=0.0,
                   help='stop after this long (s); 0 = until Ctrl-C')
    return p


def make_link(device: str, link: Path) -> None:
    """Point ``link`` at ``device``, replacing what was there (atomically)."""
    tmp = link.with_name(f'.{link.name}.{os.getpid()}')
    if tmp.is_symlink():
        tmp.unlink()
    os.symlink(device, tmp)
    os.replace(tmp, link)


def remove_link(device: str, link: Path) -> None:
    """Remove ``link`` if it still points at ``device`` (another fake may have taken it)."""
    try:
        if os.readlink(link) == device:
            link.unlink()
    except OSError:
        pass


class CsvLog:
    """A CSV file written as the run goes (flushed every :data:`FLUSH_PERIOD_S`)."""

    def __init__(self, path: Path | None, columns):
        self._file = None if path is None else open(path, 'w', newline='')
        self._writer = None if self._file is None else csv.writer(self._file)
        if self._writer is not None:
            self._writer.writerow(columns)
        self._flushed = time.monotonic()

    def write(self, row) -> None:
        if self._writer is not None:
            self._writer.writerow(row)

    def tick(self) -> None:
        if self._file is not None and time.monotonic() - self._flushed > FLUSH_PERIOD_S:
            self._file.flush()
            self._flushed = time.monotonic()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()


def _seconds(t_ns: int) -> str:
    return f'{t_ns / 1e9:.9f}'


def truth_row(row: TruthRow, boot_ns: int, wall_offset_ns: int, supply_v: float) -> list:
    """A ``--log-csv`` row."""
    x = row.state
    return [_seconds(row.t_ns - boot_ns), _seconds(row.t_ns + wall_offset_ns), row.mcu_us,
            repr(float(x[0])), repr(math.degrees(x[0])), repr(float(x[1])), repr(float(x[2])),
            repr(float(x[3])), repr(float(row.applied_v)), repr(supply_v), int(row.armed),
            int(row.held), int(row.watchdog),
            '' if row.last_command_ns is None else _seconds(row.last_command_ns - boot_ns)]


def frame_row(fate: str, seq: int, message) -> list:
    """A ``--log-frames`` row: the sample's counts (accel x y z, gyro x y z; or the count)."""
    if isinstance(message, protocol.ImuSample):
        return [fate, seq, 'imu', message.t_us, *message.accel, *message.gyro]
    return [fate, seq, 'encoder', message.t_us, message.count, '', '', '', '', '']


def _write(fd: int, data: bytes) -> int:
    """Write what the pty takes now; the rest is lost (no reader: a UART sends into the void)."""
    sent = 0
    while sent < len(data):
        try:
            n = os.write(fd, data[sent:])
        except BlockingIOError:
            break
        except OSError as err:
            if err.errno in (errno.EIO, errno.EAGAIN):
                break
            raise
        sent += n
    return len(data) - sent


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``fake_mcu``; returns the exit status."""
    args = parser().parse_args(argv)
    stop: list[int] = []

    def on_signal(signum, _frame):
        stop.append(signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    params = model.preset(args.preset)
    try:
        faults = FaultPlan(args.drop_fraction, args.corrupt_fraction, args.garbage_hz,
                           args.fault_seed, args.protocol_version)
        imu = sensors.ImuModel(args.imu_height_m, params.gravity_m_s2, args.gyro_bias_rad_s,
                               sensors.DEFAULT_GYRO_NOISE_STD_RAD_S,
                               sensors.DEFAULT_ACCEL_NOISE_STD_M_S2,
                               *sensors.noise_sources(args.noise_seed, args.noise_from_release))
        encoder = sensors.EncoderModel(sensors.DEFAULT_ENCODER_COUNTS_PER_REV,
                                       nominal_period_s=1.0 / protocol.ENCODER_RATE_HZ)
    except ValueError as err:
        print(f'fake_mcu: error: {err}', file=sys.stderr)
        return 2
    master, slave = os.openpty()
    tty.setraw(slave)   # bytes pass unchanged (no echo, no line editing) from the start
    os.set_blocking(master, False)
    device = os.ttyname(slave)
    try:
        make_link(device, args.link)
    except OSError as err:
        print(f'fake_mcu: error: cannot create the link {args.link}: {err.strerror}',
              file=sys.stderr)
        os.close(master)
        os.close(slave)
        return 2
    frames = CsvLog(args.log_frames, FRAME_COLUMNS)
    truth = CsvLog(args.log_csv, CSV_COLUMNS)
    boot_ns = time.monotonic_ns()
    wall_offset_ns = time.time_ns() - boot_ns
    x0 = [math.radians(args.tilt_deg), 0.0, 0.0, 0.0]
    mcu = FakeMcu(params, x0, boot_ns, imu=imu, encoder=encoder, supply_v=args.supply_v,
                  clock_drift_ppm=args.clock_drift_ppm, clock_start_us=args.clock_start_us,
                  faults=faults,
                  frame_log=(lambda *a: frames.write(frame_row(*a))) if args.log_frames
                  else None)
    print(f'fake_mcu: {args.link} -> {device}; bike held at {args.tilt_deg:g} deg until armed, '
          f'supply {args.supply_v:g} V, protocol version {args.protocol_version}', flush=True)
    lost = 0
    end_ns = boot_ns + int(args.duration_s * 1e9) if args.duration_s else None
    was_armed = False
    try:
        while not stop and (end_ns is None or time.monotonic_ns() < end_ns):
            wait_s = (mcu.next_due_ns() - time.monotonic_ns()) * 1e-9
            readable, _, _ = select.select([master], [], [], min(max(wait_s, 0.0), MAX_WAIT_S))
            now = time.monotonic_ns()
            if readable:
                try:
                    data = os.read(master, 65536)
                except (BlockingIOError, InterruptedError):
                    data = b''
                if data:
                    mcu.receive(data, now)
            mcu.advance(now)
            lost += _write(master, mcu.take_output())
            for row in mcu.take_rows():
                truth.write(truth_row(row, boot_ns, wall_offset_ns, args.supply_v))
            if mcu.armed != was_armed:
                was_armed = mcu.armed
                print(f'fake_mcu: {"armed" if was_armed else "disarmed"} at '
                      f'{(now - boot_ns) * 1e-9:.3f} s', flush=True)
            truth.tick()
            frames.tick()
    finally:
        remove_link(device, args.link)
        truth.close()
        frames.close()
        os.close(master)
        os.close(slave)
    s = mcu.stats
    print(f'fake_mcu: stopped; {s["frames"]} frames ({s["dropped"]} dropped, '
          f'{s["corrupted"]} corrupted), {s["garbage_bursts"]} garbage bursts, {lost} bytes '
          f'not taken by the pty; received {s["rx_frames"]} frames ({s["rx_errors"]} refused), '
          f'{s["commands"]} motor commands ({s["commands_while_disarmed"]} while disarmed)',
          flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

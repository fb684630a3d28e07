"""Units of the serial protocol: sensor counts and motor duties <-> SI (pure, no ROS).

The MinIMU-9's full-scale codes and sensitivities and the duty scale of
``docs/protocol.md`` ("IMU_SAMPLE", "MOTOR_COMMAND"), both ways: the host converts what the
MCU sends into m/s², rad/s and volts; the fake MCU converts the simulated sensors' readings
into what the real chips would report (12-bit accelerometer, 16-bit gyro, saturated).
"""

from __future__ import annotations

import math

#: Full-scale duty in MOTOR_COMMAND and STATUS: ±10000 = ±100 % PWM.
DUTY_FULL_SCALE = 10000

#: Standard gravity: the MinIMU-9 datasheets give the accelerometer's sensitivity in g.
STANDARD_GRAVITY_M_S2 = 9.80665
#: LSM303DLHC accelerometer (MinIMU-9 v2), high-resolution mode: the 16-bit register
#: value is the 12-bit reading left-justified, 1/2/4/12 mg per 12-bit digit, so per
#: 16-bit count: range code -> (full scale in g, mg per count).
ACCEL_RANGES = {0: (2, 1.0 / 16), 1: (4, 2.0 / 16), 2: (8, 4.0 / 16), 3: (16, 12.0 / 16)}
#: The low bits that are always 0 in the accelerometer's 16-bit value (12-bit data).
ACCEL_UNUSED_BITS = 4
#: L3GD20 gyro (MinIMU-9 v2): range code -> (full scale in °/s, m°/s per count).
GYRO_RANGES = {0: (250, 8.75), 1: (500, 17.5), 2: (2000, 70.0)}


def accel_m_s2(counts, range_code: int) -> tuple[float, float, float]:
    """Accelerometer counts (16-bit register values) to m/s².

    Raises
    ------
    ValueError
        For an unknown range code.
    """
    if range_code not in ACCEL_RANGES:
        raise ValueError(f'accelerometer range code {range_code} is unknown; known: '
                         f'{sorted(ACCEL_RANGES)}')
    scale = ACCEL_RANGES[range_code][1] * 1e-3 * STANDARD_GRAVITY_M_S2
    return tuple(c * scale for c in counts)


def gyro_rad_s(counts, range_code: int) -> tuple[float, float, float]:
    """Gyro counts to rad/s.

    Raises
    ------
    ValueError
        For an unknown range code.
    """
    if range_code not in GYRO_RANGES:
        raise ValueError(f'gyro range code {range_code} is unknown; known: '
                         f'{sorted(GYRO_RANGES)}')
    scale = math.radians(GYRO_RANGES[range_code][1] * 1e-3)
    return tuple(c * scale for c in counts)


def _saturate(value: float, lo: int, hi: int) -> int:
    return int(max(lo, min(hi, value)))


def accel_counts(accel_m_s2_, range_code: int = 0) -> tuple[int, int, int]:
    """What the accelerometer reports for a specific force (m/s²): 12-bit, saturated.

    The inverse of :func:`accel_m_s2` up to the resolution (16 counts).
    """
    scale = ACCEL_RANGES[range_code][1] * 1e-3 * STANDARD_GRAVITY_M_S2
    step = 1 << ACCEL_UNUSED_BITS
    return tuple(_saturate(round(a / (scale * step)) * step, -32768, 32767 - step + 1)
                 for a in accel_m_s2_)


def gyro_counts(gyro_rad_s_, range_code: int = 0) -> tuple[int, int, int]:
    """What the gyro reports for an angular velocity (rad/s): 16-bit, saturated."""
    scale = math.radians(GYRO_RANGES[range_code][1] * 1e-3)
    return tuple(_saturate(round(w / scale), -32768, 32767) for w in gyro_rad_s_)


def duty_from_voltage(voltage_v: float, supply_v: float) -> int:
    """The duty (±10000) that gives ``voltage_v`` from a supply of ``supply_v`` (saturated).

    Raises
    ------
    ValueError
        If the voltage is not finite or the supply is not a finite number > 0.
    """
    if not math.isfinite(voltage_v):
        raise ValueError(f'voltage must be finite, got {voltage_v!r}')
    if not (math.isfinite(supply_v) and supply_v > 0):
        raise ValueError(f'supply voltage must be a finite number > 0 (V), got {supply_v!r}')
    return _saturate(round(voltage_v / supply_v * DUTY_FULL_SCALE), -DUTY_FULL_SCALE,
                     DUTY_FULL_SCALE)


def voltage_from_duty(duty: int, supply_v: float) -> float:
    """The voltage a duty gives from a supply (V)."""
    return duty / DUTY_FULL_SCALE * supply_v

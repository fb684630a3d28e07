"""Argument types and options shared by the ``rwbike`` subcommands and the bench.

The types turn bad numbers into :class:`argparse.ArgumentTypeError`, which argparse reports
as ``rwbike <cmd>: error: argument --x: <message>`` with exit code 2 (no traceback).

The commands: README.md.
"""

from __future__ import annotations

import argparse
import math

from rwbike_control.strategies.base import HORIZON_RULE, check_horizon

# The types every command line shares are rwbike_msgs_py.argtypes'; re-exported here.
from rwbike_msgs_py.argtypes import nonnegative_float as nonnegative_float
from rwbike_msgs_py.argtypes import nonnegative_int as nonnegative_int
from rwbike_msgs_py.argtypes import number as _number
from rwbike_msgs_py.argtypes import positive_float as positive_float
from rwbike_msgs_py.argtypes import positive_int as positive_int
from rwbike_plant.model import PRESETS


def seed(text: str) -> int:
    """A noise seed: an integer in [0, 2**31 - 1] (the plant node's range)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f'must be an integer in [0, 2147483647], got {text!r}') from None
    if not 0 <= value <= 2 ** 31 - 1:
        raise argparse.ArgumentTypeError(f'must be an integer in [0, 2147483647], got {text!r}')
    return value


def finite_float(text: str) -> float:
    """Any finite number."""
    value = _number(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f'must be a finite number, got {text!r}')
    return value


def tilt_deg(text: str) -> float:
    """An initial tilt in degrees, finite and strictly between -90 and 90."""
    value = _number(text)
    if not math.isfinite(value) or not -90.0 < value < 90.0:
        raise argparse.ArgumentTypeError(
            f'must be a finite angle in degrees strictly between -90 and 90, got {text!r}')
    return value


def horizon(text: str) -> int:
    """A prediction horizon N, as :func:`~rwbike_control.strategies.base.check_horizon` allows."""
    try:
        return check_horizon(int(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f'must be {HORIZON_RULE}, got {text!r}') from None


def q_diag(text: str) -> tuple[float, float, float, float]:
    """The diagonal of Q: four comma-separated finite numbers >= 0."""
    parts = [p.strip() for p in text.split(',')]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 4 or not all(math.isfinite(v) and v >= 0 for v in values):
        raise argparse.ArgumentTypeError(
            f'must be 4 comma-separated finite numbers >= 0 (the diagonal of Q for tilt, '
            f'tilt_rate, wheel_angle, wheel_speed), got {text!r}')
    return values


def add_preset(parser: argparse.ArgumentParser) -> None:
    """``--preset paper|table1`` (default ``paper``)."""
    parser.add_argument('--preset', default='paper', choices=sorted(PRESETS),
                        help='model parameters: "paper" reproduces eq. (12), "table1" is '
                             'Table 1 as printed (default: %(default)s)')


def add_json(parser: argparse.ArgumentParser) -> None:
    """``--json``: strict JSON on stdout instead of text."""
    parser.add_argument('--json', action='store_true',
                        help='print strict JSON (for scripts) instead of text')

"""Argument types of the command lines (argparse ``type=``): a bad value becomes
``<prog>: error: argument --x: <why>``, exit status 2, no traceback.

Shared by the nodes' command lines (``ros2 run rwbike_bag record|play``) and the ``rwbike``
commands (:mod:`rwbike_bringup.arguments` re-exports them beside its own): here, in the
interface package, because rwbike_bag must not depend on rwbike_bringup.
"""

from __future__ import annotations

import argparse
import math


def number(text: str) -> float:
    """Any number (``float`` of the text)."""
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a number, got {text!r}') from None


def positive_float(text: str) -> float:
    """A finite number > 0."""
    value = number(text)
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f'must be a finite number > 0, got {text!r}')
    return value


def nonnegative_float(text: str) -> float:
    """A finite number >= 0."""
    value = number(text)
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f'must be a finite number >= 0, got {text!r}')
    return value


def _integer_from(text: str, lowest: int) -> int:
    try:
        value = int(text)
    except ValueError:
        value = lowest - 1
    if value < lowest:
        raise argparse.ArgumentTypeError(f'must be an integer >= {lowest}, got {text!r}')
    return value


def positive_int(text: str) -> int:
    """An integer >= 1 (a count, a queue depth, a number of jobs)."""
    return _integer_from(text, 1)


def nonnegative_int(text: str) -> int:
    """An integer >= 0 (a number of retries, a domain id)."""
    return _integer_from(text, 0)

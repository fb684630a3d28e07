"""Argument types of the command lines (argparse ``type=``): a bad value becomes
``<prog>: error: argument --x: <why>``, exit status 2, no traceback.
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


def positive_int(text: str) -> int:
    """An integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected an integer, got {text!r}') from None
    if value < 1:
        raise argparse.ArgumentTypeError(f'must be an integer >= 1, got {text!r}')
    return value

"""Printing helpers shared by the ``rwbike`` subcommands (plain text and ``--json``).

docs/architecture.md (rwbike_bringup: which module to open).
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np


def to_jsonable(value):
    """Convert numpy arrays/scalars (and nested containers of them) to JSON types.

    Non-finite floats become ``None`` so that the output is strict JSON.
    """
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, complex):
        return {'real': value.real, 'imag': value.imag}
    return value


def print_json(data, out=None) -> None:
    """Print ``data`` as indented strict JSON on ``out`` (stdout by default)."""
    out = sys.stdout if out is None else out
    json.dump(to_jsonable(data), out, indent=2, allow_nan=False)
    out.write('\n')
    out.flush()


def format_matrix(m, fmt: str = '{:10.4f}') -> str:
    """A matrix (or vector) as aligned text rows."""
    arr = np.atleast_2d(np.asarray(m, dtype=float))
    return '\n'.join('  '.join(fmt.format(v) for v in row) for row in arr)


def format_table(headers: list[str], rows: list[list[str]]) -> str:
    """A plain-text table with a header rule, columns padded to their widest cell."""
    widths = [max(len(str(c)) for c in col) for col in zip(headers, *rows)]
    line = '  '.join(str(h).ljust(w) for h, w in zip(headers, widths))
    rule = '  '.join('-' * w for w in widths)
    body = ['  '.join(str(c).ljust(w) for c, w in zip(r, widths)) for r in rows]
    return '\n'.join([line, rule, *body])

"""The figures of a sweep (PNG, matplotlib's Agg canvas: no pyplot, no global state).

- ``recovery_rate.png``: the share of cases recovered, per strategy and sensing (and delay,
  when it varies).
- ``recovered_vs_<column>.png``, one per varying axis: the share recovered against that
  axis (its values on a grid; eight bins of equal count for Monte-Carlo draws), one line
  per strategy and sensing.

docs/recoverability.md (Sweeps).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .config import Case, SweepConfig
from .table import axis_column

#: Bins of a Monte-Carlo axis.
MC_BINS = 8


def _figure(width: float, height: float):
    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


def _group(case: Case, delays: bool) -> str:
    label = f'{case.task.strategy}/{case.task.sensing}'
    return f'{label}/delay {case.task.delay_ticks}' if delays else label


def draw(config: SweepConfig, cases: list[Case], results: dict[int, dict],
         folder: Path) -> list[Path]:
    """Draw the figures of the finished cases into ``folder``; their paths."""
    finished = [c for c in cases if c.index in results]
    if not finished:
        return []
    delays = len(config.delay_ticks) > 1
    recovered = {c.index: results[c.index]['outcome'] == 'recovered' for c in finished}
    groups: dict[str, list[Case]] = defaultdict(list)
    for case in finished:
        groups[_group(case, delays)].append(case)
    paths = []

    fig, ax = _figure(max(6.0, 0.8 * len(groups) + 2), 4.0)
    names = list(groups)
    rates = [100.0 * np.mean([recovered[c.index] for c in groups[n]]) for n in names]
    ax.bar(range(len(names)), rates, color='tab:blue')
    ax.set_xticks(range(len(names)), names, rotation=30, ha='right')
    ax.set_ylabel('recovered (%)')
    ax.set_ylim(0, 105)
    ax.set_title(f'{config.name}: cases recovered ({len(finished)} cases)')
    for i, (rate, name) in enumerate(zip(rates, names)):
        ax.text(i, rate + 1, f'{rate:.0f} % of {len(groups[name])}', ha='center', fontsize=8)
    fig.tight_layout()
    paths.append(folder / 'recovery_rate.png')
    fig.savefig(paths[-1], dpi=110)

    for axis_index, axis in enumerate(config.axes):
        if not axis.varies:
            continue
        column = axis_column(axis.key)
        fig, ax = _figure(6.5, 4.0)
        for name, members in groups.items():
            x = np.array([m.values[axis_index][1] for m in members])
            y = np.array([recovered[m.index] for m in members], dtype=float)
            if axis.low is None:
                centers = np.array(sorted(set(x.tolist())))
                shares = [100.0 * y[x == v].mean() for v in centers]
            else:
                order = np.argsort(x)
                bins = np.array_split(order, min(MC_BINS, x.size))
                centers = [float(np.mean(x[b])) for b in bins if b.size]
                shares = [100.0 * float(np.mean(y[b])) for b in bins if b.size]
            ax.plot(centers, shares, marker='o', label=name)
        ax.set_xlabel(column)
        ax.set_ylabel('recovered (%)')
        ax.set_ylim(-5, 105)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title(f'{config.name}: recovered against {column}')
        fig.tight_layout()
        paths.append(folder / f'recovered_vs_{column}.png')
        fig.savefig(paths[-1], dpi=110)
    return paths

"""The figures of ``rwbike recoverable --plot DIR`` (PNG, matplotlib's Agg canvas).

- ``region_tilt_rate.png``, ``region_wheel_speed.png``: the physically recoverable set (shaded)
  and each strategy's region of attraction (its boundary) in the plane.
- ``design.png``: the physical limit against supply voltage, gear ratio and wheel inertia.
- ``delay.png``: each strategy's recoverable tilt against the input delay.

docs/recoverability.md reads them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

#: Labels of the planes' second axis.
PLANE_LABELS = {'tilt_rate': 'tilt rate (deg/s)', 'wheel_speed': 'wheel speed (rad/s)'}
LINE_STYLES = ('-', '--', ':', '-.')
DESIGN_LABELS = {'voltage_limit_v': 'supply voltage (V)', 'gear_ratio': 'gear ratio N_g',
                 'wheel_inertia_kgm2': 'wheel inertia I2 (kg m^2)'}


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def _column(values) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], dtype=float)


def region_figure(plane: str, data: dict, path: Path) -> Path:
    """One plane's regions (see the module docstring)."""
    fig = Figure(figsize=(6.5, 4.8))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    physical = data['physical']
    y = np.array(physical['values'])
    ax.fill_betweenx(y, _column(physical['lower_deg']), _column(physical['upper_deg']),
                     color='0.85', label='physically recoverable')
    others = [name for name in data if name != 'physical']
    for i, name in enumerate(others):
        # Styles and widths differ: boundaries that coincide stay visible.
        style = {'linestyle': LINE_STYLES[i % len(LINE_STYLES)], 'linewidth': 3.0 - 0.8 * i}
        line, = ax.plot(_column(data[name]['upper_deg']), y, label=name, **style)
        ax.plot(_column(data[name]['lower_deg']), y, color=line.get_color(), **style)
    ax.set_xlabel('tilt (deg)')
    ax.set_ylabel(PLANE_LABELS[plane])
    rest = 'wheel at rest' if plane == 'tilt_rate' else 'tilt rate 0'
    ax.set_title(f'Region of attraction (wheel angle 0, {rest})')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def design_figure(design: dict, path: Path) -> Path:
    """The design view (see the module docstring)."""
    fig = Figure(figsize=(11.0, 3.8))
    FigureCanvasAgg(fig)
    names = [n for n in DESIGN_LABELS if n in design]
    for i, name in enumerate(names):
        ax = fig.add_subplot(1, len(names), i + 1)
        points = design[name]
        ax.plot([p['value'] for p in points], [p['physical_limit_deg'] for p in points],
                marker='o')
        ax.set_xlabel(DESIGN_LABELS[name])
        ax.set_ylabel('physical limit from rest (deg)')
        ax.grid(alpha=0.3)
    fig.suptitle('What moves the limit (each changed alone from the model)')
    return _save(fig, path)


def delay_figure(delay: dict, path: Path) -> Path:
    """Recoverable tilt against input delay (see the module docstring)."""
    fig = Figure(figsize=(6.0, 4.0))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for name, entry in delay.items():
        points = entry['points']
        loss = entry.get('loss_per_tick_pct')
        label = name if loss is None else f'{name} ({loss:.1f} % per tick)'
        ax.plot([p['ticks'] for p in points], [p['recoverable_deg'] for p in points],
                marker='o', label=label)
    ax.set_xlabel('input delay (control ticks of 10 ms)')
    ax.set_ylabel('recoverable tilt from rest (deg)')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def draw(report: dict, folder) -> list[Path]:
    """Every figure the report has data for, into ``folder``; their paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for plane, data in report.get('regions', {}).items():
        paths.append(region_figure(plane, data, folder / f'region_{plane}.png'))
    if report.get('design'):
        paths.append(design_figure(report['design'], folder / 'design.png'))
    if report.get('delay'):
        paths.append(delay_figure(report['delay'], folder / 'delay.png'))
    return paths

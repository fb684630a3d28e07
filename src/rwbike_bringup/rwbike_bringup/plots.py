"""Figures of recorded runs in the style of the paper's Figs. 6–11.

One figure has three panels against time (s): (a) the tilt angle (rad), (b) the reaction
wheel's angular speed (rad/s), (c) the motor voltage input (V, drawn as held steps, with the
±limit dashed). Several runs are overlaid, one line per run in every panel, with a legend.
Matplotlib's Agg canvas is used directly (no pyplot, no display, no global state), so the
figures can be built in tests and inspected (``fig.axes[i].get_lines()``).

The study draws them (docs/reproduction.md, The study over ROS 2).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from rwbike_msgs_py.bag import RunSeries

#: Panel titles as in the paper's captions.
PANEL_TITLES = ('(a) tilt angle', '(b) reaction wheel angular speed',
                '(c) motor voltage input')
Y_LABELS = ('tilt (rad)', 'wheel speed (rad/s)', 'voltage (V)')
#: Label of the ±limit lines; the leading underscore keeps them out of the legend.
LIMIT_LABEL = '_voltage limit'
#: Line styles cycled over the runs, so that runs lying on top of each other stay visible.
LINE_STYLES = ('-', '--', '-.', ':')


def run_figure(runs: Sequence[tuple[str, RunSeries]], voltage_limit_v: float | None = None,
               title: str | None = None) -> Figure:
    """Build the three-panel figure of one or more runs.

    Parameters
    ----------
    runs : sequence of (label, RunSeries)
        The runs to overlay; ``label`` names the run in the legend.
    voltage_limit_v : float, optional
        Draw ``±voltage_limit_v`` as dashed lines in panel (c).
    title : str, optional
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
        With ``fig.axes == [tilt, wheel speed, voltage]``; each run adds one line labelled
        ``label`` to each panel that has data for it.

    Raises
    ------
    ValueError
        If ``runs`` is empty.
    """
    if not runs:
        raise ValueError('run_figure needs at least one run')
    fig = Figure(figsize=(7.0, 8.0), layout='constrained')
    FigureCanvasAgg(fig)
    ax_tilt, ax_wheel, ax_volt = fig.subplots(3, 1, sharex=True)
    for i, (label, series) in enumerate(runs):
        style = {'label': label, 'linestyle': LINE_STYLES[i % len(LINE_STYLES)],
                 'color': f'C{i % 10}'}
        ax_tilt.plot(series.t_tilt_s, series.tilt_rad, **style)
        if series.t_wheel_s.size:
            ax_wheel.plot(series.t_wheel_s, series.wheel_speed_rad_s, **style)
        if series.t_voltage_s.size:
            ax_volt.step(series.t_voltage_s, series.voltage_v, where='post', **style)
    if voltage_limit_v is not None:
        for sign in (1.0, -1.0):
            ax_volt.axhline(sign * voltage_limit_v, linestyle='--', color='0.5',
                            linewidth=0.8, label=LIMIT_LABEL)
    for ax, panel, ylabel in zip(fig.axes, PANEL_TITLES, Y_LABELS):
        ax.set_title(panel, loc='left', fontsize='medium')
        ax.set_ylabel(ylabel)
        ax.grid(True, linewidth=0.3)
        if any(not line.get_label().startswith('_') for line in ax.get_lines()):
            ax.legend(loc='upper right', fontsize='small')
    ax_volt.set_xlabel('time (s)')
    if title:
        fig.suptitle(title)
    return fig


def save_png(fig: Figure, path) -> Path:
    """Write ``fig`` as a PNG (100 dpi), creating the folder; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format='png', dpi=100)
    return path


def plot_runs(runs: Sequence[tuple[str, RunSeries]], path, voltage_limit_v: float | None = None,
              title: str | None = None) -> Path:
    """:func:`run_figure` saved to ``path`` (PNG)."""
    return save_png(run_figure(runs, voltage_limit_v, title), path)

"""The report of ``rwbike recoverable``: which bisections to run, and what they say.

:func:`plan` lists the bisections (:class:`rwbike_control.recovery.tasks.LimitTask`) of the
chosen sections; :func:`compute` runs them on an executor (local processes or Dask: they
are independent); :func:`report` turns the brackets into the report (the JSON of
``--json``). Sections:

- ``physical``: the physical limit from rest (the rest problem, bisected).
- ``strategies``: each strategy's recoverable tilt from rest in the offline closed loop,
  ideal sensing (the headline figure) and offline IMU sensing (tilted either way: the
  smaller is the figure), over the same bracket.
- ``delay``: each strategy's figure with 1..5 ticks of input delay.
- ``regions``: regions of attraction over (tilt, tilt rate) and (tilt, wheel speed).
- ``design``: the physical limit against supply voltage, gear ratio and wheel inertia.

The ROS loop's figure is measured apart (:mod:`rwbike_bringup.recover_ros`): its runs are
processes of their own, one at a time.

How each figure is computed: docs/recoverability.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rwbike_bringup.sweep.executor import Executor
from rwbike_bringup.sweep.progress import Progress
from rwbike_control.recovery import regions
from rwbike_control.recovery.physical import DEFAULT_HORIZON_S, static_tilt_bound_deg
from rwbike_control.recovery.tasks import LimitTask, ModelSpec, run_limit_task
from rwbike_control.strategies import STRATEGIES

SECTIONS = ('physical', 'strategies', 'delay', 'regions', 'design')
DEFAULT_SECTIONS = ('physical', 'strategies', 'delay')
#: Input delays of the ``delay`` section (control ticks).
DELAY_TICKS = (0, 1, 2, 3, 4, 5)
#: Resolutions (°): the headline figures, and the regions and design view.
RESOLUTION_DEG = 1e-4
COARSE_RESOLUTION_DEG = 0.01
#: Rows of each region of attraction.
REGION_ROWS = 9
#: The rest problem of the regions and the design view: 4 s, RK4 at 5 ms, at most 80 IPOPT
#: iterations (their resolution is 0.01°; the headline limit uses the full problem).
COARSE_OCP = {'horizon_s': 4.0, 'substeps': 2, 'max_iter': 80}


@dataclass(frozen=True)
class Settings:
    """What ``rwbike recoverable`` computes.

    Attributes
    ----------
    model : ModelSpec
    voltage_limit_v : float
    sections : tuple of str
    strategies : tuple of str
    resolution_deg, coarse_resolution_deg : float
    horizon_s : float
        The rest problem's horizon.
    region_rows : int
    """

    model: ModelSpec = ModelSpec()
    voltage_limit_v: float = 12.0
    sections: tuple = DEFAULT_SECTIONS
    strategies: tuple = STRATEGIES
    resolution_deg: float = RESOLUTION_DEG
    coarse_resolution_deg: float = COARSE_RESOLUTION_DEG
    horizon_s: float = DEFAULT_HORIZON_S
    region_rows: int = REGION_ROWS

    def __post_init__(self):
        unknown = [s for s in self.sections if s not in SECTIONS]
        if unknown:
            raise ValueError(f'unknown section(s) {unknown}; allowed: {list(SECTIONS)}')
        bad = [s for s in self.strategies if s not in STRATEGIES]
        if bad:
            raise ValueError(f'unknown strategy {bad}; allowed: {list(STRATEGIES)}')


def plan(settings: Settings) -> dict[str, LimitTask]:
    """The bisections of the chosen sections, by label."""
    s, model = settings, settings.model
    common = {'plant': model, 'voltage_limit_v': s.voltage_limit_v}
    tasks: dict[str, LimitTask] = {}
    if 'physical' in s.sections:
        tasks['physical'] = LimitTask('physical', horizon_s=s.horizon_s,
                                      resolution_deg=s.resolution_deg, label='physical',
                                      **common)
    for name in s.strategies:
        # Ideal sensing is symmetric (the model is odd); the IMU's gyro bias is not.
        runs = ((('ideal', 1), ('imu', 1), ('imu', -1)) if 'strategies' in s.sections
                else ())
        for sensing, direction in runs:
            label = f'strategy/{name}/{sensing}' + ('-' if direction < 0 else '')
            tasks[label] = LimitTask('strategy', strategy=name, sensing=sensing,
                                     direction=direction, resolution_deg=s.resolution_deg,
                                     label=label, **common)
        if 'delay' in s.sections:
            for ticks in DELAY_TICKS:
                label = f'delay/{name}/{ticks}'
                if ticks == 0 and 'strategies' in s.sections:
                    continue  # the ideal strategy figure
                tasks[label] = LimitTask('strategy', strategy=name, delay_ticks=ticks,
                                         resolution_deg=s.resolution_deg, label=label,
                                         **common)
    if 'regions' in s.sections:
        for plane in regions.PLANES:
            tasks.update(regions.region_tasks(model, plane, s.region_rows,
                                              s.coarse_resolution_deg, s.voltage_limit_v,
                                              s.strategies, **COARSE_OCP))
    if 'design' in s.sections:
        tasks.update(regions.design_tasks(model, s.coarse_resolution_deg, s.voltage_limit_v,
                                          **COARSE_OCP))
    return tasks


@dataclass
class Computed:
    """The brackets of a plan: ``results[label]`` (see ``run_limit_task``), ``lost``."""

    results: dict = field(default_factory=dict)
    lost: dict = field(default_factory=dict)
    wall_s: float = 0.0


def compute(tasks: dict[str, LimitTask], executor: Executor, progress_stream=None) -> Computed:
    """Run the bisections on ``executor`` (longest first); what came back."""
    labels = list(tasks)
    # The rest problems take the longest: start them first so the workers end together.
    order = sorted(range(len(labels)), key=lambda i: tasks[labels[i]].kind != 'physical')
    out = Computed()
    progress = Progress(len(labels), what='bisections', stream=progress_stream)

    def on_done(i: int, value: dict) -> None:
        out.results[labels[i]] = value
        progress.update(done=1)

    def on_lost(i: int, reason: str) -> None:
        out.lost[labels[i]] = reason
        progress.update(lost=1)

    executor.run(run_limit_task, [(i, tasks[labels[i]]) for i in order], on_done, on_lost)
    out.wall_s = progress.clock() - progress.start
    return out


def _fraction(value: float | None, limit: float | None) -> float | None:
    if value is None or not limit:
        return None
    return value / limit


def _figure(result: dict | None, limit: dict | None) -> dict | None:
    if result is None:
        return None
    lo = result['lo_deg']
    physical_lo = limit['lo_deg'] if limit else None
    return {'recoverable_deg': lo, 'bracket_deg': [lo, result['hi_deg']],
            'fraction_of_limit': _fraction(lo, physical_lo),
            'not_above_limit': None if limit is None else lo <= limit['lo_deg']}


def report(settings: Settings, computed: Computed) -> dict:
    """The report (plain data) of what was computed (see the module docstring)."""
    r = computed.results
    params = settings.model.params()
    physical = r.get('physical')
    out = {
        'preset': settings.model.preset,
        'model_overrides': dict(settings.model.overrides),
        'voltage_limit_v': settings.voltage_limit_v,
        'horizon_s': settings.horizon_s,
        'resolution_deg': settings.resolution_deg,
        'static_bound_deg': static_tilt_bound_deg(params, settings.voltage_limit_v),
        'physical_limit_deg': physical['lo_deg'] if physical else None,
        'physical_limit_bracket_deg': ([physical['lo_deg'], physical['hi_deg']]
                                       if physical else None),
        'strategies': {},
    }
    for name in settings.strategies:
        entry = _figure(r.get(f'strategy/{name}/ideal'), physical) or {}
        both = {way: r[key]['lo_deg'] for way, key in
                (('positive', f'strategy/{name}/imu'), ('negative', f'strategy/{name}/imu-'))
                if key in r}
        if both:
            worst = min(both.values())
            entry['imu_recoverable_deg'] = worst
            entry['imu_fraction_of_limit'] = _fraction(worst, physical and physical['lo_deg'])
            entry['imu_by_direction_deg'] = both
        if entry:
            out['strategies'][name] = entry
    if 'delay' in settings.sections:
        out['delay'] = {}
        for name in settings.strategies:
            points = []
            for ticks in DELAY_TICKS:
                key = (f'strategy/{name}/ideal' if ticks == 0 and 'strategies'
                       in settings.sections else f'delay/{name}/{ticks}')
                if key in r:
                    points.append({'ticks': ticks, 'recoverable_deg': r[key]['lo_deg'],
                                   'fraction_of_limit': _fraction(
                                       r[key]['lo_deg'], physical and physical['lo_deg'])})
            entry = {'points': points}
            if len(points) >= 2 and points[0]['recoverable_deg']:
                slope = np.polyfit([p['ticks'] for p in points],
                                   [p['recoverable_deg'] for p in points], 1)[0]
                entry['loss_per_tick_pct'] = -100.0 * slope / points[0]['recoverable_deg']
            out['delay'][name] = entry
    if 'regions' in settings.sections:
        out['regions'] = {}
        for plane in regions.PLANES:
            who = ('physical', *settings.strategies)
            out['regions'][plane] = {
                name: regions.region_boundary(plane, settings.region_rows, {
                    i: r[f'{plane}/{name}/{i}']['lo_deg'] for i in range(settings.region_rows)
                    if f'{plane}/{name}/{i}' in r})
                for name in who}
    if 'design' in settings.sections:
        out['design'] = {}
        for label, value in sorted(r.items()):
            if label.startswith('design/'):
                _, quantity, x = label.split('/')
                out['design'].setdefault(quantity, []).append(
                    {'value': float(x), 'physical_limit_deg': value['lo_deg']})
        for points in out['design'].values():
            points.sort(key=lambda p: p['value'])
    out['lost'] = dict(computed.lost)
    out['wall_s'] = computed.wall_s
    return out

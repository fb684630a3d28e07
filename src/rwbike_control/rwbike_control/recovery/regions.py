"""Regions of attraction and the design view as sets of bisections (pure, no ROS).

**Regions.** The states from which the bike can be brought back form, for the linear model,
a strip ``|z_u| < c`` around the stable manifold: ``z_u = l·x`` is the unstable mode (``l``
the left eigenvector of A for its positive eigenvalue), and bounded voltage can only hold
a bounded ``z_u``. So in a plane of (tilt, tilt rate) or (tilt, wheel speed), along each
row of constant rate (or wheel speed) the recoverable tilts are an interval around the
strip's centre line ``z_u = 0``. :func:`region_tasks` bisects its upper end from that
centre for every row; the lower end of row ``r`` is minus the upper end of row ``-r``
(the model is odd: ``f(-x, -V) = -f(x, V)``), so the rows are symmetric about 0.

**Design view.** :func:`design_tasks`: the physical limit from rest against the supply
voltage, the gear ratio and the wheel's inertia, each changed alone from the model.
"""

from __future__ import annotations

import math

import numpy as np

from rwbike_plant.model import BikeParameters, linear_model

from .physical import static_tilt_bound_deg
from .tasks import LimitTask, ModelSpec

#: The planes: the state index of the second axis, its unit, the default half-width of
#: the rows, and how a row value becomes the state's unit.
PLANES = {
    'tilt_rate': {'index': 1, 'unit': 'deg/s', 'half_width': 20.0, 'to_state': math.radians},
    'wheel_speed': {'index': 3, 'unit': 'rad/s', 'half_width': 20.0, 'to_state': float},
}
#: Design view: supply voltages (V), gear ratios, and wheel inertias as factors of the
#: model's.
DESIGN_VOLTAGES_V = (6.0, 9.0, 12.0, 15.0, 18.0, 24.0)
DESIGN_GEAR_RATIOS = (10.0, 15.0, 20.0, 25.0, 30.0, 40.0, 50.0)
DESIGN_INERTIA_FACTORS = (0.5, 0.75, 1.0, 1.5, 2.0, 3.0)


def unstable_mode(params: BikeParameters) -> np.ndarray:
    """``l`` with ``l[0] = 1``: the unstable mode ``z_u = l·x`` of the linear model."""
    A, _ = linear_model(params)
    values, vectors = np.linalg.eig(A.T)
    i = int(np.argmax(values.real))
    left = vectors[:, i].real
    return left / left[0]


def row_values(plane: str, rows: int, half_width: float | None = None) -> tuple:
    """The row values of ``plane``: ``rows`` (odd, ≥ 3) evenly from -half-width to +."""
    if plane not in PLANES:
        raise ValueError(f'unknown plane {plane!r}; allowed: {list(PLANES)}')
    if isinstance(rows, bool) or not isinstance(rows, int) or rows < 3 or rows % 2 == 0:
        raise ValueError(f'rows must be an odd integer >= 3, got {rows!r}')
    width = PLANES[plane]['half_width'] if half_width is None else float(half_width)
    return tuple(float(v) for v in np.linspace(-width, width, rows))


def centre_tilt_deg(params: BikeParameters, plane: str, value: float) -> float:
    """The tilt (°) on the strip's centre line ``z_u = 0`` in row ``value`` of ``plane``."""
    spec = PLANES[plane]
    left = unstable_mode(params)
    return -math.degrees(left[spec['index']] * spec['to_state'](value))


def region_tasks(plant: ModelSpec, plane: str, rows: int, resolution_deg: float,
                 voltage_limit_v: float = 12.0, strategies: tuple = (),
                 controller: ModelSpec | None = None, **options) -> dict[str, LimitTask]:
    """The bisections of a region of ``plane``: physical, and for each of ``strategies``.

    Returns
    -------
    dict
        ``{'<plane>/<who>/<row index>': LimitTask}``, ``who`` being ``physical`` or a
        strategy's name. Further ``options`` (``horizon_s``, ``duration_s``) go to every
        task.
    """
    params = plant.params()
    span = 2.0 * static_tilt_bound_deg(params, voltage_limit_v)
    index = PLANES[plane]['index']
    tasks = {}
    for r, value in enumerate(row_values(plane, rows)):
        base = [0.0, 0.0, 0.0, 0.0]
        base[index] = PLANES[plane]['to_state'](value)
        centre = centre_tilt_deg(params, plane, value)
        common = dict(plant=plant, voltage_limit_v=voltage_limit_v, base=tuple(base),
                      lo_deg=centre, hi_deg=centre + span, resolution_deg=resolution_deg,
                      **options)
        tasks[f'{plane}/physical/{r}'] = LimitTask('physical', label=f'{plane}/physical/{r}',
                                                   **common)
        for name in strategies:
            label = f'{plane}/{name}/{r}'
            tasks[label] = LimitTask('strategy', strategy=name, controller=controller,
                                     label=label, **common)
    return tasks


def region_boundary(plane: str, rows: int, upper: dict[int, float]) -> dict:
    """The interval of recoverable tilts of each row from the upper ends of all rows.

    Parameters
    ----------
    upper : dict
        ``{row index: upper end (°)}`` (a row missing: unknown).

    Returns
    -------
    dict
        ``values`` (the rows, in the plane's unit), ``upper_deg``, ``lower_deg`` (None where
        unknown).
    """
    values = row_values(plane, rows)
    lower = [(-upper[rows - 1 - r]) if (rows - 1 - r) in upper else None
             for r in range(rows)]
    return {'values': list(values), 'unit': PLANES[plane]['unit'],
            'upper_deg': [upper.get(r) for r in range(rows)], 'lower_deg': lower}


def design_tasks(model: ModelSpec, resolution_deg: float, voltage_limit_v: float = 12.0,
                 **options) -> dict[str, LimitTask]:
    """The physical limit from rest for each design change (see the module docstring).

    Returns
    -------
    dict
        ``{'design/<quantity>/<value>': LimitTask}`` for ``voltage_limit_v``,
        ``gear_ratio`` and ``wheel_inertia_kgm2``.
    """
    params = model.params()
    tasks = {}
    for voltage in DESIGN_VOLTAGES_V:
        label = f'design/voltage_limit_v/{voltage:g}'
        tasks[label] = LimitTask('physical', plant=model, voltage_limit_v=voltage,
                                 resolution_deg=resolution_deg, label=label, **options)
    changes = [('gear_ratio', g) for g in DESIGN_GEAR_RATIOS]
    changes += [('wheel_inertia_kgm2', params.wheel_inertia_kgm2 * f)
                for f in DESIGN_INERTIA_FACTORS]
    for name, value in changes:
        label = f'design/{name}/{value:g}'
        changed = ModelSpec.of(model.preset, **{**dict(model.overrides), name: value})
        tasks[label] = LimitTask('physical', plant=changed, voltage_limit_v=voltage_limit_v,
                                 resolution_deg=resolution_deg, label=label, **options)
    return tasks

"""A sweep's configuration (YAML) and the cases it makes (pure, no ROS).

A sweep is a grid or a Monte-Carlo study of the offline closed loop over initial states,
strategies, sensing, input delay and model errors between the controller's model and the
plant (docs/recoverability.md has the format with an example)::

    mode: monte_carlo            # or grid
    samples: 40                  # monte_carlo: draws; each is run with every strategy/sensing
    seed: 11                     # root of numpy.random.SeedSequence
    strategies: [lqr, lmpc, nmpc]
    sensing: [ideal]
    initial_state:
      tilt_deg: {min: 1.0, max: 3.0}
    model_errors:                # relative error of the plant: plant = model x (1 + error)
      bike_mass_kg: {min: -0.2, max: 0.2}

A value is a number (fixed), a list (grid: its values; Monte-Carlo: one of them, equally
likely), ``{min, max, steps}`` (grid: evenly spaced) or ``{min, max}`` (Monte-Carlo:
uniform). Everything is checked before any work starts; an error names the key.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from ament_index_python.packages import get_package_share_directory

from rwbike_control.recovery.tasks import CaseTask, ModelSpec
from rwbike_control.sensing import SENSING_MODES
from rwbike_control.strategies import STRATEGIES
from rwbike_plant.model import PRESETS, BikeParameters

MODES = ('grid', 'monte_carlo')
#: Initial-state axes, in case order, and their unit conversion to the state.
STATE_AXES = ('tilt_deg', 'tilt_rate_deg_s', 'wheel_speed_rad_s')
#: Top-level keys of a sweep file.
KEYS = ('name', 'description', 'mode', 'samples', 'seed', 'preset', 'voltage_limit_v',
        'duration_s', 'delay_ticks', 'strategies', 'sensing', 'initial_state',
        'model_errors')
#: Model parameters a sweep may perturb.
MODEL_ERROR_KEYS = tuple(f.name for f in dataclasses.fields(BikeParameters))
#: Limits of the scalar settings.
MAX_DURATION_S = 60.0
MAX_CASES = 1_000_000


class ConfigError(ValueError):
    """A sweep file that cannot be run; the message names the key."""


@dataclass(frozen=True)
class Axis:
    """One varying (or fixed) quantity of a sweep.

    Attributes
    ----------
    key : str
        ``initial_state.<name>`` or ``model_errors.<name>``.
    values : tuple of float
        Grid values, or the choices of a Monte-Carlo list.
    low, high : float or None
        A Monte-Carlo uniform range.
    """

    key: str
    values: tuple = ()
    low: float | None = None
    high: float | None = None

    @property
    def varies(self) -> bool:
        """More than one value."""
        return self.low is not None or len(self.values) > 1

    def draw(self, rng: np.random.Generator) -> float:
        """One Monte-Carlo value (one generator call whether fixed or not)."""
        u = float(rng.random())
        if self.low is not None:
            return self.low + (self.high - self.low) * u
        return self.values[min(int(u * len(self.values)), len(self.values) - 1)]


@dataclass(frozen=True)
class SweepConfig:
    """A checked sweep (see the module docstring for the keys)."""

    name: str
    description: str
    mode: str
    samples: int
    seed: int
    preset: str
    voltage_limit_v: float
    duration_s: float
    delay_ticks: tuple
    strategies: tuple
    sensing: tuple
    axes: tuple

    def as_dict(self) -> dict:
        """Plain data (saved beside the results)."""
        return dataclasses.asdict(self)

    def fingerprint(self) -> str:
        """A digest of everything that decides the cases (the name and text aside)."""
        data = self.as_dict()
        data.pop('name')
        data.pop('description')
        text = json.dumps(data, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @property
    def error_keys(self) -> tuple:
        """The model parameters with an error axis."""
        return tuple(a.key.split('.', 1)[1] for a in self.axes
                     if a.key.startswith('model_errors.'))


@dataclass(frozen=True)
class Case:
    """A case of a sweep: its place in the table and the task a worker runs."""

    index: int
    sample: int
    values: tuple        # ((axis key, value), ...) in axis order
    task: CaseTask


def _fail(key: str, message: str):
    raise ConfigError(f'{key}: {message}')


def _number(key: str, value, integer: bool = False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _fail(key, f'must be a number, got {value!r}')
    if not math.isfinite(value):
        _fail(key, f'must be finite, got {value!r}')
    if integer and int(value) != value:
        _fail(key, f'must be an integer, got {value!r}')
    return int(value) if integer else float(value)


def _names(key: str, value, allowed) -> tuple:
    items = [value] if isinstance(value, str) else value
    if not isinstance(items, list) or not items:
        _fail(key, f'must be a non-empty list of {list(allowed)}, got {value!r}')
    for item in items:
        if item not in allowed:
            _fail(key, f'unknown value {item!r}; allowed: {list(allowed)}')
    if len(set(items)) != len(items):
        _fail(key, f'lists a value twice: {items}')
    return tuple(items)


def _axis(key: str, spec, mode: str, low_limit: float, high_limit: float,
          what: str) -> Axis:
    def check(name, v):
        v = _number(name, v)
        if not low_limit < v < high_limit:
            _fail(name, f'{v!r} is out of range: {what}')
        return v

    if isinstance(spec, dict):
        unknown = sorted(set(spec) - {'min', 'max', 'steps'})
        if unknown:
            _fail(key, f'unknown key(s) {unknown}; a range has min, max (and steps for a grid)')
        if 'min' not in spec or 'max' not in spec:
            _fail(key, 'a range needs both min and max')
        low, high = check(f'{key}.min', spec['min']), check(f'{key}.max', spec['max'])
        if low > high:
            _fail(key, f'impossible range: min {low!r} > max {high!r}')
        if mode == 'grid':
            if 'steps' not in spec:
                _fail(key, 'a grid range needs steps (the number of values)')
            steps = _number(f'{key}.steps', spec['steps'], integer=True)
            if steps < 1:
                _fail(f'{key}.steps', f'must be >= 1, got {steps}')
            if steps == 1 and low != high:
                _fail(key, f'one step cannot span min {low!r} to max {high!r}')
            return Axis(key, tuple(float(v) for v in np.linspace(low, high, steps)))
        if 'steps' in spec:
            _fail(key, 'steps is for a grid; a Monte-Carlo range is {min, max}')
        return Axis(key, (), low, high) if low < high else Axis(key, (low,))
    if isinstance(spec, list):
        if not spec:
            _fail(key, 'empty list: nothing to sweep over')
        return Axis(key, tuple(check(f'{key}[{i}]', v) for i, v in enumerate(spec)))
    return Axis(key, (check(key, spec),))


def parse(data, name: str = 'sweep') -> SweepConfig:
    """Check a sweep's data (the YAML's mapping) and return its configuration.

    Raises
    ------
    ConfigError
        For an unknown key, a bad or impossible value, or an empty grid; the message
        names the key.
    """
    if not isinstance(data, dict):
        raise ConfigError(f'a sweep file must be a mapping of keys {list(KEYS)}, got '
                          f'{type(data).__name__}')
    unknown = sorted(set(data) - set(KEYS))
    if unknown:
        raise ConfigError(f'unknown key(s) {unknown}; allowed: {list(KEYS)}')
    mode = data.get('mode', 'grid')
    if mode not in MODES:
        _fail('mode', f'unknown mode {mode!r}; allowed: {list(MODES)}')
    samples = _number('samples', data.get('samples', 1), integer=True)
    if mode == 'grid' and 'samples' in data:
        _fail('samples', 'is for mode monte_carlo; a grid runs each combination once')
    if samples < 1:
        _fail('samples', f'must be >= 1, got {samples}')
    seed = _number('seed', data.get('seed', 0), integer=True)
    if seed < 0:
        _fail('seed', f'must be >= 0, got {seed}')
    preset_name = data.get('preset', 'paper')
    if preset_name not in PRESETS:
        _fail('preset', f'unknown preset {preset_name!r}; allowed: {sorted(PRESETS)}')
    voltage = _number('voltage_limit_v', data.get('voltage_limit_v', 12.0))
    if not 0 < voltage <= 48:
        _fail('voltage_limit_v', f'must be in (0, 48] V, got {voltage!r}')
    duration = _number('duration_s', data.get('duration_s', 6.0))
    if not 1.0 <= duration <= MAX_DURATION_S:
        _fail('duration_s', f'must be from 1 to {MAX_DURATION_S:g} s (the last second '
                            f'decides recovery), got {duration!r}')
    delays = data.get('delay_ticks', 0)
    delays = delays if isinstance(delays, list) else [delays]
    if not delays:
        _fail('delay_ticks', 'empty list: nothing to sweep over')
    delays = tuple(_number(f'delay_ticks[{i}]', d, integer=True) for i, d in enumerate(delays))
    if any(d < 0 or d > 100 for d in delays):
        _fail('delay_ticks', f'must be integers from 0 to 100, got {list(delays)}')
    strategies = _names('strategies', data.get('strategies', list(STRATEGIES)), STRATEGIES)
    sensing = _names('sensing', data.get('sensing', ['ideal']), SENSING_MODES)
    axes = []
    state = data.get('initial_state', {}) or {}
    if not isinstance(state, dict):
        _fail('initial_state', f'must be a mapping of {list(STATE_AXES)}')
    bad = sorted(set(state) - set(STATE_AXES))
    if bad:
        _fail('initial_state', f'unknown key(s) {bad}; allowed: {list(STATE_AXES)}')
    limits = {'tilt_deg': (-90.0, 90.0, 'a tilt strictly between -90 and 90 deg'),
              'tilt_rate_deg_s': (-1000.0, 1000.0, 'a tilt rate within +-1000 deg/s'),
              'wheel_speed_rad_s': (-1000.0, 1000.0, 'a wheel speed within +-1000 rad/s')}
    for key in STATE_AXES:
        low, high, what = limits[key]
        axes.append(_axis(f'initial_state.{key}', state.get(key, 0.0), mode, low, high, what))
    errors = data.get('model_errors', {}) or {}
    if not isinstance(errors, dict):
        _fail('model_errors', 'must be a mapping of model parameters to relative errors')
    bad = sorted(set(errors) - set(MODEL_ERROR_KEYS))
    if bad:
        _fail('model_errors', f'unknown parameter(s) {bad}; allowed: {list(MODEL_ERROR_KEYS)}')
    for key in sorted(errors):
        axes.append(_axis(f'model_errors.{key}', errors[key], mode, -1.0, 10.0,
                          'a relative error above -1 (the parameter stays > 0) and below 10'))
    config = SweepConfig(
        name=str(data.get('name', name)), description=str(data.get('description', '')),
        mode=mode, samples=samples, seed=seed, preset=preset_name, voltage_limit_v=voltage,
        duration_s=duration, delay_ticks=delays, strategies=strategies, sensing=sensing,
        axes=tuple(axes))
    count = case_count(config)
    if count > MAX_CASES:
        raise ConfigError(f'the sweep has {count} cases; at most {MAX_CASES} are allowed')
    return config


def case_count(config: SweepConfig) -> int:
    """How many cases the sweep has."""
    per_point = len(config.strategies) * len(config.sensing) * len(config.delay_ticks)
    if config.mode == 'monte_carlo':
        return config.samples * per_point
    return per_point * math.prod(len(a.values) for a in config.axes)


def bundled_dir() -> Path:
    """The folder of the bundled example sweeps (``share/rwbike_bringup/sweeps``)."""
    return Path(get_package_share_directory('rwbike_bringup')) / 'sweeps'


def load(source: str) -> SweepConfig:
    """The sweep in file ``source``, or the bundled example of that name.

    Raises
    ------
    ConfigError
        If there is no such file or example, it is not YAML, or it does not check.
    """
    path = Path(source)
    if not path.is_file():
        bundled = bundled_dir() / f'{source}.yaml'
        if '/' in source or not bundled.is_file():
            names = sorted(p.stem for p in bundled_dir().glob('*.yaml'))
            raise ConfigError(f'no sweep file {source!r} and no bundled example of that '
                              f'name; bundled examples: {names}')
        path = bundled
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f'{path} is not valid YAML: {exc}') from None
    return parse(data, name=path.stem)


def _seeds(seed: int, count: int) -> list[np.random.SeedSequence]:
    return np.random.SeedSequence(seed).spawn(count)


def _noise_seed(sequence: np.random.SeedSequence) -> int:
    return int(sequence.generate_state(1, dtype=np.uint32)[0])


def _points(config: SweepConfig) -> list[tuple[tuple, int]]:
    """The sample points: ((axis value, ...), noise seed) each."""
    if config.mode == 'grid':
        grid = list(itertools.product(*(a.values for a in config.axes)))
        return [(point, _noise_seed(s)) for point, s in zip(grid, _seeds(config.seed,
                                                                           len(grid)))]
    points = []
    for sequence in _seeds(config.seed, config.samples):
        draws, noise = sequence.spawn(2)
        rng = np.random.default_rng(draws)
        points.append((tuple(a.draw(rng) for a in config.axes), _noise_seed(noise)))
    return points


def build_cases(config: SweepConfig) -> list[Case]:
    """Every case, in table order: each sample point with every strategy, sensing, delay.

    The same point (initial state, model errors, noise seed) is run with every strategy,
    so they are compared on the same draws. Seeds come from
    ``numpy.random.SeedSequence(config.seed)``.
    """
    controller = ModelSpec(config.preset)
    cases = []
    for sample, (point, noise_seed) in enumerate(_points(config)):
        values = dict(zip((a.key for a in config.axes), point))
        x0 = (math.radians(values['initial_state.tilt_deg']),
              math.radians(values['initial_state.tilt_rate_deg_s']), 0.0,
              values['initial_state.wheel_speed_rad_s'])
        factors = {key: 1.0 + values[f'model_errors.{key}'] for key in config.error_keys}
        plant = controller.scaled(**factors) if factors else controller
        for strategy, sensing, delay in itertools.product(config.strategies, config.sensing,
                                                          config.delay_ticks):
            task = CaseTask(strategy=strategy, sensing=sensing, x0=x0, plant=plant,
                            controller=controller, duration_s=config.duration_s,
                            voltage_limit_v=config.voltage_limit_v, delay_ticks=delay,
                            noise_seed=noise_seed)
            cases.append(Case(len(cases), sample, tuple(values.items()), task))
    return cases

"""Declaring a node's parameters with descriptors and validating them when they are set.

Every rwbike node declares its parameters through this module, so that each one has a
``ParameterDescriptor`` (description, range, read-only flag) that ``ros2 param describe``
shows, and every change — at start-up (``-p name:=value``) or at run time
(``ros2 param set``, a parameter client) — is checked by one validator, in the on-set
callback, without side effects.

Usage in a node::

    from rwbike_msgs_py import params

    class MyNode(Node):
        def __init__(self):
            super().__init__('my_node')
            self.gain = params.declare(self, 'gain', 0.5, 'Weight of the accelerometer.',
                                       range=(0.0, 1.0), min_exclusive=True)
            self.mode = params.declare(self, 'mode', 'fast', 'Which mode.',
                                       choices=('fast', 'slow'), read_only=True)
            # Cross-parameter rules see the values as they would be after the change:
            params.rules(self).add_check(
                lambda v: None if v['lo'] <= v['hi'] else 'lo must be <= hi')
            # Side effects (applying a change) belong in a post-set callback:
            self.add_post_set_parameters_callback(self._apply)

``declare`` raises ``ValueError`` (naming the parameter, the value and what is allowed) when
the start-up value is refused; :func:`rwbike_msgs_py.entry.run_node` (every executable's
``main``) turns that into a one-line message and exit status 2.
At run time a refused change returns ``SetParametersResult(successful=False,
reason='gain: 2.0 is outside [0, 1]')`` to the caller and the node keeps running.

Notes on rclpy 7.1 (Jazzy) behaviour that this module relies on:

- rclpy applies the descriptor's ``FloatingPointRange``/``IntegerRange`` before any on-set
  callback, and reports a violation in its own words (``Parameter gain out of range Min: 0.0,
  Max: 1.0, value: 2.0``); the bound values themselves are accepted. Exclusive bounds,
  non-finite numbers (``inf`` passes an infinite range), choices and custom checks are
  this module's validator.
- The type of a parameter is fixed by its default: setting ``1`` (an integer) on a ``double``
  parameter is refused by rclpy ("Wrong parameter type"); write ``1.0``.
- ``declare_parameter`` runs the on-set callbacks too, so the start-up value is validated.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.parameter import Parameter

#: A check of one value: returns ``None`` when the value is fine, else the reason (a sentence
#: that names what is allowed; the validator prefixes it with the parameter name).
ValueCheck = Callable[[object], 'str | None']
#: A check across parameters: gets every declared value as it would be after the change.
CrossCheck = Callable[[Mapping[str, object]], 'str | None']

# IntegerRange is int64 on the wire.
_INT64_MAX = 2 ** 63 - 1


@dataclass(frozen=True)
class ParameterRule:
    """What one parameter may hold.

    Attributes
    ----------
    name : str
    default : bool, int, float, str or a non-empty list of one of them
        The default value; it also fixes the parameter's type.
    description : str
        What the parameter means, with its unit (shown by ``ros2 param describe``).
    range : tuple (lo, hi) or None
        Inclusive bounds for a number (``lo``/``hi`` may be ``None`` or ±inf for no bound).
        For a numeric array, every element must lie in the range.
    min_exclusive : bool
        The lower bound itself is not allowed (``range=(0, None), min_exclusive=True`` means
        "> 0").
    choices : sequence or None
        The only values allowed (strings or numbers).
    read_only : bool
        Settable at start-up only (``-p``/params file), refused at run time.
    check : callable or None
        Further rule on the value: ``check(value) -> None | reason``.
    allow_nonfinite : bool
        Accept NaN and ±inf for a float parameter (off by default: they are refused).
    """

    name: str
    default: object
    description: str
    range: tuple | None = None
    min_exclusive: bool = False
    choices: Sequence | None = None
    read_only: bool = False
    check: ValueCheck | None = None
    allow_nonfinite: bool = False

    def __post_init__(self):
        if isinstance(self.default, (list, tuple)) and len(self.default) == 0:
            raise ValueError(f'parameter {self.name}: an empty list default cannot fix the '
                             'type; give one element or use a string parameter')
        if self.range is not None and len(self.range) != 2:
            raise ValueError(f'parameter {self.name}: range must be (lo, hi), got '
                             f'{self.range!r}')
        if self.choices is not None and self.problem(self.default) is not None:
            raise ValueError(f'parameter {self.name}: default {self.default!r} is not one '
                             f'of {list(self.choices)}')

    @property
    def bounds(self) -> tuple[float, float]:
        """``(lo, hi)`` with missing bounds as ∓inf."""
        if self.range is None:
            return (-math.inf, math.inf)
        lo, hi = self.range
        return (-math.inf if lo is None else lo, math.inf if hi is None else hi)

    def range_text(self) -> str:
        """The allowed interval as text, e.g. ``(0, 1]`` or ``[0, inf)``."""
        lo, hi = self.bounds
        left = '(' if self.min_exclusive or lo == -math.inf else '['
        right = ')' if hi == math.inf else ']'
        return f'{left}{_fmt(lo)}, {_fmt(hi)}{right}'

    def descriptor(self) -> ParameterDescriptor:
        """The ``ParameterDescriptor`` announced for this parameter."""
        desc = ParameterDescriptor(description=self.description, read_only=self.read_only)
        constraints = []
        if self.range is not None:
            lo, hi = self.bounds
            sample = self.default[0] if isinstance(self.default, (list, tuple)) else self.default
            if isinstance(sample, bool):
                pass
            elif isinstance(sample, int):
                desc.integer_range = [IntegerRange(
                    from_value=int(max(lo, -_INT64_MAX)), to_value=int(min(hi, _INT64_MAX)),
                    step=1)]
            elif isinstance(sample, float):
                desc.floating_point_range = [FloatingPointRange(
                    from_value=float(lo), to_value=float(hi), step=0.0)]
            constraints.append(f'in {self.range_text()}')
        if self.choices is not None:
            constraints.append('one of ' + ', '.join(str(c) for c in self.choices))
        if self.read_only:
            constraints.append('read-only at run time')
        desc.additional_constraints = '; '.join(constraints)
        return desc

    def problem(self, value) -> str | None:
        """Why ``value`` is not allowed (a sentence naming the value), or ``None`` if it is.

        Pure: usable without a node (e.g. to check a YAML file).
        """
        values = value if isinstance(value, (list, tuple)) else [value]
        for v in values:
            if isinstance(v, float) and not self.allow_nonfinite and not math.isfinite(v):
                return f'{self.name}: {v} is not a finite number'
            if self.range is not None and isinstance(v, (int, float)) \
                    and not isinstance(v, bool):
                lo, hi = self.bounds
                if not (lo <= v <= hi) or (self.min_exclusive and v == lo):
                    return f'{self.name}: {v!r} is outside {self.range_text()}'
        if self.choices is not None and value not in self.choices:
            return (f'{self.name}: {value!r} is not allowed; choose one of '
                    f'{", ".join(repr(c) for c in self.choices)}')
        if self.check is not None:
            reason = self.check(value)
            if reason:
                return f'{self.name}: {value!r}: {reason}'
        return None


class ParameterRules:
    """The declared parameters of one node, their rules, and the on-set validator.

    Creating it registers :meth:`validate` as an on-set-parameters callback of the node.
    Parameters that were not declared through it are left alone (other parts of a node may
    own them, e.g. ``use_sim_time``).
    """

    def __init__(self, node):
        self._node = node
        self._rules: dict[str, ParameterRule] = {}
        self._cross_checks: list[CrossCheck] = []
        node.add_on_set_parameters_callback(self.validate)

    @property
    def names(self) -> tuple[str, ...]:
        """Names of the parameters declared through this object, in declaration order."""
        return tuple(self._rules)

    def rule(self, name: str) -> ParameterRule:
        """The rule of a declared parameter."""
        return self._rules[name]

    def declare(self, name: str, default, description: str, *, range: tuple | None = None,
                min_exclusive: bool = False, choices: Sequence | None = None,
                read_only: bool = False, check: ValueCheck | None = None,
                allow_nonfinite: bool = False):
        """Declare one parameter with its descriptor; return its (start-up) value.

        Parameters are those of :class:`ParameterRule`.

        Raises
        ------
        ValueError
            If the value given at start-up is refused (wrong type, out of range, not one of
            the choices, failed check); the message names the parameter, the value and what
            is allowed.
        """
        rule = ParameterRule(name, default, description, range=range,
                             min_exclusive=min_exclusive, choices=choices, read_only=read_only,
                             check=check, allow_nonfinite=allow_nonfinite)
        self._rules[name] = rule
        try:
            param = self._node.declare_parameter(name, default, rule.descriptor())
        except InvalidParameterTypeException as err:
            del self._rules[name]
            raise ValueError(f'parameter {name} refused at start-up: it takes a value of the '
                             f'type of {default!r} ({str(err).removesuffix(f": {name}")})'
                             ) from None
        except InvalidParameterValueException as err:
            del self._rules[name]
            # rclpy's text is "Invalid parameter value (v) for parameter. Reason: r: name".
            text = str(err)
            reason = text.split('Reason: ', 1)[-1].removesuffix(f': {name}')
            raise ValueError(f'parameter {name} refused at start-up: {reason} (allowed: '
                             f'{rule.descriptor().additional_constraints})') from None
        return param.value

    def add_check(self, check: CrossCheck) -> None:
        """Add a rule across parameters, run on every change after the per-value rules.

        ``check(values)`` gets ``{name: value}`` for every declared parameter as it would be
        after the change and returns ``None`` or the reason for refusing.
        """
        self._cross_checks.append(check)

    def values(self, changes: Iterable[Parameter] = ()) -> dict[str, object]:
        """Current values of the declared parameters, with ``changes`` applied on top."""
        current = {}
        for name in self._rules:
            if self._node.has_parameter(name):
                current[name] = self._node.get_parameter(name).value
        for p in changes:
            if p.name in self._rules:
                current[p.name] = p.value
        return current

    def validate(self, parameters: list[Parameter]) -> SetParametersResult:
        """The on-set callback: accept or refuse a set of changes. No side effects."""
        for p in parameters:
            rule = self._rules.get(p.name)
            if rule is None:
                continue
            if rule.read_only and self._node.has_parameter(p.name):
                return reject(f'{p.name} is read-only at run time (set it at start-up with '
                              f'-p {p.name}:=...)')
            reason = rule.problem(p.value)
            if reason:
                return reject(reason)
        if self._cross_checks:
            merged = self.values(parameters)
            for check in self._cross_checks:
                try:
                    reason = check(merged)
                except ValueError as err:  # cores raise ValueError naming the value
                    reason = str(err)
                if reason:
                    return reject(reason)
        return accept()


def rules(node) -> ParameterRules:
    """The :class:`ParameterRules` of ``node`` (created, and its validator installed, once)."""
    found = getattr(node, '_rwbike_parameter_rules', None)
    if found is None:
        found = ParameterRules(node)
        node._rwbike_parameter_rules = found
    return found


def declare(node, name: str, default, description: str, **options):
    """Declare a parameter of ``node`` with a descriptor and validation; return its value.

    Shorthand for ``rules(node).declare(name, default, description, **options)``; the
    options are ``range``, ``min_exclusive``, ``choices``, ``read_only``, ``check`` and
    ``allow_nonfinite`` (see :class:`ParameterRule`).

    Raises
    ------
    ValueError
        If the start-up value is refused.
    """
    return rules(node).declare(name, default, description, **options)


def changed(parameters: Iterable[Parameter]) -> dict[str, object]:
    """``{name: value}`` of a list of parameters (for post-set callbacks)."""
    return {p.name: p.value for p in parameters}


def accept() -> SetParametersResult:
    """A successful ``SetParametersResult``."""
    return SetParametersResult(successful=True)


def reject(reason: str) -> SetParametersResult:
    """A refused ``SetParametersResult`` with ``reason``."""
    return SetParametersResult(successful=False, reason=reason)


def _fmt(x) -> str:
    if isinstance(x, float):
        if math.isinf(x):
            return 'inf' if x > 0 else '-inf'
        return f'{x:g}'
    return str(x)

"""quad_ros.params: node parameters declared from one table (no rclpy import at module
level). A node lists its parameters as ``ParamSpec`` rows (name, default, description,
range or choices, validator, read-only); ``declare_parameters`` declares them with
ParameterDescriptor ranges, checks the start-up values (one ``StartupError`` line naming
the parameter) and validates run-time changes; ``parameter_help`` prints the table for
``--help`` and docs/parameters.md; ``warn_unknown_overrides`` names a mistyped override.

Parameters: :class:`ParamSpec` lists a parameter once (default, description,
range, choices, read-only); :func:`declare_parameters` declares them with
ParameterDescriptors. rclpy itself enforces the declared FloatingPointRange /
IntegerRange, the type and read_only, both for start-up overrides (declare
raises) and for later set_parameters calls (refused with a reason); choices and
custom validators are enforced by an on-set-parameters callback registered
before the declarations, so they apply at start-up too. An empty list default does
not tell rclpy the element type (rclpy 7.1 infers BYTE_ARRAY from ``[]``), so
such a parameter names its type: ``ParamSpec(..., [], ..., type='string_array')``.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Callable, Sequence

__all__ = ['StartupError', 'PARAM_TYPES', 'ParamSpec', 'declare_parameters',
           'warn_unknown_overrides', 'parameter_help']


class StartupError(Exception):
    """A user mistake found at start-up (bad parameter, missing file): run_node
    prints it as one line on stderr and exits with status 2."""


#: ROS parameter type names (as ``ros2 param describe`` prints them, snake_case) ->
#: (Python element type, is an array).
PARAM_TYPES = {'bool': (bool, False), 'integer': (int, False), 'double': (float, False),
               'string': (str, False), 'bool_array': (bool, True),
               'integer_array': (int, True), 'double_array': (float, True),
               'string_array': (str, True)}


def _infer_type(value) -> str | None:
    """ROS type name of a default value; None for an empty list (no element type)."""
    if isinstance(value, (list, tuple)):
        if not value:
            return None
        inner = _infer_type(value[0])
        return None if inner is None or inner.endswith('_array') else inner + '_array'
    for name, (t, array) in PARAM_TYPES.items():
        # bool before int: isinstance(True, int) is True
        if not array and type(value) is t:
            return name
    return None


@dataclass(frozen=True)
class ParamSpec:
    """One node parameter.

    name, default (its type fixes the parameter type: bool, int, float, str, or a
    list of one of them), description (with the unit), min/max (inclusive range,
    int or float parameters only; enforced by rclpy), choices (allowed values),
    validator (value -> None if fine, else the reason), read_only (cannot change
    after start-up), type (a key of PARAM_TYPES, e.g. 'string_array': needed
    only when the default does not fix the type, i.e. an empty list; if given
    with another default it must agree with it)."""
    name: str
    default: Any
    description: str
    min: float | None = None
    max: float | None = None
    choices: tuple | None = None
    validator: Callable[[Any], str | None] | None = None
    read_only: bool = False
    type: str | None = None

    def __post_init__(self):
        inferred = _infer_type(self.default)
        if self.type is None:
            if inferred is None:
                raise TypeError(f'{self.name}: cannot infer the type of the default '
                                f'{self.default!r}; give type= (one of {", ".join(PARAM_TYPES)})')
        elif self.type not in PARAM_TYPES:
            raise TypeError(f'{self.name}: type must be one of {", ".join(PARAM_TYPES)}, '
                            f'got {self.type!r}')
        elif inferred is not None and inferred != self.type:
            raise TypeError(f'{self.name}: type {self.type!r} disagrees with the default '
                            f'{self.default!r} ({inferred})')
        elif inferred is None and not (isinstance(self.default, (list, tuple))
                                       and PARAM_TYPES[self.type][1]):
            raise TypeError(f'{self.name}: default {self.default!r} is not a {self.type}')

    @property
    def param_type(self) -> str:
        """ROS type name (a key of PARAM_TYPES)."""
        return self.type or _infer_type(self.default)

    @property
    def typed_empty(self) -> bool:
        """An empty list default: rclpy cannot infer its type, declare_parameters
        declares it by type and then sets the typed empty value."""
        return isinstance(self.default, (list, tuple)) and not self.default

    def descriptor(self):
        from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
        d = ParameterDescriptor(name=self.name, description=self.description,
                                read_only=self.read_only)
        if self.min is not None or self.max is not None:
            lo = -math.inf if self.min is None else self.min
            hi = math.inf if self.max is None else self.max
            if self.param_type not in ('integer', 'double'):
                raise TypeError(f'{self.name}: a range needs an int or float default')
            if self.param_type == 'integer':
                d.integer_range = [IntegerRange(from_value=int(max(lo, -2 ** 63)),
                                                to_value=int(min(hi, 2 ** 63 - 1)), step=0)]
            else:
                d.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                             to_value=float(hi), step=0.0)]
        constraints = []
        if self.choices is not None:
            constraints.append('one of: ' + ', '.join(map(str, self.choices)))
        if constraints:
            d.additional_constraints = '; '.join(constraints)
        return d

    def check(self, value) -> str | None:
        """Checks rclpy does not do itself: choices, finite floats, the validator."""
        if isinstance(value, float) and not math.isfinite(value):
            return f'{self.name} must be finite, got {value}'
        if isinstance(value, (list, tuple)) and any(isinstance(v, float) and not math.isfinite(v)
                                                    for v in value):
            return f'{self.name} must be finite, got {list(value)}'
        if self.choices is not None and value not in self.choices:
            return f'{self.name} must be one of {", ".join(map(str, self.choices))}; got {value!r}'
        if self.validator is not None:
            return self.validator(value)
        return None

    def range_text(self) -> str:
        if self.min is None and self.max is None:
            return ''
        def text(x):    # integers in full (2^30, not 1.07374e+09)
            return str(x) if isinstance(x, int) and not isinstance(x, bool) else f'{x:g}'
        lo = '-inf' if self.min is None else text(self.min)
        hi = 'inf' if self.max is None else text(self.max)
        return f'[{lo}, {hi}]'


_TYPE_WORDS = {'bool': 'a boolean (true/false)', 'integer': 'an integer',
               'double': 'a floating-point number', 'string': 'a string'}


def _type_word(spec: ParamSpec) -> str:
    t = spec.param_type
    if t.endswith('_array'):
        word = _TYPE_WORDS[t[:-6]].split(' ', 2)[1]       # 'boolean', 'integer', ...
        if t == 'double_array':
            word = 'floating-point number'
        return f'a list of {word}s'
    return _TYPE_WORDS[t]


def declare_parameters(node, specs: Sequence[ParamSpec],
                       on_change: Callable[[dict], str | None] | None = None) -> dict:
    """Declare ``specs`` on ``node`` and return {name: value} in force.

    Registers (before declaring, so start-up overrides are checked too) an
    on-set-parameters callback that refuses values failing ParamSpec.check with the
    reason; after start-up it also calls ``on_change({name: value})`` for accepted
    run-time changes of this node's parameters, which may refuse them by returning a
    reason. Start-up problems raise StartupError with one clear line."""
    from rcl_interfaces.msg import SetParametersResult
    from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                                  ParameterException)

    by_name = {s.name: s for s in specs}
    state = {'declared': False}

    def callback(params):
        for p in params:
            s = by_name.get(p.name)
            if s is None or p.value is None:
                # not ours, or NOT_SET: declared by type (typed empty list), or an attempt
                # to undeclare, which rclpy refuses for statically typed parameters
                continue
            why = s.check(p.value)
            if why is not None:
                return SetParametersResult(successful=False, reason=why)
        if state['declared'] and on_change is not None:
            changed = {p.name: p.value for p in params if p.name in by_name}
            if changed:
                why = on_change(changed)
                if why:
                    return SetParametersResult(successful=False, reason=why)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(callback)
    values = {}
    for s in specs:
        try:
            values[s.name] = _declare_one(node, s)
        except InvalidParameterTypeException as e:
            m = re.search(r"to '(.*)' of type '(\w+)'", str(e))
            got = f", got {m.group(1)!r} ({m.group(2).lower()})" if m else ''
            hint = ' (write e.g. 1.0, not 1)' if isinstance(s.default, float) else ''
            raise StartupError(f'parameter {s.name!r} must be {_type_word(s)}{hint}'
                               f'{got}') from None
        except InvalidParameterValueException as e:
            m = re.search(r'Reason: (.*): ' + re.escape(s.name) + '$', str(e), re.S)
            reason = (m.group(1) if m else str(e)).replace('\n', ' ')
            rng = s.range_text()
            allowed = f' (allowed {rng})' if rng and 'range' in reason else ''
            raise StartupError(f'parameter {s.name!r}: {reason}{allowed}') from None
        except ParameterException as e:
            raise StartupError(f'parameter {s.name!r}: {e}') from None
    state['declared'] = True
    return values


def warn_unknown_overrides(node) -> None:
    """One warning per start-up override (``-p``, params file) that names no parameter of
    this node: rclpy ignores it silently, so a typo or an old name would go unnoticed.
    Call it once every parameter is declared."""
    import difflib
    # rclpy keeps the overrides of this node (its own and '/**' ones) here; no public getter
    overrides = getattr(node, '_parameter_overrides', None) or {}
    declared = sorted(node._parameters)
    for name in sorted(set(overrides) - set(declared)):
        close = difflib.get_close_matches(name, declared, n=1, cutoff=0.75)
        hint = f' (did you mean {close[0]!r}?)' if close else ''
        node.get_logger().warning(f'ignored parameter {name!r}: {node.get_name()} has no such '
                                  f'parameter{hint}')


def _declare_one(node, s: ParamSpec):
    """Declare one parameter; returns its value in force."""
    if not s.typed_empty:
        return node.declare_parameter(s.name, s.default, s.descriptor()).value
    # An empty list default: declare by type (rclpy would infer BYTE_ARRAY from []),
    # then give it the typed empty value unless an override set one, so it reads as []
    # (not "not set") through get_parameter and /get_parameters. Declared writable
    # first because set_parameters refuses read-only ones; set_descriptor (public
    # rclpy API, no read-only check when applying a new descriptor) then makes it
    # read-only.
    from rclpy.parameter import Parameter
    ptype = Parameter.Type[s.param_type.upper()]
    d = s.descriptor()
    d.read_only = False
    if node.declare_parameter(s.name, ptype, d).type_ == Parameter.Type.NOT_SET:
        result = node.set_parameters([Parameter(s.name, ptype, [])])[0]
        if not result.successful:
            raise StartupError(f'parameter {s.name!r}: {result.reason}')
    if s.read_only:
        d = s.descriptor()
        d.type = ptype.value
        node.set_descriptor(s.name, d)
    return node.get_parameter(s.name).value


def parameter_help(specs: Sequence[ParamSpec]) -> str:
    """Parameter table for --help."""
    lines = []
    for s in specs:
        extra = []
        if s.range_text():
            extra.append(s.range_text())
        if s.choices is not None:
            extra.append('{' + ', '.join(map(str, s.choices)) + '}')
        if s.read_only:
            extra.append('read-only')
        lines.append(f'  {s.name} (default {s.default!r}{", " if extra else ""}{", ".join(extra)})')
        lines.append(f'      {s.description}')
    return '\n'.join(lines)

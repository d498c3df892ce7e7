"""Node plumbing shared by every quad_flight node: discovery default, the main
runner, parameter declaration/validation, and a throttled rejection counter.

Executor (measured on this machine, rclpy 7.1.6 / Fast DDS wheels, a two-process
Odometry -> JointState ping-pong): ``rclpy.experimental.EventsExecutor`` gave
2150-3550 round trips/s against 1190-1460 for ``SingleThreadedExecutor`` at half
the CPU time. Its ``spin()`` is broken in these wheels: it never runs timers or
delivers messages, burns ~20 % CPU and ignores SIGINT. ``spin_once(timeout)``
works (timers, subscriptions, services, parameter services, shutdown), so
:func:`spin_node` loops over ``spin_once``. ``QUAD_FLIGHT_EXECUTOR=single`` selects
the SingleThreadedExecutor instead.

Parameters: :class:`ParamSpec` lists a parameter once (default, description,
range, choices, read-only); :func:`declare_parameters` declares them with
ParameterDescriptors. rclpy itself enforces the declared FloatingPointRange /
IntegerRange, the type and read_only, both for start-up overrides (declare
raises) and for later set_parameters calls (refused with a reason); choices and
custom validators are enforced by an on-set-parameters callback registered
before the declarations, so they apply at start-up too.
"""
from __future__ import annotations

import math
import os
import re
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

__all__ = ['default_localhost_discovery', 'StartupError', 'ParamSpec', 'declare_parameters',
           'parameter_help', 'RejectionCounter', 'spin_node', 'run_node', 'DISCOVERY_ENV']

DISCOVERY_ENV = 'ROS_AUTOMATIC_DISCOVERY_RANGE'


def default_localhost_discovery() -> str:
    """Keep DDS discovery on this host unless the user chose otherwise: set
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST if it is unset (or empty). Must run
    before rclpy.init(): rcl reads the variable there (os.environ writes go to the C
    environment through putenv, so rmw sees them; tested in test_dynamics_node).
    Returns the value in force."""
    if not os.environ.get(DISCOVERY_ENV):
        os.environ[DISCOVERY_ENV] = 'LOCALHOST'
    return os.environ[DISCOVERY_ENV]


class StartupError(Exception):
    """A user mistake found at start-up (bad parameter, missing file): run_node
    prints it as one line on stderr and exits with status 2."""


# ---------------------------------------------------------------------------
# parameters
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ParamSpec:
    """One node parameter.

    name, default (its type fixes the parameter type: bool, int, float, str, or a
    list of one of them), description (with the unit), min/max (inclusive range,
    int or float parameters only; enforced by rclpy), choices (allowed values),
    validator (value -> None if fine, else the reason), read_only (cannot change
    after start-up)."""
    name: str
    default: Any
    description: str
    min: float | None = None
    max: float | None = None
    choices: tuple | None = None
    validator: Callable[[Any], str | None] | None = None
    read_only: bool = False

    def descriptor(self):
        from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
        d = ParameterDescriptor(name=self.name, description=self.description,
                                read_only=self.read_only)
        if self.min is not None or self.max is not None:
            lo = -math.inf if self.min is None else self.min
            hi = math.inf if self.max is None else self.max
            if isinstance(self.default, bool) or not isinstance(self.default, (int, float)):
                raise TypeError(f'{self.name}: a range needs an int or float default')
            if isinstance(self.default, int):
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
        lo = '-inf' if self.min is None else f'{self.min:g}'
        hi = 'inf' if self.max is None else f'{self.max:g}'
        return f'[{lo}, {hi}]'


_TYPE_WORDS = {bool: 'a boolean (true/false)', int: 'an integer', float: 'a floating-point number',
               str: 'a string'}


def _type_word(default) -> str:
    if isinstance(default, (list, tuple)):
        inner = _TYPE_WORDS.get(type(default[0]) if default else float, 'values')
        return f'a list of {inner.split(" ", 1)[1]}s'
    return _TYPE_WORDS.get(type(default), type(default).__name__)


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
            if s is None:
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
            values[s.name] = node.declare_parameter(s.name, s.default, s.descriptor()).value
        except InvalidParameterTypeException as e:
            m = re.search(r"to '(.*)' of type '(\w+)'", str(e))
            got = f", got {m.group(1)!r} ({m.group(2).lower()})" if m else ''
            hint = ' (write e.g. 1.0, not 1)' if isinstance(s.default, float) else ''
            raise StartupError(f'parameter {s.name!r} must be {_type_word(s.default)}{hint}'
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


# ---------------------------------------------------------------------------
# rejected input: counted, logged throttled
# ---------------------------------------------------------------------------


class RejectionCounter:
    """Counts rejected messages per kind and logs a warning at most once per
    ``period_s`` (wall time) per kind, with the running count.

    ``logger``: an rclpy logger (or anything with .warning(str)); ``what``: the
    input's name for the log line (e.g. 'motor_speeds')."""

    def __init__(self, logger, what: str, period_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic):
        self._logger = logger
        self.what = what
        self.period_s = float(period_s)
        self._clock = clock
        self._counts: dict[str, int] = {}
        self._last: dict[str, float] = {}

    def reject(self, kind: str, detail: str = '') -> None:
        n = self._counts.get(kind, 0) + 1
        self._counts[kind] = n
        now = self._clock()
        last = self._last.get(kind)
        if last is None or now - last >= self.period_s:
            self._last[kind] = now
            self._logger.warning(f'rejected {self.what} ({kind}): {detail} '
                                 f'[{n} {kind} rejection{"s" if n > 1 else ""} so far]')

    @property
    def counts(self) -> dict:
        """{kind: count} (a copy)."""
        return dict(self._counts)

    @property
    def total(self) -> int:
        return sum(self._counts.values())


# ---------------------------------------------------------------------------
# spinning and main
# ---------------------------------------------------------------------------


def _make_executor(kind: str | None = None):
    kind = kind or os.environ.get('QUAD_FLIGHT_EXECUTOR', 'events')
    if kind == 'single':
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor()
    if kind != 'events':
        raise StartupError(f"QUAD_FLIGHT_EXECUTOR must be 'events' or 'single', got {kind!r}")
    from rclpy.experimental import EventsExecutor
    return EventsExecutor()


def spin_node(node, executor: str | None = None) -> None:
    """Spin ``node`` until its context shuts down (see the module docstring for
    the executor choice: EventsExecutor through a spin_once loop)."""
    ex = _make_executor(executor)
    ex.add_node(node)
    try:
        if type(ex).__name__ == 'EventsExecutor':
            ctx = node.context
            while ctx.ok():
                ex.spin_once(1.0)
        else:
            ex.spin()
    finally:
        try:
            ex.remove_node(node)
        except Exception:  # noqa: BLE001 - shutting down anyway
            pass


def _wants_help(args: Sequence[str]) -> bool:
    for a in args[1:]:
        if a == '--ros-args':
            return False
        if a in ('-h', '--help'):
            return True
    return False


def _check_params_files(args: Sequence[str]) -> str | None:
    """Check --params-file arguments before rcl does (rcl would log its own
    multi-part error first): the file must exist and be a YAML mapping."""
    import yaml
    ros = False
    for i, a in enumerate(args):
        if a == '--ros-args':
            ros = True
        elif a == '--' and ros:
            ros = False
        elif ros and a == '--params-file':
            if i + 1 >= len(args):
                return '--params-file needs a file name'
            path = args[i + 1]
            try:
                with open(path, encoding='utf-8') as f:
                    d = yaml.safe_load(f)
            except OSError as e:
                return f'params file {path}: cannot read ({e.strerror})'
            except yaml.YAMLError as e:
                mark = getattr(e, 'problem_mark', None)
                where = f' line {mark.line + 1}' if mark else ''
                return f'params file {path}:{where}: not valid YAML'
            if not isinstance(d, dict):
                return f'params file {path}: must be a mapping of node names to ros__parameters'
    return None


def run_node(node_factory: Callable[[], Any], args: Sequence[str] | None = None, *,
             prog: str | None = None, description: str = '',
             specs: Sequence[ParamSpec] = (), executor: str | None = None) -> int:
    """Main of a node, the ros2/examples (jazzy) shape: rclpy.init(args), node =
    node_factory(), spin; KeyboardInterrupt / ExternalShutdownException end it
    quietly; finally destroy_node() and rclpy.try_shutdown().

    ``-h`` / ``--help`` (before --ros-args) prints ``description`` and the
    parameter table of ``specs`` and returns 0 without starting ROS. A user mistake
    at start-up (StartupError, a parameter rejected by rclpy, a bad vehicle file, a
    bad --ros-args / params file) prints ONE line ``<prog>: error: ...`` on stderr
    and returns 2. Returns the exit status (0 on a normal shutdown)."""
    args = list(sys.argv if args is None else args)
    prog = prog or os.path.basename(args[0] if args else 'node')
    if _wants_help(args):
        print(f'usage: {prog} [--ros-args -p name:=value ... | --params-file FILE]\n')
        if description:
            print(description.strip() + '\n')
        if specs:
            print('parameters:\n' + parameter_help(specs))
        return 0
    bad = _check_params_files(args)
    if bad:
        print(f'{prog}: error: {bad}', file=sys.stderr, flush=True)
        return 2
    default_localhost_discovery()
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException

    from quad_core.vehicle import VehicleConfigError

    def fail(msg) -> int:
        print(f'{prog}: error: {" ".join(str(msg).split())}', file=sys.stderr, flush=True)
        return 2

    try:
        rclpy.init(args=args)
    except Exception as e:  # noqa: BLE001 - rcl reports bad --ros-args as RCLError
        return fail(f'cannot start ROS: {e}')
    node = None
    try:
        node = node_factory()
        spin_node(node, executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (StartupError, ParameterException, VehicleConfigError) as e:
        return fail(e)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0

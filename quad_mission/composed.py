"""All quad_flight nodes in one process on one executor (``quad-flight --composed``).

Run by quad-flight as ``python -m quad_mission.composed '<json>'``, the JSON being a list of
``{"role": "sim" | "planner" | "controller" | "recorder", "args": [--ros-args ...]}``: the
same ``--ros-args`` each node would get as its own process (namespace remap, params file,
``-p`` overrides), given to the node alone (``cli_args``, no global arguments), so a
composed run and a multi-process run configure the nodes identically.

Start gate, as quad-flight does with processes: every node is created at once, the
simulators paused (``paused:=true`` is appended to their arguments whatever the caller
passed, so any caller gets a complete recording); they are unpaused (their own parameter,
set in process) once :func:`quad_mission.gate.stack_ready` holds: every node in the graph,
controllers and planners subscribed, the recorder subscribed to every topic, and every
``{"role": "watch", "node": <name>, "topics": [...]}`` entry's node (in another process)
subscribed to its topics. quad-flight's own /clock monitor is such a watcher: a flight
that ended before the monitor had matched /clock (volatile) left it waiting for a clock
that never came again, and a finished flight was called stalled (seen beside two busy
loops). All nodes spin on one executor (the EventsExecutor through a spin_once loop, see
quad_ros.common; QUAD_FLIGHT_EXECUTOR=single selects the SingleThreadedExecutor). One
process is one DDS participant here, so no settle time is needed before unpausing.

SIGINT / SIGTERM end the spinning (between two callbacks): the simulators stop first, the
others spin DRAIN_S longer for what is still in flight (a second signal skips that); then
the recorder finishes its file and every node is destroyed. Exit status: 0 normal, 1 the
recording failed, 2 a start-up mistake (one line on stderr, like the single nodes).
"""
from __future__ import annotations

import importlib
import json
import os
import sys
import time

__all__ = ['main', 'make_node', 'make_executor']

STACK_TIMEOUT_S = 30.0
DRAIN_S = 0.5          # wall time the others spin after the simulators stopped [s]


def make_node(role: str, args: list):
    """Instantiate the node class of ``role`` with its own ``--ros-args``."""
    from quad_mission.scenarios import ROLES
    _, module, cls_name, _ = ROLES[role]
    cls = getattr(importlib.import_module(module), cls_name)
    return cls(cli_args=list(args), use_global_arguments=False)


def make_executor():
    kind = os.environ.get('QUAD_FLIGHT_EXECUTOR', 'events')
    if kind == 'single':
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor()
    from rclpy.experimental import EventsExecutor
    return EventsExecutor()


def _spin_until(ex, ctx, cond, timeout_s: float, stop=()) -> bool:
    end = time.monotonic() + timeout_s
    while ctx.ok() and not stop and time.monotonic() < end:
        ex.spin_once(0.05)
        if cond():
            return True
    return False


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    prog = 'quad-flight --composed'
    try:
        doc = json.loads(argv[0]) if argv else None
        assert isinstance(doc, list) and all(isinstance(d, dict) and 'role' in d for d in doc)
        watch = [d for d in doc if d['role'] == 'watch']
        doc = [d for d in doc if d['role'] != 'watch']
        assert all(isinstance(d.get('args'), list) for d in doc)
        assert all(isinstance(d.get('node'), str) and isinstance(d.get('topics'), list)
                   for d in watch)
    except (ValueError, AssertionError):
        print(f'{prog}: error: expected one JSON argument: [{{"role": ..., "args": [...]}}, '
              '{"role": "watch", "node": ..., "topics": [...]}]', file=sys.stderr)
        return 2
    from quad_ros import common
    from quad_ros.common import default_ros_environment
    from quad_ros.params import StartupError
    default_ros_environment()
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException
    from rclpy.parameter import Parameter

    from quad_core.vehicle import VehicleConfigError
    from quad_mission.gate import stack_ready, unpause_values
    from quad_mission.plan import NodeSpec, sim_topics
    from quad_record.bag import BagError

    import signal

    from rclpy.signals import SignalHandlerOptions

    # Own handlers: a signal only sets a flag that the spin loop checks between callbacks,
    # so no callback is cut off half-way (rclpy's handler would invalidate the context
    # under a running callback and make it fail publishing).
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.append(signum))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    ctx = rclpy.get_default_context()
    nodes, recorders, sims = [], [], []
    status = 0
    ex = make_executor()
    try:
        try:
            # Creation order as quad-flight starts processes: the simulators last.
            for d in sorted(doc, key=lambda d: d['role'] == 'sim'):
                sim = d['role'] == 'sim'
                n = make_node(d['role'], list(d['args']) + (['-p', 'paused:=true'] if sim else []))
                nodes.append(n)
                ex.add_node(n)
                if sim:
                    sims.append(n)
                elif d['role'] == 'recorder':
                    recorders.append(n)
            # stack_ready needs the planned nodes and the simulators' topics: rebuild them
            # from the nodes (namespaces, world-mode vehicles).
            specs = [NodeSpec(d['role'], _namespace_of(d['args']), None,
                              remaps=tuple(_remaps_of(d['args']))) for d in doc
                     if d['role'] != 'sim']
            specs += [NodeSpec('sim', '' if n.get_namespace() == '/' else n.get_namespace(),
                               None, (('vehicles', list(n.get_parameter('vehicles').value)),))
                      for n in sims]

            said = []

            def ready():
                if not stack_ready(nodes[0], specs):
                    return False
                missing = [(w['node'], t) for w in watch for t in w['topics'] if w['node'] not
                           in {i.node_name for i in nodes[0].get_subscriptions_info_by_topic(t)}]
                if missing and not said:
                    said.append(True)
                    print(f'{prog}: start gate: the stack is ready; waiting for '
                          + ', '.join(f'{n} to subscribe {t}' for n, t in missing),
                          file=sys.stderr, flush=True)
                return not missing
            if len(nodes) > len(sims) or watch:
                _spin_until(ex, ctx, ready, STACK_TIMEOUT_S, stop)
            common.freeze_startup_objects()      # short GC pauses in flight (see there)
            # As quad-flight's gate: each simulator holds its first state until it has
            # matched the subscriptions seen here (a watcher in another process above all)
            values = unpause_values(nodes[0], [t for t, *_ in sim_topics(specs)])
            for n in sims:
                n.set_parameters([Parameter(k, value=v) for k, v in values.items()])
        except (StartupError, ParameterException, VehicleConfigError, BagError, ValueError) as e:
            print(f'{prog}: error: {" ".join(str(e).split())}', file=sys.stderr, flush=True)
            return 2
        try:
            while ctx.ok() and not stop:
                ex.spin_once(0.1)
            # Stop like quad-flight stops processes: the simulators first, then let the
            # others take what is still in flight (the recorder above all) before finishing.
            for n in sims:
                ex.remove_node(n)
            end = time.monotonic() + DRAIN_S
            while ctx.ok() and len(stop) < 2 and time.monotonic() < end:
                ex.spin_once(0.05)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
    finally:
        for r in recorders:
            r.finish()
            if r.failed is not None:
                status = 1
        for n in nodes:
            if n in sims:
                n.destroy_node()
                continue
            try:
                ex.remove_node(n)
            except Exception:  # noqa: BLE001 - shutting down anyway
                pass
            n.destroy_node()
        rclpy.try_shutdown()
    return status


def _remaps_of(args: list) -> list:
    return [args[i + 1] for i, a in enumerate(args[:-1])
            if a == '-r' and not args[i + 1].startswith('__ns:=')]


def _namespace_of(args: list) -> str:
    for i, a in enumerate(args[:-1]):
        if a == '-r' and args[i + 1].startswith('__ns:='):
            ns = args[i + 1][len('__ns:='):]
            return '' if ns == '/' else ns
    return ''


if __name__ == '__main__':
    sys.exit(main())

"""Replay a recording (``replay`` CLI): republish it, or re-run a controller against it.

Republishing::

    replay RUN.mcap                          # every topic at recorded speed
    replay RUN.mcap --rate 0                 # as fast as possible (also 0.1 .. N x)
    replay RUN.mcap --topics /quad1/odom_ned /clock --remap /quad1/odom_ned:=/odom_in
    replay RUN_DIR --start 2.5 --loop        # rosbag2 directory, from 2.5 s, forever

Each topic is published with its recorded type (the schema name, imported safely by
:func:`quad_record.reader.import_message_type`) and the QoS its publishers offered when it
was recorded (channel metadata ``offered_qos_profiles``, see :func:`adapt_qos`); the payload
is the recorded CDR bytes, unchanged (rclpy 7.1 ``Publisher.publish(bytes)`` publishes
serialized data). ``/clock`` is republished from the recording like any other topic (the
replay node itself runs on the wall clock). Only the recorded topics (after remapping) get
publishers: the node has rosout and parameter services disabled; rclpy still creates its
``/parameter_events`` publisher, which it never uses here.

Timing: message i is published at wall time start + (log_time_i - log_time_first - start)/rate,
with log_time the MCAP log time (the recorder's receive time). Using the wall clock (time.monotonic)
is deliberate here: pacing a playback is about real elapsed time, not simulated time.

Controller in the loop::

    replay RUN.mcap --controller-in-the-loop [--set NAME=VALUE ...] [--max-diff RADPS] [--json]
    replay RUN.mcap --controller-in-the-loop --controller se3|module:factory [--vehicle V]

re-runs a controller on the recorded ``odom_ned`` states and ``setpoint`` references, step by
step at the recorded ``motor_speeds`` stamps, and reports per rotor how its commands differ
from the recorded ones (max |diff|, RMS, rad/s; the worst rotor and time; the steps over
--max-diff). By default the controller is the recording's own controller node, rebuilt from
its recorded parameters (quad_record.provenance, :class:`RecordedController`: the node's
control step, quad_control.stepper, with its run-time changes at their times), so unchanged
code reproduces every command and a change of code or of a parameter (``--set``) shows
where and by how much it commands otherwise. The core (:func:`run_controller_in_the_loop`)
is a pure function of a step sequence and a controller.

Exit codes: 0 ok; 1 error (one line on stderr); 2 bad command line; 3 recording truncated
(played/analysed up to the cut); 4 controller-in-the-loop difference above --max-diff
(default 1e-6 rad/s).
"""
from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from dataclasses import asdict, dataclass
from typing import Callable, Iterable

# The controller-in-the-loop core lives in quad_record.loop; its names stay importable here.
from quad_record.loop import (LoopReport, LoopStep, RecordedController, RecordedLoop,  # noqa: F401
                              controller_in_the_loop, make_controller, recorded_controller,
                              run_controller_in_the_loop)
from quad_record.reader import (ChannelInfo, Progress, Recording, RecordingError,
                                import_message_type)

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_TRUNCATED, EXIT_DIFF = 0, 1, 2, 3, 4
#: Default --max-diff [rad/s]: the recorded controller on unchanged code reproduces every
#: command of a default flight to ~1e-12 rad/s (floating-point rounding); a real change of
#: a gain or of the code moves commands by far more.
DEFAULT_MAX_DIFF_RADPS = 1e-6

# ROS topic names: absolute or relative tokens of [A-Za-z0-9_], '~' not supported here.
_TOPIC_RE = re.compile(r'^/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$')


# ---------------------------------------------------------------------------
# QoS
# ---------------------------------------------------------------------------

# Older rosbag2 (<= Humble, metadata version <= 8) wrote the rmw enum values as integers.
_INT_POLICIES = {
    'history': {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'},
    'reliability': {0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown',
                    4: 'best_available'},
    'durability': {0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown',
                   4: 'best_available'},
    'liveliness': {0: 'system_default', 1: 'automatic', 3: 'manual_by_topic', 4: 'unknown',
                   5: 'best_available'},
}


def parse_offered_qos(text: str | None) -> list:
    """Channel metadata ``offered_qos_profiles`` (rosbag2 YAML, v9 names or older integers)
    -> list of quad_record.bag.QosProfile. Unparseable entries are skipped; returns [] for
    empty/missing/invalid text (callers then use the fallback)."""
    import yaml

    from quad_record.bag import QosDuration, QosProfile

    if not text:
        return []
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError:
        return []
    if not isinstance(data, list):
        return []
    out = []
    for d in data:
        if not isinstance(d, dict):
            continue
        kw = {}
        for key in ('history', 'reliability', 'durability', 'liveliness'):
            v = d.get(key)
            if isinstance(v, bool):
                continue
            if isinstance(v, int):
                v = _INT_POLICIES[key].get(v, 'unknown')
            if isinstance(v, str):
                kw[key] = v.lower()
        if isinstance(d.get('depth'), int) and not isinstance(d.get('depth'), bool) and d['depth'] >= 0:
            kw['depth'] = d['depth']
        for key in ('deadline', 'lifespan', 'liveliness_lease_duration'):
            v = d.get(key)
            if isinstance(v, dict):
                try:
                    kw[key] = QosDuration(int(v.get('sec', 0)), int(v.get('nsec', 0)))
                except (TypeError, ValueError):
                    pass
        try:
            out.append(QosProfile(**kw))
        except (TypeError, ValueError):
            continue
    return out


@dataclass(frozen=True)
class ReplayQos:
    """The QoS a replay publisher uses (rmw policy names). depth: keep-last depth."""
    reliability: str
    durability: str
    depth: int
    source: str            # 'recorded' or 'fallback'


FALLBACK_QOS = ReplayQos('reliable', 'volatile', 100, 'fallback')
#: Minimum keep-last depth of a volatile replay publisher: fast replay (--rate 0) must not
#: overwrite samples a reliable subscriber has not acknowledged yet.
MIN_VOLATILE_DEPTH = 1000


def adapt_qos(profiles) -> ReplayQos:
    """rosbag2-style adaptation of the recorded publishers' QoS: reliable only if every
    publisher was reliable, transient_local only if every one was (latched topics stay
    latched, with their recorded depth). Volatile topics get depth >= MIN_VOLATILE_DEPTH.
    No profiles: reliable, volatile, depth 100 (the fallback)."""
    if not profiles:
        return FALLBACK_QOS
    rel = 'reliable' if all(p.reliability == 'reliable' for p in profiles) else 'best_effort'
    dur = 'transient_local' if all(p.durability == 'transient_local' for p in profiles) else 'volatile'
    depths = [p.depth for p in profiles if p.history == 'keep_last' and p.depth > 0]
    depth = max(depths) if depths else 100
    if dur == 'volatile':
        depth = max(depth, MIN_VOLATILE_DEPTH)
    return ReplayQos(rel, dur, depth, 'recorded')


def to_rclpy_qos(q: ReplayQos):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=q.depth,
                      reliability=(ReliabilityPolicy.RELIABLE if q.reliability == 'reliable'
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if q.durability == 'transient_local'
                                  else DurabilityPolicy.VOLATILE))


# ---------------------------------------------------------------------------
# plan: which topics, under which names
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class ReplayTopic:
    """A recorded topic and how it is replayed: out_name after remapping, type name, QoS."""
    recorded: str
    out_name: str
    type: str
    qos: ReplayQos


def _norm(topic: str) -> str:
    return '/' + topic.strip('/')


def parse_remaps(items: Iterable[str]) -> dict[str, str]:
    """['old:=new', ...] -> {'/old': '/new'}; RecordingError('bad_option') on bad syntax."""
    out = {}
    for it in items or ():
        if ':=' not in it:
            raise RecordingError('bad_option', '--remap', f"'{it}' is not of the form old:=new")
        a, b = it.split(':=', 1)
        for name in (a, b):
            if not _TOPIC_RE.match(name):
                raise RecordingError('bad_option', '--remap', f"'{name}' is not a valid topic name")
        out[_norm(a)] = _norm(b)
    return out


def plan_replay(channels: dict[str, ChannelInfo], topics: Iterable[str] | None = None,
                remaps: dict[str, str] | None = None) -> list[ReplayTopic]:
    """Select and remap the recorded topics. ``topics``: names to replay (default all);
    recorded names are compared with a leading '/' added. Raises RecordingError for a
    selected/remapped topic that is not in the recording, a non-CDR channel, a type that is
    not installed, or two topics remapped onto one name."""
    by_norm = {_norm(t): t for t in channels}
    if topics:
        sel = []
        for t in topics:
            if not _TOPIC_RE.match(t):
                raise RecordingError('bad_option', '--topics', f"'{t}' is not a valid topic name")
            if _norm(t) not in by_norm:
                raise RecordingError('bad_option', '--topics', f"'{t}' is not in the recording "
                                     f"(topics: {', '.join(sorted(by_norm))})")
            sel.append(by_norm[_norm(t)])
    else:
        sel = sorted(channels)
    remaps = remaps or {}
    for old in remaps:
        if old not in by_norm:
            raise RecordingError('bad_option', '--remap', f"'{old}' is not in the recording")
    out, used = [], {}
    for t in sel:
        ch = channels[t]
        if ch.message_encoding != 'cdr':
            raise RecordingError('unsupported', t, f"message encoding '{ch.message_encoding}' "
                                 '(only cdr can be republished)')
        try:
            import_message_type(ch.schema_name)
        except RecordingError as e:
            raise RecordingError('unknown_type', t, f'type {ch.schema_name!r}: {e.detail} '
                                 '(leave it out with --topics)') from None
        name = remaps.get(_norm(t), _norm(t))
        if name in used:
            raise RecordingError('bad_option', '--remap', f'{used[name]} and {t} would both be '
                                 f'published on {name}')
        used[name] = t
        out.append(ReplayTopic(t, name, ch.schema_name,
                               adapt_qos(parse_offered_qos(ch.meta('offered_qos_profiles')))))
    return out


# ---------------------------------------------------------------------------
# pacing (pure)
# ---------------------------------------------------------------------------

class Pacer:
    """Maps recording log times to wall-clock deadlines: deadline = wall_start +
    (log_time - log_start) / rate. rate 0 = no waiting. Wall clock on purpose (playback)."""

    def __init__(self, rate: float, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep):
        if not (rate == 0 or (math.isfinite(rate) and rate > 0)):
            raise RecordingError('bad_option', '--rate', f'must be 0 (as fast as possible) or > 0, got {rate}')
        self.rate = rate
        self.clock, self.sleep = clock, sleep
        self.log0: int | None = None
        self.wall0 = 0.0

    def start(self, log_ns: int):
        self.log0 = log_ns
        self.wall0 = self.clock()

    def wait(self, log_ns: int, should_stop: Callable[[], bool] = lambda: False):
        if self.rate == 0:
            return
        if self.log0 is None:
            self.start(log_ns)
            return
        due = self.wall0 + (log_ns - self.log0) * 1e-9 / self.rate
        while not should_stop():
            rest = due - self.clock()
            if rest <= 0:
                return
            self.sleep(min(rest, 0.1))   # short slices so Ctrl-C / shutdown stays responsive


# ---------------------------------------------------------------------------
# the republishing node
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class ReplayResult:
    """published: messages per output topic; loops: passes done; truncated: description
    of the cut if the recording ended early; wall_s: wall time of the playback itself
    (after --wait-for-subscribers, before the final acknowledgement wait)."""
    published: dict
    loops: int
    truncated: str | None
    wall_s: float


def replay(path, topics=None, remaps=None, rate: float = 1.0, start_s: float = 0.0,
           loop: bool = False, wait_subscribers_s: float = 0.0, progress: bool | None = None,
           ros_args: list | None = None, max_loops: int | None = None) -> ReplayResult:
    """Republish a recording (see the module docstring). Blocks until done (or Ctrl-C).
    Raises RecordingError for anything that prevents replaying."""
    if not (math.isfinite(start_s) and start_s >= 0):
        raise RecordingError('bad_option', '--start', f'must be >= 0 s, got {start_s}')
    pacer = Pacer(rate)
    rec = Recording(path)
    channels = rec.scan_channels()
    if not channels:
        raise RecordingError('corrupt', path, 'no topic could be read from the recording')
    plan = plan_replay(channels, topics, remaps)
    if not plan:
        raise RecordingError('bad_option', path, 'no topic to replay')
    import rclpy
    from rclpy.duration import Duration
    from rclpy.executors import ExternalShutdownException

    from quad_ros.common import default_ros_environment
    from quad_ros.node_base import QuadNode
    default_ros_environment()    # localhost-only etc., unless the user chose otherwise
    # Own SIGINT/SIGTERM handlers (as quad_mission.composed): a signal only sets a flag the
    # loop checks, so the context stays valid until the loop ends. rclpy's handler shut the
    # context down between the loop's check and pub.publish(), a traceback in CI.
    import signal
    import threading

    from rclpy.signals import SignalHandlerOptions
    stop = []
    old_handlers = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old_handlers[sig] = signal.signal(sig, lambda signum, frame: stop.append(signum))
    rclpy.init(args=ros_args, signal_handler_options=SignalHandlerOptions.NO
               if old_handlers else SignalHandlerOptions.ALL)

    def running():
        return not stop and rclpy.ok()
    node = None
    published = {p.out_name: 0 for p in plan}
    loops = 0
    t_wall0 = time.monotonic()
    try:
        node = QuadNode('replay', enable_rosout=False, start_parameter_services=False)
        pubs = {}
        for p in plan:
            pubs[p.recorded] = (node.create_publisher(import_message_type(p.type), p.out_name,
                                                      to_rclpy_qos(p.qos)), p.out_name)
        if wait_subscribers_s > 0:
            # Discovery takes a moment: wait (bounded) until every publisher sees a reader,
            # so the first messages are not lost on volatile topics.
            t_end = time.monotonic() + wait_subscribers_s
            while time.monotonic() < t_end and running():
                if all(pub.get_subscription_count() > 0 for pub, _ in pubs.values()):
                    break
                time.sleep(0.02)
        sel = set(pubs)
        t_wall0 = time.monotonic()
        prog = Progress(rec.total_bytes, 'replay', progress)
        while running():
            first = None
            pacer.log0 = None
            for i, m in enumerate(rec.messages(topics=sel, ordered=True)):
                if first is None:
                    first = m.log_time_ns
                if m.log_time_ns < first + int(start_s * 1e9):
                    continue
                pacer.wait(m.log_time_ns, lambda: not running())
                if not running():
                    break
                pub, name = pubs[m.channel.topic]
                pub.publish(m.data)
                published[name] += 1
                if (i & 255) == 0:
                    prog.update(rec.bytes_read)
            loops += 1
            if not loop or rec.truncation is not None or (max_loops and loops >= max_loops):
                break
        prog.close(rec.bytes_read)
        wall_s = time.monotonic() - t_wall0
        # Let reliable subscribers receive everything before the publishers go away
        # (unless a signal shut the context down meanwhile: then there is no waiting).
        for pub, _ in pubs.values():
            if not running():
                break
            try:
                pub.wait_for_all_acked(Duration(seconds=5.0))
            except Exception:  # noqa: BLE001 - RCLError: context shut down by a signal
                if rclpy.ok():
                    raise
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        wall_s = time.monotonic() - t_wall0
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
        for sig, h in old_handlers.items():
            signal.signal(sig, h)
    return ReplayResult(published, loops,
                        rec.truncation.describe() if rec.truncation is not None else None,
                        wall_s)


# ---------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------

def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='replay', description=__doc__.split('\n\n')[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog='Exit codes: 0 ok, 1 error, 2 usage, 3 truncated recording, '
                                       '4 controller difference above --max-diff. '
                                       'ROS arguments go after --ros-args.')
    p.add_argument('recording', help='MCAP file or rosbag2 directory')
    p.add_argument('--topics', nargs='+', metavar='TOPIC', help='replay only these topics')
    p.add_argument('--remap', nargs='+', default=[], metavar='OLD:=NEW', help='publish OLD as NEW')
    p.add_argument('--rate', type=float, default=1.0, help='speed factor (e.g. 0.1, 2); 0 = as fast as possible')
    p.add_argument('--start', type=float, default=0.0, metavar='S', help='skip the first S seconds')
    p.add_argument('--loop', action='store_true', help='start over at the end (until Ctrl-C)')
    p.add_argument('--wait-for-subscribers', type=float, default=0.0, metavar='S',
                   help='wait up to S seconds until every topic has a subscriber before playing')
    p.add_argument('--progress', action='store_true', default=None, help='progress bar on stderr')
    g = p.add_argument_group('controller in the loop')
    g.add_argument('--controller-in-the-loop', action='store_true',
                   help='re-run a controller on the recorded inputs and compare with motor_speeds (no ROS)')
    g.add_argument('--controller', default='recorded',
                   help="'recorded' (default: the recording's controller node, rebuilt from its "
                        "recorded parameters), 'se3' or 'module:factory(vehicle)'")
    g.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                   help="with the recorded controller: change one of its parameters (YAML "
                        "value, e.g. kp_pos=[40, 40, 48]); repeatable")
    g.add_argument('--vehicle', default=None,
                   help='vehicle to decode the setpoints and for se3 / a factory (default: the '
                        'recorded one, else crazyflie)')
    g.add_argument('--no-drag-aware', action='store_true', help='se3: SE3Controller(drag_aware=False)')
    g.add_argument('--namespace', help='vehicle namespace (default: the only one)')
    g.add_argument('--reference', default='node', choices=('node', 'exact', 'hold'),
                   help="setpoint at each step: the controller node's rule (default), a point at "
                        'exactly the stamp, or the last point before it')
    g.add_argument('--rotor-speeds', default='zeros', metavar='SOURCE',
                   help="state rotor speeds: 'zeros' (as the node gets them, default), 'command' "
                        '(previous recorded command) or a recorded JointState topic name')
    g.add_argument('--max-diff', type=float, default=DEFAULT_MAX_DIFF_RADPS, metavar='RADPS',
                   help=f'exit 4 if any |diff| exceeds this (default {DEFAULT_MAX_DIFF_RADPS:g} '
                        'rad/s: unchanged code reproduces the recorded commands to rounding)')
    g.add_argument('--json', action='store_true', help='print the loop report as JSON')
    return p


class _Usage(Exception):
    """A command-line mistake argparse cannot see (exit 2, one line)."""


def parse_sets(items: Iterable[str]) -> dict:
    """``NAME=VALUE`` strings -> {name: value}; the value is YAML, as ROS parses
    ``-p name:=value`` (a list for a vector gain)."""
    import yaml
    out = {}
    for item in items:
        name, eq, text = item.partition('=')
        if not eq or not name.strip():
            raise _Usage(f'--set {item!r}: expected NAME=VALUE')
        try:
            out[name.strip()] = yaml.safe_load(text)
        except yaml.YAMLError:
            raise _Usage(f'--set {item!r}: the value is not YAML') from None
    return out


def split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """(own arguments, ROS arguments): the ROS ones are '--ros-args ... [--]' sections only
    (our --remap uses 'old:=new' too, so rclpy's remove_ros_args, which also strips bare
    'a:=b' tokens, cannot be used)."""
    own, ros = [], []
    i = 0
    while i < len(argv):
        if argv[i] == '--ros-args':
            j = i + 1
            while j < len(argv) and argv[j] != '--':
                j += 1
            ros += argv[i:j]
            i = j + 1
        else:
            own.append(argv[i])
            i += 1
    return own, ros


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    own, ros = split_ros_args(argv)
    ros_args = ['replay'] + ros
    args = _parser().parse_args(own)
    try:
        if args.controller_in_the_loop:
            from quad_core.vehicle import VehicleConfigError
            if args.max_diff < 0 or not math.isfinite(args.max_diff):
                raise _Usage(f'--max-diff must be a finite number >= 0, got {args.max_diff:g}')
            overrides = parse_sets(args.set)
            if overrides and args.controller != 'recorded':
                raise _Usage('--set changes the recorded controller; not with --controller '
                             f'{args.controller}')
            try:
                ctl = ('recorded' if args.controller == 'recorded' else
                       make_controller(args.controller, args.vehicle or 'crazyflie',
                                       not args.no_drag_aware))
                rep, trunc = controller_in_the_loop(args.recording, ctl, args.namespace,
                                                    args.reference, args.rotor_speeds,
                                                    args.vehicle, overrides=overrides,
                                                    max_diff_radps=args.max_diff)
            except VehicleConfigError as e:
                raise RecordingError('bad_option', '--vehicle', str(e)) from None
            if args.json:
                print(json.dumps({'schema': 'quad_flight.replay_loop/1', **asdict(rep),
                                  'truncated': trunc}, indent=2))
            else:
                def sec(x):
                    return '-' if x is None else f'{x:.3f}'
                print(f'controller in the loop: {rep.n_steps} steps ({rep.skipped} skipped), '
                      f't = {sec(rep.first_s)} .. {sec(rep.last_s)} s')
                print('  max |diff| [rad/s] ' + ', '.join(f'{v:.6g}' for v in rep.max_abs_diff_radps))
                print('  RMS diff   [rad/s] ' + ', '.join(f'{v:.6g}' for v in rep.rms_diff_radps))
                print(f'  worst {rep.max_abs_diff_all_radps:.6g} rad/s (rotor {rep.rotor_max_diff}) '
                      f'at t = {sec(rep.t_max_diff_s)} s')
                if rep.n_over:
                    print(f'  {rep.n_over} of {rep.n_steps} steps differ by more than '
                          f'{rep.tolerance_radps:g} rad/s, the first at t = {sec(rep.first_over_s)} s')
            if rep.n_steps == 0:
                raise RecordingError('bad_option', args.recording, 'no control step could be '
                                     'reconstructed (odom_ned / setpoint / motor_speeds stamps do not match)')
            if trunc:
                print(f'replay: warning: {trunc}', file=sys.stderr)
                return EXIT_TRUNCATED
            if rep.max_abs_diff_all_radps > args.max_diff:
                print(f'replay: controller differs from the recording by {rep.max_abs_diff_all_radps:.6g} '
                      f'rad/s > --max-diff {args.max_diff}', file=sys.stderr)
                return EXIT_DIFF
            return EXIT_OK
        res = replay(args.recording, args.topics, parse_remaps(args.remap), args.rate, args.start,
                     args.loop, args.wait_for_subscribers, args.progress, ros_args)
        total = sum(res.published.values())
        print(f'replay: published {total} messages on {len(res.published)} topics in '
              f'{res.wall_s:.2f} s ({res.loops} pass{"es" if res.loops != 1 else ""})')
        if res.truncated:
            print(f'replay: warning: {res.truncated}', file=sys.stderr)
            return EXIT_TRUNCATED
        return EXIT_OK
    except _Usage as e:
        print(f'replay: error: {e}', file=sys.stderr)
        return EXIT_USAGE
    except RecordingError as e:
        print(f'replay: error: {e}', file=sys.stderr)
        return EXIT_ERROR
    except ValueError as e:   # controller rejected an input / bad output shape
        print(f'replay: error: {e}', file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())

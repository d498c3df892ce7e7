"""Recorder node: records ROS topics into a rosbag2-compatible MCAP file (quad_record.bag).

Run: ``ros2 run quad_flight recorder --ros-args -p output:=run.mcap [-p use_sim_time:=true]``
(or the ``recorder`` console script). Stop with Ctrl-C (SIGINT) or SIGTERM: the file is
finished with its summary and index. After SIGKILL the file holds every message up to the
last flush (at most ``flush_period_s`` old), readable with a non-seeking MCAP reader.

Topics: by default every topic the graph shows (re-discovered every ``discovery_period_s``)
except hidden ones (a name part starting with '_') and ``exclude_topics``; the ``topics``
parameter restricts the set (relative names are resolved against the node namespace). A
topic is subscribed once it has at least one publisher, with raw (serialized) callbacks, so
every message type is recorded without decoding; only its Python message class must import.
The subscription QoS follows rosbag2's adaptation (reliable if every publisher is reliable,
transient_local if every publisher is) with a deep keep-last queue (``qos_depth``, default
1000) so a 1 kHz topic survives a ~1 s stall of this process without drops.

Times written for each message (both in nanoseconds):

* log time = receive time on the ROS clock.
  - ``use_sim_time`` false: the middleware's reception timestamp (rmw ``received_timestamp``,
    system clock — what rosbag2 records), or the system clock at callback time if the
    middleware gives none.
  - ``use_sim_time`` true: the latest /clock value this recorder has received (that is the
    ROS clock; it is read from the raw /clock messages of the recorder's own /clock
    subscription, so a recorded /clock message gets exactly its own time). Messages that
    arrive before the first /clock are buffered (up to ``max_prestart_messages``, further ones
    are counted and dropped) and written, in arrival order, stamped with the first /clock
    value — never 0. If no /clock ever arrives they are still written when the file is
    finished, with their system receive times as log times, and an error says so (a
    recording is never thrown away for want of a clock).
* publish time = send time: the middleware's source timestamp (rmw ``source_timestamp``, the
  publisher's system clock), as rosbag2 does even with sim time; the log time if the
  middleware gives none.

rclpy 7.1 passes the rmw message info to a subscription callback that takes two arguments;
its EventsExecutor (rclpy.experimental) however hands the (message, info) pair over as one
tuple. The callbacks here accept both forms, and the subscription is marked as wanting
message info, so both executors work.

Executor: the SingleThreadedExecutor by default (``executor`` 'single'; 'events' for
rclpy's EventsExecutor). A recorder subscribes at run time to topics that are already
being published, and the EventsExecutor registers each new subscription's message
callback with the middleware while data may be arriving on it. Four full CI runs of
eight saw an events recorder wedge right there: it had logged the subscription, took no
message, its main thread was stuck in spin_once holding the GIL (so it ignored SIGINT for
20 s; the signal-watcher thread could not return from its read), in tests that publish
the moment the subscription matches. It was not reproduced in isolation (25 scripted runs
beside two busy loops, 3300 subscriptions created against 4000 msg/s); rmw_fastrtps 8.4.3
has lock-order inversions on its callback-registration paths (rmw_fastrtps#646, #890),
which the waitset-based SingleThreadedExecutor never enters. Its cost: about 1.4x the
CPU per message (quad-flight's default figure-8 in separate processes: real-time factor
1.07-1.09 against 1.35-1.39, measured with the two executors back to back).

Back-pressure (``report_progress``, default on): the recorder publishes on
``/quad_flight/recorder_progress`` (std_msgs/Header: stamp = the latest /clock it has taken,
frame_id = its node name) at its first /clock and every 20th after, and a last report
(stamp.sec = 2^31 - 1) when it finishes or fails. A lockstep simulator then stays within
``recorder_max_lead_steps`` of it, so a recorder starved of CPU delays the flight instead of
losing messages (quad_ros.recorder_gate). It takes /clock for this even when /clock is not
recorded (with an explicit ``topics`` list: if /clock shows before discovery ends). The
progress topic itself is never recorded.

Flushing: the mcap writer closes a chunk when it exceeds ``chunk_size_bytes``; in addition a
steady-clock timer calls BagWriter.flush() every ``flush_period_s`` (default 0.5 s), which
closes the open chunk (mcap Writer.flush()) and hands the bytes to the OS. The recorder logs
``first message on <topic>`` when it takes the first message of each recorded topic.

Errors: an existing output file is never replaced unless ``overwrite`` is true; a file that
cannot be created or written (disk full, permissions) is reported as an error naming the
cause, recording stops and the process exits with status 1. Exit status: 0 = the file was
finished, 1 = write error, 2 = could not start (file exists or cannot be created, bad
parameter: one line ``recorder: error: ...`` on stderr). ``recorder --help`` prints the
parameter table without starting ROS.

Parameters (declared with ParameterDescriptors through quad_ros.params.ParamSpec; rclpy
refuses out-of-range values and read-only changes, with a reason):

* ``output`` (string, read-only): output file; '' = quad_flight_<date>_<time>.mcap in the
  working directory; '.mcap' is appended if missing.
* ``topics`` / ``exclude_topics`` (string arrays, read-only, default []): topics to record
  ([] = every topic of the graph) / never to record; must be valid ROS topic names.
* ``include_hidden_topics`` (bool, read-only, false): with topics = [], also hidden topics.
* ``overwrite`` (bool, read-only, false): replace an existing output file.
* ``compression`` (read-only): one of zstd (default), lz4, none.
* ``chunk_size_bytes`` (int [1, 2^30] bytes, read-only, 786432): chunk size limit
  (uncompressed).
* ``flush_period_s`` (float [0.001, 60] s, 0.5) and ``discovery_period_s`` (float
  [0.001, 60] s, 0.5): steady-clock periods of flushing and of topic discovery; may be
  changed at run time (the timer is restarted with the new period).
* ``qos_depth`` (int [1, 1000000] messages, read-only, 1000): keep-last depth of the
  recording subscriptions.
* ``max_prestart_messages`` (int [0, 100000000] messages, 100000): with use_sim_time, how
  many messages are held until the first /clock; may be changed at run time.
* ``max_duration_s`` (float [0, 1e7] s, read-only, 0 = until stopped): wall-clock limit.
* ``executor`` (read-only): single (SingleThreadedExecutor, default; see above) or
  events (rclpy EventsExecutor: less CPU, but see above).
* ``fsync`` (bool, read-only, false): fsync the file at every flush.
* ``report_progress`` (bool, read-only, true): the progress reports above.
* ``drop_resent`` (bool, read-only, true): a message of a stamped type (its first field a
  std_msgs/Header, or rosgraph_msgs/Clock) that repeats the previous message of its topic
  byte for byte is a re-send (quad_sim.node re-sends a held state, on every topic, as
  the same bytes) and is not written again: each state stamp is in the file once. The
  count is logged at the end. Set it false to keep every message as delivered. (A
  publisher that re-publishes a typed message may send other bytes: rmw's serializer
  leaves the CDR padding unset, and such a repeat is kept.)
* ``attachments`` (string array, read-only, []): files attached to the recording at the
  start (MCAP attachments, named by their file name; quad-flight attaches the scenario);
  a file that cannot be read is a start-up error.
* ``use_sim_time`` (rclpy's own): stamp log times with /clock (see above).

What made the flight (quad_record.provenance; MCAP records rosbag2 readers skip): the
recorder writes metadata ``quad_flight.recording`` (quad_flight's version, its name, the
time base) at the start, and each parameter document a node publishes on
``/quad_flight/parameters`` (quad_ros.param_record: every declared parameter at start-up
and after each accepted change, with the node's sim time) as metadata
``quad_flight.parameters``; that topic is never a channel. It keeps discovering until the
topic shows, also with a complete ``topics`` list.
"""
from __future__ import annotations

import importlib
import json
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, Optional, Tuple

import rclpy
from builtin_interfaces.msg import Time
from rclpy.clock import Clock, ClockType
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)
from std_msgs.msg import Header
from std_msgs.msg import String as _String

from quad_record import msgdefs
from quad_record.provenance import RECORDING_METADATA
from quad_ros import cdr
from quad_ros.common import run_node
from quad_ros.node_base import QuadNode
from quad_ros.param_record import METADATA_NAME, PARAMETERS_TOPIC, ParameterRecord
from quad_ros.params import ParamSpec, StartupError, declare_parameters, warn_unknown_overrides
from quad_ros.qos import PARAMETERS_QOS, PROGRESS_QOS
from quad_ros.recorder_gate import FINISHED_SEC, PROGRESS_EVERY, PROGRESS_TOPIC
from quad_record.bag import (BagError, BagWriter, BagWriterOptions,
                             CompressionType, QosDuration, QosProfile, TopicInfo)

__all__ = ['PARAMETERS', 'RecorderNode', 'main', 'qos_from_rclpy', 'decode_clock_ns']

_COMPRESSION = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE}
_CLOCK_TOPIC = '/clock'
#: An attachment larger than this is refused at start-up (attachments are read whole).
MAX_ATTACHMENT_BYTES = 64 << 20
_CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'


def _topic_names(name: str):
    """Validator: every non-empty entry a valid ROS topic name (relative names are
    resolved against the node namespace later; '' entries are ignored)."""
    def check(value):
        from rclpy.expand_topic_name import expand_topic_name
        from rclpy.validate_full_topic_name import validate_full_topic_name
        from rclpy.validate_topic_name import validate_topic_name
        for t in value:
            if not t:
                continue
            try:
                validate_topic_name(t)
                validate_full_topic_name(expand_topic_name(t, 'recorder', '/'))
            except Exception as exc:  # noqa: BLE001 - InvalidTopicNameException, RCLError
                why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                return f'{name}: {t!r} is not a valid topic name ({why})'
        return None
    return check


#: The recorder's parameters (module docstring); read-only where a change could not take
#: effect after start-up (the file, the writer options and the topic selection are fixed
#: then).
PARAMETERS = (
    ParamSpec('output', '', "output file; '' = quad_flight_<date>_<time>.mcap in the working "
              "directory; '.mcap' is appended if missing", read_only=True),
    ParamSpec('topics', [], 'topics to record (relative names resolve against the node '
              'namespace); [] = every topic the graph shows', type='string_array',
              validator=_topic_names('topics'), read_only=True),
    ParamSpec('exclude_topics', [], 'topics never to record', type='string_array',
              validator=_topic_names('exclude_topics'), read_only=True),
    ParamSpec('include_hidden_topics', False, "with topics = []: also record hidden topics "
              "(a name part starting with '_')", read_only=True),
    ParamSpec('overwrite', False, 'replace an existing output file', read_only=True),
    ParamSpec('compression', 'zstd', 'chunk compression', choices=tuple(_COMPRESSION),
              read_only=True),
    ParamSpec('chunk_size_bytes', 768 * 1024, 'a chunk is closed when its uncompressed size '
              'exceeds this [bytes]', min=1, max=1 << 30, read_only=True),
    ParamSpec('flush_period_s', 0.5, 'steady-clock period of closing the open chunk and '
              'handing it to the OS [s] (bounds what SIGKILL loses)', min=0.001, max=60.0),
    ParamSpec('discovery_period_s', 0.5, 'steady-clock period of topic discovery [s]',
              min=0.001, max=60.0),
    ParamSpec('qos_depth', 1000, 'keep-last depth of every recording subscription '
              '[messages]', min=1, max=1_000_000, read_only=True),
    ParamSpec('max_prestart_messages', 100_000, 'with use_sim_time: messages held until the '
              'first /clock [messages]; further ones are dropped', min=0, max=100_000_000),
    ParamSpec('max_duration_s', 0.0, 'stop after this wall time [s] (0 = until stopped)',
              min=0.0, max=1e7, read_only=True),
    ParamSpec('executor', 'single', 'rclpy executor: single = SingleThreadedExecutor '
              '(default: safe when subscribing to topics already flowing), events = '
              'EventsExecutor (less CPU per message)', choices=('events', 'single'),
              read_only=True),
    ParamSpec('fsync', False, 'fsync the file at every flush (survives a power loss; '
              'slower)', read_only=True),
    ParamSpec('report_progress', True, f'publish the latest /clock stamp taken on '
              f'{PROGRESS_TOPIC} (every {PROGRESS_EVERY} /clock messages), so a lockstep '
              'simulator waits for this recorder instead of overrunning its queues '
              '(quad_ros.recorder_gate)', read_only=True),
    ParamSpec('attachments', [], 'files attached to the recording at the start (MCAP '
              'attachments named by their file name)', type='string_array', read_only=True),
    ParamSpec('drop_resent', True, 'keep a re-sent message once: a message of a stamped type '
              '(std_msgs/Header first, or rosgraph_msgs/Clock) that repeats the previous one '
              'of its topic byte for byte is not written (the simulator re-sends a held '
              'state as the same message)', read_only=True),
)


def qos_from_rclpy(profile: QoSProfile) -> QosProfile:
    """Convert an rclpy QoSProfile (e.g. from get_publishers_info_by_topic) to bag.QosProfile."""
    def name(policy: Any, allowed: Tuple[str, ...]) -> str:
        text = getattr(policy, 'name', str(policy)).lower()
        return text if text in allowed else 'unknown'

    def duration(d: Any) -> QosDuration:
        ns = int(d.nanoseconds)
        return QosDuration.from_nanoseconds(max(ns, 0))

    return QosProfile(
        history=name(profile.history, ('system_default', 'keep_last', 'keep_all')),
        depth=int(profile.depth),
        reliability=name(profile.reliability,
                         ('system_default', 'reliable', 'best_effort', 'best_available')),
        durability=name(profile.durability,
                        ('system_default', 'transient_local', 'volatile', 'best_available')),
        deadline=duration(profile.deadline),
        lifespan=duration(profile.lifespan),
        liveliness=name(profile.liveliness,
                        ('system_default', 'automatic', 'manual_by_topic', 'best_available')),
        liveliness_lease_duration=duration(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


def decode_clock_ns(raw: bytes) -> int:
    """Time [ns] in a serialized rosgraph_msgs/msg/Clock (the layout lives in
    quad_ros.cdr). Raises ValueError on a short, malformed or negative message."""
    ns = cdr.decode_clock(raw)
    if ns < 0:
        raise ValueError(f'negative clock time {ns} ns')
    return ns


def _package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version('quad_flight')
    except PackageNotFoundError:     # run from a source tree that is not installed
        return 'unknown'


def _media_type(name: str) -> str:
    return {'.yaml': 'application/yaml', '.yml': 'application/yaml',
            '.json': 'application/json'}.get(Path(name).suffix.lower(), 'application/octet-stream')


def _import_message_class(type_name: str):
    pkg, kind, base = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), base)


def _is_hidden(name: str) -> bool:
    return any(part.startswith('_') for part in name.split('/') if part)


def _hash_for_topic(infos) -> str:
    """rosbag2's type_description_hash_for_topic: the publishers' common hash, '' if they differ."""
    hashes = {str(i.topic_type_hash) for i in infos
              if getattr(i.topic_type_hash, 'version', 0) > 0}
    return hashes.pop() if len(hashes) == 1 else ''


@dataclass
class _Topic:
    info: TopicInfo
    subscription: Any
    record: bool


class RecorderNode(QuadNode):
    """Records topics into one MCAP file. Call :meth:`finish` after spinning stops."""

    def __init__(self, node_name: str = 'recorder', **kwargs):
        super().__init__(node_name, **kwargs)
        p = declare_parameters(self, PARAMETERS, on_change=self._on_change)
        warn_unknown_overrides(self)
        try:
            self._wanted = {self.resolve_topic_name(t) for t in p['topics'] if t}
            self._excluded = {self.resolve_topic_name(t) for t in p['exclude_topics'] if t}
        except Exception as exc:  # noqa: BLE001 - RCLError / InvalidTopicNameException
            raise StartupError(f'parameter topics / exclude_topics: {exc}') from None
        self._include_hidden = p['include_hidden_topics']
        self._qos_depth = p['qos_depth']
        self._sim = bool(self.get_parameter('use_sim_time').value)
        self._drop_resent = p['drop_resent']
        self.resent_dropped = 0
        self._max_prestart = p['max_prestart_messages']
        self.executor_kind = p['executor']
        output = p['output'] or time.strftime('quad_flight_%Y%m%d_%H%M%S.mcap')
        path = Path(output).expanduser()
        if path.suffix != '.mcap':
            path = path.with_name(path.name + '.mcap')  # like rosbag2 appending FILE_EXTENSION
        options = BagWriterOptions(compression=_COMPRESSION[p['compression']],
                                   chunk_size_bytes=p['chunk_size_bytes'],
                                   overwrite=p['overwrite'], fsync_on_flush=p['fsync'])
        attached = []
        for name in p['attachments']:
            f = Path(name).expanduser()
            try:
                if f.stat().st_size > MAX_ATTACHMENT_BYTES:
                    raise StartupError(f'parameter attachments: {name}: larger than '
                                       f'{MAX_ATTACHMENT_BYTES >> 20} MiB')
                attached.append((f.name, f.read_bytes()))
            except OSError as exc:
                raise StartupError(f'parameter attachments: {name}: '
                                   f'{exc.strerror or exc}') from None
        self._writer = BagWriter(path, options)  # BagExistsError / BagWriteError propagate
        self._writer.add_metadata(RECORDING_METADATA, {
            'version': _package_version(), 'recorder': self.get_fully_qualified_name(),
            'time': 'sim' if self._sim else 'system'})
        for name, data in attached:
            self._writer.add_attachment(name, data, _media_type(name), time.time_ns())
        self._param_sub = None
        self.parameter_documents = 0
        self._topics: Dict[str, _Topic] = {}
        self._sim_now_ns: Optional[int] = None
        self._progress_pub = (self.create_publisher(Header, PROGRESS_TOPIC, PROGRESS_QOS)
                              if p['report_progress'] else None)
        self._progress_count = 0          # /clock messages taken since the last report
        self._progress_msg = Header(frame_id=self.get_fully_qualified_name())
        self._prestart: deque = deque()
        self._prestart_dropped = 0
        self._type_warned: set = set()
        self.failed: Optional[BaseException] = None
        self._finished = False
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._steady = steady
        self._discovery_done = False
        self._flush_timer = self.create_timer(p['flush_period_s'], self._on_flush, clock=steady)
        self._discovery_timer = self.create_timer(p['discovery_period_s'], self._discover,
                                                  clock=steady)
        self._stop_timer = None
        if p['max_duration_s'] > 0:
            self._stop_timer = self.create_timer(p['max_duration_s'], self._on_max_duration,
                                                 clock=steady)
        self.get_logger().info(
            f'recording {"all topics" if not self._wanted else sorted(self._wanted)} to {path} '
            f'({p["compression"]}, {"sim" if self._sim else "system"} time)')
        self._param_record = ParameterRecord(self)
        self._discover()

    # ----------------------------------------------------------------- parameters
    def _on_change(self, changed: Dict[str, Any]) -> Optional[str]:
        """Run-time changes of the writable parameters (ranges checked by rclpy)."""
        if self._finished:
            return 'recording has finished'
        if 'max_prestart_messages' in changed:
            self._max_prestart = changed['max_prestart_messages']
        if 'flush_period_s' in changed:
            self.destroy_timer(self._flush_timer)
            self._flush_timer = self.create_timer(changed['flush_period_s'], self._on_flush,
                                                  clock=self._steady)
        if 'discovery_period_s' in changed and not self._discovery_done:
            self.destroy_timer(self._discovery_timer)
            self._discovery_timer = self.create_timer(changed['discovery_period_s'],
                                                      self._discover, clock=self._steady)
        return None

    # ----------------------------------------------------------------- discovery
    def _selected(self, name: str) -> bool:
        if name in self._excluded or name in (PROGRESS_TOPIC, PARAMETERS_TOPIC):  # feedback / metadata
            return False
        if self._wanted:
            return name in self._wanted
        return self._include_hidden or not _is_hidden(name)

    def _discover(self) -> None:
        if self.failed is not None or self._finished:
            return
        try:
            names_and_types = self.get_topic_names_and_types()
        except Exception as exc:  # noqa: BLE001 - graph query failing must not stop recording
            self.get_logger().warning(f'topic discovery failed: {exc}')
            return
        for name, types in names_and_types:
            if name == PARAMETERS_TOPIC and self._param_sub is None:
                self._param_sub = self.create_subscription(
                    _String, PARAMETERS_TOPIC, self._on_parameters, PARAMETERS_QOS)
            if name in self._topics:
                continue
            record = self._selected(name)
            timing = (self._sim or self._progress_pub is not None) and name == _CLOCK_TOPIC
            if not (record or timing):
                continue
            if len(types) != 1:
                if name not in self._type_warned:
                    self._type_warned.add(name)
                    self.get_logger().warning(f'{name} has several types {types}; not recorded')
                continue
            try:
                self._subscribe(name, types[0], record)
            except BagError as exc:
                self._fail(exc)
                return
            except Exception as exc:  # noqa: BLE001 - unknown type etc.: skip that topic only
                if name not in self._type_warned:
                    self._type_warned.add(name)
                    self.get_logger().warning(f'cannot record {name} ({types[0]}): {exc}')
        # (a topic list without /clock does not keep discovering only to report progress)
        needed = set(self._wanted) | ({_CLOCK_TOPIC} if self._sim else set())
        if self._wanted and needed <= set(self._topics) and self._param_sub is not None:
            # Like rosbag2: an explicit topic list that is complete ends discovery.
            self._discovery_timer.cancel()
            self._discovery_done = True
            self.get_logger().info('all requested topics subscribed, discovery stopped')

    def _on_parameters(self, msg) -> None:
        """A node's parameter document (quad_ros.param_record) -> MCAP metadata."""
        if self.failed is not None or self._finished:
            return
        try:
            doc = json.loads(msg.data)
            node, t_ns = str(doc['node']), int(doc['t_ns'])
        except (ValueError, KeyError, TypeError) as exc:
            self.get_logger().warning(f'{PARAMETERS_TOPIC}: not a parameter document '
                                      f'({exc}); not recorded', throttle_duration_sec=5.0)
            return
        try:
            self._writer.add_metadata(METADATA_NAME, {'node': node, 't_ns': str(t_ns),
                                                      'json': msg.data})
        except BagError as exc:
            self._fail(exc)
            return
        self.parameter_documents += 1

    def _subscribe(self, name: str, type_name: str, record: bool) -> None:
        infos = self.get_publishers_info_by_topic(name)
        if not infos:
            return  # no publisher yet: its QoS is unknown, try again at the next discovery
        msg_class = _import_message_class(type_name)
        info = TopicInfo(name=name, type=type_name,
                         offered_qos_profiles=tuple(qos_from_rclpy(i.qos_profile) for i in infos),
                         type_description_hash=_hash_for_topic(infos) or msgdefs.type_hash(type_name))
        # rosbag2's Rosbag2QoS::adapt_request_to_offers, with a deep queue.
        reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
        latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self._qos_depth,
                         reliability=ReliabilityPolicy.RELIABLE if reliable
                         else ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                         else DurabilityPolicy.VOLATILE,
                         liveliness=LivelinessPolicy.SYSTEM_DEFAULT)
        if record:
            # Topic first, as rosbag2 does: the first callback may run before create returns.
            self._writer.add_topic(info)
        callback = self._make_callback(name, record, name == _CLOCK_TOPIC,
                                       self._drop_resent and _is_stamped(msg_class))
        subscription = self.create_subscription(msg_class, name, callback, qos, raw=True)
        if hasattr(subscription, '_callback_type'):
            subscription._callback_type = type(subscription).CallbackType.WithMessageInfo
        self._topics[name] = _Topic(info, subscription, record)
        self.get_logger().info(f'subscribed to {name} ({type_name})'
                               + ('' if record else ' for the clock and progress only'))

    # ----------------------------------------------------------------- callbacks
    def _make_callback(self, name: str, record: bool, is_clock: bool,
                       drop_resent: bool) -> Callable:
        write = self._writer.write
        sim = self._sim
        last = [None]              # drop_resent: the previous message's bytes
        # One log line at the first message taken on each recorded topic: from then on
        # the file holds that topic up to the last flush (the SIGKILL promise), and a user
        # (or a test) can tell a topic that never delivered from one that did.
        unseen = [record]

        def on_message(raw, info=None):
            if info is None and type(raw) is tuple:  # EventsExecutor form: one (msg, info) tuple
                raw, info = raw
            if self.failed is not None:
                return
            if drop_resent:
                if raw == last[0]:
                    self.resent_dropped += 1
                    return
                last[0] = raw
            if unseen[0]:
                unseen[0] = False
                self.get_logger().info(f'first message on {name}')
            publish_ns = info.get('source_timestamp') if info else None
            if is_clock:
                try:
                    self._on_clock(decode_clock_ns(raw))
                except ValueError as exc:
                    self.get_logger().warning(f'bad /clock message ignored: {exc}',
                                              throttle_duration_sec=5.0)
            if sim:
                log_ns = self._sim_now_ns
                if log_ns is None:
                    if record:
                        self._buffer_prestart(name, raw, publish_ns,
                                              (info.get('received_timestamp') if info else None)
                                              or time.time_ns())
                    return
            else:
                log_ns = (info.get('received_timestamp') if info else None) or time.time_ns()
            if not record:
                return
            try:
                write(name, raw, log_ns, publish_ns if publish_ns else log_ns)
            except BagError as exc:
                self._fail(exc)

        return on_message

    def _on_clock(self, now_ns: int) -> None:
        """A /clock message taken: the sim time (use_sim_time) and the progress report."""
        if self._progress_pub is not None:
            self._progress_count -= 1
            if self._progress_count <= 0:
                self._progress_count = PROGRESS_EVERY
                self._report(now_ns // 1_000_000_000, now_ns % 1_000_000_000)
        if not self._sim:
            return
        first = self._sim_now_ns is None
        self._sim_now_ns = now_ns
        if first and (self._prestart or self._prestart_dropped):
            self.get_logger().info(
                f'first /clock at {now_ns * 1e-9:.6f} s: writing {len(self._prestart)} earlier '
                f'messages stamped with it ({self._prestart_dropped} dropped: buffer full)')
            try:
                while self._prestart:
                    name, raw, publish_ns, _ = self._prestart.popleft()
                    self._writer.write(name, raw, now_ns, publish_ns if publish_ns else now_ns)
            except BagError as exc:
                self._fail(exc)

    def _buffer_prestart(self, name: str, raw: bytes, publish_ns: Optional[int],
                         received_ns: int) -> None:
        if len(self._prestart) < self._max_prestart:
            self._prestart.append((name, raw, publish_ns, received_ns))
        else:
            self._prestart_dropped += 1

    def _on_flush(self) -> None:
        if self.failed is not None or self._finished:
            return
        try:
            self._writer.flush()
        except BagError as exc:
            self._fail(exc)

    def _on_max_duration(self) -> None:
        self.get_logger().info('max_duration_s reached, stopping')
        self._stop_timer.cancel()
        self._request_stop()

    def _report(self, sec: int, nanosec: int) -> None:
        """Publish a progress report (quad_ros.recorder_gate); sec = FINISHED_SEC: the
        last one."""
        if self._progress_pub is None or not self.context.ok():
            return
        self._progress_msg.stamp = Time(sec=sec, nanosec=nanosec)
        try:
            self._progress_pub.publish(self._progress_msg)
        except Exception:  # noqa: BLE001 - shutting down: nobody to tell
            pass

    def _fail(self, exc: BaseException) -> None:
        if self.failed is None:
            self.failed = exc
            self.get_logger().error(f'recording stopped: {exc}')
            self._report(FINISHED_SEC, 0)    # the simulator must not wait for a dead file
            self._request_stop()

    def _request_stop(self) -> None:
        # Shutting the context down makes either executor's spin() return.
        self.context.try_shutdown()

    # ----------------------------------------------------------------- finish
    @property
    def writer(self) -> BagWriter:
        return self._writer

    def drain(self, max_messages: int = 200_000) -> int:
        """Take what the subscriptions' queues still hold, in order of arrival, through the
        recording callbacks; returns how many. Why: a stop request ends the spinning with
        messages delivered (acknowledged to their writers: they will not be sent again)
        but not yet taken; finishing without them lost them (a CI run: 20 acknowledged,
        13 written). Run after spinning ends, before :meth:`finish`, while the context is
        up; a context already shut down leaves nothing to take."""
        pending = []
        for topic in list(self._topics.values()):
            sub = topic.subscription
            try:
                with sub.handle:
                    while len(pending) < max_messages:
                        got = sub.handle.take_message(sub.msg_type, sub.raw)
                        if got is None:
                            break
                        pending.append((got[1].get('received_timestamp') or 0, len(pending),
                                        sub.callback, got))
            except Exception:  # noqa: BLE001 - destroyed handle / context gone: nothing to take
                continue
        pending.sort(key=lambda x: (x[0], x[1]))
        for _, _, callback, (raw, info) in pending:
            callback(raw, info)
        return len(pending)

    def finish(self):
        """Finish the file (summary, index, 'rosbag2' metadata). Returns the BagSummary or None."""
        if self._finished:
            return None
        self._finished = True
        self._report(FINISHED_SEC, 0)
        # Not the node logger: the context may be shut down already (no /rosout then).
        logger = rclpy.logging.get_logger('quad_record.recorder')
        for timer in (self._flush_timer, self._discovery_timer, self._stop_timer):
            if timer is not None:
                timer.cancel()
        if self._prestart and self.failed is None:
            logger.error(
                f'use_sim_time is set but no /clock arrived: {len(self._prestart)} messages '
                'written with their system receive times as log times '
                f'({self._prestart_dropped} dropped: buffer full)')
            try:
                while self._prestart:
                    name, raw, publish_ns, received_ns = self._prestart.popleft()
                    self._writer.write(name, raw, received_ns, publish_ns or received_ns)
            except BagError as exc:
                self.failed = exc
                logger.error(f'could not write to {self._writer.path}: {exc}')
        self._prestart.clear()
        if self.failed is not None:
            self._writer.abort()
            return None
        try:
            summary = self._writer.finish()
        except BagError as exc:
            self.failed = exc
            logger.error(f'could not finish {self._writer.path}: {exc}')
            return None
        counts = ', '.join(f'{k}: {v}' for k, v in summary.topic_message_counts.items())
        resent = (f'; {self.resent_dropped} re-sent messages kept once (drop_resent)'
                  if self.resent_dropped else '')
        logger.info(f'wrote {summary.message_count} messages to {summary.path} '
                    f'({summary.size_bytes} bytes) [{counts}]{resent}')
        return summary


def _is_stamped(msg_class) -> bool:
    """A stamped type: its first field is a std_msgs/Header, or it is rosgraph_msgs/Clock
    (a re-send of such a message repeats its stamp, so equal bytes mean the same message)."""
    fields = list(msg_class.get_fields_and_field_types().items())
    return bool(fields) and (fields[0][1] == 'std_msgs/Header' or (
        msg_class.__name__ == 'Clock' and msg_class.__module__.startswith('rosgraph_msgs.')))


def _make_node() -> RecorderNode:
    try:
        return RecorderNode()
    except (BagError, ValueError) as exc:   # the output file exists / cannot be created
        raise StartupError(str(exc)) from None


def _finish(node: RecorderNode) -> int:
    taken = node.drain()
    if taken:
        rclpy.logging.get_logger('quad_record.recorder').info(
            f'took {taken} messages still queued at the stop')
    node.finish()
    return 1 if node.failed is not None else 0


def main(args=None) -> int:
    """Console entry point (quad_ros.common.run_node): record until SIGINT/SIGTERM (or
    max_duration_s); exit status 0 = finished file, 1 = write error, 2 = could not start
    (file exists, bad parameter: one line on stderr). ``--help`` prints the parameters."""
    return run_node(_make_node, args, prog='recorder',
                    description=__doc__.split('\n\n')[0]
                    + '\nSee the module docstring of quad_record.recorder_node for details.',
                    specs=PARAMETERS, executor=lambda node: node.executor_kind,
                    on_exit=_finish)


if __name__ == '__main__':
    sys.exit(main())

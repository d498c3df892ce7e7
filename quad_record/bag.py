"""MCAP writer producing files the way rosbag2_storage_mcap (ROS 2 Jazzy) writes them.

Pure library: no rclpy import. Messages are already-serialized CDR bytes.

What a file contains (all checked against the rosbag2 jazzy sources, read for reference:
rosbag2_storage_mcap/src/mcap_storage.cpp, rosbag2_storage/src/rosbag2_storage/qos.cpp,
rosbag2_storage/include/rosbag2_storage/yaml.hpp, rosbag2_cpp/.../sequential_writer.cpp):

* Header: profile ``ros2``; library :data:`LIBRARY` (``quad_flight <version>, mcap-python
  <version>``: what wrote the file; readers do not interpret the string, rosbag2 itself
  writes ``libmcap 1.3.0``, :data:`ROSBAG2_LIBRARY`; :attr:`BagWriterOptions.library`
  changes it).
* One Schema per message type: name ``pkg/msg/Type``, encoding ``ros2msg`` and the complete
  definition text with every nested type (see :mod:`quad_record.msgdefs`).
* One Channel per topic: message encoding ``cdr``; metadata ``offered_qos_profiles`` (the
  publishers' QoS as rosbag2's YAML, version 9 format, :func:`qos_profiles_to_yaml`) and
  ``topic_type_hash`` (``RIHS01_...`` or '').
* Messages with sequence 0, log time = receive time, publish time = send time (nanoseconds;
  the caller chooses the clocks, see quad_record.recorder_node).
* A Metadata record named ``rosbag2`` with key ``serialized_metadata`` (the bag metadata as
  rosbag2's YAML, version 9). rosbag2's SequentialWriter writes it twice — once when the bag is
  opened (no topics, starting_time = int64 max) and once at close with the final counts —
  and so does this writer (:attr:`BagWriterOptions.initial_metadata`). Readers take the last.
* Chunked (zstd by default, lz4 or none selectable), message indexes, and on :meth:`finish`
  the summary: repeated schemas and channels, statistics, chunk and metadata indexes,
  summary offsets, footer.

Differences from rosbag2 that do not change what a reader sees: rosbag2 defaults to
uncompressed chunks without chunk CRCs; here zstd is the default and CRCs are written.
rosbag2 records into a bag *directory* (``<dir>/<dir>_0.mcap`` + ``metadata.yaml``); this
writer writes the single ``.mcap`` file, which ``ros2 bag info/play``, rosbags and
mcap-ros2-support read directly.

Crash safety: :meth:`BagWriter.flush` closes the open chunk (mcap ``Writer.flush()``, public
since mcap 1.2) and hands everything to the OS, so after the process is killed the file holds
every message up to the last flush, readable with a non-seeking reader
(``mcap.stream_reader.StreamReader``); only the summary is missing. A chunk is also closed
whenever its uncompressed size exceeds :attr:`BagWriterOptions.chunk_size_bytes`.
"""
from __future__ import annotations

import errno
import math
import os
import re
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple, Union

from mcap.writer import CompressionType, IndexType, Writer

from quad_record.errors import BagError
from quad_record.msgdefs import definition_or_empty

__all__ = [
    'BagClosedError',
    'BagError',
    'BagExistsError',
    'BagSummary',
    'BagWriteError',
    'BagWriter',
    'BagWriterOptions',
    'CompressionType',
    'DURATION_INFINITE',
    'QosDuration',
    'QosProfile',
    'LIBRARY',
    'ROSBAG2_LIBRARY',
    'ROSBAG2_METADATA_VERSION',
    'TopicInfo',
    'UnknownTopicError',
    'bag_metadata_yaml',
    'qos_profiles_to_yaml',
    'yaml_cpp_dump',
]

#: Library string of rosbag2 Jazzy's MCAP files (mcap_vendor pins the C++ mcap v1.3.0).
ROSBAG2_LIBRARY = 'libmcap 1.3.0'


def _library() -> str:
    from importlib.metadata import PackageNotFoundError, version
    names = []
    for dist, label in (('quad_flight', 'quad_flight'), ('mcap', 'mcap-python')):
        try:
            names.append(f'{label} {version(dist)}')
        except PackageNotFoundError:
            names.append(f'{label} (version unknown)')
    return ', '.join(names)


#: The header's library string of files written here: the writer that made them.
LIBRARY = _library()
#: rosbag2_storage::BagMetadata version written by Jazzy.
ROSBAG2_METADATA_VERSION = 9
_INT64_MAX = 2 ** 63 - 1
_UINT64_MAX = 2 ** 64 - 1


# --------------------------------------------------------------------------- errors

class BagExistsError(BagError, FileExistsError):
    """The output file exists and overwriting was not requested."""


class BagWriteError(BagError, OSError):
    """The file could not be created or written (disk full, permissions, ...).

    ``errno`` and ``strerror`` are those of the OSError; ``str()`` is the message
    alone (it already says what failed, e.g. 'no space left on device'), without
    OSError's '[Errno 28]' prefix, because commands print it as their one error line."""

    def __str__(self):
        return str(self.strerror) if self.strerror is not None else super().__str__()


class BagClosedError(BagError):
    """write()/add_topic() after finish(), or after a write error."""


class UnknownTopicError(BagError, KeyError):
    """write() on a topic that was never added."""


# --------------------------------------------------------------------------- QoS

@dataclass(frozen=True)
class QosDuration:
    """rmw_time_t: a duration as whole seconds + nanoseconds (both >= 0, nsec < 1e9 unless
    infinite). Infinity is rmw's RMW_DURATION_INFINITE = {9223372036, 854775807}."""

    sec: int
    nsec: int

    def __post_init__(self):
        for name in ('sec', 'nsec'):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= _UINT64_MAX:
                raise ValueError(f'QosDuration.{name} must be an int in [0, 2**64), got {value!r}')

    @classmethod
    def from_nanoseconds(cls, ns: int) -> 'QosDuration':
        """From a duration in ns (int64 max = infinite, as rclpy reports it)."""
        if not isinstance(ns, int) or ns < 0:
            raise ValueError(f'duration must be a non-negative int of nanoseconds, got {ns!r}')
        return cls(ns // 1_000_000_000, ns % 1_000_000_000)

    @property
    def nanoseconds(self) -> int:
        return self.sec * 1_000_000_000 + self.nsec


DURATION_INFINITE = QosDuration(9223372036, 854775807)

_HISTORY = ('system_default', 'keep_last', 'keep_all', 'unknown')
_RELIABILITY = ('system_default', 'reliable', 'best_effort', 'best_available', 'unknown')
_DURABILITY = ('system_default', 'transient_local', 'volatile', 'best_available', 'unknown')
_LIVELINESS = ('system_default', 'automatic', 'manual_by_topic', 'best_available', 'unknown')


@dataclass(frozen=True)
class QosProfile:
    """One publisher's offered QoS, with rmw's policy names (rmw_qos_*_policy_to_str, and
    'unknown' for RMW_QOS_POLICY_*_UNKNOWN as rosbag2 writes it). Depth is the history depth
    (Fast DDS reports history 'unknown', depth 0 for remote endpoints)."""

    history: str = 'keep_last'
    depth: int = 10
    reliability: str = 'reliable'
    durability: str = 'volatile'
    deadline: QosDuration = DURATION_INFINITE
    lifespan: QosDuration = DURATION_INFINITE
    liveliness: str = 'automatic'
    liveliness_lease_duration: QosDuration = DURATION_INFINITE
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self):
        for name, allowed in (('history', _HISTORY), ('reliability', _RELIABILITY),
                              ('durability', _DURABILITY), ('liveliness', _LIVELINESS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f'QosProfile.{name} must be one of {allowed}, '
                                 f'got {getattr(self, name)!r}')
        if not isinstance(self.depth, int) or isinstance(self.depth, bool) or self.depth < 0:
            raise ValueError(f'QosProfile.depth must be an int >= 0, got {self.depth!r}')
        for name in ('deadline', 'lifespan', 'liveliness_lease_duration'):
            if not isinstance(getattr(self, name), QosDuration):
                raise ValueError(f'QosProfile.{name} must be a QosDuration')
        if not isinstance(self.avoid_ros_namespace_conventions, bool):
            raise ValueError('QosProfile.avoid_ros_namespace_conventions must be a bool')

    def to_yaml_node(self) -> Dict[str, Any]:
        """Ordered mapping exactly as rosbag2's YAML::convert<rclcpp::QoS>::encode (v9)."""
        def duration(d: QosDuration) -> Dict[str, int]:
            return {'sec': d.sec, 'nsec': d.nsec}
        return {
            'history': self.history,
            'depth': self.depth,
            'reliability': self.reliability,
            'durability': self.durability,
            'deadline': duration(self.deadline),
            'lifespan': duration(self.lifespan),
            'liveliness': self.liveliness,
            'liveliness_lease_duration': duration(self.liveliness_lease_duration),
            'avoid_ros_namespace_conventions': self.avoid_ros_namespace_conventions,
        }


def qos_profiles_to_yaml(profiles: Sequence[QosProfile]) -> str:
    """rosbag2_storage::serialize_rclcpp_qos_vector(profiles, version=9): a YAML block
    sequence (``[]`` when empty), as yaml-cpp's YAML::Dump prints it (no final newline)."""
    return yaml_cpp_dump([p.to_yaml_node() for p in profiles])


# --------------------------------------------------------------------------- YAML (yaml-cpp style)

# yaml-cpp writes these plain strings quoted because they would read back as bool/null.
_YAML_SPECIAL_WORDS = frozenset(
    w for base in ('y', 'yes', 'n', 'no', 'true', 'false', 'on', 'off', 'null', '~')
    for w in (base, base.upper(), base.capitalize()))
# Conservative plain-scalar alphabet (ASCII, no YAML indicators that matter mid-string).
_YAML_PLAIN_OK = re.compile(r"[A-Za-z0-9_./][A-Za-z0-9_./()+\- ,;@<>']*")
# Strings a YAML reader would turn into numbers: quoted so that they stay strings.
_YAML_NUMBER_LIKE = re.compile(
    r'[-+]?(\.?[0-9][0-9_]*(\.[0-9_]*)?([eE][-+]?[0-9]+)?|0[xob][0-9a-fA-F_]+|\.(inf|nan|Inf|NaN|INF|NAN))'
    r'|[0-9]{4}-[0-9]{1,2}-[0-9]{1,2}.*')  # the last one: YAML 1.1 timestamps


def _yaml_quote(value: str) -> str:
    out = []
    for ch in value:
        if ch == '\\':
            out.append('\\\\')
        elif ch == '"':
            out.append('\\"')
        elif ch == '\n':
            out.append('\\n')
        elif ch == '\t':
            out.append('\\t')
        elif ch.isprintable() and ch not in '\u2028\u2029\ufeff':
            out.append(ch)
        elif ord(ch) <= 0xFFFF:
            out.append(f'\\u{ord(ch):04x}')
        else:
            out.append(f'\\U{ord(ch):08x}')
    return '"' + ''.join(out) + '"'


def _yaml_scalar(value: Any) -> str:
    if value is None:
        return '~'
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return '.nan'
        if math.isinf(value):
            return '.inf' if value > 0 else '-.inf'
        return repr(value)
    if not isinstance(value, str):
        raise TypeError(f'cannot emit {type(value).__name__} as YAML scalar')
    plain = (value and value not in _YAML_SPECIAL_WORDS and _YAML_PLAIN_OK.fullmatch(value)
             and not _YAML_NUMBER_LIKE.fullmatch(value)
             and not value.endswith(' ') and ' #' not in value)
    return value if plain else _yaml_quote(value)


def _yaml_lines(node: Any, indent: int) -> list:
    """Block lines of a non-empty map or sequence at column `indent`."""
    pad = ' ' * indent
    lines = []
    if isinstance(node, Mapping):
        for key, value in node.items():
            if isinstance(value, (Mapping, list, tuple)) and len(value) > 0:
                lines.append(f'{pad}{_yaml_scalar(key)}:')
                lines.extend(_yaml_lines(value, indent + 2))
            else:
                lines.append(f'{pad}{_yaml_scalar(key)}: {_yaml_inline(value)}')
    else:
        for item in node:
            if isinstance(item, (Mapping, list, tuple)) and len(item) > 0:
                sub = _yaml_lines(item, indent + 2)
                # yaml-cpp puts the item's first line right after '- '.
                lines.append(f'{pad}- {sub[0][indent + 2:]}')
                lines.extend(sub[1:])
            else:
                lines.append(f'{pad}- {_yaml_inline(item)}')
    return lines


def _yaml_inline(value: Any) -> str:
    if isinstance(value, Mapping):
        return '{}'
    if isinstance(value, (list, tuple)):
        return '[]'
    return _yaml_scalar(value)


def yaml_cpp_dump(node: Any) -> str:
    """YAML text of nested dict/list/scalars in yaml-cpp's YAML::Dump block style.

    Sequences under a map key are indented by two spaces (yaml-cpp does, PyYAML does not),
    empty maps/sequences are ``{}``/``[]``, None is ``~``, no trailing newline. Covers the
    subset of node shapes rosbag2 metadata uses.
    """
    if isinstance(node, (Mapping, list, tuple)):
        if len(node) == 0:
            return _yaml_inline(node)
        return '\n'.join(_yaml_lines(node, 0))
    return _yaml_scalar(node)


# --------------------------------------------------------------------------- topics, options

@dataclass(frozen=True)
class TopicInfo:
    """A topic to record.

    name: absolute topic name ('/odom'); type: 'pkg/msg/Type'; offered_qos_profiles: the
    publishers' QoS when the subscription was made; type_description_hash: 'RIHS01_...' or '';
    serialization_format: 'cdr'. definition: a :class:`quad_record.msgdefs.MessageDefinition`,
    or None to look it up in the installed share directories.
    """

    name: str
    type: str
    offered_qos_profiles: Tuple[QosProfile, ...] = ()
    type_description_hash: str = ''
    serialization_format: str = 'cdr'
    definition: Any = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.startswith('/'):
            raise ValueError(f'topic name must be an absolute name like "/odom", got {self.name!r}')
        if not isinstance(self.type, str) or self.type.count('/') not in (1, 2):
            raise ValueError(f'topic type must look like "pkg/msg/Type", got {self.type!r}')
        object.__setattr__(self, 'offered_qos_profiles', tuple(self.offered_qos_profiles))
        if not all(isinstance(q, QosProfile) for q in self.offered_qos_profiles):
            raise ValueError('offered_qos_profiles must hold QosProfile instances')


@dataclass(frozen=True)
class BagWriterOptions:
    """How to write the file.

    compression: chunk compression, mcap's CompressionType (ZSTD default, LZ4, NONE).
    chunk_size_bytes: a chunk is closed once its uncompressed size exceeds this
      (768 KiB = libmcap's default chunk size).
    overwrite: replace an existing file (default: refuse with BagExistsError).
    library: MCAP header library string (default: rosbag2 Jazzy's).
    ros_distro: 'ros_distro' of the metadata (default $ROS_DISTRO, else 'jazzy').
    initial_metadata: also write the 'rosbag2' metadata record at open, like rosbag2.
    custom_data: rosbag2 'custom_data' key/values (written as ``~`` when empty).
    fsync_on_flush: os.fsync after each flush (survives power loss, not only a killed process).
    """

    compression: CompressionType = CompressionType.ZSTD
    chunk_size_bytes: int = 768 * 1024
    overwrite: bool = False
    library: str = LIBRARY
    ros_distro: str = field(default_factory=lambda: os.environ.get('ROS_DISTRO') or 'jazzy')
    initial_metadata: bool = True
    custom_data: Mapping[str, str] = field(default_factory=dict)
    fsync_on_flush: bool = False

    def __post_init__(self):
        if not isinstance(self.compression, CompressionType):
            raise ValueError(f'compression must be a mcap CompressionType, got {self.compression!r}')
        if (not isinstance(self.chunk_size_bytes, int) or isinstance(self.chunk_size_bytes, bool)
                or self.chunk_size_bytes < 1):
            raise ValueError(f'chunk_size_bytes must be an int >= 1, got {self.chunk_size_bytes!r}')
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in self.custom_data.items()):
            raise ValueError('custom_data must map str to str')


@dataclass(frozen=True)
class BagSummary:
    """What finish() wrote. Times in ns of the log-time clock; start = end = 0 if empty."""

    path: Path
    message_count: int
    topic_message_counts: Mapping[str, int]
    start_time_ns: int
    end_time_ns: int
    size_bytes: int


# --------------------------------------------------------------------------- metadata

def bag_metadata_yaml(*, file_name: str, topics: Sequence[Tuple[TopicInfo, int]],
                      start_time_ns: Optional[int], end_time_ns: Optional[int],
                      ros_distro: str, custom_data: Mapping[str, str] = {}) -> str:
    """rosbag2's serialized_metadata (YAML::convert<BagMetadata>::encode, version 9, yaml-cpp).

    topics: (topic, message_count) in creation order. start/end None = no message yet (rosbag2
    then writes starting_time = int64 max and duration 0).
    """
    count = sum(n for _, n in topics)
    if start_time_ns is None:
        start, duration = _INT64_MAX, 0
    else:
        start, duration = start_time_ns, max(0, (end_time_ns or start_time_ns) - start_time_ns)
    node = {
        'version': ROSBAG2_METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': {
                'name': t.name,
                'type': t.type,
                'serialization_format': t.serialization_format,
                'offered_qos_profiles': [q.to_yaml_node() for q in t.offered_qos_profiles],
                'type_description_hash': t.type_description_hash,
            }, 'message_count': n}
            for t, n in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [file_name],
        'files': [{
            'path': file_name,
            'starting_time': {'nanoseconds_since_epoch': start},
            'duration': {'nanoseconds': duration},
            'message_count': count,
        }],
        # An empty std::unordered_map encodes as a null node in rosbag2.
        'custom_data': dict(custom_data) if custom_data else None,
        'ros_distro': ros_distro,
    }
    return yaml_cpp_dump(node)


# --------------------------------------------------------------------------- writer

def _describe_os_error(action: str, path: Path, exc: OSError) -> str:
    if exc.errno == errno.ENOSPC:
        why = 'disk full (no space left on device)'
    elif exc.errno == errno.EDQUOT:
        why = 'disk quota exceeded'
    elif exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        why = f'not writable ({exc.strerror})'
    else:
        why = exc.strerror or str(exc)
    return f'cannot {action} {path}: {why}'


class BagWriter:
    """Writes one rosbag2-compatible MCAP file.

    Usage::

        with BagWriter('run.mcap') as bag:
            bag.add_topic(TopicInfo('/odom', 'nav_msgs/msg/Odometry', qos, hash))
            bag.write('/odom', cdr_bytes, log_time_ns, publish_time_ns)
        # leaving the block calls finish()

    Thread-safe (one lock). Every OSError (disk full, permission, ...) becomes BagWriteError;
    after one the writer is closed (further calls raise BagClosedError) and the file is kept
    with everything flushed before the error.
    """

    def __init__(self, path: Union[str, os.PathLike], options: BagWriterOptions = BagWriterOptions()):
        if not isinstance(options, BagWriterOptions):
            raise ValueError('options must be a BagWriterOptions')
        self._options = options
        self._path = Path(path)
        self._lock = threading.Lock()
        self._topics: Dict[str, Tuple[TopicInfo, int]] = {}  # name -> (info, channel id)
        self._counts: Dict[str, int] = {}
        self._schemas: Dict[str, int] = {}
        self._start_ns: Optional[int] = None
        self._end_ns: Optional[int] = None
        self._closed = False
        self._failed: Optional[BagWriteError] = None
        self._summary: Optional[BagSummary] = None
        if self._path.is_dir():
            raise BagWriteError(errno.EISDIR, f'cannot write {self._path}: it is a directory')
        if self._path.exists() and not options.overwrite:
            raise BagExistsError(errno.EEXIST, f'{self._path} exists; refusing to overwrite it '
                                 '(set overwrite to replace it)')
        try:
            self._path.parent.mkdir(parents=True, exist_ok=True)
        except FileExistsError as exc:  # a parent is a file
            raise BagWriteError(errno.ENOTDIR, f'cannot create {self._path}: '
                                f'{self._path.parent} is not a directory') from exc
        except OSError as exc:
            raise BagWriteError(exc.errno, _describe_os_error('create', self._path, exc)) from exc
        try:
            self._stream = open(self._path, 'wb' if options.overwrite else 'xb')
        except FileExistsError as exc:  # created between the check and the open
            raise BagExistsError(errno.EEXIST, f'{self._path} exists; refusing to overwrite it') from exc
        except OSError as exc:
            raise BagWriteError(exc.errno, _describe_os_error('create', self._path, exc)) from exc
        try:
            self._mcap = Writer(self._stream, chunk_size=options.chunk_size_bytes,
                                compression=options.compression, index_types=IndexType.ALL,
                                repeat_channels=True, repeat_schemas=True, use_chunking=True,
                                use_statistics=True, use_summary_offsets=True, enable_crcs=True)
            self._mcap.start(profile='ros2', library=options.library)
            if options.initial_metadata:
                self._write_metadata_record()
            self._stream.flush()
        except OSError as exc:
            self._fail('write', exc)
            raise self._failed from exc
        except BaseException:
            self._stream.close()
            raise

    # ----------------------------------------------------------------- properties
    @property
    def path(self) -> Path:
        return self._path

    @property
    def options(self) -> BagWriterOptions:
        return self._options

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def message_count(self) -> int:
        return sum(self._counts.values())

    @property
    def topic_message_counts(self) -> Dict[str, int]:
        return dict(self._counts)

    @property
    def topics(self) -> Tuple[TopicInfo, ...]:
        return tuple(info for info, _ in self._topics.values())

    # ----------------------------------------------------------------- API
    def add_topic(self, topic: TopicInfo) -> int:
        """Register a topic (schema + channel); returns its channel id.

        Adding a name twice returns the first channel (rosbag2 warns and ignores it); a
        different type for an existing name raises ValueError.
        """
        if not isinstance(topic, TopicInfo):
            raise ValueError('add_topic() takes a TopicInfo')
        definition = topic.definition
        if definition is None:
            definition = definition_or_empty(topic.type)
        with self._lock:
            self._check_open()
            if topic.name in self._topics:
                existing = self._topics[topic.name][0]
                if existing.type != topic.type:
                    raise ValueError(f'topic {topic.name} already added with type {existing.type}, '
                                     f'not {topic.type}')
                return self._topics[topic.name][1]
            try:
                schema_id = self._schemas.get(topic.type)
                if schema_id is None:
                    schema_id = self._mcap.register_schema(
                        name=topic.type, encoding=definition.encoding,
                        data=definition.text.encode('utf-8'))
                    self._schemas[topic.type] = schema_id
                channel_id = self._mcap.register_channel(
                    topic=topic.name, message_encoding=topic.serialization_format,
                    schema_id=schema_id,
                    metadata={'offered_qos_profiles': qos_profiles_to_yaml(topic.offered_qos_profiles),
                              'topic_type_hash': topic.type_description_hash})
            except OSError as exc:
                self._fail('write', exc)
                raise self._failed from exc
            self._topics[topic.name] = (topic, channel_id)
            self._counts[topic.name] = 0
            return channel_id

    def write(self, topic: str, data: Union[bytes, bytearray, memoryview], log_time_ns: int,
              publish_time_ns: Optional[int] = None) -> None:
        """Append one serialized (CDR) message.

        log_time_ns: receive time [ns], publish_time_ns: send time [ns] (default: log time).
        Both must be ints in [0, 2**64).
        """
        if not isinstance(log_time_ns, int) or not 0 <= log_time_ns <= _UINT64_MAX:
            raise ValueError(f'log_time_ns must be an int in [0, 2**64), got {log_time_ns!r}')
        if publish_time_ns is None:
            publish_time_ns = log_time_ns
        elif not isinstance(publish_time_ns, int) or not 0 <= publish_time_ns <= _UINT64_MAX:
            raise ValueError(f'publish_time_ns must be an int in [0, 2**64), got {publish_time_ns!r}')
        with self._lock:
            self._check_open()
            entry = self._topics.get(topic)
            if entry is None:
                raise UnknownTopicError(f'topic {topic!r} was not added (add_topic first)')
            try:
                self._mcap.add_message(channel_id=entry[1], log_time=log_time_ns, data=data,
                                       publish_time=publish_time_ns, sequence=0)
            except OSError as exc:
                self._fail('write', exc)
                raise self._failed from exc
            self._counts[topic] += 1
            if self._start_ns is None or log_time_ns < self._start_ns:
                self._start_ns = log_time_ns
            if self._end_ns is None or log_time_ns > self._end_ns:
                self._end_ns = log_time_ns

    def add_metadata(self, name: str, data: Dict[str, str]) -> None:
        """Append an MCAP metadata record (``name``, a str -> str mapping) where the
        stream is now; rosbag2 readers only read the one named 'rosbag2' (written at
        :meth:`finish`), so the name must be another."""
        if name == 'rosbag2':
            raise ValueError("metadata name 'rosbag2' is the writer's own (finish)")
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
            raise ValueError(f'metadata {name!r}: keys and values must be str')
        with self._lock:
            self._check_open()
            try:
                self._mcap.add_metadata(name, dict(data))
            except OSError as exc:
                self._fail('write', exc)
                raise self._failed from exc

    def add_attachment(self, name: str, data: bytes, media_type: str = 'application/octet-stream',
                       log_time_ns: int = 0) -> None:
        """Append an MCAP attachment (a file the recording carries, e.g. the scenario);
        rosbag2 readers skip attachments. log_time_ns / create time: ``log_time_ns``."""
        if not isinstance(log_time_ns, int) or not 0 <= log_time_ns <= _UINT64_MAX:
            raise ValueError(f'log_time_ns must be an int in [0, 2**64), got {log_time_ns!r}')
        with self._lock:
            self._check_open()
            try:
                self._mcap.add_attachment(create_time=log_time_ns, log_time=log_time_ns,
                                          name=name, media_type=media_type, data=bytes(data))
            except OSError as exc:
                self._fail('write', exc)
                raise self._failed from exc

    def flush(self) -> None:
        """Close the open chunk (if it has messages) and pass all bytes to the OS."""
        with self._lock:
            self._check_open()
            try:
                self._mcap.flush()
                if self._options.fsync_on_flush:
                    os.fsync(self._stream.fileno())
            except OSError as exc:
                self._fail('write', exc)
                raise self._failed from exc

    def finish(self) -> BagSummary:
        """Write the final 'rosbag2' metadata record, the summary and the footer; close the file.

        Idempotent: a second call returns the same summary. If the writer failed earlier,
        raises that BagWriteError (the file then lacks its summary).
        """
        with self._lock:
            if self._summary is not None:
                return self._summary
            if self._failed is not None:
                raise self._failed
            try:
                self._write_metadata_record()
                self._mcap.finish()
                self._stream.flush()
                if self._options.fsync_on_flush:
                    os.fsync(self._stream.fileno())
                self._stream.close()
            except OSError as exc:
                self._fail('finish', exc)
                raise self._failed from exc
            self._closed = True
            self._summary = BagSummary(
                path=self._path, message_count=sum(self._counts.values()),
                topic_message_counts=dict(self._counts),
                start_time_ns=self._start_ns or 0, end_time_ns=self._end_ns or 0,
                size_bytes=self._path.stat().st_size)
            return self._summary

    def abort(self) -> None:
        """Close the file without a summary (what a crash leaves, minus the open chunk)."""
        with self._lock:
            if not self._closed:
                self._closed = True
                try:
                    self._stream.close()
                except OSError:
                    pass

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._failed is not None:
            self.abort()
        else:
            self.finish()

    # ----------------------------------------------------------------- internals
    def _check_open(self) -> None:
        if self._failed is not None:
            raise BagClosedError(f'{self._path}: writer stopped after an error: {self._failed}')
        if self._closed:
            raise BagClosedError(f'{self._path}: writer already finished')

    def _fail(self, action: str, exc: OSError) -> None:
        self._failed = BagWriteError(exc.errno, _describe_os_error(action, self._path, exc))
        self._closed = True
        try:
            self._stream.close()
        except OSError:
            pass  # the buffered bytes that failed cannot be written either

    def _write_metadata_record(self) -> None:
        text = bag_metadata_yaml(
            file_name=self._path.name,
            topics=[(info, self._counts[name]) for name, (info, _) in self._topics.items()],
            start_time_ns=self._start_ns, end_time_ns=self._end_ns,
            ros_distro=self._options.ros_distro, custom_data=self._options.custom_data)
        self._mcap.add_metadata('rosbag2', {'serialized_metadata': text})

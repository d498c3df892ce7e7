"""Streaming reader for rosbag2-compatible MCAP recordings (shared by analyze and replay).

What it reads
-------------
* a single ``.mcap`` file, or
* a rosbag2 directory (``metadata.yaml`` + one or more ``*.mcap`` split files), as written
  by ``ros2 bag record -s mcap`` or by :mod:`quad_record.recorder_node`; the files are read
  in the order ``metadata.yaml`` lists them (``relative_file_paths``), else sorted by name.

How
---
Records are read strictly sequentially, one record at a time (a chunk is the largest unit
held in memory), so memory stays bounded on any file size and a file that ends early is read
up to its last complete record: the summary section / index is never needed. Messages come
out in file order; :meth:`Recording.messages` with ``ordered=True`` re-sorts them by log time
inside a bounded window (rosbag2 writes in receive order, so reordering is at most a few
messages between chunks/topics).

Errors
------
Every failure is a :class:`RecordingError` with a ``kind`` (one of :data:`ERROR_KINDS`) and a
one-line message naming the path; the CLIs print ``str(err)`` and exit non-zero. A file cut
short does NOT raise: iteration stops at the last complete record and
:attr:`Recording.truncation` says where (the analysis then reports partial results).

This module has no ROS import at module level; :func:`import_message_type` imports message
packages lazily.
"""
from __future__ import annotations

import heapq
import importlib
import io
import os
import re
import struct
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Footer, Header, Schema

MCAP_MAGIC = b'\x89MCAP0\r\n'

#: Error classes a CLI can map to messages / exit codes.
ERROR_KINDS = ('not_found', 'permission', 'is_directory', 'empty', 'not_mcap', 'corrupt',
               'unsupported', 'unknown_type', 'bad_option')

# 'pkg/msg/Type' only: the package part is a ROS package name, the type a CamelCase name.
_TYPE_RE = re.compile(r'^([a-z_][a-z0-9_]*)/msg/([A-Z][A-Za-z0-9]*)$')


class RecordingError(Exception):
    """A recording cannot be read. ``str(err)`` is one line: '<path>: <what is wrong>'."""

    def __init__(self, kind: str, path, detail: str):
        assert kind in ERROR_KINDS, kind
        self.kind = kind
        self.path = str(path)
        self.detail = detail
        super().__init__(f'{path}: {detail}')


@dataclass(frozen=True)
class ChannelInfo:
    """One MCAP channel (a topic of one split file).

    topic: topic name as recorded (absolute in rosbag2 files, e.g. '/quad1/odom_ned').
    schema_name: ROS type 'pkg/msg/Type' ('' when the channel has no schema).
    schema_encoding: 'ros2msg' / 'ros2idl' for rosbag2; schema_data: the definition text.
    message_encoding: 'cdr' for rosbag2.
    metadata: channel metadata as (key, value) pairs (rosbag2: 'offered_qos_profiles',
      'topic_type_hash').
    """
    id: int
    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    metadata: tuple = ()

    def meta(self, key: str, default=None):
        for k, v in self.metadata:
            if k == key:
                return v
        return default


class RawMessage(NamedTuple):
    """One serialized message (a NamedTuple: created once per message, so cheap).

    log_time_ns: MCAP log time [ns] (rosbag2: the time the recorder received it).
    publish_time_ns: MCAP publish time [ns] (rosbag2: the send time, when known).
    data: the CDR bytes exactly as recorded.
    """
    channel: ChannelInfo
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes


@dataclass(frozen=True)
class Truncation:
    """Where and how a recording ended early.

    path: the file; offset: byte offset of the incomplete record (or of the missing
    footer); in_chunk: the incomplete record is a chunk (file cut mid-chunk);
    data_complete: the cut is after the data section (every message was read).
    """
    path: str
    offset: int
    size: int
    in_chunk: bool
    data_complete: bool

    def describe(self) -> str:
        if self.data_complete:
            return (f'{self.path}: truncated at byte {self.size} after the data section '
                    '(summary/footer missing; all messages were read)')
        where = 'inside a chunk' if self.in_chunk else 'inside a record'
        return (f'{self.path}: truncated at byte {self.size} ({where} starting at byte '
                f'{self.offset}); only the messages before it were read')


#: Opcodes of the MCAP specification (0x80 and above are user-defined and skipped).
_KNOWN_OPCODES = frozenset(int(o) for o in Opcode)


class _ShortRead(Exception):
    pass


_REC_HEAD = struct.Struct('<BQ')        # opcode, record length
_MSG_HEAD = struct.Struct('<HIQQ')      # channel id, sequence, log time, publish time (22 bytes)
_CHUNK_HEAD = struct.Struct('<QQQII')   # start, end, uncompressed size, crc, compression length


def _chunk_payload(path, body: bytes, offset: int) -> bytes:
    """The (decompressed) records of a Chunk record body (MCAP spec: Chunk)."""
    _, _, usize, _, clen = _CHUNK_HEAD.unpack_from(body, 0)
    o = 32 + clen
    comp = body[32:o].decode('utf-8')
    (dlen,) = struct.unpack_from('<Q', body, o)
    data = body[o + 8:o + 8 + dlen]
    if len(data) != dlen:
        raise RecordingError('corrupt', path, f'chunk at byte {offset}: data length mismatch')
    if comp == '':
        return data
    if comp == 'zstd':
        import zstandard
        return zstandard.decompress(data, usize)
    if comp == 'lz4':
        import lz4.frame
        return lz4.frame.decompress(data)
    raise RecordingError('unsupported', path, f"chunk at byte {offset}: compression '{comp}' "
                         'is not supported (zstd, lz4 or none)')


def resolve_recording(path) -> tuple[list[Path], dict | None]:
    """The MCAP files of a recording (file or rosbag2 directory) and the parsed
    ``metadata.yaml`` (None for a bare file). Raises RecordingError."""
    import yaml

    p = Path(path)
    try:
        if not p.exists():
            raise RecordingError('not_found', p, 'no such file or directory')
        if p.is_dir():
            if not os.access(p, os.R_OK | os.X_OK):
                raise RecordingError('permission', p, 'permission denied')
            meta = None
            mfile = p / 'metadata.yaml'
            if mfile.is_file():
                try:
                    with open(mfile, encoding='utf-8') as f:
                        meta = yaml.safe_load(f)
                except yaml.YAMLError:
                    raise RecordingError('corrupt', mfile, 'metadata.yaml is not valid YAML') from None
                if isinstance(meta, dict):
                    meta = meta.get('rosbag2_bagfile_information', meta)
                if not isinstance(meta, dict):
                    raise RecordingError('corrupt', mfile, 'metadata.yaml is not a rosbag2 metadata mapping')
                storage = str(meta.get('storage_identifier', 'mcap') or 'mcap')
                if storage != 'mcap':
                    raise RecordingError('unsupported', p, f"storage '{storage}' is not supported "
                                         "(only MCAP: record with 'ros2 bag record -s mcap')")
                if meta.get('compression_mode') and meta.get('compression_format'):
                    raise RecordingError('unsupported', p, 'rosbag2 file/message compression '
                                         f"({meta.get('compression_mode')}, {meta.get('compression_format')}) "
                                         'is not supported; decompress with ros2 bag convert')
            files = []
            rel = (meta or {}).get('relative_file_paths') or []
            for r in rel:
                f = p / str(r)
                if not f.exists() and (p / Path(str(r)).name).exists():
                    f = p / Path(str(r)).name   # older rosbag2 stored paths with the bag dir prefix
                files.append(f)
            if not files:
                files = sorted(x for x in p.iterdir() if x.suffix == '.mcap' and x.is_file())
            if not files:
                raise RecordingError('is_directory', p, 'directory holds no .mcap file '
                                     '(expected an MCAP file or a rosbag2 directory with metadata.yaml + *.mcap)')
            for f in files:
                if not f.is_file():
                    raise RecordingError('not_found', f, 'listed in metadata.yaml but missing')
            return files, meta
        return [p], None
    except PermissionError:
        raise RecordingError('permission', p, 'permission denied') from None


class _Reader:
    """Reads one file's records; raises _ShortRead at the first incomplete one."""

    def __init__(self, f, size: int):
        self.f = f
        self.size = size
        self.pos = 0

    def read(self, n: int) -> bytes:
        data = self.f.read(n)
        self.pos += len(data)
        if len(data) < n:
            raise _ShortRead()
        return data


class Recording:
    """A recording opened for streaming.

    ``Recording(path)`` checks that every file exists, is readable, is non-empty and starts
    with the MCAP magic (RecordingError otherwise). Iterate :meth:`messages` once per pass;
    each call re-reads the files from the start.

    After (or during) iteration:
      channels: dict topic -> ChannelInfo (latest seen),
      truncation: Truncation | None,
      bytes_read / total_bytes: progress over all files,
      metadata: parsed rosbag2 metadata.yaml or None,
      profile: the MCAP header profile ('ros2' for rosbag2).
    """

    def __init__(self, path):
        self.path = Path(path)
        self.files, self.metadata = resolve_recording(path)
        self.total_bytes = 0
        for f in self.files:
            self._check_file(f)
            self.total_bytes += f.stat().st_size
        self.bytes_read = 0
        self.channels: dict[str, ChannelInfo] = {}
        self.truncation: Truncation | None = None
        self.profile = ''
        self.message_count = 0
        self.scan_truncation: Truncation | None = None   # a cut met by scan_channels

    @staticmethod
    def _check_file(f: Path):
        try:
            if f.is_dir():
                raise RecordingError('is_directory', f, 'is a directory, not an MCAP file')
            size = f.stat().st_size
            with open(f, 'rb') as fh:
                head = fh.read(len(MCAP_MAGIC))
        except PermissionError:
            raise RecordingError('permission', f, 'permission denied') from None
        except OSError as e:
            raise RecordingError('not_found' if isinstance(e, FileNotFoundError) else 'corrupt',
                                 f, f'cannot read ({e.strerror})') from None
        if size == 0:
            raise RecordingError('empty', f, 'file is empty (0 bytes): not an MCAP recording')
        if head != MCAP_MAGIC[:len(head)]:
            raise RecordingError('not_mcap', f, 'not an MCAP file (bad magic bytes)')

    # -- iteration -------------------------------------------------------------
    def messages(self, topics=None, ordered: bool = False, reorder_window_ns: int = 1_000_000_000,
                 reorder_max: int = 20000) -> Iterator[RawMessage]:
        """Yield RawMessage in file order (``ordered=False``) or in log-time order within a
        bounded reorder window (``ordered=True``: a heap that holds at most ``reorder_max``
        messages or ``reorder_window_ns`` of log time). ``topics``: optional set of topic
        names to keep. Stops quietly at a truncation (see :attr:`truncation`); raises
        RecordingError('corrupt') for a damaged (not merely short) file."""
        raw = self._messages(topics)
        if not ordered:
            yield from raw
            return
        heap: list = []
        n = 0
        newest = None
        for m in raw:
            # n breaks ties so equal log times keep file order (and RawMessage is not compared).
            heapq.heappush(heap, (m.log_time_ns, n, m))
            n += 1
            newest = m.log_time_ns if newest is None else max(newest, m.log_time_ns)
            while heap and (len(heap) > reorder_max or heap[0][0] < newest - reorder_window_ns):
                yield heapq.heappop(heap)[2]
        while heap:
            yield heapq.heappop(heap)[2]

    def _messages(self, topics) -> Iterator[RawMessage]:
        self.bytes_read = 0
        self.truncation = None
        self.message_count = 0
        done_before = 0
        for f in self.files:
            yield from self._file_messages(f, topics, done_before)
            done_before += f.stat().st_size
            self.bytes_read = done_before
            if self.truncation is not None:
                return   # split files after a cut one are not trusted to line up

    def _file_messages(self, path: Path, topics, done_before: int) -> Iterator[RawMessage]:
        size = path.stat().st_size
        schemas: dict[int, Schema] = {}
        chans: dict[int, ChannelInfo] = {}
        in_data = True
        rec_start = 0
        rec_is_chunk = False
        try:
            fh = open(path, 'rb', buffering=1 << 20)
        except PermissionError:
            raise RecordingError('permission', path, 'permission denied') from None
        with fh:
            r = _Reader(fh, size)
            try:
                magic = r.read(len(MCAP_MAGIC))
                if magic != MCAP_MAGIC:
                    raise RecordingError('not_mcap', path, 'not an MCAP file (bad magic bytes)')
                while True:
                    rec_start = r.pos
                    rec_is_chunk = False
                    head = r.read(9)
                    op, length = head[0], struct.unpack_from('<Q', head, 1)[0]
                    rec_is_chunk = op == Opcode.CHUNK
                    if rec_start == len(MCAP_MAGIC) and op != Opcode.HEADER:
                        # a cut file still starts with its Header: these bytes are not MCAP
                        raise RecordingError('corrupt', path, 'corrupt: the first record after '
                                             f'the magic bytes is not a Header (opcode '
                                             f'0x{op:02x})')
                    if op not in _KNOWN_OPCODES and op < 0x80:
                        raise RecordingError('corrupt', path, f'corrupt: record at byte {rec_start} '
                                             f'has the unknown opcode 0x{op:02x} (damaged data, '
                                             'not a cut)')
                    if length > size - r.pos:
                        raise _ShortRead()  # record claims more bytes than the file has left
                    body = r.read(length)
                    self.bytes_read = done_before + r.pos
                    if op == Opcode.CHUNK or op == Opcode.MESSAGE:
                        if op == Opcode.CHUNK:
                            payload = _chunk_payload(path, body, rec_start)
                        else:
                            payload = head + body   # a lone message record: same loop
                        o, end = 0, len(payload)
                        while o < end:
                            rop, rlen = _REC_HEAD.unpack_from(payload, o)
                            o += 9
                            if o + rlen > end:
                                raise RecordingError('corrupt', path, f'chunk at byte {rec_start}: '
                                                     'record runs past the end of the chunk')
                            if rop == Opcode.MESSAGE:
                                cid, seq, lt, pt = _MSG_HEAD.unpack_from(payload, o)
                                ch = chans.get(cid)
                                if ch is None:
                                    raise RecordingError('corrupt', path, f'message at byte {rec_start} '
                                                         f'refers to unknown channel id {cid}')
                                if topics is None or ch.topic in topics:
                                    self.message_count += 1
                                    yield RawMessage(ch, lt, pt, seq, payload[o + 22:o + rlen])
                            elif rop == Opcode.SCHEMA:
                                sc = Schema.read(ReadDataStream(io.BytesIO(payload[o:o + rlen])))
                                schemas[sc.id] = sc
                            elif rop == Opcode.CHANNEL:
                                self._add_channel(path, Channel.read(ReadDataStream(
                                    io.BytesIO(payload[o:o + rlen]))), schemas, chans)
                            o += rlen
                    elif op == Opcode.SCHEMA:
                        s = Schema.read(ReadDataStream(io.BytesIO(body)))
                        schemas[s.id] = s
                    elif op == Opcode.CHANNEL:
                        self._add_channel(path, Channel.read(ReadDataStream(io.BytesIO(body))),
                                          schemas, chans)
                    elif op == Opcode.HEADER:
                        self.profile = Header.read(ReadDataStream(io.BytesIO(body))).profile
                    elif op == Opcode.DATA_END:
                        in_data = False
                    elif op == Opcode.FOOTER:
                        Footer.read(ReadDataStream(io.BytesIO(body)))
                        if r.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                            raise RecordingError('corrupt', path, 'bad magic bytes at the end of the file')
                        return
                    # other records (indexes, statistics, attachments, metadata) are skipped
            except _ShortRead:
                self.bytes_read = done_before + size
                self.truncation = Truncation(str(path), rec_start, size, rec_is_chunk, not in_data)
                return
            except RecordingError:
                raise
            except (McapError, struct.error, UnicodeDecodeError, ValueError, KeyError,
                    MemoryError, OverflowError) as e:
                raise RecordingError('corrupt', path, f'damaged record at byte {rec_start} '
                                     f'({type(e).__name__}: {e})') from None
            except Exception as e:   # zstd / lz4 decompression errors have library-specific types
                if type(e).__module__.split('.')[0] in ('zstandard', 'lz4', '_lz4', 'zstd'):
                    raise RecordingError('corrupt', path, f'chunk at byte {rec_start} does not '
                                         f'decompress ({e})') from None
                raise

    def _add_channel(self, path, rec: Channel, schemas, chans):
        if rec.schema_id != 0 and rec.schema_id not in schemas:
            raise RecordingError('corrupt', path, f'channel {rec.topic!r} refers to missing schema '
                                 f'id {rec.schema_id}')
        s = schemas.get(rec.schema_id)
        info = ChannelInfo(rec.id, rec.topic, s.name if s else '', s.encoding if s else '',
                           bytes(s.data) if s else b'', rec.message_encoding,
                           tuple(sorted(rec.metadata.items())))
        chans[rec.id] = info
        self.channels[rec.topic] = info

    def scan_channels(self) -> dict[str, ChannelInfo]:
        """All channels of the recording, cheaply: from each file's summary section when it
        has one (a complete file), else by streaming up to the first message (rosbag2 writes
        the channels known at start up front; a channel first seen later still shows up in
        :attr:`channels` during :meth:`messages`)."""
        found: dict[str, ChannelInfo] = {}
        for f in self.files:
            chans = self._summary_channels(f)
            if chans is None:
                for _ in self._file_messages(f, None, 0):
                    break
                if self.truncation is not None and self.scan_truncation is None:
                    self.scan_truncation = self.truncation
                self.truncation = None
                chans = dict(self.channels)
            found.update(chans)
        self.channels.update(found)
        return dict(found)

    @staticmethod
    def _summary_channels(path: Path) -> dict[str, ChannelInfo] | None:
        from mcap.reader import SeekingReader
        try:
            with open(path, 'rb') as fh:
                summary = SeekingReader(fh).get_summary()
        except Exception:   # no/damaged summary (truncated file): fall back to streaming
            return None
        if summary is None:
            return None
        out = {}
        for ch in summary.channels.values():
            s = summary.schemas.get(ch.schema_id)
            out[ch.topic] = ChannelInfo(ch.id, ch.topic, s.name if s else '', s.encoding if s else '',
                                        bytes(s.data) if s else b'', ch.message_encoding,
                                        tuple(sorted(ch.metadata.items())))
        return out


# ---------------------------------------------------------------------------
# message types
# ---------------------------------------------------------------------------

_type_cache: dict[str, type] = {}


def import_message_type(type_name: str):
    """The Python class of ROS message type 'pkg/msg/Type', imported safely.

    Only names matching ``[a-z_][a-z0-9_]*/msg/[A-Z][A-Za-z0-9]*`` are accepted; the class
    comes from ``importlib.import_module('pkg.msg')`` and must be a generated ROS message
    class. Raises RecordingError('unknown_type') otherwise (no eval, nothing else imported).
    """
    if type_name in _type_cache:
        return _type_cache[type_name]
    m = _TYPE_RE.match(type_name or '')
    if not m:
        raise RecordingError('unknown_type', type_name or '<none>',
                             "not a ROS message type name of the form 'pkg/msg/Type'")
    pkg, name = m.groups()
    try:
        mod = importlib.import_module(f'{pkg}.msg')
    except ImportError:
        raise RecordingError('unknown_type', type_name,
                             f"message package '{pkg}' is not installed") from None
    cls = getattr(mod, name, None)
    # Generated message classes carry their type support on the metaclass.
    if not isinstance(cls, type) or not hasattr(type(cls), '_TYPE_SUPPORT'):
        raise RecordingError('unknown_type', type_name, f"package '{pkg}' has no message '{name}'")
    _type_cache[type_name] = cls
    return cls


# ---------------------------------------------------------------------------
# progress bar
# ---------------------------------------------------------------------------

@dataclass
class Progress:
    """A one-line progress bar on stderr (bytes done / total). ``enabled=None``: only when
    stderr is a TTY. Updates at most every 0.2 s of wall time (UI pacing only)."""
    total: int
    label: str = ''
    enabled: bool | None = None
    _last: float = field(default=0.0, repr=False)
    _shown: bool = field(default=False, repr=False)

    def __post_init__(self):
        if self.enabled is None:
            self.enabled = sys.stderr.isatty()

    def update(self, done: int, force: bool = False):
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self._last < 0.2:
            return
        self._last = now
        frac = 0.0 if self.total <= 0 else min(1.0, done / self.total)
        n = int(frac * 30)
        sys.stderr.write(f'\r{self.label} [{"#" * n}{"." * (30 - n)}] {100 * frac:5.1f}% '
                         f'{done / 1e6:8.1f}/{self.total / 1e6:.1f} MB')
        sys.stderr.flush()
        self._shown = True

    def close(self, done: int | None = None):
        if self.enabled and self._shown:
            if done is not None:
                self.update(done, force=True)
            sys.stderr.write('\n')
            sys.stderr.flush()

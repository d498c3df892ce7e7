"""What made a recording, read back from it (no ROS import): the recorder's own entry,
every node's parameter records (quad_ros.param_record) and the attached files.

The recorder writes, as MCAP records that rosbag2 readers skip:

* metadata ``quad_flight.recording`` at the start: ``version`` (quad_flight's), ``recorder``
  (its node name), ``time`` (``sim`` or ``system`` log times);
* metadata ``quad_flight.parameters`` for each parameter document a node publishes (at its
  start-up and after every accepted run-time change): ``node``, ``t_ns``, ``json`` (the
  document, see quad_ros.param_record);
* attachments: the files named by its ``attachments`` parameter (quad-flight attaches the
  scenario file).

:func:`read_provenance` reads them without decompressing a chunk (metadata and attachments
sit between chunks), so it is cheap even on a large file; a truncated file gives what was
written before the cut.
"""
from __future__ import annotations

import io
import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Metadata

from quad_record.reader import MCAP_MAGIC, RecordingError, resolve_recording

__all__ = ['RECORDING_METADATA', 'PARAMETERS_METADATA', 'ParameterDoc', 'AttachedFile',
           'Provenance', 'read_provenance']

RECORDING_METADATA = 'quad_flight.recording'
#: Same string as quad_ros.param_record.METADATA_NAME (that module imports rclpy types
#: lazily only, but quad_record.provenance stays free of quad_ros; test_provenance checks
#: the two agree).
PARAMETERS_METADATA = 'quad_flight.parameters'

#: Larger metadata / attachment records are not read into memory (a hostile file).
MAX_RECORD_BYTES = 64 << 20


@dataclass(frozen=True)
class ParameterDoc:
    """One parameter record of a node: at ``t_ns`` (the node's sim time [ns]) its
    ``parameters`` (name -> value) were in force; ``changed``: the names this record
    changed ([] for the start-up record); ``extra``: the node's other entries (e.g.
    ``vehicle_definition``, the quad_core.vehicle.vehicle_to_dict form)."""
    node: str
    t_ns: int
    changed: tuple
    parameters: dict
    extra: dict


@dataclass(frozen=True)
class AttachedFile:
    name: str
    media_type: str
    log_time_ns: int
    data: bytes


@dataclass(frozen=True)
class Provenance:
    """recording: the recorder's entry (str -> str; empty for a file from elsewhere);
    documents: every ParameterDoc in file order; attachments: the attached files;
    skipped: metadata records that could not be read (named, with the reason)."""
    recording: dict = field(default_factory=dict)
    documents: tuple = ()
    attachments: tuple = ()
    skipped: tuple = ()

    @property
    def nodes(self) -> list[str]:
        """Fully qualified names of the nodes with a record, sorted."""
        return sorted({d.node for d in self.documents})

    def history(self, node: str) -> list[ParameterDoc]:
        """The node's records in time order (start-up first)."""
        return sorted((d for d in self.documents if d.node == node), key=lambda d: d.t_ns)

    def at(self, node: str, t_ns: int | None = None) -> ParameterDoc | None:
        """The node's record in force at t_ns (None: its first one)."""
        h = self.history(node)
        if not h:
            return None
        if t_ns is None:
            return h[0]
        best = h[0]
        for d in h:
            if d.t_ns <= t_ns:
                best = d
        return best

    def find(self, basename: str, namespace: str | None = None) -> str | None:
        """The node named ``basename`` in ``namespace`` ('' / '/' = the root; None: the
        only one of that name, else None)."""
        names = [n for n in self.nodes if n.rsplit('/', 1)[-1] == basename]
        if namespace is not None:
            ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
            names = [n for n in names if n.rsplit('/', 1)[0] == ns]
        return names[0] if len(names) == 1 else None


def _doc(data: dict) -> ParameterDoc:
    d = json.loads(data['json'])
    if not isinstance(d, dict) or not isinstance(d.get('parameters'), dict):
        raise ValueError('no parameters mapping')
    extra = {k: v for k, v in d.items() if k not in ('node', 't_ns', 'changed', 'parameters')}
    return ParameterDoc(str(d['node']), int(d['t_ns']), tuple(d.get('changed', ())),
                        d['parameters'], extra)


def read_provenance(path) -> Provenance:
    """The recorder's entry, parameter documents and attachments of a recording (an MCAP
    file or a rosbag2 directory). RecordingError if it is not a recording."""
    files, _ = resolve_recording(path)
    recording: dict = {}
    docs, atts, skipped = [], [], []
    for f in files:
        try:
            fh = open(f, 'rb')
        except OSError as e:
            raise RecordingError('not_found' if isinstance(e, FileNotFoundError) else 'permission',
                                 f, f'cannot read ({e.strerror})') from None
        with fh:
            size = Path(f).stat().st_size
            if fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise RecordingError('not_mcap', f, 'not an MCAP file (bad magic bytes)')
            while True:
                head = fh.read(9)
                if len(head) < 9:
                    break
                op, length = head[0], struct.unpack_from('<Q', head, 1)[0]
                if length > size - fh.tell() or op == Opcode.FOOTER:
                    break                         # truncated, or the end of the data
                if op not in (Opcode.METADATA, Opcode.ATTACHMENT) or length > MAX_RECORD_BYTES:
                    fh.seek(length, 1)
                    continue
                body = fh.read(length)
                try:
                    if op == Opcode.METADATA:
                        m = Metadata.read(ReadDataStream(io.BytesIO(body)))
                        if m.name == RECORDING_METADATA:
                            recording = dict(m.metadata)
                        elif m.name == PARAMETERS_METADATA:
                            docs.append(_doc(m.metadata))
                    else:
                        a = Attachment.read(ReadDataStream(io.BytesIO(body)))
                        atts.append(AttachedFile(a.name, a.media_type, a.log_time, bytes(a.data)))
                except (ValueError, KeyError, TypeError, struct.error, UnicodeDecodeError) as e:
                    skipped.append(f'{f}: record at byte {fh.tell() - length - 9}: {e}')
    return Provenance(recording, tuple(docs), tuple(atts), tuple(skipped))

"""quad_record.bag / quad_record.msgdefs: MCAP files as rosbag2_storage_mcap (Jazzy) writes them.

Oracles: the two independent readers ``rosbags`` (AnyReader, its MCAP storage) and
``mcap-ros2-support`` (DecoderFactory), rclpy's own CDR serializer for the reference
messages, PyYAML for the YAML, mcap's StreamReader for crash-truncated files, and the
interface files under share/ for the definition text. No ROS graph needed (~5 s).
"""
from __future__ import annotations

import array
import errno
import io
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.records import Message, Metadata
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.rosbag2.metadata import parse_qos
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore

from quad_record import msgdefs
from quad_record.bag import (DURATION_INFINITE, LIBRARY, BagClosedError, BagExistsError,
                             BagWriteError, BagWriter, BagWriterOptions, CompressionType,
                             QosDuration, QosProfile, TopicInfo, UnknownTopicError,
                             qos_profiles_to_yaml, yaml_cpp_dump)

DELIM = '=' * 80


# ----------------------------------------------------------------------------- helpers

def assert_msg_equal(ref, other, where='msg'):
    """Field-by-field comparison of an rclpy message with a decoded object of either reader."""
    for name in ref.get_fields_and_field_types():
        a, b = getattr(ref, name), getattr(other, name)
        here = f'{where}.{name}'
        if hasattr(a, 'get_fields_and_field_types'):
            assert_msg_equal(a, b, here)
        elif isinstance(a, (list, tuple)) and a and hasattr(a[0], 'get_fields_and_field_types'):
            assert len(a) == len(b), here
            for i, (x, y) in enumerate(zip(a, b)):
                assert_msg_equal(x, y, f'{here}[{i}]')
        elif isinstance(a, (np.ndarray, array.array)) or (isinstance(a, list) and a
                                                           and not isinstance(a[0], str)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=here)
        else:
            assert a == (list(b) if isinstance(a, list) else b), here


_JAZZY = get_typestore(Stores.ROS2_JAZZY)


def wire_cdr(msg, type_name):
    """CDR bytes of an rclpy message as the middleware sends them.

    rclpy's serialize_message() can report a buffer a few zero bytes longer than the CDR
    payload that goes on the wire (measured: a JointState is 52 bytes from serialize_message,
    48 bytes as received from DDS). rosbags rejects such trailers, so they are cut here, checked
    against rosbags' built-in Jazzy types (not the schema under test).
    """
    full = serialize_message(msg)
    for cut in (0, 4, 8):  # the trailer is uninitialised padding, seen up to 4 bytes
        try:
            _JAZZY.deserialize_cdr(full[:len(full) - cut], type_name)
            return full[:len(full) - cut]
        except SerdeError as exc:
            if 'size mismatch' not in str(exc):
                raise
    raise AssertionError(f'no CDR length of {type_name} accepted by rosbags')


def sample_messages():
    """(topic, type, rclpy message) covering nesting, fixed/variable arrays, strings, unicode."""
    from builtin_interfaces.msg import Duration as RosDuration
    from geometry_msgs.msg import PoseStamped, Transform, Twist
    from nav_msgs.msg import Odometry, Path as RosPath
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Imu, JointState
    from std_msgs.msg import String
    from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

    out = []
    for i in range(5):
        odom = Odometry()
        odom.header.stamp.sec, odom.header.stamp.nanosec = i, 1000 * i + 7
        odom.header.frame_id = 'map_ned'
        odom.child_frame_id = 'base_link_frd'
        odom.pose.pose.position.x, odom.pose.pose.position.y = 1.5 * i, -2.25
        odom.pose.pose.orientation.w, odom.pose.pose.orientation.z = 0.6, 0.8
        odom.pose.covariance = np.arange(36, dtype=float) * (i + 1)
        odom.twist.twist.angular.z = 1e-3 * i
        out.append(('/odom_ned', 'nav_msgs/msg/Odometry', odom))
        imu = Imu()
        imu.header.frame_id = 'base_link_frd'
        imu.linear_acceleration.z = -9.80665 + i
        imu.orientation_covariance[0] = -1.0
        out.append(('/imu', 'sensor_msgs/msg/Imu', imu))
        clock = Clock()
        clock.clock.sec, clock.clock.nanosec = 10 + i, 999_999_999
        out.append(('/clock', 'rosgraph_msgs/msg/Clock', clock))
    path = RosPath()
    path.header.frame_id = 'map_ned'
    for k in range(4):
        pose = PoseStamped()
        pose.pose.position.x = float(k)
        pose.header.stamp.sec = k
        path.poses.append(pose)
    out.append(('/plan', 'nav_msgs/msg/Path', path))
    joints = JointState()
    joints.name = ['rotor_0', 'rotor_1', 'rotor_2', 'rotor_3']
    joints.velocity = [100.0, -101.5, 102.25, -103.0]
    out.append(('/motor_speeds', 'sensor_msgs/msg/JointState', joints))
    traj = MultiDOFJointTrajectory()
    traj.joint_names = ['base_link']
    point = MultiDOFJointTrajectoryPoint()
    point.transforms = [Transform()]
    point.transforms[0].translation.z = -1.0
    point.velocities = [Twist()]
    point.accelerations = [Twist()]
    point.time_from_start = RosDuration(sec=2, nanosec=5)
    traj.points = [point]
    out.append(('/setpoint', 'trajectory_msgs/msg/MultiDOFJointTrajectory', traj))
    out.append(('/text', 'std_msgs/msg/String', String(data='Grüße, ☃')))
    return out


def write_sample_bag(path, options=BagWriterOptions()):
    msgs = sample_messages()
    qos = QosProfile(history='unknown', depth=0)
    with BagWriter(path, options) as bag:
        for topic, type_name, _ in msgs:
            bag.add_topic(TopicInfo(topic, type_name, (qos,), msgdefs.type_hash(type_name)))
        for k, (topic, type_name, msg) in enumerate(msgs):
            bag.write(topic, wire_cdr(msg, type_name), 1_000_000_000 + 1000 * k, 999_000_000 + k)
    return msgs


# ----------------------------------------------------------------------------- msgdefs

def test_odometry_definition_has_rosbag2_layout():
    share = Path(msgdefs.find_share_dir('nav_msgs')).parent
    text = msgdefs.full_definition('nav_msgs/msg/Odometry')
    assert text.encoding == 'ros2msg'
    # Dependency order worked out by hand from the .msg files: the sorted dependencies of
    # each definition, depth first, each type once. Names as written in the fields.
    order = ['geometry_msgs/PoseWithCovariance', 'geometry_msgs/Pose', 'geometry_msgs/Point',
             'geometry_msgs/Quaternion', 'geometry_msgs/TwistWithCovariance',
             'geometry_msgs/Twist', 'geometry_msgs/Vector3', 'std_msgs/Header',
             'builtin_interfaces/Time']

    def body(name):
        pkg, base = name.split('/')
        return (share / pkg / 'msg' / f'{base}.msg').read_text()

    expected = body('nav_msgs/Odometry') + ''.join(
        f'\n{DELIM}\nMSG: {name}\n{body(name)}' for name in order)
    assert text.text == expected
    assert text.text.count(DELIM) == len(order)


def test_definition_without_ament_prefix_path(monkeypatch):
    monkeypatch.delenv('AMENT_PREFIX_PATH', raising=False)
    msgdefs.find_share_dir.cache_clear()
    try:
        share = msgdefs.find_share_dir('geometry_msgs')
        assert (share / 'msg' / 'Pose.msg').is_file()
        assert msgdefs.full_definition('geometry_msgs/msg/Pose').encoding == 'ros2msg'
    finally:
        msgdefs.find_share_dir.cache_clear()


def _fake_share(tmp_path, files):
    root = tmp_path / 'share'
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)

    def locate(pkg):
        d = root / pkg
        if not d.is_dir():
            raise msgdefs.DefinitionNotFoundError(pkg)
        return d
    return locate


def test_definition_format_examples(tmp_path):
    """The behaviours documented for rosbag2's definition source, on a made-up package."""
    locate = _fake_share(tmp_path, {
        'demo/msg/Basic.msg': 'float32 c\n',
        'demo/msg/Complex.msg': '# a comment naming demo/Fake here\ndemo/Basic b\nBasic[3] c\n',
        'demo/msg/Top.msg': 'Complex x\nother/Leaf y\n',
        'other/msg/Leaf.msg': 'uint8 K=1\ndemo/Basic z\n',
        # Only an .idl for this one: the whole definition falls back to IDL.
        'demo/msg/IdlOnly.idl': '#include "demo/msg/Basic.idl"\nmodule demo {};\n',
        'demo/msg/Basic.idl': 'module demo { module msg { struct Basic { float c; }; }; };\n',
    })
    top = msgdefs.full_definition('demo/msg/Top', locate)
    assert top.encoding == 'ros2msg'
    assert top.text == (
        'Complex x\nother/Leaf y\n'
        f'\n{DELIM}\nMSG: demo/Complex\n# a comment naming demo/Fake here\ndemo/Basic b\nBasic[3] c\n'
        f'\n{DELIM}\nMSG: demo/Basic\nfloat32 c\n'
        f'\n{DELIM}\nMSG: other/Leaf\nuint8 K=1\ndemo/Basic z\n')
    idl = msgdefs.full_definition('demo/msg/IdlOnly', locate)
    assert idl.encoding == 'ros2idl'
    assert idl.text == (
        f'{DELIM}\nIDL: demo/msg/IdlOnly\n#include "demo/msg/Basic.idl"\nmodule demo {{}};\n'
        f'\n{DELIM}\nIDL: demo/msg/Basic\n'
        'module demo { module msg { struct Basic { float c; }; }; };\n')
    assert msgdefs.full_definition('no/msg/Such/Thing', locate).encoding == 'unknown'
    with pytest.raises(msgdefs.DefinitionNotFoundError):
        msgdefs.full_definition('demo/msg/Missing', locate)
    assert msgdefs.definition_or_empty('nopkg/msg/X', locate) == msgdefs.MessageDefinition(
        'nopkg/msg/X', '', '')


_PRIMS = sorted(msgdefs.known_primitive_types())
_name = st.from_regex(r'[a-z][a-z0-9_]{0,8}', fullmatch=True)
_msg_type = st.builds(lambda p, t: f'{p}/{t}', st.sampled_from(['pkg_a', 'pkg_b']),
                      st.from_regex(r'[A-Z][A-Za-z0-9]{0,6}', fullmatch=True))
_field = st.tuples(st.one_of(st.sampled_from(_PRIMS), _msg_type,
                             st.from_regex(r'[A-Z][A-Za-z0-9]{0,6}', fullmatch=True)),
                   st.sampled_from(['', '[]', '[4]', '[<=3]']), _name)
_comment = st.text(alphabet='abc /XYZ_[]019', max_size=20).map(lambda s: '#' + s)


@given(st.lists(st.one_of(_field, _comment), max_size=12))
def test_msg_dependencies_property(lines):
    text = '\n'.join(x if isinstance(x, str) else f'{x[0]}{x[1]} {x[2]}' for x in lines) + '\n'
    expected = set()
    for x in lines:
        if isinstance(x, tuple) and x[0] not in _PRIMS:
            expected.add(x[0] if '/' in x[0] else f'ctx/{x[0]}')
    assert msgdefs.msg_dependencies(text, 'ctx') == sorted(expected)


def test_type_hash_from_share_json():
    h = msgdefs.type_hash('nav_msgs/msg/Odometry')
    assert h.startswith('RIHS01_') and len(h) == 7 + 64
    assert msgdefs.type_hash('nav_msgs/msg/NoSuchType') == ''


# ----------------------------------------------------------------------------- YAML

def test_qos_yaml_is_yaml_cpp_block_style():
    text = qos_profiles_to_yaml([QosProfile(history='unknown', depth=0)])
    assert text == (
        '- history: unknown\n  depth: 0\n  reliability: reliable\n  durability: volatile\n'
        '  deadline:\n    sec: 9223372036\n    nsec: 854775807\n'
        '  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n'
        '  liveliness: automatic\n'
        '  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n'
        '  avoid_ros_namespace_conventions: false')
    assert qos_profiles_to_yaml([]) == '[]'
    assert yaml_cpp_dump({'a': [], 'b': {'c': ['x', 'z']}, 'd': None, 'e': ''}) == (
        'a: []\nb:\n  c:\n    - x\n    - z\nd: ~\ne: ""')


_durations = st.one_of(st.just(DURATION_INFINITE),
                       st.builds(QosDuration, st.integers(0, 10**6), st.integers(0, 999_999_999)))
_profiles = st.builds(
    QosProfile,
    history=st.sampled_from(['system_default', 'keep_last', 'keep_all', 'unknown']),
    depth=st.integers(0, 10**6),
    reliability=st.sampled_from(['system_default', 'reliable', 'best_effort', 'unknown']),
    durability=st.sampled_from(['system_default', 'transient_local', 'volatile', 'unknown']),
    deadline=_durations, lifespan=_durations, liveliness_lease_duration=_durations,
    liveliness=st.sampled_from(['system_default', 'automatic', 'manual_by_topic', 'unknown']),
    avoid_ros_namespace_conventions=st.booleans())


@settings(max_examples=50)
@given(st.lists(_profiles, max_size=3))
def test_qos_yaml_round_trips(profiles):
    text = qos_profiles_to_yaml(profiles)
    assert (yaml.safe_load(text) or []) == [p.to_yaml_node() for p in profiles]
    parsed = parse_qos(text)  # rosbags' own parser of offered_qos_profiles
    assert [q.depth for q in parsed] == [p.depth for p in profiles]
    assert [q.reliability.name.lower() for q in parsed] == [p.reliability for p in profiles]
    assert [q.deadline.sec for q in parsed] == [p.deadline.sec for p in profiles]


@settings(max_examples=100)
@given(st.dictionaries(st.text(min_size=1, max_size=8), st.text(max_size=12), max_size=3))
def test_yaml_strings_round_trip(data):
    node = {'custom': data or None, 'list': list(data.values())}
    assert yaml.safe_load(yaml_cpp_dump(node)) == node


# ----------------------------------------------------------------------------- writer

@pytest.mark.parametrize('compression', [CompressionType.ZSTD, CompressionType.LZ4,
                                         CompressionType.NONE])
def test_round_trip_with_two_independent_readers(tmp_path, compression):
    path = tmp_path / 'run.mcap'
    msgs = write_sample_bag(path, BagWriterOptions(compression=compression))

    with AnyReader([path]) as reader:
        got = [(c.topic, c.msgtype, reader.deserialize(raw, c.msgtype), t)
               for c, t, raw in reader.messages()]
        for conn in reader.connections:
            assert conn.ext.serialization_format == 'cdr'
            assert conn.ext.offered_qos_profiles[0].depth == 0
    assert [(g[0], g[1]) for g in got] == [(m[0], m[1]) for m in msgs]
    for (_, _, ref), (_, _, dec, t) in zip(msgs, got):
        assert_msg_equal(ref, dec)

    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert (header.profile, header.library) == ('ros2', LIBRARY)
        assert header.library.startswith('quad_flight ') and 'mcap-python ' in header.library
        decoded = list(reader.iter_decoded_messages(log_time_order=False))
        summary = reader.get_summary()
    assert len(decoded) == len(msgs)
    for k, ((topic, type_name, ref), (schema, channel, message, dec)) in enumerate(zip(msgs, decoded)):
        assert channel.topic == topic and schema.name == type_name
        assert schema.encoding == 'ros2msg' and channel.message_encoding == 'cdr'
        assert schema.data.decode() == msgdefs.full_definition(type_name).text
        assert set(channel.metadata) == {'offered_qos_profiles', 'topic_type_hash'}
        assert channel.metadata['topic_type_hash'] == msgdefs.type_hash(type_name)
        assert (message.log_time, message.publish_time, message.sequence) == (
            1_000_000_000 + 1000 * k, 999_000_000 + k, 0)
        assert_msg_equal(ref, dec)
    assert summary.statistics.message_count == len(msgs)
    assert len(summary.schemas) == len({m[1] for m in msgs})  # one schema per type
    assert {c.compression for c in summary.chunk_indexes} == {
        {CompressionType.ZSTD: 'zstd', CompressionType.LZ4: 'lz4', CompressionType.NONE: ''}[
            compression]}


def test_rosbag2_metadata_records(tmp_path):
    path = tmp_path / 'meta.mcap'
    msgs = write_sample_bag(path, BagWriterOptions(ros_distro='jazzy'))
    with open(path, 'rb') as f:
        records = [r for r in StreamReader(f).records if isinstance(r, Metadata)]
    assert [r.name for r in records] == ['rosbag2', 'rosbag2']  # at open and at close
    assert records[0].metadata['serialized_metadata'] == (
        'version: 9\nstorage_identifier: mcap\nduration:\n  nanoseconds: 0\n'
        'starting_time:\n  nanoseconds_since_epoch: 9223372036854775807\nmessage_count: 0\n'
        'topics_with_message_count: []\ncompression_format: ""\ncompression_mode: ""\n'
        'relative_file_paths:\n  - meta.mcap\nfiles:\n  - path: meta.mcap\n    starting_time:\n'
        '      nanoseconds_since_epoch: 9223372036854775807\n    duration:\n'
        '      nanoseconds: 0\n    message_count: 0\ncustom_data: ~\nros_distro: jazzy')
    final = yaml.safe_load(records[1].metadata['serialized_metadata'])
    assert final['version'] == 9 and final['storage_identifier'] == 'mcap'
    assert final['message_count'] == len(msgs)
    assert final['starting_time']['nanoseconds_since_epoch'] == 1_000_000_000
    assert final['duration']['nanoseconds'] == 1000 * (len(msgs) - 1)
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in final['topics_with_message_count']}
    assert counts == {topic: sum(1 for m in msgs if m[0] == topic) for topic, _, _ in msgs}
    first = final['topics_with_message_count'][0]['topic_metadata']
    assert first['offered_qos_profiles'][0]['history'] == 'unknown'
    assert first['type_description_hash'] == msgdefs.type_hash(first['type'])
    assert final['files'][0]['message_count'] == len(msgs)
    assert final['relative_file_paths'] == ['meta.mcap'] and final['custom_data'] is None


def test_refuses_to_overwrite(tmp_path):
    path = tmp_path / 'x.mcap'
    path.write_bytes(b'keep me')
    with pytest.raises(BagExistsError, match='exists'):
        BagWriter(path)
    assert path.read_bytes() == b'keep me'
    BagWriter(path, BagWriterOptions(overwrite=True)).finish()
    assert path.read_bytes().startswith(b'\x89MCAP0\r\n')


def test_unwritable_path(tmp_path):
    blocker = tmp_path / 'file'
    blocker.write_text('')
    with pytest.raises(BagWriteError, match='cannot create'):
        BagWriter(blocker / 'x.mcap')
    if os.path.exists('/dev/full'):
        with pytest.raises(BagWriteError, match='disk full'):
            BagWriter('/dev/full', BagWriterOptions(overwrite=True))


class _FillingDisk(io.RawIOBase):
    """A file that accepts `capacity` bytes, then fails like a full disk."""

    def __init__(self, path, capacity):
        self._f = open(path, 'wb')
        self._left = capacity

    def writable(self):
        return True

    def seekable(self):
        return True

    def seek(self, offset, whence=0):
        return self._f.seek(offset, whence)

    def write(self, data):
        if len(data) > self._left:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self._left -= len(data)
        return self._f.write(data)

    def close(self):
        self._f.close()
        super().close()


def test_disk_full_while_recording(tmp_path, monkeypatch):
    import quad_record.bag as bag_module
    from std_msgs.msg import String
    path = tmp_path / 'full.mcap'
    monkeypatch.setattr(bag_module, 'open',
                        lambda p, mode: io.BufferedWriter(_FillingDisk(p, 20000)), raising=False)
    w = BagWriter(path, BagWriterOptions(compression=CompressionType.NONE))
    w.add_topic(TopicInfo('/t', 'std_msgs/msg/String'))
    raw = serialize_message(String(data='x' * 100))
    with pytest.raises(BagWriteError, match='disk full'):
        for i in range(1000):
            w.write('/t', raw, i)
            if i % 20 == 0:
                w.flush()
    with pytest.raises(BagClosedError, match='disk full'):
        w.write('/t', raw, 1)
    with pytest.raises(BagWriteError):
        w.finish()
    monkeypatch.undo()
    with open(path, 'rb') as f:  # what was flushed before the error is still readable
        stream = StreamReader(f).records
        n = 0
        try:
            for record in stream:
                n += isinstance(record, Message)
        except Exception:  # noqa: BLE001 - truncated end
            pass
    assert n >= 20


def test_flushed_data_survives_a_crash(tmp_path):
    from std_msgs.msg import String
    path = tmp_path / 'crash.mcap'
    w = BagWriter(path, BagWriterOptions(chunk_size_bytes=10**9))
    w.add_topic(TopicInfo('/t', 'std_msgs/msg/String'))
    for i in range(250):
        w.write('/t', serialize_message(String(data=str(i))), 10 + i)
    w.flush()
    for i in range(100):  # still in the open chunk when the process "dies"
        w.write('/t', serialize_message(String(data='lost')), 1000 + i)
    crashed = tmp_path / 'copy.mcap'
    shutil.copyfile(path, crashed)  # what is on disk at this moment
    w.finish()
    messages, error = [], None
    with open(crashed, 'rb') as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Message):
                    messages.append(record)
        except Exception as exc:  # noqa: BLE001 - the truncated end
            error = exc
    assert error is not None  # no footer: the file really was truncated
    assert [m.log_time for m in messages] == [10 + i for i in range(250)]


def test_input_validation(tmp_path):
    with pytest.raises(ValueError, match='absolute'):
        TopicInfo('odom', 'nav_msgs/msg/Odometry')
    with pytest.raises(ValueError, match='pkg/msg/Type'):
        TopicInfo('/odom', 'Odometry')
    with pytest.raises(ValueError):
        QosProfile(reliability='sometimes')
    with pytest.raises(ValueError):
        BagWriterOptions(chunk_size_bytes=0)
    with BagWriter(tmp_path / 'v.mcap') as w:
        w.add_topic(TopicInfo('/t', 'std_msgs/msg/String'))
        assert w.add_topic(TopicInfo('/t', 'std_msgs/msg/String')) == 1  # same channel
        with pytest.raises(ValueError):
            w.add_topic(TopicInfo('/t', 'std_msgs/msg/Bool'))
        with pytest.raises(ValueError, match='log_time_ns'):
            w.write('/t', b'', -1)
        with pytest.raises(UnknownTopicError):
            w.write('/nope', b'', 1)
    with pytest.raises(BagClosedError):
        w.write('/t', b'', 1)


def test_many_messages_all_read_back_in_order(tmp_path):
    """20000 Odometry-sized messages (zstd, many chunks): every one in the file, in order,
    with its bytes and log time, per the independent mcap reader. (The writer's rate is a
    benchmark, not a test: bench/bench_recorder.py measures it, 'raw BagWriter zstd' in
    the recorder section of BENCHMARKS.md.)"""
    from nav_msgs.msg import Odometry
    raw = serialize_message(Odometry())
    n = 20000
    path = tmp_path / 'many.mcap'
    with BagWriter(path) as w:
        w.add_topic(TopicInfo('/odom', 'nav_msgs/msg/Odometry'))
        for i in range(n):
            w.write('/odom', raw, i)
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        got = [(m.log_time, m.data) for _, _, m in reader.iter_messages(log_time_order=False)]
    assert [t for t, _ in got] == list(range(n))
    assert all(d == raw for _, d in got)
    assert summary.statistics.message_count == n
    assert len(summary.chunk_indexes) > 1
    assert {c.compression for c in summary.chunk_indexes} == {'zstd'}


# ----------------------------------------------------------------------------- provenance

def _doc(node, t_ns, changed=(), **params):
    import json
    return json.dumps({'node': node, 't_ns': t_ns, 'changed': list(changed),
                       'parameters': params, 'vehicle_definition': {'mass': 1.0}})


def test_metadata_and_attachments_round_trip_and_rosbag2_readers_skip_them(tmp_path):
    """BagWriter.add_metadata / add_attachment land in the file where they are written;
    quad_record.provenance reads them back (node records in order, with their times and
    extras), and rosbag2 readers (rosbags, mcap_ros2) see the same messages as before."""
    from std_msgs.msg import String

    from quad_record.provenance import PARAMETERS_METADATA, RECORDING_METADATA, read_provenance
    from quad_ros.param_record import METADATA_NAME
    assert METADATA_NAME == PARAMETERS_METADATA       # one name, two modules (no ROS import)
    path = tmp_path / 'prov.mcap'
    w = BagWriter(path)
    w.add_topic(TopicInfo('/t', 'std_msgs/msg/String'))
    w.add_metadata(RECORDING_METADATA, {'version': '9.9', 'recorder': '/r', 'time': 'sim'})
    w.add_attachment('scenario.yaml', b'a: 1\n', 'application/yaml', 5)
    w.add_metadata(PARAMETERS_METADATA, {'node': '/c', 't_ns': '0', 'json': _doc('/c', 0, k=1)})
    for i in range(50):
        w.write('/t', serialize_message(String(data=str(i))), 10 + i)
    w.add_metadata(PARAMETERS_METADATA, {'node': '/c', 't_ns': '31',
                                         'json': _doc('/c', 31, ['k'], k=2)})
    with pytest.raises(ValueError, match='rosbag2'):
        w.add_metadata('rosbag2', {'x': 'y'})
    with pytest.raises(ValueError, match='str'):
        w.add_metadata('other', {'x': 1})
    w.finish()
    prov = read_provenance(path)
    assert prov.recording == {'version': '9.9', 'recorder': '/r', 'time': 'sim'}
    assert [(a.name, a.media_type, a.log_time_ns, a.data) for a in prov.attachments] == [
        ('scenario.yaml', 'application/yaml', 5, b'a: 1\n')]
    assert prov.nodes == ['/c'] and prov.skipped == ()
    assert [(d.t_ns, d.changed, d.parameters) for d in prov.history('/c')] == [
        (0, (), {'k': 1}), (31, ('k',), {'k': 2})]
    assert prov.at('/c', 30).parameters == {'k': 1} and prov.at('/c', 31).parameters == {'k': 2}
    assert prov.history('/c')[0].extra == {'vehicle_definition': {'mass': 1.0}}
    assert prov.find('c') == '/c' and prov.find('c', '/') == '/c' and prov.find('c', 'x') is None
    with AnyReader([path.parent / path.name]) as r:   # rosbags: messages only
        assert sum(1 for _ in r.messages()) == 50
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert sum(1 for _ in reader.iter_decoded_messages()) == 50


def test_provenance_of_a_cut_file_is_what_came_before_the_cut(tmp_path):
    """A file cut in the middle (SIGKILL) still gives the records written before the cut,
    and a record that claims more bytes than the file holds ends the scan quietly."""
    from std_msgs.msg import String

    from quad_record.provenance import PARAMETERS_METADATA, read_provenance
    path = tmp_path / 'cut.mcap'
    w = BagWriter(path, BagWriterOptions(chunk_size_bytes=1000))
    w.add_topic(TopicInfo('/t', 'std_msgs/msg/String'))
    w.add_metadata(PARAMETERS_METADATA, {'node': '/a', 't_ns': '0', 'json': _doc('/a', 0, k=1)})
    for i in range(200):
        w.write('/t', serialize_message(String(data='x' * 50)), i)
    w.flush()
    size = path.stat().st_size
    w.add_metadata(PARAMETERS_METADATA, {'node': '/b', 't_ns': '0', 'json': _doc('/b', 0, k=1)})
    w.finish()
    data = path.read_bytes()
    cut = tmp_path / 'cut_copy.mcap'
    cut.write_bytes(data[:size + 20])               # inside the second metadata record
    assert read_provenance(cut).nodes == ['/a']
    assert read_provenance(path).nodes == ['/a', '/b']

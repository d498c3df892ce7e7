"""quad_record.recorder_node: a recorder process against publishers in this test process.

Checks no drop at 1 kHz (counts per topic equal to what was published), field-by-field
equality through two independent readers (rosbags, mcap-ros2-support), QoS/type-hash channel
metadata against what the publishers' endpoints report, latched topics, sim-time stamping
(including messages that arrive before the first /clock), SIGINT/SIGTERM finishing the file,
SIGKILL leaving everything up to the last flush readable, and refusing to overwrite.
Runtime ~25 s.
"""
from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
from rclpy.duration import Duration
import yaml
from mcap.reader import make_reader
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory
from nav_msgs.msg import Odometry, Path as PathMsg
from geometry_msgs.msg import PoseStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState

from test_bag import assert_msg_equal

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def ros_node(ros_env):
    """An rclpy node of this process in the test's own ROS domain."""
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    node = rclpy.create_node('test_publisher', context=context)
    yield node
    node.destroy_node()
    context.try_shutdown()


def start_recorder(ros_env, tmp_path, *params, name='rec'):
    log = open(tmp_path / f'{name}.log', 'w')
    args = [sys.executable, '-m', 'quad_record.recorder_node', '--ros-args']
    for p in params:
        args += ['-p', p]
    proc = subprocess.Popen(args, env=ros_env, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    proc.log_path = tmp_path / f'{name}.log'
    return proc


def stop(proc, sig=signal.SIGINT, timeout=20.0):
    """Stop the recorder; one that does not exit within timeout is asked for its stacks
    (quad_ros.common.STACKS_SIGNAL), killed, and the test fails with its log."""
    from quad_ros.common import STACKS_SIGNAL
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.send_signal(STACKS_SIGNAL)
        deadline = time.monotonic() + 5.0
        while 'File "' not in proc.log_path.read_text() and time.monotonic() < deadline:
            time.sleep(0.05)
        raise AssertionError(f'the recorder did not exit within {timeout:g} s of {sig!r}; '
                             f'its log and stacks:\n{proc.log_path.read_text()[-6000:]}')
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def wait_for(condition, timeout, what, proc=None):
    deadline = time.monotonic() + timeout
    while not condition():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f'recorder exited ({proc.returncode}) while waiting for {what}:\n'
                                 + proc.log_path.read_text())
        if time.monotonic() > deadline:
            raise AssertionError(f'timeout waiting for {what}'
                                 + (f':\n{proc.log_path.read_text()}' if proc else ''))
        time.sleep(0.02)


def flushed_counts(path):
    """Messages per topic already in the (possibly unfinished) file, via a non-seeking read."""
    topics, counts = {}, {}
    try:
        with open(path, 'rb') as f:
            for record in StreamReader(f).records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message):
                    topic = topics.get(record.channel_id)
                    counts[topic] = counts.get(topic, 0) + 1
    except Exception:  # noqa: BLE001 - the unfinished end of a file being written
        pass
    return counts


def wait_for_counts(path, expected, proc, timeout=20.0):
    """Wait until the recorder has flushed at least `expected` messages per topic."""
    try:
        wait_for(lambda: all(flushed_counts(path).get(k, 0) >= v for k, v in expected.items()),
                 timeout, f'{expected} in {path.name}', proc)
    except AssertionError as e:
        raise AssertionError(f'{e}\nflushed so far: {flushed_counts(path)}') from None


def publish_paced(publishers_and_makers, n, rate_hz, on_step=None):
    """Publish n rounds at rate_hz (sleep-paced, no busy wait); returns send times [s]."""
    period = 1.0 / rate_hz
    t0 = time.perf_counter()
    sent = []
    for i in range(n):
        for pub, make in publishers_and_makers:
            pub.publish(make(i))
        sent.append(time.perf_counter())
        if on_step is not None and on_step(i):
            break
        delay = t0 + (i + 1) * period - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    return sent


def make_odom(i):
    m = Odometry()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(i * 1_000_000, 1_000_000_000)
    m.header.frame_id = 'map_ned'
    m.child_frame_id = 'base_link_frd'
    m.pose.pose.position.x = float(i)
    m.pose.pose.orientation.w = 1.0
    m.pose.covariance[7] = 0.5 * i
    m.twist.twist.linear.z = -0.001 * i
    return m


def make_imu(i):
    m = Imu()
    m.header.frame_id = 'base_link_frd'
    m.linear_acceleration.z = -9.80665 + 1e-3 * i
    return m


def make_joints(i):
    m = JointState()
    m.name = ['rotor_0', 'rotor_1', 'rotor_2', 'rotor_3']
    m.velocity = [1000.0 + i, -1000.0 - i, 1000.5 + i, -1000.5 - i]
    return m


def read_all(path):
    """{topic: [(log_time, publish_time, decoded)]} via mcap-ros2-support, plus the reader."""
    out = {}
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append(
                (message.log_time, message.publish_time, decoded))
        channels = {c.topic: c for c in reader.get_summary().channels.values()}
    return out, channels


def test_records_full_rate_without_drops(ros_env, ros_node, tmp_path):
    n = 3000
    # As deep as the product's state streams (quad_ros.qos.STATE_DEPTH): a reliable
    # keep-last writer drops its oldest unacked sample when its history is full, so a
    # 10-deep one loses messages in a stall of the machine, before any recorder sees them.
    reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pubs = {'odom': ros_node.create_publisher(Odometry, 'odom', reliable),
            'imu': ros_node.create_publisher(Imu, 'imu', reliable),
            'motor_speeds': ros_node.create_publisher(JointState, 'motor_speeds', reliable),
            'plan': ros_node.create_publisher(PathMsg, 'plan', latched)}
    plan = PathMsg()
    plan.header.frame_id = 'map_ned'
    plan.poses = [PoseStamped() for _ in range(3)]
    plan.poses[2].pose.position.z = -2.0
    pubs['plan'].publish(plan)  # before the recorder exists: must arrive as a latched message
    out = tmp_path / 'full.mcap'
    t_start = time.time_ns()
    rec = start_recorder(ros_env, tmp_path, f'output:={out}', 'discovery_period_s:=0.2')
    try:
        wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 30,
                 'recorder subscriptions', rec)
        publish_paced([(pubs['odom'], make_odom), (pubs['imu'], make_imu),
                       (pubs['motor_speeds'], make_joints)], n, 1000.0)
        # Everything must be in the file (flushed every 0.5 s) before stopping.
        wait_for_counts(out, {'/odom': n, '/imu': n, '/motor_speeds': n, '/plan': 1}, rec)
    finally:
        code = stop(rec, signal.SIGINT)
    t_end = time.time_ns()
    assert code == 0, rec.log_path.read_text()

    data, channels = read_all(out)
    counts = {k: len(v) for k, v in data.items()}
    # 'All topics' includes the graph's own /rosout (the nodes' log lines) like rosbag2 -a.
    ours = {k: v for k, v in counts.items() if k not in ('/rosout', '/parameter_events')}
    assert ours == {'/odom': n, '/imu': n, '/motor_speeds': n, '/plan': 1}, counts
    for i, (log_ns, pub_ns, decoded) in enumerate(data['/odom']):
        assert_msg_equal(make_odom(i), decoded)
        assert t_start <= pub_ns <= log_ns <= t_end  # system clock: send before receive
    # The middleware's source timestamps were used (not a copy of the receive time).
    assert sum(pub < log for log, pub, _ in data['/odom']) > n // 2
    for i, (_, _, decoded) in enumerate(data['/motor_speeds']):
        assert_msg_equal(make_joints(i), decoded)
    assert_msg_equal(plan, data['/plan'][0][2])

    with AnyReader([out]) as reader:  # second, independent reader
        got = {}
        for conn, _, raw in reader.messages():
            got.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    assert {k: len(v) for k, v in got.items()} == counts
    for i, msg in enumerate(got['/imu']):
        assert_msg_equal(make_imu(i), msg)
    for i, msg in enumerate(got['/odom']):
        assert_msg_equal(make_odom(i), msg)

    # Channel metadata against what the publishers' endpoints report to the graph.
    for topic, pub in pubs.items():
        # this node's own endpoint (a CI run once saw a second /odom publisher here:
        # another in-process node on a reused domain id; the channel is checked against
        # ours, and the recording above holds exactly our messages)
        (info,) = [i for i in ros_node.get_publishers_info_by_topic(topic)
                   if i.node_name == ros_node.get_name()]
        meta = channels['/' + topic].metadata
        assert meta['topic_type_hash'] == str(info.topic_type_hash)
        profiles = yaml.safe_load(meta['offered_qos_profiles'])
        # (a loaded CI run saw two profiles twice, its cause not shown: the graph's view of
        # the publishers then, to tell a foreign endpoint from a duplicate of ours)
        assert len(profiles) == 1, (topic, profiles, [
            (i.node_name, i.node_namespace, bytes(i.endpoint_gid).hex()) for i in
            ros_node.get_publishers_info_by_topic(topic)],
            ros_env['ROS_DOMAIN_ID'])
        (offered,) = profiles
        assert offered['reliability'] == info.qos_profile.reliability.name.lower()
        assert offered['durability'] == info.qos_profile.durability.name.lower()
        assert offered['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    # The file was finished: summary with statistics and the final rosbag2 metadata.
    with open(out, 'rb') as f:
        reader = make_reader(f)
        assert reader.get_summary().statistics.message_count == sum(counts.values())
        final = list(reader.iter_metadata())[-1]
    meta = yaml.safe_load(final.metadata['serialized_metadata'])
    assert meta['message_count'] == sum(counts.values())


def test_sim_time_stamps_and_sigterm(ros_env, ros_node, tmp_path):
    out = tmp_path / 'sim.mcap'
    # Deep enough for the whole test: a reliable keep-last writer drops its oldest unacked
    # sample when its history is full, so depth 10 at 1 kHz lost messages in a stall.
    reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    odom_pub = ros_node.create_publisher(Odometry, 'odom', reliable)
    rec = start_recorder(ros_env, tmp_path, f'output:={out}', 'use_sim_time:=true',
                         'topics:=[odom, /clock]', 'discovery_period_s:=0.2')
    try:
        wait_for(lambda: odom_pub.get_subscription_count() > 0, 30, 'odom subscription', rec)
        early = 5
        for i in range(early):  # no /clock publisher yet: sim time is not valid
            odom_pub.publish(make_odom(i))
        # Delivered before any /clock exists (they are buffered in memory, not in the file).
        # Acked means the recorder's middleware has them, not that its executor took them:
        # wait for its log line, or a /clock taken first would stamp them as live ones.
        assert odom_pub.wait_for_all_acked(Duration(seconds=10))
        wait_for(lambda: 'first message on /odom' in rec.log_path.read_text(), 30,
                 'the recorder to take the first odom', rec)
        clock_pub = ros_node.create_publisher(Clock, '/clock', reliable)
        # Two subscribers: rclpy's TimeSource (use_sim_time) and the recording one.
        wait_for(lambda: clock_pub.get_subscription_count() >= 2, 30, 'clock subscriptions', rec)
        t0_ns = 5_000_000_000

        def make_clock(i):
            c = Clock()
            c.clock.sec, c.clock.nanosec = divmod(t0_ns + i * 1_000_000, 1_000_000_000)
            return c
        n = 300
        publish_paced([(clock_pub, make_clock), (odom_pub, lambda i: make_odom(early + i))],
                      n, 1000.0)
        wait_for_counts(out, {'/clock': n, '/odom': early + n}, rec)
    finally:
        code = stop(rec, signal.SIGTERM)
    assert code == 0, rec.log_path.read_text()
    data, _ = read_all(out)
    assert len(data['/clock']) == n and len(data['/odom']) == early + n
    for i, (log_ns, _, decoded) in enumerate(data['/clock']):
        assert log_ns == t0_ns + i * 1_000_000  # a /clock message carries its own time
    odom_logs = [log for log, _, _ in data['/odom']]
    assert odom_logs[:early] == [t0_ns] * early  # buffered, stamped with the first /clock
    # (the first paced odom messages may be taken before the first /clock too)
    buffered = re.search(r'writing (\d+) earlier messages stamped with it', rec.log_path.read_text())
    assert buffered and int(buffered.group(1)) >= early, rec.log_path.read_text()
    assert all(t0_ns <= t <= t0_ns + (n - 1) * 1_000_000 for t in odom_logs)
    assert odom_logs == sorted(odom_logs)
    # Publish time is the sender's system clock (rosbag2 does the same with sim time).
    assert all(abs(pub - time.time_ns()) < 600e9 for _, pub, _ in data['/odom'])
    for i, (_, _, decoded) in enumerate(data['/odom']):
        assert_msg_equal(make_odom(i), decoded)


def test_sim_time_without_any_clock_still_writes_everything(ros_env, ros_node, tmp_path):
    """use_sim_time but /clock never arrives (no clock source, or its discovery is late for
    the whole run): the messages are written at the finish, with their system receive
    times as log times, never thrown away."""
    out = tmp_path / 'noclock.mcap'
    reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    odom_pub = ros_node.create_publisher(Odometry, 'odom', reliable)
    rec = start_recorder(ros_env, tmp_path, f'output:={out}', 'use_sim_time:=true',
                         'topics:=[odom]', 'discovery_period_s:=0.2')
    try:
        wait_for(lambda: odom_pub.get_subscription_count() > 0, 30, 'odom subscription', rec)
        t0 = time.time_ns()
        n = 20
        for i in range(n):
            odom_pub.publish(make_odom(i))
        assert odom_pub.wait_for_all_acked(Duration(seconds=10))
    finally:
        code = stop(rec, signal.SIGINT)
    log = rec.log_path.read_text()
    assert code == 0, log
    assert f'no /clock arrived: {n} messages written with their system receive times' in log
    data, _ = read_all(out)
    assert len(data['/odom']) == n
    assert all(t0 - 1e9 < log_ns < time.time_ns() for log_ns, _, _ in data['/odom'])
    for i, (_, _, decoded) in enumerate(data['/odom']):
        assert_msg_equal(make_odom(i), decoded)


def test_parameter_records_become_metadata_never_a_channel(ros_env, ros_node, tmp_path):
    """Issue 17: a parameter document on /quad_flight/parameters (latched, published before
    the recorder starts, as a node does at start-up) and a later one are written as
    quad_flight.parameters metadata, in order; the topic is never a channel, also when
    every topic is recorded; the recorder's own record, its recording entry and an
    attachment are in the file too."""
    import json

    from std_msgs.msg import String

    from quad_record.provenance import read_provenance
    from quad_ros.param_record import PARAMETERS_TOPIC
    from quad_ros.qos import PARAMETERS_QOS
    out = tmp_path / 'params.mcap'
    scenario = tmp_path / 'my_scenario.yaml'
    scenario.write_text('a: 1\n')
    pub = ros_node.create_publisher(String, PARAMETERS_TOPIC, PARAMETERS_QOS)
    text = ros_node.create_publisher(String, 'text', QoSProfile(
        depth=100, reliability=ReliabilityPolicy.RELIABLE))

    def doc(t_ns, k):
        return String(data=json.dumps({'node': '/fake', 't_ns': t_ns, 'changed': [],
                                       'parameters': {'k': k}}))
    pub.publish(doc(0, 1))
    rec = start_recorder(ros_env, tmp_path, f'output:={out}', 'discovery_period_s:=0.1',
                         f'attachments:=[{scenario}]')
    try:
        wait_for(lambda: pub.get_subscription_count() > 0 and text.get_subscription_count() > 0,
                 30, 'the recorder subscribing', rec)
        pub.publish(doc(7, 2))
        text.publish(String(data='x'))
        assert pub.wait_for_all_acked(Duration(seconds=10))
        assert text.wait_for_all_acked(Duration(seconds=10))
    finally:
        code = stop(rec, signal.SIGINT)
        ros_node.destroy_publisher(pub)      # no latched record left for later tests
        ros_node.destroy_publisher(text)
    assert code == 0, rec.log_path.read_text()
    prov = read_provenance(out)
    assert [(d.t_ns, d.parameters) for d in prov.history('/fake')] == [(0, {'k': 1}), (7, {'k': 2})]
    assert prov.recording['time'] == 'system' and prov.recording['recorder'] == '/recorder'
    assert prov.at('/recorder').parameters['attachments'] == [str(scenario)]
    assert [(a.name, a.data) for a in prov.attachments] == [('my_scenario.yaml', b'a: 1\n')]
    data, _ = read_all(out)
    assert PARAMETERS_TOPIC not in data and len(data['/text']) == 1


@pytest.mark.parametrize('drop', [True, False])
def test_a_resent_stamped_message_is_recorded_once(drop, ros_env, ros_node, tmp_path):
    """drop_resent (default): a message of a stamped type that repeats the previous one of
    its topic byte for byte (the simulator's re-send of a held state) is written once; the
    same stamp with other content, a repeat after another message, and repeats of an
    unstamped type (std_msgs/String) are all kept. drop_resent:=false keeps everything.
    Published as serialized bytes, as the simulator re-sends: two typed publishes of one
    message can differ in their CDR padding (rmw does not clear it; seen in CI)."""
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String
    out = tmp_path / 'resent.mcap'
    reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {'odom': ros_node.create_publisher(Odometry, 'odom', reliable),
            'clock': ros_node.create_publisher(Clock, '/clock', reliable),
            'text': ros_node.create_publisher(String, 'text', reliable)}
    rec = start_recorder(ros_env, tmp_path, f'output:={out}', 'topics:=[odom, /clock, text]',
                         f'drop_resent:={str(drop).lower()}', 'discovery_period_s:=0.1')
    other = make_odom(0)
    other.pose.pose.position.y = 1.0              # same stamp, other content
    odoms = [make_odom(0), make_odom(0), make_odom(0), other, make_odom(0), make_odom(1)]
    clocks = [0, 0, 4_000_000, 4_000_000]
    texts = ['a', 'a', 'a']
    try:
        wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 30,
                 'subscriptions', rec)
        once = {}               # one serialization per distinct message: repeats are its bytes

        def cdr(m):
            return once.setdefault(repr(m), serialize_message(m))
        for m in odoms:
            pubs['odom'].publish(cdr(m))
        for ns in clocks:
            c = Clock()
            c.clock.sec, c.clock.nanosec = divmod(ns, 1_000_000_000)
            pubs['clock'].publish(cdr(c))
        for t in texts:
            pubs['text'].publish(cdr(String(data=t)))
        assert all(p.wait_for_all_acked(Duration(seconds=10)) for p in pubs.values())
    finally:
        code = stop(rec, signal.SIGINT)
    log = rec.log_path.read_text()
    assert code == 0, log
    data, _ = read_all(out)
    got_x = [(d.pose.pose.position.x, d.pose.pose.position.y) for _, _, d in data['/odom']]
    got_clock = [d.clock.sec * 1_000_000_000 + d.clock.nanosec for _, _, d in data['/clock']]
    if drop:
        assert got_x == [(0.0, 0.0), (0.0, 1.0), (0.0, 0.0), (1.0, 0.0)], got_x
        assert got_clock == [0, 4_000_000], got_clock
        assert '4 re-sent messages kept once (drop_resent)' in log, log
    else:
        assert len(got_x) == len(odoms) and len(got_clock) == len(clocks), (got_x, got_clock)
    assert [d.data for _, _, d in data['/text']] == texts


def test_sigkill_keeps_flushed_messages(ros_env, ros_node, tmp_path):
    out = tmp_path / 'killed.mcap'
    pub = ros_node.create_publisher(Odometry, 'odom',     # deep: see the full-rate test
                                    QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    rec = start_recorder(ros_env, tmp_path, f'output:={out}', 'topics:=[odom]',
                         'flush_period_s:=0.5')
    try:
        wait_for(lambda: pub.get_subscription_count() > 0, 30, 'odom subscription', rec)
        kill_after = 2500

        def maybe_kill(i):
            if i + 1 == kill_after:
                rec.send_signal(signal.SIGKILL)
                return True
            return False
        sent = publish_paced([(pub, make_odom)], kill_after, 1000.0, on_step=maybe_kill)
        t_kill = time.perf_counter()
        rec.wait(10)
    finally:
        stop(rec, signal.SIGKILL)
    assert len(sent) == kill_after
    n_before_1s = sum(1 for t in sent if t <= t_kill - 1.0)
    logs, error = [], None
    with open(out, 'rb') as f:  # non-seeking reader: the summary is missing
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Message):
                    logs.append(record)
        except Exception as exc:  # noqa: BLE001 - truncated end of a killed writer
            error = exc
    assert error is not None
    assert n_before_1s <= len(logs) <= kill_after, (n_before_1s, len(logs))
    decoder = DecoderFactory()
    with open(out, 'rb') as f:
        schema = next(r for r in StreamReader(f).records if type(r).__name__ == 'Schema')
    decode = decoder.decoder_for('cdr', schema)
    for i, record in enumerate(logs):  # in order, nothing missing in between
        assert decode(record.data).pose.pose.position.x == float(i)


def test_refuses_existing_output_and_unwritable(ros_env, tmp_path):
    existing = tmp_path / 'old.mcap'
    existing.write_bytes(b'precious')
    rec = start_recorder(ros_env, tmp_path, f'output:={existing}', name='exists')
    assert rec.wait(30) == 2
    assert 'exists' in rec.log_path.read_text()
    assert existing.read_bytes() == b'precious'
    blocker = tmp_path / 'not_a_dir'
    blocker.write_text('')
    rec = start_recorder(ros_env, tmp_path, f'output:={blocker}/x.mcap', name='unwritable')
    assert rec.wait(30) == 2
    assert 'not a directory' in rec.log_path.read_text()


# ---------------------------------------------------------------------------
# parameters at start-up, --help (quad_ros.common.run_node / ParamSpec)
# ---------------------------------------------------------------------------

@pytest.mark.parametrize('param, words', [
    ('flush_period_s:=0.0', 'flush_period_s'),          # below the declared range
    ('discovery_period_s:=61.0', 'discovery_period_s'),  # above it
    ('flush_period_s:=1', 'floating-point'),            # wrong type (int for a double)
    ('qos_depth:=0', 'qos_depth'),
    ('max_duration_s:=-1.0', 'max_duration_s'),
    ('max_duration_s:=.nan', 'max_duration_s'),
    ('compression:=gzip', 'compression'),               # not one of the choices
    ('executor:=threads', 'executor'),
    ('topics:=[odom, "not a topic!"]', 'not a topic!'),  # invalid topic name
    ('exclude_topics:=[1.5, 2.5]', 'list of strings'),  # wrong element type
    ('attachments:=[/nonexistent/scenario.yaml]', 'scenario.yaml'),   # unreadable file
])
def test_bad_startup_parameter_gives_one_line_and_exit_2(param, words, tmp_path, capfd):
    """In-process main() (as the console script runs it): one line naming the problem,
    status 2, no file created."""
    from quad_record.recorder_node import main
    out = tmp_path / 'never.mcap'
    capfd.readouterr()
    rc = main(['recorder', '--ros-args', '-p', f'output:={out}', '-p', param])
    err = capfd.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, err
    assert len(lines) == 1, err
    assert lines[0].startswith('recorder: error:') and words in lines[0], lines[0]
    assert not out.exists()


def test_console_script_bad_parameter_and_help(ros_env, tmp_path):
    """The installed ``recorder`` script: a bad value -> one line, status 2; --help lists
    every parameter with its range / choices and does not start ROS (a domain id that
    makes the middleware fail cannot disturb it)."""
    exe = str(Path(sys.executable).parent / 'recorder')
    r = subprocess.run([exe, '--ros-args', '-p', f'output:={tmp_path / "x.mcap"}',
                        '-p', 'chunk_size_bytes:=0'], env=ros_env, capture_output=True,
                       text=True, timeout=60)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith('recorder: error:') and 'chunk_size_bytes' in lines[0]
    assert 'Traceback' not in r.stdout + r.stderr
    from quad_record.recorder_node import PARAMETERS
    env = dict(ros_env, ROS_DOMAIN_ID='999')
    r = subprocess.run([exe, '--help'], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    for s in PARAMETERS:
        assert f'  {s.name} (default' in r.stdout, s.name
    assert '{zstd, lz4, none}' in r.stdout and '{events, single}' in r.stdout
    assert 'flush_period_s (default 0.5, [0.001, 60])' in r.stdout


def test_runtime_parameter_changes(ros_env, ros_node, tmp_path):
    """flush_period_s can change at run time (the flush timer restarts with it); read-only
    parameters and out-of-range values are refused with a reason."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    out = tmp_path / 'rt.mcap'
    pub = ros_node.create_publisher(Odometry, 'odom',
                                    QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    rec = start_recorder(ros_env, tmp_path, f'output:={out}', 'topics:=[odom]',
                         'flush_period_s:=60.0')
    try:
        wait_for(lambda: pub.get_subscription_count() > 0, 30, 'odom subscription', rec)
        client = ros_node.create_client(SetParameters, '/recorder/set_parameters')
        ex = rclpy.executors.SingleThreadedExecutor(context=ros_node.context)
        ex.add_node(ros_node)

        def set_param(name, value):
            assert client.wait_for_service(timeout_sec=30)
            fut = client.call_async(SetParameters.Request(
                parameters=[Parameter(name, value=value).to_parameter_msg()]))
            ex.spin_until_future_complete(fut, timeout_sec=30)
            return fut.result().results[0]
        for name, value in (('compression', 'lz4'), ('topics', ['imu']),
                            ('flush_period_s', 0.0), ('flush_period_s', 61.0)):
            r = set_param(name, value)
            assert not r.successful and r.reason, (name, value)
        publish_paced([(pub, make_odom)], 20, 200.0)
        # Flushing every 60 s: nothing is in the file yet.
        assert flushed_counts(out).get('/odom', 0) == 0
        assert set_param('flush_period_s', 0.05).successful
        wait_for_counts(out, {'/odom': 20}, rec, timeout=10.0)
    finally:
        code = stop(rec, signal.SIGINT)
    assert code == 0, rec.log_path.read_text()


def test_messages_delivered_but_not_taken_at_the_stop_are_written(ros_node, tmp_path):
    """A stop request ends the spinning with messages in the subscriptions' queues that the
    middleware has already acknowledged (their writers will not send them again): the
    recorder takes them (RecorderNode.drain, in its exit path) before it finishes the
    file. A CI run lost 7 of 20 that way. Here the recorder is never spun after its
    subscription matched, so every message is still queued at the finish."""
    from rclpy.duration import Duration as RclDuration
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from quad_record.recorder_node import RecorderNode
    out = tmp_path / 'drain.mcap'
    rec = RecorderNode(context=ros_node.context, parameter_overrides=[
        Parameter('output', value=str(out)), Parameter('topics', value=['odom']),
        Parameter('discovery_period_s', value=0.1)])
    pub = ros_node.create_publisher(Odometry, 'odom', QoSProfile(
        depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    ex = SingleThreadedExecutor(context=ros_node.context)
    try:
        ex.add_node(rec)
        wait_for(lambda: ex.spin_once(timeout_sec=0.05) or pub.get_subscription_count() > 0,
                 30, 'the recorder subscribing to /odom')
        ex.remove_node(rec)
        n = 50
        for i in range(n):
            pub.publish(make_odom(i))
        assert pub.wait_for_all_acked(RclDuration(seconds=10))
        assert rec.drain() == n
        summary = rec.finish()
    finally:
        ex.shutdown()
        rec.destroy_node()
    assert summary.topic_message_counts == {'/odom': n}
    data, _ = read_all(out)
    assert [d.pose.pose.position.x for _, _, d in data['/odom']] == [float(i) for i in range(n)]

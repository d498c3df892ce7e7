"""quad_ros.cdr, the raw CDR fast path, against the typed path (rclpy serialization +
quad_ros.conversions).

Oracles:
* bytes: rclpy.serialization.serialize_message of the typed message conversions builds.
  It leaves alignment padding uninitialised and appends a few bytes of its size
  estimate, so the comparison needs to know which bytes are padding: an independent
  XCDR1 writer here (:func:`oracle_cdr`, driven by the messages' own field
  introspection, padding zeroed and marked) gives that; the encoders must equal it
  exactly, and it must equal serialize_message everywhere but at padding and in the
  estimate's tail. One ROS round trip checks the encoders against the bytes a typed
  publisher puts on the wire.
* values and rejections: deserialize_message + conversions; results equal exactly,
  rejections by the same kind and message. Truncated and garbage payloads are
  rejected ('size'), never another exception.
Hypothesis runs derandomized (conftest), so the examples are the same every run.
"""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from builtin_interfaces.msg import Duration
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from trajectory_msgs.msg import MultiDOFJointTrajectory

from quad_core.frames import ned_frd_to_enu_flu_unchecked
from quad_core.types import MotorCommand, Setpoint, TrajectorySample, VehicleState
from quad_core.vehicle import load_vehicle
from quad_planner.flatness import flat_to_setpoints
from quad_planner.trajectories import Figure8, YawMode
from quad_ros import cdr
from quad_ros import conversions as conv
from quad_ros.conversions import MessageRejected

VEHICLE = load_vehicle('crazyflie')

# ---------------------------------------------------------------------------
# an independent XCDR1 writer (padding zeroed and marked)
# ---------------------------------------------------------------------------

_PRIM = {'double': 'd', 'float': 'f', 'int8': 'b', 'uint8': 'B', 'int16': 'h', 'uint16': 'H',
         'int32': 'i', 'uint32': 'I', 'int64': 'q', 'uint64': 'Q', 'boolean': '?',
         'octet': 'B', 'byte': 'B', 'char': 'B'}


class _Oracle:
    def __init__(self):
        self.b = bytearray(b'\x00\x01\x00\x00')
        self.pad = [False] * 4

    def align(self, n):
        k = (-(len(self.b) - 4)) % n
        self.b += bytes(k)
        self.pad += [True] * k

    def put(self, fmt, *v):
        raw = struct.pack('<' + fmt, *v)
        self.b += raw
        self.pad += [False] * len(raw)

    def prim(self, t, v):
        f = _PRIM[t]
        self.align(struct.calcsize(f))
        self.put(f, v)

    def string(self, s):
        e = s.encode()
        self.prim('uint32', len(e) + 1)
        self.put(f'{len(e) + 1}s', e + b'\x00')

    def value(self, t, v):
        if t.startswith('sequence<'):
            inner = t[len('sequence<'):-1]
            self.prim('uint32', len(v))
            for x in v:
                self.value(inner, x)
        elif t.endswith(']'):
            inner = t[:t.index('[')]
            for x in v:
                self.value(inner, x)
        elif t == 'string':
            self.string(v)
        elif t in _PRIM:
            self.prim(t, v)
        else:
            self.message(v)

    def message(self, m):
        for name, t in m.get_fields_and_field_types().items():
            self.value(t, getattr(m, name))


def oracle_cdr(msg) -> tuple[bytes, list]:
    """(CDR bytes with zero padding, padding mask) of a typed message."""
    o = _Oracle()
    o.message(msg)
    return bytes(o.b), o.pad


def assert_same_bytes(raw: bytes, msg):
    """raw == the oracle's bytes exactly, and the oracle == serialize_message except at
    padding and in serialize_message's size-estimate tail."""
    want, pad = oracle_cdr(msg)
    assert raw == want
    ser = serialize_message(msg)
    assert len(want) <= len(ser) <= len(want) + 16
    diff = [i for i in range(len(want)) if ser[i] != want[i]]
    assert all(pad[i] for i in diff), diff


def test_oracle_agrees_with_serialize_message_at_every_data_byte():
    """The oracle itself: for messages with nonzero data everywhere, serialize_message
    differs from it only where the oracle says padding."""
    j = JointState()
    j.header.frame_id = 'abc'
    j.name = ['a', 'bcdefgh', 'ij']
    j.position = [1.0]
    j.velocity = [2.0, 3.0]
    o = Odometry()
    o.header.frame_id = 'x'
    o.child_frame_id = 'yz'
    o.pose.covariance = [float(i + 1) for i in range(36)]
    for m in (j, o):
        want, pad = oracle_cdr(m)
        ser = serialize_message(m)
        assert [i for i in range(len(want)) if ser[i] != want[i] and not pad[i]] == []
        assert deserialize_message(want, type(m)) == m


# ---------------------------------------------------------------------------
# strategies
# ---------------------------------------------------------------------------

fin = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
tiny_or_big = st.one_of(fin, st.sampled_from([0.0, -0.0, 5e-324, 1e300, -1e300, 2.5e-310]))
vec3 = st.tuples(tiny_or_big, tiny_or_big, tiny_or_big).map(np.array)
unit_q = (st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))
          .map(lambda q: np.array(q if sum(x * x for x in q) > 0.01 else (1.0, 0.0, 0.0, q[0])))
          .map(lambda q: q / np.linalg.norm(q)))
speeds = st.tuples(*[st.floats(0, 3000)] * 4).map(np.array)
states = st.builds(VehicleState, vec3, vec3, unit_q, vec3, speeds)
stamps = st.integers(0, 2 ** 31 * 10 ** 9 - 1)
# prefixes of several lengths: every alignment of the strings after them
prefixes = st.sampled_from(['', 'uav1/', 'u', 'ab', 'abc/', 'uav12', 'x/yz', 'vehicle_7/'])


# ---------------------------------------------------------------------------
# encoders: byte-identical to the typed messages
# ---------------------------------------------------------------------------


@settings(max_examples=60)
@given(states, stamps, prefixes, st.booleans())
def test_odometry_encoders_bytes(s, t, prefix, with_cov):
    pc = np.arange(36.0) * 0.5 if with_cov else None
    tc = (np.arange(36.0) - 7.0) if with_cov else None
    ned = cdr.OdometryNedEncoder(prefix, pc, tc)
    assert_same_bytes(ned.state(s, t), conv.state_to_odometry_ned(s, t, prefix, pc, tc))
    enu = cdr.OdometryEnuEncoder(prefix, pc, tc)
    assert_same_bytes(enu.state(s, t), conv.state_to_odometry_enu(s, t, prefix, pc, tc))


@settings(max_examples=40)
@given(states, stamps)
def test_simulator_enu_path_bytes(s, t):
    """The simulator's ENU odometry (unchecked exact frame map, then the encoder) is
    the message its typed path filled (dynamics_node._fill_odom_enu, same values)."""
    o = ned_frd_to_enu_flu_unchecked(s.p_ned_m.tolist(), s.q_ned_frd.tolist(),
                                     s.v_frd_mps.tolist(), s.omega_frd_radps.tolist())
    m = Odometry()
    m.header.frame_id, m.child_frame_id = 'map', 'base_link'
    conv.ns_to_time(t, m.header.stamp)
    p, q, lin, ang = m.pose.pose.position, m.pose.pose.orientation, m.twist.twist.linear, \
        m.twist.twist.angular
    p.x, p.y, p.z = o.p_enu_m
    q.w, q.x, q.y, q.z = o.q_enu_flu
    lin.x, lin.y, lin.z = o.v_flu_mps
    ang.x, ang.y, ang.z = o.omega_flu_radps
    assert_same_bytes(cdr.OdometryEnuEncoder()(t, o.p_enu_m, o.q_enu_flu, o.v_flu_mps,
                                               o.omega_flu_radps), m)


@settings(max_examples=40)
@given(speeds, stamps)
def test_motor_speeds_and_clock_bytes(w, t):
    assert_same_bytes(cdr.motor_speeds_bytes(t, w),
                      conv.motor_command_to_joint_state(MotorCommand(w), t))
    assert_same_bytes(cdr.clock_bytes(t), conv.clock_message(t))


@settings(max_examples=40)
@given(vec3, vec3, stamps, prefixes, st.one_of(st.none(), st.floats(0, 1)),
       st.one_of(st.none(), st.floats(0, 10)))
def test_imu_encoder_bytes(w, f, t, prefix, gv, av):
    assert_same_bytes(cdr.ImuEncoder(prefix, gv, av)(t, w, f),
                      conv.imu_message(t, w, f, prefix, gv, av))


def _setpoints(n, seed, t0_s=0.0, dt_s=0.002):
    traj = Figure8(center_ned_m=(0.3, -0.2, -1.5), a_m=1.0, b_m=0.5, omega_radps=1.3,
                   yaw=YawMode('follow_velocity'))
    return flat_to_setpoints([traj.sample(t0_s + seed * 0.01 + i * dt_s) for i in range(n)],
                             VEHICLE)


def _random_setpoint(r: np.random.Generator) -> Setpoint:
    v = lambda: r.normal(0, 10, 3)          # noqa: E731
    q = r.normal(size=4)
    return Setpoint(TrajectorySample(float(r.uniform(0, 5)), v(), v(), v(), v(), v(),
                                     *(float(x) for x in r.normal(size=3))),
                    q / np.linalg.norm(q), v(), v(), float(abs(r.normal(0, 1))), v(),
                    np.full(4, 7.0))


@settings(max_examples=40)
@given(st.integers(1, 260), stamps, prefixes, st.integers(0, 2 ** 32 - 1), st.booleans())
def test_trajectory_encoder_bytes(n, t, prefix, seed, flatness):
    """Random and planner-like horizons, every alignment of the first point (prefixes)."""
    r = np.random.default_rng(seed)
    sps = _setpoints(n, seed % 100) if flatness else [_random_setpoint(r) for _ in range(n)]
    offs = np.cumsum(r.integers(1, 10 ** 9, n)).tolist()
    assert_same_bytes(cdr.setpoints_to_trajectory_bytes(sps, t, offs, prefix),
                      conv.setpoints_to_trajectory(sps, t, offs, prefix))
    # default offsets (from flat.t_s) when they increase
    if all(b.flat.t_s > a.flat.t_s for a, b in zip(sps, sps[1:])):
        assert_same_bytes(cdr.setpoints_to_trajectory_bytes(sps, t, frame_prefix=prefix),
                          conv.setpoints_to_trajectory(sps, t, frame_prefix=prefix))


def _err(fn, *a, **kw):
    try:
        fn(*a, **kw)
    except (ValueError, TypeError) as e:
        return type(e), str(e)
    return None


def test_encoder_errors_match_the_typed_path():
    sps = _setpoints(5, 0)
    big = (2 ** 31) * 10 ** 9
    cases = [((sps, 0, [0, 1, 1, 2, 3]), {}), ((sps, 0, [0, 1, 2]), {}), (([], 0), {}),
             ((sps, big, [0, 1, 2, 3, 4]), {}), ((sps, -big - 10 ** 9, None), {}),
             ((sps, 0, [0, 1, big, big + 1, big + 2]), {}), ((sps, 0, [-1, 0, 1, 2, 3]), {})]
    for a, kw in cases:
        e = _err(conv.setpoints_to_trajectory, *a, **kw)
        assert e is not None and e == _err(cdr.setpoints_to_trajectory_bytes, *a, **kw)
    for t in (big, -big - 1):
        assert _err(conv.clock_message, t) == _err(cdr.clock_bytes, t) != None  # noqa: E711
        s = VehicleState.at_rest()
        assert _err(conv.state_to_odometry_ned, s, t) == _err(cdr.OdometryNedEncoder().state, s, t)
        c = MotorCommand(np.zeros(4))
        assert (_err(conv.motor_command_to_joint_state, c, t)
                == _err(cdr.motor_speeds_bytes, t, c.rotor_speeds_radps))
    assert (_err(conv.imu_message, 0, (math.nan, 0, 0), (0, 0, 0))
            == _err(cdr.ImuEncoder(), 0, (math.nan, 0, 0), (0, 0, 0)))


def test_encoders_match_the_wire_bytes_of_a_typed_publisher(ros_env):
    """Published typed and taken raw (what the recorder and the raw subscribers get):
    the encoder's bytes, same length, same data (padding aside)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from quad_ros.qos import STATE_QOS
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(ros_env['ROS_DOMAIN_ID']),
               signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node('cdr_wire', context=ctx, enable_rosout=False,
                                 start_parameter_services=False)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        s = VehicleState(np.array([1.0, -2.0, -3.5]), np.array([0.1, 0.2, -0.3]),
                         np.array([0.9, 0.1, -0.3, 0.3]) / np.linalg.norm([0.9, 0.1, -0.3, 0.3]),
                         np.array([0.01, -0.02, 0.5]), np.zeros(4))
        sps = _setpoints(251, 3)
        offs = [i * 2_000_000 for i in range(251)]
        cases = [
            ('odom_ned', Odometry, conv.state_to_odometry_ned(s, 123_456_789, 'uav1/'),
             cdr.OdometryNedEncoder('uav1/').state(s, 123_456_789)),
            ('odom', Odometry, conv.state_to_odometry_enu(s, 5), cdr.OdometryEnuEncoder().state(s, 5)),
            ('motor_speeds', JointState,
             conv.motor_command_to_joint_state(MotorCommand(np.array([1.0, 2, 3, 4])), 7),
             cdr.motor_speeds_bytes(7, [1.0, 2.0, 3.0, 4.0])),
            ('clock', Clock, conv.clock_message(99), cdr.clock_bytes(99)),
            ('imu', Imu, conv.imu_message(8, (0.1, 0.2, 0.3), (0.0, 0.1, -9.8), '', 1e-4, 0.01),
             cdr.ImuEncoder('', 1e-4, 0.01)(8, (0.1, 0.2, 0.3), (0.0, 0.1, -9.8))),
            ('setpoint', MultiDOFJointTrajectory, conv.setpoints_to_trajectory(sps, 11, offs),
             cdr.setpoints_to_trajectory_bytes(sps, 11, offs)),
        ]
        got = {}
        pubs = []
        for topic, typ, _, _ in cases:
            node.create_subscription(typ, topic, lambda m, topic=topic: got.setdefault(topic, m),
                                     STATE_QOS, raw=True)
            pubs.append(node.create_publisher(typ, topic, STATE_QOS))
        deadline = 200
        while any(p.get_subscription_count() == 0 for p in pubs) and deadline:
            ex.spin_once(0.05)
            deadline -= 1
        for p, (_, _, msg, _) in zip(pubs, cases):
            p.publish(msg)
        while len(got) < len(cases) and deadline:
            ex.spin_once(0.05)
            deadline -= 1
        for topic, typ, msg, raw in cases:
            wire = got[topic]
            want, pad = oracle_cdr(msg)
            assert raw == want, topic
            assert len(wire) == len(raw), topic
            assert all(pad[i] for i in range(len(raw)) if wire[i] != raw[i]), topic
        node.destroy_node()
    finally:
        ctx.try_shutdown()


# ---------------------------------------------------------------------------
# decoders: the typed path's values and rejections
# ---------------------------------------------------------------------------


def _outcome(fn):
    """('ok', value) or ('rejected', kind, message)."""
    try:
        return ('ok', fn())
    except MessageRejected as e:
        return ('rejected', e.kind, str(e))


def _same_state(a: VehicleState, b: VehicleState):
    for f in ('p_ned_m', 'v_frd_mps', 'q_ned_frd', 'omega_frd_radps', 'rotor_speeds_radps'):
        x, y = getattr(a, f), getattr(b, f)
        assert type(x) is type(y) and x.dtype == y.dtype
        np.testing.assert_array_equal(x, y, err_msg=f)


def _same_horizon(a: conv.SetpointHorizon, b: conv.SetpointHorizon):
    assert (a.stamp_ns, a.offsets_ns, a.times_ns) == (b.stamp_ns, b.offsets_ns, b.times_ns)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        for f in ('t_s', 'yaw_rad', 'yaw_rate_radps', 'yaw_acc_radps2'):
            assert type(getattr(x.flat, f)) is float
            assert getattr(x.flat, f) == getattr(y.flat, f) or (
                math.isnan(getattr(x.flat, f)) and math.isnan(getattr(y.flat, f)))
        for f in ('p_ned_m', 'v_ned_mps', 'a_ned_mps2', 'j_ned_mps3', 's_ned_mps4'):
            np.testing.assert_array_equal(getattr(x.flat, f), getattr(y.flat, f))
        for f in ('q_ned_frd_des', 'omega_frd_des_radps', 'alpha_frd_des_radps2',
                  'torque_frd_nm', 'rotor_speeds_radps'):
            np.testing.assert_array_equal(getattr(x, f), getattr(y, f))
        assert x.thrust_n == y.thrust_n and type(x.thrust_n) is float


def _compare(typed_fn, raw_fn, same=None):
    a, b = _outcome(typed_fn), _outcome(raw_fn)
    assert a[0] == b[0], (a, b)
    if a[0] == 'rejected':
        assert a == b
        event(f'rejected {a[1]}')
    else:
        event('accepted')
        if same is not None:
            same(a[1], b[1])
        else:
            assert a[1] == b[1]
    return a


_BAD = st.sampled_from([math.nan, math.inf, -math.inf])
# Every defect is a test case of its own (parametrize), so each is exercised.
_ODOM_MUT = [None, 'nan', 'quat', 'quat_near', 'quat_zero', 'frame', 'child', 'prefix',
             'overflow']
_FRAME_JUNK = st.sampled_from(['map', 'world', '', 'map_ned_x', 'base_link_frd', 'xmap_ned',
                               'uav1/map_ned', 'a/b/map_ned', 'map_né', 'map_ned\x00junk'])


def _odom_msg(s, t, mut, junk, which, bad, prefix, enu=False):
    m = (conv.state_to_odometry_enu if enu else conv.state_to_odometry_ned)(s, t, prefix)
    fields = [(m.pose.pose.position, 'xyz'), (m.twist.twist.linear, 'xyz'),
              (m.pose.pose.orientation, 'xyzw'), (m.twist.twist.angular, 'xyz')]
    if mut == 'nan':
        obj, comps = fields[which % 4]
        setattr(obj, comps[which % len(comps)], bad)
    elif mut in ('quat', 'quat_near', 'quat_zero'):
        q = m.pose.pose.orientation
        f = {'quat': 1.01, 'quat_near': 1.0 + 5e-4, 'quat_zero': 0.0}[mut]
        q.x, q.y, q.z, q.w = q.x * f, q.y * f, q.z * f, q.w * f
    elif mut == 'frame':
        m.header.frame_id = junk
    elif mut == 'child':
        m.child_frame_id = junk
    elif mut == 'prefix':
        m.header.frame_id = 'uav1/' + m.header.frame_id
        m.child_frame_id = 'uav1/' + m.child_frame_id
    elif mut == 'overflow':              # finite values whose sum overflows
        m.pose.pose.position.x = m.twist.twist.linear.x = 1.7e308
    return m


@pytest.mark.parametrize('mut', _ODOM_MUT)
@settings(max_examples=25)
@given(s=states, t=stamps, junk=_FRAME_JUNK, which=st.integers(0, 11), bad=_BAD,
       prefix=prefixes, strict=st.booleans())
def test_odometry_decoders_match_the_typed_path(mut, s, t, junk, which, bad, prefix, strict):
    _odometry_case(s, t, mut, junk, which, bad, prefix, strict)


def _odometry_case(s, t, mut, junk, which, bad, prefix, strict):
    fp = prefix if strict else None
    for enu in (False, True):
        b = serialize_message(_odom_msg(s, t, mut, junk, which, bad, prefix, enu))
        m = deserialize_message(b, Odometry)
        if enu:
            _compare(lambda: (conv.odometry_stamp_ns(m), conv.odometry_enu_to_state(m, None, fp)),
                     lambda: cdr.decode_odometry_enu(b, None, fp),
                     lambda x, y: (x[0] == y[0] or pytest.fail('stamp'), _same_state(x[1], y[1])))
            continue
        out = _compare(
            lambda: (conv.odometry_stamp_ns(m), conv.odometry_ned_to_state(m, s.rotor_speeds_radps, fp)),
            lambda: cdr.decode_odometry_ned(b, s.rotor_speeds_radps, fp),
            lambda x, y: (x[0] == y[0] or pytest.fail('stamp'), _same_state(x[1], y[1])))
        # validate-only and the values form: the same decision
        v = _outcome(lambda: cdr.decode_odometry_ned(b, frame_prefix=fp, state=False))
        assert v[0] == out[0] and (v[0] == 'ok' or v == out)
        if v[0] == 'ok':
            t2, pose, twist, n = cdr.decode_odometry_ned_values(b, fp)
            st_ = out[1][1]
            assert t2 == out[1][0] and pose[0:3] == tuple(st_.p_ned_m)
            assert (pose[6] / n, pose[3] / n, pose[4] / n, pose[5] / n) == tuple(st_.q_ned_frd)


_JS_MUT = [None, 'nan', 'negative', 'size', 'names', 'dup', 'bad_name', 'empty', 'position',
           'effort', 'frame', 'overflow']


@pytest.mark.parametrize('mut', _JS_MUT)
@settings(max_examples=15)
@given(t=stamps, names=st.permutations(list(conv.ROTOR_NAMES)), w=speeds, i=st.integers(0, 3),
       bad=_BAD, k=st.integers(0, 8))
def test_motor_speeds_decoder_matches_the_typed_path(mut, t, names, w, i, bad, k):
    m = JointState()
    conv.ns_to_time(t, m.header.stamp)
    m.name = list(names)
    vel = [float(x) for x in w]
    if mut == 'nan':
        vel[i] = bad
    elif mut == 'negative':
        vel[i] = -1e-9
    elif mut == 'size':
        vel = vel[:k] if k < 4 else vel + [1.0] * (k - 3)
    elif mut == 'names':
        m.name = m.name[:3] + ['rotor_9']
    elif mut == 'dup':
        m.name = ['rotor_0'] * 4
    elif mut == 'bad_name':
        m.name = m.name[:3] + ['rotor_0X']
    elif mut == 'empty':
        m.name = []
    elif mut == 'position':
        m.position = [1.0] * k
    elif mut == 'effort':
        m.effort = [2.0] * k
    elif mut == 'frame':
        m.header.frame_id = 'x' * k
    elif mut == 'overflow':
        vel = [1e308] * 4
    m.velocity = vel
    b = serialize_message(m)
    m = deserialize_message(b, JointState)
    for _ in range(2):                  # the second time from the names cache
        _compare(lambda: (conv.odometry_stamp_ns(m), conv.motor_speeds_from_joint_state(m)),
                 lambda: cdr.decode_motor_speeds(b))


@settings(max_examples=60)
@given(vec3, vec3, stamps, _FRAME_JUNK, st.booleans(), st.integers(0, 5), _BAD, prefixes,
       st.booleans())
def test_imu_and_clock_decoders_match_the_typed_path(w, f, t, junk, bad_frame, which, bad,
                                                     prefix, strict):
    fp = prefix if strict else None
    m = conv.imu_message(t, w, f, prefix)
    if bad_frame:
        m.header.frame_id = junk
    if which < 3:
        setattr(m.angular_velocity, 'xyz'[which], bad)
    elif which < 5:
        setattr(m.linear_acceleration, 'xyz'[which - 3], bad)
    b = serialize_message(m)
    m = deserialize_message(b, Imu)

    def same(x, y):
        assert x.stamp_ns == y.stamp_ns
        np.testing.assert_array_equal(x.omega_frd_radps, y.omega_frd_radps)
        np.testing.assert_array_equal(x.specific_force_frd_mps2, y.specific_force_frd_mps2)
    _compare(lambda: conv.imu_to_frd(m, fp), lambda: cdr.decode_imu(b, fp), same)
    assert cdr.decode_clock(serialize_message(conv.clock_message(t))) == t


_SP_MUT = [None, 'frame', 'prefix', 'names', 'empty', 'size', 'size_more', 'time', 'time_neg',
           'nan', 'quat', 'quat_near', 'quat_zero', 'thrust', 'nan_id', 'two']
_SP_FIELDS = [('transforms', 0, 'translation'), ('transforms', 0, 'rotation'),
              ('transforms', 1, 'translation'), ('velocities', 0, 'linear'),
              ('velocities', 0, 'angular'), ('velocities', 1, 'linear'),
              ('velocities', 1, 'angular'), ('accelerations', 0, 'linear'),
              ('accelerations', 0, 'angular'), ('accelerations', 1, 'linear'),
              ('accelerations', 1, 'angular')]


def _mutate_point(pt, mut, rng, bad):
    if mut == 'nan':
        a, k, f = _SP_FIELDS[rng.integers(len(_SP_FIELDS))]
        setattr(getattr(getattr(pt, a)[k], f), 'xyzw'[rng.integers(3)], bad)
    elif mut == 'nan_id':                       # not carried: not checked
        pt.transforms[1].rotation.x = bad
    elif mut in ('quat', 'quat_near', 'quat_zero'):
        q = pt.transforms[0].rotation
        f = {'quat': 0.9, 'quat_near': 1.0 - 5e-4, 'quat_zero': 0.0}[mut]
        q.x, q.y, q.z, q.w = q.x * f, q.y * f, q.z * f, q.w * f
    elif mut == 'thrust':
        pt.accelerations[1].linear.x = -float(rng.choice([1e-300, 1.0]))
    elif mut == 'size':
        which = ['transforms', 'velocities', 'accelerations'][rng.integers(3)]
        setattr(pt, which, list(getattr(pt, which))[:int(rng.integers(2))])
    elif mut == 'size_more':
        which = ['transforms', 'velocities', 'accelerations'][rng.integers(3)]
        setattr(pt, which, list(getattr(pt, which)) * 2)


@pytest.mark.parametrize('mut', _SP_MUT)
@settings(max_examples=15)
@given(n=st.integers(1, 40), t=stamps, seed=st.integers(0, 2 ** 32 - 1), prefix=prefixes,
       strict=st.booleans(), bad=_BAD, veh=st.booleans())
def test_trajectory_decoder_matches_the_typed_path(mut, n, t, seed, prefix, strict, bad, veh):
    """Valid horizons and ones with one or two defects (the first rejection in the
    typed order must win: 'two' puts defects of two kinds at two points)."""
    rng = np.random.default_rng(seed)
    fp = prefix if strict else None
    sps = _setpoints(n, seed % 50) if seed % 2 else [_random_setpoint(rng) for _ in range(n)]
    offs = np.cumsum(rng.integers(1, 10 ** 7, n)).tolist()
    m = conv.setpoints_to_trajectory(sps, t, offs, prefix)
    i = int(rng.integers(n))
    if mut == 'frame':
        m.header.frame_id = 'map'
    elif mut == 'prefix':
        m.header.frame_id = 'other/' + m.header.frame_id
    elif mut == 'names':
        m.joint_names = ['flat_derivatives', 'base_link_frd']
    elif mut == 'empty':
        m.points = []
    elif mut in ('time', 'time_neg'):
        j = max(1, i) if n > 1 else 0
        if mut == 'time' and n > 1:
            m.points[j].time_from_start = Duration(sec=m.points[j - 1].time_from_start.sec,
                                                   nanosec=m.points[j - 1].time_from_start.nanosec)
        else:
            m.points[0].time_from_start = Duration(sec=-1, nanosec=5)
    elif mut == 'two':
        kinds = ['nan', 'quat', 'thrust', 'size']
        for k in sorted(set(rng.integers(n, size=2).tolist())):
            _mutate_point(m.points[k], kinds[rng.integers(len(kinds))], rng, bad)
    elif mut is not None:
        _mutate_point(m.points[i], mut, rng, bad)
    b = serialize_message(m)
    m = deserialize_message(b, MultiDOFJointTrajectory)
    v = VEHICLE if veh else None
    out = _compare(lambda: conv.trajectory_to_setpoints(m, v, fp),
                   lambda: cdr.decode_trajectory(b, v, fp), _same_horizon)
    rows = _outcome(lambda: cdr.decode_trajectory_rows(b, fp))
    assert rows[0] == out[0] and (rows[0] == 'ok' or rows == out)


def test_trajectory_round_trip_values():
    sps = _setpoints(250, 7)
    offs = [i * 2_000_000 for i in range(250)]
    h = cdr.decode_trajectory(cdr.setpoints_to_trajectory_bytes(sps, 10 ** 9, offs), VEHICLE)
    assert h.times_ns == tuple(10 ** 9 + o for o in offs)
    for a, b in zip(sps, h):
        np.testing.assert_array_equal(a.flat.p_ned_m, b.flat.p_ned_m)
        np.testing.assert_allclose(a.q_ned_frd_des, b.q_ned_frd_des, rtol=0, atol=1e-15)
        np.testing.assert_allclose(a.rotor_speeds_radps, b.rotor_speeds_radps, rtol=1e-12)


# ---------------------------------------------------------------------------
# truncated and garbage payloads
# ---------------------------------------------------------------------------

def _valid_payloads():
    s = VehicleState.at_rest((1.0, 2.0, -3.0), 0.3)
    return {
        'odom_ned': (cdr.OdometryNedEncoder().state(s, 5), cdr.decode_odometry_ned),
        'odom_enu': (cdr.OdometryEnuEncoder().state(s, 5), cdr.decode_odometry_enu),
        'motor': (cdr.motor_speeds_bytes(5, [1.0, 2.0, 3.0, 4.0]), cdr.decode_motor_speeds),
        'imu': (cdr.ImuEncoder()(5, (0, 0, 0), (0, 0, -9.8)), cdr.decode_imu),
        'clock': (cdr.clock_bytes(5), cdr.decode_clock),
        'setpoint': (cdr.setpoints_to_trajectory_bytes(_setpoints(3, 1), 5, [0, 1, 2]),
                     cdr.decode_trajectory),
        'setpoint_uav': (cdr.setpoints_to_trajectory_bytes(_setpoints(3, 1), 5, [0, 1, 2], 'u'),
                         cdr.decode_trajectory),
        # more than SCALAR_POINTS_MAX points: the fixed layout read at once, both alignments
        'setpoint_12': (cdr.setpoints_to_trajectory_bytes(_setpoints(12, 1), 5, list(range(12))),
                        cdr.decode_trajectory),
        'setpoint_12u': (cdr.setpoints_to_trajectory_bytes(_setpoints(12, 1), 5, list(range(12)),
                                                           'u'), cdr.decode_trajectory),
    }


def test_every_truncation_is_rejected_as_size():
    for name, (b, dec) in _valid_payloads().items():
        dec(b)                                        # the whole message decodes
        for k in range(len(b)):
            with pytest.raises(MessageRejected) as e:
                dec(b[:k])
            assert e.value.kind == 'size', (name, k, e.value)


def test_typed_messages_with_arrays_of_other_sizes_are_truncated_correctly():
    """A point with 1 or 3 transforms: the fixed layout does not apply, the point by
    point reader finds the rejection, and its truncations are 'size'."""
    m = conv.setpoints_to_trajectory(_setpoints(3, 2), 0, [0, 1, 2])
    m.points[1].transforms = list(m.points[1].transforms) * 2
    b = serialize_message(m)
    with pytest.raises(MessageRejected) as e:
        cdr.decode_trajectory(b)
    assert e.value.kind == 'size' and str(e.value) == _outcome(
        lambda: conv.trajectory_to_setpoints(m))[2]
    want = len(oracle_cdr(m)[0])
    for k in range(want):
        with pytest.raises(MessageRejected) as e:
            cdr.decode_trajectory(b[:k])
        assert e.value.kind == 'size'


@settings(max_examples=300)
@given(st.sampled_from(sorted(_valid_payloads())), st.binary(max_size=64),
       st.integers(0, 10 ** 6), st.integers(0, 255), st.sampled_from(['flip', 'splice', 'junk']))
def test_garbage_never_escapes_as_another_exception(name, junk, pos, byte, how):
    b, dec = _valid_payloads()[name]
    if how == 'flip':
        i = pos % len(b)
        b = b[:i] + bytes([byte]) + b[i + 1:]
    elif how == 'splice':
        i = pos % (len(b) + 1)
        b = b[:i] + junk + b[i:]
    else:
        b = junk
    try:
        dec(b)
    except MessageRejected as e:
        assert e.kind in conv.REJECT_KINDS
        event(f'rejected {e.kind}')
    else:
        event('accepted')


def test_other_encapsulations_are_size_rejections():
    b = cdr.clock_bytes(5)
    for head in (b'\x00\x02\x00\x00', b'\x00\x07\x00\x00', b'\x01\x01\x00\x00', b''):
        with pytest.raises(MessageRejected) as e:
            cdr.decode_clock(head + b[4:])
        assert e.value.kind == 'size'


def test_big_endian_payloads_decode_like_little_endian():
    """CDR big endian (another platform's writer) gives the same values."""
    s = VehicleState.at_rest((1.0, 2.0, -3.0), 0.3)
    le = cdr.OdometryNedEncoder('uav1/').state(s, 5_000_000_123)

    def to_be(b, fmts):
        out = bytearray(b'\x00\x00\x00\x00') + b[4:]
        for off, f in fmts:
            out[off:off + struct.calcsize(f)] = struct.pack('>' + f, *struct.unpack_from('<' + f, b, off))
        return bytes(out)
    # stamp, frame lengths, pose, covariance, twist, covariance
    n1 = struct.unpack_from('<I', le, 12)[0]
    o2 = 16 + n1 + (-(16 + n1) % 4)
    n2 = struct.unpack_from('<I', le, o2)[0]
    o = o2 + 4 + n2
    o += (4 - o) % 8
    be = to_be(le, [(4, 'iI'), (12, 'I'), (o2, 'I'), (o, '43d'), (o + 344, '42d')])
    t1, s1 = cdr.decode_odometry_ned(le)
    t2, s2 = cdr.decode_odometry_ned(be)
    assert t1 == t2 == 5_000_000_123
    _same_state(s1, s2)


def test_decoded_horizon_is_a_lazy_read_only_sequence():
    sps = _setpoints(5, 4)
    h = cdr.decode_trajectory(cdr.setpoints_to_trajectory_bytes(sps, 0, [0, 1, 2, 3, 4]),
                              VEHICLE)
    s = h.setpoints
    assert len(s) == len(h) == 5 and isinstance(s, conv.HorizonSetpoints)
    assert s[-1] is s[4] is h[4]                     # made once
    assert s[1:3] == (s[1], s[2]) and list(s) == [s[i] for i in range(5)]
    with pytest.raises(IndexError):
        s[5]
    with pytest.raises(TypeError):
        s[0] = sps[0]

"""Raw CDR fast path for the hot messages: encoders to and decoders from the serialized
bytes that rclpy publishes (``Publisher.publish(bytes)``, publish_raw) and delivers
(``create_subscription(..., raw=True)``), without message objects.

The byte layout is XCDR1 plain CDR as rmw_fastrtps writes it: a 4-byte encapsulation
header (``00 01 00 00``: CDR little endian; ``00 00``: big endian, decoded too), then
the fields in declaration order, each primitive aligned to its size (at most 8)
relative to the end of that header; a string is a uint32 length (with the NUL) and the
bytes with their NUL; a sequence is a uint32 count and the elements (an empty sequence
adds no alignment). Encoders write padding as zeros and exactly the bytes the typed
publisher puts on the wire (rclpy.serialization.serialize_message returns the same
bytes, plus up to a few bytes of its size estimate at the end, and leaves padding
uninitialised).

What the fields mean is quad_ros.conversions' (the encoding in its docstring): this
module only moves floats between bytes and the functions there that work on plain
floats (conversions.check_*, *_values_to_*, setpoint rows), so results and rejections
(MessageRejected kinds and messages) are the typed path's. A payload that is not a
well-formed message of the type (truncated, garbage, counts running past the end,
another encapsulation) is rejected as ``'size'``; no other exception leaves a decoder
given bytes.

Messages (frame ids fixed per encoder: baked into a template once, as are constant
covariances):

* nav_msgs/Odometry: :class:`OdometryNedEncoder`, :class:`OdometryEnuEncoder`,
  :func:`decode_odometry_ned`, :func:`decode_odometry_enu`, :func:`decode_odometry_ned_values`.
* sensor_msgs/JointState motor speeds: :func:`motor_speeds_bytes`,
  :func:`decode_motor_speeds`.
* rosgraph_msgs/Clock: :func:`clock_bytes`, :func:`decode_clock`.
* sensor_msgs/Imu: :class:`ImuEncoder`, :func:`decode_imu`.
* trajectory_msgs/MultiDOFJointTrajectory setpoint horizons:
  :func:`setpoints_to_trajectory_bytes`, :func:`decode_trajectory`,
  :func:`decode_trajectory_rows` (all points at once with numpy).
"""
from __future__ import annotations

import struct
from struct import Struct
from typing import Sequence

import numpy as np

from quad_core import frames
from quad_core.frames import (FRAME_BASE_LINK, FRAME_BASE_LINK_FRD, FRAME_MAP, FRAME_MAP_NED,
                              quat_to_xyzw)
from quad_core.types import Setpoint, VehicleState
from quad_core.vehicle import VehicleParams
from quad_ros import conversions as conv
from quad_ros.conversions import ROTOR_NAMES, SETPOINT_JOINTS, MessageRejected

__all__ = [
    'OdometryNedEncoder', 'OdometryEnuEncoder', 'decode_odometry_ned', 'decode_odometry_enu',
    'decode_odometry_ned_values', 'motor_speeds_bytes', 'decode_motor_speeds', 'clock_bytes',
    'decode_clock', 'ImuEncoder', 'decode_imu', 'setpoints_to_trajectory_bytes',
    'decode_trajectory', 'decode_trajectory_rows',
]

_NS = 1_000_000_000
_ENCAP_LE = b'\x00\x01\x00\x00'
_ODOM_BODY = 56 + 288 + 48 + 288        # pose, its covariance, twist, its covariance
_IMU_BODY = 32 + 72 + 24 + 72 + 24 + 72
_MIN_POINT = 4 + 4 + 4 + 8              # a horizon point with empty arrays


class _Endian:
    """Precompiled structs of one byte order."""

    def __init__(self, e: str):
        self.e = e
        self.u32 = Struct(e + 'I')
        self.head = Struct(e + 'iII')       # header.stamp sec, nanosec; frame_id length
        self.stamp = Struct(e + 'iI')
        self.d3 = Struct(e + '3d')
        self.d4 = Struct(e + '4d')
        self.d6 = Struct(e + '6d')
        self.d7 = Struct(e + '7d')
        self.point_arrays = {7: Struct(e + '14d'), 6: Struct(e + '12d')}   # 2 per joint
        self.points = (_point_dtype(e, False), _point_dtype(e, True))


def _point_dtype(e: str, first_misaligned: bool) -> np.dtype:
    """A MultiDOFJointTrajectoryPoint with 2 transforms, velocities, accelerations as a
    numpy record. The point starts 4-aligned; its doubles are 8-aligned relative to the
    payload, so the layout depends on where it starts: at 8k (itemsize 336, every point
    after the first) or at 8k + 4 (336 - 4: no padding after the first count)."""
    offs = [0, 4, 116, 124, 220, 228, 324, 328] if first_misaligned else \
        [0, 8, 120, 128, 224, 232, 328, 332]
    return np.dtype({'names': ['n_tf', 'tf', 'n_vel', 'vel', 'n_acc', 'acc', 'sec', 'nsec'],
                     'formats': [e + 'u4', (e + 'f8', (2, 7)), e + 'u4', (e + 'f8', (2, 6)),
                                 e + 'u4', (e + 'f8', (2, 6)), e + 'i4', e + 'u4'],
                     'offsets': offs, 'itemsize': 332 if first_misaligned else 336})


_BE, _LE = _Endian('>'), _Endian('<')


class _Short(Exception):
    """The payload ends before the message does (-> MessageRejected 'size')."""


def _endian(data) -> _Endian:
    if len(data) < 4 or data[0] != 0 or data[1] > 1:
        raise MessageRejected('size', f'not a plain CDR payload (encapsulation '
                                      f'{bytes(data[:4]).hex() or "missing"})')
    return _LE if data[1] else _BE


def _malformed(what: str, data) -> MessageRejected:
    return MessageRejected('size', f'{what}: truncated or malformed CDR payload '
                                   f'({len(data)} bytes)')


def _content(data, o: int, n: int) -> bytes:
    """The text of a CDR string of length n at o: up to its first NUL, as the typed path
    reads it (Fast CDR drops a final NUL, rclpy ends the text at the first one)."""
    if n > len(data) - o:
        raise _Short
    b = bytes(data[o:o + n])
    i = b.find(0)
    return b if i < 0 else b[:i]


def _string(data, o: int, u32: Struct) -> tuple[bytes, int]:
    """(text, offset after) of the CDR string whose length is at o (4-aligned here)."""
    o += -o & 3
    (n,) = u32.unpack_from(data, o)
    o += 4
    return _content(data, o, n), o + n


def _strings(data, o: int, u32: Struct) -> tuple[list, int]:
    o += -o & 3
    (n,) = u32.unpack_from(data, o)
    o += 4
    if n > (len(data) - o) // 4:
        raise _Short
    out = []
    for _ in range(n):
        s, o = _string(data, o, u32)
        out.append(s)
    return out, o


def _text(b: bytes) -> str:
    return b.decode('utf-8', 'replace')


# Frame checks on bytes for the common case; anything else goes through
# conversions.check_frame on the decoded text (the same rule and message).
_FRAME_BYTES: dict = {}


def _frame_matches(got: bytes, name: str, frame_prefix) -> bool:
    key = (name, frame_prefix)
    want = _FRAME_BYTES.get(key)
    if want is None:
        want = _FRAME_BYTES[key] = (
            (name.encode(), b'/' + name.encode()) if frame_prefix is None
            else (conv.frame_id(name, frame_prefix).encode(), None))
    return got == want[0] or (want[1] is not None and got.endswith(want[1]))


def _check_frame(got: bytes, name: str, frame_prefix, what: str) -> None:
    if not _frame_matches(got, name, frame_prefix):
        conv.check_frame(_text(got), name, frame_prefix, what)


class _Writer:
    """Constant CDR pieces (little endian) built once, at a known offset in the payload
    (alignment is relative to the end of the 4-byte encapsulation header)."""

    def __init__(self, at: int):
        self.at = at
        self.b = bytearray()

    def align(self, n: int):
        self.b += bytes((4 - self.at - len(self.b)) % n)

    def u32(self, v: int):
        self.align(4)
        self.b += struct.pack('<I', v)

    def string(self, s: str):
        e = s.encode()
        self.u32(len(e) + 1)
        self.b += e + b'\x00'

    def bytes(self) -> bytes:
        return bytes(self.b)


def _doubles(values) -> bytes:
    return struct.pack(f'<{len(values)}d', *(float(x) for x in values))


# ---------------------------------------------------------------------------
# rosgraph_msgs/Clock
# ---------------------------------------------------------------------------

_CLOCK = Struct('<4siI')


def clock_bytes(stamp_ns: int) -> bytes:
    """conversions.clock_message(stamp_ns) as CDR bytes."""
    sec, nsec = conv.time_parts(stamp_ns)
    return _CLOCK.pack(_ENCAP_LE, sec, nsec)


def decode_clock(data) -> int:
    """rosgraph_msgs/Clock bytes -> clock [ns]."""
    st = _endian(data)
    try:
        sec, nsec = st.stamp.unpack_from(data, 4)
    except struct.error:
        raise _malformed('Clock', data) from None
    return sec * _NS + nsec


# ---------------------------------------------------------------------------
# nav_msgs/Odometry
# ---------------------------------------------------------------------------


class OdometryEncoder:
    """nav_msgs/Odometry with fixed frame ids and covariances as CDR bytes:
    ``encoder(stamp_ns, p, q_wxyz, v, omega)`` (position in the parent frame, attitude
    q_parent_child [w, x, y, z], twist in the child frame) gives the bytes of the message
    conversions fills with the same values (covariances: (36,) or (6, 6), default 0)."""

    def __init__(self, parent_frame_id: str, child_frame_id: str, pose_covariance=None,
                 twist_covariance=None):
        self.parent_frame_id, self.child_frame_id = parent_frame_id, child_frame_id
        w = _Writer(12)
        w.string(parent_frame_id)
        w.string(child_frame_id)
        w.align(8)
        self._frames = w.bytes()
        self._pose_cov = _doubles(np.zeros(36) if pose_covariance is None else pose_covariance)
        self._twist_cov = _doubles(np.zeros(36) if twist_covariance is None else twist_covariance)
        self._pack = Struct(f'<4siI{len(self._frames)}s7d288s6d288s').pack

    def __call__(self, stamp_ns: int, p, q_wxyz, v, omega) -> bytes:
        sec, nsec = conv.time_parts(stamp_ns)
        qx, qy, qz, qw = quat_to_xyzw(q_wxyz)
        return self._pack(_ENCAP_LE, sec, nsec, self._frames, p[0], p[1], p[2], qx, qy, qz, qw,
                          self._pose_cov, v[0], v[1], v[2], omega[0], omega[1], omega[2],
                          self._twist_cov)


class OdometryNedEncoder(OdometryEncoder):
    """conversions.state_to_odometry_ned as CDR bytes: ``encoder(stamp_ns, p_ned_m,
    q_ned_frd, v_frd_mps, omega_frd_radps)`` or ``encoder.state(state, stamp_ns)``."""

    def __init__(self, frame_prefix: str = '', pose_covariance=None, twist_covariance=None):
        super().__init__(conv.frame_id(FRAME_MAP_NED, frame_prefix),
                         conv.frame_id(FRAME_BASE_LINK_FRD, frame_prefix),
                         conv._covariance(pose_covariance, 6, 'pose_covariance'),
                         conv._covariance(twist_covariance, 6, 'twist_covariance'))

    def state(self, state: VehicleState, stamp_ns: int) -> bytes:
        return self(stamp_ns, state.p_ned_m, state.q_ned_frd, state.v_frd_mps,
                    state.omega_frd_radps)


class OdometryEnuEncoder(OdometryEncoder):
    """conversions.state_to_odometry_enu as CDR bytes (map -> base_link): ``encoder(
    stamp_ns, p_enu_m, q_enu_flu, v_flu_mps, omega_flu_radps)`` for values converted
    already, or ``encoder.state(state, stamp_ns)`` (through frames.ned_frd_to_enu_flu).
    Covariances are given in NED/FRD, as for state_to_odometry_enu."""

    def __init__(self, frame_prefix: str = '', pose_covariance_ned=None,
                 twist_covariance_frd=None):
        pc = conv._covariance(pose_covariance_ned, 6, 'pose_covariance_ned')
        tc = conv._covariance(twist_covariance_frd, 6, 'twist_covariance_frd')
        super().__init__(conv.frame_id(FRAME_MAP, frame_prefix),
                         conv.frame_id(FRAME_BASE_LINK, frame_prefix),
                         None if pc is None else frames.pose_covariance_ned_to_enu(pc),
                         None if tc is None else frames.twist_covariance_frd_to_flu(tc))

    def state(self, state: VehicleState, stamp_ns: int) -> bytes:
        o = frames.ned_frd_to_enu_flu(state.p_ned_m, state.q_ned_frd, state.v_frd_mps,
                                      state.omega_frd_radps)
        return self(stamp_ns, o.p_enu_m, o.q_enu_flu, o.v_flu_mps, o.omega_flu_radps)


def _odometry(data, parent: str, child: str, frame_prefix) -> tuple[int, tuple, tuple]:
    """(stamp [ns], pose 7, twist 6) of Odometry bytes, frame ids checked."""
    st = _endian(data)
    try:
        sec, nsec, n1 = st.head.unpack_from(data, 4)
        f_parent = _content(data, 16, n1)
        f_child, o = _string(data, 16 + n1, st.u32)
        o += (4 - o) & 7
        if len(data) < o + _ODOM_BODY:
            raise _Short
        pose = st.d7.unpack_from(data, o)
        twist = st.d6.unpack_from(data, o + 344)
    except (struct.error, _Short):
        raise _malformed('Odometry', data) from None
    _check_frame(f_parent, parent, frame_prefix, 'header.frame_id')
    _check_frame(f_child, child, frame_prefix, 'child_frame_id')
    return sec * _NS + nsec, pose, twist


def decode_odometry_ned(data, rotor_speeds_radps=None, frame_prefix: str | None = None,
                        state: bool = True) -> tuple[int, VehicleState | None]:
    """Odometry map_ned -> base_link_frd bytes -> (stamp [ns], VehicleState), as
    conversions.odometry_stamp_ns and odometry_ned_to_state give. ``state=False``:
    validate only and return (stamp, None). Raises MessageRejected."""
    t, pose, twist = _odometry(data, FRAME_MAP_NED, FRAME_BASE_LINK_FRD, frame_prefix)
    if not state:
        conv.check_odometry_values(pose, twist)
        return t, None
    return t, conv.odometry_ned_values_to_state(pose, twist, rotor_speeds_radps)


def decode_odometry_ned_values(data, frame_prefix: str | None = None
                               ) -> tuple[int, tuple, tuple, float]:
    """Odometry map_ned -> base_link_frd bytes -> (stamp [ns], pose (position xyz,
    orientation xyzw), twist (linear, angular), |q|), validated (divide the quaternion by
    |q| for the normalised attitude, as the decoders do). Raises MessageRejected."""
    t, pose, twist = _odometry(data, FRAME_MAP_NED, FRAME_BASE_LINK_FRD, frame_prefix)
    return t, pose, twist, conv.check_odometry_values(pose, twist)


def decode_odometry_enu(data, rotor_speeds_radps=None, frame_prefix: str | None = None
                        ) -> tuple[int, VehicleState]:
    """Odometry map -> base_link (ENU/FLU) bytes -> (stamp [ns], VehicleState NED/FRD),
    as conversions.odometry_enu_to_state. Raises MessageRejected."""
    t, pose, twist = _odometry(data, FRAME_MAP, FRAME_BASE_LINK, frame_prefix)
    return t, conv.odometry_enu_values_to_state(pose, twist, rotor_speeds_radps)


# ---------------------------------------------------------------------------
# sensor_msgs/JointState motor speeds
# ---------------------------------------------------------------------------

def _motor_template() -> tuple[Struct, int]:
    w = _Writer(12)
    w.string('')                       # header.frame_id: empty
    w.u32(len(ROTOR_NAMES))
    for n in ROTOR_NAMES:
        w.string(n)
    w.u32(0)                           # position: empty
    w.u32(4)                           # velocity: 4, then its doubles (8-aligned)
    w.align(8)
    head = w.bytes()
    return Struct(f'<4siI{len(head)}s4d4x'), head       # 4x: effort, empty


_MOTOR, _MOTOR_HEAD = _motor_template()
_MOTOR_PACK = _MOTOR.pack
_NAMES_ORDER: dict = {}            # raw name block (count + 4 names of 8 bytes) -> order


def motor_speeds_bytes(stamp_ns: int, rotor_speeds_radps) -> bytes:
    """conversions.motor_command_to_joint_state as CDR bytes: rotor_0..rotor_3,
    velocity [rad/s], stamp = the odometry stamp the command answers."""
    sec, nsec = conv.time_parts(stamp_ns)
    w = rotor_speeds_radps
    return _MOTOR_PACK(_ENCAP_LE, sec, nsec, _MOTOR_HEAD, w[0], w[1], w[2], w[3])


def _double_seq(data, o: int, st: _Endian, keep: bool):
    o += -o & 3
    (n,) = st.u32.unpack_from(data, o)
    o += 4
    if n:
        o += (4 - o) & 7
        if n > (len(data) - o) // 8:
            raise _Short
        if keep:
            v = st.d4.unpack_from(data, o) if n == 4 else struct.unpack_from(
                f'{st.e}{n}d', data, o)
            return v, o + 8 * n
        return None, o + 8 * n
    return (), o


def decode_motor_speeds(data) -> tuple[int, list[float]]:
    """JointState bytes -> (stamp [ns], rotor speeds [rad/s], rotor order), as
    conversions.odometry_stamp_ns and motor_speeds_from_joint_state give. Raises
    MessageRejected."""
    st = _endian(data)
    try:
        sec, nsec, n1 = st.head.unpack_from(data, 4)
        if n1 > len(data) - 16:
            raise _Short
        o = 16 + n1                      # header.frame_id: not checked (as the typed path)
        o += -o & 3
        block = bytes(data[o:o + 52])
        order = _NAMES_ORDER.get(block)
        if order is not None:
            o += 52
            names = None
        else:
            names, end = _strings(data, o, st.u32)
            if end - o != 52:
                block = None             # not 4 names of 8 bytes: not cached
            o = end
        _, o = _double_seq(data, o, st, False)         # position
        vel, o = _double_seq(data, o, st, True)
        _, o = _double_seq(data, o, st, False)         # effort
    except (struct.error, _Short):
        raise _malformed('JointState', data) from None
    if order is None:
        order = conv.rotor_order(tuple(_text(n) for n in names))
        if block is not None:
            _NAMES_ORDER[block] = order
    return sec * _NS + nsec, conv.motor_speeds_from_values(order, vel)


# ---------------------------------------------------------------------------
# sensor_msgs/Imu
# ---------------------------------------------------------------------------


class ImuEncoder:
    """conversions.imu_message as CDR bytes: ``encoder(stamp_ns, omega_frd_radps,
    specific_force_frd_mps2)``, base_link (FLU), no orientation estimate; the
    variances (None = covariance 0) are fixed per encoder."""

    def __init__(self, frame_prefix: str = '', gyro_variance_radps2: float | None = None,
                 accel_variance_mps4: float | None = None):
        w = _Writer(12)
        w.string(conv.frame_id(FRAME_BASE_LINK, frame_prefix))
        w.align(8)
        self._frame = w.bytes()
        # orientation (identity) and its covariance (-1: no estimate)
        self._orientation = _doubles([0.0, 0.0, 0.0, 1.0, -1.0] + [0.0] * 8)
        self._gyro_cov = _doubles(np.zeros(9) if gyro_variance_radps2 is None else
                                  np.diag([float(gyro_variance_radps2)] * 3).reshape(9))
        self._accel_cov = _doubles(np.zeros(9) if accel_variance_mps4 is None else
                                   np.diag([float(accel_variance_mps4)] * 3).reshape(9))
        self._pack = Struct(f'<4siI{len(self._frame)}s104s3d72s3d72s').pack

    def __call__(self, stamp_ns: int, omega_frd_radps, specific_force_frd_mps2) -> bytes:
        sec, nsec = conv.time_parts(stamp_ns)
        w = frames.frd_to_flu(omega_frd_radps)
        a = frames.frd_to_flu(specific_force_frd_mps2)
        return self._pack(_ENCAP_LE, sec, nsec, self._frame, self._orientation, w[0], w[1], w[2],
                          self._gyro_cov, a[0], a[1], a[2], self._accel_cov)


def decode_imu(data, frame_prefix: str | None = None) -> conv.ImuReading:
    """sensor_msgs/Imu bytes -> ImuReading (FRD), as conversions.imu_to_frd. Raises
    MessageRejected."""
    st = _endian(data)
    try:
        sec, nsec, n1 = st.head.unpack_from(data, 4)
        frame = _content(data, 16, n1)
        o = 16 + n1
        o += (4 - o) & 7
        if len(data) < o + _IMU_BODY:
            raise _Short
        av = st.d3.unpack_from(data, o + 104)
        la = st.d3.unpack_from(data, o + 200)
    except (struct.error, _Short):
        raise _malformed('Imu', data) from None
    _check_frame(frame, FRAME_BASE_LINK, frame_prefix, 'header.frame_id')
    return conv.imu_values_to_reading(sec * _NS + nsec, av, la)


# ---------------------------------------------------------------------------
# trajectory_msgs/MultiDOFJointTrajectory setpoint horizons
# ---------------------------------------------------------------------------

_JOINTS_BYTES = [j.encode() for j in SETPOINT_JOINTS]
_TRAJ_HEAD: dict = {}               # frame_prefix -> (bytes up to the point count, misaligned)
_TRAJ_STAMP = Struct('<4siI')
_U32_LE = Struct('<I')
_DURATION_MAX_NS = (2 ** 31 - 1) * _NS + _NS - 1


def _traj_head(frame_prefix: str) -> tuple[bytes, bool]:
    h = _TRAJ_HEAD.get(frame_prefix)
    if h is None:
        w = _Writer(12)
        w.string(conv.frame_id(FRAME_MAP_NED, frame_prefix))
        w.u32(len(SETPOINT_JOINTS))
        for n in SETPOINT_JOINTS:
            w.string(n)
        w.align(4)
        # the point count follows; the points start after it, 4-aligned: at 8k + 4 of the
        # payload the first point has no padding after its transforms count
        h = _TRAJ_HEAD[frame_prefix] = (w.bytes(), (12 + len(w.b)) % 8 == 4)
    return h


def _points_bytes(rows: np.ndarray, offsets: list, misaligned: bool) -> bytes:
    n = len(offsets)
    sec, nsec = np.divmod(np.array(offsets, dtype=np.int64), _NS)
    out = []
    for k, (lo, hi) in enumerate(((0, 1), (1, n)) if misaligned else ((0, n),)):
        if hi <= lo:
            continue
        p = np.zeros(hi - lo, _LE.points[misaligned and k == 0])
        p['n_tf'] = p['n_vel'] = p['n_acc'] = 2
        p['tf'] = rows[lo:hi, 0:14].reshape(-1, 2, 7)
        p['vel'] = rows[lo:hi, 14:26].reshape(-1, 2, 6)
        p['acc'] = rows[lo:hi, 26:38].reshape(-1, 2, 6)
        p['sec'] = sec[lo:hi]
        p['nsec'] = nsec[lo:hi]
        out.append(p.tobytes())
    return b''.join(out)


def setpoints_to_trajectory_bytes(setpoints: Sequence[Setpoint], stamp_ns: int,
                                  offsets_ns: Sequence[int] | None = None,
                                  frame_prefix: str = '') -> bytes:
    """conversions.setpoints_to_trajectory as CDR bytes (same arguments, same
    ValueErrors)."""
    offsets = conv.setpoint_offsets(setpoints, offsets_ns)
    sec, nsec = conv.time_parts(stamp_ns)
    if offsets[-1] > _DURATION_MAX_NS:        # the first one too large, as the typed path
        for o in offsets:
            conv.duration_parts(o)
    head, misaligned = _traj_head(frame_prefix)
    rows = conv.setpoints_to_rows(setpoints)
    return b''.join((_TRAJ_STAMP.pack(_ENCAP_LE, sec, nsec), head, _U32_LE.pack(len(offsets)),
                     _points_bytes(rows, offsets, misaligned)))


def _point_rows(p: np.ndarray) -> np.ndarray:
    return np.concatenate([p['tf'].reshape(-1, 14), p['vel'].reshape(-1, 12),
                           p['acc'].reshape(-1, 12)], axis=1, dtype=np.float64)


def _fixed_points(data, o: int, n: int, st: _Endian):
    """(offsets, rows) of n points at o when all have 2 transforms, velocities and
    accelerations (the one layout, read at once), else None."""
    misaligned = (o - 4) % 8 == 4
    if len(data) < o + n * 336 - (4 if misaligned else 0):
        return None
    parts = []
    if misaligned:
        parts.append(np.frombuffer(data, st.points[1], 1, o))
        o += 332
        n -= 1
    if n:
        parts.append(np.frombuffer(data, st.points[0], n, o))
    for p in parts:
        if not ((p['n_tf'] == 2).all() and (p['n_vel'] == 2).all() and (p['n_acc'] == 2).all()):
            return None
    rows = _point_rows(parts[0]) if len(parts) == 1 else np.concatenate(
        [_point_rows(p) for p in parts])
    offs = np.concatenate([p['sec'].astype(np.int64) * _NS + p['nsec'] for p in parts])
    return offs.tolist(), rows


def _point_at(data, o: int, st: _Endian) -> tuple[list, list, int, int]:
    """One point of any array sizes at o: (sizes, its 38 floats or [] unless all sizes
    are 2, time_from_start [ns], offset after)."""
    sizes, vals = [], []
    for item in (7, 6, 6):                       # transforms, velocities, accelerations
        o += -o & 3
        (k,) = st.u32.unpack_from(data, o)
        o += 4
        if k:
            o += (4 - o) & 7
            if k > (len(data) - o) // (8 * item):
                raise _Short
            if k == 2:
                vals.extend(st.point_arrays[item].unpack_from(data, o))
            o += 8 * item * k
        sizes.append(k)
    o += -o & 3
    sec, nsec = st.stamp.unpack_from(data, o)
    return sizes, vals, sec * _NS + nsec, o + 8


def _any_points(data, o: int, n: int, st: _Endian):
    """Point by point, any array sizes (short horizons, hostile or truncated messages):
    (offsets, rows: lists of 38 floats) up to the first point with other sizes, and that
    point's (index, sizes) or None."""
    offsets, rows = [], []
    bad = None
    for i in range(n):
        sizes, vals, off, o = _point_at(data, o, st)
        if bad is not None:
            continue                    # the rest must still be well-formed
        if sizes != [2, 2, 2]:
            bad = (i, sizes)
            continue
        offsets.append(off)
        rows.append(vals)
    return offsets, rows, bad


def _trajectory(data, frame_prefix) -> tuple[int, list, np.ndarray]:
    """(stamp [ns], offsets, rows: an array, or lists for a few points) of setpoint
    trajectory bytes; the message-level checks done, the points' not (but a point with
    other sizes rejected after the checks of the points before it, as the typed path)."""
    st = _endian(data)
    try:
        sec, nsec, n1 = st.head.unpack_from(data, 4)
        frame = _content(data, 16, n1)
        names, o = _strings(data, 16 + n1, st.u32)
        o += -o & 3
        (n,) = st.u32.unpack_from(data, o)
        o += 4
        if n > (len(data) - o) // _MIN_POINT:
            raise _Short
        # a few points one by one (numpy's fixed costs would dominate), else all at once
        fixed = _fixed_points(data, o, n, st) if n > conv.SCALAR_POINTS_MAX else None
        bad = None
        if fixed is None:
            offsets, rows, bad = _any_points(data, o, n, st)
        else:
            offsets, rows = fixed
    except (struct.error, _Short):
        raise _malformed('MultiDOFJointTrajectory', data) from None
    if not (names == _JOINTS_BYTES and n and _frame_matches(frame, FRAME_MAP_NED, frame_prefix)):
        conv.check_trajectory_header(_text(frame), tuple(_text(x) for x in names), n,
                                     frame_prefix)
    if bad is not None:
        conv.check_setpoint_rows(offsets, rows)
        conv.reject_point_sizes(bad[0], *bad[1])
    return sec * _NS + nsec, offsets, rows


def _as_array(rows) -> np.ndarray:
    return rows if isinstance(rows, np.ndarray) else np.array(rows, dtype=float).reshape(
        -1, conv.SETPOINT_ROW_LEN)


def decode_trajectory_rows(data, frame_prefix: str | None = None
                           ) -> tuple[int, list, np.ndarray, np.ndarray]:
    """Setpoint MultiDOFJointTrajectory bytes -> (stamp [ns], offsets [ns] (ints),
    (N, 38) rows (conversions.SETPOINT_ROW_LEN, message order), attitude norms (N,)),
    validated as conversions.trajectory_to_setpoints validates. Raises MessageRejected."""
    stamp, offsets, rows = _trajectory(data, frame_prefix)
    norm = conv.check_setpoint_rows(offsets, rows)
    return stamp, offsets, _as_array(rows), norm


def decode_trajectory(data, vehicle: VehicleParams | None = None,
                      frame_prefix: str | None = None) -> conv.SetpointHorizon:
    """Setpoint MultiDOFJointTrajectory bytes -> SetpointHorizon, as
    conversions.trajectory_to_setpoints (rotor speeds through ``vehicle``'s mixer, NaN
    without one). Raises MessageRejected."""
    stamp, offsets, rows = _trajectory(data, frame_prefix)
    return conv.horizon_from_rows(stamp, offsets, _as_array(rows), vehicle)

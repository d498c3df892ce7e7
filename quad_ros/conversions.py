"""The one module converting between the core dataclasses (quad_core.types) and
ROS messages. Nodes call only these functions; no other module touches message
fields of these types or crosses the quaternion order boundary (messages store
``x, y, z, w``, the core ``[w, x, y, z]``: :func:`quad_core.frames.quat_from_xyzw` /
:func:`quad_core.frames.quat_to_xyzw` are called here only).

Frame conversions come from :mod:`quad_core.frames` and geodesy from
:mod:`quad_core.geodesy`; nothing is re-derived here.

Time
----
Stamps are **integer nanoseconds** (``int``) everywhere outside messages
(:func:`time_to_ns`, :func:`ns_to_time`, :func:`duration_to_ns`,
:func:`ns_to_duration`), so lockstep stamps compare exactly.

Frame ids
---------
``map_ned``, ``base_link_frd``, ``map``, ``base_link`` (quad_core.frames
FRAME_*), optionally prefixed per vehicle, REP-105 style: ``frame_prefix='uav1/'``
gives ``uav1/map_ned`` (:func:`frame_id`; a prefix without the trailing ``/`` gets
one). Decoders check the frame ids when given a ``frame_prefix`` (exact match);
with ``frame_prefix=None`` (default) they accept any prefix but still require the
right base name (so an ENU message is never decoded as NED).

Messages
--------
* nav_msgs/Odometry NED: header.frame_id ``map_ned``, child_frame_id
  ``base_link_frd``; pose = (p_ned_m, q_ned_frd); twist in the child frame:
  linear = v_frd_mps, angular = omega_frd_radps. Covariances: pose in the parent
  frame [x, y, z, rotX, rotY, rotZ], twist in the child frame (nav_msgs).
* nav_msgs/Odometry ENU/FLU: ``map`` -> ``base_link``, the same state through
  :func:`quad_core.frames.ned_frd_to_enu_flu` and covariances through
  :func:`quad_core.frames.covariance_ned_frd_to_enu_flu`.
  Odometry carries no rotor speeds: decoders take them as an argument (default 0).
* sensor_msgs/JointState motor speeds: name = ``rotor_0`` .. ``rotor_3`` (any
  order on decode, always this order on encode), velocity [rad/s], position and
  effort empty, header.stamp = the odometry stamp the command answers (lockstep).
* sensor_msgs/Imu: frame ``base_link`` (FLU), angular_velocity [rad/s],
  linear_acceleration = specific force (accelerometer reading, gravity not
  removed: +9.81 m/s^2 up at rest) [m/s^2]; no orientation estimate
  (orientation_covariance[0] = -1, orientation = identity).
* sensor_msgs/NavSatFix: from a :class:`quad_core.geodesy.GeoPoint`; latitude and
  longitude in degrees, altitude = height above the WGS-84 ellipsoid [m] (as
  NavSatFix defines it); frame ``base_link``.
* rosgraph_msgs/Clock: :func:`clock_message`.

Setpoints: trajectory_msgs/MultiDOFJointTrajectory (exact encoding)
--------------------------------------------------------------------
* header.stamp = plan time origin t0 (sim time), header.frame_id = ``map_ned``
  (prefixed).
* joint_names = ``['base_link_frd', 'flat_derivatives']`` (not prefixed: joint
  names, not frames).
* one point per Setpoint, in time order (strictly increasing), a horizon of any
  length >= 1 (the planner publishes the next N control steps);
  time_from_start = t_i - t0. By default t_i - t0 = ``setpoint.flat.t_s`` (the
  trajectory time since the plan origin), rounded to the nanosecond; the encoder
  takes exact integer offsets ``offsets_ns`` instead when given. On decode
  ``flat.t_s = time_from_start`` [s] and the exact integers are kept in
  :class:`SetpointHorizon`.
* joint 0 ``base_link_frd`` (index 0 of transforms / velocities / accelerations):
    transforms[0].translation = p_ned_m, transforms[0].rotation = q_ned_frd_des,
    velocities[0].linear = v_ned_mps, velocities[0].angular = omega_frd_des_radps,
    accelerations[0].linear = a_ned_mps2, accelerations[0].angular = alpha_frd_des_radps2.
* joint 1 ``flat_derivatives`` (index 1):
    transforms[1].translation = j_ned_mps3 (jerk), transforms[1].rotation = identity
    (0, 0, 0, 1), velocities[1].linear = s_ned_mps4 (snap),
    velocities[1].angular = (yaw_rad, yaw_rate_radps, yaw_acc_radps2),
    accelerations[1].linear = (thrust_n, 0, 0), accelerations[1].angular = torque_frd_nm.
* Rotor speeds are not carried: on decode they are recomputed through the
  vehicle mixer, w = sqrt(max(0, mixer_inv [T, tau])) (``vehicle`` argument; the
  same relation the flatness map uses). Without a vehicle they are NaN (unknown).

Validation on decode
--------------------
Every decoder raises :class:`MessageRejected` (a ``ValueError``) with a short
``kind`` for counting: ``'non_finite'`` (NaN/inf), ``'size'`` (wrong array or
sequence sizes, empty horizon), ``'names'`` (joint names), ``'negative_speed'``,
``'quaternion'`` (norm off by more than :data:`QUAT_NORM_TOL`; within it the
quaternion is normalised), ``'frame'`` (frame ids), ``'time'`` (time order,
out-of-range stamps), ``'range'`` (other out-of-range values: negative thrust,
latitude). Nodes catch it and count/log throttled (quad_ros.common).

Raw CDR
-------
:mod:`quad_ros.cdr` encodes and decodes the hot messages straight from/to CDR bytes
(publish_raw / raw subscriptions). It only moves floats between bytes and the
functions here that work on plain floats (``check_*``, ``*_values_to_*``, setpoint
rows), so both paths give the same results and the same rejections.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from collections.abc import Sequence

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Transform, Twist
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState, NavSatFix, NavSatStatus
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from quad_core import frames
from quad_core.frames import (FRAME_BASE_LINK, FRAME_BASE_LINK_FRD, FRAME_MAP, FRAME_MAP_NED,
                              quat_from_xyzw, quat_to_xyzw)
from quad_core.geodesy import GeoPoint
from quad_core.types import MotorCommand, Setpoint, TrajectorySample, VehicleState
from quad_core.vehicle import VehicleParams

__all__ = [
    'MessageRejected', 'REJECT_KINDS', 'QUAT_NORM_TOL', 'ROTOR_NAMES', 'SETPOINT_JOINTS',
    'frame_id', 'time_to_ns', 'ns_to_time', 'duration_to_ns', 'ns_to_duration',
    'clock_message', 'state_to_odometry_ned', 'odometry_ned_to_state',
    'state_to_odometry_enu', 'odometry_enu_to_state', 'odometry_stamp_ns',
    'motor_command_to_joint_state', 'joint_state_to_motor_command', 'motor_speeds_from_joint_state',
    'SetpointHorizon', 'setpoints_to_trajectory', 'trajectory_to_setpoints',
    'ImuReading', 'imu_message', 'imu_to_frd', 'navsat_fix_message', 'navsat_fix_to_geopoint',
    # the checks and field maps on plain floats, shared with quad_ros.cdr
    'time_parts', 'duration_parts', 'check_frame', 'check_xyz', 'check_quat_xyzw',
    'check_odometry_values', 'odometry_ned_values_to_state', 'odometry_enu_values_to_state',
    'rotor_order', 'motor_speeds_from_values', 'imu_values_to_reading', 'SETPOINT_ROW_LEN',
    'setpoint_offsets', 'setpoints_to_rows', 'check_trajectory_header', 'reject_point_sizes',
    'check_setpoint_rows', 'horizon_from_rows', 'HorizonSetpoints', 'SETPOINT_COLUMNS',
    'SCALAR_POINTS_MAX',
]

#: Rejection kinds (MessageRejected.kind).
REJECT_KINDS = ('non_finite', 'size', 'names', 'negative_speed', 'quaternion', 'frame',
                'time', 'range')
#: Largest accepted | |q| - 1 | of a message quaternion (float32 sources, hand-typed
#: values); within it the quaternion is normalised.
QUAT_NORM_TOL = 1e-3
ROTOR_NAMES = ('rotor_0', 'rotor_1', 'rotor_2', 'rotor_3')
SETPOINT_JOINTS = ('base_link_frd', 'flat_derivatives')

_NS = 1_000_000_000
_INT32_MAX = 2 ** 31 - 1
_ZERO36 = np.zeros(36)
_UNKNOWN9 = np.array([-1.0] + [0.0] * 8)


class MessageRejected(ValueError):
    """A message failed validation on decode. ``kind`` is one of REJECT_KINDS."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


def _reject(kind, message):
    raise MessageRejected(kind, message)


# ---------------------------------------------------------------------------
# frames and time
# ---------------------------------------------------------------------------


def frame_id(name: str, frame_prefix: str = '') -> str:
    """Frame id with an optional per-vehicle prefix: frame_id('map', 'uav1') ==
    frame_id('map', 'uav1/') == 'uav1/map'."""
    if not frame_prefix:
        return name
    return frame_prefix + name if frame_prefix.endswith('/') else f'{frame_prefix}/{name}'


def check_frame(got: str, name: str, frame_prefix, what: str) -> None:
    """Raise MessageRejected('frame') unless frame id ``got`` is ``name`` (any prefix
    with frame_prefix=None, else exactly frame_id(name, frame_prefix))."""
    if frame_prefix is None:
        ok = got == name or got.endswith('/' + name)
    else:
        ok = got == frame_id(name, frame_prefix)
    if not ok:
        want = name if frame_prefix is None else frame_id(name, frame_prefix)
        _reject('frame', f'{what} must be {want!r}, got {got!r}')


def time_to_ns(t) -> int:
    """builtin_interfaces/Time (or Duration) -> integer nanoseconds."""
    return t.sec * _NS + t.nanosec


def time_parts(ns: int) -> tuple[int, int]:
    """Integer nanoseconds -> (sec, nanosec) of builtin_interfaces/Time; ValueError when
    the seconds do not fit int32 (shared with quad_ros.cdr)."""
    sec, nsec = divmod(int(ns), _NS)
    if not -_INT32_MAX - 1 <= sec <= _INT32_MAX:
        raise ValueError(f'time {ns} ns does not fit builtin_interfaces/Time (int32 seconds)')
    return sec, nsec


def duration_parts(ns: int) -> tuple[int, int]:
    """Integer nanoseconds -> (sec, nanosec in [0, 1e9)) of builtin_interfaces/Duration."""
    sec, nsec = divmod(int(ns), _NS)
    if not -_INT32_MAX - 1 <= sec <= _INT32_MAX:
        raise ValueError(f'duration {ns} ns does not fit builtin_interfaces/Duration')
    return sec, nsec


def ns_to_time(ns: int, out: Time | None = None) -> Time:
    """Integer nanoseconds -> builtin_interfaces/Time (filled into ``out`` if given)."""
    sec, nsec = time_parts(ns)
    t = Time() if out is None else out
    t.sec = sec
    t.nanosec = nsec
    return t


duration_to_ns = time_to_ns


def ns_to_duration(ns: int, out: Duration | None = None) -> Duration:
    """Integer nanoseconds -> builtin_interfaces/Duration (nanosec in [0, 1e9))."""
    sec, nsec = duration_parts(ns)
    d = Duration() if out is None else out
    d.sec = sec
    d.nanosec = nsec
    return d


def clock_message(stamp_ns: int, out: Clock | None = None) -> Clock:
    """rosgraph_msgs/Clock at stamp_ns."""
    msg = Clock() if out is None else out
    ns_to_time(stamp_ns, msg.clock)
    return msg


# ---------------------------------------------------------------------------
# small field helpers (hot path: plain floats, no numpy scalars)
# ---------------------------------------------------------------------------


def _set_xyz(m, v):
    m.x, m.y, m.z = float(v[0]), float(v[1]), float(v[2])


def _set_quat(m, q_wxyz):
    m.x, m.y, m.z, m.w = quat_to_xyzw(q_wxyz)


# The checks on plain floats below are THE validation of every decoder: the typed
# decoders here read the floats out of message objects, quad_ros.cdr out of CDR bytes,
# and both call these, so they reject the same messages with the same kind and text.

def check_xyz(x: float, y: float, z: float, what: str) -> None:
    """MessageRejected('non_finite') unless x, y, z are finite."""
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        _reject('non_finite', f'{what} must be finite, got ({x}, {y}, {z})')


def check_quat_xyzw(x: float, y: float, z: float, w: float, what: str) -> np.ndarray:
    """Message quaternion (x, y, z, w) -> normalised [w, x, y, z]; MessageRejected
    ('non_finite', or 'quaternion' when the norm is off by more than QUAT_NORM_TOL)."""
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z) and math.isfinite(w)):
        _reject('non_finite', f'{what} must be finite')
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if abs(n - 1.0) > QUAT_NORM_TOL:
        _reject('quaternion', f'{what} must be a unit quaternion (x, y, z, w), got norm {n:.6g}')
    return quat_from_xyzw(x / n, y / n, z / n, w / n)


def _covariance(c, n, what):
    if c is None:
        return None
    a = np.asarray(c, dtype=float)
    if a.shape == (n, n):
        a = a.reshape(n * n)
    if a.shape != (n * n,) or not np.all(np.isfinite(a)):
        raise ValueError(f'{what} must be finite with shape ({n}, {n}) or ({n * n},)')
    return a


# ---------------------------------------------------------------------------
# nav_msgs/Odometry
# ---------------------------------------------------------------------------


def _fill_odometry(msg, stamp_ns, parent, child, p, q, v, w, pose_cov, twist_cov):
    ns_to_time(stamp_ns, msg.header.stamp)
    msg.header.frame_id = parent
    msg.child_frame_id = child
    pose = msg.pose.pose
    _set_xyz(pose.position, p)
    _set_quat(pose.orientation, q)
    tw = msg.twist.twist
    _set_xyz(tw.linear, v)
    _set_xyz(tw.angular, w)
    if pose_cov is not None:
        msg.pose.covariance = pose_cov
    if twist_cov is not None:
        msg.twist.covariance = twist_cov
    return msg


def state_to_odometry_ned(state: VehicleState, stamp_ns: int, frame_prefix: str = '',
                          pose_covariance=None, twist_covariance=None,
                          out: Odometry | None = None) -> Odometry:
    """VehicleState -> nav_msgs/Odometry map_ned -> base_link_frd at stamp_ns.

    Covariances (optional, (6, 6) or (36,)): pose in NED [x, y, z, rotX, rotY,
    rotZ], twist in FRD. ``out``: a message to fill in place (reused by the
    simulator; fields not written here keep their values, covariances included)."""
    msg = Odometry() if out is None else out
    return _fill_odometry(msg, stamp_ns, frame_id(FRAME_MAP_NED, frame_prefix),
                          frame_id(FRAME_BASE_LINK_FRD, frame_prefix), state.p_ned_m,
                          state.q_ned_frd, state.v_frd_mps, state.omega_frd_radps,
                          _covariance(pose_covariance, 6, 'pose_covariance'),
                          _covariance(twist_covariance, 6, 'twist_covariance'))


def _pose_twist(msg) -> tuple[tuple, tuple]:
    """(pose 7: position xyz, orientation xyzw; twist 6: linear xyz, angular xyz) of an
    Odometry, in message (and CDR) order."""
    pose, tw = msg.pose.pose, msg.twist.twist
    p, q, lin, ang = pose.position, pose.orientation, tw.linear, tw.angular
    return (p.x, p.y, p.z, q.x, q.y, q.z, q.w), (lin.x, lin.y, lin.z, ang.x, ang.y, ang.z)


def check_odometry_values(pose, twist, enu: bool = False) -> float:
    """Validate an Odometry's pose (7 floats, message order) and twist (6 floats);
    returns the quaternion norm. The order of the checks (first rejection wins) is
    position, twist.linear, orientation, twist.angular for NED (enu=False), position,
    orientation, twist.linear, twist.angular for ENU."""
    px, py, pz, qx, qy, qz, qw = pose
    vx, vy, vz, wx, wy, wz = twist
    n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    # One sum and one norm decide for a valid message (a non-finite value makes the sum
    # non-finite, a non-finite quaternion the norm); only otherwise (or when the sum
    # overflowed) the checks one by one, for the first rejection in order.
    if not (math.isfinite(px + py + pz + vx + vy + vz + wx + wy + wz)
            and abs(n - 1.0) <= QUAT_NORM_TOL):
        check_xyz(px, py, pz, 'pose.position')
        if enu:
            check_quat_xyzw(qx, qy, qz, qw, 'pose.orientation')
        check_xyz(vx, vy, vz, 'twist.linear')
        if not enu:
            check_quat_xyzw(qx, qy, qz, qw, 'pose.orientation')
        check_xyz(wx, wy, wz, 'twist.angular')
    return n


def odometry_ned_values_to_state(pose, twist, rotor_speeds_radps=None) -> VehicleState:
    """VehicleState from a map_ned -> base_link_frd Odometry's pose and twist floats
    (:func:`check_odometry_values`). Raises MessageRejected."""
    n = check_odometry_values(pose, twist)
    px, py, pz, qx, qy, qz, qw = pose
    vx, vy, vz, wx, wy, wz = twist
    return VehicleState(np.array([px, py, pz]), np.array([vx, vy, vz]),
                        quat_from_xyzw(qx / n, qy / n, qz / n, qw / n), np.array([wx, wy, wz]),
                        _rotor_speeds_arg(rotor_speeds_radps))


def odometry_enu_values_to_state(pose, twist, rotor_speeds_radps=None) -> VehicleState:
    """VehicleState (NED/FRD) from a map -> base_link (ENU/FLU) Odometry's pose and
    twist floats. Raises MessageRejected."""
    n = check_odometry_values(pose, twist, enu=True)
    px, py, pz, qx, qy, qz, qw = pose
    vx, vy, vz, wx, wy, wz = twist
    o = frames.enu_flu_to_ned_frd(np.array([px, py, pz]),
                                  quat_from_xyzw(qx / n, qy / n, qz / n, qw / n),
                                  np.array([vx, vy, vz]), np.array([wx, wy, wz]))
    return VehicleState(o.p_ned_m, o.v_frd_mps, o.q_ned_frd, o.omega_frd_radps,
                        _rotor_speeds_arg(rotor_speeds_radps))


def odometry_ned_to_state(msg: Odometry, rotor_speeds_radps=None,
                          frame_prefix: str | None = None) -> VehicleState:
    """nav_msgs/Odometry map_ned -> base_link_frd -> VehicleState (rotor speeds from
    the argument, default zeros: Odometry has none). Raises MessageRejected."""
    check_frame(msg.header.frame_id, FRAME_MAP_NED, frame_prefix, 'header.frame_id')
    check_frame(msg.child_frame_id, FRAME_BASE_LINK_FRD, frame_prefix, 'child_frame_id')
    return odometry_ned_values_to_state(*_pose_twist(msg), rotor_speeds_radps)


def _rotor_speeds_arg(w):
    if w is None:
        return np.zeros(4)
    return frames.check_vector(w, 4, 'rotor_speeds_radps')


def state_to_odometry_enu(state: VehicleState, stamp_ns: int, frame_prefix: str = '',
                          pose_covariance_ned=None, twist_covariance_frd=None,
                          out: Odometry | None = None) -> Odometry:
    """VehicleState -> nav_msgs/Odometry map -> base_link (ENU / FLU, REP-103/105)
    at stamp_ns, through quad_core.frames.ned_frd_to_enu_flu. Covariances are given
    in NED/FRD (as for the NED message) and converted with
    frames.covariance_ned_frd_to_enu_flu."""
    o = frames.ned_frd_to_enu_flu(state.p_ned_m, state.q_ned_frd, state.v_frd_mps,
                                  state.omega_frd_radps)
    pc = _covariance(pose_covariance_ned, 6, 'pose_covariance_ned')
    tc = _covariance(twist_covariance_frd, 6, 'twist_covariance_frd')
    if pc is not None:
        pc = frames.pose_covariance_ned_to_enu(pc)
    if tc is not None:
        tc = frames.twist_covariance_frd_to_flu(tc)
    msg = Odometry() if out is None else out
    return _fill_odometry(msg, stamp_ns, frame_id(FRAME_MAP, frame_prefix),
                          frame_id(FRAME_BASE_LINK, frame_prefix), o.p_enu_m, o.q_enu_flu,
                          o.v_flu_mps, o.omega_flu_radps, pc, tc)


def odometry_enu_to_state(msg: Odometry, rotor_speeds_radps=None,
                          frame_prefix: str | None = None) -> VehicleState:
    """nav_msgs/Odometry map -> base_link (ENU/FLU) -> VehicleState (NED/FRD)."""
    check_frame(msg.header.frame_id, FRAME_MAP, frame_prefix, 'header.frame_id')
    check_frame(msg.child_frame_id, FRAME_BASE_LINK, frame_prefix, 'child_frame_id')
    return odometry_enu_values_to_state(*_pose_twist(msg), rotor_speeds_radps)


def odometry_stamp_ns(msg) -> int:
    """header.stamp of any stamped message as integer nanoseconds."""
    return time_to_ns(msg.header.stamp)


# ---------------------------------------------------------------------------
# sensor_msgs/JointState motor speeds
# ---------------------------------------------------------------------------


def motor_command_to_joint_state(cmd: MotorCommand, stamp_ns: int,
                                 out: JointState | None = None) -> JointState:
    """MotorCommand -> JointState rotor_0..rotor_3, velocity [rad/s], stamp =
    the odometry stamp the command answers."""
    msg = JointState() if out is None else out
    ns_to_time(stamp_ns, msg.header.stamp)
    if out is None or list(msg.name) != list(ROTOR_NAMES):
        msg.name = list(ROTOR_NAMES)
    w = cmd.rotor_speeds_radps
    msg.velocity = [float(w[0]), float(w[1]), float(w[2]), float(w[3])]
    return msg


_ORDER_CACHE: dict = {}


def rotor_order(names: tuple) -> tuple:
    """Index into ``names`` (a JointState's name list, as a tuple) of rotor_0..rotor_3;
    MessageRejected('names') unless it holds exactly those four names (any order)."""
    order = _ORDER_CACHE.get(names)
    if order is None:
        if len(names) != 4 or set(names) != set(ROTOR_NAMES):
            _reject('names', f'name must be rotor_0..rotor_3 (any order), got {list(names)}')
        order = _ORDER_CACHE[names] = tuple(names.index(n) for n in ROTOR_NAMES)
    return order


def motor_speeds_from_values(order: tuple, velocity) -> list[float]:
    """Validated rotor speeds [rad/s] (4 floats, rotor order) from a JointState's
    velocity entries and the :func:`rotor_order` of its names; MessageRejected
    ('size', 'non_finite', 'negative_speed')."""
    if len(velocity) != 4:
        _reject('size', f'velocity must have 4 entries (rotor_0..rotor_3), got {len(velocity)}')
    w = [velocity[order[0]], velocity[order[1]], velocity[order[2]], velocity[order[3]]]
    s = w[0] + w[1] + w[2] + w[3]
    if not math.isfinite(s):
        _reject('non_finite', f'rotor speeds must be finite, got {w}')
    if w[0] < 0.0 or w[1] < 0.0 or w[2] < 0.0 or w[3] < 0.0:
        _reject('negative_speed', f'rotor speeds must be >= 0 rad/s, got {w}')
    return w


def motor_speeds_from_joint_state(msg: JointState) -> list[float]:
    """Validated rotor speeds [rad/s] (4 floats, rotor order) from a JointState.
    Fast path for the simulator; raises MessageRejected ('names', 'size',
    'non_finite', 'negative_speed')."""
    return motor_speeds_from_values(rotor_order(tuple(msg.name)), msg.velocity)


def joint_state_to_motor_command(msg: JointState) -> MotorCommand:
    """JointState rotor_0..rotor_3 -> MotorCommand (stamp: odometry_stamp_ns(msg))."""
    return MotorCommand(np.array(motor_speeds_from_joint_state(msg)))


# ---------------------------------------------------------------------------
# trajectory_msgs/MultiDOFJointTrajectory setpoint horizons
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class SetpointHorizon:
    """A decoded setpoint message: header stamp t0 (plan origin, sim time) [ns],
    exact per-point offsets t_i - t0 [ns], and the Setpoints (flat.t_s = offset [s]).
    Behaves as a sequence of its setpoints (len, index, iterate)."""
    stamp_ns: int
    offsets_ns: tuple
    setpoints: tuple

    @property
    def times_ns(self) -> tuple:
        """Absolute sim times t_i [ns]."""
        return tuple(self.stamp_ns + o for o in self.offsets_ns)

    def __len__(self):
        return len(self.setpoints)

    def __getitem__(self, i):
        return self.setpoints[i]

    def __iter__(self):
        return iter(self.setpoints)


# A horizon point as a row of 38 floats, in message (and CDR) order: transforms[0]
# translation xyz, rotation xyzw; transforms[1] translation, rotation; velocities[0]
# linear, angular; velocities[1] linear, angular; accelerations[0] linear, angular;
# accelerations[1] linear, angular. setpoints_to_rows / horizon_from_rows are the one
# definition of what each column means (the encoding in the module docstring); the
# typed messages and quad_ros.cdr's bytes only move rows in and out.
SETPOINT_ROW_LEN = 38
#: What each column of a row is (a slice of 3 or 4 columns, or one column).
SETPOINT_COLUMNS = {
    'p_ned_m': slice(0, 3), 'q_ned_frd_des_xyzw': slice(3, 7), 'j_ned_mps3': slice(7, 10),
    'identity_xyzw': slice(10, 14), 'v_ned_mps': slice(14, 17),
    'omega_frd_des_radps': slice(17, 20), 's_ned_mps4': slice(20, 23), 'yaw_rad': 23,
    'yaw_rate_radps': 24, 'yaw_acc_radps2': 25, 'a_ned_mps2': slice(26, 29),
    'alpha_frd_des_radps2': slice(29, 32), 'thrust_n': 32, 'torque_frd_nm': slice(35, 38)}
_C = SETPOINT_COLUMNS
_C_P, _C_Q, _C_J, _C_ID = _C['p_ned_m'], _C['q_ned_frd_des_xyzw'], _C['j_ned_mps3'], \
    _C['identity_xyzw']
_C_V, _C_OMEGA, _C_SNAP, _C_YAW = _C['v_ned_mps'], _C['omega_frd_des_radps'], \
    _C['s_ned_mps4'], _C['yaw_rad']
_C_A, _C_ALPHA, _C_THRUST, _C_TORQUE = _C['a_ned_mps2'], _C['alpha_frd_des_radps2'], \
    _C['thrust_n'], _C['torque_frd_nm']
#: Up to this many points the checks one point at a time are cheaper than numpy's.
SCALAR_POINTS_MAX = 8
# columns validated on decode: all but transforms[1].rotation (a constant, not carried)
_C_CHECKED = np.ones(SETPOINT_ROW_LEN, dtype=bool)
_C_CHECKED[_C_ID] = False


def setpoint_offsets(setpoints: Sequence[Setpoint], offsets_ns: Sequence[int] | None) -> list[int]:
    """Exact t_i - t0 [ns] of a horizon: ``offsets_ns`` or round(flat.t_s * 1e9);
    ValueError unless >= 0 and strictly increasing, one per setpoint, at least one."""
    if len(setpoints) == 0:
        raise ValueError('setpoints must hold at least one Setpoint')
    if offsets_ns is None:
        offsets_ns = [round(sp.flat.t_s * _NS) for sp in setpoints]
    elif len(offsets_ns) != len(setpoints):
        raise ValueError(f'offsets_ns must have one entry per setpoint ({len(setpoints)}), '
                         f'got {len(offsets_ns)}')
    out = []
    prev = -1
    for o in offsets_ns:
        if int(o) <= prev:
            raise ValueError('setpoint offsets must be >= 0 and strictly increasing, '
                             f'got {list(offsets_ns)}')
        prev = int(o)
        out.append(prev)
    return out


def _stack3(vectors, n: int) -> np.ndarray:
    return np.array(vectors, dtype=float).reshape(n, 3)


def setpoints_to_rows(setpoints: Sequence[Setpoint]) -> np.ndarray:
    """(N, 38) float rows of the horizon points (encoding in the module docstring)."""
    n = len(setpoints)
    flats = [sp.flat for sp in setpoints]
    r = np.zeros((n, SETPOINT_ROW_LEN))
    r[:, _C_P] = _stack3([f.p_ned_m for f in flats], n)
    q = np.array([sp.q_ned_frd_des for sp in setpoints], dtype=float).reshape(n, 4)
    r[:, _C_Q] = q[:, (1, 2, 3, 0)]                  # [w, x, y, z] -> message x, y, z, w
    r[:, _C_J] = _stack3([f.j_ned_mps3 for f in flats], n)
    r[:, 13] = 1.0                                   # transforms[1].rotation = identity
    r[:, _C_V] = _stack3([f.v_ned_mps for f in flats], n)
    r[:, _C_OMEGA] = _stack3([sp.omega_frd_des_radps for sp in setpoints], n)
    r[:, _C_SNAP] = _stack3([f.s_ned_mps4 for f in flats], n)
    r[:, _C_YAW:_C_YAW + 3] = [(f.yaw_rad, f.yaw_rate_radps, f.yaw_acc_radps2) for f in flats]
    r[:, _C_A] = _stack3([f.a_ned_mps2 for f in flats], n)
    r[:, _C_ALPHA] = _stack3([sp.alpha_frd_des_radps2 for sp in setpoints], n)
    r[:, _C_THRUST] = [sp.thrust_n for sp in setpoints]
    r[:, _C_TORQUE] = _stack3([sp.torque_frd_nm for sp in setpoints], n)
    return r


def setpoints_to_trajectory(setpoints: Sequence[Setpoint], stamp_ns: int,
                            offsets_ns: Sequence[int] | None = None, frame_prefix: str = '',
                            out: MultiDOFJointTrajectory | None = None) -> MultiDOFJointTrajectory:
    """Setpoints -> MultiDOFJointTrajectory (encoding in the module docstring).

    stamp_ns: plan time origin t0 [ns]. offsets_ns: exact t_i - t0 [ns] per point;
    default round(sp.flat.t_s * 1e9). Offsets must be >= 0 and strictly increasing
    (ValueError otherwise)."""
    offsets = setpoint_offsets(setpoints, offsets_ns)
    msg = MultiDOFJointTrajectory() if out is None else out
    ns_to_time(stamp_ns, msg.header.stamp)
    msg.header.frame_id = frame_id(FRAME_MAP_NED, frame_prefix)
    msg.joint_names = list(SETPOINT_JOINTS)
    msg.points = [_row_point(r, o) for r, o in zip(setpoints_to_rows(setpoints).tolist(), offsets)]
    return msg


def _row_point(r: list, offset_ns: int) -> MultiDOFJointTrajectoryPoint:
    pt = MultiDOFJointTrajectoryPoint()
    ns_to_duration(offset_ns, pt.time_from_start)
    tfs, tws = [], []
    for k in (0, 7):
        t = Transform()
        t.translation.x, t.translation.y, t.translation.z = r[k:k + 3]
        t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w = r[k + 3:k + 7]
        tfs.append(t)
    for k in (14, 20, 26, 32):
        t = Twist()
        t.linear.x, t.linear.y, t.linear.z = r[k:k + 3]
        t.angular.x, t.angular.y, t.angular.z = r[k + 3:k + 6]
        tws.append(t)
    pt.transforms = tfs
    pt.velocities = tws[0:2]
    pt.accelerations = tws[2:4]
    return pt


def _point_row(pt) -> tuple:
    """The 38 floats of a point with 2 transforms, velocities and accelerations."""
    (t0, t1), (v0, v1), (a0, a1) = pt.transforms, pt.velocities, pt.accelerations
    out = ()
    for t in (t0, t1):
        p, q = t.translation, t.rotation
        out += (p.x, p.y, p.z, q.x, q.y, q.z, q.w)
    for t in (v0, v1, a0, a1):
        lin, ang = t.linear, t.angular
        out += (lin.x, lin.y, lin.z, ang.x, ang.y, ang.z)
    return out


def reject_point_sizes(i: int, n_transforms: int, n_velocities: int, n_accelerations: int):
    """MessageRejected('size') for point i with per-joint arrays not of length 2."""
    _reject('size', f'point {i}: transforms, velocities and accelerations must have 2 '
            f'entries (joints {list(SETPOINT_JOINTS)}), got {n_transforms}, '
            f'{n_velocities}, {n_accelerations}')


def _check_point(i: int, offset_ns: int, prev_ns: int, r) -> float:
    """The checks of point i (row r: 38 floats) in the order of the typed decoder (time,
    then the fields in the order they are taken); returns the attitude norm."""
    qx, qy, qz, qw = r[3], r[4], r[5], r[6]
    n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    # a valid point passes these at once (a non-finite value makes its sum non-finite)
    if (offset_ns > prev_ns and r[32] >= 0.0 and abs(n - 1.0) <= QUAT_NORM_TOL
            and math.isfinite(sum(r[0:10]) + sum(r[14:38]))):
        return n
    if offset_ns <= prev_ns:
        _reject('time', f'point {i}: time_from_start must be >= 0 and strictly increasing')
    w = f'point {i}'
    check_xyz(*r[23:26], f'{w} yaw (velocities[1].angular)')
    check_xyz(*r[32:35], f'{w} thrust (accelerations[1].linear)')
    if r[32] < 0.0:
        _reject('range', f'{w}: thrust must be >= 0 N, got {r[32]}')
    check_xyz(*r[35:38], f'{w} torque (accelerations[1].angular)')
    for k, what in ((0, 'position'), (14, 'velocity'), (26, 'acceleration'), (7, 'jerk'),
                    (20, 'snap')):
        check_xyz(*r[k:k + 3], f'{w} {what}')
    check_quat_xyzw(*r[3:7], f'{w} attitude')
    check_xyz(*r[17:20], f'{w} body rates')
    check_xyz(*r[29:32], f'{w} angular acceleration')
    return n


def check_setpoint_rows(offsets_ns: Sequence[int], rows) -> np.ndarray:
    """Validate a horizon's points (offsets [ns], (N, 38) rows: an array, or sequences
    of floats for up to SCALAR_POINTS_MAX points) over all points at once; the first bad
    point is re-checked one field at a time (:func:`_check_point`), so the rejection is
    the one the checks in order give. Returns the attitude norms (N,)."""
    n = len(offsets_ns)
    if n <= SCALAR_POINTS_MAX:
        rl = rows.tolist() if isinstance(rows, np.ndarray) else rows
        norms = []
        prev = -1
        for i in range(n):
            norms.append(_check_point(i, offsets_ns[i], prev, rl[i]))
            prev = offsets_ns[i]
        return np.array(norms)
    rows = np.asarray(rows, dtype=float)
    offs = np.asarray(offsets_ns, dtype=np.int64)
    qx, qy, qz, qw = rows[:, 3], rows[:, 4], rows[:, 5], rows[:, 6]
    with np.errstate(all='ignore'):
        # the same float operations, in the same order, as check_quat_xyzw
        norm = np.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        ok = (np.isfinite(rows[:, _C_CHECKED]).all(axis=1) & (rows[:, _C_THRUST] >= 0.0)
              & (np.abs(norm - 1.0) <= QUAT_NORM_TOL))
    ok[0] &= bool(offs[0] > -1)
    ok[1:] &= offs[1:] > offs[:-1]
    if not ok.all():
        for i in np.flatnonzero(~ok).tolist():
            _check_point(i, offsets_ns[i], offsets_ns[i - 1] if i else -1, rows[i].tolist())
    return norm


class HorizonSetpoints(Sequence):
    """The Setpoints of a decoded horizon (a read-only sequence), each made from its
    row when first asked for: a controller reads a 250-point horizon a point per
    control step, and the half that the next horizon overlaps never. The Setpoints are
    those the row-by-row decoder gives (the vectors are views of the horizon's arrays)."""

    __slots__ = ('_offsets', '_rows', '_q', '_vehicle', '_items', '_cols')

    def __init__(self, offsets_ns: Sequence[int], rows: np.ndarray, q_ned_frd: np.ndarray,
                 vehicle: VehicleParams | None):
        self._offsets, self._rows, self._q, self._vehicle = offsets_ns, rows, q_ned_frd, vehicle
        self._items = [None] * len(offsets_ns)
        self._cols = None

    def __len__(self):
        return len(self._items)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return tuple(self[k] for k in range(*i.indices(len(self._items))))
        sp = self._items[i]                 # IndexError, negative indices as a list
        if sp is None:
            sp = self._items[i] = self._make(i % len(self._items))
        return sp

    def __iter__(self):
        for i in range(len(self._items)):
            yield self[i]

    def _columns(self) -> tuple:
        # per-field views and lists, once (indexing a row per field is the cost otherwise)
        r = self._rows
        self._cols = (r[:, _C_P], r[:, _C_V], r[:, _C_A], r[:, _C_J], r[:, _C_SNAP],
                      r[:, _C_OMEGA], r[:, _C_ALPHA], r[:, _C_TORQUE],
                      r[:, _C_YAW:_C_YAW + 3].tolist(), r[:, _C_THRUST].tolist(),
                      np.ascontiguousarray(r[:, (32, 35, 36, 37)]))   # [T, tau] per point
        return self._cols

    def _make(self, i: int) -> Setpoint:
        p, v, a, j, sn, om, al, tq, yaw, thrust, wrench = self._cols or self._columns()
        if self._vehicle is None:
            speeds = np.full(4, np.nan)
        else:
            # through the mixer per point: a batched product rounds differently (BLAS),
            # and these speeds feed the controller
            w2 = self._vehicle.rotor_speeds_sq_from_wrench(wrench[i])
            speeds = np.sqrt(np.maximum(w2, 0.0))
        y = yaw[i]
        flat = TrajectorySample(self._offsets[i] * 1e-9, p[i], v[i], a[i], j[i], sn[i],
                                y[0], y[1], y[2])
        return Setpoint(flat=flat, q_ned_frd_des=self._q[i], omega_frd_des_radps=om[i],
                        alpha_frd_des_radps2=al[i], thrust_n=thrust[i], torque_frd_nm=tq[i],
                        rotor_speeds_radps=speeds)


def horizon_from_rows(stamp_ns: int, offsets_ns: Sequence[int], rows: np.ndarray,
                      vehicle: VehicleParams | None = None) -> SetpointHorizon:
    """SetpointHorizon from a horizon's stamp, offsets [ns] (ints) and (N, 38) rows,
    validated (:func:`check_setpoint_rows`); rotor speeds through ``vehicle``'s mixer
    (NaN without one). Its setpoints are a :class:`HorizonSetpoints`."""
    norm = check_setpoint_rows(offsets_ns, rows)
    q = np.empty((len(offsets_ns), 4))
    q[:, 0] = rows[:, 6] / norm         # message x, y, z, w -> [w, x, y, z], normalised
    q[:, 1] = rows[:, 3] / norm
    q[:, 2] = rows[:, 4] / norm
    q[:, 3] = rows[:, 5] / norm
    offsets = tuple(offsets_ns)
    return SetpointHorizon(int(stamp_ns), offsets, HorizonSetpoints(offsets, rows, q, vehicle))


def check_trajectory_header(frame: str, joint_names: tuple, n_points: int,
                            frame_prefix: str | None) -> None:
    """The message-level checks of a setpoint trajectory, in order: frame, joint
    names, at least one point."""
    check_frame(frame, FRAME_MAP_NED, frame_prefix, 'header.frame_id')
    if joint_names != SETPOINT_JOINTS:
        _reject('names', f'joint_names must be {list(SETPOINT_JOINTS)}, got {list(joint_names)}')
    if n_points == 0:
        _reject('size', 'a setpoint trajectory needs at least one point')


def trajectory_to_setpoints(msg: MultiDOFJointTrajectory, vehicle: VehicleParams | None = None,
                            frame_prefix: str | None = None) -> SetpointHorizon:
    """MultiDOFJointTrajectory -> SetpointHorizon (encoding in the module docstring).
    Rotor speeds are recomputed through ``vehicle``'s mixer (NaN without one).
    Raises MessageRejected."""
    check_trajectory_header(msg.header.frame_id, tuple(msg.joint_names), len(msg.points),
                            frame_prefix)
    offsets, rows = [], []
    for i, pt in enumerate(msg.points):
        sizes = (len(pt.transforms), len(pt.velocities), len(pt.accelerations))
        if sizes != (2, 2, 2):
            # the points before it are checked first (their rejections come first)
            check_setpoint_rows(offsets, np.array(rows, dtype=float).reshape(-1, SETPOINT_ROW_LEN))
            reject_point_sizes(i, *sizes)
        offsets.append(duration_to_ns(pt.time_from_start))
        rows.append(_point_row(pt))
    return horizon_from_rows(time_to_ns(msg.header.stamp), offsets,
                             np.array(rows, dtype=float), vehicle)


# ---------------------------------------------------------------------------
# sensor_msgs/Imu and NavSatFix
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ImuReading:
    """A decoded IMU sample in the body frame FRD: body rates [rad/s] and
    specific force (accelerometer reading) [m/s^2]."""
    stamp_ns: int
    omega_frd_radps: np.ndarray
    specific_force_frd_mps2: np.ndarray


def imu_message(stamp_ns: int, omega_frd_radps, specific_force_frd_mps2, frame_prefix: str = '',
                gyro_variance_radps2: float | None = None,
                accel_variance_mps4: float | None = None, out: Imu | None = None) -> Imu:
    """IMU reading (FRD) -> sensor_msgs/Imu in base_link (FLU) at stamp_ns:
    angular_velocity = frd_to_flu(omega), linear_acceleration = frd_to_flu(specific
    force). Optional per-axis variances fill diagonal covariances. No orientation
    estimate (orientation_covariance[0] = -1)."""
    msg = Imu() if out is None else out
    ns_to_time(stamp_ns, msg.header.stamp)
    msg.header.frame_id = frame_id(FRAME_BASE_LINK, frame_prefix)
    _set_xyz(msg.angular_velocity, frames.frd_to_flu(omega_frd_radps))
    _set_xyz(msg.linear_acceleration, frames.frd_to_flu(specific_force_frd_mps2))
    if out is None:
        msg.orientation.w = 1.0
        msg.orientation_covariance = _UNKNOWN9.copy()
    if gyro_variance_radps2 is not None:
        msg.angular_velocity_covariance = np.diag([float(gyro_variance_radps2)] * 3).reshape(9)
    if accel_variance_mps4 is not None:
        msg.linear_acceleration_covariance = np.diag([float(accel_variance_mps4)] * 3).reshape(9)
    return msg


def imu_values_to_reading(stamp_ns: int, angular_velocity, linear_acceleration) -> ImuReading:
    """ImuReading (FRD) from an Imu's stamp and FLU angular_velocity / linear_acceleration
    floats (3 each). Raises MessageRejected('non_finite')."""
    wx, wy, wz = angular_velocity
    ax, ay, az = linear_acceleration
    check_xyz(wx, wy, wz, 'angular_velocity')
    check_xyz(ax, ay, az, 'linear_acceleration')
    return ImuReading(stamp_ns, frames.flu_to_frd((wx, wy, wz)), frames.flu_to_frd((ax, ay, az)))


def imu_to_frd(msg: Imu, frame_prefix: str | None = None) -> ImuReading:
    """sensor_msgs/Imu (FLU base_link) -> ImuReading (FRD). Raises MessageRejected."""
    check_frame(msg.header.frame_id, FRAME_BASE_LINK, frame_prefix, 'header.frame_id')
    av, la = msg.angular_velocity, msg.linear_acceleration
    return imu_values_to_reading(time_to_ns(msg.header.stamp), (av.x, av.y, av.z),
                                 (la.x, la.y, la.z))


def navsat_fix_message(stamp_ns: int, point: GeoPoint, frame_prefix: str = '',
                       position_std_m: float | None = None,
                       out: NavSatFix | None = None) -> NavSatFix:
    """GeoPoint -> sensor_msgs/NavSatFix (degrees, ellipsoidal altitude [m]), status
    FIX / GPS. position_std_m: per-axis standard deviation [m] -> diagonal
    covariance (type DIAGONAL_KNOWN); None = covariance unknown."""
    msg = NavSatFix() if out is None else out
    ns_to_time(stamp_ns, msg.header.stamp)
    msg.header.frame_id = frame_id(FRAME_BASE_LINK, frame_prefix)
    msg.status.status = NavSatStatus.STATUS_FIX
    msg.status.service = NavSatStatus.SERVICE_GPS
    msg.latitude = point.lat_deg
    msg.longitude = point.lon_deg
    msg.altitude = point.alt_m
    if position_std_m is None:
        msg.position_covariance_type = NavSatFix.COVARIANCE_TYPE_UNKNOWN
    else:
        s2 = float(position_std_m) ** 2
        msg.position_covariance = np.diag([s2, s2, s2]).reshape(9)
        msg.position_covariance_type = NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN
    return msg


def navsat_fix_to_geopoint(msg: NavSatFix) -> GeoPoint:
    """sensor_msgs/NavSatFix -> GeoPoint (radians). Raises MessageRejected for a
    message without a fix ('range') or with non-finite / out-of-range values."""
    lat, lon, alt = msg.latitude, msg.longitude, msg.altitude
    if msg.status.status < NavSatStatus.STATUS_FIX:
        _reject('range', f'NavSatFix has no fix (status {msg.status.status})')
    if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt)):
        _reject('non_finite',
                f'latitude/longitude/altitude must be finite, got {lat}, {lon}, {alt}')
    if abs(lat) > 90.0:
        _reject('range', f'latitude must be in [-90, 90] deg, got {lat}')
    return GeoPoint.from_deg(lat, lon, alt)

"""quad_record.decode: the stack's messages in a recording, decoded (the first layer of
the analysis: decode -> metrics -> report and plots -> the ``analyze`` CLI).

``ROLE_TYPES`` names one vehicle's stack topics and their types; ``split_topic`` and
``choose_namespace`` find the vehicle; ``FastDecoder`` reads odom_ned, setpoint and
motor_speeds straight from their CDR bytes (quad_ros.cdr, with quad_ros.conversions'
validation, about 10x faster than rclpy), ``MessageDecoder`` through rclpy and
quad_ros.conversions (``analyze --exact-decoder``; same results). ``RefPoint`` is one
reference point of a setpoint horizon."""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Iterable

import numpy as np

from quad_core.frames import enu_to_ned
from quad_core.types import Setpoint, VehicleState
from quad_record.reader import RawMessage, RecordingError, import_message_type

#: Relative topic names of one vehicle's stack and the message type each must have.
ROLE_TYPES = {
    'odom_ned': 'nav_msgs/msg/Odometry',
    'setpoint': 'trajectory_msgs/msg/MultiDOFJointTrajectory',
    'motor_speeds': 'sensor_msgs/msg/JointState',
    'planned_path': 'nav_msgs/msg/Path',
    'clock': 'rosgraph_msgs/msg/Clock',
}
ROTOR_NAMES = ('rotor_0', 'rotor_1', 'rotor_2', 'rotor_3')

def split_topic(topic: str) -> tuple[str, str]:
    """'/quad1/odom_ned' -> ('/quad1', 'odom_ned'); 'odom_ned' -> ('', 'odom_ned')."""
    t = '/' + topic.strip('/')
    ns, _, base = t.rpartition('/')
    return ns, base


# ---------------------------------------------------------------------------
# decoding: rows of plain floats (the analysis works on batches of them)
# ---------------------------------------------------------------------------
#
# ODOM row (14): t_ns, p_ned_m (3), q_ned_frd [w, x, y, z] (4), v_frd_mps (3), omega_frd_radps (3)
# REF  row (18): p_ned_m (3), v_ned_mps (3), a_ned_mps2 (3), q_ned_frd_des [w, x, y, z] (4),
#                yaw_des_rad (flat output yaw), omega_frd_des_radps (3: feed-forward body
#                rates), thrust_des_n (feed-forward collective thrust, up along -z_FRD)
# MOTOR row (5): t_ns, rotor_0..3 [rad/s]
#
# Message layouts are quad_ros.conversions' (see its docstring); MessageDecoder decodes with
# it, FastDecoder reads the same fields straight from the CDR bytes and applies the same
# validation (so both accept and reject the same messages; test_analyze checks they agree).

@dataclass(frozen=True)
class RefPoint:
    """One reference point of a setpoint message.

    t_ns: sample time header.stamp + time_from_start [ns]; row: REF row (p_ned_m, v_ned_mps,
    a_ned_mps2, q_ned_frd_des [w, x, y, z], yaw_des_rad, omega_frd_des_radps, thrust_des_n);
    setpoint: the full core Setpoint
    (controller feed-forward) when decoded with :class:`MessageDecoder`, else None.
    """
    t_ns: int
    row: tuple
    setpoint: Setpoint | None = None


class MessageDecoder:
    """Exact decoding: rclpy.serialization.deserialize_message into the ROS message class
    (imported with quad_record.reader.import_message_type), then quad_ros.conversions.
    ``vehicle`` (VehicleParams) lets conversions recompute the setpoints' rotor speeds (NaN
    without one). Used by the controller-in-the-loop replay (it needs the full Setpoint) and
    as the reference FastDecoder is tested against."""

    def __init__(self, vehicle=None):
        from rclpy.serialization import deserialize_message

        from quad_ros import conversions
        self._deser = deserialize_message
        self.conv = conversions
        self.vehicle = vehicle
        self._cls: dict[str, type] = {}

    def cls(self, type_name: str):
        c = self._cls.get(type_name)
        if c is None:
            c = self._cls[type_name] = import_message_type(type_name)
        return c

    def msg(self, raw: RawMessage):
        return self._deser(raw.data, self.cls(raw.channel.schema_name))

    def _msg(self, data: bytes, type_name: str):
        return self._deser(data, self.cls(type_name))

    # -- typed access (message objects) ----------------------------------------
    def odom(self, msg) -> tuple[int, VehicleState]:
        """nav_msgs/Odometry map_ned -> base_link_frd -> (stamp ns, VehicleState with zero
        rotor speeds: Odometry has none). Raises conversions.MessageRejected (ValueError)."""
        return self.conv.time_to_ns(msg.header.stamp), self.conv.odometry_ned_to_state(msg)

    def setpoint(self, msg) -> tuple[int, list[RefPoint]]:
        """MultiDOFJointTrajectory horizon -> (header stamp ns, reference points in time
        order). Raises conversions.MessageRejected (ValueError)."""
        h = self.conv.trajectory_to_setpoints(msg, self.vehicle)
        pts = []
        for t_ns, sp in zip(h.times_ns, h.setpoints):
            f = sp.flat
            row = (*f.p_ned_m.tolist(), *f.v_ned_mps.tolist(), *f.a_ned_mps2.tolist(),
                   *np.asarray(sp.q_ned_frd_des, dtype=float).tolist(), float(f.yaw_rad),
                   *np.asarray(sp.omega_frd_des_radps, dtype=float).tolist(),
                   float(sp.thrust_n))
            pts.append(RefPoint(t_ns, row, sp))
        return h.stamp_ns, pts

    def motor_speeds(self, msg) -> tuple[int, np.ndarray]:
        """sensor_msgs/JointState rotor_0..3 -> (stamp ns, (4,) speeds [rad/s] in rotor order)."""
        return (self.conv.time_to_ns(msg.header.stamp),
                np.asarray(self.conv.joint_state_to_motor_command(msg).rotor_speeds_radps, dtype=float))

    # -- rows (the interface FlightAnalyzer uses, shared with FastDecoder) -------
    def odom_row(self, data: bytes) -> tuple:
        t, st = self.odom(self._msg(data, ROLE_TYPES['odom_ned']))
        return (t, *st.p_ned_m.tolist(), *st.q_ned_frd.tolist(), *st.v_frd_mps.tolist(),
                *st.omega_frd_radps.tolist())

    def setpoint_points(self, data: bytes) -> tuple[int, list[RefPoint]]:
        return self.setpoint(self._msg(data, ROLE_TYPES['setpoint']))

    def motor_row(self, data: bytes) -> tuple:
        t, w = self.motor_speeds(self._msg(data, ROLE_TYPES['motor_speeds']))
        return (t, *w.tolist())

    def clock_ns(self, data: bytes) -> int:
        return self.conv.time_to_ns(self._msg(data, ROLE_TYPES['clock']).clock)

    def plan_ned(self, data: bytes, max_points: int = 5000) -> np.ndarray:
        """nav_msgs/Path in ENU 'map' -> (N, 3) positions in NED [m], at most max_points
        (every k-th pose). Path is not a conversions type: the ENU -> NED map is
        quad_core.frames.enu_to_ned."""
        poses = self._msg(data, ROLE_TYPES['planned_path']).poses
        step = max(1, math.ceil(len(poses) / max_points))
        return np.array([enu_to_ned((ps.pose.position.x, ps.pose.position.y, ps.pose.position.z))
                         for ps in poses[::step]]).reshape(-1, 3)


class _Cdr:
    """Minimal reader of XCDR1 (plain CDR, as rmw_fastrtps writes ROS 2 messages) for
    nav_msgs/Path (the stack's other types: quad_ros.cdr): a 4-byte encapsulation header
    (byte 1 odd = little endian), then fields aligned to their size (max 8) relative to
    the end of that header. Reads are bounds-checked by struct."""
    __slots__ = ('b', 'o', 'e', 'u32', 'd7')
    _U32 = {'<': struct.Struct('<I'), '>': struct.Struct('>I')}
    _D7 = {'<': struct.Struct('<7d'), '>': struct.Struct('>7d')}

    def __init__(self, b: bytes, o: int = 4):
        if len(b) < 4 or b[0] != 0:
            raise ValueError('not a CDR payload (bad encapsulation header)')
        self.b = b
        self.o = o
        self.e = '<' if b[1] & 1 else '>'
        self.u32 = self._U32[self.e]
        self.d7 = self._D7[self.e]

    def uint32(self) -> int:
        self.o += -(self.o - 4) % 4
        (v,) = self.u32.unpack_from(self.b, self.o)
        self.o += 4
        return v


class FastDecoder:
    """Direct CDR -> row decoding of the stack types, no message objects (about 10x faster
    than deserialize_message + conversions): odometry, motor speeds, clock and setpoint
    horizons through quad_ros.cdr (the one definition of their byte layouts, validating
    exactly as quad_ros.conversions: it raises conversions.MessageRejected, a ValueError,
    for what the typed path rejects; FlightAnalyzer then lets the exact decoder decide and
    count the rejection), nav_msgs/Path here."""

    def __init__(self):
        from quad_ros import cdr
        from quad_ros import conversions as c
        self._cdr = cdr
        self._scalar_max = c.SCALAR_POINTS_MAX
        col = c.SETPOINT_COLUMNS
        rng = lambda k: list(range(col[k].start, col[k].stop))   # noqa: E731
        q = rng('q_ned_frd_des_xyzw')
        # REF row columns of a setpoint row; the attitude [w, x, y, z] (divided by its norm)
        self._ref_cols = (rng('p_ned_m') + rng('v_ned_mps') + rng('a_ned_mps2')
                          + [q[3], q[0], q[1], q[2]] + [col['yaw_rad']]
                          + rng('omega_frd_des_radps') + [col['thrust_n']])

    def odom_row(self, data: bytes) -> tuple:
        t, pose, twist, n = self._cdr.decode_odometry_ned_values(data)
        px, py, pz, qx, qy, qz, qw = pose
        return (t, px, py, pz, qw / n, qx / n, qy / n, qz / n, *twist)

    def setpoint_points(self, data: bytes) -> tuple[int, list[RefPoint]]:
        base, offsets, rows, norm = self._cdr.decode_trajectory_rows(data)
        cols = self._ref_cols
        if len(offsets) <= self._scalar_max:     # a few points: numpy's fixed costs dominate
            pts = []
            for o, r, n in zip(offsets, rows.tolist(), norm.tolist()):
                ref = [r[k] for k in cols]
                ref[9:13] = [x / n for x in ref[9:13]]
                pts.append(RefPoint(base + o, tuple(ref)))
            return base, pts
        ref = rows[:, cols]
        ref[:, 9:13] /= norm[:, None]
        return base, [RefPoint(base + o, tuple(r)) for o, r in zip(offsets, ref.tolist())]

    def motor_row(self, data: bytes) -> tuple:
        t, w = self._cdr.decode_motor_speeds(data)
        return (t, *w)

    def clock_ns(self, data: bytes) -> int:
        return self._cdr.decode_clock(data)

    @staticmethod
    def plan_ned(data: bytes, max_points: int = 5000) -> np.ndarray:
        c = _Cdr(data, 12)
        k = c.uint32()                  # header.frame_id (length includes the NUL)
        c.o += k
        n = c.uint32()
        step = max(1, math.ceil(n / max_points))
        d7 = c.d7
        out = []
        for i in range(n):
            c.uint32()
            c.uint32()                  # stamp sec, nanosec
            k = c.uint32()              # frame_id
            c.o += k
            c.o += -(c.o - 4) % 8
            pose = d7.unpack_from(data, c.o)
            c.o += 56
            if i % step == 0:
                out.append(enu_to_ned(pose[0:3]))
        return np.array(out, dtype=float).reshape(-1, 3)


# ---------------------------------------------------------------------------
# running statistics
# ---------------------------------------------------------------------------

def choose_namespace(channels: Iterable[str], wanted: str | None) -> str:
    """The vehicle namespace to analyse: ``wanted`` (normalised to '/ns' or ''), else the
    only namespace that has odom_ned (or setpoint / motor_speeds). Raises
    RecordingError('bad_option') when ambiguous or when ``wanted`` has no stack topic."""
    have: dict[str, set] = {}
    for t in channels:
        ns, base = split_topic(t)
        if base in ROLE_TYPES and base != 'clock':
            have.setdefault(ns, set()).add(base)
    if wanted is not None:
        w = '' if wanted.strip('/') == '' else '/' + wanted.strip('/')
        if w not in have:
            raise RecordingError('bad_option', w or '/', 'no stack topic (odom_ned, setpoint, '
                                 f'motor_speeds, plan) in this namespace; found: '
                                 f'{", ".join(sorted(k or "/" for k in have)) or "none"}')
        return w
    cands = sorted(ns for ns, s in have.items() if 'odom_ned' in s) or sorted(have)
    if len(cands) > 1:
        raise RecordingError('bad_option', 'recording', 'several vehicle namespaces '
                             f'({", ".join(c or "/" for c in cands)}): choose one with --namespace')
    return cands[0] if cands else ''

"""Flight analysis of a recording (``analyze`` CLI): one streaming pass, bounded memory.

Usage::

    analyze RUN.mcap                       # text summary on stdout
    analyze RUN_DIR --json                 # rosbag2 directory, JSON on stdout
    analyze RUN.mcap -o figs/              # + PNG figures and figs/index.html
    analyze A.mcap --compare B.mcap -o cmp/   # A vs B table and overlay plots

What is measured
----------------
* Per topic: message count, rate, largest gap and the number of gaps longer than twice the
  nominal period (the median positive interval), on the MCAP log time (the recorder's
  receive time: sim time when it ran with use_sim_time, else the wall clock; the report
  says which).
* Tracking, on the vehicle's ``odom_ned`` (nav_msgs/Odometry map_ned -> base_link_frd)
  against its ``setpoint`` (trajectory_msgs/MultiDOFJointTrajectory): position error
  e_p = p - p_ref (NED, m), velocity error e_v = R_ned_frd v_frd - v_ref (NED, m/s), attitude
  error angle(q_ned_frd, q_ned_frd_des) (rad) and yaw error wrap(yaw(q_ned_frd) - yaw_des)
  (rad, yaw_des = the setpoint's flat output yaw): RMS, max |.| and mean per axis and of
  the norm.
* Motor saturation: fraction of ``motor_speeds`` commands at the vehicle's rotor speed
  max / min (within ``--sat-tol`` of the range).
* Ground contacts and crashes from odometry (see :class:`GroundMonitor`).
* Real-time factor: sim time span (/clock) over wall time span (see :class:`TimingMonitor`).

Matching setpoints to odometry
------------------------------
Each setpoint message (a horizon, quad_ros.conversions encoding) contributes points at
``header.stamp + time_from_start`` (integer ns).
The reference timeline holds, for each time, the point of the newest message (by header
stamp) covering it: a message replaces the points of older messages from its first point on
(a new horizon supersedes the old plan's tail). For an odometry message stamped t:

1. ``exact``: a reference point at exactly t (lockstep simulation: the planner samples the
   trajectory at the odometry stamp) is used as is;
2. ``interp``: else, if points a < t < b exist with b - a <= 2 * tolerance, p, v, a, yaw are
   interpolated linearly and the quaternion normalised-linearly (short way round);
3. ``nearest``: else the nearest point within ``--match-tolerance`` (default 0.05 s);
4. otherwise the odometry sample counts as ``unmatched``.

An odometry sample is resolved once a setpoint message stamped at or after t has been read
(so later-arriving messages of the same time are used), or 1 s of stamps later, or at the end.
(The controller node instead takes the most recently *received* horizon covering t; in
lockstep both give the same point. ``replay --controller-in-the-loop`` uses the node's rule.)

Decoding: the stack messages are read straight from their CDR bytes (:class:`FastDecoder`
through quad_ros.cdr, about 10x faster than rclpy deserialization), with the validation of
quad_ros.conversions;
``--exact-decoder`` decodes with rclpy + quad_ros.conversions instead (same results).
Messages either decoder rejects are counted per topic and make the report partial.

Exit codes: 0 complete; 1 nothing could be analysed (bad path, not MCAP, empty, corrupt,
output dir exists...); 2 bad command line; 3 partial results (truncated recording, or stack
topics whose type cannot be decoded) — the report is still printed. Errors are one line on
stderr, never a traceback.
"""
from __future__ import annotations

import argparse
import bisect
import json
import math
import os
import struct
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from quad_core.frames import (enu_to_ned, quat_angles_between, quats_normalize,
                              quats_to_dcms, quats_to_yaw, wrap_angles)
from quad_core.types import Setpoint, VehicleState
from quad_record.reader import (ChannelInfo, Progress, RawMessage, Recording, RecordingError,
                                import_message_type)

JSON_SCHEMA = 'quad_flight.analysis/1'
JSON_COMPARE_SCHEMA = 'quad_flight.compare/1'

#: Relative topic names of one vehicle's stack and the message type each must have.
ROLE_TYPES = {
    'odom_ned': 'nav_msgs/msg/Odometry',
    'setpoint': 'trajectory_msgs/msg/MultiDOFJointTrajectory',
    'motor_speeds': 'sensor_msgs/msg/JointState',
    'planned_path': 'nav_msgs/msg/Path',
    'clock': 'rosgraph_msgs/msg/Clock',
}
ROTOR_NAMES = ('rotor_0', 'rotor_1', 'rotor_2', 'rotor_3')
_WALL_NS_MIN = 10 ** 17   # a time stamp above this (after 1973) is wall-clock time, not sim time

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_PARTIAL = 0, 1, 2, 3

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
# REF  row (14): p_ned_m (3), v_ned_mps (3), a_ned_mps2 (3), q_ned_frd_des [w, x, y, z] (4),
#                yaw_des_rad (flat output yaw)
# MOTOR row (5): t_ns, rotor_0..3 [rad/s]
#
# Message layouts are quad_ros.conversions' (see its docstring); MessageDecoder decodes with
# it, FastDecoder reads the same fields straight from the CDR bytes and applies the same
# validation (so both accept and reject the same messages; test_analyze checks they agree).

@dataclass(frozen=True)
class RefPoint:
    """One reference point of a setpoint message.

    t_ns: sample time header.stamp + time_from_start [ns]; row: REF row (p_ned_m, v_ned_mps,
    a_ned_mps2, q_ned_frd_des [w, x, y, z], yaw_des_rad); setpoint: the full core Setpoint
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
                   *np.asarray(sp.q_ned_frd_des, dtype=float).tolist(), float(f.yaw_rad))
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
                          + [q[3], q[0], q[1], q[2]] + [col['yaw_rad']])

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

class Decimator:
    """Keeps at most ``cap`` (roughly evenly spaced) rows of a series of unknown length:
    every ``stride``-th row; when full, every other kept row is dropped and the stride
    doubles. Memory O(cap)."""

    def __init__(self, cap: int = 4000):
        self.cap = cap
        self.stride = 1
        self._i = 0
        self.rows: list = []

    def add(self, row):
        if self._i % self.stride == 0:
            self.rows.append(row)
            if len(self.rows) >= self.cap:
                self.rows = self.rows[::2]
                self.stride *= 2
        self._i += 1

    def add_batch(self, A: np.ndarray):
        for r in A.tolist():
            self.add(r)

    def array(self, width: int) -> np.ndarray:
        return np.array(self.rows, dtype=float).reshape(-1, width)


class VectorStats:
    """Running RMS / max |.| / mean per component and of the Euclidean norm."""

    def __init__(self, n: int):
        self.n = 0
        self.s = np.zeros(n)
        self.s2 = np.zeros(n)
        self.maxabs = np.zeros(n)
        self.norm_s2 = 0.0
        self.norm_max = 0.0
        self.t_norm_max_ns: int | None = None

    def add(self, e: np.ndarray, t_ns: int):
        self.n += 1
        self.s += e
        self.s2 += e * e
        np.maximum(self.maxabs, np.abs(e), out=self.maxabs)
        n2 = float(e @ e)
        self.norm_s2 += n2
        if n2 > self.norm_max ** 2 or self.t_norm_max_ns is None:
            self.norm_max = math.sqrt(n2)
            self.t_norm_max_ns = t_ns

    def add_batch(self, E: np.ndarray, t_ns: list):
        """E: (N, n) rows of errors at integer stamps t_ns."""
        if not len(E):
            return
        self.n += len(E)
        self.s += E.sum(axis=0)
        E2 = E * E
        self.s2 += E2.sum(axis=0)
        np.maximum(self.maxabs, np.abs(E).max(axis=0), out=self.maxabs)
        n2 = E2.sum(axis=1)
        self.norm_s2 += float(n2.sum())
        k = int(np.argmax(n2))
        if self.t_norm_max_ns is None or n2[k] > self.norm_max ** 2:
            self.norm_max = math.sqrt(float(n2[k]))
            self.t_norm_max_ns = t_ns[k]


@dataclass(frozen=True)
class VectorErrorReport:
    """Error statistics of a 3-vector (NED axes x, y, z) in the unit of the field name."""
    n: int
    rms: list
    max_abs: list
    mean: list
    rms_norm: float
    max_norm: float
    t_max_norm_s: float | None

    @staticmethod
    def of(s: VectorStats) -> 'VectorErrorReport | None':
        if s.n == 0:
            return None
        return VectorErrorReport(s.n, (np.sqrt(s.s2 / s.n)).tolist(), s.maxabs.tolist(),
                                 (s.s / s.n).tolist(), math.sqrt(s.norm_s2 / s.n), s.norm_max,
                                 None if s.t_norm_max_ns is None else s.t_norm_max_ns * 1e-9)


@dataclass(frozen=True)
class ScalarErrorReport:
    n: int
    rms: float
    max_abs: float
    mean: float

    @staticmethod
    def of(s: VectorStats) -> 'ScalarErrorReport | None':
        if s.n == 0:
            return None
        return ScalarErrorReport(s.n, float(np.sqrt(s.s2[0] / s.n)), float(s.maxabs[0]),
                                 float(s.s[0] / s.n))


class IntervalStats:
    """Intervals between successive messages of one topic, in bounded memory: a log-spaced
    histogram (200 bins per decade, 1e-7 s .. 1e4 s) gives the median (nominal period,
    +-0.6 %); intervals longer than 1.5x the running median are also kept exactly (capped),
    so the count of gaps > 2x nominal is exact unless the rate changed a lot mid-run."""
    LO, DECADES, PER_DEC = -7.0, 11, 200

    def __init__(self):
        self.hist = np.zeros(self.DECADES * self.PER_DEC + 2, dtype=np.int64)
        # sum of the intervals in each bin, integer ns: the median of a regular topic is
        # then its exact period (a float sum gave 0.0019999999999999766 s for 2 ms, and every
        # exact 4 ms interval counted as a gap > 2x nominal)
        self.hist_sum_ns = np.zeros(len(self.hist), dtype=np.int64)
        self.n = 0
        self.max_gap_ns = 0
        self.long: list[int] = []
        self.long_overflow = False
        self._buf: list[int] = []
        self._median_est: float | None = None

    def add(self, dt_ns: int):
        self._buf.append(dt_ns)
        if len(self._buf) >= 4096:
            self._flush()

    def _bin(self, dt_s: np.ndarray) -> np.ndarray:
        with np.errstate(divide='ignore'):
            x = (np.log10(np.maximum(dt_s, 1e-12)) - self.LO) * self.PER_DEC
        return np.clip(np.floor(x).astype(np.int64) + 1, 0, len(self.hist) - 1)

    def _flush(self):
        if not self._buf:
            return
        a = np.array(self._buf, dtype=np.int64)
        self._buf = []
        self.n += len(a)
        self.max_gap_ns = max(self.max_gap_ns, int(a.max()))
        b = self._bin(a * 1e-9)
        np.add.at(self.hist, b, 1)
        np.add.at(self.hist_sum_ns, b, a)
        med = self._median_est if self._median_est is not None else float(np.median(a)) * 1e-9
        big = a[a * 1e-9 > 1.5 * med]
        if len(self.long) + len(big) > 100_000:
            self.long_overflow = True
        else:
            self.long.extend(big.tolist())
        self._median_est = self.median_s()

    def median_ns(self) -> int | None:
        """Median of the positive intervals [ns] (zero intervals: messages logged at the same
        time, e.g. a log clock coarser than the topic, do not define a period): the mean of
        the intervals in the histogram bin holding the median, rounded down to the ns (exact
        for a regular topic)."""
        h = self.hist[1:]
        tot = int(h.sum())
        if tot == 0:
            return None
        k = int(np.searchsorted(np.cumsum(h), (tot + 1) // 2)) + 1
        return int(self.hist_sum_ns[k]) // int(self.hist[k])

    def median_s(self) -> float | None:
        """median_ns in seconds."""
        m = self.median_ns()
        return None if m is None else m * 1e-9

    def finish(self) -> tuple[float | None, int]:
        """(nominal period s, gaps > 2x nominal)."""
        self._flush()
        med_ns = self.median_ns()
        if med_ns is None:
            return None, 0
        med = med_ns * 1e-9
        if self.long_overflow:   # irregular topic: count from the histogram instead
            edges = 10 ** (self.LO + (np.arange(len(self.hist)) - 1) / self.PER_DEC)
            return med, int(self.hist[1:][edges[1:] >= 2 * med].sum())
        return med, sum(1 for d in self.long if d > 2 * med_ns)


class TopicMonitor:
    def __init__(self, info: ChannelInfo):
        self.type = info.schema_name
        self.count = 0
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self.intervals = IntervalStats()
        self.bytes = 0

    def add(self, log_ns: int, nbytes: int):
        self.count += 1
        self.bytes += nbytes
        if self.last_ns is not None:
            # file order may be slightly out of log-time order: a negative interval counts 0
            self.intervals.add(max(0, log_ns - self.last_ns))
            self.last_ns = max(self.last_ns, log_ns)
        else:
            self.first_ns = self.last_ns = log_ns


@dataclass(frozen=True)
class TopicReport:
    """Per-topic statistics on the MCAP log time. rate_hz: (count - 1) / span;
    nominal_period_s: median interval; gaps_over_2x: intervals > 2 x nominal period."""
    type: str
    count: int
    bytes: int
    first_s: float | None
    last_s: float | None
    rate_hz: float | None
    nominal_period_s: float | None
    max_gap_s: float | None
    gaps_over_2x: int


# ---------------------------------------------------------------------------
# tracking
# ---------------------------------------------------------------------------

class SetpointTimeline:
    """Reference points by time (see the module docstring for the matching rules).

    Memory is bounded by :meth:`prune` (points older than the oldest unresolved odometry
    minus the tolerances are dropped, keeping one before)."""

    def __init__(self, tolerance_ns: int):
        self.tol = int(tolerance_ns)
        self.times: list[int] = []
        self.points: list[RefPoint] = []
        self.latest_stamp_ns: int | None = None

    def add(self, stamp: int, pts: list[RefPoint]):
        if not pts:
            return
        if self.latest_stamp_ns is None or stamp >= self.latest_stamp_ns:
            # newer message: its points replace the older plan from its first point on
            k = bisect.bisect_left(self.times, pts[0].t_ns)
            if k < len(self.times):
                del self.times[k:], self.points[k:]
            for p in pts:
                if self.times and p.t_ns <= self.times[-1]:
                    continue   # duplicate time inside one message: first wins
                self.times.append(p.t_ns)
                self.points.append(p)
            self.latest_stamp_ns = stamp
        else:
            # late, older message: fill only times nobody covers
            for p in pts:
                k = bisect.bisect_left(self.times, p.t_ns)
                if k < len(self.times) and self.times[k] == p.t_ns:
                    continue
                self.times.insert(k, p.t_ns)
                self.points.insert(k, p)

    def lookup(self, t: int, mode: str = 'match') -> tuple[RefPoint | None, str]:
        """Reference at t [ns] -> (point or None, 'exact' | 'interp' | 'nearest' | 'hold' |
        'unmatched'). mode 'match': exact, interp, nearest (module docstring); mode 'hold':
        exact, else the latest point before t within 1 s (what a node holding its last
        setpoint used)."""
        T = self.times
        k = bisect.bisect_left(T, t)
        if k < len(T) and T[k] == t:
            return self.points[k], 'exact'
        if mode == 'hold':
            if k > 0 and t - T[k - 1] <= 1_000_000_000:
                return self.points[k - 1], 'hold'
            return None, 'unmatched'
        if 0 < k < len(T) and T[k] - T[k - 1] <= 2 * self.tol:
            return _interp(self.points[k - 1], self.points[k], t), 'interp'
        best = None
        for j in (k - 1, k):
            if 0 <= j < len(T) and abs(T[j] - t) <= self.tol:
                if best is None or abs(T[j] - t) < abs(T[best] - t):
                    best = j
        if best is not None:
            return self.points[best], 'nearest'
        return None, 'unmatched'

    def prune(self, before_ns: int):
        k = bisect.bisect_left(self.times, before_ns - 2 * self.tol) - 1
        if k > 0:
            del self.times[:k], self.points[:k]


def _interp(a: RefPoint, b: RefPoint, t: int) -> RefPoint:
    """Linear interpolation of p, v, a; normalised linear interpolation of q (b's sign
    aligned to a's); yaw along the shorter arc (as the controller node interpolates)."""
    s = (t - a.t_ns) / (b.t_ns - a.t_ns)
    ra, rb = a.row, b.row
    sign = 1.0 if sum(ra[i] * rb[i] for i in range(9, 13)) >= 0 else -1.0
    row = [(1 - s) * ra[i] + s * rb[i] for i in range(9)]
    q = [(1 - s) * ra[i] + s * sign * rb[i] for i in range(9, 13)]
    n = math.sqrt(sum(x * x for x in q))
    d = (rb[13] - ra[13] + math.pi) % (2 * math.pi) - math.pi
    yaw = (ra[13] + s * d + math.pi) % (2 * math.pi) - math.pi
    return RefPoint(t, (*row, *(x / n for x in q), yaw), None)


class TrackingMonitor:
    """Pairs odometry rows with the reference timeline and accumulates the errors in
    batches (vectorised): e_p = p - p_ref, e_v = R_ned_frd v_frd - v_ref (NED), attitude
    angle(q, q_des), yaw wrap(yaw(q) - yaw_des) (yaw_des: the setpoint's flat output yaw)."""

    WAIT_NS = 1_000_000_000
    BATCH = 4096

    def __init__(self, tolerance_ns: int, series_cap: int = 4000):
        self.timeline = SetpointTimeline(tolerance_ns)
        self.pending: list[tuple] = []
        self._head = 0
        self.newest_odom_ns: int | None = None
        self.e_p = VectorStats(3)
        self.e_v = VectorStats(3)
        self.e_att = VectorStats(1)
        self.e_yaw = VectorStats(1)
        self.how = {'exact': 0, 'interp': 0, 'nearest': 0, 'unmatched': 0}
        self.series = Decimator(series_cap)      # t, e_p xyz, |e_v|, e_att, e_yaw
        self.ref_path = Decimator(series_cap)    # t, p_ref xyz
        self._odom_b: list[tuple] = []
        self._ref_b: list[tuple] = []

    def add_setpoint(self, stamp: int, pts: list[RefPoint]):
        self.timeline.add(stamp, pts)
        self._resolve(final=False)

    def add_odom(self, row: tuple):
        self.pending.append(row)
        t = row[0]
        if self.newest_odom_ns is None or t > self.newest_odom_ns:
            self.newest_odom_ns = t
        ls = self.timeline.latest_stamp_ns
        if ls is not None and ls >= t:
            self._resolve(final=False)
        elif t - self.pending[self._head][0] > self.WAIT_NS or len(self.pending) - self._head > 200_000:
            self._resolve(final=False)

    def _ready(self, t: int) -> bool:
        ls = self.timeline.latest_stamp_ns
        return ((ls is not None and ls >= t) or self.newest_odom_ns - t > self.WAIT_NS
                or len(self.pending) - self._head > 200_000)

    def _resolve(self, final: bool):
        P = self.pending
        i = start = self._head
        t = None
        lookup = self.timeline.lookup
        how = self.how
        while i < len(P) and (final or self._ready(P[i][0])):
            row = P[i]
            t = row[0]
            ref, h = lookup(t)
            how[h] += 1
            if ref is not None:
                self._odom_b.append(row)
                self._ref_b.append(ref.row)
            i += 1
        if i > start:
            self._head = i
            if i > 1024 or i == len(P):
                del P[:i]
                self._head = 0
            oldest = P[self._head][0] if self._head < len(P) else t
            self.timeline.prune(oldest)
            if len(self._odom_b) >= self.BATCH:
                self._flush()

    def _flush(self):
        if not self._odom_b:
            return
        O = np.array(self._odom_b, dtype=float)
        Rf = np.array(self._ref_b, dtype=float)
        t_ns = [r[0] for r in self._odom_b]
        self._odom_b, self._ref_b = [], []
        q = quats_normalize(O[:, 4:8])
        qd = quats_normalize(Rf[:, 9:13])
        R = quats_to_dcms(q)
        v_ned = np.einsum('nij,nj->ni', R, O[:, 8:11])
        e_p = O[:, 1:4] - Rf[:, 0:3]
        e_v = v_ned - Rf[:, 3:6]
        e_att = quat_angles_between(q, qd)
        e_yaw = wrap_angles(quats_to_yaw(q) - Rf[:, 13])
        self.e_p.add_batch(e_p, t_ns)
        self.e_v.add_batch(e_v, t_ns)
        self.e_att.add_batch(e_att[:, None], t_ns)
        self.e_yaw.add_batch(e_yaw[:, None], t_ns)
        ts = O[:, 0] * 1e-9
        ev_n = np.linalg.norm(e_v, axis=1)
        self.series.add_batch(np.column_stack([ts, e_p, ev_n, e_att, e_yaw]))
        self.ref_path.add_batch(np.column_stack([ts, Rf[:, 0:3]]))

    def finish(self):
        self._resolve(final=True)
        self._flush()


@dataclass(frozen=True)
class TrackingReport:
    """Odometry - reference errors. position_error_m / velocity_error_mps: NED per axis;
    attitude_error_rad: rotation angle between actual and desired attitude; yaw_error_rad:
    wrap(yaw(q_ned_frd) - yaw_des) with yaw_des the flat output yaw of the setpoint.
    matched: counts per matching rule (exact/interp/nearest/unmatched)."""
    matched: dict
    match_tolerance_s: float
    position_error_m: VectorErrorReport | None
    velocity_error_mps: VectorErrorReport | None
    attitude_error_rad: ScalarErrorReport | None
    yaw_error_rad: ScalarErrorReport | None


# ---------------------------------------------------------------------------
# motors, ground, timing
# ---------------------------------------------------------------------------

class MotorMonitor:
    """Saturation of the commanded rotor speeds (rows t_ns, w0..w3 [rad/s], batched). A
    command is 'at max' when w >= w_max - tol*(w_max - w_min), 'at min' when
    w <= w_min + tol*(w_max - w_min). With ``infer=True`` w_max / w_min are the observed
    extremes, known only at the end: the counts then come from histograms (0.5 rad/s bins
    over 0..20000 rad/s) of each rotor's speed and of each command's largest / smallest
    speed, exact up to the bin width."""
    BIN = 0.5
    NBINS = 40000
    BATCH = 4096

    def __init__(self, w_min: float, w_max: float, tol: float, infer: bool = False,
                 series_cap: int = 4000):
        self.w_min, self.w_max, self.tol, self.infer = w_min, w_max, tol, infer
        self.n = 0
        self.at_max = np.zeros(4, dtype=np.int64)
        self.at_min = np.zeros(4, dtype=np.int64)
        self.any_sat = 0
        self.obs_max = np.full(4, -np.inf)
        self.obs_min = np.full(4, np.inf)
        self.s = np.zeros(4)
        self.series = Decimator(series_cap)
        self._b: list[tuple] = []
        if infer:
            # rows 0-3: rotors, 4: per-command max, 5: per-command min
            self.hist = np.zeros((6, self.NBINS), dtype=np.int64)

    def add(self, row: tuple):
        self._b.append(row)
        if len(self._b) >= self.BATCH:
            self._flush()

    def _flush(self):
        if not self._b:
            return
        M = np.array(self._b, dtype=float)
        self._b = []
        W = M[:, 1:5]
        self.n += len(W)
        self.s += W.sum(axis=0)
        np.maximum(self.obs_max, W.max(axis=0), out=self.obs_max)
        np.minimum(self.obs_min, W.min(axis=0), out=self.obs_min)
        self.series.add_batch(np.column_stack([M[:, 0] * 1e-9, W]))
        if self.infer:
            V = np.column_stack([W, W.max(axis=1), W.min(axis=1)])
            B = np.clip((V / self.BIN).astype(np.int64), 0, self.NBINS - 1)
            for k in range(6):
                self.hist[k] += np.bincount(B[:, k], minlength=self.NBINS)
            return
        band = self.tol * (self.w_max - self.w_min)
        mx = W >= self.w_max - band
        mn = W <= self.w_min + band
        self.at_max += mx.sum(axis=0)
        self.at_min += mn.sum(axis=0)
        self.any_sat += int(np.count_nonzero(mx.any(axis=1) | mn.any(axis=1)))

    def finish(self):
        self._flush()

    def inferred(self) -> tuple[float, float, list, list, float]:
        """(w_min, w_max, frac_at_max per rotor, frac_at_min per rotor, frac_any) from the
        histograms; a bin counts when its centre lies in the band."""
        w_max, w_min = float(self.obs_max.max()), float(self.obs_min.min())
        band = max(self.tol * (w_max - w_min), self.BIN)
        centre = (np.arange(self.NBINS) + 0.5) * self.BIN
        hi = centre >= w_max - band
        lo = centre <= w_min + band
        h = self.hist
        fmax = (h[:4, hi].sum(axis=1) / self.n).tolist()
        fmin = (h[:4, lo].sum(axis=1) / self.n).tolist()
        # a command with both a rotor at max and one at min is counted twice (range ~ 0 only)
        fany = min(1.0, (int(h[4, hi].sum()) + int(h[5, lo].sum())) / self.n)
        return w_min, w_max, fmax, fmin, fany


@dataclass(frozen=True)
class MotorReport:
    """Commanded rotor speeds [rad/s] (motor_speeds). frac_at_max / frac_at_min: per rotor,
    fraction of commands at the limit; frac_any_saturated: commands with any rotor at a
    limit. limits_source: vehicle name, 'option' or 'inferred'."""
    n: int
    rotor_speed_min_radps: float
    rotor_speed_max_radps: float
    limits_source: str
    frac_at_max: list | None
    frac_at_min: list | None
    frac_any_saturated: float | None
    observed_max_radps: list
    observed_min_radps: list
    mean_radps: list


class GroundMonitor:
    """Ground contacts from odometry (the simulator's ground plane is z_ned = 0 for the
    centre of mass). In contact while z_ned >= -contact_height_m. A touchdown is the first
    sample in contact after being airborne; its impact speed is the downward velocity
    v_ned.z at that sample (or at the last airborne sample, whichever is larger). A contact
    is a crash if the impact speed exceeds crash_speed_mps or the tilt (angle between body z
    and NED z) exceeds crash_tilt_rad at any sample of the contact."""

    def __init__(self, contact_height_m: float, crash_speed_mps: float, crash_tilt_rad: float,
                 max_events: int = 100):
        self.h, self.v_crash, self.tilt_crash = contact_height_m, crash_speed_mps, crash_tilt_rad
        self.max_events = max_events
        self.events: list[dict] = []
        self.n_touchdowns = 0
        self.n_crashes = 0
        self.started_on_ground: bool | None = None
        self._in_contact = False
        self._cur: dict | None = None
        self._last_vz = 0.0
        self._last_t: int | None = None
        self.ground_ns = 0
        self.min_z = math.inf

    def add_rows(self, O: np.ndarray, t_ns: list):
        """A batch of ODOM rows (float array) with their integer stamps."""
        if not len(O):
            return
        q = quats_normalize(O[:, 4:8])
        R = quats_to_dcms(q)
        vz = np.einsum('nj,nj->n', R[:, 2, :], O[:, 8:11])
        tilt = np.arccos(np.clip(R[:, 2, 2], -1.0, 1.0))
        z = O[:, 3]
        self.min_z = min(self.min_z, float(z.min()))
        for t, zi, vi, ti in zip(t_ns, z.tolist(), vz.tolist(), tilt.tolist()):
            self.add(t, zi, vi, ti)

    def add(self, t: int, z_ned: float, vz_ned: float, tilt: float):
        """One sample: stamp [ns], z_ned [m], downward velocity v_ned.z [m/s], tilt [rad]."""
        self.min_z = min(self.min_z, z_ned)
        contact = z_ned >= -self.h
        if self._last_t is not None and t > self._last_t and contact and self._in_contact:
            self.ground_ns += t - self._last_t
        if self.started_on_ground is None:
            self.started_on_ground = contact
            self._in_contact = contact
            if contact:
                self._cur = {'t_s': t * 1e-9, 'impact_speed_mps': 0.0, 'max_tilt_rad': tilt,
                             'initial': True}
        elif contact and not self._in_contact:
            self._in_contact = True
            self.n_touchdowns += 1
            self._cur = {'t_s': t * 1e-9, 'impact_speed_mps': max(vz_ned, self._last_vz),
                         'max_tilt_rad': tilt, 'initial': False}
        elif not contact and self._in_contact:
            self._close(t)
        if self._in_contact and self._cur is not None and tilt > self._cur['max_tilt_rad']:
            self._cur['max_tilt_rad'] = tilt
        self._last_vz = vz_ned
        self._last_t = t

    def _close(self, t_end: int | None):
        c = self._cur
        self._in_contact = False
        self._cur = None
        if c is None:
            return
        c['end_s'] = None if t_end is None else t_end * 1e-9
        c['crash'] = bool(c['impact_speed_mps'] > self.v_crash or c['max_tilt_rad'] > self.tilt_crash)
        if c['crash']:
            self.n_crashes += 1
        if (not c['initial'] or c['crash']) and len(self.events) < self.max_events:
            self.events.append(c)

    def finish(self):
        if self._in_contact:
            self._close(None)


@dataclass(frozen=True)
class GroundReport:
    """contact_height_m: contact when z_ned >= -contact_height_m; touchdowns: airborne ->
    contact transitions; crashes: contacts (incl. the initial one) with impact speed >
    crash_speed_mps or tilt > crash_tilt_rad; events: up to 100 contacts (t_s, end_s,
    impact_speed_mps, max_tilt_rad, crash, initial)."""
    contact_height_m: float
    crash_speed_mps: float
    crash_tilt_rad: float
    started_on_ground: bool | None
    touchdowns: int
    crashes: int
    ground_time_s: float
    min_z_ned_m: float | None
    events: list


class TimingMonitor:
    """Real-time factor = sim-time span / wall-time span between the first and last /clock
    message: sim time from the Clock message content, wall time from whichever MCAP time of
    those messages (publish_time: sender time; log_time: recorder receive time) is on the
    wall clock (> 1973 in ns), preferring publish_time. Without /clock the odom_ned header
    stamps (and their messages' MCAP times) are used the same way. If the sim clock itself
    is wall time (no simulation clock) the factor is not reported."""

    def __init__(self):
        self.clock: list = [None, None, 0]    # first (sim, log, pub), last, count
        self.odom: list = [None, None, 0]

    @staticmethod
    def _add(acc, sim_ns: int, log_ns: int, pub_ns: int):
        rec = (sim_ns, log_ns, pub_ns)
        if acc[0] is None:
            acc[0] = rec
        acc[1] = rec
        acc[2] += 1

    def add_clock(self, clock_ns: int, log_ns: int, pub_ns: int):
        self._add(self.clock, clock_ns, log_ns, pub_ns)

    def add_odom(self, stamp_ns: int, log_ns: int, pub_ns: int):
        self._add(self.odom, stamp_ns, log_ns, pub_ns)

    def report(self) -> 'TimingReport':
        for acc, source in ((self.clock, 'clock'), (self.odom, 'odom_ned stamps')):
            first, last, n = acc
            if n < 2:
                continue
            sim = (last[0] - first[0]) * 1e-9
            wall, src = None, None
            for idx, name in ((2, 'publish_time'), (1, 'log_time')):
                if (first[idx] > _WALL_NS_MIN and first[0] < _WALL_NS_MIN
                        and last[idx] > first[idx]):
                    wall, src = (last[idx] - first[idx]) * 1e-9, name
                    break
            return TimingReport(source, sim, wall, src, sim / wall if wall else None)
        return TimingReport(None, None, None, None, None)


@dataclass(frozen=True)
class TimingReport:
    """sim_span_s: simulated time covered; wall_span_s: wall time it took (from wall_source);
    real_time_factor: sim / wall (None when unknown)."""
    sim_source: str | None
    sim_span_s: float | None
    wall_span_s: float | None
    wall_source: str | None
    real_time_factor: float | None


# ---------------------------------------------------------------------------
# the analysis
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class AnalysisOptions:
    """vehicle: name/path for quad_core.vehicle.load_vehicle, or 'infer' (rotor limits
    from the data); rotor_min/max_radps override the vehicle's; sat_tol: saturation band
    as a fraction of the speed range; match_tolerance_s: setpoint matching tolerance;
    namespace: the vehicle namespace (None: the only one with odom_ned); fast_decode: decode
    the stack messages with FastDecoder (False: MessageDecoder, exact but ~10x slower)."""
    vehicle: str = 'crazyflie'
    rotor_min_radps: float | None = None
    rotor_max_radps: float | None = None
    sat_tol: float = 0.005
    match_tolerance_s: float = 0.05
    namespace: str | None = None
    contact_height_m: float = 0.01
    crash_speed_mps: float = 1.0
    crash_tilt_deg: float = 60.0
    series_cap: int = 4000
    progress: bool | None = None
    fast_decode: bool = True


@dataclass(frozen=True)
class FlightSeries:
    """Decimated series for the figures (NED, SI). Arrays with a time column first:
    odom (t, x, y, z), ref (t, x, y, z), errors (t, e_x, e_y, e_z, |e_v|, e_att, e_yaw),
    motors (t, w0..w3); plan (N, 3) NED positions of the last plan."""
    label: str
    odom: np.ndarray
    ref: np.ndarray
    errors: np.ndarray
    motors: np.ndarray
    plan: np.ndarray | None
    rotor_speed_max_radps: float
    rotor_speed_min_radps: float


@dataclass(frozen=True)
class AnalysisReport:
    """Everything ``analyze`` reports; :meth:`to_dict` gives the --json document.

    complete: False when ``problems`` is not empty (truncated recording, stack topics that
    could not be decoded): the numbers then cover only what was readable. ``warnings`` do
    not make a report partial (e.g. commands above the vehicle's max speed).
    log_time_is_wall: the MCAP log times are wall-clock times (else sim time).
    """
    recording: str
    namespace: str | None
    complete: bool
    problems: list
    warnings: list
    messages: int
    bytes: int
    log_time_is_wall: bool | None
    topics: dict
    tracking: TrackingReport | None
    motors: MotorReport | None
    ground: GroundReport | None
    timing: TimingReport
    vehicle: str
    series: FlightSeries | None = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict:
        d = {'schema': JSON_SCHEMA}
        for k in ('recording', 'namespace', 'complete', 'problems', 'warnings', 'messages', 'bytes',
                  'log_time_is_wall', 'vehicle'):
            d[k] = getattr(self, k)
        d['topics'] = {k: asdict(v) for k, v in self.topics.items()}
        for k in ('tracking', 'motors', 'ground', 'timing'):
            v = getattr(self, k)
            d[k] = None if v is None else asdict(v)
        return _jsonable(d)


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


class FlightAnalyzer:
    """Streaming analysis: feed RawMessage in (roughly) time order, then :meth:`report`.
    The namespace must be known before feeding (see :func:`choose_namespace`)."""

    ODOM_BATCH = 4096

    def __init__(self, opts: AnalysisOptions, namespace: str, label: str = ''):
        self.opts = opts
        self.ns = namespace
        self.label = label
        if opts.vehicle == 'infer':
            w_min, w_max, src, infer = 0.0, 1.0, 'inferred', True
        else:
            from quad_core.vehicle import load_vehicle
            veh = load_vehicle(opts.vehicle)
            w_min, w_max, src, infer = (veh.rotor_speed_min_radps, veh.rotor_speed_max_radps,
                                        veh.name, False)
        if opts.rotor_max_radps is not None or opts.rotor_min_radps is not None:
            w_max = opts.rotor_max_radps if opts.rotor_max_radps is not None else w_max
            w_min = opts.rotor_min_radps if opts.rotor_min_radps is not None else w_min
            src, infer = 'option', False
        self.vehicle_name = src if src in ('inferred', 'option') else opts.vehicle
        self.exact = MessageDecoder()
        self.fast = FastDecoder() if opts.fast_decode else None
        self.topics: dict[str, TopicMonitor] = {}
        self.tracking = TrackingMonitor(int(round(opts.match_tolerance_s * 1e9)), opts.series_cap)
        self.motors = MotorMonitor(w_min, w_max, opts.sat_tol, infer, opts.series_cap)
        self.motor_limits_source = src
        self.ground = GroundMonitor(opts.contact_height_m, opts.crash_speed_mps,
                                    math.radians(opts.crash_tilt_deg))
        self.timing = TimingMonitor()
        self.odom_path = Decimator(opts.series_cap)
        self._odom_b: list[tuple] = []
        self.plan: np.ndarray | None = None
        self._handlers: dict = {}
        self.undecodable: dict[str, str] = {}    # topic -> reason
        self.decode_errors: dict[str, int] = {}
        self.first_decode_error: dict[str, str] = {}
        self.fast_fallbacks = 0
        self.n = 0
        self.first_log_ns: int | None = None
        self.last_log_ns: int | None = None

    def _role(self, ch: ChannelInfo) -> str | None:
        ns, base = split_topic(ch.topic)
        role = None
        if base == 'clock' and ns in ('', self.ns):
            role = 'clock'
        elif ns == self.ns and base in ROLE_TYPES:
            role = base
        if role is not None:
            want = ROLE_TYPES[role]
            why = None
            if ch.message_encoding != 'cdr':
                why = f"message encoding '{ch.message_encoding}' (expected cdr)"
            elif ch.schema_name != want:
                why = f"type '{ch.schema_name or '<none>'}' (expected {want})"
            else:
                try:
                    self.exact.cls(want)
                except RecordingError as e:
                    why = e.detail
            if why:
                self.undecodable[ch.topic] = why
                role = None
        return role

    def _decoder(self, method: str):
        """The decode function for a row method: FastDecoder's, falling back to the exact
        decoder for a message it does not understand."""
        exact = getattr(self.exact, method)
        if self.fast is None:
            return exact
        fast = getattr(self.fast, method)

        def dec(data):
            try:
                return fast(data)
            except (ValueError, struct.error, UnicodeDecodeError, IndexError):
                self.fast_fallbacks += 1   # unexpected layout: the exact decoder decides
                return exact(data)
        return dec

    def _handler(self, role: str):
        """A function handling one RawMessage of the role (decode + feed the monitors)."""
        if role == 'odom_ned':
            dec = self._decoder('odom_row')
            buf = self._odom_b
            add = self.tracking.add_odom

            timing = self.timing.add_odom

            def h(m):
                row = dec(m.data)
                buf.append(row)
                if len(buf) >= self.ODOM_BATCH:
                    self._flush_odom()
                add(row)
                timing(row[0], m.log_time_ns, m.publish_time_ns)
        elif role == 'motor_speeds':
            dec = self._decoder('motor_row')
            add = self.motors.add

            def h(m):
                add(dec(m.data))
        elif role == 'setpoint':
            dec = self._decoder('setpoint_points')
            add = self.tracking.add_setpoint

            def h(m):
                add(*dec(m.data))
        elif role == 'clock':
            dec = self._decoder('clock_ns')
            add = self.timing.add_clock

            def h(m):
                add(dec(m.data), m.log_time_ns, m.publish_time_ns)
        else:  # planned_path
            dec = self._decoder('plan_ned')

            def h(m):
                self.plan = dec(m.data)
        return h

    def feed(self, m: RawMessage):
        self.n += 1
        topic = m.channel.topic
        log = m.log_time_ns
        tm = self.topics.get(topic)
        if tm is None:
            tm = self.topics[topic] = TopicMonitor(m.channel)
            role = self._role(m.channel)
            self._handlers[topic] = None if role is None else self._handler(role)
            if self.first_log_ns is None:
                self.first_log_ns = log
        tm.add(log, len(m.data))
        self.last_log_ns = log
        h = self._handlers[topic]
        if h is None:
            return
        try:
            h(m)
        except (ValueError, TypeError, AttributeError, IndexError, RuntimeError, struct.error) as e:
            # rclpy raises RMWError (a RuntimeError) for bytes that do not deserialize
            n = self.decode_errors.get(topic, 0)
            self.decode_errors[topic] = n + 1
            if n == 0:
                self.first_decode_error[topic] = f'{type(e).__name__}: {e}'

    def _flush_odom(self):
        if not self._odom_b:
            return
        rows = list(self._odom_b)
        self._odom_b.clear()      # same list object: the odom handler holds it
        O = np.array(rows, dtype=float)
        t_ns = [r[0] for r in rows]
        self.ground.add_rows(O, t_ns)
        self.odom_path.add_batch(np.column_stack([O[:, 0] * 1e-9, O[:, 1:4]]))

    def report(self, recording: Recording, problems: list[str]) -> AnalysisReport:
        self._flush_odom()
        self.tracking.finish()
        self.motors.finish()
        self.ground.finish()
        problems = list(problems)
        for topic, why in sorted(self.undecodable.items()):
            problems.append(f'{topic}: not analysed: {why}')
        for topic, n in sorted(self.decode_errors.items()):
            problems.append(f'{topic}: {n} message(s) could not be decoded (first: '
                            f'{self.first_decode_error[topic]})')
        warnings = []
        topics = {}
        for name, tm in sorted(self.topics.items()):
            nom, gaps = tm.intervals.finish()
            span = None if tm.count < 2 else (tm.last_ns - tm.first_ns) * 1e-9
            topics[name] = TopicReport(
                tm.type, tm.count, tm.bytes, _s(tm.first_ns), _s(tm.last_ns),
                (tm.count - 1) / span if span else None, nom,
                tm.intervals.max_gap_ns * 1e-9 if tm.count >= 2 else None, gaps)
        tr = self.tracking
        tracking = None
        if tr.timeline.latest_stamp_ns is not None:   # no setpoint at all: nothing to track
            tracking = TrackingReport(dict(tr.how), self.opts.match_tolerance_s,
                                      VectorErrorReport.of(tr.e_p), VectorErrorReport.of(tr.e_v),
                                      ScalarErrorReport.of(tr.e_att), ScalarErrorReport.of(tr.e_yaw))
        mm = self.motors
        motors = None
        if mm.n:
            if mm.infer:
                w_min, w_max, fmax, fmin, fany = mm.inferred()
            else:
                w_max, w_min = mm.w_max, mm.w_min
                fmax, fmin = (mm.at_max / mm.n).tolist(), (mm.at_min / mm.n).tolist()
                fany = mm.any_sat / mm.n
                if float(mm.obs_max.max()) > w_max * 1.001:
                    warnings.append(f'motor commands reach {float(mm.obs_max.max()):.0f} rad/s, '
                                    f'above the max {w_max:.0f} rad/s of vehicle '
                                    f"'{self.vehicle_name}': wrong --vehicle?")
            motors = MotorReport(mm.n, w_min, w_max, self.motor_limits_source, fmax, fmin, fany,
                                 mm.obs_max.tolist(), mm.obs_min.tolist(), (mm.s / mm.n).tolist())
        g = self.ground
        ground = None
        if g.started_on_ground is not None:
            ground = GroundReport(g.h, g.v_crash, g.tilt_crash, g.started_on_ground,
                                  g.n_touchdowns, g.n_crashes, g.ground_ns * 1e-9,
                                  g.min_z if math.isfinite(g.min_z) else None, list(g.events))
        timing = self.timing.report()
        if recording.truncation is not None:
            problems.insert(0, recording.truncation.describe())
        if tracking is not None and tracking.matched['unmatched'] and not any(
                tracking.matched[k] for k in ('exact', 'interp', 'nearest')):
            warnings.append('no odometry stamp matched a setpoint time (within '
                            f'{self.opts.match_tolerance_s} s): try --match-tolerance')
        w_lim = (mm.w_max, mm.w_min) if not mm.infer or not mm.n else (
            float(mm.obs_max.max()), float(mm.obs_min.min()))
        series = FlightSeries(self.label or str(recording.path), self.odom_path.array(4),
                              tr.ref_path.array(4), tr.series.array(7), mm.series.array(5),
                              self.plan, w_lim[0], w_lim[1])
        wall = None if self.first_log_ns is None else self.first_log_ns > _WALL_NS_MIN
        return AnalysisReport(str(recording.path), self.ns, not problems, problems, warnings,
                              self.n, recording.total_bytes, wall, topics, tracking, motors,
                              ground, timing, self.vehicle_name, series)


def _s(ns):
    return None if ns is None else ns * 1e-9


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


def analyze_recording(path, opts: AnalysisOptions = AnalysisOptions(), label: str = '',
                      on_message: Callable[[RawMessage], None] | None = None) -> AnalysisReport:
    """Analyse one recording in a single streaming pass. Raises RecordingError when nothing
    can be analysed; a truncated file gives a report with complete=False."""
    rec = Recording(path)
    channels = rec.scan_channels()
    if not channels:
        if rec.scan_truncation is not None:
            raise RecordingError('corrupt', path, f'truncated at byte {rec.scan_truncation.size}: '
                                 'nothing readable before the cut (no complete chunk/record)')
        raise RecordingError('empty', path, 'the recording holds no topic')
    ns = choose_namespace(channels, opts.namespace)
    an = FlightAnalyzer(opts, ns, label)
    prog = Progress(rec.total_bytes, 'analyze', opts.progress)
    try:
        for i, m in enumerate(rec.messages()):
            an.feed(m)
            if on_message is not None:
                on_message(m)
            if (i & 1023) == 0:
                prog.update(rec.bytes_read)
    finally:
        prog.close(rec.bytes_read)
    if rec.truncation is not None and an.n == 0:
        raise RecordingError('corrupt', path, f'truncated at byte {rec.truncation.size}: no '
                             'complete message before the cut')
    return an.report(rec, [])


# ---------------------------------------------------------------------------
# text output
# ---------------------------------------------------------------------------

def _f(x, fmt='{:.4g}'):
    if x is None:
        return '-'
    if isinstance(x, (list, tuple)):
        return '[' + ', '.join(_f(v, fmt) for v in x) + ']'
    return fmt.format(x)


def format_report(r: AnalysisReport) -> str:
    base = {True: 'wall clock', False: 'sim time', None: '-'}[r.log_time_is_wall]
    L = [f'recording: {r.recording}' + ('' if r.complete else '  (PARTIAL)'),
         f'namespace: {r.namespace or "/"}   messages: {r.messages}   bytes: {r.bytes}   '
         f'log time: {base}']
    for p in r.problems:
        L.append(f'  ! {p}')
    for w in r.warnings:
        L.append(f'  warning: {w}')
    L.append('')
    L.append(f'{"topic":32s} {"type":42s} {"count":>7s} {"rate Hz":>9s} {"max gap s":>10s} {"gaps>2T":>7s}')
    for name, t in r.topics.items():
        L.append(f'{name:32s} {t.type:42s} {t.count:7d} {_f(t.rate_hz, "{:9.2f}"):>9s} '
                 f'{_f(t.max_gap_s, "{:10.4f}"):>10s} {t.gaps_over_2x:7d}')
    L.append('')
    tr = r.tracking
    if tr is None:
        L.append('tracking: no odom_ned / setpoint pairs')
    else:
        m = tr.matched
        L.append(f'tracking (match tolerance {tr.match_tolerance_s} s): exact {m["exact"]}, '
                 f'interp {m["interp"]}, nearest {m["nearest"]}, unmatched {m["unmatched"]}')
        for name, e in (('position error [m]', tr.position_error_m),
                        ('velocity error [m/s]', tr.velocity_error_mps)):
            if e is not None:
                L.append(f'  {name:22s} RMS x,y,z {_f(e.rms)}  max|.| {_f(e.max_abs)}  '
                         f'mean {_f(e.mean)}  RMS norm {_f(e.rms_norm)}  max norm {_f(e.max_norm)}'
                         f' at t={_f(e.t_max_norm_s, "{:.3f}")} s')
        for name, e in (('attitude error [rad]', tr.attitude_error_rad),
                        ('yaw error [rad]', tr.yaw_error_rad)):
            if e is not None:
                L.append(f'  {name:22s} RMS {_f(e.rms)}  max|.| {_f(e.max_abs)}  mean {_f(e.mean)}')
    mo = r.motors
    if mo is not None:
        L.append(f'motors: {mo.n} commands, limits [{mo.rotor_speed_min_radps:.0f}, '
                 f'{mo.rotor_speed_max_radps:.0f}] rad/s ({mo.limits_source})')
        L.append(f'  at max {_f(mo.frac_at_max, "{:.3f}")}  at min {_f(mo.frac_at_min, "{:.3f}")}  '
                 f'any saturated {mo.frac_any_saturated:.3f}')
        L.append(f'  observed max {_f(mo.observed_max_radps, "{:.0f}")}  min '
                 f'{_f(mo.observed_min_radps, "{:.0f}")}  mean {_f(mo.mean_radps, "{:.0f}")}')
    g = r.ground
    if g is not None:
        L.append(f'ground: started on ground {g.started_on_ground}, touchdowns {g.touchdowns}, '
                 f'crashes {g.crashes}, time on ground {g.ground_time_s:.2f} s, '
                 f'min z_ned {_f(g.min_z_ned_m, "{:.3f}")} m')
        for e in g.events[:10]:
            L.append(f'  t={e["t_s"]:.3f} s impact {e["impact_speed_mps"]:.2f} m/s tilt '
                     f'{math.degrees(e["max_tilt_rad"]):.1f} deg{"  CRASH" if e["crash"] else ""}')
    tm = r.timing
    L.append(f'timing: sim span {_f(tm.sim_span_s, "{:.3f}")} s ({tm.sim_source or "-"}), wall span '
             f'{_f(tm.wall_span_s, "{:.3f}")} s ({tm.wall_source or "-"}), real-time factor '
             f'{_f(tm.real_time_factor, "{:.3f}")}')
    return '\n'.join(L)


#: Metrics of the compare table: (label, getter).
COMPARE_METRICS: list[tuple[str, Callable]] = [
    ('messages', lambda r: r.messages),
    ('pos RMS norm [m]', lambda r: r.tracking and r.tracking.position_error_m and r.tracking.position_error_m.rms_norm),
    ('pos max norm [m]', lambda r: r.tracking and r.tracking.position_error_m and r.tracking.position_error_m.max_norm),
    ('vel RMS norm [m/s]', lambda r: r.tracking and r.tracking.velocity_error_mps and r.tracking.velocity_error_mps.rms_norm),
    ('att RMS [rad]', lambda r: r.tracking and r.tracking.attitude_error_rad and r.tracking.attitude_error_rad.rms),
    ('att max [rad]', lambda r: r.tracking and r.tracking.attitude_error_rad and r.tracking.attitude_error_rad.max_abs),
    ('yaw RMS [rad]', lambda r: r.tracking and r.tracking.yaw_error_rad and r.tracking.yaw_error_rad.rms),
    ('motor any saturated', lambda r: r.motors and r.motors.frac_any_saturated),
    ('touchdowns', lambda r: r.ground and r.ground.touchdowns),
    ('crashes', lambda r: r.ground and r.ground.crashes),
    ('sim span [s]', lambda r: r.timing.sim_span_s),
    ('real-time factor', lambda r: r.timing.real_time_factor),
]


def compare_rows(a: AnalysisReport, b: AnalysisReport) -> list[tuple[str, object, object, object]]:
    rows = []
    for name, get in COMPARE_METRICS:
        va, vb = get(a), get(b)
        va = None if va is False else va
        vb = None if vb is False else vb
        d = vb - va if isinstance(va, (int, float)) and isinstance(vb, (int, float)) else None
        rows.append((name, va, vb, d))
    return rows


def format_compare(a: AnalysisReport, b: AnalysisReport) -> str:
    L = [f'A: {a.recording}' + ('' if a.complete else '  (PARTIAL)'),
         f'B: {b.recording}' + ('' if b.complete else '  (PARTIAL)')]
    for p in a.problems:
        L.append(f'  ! A: {p}')
    for p in b.problems:
        L.append(f'  ! B: {p}')
    L.append(f'{"metric":24s} {"A":>12s} {"B":>12s} {"B - A":>12s}')
    for name, va, vb, d in compare_rows(a, b):
        L.append(f'{name:24s} {_f(va):>12s} {_f(vb):>12s} {_f(d):>12s}')
    return '\n'.join(L)


# ---------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------

def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='analyze', description=__doc__.split('\n\n')[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog='Exit codes: 0 complete, 1 error, 2 usage, 3 partial results.')
    p.add_argument('recording', help='MCAP file or rosbag2 directory (metadata.yaml + *.mcap)')
    p.add_argument('--compare', metavar='B', help='second recording: A vs B table and overlays')
    p.add_argument('--json', action='store_true', help='print the report as JSON (schema '
                   f'{JSON_SCHEMA}; with --compare {JSON_COMPARE_SCHEMA})')
    p.add_argument('-o', '--out', metavar='DIR', help='write PNG figures and index.html into DIR '
                   '(must not exist, unless --overwrite)')
    p.add_argument('--overwrite', action='store_true', help='allow an existing --out directory '
                   '(its figure files are replaced, nothing else is touched)')
    p.add_argument('--namespace', help='vehicle namespace (default: the only one in the recording)')
    p.add_argument('--vehicle', default='crazyflie', help="vehicle name or YAML for the rotor "
                   "speed limits (default crazyflie); 'infer' = observed extremes")
    p.add_argument('--rotor-max', type=float, metavar='RADPS', help='override rotor speed max [rad/s]')
    p.add_argument('--rotor-min', type=float, metavar='RADPS', help='override rotor speed min [rad/s]')
    p.add_argument('--sat-tol', type=float, default=0.005, help='saturation band, fraction of '
                   'the speed range (default 0.005)')
    p.add_argument('--match-tolerance', type=float, default=0.05, metavar='S',
                   help='setpoint/odometry matching tolerance [s] (default 0.05)')
    p.add_argument('--contact-height', type=float, default=0.01, metavar='M',
                   help='ground contact when z_ned >= -M (default 0.01)')
    p.add_argument('--crash-speed', type=float, default=1.0, metavar='MPS',
                   help='touchdown speed above which a contact is a crash (default 1.0)')
    p.add_argument('--crash-tilt', type=float, default=60.0, metavar='DEG',
                   help='tilt on the ground above which a contact is a crash (default 60)')
    p.add_argument('--progress', action='store_true', default=None,
                   help='progress bar on stderr even when it is not a terminal')
    p.add_argument('--exact-decoder', action='store_true',
                   help='decode with rclpy + quad_ros.conversions (slower) instead of the fast decoder')
    return p


def _opts(a) -> AnalysisOptions:
    for name in ('sat_tol', 'match_tolerance', 'contact_height', 'crash_speed', 'crash_tilt'):
        v = getattr(a, name)
        if not (math.isfinite(v) and v >= 0):
            raise RecordingError('bad_option', '--' + name.replace('_', '-'), f'must be >= 0, got {v}')
    return AnalysisOptions(a.vehicle, a.rotor_min, a.rotor_max, a.sat_tol, a.match_tolerance,
                           a.namespace, a.contact_height, a.crash_speed, a.crash_tilt,
                           progress=a.progress, fast_decode=not a.exact_decoder)


def _check_out(out: str | None, overwrite: bool):
    if out is None:
        return
    p = Path(out)
    if p.exists() and not overwrite:
        raise RecordingError('bad_option', p, 'output directory exists (use --overwrite or another -o)')
    if p.exists() and not p.is_dir():
        raise RecordingError('bad_option', p, 'exists and is not a directory')


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        from quad_core.vehicle import VehicleConfigError
        try:
            opts = _opts(args)
            _check_out(args.out, args.overwrite)
            a = analyze_recording(args.recording, opts, label='A' if args.compare else '')
            b = analyze_recording(args.compare, opts, label='B') if args.compare else None
        except VehicleConfigError as e:
            raise RecordingError('bad_option', '--vehicle', str(e)) from None
        if b is None:
            text = json.dumps(a.to_dict(), indent=2) if args.json else format_report(a)
        elif args.json:
            doc = {'schema': JSON_COMPARE_SCHEMA, 'a': a.to_dict(), 'b': b.to_dict(),
                   'diff': {n: d for n, _, _, d in compare_rows(a, b)}}
            text = json.dumps(_jsonable(doc), indent=2)
        else:
            text = format_compare(a, b)
        try:
            print(text)
            sys.stdout.flush()
        except BrokenPipeError:
            # stdout closed early (| head): not an error; the figures are still written
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        if args.out:
            from quad_record import plots
            try:
                if b is None:
                    plots.write_report_figures(a, args.out, overwrite=args.overwrite)
                else:
                    plots.write_compare_figures(a, b, args.out, overwrite=args.overwrite)
            except OSError as e:
                raise RecordingError('bad_option', args.out, f'cannot write figures ({e.strerror or e})') from None
    except RecordingError as e:
        print(f'analyze: error: {e}', file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print('analyze: interrupted', file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001  last resort: one line, never a traceback
        if os.environ.get('QUAD_DEBUG'):
            raise
        print(f'analyze: error: unexpected {type(e).__name__}: {e} (QUAD_DEBUG=1 shows the traceback)',
              file=sys.stderr)
        return EXIT_ERROR
    problems = [('A: ' if b else '') + p for p in a.problems] + ([f'B: {p}' for p in b.problems] if b else [])
    if problems:
        more = f' (+{len(problems) - 1} more, see the report)' if len(problems) > 1 else ''
        print(f'analyze: warning: partial results: {problems[0]}{more}', file=sys.stderr)
        return EXIT_PARTIAL
    return EXIT_OK


if __name__ == '__main__':
    sys.exit(main())

"""quad_record.monitors: the analysis' monitors, each fed decoded messages one at a time
(bounded memory) and giving a frozen report: per-topic rates and gaps (TopicMonitor over
IntervalStats), tracking against the setpoint timeline (TrackingMonitor over
SetpointTimeline), motor saturation, ground contacts and crashes, timing (real-time
factor). quad_record.metrics runs them over a recording."""
from __future__ import annotations

import bisect
import math
import struct
from dataclasses import dataclass

import numpy as np

from quad_core.frames import (dcms_to_euler_zyx, quat_angles_between, quats_normalize,
                              quats_to_dcms, quats_to_yaw, wrap_angles)
from quad_record.decode import RefPoint
from quad_record.reader import ChannelInfo

#: A time stamp above this (after 1973) is wall-clock time, not sim time.
WALL_NS_MIN = 10 ** 17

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
    so the count of gaps (intervals > 1.5x nominal: at least one message missing on a
    periodic stream) is exact unless the rate changed a lot mid-run."""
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

    #: A stream is regular (periodic) when at least this fraction of its positive
    #: intervals lie within REGULAR_BAND of the median: only then is a gap defined.
    REGULAR_FRACTION, REGULAR_BAND = 0.9, 0.1

    def regular(self) -> bool:
        """Whether the topic is periodic (REGULAR_FRACTION of its intervals within
        +-REGULAR_BAND of the median). /rosout or parameter events are not: an interval of
        theirs twice the median is no lost message (a default flight's /rosout showed one
        'gap')."""
        self._flush()
        med_ns = self.median_ns()
        if med_ns is None:
            return False
        band = np.array([1 - self.REGULAR_BAND, 1 + self.REGULAR_BAND])
        lo, hi = self._bin(band * med_ns * 1e-9)
        return int(self.hist[lo:hi + 1].sum()) >= self.REGULAR_FRACTION * int(self.hist[1:].sum())

    def finish(self) -> tuple[float | None, int | None]:
        """(nominal period s, gaps: intervals > 1.5x nominal, i.e. at least one message
        missing; a 2x threshold missed a single lost message, whose interval is exactly
        2x); gaps None for a topic that is not :meth:`regular`."""
        self._flush()
        med_ns = self.median_ns()
        if med_ns is None:
            return None, 0
        med = med_ns * 1e-9
        if not self.regular():
            return med, None
        if self.long_overflow:   # irregular topic: count from the histogram instead
            edges = 10 ** (self.LO + (np.arange(len(self.hist)) - 1) / self.PER_DEC)
            return med, int(self.hist[1:][edges[1:] >= 1.5 * med].sum())
        return med, sum(1 for d in self.long if 2 * d > 3 * med_ns)


#: Types whose header stamp is a time origin (a trajectory or path starts there, its points
#: are offsets), not the time of the message: they are timed on log times.
ORIGIN_STAMPED = frozenset({'trajectory_msgs/msg/MultiDOFJointTrajectory',
                            'trajectory_msgs/msg/JointTrajectory', 'nav_msgs/msg/Path'})


def is_stamped(info: ChannelInfo) -> bool:
    """The channel's type starts with the time of its sample: rosgraph_msgs/Clock, or a
    first field of type std_msgs/Header (read from the schema text, ros2msg), except the
    types whose stamp is an origin (:data:`ORIGIN_STAMPED`)."""
    if info.schema_name == 'rosgraph_msgs/msg/Clock':
        return True
    if info.schema_encoding != 'ros2msg' or info.schema_name in ORIGIN_STAMPED:
        return False
    for line in bytes(info.schema_data).decode('utf-8', 'replace').splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        if line.startswith('='):        # the first nested definition: no field of our own
            return False
        return line.split()[0] in ('std_msgs/Header', 'std_msgs/msg/Header', 'Header')
    return False


def cdr_stamp_ns(data: bytes) -> int | None:
    """The leading builtin_interfaces/Time (int32 sec, uint32 nanosec) of a CDR message
    [ns]; None if too short or the nanoseconds are out of range."""
    if len(data) < 12:
        return None
    fmt = '<iI' if data[1] == 1 else '>iI'       # encapsulation: 0x0001 CDR_LE, 0x0000 CDR_BE
    sec, nsec = struct.unpack_from(fmt, data, 4)
    return sec * 1_000_000_000 + nsec if nsec < 1_000_000_000 else None


class TopicMonitor:
    """Count, bytes and intervals of one topic. A stamped topic (:func:`is_stamped`) is
    timed on its own stamps: the recorder's log time is the latest /clock at arrival, a tick
    late now and then, so log-time intervals of a perfectly regular stream jitter (issue 17:
    338 false gaps on /motor_speeds of a figure-8). A stamp equal to the newest one seen is
    a duplicate, an older one out of order: neither makes an interval. Other topics are
    timed on log times."""

    def __init__(self, info: ChannelInfo):
        self.type = info.schema_name
        self.stamped = is_stamped(info)
        self.count = 0
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self.intervals = IntervalStats()
        self.bytes = 0
        self.duplicates = 0
        self.out_of_order = 0
        self.unstamped = 0

    def add(self, log_ns: int, nbytes: int, data: bytes | None = None):
        self.count += 1
        self.bytes += nbytes
        t = log_ns
        if self.stamped:
            t = cdr_stamp_ns(data) if data is not None else None
            if t is None:
                self.unstamped += 1
                return
        if self.last_ns is None:
            self.first_ns = self.last_ns = t
        elif t > self.last_ns:
            self.intervals.add(t - self.last_ns)
            self.last_ns = t
        elif self.stamped:
            if t == self.last_ns:
                self.duplicates += 1
            else:
                self.out_of_order += 1
        else:
            # file order may be slightly out of log-time order: a negative interval counts 0
            self.intervals.add(0)


@dataclass(frozen=True)
class TopicReport:
    """Per-topic statistics on ``time_base``: 'stamp' (the messages' own header / clock
    stamps, for stamped types) or 'log' (the MCAP log time). first_s / last_s: the span;
    rate_hz: (distinct times - 1) / span; nominal_period_s: median interval; gaps:
    intervals > 1.5x the nominal period (at least one message missing), None for a topic
    that is not periodic (IntervalStats.regular: a gap is not defined there); duplicates:
    messages repeating the newest stamp; out_of_order: messages stamped before it."""
    type: str
    count: int
    bytes: int
    first_s: float | None
    last_s: float | None
    rate_hz: float | None
    nominal_period_s: float | None
    max_gap_s: float | None
    gaps: int | None
    time_base: str = 'log'
    duplicates: int = 0
    out_of_order: int = 0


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
    """Linear interpolation of p, v, a, the body rates and the thrust; normalised linear
    interpolation of q (b's sign aligned to a's); yaw along the shorter arc (as the
    controller node interpolates)."""
    s = (t - a.t_ns) / (b.t_ns - a.t_ns)
    ra, rb = a.row, b.row
    sign = 1.0 if sum(ra[i] * rb[i] for i in range(9, 13)) >= 0 else -1.0
    row = [(1 - s) * ra[i] + s * rb[i] for i in range(9)]
    q = [(1 - s) * ra[i] + s * sign * rb[i] for i in range(9, 13)]
    n = math.sqrt(sum(x * x for x in q))
    d = (rb[13] - ra[13] + math.pi) % (2 * math.pi) - math.pi
    yaw = (ra[13] + s * d + math.pi) % (2 * math.pi) - math.pi
    ff = [(1 - s) * ra[i] + s * rb[i] for i in range(14, len(ra))]
    return RefPoint(t, (*row, *(x / n for x in q), yaw, *ff), None)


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
        # t, roll pitch yaw (q_ned_frd), the same of q_ned_frd_des, omega_frd_radps,
        # omega_frd_des_radps (feed-forward), thrust_des_n (feed-forward)
        self.attitude = Decimator(series_cap)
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
        self.attitude.add_batch(np.column_stack([ts, dcms_to_euler_zyx(R),
                                                 dcms_to_euler_zyx(quats_to_dcms(qd)),
                                                 O[:, 11:14], Rf[:, 14:18]]))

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

    #: Distinct intervals between consecutive states kept (bounded memory).
    MAX_INTERVALS = 64

    def __init__(self):
        self.clock: list = [None, None, 0]    # first (sim, log, pub), last, count
        self.odom: list = [None, None, 0]
        # the states' coverage of sim time: distinct stamps, intervals between them
        self.states = 0
        self.prev_state_ns: int | None = None
        self.intervals: dict = {}             # interval [ns] -> how often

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
        prev = self.prev_state_ns
        if stamp_ns == prev:
            return                            # the same state again (a re-send)
        self.states += 1
        if prev is not None and stamp_ns > prev:
            d = stamp_ns - prev
            if d in self.intervals or len(self.intervals) < self.MAX_INTERVALS:
                self.intervals[d] = self.intervals.get(d, 0) + 1
        self.prev_state_ns = stamp_ns

    def _coverage(self) -> tuple:
        """(first state [s], last state [s], the state period [s]: the most common
        interval, states missing between first and last at that period)."""
        first, last, n = self.odom
        if n == 0:
            return None, None, None, None
        t0, t1 = first[0], last[0]
        if not self.intervals:
            return t0 * 1e-9, t1 * 1e-9, None, 0
        period = max(self.intervals.items(), key=lambda kv: (kv[1], -kv[0]))[0]
        expected = (t1 - t0) // period + 1 if t1 >= t0 else self.states
        return t0 * 1e-9, t1 * 1e-9, period * 1e-9, max(0, expected - self.states)

    def report(self) -> 'TimingReport':
        cov = self._coverage()
        for acc, source in ((self.clock, 'clock'), (self.odom, 'odom_ned stamps')):
            first, last, n = acc
            if n < 2:
                continue
            sim = (last[0] - first[0]) * 1e-9
            wall, src = None, None
            for idx, name in ((2, 'publish_time'), (1, 'log_time')):
                if (first[idx] > WALL_NS_MIN and first[0] < WALL_NS_MIN
                        and last[idx] > first[idx]):
                    wall, src = (last[idx] - first[idx]) * 1e-9, name
                    break
            return TimingReport(source, sim, wall, src, sim / wall if wall else None, *cov)
        return TimingReport(None, None, None, None, None, *cov)


@dataclass(frozen=True)
class TimingReport:
    """sim_span_s: simulated time covered; wall_span_s: wall time it took (from wall_source);
    real_time_factor: sim / wall (None when unknown). The states (odom_ned): first_state_s
    and last_state_s (sim time; a flight starts at 0, so first_state_s > 0 means the
    recording misses its start), state_period_s (the most common interval between
    distinct stamps) and states_missing (steps of that period between first and last
    with no state; a re-sent state counts once)."""
    sim_source: str | None
    sim_span_s: float | None
    wall_span_s: float | None
    wall_source: str | None
    real_time_factor: float | None
    first_state_s: float | None = None
    last_state_s: float | None = None
    state_period_s: float | None = None
    states_missing: int | None = None


# ---------------------------------------------------------------------------
# the analysis
# ---------------------------------------------------------------------------

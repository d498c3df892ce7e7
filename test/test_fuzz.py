"""Issue 9, bad input: thousands of hostile messages on every topic the nodes subscribe
to, interleaved with the stack's own traffic and with good goals, while the vehicle flies.

The graph: recorder, planner_node, controller_node and dynamics_node (lockstep, the
circle scenario made endless) as subprocesses on their own domain. This process runs a
probe (raw odom_ned and setpoint, /rosout) and a fuzzer on the same node which, paced by
the simulator (PER_STEP messages per simulator step), publishes a seeded random mix of
messages with exactly one defect each:

* motor_speeds -> dynamics_node: NaN / +-inf entries, negative speeds, 0..8 velocity
  entries, wrong / missing / duplicated rotor names (stamped with the current state, so
  only the validation stands between them and the vehicle), valid or huge (1e300 rad/s)
  speeds stamped far in the future ('future_stamp') or in the past (stale: ignored
  silently, by design, not counted);
* odom_ned -> controller and planner: NaN / inf in position, velocity, orientation or
  body rates, zero / non-unit / huge quaternions, unknown frame ids (current stamp);
* setpoint -> controller: the planner's latest horizon (12 points) with one defect:
  unknown frame, wrong joint names, empty or short per-point arrays, time_from_start not
  increasing, NaN / inf in a carried field, zero or non-unit attitude, negative thrust;
* goal_pose -> planner: NaN / inf, zero / non-unit quaternions, unknown frames, goals
  150 m, 1e6 m or 1e300 m away (outside the geofence); and a good goal half-way.
* /quad_flight/recorder_progress -> dynamics_node: reports without a recorder name, and
  reports (also under the real recorder's name) far behind the flight or at negative
  times, which must not stall the lockstep ('behind').

So the kind each node must count is known (quad_ros.conversions.REJECT_KINDS, plus the
simulator's 'future_stamp'). The fuzzer's messages are told apart from the stack's by
their exact serialized bytes (everything it published is kept).

Checks (on the recorder's MCAP file: a separate process with deep queues, so the probe
in this busy process is not the witness): no process exits, all exit 0 on SIGINT; every
message the stack published is finite; no simulator step is missed (stamps contiguous),
every state answered, no failsafe, hold or reset; the circle is tracked to the same
sub-millimetre error as without the fuzz and the good goal is reached; every rejection
kind is logged, throttled (quad_ros.common.RejectionCounter, 5 s per kind) and counted.
How counts are read: the nodes expose them only in that log line ('[n kind rejections
so far]', on /rosout); after the fuzz the test waits out the throttle period and sends
one more message of each kind, whose log line then carries the total.

Then two phases with *well-formed* but hostile messages (horizons stamped 100 s in the
past / future, one per step for 300 steps; two odometry messages stamped 3 s in the past
and 1e6 s in the future), which validation alone cannot reject: the flight must not be
disturbed: the controller and the planner hold an out-of-line stamp as a restart
candidate until the next state confirms it (quad_ros.timeline).

Runtime: ~60 s wall on 2 loaded cores (QUAD_FUZZ_N scales the number of messages).
"""
from __future__ import annotations

import copy
import math
import os
import random
import time
from collections import Counter, defaultdict

import numpy as np
import pytest

from quad_ros.recorder_gate import PROGRESS_TOPIC

from helpers_ros import (NS, REJECT_LOG_RE, World, cdr_stamp_ns, exe, imu_floats,
                         joint_state_floats, navsat_floats, node_argv, odometry_floats,
                         reliable)

SEED = 20240909
N_HOSTILE = int(os.environ.get('QUAD_FUZZ_N', '4000'))
SHARE = (('motor', 0.33), ('odom', 0.29), ('setpoint', 0.20), ('goal', 0.14), ('progress', 0.04))
PER_STEP = 2                     # hostile messages per simulator step (on average)
DT_NS = 2_000_000
THROTTLE_S = 5.0                 # quad_ros.common.RejectionCounter period
HOVER_RADPS = 1788.0
TRACK_RMS_M = 0.0046             # the controller issue's figure-8 bound (test_integration)
TRACK_MAX_M = 0.01
MIN_DELIVERED = 0.5              # see test_each_rejection_kind_is_logged_throttled_and_counted
GOAL_NED = np.array([0.3, 0.4, -1.2])
GOAL2_NED = np.array([-0.5, 0.2, -1.5])
RECORDED = ('/odom_ned', '/odom', '/imu', '/gps', '/clock', '/motor_speeds', '/setpoint',
            '/planned_path', '/goal_pose')


# ---------------------------------------------------------------------------
# hostile message builders: (message, [(node, input, kind), ...] expected counters)
# ---------------------------------------------------------------------------

def _bad_float(rng):
    return rng.choice([math.nan, math.inf, -math.inf])


def motor_message(rng, t_ns):
    from sensor_msgs.msg import JointState
    from quad_ros.conversions import ns_to_time
    m = JointState()
    m.name = ['rotor_0', 'rotor_1', 'rotor_2', 'rotor_3']
    vel = [HOVER_RADPS] * 4
    stamp = t_ns
    kind = rng.choice(['non_finite', 'negative_speed', 'size', 'names', 'future_stamp',
                       'stale'])
    if kind == 'non_finite':
        vel[rng.randrange(4)] = _bad_float(rng)
    elif kind == 'negative_speed':
        vel[rng.randrange(4)] = rng.choice([-1.0, -1e6, -1e-9])
    elif kind == 'size':
        vel = [HOVER_RADPS] * rng.choice([0, 1, 3, 5, 8])
    elif kind == 'names':
        m.name = rng.choice([['rotor_0', 'rotor_1', 'rotor_2'], ['a', 'b', 'c', 'd'],
                             ['rotor_0'] * 4, [], ['rotor_0', 'rotor_1', 'rotor_2', 'rotor_4'],
                             ['rotor_0', 'rotor_1', 'rotor_2', 'rotor_3', 'rotor_4']])
        vel = [HOVER_RADPS] * 4
    elif kind == 'future_stamp':
        vel = [rng.choice([HOVER_RADPS, 1e300])] * 4
        stamp = rng.choice([t_ns + 1000 * NS, (2 ** 31 - 1) * NS])
    else:                                  # stale: ignored by design, not counted
        vel = [rng.choice([0.0, 1e300])] * 4
        stamp = rng.choice([max(0, t_ns - DT_NS * rng.randint(1, 100)), -5 * NS])
    m.velocity = [float(v) for v in vel]
    ns_to_time(stamp, m.header.stamp)
    return m, ([] if kind == 'stale' else [('dynamics_node', 'motor_speeds', kind)])


_ODOM_FIELDS = [('pose.pose.position', 'xyz'), ('twist.twist.linear', 'xyz'),
                ('pose.pose.orientation', 'xyzw'), ('twist.twist.angular', 'xyz')]


def _attr(m, path):
    for p in path.split('.'):
        m = getattr(m, p)
    return m


def odom_message(rng, base):
    m = base                                   # a fresh copy: modified in place
    kind = rng.choice(['non_finite', 'quaternion', 'frame'])
    if kind == 'non_finite':
        path, comps = rng.choice(_ODOM_FIELDS)
        setattr(_attr(m, path), rng.choice(comps), _bad_float(rng))
    elif kind == 'quaternion':
        q = m.pose.pose.orientation
        f = rng.choice([0.0, 2.0, 0.5, 1.0 + 5e-3, 1e200])
        q.x, q.y, q.z, q.w = q.x * f, q.y * f, q.z * f, q.w * f
    else:
        if rng.random() < 0.5:
            m.header.frame_id = rng.choice(['map', 'world', '', 'map_ned_x', 'base_link_frd'])
        else:
            m.child_frame_id = rng.choice(['base_link', '', 'map_ned', 'base_link_frd_'])
    return m, [(n, 'odom_ned', kind) for n in ('controller', 'planner')]


def setpoint_message(rng, base):
    m = base                                   # a fresh copy: modified in place
    m.points = list(m.points[:rng.randint(2, 12)])     # small: cheap to send
    kind = rng.choice(['frame', 'names', 'size', 'time', 'non_finite', 'quaternion', 'range'])
    i = rng.randrange(len(m.points))
    pt = m.points[i]
    if kind == 'frame':
        m.header.frame_id = rng.choice(['map', 'world', '', 'base_link_frd'])
    elif kind == 'names':
        m.joint_names = rng.choice([['flat_derivatives', 'base_link_frd'], ['a', 'b'],
                                    ['base_link_frd']])
    elif kind == 'size':
        if rng.random() < 0.3:
            m.points = []
        else:
            which = rng.choice(['transforms', 'velocities', 'accelerations'])
            setattr(pt, which, list(getattr(pt, which))[:1])
    elif kind == 'time':
        j = max(1, i)
        m.points[j].time_from_start = copy.deepcopy(m.points[j - 1].time_from_start)
    elif kind == 'non_finite':
        field = rng.choice([('transforms', 0, 'translation'), ('transforms', 1, 'translation'),
                            ('velocities', 0, 'linear'), ('velocities', 0, 'angular'),
                            ('velocities', 1, 'linear'), ('velocities', 1, 'angular'),
                            ('accelerations', 0, 'linear'), ('accelerations', 0, 'angular'),
                            ('accelerations', 1, 'angular')])
        v = getattr(getattr(pt, field[0])[field[1]], field[2])
        setattr(v, rng.choice('xyz'), _bad_float(rng))
    elif kind == 'quaternion':
        q = pt.transforms[0].rotation
        f = rng.choice([0.0, 3.0, 0.9])
        q.x, q.y, q.z, q.w = q.x * f, q.y * f, q.z * f, q.w * f
    else:
        pt.accelerations[1].linear.x = -rng.choice([1e-6, 1.0, 1e9])
    return m, [('controller', 'setpoint', kind)]


def goal_message(rng, p_enu=None):
    from geometry_msgs.msg import PoseStamped
    m = PoseStamped()
    m.header.frame_id = 'map'
    m.pose.orientation.w = 1.0
    if p_enu is not None:
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(x) for x in p_enu)
        return m, []
    m.pose.position.x, m.pose.position.y, m.pose.position.z = 0.2, 0.1, 1.0
    kind = rng.choice(['non_finite', 'quaternion', 'frame', 'geofence'])
    if kind == 'non_finite':
        o = rng.choice([m.pose.position, m.pose.orientation])
        setattr(o, rng.choice('xyz'), _bad_float(rng))
    elif kind == 'quaternion':
        f = rng.choice([0.0, 2.0, 0.5])
        m.pose.orientation.w *= f
    elif kind == 'frame':
        m.header.frame_id = rng.choice(['world', '', 'odom', 'base_link', 'map_enu'])
    else:
        m.pose.position.x = rng.choice([1e6, -1e300, 150.0])
    return m, [('planner', 'goal_pose', kind)]


def progress_message(rng, t_ns):
    """A recorder progress report the simulator must not wait for (quad_ros.recorder_gate)."""
    from std_msgs.msg import Header
    from quad_ros.qos import STATE_DEPTH
    m = Header()
    kind = rng.choice(['name', 'behind'])
    if kind == 'name':
        stamp = t_ns
    else:
        m.frame_id = rng.choice(['/recorder', '/ghost', '/a/b'])
        stamp = rng.choice([t_ns - STATE_DEPTH * DT_NS - rng.randint(1, 10 ** 10),
                            -rng.randint(1, 2 ** 31 - 1) * NS])
    m.stamp.sec, m.stamp.nanosec = stamp // NS, stamp % NS
    return m, [('dynamics_node', PROGRESS_TOPIC, kind)]


def enu(p_ned):
    return np.array([p_ned[1], p_ned[0], -p_ned[2]])




# ---------------------------------------------------------------------------
# the fuzzed world
# ---------------------------------------------------------------------------

def _cls(path):
    import importlib
    mod, name = path.rsplit('.', 1)
    return getattr(importlib.import_module(mod), name)


TYPES = {'/odom_ned': 'nav_msgs.msg.Odometry', '/odom': 'nav_msgs.msg.Odometry',
         '/imu': 'sensor_msgs.msg.Imu', '/gps': 'sensor_msgs.msg.NavSatFix',
         '/clock': 'rosgraph_msgs.msg.Clock', '/motor_speeds': 'sensor_msgs.msg.JointState',
         '/setpoint': 'trajectory_msgs.msg.MultiDOFJointTrajectory',
         '/planned_path': 'nav_msgs.msg.Path', '/goal_pose': 'geometry_msgs.msg.PoseStamped'}


def decode(topic, b):
    from rclpy.serialization import deserialize_message
    return deserialize_message(b, _cls(TYPES[topic]))


class Fuzz:
    """The world, the probe's raw subscriptions and the fuzzer's publishers."""

    def __init__(self, tmp):
        from rclpy.serialization import serialize_message
        self._ser = serialize_message
        self.tmp = tmp
        self.w = World(tmp)
        self.probe = self.w.probe
        self.own: set[bytes] = set()      # every payload this process published
        self.probe.subscribe('/odom_ned', _cls(TYPES['/odom_ned']), reliable(5000), raw=True,
                             key='odom_ned')
        self.probe.subscribe('/setpoint', _cls(TYPES['/setpoint']), reliable(), raw=True,
                             key='setpoint')
        self.probe.subscribe('/motor_speeds', _cls(TYPES['/motor_speeds']), reliable(5000),
                             raw=True, key='motor_speeds')
        node = self.probe.node
        self.pubs = {
            'motor': node.create_publisher(_cls(TYPES['/motor_speeds']), '/motor_speeds',
                                           reliable()),
            'odom': node.create_publisher(_cls(TYPES['/odom_ned']), '/odom_ned', reliable()),
            'setpoint': node.create_publisher(_cls(TYPES['/setpoint']), '/setpoint', reliable()),
            'goal': node.create_publisher(_cls(TYPES['/goal_pose']), '/goal_pose', reliable(10)),
            'progress': node.create_publisher(_cls('std_msgs.msg.Header'), PROGRESS_TOPIC,
                                              reliable(100)),
        }
        self.sent = Counter()             # (node, input, kind) -> messages sent
        self.final_rounds = 0             # rounds of final messages (see fuzzed)
        self.sent_by_topic = Counter()
        self.stale_sent = 0
        self.goal_sends = 0
        self.first_goal_sends = 0         # sends of the fuzz's good goal
        self.marks, self.t_ns, self.ok = {}, {}, {}
        self.mcap = tmp / 'fuzz.mcap'
        self._rec = None

    # -- the stack's traffic ------------------------------------------------------
    def latest_real(self, key):
        with self.probe.cv:
            for _, b in reversed(self.probe.msgs[key]):
                if b not in self.own:
                    return b
        return None

    def latest_sim_ns(self) -> int:
        b = self.latest_real('odom_ned')
        return -1 if b is None else cdr_stamp_ns(b)

    def state(self):
        """(p_ned [m], |v| [m/s]) of the latest simulator state."""
        _, a = odometry_floats(self.latest_real('odom_ned'))
        return a[0:3].copy(), float(np.linalg.norm(a[43:46]))

    def wait_step(self, after_ns: int, timeout_s: float = 0.2) -> int:
        """Wait (bounded, never failing) for a simulator state newer than after_ns."""
        end = time.monotonic() + timeout_s
        with self.probe.cv:
            while True:
                t = self.latest_sim_ns()
                if t > after_ns or time.monotonic() >= end:
                    return t
                self.probe.cv.wait(0.02)

    def seen(self, key):
        """The stack's messages the probe received on a topic: [bytes]."""
        with self.probe.cv:
            return [b for _, b in self.probe.msgs[key] if b not in self.own]

    def recorded(self):
        """{topic: [bytes]} of the stack's messages in the recording (file order)."""
        if self._rec is None:
            from quad_record.reader import Recording
            out = defaultdict(list)
            for m in Recording(self.mcap).messages():
                if m.data not in self.own:
                    out[m.channel.topic].append(m.data)
            self._rec = out
        return self._rec

    # -- publishing -----------------------------------------------------------
    def publish(self, which: str, msg, expect):
        b = self._ser(msg)
        with self.probe.cv:
            self.own.add(b)
        self.pubs[which].publish(b)
        self.sent_by_topic[which] += 1
        for e in expect:
            self.sent[e] += 1
        if which == 'motor' and not expect:
            self.stale_sent += 1

    def hostile(self, rng, which: str, kind_filter=None):
        """Build and send one hostile message for ``which`` (optionally of one kind)."""
        for _ in range(500):
            if which == 'motor':
                m, e = motor_message(rng, max(self.latest_sim_ns(), 0))
            elif which == 'odom':
                # a fresh copy of the latest state (deserializing is cheaper than deepcopy)
                m, e = odom_message(rng, decode('/odom_ned', self.latest_real('odom_ned')))
            elif which == 'setpoint':
                m, e = setpoint_message(rng, decode('/setpoint', self.small_setpoint()))
            elif which == 'progress':
                m, e = progress_message(rng, max(self.latest_sim_ns(), 0))
            else:
                m, e = goal_message(rng)
            if kind_filter is None or (e and e[0][2] == kind_filter):
                self.publish(which, m, e)
                return e
        raise AssertionError(f'no {which} message of kind {kind_filter}')

    def small_setpoint(self) -> bytes:
        """The first 12 points of the planner's latest horizon, serialized (the cheap
        template of hostile horizons)."""
        b = self.latest_real('setpoint')
        if getattr(self, '_sp_of', None) is not b:
            m = decode('/setpoint', b)
            m.points = list(m.points[:12])
            self._sp_of, self._sp_small = b, self._ser(m)
        return self._sp_small

    def goal(self, p_ned):
        m, _ = goal_message(None, enu(p_ned))
        self.goal_sends += 1
        self.publish('goal', m, [])

    # -- logs -------------------------------------------------------------------
    def rejection_logs(self):
        """{(node, input, kind): [(wall time, count), ...]} from RejectionCounter lines; the
        wall time is when the node logged it (the line's stamp), not when the probe got it."""
        out = defaultdict(list)
        with self.probe.cv:
            logs = [(t, n, m) for t, (_, n, m) in zip(self.probe.log_emitted, self.probe.logs)]
        for t, node, text in logs:
            m = REJECT_LOG_RE.match(text)
            if m:
                out[(node, m.group('what'), m.group('kind'))].append((t, int(m.group('n'))))
        return out

    def said(self, node, text, since=0.0):
        return self.probe.said(node, text, since)

    def mark(self, name):
        self.marks[name] = time.monotonic()
        self.t_ns[name] = self.latest_sim_ns()


def _tracking(fz: Fuzz, t_from_ns: int, t_to_ns: int):
    """Position error |p_odom - p_ref| at every simulator state in [t_from, t_to] of the
    recording; the reference is what the controller had: the horizons in arrival order,
    later ones overwriting (a replan replaces the future part)."""
    rec = fz.recorded()
    ref = {}
    for b in rec['/setpoint']:
        m = decode('/setpoint', b)
        t0 = m.header.stamp.sec * NS + m.header.stamp.nanosec
        if t0 > t_to_ns:
            continue
        for pt in m.points:
            t = t0 + pt.time_from_start.sec * NS + pt.time_from_start.nanosec
            if t_from_ns <= t <= t_to_ns:
                tr = pt.transforms[0].translation
                ref[t] = (tr.x, tr.y, tr.z)
    odom = {}
    for b in rec['/odom_ned']:
        t, a = odometry_floats(b)
        if t_from_ns <= t <= t_to_ns and t not in odom:
            odom[t] = a[0:3]
    ts = sorted(odom)
    missing = [t for t in ts if t not in ref]
    e = np.array([np.linalg.norm(odom[t] - ref[t]) for t in ts if t in ref])
    return e, ts, missing


def _soft_wait(fz, pred, timeout_s: float, period_s: float = 0.02) -> bool:
    """Wait for pred() (evaluated at most every period_s) without failing: the fixture
    records, the tests judge."""
    end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > end or not all(p.alive() for p in fz.w.procs.values()):
            return False
        time.sleep(period_s)
    return True


def _tracking_now(fz) -> float:
    """|p - p_ref| of the latest state against a received horizon covering it [m] (inf if
    none does). The newest covering horizon, not the newest horizon: the probe's queues
    drain at different lags on a busy machine (its odom_ned view was seen 8-17 sim s
    behind its setpoint view, so the newest horizon never covered the newest state); the
    planner's overlapping horizons are bit-identical, so any covering one will do."""
    b = fz.latest_real('odom_ned')
    t, a = odometry_floats(b)
    with fz.probe.cv:
        received = [m for _, m in fz.probe.msgs['setpoint'] if m not in fz.own]
    for raw in reversed(received):
        m = decode('/setpoint', raw)
        t0 = m.header.stamp.sec * NS + m.header.stamp.nanosec
        times = [t0 + pt.time_from_start.sec * NS + pt.time_from_start.nanosec
                 for pt in m.points]
        if t in times:
            tr = m.points[times.index(t)].transforms[0].translation
            return float(np.linalg.norm(a[0:3] - (tr.x, tr.y, tr.z)))
        if times and times[-1] < t:
            break                 # older horizons end earlier still
    return math.inf


def _at(fz, p_ned, tol_m=0.01):
    def pred():
        p, v = fz.state()
        return np.linalg.norm(p - p_ned) < tol_m and v < 0.02
    return pred


def _stale_horizons(fz, n_steps: int = 300):
    """Well-formed horizons stamped 100+ s in the past / future and 1 m off, one per
    simulator step for n_steps steps (paced, so none is lost in the controller's 10-deep
    queue: the planner's own horizon, one per 125 steps, is always followed by more than
    8 of them)."""
    last = fz.latest_sim_ns()
    t_end = last + n_steps * DT_NS
    i = 0
    while last < t_end:
        m = decode('/setpoint', fz.small_setpoint())
        t0 = m.header.stamp.sec * NS + m.header.stamp.nanosec
        t_new = max(0, t0 - (100 + i) * NS) if i % 2 else t0 + (100 + i) * NS
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(t_new, NS)
        for pt in m.points:
            pt.transforms[0].translation.x += 1.0       # 1 m off: must never be flown
        fz.publish('setpoint', m, [])
        i += 1
        now = fz.wait_step(last, timeout_s=2.0)
        if now == last and not all(p.alive() for p in fz.w.procs.values()):
            break
        last = now


def _stale_odometry(fz):
    """Two well-formed states 1 m off, stamped 3 s in the past and 1e6 s in the future."""
    b = fz.latest_real('odom_ned')
    t = cdr_stamp_ns(b)
    for stamp in (max(0, t - 3 * NS), 10 ** 6 * NS):
        m = decode('/odom_ned', b)
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, NS)
        m.pose.pose.position.x += 1.0
        fz.publish('odom', m, [])


def _fuzz(fz, rng, procs):
    """The main fuzz: N_HOSTILE messages paced by the simulator (PER_STEP per step on
    average, bursts of at most 4 * PER_STEP); the good goal half-way, after which hostile
    goals pause until the planner has taken it (its goal_pose queue is 10 deep: a flood
    can push one good goal out, which is not what this checks)."""
    kinds = [k for k, _ in SHARE]
    weights = [s for _, s in SHARE]
    n, last = 0, fz.latest_sim_ns()
    goal_pending_since = None
    while n < N_HOSTILE:
        now = fz.wait_step(last)
        burst = min(4 * PER_STEP, max(1, PER_STEP * (now - last) // DT_NS))
        last = now
        if goal_pending_since is not None:
            if fz.said('planner', 'new goal'):
                goal_pending_since = None
            elif time.monotonic() - goal_pending_since > 1.0:
                fz.goal(GOAL_NED)                 # taken within 1 s or sent again
                goal_pending_since = time.monotonic()
        for _ in range(burst):
            which = rng.choices(kinds, weights)[0]
            if which == 'goal' and goal_pending_since is not None:
                continue
            fz.hostile(rng, which)
            n += 1
            if n == N_HOSTILE // 2:
                fz.goal(GOAL_NED)
                fz.mark('goal')
                goal_pending_since = time.monotonic()
        dead = [p for p in procs if not p.alive()]
        assert not dead, f'{dead[0].name} died during the fuzz:\n{dead[0].tail()}'


@pytest.fixture(scope='module')
def fuzzed(tmp_path_factory):
    """Flies, fuzzes and stops the graph; the tests judge what was recorded.

    Phases (wall-time marks in fz.marks, sim-time marks in fz.t_ns): fuzz (a good goal
    half-way) -> throttle wait and one final message per kind -> the goal reached ->
    stale/future odometry while hovering there -> stale/future horizons while flying to
    a second goal -> SIGINT to every node."""
    fz = Fuzz(tmp_path_factory.mktemp('fuzz'))
    w = fz.w
    try:
        w.start('recorder', exe('recorder') + [
            '--ros-args', '-p', f'output:={fz.mcap}', '-p', 'discovery_period_s:=0.1',
            '-p', 'topics:=[' + ', '.join(RECORDED) + ']'])
        w.start('planner', node_argv('planner_node', 'circle', {'duration_s': 0.0}))
        w.start('controller', node_argv('controller_node', 'circle'))
        fz.probe.wait_graph({'planner', 'controller', 'recorder'},
                            [('/setpoint', 'controller'), ('/setpoint', 'recorder'),
                             ('/goal_pose', 'recorder')], procs=w.alive())
        w.start('sim', node_argv('dynamics_node', 'circle'))
        procs = list(w.procs.values())
        fz.probe.wait_graph(subscriptions=[('/odom_ned', 'recorder'), ('/imu', 'recorder'),
                                           ('/gps', 'recorder'), ('/odom', 'recorder'),
                                           ('/clock', 'recorder')], procs=procs)
        fz.probe.wait_until(lambda: fz.latest_sim_ns() >= 1 * NS and fz.latest_real('setpoint'),
                            what='1 s of flight', procs=procs)
        rng = random.Random(SEED)
        fz.mark('fuzz')
        _fuzz(fz, rng, procs)
        fz.mark('fuzz_end')
        # The totals: wait out the throttle period (a wall-time throttle), then one more
        # message of each kind; its log line carries the running count.
        _soft_wait(fz, lambda: time.monotonic() > fz.marks['fuzz_end'] + THROTTLE_S + 0.3,
                   THROTTLE_S + 30)
        fz.mark('final')
        # A node still working through its queue logs later than the fuzz ended, and a
        # final message within THROTTLE_S of that line is (rightly) not logged: so one
        # message of each kind not yet logged after the previous round, every period.
        which = {'motor_speeds': 'motor', 'odom_ned': 'odom', 'setpoint': 'setpoint',
                 'goal_pose': 'goal', PROGRESS_TOPIC: 'progress'}
        keys = {k for k in fz.sent if k[1] != 'goal_pose'}
        pending = set(fz.sent)

        def logged_since(t0):
            logs = fz.rejection_logs()
            return {k for k in keys if any(t >= t0 for t, _ in logs.get(k, []))}
        for fz.final_rounds in range(1, 6):
            sent_at = time.monotonic()
            # (one odom_ned message reaches the controller and the planner)
            for w_kind in sorted({(which[inp], kind) for _, inp, kind in pending}):
                fz.hostile(rng, *w_kind)
            pending = {k for k in pending if k in keys}      # goals: one final message
            fz.ok['final_logs'] = _soft_wait(
                fz, lambda: not (pending - logged_since(sent_at)), THROTTLE_S + 2.0)
            if fz.ok['final_logs']:
                break
            pending -= logged_since(sent_at)
        fz.ok['goal'] = _soft_wait(fz, _at(fz, GOAL_NED), 60)
        fz.mark('goal_reached')
        # well-formed odometry with stale / future stamps while hovering at the goal
        fz.mark('stale_odom')
        _stale_odometry(fz)
        t = fz.latest_sim_ns()
        _soft_wait(fz, lambda: fz.latest_sim_ns() > t + NS, 30)
        fz.mark('stale_odom_end')
        # well-formed horizons with stale / future stamps, while flying to a second goal
        # (last: what they do to the flight cannot spoil another phase), once the flight
        # is back to normal after the previous phase
        fz.ok['tracking_again'] = _soft_wait(fz, lambda: _tracking_now(fz) < 0.002, 60, 0.1)
        start, _ = fz.state()
        # The goal sent again every 3 s until the planner says it took it (once, a loaded
        # run saw no motion in 30 s after a single send; cause not shown). Not more often:
        # each replan costs the planner CPU while the controller runs out of horizon.
        t_goal2, fz.first_goal_sends = time.monotonic(), fz.goal_sends
        for _ in range(10):
            fz.goal(GOAL2_NED)
            if _soft_wait(fz, lambda: fz.probe.emitted_at('planner', 'new goal', t_goal2)
                          is not None, 3.0, 0.05):
                break
        fz.ok['goal2_taken'] = fz.probe.emitted_at('planner', 'new goal', t_goal2) is not None
        # ... and the stale horizons start once the flight there is under way and on its
        # reference (a loaded run entered this phase 16 mm off, from a hold before it)
        fz.ok['moving'] = _soft_wait(fz, lambda: np.linalg.norm(fz.state()[0] - start) > 0.05
                                     and _tracking_now(fz) < 0.002, 60, 0.1)
        fz.mark('stale_horizons')
        _stale_horizons(fz)
        fz.mark('stale_horizons_end')
        fz.alive_at_end = [p.name for p in w.procs.values() if p.alive()]
        fz.codes = w.stop(['sim', 'planner', 'controller', 'recorder'])
        yield fz
    finally:
        w.close()


def _window(fz, a, b):
    return fz.t_ns[a], fz.t_ns[b]


def test_thousands_of_hostile_messages_were_sent(fuzzed):
    fz = fuzzed
    total = sum(fz.sent_by_topic.values())
    wall = fz.marks['fuzz_end'] - fz.marks['fuzz']
    sim = (fz.t_ns['fuzz_end'] - fz.t_ns['fuzz']) / NS
    print(f'\nfuzz: {total} hostile messages ({dict(fz.sent_by_topic)}) in {wall:.1f} s wall, '
          f'{sim:.2f} s sim; per (node, input, kind): '
          + ', '.join(f'{k[0]}/{k[1]}/{k[2]}={v}' for k, v in sorted(fz.sent.items()))
          + f'; stale motor commands {fz.stale_sent}; good goal sent {fz.first_goal_sends}x')
    assert total >= N_HOSTILE
    assert all(v > 0 for v in fz.sent_by_topic.values()) and len(fz.sent_by_topic) == len(SHARE)
    assert sim > 0.5, 'the simulator must have kept stepping during the fuzz'


def test_no_process_died_and_all_exit_0_on_sigint(fuzzed):
    fz = fuzzed
    assert sorted(fz.alive_at_end) == ['controller', 'planner', 'recorder', 'sim']
    assert fz.codes == {'sim': 0, 'planner': 0, 'controller': 0, 'recorder': 0}, \
        {n: fz.w.procs[n].tail() for n, c in fz.codes.items() if c}


def _nonfinite_fields(msg, prefix=''):
    """Names of non-finite float fields of a ROS message (recursive)."""
    bad = []
    for name in msg.get_fields_and_field_types():
        v = getattr(msg, name)
        if isinstance(v, float):
            if not math.isfinite(v):
                bad.append(prefix + name)
        elif hasattr(v, 'get_fields_and_field_types'):
            bad += _nonfinite_fields(v, f'{prefix}{name}.')
        elif isinstance(v, (list, tuple)) and v and hasattr(v[0], 'get_fields_and_field_types'):
            for i, x in enumerate(v):
                bad += _nonfinite_fields(x, f'{prefix}{name}[{i}].')
        elif not isinstance(v, (str, bytes, int, bool)) and hasattr(v, '__len__') and len(v):
            a = np.asarray(v)
            if a.dtype.kind == 'f' and not np.all(np.isfinite(a)):
                bad.append(prefix + name)
    return bad


def _floats(topic, b):
    if topic in ('/odom_ned', '/odom'):
        return odometry_floats(b)[1]
    if topic == '/imu':
        return imu_floats(b)[1]
    if topic == '/gps':
        return navsat_floats(b)[1]
    if topic == '/motor_speeds':
        return np.concatenate(joint_state_floats(b)[2:])
    return None


def test_raw_float_reader_matches_rclpy():
    """The fast raw-CDR reader used below against rclpy's decoder (its oracle)."""
    from rclpy.serialization import serialize_message
    from quad_core.geodesy import GeoPoint
    from quad_core.types import MotorCommand, VehicleState
    from quad_ros import conversions as conv
    rng = np.random.default_rng(3)
    for fp in ('', 'uav1/', 'x'):
        q = rng.normal(size=4)
        st = VehicleState(rng.normal(size=3), rng.normal(size=3), q / np.linalg.norm(q),
                          rng.normal(size=3), np.zeros(4))
        for topic, m in (('/odom_ned', conv.state_to_odometry_ned(st, 5, fp, rng.normal(size=36),
                                                                  rng.normal(size=36))),
                         ('/odom', conv.state_to_odometry_enu(st, 5, fp)),
                         ('/imu', conv.imu_message(5, rng.normal(size=3), rng.normal(size=3), fp,
                                                   0.1, 0.2)),
                         ('/gps', conv.navsat_fix_message(5, GeoPoint.from_deg(47.0, 8.5, 500.0),
                                                          fp, 0.3)),
                         ('/motor_speeds', conv.motor_command_to_joint_state(
                             MotorCommand(rng.uniform(0, 2000, 4)), 5))):
            d = decode(topic, serialize_message(m))
            if topic in ('/odom_ned', '/odom'):
                pp, tw = d.pose, d.twist
                want = [pp.pose.position.x, pp.pose.position.y, pp.pose.position.z,
                        pp.pose.orientation.x, pp.pose.orientation.y, pp.pose.orientation.z,
                        pp.pose.orientation.w, *pp.covariance, tw.twist.linear.x,
                        tw.twist.linear.y, tw.twist.linear.z, tw.twist.angular.x,
                        tw.twist.angular.y, tw.twist.angular.z, *tw.covariance]
            elif topic == '/imu':
                want = [d.orientation.x, d.orientation.y, d.orientation.z, d.orientation.w,
                        *d.orientation_covariance, d.angular_velocity.x, d.angular_velocity.y,
                        d.angular_velocity.z, *d.angular_velocity_covariance,
                        d.linear_acceleration.x, d.linear_acceleration.y,
                        d.linear_acceleration.z, *d.linear_acceleration_covariance]
            elif topic == '/gps':
                want = [d.latitude, d.longitude, d.altitude, *d.position_covariance]
            else:
                want = [*d.position, *d.velocity, *d.effort]
            assert np.array_equal(_floats(topic, serialize_message(m)), want), topic


def test_everything_the_stack_published_is_finite(fuzzed):
    """Every message of the stack (not the fuzzer's) on every recorded topic, the whole
    run (/clock carries integers only)."""
    rec = fuzzed.recorded()
    counts, bad = {}, []
    for topic, msgs in rec.items():
        counts[topic] = len(msgs)
        for b in msgs:
            a = _floats(topic, b)
            if a is None:
                f = _nonfinite_fields(decode(topic, b))
            else:
                f = [] if np.all(np.isfinite(a)) else ['some field']
            if f:
                bad.append((topic, f))
    print(f'\nstack messages checked: {counts}')
    assert counts['/odom_ned'] > 1000 and counts['/motor_speeds'] > 1000
    assert counts['/setpoint'] > 5 and counts['/imu'] > 1000 and counts['/gps'] > 10
    assert not bad, bad[:5]


def test_no_step_missed_all_answered_no_failsafe_no_hold(fuzzed):
    """From the start of the fuzz until the good goal was reached; witnesses: the
    recorder and the probe (either may drop messages when starved of CPU)."""
    fz = fuzzed
    t0, t1 = _window(fz, 'fuzz', 'goal_reached')
    rec = fz.recorded()
    by_rec = {t for t in map(cdr_stamp_ns, rec['/odom_ned']) if t0 <= t <= t1}
    by_probe = {t for t in map(cdr_stamp_ns, fz.seen('odom_ned')) if t0 <= t <= t1}
    cmd_rec = {t for t in map(cdr_stamp_ns, rec['/motor_speeds']) if t0 <= t <= t1}
    cmd_probe = {t for t in map(cdr_stamp_ns, fz.seen('motor_speeds')) if t0 <= t <= t1}
    print(f'\nstates: recorder {len(by_rec)}, probe {len(by_probe)}, union '
          f'{len(by_rec | by_probe)}; commands: recorder {len(cmd_rec)}, probe {len(cmd_probe)}')
    stamps = sorted(by_rec | by_probe)
    gaps = [(a, b) for a, b in zip(stamps, stamps[1:]) if b - a != DT_NS]
    assert not gaps, f'simulator states must be every 2 ms; gaps {gaps[:5]}'
    assert len(stamps) > 1000 and stamps[0] == t0
    cmds = cmd_rec | cmd_probe
    unanswered = [t for t in stamps[:-1] if t not in cmds]
    assert not unanswered, unanswered[:5]
    until = fz.marks['goal_reached']
    bad = [(n, m) for t, n, m in fz.probe.logs if t <= until and (
        (n == 'dynamics_node' and 'failsafe' in m) or 'setpoint stale' in m
        or 'went back' in m or 'restarting' in m)]
    assert not bad, bad[:3]


def test_circle_tracked_and_good_goal_reached(fuzzed):
    fz = fuzzed
    e, ts, missing = _tracking(fz, *_window(fz, 'fuzz', 'goal'))
    assert not missing, f'{len(missing)} states without a reference, first {missing[:3]}'
    rms = float(np.sqrt(np.mean(e ** 2)))
    print(f'\ncircle under fuzz: RMS {rms * 1e3:.3f} mm, max {e.max() * 1e3:.3f} mm over '
          f'{len(e)} steps')
    assert len(e) > 200 and rms < TRACK_RMS_M and e.max() < TRACK_MAX_M
    assert fz.ok['goal'], 'the good goal sent during the fuzz was not reached (1 cm)'
    assert fz.said('planner', 'new goal')


def _counted(fz):
    """Keys the nodes count with RejectionCounter (goal_pose is handled separately)."""
    return {k for k in fz.sent if k[1] != 'goal_pose'}


@pytest.mark.parametrize('node,inp', [('dynamics_node', 'motor_speeds'),
                                      ('dynamics_node', PROGRESS_TOPIC),
                                      ('controller', 'odom_ned'), ('controller', 'setpoint'),
                                      ('planner', 'odom_ned')])
def test_each_rejection_kind_is_logged_throttled_and_counted(fuzzed, node, inp):
    fz = fuzzed
    keys = sorted(k for k in _counted(fz) if k[0] == node and k[1] == inp)
    assert len(keys) >= (2 if inp == PROGRESS_TOPIC else 3), keys
    assert fz.ok['final_logs'], \
        f'not every kind logged its final count in {fz.final_rounds} rounds of finals'
    logs = fz.rejection_logs()
    span = fz.marks['goal_reached'] - fz.marks['fuzz'] + 2.0
    report, problems = [], []
    for k in keys:
        lines = [(t, c) for t, c in logs.get(k, []) if t <= fz.marks['goal_reached']]
        if not lines:
            problems.append(f'{k}: never logged')
            continue
        got = max(c for _, c in lines)
        report.append(f'{k[2]}: sent {fz.sent[k]}, counted {got}, {len(lines)} log lines')
        # Never more than sent (each message counted once, under its kind); fewer only by
        # what a keep-last reader queue dropped while the node was busy or starved of CPU
        # (measured on a loaded 2-core machine: 0-10 % at the simulator and controller,
        # up to 18 % at the planner, which computes 251-point horizons in its callback).
        if not MIN_DELIVERED * fz.sent[k] <= got <= fz.sent[k]:
            problems.append(f'{k}: {fz.sent[k]} sent, {got} counted')
        if len(lines) > span / THROTTLE_S + 2:
            problems.append(f'{k}: {len(lines)} log lines in {span:.0f} s: not throttled')
        counts = [c for _, c in lines]
        if counts != sorted(counts):
            problems.append(f'{k}: counts not increasing {counts}')
    print(f'\n{node}/{inp}: ' + '; '.join(report) + f' ({fz.final_rounds} rounds of finals)')
    assert not problems, problems


def test_goal_rejections_are_throttled_and_counted(fuzzed):
    fz = fuzzed
    n_bad = sum(v for k, v in fz.sent.items() if k[1] == 'goal_pose')
    warnings = sum(1 for _, n, m in fz.probe.logs if n == 'planner' and 'rejected goal_pose' in m)
    counted = [k for k in fz.rejection_logs() if k[0] == 'planner' and k[1] == 'goal_pose']
    span = fz.marks['goal_reached'] - fz.marks['fuzz'] + 2.0
    print(f'\n{n_bad} bad goals: {warnings} warnings, counted kinds {counted}')
    assert counted, 'goal_pose rejections must be counted per kind'
    assert warnings <= 4 * (span / THROTTLE_S + 2), f'{warnings} goal warnings: not throttled'


# ---------------------------------------------------------------------------
# well-formed but hostile: stale or future stamps (validation alone cannot catch them)
# ---------------------------------------------------------------------------

def _disturbances(fz, a, b):
    return [(n, m) for t, n, m in fz.probe.logs if fz.marks[a] <= t <= fz.marks[b] + 1.0 and (
        'went back' in m or 'setpoint stale' in m or 'failsafe' in m or 'restarting' in m)]


def test_valid_horizons_with_stale_or_future_stamps_do_not_disturb(fuzzed):
    fz = fuzzed
    # Preconditions of this phase, asserted (a fuzz run that broke tracking must fail,
    # not skip): the flight was back on its reference after the stale-odometry phase,
    # and flying to the second goal when the stale horizons were sent.
    assert fz.ok['tracking_again'], \
        f'not tracking within 2 mm again after the stale odometry {fz.ok}'
    assert fz.ok['goal2_taken'], f'the planner did not take the second goal {fz.ok}'
    assert fz.ok['moving'], f'not flying to the second goal within 2 mm of its reference {fz.ok}'
    e, _, missing = _tracking(fz, *_window(fz, 'stale_horizons', 'stale_horizons_end'))
    dist = _disturbances(fz, 'stale_horizons', 'stale_horizons_end')
    wall = fz.marks['stale_horizons_end'] - fz.marks['stale_horizons']
    steps = (fz.t_ns['stale_horizons_end'] - fz.t_ns['stale_horizons']) // DT_NS
    # The controller's HorizonStore refuses horizons not near the current state
    # (counted as 'time' rejections), so the planner's covering horizon stays: no
    # disturbance, no state without a reference, no stall.
    print(f'\nstale/future horizons: {dist[:3]}, max error {e.max() * 1e3:.2f} mm, '
          f'{len(missing)} states without a reference; {steps} steps in {wall:.1f} s wall '
          f'({steps / wall:.0f} steps/s)')
    assert not dist and not missing and e.max() < TRACK_MAX_M


def test_valid_odometry_with_stale_or_future_stamps_does_not_disturb(fuzzed):
    fz = fuzzed
    assert fz.ok['goal'], 'precondition: hovering at the goal (1 cm) before the stale odometry'
    t0, t1 = _window(fz, 'stale_odom', 'stale_odom_end')
    dev = max(float(np.linalg.norm(odometry_floats(b)[1][0:3] - GOAL_NED))
              for b in fz.recorded()['/odom_ned'] if t0 <= cdr_stamp_ns(b) <= t1)
    dist = _disturbances(fz, 'stale_odom', 'stale_odom_end')
    print(f'\nstale/future odometry: {dist[:3]}, max deviation from the hover point '
          f'{dev * 1e3:.2f} mm')
    assert not dist and dev < TRACK_MAX_M

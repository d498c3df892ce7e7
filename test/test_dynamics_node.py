"""dynamics_node as a real process (the console script ``.venv/bin/dynamics_node``),
driven by this test process acting as the controller; plus the ROS-side helpers
of quad_ros.common and quad_ros.qos.

Every ROS participant runs with the ``ros_env`` domain and localhost discovery. Waits
are conditions with generous wall-time limits (spin_once / polling the log), never
fixed windows. Where a test asserts that something does NOT happen, it waits for a
positive marker that the moment it would have shown has passed:

* a later message of the same writer (DDS delivers a reliable writer's samples to a
  reader in order): the simulator re-sends a held state every RESEND_PERIOD_S, and
  re-sends it when it resumes (unpause, a raised max_sim_time_s);
* the simulator's own log, which is written in order and stamped with its wall clock;
* publication info (``Tap``): a writer's sequence number counts every publication, also
  those before the reader matched, and the source timestamp orders a publication
  against a moment of the test or a line of the log (one system clock);
* ``Graph.handled``: a parameter get answered after the messages the test sent before
  it (the simulator's executor takes its events in the order they arrive).

Behaviour defined in wall time (failsafe and start-up timeouts, the watchdog) is tested
against the configured timeout: lower bounds tight (it cannot fire early), upper bounds
generous. Performance in wall time (CPU of a waiting simulator, the real-time factor)
is measured by bench/bench_sim_node.py, not here.
"""
import json
import math
import os
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy_impl
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from scipy.spatial.transform import Rotation

from nav_msgs.msg import Odometry
from rcl_interfaces.srv import GetParameters
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState, NavSatFix
from std_srvs.srv import Trigger

from quad_core.constants import GRAVITY_MPS2
from quad_core.types import MotorCommand
from quad_core.vehicle import load_vehicle
from quad_ros import conversions as conv
from quad_ros.common import RejectionCounter
from quad_ros.params import ParamSpec, StartupError, declare_parameters
from quad_ros.qos import CLOCK_SUB_QOS, COMMAND_QOS, STATE_QOS
from quad_sim.node import RESEND_PERIOD_S, WATCHDOG_PERIOD_S

NodeNameNonExistentError = _rclpy_impl.NodeNameNonExistentError
BIN = Path(sys.executable).parent
SIM = str(BIN / 'dynamics_node')
CF = load_vehicle('crazyflie')
HOVER = CF.hover_rotor_speed_radps
PERIOD_NS = 2_000_000          # default control period (500 Hz)
NS = 1_000_000_000
WAIT_S = 60.0                  # wall-time limit of one wait (a loaded 2-core CI machine)
M_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
M_FLU_FRD = np.diag([1.0, -1.0, -1.0])


# ---------------------------------------------------------------------------
# harness
# ---------------------------------------------------------------------------

_LOG_LINE = re.compile(r'^\[[A-Z]+\] \[(\d+)\.(\d{9})\] \[[^\]]*\]: (.*)$')


class SimProc:
    """The simulator subprocess; output to a file that tests poll."""

    def __init__(self, env, tmp_path, *ros_args, name='sim', exe=SIM):
        self.log_path = tmp_path / f'{name}.log'
        self._f = open(self.log_path, 'wb')
        # (these tests drive the simulator themselves: no first-step wait for recorders
        # unless a test asks for one; it is tested in test_lockstep and test_standalone)
        if exe == SIM and not any('recorder_discovery_s' in a for a in ros_args):
            ros_args = (*ros_args, '-p', 'recorder_discovery_s:=0.0')
        cmd = [exe] + (['--ros-args', *ros_args] if ros_args else [])
        self.p = subprocess.Popen(cmd, env=env, stdout=self._f, stderr=subprocess.STDOUT)

    def log(self) -> str:
        return self.log_path.read_text(errors='replace')

    def has(self, text) -> bool:
        return text in self.log()

    def said_at(self, text, nth=1) -> int:
        """Wall time [ns, system clock] of the node's nth log line containing text (the
        stamp rcutils logging puts on it); a test failure if there is none."""
        k = 0
        log = self.log()
        for line in log.splitlines():
            m = _LOG_LINE.match(line)
            if m and text in m.group(3):
                k += 1
                if k == nth:
                    return int(m.group(1)) * NS + int(m.group(2))
        pytest.fail(f'no log line #{nth} with {text!r}:\n{log[-3000:]}')

    def log_before(self, text) -> str:
        """The log up to the first line containing text (the log is written in order: what
        is not in it happened after that line, if at all)."""
        log = self.log()
        i = log.find(text)
        assert i >= 0, f'{text!r} not in the log:\n{log[-2000:]}'
        return log[:i]

    def stop(self, timeout=10.0) -> int:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        self._f.close()
        return self.p.returncode


class Tap:
    """Every message of some topics with its publication info, as (stamp [ns], the
    writer's sequence number, source timestamp [ns, the publisher's system clock]) in
    ``rx[topic]``. Its own context, spun by a SingleThreadedExecutor in a thread: this
    rclpy's EventsExecutor (Graph) cannot hand a subscription its MessageInfo."""

    def __init__(self, domain_id, topics):
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('tap', context=self.ctx, enable_rosout=False,
                                      start_parameter_services=False)
        self.rx, self.subs = {}, {}
        for topic, cls, qos in topics:
            self.rx[topic] = []
            stamp = ((lambda m: conv.time_to_ns(m.clock)) if cls is Clock
                     else conv.odometry_stamp_ns)
            self.subs[topic] = self.node.create_subscription(
                cls, topic, lambda m, info, rx=self.rx[topic], stamp=stamp: rx.append(
                    (stamp(m), info['publication_sequence_number'], info['source_timestamp'])),
                qos)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        try:
            while not self._stop.is_set():
                self.ex.spin_once(timeout_sec=0.1)
        except Exception:  # noqa: BLE001 - the context shut down under us
            pass

    def matched(self) -> bool:
        return all(s.get_publisher_count() > 0 for s in self.subs.values())

    def after(self, topic, t_ns):
        """The receptions of topic published after wall time t_ns [ns]."""
        return [r for r in self.rx[topic] if r[2] > t_ns]

    def close(self):
        self._stop.set()
        self._thread.join(5)
        self.ex.shutdown()
        self.node.destroy_node()
        self.ctx.try_shutdown()


class Graph:
    """This test process's ROS side: its own context in the test's domain."""

    def __init__(self, env, namespace=''):
        self.domain_id = int(env['ROS_DOMAIN_ID'])
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=self.domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('tester', namespace=namespace or None, context=self.ctx)
        self.ex = EventsExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self._taps = []
        self._closed = False

    def spin_until(self, cond, timeout=WAIT_S) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            self.ex.spin_once(0.02)
        return cond()

    def spin_until_wall(self, t_ns):
        """Process callbacks until the wall clock reaches t_ns [ns, system clock]: for
        behaviour defined in wall time, the moment a configured timeout would fire."""
        while time.time_ns() < t_ns:
            self.ex.spin_once(max(0.0, min(0.05, (t_ns - time.time_ns()) / NS)))

    def tap(self, *topics):
        """A Tap on this domain (closed with the graph), its subscriptions matched."""
        t = Tap(self.domain_id, topics)
        self._taps.append(t)
        assert self.spin_until(t.matched), 'tap not matched'
        return t

    def handled(self, node='/dynamics_node') -> int:
        """Positive marker that the simulator has handled what this process sent it before:
        a parameter get of the node, answered. Its EventsExecutor takes its events in the
        order they arrive, and on this host one participant's samples to another go
        through one shared-memory queue, in the order they were sent (a sample lost and
        re-sent could come later: that could hide a failure of a check built on this,
        never cause one). Returns the wall time [ns] of the answer: the simulator
        handled them before it.
        (Publisher.wait_for_all_acked would prove the arrival, but waits for the writer's
        next heartbeat: 3 s.)"""
        cli = self.node.create_client(GetParameters, f'{node}/get_parameters')
        try:
            assert cli.wait_for_service(WAIT_S)
            f = cli.call_async(GetParameters.Request(names=['mode']))
            assert self.spin_until(f.done), 'no answer to a parameter get'
            return time.time_ns()
        finally:
            self.node.destroy_client(cli)

    def close(self):
        """Idempotent: the fixture closes every graph, also one its test closed."""
        if self._closed:
            return
        self._closed = True
        for t in self._taps:
            t.close()
        self.ex.remove_node(self.node)
        self.ex.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


class Recorder:
    def __init__(self, g, topic, msg_type, qos=STATE_QOS):
        self.msgs = []
        self.sub = g.node.create_subscription(msg_type, topic, self.msgs.append, qos)

    def stamps(self):
        return [conv.odometry_stamp_ns(m) for m in self.msgs]


class Answerer:
    """The controller role: answers each new odom_ned stamp with constant speeds."""

    period_ns = PERIOD_NS      # the control period of the simulator it answers

    def __init__(self, g, speed=HOVER):
        self.g = g
        self.speed = speed
        self.answer = True
        self.states = []           # (stamp, Odometry) of each new stamp
        self.rx = []               # the stamp of every message received (re-sends too)
        self.answered = set()
        self.sent_at = {}          # stamp -> wall time [ns] its answer was sent
        self.pub = g.node.create_publisher(JointState, 'motor_speeds', COMMAND_QOS)
        self.sub = g.node.create_subscription(Odometry, 'odom_ned', self._cb, STATE_QOS)

    def _cb(self, m):
        t = conv.odometry_stamp_ns(m)
        self.rx.append(t)
        if not self.states or t != self.states[-1][0]:
            self.states.append((t, m))
        if self.answer and t not in self.answered:
            self.send(t)

    def send(self, t, speeds=None):
        self.answered.add(t)
        w = np.full(4, self.speed) if speeds is None else np.asarray(speeds, float)
        self.sent_at[t] = time.time_ns()
        self.pub.publish(conv.motor_command_to_joint_state(MotorCommand(w), t))

    def send_raw(self, t, names, velocity):
        m = JointState(name=list(names), velocity=[float(v) for v in velocity])
        conv.ns_to_time(t, m.header.stamp)
        self.pub.publish(m)

    @property
    def last(self):
        return self.states[-1][0] if self.states else None

    def drained(self):
        """The state answering the last answer sent is in: in lockstep nothing else is
        on its way (the condition to wait for after ``answer = False``)."""
        return bool(self.answered) and self.last == max(self.answered) + self.period_ns

    def after(self, t):
        """The stamps received after the first message with stamp t. Marker: when the
        first of them is t again, the simulator re-sent t (it only ever re-sends its
        latest state: every RESEND_PERIOD_S while it waits for an answer, and when it
        resumes), so it held t without stepping, and what it published on this writer
        before has all arrived (in order)."""
        return self.rx[self.rx.index(t) + 1:] if t in self.rx else []


def set_params(g, **values):
    """set_parameters on /dynamics_node through its service (as quad-flight does)."""
    from rcl_interfaces.srv import SetParameters
    cli = g.node.create_client(SetParameters, '/dynamics_node/set_parameters')
    try:
        assert cli.wait_for_service(WAIT_S)
        f = cli.call_async(SetParameters.Request(parameters=[
            Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]))
        assert g.spin_until(f.done)
        return f.result().results
    finally:
        g.node.destroy_client(cli)


@pytest.fixture
def ros(ros_env, tmp_path):
    made = []

    def start(*ros_args, namespace='', name='sim'):
        sim = SimProc(ros_env, tmp_path, *ros_args, name=name)
        g = Graph(ros_env, namespace)
        made.append((sim, g))
        return sim, g

    yield start
    for sim, g in made:
        # always: a graph left open (its executor running) kept its participant, and its
        # publishers, alive into later tests that were given the same domain id
        g.close()
        if sim.p.poll() is not None and sim._f.closed:
            continue                  # closed by the test itself
        started = 'state published at t=0' in sim.log()
        rc = sim.stop()
        assert rc == 0 or not started, \
            f'dynamics_node exit status {rc} after SIGINT:\n{sim.log()[-2000:]}'


# ---------------------------------------------------------------------------
# lockstep: topics, frames, stamps, rejection, rate
# ---------------------------------------------------------------------------


def test_lockstep_topics_frames_rejections_and_stamps(ros):
    sim, g = ros('-p', 'initial_z_ned_m:=-1.0', '-p', 'failsafe_timeout_s:=5.0')
    rec = {name: Recorder(g, name, t) for name, t in
           (('odom', Odometry), ('imu', Imu), ('gps', NavSatFix))}
    clock = Recorder(g, '/clock', Clock, CLOCK_SUB_QOS)
    ans = Answerer(g)
    ans.answer = False

    # Topics and types as documented.
    want = {'/clock': 'rosgraph_msgs/msg/Clock', '/odom_ned': 'nav_msgs/msg/Odometry',
            '/odom': 'nav_msgs/msg/Odometry', '/imu': 'sensor_msgs/msg/Imu',
            '/gps': 'sensor_msgs/msg/NavSatFix'}

    def topics_ok():
        try:
            pubs = g.node.get_publisher_names_and_types_by_node('dynamics_node', '/')
        except NodeNameNonExistentError:     # not discovered yet
            return False
        have = {n: t[0] for n, t in pubs}
        return all(have.get(k) == v for k, v in want.items())
    assert g.spin_until(topics_ok), g.node.get_topic_names_and_types()
    assert g.spin_until(lambda: g.node.count_subscribers('/motor_speeds') == 1)
    # The state at t=0 arrives (re-sent once our publisher / subscriber is seen).
    assert g.spin_until(lambda: ans.last == 0), sim.log()

    # Bad commands for the current stamp: rejected, counted, the sim does not move.
    ok = conv.ROTOR_NAMES
    ans.send_raw(0, ok, [HOVER, math.nan, HOVER, HOVER])
    ans.send_raw(0, ok, [HOVER, HOVER, math.inf, HOVER])
    ans.send_raw(0, ok, [HOVER, -1.0, HOVER, HOVER])
    ans.send_raw(0, ok, [HOVER, HOVER, HOVER])
    ans.send_raw(0, ['a', 'b', 'c', 'd'], [HOVER] * 4)
    ans.send_raw(10 * PERIOD_NS, ok, [HOVER] * 4)  # a stamp from the future
    for kind in ('non_finite', 'negative_speed', 'size', 'names', 'future_stamp'):
        assert g.spin_until(lambda: sim.has(f'rejected motor_speeds ({kind})')), sim.log()
    # Marker: a subscriber made now gets only what is published from now on, i.e. after
    # the simulator handled those commands (logged); it waits at t=0 and re-sends it
    # (to the new subscriber, and every RESEND_PERIOD_S). Had a rejected command stepped
    # it, this would be a later state.
    fresh = Recorder(g, 'odom_ned', Odometry)
    assert g.spin_until(lambda: fresh.msgs), sim.log()
    assert fresh.stamps()[0] == 0, 'a rejected command advanced the sim'
    assert [t for t, _ in ans.states] == [0], 'a rejected command advanced the sim'

    # Lockstep: answer with the hover speed, N cycles.
    ans.answer = True
    ans.send(0)
    n = 600
    assert g.spin_until(lambda: len(ans.states) >= n + 1), sim.log()
    stamps = [t for t, _ in ans.states]
    assert np.all(np.diff(stamps) == PERIOD_NS), 'stamps must advance by exactly one period'
    assert stamps[0] == 0

    # Nothing is published ahead of the answer: the state answering our last answer
    # arrives, then (marker) the simulator re-sends that state, having waited
    # RESEND_PERIOD_S for an answer without stepping.
    ans.answer = False
    assert g.spin_until(ans.drained), sim.log()
    t_last = ans.last
    assert g.spin_until(lambda: ans.after(t_last)), sim.log()
    assert ans.after(t_last)[0] == t_last, 'published ahead of the answer'
    assert all(t <= t_last for r in rec.values() for t in r.stamps())
    assert all(conv.time_to_ns(c.clock) <= t_last for c in clock.msgs)
    ans.answer = True
    ans.send(t_last)
    assert g.spin_until(lambda: ans.last == t_last + PERIOD_NS)
    # (/clock is best-effort depth 1 here, like rclpy's TimeSource: only the newest
    # time is sure to arrive.)
    assert g.spin_until(lambda: any(conv.time_to_ns(c.clock) >= t_last + PERIOD_NS
                                    for c in clock.msgs))
    ans.answer = False
    assert g.spin_until(lambda: t_last + PERIOD_NS in rec['odom'].stamps()
                        and t_last + PERIOD_NS in rec['imu'].stamps())

    # Frames, hover physics, ENU consistency (scipy), IMU, GPS.
    m = dict(ans.states)[t_last + PERIOD_NS]
    assert (m.header.frame_id, m.child_frame_id) == ('map_ned', 'base_link_frd')
    s = conv.odometry_ned_to_state(m)
    assert np.all(np.isfinite(s.p_ned_m)) and abs(s.p_ned_m[2] + 1.0) < 1e-6   # exact hover
    odom = {conv.odometry_stamp_ns(o): o for o in rec['odom'].msgs}
    t_m = conv.odometry_stamp_ns(m)
    e = odom[t_m]
    assert (e.header.frame_id, e.child_frame_id) == ('map', 'base_link')
    q = [m.pose.pose.orientation.x, m.pose.pose.orientation.y, m.pose.pose.orientation.z,
         m.pose.pose.orientation.w]
    qe = [e.pose.pose.orientation.x, e.pose.pose.orientation.y, e.pose.pose.orientation.z,
          e.pose.pose.orientation.w]
    np.testing.assert_allclose(Rotation.from_quat(qe).as_matrix(),
                               M_ENU_NED @ Rotation.from_quat(q).as_matrix() @ M_FLU_FRD,
                               atol=1e-12)
    pe = e.pose.pose.position
    np.testing.assert_allclose([pe.x, pe.y, pe.z], M_ENU_NED @ s.p_ned_m, atol=1e-12)
    imu = rec['imu'].msgs[-1]
    assert imu.header.frame_id == 'base_link'
    assert imu.linear_acceleration.z == pytest.approx(GRAVITY_MPS2, abs=1e-6)   # hover: +g up
    gps = rec['gps'].msgs
    assert gps and gps[-1].header.frame_id == 'base_link'
    gps_stamps = [conv.odometry_stamp_ns(x) for x in gps]
    # 10 Hz sim time; a fix repeated back to back is the held state's re-send (the same
    # message: issue 16, every topic is re-sent while the state waits)
    new = [0] + [i for i in range(1, len(gps)) if gps_stamps[i] != gps_stamps[i - 1]]
    assert all(gps[i] == gps[i - 1] for i in range(1, len(gps)) if i not in new)
    assert np.all(np.diff([gps_stamps[i] for i in new]) == 100_000_000)
    import pymap3d
    lat, lon, alt = pymap3d.ned2geodetic(0.0, 0.0, -1.0, 47.397742, 8.545594, 488.0)
    assert gps[-1].latitude == pytest.approx(lat, abs=1e-9)
    assert gps[-1].altitude == pytest.approx(alt, abs=1e-6)
    assert sim.log().count('waiting for a /motor_speeds publisher') <= 1
    assert 'failsafe' not in sim.log() and 'Traceback' not in sim.log()


class AltitudeHold(Answerer):
    """A state-dependent answer (P-D on altitude), so the run exercises the physics."""

    def send(self, t, speeds=None):
        if speeds is None and self.states and self.states[-1][0] == t:
            s = conv.odometry_ned_to_state(self.states[-1][1])
            e = s.p_ned_m[2] + 1.5                     # > 0: too low
            f = 1.0 + 0.3 * e + 0.2 * s.v_ned_mps[2]
            speeds = np.full(4, HOVER * math.sqrt(max(f, 0.0)))
        super().send(t, speeds)


def _lockstep_run(ros, name, n):
    sim, g = ros('-p', 'initial_z_ned_m:=-1.0', '-p', 'gust_sigma_ned_mps:=[0.5, 0.5, 0.2]',
                 '-p', 'gust_seed:=7', '-p', 'imu_gyro_noise_std_radps:=0.01',
                 '-p', 'noise_seed:=3', name=name)
    imu = Recorder(g, 'imu', Imu)
    ans = AltitudeHold(g)
    assert g.spin_until(lambda: len(ans.states) >= n and len(imu.msgs) >= n), sim.log()
    rows = [(t, conv.odometry_ned_to_state(m)) for t, m in ans.states[:n]]
    gyro = [(conv.odometry_stamp_ns(m), m.angular_velocity.x) for m in imu.msgs[:n]]
    g.close()
    assert sim.stop() == 0
    return rows, gyro


def test_lockstep_is_deterministic(ros):
    a, ga = _lockstep_run(ros, 'a', 250)
    b, gb = _lockstep_run(ros, 'b', 250)
    assert [t for t, _ in a] == [t for t, _ in b]
    for (_, x), (_, y) in zip(a, b):
        for f in ('p_ned_m', 'v_frd_mps', 'q_ned_frd', 'omega_frd_radps'):
            np.testing.assert_array_equal(getattr(x, f), getattr(y, f))
    # Seeded IMU noise (compared on common stamps: the IMU sample at t=0 is published
    # before any subscriber matched and may be missed).
    da, db = dict(ga), dict(gb)
    common = set(da) & set(db)
    assert len(common) > 200 and all(da[t] == db[t] for t in common)
    assert a[-1][1].p_ned_m[2] < -1.05                # it climbs towards -1.5 m
    assert len(set(da.values())) > 200                # the noise is there


# ---------------------------------------------------------------------------
# standalone waiting, failsafe and resynchronisation
# ---------------------------------------------------------------------------


def test_standalone_holds_t0_resending_it_until_a_commander_and_says_so_once(ros):
    """Nobody commanding: the simulator holds the state at t=0 and re-sends it (the same
    message: stamp 0, a new publication each time) every RESEND_PERIOD_S, so a lone
    simulator is visible (issue 16); no failsafe (that needs a commander), said once.
    The wait outlasts startup_timeout_s, after which a failsafe would fire, as the
    simulator's own log stamps show. Started paused and unpaused with the tap expected
    (start_subscribers), so the simulator has matched the tap before it publishes: the
    tap sees every publication. (Its CPU while waiting: bench/bench_sim_node.py.)"""
    timeout = 0.3
    sim, g = ros('-p', f'startup_timeout_s:={timeout}', '-p', f'failsafe_timeout_s:={timeout}',
                 '-p', 'paused:=true')
    tap = g.tap(('/odom_ned', Odometry, STATE_QOS), ('/clock', Clock, STATE_QOS))
    assert g.spin_until(lambda: sim.has('paused: nothing published')), sim.log()
    assert all(r.successful for r in set_params(g, start_subscribers=['/odom_ned=1',
                                                                      '/clock=1'],
                                                paused=False))
    waiting = 'waiting for a /motor_speeds publisher'
    assert g.spin_until(lambda: sim.has(waiting)), sim.log()
    t_wait = sim.said_at(waiting)
    g.spin_until_wall(t_wait + round((timeout + 2 * WATCHDOG_PERIOD_S) * NS))
    assert g.spin_until(lambda: len(tap.rx['/odom_ned']) >= 4), sim.log()
    ans = Answerer(g)
    ans.answer = False
    found = 'publisher found: lockstep running'
    assert g.spin_until(lambda: sim.has(found)), sim.log()
    t_found = sim.said_at(found)
    for topic in ('/odom_ned', '/clock'):
        rx = [r for r in tap.rx[topic] if r[2] < t_found]
        # every publication before the commander is the state t=0, each one new
        assert [r[0] for r in rx] == [0] * len(rx) and len(rx) >= 3, (topic, rx[:5])
        assert [r[1] for r in rx] == list(range(1, len(rx) + 1)), (topic, rx[:5])
        # re-sent on the watchdog's period grid, never faster than RESEND_PERIOD_S
        gaps = np.diff([r[2] for r in rx[1:]]) * 1e-9
        assert np.all(gaps >= RESEND_PERIOD_S - 0.01), (topic, gaps)
    before = sim.log_before(found)
    assert before.count(waiting) == 1
    assert 'failsafe' not in before


def test_failsafe_when_answers_stop_then_resync_then_publisher_gone(ros):
    timeout = 1.0
    sim, g = ros('-p', 'initial_z_ned_m:=-5.0', '-p', f'failsafe_timeout_s:={timeout}')
    ans = Answerer(g)
    assert g.spin_until(lambda: len(ans.states) >= 50), sim.log()
    # The controller stops answering (its publisher stays).
    ans.answer = False
    assert g.spin_until(lambda: sim.has('failsafe (zero): no /motor_speeds answer')), sim.log()
    t_stop = max(ans.answered)
    # Defined in wall time: the timeout runs from the publication of the unanswered state,
    # which follows our last answer, so the failsafe cannot come sooner than this after
    # it (tight); how much later depends on the load (generous).
    waited = (sim.said_at('failsafe (zero)') - ans.sent_at[t_stop]) / NS
    assert timeout - 0.001 <= waited < timeout + 30.0, waited
    assert g.spin_until(lambda: ans.last >= t_stop + 150 * PERIOD_NS), 'no failsafe stepping'
    stamps = [t for t, _ in ans.states]
    assert np.all(np.diff(stamps) == PERIOD_NS)
    # Motors off: the vehicle falls (NED down speed grows).
    v_down = [conv.odometry_ned_to_state(m).v_ned_mps[2] for t, m in ans.states if t > t_stop]
    assert v_down[-1] > 0.5 and v_down[-1] > v_down[len(v_down) // 2] > 0.0
    # Answers come back: lockstep resumes (logged), nothing runs ahead of the answers.
    ans.answer = True
    t_back = ans.last
    ans.send(t_back)
    assert g.spin_until(lambda: sim.has('lockstep resumed')), sim.log()
    assert g.spin_until(lambda: ans.last >= t_back + 20 * PERIOD_NS), sim.log()
    ans.answer = False
    assert g.spin_until(ans.drained), sim.log()
    t_hold = ans.last
    assert g.spin_until(lambda: ans.after(t_hold)), sim.log()
    assert ans.after(t_hold)[0] == t_hold, 'the sim ran ahead of the answers after resynchronising'
    assert sim.log().count('failsafe (zero)') == 1
    # The command publisher disappears: failsafe at once (before the timeout would
    # matter; the reason names the publisher).
    ans.answer = True
    ans.send(t_hold)
    assert g.spin_until(lambda: ans.last > t_hold)
    ans.answer = False
    g.node.destroy_publisher(ans.pub)
    assert g.spin_until(lambda: sim.has('the /motor_speeds publisher disappeared')), sim.log()


# ---------------------------------------------------------------------------
# parameters, params file, namespace, reset, realtime, start-up errors
# ---------------------------------------------------------------------------


def test_params_file_namespace_and_reset(ros, tmp_path):
    pf = tmp_path / 'sim.yaml'
    pf.write_text(textwrap.dedent('''\
        /**:
          ros__parameters:
            control_rate_hz: 250
            initial_z_ned_m: -2.0
            initial_yaw_rad: 0.5
            frame_prefix: uav7/
        '''))
    sim, g = ros('-r', '__ns:=/uav7', '--params-file', str(pf), namespace='/uav7')
    ans = Answerer(g, speed=1.1 * HOVER)           # climbs
    ans.period_ns = 4_000_000                      # 250 Hz
    assert g.spin_until(lambda: len(ans.states) >= 100), sim.log()
    t0, m0 = ans.states[0]
    assert (m0.header.frame_id, m0.child_frame_id) == ('uav7/map_ned', 'uav7/base_link_frd')
    s0 = conv.odometry_ned_to_state(m0)
    assert s0.p_ned_m[2] == -2.0
    assert np.all(np.diff([t for t, _ in ans.states]) == 4_000_000)            # 250 Hz
    yaw = Rotation.from_quat([m0.pose.pose.orientation.x, m0.pose.pose.orientation.y,
                              m0.pose.pose.orientation.z, m0.pose.pose.orientation.w]
                             ).as_euler('ZYX')[0]
    assert yaw == pytest.approx(0.5, abs=1e-12)
    assert conv.odometry_ned_to_state(ans.states[-1][1]).p_ned_m[2] < -2.0     # climbed

    cli = g.node.create_client(Trigger, 'reset')
    assert cli.wait_for_service(WAIT_S)
    ans.answer = False
    assert g.spin_until(ans.drained), sim.log()      # the last state: nothing in flight
    t_before = ans.last
    fut = cli.call_async(Trigger.Request())
    assert g.spin_until(fut.done)
    assert fut.result().success, fut.result().message
    assert g.spin_until(lambda: ans.last > t_before)
    assert ans.last == t_before + 4_000_000, (ans.last, t_before)             # time monotonic
    s = conv.odometry_ned_to_state(ans.states[-1][1])
    np.testing.assert_array_equal(s.p_ned_m, [0.0, 0.0, -2.0])
    np.testing.assert_array_equal(s.v_frd_mps, np.zeros(3))
    ans.answer = True
    ans.send(ans.last)
    assert g.spin_until(lambda: ans.last >= t_before + 10 * 4_000_000)


def test_runtime_parameter_changes(ros):
    sim, g = ros()
    assert g.spin_until(lambda: sim.has('waiting for a'))
    from rcl_interfaces.srv import SetParameters
    cli = g.node.create_client(SetParameters, '/dynamics_node/set_parameters')
    assert cli.wait_for_service(WAIT_S)

    def set_(name, value):
        f = cli.call_async(SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()]))
        assert g.spin_until(f.done)
        return f.result().results[0]

    assert set_('wind_ned_mps', [1.0, 0.0, 0.0]).successful
    r = set_('real_time_factor', 500.0)                # descriptor range, enforced by rclpy
    assert not r.successful and 'range' in r.reason
    r = set_('failsafe_mode', 'explode')               # choices, our callback
    assert not r.successful and 'zero' in r.reason
    r = set_('mode', 'realtime')                        # read-only
    assert not r.successful
    r = set_('wind_ned_mps', [1.0, 2.0])
    assert not r.successful and '3 entries' in r.reason
    assert set_('failsafe_timeout_s', 1.5).successful


def test_realtime_held_until_the_first_command_then_steps_on_wall_clock(ros):
    """realtime with hold_until_first_command (quad-flight --realtime; without it the
    clock runs from the start: test_standalone): the state at t=0 (re-sent), no
    stepping and no failsafe before the first
    command however long that takes (here longer than failsafe_timeout_s, on the
    simulator's own clock); from the first command on it steps on the wall clock:
    gap-free stamps, never faster than real_time_factor x the wall time since that
    command (a bound that holds under any load: its timer fires at most once per
    period boundary), and the failsafe once that command is older than
    failsafe_timeout_s. How closely it keeps up with the factor depends on the machine:
    bench/bench_sim_node.py."""
    rtf, timeout = 0.5, 0.5      # a rate any machine keeps up with: a faster timer shows
    sim, g = ros('-p', 'mode:=realtime', '-p', f'real_time_factor:={rtf}', '-p',
                 'initial_z_ned_m:=-1.0', '-p', f'failsafe_timeout_s:={timeout}',
                 '-p', 'hold_until_first_command:=true')
    tap = g.tap(('/odom_ned', Odometry, STATE_QOS), ('/clock', Clock, STATE_QOS))
    odom = Recorder(g, 'odom_ned', Odometry)
    ans = Answerer(g)
    ans.answer = False
    # No command yet: the state at t=0 (re-sent to late subscribers), no stepping.
    waiting = 'waiting for the first motor_speeds command'
    assert g.spin_until(lambda: sim.has(waiting)), sim.log()
    assert g.spin_until(lambda: odom.msgs and tap.rx['/odom_ned']), sim.log()
    t_wait = sim.said_at(waiting)
    g.spin_until_wall(t_wait + round((timeout + 2 * WATCHDOG_PERIOD_S) * NS))
    # One command: stepping starts.
    ans.send(0)
    assert g.spin_until(lambda: sim.has('first command at t=')), sim.log()
    first = 'first command at t=0.000 s'
    assert sim.has(first), f'realtime stepped before the first command:\n{sim.log()}'
    t_first = sim.said_at(first)
    assert t_first - t_wait >= timeout * NS          # the quiet period, on its own clock
    assert 'failsafe' not in sim.log_before(first)
    # That one command is older than failsafe_timeout_s by now: failsafe, stepping on.
    fs = 'failsafe (zero): no command for 0.5 s'
    assert g.spin_until(lambda: sim.has(fs)), sim.log()
    waited = (sim.said_at(fs) - ans.sent_at[0]) / NS  # from the command, in wall time
    assert timeout - 0.001 <= waited < timeout + 30.0, waited
    t_fs = sim.said_at(fs)
    assert g.spin_until(lambda: tap.after('/clock', t_fs + 500_000_000)), sim.log()
    for topic in ('/odom_ned', '/clock'):
        rx = list(tap.rx[topic])
        k = next(i for i, r in enumerate(rx) if r[0] > 0)
        # everything before the first step (in order: all of it is in) is the state t=0,
        # and the first step came after the first command
        assert all(r[0] == 0 for r in rx[:k]), (topic, rx[:k])
        assert rx[k][2] > t_first, f'{topic}: stepped before the first command'
        stamps = [r[0] for r in rx[k:]]
        # (the tap's odom_ned reader is matched by the simulator, as the t=0 it got shows;
        # its /clock reader may have been matched only after a few steps)
        assert np.all(np.diff(stamps) == PERIOD_NS), topic
        assert stamps[0] == PERIOD_NS or topic == '/clock', (topic, stamps[:3])
        ahead = [(t, src) for t, _, src in rx[k:] if t > rtf * (src - t_first) + PERIOD_NS]
        assert not ahead, f'{topic}: faster than {rtf}x real time: {ahead[:3]}'


# ---------------------------------------------------------------------------
# Ctrl-C while callbacks run (quad_ros.common.StopRequest / run_node)
# ---------------------------------------------------------------------------


def _assert_quiet_exit(proc, name, signalled=False):
    """``signalled``: SIGINT was sent already; wait without a second one (a second
    SIGINT during the interpreter's finalization, where Python has restored SIG_DFL,
    kills the process: status -2. A terminal's Ctrl-C is one signal)."""
    if signalled:
        try:
            proc.p.wait(20.0)
        except subprocess.TimeoutExpired:
            pass
    rc = proc.stop(timeout=20.0)
    log = proc.log()
    assert rc == 0, f'{name}: exit status {rc} after SIGINT:\n{log[-3000:]}'
    assert 'Traceback' not in log and 'FATAL' not in log, f'{name}:\n{log[-3000:]}'


@pytest.mark.parametrize('executor, rounds', [('events', 3), ('single', 1)])
def test_sigint_while_callbacks_run_exits_cleanly(ros_env, tmp_path, executor, rounds):
    """SIGINT to a simulator that is busy in its step callback all the time (realtime at
    100x, commanded once: it cannot keep up, so the timer callback runs back to back and
    the signal lands inside a callback, where each step publishes four messages).
    rclpy's own handler used to shut the context down behind the running callback
    (FATAL "Exception in 'timers' callback: ... publisher's context is invalid",
    traceback, often status 1) or raise KeyboardInterrupt in it. Now: status 0, no
    traceback, no FATAL. Runtime ~2-3 s per round."""
    env = dict(ros_env, QUAD_FLIGHT_EXECUTOR=executor)
    for i in range(rounds):
        sim = SimProc(env, tmp_path, '-p', 'mode:=realtime', '-p', 'real_time_factor:=100.0',
                      '-p', 'failsafe_timeout_s:=3600.0', name=f'busy_{executor}_{i}')
        g = Graph(ros_env)
        try:
            clock = Recorder(g, '/clock', Clock, CLOCK_SUB_QOS)
            pub = g.node.create_publisher(JointState, 'motor_speeds', COMMAND_QOS)
            assert g.spin_until(lambda: pub.get_subscription_count() > 0, 60), sim.log()
            pub.publish(conv.motor_command_to_joint_state(MotorCommand(np.full(4, HOVER)), 0))
            # 0.5 s of sim time = 250 steps run back to back: callbacks all the time.
            assert g.spin_until(lambda: clock.msgs and conv.time_to_ns(clock.msgs[-1].clock)
                                >= 500_000_000, 60), sim.log()[-3000:]
            _assert_quiet_exit(sim, f'dynamics_node ({executor}, round {i})')
        finally:
            g.close()
            if sim.p.poll() is None:
                sim.stop()


def test_sigint_to_the_whole_stack_in_flight_exits_cleanly(ros_env, tmp_path):
    """recorder, planner_node, controller_node and dynamics_node flying the hover scenario
    in lockstep (as fast as the graph allows, so every node is in callbacks most of the
    time); SIGINT to all of them at once, as Ctrl-C in a terminal does: every one exits
    with status 0 without a traceback or FATAL line. Runtime ~5 s."""
    scenario = str(Path(__file__).resolve().parents[1] / 'quad_mission' / 'scenarios'
                   / 'hover.yaml')
    procs = {
        'recorder': SimProc(ros_env, tmp_path, '--params-file', scenario, '-p',
                            f'output:={tmp_path / "stack.mcap"}', name='recorder',
                            exe=str(BIN / 'recorder')),
        'planner_node': SimProc(ros_env, tmp_path, '--params-file', scenario,
                                name='planner', exe=str(BIN / 'planner_node')),
        'controller_node': SimProc(ros_env, tmp_path, '--params-file', scenario,
                                   name='controller', exe=str(BIN / 'controller_node')),
        'dynamics_node': SimProc(ros_env, tmp_path, '--params-file', scenario, name='sim'),
    }
    g = Graph(ros_env)
    try:
        clock = Recorder(g, '/clock', Clock, CLOCK_SUB_QOS)
        # In flight: sim time advancing under the controller's commands.
        assert g.spin_until(lambda: clock.msgs and conv.time_to_ns(clock.msgs[-1].clock)
                            >= 1_000_000_000, 90), procs['dynamics_node'].log()[-3000:]
        for p in procs.values():
            assert p.p.poll() is None, p.log()
    finally:
        g.close()
        for p in procs.values():
            if p.p.poll() is None:
                p.p.send_signal(signal.SIGINT)
    for name, p in procs.items():
        _assert_quiet_exit(p, name, signalled=True)
    assert 'lockstep running' in procs['dynamics_node'].log()


@pytest.mark.parametrize('args, words', [
    (['-p', 'control_rate_hz:=333'], 'control_rate_hz'),
    (['-p', 'real_time_factor:=0.0'], 'real_time_factor'),
    (['-p', 'real_time_factor:=2'], 'floating-point'),
    (['-p', 'mode:=fast'], 'mode'),
    (['-p', 'vehicle:=/nonexistent/quad.yaml'], 'vehicle'),
    (['-p', 'initial_z_ned_m:=1.0'], 'below the ground'),
    (['-p', 'use_sim_time:=true'], 'use_sim_time'),
    (['--params-file', '/nonexistent/params.yaml'], 'params file'),
])
def test_bad_startup_parameter_gives_one_line_and_nonzero_exit(ros_env, args, words):
    r = subprocess.run([SIM, '--ros-args', *args], env=ros_env, capture_output=True, text=True,
                       timeout=30)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith('dynamics_node: error:') and words in lines[0], lines[0]
    assert 'Traceback' not in r.stdout + r.stderr


def test_help_lists_parameters_without_ros(ros_env):
    r = subprocess.run([SIM, '--help'], env=ros_env, capture_output=True, text=True, timeout=30)
    assert r.returncode == 0
    for p in ('mode', 'physics_rate_hz', 'failsafe_timeout_s', 'home_lat_deg', 'wind_ned_mps'):
        assert f'  {p} (default' in r.stdout


def test_module_entry_point_runs(ros_env):
    r = subprocess.run([sys.executable, '-m', 'quad_sim.node', '--help'], env=ros_env,
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 0 and 'failsafe_mode' in r.stdout


# ---------------------------------------------------------------------------
# quad_ros.common: discovery default, parameter helpers, rejection counter
# ---------------------------------------------------------------------------

_PROBE = r'''
import json, os, sys
os.environ.pop('ROS_AUTOMATIC_DISCOVERY_RANGE', None)
from quad_ros.common import default_localhost_discovery
print(default_localhost_discovery(), file=sys.stderr)
import rclpy
rclpy.init(domain_id=int(sys.argv[1]))
node = rclpy.create_node('probe')
inodes = set()
for fd in os.listdir('/proc/self/fd'):
    try:
        link = os.readlink(f'/proc/self/fd/{fd}')
    except OSError:
        continue
    if link.startswith('socket:['):
        inodes.add(link[8:-1])
ports = []
for line in open('/proc/self/net/udp').read().splitlines()[1:]:
    f = line.split()
    if f[9] in inodes:
        ports.append(int(f[1].split(':')[1], 16))
print(json.dumps(sorted(ports)))
node.destroy_node(); rclpy.shutdown()
'''


def test_localhost_discovery_set_in_process_is_honoured(ros_env):
    """default_localhost_discovery() sets the variable in os.environ after the
    interpreter started (the ROS wheels re-exec Python at start-up, so this is the
    environment rmw really reads). With LOCALHOST, Fast DDS does not open the
    SPDP multicast port 7400 + 250 * domain (with the SUBNET default it does, as
    checked by hand; not run here so that every test participant stays on
    loopback), while its unicast ports are open."""
    env = {k: v for k, v in ros_env.items() if k != 'ROS_AUTOMATIC_DISCOVERY_RANGE'}
    d = int(ros_env['ROS_DOMAIN_ID'])
    r = subprocess.run([sys.executable, '-c', _PROBE, str(d)], env=env, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert 'LOCALHOST' in r.stderr
    ports = json.loads(r.stdout.strip().splitlines()[-1])
    unicast_meta = 7400 + 250 * d + 10          # SPDP unicast port of participant 0
    assert unicast_meta in ports or unicast_meta + 2 in ports, ports
    assert 7400 + 250 * d not in ports, f'multicast discovery port open: {ports}'


def test_default_localhost_discovery_keeps_user_choice(monkeypatch):
    from quad_ros.common import default_localhost_discovery
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'OFF')
    assert default_localhost_discovery() == 'OFF'
    monkeypatch.delenv('ROS_AUTOMATIC_DISCOVERY_RANGE')
    assert default_localhost_discovery() == 'LOCALHOST'


def test_default_ros_environment_sets_the_fastdds_profile_unless_the_user_chose(monkeypatch):
    """The project's Fast DDS profile is used by default, never over a user's file or
    with another RMW. (That it takes effect: test_entry's flush test, whose running
    subscriber acknowledges within FLUSH_TIMEOUT_S only with the 50 ms heartbeat.)"""
    from quad_ros.common import FASTDDS_PROFILE, FASTDDS_PROFILE_ENVS, default_ros_environment
    import xml.etree.ElementTree as ET
    period = ET.parse(FASTDDS_PROFILE).getroot().find('.//{*}heartbeatPeriod')
    assert period.find('{*}nanosec').text == '50000000'      # the file parses; 50 ms
    for k in FASTDDS_PROFILE_ENVS + ('RMW_IMPLEMENTATION',):
        monkeypatch.delenv(k, raising=False)
    default_ros_environment()
    assert all(os.environ[k] == str(FASTDDS_PROFILE) for k in FASTDDS_PROFILE_ENVS)
    for k in FASTDDS_PROFILE_ENVS:
        monkeypatch.delenv(k)
    monkeypatch.setenv('FASTRTPS_DEFAULT_PROFILES_FILE', '/users/own.xml')
    default_ros_environment()
    assert os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] == '/users/own.xml'
    assert 'FASTDDS_DEFAULT_PROFILES_FILE' not in os.environ
    monkeypatch.delenv('FASTRTPS_DEFAULT_PROFILES_FILE')
    monkeypatch.setenv('RMW_IMPLEMENTATION', 'rmw_cyclonedds_cpp')
    default_ros_environment()
    assert not any(k in os.environ for k in FASTDDS_PROFILE_ENVS)


def test_rejection_counter_throttles_per_kind():
    logged = []

    class L:
        def warning(self, s):
            logged.append(s)

    now = [0.0]
    c = RejectionCounter(L(), 'motor_speeds', period_s=5.0, clock=lambda: now[0])
    for _ in range(10):
        c.reject('non_finite', 'nan')
    c.reject('size', '3 entries')
    now[0] = 4.9
    c.reject('non_finite', 'nan')
    assert len(logged) == 2
    now[0] = 5.1
    c.reject('non_finite', 'nan')
    assert len(logged) == 3 and '[12 non_finite rejections so far]' in logged[-1]
    assert c.counts == {'non_finite': 12, 'size': 1} and c.total == 13


def test_declare_parameters_ranges_choices_and_messages(ros_env):
    specs = (ParamSpec('rate_hz', 100, 'rate [Hz]', min=1, max=1000),
             ParamSpec('gain', 0.5, 'gain [-]', min=0.0, max=1.0),
             ParamSpec('mode', 'a', 'mode', choices=('a', 'b')),
             ParamSpec('fixed', 1.0, 'read-only value', read_only=True))
    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(ros_env['ROS_DOMAIN_ID']),
               signal_handler_options=SignalHandlerOptions.NO)
    try:
        def node(**over):
            return rclpy.create_node(
                'p', context=ctx, start_parameter_services=False,
                parameter_overrides=[Parameter(k, value=v) for k, v in over.items()])

        n = node(gain=0.25)
        changes = []
        vals = declare_parameters(n, specs, on_change=lambda c: changes.append(c) or None)
        assert vals == {'rate_hz': 100, 'gain': 0.25, 'mode': 'a', 'fixed': 1.0}
        d = n.describe_parameter('gain')
        assert d.floating_point_range[0].from_value == 0.0 and d.description == 'gain [-]'
        assert n.describe_parameter('fixed').read_only
        assert not n.set_parameters([Parameter('gain', value=2.0)])[0].successful
        assert not n.set_parameters([Parameter('mode', value='c')])[0].successful
        assert not n.set_parameters([Parameter('fixed', value=2.0)])[0].successful
        assert not n.set_parameters([Parameter('gain', value=math.nan)])[0].successful
        assert changes == []
        assert n.set_parameters([Parameter('mode', value='b')])[0].successful
        assert changes == [{'mode': 'b'}]
        n.destroy_node()
        for over, words in (({'rate_hz': 5000}, "'rate_hz'"), ({'mode': 'z'}, 'one of'),
                            ({'gain': 1}, 'floating-point')):
            n = node(**over)
            with pytest.raises(StartupError) as e:
                declare_parameters(n, specs)
            assert words in str(e.value) and '\n' not in str(e.value)
            n.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def test_qos_profiles_and_clock_compatibility(ros_env):
    from rclpy.qos import (DurabilityPolicy, QoSCompatibility, ReliabilityPolicy,
                           qos_check_compatible)
    from quad_ros import qos
    assert qos.STATE_QOS.reliability == ReliabilityPolicy.RELIABLE and qos.STATE_QOS.depth == 1000
    assert qos.COMMAND_QOS.reliability == ReliabilityPolicy.RELIABLE
    assert qos.PLAN_QOS.durability == DurabilityPolicy.TRANSIENT_LOCAL and qos.PLAN_QOS.depth == 1
    # What rclpy's own TimeSource subscribes /clock with, read from a live node.
    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(ros_env['ROS_DOMAIN_ID']),
               signal_handler_options=SignalHandlerOptions.NO)
    try:
        n = rclpy.create_node('ts', context=ctx, start_parameter_services=False,
                              parameter_overrides=[Parameter('use_sim_time', value=True)])
        infos = n.get_subscriptions_info_by_topic('/clock')
        assert len(infos) == 1
        ts_qos = infos[0].qos_profile
        assert ts_qos.reliability == ReliabilityPolicy.BEST_EFFORT
        assert ts_qos.reliability == qos.CLOCK_SUB_QOS.reliability
        assert ts_qos.durability == qos.CLOCK_SUB_QOS.durability
        reliable_sub = qos.STATE_QOS
        # (Graph-info profiles report deadline/lease as 'Infinite', which the checker
        # misreads, so the TimeSource-like profile is compared.)
        for sub in (qos.CLOCK_SUB_QOS, reliable_sub):
            assert qos_check_compatible(qos.CLOCK_PUB_QOS, sub)[0] != QoSCompatibility.ERROR
        # A best-effort /clock publisher would not serve a reliable subscriber.
        assert qos_check_compatible(qos.CLOCK_SUB_QOS, reliable_sub)[0] == QoSCompatibility.ERROR
        n.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)

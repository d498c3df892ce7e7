"""Topic-level integration tests: the real executables (dynamics_node, planner_node,
controller_node, recorder) as subprocesses, talked to over topics from this process.

Each world (a set of node processes on its own ROS_DOMAIN_ID, localhost discovery) is
started the way quad-flight starts it: recorder, planner, controller and a paused
simulator; once they and this test's probe node are in the graph, the simulator is
unpaused through its start gate (start_subscribers), so every subscriber of its topics
gets every state from t = 0. A probe node in this process, spun in a background thread,
subscribes to every stack topic. Conditions are waited for with timeouts (no fixed sleeps);
at the end every process gets SIGINT and must exit with status 0.

Independent oracles: the tracking error is computed here from the raw message fields
(p_odom - translation of the covering setpoint point), the ENU/NED equivalence with
scipy's Rotation and hand-written axis permutations, determinism by comparing serialized
bytes, lossless recording against every step of the lockstep (mcap's own reader). The
tracking bounds are ~10x of what is achieved (measured values beside them): RMS < 0.017 mm,
max < 0.034 mm on the figure-8 (the drag-aware reference).

Worlds (module-scoped, shared by the tests that inspect them):
* figure8: 8 s of the figure-8 scenario, recorded (topics, frames, rates, odom vs odom_ned,
  tracking, lossless recording, recording analysis);
* a second, shorter figure-8 run for determinism (byte-identical odom_ned payloads);
* hover: hover, a goal on goal_pose, kill -9 of the controller (sim failsafe) and a
  restarted controller that recovers.
"""
from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from helpers_ros import NS, WAIT_S, Proc, cdr_stamp_ns, make_env, node_argv, stamp_ns
from quad_mission.gate import GRAPH_SETTLE_S   # the CLI's start-gate settle time

DT_NS = 2_000_000                   # control period of the scenarios (500 Hz)
GPS_NS = NS // 10                   # 10 Hz GPS
# Live figure-8 tracking error, measured: RMS 0.0017 mm, max 0.00342 mm over 4001 steps,
# the same on every run (lockstep is deterministic), with the planner's drag-aware
# reference (the default since issue 17; it was RMS 0.461 mm, max 0.742 mm without it).
# Bounds ~10x of that, so losing the drag feed-forward (270x the error) fails.
FIGURE8_RMS_BOUND_M = 0.000017
FIGURE8_MAX_BOUND_M = 0.000034
FIG8_FLIGHT_S = 8.0                 # planner duration_s of the figure-8 world (2 s ramps)
FIG8_STOP_S = FIG8_FLIGHT_S + 0.2   # the figure-8 world is stopped at this sim time
# dynamics_node recorder_max_lead_steps (default): the simulator never publishes a state
# more than this many steps past the slowest recorder's report, so when it is stopped the
# recording reaches at least FIG8_STOP_S minus that (10 steps more for the order of the
# topics within a step)
RECORDER_LEAD_STEPS = 200
REC_END_MIN_NS = int(FIG8_STOP_S * NS) - (RECORDER_LEAD_STEPS + 10) * DT_NS


# ---------------------------------------------------------------------------
# the probe node (this process)
# ---------------------------------------------------------------------------

class Probe:
    """rclpy node in its own context (the world's domain), spun in a thread; records the
    serialized messages of every stack topic in arrival order (raw subscriptions, so a
    Python probe keeps up with five 500 Hz streams); ``msgs[topic]`` deserializes lazily."""

    TOPICS = ('odom_ned', 'odom', 'imu', 'gps', 'motor_speeds', 'setpoint', 'planned_path',
              'clock', 'rosout')

    def __init__(self, env: dict):
        import rclpy
        from nav_msgs.msg import Odometry, Path as PathMsg
        from rcl_interfaces.msg import Log
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import Imu, JointState, NavSatFix
        from trajectory_msgs.msg import MultiDOFJointTrajectory

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=int(env['ROS_DOMAIN_ID']))
        self.node = rclpy.create_node('probe', context=self.ctx)
        self.cv = threading.Condition()
        self.raw = {t: [] for t in self.TOPICS}
        reliable = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.types = {'odom_ned': (Odometry, reliable), 'odom': (Odometry, reliable),
                      'imu': (Imu, reliable), 'gps': (NavSatFix, reliable),
                      'motor_speeds': (JointState, reliable),
                      'setpoint': (MultiDOFJointTrajectory, reliable),
                      'planned_path': (PathMsg, latched), 'clock': (Clock, reliable),
                      'rosout': (Log, QoSProfile(depth=1000))}
        for t, (cls, qos) in self.types.items():
            self.node.create_subscription(cls, '/' + t, self._cb(t), qos, raw=True)
        self.msgs = _LazyMessages(self)
        self.goal_pub = None
        # Created before the executor thread starts spinning this node.
        from rcl_interfaces.srv import SetParameters
        self.set_params_cli = self.node.create_client(SetParameters,
                                                      '/dynamics_node/set_parameters')
        from rclpy.experimental import EventsExecutor
        self.ex = EventsExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        try:
            while self.ctx.ok():
                self.ex.spin_once(0.1)
        except Exception:  # noqa: BLE001 - context shut down
            pass

    def _cb(self, topic):
        lst = self.raw[topic]
        cv = self.cv

        def cb(data):
            lst.append(data)
            if topic == 'odom_ned' or topic == 'rosout':
                with cv:
                    cv.notify_all()
        return cb

    def wait_until(self, pred, timeout_s: float = WAIT_S, what: str = 'condition',
                   procs=()) -> None:
        end = time.monotonic() + timeout_s
        with self.cv:
            while not pred():
                left = end - time.monotonic()
                dead = [p for p in procs if not p.alive()]
                if dead:
                    pytest.fail(f'{dead[0].name} exited while waiting for {what}:\n'
                                + dead[0].text()[-2000:])
                if left <= 0:
                    pytest.fail(f'timed out after {timeout_s} s waiting for {what}')
                self.cv.wait(min(left, 0.2))

    def latest_odom_ns(self) -> int:
        m = self.raw['odom_ned']
        return cdr_stamp_ns(m[-1]) if m else -1

    def graph_has(self, node_names, subscriptions=()) -> bool:
        names = {n for n, _ in self.node.get_node_names_and_namespaces()}
        if not set(node_names) <= names:
            return False
        for topic, who in subscriptions:
            if who not in {i.node_name for i in self.node.get_subscriptions_info_by_topic(topic)}:
                return False
        return True

    def wait_graph(self, node_names, subscriptions=(), procs=(), timeout_s=WAIT_S):
        end = time.monotonic() + timeout_s
        while not self.graph_has(node_names, subscriptions):
            dead = [p for p in procs if not p.alive()]
            if dead:
                pytest.fail(f'{dead[0].name} exited during start-up:\n' + dead[0].text()[-2000:])
            if time.monotonic() > end:
                pytest.fail(f'graph incomplete after {timeout_s} s: nodes '
                            f'{self.node.get_node_names_and_namespaces()}')
            with self.cv:
                self.cv.wait(0.1)

    def unpause_sim(self, sim_topics, procs=(), timeout_s: float = WAIT_S) -> None:
        """Open the simulator's start gate as quad-flight does (quad_mission.gate.open_gate,
        unpause_values): ``start_subscribers`` = the subscription counts this process sees
        on the simulator's topics, so the simulator holds its first state until it has
        itself matched as many (this process seeing a subscription does not prove the
        simulator's writer matched it), then ``paused`` = false."""
        from rclpy.parameter import Parameter
        from rcl_interfaces.srv import SetParameters

        from quad_mission.gate import unpause_values
        self.wait_until(self.set_params_cli.service_is_ready, timeout_s,
                        'the simulator\'s set_parameters service', procs)
        values = unpause_values(self.node, sim_topics)
        fut = self.set_params_cli.call_async(SetParameters.Request(parameters=[
            Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]))
        self.wait_until(fut.done, timeout_s, 'the simulator to unpause', procs)
        assert all(r.successful for r in fut.result().results), fut.result().results

    def send_goal_enu(self, p_enu, yaw_enu_rad=0.0):
        from geometry_msgs.msg import PoseStamped
        if self.goal_pub is None:
            self.goal_pub = self.node.create_publisher(PoseStamped, '/goal_pose', 10)
        m = PoseStamped()
        m.header.frame_id = 'map'
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(x) for x in p_enu)
        m.pose.orientation.z = math.sin(yaw_enu_rad / 2)
        m.pose.orientation.w = math.cos(yaw_enu_rad / 2)
        self.goal_pub.publish(m)

    def close(self):
        self.ctx.try_shutdown()
        self.thread.join(5)
        self.ex.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


class _LazyMessages:
    """probe.msgs[topic]: the messages received so far, deserialized (cached)."""

    def __init__(self, probe):
        self._p = probe
        self._done = {t: [] for t in probe.TOPICS}

    def __getitem__(self, topic):
        from rclpy.serialization import deserialize_message
        raw, done = self._p.raw[topic], self._done[topic]
        cls = self._p.types[topic][0]
        for data in raw[len(done):len(raw)]:
            done.append(deserialize_message(data, cls))
        return list(done)


# ---------------------------------------------------------------------------
# setpoint lookup from raw message fields (independent of quad_ros.conversions)
# ---------------------------------------------------------------------------

def reference_positions(setpoint_msgs) -> dict:
    """{t_ns: p_ned_ref (3,)} from every received horizon (header.stamp + time_from_start,
    transforms[0].translation). Later messages overwrite earlier ones (in lockstep the
    horizons overlap with identical values, which is checked)."""
    ref = {}
    for m in setpoint_msgs:
        t0 = stamp_ns(m.header.stamp)
        for pt in m.points:
            t = t0 + pt.time_from_start.sec * NS + pt.time_from_start.nanosec
            tr = pt.transforms[0].translation
            p = np.array([tr.x, tr.y, tr.z])
            if t in ref:
                assert np.array_equal(ref[t], p), f'overlapping horizons disagree at {t} ns'
            ref[t] = p
    return ref


def odom_positions(odom_msgs) -> dict:
    """{stamp ns: p_ned} (the first of repeated stamps; repeats must be identical)."""
    out = {}
    for m in odom_msgs:
        t = stamp_ns(m.header.stamp)
        p = m.pose.pose.position
        v = np.array([p.x, p.y, p.z])
        if t in out:
            assert np.array_equal(out[t], v), f'two different states stamped {t} ns'
        else:
            out[t] = v
    return out


def tracking_errors(odom: dict, ref: dict, stamps) -> np.ndarray:
    return np.array([np.linalg.norm(odom[t] - ref[t]) for t in stamps])


# ---------------------------------------------------------------------------
# worlds
# ---------------------------------------------------------------------------

class World:
    def __init__(self, tmp: Path, env: dict):
        self.tmp, self.env = tmp, env
        self.procs: dict[str, Proc] = {}
        self.probe = Probe(env)

    def start(self, name, argv):
        self.procs[name] = Proc(name, argv, self.env, self.tmp)
        return self.procs[name]

    def start_stack(self, scenario: str, mcap: Path | None, planner=None, sim=None,
                    controller=None):
        """recorder + planner + controller + a paused simulator; once the whole graph is
        connected (held for GRAPH_SETTLE_S), unpause it as quad-flight's start gate does
        (Probe.unpause_sim), so the probe and the recorder see every state from t = 0."""
        if mcap is not None:
            self.start('recorder', node_argv('recorder', scenario, {
                'output': str(mcap), 'discovery_period_s': 0.1}))
        self.start('planner', node_argv('planner_node', scenario, planner))
        self.start('controller', node_argv('controller_node', scenario, controller))
        self.start('sim', node_argv('dynamics_node', scenario, {**(sim or {}), 'paused': True}))
        sim_topics = ['/odom_ned', '/odom', '/imu', '/gps', '/clock']
        subs = [('/setpoint', 'controller'), ('/odom_ned', 'controller'),
                ('/odom_ned', 'planner')] + [(t, 'probe') for t in sim_topics]
        if mcap is not None:
            subs += [('/setpoint', 'recorder'), ('/motor_speeds', 'recorder'),
                     ('/planned_path', 'recorder')] + [(t, 'recorder') for t in sim_topics]
        names = {'planner', 'controller', 'dynamics_node'} | (
            {'recorder'} if mcap is not None else set())
        procs = list(self.procs.values())
        self.probe.wait_graph(names, subs, procs)
        # require the complete graph to hold for a moment (as quad-flight does), then
        # unpause with start_subscribers: this process seeing the subscriptions does not
        # prove the simulator's writers matched them
        held_since = [None]

        def settled():
            if not self.probe.graph_has(names, subs):
                held_since[0] = None
                return False
            held_since[0] = held_since[0] or time.monotonic()
            return time.monotonic() - held_since[0] >= GRAPH_SETTLE_S
        self.probe.wait_until(settled, WAIT_S, 'a settled graph', procs)
        self.probe.unpause_sim(sim_topics, procs)

    def wait_sim_time(self, t_s: float, timeout_s: float = WAIT_S):
        t_ns = int(round(t_s * NS))
        self.probe.wait_until(lambda: self.probe.latest_odom_ns() >= t_ns, timeout_s,
                              f'sim time {t_s} s', list(self.procs.values()))

    def stop_all(self) -> dict:
        """Simulator, then planner / controller, then recorder; exit statuses."""
        codes = {}
        for name in ('sim', 'planner', 'controller', 'recorder'):
            if name in self.procs:
                codes[name] = self.procs[name].stop()
        return codes

    def close(self):
        for p in self.procs.values():
            if p.alive():
                p.p.kill()
                p.p.wait()
        self.probe.close()


@pytest.fixture(scope='module')
def figure8(tmp_path_factory):
    """8 s figure-8 (2 s ramps), recorded. Yields (world, mcap, exit codes)."""
    tmp = tmp_path_factory.mktemp('figure8')
    w = World(tmp, make_env())
    mcap = tmp / 'figure8.mcap'
    try:
        w.start_stack('figure8', mcap, planner={'duration_s': FIG8_FLIGHT_S})
        w.wait_sim_time(FIG8_STOP_S)
        codes = w.stop_all()
        yield w, mcap, codes
    finally:
        w.close()


def test_nodes_exit_cleanly_after_sigint(figure8):
    w, _, codes = figure8
    assert codes == {'sim': 0, 'planner': 0, 'controller': 0, 'recorder': 0}, \
        {k: w.procs[k].text()[-1500:] for k, c in codes.items() if c != 0}


def test_recording_carries_every_nodes_parameters(figure8):
    """Issue 17: the recording says what made it. Each node's start-up parameter record
    is in the file as MCAP metadata (quad_record.provenance), the /quad_flight/parameters
    topic is not a channel, and the records hold what the nodes ran with: the
    controller's gains are the crazyflie defaults, the planner's trajectory is the one
    asked for, the recorded vehicle rebuilds the built-in crazyflie field by field."""
    import dataclasses

    from quad_control.gains import default_gains
    from quad_core.vehicle import VehicleParams, load_vehicle, vehicle_from_dict
    from quad_record.provenance import read_provenance
    from quad_record.reader import Recording
    _, mcap, _ = figure8
    prov = read_provenance(mcap)
    assert prov.skipped == ()
    assert prov.recording['recorder'] == '/recorder' and prov.recording['time'] == 'sim'
    assert prov.recording['version'] not in ('', 'unknown')
    assert set(prov.nodes) == {'/dynamics_node', '/planner', '/controller', '/recorder'}
    assert '/quad_flight/parameters' not in Recording(mcap).scan_channels()
    ctl = prov.at('/controller').parameters
    want = default_gains('crazyflie').to_dict()
    assert [ctl[k] for k in ('kp_pos', 'kv_pos', 'kR')] == [
        [float(x) for x in want[k]] for k in ('kp_pos', 'kv_pos', 'kR')]
    assert ctl['rotor_speed_model'] == 'lag' and ctl['vehicle'] == 'crazyflie'
    assert prov.at('/planner').parameters['trajectory'] == 'figure8'
    veh = vehicle_from_dict(prov.at('/dynamics_node').extra['vehicle_definition'])
    ref = load_vehicle('crazyflie')
    for f in dataclasses.fields(VehicleParams):
        np.testing.assert_array_equal(getattr(veh, f.name), getattr(ref, f.name), f.name)
    # the start gate's unpause is a recorded run-time change of the simulator, at t = 0
    changes = [d for d in prov.history('/dynamics_node') if d.changed]
    assert any('paused' in d.changed and d.parameters['paused'] is False and d.t_ns == 0
               for d in changes), changes


def test_controller_in_the_loop_replay_is_a_regression_test(figure8):
    """Issue 17: ``replay --controller-in-the-loop`` rebuilds the controller from the
    recorded parameters, with no flags, and on unchanged code reproduces every recorded
    command (goal <= 1e-6 rad/s; this code gives 0: the same floating-point operations);
    a changed gain differs, is reported with where and how much, and exits 4."""
    import json
    import subprocess
    import sys
    from quad_record.reader import Recording
    _, mcap, _ = figure8
    n_cmd = sum(1 for m in Recording(mcap).messages({'/motor_speeds'}))
    r = subprocess.run([sys.executable, '-m', 'quad_record.replay', str(mcap),
                        '--controller-in-the-loop', '--json'], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    print(f'\ncontroller in the loop, unchanged: {d["n_steps"]} steps, max |diff| '
          f'{d["max_abs_diff_all_radps"]:.3g} rad/s')
    assert d['n_steps'] == n_cmd and d['skipped'] == 0
    assert d['max_abs_diff_all_radps'] <= 1e-6 and d['n_over'] == 0
    r = subprocess.run([sys.executable, '-m', 'quad_record.replay', str(mcap),
                        '--controller-in-the-loop', '--set', 'kp_pos=[40, 40, 48]'],
                       capture_output=True, text=True, timeout=300)
    print(r.stdout)
    assert r.returncode == 4, r.stderr
    assert 'differs from the recording by' in r.stderr and 'max-diff 1e-06' in r.stderr
    assert 'steps differ by more than 1e-06 rad/s, the first at t =' in r.stdout


def test_topic_names_and_types(figure8):
    w, mcap, _ = figure8
    from quad_record.reader import Recording
    channels = Recording(mcap).scan_channels()
    want = {'/odom_ned': 'nav_msgs/msg/Odometry', '/odom': 'nav_msgs/msg/Odometry',
            '/imu': 'sensor_msgs/msg/Imu', '/gps': 'sensor_msgs/msg/NavSatFix',
            '/clock': 'rosgraph_msgs/msg/Clock', '/motor_speeds': 'sensor_msgs/msg/JointState',
            '/setpoint': 'trajectory_msgs/msg/MultiDOFJointTrajectory',
            '/planned_path': 'nav_msgs/msg/Path'}
    got = {t: c.schema_name for t, c in channels.items()}
    assert {t: got.get(t) for t in want} == want
    # the probe received every stream
    for t in ('odom_ned', 'odom', 'imu', 'gps', 'motor_speeds', 'setpoint', 'planned_path',
              'clock'):
        assert w.probe.msgs[t], f'probe received nothing on {t}'


def test_frame_ids(figure8):
    m = figure8[0].probe.msgs
    assert {(x.header.frame_id, x.child_frame_id) for x in m['odom_ned']} == {('map_ned', 'base_link_frd')}
    assert {(x.header.frame_id, x.child_frame_id) for x in m['odom']} == {('map', 'base_link')}
    assert {x.header.frame_id for x in m['imu']} == {'base_link'}
    assert {x.header.frame_id for x in m['setpoint']} == {'map_ned'}
    assert {x.header.frame_id for x in m['planned_path']} == {'map'}
    assert {tuple(x.name) for x in m['motor_speeds']} == {('rotor_0', 'rotor_1', 'rotor_2', 'rotor_3')}


def _not_resent(msgs: list) -> list:
    """msgs without the re-sends: a message equal to the one before it is the simulator's
    re-send of a held state (issue 16: every topic, as the same message)."""
    return [x for i, x in enumerate(msgs) if i == 0 or x != msgs[i - 1]]


def test_rates_in_sim_time(figure8):
    """500 Hz state, imu and commands, every control step exactly once (lockstep), each
    command stamped with the state it answers, 10 Hz GPS, horizons covering every step."""
    m = figure8[0].probe.msgs
    odom = sorted(set(stamp_ns(x.header.stamp) for x in m['odom_ned']))
    n = int(FIG8_FLIGHT_S * NS / DT_NS)
    # The start gate holds the first state until the simulator has matched every
    # subscription this process saw (the probe's too): every stream of the simulator
    # from t = 0, every step (the wait was for odom_ned at FIG8_STOP_S).
    assert odom[0] == 0 and odom[-1] >= int(FIG8_STOP_S * NS)
    assert np.all(np.diff(odom) == DT_NS), 'odom_ned stamps must be every 2 ms, none missing'
    for t in ('odom', 'imu'):
        s = sorted(set(stamp_ns(x.header.stamp) for x in m[t]))
        assert np.all(np.diff(s) == DT_NS) and all(x % DT_NS == 0 for x in s), t
        assert s[0] == 0 and s[-1] >= n * DT_NS, t
    cmd = [stamp_ns(x.header.stamp) for x in m['motor_speeds']]
    # one command per state: where both streams were received, every state but the last
    # (stopped before its answer) was answered, and only states were answered. The
    # controller's writer is not behind the simulator's start gate, so its first commands
    # may be published before it matched the probe.
    lo = max(odom[0], min(cmd))
    assert set(t for t in odom[:-1] if t >= lo) <= set(cmd)
    assert set(c for c in cmd if c >= lo) <= set(odom) and min(cmd) <= 3 * NS
    gps = [stamp_ns(x.header.stamp) for x in _not_resent(m['gps'])]
    assert np.all(np.diff(gps) == GPS_NS) and all(g % GPS_NS == 0 for g in gps)
    assert gps[0] == 0 and gps[-1] >= int(FIG8_FLIGHT_S * NS) - GPS_NS
    clock = [x.clock.sec * NS + x.clock.nanosec for x in _not_resent(m['clock'])]
    assert clock == list(range(0, clock[-1] + 1, DT_NS)), '/clock: every step once, from 0'
    assert clock[-1] >= n * DT_NS
    ref = reference_positions(m['setpoint'])
    assert set(odom) <= set(ref), 'some control step had no setpoint'


def test_odom_and_odom_ned_are_the_same_state(figure8):
    """ENU/FLU odom vs NED/FRD odom_ned for every stamp, with independent math: position
    (x, y, z)_enu = (y, x, -z)_ned; R_enu_flu = P R_ned_frd F (P: NED->ENU permutation,
    F = diag(1, -1, -1)); body twists v_flu = F v_frd, w_flu = F w_frd."""
    m = figure8[0].probe.msgs
    ned = {stamp_ns(x.header.stamp): x for x in m['odom_ned']}
    enu = {stamp_ns(x.header.stamp): x for x in m['odom']}
    common = sorted(set(ned) & set(enu))
    assert set(range(0, int(FIG8_FLIGHT_S * NS) + 1, DT_NS)) <= set(common), \
        'every step of the flight in both'
    P = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    F = np.diag([1.0, -1.0, -1.0])
    moved = 0.0
    for t in common:
        a, b = ned[t], enu[t]
        pa, pb = a.pose.pose.position, b.pose.pose.position
        np.testing.assert_allclose([pb.x, pb.y, pb.z], P @ [pa.x, pa.y, pa.z], atol=1e-12)
        qa, qb = a.pose.pose.orientation, b.pose.pose.orientation
        Ra = Rotation.from_quat([qa.x, qa.y, qa.z, qa.w]).as_matrix()
        Rb = Rotation.from_quat([qb.x, qb.y, qb.z, qb.w]).as_matrix()
        np.testing.assert_allclose(Rb, P @ Ra @ F, atol=1e-12)
        for f in ('linear', 'angular'):
            va, vb = getattr(a.twist.twist, f), getattr(b.twist.twist, f)
            np.testing.assert_allclose([vb.x, vb.y, vb.z], F @ [va.x, va.y, va.z], atol=1e-12)
        moved = max(moved, abs(pa.y))
    assert moved > 0.4, 'the figure-8 must have moved the vehicle (else this test is vacuous)'


def _fig8_live(w):
    m = w.probe.msgs
    odom = odom_positions(m['odom_ned'])
    ref = reference_positions(m['setpoint'])
    return odom, ref


def test_figure8_is_tracked_within_the_controller_bound(figure8):
    w = figure8[0]
    odom, ref = _fig8_live(w)
    stamps = sorted(t for t in odom if t <= int(FIG8_FLIGHT_S * NS))
    e = tracking_errors(odom, ref, stamps)
    span = np.ptp(np.array([ref[t] for t in stamps]), axis=0)
    rms = float(np.sqrt(np.mean(e ** 2)))
    print(f'\nfigure-8 live: RMS {rms * 1e3:.3g} mm, max {e.max() * 1e3:.3g} mm over '
          f'{len(stamps)} steps (bound {FIGURE8_RMS_BOUND_M * 1e3:.3g} mm); path span {span}')
    assert span[0] > 1.9 and span[1] > 0.9, 'the reference must be the 2 m x 1 m figure-8'
    assert len(stamps) == int(FIG8_FLIGHT_S * NS / DT_NS) + 1, 'every step 0 .. 8 s'
    assert rms < FIGURE8_RMS_BOUND_M
    assert e.max() < FIGURE8_MAX_BOUND_M


def _recorded(mcap) -> dict:
    """{topic: [serialized message, ...]} in file order, read with mcap's own reader (not
    quad_record's)."""
    from mcap.reader import make_reader
    out: dict = {}
    with open(mcap, 'rb') as f:
        for _, channel, message in make_reader(f).iter_messages():
            out.setdefault(channel.topic, []).append(message.data)
    return out


def _assert_every_step(stamps, period_ns: int, end_min_ns: int, what: str) -> list:
    """The distinct stamps are every multiple of period_ns from 0 to the last one, which is
    >= end_min_ns; returns them sorted."""
    s = sorted(set(stamps))
    assert s, f'{what}: nothing recorded'
    missing = sorted(set(range(0, s[-1] + 1, period_ns)) - set(s))
    assert not missing and s[0] == 0, (
        f'{what}: {len(missing)} of {s[-1] // period_ns + 1} steps missing from 0 to '
        f'{s[-1] / NS:.3f} s (first {[m / NS for m in missing[:5]]}); first recorded '
        f'{s[0] / NS:.3f} s')
    assert all(t % period_ns == 0 for t in s), f'{what}: stamps off the {period_ns} ns grid'
    assert s[-1] >= end_min_ns, f'{what}: recording ends at {s[-1] / NS:.3f} s'
    return s


def test_recording_is_lossless(figure8):
    """Lockstep recording loses nothing (the simulator waits for the recorder, the start
    gate holds the first state until every subscription is matched): every step from
    t = 0 to the end of the recording, on every stream that has one message per step
    (/odom_ned, /odom, /imu, /clock, /motor_speeds), every GPS fix (10 Hz), horizons
    covering every recorded state, the latched plan once; and every stamp once (issue 16:
    a state the simulator re-sent while waiting, and the controller's repeated answer
    to it, repeat the previous message byte for byte and the recorder keeps them once,
    drop_resent)."""
    w, mcap, codes = figure8
    assert codes.get('recorder') == 0, w.procs['recorder'].tail()
    rec = _recorded(mcap)
    by_stamp: dict = {}
    for data in rec.get('/odom_ned', []):
        t = cdr_stamp_ns(data)
        assert by_stamp.setdefault(t, data) == data, f'two different states stamped {t} ns'
    odom = _assert_every_step(by_stamp, DT_NS, REC_END_MIN_NS, '/odom_ned')
    assert len(rec['/odom_ned']) == len(odom), '/odom_ned: a state recorded twice'
    for topic in ('/odom', '/imu', '/clock'):
        st = [cdr_stamp_ns(d) for d in rec.get(topic, [])]
        _assert_every_step(st, DT_NS, REC_END_MIN_NS, topic)
        assert len(st) == len(set(st)), f'{topic}: duplicated steps'
    cmd = [cdr_stamp_ns(d) for d in rec.get('/motor_speeds', [])]
    _assert_every_step(cmd, DT_NS, REC_END_MIN_NS, '/motor_speeds')
    assert set(cmd) <= set(odom), 'a command answering no recorded state'
    assert len(cmd) == len(set(cmd)), '/motor_speeds: a command recorded twice'
    gps = [cdr_stamp_ns(d) for d in rec.get('/gps', [])]
    _assert_every_step(gps, GPS_NS, REC_END_MIN_NS - GPS_NS, '/gps')
    assert len(gps) == len(set(gps)), '/gps: a fix recorded twice'
    from rclpy.serialization import deserialize_message
    from trajectory_msgs.msg import MultiDOFJointTrajectory
    ref = reference_positions([deserialize_message(d, MultiDOFJointTrajectory)
                               for d in rec.get('/setpoint', [])])
    assert not [t for t in odom if t not in ref], 'recorded states without a recorded setpoint'
    assert [cdr_stamp_ns(d) for d in rec.get('/planned_path', [])] == [0], \
        'the plan, once (latched)'
    print(f'\nrecorded {len(odom)} steps 0 .. {odom[-1] / NS:.3f} s (each once), '
          f'{len(cmd)} commands, {len(rec["/gps"])} GPS fixes, {len(rec["/setpoint"])} '
          f'horizons')


def test_recording_analyses_to_the_live_errors(figure8):
    """analyze (quad_record.analyze) of the recording gives the errors this test computes
    itself from the recorded messages, and those are the messages measured live: the
    recording and the probe have the same states and setpoint points, every step from 0
    to the end of the shorter of the two."""
    w, mcap, _ = figure8
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message
    from trajectory_msgs.msg import MultiDOFJointTrajectory

    from quad_record.analyze import AnalysisOptions, analyze_recording
    from quad_record.reader import Recording
    odom_msgs, sp_msgs = [], []
    for mm in Recording(mcap).messages(topics={'/odom_ned', '/setpoint'}):
        if mm.channel.topic == '/odom_ned':
            odom_msgs.append(deserialize_message(mm.data, Odometry))
        else:
            sp_msgs.append(deserialize_message(mm.data, MultiDOFJointTrajectory))
    rec_odom, rec_ref = odom_positions(odom_msgs), reference_positions(sp_msgs)
    live_odom, live_ref = _fig8_live(w)
    end = min(max(rec_odom), max(live_odom))
    assert end >= REC_END_MIN_NS
    both = set(range(0, end + 1, DT_NS))
    assert both <= set(rec_odom) and both <= set(live_odom)
    assert all(np.array_equal(rec_odom[t], live_odom[t]) for t in both)
    common_ref = set(rec_ref) & set(live_ref)
    assert both <= common_ref
    assert all(np.array_equal(rec_ref[t], live_ref[t]) for t in common_ref)
    # every recorded message counts (each state is there once: the recorder keeps a
    # re-sent state once, drop_resent)
    stamps = [stamp_ns(m.header.stamp) for m in odom_msgs]
    e = tracking_errors(rec_odom, rec_ref, stamps)
    rep = analyze_recording(mcap, AnalysisOptions(progress=False))
    assert rep.complete, rep.problems
    pe = rep.tracking.position_error_m
    assert rep.tracking.matched['exact'] == len(stamps)
    assert pe.rms_norm == pytest.approx(float(np.sqrt(np.mean(e ** 2))), rel=1e-9, abs=1e-15)
    assert pe.max_norm == pytest.approx(float(e.max()), rel=1e-9, abs=1e-15)
    assert pe.rms_norm < FIGURE8_RMS_BOUND_M
    assert pe.max_norm < FIGURE8_MAX_BOUND_M


@pytest.fixture(scope='module')
def figure8_again(tmp_path_factory, figure8):
    """A second lockstep figure-8 run, shorter (3 s), recorded."""
    tmp = tmp_path_factory.mktemp('figure8_again')
    w = World(tmp, make_env())
    mcap = tmp / 'again.mcap'
    try:
        w.start_stack('figure8', mcap, planner={'duration_s': FIG8_FLIGHT_S})
        w.wait_sim_time(3.0)
        codes = w.stop_all()
        yield mcap, codes
    finally:
        w.close()


def _odom_payloads(mcap) -> dict:
    from quad_record.reader import Recording
    out = {}
    for mm in Recording(mcap).messages(topics={'/odom_ned'}):
        t = cdr_stamp_ns(mm.data)
        if t in out:
            assert out[t] == mm.data
        out[t] = mm.data
    return out


def test_two_lockstep_runs_give_byte_identical_odometry(figure8, figure8_again):
    mcap_b, codes = figure8_again
    assert set(codes.values()) == {0}
    a, b = _odom_payloads(figure8[1]), _odom_payloads(mcap_b)
    common = sorted(set(a) & set(b))
    # both runs start through the simulator's start gate and record losslessly: every
    # step from t = 0 to the end of the shorter recording (the second run was stopped at
    # 3 s of sim time, its recorder at most RECORDER_LEAD_STEPS (+10) behind)
    end = min(max(a), max(b))
    assert common == list(range(0, end + 1, DT_NS)), (len(common), common[:3], end)
    assert end >= 3 * NS - (RECORDER_LEAD_STEPS + 10) * DT_NS
    diff = [t for t in common if a[t] != b[t]]
    assert not diff, f'{len(diff)} of {len(common)} odom_ned payloads differ, first at {diff[0]} ns'
    # and the vehicle really moved in that window (identical hovering proves less)
    last = a[common[-1]]
    assert last != a[common[0]]


# ---------------------------------------------------------------------------
# hover, goal, failsafe and recovery
# ---------------------------------------------------------------------------

@pytest.fixture(scope='module')
def hover(tmp_path_factory):
    """Hover world, no recorder. The simulator's failsafe steps at 0.05x real time, so the
    vehicle falls only a few cm while the controller is restarted."""
    tmp = tmp_path_factory.mktemp('hover')
    w = World(tmp, make_env())
    try:
        w.start_stack('hover', None, sim={'real_time_factor': 0.05, 'failsafe_timeout_s': 0.5})
        yield w
    finally:
        w.close()


def test_hover_holds_within_1nm(hover):
    """Started at rest on the hover point with the rotors at hover speed: an equilibrium.
    Measured: 0 m (exactly) over the first 2 s; the bound, 1 nm, only allows round-off
    (was 1 mm)."""
    w = hover
    w.wait_sim_time(2.0)
    odom = odom_positions(w.probe.msgs['odom_ned'])
    ts = [t for t in sorted(odom) if t <= 2 * NS]
    assert len(ts) >= 500
    err = max(np.linalg.norm(odom[t] - np.array([0.0, 0.0, -1.0])) for t in ts)
    print(f'\nhover: max position error {err:.3g} m over 2 s')
    assert err < 1e-9


def test_goal_pose_is_reached(hover):
    w = hover
    w.wait_sim_time(2.0)
    goal_enu = (1.0, 0.5, 1.5)                 # ENU: 1 m East, 0.5 m North, 1.5 m up
    goal_ned = np.array([0.5, 1.0, -1.5])
    t_sent = w.probe.latest_odom_ns()
    w.probe.send_goal_enu(goal_enu, yaw_enu_rad=math.pi / 2)   # facing North = NED yaw 0

    def reached():
        m = w.probe.msgs['odom_ned']
        if not m or stamp_ns(m[-1].header.stamp) <= t_sent:
            return False
        p, v = m[-1].pose.pose.position, m[-1].twist.twist.linear
        return (np.linalg.norm([p.x - goal_ned[0], p.y - goal_ned[1], p.z - goal_ned[2]]) < 0.01
                and np.linalg.norm([v.x, v.y, v.z]) < 0.02)
    w.probe.wait_until(reached, WAIT_S, 'the goal', list(w.procs.values()))
    t_reached = w.probe.latest_odom_ns()
    print(f'\ngoal reached {(t_reached - t_sent) / NS:.3f} s (sim) after it was sent')
    assert (t_reached - t_sent) / NS < 10.0
    assert any(r.name == 'planner' and 'new goal' in r.msg for r in w.probe.msgs['rosout'])


def test_killed_controller_triggers_failsafe_and_restart_recovers(hover):
    w = hover
    w.wait_sim_time(2.0)
    p_before = odom_positions(w.probe.msgs['odom_ned'])
    t_kill = max(p_before)
    n_cmd = len(w.probe.msgs['motor_speeds'])
    w.procs['controller'].kill9()

    def said(node, text, after=0):
        return any(r.name == node and text in r.msg for r in w.probe.msgs['rosout'][after:])
    w.probe.wait_until(lambda: said('dynamics_node', 'failsafe'), WAIT_S, 'the sim failsafe')
    # the sim steps on by itself (no commands), motors off: the vehicle sinks
    t_fs = w.probe.latest_odom_ns()
    w.probe.wait_until(lambda: w.probe.latest_odom_ns() >= t_fs + 20 * DT_NS, WAIT_S,
                       'failsafe stepping')
    odom = w.probe.msgs['odom_ned']
    z_fs = odom[-1].pose.pose.position.z
    z_kill = p_before[t_kill][2]
    print(f'\nfailsafe: sank {(z_fs - z_kill) * 1e3:.3f} mm in '
          f'{(w.probe.latest_odom_ns() - t_kill) / NS:.3f} s (sim)')
    assert z_fs > z_kill + 1e-4, 'motors off in failsafe: the vehicle must sink'
    n_rosout = len(w.probe.raw['rosout'])
    w.start('controller', node_argv('controller_node', 'hover'))
    w.probe.wait_until(lambda: said('dynamics_node', 'lockstep resumed', n_rosout), WAIT_S,
                       'lockstep to resume', [w.procs['controller']])
    assert len(w.probe.msgs['motor_speeds']) > n_cmd
    t_res = w.probe.latest_odom_ns()
    target = p_before[t_kill]

    def recovered():
        m = w.probe.msgs['odom_ned']
        if stamp_ns(m[-1].header.stamp) < t_res + NS:
            return False
        p = m[-1].pose.pose.position
        return np.linalg.norm([p.x - target[0], p.y - target[1], p.z - target[2]]) < 0.01
    w.probe.wait_until(recovered, WAIT_S, 'recovery to the hold point', [w.procs['controller']])
    codes = w.stop_all()
    assert codes == {'sim': 0, 'planner': 0, 'controller': 0}, codes

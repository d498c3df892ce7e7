"""dynamics_node's start gate (``paused``), exact end (``max_sim_time_s``) and multi-vehicle
world mode (``vehicles``), as a real process driven by this test process acting as the
controller(s); plus an in-process check that vehicle 0 of a world is exactly the
single-vehicle simulator, and the lockstep's back-pressure from recorders driven by
hand-made progress reports (single and world).

Harness (SimProc, Graph, Recorder, Answerer) from test_dynamics_node. Waits are conditions
with timeouts; the fixed-length spins only check that nothing happens meanwhile.
Runtime ~25 s (about 8 s of CPU; up to ~55 s of wall time on a heavily loaded 2-core machine).
"""
import math
import random
import time

import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter

from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState, NavSatFix

from quad_core.types import MotorCommand
from quad_ros import conversions as conv
from quad_ros.qos import CLOCK_SUB_QOS, COMMAND_QOS, STATE_QOS
from test_dynamics_node import HOVER, PERIOD_NS, Answerer, Graph, Recorder, SimProc


@pytest.fixture
def ros(ros_env, tmp_path):
    made = []

    def start(*ros_args, name='sim'):
        sim = SimProc(ros_env, tmp_path, *ros_args, name=name)
        g = Graph(ros_env)
        made.append((sim, g))
        return sim, g

    yield start
    for sim, g in made:
        g.close()
        rc = sim.stop()
        assert rc == 0, f'dynamics_node exit status {rc} after SIGINT:\n{sim.log()[-2000:]}'
        assert 'Traceback' not in sim.log(), sim.log()[-3000:]


def set_params(g, **values):
    """set_parameters on /dynamics_node through its service (as quad-flight does)."""
    from rcl_interfaces.srv import SetParameters
    cli = g.node.create_client(SetParameters, '/dynamics_node/set_parameters')
    try:
        assert cli.wait_for_service(10)
        f = cli.call_async(SetParameters.Request(parameters=[
            Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]))
        assert g.spin_until(f.done, 10)
        return f.result().results
    finally:
        g.node.destroy_client(cli)


# ---------------------------------------------------------------------------
# start gate and end (single vehicle)
# ---------------------------------------------------------------------------


def test_paused_publishes_nothing_until_unpaused_then_from_t0(ros):
    sim, g = ros('-p', 'paused:=true', '-p', 'initial_z_ned_m:=-1.0',
                 '-p', 'failsafe_timeout_s:=0.5', '-p', 'startup_timeout_s:=0.5')
    clock = Recorder(g, '/clock', Clock, STATE_QOS)
    imu = Recorder(g, 'imu', Imu)
    ans = Answerer(g)
    assert g.spin_until(lambda: sim.has('paused: nothing published'), 15), sim.log()
    assert g.spin_until(lambda: ans.pub.get_subscription_count() == 1
                        and ans.sub.get_publisher_count() == 1, 10)
    # Paused: > startup_timeout_s and > the re-send period, and a command for t=0: nothing.
    ans.send(0)
    g.spin_for(0.9)
    assert not ans.states and not clock.msgs and not imu.msgs, 'published while paused'
    assert 'failsafe' not in sim.log() and 'waiting for' not in sim.log(), sim.log()

    ans.answered.clear()                     # that command was ignored: answer t=0 again
    assert all(r.successful for r in set_params(g, paused=False))
    assert g.spin_until(lambda: len(ans.states) >= 50, 15), sim.log()
    stamps = [t for t, _ in ans.states]
    assert stamps[0] == 0 and np.all(np.diff(stamps) == PERIOD_NS)
    # the complete state at t=0: clock and imu too (reliable /clock reader here)
    assert conv.time_to_ns(clock.msgs[0].clock) == 0 and conv.odometry_stamp_ns(imu.msgs[0]) == 0

    # Paused mid-run: stops at once, no re-sends and no failsafe for > failsafe_timeout_s.
    assert all(r.successful for r in set_params(g, paused=True))
    g.spin_for(0.2)                          # in-flight messages
    n, t_hold = len(ans.states), ans.last
    n_imu = len(imu.msgs)
    g.spin_for(0.8)
    assert len(ans.states) == n and len(imu.msgs) == n_imu, 'published while paused'
    assert 'failsafe' not in sim.log()
    # Unpaused: the same state t_k again (odom_ned only: the rest was out), then on.
    n_odom = len(ans.states)
    raw = Recorder(g, 'odom_ned', Odometry)
    assert all(r.successful for r in set_params(g, paused=False))
    assert g.spin_until(lambda: raw.stamps()[:1] == [t_hold], 5), (raw.stamps()[:3], t_hold)
    ans.send(t_hold)                         # a controller answers a repeated state again
    assert g.spin_until(lambda: len(ans.states) >= n_odom + 20, 10), sim.log()
    imu_stamps = [conv.odometry_stamp_ns(m) for m in imu.msgs]
    assert len(set(imu_stamps)) == len(imu_stamps), 'a state other than odom_ned was re-sent'
    stamps = [t for t, _ in ans.states]
    assert np.all(np.diff(stamps) == PERIOD_NS)
    assert 'failsafe' not in sim.log(), sim.log()


def test_unpause_waits_for_the_expected_subscribers(ros):
    """start_subscribers (set with the unpause, as quad-flight does): the first state waits
    until the simulator itself sees and has matched that many subscriptions of each
    topic, then goes out at once; an expectation never met holds it startup_timeout_s,
    then the flight starts anyway with a warning naming it."""
    sim, g = ros('-p', 'paused:=true', '-p', 'initial_z_ned_m:=-1.0',
                 '-p', 'startup_timeout_s:=2.0')
    ans = Answerer(g)
    assert g.spin_until(lambda: sim.has('paused: nothing published'), 15), sim.log()
    assert g.spin_until(lambda: ans.pub.get_subscription_count() == 1, 10)
    # a second odom_ned subscriber is expected but not there yet
    results = set_params(g, start_subscribers=['/odom_ned=2', '/clock=1'], paused=False)
    assert all(r.successful for r in results), [r.reason for r in results]
    clock = Recorder(g, '/clock', Clock, STATE_QOS)
    g.spin_for(0.5)
    assert not ans.states, 'published before the second subscriber was there'
    late = Recorder(g, 'odom_ned', Odometry)
    assert g.spin_until(lambda: len(late.msgs) > 0 and len(ans.states) > 20, 10), sim.log()
    assert late.stamps()[0] == 0 and ans.states[0][0] == 0, 'the late subscriber missed t=0'
    assert conv.time_to_ns(clock.msgs[0].clock) == 0
    assert sim.has('start gate: every expected subscription matched')
    # bad entries are refused with a reason
    bad = set_params(g, start_subscribers=['odom_ned=2'])
    assert not bad[0].successful and 'absolute topic' in bad[0].reason


def test_unpause_with_an_unmet_expectation_starts_after_the_timeout(ros):
    sim, g = ros('-p', 'paused:=true', '-p', 'initial_z_ned_m:=-1.0',
                 '-p', 'startup_timeout_s:=1.0')
    ans = Answerer(g)
    assert g.spin_until(lambda: sim.has('paused: nothing published'), 15), sim.log()
    assert g.spin_until(lambda: ans.pub.get_subscription_count() == 1, 10)
    t0 = time.monotonic()
    assert all(r.successful for r in set_params(g, start_subscribers=['/imu=3'], paused=False))
    assert g.spin_until(lambda: len(ans.states) > 0, 10), sim.log()
    waited = time.monotonic() - t0
    assert 0.9 < waited < 6.0, waited
    assert sim.has('start gate: still not matched after 1 s: /imu 0/3; starting anyway'), sim.log()
    assert ans.states[0][0] == 0


def test_max_sim_time_stops_exactly_stays_alive_and_can_be_raised(ros):
    # 0.0999 s: the first t_k >= it is 0.1 s (control period 2 ms).
    sim, g = ros('-p', 'max_sim_time_s:=0.0999', '-p', 'initial_z_ned_m:=-1.0',
                 '-p', 'failsafe_timeout_s:=0.5')
    ans = Answerer(g)
    assert g.spin_until(lambda: sim.has('max_sim_time_s = 0.0999 s reached'), 20), sim.log()
    g.spin_for(0.8)                          # > failsafe_timeout_s: idle, no failsafe
    stamps = [t for t, _ in ans.states]
    assert stamps[-1] == 100_000_000 and stamps[0] == 0
    assert np.all(np.diff(stamps) == PERIOD_NS)
    assert sim.p.poll() is None and 'failsafe' not in sim.log()
    assert sim.log().count('reached') == 1
    # Raised: steps on (the controller answers the re-sent state) to the new end.
    assert all(r.successful for r in set_params(g, max_sim_time_s=0.15))
    ans.send(ans.last)
    assert g.spin_until(lambda: sim.log().count('reached') == 2, 10), sim.log()
    g.spin_for(0.2)
    assert ans.last == 150_000_000
    assert np.all(np.diff([t for t, _ in ans.states]) == PERIOD_NS)


# ---------------------------------------------------------------------------
# world mode
# ---------------------------------------------------------------------------

VEHICLES = ('uav1', 'uav2')
POSITIONS = [0.0, 0.0, -1.0, 0.0, 3.0, -5.0]


class VehicleAnswerer(Answerer):
    """Answerer of one world vehicle (absolute topics /<v>/odom_ned, /<v>/motor_speeds)."""

    def __init__(self, g, vehicle, speed=HOVER):
        self.g, self.speed, self.answer = g, speed, True
        self.states, self.answered = [], set()
        self.pub = g.node.create_publisher(JointState, f'/{vehicle}/motor_speeds', COMMAND_QOS)
        self.sub = g.node.create_subscription(Odometry, f'/{vehicle}/odom_ned', self._cb,
                                              STATE_QOS)


def test_world_two_vehicles_one_clock_common_lockstep_and_per_vehicle_failsafe(ros):
    sim, g = ros('-p', 'vehicles:=[uav1, uav2]', '-p', f'initial_positions_ned_m:={POSITIONS}',
                 '-p', 'failsafe_timeout_s:=0.6', '-p', 'startup_timeout_s:=5.0')
    a = {v: VehicleAnswerer(g, v) for v in VEHICLES}
    rec = {(v, t): Recorder(g, f'/{v}/{t}', c) for v in VEHICLES
           for t, c in (('odom', Odometry), ('imu', Imu), ('gps', NavSatFix))}
    clock = Recorder(g, '/clock', Clock, CLOCK_SUB_QOS)

    def topics_ok():
        have = dict(g.node.get_topic_names_and_types())
        want = {f'/{v}/{t}' for v in VEHICLES for t in ('odom_ned', 'odom', 'imu', 'gps',
                                                         'motor_speeds')}
        return want <= set(have) and g.node.count_publishers('/clock') == 1 \
            and all(g.node.count_subscribers(f'/{v}/motor_speeds') == 1 for v in VEHICLES)
    assert g.spin_until(topics_ok, 15), g.node.get_topic_names_and_types()
    assert not {'/odom_ned', '/motor_speeds'} & {n for n, _ in g.node.get_topic_names_and_types()}

    # Common lockstep: both answer -> both advance with the same stamps.
    assert g.spin_until(lambda: all(len(x.states) >= 100 for x in a.values()), 30), sim.log()
    s1, s2 = ([t for t, _ in a[v].states] for v in VEHICLES)
    n = min(len(s1), len(s2))
    assert s1[:n] == s2[:n] and s1[0] == 0 and np.all(np.diff(s1) == PERIOD_NS)
    # One vehicle's answer is not enough.
    for x in a.values():
        x.answer = False
    g.spin_for(0.15)                         # in flight
    t_k = a['uav1'].last
    assert a['uav2'].last == t_k
    a['uav1'].send(t_k)
    g.spin_for(0.15)                         # < failsafe_timeout_s
    assert a['uav1'].last == t_k and a['uav2'].last == t_k, 'advanced on one answer'
    a['uav2'].send(t_k)
    assert g.spin_until(lambda: a['uav1'].last == t_k + PERIOD_NS
                        and a['uav2'].last == t_k + PERIOD_NS, 5)
    assert g.spin_until(lambda: clock.msgs and conv.time_to_ns(clock.msgs[-1].clock)
                        == t_k + PERIOD_NS, 5)

    # Frames per vehicle (REP-105 prefixes), start positions, exact hover.
    for v, y, z in (('uav1', 0.0, -1.0), ('uav2', 3.0, -5.0)):
        m = a[v].states[-1][1]
        assert (m.header.frame_id, m.child_frame_id) == (f'{v}/map_ned', f'{v}/base_link_frd')
        st = conv.odometry_ned_to_state(m, frame_prefix=f'{v}/')
        assert st.p_ned_m[1] == y and abs(st.p_ned_m[2] - z) < 1e-6
        o = rec[(v, 'odom')].msgs[-1]
        assert (o.header.frame_id, o.child_frame_id) == (f'{v}/map', f'{v}/base_link')
        assert o.pose.pose.position.x == pytest.approx(y, abs=1e-9)        # ENU x = East
        assert rec[(v, 'imu')].msgs[-1].header.frame_id == f'{v}/base_link'
        assert rec[(v, 'gps')].msgs[-1].header.frame_id == f'{v}/base_link'

    # uav2's controller goes quiet: failsafe for uav2 only, uav1 keeps flying in lockstep.
    a['uav1'].answer = True
    a['uav1'].send(a['uav1'].last)
    assert g.spin_until(lambda: sim.has('failsafe (zero) for uav2: no /uav2/motor_speeds '
                                        'answer'), 5), sim.log()
    t_fs = a['uav2'].last
    assert g.spin_until(lambda: a['uav1'].last >= t_fs + 100 * PERIOD_NS, 10), sim.log()
    a['uav1'].answer = False
    g.spin_for(0.15)
    t1 = a['uav1'].last
    g.spin_for(0.15)
    assert a['uav1'].last == t1, 'uav1 ran ahead of its answers while uav2 was in failsafe'
    assert a['uav2'].last == t1, 'the vehicles left the common stamps'
    # uav2 (motors off) falls, uav1 hovers exactly.
    v_down = conv.odometry_ned_to_state(a['uav2'].states[-1][1]).v_ned_mps[2]
    assert v_down > 0.5, v_down
    assert abs(conv.odometry_ned_to_state(a['uav1'].states[-1][1]).p_ned_m[2] + 1.0) < 1e-6
    # uav2 answers the latest state again: resynchronised, lockstep for both.
    for x in a.values():
        x.answer = True
        x.send(t1)
    assert g.spin_until(lambda: sim.has('lockstep resumed for uav2'), 5), sim.log()
    assert g.spin_until(lambda: a['uav2'].last >= t1 + 20 * PERIOD_NS, 5)
    for x in a.values():
        x.answer = False
    g.spin_for(0.15)
    t2 = a['uav1'].last
    a['uav1'].send(t2)
    g.spin_for(0.15)
    assert a['uav1'].last == t2 == a['uav2'].last, 'uav2 not back in the lockstep'
    # uav2's publisher disappears: failsafe at once; then uav1 times out too: every vehicle
    # in failsafe, the world steps on by itself.
    g.node.destroy_publisher(a['uav2'].pub)
    assert g.spin_until(lambda: sim.has('the /uav2/motor_speeds publisher disappeared'), 5)
    assert g.spin_until(lambda: sim.has('every vehicle in failsafe'), 5), sim.log()
    assert g.spin_until(lambda: a['uav1'].last >= t2 + 50 * PERIOD_NS, 5)
    assert sim.log().count('failsafe (zero) for uav1') == 1
    # Both stamp sequences: one common, gap-free sequence.
    s1, s2 = ([t for t, _ in a[v].states] for v in VEHICLES)
    n = min(len(s1), len(s2))
    assert s1[:n] == s2[:n] and np.all(np.diff(s1) == PERIOD_NS)
    assert 'Traceback' not in sim.log()


def test_world_vehicle_without_controller_gets_startup_failsafe_paused_start(ros):
    """Only uav1 is answered: the world waits for uav2 startup_timeout_s, then flies uav1
    on with uav2 in failsafe. Started paused: nothing before the unpause."""
    sim, g = ros('-p', 'vehicles:=[uav1, uav2]', '-p', 'startup_timeout_s:=0.5',
                 '-p', 'paused:=true', '-p', 'max_sim_time_s:=0.2')
    a1 = VehicleAnswerer(g, 'uav1')
    o2 = Recorder(g, '/uav2/odom_ned', Odometry)
    assert g.spin_until(lambda: sim.has('paused: nothing published'), 15), sim.log()
    assert g.spin_until(lambda: a1.sub.get_publisher_count() == 1
                        and o2.sub.get_publisher_count() == 1, 10)
    g.spin_for(0.3)
    assert not a1.states and not o2.msgs
    assert all(r.successful for r in set_params(g, paused=False))
    assert g.spin_until(lambda: sim.has('failsafe (zero) for uav2: no /uav2/motor_speeds '
                                        'answer for t=0.000 s within 0.5 s'), 10), sim.log()
    assert g.spin_until(lambda: sim.has('max_sim_time_s = 0.2 s reached'), 10), sim.log()
    g.spin_for(0.2)
    s1 = [t for t, _ in a1.states]
    assert s1[0] == 0 and s1[-1] == 200_000_000 and np.all(np.diff(s1) == PERIOD_NS)
    assert sorted(set(o2.stamps())) == s1
    assert 'every vehicle in failsafe' not in sim.log()


@pytest.mark.parametrize('args, words', [
    (['-p', 'vehicles:=[uav1, uav1]'], 'unique'),                      # parameter validator
    (['-p', 'vehicles:=[a, b]', '-p', 'initial_positions_ned_m:=[0.0, 0.0, -1.0]'],
     '3 entries [x, y, z] per vehicle'),                              # settings cross-check
])
def test_bad_world_parameters_give_one_line(ros_env, args, words):
    import subprocess
    from test_dynamics_node import SIM
    r = subprocess.run([SIM, '--ros-args', *args], env=ros_env, capture_output=True, text=True,
                       timeout=30)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1, (r.returncode, r.stderr)
    assert lines[0].startswith('dynamics_node: error:') and words in lines[0], lines[0]


@pytest.mark.parametrize('over, words', [
    ({'vehicles': ['uav1', '2bad']}, 'not a valid ROS name'),
    ({'vehicles': ['a', 'a']}, 'unique'),
    ({'initial_positions_ned_m': [0.0, 0.0, -1.0]}, 'needs vehicles'),
    ({'vehicles': ['a'], 'frame_prefix': 'x/'}, 'frame_prefix'),
    ({'vehicles': ['a'], 'initial_positions_ned_m': [0.0, 0.0, 1.0]}, 'below the ground'),
    ({'vehicles': ['a', 'b'], 'initial_positions_ned_m': [0.0] * 5}, '(6 for 2 vehicles)'),
])
def test_world_parameter_checks(over, words):
    """The checks behind those one-line errors (validator, then settings_from_values)."""
    from quad_ros.common import StartupError
    from quad_sim.node import PARAMETERS, settings_from_values
    spec = {p.name: p for p in PARAMETERS}
    values = {**{p.name: p.default for p in PARAMETERS}, **over}
    whys = [spec[k].check(v) for k, v in over.items()]
    why = next((w for w in whys if w), None)
    if why is None:
        with pytest.raises(StartupError) as e:
            settings_from_values(values)
        why = str(e.value)
    assert words in why, why


def test_world_settings_per_vehicle():
    from quad_sim.node import PARAMETERS, settings_from_values, vehicle_settings
    values = {**{p.name: p.default for p in PARAMETERS}, 'vehicles': ['a', 'b/c'],
              'initial_z_ned_m': -2.0, 'gust_sigma_ned_mps': [1.0, 0.0, 0.0], 'gust_seed': 4}
    s = settings_from_values(values)
    assert s.initial_positions_ned_m == ((0.0, 0.0, -2.0), (0.0, 0.0, -2.0))
    b = vehicle_settings(s, 1)
    assert b.frame_prefix == 'b/c/' and b.dynamics.gust.seed == 5
    assert vehicle_settings(s, 0).dynamics == s.dynamics
    assert settings_from_values({**values, 'vehicles': []}).initial_positions_ned_m == ()


# ---------------------------------------------------------------------------
# in process: vehicle 0 of a world is the single-vehicle simulator
# ---------------------------------------------------------------------------


def test_world_vehicle_matches_the_single_vehicle_simulator_exactly():
    """Same parameters (gusts on), same state-dependent commands: vehicle 0 of a
    two-vehicle world and a single-vehicle node step to bit-identical states; the second
    vehicle has its own gust field (seed + 1), so it differs. Commands are fed to the
    nodes' callbacks directly (no DDS), so this is exact and fast."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=random.randint(60, 99),
               signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    from quad_sim.node import DynamicsNode
    common = ['-p', 'gust_sigma_ned_mps:=[0.8, 0.8, 0.3]', '-p', 'gust_seed:=5',
              '-p', 'initial_z_ned_m:=-2.0']
    try:
        single = DynamicsNode(cli_args=['--ros-args', *common], use_global_arguments=False,
                              context=ctx)
        world = DynamicsNode(cli_args=['--ros-args', *common, '-p', 'vehicles:=[a, b]'],
                             use_global_arguments=False, context=ctx)
        va, vb = world._world

        def cmd(flat, t):
            f = 1.0 + 0.4 * (flat[2] + 2.0) + 0.3 * flat[5]    # crude altitude hold
            w = HOVER * math.sqrt(max(f, 0.0))
            return conv.motor_command_to_joint_state(MotorCommand(np.full(4, w)), t)
        for _ in range(300):
            t = single._t_ns
            assert world._t_ns == t
            single._on_command(cmd(single._flat, t))
            world._on_world_command(va, cmd(va._flat, t))
            assert world._t_ns == t, 'the world advanced before b answered'
            world._on_world_command(vb, cmd(vb._flat, t))
            assert va._flat == single._flat
        assert world._t_ns == single._t_ns == 300 * PERIOD_NS
        assert vb._flat != va._flat                # its own gusts
        assert abs(va._flat[2] + 2.0) < 0.1
        single.destroy_node()
        world.destroy_node()
    finally:
        ctx.try_shutdown()


@pytest.mark.parametrize('world', [False, True], ids=['single', 'world'])
def test_lockstep_waits_for_the_slowest_recorder_report(ros, world):
    """Recorder back-pressure (quad_ros.recorder_gate), driven by hand-made progress
    reports: the simulator stops exactly recorder_max_lead_steps + 1 steps past the
    slowest report, goes on when it moves, waits for a second recorder too, and lets a
    finished recorder go."""
    from std_msgs.msg import Header
    from quad_ros.qos import PROGRESS_QOS
    from quad_ros.recorder_gate import FINISHED_SEC, PROGRESS_TOPIC
    lead = 50
    args = ['-p', f'recorder_max_lead_steps:={lead}', '-p', 'failsafe_timeout_s:=1.0',
            '-p', 'recorder_timeout_s:=60.0']
    if world:
        args += ['-p', 'vehicles:=[uav1, uav2]', '-p', f'initial_positions_ned_m:={POSITIONS}']
    sim, g = ros(*args)
    answer = [VehicleAnswerer(g, v) for v in VEHICLES] if world else [Answerer(g)]
    pub = g.node.create_publisher(Header, PROGRESS_TOPIC, PROGRESS_QOS)

    def report(name, t_ns):
        pub.publish(Header(frame_id=name, stamp=conv.ns_to_time(t_ns)))

    def last():
        return min((a.last if a.last is not None else -1) for a in answer)

    def settles_at(t_ns, what):
        assert g.spin_until(lambda: last() >= t_ns, 10), (what, last(), sim.log())
        g.spin_for(0.3)                 # < failsafe_timeout_s; nothing further may come
        assert last() == t_ns, (what, last(), t_ns)

    assert g.spin_until(lambda: last() >= 20 * PERIOD_NS and pub.get_subscription_count(),
                        15), sim.log()
    r = last()
    report('/rec_a', r)
    assert g.spin_until(lambda: sim.has('recorder /rec_a reports progress'), 10), sim.log()
    settles_at(r + (lead + 1) * PERIOD_NS, 'held past the report')
    assert sim.has('waiting for recorder /rec_a')
    report('/rec_a', r + 30 * PERIOD_NS)
    settles_at(r + (30 + lead + 1) * PERIOD_NS, 'the report moved')
    report('/rec_b', r + 10 * PERIOD_NS)          # a slower second recorder joins late
    report('/rec_a', r + 100 * PERIOD_NS)
    g.spin_for(0.3)
    assert last() == r + (30 + lead + 1) * PERIOD_NS, 'ran past the slower recorder'
    report('/rec_b', r + 90 * PERIOD_NS)
    settles_at(r + (90 + lead + 1) * PERIOD_NS, 'the slowest is rec_b')
    from builtin_interfaces.msg import Time
    pub.publish(Header(frame_id='/rec_b', stamp=Time(sec=FINISHED_SEC)))
    settles_at(r + (100 + lead + 1) * PERIOD_NS, 'rec_b finished: rec_a is the slowest')
    pub.publish(Header(frame_id='/rec_a', stamp=Time(sec=FINISHED_SEC)))
    assert g.spin_until(lambda: last() >= r + 500 * PERIOD_NS, 20), 'not free after both finished'
    assert sim.has('recorder /rec_b finished') and sim.has('recorder /rec_a finished')
    assert 'failsafe' not in sim.log() and 'Traceback' not in sim.log()

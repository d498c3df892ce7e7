"""dynamics_node's start gate (``paused``), exact end (``max_sim_time_s``) and multi-vehicle
world mode (``vehicles``), as a real process driven by this test process acting as the
controller(s); plus an in-process check that vehicle 0 of a world is exactly the
single-vehicle simulator, and the lockstep's back-pressure from recorders driven by
hand-made progress reports (single and world).

Harness (SimProc, Graph, Tap, Recorder, Answerer) from test_dynamics_node, and its rules:
waits are conditions with generous timeouts, never fixed windows; "nothing happens" is
shown by a positive marker (a later message of the same writer, the simulator's log
stamps, publication info, Graph.handled); wall-time behaviour against the configured
timeout, lower bounds tight. Where a test reads publication info from the very first
state, the simulator starts paused and is unpaused with start_subscribers naming the
tap (as quad-flight does), so the state waits until the simulator has matched it.
Runtime ~35 s (up to ~70 s of wall time on a heavily loaded 2-core machine).
"""
import math
import time

import numpy as np
import pytest
import rclpy

from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState, NavSatFix

from quad_core.types import MotorCommand
from quad_ros import conversions as conv
from quad_ros.qos import CLOCK_SUB_QOS, COMMAND_QOS, STATE_QOS
from quad_sim.node import RESEND_PERIOD_S, WATCHDOG_PERIOD_S
from conftest import next_domain_id
from test_dynamics_node import (HOVER, NS, PERIOD_NS, Answerer, Graph, Recorder, SimProc,
                                set_params)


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


# ---------------------------------------------------------------------------
# start gate and end (single vehicle)
# ---------------------------------------------------------------------------


def test_paused_publishes_nothing_until_unpaused_then_from_t0(ros):
    timeout = 1.0
    sim, g = ros('-p', 'paused:=true', '-p', 'initial_z_ned_m:=-1.0',
                 '-p', f'failsafe_timeout_s:={timeout}', '-p', f'startup_timeout_s:={timeout}')
    clock = Recorder(g, '/clock', Clock, STATE_QOS)
    imu = Recorder(g, 'imu', Imu)
    ans = Answerer(g)
    tap = g.tap(('/odom_ned', Odometry, STATE_QOS), ('/imu', Imu, STATE_QOS),
                ('/clock', Clock, STATE_QOS))
    assert g.spin_until(lambda: sim.has('paused: nothing published')), sim.log()
    assert g.spin_until(lambda: ans.pub.get_subscription_count() == 1
                        and ans.sub.get_publisher_count() == 1)
    # Paused, and a command for t=0, handled while paused (marker): ignored.
    ans.send(0)
    t_quiet = g.handled()
    # Paused for longer than startup_timeout_s and the re-send period: past the wall-clock
    # moments a failsafe or a re-send would come (shown below on the simulator's clock).
    g.spin_until_wall(t_quiet + round((max(timeout, RESEND_PERIOD_S) + 2 * WATCHDOG_PERIOD_S)
                                      * NS))
    assert not ans.states and not clock.msgs and not imu.msgs, 'published while paused'

    ans.answered.clear()                     # that command was ignored: answer t=0 again
    # (unpaused as quad-flight does: the first state waits until the tap is matched)
    t_unpause = time.time_ns()
    assert all(r.successful for r in set_params(
        g, start_subscribers=['/odom_ned=2', '/imu=2', '/clock=2'], paused=False))
    assert g.spin_until(lambda: len(ans.states) >= 50), sim.log()
    running = 'running: state at t=0.000 s published'
    assert sim.said_at(running) - t_quiet >= timeout * NS      # paused that long
    before = sim.log_before(running)
    assert 'failsafe' not in before and 'waiting for' not in before, sim.log()
    # Nothing published while paused, not even before anyone matched: the first
    # publication of each writer (sequence number 1) is the state at t=0, after the
    # unpause, and the tap received nothing before it.
    for topic, rx in tap.rx.items():
        assert rx and rx[0][:2] == (0, 1) and rx[0][2] > t_unpause, \
            (topic, 'published while paused', rx[:3], t_unpause)
    stamps = [t for t, _ in ans.states]
    assert stamps[0] == 0 and np.all(np.diff(stamps) == PERIOD_NS)
    # the complete state at t=0: clock and imu too (reliable /clock reader here)
    assert conv.time_to_ns(clock.msgs[0].clock) == 0 and conv.odometry_stamp_ns(imu.msgs[0]) == 0

    # Paused mid-run: stops at once, no re-sends and no failsafe for > failsafe_timeout_s.
    assert all(r.successful for r in set_params(g, paused=True))
    t_paused = time.time_ns()                # the simulator paused before it answered
    g.spin_until_wall(t_paused + round((timeout + 2 * WATCHDOG_PERIOD_S) * NS))
    # Unpaused: the same state t_k again (on every topic, as the same messages), then on.
    t_resume = time.time_ns()
    assert all(r.successful for r in set_params(g, paused=False))
    assert g.spin_until(lambda: tap.after('/odom_ned', t_resume)), sim.log()
    odom = list(tap.rx['/odom_ned'])
    k = odom.index(tap.after('/odom_ned', t_resume)[0])
    t_hold = odom[k - 1][0]
    ans.send(t_hold)                         # a controller answers a repeated state again
    # (in order: whatever was published before the re-send on resuming has arrived)
    assert not [r for r in odom[:k] if r[2] > t_paused], 'odom_ned published while paused'
    assert odom[k][0] == t_hold, 'the state held over the pause was not re-sent'
    assert sim.said_at('running: state at t=', 2) - t_paused >= timeout * NS
    assert 'failsafe' not in sim.log()
    assert g.spin_until(lambda: ans.last >= t_hold + 20 * PERIOD_NS), sim.log()
    assert g.spin_until(lambda: tap.after('/imu', t_resume)), sim.log()
    assert not [r for r in tap.rx['/imu'] if t_paused < r[2] < t_resume], \
        'imu published while paused'
    imu_stamps = [conv.odometry_stamp_ns(m) for m in imu.msgs]
    # on resuming every topic's state t_k is re-sent (issue 16), as the same message:
    # a repeated stamp is always the message before it again
    rep = [i for i in range(1, len(imu_stamps)) if imu_stamps[i] == imu_stamps[i - 1]]
    assert all(imu.msgs[i] == imu.msgs[i - 1] for i in rep), 'a re-sent imu differs'
    assert len(set(imu_stamps)) == len(imu_stamps) - len(rep), 'imu stamps out of order'
    stamps = [t for t, _ in ans.states]
    assert np.all(np.diff(stamps) == PERIOD_NS)
    assert 'failsafe' not in sim.log(), sim.log()


def test_unpause_waits_for_the_expected_subscribers(ros):
    """start_subscribers (set with the unpause, as quad-flight does): the first state waits
    until the simulator itself sees and has matched that many subscriptions of each
    topic, then goes out at once; an expectation never met holds it startup_timeout_s,
    then the flight starts anyway with a warning naming it."""
    sim, g = ros('-p', 'paused:=true', '-p', 'initial_z_ned_m:=-1.0',
                 '-p', 'startup_timeout_s:=20.0')
    ans = Answerer(g)
    tap = g.tap(('/odom_ned', Odometry, STATE_QOS))
    assert g.spin_until(lambda: sim.has('paused: nothing published')), sim.log()
    assert g.spin_until(lambda: ans.pub.get_subscription_count() == 1)
    # a third odom_ned subscriber (after ours and the tap's) is expected but not there yet
    results = set_params(g, start_subscribers=['/odom_ned=3', '/clock=1'], paused=False)
    assert all(r.successful for r in results), [r.reason for r in results]
    clock = Recorder(g, '/clock', Clock, STATE_QOS)
    t_late = time.time_ns()
    late = Recorder(g, 'odom_ned', Odometry)
    assert g.spin_until(lambda: len(late.msgs) > 0 and len(ans.states) > 20), sim.log()
    assert late.stamps()[0] == 0 and ans.states[0][0] == 0, 'the late subscriber missed t=0'
    # the first publication of odom_ned, and only after the third subscriber was made
    first = tap.rx['/odom_ned'][0]
    assert first[:2] == (0, 1) and first[2] > t_late, \
        f'published before the third subscriber was there: {first}, {t_late}'
    assert conv.time_to_ns(clock.msgs[0].clock) == 0
    assert sim.has('start gate: every expected subscription matched')
    # bad entries are refused with a reason
    bad = set_params(g, start_subscribers=['odom_ned=2'])
    assert not bad[0].successful and 'absolute topic' in bad[0].reason


def test_unpause_with_an_unmet_expectation_starts_after_the_timeout(ros):
    sim, g = ros('-p', 'paused:=true', '-p', 'initial_z_ned_m:=-1.0',
                 '-p', 'startup_timeout_s:=1.0')
    ans = Answerer(g)
    assert g.spin_until(lambda: sim.has('paused: nothing published')), sim.log()
    assert g.spin_until(lambda: ans.pub.get_subscription_count() == 1)
    t0 = time.monotonic()
    assert all(r.successful for r in set_params(g, start_subscribers=['/imu=3'], paused=False))
    assert g.spin_until(lambda: len(ans.states) > 0), sim.log()
    waited = time.monotonic() - t0
    # Defined in wall time: the simulator starts the 1 s after it got the unpause (sent at
    # t0; one monotonic clock for both processes), so the first state cannot come sooner
    # (tight); how much later depends on the load (generous).
    assert 1.0 <= waited < 1.0 + 30.0, waited
    assert sim.has('start gate: still not matched after 1 s: /imu 0/3; starting anyway'), sim.log()
    assert ans.states[0][0] == 0


def test_max_sim_time_stops_exactly_stays_alive_and_can_be_raised(ros):
    # 0.0999 s: the first t_k >= it is 0.1 s (control period 2 ms). Started paused and
    # unpaused with the tap expected (it sees every publication from t=0 on).
    timeout = 0.5
    sim, g = ros('-p', 'max_sim_time_s:=0.0999', '-p', 'initial_z_ned_m:=-1.0',
                 '-p', f'failsafe_timeout_s:={timeout}', '-p', 'paused:=true')
    ans = Answerer(g)
    tap = g.tap(('/odom_ned', Odometry, STATE_QOS))
    assert g.spin_until(lambda: sim.has('paused: nothing published')), sim.log()
    assert all(r.successful for r in set_params(g, start_subscribers=['/odom_ned=2'],
                                                paused=False))
    reached = 'max_sim_time_s = 0.0999 s reached'
    assert g.spin_until(lambda: sim.has(reached)), sim.log()
    # Idle for longer than failsafe_timeout_s (wall time): no failsafe, nothing published.
    t_end = sim.said_at(reached)
    g.spin_until_wall(t_end + round((timeout + 2 * WATCHDOG_PERIOD_S) * NS))
    assert sim.p.poll() is None
    # Raised: the state at the end is re-sent (marker: everything before it is in), then
    # it steps on (the controller answers the re-sent state) to the new end.
    t_raise = time.time_ns()
    assert all(r.successful for r in set_params(g, max_sim_time_s=0.15))
    assert g.spin_until(lambda: ans.after(100_000_000)), sim.log()
    assert ans.after(100_000_000)[0] == 100_000_000, \
        ('ran past the end or published idle', ans.after(100_000_000)[:3])
    stamps = [t for t, _ in ans.states]
    assert stamps[-1] == 100_000_000 and stamps[0] == 0
    assert np.all(np.diff(stamps) == PERIOD_NS)
    running = 'running: state at t=0.100 s published'
    assert sim.said_at(running) - t_end >= timeout * NS        # idle that long
    assert 'failsafe' not in sim.log_before(running)
    assert sim.log().count('reached') == 1
    assert not [r for r in tap.rx['/odom_ned'] if t_end < r[2] < t_raise], 'published idle'
    ans.send(ans.last)
    assert g.spin_until(lambda: sim.log().count('reached') == 2), sim.log()
    # Stopped exactly at the new end: raised once more, the simulator re-sends 0.15 s.
    assert all(r.successful for r in set_params(g, max_sim_time_s=0.2))
    assert g.spin_until(lambda: ans.after(150_000_000)), sim.log()
    assert ans.after(150_000_000)[0] == 150_000_000, ('ran past the end', ans.after(150_000_000)[:3])
    stamps = [t for t, _ in ans.states]
    assert np.all(np.diff(stamps) == PERIOD_NS)
    assert 'failsafe' not in sim.log_before('running: state at t=0.150 s published')


# ---------------------------------------------------------------------------
# world mode
# ---------------------------------------------------------------------------

VEHICLES = ('uav1', 'uav2')
POSITIONS = [0.0, 0.0, -1.0, 0.0, 3.0, -5.0]


class VehicleAnswerer(Answerer):
    """Answerer of one world vehicle (absolute topics /<v>/odom_ned, /<v>/motor_speeds)."""

    def __init__(self, g, vehicle, speed=HOVER):
        self.g, self.speed, self.answer = g, speed, True
        self.states, self.rx, self.answered, self.sent_at = [], [], set(), {}
        self.pub = g.node.create_publisher(JointState, f'/{vehicle}/motor_speeds', COMMAND_QOS)
        self.sub = g.node.create_subscription(Odometry, f'/{vehicle}/odom_ned', self._cb,
                                              STATE_QOS)


def test_world_two_vehicles_one_clock_common_lockstep_and_per_vehicle_failsafe(ros):
    # > what a drain and a marker (Graph.handled) take on a loaded machine: a loaded CI run
    # with 1.0 s saw the vehicles' last stamps one step apart after a drain (a failsafe
    # of the test's own stalled answers, the likeliest cause; the asserts now show the log)
    timeout = 3.0
    sim, g = ros('-p', 'vehicles:=[uav1, uav2]', '-p', f'initial_positions_ned_m:={POSITIONS}',
                 '-p', f'failsafe_timeout_s:={timeout}', '-p', 'startup_timeout_s:=5.0')
    a = {v: VehicleAnswerer(g, v) for v in VEHICLES}
    rec = {(v, t): Recorder(g, f'/{v}/{t}', c) for v in VEHICLES
           for t, c in (('odom', Odometry), ('imu', Imu), ('gps', NavSatFix))}
    clock = Recorder(g, '/clock', Clock, CLOCK_SUB_QOS)
    tap = g.tap(*((f'/{v}/odom_ned', Odometry, STATE_QOS) for v in VEHICLES))

    def topics_ok():
        have = dict(g.node.get_topic_names_and_types())
        want = {f'/{v}/{t}' for v in VEHICLES for t in ('odom_ned', 'odom', 'imu', 'gps',
                                                         'motor_speeds')}
        return want <= set(have) and g.node.count_publishers('/clock') == 1 \
            and all(g.node.count_subscribers(f'/{v}/motor_speeds') == 1 for v in VEHICLES)
    assert g.spin_until(topics_ok), g.node.get_topic_names_and_types()
    assert not {'/odom_ned', '/motor_speeds'} & {n for n, _ in g.node.get_topic_names_and_types()}

    # Common lockstep: both answer -> both advance with the same stamps.
    # (and every reader of this test has got something: matched by the simulator too)
    assert g.spin_until(lambda: all(len(x.states) >= 100 for x in a.values())
                        and all(tap.rx.values()) and all(r.msgs for r in rec.values())
                        and clock.msgs), sim.log()
    s1, s2 = ([t for t, _ in a[v].states] for v in VEHICLES)
    n = min(len(s1), len(s2))
    assert s1[:n] == s2[:n] and s1[0] == 0 and np.all(np.diff(s1) == PERIOD_NS)

    def next_state_after(t, v):
        """The first publication of a state later than t on /<v>/odom_ned (tap)."""
        topic = f'/{v}/odom_ned'
        assert g.spin_until(lambda: any(r[0] > t for r in tap.rx[topic])), sim.log()
        return next(r for r in tap.rx[topic] if r[0] > t)

    # One vehicle's answer is not enough: the world handles uav1's answer (marker) and
    # publishes the next state only after uav2's answer was sent too.
    for x in a.values():
        x.answer = False
    assert g.spin_until(lambda: all(x.drained() for x in a.values())), sim.log()
    t_k = a['uav1'].last
    assert a['uav2'].last == t_k, sim.log()
    a['uav1'].send(t_k)
    t_one = g.handled()
    assert a['uav1'].last == t_k and a['uav2'].last == t_k, 'advanced on one answer'
    a['uav2'].send(t_k)
    for v in VEHICLES:
        nxt = next_state_after(t_k, v)
        assert nxt[0] == t_k + PERIOD_NS and nxt[2] > t_one, f'advanced on one answer ({v})'
    assert g.spin_until(lambda: a['uav1'].last == t_k + PERIOD_NS
                        and a['uav2'].last == t_k + PERIOD_NS)
    assert g.spin_until(lambda: clock.msgs and conv.time_to_ns(clock.msgs[-1].clock)
                        == t_k + PERIOD_NS)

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
    fs2 = 'failsafe (zero) for uav2: no /uav2/motor_speeds answer'
    assert g.spin_until(lambda: sim.has(fs2)), sim.log()
    # Defined in wall time: the timeout runs from the publication of the state uav2 did
    # not answer, which follows uav2's last answer: not sooner (tight), later under load.
    waited = (sim.said_at(fs2) - a['uav2'].sent_at[t_k]) / NS
    assert timeout - 0.001 <= waited < timeout + 30.0, waited
    t_fs = a['uav2'].last
    assert g.spin_until(lambda: a['uav1'].last >= t_fs + 100 * PERIOD_NS), sim.log()
    # uav1 stops answering: the world holds its last state (marker: it re-sends it to
    # uav1, which owes the answer; not to uav2, in failsafe).
    a['uav1'].answer = False
    assert g.spin_until(a['uav1'].drained), sim.log()
    t1 = a['uav1'].last
    assert g.spin_until(lambda: a['uav1'].after(t1)), sim.log()
    assert a['uav1'].after(t1)[0] == t1, 'uav1 ran ahead of its answers while uav2 was in failsafe'
    assert g.spin_until(lambda: a['uav2'].last == t1), 'the vehicles left the common stamps'
    # uav2 (motors off) falls, uav1 hovers exactly.
    v_down = conv.odometry_ned_to_state(a['uav2'].states[-1][1]).v_ned_mps[2]
    assert v_down > 0.5, v_down
    assert abs(conv.odometry_ned_to_state(a['uav1'].states[-1][1]).p_ned_m[2] + 1.0) < 1e-6
    # uav2 answers the latest state again: resynchronised, lockstep for both.
    for x in a.values():
        x.answer = True
        x.send(t1)
    assert g.spin_until(lambda: sim.has('lockstep resumed for uav2')), sim.log()
    assert g.spin_until(lambda: a['uav2'].last >= t1 + 20 * PERIOD_NS)
    # uav2 is back in the lockstep: uav1's answer alone is handled (marker) and does not
    # step the world; uav2's publisher disappears: failsafe at once for uav2, and the
    # world steps on with uav1's answer (only then: the next state comes after that log).
    for x in a.values():
        x.answer = False
    assert g.spin_until(lambda: all(x.drained() for x in a.values())), sim.log()
    t2 = a['uav1'].last
    assert a['uav2'].last == t2, sim.log()
    a['uav1'].send(t2)
    t_one = g.handled()
    g.node.destroy_publisher(a['uav2'].pub)
    gone = 'the /uav2/motor_speeds publisher disappeared'
    assert g.spin_until(lambda: sim.has(gone)), sim.log()
    nxt = next_state_after(t2, 'uav1')
    assert nxt[0] == t2 + PERIOD_NS and nxt[2] > max(t_one, sim.said_at(gone)), \
        'uav2 not back in the lockstep'
    # then uav1 times out too: every vehicle in failsafe, the world steps on by itself.
    assert g.spin_until(lambda: sim.has('every vehicle in failsafe')), sim.log()
    assert g.spin_until(lambda: a['uav1'].last >= t2 + 50 * PERIOD_NS)
    assert sim.log().count('failsafe (zero) for uav1') == 1
    # Both stamp sequences: one common, gap-free sequence.
    s1, s2 = ([t for t, _ in a[v].states] for v in VEHICLES)
    n = min(len(s1), len(s2))
    assert s1[:n] == s2[:n] and np.all(np.diff(s1) == PERIOD_NS)
    assert 'Traceback' not in sim.log()


def test_world_vehicle_without_controller_gets_startup_failsafe_paused_start(ros):
    """Only uav1 is answered: the world waits for uav2 startup_timeout_s, then flies uav1
    on with uav2 in failsafe. Started paused: nothing before the unpause (for longer than
    startup_timeout_s, on the simulator's clock); unpaused with the tap expected, so it
    sees every publication."""
    timeout = 0.5
    sim, g = ros('-p', 'vehicles:=[uav1, uav2]', '-p', f'startup_timeout_s:={timeout}',
                 '-p', 'paused:=true', '-p', 'max_sim_time_s:=0.2')
    a1 = VehicleAnswerer(g, 'uav1')
    o2 = Recorder(g, '/uav2/odom_ned', Odometry)
    tap = g.tap(*((f'/{v}/odom_ned', Odometry, STATE_QOS) for v in VEHICLES))
    paused = 'paused: nothing published'
    assert g.spin_until(lambda: sim.has(paused)), sim.log()
    assert g.spin_until(lambda: a1.sub.get_publisher_count() == 1
                        and o2.sub.get_publisher_count() == 1)
    t_paused = sim.said_at(paused)
    g.spin_until_wall(t_paused + round((timeout + 2 * WATCHDOG_PERIOD_S) * NS))
    assert not a1.states and not o2.msgs
    t_unpause = time.time_ns()
    assert all(r.successful for r in set_params(
        g, start_subscribers=[f'/{v}/odom_ned=2' for v in VEHICLES], paused=False))
    fs2 = 'failsafe (zero) for uav2: no /uav2/motor_speeds answer for t=0.000 s within 0.5 s'
    assert g.spin_until(lambda: sim.has(fs2)), sim.log()
    running = 'running: state at t=0.000 s published'
    assert sim.said_at(running) - t_paused >= timeout * NS     # paused that long
    assert 'failsafe' not in sim.log_before(running)
    # Defined in wall time: startup_timeout_s runs from the unpause (the state published,
    # then this line) and again from when the first commander is seen (a watchdog tick
    # after it): not sooner after this line (tight), later under load (generous).
    waited = (sim.said_at(fs2) - sim.said_at(running)) / NS
    assert timeout - 0.001 <= waited < timeout + 30.0, waited
    # nothing was published while paused: the first publication of each vehicle is t=0,
    # after the unpause, and the tap received nothing before it
    for topic, rx in tap.rx.items():
        assert rx and rx[0][:2] == (0, 1) and rx[0][2] > t_unpause, \
            (topic, 'published while paused', rx[:3], t_unpause)
    reached = 'max_sim_time_s = 0.2 s reached'
    assert g.spin_until(lambda: sim.has(reached)), sim.log()
    # Stopped exactly at the end: raised, the world re-sends 0.2 s to every vehicle
    # (marker: what was published before has arrived).
    assert all(r.successful for r in set_params(g, max_sim_time_s=0.3))
    end = 200_000_000

    def after(stamps, t):
        return stamps[stamps.index(t) + 1:] if t in stamps else []
    assert g.spin_until(lambda: a1.after(end) and after(o2.stamps(), end)), sim.log()
    o = o2.stamps()
    assert a1.after(end)[0] == end and after(o, end)[0] == end, \
        ('ran past the end', a1.after(end)[:3], after(o, end)[:3])
    s1 = sorted(set(a1.rx[:a1.rx.index(end) + 1]))
    assert s1[0] == 0 and s1[-1] == end and np.all(np.diff(s1) == PERIOD_NS)
    assert sorted(set(o[:o.index(end) + 1])) == s1
    assert 'every vehicle in failsafe' not in sim.log_before(
        'running: state at t=0.200 s published')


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
    from quad_ros.params import StartupError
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
    rclpy.init(context=ctx, domain_id=next_domain_id(),   # locked: no other run's id
               signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    from quad_sim.node import DynamicsNode
    common = ['-p', 'gust_sigma_ned_mps:=[0.8, 0.8, 0.3]', '-p', 'gust_seed:=5',
              '-p', 'initial_z_ned_m:=-2.0', '-p', 'recorder_discovery_s:=0.0']
    try:
        single = DynamicsNode(cli_args=['--ros-args', *common], use_global_arguments=False,
                              context=ctx)
        world = DynamicsNode(cli_args=['--ros-args', *common, '-p', 'vehicles:=[a, b]'],
                             use_global_arguments=False, context=ctx)
        va, vb = world._vehicles

        def cmd(flat, t):
            f = 1.0 + 0.4 * (flat[2] + 2.0) + 0.3 * flat[5]    # crude altitude hold
            w = HOVER * math.sqrt(max(f, 0.0))
            return conv.motor_command_to_joint_state(MotorCommand(np.full(4, w)), t)
        for _ in range(300):
            t = single._loop.t_ns
            assert world._loop.t_ns == t
            single._on_command(0, cmd(single._vehicles[0].flat, t))
            world._on_command(0, cmd(va.flat, t))
            assert world._loop.t_ns == t, 'the world advanced before b answered'
            world._on_command(1, cmd(vb.flat, t))
            assert va.flat == single._vehicles[0].flat
        assert world._loop.t_ns == single._loop.t_ns == 300 * PERIOD_NS
        assert vb.flat != va.flat                  # its own gusts
        assert abs(va.flat[2] + 2.0) < 0.1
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

    topic = answer[0].sub.topic_name
    tap = g.tap((topic, Odometry, STATE_QOS))

    def settles_at(t_ns, what, release, meanwhile=()):
        """The lockstep stops at exactly t_ns: the state t_ns comes and its answers are
        sent; then ``meanwhile`` (reports that must not let it go on) is sent; all that is
        handled (marker, at t_in); the next state is t_ns + one period, published only
        after t_in, i.e. after ``release`` (the report that lets it go on) was sent."""
        assert g.spin_until(lambda: last() >= t_ns), (what, last(), sim.log())
        assert g.spin_until(lambda: all(t_ns in a.answered for a in answer)), what
        for f in meanwhile:
            f()
        t_in = g.handled()
        assert last() == t_ns, (what, last(), t_ns)
        release()
        assert g.spin_until(lambda: any(r[0] > t_ns for r in tap.rx[topic])), (what, sim.log())
        nxt = next(r for r in tap.rx[topic] if r[0] > t_ns)
        assert nxt[0] == t_ns + PERIOD_NS and nxt[2] > t_in, (what, nxt, t_ns, t_in)

    assert g.spin_until(lambda: last() >= 20 * PERIOD_NS and pub.get_subscription_count()
                        and tap.rx[topic]), sim.log()
    r = last()
    report('/rec_a', r)
    assert g.spin_until(lambda: sim.has('recorder /rec_a reports progress')), sim.log()
    settles_at(r + (lead + 1) * PERIOD_NS, 'held past the report',
               lambda: report('/rec_a', r + 30 * PERIOD_NS))
    assert sim.has('waiting for recorder /rec_a')
    from builtin_interfaces.msg import Time
    # a slower second recorder joins late; the faster one moves on: still held
    settles_at(r + (30 + lead + 1) * PERIOD_NS, 'ran past the slower recorder',
               lambda: report('/rec_b', r + 90 * PERIOD_NS),
               meanwhile=(lambda: report('/rec_b', r + 10 * PERIOD_NS),
                          lambda: report('/rec_a', r + 100 * PERIOD_NS)))
    settles_at(r + (90 + lead + 1) * PERIOD_NS, 'the slowest is rec_b',
               lambda: pub.publish(Header(frame_id='/rec_b', stamp=Time(sec=FINISHED_SEC))))
    settles_at(r + (100 + lead + 1) * PERIOD_NS, 'rec_b finished: rec_a is the slowest',
               lambda: pub.publish(Header(frame_id='/rec_a', stamp=Time(sec=FINISHED_SEC))))
    assert g.spin_until(lambda: last() >= r + 500 * PERIOD_NS), 'not free after both finished'
    assert sim.has('recorder /rec_b finished') and sim.has('recorder /rec_a finished')
    assert 'failsafe' not in sim.log() and 'Traceback' not in sim.log()

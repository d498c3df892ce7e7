"""Issue 16: the simulator as a ROS user runs it, alone, from its console script (what
``ros2 run quad_flight dynamics_node`` starts): every state topic visible to a late
subscriber (an ``echo --once`` written with rclpy: a volatile reader, created seconds
after the start), in lockstep and in real time; in real time the clock runs with no
controller; a run-time ``use_sim_time`` is refused.

The waits are on conditions with a wall-time limit (WAIT_S); the time a late subscriber
waited for its first message is printed for the closing note (the goal, < 1 s, is a
benchmark figure, not asserted: the lockstep re-send period is 0.2 s)."""
from __future__ import annotations

import re
import time

import pytest
from nav_msgs.msg import Odometry
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, NavSatFix

from helpers_ros import NS, WAIT_S, World, node_argv

#: What ``ros2 topic echo`` and RViz ask for by default: reliable, volatile, depth 10.
ECHO_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
TOPICS = (('/odom_ned', Odometry), ('/odom', Odometry), ('/imu', Imu), ('/gps', NavSatFix),
          ('/clock', Clock))
PERIOD_NS = 2_000_000           # the default 500 Hz control rate


def _stamp_ns(m) -> int:
    st = m.clock if isinstance(m, Clock) else m.header.stamp
    return st.sec * NS + st.nanosec


def _late_echo(probe, topics, procs):
    """Subscribe to each topic now; {topic: seconds until its first message}."""
    t0 = time.monotonic()
    lists = {t: probe.subscribe(t, cls, ECHO_QOS, key=f'echo{t}') for t, cls in topics}
    probe.wait_until(lambda: all(lists.values()), WAIT_S,
                     f'a first message on each of {[t for t, _ in topics]}', procs)
    return {t: lists[t][0][0] - t0 for t in lists}, lists


@pytest.mark.parametrize('mode', ['lockstep', 'realtime'])
def test_a_lone_simulator_is_visible_to_a_late_subscriber(mode, tmp_path):
    w = World(tmp_path)
    probe = w.probe
    try:
        sim = w.start('sim', node_argv('dynamics_node', params={
            'mode': mode, 'gps_rate_hz': 10.0, 'initial_z_ned_m': -1.0}))
        ready = ('waiting for a /motor_speeds publisher' if mode == 'lockstep'
                 else 'start at t=0.000 s: stepping at 1x real time')
        probe.wait_until(lambda: probe.said('dynamics_node', ready), WAIT_S, ready, [sim])
        t_ready = time.monotonic()
        # seconds later, as a user typing `ros2 topic echo --once` would
        probe.wait_until(lambda: time.monotonic() > t_ready + 2.0, 10.0, '2 s')
        waited, got = _late_echo(probe, TOPICS, [sim])
        print(f'\n{mode}: a late subscriber waited for its first message: '
              + ', '.join(f'{t} {s:.3f} s' for t, s in waited.items()))
        if mode == 'lockstep':
            # the held state t = 0 (and the GPS fix of t = 0), re-sent: nothing stepped
            for t, msgs in got.items():
                assert {_stamp_ns(m) for _, m in list(msgs)} == {0}, t
        else:
            # the clock runs without a controller: sim time advances, the vehicle falls
            n0 = len(got['/clock'])
            probe.wait_until(lambda: len(got['/clock']) > n0 + 250, WAIT_S, '250 more /clock',
                             [sim])
            stamps = [_stamp_ns(m) for _, m in list(got['/clock'])]
            assert stamps[-1] > stamps[0]
            # (a depth-10 reader may miss samples it did not take in time: no gap check)
            assert all(b > a and b % PERIOD_NS == 0 for a, b in zip(stamps, stamps[1:])), \
                ('realtime /clock repeated a step or left the period grid',
                 [(a, b) for a, b in zip(stamps, stamps[1:]) if not b > a][:5], stamps[:5])
            # no command: it fell from 1 m (in ~0.45 s, before the late subscriber came)
            # and rests on the ground (z_ned = 0)
            z = [m.pose.pose.position.z for _, m in list(got['/odom_ned'])]
            assert abs(z[-1]) < 1e-3, z[-5:]
            assert sim.count(re.escape('failsafe (zero): no command yet')) == 1, sim.tail()
            assert 'behind' not in sim.text(), sim.tail()     # the start is no stall
        assert sim.alive()
        assert w.stop(['sim']) == {'sim': 0}
    finally:
        w.close()


def test_a_lone_realtime_clock_keeps_its_rate(tmp_path):
    """/clock of a lone real-time simulator against its configured rate, by the
    writer's own source timestamps (not the probe's receipt): every step, never ahead
    of real_time_factor x the wall time since it started (a late tick is caught up,
    an early one does nothing); the measured factor is printed (goal: within 1 %: a benchmark figure, see
    bench/bench_sim_node.py)."""
    rtf = 2.0
    w = World(tmp_path)
    probe = w.probe
    try:
        clock = probe.subscribe('/clock', Clock, QoSProfile(
            depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        sim = w.start('sim', node_argv('dynamics_node', params={
            'mode': 'realtime', 'real_time_factor': rtf}))
        probe.wait_until(lambda: len(clock) > 2, WAIT_S, 'the clock running', [sim])
        n0 = len(clock) - 1
        span_s = 10.0
        probe.wait_until(lambda: _stamp_ns(clock[-1][1]) - _stamp_ns(clock[n0][1])
                         >= span_s * rtf * NS, WAIT_S + 3 * span_s,
                         f'{span_s * rtf:g} sim s', [sim])
        with probe.cv:
            rx = list(clock)[n0:]
            sent = list(probe.sent['/clock'])[n0:len(clock)]
        t_sim = [_stamp_ns(m) * 1e-9 for _, m in rx]
        # sim time is due at rtf x the wall time since the simulator started stepping
        # (its log line, emitted just after it anchored its schedule): never ahead of it
        t_start = probe.emitted_at('dynamics_node', 'start at t=0.000 s: stepping')
        ahead = [(a, b) for a, b in zip(t_sim, sent)
                 if a > rtf * (b - t_start) + PERIOD_NS * 1e-9]
        assert not ahead, f'faster than {rtf}x real time: {ahead[:3]}'
        factor = (t_sim[-1] - t_sim[0]) / (sent[-1] - sent[0])
        print(f'\nrealtime {rtf:g}x: {t_sim[-1] - t_sim[0]:.2f} sim s in '
              f'{sent[-1] - sent[0]:.2f} wall s: factor {factor:.4f} '
              f'({(factor / rtf - 1) * 100:+.2f} % of the configured rate)')
        assert factor > 0
        stamps = [_stamp_ns(m) for _, m in rx]
        assert all(b - a == PERIOD_NS for a, b in zip(stamps, stamps[1:])), 'a step missing'
        assert w.stop(['sim']) == {'sim': 0}
    finally:
        w.close()


def test_use_sim_time_is_refused_at_run_time(tmp_path):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    w = World(tmp_path)
    probe = w.probe
    try:
        sim = w.start('sim', node_argv('dynamics_node'))
        probe.wait_until(lambda: probe.said('dynamics_node', 'state published at t=0'),
                         WAIT_S, 'the simulator up', [sim])
        r = probe.call(SetParameters, '/dynamics_node/set_parameters', SetParameters.Request(
            parameters=[Parameter('use_sim_time', value=True).to_parameter_msg()]))
        assert not r.results[0].successful
        assert 'use_sim_time must stay false' in r.results[0].reason, r.results[0].reason
        r = probe.call(SetParameters, '/dynamics_node/set_parameters', SetParameters.Request(
            parameters=[Parameter('mode', value='realtime').to_parameter_msg()]))
        assert not r.results[0].successful and 'read-only' in r.results[0].reason.lower(), \
            r.results[0].reason
        assert w.stop(['sim']) == {'sim': 0}
    finally:
        w.close()


# ---------------------------------------------------------------------------
# the four nodes started by hand, one after the other, in several orders
# ---------------------------------------------------------------------------

FLIGHT_S = 2.0
LATE_FLIGHT_S = 30.0       # ~6 s of wall time: long enough for a recorder to join mid-flight
NODE_NAMES = {'sim': 'dynamics_node', 'planner': 'planner', 'controller': 'controller',
              'recorder': 'recorder'}


def _flushed_last_state_ns(path) -> int:
    """The latest /odom_ned stamp the recorder has flushed to ``path`` so far (a
    non-seeking read of the unfinished file; -1 while there is none)."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader
    from helpers_ros import cdr_stamp_ns
    last, odom = -1, set()
    try:
        with open(path, 'rb') as f:
            for r in StreamReader(f).records:
                if isinstance(r, Channel) and r.topic == '/odom_ned':
                    odom.add(r.id)
                elif isinstance(r, Message) and r.channel_id in odom:
                    last = max(last, cdr_stamp_ns(r.data))
    except Exception:  # noqa: BLE001 - the unfinished end of a file being written
        pass
    return last


def _argv(role, out, flight_s):
    if role == 'sim':
        return node_argv('dynamics_node', 'hover', {'max_sim_time_s': flight_s})
    if role == 'recorder':
        return node_argv('recorder', 'hover', {'output': str(out)})
    return node_argv({'planner': 'planner_node', 'controller': 'controller_node'}[role],
                     'hover')


@pytest.mark.parametrize('order', [
    ('recorder', 'planner', 'controller', 'sim'),
    ('planner', 'recorder', 'sim', 'controller'),
    ('controller', 'recorder', 'sim', 'planner'),
    ('sim', 'planner', 'controller', 'recorder'),        # the recorder comes late
    ('together',),              # all four at once, as sim.launch.py starts them
], ids=lambda o: '-'.join(o))
def test_nodes_started_by_hand_in_any_order_record_from_t0(order, tmp_path):
    """Each node started only once the one before is in the graph (as a user typing
    `ros2 run` in four terminals would). A recorder started before the simulator
    records from t = 0 with no state missing: the simulator's first step waits for
    recorders it can see (recorder_discovery_s, then their progress reports). One
    started after the flight began records from where it joined, and analyze says so
    in its first lines."""
    from quad_record.metrics import analyze_recording
    out = tmp_path / 'hand.mcap'
    together = order == ('together',)
    if together:
        order = ('planner', 'controller', 'recorder', 'sim')
    late = order[-1] == 'recorder'
    flight_s = LATE_FLIGHT_S if late else FLIGHT_S
    w = World(tmp_path)
    probe = w.probe
    try:
        for i, role in enumerate(order):
            if role == 'recorder' and late:
                # late: once the flight is under way
                probe.wait_until(lambda: probe.said('dynamics_node', 'first step'),
                                 WAIT_S, 'the flight under way', w.alive())
            w.start(role, _argv(role, out, flight_s))
            name = NODE_NAMES[role]
            if not together:
                probe.wait_until(lambda: name in probe.node_names(), WAIT_S, f'{name} up',
                                 w.alive())
        probe.wait_until(lambda: probe.said('dynamics_node', 'max_sim_time_s'), WAIT_S,
                         'the end of the flight', w.alive())
        # the recorder may be up to recorder_max_lead_steps behind: stopped once its file
        # holds the last state (it flushes every 0.5 s)
        probe.wait_until(lambda: _flushed_last_state_ns(out) >= round(flight_s * NS), WAIT_S,
                         'the last state in the file', w.alive())
        codes = w.stop(['recorder', 'sim', 'planner', 'controller'])
    finally:
        w.close()
    assert codes == {'recorder': 0, 'sim': 0, 'planner': 0, 'controller': 0}, codes
    r = analyze_recording(out)
    tm = r.timing
    print(f'\n{"-".join(order)}: recording t = {tm.first_state_s:.3f} .. '
          f'{tm.last_state_s:.3f} s, {tm.states_missing} states missing; {r.warnings[:1]}')
    assert tm.states_missing == 0 and tm.last_state_s >= flight_s, tm
    if late:
        assert tm.first_state_s > 0
        assert r.warnings[0].startswith(f'the recording starts at t = {tm.first_state_s:.3f} s')
    else:
        assert tm.first_state_s == 0.0, tm
        assert not [x for x in r.warnings if 'starts at' in x], r.warnings


@pytest.mark.parametrize('roles', [('sim', 'controller'), ('sim', 'planner'), ('planner',),
                                   ('controller',)], ids=lambda r: '+'.join(r))
def test_every_partial_stack_does_something_documented_and_says_what_it_waits_for(roles,
                                                                                 tmp_path):
    """Simulator + controller without a planner: the controller holds where the vehicle
    is (after setpoint_wait_timeout_s) and the flight steps on. Simulator + planner
    without a controller: the simulator holds t = 0, the planner plans from that state
    and publishes setpoints. A planner or a controller alone waits for odom_ned. Each
    says once what it waits for."""
    from trajectory_msgs.msg import MultiDOFJointTrajectory
    w = World(tmp_path)
    probe = w.probe
    try:
        sp = probe.subscribe('/setpoint', MultiDOFJointTrajectory, ECHO_QOS)
        odom = probe.subscribe('/odom_ned', Odometry, QoSProfile(
            depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        for role in roles:
            w.start(role, _argv(role, tmp_path / 'unused.mcap', FLIGHT_S))
        names = [NODE_NAMES[r] for r in roles]
        probe.wait_until(lambda: set(names) <= probe.node_names(), WAIT_S, 'the nodes up',
                         w.alive())
        if roles == ('sim', 'controller'):
            probe.wait_until(lambda: probe.said('controller', 'setpoint stale'), WAIT_S,
                             'the controller holding', w.alive())
            probe.wait_until(lambda: probe.said('dynamics_node', 'max_sim_time_s'), WAIT_S,
                             'the flight to its end', w.alive())
            # held where the controller found it (near the hover start: a loaded run saw
            # it 4 cm low when it began holding) and no longer moving
            z = [m.pose.pose.position.z for _, m in list(odom)]
            assert abs(z[-1] + 1.0) < 0.1 and abs(z[-1] - z[-50]) < 1e-3, z[-50::10]
        elif roles == ('sim', 'planner'):
            probe.wait_until(lambda: sp, WAIT_S, 'a setpoint', w.alive())
            probe.wait_until(lambda: probe.said('dynamics_node', 'waiting for a '
                                                '/motor_speeds publisher'), WAIT_S,
                             'the simulator waiting', w.alive())
            # the held state reaches the probe by the 0.2 s re-send (a CI run checked before
            # the probe's reader had matched: an empty set)
            probe.wait_until(lambda: len(odom) > 0, WAIT_S, 'the held state', w.alive())
            assert {m.header.stamp.sec * NS + m.header.stamp.nanosec
                    for _, m in list(odom)} == {0}, 'no controller: t = 0 held'
        else:
            name = names[0]
            probe.wait_until(lambda: probe.said(name, 'waiting for odom_ned'), WAIT_S,
                             f'{name} saying what it waits for', w.alive())
            assert not sp or roles == ('planner',)
        for role in roles:
            assert w.procs[role].count('waiting for') <= 1, w.procs[role].tail()
        assert w.stop(list(roles)) == {r: 0 for r in roles}
    finally:
        w.close()

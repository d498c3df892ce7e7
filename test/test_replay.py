"""quad_record.replay: republishing recordings and controller-in-the-loop regression.

The replay runs as a subprocess (ros_env: own ROS_DOMAIN_ID, localhost); the subscriber is
in this test process on its own rclpy Context. Recorded payloads come from mcap's own
reader (independent of quad_record.reader) and are compared byte for byte.
"""
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from quad_core.frames import quat_angle_between
from quad_record.bag import QosDuration, QosProfile, qos_profiles_to_yaml
from quad_record.reader import RecordingError
from quad_record.replay import (MIN_VOLATILE_DEPTH, LoopStep, Pacer, adapt_qos,
                                controller_in_the_loop, make_controller, parse_offered_qos,
                                parse_remaps, run_controller_in_the_loop, split_ros_args)
from quad_record.synthetic import SyntheticFlight, write_synthetic_flight

PY = sys.executable
TYPES = {'/clock': 'rosgraph_msgs/msg/Clock', '/quad1/odom_ned': 'nav_msgs/msg/Odometry',
         '/quad1/setpoint': 'trajectory_msgs/msg/MultiDOFJointTrajectory',
         '/quad1/motor_speeds': 'sensor_msgs/msg/JointState', '/quad1/planned_path': 'nav_msgs/msg/Path'}


def recorded_payloads(path) -> dict:
    """topic -> [bytes] in log-time order, read with mcap's reader (independent oracle)."""
    from mcap.reader import make_reader
    out = {}
    with open(path, 'rb') as f:
        for _, ch, m in make_reader(f).iter_messages(log_time_order=True):
            out.setdefault(ch.topic, []).append((m.log_time, m.data))
    return {k: [d for _, d in sorted(v, key=lambda x: x[0])] for k, v in out.items()}


def run_replay(*args, env, timeout=60, **kw):
    return subprocess.run([PY, '-m', 'quad_record.replay', *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, env=env, **kw)


def one_line_error(r, code):
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert r.returncode == code, (r.returncode, r.stderr)
    assert len(lines) == 1 and 'Traceback' not in r.stderr, r.stderr
    return lines[0]


class Subscriber:
    """Raw (serialized) subscriptions in this process, on a private rclpy context."""

    def __init__(self, env, topics: dict):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        from quad_record.reader import import_message_type
        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=int(env['ROS_DOMAIN_ID']))
        self.node = rclpy.create_node('replay_test_sub', context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.got = {t: [] for t in topics}
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
        for t, typ in topics.items():
            self.node.create_subscription(import_message_type(typ), t,
                                          lambda b, t=t: self.got[t].append(b), qos, raw=True)

    def spin_until(self, cond, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end and not cond():
            self.ex.spin_once(timeout_sec=0.05)
        return cond()

    def close(self):
        self.node.destroy_node()
        self.ex.shutdown()
        self.rclpy.shutdown(context=self.ctx)


@pytest.fixture(scope='module')
def rec_dir():
    d = Path(tempfile.mkdtemp(prefix='qa_replay_'))
    yield d
    shutil.rmtree(d, ignore_errors=True)


@pytest.fixture(scope='module')
def small(rec_dir):
    path = rec_dir / 'small.mcap'
    truth = write_synthetic_flight(path, SyntheticFlight(duration_s=0.4))
    return path, truth


# ---------------------------------------------------------------------------
# republishing
# ---------------------------------------------------------------------------

def test_replay_payloads_byte_equal_with_remap(small, ros_env):
    path, _ = small
    rec = recorded_payloads(path)
    topics = dict(TYPES)
    topics['/replayed/odom'] = topics['/quad1/odom_ned']   # the remapped name ...
    sub = Subscriber(ros_env, topics)                       # ... and the original one
    try:
        p = subprocess.Popen([PY, '-m', 'quad_record.replay', str(path), '--rate', '0',
                              '--remap', '/quad1/odom_ned:=/replayed/odom',
                              '--wait-for-subscribers', '20'],
                             env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        want = {t: len(v) for t, v in rec.items()}
        want['/replayed/odom'] = want.pop('/quad1/odom_ned')

        def done():
            return all(len(sub.got[t]) >= n for t, n in want.items())
        ok = sub.spin_until(done, 40)
        out, err = p.communicate(timeout=30)
        sub.spin_until(lambda: False, 0.2)     # anything extra would arrive now
        assert ok, ({t: len(v) for t, v in sub.got.items()}, err)
        assert p.returncode == 0, err
        assert f'published {sum(want.values())} messages' in out
        for t, payloads in rec.items():
            got = sub.got['/replayed/odom' if t == '/quad1/odom_ned' else t]
            assert got == payloads, t          # same count, same bytes, same order
        assert sub.got['/quad1/odom_ned'] == []   # nothing on the old name
        assert len(sub.got['/clock']) == len(rec['/clock']) > 0
    finally:
        sub.close()


def test_replay_only_recorded_topics_and_loop(small, ros_env):
    """--topics subset + remap, --loop until SIGINT: the replay node publishes exactly the
    selected (remapped) topics, loops, and stops cleanly on Ctrl-C."""
    path, truth = small
    n = len(truth.t_ns)
    sub = Subscriber(ros_env, {'/c2': 'rosgraph_msgs/msg/Clock', '/quad1/motor_speeds': TYPES['/quad1/motor_speeds']})
    try:
        p = subprocess.Popen([PY, '-m', 'quad_record.replay', str(path), '--rate', '4', '--loop',
                              '--topics', '/clock', 'quad1/motor_speeds', '--remap', '/clock:=/c2',
                              '--wait-for-subscribers', '20'],
                             env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert sub.spin_until(lambda: len(sub.got['/c2']) > n + 5, 40), {k: len(v) for k, v in sub.got.items()}
        pubs = None
        for _ in range(40):
            pubs = {name for name, _ in sub.node.get_publisher_names_and_types_by_node('replay', '/')}
            if {'/c2', '/quad1/motor_speeds'} <= pubs:
                break
            sub.spin_until(lambda: False, 0.05)
        # rclpy's own /parameter_events publisher is the only other one (never used)
        assert pubs - {'/parameter_events'} == {'/c2', '/quad1/motor_speeds'}
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=20)
        assert p.returncode == 0, err
        assert 'Traceback' not in err
        looped = int(re.search(r'\((\d+) pass', out).group(1))
        assert looped >= 1
        # the clock restarted: a later message repeats the first recorded one
        rec = recorded_payloads(path)
        assert sub.got['/c2'][n] == rec['/clock'][0] == sub.got['/c2'][0]
    finally:
        sub.close()


@pytest.fixture(scope='module')
def one_second(rec_dir):
    path = rec_dir / 'one_second.mcap'
    write_synthetic_flight(path, SyntheticFlight(duration_s=1.0, rate_hz=50.0, plan_points=2))
    return path


def _wall(out):
    return float(re.search(r' in ([0-9.]+) s', out).group(1))


def test_rate_pacing(one_second, ros_env):
    span = 49 / 50.0          # log-time span of the recording [s]
    r1 = run_replay(one_second, '--rate', '1', env=ros_env)
    r4 = run_replay(one_second, '--rate', '4', env=ros_env)
    r0 = run_replay(one_second, '--rate', '0', env=ros_env)
    for r in (r1, r4, r0):
        assert r.returncode == 0, r.stderr
    w1, w4, w0 = _wall(r1.stdout), _wall(r4.stdout), _wall(r0.stdout)
    assert span <= w1 < span + 0.5
    assert span / 4 <= w4 < span / 4 + 0.4
    assert w0 < span / 4          # as fast as possible: no pacing at all
    assert 'published 201 messages' in r0.stdout   # 4 x 50 + the plan


def test_start_offset(small, ros_env):
    path, truth = small
    from mcap.reader import make_reader
    with open(path, 'rb') as f:
        logs = [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    start = min(logs) + 200_000_000
    want = sum(1 for t in logs if t >= start)
    r = run_replay(path, '--rate', '0', '--start', '0.2', env=ros_env)
    assert r.returncode == 0, r.stderr
    assert f'published {want} messages' in r.stdout and want < len(logs)


def test_replay_errors(small, rec_dir, ros_env, tmp_path):
    path, _ = small
    unk = rec_dir / 'unknown_type.mcap'
    write_synthetic_flight(unk, SyntheticFlight(duration_s=0.1, extra_topics=(('/x/thing', 'foo_msgs/msg/Thing'),)))
    line = one_line_error(run_replay(unk, '--rate', '0', env=ros_env), 1)
    assert 'foo_msgs' in line and '--topics' in line
    # ... and leaving it out works
    assert run_replay(unk, '--rate', '0', '--topics', '/clock', env=ros_env).returncode == 0
    assert 'not in the recording' in one_line_error(run_replay(path, '--topics', '/nope', env=ros_env), 1)
    assert 'old:=new' in one_line_error(run_replay(path, '--remap', '/clock=/x', env=ros_env), 1)
    assert 'both' in one_line_error(run_replay(path, '--remap', '/clock:=/c', '/quad1/planned_path:=/c', env=ros_env), 1)
    bad = tmp_path / 'bad.mcap'
    bad.write_text('not an mcap file')
    assert 'not an MCAP file' in one_line_error(run_replay(bad, env=ros_env), 1)
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(path.read_bytes()[:-100])
    r = run_replay(cut, '--rate', '0', env=ros_env)
    assert 'truncated' in one_line_error(r, 3)
    assert 'published' in r.stdout


# ---------------------------------------------------------------------------
# pure pieces: QoS, remaps, pacing
# ---------------------------------------------------------------------------

def test_qos_parse_roundtrip_and_adaptation():
    profs = (QosProfile(depth=7, reliability='best_effort'),
             QosProfile(depth=1, durability='transient_local', deadline=QosDuration(1, 5)))
    back = parse_offered_qos(qos_profiles_to_yaml(profs))
    assert back == list(profs)
    # Humble-era integers: history 1 keep_last, reliability 1 reliable, durability 1 transient_local
    old = '- history: 1\n  depth: 5\n  reliability: 1\n  durability: 1\n  deadline:\n    sec: 0\n    nsec: 0\n'
    assert parse_offered_qos(old)[0] == QosProfile(depth=5, durability='transient_local',
                                                   deadline=QosDuration(0, 0))
    assert parse_offered_qos('') == [] and parse_offered_qos('{{{') == [] and parse_offered_qos('[]') == []
    q = adapt_qos(profs)          # one best-effort publisher -> best effort; mixed durability -> volatile
    assert (q.reliability, q.durability, q.depth) == ('best_effort', 'volatile', MIN_VOLATILE_DEPTH)
    latched = adapt_qos([QosProfile(depth=1, durability='transient_local')] * 2)
    assert (latched.reliability, latched.durability, latched.depth) == ('reliable', 'transient_local', 1)
    fb = adapt_qos([])
    assert (fb.reliability, fb.depth, fb.source) == ('reliable', 100, 'fallback')


def test_remaps_and_ros_args():
    assert parse_remaps(['a:=/b', '/x/y:=z']) == {'/a': '/b', '/x/y': '/z'}
    for bad in (['a'], ['a:=b c'], ['1a:=b']):
        with pytest.raises(RecordingError):
            parse_remaps(bad)
    own, ros = split_ros_args(['f.mcap', '--remap', 'a:=b', '--ros-args', '-r', '__ns:=/x', '--', '--loop'])
    assert own == ['f.mcap', '--remap', 'a:=b', '--loop'] and ros == ['--ros-args', '-r', '__ns:=/x']


def test_pacer_deadlines():
    now = [100.0]
    slept = []

    def sleep(dt):
        slept.append(dt)
        now[0] += dt
    p = Pacer(2.0, clock=lambda: now[0], sleep=sleep)
    p.wait(5_000_000_000)          # first message: starts the clock, no wait
    p.wait(6_000_000_000)          # 1 s of log time at 2x -> 0.5 s
    assert now[0] == pytest.approx(100.5)
    p.wait(6_000_000_000)
    assert now[0] == pytest.approx(100.5)
    Pacer(0.0, clock=lambda: now[0], sleep=sleep).wait(10 ** 12)
    assert now[0] == pytest.approx(100.5)
    for bad in (-1.0, float('nan'), float('inf')):
        with pytest.raises(RecordingError):
            Pacer(bad)


# ---------------------------------------------------------------------------
# controller in the loop
# ---------------------------------------------------------------------------

def standin_law(t, st, sp, k_p=1000.0):
    """A stand-in controller: depends on every input the harness passes (position, body
    velocity, attitude, previous command as rotor speeds, reference p / a / q, time)."""
    e = np.asarray(st.p_ned_m) - np.asarray(sp.flat.p_ned_m)
    return (1800.0 + k_p * e[[0, 1, 2, 0]] + 50.0 * np.asarray(st.v_frd_mps)[[0, 1, 2, 2]]
            + 0.01 * np.asarray(st.rotor_speeds_radps)
            + 30.0 * quat_angle_between(st.q_ned_frd, sp.q_ned_frd_des)
            + 5.0 * np.asarray(sp.flat.a_ned_mps2)[[0, 1, 0, 1]] + 0.1 * t)


class Standin:
    def __init__(self, vehicle=None, k_p=1000.0, bias=(0.0, 0.0, 0.0, 0.0)):
        self.k_p, self.bias = k_p, np.array(bias)

    def update(self, t, st, sp):
        return standin_law(t, st, sp, self.k_p) + self.bias


def factory(vehicle):
    return Standin(vehicle)


def factory_perturbed(vehicle):
    return Standin(vehicle, bias=(0.0, 0.0, 0.25, 0.0))


@pytest.fixture(scope='module')
def loop_rec(rec_dir):
    path = rec_dir / 'loop.mcap'
    truth = write_synthetic_flight(path, SyntheticFlight(duration_s=0.6), motor_fn=standin_law)
    return path, truth


def test_loop_reproduces_recording_exactly(loop_rec):
    path, truth = loop_rec
    rep, trunc = controller_in_the_loop(path, Standin())
    assert trunc is None
    assert rep.n_steps == len(truth.t_ns) and rep.skipped == 0
    assert rep.max_abs_diff_radps == [0.0] * 4 and rep.rms_diff_radps == [0.0] * 4
    assert rep.first_s == pytest.approx(truth.t_ns[0] * 1e-9)


def test_loop_reports_expected_difference(loop_rec):
    path, truth = loop_rec
    rep, _ = controller_in_the_loop(path, Standin(bias=(0.0, 0.0, 0.25, -1.0)))
    np.testing.assert_allclose(rep.max_abs_diff_radps, [0.0, 0.0, 0.25, 1.0], atol=1e-9)
    np.testing.assert_allclose(rep.rms_diff_radps, [0.0, 0.0, 0.25, 1.0], atol=1e-9)
    # a gain change: the difference is 100 * e_p (per rotor axis map [x, y, z, x]) at every
    # step, since the harness feeds the recorded inputs (independently: from the truth)
    rep2, _ = controller_in_the_loop(path, Standin(k_p=1100.0))
    e = (truth.p_odom - truth.p_ref)[:, [0, 1, 2, 0]] * 100.0
    np.testing.assert_allclose(rep2.max_abs_diff_radps, np.abs(e).max(axis=0), rtol=1e-6)
    np.testing.assert_allclose(rep2.rms_diff_radps, np.sqrt(np.mean(e ** 2, axis=0)), rtol=1e-6)


def test_loop_pure_core_with_callable():
    from quad_core.types import Setpoint, TrajectorySample, VehicleState
    z = np.zeros(3)
    sp = Setpoint(TrajectorySample(0.0, z, z, z, z, z, 0.0, 0.0, 0.0), np.array([1.0, 0, 0, 0]),
                  z, z, 0.0, z, np.zeros(4))
    steps = [LoopStep(i * 10 ** 6, VehicleState.at_rest(), sp, np.full(4, float(i))) for i in range(5)]
    rep = run_controller_in_the_loop(steps, lambda t, s, p: np.full(4, t * 1e3 + 1.0))
    assert rep.n_steps == 5 and rep.max_abs_diff_radps == [1.0] * 4
    with pytest.raises(ValueError, match=r'shape \(4,\)'):
        run_controller_in_the_loop(steps, lambda t, s, p: np.zeros(3))


def test_loop_with_se3_controller_is_deterministic(rec_dir):
    """The real SE3Controller flown in the recording and re-run in the harness: diff 0
    (measured rotor speeds = the previous command on both sides: with zeros the SE3 motor
    feedback term saturates every rotor)."""
    from quad_control.se3 import SE3Controller
    from quad_core.vehicle import load_vehicle
    veh = load_vehicle('crazyflie')
    ctl = SE3Controller(veh)
    path = rec_dir / 'se3.mcap'
    truth = write_synthetic_flight(path, SyntheticFlight(duration_s=0.3),
                                   motor_fn=lambda t, s, p: ctl.update(t, s, p).rotor_speeds_radps,
                                   state_rotor_speeds='command')
    rep, _ = controller_in_the_loop(path, make_controller('se3', 'crazyflie'), rotor_speeds='command')
    assert rep.n_steps == len(truth.t_ns)
    assert rep.max_abs_diff_all_radps == 0.0
    assert np.all(np.isfinite(truth.motors)) and truth.motors.std() > 0   # it really controlled
    rep2, _ = controller_in_the_loop(path, make_controller('se3', 'crazyflie', drag_aware=False),
                                     rotor_speeds='command')
    assert rep2.max_abs_diff_all_radps > 0.0


def test_loop_cli(loop_rec, ros_env):
    path, _ = loop_rec
    env = dict(ros_env)
    env['PYTHONPATH'] = str(Path(__file__).parent) + os.pathsep + env.get('PYTHONPATH', '')
    r = run_replay(path, '--controller-in-the-loop', '--controller', 'test_replay:factory', '--json',
                   '--max-diff', '0', env=env)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d['schema'] == 'quad_flight.replay_loop/1' and d['max_abs_diff_all_radps'] == 0.0
    r2 = run_replay(path, '--controller-in-the-loop', '--controller', 'test_replay:factory_perturbed',
                    '--max-diff', '0.1', env=env)
    assert 'max-diff' in one_line_error(r2, 4)
    assert '0.25' in r2.stdout


def test_recorded_controller_applies_a_run_time_change_from_its_time():
    """Issue 17: a run-time change of the controller (a parameter record with t_ns, the time
    it is in force from: quad_ros.param_record.in_force_after) is applied by the replay's
    RecordedController before the first step at or after t_ns, exactly as the node takes it
    (ControlStepper.apply, bumpless): commands equal, bit for bit, those of a stepper
    switched by hand at that step; before it they equal the unchanged stepper's, after it
    they differ."""
    from quad_control.gains import default_gains
    from quad_control.stepper import stepper_from_parameters
    from quad_core.hover import hover_setpoint
    from quad_core.types import VehicleState
    from quad_core.vehicle import load_vehicle
    from quad_record.loop import RecordedController
    from quad_record.provenance import ParameterDoc
    veh = load_vehicle('crazyflie')
    base = {**default_gains('crazyflie').to_dict(), 'drag_aware': True,
            'rotor_speed_model': 'lag', 'integral_reset_jump_m': 0.5, 'vehicle': 'crazyflie'}
    changed = dict(base, kp_pos=2.0 * base['kp_pos'] if np.isscalar(base['kp_pos'])
                   else [2.0 * x for x in base['kp_pos']])
    dt_ns = 2_000_000
    t_change = 10 * dt_ns + 1          # made after the step at 20 ms: in force from 22 ms
    history = [ParameterDoc('/controller', 0, (), base, {}),
               ParameterDoc('/controller', t_change, ('kp_pos',), changed, {})]
    recorded = RecordedController(history)
    by_hand, unchanged = (stepper_from_parameters(base, veh) for _ in range(2))
    sp = hover_setpoint(np.array([0.0, 0.0, -1.0]), 0.0, veh)
    switched = False
    for i in range(30):
        t = i * dt_ns
        # a position error that grows, so the position gain matters at every step
        state = VehicleState(np.array([0.01 * i, -0.02, -1.0 + 0.005 * i]), np.zeros(3),
                             np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(4))
        if t >= t_change and not switched:
            by_hand.apply(changed, veh)
            switched = True
        got = recorded.step_ns(t, state, sp).rotor_speeds_radps
        want = by_hand.step(t, state, sp).rotor_speeds_radps
        old = unchanged.step(t, state, sp).rotor_speeds_radps
        np.testing.assert_array_equal(got, want)
        if t < t_change:
            np.testing.assert_array_equal(got, old)
        else:
            assert np.max(np.abs(got - old)) > 1e-3, (i, got, old)
    assert recorded.changes_applied == 1

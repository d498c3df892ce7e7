"""Controller node (issue 5) as a real process, the test playing the simulator and
the planner: odom_ned + setpoint horizons in, motor_speeds out.

Oracle: quad_control.se3.SE3Controller run here on the same inputs (decoded through
quad_ros.conversions, as the node decodes them), with the rotor speeds the node
assumes re-derived here from the first-order motor model. Waits are conditions with
timeouts; the only time measurements are of the node's wall-clock timeouts.
Runtime: about 25 s (three controller processes, one sim + planner + controller).
"""
from __future__ import annotations

import copy
import math
import subprocess
import time

import numpy as np
import pytest

from helpers_ros import ROOT, Proc, node_argv

import rclpy  # noqa: E402 - a dependency of the package: never skipped
from geometry_msgs.msg import QuaternionStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rcl_interfaces.msg import Parameter as ParameterMsg  # noqa: E402
from rcl_interfaces.msg import ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import MultiDOFJointTrajectory  # noqa: E402

from quad_control.gains import default_gains  # noqa: E402
from quad_control.se3 import SE3Controller  # noqa: E402
from quad_core.frames import quat_to_yaw  # noqa: E402
from quad_core.types import TrajectorySample, VehicleState  # noqa: E402
from quad_core.vehicle import load_vehicle  # noqa: E402
from quad_planner.flatness import flat_to_setpoint  # noqa: E402
from quad_planner.trajectories import Circle  # noqa: E402
from quad_ros import conversions, qos  # noqa: E402

DT_NS = 2_000_000
VEHICLE = load_vehicle('crazyflie')


# ---------------------------------------------------------------------------
# harness: a node in this process + node processes (helpers_ros.Proc, logs in tmp_path)
# ---------------------------------------------------------------------------


class Nodes(list):
    """Node processes of one test; all stopped at the end of the test."""

    def __init__(self, env: dict, log_dir):
        super().__init__()
        self.env, self.log_dir = env, log_dir

    def start(self, name: str, params: dict, env: dict | None = None) -> Proc:
        p = Proc(name, node_argv(name, params=params), env or self.env, self.log_dir, cwd=ROOT)
        self.append(p)
        return p


class Peer:
    """This process's ROS node: publishers/subscribers of the graph under test."""

    def __init__(self, env: dict):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=int(env['ROS_DOMAIN_ID']))
        self.node = Node('tester', context=self.ctx)
        self.ex = rclpy.executors.SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.motor: list[JointState] = []
        self.att: list[QuaternionStamped] = []
        n = self.node
        self.odom_pub = n.create_publisher(Odometry, 'odom_ned', qos.STATE_QOS)
        self.sp_pub = n.create_publisher(MultiDOFJointTrajectory, 'setpoint', qos.SETPOINT_QOS)
        n.create_subscription(JointState, 'motor_speeds', self.motor.append, qos.COMMAND_QOS)
        n.create_subscription(QuaternionStamped, 'attitude_setpoint', self.att.append, 10)

    def spin_until(self, cond, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                return False
            self.ex.spin_once(timeout_sec=0.02)
        return True

    def answer_for(self, t_ns: int):
        for m in reversed(self.motor):
            if conversions.odometry_stamp_ns(m) == t_ns:
                return m
        return None

    def wait_answer(self, t_ns: int, timeout: float = 10.0):
        assert self.spin_until(lambda: self.answer_for(t_ns) is not None, timeout), \
            f'no motor_speeds answering t = {t_ns} ns'
        return np.array(self.answer_for(t_ns).velocity)

    def set_parameters(self, node_name: str, **values):
        cli = self.node.create_client(SetParameters, f'/{node_name}/set_parameters')
        assert self.spin_until(cli.service_is_ready, 10.0)
        req = SetParameters.Request()
        for k, v in values.items():
            pv = ParameterValue()
            if isinstance(v, bool):
                pv.type, pv.bool_value = ParameterType.PARAMETER_BOOL, v
            elif isinstance(v, float):
                pv.type, pv.double_value = ParameterType.PARAMETER_DOUBLE, v
            elif isinstance(v, str):
                pv.type, pv.string_value = ParameterType.PARAMETER_STRING, v
            else:
                pv.type, pv.double_array_value = ParameterType.PARAMETER_DOUBLE_ARRAY, \
                    [float(x) for x in v]
            req.parameters.append(ParameterMsg(name=k, value=pv))
        fut = cli.call_async(req)
        assert self.spin_until(fut.done, 10.0)
        self.node.destroy_client(cli)
        return fut.result().results

    def close(self):
        self.node.destroy_node()
        self.ex.shutdown()
        rclpy.shutdown(context=self.ctx)


@pytest.fixture
def tester(ros_env):
    t = Peer(ros_env)
    yield t
    t.close()


@pytest.fixture
def procs(ros_env, tmp_path):
    started = Nodes(ros_env, tmp_path)
    yield started
    for p in started:
        p.stop()


def _connected(tester: Peer, n_sub: int = 1, timeout: float = 30.0):
    """Wait until the controller subscribes odom_ned and setpoint and publishes motor_speeds."""
    ok = tester.spin_until(lambda: tester.odom_pub.get_subscription_count() >= n_sub
                           and tester.sp_pub.get_subscription_count() >= 1
                           and tester.node.count_publishers('motor_speeds') >= 1, timeout)
    assert ok, 'controller did not come up'


# ---------------------------------------------------------------------------
# inputs and the oracle
# ---------------------------------------------------------------------------

CIRCLE = Circle((0.0, 0.0, -1.0), 1.0, speed_mps=1.0, ramp_s=0.5)


def horizon_msg(traj, t0_ns: int, i0: int, n: int) -> MultiDOFJointTrajectory:
    """Setpoints of traj at t0 + (i0 + i) * DT (i < n), stamped with plan origin t0."""
    offs = [(i0 + i) * DT_NS for i in range(n)]
    sps = [flat_to_setpoint(traj.sample(o / 1e9), VEHICLE) for o in offs]
    return conversions.setpoints_to_trajectory(sps, t0_ns, offs)


def perturbed_state(k: int, traj, t_s: float) -> VehicleState:
    """A state near the reference (deterministic offsets, non-trivial attitude)."""
    s = traj.sample(t_s)
    p = s.p_ned_m + 0.05 * np.array([math.sin(k), math.cos(0.7 * k), 0.3 * math.sin(1.3 * k)])
    ang = 0.05 * math.sin(0.5 * k)
    q = np.array([math.cos(ang / 2), math.sin(ang / 2) * 0.6, math.sin(ang / 2) * 0.8, 0.0])
    v_frd = 0.8 * s.v_ned_mps + 0.02 * k
    return VehicleState(p, v_frd, q, np.array([0.1, -0.05, 0.02]) * math.sin(k), np.zeros(4))


def odom_msg(state: VehicleState, t_ns: int) -> Odometry:
    return conversions.state_to_odometry_ned(state, t_ns)


class Oracle:
    """SE3Controller on the node's inputs, with the node's rotor speed assumption
    (first-order motor model on the clamped commands; first step: the setpoint's
    feed-forward speeds)."""

    def __init__(self, gains=None):
        self.c = SE3Controller(VEHICLE, gains or default_gains(VEHICLE.name), drag_aware=True)
        self.w = None
        self.u = None
        self.t = None

    def step(self, t_ns: int, odom: Odometry, sp) -> np.ndarray:
        st = conversions.odometry_ned_to_state(odom)
        if self.w is None:
            w = np.array(sp.rotor_speeds_radps, dtype=float)
        else:
            tau_up, tau_down = VEHICLE.motor_time_constants_s
            dt = (t_ns - self.t) / 1e9
            w = np.array([u + (w0 - u) * math.exp(-dt / (tau_up if u > w0 else tau_down))
                          for u, w0 in zip(self.u, self.w)])
        st = VehicleState(st.p_ned_m, st.v_frd_mps, st.q_ned_frd, st.omega_frd_radps, w)
        u = self.c.update(t_ns / 1e9, st, sp).rotor_speeds_radps
        self.w, self.t = w, t_ns
        self.u = np.clip(u, VEHICLE.rotor_speed_min_radps, VEHICLE.rotor_speed_max_radps)
        return u


def decoded(msg: MultiDOFJointTrajectory):
    return conversions.trajectory_to_setpoints(msg, VEHICLE)


# ---------------------------------------------------------------------------
# tests
# ---------------------------------------------------------------------------


def test_follows_horizon_like_the_core_rejects_nan_and_changes_gains(ros_env, tester, procs):
    procs.start('controller_node', {'publish_debug': True})
    _connected(tester)
    t0 = 3_000_000_000                      # plan origin (not 0: offsets and stamps differ)
    tester.sp_pub.publish(horizon_msg(CIRCLE, t0, 0, 120))
    hz = decoded(horizon_msg(CIRCLE, t0, 0, 120))
    sp_at = dict(zip(hz.times_ns, hz.setpoints))
    oracle = Oracle()
    for k in range(40):
        t = t0 + k * DT_NS
        od = odom_msg(perturbed_state(k, CIRCLE, k * DT_NS / 1e9), t)
        tester.odom_pub.publish(od)
        got = tester.wait_answer(t)
        want = oracle.step(t, od, sp_at[t])
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)
    # the setpoint is not trivial: the feedback acts (commands differ from the feed-forward)
    assert np.max(np.abs(got - sp_at[t].rotor_speeds_radps)) > 1.0
    # debug output: the attitude setpoint of the last step, in map_ned
    assert tester.spin_until(lambda: any(conversions.odometry_stamp_ns(a) == t
                                         for a in tester.att), 5.0)
    a = [a for a in tester.att if conversions.odometry_stamp_ns(a) == t][-1]
    assert a.header.frame_id == 'map_ned'
    q = oracle.c.last_output.q_ned_frd_des
    np.testing.assert_allclose(np.abs([a.quaternion.w, a.quaternion.x, a.quaternion.y,
                                       a.quaternion.z] @ q), 1.0, atol=1e-12)

    # a horizon with a NaN: rejected (warning), never used (the next steps still match)
    proc = procs[0]
    nan_h = horizon_msg(CIRCLE, t0, 0, 200)
    nan_h.points[45].transforms[0].translation.x = float('nan')
    tester.sp_pub.publish(nan_h)
    assert tester.spin_until(lambda: proc.count(r'rejected setpoint \(non_finite\)') >= 1, 10.0)
    # NaN odometry: rejected (warning), never answered; the next valid one is
    k = 40
    t_bad = t0 + k * DT_NS
    bad = odom_msg(perturbed_state(k, CIRCLE, k * DT_NS / 1e9), t_bad)
    bad.pose.pose.position.x = float('nan')
    tester.odom_pub.publish(bad)
    assert tester.spin_until(lambda: proc.count(r'rejected odom_ned \(non_finite\)') >= 1, 10.0)
    assert tester.answer_for(t_bad) is None
    od = odom_msg(perturbed_state(k, CIRCLE, k * DT_NS / 1e9), t_bad)
    tester.odom_pub.publish(od)
    np.testing.assert_allclose(tester.wait_answer(t_bad), oracle.step(t_bad, od, sp_at[t_bad]),
                               rtol=1e-12, atol=1e-9)

    # gains: out of range, unstable and wrongly sized values refused with a reason
    g0 = default_gains(VEHICLE.name)
    ki_unstable = 1.5 * g0.kp_pos[0] * g0.kv_pos[0]
    for bad_kw, word in (({'kp_pos': [-1.0, 16.0, 16.0]}, 'range'),
                         ({'ki_pos': [ki_unstable, 1.0, 1.0]}, 'Routh'),
                         ({'kR': [1.0, 2.0]}, '1 or 3'),
                         ({'tilt_max_rad': 3.0}, 'range')):
        res = tester.set_parameters('controller', **bad_kw)
        assert not res[0].successful and word in res[0].reason, (bad_kw, res[0].reason)
    # an accepted change applies from the next step on, bumplessly (memory kept)
    kp_new = [0.8 * g0.kp_pos[0], 0.8 * g0.kp_pos[1], 0.5 * g0.kp_pos[2]]
    res = tester.set_parameters('controller', kp_pos=kp_new, kw=[0.9 * g0.kw[0]])
    assert res[0].successful, res[0].reason
    oracle.c.set_gains(g0.replace(kp_pos=tuple(kp_new), kw=0.9 * g0.kw[0]))
    for k in range(41, 50):
        t = t0 + k * DT_NS
        od = odom_msg(perturbed_state(k, CIRCLE, k * DT_NS / 1e9), t)
        tester.odom_pub.publish(od)
        np.testing.assert_allclose(tester.wait_answer(t), oracle.step(t, od, sp_at[t]),
                                   rtol=1e-12, atol=1e-9)


def test_waits_for_a_covering_horizon(ros_env, tester, procs):
    procs.start('controller_node', {'rotor_speed_model': 'zero', 'drag_aware': False})
    _connected(tester)
    t0 = 0
    od = odom_msg(perturbed_state(0, CIRCLE, 0.0), t0)
    tester.odom_pub.publish(od)
    # no horizon yet: the controller waits (startup_wait_timeout_s is 5 s)
    assert not tester.spin_until(lambda: tester.answer_for(t0) is not None, 1.0)
    # a horizon not covering t0 does not release it either
    tester.sp_pub.publish(horizon_msg(CIRCLE, t0, 5, 20))
    assert not tester.spin_until(lambda: tester.answer_for(t0) is not None, 0.5)
    # ... a covering one does, at once, with the setpoint at t0
    msg = horizon_msg(CIRCLE, t0, 0, 20)
    tester.sp_pub.publish(msg)
    got = tester.wait_answer(t0, 5.0)
    c = SE3Controller(VEHICLE, default_gains(VEHICLE.name), drag_aware=False)
    want = c.update(0.0, conversions.odometry_ned_to_state(od), decoded(msg)[0]).rotor_speeds_radps
    np.testing.assert_allclose(got, want, rtol=1e-12)
    # between grid points: linear interpolation (same core function the node uses)
    from quad_control.horizon import interpolate_setpoint
    t = t0 + DT_NS + DT_NS // 4
    od = odom_msg(perturbed_state(1, CIRCLE, t / 1e9), t)
    tester.odom_pub.publish(od)
    sp = interpolate_setpoint(decoded(msg)[1], decoded(msg)[2], 0.25)
    want = c.update(t / 1e9, conversions.odometry_ned_to_state(od), sp).rotor_speeds_radps
    np.testing.assert_allclose(tester.wait_answer(t), want, rtol=1e-12)


def _hold_sp(p_ned, yaw):
    z = np.zeros(3)
    return flat_to_setpoint(TrajectorySample(0.0, np.asarray(p_ned, float), z, z, z, z, yaw,
                                             0.0, 0.0), VEHICLE)


def test_holds_after_wall_timeout_and_resumes(ros_env, tester, procs):
    wait_s = 0.6
    proc = procs.start('controller_node', {'rotor_speed_model': 'zero', 'drag_aware': False,
                                           'startup_wait_timeout_s': wait_s,
                                           'setpoint_wait_timeout_s': wait_s,
                                           'setpoint_timeout_s': 0.05})
    _connected(tester)
    c = SE3Controller(VEHICLE, default_gains(VEHICLE.name), drag_aware=False)

    def step(k, sp, t_ns=None, max_wait=10.0):
        t = k * DT_NS if t_ns is None else t_ns
        st = perturbed_state(k, CIRCLE, t / 1e9)
        od = odom_msg(st, t)
        t_pub = time.monotonic()
        tester.odom_pub.publish(od)
        got = tester.wait_answer(t, max_wait)
        waited = time.monotonic() - t_pub
        want = c.update(t / 1e9, conversions.odometry_ned_to_state(od), sp).rotor_speeds_radps
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)
        return waited, st

    # 1. no planner at all: after startup_wait_timeout_s, hover at the current position
    st0 = perturbed_state(0, CIRCLE, 0.0)
    waited, _ = step(0, _hold_sp(st0.p_ned_m, quat_to_yaw(st0.q_ned_frd)))
    assert waited >= wait_s - 0.05
    assert proc.count('setpoint stale') == 1
    # still holding: answered at once
    waited, _ = step(1, _hold_sp(st0.p_ned_m, quat_to_yaw(st0.q_ned_frd)))
    assert waited < wait_s
    # 2. a covering horizon: following again
    msg = horizon_msg(CIRCLE, 0, 0, 10)
    hz = decoded(msg)
    tester.sp_pub.publish(msg)
    # While holding, odometry is answered at once, so the first steps may still hold if
    # the horizon is in flight (another topic: no ordering): follow both branches.
    hold0 = _hold_sp(st0.p_ned_m, quat_to_yaw(st0.q_ned_frd))
    for k in range(2, 10):
        t = k * DT_NS
        od = odom_msg(perturbed_state(k, CIRCLE, t / 1e9), t)
        tester.odom_pub.publish(od)
        got = tester.wait_answer(t)
        st = conversions.odometry_ned_to_state(od)
        branches = []
        for sp in (hz[k], hold0):
            cc = copy.deepcopy(c)
            branches.append((np.max(np.abs(cc.update(t / 1e9, st, sp).rotor_speeds_radps - got)),
                             cc, sp is hz[k]))
        err, c, followed = min(branches, key=lambda b: b[0])
        assert err < 1e-9
    assert followed, 'never followed the fresh horizon'
    assert proc.count('following again') == 1
    # 3. horizon ends and the planner stays silent (its publisher still exists): the
    # controller waits setpoint_wait_timeout_s, then holds the last setpoint position
    last = hz[9]
    waited, _ = step(10, _hold_sp(last.flat.p_ned_m, last.flat.yaw_rad))
    assert waited >= wait_s - 0.05
    assert proc.count('setpoint stale') == 2
    # 4. far past the end (more than setpoint_timeout_s of sim time): holding at once
    waited, _ = step(60, _hold_sp(last.flat.p_ned_m, last.flat.yaw_rad))
    assert waited < wait_s


# Deep reader queue: DDS fills it in its own threads, so a slowly spinning logger here
# does not lose states (a lockstep run publishes ~400 per wall second).
LOG_QOS = QoSProfile(depth=20000, reliability=ReliabilityPolicy.RELIABLE)


def _fly(env, procs, sim_params, planner_params, T_ns):
    """Run dynamics_node + controller_node + planner_node in lockstep until sim time
    T_ns; returns the odom_ned log [(stamp_ns, p_ned_m, wall_s)] and the processes."""
    t = Peer(env)
    try:
        log: list[tuple[int, np.ndarray, float]] = []
        sub = t.node.create_subscription(
            Odometry, 'odom_ned',
            lambda m: log.append((conversions.odometry_stamp_ns(m),
                                  conversions.odometry_ned_to_state(m).p_ned_m,
                                  time.monotonic())), LOG_QOS)
        # The sim starts paused (its start gate) and is released once the whole graph
        # is connected, so this logger sees every state from t = 0.
        run = [procs.start('dynamics_node', {**sim_params, 'paused': True}, env),
               procs.start('controller_node', {}, env),
               procs.start('planner_node', planner_params, env)]
        n = t.node
        assert t.spin_until(lambda: sub.get_publisher_count() >= 1
                            and n.count_subscribers('odom_ned') >= 3
                            and n.count_publishers('motor_speeds') >= 1
                            and n.count_publishers('setpoint') >= 1, 60.0), 'graph incomplete'
        assert all(r.successful for r in t.set_parameters('dynamics_node', paused=False))
        ok = t.spin_until(lambda: bool(log) and log[-1][0] >= T_ns, 90.0)
        assert ok, f'lockstep did not reach {T_ns / 1e9} s of sim time:\n' + '\n'.join(
            p.tail() for p in run)
    finally:
        t.close()
    for p in run:
        p.stop()
    return log, run


def test_lockstep_hover_with_sim_and_planner(ros_env, procs):
    """dynamics_node + planner_node + controller_node: hover at 1 m holds within 1 mm."""
    log, run = _fly(ros_env, procs, {'initial_z_ned_m': -1.0},
                    {'trajectory': 'hover', 'center_m': [0.0, 0.0, -1.0]}, 3_000_000_000)
    stamps = np.array([x[0] for x in log])
    assert stamps[0] == 0 and len(np.unique(stamps)) == 1501, 'lost states in the log'
    P = np.array([x[1] for x in log])
    wall = np.array([x[2] for x in log])
    # every control step once, on the 2 ms grid, in order
    steps = np.unique(stamps)
    assert np.all(np.diff(steps) == DT_NS)
    dev = np.max(np.abs(P - np.array([0.0, 0.0, -1.0])))
    assert dev < 1e-3, f'hover deviates by {dev} m'
    late = stamps > 500_000_000
    rate = (late.sum() - 1) / (wall[late][-1] - wall[late][0])
    print(f'lockstep rate {rate:.0f} control steps per wall second, max deviation {dev:.2e} m')
    assert run[0].count(r'failsafe \(') == 0, run[0].tail()


def test_lockstep_runs_are_deterministic(ros_env, procs):
    """Take-off from the ground and a circle, flown twice: the same states bit for bit
    (plan origin = first odometry, horizons pure functions of (plan, t))."""
    planner = {'trajectory': 'circle', 'center_m': [0.0, 0.0, -1.0]}
    runs = []
    from conftest import next_domain_id
    for i in range(2):
        env = ros_env if i == 0 else dict(ros_env, ROS_DOMAIN_ID=str(next_domain_id()))
        log, _ = _fly(env, procs, {'initial_z_ned_m': 0.0}, planner, 2_000_000_000)
        runs.append({s: p for s, p, _ in log})
    common = sorted(set(runs[0]) & set(runs[1]))
    assert len(common) >= 1001 and common[0] == 0
    assert all(np.array_equal(runs[0][k], runs[1][k]) for k in common)
    assert runs[0][common[-1]][2] < -0.5          # it did take off


def test_bad_parameters_exit_with_one_line(ros_env):
    g0 = default_gains(VEHICLE.name)
    cases = [({'kp_pos': [1.0, 2.0]}, 'kp_pos'),
             ({'a_fb_max_mps2': 1000.0}, 'a_fb_max_mps2'),
             ({'ki_pos': [2.0 * g0.kp_pos[0] * g0.kv_pos[0]]}, 'ki_pos'),
             ({'vehicle': 'no_such_vehicle'}, 'no_such_vehicle'),
             ({'rotor_speed_model': 'magic'}, 'rotor_speed_model')]
    ps = [subprocess.Popen(node_argv('controller_node', params=kw), env=ros_env, cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
          for kw, _ in cases]
    for p, (kw, word) in zip(ps, cases):
        out, err = p.communicate(timeout=60)
        lines = [x for x in err.splitlines() if x.strip()]
        assert p.returncode == 2, (kw, p.returncode, err)
        assert len(lines) == 1 and lines[0].startswith('controller_node: error:'), (kw, err)
        assert word in lines[0], (kw, lines[0])

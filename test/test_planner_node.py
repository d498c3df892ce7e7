"""Planner node (issue 4) as a real process, the test playing the simulator: odom_ned
in, setpoint horizons and the latched planned_path out, goal_pose and parameters.

Oracles: the trajectory classes and the flatness map called here with the same
numbers (so a horizon point must equal flat_to_setpoint(trajectory.sample(t), drag=True):
the planner's default reference includes rotor drag),
quad_core.frames for ENU, geometry (circle radius, goal position) for the path;
for replans, bit-identity of overlapping horizons and Taylor bounds on the union of
all horizons (continuity through a plan switch). The lockstep corner cases: a
subscriber starting late is served on the simulator's re-sent state; goals sent
mid-flight take over at the end of the horizons already sent.
Waits are conditions with timeouts. Runtime: about 15 s.
"""
from __future__ import annotations

import math
import subprocess
import time

import numpy as np
import pytest

from helpers_ros import ROOT, Proc, node_argv
from helpers_setpoint import assert_setpoint_equal as _assert_setpoint_equal
from helpers_setpoint import planner_values as _values
from helpers_setpoint import FLAT_VECTORS as _FLAT_VECTORS
from helpers_setpoint import same_setpoint as _same_setpoint

import rclpy  # noqa: E402 - a dependency of the package: never skipped
from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import Odometry, Path  # noqa: E402
from rcl_interfaces.msg import Parameter as ParameterMsg  # noqa: E402
from rcl_interfaces.msg import ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.node import Node  # noqa: E402
from trajectory_msgs.msg import MultiDOFJointTrajectory  # noqa: E402

from quad_core.frames import (ned_to_enu, quat_enu_flu_to_ned_frd, quat_to_yaw,  # noqa: E402
                              wrap_angle)
from quad_core.types import VehicleState  # noqa: E402
from quad_core.vehicle import load_vehicle  # noqa: E402
from quad_planner import planning as pl  # noqa: E402
from quad_planner.flatness import flat_to_setpoint  # noqa: E402
from quad_planner.trajectories import Circle  # noqa: E402
from quad_ros import conversions, qos  # noqa: E402

DT_NS = 2_000_000
VEHICLE = load_vehicle('crazyflie')


class Planners(list):
    """planner_node processes of one test (helpers_ros.Proc, output in log_dir); all
    stopped at the end of the test."""

    def __init__(self, env: dict, log_dir):
        super().__init__()
        self.env, self.log_dir = env, log_dir

    def start(self, params: dict | None = None, params_file=None) -> Proc:
        p = Proc('planner_node', node_argv('planner_node', params=params,
                                           params_file=params_file),
                 self.env, self.log_dir, cwd=ROOT)
        self.append(p)
        return p


class Peer:
    """This process's node: plays the simulator (odom_ned) and listens."""

    def __init__(self, env):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=int(env['ROS_DOMAIN_ID']))
        self.node = Node('sim_stand_in', context=self.ctx)
        self.ex = rclpy.executors.SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.horizons: list[MultiDOFJointTrajectory] = []
        self.odom_pub = self.node.create_publisher(Odometry, 'odom_ned', qos.STATE_QOS)
        self.goal_pub = self.node.create_publisher(PoseStamped, 'goal_pose', 10)
        self.sp_sub = self.node.create_subscription(MultiDOFJointTrajectory, 'setpoint',
                                                    self.horizons.append, qos.SETPOINT_QOS)

    def spin_until(self, cond, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                return False
            self.ex.spin_once(timeout_sec=0.02)
        return True

    def subscribe_path(self) -> list:
        paths: list[Path] = []
        self.node.create_subscription(Path, 'planned_path', paths.append, qos.PLAN_QOS)
        return paths

    def connected(self, timeout=30.0):
        assert self.spin_until(lambda: self.odom_pub.get_subscription_count() >= 1
                               and self.sp_sub.get_publisher_count() >= 1, timeout), \
            'planner did not come up'

    def first_horizon(self, p_ned, t_ns, timeout=20.0):
        """Send the odometry at t_ns and wait for the horizon stamped t_ns, re-sending the
        same odometry every 0.2 s as the simulator does while it waits for an answer: the
        planner's reliable volatile writer sends nothing to this reader until it has
        matched it, which can come after this side saw the match (a quiet CI run lost the
        one horizon of a single odometry)."""
        end = time.monotonic() + timeout
        while True:
            self.odom(p_ned, t_ns)
            if self.spin_until(lambda: any(_stamp(h) == t_ns for h in self.horizons), 0.2):
                return [h for h in self.horizons if _stamp(h) == t_ns][-1]
            assert time.monotonic() < end, 'expected horizon not received'

    def odom(self, p_ned, t_ns, yaw=0.0):
        st = VehicleState.at_rest(p_ned, yaw)
        self.odom_pub.publish(conversions.state_to_odometry_ned(st, t_ns))

    def wait_horizon(self, pred, timeout=20.0):
        assert self.spin_until(lambda: any(pred(h) for h in self.horizons), timeout), \
            'expected horizon not received'
        return [h for h in self.horizons if pred(h)][-1]

    def set_parameters(self, **values):
        cli = self.node.create_client(SetParameters, '/planner/set_parameters')
        assert self.spin_until(cli.service_is_ready, 10.0)
        req = SetParameters.Request()
        for k, v in values.items():
            pv = ParameterValue()
            if isinstance(v, float):
                pv.type, pv.double_value = ParameterType.PARAMETER_DOUBLE, v
            elif isinstance(v, str):
                pv.type, pv.string_value = ParameterType.PARAMETER_STRING, v
            else:
                pv.type = ParameterType.PARAMETER_DOUBLE_ARRAY
                pv.double_array_value = [float(x) for x in v]
            req.parameters.append(ParameterMsg(name=k, value=pv))
        fut = cli.call_async(req)
        assert self.spin_until(fut.done, 30.0)
        self.node.destroy_client(cli)
        return fut.result().results[0]

    def close(self):
        self.node.destroy_node()
        self.ex.shutdown()
        rclpy.shutdown(context=self.ctx)


@pytest.fixture
def peer(ros_env):
    p = Peer(ros_env)
    yield p
    p.close()


@pytest.fixture
def procs(ros_env, tmp_path):
    started = Planners(ros_env, tmp_path)
    yield started
    for p in started:
        p.stop()


def _stamp(m) -> int:
    return conversions.odometry_stamp_ns(m)


def _poses_enu(path: Path) -> np.ndarray:
    return np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z]
                     for p in path.poses])


# ---------------------------------------------------------------------------


def test_params_file_horizons_on_the_grid_latched_path_and_set_parameters(ros_env, peer, procs,
                                                                         tmp_path):
    center = [1.0, 2.0, -1.5]
    r, v, ramp = 0.5, 0.5, 1.0
    pf = tmp_path / 'planner.yaml'
    pf.write_text('planner:\n  ros__parameters:\n'
                  '    trajectory: circle\n'
                  f'    center_m: [{center[0]}, {center[1]}, {center[2]}]\n'
                  f'    radius_m: {r}\n    speed_mps: {v}\n    ramp_s: {ramp}\n'
                  '    horizon_s: 0.1\n    horizon_dt_s: 0.002\n')
    procs.start(params_file=pf)
    peer.connected()
    circle = Circle(center, r, speed_mps=v, ramp_s=ramp)
    start = circle.sample(0.0).p_ned_m
    t0 = 1_500_000_000                       # plan origin = first odometry stamp
    h1 = peer.first_horizon(start, t0)
    d1 = conversions.trajectory_to_setpoints(h1, VEHICLE)
    n = round(0.1 / 0.002) + 1
    assert d1.offsets_ns == tuple(i * DT_NS for i in range(n))
    for off, sp in zip(d1.offsets_ns, d1.setpoints):
        _assert_setpoint_equal(sp, flat_to_setpoint(circle.sample(off / 1e9), VEHICLE, drag=True))
    assert np.linalg.norm(d1.setpoints[-1].flat.v_ned_mps) > 1e-4   # moving: not trivial

    # odometry passing the middle of the horizon triggers the next one, on the same grid;
    # the overlap is identical
    k_mid = (n - 1) // 2
    for k in range(1, k_mid + 1):
        peer.odom(circle.sample(k * DT_NS / 1e9).p_ned_m, t0 + k * DT_NS)
    h2 = peer.wait_horizon(lambda h: conversions.trajectory_to_setpoints(h, VEHICLE)
                           .offsets_ns[0] == k_mid * DT_NS)
    # two horizons: t0's (again, bit for bit, for each re-sent first odometry: first_horizon)
    # and the one the middle triggered; none for the odometry in between
    firsts = [h for h in peer.horizons if conversions.trajectory_to_setpoints(
        h, VEHICLE).offsets_ns[0] == 0]
    assert len(peer.horizons) == len(firsts) + 1, len(peer.horizons)
    assert all(h == h1 for h in firsts)
    d2 = conversions.trajectory_to_setpoints(h2, VEHICLE)
    assert _stamp(h2) == t0 and d2.offsets_ns[1] - d2.offsets_ns[0] == DT_NS
    common = set(d1.times_ns) & set(d2.times_ns)
    assert len(common) == n - k_mid
    a = dict(zip(d1.times_ns, d1.setpoints))
    for t, sp in zip(d2.times_ns, d2.setpoints):
        if t in common:
            assert np.array_equal(sp.flat.p_ned_m, a[t].flat.p_ned_m)
            assert np.array_equal(sp.q_ned_frd_des, a[t].q_ned_frd_des)

    # a late subscriber gets the latched plan, in 'map' (ENU)
    paths = peer.subscribe_path()
    assert peer.spin_until(lambda: len(paths) >= 1, 10.0)
    P = _poses_enu(paths[0])
    c_enu = ned_to_enu(center)
    assert paths[0].header.frame_id == 'map' and _stamp(paths[0]) == t0
    np.testing.assert_allclose(P[0], ned_to_enu(start), atol=1e-12)
    np.testing.assert_allclose(np.hypot(*(P[:, :2] - c_enu[:2]).T), r, atol=1e-9)
    np.testing.assert_allclose(P[:, 2], 1.5, atol=1e-12)
    assert len(P) > 50

    # set_parameters: bad values refused with a reason, the plan continues
    for kw, word in (({'radius_m': -1.0}, 'range'), ({'trajectory': 'zigzag'}, 'one of'),
                     ({'center_m': [1.0, 2.0]}, '3'), ({'speed_mps': 30.0}, 'limit'),
                     ({'center_m': [1.0, 2.0, -500.0]}, 'geofence')):
        res = peer.set_parameters(**kw)
        assert not res.successful and word in res.reason, (kw, res.reason)
    assert len(paths) == 1
    # an accepted change replans: the new plan (approach, then the new circle) takes over
    # at the end of the horizons sent -- after a full one from the latest odometry
    # (k_mid), horizon_s = 0.1 s -- from the old plan's reference there
    res = peer.set_parameters(radius_m=0.6)
    assert res.successful, res.reason
    assert peer.spin_until(lambda: len(paths) >= 2, 20.0)
    P = _poses_enu(paths[1])
    assert np.hypot(*(P[-1, :2] - c_enu[:2])) == pytest.approx(0.6, abs=1e-9)
    t_s = _stamp(paths[1])
    assert t_s == t0 + k_mid * DT_NS + 100_000_000
    np.testing.assert_allclose(P[0], ned_to_enu(circle.sample((t_s - t0) / 1e9).p_ned_m),
                               atol=1e-9)
    peer.wait_horizon(lambda h: _stamp(h) == t_s)
    dec = _decode_all(peer.horizons)
    i_new = next(i for i, d in enumerate(dec) if d.stamp_ns == t_s)
    assert max(d.times_ns[-1] for d in dec[:i_new]) == t_s
    _union_of_horizons(dec)                 # no setpoint already sent has changed


def _goal(frame, p, q_wxyz=(1.0, 0.0, 0.0, 0.0)) -> PoseStamped:
    g = PoseStamped()
    g.header.frame_id = frame
    g.pose.position.x, g.pose.position.y, g.pose.position.z = (float(x) for x in p)
    o = g.pose.orientation
    o.w, o.x, o.y, o.z = (float(x) for x in q_wxyz)
    return g


def test_goal_pose_replans_and_bad_goals_are_rejected(ros_env, peer, procs):
    proc = procs.start({'trajectory': 'hover', 'v_max_mps': 1.0, 'a_max_mps2': 2.0})
    paths = peer.subscribe_path()
    peer.connected()
    peer.first_horizon([0.0, 0.0, -1.0], 0)
    assert peer.spin_until(lambda: len(paths) == 1, 10.0)

    # goal in 'map' (ENU), heading East (identity q_enu_flu) = yaw pi/2 in NED
    goal_enu = np.array([1.0, 0.5, 2.0])
    peer.goal_pub.publish(_goal('map', goal_enu))
    assert peer.spin_until(lambda: len(paths) == 2, 20.0), '\n'.join(proc.lines[-10:])
    P = _poses_enu(paths[1])
    np.testing.assert_allclose(P[-1], goal_enu, atol=1e-9)
    np.testing.assert_allclose(P[0], [0.0, 0.0, 1.0], atol=1e-12)
    q_end = paths[1].poses[-1].pose.orientation
    yaw_end = quat_to_yaw(quat_enu_flu_to_ned_frd([q_end.w, q_end.x, q_end.y, q_end.z]))
    assert yaw_end == pytest.approx(math.pi / 2, abs=1e-9)
    # the new plan takes over at the end of the horizon from the latest odometry (t = 0)
    t_r = (len(conversions.trajectory_to_setpoints(peer.horizons[0], VEHICLE)) - 1) * DT_NS
    assert t_r == 500_000_000 and _stamp(paths[1]) == t_r
    h = peer.wait_horizon(lambda h: _stamp(h) == t_r)
    d = conversions.trajectory_to_setpoints(h, VEHICLE)
    assert d.offsets_ns[0] == 0
    np.testing.assert_allclose(d.setpoints[0].flat.p_ned_m, [0.0, 0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(d.setpoints[0].flat.v_ned_mps, 0.0, atol=1e-12)
    assert np.linalg.norm(d.setpoints[-1].flat.v_ned_mps) > 1e-3     # on its way

    # bad goals (four different kinds): a warning each, no new plan
    bad = [_goal('map', [float('nan'), 0.0, 1.0]),
           _goal('map', [500.0, 0.0, 1.0]),                      # outside the geofence
           _goal('odom', [1.0, 0.0, 1.0]),                       # unknown frame
           _goal('map_ned', [1.0, 0.0, -1.0], (0.5, 0.0, 0.0, 0.0))]   # non-unit quaternion
    for i, g in enumerate(bad):
        peer.goal_pub.publish(g)
        assert peer.spin_until(lambda: proc.count('rejected goal_pose') == i + 1, 10.0), \
            '\n'.join(proc.lines[-10:])
    reasons = '\n'.join(x for x in proc.lines if 'rejected goal_pose' in x)
    for word in ('non-finite', 'geofence', "unknown frame 'odom'", 'unit quaternion'):
        assert word in reasons
    # the current plan continues: odometry past the middle of the goal plan's first
    # horizon gives the next one
    n = len(d.setpoints)
    for k in range(1, t_r // DT_NS + n // 2 + 2):
        peer.odom([0.0, 0.0, -1.0], k * DT_NS)
    h = peer.wait_horizon(lambda h: _stamp(h) == t_r
                          and conversions.trajectory_to_setpoints(h, VEHICLE).offsets_ns[0] > 0)
    assert len(paths) == 2
    # a goal with a frame prefix, in map_ned
    peer.goal_pub.publish(_goal('uav1/map_ned', [0.0, 0.0, -1.5]))
    assert peer.spin_until(lambda: len(paths) == 3, 20.0)
    np.testing.assert_allclose(_poses_enu(paths[2])[-1], [0.0, 0.0, 1.5], atol=1e-9)


# ---------------------------------------------------------------------------
# lockstep corner cases: a controller starting late, goals taking over mid-flight
# ---------------------------------------------------------------------------

def _decode_all(msgs) -> list:
    return [conversions.trajectory_to_setpoints(m, VEHICLE) for m in msgs]


def _union_of_horizons(decoded) -> dict:
    """{t_ns: Setpoint} over every horizon in arrival order; asserts that each time
    present in several horizons has bit-identical setpoints in all of them (so the
    setpoint a controller uses at t does not depend on which horizon it holds)."""
    union: dict = {}
    for i, d in enumerate(decoded):
        for t, sp in zip(d.times_ns, d.setpoints):
            if t in union:
                assert _same_setpoint(union[t], sp), \
                    f'horizon {i} (stamp {d.stamp_ns} ns) changes the setpoint at t = {t} ns'
            else:
                union[t] = sp
    return union


def _angle(q1, q2) -> float:
    return 2.0 * math.acos(min(1.0, abs(float(np.dot(q1, q2)))))


def _step_defects(sps, dt_s: float) -> dict:
    """Per consecutive pair of setpoints dt_s apart: name -> (largest defect, bound).

    Taylor / trapezoid bounds of a reference continuous in p, v, a, j and yaw, yaw rate
    (snap may jump at a switch): |dp - dt (v0 + v1) / 2| <= dt^3 / 12 max|j|,
    |dv - dt (a0 + a1) / 2| <= dt^3 / 12 max|s|, |da - dt j0| <= dt^2 / 2 max|s|,
    |dj| <= dt max|s|, |dyaw - dt yaw_rate0| <= dt^2 / 2 max|yaw_acc|, the attitude turn
    <= dt max|omega|; per component (sqrt(3) for the norm), maxima over the samples with
    a 1.5x margin (the maxima between samples), plus 1e-9 for rounding."""
    f = [s.flat for s in sps]
    P, V, A, J, S = (np.array([getattr(x, n) for x in f]) for n in _FLAT_VECTORS)
    Y = np.array([x.yaw_rad for x in f])
    Yd = np.array([x.yaw_rate_radps for x in f])
    Ydd = np.array([x.yaw_acc_radps2 for x in f])
    W = np.array([s.omega_frd_des_radps for s in sps])
    q = [s.q_ned_frd_des for s in sps]
    r3 = math.sqrt(3.0)
    jb = 1.5 * np.max(np.abs(J)) + 1e-3
    sb = 1.5 * np.max(np.abs(S)) + 1e-3
    yb = 1.5 * np.max(np.abs(Ydd)) + 1e-3
    wb = 1.5 * np.max(np.linalg.norm(W, axis=1)) + 1e-3
    n = np.linalg.norm
    dyaw = np.array([wrap_angle(y) for y in np.diff(Y)])
    d = {
        'p': (n(np.diff(P, axis=0) - dt_s * (V[:-1] + V[1:]) / 2, axis=1),
              r3 * dt_s ** 3 / 12 * jb),
        'v': (n(np.diff(V, axis=0) - dt_s * (A[:-1] + A[1:]) / 2, axis=1),
              r3 * dt_s ** 3 / 12 * sb),
        'a': (n(np.diff(A, axis=0) - dt_s * J[:-1], axis=1), r3 * dt_s ** 2 / 2 * sb),
        'j': (n(np.diff(J, axis=0), axis=1), r3 * dt_s * sb),
        'yaw': (np.abs(dyaw - dt_s * Yd[:-1]), dt_s ** 2 / 2 * yb),
        'yaw_rate': (np.abs(np.diff(Yd)), dt_s * yb),
        'attitude': (np.array([_angle(a, b) for a, b in zip(q, q[1:])]), dt_s * wb),
    }
    return {k: (float(np.max(v)), float(b) + 1e-9) for k, (v, b) in d.items()}


def _covering(decoded, t_ns):
    """The setpoint at grid time t_ns of the most recently received horizon holding it."""
    for d in reversed(decoded):
        if d.times_ns[0] <= t_ns <= d.times_ns[-1]:
            i = (t_ns - d.times_ns[0]) // DT_NS
            if d.times_ns[i] == t_ns:
                return d.setpoints[i]
    return None


def test_repeated_odometry_serves_a_subscriber_that_starts_late(ros_env, peer, procs):
    """A controller starting after the planner sent the horizon covering t = 0 gets one
    when the simulator re-sends that state (it does for a new subscriber and every
    0.2 s while waiting) -- not only after its startup_wait_timeout_s (10 s)."""
    procs.start({'trajectory': 'hover'})
    peer.connected()
    first = conversions.trajectory_to_setpoints(peer.first_horizon([0.0, 0.0, -1.0], 0), VEHICLE)
    late: list = []
    sub = peer.node.create_subscription(MultiDOFJointTrajectory, 'setpoint', late.append,
                                        qos.SETPOINT_QOS)
    assert peer.spin_until(lambda: sub.get_publisher_count() >= 1, 10.0)

    def served():
        return _covering(_decode_all(late), 0) is not None

    t_wall = time.monotonic()
    ok = False
    while not ok and time.monotonic() - t_wall < 3.0:     # the simulator's re-send
        peer.odom([0.0, 0.0, -1.0], 0)
        ok = peer.spin_until(served, 0.2)
    assert ok, 'a late subscriber got no horizon covering t = 0 after 3 s of re-sent odometry'
    print(f'late subscriber served after {time.monotonic() - t_wall:.3f} s (wall)')
    # the same horizon again, bit for bit (a pure function of (plan, t))
    d = [x for x in _decode_all(late) if x.times_ns[0] == 0][0]
    assert d.stamp_ns == first.stamp_ns and d.offsets_ns == first.offsets_ns
    assert all(_same_setpoint(a, b) for a, b in zip(d.setpoints, first.setpoints))
    _union_of_horizons(_decode_all(peer.horizons))


def test_goals_mid_flight_take_over_continuously(ros_env, peer, procs):
    """The test plays the simulator and a controller (each odom_ned answered from the
    most recently received horizon covering it, as quad_control.node does; the
    controller never waits for the planner while it holds a covering horizon). Two
    goals sent while flying a circle, the second before the first plan has taken over:
    every horizon agrees with every earlier one wherever they overlap, the union of all
    horizons is continuous in p, v, a, j, yaw and attitude (Taylor bounds,
    :func:`_step_defects`) through both switches, and each new plan starts at the end
    of the horizons sent before it from the reference state there."""
    center, r = [0.0, 0.0, -1.0], 1.0
    procs.start({'trajectory': 'circle', 'center_m': center, 'radius_m': r, 'speed_mps': 1.0,
                 'ramp_s': 1.0})
    paths = peer.subscribe_path()
    peer.connected()
    assert peer.spin_until(lambda: peer.goal_pub.get_subscription_count() >= 1, 10.0)
    circle = Circle(center, r, speed_mps=1.0, ramp_s=1.0)
    goals = {400: np.array([0.5, -0.5, -1.5]), 450: np.array([-0.5, 0.5, -1.2])}
    n_steps = 1250
    decoded: list = []
    seen: dict = {}
    p = circle.sample(0.0).p_ned_m
    for k in range(n_steps):
        t = k * DT_NS
        peer.odom(p, t)
        if k in goals:
            peer.goal_pub.publish(_goal('map_ned', goals[k]))
        peer.ex.spin_once(timeout_sec=0.0)        # take what has arrived, do not wait

        def have():
            decoded.extend(_decode_all(peer.horizons[len(decoded):]))
            return _covering(decoded, t) is not None
        assert peer.spin_until(have, 20.0), f'no horizon covering t = {t} ns'
        seen[t] = _covering(decoded, t)
        p = seen[t].flat.p_ned_m
    assert peer.spin_until(lambda: len(paths) >= 3, 10.0)
    decoded.extend(_decode_all(peer.horizons[len(decoded):]))

    # what the controller flew: the transient at the switches (printed for the report)
    times = sorted(seen)
    used = _step_defects([seen[t] for t in times], DT_NS / 1e9)
    print('controller-used setpoints, largest step defect / bound: ' +
          ', '.join(f'{k} {v:.3g} / {b:.3g}' for k, (v, b) in used.items()))
    for k, (v, b) in used.items():
        assert v <= b, f'{k} jumps by {v:.3g} (bound {b:.3g}) in the setpoints used'

    # all horizons agree where they overlap; their union is continuous
    union = _union_of_horizons(decoded)
    ut = sorted(union)
    assert np.all(np.diff(ut) == DT_NS)
    for k, (v, b) in _step_defects([union[t] for t in ut], DT_NS / 1e9).items():
        assert v <= b, f'{k} jumps by {v:.3g} (bound {b:.3g}) in the union of horizons'

    # the switches: each new plan starts where the horizons sent before it end
    t_s = [_stamp(x) for x in paths[1:3]]
    for ts, path, g in zip(t_s, paths[1:3], goals.values()):
        i_new = next(i for i, d in enumerate(decoded) if d.stamp_ns == ts)
        assert max(d.times_ns[-1] for d in decoded[:i_new]) == ts
        P = _poses_enu(path)
        np.testing.assert_allclose(P[0], ned_to_enu(union[ts].flat.p_ned_m), atol=1e-9)
        np.testing.assert_allclose(P[-1], ned_to_enu(g), atol=1e-9)
    assert 400 * DT_NS < t_s[0] < 450 * DT_NS + 500_000_000 < t_s[1] < times[-1] - 400_000_000
    assert any(d.times_ns[0] < t_s[0] < d.times_ns[-1] for d in decoded)   # spanning a switch
    # the circle up to the first switch, then each goal plan from the state of the plan
    # before at its switch (re-planned here with the same settings) up to the next one
    for t in (t_s[0] - 100 * DT_NS, t_s[0]):
        _assert_setpoint_equal(union[t], flat_to_setpoint(circle.sample(t / 1e9), VEHICLE, drag=True))
    s = pl.settings_from_values(_values(trajectory='circle', center_m=center, radius_m=r,
                                        speed_mps=1.0, ramp_s=1.0))
    g1, g2 = goals.values()
    new1 = pl.plan_from_goal(s, VEHICLE, circle.sample(t_s[0] / 1e9), g1, 0.0)
    new2 = pl.plan_from_goal(s, VEHICLE, new1.sample((t_s[1] - t_s[0]) / 1e9), g2, 0.0)
    for t in (t_s[0] + DT_NS, t_s[0] + 100 * DT_NS, t_s[1]):
        _assert_setpoint_equal(union[t], flat_to_setpoint(new1.sample((t - t_s[0]) / 1e9),
                                                          VEHICLE, drag=True), tol=1e-9)
    for t in (t_s[1] + DT_NS, times[-1]):
        _assert_setpoint_equal(seen[t], flat_to_setpoint(new2.sample((t - t_s[1]) / 1e9),
                                                         VEHICLE, drag=True), tol=1e-9)
    assert np.linalg.norm(seen[times[-1]].flat.p_ned_m
                          - circle.sample(times[-1] / 1e9).p_ned_m) > 0.05


def test_bad_parameters_exit_with_one_line(ros_env, tmp_path):
    cases = [({'radius_m': -1.0}, 'radius_m'),
             ({'trajectory': 'zigzag'}, 'trajectory'),
             ({'radius_m': 1}, 'radius_m'),                        # integer for a double
             ({'trajectory': 'waypoints', 'waypoints_m': [1.0, 2.0]}, 'waypoints_m'),
             ({'trajectory': 'circle', 'radius_m': 0.5, 'speed_mps': 20.0}, 'limit'),
             ({'trajectory': 'line', 'line_end_m': [0.0, 0.0, -300.0]}, 'geofence')]
    ps = [subprocess.Popen(node_argv('planner_node', params=kw), env=ros_env, cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
          for kw, _ in cases]
    for p, (kw, word) in zip(ps, cases):
        out, err = p.communicate(timeout=60)
        lines = [x for x in err.splitlines() if x.strip()]
        assert p.returncode == 2, (kw, p.returncode, err)
        assert len(lines) == 1, (kw, err)
        assert lines[0].startswith('planner_node: error:') and word in lines[0], (kw, lines[0])

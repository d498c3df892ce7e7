"""quad_ros.conversions: core dataclasses <-> ROS messages.

Oracles: scipy Rotation (rotations, ENU/FLU consistency), pymap3d (geodesy),
explicit permutation matrices written here (covariances); no ROS graph needed.
"""
import math

import numpy as np
import pymap3d
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from builtin_interfaces.msg import Duration, Time
from sensor_msgs.msg import JointState, NavSatFix, NavSatStatus

from quad_core.constants import GRAVITY_MPS2
from quad_core.geodesy import GeoPoint, ned_to_geodetic
from quad_core.types import MotorCommand, VehicleState
from quad_core.vehicle import load_vehicle
from quad_planner.flatness import flat_to_setpoint
from quad_planner.trajectories import Circle, Figure8, YawMode
from quad_ros import conversions as conv
from quad_ros.conversions import MessageRejected

# Independent frame matrices (REP-103 vs NED/FRD), written out here on purpose.
M_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
M_FLU_FRD = np.diag([1.0, -1.0, -1.0])

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
vec3 = st.lists(finite, min_size=3, max_size=3).map(np.array)
unit_quat = (st.lists(st.floats(-1, 1), min_size=4, max_size=4)
             .map(np.array).filter(lambda q: np.linalg.norm(q) > 0.1)
             .map(lambda q: q / np.linalg.norm(q)))
speeds = st.lists(st.floats(0, 3000), min_size=4, max_size=4).map(np.array)
states = st.builds(VehicleState, vec3, vec3, unit_quat, vec3, speeds)
stamps = st.integers(0, 2 ** 31 * 10 ** 9 - 1)


def R_of(msg_quat):
    return Rotation.from_quat([msg_quat.x, msg_quat.y, msg_quat.z, msg_quat.w]).as_matrix()


def R_wxyz(q):
    return Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()


def xyz(m):
    return np.array([m.x, m.y, m.z])


def kind_of(fn, *a, **kw):
    with pytest.raises(MessageRejected) as e:
        fn(*a, **kw)
    assert isinstance(e.value, ValueError)
    assert e.value.kind in conv.REJECT_KINDS
    return e.value.kind


# ---------------------------------------------------------------------------
# time and frame names
# ---------------------------------------------------------------------------


@given(st.integers(-2 ** 31 * 10 ** 9, 2 ** 31 * 10 ** 9 - 1))
def test_time_round_trip_is_exact_integer_ns(ns):
    t = conv.ns_to_time(ns)
    assert 0 <= t.nanosec < 10 ** 9
    assert conv.time_to_ns(t) == ns and isinstance(conv.time_to_ns(t), int)
    d = conv.ns_to_duration(ns)
    assert conv.duration_to_ns(d) == ns


def test_time_fills_in_place_and_rejects_overflow():
    t = Time()
    assert conv.ns_to_time(1_500_000_001, t) is t and (t.sec, t.nanosec) == (1, 500_000_001)
    d = Duration()
    assert conv.ns_to_duration(-1, d) is d and (d.sec, d.nanosec) == (-1, 999_999_999)
    with pytest.raises(ValueError):
        conv.ns_to_time(2 ** 31 * 10 ** 9)
    assert conv.time_to_ns(conv.clock_message(123_456_789_012).clock) == 123_456_789_012


def test_frame_prefix():
    assert conv.frame_id('map_ned') == 'map_ned'
    assert conv.frame_id('map', 'uav1') == conv.frame_id('map', 'uav1/') == 'uav1/map'


# ---------------------------------------------------------------------------
# Odometry
# ---------------------------------------------------------------------------


@given(states, stamps)
def test_odometry_ned_round_trip_exact(s, t):
    m = conv.state_to_odometry_ned(s, t)
    assert (m.header.frame_id, m.child_frame_id) == ('map_ned', 'base_link_frd')
    assert conv.odometry_stamp_ns(m) == t
    # Field layout: pose = (p_ned, q_ned_frd); twist in the child frame FRD.
    np.testing.assert_array_equal(xyz(m.pose.pose.position), s.p_ned_m)
    np.testing.assert_array_equal(xyz(m.twist.twist.linear), s.v_frd_mps)
    np.testing.assert_array_equal(xyz(m.twist.twist.angular), s.omega_frd_radps)
    np.testing.assert_allclose(R_of(m.pose.pose.orientation), R_wxyz(s.q_ned_frd), atol=1e-12)
    back = conv.odometry_ned_to_state(m, s.rotor_speeds_radps)
    for f in ('p_ned_m', 'v_frd_mps', 'omega_frd_radps', 'rotor_speeds_radps'):
        np.testing.assert_array_equal(getattr(back, f), getattr(s, f))
    np.testing.assert_allclose(back.q_ned_frd, s.q_ned_frd, atol=1e-15)
    np.testing.assert_array_equal(conv.odometry_ned_to_state(m).rotor_speeds_radps, np.zeros(4))


@given(states, stamps)
def test_odometry_enu_matches_ned_by_independent_math(s, t):
    ned = conv.state_to_odometry_ned(s, t)
    enu = conv.state_to_odometry_enu(s, t)
    assert (enu.header.frame_id, enu.child_frame_id) == ('map', 'base_link')
    assert enu.header.stamp == ned.header.stamp
    R_ned_frd = R_of(ned.pose.pose.orientation)
    R_enu_flu = R_of(enu.pose.pose.orientation)
    # R_enu_flu = R_enu_ned R_ned_frd R_frd_flu
    np.testing.assert_allclose(R_enu_flu, M_ENU_NED @ R_ned_frd @ M_FLU_FRD, atol=1e-12)
    np.testing.assert_allclose(xyz(enu.pose.pose.position),
                               M_ENU_NED @ xyz(ned.pose.pose.position), atol=0)
    np.testing.assert_array_equal(xyz(enu.twist.twist.linear), M_FLU_FRD @ s.v_frd_mps)
    np.testing.assert_array_equal(xyz(enu.twist.twist.angular), M_FLU_FRD @ s.omega_frd_radps)
    # The same world-frame velocity seen from both messages.
    v_world_ned = R_ned_frd @ xyz(ned.twist.twist.linear)
    v_world_enu = R_enu_flu @ xyz(enu.twist.twist.linear)
    np.testing.assert_allclose(v_world_enu, M_ENU_NED @ v_world_ned, atol=1e-9)
    back = conv.odometry_enu_to_state(enu, s.rotor_speeds_radps)
    np.testing.assert_allclose(back.p_ned_m, s.p_ned_m, atol=0)
    np.testing.assert_allclose(back.v_frd_mps, s.v_frd_mps, atol=0)
    np.testing.assert_allclose(R_wxyz(back.q_ned_frd), R_wxyz(s.q_ned_frd), atol=1e-12)


def test_odometry_enu_known_attitude():
    # Nose East in NED (yaw +90 deg) is nose East in ENU too: R_enu_flu = identity.
    s = VehicleState.at_rest((1.0, 2.0, -3.0), yaw_rad=math.pi / 2)
    enu = conv.state_to_odometry_enu(s, 0)
    np.testing.assert_allclose(R_of(enu.pose.pose.orientation), np.eye(3), atol=1e-12)
    np.testing.assert_array_equal(xyz(enu.pose.pose.position), [2.0, 1.0, 3.0])


def _spd(rng, n=6):
    A = rng.normal(size=(n, n))
    return A @ A.T + n * np.eye(n)


def test_odometry_covariances():
    rng = np.random.default_rng(3)
    P, T = _spd(rng), _spd(rng)
    s = VehicleState.at_rest()
    ned = conv.state_to_odometry_ned(s, 0, pose_covariance=P, twist_covariance=T)
    np.testing.assert_array_equal(np.reshape(ned.pose.covariance, (6, 6)), P)
    np.testing.assert_array_equal(np.reshape(ned.twist.covariance, (6, 6)), T)
    enu = conv.state_to_odometry_enu(s, 0, pose_covariance_ned=P, twist_covariance_frd=T)
    B = np.zeros((6, 6))
    B[:3, :3] = B[3:, 3:] = M_ENU_NED
    F = np.zeros((6, 6))
    F[:3, :3] = F[3:, 3:] = M_FLU_FRD
    np.testing.assert_allclose(np.reshape(enu.pose.covariance, (6, 6)), B @ P @ B.T, atol=1e-12)
    np.testing.assert_allclose(np.reshape(enu.twist.covariance, (6, 6)), F @ T @ F.T, atol=1e-12)
    with pytest.raises(ValueError):
        conv.state_to_odometry_ned(s, 0, pose_covariance=np.zeros(5))


def test_odometry_frame_checks_and_prefix():
    s = VehicleState.at_rest()
    m = conv.state_to_odometry_ned(s, 0, 'uav1/')
    assert (m.header.frame_id, m.child_frame_id) == ('uav1/map_ned', 'uav1/base_link_frd')
    conv.odometry_ned_to_state(m)                       # any prefix by default
    conv.odometry_ned_to_state(m, frame_prefix='uav1')
    assert kind_of(conv.odometry_ned_to_state, m, frame_prefix='uav2/') == 'frame'
    assert kind_of(conv.odometry_ned_to_state, m, frame_prefix='') == 'frame'
    enu = conv.state_to_odometry_enu(s, 0)
    assert kind_of(conv.odometry_ned_to_state, enu) == 'frame'     # ENU is never read as NED
    assert kind_of(conv.odometry_enu_to_state, m) == 'frame'


def test_odometry_rejections():
    s = VehicleState.at_rest((0.0, 0.0, -1.0))
    m = conv.state_to_odometry_ned(s, 0)
    m.pose.pose.position.x = math.nan
    assert kind_of(conv.odometry_ned_to_state, m) == 'non_finite'
    m = conv.state_to_odometry_ned(s, 0)
    m.twist.twist.angular.z = math.inf
    assert kind_of(conv.odometry_ned_to_state, m) == 'non_finite'
    m = conv.state_to_odometry_ned(s, 0)
    m.pose.pose.orientation.w = 2.0
    assert kind_of(conv.odometry_ned_to_state, m) == 'quaternion'
    m.pose.pose.orientation.w = 0.0
    m.pose.pose.orientation.x = m.pose.pose.orientation.y = m.pose.pose.orientation.z = 0.0
    assert kind_of(conv.odometry_ned_to_state, m) == 'quaternion'
    # Within tolerance (float32-ish source): accepted and normalised.
    m = conv.state_to_odometry_ned(s, 0)
    m.pose.pose.orientation.w = 1.0 + 1e-5
    q = conv.odometry_ned_to_state(m).q_ned_frd
    assert abs(np.linalg.norm(q) - 1.0) < 1e-15


# ---------------------------------------------------------------------------
# JointState motor speeds
# ---------------------------------------------------------------------------


@given(speeds, stamps)
def test_motor_command_round_trip(w, t):
    m = conv.motor_command_to_joint_state(MotorCommand(w), t)
    assert list(m.name) == ['rotor_0', 'rotor_1', 'rotor_2', 'rotor_3']
    assert conv.odometry_stamp_ns(m) == t and len(m.position) == 0 and len(m.effort) == 0
    np.testing.assert_array_equal(conv.joint_state_to_motor_command(m).rotor_speeds_radps, w)
    # Reused message.
    m2 = conv.motor_command_to_joint_state(MotorCommand(w[::-1].copy()), t + 1, out=m)
    assert m2 is m and conv.odometry_stamp_ns(m) == t + 1
    np.testing.assert_array_equal(conv.motor_speeds_from_joint_state(m), w[::-1])


def test_joint_state_any_order_and_rejections():
    m = JointState(name=['rotor_3', 'rotor_1', 'rotor_0', 'rotor_2'], velocity=[3.0, 1.0, 0.0, 2.0])
    assert conv.motor_speeds_from_joint_state(m) == [0.0, 1.0, 2.0, 3.0]
    ok = ['rotor_0', 'rotor_1', 'rotor_2', 'rotor_3']
    cases = [
        (JointState(name=ok, velocity=[1.0, math.nan, 1.0, 1.0]), 'non_finite'),
        (JointState(name=ok, velocity=[1.0, 1.0, math.inf, 1.0]), 'non_finite'),
        (JointState(name=ok, velocity=[1.0, -0.5, 1.0, 1.0]), 'negative_speed'),
        (JointState(name=ok, velocity=[1.0, 1.0, 1.0]), 'size'),
        (JointState(name=ok, velocity=[]), 'size'),
        (JointState(name=ok[:3], velocity=[1.0, 1.0, 1.0]), 'names'),
        (JointState(name=['a', 'b', 'c', 'd'], velocity=[1.0] * 4), 'names'),
        (JointState(name=['rotor_0'] * 4, velocity=[1.0] * 4), 'names'),
    ]
    for msg, kind in cases:
        assert kind_of(conv.motor_speeds_from_joint_state, msg) == kind, msg
        assert kind_of(conv.joint_state_to_motor_command, msg) == kind


# ---------------------------------------------------------------------------
# setpoint horizons (MultiDOFJointTrajectory)
# ---------------------------------------------------------------------------

CF = load_vehicle('crazyflie')


def _horizon(traj, t0_s, n, dt_s):
    return [flat_to_setpoint(traj.sample(t0_s + i * dt_s), CF) for i in range(n)]


def _assert_setpoints_equal(a, b, rotor_rtol=1e-9):
    fa, fb = a.flat, b.flat
    for f in ('p_ned_m', 'v_ned_mps', 'a_ned_mps2', 'j_ned_mps3', 's_ned_mps4'):
        np.testing.assert_array_equal(getattr(fb, f), getattr(fa, f), err_msg=f)
    for f in ('yaw_rad', 'yaw_rate_radps', 'yaw_acc_radps2'):
        assert getattr(fb, f) == getattr(fa, f), f
    np.testing.assert_allclose(R_wxyz(b.q_ned_frd_des), R_wxyz(a.q_ned_frd_des), atol=1e-15)
    for f in ('omega_frd_des_radps', 'alpha_frd_des_radps2', 'torque_frd_nm'):
        np.testing.assert_array_equal(getattr(b, f), getattr(a, f), err_msg=f)
    assert b.thrust_n == a.thrust_n
    np.testing.assert_allclose(b.rotor_speeds_radps, a.rotor_speeds_radps, rtol=rotor_rtol)


@pytest.mark.parametrize('traj', [
    Figure8((0.0, 0.0, -1.0), a_m=1.0, b_m=0.5, omega_radps=1.0, yaw=YawMode('spin', 0.3, 0.7)),
    Circle((1.0, -2.0, -1.5), 0.8, speed_mps=1.2, yaw=YawMode('follow_velocity')),
])
def test_setpoint_horizon_round_trip(traj):
    t0_ns = 7_000_000_000                   # plan origin (sim time)
    sps = _horizon(traj, 0.4, 12, 0.002)    # offsets 0.4 s ... (trajectory time)
    offsets = [400_000_000 + 2_000_000 * i for i in range(12)]
    m = conv.setpoints_to_trajectory(sps, t0_ns, offsets, frame_prefix='uav1')
    assert m.header.frame_id == 'uav1/map_ned' and conv.time_to_ns(m.header.stamp) == t0_ns
    assert list(m.joint_names) == ['base_link_frd', 'flat_derivatives']
    assert len(m.points) == 12
    # Exact layout of one point (module docstring).
    pt, sp = m.points[3], sps[3]
    assert conv.duration_to_ns(pt.time_from_start) == offsets[3]
    np.testing.assert_array_equal(xyz(pt.transforms[0].translation), sp.flat.p_ned_m)
    np.testing.assert_allclose(R_of(pt.transforms[0].rotation), R_wxyz(sp.q_ned_frd_des),
                               atol=1e-15)
    np.testing.assert_array_equal(xyz(pt.velocities[0].linear), sp.flat.v_ned_mps)
    np.testing.assert_array_equal(xyz(pt.velocities[0].angular), sp.omega_frd_des_radps)
    np.testing.assert_array_equal(xyz(pt.accelerations[0].linear), sp.flat.a_ned_mps2)
    np.testing.assert_array_equal(xyz(pt.accelerations[0].angular), sp.alpha_frd_des_radps2)
    np.testing.assert_array_equal(xyz(pt.transforms[1].translation), sp.flat.j_ned_mps3)
    r = pt.transforms[1].rotation
    assert (r.x, r.y, r.z, r.w) == (0.0, 0.0, 0.0, 1.0)
    np.testing.assert_array_equal(xyz(pt.velocities[1].linear), sp.flat.s_ned_mps4)
    np.testing.assert_array_equal(xyz(pt.velocities[1].angular),
                                  [sp.flat.yaw_rad, sp.flat.yaw_rate_radps, sp.flat.yaw_acc_radps2])
    np.testing.assert_array_equal(xyz(pt.accelerations[1].linear), [sp.thrust_n, 0.0, 0.0])
    np.testing.assert_array_equal(xyz(pt.accelerations[1].angular), sp.torque_frd_nm)

    h = conv.trajectory_to_setpoints(m, CF, frame_prefix='uav1/')
    assert h.stamp_ns == t0_ns and h.offsets_ns == tuple(offsets)
    assert h.times_ns == tuple(t0_ns + o for o in offsets)
    assert len(h) == 12
    for a, b, o in zip(sps, h, offsets):
        assert b.flat.t_s == o * 1e-9
        _assert_setpoints_equal(a, b)        # rotor speeds recomputed by the mixer
    # Without a vehicle the rotor speeds are unknown.
    assert np.all(np.isnan(conv.trajectory_to_setpoints(m)[0].rotor_speeds_radps))


def test_setpoint_default_offsets_from_flat_time():
    traj = Figure8((0.0, 0.0, -1.0))
    sps = _horizon(traj, 1.0, 3, 0.01)
    m = conv.setpoints_to_trajectory(sps, 5)
    h = conv.trajectory_to_setpoints(m, CF)
    assert h.offsets_ns == (1_000_000_000, 1_010_000_000, 1_020_000_000)
    with pytest.raises(ValueError):
        conv.setpoints_to_trajectory([], 0)
    with pytest.raises(ValueError):
        conv.setpoints_to_trajectory(sps, 0, [0, 0, 1])        # not strictly increasing
    with pytest.raises(ValueError):
        conv.setpoints_to_trajectory(sps, 0, [0, 1])           # wrong length


def test_setpoint_rejections():
    traj = Figure8((0.0, 0.0, -1.0))
    sps = _horizon(traj, 0.0, 3, 0.002)

    def fresh():
        return conv.setpoints_to_trajectory(sps, 0, [0, 2_000_000, 4_000_000])

    m = fresh()
    m.joint_names = ['base_link_frd']
    assert kind_of(conv.trajectory_to_setpoints, m) == 'names'
    m = fresh()
    m.points = []
    assert kind_of(conv.trajectory_to_setpoints, m) == 'size'
    m = fresh()
    m.points[1].transforms = m.points[1].transforms[:1]
    assert kind_of(conv.trajectory_to_setpoints, m) == 'size'
    m = fresh()
    m.points[2].time_from_start = m.points[1].time_from_start
    assert kind_of(conv.trajectory_to_setpoints, m) == 'time'
    m = fresh()
    m.points[0].velocities[1].linear.y = math.nan          # snap
    assert kind_of(conv.trajectory_to_setpoints, m) == 'non_finite'
    m = fresh()
    m.points[0].accelerations[1].linear.x = -1.0           # thrust
    assert kind_of(conv.trajectory_to_setpoints, m) == 'range'
    m = fresh()
    m.points[0].transforms[0].rotation.w = 3.0
    assert kind_of(conv.trajectory_to_setpoints, m) == 'quaternion'
    m = fresh()
    m.header.frame_id = 'map'
    assert kind_of(conv.trajectory_to_setpoints, m) == 'frame'


# ---------------------------------------------------------------------------
# IMU, NavSatFix
# ---------------------------------------------------------------------------


@given(vec3, vec3, stamps)
def test_imu_flu_and_round_trip(w_frd, f_frd, t):
    m = conv.imu_message(t, w_frd, f_frd, 'uav3', gyro_variance_radps2=0.01,
                         accel_variance_mps4=0.04)
    assert m.header.frame_id == 'uav3/base_link'
    np.testing.assert_array_equal(xyz(m.angular_velocity), M_FLU_FRD @ w_frd)
    np.testing.assert_array_equal(xyz(m.linear_acceleration), M_FLU_FRD @ f_frd)
    assert m.orientation_covariance[0] == -1.0
    np.testing.assert_array_equal(np.reshape(m.angular_velocity_covariance, (3, 3)),
                                  0.01 * np.eye(3))
    r = conv.imu_to_frd(m)
    assert r.stamp_ns == t
    np.testing.assert_array_equal(r.omega_frd_radps, w_frd)
    np.testing.assert_array_equal(r.specific_force_frd_mps2, f_frd)


def test_imu_at_rest_reads_plus_g_up_in_flu():
    # Level at rest: the accelerometer reads -g along z_FRD (up), i.e. +g along z_FLU.
    m = conv.imu_message(0, np.zeros(3), np.array([0.0, 0.0, -GRAVITY_MPS2]))
    assert m.linear_acceleration.z == pytest.approx(GRAVITY_MPS2)
    m.linear_acceleration.x = math.nan
    assert kind_of(conv.imu_to_frd, m) == 'non_finite'


def test_navsat_fix_against_pymap3d():
    home = GeoPoint.from_deg(47.397742, 8.545594, 488.0)
    p_ned = np.array([120.0, -35.0, -42.0])
    m = conv.navsat_fix_message(10, ned_to_geodetic(p_ned, home), 'uav1', position_std_m=0.5)
    lat, lon, alt = pymap3d.ned2geodetic(*p_ned, 47.397742, 8.545594, 488.0)
    assert m.latitude == pytest.approx(lat, abs=1e-9)
    assert m.longitude == pytest.approx(lon, abs=1e-9)
    assert m.altitude == pytest.approx(alt, abs=1e-4)
    assert m.header.frame_id == 'uav1/base_link' and conv.odometry_stamp_ns(m) == 10
    assert m.status.status == NavSatStatus.STATUS_FIX
    assert m.position_covariance_type == NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN
    np.testing.assert_allclose(np.reshape(m.position_covariance, (3, 3)), 0.25 * np.eye(3))
    g = conv.navsat_fix_to_geopoint(m)
    assert g.lat_deg == pytest.approx(lat, abs=1e-9) and g.alt_m == pytest.approx(alt, abs=1e-4)
    m.status.status = NavSatStatus.STATUS_NO_FIX
    assert kind_of(conv.navsat_fix_to_geopoint, m) == 'range'
    m.status.status = NavSatStatus.STATUS_FIX
    m.latitude = math.nan
    assert kind_of(conv.navsat_fix_to_geopoint, m) == 'non_finite'
    m.latitude = 91.0
    assert kind_of(conv.navsat_fix_to_geopoint, m) == 'range'

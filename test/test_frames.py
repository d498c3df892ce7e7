"""Tests for quad_core.frames.

Oracles written by others: scipy.spatial.transform.Rotation (scalar-LAST quaternions,
converted at the call) and transforms3d (scalar-first). Rotation comparisons use
the rotation angle between the two results (so the double cover q ~ -q is handled)
with the tolerance ROT_TOL = 1e-12 rad. Frame conversions that are exact
permutations are compared with ==.
"""
import math

import numpy as np
import pytest
import transforms3d as t3d
from hypothesis import assume, given, strategies as st
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from quad_core import frames as F

ROT_TOL = 1e-12   # rad, rotation agreement with the oracles and in round trips
PI = math.pi

finite = st.floats(-1.0, 1.0, allow_nan=False)


@st.composite
def unit_quats(draw):
    q = np.array([draw(finite) for _ in range(4)])
    n = np.linalg.norm(q)
    assume(n > 0.1)
    return q / n


@st.composite
def rpys(draw, pitch=st.floats(-PI / 2, PI / 2)):
    return np.array([draw(st.floats(-PI, PI)), draw(pitch), draw(st.floats(-PI, PI))])


vectors = st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3).map(np.array)


@st.composite
def axes(draw):
    a = np.array([draw(finite) for _ in range(3)])
    assume(np.linalg.norm(a) > 0.1)
    return a / np.linalg.norm(a)


# angles in [0, pi] incl. the awkward ends: 0, tiny, pi, just below pi
angles = st.one_of(st.floats(0.0, PI), st.sampled_from([0.0, 1e-300, 1e-12, 1e-8, PI, PI - 1e-9]),
                   st.floats(0.0, 1e-6))


def rot_angle_q(q1, q2):
    return F.quat_angle_between(q1, q2)


def rot_angle_R(R1, R2):
    return F.dcm_angle_between(R1, R2)


def scipy_q(q):
    """Internal [w, x, y, z] -> scipy Rotation (scipy is scalar-last)."""
    return Rotation.from_quat([q[1], q[2], q[3], q[0]])


def from_scipy(r):
    x, y, z, w = r.as_quat()
    return np.array([w, x, y, z])


def wrapdiff(a, b):
    return np.abs((np.asarray(a) - np.asarray(b) + PI) % (2 * PI) - PI)


def assert_rotation_matrix(R, tol=1e-14):
    assert R.shape == (3, 3)
    assert np.max(np.abs(R @ R.T - np.eye(3))) < tol
    assert abs(np.linalg.det(R) - 1.0) < tol


# ---------------------------------------------------------------------------
# oracles: scipy (scalar-last) and transforms3d (scalar-first)
# ---------------------------------------------------------------------------


@given(unit_quats(), unit_quats(), vectors)
def test_quaternion_algebra_matches_scipy(q1, q2, v):
    r1, r2 = scipy_q(q1), scipy_q(q2)
    assert np.max(np.abs(F.quat_to_dcm(q1) - r1.as_matrix())) < 1e-14
    assert rot_angle_q(F.quat_multiply(q1, q2), from_scipy(r1 * r2)) < ROT_TOL
    assert np.allclose(F.quat_rotate(q1, v), r1.apply(v), rtol=0,
                       atol=1e-12 * (1 + np.abs(v).max()))
    assert rot_angle_q(F.dcm_to_quat(r1.as_matrix()), q1) < ROT_TOL
    assert F.dcm_to_quat(r1.as_matrix())[0] >= 0.0
    # relative angle: scipy's magnitude() of r1^-1 r2
    assert abs(F.quat_angle_between(q1, q2) - (r1.inv() * r2).magnitude()) < 1e-12


@given(unit_quats(), unit_quats())
def test_quaternion_algebra_matches_transforms3d(q1, q2):
    assert np.max(np.abs(F.quat_multiply(q1, q2) - t3d.quaternions.qmult(q1, q2))) < 1e-15
    assert np.max(np.abs(F.quat_to_dcm(q1) - t3d.quaternions.quat2mat(q1))) < 1e-14
    assert rot_angle_q(F.dcm_to_quat(t3d.quaternions.quat2mat(q1)), q1) < ROT_TOL
    assert np.array_equal(F.quat_conjugate(q1), t3d.quaternions.qconjugate(q1))


@given(rpys())
def test_euler_matches_scipy_and_transforms3d(rpy):
    roll, pitch, yaw = rpy
    r = Rotation.from_euler('ZYX', [yaw, pitch, roll])           # intrinsic z-y'-x''
    assert np.max(np.abs(F.euler_zyx_to_dcm(rpy) - r.as_matrix())) < 1e-14
    assert rot_angle_q(F.euler_zyx_to_quat(rpy), from_scipy(r)) < ROT_TOL
    # transforms3d 'sxyz' (static x, then y, then z) is the same R = Rz Ry Rx
    q_t3d = t3d.euler.euler2quat(roll, pitch, yaw, 'sxyz')
    assert rot_angle_q(F.euler_zyx_to_quat(rpy), q_t3d) < ROT_TOL
    R_t3d = t3d.euler.euler2mat(yaw, pitch, roll, 'rzyx')
    assert np.max(np.abs(F.euler_zyx_to_dcm(rpy) - R_t3d)) < 1e-14


@given(unit_quats())
def test_euler_extraction_matches_scipy_away_from_gimbal_lock(q):
    rpy = F.quat_to_euler_zyx(q)
    assume(abs(math.cos(rpy[1])) > 1e-3)
    yaw, pitch, roll = scipy_q(q).as_euler('ZYX')
    # angle accuracy degrades like eps / cos(pitch) for roll and yaw
    assert np.all(wrapdiff(rpy, [roll, pitch, yaw]) < 1e-12)
    ai, aj, ak = t3d.euler.quat2euler(q, 'sxyz')
    assert np.all(wrapdiff(rpy, [ai, aj, ak]) < 1e-12)


@given(axes(), angles)
def test_axis_angle_and_rotvec_match_oracles(axis, angle):
    rv = axis * angle
    r = Rotation.from_rotvec(rv)
    assert rot_angle_q(F.axis_angle_to_quat(axis, angle), from_scipy(r)) < ROT_TOL
    assert np.max(np.abs(F.axis_angle_to_dcm(axis, angle) - r.as_matrix())) < 1e-14
    assert rot_angle_q(F.rotvec_to_quat(rv), from_scipy(r)) < ROT_TOL
    q_t3d = t3d.quaternions.axangle2quat(axis, angle)
    assert rot_angle_q(F.axis_angle_to_quat(axis, angle), q_t3d) < ROT_TOL
    q = F.axis_angle_to_quat(axis, angle)
    if angle < PI - 1e-6:   # at pi, axis and -axis are the same rotation
        assert np.allclose(F.quat_to_rotvec(q), r.as_rotvec(), rtol=0, atol=1e-14)
        if angle > 1e-3:    # transforms3d uses acos(w): ~1e-10 rad error for tiny angles
            ax, an = t3d.quaternions.quat2axangle(q)
            a2, n2 = F.quat_to_axis_angle(q)
            assert abs(n2 - an) < 1e-12 and np.allclose(a2, ax, atol=1e-12 / angle)


@given(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3).map(np.array))
def test_quat_exp_log_match_transforms3d(u):
    e = F.quat_exp(u)
    assert np.max(np.abs(e - t3d.quaternions.qexp(np.r_[0.0, u]))) < 1e-14
    ln = F.quat_log(e)
    # log is the inverse of exp while |u| < pi (principal branch)
    if np.linalg.norm(u) < PI - 1e-6:
        assert np.allclose(ln, u, atol=1e-13)
    # transforms3d.qlog returns [1, 0, 0, 0] (not 0) for a real quaternion and uses
    # arccos (inaccurate for tiny angles): compare only where it is reliable.
    if np.linalg.norm(u) > 1e-3:
        assert np.allclose(np.r_[0.0, ln], t3d.quaternions.qlog(e), atol=1e-12)


# ---------------------------------------------------------------------------
# round trips, orthonormality, double cover
# ---------------------------------------------------------------------------


@given(unit_quats())
def test_quat_dcm_round_trip_and_orthonormal(q):
    R = F.quat_to_dcm(q)
    assert_rotation_matrix(R)
    q2 = F.dcm_to_quat(R)
    assert q2[0] >= 0.0
    # double cover: q2 is q or -q
    assert min(np.abs(q2 - q).max(), np.abs(q2 + q).max()) < 1e-14
    assert rot_angle_q(q, -q) < 1e-15


@given(unit_quats())
def test_quat_euler_axis_angle_chain(q):
    R = F.quat_to_dcm(q)
    rpy = F.quat_to_euler_zyx(q)
    assert -PI / 2 <= rpy[1] <= PI / 2 and abs(rpy[0]) <= PI and abs(rpy[2]) <= PI
    assert rot_angle_R(F.euler_zyx_to_dcm(F.dcm_to_euler_zyx(R)), R) < ROT_TOL
    assert rot_angle_q(F.euler_zyx_to_quat(rpy), q) < ROT_TOL
    assert rot_angle_R(F.euler_zyx_to_dcm(rpy), R) < ROT_TOL
    axis, ang = F.quat_to_axis_angle(q)
    assert 0.0 <= ang <= PI
    assert rot_angle_q(F.axis_angle_to_quat(axis, ang), q) < ROT_TOL
    assert rot_angle_R(F.axis_angle_to_dcm(axis, ang), R) < ROT_TOL
    axis2, ang2 = F.dcm_to_axis_angle(R)
    assert rot_angle_R(F.axis_angle_to_dcm(axis2, ang2), R) < ROT_TOL
    rv = F.quat_to_rotvec(q)
    assert rot_angle_q(F.rotvec_to_quat(rv), q) < ROT_TOL
    assert rot_angle_R(F.rotvec_to_dcm(F.dcm_to_rotvec(R)), R) < ROT_TOL
    assert np.allclose(F.quat_exp(F.quat_log(q)), q, atol=1e-15)
    assert np.allclose(2.0 * F.quat_log(F.quat_canonical(q)), rv, atol=1e-15)
    assert np.array_equal(F.quat_to_rotvec(-q), rv)          # double cover: same vector


@given(rpys(), st.sampled_from(['free', 'lock+', 'lock-', 'near']))
def test_euler_round_trip_including_gimbal_lock(rpy, where):
    if where == 'lock+':
        rpy[1] = PI / 2
    elif where == 'lock-':
        rpy[1] = -PI / 2
    elif where == 'near':
        rpy[1] = math.copysign(PI / 2 - 1e-9, rpy[1] or 1.0)
    R = F.euler_zyx_to_dcm(rpy)
    assert_rotation_matrix(R)
    back = F.dcm_to_euler_zyx(R)
    assert rot_angle_R(F.euler_zyx_to_dcm(back), R) < ROT_TOL
    assert abs(back[1] - rpy[1]) < 1e-14
    if where.startswith('lock'):
        # documented convention: roll = 0 and yaw carries yaw -/+ roll
        assert back[0] == 0.0
        expect = rpy[2] - rpy[0] if rpy[1] > 0 else rpy[2] + rpy[0]
        assert wrapdiff(back[2], expect) < 1e-12
    elif abs(math.cos(rpy[1])) > 1e-3:
        assert np.all(wrapdiff(back, rpy) < 1e-12)


def test_gimbal_lock_from_quaternion_is_defined():
    for s in (1.0, -1.0):
        q = F.quat_multiply(F.yaw_to_quat(0.7), F.axis_angle_to_quat([0, 1, 0], s * PI / 2))
        q = F.quat_multiply(q, F.axis_angle_to_quat([1, 0, 0], 0.3))
        rpy = F.quat_to_euler_zyx(q)
        assert rpy[0] == 0.0 and abs(rpy[1] - s * PI / 2) < 1e-15
        assert rot_angle_q(F.euler_zyx_to_quat(rpy), q) < ROT_TOL
        assert np.all(np.isfinite(rpy))


@given(axes(), angles, vectors)
def test_rodrigues_rotates_and_is_orthonormal(axis, angle, v):
    R = F.axis_angle_to_dcm(axis, angle)
    assert_rotation_matrix(R)
    assert np.allclose(R @ axis, axis, atol=1e-14)               # axis is fixed
    assert np.allclose(R, F.quat_to_dcm(F.axis_angle_to_quat(axis, angle)), atol=1e-14)
    axis2, ang2 = F.dcm_to_axis_angle(R)
    assert abs(ang2 - angle) < 1e-12
    assert rot_angle_R(F.axis_angle_to_dcm(axis2, ang2), R) < ROT_TOL
    assert np.allclose(R @ v, Rotation.from_rotvec(axis * angle).apply(v),
                       atol=1e-12 * (1 + np.abs(v).max()))


def test_small_angles_keep_relative_precision():
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    for ang in (1e-15, 1e-10, 1e-6, 1e-3):
        rv = axis * ang
        q = F.rotvec_to_quat(rv)
        assert np.allclose(F.quat_to_rotvec(q), rv, rtol=1e-14, atol=0)
        assert abs(F.quat_to_axis_angle(q)[1] - ang) <= 1e-14 * ang
        assert abs(F.quat_angle_between([1, 0, 0, 0], q) - ang) <= 1e-14 * ang
        assert np.allclose(F.dcm_to_rotvec(F.rotvec_to_dcm(rv)), rv, rtol=1e-9, atol=0)
    assert np.array_equal(F.rotvec_to_quat([0.0, 0.0, 0.0]), [1.0, 0.0, 0.0, 0.0])
    assert np.array_equal(F.quat_to_rotvec([1.0, 0.0, 0.0, 0.0]), [0.0, 0.0, 0.0])


def test_half_turns_are_exact_enough():
    for axis in ([1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -2, 3]):
        axis = np.array(axis, float) / np.linalg.norm(axis)
        R = F.axis_angle_to_dcm(axis, PI)
        a2, ang = F.dcm_to_axis_angle(R)
        assert abs(ang - PI) < 1e-15 * 4
        assert min(np.abs(a2 - axis).max(), np.abs(a2 + axis).max()) < 1e-15 * 4
        assert rot_angle_R(F.rotvec_to_dcm(F.dcm_to_rotvec(R)), R) < ROT_TOL


@given(vectors, vectors)
def test_skew_vee(a, b):
    S = F.skew(a)
    assert np.allclose(S @ b, np.cross(a, b), rtol=0, atol=1e-9)
    assert np.array_equal(S, -S.T)
    assert np.array_equal(F.vee(S), a)
    assert np.array_equal(F.check_skew_symmetric(S), S)


def test_quat_canonical_unique():
    for q in ([-0.5, 0.5, 0.5, 0.5], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -0.6, 0.8]):
        c = F.quat_canonical(q)
        assert np.array_equal(c, F.quat_canonical(-np.array(q)))
        assert rot_angle_q(c, q) == 0.0
        assert next(x for x in c if x != 0) > 0


# ---------------------------------------------------------------------------
# kinematics: quaternion / DCM derivatives, Euler-rate matrix
# ---------------------------------------------------------------------------


@given(unit_quats(), st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3).map(np.array))
def test_quat_and_dcm_derivative_match_finite_differences(q, w):
    h = 1e-6
    qp, qm = F.quat_integrate(q, w, h), F.quat_integrate(q, w, -h)
    fd = (qp - qm) / (2 * h)
    assert np.allclose(F.quat_derivative(q, w), fd, atol=1e-8)
    fdR = (F.quat_to_dcm(qp) - F.quat_to_dcm(qm)) / (2 * h)
    assert np.allclose(F.dcm_derivative(F.quat_to_dcm(q), w), fdR, atol=1e-8)
    # norm-preserving: q . q_dot = 0
    assert abs(q @ F.quat_derivative(q, w)) < 1e-14


@given(rpys(pitch=st.floats(-1.5, 1.5)))
def test_euler_rate_matrix_inverse_pair(rpy):
    T = F.euler_rate_matrix(rpy)
    Ti = F.euler_rate_matrix_inv(rpy)
    assert np.allclose(T @ Ti, np.eye(3), atol=1e-12)
    assert np.allclose(Ti @ T, np.eye(3), atol=1e-12)


@given(unit_quats(), st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3).map(np.array))
def test_euler_rate_matrix_matches_finite_differences_along_quaternion_motion(q0, w):
    """Rotate at constant body rate w (exact quaternion integration), take Euler
    angles along the motion and compare their central differences with T(Theta) w."""
    rpy = F.quat_to_euler_zyx(q0)
    assume(abs(math.cos(rpy[1])) > 0.05)
    # no +-pi wrap inside the difference stencil
    assume(abs(abs(rpy[0]) - PI) > 1e-3 and abs(abs(rpy[2]) - PI) > 1e-3)
    h = 1e-5
    ep = F.quat_to_euler_zyx(F.quat_integrate(q0, w, h))
    em = F.quat_to_euler_zyx(F.quat_integrate(q0, w, -h))
    fd = (ep - em) / (2 * h)
    T = F.euler_rate_matrix(rpy)
    scale = 1.0 + np.abs(w).max() / abs(math.cos(rpy[1])) ** 3
    assert np.allclose(T @ w, fd, rtol=0, atol=2e-6 * scale)
    assert np.allclose(F.euler_rates_from_body_rates(rpy, w), T @ w)
    assert np.allclose(F.body_rates_from_euler_rates(rpy, T @ w), w, atol=1e-12 * scale)


def test_euler_ode_agrees_with_quaternion_ode():
    """Integrate Theta_dot = T(Theta) w(t) and q_dot = 1/2 q (x) w(t) side by side
    for a time-varying body rate that stays clear of gimbal lock: same attitude."""
    def w(t):
        return np.array([0.8 * math.sin(1.3 * t), 0.5 * math.cos(0.7 * t),
                         0.9 + 0.3 * math.sin(2.1 * t)])

    rpy0 = np.array([0.2, -0.3, 1.0])
    q0 = F.euler_zyx_to_quat(rpy0)
    tol = dict(rtol=1e-11, atol=1e-12)
    sol_e = solve_ivp(lambda t, y: F.euler_rate_matrix(y) @ w(t), (0, 4), rpy0, **tol)
    sol_q = solve_ivp(lambda t, y: F.quat_derivative(y, w(t)), (0, 4), q0, **tol)
    assert sol_e.success and sol_q.success
    pitch = sol_e.y[1]
    assert np.max(np.abs(pitch)) < 1.2            # really clear of the singularity
    qe = F.euler_zyx_to_quat(sol_e.y[:, -1])
    qq = F.quat_normalize(sol_q.y[:, -1])
    assert rot_angle_q(qe, qq) < 1e-8


@pytest.mark.parametrize('pitch', [PI / 2, -PI / 2, PI / 2 - 1e-7, 3 * PI / 2])
def test_euler_rate_matrix_raises_at_gimbal_lock(pitch):
    with pytest.raises(F.GimbalLockError, match='singular'):
        F.euler_rate_matrix([0.3, pitch, 1.0])
    with pytest.raises(ValueError):                  # it is a ValueError
        F.euler_rates_from_body_rates([0.3, pitch, 1.0], [0.0, 0.1, 0.0])
    # the inverse map is defined there (rank 2), finite
    assert np.all(np.isfinite(F.euler_rate_matrix_inv([0.3, pitch, 1.0])))


def test_euler_rate_matrix_tolerance_is_a_parameter():
    rpy = [0.0, PI / 2 - 1e-4, 0.0]                   # |cos| = 1e-4
    with pytest.raises(F.GimbalLockError):
        F.euler_rate_matrix(rpy, tol=1e-3)
    T = F.euler_rate_matrix(rpy)                       # default 1e-6
    assert np.all(np.isfinite(T)) and abs(T[2, 2] - 1e4) < 1e-3


# ---------------------------------------------------------------------------
# NED <-> ENU, FRD <-> FLU
# ---------------------------------------------------------------------------


def test_constant_rotations_are_proper_and_match_quaternions():
    for R, q in ((F.R_ENU_NED, F.Q_ENU_NED), (F.R_FLU_FRD, F.Q_FLU_FRD)):
        assert_rotation_matrix(R, tol=0.0 + 1e-15)
        assert np.array_equal(R @ R, np.eye(3))        # involutions
        assert np.max(np.abs(F.quat_to_dcm(q) - R)) < 1e-15


@given(vectors)
def test_vector_conversions_exact_round_trip(v):
    assert np.array_equal(F.enu_to_ned(F.ned_to_enu(v)), v)
    assert np.array_equal(F.flu_to_frd(F.frd_to_flu(v)), v)
    assert np.array_equal(F.ned_to_enu(v), F.R_ENU_NED @ v)
    assert np.array_equal(F.frd_to_flu(v), F.R_FLU_FRD @ v)


@given(unit_quats(), vectors)
def test_orientation_conversion_is_the_frame_product(q, v):
    qe = F.quat_ned_frd_to_enu_flu(q)
    # independent path: explicit product with the constants
    ref = F.quat_multiply(F.quat_multiply(F.Q_ENU_NED, q), F.quat_conjugate(F.Q_FLU_FRD))
    assert np.max(np.abs(qe - ref)) < 1e-15
    assert abs(np.linalg.norm(qe) - 1.0) < 1e-15
    # R_enu_flu = R_enu_ned R_ned_frd R_frd_flu
    assert np.max(np.abs(F.quat_to_dcm(qe) - F.R_ENU_NED @ F.quat_to_dcm(q) @ F.R_FLU_FRD)) < 1e-14
    # a body vector expressed in the world is the same physical vector in both conventions
    assert np.allclose(F.quat_rotate(qe, F.frd_to_flu(v)), F.ned_to_enu(F.quat_rotate(q, v)),
                       atol=1e-12 * 1e3)
    back = F.quat_enu_flu_to_ned_frd(qe)
    assert np.max(np.abs(back - q)) < 1e-15               # same sign, not only same rotation


@given(vectors, unit_quats(), vectors, vectors)
def test_odometry_state_round_trip(p, q, v, w):
    e = F.ned_frd_to_enu_flu(p, q, v, w)
    assert isinstance(e, F.OdomEnuFlu)
    n = F.enu_flu_to_ned_frd(*e)
    assert np.array_equal(n.p_ned_m, p) and np.array_equal(n.v_frd_mps, v)
    assert np.array_equal(n.omega_frd_radps, w)
    assert np.max(np.abs(n.q_ned_frd - q)) < 1e-15
    # world velocity agrees: R_enu_flu v_flu == ned_to_enu(R_ned_frd v_frd)
    assert np.allclose(F.quat_rotate(e.q_enu_flu, e.v_flu_mps), F.ned_to_enu(F.quat_rotate(q, v)),
                       atol=1e-12 * (1 + np.abs(v).max()))


D = math.radians
# (p_ned, [roll, pitch, yaw]_ned_frd [deg], v_frd, omega_frd)
#   -> (p_enu, [roll, pitch, yaw]_enu_flu [deg], v_flu, omega_flu)
# Derived by hand: ENU yaw = 90 deg - NED yaw; nose-up is +pitch in FRD but -pitch in FLU
# (+y_FLU points left); right-wing-down is +roll in both; FLU flips y and z of body vectors.
KNOWN = [
    ((1, 2, -3), (0, 0, 90), (1, 0, 0), (0, 0, 0), (2, 1, 3), (0, 0, 0), (1, 0, 0), (0, 0, 0)),
    ((0, 0, -10), (0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 10), (0, 0, 90), (0, 0, 0), (0, 0, 0)),
    ((0, 0, -10), (0, 30, 0), (2, 0, 0), (0, 0, 0),
     (0, 0, 10), (0, -30, 90), (2, 0, 0), (0, 0, 0)),
    ((5, -5, 0), (20, 0, 0), (0, 1, 0), (0, 0, 0), (-5, 5, 0), (20, 0, 90), (0, -1, 0), (0, 0, 0)),
    ((0, 0, 0), (0, 0, 45), (1, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 45), (1, 0, 0), (0, 0, 0)),
    ((0, 0, 0), (0, 0, -90), (0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 180), (0, 0, 0), (0, 0, 0)),
    ((0, 0, 0), (0, 0, 180), (0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, -90), (0, 0, 0), (0, 0, 0)),
    ((0, 0, -1), (0, 10, 90), (1, 2, 3), (0.1, 0.2, 0.3),
     (0, 0, 1), (0, -10, 0), (1, -2, -3), (0.1, -0.2, -0.3)),
    ((0, 0, -1), (15, 0, 90), (0, 0, -1), (0, 0, 1), (0, 0, 1), (15, 0, 0), (0, 0, 1), (0, 0, -1)),
    ((0, 0, 0), (180, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), (180, 0, 90), (0, 0, 0), (0, 0, 0)),
]


@pytest.mark.parametrize('row', KNOWN)
def test_known_answers(row):
    p, rpy, v, w, p_e, rpy_e, v_e, w_e = row
    q = F.euler_zyx_to_quat([D(a) for a in rpy])
    out = F.ned_frd_to_enu_flu(p, q, v, w)
    assert np.array_equal(out.p_enu_m, p_e)
    assert np.array_equal(out.v_flu_mps, v_e)
    assert np.array_equal(out.omega_flu_radps, w_e)
    assert rot_angle_q(out.q_enu_flu, F.euler_zyx_to_quat([D(a) for a in rpy_e])) < 1e-15 * 10
    if abs(rpy_e[0]) != 180:    # upside down: ZYX yaw is still defined, but compare rotations only
        assert abs(F.wrap_angle(F.quat_to_yaw(out.q_enu_flu) - D(rpy_e[2]))) < 1e-12
    assert abs(F.wrap_angle(F.yaw_ned_to_enu(D(rpy[2])) - D(rpy_e[2]))) < 1e-15 * 10
    back = F.enu_flu_to_ned_frd(*out)
    assert np.array_equal(back.p_ned_m, p) and np.array_equal(back.v_frd_mps, v)


def test_facing_east_moving_east():
    """The brief's example in words: facing East, 1 m/s forward = 1 m/s East."""
    q = F.yaw_to_quat(PI / 2)
    out = F.ned_frd_to_enu_flu([1, 2, -3], q, [1, 0, 0], [0, 0, 0])
    assert np.allclose(F.quat_rotate(q, [1, 0, 0]), [0, 1, 0], atol=1e-15)           # NED: East
    # ENU: East
    assert np.allclose(F.quat_rotate(out.q_enu_flu, out.v_flu_mps), [1, 0, 0], atol=1e-15)
    assert abs(F.quat_to_yaw(out.q_enu_flu)) < 1e-15


# ---------------------------------------------------------------------------
# covariances
# ---------------------------------------------------------------------------


@st.composite
def covariances(draw):
    A = np.array(draw(st.lists(st.floats(-10, 10), min_size=36, max_size=36))).reshape(6, 6)
    return A @ A.T


@given(covariances(), covariances())
def test_covariance_conversion_exact_and_linear_map(P, Tw):
    Pe, Te = F.covariance_ned_frd_to_enu_flu(P, Tw)
    # independent path: J C J^T with the block rotation matrices
    Jp = np.kron(np.eye(2), F.R_ENU_NED)
    Jt = np.kron(np.eye(2), F.R_FLU_FRD)
    assert np.array_equal(Pe, Jp @ P @ Jp.T)
    assert np.array_equal(Te, Jt @ Tw @ Jt.T)
    Pn, Tn = F.covariance_enu_flu_to_ned_frd(Pe, Te)
    assert np.array_equal(Pn, P) and np.array_equal(Tn, Tw)
    F.check_covariance(Pe)
    F.check_covariance(Te)
    # flat ROS layout in, flat out
    flat = F.pose_covariance_ned_to_enu(P.reshape(36))
    assert flat.shape == (36,) and np.array_equal(flat, Pe.reshape(36))


@given(unit_quats(), st.lists(st.floats(-1e-4, 1e-4), min_size=3, max_size=3).map(np.array))
def test_pose_covariance_rotation_block_is_the_parent_frame_error_map(q, d_ned):
    """A small rotation error about the parent (NED) axes, q' = exp(d) (x) q, shows up
    in ENU as d_enu = R_enu_ned d_ned: the linear map the covariance transform uses."""
    qp = F.quat_multiply(F.rotvec_to_quat(d_ned), q)
    qe, qpe = F.quat_ned_frd_to_enu_flu(q), F.quat_ned_frd_to_enu_flu(qp)
    d_enu = F.quat_to_rotvec(F.quat_multiply(qpe, F.quat_conjugate(qe)))
    assert np.allclose(d_enu, F.R_ENU_NED @ d_ned, atol=1e-15 * 10)
    C = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    Ce = F.pose_covariance_ned_to_enu(C)
    assert np.array_equal(np.diag(Ce), [2.0, 1.0, 3.0, 5.0, 4.0, 6.0])


def test_unknown_covariance_marker_kept():
    C = np.zeros(36)
    C[0] = -1.0
    assert np.array_equal(F.pose_covariance_ned_to_enu(C), C)
    assert np.array_equal(F.twist_covariance_frd_to_flu(C.reshape(6, 6)), C.reshape(6, 6))


# ---------------------------------------------------------------------------
# validation: bad input raises ValueError naming the expected shape
# ---------------------------------------------------------------------------

NAN3 = [0.0, float('nan'), 0.0]
BAD = [
    (F.quat_to_euler_zyx, ([1, 0, 0],), r'\(4,\)'),
    (F.quat_to_euler_zyx, ([0, 0, 0, 0],), r'\(4,\)'),
    (F.quat_to_euler_zyx, ([1, 1, 0, 0],), r'\(4,\)'),
    (F.quat_to_euler_zyx, ([1, float('nan'), 0, 0],), r'\(4,\)'),
    (F.quat_to_euler_zyx, (np.eye(4),), r'\(4,\)'),
    (F.euler_zyx_to_quat, ([0, 0],), r'\(3,\)'),
    (F.euler_zyx_to_dcm, (NAN3,), r'\(3,\)'),
    (F.dcm_to_euler_zyx, (np.eye(4),), r'\(3, 3\)'),
    (F.dcm_to_euler_zyx, (2 * np.eye(3),), r'\(3, 3\)'),
    (F.dcm_to_euler_zyx, (np.diag([1.0, 1.0, -1.0]),), r'\(3, 3\)'),
    (F.dcm_to_axis_angle, (np.full((3, 3), np.nan),), r'\(3, 3\)'),
    (F.axis_angle_to_quat, ([0, 0, 0], 1.0), r'\(3,\)'),
    (F.axis_angle_to_dcm, ([1, 0], 1.0), r'\(3,\)'),
    (F.axis_angle_to_dcm, ([1, 0, 0], float('nan')), r'shape \(\)'),
    (F.axis_angle_to_quat, ([1, 0, 0], [1.0, 2.0]), r'shape \(\)'),
    (F.rotvec_to_quat, ([1, 0, 0, 0],), r'\(3,\)'),
    (F.quat_to_rotvec, ([2, 0, 0, 0],), r'\(4,\)'),
    (F.quat_log, ([0.5, 0, 0, 0],), r'\(4,\)'),
    (F.quat_exp, (NAN3,), r'\(3,\)'),
    (F.euler_rate_matrix, ([0, 0],), r'\(3,\)'),
    (F.euler_rates_from_body_rates, ([0, 0, 0], [1, 2]), r'\(3,\)'),
    (F.ned_to_enu, ([1, 2],), r'\(3,\)'),
    (F.frd_to_flu, (NAN3,), r'\(3,\)'),
    (F.quat_ned_frd_to_enu_flu, ([1, 0, 0],), r'\(4,\)'),
    (F.quat_enu_flu_to_ned_frd, ([0, 0, 0, 0],), r'\(4,\)'),
    (F.ned_frd_to_enu_flu, ([1, 2, 3], [1, 0, 0, 0], [1, 2], [0, 0, 0]), r'\(3,\)'),
    (F.ned_frd_to_enu_flu, ([1, 2, 3], [1, 0, 0, 0, 0], [1, 2, 3], [0, 0, 0]), r'\(4,\)'),
    (F.enu_flu_to_ned_frd, ([1, 2, 3], [1, 0, 0, 0], [1, 2, 3], NAN3), r'\(3,\)'),
    (F.pose_covariance_ned_to_enu, (np.eye(5),), r'\(6, 6\)'),
    (F.twist_covariance_frd_to_flu, (np.full((6, 6), np.nan),), r'\(6, 6\)'),
    (F.covariance_ned_frd_to_enu_flu, (np.eye(6), np.zeros(35)), r'\(6, 6\)'),
    (F.check_covariance, (np.diag([1.0, -1, 1, 1, 1, 1]),), r'\(6, 6\)'),
    (F.check_covariance, (np.triu(np.ones((6, 6))),), r'\(6, 6\)'),
    (F.quat_normalize, ([0, 0, 0, 0],), r'\(4,\)'),
    (F.yaw_to_quat, ('north',), r'shape \(\)'),
    (F.check_skew_symmetric, (np.eye(3),), r'\(3, 3\)'),
    (F.check_vector, ('abc',), r'\(3,\)'),
    (F.quats_to_dcms, (np.zeros((5, 3)),), r'\(\.\.\., 4\)'),
    (F.quats_normalize, (1.0,), r'\(\.\.\., 4\)'),
    (F.quat_angles_between, (np.zeros((5, 4)), np.zeros((5, 3))), r'\(\.\.\., 4\)'),
    (F.quats_to_yaw, (np.zeros((2, 5)),), r'\(\.\.\., 4\)'),
]


@pytest.mark.parametrize('fn,args,shape', BAD,
                         ids=[f'{b[0].__name__}-{i}' for i, b in enumerate(BAD)])
def test_bad_input_raises_value_error_with_shape(fn, args, shape):
    with pytest.raises(ValueError, match=shape):
        fn(*args)


def test_hot_functions_accept_lists_and_arrays():
    q = [0.5, 0.5, -0.5, 0.5]
    for fn, args in ((F.quat_multiply, (q, q)), (F.quat_to_dcm, (q,)),
                     (F.quat_derivative, (q, [1, 2, 3])), (F.skew, ([1, 2, 3],))):
        a = fn(*args)
        b = fn(*[np.array(x, float) for x in args])
        assert np.array_equal(a, b) and a.dtype == float


# ---------------------------------------------------------------------------
# batch forms (rows of quaternions) against the scalar functions and scipy
# ---------------------------------------------------------------------------


def _quat_rows(n, seed):
    """n unit quaternions: random, plus gimbal lock (pitch +-90 deg), pure yaw,
    identity and half turns."""
    rng = np.random.default_rng(seed)
    Q = rng.normal(size=(n, 4))
    Q /= np.linalg.norm(Q, axis=1, keepdims=True)
    special = [F.euler_zyx_to_quat((0.3, PI / 2, 1.0)), F.euler_zyx_to_quat((-0.2, -PI / 2, -2.0)),
               F.yaw_to_quat(3.1), F.yaw_to_quat(-PI), [1.0, 0, 0, 0], [0, 1.0, 0, 0],
               [0, 0, 0, -1.0], F.euler_zyx_to_quat((0.0, PI / 2 - 1e-14, 0.5))]
    Q[:len(special)] = special
    return Q


def test_batch_dcms_equal_the_scalar_function_and_scipy():
    Q = _quat_rows(400, 1)
    R = F.quats_to_dcms(Q)
    assert R.shape == (400, 3, 3)
    for q, Ri in zip(Q, R):
        assert np.array_equal(Ri, F.quat_to_dcm(q))      # same formula, same bits
    np.testing.assert_allclose(R, Rotation.from_quat(Q[:, [1, 2, 3, 0]]).as_matrix(), atol=1e-15)
    # any leading shape, and the row form used by the hot paths
    assert np.array_equal(F.quats_to_dcms(Q.reshape(20, 20, 4)), R.reshape(20, 20, 3, 3))
    assert np.array_equal(F.quats_to_dcms(Q[7]), F.quat_to_dcm(Q[7]))
    for q in Q[:50]:
        assert np.array_equal(np.array(F.quat_to_dcm_rows(*q.tolist())), F.quat_to_dcm(q))


def test_batch_forms_at_gimbal_lock_equal_the_scalar_functions():
    """Rows at pitch +-90 deg and a pure yaw among random ones (the analysis's hot path)."""
    rng = np.random.default_rng(7)
    Q, Q2 = _quat_rows(300, 7), _quat_rows(300, 8)
    Q[0] = F.euler_zyx_to_quat((0.3, np.pi / 2, 1.0))
    Q[1] = F.euler_zyx_to_quat((-0.2, -np.pi / 2, -2.0))
    Q[2] = F.yaw_to_quat(3.1)
    R, yaw, ang = F.quats_to_dcms(Q), F.quats_to_yaw(Q), F.quat_angles_between(Q, Q2)
    for i in range(len(Q)):
        np.testing.assert_allclose(R[i], F.quat_to_dcm(Q[i]), atol=1e-15)
        assert yaw[i] == pytest.approx(F.quat_to_yaw(Q[i]), abs=1e-12)
        assert ang[i] == pytest.approx(F.quat_angle_between(Q[i], Q2[i]), abs=1e-12)
    a = rng.uniform(-20, 20, 100)
    np.testing.assert_allclose(F.wrap_angles(a), [F.wrap_angle(x) for x in a], atol=1e-15)


def test_elementary_rotations_against_scipy():
    """rot_x, rot_y, rot_z (the seed's elementary rotations) map rotated-frame vectors into
    the original frame: scipy's active rotation about the same axis."""
    for ang in np.linspace(-3.0, 3.0, 13):
        for f, axis in ((F.rot_x, 'x'), (F.rot_y, 'y'), (F.rot_z, 'z')):
            np.testing.assert_allclose(f(ang), Rotation.from_euler(axis, ang).as_matrix(),
                                       atol=1e-15)


def test_batch_angles_yaw_wrap_equal_the_scalar_functions():
    Q1, Q2 = _quat_rows(300, 2), _quat_rows(300, 3)[::-1]
    ang = F.quat_angles_between(Q1, Q2)
    yaw = F.quats_to_yaw(Q1)
    for i in range(len(Q1)):
        assert ang[i] == pytest.approx(F.quat_angle_between(Q1[i], Q2[i]), abs=1e-12)
        assert yaw[i] == pytest.approx(F.quat_to_yaw(Q1[i]), abs=1e-12)
    # independent: scipy's relative rotation magnitude, and its ZYX yaw away from the lock
    rel = Rotation.from_quat(Q1[:, [1, 2, 3, 0]]).inv() * Rotation.from_quat(Q2[:, [1, 2, 3, 0]])
    np.testing.assert_allclose(ang, rel.magnitude(), atol=1e-9)
    assert np.all((0.0 <= ang) & (ang <= PI))
    free = np.abs(F.quats_to_dcms(Q1)[:, 2, 0]) < 0.999
    sy = Rotation.from_quat(Q1[free][:, [1, 2, 3, 0]]).as_euler('ZYX')[:, 0]
    assert np.max(wrapdiff(yaw[free], sy)) < 1e-9
    # the double cover and tiny angles
    assert np.all(F.quat_angles_between(Q1, -Q1) < 1e-7)
    tiny = np.array([F.axis_angle_to_quat([0, 0, 1], 1e-10)])
    assert F.quat_angles_between(Q1[2:3], F.quat_multiply(Q1[2], tiny[0])[None])[0] == \
        pytest.approx(1e-10, rel=1e-6)
    a = np.random.default_rng(4).uniform(-20.0, 20.0, 200)
    a[:4] = [PI, -PI, 0.0, 3 * PI]
    assert np.array_equal(F.wrap_angles(a), [F.wrap_angle(x) for x in a])
    y = np.random.default_rng(5).uniform(-4.0, 4.0, 50)
    assert np.array_equal(F.yaws_to_quats(y), [F.yaw_to_quat(x) for x in y])
    assert np.array_equal(F.quats_normalize(3.0 * Q1), Q1 * 3.0 / np.linalg.norm(3.0 * Q1, axis=1,
                                                                                  keepdims=True))
    assert np.allclose(np.linalg.norm(F.quats_normalize(3.0 * Q1), axis=1), 1.0, atol=1e-15)


@given(vectors, unit_quats(), vectors, vectors)
def test_unchecked_odometry_conversion_equals_the_checked_one(p, q, v, w):
    """The simulator's fast path: same exact maps; the quaternion differs at most by the
    checked version's renormalisation (a few ulp)."""
    u = F.ned_frd_to_enu_flu_unchecked(p.tolist(), q.tolist(), v.tolist(), w.tolist())
    c = F.ned_frd_to_enu_flu(p, q, v, w)
    assert u.p_enu_m == tuple(c.p_enu_m) and u.v_flu_mps == tuple(c.v_flu_mps)
    assert u.omega_flu_radps == tuple(c.omega_flu_radps)
    assert np.max(np.abs(np.array(u.q_enu_flu) - c.q_enu_flu)) < 1e-15


@given(st.lists(rpys(), min_size=1, max_size=20), st.sampled_from(['free', 'lock', 'near']))
def test_batch_euler_extraction_is_the_scalar_one(rpy_list, where):
    """dcms_to_euler_zyx on a stack agrees with dcm_to_euler_zyx row by row: the same
    angles away from gimbal lock (to rounding), the same rotation and the same roll = 0
    convention at it; near it (1e-9 rad) the same rotation (the scalar form is the
    accurate one there)."""
    rpy = np.array(rpy_list, dtype=float)
    if where == 'lock':
        rpy[::2, 1] = PI / 2
    elif where == 'near':
        rpy[::2, 1] = PI / 2 - 1e-9
    R = np.stack([F.euler_zyx_to_dcm(r) for r in rpy])
    batch = F.dcms_to_euler_zyx(R)
    for Rk, bk in zip(R, batch):
        sk = F.dcm_to_euler_zyx(Rk)
        assert rot_angle_R(F.euler_zyx_to_dcm(bk), Rk) < (1e-6 if where == 'near' else ROT_TOL)
        if where == 'free':            # wrapped: +pi and -pi are the same roll / yaw
            assert np.allclose(F.wrap_angles(bk - sk), 0.0, atol=1e-12)
        assert abs(bk[1] - sk[1]) < 1e-14

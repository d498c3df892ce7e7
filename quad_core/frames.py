"""Frames, rotations and their conventions: the one place for them.

Conventions (also in docs/conventions.md)
-----------------------------------------
* Quaternions are **Hamilton** quaternions (i^2 = j^2 = k^2 = ijk = -1) stored
  **scalar first**, ``q = [w, x, y, z]``, everywhere inside this project. ROS
  messages, scipy and Eigen's ``coeffs()`` store ``x, y, z, w``; the only
  conversion between the two orders is :func:`quat_from_xyzw` / :func:`quat_to_xyzw`,
  called only by ``quad_ros.conversions``.
* Names carry frames: ``q_a_b`` / ``R_a_b`` rotate vectors expressed in frame ``b``
  into frame ``a`` (``v_a = R_a_b @ v_b``, ``[0, v_a] = q_a_b (x) [0, v_b] (x) q_a_b*``).
  So ``q_ned_frd`` is the attitude of the body (FRD) in the world (NED), and
  ``q_a_c = q_a_b (x) q_b_c``. (doc 002 eq. 3: v^to = R^to_from v^from; doc 000 DCM
  and quaternion slides.)
* World frames: ``map_ned`` (x North, y East, z Down) and ``map`` (ENU: x East,
  y North, z Up). Body frames: ``base_link_frd`` (x Forward, y Right, z Down) and
  ``base_link`` (FLU: x Forward, y Left, z Up).
* Euler angles are ZYX (yaw-pitch-roll, intrinsic z-y'-x''), stored as
  ``rpy_rad = [roll, pitch, yaw]`` (doc 002's Theta = [phi, theta, psi]) with
  ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (doc 002 eq. 11/13). Extraction returns
  roll, yaw in [-pi, pi] and pitch in [-pi/2, pi/2]; at gimbal lock
  (|cos pitch| < :data:`EULER_GIMBAL_LOCK_TOL`) roll is set to 0 and the whole
  rotation about the vertical goes into yaw.
* Angular velocities ``omega_b`` of ``q_a_b`` are body rates: the rate of frame b
  relative to frame a, expressed in b (doc 000, doc 004).
* Units: SI (m, s, rad, kg, N).

Performance: the simulator calls :func:`quat_multiply`, :func:`quat_to_dcm`,
:func:`quat_derivative` every step, so they do no validation and work on Python
floats; :func:`quat_to_dcm_rows` (floats in, tuples out) and
:func:`ned_frd_to_enu_flu_unchecked` are the allocation-free forms for the
simulator's and controller's inner loops. Functions meant for boundaries (Euler
angles, axis-angle, frame conversions for ROS) validate their inputs and raise
``ValueError`` naming the expected shape.

Batch forms (vectorised over rows, for analysis): :func:`quats_normalize`,
:func:`quats_to_dcms`, :func:`quat_angles_between`, :func:`quats_to_yaw`,
:func:`yaws_to_quats`, :func:`wrap_angles` take arrays of shape (..., 4) (or (...,)
angles) and give per row the same result as the scalar function (same formulas;
tested against them). They check the shape only: a NaN row gives a NaN result.

Source equations: doc 000 (DCM, quaternion product, rotation and propagation,
ZYX Euler angles), doc 002 (Rodrigues axis-angle eq. 5, elementary rotations
eqs. 8-10, ZYX matrix eq. 13, Euler-rate matrix T_Theta eqs. 17-20 and its
singularity), doc 003 (Euler angles sec. 1.2, quaternion-to-Euler sec. 1.2.3),
doc 004 (body rates vs Euler rates L_I^B and its inverse, Euler -> quaternion,
quaternion -> Euler, DCM propagation).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

# ---------------------------------------------------------------------------
# constants
# ---------------------------------------------------------------------------

#: ROS frame ids of the four frames (REP-103/105 names for the ENU/FLU pair).
FRAME_MAP_NED = 'map_ned'
FRAME_BASE_LINK_FRD = 'base_link_frd'
FRAME_MAP = 'map'
FRAME_BASE_LINK = 'base_link'

#: Euler extraction: below this |cos(pitch)| the attitude is treated as gimbal
#: locked (roll := 0). Small, because the extraction below stays accurate up to
#: it; forcing roll = 0 costs at most ~2x this in rotation angle [rad]. Large
#: enough to catch every attitude that is at +-90 deg up to rounding (~1e-15).
EULER_GIMBAL_LOCK_TOL = 1e-13
#: Default |cos(pitch)| below which the Euler-rate matrix T(Theta) raises
#: :class:`GimbalLockError` (T has 1/cos(pitch) entries; at 1e-6 they are 1e6).
EULER_RATE_COS_TOL = 1e-6

_S = math.sqrt(0.5)
#: R_enu_ned == R_ned_enu: (x, y, z)_ned -> (y, x, -z). Exact, a proper rotation
#: (180 deg about (1, 1, 0)/sqrt(2)), its own inverse.
R_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: R_flu_frd == R_frd_flu = diag(1, -1, -1): 180 deg about x, its own inverse.
R_FLU_FRD = np.diag([1.0, -1.0, -1.0])
#: q_enu_ned (180 deg about (1, 1, 0)/sqrt(2)). Its conjugate q_ned_enu = -q_enu_ned.
Q_ENU_NED = np.array([0.0, _S, _S, 0.0])
#: q_flu_frd (180 deg about x). q_frd_flu = conjugate = [0, -1, 0, 0].
Q_FLU_FRD = np.array([0.0, 1.0, 0.0, 0.0])
for _a in (R_ENU_NED, R_FLU_FRD, Q_ENU_NED, Q_FLU_FRD):
    _a.setflags(write=False)

# Index permutations / signs of the exact conversions: out[i] = sign[i] * in[perm[i]].
_POSE6_PERM = np.array([1, 0, 2, 4, 3, 5])
_POSE6_SIGN = np.array([1.0, 1.0, -1.0, 1.0, 1.0, -1.0])
_TWIST6_SIGN = np.array([1.0, -1.0, -1.0, 1.0, -1.0, -1.0])


class GimbalLockError(ValueError):
    """ZYX Euler angles are singular: |cos(pitch)| is below the tolerance, so the
    Euler-rate matrix T(Theta) (1/cos(pitch) entries) does not exist (doc 002
    eq. 19-20, doc 004 "Can the inversion become singular?"). Use quaternions."""


# ---------------------------------------------------------------------------
# validation (boundary functions only; pytransform3d-style check_* helpers)
# ---------------------------------------------------------------------------


def check_vector(v, n: int = 3, name: str = 'vector') -> np.ndarray:
    """Return ``v`` as a float array of shape (n,), or raise ValueError."""
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be numbers of shape ({n},), got {v!r}') from None
    if a.shape != (n,):
        raise ValueError(f'{name} must have shape ({n},), got shape {a.shape}')
    if not np.all(np.isfinite(a)):
        raise ValueError(f'{name} must be finite with shape ({n},), got {a}')
    return a


def check_scalar(x, name: str = 'value') -> float:
    """Return ``x`` as a finite float (shape ()), or raise ValueError."""
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a number (shape ()), got {x!r}') from None
    if a.shape != ():
        raise ValueError(f'{name} must be a scalar (shape ()), got shape {a.shape}')
    if not np.isfinite(a):
        raise ValueError(f'{name} must be a finite scalar (shape ()), got {x!r}')
    return float(a)


def check_matrix(M, shape: tuple, name: str = 'matrix') -> np.ndarray:
    """Return ``M`` as a finite float array of the given shape, or raise ValueError."""
    try:
        a = np.asarray(M, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be numbers of shape {tuple(shape)}') from None
    if a.shape != tuple(shape):
        raise ValueError(f'{name} must have shape {tuple(shape)}, got shape {a.shape}')
    if not np.all(np.isfinite(a)):
        raise ValueError(f'{name} must be finite with shape {tuple(shape)}')
    return a


def check_quat(q, name: str = 'quaternion', tol: float = 1e-6) -> np.ndarray:
    """Return ``q`` ([w, x, y, z], shape (4,)) normalised; raise ValueError if it is
    not finite or its norm differs from 1 by more than ``tol``."""
    a = check_vector(q, 4, name)
    n = np.sqrt(a @ a)
    if abs(n - 1.0) > tol:
        raise ValueError(f'{name} must be a unit quaternion [w, x, y, z] of shape (4,), '
                         f'got norm {n:.6g}')
    return a / n


def check_rotation_matrix(R, name: str = 'rotation matrix', tol: float = 1e-6) -> np.ndarray:
    """Return ``R`` as a (3, 3) array; raise ValueError unless it is orthonormal
    with det +1 (within ``tol``)."""
    a = check_matrix(R, (3, 3), name)
    if np.max(np.abs(a @ a.T - np.eye(3))) > tol or abs(np.linalg.det(a) - 1.0) > tol:
        raise ValueError(f'{name} of shape (3, 3) must be orthonormal with det +1')
    return a


def check_skew_symmetric(S, name: str = 'skew-symmetric matrix', tol: float = 1e-9) -> np.ndarray:
    """Return ``S`` as a (3, 3) array; raise ValueError unless S^T = -S within tol."""
    a = check_matrix(S, (3, 3), name)
    if np.max(np.abs(a + a.T)) > tol * max(1.0, float(np.max(np.abs(a)))):
        raise ValueError(f'{name} of shape (3, 3) must satisfy S^T = -S')
    return a


def check_axis(axis, name: str = 'rotation axis') -> np.ndarray:
    """Return ``axis`` (shape (3,)) normalised to unit length; raise ValueError if
    it is not finite or (almost) zero. A non-unit axis is accepted and normalised."""
    a = check_vector(axis, 3, name)
    n = math.sqrt(float(a @ a))
    if n < 1e-12:
        raise ValueError(f'{name} of shape (3,) must be non-zero, got {a}')
    return a / n


def check_covariance(C, n: int = 6, name: str = 'covariance', tol: float = 1e-9,
                     psd: bool = True) -> np.ndarray:
    """Return ``C`` as an (n, n) array; raise ValueError unless it is finite,
    symmetric and (if ``psd``) positive semi-definite, each within ``tol`` relative
    to its largest entry. Accepts the flat row-major (n*n,) ROS layout too."""
    a = _as_square(C, n, name)
    scale = max(1.0, float(np.max(np.abs(a))))
    if np.max(np.abs(a - a.T)) > tol * scale:
        raise ValueError(f'{name} of shape ({n}, {n}) must be symmetric')
    if psd and float(np.min(np.linalg.eigvalsh(0.5 * (a + a.T)))) < -tol * scale:
        raise ValueError(f'{name} of shape ({n}, {n}) must be positive semi-definite')
    return a


def _as_square(C, n: int, name: str) -> np.ndarray:
    try:
        a = np.asarray(C, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be numbers of shape ({n}, {n}) or ({n * n},)') from None
    if a.shape == (n * n,):
        a = a.reshape(n, n)
    if a.shape != (n, n):
        raise ValueError(f'{name} must have shape ({n}, {n}) or ({n * n},), got shape {a.shape}')
    if not np.all(np.isfinite(a)):
        raise ValueError(f'{name} must be finite with shape ({n}, {n})')
    return a


# ---------------------------------------------------------------------------
# quaternion order boundary (ROS messages are x, y, z, w)
# ---------------------------------------------------------------------------


def quat_from_xyzw(x: float, y: float, z: float, w: float) -> np.ndarray:
    """ROS message order (x, y, z, w) -> internal [w, x, y, z]."""
    return np.array([w, x, y, z], dtype=float)


def quat_to_xyzw(q) -> tuple[float, float, float, float]:
    """Internal [w, x, y, z] -> ROS message order (x, y, z, w)."""
    return float(q[1]), float(q[2]), float(q[3]), float(q[0])


# ---------------------------------------------------------------------------
# basic algebra (Hamilton, scalar first). Hot path: no validation, Python floats
# (unpacking an ndarray into numpy scalars is ~2.5x slower).
# ---------------------------------------------------------------------------


def _f(a):
    return a.tolist() if isinstance(a, np.ndarray) else a


def skew(v) -> np.ndarray:
    """Skew-symmetric matrix [v]x with skew(a) @ b == cross(a, b) (doc 000 DCM II,
    doc 003 sec. 1.2.2 "cross operator", doc 004)."""
    x, y, z = _f(v)
    return np.array([[0.0, -z, y],
                     [z, 0.0, -x],
                     [-y, x, 0.0]])


def vee(S) -> np.ndarray:
    """Inverse of :func:`skew`: the vector v with skew(v) == S. Uses the
    antisymmetric part, so a slightly non-skew S gives its nearest skew's vector."""
    S = np.asarray(S, dtype=float)
    return 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])


def quat_multiply(p, q) -> np.ndarray:
    """Hamilton product p (x) q, both [w, x, y, z]. q_a_c = q_a_b (x) q_b_c
    (doc 000 quaternion product)."""
    pw, px, py, pz = _f(p)
    qw, qx, qy, qz = _f(q)
    return np.array([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ])


def quat_conjugate(q) -> np.ndarray:
    """Conjugate (= inverse for unit q): q_b_a from q_a_b."""
    return np.array([q[0], -q[1], -q[2], -q[3]], dtype=float)


def quat_normalize(q) -> np.ndarray:
    """q / |q|; raises ValueError for a zero or non-finite quaternion."""
    a = np.asarray(q, dtype=float)
    if a.shape != (4,):
        raise ValueError(f'quaternion must have shape (4,), got shape {a.shape}')
    n = np.sqrt(a @ a)
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f'quaternion [w, x, y, z] of shape (4,) must be finite and non-zero, '
                         f'got {a}')
    return a / n


def quat_canonical(q) -> np.ndarray:
    """The representative of q's rotation with w >= 0 (q and -q are the same
    rotation: the double cover). For w == 0 the first non-zero of x, y, z is made
    positive, so the result is unique."""
    a = np.asarray(q, dtype=float)
    for c in a:
        if c != 0.0:
            return a.copy() if c > 0.0 else -a
    return a.copy()


def quat_to_dcm_rows(w, x, y, z) -> tuple:
    """Rows ((r00, r01, r02), (r10, r11, r12), (r20, r21, r22)) of R_a_b for the unit
    quaternion q_a_b = [w, x, y, z]: the formula of :func:`quat_to_dcm` (doc 003
    sec. 1.2.3). Hot path: no validation, no array; the components may be floats or
    equally shaped arrays (elementwise, as :func:`quats_to_dcms` uses it)."""
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def quat_to_dcm(q) -> np.ndarray:
    """Unit quaternion q_a_b [w, x, y, z] -> rotation matrix R_a_b (v_a = R_a_b v_b).
    (doc 003 sec. 1.2.3 matrix [Q]; doc 004 "Propagating the quaternion vector",
    whose H_I^B label is the transpose of this, i.e. the same matrix read as
    body -> inertial.)"""
    return np.array(quat_to_dcm_rows(*_f(q)))


def dcm_rows_to_quat_unnormalized(r00, r01, r02, r10, r11, r12, r20, r21, r22) -> tuple:
    """Shepperd's method on the nine entries of R_a_b: (w, x, y, z) of q_a_b before
    normalisation and sign choice. Divides by the largest of (w, x, y, z), so it is
    accurate for every rotation, including 180 deg. Hot path: floats, no validation;
    :func:`dcm_to_quat` and the compiled flatness kernel (quad_planner._kernels) use it."""
    tr = r00 + r11 + r22
    m = max(tr, r00, r11, r22)
    if m == tr:
        s = 2.0 * math.sqrt(1.0 + tr)
        return 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    if m == r00:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        return (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    if m == r11:
        s = 2.0 * math.sqrt(1.0 - r00 + r11 - r22)
        return (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    s = 2.0 * math.sqrt(1.0 - r00 - r11 + r22)
    return (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s


def dcm_to_quat(R) -> np.ndarray:
    """Rotation matrix R_a_b -> unit quaternion q_a_b [w, x, y, z] with w >= 0
    (Shepperd's method: :func:`dcm_rows_to_quat_unnormalized`)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = _f(np.asarray(R, dtype=float))
    q = np.array(dcm_rows_to_quat_unnormalized(r00, r01, r02, r10, r11, r12, r20, r21, r22))
    q /= math.sqrt(float(q @ q))
    return q if q[0] >= 0.0 else -q


def quat_rotate(q, v) -> np.ndarray:
    """Rotate vector v_b by q_a_b: returns v_a = R(q_a_b) v_b (doc 000 r^a = q r^b q*)."""
    return quat_to_dcm(q) @ np.asarray(v, dtype=float)


def quat_derivative(q, omega_b) -> np.ndarray:
    """Quaternion kinematics q_dot = 1/2 q (x) [0, omega_b] (doc 004, sec. on
    quaternion propagation; doc 000 quaternion slides), where omega_b is the body
    angular rate expressed in the body (child) frame b of q_a_b."""
    w, x, y, z = _f(q)
    p, r_, s = _f(omega_b)
    return 0.5 * np.array([
        -x * p - y * r_ - z * s,
        w * p + y * s - z * r_,
        w * r_ - x * s + z * p,
        w * s + x * r_ - y * p,
    ])


def dcm_derivative(R_a_b, omega_b) -> np.ndarray:
    """R_a_b_dot = R_a_b [omega_b]x for the body rate omega_b expressed in b
    (doc 000 "attitude rate of change"; doc 004 H_B^I_dot = [omega_I]x H_B^I)."""
    return np.asarray(R_a_b, dtype=float) @ skew(omega_b)


def quat_integrate(q, omega_b, dt: float) -> np.ndarray:
    """Attitude after rotating for ``dt`` [s] at the constant body rate omega_b
    [rad/s] (expressed in b): q (x) exp([0, omega_b dt / 2]). Exact for constant
    rate (the solution of :func:`quat_derivative`), renormalised."""
    wx, wy, wz = _f(omega_b)
    r = quat_multiply(q, rotvec_to_quat_unchecked((wx * dt, wy * dt, wz * dt)))
    return r / math.sqrt(float(r @ r))


def quat_angle_between(q1, q2) -> float:
    """Smallest rotation angle [rad] in [0, pi] between two attitudes; handles the
    double cover (q and -q are the same rotation). Uses atan2 of the relative
    quaternion (accurate also for tiny angles, where arccos(|q1.q2|) loses ~8 digits)."""
    d = quat_multiply(quat_conjugate(q1), q2).tolist()
    return 2.0 * math.atan2(math.sqrt(d[1] * d[1] + d[2] * d[2] + d[3] * d[3]), abs(d[0]))


def dcm_angle_between(R1, R2) -> float:
    """Rotation angle [rad] of R1^T R2 (the geodesic distance on SO(3))."""
    return quat_to_angle(dcm_to_quat(np.asarray(R1, dtype=float).T @ np.asarray(R2, dtype=float)))


def quat_to_angle(q) -> float:
    """Rotation angle [rad] in [0, pi] of the unit quaternion q."""
    w, x, y, z = _f(q)
    return 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), abs(w))


def wrap_angle(a: float) -> float:
    """Angle [rad] wrapped to [-pi, pi)."""
    return (float(a) + math.pi) % (2.0 * math.pi) - math.pi


# ---------------------------------------------------------------------------
# batch forms: arrays of quaternion rows (..., 4) [w, x, y, z]
# ---------------------------------------------------------------------------


def _quat_rows(Q, name: str) -> np.ndarray:
    a = np.asarray(Q, dtype=float)
    if a.ndim < 1 or a.shape[-1] != 4:
        raise ValueError(f'{name} must have shape (..., 4) (rows [w, x, y, z]), '
                         f'got shape {a.shape}')
    return a


def quats_normalize(Q) -> np.ndarray:
    """Rows of Q (..., 4) divided by their norms (a zero row gives NaN)."""
    a = _quat_rows(Q, 'Q')
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def quats_to_dcms(Q) -> np.ndarray:
    """Unit quaternions q_a_b (..., 4) -> rotation matrices R_a_b (..., 3, 3)
    (:func:`quat_to_dcm` per row)."""
    a = _quat_rows(Q, 'Q')
    rows = quat_to_dcm_rows(a[..., 0], a[..., 1], a[..., 2], a[..., 3])
    R = np.empty(a.shape[:-1] + (3, 3))
    for i in range(3):
        for j in range(3):
            R[..., i, j] = rows[i][j]
    return R


def quat_angles_between(Q1, Q2) -> np.ndarray:
    """Smallest rotation angle [rad] in [0, pi] between paired attitudes (rows of
    Q1, Q2, shapes (..., 4) broadcasting): :func:`quat_angle_between` per row,
    2 atan2(|vec(q1* (x) q2)|, |w(q1* (x) q2)|)."""
    a = _quat_rows(Q1, 'Q1')
    b = _quat_rows(Q2, 'Q2')
    w1, v1 = a[..., 0], -a[..., 1:4]          # conjugate of q1
    w2, v2 = b[..., 0], b[..., 1:4]
    w = w1 * w2 - np.sum(v1 * v2, axis=-1)
    v = w1[..., None] * v2 + w2[..., None] * v1 + np.cross(v1, v2)
    return 2.0 * np.arctan2(np.linalg.norm(v, axis=-1), np.abs(w))


def quats_to_yaw(Q) -> np.ndarray:
    """ZYX yaw [rad] of unit quaternions q_a_b (..., 4) -> (...,): :func:`quat_to_yaw`
    per row, including its gimbal-lock rule (roll = 0, yaw = atan2(-r01, r11) when
    |cos(pitch)| < EULER_GIMBAL_LOCK_TOL)."""
    R = quats_to_dcms(Q)
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    lock = np.hypot(R[..., 0, 0], R[..., 1, 0]) < EULER_GIMBAL_LOCK_TOL
    if lock.any():
        yaw[lock] = np.arctan2(-R[..., 0, 1][lock], R[..., 1, 1][lock])
    return yaw


def dcms_to_euler_zyx(R_a_b) -> np.ndarray:
    """Batch :func:`dcm_to_euler_zyx`: rotation matrices (..., 3, 3) -> (..., 3) [roll,
    pitch, yaw] (rad), R = Rz Ry Rx (doc 002 eq. 13), with its gimbal-lock rule. Away from
    gimbal lock roll = atan2(r21, r22) (the scalar version's compensated form agrees to
    rounding there); used for plots of whole flights."""
    R = np.asarray(R_a_b, dtype=float)
    c = np.hypot(R[..., 0, 0], R[..., 1, 0])
    out = np.stack([np.arctan2(R[..., 2, 1], R[..., 2, 2]), np.arctan2(-R[..., 2, 0], c),
                    np.arctan2(R[..., 1, 0], R[..., 0, 0])], axis=-1)
    lock = c < EULER_GIMBAL_LOCK_TOL
    if lock.any():
        out[lock, 0] = 0.0
        out[lock, 2] = np.arctan2(-R[..., 0, 1][lock], R[..., 1, 1][lock])
    return out


def yaws_to_quats(yaw_rad) -> np.ndarray:
    """Yaw angles [rad] (...,) -> pure rotations about +z (..., 4):
    :func:`yaw_to_quat` per element, [cos(yaw/2), 0, 0, sin(yaw/2)]."""
    h = 0.5 * np.asarray(yaw_rad, dtype=float)
    z = np.zeros_like(h)
    return np.stack([np.cos(h), z, z, np.sin(h)], axis=-1)


def wrap_angles(a) -> np.ndarray:
    """Angles [rad] wrapped to [-pi, pi) (:func:`wrap_angle` per element)."""
    return (np.asarray(a, dtype=float) + math.pi) % (2.0 * math.pi) - math.pi


# ---------------------------------------------------------------------------
# elementary rotations, ZYX Euler angles
# ---------------------------------------------------------------------------


def rot_x(angle_rad: float) -> np.ndarray:
    """R_x(phi): frame rotated by +phi about x; maps rotated-frame vectors into the
    original frame (doc 002 eq. 8)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_rad: float) -> np.ndarray:
    """R_y(theta) (doc 002 eq. 9)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle_rad: float) -> np.ndarray:
    """R_z(psi) (doc 002 eq. 10)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_zyx_to_dcm(rpy_rad) -> np.ndarray:
    """ZYX Euler angles [roll, pitch, yaw] (rad) -> R_a_b = Rz(yaw) Ry(pitch) Rx(roll)
    (doc 002 eq. 11 and its expansion eq. 13; doc 000 "Rotations in 3D", whose
    factor labels are garbled but whose product is this matrix)."""
    phi, theta, psi = check_vector(rpy_rad, 3, 'rpy_rad [roll, pitch, yaw]').tolist()
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array([
        [cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st],
        [sp * ct, cp * cf + sp * st * sf, -cp * sf + sp * st * cf],
        [-st, ct * sf, ct * cf],
    ])


def euler_zyx_to_quat(rpy_rad) -> np.ndarray:
    """ZYX Euler angles [roll, pitch, yaw] (rad) -> q_a_b [w, x, y, z]
    (doc 004 "Quaternion vector initialized from non-singular Euler angles";
    equals qz(yaw) (x) qy(pitch) (x) qx(roll)). Not sign-canonicalised."""
    phi, theta, psi = check_vector(rpy_rad, 3, 'rpy_rad [roll, pitch, yaw]').tolist()
    cf, sf = math.cos(0.5 * phi), math.sin(0.5 * phi)
    ct, st = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cp, sp = math.cos(0.5 * psi), math.sin(0.5 * psi)
    return np.array([
        cf * ct * cp + sf * st * sp,
        sf * ct * cp - cf * st * sp,
        cf * st * cp + sf * ct * sp,
        cf * ct * sp - sf * st * cp,
    ])


def _dcm_to_euler(R) -> np.ndarray:
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    c = math.hypot(r00, r10)           # = |cos(pitch)|
    theta = math.atan2(-r20, c)        # accurate at any pitch, unlike asin(-r20)
    if c < EULER_GIMBAL_LOCK_TOL:
        # Gimbal lock: only yaw -/+ roll is defined. Convention: roll = 0, and
        # with roll = 0, R = Rz(yaw) Ry(+-90deg) gives r01 = -sin(yaw), r11 = cos(yaw).
        return np.array([0.0, theta, math.atan2(-r01, r11)])
    psi = math.atan2(r10, r00)
    # Roll from M = Ry(theta)^T Rz(psi)^T R = Rx(phi) instead of atan2(r21, r22):
    # near gimbal lock r21, r22 ~ cos(pitch) lose relative accuracy, while M keeps
    # O(1) entries and absorbs the yaw error, so the angles reproduce R to ~1e-16.
    cp, sp = math.cos(psi), math.sin(psi)
    ct, st = math.cos(theta), math.sin(theta)
    m11 = -sp * r01 + cp * r11
    m12 = -sp * r02 + cp * r12
    m21 = st * (cp * r01 + sp * r11) + ct * r21
    m22 = st * (cp * r02 + sp * r12) + ct * r22
    phi = math.atan2(m21 - m12, m11 + m22)
    return np.array([phi, theta, psi])


def dcm_to_euler_zyx(R_a_b) -> np.ndarray:
    """R_a_b -> ZYX Euler angles [roll, pitch, yaw] (rad) with R = Rz Ry Rx
    (doc 002 eq. 13; doc 004 "Retrieving Euler angles from the rotation matrix").

    roll, yaw in [-pi, pi], pitch in [-pi/2, pi/2]. Defined at gimbal lock: when
    |cos(pitch)| < EULER_GIMBAL_LOCK_TOL, roll = 0 and yaw carries the whole
    rotation about the (then vertical) body x axis.
    """
    return _dcm_to_euler(check_rotation_matrix(R_a_b, 'R_a_b'))


def quat_to_euler_zyx(q) -> np.ndarray:
    """q_a_b [w, x, y, z] -> ZYX Euler angles [roll, pitch, yaw] (rad); same
    ranges and gimbal-lock rule as :func:`dcm_to_euler_zyx` (doc 003 sec. 1.2.3,
    doc 004 "Euler angles retrieved from quaternion vector")."""
    return _dcm_to_euler(quat_to_dcm(check_quat(q, 'q_a_b')))


def yaw_to_quat(yaw_rad: float) -> np.ndarray:
    """Pure rotation by yaw_rad about +z: [cos(yaw/2), 0, 0, sin(yaw/2)]."""
    h = 0.5 * check_scalar(yaw_rad, 'yaw_rad')
    return np.array([math.cos(h), 0.0, 0.0, math.sin(h)])


def quat_to_yaw(q) -> float:
    """ZYX yaw [rad] of q_a_b (heading of the body x axis projected on the a-frame
    x-y plane; in NED 0 = North, positive towards East). At gimbal lock this is
    the yaw of the roll = 0 convention."""
    return float(quat_to_euler_zyx(q)[2])


def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    """Heading in NED (0 = North, + towards East) -> ENU (REP-103: 0 = East,
    + towards North), wrapped to [-pi, pi). Its own inverse."""
    return wrap_angle(0.5 * math.pi - check_scalar(yaw_ned_rad, 'yaw_ned_rad'))


yaw_enu_to_ned = yaw_ned_to_enu


# ---------------------------------------------------------------------------
# Euler-rate matrix T(Theta)
# ---------------------------------------------------------------------------


def euler_rate_matrix(rpy_rad, tol: float = EULER_RATE_COS_TOL) -> np.ndarray:
    """T(Theta) with d/dt [roll, pitch, yaw] = T @ omega_b (body rates in b)
    (doc 002 eq. 17-19; doc 004 L_B^I; doc 003 sec. 1.2.2 [L]):

        T = [[1, sin(phi) tan(theta), cos(phi) tan(theta)],
             [0, cos(phi),           -sin(phi)           ],
             [0, sin(phi)/cos(theta), cos(phi)/cos(theta)]]

    Raises GimbalLockError (a ValueError) when |cos(pitch)| < tol: T does not
    exist at pitch = +-90 deg, and we never return inf or huge values silently.
    """
    phi, theta, _ = check_vector(rpy_rad, 3, 'rpy_rad [roll, pitch, yaw]').tolist()
    ct = math.cos(theta)
    if abs(ct) < tol:
        raise GimbalLockError(
            f'Euler-rate matrix T(Theta) is singular at pitch = {math.degrees(theta):.6f} deg '
            f'(|cos(pitch)| = {abs(ct):.3g} < tol = {tol:.3g}); use quaternion kinematics')
    cf, sf = math.cos(phi), math.sin(phi)
    tt = math.sin(theta) / ct
    return np.array([[1.0, sf * tt, cf * tt],
                     [0.0, cf, -sf],
                     [0.0, sf / ct, cf / ct]])


def euler_rate_matrix_inv(rpy_rad) -> np.ndarray:
    """T(Theta)^-1 with omega_b = T^-1 @ d/dt [roll, pitch, yaw] (doc 004 L_I^B,
    doc 002 eq. 18, doc 003 [L]^-1). Defined everywhere (only rank-deficient at
    pitch = +-90 deg):

        T^-1 = [[1, 0,        -sin(theta)         ],
                [0, cos(phi),  sin(phi) cos(theta)],
                [0, -sin(phi), cos(phi) cos(theta)]]
    """
    phi, theta, _ = check_vector(rpy_rad, 3, 'rpy_rad [roll, pitch, yaw]').tolist()
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    return np.array([[1.0, 0.0, -st],
                     [0.0, cf, sf * ct],
                     [0.0, -sf, cf * ct]])


def euler_rates_from_body_rates(rpy_rad, omega_b_radps,
                                tol: float = EULER_RATE_COS_TOL) -> np.ndarray:
    """d/dt [roll, pitch, yaw] [rad/s] = T(Theta) omega_b (doc 002 eq. 20).
    Raises GimbalLockError near pitch = +-90 deg."""
    return euler_rate_matrix(rpy_rad, tol) @ check_vector(omega_b_radps, 3, 'omega_b_radps')


def body_rates_from_euler_rates(rpy_rad, rpy_dot_radps) -> np.ndarray:
    """omega_b [rad/s] = T(Theta)^-1 d/dt [roll, pitch, yaw] (doc 004)."""
    return euler_rate_matrix_inv(rpy_rad) @ check_vector(rpy_dot_radps, 3, 'rpy_dot_radps')


# ---------------------------------------------------------------------------
# axis-angle (Rodrigues), rotation vectors, quaternion exp / log
# ---------------------------------------------------------------------------


def axis_angle_to_dcm(axis, angle_rad: float) -> np.ndarray:
    """Rodrigues: R = I + sin(b) S(l) + (1 - cos(b)) S(l)^2 for the unit axis l and
    angle b (doc 002 eq. 5). (doc 002 prints "S^2(l) = S(l), S(l) = l l^T - I";
    the correct identity for a unit l is S(l)^2 = l l^T - I, as its expanded
    matrix shows.) A non-unit axis is normalised; a zero axis raises ValueError."""
    lam = check_axis(axis)
    b = check_scalar(angle_rad, 'angle_rad')
    S = skew(lam)
    return np.eye(3) + math.sin(b) * S + (1.0 - math.cos(b)) * (S @ S)


def axis_angle_to_quat(axis, angle_rad: float) -> np.ndarray:
    """[cos(b/2), sin(b/2) l] for the unit axis l and angle b (doc 000 quaternion
    definition, doc 003 sec. 1.2.3 Euler parameters, doc 004 quaternion vector)."""
    lam = check_axis(axis)
    h = 0.5 * check_scalar(angle_rad, 'angle_rad')
    return np.concatenate(([math.cos(h)], math.sin(h) * lam))


def quat_to_axis_angle(q) -> tuple[np.ndarray, float]:
    """q -> (unit axis, angle in [0, pi]). Uses the w >= 0 representative, so the
    angle is the smallest one. For the identity (angle 0) the axis is undefined and
    [1, 0, 0] is returned; at exactly pi, axis and -axis are the same rotation
    and the :func:`quat_canonical` representative decides, so q and -q always
    give the same result."""
    w, x, y, z = quat_canonical(check_quat(q, 'q')).tolist()
    n = math.sqrt(x * x + y * y + z * z)
    if n == 0.0:
        return np.array([1.0, 0.0, 0.0]), 0.0
    return np.array([x / n, y / n, z / n]), 2.0 * math.atan2(n, w)


def dcm_to_axis_angle(R) -> tuple[np.ndarray, float]:
    """R -> (unit axis, angle in [0, pi]). Goes through Shepperd's quaternion, which
    stays accurate near 0 and 180 deg (the trace formula acos((tr - 1)/2) does not)."""
    return quat_to_axis_angle(dcm_to_quat(check_rotation_matrix(R, 'R')))


def rotvec_to_quat_unchecked(rotvec) -> np.ndarray:
    """Rotation vector r = angle * axis [rad] -> q = [cos(|r|/2), sin(|r|/2)/|r| r].
    No validation (used on the hot path by quat_integrate)."""
    x, y, z = _f(rotvec)
    t = math.sqrt(x * x + y * y + z * z)
    # sin(t/2)/t with its series below 1e-4 (next term t^4/3840 < 3e-20).
    k = 0.5 - t * t / 48.0 if t < 1e-4 else math.sin(0.5 * t) / t
    return np.array([math.cos(0.5 * t), k * x, k * y, k * z])


def rotvec_to_quat(rotvec_rad) -> np.ndarray:
    """Rotation vector (compact axis-angle, angle * unit axis) [rad] -> q. Exact
    identity for r = 0; accurate for tiny angles (series)."""
    return rotvec_to_quat_unchecked(check_vector(rotvec_rad, 3, 'rotvec_rad'))


def quat_to_rotvec(q) -> np.ndarray:
    """q -> rotation vector angle * axis [rad], angle in [0, pi] (w >= 0
    representative, :func:`quat_canonical`, so q and -q give the same vector).
    Accurate for tiny angles: atan2(n, w)/n keeps full precision."""
    w, x, y, z = quat_canonical(check_quat(q, 'q')).tolist()
    n = math.sqrt(x * x + y * y + z * z)
    k = 2.0 / w if n < 1e-150 else 2.0 * math.atan2(n, w) / n
    return np.array([k * x, k * y, k * z])


def rotvec_to_dcm(rotvec_rad) -> np.ndarray:
    """Rotation vector [rad] -> R (via the quaternion; exact identity at 0)."""
    return quat_to_dcm(rotvec_to_quat(rotvec_rad))


def dcm_to_rotvec(R) -> np.ndarray:
    """R -> rotation vector [rad], angle in [0, pi]."""
    return quat_to_rotvec(dcm_to_quat(check_rotation_matrix(R, 'R')))


def quat_exp(u) -> np.ndarray:
    """Quaternion exponential of the pure quaternion [0, u] (u shape (3,)):
    [cos|u|, sin|u| u/|u|]. exp([0, r/2]) is the rotation by the rotation vector r."""
    x, y, z = check_vector(u, 3, 'u (vector part of a pure quaternion)').tolist()
    t = math.sqrt(x * x + y * y + z * z)
    k = 1.0 - t * t / 6.0 if t < 1e-4 else math.sin(t) / t
    return np.array([math.cos(t), k * x, k * y, k * z])


def quat_log(q) -> np.ndarray:
    """Vector part u of the logarithm of a unit quaternion, log(q) = [0, u], with
    |u| = atan2(|v|, w) in [0, pi]. No hemisphere choice: log(-q) != log(q); for
    a rotation vector use :func:`quat_to_rotvec` (= 2 log of the w >= 0 representative)."""
    w, x, y, z = check_quat(q, 'q').tolist()
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-150:
        if w > 0.0:
            return np.array([x / w, y / w, z / w])
        # q = -1: log is [0, pi * axis] for any axis; pick x.
        return np.array([math.pi, 0.0, 0.0])
    k = math.atan2(n, w) / n
    return np.array([k * x, k * y, k * z])


# ---------------------------------------------------------------------------
# NED <-> ENU, FRD <-> FLU (exact permutations / sign flips)
# ---------------------------------------------------------------------------


def ned_to_enu(v_ned) -> np.ndarray:
    """Position or vector NED -> ENU: (x, y, z) -> (y, x, -z). Exact. Also ENU -> NED
    (the map is its own inverse), see :func:`enu_to_ned`."""
    x, y, z = check_vector(v_ned, 3, 'v_ned').tolist()
    return np.array([y, x, -z])


def enu_to_ned(v_enu) -> np.ndarray:
    """Position or vector ENU -> NED: (x, y, z) -> (y, x, -z). Exact."""
    x, y, z = check_vector(v_enu, 3, 'v_enu').tolist()
    return np.array([y, x, -z])


def frd_to_flu(v_frd) -> np.ndarray:
    """Body vector FRD -> FLU: (x, y, z) -> (x, -y, -z). Exact. Also for angular
    rates (a proper rotation maps pseudo-vectors like vectors)."""
    x, y, z = check_vector(v_frd, 3, 'v_frd').tolist()
    return np.array([x, -y, -z])


def flu_to_frd(v_flu) -> np.ndarray:
    """Body vector FLU -> FRD: (x, y, z) -> (x, -y, -z). Exact."""
    x, y, z = check_vector(v_flu, 3, 'v_flu').tolist()
    return np.array([x, -y, -z])


def quat_ned_frd_to_enu_flu(q_ned_frd) -> np.ndarray:
    """q_enu_flu = q_enu_ned (x) q_ned_frd (x) q_frd_flu, with the constants
    Q_ENU_NED = [0, s, s, 0] (s = 1/sqrt(2)) and q_frd_flu = [0, -1, 0, 0].

    Multiplied out this is [s(w+z), s(x+y), s(x-y), s(w-z)]: sums and one product
    by s, no trig. The sign is that of the product (not canonicalised), so a round
    trip returns the input quaternion itself. (The map is an involution.)
    """
    w, x, y, z = check_quat(q_ned_frd, 'q_ned_frd').tolist()
    return np.array([_S * (w + z), _S * (x + y), _S * (x - y), _S * (w - z)])


def quat_enu_flu_to_ned_frd(q_enu_flu) -> np.ndarray:
    """q_ned_frd = q_ned_enu (x) q_enu_flu (x) q_flu_frd = [s(w+z), s(x+y), s(x-y), s(w-z)]
    (the same linear map as :func:`quat_ned_frd_to_enu_flu`: it is its own inverse)."""
    w, x, y, z = check_quat(q_enu_flu, 'q_enu_flu').tolist()
    return np.array([_S * (w + z), _S * (x + y), _S * (x - y), _S * (w - z)])


class OdomNedFrd(NamedTuple):
    """Odometry-like state in map_ned -> base_link_frd (nav_msgs/Odometry
    semantics: pose in the parent frame, twist in the child frame)."""
    p_ned_m: np.ndarray
    q_ned_frd: np.ndarray
    v_frd_mps: np.ndarray
    omega_frd_radps: np.ndarray


class OdomEnuFlu(NamedTuple):
    """Odometry-like state in map -> base_link (ENU / FLU, REP-103/105)."""
    p_enu_m: np.ndarray
    q_enu_flu: np.ndarray
    v_flu_mps: np.ndarray
    omega_flu_radps: np.ndarray


def ned_frd_to_enu_flu(p_ned_m, q_ned_frd, v_frd_mps, omega_frd_radps) -> OdomEnuFlu:
    """Whole odometry state map_ned/base_link_frd -> map/base_link.

    p_ned_m (3,) position [m] in NED; q_ned_frd (4,) [w, x, y, z]; v_frd_mps (3,)
    and omega_frd_radps (3,) the twist of base_link_frd relative to map_ned,
    expressed in the child (body) frame as nav_msgs/Odometry defines it.
    Returns OdomEnuFlu(p_enu_m, q_enu_flu, v_flu_mps, omega_flu_radps).
    Positions and twists are exact permutations/sign flips.
    """
    return OdomEnuFlu(ned_to_enu(p_ned_m), quat_ned_frd_to_enu_flu(q_ned_frd),
                      frd_to_flu(v_frd_mps), frd_to_flu(omega_frd_radps))


def ned_frd_to_enu_flu_unchecked(p_ned_m, q_ned_frd, v_frd_mps, omega_frd_radps) -> OdomEnuFlu:
    """:func:`ned_frd_to_enu_flu` without validation or normalisation, for data that is
    valid already (the simulator's own state, every control step): sequences of
    floats in, an OdomEnuFlu of tuples of floats out. The same exact maps: positions
    (x, y, z) -> (y, x, -z), body vectors (x, y, z) -> (x, -y, -z), and the
    quaternion [s(w+z), s(x+y), s(x-y), s(w-z)] of :func:`quat_ned_frd_to_enu_flu`
    (q_ned_frd must be unit: it is not normalised here)."""
    px, py, pz = p_ned_m
    w, x, y, z = q_ned_frd
    vx, vy, vz = v_frd_mps
    ox, oy, oz = omega_frd_radps
    return OdomEnuFlu((py, px, -pz), (_S * (w + z), _S * (x + y), _S * (x - y), _S * (w - z)),
                      (vx, -vy, -vz), (ox, -oy, -oz))


def enu_flu_to_ned_frd(p_enu_m, q_enu_flu, v_flu_mps, omega_flu_radps) -> OdomNedFrd:
    """Inverse of :func:`ned_frd_to_enu_flu`: map/base_link -> map_ned/base_link_frd.
    Returns OdomNedFrd(p_ned_m, q_ned_frd, v_frd_mps, omega_frd_radps)."""
    return OdomNedFrd(enu_to_ned(p_enu_m), quat_enu_flu_to_ned_frd(q_enu_flu),
                      flu_to_frd(v_flu_mps), flu_to_frd(omega_flu_radps))


def _permute_cov(C, perm, sign, name):
    a = _as_square(C, 6, name)
    # ROS marks an unknown covariance with -1 in element [0]; keep the marker there.
    if a[0, 0] == -1.0:
        out = a.copy()
    else:
        out = a[np.ix_(perm, perm)] * np.outer(sign, sign)
    return out.reshape(np.shape(C)) if np.shape(C) == (36,) else out


def pose_covariance_ned_to_enu(pose_cov) -> np.ndarray:
    """6x6 pose covariance in the parent frame, order [x, y, z, rotX, rotY, rotZ]
    (geometry_msgs/PoseWithCovariance: rotations about the fixed parent axes),
    NED -> ENU. Since q_enu_flu = q_enu_ned (x) q_ned_frd (x) q_frd_flu, a small
    parent-frame rotation error d_ned becomes d_enu = R_enu_ned d_ned (the body
    side does not enter), so both blocks use the same exact permutation
    (x, y, z) -> (y, x, -z). Accepts (6, 6) or flat (36,), returns the same shape.
    A covariance with -1 in element [0] (ROS "unknown") is returned unchanged."""
    return _permute_cov(pose_cov, _POSE6_PERM, _POSE6_SIGN, 'pose covariance')


pose_covariance_enu_to_ned = pose_covariance_ned_to_enu


def twist_covariance_frd_to_flu(twist_cov) -> np.ndarray:
    """6x6 twist covariance in the child frame, order [vx, vy, vz, wx, wy, wz]
    (nav_msgs/Odometry), FRD -> FLU: sign flips diag(1, -1, -1, 1, -1, -1) on both
    sides. Accepts (6, 6) or flat (36,), returns the same shape."""
    return _permute_cov(twist_cov, np.arange(6), _TWIST6_SIGN, 'twist covariance')


twist_covariance_flu_to_frd = twist_covariance_frd_to_flu


def covariance_ned_frd_to_enu_flu(pose_cov6x6, twist_cov6x6) -> tuple[np.ndarray, np.ndarray]:
    """(pose covariance in the parent frame NED, twist covariance in the child
    frame FRD) -> (pose covariance in ENU, twist covariance in FLU). Exact."""
    return pose_covariance_ned_to_enu(pose_cov6x6), twist_covariance_frd_to_flu(twist_cov6x6)


def covariance_enu_flu_to_ned_frd(pose_cov6x6, twist_cov6x6) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`covariance_ned_frd_to_enu_flu` (the same permutations)."""
    return pose_covariance_enu_to_ned(pose_cov6x6), twist_covariance_flu_to_frd(twist_cov6x6)

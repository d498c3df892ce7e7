"""Frames, rotations and their conventions: the one place for them.

Conventions (also in docs/conventions.md)
-----------------------------------------
* Quaternions are Hamilton quaternions stored **scalar first**, ``q = [w, x, y, z]``,
  everywhere inside this project. ROS messages store ``x, y, z, w``; the only
  conversion between the two orders is :func:`quat_from_xyzw` / :func:`quat_to_xyzw`,
  called only by ``quad_ros.conversions``.
* Names carry frames: ``q_a_b`` / ``R_a_b`` rotate vectors expressed in frame ``b``
  into frame ``a`` (``v_a = R_a_b @ v_b``). So ``q_ned_frd`` is the attitude of the
  body (FRD) in the world (NED).
* World frames: ``map_ned`` (x North, y East, z Down) and ``map`` (ENU: x East,
  y North, z Up). Body frames: ``base_link_frd`` (x Forward, y Right, z Down) and
  ``base_link`` (FLU: x Forward, y Left, z Up).
* Units: SI (m, s, rad, kg, N).
"""
from __future__ import annotations

import numpy as np

# ---------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------


def check_vector(v, n: int = 3, name: str = 'vector') -> np.ndarray:
    """Return ``v`` as a float array of shape (n,), or raise ValueError."""
    a = np.asarray(v, dtype=float)
    if a.shape != (n,):
        raise ValueError(f'{name} must have shape ({n},), got shape {a.shape}')
    if not np.all(np.isfinite(a)):
        raise ValueError(f'{name} must be finite, got {a}')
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
    a = np.asarray(R, dtype=float)
    if a.shape != (3, 3):
        raise ValueError(f'{name} must have shape (3, 3), got shape {a.shape}')
    if not np.all(np.isfinite(a)):
        raise ValueError(f'{name} must be finite')
    if np.max(np.abs(a @ a.T - np.eye(3))) > tol or abs(np.linalg.det(a) - 1.0) > tol:
        raise ValueError(f'{name} must be orthonormal with det +1')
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
# basic quaternion algebra (Hamilton, scalar first)
# ---------------------------------------------------------------------------


def skew(v) -> np.ndarray:
    """Skew-symmetric matrix [v]x with skew(a) @ b == cross(a, b)."""
    return np.array([[0.0, -v[2], v[1]],
                     [v[2], 0.0, -v[0]],
                     [-v[1], v[0], 0.0]])


def quat_multiply(p, q) -> np.ndarray:
    """Hamilton product p (x) q, both [w, x, y, z]. q_a_c = q_a_b (x) q_b_c."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return np.array([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ])


def quat_conjugate(q) -> np.ndarray:
    """Conjugate (= inverse for unit q): q_b_a from q_a_b."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_normalize(q) -> np.ndarray:
    """q / |q|; raises ValueError for a zero or non-finite quaternion."""
    a = np.asarray(q, dtype=float)
    if a.shape != (4,):
        raise ValueError(f'quaternion must have shape (4,), got shape {a.shape}')
    n = np.sqrt(a @ a)
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f'quaternion [w, x, y, z] of shape (4,) must be finite and non-zero, got {a}')
    return a / n


def quat_to_dcm(q) -> np.ndarray:
    """Unit quaternion q_a_b [w, x, y, z] -> rotation matrix R_a_b (v_a = R_a_b v_b)."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def dcm_to_quat(R) -> np.ndarray:
    """Rotation matrix R_a_b -> unit quaternion q_a_b [w, x, y, z] with w >= 0.

    Shepperd's method: pick the largest of (w, x, y, z) to divide by, so it is
    accurate for every rotation, including 180 deg.
    """
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    k = int(np.argmax([tr, R[0, 0], R[1, 1], R[2, 2]]))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 - R[0, 0] + R[1, 1] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 - R[0, 0] - R[1, 1] + R[2, 2])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.sqrt(q @ q)
    return q if q[0] >= 0.0 else -q


def quat_rotate(q, v) -> np.ndarray:
    """Rotate vector v_b by q_a_b: returns v_a = R(q_a_b) v_b."""
    return quat_to_dcm(q) @ np.asarray(v, dtype=float)


def quat_derivative(q, omega_b) -> np.ndarray:
    """Quaternion kinematics q_dot = 1/2 q (x) [0, omega_b] (doc 004, sec. on
    quaternion propagation; doc 000 quaternion slides), where omega_b is the body
    angular rate expressed in the body (child) frame b of q_a_b."""
    w, x, y, z = q
    p, r_, s = omega_b
    return 0.5 * np.array([
        -x * p - y * r_ - z * s,
        w * p + y * s - z * r_,
        w * r_ - x * s + z * p,
        w * s + x * r_ - y * p,
    ])


def quat_angle_between(q1, q2) -> float:
    """Smallest rotation angle [rad] between two attitudes; handles the double
    cover (q and -q are the same rotation)."""
    d = abs(float(np.dot(q1, q2)))
    return 2.0 * np.arccos(min(1.0, d))

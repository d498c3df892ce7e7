"""Differential flatness of the quadrotor, NED / FRD (pure Python / numpy).

From the flat outputs (position p and its derivatives v, a, j, s in map_ned,
yaw psi with rate and acceleration) compute everything a controller needs to
fly them exactly: collective thrust, attitude R_ned_frd, body rates, angular
acceleration, torques and rotor speeds (through the shared mixer,
``VehicleParams.rotor_speeds_sq_from_wrench``).

Translational dynamics (NED, thrust along -z_FRD, gravity along +z_NED = e3):
    m a = m g e3 - T z_b (+ rotor drag),  z_b = R e3.
Without drag, T z_b = u := -m (a - g e3), so z_b = u / |u| and T = |u|.

Yaw (ZYX Euler convention, the one of doc 000 "Rotations in 3D" and
quad_core.frames.euler_zyx_to_dcm): the heading direction x_c = (cos psi, sin psi, 0)
is the horizontal projection of the body x axis, i.e. x_b lies in the vertical
plane through x_c, x_b ⟂ y_c = (-sin psi, cos psi, 0). So
    x_b = (y_c × z_b) / |y_c × z_b|,  y_b = z_b × x_b,  R = [x_b y_b z_b].
(Mellinger & Kumar's y_b ⟂ x_c would be ZXY yaw instead.) Singular at 90 deg roll.

Rates from jerk: differentiate T z_b = u with ż_b = R (omega × e3) = w_y x_b - w_x y_b:
    Tdot = z_b·u̇,  w_x = -y_b·u̇ / T,  w_y = x_b·u̇ / T;
w_z from differentiating the yaw constraint y_c·x_b = 0:
    -psi_dot (x_c·x_b) + w_z (y_c·y_b) - w_y (y_c·z_b) = 0.
Angular acceleration from snap: R^T ü = Tddot e3 + 2 Tdot (omega × e3) + T (alpha × e3)
+ T omega × (omega × e3) gives alpha_x, alpha_y; alpha_z from the second derivative
of the yaw constraint. Torque tau = J alpha + omega × J omega (minus any drag torque).

Rotor drag (Faessler, Franchi & Scaramuzza 2018), the model of quad_sim.dynamics
(see the VehicleParams docstring): rotor i, speed w_i, air-relative hub velocity
u_i = v_frd + omega × r_i - wind_frd, feels F_i = -w_i D u_i, D = diag(k_d, k_d, k_z),
at the hub r_i. With S = sum w_i and rho = sum w_i r_i:
    sum F_i = -D (S v_rel_frd + omega × rho),  tau_drag = sum r_i × F_i.
Writing D = k_d I + (k_z - k_d) e3 e3^T, the in-plane part is isotropic, so
    T_eff z_b = u := -m (a - g e3) - k_d (S v_rel + R (omega × rho)),
    T = T_eff - (k_z - k_d) e3·(S v_rel_frd + omega × rho),
i.e. Faessler's result that drag tilts the thrust direction (isotropic case: z_b
stays parallel to u). S depends on the rotor speeds, which depend on T and the
torques, so the map is solved by fixed-point iteration on the rotor speeds (it
converges in a few steps: drag is a few per cent of the weight). Rates and
angular acceleration come from the same projection formulas with
u̇ = -m j - k_d (Ṡ v + S a), ü = -m s - k_d (S̈ v + 2 Ṡ a + S j): analytic, with
two approximations, both second order: Ṡ, S̈ are taken from Tdot, Tddot through the
thrust column of the inverse mixer (the torque-rate part would need the 5th/6th
derivative of p and sums to ~0 over the rotors), and the small omega × rho term is
kept only at the current time, not differentiated. Quadratic body drag
(body_drag_frd) is not modelled here (zero for the Crazyflie).

Motor lag: :func:`motor_command_with_lag` gives w_cmd = w + tau w_dot (w_dot by a
central difference along the trajectory), which makes a first-order lag
tau w_dot = w_cmd - w reproduce w exactly.

Implementation (speed): the planner and the controller tests call the map every
control step, so the single-sample path works on Python floats (numpy costs ~1 us
per operation on a 3-vector), and :func:`flat_state_batch` / :func:`flat_to_setpoints`
run the same code on arrays over many samples (a planner horizon). Both are pure
functions of the sample: the drag iteration starts from hover speeds every time
(no warm start from an earlier call), so a setpoint does not depend on what was
computed before it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quad_core.constants import GRAVITY_MPS2
from quad_core.frames import check_vector, dcm_to_quat
from quad_core.types import Setpoint, TrajectorySample
from quad_core.vehicle import VehicleParams

__all__ = ['FlatnessSingularityError', 'FlatState', 'FlatStateBatch', 'flat_state',
           'flat_state_batch', 'flat_to_setpoint', 'flat_to_setpoints',
           'thrust_roll_pitch_from_acceleration', 'motor_command_with_lag',
           'open_loop_commands', 'setpoint_at']


class FlatnessSingularityError(ValueError):
    """The flat outputs have no attitude: zero thrust (free fall) or 90 deg roll
    (the yaw construction is singular). ``kind`` is 'thrust' or 'attitude'."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class FlatState:
    """Full result of the flatness map at one sample (FRD body, NED world, SI).

    R_ned_frd: (3, 3) desired attitude; thrust_n, thrust_rate_nps, thrust_acc_nps2:
    collective rotor thrust T [N] and its first two time derivatives;
    omega_frd_radps, alpha_frd_radps2: (3,) body rates and angular acceleration;
    torque_frd_nm: (3,) torque the rotors must produce [N m] (drag torque removed);
    rotor_speeds_sq: (4,) unclipped squared rotor speeds [(rad/s)^2] (may be < 0);
    rotor_speeds_radps: (4,) sqrt of the clipped squares; rotor_speed_sum_radps:
    S = sum w_i (drag map); iterations: fixed-point iterations used (0 without drag).
    """
    R_ned_frd: np.ndarray
    thrust_n: float
    thrust_rate_nps: float
    thrust_acc_nps2: float
    omega_frd_radps: np.ndarray
    alpha_frd_radps2: np.ndarray
    torque_frd_nm: np.ndarray
    rotor_speeds_sq: np.ndarray
    rotor_speeds_radps: np.ndarray
    rotor_speed_sum_radps: float
    iterations: int

    @property
    def tilt_rad(self) -> float:
        """Angle between body z and NED down [rad]."""
        return float(math.acos(min(1.0, max(-1.0, self.R_ned_frd[2, 2]))))


@dataclass(frozen=True)
class FlatStateBatch:
    """:class:`FlatState` of N samples, stacked: R_ned_frd (N, 3, 3); thrust_n,
    thrust_rate_nps, thrust_acc_nps2, rotor_speed_sum_radps (N,); omega_frd_radps,
    alpha_frd_radps2, torque_frd_nm (N, 3); rotor_speeds_sq, rotor_speeds_radps (N, 4);
    iterations (N,) int. Same frames and units as FlatState; row i equals
    ``flat_state(samples[i], ...)``."""
    R_ned_frd: np.ndarray
    thrust_n: np.ndarray
    thrust_rate_nps: np.ndarray
    thrust_acc_nps2: np.ndarray
    omega_frd_radps: np.ndarray
    alpha_frd_radps2: np.ndarray
    torque_frd_nm: np.ndarray
    rotor_speeds_sq: np.ndarray
    rotor_speeds_radps: np.ndarray
    rotor_speed_sum_radps: np.ndarray
    iterations: np.ndarray

    def __len__(self) -> int:
        return len(self.thrust_n)

    @property
    def tilt_rad(self) -> np.ndarray:
        """(N,) angle between body z and NED down [rad]."""
        return np.arccos(np.clip(self.R_ned_frd[:, 2, 2], -1.0, 1.0))


# ---------------------------------------------------------------------------
# Component-wise algebra, shared by the single-sample and the batch map
# ---------------------------------------------------------------------------
# A 3-vector is a tuple of three components, each either a Python float (one
# sample: no numpy call overhead, ~1 us per op on 3-vectors) or a numpy array of
# shape (N,) (N samples at once). The map below is written once on such tuples;
# per sample both forms do the same IEEE operations in the same order, so a batch
# row equals the single-sample result bit for bit. R_ned_frd is carried as its
# columns (x_b, y_b, z_b): R v = x_b v_0 + y_b v_1 + z_b v_2, R^T v = (x_b·v, y_b·v, z_b·v).

def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    a0, a1, a2 = a
    b0, b1, b2 = b
    return (a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0)


def _cross_z(a, b):
    """e3·(a × b)."""
    return a[0] * b[1] - a[1] * b[0]


def _mat_vec(M, v):
    """M v for a (3, 3) matrix given as row tuples."""
    return (_dot(M[0], v), _dot(M[1], v), _dot(M[2], v))


class _FloatMath:
    """Elementary operations on Python floats; singular samples raise."""
    sqrt = staticmethod(math.sqrt)

    @staticmethod
    def clip0(x):
        return x if x > 0.0 else 0.0

    @staticmethod
    def half_ratio(num, w):
        """num / (2 w) for a spinning rotor (w > 1e-6 rad/s), else 0."""
        return num / (2.0 * w) if w > 1e-6 else 0.0

    @staticmethod
    def check_thrust(T):
        if T < 1e-9:
            raise FlatnessSingularityError(
                'thrust', f'required thrust is ~0 ({T:.3g} N): free fall has no defined attitude')

    @staticmethod
    def check_heading(nx):
        if nx < 1e-6:
            raise FlatnessSingularityError(
                'attitude', 'body z axis is along the heading\'s y axis (90 deg roll): '
                            'ZYX yaw is undefined there')


class _ArrayMath:
    """The same on (N,) arrays; singular samples are flagged in ``bad`` (their
    lanes hold inf/nan, and the caller redoes the batch sample by sample so the
    first one raises exactly as :func:`flat_state` does)."""
    sqrt = staticmethod(np.sqrt)

    def __init__(self, n: int):
        self.bad = np.zeros(n, dtype=bool)

    @staticmethod
    def clip0(x):
        return np.where(x > 0.0, x, 0.0)

    @staticmethod
    def half_ratio(num, w):
        on = w > 1e-6
        return np.where(on, num / (2.0 * np.where(on, w, 1.0)), 0.0)

    def check_thrust(self, T):
        self.bad |= ~(T >= 1e-9)

    def check_heading(self, nx):
        self.bad |= ~(nx >= 1e-6)


_FLOAT = _FloatMath()


class _Vehicle:
    """The vehicle quantities the map uses, as Python floats and tuples."""

    def __init__(self, vehicle: VehicleParams):
        self.m = float(vehicle.mass_kg)
        self.J = tuple(tuple(r) for r in vehicle.inertia_frd_kg_m2.tolist())
        # inverse of the shared mixer (VehicleParams.mixer_inv), rows and thrust column
        self.M_inv = tuple(tuple(r) for r in vehicle.mixer_inv.tolist())
        self.m_inv_thrust = tuple(r[0] for r in self.M_inv)
        self.P = tuple(tuple(r) for r in vehicle.rotor_pos_frd_m.tolist())
        self.k_d, self.k_z = float(vehicle.k_d), float(vehicle.k_z)
        self.hover_radps = float(vehicle.hover_rotor_speed_radps)


# VehicleParams is frozen with read-only arrays, so its derived constants can be
# cached. Keyed by id() with a strong reference kept, so an id is never reused
# while its entry lives; small, cleared when full.
_VEHICLES: dict[int, tuple[VehicleParams, _Vehicle]] = {}


def _vehicle(vehicle: VehicleParams) -> _Vehicle:
    hit = _VEHICLES.get(id(vehicle))
    if hit is not None and hit[0] is vehicle:
        return hit[1]
    c = _Vehicle(vehicle)
    if len(_VEHICLES) >= 16:
        _VEHICLES.clear()
    _VEHICLES[id(vehicle)] = (vehicle, c)
    return c


def _rotor_speeds_sq(c: _Vehicle, T, tau):
    """Squared rotor speeds [(rad/s)^2] for the wrench [T, tau]: the shared inverse
    mixer (VehicleParams.rotor_speeds_sq_from_wrench) applied component-wise."""
    return [r[0] * T + r[1] * tau[0] + r[2] * tau[1] + r[3] * tau[2] for r in c.M_inv]


def _rigid_body_torque(c: _Vehicle, w, al):
    """J alpha + omega × J omega [N m] (FRD)."""
    Ja = _mat_vec(c.J, al)
    wJw = _cross(w, _mat_vec(c.J, w))
    return (Ja[0] + wJw[0], Ja[1] + wJw[1], Ja[2] + wJw[2])


def _attitude(u, du, ddu, cy, sy, dyaw, ddyaw, xm):
    """Attitude, rates, angular acceleration from u = T z_b and its derivatives
    (NED) and yaw (cy, sy = cos, sin psi; its rate and acceleration); see the
    module docstring. Returns R (columns x_b, y_b, z_b), T, Tdot, Tddot, omega, alpha."""
    u0, u1, u2 = u
    T = xm.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    xm.check_thrust(T)
    z = (u0 / T, u1 / T, u2 / T)
    # x_c = (cos psi, sin psi, 0), y_c = (-sin psi, cos psi, 0); x_b = y_c × z_b / |.|
    xb = (cy * z[2], sy * z[2], -sy * z[1] - cy * z[0])
    nx = xm.sqrt(_dot(xb, xb))
    xm.check_heading(nx)
    xb = (xb[0] / nx, xb[1] / nx, xb[2] / nx)
    yb = _cross(z, xb)

    Td = _dot(z, du)
    wx = -_dot(yb, du) / T
    wy = _dot(xb, du) / T
    c_xx = cy * xb[0] + sy * xb[1]          # x_c·x_b
    c_yy = cy * yb[1] - sy * yb[0]          # y_c·y_b
    c_yz = cy * z[1] - sy * z[0]            # y_c·z_b
    # yaw constraint y_c·x_b = 0 differentiated: -psi_dot c_xx + w_z c_yy - w_y c_yz = 0
    wz = (dyaw * c_xx + wy * c_yz) / c_yy

    # v = R^T ü - 2 Tdot (omega × e3) - T omega × (omega × e3), omega × e3 = (w_y, -w_x, 0)
    v0 = _dot(xb, ddu) - 2.0 * Td * wy - T * (wz * wx)
    v1 = _dot(yb, ddu) + 2.0 * Td * wx - T * (wz * wy)
    Tdd = _dot(z, ddu) + T * (wx * wx + wy * wy)
    # ... = T (alpha × e3) + Tddot e3 = (T alpha_y, -T alpha_x, Tddot)
    ay = v0 / T
    ax = -v1 / T
    # Second derivative of the yaw constraint. d/dt x_c = psi_dot y_c,
    # d/dt y_c = -psi_dot x_c; d/dt of x_b, y_b, z_b is R (omega × e_k):
    dxb = (wz * yb[0] - wy * z[0], wz * yb[1] - wy * z[1], wz * yb[2] - wy * z[2])
    dyb = (wx * z[0] - wz * xb[0], wx * z[1] - wz * xb[1], wx * z[2] - wz * xb[2])
    dz = (wy * xb[0] - wx * yb[0], wy * xb[1] - wx * yb[1], wy * xb[2] - wx * yb[2])
    # time derivatives of c_xx, c_yy, c_yz
    d_xx = dyaw * (cy * xb[1] - sy * xb[0]) + (cy * dxb[0] + sy * dxb[1])
    d_yy = -dyaw * (cy * yb[0] + sy * yb[1]) + (cy * dyb[1] - sy * dyb[0])
    d_yz = -dyaw * (cy * z[0] + sy * z[1]) + (cy * dz[1] - sy * dz[0])
    az = (ddyaw * c_xx + dyaw * d_xx - wz * d_yy + ay * c_yz + wy * d_yz) / c_yy
    return (xb, yb, z), T, Td, Tdd, (wx, wy, wz), (ax, ay, az)


def _speed_sum_derivs(c: _Vehicle, speeds, Td, Tdd, xm):
    """dS/dt, d2S/dt2 of S = sum w_i from Tdot, Tddot (thrust column of the inverse
    mixer only; torque rates neglected, see module docstring):
    d(w^2)/dt = 2 w w_dot, d2(w^2)/dt2 = 2 w w_ddot + 2 w_dot^2."""
    Sd = Sdd = 0.0
    for m0, w in zip(c.m_inv_thrust, speeds):
        wd = xm.half_ratio(m0 * Td, w)
        Sd = Sd + wd
        Sdd = Sdd + xm.half_ratio(m0 * Tdd - 2.0 * (wd * wd), w)
    return Sd, Sdd


def _no_drag_map(c: _Vehicle, f0, mj, ms, yaw, xm):
    """Drag-free map: u = -m (a - g e3), u̇ = -m j, ü = -m s. Returns R, T, Tdot,
    Tddot, omega, alpha, tau, w^2, w."""
    R, T, Td, Tdd, w, al = _attitude(f0, mj, ms, *yaw, xm)
    tau = _rigid_body_torque(c, w, al)
    wsq = _rotor_speeds_sq(c, T, tau)
    return R, T, Td, Tdd, w, al, tau, wsq, [xm.sqrt(xm.clip0(x)) for x in wsq]


def _drag_pass(c: _Vehicle, f0, mj, ms, v_rel, a, j, yaw, it, speeds, S, Sd, Sdd, rho, w, R, xm):
    """One fixed-point iteration of the rotor-drag-aware map (module docstring):
    from the rotor speeds w (with S, Sdot, Sddot) and, from the previous pass,
    omega, rho = sum w_i r_i and R, to new rotor speeds. Returns (R, T, Tdot, Tddot,
    omega, alpha, tau, w^2, new w, rho of the input speeds)."""
    kd, kz = c.k_d, c.k_z
    v0, v1, v2 = v_rel
    a0, a1, a2 = a
    j0, j1, j2 = j
    if it == 1:
        e0 = e1 = e2 = 0.0
    else:
        # omega × rho is kept at the current time only (see module docstring).
        wr = _cross(w, rho)
        xb, yb, zb = R
        e0 = xb[0] * wr[0] + yb[0] * wr[1] + zb[0] * wr[2]      # R (omega × rho)
        e1 = xb[1] * wr[0] + yb[1] * wr[1] + zb[1] * wr[2]
        e2 = xb[2] * wr[0] + yb[2] * wr[1] + zb[2] * wr[2]
    # u = -m (a - g e3) - k_d (S v_rel + R (omega × rho)), and its derivatives
    u = (f0[0] - kd * (S * v0 + e0), f0[1] - kd * (S * v1 + e1), f0[2] - kd * (S * v2 + e2))
    du = (mj[0] - kd * (Sd * v0 + S * a0), mj[1] - kd * (Sd * v1 + S * a1),
          mj[2] - kd * (Sd * v2 + S * a2))
    ddu = (ms[0] - kd * (Sdd * v0 + 2.0 * Sd * a0 + S * j0),
           ms[1] - kd * (Sdd * v1 + 2.0 * Sd * a1 + S * j1),
           ms[2] - kd * (Sdd * v2 + 2.0 * Sd * a2 + S * j2))
    R, Te, Ted, Tedd, w, al = _attitude(u, du, ddu, *yaw, xm)
    xb, yb, zb = R
    wx, wy, wz = w
    v_b = (_dot(xb, v_rel), _dot(yb, v_rel), _dot(zb, v_rel))    # R^T v_rel
    a_b = (_dot(xb, a), _dot(yb, a), _dot(zb, a))                # R^T a
    wv = _cross(w, v_b)
    a_b_dot = (a_b[0] - wv[0], a_b[1] - wv[1], a_b[2] - wv[2])    # d/dt (R^T v_rel) in FRD
    # k_z - k_d correction along z_b, and its derivatives (zeta = e3·v_rel_frd)
    zeta, dzeta = v_b[2], a_b_dot[2]
    # second derivative of zeta: e3·d/dt [R^T a - w × v_b]
    ddzeta = _dot(zb, j) - _cross_z(w, a_b) - _cross_z(al, v_b) - _cross_z(w, a_b_dot)
    kk = kz - kd
    # rho = sum w_i r_i, and the rotor drag torque tau_drag = sum r_i × F_i with
    # F_i = -w_i D u_i at the hub r_i, u_i = v_b + omega × r_i (hub velocity, FRD)
    rho0 = rho1 = rho2 = t0 = t1 = t2 = 0.0
    for wi, (rx, ry, rz) in zip(speeds, c.P):
        rho0 = rho0 + wi * rx
        rho1 = rho1 + wi * ry
        rho2 = rho2 + wi * rz
        F0 = -wi * kd * (v_b[0] + (wy * rz - wz * ry))
        F1 = -wi * kd * (v_b[1] + (wz * rx - wx * rz))
        F2 = -wi * kz * (v_b[2] + (wx * ry - wy * rx))
        t0 = t0 + (ry * F2 - rz * F1)
        t1 = t1 + (rz * F0 - rx * F2)
        t2 = t2 + (rx * F1 - ry * F0)
    # T = T_eff - (k_z - k_d) e3·(S v_rel_frd + omega × rho), and its derivatives
    T = Te - kk * (S * zeta + (wx * rho1 - wy * rho0))
    Td = Ted - kk * (Sd * zeta + S * dzeta)
    Tdd = Tedd - kk * (Sdd * zeta + 2.0 * Sd * dzeta + S * ddzeta)
    tau_rb = _rigid_body_torque(c, w, al)
    tau = (tau_rb[0] - t0, tau_rb[1] - t1, tau_rb[2] - t2)      # J alpha + w × J w - tau_drag
    wsq = _rotor_speeds_sq(c, T, tau)
    new = [xm.sqrt(xm.clip0(x)) for x in wsq]
    return R, T, Td, Tdd, w, al, tau, wsq, new, (rho0, rho1, rho2)


# ---------------------------------------------------------------------------
# Single sample
# ---------------------------------------------------------------------------

_F64 = np.dtype(np.float64)
_VEC_FIELDS = ('p_ned_m', 'v_ned_mps', 'a_ned_mps2', 'j_ned_mps3', 's_ned_mps4')
_YAW_FIELDS = ('yaw_rad', 'yaw_rate_radps', 'yaw_acc_radps2')


def _vec3(x, name: str):
    """(x, y, z) floats of a finite 3-vector; ValueError (check_vector) otherwise."""
    # Fast path: the float64 arrays the trajectories produce.
    if type(x) is np.ndarray and x.shape == (3,) and x.dtype is _F64:
        x0, x1, x2 = x.tolist()
        if math.isfinite(x0) and math.isfinite(x1) and math.isfinite(x2):
            return x0, x1, x2
    return tuple(check_vector(x, 3, name).tolist())


def _check_sample(s: TrajectorySample):
    """((p, v, a, j, s), (yaw, yaw rate, yaw acc)) as floats, or ValueError."""
    if not isinstance(s, TrajectorySample):
        raise ValueError(f'sample must be a TrajectorySample, got {type(s).__name__}')
    vecs = tuple(_vec3(getattr(s, k), f'sample.{k}') for k in _VEC_FIELDS)
    yaw = []
    for k in _YAW_FIELDS:
        x = getattr(s, k)
        if not (isinstance(x, (int, float, np.floating)) and math.isfinite(x)):
            raise ValueError(f'sample.{k} must be a finite scalar, got {x!r}')
        yaw.append(float(x))
    return vecs, yaw


def _wind(wind_ned_mps):
    """Constant wind [m/s] (NED) as three floats, or None."""
    if wind_ned_mps is None:
        return None
    return tuple(check_vector(wind_ned_mps, 3, 'wind_ned_mps').tolist())


def _flat_floats(sample, vehicle, drag, gravity_mps2, wind, max_iter, tol):
    """The map on one sample, on floats: (R columns, T, Tdot, Tddot, omega, alpha,
    tau, w^2, w, S, iterations)."""
    (p, v, a, j, s), (yaw, dyaw, ddyaw) = _check_sample(sample)
    c = _vehicle(vehicle)
    m, g = c.m, float(gravity_mps2)
    f0 = (-m * a[0], -m * a[1], -m * (a[2] - g))       # -m (a - g e3)
    mj = (-m * j[0], -m * j[1], -m * j[2])
    ms = (-m * s[0], -m * s[1], -m * s[2])
    yw = (math.cos(yaw), math.sin(yaw), dyaw, ddyaw)

    if not (drag and (c.k_d > 0 or c.k_z > 0)):
        R, T, Td, Tdd, w, al, tau, wsq, speeds = _no_drag_map(c, f0, mj, ms, yw, _FLOAT)
        S = speeds[0] + speeds[1] + speeds[2] + speeds[3]
        return R, T, Td, Tdd, w, al, tau, wsq, speeds, S, 0

    # Fixed point on the rotor speeds, from hover speeds every time: no warm start
    # from an earlier sample, so the result depends on this sample only.
    v_rel = v if wind is None else (v[0] - wind[0], v[1] - wind[1], v[2] - wind[2])
    h = c.hover_radps
    speeds = [h, h, h, h]
    S, Sd, Sdd = h + h + h + h, 0.0, 0.0
    rho = w = R = None
    it = 0
    for it in range(1, max_iter + 1):
        R, T, Td, Tdd, w, al, tau, wsq, new, rho = _drag_pass(
            c, f0, mj, ms, v_rel, a, j, yw, it, speeds, S, Sd, Sdd, rho, w, R, _FLOAT)
        change = max(abs(new[0] - speeds[0]), abs(new[1] - speeds[1]),
                     abs(new[2] - speeds[2]), abs(new[3] - speeds[3]))
        speeds = new
        S = speeds[0] + speeds[1] + speeds[2] + speeds[3]
        Sd, Sdd = _speed_sum_derivs(c, speeds, Td, Tdd, _FLOAT)
        if change <= tol * max(1.0, S):
            break
    return R, T, Td, Tdd, w, al, tau, wsq, speeds, S, it


def _check_iteration(max_iter, tol):
    if not (isinstance(max_iter, int) and max_iter >= 1 and math.isfinite(tol) and tol >= 0):
        raise ValueError(f'need an integer max_iter >= 1 and a finite tol >= 0, '
                         f'got {max_iter!r}, {tol!r}')


def _R_array(R) -> np.ndarray:
    (x0, x1, x2), (y0, y1, y2), (z0, z1, z2) = R
    return np.array([[x0, y0, z0], [x1, y1, z1], [x2, y2, z2]])


def flat_state(sample: TrajectorySample, vehicle: VehicleParams, drag: bool = False,
               gravity_mps2: float = GRAVITY_MPS2, *, wind_ned_mps=None,
               max_iter: int = 50, tol: float = 1e-12) -> FlatState:
    """Flatness map with all intermediate quantities (see :class:`FlatState`).

    drag: account for Faessler rotor drag (vehicle.k_d, vehicle.k_z) at the sample's
      velocity relative to ``wind_ned_mps`` (constant wind, default none).
    max_iter, tol: the drag fixed-point iteration (from hover speeds) stops when the
      rotor speeds change by less than tol * sum(w) (about 7 iterations for 1e-12).
    Raises ValueError for malformed samples and FlatnessSingularityError where the
    attitude is undefined.
    """
    _check_iteration(max_iter, tol)
    R, T, Td, Tdd, w, al, tau, wsq, speeds, S, it = _flat_floats(
        sample, vehicle, drag, gravity_mps2, _wind(wind_ned_mps), max_iter, tol)
    return FlatState(_R_array(R), T, Td, Tdd, np.array(w), np.array(al), np.array(tau),
                     np.array(wsq), np.array(speeds), S, it)


def flat_to_setpoint(sample: TrajectorySample, vehicle: VehicleParams, drag: bool = False,
                     gravity_mps2: float = GRAVITY_MPS2, *, wind_ned_mps=None) -> Setpoint:
    """Differential-flatness map: flat outputs -> Setpoint (attitude q_ned_frd_des
    [w, x, y, z], body rates and angular acceleration in FRD, collective thrust [N]
    along -z_FRD, torque feed-forward [N m], rotor speeds [rad/s]; negative squared
    rotor speeds are clipped to 0). ``drag=True``: rotor-drag-aware map (see module
    docstring). Raises ValueError / FlatnessSingularityError."""
    R, T, _, _, w, al, tau, _, speeds, _, _ = _flat_floats(
        sample, vehicle, drag, gravity_mps2, _wind(wind_ned_mps), 50, 1e-12)
    return Setpoint(flat=sample, q_ned_frd_des=dcm_to_quat(_R_array(R)),
                    omega_frd_des_radps=np.array(w), alpha_frd_des_radps2=np.array(al),
                    thrust_n=T, torque_frd_nm=np.array(tau),
                    rotor_speeds_radps=np.array(speeds))


def setpoint_at(trajectory, t_s: float, vehicle: VehicleParams, drag: bool = False,
                gravity_mps2: float = GRAVITY_MPS2, **kw) -> Setpoint:
    """flat_to_setpoint(trajectory.sample(t_s), ...)."""
    return flat_to_setpoint(trajectory.sample(t_s), vehicle, drag, gravity_mps2, **kw)


# ---------------------------------------------------------------------------
# Many samples at once (numpy over the samples)
# ---------------------------------------------------------------------------

# Below this many samples one numpy pass over them costs more than the float path
# per sample (measured crossover ~15 samples without drag, ~25 with drag).
_BATCH_MIN = 24


def _gather(samples):
    """Flat outputs of a sequence of samples as component arrays: ((p, v, a, j, s)
    as 3-tuples of (N,) arrays, (yaw, rate, acc) lists), or None if any sample is
    not a well-formed TrajectorySample (the caller then takes the single-sample
    path, which raises the precise ValueError)."""
    n = len(samples)
    try:
        if not all(isinstance(s, TrajectorySample) for s in samples):
            return None
        vecs = []
        for k in _VEC_FIELDS:
            A = np.array([getattr(s, k) for s in samples], dtype=float)
            if A.shape != (n, 3) or not np.isfinite(A).all():
                return None
            A = np.ascontiguousarray(A.T)
            vecs.append((A[0], A[1], A[2]))
        yaw = [[getattr(s, k) for s in samples] for k in _YAW_FIELDS]
    except (TypeError, ValueError):
        return None
    for y in yaw:
        for x in y:
            if not (isinstance(x, (int, float, np.floating)) and math.isfinite(x)):
                return None
    return vecs, [[float(x) for x in y] for y in yaw]


def _batch(samples, vehicle, drag, gravity_mps2, wind, max_iter, tol):
    """The map on all samples at once; None if the single-sample path must decide
    (malformed or singular samples). Returns the component arrays like
    :func:`_flat_floats` does floats, with iterations (N,)."""
    got = _gather(samples)
    if got is None:
        return None
    (p, v, a, j, s), (yaw, dyaw, ddyaw) = got
    n = len(samples)
    c = _vehicle(vehicle)
    m, g = c.m, float(gravity_mps2)
    f0 = (-m * a[0], -m * a[1], -m * (a[2] - g))       # -m (a - g e3)
    mj = (-m * j[0], -m * j[1], -m * j[2])
    ms = (-m * s[0], -m * s[1], -m * s[2])
    # math.cos/sin per sample (not np.cos): identical to the single-sample path
    yw = (np.array([math.cos(x) for x in yaw]), np.array([math.sin(x) for x in yaw]),
          np.array(dyaw), np.array(ddyaw))
    xm = _ArrayMath(n)

    with np.errstate(divide='ignore', invalid='ignore'):
        if not (drag and (c.k_d > 0 or c.k_z > 0)):
            R, T, Td, Tdd, w, al, tau, wsq, speeds = _no_drag_map(c, f0, mj, ms, yw, xm)
            if xm.bad.any():
                return None
            S = speeds[0] + speeds[1] + speeds[2] + speeds[3]
            return R, T, Td, Tdd, w, al, tau, wsq, speeds, S, np.zeros(n, dtype=int)

        v_rel = v if wind is None else (v[0] - wind[0], v[1] - wind[1], v[2] - wind[2])
        h = c.hover_radps
        speeds = [np.full(n, h)] * 4
        S, Sd, Sdd = speeds[0] + speeds[1] + speeds[2] + speeds[3], 0.0, 0.0
        rho = w = R = None
        # Every sample stops at its own iteration (as flat_state would): its outputs
        # are recorded then, later passes over it are discarded.
        active = np.ones(n, dtype=bool)
        out = np.empty((30, n))
        iterations = np.zeros(n, dtype=int)
        for it in range(1, max_iter + 1):
            xm.bad[:] = False
            R, T, Td, Tdd, w, al, tau, wsq, new, rho = _drag_pass(
                c, f0, mj, ms, v_rel, a, j, yw, it, speeds, S, Sd, Sdd, rho, w, R, xm)
            if (xm.bad & active).any():
                return None
            change = np.maximum(np.maximum(abs(new[0] - speeds[0]), abs(new[1] - speeds[1])),
                                np.maximum(abs(new[2] - speeds[2]), abs(new[3] - speeds[3])))
            speeds = new
            S = speeds[0] + speeds[1] + speeds[2] + speeds[3]
            Sd, Sdd = _speed_sum_derivs(c, speeds, Td, Tdd, xm)
            stop = active & (change <= tol * np.maximum(1.0, S)) if it < max_iter else active
            if stop.any():
                cur = np.array([*R[0], *R[1], *R[2], T, Td, Tdd, *w, *al, *tau, *wsq, *speeds,
                                S])
                np.copyto(out, cur, where=stop)
                iterations[stop] = it
                active &= ~stop
            if not active.any():
                break
    o = list(out)
    R = (tuple(o[0:3]), tuple(o[3:6]), tuple(o[6:9]))
    return (R, o[9], o[10], o[11], o[12:15], o[15:18], o[18:21], o[21:25], o[25:29], o[29],
            iterations)


def _stack_states(states, n: int) -> FlatStateBatch:
    """FlatStateBatch from a list of FlatState (the sample-by-sample fallback)."""
    def st(name, shape):
        return (np.array([getattr(x, name) for x in states], dtype=float) if states
                else np.zeros((0, *shape)))
    return FlatStateBatch(
        st('R_ned_frd', (3, 3)), st('thrust_n', ()), st('thrust_rate_nps', ()),
        st('thrust_acc_nps2', ()), st('omega_frd_radps', (3,)), st('alpha_frd_radps2', (3,)),
        st('torque_frd_nm', (3,)), st('rotor_speeds_sq', (4,)), st('rotor_speeds_radps', (4,)),
        st('rotor_speed_sum_radps', ()),
        np.array([x.iterations for x in states], dtype=int).reshape(n))


def flat_state_batch(samples, vehicle: VehicleParams, drag: bool = False,
                     gravity_mps2: float = GRAVITY_MPS2, *, wind_ned_mps=None,
                     max_iter: int = 50, tol: float = 1e-12) -> FlatStateBatch:
    """:func:`flat_state` of every sample in ``samples`` (a sequence of
    TrajectorySample, e.g. ``trajectory.sample_many(times_s)``), vectorised over the
    samples: row i equals ``flat_state(samples[i], ...)`` (same operations per
    sample; bit for bit on this machine), each sample with its own drag iterations.
    Cost (2-core dev machine, 250 samples): ~3 us per sample without drag, ~11 us
    with drag (fixed ~0.2 / ~2 ms, so fewer than _BATCH_MIN samples go one by one).
    Malformed or singular samples: the samples are redone one by one, so the first
    bad one raises exactly the error of :func:`flat_state`."""
    _check_iteration(max_iter, tol)
    samples = list(samples)
    n = len(samples)
    wind = _wind(wind_ned_mps)
    r = None if n < _BATCH_MIN else _batch(samples, vehicle, drag, gravity_mps2, wind,
                                           max_iter, tol)
    if r is None:
        return _stack_states([flat_state(s, vehicle, drag, gravity_mps2, wind_ned_mps=wind,
                                         max_iter=max_iter, tol=tol) for s in samples], n)
    R, T, Td, Tdd, w, al, tau, wsq, speeds, S, its = r
    R_arr = np.stack([np.stack(col, axis=1) for col in R], axis=2)     # [n, row, column]
    return FlatStateBatch(R_arr, T, Td, Tdd, np.stack(w, axis=1), np.stack(al, axis=1),
                          np.stack(tau, axis=1), np.stack(wsq, axis=1),
                          np.stack(speeds, axis=1), S, its)


def flat_to_setpoints(samples, vehicle: VehicleParams, drag: bool = False,
                      gravity_mps2: float = GRAVITY_MPS2, *, wind_ned_mps=None) -> list[Setpoint]:
    """:func:`flat_to_setpoint` of every sample in ``samples`` (e.g. a planner
    horizon), vectorised over the samples (:func:`flat_state_batch`); element i
    equals ``flat_to_setpoint(samples[i], ...)``. The Setpoints' vectors are rows of
    one (N, k) array per field. Same errors as flat_to_setpoint, for the first bad
    sample. Cost for a 250-point horizon: ~11 us per point without drag, ~15 us
    with drag (of which ~7 us build the Setpoints and quaternions)."""
    samples = list(samples)
    if len(samples) < _BATCH_MIN:
        return [flat_to_setpoint(s, vehicle, drag, gravity_mps2, wind_ned_mps=wind_ned_mps)
                for s in samples]
    b = flat_state_batch(samples, vehicle, drag, gravity_mps2, wind_ned_mps=wind_ned_mps)
    return [Setpoint(flat=s, q_ned_frd_des=dcm_to_quat(R), omega_frd_des_radps=w,
                     alpha_frd_des_radps2=al, thrust_n=T, torque_frd_nm=tau,
                     rotor_speeds_radps=ws)
            for s, R, w, al, T, tau, ws in zip(samples, b.R_ned_frd, b.omega_frd_radps,
                                               b.alpha_frd_radps2, b.thrust_n.tolist(),
                                               b.torque_frd_nm, b.rotor_speeds_radps)]


# ---------------------------------------------------------------------------
# Motor-lag compensation, open-loop commands, doc 000's flat representation
# ---------------------------------------------------------------------------

def _lag_taus(vehicle: VehicleParams):
    taus = getattr(vehicle, 'motor_time_constants_s', None)
    return taus if taus is not None else (vehicle.motor_tau_s, vehicle.motor_tau_s)


def motor_command_with_lag(trajectory, t_s: float, vehicle: VehicleParams, drag: bool = False,
                           gravity_mps2: float = GRAVITY_MPS2, *, dt_s: float = 1e-3,
                           wind_ned_mps=None) -> np.ndarray:
    """Rotor speed commands [rad/s] that make a first-order motor lag
    (tau w_dot = w_cmd - w) produce the flatness rotor speeds: w_cmd = w + tau w_dot,
    tau = vehicle's spin-up or spin-down constant depending on the sign of w_dot.
    w_dot by a central difference of the flatness speeds over +-dt_s (one-sided at
    the trajectory ends). Not clipped to the speed limits."""
    def speeds(t):
        return flat_state(trajectory.sample(t), vehicle, drag, gravity_mps2,
                          wind_ned_mps=wind_ned_mps).rotor_speeds_radps
    T = trajectory.duration_s
    lo, hi = t_s - dt_s, t_s + dt_s
    if lo < 0.0:
        lo = t_s
    if math.isfinite(T) and hi > T:
        hi = t_s
    w = speeds(t_s)
    wdot = (speeds(hi) - speeds(lo)) / (hi - lo) if hi > lo else np.zeros(4)
    tau_up, tau_down = _lag_taus(vehicle)
    tau = np.where(wdot >= 0.0, tau_up, tau_down)
    return w + tau * wdot


def open_loop_commands(trajectory, vehicle: VehicleParams, dt_s: float,
                       duration_s: float | None = None, drag: bool = False,
                       motor_lag: bool = True, gravity_mps2: float = GRAVITY_MPS2, *,
                       wind_ned_mps=None) -> np.ndarray:
    """Rotor speed commands [rad/s], shape (n, 4), to hold over the steps
    [k dt, (k+1) dt) of a zero-order-hold simulation (n = round(duration / dt);
    default duration: the trajectory's).

    Step k gets the flatness speeds at the step midpoint (second-order accurate
    for a held command) and, with ``motor_lag``, + tau (w((k+1) dt) - w(k dt)) / dt,
    the lag compensation of :func:`motor_command_with_lag` with w_dot over the step.
    """
    T = trajectory.duration_s if duration_s is None else float(duration_s)
    if not (math.isfinite(T) and T > 0 and math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f'need finite duration_s > 0 and dt_s > 0, got {T!r}, {dt_s!r}')
    n = max(1, int(round(T / dt_s)))

    def speeds(times):
        return flat_state_batch([trajectory.sample(t) for t in times], vehicle, drag,
                                gravity_mps2, wind_ned_mps=wind_ned_mps).rotor_speeds_radps
    mid = speeds([(k + 0.5) * dt_s for k in range(n)])
    if not motor_lag:
        return mid
    grid = speeds([k * dt_s for k in range(n + 1)])
    wdot = np.diff(grid, axis=0) / dt_s
    tau_up, tau_down = _lag_taus(vehicle)
    return mid + np.where(wdot >= 0.0, tau_up, tau_down) * wdot


def thrust_roll_pitch_from_acceleration(a_ned_mps2, yaw_rad: float, mass_kg: float,
                                        gravity_mps2: float = GRAVITY_MPS2):
    """Doc 000, "Flat representation - II", rewritten for NED: collective thrust [N],
    reference roll and pitch [rad] (ZYX) from the acceleration and yaw.

    The slides state [x'', y'', z'' + g] = T/m R e3 with a z-up world (thrust along
    +z_b up). In NED gravity is +g e3 and thrust acts along -z_FRD, so
    m a = m g e3 - T R e3, i.e. f := g e3 - a = (T/m) R e3 with the same ZYX column
    R e3 = (cphi stheta cpsi + sphi spsi, cphi stheta spsi - sphi cpsi, cphi ctheta).
    Hence the slide formulas hold with (x'', y'', z'' + g) replaced by
    (-a_x, -a_y, g - a_z):
        T = m |f|,  phi = asin((f_x sin psi - f_y cos psi) / |f|),
        theta = atan2(f_x cos psi + f_y sin psi, f_z)
    (accelerating North pitches the nose down: theta < 0). atan2 instead of the
    slides' arctan keeps the quadrant when f_z <= 0.
    """
    a = check_vector(a_ned_mps2, 3, 'a_ned_mps2')
    f = np.array([0.0, 0.0, gravity_mps2]) - a
    n = float(np.linalg.norm(f))
    if n < 1e-12:
        raise FlatnessSingularityError('thrust', 'zero thrust: roll/pitch undefined')
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    roll = math.asin(max(-1.0, min(1.0, (f[0] * s - f[1] * c) / n)))
    pitch = math.atan2(f[0] * c + f[1] * s, f[2])
    return mass_kg * n, roll, pitch

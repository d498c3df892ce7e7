"""Differential flatness of the quadrotor, NED / FRD (pure numpy).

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
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quad_core.constants import GRAVITY_MPS2
from quad_core.frames import check_vector, dcm_to_quat
from quad_core.types import Setpoint, TrajectorySample
from quad_core.vehicle import VehicleParams

__all__ = ['FlatnessSingularityError', 'FlatState', 'flat_state', 'flat_to_setpoint',
           'thrust_roll_pitch_from_acceleration', 'motor_command_with_lag',
           'open_loop_commands', 'setpoint_at']

_E1 = np.array([1.0, 0.0, 0.0])
_E2 = np.array([0.0, 1.0, 0.0])
_E3 = np.array([0.0, 0.0, 1.0])


def _cross(a, b) -> np.ndarray:
    """a × b for 3-vectors (np.cross is ~10x slower on tiny arrays)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _cross_rows(a, P) -> np.ndarray:
    """a × P[i] for each row of P (n, 3)."""
    out = np.empty_like(P)
    out[:, 0] = a[1] * P[:, 2] - a[2] * P[:, 1]
    out[:, 1] = a[2] * P[:, 0] - a[0] * P[:, 2]
    out[:, 2] = a[0] * P[:, 1] - a[1] * P[:, 0]
    return out


def _cross_rows_rev(F, P) -> np.ndarray:
    """F[i] × P[i] row by row."""
    out = np.empty_like(P)
    out[:, 0] = F[:, 1] * P[:, 2] - F[:, 2] * P[:, 1]
    out[:, 1] = F[:, 2] * P[:, 0] - F[:, 0] * P[:, 2]
    out[:, 2] = F[:, 0] * P[:, 1] - F[:, 1] * P[:, 0]
    return out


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


def _check_sample(s: TrajectorySample):
    if not isinstance(s, TrajectorySample):
        raise ValueError(f'sample must be a TrajectorySample, got {type(s).__name__}')
    vecs = [check_vector(getattr(s, k), 3, f'sample.{k}') for k in
            ('p_ned_m', 'v_ned_mps', 'a_ned_mps2', 'j_ned_mps3', 's_ned_mps4')]
    yaw = []
    for k in ('yaw_rad', 'yaw_rate_radps', 'yaw_acc_radps2'):
        x = getattr(s, k)
        if not (isinstance(x, (int, float, np.floating)) and math.isfinite(x)):
            raise ValueError(f'sample.{k} must be a finite scalar, got {x!r}')
        yaw.append(float(x))
    return vecs, yaw


def _attitude(u, du, ddu, yaw, dyaw, ddyaw):
    """Attitude, rates, angular acceleration from u = T z_b and its derivatives
    (NED) and yaw; see the module docstring. Returns R, T, Tdot, Tddot, omega, alpha."""
    T = float(np.linalg.norm(u))
    if T < 1e-9:
        raise FlatnessSingularityError(
            'thrust', f'required thrust is ~0 ({T:.3g} N): free fall has no defined attitude')
    z = u / T
    cy, sy = math.cos(yaw), math.sin(yaw)
    xc = np.array([cy, sy, 0.0])
    yc = np.array([-sy, cy, 0.0])
    xb = _cross(yc, z)
    nx = float(np.linalg.norm(xb))
    if nx < 1e-6:
        raise FlatnessSingularityError(
            'attitude', 'body z axis is along the heading\'s y axis (90 deg roll): '
                        'ZYX yaw is undefined there')
    xb /= nx
    yb = _cross(z, xb)
    R = np.column_stack([xb, yb, z])

    Td = float(z @ du)
    wx = -float(yb @ du) / T
    wy = float(xb @ du) / T
    c_xx, c_yy, c_yz = float(xc @ xb), float(yc @ yb), float(yc @ z)
    wz = (dyaw * c_xx + wy * c_yz) / c_yy
    w = np.array([wx, wy, wz])

    wxe3 = _cross(w, _E3)
    v = R.T @ ddu - 2.0 * Td * wxe3 - T * _cross(w, wxe3)
    ay = v[0] / T
    ax = -v[1] / T
    Tdd = float(v[2])
    dxc, dyc = dyaw * yc, -dyaw * xc
    dxb, dyb, dz = R @ _cross(w, _E1), R @ _cross(w, _E2), R @ wxe3
    az = (ddyaw * c_xx + dyaw * (dxc @ xb + xc @ dxb) - wz * (dyc @ yb + yc @ dyb)
          + ay * c_yz + wy * (dyc @ z + yc @ dz)) / c_yy
    return R, T, Td, Tdd, w, np.array([ax, ay, float(az)])


def _speed_sum_derivs(vehicle: VehicleParams, w, Td, Tdd):
    """dS/dt, d2S/dt2 of S = sum w_i from Tdot, Tddot (thrust column of the inverse
    mixer only; torque rates neglected, see module docstring)."""
    m0 = vehicle.mixer_inv[:, 0]
    on = w > 1e-6
    du, ddu = m0 * Td, m0 * Tdd
    wd = np.where(on, du / (2.0 * np.where(on, w, 1.0)), 0.0)
    wdd = np.where(on, (ddu - 2.0 * wd ** 2) / (2.0 * np.where(on, w, 1.0)), 0.0)
    return float(wd.sum()), float(wdd.sum())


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
    (p, v, a, j, s), (yaw, dyaw, ddyaw) = _check_sample(sample)
    m = vehicle.mass_kg
    J = vehicle.inertia_frd_kg_m2
    g = float(gravity_mps2)
    f0 = -m * (a - g * _E3)
    wind = np.zeros(3) if wind_ned_mps is None else check_vector(wind_ned_mps, 3, 'wind_ned_mps')
    v_rel = v - wind
    use_drag = drag and (vehicle.k_d > 0 or vehicle.k_z > 0)

    if not use_drag:
        R, T, Td, Tdd, w, al = _attitude(f0, -m * j, -m * s, yaw, dyaw, ddyaw)
        tau = J @ al + _cross(w, J @ w)
        wsq = vehicle.rotor_speeds_sq_from_wrench(np.concatenate([[T], tau]))
        speeds = np.sqrt(np.clip(wsq, 0.0, None))
        return FlatState(R, T, Td, Tdd, w, al, tau, wsq, speeds, float(speeds.sum()), 0)

    kd, kz = vehicle.k_d, vehicle.k_z
    D = np.array([kd, kd, kz])
    P = vehicle.rotor_pos_frd_m
    speeds = np.full(4, vehicle.hover_rotor_speed_radps)
    S, Sd, Sdd = float(speeds.sum()), 0.0, 0.0
    rho = np.zeros(3)
    w = np.zeros(3)
    it = 0
    for it in range(1, max_iter + 1):
        R_prev = None if it == 1 else R
        # omega × rho is kept at the current time only (see module docstring).
        extra = np.zeros(3) if R_prev is None else R_prev @ _cross(w, rho)
        u = f0 - kd * (S * v_rel + extra)
        du = -m * j - kd * (Sd * v_rel + S * a)
        ddu = -m * s - kd * (Sdd * v_rel + 2.0 * Sd * a + S * j)
        R, Te, Ted, Tedd, w, al = _attitude(u, du, ddu, yaw, dyaw, ddyaw)
        v_b = R.T @ v_rel
        a_b_dot = R.T @ a - _cross(w, v_b)              # d/dt (R^T v_rel) in FRD
        # k_z - k_d correction along z_b, and its derivatives (zeta = e3·v_rel_frd)
        zeta, dzeta = v_b[2], a_b_dot[2]
        # second derivative of zeta: d/dt [R^T a - w × v_b]
        ddzeta = float((R.T @ j - _cross(w, R.T @ a) - _cross(al, v_b)
                        - _cross(w, a_b_dot))[2])
        kk = kz - kd
        hub = v_b[None, :] + _cross_rows(w, P)               # hub velocities, FRD (4, 3)
        rho = speeds @ P
        T = Te - kk * (S * zeta + _cross(w, rho)[2])
        Td = Ted - kk * (Sd * zeta + S * dzeta)
        Tdd = Tedd - kk * (Sdd * zeta + 2.0 * Sd * dzeta + S * ddzeta)
        F_i = -speeds[:, None] * D[None, :] * hub
        tau_drag = (-_cross_rows_rev(F_i, P)).sum(axis=0)
        tau = J @ al + _cross(w, J @ w) - tau_drag
        wsq = vehicle.rotor_speeds_sq_from_wrench(np.concatenate([[T], tau]))
        new = np.sqrt(np.clip(wsq, 0.0, None))
        change = float(np.max(np.abs(new - speeds)))
        speeds = new
        S = float(speeds.sum())
        Sd, Sdd = _speed_sum_derivs(vehicle, speeds, Td, Tdd)
        if change <= tol * max(1.0, S):
            break
    return FlatState(R, float(T), float(Td), float(Tdd), w, al, tau, wsq, speeds, S, it)


def flat_to_setpoint(sample: TrajectorySample, vehicle: VehicleParams, drag: bool = False,
                     gravity_mps2: float = GRAVITY_MPS2, *, wind_ned_mps=None) -> Setpoint:
    """Differential-flatness map: flat outputs -> Setpoint (attitude q_ned_frd_des
    [w, x, y, z], body rates and angular acceleration in FRD, collective thrust [N]
    along -z_FRD, torque feed-forward [N m], rotor speeds [rad/s]; negative squared
    rotor speeds are clipped to 0). ``drag=True``: rotor-drag-aware map (see module
    docstring). Raises ValueError / FlatnessSingularityError."""
    fs = flat_state(sample, vehicle, drag, gravity_mps2, wind_ned_mps=wind_ned_mps)
    return Setpoint(flat=sample, q_ned_frd_des=dcm_to_quat(fs.R_ned_frd),
                    omega_frd_des_radps=fs.omega_frd_radps,
                    alpha_frd_des_radps2=fs.alpha_frd_radps2, thrust_n=fs.thrust_n,
                    torque_frd_nm=fs.torque_frd_nm, rotor_speeds_radps=fs.rotor_speeds_radps)


def setpoint_at(trajectory, t_s: float, vehicle: VehicleParams, drag: bool = False,
                gravity_mps2: float = GRAVITY_MPS2, **kw) -> Setpoint:
    """flat_to_setpoint(trajectory.sample(t_s), ...)."""
    return flat_to_setpoint(trajectory.sample(t_s), vehicle, drag, gravity_mps2, **kw)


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
    taus = getattr(vehicle, 'motor_time_constants_s', None)
    tau_up, tau_down = taus if taus is not None else (vehicle.motor_tau_s, vehicle.motor_tau_s)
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

    def speeds(t):
        return flat_state(trajectory.sample(t), vehicle, drag, gravity_mps2,
                          wind_ned_mps=wind_ned_mps).rotor_speeds_radps
    mid = np.array([speeds((k + 0.5) * dt_s) for k in range(n)])
    if not motor_lag:
        return mid
    grid = np.array([speeds(k * dt_s) for k in range(n + 1)])
    wdot = np.diff(grid, axis=0) / dt_s
    taus = getattr(vehicle, 'motor_time_constants_s', None)
    tau_up, tau_down = taus if taus is not None else (vehicle.motor_tau_s, vehicle.motor_tau_s)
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

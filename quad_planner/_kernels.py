"""Per-sample kernels of :mod:`quad_planner.flatness`, :mod:`quad_planner.trajectories`
and :mod:`quad_planner.minsnap` (issue 8: compiled with numba through
:mod:`quad_core.jit`, else plain Python).

The equations, frames and units are those of the module docstrings of
:mod:`quad_planner.flatness` (differential flatness, NED / FRD, Faessler rotor drag),
:mod:`quad_planner.trajectories` (closed-form shapes, smoothstep timing, yaw modes) and
:mod:`quad_planner.minsnap` (piecewise polynomials in normalised time); this module is
only their arithmetic, in the scalar style numba compiles and that also runs as plain
Python: containers are only indexed and ``len``-ed (no numpy calls), so they may be
float64 arrays (compiled) or lists (interpreted). The operation order is that of the
earlier pure-Python / numpy code (numpy's Horner and domain map are spelled out), so
compiled and interpreted results agree bit for bit (fastmath is off in the shim) and
earlier results to the last bit: ``x ** k`` is ``math.pow`` (what Python and numpy
call) except squares, written ``x * x`` (LLVM rewrites a constant pow(x, 2.0) so, and
libm's pow(x, 2.0) is not always the correctly rounded x * x: ~0.1 % of inputs differ
by one ulp); the norm of the quaternion in :func:`_dcm_to_quat` is a plain sum
(numpy's ``q @ q`` goes through BLAS, an FMA chain on this machine); compiled
``math.hypot`` (libm) may differ from CPython's in the last bit (it is only compared
against thresholds).

The entry points have explicit signatures: they compile (or load from numba's disk
cache) at import, and an argument of another type raises TypeError before anything
runs instead of compiling a new specialisation at run time; the callers then check
and convert (raising the error the pure-Python code raised) and call again.
Read-only input arrays are accepted (readonly 'A' layout accepts writable ones too).

Numba's cache is keyed on this file only: after editing a function this module
calls from elsewhere (quad_core.frames.wrap_angle, dcm_rows_to_quat_unnormalized) delete
quad_planner/__pycache__/_kernels.*.nb[ic].

Layouts (indices below): K the flatness vehicle constants (packed once per vehicle by
quad_planner.flatness._vehicle from VehicleParams; the inverse mixer is passed as the
vehicle's own array), O_* one flatness result, TS_* one trajectory sample (the rows
of a (6, 3) buffer), PS_* / LN_* / HV_* the parameters of a shape.
"""
from __future__ import annotations

from math import atan2, cos, hypot, isfinite, pow, sin, sqrt

from quad_core.frames import dcm_rows_to_quat_unnormalized as _shepperd_py
from quad_core.frames import wrap_angle as _wrap
from quad_core.jit import JIT_ENABLED, njit

__all__ = ['JIT_ENABLED', 'flat_map', 'flat_map_batch', 'phase_sample', 'line_sample',
           'hover_sample', 'time_scaled', 'pp_eval', 'pp_eval_times', 'minsnap_sample',
           'follow_velocity_yaw', 'heading_derivs']

#: quad_core.frames.wrap_angle (the one definition), compiled here.
wrap_angle = njit(getattr(_wrap, 'py_func', _wrap))

# -- status codes of the flatness map (inputs are checked in this order) ---------
OK = 0
BAD_SHAPE = 1           # a vector of the sample is not of length 3
NON_FINITE = 2          # a component of the sample is nan or inf
THRUST = 3              # required thrust ~0 (free fall): out[O_T] holds it
HEADING = 4             # body z along the heading's y axis (90 deg roll)

# -- K: flatness vehicle constants -------------------------------------------------
K_M = 0                 # mass [kg]
K_KD = 1                # rotor drag k_d, k_z
K_KZ = 2
K_HOVER = 3             # hover rotor speed [rad/s] (start of the drag iteration)
K_J = 4                 # inertia J_frd [kg m^2], row-major, 9
K_P = 13                # rotor i hub r_i [m] (FRD) at 13 + 3 i
N_K = 25

# -- out: one flatness result --------------------------------------------------------
O_Q = 0                 # q_ned_frd [w, x, y, z] of R (4)
O_W = 4                 # omega_frd [rad/s] (3)
O_AL = 7                # alpha_frd [rad/s^2] (3)
O_TAU = 10              # rotor torque [N m] (3)
O_SPEEDS = 13           # rotor speeds [rad/s] (4)
O_T = 17                # thrust [N], its rate and acceleration
O_TD = 18
O_TDD = 19
O_R = 20                # R_ned_frd, row-major (9)
O_WSQ = 29              # unclipped squared rotor speeds (4)
O_S = 33                # sum of the rotor speeds
O_IT = 34               # drag iterations (0 without drag)
N_OUT = 35

# -- a trajectory sample: rows of a (6, 3) buffer ------------------------------------
TS_P, TS_V, TS_A, TS_J, TS_S = 0, 1, 2, 3, 4     # p, v, a, j, s (NED)
TS_YAW = 5                                       # (yaw [wrapped], rate, acceleration)

# -- shape parameters ---------------------------------------------------------------
YAW_FIXED = 0
YAW_FOLLOW = 1
YAW_SPIN = 2
YAW_POLY = 3            # minimum-snap: yaw from its own polynomial

SHAPE_CIRCLE = 0
SHAPE_FIGURE8 = 1
SHAPE_HELIX = 2

PS_KIND = 0             # SHAPE_*
PS_OMEGA = 1            # phase rate [rad/s], phase0 [rad]
PS_PHASE0 = 2
PS_RAMP = 3             # _Timing ramp_s, duration_s (inf allowed)
PS_DUR = 4
PS_YAW = 5              # YAW_* mode, yaw0 [rad], spin rate [rad/s]
PS_YAW0 = 6
PS_RATE = 7
PS_C = 8                # centre (3)
PS_A = 11               # radius (circle, helix) or a (figure 8)
PS_B = 12               # b (figure 8)
PS_CLIMB = 13           # climb rate [m/s] (helix)
N_PS = 14

LN_T = 0                # duration [s]
LN_YAW = 1              # YAW_FIXED or YAW_SPIN, yaw0, rate
LN_YAW0 = 2
LN_RATE = 3
LN_P0 = 4               # start, end (3 each)
LN_P1 = 7
N_LN = 10

HV_YAW = 0              # YAW_FIXED or YAW_SPIN, yaw0, rate
HV_YAW0 = 1
HV_RATE = 2
HV_RAMP = 3             # _Timing ramp_s, duration_s
HV_DUR = 4
HV_P = 5                # position (3)
N_HV = 8

# smoothstep table rows (quad_planner.trajectories._SIGMA_TABLE): sigma and its
# derivatives 1..6, then int_0^u sigma; coefficients lowest power first, zero-padded
SIG_INT = 7

_RO1 = "Array(float64, 1, 'A', readonly=True)"
_RO2 = "Array(float64, 2, 'A', readonly=True)"
_RO4 = "Array(float64, 4, 'A', readonly=True)"


# ---------------------------------------------------------------------------
# differential flatness (quad_planner.flatness)
# ---------------------------------------------------------------------------

@njit
def _attitude(u0, u1, u2, du0, du1, du2, dd0, dd1, dd2, cy, sy, dyaw, ddyaw):
    """Attitude, rates, angular acceleration from u = T z_b and its derivatives (NED)
    and yaw (cy, sy = cos, sin psi; rate, acceleration). Returns (status, T, x_b, y_b,
    z_b, Tdot, Tddot, omega, alpha) flattened (status THRUST or HEADING: the rest is T
    and zeros)."""
    T = sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    if T < 1e-9:
        return (THRUST, T, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                0.0, 0.0, 0.0, 0.0)
    z0 = u0 / T
    z1 = u1 / T
    z2 = u2 / T
    # x_c = (cos psi, sin psi, 0), y_c = (-sin psi, cos psi, 0); x_b = y_c × z_b / |.|
    x0 = cy * z2
    x1 = sy * z2
    x2 = -sy * z1 - cy * z0
    nx = sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    if nx < 1e-6:
        return (HEADING, T, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                0.0, 0.0, 0.0, 0.0)
    x0 = x0 / nx
    x1 = x1 / nx
    x2 = x2 / nx
    y0 = z1 * x2 - z2 * x1                  # y_b = z_b × x_b
    y1 = z2 * x0 - z0 * x2
    y2 = z0 * x1 - z1 * x0

    Td = z0 * du0 + z1 * du1 + z2 * du2
    wx = -(y0 * du0 + y1 * du1 + y2 * du2) / T
    wy = (x0 * du0 + x1 * du1 + x2 * du2) / T
    c_xx = cy * x0 + sy * x1                # x_c·x_b
    c_yy = cy * y1 - sy * y0                # y_c·y_b
    c_yz = cy * z1 - sy * z0                # y_c·z_b
    # yaw constraint y_c·x_b = 0 differentiated: -psi_dot c_xx + w_z c_yy - w_y c_yz = 0
    wz = (dyaw * c_xx + wy * c_yz) / c_yy

    # v = R^T ü - 2 Tdot (omega × e3) - T omega × (omega × e3), omega × e3 = (w_y, -w_x, 0)
    v0 = (x0 * dd0 + x1 * dd1 + x2 * dd2) - 2.0 * Td * wy - T * (wz * wx)
    v1 = (y0 * dd0 + y1 * dd1 + y2 * dd2) + 2.0 * Td * wx - T * (wz * wy)
    Tdd = (z0 * dd0 + z1 * dd1 + z2 * dd2) + T * (wx * wx + wy * wy)
    # ... = T (alpha × e3) + Tddot e3 = (T alpha_y, -T alpha_x, Tddot)
    ay = v0 / T
    ax = -v1 / T
    # Second derivative of the yaw constraint; d/dt of x_b, y_b, z_b is R (omega × e_k)
    dx0 = wz * y0 - wy * z0
    dx1 = wz * y1 - wy * z1
    dy0 = wx * z0 - wz * x0
    dy1 = wx * z1 - wz * x1
    dz0 = wy * x0 - wx * y0
    dz1 = wy * x1 - wx * y1
    d_xx = dyaw * (cy * x1 - sy * x0) + (cy * dx0 + sy * dx1)
    d_yy = -dyaw * (cy * y0 + sy * y1) + (cy * dy1 - sy * dy0)
    d_yz = -dyaw * (cy * z0 + sy * z1) + (cy * dz1 - sy * dz0)
    az = (ddyaw * c_xx + dyaw * d_xx - wz * d_yy + ay * c_yz + wy * d_yz) / c_yy
    return (OK, T, x0, x1, x2, y0, y1, y2, z0, z1, z2, Td, Tdd, wx, wy, wz, ax, ay, az)


@njit
def _rigid_body_torque(K, wx, wy, wz, ax, ay, az):
    """J alpha + omega × J omega [N m] (FRD)."""
    J = K_J
    Ja0 = K[J] * ax + K[J + 1] * ay + K[J + 2] * az
    Ja1 = K[J + 3] * ax + K[J + 4] * ay + K[J + 5] * az
    Ja2 = K[J + 6] * ax + K[J + 7] * ay + K[J + 8] * az
    Jw0 = K[J] * wx + K[J + 1] * wy + K[J + 2] * wz
    Jw1 = K[J + 3] * wx + K[J + 4] * wy + K[J + 5] * wz
    Jw2 = K[J + 6] * wx + K[J + 7] * wy + K[J + 8] * wz
    return (Ja0 + (wy * Jw2 - wz * Jw1), Ja1 + (wz * Jw0 - wx * Jw2),
            Ja2 + (wx * Jw1 - wy * Jw0))


@njit
def _wsq(Minv, i, T, t0, t1, t2):
    """Squared speed of rotor i for the wrench [T, tau]: row i of the shared inverse
    mixer (VehicleParams.mixer_inv, i.e. rotor_speeds_sq_from_wrench)."""
    r = Minv[i]
    return r[0] * T + r[1] * t0 + r[2] * t1 + r[3] * t2


@njit
def _speed(x):
    """sqrt of a squared rotor speed clipped to >= 0."""
    return sqrt(x if x > 0.0 else 0.0)


@njit
def _half_ratio(num, w):
    """num / (2 w) for a spinning rotor (w > 1e-6 rad/s), else 0."""
    return num / (2.0 * w) if w > 1e-6 else 0.0


@njit
def _speed_sum_derivs(Minv, s0, s1, s2, s3, Td, Tdd):
    """dS/dt, d2S/dt2 of S = sum w_i from Tdot, Tddot (thrust column of the inverse
    mixer only; torque rates neglected, see quad_planner.flatness):
    d(w^2)/dt = 2 w w_dot, d2(w^2)/dt2 = 2 w w_ddot + 2 w_dot^2."""
    Sd = 0.0
    Sdd = 0.0
    for i in range(4):
        w = s0 if i == 0 else (s1 if i == 1 else (s2 if i == 2 else s3))
        m0 = Minv[i][0]
        wd = _half_ratio(m0 * Td, w)
        Sd = Sd + wd
        Sdd = Sdd + _half_ratio(m0 * Tdd - 2.0 * (wd * wd), w)
    return Sd, Sdd


_shepperd = njit(getattr(_shepperd_py, 'py_func', _shepperd_py))


@njit
def _dcm_to_quat(r00, r01, r02, r10, r11, r12, r20, r21, r22):
    """quad_core.frames.dcm_to_quat (Shepperd's method, w >= 0) on the nine entries,
    operation for operation except the norm's sum (see the module docstring)."""
    q0, q1, q2, q3 = _shepperd(r00, r01, r02, r10, r11, r12, r20, r21, r22)
    n = sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    q0, q1, q2, q3 = q0 / n, q1 / n, q2 / n, q3 / n
    if q0 >= 0.0:
        return q0, q1, q2, q3
    return -q0, -q1, -q2, -q3


@njit
def _finite3(x):
    return isfinite(x[0]) and isfinite(x[1]) and isfinite(x[2])


@njit
def _flat(p, v, a, j, s, yaw, dyaw, ddyaw, K, Minv, g, wind, drag, max_iter, tol, out):
    """The flatness map on one sample (quad_planner.flatness module docstring) -> out
    (layout O_*); returns a status code (OK, or the first check that failed)."""
    if len(p) != 3 or len(v) != 3 or len(a) != 3 or len(j) != 3 or len(s) != 3:
        return BAD_SHAPE
    if not (_finite3(p) and _finite3(v) and _finite3(a) and _finite3(j) and _finite3(s)
            and isfinite(yaw) and isfinite(dyaw) and isfinite(ddyaw)):
        return NON_FINITE
    m = K[K_M]
    a0, a1, a2 = a[0], a[1], a[2]
    j0, j1, j2 = j[0], j[1], j[2]
    f0, f1, f2 = -m * a0, -m * a1, -m * (a2 - g)           # -m (a - g e3)
    mj0, mj1, mj2 = -m * j0, -m * j1, -m * j2
    ms0, ms1, ms2 = -m * s[0], -m * s[1], -m * s[2]
    cy = cos(yaw)
    sy = sin(yaw)

    if not drag:
        (st, T, x0, x1, x2, y0, y1, y2, z0, z1, z2, Td, Tdd, wx, wy, wz, ax, ay,
         az) = _attitude(f0, f1, f2, mj0, mj1, mj2, ms0, ms1, ms2, cy, sy, dyaw, ddyaw)
        if st != OK:
            out[O_T] = T
            return st
        t0, t1, t2 = _rigid_body_torque(K, wx, wy, wz, ax, ay, az)
        q0 = _wsq(Minv, 0, T, t0, t1, t2)
        q1 = _wsq(Minv, 1, T, t0, t1, t2)
        q2 = _wsq(Minv, 2, T, t0, t1, t2)
        q3 = _wsq(Minv, 3, T, t0, t1, t2)
        s0, s1, s2, s3 = _speed(q0), _speed(q1), _speed(q2), _speed(q3)
        S = s0 + s1 + s2 + s3
        it = 0
    else:
        kd = K[K_KD]
        kz = K[K_KZ]
        kk = kz - kd
        # air-relative velocity (wind = 0: v - 0.0 is v, bit for bit)
        v0, v1, v2 = v[0] - wind[0], v[1] - wind[1], v[2] - wind[2]
        # Fixed point on the rotor speeds, from hover speeds every time: no warm start
        # from an earlier sample, so the result depends on this sample only.
        h = K[K_HOVER]
        s0 = s1 = s2 = s3 = h
        S = h + h + h + h
        Sd = 0.0
        Sdd = 0.0
        # omega, rho = sum w_i r_i and R of the previous pass (omega × rho is kept at
        # the current time only, see quad_planner.flatness)
        pw0 = pw1 = pw2 = pr0 = pr1 = pr2 = 0.0
        x0 = x1 = x2 = y0 = y1 = y2 = z0 = z1 = z2 = 0.0
        T = Td = Tdd = wx = wy = wz = ax = ay = az = t0 = t1 = t2 = 0.0
        q0 = q1 = q2 = q3 = 0.0
        it = 0
        for it in range(1, max_iter + 1):
            if it == 1:
                e0 = e1 = e2 = 0.0
            else:
                wr0 = pw1 * pr2 - pw2 * pr1                       # omega × rho
                wr1 = pw2 * pr0 - pw0 * pr2
                wr2 = pw0 * pr1 - pw1 * pr0
                e0 = x0 * wr0 + y0 * wr1 + z0 * wr2               # R (omega × rho)
                e1 = x1 * wr0 + y1 * wr1 + z1 * wr2
                e2 = x2 * wr0 + y2 * wr1 + z2 * wr2
            # u = -m (a - g e3) - k_d (S v_rel + R (omega × rho)), and its derivatives
            u0 = f0 - kd * (S * v0 + e0)
            u1 = f1 - kd * (S * v1 + e1)
            u2 = f2 - kd * (S * v2 + e2)
            du0 = mj0 - kd * (Sd * v0 + S * a0)
            du1 = mj1 - kd * (Sd * v1 + S * a1)
            du2 = mj2 - kd * (Sd * v2 + S * a2)
            dd0 = ms0 - kd * (Sdd * v0 + 2.0 * Sd * a0 + S * j0)
            dd1 = ms1 - kd * (Sdd * v1 + 2.0 * Sd * a1 + S * j1)
            dd2 = ms2 - kd * (Sdd * v2 + 2.0 * Sd * a2 + S * j2)
            (st, Te, x0, x1, x2, y0, y1, y2, z0, z1, z2, Ted, Tedd, wx, wy, wz, ax, ay,
             az) = _attitude(u0, u1, u2, du0, du1, du2, dd0, dd1, dd2, cy, sy, dyaw, ddyaw)
            if st != OK:
                out[O_T] = Te
                return st
            vb0 = x0 * v0 + x1 * v1 + x2 * v2                     # R^T v_rel
            vb1 = y0 * v0 + y1 * v1 + y2 * v2
            vb2 = z0 * v0 + z1 * v1 + z2 * v2
            ab0 = x0 * a0 + x1 * a1 + x2 * a2                     # R^T a
            ab1 = y0 * a0 + y1 * a1 + y2 * a2
            ab2 = z0 * a0 + z1 * a1 + z2 * a2
            # d/dt (R^T v_rel) in FRD = R^T a - omega × v_b
            abd0 = ab0 - (wy * vb2 - wz * vb1)
            abd1 = ab1 - (wz * vb0 - wx * vb2)
            abd2 = ab2 - (wx * vb1 - wy * vb0)
            # k_z - k_d correction along z_b, and its derivatives (zeta = e3·v_rel_frd)
            zeta = vb2
            dzeta = abd2
            ddzeta = ((z0 * j0 + z1 * j1 + z2 * j2) - (wx * ab1 - wy * ab0)
                      - (ax * vb1 - ay * vb0) - (wx * abd1 - wy * abd0))
            # rho = sum w_i r_i, and the rotor drag torque tau_drag = sum r_i × F_i with
            # F_i = -w_i D u_i at the hub r_i, u_i = v_b + omega × r_i (FRD)
            rho0 = rho1 = rho2 = d0 = d1 = d2 = 0.0
            for i in range(4):
                wi = s0 if i == 0 else (s1 if i == 1 else (s2 if i == 2 else s3))
                rx = K[K_P + 3 * i]
                ry = K[K_P + 3 * i + 1]
                rz = K[K_P + 3 * i + 2]
                rho0 = rho0 + wi * rx
                rho1 = rho1 + wi * ry
                rho2 = rho2 + wi * rz
                F0 = -wi * kd * (vb0 + (wy * rz - wz * ry))
                F1 = -wi * kd * (vb1 + (wz * rx - wx * rz))
                F2 = -wi * kz * (vb2 + (wx * ry - wy * rx))
                d0 = d0 + (ry * F2 - rz * F1)
                d1 = d1 + (rz * F0 - rx * F2)
                d2 = d2 + (rx * F1 - ry * F0)
            # T = T_eff - (k_z - k_d) e3·(S v_rel_frd + omega × rho), and its derivatives
            T = Te - kk * (S * zeta + (wx * rho1 - wy * rho0))
            Td = Ted - kk * (Sd * zeta + S * dzeta)
            Tdd = Tedd - kk * (Sdd * zeta + 2.0 * Sd * dzeta + S * ddzeta)
            r0, r1, r2 = _rigid_body_torque(K, wx, wy, wz, ax, ay, az)
            t0, t1, t2 = r0 - d0, r1 - d1, r2 - d2       # J alpha + w × J w - tau_drag
            q0 = _wsq(Minv, 0, T, t0, t1, t2)
            q1 = _wsq(Minv, 1, T, t0, t1, t2)
            q2 = _wsq(Minv, 2, T, t0, t1, t2)
            q3 = _wsq(Minv, 3, T, t0, t1, t2)
            n0, n1, n2, n3 = _speed(q0), _speed(q1), _speed(q2), _speed(q3)
            # max(|n_i - s_i|) as Python's max takes it (first maximum)
            change = abs(n0 - s0)
            c = abs(n1 - s1)
            if c > change:
                change = c
            c = abs(n2 - s2)
            if c > change:
                change = c
            c = abs(n3 - s3)
            if c > change:
                change = c
            s0, s1, s2, s3 = n0, n1, n2, n3
            S = s0 + s1 + s2 + s3
            Sd, Sdd = _speed_sum_derivs(Minv, s0, s1, s2, s3, Td, Tdd)
            pw0, pw1, pw2 = wx, wy, wz
            pr0, pr1, pr2 = rho0, rho1, rho2
            if change <= tol * (S if S > 1.0 else 1.0):
                break

    w0, w1, w2, w3 = _dcm_to_quat(x0, y0, z0, x1, y1, z1, x2, y2, z2)
    out[O_Q] = w0
    out[O_Q + 1] = w1
    out[O_Q + 2] = w2
    out[O_Q + 3] = w3
    out[O_W] = wx
    out[O_W + 1] = wy
    out[O_W + 2] = wz
    out[O_AL] = ax
    out[O_AL + 1] = ay
    out[O_AL + 2] = az
    out[O_TAU] = t0
    out[O_TAU + 1] = t1
    out[O_TAU + 2] = t2
    out[O_SPEEDS] = s0
    out[O_SPEEDS + 1] = s1
    out[O_SPEEDS + 2] = s2
    out[O_SPEEDS + 3] = s3
    out[O_T] = T
    out[O_TD] = Td
    out[O_TDD] = Tdd
    out[O_R] = x0                   # R = [x_b y_b z_b] (columns), row-major
    out[O_R + 1] = y0
    out[O_R + 2] = z0
    out[O_R + 3] = x1
    out[O_R + 4] = y1
    out[O_R + 5] = z1
    out[O_R + 6] = x2
    out[O_R + 7] = y2
    out[O_R + 8] = z2
    out[O_WSQ] = q0
    out[O_WSQ + 1] = q1
    out[O_WSQ + 2] = q2
    out[O_WSQ + 3] = q3
    out[O_S] = S
    out[O_IT] = it
    return OK


@njit(signature_or_function=(
    f'int64({_RO1}, {_RO1}, {_RO1}, {_RO1}, {_RO1}, float64, float64, float64, {_RO1}, '
    f'{_RO2}, float64, {_RO1}, boolean, int64, float64, float64[::1])'))
def flat_map(p, v, a, j, s, yaw, dyaw, ddyaw, K, Minv, g, wind, drag, max_iter, tol, out):
    """One sample: p, v, a, j, s (3,) NED and yaw, its rate and acceleration; K the
    vehicle constants (K_*), Minv its inverse mixer (4, 4); g [m/s^2]; wind (3,) NED
    [m/s] (zeros: none); drag: the rotor-drag map (max_iter, tol: its iteration).
    Writes out (N_OUT,); returns OK or the status code of the first failed check."""
    return _flat(p, v, a, j, s, yaw, dyaw, ddyaw, K, Minv, g, wind, drag, max_iter, tol, out)


@njit(signature_or_function=(
    f'int64({_RO2}, {_RO2}, {_RO2}, {_RO2}, {_RO2}, {_RO2}, {_RO1}, {_RO2}, float64, '
    f'{_RO1}, boolean, int64, float64, float64[:, ::1])'))
def flat_map_batch(P, V, A, Jk, S, Y, K, Minv, g, wind, drag, max_iter, tol, out):
    """:func:`flat_map` of N samples: rows of P, V, A, Jk, S (N, 3) and Y (N, 3) (yaw,
    rate, acceleration) -> rows of out (N, N_OUT), the same kernel per row. Returns
    -1, or the index of the first sample whose status is not OK (rows from it on are
    not written)."""
    for i in range(len(P)):
        if _flat(P[i], V[i], A[i], Jk[i], S[i], Y[i][0], Y[i][1], Y[i][2], K, Minv, g,
                 wind, drag, max_iter, tol, out[i]) != OK:
            return i
    return -1


# ---------------------------------------------------------------------------
# trajectories (quad_planner.trajectories)
# ---------------------------------------------------------------------------

@njit
def _ipow(x, k):
    """x ** k for an integer k >= 0: x * x for k = 2 (LLVM turns a constant
    pow(x, 2.0) into x * x, which libm's pow does not always equal; this way compiled
    and interpreted agree), math.pow otherwise (what Python's and numpy's ** call)."""
    return x * x if k == 2 else pow(x, float(k))


@njit
def _poly(SIG, k, x):
    """Row k of the smoothstep table at x, as numpy.polynomial.Polynomial.__call__
    evaluates it: default domain map 0 + 1 x, then Horner from the highest power
    (zero padding at the top leaves the result unchanged)."""
    x = 0.0 + 1.0 * x
    row = SIG[k]
    n = len(row)
    c0 = row[n - 1] + x * 0.0
    for i in range(2, n + 1):
        c0 = row[n - i] + c0 * x
    return c0


@njit
def _ramp_up(SIG, r, t):
    """_Timing._up: g and its derivatives 1..4 on the up-ramp at t (0 <= t <= r)."""
    u = t / r
    return (r * _poly(SIG, SIG_INT, u), _poly(SIG, 0, u), _poly(SIG, 1, u) / r,
            _poly(SIG, 2, u) / (r * r), _poly(SIG, 3, u) / pow(r, 3.0))


@njit
def _timing(SIG, r, T, t):
    """_Timing.g: unit-rate timing g(t) with smooth ramps over r at both ends of a
    finite duration T (inf: none at the end); g and its derivatives 1..4."""
    if 0.0 > t:                                    # t = max(t, 0.0)
        t = 0.0
    end = T - r if r > 0 else T
    if isfinite(T) and t >= T:
        return end, 0.0, 0.0, 0.0, 0.0
    if r > 0 and t < r:
        return _ramp_up(SIG, r, t)
    if r > 0 and isfinite(T) and t > T - r:
        # mirror of the up-ramp: g(t) = g(T) - G_up(T - t)
        g0, g1, g2, g3, g4 = _ramp_up(SIG, r, T - t)
        return end - g0, g1, -g2, g3, -g4
    return t - r / 2.0, 1.0, 0.0, 0.0, 0.0


@njit
def heading_derivs(d10, d11, d20, d21, d30, d31):
    """Heading psi = atan2(d1_y, d1_x) of a curve and its first two derivatives with
    respect to the curve's parameter, from the horizontal parts of the curve's 1st,
    2nd and 3rd derivatives."""
    n = d10 * d21 - d11 * d20
    q = d10 * d10 + d11 * d11
    dn = d10 * d31 - d11 * d30
    dq = 2.0 * (d10 * d20 + d11 * d21)
    return atan2(d11, d10), n / q, (dn * q - n * dq) / (q * q)


@njit
def _put_yaw(out, yaw, rate, acc):
    """The yaw row of a sample buffer (make_sample: the angle wrapped to [-pi, pi))."""
    out[TS_YAW, 0] = wrap_angle(yaw)
    out[TS_YAW, 1] = rate
    out[TS_YAW, 2] = acc


@njit(signature_or_function=f'void({_RO1}, {_RO2}, float64, float64[:, ::1])')
def phase_sample(kp, SIG, t, out):
    """_PhaseShape.sample: a closed-form curve f(theta) (circle, figure 8, helix: kp
    layout PS_*) at theta = phase0 + omega g(t), derivatives by the chain rule (Faa di
    Bruno to order 4) -> out (6, 3) (TS_* rows)."""
    g0, g1, g2, g3, g4 = _timing(SIG, kp[PS_RAMP], kp[PS_DUR], t)
    w = kp[PS_OMEGA]
    th = kp[PS_PHASE0] + w * g0
    t1, t2, t3, t4 = w * g1, w * g2, w * g3, w * g4
    kind = kp[PS_KIND]
    cx, cy, cz = kp[PS_C], kp[PS_C + 1], kp[PS_C + 2]
    # f(theta) and its derivatives 1..4 with respect to theta, (x, y, z) each
    if kind == SHAPE_CIRCLE:
        r, c, s = kp[PS_A], cos(th), sin(th)
        f00, f01, f02 = c * r + cx, s * r + cy, 0.0 * r + cz
        f10, f11, f12 = -s * r, c * r, 0.0 * r
        f20, f21, f22 = -c * r, -s * r, 0.0 * r
        f30, f31, f32 = s * r, -c * r, 0.0 * r
        f40, f41, f42 = c * r, s * r, 0.0 * r
    elif kind == SHAPE_FIGURE8:
        a, b = kp[PS_A], kp[PS_B]
        s1, c1, s2, c2 = sin(th), cos(th), sin(2 * th), cos(2 * th)
        f00, f01, f02 = a * s1 + cx, b * s2 + cy, 0.0 + cz
        f10, f11, f12 = a * c1, 2 * b * c2, 0.0
        f20, f21, f22 = -a * s1, -4 * b * s2, 0.0
        f30, f31, f32 = -a * c1, -8 * b * c2, 0.0
        f40, f41, f42 = a * s1, 16 * b * s2, 0.0
    else:
        r, c, s = kp[PS_A], cos(th), sin(th)
        k = -kp[PS_CLIMB] / w
        f00, f01, f02 = r * c + cx, r * s + cy, k * (th - kp[PS_PHASE0]) + cz
        f10, f11, f12 = -r * s, r * c, k
        f20, f21, f22 = -r * c, -r * s, 0.0
        f30, f31, f32 = r * s, -r * c, 0.0
        f40, f41, f42 = r * c, r * s, 0.0
    t1p2, t1p3, t1p4 = t1 * t1, pow(t1, 3.0), pow(t1, 4.0)
    t2p2 = t2 * t2
    out[TS_P, 0] = f00
    out[TS_P, 1] = f01
    out[TS_P, 2] = f02
    out[TS_V, 0] = f10 * t1
    out[TS_V, 1] = f11 * t1
    out[TS_V, 2] = f12 * t1
    out[TS_A, 0] = f20 * t1p2 + f10 * t2
    out[TS_A, 1] = f21 * t1p2 + f11 * t2
    out[TS_A, 2] = f22 * t1p2 + f12 * t2
    out[TS_J, 0] = f30 * t1p3 + 3.0 * f20 * t1 * t2 + f10 * t3
    out[TS_J, 1] = f31 * t1p3 + 3.0 * f21 * t1 * t2 + f11 * t3
    out[TS_J, 2] = f32 * t1p3 + 3.0 * f22 * t1 * t2 + f12 * t3
    out[TS_S, 0] = (f40 * t1p4 + 6.0 * f30 * t1p2 * t2
                    + f20 * (3.0 * t2p2 + 4.0 * t1 * t3) + f10 * t4)
    out[TS_S, 1] = (f41 * t1p4 + 6.0 * f31 * t1p2 * t2
                    + f21 * (3.0 * t2p2 + 4.0 * t1 * t3) + f11 * t4)
    out[TS_S, 2] = (f42 * t1p4 + 6.0 * f32 * t1p2 * t2
                    + f22 * (3.0 * t2p2 + 4.0 * t1 * t3) + f12 * t4)
    mode = kp[PS_YAW]
    yaw0 = kp[PS_YAW0]
    if mode == YAW_FIXED:
        _put_yaw(out, yaw0, 0.0, 0.0)
    elif mode == YAW_SPIN:
        rate = kp[PS_RATE]
        _put_yaw(out, yaw0 + rate * g0, rate * g1, rate * g2)
    else:
        # Path tangent df/dtheta: defined even at rest, so the heading is smooth
        # through the ramp. Flip it when the phase runs backwards.
        sgn = 1.0 if w >= 0 else -1.0
        psi, h1, h2 = heading_derivs(sgn * f10, sgn * f11, sgn * f20, sgn * f21,
                                     sgn * f30, sgn * f31)
        _put_yaw(out, psi + yaw0, h1 * t1, h2 * t1p2 + h1 * t2)


@njit(signature_or_function=f'void({_RO1}, {_RO2}, float64, float64[:, ::1])')
def line_sample(kp, SIG, t, out):
    """Line.sample: p0 -> p1 with the smoothstep profile over T (kp layout LN_*)
    -> out (6, 3)."""
    T = kp[LN_T]
    u = t / T                                      # u = min(max(t / T, 0.0), 1.0)
    if 0.0 > u:
        u = 0.0
    if 1.0 < u:
        u = 1.0
    s0 = _poly(SIG, 0, u)
    for i in range(3):
        p0 = kp[LN_P0 + i]
        delta = kp[LN_P1 + i] - p0
        out[TS_P, i] = p0 + delta * s0
        for k in range(1, 5):
            out[k, i] = delta * (_poly(SIG, k, u) / _ipow(T, k))
    if kp[LN_YAW] == YAW_SPIN:
        turn = kp[LN_RATE] * T
        _put_yaw(out, kp[LN_YAW0] + turn * s0, turn * _poly(SIG, 1, u) / T,
                 turn * _poly(SIG, 2, u) / (T * T))
    else:
        _put_yaw(out, kp[LN_YAW0], 0.0, 0.0)


@njit(signature_or_function=f'void({_RO1}, {_RO2}, float64, float64[:, ::1])')
def hover_sample(kp, SIG, t, out):
    """Hover.sample: rest at p, yaw fixed or spinning with the _Timing ramps (kp
    layout HV_*) -> out (6, 3)."""
    for k in range(5):
        for i in range(3):
            out[k, i] = kp[HV_P + i] if k == 0 else 0.0
    if kp[HV_YAW] == YAW_SPIN:
        g0, g1, g2, g3, g4 = _timing(SIG, kp[HV_RAMP], kp[HV_DUR], t)
        rate = kp[HV_RATE]
        _put_yaw(out, kp[HV_YAW0] + rate * g0, rate * g1, rate * g2)
    else:
        _put_yaw(out, kp[HV_YAW0], 0.0, 0.0)


@njit(signature_or_function=(f'int64({_RO1}, {_RO1}, {_RO1}, {_RO1}, float64, float64, '
                             f'float64, float64[:, ::1])'))
def time_scaled(v, a, j, s, yaw_rate, yaw_acc, k, out):
    """TimeScaled.sample: rows 1..4 of out = v / k, a / k^2, j / k^3, s / k^4, yaw row
    (unchanged angle left to the caller) rate / k, acc / k^2. Returns BAD_SHAPE if a
    vector is not of length 3, else OK."""
    if len(v) != 3 or len(a) != 3 or len(j) != 3 or len(s) != 3:
        return BAD_SHAPE
    k2, k3, k4 = k * k, pow(k, 3.0), pow(k, 4.0)
    for i in range(3):
        out[TS_V, i] = v[i] / k
        out[TS_A, i] = a[i] / k2
        out[TS_J, i] = j[i] / k3
        out[TS_S, i] = s[i] / k4
    out[TS_YAW, 1] = yaw_rate / k
    out[TS_YAW, 2] = yaw_acc / k2
    return OK


@njit
def _follow_velocity_yaw(d, offset, min_speed):
    """(yaw, rate, acc) along the horizontal velocity (trajectories.follow_velocity_yaw):
    d rows p, v, a, j, s (NED); below min_speed the heading of the first of v, a, j, s
    whose horizontal part is not ~0, rates 0; offset if all vanish."""
    if hypot(d[1][0], d[1][1]) >= min_speed:
        psi, r, acc = heading_derivs(d[1][0], d[1][1], d[2][0], d[2][1], d[3][0], d[3][1])
        return psi + offset, r, acc
    for k in range(1, 5):
        if hypot(d[k][0], d[k][1]) > 1e-9:
            return atan2(d[k][1], d[k][0]) + offset, 0.0, 0.0
    return offset, 0.0, 0.0


@njit(signature_or_function=f'UniTuple(float64, 3)({_RO2}, float64, float64)')
def follow_velocity_yaw(d, offset, min_speed):
    """:func:`_follow_velocity_yaw` for Python callers (d (5, 3))."""
    return _follow_velocity_yaw(d, offset, min_speed)


# ---------------------------------------------------------------------------
# piecewise polynomials (quad_planner.minsnap.PiecewisePolynomial)
# ---------------------------------------------------------------------------
# tab (n, N, n, D): tab[k, i] = the k-th derivative's coefficients of segment i in
# normalised time, highest power first, zero-padded at the top (Horner over the
# padding leaves the result unchanged); breaks (N + 1,), durs (N,).

@njit
def _segment(breaks, n_seg, t):
    """np.searchsorted(breaks, t, side='right') - 1, clipped to [0, n_seg - 1]."""
    lo, hi = 0, len(breaks)
    while lo < hi:
        mid = (lo + hi) // 2
        if breaks[mid] <= t:
            lo = mid + 1
        else:
            hi = mid
    i = lo - 1
    if i > n_seg - 1:
        i = n_seg - 1
    if i < 0:
        i = 0
    return i


@njit
def _pp_at(tab, breaks, durs, t, k, i, d):
    """Dimension d of the k-th time derivative of segment i at t (clamped)."""
    if k >= len(tab):
        return 0.0
    T = durs[i]
    tau = (t - breaks[i]) / T
    rows = tab[k][i]
    o = 0.0
    for r in range(len(rows)):              # Horner
        o = o * tau + rows[r][d]
    return o / _ipow(T, k)


@njit
def _clamp_t(breaks, t):
    """t = min(max(t, 0.0), duration)."""
    if 0.0 > t:
        t = 0.0
    end = breaks[len(breaks) - 1]
    if end < t:
        t = end
    return t


@njit(signature_or_function=(f'void({_RO4}, {_RO1}, {_RO1}, float64, int64, int64, int64, '
                             f'float64[:, ::1])'))
def pp_eval(tab, breaks, durs, t, k0, k1, seg, out):
    """Derivatives k0..k1 at t [s] (clamped to [0, duration]) -> out (k1 - k0 + 1, D);
    seg >= 0 forces the segment (one-sided limits at a breakpoint), -1 looks it up."""
    t = _clamp_t(breaks, t)
    i = _segment(breaks, len(durs), t) if seg < 0 else seg
    for k in range(k0, k1 + 1):
        for d in range(len(tab[0][0][0])):
            out[k - k0, d] = _pp_at(tab, breaks, durs, t, k, i, d)


@njit(signature_or_function=f'void({_RO4}, {_RO1}, {_RO1}, {_RO1}, int64, float64[:, ::1])')
def pp_eval_times(tab, breaks, durs, times, k, out):
    """The k-th derivative at each of times -> out (len(times), D)."""
    for m in range(len(times)):
        t = _clamp_t(breaks, times[m])
        i = _segment(breaks, len(durs), t)
        for d in range(len(tab[0][0][0])):
            out[m, d] = _pp_at(tab, breaks, durs, t, k, i, d)


@njit(signature_or_function=(f'void({_RO4}, {_RO1}, {_RO1}, {_RO4}, {_RO1}, {_RO1}, int64, '
                             f'float64, float64, float64, float64[:, ::1])'))
def minsnap_sample(tab, breaks, durs, ytab, ybreaks, ydurs, yaw_mode, yaw0, min_speed, t,
                   out):
    """MinSnapTrajectory.sample: position derivatives 0..4 of the polynomial at t, yaw
    (YAW_POLY: derivatives 0..2 of the yaw polynomial; YAW_FOLLOW: along the
    horizontal velocity, offset yaw0, min_speed; else fixed at yaw0) -> out (6, 3)."""
    tc = _clamp_t(breaks, t)
    i = _segment(breaks, len(durs), tc)
    for k in range(5):
        for d in range(3):
            out[k, d] = _pp_at(tab, breaks, durs, tc, k, i, d)
    if yaw_mode == YAW_POLY:
        ty = _clamp_t(ybreaks, t)
        iy = _segment(ybreaks, len(ydurs), ty)
        _put_yaw(out, _pp_at(ytab, ybreaks, ydurs, ty, 0, iy, 0),
                 _pp_at(ytab, ybreaks, ydurs, ty, 1, iy, 0),
                 _pp_at(ytab, ybreaks, ydurs, ty, 2, iy, 0))
    elif yaw_mode == YAW_FOLLOW:
        y0, y1, y2 = _follow_velocity_yaw(out, yaw0, min_speed)
        _put_yaw(out, y0, y1, y2)
    else:
        _put_yaw(out, yaw0, 0.0, 0.0)

"""Per-update kernels of :mod:`quad_control.se3` and :mod:`quad_control.allocation`
(issue 8: compiled with numba through :mod:`quad_core.jit`, else plain Python).

The control law, its limits and the allocation priorities are those of the
:mod:`quad_control.se3` and :mod:`quad_control.allocation` module docstrings (Lee,
Leok & McClamroch 2010; Faessler et al. 2018 rotor drag); this module is only their
arithmetic, in the scalar style numba compiles and that also runs as plain Python:
containers are only indexed and ``len``-ed (no numpy calls), so they may be float64
arrays (compiled) or lists (interpreted). The operation order is that of the
earlier pure-Python controller, so compiled, interpreted and earlier results agree
to rounding (fastmath is off in the shim).

The entry points have explicit signatures: they compile (or load from numba's disk
cache) at import, and an argument of another type (a list, an int array, a 2-D
array) raises TypeError before anything runs instead of compiling a new
specialisation at run time; the callers then convert and call again. Read-only
input arrays are accepted (readonly 'A' layout accepts writable ones too).

Numba's cache is keyed on this file only: after editing a function this module
calls from elsewhere (quad_core.frames.quat_to_dcm_rows) delete
quad_control/__pycache__/_kernels.*.nb[ic].

Layouts (indices below): P the controller constants (packed once by
SE3Controller._configure), S its memory between updates, out one update's results
(a fresh buffer per update, read lazily into ControlOutput), A_* one allocation.
"""
from __future__ import annotations

from math import inf, isfinite, sqrt

from quad_core.frames import quat_to_dcm_rows as _q2r
from quad_core.jit import njit

#: Longest time step the integrator and the lag feed-forward accept [s]; a longer
#: gap between calls (a pause) counts as this long, so it cannot kick the output.
DT_MAX_S = 0.05

# Tolerance, relative to w_max^2, under which a bound violation is rounding and not
# saturation (the inverse mixer is exact to ~1e-16 relative).
REL_TOL = 1e-12

# -- P: controller constants -------------------------------------------------
P_M = 0                # nominal mass [kg]
P_MG = 1               # weight m g [N]
P_J = 2                # inertia J_frd [kg m^2], row-major, 9
P_KP = 11              # kp_pos (3)
P_KV = 14              # kv_pos (3)
P_KI = 17              # ki_pos (3)
P_IMAX = 20            # i_max_mps2 (3)
P_IERR = 23            # i_err_max_m
P_KW = 24              # kw (3)
P_KRKW = 27            # -kR / kw (3)
P_TAN_TILT = 30        # tan(tilt_max_rad)
P_TMAX = 31            # thrust_max_frac * max thrust [N]
P_DRAG = 32            # rotor drag diag(k_d, k_d, k_z) (3)
P_HAS_ROTOR_DRAG = 35  # flags: 1.0 on, 0.0 off
P_BODY_DRAG = 36       # body drag c_x, c_y, c_z (3)
P_HAS_BODY_DRAG = 39
P_ROTOR_POS = 40       # rotor i hub r_i [m] (FRD) at 40 + 3 i
P_ROTOR_K = 52         # rotor i [r_i]x D [r_i]x, row-major, at 52 + 9 i
P_TAU_UP = 88          # motor time constants [s]
P_TAU_DOWN = 89
P_WMIN = 90            # rotor speed limits [rad/s]
P_WMAX = 91
P_POS_ERR_MAX = 92
P_A_FB_MAX = 93
P_RATE_MAX = 94
P_LAG_FF = 95          # motor_lag_ff
P_K_MOTOR = 96
P_DRAG_AWARE = 97
P_W2MIN = 98           # squared speed limits [(rad/s)^2]
P_W2MAX = 99
N_P = 100

# -- S: controller memory ------------------------------------------------------
S_Z = 0                # integral term z [m/s^2] (NED) (3)
S_HAS_T = 3            # 1.0 once an update ran (since reset)
S_T = 4                # time of the previous update [s]
S_HAS_WFF = 5          # 1.0 once a feed-forward speed was seen
S_WFF = 6              # previous feed-forward rotor speeds [rad/s] (4)
N_S = 10

# -- out: one update (ControlOutput fields) -------------------------------------
O_T = 0                # t_s
O_RD = 1               # b1, b2, b3 (the columns of R_ned_frd_des), 9
O_WD = 10              # omega_frd_des_radps (3)
O_THRUST = 13          # thrust_n
O_TORQUE = 14          # torque_frd_nm (3)
O_WRENCH = 17          # wrench_achieved (4)
O_FORCE = 21           # force_ned_n (3)
O_EP = 24              # e_p_ned_m (3)
O_EV = 27              # e_v_ned_mps (3)
O_ER = 30              # e_R (3)
O_EW = 33              # e_omega_radps (3)
O_Z = 36               # integral_ned_mps2 (3)
O_WC = 39              # rotor_speeds_alloc_radps (4)
O_U = 43               # rotor_speeds_cmd_radps (4)
O_THRUST_CLAMPED = 47  # flags: 1.0 / 0.0
O_RP_SCALE = 48
O_YAW_SCALE = 49
O_THRUST_LIMITED = 50
O_TILT_LIMITED = 51
O_POS_LIMITED = 52
O_FB_LIMITED = 53
O_RATE_LIMITED = 54
O_LAG_SAT = 55
O_FROZEN = 56
O_COUNTERS = 57        # allocation counters after this update (7)
N_OUT = 64

# -- one allocation (allocate_wrench's out) ---------------------------------------
A_W = 0                # rotor speeds [rad/s] (4)
A_WRENCH = 4           # achieved wrench (4)
A_THRUST_CLAMPED = 8
A_RP_SCALE = 9
A_YAW_SCALE = 10
A_N_NEG = 11
A_N_CLIP = 12
N_A = 13
N_COUNTERS = 7         # AllocationCounters fields, in order

# update() status codes (inputs are checked in this order; nothing changes on error)
OK = 0
BAD_SHAPE = 1
NON_FINITE = 2
ZERO_QUAT = 3

_RO1 = "Array(float64, 1, 'A', readonly=True)"
_RO2 = "Array(float64, 2, 'A', readonly=True)"

quat_to_dcm_rows = njit(getattr(_q2r, 'py_func', _q2r))


@njit
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit
def _mv(A, v0, v1, v2):
    """A v for a 3x3 A given by rows."""
    a, b, c = A
    return (a[0] * v0 + a[1] * v1 + a[2] * v2,
            b[0] * v0 + b[1] * v1 + b[2] * v2,
            c[0] * v0 + c[1] * v1 + c[2] * v2)


@njit
def _mvp(P, i, v0, v1, v2):
    """A v for the row-major 3x3 A at P[i:i + 9]."""
    return (P[i] * v0 + P[i + 1] * v1 + P[i + 2] * v2,
            P[i + 3] * v0 + P[i + 4] * v1 + P[i + 5] * v2,
            P[i + 6] * v0 + P[i + 7] * v1 + P[i + 8] * v2)


# ---------------------------------------------------------------------------
# allocation (quad_control.allocation docstring: thrust, then roll/pitch, then yaw)
# ---------------------------------------------------------------------------

@njit
def _step_limit(s, b, d, lo, hi):
    """min(s, largest step along d from b that stays in [lo, hi])."""
    if d > 0.0:
        lim = (hi - b) / d
    elif d < 0.0:
        lim = (lo - b) / d
    else:
        return s
    return lim if lim < s else s


@njit
def _max_step(b0, b1, b2, b3, d0, d1, d2, d3, lo, hi):
    """Largest s in [0, 1] with lo <= b + s d <= hi elementwise (b assumed inside,
    up to rounding)."""
    s = _step_limit(1.0, b0, d0, lo, hi)
    s = _step_limit(s, b1, d1, lo, hi)
    s = _step_limit(s, b2, d2, lo, hi)
    s = _step_limit(s, b3, d3, lo, hi)
    return max(0.0, s)


@njit
def _n_outside(x0, x1, x2, x3, lo, hi):
    """How many of x0..x3 lie outside [lo, hi]."""
    n = 0
    if x0 < lo or x0 > hi:
        n += 1
    if x1 < lo or x1 > hi:
        n += 1
    if x2 < lo or x2 > hi:
        n += 1
    if x3 < lo or x3 > hi:
        n += 1
    return n


@njit
def _allocate(T, tx, ty, tz, Minv, Mix, lo, hi, out, o_w, o_wa):
    """Rotor speeds for the wrench [T N, tau_frd N m] within squared speed limits
    [lo, hi], with the priorities of quad_control.allocation. Minv / Mix: the
    vehicle's mixer_inv / mixer (quad_core.vehicle, the one definition). Writes the
    speeds to out[o_w:o_w + 4] and the achieved wrench to out[o_wa:o_wa + 4];
    returns (thrust_clamped, rollpitch_scale, yaw_scale, n_negative_sq, n_clipped)."""
    tol = REL_TOL * hi
    # w2 = Minv @ W: the unconstrained inverse
    m0 = Minv[0]
    m1 = Minv[1]
    m2 = Minv[2]
    m3 = Minv[3]
    q0 = m0[0] * T + m0[1] * tx + m0[2] * ty + m0[3] * tz
    q1 = m1[0] * T + m1[1] * tx + m1[2] * ty + m1[3] * tz
    q2 = m2[0] * T + m2[1] * tx + m2[2] * ty + m2[3] * tz
    q3 = m3[0] * T + m3[1] * tx + m3[2] * ty + m3[3] * tz
    q_min = min(min(q0, q1), min(q2, q3))
    q_max = max(max(q0, q1), max(q2, q3))
    # Rounding-level negatives (a rotor exactly at zero) are not counted.
    n_neg = 0
    if q_min < -tol:
        n_neg = _n_outside(q0, q1, q2, q3, -tol, inf)
    thrust_clamped = False
    rp_scale = 1.0
    yaw_scale = 1.0
    if q_min < lo - tol or q_max > hi + tol:
        # 1. Thrust: squared speeds for pure thrust T are T * (thrust column of the
        # inverse mixer); the feasible T is an interval.
        T_lo = -inf
        T_hi = inf
        for i in range(4):
            c = Minv[i][0]
            if c > 0.0:
                T_lo = max(T_lo, lo / c)
                T_hi = min(T_hi, hi / c)
            elif c < 0.0:  # not for real layouts; kept for completeness
                T_lo = max(T_lo, hi / c)
                T_hi = min(T_hi, lo / c)
        if T < T_lo or T > T_hi:
            # Beyond rounding it is a real clamp (flagged); at rounding level only snapped.
            thrust_clamped = T < T_lo - REL_TOL * T_hi or T > T_hi * (1.0 + REL_TOL)
            T = min(max(T, T_lo), T_hi)
        b0 = T * m0[0]
        b1 = T * m1[0]
        b2 = T * m2[0]
        b3 = T * m3[0]
        # 2. Roll/pitch with zero yaw.
        d0 = m0[1] * tx + m0[2] * ty
        d1 = m1[1] * tx + m1[2] * ty
        d2 = m2[1] * tx + m2[2] * ty
        d3 = m3[1] * tx + m3[2] * ty
        rp_scale = _max_step(b0, b1, b2, b3, d0, d1, d2, d3, lo, hi)
        if rp_scale > 1.0 - 1e-12:
            rp_scale = 1.0
        b0 = b0 + rp_scale * d0
        b1 = b1 + rp_scale * d1
        b2 = b2 + rp_scale * d2
        b3 = b3 + rp_scale * d3
        # 3. Yaw gets the remaining room.
        d0 = m0[3] * tz
        d1 = m1[3] * tz
        d2 = m2[3] * tz
        d3 = m3[3] * tz
        yaw_scale = _max_step(b0, b1, b2, b3, d0, d1, d2, d3, lo, hi)
        if yaw_scale > 1.0 - 1e-12:
            yaw_scale = 1.0
        q0 = b0 + yaw_scale * d0
        q1 = b1 + yaw_scale * d1
        q2 = b2 + yaw_scale * d2
        q3 = b3 + yaw_scale * d3
        q_min = min(min(q0, q1), min(q2, q3))
        q_max = max(max(q0, q1), max(q2, q3))
    n_clip = 0
    if q_min < lo or q_max > hi:
        # Rounding at a bound after the box search (or, if the search were wrong, a
        # real violation: counted, never passed to sqrt).
        n_clip = _n_outside(q0, q1, q2, q3, lo - tol, hi + tol)
        q0 = min(max(q0, lo), hi)
        q1 = min(max(q1, lo), hi)
        q2 = min(max(q2, lo), hi)
        q3 = min(max(q3, lo), hi)
    out[o_w] = sqrt(q0)
    out[o_w + 1] = sqrt(q1)
    out[o_w + 2] = sqrt(q2)
    out[o_w + 3] = sqrt(q3)
    for i in range(4):
        r = Mix[i]
        out[o_wa + i] = r[0] * q0 + r[1] * q1 + r[2] * q2 + r[3] * q3
    return thrust_clamped, rp_scale, yaw_scale, n_neg, n_clip


@njit
def _count(cnt, thrust_clamped, rp_scale, yaw_scale, n_neg, n_clip):
    """Add one allocation to the running AllocationCounters (field order)."""
    cnt[0] += 1
    if n_neg:
        cnt[1] += n_neg
        cnt[2] += 1
    cnt[3] += n_clip
    if yaw_scale < 1.0:
        cnt[4] += 1
    if rp_scale < 1.0:
        cnt[5] += 1
    if thrust_clamped:
        cnt[6] += 1


@njit(signature_or_function=f'void({_RO1}, {_RO2}, {_RO2}, float64, float64, float64[::1],'
                            f' int64[::1])')
def allocate_wrench(W, Minv, Mix, lo, hi, out, cnt):
    """One allocation of the finite wrench W (4) into out (layout A_*), counted in cnt."""
    tc, rp, yaw, n_neg, n_clip = _allocate(W[0], W[1], W[2], W[3], Minv, Mix, lo, hi, out,
                                           A_W, A_WRENCH)
    out[A_THRUST_CLAMPED] = 1.0 if tc else 0.0
    out[A_RP_SCALE] = rp
    out[A_YAW_SCALE] = yaw
    out[A_N_NEG] = float(n_neg)
    out[A_N_CLIP] = float(n_clip)
    _count(cnt, tc, rp, yaw, n_neg, n_clip)


# ---------------------------------------------------------------------------
# SE(3) controller (quad_control.se3 docstring)
# ---------------------------------------------------------------------------

@njit
def aero(P, v0, v1, v2, o0, o1, o2, w):
    """Predicted aerodynamic force [N] and moment [N m] in FRD at ground velocity v,
    rates omega and rotor speeds w (SE3Controller.aero_wrench_frd): 6-tuple."""
    # Sums over rotors in closed form (equal to summing H_i and r_i x H_i):
    #   F = -D (W v + omega x s),  M = (sum_i w_i [r_i]x D [r_i]x) omega - s x (D v)
    # with W = sum w_i, s = sum w_i r_i, D = diag(k_d, k_d, k_z).
    F0 = 0.0
    F1 = 0.0
    F2 = 0.0
    M0 = 0.0
    M1 = 0.0
    M2 = 0.0
    if P[P_HAS_ROTOR_DRAG] != 0.0:
        Dx = P[P_DRAG]
        Dy = P[P_DRAG + 1]
        Dz = P[P_DRAG + 2]
        W = w[0] + w[1] + w[2] + w[3]
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for i in range(4):
            j = P_ROTOR_POS + 3 * i
            s0 += w[i] * P[j]
            s1 += w[i] * P[j + 1]
            s2 += w[i] * P[j + 2]
        c0, c1, c2 = _cross(o0, o1, o2, s0, s1, s2)
        F0 = -Dx * (W * v0 + c0)
        F1 = -Dy * (W * v1 + c1)
        F2 = -Dz * (W * v2 + c2)
        sDv0, sDv1, sDv2 = _cross(s0, s1, s2, Dx * v0, Dy * v1, Dz * v2)
        # K = w @ (per-rotor [r_i]x D [r_i]x): 3x3, row-major
        K = P_ROTOR_K
        k0 = w[0] * P[K] + w[1] * P[K + 9] + w[2] * P[K + 18] + w[3] * P[K + 27]
        k1 = w[0] * P[K + 1] + w[1] * P[K + 10] + w[2] * P[K + 19] + w[3] * P[K + 28]
        k2 = w[0] * P[K + 2] + w[1] * P[K + 11] + w[2] * P[K + 20] + w[3] * P[K + 29]
        k3 = w[0] * P[K + 3] + w[1] * P[K + 12] + w[2] * P[K + 21] + w[3] * P[K + 30]
        k4 = w[0] * P[K + 4] + w[1] * P[K + 13] + w[2] * P[K + 22] + w[3] * P[K + 31]
        k5 = w[0] * P[K + 5] + w[1] * P[K + 14] + w[2] * P[K + 23] + w[3] * P[K + 32]
        k6 = w[0] * P[K + 6] + w[1] * P[K + 15] + w[2] * P[K + 24] + w[3] * P[K + 33]
        k7 = w[0] * P[K + 7] + w[1] * P[K + 16] + w[2] * P[K + 25] + w[3] * P[K + 34]
        k8 = w[0] * P[K + 8] + w[1] * P[K + 17] + w[2] * P[K + 26] + w[3] * P[K + 35]
        M0 = k0 * o0 + k1 * o1 + k2 * o2 - sDv0
        M1 = k3 * o0 + k4 * o1 + k5 * o2 - sDv1
        M2 = k6 * o0 + k7 * o1 + k8 * o2 - sDv2
    if P[P_HAS_BODY_DRAG] != 0.0:
        nv = sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        F0 = F0 - nv * P[P_BODY_DRAG] * v0
        F1 = F1 - nv * P[P_BODY_DRAG + 1] * v1
        F2 = F2 - nv * P[P_BODY_DRAG + 2] * v2
    return F0, F1, F2, M0, M1, M2


@njit(signature_or_function=f'void({_RO1}, {_RO1}, {_RO1}, {_RO1}, float64[::1])')
def aero_wrench(P, v, om, w, out):
    """aero() into out[0:6] (F_frd, M_frd), for SE3Controller.aero_wrench_frd."""
    F0, F1, F2, M0, M1, M2 = aero(P, v[0], v[1], v[2], om[0], om[1], om[2], w)
    out[0] = F0
    out[1] = F1
    out[2] = F2
    out[3] = M0
    out[4] = M1
    out[5] = M2


@njit
def _vsum(a):
    # As CPython's sum(list): left to right from 0.
    s = 0.0
    for i in range(len(a)):
        s += a[i]
    return s


@njit(signature_or_function=(
    'int64(float64, float64, ' + ', '.join([_RO1] * 13) + f', {_RO2}, {_RO2}, float64[::1],'
    ' int64[::1], float64[::1])'))
def update(t, T_ff, p, v_b, q, om, w_meas, p_d, v_d, a_d, q_ff, om_d, al_d, w_ff,
           P, Minv, Mix, S, cnt, out):
    """One SE3Controller update: state (p_ned, v_frd, q_ned_frd, omega_frd, rotor
    speeds) and setpoint (flat p, v, a NED; q_ned_frd_des, omega_frd_des,
    alpha_frd_des, rotor speeds; T_ff = thrust_n) at time t -> out (layout O_*),
    memory S and allocation counters cnt updated. Returns a status code (OK, or
    the first check that failed, before anything was changed)."""
    # -- inputs ------------------------------------------------------------
    if (len(p) != 3 or len(v_b) != 3 or len(q) != 4 or len(om) != 3 or len(w_meas) != 4
            or len(p_d) != 3 or len(v_d) != 3 or len(a_d) != 3 or len(q_ff) != 4
            or len(om_d) != 3 or len(al_d) != 3 or len(w_ff) != 4):
        return BAD_SHAPE
    # One finiteness check for all inputs (a NaN or inf anywhere makes the sum
    # non-finite); the caller names the culprit.
    tot = (_vsum(p) + _vsum(v_b) + _vsum(q) + _vsum(om) + _vsum(w_meas) + _vsum(p_d)
           + _vsum(v_d) + _vsum(a_d) + _vsum(q_ff) + _vsum(om_d) + _vsum(al_d)
           + _vsum(w_ff))
    if not isfinite(t + T_ff + tot):
        return NON_FINITE
    nq = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    nqf = sqrt(q_ff[0] * q_ff[0] + q_ff[1] * q_ff[1] + q_ff[2] * q_ff[2] + q_ff[3] * q_ff[3])
    if nq < 1e-6 or nqf < 1e-6:
        return ZERO_QUAT
    R = quat_to_dcm_rows(q[0] / nq, q[1] / nq, q[2] / nq, q[3] / nq)
    Rf = quat_to_dcm_rows(q_ff[0] / nqf, q_ff[1] / nqf, q_ff[2] / nqf, q_ff[3] / nqf)
    m = P[P_M]
    mg = P[P_MG]

    # -- time step --------------------------------------------------------
    dt = 0.0
    if S[S_HAS_T] != 0.0:
        dt = min(t - S[S_T], DT_MAX_S)
        if dt < 0.0:
            dt = 0.0  # time went backwards: no integration, no derivative
    S[S_HAS_T] = 1.0
    S[S_T] = t

    # -- position loop ----------------------------------------------------
    vn0, vn1, vn2 = _mv(R, v_b[0], v_b[1], v_b[2])
    ep0 = p[0] - p_d[0]
    ep1 = p[1] - p_d[1]
    ep2 = p[2] - p_d[2]
    ev0 = vn0 - v_d[0]
    ev1 = vn1 - v_d[1]
    ev2 = vn2 - v_d[2]
    # Large position errors (a 1 m step) are clamped in norm before the P term:
    # the approach speed stays near kp/kv * pos_err_max and the velocity term
    # keeps its full damping, instead of a saturated PD overshooting.
    n_ep = sqrt(ep0 * ep0 + ep1 * ep1 + ep2 * ep2)
    pos_limited = n_ep > P[P_POS_ERR_MAX]
    eps0 = ep0
    eps1 = ep1
    eps2 = ep2
    if pos_limited:
        s = P[P_POS_ERR_MAX] / n_ep
        eps0 = ep0 * s
        eps1 = ep1 * s
        eps2 = ep2 * s
    zo0 = S[S_Z]
    zo1 = S[S_Z + 1]
    zo2 = S[S_Z + 2]
    z0 = zo0
    z1 = zo1
    z2 = zo2
    if dt > 0.0:
        # The integrand is clipped per axis to i_err_max: a constant disturbance
        # leaves a small error, a transient (step, tilt recovery) a large one that
        # must not wind the integrator up.
        ie = P[P_IERR]
        z0 = min(max(zo0 + P[P_KI] * min(max(ep0, -ie), ie) * dt, -P[P_IMAX]), P[P_IMAX])
        z1 = min(max(zo1 + P[P_KI + 1] * min(max(ep1, -ie), ie) * dt, -P[P_IMAX + 1]),
                 P[P_IMAX + 1])
        z2 = min(max(zo2 + P[P_KI + 2] * min(max(ep2, -ie), ie) * dt, -P[P_IMAX + 2]),
                 P[P_IMAX + 2])
    a0 = -P[P_KP] * eps0 - P[P_KV] * ev0
    a1 = -P[P_KP + 1] * eps1 - P[P_KV + 1] * ev1
    a2 = -P[P_KP + 2] * eps2 - P[P_KV + 2] * ev2
    n_pd = sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    fb_limited = n_pd > P[P_A_FB_MAX]
    if fb_limited:
        s = P[P_A_FB_MAX] / n_pd
        a0 = a0 * s
        a1 = a1 * s
        a2 = a2 * s
    afb0 = a0 - z0
    afb1 = a1 - z1
    afb2 = a2 - z2
    has_aero = False
    Ma0 = 0.0
    Ma1 = 0.0
    Ma2 = 0.0
    if P[P_DRAG_AWARE] != 0.0:
        f0 = m * (a_d[0] + afb0)
        f1 = m * (a_d[1] + afb1)
        f2 = m * (a_d[2] + afb2) - mg
        if P[P_HAS_ROTOR_DRAG] != 0.0 or P[P_HAS_BODY_DRAG] != 0.0:
            Fa0, Fa1, Fa2, Ma0, Ma1, Ma2 = aero(P, v_b[0], v_b[1], v_b[2], om[0], om[1], om[2],
                                                w_meas)
            has_aero = True
            Fn0, Fn1, Fn2 = _mv(R, Fa0, Fa1, Fa2)
            f0 = f0 - Fn0
            f1 = f1 - Fn1
            f2 = f2 - Fn2
    else:
        f0 = -T_ff * Rf[0][2] + m * afb0
        f1 = -T_ff * Rf[1][2] + m * afb1
        f2 = -T_ff * Rf[2][2] + m * afb2
    # Tilt limit: keep the vertical component (at least a tenth of the weight
    # upwards: a quadrotor cannot push down), shorten the horizontal one.
    up = -f2
    tilt_limited = False
    if up < 0.1 * mg:
        up = 0.1 * mg
        tilt_limited = True
        f2 = -up
    h_max = up * P[P_TAN_TILT]
    h = sqrt(f0 * f0 + f1 * f1)
    if h > h_max:
        s = h_max / h
        f0 = f0 * s
        f1 = f1 * s
        tilt_limited = True
    nf = sqrt(f0 * f0 + f1 * f1 + f2 * f2)
    b30 = -f0 / nf
    b31 = -f1 / nf
    b32 = -f2 / nf
    T = -(f0 * R[0][2] + f1 * R[1][2] + f2 * R[2][2])
    # The allocator keeps thrust before roll/pitch; leaving a margin below the
    # maximum keeps some attitude authority when the position loop asks a lot
    # (recovering a 60 deg tilt on a T/W 1.7 airframe otherwise flips it over).
    thrust_limited = T > P[P_TMAX]
    if thrust_limited:
        T = P[P_TMAX]

    # -- desired attitude (heading from the planner's b1) ------------------
    b20, b21, b22 = _cross(b30, b31, b32, Rf[0][0], Rf[1][0], Rf[2][0])
    n2 = sqrt(b20 * b20 + b21 * b21 + b22 * b22)
    if n2 < 1e-6:  # planner's b1 along the thrust axis: keep the current heading
        for col in range(2):
            b20, b21, b22 = _cross(b30, b31, b32, R[0][col], R[1][col], R[2][col])
            n2 = sqrt(b20 * b20 + b21 * b21 + b22 * b22)
            if n2 >= 1e-6:
                break
    b20 = b20 / n2
    b21 = b21 / n2
    b22 = b22 / n2
    b10, b11, b12 = _cross(b20, b21, b22, b30, b31, b32)

    # -- attitude loop ------------------------------------------------------
    # A = R^T R_d: A[i][j] = (column i of R) . (column j of R_d = b1, b2, b3).
    r0, r1, r2 = R
    A = ((r0[0] * b10 + r1[0] * b11 + r2[0] * b12,
          r0[0] * b20 + r1[0] * b21 + r2[0] * b22,
          r0[0] * b30 + r1[0] * b31 + r2[0] * b32),
         (r0[1] * b10 + r1[1] * b11 + r2[1] * b12,
          r0[1] * b20 + r1[1] * b21 + r2[1] * b22,
          r0[1] * b30 + r1[1] * b31 + r2[1] * b32),
         (r0[2] * b10 + r1[2] * b11 + r2[2] * b12,
          r0[2] * b20 + r1[2] * b21 + r2[2] * b22,
          r0[2] * b30 + r1[2] * b31 + r2[2] * b32))
    # e_R = 1/2 vee(A^T - A)
    eR0 = 0.5 * (A[1][2] - A[2][1])
    eR1 = 0.5 * (A[2][0] - A[0][2])
    eR2 = 0.5 * (A[0][1] - A[1][0])
    wd0, wd1, wd2 = _mv(A, om_d[0], om_d[1], om_d[2])
    al0, al1, al2 = _mv(A, al_d[0], al_d[1], al_d[2])
    ew0 = om[0] - wd0
    ew1 = om[1] - wd1
    ew2 = om[2] - wd2
    wc0 = P[P_KRKW] * eR0
    wc1 = P[P_KRKW + 1] * eR1
    wc2 = P[P_KRKW + 2] * eR2
    n_corr = sqrt(wc0 * wc0 + wc1 * wc1 + wc2 * wc2)
    rate_limited = n_corr > P[P_RATE_MAX]
    if rate_limited:
        s = P[P_RATE_MAX] / n_corr
        wc0 = wc0 * s
        wc1 = wc1 * s
        wc2 = wc2 * s
    # M = J (kw (w_corr - e_w) - w x w_d + A alpha_d) + w x J w  [- M_aero]
    x0, x1, x2 = _cross(om[0], om[1], om[2], wd0, wd1, wd2)
    acc0 = P[P_KW] * (wc0 - ew0) - x0 + al0
    acc1 = P[P_KW + 1] * (wc1 - ew1) - x1 + al1
    acc2 = P[P_KW + 2] * (wc2 - ew2) - x2 + al2
    Ja0, Ja1, Ja2 = _mvp(P, P_J, acc0, acc1, acc2)
    h0, h1, h2 = _mvp(P, P_J, om[0], om[1], om[2])
    g0, g1, g2 = _cross(om[0], om[1], om[2], h0, h1, h2)
    M0 = Ja0 + g0
    M1 = Ja1 + g1
    M2 = Ja2 + g2
    if has_aero:
        M0 = M0 - Ma0
        M1 = M1 - Ma1
        M2 = M2 - Ma2

    # -- allocation and motor-lag compensation -------------------------------
    tc, rp, yaw, n_neg, n_clip = _allocate(T, M0, M1, M2, Minv, Mix, P[P_W2MIN], P[P_W2MAX],
                                           out, O_WC, O_WRENCH)
    _count(cnt, tc, rp, yaw, n_neg, n_clip)
    ff = P[P_LAG_FF]
    k = P[P_K_MOTOR]
    use_ff = ff > 0.0 and dt > 0.0 and S[S_HAS_WFF] != 0.0
    lag_sat = False
    if use_ff or k > 0.0:
        # Invert w_dot = (u - w) / tau (tau_up or tau_down by the sign of u - w):
        # desired rate = feed-forward rate + tracking of w_c with time constant
        # tau_up / (1 + k_motor).
        tau_up = P[P_TAU_UP]
        gain = (1.0 + k) / tau_up
        w_lo = P[P_WMIN]
        w_hi = P[P_WMAX]
        for i in range(4):
            rate = gain * (out[O_WC + i] - w_meas[i])
            if use_ff:
                rate += ff * (w_ff[i] - S[S_WFF + i]) / dt
            ui = w_meas[i] + (tau_up if rate >= 0.0 else P[P_TAU_DOWN]) * rate
            if ui < w_lo or ui > w_hi:
                # Clip per rotor: every motor still heads for its allocated speed
                # w_c (which carries the thrust > roll/pitch > yaw priorities) as
                # fast as its limits allow. Re-allocating the compensated command
                # instead would let a collective spin-up take the roll/pitch
                # authority.
                ui = min(max(ui, w_lo), w_hi)
                lag_sat = True
            out[O_U + i] = ui
    else:
        for i in range(4):
            out[O_U + i] = out[O_WC + i]
    S[S_HAS_WFF] = 1.0
    for i in range(4):
        S[S_WFF + i] = w_ff[i]

    sat = (tc or thrust_limited or rp < 1.0 or tilt_limited or pos_limited or fb_limited
           or rate_limited or lag_sat)
    frozen = False
    if sat and dt > 0.0:
        # Conditional integration: while saturated only moves that shrink |z| are
        # kept (this step's command already used z; from the next one on it holds).
        if abs(z0) > abs(zo0) and z0 != zo0:
            z0 = zo0
            frozen = True
        if abs(z1) > abs(zo1) and z1 != zo1:
            z1 = zo1
            frozen = True
        if abs(z2) > abs(zo2) and z2 != zo2:
            z2 = zo2
            frozen = True
    S[S_Z] = z0
    S[S_Z + 1] = z1
    S[S_Z + 2] = z2

    out[O_T] = t
    out[O_RD] = b10
    out[O_RD + 1] = b11
    out[O_RD + 2] = b12
    out[O_RD + 3] = b20
    out[O_RD + 4] = b21
    out[O_RD + 5] = b22
    out[O_RD + 6] = b30
    out[O_RD + 7] = b31
    out[O_RD + 8] = b32
    out[O_WD] = wd0
    out[O_WD + 1] = wd1
    out[O_WD + 2] = wd2
    out[O_THRUST] = T
    out[O_TORQUE] = M0
    out[O_TORQUE + 1] = M1
    out[O_TORQUE + 2] = M2
    out[O_FORCE] = f0
    out[O_FORCE + 1] = f1
    out[O_FORCE + 2] = f2
    out[O_EP] = ep0
    out[O_EP + 1] = ep1
    out[O_EP + 2] = ep2
    out[O_EV] = ev0
    out[O_EV + 1] = ev1
    out[O_EV + 2] = ev2
    out[O_ER] = eR0
    out[O_ER + 1] = eR1
    out[O_ER + 2] = eR2
    out[O_EW] = ew0
    out[O_EW + 1] = ew1
    out[O_EW + 2] = ew2
    out[O_Z] = z0
    out[O_Z + 1] = z1
    out[O_Z + 2] = z2
    out[O_THRUST_CLAMPED] = 1.0 if tc else 0.0
    out[O_RP_SCALE] = rp
    out[O_YAW_SCALE] = yaw
    out[O_THRUST_LIMITED] = 1.0 if thrust_limited else 0.0
    out[O_TILT_LIMITED] = 1.0 if tilt_limited else 0.0
    out[O_POS_LIMITED] = 1.0 if pos_limited else 0.0
    out[O_FB_LIMITED] = 1.0 if fb_limited else 0.0
    out[O_RATE_LIMITED] = 1.0 if rate_limited else 0.0
    out[O_LAG_SAT] = 1.0 if lag_sat else 0.0
    out[O_FROZEN] = 1.0 if frozen else 0.0
    for i in range(N_COUNTERS):
        out[O_COUNTERS + i] = float(cnt[i])
    return OK

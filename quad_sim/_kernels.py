"""Per-step kernels of :mod:`quad_sim.dynamics`: the force model and Newton-Euler
derivative (:func:`rhs`), the RK4 step with motor lag and ground contact, for one
vehicle and for N (issue 8: compiled by numba through :mod:`quad_core.jit`, else
plain Python; one right-hand side for the scalar and the batched stepper).

The equations, frames and units are those of the :mod:`quad_sim.dynamics` module
docstring (doc 001 Newton-Euler with the transport theorem, doc 004 quaternion
propagation, doc 000 rotor thrust and torque, Faessler 2018 rotor drag); this module
is only their arithmetic, in the operation order of the closure code it replaced,
so compiled, interpreted and earlier results agree bit for bit (fastmath is off in
the shim, and nothing here is reassociated).

Written in the scalar style numba compiles and that also runs as plain Python: the
containers are only indexed, so they may be tuples (the compiled scalar path: the
cheapest way in and out of compiled code from Python lists), float64 arrays (batch
rows, outputs) or lists (interpreted: CPython floats, faster than numpy scalars).
Two rules keep the compile time down (a few seconds, once; numba caches it on disk):
tuples are indexed with constants only (a loop index compiles to a switch per
access), and the internal functions have no CPython wrapper, so compiled they are
callable from other kernels only; the entry points from Python are
:func:`step_tuple`, :func:`step_batch`, :func:`specific_force` and
:func:`derivative`.

Arguments:
  C: the constants vector of :func:`quad_sim.dynamics._model_constants`, layout K_*.
  s: flat state, 17 floats [p_ned(3), v_frd(3), q_ned_frd(4), omega_frd(3),
     rotor_speeds(4)]; c: 4 commanded rotor speeds [rad/s].
  x: the 10-tuple (vx, vy, vz, qw, qx, qy, qz, ox, oy, oz) of s[3:13], i.e.
     v_frd [m/s], q_ned_frd, omega_frd [rad/s]; W: 4 rotor speeds [rad/s].
  wind: 9 floats, the NED wind [m/s] at the RK4 stage times t, t + dt/2, t + dt.
Step kernels return a contact code (FLIGHT, REST, TOUCHDOWN, CRASH) and write the
new state into ``out`` (and, for a touchdown, the downward speed [m/s] and tilt
[rad] into ``info``).
"""
from __future__ import annotations

import math

import numpy as np

from quad_core.jit import JIT_ENABLED, njit

__all__ = ['JIT_ENABLED', 'step', 'step_tuple', 'step_batch', 'specific_force', 'derivative',
           'FLIGHT', 'REST', 'TOUCHDOWN', 'CRASH', 'N_CONSTANTS']

# Constants vector layout (quad_sim.dynamics._model_constants).
K_INV_M = 0
K_G = 1
K_KF = 2
K_KD = 3
K_KZ = 4
K_ROTOR_DRAG = 5          # flags: 1.0 on, 0.0 off
K_BODY_DRAG = 6
K_CX = 7                  # body drag c_x, c_y, c_z at 7, 8, 9
K_J = 10                  # inertia J_frd, row-major, 9
K_JI = 19                 # its inverse, row-major, 9
K_ROTORS = 28             # per rotor i at 28 + 4 i: r_x, r_y, r_z [m], s_i k_m
K_WMIN = 44
K_WMAX = 45
K_MOTOR_LAG = 46
K_TAU_UP = 47
K_TAU_DOWN = 48
K_GROUND = 49
K_CRASH_SPEED = 50
K_CRASH_TILT = 51
N_CONSTANTS = 52

# Contact codes of a step.
FLIGHT = 0
REST = 1
TOUCHDOWN = 2
CRASH = 3


@njit(no_cpython_wrapper=True)
def rhs(C, x, W, wn, we, wd):
    """-> 16-tuple: the time derivative of (p_ned, v_frd, q_ned_frd, omega_frd) at x
    (13) for rotor speeds W and wind (wn, we, wd) [m/s, NED], then the specific force
    F_frd / m [m/s^2] (3; the accelerometer's reading in flight). F and the moment M
    about the CoM are the non-gravitational ones: thrust, rotor reaction torques,
    rotor drag, body drag (equations: quad_sim.dynamics module docstring). The one
    force model: the RK4 step and the accelerometer both use it."""
    vx, vy, vz, qw, qx, qy, qz, ox, oy, oz = x
    # R_ned_frd of q / |q| (homogeneous form: a rotation even for the slightly
    # non-unit q of the RK4 stages; for the unit formula see
    # quad_core.frames.quat_to_dcm_rows).
    s = 2.0 / (qw * qw + qx * qx + qy * qy + qz * qz)
    xx = qx * qx * s
    yy = qy * qy * s
    zz = qz * qz * s
    xy = qx * qy * s
    xz = qx * qz * s
    yz = qy * qz * s
    wx = qw * qx * s
    wy = qw * qy * s
    wz = qw * qz * s
    r00 = 1.0 - (yy + zz)
    r01 = xy - wz
    r02 = xz + wy
    r10 = xy + wz
    r11 = 1.0 - (xx + zz)
    r12 = yz - wx
    r20 = xz - wy
    r21 = yz + wx
    r22 = 1.0 - (xx + yy)
    # Air-relative velocity in FRD: v - R^T wind.
    ax = vx - (r00 * wn + r10 * we + r20 * wd)
    ay = vy - (r01 * wn + r11 * we + r21 * wd)
    az = vz - (r02 * wn + r12 * we + r22 * wd)
    kf = C[K_KF]
    kd = C[K_KD]
    kz = C[K_KZ]
    rotor_drag = C[K_ROTOR_DRAG] != 0.0
    Fx = 0.0
    Fy = 0.0
    Fz = 0.0
    Mx = 0.0
    My = 0.0
    Mz = 0.0
    for i in range(4):
        j = K_ROTORS + 4 * i
        rx = C[j]
        ry = C[j + 1]
        rz = C[j + 2]
        skm = C[j + 3]
        w = W[i]
        w2 = w * w
        f = kf * w2
        # thrust (0, 0, -f) at r: moment r x (0, 0, -f) = (-ry f, rx f, 0)
        Fz -= f
        Mx -= ry * f
        My += rx * f
        Mz += skm * w2
        if rotor_drag:
            # hub air velocity u = v_rel + omega x r; H = -w diag(kd, kd, kz) u
            hx = -w * kd * (ax + (oy * rz - oz * ry))
            hy = -w * kd * (ay + (oz * rx - ox * rz))
            hz = -w * kz * (az + (ox * ry - oy * rx))
            Fx += hx
            Fy += hy
            Fz += hz
            Mx += ry * hz - rz * hy
            My += rz * hx - rx * hz
            Mz += rx * hy - ry * hx
    if C[K_BODY_DRAG] != 0.0:
        n = math.sqrt(ax * ax + ay * ay + az * az)
        Fx -= n * C[K_CX] * ax
        Fy -= n * C[K_CX + 1] * ay
        Fz -= n * C[K_CX + 2] * az
    inv_m = C[K_INV_M]
    g = C[K_G]
    # Newton (transport theorem; doc 001, doc 004): v_dot = F/m + R^T g - omega x v
    dvx = Fx * inv_m + g * r20 - (oy * vz - oz * vy)
    dvy = Fy * inv_m + g * r21 - (oz * vx - ox * vz)
    dvz = Fz * inv_m + g * r22 - (ox * vy - oy * vx)
    # Euler (doc 001, doc 004): J omega_dot = M - omega x J omega
    hx = C[K_J] * ox + C[K_J + 1] * oy + C[K_J + 2] * oz
    hy = C[K_J + 3] * ox + C[K_J + 4] * oy + C[K_J + 5] * oz
    hz = C[K_J + 6] * ox + C[K_J + 7] * oy + C[K_J + 8] * oz
    tx = Mx - (oy * hz - oz * hy)
    ty = My - (oz * hx - ox * hz)
    tz = Mz - (ox * hy - oy * hx)
    # p_dot = R v (doc 001); q_dot = 1/2 q (x) [0, omega] (doc 004,
    # quad_core.frames.quat_derivative, tested equal to it).
    return (r00 * vx + r01 * vy + r02 * vz,
            r10 * vx + r11 * vy + r12 * vz,
            r20 * vx + r21 * vy + r22 * vz,
            dvx, dvy, dvz,
            0.5 * (-qx * ox - qy * oy - qz * oz),
            0.5 * (qw * ox + qy * oz - qz * oy),
            0.5 * (qw * oy - qx * oz + qz * ox),
            0.5 * (qw * oz + qx * oy - qy * ox),
            C[K_JI] * tx + C[K_JI + 1] * ty + C[K_JI + 2] * tz,
            C[K_JI + 3] * tx + C[K_JI + 4] * ty + C[K_JI + 5] * tz,
            C[K_JI + 6] * tx + C[K_JI + 7] * ty + C[K_JI + 8] * tz,
            Fx * inv_m, Fy * inv_m, Fz * inv_m)


@njit(no_cpython_wrapper=True)
def _stage(s, k, h):
    """x of the RK4 stage state s + h k (only v, q, omega: the rhs ignores p)."""
    return (s[3] + h * k[3], s[4] + h * k[4], s[5] + h * k[5], s[6] + h * k[6],
            s[7] + h * k[7], s[8] + h * k[8], s[9] + h * k[9], s[10] + h * k[10],
            s[11] + h * k[11], s[12] + h * k[12])


@njit(no_cpython_wrapper=True)
def _clamp(C, c):
    """Commanded rotor speeds clamped to [rotor_speed_min, rotor_speed_max]."""
    lo = C[K_WMIN]
    hi = C[K_WMAX]
    c0 = lo if c[0] < lo else hi if c[0] > hi else c[0]
    c1 = lo if c[1] < lo else hi if c[1] > hi else c[1]
    c2 = lo if c[2] < lo else hi if c[2] > hi else c[2]
    c3 = lo if c[3] < lo else hi if c[3] > hi else c[3]
    return c0, c1, c2, c3


@njit(no_cpython_wrapper=True)
def _third_row(s):
    """Third row of R_ned_frd (body components of NED down) of the unit q in
    s[6:10] (the unit formula of quad_core.frames.quat_to_dcm_rows)."""
    w = s[6]
    x = s[7]
    y = s[8]
    z = s[9]
    return 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)


@njit(no_cpython_wrapper=True)
def resting(s, k):
    """Contact rest test (state on or below the plane): not moving up, and the
    non-ground forces do not accelerate it up, for the derivative k of s.
    d/dt (R v)_z = (R (v_dot + omega x v))_z."""
    r20, r21, r22 = _third_row(s)
    vx = s[3]
    vy = s[4]
    vz = s[5]
    ox = s[10]
    oy = s[11]
    oz = s[12]
    v_down = r20 * vx + r21 * vy + r22 * vz
    a_down = (r20 * (k[3] + (oy * vz - oz * vy)) + r21 * (k[4] + (oz * vx - ox * vz))
              + r22 * (k[5] + (ox * vy - oy * vx)))
    return v_down >= 0.0 and a_down >= 0.0


@njit(no_cpython_wrapper=True)
def _lag(c, w, f_up, f_down):
    """Closed-form first-order lag from w towards the held command c over a time
    with decay factor f_up (spinning up) or f_down: c + (w - c) f."""
    e = w - c
    if c >= w:
        return c + e * f_up
    return c + e * f_down


@njit(no_cpython_wrapper=True)
def _lag_rate(C, c, w):
    """Motor lag: rotor acceleration (c - w) / tau [rad/s^2] towards the command c."""
    return (c - w) / (C[K_TAU_UP] if c >= w else C[K_TAU_DOWN])


@njit(no_cpython_wrapper=True)
def _touchdown(C, n, info):
    """End-of-step state n below the plane: clamp to it, stop, level (keep the yaw)
    unless it is a crash; downward speed [m/s] and tilt [rad] into info."""
    r20, r21, r22 = _third_row(n)
    v_down = r20 * n[3] + r21 * n[4] + r22 * n[5]
    tilt = math.acos(max(-1.0, min(1.0, r22)))
    crash = v_down > C[K_CRASH_SPEED] or tilt > C[K_CRASH_TILT]
    if not crash:
        # Level attitude with the heading of q: yaw = atan2(R10, R00), then
        # quad_core.frames.yaw_to_quat (unit formulas of quat_to_dcm_rows).
        w = n[6]
        x = n[7]
        y = n[8]
        z = n[9]
        h = 0.5 * math.atan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z))
        n[6] = math.cos(h)
        n[7] = 0.0
        n[8] = 0.0
        n[9] = math.sin(h)
    n[2] = 0.0
    for i in range(3, 6):
        n[i] = 0.0
    for i in range(10, 13):
        n[i] = 0.0
    info[0] = v_down
    info[1] = tilt
    return CRASH if crash else TOUCHDOWN


@njit(no_cpython_wrapper=True)
def step(C, s, c, dt, wind, out, info):
    """One RK4 step of dt [s] from the flat state s with the command c (4 rotor
    speeds [rad/s], clamped, held over the step) -> contact code; the new flat
    state goes to out (never s itself). Ground handling: module docstring of
    quad_sim.dynamics (rest test at the start of the step, touchdown at its end)."""
    c0, c1, c2, c3 = _clamp(C, c)
    if C[K_MOTOR_LAG] != 0.0:
        # exp(-dt / (2 tau)) and its square exp(-dt / tau): the speeds at the middle
        # and the end of the step; RK4 sees them as a known input.
        uh = math.exp(-0.5 * dt / C[K_TAU_UP])
        dh = math.exp(-0.5 * dt / C[K_TAU_DOWN])
        uf = uh * uh
        df = dh * dh
        W0 = (s[13], s[14], s[15], s[16])
        Wm = (_lag(c0, s[13], uh, dh), _lag(c1, s[14], uh, dh),
              _lag(c2, s[15], uh, dh), _lag(c3, s[16], uh, dh))
        W1 = (_lag(c0, s[13], uf, df), _lag(c1, s[14], uf, df),
              _lag(c2, s[15], uf, df), _lag(c3, s[16], uf, df))
    else:
        W0 = (c0, c1, c2, c3)
        Wm = W0
        W1 = W0
    h2 = 0.5 * dt
    k1 = rhs(C, (s[3], s[4], s[5], s[6], s[7], s[8], s[9], s[10], s[11], s[12]),
              W0, wind[0], wind[1], wind[2])
    ground = C[K_GROUND] != 0.0
    if ground and s[2] >= 0.0 and resting(s, k1):
        out[0] = s[0]
        out[1] = s[1]
        for i in range(2, 6):
            out[i] = 0.0
        out[6] = s[6]
        out[7] = s[7]
        out[8] = s[8]
        out[9] = s[9]
        for i in range(10, 13):
            out[i] = 0.0
        out[13] = W1[0]
        out[14] = W1[1]
        out[15] = W1[2]
        out[16] = W1[3]
        return REST
    k2 = rhs(C, _stage(s, k1, h2), Wm, wind[3], wind[4], wind[5])
    k3 = rhs(C, _stage(s, k2, h2), Wm, wind[3], wind[4], wind[5])
    k4 = rhs(C, _stage(s, k3, dt), W1, wind[6], wind[7], wind[8])
    h6 = dt / 6.0
    # Written out: a tuple indexed by a loop variable compiles to a switch per
    # access (compile time; see the module docstring).
    out[0] = s[0] + h6 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
    out[1] = s[1] + h6 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
    out[2] = s[2] + h6 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
    out[3] = s[3] + h6 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
    out[4] = s[4] + h6 * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4])
    out[5] = s[5] + h6 * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5])
    out[6] = s[6] + h6 * (k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6])
    out[7] = s[7] + h6 * (k1[7] + 2.0 * k2[7] + 2.0 * k3[7] + k4[7])
    out[8] = s[8] + h6 * (k1[8] + 2.0 * k2[8] + 2.0 * k3[8] + k4[8])
    out[9] = s[9] + h6 * (k1[9] + 2.0 * k2[9] + 2.0 * k3[9] + k4[9])
    out[10] = s[10] + h6 * (k1[10] + 2.0 * k2[10] + 2.0 * k3[10] + k4[10])
    out[11] = s[11] + h6 * (k1[11] + 2.0 * k2[11] + 2.0 * k3[11] + k4[11])
    out[12] = s[12] + h6 * (k1[12] + 2.0 * k2[12] + 2.0 * k3[12] + k4[12])
    qw = out[6]
    qx = out[7]
    qy = out[8]
    qz = out[9]
    iq = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    out[6] = qw * iq
    out[7] = qx * iq
    out[8] = qy * iq
    out[9] = qz * iq
    out[13] = W1[0]
    out[14] = W1[1]
    out[15] = W1[2]
    out[16] = W1[3]
    if ground and out[2] > 0.0:
        return _touchdown(C, out, info)
    return FLIGHT


@njit
def step_tuple(C, s, c, dt, wind, info):
    """:func:`step` for a state and a command given as tuples (the cheapest way in and
    out of compiled code from Python lists) -> (code, new state as a 17-tuple)."""
    n = np.empty(17)
    code = step(C, s, c, dt, wind, n, info)
    return code, (n[0], n[1], n[2], n[3], n[4], n[5], n[6], n[7], n[8], n[9], n[10], n[11],
                  n[12], n[13], n[14], n[15], n[16])


@njit
def step_batch(C, X, U, dt, wind, out, codes, info):
    """:func:`step` for every row i of the (N, 17) states X with the (N, 4) commands
    U (one shared clock, so one wind); new states in out, codes (N,), info (N, 2)."""
    for i in range(len(X)):
        x = X[i]
        u = U[i]
        # As tuples: the specialisation of step that QuadDynamics compiles too (a
        # second one, for array rows, would double the compile time).
        s = (x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9], x[10], x[11],
             x[12], x[13], x[14], x[15], x[16])
        codes[i] = step(C, s, (u[0], u[1], u[2], u[3]), dt, wind, out[i], info[i])


@njit
def specific_force(C, s, c, wn, we, wd):
    """Accelerometer reading [m/s^2, FRD] = F / m of the flat state s (rotor speeds
    from s, or the clamped command c without motor lag); resting on the ground
    (the rest test of :func:`step`): -R^T g_ned."""
    if C[K_MOTOR_LAG] != 0.0:
        W = (s[13], s[14], s[15], s[16])
    else:
        W = _clamp(C, c)
    k = rhs(C, (s[3], s[4], s[5], s[6], s[7], s[8], s[9], s[10], s[11], s[12]),
            W, wn, we, wd)
    if C[K_GROUND] != 0.0 and s[2] >= 0.0 and resting(s, k):
        g = C[K_G]
        r20, r21, r22 = _third_row(s)
        return -g * r20, -g * r21, -g * r22
    return k[13], k[14], k[15]


@njit
def derivative(C, s, c, wn, we, wd, out):
    """Flight-model time derivative (ground ignored) of the flat state s with the
    clamped command c into out (17): the rhs and the motor-lag rotor accelerations
    (0 without motor lag, when the forces use the command itself)."""
    c0, c1, c2, c3 = _clamp(C, c)
    if C[K_MOTOR_LAG] != 0.0:
        W = (s[13], s[14], s[15], s[16])
        out[13] = _lag_rate(C, c0, s[13])
        out[14] = _lag_rate(C, c1, s[14])
        out[15] = _lag_rate(C, c2, s[15])
        out[16] = _lag_rate(C, c3, s[16])
    else:
        W = (c0, c1, c2, c3)
        for i in range(13, 17):
            out[i] = 0.0
    k = rhs(C, (s[3], s[4], s[5], s[6], s[7], s[8], s[9], s[10], s[11], s[12]),
            W, wn, we, wd)
    out[0] = k[0]
    out[1] = k[1]
    out[2] = k[2]
    out[3] = k[3]
    out[4] = k[4]
    out[5] = k[5]
    out[6] = k[6]
    out[7] = k[7]
    out[8] = k[8]
    out[9] = k[9]
    out[10] = k[10]
    out[11] = k[11]
    out[12] = k[12]


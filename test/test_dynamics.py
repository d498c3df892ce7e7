"""6-DoF dynamics (quad_sim.dynamics): invariants, analytic solutions, an independent
scipy reference, RotorPy's model, ground contact, the batched stepper, compiled and
interpreted kernels. ~15 s."""
import dataclasses
import importlib.util
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from quad_core.constants import GRAVITY_MPS2
from quad_core.frames import quat_derivative, quat_to_dcm
from quad_core.jit import JIT_ENABLED
from quad_core.types import MotorCommand, VehicleState
from quad_core.vehicle import load_vehicle
from quad_sim.dynamics import (STATE_SIZE, BatchDynamics, ContactInfo, DynamicsConfig,
                               QuadDynamics, state_from_array, state_to_array)
from quad_sim.wind import GustConfig, GustField

G = GRAVITY_MPS2
CF = load_vehicle('crazyflie')
X500 = load_vehicle('x500')
NO_AERO = DynamicsConfig(rotor_drag=False, body_drag=False, ground=False)


def cmd(*w):
    return MotorCommand(np.array(w if len(w) == 4 else w * 4, dtype=float))


def at(p, rotors=0.0, q=(1.0, 0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0), omega=(0.0, 0.0, 0.0)):
    return VehicleState(np.array(p, float), np.array(v, float), np.array(q, float),
                        np.array(omega, float), np.full(4, float(rotors)))


def quat_axis_angle(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * a])


def run_flat(dyn, s, c, n, dt=1e-3):
    x = state_to_array(s).tolist()
    c = list(map(float, c))
    for _ in range(n):
        x = dyn.step_flat(x, c, dt)
    return np.array(x)


# ---------------------------------------------------------------------------
# analytic cases
# ---------------------------------------------------------------------------

@pytest.mark.parametrize('veh', [CF, X500], ids=['crazyflie', 'x500'])
def test_hover_at_exact_hover_speed_does_not_drift(veh):
    wh = veh.hover_rotor_speed_radps
    d = QuadDynamics(veh)     # drag, motor lag and ground on
    s0 = at((1.0, -2.0, -10.0), wh, q=quat_axis_angle((0, 0, 1), 0.7))
    x = run_flat(d, s0, [wh] * 4, 10_000)
    assert np.linalg.norm(x[0:3] - s0.p_ned_m) < 1e-9
    assert np.linalg.norm(x[3:6]) < 1e-9 and np.linalg.norm(x[10:13]) < 1e-9
    np.testing.assert_allclose(x[6:10], s0.q_ned_frd, atol=1e-12)


def test_free_fall_matches_half_g_t_squared():
    d = QuadDynamics(CF)
    s0 = s = at((3.0, 4.0, -1000.0))
    for k in range(1, 11):
        s = d.simulate(s, cmd(0.0), 1.0)
        t = float(k)
        assert s.p_ned_m[2] - s0.p_ned_m[2] == pytest.approx(0.5 * G * t * t, abs=1e-9)
        np.testing.assert_allclose(s.p_ned_m[:2], s0.p_ned_m[:2], atol=1e-12)
        np.testing.assert_allclose(s.v_ned_mps, [0, 0, G * t], atol=1e-9)
    assert not d.crashed and not d.last_contact.in_contact


def test_free_fall_while_tumbling_and_pitching_through_90_deg():
    """omega = (0, 6, 0) rad/s about a principal axis, no torque: the attitude is
    q(t) = [cos(w t / 2), 0, sin(w t / 2), 0] through +-90 deg pitch and full flips,
    while the CoM still falls as 1/2 g t^2 (transport theorem in the body frame)."""
    d = QuadDynamics(CF, NO_AERO)
    wy = 6.0
    x = state_to_array(at((0, 0, -100), omega=(0, wy, 0))).tolist()
    worst_norm = 0.0
    pitches = []
    for k in range(1, 2001):
        x = d.step_flat(x, [0.0] * 4, 1e-3)
        worst_norm = max(worst_norm, abs(math.sqrt(sum(q * q for q in x[6:10])) - 1.0))
        R = quat_to_dcm(x[6:10])
        pitches.append(math.asin(max(-1.0, min(1.0, -R[2, 0]))))
    t = 2.0
    q_exact = [math.cos(wy * t / 2), 0.0, math.sin(wy * t / 2), 0.0]
    np.testing.assert_allclose(x[6:10], q_exact, atol=1e-9)
    np.testing.assert_allclose(x[0:3], [0, 0, -100 + 0.5 * G * t * t], atol=1e-8)
    assert worst_norm < 1e-12
    assert max(pitches) > math.radians(89.5) and min(pitches) < -math.radians(89.5)
    assert all(np.isfinite(x))


def test_powered_roll_flip_has_no_singularity():
    """A full 360 deg roll flip driven by the rotors (left rotors fast, then the
    right ones to stop it): passes inverted, quaternion stays unit."""
    d = QuadDynamics(CF, DynamicsConfig(ground=False))
    wh = CF.hover_rotor_speed_radps
    x = state_to_array(at((0, 0, -50), wh)).tolist()
    fast, slow = 1.3 * wh, 0.7 * wh
    roll_pos = [slow, fast, fast, slow]      # rotors 1, 2 on the left: roll right (+)
    roll_neg = [fast, slow, slow, fast]
    r22_min, worst, angle, prev = 1.0, 0.0, 0.0, None
    for k in range(800):
        c = roll_pos if k < 150 else roll_neg if k < 300 else [wh] * 4
        x = d.step_flat(x, c, 1e-3)
        worst = max(worst, abs(math.sqrt(sum(q * q for q in x[6:10])) - 1.0))
        R = quat_to_dcm(x[6:10])
        r22_min = min(r22_min, R[2, 2])
        roll = math.atan2(R[2, 1], R[2, 2])
        if prev is not None:
            angle += (roll - prev + math.pi) % (2 * math.pi) - math.pi
        prev = roll
    assert r22_min < -0.99              # upside down at some point
    assert abs(angle) > 2 * math.pi - 0.5   # at least ~ a full turn
    assert worst < 1e-12 and all(np.isfinite(x))


def test_torque_free_tumbling_conserves_energy_and_momentum_and_flips():
    """Dzhanibekov: spin about the intermediate axis with a small perturbation flips
    it; kinetic energy and the inertial angular momentum R J omega are conserved."""
    veh = dataclasses.replace(CF, inertia_frd_kg_m2=np.diag([1.0e-5, 2.0e-5, 3.5e-5]))
    J = veh.inertia_frd_kg_m2
    d = QuadDynamics(veh, NO_AERO)
    w0 = np.array([0.01, 4.0, 0.01])
    E0 = 0.5 * w0 @ J @ w0
    L0 = J @ w0
    x = state_to_array(at((0, 0, -1e4), q=quat_axis_angle((1, 2, 3), 0.4), omega=w0)).tolist()
    L0 = quat_to_dcm(x[6:10]) @ L0
    e_rel = l_rel = 0.0
    wy = []
    for k in range(10_000):
        x = d.step_flat(x, [0.0] * 4, 1e-3)
        if k % 20 == 19:
            w = np.array(x[10:13])
            e_rel = max(e_rel, abs(0.5 * w @ J @ w - E0) / E0)
            L = quat_to_dcm(x[6:10]) @ J @ w
            l_rel = max(l_rel, np.linalg.norm(L - L0) / np.linalg.norm(L0))
            wy.append(w[1])
    assert e_rel < 1e-8 and l_rel < 1e-8
    assert max(wy) > 3.9 and min(wy) < -3.9      # the intermediate axis flipped


def test_body_drag_terminal_velocity():
    """Rotors off, quadratic body drag c_z: v(t) = v_t tanh(g t / v_t),
    z(t) = v_t^2 / g ln cosh(g t / v_t), v_t = sqrt(m g / c_z)."""
    d = QuadDynamics(X500, DynamicsConfig(ground=False))
    cz = X500.body_drag_frd[2]
    vt = math.sqrt(X500.mass_kg * G / cz)
    s = d.simulate(at((0, 0, -5000)), cmd(0.0), 6.0, dt=1e-3)
    t = 6.0
    assert s.v_ned_mps[2] == pytest.approx(vt * math.tanh(G * t / vt), rel=1e-9)
    assert s.p_ned_m[2] + 5000 == pytest.approx(vt ** 2 / G * math.log(math.cosh(G * t / vt)),
                                                rel=1e-9)


def test_wind_pushes_hovering_vehicle_downwind_and_is_ignored_without_drag():
    wh = CF.hover_rotor_speed_radps
    s0 = at((0, 0, -10), wh)
    windy = QuadDynamics(CF, DynamicsConfig(wind_ned_mps=(0.0, 5.0, 0.0), ground=False))
    s = windy.simulate(s0, cmd(wh), 1.0)
    assert s.v_ned_mps[1] > 0.1 and s.p_ned_m[1] > 0.0
    calm = QuadDynamics(CF, dataclasses.replace(NO_AERO, wind_ned_mps=(0.0, 5.0, 0.0)))
    s = calm.simulate(s0, cmd(wh), 1.0)
    assert np.linalg.norm(s.p_ned_m - s0.p_ned_m) < 1e-12


def test_motor_lag_closed_form_clamping_and_instant_mode():
    d = QuadDynamics(CF, DynamicsConfig(ground=False))
    s = at((0, 0, -100))
    s1 = d.simulate(s, cmd(1000.0, 2000.0, 5000.0, -50.0), 0.1)
    tau = CF.motor_tau_s
    np.testing.assert_allclose(s1.rotor_speeds_radps,
                               np.array([1000.0, 2000.0, 2500.0, 0.0]) * (1 - math.exp(-0.1 / tau)),
                               rtol=1e-12, atol=1e-12)
    # asymmetric time constants (x500: up 12.5 ms, down 25 ms)
    d = QuadDynamics(X500, DynamicsConfig(ground=False))
    s = at((0, 0, -100), 800.0)
    s1 = d.simulate(s, cmd(900.0, 900.0, 500.0, 500.0), 0.02)
    up, down = X500.motor_time_constants_s
    np.testing.assert_allclose(s1.rotor_speeds_radps[:2], 900 - 100 * math.exp(-0.02 / up),
                               rtol=1e-12)
    np.testing.assert_allclose(s1.rotor_speeds_radps[2:], 500 + 300 * math.exp(-0.02 / down),
                               rtol=1e-12)
    # no lag: the (clamped) command at once
    d = QuadDynamics(CF, DynamicsConfig(ground=False, motor_lag=False))
    s1 = d.step(at((0, 0, -100)), cmd(1000.0, 3000.0, -1.0, 10.0), 1e-3)
    np.testing.assert_array_equal(s1.rotor_speeds_radps, [1000.0, 2500.0, 0.0, 10.0])


def test_derivative_uses_shared_frames_and_mixer():
    rng = np.random.default_rng(4)
    d = QuadDynamics(X500, DynamicsConfig(rotor_drag=False, body_drag=False, ground=False))
    for _ in range(5):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        w = rng.uniform(300, 1000, 4)
        s = VehicleState(rng.normal(size=3), rng.normal(size=3), q, rng.normal(size=3), w)
        k = d.state_derivative(s, MotorCommand(w))
        np.testing.assert_allclose(k[6:10], quat_derivative(q, s.omega_frd_radps), atol=1e-15)
        np.testing.assert_allclose(k[0:3], quat_to_dcm(q) @ s.v_frd_mps, atol=1e-14)
        np.testing.assert_allclose(k[13:17], 0.0, atol=1e-12)
        # at zero rates and speed: v_dot = (0, 0, -T/m) + R^T g, J omega_dot = mixer torques
        s0 = dataclasses.replace(s, v_frd_mps=np.zeros(3), omega_frd_radps=np.zeros(3))
        k = d.state_derivative(s0, MotorCommand(w))
        T, tx, ty, tz = X500.wrench_from_rotor_speeds(w)
        np.testing.assert_allclose(k[3:6], np.array([0, 0, -T / X500.mass_kg])
                                   + quat_to_dcm(q).T @ [0, 0, G], atol=1e-12)
        np.testing.assert_allclose(X500.inertia_frd_kg_m2 @ k[10:13], [tx, ty, tz], atol=1e-14)


def test_specific_force():
    wh = CF.hover_rotor_speed_radps
    d = QuadDynamics(CF)
    np.testing.assert_allclose(d.specific_force_frd(at((0, 0, -5), wh), cmd(wh)), [0, 0, -G],
                               atol=1e-12)
    np.testing.assert_allclose(d.specific_force_frd(at((0, 0, -5)), cmd(0.0)), 0.0, atol=1e-15)
    q = quat_axis_angle((1, 0, 0), 0.2)
    np.testing.assert_allclose(d.specific_force_frd(at((0, 0, 0), 0.0, q=q), cmd(0.0)),
                               -quat_to_dcm(q).T @ [0, 0, G], atol=1e-14)


# ---------------------------------------------------------------------------
# independent reference integrator (scipy DOP853), everything switched on
# ---------------------------------------------------------------------------

def _reference_rhs(veh, wind_fn):
    """RHS written from the seed equations (doc 001 Newton-Euler with the transport
    theorem, doc 004 quaternion propagation, Faessler rotor drag, quadratic body
    drag, first-order motors) with numpy, independent of quad_sim.dynamics."""
    m, J = veh.mass_kg, veh.inertia_frd_kg_m2
    Jinv = np.linalg.inv(J)
    P, spin = np.array(veh.rotor_pos_frd_m), np.array(veh.rotor_spin)
    D = np.array([veh.k_d, veh.k_d, veh.k_z])
    cb = np.array(veh.body_drag_frd)
    tau_up, tau_down = veh.motor_time_constants_s

    def cross(a, b):
        return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                         a[0] * b[1] - a[1] * b[0]])

    def rhs(t, y, c):
        v, q, om, w = y[3:6], y[6:10] / np.linalg.norm(y[6:10]), y[10:13], y[13:17]
        qw, qv = q[0], q[1:]
        K = np.array([[0, -qv[2], qv[1]], [qv[2], 0, -qv[0]], [-qv[1], qv[0], 0]])
        R = (qw * qw - qv @ qv) * np.eye(3) + 2 * np.outer(qv, qv) + 2 * qw * K
        v_rel = v - R.T @ wind_fn(t)
        U = v_rel[None, :] + np.cross(om[None, :], P)         # hub air velocities
        F_rot = -w[:, None] * D[None, :] * U
        F_rot[:, 2] -= veh.k_f * w ** 2
        F = F_rot.sum(0) - np.linalg.norm(v_rel) * cb * v_rel
        M = np.cross(P, F_rot).sum(0) + [0.0, 0.0, veh.k_m * np.sum(spin * w ** 2)]
        v_dot = F / m + R.T @ [0.0, 0.0, G] - cross(om, v)
        om_dot = Jinv @ (M - cross(om, J @ om))
        wx, wy, wz = om
        Om = np.array([[0, -wx, -wy, -wz], [wx, 0, wz, -wy], [wy, -wz, 0, wx], [wz, wy, -wx, 0]])
        tau = np.where(c >= w, tau_up, tau_down)
        return np.concatenate([R @ v, v_dot, 0.5 * Om @ q, om_dot, (c - w) / tau])

    return rhs


def test_against_scipy_dop853_reference_and_rk4_order():
    veh = X500
    gust = GustConfig(sigma_ned_mps=(1.0, 1.0, 0.5), correlation_time_s=(1.0, 1.0, 0.5), seed=3)
    mean = np.array([3.0, -2.0, 0.5])
    cfg = DynamicsConfig(ground=False, wind_ned_mps=tuple(mean), gust=gust)
    field = GustField(gust)
    rhs = _reference_rhs(veh, lambda t: mean + np.array(field(t)))
    rng = np.random.default_rng(1)
    wh = veh.hover_rotor_speed_radps
    period, n_seg = 0.02, 250            # 5 s, commands constant per 20 ms segment
    cmds = [wh * (1 + 0.25 * rng.uniform(-1, 1) + 0.12 * rng.uniform(-1, 1, 4))
            for _ in range(n_seg)]
    y = state_to_array(at((0, 0, -100), wh))
    y0 = y.copy()
    ys = []
    for k, c in enumerate(cmds):
        c = np.clip(c, veh.rotor_speed_min_radps, veh.rotor_speed_max_radps)
        sol = solve_ivp(rhs, (k * period, (k + 1) * period), y, method='DOP853',
                        rtol=1e-12, atol=1e-14, args=(c,))
        y = sol.y[:, -1]
        ys.append(y)
    ys = np.array(ys)
    # the motion is aggressive: rates, speeds, clamped commands
    assert np.abs(ys[:, 10:13]).max() > 5.0 and np.abs(ys[:, 3:6]).max() > 10.0
    assert np.mean(np.array(cmds) > veh.rotor_speed_max_radps) > 0.005
    errors = {}
    for dt in (2e-3, 1e-3):
        d = QuadDynamics(veh, cfg)
        x = y0.tolist()
        for c in cmds:
            for _ in range(round(period / dt)):
                x = d.step_flat(x, c.tolist(), dt)
        errors[dt] = np.linalg.norm(np.array(x[0:3]) - y[0:3])
        if dt == 1e-3:
            assert np.max(np.abs(np.array(x) - y) / np.maximum(1.0, np.abs(y))) < 1e-6
    assert errors[1e-3] < 1e-6
    assert 12.0 < errors[2e-3] / errors[1e-3] < 20.0     # 4th order: ~16


def test_against_rotorpy_multirotor_derivative():
    """RotorPy's own Multirotor._s_dot_fn (ENU / FLU, inertial velocity, [x, y, z, w]
    quaternions) with its Crazyflie parameters, aero on, wind: same accelerations,
    angular accelerations and motor accelerations."""
    # RotorPy is in the test extra: a missing one fails here, it never skips.
    import rotorpy.vehicles.multirotor as mr
    from rotorpy.vehicles.crazyflie_params import quad_params as params
    rp = mr.Multirotor(params, aero=True)
    rp.g = G          # RotorPy uses 9.81
    rp.weight = np.array([0.0, 0.0, -rp.mass * G])
    T = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])   # NED <-> ENU
    F = np.diag([1.0, -1.0, -1.0])                                       # FRD <-> FLU
    their_pos = np.array([params['rotor_pos'][k] for k in params['rotor_pos']])
    perm = [int(np.argmin(np.linalg.norm(their_pos - F @ r, axis=1))) for r in CF.rotor_pos_frd_m]
    wind = np.array([1.5, -0.7, 0.4])
    d = QuadDynamics(CF, DynamicsConfig(ground=False, wind_ned_mps=tuple(wind)))
    rng = np.random.default_rng(0)
    for _ in range(10):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        s = VehicleState(rng.normal(size=3), 3 * rng.normal(size=3), q, 5 * rng.normal(size=3),
                         rng.uniform(800, 2400, 4))
        c = MotorCommand(rng.uniform(0, 2500, 4))
        ours = d.state_derivative(s, c)
        R = quat_to_dcm(q)
        w_th, c_th = np.zeros(4), np.zeros(4)
        w_th[perm], c_th[perm] = s.rotor_speeds_radps, c.rotor_speeds_radps
        st_ = {'x': T @ s.p_ned_m, 'v': T @ R @ s.v_frd_mps,
               'q': Rotation.from_matrix(T @ R @ F).as_quat(), 'w': F @ s.omega_frd_radps,
               'wind': T @ wind, 'rotor_speeds': w_th}
        theirs = rp._s_dot_fn(0.0, mr.Multirotor._pack_state(st_), c_th)
        a_ned = R @ (ours[3:6] + np.cross(s.omega_frd_radps, s.v_frd_mps))
        np.testing.assert_allclose(T @ a_ned, theirs[3:6], rtol=1e-9, atol=1e-9)
        # RotorPy's rotor positions use 0.70710678118 for 1/sqrt(2): 1e-11 relative.
        np.testing.assert_allclose(F @ ours[10:13], theirs[10:13], rtol=1e-9,
                                   atol=1e-9 * np.abs(theirs[10:13]).max())
        np.testing.assert_allclose(ours[13:17], theirs[16:20][perm], rtol=1e-12, atol=1e-9)


# ---------------------------------------------------------------------------
# ground
# ---------------------------------------------------------------------------

@pytest.mark.parametrize('frac', [0.0, 0.5, 1.0])
def test_resting_on_ground_exact_no_drift_no_jitter(frac):
    """On the ground with thrust <= weight (frac of the hover speed), wind and body
    drag: nothing moves, bit for bit, for 10 s; the accelerometer reads -g."""
    wh = X500.hover_rotor_speed_radps
    d = QuadDynamics(X500, DynamicsConfig(wind_ned_mps=(3.0, 4.0, 0.0)))
    s0 = at((2.0, 1.0, 0.0), frac * wh, q=quat_axis_angle((0, 0, 1), 1.0))
    x0 = state_to_array(s0).tolist()
    x = x0
    c = [frac * wh] * 4
    for _ in range(10_000):
        x = d.step_flat(x, c, 1e-3)
        assert x[:13] == x0[:13]
    assert d.last_contact == ContactInfo(in_contact=True)
    assert not d.crashed
    np.testing.assert_allclose(d.specific_force_frd(state_from_array(x), cmd(frac * wh)),
                               [0, 0, -G], atol=1e-12)


def _vertical_speed_cmd(veh, x, v_down_des):
    """Symmetric rotor speeds for a vertical-speed P loop (level attitude)."""
    v_down = x[5]
    thrust = veh.weight_n * (1.0 + 3.0 * (v_down - v_down_des) / G)
    return [math.sqrt(max(thrust, 0.0) / (4 * veh.k_f))] * 4


def test_take_off_climb_and_land_softly():
    d = QuadDynamics(CF)
    x = state_to_array(at((0, 0, 0))).tolist()
    zs = []
    for _ in range(3000):                   # spin up and climb at 1 m/s to 1 m
        x = d.step_flat(x, _vertical_speed_cmd(CF, x, -1.0), 1e-3)
        zs.append(x[2])
        if x[2] < -1.0:
            break
    assert x[2] < -1.0 and not d.last_contact.in_contact
    assert max(zs) <= 0.0
    touchdowns = []
    for k in range(6000):                   # descend at 0.5 m/s and keep pushing down
        x = d.step_flat(x, _vertical_speed_cmd(CF, x, 0.5), 1e-3)
        assert x[2] <= 0.0
        if d.last_contact.touchdown:
            touchdowns.append(d.last_contact)
    assert len(touchdowns) == 1
    td = touchdowns[0]
    assert td.impact_speed_mps == pytest.approx(0.5, abs=0.05) and not td.crash
    assert not d.crashed and d.last_contact.in_contact
    assert x[2] == 0.0 and x[3:6] == [0.0, 0.0, 0.0]
    np.testing.assert_allclose(x[6:10], [1, 0, 0, 0], atol=1e-12)   # levelled, yaw kept
    for _ in range(1000):                   # and it takes off again
        x = d.step_flat(x, [1.3 * CF.hover_rotor_speed_radps] * 4, 1e-3)
    assert x[2] < -0.05 and not d.last_contact.in_contact


def test_hard_impact_is_a_crash_and_reset_clears_it():
    d = QuadDynamics(CF)
    s = d.simulate(at((0, 0, -1.0)), cmd(0.0), 1.0)      # 4.4 m/s at the ground
    assert d.crashed and s.p_ned_m[2] == 0.0
    assert d.crash_time_s == pytest.approx(math.sqrt(2 * 1.0 / G), abs=2e-3)
    assert np.all(s.v_frd_mps == 0.0)
    d.simulate(s, cmd(0.0), 0.5)
    assert d.crashed                                       # sticky
    d.reset()
    assert not d.crashed and d.crash_time_s is None and d.time_s == 0.0


def test_tilted_touchdown_is_a_crash_gentle_one_is_levelled():
    wh = CF.hover_rotor_speed_radps
    yaw = 0.8
    for roll_deg, crash in ((60.0, True), (20.0, False)):
        q = Rotation.from_euler('ZYX', [yaw, 0.0, math.radians(roll_deg)]).as_quat()
        q = np.roll(q, 1)                                  # scipy x,y,z,w -> w,x,y,z
        d = QuadDynamics(CF)
        x = state_to_array(at((0, 0, -0.02), 0.7 * wh, q=q)).tolist()
        info = None
        for _ in range(500):
            x = d.step_flat(x, [0.7 * wh] * 4, 1e-3)
            if d.last_contact.touchdown:
                info = d.last_contact
        assert info is not None and info.crash == crash and d.crashed == crash
        assert info.tilt_rad == pytest.approx(math.radians(roll_deg), abs=0.05)
        if not crash:
            np.testing.assert_allclose(x[6:10], [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)],
                                       atol=1e-9)


@settings(max_examples=60)
@given(st.floats(-0.3, 0.0), st.lists(st.floats(-3, 3), min_size=3, max_size=3),
       st.lists(st.floats(-1, 1), min_size=4, max_size=4),
       st.lists(st.floats(0.0, 1.5), min_size=4, max_size=4))
def test_never_below_ground(z0, v, qv, u):
    q = np.array(qv) + [2.0, 0, 0, 0]
    q /= np.linalg.norm(q)
    wh = CF.hover_rotor_speed_radps
    d = QuadDynamics(CF)
    x = state_to_array(at((0, 0, z0), wh, q=q, v=v)).tolist()
    c = [wh * ui for ui in u]
    for _ in range(300):
        x = d.step_flat(x, c, 1e-3)
        assert x[2] <= 0.0
    assert all(map(math.isfinite, x))


# ---------------------------------------------------------------------------
# determinism, simulate, batch, gusts, validation
# ---------------------------------------------------------------------------

def _random_run(veh, cfg, n=2000, seed=5):
    rng = np.random.default_rng(seed)
    d = QuadDynamics(veh, cfg)
    wh = veh.hover_rotor_speed_radps
    x = state_to_array(at((0, 0, -0.3), wh)).tolist()
    out = []
    for k in range(n):
        if k % 10 == 0:
            c = (wh * rng.uniform(0.7, 1.3, 4)).tolist()
        x = d.step_flat(x, c, 1e-3)
        out.append(x)
    return out, d


def test_bit_for_bit_deterministic():
    cfg = DynamicsConfig(wind_ned_mps=(1, 2, 0), gust=GustConfig(seed=7))
    a, _ = _random_run(CF, cfg)
    b, _ = _random_run(CF, cfg)
    assert a == b


def test_simulate_equals_steps():
    wh = CF.hover_rotor_speed_radps
    s0 = at((0, 0, -2), wh, omega=(0.3, -0.2, 0.1))
    c = cmd(1.1 * wh, wh, 0.9 * wh, wh)
    d1, d2 = QuadDynamics(CF), QuadDynamics(CF)
    s1 = d1.simulate(s0, c, 0.01, dt=1e-3)
    s2 = s0
    for _ in range(10):
        s2 = d2.step(s2, c, 0.01 / 10)
    assert state_to_array(s1).tolist() == state_to_array(s2).tolist()
    assert d1.time_s == pytest.approx(0.01)
    # non-multiple: 7 ms in 1 ms substeps -> 7 steps; 2.5 ms -> 3 steps of 0.8333 ms
    d3 = QuadDynamics(CF)
    d3.simulate(s0, c, 0.0025, dt=1e-3)
    assert d3.time_s == pytest.approx(0.0025, abs=1e-15)


def test_batch_matches_scalar():
    cfg = DynamicsConfig(wind_ned_mps=(1.0, -2.0, 0.3), gust=GustConfig(seed=2))
    rng = np.random.default_rng(11)
    N = 12
    wh = X500.hover_rotor_speed_radps
    X = np.zeros((N, STATE_SIZE))
    X[:, 0:2] = rng.normal(size=(N, 2))
    X[:, 2] = rng.uniform(-1.0, 0.0, N)
    X[:6, 2] = 0.0                                # some start on the ground
    X[:, 3:6] = rng.normal(size=(N, 3))
    X[:6, 3:6] = 0.0
    q = rng.normal(size=(N, 4)) * 0.2 + [1, 0, 0, 0]
    X[:, 6:10] = q / np.linalg.norm(q, axis=1, keepdims=True)
    X[:, 10:13] = rng.normal(size=(N, 3))
    X[:6, 10:13] = 0.0
    X[:, 13:17] = wh * rng.uniform(0.5, 1.2, (N, 4))
    batch = BatchDynamics(X500, cfg)
    singles = [QuadDynamics(X500, cfg) for _ in range(N)]
    xs = [X[i].tolist() for i in range(N)]
    Xb = X
    for k in range(600):
        if k % 25 == 0:
            U = wh * rng.uniform(0.2, 1.45, (N, 4))
        Xb = batch.step(Xb, U, 1e-3)
        xs = [d.step_flat(x, U[i].tolist(), 1e-3) for i, (d, x) in enumerate(zip(singles, xs))]
    Xs = np.array(xs)
    # One step kernel for both (quad_sim._kernels): equal bit for bit.
    np.testing.assert_array_equal(Xb, Xs)
    assert batch.crashed.tolist() == [d.crashed for d in singles]
    assert batch.in_contact.tolist() == [d.last_contact.in_contact for d in singles]
    assert batch.in_contact.any() and not batch.in_contact.all()


def test_batch_validation():
    b = BatchDynamics(CF)
    X = np.tile(state_to_array(at((0, 0, -1))), (3, 1))
    with pytest.raises(ValueError, match=r'\(N, 17\)'):
        b.step(X[:, :16], np.zeros((3, 4)), 1e-3)
    with pytest.raises(ValueError, match=r'\(3, 4\)'):
        b.step(X, np.zeros((2, 4)), 1e-3)
    X[0, 6] = 2.0
    with pytest.raises(ValueError, match='unit quaternion'):
        b.step(X, np.zeros((3, 4)), 1e-3)


def test_gusts_deterministic_smooth_and_calibrated():
    cfg = GustConfig(sigma_ned_mps=(1.0, 2.0, 0.5), correlation_time_s=(2.0, 2.0, 1.0), seed=4)
    f, g = GustField(cfg), GustField(cfg)
    t = np.arange(0.0, 40_000.0, 0.5)
    a = f.sample(t)
    assert np.array_equal(a, g.sample(t))
    assert not np.allclose(a[:100], GustField(dataclasses.replace(cfg, seed=5)).sample(t[:100]))
    np.testing.assert_allclose(a.std(axis=0), cfg.sigma_ned_mps, rtol=0.1)
    np.testing.assert_allclose(f(123.25), f.sample([123.25])[0], atol=1e-12)
    d = QuadDynamics(CF, DynamicsConfig(wind_ned_mps=(1.0, 0.0, 0.0), gust=cfg))
    np.testing.assert_allclose(d.wind_ned_mps(3.0), np.array([1.0, 0, 0]) + f(3.0), atol=1e-15)
    with pytest.raises(ValueError):
        GustConfig(sigma_ned_mps=(1.0, 2.0))
    with pytest.raises(ValueError):
        GustConfig(correlation_time_s=(1.0, 0.0, 1.0))


def test_input_validation():
    d = QuadDynamics(CF)
    s = at((0, 0, -1))
    c = cmd(0.0)
    bad_states = [
        (dataclasses.replace(s, p_ned_m=np.zeros(2)), r'\(3,\)'),
        (dataclasses.replace(s, v_frd_mps=np.array([0.0, np.nan, 0.0])), 'finite'),
        (dataclasses.replace(s, q_ned_frd=np.array([2.0, 0, 0, 0])), 'unit quaternion'),
        (dataclasses.replace(s, rotor_speeds_radps=np.zeros(3)), r'\(4,\)'),
    ]
    for bad, msg in bad_states:
        with pytest.raises(ValueError, match=msg):
            d.step(bad, c, 1e-3)
    with pytest.raises(ValueError, match=r'\(4,\)'):
        d.step(s, MotorCommand(np.zeros(3)), 1e-3)
    with pytest.raises(ValueError, match='finite'):
        d.step(s, MotorCommand(np.array([0, 0, np.inf, 0])), 1e-3)
    for dt in (0.0, -1e-3, float('nan')):
        with pytest.raises(ValueError, match='dt'):
            d.step(s, c, dt)
    # lists are accepted and converted
    s2 = d.step(VehicleState([0, 0, -1], [0, 0, 0], [1, 0, 0, 0], [0, 0, 0], [0, 0, 0, 0]),
                MotorCommand([0, 0, 0, 0]), 1e-3)
    assert s2.p_ned_m[2] > -1.0
    with pytest.raises(ValueError):
        DynamicsConfig(wind_ned_mps=(1.0, 2.0))
    with pytest.raises(ValueError):
        DynamicsConfig(crash_speed_mps=-1.0)
    with pytest.raises(ValueError):
        DynamicsConfig(ground=1)


# ---------------------------------------------------------------------------
# compiled and interpreted kernels (quad_sim._kernels through quad_core.jit)
# ---------------------------------------------------------------------------

def _kernel_modules():
    """(compiled quad_sim._kernels, the same source loaded again with the shim's njit
    as the identity, i.e. run by CPython as with QUAD_FLIGHT_NO_JIT=1)."""
    import quad_core.jit as jit
    import quad_sim._kernels as compiled
    spec = importlib.util.spec_from_file_location('_kernels_interpreted', compiled.__file__)
    interpreted = importlib.util.module_from_spec(spec)
    with mock.patch.object(jit, 'njit', lambda fn=None, **kw: fn if fn is not None else (lambda f: f)):
        spec.loader.exec_module(interpreted)
    return compiled, interpreted


_KERNEL_CONFIGS = [DynamicsConfig(), NO_AERO, DynamicsConfig(motor_lag=False),
                   DynamicsConfig(rotor_drag=False, ground=False),
                   DynamicsConfig(body_drag=False, crash_speed_mps=0.5),
                   DynamicsConfig(crash_speed_mps=100.0, crash_tilt_rad=math.pi)]  # no crash
_f = dict(allow_nan=False, allow_infinity=False)


def _vec(n, lo, hi):
    return st.lists(st.floats(lo, hi, **_f), min_size=n, max_size=n)


@pytest.mark.skipif(not JIT_ENABLED,
                    reason='numba missing or QUAD_FLIGHT_NO_JIT set: nothing compiled to compare')
@settings(max_examples=150, deadline=None)
@given(st.sampled_from([CF, X500]), st.integers(0, len(_KERNEL_CONFIGS) - 1),
       st.floats(-1.0, 0.02, **_f), _vec(3, -4, 4), _vec(4, -1, 1), _vec(3, -8, 8),
       _vec(4, 0.0, 1.4), _vec(4, -0.1, 1.6), _vec(9, -6, 6), st.floats(1e-4, 2e-2, **_f))
# every contact outcome at least once: rest, crash, gentle (levelling) touchdown
@example(CF, 0, 0.0, [0.0] * 3, [0.0] * 4, [0.0] * 3, [0.5] * 4, [0.5] * 4, [1.0] * 9, 1e-3)
@example(CF, 0, -1e-3, [0.0, 0.0, 3.0], [0.0] * 4, [0.0] * 3, [0.0] * 4, [0.0] * 4, [0.0] * 9,
         1e-3)
@example(X500, 5, -1e-4, [0.2, 0.0, 0.5], [0.1, 0.1, 0.0, 0.3], [0.5] * 3, [0.5] * 4,
         [0.5] * 4, [0.0] * 9, 1e-3)
def test_compiled_and_interpreted_kernels_agree(veh, cfg_i, z, v, qv, omega, w, u, wind, dt):
    """Random states (airborne, on, above and below the ground), commands, winds and
    steps: the compiled kernels and the same code run by CPython agree to 1e-12
    (they are bit-identical here; the tolerance leaves room for another libm), with
    the same contact outcome; BatchDynamics' loop and QuadDynamics' entry alike."""
    from quad_sim.dynamics import _model_constants
    K, I = _kernel_modules()
    cfg = _KERNEL_CONFIGS[cfg_i]
    C = _model_constants(veh, cfg)
    wh = veh.hover_rotor_speed_radps
    q = np.array(qv) + [1.5, 0.0, 0.0, 0.0]
    q /= np.linalg.norm(q)
    s = [0.3, -0.2, z] + v + q.tolist() + omega + [wh * x for x in w]
    c = [wh * x for x in u]
    tol = dict(rtol=1e-12, atol=1e-12)
    for _ in range(3):                       # a few steps: flight, rest, touchdown
        info_k, info_i = np.zeros(2), [0.0, 0.0]
        code_k, n_k = K.step_tuple(C, tuple(s), tuple(c), dt, np.array(wind), info_k)
        n_i = [0.0] * STATE_SIZE
        code_i = I.step(C.tolist(), s, c, dt, wind, n_i, info_i)
        assert code_k == code_i
        np.testing.assert_allclose(n_k, n_i, **tol)
        if code_k >= K.TOUCHDOWN:
            np.testing.assert_allclose(info_k, info_i, **tol)
        X = np.array([s, s])
        out, codes = np.empty_like(X), np.zeros(2, dtype=np.int64)
        K.step_batch(C, X, np.array([c, c]), dt, np.array(wind), out, codes, np.zeros((2, 2)))
        assert codes.tolist() == [code_i, code_i]
        np.testing.assert_allclose(out, [n_i, n_i], **tol)
        np.testing.assert_allclose(K.specific_force(C, tuple(s), tuple(c), *wind[:3]),
                                   I.specific_force(C.tolist(), s, c, *wind[:3]), **tol)
        d_k, d_i = np.empty(STATE_SIZE), [0.0] * STATE_SIZE
        K.derivative(C, tuple(s), tuple(c), *wind[:3], d_k)
        I.derivative(C.tolist(), s, c, *wind[:3], d_i)
        np.testing.assert_allclose(d_k, d_i, **tol)
        s = n_i


_FLIGHT_SCRIPT = """
import dataclasses, json, sys
import numpy as np
from quad_core.jit import JIT_ENABLED
from quad_core.vehicle import load_vehicle
from quad_sim.dynamics import BatchDynamics, DynamicsConfig, QuadDynamics
from quad_sim.wind import GustConfig
veh = load_vehicle('crazyflie')
cfg = DynamicsConfig(wind_ned_mps=(1.0, 2.0, 0.0), gust=GustConfig(seed=7))
wh = veh.hover_rotor_speed_radps
rng = np.random.default_rng(5)
d, b = QuadDynamics(veh, cfg), BatchDynamics(veh, cfg)
x = [0.0, 0.0, -0.3, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0] + [wh] * 4
X = np.array([x, x])
contacts = []
for k in range(1500):
    if k % 10 == 0:
        c = (wh * rng.uniform(0.3, 1.3, 4)).tolist()
    x = d.step_flat(x, c, 1e-3)
    X = b.step(X, [c, c], 1e-3)
    contacts.append(list(dataclasses.astuple(d.last_contact)) + b.in_contact.tolist())
sf = list(d.specific_force_flat(x, c))
json.dump({'jit': JIT_ENABLED, 'x': x, 'X': X.tolist(), 'sf': sf, 'contacts': contacts,
           'crashed': d.crashed}, sys.stdout)
"""


def test_no_jit_switch_gives_the_same_flight():
    """QUAD_FLIGHT_NO_JIT=1 (the shim's switch, in a fresh process) flies the same
    1.5 s with gusts, take-offs and touchdowns as this process, to 1e-12."""
    root = str(Path(__file__).resolve().parents[1])
    runs = {}
    for flag in ('0', '1'):
        env = dict(os.environ, QUAD_FLIGHT_NO_JIT=flag, PYTHONPATH=root)
        r = subprocess.run([sys.executable, '-c', _FLIGHT_SCRIPT], env=env, cwd=root,
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        runs[flag] = json.loads(r.stdout)
    a, b = runs['0'], runs['1']
    assert not b['jit']
    assert a['contacts'] == b['contacts'] and a['crashed'] == b['crashed']
    assert any(c[1] for c in a['contacts'])                 # touchdowns
    assert any(c[0] for c in a['contacts']) and not all(c[0] for c in a['contacts'])
    for key in ('x', 'X', 'sf'):
        np.testing.assert_allclose(a[key], b[key], rtol=1e-12, atol=1e-12)


def test_importing_dynamics_does_not_import_numba():
    """The kernels (and numba) load on the first QuadDynamics / BatchDynamics, so
    processes that only read DynamicsConfig start fast."""
    root = str(Path(__file__).resolve().parents[1])
    code = ('import sys, quad_sim.dynamics as d; assert "numba" not in sys.modules; '
            'd.DynamicsConfig(); print("ok")')
    r = subprocess.run([sys.executable, '-c', code], cwd=root, capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=root), timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == 'ok', r.stderr

"""quad_control.se3 / quad_control.gains: the controller's laws, limits and contract,
one step at a time (closed-loop flights are in test_closed_loop.py).

Oracles: scipy.spatial.transform.Rotation for attitudes (independent of
quad_core.frames), per-rotor sums for the drag model, the Newton-Euler torque
J alpha + omega x J omega for the feed-forward.
"""
import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from helpers_jit import load_interpreted
from quad_control.gains import DEFAULT_GAINS, RANGES, SE3Gains, default_gains
from quad_control.se3 import SE3Controller
from quad_core.constants import GRAVITY_MPS2
from quad_core.types import Setpoint, TrajectorySample, VehicleState
from quad_core.vehicle import VEHICLE_DIR, load_vehicle

VEHICLES = {p.stem: load_vehicle(p.stem) for p in sorted(VEHICLE_DIR.glob('*.yaml'))}
CF = VEHICLES['crazyflie']
E3 = np.array([0.0, 0.0, 1.0])


def no_drag(v):
    return dataclasses.replace(v, k_d=0.0, k_z=0.0, body_drag_frd=np.zeros(3))


def R_of(q_wxyz):
    w, x, y, z = q_wxyz
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def q_of(R):
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def setpoint(p=(0, 0, -1), v=(0, 0, 0), a=(0, 0, 0), q=(1, 0, 0, 0), omega=(0, 0, 0),
             alpha=(0, 0, 0), thrust=None, rotor=None, vehicle=CF, yaw=0.0):
    thrust = vehicle.weight_n if thrust is None else thrust
    rotor = np.full(4, vehicle.hover_rotor_speed_radps) if rotor is None else rotor
    flat = TrajectorySample(0.0, np.array(p, float), np.array(v, float), np.array(a, float),
                            np.zeros(3), np.zeros(3), yaw, 0.0, 0.0)
    return Setpoint(flat, np.array(q, float), np.array(omega, float), np.array(alpha, float),
                    float(thrust), np.zeros(3), np.array(rotor, float))


def state(p=(0, 0, -1), v_frd=(0, 0, 0), q=(1, 0, 0, 0), omega=(0, 0, 0), rotor=None,
          vehicle=CF):
    rotor = np.full(4, vehicle.hover_rotor_speed_radps) if rotor is None else rotor
    return VehicleState(np.array(p, float), np.array(v_frd, float), np.array(q, float),
                        np.array(omega, float), np.array(rotor, float))


# ---------------------------------------------------------------------------
# gains
# ---------------------------------------------------------------------------

def test_ranges_cover_every_gain_and_defaults_are_inside():
    names = {f.name for f in dataclasses.fields(SE3Gains)}
    assert set(RANGES) == names
    for lo, hi, desc in RANGES.values():
        assert lo < hi and '[' in desc   # every description states its unit
    for g in [SE3Gains(), *DEFAULT_GAINS.values()]:
        for n in names:
            vals = np.atleast_1d(getattr(g, n))
            assert np.all(vals >= RANGES[n][0]) and np.all(vals <= RANGES[n][1])


def test_every_builtin_vehicle_has_tuned_defaults():
    for name in VEHICLES:
        assert name in DEFAULT_GAINS, f'no tuned gains for built-in vehicle {name}'
        assert default_gains(name) is DEFAULT_GAINS[name]
    assert default_gains('no-such-vehicle') == SE3Gains()


@pytest.mark.parametrize('name', sorted(RANGES))
def test_out_of_range_gain_raises_naming_it(name):
    lo, hi, _ = RANGES[name]
    for bad in (hi * 1.01 + 1.0, lo - 1.0):
        with pytest.raises(ValueError, match=rf'SE3Gains\.{name}'):
            SE3Gains(**{name: bad})
    with pytest.raises(ValueError, match=rf'SE3Gains\.{name}'):
        SE3Gains(**{name: float('nan')})


def test_gain_shapes_and_consistency():
    g = SE3Gains(kp_pos=9.0)
    assert g.kp_pos == (9.0, 9.0, 9.0)
    with pytest.raises(ValueError, match=r'shape \(3,\)'):
        SE3Gains(kR=[1.0, 2.0])
    with pytest.raises(ValueError, match='Routh-Hurwitz'):
        SE3Gains(kp_pos=4.0, kv_pos=2.0, ki_pos=8.0)   # ki = kp kv: marginal
    with pytest.raises(ValueError, match='> 0'):
        SE3Gains(kw=(10.0, 10.0, 0.0))
    assert SE3Gains().replace(k_motor=2.0).k_motor == 2.0
    d = SE3Gains().to_dict()
    assert SE3Gains(**d) == SE3Gains()


def test_attitude_gains_checked_against_the_motor_lag():
    """tau s^3 + s^2 + kw s + kR (torque lagging by the motor time constant) must be
    stable: the controller refuses gains that are not, for this vehicle."""
    tau = CF.motor_tau_s
    g = SE3Gains(kR=1024.0, kw=64.0, k_motor=0.0)       # 64 < 0.072 * 1024 = 73.7
    assert np.max(np.roots([tau, 1.0, 64.0, 1024.0]).real) > 0
    with pytest.raises(ValueError, match=r'kw\[0\].*Routh-Hurwitz'):
        SE3Controller(CF, gains=g)
    # Rotor-speed feedback k_motor = 3 makes the motors 4x faster: stable again.
    SE3Controller(CF, gains=g.replace(k_motor=3.0))
    assert np.max(np.roots([tau / 4, 1.0, 64.0, 1024.0]).real) < 0
    for name, v in VEHICLES.items():
        SE3Controller(v)                                 # the defaults pass
        SE3Controller(v, gains=SE3Gains())


@given(st.floats(0.1, 100), st.floats(0.1, 50), st.floats(0.001, 2.0))
def test_routh_hurwitz_bound_is_the_stability_bound(kp, kv, frac):
    """Accepted (kp, kv, ki > 0) <=> s^3 + kv s^2 + kp s + ki is stable (numpy roots)."""
    ki = frac * kp * kv
    if ki > RANGES['ki_pos'][1] or abs(frac - 1.0) < 1e-3:
        return
    stable = np.max(np.roots([1.0, kv, kp, ki]).real) < 0.0
    if frac < 1.0:
        SE3Gains(kp_pos=kp, kv_pos=kv, ki_pos=ki)
        assert stable
    else:
        with pytest.raises(ValueError, match='Routh-Hurwitz'):
            SE3Gains(kp_pos=kp, kv_pos=kv, ki_pos=ki)
        assert not stable


# ---------------------------------------------------------------------------
# control laws at and near the reference
# ---------------------------------------------------------------------------

@pytest.mark.parametrize('name', sorted(VEHICLES))
def test_hover_on_the_reference_commands_hover_speeds(name):
    v = VEHICLES[name]
    c = SE3Controller(v)
    for k in range(3):
        cmd = c.update(0.002 * k, state(vehicle=v), setpoint(vehicle=v))
        np.testing.assert_allclose(cmd.rotor_speeds_radps, v.hover_rotor_speed_radps, rtol=1e-12)
    out = c.last_output
    np.testing.assert_allclose(out.q_ned_frd_des, [1, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(out.thrust_n, v.weight_n, rtol=1e-12)
    assert not out.saturated and out.yaw_scale == 1.0


@settings(max_examples=100)
@given(st.floats(-np.pi, np.pi), st.floats(0.0, 0.8), st.floats(-np.pi, np.pi),
       st.floats(0.5, 1.5),
       st.lists(st.floats(-3, 3), min_size=3, max_size=3),
       st.lists(st.floats(-20, 20), min_size=3, max_size=3),
       st.booleans())
def test_feed_forward_is_reproduced_on_the_reference(yaw, tilt, tilt_dir, thrust_frac, om, al,
                                                     drag_aware):
    """On the reference (zero errors) the wrench is exactly the flatness feed-forward:
    thrust T and torque J alpha + omega x J omega (Newton-Euler), attitude = R_des."""
    v = no_drag(CF)
    R_des = (Rotation.from_euler('z', yaw)
             * Rotation.from_rotvec(tilt * np.array([np.cos(tilt_dir), np.sin(tilt_dir), 0]))
             ).as_matrix()
    T = thrust_frac * v.weight_n
    a_d = GRAVITY_MPS2 * E3 - T / v.mass_kg * R_des[:, 2]
    q = q_of(R_des)
    v_ned = np.array([1.0, -0.5, 0.2])
    sp = setpoint(v=v_ned, a=a_d, q=q, omega=om, alpha=al, thrust=T, vehicle=v)
    st_ = state(v_frd=R_des.T @ v_ned, q=q, omega=om, vehicle=v)
    c = SE3Controller(v, drag_aware=drag_aware)
    c.update(0.0, st_, sp)
    out = c.last_output
    J = v.inertia_frd_kg_m2
    tau = J @ np.array(al) + np.cross(om, J @ np.array(om))
    np.testing.assert_allclose(out.thrust_n, T, rtol=1e-12)
    np.testing.assert_allclose(out.torque_frd_nm, tau, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(out.R_ned_frd_des, R_des, atol=1e-12)
    np.testing.assert_allclose(out.e_R, 0.0, atol=1e-12)
    np.testing.assert_allclose(out.e_omega_radps, 0.0, atol=1e-12)


@given(st.lists(st.floats(-1, 1), min_size=3, max_size=3), st.floats(0.01, 2.5))
def test_attitude_error_is_lees_and_restoring(axis, angle):
    """e_R = 1/2 vee(R_d^T R - R^T R_d) = sin(angle) n for R = R_d exp(angle n^),
    and with zero rate the torque opposes the rotation (scipy oracle)."""
    n = np.array(axis)
    if np.linalg.norm(n) < 1e-3:
        return
    n = n / np.linalg.norm(n)
    v = no_drag(CF)
    R_d = Rotation.from_euler('z', 0.3).as_matrix()
    R = R_d @ Rotation.from_rotvec(angle * n).as_matrix()
    g = SE3Gains(kR=300.0, kw=30.0, rate_max_radps=100.0)
    c = SE3Controller(v, gains=g)
    c.update(0.0, state(q=q_of(R), vehicle=v), setpoint(q=q_of(R_d), vehicle=v))
    out = c.last_output
    J = v.inertia_frd_kg_m2
    np.testing.assert_allclose(out.R_ned_frd_des, R_d, atol=1e-12)
    np.testing.assert_allclose(out.e_R, np.sin(angle) * n, atol=1e-12)
    np.testing.assert_allclose(out.torque_frd_nm, -J @ (300.0 * np.sin(angle) * n), rtol=1e-9,
                               atol=1e-16)
    assert not out.rate_limited
    # With the error-closing rate (kR / kw) |e_R| above rate_max, the torque keeps its
    # direction and is J kw rate_max.
    c = SE3Controller(v, gains=g.replace(rate_max_radps=0.1))
    c.update(0.0, state(q=q_of(R), vehicle=v), setpoint(q=q_of(R_d), vehicle=v))
    out = c.last_output
    assert out.rate_limited == (10.0 * np.sin(angle) > 0.1)
    if out.rate_limited:
        np.testing.assert_allclose(out.torque_frd_nm, -J @ (30.0 * 0.1 * n), rtol=1e-9,
                                   atol=1e-16)


def test_position_and_velocity_errors_push_back():
    v = no_drag(CF)
    g = SE3Gains()
    for e_p, e_v in [((0.05, 0, 0), (0, 0, 0)), ((0, -0.05, 0), (0, 0, 0)),
                     ((0, 0, 0.05), (0, 0, 0)), ((0, 0, 0), (0.1, 0.2, -0.1))]:
        c = SE3Controller(v, gains=g)
        p = np.array([0, 0, -1.0]) + e_p
        c.update(0.0, state(p=p, v_frd=e_v, vehicle=v), setpoint(vehicle=v))
        out = c.last_output
        a_fb = -np.array(g.kp_pos) * e_p - np.array(g.kv_pos) * e_v
        np.testing.assert_allclose(out.force_ned_n, v.mass_kg * (a_fb - GRAVITY_MPS2 * E3),
                                   rtol=1e-12)
        # The commanded thrust axis -b3 leans against a horizontal error, and the
        # thrust exceeds the weight when the vehicle is low (z_ned error > 0).
        e = np.array(e_p) + np.array(e_v)
        up_axis = -out.R_ned_frd_des[:, 2]
        if np.any(e[:2]):
            assert np.dot(up_axis[:2], e[:2]) < 0
        if e[2]:
            assert (out.thrust_n - v.weight_n) * e[2] > 0


def test_drag_aware_cancels_the_predicted_rotor_and_body_drag():
    """f = m (a_d - g e3) - R F_aero with F_aero summed rotor by rotor (independent
    sum), and the torque cancels the hub moments r_i x H_i. The reference
    acceleration is chosen so that f lies along the current thrust axis (zero
    attitude error), so the torque is exactly omega x J omega - M_aero."""
    for name, v in VEHICLES.items():
        R = Rotation.from_euler('zyx', [0.4, 0.1, -0.05]).as_matrix()
        v_frd = np.array([2.0, -1.0, 0.5])
        om = np.array([0.3, -0.2, 0.5])
        w = v.hover_rotor_speed_radps * np.array([1.0, 1.02, 0.98, 1.01])
        D = np.array([v.k_d, v.k_d, v.k_z])
        F = np.zeros(3)
        M = np.zeros(3)
        for r_i, w_i in zip(v.rotor_pos_frd_m, w):
            H = -w_i * D * (v_frd + np.cross(om, r_i))
            F += H
            M += np.cross(r_i, H)
        F -= np.linalg.norm(v_frd) * v.body_drag_frd * v_frd
        assert np.linalg.norm(F) > 0.01 * v.weight_n, name   # the case has real drag
        T = v.weight_n
        a_d = GRAVITY_MPS2 * E3 - T / v.mass_kg * R[:, 2] + R @ F / v.mass_kg
        q = q_of(R)
        c = SE3Controller(v)
        Fc, Mc = c.aero_wrench_frd(v_frd, om, w)
        np.testing.assert_allclose(Fc, F, rtol=1e-12, atol=1e-18)
        np.testing.assert_allclose(Mc, M, rtol=1e-10, atol=1e-18)
        sp = setpoint(v=R @ v_frd, a=a_d, q=q, omega=om, vehicle=v)
        c.update(0.0, state(v_frd=v_frd, q=q, omega=om, rotor=w, vehicle=v), sp)
        out = c.last_output
        np.testing.assert_allclose(out.force_ned_n, -T * R[:, 2], rtol=1e-12, atol=1e-12 * T)
        np.testing.assert_allclose(out.e_R, 0.0, atol=1e-12)
        J = v.inertia_frd_kg_m2
        np.testing.assert_allclose(out.torque_frd_nm, np.cross(om, J @ om) - M,
                                   rtol=1e-9, atol=1e-15)
        # Without drag awareness the same case leaves the drag uncompensated.
        c2 = SE3Controller(v, drag_aware=False)
        c2.update(0.0, state(v_frd=v_frd, q=q, omega=om, rotor=w, vehicle=v), sp)
        dM = c2.last_output.torque_frd_nm - out.torque_frd_nm
        assert np.linalg.norm(dM) > 0.5 * np.linalg.norm(M)


# ---------------------------------------------------------------------------
# integrator and anti-windup
# ---------------------------------------------------------------------------

def test_integrator_grows_clamps_and_resets():
    v = no_drag(CF)
    g = SE3Gains(ki_pos=(10.0, 10.0, 10.0), i_max_mps2=(0.5, 0.5, 0.5))
    c = SE3Controller(v, gains=g)
    e = np.array([0.01, -0.02, 0.0])
    st_ = state(p=np.array([0, 0, -1.0]) + e, vehicle=v)
    dt = 0.002
    for k in range(101):
        c.update(k * dt, st_, setpoint(vehicle=v))
    np.testing.assert_allclose(c.integral_ned_mps2, 10.0 * e * 100 * dt, rtol=1e-9)
    for k in range(101, 5000):
        c.update(k * dt, st_, setpoint(vehicle=v))
    np.testing.assert_allclose(c.integral_ned_mps2, [0.5, -0.5, 0.0], atol=1e-15)
    # The integral term enters the force: f = m (-kp e - z - g e3).
    np.testing.assert_allclose(
        c.last_output.force_ned_n,
        v.mass_kg * (-np.array(g.kp_pos) * e - c.integral_ned_mps2 - GRAVITY_MPS2 * E3),
        rtol=1e-12)
    c.reset()
    assert np.all(c.integral_ned_mps2 == 0) and c.last_output is None


def test_integrator_frozen_while_saturated_but_may_shrink():
    v = no_drag(CF)
    c = SE3Controller(v, gains=SE3Gains(ki_pos=20.0))
    dt = 0.002
    e = np.array([0.0, 0.0, 0.02])   # 2 cm low: z grows positive along z
    for k in range(50):
        c.update(k * dt, state(p=np.array([0, 0, -1.0]) + e, vehicle=v), setpoint(vehicle=v))
    z0 = c.integral_ned_mps2
    assert z0[2] > 0
    # An unreachable upward acceleration saturates thrust (at thrust_max_frac = 0.8
    # of the maximum): z must not move further.
    sp_sat = setpoint(a=(0, 0, -30.0), vehicle=v)
    for k in range(50, 100):
        c.update(k * dt, state(p=np.array([0, 0, -1.0]) + e, vehicle=v), sp_sat)
        out = c.last_output
        assert out.thrust_limited and out.saturated
        np.testing.assert_allclose(out.thrust_n, 0.8 * v.max_thrust_n, rtol=1e-12)
    assert c.last_output.integrator_frozen
    np.testing.assert_allclose(c.integral_ned_mps2, z0, rtol=0, atol=1e-15)
    # Still saturated, but an error of the other sign shrinks z.
    for k in range(100, 110):
        c.update(k * dt, state(p=np.array([0, 0, -1.0]) - e, vehicle=v), sp_sat)
    assert c.integral_ned_mps2[2] < z0[2]


def test_set_gains_is_bumpless_and_validated():
    v = no_drag(CF)
    c = SE3Controller(v, gains=SE3Gains(ki_pos=20.0))
    st_ = state(p=(0.01, 0.0, -1.0), vehicle=v)
    for k in range(20):
        c.update(k * 0.002, st_, setpoint(vehicle=v))
    z = c.integral_ned_mps2
    assert z[0] > 0
    c.set_gains(SE3Gains(ki_pos=5.0, i_max_mps2=(z[0] / 2, 1.0, 1.0)))
    np.testing.assert_allclose(c.integral_ned_mps2, [z[0] / 2, 0, 0])   # clamped, kept
    assert c.gains.ki_pos == (5.0, 5.0, 5.0) and c.counters.calls == 20
    bad = SE3Gains(kR=1024.0, kw=64.0, k_motor=0.0)     # unstable with the 72 ms lag
    with pytest.raises(ValueError, match='Routh-Hurwitz'):
        c.set_gains(bad)
    assert c.gains.ki_pos == (5.0, 5.0, 5.0)             # unchanged
    c.set_gains(c.gains, drag_aware=False)
    assert not c.drag_aware


def test_tilt_and_feedback_limits():
    v = no_drag(CF)
    g = SE3Gains(tilt_max_rad=0.5, a_fb_max_mps2=3.0)
    c = SE3Controller(v, gains=g)
    c.update(0.0, state(vehicle=v), setpoint(a=(50.0, 0, 0), vehicle=v))
    out = c.last_output
    b3 = out.R_ned_frd_des[:, 2]
    assert out.tilt_limited
    np.testing.assert_allclose(np.arccos(b3 @ E3), 0.5, rtol=1e-9)
    c = SE3Controller(v, gains=g)
    c.update(0.0, state(p=(5.0, 0, -1), vehicle=v), setpoint(vehicle=v))
    out = c.last_output
    assert out.feedback_limited
    np.testing.assert_allclose(out.force_ned_n, v.mass_kg * np.array([-3.0, 0, -GRAVITY_MPS2]),
                               rtol=1e-12)


# ---------------------------------------------------------------------------
# motor-lag compensation
# ---------------------------------------------------------------------------

@pytest.mark.parametrize('name', sorted(VEHICLES))
def test_lag_feed_forward_inverts_the_first_order_motor(name):
    """With rotor speeds on the allocated value, u = w_c + tau dw_ff/dt, tau the spin-up
    or spin-down constant by the sign (x500 has different ones)."""
    v = VEHICLES[name]
    tau_up, tau_down = v.motor_time_constants_s
    c = SE3Controller(v, gains=SE3Gains(k_motor=0.0, motor_lag_ff=1.0))
    wh = v.hover_rotor_speed_radps
    dt = 0.002
    for rate, tau in ((+100.0, tau_up), (-100.0, tau_down)):
        c.reset()
        for k in range(3):
            sp = setpoint(rotor=np.full(4, wh + rate * k * dt), vehicle=v)
            cmd = c.update(k * dt, state(vehicle=v), sp)
        w_c = c.last_output.rotor_speeds_alloc_radps
        np.testing.assert_allclose(w_c, wh, rtol=1e-12)
        np.testing.assert_allclose(cmd.rotor_speeds_radps, wh + tau * rate, rtol=1e-9)


def test_motor_speed_feedback():
    v = VEHICLES['x500']
    tau_up, tau_down = v.motor_time_constants_s
    c = SE3Controller(v, gains=default_gains('x500').replace(k_motor=2.0, motor_lag_ff=0.0))
    wh = v.hover_rotor_speed_radps
    w_meas = wh + np.array([-10.0, -10.0, 10.0, 10.0])
    cmd = c.update(0.0, state(rotor=w_meas, vehicle=v), setpoint(vehicle=v))
    w_c = c.last_output.rotor_speeds_alloc_radps
    # Desired rate (1 + k)(w_c - w)/tau_up, realised with tau_up (speed up) or tau_down.
    rate = 3.0 * (w_c - w_meas) / tau_up
    expect = w_meas + np.where(rate >= 0, tau_up, tau_down) * rate
    np.testing.assert_allclose(cmd.rotor_speeds_radps, expect, rtol=1e-12)


# ---------------------------------------------------------------------------
# robustness and contract
# ---------------------------------------------------------------------------

finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=150)
@given(st.lists(finite, min_size=3, max_size=3), st.lists(finite, min_size=3, max_size=3),
       st.lists(st.floats(-1, 1), min_size=4, max_size=4),
       st.lists(finite, min_size=3, max_size=3), st.lists(st.floats(0, 3000), min_size=4,
                                                          max_size=4),
       st.sampled_from(sorted(VEHICLES)))
def test_any_state_gives_finite_speeds_in_limits(p, v_frd, q, om, w, name):
    qa = np.array(q)
    if np.linalg.norm(qa) < 1e-3:
        return
    v = VEHICLES[name]
    c = SE3Controller(v)
    for k in range(2):
        cmd = c.update(0.002 * k, state(p=p, v_frd=v_frd, q=qa / np.linalg.norm(qa), omega=om,
                                        rotor=w, vehicle=v), setpoint(vehicle=v))
        u = cmd.rotor_speeds_radps
        assert np.all(np.isfinite(u))
        assert np.all(u >= v.rotor_speed_min_radps) and np.all(u <= v.rotor_speed_max_radps)


def test_bad_inputs_raise_with_the_field_and_shape():
    c = SE3Controller(CF)
    with pytest.raises(ValueError, match=r'state\.p_ned_m must have shape \(3,\)'):
        c.update(0.0, state(p=(0, 0)), setpoint())
    with pytest.raises(ValueError, match=r'state\.omega_frd_radps must be finite'):
        c.update(0.0, state(omega=(0, np.nan, 0)), setpoint())
    with pytest.raises(ValueError, match=r'setpoint\.alpha_frd_des_radps2 must be finite'):
        c.update(0.0, state(), setpoint(alpha=(np.inf, 0, 0)))
    with pytest.raises(ValueError, match=r'setpoint\.rotor_speeds_radps must have shape \(4,\)'):
        c.update(0.0, state(), setpoint(rotor=np.ones(3)))
    with pytest.raises(ValueError, match='t must be finite'):
        c.update(np.nan, state(), setpoint())
    with pytest.raises(ValueError, match='non-zero'):
        c.update(0.0, state(q=(0, 0, 0, 0)), setpoint())
    with pytest.raises(ValueError, match='VehicleParams'):
        SE3Controller({'mass': 1})
    with pytest.raises(ValueError, match='SE3Gains'):
        SE3Controller(CF, gains={'kp_pos': 1})


def test_deterministic():
    """Same inputs, same outputs, bit for bit (no randomness, no wall clock)."""
    rng = np.random.default_rng(7)
    seq = [(0.002 * k, state(p=rng.normal(size=3) * 0.1 + [0, 0, -1],
                             v_frd=rng.normal(size=3) * 0.3,
                             q=q_of(Rotation.from_rotvec(rng.normal(size=3) * 0.2).as_matrix()),
                             omega=rng.normal(size=3),
                             rotor=CF.hover_rotor_speed_radps + rng.normal(size=4) * 50),
            setpoint(rotor=CF.hover_rotor_speed_radps + rng.normal(size=4) * 5))
           for k in range(50)]
    outs = []
    for _ in range(2):
        c = SE3Controller(CF)
        outs.append([c.update(t, s, p).rotor_speeds_radps for t, s, p in seq])
    assert all(np.array_equal(a, b) for a, b in zip(*outs))


# ---------------------------------------------------------------------------
# the compiled kernel (quad_control._kernels, issue 8)
# ---------------------------------------------------------------------------

from quad_control import _kernels as K   # noqa: E402
from quad_control import se3 as se3_module   # noqa: E402
from quad_core.jit import JIT_ENABLED   # noqa: E402

needs_jit = pytest.mark.skipif(not JIT_ENABLED, reason='numba off: only the interpreted kernel')


KI = load_interpreted('quad_control._kernels')
assert not hasattr(KI.update, 'py_func') and hasattr(K.update, 'py_func') == JIT_ENABLED


def kernel_inputs(v, rng, scale):
    """12 input arrays of a random (state, setpoint) pair for the update kernel."""
    wh = v.hover_rotor_speed_radps
    q = rng.normal(size=4)
    q_d = np.r_[1.0, rng.normal(size=3) * 0.2]
    return [rng.normal(size=3) * scale + [0, 0, -1], rng.normal(size=3) * scale,
            q / np.linalg.norm(q),
            rng.normal(size=3) * scale, np.abs(wh + rng.normal(size=4) * 0.2 * wh * scale),
            rng.normal(size=3) + [0, 0, -1], rng.normal(size=3), rng.normal(size=3) * 2 * scale,
            q_d / np.linalg.norm(q_d), rng.normal(size=3), rng.normal(size=3) * 3 * scale,
            wh + rng.normal(size=4) * 5 * scale]


def assert_close_to_scale(a, b, rtol=1e-12):
    a, b = np.asarray(a, float), np.asarray(b, float)
    np.testing.assert_allclose(a, b, rtol=0, atol=rtol * max(1.0, float(np.abs(b).max())))


@needs_jit
@settings(max_examples=60)
@given(st.integers(0, 2 ** 32 - 1), st.sampled_from(sorted(VEHICLES)), st.booleans(),
       st.sampled_from([0.05, 1.0, 10.0]), st.sampled_from(['default', 'generic', 'ff']))
def test_compiled_and_interpreted_kernel_agree(seed, name, drag_aware, scale, gains):
    """Same kernel, compiled (numba) and as plain Python (on arrays, and on the lists
    the interpreted controller passes): outputs, memory and counters agree to 1e-12
    of their scale over a few steps (integrator, lag feed-forward memory)."""
    rng = np.random.default_rng(seed)
    v = VEHICLES[name]
    g = {'default': default_gains(name), 'generic': SE3Gains(),
         'ff': default_gains(name).replace(motor_lag_ff=0.5)}[gains]
    P = se3_module._pack(v, g, drag_aware)
    runs = []
    for kind in ('compiled', 'py_arrays', 'py_lists'):
        fn = K.update if kind == 'compiled' else KI.update
        lists = kind == 'py_lists'
        S = [0.0] * K.N_S if lists else np.zeros(K.N_S)
        cnt = [0] * K.N_COUNTERS if lists else np.zeros(K.N_COUNTERS, dtype=np.int64)
        Pk, Minv, Mix = ((P.tolist(), v.mixer_inv.tolist(), v.mixer.tolist()) if lists
                         else (P, v.mixer_inv, v.mixer))
        r = np.random.default_rng(seed)
        outs = []
        for k in range(3):
            x = kernel_inputs(v, r, scale)
            out = np.zeros(K.N_OUT)
            assert fn(0.002 * k, v.weight_n, *(a.tolist() if lists else a for a in x), Pk,
                      Minv, Mix, S, cnt, out) == K.OK
            outs.append((out, np.array(S, float), np.array(cnt)))
        runs.append(outs)
    for other in runs[1:]:
        for (o1, s1, c1), (o2, s2, c2) in zip(runs[0], other):
            assert_close_to_scale(o1[K.O_U:K.O_U + 4], o2[K.O_U:K.O_U + 4])
            for lo_, hi_ in ((0, K.O_WRENCH), (K.O_WRENCH, K.O_WRENCH + 4),
                             (K.O_WRENCH + 4, K.O_COUNTERS)):
                assert_close_to_scale(o1[lo_:hi_], o2[lo_:hi_])
            np.testing.assert_array_equal(o1[K.O_COUNTERS:], o2[K.O_COUNTERS:])
            assert_close_to_scale(s1, s2)
            np.testing.assert_array_equal(c1, c2)


@needs_jit
@settings(max_examples=30)
@given(st.lists(st.floats(-5, 5), min_size=3, max_size=3),
       st.lists(st.floats(-5, 5), min_size=3, max_size=3),
       st.lists(st.floats(0, 3000), min_size=4, max_size=4), st.sampled_from(sorted(VEHICLES)))
def test_compiled_and_interpreted_aero_agree(v_frd, om, w, name):
    v = VEHICLES[name]
    P = se3_module._pack(v, default_gains(name), True)
    o1, o2 = np.zeros(6), np.zeros(6)
    K.aero_wrench(P, np.array(v_frd), np.array(om), np.array(w), o1)
    KI.aero_wrench(P.tolist(), v_frd, om, w, o2)
    assert_close_to_scale(o1[:3], o2[:3])
    assert_close_to_scale(o1[3:], o2[3:])


def test_interpreted_controller_in_a_fresh_process_matches():
    """QUAD_FLIGHT_NO_JIT=1 (no numba, the whole plain-Python path of SE3Controller)
    gives the commands and outputs of this process to 1e-12 of their scale."""
    import json
    import os
    import subprocess
    import sys
    code = '''
import json, sys
import numpy as np
sys.path.insert(0, {root!r})
from quad_core.jit import JIT_ENABLED
assert not JIT_ENABLED
from test_se3 import deterministic_run
print(json.dumps(deterministic_run()))
'''.format(root=os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, QUAD_FLIGHT_NO_JIT='1')
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, env=env,
                       timeout=120, cwd=repo)
    assert r.returncode == 0, r.stderr
    theirs = json.loads(r.stdout.strip().splitlines()[-1])
    ours = deterministic_run()
    assert len(theirs) == len(ours)
    for a, b in zip(ours, theirs):
        for key in a:
            assert_close_to_scale(b[key], a[key])


def deterministic_run():
    """Commands and outputs of a seeded sequence (both vehicles, drag-aware or not,
    saturating and not, time gaps and a step back): plain lists, for JSON."""
    rng = np.random.default_rng(11)
    res = []
    for name in sorted(VEHICLES):
        v = VEHICLES[name]
        for drag_aware in (True, False):
            c = SE3Controller(v, drag_aware=drag_aware)
            t = 0.0
            for k in range(30):
                t += (0.002, 0.002, 0.002, 0.3, -0.01)[k % 5]
                scale = (0.05, 1.0, 10.0)[k % 3]
                x = kernel_inputs(v, rng, scale)
                z3 = np.zeros(3)
                flat = TrajectorySample(0.0, x[5], x[6], x[7], z3, z3, 0.0, 0.0, 0.0)
                sp = Setpoint(flat, x[8], x[9], x[10], v.weight_n, np.zeros(3), x[11])
                cmd = c.update(t, VehicleState(*x[:5]), sp)
                o = c.last_output
                res.append({'cmd': cmd.rotor_speeds_radps.tolist(),
                            'R_d': o.R_ned_frd_des.ravel().tolist(), 'T': [o.thrust_n],
                            'M': o.torque_frd_nm.tolist(), 'z': o.integral_ned_mps2.tolist(),
                            'wa': o.wrench_achieved.tolist(),
                            'flags': [float(o.saturated), float(o.integrator_frozen),
                                      o.rollpitch_scale, o.yaw_scale, *o.counter_values]})
    return res


def test_inputs_of_any_numeric_kind_give_the_same_command():
    """Lists, int arrays, read-only and strided arrays are converted like float arrays
    (the compiled kernel's signature refuses them, the controller converts)."""
    v = CF
    base = state(p=(0.1, -0.2, -1.1), v_frd=(0.3, 0.0, -0.1), omega=(0.1, 0.2, -0.3))
    sp = setpoint(a=(0.5, 0.0, 0.0))

    def cmd_of(st_, sp_):
        c = SE3Controller(v)
        c.update(0.0, st_, sp_)
        return c.update(0.002, st_, sp_).rotor_speeds_radps, c.last_output

    ref, ref_out = cmd_of(base, sp)
    ro = np.array(base.p_ned_m)
    ro.setflags(write=False)
    strided = np.zeros(6)
    strided[::2] = base.v_frd_mps
    variants = [dataclasses.replace(base, p_ned_m=list(base.p_ned_m)),
                dataclasses.replace(base, omega_frd_radps=(0.1, 0.2, -0.3)),
                dataclasses.replace(base, q_ned_frd=np.array([1, 0, 0, 0])),   # int array
                dataclasses.replace(base, p_ned_m=ro),
                dataclasses.replace(base, v_frd_mps=strided[::2]),
                dataclasses.replace(base,
                                    rotor_speeds_radps=base.rotor_speeds_radps.astype(np.float32))]
    for st_ in variants:
        u, out = cmd_of(st_, sp)
        if st_.rotor_speeds_radps.dtype == np.float32:
            np.testing.assert_allclose(u, ref, rtol=1e-6)
        else:
            np.testing.assert_array_equal(u, ref)
            np.testing.assert_array_equal(out.force_ned_n, ref_out.force_ned_n)


def test_failed_update_changes_nothing():
    """A rejected input (shape, NaN, zero quaternion) leaves the integrator, the
    time and feed-forward memory, the counters and last_output as they were."""
    def run(bad):
        c = SE3Controller(CF, gains=SE3Gains(ki_pos=20.0))
        st_ = state(p=(0.02, 0.0, -1.0))
        c.update(0.0, st_, setpoint(rotor=np.full(4, 2000.0)))
        before = c.last_output
        if bad is not None:
            with pytest.raises(ValueError):
                c.update(0.002, bad, setpoint(rotor=np.full(4, 2100.0)))
            assert c.last_output is before
        cmd = c.update(0.004, st_, setpoint(rotor=np.full(4, 2100.0)))
        return cmd.rotor_speeds_radps, c.integral_ned_mps2, c.counters
    ref = run(None)
    for bad in (state(p=(0, 0)), state(omega=(0, np.nan, 0)), state(q=(0, 0, 0, 0)),
                state(p=[[0, 0, -1]])):
        u, z, n = run(bad)
        np.testing.assert_array_equal(u, ref[0])
        np.testing.assert_array_equal(z, ref[1])
        assert n == ref[2]


def test_last_output_types_and_laziness():
    """ControlOutput keeps its field types (floats, bools, int counters, arrays) and
    is built once per update, from that update only."""
    c = SE3Controller(CF)
    assert c.last_output is None
    cmd1 = c.update(0.0, state(p=(0.03, 0, -1)), setpoint())
    u1 = cmd1.rotor_speeds_radps.copy()
    c.update(0.002, state(), setpoint())
    o2 = c.last_output
    assert c.last_output is o2
    cmd3 = c.update(0.004, state(p=(5.0, 0, -1)), setpoint())
    o3 = c.last_output
    assert o3 is not o2 and o3.t_s == 0.004 and o2.t_s == 0.002
    assert o3.pos_limited and not o2.pos_limited
    np.testing.assert_array_equal(o3.rotor_speeds_cmd_radps, cmd3.rotor_speeds_radps)
    # Each update has its own buffer: earlier commands and outputs stay as they were.
    np.testing.assert_array_equal(cmd1.rotor_speeds_radps, u1)
    assert not np.array_equal(u1, cmd3.rotor_speeds_radps)
    for f in ('t_s', 'thrust_n', 'rollpitch_scale', 'yaw_scale'):
        assert type(getattr(o3, f)) is float, f
    for f in ('thrust_clamped', 'thrust_limited', 'tilt_limited', 'pos_limited',
              'feedback_limited', 'rate_limited', 'lag_comp_saturated', 'integrator_frozen'):
        assert type(getattr(o3, f)) is bool, f
    assert o3.counter_values == (3, 0, 0, 0, 0, 0, 0) == dataclasses.astuple(c.counters)
    assert all(type(x) is int for x in o3.counter_values)
    assert o3.R_ned_frd_des.shape == (3, 3) and o3.wrench_achieved.shape == (4,)
    np.testing.assert_allclose(o3.R_ned_frd_des.T @ o3.R_ned_frd_des, np.eye(3), atol=1e-14)
    with pytest.raises(dataclasses.FrozenInstanceError):
        o3.thrust_n = 1.0
    # Built without __init__ (cheaper): exactly the dataclass's fields.
    assert set(vars(o3)) == {f.name for f in dataclasses.fields(se3_module.ControlOutput)}
    o3b = se3_module.ControlOutput(**vars(o3))
    assert repr(o3b) == repr(o3)
    c.reset()
    assert c.last_output is None

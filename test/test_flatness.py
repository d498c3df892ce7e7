"""Differential flatness (quad_planner.flatness) and feasibility
(quad_planner.feasibility).

Oracles: scipy's Rotation (ZYX Euler angles), finite differences of the map's
own outputs along trajectories, the simulator's equations of motion
(quad_sim.dynamics.QuadDynamics.state_derivative) and open-loop flights through
the simulator with the flatness rotor speeds as the only input.

Open-loop setup (the check the issue asks for): Crazyflie, 5 s aggressive
minimum-snap trajectory (peak 2.9 m/s, 5.6 m/s^2, 34 deg tilt), RK4 at 2 ms,
motor lag ON in the simulator with the lag compensation w + tau w_dot in the
commands, no feedback at all. Measured end errors: 0.36 mm (drag off), 0.45 mm
(rotor drag on, drag-aware map); controls: 6.4 m with drag on and the drag-free
map, 20 m with lag on but not compensated.
"""
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings, strategies as st
from scipy.spatial.transform import Rotation

from helpers_jit import load_interpreted
from quad_core.constants import GRAVITY_MPS2
from quad_core.frames import quat_to_dcm, vee
from quad_core.types import MotorCommand, TrajectorySample, VehicleState
from quad_core.vehicle import load_vehicle
from quad_planner.feasibility import (FeasibilityError, FeasibilityLimits, check_feasibility,
                                      ensure_feasible)
from quad_planner.flatness import (FlatnessSingularityError, FlatState, flat_state,
                                   flat_state_batch, flat_to_setpoint, flat_to_setpoints,
                                   motor_command_with_lag, open_loop_commands,
                                   thrust_roll_pitch_from_acceleration)
from quad_planner.minsnap import MinSnapTrajectory
from quad_planner.trajectories import Figure8, Hover, Line, TimeScaled, Trajectory, YawMode

CF = load_vehicle('crazyflie')
E3 = np.array([0.0, 0.0, 1.0])
W_AGGR = np.array([[0, 0, -1], [1.5, 1.0, -1.6], [3.0, 0, -1], [1.5, -1.0, -0.5], [0, 0, -1.0]])
AGGRESSIVE = MinSnapTrajectory(W_AGGR, [1.25] * 4, yaw=[0.0, 1.0, 2.0, 1.0, 0.0])


def make(a, j=(0, 0, 0), s=(0, 0, 0), v=(0, 0, 0), yaw=0.0, dyaw=0.0, ddyaw=0.0, p=(0, 0, -1)):
    f = lambda x: np.array(x, dtype=float)  # noqa: E731
    return TrajectorySample(0.0, f(p), f(v), f(a), f(j), f(s), float(yaw), float(dyaw), float(ddyaw))


vec = lambda lim: st.tuples(*[st.floats(-lim, lim)] * 3)  # noqa: E731
samples = st.builds(make, vec(8.0), vec(20.0), vec(100.0), vec(3.0), st.floats(-math.pi, math.pi),
                    st.floats(-3, 3), st.floats(-10, 10))


def upright_enough(s):
    f = GRAVITY_MPS2 * E3 - s.a_ned_mps2
    return f[2] > 0.3 * np.linalg.norm(f)


# ---------------------------------------------------------------------------
# geometry of the map
# ---------------------------------------------------------------------------


@settings(max_examples=150)
@given(samples, st.booleans())
def test_attitude_orthonormal_thrust_along_body_z_and_zyx_yaw(s, drag):
    assume(upright_enough(s))
    fs = flat_state(s, CF, drag=drag)
    R = fs.R_ned_frd
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    if not drag:
        # -T z_b = m (a - g e3): the body z axis is parallel to the thrust
        np.testing.assert_allclose(-fs.thrust_n * R[:, 2], CF.mass_kg * (s.a_ned_mps2 - GRAVITY_MPS2 * E3),
                                   atol=1e-12)
    yaw = Rotation.from_matrix(R).as_euler('ZYX')[0]
    assert math.cos(yaw - s.yaw_rad) == pytest.approx(1.0, abs=1e-12)
    sp = flat_to_setpoint(s, CF, drag=drag)
    np.testing.assert_allclose(quat_to_dcm(sp.q_ned_frd_des), R, atol=1e-12)
    assert sp.thrust_n == fs.thrust_n and sp.flat is s


@settings(max_examples=100)
@given(samples, st.booleans())
def test_map_satisfies_the_simulator_equations_of_motion(s, drag):
    """Oracle: the simulator's own derivative at the flatness state. With the
    flatness rotor speeds, the vehicle's acceleration must be the sample's and its
    angular acceleration alpha (rotor drag included when drag=True)."""
    from quad_sim.dynamics import DynamicsConfig, QuadDynamics
    assume(upright_enough(s))
    fs = flat_state(s, CF, drag=drag)
    # no clipping by the map (w^2 < 0) or by the simulator's command clamp
    assume(np.all(fs.rotor_speeds_sq > CF.rotor_speed_min_radps ** 2))
    assume(np.all(fs.rotor_speeds_radps < CF.rotor_speed_max_radps))
    dyn = QuadDynamics(CF, DynamicsConfig(rotor_drag=drag, body_drag=False, motor_lag=False,
                                          ground=False))
    R = fs.R_ned_frd
    v_b = R.T @ s.v_ned_mps
    sp = flat_to_setpoint(s, CF, drag=drag)
    state = VehicleState(s.p_ned_m, v_b, sp.q_ned_frd_des, fs.omega_frd_radps, fs.rotor_speeds_radps)
    d = dyn.state_derivative(state, MotorCommand(fs.rotor_speeds_radps))
    a_ned = R @ (d[3:6] + np.cross(fs.omega_frd_radps, v_b))
    np.testing.assert_allclose(a_ned, s.a_ned_mps2, atol=1e-9)
    np.testing.assert_allclose(d[10:13], fs.alpha_frd_radps2, atol=1e-6)
    np.testing.assert_allclose(d[0:3], s.v_ned_mps, atol=1e-12)


def _fd_rates(tr, t, drag, h=1e-5):
    a, b, c = (flat_state(tr.sample(x), CF, drag) for x in (t - h, t, t + h))
    Rd = (c.R_ned_frd - a.R_ned_frd) / (2 * h)
    Om = b.R_ned_frd.T @ Rd
    w_fd = vee(0.5 * (Om - Om.T))
    al_fd = (c.omega_frd_radps - a.omega_frd_radps) / (2 * h)
    return b, w_fd, al_fd


FIG8_FAST = Figure8([0, 0, -1], 1.0, 0.5, 2.0, yaw='follow_velocity')   # 4 m/s, fast yaw


@pytest.mark.parametrize('tr,drag,tol', [
    (AGGRESSIVE, False, 1e-8), (FIG8_FAST, False, 1e-7),
    # drag map: Sdot, Sddot without the torque-rate part (module docstring); measured
    # consistency 1e-5 (min-snap) and 4e-4 (fast figure-8 with large yaw torques)
    (AGGRESSIVE, True, 5e-5), (FIG8_FAST, True, 1e-3)],
    ids=['minsnap', 'figure8', 'minsnap-drag', 'figure8-drag'])
def test_rates_and_angular_acceleration_match_finite_differences(tr, drag, tol):
    """omega = vee(R^T dR/dt) and alpha = d omega/dt by central differences."""
    for t in np.linspace(0.2, 4.8, 12):
        b, w_fd, al_fd = _fd_rates(tr, t, drag)
        sw = 1 + np.max(np.abs(b.omega_frd_radps))
        sa = 1 + np.max(np.abs(b.alpha_frd_radps2))
        np.testing.assert_allclose(b.omega_frd_radps, w_fd, atol=tol * sw)
        np.testing.assert_allclose(b.alpha_frd_radps2, al_fd, atol=tol * sa)


def test_seed_flat_representation_agrees_with_general_map():
    """doc 000 "Flat representation - II" (rewritten for NED) vs the general map."""
    rng = np.random.default_rng(0)
    for _ in range(50):
        a = rng.uniform(-6, 6, 3)
        yaw = rng.uniform(-math.pi, math.pi)
        T, roll, pitch = thrust_roll_pitch_from_acceleration(a, yaw, CF.mass_kg)
        fs = flat_state(make(a, yaw=yaw), CF)
        assert T == pytest.approx(fs.thrust_n, rel=1e-12)
        R = Rotation.from_euler('ZYX', [yaw, pitch, roll]).as_matrix()
        np.testing.assert_allclose(R, fs.R_ned_frd, atol=1e-12)
    # signs in NED/FRD: accelerating North pitches the nose down, East rolls right
    _, roll, pitch = thrust_roll_pitch_from_acceleration([2.0, 0, 0], 0.0, 1.0)
    assert pitch < 0 and roll == pytest.approx(0.0)
    _, roll, pitch = thrust_roll_pitch_from_acceleration([0, 2.0, 0], 0.0, 1.0)
    assert roll > 0 and pitch == pytest.approx(0.0)
    T, _, _ = thrust_roll_pitch_from_acceleration([0, 0, -1.0], 0.0, 2.0)   # climbing
    assert T == pytest.approx(2.0 * (GRAVITY_MPS2 + 1.0))


def test_hover_and_mixer_consistency():
    s = Hover([0, 0, -1], yaw=0.7).sample(1.0)
    sp = flat_to_setpoint(s, CF)
    np.testing.assert_allclose(sp.rotor_speeds_radps, CF.hover_rotor_speed_radps, rtol=1e-12)
    np.testing.assert_allclose(sp.torque_frd_nm, 0.0, atol=1e-18)
    np.testing.assert_allclose(sp.omega_frd_des_radps, 0.0, atol=1e-15)
    ref = Rotation.from_euler('ZYX', [0.7, 0, 0]).as_quat(scalar_first=True)
    assert abs(np.dot(sp.q_ned_frd_des, ref)) == pytest.approx(1.0, abs=1e-12)
    fs = flat_state(AGGRESSIVE.sample(2.1), CF)
    np.testing.assert_allclose(CF.wrench_from_rotor_speeds(fs.rotor_speeds_radps),
                               np.concatenate([[fs.thrust_n], fs.torque_frd_nm]), rtol=1e-9, atol=1e-15)
    J = CF.inertia_frd_kg_m2
    w = fs.omega_frd_radps
    np.testing.assert_allclose(fs.torque_frd_nm, J @ fs.alpha_frd_radps2 + np.cross(w, J @ w), rtol=1e-12)


def test_drag_map_tilts_against_the_velocity():
    """Faessler: moving at constant velocity the rotor drag must be countered, so
    the thrust tilts forward (pitch < 0 flying North) and the rotors spin faster."""
    s = make([0, 0, 0], v=[3.0, 0, 0])
    nd, d = flat_state(s, CF), flat_state(s, CF, drag=True)
    pitch = Rotation.from_matrix(d.R_ned_frd).as_euler('ZYX')[1]
    assert pitch < -0.01 and nd.R_ned_frd[0, 2] == pytest.approx(0.0)
    assert d.thrust_n > nd.thrust_n
    # headwind = same airspeed: same result as flying into still air
    w = flat_state(make([0, 0, 0]), CF, drag=True, wind_ned_mps=[-3.0, 0, 0])
    np.testing.assert_allclose(w.R_ned_frd, d.R_ned_frd, atol=1e-12)


def test_lag_compensation_helper():
    t, h = 2.3, 1e-3
    c = motor_command_with_lag(AGGRESSIVE, t, CF, dt_s=h)
    w = [flat_state(AGGRESSIVE.sample(t + k * h), CF).rotor_speeds_radps for k in (-2, -1, 0, 1, 2)]
    wdot = (w[0] - 8 * w[1] + 8 * w[3] - w[4]) / (12 * h)      # 5-point stencil
    np.testing.assert_allclose(c, w[2] + CF.motor_tau_s * wdot, atol=1e-3)
    C = open_loop_commands(Hover([0, 0, -1]), CF, 0.01, duration_s=0.1)
    np.testing.assert_allclose(C, CF.hover_rotor_speed_radps, rtol=1e-12)


def test_input_validation():
    with pytest.raises(ValueError, match=r'shape \(3,\)'):
        flat_to_setpoint(TrajectorySample(0.0, np.zeros(3), np.zeros(3), np.zeros(2),
                                          np.zeros(3), np.zeros(3), 0.0, 0.0, 0.0), CF)
    with pytest.raises(ValueError, match='finite'):
        flat_to_setpoint(make([0, np.nan, 0]), CF)
    with pytest.raises(ValueError, match='yaw_rate'):
        flat_to_setpoint(make([0, 0, 0], dyaw=float('inf')), CF)
    with pytest.raises(ValueError, match='TrajectorySample'):
        flat_to_setpoint({'a': 1}, CF)
    with pytest.raises(ValueError, match='free fall'):
        flat_to_setpoint(make([0, 0, GRAVITY_MPS2]), CF)


# ---------------------------------------------------------------------------
# open loop through the simulator
# ---------------------------------------------------------------------------


def fly_open_loop(tr, rotor_drag, map_drag, compensate_lag=True, dt=2e-3):
    from quad_sim.dynamics import DynamicsConfig, QuadDynamics
    dyn = QuadDynamics(CF, DynamicsConfig(rotor_drag=rotor_drag, body_drag=False,
                                          motor_lag=True, ground=False))
    cmds = open_loop_commands(tr, CF, dt, drag=map_drag, motor_lag=compensate_lag)
    s0 = tr.sample(0.0)
    sp = flat_to_setpoint(s0, CF, drag=map_drag)
    state = VehicleState(s0.p_ned_m.copy(), np.zeros(3), sp.q_ned_frd_des,
                         sp.omega_frd_des_radps.copy(), sp.rotor_speeds_radps.copy())
    for c in cmds:
        state = dyn.step(state, MotorCommand(c), dt)
    return float(np.linalg.norm(state.p_ned_m - tr.sample(tr.duration_s).p_ned_m))


def test_aggressive_trajectory_is_aggressive_and_feasible():
    t = np.linspace(0, 5, 501)
    assert max(np.linalg.norm(AGGRESSIVE.sample(x).v_ned_mps) for x in t) > 2.5
    rep = check_feasibility(AGGRESSIVE, CF)
    assert rep.max_tilt_rad > math.radians(30)
    assert rep.max_rotor_speed_radps < CF.rotor_speed_max_radps
    # the lag-compensated commands stay inside the simulator's clamp as well
    C = open_loop_commands(AGGRESSIVE, CF, 0.01)
    assert C.max() < CF.rotor_speed_max_radps and C.min() > CF.rotor_speed_min_radps


def test_open_loop_no_drag_tracks_to_1cm():
    assert fly_open_loop(AGGRESSIVE, rotor_drag=False, map_drag=False) < 0.01


def test_open_loop_rotor_drag_with_drag_aware_map_tracks_to_1cm():
    assert fly_open_loop(AGGRESSIVE, rotor_drag=True, map_drag=True) < 0.01


def test_open_loop_controls_fail_without_drag_or_lag_model():
    # the same check fails by metres when drag or motor lag is not accounted for
    assert fly_open_loop(AGGRESSIVE, rotor_drag=True, map_drag=False) > 0.5
    assert fly_open_loop(AGGRESSIVE, rotor_drag=False, map_drag=False, compensate_lag=False) > 0.5


# ---------------------------------------------------------------------------
# feasibility
# ---------------------------------------------------------------------------

FAST = MinSnapTrajectory(W_AGGR, [0.55] * 4)


def test_too_fast_raises_naming_rotor_limit_value_time_and_place():
    with pytest.raises(FeasibilityError) as ei:
        check_feasibility(FAST, CF, dt_s=0.01)
    assert isinstance(ei.value, ValueError)
    assert {'rotor_speed_max', 'tilt', 'body_rate'} <= {v.limit for v in ei.value.violations}
    # with tilt and rate limits out of the way the rotor limit is the one reported
    loose = FeasibilityLimits(tilt_max_rad=math.radians(89), body_rate_max_radps=100.0)
    with pytest.raises(FeasibilityError) as ei:
        check_feasibility(FAST, CF, loose, dt_s=0.01)
    e = ei.value
    assert e.limit == 'rotor_speed_max'
    v = e.violations[0]
    msg = str(e)
    assert 'rotor_speed_max' in msg and f'{v.bound:.4g}' in msg and 't = ' in msg and 'p_ned' in msg
    # independent re-evaluation at the reported time
    fs = flat_state(FAST.sample(v.t_s), CF)
    assert np.sqrt(np.max(fs.rotor_speeds_sq)) == pytest.approx(v.value, rel=1e-9)
    assert v.value > CF.rotor_speed_max_radps == v.bound
    np.testing.assert_allclose(v.p_ned_m, FAST.sample(v.t_s).p_ned_m)


@pytest.mark.parametrize('limits,name', [
    (FeasibilityLimits(tilt_max_rad=math.radians(10)), 'tilt'),
    (FeasibilityLimits(body_rate_max_radps=0.5), 'body_rate'),
    (FeasibilityLimits(rotor_speed_min_radps=1700.0), 'rotor_speed_min'),
    (FeasibilityLimits(speed_max_mps=1.0), 'speed'),
])
def test_each_limit_is_named(limits, name):
    with pytest.raises(FeasibilityError, match=name) as ei:
        check_feasibility(AGGRESSIVE, CF, limits, dt_s=0.01)
    v = next(x for x in ei.value.violations if x.limit == name)
    assert v.ratio > 1.0
    fs = flat_state(AGGRESSIVE.sample(v.t_s), CF)
    got = {'tilt': fs.tilt_rad, 'body_rate': np.linalg.norm(fs.omega_frd_radps),
           'rotor_speed_min': np.min(fs.rotor_speeds_radps),
           'speed': np.linalg.norm(AGGRESSIVE.sample(v.t_s).v_ned_mps)}[name]
    assert got == pytest.approx(v.value, rel=1e-9)


def test_reverse_thrust_and_free_fall_are_reported():
    drop = Line([0, 0, -3], [0, 0, -0.5], 0.6)           # pulls down harder than gravity
    with pytest.raises(FeasibilityError) as ei:
        check_feasibility(drop, CF, dt_s=0.01)
    assert {'rotor_speed_min', 'tilt'} & {v.limit for v in ei.value.violations}

    class FreeFall(Trajectory):
        duration_s = 1.0

        def sample(self, t):
            return make([0, 0, GRAVITY_MPS2], p=(0, 0, -5 + 0.5 * GRAVITY_MPS2 * t * t))
    with pytest.raises(FeasibilityError, match='thrust: .*free fall'):
        check_feasibility(FreeFall(), CF, dt_s=0.1)


def test_slow_down_time_scales_minimally():
    tr = ensure_feasible(FAST, CF, slow_down=True, dt_s=0.01)
    assert isinstance(tr, MinSnapTrajectory)
    k = tr.duration_s / FAST.duration_s
    assert 1.0 < k < 10.0
    assert check_feasibility(tr, CF, dt_s=0.01).feasible
    assert not check_feasibility(FAST.time_scaled(k / 1.03), CF, dt_s=0.01,
                                 raise_error=False).feasible
    with pytest.raises(FeasibilityError):
        ensure_feasible(FAST, CF, dt_s=0.01)
    # an endless shape is wrapped in TimeScaled; a feasible one is returned as is
    f8 = Figure8([0, 0, -1], 1.0, 0.5, 6.0, yaw=YawMode.follow_velocity())
    slow = ensure_feasible(f8, CF, slow_down=True, dt_s=0.01)
    assert isinstance(slow, TimeScaled) and slow.scale > 1.0
    assert check_feasibility(slow, CF, dt_s=0.01).feasible
    easy = Figure8([0, 0, -1], 1.0, 0.5, 1.0)
    assert ensure_feasible(easy, CF) is easy
    with pytest.raises(FeasibilityError, match='even 1.5x slower'):
        ensure_feasible(FAST, CF, slow_down=True, max_scale=1.5, dt_s=0.01)


def test_figure8_reference_case_is_feasible_for_the_crazyflie():
    rep = check_feasibility(Figure8([0, 0, -1], 1.0, 0.5, 1.0, yaw='follow_velocity'), CF)
    assert rep.feasible and rep.horizon_s == pytest.approx(2 * math.pi)


# ---------------------------------------------------------------------------
# batch map (flat_state_batch / flat_to_setpoints) and the float fast path
# ---------------------------------------------------------------------------
# Oracle for the batch: the single-sample map, itself checked above against scipy,
# finite differences and the simulator's equations of motion. Both run the same
# compiled kernel (quad_planner._kernels._flat), so rows are equal bit for bit.

X500 = load_vehicle('x500')      # rotors 5.8 cm above the CoM: rho = sum w_i r_i has a z part
FS_FIELDS = ('R_ned_frd', 'thrust_n', 'thrust_rate_nps', 'thrust_acc_nps2', 'omega_frd_radps',
             'alpha_frd_radps2', 'torque_frd_nm', 'rotor_speeds_sq', 'rotor_speeds_radps',
             'rotor_speed_sum_radps')


# enough samples for the vectorised path (short lists go sample by sample)
HORIZON = AGGRESSIVE.sample_many(np.linspace(0.0, 5.0, 30))


def _assert_batch_is_rows(batch, singles):
    assert len(batch) == len(singles)
    for f in FS_FIELDS:
        want = np.array([np.asarray(getattr(x, f), float) for x in singles])
        got = getattr(batch, f)
        assert got.shape == want.shape, f
        assert np.array_equal(got, want), f
    assert batch.iterations.tolist() == [x.iterations for x in singles]
    # tilt_rad: np.arccos on the batch, math.acos on a sample (the same R)
    np.testing.assert_allclose(batch.tilt_rad, [x.tilt_rad for x in singles], atol=1e-13)


@settings(max_examples=40)
@given(st.lists(samples, min_size=1, max_size=5), st.booleans(),
       st.sampled_from([None, (2.0, -1.0, 0.5)]), st.sampled_from(['crazyflie', 'x500']))
def test_batch_rows_equal_the_single_sample_map(ss, drag, wind, name):
    ss = [s for s in ss if upright_enough(s)]
    assume(ss)
    ss = ss + HORIZON
    veh = CF if name == 'crazyflie' else X500
    singles = [flat_state(s, veh, drag, wind_ned_mps=wind) for s in ss]
    _assert_batch_is_rows(flat_state_batch(ss, veh, drag, wind_ned_mps=wind), singles)


@pytest.mark.parametrize('drag,wind', [(False, None), (True, None), (True, [1.5, -2.0, 0.3])])
def test_flat_to_setpoints_equals_flat_to_setpoint_along_trajectories(drag, wind, monkeypatch):
    import quad_planner.flatness as flatness
    vectorised = []     # results of the vectorised path (None: it handed over)
    batch = flatness._batch
    monkeypatch.setattr(flatness, '_batch',
                        lambda *a: vectorised.append(batch(*a)) or vectorised[-1])
    for tr, times in ((AGGRESSIVE, np.linspace(0.0, 5.0, 41)),
                      (FIG8_FAST, np.linspace(0.0, 3.0, 31)),
                      (AGGRESSIVE, np.linspace(0.0, 5.0, 5))):      # short: one by one
        ss = tr.sample_many(times)
        got = flat_to_setpoints(ss, CF, drag, wind_ned_mps=wind)
        assert len(got) == len(ss)
        for s, sp in zip(ss, got):
            ref = flat_to_setpoint(s, CF, drag, wind_ned_mps=wind)
            assert sp.flat is s
            assert sp.thrust_n == ref.thrust_n and type(sp.thrust_n) is float
            for f in ('q_ned_frd_des', 'omega_frd_des_radps', 'alpha_frd_des_radps2',
                      'torque_frd_nm', 'rotor_speeds_radps'):
                a, b = getattr(sp, f), getattr(ref, f)
                assert a.shape == b.shape and np.array_equal(a, b), f
    assert len(vectorised) == 2 and all(r is not None for r in vectorised)
    assert flat_to_setpoints([], CF, drag) == []
    assert len(flat_state_batch([], CF, drag)) == 0


@pytest.mark.parametrize('drag', [False, True])
def test_batch_raises_the_single_sample_error_of_the_first_bad_sample(drag):
    good = HORIZON
    fall = make([0, 0, GRAVITY_MPS2])
    with pytest.raises(FlatnessSingularityError, match='free fall') as ei:
        flat_to_setpoints(good + [fall, make([0, np.nan, 0])], CF, drag)
    assert ei.value.kind == 'thrust'
    # 90 deg roll about the heading: body z along y_c
    roll90 = make([0.0, -5.0, GRAVITY_MPS2])
    with pytest.raises(FlatnessSingularityError) as ei:
        flat_to_setpoints(good + [roll90], CF, drag)
    assert ei.value.kind == 'attitude'
    with pytest.raises(ValueError, match='finite'):
        flat_state_batch(good + [make([0, np.nan, 0]), fall], CF, drag)
    bad_shape = TrajectorySample(0.0, np.zeros(3), np.zeros(3), np.zeros(2), np.zeros(3),
                                 np.zeros(3), 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match=r'shape \(3,\)'):
        flat_to_setpoints(good + [bad_shape], CF, drag)
    with pytest.raises(ValueError, match='yaw_rate'):
        flat_to_setpoints(good + [make([0, 0, 0], dyaw=float('inf'))], CF, drag)
    with pytest.raises(ValueError, match='yaw_acc'):
        flat_to_setpoints(good + [TrajectorySample(0.0, *[np.zeros(3)] * 5, 0.0, 0.0, '1')],
                          CF, drag)
    with pytest.raises(ValueError, match='TrajectorySample'):
        flat_to_setpoints(good + [{'a': 1}], CF, drag)
    with pytest.raises(ValueError, match='wind_ned_mps'):
        flat_to_setpoints(good, CF, drag, wind_ned_mps=[1.0, 2.0])
    with pytest.raises(ValueError, match='max_iter'):
        flat_state_batch(good, CF, drag, max_iter=0)


def test_map_is_a_pure_function_of_the_sample():
    """No state carried between calls (no warm start, per-vehicle constants only):
    the same sample gives bit-identical results whatever was computed before."""
    s, other = AGGRESSIVE.sample(2.3), FIG8_FAST.sample(0.7)
    first = flat_state(s, CF, True)
    flat_state(other, X500, True, wind_ned_mps=[3.0, 0, 0])
    flat_state(other, CF, True)
    flat_to_setpoints([other, s], CF, True)
    again = flat_state(s, CF, True)
    fresh_vehicle = flat_state(s, load_vehicle('crazyflie'), True)
    for f in FS_FIELDS:
        assert np.array_equal(getattr(first, f), getattr(again, f)), f
        assert np.array_equal(getattr(first, f), getattr(fresh_vehicle, f)), f
    # and the per-vehicle constants do not leak between vehicles
    assert not np.allclose(flat_state(s, X500, True).rotor_speeds_radps, first.rotor_speeds_radps)


def test_open_loop_commands_match_the_single_sample_formula():
    dt, T = 0.05, 2.0
    C = open_loop_commands(AGGRESSIVE, CF, dt, duration_s=T, drag=True)
    n = round(T / dt)

    def w(t):
        return flat_state(AGGRESSIVE.sample(t), CF, True).rotor_speeds_radps
    mid = np.array([w((k + 0.5) * dt) for k in range(n)])
    grid = np.array([w(k * dt) for k in range(n + 1)])
    wdot = np.diff(grid, axis=0) / dt
    tau_up, tau_down = CF.motor_time_constants_s
    want = mid + np.where(wdot >= 0, tau_up, tau_down) * wdot
    np.testing.assert_allclose(C, want, rtol=1e-13)


# ---------------------------------------------------------------------------
# the kernel (quad_planner._kernels, issue 8): compiled = interpreted, input paths,
# cheap construction of the frozen results
# ---------------------------------------------------------------------------

import dataclasses  # noqa: E402
import pickle  # noqa: E402

import quad_planner.flatness as flatness_module  # noqa: E402
from quad_core.jit import JIT_ENABLED  # noqa: E402
from quad_core.types import Setpoint  # noqa: E402
from quad_planner import _kernels as K  # noqa: E402

needs_jit = pytest.mark.skipif(not JIT_ENABLED, reason='numba off: only the interpreted kernel')


KI = load_interpreted('quad_planner._kernels')
assert not hasattr(KI.flat_map, 'py_func') and hasattr(K.flat_map, 'py_func') == JIT_ENABLED
VEHICLES = {'crazyflie': CF, 'x500': X500}
# any sample, singular ones included (free fall, 90 deg roll, non-finite values)
raw_samples = st.builds(
    make, st.one_of(vec(8.0), st.just((0.0, 0.0, GRAVITY_MPS2)), st.just((0.0, -5.0, GRAVITY_MPS2)),
                    st.just((0.0, float('nan'), 0.0))),
    vec(20.0), vec(100.0), vec(3.0), st.floats(-math.pi, math.pi), st.floats(-3, 3),
    st.floats(-10, 10))


def kernel_args(s, veh, drag, wind, lists):
    c = flatness_module._Vehicle(veh)
    vecs = [np.array(getattr(s, k), float) for k in flatness_module._VEC_FIELDS]
    K_, Minv, w = np.array(c.K, float), np.array(c.M_inv, float), np.array(wind or (0, 0, 0), float)
    if lists:
        vecs, K_, Minv, w = [x.tolist() for x in vecs], K_.tolist(), Minv.tolist(), w.tolist()
    return (*vecs, s.yaw_rad, s.yaw_rate_radps, s.yaw_acc_radps2, K_, Minv, GRAVITY_MPS2, w,
            drag and c.has_drag, 50, 1e-12)


@needs_jit
@settings(max_examples=300)
@given(raw_samples, st.booleans(), st.sampled_from([None, (2.0, -1.0, 0.5)]),
       st.sampled_from(sorted(VEHICLES)))
def test_compiled_and_interpreted_flatness_kernels_agree(s, drag, wind, name):
    """flat_map compiled (arrays) and as plain Python (lists): the same status and
    the same result vector, bit for bit (fastmath off, same operation order)."""
    veh = VEHICLES[name]
    o1, o2 = np.full(K.N_OUT, np.nan), np.full(K.N_OUT, np.nan)
    st1 = K.flat_map(*kernel_args(s, veh, drag, wind, False), o1)
    st2 = KI.flat_map(*kernel_args(s, veh, drag, wind, True), o2)
    assert st1 == st2
    if st1 == K.OK:
        assert np.array_equal(o1, o2)
    elif st1 in (K.THRUST, K.HEADING):
        assert o1[K.O_T] == o2[K.O_T]


@needs_jit
@settings(max_examples=40)
@given(st.lists(samples, min_size=1, max_size=6), st.booleans(), st.sampled_from(sorted(VEHICLES)))
def test_compiled_and_interpreted_batch_kernels_agree(ss, drag, name):
    veh = VEHICLES[name]
    c = flatness_module._Vehicle(veh)
    cols = flatness_module._gather(ss)
    o1, o2 = np.zeros((len(ss), K.N_OUT)), np.zeros((len(ss), K.N_OUT))
    rest = (GRAVITY_MPS2,)
    b1 = K.flat_map_batch(*cols, np.array(c.K), np.array(c.M_inv), *rest, np.zeros(3),
                          drag and c.has_drag, 50, 1e-12, o1)
    b2 = KI.flat_map_batch(*[x.tolist() for x in cols], np.array(c.K).tolist(),
                           np.array(c.M_inv).tolist(),
                           *rest, [0.0] * 3, drag and c.has_drag, 50, 1e-12, o2)
    assert b1 == b2
    n = len(ss) if b1 < 0 else b1
    assert np.array_equal(o1[:n], o2[:n])


@pytest.mark.parametrize('drag', [False, True])
def test_every_input_path_gives_the_fast_path_result(drag):
    """Samples that are not float64 arrays and Python floats (lists, int arrays,
    float32 / numpy / int yaw, read-only or strided arrays, a subclass) take the
    checked path: the same result as the plain sample."""
    s = AGGRESSIVE.sample(2.1)
    ref = flat_state(s, CF, drag)
    vecs = [getattr(s, k) for k in flatness_module._VEC_FIELDS]
    ro = [x.copy() for x in vecs]
    for x in ro:
        x.setflags(write=False)
    strided = [np.repeat(x, 2)[::2] for x in vecs]

    class Sub(TrajectorySample):
        pass
    variants = [
        TrajectorySample(s.t_s, *[x.tolist() for x in vecs], s.yaw_rad, s.yaw_rate_radps,
                         s.yaw_acc_radps2),
        TrajectorySample(s.t_s, *ro, s.yaw_rad, s.yaw_rate_radps, s.yaw_acc_radps2),
        TrajectorySample(s.t_s, *strided, s.yaw_rad, s.yaw_rate_radps, s.yaw_acc_radps2),
        TrajectorySample(s.t_s, *vecs, np.float64(s.yaw_rad), s.yaw_rate_radps,
                         s.yaw_acc_radps2),
        Sub(s.t_s, *vecs, s.yaw_rad, s.yaw_rate_radps, s.yaw_acc_radps2),
    ]
    for v in variants:
        got = flat_state(v, CF, drag)
        for f in FS_FIELDS:
            assert np.array_equal(getattr(got, f), getattr(ref, f)), (f, v)
    # integer and float32 inputs: the same as their float64 values
    q = TrajectorySample(0.0, np.array([0, 0, -1]), np.array([1, 0, 0]), np.array([1, 2, 0]),
                         np.zeros(3, dtype=np.float32), np.zeros(3), 1, True, np.float32(0.5))
    f = TrajectorySample(0.0, np.array([0.0, 0, -1]), np.array([1.0, 0, 0]),
                         np.array([1.0, 2, 0]), np.zeros(3), np.zeros(3), 1.0, 1.0, 0.5)
    for a, b in zip((flat_state(q, CF, drag), flat_to_setpoint(q, CF, drag)),
                    (flat_state(f, CF, drag), flat_to_setpoint(f, CF, drag))):
        for fld in dataclasses.fields(a):
            if fld.name != 'flat':
                assert np.array_equal(getattr(a, fld.name), getattr(b, fld.name)), fld.name
    # numpy integer scalars are not accepted as yaw (as before)
    with pytest.raises(ValueError, match='yaw_rad'):
        flat_to_setpoint(TrajectorySample(0.0, *[np.zeros(3)] * 5, np.int64(1), 0.0, 0.0), CF, drag)


def test_results_are_ordinary_frozen_dataclasses():
    """The fast construction (filling __dict__) makes the same objects as the
    dataclass constructors: fields, repr, frozenness, replace, pickling."""
    s = AGGRESSIVE.sample(1.3)
    sp = flat_to_setpoint(s, CF, True)
    ref = Setpoint(*[getattr(sp, f.name) for f in dataclasses.fields(Setpoint)])
    assert repr(sp) == repr(ref) and vars(sp).keys() == vars(ref).keys()
    assert type(sp.thrust_n) is float and sp.flat is s
    with pytest.raises(dataclasses.FrozenInstanceError):
        sp.thrust_n = 1.0
    assert dataclasses.replace(sp, thrust_n=1.0).thrust_n == 1.0
    back = pickle.loads(pickle.dumps(sp))
    assert np.array_equal(back.q_ned_frd_des, sp.q_ned_frd_des) and back.thrust_n == sp.thrust_n
    fs = flat_state(s, CF, True)
    assert type(fs.iterations) is int and type(fs.thrust_n) is float and fs.R_ned_frd.shape == (3, 3)
    assert repr(fs) == repr(FlatState(*[getattr(fs, f.name) for f in dataclasses.fields(FlatState)]))
    # each vector is its own (non-overlapping) array: writing one leaves the others
    sp.omega_frd_des_radps[:] = 0.0
    assert np.array_equal(sp.q_ned_frd_des, ref.q_ned_frd_des) and sp.thrust_n == ref.thrust_n


def test_plain_dataclass_check_falls_back_for_other_dataclasses():
    from quad_planner.trajectories import _plain_dataclass

    @dataclasses.dataclass(frozen=True)
    class A:
        x: float

    @dataclasses.dataclass(frozen=True)
    class B:
        x: float

        def __post_init__(self):
            pass

    @dataclasses.dataclass(frozen=True, slots=True)
    class C:
        x: float

    @dataclasses.dataclass(frozen=True)
    class D:
        x: float
        y: float = dataclasses.field(init=False, default=0.0)
    assert _plain_dataclass(A, ('x',)) and not _plain_dataclass(A, ('y',))
    assert not any(_plain_dataclass(c, ('x',)) for c in (B, C, D, int))
    assert flatness_module._FAST_SETPOINT and flatness_module._FAST_STATE

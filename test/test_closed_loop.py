"""Closed loop: SE3Controller + quad_sim.dynamics (+ the planner's trajectories and
flatness map), 1 kHz physics, 500 Hz control, rotor drag, body drag and motor lag on.

Reference numbers (RotorPy 3.0's SE3 controller, Crazyflie, drag on): RMS position
error 1.5 cm on a 1 m / 1 m/s circle and 4.6 cm on the figure-8 x = sin t,
y = 0.5 sin 2t. This stack achieves far less (drag-aware feed-forward from the flat
outputs, starting on the reference): the tracking tests print what they get and assert
about 10x of what was measured, so that a regression of the controller, the flatness map
or the dynamics fails them. The flights are deterministic (same numbers on every run,
with and without numba, whatever the load), so the margins are for platform round-off
and small legitimate changes, not for noise. Measured values are in the comments
(issue 14).
Disturbance tests check the physics of the result, not just a small error: the
integral term must equal the force the disturbance needs (20 % extra weight,
drag of a 3 m/s wind).
"""
import dataclasses
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from quad_control.se3 import SE3Controller
from quad_core.constants import GRAVITY_MPS2
from quad_core.frames import quat_to_dcm
from quad_core.types import VehicleState
from quad_core.vehicle import load_vehicle
from quad_planner.flatness import flat_to_setpoint
from quad_planner.trajectories import Circle, Figure8, Hover
from quad_sim.dynamics import DynamicsConfig, QuadDynamics

DT_CTRL = 0.002    # 500 Hz control
DT_SIM = 0.001     # 1 kHz physics
CF = load_vehicle('crazyflie')
X500 = load_vehicle('x500')
P_HOVER = np.array([0.0, 0.0, -1.0])   # 1 m up


@dataclasses.dataclass
class Flight:
    t: np.ndarray           # control times [s]
    err: np.ndarray         # (n, 3) position error p - p_ref, NED [m]
    tilt: np.ndarray        # (n,) angle between body z and NED z [rad]
    ctrl: SE3Controller
    dyn: QuadDynamics
    state: VehicleState     # final state
    update_s: float         # mean wall time per controller update
    wall_s: float

    @property
    def e(self):
        return np.linalg.norm(self.err, axis=1)

    @property
    def rms(self):
        return float(np.sqrt(np.mean(self.e ** 2)))

    def after(self, t_s):
        return self.e[self.t >= t_s]


def on_reference(sp) -> VehicleState:
    """The state that exactly matches a Setpoint (position, velocity, attitude,
    body rates and rotor speeds)."""
    R = quat_to_dcm(sp.q_ned_frd_des)
    return VehicleState(sp.flat.p_ned_m.copy(), R.T @ sp.flat.v_ned_mps, sp.q_ned_frd_des.copy(),
                        sp.omega_frd_des_radps.copy(), sp.rotor_speeds_radps.copy())


def fly(vehicle, duration_s, setpoint_at, *, init=None, sim_vehicle=None,
        config=DynamicsConfig(), gains=None, drag_aware=True) -> Flight:
    dyn = QuadDynamics(sim_vehicle or vehicle, config)
    ctrl = SE3Controller(vehicle, gains, drag_aware=drag_aware)
    n = int(round(duration_s / DT_CTRL))
    sub = int(round(DT_CTRL / DT_SIM))
    st = init if init is not None else on_reference(setpoint_at(0.0))
    t = np.arange(n) * DT_CTRL
    err = np.zeros((n, 3))
    tilt = np.zeros(n)
    t_upd = 0.0
    w0 = time.perf_counter()
    for k in range(n):
        sp = setpoint_at(t[k])
        err[k] = st.p_ned_m - sp.flat.p_ned_m
        tilt[k] = np.arccos(np.clip(quat_to_dcm(st.q_ned_frd)[2, 2], -1.0, 1.0))
        t0 = time.perf_counter()
        cmd = ctrl.update(t[k], st, sp)
        t_upd += time.perf_counter() - t0
        for _ in range(sub):
            st = dyn.step(st, cmd, DT_SIM)
        assert not dyn.crashed, f'crashed at t = {t[k]:.3f} s'
    return Flight(t, err, tilt, ctrl, dyn, st, t_upd / n, time.perf_counter() - w0)


def tracking(traj, vehicle, drag=True):
    return lambda t: flat_to_setpoint(traj.sample(t), vehicle, drag=drag)


def hover(vehicle, p=P_HOVER):
    sp = flat_to_setpoint(Hover(p).sample(0.0), vehicle, drag=True)
    return lambda t: sp


def report(name, f: Flight, extra=''):
    print(f'\n{name}: RMS {f.rms * 1e3:.3g} mm, max {f.e.max() * 1e3:.3g} mm, final '
          f'{f.e[-1] * 1e3:.3g} mm {extra}| update {f.update_s * 1e6:.0f} us, flight '
          f'{f.t[-1] + DT_CTRL:.0f} s in {f.wall_s:.1f} s wall')


# ---------------------------------------------------------------------------
# tracking (Crazyflie, drag and motor lag on, 10 s, starting on the reference)
# ---------------------------------------------------------------------------

ROTORPY_RMS_M = {'circle': 0.015, 'figure8': 0.046}
# (RMS, max) position error bounds [m], ~10x of the measured (RMS, max): circle 3.78e-9,
# 6.12e-9 m; figure-8 1.82e-6, 2.86e-6 m (issue 14; the old bound, a tenth of RotorPy,
# was 1.5 / 4.6 mm: 5 and 3 orders of magnitude above what is achieved).
TRACKING_BOUND_M = {'circle': (4e-8, 6e-8), 'figure8': (2e-5, 3e-5)}
TRAJ = {'circle': Circle(P_HOVER, 1.0, speed_mps=1.0),
        'figure8': Figure8(P_HOVER, a_m=1.0, b_m=0.5, omega_radps=1.0)}


@pytest.mark.parametrize('name', sorted(TRAJ))
def test_tracking_rms_within_10x_of_achieved(name):
    f = fly(CF, 10.0, tracking(TRAJ[name], CF))
    rms_bound, max_bound = TRACKING_BOUND_M[name]
    report(f'crazyflie {name} (drag-aware flatness + controller)', f,
           f'(bounds RMS {rms_bound * 1e3:.2g} mm, max {max_bound * 1e3:.2g} mm; '
           f'RotorPy SE3 {ROTORPY_RMS_M[name] * 1e3:.0f} mm) ')
    assert f.rms <= rms_bound
    assert f.e.max() <= max_bound
    c = f.ctrl.counters
    assert c.calls == 5000 and c.negative_sq_rotors == 0 and c.rollpitch_scaled == 0


def test_drag_handling_is_what_makes_the_difference():
    """Same circle with a drag-free feed-forward and no drag compensation: errors of
    millimetres (measured RMS 3.44 mm), so the drag handling is what the tracking bound
    above tests. Asserted: more than a tenth of RotorPy's RMS, 1.5 mm."""
    f = fly(CF, 10.0, tracking(TRAJ['circle'], CF, drag=False), drag_aware=False)
    report('crazyflie circle (drag-free feed-forward, drag_aware=False)', f)
    assert f.rms > ROTORPY_RMS_M['circle'] / 10.0
    assert f.rms > 1e4 * TRACKING_BOUND_M['circle'][0]


# ---------------------------------------------------------------------------
# recovery
# ---------------------------------------------------------------------------

def tilted(vehicle, angle_rad, axis, yaw_rad=0.0, p=P_HOVER):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    rot = Rotation.from_euler('z', yaw_rad) * Rotation.from_rotvec(angle_rad * axis)
    x, y, z, w = rot.as_quat()
    return VehicleState(np.array(p, float), np.zeros(3), np.array([w, x, y, z]), np.zeros(3),
                        np.full(4, vehicle.hover_rotor_speed_radps))


@pytest.mark.parametrize('vehicle,axis,yaw', [(CF, (1, 0, 0), 0.0), (CF, (1, 1, 0), 1.0),
                                              (X500, (1, 0, 0), 0.0), (X500, (1, 1, 0), 1.0)],
                         ids=['crazyflie-roll', 'crazyflie-diagonal-yawed', 'x500-roll',
                              'x500-diagonal-yawed'])
def test_recovers_from_60_deg_tilt(vehicle, axis, yaw):
    f = fly(vehicle, 4.0, hover(vehicle), init=tilted(vehicle, np.radians(60), axis, yaw))
    report(f'{vehicle.name} 60 deg tilt recovery', f)
    # measured over the four cases: max error 0.149-0.308 m, after 1.5 s 4.8-17.8 mm,
    # after 3.5 s 0.047-0.093 mm, tilt after 3.5 s 0.0011-0.0029 deg
    assert f.tilt[0] == pytest.approx(np.radians(60))
    assert f.e.max() < 0.6                       # stays well clear of the ground 1 m below
    assert np.all(f.after(1.5) < 0.05)
    assert np.all(f.after(3.5) < 5e-4)           # back on the spot
    assert np.all(f.tilt[f.t >= 3.5] < np.radians(0.02))


@pytest.mark.parametrize('step', [(1.0, 0.0, 0.0), (0.0, 0.0, 1.0)], ids=['north', 'down'])
def test_recovers_from_a_1m_step(step):
    start = VehicleState.at_rest(P_HOVER + np.array(step),
                                 rotor_speeds_radps=[CF.hover_rotor_speed_radps] * 4)
    f = fly(CF, 4.0, hover(CF), init=start)
    overshoot = -np.min(f.err @ np.array(step))      # past the target, along the step
    report(f'crazyflie 1 m step {step}', f, f'(overshoot {overshoot * 1e3:.1f} mm) ')
    # measured: overshoot 14.4 mm (north), 24.2 mm (down); after 3.5 s 0.113, 0.090 mm
    assert f.e[0] == pytest.approx(1.0)
    assert overshoot < 0.1
    assert np.all(f.after(3.5) < 1e-3)


# ---------------------------------------------------------------------------
# disturbance rejection: zero steady-state error, integral = the disturbance
# ---------------------------------------------------------------------------

def at_hover(vehicle):
    return VehicleState.at_rest(P_HOVER, rotor_speeds_radps=[vehicle.hover_rotor_speed_radps] * 4)


def test_rejects_20_percent_mass_error():
    """Controller has the nominal vehicle, the simulator 20 % more mass."""
    heavy = dataclasses.replace(CF, mass_kg=1.2 * CF.mass_kg)
    f = fly(CF, 5.0, hover(CF), init=at_hover(CF), sim_vehicle=heavy)
    report('crazyflie +20 % mass', f, f'(peak {f.e.max() * 1e3:.1f} mm) ')
    # measured: peak 34.8 mm, after 4 s 6.7e-6 m, integral 0.2 g within 6.2e-6
    # (relative), its horizontal part 9e-16 (round-off: zero by symmetry)
    assert f.e.max() > 0.005                       # the disturbance is real
    assert np.all(f.after(4.0) < 5e-5)             # zero steady-state error
    # Steady state: T = 1.2 m g = m (g + z_z), so the integral holds 0.2 g.
    z = f.ctrl.integral_ned_mps2
    assert z[2] == pytest.approx(0.2 * GRAVITY_MPS2, rel=5e-5)
    assert np.all(np.abs(z[:2]) < 1e-12)


# relative tolerance of the integral vs the drag force per vehicle; measured: crazyflie
# 3.9e-6, x500 3.94e-2 (the hub drag moment, below)
WIND_INTEGRAL_RTOL = {'crazyflie': 5e-5, 'x500': 0.05}


@pytest.mark.parametrize('vehicle', [CF, X500], ids=['crazyflie', 'x500'])
def test_rejects_3_mps_wind(vehicle):
    wind = np.array([3.0, 0.0, 0.0])                  # air moving North at 3 m/s
    f = fly(vehicle, 5.0, hover(vehicle), init=at_hover(vehicle),
            config=DynamicsConfig(wind_ned_mps=tuple(wind)))
    report(f'{vehicle.name} 3 m/s wind', f, f'(peak {f.e.max() * 1e3:.1f} mm) ')
    # measured: peak 14.0 mm (crazyflie), 8.7 mm (x500); after 4 s 7.9e-7, 7.2e-7 m
    assert f.e.max() > 0.005
    assert np.all(f.after(4.0) < 5e-6)
    # Steady state at rest in the wind: the rotor drag -sum(w) k_d (v - wind) plus the
    # body drag pushes North; the integral term must supply exactly that force / m.
    st = f.state
    R = quat_to_dcm(st.q_ned_frd)
    v_rel_frd = -R.T @ wind
    F_frd = -np.sum(st.rotor_speeds_radps) * np.array([vehicle.k_d, vehicle.k_d, vehicle.k_z]) \
        * v_rel_frd - np.linalg.norm(v_rel_frd) * vehicle.body_drag_frd * v_rel_frd
    F_ned = R @ F_frd
    z = f.ctrl.integral_ned_mps2
    assert F_ned[0] > 0.02 * vehicle.weight_n
    # x500 within 5 %: the controller sees no airspeed (it does not know the wind), so
    # the drag moment of the x500's hubs 58 mm above the centre of mass is rejected by
    # a steady attitude error of ~0.1 deg, which tilts the thrust a little.
    rtol = WIND_INTEGRAL_RTOL[vehicle.name]
    # (East: no force, measured 6e-17 of the North one: round-off)
    np.testing.assert_allclose(z[:2], F_ned[:2] / vehicle.mass_kg, rtol=rtol,
                               atol=1e-12 * F_ned[0] / vehicle.mass_kg)
    # And the forces balance: the rotors' thrust along -b3 cancels the drag (measured
    # residual 7.9e-7, 1.1e-6 of the drag force).
    T = vehicle.wrench_from_rotor_speeds(st.rotor_speeds_radps)[0]
    np.testing.assert_allclose(-T * R[:2, 2] + F_ned[:2], 0.0, atol=1e-5 * F_ned[0])


def test_x500_rejects_mass_error_and_wind_together():
    heavy = dataclasses.replace(X500, mass_kg=1.2 * X500.mass_kg)
    f = fly(X500, 5.0, hover(X500), init=at_hover(X500), sim_vehicle=heavy,
            config=DynamicsConfig(wind_ned_mps=(0.0, 3.0, 0.0)))
    report('x500 +20 % mass and 3 m/s wind', f, f'(peak {f.e.max() * 1e3:.1f} mm) ')
    assert np.all(f.after(4.0) < 5e-5)             # measured 7.0e-6 m
    assert f.ctrl.counters.clipped_rotors == 0

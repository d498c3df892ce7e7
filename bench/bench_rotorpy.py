#!/usr/bin/env python3
"""Benchmark 1 of issue 8: trajectory tracking against RotorPy 3.0 (a script, not a test).

Same vehicle (the Crazyflie set of rotorpy/vehicles/crazyflie_params.py, which
quad_core/vehicles/crazyflie.yaml reproduces; checked at start-up), the same two
references, the same start, rotor drag on and off:

  * circle r = 1 m at 1 m/s (omega = 1 rad/s), 1 m above the origin, 10 s;
  * figure-8 x = sin t, y = 0.5 sin 2t at 1 m height, 10 s;

both defined once in map_ned (quad_planner.trajectories.Circle / Figure8, yaw
fixed at 0 = North) and handed to RotorPy converted to ENU. They are the mirror
images of RotorPy's own ENU definitions; the Crazyflie is mirror symmetric, so
this changes nothing (the native-trajectory check below reproduces the issue's
numbers).

Start ("on the reference"): the reference's flat state at t = 0, i.e. position,
velocity, attitude, body rates and rotor speeds from quad_planner.flatness with
the drag setting of the case and the simulator's own gravity.

Configurations, each flown for every (trajectory, drag) case:
  A  RotorPy's SE3Control in RotorPy's Multirotor, its bare loop at dt = 0.01 s
     (aero = drag on/off);
  B  this project's SE3Controller in quad_sim.dynamics.QuadDynamics: 500 Hz control,
     1 kHz RK4 physics (rotor_drag = on/off);
  C  this project's SE3Controller flying RotorPy's Multirotor through
     :class:`RotorPyAdapter`, at 500 Hz (Multirotor.step(dt = 0.002)) and at RotorPy's
     100 Hz (C100), so the comparison does not hinge on whose physics is easier.
Our controller and flatness map get the vehicle model of the case (k_d = k_z = 0
with drag off, like the plant); RotorPy's controller has no drag model at all.

Gravity: RotorPy uses g = 9.81 m/s^2 (Multirotor.g, SE3Control.g), this project
GRAVITY_MPS2 = 9.80665. In configuration C the setpoints (flatness map) are computed
with RotorPy's g (flat_to_setpoint(gravity_mps2=...)); SE3Controller has no gravity
parameter and uses 9.80665, so it sees a 0.034 % weight error (3.4e-3 m/s^2), which
its integral term removes (about 0.2 mm static error before it does).

Metric: RMS of the 3-D position error |p - p_ref| sampled every 0.01 s over
[0, 10] s (1001 samples), and the max error. Everything is deterministic (no noise),
so repeats only confirm that (spread 0).

Usage: .venv/bin/python bench/bench_rotorpy.py [--repeats 2] [--duration 10] [--quick]
Writes bench/results/rotorpy.json and the 'rotorpy' section of BENCHMARKS.md.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import (machine_info, md_table, section_header,  # noqa: E402
                          summarize, update_section, write_json)
from quad_core import frames as F  # noqa: E402
from quad_core.constants import GRAVITY_MPS2  # noqa: E402
from quad_core.types import MotorCommand, TrajectorySample, VehicleState  # noqa: E402
from quad_core.vehicle import VehicleParams, load_vehicle  # noqa: E402
from quad_control.se3 import SE3Controller  # noqa: E402
from quad_planner.flatness import flat_state, flat_to_setpoint  # noqa: E402
from quad_planner.trajectories import Circle, Figure8  # noqa: E402
from quad_sim.dynamics import DynamicsConfig, QuadDynamics  # noqa: E402

NAME = 'rotorpy'
GRID_DT_S = 0.01          # error sampling period [s]
#: Orientation numbers of issue 8 (RotorPy 3.0.0, its trajectories, level start), cm.
ISSUE_RMS_CM = {('circle', True): 1.48, ('circle', False): 2.78,
                ('figure8', True): 4.56, ('figure8', False): 7.29}


def import_rotorpy():
    """(Multirotor, quad_params, SE3Control) or SystemExit with the install hint."""
    try:
        from rotorpy.controllers.quadrotor_control import SE3Control
        from rotorpy.vehicles.crazyflie_params import quad_params
        from rotorpy.vehicles.multirotor import Multirotor
    except ImportError as e:
        raise SystemExit(f'RotorPy is needed for this benchmark ({e}); install it with '
                         '.venv/bin/pip install rotorpy==3.0.0 -c constraints.txt') from None
    return Multirotor, quad_params, SE3Control


# ---------------------------------------------------------------------------
# references
# ---------------------------------------------------------------------------

def make_trajectory(name: str):
    """The two references of issue 8 in map_ned (1 m above the origin, yaw 0)."""
    if name == 'circle':
        return Circle((0.0, 0.0, -1.0), 1.0, speed_mps=1.0)
    if name == 'figure8':
        return Figure8((0.0, 0.0, -1.0), a_m=1.0, b_m=0.5, omega_radps=1.0)
    raise ValueError(f'unknown trajectory {name!r} (circle, figure8)')


def rotorpy_native_trajectory(name: str):
    """RotorPy's own ENU classes for the same shapes (only for the check that the
    issue's numbers are reproduced)."""
    if name == 'circle':
        from rotorpy.trajectories.circular_traj import ThreeDCircularTraj
        f = 1.0 / (2.0 * math.pi)
        return ThreeDCircularTraj(center=np.array([0.0, 0.0, 1.0]),
                                  radius=np.array([1.0, 1.0, 0.0]), freq=np.array([f, f, f]))
    from rotorpy.trajectories.lissajous_traj import TwoDLissajous
    return TwoDLissajous(A=1.0, B=0.5, a=1.0, b=2.0, height=1.0)


def case_vehicle(vehicle: VehicleParams, drag: bool) -> VehicleParams:
    """The model our planner/controller get: the plant's, without rotor drag when
    the plant has none."""
    return vehicle if drag else dataclasses.replace(vehicle, k_d=0.0, k_z=0.0)


def reference_state(traj, vehicle: VehicleParams, drag: bool,
                    gravity_mps2: float = GRAVITY_MPS2) -> VehicleState:
    """The flat state of the reference at t = 0 (NED/FRD)."""
    s = traj.sample(0.0)
    fs = flat_state(s, vehicle, drag, gravity_mps2)
    R = fs.R_ned_frd
    return VehicleState(s.p_ned_m.copy(), R.T @ s.v_ned_mps, F.dcm_to_quat(R),
                        fs.omega_frd_radps.copy(), fs.rotor_speeds_radps.copy())


class SetpointCache:
    """flat_to_setpoint at control ticks, memoised per (time, drag, gravity): the
    setpoints are a pure function of t, and configurations B / C share them."""

    def __init__(self, traj, vehicle: VehicleParams, drag: bool, gravity_mps2: float):
        self.traj, self.vehicle, self.drag, self.g = traj, vehicle, drag, gravity_mps2
        self._c = {}

    def __call__(self, t: float):
        key = round(t * 1e7)
        sp = self._c.get(key)
        if sp is None:
            sp = flat_to_setpoint(self.traj.sample(t), self.vehicle, self.drag, self.g)
            self._c[key] = sp
        return sp


# ---------------------------------------------------------------------------
# RotorPy <-> this project
# ---------------------------------------------------------------------------

class RotorPyAdapter:
    """Converts RotorPy 3.0 Multirotor dicts to and from this project's types.

    RotorPy: world ENU, body FLU; state 'x' position ENU [m], 'v' velocity in the
    world frame ENU [m/s], 'q' = q_enu_flu scalar-last [x, y, z, w], 'w' body rates
    FLU [rad/s], 'rotor_speeds' in the order r1..r4 of quad_params['rotor_pos'];
    a rotor's yaw moment is rotor_directions_j k_m w^2 about +z_FLU.
    Here: map_ned / base_link_frd, q_ned_frd [w, x, y, z], v in FRD, rotors in
    quad_core.vehicle.x_layout order, yaw moment rotor_spin_i k_m w^2 about +z_FRD.
    Rotors are matched by geometry (positions converted FLU -> FRD), and the spins
    are checked: rotor_spin_i == -rotor_directions_j (z_FLU = -z_FRD).
    All frame changes use quad_core.frames.
    """

    def __init__(self, vehicle: VehicleParams, quad_params: dict, check_params: bool = True):
        pos_flu = np.array([np.asarray(quad_params['rotor_pos'][k], float)
                            for k in quad_params['rotor_pos']])   # dict order = Multirotor's
        pos_frd = np.array([F.flu_to_frd(p) for p in pos_flu])
        dirs = np.asarray(quad_params['rotor_directions'], float)
        arm = float(np.max(np.linalg.norm(pos_frd, axis=1)))
        perm = []
        for i, p in enumerate(vehicle.rotor_pos_frd_m):
            d = np.linalg.norm(pos_frd - p, axis=1)
            j = int(np.argmin(d))
            if d[j] > 1e-6 * arm:
                raise ValueError(f'rotor {i} of {vehicle.name} at {p} (FRD) has no RotorPy '
                                 f'rotor at the same place (nearest {d[j]:.3g} m away)')
            if vehicle.rotor_spin[i] != -dirs[j]:
                raise ValueError(f'rotor {i}: spin {vehicle.rotor_spin[i]:+g} does not match '
                                 f'RotorPy r{j + 1} rotor_direction {dirs[j]:+g}')
            perm.append(j)
        if sorted(perm) != list(range(4)):
            raise ValueError(f'rotor matching is not a permutation: {perm}')
        #: rotorpy_index[i] = index in RotorPy's order of our rotor i
        self.rotorpy_index = np.array(perm)
        #: ours_index[j] = our index of RotorPy rotor j
        self.ours_index = np.argsort(self.rotorpy_index)
        if check_params:
            self._check(vehicle, quad_params)

    @staticmethod
    def _check(v: VehicleParams, qp: dict):
        J = np.array([[qp['Ixx'], qp['Ixy'], qp['Ixz']], [qp['Ixy'], qp['Iyy'], qp['Iyz']],
                      [qp['Ixz'], qp['Iyz'], qp['Izz']]])
        # FLU -> FRD: J_frd = R J_flu R^T with R = diag(1, -1, -1).
        J_frd = F.R_FLU_FRD @ J @ F.R_FLU_FRD
        pairs = [('mass', v.mass_kg, qp['mass']), ('k_f', v.k_f, qp['k_eta']),
                 ('k_m', v.k_m, qp['k_m']), ('k_d', v.k_d, qp.get('k_d', 0.0)),
                 ('k_z', v.k_z, qp.get('k_z', 0.0)), ('motor_tau', v.motor_tau_s, qp['tau_m']),
                 ('rotor_speed_max', v.rotor_speed_max_radps, qp['rotor_speed_max']),
                 ('rotor_speed_min', v.rotor_speed_min_radps, qp['rotor_speed_min'])]
        for name, a, b in pairs:
            if not math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-15):
                raise ValueError(f'vehicle {v.name}: {name} = {a} but RotorPy has {b}')
        if not np.allclose(v.inertia_frd_kg_m2, J_frd, rtol=1e-9, atol=1e-15):
            raise ValueError(f'vehicle {v.name}: inertia differs from RotorPy\'s')
        if qp.get('k_h', 0.0) or qp.get('k_flap', 0.0) or qp.get('motor_noise_std', 0.0):
            raise ValueError('RotorPy parameters use k_h / k_flap / motor noise, which '
                             'quad_sim.dynamics does not model')
        if np.any(v.body_drag_frd != [qp.get('c_Dx', 0.0), qp.get('c_Dy', 0.0),
                                      qp.get('c_Dz', 0.0)]):
            raise ValueError(f'vehicle {v.name}: body drag differs from RotorPy\'s')

    # -- state -----------------------------------------------------------------
    def state_from_rotorpy(self, s: dict) -> VehicleState:
        """RotorPy state dict -> VehicleState (NED/FRD)."""
        q = F.quat_enu_flu_to_ned_frd(F.quat_from_xyzw(*s['q']))
        v_ned = F.enu_to_ned(s['v'])
        return VehicleState(F.enu_to_ned(s['x']), F.quat_to_dcm(q).T @ v_ned, q,
                            F.flu_to_frd(s['w']),
                            np.asarray(s['rotor_speeds'], float)[self.rotorpy_index])

    def state_to_rotorpy(self, st: VehicleState) -> dict:
        """VehicleState -> RotorPy state dict (no wind)."""
        o = F.ned_frd_to_enu_flu(st.p_ned_m, st.q_ned_frd, st.v_frd_mps, st.omega_frd_radps)
        return {'x': o.p_enu_m, 'v': F.ned_to_enu(st.v_ned_mps),
                'q': np.array(F.quat_to_xyzw(o.q_enu_flu)), 'w': o.omega_flu_radps,
                'wind': np.zeros(3),
                'rotor_speeds': np.asarray(st.rotor_speeds_radps, float)[self.ours_index]}

    def control_to_rotorpy(self, cmd: MotorCommand) -> dict:
        """MotorCommand -> RotorPy control dict (control_abstraction cmd_motor_speeds)."""
        return {'cmd_motor_speeds': np.asarray(cmd.rotor_speeds_radps, float)[self.ours_index]}

    @staticmethod
    def flat_to_rotorpy(s: TrajectorySample) -> dict:
        """TrajectorySample (NED, yaw about +z_NED) -> RotorPy flat_output (ENU,
        yaw about +z_ENU: yaw_enu = pi/2 - yaw_ned, so its rates change sign)."""
        return {'x': F.ned_to_enu(s.p_ned_m), 'x_dot': F.ned_to_enu(s.v_ned_mps),
                'x_ddot': F.ned_to_enu(s.a_ned_mps2), 'x_dddot': F.ned_to_enu(s.j_ned_mps3),
                'x_ddddot': F.ned_to_enu(s.s_ned_mps4),
                'yaw': F.yaw_ned_to_enu(s.yaw_rad), 'yaw_dot': -s.yaw_rate_radps,
                'yaw_ddot': -s.yaw_acc_radps2}


def check_adapter_physics(adapter: RotorPyAdapter, vehicle: VehicleParams, n: int = 50,
                          seed: int = 0) -> dict:
    """Cross-check of the adapter and the two models: for random states and rotor
    speeds (seeded), RotorPy's Multirotor.statedot (aero on) against our
    QuadDynamics.state_derivative on the converted state. Compares the world
    acceleration (ours a_ned = R (v_dot_frd + omega x v_frd), converted to ENU, with
    the gravity difference removed) and the body angular acceleration (FLU -> FRD).
    Returns the largest differences relative to the largest magnitudes; raises
    RuntimeError above 1e-9 (a wrong rotor map or frame shows up at order 1)."""
    Multirotor, quad_params, _ = import_rotorpy()
    mr = Multirotor(quad_params, aero=True)
    dyn = QuadDynamics(vehicle, DynamicsConfig(rotor_drag=True, body_drag=True,
                                               motor_lag=True, ground=False))
    rng = np.random.default_rng(seed)
    dg_enu = np.array([0.0, 0.0, -(mr.g - GRAVITY_MPS2)])
    ea = eb = sa = sb = 0.0
    for _ in range(n):
        q = rng.normal(size=4)
        st = VehicleState(rng.normal(size=3), rng.normal(size=3) * 2.0, q / np.linalg.norm(q),
                          rng.normal(size=3) * 3.0,
                          rng.uniform(500.0, 2400.0, 4))
        cmd = MotorCommand(rng.uniform(500.0, 2400.0, 4))
        back = adapter.state_from_rotorpy(adapter.state_to_rotorpy(st))
        rt = max(float(np.max(np.abs(getattr(back, f) - getattr(st, f))))
                 for f in ('p_ned_m', 'v_frd_mps', 'omega_frd_radps', 'rotor_speeds_radps'))
        rt = max(rt, float(min(np.max(np.abs(back.q_ned_frd - st.q_ned_frd)),
                               np.max(np.abs(back.q_ned_frd + st.q_ned_frd)))))
        if rt > 1e-12 * 2500.0:
            raise RuntimeError(f'adapter state round trip is off by {rt:.3g}')
        rp = mr.statedot(adapter.state_to_rotorpy(st), adapter.control_to_rotorpy(cmd), 0.01)
        d = dyn.state_derivative(st, cmd)
        R = st.R_ned_frd
        om, v = st.omega_frd_radps, st.v_frd_mps
        a_enu = F.ned_to_enu(R @ (d[3:6] + np.cross(om, v))) + dg_enu
        alpha = d[10:13]
        ea = max(ea, float(np.max(np.abs(a_enu - rp['vdot']))))
        eb = max(eb, float(np.max(np.abs(alpha - F.flu_to_frd(rp['wdot'])))))
        sa = max(sa, float(np.max(np.abs(a_enu))))
        sb = max(sb, float(np.max(np.abs(alpha))))
    out = {'samples': n, 'max_rel_err_accel': ea / sa, 'max_rel_err_angular_accel': eb / sb}
    if out['max_rel_err_accel'] > 1e-9 or out['max_rel_err_angular_accel'] > 1e-9:
        raise RuntimeError(f'adapter / model cross-check failed: {out}')
    return out


# ---------------------------------------------------------------------------
# closed loops; each returns a dict with the position history on the 0.01 s grid
# ---------------------------------------------------------------------------

def _steps(duration_s: float, dt: float) -> tuple[int, int]:
    n = int(round(duration_s / dt))
    every = int(round(GRID_DT_S / dt))
    if abs(n * dt - duration_s) > 1e-9 or abs(every * dt - GRID_DT_S) > 1e-12:
        raise ValueError(f'dt {dt} must divide the duration and {GRID_DT_S} s')
    return n, every


def _result(p_ned, p_ref, wall_s, extra=None) -> dict:
    p, r = np.asarray(p_ned), np.asarray(p_ref)
    e = np.linalg.norm(p - r, axis=1)
    out = {'rms_m': float(math.sqrt(np.mean(e * e))), 'max_m': float(e.max()),
           'wall_s': wall_s, 'p_ned_m': p, 'p_ref_ned_m': r}
    if extra:
        out.update(extra)
    return out


def fly_rotorpy_se3(traj, aero: bool, start: VehicleState, adapter: RotorPyAdapter,
                    duration_s: float = 10.0, dt: float = 0.01, integrator_kwargs=None,
                    native_traj=None) -> dict:
    """RotorPy's SE3Control in RotorPy's Multirotor: its bare loop (control at t_k
    from the state at t_k, then Multirotor.step over dt). ``native_traj``: fly a
    RotorPy trajectory object (ENU) instead of traj."""
    Multirotor, quad_params, SE3Control = import_rotorpy()
    mr = Multirotor(quad_params, aero=aero, integrator_kwargs=integrator_kwargs)
    ctl = SE3Control(quad_params)
    n, every = _steps(duration_s, dt)
    st = adapter.state_to_rotorpy(start)
    ps, refs = [], []
    t0 = time.perf_counter()
    for k in range(n + 1):
        t = k * dt
        fo = (native_traj.update(t) if native_traj is not None
              else adapter.flat_to_rotorpy(traj.sample(t)))
        if k % every == 0:
            ps.append(F.enu_to_ned(st['x']))
            refs.append(F.enu_to_ned(np.asarray(fo['x'], float)))
        if k == n:
            break
        st = mr.step(st, ctl.update(t, st, fo), dt)
    return _result(ps, refs, time.perf_counter() - t0)


def fly_ours(traj, drag: bool, start: VehicleState, vehicle: VehicleParams,
             duration_s: float = 10.0, dt_ctrl: float = 0.002, dt_phys: float = 0.001,
             setpoints=None) -> dict:
    """SE3Controller in QuadDynamics: control every dt_ctrl, the command held over
    dt_ctrl / dt_phys RK4 steps (QuadDynamics.simulate)."""
    vc = case_vehicle(vehicle, drag)
    sp = setpoints or SetpointCache(traj, vc, drag, GRAVITY_MPS2)
    dyn = QuadDynamics(vehicle, DynamicsConfig(rotor_drag=drag))
    ctl = SE3Controller(vc, drag_aware=True)
    n, every = _steps(duration_s, dt_ctrl)
    st = start
    ps, refs = [], []
    t0 = time.perf_counter()
    for k in range(n + 1):
        t = k * dt_ctrl
        s = sp(t)
        if k % every == 0:
            ps.append(st.p_ned_m)
            refs.append(s.flat.p_ned_m)
        if k == n:
            break
        st = dyn.simulate(st, ctl.update(t, st, s), dt_ctrl, dt_phys)
    c = ctl.counters
    return _result(ps, refs, time.perf_counter() - t0,
                   {'rollpitch_scaled': c.rollpitch_scaled, 'thrust_clamped': c.thrust_clamped,
                    'crashed': dyn.crashed})


def fly_ours_unaware(traj, vehicle: VehicleParams, duration_s: float = 10.0) -> dict:
    """B with rotor drag in the plant but not in the planner / controller model."""
    vc = case_vehicle(vehicle, False)
    sp = SetpointCache(traj, vc, False, GRAVITY_MPS2)
    dyn = QuadDynamics(vehicle, DynamicsConfig(rotor_drag=True))
    ctl = SE3Controller(vc, drag_aware=True)
    n, every = _steps(duration_s, 0.002)
    st = reference_state(traj, vehicle, True, GRAVITY_MPS2)
    ps, refs = [], []
    t0 = time.perf_counter()
    for k in range(n + 1):
        t = k * 0.002
        s = sp(t)
        if k % every == 0:
            ps.append(st.p_ned_m)
            refs.append(s.flat.p_ned_m)
        if k == n:
            break
        st = dyn.simulate(st, ctl.update(t, st, s), 0.002, 0.001)
    return _result(ps, refs, time.perf_counter() - t0)


def fly_ours_in_rotorpy(traj, drag: bool, start: VehicleState, vehicle: VehicleParams,
                        adapter: RotorPyAdapter, duration_s: float = 10.0,
                        dt_ctrl: float = 0.002, setpoints=None, integrator_kwargs=None,
                        plant_gravity_mps2: float | None = None) -> dict:
    """SE3Controller flying RotorPy's Multirotor (aero = drag) through the adapter:
    control every dt_ctrl, Multirotor.step(dt_ctrl) in between.
    plant_gravity_mps2: diagnostic only, overrides Multirotor.g (and its weight)."""
    Multirotor, quad_params, _ = import_rotorpy()
    mr = Multirotor(quad_params, aero=drag, integrator_kwargs=integrator_kwargs)
    if plant_gravity_mps2 is not None:
        mr.g = float(plant_gravity_mps2)
        mr.weight = np.array([0.0, 0.0, -mr.mass * mr.g])
    vc = case_vehicle(vehicle, drag)
    sp = setpoints or SetpointCache(traj, vc, drag, mr.g)
    ctl = SE3Controller(vc, drag_aware=True)
    n, every = _steps(duration_s, dt_ctrl)
    rs = adapter.state_to_rotorpy(start)
    ps, refs = [], []
    t0 = time.perf_counter()
    for k in range(n + 1):
        t = k * dt_ctrl
        s = sp(t)
        if k % every == 0:
            ps.append(F.enu_to_ned(rs['x']))
            refs.append(s.flat.p_ned_m)
        if k == n:
            break
        cmd = ctl.update(t, adapter.state_from_rotorpy(rs), s)
        rs = mr.step(rs, adapter.control_to_rotorpy(cmd), dt_ctrl)
    c = ctl.counters
    return _result(ps, refs, time.perf_counter() - t0,
                   {'rollpitch_scaled': c.rollpitch_scaled, 'thrust_clamped': c.thrust_clamped})


def level_start(traj, vehicle: VehicleParams, gravity_mps2: float) -> VehicleState:
    """RotorPy-style start: reference position and velocity, level at the reference
    yaw, zero rates, hover rotor speeds."""
    s = traj.sample(0.0)
    q = F.yaw_to_quat(s.yaw_rad)
    w = math.sqrt(vehicle.mass_kg * gravity_mps2 / (4.0 * vehicle.k_f))
    return VehicleState(s.p_ned_m.copy(), F.quat_to_dcm(q).T @ s.v_ned_mps, q, np.zeros(3),
                        np.full(4, w))


# ---------------------------------------------------------------------------
# main
# ---------------------------------------------------------------------------

CONFIGS = ('A', 'B', 'C', 'C100')
CONFIG_LABEL = {
    'A': 'RotorPy SE3 in RotorPy (100 Hz)',
    'B': 'ours in ours (500 Hz ctrl, 1 kHz RK4)',
    'C': 'ours in RotorPy Multirotor (500 Hz)',
    'C100': 'ours in RotorPy Multirotor (100 Hz)',
}


def run_case(traj_name, drag, vehicle, adapter, g_rp, duration_s, configs=CONFIGS):
    traj = make_trajectory(traj_name)
    vc = case_vehicle(vehicle, drag)
    sp_ours = SetpointCache(traj, vc, drag, GRAVITY_MPS2)
    sp_rp = SetpointCache(traj, vc, drag, g_rp)
    start_ours = reference_state(traj, vc, drag, GRAVITY_MPS2)
    start_rp = reference_state(traj, vc, drag, g_rp)
    out = {}
    for c in configs:
        if c == 'A':
            out[c] = fly_rotorpy_se3(traj, drag, start_rp, adapter, duration_s)
        elif c == 'B':
            out[c] = fly_ours(traj, drag, start_ours, vehicle, duration_s, setpoints=sp_ours)
        elif c == 'C':
            out[c] = fly_ours_in_rotorpy(traj, drag, start_rp, vehicle, adapter, duration_s,
                                         0.002, setpoints=sp_rp)
        elif c == 'C100':
            out[c] = fly_ours_in_rotorpy(traj, drag, start_rp, vehicle, adapter, duration_s,
                                         0.01, setpoints=sp_rp)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--repeats', type=int, default=2,
                    help='runs per configuration (results are deterministic; >1 checks it)')
    ap.add_argument('--duration', type=float, default=10.0, help='flight time per run [s]')
    ap.add_argument('--quick', action='store_true', help='2 s flights, no native check (smoke run)')
    ap.add_argument('--no-md', action='store_true', help='do not update BENCHMARKS.md')
    a = ap.parse_args(argv)
    duration = 2.0 if a.quick else a.duration
    t_start = time.perf_counter()

    Multirotor, quad_params, SE3Control = import_rotorpy()
    rp_ctl = SE3Control(quad_params)
    info = machine_info()
    vehicle = load_vehicle('crazyflie')
    adapter = RotorPyAdapter(vehicle, quad_params)
    g_rp = float(Multirotor(quad_params).g)
    xcheck = check_adapter_physics(adapter, vehicle)
    print(f'adapter cross-check: {xcheck}', flush=True)

    cases = [(tn, drag) for tn in ('circle', 'figure8') for drag in (True, False)]
    results = {'duration_s': duration, 'repeats': a.repeats, 'grid_dt_s': GRID_DT_S,
               'gravity_rotorpy_mps2': g_rp, 'gravity_ours_mps2': GRAVITY_MPS2,
               'rotor_map_ours_to_rotorpy': [f'r{j + 1}' for j in adapter.rotorpy_index],
               'rotorpy_tau_m_s': float(quad_params['tau_m']),
               'rotorpy_gains': {k: list(map(float, getattr(rp_ctl, k)))
                                 for k in ('kp_pos', 'kd_pos')},
               'our_gains': {k: list(getattr(SE3Controller(vehicle).gains, k))
                             for k in ('kp_pos', 'kv_pos', 'ki_pos')},
               'machine': info, 'adapter_cross_check': xcheck, 'cases': {},
               'native_check': {}}
    for tn, drag in cases:
        runs = [run_case(tn, drag, vehicle, adapter, g_rp, duration) for _ in range(a.repeats)]
        key = f'{tn}/drag_{"on" if drag else "off"}'
        entry = {}
        for c in CONFIGS:
            rms = [r[c]['rms_m'] for r in runs]
            entry[c] = {'label': CONFIG_LABEL[c], 'rms_m': summarize(rms),
                        'max_err_m': runs[0][c]['max_m'], 'wall_s': summarize(
                            [r[c]['wall_s'] for r in runs]),
                        **{k: runs[0][c][k] for k in ('rollpitch_scaled', 'thrust_clamped',
                                                      'crashed') if k in runs[0][c]}}
        base = entry['A']['rms_m']['median']
        for c in ('B', 'C', 'C100'):
            entry[c]['ratio_to_A'] = entry[c]['rms_m']['median'] / base
        results['cases'][key] = entry
        print(f'{key:20s} ' + '  '.join(
            f"{c}: {entry[c]['rms_m']['median'] * 1e3:.4f} mm" for c in CONFIGS), flush=True)

    # Diagnostic: how much of C's error is the gravity mismatch? The same flights
    # with RotorPy's Multirotor switched to g = 9.80665 (setpoints and start too).
    results['gravity_diagnostic'] = {}
    for tn, drag in cases:
        if not drag:
            continue
        traj = make_trajectory(tn)
        vc = case_vehicle(vehicle, drag)
        r = fly_ours_in_rotorpy(traj, drag, reference_state(traj, vc, drag, GRAVITY_MPS2),
                                vehicle, adapter, duration, 0.002,
                                plant_gravity_mps2=GRAVITY_MPS2)
        results['gravity_diagnostic'][f'{tn}/drag_on'] = {'rms_m': r['rms_m'],
                                                          'max_m': r['max_m']}

    # Sensitivity: B with a planner and controller that do not know the rotor drag
    # the plant has (flatness without drag, SE3Controller on the drag-free model).
    results['drag_unaware'] = {}
    for tn, drag in cases:
        if not drag:
            continue
        r = fly_ours_unaware(make_trajectory(tn), vehicle, duration)
        results['drag_unaware'][f'{tn}/drag_on'] = {
            'rms_m': r['rms_m'], 'max_m': r['max_m'],
            'ratio_to_A': r['rms_m'] / results['cases'][f'{tn}/drag_on']['A']['rms_m']['median']}

    if not a.quick:
        # Reproduce the issue's orientation numbers: RotorPy's own trajectory classes
        # and its usual level start (reference position and velocity, hover speeds).
        for tn, drag in cases:
            nat = rotorpy_native_trajectory(tn)
            f0 = nat.update(0.0)
            s0 = level_start(make_trajectory(tn), vehicle, g_rp)
            q_enu_flu = np.array([0.0, 0.0, 0.0, 1.0])       # level, yaw 0 (East)
            st = {'x': np.asarray(f0['x'], float), 'v': np.asarray(f0['x_dot'], float),
                  'q': q_enu_flu, 'w': np.zeros(3), 'wind': np.zeros(3),
                  'rotor_speeds': s0.rotor_speeds_radps.copy()}
            start = adapter.state_from_rotorpy(st)
            r = fly_rotorpy_se3(None, drag, start, adapter, 10.0, native_traj=nat)
            results['native_check'][f'{tn}/drag_{"on" if drag else "off"}'] = {
                'rms_m': r['rms_m'], 'issue_rms_m': ISSUE_RMS_CM[(tn, drag)] / 100.0}

    results['max_rms_spread_m'] = max(
        e[c]['rms_m']['max'] - e[c]['rms_m']['min']
        for e in results['cases'].values() for c in CONFIGS)
    results['total_wall_s'] = time.perf_counter() - t_start
    # A smoke run (--quick) neither replaces the real results nor BENCHMARKS.md.
    out = write_json(NAME + ('.quick' if a.quick else ''), results)
    md = render_markdown(results, info)
    print(md)
    if not (a.no_md or a.quick):
        update_section(NAME, md)
    print(f'wrote {out}' + ('' if (a.no_md or a.quick) else ' and BENCHMARKS.md'))
    return 0


def render_markdown(res: dict, info: dict) -> str:
    dur = res['duration_s']
    lines = [section_header('Tracking vs RotorPy (issue 8, benchmark 1)', info).rstrip('\n'), '']
    lines.append(
        f'Crazyflie (RotorPy 3.0 `crazyflie_params`, checked equal at start-up), {dur:g} s '
        'flights starting on the reference (flat state at t = 0: position, velocity, '
        'attitude, body rates, rotor speeds). RMS of the 3-D position error sampled every '
        f'{GRID_DT_S:g} s. Ratio = ours / RotorPy (configuration A); goal: ratio <= 0.1. '
        f'Results are deterministic: {res["repeats"]} repeats, largest spread of the RMS '
        f'over them {res["max_rms_spread_m"]:.1e} m.')
    lines.append('')
    hdr = ['trajectory', 'rotor drag', 'A: RotorPy SE3 in RotorPy, 100 Hz [mm]',
           'B: ours in ours, 500 Hz / 1 kHz [mm]', 'B / A',
           'C: ours in RotorPy, 500 Hz [mm]', 'C / A', 'C100: ours in RotorPy, 100 Hz [mm]',
           'C100 / A', 'goal (B and C <= 0.1 A)']
    rows = []
    for key, e in res['cases'].items():
        tn, d = key.split('/')
        rb, rc = e['B']['ratio_to_A'], e['C']['ratio_to_A']
        ok = rb <= 0.1 and rc <= 0.1
        verdict = 'met' if ok else (
            'NOT met (' + ', '.join(f'{c} {r:.2f}' for c, r in (('B', rb), ('C', rc))
                                    if r > 0.1) + ')')
        rows.append([tn, d.replace('drag_', ''),
                     f"{e['A']['rms_m']['median'] * 1e3:.2f}",
                     f"{e['B']['rms_m']['median'] * 1e3:.2g}", f'{rb:.1e}',
                     f"{e['C']['rms_m']['median'] * 1e3:.3f}", f'{rc:.1e}',
                     f"{e['C100']['rms_m']['median'] * 1e3:.3f}",
                     f"{e['C100']['ratio_to_A']:.1e}", verdict])
    lines.append(md_table(hdr, rows, 'll' + 'r' * 7 + 'l'))
    lines.append('')
    lines.append('Max position error [mm] (A / B / C / C100): ' + '; '.join(
        f"{k}: " + ' / '.join(f"{e[c]['max_err_m'] * 1e3:.4g}" for c in CONFIGS)
        for k, e in res['cases'].items()) + '.')
    lines.append('')
    if res.get('gravity_diagnostic'):
        lines.append('Diagnostic (not a comparison): C with RotorPy\'s `Multirotor.g` set to '
                     '9.80665 (setpoints and start too), i.e. without the gravity mismatch: ' +
                     '; '.join(f"{k}: RMS {v['rms_m'] * 1e3:.3g} mm, max {v['max_m'] * 1e3:.3g} mm"
                               for k, v in res['gravity_diagnostic'].items()) + '.')
        lines.append('')
    if res.get('drag_unaware'):
        lines.append('Sensitivity (not part of the goal): B with rotor drag in the plant but '
                     'neither in the flatness map nor in the controller model: ' + '; '.join(
                         f"{k}: RMS {v['rms_m'] * 1e3:.3g} mm ({v['ratio_to_A']:.2f} of A)"
                         for k, v in res['drag_unaware'].items()) + '.')
        lines.append('')
    if res.get('native_check'):
        lines.append('Setup check, RotorPy alone with its own trajectory classes '
                     '(`ThreeDCircularTraj`, `TwoDLissajous`, ENU, yaw 0) and its usual '
                     'level start at hover speed, against the orientation numbers of '
                     'issue 8: ' + '; '.join(
                         f"{k}: {v['rms_m'] * 100:.2f} cm (issue {v['issue_rms_m'] * 100:.2f})"
                         for k, v in res['native_check'].items()) + '.')
        lines.append('')
    lines += [
        '- A: `SE3Control` + `Multirotor.step(dt=0.01)` (scipy `solve_ivp` RK45, default '
        'tolerances), `aero` = rotor drag on/off.',
        '- B: `SE3Controller(drag_aware=True)` at 500 Hz, `QuadDynamics.simulate` with 1 ms '
        'RK4 substeps, `rotor_drag` on/off; setpoints from `flat_to_setpoint` (drag-aware '
        'when drag is on).',
        '- C / C100: the same controller and setpoints flying RotorPy\'s `Multirotor` through '
        '`RotorPyAdapter` (ENU/FLU <-> NED/FRD with `quad_core.frames`, rotors matched by '
        f"position: ours 0..3 = RotorPy {', '.join(res['rotor_map_ours_to_rotorpy'])}, spins "
        'checked), `Multirotor.step(dt=0.002)` resp. `(dt=0.01)`. Start-up cross-check of '
        f"adapter and models on {res['adapter_cross_check']['samples']} random states: "
        "RotorPy's `statedot` vs our `state_derivative`, largest relative difference "
        f"{res['adapter_cross_check']['max_rel_err_accel']:.1e} (acceleration) / "
        f"{res['adapter_cross_check']['max_rel_err_angular_accel']:.1e} (angular "
        'acceleration), gravity difference removed.',
        f"- Gravity: RotorPy {res['gravity_rotorpy_mps2']:g} m/s^2, ours "
        f"{res['gravity_ours_mps2']:g}. In C the flatness setpoints and the start use "
        "RotorPy's value; `SE3Controller` has no gravity parameter and keeps 9.80665 (a "
        '0.034 % weight error, removed by its integral term).',
        '- With drag off our planner/controller get the vehicle with k_d = k_z = 0 (as the '
        'plant); RotorPy\'s controller has no drag model in either case.',
        "- Why the gap is this large: RotorPy's `SE3Control` uses kp = "
        f"{res['rotorpy_gains']['kp_pos']}, kd = {res['rotorpy_gains']['kd_pos']}, feeds "
        'forward only the acceleration (desired '
        'body rate (0, 0, yaw rate), no angular acceleration), and neither compensates the '
        f"{res['rotorpy_tau_m_s'] * 1e3:g} ms motor lag nor the rotor drag. Ours "
        f"(kp {res['our_gains']['kp_pos']}, kv {res['our_gains']['kv_pos']}, ki "
        f"{res['our_gains']['ki_pos']}) feeds forward the full flat state (attitude, body rates, "
        'angular acceleration, rotor speeds) of a model equal to the plant, inverts the motor '
        'lag and cancels the predicted drag, so what is left is discretisation (B) and the '
        'gravity mismatch (C, see the diagnostic). The sensitivity line shows how much of the '
        'margin rests on knowing the drag model.',
    ]
    return '\n'.join(lines)


if __name__ == '__main__':
    sys.exit(main())

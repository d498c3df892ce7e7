"""6-DoF quadrotor dynamics: rigid body, rotors, aerodynamics, wind, ground (pure
core, no ROS).

Frames and units: position p_ned_m in map_ned, velocity v_frd_mps of the centre
of mass relative to map_ned expressed in the body frame FRD, attitude q_ned_frd
([w, x, y, z], rotates FRD vectors into NED), body rates omega_frd_radps, rotor
speeds [rad/s] (numbering of quad_core.vehicle.x_layout). SI units throughout.

Equations (per RK4 stage; see :func:`_make_rhs`)
-------------------------------------------------
* Newton in the body frame with the transport theorem (doc 001, "Linear
  Equations of Motion"):  m (v_dot + omega x v) = F_frd + m R^T g_ned,
  g_ned = (0, 0, GRAVITY_MPS2). Doc 001's expanded component form has the signs
  of the x and y gravity terms flipped (it writes +g sin(theta)); R^T g_ned gives
  -g sin(theta) for nose-up pitch, which is what is implemented.
* Euler (doc 001, "Angular Equations of Motion"; doc 004, body-frame equations):
  J omega_dot = tau_frd - omega x (J omega).
* Kinematics: p_dot = R v (doc 001); q_dot = 1/2 q (x) [0, omega] (doc 004,
  "Propagating the Quaternion Vector"; quad_core.frames.quat_derivative, inlined
  here for speed and tested equal to it).
* Rotor i at r_i with spin s_i and speed w_i (doc 000, "Thrust force & torques";
  quad_core.vehicle): thrust k_f w_i^2 along -z_FRD, reaction torque
  s_i k_m w_i^2 about z_FRD, moment r_i x F_i of every force applied at the hub.
* Rotor drag (Faessler, Franchi, Scaramuzza 2018, the "H force" of RotorPy's
  Multirotor.compute_body_wrench): H_i = -w_i diag(k_d, k_d, k_z) u_i with the
  hub's air-relative velocity u_i = v - R^T wind_ned + omega x r_i, applied at the
  hub. RotorPy's k_h (translational lift) and k_flap (flapping moment) are not
  modelled (both are 0 for its Crazyflie).
* Body drag (RotorPy's parasitic drag): D = -|v_rel| diag(c) v_rel at the CoM,
  c = vehicle.body_drag_frd, v_rel = v - R^T wind_ned.
* Motors: first-order lag w_dot = (c - w) / tau with tau = motor_tau_s when
  spinning up and motor_tau_down_s (if given) when spinning down; commands are
  clamped to [rotor_speed_min, rotor_speed_max] and held constant over a step, so
  the lag is integrated in closed form, w(t) = c + (w0 - c) exp(-t / tau), which
  is exact, unconditionally stable and never overshoots the command; RK4 sees the
  rotor speeds at its stage times as a known input. motor_lag=False: the rotors
  follow the clamped command instantly.
* Integration: classic fixed-step RK4 of (p, v, q, omega), q renormalised after
  every step. No randomness anywhere except the seeded gusts: runs repeat bit for
  bit.

Ground (z_ned = 0, for the centre of mass; config.ground)
----------------------------------------------------------
A rigid, inelastic plane with sticking friction:
* At the start of a step the vehicle is *in contact* when p_z >= 0, it is not
  moving up (NED vertical speed >= 0) and the net non-ground force does not lift
  it (vertical NED acceleration without the ground >= 0). It then rests: p_z = 0,
  v = 0, omega = 0, attitude and horizontal position unchanged; only the rotor
  speeds evolve. This is exact (no drift, no jitter) for any number of steps.
  Friction and the contact moment are assumed to hold any horizontal force and any
  torque, so a landed vehicle neither slides nor rotates.
* Otherwise the step is an ordinary RK4 flight step. If it ends below the plane
  (p_z > 0) it is a *touchdown*: p_z is clamped to 0, velocity and rates are set
  to 0 (inelastic impact, friction), and the attitude is levelled keeping the yaw.
  The touchdown is a *crash* when the downward speed at the end of the step
  exceeds config.crash_speed_mps or the tilt exceeds config.crash_tilt_rad; a
  crashed vehicle keeps its attitude, and :attr:`QuadDynamics.crashed` stays True
  until :meth:`QuadDynamics.reset`.
* Take-off: once thrust exceeds what holds the vehicle down, the contact test
  fails and the vehicle flies.
:attr:`QuadDynamics.last_contact` (a :class:`ContactInfo`) describes the last step.

Flat state layout (the fast paths :meth:`QuadDynamics.step_flat`,
:meth:`QuadDynamics.specific_force_flat` and :class:`BatchDynamics`): 17 floats
[p_ned(3), v_frd(3), q_ned_frd(4), omega_frd(3), rotor_speeds(4)]; see
:data:`STATE_SIZE` and the IDX_* slices.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quad_core.constants import GRAVITY_MPS2
from quad_core.frames import check_vector, quat_to_dcm_rows, yaw_to_quat, yaws_to_quats
from quad_core.types import MotorCommand, VehicleState
from quad_core.vehicle import VehicleParams
from quad_sim.wind import GustConfig, GustField

__all__ = ['GustConfig', 'DynamicsConfig', 'ContactInfo', 'QuadDynamics', 'BatchDynamics',
           'STATE_SIZE', 'IDX_P', 'IDX_V', 'IDX_Q', 'IDX_OMEGA', 'IDX_ROTORS',
           'state_to_array', 'state_from_array']

STATE_SIZE = 17
IDX_P = slice(0, 3)
IDX_V = slice(3, 6)
IDX_Q = slice(6, 10)
IDX_OMEGA = slice(10, 13)
IDX_ROTORS = slice(13, 17)


@dataclass(frozen=True)
class DynamicsConfig:
    """Switches of the dynamics model (see the module docstring).

    rotor_drag: Faessler 2018 linear rotor drag with vehicle.k_d / k_z.
    body_drag: quadratic body drag with vehicle.body_drag_frd.
    motor_lag: first-order motor lag; False = speeds follow the command instantly.
    ground: ground plane z_ned = 0.
    wind_ned_mps: (3,) constant mean wind in NED [m/s] (velocity of the air).
    gust: optional seeded gusts added to the mean wind (quad_sim.wind).
    crash_speed_mps: touchdown with a larger downward speed is a crash [m/s].
    crash_tilt_rad: touchdown with a larger tilt (angle between body z and NED z)
      is a crash [rad].
    """
    rotor_drag: bool = True
    body_drag: bool = True
    motor_lag: bool = True
    ground: bool = True
    wind_ned_mps: tuple = (0.0, 0.0, 0.0)
    gust: GustConfig | None = None
    crash_speed_mps: float = 2.0
    crash_tilt_rad: float = math.radians(45.0)

    def __post_init__(self):
        w = check_vector(self.wind_ned_mps, 3, 'DynamicsConfig.wind_ned_mps')
        object.__setattr__(self, 'wind_ned_mps', tuple(float(x) for x in w))
        for name in ('rotor_drag', 'body_drag', 'motor_lag', 'ground'):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f'DynamicsConfig.{name} must be a bool')
        if self.gust is not None and not isinstance(self.gust, GustConfig):
            raise ValueError('DynamicsConfig.gust must be a GustConfig or None')
        if not (math.isfinite(self.crash_speed_mps) and self.crash_speed_mps > 0):
            raise ValueError('DynamicsConfig.crash_speed_mps must be finite and > 0')
        if not (0.0 < self.crash_tilt_rad <= math.pi):
            raise ValueError('DynamicsConfig.crash_tilt_rad must be in (0, pi]')


@dataclass(frozen=True)
class ContactInfo:
    """Ground contact during the last step.

    in_contact: the vehicle rests on the ground at the end of the step.
    touchdown: it hit the ground during this step (airborne before).
    impact_speed_mps: downward NED speed at the touchdown [m/s] (0 if none).
    tilt_rad: tilt at the touchdown [rad] (0 if none).
    crash: this touchdown was a crash.
    """
    in_contact: bool = False
    touchdown: bool = False
    impact_speed_mps: float = 0.0
    tilt_rad: float = 0.0
    crash: bool = False


# ---------------------------------------------------------------------------
# dataclass <-> flat state
# ---------------------------------------------------------------------------

_FIELDS = (('p_ned_m', 3), ('v_frd_mps', 3), ('q_ned_frd', 4), ('omega_frd_radps', 3),
           ('rotor_speeds_radps', 4))


def _flat_from_state(state: VehicleState) -> list:
    """VehicleState -> list of 17 floats; ValueError on bad shapes / non-finite /
    non-unit quaternion (normalised if within 1e-6)."""
    if not isinstance(state, VehicleState):
        raise ValueError(f'state must be a VehicleState, got {type(state).__name__}')
    try:
        arrays = tuple(getattr(state, name) for name, _ in _FIELDS)
        fast = all(a.shape == (n,) for a, (_, n) in zip(arrays, _FIELDS))
    except AttributeError:      # lists or tuples: the checked conversion below
        fast = False
    if fast:
        flat = np.concatenate(arrays).astype(float, copy=False).tolist()
    else:
        flat = []
        for name, n in _FIELDS:
            flat += check_vector(getattr(state, name), n, f'VehicleState.{name}').tolist()
    if not math.isfinite(sum(flat)):
        for name, n in _FIELDS:
            check_vector(getattr(state, name), n, f'VehicleState.{name}')
    qw, qx, qy, qz = flat[6:10]
    nq = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if abs(nq - 1.0) > 1e-6:
        raise ValueError('VehicleState.q_ned_frd must be a unit quaternion [w, x, y, z] '
                         f'of shape (4,), got norm {nq:.6g}')
    if abs(nq - 1.0) > 1e-15:     # leave our own renormalised q alone (a few ulp)
        flat[6:10] = [qw / nq, qx / nq, qy / nq, qz / nq]
    return flat


def _state_from_flat(s) -> VehicleState:
    # One array, five non-overlapping views: cheaper than five arrays, and no field
    # can change another.
    a = np.array(s)
    return VehicleState(a[0:3], a[3:6], a[6:10], a[10:13], a[13:17])


def _cmd_list(cmd: MotorCommand) -> list:
    if not isinstance(cmd, MotorCommand):
        raise ValueError(f'cmd must be a MotorCommand, got {type(cmd).__name__}')
    a = cmd.rotor_speeds_radps
    if type(a) is not np.ndarray or a.shape != (4,):
        a = check_vector(a, 4, 'MotorCommand.rotor_speeds_radps')
    c = a.tolist()
    if not math.isfinite(sum(c)):
        check_vector(a, 4, 'MotorCommand.rotor_speeds_radps')
    return c


def _check_dt(dt) -> float:
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f'dt must be a finite number > 0 [s], got {dt!r}')
    return dt


def state_to_array(state: VehicleState) -> np.ndarray:
    """VehicleState -> flat (17,) array [p, v_frd, q, omega, rotor_speeds]."""
    return np.array(_flat_from_state(state))


def state_from_array(a) -> VehicleState:
    """Flat (17,) array -> VehicleState (validated like step() inputs)."""
    a = check_vector(a, STATE_SIZE, 'flat state')
    return VehicleState(a[IDX_P].copy(), a[IDX_V].copy(), a[IDX_Q].copy(),
                        a[IDX_OMEGA].copy(), a[IDX_ROTORS].copy())


# ---------------------------------------------------------------------------
# the force model and the derivative, scalar Python floats (rhs about 4 us per
# call; the wrench alone is what the accelerometer needs)
# ---------------------------------------------------------------------------

def _model_constants(vehicle: VehicleParams, config: DynamicsConfig) -> dict:
    """Plain floats the scalar and the batched derivative share."""
    J = vehicle.inertia_frd_kg_m2.tolist()
    Ji = vehicle.inertia_inv_frd.tolist()
    rotors = tuple((float(r[0]), float(r[1]), float(r[2]), float(s) * vehicle.k_m)
                   for r, s in zip(vehicle.rotor_pos_frd_m, vehicle.rotor_spin))
    return dict(
        inv_m=1.0 / vehicle.mass_kg, g=GRAVITY_MPS2, kf=float(vehicle.k_f),
        kd=float(vehicle.k_d), kz=float(vehicle.k_z), rotor_drag=config.rotor_drag,
        cx=float(vehicle.body_drag_frd[0]), cy=float(vehicle.body_drag_frd[1]),
        cz=float(vehicle.body_drag_frd[2]),
        body_drag=config.body_drag and bool(np.any(vehicle.body_drag_frd > 0)),
        J=J, Ji=Ji, rotors=rotors)


def _make_wrench(C: dict):
    """Return wrench(x, W, wn, we, wd) -> 15-tuple (r00, r01, r02, r10, r11, r12, r20,
    r21, r22, Fx, Fy, Fz, Mx, My, Mz): R_ned_frd of x's q / |q| (row by row) and the
    non-gravitational force F_frd [N] and moment M_frd [N m] about the CoM (thrust,
    rotor reaction torques, rotor drag, body drag; module docstring) for
    x = (p_ned, v_frd, q_ned_frd, omega_frd, ...), rotor speeds W (4 floats) [rad/s]
    and wind (wn, we, wd) in NED [m/s]. The one force model: the RK4 derivative
    (:func:`_make_rhs`) and the accelerometer (F / m,
    :meth:`QuadDynamics.specific_force_flat`) both use it."""
    kf, kd, kz = C['kf'], C['kd'], C['kz']
    rotor_drag, body_drag = C['rotor_drag'], C['body_drag']
    cx, cy, cz = C['cx'], C['cy'], C['cz']
    rotors = C['rotors']
    sqrt = math.sqrt

    def wrench(x, W, wn, we, wd):
        vx, vy, vz, qw, qx, qy, qz, ox, oy, oz = x[3:13]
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
        Fx = 0.0
        Fy = 0.0
        Fz = 0.0
        Mx = 0.0
        My = 0.0
        Mz = 0.0
        for (rx, ry, rz, skm), w in zip(rotors, W):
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
        if body_drag:
            n = sqrt(ax * ax + ay * ay + az * az)
            Fx -= n * cx * ax
            Fy -= n * cy * ay
            Fz -= n * cz * az
        return r00, r01, r02, r10, r11, r12, r20, r21, r22, Fx, Fy, Fz, Mx, My, Mz

    return wrench


def _make_rhs(C: dict, wrench):
    """Return rhs(x, W, wn, we, wd) -> 13-tuple: time derivative of
    x = (p_ned, v_frd, q_ned_frd, omega_frd) for rotor speeds W (4 floats) and
    wind (wn, we, wd) in NED [m/s] (equations: module docstring), with the forces
    and moments of ``wrench`` (:func:`_make_wrench`)."""
    inv_m, g = C['inv_m'], C['g']
    (J00, J01, J02), (J10, J11, J12), (J20, J21, J22) = C['J']
    (I00, I01, I02), (I10, I11, I12), (I20, I21, I22) = C['Ji']

    def rhs(x, W, wn, we, wd):
        (r00, r01, r02, r10, r11, r12, r20, r21, r22,
         Fx, Fy, Fz, Mx, My, Mz) = wrench(x, W, wn, we, wd)
        vx, vy, vz, qw, qx, qy, qz, ox, oy, oz = x[3:13]
        # Newton (transport theorem): v_dot = F/m + R^T g - omega x v
        dvx = Fx * inv_m + g * r20 - (oy * vz - oz * vy)
        dvy = Fy * inv_m + g * r21 - (oz * vx - ox * vz)
        dvz = Fz * inv_m + g * r22 - (ox * vy - oy * vx)
        # Euler: J omega_dot = M - omega x J omega
        hx = J00 * ox + J01 * oy + J02 * oz
        hy = J10 * ox + J11 * oy + J12 * oz
        hz = J20 * ox + J21 * oy + J22 * oz
        tx = Mx - (oy * hz - oz * hy)
        ty = My - (oz * hx - ox * hz)
        tz = Mz - (ox * hy - oy * hx)
        return (r00 * vx + r01 * vy + r02 * vz,
                r10 * vx + r11 * vy + r12 * vz,
                r20 * vx + r21 * vy + r22 * vz,
                dvx, dvy, dvz,
                0.5 * (-qx * ox - qy * oy - qz * oz),
                0.5 * (qw * ox + qy * oz - qz * oy),
                0.5 * (qw * oy - qx * oz + qz * ox),
                0.5 * (qw * oz + qx * oy - qy * ox),
                I00 * tx + I01 * ty + I02 * tz,
                I10 * tx + I11 * ty + I12 * tz,
                I20 * tx + I21 * ty + I22 * tz)

    return rhs


def _level_keep_yaw(qw, qx, qy, qz):
    """Level attitude with the heading of q: yaw = atan2(R10, R00)."""
    (r00, _, _), (r10, _, _), _ = quat_to_dcm_rows(qw, qx, qy, qz)
    return tuple(yaw_to_quat(math.atan2(r10, r00)).tolist())


class _MotorLag:
    """Closed-form first-order lag factors exp(-dt/(2 tau)), exp(-dt/tau), cached
    for the last dt (up and down time constants)."""

    def __init__(self, vehicle: VehicleParams):
        self.tau_up, self.tau_down = vehicle.motor_time_constants_s
        self.dt = None

    def factors(self, dt):
        if dt != self.dt:
            uh = math.exp(-0.5 * dt / self.tau_up)
            dh = math.exp(-0.5 * dt / self.tau_down)
            self.f = (uh, uh * uh, dh, dh * dh)
            self.dt = dt
        return self.f


class _Wind:
    """Mean wind + gusts as a function of time, with a one-entry cache (the end of
    one step is the start of the next)."""

    def __init__(self, config: DynamicsConfig):
        self.mean = config.wind_ned_mps
        self.gust = GustField(config.gust) if config.gust is not None else None
        self._t = None
        self._v = self.mean

    def __call__(self, t):
        if self.gust is None:
            return self.mean
        if t != self._t:
            gn, ge, gd = self.gust(t)
            m = self.mean
            self._v = (m[0] + gn, m[1] + ge, m[2] + gd)
            self._t = t
        return self._v


class QuadDynamics:
    """One quadrotor: fixed-step RK4 of the 6-DoF model (module docstring).

    Attributes:
      vehicle, config: the model.
      time_s: simulation time [s]; advanced by every step (it drives the gusts).
      crashed: True after any crash touchdown, until reset().
      crash_time_s: time_s at the end of the step of the first crash (None if none).
      last_contact: ContactInfo of the last step.
    """

    def __init__(self, vehicle: VehicleParams, config: DynamicsConfig = DynamicsConfig()):
        if not isinstance(vehicle, VehicleParams):
            raise ValueError('vehicle must be a VehicleParams')
        if not isinstance(config, DynamicsConfig):
            raise ValueError('config must be a DynamicsConfig')
        self.vehicle = vehicle
        self.config = config
        self._C = _model_constants(vehicle, config)
        self._wrench = _make_wrench(self._C)
        self._rhs = _make_rhs(self._C, self._wrench)
        self._lag = _MotorLag(vehicle)
        self._wind = _Wind(config)
        self._wmin = float(vehicle.rotor_speed_min_radps)
        self._wmax = float(vehicle.rotor_speed_max_radps)
        self.reset()

    def reset(self, t_s: float = 0.0):
        """Clear the crash flag and contact info; set the clock to t_s [s]."""
        self.time_s = float(t_s)
        self.crashed = False
        self.crash_time_s = None
        self._contact = (False, False, 0.0, 0.0, False)

    @property
    def last_contact(self) -> ContactInfo:
        return ContactInfo(*self._contact)

    def wind_ned_mps(self, t_s: float | None = None) -> np.ndarray:
        """Wind velocity (mean + gust) in NED at t_s (default: now) [m/s]."""
        return np.array(self._wind(self.time_s if t_s is None else float(t_s)))

    # -- public dataclass API ------------------------------------------------
    def step(self, state: VehicleState, cmd: MotorCommand, dt: float) -> VehicleState:
        """Advance one RK4 step of dt [s] with cmd held constant; returns the new state."""
        s = self.step_flat(_flat_from_state(state), _cmd_list(cmd), _check_dt(dt))
        return _state_from_flat(s)

    def simulate(self, state: VehicleState, cmd: MotorCommand, duration: float,
                 dt: float = 1e-3) -> VehicleState:
        """Hold cmd for duration [s] in n = ceil(duration / dt) equal substeps of
        duration / n <= dt (for a control period: duration = period)."""
        duration = _check_dt(duration)
        dt = _check_dt(dt)
        n = max(1, math.ceil(duration / dt - 1e-9))
        h = duration / n
        s = _flat_from_state(state)
        c = _cmd_list(cmd)
        for _ in range(n):
            s = self.step_flat(s, c, h)
        return _state_from_flat(s)

    def state_derivative(self, state: VehicleState, cmd: MotorCommand,
                         t_s: float | None = None) -> np.ndarray:
        """(17,) time derivative [p_dot_ned, v_dot_frd, q_dot, omega_dot_frd,
        rotor_accel] of the flight model (ground ignored) at t_s (default: now),
        with the clamped command (rotor_accel from the motor lag; 0 with
        motor_lag=False, when the forces use the command itself)."""
        s = _flat_from_state(state)
        c = self._clamp(_cmd_list(cmd))
        W = s[13:17]
        if self.config.motor_lag:
            tu, td = self._lag.tau_up, self._lag.tau_down
            wdot = [(ci - wi) / (tu if ci >= wi else td) for ci, wi in zip(c, W)]
        else:
            W, wdot = c, [0.0] * 4
        k = self._rhs(s, W, *self._wind(self.time_s if t_s is None else float(t_s)))
        return np.array(list(k) + wdot)

    def specific_force_frd(self, state: VehicleState, cmd: MotorCommand) -> np.ndarray:
        """Accelerometer reading at the CoM [m/s^2, FRD]: (total force - gravity)/m,
        i.e. a - R^T g = F / m with F the non-gravitational force of the model. In
        contact with the ground (the rest condition of the module docstring) the
        vehicle does not accelerate: -R^T g_ned. Rotor speeds are the state's (the
        command's with motor_lag=False). Validated entry point of
        :meth:`specific_force_flat`."""
        return np.array(self.specific_force_flat(_flat_from_state(state), _cmd_list(cmd)))

    # -- fast path -----------------------------------------------------------
    def _clamp(self, c):
        lo, hi = self._wmin, self._wmax
        return [lo if ci < lo else hi if ci > hi else ci for ci in c]

    def specific_force_flat(self, s, c) -> tuple:
        """:meth:`specific_force_frd` on a flat state s (17 floats, layout in the module
        docstring) with commanded rotor speeds c (4 floats) [rad/s], at time_s; returns
        3 floats [m/s^2, FRD]. No validation (the simulator's per-step IMU)."""
        W = s[13:17] if self.config.motor_lag else self._clamp(c)
        wind = self._wind(self.time_s)
        if self.config.ground and s[2] >= 0.0 and _resting(s, self._rhs(s, W, *wind)):
            g = self._C['g']
            r20, r21, r22 = _third_row(s)
            return -g * r20, -g * r21, -g * r22
        F = self._wrench(s, W, *wind)
        inv_m = self._C['inv_m']
        return F[9] * inv_m, F[10] * inv_m, F[11] * inv_m

    def step_flat(self, s, c, dt: float) -> list:
        """One step on a flat state (17 floats, layout in the module docstring)
        with commanded rotor speeds c (4 floats) [rad/s]; returns a new list. No
        validation: step() is the checked entry point."""
        cfg = self.config
        lo, hi = self._wmin, self._wmax
        c = [lo if ci < lo else hi if ci > hi else ci for ci in c]
        if cfg.motor_lag:
            uh, uf, dh, df = self._lag.factors(dt)
            W0 = s[13:17]
            Wm = []
            W1 = []
            for ci, wi in zip(c, W0):
                e = wi - ci
                if ci >= wi:
                    Wm.append(ci + e * uh)
                    W1.append(ci + e * uf)
                else:
                    Wm.append(ci + e * dh)
                    W1.append(ci + e * df)
        else:
            W0 = Wm = W1 = c
        t = self.time_s
        rhs = self._rhs
        h2 = 0.5 * dt
        wa = self._wind(t)
        wb = self._wind(t + h2)
        k1 = rhs(s, W0, *wa)
        if cfg.ground and s[2] >= 0.0 and _resting(s, k1):
            self.time_s = t + dt
            self._contact = (True, False, 0.0, 0.0, False)
            return [s[0], s[1], 0.0, 0.0, 0.0, 0.0, s[6], s[7], s[8], s[9],
                    0.0, 0.0, 0.0] + list(W1)
        x = s[0:13]
        k2 = rhs([xi + h2 * ki for xi, ki in zip(x, k1)], Wm, *wb)
        k3 = rhs([xi + h2 * ki for xi, ki in zip(x, k2)], Wm, *wb)
        k4 = rhs([xi + dt * ki for xi, ki in zip(x, k3)], W1, *self._wind(t + dt))
        h6 = dt / 6.0
        n = [xi + h6 * (a + 2.0 * b + 2.0 * c_ + d)
             for xi, a, b, c_, d in zip(x, k1, k2, k3, k4)]
        qw, qx, qy, qz = n[6:10]
        iq = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        n[6:10] = qw * iq, qx * iq, qy * iq, qz * iq
        self.time_s = t + dt
        if cfg.ground and n[2] > 0.0:
            return self._touchdown(n, W1)
        self._contact = (False, False, 0.0, 0.0, False)
        n += W1
        return n

    def _touchdown(self, n, W1):
        r20, r21, r22 = _third_row(n)
        v_down = r20 * n[3] + r21 * n[4] + r22 * n[5]
        tilt = math.acos(max(-1.0, min(1.0, r22)))
        crash = v_down > self.config.crash_speed_mps or tilt > self.config.crash_tilt_rad
        q = tuple(n[6:10]) if crash else _level_keep_yaw(*n[6:10])
        if crash and not self.crashed:
            self.crashed = True
            self.crash_time_s = self.time_s
        self._contact = (True, True, v_down, tilt, crash)
        return [n[0], n[1], 0.0, 0.0, 0.0, 0.0, *q, 0.0, 0.0, 0.0] + list(W1)


def _third_row(s):
    """Third row of R_ned_frd (body components of NED down) of a unit q in s[6:10]."""
    return quat_to_dcm_rows(*s[6:10])[2]


def _resting(s, k):
    """Contact rest test (state on or below the plane): not moving up, and the
    non-ground forces do not accelerate it up. d/dt (R v)_z = (R (v_dot + omega x v))_z."""
    r20, r21, r22 = _third_row(s)
    vx, vy, vz, ox, oy, oz = s[3], s[4], s[5], s[10], s[11], s[12]
    v_down = r20 * vx + r21 * vy + r22 * vz
    a_down = (r20 * (k[3] + (oy * vz - oz * vy)) + r21 * (k[4] + (oz * vx - ox * vz))
              + r22 * (k[5] + (ox * vy - oy * vx)))
    return v_down >= 0.0 and a_down >= 0.0


# ---------------------------------------------------------------------------
# batched stepper: the same equations, vectorised over N vehicles
# ---------------------------------------------------------------------------

def _make_rhs_batch(C: dict):
    """Vectorised twin of _make_rhs (same operations in the same order, so results
    agree with the scalar path to rounding): x is a list of 13 arrays (N,), W a
    list of 4 arrays (N,)."""
    inv_m, g, kf, kd, kz = C['inv_m'], C['g'], C['kf'], C['kd'], C['kz']
    rotor_drag, body_drag = C['rotor_drag'], C['body_drag']
    cx, cy, cz = C['cx'], C['cy'], C['cz']
    (J00, J01, J02), (J10, J11, J12), (J20, J21, J22) = C['J']
    (I00, I01, I02), (I10, I11, I12), (I20, I21, I22) = C['Ji']
    rotors = C['rotors']
    sqrt = np.sqrt

    def rhs(x, W, wn, we, wd):
        vx, vy, vz, qw, qx, qy, qz, ox, oy, oz = x[3:13]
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
        ax = vx - (r00 * wn + r10 * we + r20 * wd)
        ay = vy - (r01 * wn + r11 * we + r21 * wd)
        az = vz - (r02 * wn + r12 * we + r22 * wd)
        Fx = 0.0
        Fy = 0.0
        Fz = 0.0
        Mx = 0.0
        My = 0.0
        Mz = 0.0
        for (rx, ry, rz, skm), w in zip(rotors, W):
            w2 = w * w
            f = kf * w2
            Fz = Fz - f
            Mx = Mx - ry * f
            My = My + rx * f
            Mz = Mz + skm * w2
            if rotor_drag:
                hx = -w * kd * (ax + (oy * rz - oz * ry))
                hy = -w * kd * (ay + (oz * rx - ox * rz))
                hz = -w * kz * (az + (ox * ry - oy * rx))
                Fx = Fx + hx
                Fy = Fy + hy
                Fz = Fz + hz
                Mx = Mx + (ry * hz - rz * hy)
                My = My + (rz * hx - rx * hz)
                Mz = Mz + (rx * hy - ry * hx)
        if body_drag:
            n = sqrt(ax * ax + ay * ay + az * az)
            Fx = Fx - n * cx * ax
            Fy = Fy - n * cy * ay
            Fz = Fz - n * cz * az
        dvx = Fx * inv_m + g * r20 - (oy * vz - oz * vy)
        dvy = Fy * inv_m + g * r21 - (oz * vx - ox * vz)
        dvz = Fz * inv_m + g * r22 - (ox * vy - oy * vx)
        hx = J00 * ox + J01 * oy + J02 * oz
        hy = J10 * ox + J11 * oy + J12 * oz
        hz = J20 * ox + J21 * oy + J22 * oz
        tx = Mx - (oy * hz - oz * hy)
        ty = My - (oz * hx - ox * hz)
        tz = Mz - (ox * hy - oy * hx)
        return [r00 * vx + r01 * vy + r02 * vz,
                r10 * vx + r11 * vy + r12 * vz,
                r20 * vx + r21 * vy + r22 * vz,
                dvx, dvy, dvz,
                0.5 * (-qx * ox - qy * oy - qz * oz),
                0.5 * (qw * ox + qy * oz - qz * oy),
                0.5 * (qw * oy - qx * oz + qz * ox),
                0.5 * (qw * oz + qx * oy - qy * ox),
                I00 * tx + I01 * ty + I02 * tz,
                I10 * tx + I11 * ty + I12 * tz,
                I20 * tx + I21 * ty + I22 * tz]

    return rhs


class BatchDynamics:
    """N independent copies of one vehicle, stepped together with numpy (for
    parameter sweeps and Monte Carlo). Same model, equations, ground handling and
    configuration as QuadDynamics; results agree with it to rounding (~1e-15
    relative per step).

    States are (N, 17) arrays in the flat layout [p_ned, v_frd, q_ned_frd,
    omega_frd, rotor_speeds]; commands (N, 4) rotor speeds [rad/s].
    Attributes after a step: crashed (N,) bool (sticky until reset()),
    in_contact (N,) bool, touchdown (N,) bool, time_s (shared clock).
    """

    def __init__(self, vehicle: VehicleParams, config: DynamicsConfig = DynamicsConfig()):
        if not isinstance(vehicle, VehicleParams):
            raise ValueError('vehicle must be a VehicleParams')
        if not isinstance(config, DynamicsConfig):
            raise ValueError('config must be a DynamicsConfig')
        self.vehicle = vehicle
        self.config = config
        self._C = _model_constants(vehicle, config)
        self._rhs = _make_rhs_batch(self._C)
        self._lag = _MotorLag(vehicle)
        self._wind = _Wind(config)
        self.reset()

    def reset(self, t_s: float = 0.0):
        """Clear crash flags and contact info; set the clock to t_s [s]."""
        self.time_s = float(t_s)
        self.crashed = None
        self.in_contact = None
        self.touchdown = None

    def _check(self, states, cmds):
        X = np.asarray(states, dtype=float)
        if X.ndim != 2 or X.shape[1] != STATE_SIZE:
            raise ValueError(f'states must have shape (N, {STATE_SIZE}), got {X.shape}')
        U = np.asarray(cmds, dtype=float)
        if U.shape != (X.shape[0], 4):
            raise ValueError(f'cmds must have shape ({X.shape[0]}, 4), got {U.shape}')
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
            raise ValueError('states and cmds must be finite')
        Q = X[:, IDX_Q]
        nq = np.sqrt(Q[:, 0] * Q[:, 0] + Q[:, 1] * Q[:, 1] + Q[:, 2] * Q[:, 2] + Q[:, 3] * Q[:, 3])
        if np.any(np.abs(nq - 1.0) > 1e-6):
            raise ValueError('states[:, 6:10] must be unit quaternions [w, x, y, z]')
        off = np.abs(nq - 1.0) > 1e-15          # same rule as the scalar path
        if np.any(off):
            X = X.copy()
            X[off, 6:10] /= nq[off, None]
        if self.crashed is None or self.crashed.shape != (X.shape[0],):
            self.crashed = np.zeros(X.shape[0], dtype=bool)
        return X, U

    def step(self, states, cmds, dt: float) -> np.ndarray:
        """One RK4 step of dt [s] for all N vehicles; returns a new (N, 17) array."""
        X, U = self._check(states, cmds)
        return self._step(X, U, _check_dt(dt))

    def simulate(self, states, cmds, duration: float, dt: float = 1e-3) -> np.ndarray:
        """Hold cmds for duration [s] in ceil(duration / dt) equal substeps."""
        X, U = self._check(states, cmds)
        duration = _check_dt(duration)
        dt = _check_dt(dt)
        n = max(1, math.ceil(duration / dt - 1e-9))
        h = duration / n
        for _ in range(n):
            X = self._step(X, U, h)
        return X

    def _step(self, X, U, dt):
        cfg = self.config
        vh = self.vehicle
        Uc = np.clip(U, vh.rotor_speed_min_radps, vh.rotor_speed_max_radps)
        c = [Uc[:, i] for i in range(4)]
        if cfg.motor_lag:
            uh, uf, dh, df = self._lag.factors(dt)
            W0 = [X[:, 13 + i] for i in range(4)]
            Wm, W1 = [], []
            for ci, wi in zip(c, W0):
                e = wi - ci
                up = ci >= wi
                Wm.append(ci + e * np.where(up, uh, dh))
                W1.append(ci + e * np.where(up, uf, df))
        else:
            W0 = Wm = W1 = c
        t = self.time_s
        rhs = self._rhs
        h2 = 0.5 * dt
        x = [X[:, i] for i in range(13)]
        k1 = rhs(x, W0, *self._wind(t))
        wb = self._wind(t + h2)
        k2 = rhs([xi + h2 * ki for xi, ki in zip(x, k1)], Wm, *wb)
        k3 = rhs([xi + h2 * ki for xi, ki in zip(x, k2)], Wm, *wb)
        k4 = rhs([xi + dt * ki for xi, ki in zip(x, k3)], W1, *self._wind(t + dt))
        h6 = dt / 6.0
        out = np.empty_like(X)
        for i in range(13):
            out[:, i] = x[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        q = out[:, 6:10]
        # Same operation order as the scalar path: q * (1 / |q|).
        iq = 1.0 / np.sqrt(q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1] + q[:, 2] * q[:, 2]
                           + q[:, 3] * q[:, 3])
        q *= iq[:, None]
        for i in range(4):
            out[:, 13 + i] = W1[i]
        self.time_s = t + dt
        N = X.shape[0]
        if not cfg.ground:
            self.in_contact = np.zeros(N, dtype=bool)
            self.touchdown = np.zeros(N, dtype=bool)
            return out
        # Resting vehicles (start of step, same test as the scalar _resting).
        r20, r21, r22 = quat_to_dcm_rows(*x[6:10])[2]
        vx, vy, vz, ox, oy, oz = x[3], x[4], x[5], x[10], x[11], x[12]
        v_down = r20 * vx + r21 * vy + r22 * vz
        a_down = (r20 * (k1[3] + (oy * vz - oz * vy)) + r21 * (k1[4] + (oz * vx - ox * vz))
                  + r22 * (k1[5] + (ox * vy - oy * vx)))
        rest = (x[2] >= 0.0) & (v_down >= 0.0) & (a_down >= 0.0)
        if np.any(rest):
            out[rest, 0:2] = X[rest, 0:2]
            out[rest, 2:6] = 0.0
            out[rest, 6:10] = X[rest, 6:10]
            out[rest, 10:13] = 0.0
        touch = ~rest & (out[:, 2] > 0.0)
        if np.any(touch):
            T = out[touch]
            (r00, _, _), (r10, _, _), (r20, r21, r22) = quat_to_dcm_rows(
                T[:, 6], T[:, 7], T[:, 8], T[:, 9])
            vd = r20 * T[:, 3] + r21 * T[:, 4] + r22 * T[:, 5]
            tilt = np.arccos(np.clip(r22, -1.0, 1.0))
            crash = (vd > cfg.crash_speed_mps) | (tilt > cfg.crash_tilt_rad)
            level = yaws_to_quats(np.arctan2(r10, r00))
            T[:, 6:10] = np.where(crash[:, None], T[:, 6:10], level)
            T[:, 2:6] = 0.0
            T[:, 10:13] = 0.0
            out[touch] = T
            idx = np.flatnonzero(touch)
            self.crashed[idx[crash]] = True
        self.in_contact = rest | touch
        self.touchdown = touch
        return out

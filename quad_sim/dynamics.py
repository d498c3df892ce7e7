"""6-DoF quadrotor dynamics: rigid body, rotors, aerodynamics, wind, ground (pure
core, no ROS).

Frames and units: position p_ned_m in map_ned, velocity v_frd_mps of the centre
of mass relative to map_ned expressed in the body frame FRD, attitude q_ned_frd
([w, x, y, z], rotates FRD vectors into NED), body rates omega_frd_radps, rotor
speeds [rad/s] (numbering of quad_core.vehicle.x_layout). SI units throughout.

Equations (per RK4 stage; see :func:`quad_sim._kernels.rhs`)
-------------------------------------------------------------
* Newton in the body frame with the transport theorem (doc 001, "Linear
  Equations of Motion"):  m (v_dot + omega x v) = F_frd + m R^T g_ned,
  g_ned = (0, 0, GRAVITY_MPS2). Doc 001's expanded component form has the signs
  of the x and y gravity terms flipped (it writes +g sin(theta)); R^T g_ned gives
  -g sin(theta) for nose-up pitch, which is what is implemented.
* Euler (doc 001, "Angular Equations of Motion"; doc 004, body-frame equations):
  J omega_dot = tau_frd - omega x (J omega).
* Kinematics: p_dot = R v (doc 001); q_dot = 1/2 q (x) [0, omega] (doc 004,
  "Propagating the Quaternion Vector"; quad_core.frames.quat_derivative, inlined
  in the kernel for speed and tested equal to it).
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

Implementation: the arithmetic (all of the above per step) is in
:mod:`quad_sim._kernels`, written once and compiled by numba when it is installed
(:mod:`quad_core.jit`; ``QUAD_FLIGHT_NO_JIT=1`` runs the same code interpreted, with
the same results bit for bit); QuadDynamics and BatchDynamics call the same step
kernel. The classes here validate, keep the clock, evaluate the wind and keep the
contact and crash bookkeeping. The first step in a process loads the compiled code
(from numba's on-disk cache; the first process after an install compiles it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quad_core.constants import GRAVITY_MPS2
from quad_core.frames import check_vector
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
# the kernels (quad_sim._kernels): imported on first use, so a process that only
# reads DynamicsConfig (parameter parsing, docs) does not import numba
# ---------------------------------------------------------------------------

_K = None


def _kernels():
    global _K
    if _K is None:
        from quad_sim import _kernels as k
        _K = k
    return _K


def _model_constants(vehicle: VehicleParams, config: DynamicsConfig) -> np.ndarray:
    """The constants vector C of the kernels (layout K_* in quad_sim._kernels),
    float64, packed once per model."""
    K = _kernels()
    C = np.zeros(K.N_CONSTANTS)
    C[K.K_INV_M] = 1.0 / vehicle.mass_kg
    C[K.K_G] = GRAVITY_MPS2
    C[K.K_KF] = vehicle.k_f
    C[K.K_KD] = vehicle.k_d
    C[K.K_KZ] = vehicle.k_z
    C[K.K_ROTOR_DRAG] = float(config.rotor_drag)
    C[K.K_BODY_DRAG] = float(config.body_drag and bool(np.any(vehicle.body_drag_frd > 0)))
    C[K.K_CX:K.K_CX + 3] = vehicle.body_drag_frd
    C[K.K_J:K.K_J + 9] = np.asarray(vehicle.inertia_frd_kg_m2, dtype=float).reshape(9)
    C[K.K_JI:K.K_JI + 9] = np.asarray(vehicle.inertia_inv_frd, dtype=float).reshape(9)
    for i, (r, s) in enumerate(zip(vehicle.rotor_pos_frd_m, vehicle.rotor_spin)):
        j = K.K_ROTORS + 4 * i
        C[j:j + 3] = r
        C[j + 3] = float(s) * vehicle.k_m
    C[K.K_WMIN] = vehicle.rotor_speed_min_radps
    C[K.K_WMAX] = vehicle.rotor_speed_max_radps
    C[K.K_MOTOR_LAG] = float(config.motor_lag)
    C[K.K_TAU_UP], C[K.K_TAU_DOWN] = vehicle.motor_time_constants_s
    C[K.K_GROUND] = float(config.ground)
    C[K.K_CRASH_SPEED] = config.crash_speed_mps
    C[K.K_CRASH_TILT] = config.crash_tilt_rad
    return C


def _container(jit: bool):
    """float vectors as the kernels take them: float64 arrays compiled, lists
    interpreted (CPython floats are faster than numpy scalars)."""
    return (lambda v: np.array(v, dtype=float)) if jit else (lambda v: [float(x) for x in v])


class _Wind:
    """Mean wind + gusts as a function of time, with a one-entry cache (the end of
    one step is the start of the next)."""

    def __init__(self, config: DynamicsConfig, vec):
        self.mean = config.wind_ned_mps
        self.gust = GustField(config.gust) if config.gust is not None else None
        self._t = None
        self._v = self.mean
        # The kernels' 9 wind values (stage times t, t + dt/2, t + dt): constant
        # without gusts, refilled per step with them.
        self._stages = vec(self.mean * 3)

    def __call__(self, t):
        if self.gust is None:
            return self.mean
        if t != self._t:
            gn, ge, gd = self.gust(t)
            m = self.mean
            self._v = (m[0] + gn, m[1] + ge, m[2] + gd)
            self._t = t
        return self._v

    def stages(self, t, dt):
        """Wind at the RK4 stage times of the step [t, t + dt], 9 floats."""
        if self.gust is not None:
            self._stages[:] = self(t) + self(t + 0.5 * dt) + self(t + dt)
        return self._stages


_FLIGHT = (False, False, 0.0, 0.0, False)
_REST = (True, False, 0.0, 0.0, False)


def _model_kernels(model, vehicle: VehicleParams, config: DynamicsConfig):
    """Check and keep a model's vehicle and configuration (QuadDynamics, BatchDynamics);
    returns the step kernels."""
    if not isinstance(vehicle, VehicleParams):
        raise ValueError('vehicle must be a VehicleParams')
    if not isinstance(config, DynamicsConfig):
        raise ValueError('config must be a DynamicsConfig')
    model.vehicle = vehicle
    model.config = config
    return _kernels()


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
        K = self._K = _model_kernels(self, vehicle, config)
        self._jit = K.JIT_ENABLED
        self._vec = _container(self._jit)
        C = _model_constants(vehicle, config)
        self._C = C if self._jit else C.tolist()
        self._wind = _Wind(config, self._vec)
        self._info = self._vec([0.0, 0.0])
        self.reset()

    def reset(self, t_s: float = 0.0):
        """Clear the crash flag and contact info; set the clock to t_s [s]."""
        self.time_s = float(t_s)
        self.crashed = False
        self.crash_time_s = None
        self._contact = _FLIGHT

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
        C, wind, info = self._C, self._wind, self._info
        if self._jit:
            # Kernel to kernel: the tuple a step returns is the next one's input.
            step = self._K.step_tuple
            s, c = tuple(s), tuple(c)
            for _ in range(n):
                t = self.time_s
                code, s = step(C, s, c, h, wind.stages(t, h), info)
                self.time_s = t + h
                self._note(code)
        else:
            step = self._K.step
            out = [0.0] * STATE_SIZE
            for _ in range(n):
                t = self.time_s
                code = step(C, s, c, h, wind.stages(t, h), out, info)
                self.time_s = t + h
                self._note(code)
                s, out = out, s
        return _state_from_flat(s)

    def state_derivative(self, state: VehicleState, cmd: MotorCommand,
                         t_s: float | None = None) -> np.ndarray:
        """(17,) time derivative [p_dot_ned, v_dot_frd, q_dot, omega_dot_frd,
        rotor_accel] of the flight model (ground ignored) at t_s (default: now),
        with the clamped command (rotor_accel from the motor lag; 0 with
        motor_lag=False, when the forces use the command itself)."""
        s = _flat_from_state(state)
        c = _cmd_list(cmd)
        if self._jit:
            s, c = tuple(s), tuple(c)
        out = self._vec([0.0] * STATE_SIZE)
        wn, we, wd = self._wind(self.time_s if t_s is None else float(t_s))
        self._K.derivative(self._C, s, c, wn, we, wd, out)
        return np.array(out, dtype=float)

    def specific_force_frd(self, state: VehicleState, cmd: MotorCommand) -> np.ndarray:
        """Accelerometer reading at the CoM [m/s^2, FRD]: (total force - gravity)/m,
        i.e. a - R^T g = F / m with F the non-gravitational force of the model. In
        contact with the ground (the rest condition of the module docstring) the
        vehicle does not accelerate: -R^T g_ned. Rotor speeds are the state's (the
        command's with motor_lag=False). Validated entry point of
        :meth:`specific_force_flat`."""
        return np.array(self.specific_force_flat(_flat_from_state(state), _cmd_list(cmd)))

    # -- fast path -----------------------------------------------------------
    def specific_force_flat(self, s, c) -> tuple:
        """:meth:`specific_force_frd` on a flat state s (17 floats, layout in the module
        docstring) with commanded rotor speeds c (4 floats) [rad/s], at time_s; returns
        3 floats [m/s^2, FRD]. No validation (the simulator's per-step IMU)."""
        wn, we, wd = self._wind(self.time_s)
        if self._jit:
            s, c = tuple(s), tuple(c)
        return self._K.specific_force(self._C, s, c, wn, we, wd)

    def step_flat(self, s, c, dt: float) -> list:
        """One step on a flat state (17 floats, layout in the module docstring)
        with commanded rotor speeds c (4 floats) [rad/s]; returns a new list. No
        validation: step() is the checked entry point. (Compiled, the kernel is
        specialised on the element types: pass floats, as every caller here does;
        ints work but compile once more.)"""
        t = self.time_s
        wind = self._wind.stages(t, dt)
        if self._jit:
            code, n = self._K.step_tuple(self._C, tuple(s), tuple(c), dt, wind, self._info)
            n = list(n)
        else:
            n = [0.0] * STATE_SIZE
            code = self._K.step(self._C, s, c, dt, wind, n, self._info)
        self.time_s = t + dt
        self._note(code)
        return n

    def _note(self, code):
        """Contact info and crash flag of the step just taken (time_s at its end)."""
        K = self._K
        if code == K.FLIGHT:
            self._contact = _FLIGHT
        elif code == K.REST:
            self._contact = _REST
        else:
            crash = code == K.CRASH
            if crash and not self.crashed:
                self.crashed = True
                self.crash_time_s = self.time_s
            self._contact = (True, True, float(self._info[0]), float(self._info[1]), crash)


# ---------------------------------------------------------------------------
# batched stepper: the same kernel, looped over N vehicles
# ---------------------------------------------------------------------------

class BatchDynamics:
    """N independent copies of one vehicle, stepped together (for parameter sweeps
    and Monte Carlo). Same model, equations, ground handling and configuration as
    QuadDynamics: the same step kernel, called per vehicle inside compiled code,
    so results equal QuadDynamics.step_flat bit for bit.

    States are (N, 17) arrays in the flat layout [p_ned, v_frd, q_ned_frd,
    omega_frd, rotor_speeds]; commands (N, 4) rotor speeds [rad/s].
    Attributes after a step: crashed (N,) bool (sticky until reset()),
    in_contact (N,) bool, touchdown (N,) bool, time_s (shared clock).
    """

    def __init__(self, vehicle: VehicleParams, config: DynamicsConfig = DynamicsConfig()):
        K = self._K = _model_kernels(self, vehicle, config)
        self._jit = K.JIT_ENABLED
        C = _model_constants(vehicle, config)
        self._C = C if self._jit else C.tolist()
        self._wind = _Wind(config, _container(self._jit))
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
        # One compiled specialisation: C-contiguous, writable float64 (a view or a
        # read-only array would compile another).
        return _plain(X), _plain(U)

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
        K = self._K
        N = X.shape[0]
        t = self.time_s
        wind = self._wind.stages(t, dt)
        if self._jit:
            out = np.empty_like(X)
            codes = np.empty(N, dtype=np.int64)
            K.step_batch(self._C, X, U, dt, wind, out, codes, np.empty((N, 2)))
        else:
            rows = [[0.0] * STATE_SIZE for _ in range(N)]
            codes = [0] * N
            K.step_batch(self._C, X.tolist(), U.tolist(), dt, wind, rows, codes,
                         [[0.0, 0.0] for _ in range(N)])
            out = np.array(rows, dtype=float).reshape(N, STATE_SIZE)
            codes = np.array(codes, dtype=np.int64)
        self.time_s = t + dt
        self.in_contact = codes != K.FLIGHT
        self.touchdown = codes >= K.TOUCHDOWN
        self.crashed |= codes == K.CRASH
        return out


def _plain(a: np.ndarray) -> np.ndarray:
    if a.flags.c_contiguous and a.flags.writeable:
        return a
    return np.array(a, dtype=float, order='C')

"""Differential flatness of the quadrotor, NED / FRD (one compiled kernel, quad_planner._kernels).

From the flat outputs (position p and its derivatives v, a, j, s in map_ned,
yaw psi with rate and acceleration) compute everything a controller needs to
fly them exactly: collective thrust, attitude R_ned_frd, body rates, angular
acceleration, torques and rotor speeds (through the shared mixer,
``VehicleParams.rotor_speeds_sq_from_wrench``).

Translational dynamics (NED, thrust along -z_FRD, gravity along +z_NED = e3):
    m a = m g e3 - T z_b (+ rotor drag),  z_b = R e3.
Without drag, T z_b = u := -m (a - g e3), so z_b = u / |u| and T = |u|.

Yaw (ZYX Euler convention, the one of doc 000 "Rotations in 3D" and
quad_core.frames.euler_zyx_to_dcm): the heading direction x_c = (cos psi, sin psi, 0)
is the horizontal projection of the body x axis, i.e. x_b lies in the vertical
plane through x_c, x_b ⟂ y_c = (-sin psi, cos psi, 0). So
    x_b = (y_c × z_b) / |y_c × z_b|,  y_b = z_b × x_b,  R = [x_b y_b z_b].
(Mellinger & Kumar's y_b ⟂ x_c would be ZXY yaw instead.) Singular at 90 deg roll.

Rates from jerk: differentiate T z_b = u with ż_b = R (omega × e3) = w_y x_b - w_x y_b:
    Tdot = z_b·u̇,  w_x = -y_b·u̇ / T,  w_y = x_b·u̇ / T;
w_z from differentiating the yaw constraint y_c·x_b = 0:
    -psi_dot (x_c·x_b) + w_z (y_c·y_b) - w_y (y_c·z_b) = 0.
Angular acceleration from snap: R^T ü = Tddot e3 + 2 Tdot (omega × e3) + T (alpha × e3)
+ T omega × (omega × e3) gives alpha_x, alpha_y; alpha_z from the second derivative
of the yaw constraint. Torque tau = J alpha + omega × J omega (minus any drag torque).

Rotor drag (Faessler, Franchi & Scaramuzza 2018), the model of quad_sim.dynamics
(see the VehicleParams docstring): rotor i, speed w_i, air-relative hub velocity
u_i = v_frd + omega × r_i - wind_frd, feels F_i = -w_i D u_i, D = diag(k_d, k_d, k_z),
at the hub r_i. With S = sum w_i and rho = sum w_i r_i:
    sum F_i = -D (S v_rel_frd + omega × rho),  tau_drag = sum r_i × F_i.
Writing D = k_d I + (k_z - k_d) e3 e3^T, the in-plane part is isotropic, so
    T_eff z_b = u := -m (a - g e3) - k_d (S v_rel + R (omega × rho)),
    T = T_eff - (k_z - k_d) e3·(S v_rel_frd + omega × rho),
i.e. Faessler's result that drag tilts the thrust direction (isotropic case: z_b
stays parallel to u). S depends on the rotor speeds, which depend on T and the
torques, so the map is solved by fixed-point iteration on the rotor speeds (it
converges in a few steps: drag is a few per cent of the weight). Rates and
angular acceleration come from the same projection formulas with
u̇ = -m j - k_d (Ṡ v + S a), ü = -m s - k_d (S̈ v + 2 Ṡ a + S j): analytic, with
two approximations, both second order: Ṡ, S̈ are taken from Tdot, Tddot through the
thrust column of the inverse mixer (the torque-rate part would need the 5th/6th
derivative of p and sums to ~0 over the rotors), and the small omega × rho term is
kept only at the current time, not differentiated. Quadratic body drag
(body_drag_frd) is not modelled here (zero for the Crazyflie).

Motor lag: :func:`motor_command_with_lag` gives w_cmd = w + tau w_dot (w_dot by a
central difference along the trajectory), which makes a first-order lag
tau w_dot = w_cmd - w reproduce w exactly.

Implementation (speed, issue 8): the map is one kernel,
:func:`quad_planner._kernels.flat_map` (numba through :mod:`quad_core.jit`, plain
Python without it); :func:`flat_state_batch` / :func:`flat_to_setpoints` run the same
kernel on each sample of a horizon inside one compiled loop, so a batch row equals
the single-sample result bit for bit. The results come back in one float64 vector
per sample, whose slices are the returned arrays, and the frozen dataclasses are
filled directly (their generated ``__init__`` costs ~1 us). Per sample this is a few
microseconds, mostly the Python call and the objects. Both forms are pure functions
of the sample: the drag iteration starts from hover speeds every time (no warm start
from an earlier call), so a setpoint does not depend on what was computed before it.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from quad_core.constants import GRAVITY_MPS2
from quad_core.frames import check_vector
from quad_core.types import Setpoint, TrajectorySample
from quad_core.vehicle import VehicleParams
from quad_planner import _kernels as _k
from quad_planner.trajectories import _plain_dataclass

__all__ = ['FlatnessSingularityError', 'FlatState', 'FlatStateBatch', 'flat_state',
           'flat_state_batch', 'flat_to_setpoint', 'flat_to_setpoints',
           'thrust_roll_pitch_from_acceleration', 'motor_command_with_lag',
           'open_loop_commands', 'setpoint_at']


class FlatnessSingularityError(ValueError):
    """The flat outputs have no attitude: zero thrust (free fall) or 90 deg roll
    (the yaw construction is singular). ``kind`` is 'thrust' or 'attitude'."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class FlatState:
    """Full result of the flatness map at one sample (FRD body, NED world, SI).

    R_ned_frd: (3, 3) desired attitude; thrust_n, thrust_rate_nps, thrust_acc_nps2:
    collective rotor thrust T [N] and its first two time derivatives;
    omega_frd_radps, alpha_frd_radps2: (3,) body rates and angular acceleration;
    torque_frd_nm: (3,) torque the rotors must produce [N m] (drag torque removed);
    rotor_speeds_sq: (4,) unclipped squared rotor speeds [(rad/s)^2] (may be < 0);
    rotor_speeds_radps: (4,) sqrt of the clipped squares; rotor_speed_sum_radps:
    S = sum w_i (drag map); iterations: fixed-point iterations used (0 without drag).
    """
    R_ned_frd: np.ndarray
    thrust_n: float
    thrust_rate_nps: float
    thrust_acc_nps2: float
    omega_frd_radps: np.ndarray
    alpha_frd_radps2: np.ndarray
    torque_frd_nm: np.ndarray
    rotor_speeds_sq: np.ndarray
    rotor_speeds_radps: np.ndarray
    rotor_speed_sum_radps: float
    iterations: int

    @property
    def tilt_rad(self) -> float:
        """Angle between body z and NED down [rad]."""
        return float(math.acos(min(1.0, max(-1.0, self.R_ned_frd[2, 2]))))


@dataclass(frozen=True)
class FlatStateBatch:
    """:class:`FlatState` of N samples, stacked: R_ned_frd (N, 3, 3); thrust_n,
    thrust_rate_nps, thrust_acc_nps2, rotor_speed_sum_radps (N,); omega_frd_radps,
    alpha_frd_radps2, torque_frd_nm (N, 3); rotor_speeds_sq, rotor_speeds_radps (N, 4);
    iterations (N,) int. Same frames and units as FlatState; row i equals
    ``flat_state(samples[i], ...)``."""
    R_ned_frd: np.ndarray
    thrust_n: np.ndarray
    thrust_rate_nps: np.ndarray
    thrust_acc_nps2: np.ndarray
    omega_frd_radps: np.ndarray
    alpha_frd_radps2: np.ndarray
    torque_frd_nm: np.ndarray
    rotor_speeds_sq: np.ndarray
    rotor_speeds_radps: np.ndarray
    rotor_speed_sum_radps: np.ndarray
    iterations: np.ndarray

    def __len__(self) -> int:
        return len(self.thrust_n)

    @property
    def tilt_rad(self) -> np.ndarray:
        """(N,) angle between body z and NED down [rad]."""
        return np.arccos(np.clip(self.R_ned_frd[:, 2, 2], -1.0, 1.0))


# ---------------------------------------------------------------------------
# The kernel (quad_planner._kernels.flat_map): vehicle constants, inputs, results
# ---------------------------------------------------------------------------
# One implementation for one sample and for many: flat_map runs the map on one
# sample, flat_map_batch runs the same kernel on each row of stacked samples, so a
# batch row equals the single-sample result bit for bit. Results come back in one
# float64 vector per sample (layout _kernels.O_*); the returned objects' arrays are
# views of it.

class _Vehicle:
    """The vehicle quantities the kernel uses: K (layout _kernels.K_*) copied from the
    VehicleParams fields, and the shared inverse mixer (VehicleParams.mixer_inv, copied
    as it is). Private writable arrays: numba types read-only arrays through its slow
    path, ~0.3 us per argument and call."""

    def __init__(self, vehicle: VehicleParams):
        K = np.zeros(_k.N_K)
        K[_k.K_M] = vehicle.mass_kg
        K[_k.K_KD] = vehicle.k_d
        K[_k.K_KZ] = vehicle.k_z
        K[_k.K_HOVER] = vehicle.hover_rotor_speed_radps
        K[_k.K_J:_k.K_J + 9] = vehicle.inertia_frd_kg_m2.ravel()
        K[_k.K_P:_k.K_P + 12] = vehicle.rotor_pos_frd_m.ravel()
        self.has_drag = bool(vehicle.k_d > 0 or vehicle.k_z > 0)
        # compiled: arrays; interpreted: lists (Python floats are the fast scalars there)
        self.K = K if _JIT else K.tolist()
        self.M_inv = np.array(vehicle.mixer_inv) if _JIT else vehicle.mixer_inv.tolist()


# VehicleParams is frozen with read-only arrays, so its derived constants can be
# cached. Keyed by id() with a strong reference kept, so an id is never reused
# while its entry lives; small, cleared when full.
_VEHICLES: dict[int, tuple[VehicleParams, _Vehicle]] = {}


def _vehicle(vehicle: VehicleParams) -> _Vehicle:
    hit = _VEHICLES.get(id(vehicle))
    if hit is not None and hit[0] is vehicle:
        return hit[1]
    c = _Vehicle(vehicle)
    if len(_VEHICLES) >= 16:
        _VEHICLES.clear()
    _VEHICLES[id(vehicle)] = (vehicle, c)
    return c


_JIT = _k.JIT_ENABLED
_F64 = np.dtype(np.float64)
_VEC_FIELDS = ('p_ned_m', 'v_ned_mps', 'a_ned_mps2', 'j_ned_mps3', 's_ned_mps4')
_YAW_FIELDS = ('yaw_rad', 'yaw_rate_radps', 'yaw_acc_radps2')
_NO_WIND_ARG = np.zeros(3) if _JIT else [0.0, 0.0, 0.0]      # private: never written


def _vec3(x, name: str):
    """(x, y, z) floats of a finite 3-vector; ValueError (check_vector) otherwise."""
    if type(x) is np.ndarray and x.shape == (3,) and x.dtype is _F64:
        x0, x1, x2 = x.tolist()
        if math.isfinite(x0) and math.isfinite(x1) and math.isfinite(x2):
            return x0, x1, x2
    return tuple(check_vector(x, 3, name).tolist())


def _yaw_ok(x) -> bool:
    return isinstance(x, (int, float, np.floating)) and math.isfinite(x)


def _check_sample(s: TrajectorySample):
    """((p, v, a, j, s), (yaw, yaw rate, yaw acc)) as floats, or ValueError."""
    if not isinstance(s, TrajectorySample):
        raise ValueError(f'sample must be a TrajectorySample, got {type(s).__name__}')
    vecs = tuple(_vec3(getattr(s, k), f'sample.{k}') for k in _VEC_FIELDS)
    yaw = []
    for k in _YAW_FIELDS:
        x = getattr(s, k)
        if not _yaw_ok(x):
            raise ValueError(f'sample.{k} must be a finite scalar, got {x!r}')
        yaw.append(float(x))
    return vecs, yaw


def _wind(wind_ned_mps):
    """Constant wind [m/s] (NED) as the kernel's argument (zeros: none)."""
    if wind_ned_mps is None:
        return _NO_WIND_ARG
    w = check_vector(wind_ned_mps, 3, 'wind_ned_mps')
    return w if _JIT else w.tolist()


def _check_iteration(max_iter, tol):
    if not (isinstance(max_iter, int) and max_iter >= 1 and math.isfinite(tol) and tol >= 0):
        raise ValueError(f'need an integer max_iter >= 1 and a finite tol >= 0, '
                         f'got {max_iter!r}, {tol!r}')


def _singular(status: int, T: float) -> FlatnessSingularityError:
    if status == _k.THRUST:
        return FlatnessSingularityError(
            'thrust', f'required thrust is ~0 ({T:.3g} N): free fall has no defined attitude')
    return FlatnessSingularityError(
        'attitude', 'body z axis is along the heading\'s y axis (90 deg roll): '
                    'ZYX yaw is undefined there')


def _map(sample, vehicle, drag, gravity_mps2, wind, max_iter, tol) -> np.ndarray:
    """The map on one sample: its results (N_OUT,) (layout _kernels.O_*). Raises
    ValueError for malformed samples, FlatnessSingularityError for singular ones."""
    c = _vehicle(vehicle)
    on = bool(drag) and c.has_drag
    g = float(gravity_mps2)
    out = np.empty(_k.N_OUT)
    st = -1
    s = sample
    # Fast path: the float64 arrays and Python floats the trajectories produce; the
    # kernel checks shapes and finiteness, any other type raises TypeError.
    if (_JIT and type(s) is TrajectorySample and type(s.yaw_rad) is float
            and type(s.yaw_rate_radps) is float and type(s.yaw_acc_radps2) is float):
        try:
            st = _k.flat_map(s.p_ned_m, s.v_ned_mps, s.a_ned_mps2, s.j_ned_mps3, s.s_ned_mps4,
                             s.yaw_rad, s.yaw_rate_radps, s.yaw_acc_radps2, c.K, c.M_inv, g,
                             wind, on, max_iter, tol, out)
        except TypeError:
            st = -1
    if st < 0 or st == _k.BAD_SHAPE or st == _k.NON_FINITE:
        vecs, (yaw, dyaw, ddyaw) = _check_sample(s)            # raises for bad samples
        p, v, a, j, sn = (np.array(x) for x in vecs) if _JIT else vecs
        st = _k.flat_map(p, v, a, j, sn, yaw, dyaw, ddyaw, c.K, c.M_inv, g, wind, on,
                         max_iter, tol, out)
    if st != _k.OK:
        raise _singular(st, float(out[_k.O_T]))
    return out


# Slices of one result vector (layout _kernels.O_*).
_SQ = slice(_k.O_Q, _k.O_Q + 4)
_SW = slice(_k.O_W, _k.O_W + 3)
_SAL = slice(_k.O_AL, _k.O_AL + 3)
_STAU = slice(_k.O_TAU, _k.O_TAU + 3)
_SSP = slice(_k.O_SPEEDS, _k.O_SPEEDS + 4)
_SR = slice(_k.O_R, _k.O_R + 9)
_SWSQ = slice(_k.O_WSQ, _k.O_WSQ + 4)

_new = object.__new__
_set = object.__setattr__
_FAST_SETPOINT = _plain_dataclass(Setpoint, (
    'flat', 'q_ned_frd_des', 'omega_frd_des_radps', 'alpha_frd_des_radps2', 'thrust_n',
    'torque_frd_nm', 'rotor_speeds_radps'))
_FAST_STATE = _plain_dataclass(FlatState, (
    'R_ned_frd', 'thrust_n', 'thrust_rate_nps', 'thrust_acc_nps2', 'omega_frd_radps',
    'alpha_frd_radps2', 'torque_frd_nm', 'rotor_speeds_sq', 'rotor_speeds_radps',
    'rotor_speed_sum_radps', 'iterations'))


def _setpoint(flat, q, w, al, T, tau, speeds) -> Setpoint:
    """Setpoint(flat, q, w, al, T, tau, speeds): the frozen dataclass filled directly
    (its generated __init__ costs one object.__setattr__ per field, ~1 us here)."""
    if not _FAST_SETPOINT:
        return Setpoint(flat, q, w, al, T, tau, speeds)
    sp = _new(Setpoint)
    _set(sp, '__dict__', {'flat': flat, 'q_ned_frd_des': q, 'omega_frd_des_radps': w,
                          'alpha_frd_des_radps2': al, 'thrust_n': T, 'torque_frd_nm': tau,
                          'rotor_speeds_radps': speeds})
    return sp


def _flat_state(o) -> FlatState:
    """FlatState of one result vector (its arrays are views of o)."""
    vals = (o[_SR].reshape(3, 3), o.item(_k.O_T), o.item(_k.O_TD), o.item(_k.O_TDD), o[_SW],
            o[_SAL], o[_STAU], o[_SWSQ], o[_SSP], o.item(_k.O_S), int(o[_k.O_IT]))
    if not _FAST_STATE:
        return FlatState(*vals)
    fs = _new(FlatState)
    _set(fs, '__dict__', dict(zip(_FLAT_STATE_FIELDS, vals)))
    return fs


_FLAT_STATE_FIELDS = tuple(f.name for f in dataclasses.fields(FlatState))


def flat_state(sample: TrajectorySample, vehicle: VehicleParams, drag: bool = False,
               gravity_mps2: float = GRAVITY_MPS2, *, wind_ned_mps=None,
               max_iter: int = 50, tol: float = 1e-12) -> FlatState:
    """Flatness map with all intermediate quantities (see :class:`FlatState`).

    drag: account for Faessler rotor drag (vehicle.k_d, vehicle.k_z) at the sample's
      velocity relative to ``wind_ned_mps`` (constant wind, default none).
    max_iter, tol: the drag fixed-point iteration (from hover speeds) stops when the
      rotor speeds change by less than tol * sum(w) (about 7 iterations for 1e-12).
    Raises ValueError for malformed samples and FlatnessSingularityError where the
    attitude is undefined.
    """
    _check_iteration(max_iter, tol)
    return _flat_state(_map(sample, vehicle, drag, gravity_mps2, _wind(wind_ned_mps),
                            max_iter, float(tol)))


def flat_to_setpoint(sample: TrajectorySample, vehicle: VehicleParams, drag: bool = False,
                     gravity_mps2: float = GRAVITY_MPS2, *, wind_ned_mps=None) -> Setpoint:
    """Differential-flatness map: flat outputs -> Setpoint (attitude q_ned_frd_des
    [w, x, y, z], body rates and angular acceleration in FRD, collective thrust [N]
    along -z_FRD, torque feed-forward [N m], rotor speeds [rad/s]; negative squared
    rotor speeds are clipped to 0). ``drag=True``: rotor-drag-aware map (see module
    docstring). Raises ValueError / FlatnessSingularityError."""
    o = _map(sample, vehicle, drag, gravity_mps2,
             _NO_WIND_ARG if wind_ned_mps is None else _wind(wind_ned_mps), 50, 1e-12)
    return _setpoint(sample, o[_SQ], o[_SW], o[_SAL], o.item(_k.O_T), o[_STAU], o[_SSP])


def setpoint_at(trajectory, t_s: float, vehicle: VehicleParams, drag: bool = False,
                gravity_mps2: float = GRAVITY_MPS2, **kw) -> Setpoint:
    """flat_to_setpoint(trajectory.sample(t_s), ...)."""
    return flat_to_setpoint(trajectory.sample(t_s), vehicle, drag, gravity_mps2, **kw)


# ---------------------------------------------------------------------------
# Many samples at once (the same kernel, looped over the samples in compiled code)
# ---------------------------------------------------------------------------

# Below this many samples stacking them costs more than calling the single-sample
# path on each (measured crossover ~4 samples).
_BATCH_MIN = 8


def _gather(samples):
    """The flat outputs of a sequence of samples stacked: p, v, a, j, s (N, 3) and
    (yaw, rate, acc) (N, 3), or None if any sample is not a well-formed
    TrajectorySample (the caller then takes the single-sample path, which raises the
    precise ValueError; the kernel checks finiteness)."""
    n = len(samples)
    try:
        if not all(type(s) is TrajectorySample or isinstance(s, TrajectorySample)
                   for s in samples):
            return None
        vecs = []
        for k in _VEC_FIELDS:
            A = np.array([getattr(s, k) for s in samples], dtype=float)
            if A.shape != (n, 3):
                return None
            vecs.append(A)
        ys = [(s.yaw_rad, s.yaw_rate_radps, s.yaw_acc_radps2) for s in samples]
    except (TypeError, ValueError):
        return None
    for y in ys:
        for x in y:
            if type(x) is not float and not _yaw_ok(x):
                return None
    vecs.append(np.array(ys, dtype=float).reshape(n, 3))
    return vecs


def _batch(samples, vehicle, drag, gravity_mps2, wind, max_iter, tol):
    """The map on all samples (one kernel call): results (N, N_OUT), row i that of
    samples[i]; None if the single-sample path must decide (malformed or singular
    samples)."""
    got = _gather(samples)
    if got is None:
        return None
    c = _vehicle(vehicle)
    out = np.empty((len(samples), _k.N_OUT))
    if not _JIT:
        got = [x.tolist() for x in got]
    bad = _k.flat_map_batch(*got, c.K, c.M_inv, float(gravity_mps2), wind,
                            bool(drag) and c.has_drag, max_iter, float(tol), out)
    return None if bad >= 0 else out


def _stack_states(states, n: int) -> FlatStateBatch:
    """FlatStateBatch from a list of FlatState (the sample-by-sample fallback)."""
    def st(name, shape):
        return (np.array([getattr(x, name) for x in states], dtype=float) if states
                else np.zeros((0, *shape)))
    return FlatStateBatch(
        st('R_ned_frd', (3, 3)), st('thrust_n', ()), st('thrust_rate_nps', ()),
        st('thrust_acc_nps2', ()), st('omega_frd_radps', (3,)), st('alpha_frd_radps2', (3,)),
        st('torque_frd_nm', (3,)), st('rotor_speeds_sq', (4,)), st('rotor_speeds_radps', (4,)),
        st('rotor_speed_sum_radps', ()),
        np.array([x.iterations for x in states], dtype=int).reshape(n))


def flat_state_batch(samples, vehicle: VehicleParams, drag: bool = False,
                     gravity_mps2: float = GRAVITY_MPS2, *, wind_ned_mps=None,
                     max_iter: int = 50, tol: float = 1e-12) -> FlatStateBatch:
    """:func:`flat_state` of every sample in ``samples`` (a sequence of
    TrajectorySample, e.g. ``trajectory.sample_many(times_s)``): row i equals
    ``flat_state(samples[i], ...)`` bit for bit (the same compiled kernel per row),
    each sample with its own drag iterations. Malformed or singular samples: the
    samples are redone one by one, so the first bad one raises exactly the error of
    :func:`flat_state`."""
    _check_iteration(max_iter, tol)
    samples = list(samples)
    n = len(samples)
    wind = _wind(wind_ned_mps)
    o = None if n < _BATCH_MIN else _batch(samples, vehicle, drag, gravity_mps2, wind,
                                           max_iter, tol)
    if o is None:
        return _stack_states([flat_state(s, vehicle, drag, gravity_mps2,
                                         wind_ned_mps=wind_ned_mps, max_iter=max_iter,
                                         tol=tol) for s in samples], n)

    def col(sl):
        return np.ascontiguousarray(o[:, sl])
    return FlatStateBatch(col(_SR).reshape(n, 3, 3), col(_k.O_T), col(_k.O_TD),
                          col(_k.O_TDD), col(_SW), col(_SAL), col(_STAU), col(_SWSQ),
                          col(_SSP), col(_k.O_S), o[:, _k.O_IT].astype(int))


def flat_to_setpoints(samples, vehicle: VehicleParams, drag: bool = False,
                      gravity_mps2: float = GRAVITY_MPS2, *, wind_ned_mps=None) -> list[Setpoint]:
    """:func:`flat_to_setpoint` of every sample in ``samples`` (e.g. a planner
    horizon), one kernel call for all of them (:func:`flat_state_batch`); element i
    equals ``flat_to_setpoint(samples[i], ...)`` bit for bit. The Setpoints' vectors
    are rows of one (N, k) array per field. Same errors as flat_to_setpoint, for the
    first bad sample."""
    samples = list(samples)
    wind = _wind(wind_ned_mps)
    o = None if len(samples) < _BATCH_MIN else _batch(samples, vehicle, drag, gravity_mps2,
                                                      wind, 50, 1e-12)
    if o is None:
        return [flat_to_setpoint(s, vehicle, drag, gravity_mps2, wind_ned_mps=wind_ned_mps)
                for s in samples]
    return [_setpoint(s, q, w, al, T, tau, ws)
            for s, q, w, al, T, tau, ws in zip(samples, o[:, _SQ], o[:, _SW], o[:, _SAL],
                                               o[:, _k.O_T].tolist(), o[:, _STAU],
                                               o[:, _SSP])]


# ---------------------------------------------------------------------------
# Motor-lag compensation, open-loop commands, doc 000's flat representation
# ---------------------------------------------------------------------------

def _lag_taus(vehicle: VehicleParams):
    taus = getattr(vehicle, 'motor_time_constants_s', None)
    return taus if taus is not None else (vehicle.motor_tau_s, vehicle.motor_tau_s)


def motor_command_with_lag(trajectory, t_s: float, vehicle: VehicleParams, drag: bool = False,
                           gravity_mps2: float = GRAVITY_MPS2, *, dt_s: float = 1e-3,
                           wind_ned_mps=None) -> np.ndarray:
    """Rotor speed commands [rad/s] that make a first-order motor lag
    (tau w_dot = w_cmd - w) produce the flatness rotor speeds: w_cmd = w + tau w_dot,
    tau = vehicle's spin-up or spin-down constant depending on the sign of w_dot.
    w_dot by a central difference of the flatness speeds over +-dt_s (one-sided at
    the trajectory ends). Not clipped to the speed limits."""
    def speeds(t):
        return flat_state(trajectory.sample(t), vehicle, drag, gravity_mps2,
                          wind_ned_mps=wind_ned_mps).rotor_speeds_radps
    T = trajectory.duration_s
    lo, hi = t_s - dt_s, t_s + dt_s
    if lo < 0.0:
        lo = t_s
    if math.isfinite(T) and hi > T:
        hi = t_s
    w = speeds(t_s)
    wdot = (speeds(hi) - speeds(lo)) / (hi - lo) if hi > lo else np.zeros(4)
    tau_up, tau_down = _lag_taus(vehicle)
    tau = np.where(wdot >= 0.0, tau_up, tau_down)
    return w + tau * wdot


def open_loop_commands(trajectory, vehicle: VehicleParams, dt_s: float,
                       duration_s: float | None = None, drag: bool = False,
                       motor_lag: bool = True, gravity_mps2: float = GRAVITY_MPS2, *,
                       wind_ned_mps=None) -> np.ndarray:
    """Rotor speed commands [rad/s], shape (n, 4), to hold over the steps
    [k dt, (k+1) dt) of a zero-order-hold simulation (n = round(duration / dt);
    default duration: the trajectory's).

    Step k gets the flatness speeds at the step midpoint (second-order accurate
    for a held command) and, with ``motor_lag``, + tau (w((k+1) dt) - w(k dt)) / dt,
    the lag compensation of :func:`motor_command_with_lag` with w_dot over the step.
    """
    T = trajectory.duration_s if duration_s is None else float(duration_s)
    if not (math.isfinite(T) and T > 0 and math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f'need finite duration_s > 0 and dt_s > 0, got {T!r}, {dt_s!r}')
    n = max(1, int(round(T / dt_s)))

    def speeds(times):
        return flat_state_batch([trajectory.sample(t) for t in times], vehicle, drag,
                                gravity_mps2, wind_ned_mps=wind_ned_mps).rotor_speeds_radps
    mid = speeds([(k + 0.5) * dt_s for k in range(n)])
    if not motor_lag:
        return mid
    grid = speeds([k * dt_s for k in range(n + 1)])
    wdot = np.diff(grid, axis=0) / dt_s
    tau_up, tau_down = _lag_taus(vehicle)
    return mid + np.where(wdot >= 0.0, tau_up, tau_down) * wdot


def thrust_roll_pitch_from_acceleration(a_ned_mps2, yaw_rad: float, mass_kg: float,
                                        gravity_mps2: float = GRAVITY_MPS2):
    """Doc 000, "Flat representation - II", rewritten for NED: collective thrust [N],
    reference roll and pitch [rad] (ZYX) from the acceleration and yaw.

    The slides state [x'', y'', z'' + g] = T/m R e3 with a z-up world (thrust along
    +z_b up). In NED gravity is +g e3 and thrust acts along -z_FRD, so
    m a = m g e3 - T R e3, i.e. f := g e3 - a = (T/m) R e3 with the same ZYX column
    R e3 = (cphi stheta cpsi + sphi spsi, cphi stheta spsi - sphi cpsi, cphi ctheta).
    Hence the slide formulas hold with (x'', y'', z'' + g) replaced by
    (-a_x, -a_y, g - a_z):
        T = m |f|,  phi = asin((f_x sin psi - f_y cos psi) / |f|),
        theta = atan2(f_x cos psi + f_y sin psi, f_z)
    (accelerating North pitches the nose down: theta < 0). atan2 instead of the
    slides' arctan keeps the quadrant when f_z <= 0.
    """
    a = check_vector(a_ned_mps2, 3, 'a_ned_mps2')
    f = np.array([0.0, 0.0, gravity_mps2]) - a
    n = float(np.linalg.norm(f))
    if n < 1e-12:
        raise FlatnessSingularityError('thrust', 'zero thrust: roll/pitch undefined')
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    roll = math.asin(max(-1.0, min(1.0, (f[0] * s - f[1] * c) / n)))
    pitch = math.atan2(f[0] * c + f[1] * s, f[2])
    return mass_kg * n, roll, pitch

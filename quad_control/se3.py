"""Geometric tracking controller on SE(3) (pure core, no ROS).

Lee, Leok & McClamroch, "Geometric tracking control of a quadrotor UAV on SE(3)",
CDC 2010 (below "Lee"), in this project's frames: world map_ned (z down), body
base_link_frd, R = R_ned_frd. Lee's inertial e3 also points down and the thrust
force is -f R e3, so his equations hold as written.

Position loop (Lee eq. (11)-(12), gains normalised by the nominal mass m; integral
action and limits added, see below)::

    e_p = p - p_d,  e_v = v - v_d                              (NED)
    a_fb = sat(-kp sat(e_p) - kv e_v) - z,   z_dot = ki clip(e_p)
              (z: integral term [m/s^2]; sat: norm clamps, clip: per-axis clamp)
    f    = m (a_d + a_fb - g e3) - R F_aero(state)              (drag_aware=True)
    f    = -T_ff R_ff e3 + m a_fb                               (drag_aware=False)
    b3_d = -f / |f|  (tilt-limited),   T = min(f . (-R e3), thrust_max_frac T_max)

drag_aware: the aerodynamic wrench the simulator applies (quad_core.vehicle
docstring: Faessler et al. 2018 rotor drag H_i = -w_i diag(k_d, k_d, k_z) u_i at each
hub, u_i = v + omega x r_i, plus quadratic body drag) is predicted at the current
ground velocity, rates and measured rotor speeds, and cancelled in the force and in
the torque. So the controller does not rely on the planner having used the same
drag model. Without it, the force feed-forward is the planner's (T_ff =
Setpoint.thrust_n along the axis of Setpoint.q_ned_frd_des), which already holds
the planner's drag at the reference velocity when its flatness map had drag on.

The heading comes from the planner: b1 of Setpoint.q_ned_frd_des is projected onto
the plane normal to b3_d (Lee's b1d construction). At zero feedback this gives
R_d = R_ff exactly whatever yaw parametrisation the planner uses, so the planner's
body-rate and angular-acceleration feed-forward (omega_frd_des_radps,
alpha_frd_des_radps2, expressed in the desired body frame) belong to R_d.

Attitude loop (Lee eq. (10), (13)-(16), gains normalised by the inertia J)::

    e_R = 1/2 vee(R_d^T R - R^T R_d)
    e_w = w - R^T R_d w_d
    M   = J (-kR e_R - kw e_w) + w x J w - J (w^ R^T R_d w_d - R^T R_d alpha_d) - M_aero

with (kR / kw) e_R, the rate at which the attitude error is being closed, limited
to rate_max_radps (identical for small errors; a 60 deg tilt is then undone at a
rate the lagging motors can still stop).

Then :mod:`quad_control.allocation` maps [T, M] to rotor speeds w_c (thrust and
roll/pitch first, yaw given up first).

Motor lag: the simulated motors follow w_dot = (u - w) / tau (tau_up or tau_down by
the sign). The command is u = w_meas + tau (dw_ff/dt + (1 + k_motor)(w_c - w_meas) /
tau_up): with k_motor = 0 it is u = w_c + tau dw_ff/dt, which makes the rotor speeds
follow the allocation instead of lagging it by tau (72 ms on the Crazyflie, which
would otherwise dominate the tracking error); k_motor > 0 closes a rotor-speed loop
with time constant tau_up / (1 + k_motor) on the measured speeds. dw_ff/dt is the
backward difference of the planner's feed-forward rotor speeds between calls
(smooth, unlike the feedback). A command outside the speed limits is clipped per
rotor (each motor still heads for its allocated speed).

Integral action and anti-windup: z is clamped to +-i_max per axis, fed with the
position error clipped to +-i_err_max per axis, and while the command saturates
(thrust clamped or limited, roll/pitch scaled, tilt, position error, feedback or
attitude-rate limited, lag compensation clipped) z may only shrink. So a constant
disturbance (mass error, steady wind) is rejected with zero steady-state error,
and transients or long saturations do not wind it up.

Everything is deterministic: time comes only from the ``t`` argument. The
arithmetic of one update (all of the above and the allocation) is the kernel
:func:`quad_control._kernels.update`, compiled with numba (plain Python without
it, same results); this class validates, packs the gains and vehicle constants
once, calls it and wraps its results (issue 8: a few microseconds per update).
"""
from __future__ import annotations

from dataclasses import dataclass
from math import isfinite, tan

import numpy as np

from quad_control import _kernels as _k
from quad_core.constants import GRAVITY_MPS2
from quad_core.frames import dcm_to_quat, skew
from quad_core.jit import JIT_ENABLED
from quad_core.types import MotorCommand, Setpoint, VehicleState
from quad_core.vehicle import VehicleParams
from quad_control.allocation import AllocationCounters, Allocator
from quad_control.gains import SE3Gains, default_gains

#: Longest time step the integrator and the lag feed-forward accept [s]; a longer
#: gap between calls (a pause) counts as this long, so it cannot kick the output.
DT_MAX_S = _k.DT_MAX_S


@dataclass(frozen=True)
class ControlOutput:
    """Everything one :meth:`SE3Controller.update` computed (for analysis / logging).

    t_s: time of the update [s].
    R_ned_frd_des: (3, 3) attitude setpoint R_d (property q_ned_frd_des: [w, x, y, z]).
    omega_frd_des_radps: (3,) desired rate R^T R_d w_d, in the current body frame.
    thrust_n: collective thrust asked for [N] (positive up, along -z_FRD).
    torque_frd_nm: (3,) torque asked for [N m].
    wrench_achieved: (4,) [T, tau_frd] the allocated speeds produce.
    force_ned_n: (3,) desired rotor force vector f (NED) [N].
    e_p_ned_m, e_v_ned_mps: (3,) position and velocity errors (state - reference).
    e_R, e_omega_radps: (3,) attitude error (Lee's e_R, dimensionless) and rate error.
    integral_ned_mps2: (3,) integral term z after this update [m/s^2].
    rotor_speeds_alloc_radps: (4,) allocated speeds w_c (before lag compensation).
    rotor_speeds_cmd_radps: (4,) commanded speeds u sent out.
    thrust_clamped, rollpitch_scale, yaw_scale: allocation of this update.
    thrust_limited, tilt_limited, pos_limited, feedback_limited, rate_limited: the
      thrust (thrust_max_frac) / tilt / position error / feedback-acceleration /
      attitude-error-rate limit acted.
    lag_comp_saturated: the lag-compensated command left the speed limits and was
      clipped per rotor (each motor still heads for its allocated speed).
    integrator_frozen: the anti-windup held z back in this update.
    counter_values: running allocation counters (property counters:
      AllocationCounters) of this controller after this update.
    """
    t_s: float
    R_ned_frd_des: np.ndarray
    omega_frd_des_radps: np.ndarray
    thrust_n: float
    torque_frd_nm: np.ndarray
    wrench_achieved: np.ndarray
    force_ned_n: np.ndarray
    e_p_ned_m: np.ndarray
    e_v_ned_mps: np.ndarray
    e_R: np.ndarray
    e_omega_radps: np.ndarray
    integral_ned_mps2: np.ndarray
    rotor_speeds_alloc_radps: np.ndarray
    rotor_speeds_cmd_radps: np.ndarray
    thrust_clamped: bool
    rollpitch_scale: float
    yaw_scale: float
    thrust_limited: bool
    tilt_limited: bool
    pos_limited: bool
    feedback_limited: bool
    rate_limited: bool
    lag_comp_saturated: bool
    integrator_frozen: bool
    counter_values: tuple

    @property
    def q_ned_frd_des(self) -> np.ndarray:
        """Attitude setpoint R_d as a quaternion [w, x, y, z] (computed on demand)."""
        return dcm_to_quat(self.R_ned_frd_des)

    @property
    def counters(self) -> AllocationCounters:
        """Running allocation counters of the controller at this update."""
        return AllocationCounters(*self.counter_values)

    @property
    def saturated(self) -> bool:
        """Anything but yaw had to give in this update."""
        return (self.thrust_clamped or self.thrust_limited or self.rollpitch_scale < 1.0
                or self.tilt_limited or self.pos_limited or self.feedback_limited
                or self.rate_limited or self.lag_comp_saturated)


_NAMES = ('state.p_ned_m', 'state.v_frd_mps', 'state.q_ned_frd', 'state.omega_frd_radps',
          'state.rotor_speeds_radps', 'setpoint.flat.p_ned_m', 'setpoint.flat.v_ned_mps',
          'setpoint.flat.a_ned_mps2', 'setpoint.q_ned_frd_des', 'setpoint.omega_frd_des_radps',
          'setpoint.alpha_frd_des_radps2', 'setpoint.rotor_speeds_radps')
_SHAPES = ((3,), (3,), (4,), (3,), (4,), (3,), (3,), (3,), (4,), (3,), (3,), (4,))


def _raise_shape(arrays):
    for name, a, shape in zip(_NAMES, arrays, _SHAPES):
        if a.shape != shape:
            raise ValueError(f'{name} must have shape {shape}, got shape {a.shape}')


def _raise_nonfinite(arrays, t, thrust):
    if not isfinite(t):
        raise ValueError(f't must be finite, got {t}')
    if not isfinite(thrust):
        raise ValueError(f'setpoint.thrust_n must be finite, got {thrust}')
    for name, a in zip(_NAMES, arrays):
        if not np.isfinite(a).all():
            raise ValueError(f'{name} must be finite, got {a}')
    raise ValueError('inputs too large: their sum overflows (values near 1e308)')


def _motor_taus(vehicle: VehicleParams) -> tuple[float, float]:
    """(spin-up, spin-down) motor time constants [s]."""
    taus = getattr(vehicle, 'motor_time_constants_s', None)
    return tuple(taus) if taus is not None else (vehicle.motor_tau_s, vehicle.motor_tau_s)


def _check_attitude_loop(vehicle: VehicleParams, g: SE3Gains):
    """Raise ValueError if the attitude loop cannot be stable with this vehicle's
    motor lag. Per axis, J theta'' = torque lagging the command with the effective
    time constant tau_e = tau_up / (1 + k_motor) (the rotor-speed feedback):
    tau_e s^3 + s^2 + kw s + kR is stable iff kw > tau_e kR (Routh-Hurwitz). Only
    a necessary condition: sampling and saturation take more margin."""
    tau_e = _motor_taus(vehicle)[0] / (1.0 + g.k_motor)
    for i, (kR, kw) in enumerate(zip(g.kR, g.kw)):
        if not kw > tau_e * kR:
            raise ValueError(
                f'SE3Gains.kw[{i}] = {kw:g} must exceed kR[{i}] * tau = {tau_e * kR:g} for '
                f'{vehicle.name!r} (motor time constant {tau_e * 1e3:.1f} ms with k_motor = '
                f'{g.k_motor:g}); otherwise the attitude loop is unstable (Routh-Hurwitz): '
                'lower kR, raise kw or k_motor')



def _control_output(out: np.ndarray) -> ControlOutput:
    """ControlOutput of one update's kernel buffer (layout quad_control._kernels.O_*).
    The arrays are views of the buffer, which belongs to that update alone."""
    o = out.tolist()
    k = _k
    fields = dict(
        t_s=o[k.O_T], R_ned_frd_des=out[k.O_RD:k.O_RD + 9].reshape(3, 3).T,
        omega_frd_des_radps=out[k.O_WD:k.O_WD + 3], thrust_n=o[k.O_THRUST],
        torque_frd_nm=out[k.O_TORQUE:k.O_TORQUE + 3],
        wrench_achieved=out[k.O_WRENCH:k.O_WRENCH + 4],
        force_ned_n=out[k.O_FORCE:k.O_FORCE + 3], e_p_ned_m=out[k.O_EP:k.O_EP + 3],
        e_v_ned_mps=out[k.O_EV:k.O_EV + 3], e_R=out[k.O_ER:k.O_ER + 3],
        e_omega_radps=out[k.O_EW:k.O_EW + 3], integral_ned_mps2=out[k.O_Z:k.O_Z + 3],
        rotor_speeds_alloc_radps=out[k.O_WC:k.O_WC + 4],
        rotor_speeds_cmd_radps=out[k.O_U:k.O_U + 4],
        thrust_clamped=o[k.O_THRUST_CLAMPED] != 0.0, rollpitch_scale=o[k.O_RP_SCALE],
        yaw_scale=o[k.O_YAW_SCALE], thrust_limited=o[k.O_THRUST_LIMITED] != 0.0,
        tilt_limited=o[k.O_TILT_LIMITED] != 0.0, pos_limited=o[k.O_POS_LIMITED] != 0.0,
        feedback_limited=o[k.O_FB_LIMITED] != 0.0, rate_limited=o[k.O_RATE_LIMITED] != 0.0,
        lag_comp_saturated=o[k.O_LAG_SAT] != 0.0, integrator_frozen=o[k.O_FROZEN] != 0.0,
        counter_values=tuple(map(int, o[k.O_COUNTERS:k.O_COUNTERS + k.N_COUNTERS])))
    # The frozen dataclass __init__ (one object.__setattr__ per field) costs ~20x
    # this; ControlOutput has no __post_init__, so filling __dict__ gives the same
    # object. The field set is checked by test_se3.
    c = object.__new__(ControlOutput)
    c.__dict__.update(fields)
    return c


def _pack(vehicle: VehicleParams, g: SE3Gains, drag_aware: bool) -> np.ndarray:
    """The kernel's constants vector P (layout quad_control._kernels.P_*)."""
    k = _k
    P = np.zeros(k.N_P)
    m = float(vehicle.mass_kg)
    P[k.P_M] = m
    P[k.P_MG] = m * GRAVITY_MPS2
    P[k.P_J:k.P_J + 9] = np.asarray(vehicle.inertia_frd_kg_m2, dtype=float).ravel()
    P[k.P_KP:k.P_KP + 3] = g.kp_pos
    P[k.P_KV:k.P_KV + 3] = g.kv_pos
    P[k.P_KI:k.P_KI + 3] = g.ki_pos
    P[k.P_IMAX:k.P_IMAX + 3] = g.i_max_mps2
    P[k.P_IERR] = g.i_err_max_m
    P[k.P_KW:k.P_KW + 3] = g.kw
    P[k.P_KRKW:k.P_KRKW + 3] = [-a / b for a, b in zip(g.kR, g.kw)]
    P[k.P_TAN_TILT] = tan(g.tilt_max_rad)
    P[k.P_TMAX] = g.thrust_max_frac * vehicle.max_thrust_n
    D = np.array([vehicle.k_d, vehicle.k_d, vehicle.k_z], dtype=float)
    P[k.P_DRAG:k.P_DRAG + 3] = D
    P[k.P_HAS_ROTOR_DRAG] = float(vehicle.k_d > 0.0 or vehicle.k_z > 0.0)
    body = np.asarray(vehicle.body_drag_frd, dtype=float)
    P[k.P_BODY_DRAG:k.P_BODY_DRAG + 3] = body
    P[k.P_HAS_BODY_DRAG] = float(np.any(body > 0.0))
    rotor_pos = np.array(vehicle.rotor_pos_frd_m, dtype=float)
    P[k.P_ROTOR_POS:k.P_ROTOR_POS + 12] = rotor_pos.ravel()
    # Per rotor [r_i]x D [r_i]x (row-major, 9 values): the omega part of the hub
    # drag moment, sum_i w_i [r_i]x D [r_i]x omega.
    P[k.P_ROTOR_K:k.P_ROTOR_K + 36] = np.array(
        [(skew(r) @ np.diag(D) @ skew(r)).ravel() for r in rotor_pos]).ravel()
    P[k.P_TAU_UP], P[k.P_TAU_DOWN] = _motor_taus(vehicle)
    P[k.P_WMIN] = vehicle.rotor_speed_min_radps
    P[k.P_WMAX] = vehicle.rotor_speed_max_radps
    P[k.P_W2MIN] = vehicle.rotor_speed_min_radps ** 2
    P[k.P_W2MAX] = vehicle.rotor_speed_max_radps ** 2
    P[k.P_POS_ERR_MAX] = g.pos_err_max_m
    P[k.P_A_FB_MAX] = g.a_fb_max_mps2
    P[k.P_RATE_MAX] = g.rate_max_radps
    P[k.P_LAG_FF] = g.motor_lag_ff
    P[k.P_K_MOTOR] = g.k_motor
    P[k.P_DRAG_AWARE] = float(drag_aware)
    P.setflags(write=False)
    return P


class SE3Controller:
    """Geometric SE(3) tracking controller (see module docstring).

    vehicle: nominal vehicle model (mass, inertia, mixer, drag, motor lag).
    gains: SE3Gains; default: :func:`quad_control.gains.default_gains` (vehicle.name).
      Raises ValueError if they cannot give a stable attitude loop with this
      vehicle's motor lag (see _check_attitude_loop).
    drag_aware: cancel the predicted aerodynamic wrench at the current state.

    For a simulator without motor lag set motor_lag_ff = 0 and k_motor = 0.
    """

    def __init__(self, vehicle: VehicleParams, gains: SE3Gains | None = None,
                 drag_aware: bool = True):
        if not isinstance(vehicle, VehicleParams):
            raise ValueError(f'vehicle must be a VehicleParams, got {type(vehicle).__name__}')
        if gains is None:
            gains = default_gains(vehicle.name)
        if not isinstance(gains, SE3Gains):
            raise ValueError(f'gains must be an SE3Gains, got {type(gains).__name__}')
        self.vehicle = vehicle
        self._alloc = Allocator(vehicle)
        # The mixer and its inverse from the vehicle (the one definition), as the
        # kernel takes them.
        self._Minv, self._Mix = self._alloc._matrices
        self._configure(gains, drag_aware)
        self.reset()

    def _configure(self, gains: SE3Gains, drag_aware: bool):
        _check_attitude_loop(self.vehicle, gains)
        P = _pack(self.vehicle, gains, bool(drag_aware))
        self.gains = gains
        self.drag_aware = bool(drag_aware)
        # Compiled kernels take the array; interpreted ones are fastest on a list.
        self._P = P if JIT_ENABLED else P.tolist()
        self._imax = gains.i_max_mps2
        self._bind()

    def _bind(self):
        # The kernel's arguments after the inputs, in one tuple (the hot path pays
        # one attribute lookup); rebuilt whenever one of them is replaced.
        if hasattr(self, '_S'):
            self._kargs = (self._P, self._Minv, self._Mix, self._S, self._alloc._c)

    def set_gains(self, gains: SE3Gains, drag_aware: bool | None = None):
        """Change gains (and drag_aware) in place, bumplessly: the integrator (clamped
        to the new i_max), the previous time and feed-forward and the counters are
        kept. Raises ValueError (controller unchanged) if the gains do not suit the
        vehicle."""
        if not isinstance(gains, SE3Gains):
            raise ValueError(f'gains must be an SE3Gains, got {type(gains).__name__}')
        self._configure(gains, self.drag_aware if drag_aware is None else drag_aware)
        self._zt = tuple(min(max(z, -zm), zm) for z, zm in zip(self._zt, self._imax))

    @property
    def _zt(self) -> tuple:
        # Integrator z as a tuple of floats.
        return tuple(float(x) for x in self._S[_k.S_Z:_k.S_Z + 3])

    @_zt.setter
    def _zt(self, value):
        for i, x in enumerate(value):
            self._S[_k.S_Z + i] = float(x)

    @property
    def _z(self) -> np.ndarray:
        # Integrator as an array, for callers that copied it before set_gains existed.
        return np.array(self._zt)

    @_z.setter
    def _z(self, value):
        self._zt = tuple(float(x) for x in np.asarray(value, dtype=float).reshape(3))

    # ------------------------------------------------------------------
    def reset(self):
        """Clear the integrator and the memory of the previous call (time,
        feed-forward). Allocation counters are kept (see :meth:`reset_counters`)."""
        # Kernel memory (layout quad_control._kernels.S_*): integrator, previous time
        # and feed-forward speeds with their "seen" flags.
        self._S = np.zeros(_k.N_S) if JIT_ENABLED else [0.0] * _k.N_S
        self._out: np.ndarray | None = None      # kernel buffer of the latest update
        self._last: ControlOutput | None = None  # built from it on first access
        self._bind()

    def reset_counters(self):
        self._alloc.reset_counters()

    @property
    def last_output(self) -> ControlOutput | None:
        """Output of the latest update (None before the first one / after reset)."""
        # Built on demand: the frozen dataclass costs more than the update itself.
        if self._last is None and self._out is not None:
            self._last = _control_output(self._out)
        return self._last

    @property
    def counters(self) -> AllocationCounters:
        return self._alloc.counters

    @property
    def integral_ned_mps2(self) -> np.ndarray:
        """Integral term z [m/s^2] (NED)."""
        return np.array(self._zt)

    # ------------------------------------------------------------------
    def aero_wrench_frd(self, v_frd_mps, omega_frd_radps, rotor_speeds_radps):
        """Predicted aerodynamic force [N] and moment [N m] in FRD about the centre of
        mass, the simulator's model (quad_core.vehicle.VehicleParams docstring):

        * rotor drag (Faessler et al. 2018): rotor i at r_i with speed w_i feels
          H_i = -w_i diag(k_d, k_d, k_z) (v + omega x r_i), applied at the hub, so it
          also gives the moment r_i x H_i (not small when the hubs sit above the
          centre of mass, as on the x500);
        * quadratic body drag -|v| (c_x v_x, c_y v_y, c_z v_z) at the centre of mass.

        v is the ground velocity: the controller does not know the wind, the
        integrator takes what is left. Returns (F (3,), M (3,)) numpy arrays.
        """
        args = [np.array(a, dtype=float).reshape(n) for a, n in
                ((v_frd_mps, 3), (omega_frd_radps, 3), (rotor_speeds_radps, 4))]
        if not JIT_ENABLED:
            args = [a.tolist() for a in args]
        out = np.empty(6)
        _k.aero_wrench(self._P, *args, out)
        return out[:3], out[3:]

    # ------------------------------------------------------------------
    def update(self, t: float, state: VehicleState, setpoint: Setpoint) -> MotorCommand:
        """One control step at time t [s]: rotor speed command for ``state`` to track
        ``setpoint``. Raises ValueError on non-finite or mis-shaped inputs."""
        try:
            t = float(t)
            fl = setpoint.flat
            raw = (state.p_ned_m, state.v_frd_mps, state.q_ned_frd, state.omega_frd_radps,
                   state.rotor_speeds_radps, fl.p_ned_m, fl.v_ned_mps, fl.a_ned_mps2,
                   setpoint.q_ned_frd_des, setpoint.omega_frd_des_radps,
                   setpoint.alpha_frd_des_radps2, setpoint.rotor_speeds_radps)
            T_ff = float(setpoint.thrust_n)
        except (TypeError, ValueError, AttributeError) as e:
            raise ValueError(f'update(t, state: VehicleState, setpoint: Setpoint): {e}') from None
        out = np.empty(_k.N_OUT)
        status = -1
        if JIT_ENABLED:
            try:
                # Float64 1-D arrays (what every producer in this project gives) go
                # straight in; anything else is refused by the signature before the
                # kernel runs.
                status = _k.update(t, T_ff, *raw, *self._kargs, out)
            except TypeError:
                pass
        if status < 0:
            arrays = self._converted(raw)
            status = _k.update(t, T_ff, *(arrays if JIT_ENABLED else [a.tolist() for a in arrays]),
                               *self._kargs, out)
        else:
            arrays = raw
        if status != _k.OK:
            self._raise(status, arrays, t, T_ff)
        self._out = out
        self._last = None
        return MotorCommand(rotor_speeds_radps=out[_k.O_U:_k.O_U + 4])

    @staticmethod
    def _converted(raw) -> tuple:
        """The inputs as float arrays of the documented shapes (ValueError if not)."""
        try:
            arrays = tuple(np.asarray(a, dtype=float) for a in raw)
        except (TypeError, ValueError) as e:
            raise ValueError(f'update(t, state: VehicleState, setpoint: Setpoint): {e}') from None
        if tuple(a.shape for a in arrays) != _SHAPES:
            _raise_shape(arrays)
        return arrays

    @staticmethod
    def _raise(status: int, arrays, t: float, T_ff: float):
        if status == _k.BAD_SHAPE:
            _raise_shape(arrays)
        if status == _k.NON_FINITE:
            _raise_nonfinite(arrays, t, T_ff)
        raise ValueError('state.q_ned_frd and setpoint.q_ned_frd_des must be non-zero '
                         'quaternions [w, x, y, z] of shape (4,)')

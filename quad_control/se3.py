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

Everything is deterministic: time comes only from the ``t`` argument. The hot path
works on Python floats (numpy costs ~1 us per operation on 3-vectors).
"""
from __future__ import annotations

from dataclasses import dataclass
from math import isfinite, sqrt, tan

import numpy as np

from quad_core.constants import GRAVITY_MPS2
from quad_core.frames import dcm_to_quat, quat_to_dcm_rows, skew
from quad_core.types import MotorCommand, Setpoint, VehicleState
from quad_core.vehicle import VehicleParams
from quad_control.allocation import AllocationCounters, Allocator
from quad_control.gains import SE3Gains, default_gains

#: Longest time step the integrator and the lag feed-forward accept [s]; a longer
#: gap between calls (a pause) counts as this long, so it cannot kick the output.
DT_MAX_S = 0.05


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


def _mv(A, v):
    """A v for a 3x3 A given by rows (floats)."""
    a, b, c = A
    return (a[0] * v[0] + a[1] * v[1] + a[2] * v[2],
            b[0] * v[0] + b[1] * v[1] + b[2] * v[2],
            c[0] * v[0] + c[1] * v[1] + c[2] * v[2])


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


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
        self._configure(gains, drag_aware)
        self.reset()

    def _configure(self, gains: SE3Gains, drag_aware: bool):
        vehicle = self.vehicle
        _check_attitude_loop(vehicle, gains)
        self.gains = gains
        self.drag_aware = bool(drag_aware)
        g = gains
        # Everything the hot path needs, as floats / tuples of floats.
        self._m = float(vehicle.mass_kg)
        self._mg = self._m * GRAVITY_MPS2
        self._J = tuple(tuple(float(x) for x in row) for row in vehicle.inertia_frd_kg_m2)
        self._kp, self._kv, self._ki = g.kp_pos, g.kv_pos, g.ki_pos
        self._imax, self._ierr = g.i_max_mps2, g.i_err_max_m
        self._kw = g.kw
        self._kR_kw = tuple(-a / b for a, b in zip(g.kR, g.kw))
        self._tan_tilt = tan(g.tilt_max_rad)
        self._T_max = g.thrust_max_frac * vehicle.max_thrust_n
        D = np.array([vehicle.k_d, vehicle.k_d, vehicle.k_z], dtype=float)
        self._drag = tuple(D.tolist())
        self._has_rotor_drag = bool(vehicle.k_d > 0.0 or vehicle.k_z > 0.0)
        self._body_drag = tuple(float(c) for c in vehicle.body_drag_frd)
        self._has_body_drag = any(c > 0.0 for c in self._body_drag)
        self._rotor_pos = np.array(vehicle.rotor_pos_frd_m, dtype=float)
        self._rotor_pos_t = tuple(tuple(r) for r in self._rotor_pos.tolist())
        # Per rotor [r_i]x D [r_i]x (row-major, 9 values): the omega part of the hub
        # drag moment, sum_i w_i [r_i]x D [r_i]x omega.
        self._rotor_drag_K = np.array([(skew(r) @ np.diag(D) @ skew(r)).ravel()
                                       for r in self._rotor_pos])
        self._tau_up, self._tau_down = _motor_taus(vehicle)
        self._w_min = float(vehicle.rotor_speed_min_radps)
        self._w_max = float(vehicle.rotor_speed_max_radps)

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
        self._zt = (0.0, 0.0, 0.0)
        self._t_prev: float | None = None
        self._w_ff_prev: tuple | None = None
        self._last: ControlOutput | None = None

    def reset_counters(self):
        self._alloc.reset_counters()

    @property
    def last_output(self) -> ControlOutput | None:
        """Output of the latest update (None before the first one / after reset)."""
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
        F, M = self._aero(tuple(np.asarray(v_frd_mps, dtype=float).tolist()),
                          tuple(np.asarray(omega_frd_radps, dtype=float).tolist()),
                          np.asarray(rotor_speeds_radps, dtype=float).tolist())
        return np.array(F), np.array(M)

    def _aero(self, v, om, w):
        # Sums over rotors in closed form (equal to summing H_i and r_i x H_i):
        #   F = -D (W v + omega x s),  M = (sum_i w_i [r_i]x D [r_i]x) omega - s x (D v)
        # with W = sum w_i, s = sum w_i r_i, D = diag(k_d, k_d, k_z).
        F = (0.0, 0.0, 0.0)
        M = (0.0, 0.0, 0.0)
        if self._has_rotor_drag:
            Dx, Dy, Dz = self._drag
            W = w[0] + w[1] + w[2] + w[3]
            s = [0.0, 0.0, 0.0]
            for wi, r in zip(w, self._rotor_pos_t):
                s[0] += wi * r[0]
                s[1] += wi * r[1]
                s[2] += wi * r[2]
            K = (np.array(w) @ self._rotor_drag_K).tolist()
            c = _cross(om, s)
            F = (-Dx * (W * v[0] + c[0]), -Dy * (W * v[1] + c[1]), -Dz * (W * v[2] + c[2]))
            Dv = (Dx * v[0], Dy * v[1], Dz * v[2])
            sDv = _cross(s, Dv)
            M = (K[0] * om[0] + K[1] * om[1] + K[2] * om[2] - sDv[0],
                 K[3] * om[0] + K[4] * om[1] + K[5] * om[2] - sDv[1],
                 K[6] * om[0] + K[7] * om[1] + K[8] * om[2] - sDv[2])
        if self._has_body_drag:
            nv = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
            cx, cy, cz = self._body_drag
            F = (F[0] - nv * cx * v[0], F[1] - nv * cy * v[1], F[2] - nv * cz * v[2])
        return F, M

    # ------------------------------------------------------------------
    def update(self, t: float, state: VehicleState, setpoint: Setpoint) -> MotorCommand:
        """One control step at time t [s]: rotor speed command for ``state`` to track
        ``setpoint``. Raises ValueError on non-finite or mis-shaped inputs."""
        # -- inputs ------------------------------------------------------------
        try:
            t = float(t)
            fl = setpoint.flat
            arrays = tuple(np.asarray(a, dtype=float) for a in (
                state.p_ned_m, state.v_frd_mps, state.q_ned_frd, state.omega_frd_radps,
                state.rotor_speeds_radps, fl.p_ned_m, fl.v_ned_mps, fl.a_ned_mps2,
                setpoint.q_ned_frd_des, setpoint.omega_frd_des_radps,
                setpoint.alpha_frd_des_radps2, setpoint.rotor_speeds_radps))
            T_ff = float(setpoint.thrust_n)
        except (TypeError, ValueError, AttributeError) as e:
            raise ValueError(f'update(t, state: VehicleState, setpoint: Setpoint): {e}') from None
        if tuple(a.shape for a in arrays) != _SHAPES:
            _raise_shape(arrays)
        vals = [a.tolist() for a in arrays]
        # One finiteness check for all inputs (a NaN or inf anywhere makes the sum
        # non-finite); the slow path names the culprit.
        if not isfinite(t + T_ff + sum(map(sum, vals))):
            _raise_nonfinite(arrays, t, T_ff)
        p, v_b, q, om, w_meas, p_d, v_d, a_d, q_ff, om_d, al_d, w_ff = vals
        nq = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        nqf = sqrt(q_ff[0] * q_ff[0] + q_ff[1] * q_ff[1] + q_ff[2] * q_ff[2] + q_ff[3] * q_ff[3])
        if nq < 1e-6 or nqf < 1e-6:
            raise ValueError('state.q_ned_frd and setpoint.q_ned_frd_des must be non-zero '
                             'quaternions [w, x, y, z] of shape (4,)')
        R = quat_to_dcm_rows(q[0] / nq, q[1] / nq, q[2] / nq, q[3] / nq)
        Rf = quat_to_dcm_rows(q_ff[0] / nqf, q_ff[1] / nqf, q_ff[2] / nqf, q_ff[3] / nqf)
        m = self._m
        g = self.gains

        # -- time step --------------------------------------------------------
        dt = 0.0
        if self._t_prev is not None:
            dt = min(t - self._t_prev, DT_MAX_S)
            if dt < 0.0:
                dt = 0.0  # time went backwards: no integration, no derivative
        self._t_prev = t

        # -- position loop ----------------------------------------------------
        v_n = _mv(R, v_b)
        e_p = (p[0] - p_d[0], p[1] - p_d[1], p[2] - p_d[2])
        e_v = (v_n[0] - v_d[0], v_n[1] - v_d[1], v_n[2] - v_d[2])
        # Large position errors (a 1 m step) are clamped in norm before the P term:
        # the approach speed stays near kp/kv * pos_err_max and the velocity term
        # keeps its full damping, instead of a saturated PD overshooting.
        n_ep = sqrt(e_p[0] * e_p[0] + e_p[1] * e_p[1] + e_p[2] * e_p[2])
        pos_limited = n_ep > g.pos_err_max_m
        e_ps = e_p
        if pos_limited:
            s = g.pos_err_max_m / n_ep
            e_ps = (e_p[0] * s, e_p[1] * s, e_p[2] * s)
        z_old = self._zt
        z = z_old
        if dt > 0.0:
            # The integrand is clipped per axis to i_err_max: a constant disturbance
            # leaves a small error, a transient (step, tilt recovery) a large one that
            # must not wind the integrator up.
            ie = self._ierr
            z = tuple(min(max(zi + ki * min(max(ei, -ie), ie) * dt, -zm), zm)
                      for zi, ki, ei, zm in zip(z_old, self._ki, e_p, self._imax))
        kp, kv = self._kp, self._kv
        a_pd = (-kp[0] * e_ps[0] - kv[0] * e_v[0], -kp[1] * e_ps[1] - kv[1] * e_v[1],
                -kp[2] * e_ps[2] - kv[2] * e_v[2])
        n_pd = sqrt(a_pd[0] * a_pd[0] + a_pd[1] * a_pd[1] + a_pd[2] * a_pd[2])
        fb_limited = n_pd > g.a_fb_max_mps2
        if fb_limited:
            s = g.a_fb_max_mps2 / n_pd
            a_pd = (a_pd[0] * s, a_pd[1] * s, a_pd[2] * s)
        a_fb = (a_pd[0] - z[0], a_pd[1] - z[1], a_pd[2] - z[2])
        M_aero = None
        if self.drag_aware:
            f = [m * (a_d[0] + a_fb[0]), m * (a_d[1] + a_fb[1]), m * (a_d[2] + a_fb[2]) - self._mg]
            if self._has_rotor_drag or self._has_body_drag:
                F_aero, M_aero = self._aero(v_b, om, w_meas)
                Fn = _mv(R, F_aero)
                f = [f[0] - Fn[0], f[1] - Fn[1], f[2] - Fn[2]]
        else:
            f = [-T_ff * Rf[0][2] + m * a_fb[0], -T_ff * Rf[1][2] + m * a_fb[1],
                 -T_ff * Rf[2][2] + m * a_fb[2]]
        # Tilt limit: keep the vertical component (at least a tenth of the weight
        # upwards: a quadrotor cannot push down), shorten the horizontal one.
        up = -f[2]
        tilt_limited = False
        if up < 0.1 * self._mg:
            up, tilt_limited = 0.1 * self._mg, True
            f[2] = -up
        h_max = up * self._tan_tilt
        h = sqrt(f[0] * f[0] + f[1] * f[1])
        if h > h_max:
            s = h_max / h
            f[0] *= s
            f[1] *= s
            tilt_limited = True
        nf = sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
        b3 = (-f[0] / nf, -f[1] / nf, -f[2] / nf)
        T = -(f[0] * R[0][2] + f[1] * R[1][2] + f[2] * R[2][2])
        # The allocator keeps thrust before roll/pitch; leaving a margin below the
        # maximum keeps some attitude authority when the position loop asks a lot
        # (recovering a 60 deg tilt on a T/W 1.7 airframe otherwise flips it over).
        thrust_limited = T > self._T_max
        if thrust_limited:
            T = self._T_max

        # -- desired attitude (heading from the planner's b1) ------------------
        b2 = _cross(b3, (Rf[0][0], Rf[1][0], Rf[2][0]))
        n2 = sqrt(b2[0] * b2[0] + b2[1] * b2[1] + b2[2] * b2[2])
        if n2 < 1e-6:  # planner's b1 along the thrust axis: keep the current heading
            for col in (0, 1):
                b2 = _cross(b3, (R[0][col], R[1][col], R[2][col]))
                n2 = sqrt(b2[0] * b2[0] + b2[1] * b2[1] + b2[2] * b2[2])
                if n2 >= 1e-6:
                    break
        b2 = (b2[0] / n2, b2[1] / n2, b2[2] / n2)
        b1 = _cross(b2, b3)

        # -- attitude loop ------------------------------------------------------
        # A = R^T R_d: A[i][j] = (column i of R) . (column j of R_d = b1, b2, b3).
        Rc = ((R[0][0], R[1][0], R[2][0]), (R[0][1], R[1][1], R[2][1]),
              (R[0][2], R[1][2], R[2][2]))
        A = tuple((c[0] * b1[0] + c[1] * b1[1] + c[2] * b1[2],
                   c[0] * b2[0] + c[1] * b2[1] + c[2] * b2[2],
                   c[0] * b3[0] + c[1] * b3[1] + c[2] * b3[2]) for c in Rc)
        # e_R = 1/2 vee(A^T - A)
        e_R = (0.5 * (A[1][2] - A[2][1]), 0.5 * (A[2][0] - A[0][2]), 0.5 * (A[0][1] - A[1][0]))
        w_d = _mv(A, om_d)
        al_b = _mv(A, al_d)
        e_w = (om[0] - w_d[0], om[1] - w_d[1], om[2] - w_d[2])
        kRw = self._kR_kw
        w_corr = (kRw[0] * e_R[0], kRw[1] * e_R[1], kRw[2] * e_R[2])
        n_corr = sqrt(w_corr[0] * w_corr[0] + w_corr[1] * w_corr[1] + w_corr[2] * w_corr[2])
        rate_limited = n_corr > g.rate_max_radps
        if rate_limited:
            s = g.rate_max_radps / n_corr
            w_corr = (w_corr[0] * s, w_corr[1] * s, w_corr[2] * s)
        # M = J (kw (w_corr - e_w) - w x w_d + A alpha_d) + w x J w  [- M_aero]
        kw = self._kw
        oxwd = _cross(om, w_d)
        acc = (kw[0] * (w_corr[0] - e_w[0]) - oxwd[0] + al_b[0],
               kw[1] * (w_corr[1] - e_w[1]) - oxwd[1] + al_b[1],
               kw[2] * (w_corr[2] - e_w[2]) - oxwd[2] + al_b[2])
        J = self._J
        Ja = _mv(J, acc)
        gyro = _cross(om, _mv(J, om))
        M = [Ja[0] + gyro[0], Ja[1] + gyro[1], Ja[2] + gyro[2]]
        if M_aero is not None:
            M = [M[0] - M_aero[0], M[1] - M_aero[1], M[2] - M_aero[2]]

        # -- allocation and motor-lag compensation -------------------------------
        res = self._alloc.allocate_unchecked(np.array((T, M[0], M[1], M[2])))
        w_c = res.rotor_speeds_radps
        ff, k = g.motor_lag_ff, g.k_motor
        use_ff = ff > 0.0 and dt > 0.0 and self._w_ff_prev is not None
        lag_sat = False
        if use_ff or k > 0.0:
            # Invert w_dot = (u - w) / tau (tau_up or tau_down by the sign of u - w):
            # desired rate = feed-forward rate + tracking of w_c with time constant
            # tau_up / (1 + k_motor).
            gain = (1.0 + k) / self._tau_up
            wc = w_c.tolist()
            u = []
            for i in range(4):
                rate = gain * (wc[i] - w_meas[i])
                if use_ff:
                    rate += ff * (w_ff[i] - self._w_ff_prev[i]) / dt
                ui = w_meas[i] + (self._tau_up if rate >= 0.0 else self._tau_down) * rate
                if ui < self._w_min or ui > self._w_max:
                    # Clip per rotor: every motor still heads for its allocated speed
                    # w_c (which carries the thrust > roll/pitch > yaw priorities) as
                    # fast as its limits allow. Re-allocating the compensated command
                    # instead would let a collective spin-up take the roll/pitch
                    # authority.
                    ui = min(max(ui, self._w_min), self._w_max)
                    lag_sat = True
                u.append(ui)
            u = np.array(u)
        else:
            u = w_c
        self._w_ff_prev = w_ff

        sat = (res.thrust_clamped or thrust_limited or res.rollpitch_scale < 1.0
               or tilt_limited or pos_limited or fb_limited or rate_limited or lag_sat)
        frozen = False
        if sat and dt > 0.0:
            # Conditional integration: while saturated only moves that shrink |z| are
            # kept (this step's command already used z; from the next one on it holds).
            zk = tuple(zn if abs(zn) <= abs(zo) else zo for zn, zo in zip(z, z_old))
            frozen = zk != z
            z = zk
        self._zt = z
        self._last = ControlOutput(
            t_s=t, R_ned_frd_des=np.array((b1, b2, b3)).T, omega_frd_des_radps=np.array(w_d),
            thrust_n=T, torque_frd_nm=np.array(M), wrench_achieved=res.wrench_achieved,
            force_ned_n=np.array(f), e_p_ned_m=np.array(e_p), e_v_ned_mps=np.array(e_v),
            e_R=np.array(e_R), e_omega_radps=np.array(e_w), integral_ned_mps2=np.array(z),
            rotor_speeds_alloc_radps=w_c, rotor_speeds_cmd_radps=u,
            thrust_clamped=res.thrust_clamped, rollpitch_scale=res.rollpitch_scale,
            yaw_scale=res.yaw_scale, thrust_limited=thrust_limited, tilt_limited=tilt_limited,
            pos_limited=pos_limited, feedback_limited=fb_limited, rate_limited=rate_limited,
            lag_comp_saturated=lag_sat, integrator_frozen=frozen,
            counter_values=tuple(self._alloc._c))
        return MotorCommand(rotor_speeds_radps=u)

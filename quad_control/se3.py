"""Geometric tracking controller on SE(3) (pure core, no ROS).

Lee, Leok & McClamroch, "Geometric tracking control of a quadrotor UAV on SE(3)",
CDC 2010 (below "Lee"), in this project's frames: world map_ned (z down), body
base_link_frd, R = R_ned_frd. Lee's inertial e3 also points down and the thrust
force is -f R e3, so his equations hold as written.

Position loop (Lee eq. (11)-(12), gains normalised by the nominal mass m; integral
action and limits added, see below)::

    e_p = p - p_d,  e_v = v - v_d                         (NED)
    a_fb = sat(-kp sat(e_p) - kv e_v) - z,   z_dot = ki clip(e_p)
              (z: integral term [m/s^2]; sat: norm clamps, clip: per-axis clamp)
    f    = m (a_d + a_fb - g e3) - F_drag(state)           (drag_aware=True)
    f    = -T_ff R_ff e3 + m a_fb                          (drag_aware=False)
    b3_d = -f / |f|,   T = min(f . (-R e3), thrust_max_frac T_max)

With drag_aware the rotor drag the simulator applies (per rotor
-w_i diag(k_d, k_d, k_z) v_frd, Faessler et al. 2018) is predicted at the current
velocity and measured rotor speeds and cancelled, so the controller does not rely on
the planner having used the same drag model. Without it, the force feed-forward is
the planner's (T_ff = Setpoint.thrust_n along the axis of Setpoint.q_ned_frd_des),
which already holds the planner's drag at the reference velocity when its flatness
map had drag on.

The heading comes from the planner: b1 of Setpoint.q_ned_frd_des is projected onto
the plane normal to b3_d (Lee's b1d construction). At zero feedback this gives
R_d = R_ff exactly whatever yaw parametrisation the planner uses, so the planner's
body-rate and angular-acceleration feed-forward (omega_frd_des_radps,
alpha_frd_des_radps2, expressed in the desired body frame) belong to R_d.

Attitude loop (Lee eq. (10), (13)-(16), gains normalised by the inertia J)::

    e_R = 1/2 vee(R_d^T R - R^T R_d)
    e_w = w - R^T R_d w_d
    M   = J (-kR e_R - kw e_w) + w x J w - J (w^ R^T R_d w_d - R^T R_d alpha_d)

with (kR / kw) e_R, the rate at which the attitude error is being closed, limited to
rate_max_radps (see the code: no change for small errors).

Then :mod:`quad_control.allocation` maps [T, M] to rotor speeds (thrust and
roll/pitch first, yaw given up first).

Motor lag: the simulated motors follow w_dot = (u - w) / tau. Commanding
u = w_c + tau dw_ff/dt (+ k_motor (w_c - w_meas)) makes the rotor speeds follow the
allocated w_c instead of lagging it by tau (72 ms on the Crazyflie, which would
otherwise dominate the tracking error); dw_ff/dt is the backward difference of the
planner's feed-forward rotor speeds between calls (smooth, unlike the feedback).

Integral action and anti-windup: z is clamped to +-i_max per axis, and while the
command saturates (thrust clamped or limited, roll/pitch scaled, tilt, position
error, feedback or attitude-rate limited, lag compensation clipped) z may only shrink. So a constant disturbance
(mass error, steady wind) is rejected with zero steady-state error, and a long
saturation does not wind it up.

Everything is deterministic: time comes only from the ``t`` argument.
"""
from __future__ import annotations

from dataclasses import dataclass
from math import sqrt, tan

import numpy as np

from quad_core.constants import GRAVITY_MPS2
from quad_core.frames import dcm_to_quat, quat_to_dcm, skew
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
                or self.tilt_limited
                or self.pos_limited or self.feedback_limited or self.rate_limited
                or self.lag_comp_saturated)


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
    if not np.isfinite(t):
        raise ValueError(f't must be finite, got {t}')
    if not np.isfinite(thrust):
        raise ValueError(f'setpoint.thrust_n must be finite, got {thrust}')
    for name, a in zip(_NAMES, arrays):
        if not np.isfinite(a).all():
            raise ValueError(f'{name} must be finite, got {a}')


def _cross(a, b) -> np.ndarray:
    # np.cross costs ~10 us on 3-vectors; this is ~1 us.
    a0, a1, a2 = a
    b0, b1, b2 = b
    return np.array((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0))


def _motor_taus(vehicle: VehicleParams) -> tuple[float, float]:
    """(spin-up, spin-down) motor time constants [s]."""
    taus = getattr(vehicle, 'motor_time_constants_s', None)
    return tuple(taus) if taus is not None else (vehicle.motor_tau_s, vehicle.motor_tau_s)


class SE3Controller:
    """Geometric SE(3) tracking controller (see module docstring).

    vehicle: nominal vehicle model (mass, inertia, mixer, drag, motor lag).
    gains: SE3Gains; default: :func:`quad_control.gains.default_gains` (vehicle.name).
    drag_aware: cancel the predicted rotor drag at the current state (see module).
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
        self.gains = gains
        self.drag_aware = bool(drag_aware)
        self._alloc = Allocator(vehicle)
        g = gains
        self._kp = np.array(g.kp_pos)
        self._kv = np.array(g.kv_pos)
        self._ki = np.array(g.ki_pos)
        self._imax = np.array(g.i_max_mps2)
        self._ierr = g.i_err_max_m
        self._J = vehicle.inertia_frd_kg_m2
        self._kR = np.array(g.kR)
        self._kw = np.array(g.kw)
        self._kR_kw = -self._kR / self._kw
        self._tan_tilt = tan(g.tilt_max_rad)
        self._drag = np.array([vehicle.k_d, vehicle.k_d, vehicle.k_z])
        self._has_rotor_drag = bool(vehicle.k_d > 0.0 or vehicle.k_z > 0.0)
        self._body_drag = np.array(vehicle.body_drag_frd, dtype=float)
        self._has_body_drag = bool(np.any(self._body_drag > 0.0))
        self._rotor_pos = vehicle.rotor_pos_frd_m
        self._rotor_drag_K = np.array([(skew(r) @ np.diag(self._drag) @ skew(r)).ravel()
                                       for r in self._rotor_pos])        # (4, 9)
        self._tau_up, self._tau_down = _motor_taus(vehicle)
        self._mg_e3 = np.array([0.0, 0.0, vehicle.mass_kg * GRAVITY_MPS2])
        self._w_min = vehicle.rotor_speed_min_radps
        self._T_max = g.thrust_max_frac * vehicle.max_thrust_n
        self._w_max = vehicle.rotor_speed_max_radps
        self.reset()

    # ------------------------------------------------------------------
    def reset(self):
        """Clear the integrator and the memory of the previous call (time, feed-forward). Allocation counters are kept (see :meth:`reset_counters`)."""
        self._z = np.zeros(3)
        self._t_prev: float | None = None
        self._w_ff_prev: np.ndarray | None = None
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
        return self._z.copy()

    # ------------------------------------------------------------------
    def aero_wrench_frd(self, v_frd_mps, omega_frd_radps, rotor_speeds_radps):
        """Predicted aerodynamic force [N] and moment [N m] in FRD about the centre of
        mass, the simulator's model (quad_core.vehicle.VehicleParams docstring):

        * rotor drag (Faessler et al. 2018): rotor i at r_i with speed w_i feels
          H_i = -w_i diag(k_d, k_d, k_z) (v + omega x r_i), applied at the hub, so it
          also gives the moment r_i x H_i (not small when the hubs sit above the
          centre of mass, as on the x500);
        * quadratic body drag -|v| (c_x v_x, c_y v_y, c_z v_z) at the centre of mass.

        The controller knows only the ground velocity, not the wind: the integrator
        takes what is left.
        """
        v = np.asarray(v_frd_mps, dtype=float)
        om = np.asarray(omega_frd_radps, dtype=float)
        w = np.asarray(rotor_speeds_radps, dtype=float)
        F = np.zeros(3)
        Mo = np.zeros(3)
        if self._has_rotor_drag:
            # Sums over rotors in closed form (same as summing H_i and r_i x H_i):
            # F = -D (W v + omega x s),  M = -s x (D v) + (sum_i w_i [r_i]x D [r_i]x) omega
            # with W = sum w_i, s = sum w_i r_i, D = diag(k_d, k_d, k_z).
            D = self._drag
            s_vec = w @ self._rotor_pos
            F = -D * (float(w.sum()) * v + _cross(om, s_vec))
            K = (w @ self._rotor_drag_K).reshape(3, 3)
            Mo = K @ om - _cross(s_vec, D * v)
        if self._has_body_drag:
            F = F - sqrt(float(v @ v)) * self._body_drag * v
        return F, Mo

    def update(self, t: float, state: VehicleState, setpoint: Setpoint) -> MotorCommand:
        """One control step at time t [s]: rotor speed command for ``state`` to track
        ``setpoint``. Raises ValueError on non-finite or mis-shaped inputs."""
        t = float(t)
        try:
            p, v_b, q, om, w_meas = (np.asarray(a, dtype=float) for a in (
                state.p_ned_m, state.v_frd_mps, state.q_ned_frd, state.omega_frd_radps,
                state.rotor_speeds_radps))
            fl = setpoint.flat
            p_d, v_d, a_d, q_ff, om_d, al_d, w_ff = (np.asarray(a, dtype=float) for a in (
                fl.p_ned_m, fl.v_ned_mps, fl.a_ned_mps2, setpoint.q_ned_frd_des,
                setpoint.omega_frd_des_radps, setpoint.alpha_frd_des_radps2,
                setpoint.rotor_speeds_radps))
            T_ff = float(setpoint.thrust_n)
        except (TypeError, ValueError, AttributeError) as e:
            raise ValueError(f'update(t, state: VehicleState, setpoint: Setpoint): {e}') from None
        arrays = (p, v_b, q, om, w_meas, p_d, v_d, a_d, q_ff, om_d, al_d, w_ff)
        if tuple(a.shape for a in arrays) != _SHAPES:
            _raise_shape(arrays)
        # One finiteness check for all inputs (the slow path finds the culprit).
        if not np.isfinite(np.concatenate(arrays + (np.array((t, T_ff)),))).all():
            _raise_nonfinite(arrays, t, T_ff)
        nq, nq_ff = sqrt(float(q @ q)), sqrt(float(q_ff @ q_ff))
        if nq < 1e-6 or nq_ff < 1e-6:
            raise ValueError('state.q_ned_frd and setpoint.q_ned_frd_des must be non-zero '
                             'quaternions [w, x, y, z] of shape (4,)')
        R = quat_to_dcm(q / nq)
        R_ff = quat_to_dcm(q_ff / nq_ff)
        m = self.vehicle.mass_kg

        # -- time step --------------------------------------------------------
        dt = 0.0
        if self._t_prev is not None:
            dt = min(t - self._t_prev, DT_MAX_S)
            if dt < 0.0:
                dt = 0.0  # time went backwards: no integration, no derivative
        self._t_prev = t

        # -- position loop ----------------------------------------------------
        e_p = p - p_d
        e_v = R @ v_b - v_d
        # Large position errors (a 1 m step) are clamped in norm before the P and I
        # terms: the approach speed stays near kp/kv * pos_err_max and the velocity
        # term keeps its full damping, instead of a saturated PD overshooting.
        e_ps = e_p
        n_ep = sqrt(float(e_p @ e_p))
        pos_limited = n_ep > self.gains.pos_err_max_m
        if pos_limited:
            e_ps = e_p * (self.gains.pos_err_max_m / n_ep)
        z_old = self._z
        if dt > 0.0:
            # The integrand is clamped per axis to i_err_max: a constant disturbance
            # leaves a small error, a transient (step, tilt recovery) a large one that
            # should not wind the integrator up.
            e_i = np.clip(e_p, -self._ierr, self._ierr)
            self._z = np.clip(z_old + self._ki * e_i * dt, -self._imax, self._imax)
        a_pd = -self._kp * e_ps - self._kv * e_v
        n_pd = sqrt(float(a_pd @ a_pd))
        fb_limited = n_pd > self.gains.a_fb_max_mps2
        if fb_limited:
            a_pd = a_pd * (self.gains.a_fb_max_mps2 / n_pd)
        a_fb = a_pd - self._z
        M_aero = None
        if self.drag_aware:
            f = m * (a_d + a_fb) - self._mg_e3
            if self._has_rotor_drag or self._has_body_drag:
                F_aero, M_aero = self.aero_wrench_frd(v_b, om, w_meas)
                f = f - R @ F_aero
        else:
            f = -T_ff * R_ff[:, 2] + m * a_fb
        # Tilt limit: keep the vertical component (at least a tenth of the weight
        # upwards: a quadrotor cannot push down), shorten the horizontal one.
        up = -float(f[2])
        up_min = 0.1 * self._mg_e3[2]
        tilt_limited = False
        if up < up_min:
            up, tilt_limited = up_min, True
        h_max = up * self._tan_tilt
        h = sqrt(float(f[0] * f[0] + f[1] * f[1]))
        if h > h_max:
            s = h_max / h
            f = np.array((f[0] * s, f[1] * s, -up))
            tilt_limited = True
        elif tilt_limited:
            f = np.array((f[0], f[1], -up))
        nf = sqrt(float(f @ f))
        b3 = f * (-1.0 / nf)
        T = -float(f @ R[:, 2])
        # The allocator keeps thrust before roll/pitch; leaving a margin below the
        # maximum keeps some attitude authority when the position loop asks a lot
        # (recovering a 60 deg tilt on a T/W 1.7 airframe otherwise flips it over).
        thrust_limited = T > self._T_max
        if thrust_limited:
            T = self._T_max

        # -- desired attitude (heading from the planner's b1) -------------------
        b2 = _cross(b3, R_ff[:, 0])
        n2 = sqrt(float(b2 @ b2))
        if n2 < 1e-6:  # planner's b1 along the thrust axis: keep the current heading
            b2 = _cross(b3, R[:, 0])
            n2 = sqrt(float(b2 @ b2))
            if n2 < 1e-6:
                b2 = _cross(b3, R[:, 1] if abs(float(b3 @ R[:, 1])) < 0.9 else R[:, 2])
                n2 = sqrt(float(b2 @ b2))
        b2 = b2 / n2
        b1 = _cross(b2, b3)
        R_d = np.array((b1, b2, b3)).T

        # -- attitude loop -------------------------------------------------------
        RtRd = R.T @ R_d
        E = RtRd.T - RtRd          # R_d^T R - R^T R_d
        e_R = 0.5 * np.array((E[2, 1], E[0, 2], E[1, 0]))
        w_d = RtRd @ om_d
        e_w = om - w_d
        J = self._J
        # -kR e_R - kw e_w written as kw (w_corr - e_w) with the attitude-error rate
        # w_corr = -(kR / kw) e_R limited in norm to rate_max: identical for small
        # errors; for large ones (a 60 deg tilt) the vehicle turns at a bounded rate
        # that the lagging motors can still stop, instead of overshooting.
        w_corr = self._kR_kw * e_R
        n_corr = sqrt(float(w_corr @ w_corr))
        rate_limited = n_corr > self.gains.rate_max_radps
        if rate_limited:
            w_corr = w_corr * (self.gains.rate_max_radps / n_corr)
        M = (J @ (self._kw * (w_corr - e_w)) + _cross(om, J @ om)
             - J @ (_cross(om, w_d) - RtRd @ al_d))
        if M_aero is not None:
            M = M - M_aero

        # -- allocation and motor-lag compensation -------------------------------
        res = self._alloc.allocate_unchecked(np.array((T, M[0], M[1], M[2])))
        w_c = res.rotor_speeds_radps
        u = w_c
        ff = self.gains.motor_lag_ff
        k = self.gains.k_motor
        if (ff > 0.0 and dt > 0.0 and self._w_ff_prev is not None) or k > 0.0:
            # Invert w_dot = (u - w) / tau (tau_up or tau_down by the sign of u - w):
            # desired rate = feed-forward rate + tracking of w_c with time constant
            # tau_up / (1 + k_motor); k_motor = 0 and ff = 1 give u = w_c + tau dw_ff/dt.
            wdot = (1.0 + k) / self._tau_up * (w_c - w_meas)
            if ff > 0.0 and dt > 0.0 and self._w_ff_prev is not None:
                wdot = wdot + (ff / dt) * (w_ff - self._w_ff_prev)
            u = w_meas + np.where(wdot >= 0.0, self._tau_up, self._tau_down) * wdot
        self._w_ff_prev = w_ff
        lag_sat = False
        if u is not w_c and (u.min() < self._w_min or u.max() > self._w_max):
            # Clip per rotor: every motor still moves towards its allocated speed w_c
            # (which carries the thrust > roll/pitch > yaw priorities), as fast as its
            # limits allow. Re-allocating the compensated command instead would let
            # a transient collective spin-up take the roll/pitch authority.
            u = np.clip(u, self._w_min, self._w_max)
            lag_sat = True

        sat = (res.thrust_clamped or thrust_limited or res.rollpitch_scale < 1.0 or tilt_limited
               or pos_limited or fb_limited or rate_limited or lag_sat)
        frozen = False
        if sat and dt > 0.0:
            # Conditional integration: while saturated only moves that shrink |z| are
            # kept (this step's command already used z; from the next one on it holds).
            grow = np.abs(self._z) > np.abs(z_old)
            if grow.any():
                frozen = True
                self._z = np.where(grow, z_old, self._z)
        self._last = ControlOutput(
            t_s=t, R_ned_frd_des=R_d, omega_frd_des_radps=w_d, thrust_n=T,
            torque_frd_nm=M, wrench_achieved=res.wrench_achieved, force_ned_n=f,
            e_p_ned_m=e_p, e_v_ned_mps=e_v, e_R=e_R, e_omega_radps=e_w,
            integral_ned_mps2=self._z.copy(), rotor_speeds_alloc_radps=w_c,
            rotor_speeds_cmd_radps=u, thrust_clamped=res.thrust_clamped,
            rollpitch_scale=res.rollpitch_scale, yaw_scale=res.yaw_scale,
            thrust_limited=thrust_limited, tilt_limited=tilt_limited, pos_limited=pos_limited,
            feedback_limited=fb_limited,
            rate_limited=rate_limited,
            lag_comp_saturated=lag_sat, integrator_frozen=frozen,
            counter_values=tuple(self._alloc._c))
        return MotorCommand(rotor_speeds_radps=u)

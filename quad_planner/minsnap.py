"""Minimum-snap piecewise polynomials through waypoints (numpy; evaluated by quad_planner._kernels).

Mellinger & Kumar (2011) pose the trajectory as piecewise polynomials that
minimise the integral of the squared snap; Richter, Bry & Roy (2013) solve the
unconstrained version in closed form by optimising over the endpoint
derivatives instead of the coefficients:

* each segment i (duration T_i) is a polynomial of degree 2r - 1 (r = 4: 7th
  order for snap) fixed by its endpoint derivatives 0..r-1 at both ends, so the
  derivatives 0..r-1 shared at a joint are continuous by construction;
* cost J = sum_i int |p^(r)|^2 dt = d^T H d (H assembled from per-segment
  A^-T Q A^-1), with positions and the boundary derivatives fixed (d_F) and the
  interior derivatives 1..r-1 free (d_P): d_P* = -H_PP^-1 H_PF d_F;
* at that optimum derivatives r..2r-2 (snap, crackle, pop for r = 4) are
  continuous at interior waypoints too (optimality conditions), which the tests
  check numerically.

Numerics: every segment is written in normalised time tau = t / T_i in [0, 1]
and the unknowns are scaled by T_ref^k (T_ref = mean segment time), which keeps
H well conditioned for segment times far from 1 s.

Time allocation (:func:`allocate_segment_times`): a trapezoidal velocity profile
per segment from v_max / a_max, then (``refine_times=True``) all times are scaled
uniformly so the polynomial's peak speed and acceleration just meet the limits
(iterated, since with a non-zero start velocity the scaled problem is not an
exact time scaling). Yaw is its own 1-D minimum-jerk (or -snap) polynomial through
unwrapped per-waypoint yaws.
"""
from __future__ import annotations

import math
from math import factorial

import numpy as np

from quad_core.types import TrajectorySample
from quad_planner import _kernels as _k
from quad_planner.trajectories import (_YAW_CODE, Trajectory, YawMode, _buffer, _Packed, _param,
                                       _sample_of, check_time)

__all__ = ['PiecewisePolynomial', 'solve_min_derivative', 'allocate_segment_times',
           'MinSnapTrajectory', 'segment_cost_matrix']


# ---------------------------------------------------------------------------
# per-segment matrices (normalised time)
# ---------------------------------------------------------------------------


def _endpoint_matrix(r: int) -> np.ndarray:
    """A (2r x 2r): coefficients c (q(tau) = sum c_i tau^i) -> [q^(k)(0), q^(k)(1)], k < r."""
    n = 2 * r
    A = np.zeros((n, n))
    for k in range(r):
        A[k, k] = factorial(k)
        for i in range(k, n):
            A[r + k, i] = factorial(i) / factorial(i - k)
    return A


def segment_cost_matrix(r: int, n_coef: int | None = None) -> np.ndarray:
    """Q with c^T Q c = int_0^1 (q^(r)(tau))^2 dtau for q(tau) = sum c_i tau^i."""
    n = 2 * r if n_coef is None else n_coef
    Q = np.zeros((n, n))
    for i in range(r, n):
        for j in range(r, n):
            ci = factorial(i) / factorial(i - r)
            cj = factorial(j) / factorial(j - r)
            Q[i, j] = ci * cj / (i + j - 2 * r + 1)
    return Q


_CACHE: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _mats(r: int):
    if r not in _CACHE:
        A_inv = np.linalg.inv(_endpoint_matrix(r))
        _CACHE[r] = (A_inv, A_inv.T @ segment_cost_matrix(r) @ A_inv)
    return _CACHE[r]


# ---------------------------------------------------------------------------
# piecewise polynomial
# ---------------------------------------------------------------------------


class PiecewisePolynomial:
    """Piecewise polynomial in D dimensions over breakpoints t_0 = 0 < ... < t_N.

    coefs: (N, n, D) coefficients of each segment in normalised time
    tau = (t - t_i) / T_i. ``derivative(t, k)`` is the k-th time derivative; t is
    clamped to [0, t_N]. Evaluated by quad_planner._kernels (pp_eval: Horner per
    segment in normalised time, then / T_i^k).
    """

    def __init__(self, durations_s, coefs):
        self.durations_s = np.asarray(durations_s, dtype=float)
        self.coefs = np.asarray(coefs, dtype=float)
        self.breaks_s = np.concatenate([[0.0], np.cumsum(self.durations_s)])
        N, n, D = self.coefs.shape
        # derivative coefficient tables in tau, highest power first for np.polyval
        self._tables = []
        c = self.coefs
        for k in range(n):
            self._tables.append(c[:, ::-1, :])
            c = c[:, 1:, :] * np.arange(1, c.shape[1])[None, :, None] if c.shape[1] > 1 else c * 0
        # the kernels' form: tab[k, i] = _tables[k][i] zero-padded at the top to n rows
        # (Horner over leading zeros leaves the result unchanged)
        tab = np.zeros((n, N, n, D))
        for k, t in enumerate(self._tables):
            tab[k, :, n - t.shape[1]:, :] = t
        self._kargs = (_param(tab), _param(self.breaks_s), _param(self.durations_s))

    @property
    def duration_s(self) -> float:
        return float(self.breaks_s[-1])

    def segment_index(self, t: float) -> int:
        i = int(np.searchsorted(self.breaks_s, t, side='right')) - 1
        return min(max(i, 0), len(self.durations_s) - 1)

    def derivative(self, t: float, k: int = 0, segment: int | None = None) -> np.ndarray:
        """k-th derivative at time t [s] (D,). ``segment`` forces which polynomial
        is used (to look at one-sided limits at a breakpoint)."""
        seg = -1 if segment is None else range(len(self.durations_s))[segment]
        out = np.empty((1, self.coefs.shape[2]))
        _k.pp_eval(*self._kargs, float(t), int(k), int(k), seg, out)
        return out[0]

    def derivatives(self, t: float, kmax: int = 4) -> np.ndarray:
        """(kmax + 1, D): derivatives 0..kmax at t."""
        out = np.empty((kmax + 1, self.coefs.shape[2]))
        _k.pp_eval(*self._kargs, float(t), 0, int(kmax), -1, out)
        return out

    def derivative_array(self, times_s, k: int = 0) -> np.ndarray:
        """The k-th derivative at many times: (len(times), D); row m equals
        ``derivative(times_s[m], k)``."""
        t = np.asarray(times_s, dtype=float).ravel()
        out = np.empty((len(t), self.coefs.shape[2]))
        _k.pp_eval_times(*self._kargs, t if _k.JIT_ENABLED else t.tolist(), int(k), out)
        return out

    def cost(self, r: int) -> float:
        """sum over segments and dimensions of int (d^r p / dt^r)^2 dt (exact)."""
        N, n, D = self.coefs.shape
        Q = segment_cost_matrix(r, n)
        total = 0.0
        for i in range(N):
            for d in range(D):
                c = self.coefs[i, :, d]
                total += float(c @ Q @ c) / self.durations_s[i] ** (2 * r - 1)
        return total


# ---------------------------------------------------------------------------
# closed-form solver
# ---------------------------------------------------------------------------


def _check_array(x, shape_desc: str, name: str, ndim: int) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != ndim:
        raise ValueError(f'{name} must have shape {shape_desc}, got shape {a.shape}')
    if not np.all(np.isfinite(a)):
        raise ValueError(f'{name} must be finite')
    return a


def solve_min_derivative(points, durations_s, r: int = 4, start_derivs=None,
                         end_derivs=None) -> PiecewisePolynomial:
    """Minimum-derivative piecewise polynomial through ``points`` (Richter et al. 2013).

    points: (N+1, D) values at the breakpoints; durations_s: (N,) segment times > 0;
    r: derivative whose squared integral is minimised (4 snap, 3 jerk); the
    polynomials have degree 2r - 1.
    start_derivs / end_derivs: (r-1, D) derivatives 1..r-1 at the start / end
      (default zeros: at rest); ``end_derivs='free'`` leaves the end free.
    Returns a :class:`PiecewisePolynomial`.
    """
    P = _check_array(points, '(N+1, D)', 'points', 2)
    Ts = _check_array(durations_s, '(N,)', 'durations_s', 1)
    N1, D = P.shape
    N = N1 - 1
    if N < 1 or Ts.shape != (N,):
        raise ValueError(f'need at least 2 points and durations of shape ({N},), '
                         f'got points {P.shape}, durations {Ts.shape}')
    if np.any(Ts <= 0):
        raise ValueError(f'segment durations must be > 0 s, got {Ts}')
    if not (isinstance(r, int) and r >= 1):
        raise ValueError(f'r must be an integer >= 1, got {r!r}')
    zeros = np.zeros((r - 1, D))
    start = zeros if start_derivs is None else np.asarray(start_derivs, dtype=float)
    if start.shape != (r - 1, D) or not np.all(np.isfinite(start)):
        raise ValueError(f'start_derivs must have shape ({r - 1}, {D}) and be finite, '
                         f'got shape {start.shape}')
    end_free = isinstance(end_derivs, str)
    if end_free and end_derivs != 'free':
        raise ValueError("end_derivs must be an array or 'free'")
    end = zeros if (end_derivs is None or end_free) else np.asarray(end_derivs, dtype=float)
    if end.shape != (r - 1, D) or not np.all(np.isfinite(end)):
        raise ValueError(f'end_derivs must have shape ({r - 1}, {D}) and be finite, '
                         f'got shape {end.shape}')

    A_inv, Hn = _mats(r)
    T_ref = float(np.mean(Ts))
    M = (N + 1) * r
    H = np.zeros((M, M))
    scales = []
    for i, T in enumerate(Ts):
        s = np.tile((T / T_ref) ** np.arange(r), 2)         # scaled unknown -> tau derivative
        S = np.diag(s)
        Hs = (T_ref / T) ** (2 * r - 1) * (S @ Hn @ S)
        sl = slice(i * r, i * r + 2 * r)
        H[sl, sl] += Hs
        scales.append(s)

    kscale = T_ref ** np.arange(r)                           # d_hat_k = d_k * T_ref^k
    x = np.zeros((M, D))
    fixed = np.zeros(M, dtype=bool)
    for j in range(N + 1):
        x[j * r] = P[j]
        fixed[j * r] = True
    x[1:r] = start * kscale[1:, None]
    fixed[1:r] = True
    if not end_free:
        x[N * r + 1:N * r + r] = end * kscale[1:, None]
        fixed[N * r + 1:N * r + r] = True
    free = ~fixed
    if np.any(free):
        Hff = H[np.ix_(free, free)]
        rhs = -H[np.ix_(free, fixed)] @ x[fixed]
        try:
            x[free] = np.linalg.solve(Hff, rhs)
        except np.linalg.LinAlgError:
            x[free] = np.linalg.lstsq(Hff, rhs, rcond=None)[0]

    coefs = np.empty((N, 2 * r, D))
    for i in range(N):
        local = x[i * r:i * r + 2 * r] * scales[i][:, None]  # tau-derivatives at both ends
        coefs[i] = A_inv @ local
    return PiecewisePolynomial(Ts, coefs)


# ---------------------------------------------------------------------------
# time allocation
# ---------------------------------------------------------------------------


def _trapezoid_time(dist: float, v_max: float, a_max: float) -> float:
    """Rest-to-rest time over ``dist`` with a trapezoidal speed profile."""
    if dist <= 0:
        return 0.0
    if dist >= v_max ** 2 / a_max:
        return dist / v_max + v_max / a_max
    return 2.0 * math.sqrt(dist / a_max)


def allocate_segment_times(waypoints_ned_m, v_max_mps: float, a_max_mps2: float,
                           min_segment_s: float = 0.1) -> np.ndarray:
    """Per-segment durations [s] from a trapezoidal profile (rest to rest on each
    segment) with speed v_max_mps and acceleration a_max_mps2; at least min_segment_s."""
    W = _check_array(waypoints_ned_m, '(N+1, 3)', 'waypoints_ned_m', 2)
    for name, v in (('v_max_mps', v_max_mps), ('a_max_mps2', a_max_mps2),
                    ('min_segment_s', min_segment_s)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f'{name} must be a finite number > 0, got {v!r}')
    d = np.linalg.norm(np.diff(W, axis=0), axis=1)
    return np.array([max(_trapezoid_time(x, v_max_mps, a_max_mps2), min_segment_s) for x in d])


# ---------------------------------------------------------------------------
# trajectory
# ---------------------------------------------------------------------------


def _opt_vec(v, name):
    if v is None:
        return np.zeros(3)
    a = np.asarray(v, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f'{name} must have shape (3,) and be finite, got shape {a.shape}')
    return a


_NO_POLY = (_param(np.zeros((1, 1, 1, 1))), _param(np.zeros(2)), _param(np.ones(1)))


class MinSnapTrajectory(_Packed, Trajectory):
    """Minimum-snap trajectory through NED waypoints.

    Args:
      waypoints_ned_m: (N+1, 3) waypoints in map_ned [m], N >= 1; the trajectory
        passes through each exactly, at the segment breakpoints.
      segment_times_s: (N,) durations [s]; or omit and give v_max_mps and a_max_mps2
        (trapezoid allocation, then refined so the peaks meet the limits when
        refine_times is True).
      start_vel_ned_mps, start_acc_ned_mps2, start_jerk_ned_mps3: initial
        derivatives (default 0, at rest); use them to replan from a moving state.
      end_vel_ned_mps, end_acc_ned_mps2, end_jerk_ned_mps3: final derivatives
        (default 0, at rest); ``end_free=True`` leaves them to the optimiser.
      yaw: None or an angle (fixed yaw), a sequence of N+1 per-waypoint yaws [rad]
        (unwrapped, then a 1-D minimum-jerk polynomial, or minimum-snap with
        yaw_order=4, at rest at both ends unless start_yaw_rate_radps /
        start_yaw_acc_radps2 are given), or a :class:`YawMode` ('spin' is turned
        into waypoint yaws yaw0 + rate t_i, so it also starts and ends at rest).
    """

    def __init__(self, waypoints_ned_m, segment_times_s=None, *, v_max_mps: float | None = None,
                 a_max_mps2: float | None = None, refine_times: bool = True,
                 start_vel_ned_mps=None, start_acc_ned_mps2=None, start_jerk_ned_mps3=None,
                 end_vel_ned_mps=None, end_acc_ned_mps2=None, end_jerk_ned_mps3=None,
                 end_free: bool = False, yaw=None, yaw_order: int = 3,
                 start_yaw_rate_radps: float = 0.0, start_yaw_acc_radps2: float = 0.0):
        W = _check_array(waypoints_ned_m, '(N+1, 3)', 'waypoints_ned_m', 2)
        if W.shape[1] != 3 or W.shape[0] < 2:
            raise ValueError(f'waypoints_ned_m must have shape (N+1, 3) with N >= 1, got {W.shape}')
        self.waypoints_ned_m = W
        self._start = np.array([_opt_vec(start_vel_ned_mps, 'start_vel_ned_mps'),
                                _opt_vec(start_acc_ned_mps2, 'start_acc_ned_mps2'),
                                _opt_vec(start_jerk_ned_mps3, 'start_jerk_ned_mps3')])
        self._end = 'free' if end_free else np.array(
            [_opt_vec(end_vel_ned_mps, 'end_vel_ned_mps'),
             _opt_vec(end_acc_ned_mps2, 'end_acc_ned_mps2'),
             _opt_vec(end_jerk_ned_mps3, 'end_jerk_ned_mps3')])
        if yaw_order not in (3, 4):
            raise ValueError(f'yaw_order must be 3 (min jerk) or 4 (min snap), got {yaw_order!r}')
        self.yaw_order = yaw_order
        self._yaw_start = (float(start_yaw_rate_radps), float(start_yaw_acc_radps2))
        self.v_max_mps, self.a_max_mps2 = v_max_mps, a_max_mps2

        if segment_times_s is None:
            if v_max_mps is None or a_max_mps2 is None:
                raise ValueError('MinSnapTrajectory needs segment_times_s, or v_max_mps and a_max_mps2')
            Ts = allocate_segment_times(W, v_max_mps, a_max_mps2)
            self._solve(Ts)
            if refine_times:
                for _ in range(8):
                    k = self._limit_ratio(v_max_mps, a_max_mps2)
                    if abs(k - 1.0) < 0.005:
                        break
                    self._solve(self.segment_times_s * k)
        else:
            Ts = _check_array(segment_times_s, f'({len(W) - 1},)', 'segment_times_s', 1)
            if Ts.shape != (len(W) - 1,):
                raise ValueError(f'segment_times_s must have shape ({len(W) - 1},), got {Ts.shape}')
            self._solve(Ts)
        self._yaw_spec = yaw
        self._setup_yaw(yaw)

    # -- construction helpers ---------------------------------------------
    def _solve(self, Ts):
        self.segment_times_s = np.asarray(Ts, dtype=float)
        self.poly = solve_min_derivative(self.waypoints_ned_m, self.segment_times_s, 4,
                                         self._start, self._end)

    def _limit_ratio(self, v_max, a_max) -> float:
        """Uniform time scale that makes max |v| = v_max or max |a| = a_max."""
        t = np.linspace(0.0, self.poly.duration_s, 40 * len(self.segment_times_s) + 1)
        vmax = np.max(np.linalg.norm(self.poly.derivative_array(t, 1), axis=1))
        amax = np.max(np.linalg.norm(self.poly.derivative_array(t, 2), axis=1))
        return max(vmax / v_max, math.sqrt(amax / a_max), 1e-3)

    def _setup_yaw(self, yaw):
        self.yaw_mode = None
        self.yaw_poly = None
        if yaw is None or isinstance(yaw, (int, float)):
            self.yaw_mode = YawMode.fixed(0.0 if yaw is None else float(yaw))
            return
        if isinstance(yaw, str):
            yaw = YawMode(yaw)
        if isinstance(yaw, YawMode):
            if yaw.mode == 'spin':
                wp = yaw.yaw0_rad + yaw.rate_radps * self.poly.breaks_s
                self.yaw_poly = self._yaw_polynomial(wp, unwrap=False)
            else:
                self.yaw_mode = yaw
            return
        wp = _check_array(yaw, f'({len(self.waypoints_ned_m)},)', 'yaw', 1)
        if wp.shape != (len(self.waypoints_ned_m),):
            raise ValueError(f'per-waypoint yaw must have shape ({len(self.waypoints_ned_m)},), '
                             f'got {wp.shape}')
        self.yaw_poly = self._yaw_polynomial(wp, unwrap=True)

    def _yaw_polynomial(self, wp, unwrap: bool) -> PiecewisePolynomial:
        wp = np.unwrap(wp) if unwrap else np.asarray(wp, dtype=float)
        r = self.yaw_order
        start = np.zeros((r - 1, 1))
        start[0, 0] = self._yaw_start[0]
        start[1, 0] = self._yaw_start[1]
        return solve_min_derivative(wp[:, None], self.segment_times_s, r, start, None)

    # -- public -----------------------------------------------------------
    @property
    def duration_s(self) -> float:
        return self.poly.duration_s

    @property
    def breakpoints_s(self) -> np.ndarray:
        """Times [s] at which the waypoints are reached."""
        return self.poly.breaks_s.copy()

    def snap_cost(self) -> float:
        """int_0^T |snap|^2 dt [m^2/s^7] (sum over the three axes)."""
        return self.poly.cost(4)

    def _pack(self):
        """Arguments of _kernels.minsnap_sample after t: the position polynomial, the
        yaw polynomial (or a placeholder), the yaw mode, yaw0, min_speed."""
        if self.yaw_poly is not None:
            return (*self.poly._kargs, *self.yaw_poly._kargs, _k.YAW_POLY, 0.0, 1.0)
        m = self.yaw_mode
        return (*self.poly._kargs, *_NO_POLY, _YAW_CODE[m.mode], float(m.yaw0_rad),
                float(m.min_speed_mps))

    def sample(self, t_s: float) -> TrajectorySample:
        t = check_time(t_s)
        b = _buffer()
        _k.minsnap_sample(*self._params(), t, b)
        return _sample_of(t, b)

    def time_scaled(self, scale: float) -> 'MinSnapTrajectory':
        """The same waypoints and boundary conditions with all segment times multiplied
        by ``scale`` (> 1 slows down), re-solved."""
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f'scale must be a finite number > 0, got {scale!r}')
        end = self._end
        return MinSnapTrajectory(
            self.waypoints_ned_m, self.segment_times_s * scale,
            start_vel_ned_mps=self._start[0], start_acc_ned_mps2=self._start[1],
            start_jerk_ned_mps3=self._start[2], end_free=isinstance(end, str),
            end_vel_ned_mps=None if isinstance(end, str) else end[0],
            end_acc_ned_mps2=None if isinstance(end, str) else end[1],
            end_jerk_ned_mps3=None if isinstance(end, str) else end[2],
            yaw=self._yaw_spec, yaw_order=self.yaw_order,
            start_yaw_rate_radps=self._yaw_start[0], start_yaw_acc_radps2=self._yaw_start[1])

    @classmethod
    def replan_from(cls, current: TrajectorySample, waypoints_ned_m, segment_times_s=None,
                    **kwargs) -> 'MinSnapTrajectory':
        """Plan from the current reference state (position, velocity, acceleration,
        jerk, yaw and its rate/acceleration of ``current``) through waypoints_ned_m
        ((N, 3); the current position is prepended, so segment_times_s is (N,)).

        yaw: None keeps the current yaw (a yaw polynomial from the current yaw rate
        and acceleration to rest at the current angle), a number turns to that yaw
        by the first waypoint, a sequence of N per-waypoint yaws gets the current yaw
        prepended; a YawMode / mode name is used as is (yaw continuity is then up
        to the mode).
        """
        W = _check_array(waypoints_ned_m, '(N, 3)', 'waypoints_ned_m', 2)
        if W.shape[1:] != (3,):
            raise ValueError(f'waypoints_ned_m must have shape (N, 3), got {W.shape}')
        W = np.vstack([current.p_ned_m[None, :], W])
        yaw = kwargs.pop('yaw', None)
        if yaw is None:
            yaw = np.full(len(W), current.yaw_rad)
        elif isinstance(yaw, (int, float)):
            yaw = np.concatenate([[current.yaw_rad], np.full(len(W) - 1, float(yaw))])
        elif not isinstance(yaw, (str, YawMode)):
            yaw = np.concatenate([[current.yaw_rad], np.asarray(yaw, dtype=float)])
        return cls(W, segment_times_s, start_vel_ned_mps=current.v_ned_mps,
                   start_acc_ned_mps2=current.a_ned_mps2, start_jerk_ned_mps3=current.j_ned_mps3,
                   yaw=yaw, start_yaw_rate_radps=current.yaw_rate_radps,
                   start_yaw_acc_radps2=current.yaw_acc_radps2, **kwargs)

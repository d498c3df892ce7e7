"""Feasibility of a trajectory for a vehicle, checked before flying.

Along the trajectory (sampled every ``dt_s`` over its duration, or over
``check_horizon_s`` for endless shapes) the flatness map gives per-rotor speeds,
tilt and body rates; each is compared with its limit:

* ``rotor_speed_max`` / ``rotor_speed_min``: every rotor speed (from the mixer
  inverse; a negative squared speed counts as speed 0, i.e. below any minimum
  and marked "needs reverse thrust") within [min, max] (the vehicle's limits,
  optionally narrowed by ``rotor_speed_headroom`` to keep authority for feedback);
* ``tilt``: angle between body z and NED down;
* ``body_rate``: |omega| (Euclidean norm of the FRD body rates);
* ``thrust`` / ``attitude``: the flat outputs ask for free fall or 90 deg roll;
* optional ``speed`` and ``acceleration`` limits on |v|, |a|.

An infeasible trajectory raises :class:`FeasibilityError` (a ValueError) naming
the limit, the worst value, the bound, the time and the position; or, with
``slow_down=True`` in :func:`ensure_feasible`, it is time-scaled (the slowest
factor found by bisection, to 1 %) until it passes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from quad_core.constants import GRAVITY_MPS2
from quad_core.vehicle import VehicleParams
from quad_planner.flatness import FlatnessSingularityError, flat_state
from quad_planner.trajectories import TimeScaled, Trajectory

__all__ = ['FeasibilityLimits', 'FeasibilityError', 'Violation', 'FeasibilityReport',
           'check_feasibility', 'ensure_feasible']


@dataclass(frozen=True)
class FeasibilityLimits:
    """Limits to check (SI). None for the rotor limits = the vehicle's.

    rotor_speed_headroom: fraction of (max - min) kept free at both ends for
      feedback (0 = the full range).
    tilt_max_rad: maximum tilt of body z from NED down [rad].
    body_rate_max_radps: maximum |omega| [rad/s].
    speed_max_mps, acc_max_mps2: optional limits on |v_ned|, |a_ned|.
    """
    rotor_speed_min_radps: float | None = None
    rotor_speed_max_radps: float | None = None
    rotor_speed_headroom: float = 0.0
    tilt_max_rad: float = math.radians(60.0)
    body_rate_max_radps: float = math.radians(720.0)
    speed_max_mps: float | None = None
    acc_max_mps2: float | None = None

    def __post_init__(self):
        for k in ('rotor_speed_min_radps', 'rotor_speed_max_radps', 'speed_max_mps',
                  'acc_max_mps2'):
            v = getattr(self, k)
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f'FeasibilityLimits.{k} must be None or a finite number >= 0, '
                                 f'got {v!r}')
        for k in ('tilt_max_rad', 'body_rate_max_radps'):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and v > 0 and not math.isnan(v)):
                raise ValueError(f'FeasibilityLimits.{k} must be > 0, got {v!r}')
        if not (0.0 <= self.rotor_speed_headroom < 0.5):
            raise ValueError('FeasibilityLimits.rotor_speed_headroom must be in [0, 0.5)')

    def rotor_range(self, vehicle: VehicleParams) -> tuple[float, float]:
        lo = vehicle.rotor_speed_min_radps if self.rotor_speed_min_radps is None \
            else self.rotor_speed_min_radps
        hi = vehicle.rotor_speed_max_radps if self.rotor_speed_max_radps is None \
            else self.rotor_speed_max_radps
        h = self.rotor_speed_headroom * (hi - lo)
        return lo + h, hi - h


@dataclass(frozen=True)
class Violation:
    """One exceeded limit: ``limit`` name, worst ``value`` and the ``bound`` it
    breaks (same unit), time ``t_s`` and position ``p_ned_m`` of the worst value,
    ``first_t_s`` the first time it was exceeded, ``detail`` (e.g. which rotor),
    ``unit``."""
    limit: str
    value: float
    bound: float
    unit: str
    t_s: float
    p_ned_m: np.ndarray
    first_t_s: float
    detail: str = ''

    @property
    def ratio(self) -> float:
        """How far past the bound (> 1); for lower bounds bound / value."""
        if self.limit == 'rotor_speed_min':
            return math.inf if self.value <= 0 else self.bound / self.value
        return self.value / self.bound if self.bound > 0 else math.inf

    def message(self) -> str:
        p = np.array2string(np.asarray(self.p_ned_m), precision=3, separator=', ')
        where = (f'at t = {self.t_s:.3f} s, p_ned = {p} m '
                 f'(first at t = {self.first_t_s:.3f} s)')
        if self.limit in ('thrust', 'attitude'):     # singular flat outputs: no number
            return f'{self.limit}: {self.detail} {where}'
        kind = 'below' if self.limit == 'rotor_speed_min' else 'above'
        det = f' ({self.detail})' if self.detail else ''
        return (f'{self.limit}: {self.value:.4g} {self.unit} {kind} the limit '
                f'{self.bound:.4g} {self.unit}{det} {where}')


class FeasibilityError(ValueError):
    """The trajectory breaks a limit. ``violations`` lists every exceeded limit
    (worst first); ``limit``, ``value``, ``bound``, ``t_s``, ``p_ned_m`` are those
    of the worst one."""

    def __init__(self, violations, prefix: str = 'infeasible trajectory'):
        self.violations = list(violations)
        v = self.violations[0]
        self.limit, self.value, self.bound = v.limit, v.value, v.bound
        self.t_s, self.p_ned_m = v.t_s, v.p_ned_m
        more = ''
        if len(self.violations) > 1:
            more = '; also ' + ', '.join(x.limit for x in self.violations[1:])
        super().__init__(f'{prefix}: {v.message()}{more}')


@dataclass(frozen=True)
class FeasibilityReport:
    """Peaks over the checked horizon and the violations (empty = feasible)."""
    horizon_s: float
    max_rotor_speed_radps: float
    min_rotor_speed_radps: float
    max_tilt_rad: float
    max_body_rate_radps: float
    max_thrust_n: float
    violations: tuple = field(default_factory=tuple)

    @property
    def feasible(self) -> bool:
        return not self.violations


class _Tracker:
    def __init__(self, limit, bound, unit, lower=False):
        self.limit, self.bound, self.unit, self.lower = limit, bound, unit, lower
        self.worst = None
        self.first = None

    def update(self, value, t, p, detail=''):
        bad = value < self.bound if self.lower else value > self.bound
        if not bad:
            return
        if self.first is None:
            self.first = t
        if self.worst is None or (value < self.worst[0] if self.lower else value > self.worst[0]):
            self.worst = (value, t, p.copy(), detail)

    def violation(self):
        if self.worst is None:
            return None
        value, t, p, detail = self.worst
        return Violation(self.limit, float(value), float(self.bound), self.unit, float(t), p,
                         float(self.first), detail)


def check_feasibility(trajectory: Trajectory, vehicle: VehicleParams,
                      limits: FeasibilityLimits | None = None, *, drag: bool = False,
                      dt_s: float = 0.005, horizon_s: float | None = None,
                      gravity_mps2: float = GRAVITY_MPS2, raise_error: bool = True,
                      wind_ned_mps=None) -> FeasibilityReport:
    """Check ``trajectory`` against ``limits`` for ``vehicle``.

    Samples every dt_s over [0, horizon_s] (default: trajectory.check_horizon_s)
    plus the end point. Returns a FeasibilityReport; raises FeasibilityError on a
    violation unless raise_error=False.
    """
    limits = FeasibilityLimits() if limits is None else limits
    if not (dt_s > 0 and math.isfinite(dt_s)):
        raise ValueError(f'dt_s must be a finite number > 0, got {dt_s!r}')
    H = trajectory.check_horizon_s if horizon_s is None else float(horizon_s)
    if not (math.isfinite(H) and H >= 0):
        raise ValueError(f'horizon must be finite and >= 0 s, got {H!r}')
    lo, hi = limits.rotor_range(vehicle)
    trackers = {
        'rotor_speed_max': _Tracker('rotor_speed_max', hi, 'rad/s'),
        'rotor_speed_min': _Tracker('rotor_speed_min', lo, 'rad/s', lower=True),
        'tilt': _Tracker('tilt', limits.tilt_max_rad, 'rad'),
        'body_rate': _Tracker('body_rate', limits.body_rate_max_radps, 'rad/s'),
        'speed': _Tracker('speed', math.inf if limits.speed_max_mps is None
                          else limits.speed_max_mps, 'm/s'),
        'acceleration': _Tracker('acceleration', math.inf if limits.acc_max_mps2 is None
                                 else limits.acc_max_mps2, 'm/s^2'),
        'thrust': _Tracker('thrust', 0.0, 'N', lower=True),
        'attitude': _Tracker('attitude', 0.0, '', lower=True),
    }
    n = max(1, int(math.ceil(H / dt_s)))
    times = np.linspace(0.0, H, n + 1)
    w_max, w_min, tilt_max, rate_max, thr_max = 0.0, math.inf, 0.0, 0.0, 0.0
    for t in times:
        s = trajectory.sample(t)
        p = s.p_ned_m
        trackers['speed'].update(float(np.linalg.norm(s.v_ned_mps)), t, p)
        trackers['acceleration'].update(float(np.linalg.norm(s.a_ned_mps2)), t, p)
        try:
            fs = flat_state(s, vehicle, drag, gravity_mps2, wind_ned_mps=wind_ned_mps)
        except FlatnessSingularityError as e:
            trackers[e.kind].update(-1.0, t, p, str(e))
            continue
        wsq = fs.rotor_speeds_sq
        w = np.sqrt(np.clip(wsq, 0.0, None))
        i_hi, i_lo = int(np.argmax(w)), int(np.argmin(wsq))
        trackers['rotor_speed_max'].update(float(w[i_hi]), t, p, f'rotor {i_hi}')
        det = f'rotor {i_lo}' + (', needs reverse thrust' if wsq[i_lo] < 0 else '')
        trackers['rotor_speed_min'].update(float(w[i_lo]), t, p, det)
        tilt = fs.tilt_rad
        rate = float(np.linalg.norm(fs.omega_frd_radps))
        trackers['tilt'].update(tilt, t, p)
        trackers['body_rate'].update(rate, t, p)
        w_max, w_min = max(w_max, float(w.max())), min(w_min, float(w.min()))
        tilt_max, rate_max, thr_max = max(tilt_max, tilt), max(rate_max, rate), max(thr_max, fs.thrust_n)
    vs = [tr.violation() for tr in trackers.values()]
    vs = sorted((v for v in vs if v is not None), key=lambda v: -v.ratio)
    report = FeasibilityReport(H, w_max, w_min, tilt_max, rate_max, thr_max, tuple(vs))
    if vs and raise_error:
        raise FeasibilityError(vs)
    return report


def ensure_feasible(trajectory: Trajectory, vehicle: VehicleParams,
                    limits: FeasibilityLimits | None = None, *, slow_down: bool = False,
                    max_scale: float = 10.0, drag: bool = False, dt_s: float = 0.005,
                    gravity_mps2: float = GRAVITY_MPS2, wind_ned_mps=None) -> Trajectory:
    """Return ``trajectory`` if feasible. Otherwise raise FeasibilityError, or with
    ``slow_down=True`` return it time-scaled by the smallest factor in
    (1, max_scale] (to 1 %) that is feasible. Trajectories with a ``time_scaled``
    method (MinSnapTrajectory: re-solved, keeps a non-zero start velocity exact)
    use it; others are wrapped in TimeScaled."""
    kw = dict(drag=drag, dt_s=dt_s, gravity_mps2=gravity_mps2, wind_ned_mps=wind_ned_mps)

    def scaled(k):
        if hasattr(trajectory, 'time_scaled'):
            return trajectory.time_scaled(k)
        return TimeScaled(trajectory, k)

    def ok(tr, k):
        # same number of samples as the unscaled check
        return check_feasibility(tr, vehicle, limits, raise_error=False, drag=drag,
                                 dt_s=dt_s * k, gravity_mps2=gravity_mps2,
                                 wind_ned_mps=wind_ned_mps)

    first = check_feasibility(trajectory, vehicle, limits, raise_error=False, **kw)
    if first.feasible:
        return trajectory
    if not slow_down:
        raise FeasibilityError(first.violations)
    top = scaled(max_scale)
    rep = ok(top, max_scale)
    if not rep.feasible:
        raise FeasibilityError(rep.violations,
                               prefix=f'infeasible even {max_scale:g}x slower')
    lo, hi, best = 1.0, max_scale, top
    while hi / lo > 1.01:
        mid = math.sqrt(lo * hi)
        tr = scaled(mid)
        if ok(tr, mid).feasible:
            hi, best = mid, tr
        else:
            lo = mid
    return best

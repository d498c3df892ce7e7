"""Reference trajectories: flat outputs (position and yaw with their derivatives).

Every trajectory is a :class:`Trajectory`: ``sample(t_s) -> TrajectorySample`` with
position, velocity, acceleration, jerk and snap in map_ned [m, m/s, ... m/s^4]
and yaw about +z_NED [rad] (0 = North, positive towards East) with its rate and
acceleration; ``duration_s`` is ``inf`` for shapes that repeat forever.

Outside ``[0, duration_s]`` a finite trajectory holds its end points (``t < 0``
evaluates at 0, ``t > duration_s`` at ``duration_s``).

Shapes (closed form, analytic derivatives up to snap): :class:`Hover`,
:class:`Line`, :class:`Circle`, :class:`Figure8` (lemniscate of Gerono,
x = A sin(theta), y = B sin(2 theta)), :class:`Helix`, :class:`TakeoffLand`.
Circle / figure-8 / helix start on the reference (theta(0) = phase0); with
``ramp_s > 0`` the phase rate ramps smoothly from 0 (so they start at rest), and
with a finite ``duration_s`` it ramps down to rest again.

Yaw modes (:class:`YawMode`): ``fixed``, ``follow_velocity`` (heading of the
horizontal velocity, i.e. of the path tangent for the closed shapes), ``spin``
(constant rate, ramped with the shape's timing).

Minimum-snap waypoint trajectories are in :mod:`quad_planner.minsnap`.

Sampling (issue 8) runs in :mod:`quad_planner._kernels` (compiled with numba, plain
Python without it): a few microseconds per sample, most of it building the
TrajectorySample, whose vectors are rows of one buffer per sample.
"""
from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from bisect import bisect_right
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import Polynomial

from quad_core.frames import check_vector, wrap_angle
from quad_core.types import TrajectorySample
from quad_planner import _kernels as _k

__all__ = [
    'Trajectory', 'YawMode', 'Hover', 'Line', 'Circle', 'Figure8', 'Helix', 'TakeoffLand',
    'TrajectorySequence', 'TimeScaled', 'smoothstep', 'make_sample',
    'check_time', 'follow_velocity_yaw',
]


def check_time(t_s, name: str = 't_s') -> float:
    """Return ``t_s`` as a float; ValueError if it is not a finite scalar."""
    try:
        t = float(t_s)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a finite scalar time [s], got {t_s!r}') from None
    if not math.isfinite(t):
        raise ValueError(f'{name} must be a finite scalar time [s], got {t}')
    return t


def _plain_dataclass(cls, names) -> bool:
    """True if ``cls`` is a dataclass whose generated ``__init__`` only stores the
    fields ``names`` (in this order) in the instance ``__dict__``: no ``__post_init__``,
    no slots, no ``init=False`` fields. Then an instance can be made by filling its
    ``__dict__`` directly, which is what the frozen ``__init__`` does one
    ``object.__setattr__`` at a time (~0.1 us per field). Checked once at import, so a
    change of quad_core.types falls back to the normal constructor."""
    if not dataclasses.is_dataclass(cls) or hasattr(cls, '__post_init__') \
            or hasattr(cls, '__slots__'):
        return False
    fields = dataclasses.fields(cls)
    return tuple(f.name for f in fields) == tuple(names) and all(f.init for f in fields)


_new = object.__new__
_set = object.__setattr__
_FAST_SAMPLE = _plain_dataclass(TrajectorySample, (
    't_s', 'p_ned_m', 'v_ned_mps', 'a_ned_mps2', 'j_ned_mps3', 's_ned_mps4', 'yaw_rad',
    'yaw_rate_radps', 'yaw_acc_radps2'))


def _new_sample(t, p, v, a, j, s, yaw, rate, acc) -> TrajectorySample:
    """TrajectorySample(t, p, v, a, j, s, yaw, rate, acc), filled directly (see
    :func:`_plain_dataclass`); no checks, no copies."""
    if not _FAST_SAMPLE:
        return TrajectorySample(t, p, v, a, j, s, yaw, rate, acc)
    o = _new(TrajectorySample)
    _set(o, '__dict__', {'t_s': t, 'p_ned_m': p, 'v_ned_mps': v, 'a_ned_mps2': a,
                         'j_ned_mps3': j, 's_ned_mps4': s, 'yaw_rad': yaw,
                         'yaw_rate_radps': rate, 'yaw_acc_radps2': acc})
    return o


def _buffer() -> np.ndarray:
    """A sample buffer for the kernels: rows p, v, a, j, s, (yaw, rate, acc)."""
    return np.empty((6, 3))


def _sample_of(t: float, b: np.ndarray) -> TrajectorySample:
    """The TrajectorySample of a kernel's sample buffer (its vectors are rows of b)."""
    yaw, rate, acc = b[5].tolist()
    return _new_sample(t, b[0], b[1], b[2], b[3], b[4], yaw, rate, acc)


def _param(x):
    """A kernel parameter array: float64 (compiled; private and never written, but not
    flagged read-only: numba types read-only arrays through its slow path, ~0.3 us per
    argument and call) or nested lists (interpreted: Python floats are faster there)."""
    a = np.array(x, dtype=float)
    return a if _k.JIT_ENABLED else a.tolist()


def make_sample(t_s: float, derivs_ned, yaw3) -> TrajectorySample:
    """Build a TrajectorySample from ``derivs_ned`` (5, 3): rows p, v, a, j, s in
    NED [m, m/s, m/s^2, m/s^3, m/s^4], and ``yaw3`` = (yaw [rad], rate [rad/s],
    acceleration [rad/s^2]); the yaw angle is wrapped to [-pi, pi)."""
    d = np.asarray(derivs_ned, dtype=float)
    return TrajectorySample(
        t_s=float(t_s), p_ned_m=d[0].copy(), v_ned_mps=d[1].copy(), a_ned_mps2=d[2].copy(),
        j_ned_mps3=d[3].copy(), s_ned_mps4=d[4].copy(), yaw_rad=wrap_angle(yaw3[0]),
        yaw_rate_radps=float(yaw3[1]), yaw_acc_radps2=float(yaw3[2]))


# ---------------------------------------------------------------------------
# smooth 0 -> 1 profile
# ---------------------------------------------------------------------------

# 9th-order smoothstep: sigma(0) = 0, sigma(1) = 1, derivatives 1..4 zero at both
# ends, so anything built from it is continuous up to snap at its junctions.
_SIGMA = [Polynomial([0, 0, 0, 0, 0, 126, -420, 540, -315, 70])]
for _i in range(6):
    _SIGMA.append(_SIGMA[-1].deriv())
_SIGMA_INT = _SIGMA[0].integ()          # int_0^u sigma; equals 1/2 at u = 1 (symmetry)


def _sigma_table() -> np.ndarray:
    """The kernels' smoothstep table (_kernels.SIG_INT and _kernels._poly): rows
    sigma, its derivatives 1..6, int_0^u sigma; coefficients lowest power first,
    zero-padded."""
    polys = _SIGMA + [_SIGMA_INT]
    T = np.zeros((len(polys), max(len(p.coef) for p in polys)))
    for k, p in enumerate(polys):
        # the kernels evaluate in the default domain, as Polynomial.__call__ does here
        assert np.array_equal(p.domain, [-1, 1]) and np.array_equal(p.window, [-1, 1])
        T[k, :len(p.coef)] = p.coef
    return T


_SIG = _param(_sigma_table())


def _peak(poly: Polynomial) -> float:
    u = np.linspace(0.0, 1.0, 20001)
    return float(np.max(np.abs(poly(u))))


#: max |sigma'| and max |sigma''| on [0, 1] (for time allocation from limits)
SIGMA_PEAK_D1 = _peak(_SIGMA[1])
SIGMA_PEAK_D2 = _peak(_SIGMA[2])


def smoothstep(u: float, k: int = 0) -> float:
    """k-th derivative (k = 0..6) of the 9th-order smoothstep at u, clamped to [0, 1]."""
    u = min(max(u, 0.0), 1.0)
    return float(_SIGMA[k](u))


# ---------------------------------------------------------------------------
# yaw modes
# ---------------------------------------------------------------------------

_YAW_MODES = ('fixed', 'follow_velocity', 'spin')


@dataclass(frozen=True)
class YawMode:
    """How the yaw reference is generated.

    mode: 'fixed' (yaw = yaw0_rad), 'follow_velocity' (yaw = heading of the
      horizontal velocity + yaw0_rad, so yaw0_rad = 0 points the nose along the
      path), 'spin' (yaw = yaw0_rad + rate_radps * g(t), g the trajectory's timing,
      = t once any ramp is over).
    yaw0_rad: fixed yaw, offset, or initial yaw [rad].
    rate_radps: spin rate [rad/s] (positive: towards East, i.e. clockwise seen from above).
    min_speed_mps: follow_velocity on waypoint trajectories: below this horizontal
      speed the heading is taken from the lowest derivative that is not ~0, rates 0.
    """
    mode: str = 'fixed'
    yaw0_rad: float = 0.0
    rate_radps: float = 0.0
    min_speed_mps: float = 0.05

    def __post_init__(self):
        if self.mode not in _YAW_MODES:
            raise ValueError(f"yaw mode must be one of {_YAW_MODES}, got {self.mode!r}")
        for k in ('yaw0_rad', 'rate_radps', 'min_speed_mps'):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f'YawMode.{k} must be a finite number, got {v!r}')
        if self.min_speed_mps <= 0:
            raise ValueError('YawMode.min_speed_mps must be > 0')

    @staticmethod
    def fixed(yaw_rad: float = 0.0) -> 'YawMode':
        return YawMode('fixed', yaw0_rad=yaw_rad)

    @staticmethod
    def follow_velocity(offset_rad: float = 0.0) -> 'YawMode':
        return YawMode('follow_velocity', yaw0_rad=offset_rad)

    @staticmethod
    def spin(rate_radps: float, yaw0_rad: float = 0.0) -> 'YawMode':
        return YawMode('spin', yaw0_rad=yaw0_rad, rate_radps=rate_radps)


_YAW_CODE = {'fixed': _k.YAW_FIXED, 'follow_velocity': _k.YAW_FOLLOW, 'spin': _k.YAW_SPIN}


def _as_yaw_mode(yaw) -> YawMode:
    if yaw is None:
        return YawMode()
    if isinstance(yaw, YawMode):
        return yaw
    if isinstance(yaw, str):
        return YawMode(yaw)
    if isinstance(yaw, (int, float)) and math.isfinite(yaw):
        return YawMode.fixed(float(yaw))
    raise ValueError(f'yaw must be a YawMode, a mode name or a finite angle [rad], got {yaw!r}')


def follow_velocity_yaw(derivs_ned, offset_rad: float = 0.0, min_speed_mps: float = 0.05):
    """(yaw, yaw rate, yaw acc) pointing along the horizontal velocity.

    derivs_ned: (5, 3) p, v, a, j, s in NED. Below ``min_speed_mps`` the heading is
    that of the first of v, a, j, s whose horizontal part is not ~0 (the limit of
    the velocity heading when starting from rest), with zero rates; if all vanish,
    yaw = offset. psi_dot = (v_x a_y - v_y a_x) / (v_x^2 + v_y^2) and its derivative.
    """
    d = np.asarray(derivs_ned, dtype=float)
    if d.ndim != 2 or d.shape[0] < 5 or d.shape[1] < 2:
        raise ValueError(f'derivs_ned must have shape (5, 3), got shape {d.shape}')
    return _k.follow_velocity_yaw(d if _k.JIT_ENABLED else d.tolist(), float(offset_rad),
                                  float(min_speed_mps))


# ---------------------------------------------------------------------------
# base classes
# ---------------------------------------------------------------------------


class Trajectory(ABC):
    """A reference trajectory of flat outputs (NED position, yaw)."""

    @property
    @abstractmethod
    def duration_s(self) -> float:
        """Duration [s]; ``inf`` for a shape that repeats forever."""

    @abstractmethod
    def sample(self, t_s: float) -> TrajectorySample:
        """Flat outputs at time t_s [s] from the trajectory start."""

    @property
    def check_horizon_s(self) -> float:
        """Time span [s] over which checking feasibility covers every distinct
        state: the duration, or for endless shapes the ramp plus one period."""
        return self.duration_s

    def sample_many(self, times_s) -> list[TrajectorySample]:
        return [self.sample(t) for t in np.asarray(times_s, dtype=float).ravel()]


class _Packed:
    """A shape sampled by a kernel from a parameter vector, packed from its public
    attributes on first use (``_pack``) and packed again after any attribute is
    reassigned (in-place changes of attribute arrays are not seen)."""
    _kp = None

    def __setattr__(self, name, value):
        object.__setattr__(self, name, value)
        if name != '_kp':
            object.__setattr__(self, '_kp', None)

    def _params(self):
        kp = self._kp
        if kp is None:
            kp = self._pack()
            object.__setattr__(self, '_kp', kp)
        return kp


class _Timing:
    """Unit-rate timing g(t) with smooth ramps (see module docstring), evaluated by
    quad_planner._kernels._timing.

    g rises with g' going 0 -> 1 over ramp_s (smoothstep), stays at slope 1, and
    if duration_s is finite ramps g' back to 0 over the last ramp_s; beyond the
    ends g is held. The kernel gives g and its derivatives 1..4.
    """

    def __init__(self, ramp_s: float, duration_s: float):
        if not (math.isfinite(ramp_s) and ramp_s >= 0):
            raise ValueError(f'ramp_s must be a finite number >= 0 [s], got {ramp_s!r}')
        if not (duration_s > 0) or math.isnan(duration_s):
            raise ValueError(f'duration_s must be > 0 or inf [s], got {duration_s!r}')
        if math.isfinite(duration_s) and duration_s < 2 * ramp_s:
            raise ValueError(f'duration_s ({duration_s} s) must be at least 2 * ramp_s ({ramp_s} s)')
        self.ramp_s = float(ramp_s)
        self.duration_s = float(duration_s)


class _PhaseShape(_Packed, Trajectory):
    """A closed-form curve p = f(theta) with theta(t) = phase0 + omega * g(t).

    Subclasses give f and its derivatives with respect to theta (``_f``), so
    velocity .. snap follow from the chain rule (Faa di Bruno up to order 4).
    """

    def __init__(self, omega_radps: float, phase0_rad: float, ramp_s: float,
                 duration_s: float, yaw):
        for k, v in (('omega_radps', omega_radps), ('phase0_rad', phase0_rad)):
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f'{k} must be a finite number, got {v!r}')
        self.omega_radps = float(omega_radps)
        self.phase0_rad = float(phase0_rad)
        self._timing = _Timing(ramp_s, duration_s)
        self.yaw_mode = _as_yaw_mode(yaw)

    @property
    def duration_s(self) -> float:
        return self._timing.duration_s

    @property
    def ramp_s(self) -> float:
        return self._timing.ramp_s

    @property
    def period_s(self) -> float:
        return 2.0 * math.pi / abs(self.omega_radps) if self.omega_radps else math.inf

    @property
    def check_horizon_s(self) -> float:
        if math.isfinite(self.duration_s):
            return self.duration_s
        return self.ramp_s + (self.period_s if math.isfinite(self.period_s) else 1.0)

    #: _kernels.SHAPE_* of the subclass (its f(theta) is written out in
    #: _kernels.phase_sample)
    _SHAPE = -1

    def _pack(self):
        m = self.yaw_mode
        kp = np.zeros(_k.N_PS)
        kp[_k.PS_KIND] = self._SHAPE
        kp[_k.PS_OMEGA] = self.omega_radps
        kp[_k.PS_PHASE0] = self.phase0_rad
        kp[_k.PS_RAMP] = self._timing.ramp_s
        kp[_k.PS_DUR] = self._timing.duration_s
        kp[_k.PS_YAW] = _YAW_CODE[m.mode]
        kp[_k.PS_YAW0] = m.yaw0_rad
        kp[_k.PS_RATE] = m.rate_radps
        kp[_k.PS_C:_k.PS_C + 3] = self.center_ned_m
        self._pack_shape(kp)
        return _param(kp)

    def sample(self, t_s: float) -> TrajectorySample:
        t = check_time(t_s)
        b = _buffer()
        _k.phase_sample(self._params(), _SIG, t, b)
        return _sample_of(t, b)


# ---------------------------------------------------------------------------
# shapes
# ---------------------------------------------------------------------------


def _center(c, name='center_ned_m') -> np.ndarray:
    return check_vector(c, 3, name)


def _positive(v, name) -> float:
    if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
        raise ValueError(f'{name} must be a finite number > 0, got {v!r}')
    return float(v)


class Hover(_Packed, Trajectory):
    """Hold position p_ned_m [m]; yaw fixed or spinning (spin ramps over ramp_s)."""

    def __init__(self, p_ned_m, yaw=0.0, duration_s: float = math.inf, ramp_s: float = 0.0):
        self.p_ned_m = _center(p_ned_m, 'p_ned_m')
        self.yaw_mode = _as_yaw_mode(yaw)
        if self.yaw_mode.mode == 'follow_velocity':
            self.yaw_mode = YawMode.fixed(self.yaw_mode.yaw0_rad)   # no velocity to follow
        self._timing = _Timing(ramp_s, duration_s)

    @property
    def duration_s(self) -> float:
        return self._timing.duration_s

    @property
    def check_horizon_s(self) -> float:
        return self.duration_s if math.isfinite(self.duration_s) else self._timing.ramp_s + 1.0

    def _pack(self):
        m = self.yaw_mode
        kp = np.zeros(_k.N_HV)
        kp[_k.HV_YAW] = _YAW_CODE[m.mode]
        kp[_k.HV_YAW0] = m.yaw0_rad
        kp[_k.HV_RATE] = m.rate_radps
        kp[_k.HV_RAMP] = self._timing.ramp_s
        kp[_k.HV_DUR] = self._timing.duration_s
        kp[_k.HV_P:_k.HV_P + 3] = self.p_ned_m
        return _param(kp)

    def sample(self, t_s: float) -> TrajectorySample:
        t = check_time(t_s)
        b = _buffer()
        _k.hover_sample(self._params(), _SIG, t, b)
        return _sample_of(t, b)


class Line(_Packed, Trajectory):
    """Straight line p0 -> p1 (NED, m), at rest at both ends (9th-order smoothstep
    profile: velocity .. snap zero at both ends).

    Give ``duration_s``, or ``v_max_mps`` and ``a_max_mps2`` (then the shortest
    duration whose peak speed and acceleration stay within them). Yaw: fixed,
    follow_velocity (heading of p1 - p0, constant) or spin (total turn
    rate * duration, with the same smooth profile).
    """

    def __init__(self, p0_ned_m, p1_ned_m, duration_s: float | None = None, *,
                 v_max_mps: float | None = None, a_max_mps2: float | None = None, yaw=0.0):
        self.p0_ned_m = _center(p0_ned_m, 'p0_ned_m')
        self.p1_ned_m = _center(p1_ned_m, 'p1_ned_m')
        L = float(np.linalg.norm(self.p1_ned_m - self.p0_ned_m))
        if duration_s is None:
            if v_max_mps is None or a_max_mps2 is None:
                raise ValueError('Line needs duration_s, or v_max_mps and a_max_mps2')
            v = _positive(v_max_mps, 'v_max_mps')
            a = _positive(a_max_mps2, 'a_max_mps2')
            duration_s = max(L * SIGMA_PEAK_D1 / v, math.sqrt(L * SIGMA_PEAK_D2 / a), 1e-3)
        self._T = _positive(duration_s, 'duration_s')
        m = _as_yaw_mode(yaw)
        if m.mode == 'follow_velocity':
            dx, dy = (self.p1_ned_m - self.p0_ned_m)[:2]
            m = YawMode.fixed((math.atan2(dy, dx) if math.hypot(dx, dy) > 1e-9 else 0.0)
                              + m.yaw0_rad)
        self.yaw_mode = m

    @property
    def duration_s(self) -> float:
        return self._T

    def _pack(self):
        m = self.yaw_mode
        kp = np.zeros(_k.N_LN)
        kp[_k.LN_T] = self._T
        kp[_k.LN_YAW] = _YAW_CODE[m.mode]
        kp[_k.LN_YAW0] = m.yaw0_rad
        kp[_k.LN_RATE] = m.rate_radps
        kp[_k.LN_P0:_k.LN_P0 + 3] = self.p0_ned_m
        kp[_k.LN_P1:_k.LN_P1 + 3] = self.p1_ned_m
        return _param(kp)

    def sample(self, t_s: float) -> TrajectorySample:
        t = check_time(t_s)
        b = _buffer()
        _k.line_sample(self._params(), _SIG, t, b)
        return _sample_of(t, b)


class Circle(_PhaseShape):
    """Horizontal circle: p = c + r (cos theta, sin theta, 0) in NED.

    theta(t) = phase0_rad + omega_radps g(t) (g(t) = t without ramps); omega > 0
    runs North -> East, i.e. clockwise seen from above. Give ``omega_radps`` or
    ``speed_mps`` (then omega = speed / r). Starts on the circle at phase0_rad.
    """

    def __init__(self, center_ned_m, radius_m: float, omega_radps: float | None = None, *,
                 speed_mps: float | None = None, phase0_rad: float = 0.0, ramp_s: float = 0.0,
                 duration_s: float = math.inf, yaw=0.0):
        self.center_ned_m = _center(center_ned_m)
        self.radius_m = _positive(radius_m, 'radius_m')
        if (omega_radps is None) == (speed_mps is None):
            raise ValueError('Circle needs exactly one of omega_radps or speed_mps')
        if omega_radps is None:
            omega_radps = float(speed_mps) / self.radius_m
        super().__init__(omega_radps, phase0_rad, ramp_s, duration_s, yaw)

    _SHAPE = _k.SHAPE_CIRCLE

    def _pack_shape(self, kp):
        kp[_k.PS_A] = self.radius_m


class Figure8(_PhaseShape):
    """Figure-8 (lemniscate of Gerono) in the horizontal plane:
    p = c + (a sin theta, b sin 2 theta, 0) in NED, theta = phase0 + omega g(t).

    The reference case x = sin t, y = 0.5 sin 2t at 1 m height is
    ``Figure8((0, 0, -1), a_m=1, b_m=0.5, omega_radps=1)``.
    """

    def __init__(self, center_ned_m, a_m: float = 1.0, b_m: float = 0.5,
                 omega_radps: float = 1.0, *, phase0_rad: float = 0.0, ramp_s: float = 0.0,
                 duration_s: float = math.inf, yaw=0.0):
        self.center_ned_m = _center(center_ned_m)
        self.a_m = _positive(a_m, 'a_m')
        self.b_m = _positive(b_m, 'b_m')
        super().__init__(omega_radps, phase0_rad, ramp_s, duration_s, yaw)

    _SHAPE = _k.SHAPE_FIGURE8

    def _pack_shape(self, kp):
        kp[_k.PS_A] = self.a_m
        kp[_k.PS_B] = self.b_m


class Helix(_PhaseShape):
    """Helix about a vertical axis: p = c + (r cos theta, r sin theta,
    -(climb_rate_mps / omega) (theta - phase0)) in NED, so it climbs (z_ned
    decreases) at climb_rate_mps once at full rate (negative = descends)."""

    def __init__(self, center_ned_m, radius_m: float, omega_radps: float,
                 climb_rate_mps: float, *, phase0_rad: float = 0.0, ramp_s: float = 0.0,
                 duration_s: float = math.inf, yaw=0.0):
        self.center_ned_m = _center(center_ned_m)
        self.radius_m = _positive(radius_m, 'radius_m')
        if not (isinstance(omega_radps, (int, float)) and math.isfinite(omega_radps)
                and omega_radps != 0):
            raise ValueError(f'omega_radps must be finite and non-zero, got {omega_radps!r}')
        if not (isinstance(climb_rate_mps, (int, float)) and math.isfinite(climb_rate_mps)):
            raise ValueError(f'climb_rate_mps must be a finite number, got {climb_rate_mps!r}')
        self.climb_rate_mps = float(climb_rate_mps)
        super().__init__(omega_radps, phase0_rad, ramp_s, duration_s, yaw)

    @property
    def check_horizon_s(self) -> float:
        # Infinite helix: the state repeats up to a vertical shift after one period.
        return super().check_horizon_s

    _SHAPE = _k.SHAPE_HELIX

    def _pack_shape(self, kp):
        kp[_k.PS_A] = self.radius_m
        kp[_k.PS_CLIMB] = self.climb_rate_mps


# ---------------------------------------------------------------------------
# composition
# ---------------------------------------------------------------------------


class TrajectorySequence(Trajectory):
    """Trajectories flown one after the other (all but the last finite). Position
    and velocity must match at each junction (ValueError otherwise)."""

    def __init__(self, parts, tol: float = 1e-6):
        parts = list(parts)
        if not parts:
            raise ValueError('TrajectorySequence needs at least one part')
        for i, p in enumerate(parts[:-1]):
            if not math.isfinite(p.duration_s):
                raise ValueError(f'part {i} has infinite duration; only the last part may')
            a, b = p.sample(p.duration_s), parts[i + 1].sample(0.0)
            for name, x, y in (('position', a.p_ned_m, b.p_ned_m),
                               ('velocity', a.v_ned_mps, b.v_ned_mps)):
                if np.max(np.abs(x - y)) > tol:
                    raise ValueError(f'{name} jumps between parts {i} and {i + 1}: {x} -> {y}')
        self.parts = parts
        self.starts_s = np.concatenate([[0.0], np.cumsum([p.duration_s for p in parts[:-1]])])
        self._starts = self.starts_s.tolist()

    @property
    def duration_s(self) -> float:
        return float(self.starts_s[-1] + self.parts[-1].duration_s)

    @property
    def check_horizon_s(self) -> float:
        return float(self.starts_s[-1] + self.parts[-1].check_horizon_s)

    def sample(self, t_s: float) -> TrajectorySample:
        t = check_time(t_s)
        starts = self._starts
        i = bisect_right(starts, t) - 1        # np.searchsorted(..., side='right') - 1
        i = min(max(i, 0), len(self.parts) - 1)
        s = self.parts[i].sample(t - starts[i])
        return _new_sample(t, s.p_ned_m, s.v_ned_mps, s.a_ned_mps2, s.j_ned_mps3,
                           s.s_ned_mps4, s.yaw_rad, s.yaw_rate_radps, s.yaw_acc_radps2)


class TakeoffLand(TrajectorySequence):
    """Take off vertically from p_ground_ned_m to height_m above it, hover hover_s,
    land back (each leg a :class:`Line`, rest to rest, snap-continuous)."""

    def __init__(self, p_ground_ned_m, height_m: float = 1.0, hover_s: float = 2.0, *,
                 v_max_mps: float = 0.5, a_max_mps2: float = 1.0, yaw_rad: float = 0.0):
        g = _center(p_ground_ned_m, 'p_ground_ned_m')
        top = g - np.array([0.0, 0.0, _positive(height_m, 'height_m')])
        up = Line(g, top, v_max_mps=v_max_mps, a_max_mps2=a_max_mps2, yaw=yaw_rad)
        parts = [up]
        if hover_s > 0:
            parts.append(Hover(top, yaw_rad, duration_s=hover_s))
        parts.append(Line(top, g, v_max_mps=v_max_mps, a_max_mps2=a_max_mps2, yaw=yaw_rad))
        super().__init__(parts)


class TimeScaled(Trajectory):
    """``base`` flown ``scale`` times slower: p(t) = p_base(t / scale), so velocity
    scales by 1/scale, acceleration 1/scale^2, jerk 1/scale^3, snap 1/scale^4."""

    def __init__(self, base: Trajectory, scale: float):
        self.base = base
        self.scale = _positive(scale, 'scale')

    @property
    def duration_s(self) -> float:
        return self.base.duration_s * self.scale

    @property
    def check_horizon_s(self) -> float:
        return self.base.check_horizon_s * self.scale

    def sample(self, t_s: float) -> TrajectorySample:
        t = check_time(t_s)
        k = self.scale
        s = self.base.sample(t / k)
        b = _buffer()
        st = -1
        if _k.JIT_ENABLED:
            try:
                st = _k.time_scaled(s.v_ned_mps, s.a_ned_mps2, s.j_ned_mps3, s.s_ned_mps4,
                                    s.yaw_rate_radps, s.yaw_acc_radps2, k, b)
            except TypeError:           # not float64 vectors and floats: numpy decides
                st = -1
        if st != _k.OK:
            return TrajectorySample(t, s.p_ned_m, s.v_ned_mps / k, s.a_ned_mps2 / k ** 2,
                                    s.j_ned_mps3 / k ** 3, s.s_ned_mps4 / k ** 4, s.yaw_rad,
                                    s.yaw_rate_radps / k, s.yaw_acc_radps2 / k ** 2)
        _, rate, acc = b[5].tolist()
        return _new_sample(t, s.p_ned_m, b[1], b[2], b[3], b[4], s.yaw_rad, rate, acc)

"""Setpoint horizons and the controller's setpoint lookup (no ROS import).

The planner sends horizons (setpoints on a time grid, quad_ros.conversions encoding);
the controller node keeps the latest few (HorizonStore) and takes, for the state at
t_k, the most recently received horizon covering t_k: on a grid point exactly that
Setpoint, between two points a linear interpolation (interpolate_setpoint). When no
horizon covers t_k the node holds (hold_setpoint).
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from quad_core.frames import wrap_angle
from quad_core.hover import hover_setpoint
from quad_core.types import Setpoint, TrajectorySample
from quad_core.vehicle import VehicleParams

__all__ = ['Horizon', 'HorizonStore', 'interpolate_setpoint', 'hold_setpoint']


def _lerp(a, b, w):
    return np.asarray(a, dtype=float) * (1.0 - w) + np.asarray(b, dtype=float) * w


def interpolate_setpoint(a: Setpoint, b: Setpoint, w: float) -> Setpoint:
    """Setpoint a fraction w in [0, 1] of the way from a to b: vectors and scalars
    linearly, q_ned_frd_des by normalised linear interpolation (b's sign aligned to
    a's), yaw along the shorter arc."""
    fa, fb = a.flat, b.flat
    q_b = np.asarray(b.q_ned_frd_des, dtype=float)
    if float(np.dot(a.q_ned_frd_des, q_b)) < 0.0:
        q_b = -q_b
    q = _lerp(a.q_ned_frd_des, q_b, w)
    q = q / np.linalg.norm(q)
    flat = TrajectorySample(
        t_s=fa.t_s + (fb.t_s - fa.t_s) * w, p_ned_m=_lerp(fa.p_ned_m, fb.p_ned_m, w),
        v_ned_mps=_lerp(fa.v_ned_mps, fb.v_ned_mps, w),
        a_ned_mps2=_lerp(fa.a_ned_mps2, fb.a_ned_mps2, w),
        j_ned_mps3=_lerp(fa.j_ned_mps3, fb.j_ned_mps3, w),
        s_ned_mps4=_lerp(fa.s_ned_mps4, fb.s_ned_mps4, w),
        yaw_rad=wrap_angle(fa.yaw_rad + wrap_angle(fb.yaw_rad - fa.yaw_rad) * w),
        yaw_rate_radps=fa.yaw_rate_radps + (fb.yaw_rate_radps - fa.yaw_rate_radps) * w,
        yaw_acc_radps2=fa.yaw_acc_radps2 + (fb.yaw_acc_radps2 - fa.yaw_acc_radps2) * w)
    return Setpoint(flat=flat, q_ned_frd_des=q,
                    omega_frd_des_radps=_lerp(a.omega_frd_des_radps, b.omega_frd_des_radps, w),
                    alpha_frd_des_radps2=_lerp(a.alpha_frd_des_radps2, b.alpha_frd_des_radps2, w),
                    thrust_n=float(a.thrust_n + (b.thrust_n - a.thrust_n) * w),
                    torque_frd_nm=_lerp(a.torque_frd_nm, b.torque_frd_nm, w),
                    rotor_speeds_radps=_lerp(a.rotor_speeds_radps, b.rotor_speeds_radps, w))


@dataclass(frozen=True)
class Horizon:
    """Setpoints at increasing integer-ns times (one received horizon)."""
    times_ns: tuple
    setpoints: tuple
    seq: int = 0

    @property
    def start_ns(self) -> int:
        return self.times_ns[0]

    @property
    def end_ns(self) -> int:
        return self.times_ns[-1]

    def covers(self, t_ns: int) -> bool:
        return self.times_ns[0] <= t_ns <= self.times_ns[-1]

    def at(self, t_ns: int) -> Setpoint:
        """Setpoint at t_ns (must be covered): exact grid point or interpolated."""
        i = bisect.bisect_left(self.times_ns, t_ns)
        if self.times_ns[i] == t_ns:
            return self.setpoints[i]
        t0, t1 = self.times_ns[i - 1], self.times_ns[i]
        return interpolate_setpoint(self.setpoints[i - 1], self.setpoints[i],
                                    (t_ns - t0) / (t1 - t0))


class HorizonStore:
    """The latest few horizons; lookup takes the most recently received one that
    covers the time.

    A horizon is only stored when it is near the current state (``now_ns``, or a
    restart candidate ``also_ns``): it must not end before it, nor start more than
    ``max_lead_ns`` after it. Well-formed horizons stamped in the past or the far
    future (a replay, another planner on the domain) would otherwise push the
    planner's covering horizon out of the store (issue 9). When full, the oldest
    horizon that does not cover ``now_ns`` goes first.
    """

    def __init__(self, keep: int = 8, max_lead_ns: int = 5_000_000_000):
        self._h: list[Horizon] = []
        self._keep = int(keep)
        self._max_lead_ns = int(max_lead_ns)
        self._seq = 0

    def __len__(self):
        return len(self._h)

    @property
    def seq(self) -> int:
        """Sequence number of the latest horizon (0 = none yet)."""
        return self._seq

    def _near(self, start: int, end: int, t_ns: int | None) -> bool:
        return t_ns is not None and start - self._max_lead_ns <= t_ns <= end

    def add(self, times_ns, setpoints, now_ns: int | None = None,
            also_ns: int | None = None) -> Horizon:
        """Store a horizon; ValueError when malformed or (with ``now_ns``) not near
        the current state."""
        if len(times_ns) == 0 or len(times_ns) != len(setpoints):
            raise ValueError('a horizon needs as many setpoints as times, at least one')
        if any(b <= a for a, b in zip(times_ns, times_ns[1:])):
            raise ValueError('horizon times must increase strictly')
        start, end = int(times_ns[0]), int(times_ns[-1])
        if now_ns is not None and not (self._near(start, end, now_ns)
                                       or self._near(start, end, also_ns)):
            raise ValueError(
                f'horizon {start / 1e9:.3f} .. {end / 1e9:.3f} s is not near the current '
                f'state at t = {now_ns / 1e9:.3f} s (it ends before it or starts more than '
                f'{self._max_lead_ns / 1e9:g} s after it)')
        self._seq += 1
        if isinstance(setpoints, list):    # other sequences (a lazy HorizonSetpoints) kept
            setpoints = tuple(setpoints)
        h = Horizon(tuple(int(t) for t in times_ns), setpoints, self._seq)
        self._h.append(h)
        while len(self._h) > self._keep:
            victim = next((x for x in self._h if now_ns is None or not x.covers(now_ns)),
                          self._h[0])
            self._h.remove(victim)
        return h

    def find(self, t_ns: int) -> Horizon | None:
        for h in reversed(self._h):
            if h.covers(t_ns):
                return h
        return None

    def latest_end_ns(self) -> int | None:
        return max((h.end_ns for h in self._h), default=None)

    def drop_through(self, seq: int):
        """Forget horizons received up to sequence number ``seq``."""
        self._h = [h for h in self._h if h.seq > seq]


def hold_setpoint(p_ned_m, yaw_ned_rad: float, vehicle: VehicleParams) -> Setpoint:
    """Hover at p_ned_m with heading yaw_ned_rad (quad_core.hover.hover_setpoint)."""
    return hover_setpoint(p_ned_m, yaw_ned_rad, vehicle)

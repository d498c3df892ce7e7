"""Control allocation: body wrench -> rotor speeds, with saturation handled on purpose.

The wrench is ``[T, tau_x, tau_y, tau_z]``: collective thrust T [N] (positive up,
i.e. along -z_FRD) and torques in base_link_frd [N m]. The only map between wrench
and squared rotor speeds is the shared mixer of :class:`quad_core.vehicle.VehicleParams`
(``rotor_speeds_sq_from_wrench`` / ``mixer_inv``, doc 000 "Thrust force & torques -
block (a)", generalised to any rotor geometry in quad_core.vehicle); nothing here
builds another one.

Priorities when the wrench is not reachable within the speed limits
[w_min^2, w_max^2] per rotor (the set of reachable squared speeds is a box, and the
wrench is linear in squared speeds, so every step is a 1-D line search on a box):

1. Collective thrust is clamped into [4 k_f w_min^2, 4 k_f w_max^2] (the range a
   torque-free wrench can have) and then kept exactly.
2. Roll/pitch torque is kept exactly if that is possible with zero yaw torque;
   otherwise it is scaled down (direction kept) by the largest feasible factor.
3. Yaw torque gets what is left: it is scaled by the largest factor in [0, 1]
   that keeps every rotor inside its limits. Yaw is given up first because it is
   the weakest axis (k_m << k_f * arm) and the least important for position.

The result is always finite and inside the speed limits: negative squared speeds
(which the unconstrained inverse gives for aggressive torques) never reach sqrt;
they are clipped and counted in :class:`AllocationCounters`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quad_core.vehicle import VehicleParams

# Tolerance, relative to w_max^2, under which a bound violation is rounding and not
# saturation (the inverse mixer is exact to ~1e-16 relative).
_REL_TOL = 1e-12


@dataclass(frozen=True)
class AllocationResult:
    """One allocation.

    rotor_speeds_radps: (4,) commanded rotor speeds, inside the vehicle limits [rad/s].
    wrench_requested: (4,) [T N, tau_frd N m] asked for.
    wrench_achieved: (4,) [T N, tau_frd N m] the speeds produce (mixer @ w^2).
    thrust_clamped: collective thrust was outside the torque-free range.
    rollpitch_scale: factor in [0, 1] applied to (tau_x, tau_y); 1 = kept.
    yaw_scale: factor in [0, 1] applied to the yaw torque; 1 = kept.
    n_negative_sq: rotors whose unconstrained squared speed was negative (beyond
      rounding, 1e-12 w_max^2).
    n_clipped: rotors whose squared speed was clipped into the limits after the
      priority steps (only rounding; > 0 here means the box search was inexact).
    """
    rotor_speeds_radps: np.ndarray
    wrench_requested: np.ndarray
    wrench_achieved: np.ndarray
    thrust_clamped: bool
    rollpitch_scale: float
    yaw_scale: float
    n_negative_sq: int
    n_clipped: int

    @property
    def saturated(self) -> bool:
        """True if anything but yaw had to give (thrust or roll/pitch)."""
        return self.thrust_clamped or self.rollpitch_scale < 1.0

    @property
    def yaw_reduced(self) -> bool:
        return self.yaw_scale < 1.0


@dataclass(frozen=True)
class AllocationCounters:
    """Running counts over the calls of one :class:`Allocator` (for analysis).

    calls: allocations done.
    negative_sq_rotors: rotor-instances with a negative unconstrained squared speed.
    negative_sq_calls: calls with at least one such rotor.
    clipped_rotors: rotor-instances clipped into the limits after the priority steps.
    yaw_reduced: calls whose yaw torque was scaled down.
    rollpitch_scaled: calls whose roll/pitch torque was scaled down.
    thrust_clamped: calls whose collective thrust was clamped.
    """
    calls: int = 0
    negative_sq_rotors: int = 0
    negative_sq_calls: int = 0
    clipped_rotors: int = 0
    yaw_reduced: int = 0
    rollpitch_scaled: int = 0
    thrust_clamped: int = 0


def _max_step(base: np.ndarray, d: np.ndarray, lo: float, hi: float) -> float:
    """Largest s in [0, 1] with lo <= base + s d <= hi elementwise (base assumed
    inside, up to rounding)."""
    s = 1.0
    for b, di in zip(base.tolist(), d.tolist()):
        if di > 0.0:
            lim = (hi - b) / di
        elif di < 0.0:
            lim = (lo - b) / di
        else:
            continue
        if lim < s:
            s = lim
    return max(0.0, s)


def allocate(vehicle: VehicleParams, wrench) -> AllocationResult:
    """Rotor speeds [rad/s] for the wrench [T N, tau_x, tau_y, tau_z N m] (FRD),
    with the saturation priorities of this module's docstring. Stateless.

    Raises ValueError unless ``wrench`` is 4 finite numbers.
    """
    W = np.asarray(wrench, dtype=float)
    if W.shape != (4,) or not np.isfinite(W).all():
        raise ValueError(f'wrench must be 4 finite numbers [T, tau_x, tau_y, tau_z], '
                         f'got shape {W.shape}: {W}')
    return _allocate(vehicle, W)


def _allocate(vehicle: VehicleParams, W: np.ndarray) -> AllocationResult:
    # Unchecked core of allocate(): W is a finite float array of shape (4,).
    lo = vehicle.rotor_speed_min_radps ** 2
    hi = vehicle.rotor_speed_max_radps ** 2
    tol = _REL_TOL * hi
    Minv = vehicle.mixer_inv

    w2 = vehicle.rotor_speeds_sq_from_wrench(W)
    w2_min, w2_max = float(w2.min()), float(w2.max())
    # Rounding-level negatives (a rotor exactly at zero) are not counted.
    n_neg = int(np.count_nonzero(w2 < -tol)) if w2_min < -tol else 0
    thrust_clamped = False
    rp_scale = 1.0
    yaw_scale = 1.0
    if w2_min < lo - tol or w2_max > hi + tol:
        # 1. Thrust: a torque-free wrench puts T / (4 k_f) on every rotor only for a
        # symmetric layout; in general use the thrust column of the inverse mixer.
        t_col = Minv[:, 0]
        T = W[0]
        # Squared speeds for pure thrust T are T * t_col; feasible T is an interval.
        T_lo, T_hi = -np.inf, np.inf
        for c in t_col.tolist():
            if c > 0.0:
                T_lo, T_hi = max(T_lo, lo / c), min(T_hi, hi / c)
            elif c < 0.0:  # not for real layouts; kept for completeness
                T_lo, T_hi = max(T_lo, hi / c), min(T_hi, lo / c)
        if T < T_lo or T > T_hi:
            # Beyond rounding it is a real clamp (flagged); at rounding level only snapped.
            thrust_clamped = T < T_lo - _REL_TOL * T_hi or T > T_hi * (1.0 + _REL_TOL)
            T = min(max(T, T_lo), T_hi)
        base = T * t_col
        # 2. Roll/pitch with zero yaw.
        d_rp = Minv[:, 1] * W[1] + Minv[:, 2] * W[2]
        rp_scale = _max_step(base, d_rp, lo, hi)
        if rp_scale > 1.0 - 1e-12:
            rp_scale = 1.0
        base = base + rp_scale * d_rp
        # 3. Yaw gets the remaining room.
        d_yaw = Minv[:, 3] * W[3]
        yaw_scale = _max_step(base, d_yaw, lo, hi)
        if yaw_scale > 1.0 - 1e-12:
            yaw_scale = 1.0
        w2 = base + yaw_scale * d_yaw
        w2_min, w2_max = float(w2.min()), float(w2.max())
    n_clip = 0
    if w2_min < lo or w2_max > hi:
        # Rounding at a bound after the box search (or, if the search were wrong, a
        # real violation: counted, never passed to sqrt).
        n_clip = int(np.count_nonzero((w2 < lo - tol) | (w2 > hi + tol)))
        w2 = np.clip(w2, lo, hi)
    w = np.sqrt(w2)
    return AllocationResult(
        rotor_speeds_radps=w, wrench_requested=W,
        wrench_achieved=vehicle.mixer @ w2, thrust_clamped=thrust_clamped,
        rollpitch_scale=float(rp_scale), yaw_scale=float(yaw_scale),
        n_negative_sq=n_neg, n_clipped=n_clip)


class Allocator:
    """:func:`allocate` for one vehicle, with running :class:`AllocationCounters`."""

    def __init__(self, vehicle: VehicleParams):
        if not isinstance(vehicle, VehicleParams):
            raise ValueError(f'vehicle must be a VehicleParams, got {type(vehicle).__name__}')
        self.vehicle = vehicle
        self.reset_counters()

    @property
    def counters(self) -> AllocationCounters:
        """Snapshot of the running counts."""
        return AllocationCounters(*self._c)

    def reset_counters(self):
        # Plain list in AllocationCounters field order (the hot path only adds ints).
        self._c = [0] * 7

    def __call__(self, wrench) -> AllocationResult:
        W = np.asarray(wrench, dtype=float)
        if W.shape != (4,) or not np.isfinite(W).all():
            raise ValueError(f'wrench must be 4 finite numbers [T, tau_x, tau_y, tau_z], '
                             f'got shape {W.shape}: {W}')
        return self.allocate_unchecked(W)

    def allocate_unchecked(self, W: np.ndarray) -> AllocationResult:
        """As __call__ for a wrench already known to be a finite float array (4,)."""
        r = _allocate(self.vehicle, W)
        c = self._c
        c[0] += 1
        if r.n_negative_sq:
            c[1] += r.n_negative_sq
            c[2] += 1
        c[3] += r.n_clipped
        c[4] += r.yaw_scale < 1.0
        c[5] += r.rollpitch_scale < 1.0
        c[6] += r.thrust_clamped
        return r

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

The arithmetic is :func:`quad_control._kernels._allocate` (compiled with numba,
plain Python without it), the same function the controller's update kernel calls,
so :class:`quad_control.se3.SE3Controller` and :func:`allocate` agree bit for bit.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quad_control import _kernels as _k
from quad_core.jit import JIT_ENABLED
from quad_core.vehicle import VehicleParams

# Tolerance, relative to w_max^2, under which a bound violation is rounding and not
# saturation (the inverse mixer is exact to ~1e-16 relative).
_REL_TOL = _k.REL_TOL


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


def _kernel_matrices(vehicle: VehicleParams):
    """(mixer_inv, mixer) of the vehicle as the allocation kernel takes them: the
    vehicle's own arrays (compiled), nested lists (interpreted: indexing lists is
    what is fast in CPython)."""
    if JIT_ENABLED:
        return vehicle.mixer_inv, vehicle.mixer
    return vehicle.mixer_inv.tolist(), vehicle.mixer.tolist()


def _new_counters():
    # AllocationCounters field order; the kernels add to it in place.
    return np.zeros(_k.N_COUNTERS, dtype=np.int64) if JIT_ENABLED else [0] * _k.N_COUNTERS


def _allocate(vehicle: VehicleParams, W: np.ndarray, counters, matrices=None) -> AllocationResult:
    # Unchecked core of allocate(): W is a finite float array of shape (4,); the
    # allocation is added to ``counters``.
    Minv, Mix = _kernel_matrices(vehicle) if matrices is None else matrices
    out = np.empty(_k.N_A)
    _k.allocate_wrench(W if JIT_ENABLED else W.tolist(), Minv, Mix,
                       vehicle.rotor_speed_min_radps ** 2, vehicle.rotor_speed_max_radps ** 2,
                       out, counters)
    o = out.tolist()
    return AllocationResult(
        rotor_speeds_radps=out[_k.A_W:_k.A_W + 4], wrench_requested=W,
        wrench_achieved=out[_k.A_WRENCH:_k.A_WRENCH + 4],
        thrust_clamped=o[_k.A_THRUST_CLAMPED] != 0.0, rollpitch_scale=o[_k.A_RP_SCALE],
        yaw_scale=o[_k.A_YAW_SCALE], n_negative_sq=int(o[_k.A_N_NEG]),
        n_clipped=int(o[_k.A_N_CLIP]))


def allocate(vehicle: VehicleParams, wrench) -> AllocationResult:
    """Rotor speeds [rad/s] for the wrench [T N, tau_x, tau_y, tau_z N m] (FRD),
    with the saturation priorities of this module's docstring. Stateless.

    Raises ValueError unless ``wrench`` is 4 finite numbers.
    """
    W = np.asarray(wrench, dtype=float)
    if W.shape != (4,) or not np.isfinite(W).all():
        raise ValueError(f'wrench must be 4 finite numbers [T, tau_x, tau_y, tau_z], '
                         f'got shape {W.shape}: {W}')
    return _allocate(vehicle, W, _new_counters())


class Allocator:
    """:func:`allocate` for one vehicle, with running :class:`AllocationCounters`."""

    def __init__(self, vehicle: VehicleParams):
        if not isinstance(vehicle, VehicleParams):
            raise ValueError(f'vehicle must be a VehicleParams, got {type(vehicle).__name__}')
        self.vehicle = vehicle
        self._matrices = _kernel_matrices(vehicle)
        self.reset_counters()

    @property
    def counters(self) -> AllocationCounters:
        """Snapshot of the running counts."""
        return AllocationCounters(*(int(c) for c in self._c))

    def reset_counters(self):
        # In AllocationCounters field order; the kernels add to it in place (an
        # SE3Controller's update counts into its allocator's array).
        if hasattr(self, '_c'):
            self._c[:] = _new_counters()
        else:
            self._c = _new_counters()

    def __call__(self, wrench) -> AllocationResult:
        W = np.asarray(wrench, dtype=float)
        if W.shape != (4,) or not np.isfinite(W).all():
            raise ValueError(f'wrench must be 4 finite numbers [T, tau_x, tau_y, tau_z], '
                             f'got shape {W.shape}: {W}')
        return self.allocate_unchecked(W)

    def allocate_unchecked(self, W: np.ndarray) -> AllocationResult:
        """As __call__ for a wrench already known to be a finite float array (4,)."""
        return _allocate(self.vehicle, W, self._c, self._matrices)

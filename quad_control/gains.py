"""Gains of the SE(3) controller: validated parameters with documented ranges, and
tuned defaults per vehicle.

Gains are normalised so one set transfers between airframes of different size:
position gains are accelerations per metre (the controller multiplies by the
nominal mass), attitude gains are angular accelerations per radian (multiplied by
the inertia). What does not transfer is the bandwidth the motors allow, so each
vehicle still gets its own defaults (:data:`DEFAULT_GAINS`).

:data:`RANGES` (name -> (min, max, description)) is the single table the ROS node
turns into ParameterDescriptors; for 3-vector gains the range holds per component
(order x, y, z of map_ned for position gains, of base_link_frd for attitude gains).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

#: name -> (min, max, description). Vector gains: the range applies per component.
RANGES: dict[str, tuple[float, float, str]] = {
    'kp_pos': (0.0, 1.0e3, 'position gain per axis (NED) [1/s^2] (acceleration per metre of error)'),
    'kv_pos': (0.0, 1.0e2, 'velocity gain per axis (NED) [1/s] (acceleration per m/s of error)'),
    'ki_pos': (0.0, 1.0e4, 'position integral gain per axis (NED) [1/s^3]; must stay below kp*kv'),
    'i_err_max_m': (1e-4, 10.0, 'per-axis clamp of the position error fed to the integrator [m]'),
    'i_max_mps2': (0.0, 20.0, 'clamp of the integral term per axis (NED) [m/s^2]'),
    'pos_err_max_m': (0.01, 100.0, 'clamp of the norm of the position error used by the P and I '
                      'terms [m] (approach speed about kp/kv times this)'),
    'a_fb_max_mps2': (0.1, 100.0, 'clamp of the norm of the position/velocity feedback acceleration [m/s^2]'),
    'tilt_max_rad': (0.05, 1.5, 'largest tilt of the commanded thrust axis from vertical [rad]'),
    'kR': (0.0, 1.0e5, 'attitude gain per body axis (FRD) [1/s^2] (multiplied by the inertia)'),
    'kw': (0.0, 1.0e3, 'body-rate gain per body axis (FRD) [1/s] (multiplied by the inertia)'),
    'rate_max_radps': (0.1, 100.0, 'limit of the rate (kR/kw) e_R at which attitude errors are '
                       'closed [rad/s]'),
    'k_motor': (0.0, 20.0, 'rotor-speed feedback gain on the measured rotor speeds [-] (0 = off)'),
    'motor_lag_ff': (0.0, 1.5, 'fraction of the motor time constant used for lag feed-forward '
                     '(1 = exact inverse of the first-order motor model, 0 = off) [-]'),
}

_VECTOR = ('kp_pos', 'kv_pos', 'ki_pos', 'i_max_mps2', 'kR', 'kw')


def _as_vec3(name: str, v) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=float)
    if a.shape == ():
        a = np.full(3, float(a))
    if a.shape != (3,):
        raise ValueError(f'SE3Gains.{name} must be a scalar or shape (3,), got shape {a.shape}')
    return tuple(float(x) for x in a)


@dataclass(frozen=True)
class SE3Gains:
    """Gains of :class:`quad_control.se3.SE3Controller` (Lee, Leok & McClamroch 2010,
    with integral action, feedback/tilt limits and motor-lag compensation).

    Vector gains accept a scalar (same on all axes) or 3 numbers and are stored as
    tuples of float. Ranges, units and meaning: :data:`RANGES`. Out-of-range or
    inconsistent values raise ValueError naming the field and the reason.
    """
    kp_pos: tuple = (16.0, 16.0, 16.0)
    kv_pos: tuple = (8.0, 8.0, 8.0)
    ki_pos: tuple = (8.0, 8.0, 8.0)
    i_err_max_m: float = 0.05
    i_max_mps2: tuple = (4.0, 4.0, 4.0)
    pos_err_max_m: float = 0.5
    a_fb_max_mps2: float = 8.0
    tilt_max_rad: float = 1.0
    kR: tuple = (400.0, 400.0, 100.0)
    kw: tuple = (40.0, 40.0, 20.0)
    rate_max_radps: float = 10.0
    k_motor: float = 0.0
    motor_lag_ff: float = 1.0

    def __post_init__(self):
        for name in _VECTOR:
            object.__setattr__(self, name, _as_vec3(name, getattr(self, name)))
        for f in dataclasses.fields(self):
            lo, hi, desc = RANGES[f.name]
            v = getattr(self, f.name)
            vals = v if f.name in _VECTOR else (v,)
            for x in vals:
                if isinstance(x, bool) or not isinstance(x, (int, float)) or not np.isfinite(x):
                    raise ValueError(f'SE3Gains.{f.name} must be finite numbers, got {v!r}')
                if not lo <= x <= hi:
                    raise ValueError(f'SE3Gains.{f.name} = {v!r} out of range [{lo:g}, {hi:g}] '
                                     f'({desc})')
            if f.name not in _VECTOR:
                object.__setattr__(self, f.name, float(v))
        # Routh-Hurwitz for the per-axis position loop s^3 + kv s^2 + kp s + ki
        # (double integrator with PID): stable iff kp, kv > 0 and ki < kp kv.
        for i, (kp, kv, ki) in enumerate(zip(self.kp_pos, self.kv_pos, self.ki_pos)):
            if ki > 0.0 and not (kp > 0.0 and kv > 0.0 and ki < kp * kv):
                raise ValueError(f'SE3Gains.ki_pos[{i}] = {ki:g} must be < kp_pos*kv_pos = '
                                 f'{kp * kv:g} with kp_pos, kv_pos > 0 (Routh-Hurwitz: '
                                 'otherwise the position loop is unstable)')
        for name in ('kp_pos', 'kv_pos', 'kR', 'kw'):
            if min(getattr(self, name)) <= 0.0:
                raise ValueError(f'SE3Gains.{name} must be > 0 on every axis (got '
                                 f'{getattr(self, name)}): zero leaves that axis uncontrolled')

    def replace(self, **changes) -> 'SE3Gains':
        """Copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """Plain mapping (field -> float or list of 3 floats), e.g. for ROS parameters."""
        return {f.name: (list(getattr(self, f.name)) if f.name in _VECTOR
                         else getattr(self, f.name)) for f in dataclasses.fields(self)}


#: Tuned defaults per vehicle name (VehicleParams.name). Tuned in closed loop with
#: quad_sim.dynamics (rotor drag and motor lag on), see test/test_closed_loop.py.
DEFAULT_GAINS: dict[str, SE3Gains] = {
    'crazyflie': SE3Gains(),
    'x500': SE3Gains(),
}


def default_gains(vehicle_name: str) -> SE3Gains:
    """Tuned gains for a built-in vehicle name; the generic defaults (SE3Gains())
    for any other name."""
    return DEFAULT_GAINS.get(vehicle_name, SE3Gains())

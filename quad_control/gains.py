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
    'kp_pos': (0.0, 1.0e3, 'position gain per axis (NED) [1/s^2] '
               '(acceleration per metre of error)'),
    'kv_pos': (0.0, 1.0e2, 'velocity gain per axis (NED) [1/s] '
               '(acceleration per m/s of error)'),
    'ki_pos': (0.0, 1.0e4, 'position integral gain per axis (NED) [1/s^3]; '
               'must stay below kp*kv'),
    'pos_err_max_m': (0.01, 100.0, 'clamp of the norm of the position error in the P term '
                      '[m] (approach speed about kp/kv times this)'),
    'i_err_max_m': (1e-4, 10.0, 'per-axis clamp of the position error fed to the '
                    'integrator [m]'),
    'i_max_mps2': (0.0, 20.0, 'clamp of the integral term per axis (NED) [m/s^2]'),
    'a_fb_max_mps2': (0.1, 100.0, 'clamp of the norm of the position/velocity feedback '
                      'acceleration [m/s^2]'),
    'tilt_max_rad': (0.05, 1.5, 'largest tilt of the commanded thrust axis from '
                     'vertical [rad]'),
    'thrust_max_frac': (0.3, 1.0, 'largest collective thrust the controller asks for, as a '
                        'fraction of the vehicle maximum [-] (the rest is attitude authority)'),
    'kR': (0.0, 1.0e5, 'attitude gain per body axis (FRD) [1/s^2] (multiplied by the '
           'inertia)'),
    'kw': (0.0, 1.0e3, 'body-rate gain per body axis (FRD) [1/s] (multiplied by the '
           'inertia)'),
    'rate_max_radps': (0.1, 100.0, 'limit of the rate (kR/kw) e_R at which attitude errors '
                       'are closed [rad/s]'),
    'k_motor': (0.0, 20.0, 'rotor-speed feedback gain on the measured rotor speeds [-] '
                '(0 = off)'),
    'motor_lag_ff': (0.0, 1.5, 'fraction of the motor time constant used for lag '
                     'feed-forward (1 = exact inverse of the first-order motor model, '
                     '0 = off) [-]'),
}

#: The gains that are 3-vectors (a scalar is broadcast); the others are floats.
VECTOR_GAINS = ('kp_pos', 'kv_pos', 'ki_pos', 'i_max_mps2', 'kR', 'kw')
_VECTOR = VECTOR_GAINS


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
    kp_pos: tuple = (27.0, 27.0, 27.0)
    kv_pos: tuple = (9.0, 9.0, 9.0)
    ki_pos: tuple = (27.0, 27.0, 27.0)
    pos_err_max_m: float = 0.5
    i_err_max_m: float = 0.05
    i_max_mps2: tuple = (4.0, 4.0, 4.0)
    a_fb_max_mps2: float = 8.0
    tilt_max_rad: float = 1.0
    thrust_max_frac: float = 0.8
    kR: tuple = (625.0, 625.0, 156.25)
    kw: tuple = (50.0, 50.0, 25.0)
    rate_max_radps: float = 6.0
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


# Position loop: triple pole at -4 rad/s, (s + 4)^3 = s^3 + 12 s^2 + 48 s + 64.
# Attitude loop: critically damped at 32 rad/s (yaw at 16 rad/s), kR = 32^2, kw = 2 * 32.
_TUNED = dict(kp_pos=48.0, kv_pos=12.0, ki_pos=64.0, kR=(1024.0, 1024.0, 256.0),
              kw=(64.0, 64.0, 32.0), rate_max_radps=8.0, thrust_max_frac=0.8)

#: Tuned defaults per vehicle name (VehicleParams.name), in closed loop with
#: quad_sim.dynamics (rotor drag and motor lag on; test/test_closed_loop.py):
#: * crazyflie: the 72 ms motor lag is the bottleneck; k_motor = 3 makes the rotor
#:   speeds follow the allocation with tau / 4 = 18 ms. rate_max 8 rad/s: at 12 a
#:   60 deg tilt recovery overshoots into a flip (the motors spin down too slowly).
#: * x500: T/W 1.7, fast motors (12.5 / 25 ms): thrust_max_frac 0.8 keeps enough
#:   roll/pitch authority to stop a 60 deg tilt recovery; at 0.9 it flips over.
#: The generic SE3Gains() (any other vehicle) is a slower, more forgiving set
#: (triple pole at -3, attitude at 25 rad/s, no rotor-speed feedback).
DEFAULT_GAINS: dict[str, SE3Gains] = {
    'crazyflie': SE3Gains(**_TUNED, k_motor=3.0),
    'x500': SE3Gains(**_TUNED, k_motor=2.0),
}


def default_gains(vehicle_name: str) -> SE3Gains:
    """Tuned gains for a built-in vehicle name; the generic defaults (SE3Gains())
    for any other name."""
    return DEFAULT_GAINS.get(vehicle_name, SE3Gains())


def gains_from_values(values: dict) -> SE3Gains:
    """SE3Gains from parameter values (vector gains: 1 or 3 numbers). ValueError names
    the gain and the reason."""
    kw = {}
    for name in RANGES:
        v = values[name]
        if name in VECTOR_GAINS:
            a = [float(x) for x in v]
            if len(a) not in (1, 3):
                raise ValueError(f'{name}: must have 1 or 3 values (x, y, z), got {len(a)}')
            kw[name] = a[0] if len(a) == 1 else tuple(a)
        else:
            kw[name] = float(v)
    return SE3Gains(**kw)

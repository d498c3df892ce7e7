"""Controller node (``controller_node``): the SE(3) controller in the lockstep loop.

Topics (relative to the node namespace):

* sub ``odom_ned`` (nav_msgs/Odometry, map_ned -> base_link_frd): one control step
  per message, at its integer-nanosecond stamp t_k.
* sub ``setpoint`` (trajectory_msgs/MultiDOFJointTrajectory): setpoint horizons from
  the planner (quad_ros.conversions encoding).
* pub ``motor_speeds`` (sensor_msgs/JointState rotor_0..rotor_3, velocity [rad/s]),
  header.stamp = the odometry stamp it answers (the sim advances on it).
* pub (``publish_debug``) ``attitude_setpoint`` (geometry_msgs/QuaternionStamped,
  q_ned_frd_des in 'map_ned') and ``commanded_wrench`` (geometry_msgs/WrenchStamped in
  'base_link_frd': force (0, 0, -T) [N], torque [N m]).

Setpoint for t_k: from the most recently received horizon whose time span contains
t_k; on a grid point exactly that Setpoint, between two points a linear interpolation
(vectors and scalars linearly, the attitude quaternion by normalised linear
interpolation, yaw along the shorter arc). Horizons published by the planner are
pure functions of (plan, t), so in lockstep the grid matches and no interpolation
happens.

No horizon covers t_k:

* the latest horizon ended more than ``setpoint_timeout`` sim seconds before t_k, or
  the planner is gone (no setpoint publisher) after having sent horizons: hold at
  once;
* otherwise the odometry is kept pending (only the newest) and answered as soon as a
  covering horizon arrives, for up to ``setpoint_wait_timeout`` of wall time (while
  a setpoint publisher exists) or ``startup_wait_timeout`` (before the first horizon,
  when the planner may not be discovered yet); then hold.

Hold = hover at the position and yaw of the last setpoint used (the current position
and yaw if there never was one), logged once; following resumes (logged) as soon as a
horizon covers the odometry time again. Wall time is used only for these waits.

The integrator is reset when the setpoint position jumps by more than
``integral_reset_jump_m`` between two steps and when the odometry time goes
backwards (a sim restart). Non-finite odometry or setpoints are rejected (counted,
throttled warning) and never reach the controller; rejected odometry gets no answer.
"""
from __future__ import annotations

import bisect
import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from quad_core.frames import quat_to_yaw, wrap_angle
from quad_core.types import Setpoint, TrajectorySample, VehicleState
from quad_core.vehicle import VehicleParams, load_vehicle
from quad_control.gains import RANGES, SE3Gains, default_gains
from quad_control.se3 import SE3Controller
from quad_planner.flatness import flat_to_setpoint

__all__ = ['Horizon', 'HorizonStore', 'interpolate_setpoint', 'hold_setpoint',
           'ControllerNode', 'main', 'GAIN_NAMES', 'CONTROLLER_PARAMETERS']

GAIN_NAMES = tuple(RANGES)
_VECTOR_GAINS = ('kp_pos', 'kv_pos', 'ki_pos', 'i_max_mps2', 'kR', 'kw')

#: Non-gain parameters: name -> (default, (min, max) or None, description).
CONTROLLER_PARAMETERS: dict[str, tuple] = {
    'vehicle': ('crazyflie', None, 'built-in vehicle name (crazyflie, x500) or YAML file; '
                'read-only'),
    'drag_aware': (True, None, 'cancel the predicted rotor / body drag at the current state'),
    'publish_debug': (False, None, 'publish attitude_setpoint and commanded_wrench'),
    'setpoint_wait_timeout': (1.0, (0.0, 3600.0), 'wall time to wait for a horizon covering '
                              'the odometry time while a setpoint publisher exists [s]'),
    'startup_wait_timeout': (10.0, (0.0, 3600.0), 'wall time to wait for the first horizon '
                             'ever (planner not discovered yet) [s]'),
    'setpoint_timeout': (0.1, (0.0, 3600.0), 'sim time after the end of the latest horizon '
                         'after which the setpoint is stale and the vehicle holds [s]'),
    'integral_reset_jump_m': (0.5, (0.0, 1.0e6), 'reset the integrator when the setpoint '
                              'position jumps by more than this between two steps [m] '
                              '(0 = never)'),
}


# ---------------------------------------------------------------------------
# horizon store and setpoint lookup (pure)
# ---------------------------------------------------------------------------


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
    covers the time."""

    def __init__(self, keep: int = 8):
        self._h: list[Horizon] = []
        self._keep = int(keep)
        self._seq = 0

    def __len__(self):
        return len(self._h)

    @property
    def seq(self) -> int:
        """Sequence number of the latest horizon (0 = none yet)."""
        return self._seq

    def add(self, times_ns, setpoints) -> Horizon:
        if len(times_ns) == 0 or len(times_ns) != len(setpoints):
            raise ValueError('a horizon needs as many setpoints as times, at least one')
        if any(b <= a for a, b in zip(times_ns, times_ns[1:])):
            raise ValueError('horizon times must increase strictly')
        self._seq += 1
        h = Horizon(tuple(int(t) for t in times_ns), tuple(setpoints), self._seq)
        self._h.append(h)
        del self._h[:-self._keep]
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
    """Hover at p_ned_m with heading yaw_ned_rad (flatness map of a point at rest)."""
    z = np.zeros(3)
    s = TrajectorySample(0.0, np.array(p_ned_m, dtype=float), z, z, z, z, float(yaw_ned_rad),
                         0.0, 0.0)
    return flat_to_setpoint(s, vehicle)


def gains_from_values(values: dict) -> SE3Gains:
    """SE3Gains from parameter values (vector gains: 1 or 3 numbers). ValueError names
    the gain and the reason."""
    kw = {}
    for name in GAIN_NAMES:
        v = values[name]
        if name in _VECTOR_GAINS:
            a = [float(x) for x in v]
            if len(a) not in (1, 3):
                raise ValueError(f'{name}: must have 1 or 3 values (x, y, z), got {len(a)}')
            kw[name] = a[0] if len(a) == 1 else tuple(a)
        else:
            kw[name] = float(v)
    return SE3Gains(**kw)


# ---------------------------------------------------------------------------
# ROS node
# ---------------------------------------------------------------------------

"""The setpoint of a vehicle hovering at rest (no ROS import).

The flatness map of a point at rest, in closed form: level attitude at the given
heading, zero body rates, angular acceleration and torque, collective thrust equal to
the weight, rotor speeds from the vehicle's mixer. quad_planner.flatness gives the same
(tested to 1e-9); it lives here so that the controller's hold needs no planner.
"""
from __future__ import annotations

import numpy as np

from quad_core.frames import yaw_to_quat
from quad_core.types import Setpoint, TrajectorySample
from quad_core.vehicle import VehicleParams

__all__ = ['hover_setpoint']


def hover_setpoint(p_ned_m, yaw_ned_rad: float, vehicle: VehicleParams) -> Setpoint:
    """Hover at p_ned_m [m, map_ned] with heading yaw_ned_rad [rad] (0 = North, positive
    towards East): q_ned_frd_des = yaw rotation, thrust = weight [N] along -z_FRD."""
    z = np.zeros(3)
    flat = TrajectorySample(0.0, np.array(p_ned_m, dtype=float), z, z.copy(), z.copy(),
                            z.copy(), float(yaw_ned_rad), 0.0, 0.0)
    thrust = vehicle.weight_n
    w_sq = vehicle.rotor_speeds_sq_from_wrench([thrust, 0.0, 0.0, 0.0])
    return Setpoint(flat, yaw_to_quat(yaw_ned_rad), np.zeros(3), np.zeros(3), float(thrust),
                    np.zeros(3), np.sqrt(np.maximum(w_sq, 0.0)))

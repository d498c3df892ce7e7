"""Typed, frozen value objects passed between the roles (vehicle, trajectory,
controller). Frames and units are in every field name; see quad_core.frames for
the conventions (quaternions [w, x, y, z]).

Interfaces (one per role, after RotorPy, with dataclasses instead of dicts):
  trajectory.sample(t)                 -> TrajectorySample (flat outputs)
  flatness(sample, vehicle)            -> Setpoint (flat outputs + feed-forward)
  controller.update(t, state, setpoint) -> MotorCommand
  dynamics.step(state, cmd, dt)        -> VehicleState
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VehicleState:
    """Rigid-body state of one quadrotor.

    p_ned_m: (3,) position of the centre of mass in map_ned [m].
    v_frd_mps: (3,) velocity of the centre of mass relative to map_ned, expressed
      in the body frame base_link_frd [m/s] (the child-frame twist of
      nav_msgs/Odometry; doc 001's body-frame velocity).
    q_ned_frd: (4,) attitude [w, x, y, z], rotates FRD vectors into NED.
    omega_frd_radps: (3,) body angular rate in FRD [rad/s].
    rotor_speeds_radps: (4,) rotor speeds [rad/s].
    """
    p_ned_m: np.ndarray
    v_frd_mps: np.ndarray
    q_ned_frd: np.ndarray
    omega_frd_radps: np.ndarray
    rotor_speeds_radps: np.ndarray

    @property
    def R_ned_frd(self) -> np.ndarray:
        from quad_core.frames import quat_to_dcm
        return quat_to_dcm(self.q_ned_frd)

    @property
    def v_ned_mps(self) -> np.ndarray:
        """Velocity expressed in NED [m/s]."""
        return self.R_ned_frd @ self.v_frd_mps

    @staticmethod
    def at_rest(p_ned_m=(0.0, 0.0, 0.0), yaw_rad: float = 0.0,
                rotor_speeds_radps=(0.0, 0.0, 0.0, 0.0)) -> 'VehicleState':
        """Level, at rest at p_ned_m, heading yaw_rad (0 = North, + = towards East)."""
        h = 0.5 * yaw_rad
        return VehicleState(np.array(p_ned_m, float), np.zeros(3),
                            np.array([np.cos(h), 0.0, 0.0, np.sin(h)]), np.zeros(3),
                            np.array(rotor_speeds_radps, float))


@dataclass(frozen=True)
class MotorCommand:
    """Commanded rotor speeds [rad/s], rotor_0..rotor_3 (numbering in
    quad_core.vehicle.x_layout)."""
    rotor_speeds_radps: np.ndarray


@dataclass(frozen=True)
class TrajectorySample:
    """Flat outputs at one time: position and its derivatives in NED, yaw and its
    derivatives (yaw about +z_NED, 0 = North, positive towards East)."""
    t_s: float
    p_ned_m: np.ndarray
    v_ned_mps: np.ndarray
    a_ned_mps2: np.ndarray
    j_ned_mps3: np.ndarray
    s_ned_mps4: np.ndarray
    yaw_rad: float
    yaw_rate_radps: float
    yaw_acc_radps2: float


@dataclass(frozen=True)
class Setpoint:
    """A TrajectorySample plus the differential-flatness feed-forward a controller
    needs to fly it exactly.

    q_ned_frd_des: (4,) desired attitude [w, x, y, z].
    omega_frd_des_radps: (3,) desired body rates in FRD.
    alpha_frd_des_radps2: (3,) desired angular acceleration in FRD.
    thrust_n: collective thrust (positive = up along -z_FRD) [N].
    torque_frd_nm: (3,) torque feed-forward tau = J alpha + omega x J omega [N m].
    rotor_speeds_radps: (4,) rotor speeds that realise (thrust, torque).
    """
    flat: TrajectorySample
    q_ned_frd_des: np.ndarray
    omega_frd_des_radps: np.ndarray
    alpha_frd_des_radps2: np.ndarray
    thrust_n: float
    torque_frd_nm: np.ndarray
    rotor_speeds_radps: np.ndarray

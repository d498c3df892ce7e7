"""The rotor speeds the controller assumes at each step (no ROS import).

nav_msgs/Odometry carries no rotor speeds, but the controller's drag prediction and
motor-lag compensation need them: RotorSpeedModel estimates them from the commands
sent.
"""
from __future__ import annotations

import numpy as np

from quad_core.vehicle import VehicleParams

__all__ = ['RotorSpeedModel']


class RotorSpeedModel:
    """Rotor speeds [rad/s] assumed at each control step, from the commands sent.

    nav_msgs/Odometry has no rotor speeds, but the controller's drag prediction and
    motor-lag compensation use them. Mode 'lag' runs the vehicle's first-order motor
    model on the commands (clamped to the speed limits, held between steps: the
    closed form w(t + dt) = u + (w - u) exp(-dt / tau), tau = spin-up or spin-down
    constant by the sign of u - w), which is what quad_sim does, so in the loop with
    the sim the estimate is exact once it has converged; the first step assumes the
    setpoint's feed-forward speeds. 'command': the last command; 'zero': zeros.
    """

    def __init__(self, vehicle: VehicleParams, mode: str = 'lag'):
        if mode not in ('lag', 'command', 'zero'):
            raise ValueError(f"rotor_speed_model must be lag, command or zero, got {mode!r}")
        self.mode = mode
        taus = vehicle.motor_time_constants_s
        self._tau_up, self._tau_down = float(taus[0]), float(taus[1])
        self._lo, self._hi = vehicle.rotor_speed_min_radps, vehicle.rotor_speed_max_radps
        self.reset()

    def reset(self):
        self._w = None
        self._u = None
        self._t_ns = None

    def estimate(self, t_ns: int, fallback) -> np.ndarray:
        """Speeds at t_ns; ``fallback`` before the first command."""
        if self.mode == 'zero':
            return np.zeros(4)
        if self._w is None:
            return np.array(fallback, dtype=float)
        if self.mode == 'command':
            return self._u.copy()
        dt = max(0.0, (t_ns - self._t_ns) / 1e9)
        u, w = self._u, self._w
        tau = np.where(u > w, self._tau_up, self._tau_down)
        return u + (w - u) * np.exp(-dt / tau)

    def commanded(self, t_ns: int, w_radps, u_radps):
        """Record the command u sent at t_ns when the speeds were w."""
        self._w = np.array(w_radps, dtype=float)
        self._u = np.clip(np.array(u_radps, dtype=float), self._lo, self._hi)
        self._t_ns = int(t_ns)

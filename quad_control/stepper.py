"""One control step as the controller node takes it (no ROS import), so the node and a
controller-in-the-loop replay run the same code.

:class:`ControlStepper` holds the SE3Controller, the rotor speeds it assumes
(quad_control.rotor_estimate.RotorSpeedModel: Odometry carries none) and the
integrator reset on a setpoint jump. :func:`stepper_from_parameters` builds one from
the controller node's parameter values (names and meanings: quad_control.node
CONTROLLER_PARAMETERS and quad_control.gains.RANGES), e.g. as a recording carries them.
"""
from __future__ import annotations

import numpy as np

from quad_core.types import MotorCommand, Setpoint, VehicleState
from quad_core.vehicle import VehicleParams
from quad_control.gains import gains_from_values
from quad_control.rotor_estimate import RotorSpeedModel
from quad_control.se3 import SE3Controller

__all__ = ['ControlStepper', 'stepper_from_parameters']


class ControlStepper:
    """A control step at integer-nanosecond time t_ns: the state's rotor speeds are
    replaced by the model's estimate, SE3Controller.update runs, the model is told the
    command. Following a setpoint (``follow=True``), a jump of its position by more
    than ``integral_reset_jump_m`` since the last followed one resets the integrator
    first (0 = never; :attr:`integrator_resets` counts them); holding
    (``follow=False``) does neither."""

    def __init__(self, controller: SE3Controller, rotor_model: RotorSpeedModel,
                 integral_reset_jump_m: float = 0.5):
        self.controller = controller
        self.rotor_model = rotor_model
        self.integral_reset_jump_m = float(integral_reset_jump_m)
        self.integrator_resets = 0
        self.last_setpoint: Setpoint | None = None

    def apply(self, values: dict, vehicle: VehicleParams) -> bool:
        """Take changed parameter values (the whole set, as stepper_from_parameters gets
        it) the way the node takes an accepted run-time change: gains and drag_aware
        bumplessly (integrator and feed-forward kept), a new rotor-speed model only if
        its mode changed, the jump threshold. Returns whether the gains or drag_aware
        changed. ValueError for a bad set (nothing changed then)."""
        gains = gains_from_values(values)
        drag = bool(values['drag_aware'])
        SE3Controller(vehicle, gains, drag)          # the vehicle cross-checks, first
        changed = gains != self.controller.gains or drag != self.controller.drag_aware
        if changed:
            self.controller.set_gains(gains, drag)
        mode = str(values['rotor_speed_model'])
        if mode != self.rotor_model.mode:
            self.rotor_model = RotorSpeedModel(vehicle, mode)
        self.integral_reset_jump_m = float(values['integral_reset_jump_m'])
        return changed

    def reset(self) -> None:
        """A restart of the timeline: integrator, rotor model and the last setpoint."""
        self.controller.reset()
        self.rotor_model.reset()
        self.last_setpoint = None

    def step(self, t_ns: int, state: VehicleState, sp: Setpoint,
             follow: bool = True) -> MotorCommand:
        """The command for ``state`` at t_ns towards ``sp``. ValueError from the
        controller propagates (the caller rejects the step)."""
        if follow:
            jump = self.integral_reset_jump_m
            last = self.last_setpoint
            if (jump > 0 and last is not None
                    and float(np.linalg.norm(sp.flat.p_ned_m - last.flat.p_ned_m)) > jump):
                self.controller.reset()
                self.integrator_resets += 1
            self.last_setpoint = sp
        w = self.rotor_model.estimate(t_ns, sp.rotor_speeds_radps)
        state = VehicleState(state.p_ned_m, state.v_frd_mps, state.q_ned_frd,
                             state.omega_frd_radps, w)
        cmd = self.controller.update(t_ns / 1e9, state, sp)
        self.rotor_model.commanded(t_ns, w, cmd.rotor_speeds_radps)
        return cmd


def stepper_from_parameters(values: dict, vehicle: VehicleParams) -> ControlStepper:
    """The controller node's stepper from its parameter values (every gain of
    quad_control.gains.RANGES, drag_aware, rotor_speed_model, integral_reset_jump_m).
    ValueError names a bad or missing value."""
    missing = [k for k in ('drag_aware', 'rotor_speed_model', 'integral_reset_jump_m')
               if k not in values]
    if missing:
        raise ValueError(f'controller parameters: {", ".join(missing)} missing')
    try:
        gains = gains_from_values(values)
    except KeyError as e:
        raise ValueError(f'controller parameters: gain {e.args[0]} missing') from None
    controller = SE3Controller(vehicle, gains, bool(values['drag_aware']))
    return ControlStepper(controller, RotorSpeedModel(vehicle, str(values['rotor_speed_model'])),
                          float(values['integral_reset_jump_m']))

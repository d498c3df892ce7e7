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
happens (quad_control.horizon; the rotor speeds assumed: quad_control.rotor_estimate).

No horizon covers t_k:

* the latest horizon ended more than ``setpoint_timeout_s`` sim seconds before t_k, or
  the planner is gone (no setpoint publisher) after having sent horizons: hold at
  once;
* otherwise the odometry is kept pending (only the newest) and answered as soon as a
  covering horizon arrives, for up to ``setpoint_wait_timeout_s`` of wall time (while
  a setpoint publisher exists) or ``startup_wait_timeout_s`` (before the first horizon,
  when the planner may not be discovered yet); then hold.

Hold = hover at the position and yaw of the last setpoint used (the current position
and yaw if there never was one), logged once; following resumes (logged) as soon as a
horizon covers the odometry time again. Wall time is used only for these waits.

The first answer waits, at most 0.2 s of wall time, until motor_speeds has matched every
subscription the node's graph shows (a reliable writer sends nothing to a reader it has
not matched yet: a recorder that subscribed just before the start missed the t = 0
command); a newer answer supersedes it.

The integrator is reset when the setpoint position jumps by more than
``integral_reset_jump_m`` between two steps and when the odometry timeline restarts
(a simulator restart: an out-of-line stamp confirmed by the next one,
quad_ros.timeline; a single stale or far-future stamp is rejected as 'time').
Non-finite odometry or setpoints are rejected (counted, throttled warning) and never
reach the controller; rejected odometry gets no answer.

odom_ned and setpoint are taken raw and decoded from their CDR bytes, motor_speeds is
published as bytes (quad_ros.cdr: the typed path's values, validation and bytes). A
decoded horizon makes its Setpoints when first used (conversions.HorizonSetpoints).
"""
from __future__ import annotations

import sys

import numpy as np
from geometry_msgs.msg import QuaternionStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import MultiDOFJointTrajectory

from quad_core.frames import FRAME_BASE_LINK_FRD, FRAME_MAP_NED, quat_to_yaw
from quad_core.types import Setpoint, VehicleState
from quad_core.vehicle import load_vehicle, vehicle_to_dict
from quad_control.gains import RANGES, VECTOR_GAINS, default_gains, gains_from_values
from quad_control.horizon import HorizonStore, hold_setpoint
from quad_control.se3 import SE3Controller
from quad_control.stepper import stepper_from_parameters
from quad_ros import cdr, common, conversions, params, qos
from quad_ros.node_base import QuadNode
from quad_ros.param_record import ParameterRecord, in_force_after
from quad_ros.timeline import Stamp, StampTimeline

__all__ = ['gains_from_values', 'parameter_specs', 'ControllerNode', 'main', 'GAIN_NAMES',
           'CONTROLLER_PARAMETERS']

GAIN_NAMES = tuple(RANGES)
#: Longest wall-time hold of the first answer for unmatched motor_speeds readers [s]
#: (well below the simulator's failsafe_timeout_s).
FIRST_ANSWER_MATCH_WAIT_S = 0.2
_VECTOR_GAINS = VECTOR_GAINS

#: Non-gain parameters: name -> (default, (min, max) or None, description).
CONTROLLER_PARAMETERS: dict[str, tuple] = {
    'vehicle': ('crazyflie', None, 'built-in vehicle name (crazyflie, x500) or YAML file; '
                'read-only'),
    'drag_aware': (True, None, 'cancel the predicted rotor / body drag at the current state'),
    'publish_debug': (False, None, 'publish attitude_setpoint and commanded_wrench'),
    # Shorter than dynamics_node's failsafe_timeout_s (0.5 s): with a dead planner the
    # controller must hold position before the simulator cuts the motors.
    'setpoint_wait_timeout_s': (0.3, (0.0, 3600.0), 'wall time to wait for a horizon '
                                'covering the odometry time while a setpoint publisher exists; '
                                "keep it below the simulator's failsafe_timeout_s [s]"),
    # Shorter than dynamics_node's startup_timeout_s (10 s): with no planner at all the
    # controller holds before the simulator's start-up failsafe cuts the motors (at 10 s
    # each, the failsafe came 10 ms first and the vehicle sagged 4 cm: test_standalone).
    'startup_wait_timeout_s': (5.0, (0.0, 3600.0), 'wall time to wait for the first horizon '
                               "ever (planner not discovered yet); keep it below the "
                               "simulator's startup_timeout_s [s]"),
    'setpoint_timeout_s': (0.1, (0.0, 3600.0), 'sim time after the end of the latest horizon '
                           'after which the setpoint is stale and the vehicle holds [s]'),
    'frame_prefix': ('', None, "per-vehicle frame id prefix of the debug outputs, e.g. 'uav1/' "
                     '(as the sim\'s); read-only'),
    'rotor_speed_model': ('lag', ('lag', 'command', 'zero'), 'rotor speeds the controller '
                          'assumes (Odometry carries none): lag = first-order motor model of '
                          'the vehicle driven by the commands sent, command = the last command, '
                          'zero = none (no rotor-drag prediction)'),
    'integral_reset_jump_m': (0.5, (0.0, 1.0e6), 'reset the integrator when the setpoint '
                              'position jumps by more than this between two steps [m] '
                              '(0 = never)'),
}


# ---------------------------------------------------------------------------
# ROS node
# ---------------------------------------------------------------------------

def parameter_specs(vehicle_name: str = 'crazyflie') -> list:
    """quad_ros.params.ParamSpec list of the controller; gain defaults for the vehicle
    (quad_control.gains.default_gains), ranges from quad_control.gains.RANGES (per
    component for the 3-vector gains)."""
    specs = []
    for name, (default, rng, desc) in CONTROLLER_PARAMETERS.items():
        kw = {}
        if isinstance(rng, tuple) and all(isinstance(x, str) for x in rng):
            kw['choices'] = rng
        elif rng is not None:
            kw['min'], kw['max'] = rng
        specs.append(params.ParamSpec(name, default, desc,
                                      read_only=name in ('vehicle', 'frame_prefix'), **kw))
    g = default_gains(vehicle_name).to_dict()
    for name in GAIN_NAMES:
        lo, hi, desc = RANGES[name]
        if name in _VECTOR_GAINS:
            def check(v, name=name, lo=lo, hi=hi):
                if len(v) not in (1, 3):
                    return f'{name} must have 1 or 3 values (x, y, z), got {len(v)}'
                bad = [x for x in v if not lo <= x <= hi]
                return f'{name} = {list(v)} out of range [{lo:g}, {hi:g}]' if bad else None
            specs.append(params.ParamSpec(name, [float(x) for x in g[name]],
                                          f'{desc}; 1 or 3 values, each in [{lo:g}, {hi:g}]',
                                          validator=check))
        else:
            specs.append(params.ParamSpec(name, float(g[name]), desc, min=lo, max=hi))
    return specs


class ControllerNode(QuadNode):
    """Thin ROS wrapper around SE3Controller (see module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('controller', **kwargs)
        self._values = self._declare_all()
        try:
            # cross checks: Routh-Hurwitz, > 0, attitude loop vs the vehicle's motor lag
            self.gains = gains_from_values(self._values)
            self.stepper = stepper_from_parameters(self._values, self.vehicle)
        except ValueError as e:
            raise params.StartupError(str(e)) from None
        self.controller = self.stepper.controller
        self.horizons = HorizonStore()
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._pending: tuple[int, VehicleState] | None = None
        self._pending_since_ns = 0
        self._pending_timeout_s = 0.0
        self._holding = False
        self._hold_sp: Setpoint | None = None
        self._last_t_ns: int | None = None
        self._timeline = StampTimeline()
        self._last_answer: tuple[int, bytes] | None = None   # (stamp, motor_speeds CDR)
        self._held_first: int | None = None   # steady ns since the first answer is held
        self._seq_at_last_odom = 0
        self._pending_values = None
        self.steps = 0
        self._odom_rejects = common.RejectionCounter(self.get_logger(), 'odom_ned')
        self._sp_rejects = common.RejectionCounter(self.get_logger(), 'setpoint')

        self._pub = self.create_publisher(JointState, 'motor_speeds', qos.COMMAND_QOS)
        self._pub_att = self._pub_wrench = None
        if self._values['publish_debug']:
            self._pub_att = self.create_publisher(QuaternionStamped, 'attitude_setpoint', 10)
            self._pub_wrench = self.create_publisher(WrenchStamped, 'commanded_wrench', 10)
        self.create_subscription(MultiDOFJointTrajectory, 'setpoint', self._on_setpoint,
                                 qos.SETPOINT_QOS, raw=True)
        self.create_subscription(Odometry, 'odom_ned', self._on_odom, qos.STATE_QOS, raw=True)
        # Steady (wall) clock: the only wall-time use, detecting a dead planner.
        self.create_timer(0.01, self._on_wait_timer, clock=self._steady)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        # In force from just after the latest odometry stamp taken (0 before any).
        self._param_record = ParameterRecord(
            self, now_ns=lambda: in_force_after(self._timeline.last_ns),
            extra={'vehicle_definition': vehicle_to_dict(self.vehicle)})
        self.get_logger().info(f'controller ready for {self.vehicle.name} '
                               f'(drag_aware={self.controller.drag_aware}, rotor speeds: '
                               f'{self.stepper.rotor_model.mode}); waiting for odom_ned')

    # -- parameters -----------------------------------------------------------
    def _declare_all(self) -> dict:
        v = [s for s in parameter_specs() if s.name == 'vehicle']
        name = params.declare_parameters(self, v)['vehicle']
        self.vehicle = load_vehicle(name)      # VehicleConfigError: one line, exit 2
        specs = [s for s in parameter_specs(self.vehicle.name) if s.name != 'vehicle']
        values = {'vehicle': name, **params.declare_parameters(self, specs)}
        params.warn_unknown_overrides(self)
        return values

    def _on_set_parameters(self, params) -> SetParametersResult:
        """Validate a run-time change as a whole (applied in _after_set_parameters)."""
        values = dict(self._values)
        for p in params:
            if p.name in values:
                values[p.name] = list(p.value) if p.name in _VECTOR_GAINS else p.value
        try:
            gains = gains_from_values(values)
            SE3Controller(self.vehicle, gains, bool(values['drag_aware']))   # vehicle checks
        except ValueError as e:
            self.get_logger().warning(f'parameter change refused: {e}')
            return SetParametersResult(successful=False, reason=str(e))
        self._pending_values = (values, gains)
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, params):
        if self._pending_values is None:
            return
        (values, gains), self._pending_values = self._pending_values, None
        self._values = values
        # bumpless: integrator, previous time and feed-forward are kept (ControlStepper.apply)
        if self.stepper.apply(values, self.vehicle):
            self.gains = gains
            self.get_logger().info(f'controller gains / drag_aware changed: {gains}')

    # -- setpoints ------------------------------------------------------------
    def _on_setpoint(self, msg: bytes | MultiDOFJointTrajectory):
        try:
            if isinstance(msg, bytes):            # the raw subscription
                h = cdr.decode_trajectory(msg, self.vehicle)
            else:                                 # a typed message (a caller in-process)
                h = conversions.trajectory_to_setpoints(msg, self.vehicle)
            self.horizons.add(h.times_ns, h.setpoints, now_ns=self._timeline.last_ns,
                              also_ns=self._timeline.candidate_ns)
        except conversions.MessageRejected as e:
            self._sp_rejects.reject(e.kind, str(e))
            return
        except ValueError as e:
            self._sp_rejects.reject('time', str(e))
            return
        if self._pending is not None:
            t_ns, state = self._pending
            h = self.horizons.find(t_ns)
            if h is not None:
                self._pending = None
                self._answer(t_ns, state, h.at(t_ns))

    def _all_matched(self) -> bool:
        """motor_speeds has matched every subscription this node's graph shows."""
        return self._pub.get_subscription_count() >= self.count_subscribers(self._pub.topic_name)

    def _on_wait_timer(self):
        if self._held_first is not None:
            waited = (self._steady.now().nanoseconds - self._held_first) / 1e9
            if self._all_matched() or waited >= FIRST_ANSWER_MATCH_WAIT_S:
                self._held_first = None
                self._pub.publish(self._last_answer[1])
        if self._pending is None:
            return
        waited = (self._steady.now().nanoseconds - self._pending_since_ns) / 1e9
        if waited >= self._pending_timeout_s:
            t_ns, state = self._pending
            self._pending = None
            self._answer_hold(t_ns, state, f'no setpoint covering t = {t_ns / 1e9:.3f} s after '
                                           f'waiting {waited:.2f} s (wall)')

    # -- control steps ----------------------------------------------------------
    def _on_odom(self, msg: bytes | Odometry):
        try:
            if isinstance(msg, bytes):            # the raw subscription
                t_ns, state = cdr.decode_odometry_ned(msg)
            else:
                t_ns = conversions.odometry_stamp_ns(msg)
                state = conversions.odometry_ned_to_state(msg)
        except conversions.MessageRejected as e:
            self._odom_rejects.reject(e.kind, str(e))
            return
        kind = self._timeline.classify(t_ns)
        if kind is Stamp.STRAY:
            # Out of line with the simulator's timeline: a restart only once the next
            # stamp confirms it (quad_ros.timeline); a one-off never resets the flight.
            self._odom_rejects.reject('time', self._timeline.stray_text(t_ns))
            return
        if self._last_answer is not None and t_ns == self._last_answer[0]:
            if self._held_first is None:      # (a held first answer goes out from the timer)
                self._pub.publish(self._last_answer[1])   # repeated odometry: same answer
            return
        if kind is Stamp.RESTART:
            went = 'went back' if t_ns < (self._last_t_ns or 0) else 'jumped'
            self.get_logger().warning(f'odometry time {went} to {t_ns / 1e9:.3f} s: '
                                      'controller reset')
            self.stepper.reset()
            self.horizons.drop_through(self._seq_at_last_odom)
        self._seq_at_last_odom = self.horizons.seq
        h = self.horizons.find(t_ns)
        if h is not None:
            self._pending = None
            self._answer(t_ns, state, h.at(t_ns))
            return
        if self._holding:
            self._answer_hold(t_ns, state, '')
            return
        end = self.horizons.latest_end_ns()
        timeout = self._values['setpoint_timeout_s']
        if end is not None and (t_ns - end) / 1e9 > timeout:
            self._answer_hold(t_ns, state, f'latest horizon ended at {end / 1e9:.3f} s, more than '
                                           f'setpoint_timeout_s = {timeout:g} s before '
                                           f't = {t_ns / 1e9:.3f} s')
            return
        if self.horizons.seq == 0:
            wait = self._values['startup_wait_timeout_s']
        elif self.count_publishers('setpoint') > 0:
            wait = self._values['setpoint_wait_timeout_s']
        else:
            self._answer_hold(t_ns, state, 'no setpoint publisher')
            return
        if self._pending is None:
            self._pending_since_ns = self._steady.now().nanoseconds
        self._pending = (t_ns, state)      # keep only the newest
        self._pending_timeout_s = float(wait)

    def _answer_hold(self, t_ns: int, state: VehicleState, reason: str):
        if not self._holding:
            last = self.stepper.last_setpoint
            if last is not None:
                p, yaw = last.flat.p_ned_m, last.flat.yaw_rad
            else:
                p, yaw = state.p_ned_m, quat_to_yaw(state.q_ned_frd)
            self._hold_sp = hold_setpoint(p, yaw, self.vehicle)
            self._holding = True
            self.get_logger().warning(f'setpoint stale ({reason}): holding p_ned = '
                                      f'{np.round(p, 3).tolist()} m, yaw {yaw:.3f} rad')
        self._step(t_ns, state, self._hold_sp, follow=False)

    def _answer(self, t_ns: int, state: VehicleState, sp: Setpoint):
        if self._holding:
            self._holding = False
            self.get_logger().info(f'fresh setpoints at t = {t_ns / 1e9:.3f} s: following again')
        self._step(t_ns, state, sp)

    def _step(self, t_ns: int, state: VehicleState, sp: Setpoint, follow: bool = True):
        resets = self.stepper.integrator_resets
        try:
            cmd = self.stepper.step(t_ns, state, sp, follow)
        except ValueError as e:
            self._odom_rejects.reject('step', f'control step at t = {t_ns / 1e9:.3f} s: {e}')
            return
        finally:
            if self.stepper.integrator_resets != resets:
                self.get_logger().info('setpoint jumped: integrator reset')
        self._last_t_ns = t_ns
        msg = cdr.motor_speeds_bytes(t_ns, cmd.rotor_speeds_radps)
        self._last_answer = (t_ns, msg)
        self.steps += 1
        if self.steps == 1 and not self._all_matched():
            # The first answer waits (at most FIRST_ANSWER_MATCH_WAIT_S) until the writer has
            # matched every motor_speeds subscription the graph shows: a reliable volatile
            # writer sends nothing to a reader it has not matched yet, and a recorder that
            # subscribed just before the start lost the t = 0 command (seen in CI).
            self._held_first = self._steady.now().nanoseconds
        else:
            self._held_first = None          # a newer answer supersedes a held first one
            self._pub.publish(msg)
        if self._pub_att is not None:
            out = self.controller.last_output
            stamp = conversions.ns_to_time(t_ns)
            a = QuaternionStamped()
            a.header.stamp = stamp
            a.header.frame_id = conversions.frame_id(FRAME_MAP_NED, self._values['frame_prefix'])
            w, x, y, z = (float(c) for c in out.q_ned_frd_des)
            a.quaternion.w, a.quaternion.x, a.quaternion.y, a.quaternion.z = w, x, y, z
            self._pub_att.publish(a)
            wr = WrenchStamped()
            wr.header.stamp = stamp
            wr.header.frame_id = conversions.frame_id(FRAME_BASE_LINK_FRD,
                                                      self._values['frame_prefix'])
            wr.wrench.force.z = -float(out.thrust_n)
            tx, ty, tz = (float(c) for c in out.torque_frd_nm)
            wr.wrench.torque.x, wr.wrench.torque.y, wr.wrench.torque.z = tx, ty, tz
            self._pub_wrench.publish(wr)


def main(args=None):
    """Entry point ``controller_node``."""
    return common.run_node(ControllerNode, args, prog='controller_node', description=__doc__,
                           specs=parameter_specs())


if __name__ == '__main__':
    sys.exit(main())

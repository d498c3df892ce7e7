"""Planner node (``planner_node``): trajectory from parameters, setpoint horizons on the
control grid, the whole plan as a latched nav_msgs/Path, replanning to goal poses.

Topics (names relative to the node namespace):

* sub ``odom_ned`` (nav_msgs/Odometry, map_ned -> base_link_frd): current state and
  the time base (its integer-nanosecond header stamps, sim time in lockstep).
* sub ``goal_pose`` (geometry_msgs/PoseStamped, frame 'map' = ENU or 'map_ned', a
  frame prefix such as 'uav1/map' allowed): replan a minimum-snap path to the goal.
* pub ``setpoint`` (trajectory_msgs/MultiDOFJointTrajectory): a horizon of full
  Setpoints (quad_ros.conversions encoding) at t_i = t_start + i * horizon_dt_s.
* pub ``planned_path`` (nav_msgs/Path, frame 'map' ENU, transient-local depth 1).

Lockstep protocol (planner side):

* The plan's time origin is the stamp of the first odom_ned message after start-up;
  the setpoint for a time t is ``flat_to_setpoint(trajectory.sample((t - t0) / 1e9))``
  of the plan in force at t (see PlanSchedule), a pure function of (plans, their
  origins, t), so overlapping horizons agree bit for bit and a lockstep run is
  deterministic.
* The first horizon starts at t0; a new one is published whenever an odom_ned stamp
  reaches the middle of the last one, starting at the grid time at or before that
  stamp (grid: t0 + k * horizon_dt_s). Setpoints are cached per grid time, so the
  overlapping half is not recomputed.
* An odom_ned stamp equal to the previous one (the simulator re-sends a state that
  got no answer: to a new subscriber, and every 0.2 s while waiting) publishes a
  horizon from the grid time at or before it again (the same values), so a
  controller that started after the horizon covering that time was sent is served
  at once instead of after its startup_wait_timeout_s. At most once per 0.1 s of wall
  time (the simulator re-sends every 0.2 s; a re-publish costs ~13 ms, so a flood of
  repeated states must not starve the loop) -- the only use of wall time.
* A new plan (goal_pose, or a parameter change at run time) takes over at the END of
  the furthest horizon published so far (a controller may have used any setpoint up
  to there: it answers odom_ned from the horizons it holds, without waiting for the
  planner, which sees the same odom_ned but may lag, and processes none while it
  computes the new plan), from the
  current plan's reference state at that time (position, velocity, acceleration,
  jerk, yaw and its rates: continuous, see PlanSchedule); first a full horizon of
  the current plan from the latest odometry is published (so the controller has
  setpoints while the new plan is computed: a goal takes effect up to horizon_s
  later), then the new plan's first horizon, from the switch time. Every setpoint
  ever published stays valid: overlapping horizons are bit-identical. The header
  stamp of a horizon is the origin of the latest plan started at its first point,
  planned_path's that of the new plan (the switch time).

Start-up: every parameter is validated (descriptor ranges, frames, array shapes,
cross checks), the vehicle loaded and the trajectory built and checked for
feasibility (quad_planner.feasibility) and against the geofence; any failure is one
line on stderr and exit status 2. At the first odometry the plan is rebuilt from the
actual start state (an approach segment is prepended when the vehicle is not at the
shape's start) and checked again; if that fails the node logs the reason and holds
the start position instead.

Run-time parameter changes are validated the same way; a change that is invalid or
gives an infeasible plan is refused with the reason (the old plan continues); an
accepted one replans from the current reference (as a goal does, above; horizon_dt_s
and horizon_s apply from the switch on). ``vehicle`` is read-only.

odom_ned is taken raw: every message is validated from its CDR bytes (rejections
counted as for the typed path), the state decoded only when a plan starts from it;
horizons are published as CDR bytes (quad_ros.cdr: the bytes of the typed message).
"""
from __future__ import annotations

import sys

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from trajectory_msgs.msg import MultiDOFJointTrajectory

from quad_core.frames import (FRAME_MAP, FRAME_MAP_NED, enu_to_ned, ned_to_enu,
                              quat_enu_flu_to_ned_frd, quat_ned_frd_to_enu_flu, quat_to_yaw,
                              yaw_to_quat)
from quad_core.types import TrajectorySample, VehicleState
from quad_core.vehicle import load_vehicle, vehicle_to_dict
from quad_planner.planning import (PARAMETERS, Plan, PlanSchedule, build_plan, check_nominal,
                                   check_plan, ned_default, plan_from_goal, rest_sample,
                                   settings_from_values)
from quad_planner.trajectories import Hover, Trajectory
from quad_ros import cdr, common, conversions, params, qos
from quad_ros.node_base import QuadNode
from quad_ros.param_record import ParameterRecord, in_force_after
from quad_ros.timeline import Stamp, StampTimeline

__all__ = ['goal_from_pose', 'parameter_specs', 'PlannerNode', 'main']

_REPUBLISH_MIN_INTERVAL_NS = 100_000_000   # wall time between re-publishes (repeated odom)


# ---------------------------------------------------------------------------
# ROS node
# ---------------------------------------------------------------------------

def _frame_of(frame_id: str) -> str | None:
    """'map' / 'map_ned' from a frame id, allowing a prefix ('uav1/map', '/map')."""
    base = frame_id.strip().strip('/').split('/')[-1]
    return base if base in (FRAME_MAP, FRAME_MAP_NED) else None


def goal_from_pose(msg: PoseStamped) -> tuple[np.ndarray, float]:
    """(p_ned_m, yaw_ned_rad) of a goal PoseStamped in 'map' (ENU, q_enu_flu) or
    'map_ned' (NED, q_ned_frd). Raises conversions.MessageRejected (a ValueError) with
    kind 'frame' (unknown frame), 'non_finite' or 'quaternion' (not unit)."""
    frame = _frame_of(msg.header.frame_id)
    if frame is None:
        raise conversions.MessageRejected(
            'frame', f"unknown frame {msg.header.frame_id!r} (expected 'map' (ENU) or "
                     "'map_ned', optionally with a prefix)")
    pp, qq = msg.pose.position, msg.pose.orientation
    p = np.array([pp.x, pp.y, pp.z], dtype=float)
    q = np.array([qq.w, qq.x, qq.y, qq.z], dtype=float)
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
        raise conversions.MessageRejected(
            'non_finite', f'non-finite goal: position {p.tolist()}, quaternion [w,x,y,z] '
                          f'{q.tolist()}')
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > 1e-3:
        raise conversions.MessageRejected(
            'quaternion', f'goal orientation is not a unit quaternion (norm {n:.6g})')
    q = q / n
    if frame == FRAME_MAP:
        p, q = enu_to_ned(p), quat_enu_flu_to_ned_frd(q)
    return p, quat_to_yaw(q)


#: Planner parameters whose default is an empty double array (declared by type:
#: quad_ros.params.ParamSpec type='double_array').
EMPTY_ARRAYS = ('waypoint_yaws_rad', 'segment_times_s')


def parameter_specs(input_frame: str = 'ned') -> list:
    """quad_ros.params.ParamSpec list of the planner (defaults in ``input_frame``)."""
    specs = []
    for name, (_, rng, desc) in PARAMETERS.items():
        if name in EMPTY_ARRAYS:
            specs.append(params.ParamSpec(name, [], desc, type='double_array'))
            continue
        d = ned_default(name, input_frame)
        kw = {}
        if isinstance(d, tuple):
            d = [float(x) for x in d]
            n = 3 if rng == 'vec3' else None
            kw['validator'] = ((lambda v, name=name: None if len(v) == 3 else
                                f'{name} must have 3 values [x, y, z], got {len(v)}') if n else
                               (lambda v, name=name: None if len(v) % 3 == 0 and len(v) else
                                f'{name} must be a non-empty multiple of 3 values, got {len(v)}'))
        elif isinstance(rng, tuple) and all(isinstance(x, str) for x in rng):
            kw['choices'] = rng
        elif isinstance(rng, tuple):
            kw['min'], kw['max'] = rng
        specs.append(params.ParamSpec(name, d, desc, read_only=name in ('vehicle', 'frame_prefix'),
                                      **kw))
    return specs


class PlannerNode(QuadNode):
    """Thin ROS wrapper around the planning functions above (see module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('planner', **kwargs)
        self._values = self._declare_all()
        try:
            self.settings = settings_from_values(self._values)
            self.vehicle = load_vehicle(self._values['vehicle'])
            self._check_nominal(self.settings)
        except ValueError as e:            # PlanError, FeasibilityError, VehicleConfigError
            raise params.StartupError(str(e)) from None
        self.schedule: PlanSchedule | None = None
        self._pending_plan = None
        self._last_t_ns: int | None = None
        self._timeline = StampTimeline()
        self._last_horizon: tuple[int, int] | None = None   # latest published (start, end) ns
        self._sent_end_ns: int | None = None   # furthest horizon end published (this run)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._republished_ns: int | None = None   # steady time of the last re-publish
        self._rejects = common.RejectionCounter(self.get_logger(), 'odom_ned')
        self._goal_rejects = common.RejectionCounter(self.get_logger(), 'goal_pose')

        self._pub_sp = self.create_publisher(MultiDOFJointTrajectory, 'setpoint',
                                             qos.SETPOINT_QOS)
        self._pub_path = self.create_publisher(Path, 'planned_path', qos.PLAN_QOS)
        self.create_subscription(Odometry, 'odom_ned', self._on_odom, qos.STATE_QOS, raw=True)
        self.create_subscription(PoseStamped, 'goal_pose', self._on_goal, 10)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        # In force from just after the latest odometry stamp taken (0 before any).
        self._param_record = ParameterRecord(
            self, now_ns=lambda: in_force_after(self._last_t_ns),
            extra={'vehicle_definition': vehicle_to_dict(self.vehicle)})
        self.get_logger().info(
            f'planner ready: {self.settings.trajectory} for {self.vehicle.name}, horizon '
            f'{self.settings.horizon_points} x {self.settings.horizon_dt_ns / 1e6:g} ms; '
            'waiting for odom_ned')

    # -- parameters -----------------------------------------------------------
    def _declare_all(self) -> dict:
        spec_frame = [s for s in parameter_specs() if s.name == 'input_frame']
        frame = params.declare_parameters(self, spec_frame)['input_frame']
        specs = [s for s in parameter_specs(frame) if s.name != 'input_frame']
        values = {'input_frame': frame, **params.declare_parameters(self, specs)}
        for name in EMPTY_ARRAYS:
            values[name] = list(values[name])
        params.warn_unknown_overrides(self)
        return values

    def _check_nominal(self, s):
        return check_nominal(s, self.vehicle)

    def _on_set_parameters(self, params) -> SetParametersResult:
        """Validate a run-time change as a whole and build the new plan (installed in
        _after_set_parameters once rclpy has accepted the values)."""
        values = dict(self._values)
        for p in params:
            if p.name in values:
                v = p.value
                values[p.name] = [] if v is None else (v if isinstance(v, (str, bool, int, float))
                                                       else list(v))
        self._pending_plan = None
        try:
            s = settings_from_values(values)
            if self.schedule is not None and self._last_t_ns is not None:
                t_r, start = self._takeover()
                self._pending_plan = (check_plan(build_plan(s, start, exact_start=True), s,
                                                 self.vehicle), t_r)
            else:
                self._check_nominal(s)
        except ValueError as e:        # PlanError, FeasibilityError are ValueErrors
            self.get_logger().warning(f'parameter change refused: {e}')
            return SetParametersResult(successful=False, reason=str(e))
        self._pending_values = (values, s)
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, params):
        if getattr(self, '_pending_values', None) is None:
            return
        (self._values, self.settings), self._pending_values = self._pending_values, None
        if self._pending_plan is not None:
            tr, t_r = self._pending_plan
            self._pending_plan = None
            self.get_logger().info(f'parameters changed: replanning {self.settings.trajectory} '
                                   f'from t = {t_r / 1e9:.3f} s')
            self._install(tr, t_r)

    # -- plans and horizons -------------------------------------------------
    def _install(self, trajectory: Trajectory, origin_ns: int, first: bool = False):
        """Fly ``trajectory`` from origin_ns: the only plan (``first``: start-up, sim
        restart) or taking over from the current one there (see PlanSchedule)."""
        s = self.settings
        plan = Plan(trajectory, origin_ns, self.vehicle, s.drag, s.horizon_dt_ns)
        if first or self.schedule is None:
            self.schedule = PlanSchedule(plan)
            self._sent_end_ns = None
        else:
            self.schedule.append(plan)
        self._publish_path()
        self._publish_horizon(origin_ns)

    def _start_plan(self, t_ns: int, state: VehicleState):
        yaw = quat_to_yaw(state.q_ned_frd)
        start = rest_sample(state.p_ned_m, yaw, state.v_ned_mps)
        try:
            tr = check_plan(build_plan(self.settings, start), self.settings, self.vehicle)
            self.get_logger().info(
                f'plan {self.settings.trajectory} starts at t = {t_ns / 1e9:.3f} s from p_ned = '
                f'{np.round(state.p_ned_m, 3).tolist()} m (duration {tr.duration_s:.3f} s)')
        except ValueError as e:
            self.get_logger().error(f'cannot fly {self.settings.trajectory} from the start state: '
                                    f'{e}; holding position instead')
            tr = Hover(state.p_ned_m, yaw)
        self._install(tr, t_ns, first=True)

    def _takeover(self) -> tuple[int, TrajectorySample]:
        """(switch time [ns], reference state there) for a new plan. First a full
        horizon of the current plans from the latest odometry, so the controller is not
        starved during a (possibly long) planning computation (the values are those
        already sent); the switch is the end of the furthest horizon published, so no
        setpoint a controller may already have used changes."""
        self._publish_horizon(self.schedule.grid_floor(self._last_t_ns))
        t_r = self._sent_end_ns
        return t_r, self.schedule.sample(t_r)

    def _publish_horizon(self, t_start_ns: int):
        s = self.settings
        times, sps = self.schedule.horizon(t_start_ns, s.horizon_points)
        o = self.schedule.stamp_ns(t_start_ns)
        self._pub_sp.publish(cdr.setpoints_to_trajectory_bytes(
            sps, o, [t - o for t in times], frame_prefix=self._values['frame_prefix']))
        self._last_horizon = (times[0], times[-1])
        self._sent_end_ns = times[-1] if self._sent_end_ns is None else max(self._sent_end_ns,
                                                                            times[-1])

    def _publish_path(self):
        plan = self.schedule.latest
        msg = Path()
        msg.header.frame_id = conversions.frame_id(FRAME_MAP, self._values['frame_prefix'])
        msg.header.stamp = conversions.ns_to_time(plan.origin_ns)
        for t in plan.path_times_s(self.settings.path_dt_s):
            smp = plan.trajectory.sample(float(t))
            ps = PoseStamped()
            ps.header.frame_id = msg.header.frame_id
            ps.header.stamp = conversions.ns_to_time(plan.origin_ns + int(round(t * 1e9)))
            x, y, z = ned_to_enu(smp.p_ned_m)
            ps.pose.position.x, ps.pose.position.y, ps.pose.position.z = x, y, z
            w, qx, qy, qz = quat_ned_frd_to_enu_flu(yaw_to_quat(smp.yaw_rad))
            o = ps.pose.orientation
            o.w, o.x, o.y, o.z = w, qx, qy, qz
            msg.poses.append(ps)
        self._pub_path.publish(msg)

    # -- callbacks ------------------------------------------------------------
    def _on_odom(self, msg: bytes | Odometry):
        try:
            if isinstance(msg, bytes):      # the raw subscription: validate, state later
                t_ns, state = cdr.decode_odometry_ned(msg, state=False)
            else:                           # a typed message (a caller in-process)
                t_ns = conversions.odometry_stamp_ns(msg)
                state = conversions.odometry_ned_to_state(msg)
        except conversions.MessageRejected as e:
            self._rejects.reject(e.kind, str(e))
            return
        kind = self._timeline.classify(t_ns)
        if kind is Stamp.STRAY:
            # Out of line with the simulator's timeline: a restart only once the next
            # stamp confirms it (quad_ros.timeline); a one-off never restarts the plan.
            self._rejects.reject('time', self._timeline.stray_text(t_ns))
            return
        if self.schedule is None or kind is Stamp.RESTART:
            if self.schedule is not None:
                went = 'went back' if t_ns < (self._last_t_ns or 0) else 'jumped'
                self.get_logger().warning(f'odometry time {went} to {t_ns / 1e9:.3f} s: '
                                          'restarting the plan')
            self._last_t_ns = t_ns
            if state is None:               # validated above: decodes
                state = cdr.decode_odometry_ned(msg)[1]
            self._start_plan(t_ns, state)
            return
        if t_ns == self._last_t_ns:
            # re-sent state: someone (a controller that started late) may lack its horizon
            now = self._steady.now().nanoseconds
            if (self._republished_ns is None
                    or now - self._republished_ns >= _REPUBLISH_MIN_INTERVAL_NS):
                self._republished_ns = now
                self._publish_horizon(self.schedule.grid_floor(t_ns))
            return
        self._last_t_ns = t_ns
        start, end = self._last_horizon
        if t_ns >= start + (end - start) // 2:
            t_start = self.schedule.grid_floor(t_ns)
            self.schedule.forget_before(t_start)     # horizons never start earlier again
            self._publish_horizon(t_start)

    def _on_goal(self, msg: PoseStamped):
        # Rejections are counted per kind and logged at most once per kind per period
        # (RejectionCounter), like every other input: a flood of bad goals must not
        # flood the log. The current plan always continues.
        try:
            p, yaw = goal_from_pose(msg)
        except conversions.MessageRejected as e:
            self._goal_rejects.reject(e.kind, f'the current plan continues: {e}')
            return
        if self.schedule is None:
            self._goal_rejects.reject('no_state', 'the current plan continues: no odometry '
                                      'yet, the current state is unknown')
            return
        if not self.settings.inside_geofence(p):
            self._goal_rejects.reject(
                'range', f'the current plan continues: goal p_ned = '
                         f'{np.round(p, 3).tolist()} m is outside the geofence '
                         f'{self.settings.geofence_min_ned_m.tolist()} .. '
                         f'{self.settings.geofence_max_ned_m.tolist()} (map_ned)')
            return
        try:
            t_r, start = self._takeover()
            tr = plan_from_goal(self.settings, self.vehicle, start, p, yaw)
        except ValueError as e:
            self._goal_rejects.reject('infeasible', f'the current plan continues: {e}')
            return
        self.get_logger().info(f'new goal p_ned = {np.round(p, 3).tolist()} m, yaw {yaw:.3f} rad: '
                               f'replanned from t = {t_r / 1e9:.3f} s ({tr.duration_s:.3f} s)')
        self._install(tr, t_r)


def main(args=None):
    """Entry point ``planner_node``."""
    return common.run_node(PlannerNode, args, prog='planner_node', description=__doc__,
                           specs=parameter_specs())


if __name__ == '__main__':
    sys.exit(main())

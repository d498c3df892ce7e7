"""Planning without ROS: the planner's parameters and settings, building and checking
plans (shape, approach, goal), and the schedule of plans that horizons are cut from.

The planner node (quad_planner.node) declares PARAMETERS, validates them with
settings_from_values, and serves horizons of a PlanSchedule; everything here is
importable and testable without rclpy. Positions are map_ned [m], times integer ns on the
odometry clock, yaw the NED heading [rad] (0 = North, positive towards East).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quad_core.frames import enu_to_ned, wrap_angle, yaw_enu_to_ned
from quad_core.types import Setpoint, TrajectorySample
from quad_core.vehicle import VehicleParams
from quad_planner.feasibility import FeasibilityError, FeasibilityLimits, ensure_feasible
from quad_planner.flatness import flat_to_setpoint, flat_to_setpoints
from quad_planner.minsnap import MinSnapTrajectory, solve_min_derivative
from quad_planner.trajectories import (Circle, Figure8, Helix, Hover, Line, TakeoffLand,
                                       Trajectory, TrajectorySequence, YawMode)

__all__ = ['TRAJECTORY_TYPES', 'YAW_MODES', 'INPUT_FRAMES', 'PARAMETERS', 'PlanError',
           'PlannerSettings', 'ned_default', 'settings_from_values', 'rest_sample',
           'build_plan', 'check_plan', 'check_nominal', 'plan_from_goal', 'Plan',
           'PlanSchedule']


TRAJECTORY_TYPES = ('hover', 'takeoff_land', 'waypoints', 'circle', 'figure8', 'helix', 'line')
YAW_MODES = ('fixed', 'follow_velocity', 'spin')
INPUT_FRAMES = ('ned', 'enu')

# Default positions in map_ned; converted to ENU numbers when input_frame is 'enu', so
# the defaults mean the same place in both frames.
_DEFAULT_CENTER_NED = (0.0, 0.0, -1.0)
_DEFAULT_LINE_END_NED = (2.0, 0.0, -1.0)
_DEFAULT_WAYPOINTS_NED = (1.0, 0.0, -1.0, 1.0, 1.0, -1.0, 0.0, 1.0, -1.0, 0.0, 0.0, -1.0)
_DEFAULT_FENCE_MIN_NED = (-100.0, -100.0, -100.0)
_DEFAULT_FENCE_MAX_NED = (100.0, 100.0, 0.5)   # z_ned <= 0.5 m: the ground plane z = 0 and a margin

#: Parameter table: name -> (default, (min, max) or choices or None, description).
#: Positions are in the frame named by ``input_frame`` unless the name says otherwise.
#: Defaults of the frame-dependent arrays are given in NED here (converted for 'enu').
PARAMETERS: dict[str, tuple] = {
    'vehicle': ('crazyflie', None, 'built-in vehicle name (crazyflie, x500) or YAML file '
                '(same as the sim); read-only'),
    'trajectory': ('hover', TRAJECTORY_TYPES, 'trajectory type'),
    'input_frame': ('ned', INPUT_FRAMES, "frame of center_m, line_end_m, waypoints_m, geofence and "
                    "yaw parameters: 'ned' (map_ned) or 'enu' (map, REP-103)"),
    'center_m': (_DEFAULT_CENTER_NED, 'vec3', 'hover point; centre of circle / figure8 / helix; '
               'start of line [m] (input_frame)'),
    'radius_m': (1.0, (0.01, 1000.0), 'circle / helix radius, figure8 x amplitude (y amplitude '
                 'radius/2) [m]'),
    'speed_mps': (1.0, (0.01, 100.0), 'circle / helix / figure8 rate: phase rate = speed / radius '
                  '(the circle speed) [m/s]'),
    'height_m': (1.0, (0.01, 1000.0), 'takeoff_land: climb height above the start position [m]'),
    'hover_s': (2.0, (0.0, 1.0e6), 'takeoff_land: hover time at the top [s]'),
    'climb_rate_mps': (0.2, (-100.0, 100.0), 'helix: climb rate (negative descends) [m/s]'),
    'duration_s': (0.0, (0.0, 1.0e7), 'hover / circle / figure8 / helix duration [s]; 0 = endless '
                   '(finite shapes then hold their end point)'),
    'ramp_s': (2.0, (0.0, 600.0), 'circle / figure8 / helix / spin: smooth ramp of the phase rate '
               'from and to rest [s]'),
    'line_end_m': (_DEFAULT_LINE_END_NED, 'vec3', 'line: end point [m] (input_frame)'),
    'waypoints_m': (_DEFAULT_WAYPOINTS_NED, 'vec3list', 'waypoints: flat list x1, y1, z1, x2, '
                  '... [m] (input_frame); the path starts at the current position'),
    'waypoint_yaws_rad': ((), 'list', 'waypoints: optional yaw per waypoint [rad] (input_frame '
                          'heading); empty = yaw_mode'),
    # Issue 18: a user can fly exactly the timing another tool planned.
    'segment_times_s': ((), 'list', 'waypoints: explicit duration of each segment [s], one per '
                        'waypoint (the first from the start position); flown as given, no '
                        'stretching; empty = allocated from v_max_mps and a_max_mps2'),
    'yaw_mode': ('fixed', YAW_MODES, 'yaw reference: fixed (yaw_rad), follow_velocity (heading of '
                 'the velocity + yaw_rad), spin (yaw_rad + yaw_rate_radps t)'),
    'yaw_rad': (0.0, (-2.0 * math.pi, 2.0 * math.pi), "fixed yaw / offset / initial yaw [rad] "
                "(ned: 0 = North, + towards East; enu: 0 = East, + towards North)"),
    'yaw_rate_radps': (0.0, (-20.0, 20.0), 'spin rate [rad/s] (sign per input_frame heading)'),
    'v_max_mps': (2.0, (0.01, 100.0), 'speed limit: min-snap time allocation and feasibility '
                  '[m/s]'),
    'a_max_mps2': (3.0, (0.01, 100.0), 'acceleration limit: min-snap time allocation and '
                   'feasibility [m/s^2]'),
    'tilt_max_rad': (0.785, (0.01, 1.5), 'feasibility: largest tilt of the reference attitude '
                     '[rad]'),
    'body_rate_max_radps': (10.0, (0.01, 100.0), 'feasibility: largest |body rate| of the '
                            'reference [rad/s]'),
    'yaw_rate_max_radps': (1.0, (0.01, 20.0), 'yaw rate used to time approach / goal yaw turns '
                           '[rad/s]'),
    'rotor_speed_headroom': (0.1, (0.0, 0.49), 'feasibility: fraction of the rotor speed range '
                             'kept free at both ends for feedback [-]'),
    'slow_down_if_infeasible': (False, None, 'time-scale an infeasible plan (up to 10x slower) '
                                'instead of refusing it'),
    # Default on (issue 17): the simulator has rotor drag and the controller cancels it, so a
    # drag-free reference leaves out exactly the tilt drag needs (default figure-8: 1.2 deg
    # RMS attitude "error" that was no tracking fault; 1.5e-6 rad with it, position RMS
    # 0.47 mm -> 1.7 um). Cost, bench_cores 2026-12-25: 7.3 us per setpoint in the 250-point
    # batch with drag, 6.6 us without.
    'drag': (True, None, 'use the rotor-drag flatness map for the feed-forward (the attitude, '
             'rates and thrust the vehicle with rotor drag needs; false: a drag-free reference)'),
    'horizon_dt_s': (0.002, (1.0e-4, 0.1), 'setpoint horizon spacing [s] (sim control period)'),
    'horizon_s': (0.5, (0.01, 10.0), 'setpoint horizon length [s]'),
    'path_dt_s': (0.05, (0.001, 10.0), 'nav_msgs/Path sample spacing [s]'),
    'approach_tolerance_m': (0.05, (0.0, 100.0), 'distance from the shape start above which an '
                             'approach segment is prepended [m]'),
    'geofence_min_m': (_DEFAULT_FENCE_MIN_NED, 'vec3', 'geofence box lower corner [m] (input_frame)'),
    'geofence_max_m': (_DEFAULT_FENCE_MAX_NED, 'vec3', 'geofence box upper corner [m] (input_frame)'),
    'frame_prefix': ('', None, "per-vehicle frame id prefix of the published frames, e.g. "
                     "'uav1/' (as the sim's); read-only"),
}

#: Parameters whose default depends on input_frame (position vectors / lists).
_FRAME_DEPENDENT = ('center_m', 'line_end_m', 'waypoints_m', 'geofence_min_m', 'geofence_max_m')

_APPROACH_V_TOL_MPS = 0.05
_APPROACH_YAW_TOL_RAD = 0.05
_GEOFENCE_DT_S = 0.01
_FEASIBILITY_DT_S = 0.005
_LIMIT_SLACK = 1.01    # min-snap time refinement meets v/a limits to ~0.5 %


class PlanError(ValueError):
    """A plan cannot be built or breaks a limit / the geofence (one line)."""


def ned_default(name: str, input_frame: str):
    """Default value of a parameter in the given input frame (position arrays converted)."""
    d = PARAMETERS[name][0]
    if name in ('geofence_min_m', 'geofence_max_m') and input_frame == 'enu':
        # corners of the same box: the ENU lower corner is the elementwise minimum
        c = np.array([enu_to_ned(PARAMETERS[k][0]) for k in ('geofence_min_m', 'geofence_max_m')])
        return tuple(float(x) for x in (c.min(axis=0) if name == 'geofence_min_m'
                                        else c.max(axis=0)))
    if name in _FRAME_DEPENDENT and input_frame == 'enu':
        a = np.asarray(d, dtype=float).reshape(-1, 3)
        return tuple(float(x) for x in np.array([enu_to_ned(r) for r in a]).ravel())
    return d


@dataclass(frozen=True)
class PlannerSettings:
    """Validated planner parameters, positions converted to map_ned [m], yaw to the
    NED heading convention [rad]."""
    trajectory: str
    input_frame: str
    center_ned_m: np.ndarray
    radius_m: float
    speed_mps: float
    height_m: float
    hover_s: float
    climb_rate_mps: float
    duration_s: float             # inf = endless
    ramp_s: float
    line_end_ned_m: np.ndarray
    waypoints_ned_m: np.ndarray   # (N, 3)
    waypoint_yaws_ned_rad: np.ndarray | None
    segment_times_s: np.ndarray | None   # (N,) one per waypoint, None = allocated
    yaw_mode: str
    yaw_ned_rad: float
    yaw_rate_ned_radps: float
    v_max_mps: float
    a_max_mps2: float
    tilt_max_rad: float
    body_rate_max_radps: float
    yaw_rate_max_radps: float
    rotor_speed_headroom: float
    slow_down_if_infeasible: bool
    drag: bool
    horizon_dt_ns: int
    horizon_points: int
    path_dt_s: float
    approach_tolerance_m: float
    geofence_min_ned_m: np.ndarray
    geofence_max_ned_m: np.ndarray

    @property
    def yaw(self) -> YawMode:
        return YawMode(self.yaw_mode, yaw0_rad=self.yaw_ned_rad,
                       rate_radps=self.yaw_rate_ned_radps)

    @property
    def limits(self) -> FeasibilityLimits:
        return FeasibilityLimits(rotor_speed_headroom=self.rotor_speed_headroom,
                                 tilt_max_rad=self.tilt_max_rad,
                                 body_rate_max_radps=self.body_rate_max_radps,
                                 speed_max_mps=self.v_max_mps * _LIMIT_SLACK,
                                 acc_max_mps2=self.a_max_mps2 * _LIMIT_SLACK)

    def inside_geofence(self, p_ned_m) -> bool:
        p = np.asarray(p_ned_m, dtype=float)
        return bool(np.all(p >= self.geofence_min_ned_m) and np.all(p <= self.geofence_max_ned_m))


def _vec3(name, v) -> np.ndarray:
    a = np.asarray(v, dtype=float).ravel()
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f'{name}: must be 3 finite numbers [x, y, z], got {list(a)}')
    return a


def _to_ned(frame: str, p) -> np.ndarray:
    return enu_to_ned(p) if frame == 'enu' else np.asarray(p, dtype=float)


def _yaw_to_ned(frame: str, yaw: float) -> float:
    return yaw_enu_to_ned(yaw) if frame == 'enu' else wrap_angle(yaw)


def settings_from_values(values: dict) -> PlannerSettings:
    """PlannerSettings from a mapping name -> value (every name of PARAMETERS).
    Raises ValueError('<name>: <reason>') for the first bad value."""
    for name, (_, rng, _) in PARAMETERS.items():
        v = values[name]
        if isinstance(rng, tuple) and len(rng) == 2 and all(isinstance(x, float) for x in rng):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f'{name}: must be a finite number, got {v!r}')
            if not rng[0] <= v <= rng[1]:
                raise ValueError(f'{name}: {v!r} out of range [{rng[0]:g}, {rng[1]:g}]')
        elif isinstance(rng, tuple) and all(isinstance(x, str) for x in rng):
            if v not in rng:
                raise ValueError(f"{name}: must be one of {', '.join(rng)}, got {v!r}")
    fr = values['input_frame']
    center = _to_ned(fr, _vec3('center_m', values['center_m']))
    line_end = _to_ned(fr, _vec3('line_end_m', values['line_end_m']))
    wp = np.asarray(values['waypoints_m'], dtype=float).ravel()
    if wp.size == 0 or wp.size % 3 or not np.all(np.isfinite(wp)):
        raise ValueError(f'waypoints_m: must be a non-empty flat list x1, y1, z1, x2, ... of finite '
                         f'numbers (a multiple of 3), got {wp.size} values')
    wp = np.array([_to_ned(fr, r) for r in wp.reshape(-1, 3)])
    yaws = np.asarray(values['waypoint_yaws_rad'] or [], dtype=float).ravel()
    if yaws.size and (yaws.size != len(wp) or not np.all(np.isfinite(yaws))):
        raise ValueError(f'waypoint_yaws_rad: must be empty or one finite yaw per waypoint '
                         f'({len(wp)}), got {yaws.size}')
    yaws_ned = np.array([_yaw_to_ned(fr, y) for y in yaws]) if yaws.size else None
    seg = np.asarray(values['segment_times_s'] or [], dtype=float).ravel()
    if seg.size and (seg.size != len(wp) or not np.all(np.isfinite(seg)) or np.any(seg <= 0)):
        raise ValueError(f'segment_times_s: must be empty or one positive finite duration per '
                         f'waypoint ({len(wp)}), got {seg.tolist()}')
    g0 = _to_ned(fr, _vec3('geofence_min_m', values['geofence_min_m']))
    g1 = _to_ned(fr, _vec3('geofence_max_m', values['geofence_max_m']))
    gmin, gmax = np.minimum(g0, g1), np.maximum(g0, g1)
    raw0 = _vec3('geofence_min_m', values['geofence_min_m'])
    raw1 = _vec3('geofence_max_m', values['geofence_max_m'])
    if np.any(raw0 >= raw1):
        raise ValueError('geofence_min_m: must be below geofence_max_m on every axis, got '
                         f'{raw0.tolist()} and {raw1.tolist()}')
    dur = float(values['duration_s'])
    dur = math.inf if dur == 0.0 else dur
    ramp = float(values['ramp_s'])
    if math.isfinite(dur) and values['trajectory'] in ('circle', 'figure8', 'helix') \
            and dur < 2.0 * ramp:
        raise ValueError(f'duration_s: {dur:g} s must be 0 (endless) or at least 2 * ramp_s '
                         f'= {2 * ramp:g} s')
    dt = float(values['horizon_dt_s'])
    dt_ns = int(round(dt * 1e9))
    n = int(round(float(values['horizon_s']) / dt)) + 1
    if n < 3:
        raise ValueError(f'horizon_s: must cover at least 2 horizon_dt_s ({2 * dt:g} s)')
    yaw_rate = float(values['yaw_rate_radps'])
    s = PlannerSettings(
        trajectory=values['trajectory'], input_frame=fr, center_ned_m=center,
        radius_m=float(values['radius_m']), speed_mps=float(values['speed_mps']),
        height_m=float(values['height_m']), hover_s=float(values['hover_s']),
        climb_rate_mps=float(values['climb_rate_mps']), duration_s=dur, ramp_s=ramp,
        line_end_ned_m=line_end, waypoints_ned_m=wp, waypoint_yaws_ned_rad=yaws_ned,
        segment_times_s=seg if seg.size else None,
        yaw_mode=values['yaw_mode'], yaw_ned_rad=_yaw_to_ned(fr, float(values['yaw_rad'])),
        yaw_rate_ned_radps=-yaw_rate if fr == 'enu' else yaw_rate,
        v_max_mps=float(values['v_max_mps']), a_max_mps2=float(values['a_max_mps2']),
        tilt_max_rad=float(values['tilt_max_rad']),
        body_rate_max_radps=float(values['body_rate_max_radps']),
        yaw_rate_max_radps=float(values['yaw_rate_max_radps']),
        rotor_speed_headroom=float(values['rotor_speed_headroom']),
        slow_down_if_infeasible=bool(values['slow_down_if_infeasible']),
        drag=bool(values['drag']), horizon_dt_ns=dt_ns, horizon_points=n,
        path_dt_s=float(values['path_dt_s']),
        approach_tolerance_m=float(values['approach_tolerance_m']),
        geofence_min_ned_m=gmin, geofence_max_ned_m=gmax)
    return s


# ---------------------------------------------------------------------------
# building and checking plans (pure)
# ---------------------------------------------------------------------------


def rest_sample(p_ned_m, yaw_ned_rad: float = 0.0, v_ned_mps=(0.0, 0.0, 0.0)) -> TrajectorySample:
    """Flat outputs of a vehicle at p_ned_m moving with v_ned_mps, zero higher derivatives."""
    z = np.zeros(3)
    return TrajectorySample(0.0, np.array(p_ned_m, dtype=float), np.array(v_ned_mps, dtype=float),
                            z, z, z, float(yaw_ned_rad), 0.0, 0.0)


def _shape(s: PlannerSettings, start: TrajectorySample) -> tuple[Trajectory, bool]:
    """The configured shape, and whether it already starts at ``start`` (so no
    approach segment is needed)."""
    t, yaw = s.trajectory, s.yaw
    kw = dict(ramp_s=s.ramp_s, duration_s=s.duration_s, yaw=yaw)
    if t == 'hover':
        return Hover(s.center_ned_m, yaw, duration_s=s.duration_s,
                     ramp_s=s.ramp_s if s.yaw_mode == 'spin' else 0.0), False
    if t == 'circle':
        return Circle(s.center_ned_m, s.radius_m, speed_mps=s.speed_mps, **kw), False
    if t == 'figure8':
        return Figure8(s.center_ned_m, s.radius_m, 0.5 * s.radius_m, s.speed_mps / s.radius_m,
                       **kw), False
    if t == 'helix':
        return Helix(s.center_ned_m, s.radius_m, s.speed_mps / s.radius_m, s.climb_rate_mps,
                     **kw), False
    if t == 'line':
        return Line(s.center_ned_m, s.line_end_ned_m, v_max_mps=s.v_max_mps,
                    a_max_mps2=s.a_max_mps2, yaw=yaw), False
    if t == 'takeoff_land':
        return TakeoffLand(start.p_ned_m, s.height_m, s.hover_s, v_max_mps=s.v_max_mps,
                           a_max_mps2=s.a_max_mps2, yaw_rad=s.yaw_ned_rad), False
    if t == 'waypoints':
        W = s.waypoints_ned_m
        yaws = s.waypoint_yaws_ned_rad
        times = s.segment_times_s
        if np.linalg.norm(W[0] - start.p_ned_m) < 1e-3:      # first waypoint = start: skip it
            W = W[1:]
            yaws = None if yaws is None else yaws[1:]
            times = None if times is None else times[1:]
        if len(W) == 0:
            return Hover(start.p_ned_m, start.yaw_rad), True
        yaw_arg = yaws if yaws is not None else (
            np.full(len(W), s.yaw_ned_rad) if s.yaw_mode == 'fixed' else yaw)
        tr = MinSnapTrajectory.replan_from(start, W, segment_times_s=times,
                                           v_max_mps=s.v_max_mps, a_max_mps2=s.a_max_mps2,
                                           yaw=yaw_arg)
        if times is not None:             # the user's timing, exactly (the checks still apply)
            return tr, True
        return _slow_enough_for_yaw(tr, start.yaw_rad, yaws if yaws is not None else
                                    ([s.yaw_ned_rad] if s.yaw_mode == 'fixed' else []), s), True
    raise ValueError(f'trajectory: unknown type {t!r}')


def _yaw_time_s(dyaw: float, s: PlannerSettings) -> float:
    # A rest-to-rest minimum-jerk turn peaks at 1.875 * dyaw / T.
    return 1.875 * abs(dyaw) / s.yaw_rate_max_radps


def _slow_enough_for_yaw(tr: MinSnapTrajectory, yaw0: float, yaws, s: PlannerSettings):
    """Stretch a min-snap trajectory so its first yaw turn stays within yaw_rate_max."""
    if len(yaws) == 0:
        return tr
    d = abs(wrap_angle(float(yaws[0]) - yaw0))
    t_need = _yaw_time_s(d, s)
    first = float(tr.segment_times_s[0])
    if t_need > first:
        tr = tr.time_scaled(t_need / first)
    return tr


def _moving(x: TrajectorySample) -> bool:
    return max(float(np.linalg.norm(v)) for v in (x.v_ned_mps, x.a_ned_mps2, x.j_ned_mps3)) > 1e-6


def _peaks(tr: MinSnapTrajectory) -> tuple[float, float]:
    t = np.linspace(0.0, tr.duration_s, 60 * len(tr.segment_times_s) + 1)
    return (float(np.max(np.linalg.norm(tr.poly.derivative_array(t, 1), axis=1))),
            float(np.max(np.linalg.norm(tr.poly.derivative_array(t, 2), axis=1))))


def _stop(start: TrajectorySample, s: PlannerSettings) -> MinSnapTrajectory:
    """Minimum-snap segment from a moving reference state (p, v, a, j, yaw rates) to
    rest at its natural stopping point: the end position minimising the snap cost
    for the segment time (the cost is quadratic in it, per axis; found from three
    solves of quad_planner.minsnap.solve_min_derivative). The time starts at
    2 |v| / a_max and grows until the peaks meet v_max and a_max.

    (Pinning the start acceleration and jerk on a long segment to a fixed far point
    makes a 7th-order polynomial swing out, more so the longer it gets; braking
    first and then a rest-to-rest approach avoids that.)"""
    p0 = start.p_ned_m
    d0 = np.array([start.v_ned_mps, start.a_ned_mps2, start.j_ned_mps3])
    T = max(0.3, 2.0 * float(np.linalg.norm(start.v_ned_mps)) / s.a_max_mps2)
    tr = None
    for _ in range(25):
        h = 1.0 + float(np.linalg.norm(start.v_ned_mps)) * T
        end = np.empty(3)
        for ax in range(3):
            c = [solve_min_derivative(np.array([[0.0], [e]]), [T], 4, d0[:, ax:ax + 1]).cost(4)
                 for e in (0.0, h, 2.0 * h)]
            A = (c[2] - 2.0 * c[1] + c[0]) / (2.0 * h * h)
            B = (c[1] - c[0]) / h - A * h
            end[ax] = p0[ax] - B / (2.0 * A)
        yaw_end = start.yaw_rad + 0.5 * start.yaw_rate_radps * T
        tr = MinSnapTrajectory(np.array([p0, end]), [T], start_vel_ned_mps=d0[0],
                               start_acc_ned_mps2=d0[1], start_jerk_ned_mps3=d0[2],
                               yaw=[start.yaw_rad, yaw_end],
                               start_yaw_rate_radps=start.yaw_rate_radps,
                               start_yaw_acc_radps2=start.yaw_acc_radps2)
        v, a = _peaks(tr)
        if v <= s.v_max_mps * 1.001 and a <= s.a_max_mps2 * 1.001:
            break
        T *= 1.25
    return tr


def _approach(start: TrajectorySample, end: TrajectorySample, s: PlannerSettings) -> Trajectory:
    """Minimum-snap path from the reference state ``start`` to ``end`` (matching its
    position, velocity, acceleration and jerk), within v_max / a_max, the yaw turned
    within yaw_rate_max. A moving start brakes to rest first (:func:`_stop`)."""
    if _moving(start):
        brake = _stop(start, s)
        rest = brake.sample(brake.duration_s)
        return TrajectorySequence([brake, _approach(rest_sample(rest.p_ned_m, rest.yaw_rad),
                                                    end, s)])
    d = float(np.linalg.norm(end.p_ned_m - start.p_ned_m))
    dyaw = wrap_angle(end.yaw_rad - start.yaw_rad)
    # long distances: split along the straight line (keeps the path straight)
    seg_m = max(2.0 * s.v_max_mps ** 2 / s.a_max_mps2, 1.0)
    n = max(1, int(math.ceil(d / seg_m)))
    u = np.linspace(0.0, 1.0, n + 1)
    W = start.p_ned_m[None, :] + u[:, None] * (end.p_ned_m - start.p_ned_m)[None, :]
    yaws = list(start.yaw_rad + u * dyaw)
    common = dict(end_vel_ned_mps=end.v_ned_mps, end_acc_ned_mps2=end.a_ned_mps2,
                  end_jerk_ned_mps3=end.j_ned_mps3, yaw=yaws)
    T_need = max(_yaw_time_s(dyaw, s), 2.0 * float(np.linalg.norm(end.v_ned_mps)) / s.a_max_mps2)
    if d > 1e-3:
        tr = MinSnapTrajectory(W, v_max_mps=s.v_max_mps, a_max_mps2=s.a_max_mps2, **common)
        if tr.duration_s < T_need:
            tr = tr.time_scaled(T_need / tr.duration_s)
    else:
        # no distance to allocate time from: timed by the yaw turn / velocity change
        tr = MinSnapTrajectory(W[[0, -1]], [max(T_need, 0.5)],
                               **dict(common, yaw=[yaws[0], yaws[-1]]))
    for _ in range(10):      # refinement is approximate when the end is not at rest
        v, a = _peaks(tr)
        k = max(v / s.v_max_mps, math.sqrt(a / s.a_max_mps2))
        if k <= 1.0:
            break
        tr = tr.time_scaled(1.01 * k)
    return tr


def build_plan(s: PlannerSettings, start: TrajectorySample,
               exact_start: bool = False) -> Trajectory:
    """The configured trajectory flown from the reference state ``start`` (NED): the
    shape, with a minimum-snap approach segment first when ``start`` is not at the
    shape's start (position within approach_tolerance_m, velocity within 0.05 m/s,
    yaw within 0.05 rad). ``exact_start`` (a replan from a reference state, which
    must continue without a jump): no tolerance, the shape is flown directly only if
    it starts at ``start`` in p, v, a, j and yaw (1e-9). Not yet checked (see
    :func:`check_plan`)."""
    shape, starts_here = _shape(s, start)
    if starts_here:
        return shape
    _check_geofence(shape, s)       # before building an approach to a shape outside it
    s0 = shape.sample(0.0)
    if exact_start:
        same = (all(np.max(np.abs(getattr(s0, n) - getattr(start, n))) <= 1e-9
                    for n in ('p_ned_m', 'v_ned_mps', 'a_ned_mps2', 'j_ned_mps3'))
                and abs(wrap_angle(s0.yaw_rad - start.yaw_rad)) <= 1e-9
                and abs(s0.yaw_rate_radps - start.yaw_rate_radps) <= 1e-9
                and abs(s0.yaw_acc_radps2 - start.yaw_acc_radps2) <= 1e-9)
    else:
        same = (np.linalg.norm(s0.p_ned_m - start.p_ned_m) <= s.approach_tolerance_m
                and np.linalg.norm(s0.v_ned_mps - start.v_ned_mps) <= _APPROACH_V_TOL_MPS
                and abs(wrap_angle(s0.yaw_rad - start.yaw_rad)) <= _APPROACH_YAW_TOL_RAD
                and np.linalg.norm(start.a_ned_mps2) <= 1e-6)
    if same:
        return shape
    return TrajectorySequence([_approach(start, s0, s), shape])


def _horizon_of(tr: Trajectory) -> float:
    return float(tr.check_horizon_s)


def check_plan(tr: Trajectory, s: PlannerSettings, vehicle: VehicleParams) -> Trajectory:
    """Feasibility (quad_planner.feasibility, the settings' limits; slowed down if
    slow_down_if_infeasible) and geofence check of a plan. Returns the (possibly
    time-scaled) plan; raises PlanError naming the limit and where."""
    _check_geofence(tr, s)
    H = _horizon_of(tr)
    # Long plans: at most ~1500 samples (the check costs one flatness map per sample).
    dt = max(_FEASIBILITY_DT_S, H / 1500.0)
    try:
        tr = ensure_feasible(tr, vehicle, s.limits, slow_down=s.slow_down_if_infeasible,
                             drag=s.drag, dt_s=dt)
    except FeasibilityError as e:
        raise PlanError(str(e)) from None
    return tr


def _positions(tr: Trajectory, times_s: np.ndarray) -> np.ndarray:
    """(n, 3) positions of a trajectory at times_s (vectorised for min-snap parts)."""
    if isinstance(tr, MinSnapTrajectory):
        return tr.poly.derivative_array(times_s, 0)
    if isinstance(tr, TrajectorySequence):
        out = np.empty((len(times_s), 3))
        idx = np.clip(np.searchsorted(tr.starts_s, times_s, side='right') - 1, 0,
                      len(tr.parts) - 1)
        for i, part in enumerate(tr.parts):
            m = idx == i
            if np.any(m):
                out[m] = _positions(part, times_s[m] - tr.starts_s[i])
        return out
    return np.array([tr.sample(float(t)).p_ned_m for t in times_s])


def _check_geofence(tr: Trajectory, s: PlannerSettings):
    H = _horizon_of(tr)
    n = max(2, min(20000, int(math.ceil(H / _GEOFENCE_DT_S)) + 1))
    times = np.linspace(0.0, H, n)
    P = _positions(tr, times)
    bad = np.any(P < s.geofence_min_ned_m, axis=1) | np.any(P > s.geofence_max_ned_m, axis=1)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise PlanError(f'geofence: plan leaves the box {s.geofence_min_ned_m.tolist()} .. '
                        f'{s.geofence_max_ned_m.tolist()} (map_ned) at t = {times[i]:.3f} s, '
                        f'p_ned = {np.round(P[i], 3).tolist()} m')


def plan_from_goal(s: PlannerSettings, vehicle: VehicleParams, start: TrajectorySample,
                   goal_ned_m, goal_yaw_ned_rad: float) -> Trajectory:
    """Rest-at-goal minimum-snap path from the reference state ``start`` to the goal
    (NED, yaw), checked. Raises PlanError."""
    g = np.asarray(goal_ned_m, dtype=float)
    if not s.inside_geofence(g):
        raise PlanError(f'goal p_ned = {np.round(g, 3).tolist()} m is outside the geofence '
                        f'{s.geofence_min_ned_m.tolist()} .. {s.geofence_max_ned_m.tolist()} '
                        '(map_ned)')
    yaw_goal = start.yaw_rad + wrap_angle(goal_yaw_ned_rad - start.yaw_rad)
    end = rest_sample(g, yaw_goal)
    tr = _approach(start, end, s)
    return check_plan(tr, s, vehicle)


class Plan:
    """A trajectory started at ``origin_ns`` (integer ns on the odometry clock).

    ``setpoint(t_ns)`` = flat_to_setpoint(trajectory.sample((t_ns - origin_ns) / 1e9)):
    a pure function of (plan, t); cached per time (the horizons overlap)."""

    def __init__(self, trajectory: Trajectory, origin_ns: int, vehicle: VehicleParams,
                 drag: bool = False, dt_ns: int = 2_000_000):
        self.trajectory = trajectory
        self.origin_ns = int(origin_ns)
        self.vehicle = vehicle
        self.drag = bool(drag)
        self.dt_ns = int(dt_ns)
        self._cache: dict[int, Setpoint] = {}

    def t_s(self, t_ns: int) -> float:
        return (int(t_ns) - self.origin_ns) / 1e9

    def sample(self, t_ns: int) -> TrajectorySample:
        return self.trajectory.sample(self.t_s(t_ns))

    def setpoint(self, t_ns: int) -> Setpoint:
        sp = self._cache.get(t_ns)
        if sp is None:
            sp = flat_to_setpoint(self.sample(t_ns), self.vehicle, self.drag)
            self._cache[t_ns] = sp
        return sp

    def grid_floor(self, t_ns: int) -> int:
        """Latest grid time origin + k dt <= t_ns (k >= 0)."""
        k = max(0, (int(t_ns) - self.origin_ns) // self.dt_ns)
        return self.origin_ns + k * self.dt_ns

    def setpoints(self, times_ns) -> list[Setpoint]:
        """Setpoints at the given times (cached)."""
        # One batched flatness call for the times not cached yet: batch rows are
        # bit-identical to flat_to_setpoint, so horizons stay deterministic.
        missing = [t for t in times_ns if t not in self._cache]
        if missing:
            self._cache.update(zip(missing, flat_to_setpoints(
                [self.sample(t) for t in missing], self.vehicle, self.drag)))
        return [self._cache[t] for t in times_ns]

    def forget_before(self, t_ns: int):
        """Drop cache entries before t_ns."""
        for k in [k for k in self._cache if k < t_ns]:
            del self._cache[k]

    def horizon(self, t_start_ns: int, n: int) -> tuple[list[int], list[Setpoint]]:
        """Grid times t_start + i dt (i < n) and their setpoints; drops cache entries
        before t_start."""
        times = [t_start_ns + i * self.dt_ns for i in range(n)]
        sps = self.setpoints(times)
        self.forget_before(t_start_ns)
        return times, sps

    def path_times_s(self, dt_s: float, max_poses: int = 20000) -> np.ndarray:
        """Sample times [s from origin] for drawing the whole plan (one period of
        endless shapes after their ramp)."""
        H = _horizon_of(self.trajectory)
        n = min(max_poses - 1, max(1, int(math.ceil(H / dt_s))))
        return np.linspace(0.0, H, n + 1)


class PlanSchedule:
    """Plans taking over from one another: plan i (origin o_i, o_i < o_(i+1)) is in
    force on (o_i, o_(i+1)], the first one also at and before its origin, the last one
    from its origin on.

    The planner starts a new plan at the end of the last horizon it has published,
    from the plan in force's full reference state there (p, v, a, j, yaw and its
    rates), so every setpoint already sent stays valid and the switch is continuous
    in those. The setpoint *at* a switch time is still the old plan's (the new plan
    starts from the same flat state, so only snap-dependent terms could differ), which
    keeps overlapping horizons bit-identical.

    The setpoint at t is a pure function of (plans, origins); times are integer ns on
    each plan's grid (o_i + k dt_i; o_(i+1) is on plan i's grid, being a horizon end)."""

    def __init__(self, first: Plan):
        self.plans: list[Plan] = [first]

    @property
    def latest(self) -> Plan:
        return self.plans[-1]

    def append(self, plan: Plan):
        if plan.origin_ns <= self.latest.origin_ns:
            raise ValueError(f'a new plan must start after the latest one '
                             f'({self.latest.origin_ns} ns), got {plan.origin_ns} ns')
        self.plans.append(plan)

    def _in_force(self, t_ns: int) -> int:
        """Index of the plan in force at t_ns (the last one with origin < t_ns)."""
        i = len(self.plans) - 1
        while i > 0 and self.plans[i].origin_ns >= t_ns:
            i -= 1
        return i

    def _started(self, t_ns: int) -> Plan:
        """The last plan with origin <= t_ns (the first one before all origins): its
        grid continues after t_ns."""
        i = len(self.plans) - 1
        while i > 0 and self.plans[i].origin_ns > t_ns:
            i -= 1
        return self.plans[i]

    def sample(self, t_ns: int) -> TrajectorySample:
        """Flat outputs of the plan in force at t_ns (time since that plan's origin)."""
        return self.plans[self._in_force(t_ns)].sample(t_ns)

    def setpoint(self, t_ns: int) -> Setpoint:
        return self.plans[self._in_force(t_ns)].setpoint(t_ns)

    def grid_floor(self, t_ns: int) -> int:
        """Latest grid time <= t_ns (the first plan's origin before it)."""
        return self._started(t_ns).grid_floor(t_ns)

    def stamp_ns(self, t_ns: int) -> int:
        """Header stamp of a horizon starting at t_ns: the origin of the latest plan
        started by then (offsets from it are >= 0)."""
        return self._started(t_ns).origin_ns

    def horizon(self, t_start_ns: int, n: int) -> tuple[list[int], list[Setpoint]]:
        """n grid times from t_start_ns (a grid time) and their setpoints; the spacing is
        that of the plan whose grid continues at each time."""
        times = [int(t_start_ns)]
        for _ in range(n - 1):
            times.append(times[-1] + self._started(times[-1]).dt_ns)
        idx = [self._in_force(t) for t in times]
        out: list[Setpoint | None] = [None] * n
        for i in sorted(set(idx)):
            sel = [k for k in range(n) if idx[k] == i]
            for k, sp in zip(sel, self.plans[i].setpoints([times[k] for k in sel])):
                out[k] = sp
        return times, out

    def forget_before(self, t_ns: int):
        """No horizon will start before t_ns: drop the plans no longer in force then
        and cached setpoints before it."""
        while len(self.plans) > 1 and self.plans[1].origin_ns < t_ns:
            del self.plans[0]
        for p in self.plans:
            p.forget_before(t_ns)


def check_nominal(s: PlannerSettings, vehicle: VehicleParams) -> Trajectory:
    """Start-up check of the configured trajectory from its own start (at rest); the real
    start state is only known at the first odometry. Raises PlanError / FeasibilityError."""
    if s.trajectory == 'waypoints':
        yaw0 = (s.waypoint_yaws_ned_rad[0] if s.waypoint_yaws_ned_rad is not None
                else s.yaw_ned_rad)
        start = rest_sample(s.waypoints_ned_m[0], yaw0)
    elif s.trajectory == 'takeoff_land':
        start = rest_sample([s.center_ned_m[0], s.center_ned_m[1], 0.0], s.yaw_ned_rad)
    else:
        start = _shape(s, rest_sample(s.center_ned_m))[0].sample(0.0)
    return check_plan(build_plan(s, start), s, vehicle)

"""Simulator node (``dynamics_node``): a thin ROS shell over quad_sim.dynamics.

Topics (relative names, so one namespace = one vehicle; frame ids optionally
prefixed with the ``frame_prefix`` parameter, e.g. ``uav1/``; several vehicles in one
node: world mode below):

* pub ``/clock`` (rosgraph_msgs/Clock, absolute): sim time, once per control step.
  The simulator is the clock source: it never uses sim time itself
  (``use_sim_time:=true`` is refused); every stamp is its own integer-nanosecond
  sim time t_k = k * control period.
* pub ``odom_ned`` (nav_msgs/Odometry map_ned -> base_link_frd), ``odom``
  (map -> base_link, ENU/FLU), ``imu`` (sensor_msgs/Imu, FLU base_link: body rates
  and specific force, optional seeded white noise and constant bias), every
  control step; ``gps`` (sensor_msgs/NavSatFix from the geodetic home, at
  ``gps_rate_hz`` of sim time).
* sub ``/quad_flight/recorder_progress`` (std_msgs/Header, lockstep): recorders' progress.
* sub ``motor_speeds`` (sensor_msgs/JointState rotor_0..rotor_3 [rad/s],
  header.stamp = the state stamp the command was computed from). NaN/inf, wrong
  sizes or names and negative speeds are rejected (counted, throttled warning).
* service ``reset`` (std_srvs/Trigger): back to the initial state. Sim time is not
  reset (it must stay monotonic for /clock users): in lockstep the reset state is
  published at the next control step t_{k+1}.

QoS: quad_ros.qos (state streams reliable keep-last 1000, commands reliable
keep-last 10, /clock reliable keep-last 1000). The per-step messages (odom_ned, odom,
imu, /clock) are published as CDR bytes (quad_ros.cdr: the bytes of the typed messages
quad_ros.conversions builds) and motor_speeds is taken raw and decoded from its bytes
(the same validation); gps is published typed (at most gps_rate_hz).

Modes (``mode``, read-only)
---------------------------
* ``lockstep`` (default): publish state k (stamp t_k), then advance only when the
  command with stamp == t_k arrives: the sim integrates the control period
  (physics_rate / control_rate RK4 substeps) with it and publishes state k+1 at
  once, so it runs as fast as the graph allows and a run is deterministic.
  Commands with other stamps are ignored (older: counted as stale; newer:
  rejected as 'future_stamp').
  - Nobody commanding (no motor_speeds publisher ever seen): the sim waits, says
    so once, and costs nothing but a 20 Hz wall-clock watchdog.
  - The state is re-sent (same message, same stamp) when a new odom_ned subscriber
    or motor_speeds publisher appears while waiting, and every 0.2 s of waiting, so
    a late-joining controller cannot miss it.
  - Recorders (``wait_for_recorders``, default on): a recorder reports the latest
    /clock it has taken on ``/quad_flight/recorder_progress``; the sim does not publish
    a state more than ``recorder_max_lead_steps`` steps ahead of the slowest recorder,
    so a recorder starved of CPU delays the flight (the command is held) instead of
    overrunning its queues and losing messages. A recorder that holds the sim for
    ``recorder_timeout_s`` of wall time without reporting (killed, hung) is forgotten,
    with a warning, until it reports again (quad_ros.recorder_gate). Failsafe stepping
    waits for recorders too; realtime mode cannot.
  - Failsafe (logged once per episode): the expected command did not arrive within
    ``failsafe_timeout_s`` of wall time (``startup_timeout_s`` until the first
    command was accepted, so a stack still starting up is not cut off), or the
    command publisher disappeared. Wall time is used here only, to detect a dead
    peer. The sim then steps on by itself with the failsafe command at
    ``real_time_factor`` x real time, and resynchronises (logged) as soon as a
    command answers the latest state (a restarted controller answers the latest
    state it gets).
* ``realtime``: publishes the state at t=0 and waits (re-sending it like the
  lockstep watchdog does) for the first valid command; from then on it steps on a
  wall-clock timer at ``real_time_factor`` x real time, applying the latest valid
  command whatever its stamp; a command older than ``failsafe_timeout_s`` (wall
  time) gives the failsafe command.
Failsafe command (``failsafe_mode``): ``zero`` = motors off; ``idle`` = all
rotors at ``failsafe_idle_speed_radps`` (0 = the vehicle's rotor_speed_min).

Start gate and end (both modes)
-------------------------------
* ``paused`` (bool, run-time): while true the sim publishes nothing (not even the
  state at t=0 when it starts paused), ignores motor_speeds, and its watchdog is
  idle (no re-sends, no failsafe; a failsafe or realtime step timer is stopped).
  On the change to false it publishes the state t_k at once (only odom_ned again if
  t_k was already published: a re-sent state is the same message) and restarts its
  wait timers (a realtime command held counts as received then). A launcher starts
  the sim paused and unpauses it (set_parameters) once the graph is complete, so
  observers such as a recorder get everything from t=0. With ``start_subscribers``
  ('<topic>=<count>', set with the unpause) the first state also waits, at most
  ``startup_timeout_s``, until this node itself sees and has matched that many
  subscriptions of each topic: the launcher's view of the graph is not the sim's.
* ``max_sim_time_s`` (0 = none, run-time): after publishing the first state with
  t_k >= it, the sim stops stepping (idle as when paused; logged once) but stays
  alive, so a run ends at an exact sim time while slow subscribers drain their
  queues. Raising it again resumes (as an unpause does).
* ``reset`` while halted changes the state and publishes it on resuming.

World mode (``vehicles``, read-only)
------------------------------------
``vehicles`` empty (default): one vehicle, the topics above relative to the node
namespace. ``vehicles: [uav1, uav2, ...]``: ONE node simulates all of them in one
world (one quad_sim.dynamics.QuadDynamics each: own crash flag, own gust field with
seed ``gust_seed + i``, own IMU/GPS noise stream seeded ``[noise_seed, i]``). Per
vehicle v it publishes ``<v>/odom_ned``, ``<v>/odom``, ``<v>/imu``, ``<v>/gps``
(relative: ``/uav1/odom_ned`` for a node at the root) with frame ids prefixed
``<v>/`` (REP-105; ``frame_prefix`` must then be empty) and subscribes
``<v>/motor_speeds``; it owns the single ``/clock``. Start positions:
``initial_positions_ned_m`` = [x1, y1, z1, x2, ...] (3 N values, NED [m]); empty =
every vehicle at initial_{x,y,z}_ned_m. ``reset`` resets every vehicle.
* lockstep: state t_k of every vehicle is published, and the world advances only
  when every vehicle's command for t_k is in; per vehicle as in single mode, a
  vehicle whose controller does not answer within its timeout (or whose
  motor_speeds publisher disappeared) gets the failsafe command from then on, the
  others keep flying in lockstep; a command answering the latest state, or any
  state published during its failsafe (its controller is back, only behind the
  others, who step the world on at once), ends that vehicle's failsafe: the world
  waits for its answers again. Only when every vehicle is in failsafe does the world step by
  itself at ``real_time_factor``. Before any motor_speeds publisher is seen the world
  waits (said once); after that a vehicle whose controller was never seen gets
  ``startup_timeout_s``. Re-sends go to the vehicles still owing an answer.
* realtime: waits for the first command of any vehicle, then every vehicle steps on
  the common timer with its own latest command (failsafe per vehicle).

Start: at rest at (initial_{x,y,z}_ned_m, initial_yaw_rad); rotors at the hover
speed when airborne (z < 0), else stopped.
"""
from __future__ import annotations

import math
import re
import sys
import time
from dataclasses import dataclass, replace

import numpy as np

from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu, JointState, NavSatFix
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from quad_core.frames import ned_frd_to_enu_flu_unchecked
from quad_core.geodesy import GeoPoint, ned_to_geodetic
from quad_core.types import VehicleState
from quad_core.vehicle import VehicleParams, load_vehicle
from quad_ros import cdr
from quad_ros import conversions as conv
from quad_ros.common import (ParamSpec, RejectionCounter, StartupError, declare_parameters,
                             run_node, warn_unknown_overrides)
from quad_ros.qos import CLOCK_PUB_QOS, COMMAND_QOS, PROGRESS_QOS, STATE_DEPTH, STATE_QOS
from quad_ros.recorder_gate import FINISHED_SEC, PROGRESS_EVERY, PROGRESS_TOPIC, RecorderGate
from quad_sim.dynamics import DynamicsConfig, GustConfig, QuadDynamics, state_to_array

__all__ = ['PARAMETERS', 'SimSettings', 'settings_from_values', 'vehicle_settings',
           'DynamicsNode', 'main']

_NS = 1_000_000_000
_NO_END_NS = 2 ** 63 - 1        # max_sim_time_s = 0: no end
WATCHDOG_PERIOD_S = 0.05
RESEND_PERIOD_S = 0.2


def _vec3(name):
    def check(v):
        if len(v) != 3:
            return f'{name} must have 3 entries [x, y, z], got {len(v)}'
        return None
    return check


_VEHICLE_NAME = re.compile(r'[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*')


def _vehicle_names(v):
    for n in v:
        if not _VEHICLE_NAME.fullmatch(n):
            return (f'vehicles: {n!r} is not a valid ROS name (letters, digits, _, not '
                    'starting with a digit; parts separated by /)')
    if len(set(v)) != len(v):
        return f'vehicles must be unique, got {list(v)}'
    return None


def parse_start_subscribers(v) -> tuple:
    """start_subscribers entries '<absolute topic>=<count>' -> ((topic, count), ...);
    ValueError naming a bad entry."""
    out = []
    for e in v:
        topic, sep, n = e.rpartition('=')
        if not sep or not topic.startswith('/') or not n.isdigit():
            raise ValueError(f"start_subscribers: {e!r} must be '<absolute topic>=<count>', "
                             "e.g. '/clock=2'")
        out.append((topic, int(n)))
    return tuple(out)


def _start_subscribers(v):
    try:
        parse_start_subscribers(v)
    except ValueError as e:
        return str(e)
    return None


def _nonneg_vec3(name):
    def check(v):
        if len(v) != 3:
            return f'{name} must have 3 entries [x, y, z], got {len(v)}'
        if any(x < 0 for x in v):
            return f'{name} entries must be >= 0, got {list(v)}'
        return None
    return check


PARAMETERS = (
    ParamSpec('mode', 'lockstep', 'lockstep: advance only on the command answering the '
              'latest state; realtime: step on a wall-clock timer',
              choices=('lockstep', 'realtime'),
              read_only=True),
    ParamSpec('physics_rate_hz', 1000, 'RK4 integration rate [Hz]; 1e9 / rate must be an '
              'integer number of nanoseconds', min=10, max=100000, read_only=True),
    ParamSpec('control_rate_hz', 500, 'state publication / command rate [Hz]; must divide '
              'physics_rate_hz', min=1, max=100000, read_only=True),
    ParamSpec('real_time_factor', 1.0, 'sim seconds per wall second in realtime mode and '
              'while failsafe-stepping in lockstep', min=0.01, max=100.0),
    ParamSpec('vehicle', 'crazyflie', 'built-in vehicle name or path of a vehicle YAML file',
              read_only=True),
    ParamSpec('initial_x_ned_m', 0.0, 'initial position North [m]', min=-1e5, max=1e5),
    ParamSpec('initial_y_ned_m', 0.0, 'initial position East [m]', min=-1e5, max=1e5),
    ParamSpec('initial_z_ned_m', 0.0, 'initial position Down [m] (<= 0 with ground: 0 = on '
              'the ground, -1 = 1 m up)', min=-1e5, max=1e5),
    ParamSpec('initial_yaw_rad', 0.0, 'initial heading [rad] (0 = North, + = towards East)',
              min=-math.pi, max=math.pi),
    ParamSpec('home_lat_deg', 47.397742, 'geodetic latitude of the map_ned origin [deg]',
              min=-90.0, max=90.0, read_only=True),
    ParamSpec('home_lon_deg', 8.545594, 'geodetic longitude of the map_ned origin [deg]',
              min=-180.0, max=180.0, read_only=True),
    ParamSpec('home_alt_m', 488.0, 'height of the map_ned origin above the WGS-84 '
              'ellipsoid [m]', min=-1000.0, max=10000.0, read_only=True),
    ParamSpec('gps_rate_hz', 10.0, 'NavSatFix rate in sim time [Hz] (0 = off)', min=0.0,
              max=1000.0, read_only=True),
    ParamSpec('gps_noise_std_m', 0.0, 'white position noise per NED axis [m]', min=0.0, max=100.0),
    ParamSpec('imu_gyro_noise_std_radps', 0.0, 'white gyro noise per axis and sample [rad/s]',
              min=0.0, max=10.0),
    ParamSpec('imu_accel_noise_std_mps2', 0.0, 'white accelerometer noise per axis and sample '
              '[m/s^2]', min=0.0, max=100.0),
    ParamSpec('imu_gyro_bias_frd_radps', [0.0, 0.0, 0.0], 'constant gyro bias, FRD [rad/s]',
              validator=_vec3('imu_gyro_bias_frd_radps')),
    ParamSpec('imu_accel_bias_frd_mps2', [0.0, 0.0, 0.0], 'constant accelerometer bias, FRD '
              '[m/s^2]', validator=_vec3('imu_accel_bias_frd_mps2')),
    ParamSpec('noise_seed', 0, 'seed of the IMU and GPS noise', min=0, read_only=True),
    ParamSpec('wind_ned_mps', [0.0, 0.0, 0.0], 'constant wind (air velocity) in NED [m/s]',
              validator=_vec3('wind_ned_mps')),
    ParamSpec('gust_sigma_ned_mps', [0.0, 0.0, 0.0], 'gust standard deviation per NED axis '
              '[m/s] (all 0 = no gusts; quad_sim.wind)',
              validator=_nonneg_vec3('gust_sigma_ned_mps')),
    ParamSpec('gust_seed', 0, 'seed of the gust field', min=0),
    ParamSpec('rotor_drag', True, 'linear rotor drag (Faessler 2018) on/off'),
    ParamSpec('body_drag', True, 'quadratic body drag on/off (vehicle.body_drag)'),
    ParamSpec('motor_lag', True, 'first-order motor lag on/off'),
    ParamSpec('ground', True, 'ground plane z_ned = 0 on/off'),
    ParamSpec('failsafe_timeout_s', 0.5, 'wall time without the expected command before the '
              'failsafe [s]', min=0.01, max=3600.0),
    ParamSpec('startup_timeout_s', 10.0, 'like failsafe_timeout_s until the first command was '
              'accepted [s]', min=0.01, max=3600.0),
    ParamSpec('failsafe_mode', 'zero', 'failsafe command: zero = motors off, idle = '
              'failsafe_idle_speed_radps', choices=('zero', 'idle')),
    ParamSpec('failsafe_idle_speed_radps', 0.0, 'idle rotor speed [rad/s] (0 = the '
              "vehicle's rotor_speed_min)", min=0.0, max=1e5),
    ParamSpec('wait_for_recorders', True, 'lockstep: never publish a state more than '
              'recorder_max_lead_steps ahead of the slowest recorder reporting on '
              f'{PROGRESS_TOPIC} (quad_ros.recorder_gate), so a starved recorder loses '
              'nothing', read_only=True),
    ParamSpec('recorder_max_lead_steps', 200, 'lockstep: how many control steps a '
              'published state may be ahead of the slowest recorder (below the 1000-sample '
              f'queues, above its report period of {PROGRESS_EVERY})',
              min=PROGRESS_EVERY + 1, max=STATE_DEPTH - 100, read_only=True),
    ParamSpec('recorder_timeout_s', 5.0, 'wall time a recorder may hold the lockstep '
              'without reporting before it is forgotten (killed or hung) [s]',
              min=0.1, max=3600.0, read_only=True),
    ParamSpec('frame_prefix', '', "per-vehicle frame id prefix, e.g. 'uav1/' (REP-105)",
              read_only=True),
    ParamSpec('paused', False, 'start gate: true = publish nothing, ignore motor_speeds, '
              'watchdog idle; the change to false publishes the state at once'),
    ParamSpec('start_subscribers', [], "start gate: '<topic>=<count>' entries; on the change "
              'of paused to false the first state waits (at most startup_timeout_s) until '
              'this node sees and has matched that many subscriptions of each topic',
              type='string_array', validator=_start_subscribers),
    ParamSpec('max_sim_time_s', 0.0, 'stop stepping (stay alive, idle) after publishing the '
              'first state with t >= this [s] (0 = no end)', min=0.0, max=1e7),
    ParamSpec('vehicles', [], 'world mode: names of the vehicles simulated together (topics '
              '<v>/odom_ned ..., frame ids <v>/...); empty = one vehicle, relative topics',
              type='string_array', read_only=True, validator=_vehicle_names),
    ParamSpec('initial_positions_ned_m', [], 'world mode: start positions [x1, y1, z1, x2, '
              '...] NED [m] (3 per vehicle); empty = all at initial_{x,y,z}_ned_m',
              type='double_array', read_only=True),
)


@dataclass(frozen=True)
class SimSettings:
    """Validated node settings (units in the names; see PARAMETERS)."""
    mode: str
    physics_dt_ns: int
    substeps: int
    control_period_ns: int
    real_time_factor: float
    vehicle: str
    initial_p_ned_m: tuple
    initial_yaw_rad: float
    home: GeoPoint
    gps_period_ns: int            # 0 = off
    gps_noise_std_m: float
    gyro_noise_std_radps: float
    accel_noise_std_mps2: float
    gyro_bias_frd_radps: tuple
    accel_bias_frd_mps2: tuple
    noise_seed: int
    dynamics: DynamicsConfig
    failsafe_timeout_s: float
    startup_timeout_s: float
    failsafe_mode: str
    failsafe_idle_speed_radps: float
    frame_prefix: str
    wait_for_recorders: bool = True
    recorder_max_lead_steps: int = 200
    recorder_timeout_s: float = 5.0
    paused: bool = False
    start_subscribers: tuple = ()   # ((absolute topic, count), ...)
    max_sim_time_ns: int = 0        # 0 = no end
    vehicles: tuple = ()            # world mode: vehicle names; () = single vehicle
    initial_positions_ned_m: tuple = ()   # world mode: one (x, y, z) per vehicle [m]


def settings_from_values(v: dict) -> SimSettings:
    """Parameter values -> SimSettings; cross-checks the single parameters cannot
    express. Raises StartupError naming the parameter."""
    phys, ctrl = int(v['physics_rate_hz']), int(v['control_rate_hz'])
    if _NS % phys:
        raise StartupError(f'physics_rate_hz={phys}: 1e9 / rate must be an integer number of '
                           'nanoseconds (e.g. 500, 1000, 2000, 4000)')
    if ctrl > phys or phys % ctrl:
        raise StartupError(f'control_rate_hz={ctrl} must divide physics_rate_hz={phys}')
    dt_ns = _NS // phys
    subs = phys // ctrl
    gps = float(v['gps_rate_hz'])
    gps_period = 0 if gps == 0.0 else round(_NS / gps)
    z = float(v['initial_z_ned_m'])
    if v['ground'] and z > 0.0:
        raise StartupError(f'initial_z_ned_m={z} is below the ground (z_ned > 0); use <= 0 '
                           'or ground:=false')
    sigma = tuple(float(x) for x in v['gust_sigma_ned_mps'])
    gust = GustConfig(sigma_ned_mps=sigma, seed=int(v['gust_seed'])) if any(sigma) else None
    try:
        dyn = DynamicsConfig(rotor_drag=bool(v['rotor_drag']), body_drag=bool(v['body_drag']),
                             motor_lag=bool(v['motor_lag']), ground=bool(v['ground']),
                             wind_ned_mps=tuple(float(x) for x in v['wind_ned_mps']), gust=gust)
    except ValueError as e:
        raise StartupError(str(e)) from None
    vehicles = tuple(v['vehicles'])
    positions = _world_positions(v, vehicles, (float(v['initial_x_ned_m']),
                                               float(v['initial_y_ned_m']), z))
    return SimSettings(
        mode=v['mode'], physics_dt_ns=dt_ns, substeps=subs, control_period_ns=dt_ns * subs,
        real_time_factor=float(v['real_time_factor']), vehicle=v['vehicle'],
        initial_p_ned_m=(float(v['initial_x_ned_m']), float(v['initial_y_ned_m']), z),
        initial_yaw_rad=float(v['initial_yaw_rad']),
        home=GeoPoint.from_deg(v['home_lat_deg'], v['home_lon_deg'], v['home_alt_m']),
        gps_period_ns=gps_period, gps_noise_std_m=float(v['gps_noise_std_m']),
        gyro_noise_std_radps=float(v['imu_gyro_noise_std_radps']),
        accel_noise_std_mps2=float(v['imu_accel_noise_std_mps2']),
        gyro_bias_frd_radps=tuple(float(x) for x in v['imu_gyro_bias_frd_radps']),
        accel_bias_frd_mps2=tuple(float(x) for x in v['imu_accel_bias_frd_mps2']),
        noise_seed=int(v['noise_seed']), dynamics=dyn,
        failsafe_timeout_s=float(v['failsafe_timeout_s']),
        startup_timeout_s=float(v['startup_timeout_s']), failsafe_mode=v['failsafe_mode'],
        failsafe_idle_speed_radps=float(v['failsafe_idle_speed_radps']),
        frame_prefix=v['frame_prefix'], paused=bool(v['paused']),
        start_subscribers=parse_start_subscribers(v['start_subscribers']),
        wait_for_recorders=bool(v['wait_for_recorders']),
        recorder_max_lead_steps=int(v['recorder_max_lead_steps']),
        recorder_timeout_s=float(v['recorder_timeout_s']),
        # > 0 s is at least 1 ns (a tiny limit must not read as 'no end')
        max_sim_time_ns=(max(1, round(float(v['max_sim_time_s']) * _NS))
                         if v['max_sim_time_s'] > 0.0 else 0),
        vehicles=vehicles, initial_positions_ned_m=positions)


def _world_positions(v: dict, vehicles: tuple, default_p_ned_m: tuple) -> tuple:
    """initial_positions_ned_m -> one (x, y, z) NED [m] per vehicle (checked)."""
    flat = [float(x) for x in v['initial_positions_ned_m']]
    if not vehicles:
        if flat:
            raise StartupError('initial_positions_ned_m needs vehicles (world mode); use '
                               'initial_{x,y,z}_ned_m for one vehicle')
        return ()
    if v['frame_prefix']:
        raise StartupError(f"frame_prefix={v['frame_prefix']!r} with vehicles: world mode "
                           "prefixes each vehicle's frame ids with '<vehicle>/' itself; "
                           'leave frame_prefix empty')
    if not flat:
        return tuple(default_p_ned_m for _ in vehicles)
    if len(flat) != 3 * len(vehicles):
        raise StartupError(f'initial_positions_ned_m must have 3 entries [x, y, z] per vehicle '
                           f'({3 * len(vehicles)} for {len(vehicles)} vehicles), got {len(flat)}')
    out = tuple(tuple(flat[3 * i:3 * i + 3]) for i in range(len(vehicles)))
    for name, p in zip(vehicles, out):
        if v['ground'] and p[2] > 0.0:
            raise StartupError(f'initial_positions_ned_m: {name} at z_ned={p[2]} is below the '
                               'ground (z_ned > 0); use <= 0 or ground:=false')
    return out


def vehicle_settings(s: SimSettings, i: int) -> SimSettings:
    """The settings of vehicle i of a world (s.vehicles[i]): frame prefix '<name>/', its
    initial position, and its own gust field (seed gust_seed + i)."""
    dyn = s.dynamics
    if dyn.gust is not None:
        dyn = replace(dyn, gust=replace(dyn.gust, seed=dyn.gust.seed + i))
    return replace(s, frame_prefix=s.vehicles[i] + '/',
                   initial_p_ned_m=s.initial_positions_ned_m[i], dynamics=dyn)


def initial_state(s: SimSettings, vehicle: VehicleParams) -> VehicleState:
    """At rest at the initial pose; rotors at hover speed when airborne."""
    w = vehicle.hover_rotor_speed_radps if s.initial_p_ned_m[2] < 0.0 else 0.0
    return VehicleState.at_rest(s.initial_p_ned_m, s.initial_yaw_rad, (w, w, w, w))


def failsafe_speeds(s: SimSettings, vehicle: VehicleParams) -> list:
    if s.failsafe_mode == 'zero':
        return [0.0] * 4
    w = s.failsafe_idle_speed_radps or float(vehicle.rotor_speed_min_radps)
    return [w] * 4


def _attach_io(h, node: Node, s: SimSettings, ns: str, clock_pub) -> None:
    """Give holder h (the node itself, or a world-mode _Vehicle) its encoders (CDR
    templates with the fixed frame ids, built once: frame_prefix is read-only) and
    publishers: topics ``ns + name`` (ns '' or '<vehicle>/'), frame ids prefixed with
    s.frame_prefix, /clock through clock_pub."""
    fp = s.frame_prefix
    h._enc_odom_ned = cdr.OdometryNedEncoder(fp)
    h._enc_odom = cdr.OdometryEnuEncoder(fp)
    h._enc_imu = _imu_encoder(s)
    h._b_odom_ned = None                  # the latest odom_ned bytes (re-sent as they are)
    h._m_gps = NavSatFix()
    h._pub_odom_ned = node.create_publisher(Odometry, ns + 'odom_ned', STATE_QOS)
    h._pub_odom = node.create_publisher(Odometry, ns + 'odom', STATE_QOS)
    h._pub_imu = node.create_publisher(Imu, ns + 'imu', STATE_QOS)
    h._pub_gps = node.create_publisher(NavSatFix, ns + 'gps', STATE_QOS)
    h._pub_clock = clock_pub


def _imu_encoder(s: SimSettings) -> cdr.ImuEncoder:
    # the covariances state the configured noise (fixed until a parameter change)
    return cdr.ImuEncoder(s.frame_prefix, s.gyro_noise_std_radps ** 2,
                          s.accel_noise_std_mps2 ** 2)


def _command(msg) -> tuple[int, list]:
    """(stamp [ns], validated rotor speeds) of a motor_speeds message: CDR bytes from
    the raw subscription, or a JointState (a caller in this process). Raises
    conv.MessageRejected."""
    if isinstance(msg, bytes):
        return cdr.decode_motor_speeds(msg)
    w = conv.motor_speeds_from_joint_state(msg)
    return conv.odometry_stamp_ns(msg), w


def _resend(h) -> None:
    """Publish h's latest odom_ned again (the same bytes: the same message)."""
    if h._b_odom_ned is not None:
        h._pub_odom_ned.publish(h._b_odom_ned)


class DynamicsNode(Node):
    """The simulator node (module docstring). rclpy must be initialised."""

    def __init__(self, **kw):
        super().__init__('dynamics_node', **kw)
        if self.get_parameter('use_sim_time').value:
            raise StartupError('use_sim_time must be false: the simulator is the clock '
                               'source (its stamps are its own sim time)')
        self._values = declare_parameters(self, PARAMETERS, on_change=self._on_change)
        warn_unknown_overrides(self)
        s = self._settings = settings_from_values(self._values)
        try:
            self._vehicle = load_vehicle(s.vehicle)
        except ValueError as e:
            raise StartupError(f'parameter vehicle: {e}') from None
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._pub_clock = self.create_publisher(ClockMsg, '/clock', CLOCK_PUB_QOS)
        # Sim state.
        self._t_ns = 0
        self._t_end_ns = s.max_sim_time_ns or _NO_END_NS
        self._halted = s.paused          # paused or finished (max_sim_time_s)
        self._finished = False
        self._unpublished = False        # state t_k not published yet (paused)
        self._failsafe = False
        self._failsafe_since_ns = 0        # t_k when the failsafe began
        self._commands_accepted = 0
        self._latest_cmd = None          # realtime: (speeds, wall time)
        self._step_timer = None          # failsafe (lockstep) or step (realtime) timer
        if s.vehicles:
            # World mode: the same per-vehicle code on one _Vehicle per vehicle.
            self._world = [_Vehicle(self, i, vehicle_settings(s, i))
                           for i in range(len(s.vehicles))]
            self._cmd_topic = 'motor_speeds'
        else:
            self._world = None
            self._dyn = QuadDynamics(self._vehicle, s.dynamics)
            self._rng = np.random.default_rng(s.noise_seed)
            self._rejections = RejectionCounter(self.get_logger(), 'motor_speeds')
            self.stale_commands = 0
            _attach_io(self, self, s, '', self._pub_clock)
            self._sub = self.create_subscription(JointState, 'motor_speeds', self._on_command,
                                                 COMMAND_QOS, raw=True)
            self._cmd_topic = self._sub.topic_name
            self._next_gps_ns = 0
            self._flat = None
            self._set_initial()
        self.create_service(Trigger, 'reset', self._on_reset)
        # Recorder back-pressure (lockstep only: real time cannot wait).
        self._recorders = None
        self._held = None                # lockstep: a command for t_k held for a recorder
        self._subscribers_checked = False    # start_subscribers seen and matched
        self._subscriber_timer = None
        self._world_held = False         # world lockstep: the step waits for a recorder
        if s.mode == 'lockstep' and s.wait_for_recorders:
            self._recorders = RecorderGate(s.recorder_max_lead_steps * s.control_period_ns,
                                           s.recorder_timeout_s,
                                           STATE_DEPTH * s.control_period_ns)
            self._progress_rejections = RejectionCounter(self.get_logger(), PROGRESS_TOPIC)
            self.create_subscription(Header, PROGRESS_TOPIC, self._on_progress, PROGRESS_QOS)
        now = time.monotonic()
        self._wait_since = now
        self._last_send = now
        self._n_cmd_pubs = 0
        self._n_odom_subs = 0
        self._rt_odom_subs = [0] * len(self._world or (self,))   # realtime wait
        self._commander_seen = False
        self._said_waiting = False
        if s.mode == 'lockstep':
            cb = self._on_watchdog if self._world is None else self._on_world_watchdog
        else:
            cb = self._on_realtime_wait
        self._watchdog = self.create_timer(WATCHDOG_PERIOD_S, cb, clock=self._steady)
        if s.paused:
            self._unpublished = True
            state = 'paused: nothing published until paused is set to false'
        else:
            self._publish_all()
            state = 'state published at t=0'
        what = (f'vehicle {self._vehicle.name}' if self._world is None else
                f'world of {len(self._world)} {self._vehicle.name} vehicles '
                f'({", ".join(s.vehicles)})')
        end = f', ends at {s.max_sim_time_ns * 1e-9:g} s' if s.max_sim_time_ns else ''
        self.get_logger().info(
            f'{s.mode}: {what}, physics {_NS / s.physics_dt_ns:g} Hz, '
            f'control {_NS / s.control_period_ns:g} Hz{end}, {state}')

    # -- state ------------------------------------------------------------
    def _set_initial(self):
        """Initial state (crash flag cleared, sim time kept); the held command is the
        initial rotor speeds (it only matters for the IMU with motor_lag off)."""
        self._flat = state_to_array(initial_state(self._settings, self._vehicle)).tolist()
        self._cmd = self._flat[13:17]
        self._dyn.reset(self._t_ns * 1e-9)

    def _failsafe_cmd(self):
        return failsafe_speeds(self._settings, self._vehicle)

    def _tick_period(self):
        s = self._settings
        return s.control_period_ns * 1e-9 / s.real_time_factor

    def _advance(self, cmd):
        """Integrate one control period with cmd held; t_k -> t_{k+1}."""
        s = self._settings
        dyn, flat, dt_ns = self._dyn, self._flat, s.physics_dt_ns
        dt = dt_ns * 1e-9
        t = self._t_ns
        for i in range(s.substeps):
            dyn.time_s = (t + i * dt_ns) * 1e-9   # exact time for the gusts
            flat = dyn.step_flat(flat, cmd, dt)
        self._flat = flat
        self._cmd = cmd
        self._t_ns = t + s.control_period_ns

    def _publish_state(self):
        """Publish the state at t_k: odom_ned first (the lockstep handshake), then
        the rest while the controller works."""
        s, t, f = self._settings, self._t_ns, self._flat
        # flat state: p_ned (0:3), v_frd (3:6), q_ned_frd [w, x, y, z] (6:10), omega_frd
        # (10:13), rotor speeds (13:17); encoded straight into the messages' bytes
        p, v, q, om = f[0:3], f[3:6], f[6:10], f[10:13]
        self._b_odom_ned = self._enc_odom_ned(t, p, q, v, om)
        self._pub_odom_ned.publish(self._b_odom_ned)
        self._pub_clock.publish(cdr.clock_bytes(t))
        # The sim's own, valid state: the unvalidated exact frame map (what
        # conv.state_to_odometry_enu gives for it).
        o = ned_frd_to_enu_flu_unchecked(p, q, v, om)
        self._pub_odom.publish(self._enc_odom(t, o.p_enu_m, o.q_enu_flu, o.v_flu_mps,
                                              o.omega_flu_radps))
        self._dyn.time_s = t * 1e-9
        # The sim's own state and command (valid by construction): the unvalidated
        # flat path (specific_force_frd is its validated form).
        sf = self._dyn.specific_force_flat(f, self._cmd)
        if s.gyro_noise_std_radps or s.accel_noise_std_mps2:
            om = np.array(om) + self._rng.normal(0.0, s.gyro_noise_std_radps, 3)
            sf = np.array(sf) + self._rng.normal(0.0, s.accel_noise_std_mps2, 3)
        if any(s.gyro_bias_frd_radps):
            om = np.asarray(om) + np.array(s.gyro_bias_frd_radps)
        if any(s.accel_bias_frd_mps2):
            sf = np.asarray(sf) + np.array(s.accel_bias_frd_mps2)
        self._pub_imu.publish(self._enc_imu(t, om, sf))
        if s.gps_period_ns and t >= self._next_gps_ns:
            self._next_gps_ns = t - (t % s.gps_period_ns) + s.gps_period_ns
            p = np.array(p)
            if s.gps_noise_std_m:
                p = p + self._rng.normal(0.0, s.gps_noise_std_m, 3)
            self._pub_gps.publish(conv.navsat_fix_message(
                t, ned_to_geodetic(p, s.home), s.frame_prefix,
                s.gps_noise_std_m if s.gps_noise_std_m else None, out=self._m_gps))

    # -- commands -----------------------------------------------------------
    def _on_command(self, msg):
        if self._halted:                 # paused or finished: motor_speeds ignored
            return
        try:
            stamp, w = _command(msg)
        except conv.MessageRejected as e:
            self._rejections.reject(e.kind, str(e))
            return
        if self._settings.mode == 'realtime':
            self._latest_cmd = (w, time.monotonic())
            if self._step_timer is None:
                self._start_realtime()
            return
        if stamp != self._t_ns:
            if stamp > self._t_ns:
                self._rejections.reject('future_stamp', f'stamp {stamp} ns is ahead of the '
                                        f'latest state t={self._t_ns} ns')
            else:
                self.stale_commands += 1
                if self._failsafe and stamp > self._failsafe_since_ns:
                    # The controller is back but answers the states the failsafe
                    # published meanwhile, from its queue: stop stepping and wait for
                    # its answer to t_k, or it would never catch up (world mode does
                    # the same per vehicle).
                    self._leave_failsafe()
                    self._wait_since = self._last_send = time.monotonic()
            return
        if self._failsafe:
            self._leave_failsafe()
        if self._held is not None:
            return                       # a repeated answer (to a re-sent state)
        self._commands_accepted += 1
        self._held = w
        self._step_held()

    def _step_held(self):
        """Lockstep: step with the held command for t_k unless a recorder is too far
        behind (then _on_progress or the watchdog steps later)."""
        now = time.monotonic()
        if self._recorders_hold(now):
            self._wait_since = now       # the command is in: the failsafe clock is idle
            return
        w, self._held = self._held, None
        self._advance(w)
        self._publish_state()
        self._wait_since = self._last_send = time.monotonic()
        if self._t_ns >= self._t_end_ns:
            self._finish()

    # -- recorder back-pressure (quad_ros.recorder_gate) -------------------------
    def _on_progress(self, msg):
        name, sec = msg.frame_id, msg.stamp.sec
        if not name:
            self._progress_rejections.reject('name', 'a progress report without a recorder '
                                             'name (header.frame_id)')
            return
        stamp = None if sec == FINISHED_SEC else sec * _NS + msg.stamp.nanosec
        what = self._recorders.report(name, stamp, time.monotonic(), self._t_ns)
        if what == 'finished':
            self.get_logger().info(f'recorder {name} finished: not waiting for it')
        elif what == 'new':
            self.get_logger().info(
                f'recorder {name} reports progress: lockstep stays within '
                f'{self._settings.recorder_max_lead_steps} steps of it')
        elif what == 'behind':
            self._progress_rejections.reject(
                'behind', f'recorder {name} reports t={stamp * 1e-9:.3f} s, more than '
                f'{STATE_DEPTH} steps behind the state t={self._t_ns * 1e-9:.3f} s (its '
                'queues overflowed, or not this flight): not waiting for it')
        self._release_held()

    def _recorders_hold(self, now):
        """Whether the state after t_k must wait for a recorder (says so, throttled)."""
        g = self._recorders
        if g is None:
            return False
        waits = g.waits
        if not g.holds(self._t_ns, now):
            return False
        if g.waits != waits:
            slowest = min(g.recorders.items(), key=lambda kv: kv[1])
            self.get_logger().info(
                f'waiting for recorder {slowest[0]} (at t={slowest[1] * 1e-9:.3f} s, state '
                f't={self._t_ns * 1e-9:.3f} s; {g.waits} waits so far)',
                throttle_duration_sec=10.0)
        return True

    def _release_held(self):
        """Step whatever waits for the recorders (a held command, a world step)."""
        if self._halted:
            return
        if self._world is None:
            if self._held is not None:
                self._step_held()
        elif self._world_held:
            self._world_try_step()

    def _expire_recorders(self, now):
        """Forget recorders that hold the lockstep without reporting (killed, hung)."""
        if self._recorders is None:
            return
        for name, stamp in self._recorders.expire(self._t_ns, now):
            self.get_logger().warning(
                f'recorder {name} has not reported for {self._recorders.timeout_s:g} s '
                f'(last at t={stamp * 1e-9:.3f} s, state t={self._t_ns * 1e-9:.3f} s held): '
                'not waiting for it until it reports again')
        self._release_held()

    # -- lockstep watchdog and failsafe ------------------------------------
    def _on_watchdog(self):
        if self._halted:
            return
        now = time.monotonic()
        self._expire_recorders(now)
        if self._held is not None:       # the command is in; a recorder is behind
            return
        n_pubs = self.count_publishers(self._cmd_topic)
        n_subs = self._pub_odom_ned.get_subscription_count()
        resend = False
        if n_pubs > self._n_cmd_pubs:
            if not self._commander_seen:
                self.get_logger().info(f'{self._cmd_topic} publisher found: lockstep running')
                self._wait_since = now
            self._commander_seen = True
            resend = True
        elif n_pubs == 0 and self._n_cmd_pubs > 0 and not self._failsafe:
            self._enter_failsafe(f'the {self._cmd_topic} publisher disappeared')
        if n_subs > self._n_odom_subs:
            resend = True
        self._n_cmd_pubs, self._n_odom_subs = n_pubs, n_subs
        if not self._commander_seen:
            if not self._said_waiting:
                self._said_waiting = True
                self.get_logger().info(f'waiting for a {self._cmd_topic} publisher '
                                       '(lockstep: holding the state at '
                                       f't={self._t_ns * 1e-9:.3f} s)')
            return
        if self._failsafe:
            return
        timeout = (self._settings.failsafe_timeout_s if self._commands_accepted
                   else self._settings.startup_timeout_s)
        if now - self._wait_since > timeout:
            self._enter_failsafe(f'no {self._cmd_topic} answer for t={self._t_ns * 1e-9:.3f} s '
                                 f'within {timeout:g} s')
            return
        if resend or now - self._last_send >= RESEND_PERIOD_S:
            self._last_send = now
            _resend(self)

    def _enter_failsafe(self, reason):
        self._failsafe = True
        self._failsafe_since_ns = self._t_ns
        self.get_logger().warning(
            f'failsafe ({self._settings.failsafe_mode}): {reason}; stepping on at '
            f'{self._settings.real_time_factor:g}x real time until commands answer the '
            'latest state')
        self._step_timer = self.create_timer(self._tick_period(), self._on_failsafe_tick,
                                             clock=self._steady)

    def _leave_failsafe(self):
        self._failsafe = False
        if self._step_timer is not None:
            self.destroy_timer(self._step_timer)
            self._step_timer = None
        self.get_logger().info(f'{self._cmd_topic} answers are back at '
                               f't={self._t_ns * 1e-9:.3f} s: lockstep resumed')

    def _on_failsafe_tick(self):
        if self._recorders_hold(time.monotonic()):
            return
        self._advance(self._failsafe_cmd())
        self._publish_state()
        if self._t_ns >= self._t_end_ns:
            self._finish()

    # -- realtime -----------------------------------------------------------
    def _start_realtime(self):
        """The first valid command arrived: step on the wall clock from now on."""
        cb = self._on_realtime_tick if self._world is None else self._on_world_realtime_tick
        self._step_timer = self.create_timer(self._tick_period(), cb, clock=self._steady)
        self.get_logger().info(f'first command at t={self._t_ns * 1e-9:.3f} s: stepping at '
                               f'{self._settings.real_time_factor:g}x real time')

    def _on_realtime_wait(self):
        """Realtime before the first command: re-send odom_ned at t_k to a new subscriber
        and every RESEND_PERIOD_S, so a controller that joins late still gets a state
        to answer (as the lockstep watchdog does)."""
        if self._halted or self._step_timer is not None:
            return
        if not self._said_waiting:
            self._said_waiting = True
            self.get_logger().info('waiting for the first motor_speeds command (realtime: '
                                   f'holding the state at t={self._t_ns * 1e-9:.3f} s)')
        now = time.monotonic()
        periodic = now - self._last_send >= RESEND_PERIOD_S
        if periodic:
            self._last_send = now
        for i, h in enumerate(self._world or (self,)):
            n = h._pub_odom_ned.get_subscription_count()
            if periodic or n > self._rt_odom_subs[i]:
                _resend(h)
            self._rt_odom_subs[i] = n

    def _on_realtime_tick(self):
        now = time.monotonic()
        lc = self._latest_cmd
        if now - lc[1] <= self._settings.failsafe_timeout_s:
            if self._failsafe:
                self._failsafe = False
                self.get_logger().info(f'{self._cmd_topic} commands are back: failsafe ended')
            cmd = lc[0]
        else:
            if not self._failsafe:
                self._failsafe = True
                self.get_logger().warning(
                    f'failsafe ({self._settings.failsafe_mode}): no command for '
                    f'{self._settings.failsafe_timeout_s:g} s')
            cmd = self._failsafe_cmd()
        self._advance(cmd)
        self._publish_state()
        if self._t_ns >= self._t_end_ns:
            self._finish()

    # -- start gate (paused) and end (max_sim_time_s) ---------------------------
    def _publish_all(self):
        """Publish the state t_k (of every vehicle, in world mode)."""
        if self._world is None:
            self._publish_state()
        else:
            self._world_publish()

    def _finish(self):
        self._finished = True
        self.get_logger().info(
            f'max_sim_time_s = {self._t_end_ns * 1e-9:g} s reached: stopped stepping at '
            f't={self._t_ns * 1e-9:.3f} s (idle, still alive)')
        self._update_gate()

    def _update_gate(self):
        """Halt (paused or finished) or resume, after a change of either."""
        halted = self._settings.paused or self._finished
        if halted == self._halted:
            return
        self._halted = halted
        if halted:
            if self._step_timer is not None:
                self._step_timer.cancel()
            return
        if self._settings.start_subscribers and not self._subscribers_checked:
            self._halted = True          # until this node sees its subscribers
            self._await_subscribers()
            return
        now = time.monotonic()
        self._wait_since = self._last_send = now
        for h in self._world or (self,):
            if h._latest_cmd is not None:      # realtime: the held command counts from now
                h._latest_cmd = (h._latest_cmd[0], now)
        if self._step_timer is not None:
            self._step_timer.reset()
        if self._unpublished:
            self._unpublished = False
            self._publish_all()
        else:                                  # t_k was published: the same message again
            for h in self._world or (self,):
                _resend(h)
        self.get_logger().info(f'running: state at t={self._t_ns * 1e-9:.3f} s published')
        if self._t_ns >= self._t_end_ns:
            self._finish()

    def _missing_subscribers(self) -> list:
        """start_subscribers entries this node does not see (graph) or has not matched."""
        pubs = {p.topic_name: p for h in (self._world or (self,))
                for p in (h._pub_odom_ned, h._pub_odom, h._pub_imu, h._pub_gps)}
        pubs['/clock'] = self._pub_clock
        out = []
        for topic, n in self._settings.start_subscribers:
            seen = self.count_subscribers(topic)
            matched = pubs[topic].get_subscription_count() if topic in pubs else seen
            if min(seen, matched) < n:
                out.append(f'{topic} {min(seen, matched)}/{n}')
        return out

    def _await_subscribers(self):
        """Unpaused with start_subscribers: hold the first state until this node's own
        graph shows and has matched them. A launcher seeing a subscription does not prove
        the simulator does: discovery runs per pair of processes, and a lost first reply is
        only repeated at the next announcement, seconds later (measured: a recorder that
        missed the start, or never got /clock)."""
        start = time.monotonic()
        end = start + self._settings.startup_timeout_s

        def check():
            missing = self._missing_subscribers()
            if missing and time.monotonic() < end:
                return
            if self._subscriber_timer is not None:
                self.destroy_timer(self._subscriber_timer)
                self._subscriber_timer = None
            if missing:
                self.get_logger().warning(
                    f'start gate: still not matched after {self._settings.startup_timeout_s:g} '
                    f's: {", ".join(missing)}; starting anyway')
            else:
                self.get_logger().info('start gate: every expected subscription matched '
                                       f'after {time.monotonic() - start:.2f} s')
            self._subscribers_checked = True
            self._update_gate()              # halted -> running (unless paused again)
        if self._subscriber_timer is None and self._missing_subscribers():
            self._subscriber_timer = self.create_timer(0.02, check, clock=self._steady)
        elif self._subscriber_timer is None:
            check()                          # all there already: no timer needed

    # -- world mode ---------------------------------------------------------------
    def _world_publish(self):
        """Publish state t_k of every vehicle (the first one also publishes /clock)."""
        self._world_held = False
        for v in self._world:
            v.pending = None
            v._publish_state()
        self._wait_since = self._last_send = time.monotonic()

    def _world_step(self):
        """Advance every vehicle one control period with its pending command (the
        failsafe command if it has none) and publish t_{k+1}."""
        for v in self._world:
            c = v.pending
            v._advance(v._failsafe_cmd() if c is None else c)
        self._t_ns += self._settings.control_period_ns
        self._world_publish()
        if self._t_ns >= self._t_end_ns:
            self._finish()

    def _world_try_step(self):
        """Step once every vehicle not in failsafe has its command for t_k (and at least
        one command is in: with every vehicle in failsafe the failsafe timer steps)."""
        ready = False
        for v in self._world:
            if v.pending is not None:
                ready = True
            elif not v._failsafe:
                return
        if ready:
            now = time.monotonic()
            self._world_held = self._recorders_hold(now)
            if self._world_held:
                self._wait_since = now
            else:
                self._world_step()

    def _on_world_command(self, v, msg):
        if self._halted:
            return
        try:
            stamp, w = _command(msg)
        except conv.MessageRejected as e:
            v._rejections.reject(e.kind, str(e))
            return
        if self._settings.mode == 'realtime':
            v._latest_cmd = (w, time.monotonic())
            if self._step_timer is None:
                self._start_realtime()
            return
        if stamp != self._t_ns:
            if stamp > self._t_ns:
                v._rejections.reject('future_stamp', f'stamp {stamp} ns is ahead of the '
                                     f'latest state t={self._t_ns} ns')
            else:
                v.stale_commands += 1
                if v._failsafe and stamp > v._failsafe_since_ns:
                    # Its controller answers states published during the failsafe: it is
                    # back, only behind the others (who step the world on at once), so it
                    # would never catch up. The world waits for its answer to t_k again.
                    self._world_leave_failsafe(v)
            return
        if v.pending is not None:
            return                       # a repeated answer (to a re-sent state)
        v.pending = w
        v._commands_accepted += 1
        if v._failsafe:
            self._world_leave_failsafe(v)
        self._world_try_step()

    def _on_world_watchdog(self):
        """The lockstep watchdog per vehicle (see _on_watchdog and the module docstring)."""
        if self._halted:
            return
        now = time.monotonic()
        self._expire_recorders(now)
        if self._world_held:             # every command is in; a recorder is behind
            return
        lost, fresh = [], []
        for v in self._world:
            n_pubs = self.count_publishers(v._cmd_topic)
            n_subs = v._pub_odom_ned.get_subscription_count()
            if n_pubs > v._n_cmd_pubs:
                if not v._commander_seen:
                    v._commander_seen = True
                    first = not self._commander_seen
                    self.get_logger().info(f'{v._cmd_topic} publisher found'
                                           + (': lockstep running' if first else ''))
                    if first:
                        self._commander_seen = True
                        self._wait_since = now
                fresh.append(v)
            elif n_pubs == 0 and v._n_cmd_pubs > 0 and not v._failsafe:
                lost.append((v, f'the {v._cmd_topic} publisher disappeared'))
            if n_subs > v._n_odom_subs:
                fresh.append(v)
            v._n_cmd_pubs, v._n_odom_subs = n_pubs, n_subs
        if not self._commander_seen:
            if not self._said_waiting:
                self._said_waiting = True
                self.get_logger().info(
                    f'waiting for a motor_speeds publisher of {", ".join(self._settings.vehicles)} '
                    f'(lockstep: holding the states at t={self._t_ns * 1e-9:.3f} s)')
            return
        if self._step_timer is not None:      # every vehicle in failsafe: the timer steps
            return
        s = self._settings
        for v in self._world:
            if v.pending is None and not v._failsafe and all(v is not x for x, _ in lost):
                timeout = s.failsafe_timeout_s if v._commands_accepted else s.startup_timeout_s
                if now - self._wait_since > timeout:
                    lost.append((v, f'no {v._cmd_topic} answer for t={self._t_ns * 1e-9:.3f} s '
                                    f'within {timeout:g} s'))
        if lost:
            for v, why in lost:
                self._world_enter_failsafe(v, why)
            self._world_try_step()
            return
        periodic = now - self._last_send >= RESEND_PERIOD_S
        if periodic:
            self._last_send = now
        for v in self._world:                 # re-send to the vehicles still owing an answer
            if v.pending is None and not v._failsafe and (periodic or v in fresh):
                _resend(v)

    def _world_enter_failsafe(self, v, reason):
        v._failsafe = True
        v._failsafe_since_ns = self._t_ns
        s = self._settings
        flying = sum(1 for x in self._world if not x._failsafe)
        then = (f'it gets the failsafe command, {flying} other vehicle(s) keep flying in '
                'lockstep' if flying else
                f'every vehicle in failsafe: stepping on at {s.real_time_factor:g}x real time')
        self.get_logger().warning(f'failsafe ({s.failsafe_mode}) for {v.name}: {reason}; '
                                  f'{then} until its commands answer the latest state')
        if not flying:
            self._step_timer = self.create_timer(self._tick_period(),
                                                 self._on_world_failsafe_tick, clock=self._steady)

    def _world_leave_failsafe(self, v):
        v._failsafe = False
        if self._step_timer is not None:
            self.destroy_timer(self._step_timer)
            self._step_timer = None
        self.get_logger().info(f'{v._cmd_topic} answers are back at t={self._t_ns * 1e-9:.3f} s: '
                               f'lockstep resumed for {v.name}')

    def _on_world_failsafe_tick(self):
        if self._recorders_hold(time.monotonic()):
            return
        self._world_step()

    def _on_world_realtime_tick(self):
        now = time.monotonic()
        s = self._settings
        for v in self._world:
            lc = v._latest_cmd
            if lc is not None and now - lc[1] <= s.failsafe_timeout_s:
                if v._failsafe:
                    v._failsafe = False
                    self.get_logger().info(f'{v._cmd_topic} commands are back: failsafe ended')
                v.pending = lc[0]
            else:
                if not v._failsafe:
                    v._failsafe = True
                    why = ('no command yet' if lc is None else
                           f'no command for {s.failsafe_timeout_s:g} s')
                    self.get_logger().warning(f'failsafe ({s.failsafe_mode}) for {v.name}: {why}')
                v.pending = None
        self._world_step()

    # -- reset and parameters ---------------------------------------------
    def _on_reset(self, request, response):
        self._held = None                     # a held command answers the old state
        if self._settings.mode == 'lockstep':
            # Never publish two different states with one stamp: the reset state
            # is the state at t_{k+1}.
            self._t_ns += self._settings.control_period_ns
        for h in self._world or (self,):
            h._t_ns = self._t_ns
            h._set_initial()
        if self._halted:
            self._unpublished = True          # published on resuming
        else:
            self._publish_all()
            self._wait_since = self._last_send = time.monotonic()
        response.success = True
        response.message = f'reset to the initial state at t={self._t_ns * 1e-9:.3f} s'
        self.get_logger().info(response.message)
        if not self._halted and self._t_ns >= self._t_end_ns:
            self._finish()
        return response

    def _on_change(self, changed: dict):
        values = {**self._values, **changed}
        try:
            s = settings_from_values(values)
        except StartupError as e:
            return str(e)
        old = self._settings
        self._values, self._settings = values, s
        for i, h in enumerate(self._world or (self,)):
            hs = s if self._world is None else vehicle_settings(s, i)
            ho = old if self._world is None else h._settings
            h._settings = hs
            if hs.dynamics != ho.dynamics:
                t = h._dyn.time_s
                crashed = h._dyn.crashed
                h._dyn = QuadDynamics(self._vehicle, hs.dynamics)
                h._dyn.reset(t)
                h._dyn.crashed = crashed
            if (hs.gyro_noise_std_radps, hs.accel_noise_std_mps2) != (ho.gyro_noise_std_radps,
                                                                       ho.accel_noise_std_mps2):
                h._enc_imu = _imu_encoder(hs)
        if s.real_time_factor != old.real_time_factor and self._step_timer is not None:
            world = self._world is not None
            if s.mode == 'realtime':
                cb = self._on_world_realtime_tick if world else self._on_realtime_tick
            else:
                cb = self._on_world_failsafe_tick if world else self._on_failsafe_tick
            self.destroy_timer(self._step_timer)
            self._step_timer = self.create_timer(self._tick_period(), cb, clock=self._steady)
            if self._halted:
                self._step_timer.cancel()
        if s.max_sim_time_ns != old.max_sim_time_ns:
            self._t_end_ns = s.max_sim_time_ns or _NO_END_NS
            if self._finished and self._t_ns < self._t_end_ns:
                self._finished = False        # raised: step on (resumed below)
            elif not (self._finished or self._unpublished) and self._t_ns >= self._t_end_ns:
                self._finish()                # the state at t_k >= the new end is out
        self._update_gate()
        return None

    # -- introspection (tests) ----------------------------------------------
    @property
    def rejection_counts(self) -> dict:
        """{kind: count}; world mode: {vehicle: {kind: count}}."""
        if self._world is None:
            return self._rejections.counts
        return {v.name: v._rejections.counts for v in self._world}


class _NoPublisher:
    """Stands in for /clock on every vehicle of a world but the first: one /clock per
    step."""

    @staticmethod
    def publish(msg):
        pass


class _Vehicle:
    """One vehicle of a world-mode DynamicsNode: its settings (vehicle_settings),
    dynamics, noise stream, messages, publishers, motor_speeds subscription and
    lockstep bookkeeping. Its state and publication methods ARE the single-vehicle
    node's (same code, same per-step cost): they use only the attributes set here."""

    _set_initial = DynamicsNode._set_initial
    _failsafe_cmd = DynamicsNode._failsafe_cmd
    _advance = DynamicsNode._advance
    _publish_state = DynamicsNode._publish_state

    def __init__(self, node: DynamicsNode, i: int, s: SimSettings):
        self.name = s.vehicles[i]
        self._settings = s
        self._vehicle = node._vehicle
        self._dyn = QuadDynamics(self._vehicle, s.dynamics)
        self._rng = np.random.default_rng([s.noise_seed, i])
        self._rejections = RejectionCounter(node.get_logger(), f'{self.name}/motor_speeds')
        self.stale_commands = 0
        _attach_io(self, node, s, self.name + '/', node._pub_clock if i == 0 else _NoPublisher)
        self._sub = node.create_subscription(JointState, self.name + '/motor_speeds',
                                             lambda m: node._on_world_command(self, m),
                                             COMMAND_QOS, raw=True)
        self._cmd_topic = self._sub.topic_name
        self._t_ns = node._t_ns
        self._next_gps_ns = 0
        self._flat = None
        self._set_initial()
        self.pending = None                # command for t_k (speeds) or None
        self._failsafe = False
        self._failsafe_since_ns = 0        # t_k when the failsafe began
        self._commands_accepted = 0
        self._latest_cmd = None            # realtime: (speeds, wall time)
        self._n_cmd_pubs = 0
        self._n_odom_subs = 0
        self._commander_seen = False


def main(args=None) -> int:
    return run_node(DynamicsNode, args, prog='dynamics_node', description=__doc__.split('\n\n')[0]
                    + '\nSee the module docstring of quad_sim.node for topics and modes.',
                    specs=PARAMETERS)


if __name__ == '__main__':
    sys.exit(main())

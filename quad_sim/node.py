"""Simulator node (``dynamics_node``): a thin ROS shell over quad_sim.dynamics.

Topics (relative names, so one namespace = one vehicle; frame ids optionally
prefixed with the ``frame_prefix`` parameter, e.g. ``uav1/``):

* pub ``/clock`` (rosgraph_msgs/Clock, absolute): sim time, once per control step.
  The simulator is the clock source: it never uses sim time itself
  (``use_sim_time:=true`` is refused); every stamp is its own integer-nanosecond
  sim time t_k = k * control period.
* pub ``odom_ned`` (nav_msgs/Odometry map_ned -> base_link_frd), ``odom``
  (map -> base_link, ENU/FLU), ``imu`` (sensor_msgs/Imu, FLU base_link: body rates
  and specific force, optional seeded white noise and constant bias), every
  control step; ``gps`` (sensor_msgs/NavSatFix from the geodetic home, at
  ``gps_rate_hz`` of sim time).
* sub ``motor_speeds`` (sensor_msgs/JointState rotor_0..rotor_3 [rad/s],
  header.stamp = the state stamp the command was computed from). NaN/inf, wrong
  sizes or names and negative speeds are rejected (counted, throttled warning).
* service ``reset`` (std_srvs/Trigger): back to the initial state. Sim time is not
  reset (it must stay monotonic for /clock users): in lockstep the reset state is
  published at the next control step t_{k+1}.

QoS: quad_ros.qos (state streams reliable keep-last 1000, commands reliable
keep-last 10, /clock reliable keep-last 1000).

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
  - Failsafe (logged once per episode): the expected command did not arrive within
    ``failsafe_timeout_s`` of wall time (``startup_timeout_s`` until the first
    command was accepted, so a stack still starting up is not cut off), or the
    command publisher disappeared. Wall time is used here only, to detect a dead
    peer. The sim then steps on by itself with the failsafe command at
    ``real_time_factor`` x real time, and resynchronises (logged) as soon as a
    command answers the latest state (a restarted controller answers the latest
    state it gets).
* ``realtime``: steps on a wall-clock timer at ``real_time_factor`` x real time,
  applying the latest valid command whatever its stamp; a command older than
  ``failsafe_timeout_s`` (wall time), or none yet, gives the failsafe command.
Failsafe command (``failsafe_mode``): ``zero`` = motors off; ``idle`` = all
rotors at ``failsafe_idle_speed_radps`` (0 = the vehicle's rotor_speed_min).

Start: at rest at (initial_{x,y,z}_ned_m, initial_yaw_rad); rotors at the hover
speed when airborne (z < 0), else stopped.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu, JointState, NavSatFix
from std_srvs.srv import Trigger

from quad_core.frames import (FRAME_BASE_LINK, FRAME_MAP, ned_frd_to_enu_flu_unchecked,
                              quat_to_xyzw)
from quad_core.geodesy import GeoPoint, ned_to_geodetic
from quad_core.types import VehicleState
from quad_core.vehicle import VehicleParams, load_vehicle
from quad_ros import conversions as conv
from quad_ros.common import ParamSpec, RejectionCounter, StartupError, declare_parameters, run_node
from quad_ros.qos import CLOCK_PUB_QOS, COMMAND_QOS, STATE_QOS
from quad_sim.dynamics import DynamicsConfig, GustConfig, QuadDynamics, state_to_array

__all__ = ['PARAMETERS', 'SimSettings', 'settings_from_values', 'DynamicsNode', 'main']

_NS = 1_000_000_000
WATCHDOG_PERIOD_S = 0.05
RESEND_PERIOD_S = 0.2


def _vec3(name):
    def check(v):
        if len(v) != 3:
            return f'{name} must have 3 entries [x, y, z], got {len(v)}'
        return None
    return check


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
    ParamSpec('frame_prefix', '', "per-vehicle frame id prefix, e.g. 'uav1/' (REP-105)",
              read_only=True),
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
        frame_prefix=v['frame_prefix'])


def initial_state(s: SimSettings, vehicle: VehicleParams) -> VehicleState:
    """At rest at the initial pose; rotors at hover speed when airborne."""
    w = vehicle.hover_rotor_speed_radps if s.initial_p_ned_m[2] < 0.0 else 0.0
    return VehicleState.at_rest(s.initial_p_ned_m, s.initial_yaw_rad, (w, w, w, w))


def failsafe_speeds(s: SimSettings, vehicle: VehicleParams) -> list:
    if s.failsafe_mode == 'zero':
        return [0.0] * 4
    w = s.failsafe_idle_speed_radps or float(vehicle.rotor_speed_min_radps)
    return [w] * 4


class DynamicsNode(Node):
    """The simulator node (module docstring). rclpy must be initialised."""

    def __init__(self, **kw):
        super().__init__('dynamics_node', **kw)
        if self.get_parameter('use_sim_time').value:
            raise StartupError('use_sim_time must be false: the simulator is the clock '
                               'source (its stamps are its own sim time)')
        self._values = declare_parameters(self, PARAMETERS, on_change=self._on_change)
        s = self._settings = settings_from_values(self._values)
        try:
            self._vehicle = load_vehicle(s.vehicle)
        except ValueError as e:
            raise StartupError(f'parameter vehicle: {e}') from None
        self._dyn = QuadDynamics(self._vehicle, s.dynamics)
        self._rng = np.random.default_rng(s.noise_seed)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._rejections = RejectionCounter(self.get_logger(), 'motor_speeds')
        self.stale_commands = 0
        fp = s.frame_prefix
        # Messages built once and refilled each step (no per-step construction).
        self._m_odom_ned = Odometry()
        self._m_odom = Odometry()
        # Frame ids are fixed (frame_prefix is read-only): set once, see _fill_odom_enu.
        self._m_odom.header.frame_id = conv.frame_id(FRAME_MAP, fp)
        self._m_odom.child_frame_id = conv.frame_id(FRAME_BASE_LINK, fp)
        self._m_imu = conv.imu_message(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), fp,
                                       s.gyro_noise_std_radps ** 2, s.accel_noise_std_mps2 ** 2)
        self._m_clock = ClockMsg()
        self._m_gps = NavSatFix()
        self._pub_odom_ned = self.create_publisher(Odometry, 'odom_ned', STATE_QOS)
        self._pub_odom = self.create_publisher(Odometry, 'odom', STATE_QOS)
        self._pub_imu = self.create_publisher(Imu, 'imu', STATE_QOS)
        self._pub_gps = self.create_publisher(NavSatFix, 'gps', STATE_QOS)
        self._pub_clock = self.create_publisher(ClockMsg, '/clock', CLOCK_PUB_QOS)
        self._sub = self.create_subscription(JointState, 'motor_speeds', self._on_command,
                                             COMMAND_QOS)
        self._cmd_topic = self._sub.topic_name
        self.create_service(Trigger, 'reset', self._on_reset)
        # Sim state.
        self._t_ns = 0
        self._next_gps_ns = 0
        self._flat = None
        self._set_initial()
        self._failsafe = False
        self._commands_accepted = 0
        self._latest_cmd = None          # realtime: (speeds, wall time)
        self._publish_state()
        if s.mode == 'lockstep':
            now = time.monotonic()
            self._wait_since = now
            self._last_send = now
            self._n_cmd_pubs = 0
            self._n_odom_subs = 0
            self._commander_seen = False
            self._said_waiting = False
            self._step_timer = None
            self._watchdog = self.create_timer(WATCHDOG_PERIOD_S, self._on_watchdog,
                                               clock=self._steady)
        else:
            self._step_timer = self.create_timer(self._tick_period(), self._on_realtime_tick,
                                                 clock=self._steady)
        self.get_logger().info(
            f'{s.mode}: vehicle {self._vehicle.name}, physics {_NS / s.physics_dt_ns:g} Hz, '
            f'control {_NS / s.control_period_ns:g} Hz, state published at t=0')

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
        st = VehicleState(np.array(f[0:3]), np.array(f[3:6]), np.array(f[6:10]),
                          np.array(f[10:13]), np.array(f[13:17]))
        self._pub_odom_ned.publish(conv.state_to_odometry_ned(
            st, t, s.frame_prefix, out=self._m_odom_ned))
        self._pub_clock.publish(conv.clock_message(t, out=self._m_clock))
        self._pub_odom.publish(self._fill_odom_enu(t, f))
        self._dyn.time_s = t * 1e-9
        # The sim's own state and command (valid by construction): the unvalidated
        # flat path (specific_force_frd is its validated form).
        sf = self._dyn.specific_force_flat(f, self._cmd)
        om = st.omega_frd_radps
        if s.gyro_noise_std_radps or s.accel_noise_std_mps2:
            om = om + self._rng.normal(0.0, s.gyro_noise_std_radps, 3)
            sf = np.array(sf) + self._rng.normal(0.0, s.accel_noise_std_mps2, 3)
        if any(s.gyro_bias_frd_radps):
            om = om + np.array(s.gyro_bias_frd_radps)
        if any(s.accel_bias_frd_mps2):
            sf = sf + np.array(s.accel_bias_frd_mps2)
        self._pub_imu.publish(conv.imu_message(t, om, sf, s.frame_prefix, out=self._m_imu))
        if s.gps_period_ns and t >= self._next_gps_ns:
            self._next_gps_ns = t - (t % s.gps_period_ns) + s.gps_period_ns
            p = st.p_ned_m
            if s.gps_noise_std_m:
                p = p + self._rng.normal(0.0, s.gps_noise_std_m, 3)
            self._pub_gps.publish(conv.navsat_fix_message(
                t, ned_to_geodetic(p, s.home), s.frame_prefix,
                s.gps_noise_std_m if s.gps_noise_std_m else None, out=self._m_gps))

    def _fill_odom_enu(self, t_ns, f):
        """The reused map -> base_link (ENU/FLU) Odometry at t_ns for the flat state f:
        what conv.state_to_odometry_enu gives for it, through the unvalidated exact
        frames conversion (f is the sim's own, valid state; no covariances; frame ids
        set once in __init__)."""
        o = ned_frd_to_enu_flu_unchecked(f[0:3], f[6:10], f[3:6], f[10:13])
        m = self._m_odom
        conv.ns_to_time(t_ns, m.header.stamp)
        pose, tw = m.pose.pose, m.twist.twist
        pose.position.x, pose.position.y, pose.position.z = o.p_enu_m
        q = pose.orientation
        q.x, q.y, q.z, q.w = quat_to_xyzw(o.q_enu_flu)
        tw.linear.x, tw.linear.y, tw.linear.z = o.v_flu_mps
        tw.angular.x, tw.angular.y, tw.angular.z = o.omega_flu_radps
        return m

    # -- commands -----------------------------------------------------------
    def _on_command(self, msg):
        try:
            w = conv.motor_speeds_from_joint_state(msg)
        except conv.MessageRejected as e:
            self._rejections.reject(e.kind, str(e))
            return
        stamp = msg.header.stamp.sec * _NS + msg.header.stamp.nanosec
        if self._settings.mode == 'realtime':
            self._latest_cmd = (w, time.monotonic())
            return
        if stamp != self._t_ns:
            if stamp > self._t_ns:
                self._rejections.reject('future_stamp', f'stamp {stamp} ns is ahead of the '
                                        f'latest state t={self._t_ns} ns')
            else:
                self.stale_commands += 1
            return
        if self._failsafe:
            self._leave_failsafe()
        self._commands_accepted += 1
        self._advance(w)
        self._publish_state()
        self._wait_since = self._last_send = time.monotonic()

    # -- lockstep watchdog and failsafe ------------------------------------
    def _on_watchdog(self):
        now = time.monotonic()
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
            self._pub_odom_ned.publish(self._m_odom_ned)

    def _enter_failsafe(self, reason):
        self._failsafe = True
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
        self._advance(self._failsafe_cmd())
        self._publish_state()

    # -- realtime -----------------------------------------------------------
    def _on_realtime_tick(self):
        now = time.monotonic()
        lc = self._latest_cmd
        if lc is not None and now - lc[1] <= self._settings.failsafe_timeout_s:
            if self._failsafe:
                self._failsafe = False
                self.get_logger().info(f'{self._cmd_topic} commands are back: failsafe ended')
            cmd = lc[0]
        else:
            if not self._failsafe:
                self._failsafe = True
                why = ('no command yet' if lc is None else
                       f'no command for {self._settings.failsafe_timeout_s:g} s')
                self.get_logger().warning(f'failsafe ({self._settings.failsafe_mode}): {why}')
            cmd = self._failsafe_cmd()
        self._advance(cmd)
        self._publish_state()

    # -- reset and parameters ---------------------------------------------
    def _on_reset(self, request, response):
        if self._settings.mode == 'lockstep':
            # Never publish two different states with one stamp: the reset state
            # is the state at t_{k+1}.
            self._t_ns += self._settings.control_period_ns
        self._set_initial()
        self._publish_state()
        if self._settings.mode == 'lockstep':
            self._wait_since = self._last_send = time.monotonic()
        response.success = True
        response.message = f'reset to the initial state at t={self._t_ns * 1e-9:.3f} s'
        self.get_logger().info(response.message)
        return response

    def _on_change(self, changed: dict):
        values = {**self._values, **changed}
        try:
            s = settings_from_values(values)
        except StartupError as e:
            return str(e)
        old = self._settings
        self._values, self._settings = values, s
        if s.dynamics != old.dynamics:
            t = self._dyn.time_s
            crashed = self._dyn.crashed
            self._dyn = QuadDynamics(self._vehicle, s.dynamics)
            self._dyn.reset(t)
            self._dyn.crashed = crashed
        if (s.gyro_noise_std_radps, s.accel_noise_std_mps2) != (old.gyro_noise_std_radps,
                                                                 old.accel_noise_std_mps2):
            conv.imu_message(self._t_ns, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), s.frame_prefix,
                             s.gyro_noise_std_radps ** 2, s.accel_noise_std_mps2 ** 2,
                             out=self._m_imu)
        if s.real_time_factor != old.real_time_factor and self._step_timer is not None:
            cb = (self._on_realtime_tick if s.mode == 'realtime' else self._on_failsafe_tick)
            self.destroy_timer(self._step_timer)
            self._step_timer = self.create_timer(self._tick_period(), cb, clock=self._steady)
        return None

    # -- introspection (tests) ----------------------------------------------
    @property
    def rejection_counts(self) -> dict:
        return self._rejections.counts


def main(args=None) -> int:
    return run_node(DynamicsNode, args, prog='dynamics_node', description=__doc__.split('\n\n')[0]
                    + '\nSee the module docstring of quad_sim.node for topics and modes.',
                    specs=PARAMETERS)


if __name__ == '__main__':
    sys.exit(main())

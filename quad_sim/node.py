"""Simulator node (``dynamics_node``): a thin ROS shell over quad_sim.dynamics.

The rules below (lockstep, failsafe, realtime, start gate, end, recorder back-pressure)
are one ROS-free state machine, quad_sim.lockstep.SimLoop, for one vehicle or a world of
them; this node declares the parameters, wires topics and timers to it and converts the
messages.

Topics (relative names, so one namespace = one vehicle; frame ids optionally
prefixed with the ``frame_prefix`` parameter, e.g. ``uav1/``; several vehicles in one
node: world mode below):

* pub ``/clock`` (rosgraph_msgs/Clock, absolute): sim time, once per control step.
  The simulator is the clock source: it never uses sim time itself
  (``use_sim_time:=true`` is refused, at start-up and at run time); every stamp is its own integer-nanosecond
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
  reset (it must stay monotonic for /clock users): the reset state is published at
  the next control step t_{k+1} (never two different states with one stamp).

QoS: quad_ros.qos (state streams reliable keep-last 1000, commands reliable
keep-last 10, /clock reliable keep-last 1000). The per-step messages (odom_ned, odom,
imu, /clock) are published as CDR bytes (quad_ros.cdr: the bytes of the typed messages
quad_ros.conversions builds) and motor_speeds is taken raw and decoded from its bytes
(the same validation); gps is serialized by rclpy (at most gps_rate_hz).

Modes (``mode``, read-only)
---------------------------
* ``lockstep`` (default): publish state k (stamp t_k), then advance only when the
  command with stamp == t_k arrives: the sim integrates the control period
  (physics_rate / control_rate RK4 substeps) with it and publishes state k+1 at
  once, so it runs as fast as the graph allows and a run is deterministic.
  Commands with other stamps are ignored (older: counted as stale; newer:
  rejected as 'future_stamp').
  - Nobody commanding (no motor_speeds publisher ever seen): the sim holds t_k,
    says so once, and costs nothing but a 20 Hz wall-clock watchdog and the re-sends.
  - While the state waits (for a commander or for its answer) it is re-sent on every
    topic (odom_ned, /clock, odom, imu and the latest gps fix: the same messages,
    the same stamps) every 0.2 s of wall time and at once when a subscriber appears
    on any of them or a motor_speeds publisher does: a lone simulator is visible to
    ``ros2 topic echo``, RViz or Foxglove, and a late-joining controller cannot miss
    the state. Why re-sends and not transient-local durability: a volatile reader
    (RViz, Foxglove and most nodes ask for one) gets nothing from a writer's
    history, and a 1000-deep transient-local history would replay up to 1000 old
    states to every late reader, a restarted controller included. A re-sent
    message repeats the previous one of its topic byte for byte, so a recorder can
    tell it (quad-flight's recorder keeps it once: ``drop_resent``).
  - Recorders (``wait_for_recorders``, default on): a recorder reports the latest
    /clock it has taken on ``/quad_flight/recorder_progress``; the sim does not publish
    a state more than ``recorder_max_lead_steps`` steps ahead of the slowest recorder,
    so a recorder starved of CPU delays the flight (the command is held) instead of
    overrunning its queues and losing messages. A recorder that holds the sim for
    ``recorder_timeout_s`` of wall time without reporting (killed, hung) is forgotten,
    with a warning, until it reports again (quad_ros.recorder_gate). Failsafe stepping
    waits for recorders too; realtime mode cannot.
  - Started by hand (no ``start_subscribers``: nodes run one by one with ``ros2 run``),
    the first step waits ``recorder_discovery_s`` (3 s) of wall time after t = 0 was
    published, so that recorders started with the stack are discovered (discovery of a
    pair of processes takes one announcement period, up to ~3 s, when the first is
    lost), then until every recorder seen (a publisher of the progress topic) has
    reported and every subscription seen is matched, at most ``startup_timeout_s``
    (logged); t = 0 is re-sent meanwhile. A recorder started before the simulator, or
    with it, records from t = 0; one started later records from where it joined (and
    ``analyze`` says where its recording starts). quad-flight gates its start itself.
  - Failsafe (logged once per episode): the expected command did not arrive within
    ``failsafe_timeout_s`` of wall time (``startup_timeout_s`` until the first
    command was accepted, so a stack still starting up is not cut off), or the
    command publisher disappeared. Wall time is used here only, to detect a dead
    peer. The sim then steps on by itself with the failsafe command at
    ``real_time_factor`` x real time, and resynchronises (logged) as soon as a
    command answers the latest state (a restarted controller answers the latest
    state it gets).
* ``realtime``: the clock runs. From the start (or the unpause) it steps on a
  wall-clock timer at ``real_time_factor`` x real time and publishes every topic at
  its rate whether or not a controller is connected, applying the latest valid
  command whatever its stamp; before the first command, and when the latest is
  older than ``failsafe_timeout_s`` (wall time), the failsafe command (a vehicle
  with no command rests on the ground, or falls to it). With
  ``hold_until_first_command`` (read-only) it instead holds the state at t=0,
  re-sent on every topic as in lockstep, until the first valid command (an
  airborne start that must not drop before its controller answers; quad-flight
  --realtime sets it).
Failsafe command (``failsafe_mode``): ``zero`` = motors off; ``idle`` = all
rotors at ``failsafe_idle_speed_radps`` (0 = the vehicle's rotor_speed_min).

Start gate and end (both modes)
-------------------------------
* ``paused`` (bool, run-time): while true the sim publishes nothing (not even the
  state at t=0 when it starts paused), ignores motor_speeds, and its watchdog is
  idle (no re-sends, no failsafe; a failsafe or realtime step timer is stopped).
  On the change to false it publishes the state t_k at once (re-sent if t_k was
  already published: a re-sent state is the same message) and restarts its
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
* realtime: every vehicle steps on the common timer with its own latest command
  (failsafe per vehicle); with hold_until_first_command the world waits for the
  first command of any vehicle.

Start: at rest at (initial_{x,y,z}_ned_m, initial_yaw_rad); rotors at the hover
speed when airborne (z < 0), else stopped.
"""
from __future__ import annotations

import math
import re
import sys

import numpy as np

from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu, JointState, NavSatFix
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from quad_core.frames import ned_frd_to_enu_flu_unchecked
from quad_core.geodesy import ned_to_geodetic
from quad_core.vehicle import load_vehicle, vehicle_to_dict
from quad_ros import cdr
from quad_ros import conversions as conv
from quad_ros.common import RejectionCounter, run_node
from quad_ros.node_base import QuadNode
from quad_ros.param_record import ParameterRecord
from quad_ros.params import ParamSpec, StartupError, declare_parameters, warn_unknown_overrides
from quad_ros.qos import CLOCK_PUB_QOS, COMMAND_QOS, PROGRESS_QOS, STATE_DEPTH, STATE_QOS
from quad_ros.recorder_gate import FINISHED_SEC, PROGRESS_EVERY, PROGRESS_TOPIC, RecorderGate
from quad_sim.dynamics import QuadDynamics, state_to_array
from quad_sim.lockstep import RESEND_PERIOD_S, SimLoop
from quad_sim.settings import (SimSettings, failsafe_speeds, initial_state,
                               parse_start_subscribers, settings_from_values,
                               vehicle_settings)

__all__ = ['PARAMETERS', 'SimSettings', 'settings_from_values', 'vehicle_settings',
           'DynamicsNode', 'RESEND_PERIOD_S', 'WATCHDOG_PERIOD_S', 'main']

_NS = 1_000_000_000
#: The wall-clock watchdog's period [s] (failsafe detection, re-sends, realtime wait).
WATCHDOG_PERIOD_S = 0.05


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
    ParamSpec('hold_until_first_command', False, 'realtime: hold the state at t=0 (re-sent on '
              'every topic) until the first motor_speeds command, instead of stepping from '
              'the start with the failsafe command (e.g. an airborne start that must not '
              'drop before its controller answers)', read_only=True),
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
    ParamSpec('recorder_discovery_s', 3.0, 'lockstep, started without start_subscribers '
              '(by hand, not by quad-flight): the first step waits this long (wall time) '
              'for recorders to be discovered, then until every recorder seen (a '
              f'{PROGRESS_TOPIC} publisher) has reported and every subscription seen is '
              'matched, at most startup_timeout_s, so a recording started with the stack '
              'holds the flight from t = 0 [s]; 0 = no wait', min=0.0, max=60.0,
              read_only=True),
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


class _Vehicle:
    """One simulated vehicle of a DynamicsNode (the only one, or one of a world): its
    settings, dynamics, noise stream, CDR encoders (with the fixed frame ids, built once:
    frame_prefix is read-only), publishers and motor_speeds subscription. Topics are
    ``ns + name`` (ns '' or '<vehicle>/'); /clock goes through clock_pub (vehicle 0
    only: one /clock per step)."""

    def __init__(self, node: 'DynamicsNode', i: int, s: SimSettings, ns: str, seed, clock_pub):
        self.name = s.vehicles[i] if s.vehicles else ''
        self.settings = s
        self.vehicle = node._vehicle
        self.dyn = QuadDynamics(self.vehicle, s.dynamics)
        self.rng = np.random.default_rng(seed)
        self.rejections = RejectionCounter(node.get_logger(), ns + 'motor_speeds')
        fp = s.frame_prefix
        self.enc_odom_ned = cdr.OdometryNedEncoder(fp)
        self.enc_odom = cdr.OdometryEnuEncoder(fp)
        self.enc_imu = _imu_encoder(s)
        # the latest message of each topic, re-sent as it is while the state waits
        self.b_odom_ned = self.b_odom = self.b_imu = self.b_clock = self.b_gps = None
        self.m_gps = NavSatFix()
        self.pub_odom_ned = node.create_publisher(Odometry, ns + 'odom_ned', STATE_QOS)
        self.pub_odom = node.create_publisher(Odometry, ns + 'odom', STATE_QOS)
        self.pub_imu = node.create_publisher(Imu, ns + 'imu', STATE_QOS)
        self.pub_gps = node.create_publisher(NavSatFix, ns + 'gps', STATE_QOS)
        self.pub_clock = clock_pub
        self.sub = node.create_subscription(JointState, ns + 'motor_speeds',
                                            lambda m: node._on_command(i, m),
                                            COMMAND_QOS, raw=True)
        self.cmd_topic = self.sub.topic_name
        self.next_gps_ns = 0
        self.flat = None
        self.cmd = None
        self.set_initial(0)

    def set_initial(self, t_ns: int):
        """Initial state at sim time t_ns (crash flag cleared); the held command is the
        initial rotor speeds (it only matters for the IMU with motor_lag off)."""
        self.flat = state_to_array(initial_state(self.settings, self.vehicle)).tolist()
        self.cmd = self.flat[13:17]
        self.dyn.reset(t_ns * 1e-9)

    def advance(self, cmd, t_ns: int):
        """Integrate one control period from t_ns with cmd held (None: the failsafe
        command)."""
        s = self.settings
        if cmd is None:
            cmd = failsafe_speeds(s, self.vehicle)
        dyn, flat, dt_ns = self.dyn, self.flat, s.physics_dt_ns
        dt = dt_ns * 1e-9
        for i in range(s.substeps):
            dyn.time_s = (t_ns + i * dt_ns) * 1e-9   # exact time for the gusts
            flat = dyn.step_flat(flat, cmd, dt)
        self.flat = flat
        self.cmd = cmd

    def publish_state(self, t: int):
        """Publish the state at t [ns]: odom_ned first (the lockstep handshake), then
        the rest while the controller works."""
        s, f = self.settings, self.flat
        # flat state: p_ned (0:3), v_frd (3:6), q_ned_frd [w, x, y, z] (6:10), omega_frd
        # (10:13), rotor speeds (13:17); encoded straight into the messages' bytes
        p, v, q, om = f[0:3], f[3:6], f[6:10], f[10:13]
        self.b_odom_ned = self.enc_odom_ned(t, p, q, v, om)
        self.pub_odom_ned.publish(self.b_odom_ned)
        self.b_clock = cdr.clock_bytes(t)
        self.pub_clock.publish(self.b_clock)
        # The sim's own, valid state: the unvalidated exact frame map (what
        # conv.state_to_odometry_enu gives for it).
        o = ned_frd_to_enu_flu_unchecked(p, q, v, om)
        self.b_odom = self.enc_odom(t, o.p_enu_m, o.q_enu_flu, o.v_flu_mps, o.omega_flu_radps)
        self.pub_odom.publish(self.b_odom)
        self.dyn.time_s = t * 1e-9
        # The sim's own state and command (valid by construction): the unvalidated
        # flat path (specific_force_frd is its validated form).
        sf = self.dyn.specific_force_flat(f, self.cmd)
        if s.gyro_noise_std_radps or s.accel_noise_std_mps2:
            om = np.array(om) + self.rng.normal(0.0, s.gyro_noise_std_radps, 3)
            sf = np.array(sf) + self.rng.normal(0.0, s.accel_noise_std_mps2, 3)
        if any(s.gyro_bias_frd_radps):
            om = np.asarray(om) + np.array(s.gyro_bias_frd_radps)
        if any(s.accel_bias_frd_mps2):
            sf = np.asarray(sf) + np.array(s.accel_bias_frd_mps2)
        self.b_imu = self.enc_imu(t, om, sf)
        self.pub_imu.publish(self.b_imu)
        if s.gps_period_ns and t >= self.next_gps_ns:
            self.next_gps_ns = t - (t % s.gps_period_ns) + s.gps_period_ns
            p = np.array(p)
            if s.gps_noise_std_m:
                p = p + self.rng.normal(0.0, s.gps_noise_std_m, 3)
            # serialized here, once: its re-sends are then the same bytes (rmw's own
            # serializer leaves CDR padding unset, so two typed publishes of one message
            # can differ byte for byte)
            self.b_gps = serialize_message(conv.navsat_fix_message(
                t, ned_to_geodetic(p, s.home), s.frame_prefix,
                s.gps_noise_std_m if s.gps_noise_std_m else None, out=self.m_gps))
            self.pub_gps.publish(self.b_gps)

    def resend(self):
        """Publish the latest state again on every topic, odom_ned first (the same bytes:
        the same messages; gps: the latest fix)."""
        if self.b_odom_ned is None:
            return
        self.pub_odom_ned.publish(self.b_odom_ned)
        self.pub_clock.publish(self.b_clock)
        self.pub_odom.publish(self.b_odom)
        self.pub_imu.publish(self.b_imu)
        if self.b_gps is not None:
            self.pub_gps.publish(self.b_gps)

    def state_subscribers(self) -> int:
        n = sum(p.get_subscription_count()
                for p in (self.pub_odom_ned, self.pub_odom, self.pub_imu, self.pub_gps))
        return n + (self.pub_clock.get_subscription_count()
                    if self.pub_clock is not _NoPublisher else 0)

    def reconfigure(self, s: SimSettings):
        """New settings: a new dynamics model if its configuration changed (time and
        crash flag kept), a new IMU encoder if the noise did."""
        old, self.settings = self.settings, s
        if s.dynamics != old.dynamics:
            t, crashed = self.dyn.time_s, self.dyn.crashed
            self.dyn = QuadDynamics(self.vehicle, s.dynamics)
            self.dyn.reset(t)
            self.dyn.crashed = crashed
        if ((s.gyro_noise_std_radps, s.accel_noise_std_mps2)
                != (old.gyro_noise_std_radps, old.accel_noise_std_mps2)):
            self.enc_imu = _imu_encoder(s)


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


def _refuse_sim_time(params):
    """use_sim_time:=true at run time is refused as at start-up (the simulator is the
    clock source)."""
    from rcl_interfaces.msg import SetParametersResult
    for p in params:
        if p.name == 'use_sim_time' and p.value:
            return SetParametersResult(successful=False, reason=(
                'use_sim_time must stay false: the simulator is the clock source'))
    return SetParametersResult(successful=True)


class _NoPublisher:
    """Stands in for /clock on every vehicle of a world but the first: one /clock per
    step."""

    @staticmethod
    def publish(msg):
        pass


class DynamicsNode(QuadNode):
    """The simulator node (module docstring): parameters, topics and timers wired to one
    quad_sim.lockstep.SimLoop over one _Vehicle per simulated vehicle (a single vehicle
    is a world of one). It is the loop's SimIO. rclpy must be initialised."""

    def __init__(self, **kw):
        super().__init__('dynamics_node', **kw)
        if self.get_parameter('use_sim_time').value:
            raise StartupError('use_sim_time must be false: the simulator is the clock '
                               'source (its stamps are its own sim time)')
        self._values = declare_parameters(self, PARAMETERS, on_change=self._on_change)
        self.add_on_set_parameters_callback(_refuse_sim_time)
        warn_unknown_overrides(self)
        s = self._settings = settings_from_values(self._values)
        try:
            self._vehicle = load_vehicle(s.vehicle)
        except ValueError as e:
            raise StartupError(f'parameter vehicle: {e}') from None
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._pub_clock = self.create_publisher(ClockMsg, '/clock', CLOCK_PUB_QOS)
        if s.vehicles:
            # World mode: vehicle i has its own settings, gusts and noise stream.
            self._vehicles = [
                _Vehicle(self, i, vehicle_settings(s, i), s.vehicles[i] + '/',
                         [s.noise_seed, i], self._pub_clock if i == 0 else _NoPublisher)
                for i in range(len(s.vehicles))]
        else:
            self._vehicles = [_Vehicle(self, 0, s, '', s.noise_seed, self._pub_clock)]
        self.create_service(Trigger, 'reset', self._on_reset)
        # Recorder back-pressure (lockstep only: real time cannot wait).
        recorders = None
        if s.mode == 'lockstep' and s.wait_for_recorders:
            recorders = RecorderGate(s.recorder_max_lead_steps * s.control_period_ns,
                                     s.recorder_timeout_s, STATE_DEPTH * s.control_period_ns)
            self._progress_rejections = RejectionCounter(self.get_logger(), PROGRESS_TOPIC)
            self.create_subscription(Header, PROGRESS_TOPIC, self._on_progress, PROGRESS_QOS)
        self._step_timer = None          # failsafe (lockstep) or step (realtime) timer
        self._gate_timer = None
        self._loop = SimLoop(s, self, [v.cmd_topic for v in self._vehicles], recorders)
        self._param_record = ParameterRecord(
            self, now_ns=lambda: self._loop.t_ns,
            extra={'vehicle_definition': vehicle_to_dict(self._vehicle)})
        self._watchdog = self.create_timer(WATCHDOG_PERIOD_S, self._on_watchdog,
                                           clock=self._steady)
        state = self._loop.start()
        what = (f'vehicle {self._vehicle.name}' if not s.vehicles else
                f'world of {len(s.vehicles)} {self._vehicle.name} vehicles '
                f'({", ".join(s.vehicles)})')
        end = f', ends at {s.max_sim_time_ns * 1e-9:g} s' if s.max_sim_time_ns else ''
        self.get_logger().info(
            f'{s.mode}: {what}, physics {_NS / s.physics_dt_ns:g} Hz, '
            f'control {_NS / s.control_period_ns:g} Hz{end}, {state}')

    # -- callbacks: convert, validate, hand to the loop ------------------------------
    def _on_command(self, i: int, msg):
        """motor_speeds of vehicle i (CDR bytes, or a JointState from this process)."""
        if self._loop.halted:            # paused or finished: not even validated
            return
        try:
            stamp, w = _command(msg)
        except conv.MessageRejected as e:
            self._vehicles[i].rejections.reject(e.kind, str(e))
            return
        self._loop.on_command(i, stamp, w)

    def _on_progress(self, msg):
        name, sec = msg.frame_id, msg.stamp.sec
        if not name:
            self._progress_rejections.reject('name', 'a progress report without a recorder '
                                             'name (header.frame_id)')
            return
        self._loop.on_progress(name, None if sec == FINISHED_SEC
                               else sec * _NS + msg.stamp.nanosec)

    def _on_watchdog(self):
        self._loop.on_watchdog()

    def _on_step_timer(self):
        self._loop.on_step_timer()

    def _on_reset(self, request, response):
        response.message = self._loop.on_reset()
        response.success = True
        return response

    def _on_change(self, changed: dict):
        values = {**self._values, **changed}
        try:
            s = settings_from_values(values)
        except StartupError as e:
            return str(e)
        self._values, self._settings = values, s
        for i, v in enumerate(self._vehicles):
            v.reconfigure(vehicle_settings(s, i) if s.vehicles else s)
        self._loop.reconfigure(s)
        return None

    # -- SimIO (quad_sim.lockstep) ------------------------------------------------
    def advance(self, i, cmd, t_ns):
        self._vehicles[i].advance(cmd, t_ns)

    def publish(self, i, t_ns):
        self._vehicles[i].publish_state(t_ns)

    def resend(self, i):
        self._vehicles[i].resend()

    def reset(self, i, t_ns):
        self._vehicles[i].set_initial(t_ns)

    def command_publishers(self, i):
        return self.count_publishers(self._vehicles[i].cmd_topic)

    def state_subscribers(self, i):
        return self._vehicles[i].state_subscribers()

    def missing_subscribers(self) -> list:
        """start_subscribers entries this node does not see (graph) or has not matched.
        A launcher seeing a subscription does not prove the simulator does: discovery
        runs per pair of processes, and a lost first reply is only repeated at the next
        announcement, seconds later (measured: a recorder that missed the start, or
        never got /clock)."""
        pubs = {p.topic_name: p for v in self._vehicles
                for p in (v.pub_odom_ned, v.pub_odom, v.pub_imu, v.pub_gps)}
        pubs['/clock'] = self._pub_clock
        out = []
        for topic, n in self._settings.start_subscribers:
            seen = self.count_subscribers(topic)
            matched = pubs[topic].get_subscription_count() if topic in pubs else seen
            if min(seen, matched) < n:
                out.append(f'{topic} {min(seen, matched)}/{n}')
        return out

    def recorders_not_ready(self, reported) -> list:
        out = []
        for info in self.get_publishers_info_by_topic(PROGRESS_TOPIC):
            fqn = info.node_namespace.rstrip('/') + '/' + info.node_name
            if fqn not in reported:
                out.append(f'{fqn} (no progress report yet)')
        if not out and not reported:
            return []                    # no recorder seen: nothing to wait for
        for v in self._vehicles:
            for p in (v.pub_odom_ned, v.pub_odom, v.pub_imu, v.pub_gps, self._pub_clock):
                seen, matched = self.count_subscribers(p.topic_name), p.get_subscription_count()
                if matched < seen:
                    out.append(f'{p.topic_name} {matched}/{seen} matched')
        return sorted(set(out))

    def reject(self, i, kind, text):
        (self._progress_rejections if i is None else
         self._vehicles[i].rejections).reject(kind, text)

    def info(self, text, throttle_s=None):
        if throttle_s is None:
            self.get_logger().info(text)
        else:
            self.get_logger().info(text, throttle_duration_sec=throttle_s)

    def warning(self, text, throttle_s=None):
        if throttle_s is None:
            self.get_logger().warning(text)
        else:
            self.get_logger().warning(text, throttle_duration_sec=throttle_s)

    def start_step_timer(self, period_s):
        self._step_timer = self.create_timer(period_s, self._on_step_timer, clock=self._steady)

    def stop_step_timer(self):
        self.destroy_timer(self._step_timer)
        self._step_timer = None

    def pause_step_timer(self):
        self._step_timer.cancel()

    def resume_step_timer(self):
        self._step_timer.reset()

    def start_gate_timer(self):
        self._gate_timer = self.create_timer(0.02, self._loop.on_gate_timer, clock=self._steady)

    def stop_gate_timer(self):
        self.destroy_timer(self._gate_timer)
        self._gate_timer = None

    # -- introspection (tests) ----------------------------------------------
    @property
    def rejection_counts(self) -> dict:
        """{kind: count}; world mode: {vehicle: {kind: count}}."""
        if not self._settings.vehicles:
            return self._vehicles[0].rejections.counts
        return {v.name: v.rejections.counts for v in self._vehicles}



def main(args=None) -> int:
    return run_node(DynamicsNode, args, prog='dynamics_node', description=__doc__.split('\n\n')[0]
                    + '\nSee the module docstring of quad_sim.node for topics and modes.',
                    specs=PARAMETERS)


if __name__ == '__main__':
    sys.exit(main())

"""Synthetic flight recordings with known injected errors (for tests and benchmarks).

A circle at constant altitude (NED), the stack's topics at a common rate in lockstep:
``/clock``, ``<ns>/odom_ned`` (nav_msgs/Odometry map_ned -> base_link_frd, twist in FRD),
``<ns>/setpoint`` (a one-point MultiDOFJointTrajectory horizon per odometry stamp, or every
``setpoint_every``-th stamp), ``<ns>/motor_speeds`` (JointState rotor_0..3, stamp = the
odometry stamp it answers) and one ``<ns>/plan`` (nav_msgs/Path, ENU 'map') at the start.
Messages are encoded with quad_ros.conversions (the stack's encoders) and written with
:class:`quad_record.bag.BagWriter` (rosbag2 layout). Log time = sim time (the recorder with
use_sim_time), publish time = a wall clock running at 1/rtf of sim time.

The odometry is the reference plus the errors of :class:`SyntheticFlight` (position and
velocity offsets per axis ``a * sin(2 pi f t + phase)``; an attitude error q_err = ZYX
(roll, 0, yaw) rotation applied in the body frame, q = q_des (x) q_err), so the expected
error statistics can be recomputed from the returned :class:`FlightTruth`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from quad_core.frames import euler_zyx_to_quat, quat_multiply, quat_to_dcm, yaw_to_quat


@dataclass(frozen=True)
class SyntheticFlight:
    """rate_hz: odometry/clock/motor rate; duration_s; radius_m, omega_radps, altitude_m:
    the circle p_ref = (R cos wt, R sin wt, -h) NED; yaw_des = w t (wrapped); the desired
    attitude is level with that yaw (a synthetic reference, not a flatness one).
    pos_err_amp_m / vel_err_amp_mps: (3,) amplitudes of the injected sinusoidal errors
    (frequencies err_freq_hz, phases err_phase_rad per axis); yaw_err_amp_rad and
    roll_err_amp_rad: amplitudes of the attitude error rotations (frequency att_freq_hz).
    motor_sat_every: every n-th motor command has rotor_0 at motor_max_radps (0 = never).
    drop_odom: (start_index, count) samples left out (all topics but the plan).
    log_jitter_ns: every second message of a topic is logged this much after its stamp
      (a recorder logs with the latest /clock at arrival: a tick late now and then).
    setpoint_every: a setpoint message every n-th stamp (1 = lockstep at every odometry).
    rtf: real-time factor of the simulated run (wall clock = sim / rtf).
    vehicle: name for quad_core.vehicle.load_vehicle (mass for the thrust feed-forward,
    mixer for the setpoints' rotor speeds).
    extra_topics: ((topic, type), ...) extra channels with one opaque message each;
    type_overrides: role -> schema name written instead (unknown-type recordings).
    """
    rate_hz: float = 500.0
    duration_s: float = 2.0
    radius_m: float = 1.0
    omega_radps: float = 1.0
    altitude_m: float = 1.0
    t0_s: float = 10.0
    pos_err_amp_m: tuple = (0.01, 0.02, 0.005)
    vel_err_amp_mps: tuple = (0.03, 0.01, 0.02)
    err_freq_hz: tuple = (1.3, 0.7, 2.1)
    err_phase_rad: tuple = (0.0, 0.5, 1.0)
    yaw_err_amp_rad: float = 0.05
    roll_err_amp_rad: float = 0.02
    att_freq_hz: float = 0.9
    hover_radps: float = 1800.0
    motor_max_radps: float = 2500.0
    motor_sat_every: int = 10
    drop_odom: tuple = (0, 0)
    log_jitter_ns: int = 0
    setpoint_every: int = 1
    rtf: float = 2.0
    namespace: str = '/quad1'
    wall_t0_ns: int = 1_700_000_000_000_000_000
    plan_points: int = 200
    vehicle: str = 'crazyflie'
    extra_topics: tuple = ()
    type_overrides: dict = field(default_factory=dict)


@dataclass(frozen=True)
class FlightTruth:
    """What was written, per odometry sample (N rows): t_ns, p_ref/p_odom (N, 3) NED,
    v_ref/v_odom_ned (N, 3), q_des/q_odom (N, 4) [w, x, y, z], yaw_des (N,) flat yaw,
    motors (N, 4) [rad/s]; counts per topic; sim_span_s / wall_span_s of /clock."""
    t_ns: np.ndarray
    p_ref: np.ndarray
    p_odom: np.ndarray
    v_ref: np.ndarray
    v_odom_ned: np.ndarray
    q_des: np.ndarray
    q_odom: np.ndarray
    yaw_des: np.ndarray
    motors: np.ndarray
    counts: dict
    sim_span_s: float
    wall_span_s: float


def write_synthetic_flight(path, cfg: SyntheticFlight = SyntheticFlight(), overwrite: bool = False,
                           options=None, motor_fn=None, state_rotor_speeds: str = 'zeros') -> FlightTruth:
    """Write the recording to ``path`` (one .mcap) and return its truth.

    motor_fn(t_s, state, setpoint) -> (4,) rad/s, optional: a stand-in controller whose
    outputs are recorded as motor_speeds instead of the default hover + sinusoid pattern.
    ``state`` / ``setpoint`` are decoded back from the serialized odometry / setpoint with
    quad_record.analyze.MessageDecoder (quad_ros.conversions), as the controller-in-the-loop
    replay decodes them; the state's rotor_speeds_radps is zeros (Odometry has none) or,
    with state_rotor_speeds='command', the previous command (the replay's --rotor-speeds
    options of the same names). Needs setpoint_every == 1."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry, Path
    from rclpy.serialization import serialize_message
    from trajectory_msgs.msg import MultiDOFJointTrajectory

    from quad_core.types import MotorCommand, Setpoint, TrajectorySample, VehicleState
    from quad_core.vehicle import load_vehicle
    from quad_record.bag import BagWriter, BagWriterOptions, QosProfile, TopicInfo
    from quad_record.msgdefs import MessageDefinition
    from quad_ros import conversions as conv

    veh = load_vehicle(cfg.vehicle)
    ns = cfg.namespace.rstrip('/')
    topics = {'clock': ('/clock', 'rosgraph_msgs/msg/Clock'),
              'odom_ned': (f'{ns}/odom_ned', 'nav_msgs/msg/Odometry'),
              'setpoint': (f'{ns}/setpoint', 'trajectory_msgs/msg/MultiDOFJointTrajectory'),
              'motor_speeds': (f'{ns}/motor_speeds', 'sensor_msgs/msg/JointState'),
              'planned_path': (f'{ns}/planned_path', 'nav_msgs/msg/Path')}
    opts = options or BagWriterOptions(overwrite=overwrite)
    rel = QosProfile(depth=10)
    latched = QosProfile(depth=1, durability='transient_local')
    counts = {}
    dec = None
    if motor_fn is not None:
        from quad_record.decode import MessageDecoder
        dec = MessageDecoder(veh)
        if cfg.setpoint_every != 1:
            raise ValueError('motor_fn needs setpoint_every == 1')
    with BagWriter(path, opts) as bag:
        for role, (name, typ) in topics.items():
            typ = cfg.type_overrides.get(role, typ)
            d = None if typ == topics[role][1] else MessageDefinition(typ, 'ros2msg', '# unknown\n')
            bag.add_topic(TopicInfo(name, typ, (latched if role == 'planned_path' else rel,), definition=d))
            counts[name] = 0
        for name, typ in cfg.extra_topics:
            bag.add_topic(TopicInfo(name, typ, (rel,), definition=MessageDefinition(typ, 'ros2msg', '')))
            counts[name] = 0
        t0_ns = int(round(cfg.t0_s * 1e9))

        def put(name, msg_or_bytes, t_ns):
            data = msg_or_bytes if isinstance(msg_or_bytes, bytes) else serialize_message(msg_or_bytes)
            wall = cfg.wall_t0_ns + int(round((t_ns - t0_ns) / cfg.rtf))
            bag.write(name, data, t_ns + (cfg.log_jitter_ns if counts[name] % 2 else 0), wall)
            counts[name] += 1
            return data

        dt_ns = int(round(1e9 / cfg.rate_hz))
        n = int(round(cfg.duration_s * cfg.rate_hz))
        R, w, h = cfg.radius_m, cfg.omega_radps, cfg.altitude_m
        # plan: the circle in ENU 'map' (x East, y North, z Up), stamped at the start
        plan = Path()
        plan.header.frame_id = 'map'
        conv.ns_to_time(t0_ns, plan.header.stamp)
        for k in range(cfg.plan_points):
            tk = cfg.duration_s * k / max(1, cfg.plan_points - 1)
            ps = PoseStamped()
            ps.header.frame_id = 'map'
            ps.pose.position.x = R * math.sin(w * tk)
            ps.pose.position.y = R * math.cos(w * tk)
            ps.pose.position.z = h
            ps.pose.orientation.w = 1.0
            plan.poses.append(ps)
        put(topics['planned_path'][0], plan, t0_ns)
        for name, _ in cfg.extra_topics:
            put(name, b'\x00\x01\x00\x00' + bytes(8), t0_ns)

        rows = {k: [] for k in ('t', 'p_ref', 'p', 'v_ref', 'v', 'q_des', 'q', 'yaw', 'm')}
        d0, dn = cfg.drop_odom
        A = np.array(cfg.pos_err_amp_m, float)
        B = np.array(cfg.vel_err_amp_mps, float)
        F = np.array(cfg.err_freq_hz, float)
        PH = np.array(cfg.err_phase_rad, float)
        z3 = np.zeros(3)
        prev = np.zeros(4)
        for i in range(n):
            if d0 <= i < d0 + dn:
                continue
            t_ns = t0_ns + i * dt_ns
            t = (t_ns - t0_ns) * 1e-9
            put('/clock', conv.clock_message(t_ns), t_ns)
            p_ref = np.array([R * math.cos(w * t), R * math.sin(w * t), -h])
            v_ref = np.array([-R * w * math.sin(w * t), R * w * math.cos(w * t), 0.0])
            a_ref = np.array([-R * w * w * math.cos(w * t), -R * w * w * math.sin(w * t), 0.0])
            yaw = math.atan2(math.sin(w * t), math.cos(w * t))
            q_des = yaw_to_quat(yaw)
            s = np.sin(2 * math.pi * F * t + PH)
            p = p_ref + A * s
            v_ned = v_ref + B * s
            sa = math.sin(2 * math.pi * cfg.att_freq_hz * t)
            q_err = euler_zyx_to_quat((cfg.roll_err_amp_rad * sa, 0.0, cfg.yaw_err_amp_rad * sa))
            q = quat_multiply(q_des, q_err)
            v_frd = quat_to_dcm(q).T @ v_ned
            sp_bytes = None
            if cfg.setpoint_every and i % cfg.setpoint_every == 0:
                flat = TrajectorySample(0.0, p_ref, v_ref, a_ref, z3, z3, yaw, w, 0.0)
                sp = Setpoint(flat, q_des, np.array([0.0, 0.0, w]), z3, veh.weight_n, z3,
                              np.full(4, veh.hover_rotor_speed_radps))
                sp_bytes = put(topics['setpoint'][0],
                               conv.setpoints_to_trajectory([sp], t_ns, offsets_ns=[0]), t_ns)
            st = VehicleState(p, v_frd, q, z3, np.zeros(4))
            od_bytes = put(topics['odom_ned'][0], conv.state_to_odometry_ned(st, t_ns), t_ns)
            if motor_fn is not None:
                # decode the bytes as written, like the node / the replay harness do
                _, st_dec = dec.odom(dec._deser(od_bytes, Odometry))
                if state_rotor_speeds == 'command':
                    st_dec = VehicleState(st_dec.p_ned_m, st_dec.v_frd_mps, st_dec.q_ned_frd,
                                          st_dec.omega_frd_radps, prev)
                _, pts = dec.setpoint(dec._deser(sp_bytes, MultiDOFJointTrajectory))
                m = np.asarray(motor_fn(t_ns * 1e-9, st_dec, pts[0].setpoint), dtype=float)
            else:
                m = cfg.hover_radps + 100.0 * np.sin(2 * math.pi * 0.5 * t + np.arange(4))
                if cfg.motor_sat_every and i % cfg.motor_sat_every == 0:
                    m[0] = cfg.motor_max_radps
            put(topics['motor_speeds'][0], conv.motor_command_to_joint_state(MotorCommand(m), t_ns), t_ns)
            prev = m
            for k, val in (('t', t_ns), ('p_ref', p_ref), ('p', p), ('v_ref', v_ref), ('v', v_ned),
                           ('q_des', q_des), ('q', q), ('yaw', yaw), ('m', m)):
                rows[k].append(val)
    t_arr = np.array(rows['t'], dtype=np.int64)
    span = (t_arr[-1] - t_arr[0]) * 1e-9 if len(t_arr) > 1 else 0.0
    return FlightTruth(t_arr, np.array(rows['p_ref']), np.array(rows['p']), np.array(rows['v_ref']),
                       np.array(rows['v']), np.array(rows['q_des']), np.array(rows['q']),
                       np.array(rows['yaw']), np.array(rows['m']), counts, span, span / cfg.rtf)


__all__ = ['SyntheticFlight', 'FlightTruth', 'write_synthetic_flight']

"""quad_sim.settings: the simulator's validated settings, ROS-free.

``SimSettings`` is what the parameters of ``dynamics_node`` (quad_sim.node.PARAMETERS)
mean once checked together (units in the names); ``vehicle_settings`` gives one vehicle
of a world its own, ``initial_state`` and ``failsafe_speeds`` what the simulator starts
from and falls back to. Used by the node and by quad_sim.lockstep."""
from __future__ import annotations

from dataclasses import dataclass, replace

from quad_core.geodesy import GeoPoint
from quad_core.types import VehicleState
from quad_core.vehicle import VehicleParams
from quad_ros.params import StartupError
from quad_sim.dynamics import DynamicsConfig, GustConfig

__all__ = ['SimSettings', 'settings_from_values', 'vehicle_settings', 'initial_state',
           'failsafe_speeds', 'parse_start_subscribers']

_NS = 1_000_000_000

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
    hold_until_first_command: bool = False   # realtime only
    wait_for_recorders: bool = True
    recorder_max_lead_steps: int = 200
    recorder_timeout_s: float = 5.0
    recorder_discovery_s: float = 0.0   # lockstep: first-step wait for recorders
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
        hold_until_first_command=bool(v['hold_until_first_command']),
        wait_for_recorders=bool(v['wait_for_recorders']),
        recorder_max_lead_steps=int(v['recorder_max_lead_steps']),
        recorder_timeout_s=float(v['recorder_timeout_s']),
        recorder_discovery_s=float(v['recorder_discovery_s']),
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

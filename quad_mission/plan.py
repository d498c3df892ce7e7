"""The nodes of one run (no ROS import): which node runs in which namespace with which
params file and overrides (NodeSpec), per vehicle (Vehicle), and the topics the
simulator publishes (sim_topics).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import yaml

from quad_mission.scenarios import ROLES, Scenario

__all__ = ['ros_value', 'NodeSpec', 'Vehicle', 'plan_vehicles', 'plan_nodes',
           'REALTIME_CONTROL_RATE_HZ', 'SIM_TOPICS', 'sim_topics']

#: Planner parameters holding positions (in its input_frame), shifted per vehicle.
_PLANNER_POSITIONS = ('center_m', 'line_end_m', 'waypoints_m')


#: Control rate of --realtime runs [Hz] (lockstep runs use the scenario's, 500 Hz).
REALTIME_CONTROL_RATE_HZ = 250


def ros_value(v) -> str:
    """A Python value as a ``-p name:=value`` string (rcl parses it as YAML)."""
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, (list, tuple)):
        return '[' + ', '.join(ros_value(x) for x in v) + ']'
    s = str(v)
    try:
        plain = yaml.safe_load(s) == s and s.strip() == s and ',' not in s and s != ''
    except yaml.YAMLError:
        plain = False
    return s if plain else "'" + s.replace("'", "''") + "'"


@dataclass(frozen=True)
class NodeSpec:
    """One node to run: its role, namespace ('' = root), the params file and -p overrides
    (name -> value), and any extra remaps ('from:=to')."""
    role: str
    namespace: str
    params_file: Path
    overrides: tuple = ()
    remaps: tuple = ()

    @property
    def node_name(self) -> str:
        return ROLES[self.role][3]

    @property
    def label(self) -> str:
        return f'{self.namespace.strip("/")}/{self.node_name}'.strip('/').replace('/', '.')

    @property
    def fqn(self) -> str:
        ns = self.namespace.rstrip('/')
        return f'{ns}/{self.node_name}' if ns else f'/{self.node_name}'

    def ros_args(self) -> list[str]:
        a = ['--ros-args', '-r', f'__ns:={self.namespace or "/"}',
             '--params-file', str(self.params_file)]
        for r in self.remaps:
            a += ['-r', r]
        for k, v in self.overrides:
            a += ['-p', f'{k}:={ros_value(v)}']
        return a


@dataclass(frozen=True)
class Vehicle:
    """One vehicle of the run: namespace ('' or '/uav1'), frame prefix, offset East [m]."""
    namespace: str
    frame_prefix: str
    offset_east_m: float

    @property
    def name(self) -> str:
        """The vehicle's name in the simulator's world mode ('uav1'; '' for one vehicle)."""
        return self.namespace.strip('/')


def _shift_positions(values: dict, frame: str, east_m: float) -> dict:
    """Planner position parameters shifted ``east_m`` metres East (in their input_frame:
    NED y or ENU x)."""
    out = {}
    axis = 1 if frame == 'ned' else 0
    for k in _PLANNER_POSITIONS:
        if k in values:
            a = [float(x) for x in values[k]]
            for i in range(axis, len(a), 3):
                a[i] += east_m
            out[k] = a
    return out


def plan_vehicles(n: int, namespace: str, spacing_m: float) -> list[Vehicle]:
    ns = namespace.strip('/')
    if n == 1:
        return [Vehicle(f'/{ns}' if ns else '', f'{ns}/' if ns else '', 0.0)]
    base = ns or 'uav'
    return [Vehicle(f'/{base}{k}', f'{base}{k}/', (k - 1) * spacing_m) for k in range(1, n + 1)]


def _hover_speed_radps(vehicle: str) -> float:
    from quad_core.vehicle import load_vehicle
    return float(load_vehicle(vehicle).hover_rotor_speed_radps)


def plan_nodes(scenario: Scenario, vehicles: list[Vehicle], vehicle: str, *, realtime: bool,
               record: bool, output: Path | None, overwrite: bool,
               extra: dict | None = None, duration_s: float | None = None) -> list[NodeSpec]:
    """The nodes of a run, in start order: recorder, per vehicle planner and controller,
    then the ONE simulator. It starts paused (the start gate, see :func:`run`) and, given
    ``duration_s``, stops stepping by itself at that sim time (max_sim_time_s). One
    vehicle: the simulator in the vehicle's namespace; several: one world-mode simulator
    at the root simulating all of them (``vehicles`` = their names, one /clock)."""
    extra = extra or {}
    specs = []
    pf = scenario.path
    if record:
        ov = {'output': str(output), 'overwrite': bool(overwrite), 'use_sim_time': True,
              # Catch the topics of nodes started after the recorder quickly.
              'discovery_period_s': 0.1,
              # The recording carries its scenario file (quad_record.provenance).
              'attachments': [str(pf)], **extra.get('recorder', {})}
        specs.append(NodeSpec('recorder', '', pf, tuple(ov.items())))
    sim_p = scenario.node_params('sim')
    pl_p = scenario.node_params('planner')
    frame = pl_p.get('input_frame', 'ned')
    for v in vehicles:
        pov = {'vehicle': vehicle}
        cov = {'vehicle': vehicle}
        if v.frame_prefix:          # their published frames, like the simulator's (REP-105)
            pov['frame_prefix'] = cov['frame_prefix'] = v.frame_prefix
        if v.offset_east_m:
            from quad_planner.planning import PARAMETERS, ned_default
            full = {k: pl_p.get(k, ned_default(k, frame)) for k in _PLANNER_POSITIONS
                    if k in PARAMETERS}
            pov.update(_shift_positions(full, frame, v.offset_east_m))
        if realtime:
            # Python nodes at 500 Hz do not keep up with the wall clock on a 2-core machine
            # (late commands destabilise the vehicle): control at 250 Hz, the planner's
            # setpoint grid with it (override both with --set).
            pov['horizon_dt_s'] = 1.0 / REALTIME_CONTROL_RATE_HZ
        pov.update(extra.get('planner', {}))
        cov.update(extra.get('controller', {}))
        specs.append(NodeSpec('planner', v.namespace, pf, tuple(pov.items())))
        specs.append(NodeSpec('controller', v.namespace, pf, tuple(cov.items())))
    sov = {'vehicle': vehicle, 'paused': True}
    if duration_s is not None:
        sov['max_sim_time_s'] = float(duration_s)
    if len(vehicles) > 1:
        x0, y0, z0 = (float(sim_p.get(f'initial_{a}_ned_m', 0.0)) for a in 'xyz')
        sov['vehicles'] = [v.name for v in vehicles]
        sov['initial_positions_ned_m'] = [c for v in vehicles
                                          for c in (x0, y0 + v.offset_east_m, z0)]
        sim_ns = ''
    else:
        sim_ns = vehicles[0].namespace
        if vehicles[0].frame_prefix:
            sov['frame_prefix'] = vehicles[0].frame_prefix
    if realtime:
        sov['mode'] = 'realtime'
        sov['real_time_factor'] = 1.0
        # A command later than failsafe_timeout_s (a loaded machine; in world mode a
        # vehicle whose controller has not answered yet) gives the failsafe command: at
        # hover speed instead of motors off, so the vehicle does not drop meanwhile.
        sov['failsafe_mode'] = 'idle'
        sov['failsafe_idle_speed_radps'] = _hover_speed_radps(vehicle)
        sov['control_rate_hz'] = REALTIME_CONTROL_RATE_HZ
        # The mission's vehicle starts airborne and its controller is up (the start
        # gate saw it): hold t = 0 until its first command rather than step the first
        # ticks with the failsafe command.
        sov['hold_until_first_command'] = True
    sov.update(extra.get('sim', {}))
    specs.append(NodeSpec('sim', sim_ns, pf, tuple(sov.items())))
    return specs


#: The simulator's state topics (relative; per vehicle in world mode), their types and
#: quad_ros.qos profiles.
SIM_TOPICS = (('odom_ned', 'nav_msgs.msg', 'Odometry', 'STATE_QOS'),
              ('odom', 'nav_msgs.msg', 'Odometry', 'STATE_QOS'),
              ('imu', 'sensor_msgs.msg', 'Imu', 'STATE_QOS'),
              ('gps', 'sensor_msgs.msg', 'NavSatFix', 'STATE_QOS'))


def sim_topics(specs: list[NodeSpec]) -> list[tuple[str, str, str, str]]:
    """(absolute topic, module, type, qos name) of everything the simulator(s) of ``specs``
    publish: per vehicle (its ``vehicles`` in world mode) the state topics, and /clock."""
    out = []
    for s in specs:
        if s.role == 'sim':
            ns = s.namespace.rstrip('/')
            names = dict(s.overrides).get('vehicles') or ['']
            for v in names:
                base = f'{ns}/{v}' if v else ns
                out += [(f'{base}/{t}', m, c, q) for t, m, c, q in SIM_TOPICS]
            out.append(('/clock', 'rosgraph_msgs.msg', 'Clock', 'CLOCK_PUB_QOS'))
    return out

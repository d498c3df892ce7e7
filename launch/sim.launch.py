"""Launch one quad_flight scenario on a full ROS 2 install (the ``quad-flight`` command's
node graph, for ``ros2 launch``)::

    ros2 launch quad_flight sim.launch.py
    ros2 launch quad_flight sim.launch.py scenario:=figure8 vehicle:=x500 namespace:=uav1
    ros2 launch quad_flight sim.launch.py scenario:=/path/to/my_scenario.yaml record:=false
    ros2 launch quad_flight sim.launch.py scenario:=figure8 vehicles:=3 spacing:=2.0

Arguments (the same names as quad-flight's options):
  scenario  built-in scenario name (share/quad_flight/scenarios/<name>.yaml) or a params
            file path (default takeoff_land)
  vehicle   built-in vehicle name or vehicle YAML file (default crazyflie)
  namespace ROS namespace of the vehicle (default: none); frame ids get '<namespace>/'
  realtime  true: the simulator steps on the wall clock; false: lockstep (default false)
  record    true: run the recorder, writing runs/<name>.mcap under the current directory
            (default true); analyse it afterwards with ``analyze runs/<name>.mcap -o DIR``
  name      recording name (default <scenario>-<UTC time>)
  vehicles  number of vehicles (default 1). N > 1: one world-mode simulator at the root
            simulating uav1..uavN (or <namespace>1..N), a planner and a controller per
            vehicle in its namespace, starts and paths offset East by ``spacing``: the
            nodes and parameters of ``quad-flight --vehicles N`` (quad_mission.plan.plan_nodes)
  spacing   East offset between vehicles [m] (default 3.0)

The scenario file is a ROS 2 params file (``/**/<node>: ros__parameters:``) given to every
node, so the nodes get exactly the parameters quad-flight gives them. Unlike quad-flight,
the launch runs until Ctrl-C (no --duration; the planner holds its last point when a finite
trajectory ends), does not send the goal of the 'goal' scenario (publish one on goal_pose
yourself), and has no start gate of its own: the simulator is started SIM_START_DELAY_S
after the others, and its first step waits for the recorders it discovers (quad_sim.node:
recorder_discovery_s, then their progress reports), so the recording holds the flight from
t = 0 as with nodes started by hand (test_standalone flies the four nodes started at
once). On Ctrl-C launch stops all nodes; the recorder finishes its file.
"""
import os
from datetime import datetime, timezone

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, TimerAction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'quad_flight'
SIM_START_DELAY_S = 3.0

#: name -> (default, description). Keep in step with quad_mission.cli's options.
ARGUMENTS = {
    'scenario': ('takeoff_land', 'scenario name or params file path'),
    'vehicle': ('crazyflie', 'built-in vehicle name or vehicle YAML file'),
    'namespace': ('', 'ROS namespace of the vehicle (frame ids get <namespace>/)'),
    'realtime': ('false', 'true: step on the wall clock; false: lockstep'),
    'record': ('true', 'record all topics to runs/<name>.mcap'),
    'name': ('', 'recording name (default <scenario>-<UTC time>)'),
    'vehicles': ('1', 'number of vehicles (N > 1: one world-mode simulator, namespaces uav1..N)'),
    'spacing': ('3.0', 'East offset between vehicles [m]'),
}


def _flag(value: str, what: str) -> bool:
    v = value.strip().lower()
    if v in ('true', '1', 'yes', 'on'):
        return True
    if v in ('false', '0', 'no', 'off', ''):
        return False
    raise RuntimeError(f'{what}:={value!r}: expected true or false')


def scenario_file(value: str) -> str:
    """The params file of a scenario name (installed share/quad_flight/scenarios) or path."""
    if value.endswith(('.yaml', '.yml')) or os.sep in value:
        path = os.path.abspath(os.path.expanduser(value))
    else:
        folder = os.path.join(get_package_share_directory(PACKAGE), 'scenarios')
        path = os.path.join(folder, value + '.yaml')
        if not os.path.isfile(path):
            known = sorted(f[:-5] for f in os.listdir(folder) if f.endswith('.yaml')) \
                if os.path.isdir(folder) else []
            raise RuntimeError(f'unknown scenario {value!r} (known: {", ".join(known)})')
    if not os.path.isfile(path):
        raise RuntimeError(f'scenario file {path} does not exist')
    return path


def _nodes(context):
    get = {k: LaunchConfiguration(k).perform(context) for k in ARGUMENTS}
    params_file = scenario_file(get['scenario'])
    vehicle = get['vehicle']
    if vehicle.endswith(('.yaml', '.yml')) or os.sep in vehicle:
        vehicle = os.path.abspath(os.path.expanduser(vehicle))
    ns = get['namespace'].strip().strip('/')
    realtime = _flag(get['realtime'], 'realtime')
    record = _flag(get['record'], 'record')
    scenario = os.path.splitext(os.path.basename(params_file))[0]
    name = get['name'] or (f'{scenario}-'
                           f'{datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")}')

    try:
        n_vehicles = int(get['vehicles'])
        spacing = float(get['spacing'])
    except ValueError:
        raise RuntimeError(f"vehicles:={get['vehicles']!r} / spacing:={get['spacing']!r}: "
                           'expected an integer and a number') from None
    if not 1 <= n_vehicles <= 16 or not spacing >= 0.0:
        raise RuntimeError(f'vehicles must be 1..16 and spacing >= 0, got {n_vehicles}, '
                           f'{spacing}')

    actions = []
    if record:
        out = os.path.join(os.getcwd(), 'runs', name + '.mcap')
        os.makedirs(os.path.dirname(out), exist_ok=True)
        actions.append(Node(package=PACKAGE, executable='recorder', output='screen',
                            parameters=[params_file, {'output': out, 'use_sim_time': True,
                                                      'discovery_period_s': 0.1}]))
    if n_vehicles == 1:
        sim = {'vehicle': vehicle}
        if ns:
            sim['frame_prefix'] = ns + '/'
        if realtime:
            sim.update({'mode': 'realtime', 'real_time_factor': 1.0})
        for exe in ('planner_node', 'controller_node'):
            actions.append(Node(package=PACKAGE, executable=exe, namespace=ns, output='screen',
                                parameters=[params_file, {'vehicle': vehicle}]))
        sim_node = Node(package=PACKAGE, executable='dynamics_node', namespace=ns,
                        output='screen', parameters=[params_file, sim])
    else:
        # quad-flight's own plan (per-vehicle offsets of starts and paths, world mode),
        # without its start gate and end: the simulator unpaused, no max_sim_time_s.
        from quad_mission.plan import plan_nodes, plan_vehicles
        from quad_mission.scenarios import ROLES, load_scenario
        specs = plan_nodes(load_scenario(params_file),
                           plan_vehicles(n_vehicles, ns, spacing), vehicle,
                               realtime=realtime, record=False, output=None, overwrite=False)
        sim_node = None
        for s in specs:
            over = {k: v for k, v in s.overrides if k not in ('paused', 'max_sim_time_s')}
            node = Node(package=PACKAGE, executable=ROLES[s.role][0],
                        namespace=s.namespace.strip('/'), output='screen',
                        parameters=[params_file, over])
            if s.role == 'sim':
                sim_node = node
            else:
                actions.append(node)
    # The simulator last: its lockstep starts as soon as it sees a controller, so give the
    # recorder, planner and controller time to come up and discover each other first.
    actions.append(TimerAction(period=SIM_START_DELAY_S, actions=[sim_node]))
    return actions


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(k, default_value=d, description=desc)
         for k, (d, desc) in ARGUMENTS.items()]
        + [OpaqueFunction(function=_nodes)])

"""launch/sim.launch.py and the scenario params files, without a ROS 2 install.

``launch`` / ``launch_ros`` are not on PyPI, so the launch file is (1) parsed with ast and
(2) executed against small stand-ins of the launch API that record what it builds, with
``get_package_share_directory`` pointing at a share/ tree assembled from setup.py's own
data_files (setup() is captured, not run): so the test checks the file where ``colcon
build`` would install it, finding the scenarios where setup.py installs them.

Scenario files: valid ROS 2 params files (``/**/<node>: ros__parameters:``) whose every
parameter is declared by the node it addresses -- checked by instantiating the real nodes
in this process with ``--params-file`` and reading the values back -- and which the
quad-flight CLI loads. The parameter names quad-flight and the launch file pass with -p are
checked against the same nodes.
"""
from __future__ import annotations

import ast
import re
import shutil
import sys
import types
from pathlib import Path

import pytest
import yaml

from quad_mission import cli
from quad_mission import plan, scenarios

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / 'launch' / 'sim.launch.py'
SCENARIOS = sorted((ROOT / 'quad_mission' / 'scenarios').glob('*.yaml'))
REQUIRED_ARGS = {'scenario', 'vehicle', 'namespace', 'realtime', 'record'}


# ---------------------------------------------------------------------------
# setup.py, captured
# ---------------------------------------------------------------------------

@pytest.fixture(scope='module')
def setup_kwargs():
    import os

    import setuptools
    captured = {}
    old_setup, old_cwd = setuptools.setup, os.getcwd()
    setuptools.setup = lambda **kw: captured.update(kw)
    try:
        os.chdir(ROOT)
        code = compile((ROOT / 'setup.py').read_text(), str(ROOT / 'setup.py'), 'exec')
        exec(code, {'__file__': str(ROOT / 'setup.py'), '__name__': 'setup'})
    finally:
        setuptools.setup = old_setup
        os.chdir(old_cwd)
    return captured


@pytest.fixture(scope='module')
def console_scripts(setup_kwargs) -> set:
    return {e.split('=')[0].strip() for e in setup_kwargs['entry_points']['console_scripts']}


@pytest.fixture(scope='module')
def share_dir(setup_kwargs, tmp_path_factory) -> Path:
    """The install prefix as setup.py's data_files lay it out (share/quad_flight/...)."""
    prefix = tmp_path_factory.mktemp('install')
    for dest, files in setup_kwargs['data_files']:
        d = prefix / dest
        d.mkdir(parents=True, exist_ok=True)
        for f in files:
            shutil.copy(ROOT / f, d)
    return prefix / 'share' / 'quad_flight'


def test_setup_installs_launch_file_and_scenarios(share_dir, setup_kwargs):
    assert (share_dir / 'launch' / 'sim.launch.py').is_file()
    installed = sorted(p.name for p in (share_dir / 'scenarios').glob('*.yaml'))
    assert installed == [p.name for p in SCENARIOS] and len(installed) >= 6
    # and as package data of quad_mission (the CLI's lookup)
    assert 'scenarios/*.yaml' in setup_kwargs['package_data']['quad_mission']
    assert scenarios.SCENARIO_DIR == ROOT / 'quad_mission' / 'scenarios'


# ---------------------------------------------------------------------------
# the launch file: ast
# ---------------------------------------------------------------------------

def test_launch_file_parses_and_imports_only_the_launch_api():
    tree = ast.parse(LAUNCH.read_text(), str(LAUNCH))
    mods = set()
    for n in ast.walk(tree):
        if isinstance(n, ast.Import):
            mods |= {a.name.split('.')[0] for a in n.names}
        elif isinstance(n, ast.ImportFrom):
            mods.add(n.module.split('.')[0])
    # (quad_mission: this package's own plan, for vehicles:=N > 1)
    assert mods <= {'os', 'datetime', 'launch', 'launch_ros', 'ament_index_python',
                    'quad_mission'}, mods
    funcs = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert 'generate_launch_description' in funcs


def test_launch_file_executables_are_console_scripts(console_scripts):
    tree = ast.parse(LAUNCH.read_text())
    strings = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)
               and isinstance(n.value, str)}
    named = {s for s in strings if re.fullmatch(r'[a-z_]+', s)} & (
        console_scripts | {'dynamics_node', 'planner_node', 'controller_node', 'recorder'})
    assert {'dynamics_node', 'planner_node', 'controller_node', 'recorder'} <= named
    assert named <= console_scripts


# ---------------------------------------------------------------------------
# the launch file: executed against stand-ins of the launch API
# ---------------------------------------------------------------------------

class _Recorded:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _stub_modules(share: Path) -> dict:
    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context.launch_configurations[self.name]

    class LaunchDescription(_Recorded):
        pass

    class DeclareLaunchArgument(_Recorded):
        pass

    class OpaqueFunction(_Recorded):
        pass

    class TimerAction(_Recorded):
        pass

    class Node(_Recorded):
        pass

    launch = types.ModuleType('launch')
    launch.LaunchDescription = LaunchDescription
    actions = types.ModuleType('launch.actions')
    actions.DeclareLaunchArgument = DeclareLaunchArgument
    actions.OpaqueFunction = OpaqueFunction
    actions.TimerAction = TimerAction
    subst = types.ModuleType('launch.substitutions')
    subst.LaunchConfiguration = LaunchConfiguration
    lr = types.ModuleType('launch_ros')
    lr_actions = types.ModuleType('launch_ros.actions')
    lr_actions.Node = Node
    aip = types.ModuleType('ament_index_python')
    aip_p = types.ModuleType('ament_index_python.packages')

    def get_package_share_directory(pkg):
        assert pkg == 'quad_flight'
        return str(share)
    aip_p.get_package_share_directory = get_package_share_directory
    return {'launch': launch, 'launch.actions': actions, 'launch.substitutions': subst,
            'launch_ros': lr, 'launch_ros.actions': lr_actions, 'ament_index_python': aip,
            'ament_index_python.packages': aip_p}


@pytest.fixture
def launch_file(share_dir, monkeypatch, tmp_path):
    """(declared arguments {name: default}, run(**overrides) -> [(executable, kwargs)])."""
    for name, mod in _stub_modules(share_dir).items():
        monkeypatch.setitem(sys.modules, name, mod)
    monkeypatch.chdir(tmp_path)
    src = share_dir / 'launch' / 'sim.launch.py'
    ns: dict = {'__file__': str(src), '__name__': 'sim_launch'}
    exec(compile(src.read_text(), str(src), 'exec'), ns)
    ld = ns['generate_launch_description']()
    entities = ld.args[0]
    declared = {e.args[0]: e.kwargs['default_value'] for e in entities
                if type(e).__name__ == 'DeclareLaunchArgument'}
    opaque = [e for e in entities if type(e).__name__ == 'OpaqueFunction']
    assert len(opaque) == 1

    def run(**over):
        ctx = types.SimpleNamespace(launch_configurations={**declared, **over})
        out = []

        def walk(actions):
            for a in actions:
                if type(a).__name__ == 'Node':
                    out.append((a.kwargs['executable'], a.kwargs))
                elif type(a).__name__ == 'TimerAction':
                    walk(a.kwargs['actions'])
        walk(opaque[0].kwargs['function'](ctx))
        return out
    return declared, run


def _cli_option_names() -> set:
    return {a.dest for a in cli.build_parser()._actions if a.dest != 'help'}


def test_launch_arguments_are_the_cli_options(launch_file):
    declared, _ = launch_file
    assert REQUIRED_ARGS <= set(declared)
    assert set(declared) <= _cli_option_names(), set(declared) - _cli_option_names()
    assert declared['scenario'] == scenarios.DEFAULT_SCENARIO


def test_launch_default_starts_the_four_nodes_with_the_scenario_file(launch_file, share_dir,
                                                                      console_scripts):
    _, run = launch_file
    nodes = run()
    assert sorted(e for e, _ in nodes) == ['controller_node', 'dynamics_node', 'planner_node',
                                           'recorder']
    scenario = share_dir / 'scenarios' / f'{scenarios.DEFAULT_SCENARIO}.yaml'
    for exe, kw in nodes:
        assert exe in console_scripts and kw['package'] == 'quad_flight'
        params_file, overrides = kw['parameters']
        assert Path(params_file) == scenario
        assert isinstance(overrides, dict)
    rec = dict(nodes)['recorder']
    assert rec['parameters'][1]['output'].endswith('.mcap')
    assert rec['parameters'][1]['use_sim_time'] is True


def test_launch_arguments_take_effect(launch_file, share_dir, tmp_path):
    _, run = launch_file
    nodes = dict(run(scenario='figure8', vehicle='x500', namespace='uav1', realtime='true',
                     record='false', name='n'))
    assert 'recorder' not in nodes
    sim = nodes['dynamics_node']
    assert sim['namespace'] == 'uav1'
    assert sim['parameters'][0] == str(share_dir / 'scenarios' / 'figure8.yaml')
    assert sim['parameters'][1] == {'vehicle': 'x500', 'frame_prefix': 'uav1/',
                                    'mode': 'realtime', 'real_time_factor': 1.0}
    for exe in ('planner_node', 'controller_node'):
        assert nodes[exe]['namespace'] == 'uav1'
        assert nodes[exe]['parameters'][1] == {'vehicle': 'x500'}
    own = tmp_path / 'mine.yaml'
    shutil.copy(SCENARIOS[0], own)
    nodes = dict(run(scenario=str(own), record='true', name='x'))
    assert nodes['planner_node']['parameters'][0] == str(own)
    assert nodes['recorder']['parameters'][1]['output'] == str(tmp_path / 'runs' / 'x.mcap')


def test_launch_vehicles_starts_one_world_simulator_and_per_vehicle_stacks(launch_file,
                                                                           share_dir):
    """vehicles:=2: quad-flight --vehicles 2's plan (one world-mode simulator at the root,
    planner and controller per namespace, paths offset East), without the start gate."""
    _, run = launch_file
    nodes = run(scenario='figure8', vehicles='2', spacing='2.5', record='true', name='w')
    assert sorted(e for e, _ in nodes) == ['controller_node', 'controller_node',
                                           'dynamics_node', 'planner_node', 'planner_node',
                                           'recorder']
    sims = [kw for e, kw in nodes if e == 'dynamics_node']
    assert len(sims) == 1 and sims[0]['namespace'] == ''
    params_file, sim = sims[0]['parameters']
    assert params_file == str(share_dir / 'scenarios' / 'figure8.yaml')
    assert sim['vehicles'] == ['uav1', 'uav2']
    assert sim['initial_positions_ned_m'][1::3] == [0.0, 2.5]
    assert 'paused' not in sim and 'max_sim_time_s' not in sim and 'frame_prefix' not in sim
    for exe in ('planner_node', 'controller_node'):
        got = [kw for e, kw in nodes if e == exe]
        assert [kw['namespace'] for kw in got] == ['uav1', 'uav2']
        assert [kw['parameters'][1]['frame_prefix'] for kw in got] == ['uav1/', 'uav2/']
    planners = [kw['parameters'][1] for e, kw in nodes if e == 'planner_node']
    c0 = scenarios.load_scenario('figure8').node_params('planner').get('center_m')
    assert 'center_m' not in planners[0] and planners[1]['center_m'][1] == c0[1] + 2.5
    with pytest.raises(RuntimeError, match='vehicles'):
        run(vehicles='two')


def test_launch_unknown_scenario_names_the_known_ones(launch_file):
    _, run = launch_file
    with pytest.raises(RuntimeError, match=r"unknown scenario 'nope'.*figure8"):
        run(scenario='nope')
    with pytest.raises(RuntimeError, match='realtime'):
        run(realtime='maybe')


# ---------------------------------------------------------------------------
# scenario params files against the real nodes
# ---------------------------------------------------------------------------

@pytest.mark.parametrize('path', SCENARIOS, ids=lambda p: p.stem)
def test_scenario_is_a_ros_params_file(path):
    doc = yaml.safe_load(path.read_text())
    assert isinstance(doc, dict) and doc
    nodes = set()
    for key, section in doc.items():
        m = re.fullmatch(r'/\*\*/([A-Za-z_][A-Za-z0-9_]*)', key)
        assert m, f'{key}: use the /**/<node_name> form'
        nodes.add(m.group(1))
        assert list(section) == ['ros__parameters'] and isinstance(section['ros__parameters'], dict)
    assert nodes == {'quad_flight', 'dynamics_node', 'planner', 'controller', 'recorder'}
    sc = scenarios.load_scenario(path.stem)
    assert sc.description and sc.duration_s > 0


@pytest.fixture(scope='module')
def ros_context():
    import os

    import rclpy
    from conftest import next_domain_id
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=next_domain_id(), args=[])
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    yield ctx
    ctx.try_shutdown()


def _instantiate(role: str, args: list, ctx):
    import importlib
    _, module, cls_name, _ = scenarios.ROLES[role]
    cls = getattr(importlib.import_module(module), cls_name)
    return cls(cli_args=['--ros-args', *args], use_global_arguments=False, context=ctx)


def _same(a, b) -> bool:
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


@pytest.mark.parametrize('path', SCENARIOS, ids=lambda p: p.stem)
def test_scenario_parameters_are_declared_by_the_nodes(path, ros_context, tmp_path):
    """Each node, created with the file as --params-file, declares every parameter of its
    section and holds the file's value; start-up validation (ranges, plan feasibility)
    passes."""
    doc = yaml.safe_load(path.read_text())
    for role, (_, _, _, node_name) in scenarios.ROLES.items():
        section = doc[f'/**/{node_name}']['ros__parameters']
        extra = ['-p', f'output:={tmp_path / (role + ".mcap")}'] if role == 'recorder' else []
        node = _instantiate(role, ['--params-file', str(path), *extra], ros_context)
        try:
            for name, value in section.items():
                assert node.has_parameter(name), f'{path.name}: {node_name} has no {name!r}'
                got = node.get_parameter(name).value
                assert _same(got, value), f'{path.name}: {node_name}.{name} = {got!r}, file {value!r}'
        finally:
            if role == 'recorder':
                node.finish()
            node.destroy_node()


def test_parameters_passed_by_cli_and_launch_are_declared(ros_context, tmp_path):
    """Every -p name quad-flight (plan_nodes, also for 2 vehicles and --realtime) and the
    launch file pass exists on the node it is passed to."""
    sc = scenarios.load_scenario('takeoff_land')
    specs = plan.plan_nodes(sc, plan.plan_vehicles(2, '', 3.0), 'crazyflie', realtime=True,
                           record=True, output=tmp_path / 'x.mcap', overwrite=False)
    names = {}
    for s in specs:
        names.setdefault(s.role, set()).update(k for k, _ in s.overrides)
    one = plan.plan_nodes(sc, plan.plan_vehicles(1, 'ns1', 3.0), 'crazyflie', realtime=False,
                         record=True, output=tmp_path / 'x.mcap', overwrite=False,
                         duration_s=1.0)
    for s in one:
        names.setdefault(s.role, set()).update(k for k, _ in s.overrides)
    names['sim'] |= {'vehicle', 'frame_prefix', 'mode', 'real_time_factor'}       # launch
    names['recorder'] |= {'output', 'use_sim_time', 'discovery_period_s'}         # launch
    assert names['planner'] >= {'vehicle', 'waypoints_m', 'frame_prefix'}
    assert names['sim'] >= {'vehicles', 'initial_positions_ned_m', 'frame_prefix', 'mode',
                            'paused', 'max_sim_time_s'}
    for role, wanted in names.items():
        extra = ['-p', f'output:={tmp_path / "r.mcap"}'] if role == 'recorder' else []
        node = _instantiate(role, extra, ros_context)
        try:
            missing = {n for n in wanted if not node.has_parameter(n)}
            assert not missing, f'{role}: {missing}'
        finally:
            if role == 'recorder':
                node.finish()
            node.destroy_node()


def test_multi_vehicle_plan_offsets_starts_and_paths(tmp_path):
    sc = scenarios.load_scenario('takeoff_land')
    vs = plan.plan_vehicles(3, '', 2.5)
    assert [v.namespace for v in vs] == ['/uav1', '/uav2', '/uav3']
    assert [v.name for v in vs] == ['uav1', 'uav2', 'uav3']
    specs = plan.plan_nodes(sc, vs, 'crazyflie', realtime=False, record=True,
                           output=tmp_path / 'x.mcap', overwrite=False, duration_s=4.0)
    # one world-mode simulator for all (last: started paused, see quad_mission.cli.run)
    assert [s.role for s in specs] == ['recorder'] + ['planner', 'controller'] * 3 + ['sim']
    sim = dict(specs[-1].overrides)
    assert specs[-1].namespace == '' and sim['vehicles'] == ['uav1', 'uav2', 'uav3']
    z0 = sc.node_params('sim')['initial_z_ned_m']
    assert sim['initial_positions_ned_m'] == [0.0, 0.0, z0, 0.0, 2.5, z0, 0.0, 5.0, z0]
    assert sim['paused'] is True and sim['max_sim_time_s'] == 4.0
    assert 'frame_prefix' not in sim
    assert [dict(s.overrides)['frame_prefix'] for s in specs if s.role == 'controller'] == \
        ['uav1/', 'uav2/', 'uav3/']
    topics = [t for t, *_ in plan.sim_topics(specs)]
    assert topics.count('/clock') == 1 and '/uav3/odom_ned' in topics and len(topics) == 13
    planners = [dict(s.overrides) for s in specs if s.role == 'planner']
    wp0 = sc.node_params('planner')['waypoints_m']
    assert 'waypoints_m' not in planners[0]
    for k, p in enumerate(planners[1:], start=1):
        w = p['waypoints_m']
        assert w[0::3] == wp0[0::3] and w[2::3] == wp0[2::3]       # North, Down unchanged
        assert w[1::3] == [y + 2.5 * k for y in wp0[1::3]]          # East shifted
    args = specs[-1].ros_args()
    assert args[:3] == ['--ros-args', '-r', '__ns:=/'] and "vehicles:=[uav1, uav2, uav3]" in args
    args = [s for s in specs if s.role == 'planner'][1].ros_args()
    assert args[:3] == ['--ros-args', '-r', '__ns:=/uav2']

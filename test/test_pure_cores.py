"""Pure cores, thin nodes: every math and logic module imports no ROS.

quad_core, quad_sim, quad_planner and quad_control are pure except their ``node.py``;
quad_ros holds ROS-free modules too (timeline, recorder_gate, params; common imports
rclpy only when a node runs). They are imported together in a fresh interpreter, which
must then hold no rclpy, rosidl or message package. The controller does not import the planner (its hold setpoint is
quad_core.hover, checked here against the planner's flatness map).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PURE_PACKAGES = ('quad_core', 'quad_sim', 'quad_planner', 'quad_control')
PURE_EXTRA = ('quad_ros.timeline', 'quad_ros.recorder_gate', 'quad_ros.params', 'quad_ros.common',
              'quad_record.provenance', 'quad_record.loop')


def pure_modules() -> list:
    mods = []
    for pkg in PURE_PACKAGES:
        for f in sorted((ROOT / pkg).glob('*.py')):
            if f.stem not in ('node', '__init__'):
                mods.append(f'{pkg}.{f.stem}')
    return mods + list(PURE_EXTRA)


def test_the_list_covers_the_modules_that_matter():
    mods = pure_modules()
    for m in ('quad_core.frames', 'quad_core.hover', 'quad_sim.dynamics', 'quad_sim.lockstep',
              'quad_sim.settings', 'quad_planner.flatness',
              'quad_planner.planning',
              'quad_control.se3', 'quad_control.horizon', 'quad_control.rotor_estimate',
              'quad_control.stepper', 'quad_ros.recorder_gate', 'quad_record.provenance'):
        assert m in mods


def _modules_after_importing(modules: list, select: str) -> list:
    """In a fresh interpreter, import ``modules``, then return the sorted names in
    sys.modules for which the expression ``select`` (over ``n``) holds."""
    code = ('import importlib, json, sys\n'
            f'for m in {list(modules)!r}:\n'
            '    importlib.import_module(m)\n'
            f'print(json.dumps(sorted(n for n in sys.modules if {select})))\n')
    r = subprocess.run([sys.executable, '-c', code], cwd=ROOT, capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_pure_modules_import_no_ros():
    ros = _modules_after_importing(
        pure_modules(), 'n.split(".")[0] in ("rclpy", "rpyutils") '
        'or n.split(".")[0].startswith("rosidl") '
        'or n.split(".")[0].endswith(("_msgs", "_interfaces"))')
    assert ros == [], f'ROS modules imported by the pure cores: {ros}'


def test_the_controller_does_not_import_the_planner():
    """quad_control (node included) runs without quad_planner: its hold setpoint comes
    from quad_core.hover."""
    mods = [m for m in pure_modules() if m.startswith('quad_control.')] + ['quad_control.node']
    assert _modules_after_importing(mods, 'n.startswith("quad_planner")') == []


def test_the_hover_setpoint_is_the_flatness_map_at_rest():
    """quad_core.hover against an independent computation: quad_planner.flatness's map
    of the same point at rest, for both vehicles and random positions and headings."""
    import numpy as np
    from hypothesis import given, strategies as st

    from quad_core.hover import hover_setpoint
    from quad_core.types import TrajectorySample
    from quad_core.vehicle import load_vehicle
    from quad_planner.flatness import flat_to_setpoint
    vehicles = [load_vehicle(n) for n in ('crazyflie', 'x500')]
    finite = st.floats(-100.0, 100.0)

    @given(st.sampled_from(vehicles), st.tuples(finite, finite, finite), st.floats(-3.14, 3.14))
    def check(vehicle, p, yaw):
        z = np.zeros(3)
        got = hover_setpoint(p, yaw, vehicle)
        want = flat_to_setpoint(TrajectorySample(0.0, np.array(p), z, z, z, z, yaw, 0.0, 0.0),
                                vehicle)
        assert np.allclose(got.flat.p_ned_m, p, atol=0.0) and got.flat.yaw_rad == yaw
        assert abs(float(np.dot(got.q_ned_frd_des, want.q_ned_frd_des))) > 1.0 - 1e-12
        for name in ('omega_frd_des_radps', 'alpha_frd_des_radps2', 'torque_frd_nm'):
            assert np.allclose(getattr(got, name), getattr(want, name), atol=1e-9), name
        assert np.allclose(got.rotor_speeds_radps, want.rotor_speeds_radps, rtol=1e-9)
        assert got.thrust_n == want.thrust_n == vehicle.weight_n
    check()


PACKAGES = ('quad_core', 'quad_sim', 'quad_planner', 'quad_control', 'quad_ros', 'quad_record',
            'quad_mission')
#: Which packages each package may import (the layers of the README's layout table).
ALLOWED = {
    'quad_core': set(),
    'quad_ros': {'quad_core'},
    'quad_sim': {'quad_core', 'quad_ros'},
    'quad_planner': {'quad_core', 'quad_ros'},
    'quad_control': {'quad_core', 'quad_ros'},
    'quad_record': {'quad_core', 'quad_ros', 'quad_control'},
    'quad_mission': set(PACKAGES) - {'quad_mission'},
}


def module_imports(root: Path = ROOT) -> dict:
    """{module: set of project modules it imports}, read from the source with ast,
    imports inside functions included (a lazy import is still a dependency)."""
    import ast
    mods = {f'{p}.{f.stem}': f for p in PACKAGES for f in sorted((root / p).glob('*.py'))}
    graph = {m: set() for m in mods}
    for m, f in mods.items():
        for n in ast.walk(ast.parse(f.read_text())):
            if isinstance(n, ast.ImportFrom) and n.module and n.level == 0:
                if n.module in PACKAGES:        # from quad_ros import cdr
                    graph[m] |= {f'{n.module}.{a.name}' for a in n.names} & mods.keys()
                elif n.module in mods:
                    graph[m].add(n.module)
            elif isinstance(n, ast.Import):
                graph[m] |= {a.name for a in n.names} & mods.keys()
        graph[m].discard(m)
    return graph


def test_imports_run_one_way():
    """No two project modules import each other, directly or round a longer circle
    (issue 15: analyze <-> plots and bag <-> msgdefs were), and each package imports
    only the layers below it: the controller not the planner, no core the mission."""
    graph = module_imports()
    state, cycles = {}, []

    def visit(m, path):
        state[m] = 'open'
        for d in sorted(graph[m]):
            if state.get(d) == 'open':
                cycles.append(path[path.index(d):] + [d])
            elif d not in state:
                visit(d, path + [d])
        state[m] = 'done'
    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert cycles == [], [' -> '.join(c) for c in cycles]
    wrong = sorted(f'{m} imports {d}' for m, ds in graph.items() for d in ds
                   if d.split('.')[0] != m.split('.')[0]
                   and d.split('.')[0] not in ALLOWED[m.split('.')[0]])
    assert wrong == [], wrong

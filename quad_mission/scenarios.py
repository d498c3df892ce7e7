"""Scenarios: the ROS 2 params files quad-flight flies, and the roles of the nodes they
configure (no ROS import).

A scenario file maps node names (``/**/<node>``) to ``ros__parameters``, plus quad-flight's
own section (``/**/quad_flight``: description, duration, optional goal). Built-in scenarios
are package data (quad_mission/scenarios/<name>.yaml); ``load_scenario`` also takes a path.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import yaml

__all__ = ['PROG', 'SCENARIO_DIR', 'DEFAULT_SCENARIO', 'CLI_NODE', 'ROLES', 'NODE_NAMES',
           'UserError', 'ScenarioError', 'Scenario', 'read_params_file', 'scenario_names',
           'load_scenario', 'list_scenarios']

PROG = 'quad-flight'             # the command these scenarios are flown with
SCENARIO_DIR = Path(__file__).resolve().parent / 'scenarios'


DEFAULT_SCENARIO = 'takeoff_land'


#: Name of this command's own node; its params-file section holds the scenario metadata.
CLI_NODE = 'quad_flight'


#: role -> (console script, module, node class, node name).
ROLES = {
    'sim': ('dynamics_node', 'quad_sim.node', 'DynamicsNode', 'dynamics_node'),
    'planner': ('planner_node', 'quad_planner.node', 'PlannerNode', 'planner'),
    'controller': ('controller_node', 'quad_control.node', 'ControllerNode', 'controller'),
    'recorder': ('recorder', 'quad_record.recorder_node', 'RecorderNode', 'recorder'),
}


NODE_NAMES = {r[3]: role for role, r in ROLES.items()}


class UserError(Exception):
    """A mistake on the command line: printed as one line, exit status 2."""


class ScenarioError(UserError):
    """A scenario name or file is wrong."""


@dataclass(frozen=True)
class Scenario:
    """A scenario params file: per node name its ros__parameters, plus this command's own
    section (/**/quad_flight): description, duration_s [sim s], optional goal."""
    name: str
    path: Path
    params: dict            # node name -> {parameter: value}
    description: str = ''
    duration_s: float = 10.0
    goal_enu_m: tuple | None = None
    goal_yaw_enu_rad: float = 0.0
    goal_time_s: float = 1.0

    def node_params(self, role: str) -> dict:
        return dict(self.params.get(ROLES[role][3], {}))


def _node_name_of(key: str) -> str:
    # '/**/planner', '/**/uav1/planner', 'planner', '/planner' -> 'planner'
    return str(key).rstrip('/').split('/')[-1]


def read_params_file(path: Path) -> dict:
    """A ROS 2 params file as {node name: {parameter: value}}. Raises ScenarioError (one
    line) unless it is a mapping of node names to ``ros__parameters`` mappings."""
    try:
        with open(path, encoding='utf-8') as f:
            doc = yaml.safe_load(f)
    except OSError as e:
        raise ScenarioError(f'{path}: cannot read ({e.strerror})') from None
    except yaml.YAMLError as e:
        mark = getattr(e, 'problem_mark', None)
        where = f' line {mark.line + 1}:' if mark else ''
        raise ScenarioError(f'{path}:{where} not valid YAML') from None
    if not isinstance(doc, dict) or not doc:
        raise ScenarioError(f'{path}: must map node names (e.g. /**/planner) to '
                            'ros__parameters')
    out = {}
    for key, section in doc.items():
        if not isinstance(section, dict) or set(section) != {'ros__parameters'} \
                or not isinstance(section['ros__parameters'], dict):
            raise ScenarioError(f'{path}: {key}: must hold exactly one mapping '
                                "'ros__parameters'")
        out.setdefault(_node_name_of(key), {}).update(section['ros__parameters'])
    return out


def _scenario_from_file(name: str, path: Path) -> Scenario:
    params = read_params_file(path)
    unknown = sorted(set(params) - set(NODE_NAMES) - {CLI_NODE})
    if unknown:
        raise ScenarioError(f'{path}: unknown node {unknown[0]!r} (known: '
                            f'{", ".join([CLI_NODE, *NODE_NAMES])})')
    meta = dict(params.pop(CLI_NODE, {}))
    known_meta = {'description', 'duration_s', 'goal_enu_m', 'goal_yaw_enu_rad', 'goal_time_s'}
    bad = sorted(set(meta) - known_meta)
    if bad:
        raise ScenarioError(f'{path}: {CLI_NODE}: unknown parameter {bad[0]!r} (known: '
                            f'{", ".join(sorted(known_meta))})')

    def number(key, default, positive=False):
        v = meta.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or (positive and v <= 0):
            raise ScenarioError(f'{path}: {CLI_NODE}: {key} must be a finite number'
                                f'{" > 0" if positive else ""}, got {v!r}')
        return float(v)

    goal = meta.get('goal_enu_m')
    if goal is not None:
        if not (isinstance(goal, list) and len(goal) == 3
                and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in goal)):
            raise ScenarioError(f'{path}: {CLI_NODE}: goal_enu_m must be [x, y, z] (ENU, m)')
        goal = tuple(float(x) for x in goal)
    return Scenario(name=name, path=path, params=params,
                    description=str(meta.get('description', '')),
                    duration_s=number('duration_s', 10.0, positive=True), goal_enu_m=goal,
                    goal_yaw_enu_rad=number('goal_yaw_enu_rad', 0.0),
                    goal_time_s=number('goal_time_s', 1.0))


def scenario_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob('*.yaml'))


def load_scenario(name_or_path: str) -> Scenario:
    """A built-in scenario by name, or a params file by path (ScenarioError otherwise)."""
    p = Path(name_or_path)
    if p.suffix in ('.yaml', '.yml') or os.sep in name_or_path:
        if not p.is_file():
            raise ScenarioError(f'{name_or_path}: no such scenario file')
        return _scenario_from_file(p.stem, p.resolve())
    f = SCENARIO_DIR / f'{name_or_path}.yaml'
    if not f.is_file():
        raise ScenarioError(f"unknown scenario {name_or_path!r} (known: "
                            f"{', '.join(scenario_names())}; or give a params file path)")
    return _scenario_from_file(name_or_path, f)


def list_scenarios() -> list[Scenario]:
    return [load_scenario(n) for n in scenario_names()]

"""Pure cores, thin nodes: every math and logic module imports no ROS.

quad_core, quad_sim, quad_planner and quad_control are pure except their ``node.py``;
quad_ros holds two ROS-free logic modules (timeline, recorder_gate). They are imported
together in a fresh interpreter, which must then hold no rclpy, rosidl or message
package.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PURE_PACKAGES = ('quad_core', 'quad_sim', 'quad_planner', 'quad_control')
PURE_EXTRA = ('quad_ros.timeline', 'quad_ros.recorder_gate')


def pure_modules() -> list:
    mods = []
    for pkg in PURE_PACKAGES:
        for f in sorted((ROOT / pkg).glob('*.py')):
            if f.stem not in ('node', '__init__'):
                mods.append(f'{pkg}.{f.stem}')
    return mods + list(PURE_EXTRA)


def test_the_list_covers_the_modules_that_matter():
    mods = pure_modules()
    for m in ('quad_core.frames', 'quad_sim.dynamics', 'quad_planner.flatness',
              'quad_control.se3', 'quad_control.horizon', 'quad_control.rotor_estimate',
              'quad_ros.recorder_gate'):
        assert m in mods


def test_pure_modules_import_no_ros():
    code = ('import importlib, json, sys\n'
            f'for m in {pure_modules()!r}:\n'
            '    importlib.import_module(m)\n'
            'ros = sorted(n for n in sys.modules if n.split(".")[0] in ("rclpy", "rpyutils")\n'
            '             or n.split(".")[0].startswith("rosidl")\n'
            '             or n.split(".")[0].endswith(("_msgs", "_interfaces")))\n'
            'print(json.dumps(ros))\n')
    r = subprocess.run([sys.executable, '-c', code], cwd=ROOT, capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=300)
    assert r.returncode == 0, r.stderr
    ros = json.loads(r.stdout.strip().splitlines()[-1])
    assert ros == [], f'ROS modules imported by the pure cores: {ros}'

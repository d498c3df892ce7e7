"""Console-script entry points of the ROS nodes (``ros2 run quad_flight <exe>``).

Each installs the SIGINT/SIGTERM handling of quad_ros.common first and only then
imports its node module: that import (numpy, numba, rclpy and the messages) is the
longest part of start-up, and a Ctrl-C inside it would otherwise be a
KeyboardInterrupt traceback and a death by signal instead of a quiet exit 0 (the
whole stack gets the Ctrl-C of a terminal at once, whatever state each is in).
Only nodes run through quad_ros.common.run_node use this; the other commands keep
Python's default KeyboardInterrupt.
"""
from __future__ import annotations

import importlib

from quad_ros.common import install_early_stop


def _run(module: str) -> int:
    stop = install_early_stop()
    main = importlib.import_module(module).main
    if stop.requested:
        return 0
    return main()


def dynamics_node() -> int:
    return _run('quad_sim.node')


def planner_node() -> int:
    return _run('quad_planner.node')


def controller_node() -> int:
    return _run('quad_control.node')


def recorder() -> int:
    return _run('quad_record.recorder_node')


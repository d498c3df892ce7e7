"""quad_ros.entry: a Ctrl-C while a node is still importing (numpy, numba, rclpy) is a
quiet exit 0, as Ctrl-C to a running node is (issue 9; it used to be a
KeyboardInterrupt traceback and a death by SIGINT, status -2).

Deterministic: the test waits until the process catches SIGTERM (/proc/<pid>/status
SigCgt; Python itself catches only SIGINT, so SIGTERM caught means the early stop is
installed) and sends SIGINT at once, while the node module is still being imported
(hundreds of milliseconds later it would be spinning)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
NODES = ['dynamics_node', 'planner_node', 'controller_node', 'recorder']


def _catches(pid: int, sig: int) -> bool:
    try:
        with open(f'/proc/{pid}/status') as f:
            for line in f:
                if line.startswith('SigCgt:'):
                    return bool(int(line.split()[1], 16) >> (sig - 1) & 1)
    except OSError:
        pass
    return False


def _imported(pid: int, module_file: str) -> bool:
    try:
        with open(f'/proc/{pid}/maps') as f:
            return module_file in f.read()
    except OSError:
        return False


@pytest.mark.parametrize('exe', NODES)
def test_sigint_during_imports_is_a_quiet_exit(exe, ros_env, tmp_path):
    args = [str(BIN / exe)]
    if exe == 'recorder':
        args += ['--ros-args', '-p', f'output:={tmp_path / "r.mcap"}']
    p = subprocess.Popen(args, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    try:
        deadline = time.monotonic() + 30.0
        while not _catches(p.pid, signal.SIGTERM):
            assert p.poll() is None and time.monotonic() < deadline, 'no early stop handler'
            time.sleep(0.002)
        # rclpy's C extension is not mapped yet: the signal lands inside the imports
        during_imports = not _imported(p.pid, '_rclpy_pybind11')
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, (p.returncode, err[-2000:])
    assert 'Traceback' not in err and 'KeyboardInterrupt' not in err, err[-2000:]
    print(f'\n{exe}: SIGINT {"during" if during_imports else "after"} the imports: '
          f'exit {p.returncode}')
    assert during_imports, 'the signal came after the imports: the test did not test them'


# A node whose teardown hangs (destroy_node never returns), run through run_node.
_HANGING = """
import sys, time
from rclpy.node import Node
from quad_ros import common
class Hanging(Node):
    def __init__(self):
        super().__init__('hanging')
        self.create_timer(0.05, lambda: None)
        print('spinning', flush=True)
    def destroy_node(self):
        time.sleep(300)
sys.exit(common.run_node(Hanging, sys.argv, prog='hanging'))
"""


def test_a_hung_teardown_ends_with_the_stacks_and_the_nodes_status(ros_env):
    """quad_ros.common.TeardownGuard: a teardown step that does not return within
    TEARDOWN_TIMEOUT_S (wall time) ends the process with the node's own status (0 after
    SIGINT), a dump of every thread's stack and one warning line naming the step."""
    from quad_ros.common import TEARDOWN_TIMEOUT_S
    p = subprocess.Popen([sys.executable, '-c', _HANGING], env=ros_env, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert p.stdout.readline().strip() == 'spinning', p.stderr.read()
        t0 = time.monotonic()
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=120)
        took = time.monotonic() - t0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, (p.returncode, err[-2000:])
    lines = [ln for ln in err.splitlines() if ln.startswith('hanging: ')]
    assert lines == [f'hanging: warning: destroy_node() did not return within '
                     f'{TEARDOWN_TIMEOUT_S:g} s (ROS teardown hung; stacks above); exiting '
                     'with status 0'], err[-2000:]
    assert 'in destroy_node' in err, 'the stacks name the hung call'
    # defined in wall time: never before the limit (on a loaded machine, maybe later)
    assert took >= TEARDOWN_TIMEOUT_S, took
    print(f'\nhung teardown ended {took:.2f} s after SIGINT (limit {TEARDOWN_TIMEOUT_S} s)')

"""colcon layout: ``colcon build`` of this ament_python package into a temporary
directory gives what ``ros2 run`` / ``ros2 launch`` expect on a real ROS install:
lib/quad_flight/<executable>, share/quad_flight/package.xml (+ launch files),
the ament index marker; an installed executable runs from the install tree."""
import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def console_scripts() -> list[str]:
    """Executable names from setup.py's entry_points (read from the source, so a
    script dropped from the build is caught)."""
    tree = ast.parse((REPO / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for k, v in zip(node.keys, node.values):
                if isinstance(k, ast.Constant) and k.value == 'console_scripts':
                    return [ast.literal_eval(e).split('=')[0].strip() for e in v.elts]
    raise AssertionError('no console_scripts in setup.py')


@pytest.fixture(scope='module')
def install(tmp_path_factory):
    colcon = shutil.which('colcon', path=str(BIN)) or shutil.which('colcon')
    if colcon is None:
        pytest.skip('colcon is not installed (pip install colcon-core colcon-ros)')
    tmp = tmp_path_factory.mktemp('colcon')
    r = subprocess.run(
        [colcon, '--log-base', str(tmp / 'log'), 'build', '--paths', str(REPO),
         '--build-base', str(tmp / 'build'), '--install-base', str(tmp / 'install')],
        cwd=tmp, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return tmp / 'install'


def test_executables_installed_where_ros2_run_looks(install):
    names = console_scripts()
    assert 'dynamics_node' in names
    libdir = install / 'quad_flight' / 'lib' / 'quad_flight'
    for n in names:
        exe = libdir / n
        assert exe.is_file(), f'{exe} missing'
        assert os.access(exe, os.X_OK), f'{exe} not executable'


def test_share_files_and_ament_index(install):
    share = install / 'quad_flight' / 'share'
    assert (share / 'quad_flight' / 'package.xml').read_text() == (REPO / 'package.xml').read_text()
    assert (share / 'ament_index' / 'resource_index' / 'packages' / 'quad_flight').is_file()
    launch_files = sorted(p.name for p in (REPO / 'launch').glob('*.launch.py'))
    if launch_files:
        installed = sorted(p.name for p in (share / 'quad_flight' / 'launch').glob('*.launch.py'))
        assert installed == launch_files


def test_installed_executable_runs_from_the_install_tree(install, ros_env):
    site = next((install / 'quad_flight' / 'lib').glob('python3*/site-packages'))
    env = dict(ros_env, PYTHONPATH=str(site) + os.pathsep + ros_env.get('PYTHONPATH', ''))
    exe = install / 'quad_flight' / 'lib' / 'quad_flight' / 'dynamics_node'
    # cwd outside the source tree, so only the install (PYTHONPATH) can provide the code.
    cwd = install.parent
    r = subprocess.run([str(exe), '--help'], env=env, capture_output=True, text=True, timeout=60,
                       cwd=cwd)
    assert r.returncode == 0, r.stderr
    assert 'failsafe_timeout_s' in r.stdout
    r = subprocess.run([sys.executable, '-c', 'import quad_sim.node as m; print(m.__file__)'],
                       env=env, capture_output=True, text=True, timeout=60, cwd=cwd)
    assert Path(r.stdout.strip()).is_relative_to(site), r.stdout + r.stderr

"""ament_python package quad_flight.

One setup.py serves both ways of installing:
- ``pip install -e '.[test]'`` (PyPI wheels of ROS 2 Jazzy, no ROS install needed), and
- ``colcon build`` on a real ROS 2 Jazzy install, which puts executables in
  ``lib/quad_flight/`` (see setup.cfg), and package.xml, launch, scenario and vehicle files in
  ``share/quad_flight/`` plus the ament index marker, so ``ros2 run quad_flight <exe>``
  and ``ros2 launch quad_flight sim.launch.py`` work.
"""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'quad_flight'

# Runtime dependencies. Versions are pinned in constraints.txt (used by scripts/setup.sh)
# so that a clean machine resolves the same set; here only what the code needs.
INSTALL_REQUIRES = [
    'setuptools',
    'numpy>=1.26',
    'pyyaml>=6.0',
    'mcap>=1.2',
    'matplotlib>=3.7',   # analysis figures (PNG + HTML page)
    # Compiles the per-step kernels (RK4 dynamics, SE(3) control, allocation) to
    # machine code: CPython's interpreter overhead, not arithmetic, sets their cost
    # (issue 8). quad_core.jit falls back to plain Python when numba is missing.
    'numba>=0.60',
    # The ROS 2 Jazzy client library and messages as PyPI wheels. On a real ROS
    # install these come from apt instead; colcon does not install Python
    # requirements, so listing them here costs nothing there.
    'ros-jazzy-rclpy[fastrtps]',
    'ros-jazzy-common-interfaces',
]

EXTRAS = {
    # Test-only oracles and tools (never imported by the package itself).
    'test': [
        'pytest',
        'hypothesis',
        'scipy',           # Rotation, solve_ivp: independent oracles
        'transforms3d',    # second rotation oracle
        'pymap3d',         # geodetic oracle
        'rosbags',         # independent MCAP/CDR reader
        'mcap-ros2-support',  # second independent reader
        'colcon-core',     # layout test: colcon build of this package
        'colcon-python-setup-py',
        'colcon-ros',
        # RotorPy: the dynamics and vehicle cross-checks (test_dynamics, test_vehicle)
        # compare against it, and the benchmarks use it as their baseline.
        'rotorpy==3.0.0',
    ],
    'bench': ['py-spy'],
}

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'bench', 'bench.*']),
    package_data={'quad_core': ['vehicles/*.yaml'], 'quad_mission': ['scenarios/*.yaml'],
                  'quad_ros': ['fastdds_profile.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
        # Scenario params files: package data of quad_mission for the CLI, and
        # installed to share/ for `ros2 launch quad_flight sim.launch.py`.
        ('share/' + PACKAGE + '/scenarios', glob('quad_mission/scenarios/*.yaml')),
        ('share/' + PACKAGE + '/vehicles', glob('quad_core/vehicles/*.yaml')),
    ],
    install_requires=INSTALL_REQUIRES,
    extras_require=EXTRAS,
    zip_safe=True,
    maintainer='quad_flight developers',
    maintainer_email='quad-flight@example.invalid',
    description='Quadrotor flight-stack simulator for ROS 2 Jazzy',
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': [
            # The nodes start through quad_ros.entry (signal handling before imports).
            'dynamics_node = quad_ros.entry:dynamics_node',
            'planner_node = quad_ros.entry:planner_node',
            'controller_node = quad_ros.entry:controller_node',
            'recorder = quad_ros.entry:recorder',
            'replay = quad_record.replay:main',
            'analyze = quad_record.analyze:main',
            'quad-flight = quad_mission.cli:main',
            'quad_flight = quad_mission.cli:main',
        ],
    },
)

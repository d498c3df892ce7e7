"""The simulator: 6-DoF rigid-body dynamics with motors, rotor drag, wind and ground
(dynamics.py, wind.py; no ROS), and its node (node.py: lockstep or real time)."""

"""The simulator: 6-DoF rigid-body dynamics with motors, rotor drag, wind and ground
(dynamics.py, wind.py), its settings and its one stepping state machine (settings.py,
lockstep.py; all without ROS), and the node that wires them to topics (node.py)."""

"""The controller: geometric SE(3) tracking, allocation, gains, setpoint horizons and rotor
speed estimates (no ROS), and its node (node.py: motor speeds in rad/s)."""

"""The planner: trajectories, minimum-snap, differential flatness, feasibility and plans
(no ROS), and its node (node.py: setpoint horizons with full feed-forward)."""

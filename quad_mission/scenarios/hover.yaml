# hover: hold 1 m above the origin (starts airborne at the hover point, rotors at hover speed).
# A ROS 2 params file: the same file works for `quad-flight --scenario hover` and
# `ros2 launch quad_flight sim.launch.py scenario:=hover`. Positions in map_ned [m].
/**/quad_flight:
  ros__parameters:
    description: "hold position 1 m above the origin"
    duration_s: 5.0
/**/dynamics_node:
  ros__parameters:
    initial_x_ned_m: 0.0
    initial_y_ned_m: 0.0
    initial_z_ned_m: -1.0
/**/planner:
  ros__parameters:
    trajectory: hover
    input_frame: ned
    center_m: [0.0, 0.0, -1.0]
/**/controller:
  ros__parameters:
    drag_aware: true
/**/recorder:
  ros__parameters:
    use_sim_time: true

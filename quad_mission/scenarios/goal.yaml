# goal: hover 1 m above the origin, then fly to a goal pose sent on goal_pose
# (geometry_msgs/PoseStamped). quad-flight sends the goal below at goal_time_s of sim
# time; with ros2 launch send it yourself, e.g.
#   ros2 topic pub --once goal_pose geometry_msgs/msg/PoseStamped \
#     "{header: {frame_id: map}, pose: {position: {x: 1.0, y: 2.0, z: 1.5}}}"
# goal_enu_m is in 'map' (ENU: x East, y North, z Up) [m]; goal_yaw_enu_rad 0 = East.
/**/quad_flight:
  ros__parameters:
    description: "hover, then fly to a goal pose sent on goal_pose"
    duration_s: 8.0
    goal_enu_m: [1.0, 2.0, 1.5]
    goal_yaw_enu_rad: 0.0
    goal_time_s: 1.0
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

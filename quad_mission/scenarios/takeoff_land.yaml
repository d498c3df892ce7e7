# takeoff_land: take off from the ground at the origin, fly a 1 m square at 1 m altitude
# through waypoints (minimum snap, 1 m/s, 1.5 m/s^2), come back and land where it started.
# Waypoints in map_ned [m] (z up is negative); the path starts at the current position.
/**/quad_flight:
  ros__parameters:
    description: "take off, fly a 1 m square at 1 m altitude through waypoints, land"
    duration_s: 12.0
/**/dynamics_node:
  ros__parameters:
    initial_x_ned_m: 0.0
    initial_y_ned_m: 0.0
    initial_z_ned_m: 0.0
/**/planner:
  ros__parameters:
    trajectory: waypoints
    input_frame: ned
    waypoints_m: [0.0, 0.0, -0.5,
                0.0, 0.0, -1.0,
                1.0, 0.0, -1.0,
                1.0, 1.0, -1.0,
                0.0, 1.0, -1.0,
                0.0, 0.0, -1.0,
                0.0, 0.0, -0.5,
                0.0, 0.0, 0.0]
    yaw_mode: fixed
    yaw_rad: 0.0
    v_max_mps: 1.0
    a_max_mps2: 1.5
/**/controller:
  ros__parameters:
    drag_aware: true
/**/recorder:
  ros__parameters:
    use_sim_time: true

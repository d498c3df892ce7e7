# figure8: x = A sin(w t), y = (A/2) sin(2 w t) (North, East) at 1 m altitude, A = 1 m,
# w = speed / A = 1 rad/s, 2 s ramps from and to rest; starts airborne at the centre.
/**/quad_flight:
  ros__parameters:
    description: "figure-eight, 2 m x 1 m at 1 m altitude, w = 1 rad/s"
    duration_s: 11.0
/**/dynamics_node:
  ros__parameters:
    initial_x_ned_m: 0.0
    initial_y_ned_m: 0.0
    initial_z_ned_m: -1.0
/**/planner:
  ros__parameters:
    trajectory: figure8
    input_frame: ned
    center_m: [0.0, 0.0, -1.0]
    radius_m: 1.0
    speed_mps: 1.0
    ramp_s: 2.0
    duration_s: 10.0
/**/controller:
  ros__parameters:
    drag_aware: true
/**/recorder:
  ros__parameters:
    use_sim_time: true

# helix: 1 m radius, 1 m/s around, climbing 0.2 m/s from 1 m altitude, 2 s ramps;
# starts airborne on the helix (centre + (radius, 0, 0) in map_ned).
/**/quad_flight:
  ros__parameters:
    description: "helix, 1 m radius, 1 m/s, climbing 0.2 m/s from 1 m altitude"
    duration_s: 11.0
/**/dynamics_node:
  ros__parameters:
    initial_x_ned_m: 1.0
    initial_y_ned_m: 0.0
    initial_z_ned_m: -1.0
/**/planner:
  ros__parameters:
    trajectory: helix
    input_frame: ned
    center_m: [0.0, 0.0, -1.0]
    radius_m: 1.0
    speed_mps: 1.0
    climb_rate_mps: 0.2
    ramp_s: 2.0
    duration_s: 10.0
/**/controller:
  ros__parameters:
    drag_aware: true
/**/recorder:
  ros__parameters:
    use_sim_time: true

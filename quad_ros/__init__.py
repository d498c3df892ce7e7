"""Where the cores meet ROS: message conversions and CDR, QoS profiles, the node runner
and parameters; ROS-free: the stamp timeline and the recorders' lockstep gate."""

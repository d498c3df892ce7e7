"""Pure-numpy core shared by the simulator, planner and controller.

Nothing in quad_core imports ROS. Conventions (frames, quaternion order, units)
are stated once in quad_core.frames and in docs/conventions.md.
"""

"""quad_ros package."""

"""quad_control package."""

"""quad_record package."""

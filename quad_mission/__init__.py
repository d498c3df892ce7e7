"""quad_mission package."""

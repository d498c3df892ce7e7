"""quad_planner package."""

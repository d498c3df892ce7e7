"""quad_sim package."""

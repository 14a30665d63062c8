"""Vectorised fish-robot simulator: kinematics, pool world, scripted behaviour (pure JAX)."""

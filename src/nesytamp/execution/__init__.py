"""Execution: the robot interface and the five primitives as motion programs on it."""

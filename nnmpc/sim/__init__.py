"""Simulation on the experiment side: the world (plants + scenarios), the closed loop, its
history and metrics."""

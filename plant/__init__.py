"""Simulated plant: quadcopter dynamics, local controllers, the plant process."""

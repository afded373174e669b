"""Planar two-joint leg model with four equivalent muscles (the paper model) and the simulated plant node."""

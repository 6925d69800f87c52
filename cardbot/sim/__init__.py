"""Simulated hardware: the virtual tabletop (camera side) and the Dobot protocol simulator (arm side)."""

"""Simulated operator: a human-arm impedance holding the stylus toward an intended command."""

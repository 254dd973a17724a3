"""Conventions shared by every layer: frames, units and (later) message schemas."""

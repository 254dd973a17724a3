"""Runtimes that drive the pure nodes: the deterministic lockstep runtime (simulated clock)."""

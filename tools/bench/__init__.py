"""Benchmarks: commands that print tables and JSON (never timed asserts)."""

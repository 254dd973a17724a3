"""The lockstep runtime's tools: a recorded lockstep run."""

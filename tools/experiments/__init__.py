"""The paper's experiments run in the lockstep runtime (deterministic per seed)."""

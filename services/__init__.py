"""Services: each package holds one service's node logic (pure, no I/O)."""

"""Master station: the force-feedback device (7), its precompensation (10) and the coupling."""

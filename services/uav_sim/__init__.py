"""UAV simulator: kinematics (8), GPS and velocity sensors, the downward camera and the world."""

"""Group teleoperation of a fleet: the formation layer and the group's assistive force."""

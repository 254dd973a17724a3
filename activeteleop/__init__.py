"""activeteleop: assisted bilateral teleoperation of a camera quadrotor (README)."""

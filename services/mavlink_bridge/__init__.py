"""The MAVLink bridge: fly a PX4 or ArduPilot vehicle from the bus (docs/mavlink.md)."""

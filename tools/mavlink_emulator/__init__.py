"""A MAVLink vehicle emulator (PX4 and ArduPilot flavours) to test the mavlink-bridge.

A quadrotor that speaks MAVLink 2 through pymavlink, enough of it to be flown by an offboard
program: heartbeat with the flavour's custom modes, arming, mode changes with the flavour's
rules (PX4's OFFBOARD setpoint stream and its fallback to Hold; ArduPilot's GUIDED velocity
timeout), takeoff, land, RTL, SET_POSITION_TARGET_LOCAL_NED setpoints and the usual telemetry
streams with SET_MESSAGE_INTERVAL.

Modules:

- `flavours`: the PX4 and ArduPilot mode tables, custom_mode encoding and rules (pure);
- `vehicle`: the vehicle model: state, modes, command rules, motion integration (pure);
- `emulator`: the pymavlink I/O loop, commands, acks and streams;
- `__main__`: ``python -m activeteleop.tools.mavlink_emulator --flavour px4|ardupilot
  --url udpout:127.0.0.1:14540 [--system-id 1] [--home-lat 44.6 --home-lon 10.9
  --home-alt 50] [--rate 50]``;
- `process`: `EmulatorProcess`, the emulator as a subprocess for tests.

Every rule and constant is stated in the docstrings of `flavours`, `vehicle` and `emulator`,
with where the real autopilots differ.
"""

from activeteleop.tools.mavlink_emulator.flavours import ARDUPILOT, PX4, Flavour, flavour
from activeteleop.tools.mavlink_emulator.vehicle import Home, Result, Vehicle, VehicleConfig

__all__ = ["ARDUPILOT", "PX4", "Flavour", "Home", "Result", "Vehicle", "VehicleConfig",
           "flavour"]

"""MAVLink telemetry in the bus's world frame (local ENU, metres, about the vehicle's origin).

- LOCAL_POSITION_NED: position and velocity in the autopilot's local NED frame, whose origin
  is its EKF origin (GPS_GLOBAL_ORIGIN); frames.enu_ned makes them ENU.
- GLOBAL_POSITION_INT: lat/lon (1e-7 deg), alt (mm AMSL): a GPS-like fix. Made local by a
  flat-earth (equirectangular) projection about the origin, good to centimetres over the few
  hundred metres of a survey: north = R dlat, east = R cos(lat0) dlon, up = alt - alt0, with
  R = 6,378,137 m (WGS-84 equatorial radius). The origin is GPS_GLOBAL_ORIGIN when the vehicle
  sent it, else the one that puts the first fix on the local position received with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from activeteleop.protocol import frames

EARTH_RADIUS_M = 6_378_137.0


@dataclass(frozen=True)
class GeoOrigin:
    lat_deg: float
    lon_deg: float
    alt_m: float


def local_position_enu(x: float, y: float, z: float, vx: float, vy: float, vz: float
                       ) -> tuple[np.ndarray, np.ndarray]:
    """(position, velocity) world ENU of a LOCAL_POSITION_NED's fields."""
    return frames.enu_ned([x, y, z]), frames.enu_ned([vx, vy, vz])


def geodetic_to_enu(lat_deg: float, lon_deg: float, alt_m: float, origin: GeoOrigin
                    ) -> np.ndarray:
    """Local ENU (m) of a geodetic point about origin (flat earth, see the module doc)."""
    north = EARTH_RADIUS_M * math.radians(lat_deg - origin.lat_deg)
    east = EARTH_RADIUS_M * math.cos(math.radians(origin.lat_deg)) * math.radians(
        lon_deg - origin.lon_deg)
    return np.array([east, north, alt_m - origin.alt_m])


def origin_from_pair(lat_deg: float, lon_deg: float, alt_m: float, local_enu: np.ndarray
                     ) -> GeoOrigin:
    """The origin that maps (lat, lon, alt) onto local_enu (the inverse of geodetic_to_enu)."""
    lat0 = lat_deg - math.degrees(local_enu[1] / EARTH_RADIUS_M)
    lon0 = lon_deg - math.degrees(local_enu[0] / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return GeoOrigin(lat0, lon0, alt_m - float(local_enu[2]))


def global_position_int(lat_e7: int, lon_e7: int, alt_mm: int) -> tuple[float, float, float]:
    """(lat deg, lon deg, alt m AMSL) of GLOBAL_POSITION_INT's integer fields."""
    return lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3

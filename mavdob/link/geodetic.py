"""Geodetic position about a home point, as the MAVLink codec writes and reads it (HIL_GPS,
HIL_STATE_QUATERNION): flat-earth (equirectangular), north = R dlat, east = R cos(lat0) dlon,
with R = 6 371 000 m (PX4's CONSTANTS_RADIUS_OF_EARTH).  Over the metres a hover covers this
differs from PX4's azimuthal projection by far less than the degE7 quantum (1.1 cm north,
0.75 cm east at 47 deg N).  ``mavdob.link.codec`` re-exports every name here."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

EARTH_RADIUS_M = 6371000.0  # PX4 CONSTANTS_RADIUS_OF_EARTH


@dataclass(frozen=True)
class GeoPoint:
    """A WGS84 point: latitude and longitude in degrees, altitude in metres above mean sea level."""

    lat_deg: float
    lon_deg: float
    alt_m: float


# PX4 SITL's default home (PX4_HOME_LAT/LON/ALT): Zurich, 488 m.  The simulator's NWU origin is
# here, so a controller using the same home reads positions in the scenario's own coordinates.
DEFAULT_HOME = GeoPoint(47.397742, 8.545594, 488.0)


def ned_to_geodetic(pos_ned_m, home: GeoPoint) -> tuple[float, float, float]:
    """NED position (m) relative to ``home`` -> (lat deg, lon deg, alt m MSL), flat earth."""
    n, e, d = (float(c) for c in pos_ned_m)
    lat = home.lat_deg + math.degrees(n / EARTH_RADIUS_M)
    lon = home.lon_deg + math.degrees(e / (EARTH_RADIUS_M * math.cos(math.radians(home.lat_deg))))
    return lat, lon, home.alt_m - d


def geodetic_to_ned(lat_deg: float, lon_deg: float, alt_m: float, home: GeoPoint) -> np.ndarray:
    """Inverse of ``ned_to_geodetic``: (lat deg, lon deg, alt m MSL) -> NED position (m) from ``home``."""
    n = math.radians(lat_deg - home.lat_deg) * EARTH_RADIUS_M
    e = math.radians(lon_deg - home.lon_deg) * EARTH_RADIUS_M * math.cos(math.radians(home.lat_deg))
    return np.array([n, e, home.alt_m - alt_m])

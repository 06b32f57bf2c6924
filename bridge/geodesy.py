"""Local NED about an origin ⇄ latitude/longitude, flat-earth on the WGS-84 ellipsoid.

Exact inverses of each other (up to round-off), so the plant's GLOBAL_POSITION_INT
and the bridge's decoding agree; accurate to < 1 mm over a few km, which is what a
vessel following a path of tens of metres needs.
"""

from __future__ import annotations

import math

WGS84_A = 6378137.0
WGS84_E2 = 6.69437999014e-3


def radii(lat0_deg: float) -> tuple[float, float]:
    """Meridional and prime-vertical radii of curvature [m] at latitude lat0."""
    s = math.sin(math.radians(lat0_deg))
    w = 1.0 - WGS84_E2 * s * s
    return WGS84_A * (1.0 - WGS84_E2) / (w * math.sqrt(w)), WGS84_A / math.sqrt(w)


def ned_from_geodetic(lat_deg: float, lon_deg: float, lat0_deg: float,
                      lon0_deg: float) -> tuple[float, float]:
    rn, re = radii(lat0_deg)
    dlon = (lon_deg - lon0_deg + 180.0) % 360.0 - 180.0
    return (math.radians(lat_deg - lat0_deg) * rn,
            math.radians(dlon) * re * math.cos(math.radians(lat0_deg)))


def geodetic_from_ned(north_m: float, east_m: float, lat0_deg: float,
                      lon0_deg: float) -> tuple[float, float]:
    rn, re = radii(lat0_deg)
    lat = lat0_deg + math.degrees(north_m / rn)
    lon = lon0_deg + math.degrees(east_m / (re * math.cos(math.radians(lat0_deg))))
    return lat, (lon + 180.0) % 360.0 - 180.0

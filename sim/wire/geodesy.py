"""Local NED about an origin ⇄ latitude/longitude, exact on the WGS-84 ellipsoid.

The local frame is the tangent plane at the origin (latitude, longitude, altitude 0):
the same frame as pymap3d's ``geodetic2ned``/``ned2geodetic`` about the origin. A
vessel is on the sea surface, taken as the ellipsoid (altitude 0), so

* :func:`ned_from_geodetic` maps the surface point (lat, lon, 0) through ECEF to its
  north and east coordinates in the tangent plane (its "down" coordinate, the drop of
  the surface below the plane, r²/2R ≈ 8 cm at 1 km, is discarded);
* :func:`geodetic_from_ned` is its exact inverse: the surface point whose tangent-plane
  north/east are (north, east), found in closed form as the intersection of the
  ellipsoid with the vertical line through (north, east, ·) of the origin's frame.

Both are exact to round-off (about 1e-9 m at 100 km; ``tests/test_geodesy.py`` checks
them against pymap3d at altitude 0 and against each other), so the plant's
GLOBAL_POSITION_INT and the bridge's decoding agree, and a fix means what a WGS-84
tangent-plane local frame means. They are written out in scalar arithmetic with the
origin's ECEF position and rotation computed once per origin, because pymap3d's
general routines cost 20 µs (forward) and 200 µs (inverse) per scalar call; the
ellipsoid's constants are pymap3d's.
"""

from __future__ import annotations

import math
from functools import lru_cache

from pymap3d.ellipsoid import Ellipsoid

_WGS84 = Ellipsoid.from_name("wgs84")
WGS84_A = float(_WGS84.semimajor_axis)
WGS84_B = float(_WGS84.semiminor_axis)
WGS84_E2 = 1.0 - (WGS84_B / WGS84_A) ** 2


class LocalFrame:
    """The tangent plane at (lat0, lon0, 0): its ECEF origin and rotation, precomputed."""

    __slots__ = ("lat0", "lon0", "x0", "y0", "z0", "sl", "cl", "so", "co")

    def __init__(self, lat0_deg: float, lon0_deg: float):
        self.lat0, self.lon0 = float(lat0_deg), float(lon0_deg)
        self.x0, self.y0, self.z0 = ecef(lat0_deg, lon0_deg)
        phi, lam = math.radians(lat0_deg), math.radians(lon0_deg)
        self.sl, self.cl, self.so, self.co = (math.sin(phi), math.cos(phi), math.sin(lam),
                                              math.cos(lam))

    def ned(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """North, east [m] of the surface point (lat, lon, 0)."""
        x, y, z = ecef(lat_deg, lon_deg)
        dx, dy, dz = x - self.x0, y - self.y0, z - self.z0
        t = self.co * dx + self.so * dy
        return -self.sl * t + self.cl * dz, -self.so * dx + self.co * dy

    def geodetic(self, north_m: float, east_m: float) -> tuple[float, float]:
        """(lat, lon) [deg] of the surface point whose north, east are these."""
        sl, cl, so, co = self.sl, self.cl, self.so, self.co
        # q = origin + north·N̂ + east·Ê in ECEF; the line q + t·D̂, D̂ the origin's down
        qx = self.x0 - sl * co * north_m - so * east_m
        qy = self.y0 - sl * so * north_m + co * east_m
        qz = self.z0 + cl * north_m
        ux, uy, uz = -cl * co, -cl * so, -sl
        # (x² + y²)/a² + z²/b² = 1 along the line: A t² + 2 B t + C = 0
        ia2, ib2 = 1.0 / (WGS84_A * WGS84_A), 1.0 / (WGS84_B * WGS84_B)
        A = (ux * ux + uy * uy) * ia2 + uz * uz * ib2
        B = (qx * ux + qy * uy) * ia2 + qz * uz * ib2
        C = (qx * qx + qy * qy) * ia2 + qz * qz * ib2 - 1.0
        disc = B * B - A * C
        if not disc >= 0.0:
            raise ValueError(f"({north_m}, {east_m}) m is beyond the ellipsoid's horizon")
        # the root nearest t = 0 (the surface just below the plane), in a stable form
        t = -C / (B - math.sqrt(disc)) if B < 0.0 else -C / (B + math.sqrt(disc))
        x, y, z = qx + t * ux, qy + t * uy, qz + t * uz
        p = math.hypot(x, y)
        lat = math.degrees(math.atan2(z, (1.0 - WGS84_E2) * p))  # exact on the surface
        lon = math.degrees(math.atan2(y, x))
        return lat, (lon + 180.0) % 360.0 - 180.0


def ecef(lat_deg: float, lon_deg: float) -> tuple[float, float, float]:
    """ECEF [m] of (lat, lon) at altitude 0 on WGS-84."""
    phi, lam = math.radians(lat_deg), math.radians(lon_deg)
    s, c = math.sin(phi), math.cos(phi)
    n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * s * s)
    return n * c * math.cos(lam), n * c * math.sin(lam), n * (1.0 - WGS84_E2) * s


@lru_cache(maxsize=16)
def frame(lat0_deg: float, lon0_deg: float) -> LocalFrame:
    return LocalFrame(lat0_deg, lon0_deg)


def ned_from_geodetic(lat_deg: float, lon_deg: float, lat0_deg: float,
                      lon0_deg: float) -> tuple[float, float]:
    return frame(lat0_deg, lon0_deg).ned(lat_deg, lon_deg)


def geodetic_from_ned(north_m: float, east_m: float, lat0_deg: float,
                      lon0_deg: float) -> tuple[float, float]:
    return frame(lat0_deg, lon0_deg).geodetic(north_m, east_m)

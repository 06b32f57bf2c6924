"""sim.wire.geodesy against pymap3d (an independent implementation) at altitude 0."""

import math

import pymap3d
import pytest

from sim.wire.geodesy import geodetic_from_ned, ned_from_geodetic

ORIGINS = [(38.7369, -9.1427), (0.0, 0.0), (-45.5, 170.2), (70.0, 179.99), (89.0, -30.0)]
OFFSETS = [(0.0, 0.0), (1.0, -2.0), (1000.0, 0.0), (0.0, 5000.0), (-14142.0, 14142.0),
           (100_000.0, -100_000.0), (-100_000.0, 3.0)]


@pytest.mark.parametrize("lat0, lon0", ORIGINS)
@pytest.mark.parametrize("north, east", OFFSETS)
def test_exact_against_pymap3d_both_ways(lat0, lon0, north, east):
    lat, lon = geodetic_from_ned(north, east, lat0, lon0)
    # pymap3d: the surface point (h = 0) has these tangent-plane north/east
    n_ref, e_ref, _d = pymap3d.geodetic2ned(lat, lon, 0.0, lat0, lon0, 0.0)
    assert float(n_ref) == pytest.approx(north, abs=1e-6)
    assert float(e_ref) == pytest.approx(east, abs=1e-6)
    n, e = ned_from_geodetic(lat, lon, lat0, lon0)
    assert n == pytest.approx(float(n_ref), abs=1e-6) and e == pytest.approx(float(e_ref), abs=1e-6)
    # and pymap3d's inverse, given the surface's drop below the plane, lands on the same point
    lat_r, lon_r, h_r = pymap3d.ned2geodetic(north, east, float(_d), lat0, lon0, 0.0)
    assert abs(float(h_r)) < 1e-5
    assert float(lat_r) == pytest.approx(lat, abs=1e-10)
    assert ((float(lon_r) - lon + 180.0) % 360.0 - 180.0) == pytest.approx(0.0, abs=1e-10)


def test_far_from_flat_earth_where_the_old_formula_was_wrong():
    """The flat-earth formula was 56 m off at 20 km; the tangent plane's north/east of a
    point 20 km away differ from its along-ground distance, and we follow the plane."""
    lat0, lon0 = 38.7369, -9.1427
    lat, lon = geodetic_from_ned(0.0, 20_000.0, lat0, lon0)
    n, e, _ = pymap3d.geodetic2ned(lat, lon, 0.0, lat0, lon0, 0.0)
    assert math.hypot(float(n), float(e) - 20_000.0) < 1e-6


def test_longitude_wraps_across_the_antimeridian():
    lat, lon = geodetic_from_ned(0.0, 10_000.0, 0.0, 179.99)
    assert -180.0 <= lon < -179.9
    n, e = ned_from_geodetic(lat, lon, 0.0, 179.99)
    assert (n, e) == pytest.approx((0.0, 10_000.0), abs=1e-6)

"""Tests for quad_core.geodesy.

Oracle: pymap3d (written by others; degrees off via deg=False). Stated tolerances:
* within 10 km of home and below 10 km altitude: 1e-6 m, for every conversion;
* far from home (up to 1000 km) and high (up to 100 km): 1e-6 m for the forward
  maps (geodetic2ecef, ned2ecef, enu2ecef); 1e-4 m for those going through
  pymap3d's ecef2geodetic, whose own error grows with altitude (measured 1.4e-5 m
  at 100 km, 0.7 m at 2000 km, ~80 m at 40 000 km);
* above that, our inverse is checked against an independent extended-precision
  (np.longdouble) evaluation of the forward formula instead.
Our own round trips are at the float64 floor: ~2 ulp of the ECEF coordinates
(an ulp of 6.4e6 m is 9.3e-10 m).
"""
import math

import numpy as np
import pymap3d
import pytest
from hypothesis import given, strategies as st
from scipy.spatial.transform import Rotation

from quad_core import geodesy as G
from quad_core.constants import EARTH_RATE_RADPS, WGS84_A_M, WGS84_B_M
from quad_core.frames import ned_to_enu

NEAR_TOL_M = 1e-6
FAR_INV_TOL_M = 1e-4
HALF_PI = math.pi / 2

lats = st.one_of(st.floats(-HALF_PI, HALF_PI), st.sampled_from([HALF_PI, -HALF_PI, 0.0]))
lons = st.floats(-math.pi, math.pi)
homes = st.builds(G.GeoPoint, lats, lons, st.floats(-500.0, 5000.0))


def ground_m(p: G.GeoPoint, lat_rad, lon_rad, alt_m):
    """Distance-like error [m] between p and (lat, lon, alt): angles scaled by the radius."""
    r = WGS84_A_M + p.alt_m
    dlon = math.remainder(p.lon_rad - lon_rad, 2 * math.pi)
    return max(abs(p.lat_rad - lat_rad) * r, abs(dlon) * r * math.cos(p.lat_rad),
               abs(p.alt_m - alt_m))


def dmax(a, b):
    return float(np.max(np.abs(np.asarray(a, float) - np.asarray(b, float))))


def offsets(dist_m, alt_m):
    return st.tuples(st.floats(-dist_m, dist_m), st.floats(-dist_m, dist_m),
                     st.floats(-alt_m, 200.0)).map(np.array)


# ---------------------------------------------------------------------------
# known answers
# ---------------------------------------------------------------------------


def test_known_points():
    assert np.allclose(G.geodetic_to_ecef(G.GeoPoint(0, 0, 0)), [WGS84_A_M, 0, 0], atol=1e-9)
    assert dmax(G.geodetic_to_ecef(G.GeoPoint(0, HALF_PI, 10.0)), [0, WGS84_A_M + 10, 0]) < 1e-9
    assert np.allclose(G.geodetic_to_ecef(G.GeoPoint(HALF_PI, 0, 0)), [0, 0, WGS84_B_M], atol=1e-9)
    p = G.ecef_to_geodetic([0.0, 0.0, -WGS84_B_M - 100.0])      # south pole, 100 m up
    assert p.lat_rad == -HALF_PI and p.lon_rad == 0.0 and abs(p.alt_m - 100.0) < 1e-9
    p = G.ecef_to_geodetic([WGS84_A_M - 1.0, 0.0, 0.0])         # 1 m below the ellipsoid
    assert p.lat_rad == 0.0 and abs(p.alt_m + 1.0) < 1e-9


def test_ned_axes_at_lat0_lon0():
    # at (0, 0): North = +z_ecef, East = +y_ecef, Down = -x_ecef
    R = G.rotation_ned_ecef(0.0, 0.0)
    assert np.array_equal(R, [[0, 0, 1], [0, 1, 0], [-1, 0, 0]])
    home = G.GeoPoint.from_deg(47.3977, 8.5456, 488.0)
    up = G.GeoPoint(home.lat_rad, home.lon_rad, home.alt_m + 100.0)
    assert np.allclose(G.geodetic_to_ned(up, home), [0, 0, -100.0], atol=1e-8)
    assert np.allclose(G.geodetic_to_enu(up, home), [0, 0, 100.0], atol=1e-8)
    north = G.GeoPoint(home.lat_rad + 1e-5, home.lon_rad, home.alt_m)
    n = G.geodetic_to_ned(north, home)
    assert n[0] > 60 and abs(n[1]) < 1e-6 and abs(n[2]) < 1e-3        # ~64 m North, level
    assert abs(G.GeoPoint.from_deg(10.0, 20.0).lat_deg - 10.0) < 1e-14


@given(lats, lons)
def test_local_rotations_orthonormal(lat, lon):
    R = G.rotation_ned_ecef(lat, lon)
    assert np.max(np.abs(R @ R.T - np.eye(3))) < 1e-15 and abs(np.linalg.det(R) - 1) < 1e-15
    assert np.array_equal(G.rotation_enu_ecef(lat, lon), np.array([R[1], R[0], -R[2]]))
    # D axis is minus the ellipsoid normal (the direction of increasing altitude)
    p = G.GeoPoint(lat, lon, 0.0)
    up = G.geodetic_to_ecef(G.GeoPoint(lat, lon, 1.0)) - G.geodetic_to_ecef(p)
    assert np.allclose(R[2], -up, atol=1e-8)


# ---------------------------------------------------------------------------
# pymap3d oracle
# ---------------------------------------------------------------------------


@given(lats, lons, st.floats(-1e3, 1e6))
def test_geodetic_to_ecef_matches_pymap3d(lat, lon, alt):
    x = G.geodetic_to_ecef(G.GeoPoint(lat, lon, alt))
    assert np.max(np.abs(x - pymap3d.geodetic2ecef(lat, lon, alt, deg=False))) < NEAR_TOL_M


@given(lats, lons, st.floats(-1e3, 1e4))
def test_ecef_to_geodetic_matches_pymap3d(lat, lon, alt):
    x = pymap3d.geodetic2ecef(lat, lon, alt, deg=False)
    p = G.ecef_to_geodetic(x)
    assert ground_m(p, *pymap3d.ecef2geodetic(*x, deg=False)) < NEAR_TOL_M
    assert ground_m(p, lat, lon, alt) < NEAR_TOL_M


@given(homes, offsets(1e4, 1e4))
def test_local_frames_match_pymap3d_near_home(home, d):
    h = (home.lat_rad, home.lon_rad, home.alt_m)
    x = pymap3d.ned2ecef(*d, *h, deg=False)
    assert np.max(np.abs(G.ned_to_ecef(d, home) - x)) < NEAR_TOL_M
    assert dmax(G.ecef_to_ned(x, home), pymap3d.ecef2ned(*x, *h, deg=False)) < NEAR_TOL_M
    assert dmax(G.enu_to_ecef(d, home), pymap3d.enu2ecef(*d, *h, deg=False)) < NEAR_TOL_M
    assert dmax(G.ecef_to_enu(x, home), pymap3d.ecef2enu(*x, *h, deg=False)) < NEAR_TOL_M
    g = G.ned_to_geodetic(d, home)
    assert ground_m(g, *pymap3d.ned2geodetic(*d, *h, deg=False)) < NEAR_TOL_M
    ref = pymap3d.enu2geodetic(*d, *h, deg=False)
    assert ground_m(G.enu_to_geodetic(d, home), *ref) < NEAR_TOL_M
    gl = (g.lat_rad, g.lon_rad, g.alt_m)
    assert dmax(G.geodetic_to_ned(g, home), pymap3d.geodetic2ned(*gl, *h, deg=False)) < NEAR_TOL_M
    assert dmax(G.geodetic_to_enu(g, home), pymap3d.geodetic2enu(*gl, *h, deg=False)) < NEAR_TOL_M


@given(homes, offsets(1e6, 1e5))
def test_local_frames_match_pymap3d_far_from_home(home, d):
    h = (home.lat_rad, home.lon_rad, home.alt_m)
    x = pymap3d.ned2ecef(*d, *h, deg=False)
    assert np.max(np.abs(G.ned_to_ecef(d, home) - x)) < NEAR_TOL_M
    assert dmax(G.ecef_to_ned(x, home), pymap3d.ecef2ned(*x, *h, deg=False)) < NEAR_TOL_M
    assert dmax(G.enu_to_ecef(d, home), pymap3d.enu2ecef(*d, *h, deg=False)) < NEAR_TOL_M
    ref = pymap3d.ned2geodetic(*d, *h, deg=False)
    assert ground_m(G.ned_to_geodetic(d, home), *ref) < FAR_INV_TOL_M
    ref = pymap3d.enu2geodetic(*d, *h, deg=False)
    assert ground_m(G.enu_to_geodetic(d, home), *ref) < FAR_INV_TOL_M


# ---------------------------------------------------------------------------
# inverse accuracy without pymap3d (extended precision forward map), round trips
# ---------------------------------------------------------------------------


def _forward_longdouble(p: G.GeoPoint) -> np.ndarray:
    L = np.longdouble
    lat, lon, h = L(p.lat_rad), L(p.lon_rad), L(p.alt_m)
    a, f = L(WGS84_A_M), L(1) / L('298.257223563')
    e2 = f * (2 - f)
    s = np.sin(lat)
    n = a / np.sqrt(1 - e2 * s * s)
    r = (n + h) * np.cos(lat)
    return np.array([r * np.cos(lon), r * np.sin(lon), (n * (1 - e2) + h) * s])


@pytest.mark.skipif(np.finfo(np.longdouble).eps > 1e-18, reason='needs 80-bit long double')
@given(lats, lons, st.one_of(st.floats(-1e3, 1e4), st.floats(1e4, 4e7)))
def test_ecef_to_geodetic_at_float64_floor_even_high_up(lat, lon, alt):
    x = G.geodetic_to_ecef(G.GeoPoint(lat, lon, alt))
    p = G.ecef_to_geodetic(x)
    err = float(np.max(np.abs(_forward_longdouble(p) - x.astype(np.longdouble))))
    # 4 ulp of the largest ECEF coordinate (the returned lat/lon are doubles too)
    assert err <= 4 * np.spacing(np.max(np.abs(x)))


@given(lats, lons, st.floats(-1e3, 4e7))
def test_geodetic_ecef_round_trip(lat, lon, alt):
    p = G.GeoPoint(lat, lon, alt)
    x = G.geodetic_to_ecef(p)
    q = G.ecef_to_geodetic(x)
    assert np.max(np.abs(G.geodetic_to_ecef(q) - x)) <= 4 * np.spacing(np.max(np.abs(x)))
    assert ground_m(q, lat, lon, alt) < 1e-8 * max(1.0, alt / 1e6)
    if abs(lat) < HALF_PI:
        assert -math.pi < q.lon_rad <= math.pi


@given(homes, offsets(1e6, 1e5))
def test_local_round_trips(home, d):
    assert np.allclose(G.ecef_to_ned(G.ned_to_ecef(d, home), home), d, rtol=0, atol=1e-8)
    assert np.allclose(G.ecef_to_enu(G.enu_to_ecef(d, home), home), d, rtol=0, atol=1e-8)
    assert np.allclose(G.geodetic_to_ned(G.ned_to_geodetic(d, home), home), d, rtol=0, atol=1e-8)
    assert np.allclose(G.geodetic_to_enu(G.enu_to_geodetic(d, home), home), d, rtol=0, atol=1e-8)
    x = G.ned_to_ecef(d, home)
    assert np.array_equal(G.ecef_to_enu(x, home), ned_to_enu(G.ecef_to_ned(x, home)))
    v = G.ned_vector_to_ecef(d, home)
    assert np.allclose(G.ecef_vector_to_ned(v, home), d, atol=1e-9)
    assert abs(np.linalg.norm(v) - np.linalg.norm(d)) < 1e-9


# ---------------------------------------------------------------------------
# ECI <-> ECEF
# ---------------------------------------------------------------------------

times = st.floats(-1e6, 1e6)
thetas = st.floats(-math.pi, math.pi)
coord = st.floats(-7e6, 7e6)
ecef_pts = st.tuples(coord, coord, coord).map(np.array)


@given(times, thetas, ecef_pts)
def test_eci_rotation(t, th0, p):
    theta = EARTH_RATE_RADPS * t + th0
    assert G.earth_rotation_angle_rad(t, th0) == theta
    R = G.rotation_eci_ecef(t, th0)
    assert np.allclose(R, Rotation.from_rotvec([0, 0, theta]).as_matrix(), atol=1e-15)
    pe = G.ecef_to_eci(p, t, th0)
    assert np.allclose(G.eci_to_ecef(pe, t, th0), p, atol=1e-8)
    assert pe[2] == p[2]                                     # rotation about z only
    assert abs(np.hypot(pe[0], pe[1]) - np.hypot(p[0], p[1])) < 1e-8


def test_earth_turns_east_once_per_sidereal_day():
    p = np.array([WGS84_A_M, 0.0, 0.0])                     # (lat 0, lon 0)
    quarter = 0.25 * 2 * math.pi / EARTH_RATE_RADPS
    assert np.allclose(G.ecef_to_eci(p, quarter), [0.0, WGS84_A_M, 0.0], atol=1e-6)   # moved East
    assert np.allclose(G.ecef_to_eci(p, 4 * quarter), p, atol=1e-6)
    assert abs(4 * quarter - 86164.0905) < 0.01             # sidereal day [s]


@given(times, thetas, ecef_pts, st.tuples(*[st.floats(-100, 100)] * 3).map(np.array))
def test_eci_velocity_transport_theorem(t, th0, p, v):
    """v_eci is the time derivative of the ECI position of a point moving with
    v_ecef in ECEF (central differences), and the inverse map undoes it."""
    h = 1e-2
    fd = (G.ecef_to_eci(p + v * h, t + h, th0) - G.ecef_to_eci(p - v * h, t - h, th0)) / (2 * h)
    ve = G.velocity_ecef_to_eci(p, v, t, th0)
    assert np.allclose(ve, fd, rtol=0, atol=1e-5)
    assert np.allclose(G.velocity_eci_to_ecef(G.ecef_to_eci(p, t, th0), ve, t, th0), v, atol=1e-9)
    # a point fixed on the equator moves East at omega * a in ECI
    if np.all(v == 0):
        assert abs(np.linalg.norm(ve) - EARTH_RATE_RADPS * np.hypot(p[0], p[1])) < 1e-9


# ---------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------

HOME = G.GeoPoint(0.8, 0.1, 100.0)


@pytest.mark.parametrize('fn,args,msg', [
    (G.GeoPoint, (2.0, 0.0, 0.0), r'\[-pi/2, pi/2\]'),         # degrees given as radians
    (G.GeoPoint, (float('nan'), 0.0, 0.0), r'shape \(\)'),
    (G.GeoPoint, (0.1, [1.0, 2.0], 0.0), r'shape \(\)'),
    (G.ecef_to_geodetic, ([1.0, 2.0],), r'\(3,\)'),
    (G.ecef_to_geodetic, ([0.0, 0.0, 0.0],), r'\(3,\)'),
    (G.ecef_to_geodetic, ([1.0, float('inf'), 0.0],), r'\(3,\)'),
    (G.geodetic_to_ecef, ((0.1, 0.2, 0.0),), 'GeoPoint'),
    (G.ecef_to_ned, ([1.0, 2.0, 3.0, 4.0], HOME), r'\(3,\)'),
    (G.ned_to_ecef, ([1.0, 2.0, 3.0], (0.8, 0.1, 100.0)), 'GeoPoint'),
    (G.ned_to_geodetic, ([1.0, float('nan'), 3.0], HOME), r'\(3,\)'),
    (G.enu_to_ecef, (np.zeros((3, 1)), HOME), r'\(3,\)'),
    (G.rotation_ned_ecef, (float('nan'), 0.0), r'shape \(\)'),
    (G.ecef_to_eci, ([1.0, 2.0], 0.0), r'\(3,\)'),
    (G.rotation_eci_ecef, (float('nan'),), r'shape \(\)'),
    (G.velocity_ecef_to_eci, ([1.0, 2.0, 3.0], [1.0], 0.0), r'\(3,\)'),
])
def test_bad_input_raises_value_error_with_shape(fn, args, msg):
    with pytest.raises(ValueError, match=msg):
        fn(*args)

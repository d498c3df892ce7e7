"""WGS-84 geodesy: geodetic <-> ECEF <-> local NED/ENU, and ECI <-> ECEF.

Conventions
-----------
* Geodetic coordinates are a :class:`GeoPoint` ``(lat_rad, lon_rad, alt_m)``:
  geodetic latitude and longitude in **radians** (``GeoPoint.from_deg`` for
  degrees), ``alt_m`` the height above the WGS-84 ellipsoid [m] (not above mean
  sea level). Latitude positive North, longitude positive East.
* ECEF (doc 000 "ECEF frame", doc 003 sec. 1.3): origin at the Earth's centre,
  z to the North pole, x to (lat 0, lon 0), y to (lat 0, lon 90 deg E). Metres.
* Local frames about a home point: NED (``map_ned``) and ENU (``map``); ENU is
  exactly the NED -> ENU permutation of NED (quad_core.frames.ned_to_enu).
* ECI (doc 000, doc 003 sec. 1.4): same origin and z axis as ECEF; the ECEF
  frame rotates about z by theta(t) = EARTH_RATE_RADPS * t + theta0, so
  p_eci = Rz(theta) p_ecef (doc 003 sec. 1.4.1 [L_IE]). This simple model has no
  precession, nutation or polar motion (fine for simulation, not for astronomy).
Constants come from quad_core.constants (WGS-84, Earth rate).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from quad_core.constants import EARTH_RATE_RADPS, WGS84_A_M, WGS84_B_M, WGS84_E2, WGS84_F
from quad_core.frames import check_scalar, check_vector, ned_to_enu, enu_to_ned, rot_z

_EP2 = WGS84_E2 / (1.0 - WGS84_E2)     # second eccentricity squared


@dataclass(frozen=True)
class GeoPoint:
    """WGS-84 geodetic position: lat_rad in [-pi/2, pi/2], lon_rad (any finite
    value; ecef_to_geodetic returns (-pi, pi]), alt_m height above the ellipsoid [m]."""
    lat_rad: float
    lon_rad: float
    alt_m: float = 0.0

    def __post_init__(self):
        for k in ('lat_rad', 'lon_rad', 'alt_m'):
            object.__setattr__(self, k, check_scalar(getattr(self, k), k))
        if abs(self.lat_rad) > 0.5 * math.pi:
            raise ValueError(f'lat_rad must be in [-pi/2, pi/2], got {self.lat_rad!r} '
                             '(latitude is in radians; use GeoPoint.from_deg for degrees)')

    @classmethod
    def from_deg(cls, lat_deg: float, lon_deg: float, alt_m: float = 0.0) -> 'GeoPoint':
        return cls(math.radians(check_scalar(lat_deg, 'lat_deg')),
                   math.radians(check_scalar(lon_deg, 'lon_deg')), alt_m)

    @property
    def lat_deg(self) -> float:
        return math.degrees(self.lat_rad)

    @property
    def lon_deg(self) -> float:
        return math.degrees(self.lon_rad)


def _check_point(p, name):
    if not isinstance(p, GeoPoint):
        raise ValueError(f'{name} must be a GeoPoint(lat_rad, lon_rad, alt_m), '
                         f'got {type(p).__name__}')
    return p


# ---------------------------------------------------------------------------
# geodetic <-> ECEF
# ---------------------------------------------------------------------------


def prime_vertical_radius_m(lat_rad: float) -> float:
    """N(lat) = a / sqrt(1 - e^2 sin^2 lat) [m]."""
    s = math.sin(lat_rad)
    return WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * s * s)


def geodetic_to_ecef(point: GeoPoint) -> np.ndarray:
    """GeoPoint -> p_ecef_m (3,):
    x = (N + h) cos(lat) cos(lon), y = (N + h) cos(lat) sin(lon),
    z = (N (1 - e^2) + h) sin(lat)."""
    _check_point(point, 'point')
    sl, cl = math.sin(point.lat_rad), math.cos(point.lat_rad)
    n = prime_vertical_radius_m(point.lat_rad)
    r = (n + point.alt_m) * cl
    return np.array([r * math.cos(point.lon_rad), r * math.sin(point.lon_rad),
                     (n * (1.0 - WGS84_E2) + point.alt_m) * sl])


def ecef_to_geodetic(p_ecef_m) -> GeoPoint:
    """p_ecef_m (3,) -> GeoPoint (lon in (-pi, pi]).

    Bowring's iteration on the reduced latitude beta (tan beta = (1 - f) tan lat):
        lat = atan2(z + e'^2 b sin^3 beta, p - e^2 a cos^3 beta),
    started from the surface point's beta; 2-3 iterations reach machine precision
    near the Earth's surface, up to 10 are allowed for far points. The height uses
        h = p cos(lat) + (z + e^2 N sin lat) sin lat - N,
    which is well conditioned at the poles and the equator. On the polar axis lon
    is 0. Valid outside the ellipsoid's evolute (more than ~43 km from the Earth's
    centre); the centre itself raises ValueError.
    """
    x, y, z = check_vector(p_ecef_m, 3, 'p_ecef_m').tolist()
    p = math.hypot(x, y)
    if p == 0.0 and z == 0.0:
        raise ValueError('p_ecef_m of shape (3,) must not be the Earth centre (0, 0, 0)')
    lon = math.atan2(y, x)
    if lon == -math.pi:     # keep the documented range (-pi, pi]
        lon = math.pi
    a, b = WGS84_A_M, WGS84_B_M
    beta = math.atan2(a * z, b * p)
    lat = beta
    for _ in range(10):
        sb, cb = math.sin(beta), math.cos(beta)
        lat = math.atan2(z + _EP2 * b * sb * sb * sb, p - WGS84_E2 * a * cb * cb * cb)
        beta_new = math.atan2((1.0 - WGS84_F) * math.sin(lat), math.cos(lat))
        if abs(beta_new - beta) <= 1e-16:
            break
        beta = beta_new
    sl, cl = math.sin(lat), math.cos(lat)
    n = prime_vertical_radius_m(lat)
    h = p * cl + (z + WGS84_E2 * n * sl) * sl - n
    return GeoPoint(lat, lon, h)


# ---------------------------------------------------------------------------
# ECEF <-> local NED / ENU about a home point
# ---------------------------------------------------------------------------


def rotation_ned_ecef(lat_rad: float, lon_rad: float) -> np.ndarray:
    """R_ned_ecef (v_ned = R_ned_ecef v_ecef) at geodetic (lat, lon) [rad]
    (doc 003 sec. 1.5.1 [L_EV]: yaw = lon, then pitch = -(90 deg + lat)):

        [[-sin(lat) cos(lon), -sin(lat) sin(lon),  cos(lat)],
         [-sin(lon),           cos(lon),           0       ],
         [-cos(lat) cos(lon), -cos(lat) sin(lon), -sin(lat)]]
    """
    lat = check_scalar(lat_rad, 'lat_rad')
    lon = check_scalar(lon_rad, 'lon_rad')
    sl, cl = math.sin(lat), math.cos(lat)
    so, co = math.sin(lon), math.cos(lon)
    return np.array([[-sl * co, -sl * so, cl],
                     [-so, co, 0.0],
                     [-cl * co, -cl * so, -sl]])


def rotation_enu_ecef(lat_rad: float, lon_rad: float) -> np.ndarray:
    """R_enu_ecef = R_enu_ned R_ned_ecef (rows E, N, U; exact row permutation)."""
    R = rotation_ned_ecef(lat_rad, lon_rad)
    return np.array([R[1], R[0], -R[2]])


@functools.lru_cache(maxsize=64)
def _home(home: GeoPoint):
    # Cached per home point (GeoPoint is frozen, hence hashable): a node converts
    # many points about one home. Read-only so callers cannot corrupt the cache.
    p0 = geodetic_to_ecef(home)
    R = rotation_ned_ecef(home.lat_rad, home.lon_rad)
    p0.setflags(write=False)
    R.setflags(write=False)
    return p0, R


def ecef_to_ned(p_ecef_m, home: GeoPoint) -> np.ndarray:
    """p_ned_m = R_ned_ecef(home) (p_ecef - p_ecef(home)) [m]."""
    p = check_vector(p_ecef_m, 3, 'p_ecef_m')
    p0, R = _home(_check_point(home, 'home'))
    return R @ (p - p0)


def ned_to_ecef(p_ned_m, home: GeoPoint) -> np.ndarray:
    """p_ecef_m = p_ecef(home) + R_ned_ecef(home)^T p_ned [m]."""
    p = check_vector(p_ned_m, 3, 'p_ned_m')
    p0, R = _home(_check_point(home, 'home'))
    return p0 + R.T @ p


def ecef_to_enu(p_ecef_m, home: GeoPoint) -> np.ndarray:
    """p_enu_m about home (exact NED -> ENU permutation of :func:`ecef_to_ned`)."""
    return ned_to_enu(ecef_to_ned(p_ecef_m, home))


def enu_to_ecef(p_enu_m, home: GeoPoint) -> np.ndarray:
    """p_ecef_m from p_enu_m about home."""
    return ned_to_ecef(enu_to_ned(p_enu_m), home)


def ecef_vector_to_ned(v_ecef, home: GeoPoint) -> np.ndarray:
    """Free vector (velocity, force) ECEF -> NED axes at home (rotation only)."""
    return _home(_check_point(home, 'home'))[1] @ check_vector(v_ecef, 3, 'v_ecef')


def ned_vector_to_ecef(v_ned, home: GeoPoint) -> np.ndarray:
    """Free vector NED axes at home -> ECEF (rotation only)."""
    return _home(_check_point(home, 'home'))[1].T @ check_vector(v_ned, 3, 'v_ned')


def geodetic_to_ned(point: GeoPoint, home: GeoPoint) -> np.ndarray:
    """p_ned_m of a geodetic point in the NED frame at home."""
    return ecef_to_ned(geodetic_to_ecef(point), home)


def ned_to_geodetic(p_ned_m, home: GeoPoint) -> GeoPoint:
    """GeoPoint of p_ned_m given in the NED frame at home."""
    return ecef_to_geodetic(ned_to_ecef(p_ned_m, home))


def geodetic_to_enu(point: GeoPoint, home: GeoPoint) -> np.ndarray:
    """p_enu_m of a geodetic point in the ENU frame at home."""
    return ecef_to_enu(geodetic_to_ecef(point), home)


def enu_to_geodetic(p_enu_m, home: GeoPoint) -> GeoPoint:
    """GeoPoint of p_enu_m given in the ENU frame at home."""
    return ecef_to_geodetic(enu_to_ecef(p_enu_m, home))


# ---------------------------------------------------------------------------
# ECI <-> ECEF (Earth rotation about z)
# ---------------------------------------------------------------------------


def earth_rotation_angle_rad(t_s: float, theta0_rad: float = 0.0) -> float:
    """theta(t) = EARTH_RATE_RADPS * t + theta0 [rad] (doc 003 sec. 1.4:
    theta = theta0 + Omega_E (t - t0), with t measured from t0)."""
    return EARTH_RATE_RADPS * check_scalar(t_s, 't_s') + check_scalar(theta0_rad, 'theta0_rad')


def rotation_eci_ecef(t_s: float, theta0_rad: float = 0.0) -> np.ndarray:
    """R_eci_ecef = Rz(theta(t)) (doc 003 sec. 1.4.1 [L_IE]): p_eci = R_eci_ecef p_ecef."""
    return rot_z(earth_rotation_angle_rad(t_s, theta0_rad))


def ecef_to_eci(p_ecef_m, t_s: float, theta0_rad: float = 0.0) -> np.ndarray:
    """Position ECEF -> ECI at time t_s [s]."""
    return rotation_eci_ecef(t_s, theta0_rad) @ check_vector(p_ecef_m, 3, 'p_ecef_m')


def eci_to_ecef(p_eci_m, t_s: float, theta0_rad: float = 0.0) -> np.ndarray:
    """Position ECI -> ECEF at time t_s [s]."""
    return rotation_eci_ecef(t_s, theta0_rad).T @ check_vector(p_eci_m, 3, 'p_eci_m')


_OMEGA_E = np.array([0.0, 0.0, EARTH_RATE_RADPS])


def velocity_ecef_to_eci(p_ecef_m, v_ecef_mps, t_s: float, theta0_rad: float = 0.0) -> np.ndarray:
    """Inertial velocity in ECI axes from the Earth-relative velocity in ECEF axes
    (transport theorem, doc 003 sec. 1.3.1): v_eci = R_eci_ecef (v_ecef + Omega_E x p_ecef)."""
    p = check_vector(p_ecef_m, 3, 'p_ecef_m')
    v = check_vector(v_ecef_mps, 3, 'v_ecef_mps')
    return rotation_eci_ecef(t_s, theta0_rad) @ (v + np.cross(_OMEGA_E, p))


def velocity_eci_to_ecef(p_eci_m, v_eci_mps, t_s: float, theta0_rad: float = 0.0) -> np.ndarray:
    """Earth-relative velocity in ECEF axes from the inertial one in ECI axes:
    v_ecef = R_eci_ecef^T v_eci - Omega_E x p_ecef."""
    R = rotation_eci_ecef(t_s, theta0_rad)
    p_ecef = R.T @ check_vector(p_eci_m, 3, 'p_eci_m')
    return R.T @ check_vector(v_eci_mps, 3, 'v_eci_mps') - np.cross(_OMEGA_E, p_ecef)

"""Physical constants: the one place for each of them (SI units)."""

#: Standard gravity [m/s^2], acting along +z of NED (down).
GRAVITY_MPS2 = 9.80665

# WGS-84 ellipsoid (NIMA TR8350.2).
WGS84_A_M = 6378137.0                      #: semi-major axis [m]
WGS84_F = 1.0 / 298.257223563              #: flattening [-]
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)    #: semi-minor axis [m]
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)       #: first eccentricity squared [-]
#: Earth rotation rate about the ECEF/ECI z axis [rad/s] (WGS-84).
EARTH_RATE_RADPS = 7.2921151467e-5

"""Local NED ↔ global (WGS84) coordinates around a reference point, as PX4 does it.

PX4 maps its local frame to latitude/longitude with an azimuthal equidistant projection on a
sphere of radius 6 371 000 m (``lib/geo``: ``map_projection_project`` / ``reproject``). The
simulated vehicle and :class:`~tiltx_mission.vehicle.Vehicle` both use these functions, so a
``goto_ned`` target survives the round trip through latitude/longitude (to the 1e-7° ≈ 1 cm
resolution of MAVLink's integer coordinates).

Altitudes: ``down_m`` is positive downwards from the reference altitude (AMSL), so
``absolute_altitude_m = ref_alt_m - down_m``.
"""

from __future__ import annotations

import math

EARTH_RADIUS_M = 6_371_000.0


def ned_to_global(
    ref_lat_deg: float, ref_lon_deg: float, ref_alt_m: float, north_m: float, east_m: float, down_m: float
) -> tuple[float, float, float]:
    """Local NED offset from the reference → (latitude_deg, longitude_deg, altitude_amsl_m)."""
    lat0 = math.radians(ref_lat_deg)
    lon0 = math.radians(ref_lon_deg)
    x = north_m / EARTH_RADIUS_M
    y = east_m / EARTH_RADIUS_M
    c = math.hypot(x, y)
    if c < 1e-15:
        return ref_lat_deg, ref_lon_deg, ref_alt_m - down_m
    sin_c, cos_c = math.sin(c), math.cos(c)
    sin_lat0, cos_lat0 = math.sin(lat0), math.cos(lat0)
    lat = math.asin(cos_c * sin_lat0 + x * sin_c * cos_lat0 / c)
    lon = lon0 + math.atan2(y * sin_c, c * cos_lat0 * cos_c - x * sin_lat0 * sin_c)
    return math.degrees(lat), math.degrees(lon), ref_alt_m - down_m


def global_to_ned(
    ref_lat_deg: float, ref_lon_deg: float, ref_alt_m: float, lat_deg: float, lon_deg: float, alt_m: float
) -> tuple[float, float, float]:
    """(latitude_deg, longitude_deg, altitude_amsl_m) → local NED offset from the reference."""
    lat0 = math.radians(ref_lat_deg)
    lon0 = math.radians(ref_lon_deg)
    lat = math.radians(lat_deg)
    lon = math.radians(lon_deg)
    sin_lat0, cos_lat0 = math.sin(lat0), math.cos(lat0)
    sin_lat, cos_lat = math.sin(lat), math.cos(lat)
    cos_dlon = math.cos(lon - lon0)
    arg = max(-1.0, min(1.0, sin_lat0 * sin_lat + cos_lat0 * cos_lat * cos_dlon))
    c = math.acos(arg)
    k = 1.0 if abs(c) < 1e-12 else c / math.sin(c)
    north = k * (cos_lat0 * sin_lat - sin_lat0 * cos_lat * cos_dlon) * EARTH_RADIUS_M
    east = k * cos_lat * math.sin(lon - lon0) * EARTH_RADIUS_M
    return north, east, ref_alt_m - alt_m

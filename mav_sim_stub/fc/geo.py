"""NED <-> WGS-84 conversion about a fixed geographic origin (flat-earth, fine for < 10 km).

The local NED origin is the ground point under the vehicle's start (``SIM_OPOS_*`` params);
altitudes are metres above mean sea level (AMSL) unless a name says otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

EARTH_RADIUS_M = 6_378_137.0


@dataclass(frozen=True)
class GeoOrigin:
    """Geographic position of local NED (0, 0, 0)."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float

    def __post_init__(self) -> None:
        if not (-90.0 < self.lat_deg < 90.0) or not (-180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"origin ({self.lat_deg}, {self.lon_deg}) is not a valid lat/lon")
        if not math.isfinite(self.alt_amsl_m):
            raise ValueError("origin altitude must be finite")

    def to_global(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_amsl_m) of a local NED point."""
        lat = self.lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))))
        return lat, lon, self.alt_amsl_m - down_m

    def to_ned(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> tuple[float, float, float]:
        """Local NED (north_m, east_m, down_m) of a global point.

        Raises:
            ValueError: non-finite or out-of-range coordinates.
        """
        if not all(math.isfinite(v) for v in (lat_deg, lon_deg, alt_amsl_m)):
            raise ValueError("coordinates must be finite")
        if not (-90.0 <= lat_deg <= 90.0) or not (-180.0 <= lon_deg <= 180.0):
            raise ValueError(f"({lat_deg}, {lon_deg}) is not a valid lat/lon")
        north = math.radians(lat_deg - self.lat_deg) * EARTH_RADIUS_M
        dlon = (lon_deg - self.lon_deg + 180.0) % 360.0 - 180.0
        east = math.radians(dlon) * EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))
        return north, east, self.alt_amsl_m - alt_amsl_m

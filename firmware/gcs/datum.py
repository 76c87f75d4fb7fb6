"""The fixed geodetic datum that ties the fleet's local ENU frame (x east, y north, metres) to the
latitude/longitude a ground station shows. Local tangent plane (equirectangular) about the datum:
exact enough over a field of a few hundred metres (< 1 mm error at 500 m), and to_global/to_local
are each other's inverse, so a mission uploaded in lat/lon comes back to the same metres."""

from __future__ import annotations

import math
from dataclasses import dataclass

EARTH_RADIUS_M = 6_378_137.0  # WGS-84 equatorial radius
DEFAULT_DATUM = (47.397742, 8.545594, 488.0)  # lat [deg], lon [deg], alt AMSL [m]: a field, not 0,0


@dataclass(frozen=True)
class Datum:
    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        if not (-90.0 < self.lat_deg < 90.0 and -180.0 <= self.lon_deg <= 180.0 and math.isfinite(self.alt_m)):
            raise ValueError(f"datum {self.lat_deg}, {self.lon_deg}, {self.alt_m} is not a place on Earth")

    def to_global(self, east_m: float, north_m: float) -> tuple[float, float]:
        """(lat, lon) [deg] of a local point."""
        lat = self.lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))))
        return lat, lon

    def to_local(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(east, north) [m] of a global point."""
        north = math.radians(lat_deg - self.lat_deg) * EARTH_RADIUS_M
        east = math.radians(lon_deg - self.lon_deg) * EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))
        return east, north


def parse_datum(text: str) -> Datum:
    """'LAT,LON,ALT' (degrees, degrees, metres) as given on the command line."""
    parts = text.split(",")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"datum wants LAT,LON,ALT in degrees, degrees, metres; got {text!r}") from None
    return Datum(lat, lon, alt)

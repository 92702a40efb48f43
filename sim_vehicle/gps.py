"""The emulator's GPS receiver: what GPS_RAW_INT reports (fix, satellites, accuracies), and the one
local NED -> geodetic conversion GPS_RAW_INT, GLOBAL_POSITION_INT and HOME_POSITION share (so the
three agree to the last digit)."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["GpsParams", "ned_to_geodetic", "geodetic_to_ned", "EARTH_RADIUS_M"]

EARTH_RADIUS_M = 6378137.0  # WGS-84 equatorial radius (m)


def ned_to_geodetic(x_m: float, y_m: float, z_m: float, lat0_deg: float, lon0_deg: float,
                    alt0_m: float) -> tuple[float, float, float]:
    """(lat deg, lon deg, alt m AMSL) of the NED point (x north, y east, z down; m) around the home
    (lat0, lon0 deg; alt0 m AMSL): a flat earth tangent at home, exact to mm over the few hundred
    metres a small vehicle flies (PX4's map_projection is the same to first order)."""
    lat = lat0_deg + math.degrees(x_m / EARTH_RADIUS_M)
    lon = lon0_deg + math.degrees(y_m / (EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))))
    return lat, lon, alt0_m - z_m


def geodetic_to_ned(lat_deg: float, lon_deg: float, alt_m: float, lat0_deg: float, lon0_deg: float,
                    alt0_m: float) -> tuple[float, float, float]:
    """The inverse of :func:`ned_to_geodetic`: the NED point (m) of (lat, lon deg; alt m AMSL)
    around the home (lat0, lon0 deg; alt0 m AMSL), on the same flat earth, so a position target
    given as GLOBAL_POSITION_INT reported it lands on the same local point."""
    x = math.radians(lat_deg - lat0_deg) * EARTH_RADIUS_M
    y = math.radians(lon_deg - lon0_deg) * EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))
    return x, y, alt0_m - alt_m


@dataclass(frozen=True, slots=True)
class GpsParams:
    """The receiver as a GCS sees it (GPS_RAW_INT).

    fix_type: GPS_FIX_TYPE (3 = 3D fix). satellites: visible satellites. hdop, vdop: dilution of
    precision (unitless; eph/epv on the wire are x100). h_acc_m, v_acc_m, vel_acc_m_s: 1-sigma
    accuracies (m, m, m/s). rate_hz: fix rate (Hz; the ONBOARD link's "unlimited" GPS_RAW_INT rate).
    """

    fix_type: int = 3
    satellites: int = 12
    hdop: float = 0.8
    vdop: float = 1.2
    h_acc_m: float = 0.5
    v_acc_m: float = 0.8
    vel_acc_m_s: float = 0.2
    rate_hz: float = 10.0

    def __post_init__(self) -> None:
        for name, lo, hi in (("fix_type", 0, 8), ("satellites", 0, 254)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"{name} must be an integer {lo}..{hi}, got {v!r}")
        for name in ("hdop", "vdop", "h_acc_m", "v_acc_m", "vel_acc_m_s", "rate_hz"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if self.hdop > 655.34 or self.vdop > 655.34:
            raise ValueError("hdop and vdop must be <= 655.34 (uint16 x100 on the wire)")

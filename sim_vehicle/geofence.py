"""Geofence: the uploaded fence plan (polygons and circles, inclusion and exclusion) plus the
autopilots' simple limits, checked against the vehicle's position; the personality takes the
configured action on a breach. Pure: local NED metres around home, no MAVLink.

- PX4 (geofence.cpp checkPointAgainstPolygonCircle): the vehicle must be inside at least one of
  the uploaded inclusion polygons / circles (if there are any) and inside no exclusion one; a
  circle contains the points closer than its radius (so a radius of 0 contains none: PX4 accepts
  such a circle on upload, MAVSDK's geofence example sends one as "no circle");
  GF_MAX_HOR_DIST (m from home, 0 = off) and GF_MAX_VER_DIST (m above home, 0 = off). GF_ACTION:
  0 none, 1 warning, 2 Hold (default), 3 Return, 4 Terminate, 5 Land.
- ArduPilot (AC_Fence, AC_PolyFence_loader::breached): only with FENCE_ENABLE = 1; FENCE_TYPE
  bits 1 max altitude (FENCE_ALT_MAX, 100 m), 2 circle around home (FENCE_RADIUS, 300 m), 4 the
  uploaded polygons / circles (default 7: all three), every inclusion one containing the vehicle.
  FENCE_ACTION: 0 report only, 1 RTL or Land (default), 2 Land, 3 SmartRTL (flown as RTL here),
  4 Brake (flown as Hold).

A breach is reported once when it starts (the action once); back inside clears it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim_vehicle.mission_items import FENCE_CIRCLE_IN, FENCE_CIRCLE_OUT, FENCE_POLY_IN, FENCE_POLY_OUT, MissionItem

__all__ = ["FenceLimits", "Geofence", "point_in_polygon"]


@dataclass(frozen=True, slots=True)
class FenceLimits:
    """The parameter limits (m; 0 or None = off) and whether the uploaded plan counts.

    max_hor_m: distance from home (PX4 GF_MAX_HOR_DIST, ArduPilot FENCE_RADIUS with the circle bit);
    max_ver_m: altitude above home (GF_MAX_VER_DIST / FENCE_ALT_MAX with the altitude bit);
    use_plan: the uploaded polygons and circles are checked; enabled: the fence is checked at all;
    any_inclusion: inside one inclusion region is enough (PX4), else every one must contain the
    vehicle (ArduPilot).
    """

    max_hor_m: float = 0.0
    max_ver_m: float = 0.0
    use_plan: bool = True
    enabled: bool = True
    any_inclusion: bool = False


def point_in_polygon(x: float, y: float, vertices: list[tuple[float, float]]) -> bool:
    """Ray casting (the even-odd rule, as PX4's insidePolygon): True if (x, y) is inside."""
    inside = False
    n = len(vertices)
    j = n - 1
    for i in range(n):
        xi, yi = vertices[i]
        xj, yj = vertices[j]
        if (yi > y) != (yj > y) and x < (xj - xi) * (y - yi) / (yj - yi) + xi:
            inside = not inside
        j = i
    return inside


class Geofence:
    """The fence regions of the uploaded plan (``load``) and ``limits``; ``check`` gives the
    reason of a breach ("" inside), ``update`` the edge (a new breach) for the action."""

    __slots__ = ("limits", "polygons", "circles", "breached")

    def __init__(self, limits: FenceLimits | None = None) -> None:
        self.limits = limits if limits is not None else FenceLimits()
        self.polygons: list[tuple[bool, list[tuple[float, float]]]] = []  # (inclusion, vertices x/y)
        self.circles: list[tuple[bool, float, float, float]] = []  # (inclusion, x, y, radius)
        self.breached = ""

    def load(self, items: tuple[MissionItem, ...], to_local) -> None:
        """The fence plan: consecutive polygon vertices (param1 = vertex count) form one polygon;
        circles are param1 = radius (m). ``to_local(item) -> (x, y, h)``."""
        self.polygons, self.circles = [], []
        i = 0
        while i < len(items):
            it = items[i]
            if it.command in (FENCE_POLY_IN, FENCE_POLY_OUT):
                n = max(3, int(round(it.param1)))
                verts = [to_local(v)[:2] for v in items[i:i + n] if v.command == it.command]
                if len(verts) >= 3:
                    self.polygons.append((it.command == FENCE_POLY_IN, verts))
                i += max(1, len(verts))
                continue
            if it.command in (FENCE_CIRCLE_IN, FENCE_CIRCLE_OUT):
                x, y, _ = to_local(it)
                self.circles.append((it.command == FENCE_CIRCLE_IN, x, y, float(it.param1)))
            i += 1

    def check(self, x: float, y: float, h: float) -> str:
        """Why (x, y, h) (m, NED x/y, h up above home) breaches the fence, "" if it does not."""
        lim = self.limits
        if not lim.enabled or not (math.isfinite(x) and math.isfinite(y) and math.isfinite(h)):
            return ""
        if lim.max_ver_m and h > lim.max_ver_m:
            return f"max altitude {lim.max_ver_m:g} m"
        if lim.max_hor_m and math.hypot(x, y) > lim.max_hor_m:
            return f"max distance {lim.max_hor_m:g} m"
        if not lim.use_plan:
            return ""
        any_inclusion = lim.any_inclusion
        regions = [(inc, point_in_polygon(x, y, verts), "polygon") for inc, verts in self.polygons]
        for inc, cx, cy, r in self.circles:
            d = math.hypot(x - cx, y - cy)
            regions.append((inc, d < r if any_inclusion else d <= r, "circle"))  # PX4: strictly inside
        inside_some, missed = False, ""  # inside one inclusion region; the first one that misses
        for inclusion, inside, kind in regions:
            if inside != inclusion:
                if not inclusion or not any_inclusion:
                    return f"{'inclusion' if inclusion else 'exclusion'} {kind}"
                missed = missed or f"inclusion {kind}"
            elif inclusion:
                inside_some = True
        if missed and not inside_some:
            return missed
        return ""

    def update(self, x: float, y: float, h: float, active: bool) -> str:
        """Check now (``active``: armed in the air; else nothing is breached). Returns the reason
        of a breach that starts this period ("" otherwise)."""
        reason = self.check(x, y, h) if active else ""
        new = reason if reason and not self.breached else ""
        self.breached = reason
        return new

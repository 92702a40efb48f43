"""PX4's Orbit flight task (FlightTaskOrbit, v1.14+) as position targets for the emulator's onboard
position controller: MAV_CMD_DO_ORBIT flies a circle around a centre.

- Command (applyCommandParameters): param1 radius (m; its sign is the direction, > 0 clockwise
  seen from above; NaN keeps it), param2 tangential speed (m/s; NaN keeps it), param3 yaw
  behaviour (ORBIT_YAW_BEHAVIOUR; NaN keeps it), the centre's latitude/longitude (NaN keeps it)
  and altitude (param7, m AMSL whatever the frame; NaN keeps it). A radius outside
  [1 m, MC_ORBIT_RAD_MAX] is refused ("Orbit radius limit exceeded") and changes nothing. The
  speed is limited to 10 m/s and to a centripetal acceleration below 2 m/s^2 (v = sqrt(2 r)).
- Activation (a new orbit): radius 1 m, 1 m/s clockwise, the centre where the vehicle is, the
  yaw behaviour MC_ORBIT_YAW_MOD; the command then overrides what it gives.
- Flight: off the circle (more than 2 m from it horizontally or NAV_MC_ALT_RAD vertically) the
  vehicle flies to its closest point on the circle at the centre's altitude, nose to the centre
  (the approach); on it, a tangential velocity plus the radial error (1/s) with the centripetal
  acceleration as feed-forward, the altitude held at the centre's, and the yaw by behaviour:
  0 front to the centre, 1 the heading when commanded, 2 uncontrolled (held), 3 front along the
  tangent, 4 RC (held: no sticks here).

Pure: local NED metres (x north, y east, h up above home), no MAVLink.
"""

from __future__ import annotations

import math

from sim_vehicle.autopilot import PositionTarget
from sim_vehicle.gps import geodetic_to_ned

__all__ = ["Orbit", "command_centre", "RADIUS_MIN_M", "VELOCITY_MAX_M_S", "ACCEL_MAX_M_S2"]

RADIUS_MIN_M = 1.0  # FlightTaskOrbit _radius_min
VELOCITY_MAX_M_S = 10.0  # _velocity_max
ACCEL_MAX_M_S2 = 2.0  # _acceleration_max (centripetal)
ON_CIRCLE_M = 2.0  # _horizontal_acceptance_radius

YAW_FRONT_TO_CENTER, YAW_INITIAL_HEADING, YAW_UNCONTROLLED, YAW_FRONT_TANGENT, YAW_RC = range(5)


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def command_centre(p: tuple, frame: int | None,
                   home: tuple[float, float, float]) -> tuple[tuple[float, float] | None, float] | None:
    """DO_ORBIT's centre from its params ``p`` (param1..7): ((x, y) m around ``home`` (lat, lon
    deg, alt m AMSL) or None to keep it, the altitude above home or NaN to keep it); None if the
    latitude/longitude is out of range. ``frame``: COMMAND_INT's (lat/lon x 1e7; INT32_MAX for
    both is "no position"), None for COMMAND_LONG (degrees). The altitude is AMSL whatever the
    frame (PX4 FlightTaskOrbit: _global_local_alt0 - param7; MAVSDK sends it with frame
    GLOBAL_RELATIVE_ALT)."""
    lat, lon = p[4], p[5]
    if frame is not None:
        lat, lon = (math.nan, math.nan) if lat == lon == 2**31 - 1 else (lat * 1e-7, lon * 1e-7)
    centre = None
    if math.isfinite(lat) and math.isfinite(lon):
        if not (abs(lat) <= 90.0 and abs(lon) <= 180.0):
            return None
        x, y, _ = geodetic_to_ned(lat, lon, home[2], *home)
        centre = (x, y)
    return centre, (p[6] - home[2] if math.isfinite(p[6]) else math.nan)


class Orbit:
    """One orbit: ``activate`` when the mode starts, ``command`` for each DO_ORBIT, ``target``
    every control period."""

    __slots__ = ("radius_max_m", "alt_radius_m", "default_yaw", "cx", "cy", "h", "r", "v", "yaw_behaviour",
                 "initial_heading", "approaching")

    def __init__(self, radius_max_m: float = 1000.0, alt_radius_m: float = 0.8, default_yaw: int = 0) -> None:
        self.radius_max_m = radius_max_m  # MC_ORBIT_RAD_MAX
        self.alt_radius_m = alt_radius_m  # NAV_MC_ALT_RAD
        self.default_yaw = default_yaw  # MC_ORBIT_YAW_MOD
        self.activate(0.0, 0.0, 0.0, 0.0)

    def activate(self, x: float, y: float, h: float, yaw: float) -> None:
        """A new orbit from where the vehicle is (FlightTaskOrbit::activate)."""
        self.cx, self.cy, self.h = x, y, h
        self.r, self.v = RADIUS_MIN_M, 1.0
        self.r, self.v = self._sanitized(self.r, self.v)
        self.yaw_behaviour = self.default_yaw
        self.initial_heading = yaw
        self.approaching = True

    @staticmethod
    def _sanitized(r: float, v: float) -> tuple[float, float]:
        v = min(max(v, -VELOCITY_MAX_M_S), VELOCITY_MAX_M_S)
        if v * v >= ACCEL_MAX_M_S2 * r:  # too much centripetal acceleration: slower, not wider
            v = math.copysign(math.sqrt(ACCEL_MAX_M_S2 * r), v)
        return r, v

    def command(self, radius: float, speed: float, yaw_behaviour: float, centre: tuple[float, float] | None,
                h: float, yaw_now: float) -> bool:
        """A DO_ORBIT: False (nothing changed) if the radius is out of range. ``centre`` (x, y)
        or None to keep it, ``h`` the centre's altitude above home (NaN keeps it)."""
        if not self.radius_ok(radius, True):
            return False
        clockwise = self.v > 0.0
        r, speed_abs = self.r, abs(self.v)
        if math.isfinite(radius):
            clockwise, r = radius > 0.0, abs(radius)
        if math.isfinite(speed):
            speed_abs = speed
        self.r, self.v = self._sanitized(r, speed_abs if clockwise else -speed_abs)
        if math.isfinite(yaw_behaviour):
            self.yaw_behaviour = int(yaw_behaviour)
        self.initial_heading = yaw_now
        if centre is not None:
            self.cx, self.cy = centre
        if math.isfinite(h):
            self.h = h
        return True

    def radius_ok(self, radius: float, keep: bool) -> bool:
        """Whether a DO_ORBIT's param1 is accepted (NaN: the current radius if ``keep``, else
        the new orbit's 1 m)."""
        r = abs(radius) if math.isfinite(radius) else (self.r if keep else RADIUS_MIN_M)
        return RADIUS_MIN_M <= r <= self.radius_max_m

    def on_circle(self, x: float, y: float, h: float) -> bool:
        return (abs(math.hypot(x - self.cx, y - self.cy) - self.r) < ON_CIRCLE_M
                and abs(h - self.h) < self.alt_radius_m)

    def target(self, x: float, y: float, h: float) -> PositionTarget:
        """This period's target from the vehicle's position (m: x north, y east, h up)."""
        self.approaching = not self.on_circle(x, y, h)
        dx, dy = x - self.cx, y - self.cy  # centre to vehicle
        d = math.hypot(dx, dy)
        ux, uy = (dx / d, dy / d) if d > 1e-6 else (1.0, 0.0)
        if self.approaching:  # to the closest point of the circle, nose to the centre
            return PositionTarget(x_m=self.cx + ux * self.r, y_m=self.cy + uy * self.r, z_m=-self.h,
                                  yaw_rad=math.atan2(-dy, -dx) if d > 1e-6 else math.nan)
        v, r = self.v, self.r
        vx = -uy * v + (r - d) * ux  # tangential (clockwise for v > 0) + radial correction
        vy = ux * v + (r - d) * uy
        a = v * v / r  # centripetal, towards the centre
        return PositionTarget(vx_m_s=vx, vy_m_s=vy, z_m=-self.h, ax_m_s2=-ux * a, ay_m_s2=-uy * a,
                              yaw_rad=self._yaw(dx, dy))

    def _yaw(self, dx: float, dy: float) -> float:
        b = self.yaw_behaviour
        if b == YAW_INITIAL_HEADING:
            return _wrap(self.initial_heading)
        if b in (YAW_UNCONTROLLED, YAW_RC):
            return math.nan  # the heading is held
        if b == YAW_FRONT_TANGENT:
            s = 1.0 if self.v > 0.0 else -1.0
            return math.atan2(s * dx, -s * dy)
        return math.atan2(-dy, -dx)  # YAW_FRONT_TO_CENTER (and unknown values, as PX4's default)

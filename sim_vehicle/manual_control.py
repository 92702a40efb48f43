"""Stick input (MANUAL_CONTROL) and what the manual position/altitude modes make of it: PX4
POSCTL / ALTCTL, ArduPilot LOITER / ALT_HOLD, flown by the onboard position controller as an
external :class:`~sim_vehicle.autopilot.PositionTarget`. Pure: no MAVLink objects, no clocks.

Sticks (MANUAL_CONTROL, int16 -1000..1000, throttle z 0..1000; normalised here): x forward
(pitch), y right (roll), z throttle 0..1 (0.5 = centre), r yaw right. Each axis has a dead zone
around its centre (PX4 MAN_DEADZONE-like, ``deadzone``), then scales linearly to its limit:

- position mode (PX4 POSCTL, ArduPilot LOITER): x/y -> horizontal velocity in the heading frame
  up to ``max_xy_speed_m_s`` (centred: brake and hold the position), throttle -> climb / descent
  rate up to ``max_up_m_s`` / ``max_down_m_s`` (centred: hold the altitude), r -> yaw rate up to
  ``max_yaw_rate_rad_s``.
- altitude mode (PX4 ALTCTL, ArduPilot ALT_HOLD): x/y -> tilt, as the horizontal acceleration
  g tan(tilt) up to ``max_tilt_rad`` (no position hold: the vehicle drifts with the wind),
  throttle and yaw as above.

A landed vehicle leaves the ground once the throttle asks to climb (the target's ``wants_up``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim_vehicle.autopilot import PositionTarget

__all__ = ["Sticks", "StickConfig", "sticks_from_message", "position_mode_target", "altitude_mode_target"]


@dataclass(frozen=True, slots=True)
class Sticks:
    """Normalised sticks: x, y, r in [-1, 1]; z (throttle) in [0, 1]; t_s the sim time received."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.5
    r: float = 0.0
    t_s: float = -math.inf


@dataclass(frozen=True, slots=True)
class StickConfig:
    """Stick scaling (SI): deadzone (fraction of the half range), max_xy_speed_m_s, max_up_m_s,
    max_down_m_s, max_tilt_rad, max_yaw_rate_rad_s (PX4 MPC_MAN_Y_MAX 150 deg/s)."""

    deadzone: float = 0.1
    max_xy_speed_m_s: float = 2.0
    max_up_m_s: float = 1.0
    max_down_m_s: float = 0.7
    max_tilt_rad: float = math.radians(20.0)
    max_yaw_rate_rad_s: float = math.radians(150.0)

    def __post_init__(self) -> None:
        for name in ("max_xy_speed_m_s", "max_up_m_s", "max_down_m_s", "max_tilt_rad", "max_yaw_rate_rad_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if not (isinstance(self.deadzone, (int, float)) and 0.0 <= self.deadzone < 1.0):
            raise ValueError(f"deadzone must be in [0, 1), got {self.deadzone!r}")
        if not self.max_tilt_rad < math.pi / 2:
            raise ValueError(f"max_tilt_rad must be < pi/2, got {self.max_tilt_rad!r}")


def sticks_from_message(x: int, y: int, z: int, r: int, t_s: float) -> Sticks | None:
    """MANUAL_CONTROL's axes as :class:`Sticks`; None if any is out of range (x, y, r outside
    -1000..1000, z outside 0..1000): refused, the last input stays."""
    if not (-1000 <= x <= 1000 and -1000 <= y <= 1000 and -1000 <= r <= 1000 and 0 <= z <= 1000):
        return None
    return Sticks(x / 1000.0, y / 1000.0, z / 1000.0, r / 1000.0, t_s)


def _dz(v: float, dz: float) -> float:
    """Dead zone around 0, rescaled so the stick end is still 1."""
    a = abs(v)
    if a <= dz:
        return 0.0
    return math.copysign(min(1.0, (a - dz) / (1.0 - dz)), v)


def _vertical(s: Sticks, c: StickConfig) -> float:
    """Climb rate (m/s, up) from the throttle around its centre."""
    u = _dz((s.z - 0.5) * 2.0, c.deadzone)
    return u * (c.max_up_m_s if u > 0 else c.max_down_m_s)


def position_mode_target(s: Sticks, yaw_rad: float, c: StickConfig) -> PositionTarget:
    """PX4 POSCTL / ArduPilot LOITER: velocities in the heading frame, climb rate, yaw rate."""
    fwd, right = _dz(s.x, c.deadzone) * c.max_xy_speed_m_s, _dz(s.y, c.deadzone) * c.max_xy_speed_m_s
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return PositionTarget(vx_m_s=fwd * cy - right * sy, vy_m_s=fwd * sy + right * cy, vz_m_s=-_vertical(s, c),
                          yaw_rate_rad_s=_dz(s.r, c.deadzone) * c.max_yaw_rate_rad_s)


def altitude_mode_target(s: Sticks, yaw_rad: float, g: float, c: StickConfig) -> PositionTarget:
    """PX4 ALTCTL / ArduPilot ALT_HOLD: stick tilt as horizontal acceleration, climb rate, yaw rate."""
    k = g * math.tan(c.max_tilt_rad)
    fwd, right = _dz(s.x, c.deadzone) * k, _dz(s.y, c.deadzone) * k
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return PositionTarget(ax_m_s2=fwd * cy - right * sy, ay_m_s2=fwd * sy + right * cy, vz_m_s=-_vertical(s, c),
                          yaw_rate_rad_s=_dz(s.r, c.deadzone) * c.max_yaw_rate_rad_s)

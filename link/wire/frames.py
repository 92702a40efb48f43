"""Attitude on the wire: ZYX Euler angles <-> unit quaternion (w, x, y, z), body FRD to world NED,
as MAVLink's ATTITUDE_QUATERNION / SET_ATTITUDE_TARGET and MAVSDK's offboard set_attitude. Radians.
Scalar math only (the 200 Hz path calls these once per period)."""

from __future__ import annotations

import math

__all__ = ["euler_to_quaternion", "quaternion_to_euler"]


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles (rad) -> unit quaternion (w, x, y, z), body-to-NED."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def quaternion_to_euler(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Unit quaternion (w, x, y, z) -> ZYX Euler angles (roll, pitch, yaw) (rad); pitch clamped at
    +-pi/2 when rounding puts the sine just beyond 1."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(1.0 if s > 1.0 else (-1.0 if s < -1.0 else s))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw

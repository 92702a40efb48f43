"""SET_POSITION_TARGET_LOCAL_NED / SET_POSITION_TARGET_GLOBAL_INT as each autopilot reads them: type_mask,
coordinate frame, body rotation, the geodetic conversion, into one :class:`~sim_vehicle.autopilot.
PositionTarget` (local NED, SI, NaN = not given) that the emulator's onboard position controller
flies. Pure: no sockets, no clocks; every function returns ``(verdict, target, reason)`` where
``reason`` (for a one-off STATUSTEXT and the log) says why a message is not ACCEPTED.

PX4 (v1.15 mavlink_receiver.cpp handle_message_set_position_target_local_ned / _global_int):

- Each ignore bit turns its field into NaN; a NaN or inf in a used field is "not given" too (PX4
  tests PX4_ISFINITE downstream, so the bit and a NaN mean the same).
- LOCAL_NED as is. BODY_NED: velocity and acceleration rotated by the heading (v1.15; older
  releases rotate by the full attitude), any of vx/vy/vz ignored ignores all three (so do the
  acceleration bits), positions not supported (NaN). Any other frame: "coordinate frame N
  unsupported", dropped (no proof of life).
- GLOBAL_INT: the position only when none of the x/y/z bits is set, lat/lon projected around the
  local origin; GLOBAL(_INT) altitude AMSL, GLOBAL_RELATIVE_ALT(_INT) above home; terrain frames
  need a terrain estimate the emulator has not (dropped, as PX4 without one); velocity and
  acceleration NED.
- Acceleration with FORCE_SET: "force not supported", dropped. Nothing finite: "invalid". PX4 then
  takes the message as proof of life and publishes it; its position controller refuses an input
  with an axis without any setpoint or x/y not in pairs (PositionControl::_inputValid) and flies a
  failsafe setpoint: the emulator refuses such a message as INVALID (never flown, no proof of
  life), so the mistake shows as a refusal rather than a surprise.

ArduCopter (GCS_Mavlink.cpp handle_message SET_POSITION_TARGET_*, mode_guided.cpp):

- Read only in GUIDED (the caller checks). Frames LOCAL_NED, LOCAL_OFFSET_NED (position relative
  to the vehicle), BODY_NED and BODY_OFFSET_NED (relative to the vehicle and rotated by its
  heading; velocity and acceleration rotated; yaw relative to the heading); GLOBAL_INT frames
  absolute and relative (terrain: no terrain data here). Any other frame: REJECTED and GUIDED
  stops (holds position).
- Position ignored if any of its bits is set, likewise velocity and acceleration; the accepted
  combinations: position + velocity (+ acceleration as feed-forward), velocity (+ acceleration),
  acceleration, position; anything else REJECTED (GUIDED stops). FORCE_SET with an acceleration
  REJECTED. A NaN or inf in a used field is INVALID here (ArduPilot has no check and would fly it).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from sim_vehicle.autopilot import PositionTarget
from sim_vehicle.gps import geodetic_to_ned
from sim_vehicle.personality.base import SetpointVerdict

if TYPE_CHECKING:
    from controllers.types import StateEstimate

__all__ = [
    "IGN_X", "IGN_Y", "IGN_Z", "IGN_VX", "IGN_VY", "IGN_VZ", "IGN_AX", "IGN_AY", "IGN_AZ", "FORCE_SET", "IGN_YAW",
    "IGN_YAW_RATE", "IGN_POS", "IGN_VEL", "IGN_ACC", "FRAME_LOCAL_NED", "FRAME_LOCAL_OFFSET_NED", "FRAME_BODY_NED",
    "FRAME_BODY_OFFSET_NED", "px4_local", "px4_global", "ardupilot_local", "ardupilot_global",
]

# POSITION_TARGET_TYPEMASK
IGN_X, IGN_Y, IGN_Z = 1, 2, 4
IGN_VX, IGN_VY, IGN_VZ = 8, 16, 32
IGN_AX, IGN_AY, IGN_AZ = 64, 128, 256
FORCE_SET = 512
IGN_YAW, IGN_YAW_RATE = 1024, 2048
IGN_POS, IGN_VEL, IGN_ACC = IGN_X | IGN_Y | IGN_Z, IGN_VX | IGN_VY | IGN_VZ, IGN_AX | IGN_AY | IGN_AZ
# MAV_FRAME
FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT = 0, 3, 5, 6
FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED = 1, 7, 8, 9
FRAME_GLOBAL_TERRAIN_ALT, FRAME_GLOBAL_TERRAIN_ALT_INT = 10, 11
_ABSOLUTE = (FRAME_GLOBAL, FRAME_GLOBAL_INT)
_RELATIVE = (FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT)
_TERRAIN = (FRAME_GLOBAL_TERRAIN_ALT, FRAME_GLOBAL_TERRAIN_ALT_INT)
_NAN = math.nan
_OK = SetpointVerdict.ACCEPTED
_INVALID = SetpointVerdict.INVALID
_REJECTED = SetpointVerdict.REJECTED

Result = tuple[SetpointVerdict, "PositionTarget | None", str]


def _pick(mask: int, bit: int, value: float) -> float:
    """The field if used and finite, else NaN (PX4: the bit and a non-finite value are the same)."""
    return _NAN if mask & bit or not math.isfinite(value) else float(value)


def _rotate(c: float, s: float, x: float, y: float) -> tuple[float, float]:
    """(x, y) forward/right rotated by the heading (cos c, sin s) into north/east."""
    return c * x - s * y, s * x + c * y


def _finish(name: str, mask: int, pos: tuple, vel: tuple, acc: tuple, yaw: float, yaw_rate: float) -> Result:
    """PX4's last checks (force, something given) and the emulator's PositionControl input check."""
    finite = [v for v in pos + vel + acc if v == v]
    if any(a == a for a in acc) and mask & FORCE_SET:
        return _REJECTED, None, f"{name} force not supported"
    if not finite:
        return _INVALID, None, f"{name} invalid"
    try:
        target = PositionTarget(*pos, *vel, *acc, yaw, yaw_rate)
    except ValueError as e:  # an axis without a setpoint, or x/y not in pairs
        return _INVALID, None, f"{name} invalid: {e}"
    return _OK, target, ""


def px4_local(m: Any, yaw_now_rad: float) -> Result:
    """PX4's reading of SET_POSITION_TARGET_LOCAL_NED; ``yaw_now_rad`` (rad) rotates BODY_NED."""
    name = "SET_POSITION_TARGET_LOCAL_NED"
    mask, frame = m.type_mask, m.coordinate_frame
    if frame == FRAME_LOCAL_NED:
        pos = (_pick(mask, IGN_X, m.x), _pick(mask, IGN_Y, m.y), _pick(mask, IGN_Z, m.z))
        vel = (_pick(mask, IGN_VX, m.vx), _pick(mask, IGN_VY, m.vy), _pick(mask, IGN_VZ, m.vz))
        acc = (_pick(mask, IGN_AX, m.afx), _pick(mask, IGN_AY, m.afy), _pick(mask, IGN_AZ, m.afz))
    elif frame == FRAME_BODY_NED:
        c, s = math.cos(yaw_now_rad), math.sin(yaw_now_rad)
        pos = (_NAN, _NAN, _NAN)
        vel = acc = (_NAN, _NAN, _NAN)
        if not mask & IGN_VEL:
            vel = (*_rotate(c, s, m.vx, m.vy), m.vz)
        if not mask & IGN_ACC:
            acc = (*_rotate(c, s, m.afx, m.afy), m.afz)
        vel = tuple(_pick(0, 0, v) for v in vel)
        acc = tuple(_pick(0, 0, v) for v in acc)
    else:
        return _REJECTED, None, f"{name} coordinate frame {frame} unsupported"
    return _finish(name, mask, pos, vel, acc, _pick(mask, IGN_YAW, m.yaw), _pick(mask, IGN_YAW_RATE, m.yaw_rate))


def px4_global(m: Any, home: tuple[float, float, float]) -> Result:
    """PX4's reading of SET_POSITION_TARGET_GLOBAL_INT; ``home`` = (lat deg, lon deg, alt m AMSL) of
    the local origin."""
    name = "SET_POSITION_TARGET_GLOBAL_INT"
    mask, frame = m.type_mask, m.coordinate_frame
    pos = (_NAN, _NAN, _NAN)
    if not mask & IGN_POS:
        if frame in _TERRAIN:
            return _REJECTED, None, f"{name}: no terrain altitude"  # PX4 returns without one
        if frame not in _ABSOLUTE and frame not in _RELATIVE:
            return _REJECTED, None, f"{name} invalid coordinate frame {frame}"
        lat0, lon0, alt0 = home
        alt = float(m.alt) if frame in _ABSOLUTE else alt0 + float(m.alt)
        pos = geodetic_to_ned(m.lat_int * 1e-7, m.lon_int * 1e-7, alt, lat0, lon0, alt0)
        pos = tuple(_pick(0, 0, v) for v in pos)
    vel = (_pick(mask, IGN_VX, m.vx), _pick(mask, IGN_VY, m.vy), _pick(mask, IGN_VZ, m.vz))
    acc = (_pick(mask, IGN_AX, m.afx), _pick(mask, IGN_AY, m.afy), _pick(mask, IGN_AZ, m.afz))
    return _finish(name, mask, pos, vel, acc, _pick(mask, IGN_YAW, m.yaw), _pick(mask, IGN_YAW_RATE, m.yaw_rate))


def _ardupilot_combination(mask: int) -> tuple[bool, bool, bool, str]:
    """(use position, use velocity, use acceleration, reason if no valid combination)."""
    pos, vel, acc = not mask & IGN_POS, not mask & IGN_VEL, not mask & IGN_ACC
    if mask & FORCE_SET and acc:
        return False, False, False, "force not supported"
    if pos and vel:
        return True, True, acc, ""
    if vel:
        return False, True, acc, ""
    if acc and not pos:
        return False, False, True, ""
    if pos and not acc:
        return True, False, False, ""
    return False, False, False, "no valid combination of position, velocity and acceleration"


def _ardupilot_yaw(mask: int, m: Any, relative: bool, yaw_now: float) -> tuple[float, float, bool]:
    """(yaw rad or NaN, yaw rate rad/s or NaN, finite)."""
    yaw = _NAN if mask & IGN_YAW else m.yaw + (yaw_now if relative else 0.0)
    rate = _NAN if mask & IGN_YAW_RATE else m.yaw_rate
    ok = (mask & IGN_YAW or math.isfinite(yaw)) and (mask & IGN_YAW_RATE or math.isfinite(rate))
    return yaw, rate, bool(ok)


def _ardupilot_target(name: str, use: tuple[bool, bool, bool], pos: tuple, vel: tuple, acc: tuple,
                      yaw: float, rate: float) -> Result:
    nan3 = (_NAN, _NAN, _NAN)
    pos, vel, acc = (pos if use[0] else nan3), (vel if use[1] else nan3), (acc if use[2] else nan3)
    for group, used in ((pos, use[0]), (vel, use[1]), (acc, use[2])):
        if used and not all(math.isfinite(v) for v in group):
            return _INVALID, None, f"{name}: NaN or inf in a used field"
    return _OK, PositionTarget(*pos, *vel, *acc, yaw, rate), ""


def ardupilot_local(m: Any, est: "StateEstimate") -> Result:
    """ArduCopter GUIDED's reading of SET_POSITION_TARGET_LOCAL_NED (offset and body frames relative
    to the measured position ``est`` and heading)."""
    name = "SET_POSITION_TARGET_LOCAL_NED"
    mask, frame = m.type_mask, m.coordinate_frame
    if frame not in (FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED):
        return _REJECTED, None, f"{name}: coordinate frame {frame} unsupported"
    *use, reason = _ardupilot_combination(mask)
    if reason:
        return _REJECTED, None, f"{name}: {reason}"
    body = frame in (FRAME_BODY_NED, FRAME_BODY_OFFSET_NED)
    c, s = math.cos(est.yaw_rad), math.sin(est.yaw_rad)
    x, y = _rotate(c, s, m.x, m.y) if body else (m.x, m.y)
    pos = (x, y, m.z)
    if frame != FRAME_LOCAL_NED:  # the offset and body frames are relative to the vehicle
        pos = (pos[0] + est.x_m, pos[1] + est.y_m, pos[2] + est.z_m)
    vel = (*_rotate(c, s, m.vx, m.vy), m.vz) if body else (m.vx, m.vy, m.vz)
    acc = (*_rotate(c, s, m.afx, m.afy), m.afz) if body else (m.afx, m.afy, m.afz)
    yaw, rate, ok = _ardupilot_yaw(mask, m, body, est.yaw_rad)
    if not ok:
        return _INVALID, None, f"{name}: NaN or inf in a used field"
    return _ardupilot_target(name, tuple(use), pos, vel, acc, yaw, rate)


def ardupilot_global(m: Any, home: tuple[float, float, float], est: "StateEstimate") -> Result:
    """ArduCopter GUIDED's reading of SET_POSITION_TARGET_GLOBAL_INT."""
    name = "SET_POSITION_TARGET_GLOBAL_INT"
    mask, frame = m.type_mask, m.coordinate_frame
    *use, reason = _ardupilot_combination(mask)
    if reason:
        return _REJECTED, None, f"{name}: {reason}"
    pos = (_NAN, _NAN, _NAN)
    if use[0]:
        if not (abs(m.lat_int) <= 900000000 and abs(m.lon_int) <= 1800000000):  # check_latlng
            return _REJECTED, None, f"{name}: latitude/longitude out of range"
        if frame in _TERRAIN:
            return _REJECTED, None, f"{name}: no terrain data"
        if frame not in _ABSOLUTE and frame not in _RELATIVE:
            return _REJECTED, None, f"{name}: coordinate frame {frame} unsupported"
        lat0, lon0, alt0 = home
        alt = float(m.alt) if frame in _ABSOLUTE else alt0 + float(m.alt)
        pos = geodetic_to_ned(m.lat_int * 1e-7, m.lon_int * 1e-7, alt, lat0, lon0, alt0)
    yaw, rate, ok = _ardupilot_yaw(mask, m, False, est.yaw_rad)
    if not ok:
        return _INVALID, None, f"{name}: NaN or inf in a used field"
    return _ardupilot_target(name, tuple(use), pos, (m.vx, m.vy, m.vz), (m.afx, m.afy, m.afz), yaw, rate)

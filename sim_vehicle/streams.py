"""The emulator's telemetry messages, built from one measurement (pure builders: no links, no
clock). Angles rad, positions m NED, time_boot_ms the sim time in ms."""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

from link.transport import mavlink
from link.wire.frames import euler_to_quaternion

if TYPE_CHECKING:
    from controllers.types import StateEstimate
    from sim_vehicle.server_config import SimServerConfig

__all__ = ["LoadMeter", "attitude", "attitude_quaternion", "local_position", "global_position", "home_position",
           "sys_status", "statustext_messages", "autopilot_version", "SENSORS"]

SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
)
_EARTH_RADIUS_M = 6378137.0
_STATUSTEXT_LEN = 50
_UID = 0x46585453494D0001  # uid "FXTSIM" + 1


class LoadMeter:
    """The share of wall time the control periods take (SYS_STATUS.load, permille), measured over
    windows of at least ``window_s``."""

    __slots__ = ("window_s", "_busy_s", "_since", "_permille")

    def __init__(self, window_s: float = 0.5) -> None:
        self.window_s = window_s
        self._busy_s = 0.0
        self._since = time.monotonic()
        self._permille = 0

    def add(self, busy_s: float) -> None:
        """Count ``busy_s`` (s) of work."""
        self._busy_s += busy_s

    def permille(self) -> int:
        """The load of the last complete window (0..1000)."""
        now = time.monotonic()
        span = now - self._since
        if span >= self.window_s:
            self._permille = min(1000, int(1000.0 * self._busy_s / span))
            self._busy_s = 0.0
            self._since = now
        return self._permille


def attitude(ms: int, est: "StateEstimate") -> Any:
    return mavlink.MAVLink_attitude_message(ms, est.roll_rad, est.pitch_rad, est.yaw_rad,
                                            est.p_rad_s, est.q_rad_s, est.r_rad_s)


def attitude_quaternion(ms: int, est: "StateEstimate") -> Any:
    w, x, y, z = euler_to_quaternion(est.roll_rad, est.pitch_rad, est.yaw_rad)
    return mavlink.MAVLink_attitude_quaternion_message(ms, w, x, y, z, est.p_rad_s, est.q_rad_s,
                                                       est.r_rad_s, (0.0, 0.0, 0.0, 0.0))


def local_position(ms: int, est: "StateEstimate") -> Any:
    return mavlink.MAVLink_local_position_ned_message(ms, est.x_m, est.y_m, est.z_m,
                                                      est.vx_m_s, est.vy_m_s, est.vz_m_s)


def global_position(ms: int, est: "StateEstimate", cfg: "SimServerConfig") -> Any:
    """GLOBAL_POSITION_INT: the NED position on a flat earth around the configured home."""
    lat = cfg.home_lat_deg + math.degrees(est.x_m / _EARTH_RADIUS_M)
    lon = cfg.home_lon_deg + math.degrees(est.y_m / (_EARTH_RADIUS_M * math.cos(math.radians(cfg.home_lat_deg))))
    h = -est.z_m
    hdg = int(round(math.degrees(est.yaw_rad) * 100.0)) % 36000

    def cm(v: float) -> int:
        return max(-32768, min(32767, int(round(v * 100.0))))

    return mavlink.MAVLink_global_position_int_message(
        ms, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((cfg.home_alt_m + h) * 1000.0)),
        int(round(h * 1000.0)), cm(est.vx_m_s), cm(est.vy_m_s), cm(est.vz_m_s), hdg)


def home_position(cfg: "SimServerConfig", t_s: float) -> Any:
    return mavlink.MAVLink_home_position_message(
        int(round(cfg.home_lat_deg * 1e7)), int(round(cfg.home_lon_deg * 1e7)), int(round(cfg.home_alt_m * 1000)),
        0.0, 0.0, 0.0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, int(t_s * 1e6))


def sys_status(load_permille: int, stats: Any, overruns: int = 0) -> Any:
    """SYS_STATUS with the CPU load (permille), the first link's drop rate and errors
    (errors_comm), and the emulator's real-time overruns (errors_count1)."""
    drop = int(min(10000, round(stats.loss_pct() * 100.0))) if stats else 0
    errors = min(65535, stats.bad_frames) if stats else 0
    return mavlink.MAVLink_sys_status_message(SENSORS, SENSORS, SENSORS, load_permille,
                                              4000, -1, -1, drop, errors, min(65535, overruns), 0, 0, 0)


def autopilot_version(capabilities: int, flight_sw_version: int) -> Any:
    return mavlink.MAVLink_autopilot_version_message(
        capabilities, flight_sw_version, 0, 0, 0, (0,) * 8, (0,) * 8, (0,) * 8, 0, 0, _UID, (0,) * 18)


def statustext_messages(severity: int, text: str, chunk_id: int) -> list[Any]:
    """STATUSTEXT(s) for ``text``: one message up to 50 bytes, else 50-byte chunks numbered under
    ``chunk_id`` (the last one carries the terminator)."""
    data = text.encode("ascii", "replace")
    if len(data) <= _STATUSTEXT_LEN:
        return [mavlink.MAVLink_statustext_message(int(severity), data, 0, 0)]
    n = _STATUSTEXT_LEN
    chunks = [data[i:i + n] for i in range(0, len(data), n)]
    if len(chunks[-1]) == n:
        chunks.append(b"")  # the last chunk must carry the terminator
    return [mavlink.MAVLink_statustext_message(int(severity), chunk, chunk_id, seq)
            for seq, chunk in enumerate(chunks)]

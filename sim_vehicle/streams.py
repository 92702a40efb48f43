"""The emulator's telemetry messages, built from one measurement (pure builders: no links, no
clock). Angles rad, positions m NED, time_boot_ms the sim time in ms."""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

from link.transport import mavlink
from link.wire.frames import euler_to_quaternion
from sim_vehicle.gps import ned_to_geodetic

if TYPE_CHECKING:
    from controllers.types import StateEstimate
    from sim_vehicle.battery import Battery
    from sim_vehicle.gps import GpsParams
    from sim_vehicle.server_config import SimServerConfig

__all__ = ["LoadMeter", "attitude", "attitude_quaternion", "local_position", "global_position", "home_position",
           "sys_status", "statustext_messages", "autopilot_version", "SENSORS", "gps_raw_int", "vfr_hud",
           "altitude", "battery_status", "highres_imu"]

SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
)
_BATTERY_BIT = mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
_INT16_MAX = 32767
_UINT16_MAX = 65535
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


def _fin(v: float, default: float = 0.0) -> float:
    """A finite value for the wire (a NaN estimate must not raise in struct.pack)."""
    return v if math.isfinite(v) else default


def _i32(v: float) -> int:
    return max(-2147483648, min(2147483647, int(round(v))))


def _cm(v: float) -> int:
    return max(-32768, min(32767, int(round(_fin(v) * 100.0))))


def _geodetic(est: "StateEstimate", cfg: "SimServerConfig") -> tuple[float, float, float]:
    return ned_to_geodetic(_fin(est.x_m), _fin(est.y_m), _fin(est.z_m), cfg.home_lat_deg, cfg.home_lon_deg,
                           cfg.home_alt_m)


def global_position(ms: int, est: "StateEstimate", cfg: "SimServerConfig") -> Any:
    """GLOBAL_POSITION_INT: the NED position on a flat earth around the configured home."""
    lat, lon, alt = _geodetic(est, cfg)
    h = -_fin(est.z_m)
    hdg = int(round(math.degrees(_fin(est.yaw_rad)) * 100.0)) % 36000
    return mavlink.MAVLink_global_position_int_message(
        ms, _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1000.0), _i32(h * 1000.0),
        _cm(est.vx_m_s), _cm(est.vy_m_s), _cm(est.vz_m_s), hdg)


def gps_raw_int(t_s: float, est: "StateEstimate", cfg: "SimServerConfig", gps: "GpsParams") -> Any:
    """GPS_RAW_INT: the same position as GLOBAL_POSITION_INT (the measured NED position around the
    home), the receiver's fix, satellites and accuracies; vel the ground speed, cog its course
    (UINT16_MAX below 0.1 m/s, where a course means nothing); time_usec the sim time (us)."""
    lat, lon, alt = _geodetic(est, cfg)
    vn, ve = _fin(est.vx_m_s), _fin(est.vy_m_s)
    gs = math.hypot(vn, ve)
    cog = int(round(math.degrees(math.atan2(ve, vn)) * 100.0)) % 36000 if gs >= 0.1 else _UINT16_MAX
    return mavlink.MAVLink_gps_raw_int_message(
        int(t_s * 1e6), gps.fix_type, _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1000.0),
        int(round(gps.hdop * 100.0)), int(round(gps.vdop * 100.0)), min(_UINT16_MAX - 1, int(round(gs * 100.0))),
        cog, gps.satellites, _i32(alt * 1000.0), int(round(gps.h_acc_m * 1000.0)), int(round(gps.v_acc_m * 1000.0)),
        int(round(gps.vel_acc_m_s * 1000.0)), 0, 0)


def vfr_hud(est: "StateEstimate", cfg: "SimServerConfig", thrust_norm: float) -> Any:
    """VFR_HUD: no airspeed sensor, so airspeed = groundspeed (m/s), heading 0..359 deg, throttle
    the commanded collective thrust (%), alt AMSL (m), climb (m/s, up)."""
    gs = math.hypot(_fin(est.vx_m_s), _fin(est.vy_m_s))
    hdg = int(round(math.degrees(_fin(est.yaw_rad)))) % 360
    thr = int(round(100.0 * (0.0 if not thrust_norm > 0.0 else min(thrust_norm, 1.0))))
    return mavlink.MAVLink_vfr_hud_message(gs, gs, hdg, thr, cfg.home_alt_m - _fin(est.z_m), -_fin(est.vz_m_s))


def altitude(t_s: float, est: "StateEstimate", cfg: "SimServerConfig") -> Any:
    """ALTITUDE (m): monotonic and AMSL from home + h, local = relative = h (home at the NED
    origin), terrain and bottom clearance h (flat ground at the home's altitude)."""
    h = -_fin(est.z_m)
    amsl = cfg.home_alt_m + h
    return mavlink.MAVLink_altitude_message(int(t_s * 1e6), amsl, amsl, h, h, h, h)


# Earth's field at PX4 SITL's home (Zurich: ~48 uT, inclination 63 deg, declination 3 deg), NED
# gauss; used wherever the home is (the emulator has no field model)
_MAG_NED_GAUSS = (0.2177, 0.0114, 0.4277)
_HIGHRES_ALL = 0x1FFF  # fields_updated: acc, gyro, mag (3 each), abs/diff pressure, pressure alt, temperature


def _ned_to_body(roll: float, pitch: float, yaw: float, v: tuple[float, float, float]) -> tuple[float, float, float]:
    """``v`` (NED) in the body frame (FRD) of ZYX Euler angles (rad)."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    n, e, d = v
    x1, y1 = cy * n + sy * e, -sy * n + cy * e  # undo yaw
    x2, z2 = cp * x1 - sp * d, sp * x1 + cp * d  # undo pitch
    return x2, cr * y1 + sr * z2, -sr * y1 + cr * z2  # undo roll


def imu_body(est: "StateEstimate", accel_ned: tuple[float, float, float],
             gravity_m_s2: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """What the IMU reads in the body frame (FRD) at the measured attitude: the accelerometer's
    specific force (m/s^2; at rest (0, 0, -g)) from the vehicle's acceleration ``accel_ned``
    (m/s^2 NED) and Earth's field (gauss). Non-finite inputs read as 0."""
    roll, pitch, yaw = _fin(est.roll_rad), _fin(est.pitch_rad), _fin(est.yaw_rad)
    accel = _ned_to_body(roll, pitch, yaw, (_fin(accel_ned[0]), _fin(accel_ned[1]), _fin(accel_ned[2]) - gravity_m_s2))
    return accel, _ned_to_body(roll, pitch, yaw, _MAG_NED_GAUSS)


def highres_imu(t_s: float, est: "StateEstimate", accel_ned: tuple[float, float, float], gravity_m_s2: float,
                cfg: "SimServerConfig") -> Any:
    """HIGHRES_IMU (PX4 streams it at 50 Hz on the onboard link; MAVSDK's telemetry.imu()):
    the accelerometer's specific force in the body frame (m/s^2, FRD: at rest z = -g) from the
    vehicle's acceleration ``accel_ned`` and the measured attitude, the measured body rates
    (rad/s), Earth's field rotated into the body (gauss), the ISA pressure of the altitude (hPa)
    and that altitude (m AMSL), 20 degC; time_usec the sim time (us)."""
    (ax, ay, az), (mx, my, mz) = imu_body(est, accel_ned, gravity_m_s2)
    amsl = cfg.home_alt_m - _fin(est.z_m)
    p_hpa = 1013.25 * max(0.0, 1.0 - 2.25577e-5 * amsl) ** 5.25588
    return mavlink.MAVLink_highres_imu_message(
        int(t_s * 1e6), ax, ay, az, _fin(est.p_rad_s), _fin(est.q_rad_s), _fin(est.r_rad_s), mx, my, mz,
        p_hpa, 0.0, amsl, 20.0, _HIGHRES_ALL, 0)


def battery_status(battery: "Battery", level: int) -> Any:
    """BATTERY_STATUS of the pack: per-cell voltages (mV; unused cells UINT16_MAX), current (cA),
    consumed (mAh), remaining (%), charge_state from the failsafe ``level`` (0 ok, 1 low, 2
    critical, 3 emergency)."""
    p = battery.params
    cell_mv = min(_UINT16_MAX - 1, int(round(battery.cell_v * 1000.0)))
    cells = [cell_mv] * min(p.cells, 10) + [_UINT16_MAX] * (10 - min(p.cells, 10))
    ext = [cell_mv if k < p.cells - 10 else 0 for k in range(4)]
    return mavlink.MAVLink_battery_status_message(
        0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, _INT16_MAX, cells,
        min(_INT16_MAX, int(round(battery.current_a * 100.0))), int(round(battery.consumed_mah)), -1,
        int(round(battery.remaining * 100.0)), 0, mavlink.MAV_BATTERY_CHARGE_STATE_OK + max(0, min(3, level)), ext)


def home_position(cfg: "SimServerConfig", t_s: float) -> Any:
    return mavlink.MAVLink_home_position_message(
        int(round(cfg.home_lat_deg * 1e7)), int(round(cfg.home_lon_deg * 1e7)), int(round(cfg.home_alt_m * 1000)),
        0.0, 0.0, 0.0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, int(t_s * 1e6))


def sys_status(load_permille: int, stats: Any, overruns: int = 0, battery: "Battery | None" = None,
               battery_level: int = 0, fence: tuple[bool, bool, bool] = (False, False, False),
               gps_ok: bool = True) -> Any:
    """SYS_STATUS with the CPU load (permille), the battery (voltage mV, current cA, remaining %;
    the battery sensor unhealthy from the critical level on), the first link's drop rate and
    errors (errors_comm), and the emulator's real-time overruns (errors_count1). ``fence`` =
    (present, enabled, breached): the GEOFENCE bits (healthy unless breached, as ArduPilot reports
    them; MAVProxy shows "fence breach" when the health bit is clear); ``gps_ok`` False (an injected
    GPS failure) clears the GPS health bit."""
    drop = int(min(10000, round(stats.loss_pct() * 100.0))) if stats else 0
    errors = min(65535, stats.bad_frames) if stats else 0
    if battery is None:
        mv, ca, rem, health = 4000, -1, -1, SENSORS
    else:
        mv = min(_UINT16_MAX - 1, int(round(battery.voltage_v * 1000.0)))
        ca = min(_INT16_MAX, int(round(battery.current_a * 100.0)))
        rem = int(round(battery.remaining * 100.0))
        health = SENSORS & ~_BATTERY_BIT if battery_level >= 2 else SENSORS
    present, enabled = SENSORS, SENSORS
    gf = mavlink.MAV_SYS_STATUS_GEOFENCE
    if fence[0]:
        present |= gf
    if fence[1]:
        enabled |= gf
    if not fence[2]:
        health |= gf
    if not gps_ok:
        health &= ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
    return mavlink.MAVLink_sys_status_message(present, enabled, health, load_permille,
                                              mv, ca, rem, drop, errors, min(65535, overruns), 0, 0, 0)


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

"""The emulator served over MAVLink 2: a PX4-like vehicle (sysid 1, compid 1) on one or two links.

``SimServer`` owns a ``SimVehicle``, the ``Commander`` (arming, modes, failsafe, land detector),
the ``Autopilot`` (TAKEOFF/HOLD/LAND) and the ``ParameterTable``, and talks through
``link.transport.MavEndpoint`` (non-blocking sockets on the asyncio loop). What a client sees is
what reference/mavlink-notes.md ("Checklist for the emulator") asks of a vehicle:

- HEARTBEAT at 1 Hz wall time as a PX4 quadrotor (type 2, autopilot 12), base_mode with
  CUSTOM_MODE_ENABLED (+ SAFETY_ARMED), custom_mode = main << 16 | sub << 24.
- Telemetry streamed unprompted, per link: ATTITUDE, ATTITUDE_QUATERNION and LOCAL_POSITION_NED
  every control period, in that order with the same time_boot_ms (sim time, ms), from
  ``SimVehicle.measure()`` (noisy, delayed); EXTENDED_SYS_STATE, SYS_STATUS, ATTITUDE_TARGET,
  GLOBAL_POSITION_INT and HOME_POSITION at lower rates. SET_MESSAGE_INTERVAL (0 = default,
  -1 = off) and REQUEST_MESSAGE are honoured.
- Commands (COMMAND_LONG and COMMAND_INT): 400 arm/disarm (param1 only; param2 21196 forces),
  176 DO_SET_MODE (param2 main, param3 sub), 22 takeoff, 21 land, 185 flight termination, 511,
  512 (incl. AUTOPILOT_VERSION 148 and HOME_POSITION 242), 520, 410, 246 (DENIED armed, else
  UNSUPPORTED). Target system 0 or ours, component 0 or ours; NaN in unused params is fine. The
  COMMAND_ACK goes back on the link it came from, addressed to the sender.
- Parameters: PARAM_REQUEST_LIST (paced), PARAM_REQUEST_READ by name or index, PARAM_SET always
  answered with PARAM_VALUE (a rejection is explained in STATUSTEXT and leaves the value).
  MAVFTP requests are NAKed so MAVProxy falls back to the parameter protocol at once.
- Setpoints: SET_ATTITUDE_TARGET by type_mask (attitude with yaw angle when the yaw-rate bit is
  set, e.g. MAVSDK's mask 7; attitude with body_yaw_rate when it is clear, our default mask 3;
  body rates when the attitude bit is set) and SET_ACTUATOR_CONTROL_TARGET group 0 (torques +
  thrust). Every valid setpoint is proof of life for OFFBOARD; it is applied only in OFFBOARD.
  Non-finite or unusable setpoints are counted and never applied. A setpoint that ignores thrust
  (bit 64) is not a setpoint (PX4 PR #27627).
- Time: real time paces control periods on absolute monotonic deadlines (period / speed);
  lockstep advances exactly one control period per received setpoint and then sends that
  period's telemetry, and free-runs in (paced) real time after ``lockstep_idle_s`` of wall time
  without setpoints, so failsafes and disarmed idling still progress.

``personality="ardupilot"`` (``fxt sim --personality ardupilot``) turns the same vehicle into an
ArduPilot Copter as observed on its SITL (mavlink-notes part 3), so the app's ArduPilot profile is
tested end to end without ArduPilot:

- HEARTBEAT autopilot 3 (ARDUPILOTMEGA), base_mode 0x59 (+0x80 armed), custom_mode the plain mode
  number (0 STABILIZE at boot, 4 GUIDED, 5 LOITER, 6 RTL (lands in place), 9 LAND); DO_SET_MODE
  param1 = 1 (custom mode), param2 = the number; unknown modes FAILED (``CopterCommander``).
- Arming refused (FAILED) with "PreArm: Need Position Estimate" until ``arming_delay_s`` of sim time
  after boot (the EKF; ArduPilot SITL needs 35-45 s); auto-disarm DISARM_DELAY (10 s) after arming
  without take-off; LAND descends at LAND_SPEED and disarms ~2 s after touchdown.
- Telemetry only on request: SET_MESSAGE_INTERVAL (or REQUEST_DATA_STREAM) starts each stream;
  LOCAL_POSITION_NED and HOME_POSITION only once the EKF is ready.
- SET_ATTITUDE_TARGET only in GUIDED (ignored otherwise, still a lockstep period). Rejected, and
  GUIDED falls back to holding position: THROTTLE_IGNORE set, a non-unit q (|q| off by > 1e-3)
  unless ATTITUDE_IGNORE, body rates only partly given. Yaw from q with the body rates as
  feed-forward (q zero / ATTITUDE_IGNORE: body rates). Thrust: with GUID_OPTIONS bit 3 (8) real
  normalised thrust, times ArduPilot's angle boost 1/cos(tilt) unless ATC_ANGLE_BOOST = 0; else a
  climb-rate demand (0.5 holds, 1.0 climbs at WPNAV_SPEED_UP, 0 descends at WPNAV_SPEED_DN) flown
  by the emulator's own altitude loop. On the ground only a positive thrust / climb takes off.
- GUID_TIMEOUT (3 s) without a target: level, keep yaw, zero climb rate (hold altitude), stay
  GUIDED and armed (a NOTICE STATUSTEXT says so; ArduPilot itself is silent). No GCS-loss failsafe
  (FS_GCS_ENABLE = 0). The roll/pitch body-rate feed-forward is not modelled (only yaw's).
- Parameters C-cast (GUID_OPTIONS INT32, DISARM_DELAY / ATC_ANGLE_BOOST INT8, LAND_SPEED INT16, ...);
  SET_ACTUATOR_CONTROL_TARGET is not flown (ArduCopter does not accept it); NAV_TAKEOFF UNSUPPORTED.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import math
import time
from dataclasses import dataclass, field, replace
from typing import Callable, Mapping

from link.transport import MavEndpoint, SigningConfig, mavlink
from sim_vehicle.autopilot import Autopilot, AutopilotConfig
from controllers.pid import PidAxis
from sim_vehicle.commander import (
    FORCE_MAGIC,
    Commander,
    CommanderConfig,
    CommandResult,
    CopterCommander,
    CopterConfig,
    CopterMode,
    Event,
    FlightMode,
    Severity,
)
from sim_vehicle.parameters import BYTEWISE, C_CAST, ParameterTable, ardupilot_parameter_specs, sim_parameter_specs
from sim_vehicle.params import NoiseConfig, SimConfig, VehicleParams, WindConfig
from sim_vehicle.sensors import Sensors
from sim_vehicle.vehicle import SimVehicle

__all__ = ["SimServerConfig", "SimServer", "serve", "DEFAULT_STREAM_RATES_HZ", "euler_to_quaternion",
           "quaternion_to_euler", "PERSONALITIES"]

PERSONALITIES = ("px4", "ardupilot")

log = logging.getLogger(__name__)

# Message ids of the streams.
_ID_ATT = mavlink.MAVLINK_MSG_ID_ATTITUDE  # 30
_ID_ATTQ = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION  # 31
_ID_LPOS = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED  # 32
_ID_GPOS = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT  # 33
_ID_ATT_TGT = mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET  # 83
_ID_EXT = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE  # 245
_ID_SYS = mavlink.MAVLINK_MSG_ID_SYS_STATUS  # 1
_ID_HOME = mavlink.MAVLINK_MSG_ID_HOME_POSITION  # 242
_ID_HB = mavlink.MAVLINK_MSG_ID_HEARTBEAT  # 0
_ID_VERSION = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION  # 148

INF_RATE = math.inf  # "every control period"

# Default stream rates (Hz, sim time); inf = every control period. The first three are the
# state sample (DESIGN.md data flow); the GCS treats LOCAL_POSITION_NED as its end.
DEFAULT_STREAM_RATES_HZ: Mapping[int, float] = {
    _ID_ATT: INF_RATE,
    _ID_ATTQ: INF_RATE,
    _ID_LPOS: INF_RATE,
    _ID_GPOS: 10.0,
    _ID_ATT_TGT: 10.0,
    _ID_EXT: 5.0,
    _ID_SYS: 1.0,
    _ID_HOME: 0.2,
}
_STREAM_ORDER = (_ID_ATT, _ID_ATTQ, _ID_LPOS, _ID_GPOS, _ID_ATT_TGT, _ID_EXT, _ID_SYS, _ID_HOME)
_AP_NEEDS_EKF = frozenset({_ID_LPOS, _ID_HOME})

# MAV_CMD ids handled.
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_DO_FLIGHTTERMINATION = 185
CMD_PREFLIGHT_REBOOT_SHUTDOWN = 246
CMD_COMPONENT_ARM_DISARM = 400
CMD_GET_HOME_POSITION = 410
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520

# SET_ATTITUDE_TARGET type_mask bits.
_IGN_ROLL_RATE = 1
_IGN_PITCH_RATE = 2
_IGN_YAW_RATE = 4
_THRUST_BODY_SET = 32
_IGN_THRUST = 64
_IGN_ATTITUDE = 128

# MAVFTP (FILE_TRANSFER_PROTOCOL payload opcodes / error codes).
_FTP_TERMINATE, _FTP_RESET = 1, 2
_FTP_ACK, _FTP_NAK = 128, 129
_FTP_ERR_FAIL, _FTP_ERR_NOT_FOUND = 1, 10
_FTP_NOT_FOUND_OPS = frozenset({3, 4, 6, 11, 13, 14, 15})  # list/open/create/remove/crc ops

_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
)
_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
)
_FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # "PX4 v1.15.0, official"
_AP_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
)
_AP_FLIGHT_SW_VERSION = (4 << 24) | (7 << 16) | (0 << 8) | 0  # "ArduCopter 4.7.0-dev"
_AP_BASE_MODE = 0x59  # CUSTOM_MODE_ENABLED | GUIDED_ENABLED | STABILIZE_ENABLED | MANUAL_INPUT_ENABLED
_AP_Q_UNIT_TOL = 1e-3  # ArduPilot's Quaternion::is_unit_length
# REQUEST_DATA_STREAM ids (MAV_DATA_STREAM) -> the streams they start here (ArduPilot's SRn groups).
_AP_DATA_STREAMS = {
    2: (_ID_SYS, _ID_EXT),  # EXTENDED_STATUS
    6: (_ID_LPOS, _ID_GPOS),  # POSITION
    10: (_ID_ATT, _ID_ATTQ),  # EXTRA1
    11: (_ID_ATT_TGT,),  # EXTRA2
    12: (_ID_HOME,),  # EXTRA3
}
_EARTH_RADIUS_M = 6378137.0
_MAX_CATCHUP_TICKS = 200  # real time: ticks run per wake-up at most before re-basing the clock
_PARAMS_PER_BURST = 4  # PARAM_REQUEST_LIST pacing: this many per housekeeping period and link
_HOUSEKEEPING_S = 0.01


# ---- small helpers ----------------------------------------------------------------------------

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
    """Unit quaternion (w, x, y, z) -> ZYX Euler angles (roll, pitch, yaw) (rad)."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(1.0 if s > 1.0 else (-1.0 if s < -1.0 else s))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def _finite(*values: float) -> bool:
    for v in values:
        if not math.isfinite(v):
            return False
    return True


def _as_int(value: float) -> int | None:
    """A command param that must be an integer (message id, mode): None if NaN/inf/fractional."""
    if not math.isfinite(value) or value != int(value):
        return None
    return int(value)


def _param_id(raw) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\0", 1)[0]


# ---- configuration ----------------------------------------------------------------------------

@dataclass(frozen=True)
class SimServerConfig:
    """How ``fxt sim`` runs.

    mavlink_url: the offboard/API link (default as PX4 SITL: ``udpout:127.0.0.1:14540``);
    gcs_url: optional second link (e.g. ``udpout:127.0.0.1:14550``).
    vehicle, sim: the plant and simulation parameters; payload_kg on board at start (kg).
    speed: real-time factor (> 0) of the paced clock. lockstep: one control period per setpoint;
    lockstep_idle_s: wall time without setpoints after which lockstep free-runs (s).
    duration_s: stop after this much sim time (None = run until stopped).
    system_id/component_id: our MAVLink address. signing: MAVLink 2 signing on every link.
    heartbeat_period_s: HEARTBEAT period (wall time, s). stream_rates_hz: overrides of
    DEFAULT_STREAM_RATES_HZ (msg id -> Hz; inf = every period, 0 = off).
    home_*: the geodetic home the NED origin maps to (PX4 SITL's default).
    offboard_loss_timeout_s, takeoff_alt_m, land_speed_m_s: starting COM_OF_LOSS_T,
    MIS_TAKEOFF_ALT, MPC_LAND_SPEED (ArduPilot: LAND_SPEED).
    personality: "px4" (default) or "ardupilot" (see the module docstring).
    arming_delay_s: ArduPilot only: sim time after boot until the EKF has a position estimate and
    arming is allowed (s, >= 0; ArduPilot SITL needs 35-45 s).
    """

    mavlink_url: str = "udpout:127.0.0.1:14540"
    gcs_url: str | None = None
    vehicle: VehicleParams = field(default_factory=VehicleParams.mambo)
    sim: SimConfig = field(default_factory=SimConfig)
    payload_kg: float = 0.0
    speed: float = 1.0
    lockstep: bool = False
    # long enough that a loaded machine's stall of the app (GC, CPU contention) does not make the
    # emulator free-run mid-flight and break lockstep's determinism; short enough for failsafes
    lockstep_idle_s: float = 0.5
    duration_s: float | None = None
    system_id: int = 1
    component_id: int = 1
    signing: SigningConfig | None = None
    heartbeat_period_s: float = 1.0
    stream_rates_hz: Mapping[int, float] | None = None
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    offboard_loss_timeout_s: float = 1.0
    takeoff_alt_m: float = 1.0
    land_speed_m_s: float = 0.5
    personality: str = "px4"
    arming_delay_s: float = 3.0

    def __post_init__(self) -> None:
        if self.personality not in PERSONALITIES:
            raise ValueError(f"personality must be one of {', '.join(PERSONALITIES)}, got {self.personality!r}")
        a = self.arming_delay_s
        if not (isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) and a >= 0):
            raise ValueError(f"arming_delay_s must be a finite number >= 0 s, got {a!r}")
        if not isinstance(self.mavlink_url, str) or not self.mavlink_url.strip():
            raise ValueError(f"mavlink_url must be a connection string, got {self.mavlink_url!r}")
        if self.gcs_url is not None and (not isinstance(self.gcs_url, str) or not self.gcs_url.strip()):
            raise ValueError(f"gcs_url must be a connection string or None, got {self.gcs_url!r}")
        if not isinstance(self.vehicle, VehicleParams):
            raise ValueError(f"vehicle must be VehicleParams, got {type(self.vehicle).__name__}")
        if not isinstance(self.sim, SimConfig):
            raise ValueError(f"sim must be SimConfig, got {type(self.sim).__name__}")
        p = self.payload_kg
        if not (isinstance(p, (int, float)) and math.isfinite(p) and 0.0 <= p <= self.vehicle.max_payload_kg):
            raise ValueError(f"payload must be in [0, {self.vehicle.max_payload_kg * 1e3:g}] g, got "
                             f"{p * 1e3 if isinstance(p, (int, float)) else p!r} g")
        for name in ("speed", "lockstep_idle_s", "heartbeat_period_s", "offboard_loss_timeout_s",
                     "takeoff_alt_m", "land_speed_m_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if self.duration_s is not None and not (isinstance(self.duration_s, (int, float))
                                                and math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"duration_s must be > 0 s or None, got {self.duration_s!r}")
        for name in ("system_id", "component_id"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 254:
                raise ValueError(f"{name} must be an integer 1..254, got {v!r}")
        for mid, hz in (self.stream_rates_hz or {}).items():
            if mid not in DEFAULT_STREAM_RATES_HZ:
                raise ValueError(f"stream_rates_hz: message id {mid!r} is not a stream "
                                 f"(streams: {sorted(DEFAULT_STREAM_RATES_HZ)})")
            if not (isinstance(hz, (int, float)) and not math.isnan(hz) and hz >= 0):
                raise ValueError(f"stream_rates_hz[{mid}] must be >= 0 Hz (inf = every period), got {hz!r}")
        for name, lo, hi in (("home_lat_deg", -90, 90), ("home_lon_deg", -180, 180), ("home_alt_m", -500, 9000)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"{name} must be in [{lo}, {hi}], got {v!r}")


# ---- one link ---------------------------------------------------------------------------------

class _Link:
    """One endpoint plus its own stream intervals (in control periods; 0 = off) and param queue."""

    __slots__ = ("name", "ep", "every", "param_queue", "n_peers", "listening")

    def __init__(self, name: str, ep: MavEndpoint, every: dict[int, int]) -> None:
        self.name = name
        self.ep = ep
        self.every = every
        self.param_queue: collections.deque[int] = collections.deque()
        self.n_peers = 0
        self.listening = ep.url.scheme in ("udpin", "tcpin")


class _Setpoint:
    """The latest valid offboard setpoint (kind: 'att_yaw', 'att_rate', 'rate', 'torque')."""

    __slots__ = ("kind", "a", "b", "c", "thrust", "yaw_rate", "type_mask")

    def __init__(self) -> None:
        self.kind = ""
        self.a = self.b = self.c = self.thrust = 0.0
        self.yaw_rate: float | None = None
        self.type_mask = 0


_G_HOLD, _G_ANGLE, _G_TIMEOUT = 0, 1, 2  # GUIDED sub-states (ArduPilot personality)


class _GuidedTarget:
    """ArduPilot GUIDED: the latest accepted SET_ATTITUDE_TARGET and what GUIDED flies now.

    state: _G_HOLD (position hold: on entry and after a rejected target), _G_ANGLE (the target),
    _G_TIMEOUT (GUID_TIMEOUT passed: level, ``hold_yaw``, zero climb rate). Angles rad; ``ff`` the
    body-rate feed-forward (p, q, r) rad/s or None; ``rate_mode``: q ignored, fly the body rates.
    ``use_thrust``: ``value`` is thrust 0..1, else a climb rate (m/s, up).
    """

    __slots__ = ("state", "roll", "pitch", "yaw", "ff", "rate_mode", "use_thrust", "value", "hold_yaw",
                 "type_mask")

    def __init__(self) -> None:
        self.state = _G_HOLD
        self.roll = self.pitch = self.yaw = self.value = self.hold_yaw = 0.0
        self.ff: tuple[float, float, float] | None = None
        self.rate_mode = False
        self.use_thrust = False
        self.type_mask = 0


class _ClimbRateLoop:
    """The ArduPilot personality's altitude loop for climb-rate thrust semantics (ArduPilot's
    ``set_pos_target_z_from_climb_rate`` + z controller): the altitude reference integrates the
    demanded climb rate, its rate ramping at ``accel_m_s2`` (WPNAV_ACCEL_Z 1 m/s^2) and kept within
    ``lead_m`` of the vehicle; the emulator's altitude PID (``AutopilotConfig.z_gains``) turns the
    error into thrust = m (g + a) / (cos(phi) cos(theta)) / T_max, with the mass the caller passes
    (the true mass: ArduPilot's learnt hover thrust)."""

    __slots__ = ("_pid", "h_ref", "vh_ref", "accel_m_s2", "lead_m", "g", "max_thrust_n", "_cos_floor")

    def __init__(self, max_thrust_n: float, gravity_m_s2: float, accel_m_s2: float = 1.0, lead_m: float = 1.0) -> None:
        cfg = AutopilotConfig()
        self._pid = PidAxis(cfg.z_gains)
        self._cos_floor = math.cos(cfg.tilt_floor_rad)
        self.max_thrust_n = max_thrust_n
        self.g = gravity_m_s2
        self.accel_m_s2 = accel_m_s2
        self.lead_m = lead_m
        self.h_ref = self.vh_ref = 0.0

    def reset(self, h_m: float) -> None:
        """Hold altitude ``h_m`` (m, up) from now on, at rest."""
        self._pid.reset()
        self.h_ref = h_m if math.isfinite(h_m) else 0.0
        self.vh_ref = 0.0

    def update(self, h_m: float, vh_m_s: float, climb_m_s: float, dt: float, roll: float, pitch: float,
               mass_kg: float) -> float:
        """One period: normalised thrust (0..1) that flies ``climb_m_s`` (m/s, up)."""
        dv = self.accel_m_s2 * dt
        vr = self.vh_ref
        vr = min(vr + dv, climb_m_s) if climb_m_s > vr else max(vr - dv, climb_m_s)
        self.vh_ref = vr
        hr = self.h_ref + vr * dt
        lead = self.lead_m
        hr = h_m + lead if hr > h_m + lead else (h_m - lead if hr < h_m - lead else hr)
        self.h_ref = hr
        g = self.g
        a = self._pid.update(h_m - hr, vh_m_s - vr, 0.0, dt, -g, math.inf)
        tilt = math.cos(roll) * math.cos(pitch)
        if tilt < self._cos_floor:
            tilt = self._cos_floor
        t = mass_kg * (g + a) / tilt / self.max_thrust_n
        return 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)


# ---- the server -------------------------------------------------------------------------------

class SimServer:
    """The emulated vehicle on MAVLink. ``await start()``, then it runs on the event loop until
    ``await stop()`` (or ``request_stop()`` / the configured duration; ``await wait()`` returns
    then). ``tick()`` advances one control period by hand (tests, lockstep).

    ``on_event(Event)`` is called for every STATUSTEXT-worthy event (CLI printing).
    ``counters`` holds plain counts (ticks, setpoints, setpoints_invalid, commands, ...).
    """

    def __init__(self, config: SimServerConfig | None = None, *,
                 on_event: Callable[[Event], None] | None = None) -> None:
        self.config = cfg = config if config is not None else SimServerConfig()
        if not isinstance(cfg, SimServerConfig):
            raise ValueError(f"config must be a SimServerConfig, got {type(cfg).__name__}")
        self.on_event = on_event
        vp, sc = cfg.vehicle, cfg.sim
        self.vehicle = SimVehicle(vp, sc, payload_kg=float(cfg.payload_kg))
        self.dt_s = sc.control_dt_s
        self.hover_thrust_norm = vp.mass_kg * vp.gravity_m_s2 / vp.max_thrust_n
        self.personality = cfg.personality
        self._ap = ap = cfg.personality == "ardupilot"
        if ap:
            self.commander = CopterCommander(CopterConfig(
                arming_delay_s=float(cfg.arming_delay_s), hover_thrust_norm=self.hover_thrust_norm))
        else:
            self.commander = Commander(CommanderConfig(
                offboard_loss_timeout_s=cfg.offboard_loss_timeout_s, takeoff_alt_m=cfg.takeoff_alt_m,
                hover_thrust_norm=self.hover_thrust_norm))
        # ArduPilot GUIDED state and its parameters (GUID_OPTIONS, ATC_ANGLE_BOOST, WPNAV_SPEED_UP/DN).
        self._g = _GuidedTarget()
        self._climb = _ClimbRateLoop(vp.max_thrust_n, vp.gravity_m_s2)
        self._guid_options = 0
        self._angle_boost = True
        self._speed_up_m_s = 2.5
        self._speed_dn_m_s = 1.5
        self.autopilot = Autopilot(vp.max_thrust_n, vp.gravity_m_s2,
                                   AutopilotConfig(takeoff_alt_m=cfg.takeoff_alt_m,
                                                   land_speed_m_s=cfg.land_speed_m_s))
        self._noise: NoiseConfig = sc.noise
        self._wind: WindConfig = sc.wind
        self.params = self._make_params()
        self.counters: dict[str, int] = collections.defaultdict(int)
        self._last_sp_stamp_ms = 0
        self.links: list[_Link] = []
        self._sp = _Setpoint()
        self._sp_applied = False
        self._thrust_cmd = 0.0
        self._tick_n = 0
        self._est = self.vehicle.measure()
        # ArduPilot streams nothing until asked (its "default rate" is off).
        self._rates = {mid: 0.0 for mid in DEFAULT_STREAM_RATES_HZ} if ap else dict(DEFAULT_STREAM_RATES_HZ)
        self._rates.update(cfg.stream_rates_hz or {})
        self._tasks: list[asyncio.Task] = []
        self._stopped: asyncio.Event | None = None  # created in start(), on the running loop
        self._running = False
        self._halted = False  # stop requested or duration reached: the clock no longer advances
        self._last_sp_wall = -math.inf
        self._next_hb_wall = 0.0
        self._statustext_id = 0
        self._busy_s = 0.0
        self._busy_since = time.monotonic()
        self._load_permille = 0

    # ---- parameters -----------------------------------------------------------------------
    def _make_params(self) -> ParameterTable:
        cfg, vp, sc = self.config, self.config.vehicle, self.config.sim
        seed = sc.seed if -2**31 <= sc.seed < 2**31 else sc.seed & 0x7FFFFFFF
        specs = sim_parameter_specs(
            max_payload_kg=vp.max_payload_kg, payload_kg=cfg.payload_kg, max_thrust_n=vp.max_thrust_n,
            hover_thrust_norm=self.hover_thrust_norm,
            pos_std_m=sc.noise.pos_std_m, vel_std_m_s=sc.noise.vel_std_m_s, att_std_rad=sc.noise.att_std_rad,
            rate_std_rad_s=sc.noise.rate_std_rad_s, wind_ned_m_s=sc.wind.mean_ned_m_s,
            gust_std_m_s=sc.wind.gust_std_m_s, offboard_loss_timeout_s=cfg.offboard_loss_timeout_s,
            takeoff_alt_m=cfg.takeoff_alt_m, land_speed_m_s=cfg.land_speed_m_s, seed=seed,
            control_rate_hz=sc.control_rate_hz, physics_rate_hz=sc.physics_rate_hz, system_id=cfg.system_id,
        )
        if self._ap:
            specs = ardupilot_parameter_specs(
                sim_specs=specs, hover_thrust_norm=self.hover_thrust_norm, arming_delay_s=float(cfg.arming_delay_s),
                land_speed_cm_s=int(round(cfg.land_speed_m_s * 100.0)), system_id=cfg.system_id)
        table = ParameterTable(specs, encoding=C_CAST if self._ap else BYTEWISE)

        def payload(g: float) -> None:
            self.vehicle.payload_kg = g * 1e-3  # validated setter: ValueError leaves it unchanged
            self._event(Severity.NOTICE, f"Payload set to {g:g} g")

        def commander(**kw) -> Callable[[float], None]:
            (name,) = kw
            conv = kw[name]
            return lambda v: self.commander.set_config(replace(self.commander.config, **{name: conv(v)}))

        def takeoff_alt(v: float) -> None:
            self.commander.set_config(replace(self.commander.config, takeoff_alt_m=v))
            self.autopilot.set_config(replace(self.autopilot.config, takeoff_alt_m=v))

        table.bind("SIM_PAYLOAD_G", payload)
        if self._ap:
            self._bind_ardupilot_params(table, commander)
        else:
            table.bind("COM_OF_LOSS_T", commander(offboard_loss_timeout_s=float))
            table.bind("COM_OBL_RC_ACT", commander(offboard_loss_action=int))
            table.bind("COM_DISARM_LAND", commander(disarm_land_s=float))
            table.bind("COM_DISARM_PRFLT", commander(disarm_preflight_s=float))
            table.bind("MIS_TAKEOFF_ALT", takeoff_alt)
            table.bind("MPC_LAND_SPEED",
                       lambda v: self.autopilot.set_config(replace(self.autopilot.config, land_speed_m_s=v)))
        for name, fld in (("SIM_NOISE_POS", "pos_std_m"), ("SIM_NOISE_VEL", "vel_std_m_s"),
                          ("SIM_NOISE_ATT", "att_std_rad"), ("SIM_NOISE_RATE", "rate_std_rad_s")):
            table.bind(name, lambda v, fld=fld: self._set_noise(fld, v))
        for name, axis in (("SIM_WIND_N", 0), ("SIM_WIND_E", 1), ("SIM_WIND_D", 2)):
            table.bind(name, lambda v, axis=axis: self._set_wind(axis=axis, value=v))
        table.bind("SIM_GUST_STD", lambda v: self._set_wind(gust_std=v))
        return table

    def _bind_ardupilot_params(self, table: ParameterTable, commander) -> None:
        def guid_options(v: float) -> None:
            self._guid_options = int(v)

        def angle_boost(v: float) -> None:
            self._angle_boost = bool(int(v))

        def speed(attr: str) -> Callable[[float], None]:
            return lambda v: setattr(self, attr, v * 0.01)  # cm/s -> m/s

        table.bind("GUID_OPTIONS", guid_options)
        table.bind("GUID_TIMEOUT", commander(guided_timeout_s=float))
        table.bind("DISARM_DELAY", commander(disarm_delay_s=float))
        table.bind("ATC_ANGLE_BOOST", angle_boost)
        table.bind("WPNAV_SPEED_UP", speed("_speed_up_m_s"))
        table.bind("WPNAV_SPEED_DN", speed("_speed_dn_m_s"))
        table.bind("LAND_SPEED",
                   lambda v: self.autopilot.set_config(replace(self.autopilot.config, land_speed_m_s=v * 0.01)))
        self._guid_options = int(table.get("GUID_OPTIONS"))
        self._angle_boost = bool(int(table.get("ATC_ANGLE_BOOST")))
        self._speed_up_m_s = table.get("WPNAV_SPEED_UP") * 0.01
        self._speed_dn_m_s = table.get("WPNAV_SPEED_DN") * 0.01

    def _set_noise(self, fld: str, value: float) -> None:
        """SIM_NOISE_*: a new NoiseConfig at once. Uses ``SimVehicle.set_noise`` when it exists;
        otherwise swaps in new ``Sensors`` (its public constructor: the delay line and the noise
        stream restart, so one sample comes without delay)."""
        v = self.vehicle
        noise = replace(self._noise, **{fld: value})  # validates (ValueError -> rejected)
        setter = getattr(v, "set_noise", None)
        if setter is not None:
            setter(noise)
        else:
            v.sensors = Sensors(noise, v.config.sensor_delay_samples, v.config.seed)
        self._noise = noise

    def _set_wind(self, *, axis: int | None = None, value: float = 0.0, gust_std: float | None = None) -> None:
        """SIM_WIND_* / SIM_GUST_STD: a new WindConfig at once. Uses ``SimVehicle.set_wind`` when it
        exists; otherwise updates the vehicle's wind state (the gust keeps its current value and
        relaxes to the new statistics); a SimVehicle without either refuses the change."""
        v = self.vehicle
        cur = self._wind
        mean = list(cur.mean_ned_m_s)
        if axis is not None:
            mean[axis] = value
        wind = WindConfig(tuple(mean), cur.gust_std_m_s if gust_std is None else gust_std, cur.gust_tau_s)
        setter = getattr(v, "set_wind", None)
        if setter is not None:
            setter(wind)
        else:
            try:
                a = math.exp(-v.config.onboard_dt_s / wind.gust_tau_s)
                _ = (v._wind_mean, v._gust_a, v._gust_b, v._gusty)  # all present, or refuse
                v._wind_mean = wind.mean_ned_m_s
                v._gust_a = a
                v._gust_b = wind.gust_std_m_s * math.sqrt(1.0 - a * a)
                v._gusty = wind.gust_std_m_s > 0.0
                v._apply_wind()
            except AttributeError:
                raise ValueError("wind changes are not supported by this SimVehicle") from None
        self._wind = wind

    # ---- lifecycle ------------------------------------------------------------------------
    @property
    def running(self) -> bool:
        return self._running

    @property
    def local_addresses(self) -> list[tuple[str, int] | None]:
        """Bound (host, port) of each link (useful with port 0)."""
        return [link.ep.local_address for link in self.links]

    def open_links(self) -> None:
        """Open the endpoints (also done by ``start``); OSError / ValueError with a clear message."""
        if self.links:
            return
        cfg = self.config
        urls = [("mavlink", cfg.mavlink_url)] + ([("gcs", cfg.gcs_url)] if cfg.gcs_url else [])
        links: list[_Link] = []
        try:
            for name, url in urls:
                ep = MavEndpoint(url, source_system=cfg.system_id, source_component=cfg.component_id,
                                 signing=cfg.signing)
                ep.open()
                links.append(_Link(name, ep, self._default_every()))
        except Exception:
            for link in links:
                link.ep.close()
            raise
        self.links = links

    def _default_every(self) -> dict[int, int]:
        return {mid: self._periods(hz) for mid, hz in self._rates.items()}

    def _periods(self, hz: float) -> int:
        """A stream rate (Hz) as 'every N control periods' (0 = off)."""
        if hz <= 0:
            return 0
        if math.isinf(hz):
            return 1
        return max(1, round(self.config.sim.control_rate_hz / hz))

    async def start(self, *, clock: bool = True) -> None:
        """Open the links, attach them to the running loop and start the clock. With
        ``clock=False`` only heartbeats and parameter streaming run by themselves: time advances
        by ``tick()`` calls (and, in lockstep, by received setpoints)."""
        if self._running:
            raise RuntimeError("SimServer already started")
        loop = asyncio.get_running_loop()
        self.open_links()
        self._stopped = asyncio.Event()
        for link in self.links:
            link.ep.attach(loop, lambda msgs, link=link: self.handle_messages(link, msgs))
        self._running = True
        self._next_hb_wall = time.monotonic()
        self._send_heartbeat()
        self._tasks = [loop.create_task(self._housekeeping(), name="fxt-sim-housekeeping")]
        if clock:
            self._tasks.append(loop.create_task(self._clock(), name="fxt-sim-clock"))
        log.info("fxt sim: serving on %s", ", ".join(str(link.ep.url) for link in self.links))

    def request_stop(self) -> None:
        """Ask the server to stop (safe from a signal handler); ``wait()`` returns."""
        self._halted = True
        if self._stopped is not None:
            self._stopped.set()

    async def wait(self) -> None:
        """Until ``request_stop()`` or the duration is reached."""
        if self._stopped is None:
            return
        await self._stopped.wait()

    async def stop(self) -> None:
        """Stop the clock, detach and close every link. Idempotent."""
        self._halted = True
        if self._stopped is not None:
            self._stopped.set()
        tasks, self._tasks = self._tasks, []
        for t in tasks:
            t.cancel()
        for t in tasks:
            try:
                await t
            except (asyncio.CancelledError, Exception):  # shutdown: the tasks only sleep and send
                pass
        self._running = False
        for link in self.links:
            link.ep.close()
        self.links = []

    async def __aenter__(self) -> "SimServer":
        await self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.stop()

    # ---- the clock ------------------------------------------------------------------------
    async def _clock(self) -> None:
        cfg = self.config
        period = self.dt_s / cfg.speed
        next_t: float | None = None
        sleep = asyncio.sleep
        mono = time.monotonic
        while not self._halted:
            now = mono()
            if cfg.lockstep:
                idle = now - self._last_sp_wall
                if idle < cfg.lockstep_idle_s:
                    next_t = None  # setpoints drive the clock; re-check when they may have stopped
                    await sleep(cfg.lockstep_idle_s - idle)
                    continue
            if next_t is None:
                next_t = now
            n = 0
            while now >= next_t and n < _MAX_CATCHUP_TICKS and not self._halted:
                self.tick()
                next_t += period
                n += 1
            if now - next_t > 0.25:
                self.counters["overruns"] += 1
                next_t = now  # overloaded: drop the backlog instead of bursting
            delay = next_t - mono()
            await sleep(delay if delay > 0 else 0)

    async def _housekeeping(self) -> None:
        while True:
            now = time.monotonic()
            if now >= self._next_hb_wall:
                self._send_heartbeat()
            for link in self.links:
                q = link.param_queue
                for _ in range(min(_PARAMS_PER_BURST, len(q))):
                    self._send_param(link, q.popleft())
            await asyncio.sleep(_HOUSEKEEPING_S)

    # ---- one control period ---------------------------------------------------------------
    def tick(self) -> None:
        """Advance one control period: physics, measurement, commander, command, telemetry."""
        w0 = time.perf_counter()
        v = self.vehicle
        c = self.commander
        v.step(self.dt_s)
        self._tick_n += 1
        self.counters["ticks"] += 1
        t = v.t_s
        est = v.measure()
        self._est = est
        p, q, r = est.p_rad_s, est.q_rad_s, est.r_rad_s
        c.update(t, -est.z_m, est.vz_m_s, self._thrust_cmd, v.on_ground, v.crashed,
                 math.sqrt(p * p + q * q + r * r) if _finite(p, q, r) else math.inf)
        self._command_vehicle(est)
        if self.links:
            self._send_streams(t, est)
        self._flush_events()
        d = self.config.duration_s
        if d is not None and t >= d - 1e-9:
            self.request_stop()
        self._busy_s += time.perf_counter() - w0

    def _command_vehicle(self, est) -> None:
        if self._ap:
            self._ap_command_vehicle(est)
            return
        v, c = self.vehicle, self.commander
        armed = c.armed
        if v.armed != armed:
            v.armed = armed
            self._sp_applied = False
        mode = c.mode
        out = self.autopilot.update(mode, est, self.dt_s, armed=armed, landed=c.landed,
                                    ground_contact=c.ground_contact,
                                    mass_kg=self.config.vehicle.mass_kg + v.payload_kg)
        if mode is FlightMode.OFFBOARD:
            if armed and self._sp.kind:
                if not self._sp_applied:
                    self._apply_setpoint()
                self._thrust_cmd = self._sp.thrust
            else:
                self._thrust_cmd = 0.0
        else:
            self._sp_applied = False
            if armed:
                out.apply(v)
            self._thrust_cmd = 0.0 if out.idle else out.thrust_norm

    # ---- ArduPilot personality: what the vehicle flies ---------------------------------------
    def _ap_command_vehicle(self, est) -> None:
        """One period of the ArduPilot personality: LOITER/LAND/RTL and GUIDED's position hold by
        the Autopilot, GUIDED's attitude target (or its timeout) by ``_guided_apply``; STABILIZE
        without a pilot idles the motors (throttle stick at zero)."""
        v, c = self.vehicle, self.commander
        armed = c.armed
        if v.armed != armed:
            v.armed = armed
        mode = c.mode
        g = self._g
        ap_mode = FlightMode.OFFBOARD  # the Autopilot idles and forgets its capture
        if armed:
            if mode is CopterMode.LOITER:
                ap_mode = FlightMode.HOLD
            elif mode is CopterMode.LAND or mode is CopterMode.RTL:
                ap_mode = FlightMode.LAND
            elif mode is CopterMode.GUIDED:
                if g.state == _G_ANGLE and c.guided_target_stale(v.t_s):
                    g.state = _G_TIMEOUT  # level, keep yaw, zero climb rate: hold altitude from here
                    g.hold_yaw = est.yaw_rad if math.isfinite(est.yaw_rad) else g.yaw
                    self._climb.reset(-est.z_m)
                    self._event(Severity.NOTICE, "Guided: no attitude target for GUID_TIMEOUT, levelling")
                if g.state == _G_HOLD:
                    ap_mode = FlightMode.HOLD
        else:
            g.state = _G_HOLD
        out = self.autopilot.update(ap_mode, est, self.dt_s, armed=armed, landed=c.landed,
                                    ground_contact=c.ground_contact,
                                    mass_kg=self.config.vehicle.mass_kg + v.payload_kg)
        if not armed:
            self._thrust_cmd = 0.0
            return
        if ap_mode is not FlightMode.OFFBOARD:
            out.apply(v)
            self._thrust_cmd = 0.0 if out.idle else out.thrust_norm
        elif mode is CopterMode.GUIDED:
            self._guided_apply(est, True)
        else:
            v.set_motors_idle()
            self._thrust_cmd = 0.0

    def _guided_apply(self, est, tick: bool) -> None:
        """Fly GUIDED's attitude target (or the timeout's level hold). ``tick``: a control period
        (the climb-rate loop advances); False: a new target applied at once between periods."""
        v, c, g = self.vehicle, self.commander, self._g
        if g.state == _G_TIMEOUT:
            roll = pitch = 0.0
            yaw, ff, rate_mode, use_thrust, value = g.hold_yaw, None, False, False, 0.0
        else:
            roll, pitch, yaw, ff = g.roll, g.pitch, g.yaw, g.ff
            rate_mode, use_thrust, value = g.rate_mode, g.use_thrust, g.value
        h = -est.z_m
        if c.landed and not value > 0.0:
            v.set_motors_idle()  # on the ground only a positive thrust / climb rate takes off
            self._thrust_cmd = 0.0
            self._climb.reset(h)
            return
        if use_thrust:
            thrust = value
            if self._angle_boost:  # AC_AttitudeControl_Multi::get_throttle_boosted
                cos_tilt = math.cos(est.roll_rad) * math.cos(est.pitch_rad)
                inverted = 10.0 * cos_tilt
                inverted = 0.0 if not inverted > 0.0 else (1.0 if inverted > 1.0 else inverted)
                cos_target = math.cos(roll) * math.cos(pitch)
                thrust *= inverted / (0.1 if cos_target < 0.1 else (1.0 if cos_target > 1.0 else cos_target))
                thrust = 1.0 if thrust > 1.0 else thrust
            if tick:
                self._climb.reset(h)  # a timeout then holds the altitude reached
        elif tick:
            thrust = self._climb.update(h, -est.vz_m_s, value, self.dt_s, est.roll_rad, est.pitch_rad,
                                        self.config.vehicle.mass_kg + v.payload_kg)
        else:
            thrust = self._thrust_cmd  # the loop's output of this period
        if rate_mode:
            p, q, r = ff if ff is not None else (0.0, 0.0, 0.0)
            v.set_rate_target(p, q, r, thrust)
        else:
            yr = v.attitude.yaw_rate_from_angle(yaw, v.body.euler_rad[2])
            if ff is not None:
                yr += ff[2]  # body yaw rate as feed-forward (ArduPilot input_quaternion)
            v.set_attitude_target(roll, pitch, yaw, thrust, yr)
        self._thrust_cmd = thrust

    def _sync_armed(self) -> None:
        v, c = self.vehicle, self.commander
        if v.armed != c.armed:
            v.armed = c.armed
            self._sp_applied = False
            if c.armed and c.mode is FlightMode.OFFBOARD and self._sp.kind:
                self._apply_setpoint()
                self._thrust_cmd = self._sp.thrust

    def _apply_setpoint(self) -> None:
        sp, v = self._sp, self.vehicle
        k = sp.kind
        if k == "att_yaw":
            v.set_attitude_target(sp.a, sp.b, sp.c, sp.thrust, None)
        elif k == "att_rate":
            v.set_attitude_target(sp.a, sp.b, sp.c, sp.thrust, sp.yaw_rate)
        elif k == "rate":
            v.set_rate_target(sp.a, sp.b, sp.c, sp.thrust)
        elif k == "torque":
            v.set_torque_target(sp.a, sp.b, sp.c, sp.thrust)
        self._sp_applied = True

    # ---- events / STATUSTEXT ---------------------------------------------------------------
    def _event(self, severity: Severity, text: str) -> None:
        self.commander.events.append(Event(self.vehicle.t_s, severity, text))

    def _flush_events(self) -> None:
        events = self.commander.events
        if not events:
            return
        batch = events[:]
        events.clear()
        for e in batch:
            self.counters["events"] += 1
            for link in self.links:
                self._send_statustext(link, e.severity, e.text)
            if self.on_event is not None:
                try:
                    self.on_event(e)
                except Exception:  # a printing callback must not stop the vehicle
                    log.exception("on_event callback failed")

    def _send_statustext(self, link: _Link, severity: int, text: str) -> None:
        data = text.encode("ascii", "replace")
        if len(data) <= 50:
            link.ep.send(mavlink.MAVLink_statustext_message(int(severity), data, 0, 0))
            return
        self._statustext_id = self._statustext_id % 65535 + 1
        chunks = [data[i:i + 50] for i in range(0, len(data), 50)]
        if len(chunks[-1]) == 50:
            chunks.append(b"")  # the last chunk must carry the terminator
        for seq, chunk in enumerate(chunks):
            link.ep.send(mavlink.MAVLink_statustext_message(int(severity), chunk, self._statustext_id, seq))

    # ---- telemetry --------------------------------------------------------------------------
    def _send_heartbeat(self) -> None:
        self._next_hb_wall = time.monotonic() + self.config.heartbeat_period_s
        msg = self._heartbeat_msg()
        for link in self.links:
            link.ep.send(msg)
        self.counters["heartbeats"] += 1

    def _heartbeat_msg(self):
        c = self.commander
        if self._ap:
            return mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                _AP_BASE_MODE | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if c.armed else 0), c.custom_mode,
                int(c.mav_state), 3)
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if c.mode is FlightMode.OFFBOARD:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        else:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        if c.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, c.custom_mode, int(c.mav_state), 3)

    def _send_streams(self, t: float, est) -> None:
        n = self._tick_n - 1  # phase 0 at the first period: every stream starts at once
        ms = int(round(t * 1000.0)) & 0xFFFFFFFF
        cache: dict[int, object] = {}
        # ArduPilot: no local position (nor home) until the EKF origin is set
        hidden = _AP_NEEDS_EKF if self._ap and not self.commander.ready else ()
        for link in self.links:
            every = link.every
            ep = link.ep
            for mid in _STREAM_ORDER:
                k = every.get(mid, 0)
                if k and n % k == 0 and mid not in hidden:
                    msg = cache.get(mid)
                    if msg is None:
                        msg = cache[mid] = self._build(mid, ms, est)
                    ep.send(msg)

    def _build(self, mid: int, ms: int, est):
        if mid == _ID_ATT:
            return mavlink.MAVLink_attitude_message(ms, est.roll_rad, est.pitch_rad, est.yaw_rad,
                                                    est.p_rad_s, est.q_rad_s, est.r_rad_s)
        if mid == _ID_ATTQ:
            w, x, y, z = euler_to_quaternion(est.roll_rad, est.pitch_rad, est.yaw_rad)
            return mavlink.MAVLink_attitude_quaternion_message(ms, w, x, y, z, est.p_rad_s, est.q_rad_s,
                                                               est.r_rad_s, (0.0, 0.0, 0.0, 0.0))
        if mid == _ID_LPOS:
            return mavlink.MAVLink_local_position_ned_message(ms, est.x_m, est.y_m, est.z_m,
                                                              est.vx_m_s, est.vy_m_s, est.vz_m_s)
        if mid == _ID_GPOS:
            return self._global_position(ms, est)
        if mid == _ID_ATT_TGT:
            return self._attitude_target(ms)
        if mid == _ID_EXT:
            return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED,
                                                              int(self.commander.landed_state))
        if mid == _ID_SYS:
            return self._sys_status()
        if mid == _ID_HOME:
            return self._home_position()
        raise KeyError(mid)

    def _global_position(self, ms: int, est):
        cfg = self.config
        lat = cfg.home_lat_deg + math.degrees(est.x_m / _EARTH_RADIUS_M)
        lon = cfg.home_lon_deg + math.degrees(est.y_m / (_EARTH_RADIUS_M * math.cos(math.radians(cfg.home_lat_deg))))
        h = -est.z_m
        hdg = int(round(math.degrees(est.yaw_rad) * 100.0)) % 36000

        def cm(v: float) -> int:
            return max(-32768, min(32767, int(round(v * 100.0))))

        return mavlink.MAVLink_global_position_int_message(
            ms, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((cfg.home_alt_m + h) * 1000.0)),
            int(round(h * 1000.0)), cm(est.vx_m_s), cm(est.vy_m_s), cm(est.vz_m_s), hdg)

    def _attitude_target(self, ms: int):
        c, sp = self.commander, self._sp
        if self._ap:
            g = self._g
            if c.armed and c.mode is CopterMode.GUIDED and g.state != _G_HOLD:
                yaw = g.hold_yaw if g.state == _G_TIMEOUT else g.yaw
                roll, pitch = (0.0, 0.0) if g.state == _G_TIMEOUT else (g.roll, g.pitch)
                return mavlink.MAVLink_attitude_target_message(ms, g.type_mask & 0xFF,
                                                               euler_to_quaternion(roll, pitch, yaw),
                                                               0.0, 0.0, 0.0, self._thrust_cmd)
        if c.mode is FlightMode.OFFBOARD and sp.kind and c.armed:
            if sp.kind in ("att_yaw", "att_rate"):
                q = euler_to_quaternion(sp.a, sp.b, sp.c)
                yr = sp.yaw_rate if sp.yaw_rate is not None else 0.0
                return mavlink.MAVLink_attitude_target_message(ms, sp.type_mask & 0xFF, q, 0.0, 0.0, yr, sp.thrust)
            if sp.kind == "rate":
                return mavlink.MAVLink_attitude_target_message(ms, _IGN_ATTITUDE, (1.0, 0.0, 0.0, 0.0),
                                                               sp.a, sp.b, sp.c, sp.thrust)
            return mavlink.MAVLink_attitude_target_message(ms, _IGN_ATTITUDE | 7, (1.0, 0.0, 0.0, 0.0),
                                                           0.0, 0.0, 0.0, sp.thrust)
        out = self.autopilot.out
        mask = _IGN_ROLL_RATE | _IGN_PITCH_RATE | _IGN_YAW_RATE
        if out.idle or not c.armed:
            return mavlink.MAVLink_attitude_target_message(ms, mask, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0)
        q = euler_to_quaternion(out.roll_rad, out.pitch_rad, out.yaw_rad)
        return mavlink.MAVLink_attitude_target_message(ms, mask, q, 0.0, 0.0, 0.0, out.thrust_norm)

    def _sys_status(self):
        now = time.monotonic()
        span = now - self._busy_since
        if span >= 0.5:
            self._load_permille = min(1000, int(1000.0 * self._busy_s / span))
            self._busy_s = 0.0
            self._busy_since = now
        st = self.links[0].ep.stats if self.links else None
        drop = int(min(10000, round(st.loss_pct() * 100.0))) if st else 0
        errors = min(65535, st.bad_frames) if st else 0
        return mavlink.MAVLink_sys_status_message(_SENSORS, _SENSORS, _SENSORS, self._load_permille,
                                                  4000, -1, -1, drop, errors, 0, 0, 0, 0)

    def _home_position(self):
        cfg = self.config
        return mavlink.MAVLink_home_position_message(
            int(round(cfg.home_lat_deg * 1e7)), int(round(cfg.home_lon_deg * 1e7)), int(round(cfg.home_alt_m * 1000)),
            0.0, 0.0, 0.0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, int(self.vehicle.t_s * 1e6))

    def _autopilot_version(self):
        caps, version = (_AP_CAPABILITIES, _AP_FLIGHT_SW_VERSION) if self._ap else (_CAPABILITIES, _FLIGHT_SW_VERSION)
        return mavlink.MAVLink_autopilot_version_message(
            caps, version, 0, 0, 0, (0,) * 8, (0,) * 8, (0,) * 8, 0, 0,
            0x46585453494D0001, (0,) * 18)  # uid "FXTSIM" + 1

    # ---- receiving ------------------------------------------------------------------------
    def handle_messages(self, link: _Link, msgs: list) -> None:
        """Handle a batch from one link (the endpoint's reader callback)."""
        if link.listening:
            n = len(link.ep.peers)
            if n > link.n_peers:  # a new client: greet it now rather than at the next 1 Hz beat
                link.ep.send(self._heartbeat_msg())
            link.n_peers = n
        for m in msgs:
            handler = _HANDLERS.get(m.get_type())
            if handler is None:
                continue
            try:
                handler(self, link, m)
            except Exception:  # one bad message must not stop the vehicle
                self.counters["handler_errors"] += 1
                log.exception("error handling %s", m.get_type())

    def _for_us(self, target_system: int, target_component: int) -> bool:
        return (target_system in (0, self.config.system_id)
                and target_component in (0, self.config.component_id))

    # setpoints
    def _on_set_attitude_target(self, link: _Link, m) -> None:
        if not self._for_us(m.target_system, m.target_component):
            self.counters["setpoints_not_for_us"] += 1
            return
        if self._stale(m.time_boot_ms):
            return
        if self._ap:
            self._ap_on_set_attitude_target(m)
            return
        mask = m.type_mask
        if not self._parse_attitude_target(m, mask):
            self.counters["setpoints_invalid"] += 1
            return
        self._accept_setpoint()

    def _parse_attitude_target(self, m, mask: int) -> bool:
        """Decode into self._sp; False (self._sp untouched) if unusable."""
        if mask & _IGN_THRUST:
            return False  # a setpoint without thrust is no setpoint (and no proof of life)
        thrust = m.thrust
        if mask & _THRUST_BODY_SET:
            tb = getattr(m, "thrust_body", None)
            if tb is not None:
                thrust = -tb[2]
        if not math.isfinite(thrust):
            return False
        sp = self._sp
        if not mask & _IGN_ATTITUDE:
            w, x, y, z = m.q
            if not _finite(w, x, y, z):
                return False
            n = math.sqrt(w * w + x * x + y * y + z * z)
            if not 0.9 < n < 1.1:
                return False  # not a rotation (e.g. MAVSDK's q = 0 of a rate setpoint without bit 128)
            roll, pitch, yaw = quaternion_to_euler(w / n, x / n, y / n, z / n)
            if mask & _IGN_YAW_RATE:
                kind, yr = "att_yaw", None
            else:
                yr = m.body_yaw_rate
                if not math.isfinite(yr):
                    return False
                kind = "att_rate"
            sp.kind, sp.a, sp.b, sp.c, sp.yaw_rate = kind, roll, pitch, yaw, yr
        else:
            if mask & (_IGN_ROLL_RATE | _IGN_PITCH_RATE):
                return False  # neither attitude nor roll/pitch rates: nothing to fly
            p, q = m.body_roll_rate, m.body_pitch_rate
            r = 0.0 if mask & _IGN_YAW_RATE else m.body_yaw_rate
            if not _finite(p, q, r):
                return False
            sp.kind, sp.a, sp.b, sp.c, sp.yaw_rate = "rate", p, q, r, None
        sp.thrust = 0.0 if thrust < 0.0 else (1.0 if thrust > 1.0 else thrust)
        sp.type_mask = mask
        return True

    def _on_set_actuator_control_target(self, link: _Link, m) -> None:
        if not self._for_us(m.target_system, m.target_component):
            self.counters["setpoints_not_for_us"] += 1
            return
        if self._ap:  # ArduCopter does not fly SET_ACTUATOR_CONTROL_TARGET
            self.counters["setpoints_unsupported"] += 1
            return
        if m.group_mlx != 0:
            self.counters["setpoints_invalid"] += 1
            return
        if self._stale(m.time_usec // 1000):
            return
        c = m.controls
        a, b, y, t = c[0], c[1], c[2], c[3]
        if not _finite(a, b, y, t):
            self.counters["setpoints_invalid"] += 1
            return
        sp = self._sp
        sp.kind, sp.a, sp.b, sp.c, sp.yaw_rate = "torque", a, b, y, None
        sp.thrust = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
        sp.type_mask = 0
        self._accept_setpoint()

    def _stale(self, stamp_ms: int) -> bool:
        """True (and counted) for a setpoint older than one already applied: a reordered datagram
        must not replace a newer command. Stamps come from the sender (ours: the time_boot_ms of
        the telemetry sample the setpoint answers); 0 means unstamped. A stamp more than 1 s older
        is a new sender's clock, not reordering, and restarts the sequence."""
        if stamp_ms <= 0:
            return False
        last = self._last_sp_stamp_ms
        if last - 1000 < stamp_ms < last:
            self.counters["setpoints_stale"] += 1
            return True
        self._last_sp_stamp_ms = stamp_ms
        return False

    def _accept_setpoint(self) -> None:
        self.counters["setpoints"] += 1
        c = self.commander
        c.note_setpoint(self.vehicle.t_s)
        self._sp_applied = False
        if c.mode is FlightMode.OFFBOARD and c.armed:
            self._apply_setpoint()
            self._thrust_cmd = self._sp.thrust
        self._lockstep_period()

    def _lockstep_period(self) -> None:
        """Lockstep: a received setpoint advances one control period."""
        if self.config.lockstep and self._running and not self._halted:
            self._last_sp_wall = time.monotonic()
            self.tick()

    def _ap_on_set_attitude_target(self, m) -> None:
        """ArduCopter's handle_message_set_attitude_target: ignored outside GUIDED; rejected (and
        GUIDED holds position) on THROTTLE_IGNORE, a non-unit q without ATTITUDE_IGNORE, or body
        rates only partly given; else the GUIDED target, restarting GUID_TIMEOUT. Non-finite values
        are counted as invalid and never applied."""
        mask = m.type_mask
        reject = ""
        thrust = m.thrust
        roll = pitch = yaw = 0.0
        ff = None
        rate_mode = bool(mask & _IGN_ATTITUDE)
        if mask & _IGN_THRUST:
            reject = "throttle ignored"
        elif not math.isfinite(thrust):
            self.counters["setpoints_invalid"] += 1
            return
        if not reject and not rate_mode:
            w, x, y, z = m.q
            if not _finite(w, x, y, z):
                self.counters["setpoints_invalid"] += 1
                return
            if abs(math.sqrt(w * w + x * x + y * y + z * z) - 1.0) > _AP_Q_UNIT_TOL:
                reject = "attitude quaternion not unit length"
            else:
                roll, pitch, yaw = quaternion_to_euler(w, x, y, z)
        if not reject:
            rates = mask & (_IGN_ROLL_RATE | _IGN_PITCH_RATE | _IGN_YAW_RATE)
            if rates == 0:
                ff = (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate)
                if not _finite(*ff):
                    self.counters["setpoints_invalid"] += 1
                    return
            elif rates != (_IGN_ROLL_RATE | _IGN_PITCH_RATE | _IGN_YAW_RATE):
                reject = "body rates partly given"
        c = self.commander
        in_guided = c.mode is CopterMode.GUIDED
        if reject:
            self.counters["setpoints_rejected"] += 1
            if in_guided and self._g.state != _G_HOLD:
                self._g.state = _G_HOLD  # mode_guided.init(true): stop, hold position
            log.debug("SET_ATTITUDE_TARGET rejected: %s", reject)
            return
        self.counters["setpoints"] += 1
        if not in_guided:
            self.counters["setpoints_ignored"] += 1
        else:
            g = self._g
            g.state = _G_ANGLE
            g.roll, g.pitch, g.yaw, g.ff, g.rate_mode, g.type_mask = roll, pitch, yaw, ff, rate_mode, mask
            g.use_thrust = bool(self._guid_options & 8)
            if g.use_thrust:  # real thrust, -1..1 on the wire; rotors cannot push down
                g.value = 0.0 if thrust < 0.0 else (1.0 if thrust > 1.0 else thrust)
            else:  # climb-rate demand: 0.5 holds, 1 climbs at WPNAV_SPEED_UP, 0 sinks at WPNAV_SPEED_DN
                t = 0.0 if thrust < 0.0 else (1.0 if thrust > 1.0 else thrust)
                g.value = ((t - 0.5) * 2.0 * self._speed_up_m_s if t > 0.5
                           else -(0.5 - t) * 2.0 * self._speed_dn_m_s)
            c.note_setpoint(self.vehicle.t_s)
            if c.armed:
                self._guided_apply(self._est, False)
        self._lockstep_period()

    # commands
    def _on_command_long(self, link: _Link, m) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self._command(link, m, m.command, params)

    def _on_command_int(self, link: _Link, m) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        params = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
        self._command(link, m, m.command, params)

    def _command(self, link: _Link, m, command: int, p: tuple) -> None:
        self.counters["commands"] += 1
        after: Callable[[], None] | None = None
        result = CommandResult.UNSUPPORTED
        c, v, t = self.commander, self.vehicle, self.vehicle.t_s
        mode_before = c.mode
        if command == CMD_COMPONENT_ARM_DISARM:
            arm = p[0]
            if arm == 1.0 or arm == 0.0:
                out = c.request_arm(t, arm == 1.0, force=p[1] == FORCE_MAGIC, payload_kg=v.payload_kg,
                                    max_payload_kg=self.config.vehicle.max_payload_kg)
                result = out.result
            else:
                result = CommandResult.DENIED
        elif command == CMD_DO_SET_MODE:
            base = _as_int(p[0]) if self._ap else 1
            if _as_int(p[1]) is None or base is None or not base & 1:
                result = CommandResult.DENIED  # ArduPilot: custom mode flag missing -> DENIED
            elif self._ap:
                result = c.request_mode(t, p[1]).result
            else:
                result = c.request_mode(t, FlightMode.from_main_sub(p[1], p[2])).result
        elif command == CMD_NAV_TAKEOFF:
            result = CommandResult.UNSUPPORTED if self._ap else c.request_takeoff(t).result
        elif command == CMD_NAV_LAND:
            result = c.request_land(t).result
        elif command == CMD_DO_FLIGHTTERMINATION:
            if p[0] > 0.5:
                if c.armed:
                    c.request_arm(t, False, force=True)
                    self._event(Severity.CRITICAL, "Flight termination: motors stopped")
                result = CommandResult.ACCEPTED
            else:
                result = CommandResult.ACCEPTED if math.isfinite(p[0]) else CommandResult.DENIED
        elif command == CMD_SET_MESSAGE_INTERVAL:
            result = self._set_message_interval(link, p[0], p[1])
        elif command == CMD_REQUEST_MESSAGE:
            mid = _as_int(p[0])
            build = self._one_shot(mid) if mid is not None else None
            if build is None:
                result = CommandResult.DENIED
            else:
                result = CommandResult.ACCEPTED
                after = lambda: link.ep.send(build())  # noqa: E731 - ACK first, then the message
        elif command == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            if p[0] == 1.0:
                result = CommandResult.ACCEPTED
                after = lambda: link.ep.send(self._autopilot_version())  # noqa: E731
            else:
                result = CommandResult.DENIED
        elif command == CMD_GET_HOME_POSITION:
            if self._ap and not c.ready:
                result = CommandResult.FAILED  # no home before the EKF origin
            else:
                result = CommandResult.ACCEPTED
                after = lambda: link.ep.send(self._home_position())  # noqa: E731
        elif command == CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            result = CommandResult.DENIED if c.armed else CommandResult.UNSUPPORTED
        if self._ap and c.mode is not mode_before:
            self._g.state = _G_HOLD  # a new GUIDED starts holding position, without a target
        self._sync_armed()  # arming/disarming acts at once, not a period later
        link.ep.send(mavlink.MAVLink_command_ack_message(command, int(result), 0, 0,
                                                         m.get_srcSystem(), m.get_srcComponent()))
        if after is not None:
            after()
        if command in (CMD_COMPONENT_ARM_DISARM, CMD_DO_SET_MODE, CMD_NAV_TAKEOFF, CMD_NAV_LAND,
                       CMD_DO_FLIGHTTERMINATION) and result == CommandResult.ACCEPTED:
            self._send_heartbeat()  # the new armed state/mode in the first heartbeat after the ACK
        self._flush_events()

    def _one_shot(self, mid: int) -> Callable[[], object] | None:
        if self._ap and mid in _AP_NEEDS_EKF and not self.commander.ready:
            return None
        if mid == _ID_VERSION:
            return self._autopilot_version
        if mid == _ID_HB:
            return self._heartbeat_msg
        if mid in DEFAULT_STREAM_RATES_HZ:
            return lambda: self._build(mid, int(round(self.vehicle.t_s * 1000.0)) & 0xFFFFFFFF, self._est)
        return None

    def _set_message_interval(self, link: _Link, mid_f: float, interval_us: float) -> CommandResult:
        mid = _as_int(mid_f)
        if mid is None or mid not in DEFAULT_STREAM_RATES_HZ or not math.isfinite(interval_us):
            return CommandResult.DENIED
        if interval_us == 0:
            link.every[mid] = self._periods(self._rates[mid])
        elif interval_us == -1:
            link.every[mid] = 0
        elif interval_us > 0:
            link.every[mid] = max(1, round(interval_us * 1e-6 * self.config.sim.control_rate_hz))
        else:
            return CommandResult.DENIED
        return CommandResult.ACCEPTED

    def _on_set_mode(self, link: _Link, m) -> None:
        """Legacy SET_MODE (some GCS mode commands): custom_mode carries the PX4 mode (ArduPilot:
        the mode number)."""
        if m.target_system not in (0, self.config.system_id):
            return
        c = self.commander
        if self._ap:
            before = c.mode
            if m.base_mode & 1:
                c.request_mode(self.vehicle.t_s, m.custom_mode)
            if c.mode is not before:
                self._g.state = _G_HOLD
        else:
            mode = FlightMode.from_custom_mode(m.custom_mode) if m.base_mode & 1 else None
            c.request_mode(self.vehicle.t_s, mode)
        self._send_heartbeat()
        self._flush_events()

    def _on_request_data_stream(self, link: _Link, m) -> None:
        """Legacy REQUEST_DATA_STREAM (MAVProxy, DroneKit), ArduPilot only: start/stop a group of
        streams at req_message_rate Hz on this link (MAV_DATA_STREAM_ALL = 0: every group)."""
        if not self._ap or not self._for_us(m.target_system, m.target_component):
            return
        sid = m.req_stream_id
        mids = [mid for group in _AP_DATA_STREAMS.values() for mid in group] if sid == 0 else _AP_DATA_STREAMS.get(sid)
        if not mids:
            return
        every = self._periods(float(m.req_message_rate)) if m.start_stop and m.req_message_rate > 0 else 0
        for mid in mids:
            link.every[mid] = every

    # parameters
    def _send_param(self, link: _Link, index: int) -> None:
        name, value, ptype, count, idx = self.params.wire(index)
        link.ep.send(mavlink.MAVLink_param_value_message(name.encode("ascii"), value, ptype, count, idx))

    def _on_param_request_list(self, link: _Link, m) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        link.param_queue.clear()
        link.param_queue.extend(range(len(self.params)))

    def _on_param_request_read(self, link: _Link, m) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        if m.param_index >= 0:
            index = m.param_index if m.param_index < len(self.params) else None
        else:
            index = self.params.index(_param_id(m.param_id))
        if index is None:
            self.counters["param_unknown"] += 1
            return
        self._send_param(link, index)

    def _on_param_set(self, link: _Link, m) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        name = _param_id(m.param_id)
        index = self.params.index(name)
        if index is None:
            self.counters["param_unknown"] += 1
            self._event(Severity.WARNING, f"Param {name} unknown")
            self._flush_events()
            return
        res = self.params.set_wire(name, m.param_value, m.param_type)
        if not res.ok:
            self.counters["param_rejected"] += 1
            self._event(Severity.WARNING, f"{name}: {res.reason}")
        self._flush_events()
        for lk in self.links:  # PX4 announces the (possibly unchanged) value on every link
            self._send_param(lk, index)

    # misc
    def _on_ftp(self, link: _Link, m) -> None:
        if m.target_system not in (0, self.config.system_id):
            return
        payload = bytes(m.payload)
        seq = payload[0] | (payload[1] << 8)
        session, opcode = payload[2], payload[3]
        if opcode in (_FTP_TERMINATE, _FTP_RESET):
            reply_op, size, data = _FTP_ACK, 0, b""
        else:
            reply_op, size = _FTP_NAK, 1
            data = bytes([_FTP_ERR_NOT_FOUND if opcode in _FTP_NOT_FOUND_OPS else _FTP_ERR_FAIL])
        hdr = bytes([(seq + 1) & 0xFF, ((seq + 1) >> 8) & 0xFF, session, reply_op, size, opcode, 0, 0,
                     0, 0, 0, 0])
        body = (hdr + data).ljust(251, b"\0")
        link.ep.send(mavlink.MAVLink_file_transfer_protocol_message(0, m.get_srcSystem(), m.get_srcComponent(),
                                                                     list(body)))

    def _on_ping(self, link: _Link, m) -> None:
        if m.target_system == 0 and m.target_component == 0:  # a ping request
            link.ep.send(mavlink.MAVLink_ping_message(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent()))

    def _on_timesync(self, link: _Link, m) -> None:
        if m.tc1 == 0:  # a request: answer with our (sim) clock in ns
            link.ep.send(mavlink.MAVLink_timesync_message(int(self.vehicle.t_s * 1e9), m.ts1))


_HANDLERS: dict[str, Callable[[SimServer, _Link, object], None]] = {
    "SET_ATTITUDE_TARGET": SimServer._on_set_attitude_target,
    "SET_ACTUATOR_CONTROL_TARGET": SimServer._on_set_actuator_control_target,
    "COMMAND_LONG": SimServer._on_command_long,
    "COMMAND_INT": SimServer._on_command_int,
    "SET_MODE": SimServer._on_set_mode,
    "REQUEST_DATA_STREAM": SimServer._on_request_data_stream,
    "PARAM_REQUEST_LIST": SimServer._on_param_request_list,
    "PARAM_REQUEST_READ": SimServer._on_param_request_read,
    "PARAM_SET": SimServer._on_param_set,
    "FILE_TRANSFER_PROTOCOL": SimServer._on_ftp,
    "PING": SimServer._on_ping,
    "TIMESYNC": SimServer._on_timesync,
}


async def serve(config: SimServerConfig | None = None, *, on_event: Callable[[Event], None] | None = None,
                handle_signals: bool = True,
                on_started: Callable[[SimServer], None] | None = None) -> SimServer:
    """Run a SimServer until SIGINT/SIGTERM (when ``handle_signals``), ``request_stop()`` or the
    duration; ``on_started(server)`` runs once the links are open. Returns the stopped server
    (its counters and vehicle stay readable)."""
    import signal

    server = SimServer(config, on_event=on_event)
    await server.start()
    if on_started is not None:
        on_started(server)
    loop = asyncio.get_running_loop()
    installed = []
    if handle_signals:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, server.request_stop)
                installed.append(sig)
            except (NotImplementedError, RuntimeError, ValueError):  # not the main thread / Windows
                pass
    try:
        await server.wait()
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
        await server.stop()
    return server

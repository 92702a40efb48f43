"""The ArduPilot Copter personality (``fxt sim --personality ardupilot``): ArduCopter 4.x as
observed on its SITL (mavlink-notes part 3), so the app's ArduPilot profile is tested end to end
without ArduPilot.

- HEARTBEAT autopilot 3 (ARDUPILOTMEGA), base_mode 0x59 (+0x80 armed), custom_mode the plain mode
  number (0 STABILIZE at boot, 4 GUIDED, 5 LOITER, 6 RTL, 9 LAND); DO_SET_MODE
  param1 = 1 (custom mode), param2 = the number; unknown modes FAILED (:class:`CopterCommander`).
- Arming refused (FAILED) with "PreArm: Need Position Estimate" until ``arming_delay_s`` of sim time
  after boot (the EKF; ArduPilot SITL needs 35-45 s); auto-disarm DISARM_DELAY (10 s) after arming
  without take-off; LAND descends at LAND_SPEED and disarms ~2 s after touchdown.
- Telemetry: the SRn_ groups (EXT_STAT: SYS_STATUS, EXTENDED_SYS_STATE, GPS_RAW_INT; POSITION:
  GLOBAL_POSITION_INT, LOCAL_POSITION_NED; EXTRA1: ATTITUDE(_QUATERNION); EXTRA2: VFR_HUD,
  ATTITUDE_TARGET; EXTRA3: BATTERY_STATUS, HOME_POSITION) stream from boot at
  ``ardupilot_stream_rate_hz`` (default 4 Hz). ArduCopter's compiled SRn_ defaults are 0 (nothing
  streams: GCS_MAVLink_Parameters.cpp); SITL users see streams because MAVProxy's ``streamrate``
  (4 Hz) asks for them, and MAVSDK, which asks for nothing but REQUEST_MESSAGE, needs them from
  the vehicle: 0 imitates the bare firmware. SET_MESSAGE_INTERVAL and REQUEST_DATA_STREAM change
  them per link; LOCAL_POSITION_NED and HOME_POSITION only once the EKF is ready.
- SET_ATTITUDE_TARGET only in GUIDED (ignored otherwise, still a lockstep period). Rejected, and
  GUIDED falls back to holding position: THROTTLE_IGNORE set, a non-unit q (|q| off by > 1e-3)
  unless ATTITUDE_IGNORE, body rates only partly given. Yaw from q with the body rates as
  feed-forward (q zero / ATTITUDE_IGNORE: body rates). Thrust: with GUID_OPTIONS bit 3 (8) real
  normalised thrust, times ArduPilot's angle boost 1/cos(tilt) unless ATC_ANGLE_BOOST = 0; else a
  climb-rate demand (0.5 holds, 1.0 climbs at WPNAV_SPEED_UP, 0 descends at WPNAV_SPEED_DN) flown
  by the emulator's own altitude loop. On the ground only a positive thrust / climb takes off.
- SET_POSITION_TARGET_LOCAL_NED / GLOBAL_INT only in GUIDED, as ArduCopter reads them
  (:mod:`sim_vehicle.personality.position_target`: its frames, its four mask combinations;
  anything else REJECTED and GUIDED holds position), flown by the onboard position controller
  (the Autopilot LOITER/LAND/RTL use). On the ground they do not take off (ArduCopter's GUIDED
  waits for MAV_CMD_NAV_TAKEOFF); a velocity or acceleration target older than GUID_TIMEOUT
  stops the vehicle (velocity zero, heading held), a position target stays. Yaw: given, else
  held (ArduPilot's WP_YAW_BEHAVIOR, the nose along the track, is not modelled).
- GUID_TIMEOUT (3 s) without a target: level, keep yaw, zero climb rate (hold altitude), stay
  GUIDED and armed (a NOTICE STATUSTEXT says so; ArduPilot itself is silent). No GCS-loss failsafe
  (FS_GCS_ENABLE = 0). The roll/pitch body-rate feed-forward is not modelled (only yaw's).
- RTL (mode 6, or MAV_CMD_NAV_RETURN_TO_LAUNCH): climb to ArduCopter's return altitude (RTL_ALT,
  RTL_CLIMB_MIN, lowered near home by RTL_CONE_SLOPE: :func:`~sim_vehicle.autopilot.
  ardupilot_return_altitude`), fly home, loiter RTL_LOIT_TIME, land (RTL_ALT_FINAL 0), disarm.
- Parameters C-cast (GUID_OPTIONS INT32, DISARM_DELAY / ATC_ANGLE_BOOST INT8, LAND_SPEED INT16, ...);
  SET_ACTUATOR_CONTROL_TARGET is not flown (ArduCopter does not accept it).
- MAV_CMD_NAV_TAKEOFF (Mode::do_user_takeoff) in GUIDED: armed, landed, param7 (m above home)
  above the vehicle, else FAILED; climbs vertically (the Autopilot's climb speed, not
  WPNAV_SPEED_UP) and then holds there until a target comes. Other modes FAILED (LOITER's
  user take-off is not modelled). MAV_CMD_DO_REPOSITION (COMMAND_INT) in GUIDED, or switching to
  it with the CHANGE_MODE flag: a go-to flown as a position target.
- MAV_CMD_PREFLIGHT_CALIBRATION: ArduPilot's synchronous answers for gyro, baro and level trim;
  the 3D accelerometer calibration is not emulated (ardupilot_calibration.py).
"""

from __future__ import annotations

import logging
import math
from dataclasses import replace
from typing import TYPE_CHECKING, Any, Callable

from controllers.pid import PidAxis
from link.transport import mavlink
from link.wire.frames import euler_to_quaternion, quaternion_to_euler
from link.wire.modes import CopterMode
from sim_vehicle import streams
from sim_vehicle.autopilot import NO_DESCEND_ALT_M, AutopilotConfig, PositionTarget, ardupilot_return_altitude
from sim_vehicle.geofence import FenceLimits
from sim_vehicle.manual_control import Sticks
from sim_vehicle.mission_executor import ExecutorConfig
from sim_vehicle.mission_items import ARDUPILOT_RULES
from sim_vehicle.param_table import C_CAST, Apply, ParameterTable, ParamSpec, ParamType, ardupilot_parameter_specs
from sim_vehicle.vehicle import CommandMode
from sim_vehicle.yaw_tracking import ArduPilotYaw, ArduPilotYawParams
from sim_vehicle.personality.ardupilot_calibration import ArduPilotCalibration
from sim_vehicle.personality.ardupilot_commander import CopterCommander, CopterConfig
from sim_vehicle.personality.base import (
    BASE_CAPABILITIES,
    IGN_ALL_RATES,
    IGN_ATTITUDE,
    IGN_THRUST,
    Personality,
    SetpointVerdict,
)
from sim_vehicle.personality import position_target as pt
from sim_vehicle.personality.common import CommandResult, FlightMode, Severity, as_int, clamp01, finite

if TYPE_CHECKING:
    from controllers.types import StateEstimate
    from sim_vehicle.server_config import SimServerConfig
    from sim_vehicle.vehicle import SimVehicle

__all__ = ["ArduPilotPersonality", "ClimbRateLoop"]

log = logging.getLogger(__name__)

_FLIGHT_SW_VERSION = (4 << 24) | (7 << 16) | (0 << 8) | 0  # "ArduCopter 4.7.0-dev"
_BASE_MODE = 0x59  # CUSTOM_MODE_ENABLED | GUIDED_ENABLED | STABILIZE_ENABLED | MANUAL_INPUT_ENABLED
_Q_UNIT_TOL = 1e-3  # ArduPilot's Quaternion::is_unit_length
_ID_LPOS = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
_ID_HOME = mavlink.MAVLINK_MSG_ID_HOME_POSITION
_NEEDS_EKF = frozenset({_ID_LPOS, _ID_HOME})  # no local position (nor home) until the EKF origin is set
# REQUEST_DATA_STREAM ids (MAV_DATA_STREAM) -> the streams they start here (ArduPilot's SRn groups).
_DATA_STREAMS = {
    2: (mavlink.MAVLINK_MSG_ID_SYS_STATUS, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT),  # EXTENDED_STATUS
    6: (_ID_LPOS, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT),  # POSITION
    10: (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION),  # EXTRA1
    11: (mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET, mavlink.MAVLINK_MSG_ID_VFR_HUD),  # EXTRA2
    12: (_ID_HOME, mavlink.MAVLINK_MSG_ID_BATTERY_STATUS),  # EXTRA3
}
# the SRn_ parameter of each group (GCS_MAVLink_Parameters.cpp)
_SR_PARAMS = {2: "SR0_EXT_STAT", 6: "SR0_POSITION", 10: "SR0_EXTRA1", 11: "SR0_EXTRA2", 12: "SR0_EXTRA3"}

_G_HOLD, _G_ANGLE, _G_TIMEOUT, _G_POS, _G_TAKEOFF = 0, 1, 2, 3, 4  # GUIDED sub-states
_TAKEOFF_DONE_M = 0.1  # GUIDED's take-off is complete this close below its altitude (m)
_RC_OVERRIDE_S = 3.0  # RC_OVERRIDE_TIME: MANUAL_CONTROL overrides the sticks this long (s)


class GuidedTarget:
    """GUIDED: the latest accepted SET_ATTITUDE_TARGET and what GUIDED flies now.

    state: _G_HOLD (position hold: on entry and after a rejected target), _G_ANGLE (the target),
    _G_TIMEOUT (GUID_TIMEOUT passed: level, ``hold_yaw``, zero climb rate), _G_POS (``target``, a
    PositionTarget, flown by the Autopilot), _G_TAKEOFF (MAV_CMD_NAV_TAKEOFF's climb). Angles rad; ``ff`` the
    body-rate feed-forward (p, q, r) rad/s or None; ``rate_mode``: q ignored, fly the body rates.
    ``use_thrust``: ``value`` is thrust 0..1, else a climb rate (m/s, up).
    """

    __slots__ = ("state", "roll", "pitch", "yaw", "ff", "rate_mode", "use_thrust", "value", "hold_yaw",
                 "type_mask", "target")

    def __init__(self) -> None:
        self.state = _G_HOLD
        self.roll = self.pitch = self.yaw = self.value = self.hold_yaw = 0.0
        self.ff: tuple[float, float, float] | None = None
        self.rate_mode = False
        self.use_thrust = False
        self.type_mask = 0
        self.target: PositionTarget | None = None


class ClimbRateLoop:
    """The altitude loop for climb-rate thrust semantics (ArduPilot's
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


class ArduPilotPersonality(Personality):
    """ArduCopter: see the module docstring. ``guided`` is what GUIDED flies now;
    ``guid_options``, ``angle_boost``, ``speed_up_m_s``, ``speed_dn_m_s`` mirror GUID_OPTIONS,
    ATC_ANGLE_BOOST and WPNAV_SPEED_UP/DN (m/s)."""

    name = "ardupilot"
    mav_autopilot = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    capabilities = BASE_CAPABILITIES | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    flight_sw_version = _FLIGHT_SW_VERSION
    param_encoding = C_CAST
    streams_unprompted = False  # ArduPilot streams nothing until asked (its "default rate" is off)
    mission_rules = ARDUPILOT_RULES
    failure_injection = False  # ArduPilot has no MAV_CMD_INJECT_FAILURE (its SITL uses SIM_ parameters)

    def __init__(self, config: "SimServerConfig", vehicle: "SimVehicle") -> None:
        super().__init__(config, vehicle)
        vp = config.vehicle
        self.commander = CopterCommander(CopterConfig(
            arming_delay_s=float(config.arming_delay_s), hover_thrust_norm=self.hover_thrust_norm))
        self.guided = GuidedTarget()
        self._mode_seen = self.commander.mode  # the mode mode_changed() last saw
        self.calibration = ArduPilotCalibration()  # MAV_CMD_PREFLIGHT_CALIBRATION's answers
        self._pending = GuidedTarget()  # the target just parsed, until accepted
        self._climb = ClimbRateLoop(vp.max_thrust_n, vp.gravity_m_s2)
        self.guid_options = 0
        self.angle_boost = True
        self.speed_up_m_s = 2.5
        self.speed_dn_m_s = 1.5
        # strict attitude: ArduPilot's input shaping of the yaw (ArduPilotYaw) and its motor
        # spool-up while landed (MOT_SPOOL_TIME); else the emulator's own convention
        self.strict = config.strict_attitude
        self.yaw_params = ArduPilotYawParams()
        self.spool_time_s = 0.5  # MOT_SPOOL_TIME (s)
        self._spool = 0.0  # 0 shut down .. 1 ground idle .. 2 throttle unlimited (ramps over spool_time_s each)
        self._armed_for_s = 0.0  # sim time since arming, up to ARMING_DELAY_S
        if self.strict:
            vehicle.yaw_tracking = ArduPilotYaw(self.yaw_params)
        # battery failsafe (AP_BattMonitor): BATT_LOW_VOLT (ArduPilot's 10.5 V default is 3.5 V per
        # cell of a 3S pack: scaled to this pack's cells), BATT_CRT_VOLT / *_MAH 0 = off,
        # BATT_LOW_TIMER (s) for the voltage, BATT_FS_LOW_ACT / BATT_FS_CRT_ACT 0 none, 1 Land, 2 RTL
        cells = self.battery.params.cells
        self.batt = {"BATT_LOW_VOLT": 3.5 * cells, "BATT_CRT_VOLT": 0.0, "BATT_LOW_MAH": 0.0, "BATT_CRT_MAH": 0.0,
                     "BATT_LOW_TIMER": 10.0, "BATT_FS_LOW_ACT": 0, "BATT_FS_CRT_ACT": 0}
        self._batt_since: list[float | None] = [None, None]  # voltage below low / critical since (s)
        # RTL: ArduCopter's return altitude, no descend stage, RTL_LOIT_TIME above home
        self.rtl_alt_m, self.rtl_climb_min_m, self.rtl_cone_slope = 15.0, 0.0, 3.0
        self.autopilot.return_altitude_rule = self._return_altitude
        self.autopilot.targets_take_off = False  # GUIDED leaves the ground only by NAV_TAKEOFF
        # (PX4's auto speeds and MPC_LAND_ALT1/2 land profile are not ArduCopter's: RTL climbs at
        # the take-off climb rate, returns at 1 m/s and lands at LAND_SPEED all the way down)
        a = self.autopilot.config
        self.autopilot.set_config(replace(a, rtl_descend_alt_m=NO_DESCEND_ALT_M, rtl_land_delay_s=5.0,
                                          rtl_climb_speed_m_s=a.climb_speed_m_s, rtl_speed_m_s=1.0,
                                          land_alt1_m=NO_DESCEND_ALT_M, land_alt2_m=NO_DESCEND_ALT_M))
        # missions and the fence (AC_WPNav, AC_Fence defaults): WPNAV_RADIUS m; FENCE_ENABLE,
        # FENCE_TYPE bits (1 max alt, 2 circle, 4 polygon), FENCE_ACTION (0 report, 1 RTL or
        # land, 2 land, 3 SmartRTL -> RTL, 4 brake -> loiter), FENCE_ALT_MAX / FENCE_RADIUS m
        self.wp_radius_m = 2.0
        self.fence = {"FENCE_ENABLE": 0, "FENCE_TYPE": 7, "FENCE_ACTION": 1, "FENCE_ALT_MAX": 100.0,
                      "FENCE_RADIUS": 300.0}
        self.commander.auto_check = self._auto_check
        self.reload_limits()

    def battery_failsafe(self, t_s: float) -> None:
        """AP_BattMonitor::check_failsafes: low / critical by voltage (held BATT_LOW_TIMER) or by
        remaining mAh (at once); a rising level raises "Battery 1 is low/critical" and, armed in
        the air, BATT_FS_LOW_ACT / BATT_FS_CRT_ACT (1 Land, 2 RTL; LAND is never left for RTL)."""
        b, cfg = self.battery, self.batt
        v = b.voltage_v
        left_mah = b.params.capacity_mah * b.remaining
        level = 0
        for k, (volt, mah) in enumerate((("BATT_LOW_VOLT", "BATT_LOW_MAH"), ("BATT_CRT_VOLT", "BATT_CRT_MAH"))):
            by_volt = cfg[volt] > 0.0 and v < cfg[volt]
            since = self._batt_since[k]
            self._batt_since[k] = (t_s if since is None else since) if by_volt else None
            held = by_volt and t_s - self._batt_since[k] >= cfg["BATT_LOW_TIMER"] - 1e-9
            if held or (cfg[mah] > 0.0 and left_mah < cfg[mah]):
                level = k + 1
        if level > self.battery_level:
            word = "low" if level == 1 else "critical"
            self.event(Severity.CRITICAL, f"Battery 1 is {word} {v:.2f}V used {b.consumed_mah:.0f} mAh")
            act = int(cfg["BATT_FS_LOW_ACT" if level == 1 else "BATT_FS_CRT_ACT"])
            c = self.commander
            mode = CopterMode.LAND if act == 1 else (CopterMode.RTL if act == 2 else None)
            if mode is not None and c.armed and not c.landed and c.mode is not CopterMode.LAND and c.mode is not mode:
                if c.request_mode(t_s, mode).accepted:
                    c.failsafe = True
                    self.mode_changed()
        self.battery_level = 1 if level == 1 else (2 if level == 2 else 0)

    def _return_altitude(self, x_m: float, y_m: float, h_m: float) -> float:
        return ardupilot_return_altitude(math.hypot(x_m, y_m), h_m, self.rtl_alt_m, self.rtl_climb_min_m,
                                         self.rtl_cone_slope)

    # ---- parameters -----------------------------------------------------------------------
    def parameter_specs(self, sim_specs: list[ParamSpec]) -> list[ParamSpec]:
        cfg = self.config
        specs = ardupilot_parameter_specs(
            sim_specs=sim_specs, hover_thrust_norm=self.hover_thrust_norm, arming_delay_s=float(cfg.arming_delay_s),
            land_speed_cm_s=int(round(cfg.land_speed_m_s * 100.0)), system_id=cfg.system_id)
        y, R = self.yaw_params, ParamType.REAL32
        b, bp = self.batt, self.battery.params
        specs = specs + [  # AP_BattMonitor (BATT_CAPACITY AP_Int32, *_VOLT / *_MAH / TIMER AP_Float, *_ACT AP_Int8)
            ParamSpec("BATT_CAPACITY", ParamType.INT32, int(bp.capacity_mah), int(bp.capacity_mah),
                      int(bp.capacity_mah), "mAh", "Battery capacity", Apply.READ_ONLY),
            ParamSpec("BATT_LOW_VOLT", R, b["BATT_LOW_VOLT"], 0.0, 100.0, "V", "Low battery voltage (0: off)"),
            ParamSpec("BATT_CRT_VOLT", R, b["BATT_CRT_VOLT"], 0.0, 100.0, "V", "Critical battery voltage (0: off)"),
            ParamSpec("BATT_LOW_MAH", R, b["BATT_LOW_MAH"], 0.0, 100000.0, "mAh", "Low battery capacity left (0: off)"),
            ParamSpec("BATT_CRT_MAH", R, b["BATT_CRT_MAH"], 0.0, 100000.0, "mAh", "Critical capacity left (0: off)"),
            ParamSpec("BATT_LOW_TIMER", R, b["BATT_LOW_TIMER"], 0.0, 120.0, "s", "Voltage below a threshold this long"),
            ParamSpec("BATT_FS_LOW_ACT", ParamType.INT8, 0, 0, 2, "", "Low battery action: 0 none, 1 Land, 2 RTL"),
            ParamSpec("BATT_FS_CRT_ACT", ParamType.INT8, 0, 0, 2, "", "Critical battery action: 0 none, 1 Land, 2 RTL"),
        ]
        f, sc = self.fence, self.sticks_cfg
        specs = specs + [  # AC_WPNav / AC_Fence (AP_Float cm / AP_Int8 / AP_Float m)
            ParamSpec("WPNAV_RADIUS", R, self.wp_radius_m * 100.0, 5.0, 1000.0, "cm", "Waypoint radius"),
            ParamSpec("FENCE_ENABLE", ParamType.INT8, f["FENCE_ENABLE"], 0, 1, "", "Fence enable"),
            ParamSpec("FENCE_TYPE", ParamType.INT8, f["FENCE_TYPE"], 0, 15, "",
                      "Fence types: 1 max altitude, 2 circle, 4 polygon (bits)"),
            ParamSpec("FENCE_ACTION", ParamType.INT8, f["FENCE_ACTION"], 0, 4, "",
                      "Fence action: 0 report, 1 RTL or land, 2 land, 3 SmartRTL, 4 brake"),
            ParamSpec("FENCE_ALT_MAX", R, f["FENCE_ALT_MAX"], 10.0, 1000.0, "m", "Fence max altitude"),
            ParamSpec("FENCE_RADIUS", R, f["FENCE_RADIUS"], 30.0, 10000.0, "m", "Circular fence radius"),
            # the stick modes (LOITER / ALT_HOLD), Mambo-sized defaults (ArduCopter's are a 2 kg quad's)
            ParamSpec("LOIT_SPEED", R, round(sc.max_xy_speed_m_s * 100.0, 3), 20.0, 3500.0, "cm/s",
                      "LOITER: full-stick speed"),
            ParamSpec("ANGLE_MAX", ParamType.INT16, int(round(math.degrees(sc.max_tilt_rad) * 100)), 1000, 8000,
                      "cdeg", "ALT_HOLD: full-stick lean angle"),
            ParamSpec("PILOT_SPEED_UP", ParamType.INT16, int(round(sc.max_up_m_s * 100)), 50, 500, "cm/s",
                      "Full-stick climb rate"),
            ParamSpec("PILOT_SPEED_DN", ParamType.INT16, int(round(sc.max_down_m_s * 100)), 10, 500, "cm/s",
                      "Full-stick descent rate"),
        ]
        sr = int(round(self.config.ardupilot_stream_rate_hz))
        specs = specs + [ParamSpec(name, ParamType.INT16, sr, sr, sr, "Hz",
                                   "Stream rate of this group at boot (fxt sim sets it; ArduPilot: reboot required)",
                                   Apply.READ_ONLY) for name in _SR_PARAMS.values()]
        specs = specs + [  # ArduCopter's RTL parameters (AP_Int32 / AP_Float / AP_Int16 / AP_Int32)
            ParamSpec("RTL_ALT", ParamType.INT32, 1500, 200, 300000, "cm", "RTL: return altitude above home"),
            ParamSpec("RTL_CONE_SLOPE", R, 3.0, 0.0, 10.0, "", "RTL: cone slope near home (< 0.5: no cone)"),
            ParamSpec("RTL_CLIMB_MIN", ParamType.INT16, 0, 0, 3000, "cm", "RTL: minimum climb before returning"),
            ParamSpec("RTL_LOIT_TIME", ParamType.INT32, 5000, 0, 60000, "ms", "RTL: loiter above home before landing"),
        ]
        if not self.strict:
            return specs
        return specs + [
            ParamSpec("ATC_INPUT_TC", R, y.input_tc, 0.0, 1.0, "s", "Attitude control input time constant"),
            ParamSpec("ATC_ACCEL_Y_MAX", R, round(math.degrees(y.accel_max_rad_s2) * 100.0, 3), 0.0, 72000.0,
                      "cdeg/s/s", "Yaw acceleration max of the input shaping (0 = off)"),
            ParamSpec("ATC_ANG_YAW_P", R, y.ang_yaw_p, 0.0, 12.0, "", "Yaw axis angle controller P gain"),
            ParamSpec("MOT_SPOOL_TIME", R, self.spool_time_s, 0.05, 2.0, "s", "Spool-up time"),
        ]

    def _set_yaw_param(self, **change: float) -> None:
        self.yaw_params = replace(self.yaw_params, **change)  # validates: ValueError leaves it
        self.vehicle.yaw_tracking = ArduPilotYaw(self.yaw_params)

    def bind_parameters(self, table: ParameterTable) -> None:
        setter = self.commander_setter

        def guid_options(v: float) -> None:
            self.guid_options = int(v)

        def angle_boost(v: float) -> None:
            self.angle_boost = bool(int(v))

        def speed(attr: str) -> Callable[[float], None]:
            return lambda v: setattr(self, attr, v * 0.01)  # cm/s -> m/s

        table.bind("GUID_OPTIONS", guid_options)
        table.bind("GUID_TIMEOUT", setter(guided_timeout_s=float))
        table.bind("DISARM_DELAY", setter(disarm_delay_s=float))
        table.bind("ATC_ANGLE_BOOST", angle_boost)
        table.bind("WPNAV_SPEED_UP", speed("speed_up_m_s"))
        table.bind("WPNAV_SPEED_DN", speed("speed_dn_m_s"))
        table.bind("LAND_SPEED", lambda v: self.set_land_speed(v * 0.01))
        for name in ("BATT_LOW_VOLT", "BATT_CRT_VOLT", "BATT_LOW_MAH", "BATT_CRT_MAH", "BATT_LOW_TIMER",
                     "BATT_FS_LOW_ACT", "BATT_FS_CRT_ACT"):
            table.bind(name, lambda v, name=name: self.batt.__setitem__(name, v))
        table.bind("WPNAV_RADIUS", lambda v: (setattr(self, "wp_radius_m", v * 0.01), self.reload_limits()))
        table.bind("LOIT_SPEED", lambda v: self.set_stick_config(max_xy_speed_m_s=v * 0.01))
        table.bind("ANGLE_MAX", lambda v: self.set_stick_config(max_tilt_rad=math.radians(v * 0.01)))
        table.bind("PILOT_SPEED_UP", lambda v: self.set_stick_config(max_up_m_s=v * 0.01))
        table.bind("PILOT_SPEED_DN", lambda v: self.set_stick_config(max_down_m_s=v * 0.01))
        for name in self.fence:
            table.bind(name, lambda v, name=name: (self.fence.__setitem__(name, v), self.reload_limits()))
        table.bind("RTL_ALT", lambda v: setattr(self, "rtl_alt_m", v * 0.01))
        table.bind("RTL_CONE_SLOPE", lambda v: setattr(self, "rtl_cone_slope", float(v)))
        table.bind("RTL_CLIMB_MIN", lambda v: setattr(self, "rtl_climb_min_m", v * 0.01))
        table.bind("RTL_LOIT_TIME", lambda v: self.autopilot.set_config(
            replace(self.autopilot.config, rtl_land_delay_s=v * 1e-3)))
        if self.strict:
            table.bind("ATC_INPUT_TC", lambda v: self._set_yaw_param(input_tc=max(float(v), 0.01)))
            table.bind("ATC_ACCEL_Y_MAX", lambda v: self._set_yaw_param(accel_max_rad_s2=math.radians(v * 0.01)))
            table.bind("ATC_ANG_YAW_P", lambda v: self._set_yaw_param(ang_yaw_p=float(v)))
            table.bind("MOT_SPOOL_TIME", lambda v: setattr(self, "spool_time_s", float(v)))
        self.guid_options = int(table.get("GUID_OPTIONS"))
        self.angle_boost = bool(int(table.get("ATC_ANGLE_BOOST")))
        self.speed_up_m_s = table.get("WPNAV_SPEED_UP") * 0.01
        self.speed_dn_m_s = table.get("WPNAV_SPEED_DN") * 0.01

    # ---- heartbeat, modes, commands -----------------------------------------------------------
    def heartbeat(self) -> Any:
        c = self.commander
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
            _BASE_MODE | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if c.armed else 0), c.custom_mode,
            int(c.mav_state), 3)

    def hidden_streams(self) -> frozenset[int]:
        return (_NEEDS_EKF if not self.commander.ready else frozenset()) | self.hidden_by_failures()

    def home_available(self) -> bool:
        return self.commander.ready  # no home before the EKF origin

    def set_mode_command(self, p: tuple, t_s: float) -> CommandResult:
        """DO_SET_MODE: param1 must carry the custom-mode flag (else DENIED), param2 the number."""
        base = as_int(p[0])
        if as_int(p[1]) is None or base is None or not base & 1:
            return CommandResult.DENIED
        return self.commander.request_mode(t_s, p[1]).result

    def takeoff_command(self, t_s: float, p: tuple = (math.nan,) * 7) -> CommandResult:
        """MAV_CMD_NAV_TAKEOFF, ArduCopter's Mode::do_user_takeoff: FAILED unless armed, landed,
        in GUIDED and param7 (m above home) above the vehicle; then GUIDED's take-off sub-mode."""
        c = self.commander
        alt = p[6]
        h = -self.estimate().z_m
        if c.mode is not CopterMode.GUIDED or not c.armed or not c.landed:
            return CommandResult.FAILED
        if not (math.isfinite(alt) and math.isfinite(h) and alt > h):  # "can't takeoff downwards"
            return CommandResult.FAILED
        self.autopilot.set_takeoff_altitude(alt)
        g = self.guided
        g.state, g.target = _G_TAKEOFF, None
        self.event(Severity.INFO, f"Takeoff to {alt:.1f} m")
        return CommandResult.ACCEPTED

    def reposition_command(self, t_s: float, p: tuple, frame: int | None) -> CommandResult:
        """MAV_CMD_DO_REPOSITION (ArduCopter handle_command_int_do_reposition): COMMAND_INT only
        (COMMAND_LONG UNSUPPORTED); DENIED outside GUIDED without the CHANGE_MODE flag (param2
        bit 0), for a bad latitude/longitude or lat/lon 0/0 (Location::sanitize), else GUIDED
        flies to the point (altitude NaN: the current one) as a position target."""
        if frame is None:
            return CommandResult.UNSUPPORTED
        c = self.commander
        flags = as_int(p[1]) if math.isfinite(p[1]) else 0
        if flags is None or (c.mode is not CopterMode.GUIDED and not flags & 1):
            return CommandResult.DENIED
        if p[4] == 0.0 and p[5] == 0.0:
            return CommandResult.DENIED
        point = self.reposition_point(p, frame, -self.estimate().z_m)
        if point is None or not all(math.isfinite(v) for v in point):
            return CommandResult.DENIED
        if c.mode is not CopterMode.GUIDED:
            if not c.request_mode(t_s, CopterMode.GUIDED).accepted:
                return CommandResult.FAILED
            self.mode_changed()
        g = self.guided
        g.state, g.target = _G_POS, PositionTarget(x_m=point[0], y_m=point[1], z_m=point[2])
        c.note_setpoint(t_s)
        return CommandResult.ACCEPTED

    def rtl_command(self, t_s: float) -> CommandResult:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH: mode RTL."""
        return self.commander.request_mode(t_s, CopterMode.RTL).result

    def calibration_command(self, t_s: float, p: tuple) -> CommandResult:
        """MAV_CMD_PREFLIGHT_CALIBRATION as ArduPilot answers it (ardupilot_calibration.py)."""
        accel, _ = streams.imu_body(self.estimate(), self.vehicle.accel_ned, self.config.vehicle.gravity_m_s2)
        return self.calibration.command(t_s, p, self.commander.armed, accel, self.event)

    def set_mode_message(self, base_mode: int, custom_mode: int, t_s: float) -> None:
        c = self.commander
        before = c.mode
        if base_mode & 1:
            c.request_mode(t_s, custom_mode)
        if c.mode is not before:
            self.mode_changed()

    def offboard_mode_active(self) -> bool:
        return self.commander.mode is CopterMode.GUIDED

    # ---- missions, fence (mission_support.py) --------------------------------------------------
    def executor_config(self) -> ExecutorConfig:
        """ArduCopter's AUTO: WPNAV_RADIUS in 3-D (param2 not used), item 0 is home, no implicit
        take-off, RTL flown inside AUTO, "Mission: N <command>" as each item starts."""
        return ExecutorConfig(acceptance_radius_m=self.wp_radius_m, item_radius=False, alt_radius_m=None,
                              takeoff_tol_m=_TAKEOFF_DONE_M, implicit_takeoff_m=None, first_seq=1,
                              rtl_switches_mode=False, announce=True)

    def fence_limits(self) -> FenceLimits:
        f = self.fence
        types = int(f["FENCE_TYPE"])
        return FenceLimits(max_hor_m=f["FENCE_RADIUS"] if types & 2 else 0.0,
                           max_ver_m=f["FENCE_ALT_MAX"] if types & 1 else 0.0,
                           use_plan=bool(types & 4), enabled=bool(int(f["FENCE_ENABLE"])))

    def _auto_check(self) -> str:
        """ModeAuto::init: a mission to fly; armed on the ground, its first item a take-off."""
        ex = self.mission
        if not ex.has_items:
            return "Auto: no mission"
        c = self.commander
        if c.armed and c.landed and ex.items[max(ex.current, 1)].command != 22:
            return "Auto: Missing Takeoff Cmd"
        return ""

    def mission_mode_active(self) -> bool:
        return self.commander.mode is CopterMode.AUTO

    def mission_current_streamed(self) -> bool:
        return self.config.ardupilot_stream_rate_hz > 0  # MISSION_CURRENT is in SRn_EXT_STAT

    def mission_start_command(self, t_s: float, p: tuple) -> CommandResult:
        """MAV_CMD_MISSION_START: mode AUTO (FAILED if it cannot be entered)."""
        out = self.commander.request_mode(t_s, CopterMode.AUTO)
        self.mode_changed()
        return CommandResult.ACCEPTED if out.accepted else CommandResult.FAILED

    def needs_position(self) -> bool:
        return self.commander.mode in (CopterMode.GUIDED, CopterMode.LOITER, CopterMode.RTL, CopterMode.AUTO)

    def position_lost_action(self) -> None:
        c = self.commander
        if c.request_mode(self.vehicle.t_s, CopterMode.LAND).accepted:  # the EKF failsafe lands
            c.failsafe = True
            self.event(Severity.CRITICAL, "EKF Failsafe: changed to LAND Mode")
            self.mode_changed()

    def fence_breach_action(self, reason: str) -> None:
        """FENCE_ACTION: 0 report, 1 RTL (else land), 2 land, 3 SmartRTL (RTL here), 4 brake (LOITER here)."""
        act, c = int(self.fence["FENCE_ACTION"]), self.commander
        self.event(Severity.CRITICAL, f"Fence Breached: {reason}")
        mode = {1: CopterMode.RTL, 2: CopterMode.LAND, 3: CopterMode.RTL, 4: CopterMode.LOITER}.get(act)
        if mode is None or c.mode is mode or c.mode is CopterMode.LAND:
            return
        if not c.request_mode(self.vehicle.t_s, mode).accepted and act == 1:
            c.request_mode(self.vehicle.t_s, CopterMode.LAND)
        c.failsafe = True
        self.mode_changed()

    def mode_changed(self) -> None:
        # a new GUIDED starts holding position, without a target; once per actual change (a
        # command may report the change after the personality acted on it: DO_REPOSITION)
        if self.commander.mode is not self._mode_seen:
            self._mode_seen = self.commander.mode
            self.guided.state = _G_HOLD

    def default_stream_rates_hz(self) -> dict[int, float]:
        """Each SRn_ group at ``ardupilot_stream_rate_hz`` on every link from boot."""
        hz = float(self.config.ardupilot_stream_rate_hz)
        return {mid: hz for group in _DATA_STREAMS.values() for mid in group}

    def data_stream_ids(self, stream_id: int) -> list[int] | None:
        """MAV_DATA_STREAM_ALL = 0: every group."""
        if stream_id == 0:
            return [mid for group in _DATA_STREAMS.values() for mid in group]
        group = _DATA_STREAMS.get(stream_id)
        return list(group) if group else None

    # ---- setpoints --------------------------------------------------------------------------
    def parse_attitude_target(self, m: Any) -> SetpointVerdict:
        """ArduCopter's handle_message_set_attitude_target: REJECTED (and GUIDED holds position) on
        THROTTLE_IGNORE, a non-unit q without ATTITUDE_IGNORE, or body rates only partly given;
        INVALID for non-finite values; else ACCEPTED with the target pending."""
        mask = m.type_mask
        reject = ""
        thrust = m.thrust
        roll = pitch = yaw = 0.0
        ff = None
        rate_mode = bool(mask & IGN_ATTITUDE)
        if mask & IGN_THRUST:
            reject = "throttle ignored"
        elif not math.isfinite(thrust):
            return SetpointVerdict.INVALID
        if not reject and not rate_mode:
            w, x, y, z = m.q
            if not finite(w, x, y, z):
                return SetpointVerdict.INVALID
            if abs(math.sqrt(w * w + x * x + y * y + z * z) - 1.0) > _Q_UNIT_TOL:
                reject = "attitude quaternion not unit length"
            else:
                roll, pitch, yaw = quaternion_to_euler(w, x, y, z)
        if not reject:
            rates = mask & IGN_ALL_RATES
            if rates == 0:
                ff = (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate)
                if not finite(*ff):
                    return SetpointVerdict.INVALID
            elif rates != IGN_ALL_RATES:
                reject = "body rates partly given"
        if reject:
            if self.commander.mode is CopterMode.GUIDED and self.guided.state != _G_HOLD:
                self.guided.state = _G_HOLD  # mode_guided.init(true): stop, hold position
            log.debug("SET_ATTITUDE_TARGET rejected: %s", reject)
            return SetpointVerdict.REJECTED
        g = self._pending
        g.roll, g.pitch, g.yaw, g.ff, g.rate_mode, g.type_mask = roll, pitch, yaw, ff, rate_mode, mask
        g.use_thrust = bool(self.guid_options & 8)
        t = clamp01(thrust)
        if g.use_thrust:  # real thrust, -1..1 on the wire; rotors cannot push down
            g.value = t
        else:  # climb-rate demand: 0.5 holds, 1 climbs at WPNAV_SPEED_UP, 0 sinks at WPNAV_SPEED_DN
            g.value = ((t - 0.5) * 2.0 * self.speed_up_m_s if t > 0.5
                       else -(0.5 - t) * 2.0 * self.speed_dn_m_s)
        return SetpointVerdict.ACCEPTED

    def parse_position_target_local(self, m: Any) -> SetpointVerdict:
        """SET_POSITION_TARGET_LOCAL_NED in GUIDED (position_target.ardupilot_local)."""
        if self.commander.mode is not CopterMode.GUIDED:
            return self._ignored_outside_guided()
        return self._position_verdict(pt.ardupilot_local(m, self.estimate()), m.type_mask)

    def parse_position_target_global(self, m: Any) -> SetpointVerdict:
        """SET_POSITION_TARGET_GLOBAL_INT in GUIDED (position_target.ardupilot_global)."""
        if self.commander.mode is not CopterMode.GUIDED:
            return self._ignored_outside_guided()
        cfg = self.config
        home = (cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m)
        return self._position_verdict(pt.ardupilot_global(m, home, self.estimate()), m.type_mask)

    def _ignored_outside_guided(self) -> SetpointVerdict:
        # ArduCopter leaves before reading anything: a setpoint (a lockstep period) that
        # accept_setpoint ignores, as SET_ATTITUDE_TARGET outside GUIDED
        self._pending.target = None
        return SetpointVerdict.ACCEPTED

    def _position_verdict(self, result: tuple, mask: int) -> SetpointVerdict:
        verdict, target, reason = result
        if verdict is not SetpointVerdict.ACCEPTED and self.guided.state != _G_HOLD:
            self.guided.state = _G_HOLD  # mode_guided.init(true): stop, hold position
        if verdict is not SetpointVerdict.ACCEPTED:
            self.warn_once(reason)
            return verdict
        self._pending.target, self._pending.type_mask = target, mask
        self._pending.state = _G_POS
        return verdict

    def accept_setpoint(self, est: "StateEstimate") -> bool:
        """Fly the pending target in GUIDED (restarting GUID_TIMEOUT); ignored in any other mode."""
        c = self.commander
        p = self._pending
        if c.mode is not CopterMode.GUIDED:
            p.state, p.target = _G_HOLD, None
            return False
        g = self.guided
        if p.state == _G_POS:  # a position / velocity / acceleration target
            p.state = _G_HOLD
            g.state, g.target, g.type_mask = _G_POS, p.target, p.type_mask
            c.note_setpoint(self.vehicle.t_s)
            return True
        g.state = _G_ANGLE
        g.roll, g.pitch, g.yaw, g.ff, g.rate_mode, g.type_mask = p.roll, p.pitch, p.yaw, p.ff, p.rate_mode, p.type_mask
        g.use_thrust, g.value = p.use_thrust, p.value
        c.note_setpoint(self.vehicle.t_s)
        if c.armed:
            self._guided_apply(est, False)
        return True

    # ---- one control period -------------------------------------------------------------------
    def command_vehicle(self, est: "StateEstimate") -> None:
        """One period of the ArduPilot personality: LOITER/LAND/RTL and GUIDED's position hold by
        the Autopilot, GUIDED's attitude target (or its timeout) by ``_guided_apply``; STABILIZE
        without a pilot idles the motors (throttle stick at zero)."""
        v, c = self.vehicle, self.commander
        armed = c.armed
        if v.armed != armed:
            v.armed = armed
        mode = c.mode
        g = self.guided
        self._advance_spool(armed, mode is CopterMode.GUIDED and g.state != _G_HOLD and g.value > 0.0)
        ap_mode = FlightMode.OFFBOARD  # the Autopilot idles and forgets its capture
        manual = self._manual_target(mode, est) if armed else None
        if armed:
            if manual is not None:
                pass  # ALT_HOLD, or LOITER with sticks: flown as an external target below
            elif mode is CopterMode.LOITER:
                ap_mode = FlightMode.HOLD
            elif mode is CopterMode.LAND:
                ap_mode = FlightMode.LAND
            elif mode is CopterMode.RTL:
                ap_mode = FlightMode.RTL
            elif mode is CopterMode.AUTO:
                ap_mode = self.fly_mission(est)  # the mission's item as a TAKEOFF/HOLD/LAND/RTL
            elif mode is CopterMode.GUIDED:
                if g.state == _G_ANGLE and c.guided_target_stale(v.t_s):
                    g.state = _G_TIMEOUT  # level, keep yaw, zero climb rate: hold altitude from here
                    g.hold_yaw = est.yaw_rad if math.isfinite(est.yaw_rad) else g.yaw
                    self._climb.reset(-est.z_m)
                    self.event(Severity.NOTICE, "Guided: no attitude target for GUID_TIMEOUT, levelling")
                if g.state == _G_POS:
                    self._guided_target_timeout(est, v.t_s)
                if g.state == _G_TAKEOFF:
                    if -est.z_m >= self.autopilot.takeoff_altitude_m - _TAKEOFF_DONE_M:
                        g.state = _G_HOLD  # complete: hold the take-off altitude (the Autopilot's HOLD after TAKEOFF)
                    else:
                        ap_mode = FlightMode.TAKEOFF
                if g.state == _G_HOLD:
                    ap_mode = FlightMode.HOLD
        else:
            g.state = _G_HOLD
            if mode is CopterMode.AUTO:
                self.fly_mission(est)  # disarmed: the mission stops (and restarts after a finished one)
        if mode is not CopterMode.AUTO and self._in_mission:
            self.leave_mission()
        flying_target = armed and mode is CopterMode.GUIDED and g.state == _G_POS
        want = g.target if flying_target else None
        if manual is not None:
            flying_target, want = True, manual
        ap = self.autopilot
        ap.targets_take_off = manual is not None  # GUIDED leaves the ground only by NAV_TAKEOFF
        if ap.target is not want:
            ap.set_target(want)
        out = ap.update(ap_mode, est, self.dt_s, armed=armed, landed=c.landed,
                        ground_contact=c.ground_contact, mass_kg=self.mass_kg,
                        accel_up_m_s2=-v.accel_ned[2])
        if not armed:
            self.thrust_cmd = 0.0
            return
        if ap_mode is not FlightMode.OFFBOARD or flying_target:
            out.apply(v)
            self.thrust_cmd = 0.0 if out.idle else out.thrust_norm
        elif mode is CopterMode.GUIDED:
            self._guided_apply(est, True)
        else:
            v.set_motors_idle()
            self.thrust_cmd = 0.0

    def _manual_target(self, mode: CopterMode, est: "StateEstimate") -> PositionTarget | None:
        """ALT_HOLD always flies the sticks (centred when none came: hold the altitude); LOITER
        flies them while MANUAL_CONTROL is fresh (RC_OVERRIDE_TIME, 3 s), else holds position."""
        fresh = self.vehicle.t_s - self.sticks.t_s <= _RC_OVERRIDE_S
        if mode is CopterMode.ALT_HOLD:
            return self.stick_target(True, est, None if fresh else Sticks())
        if mode is CopterMode.LOITER and fresh:
            return self.stick_target(False, est)
        return None

    def _guided_target_timeout(self, est: "StateEstimate", t_s: float) -> None:
        """GUID_TIMEOUT for velocity / acceleration targets (mode_guided.cpp: "stop" once no
        target came for that long): velocity zero with the heading held; positions stay."""
        g, t = self.guided, self.guided.target
        if t is None or t.x_m == t.x_m or not self.commander.guided_target_stale(t_s):
            return
        if t.vx_m_s == 0.0 and t.vy_m_s == 0.0 and t.vz_m_s == 0.0 and t.yaw_rad == t.yaw_rad:
            return  # already stopped
        yaw = est.yaw_rad if math.isfinite(est.yaw_rad) else self.autopilot.reference[3]
        g.target = PositionTarget(vx_m_s=0.0, vy_m_s=0.0, vz_m_s=0.0, yaw_rad=yaw)
        self.event(Severity.NOTICE, "Guided: no velocity target for GUID_TIMEOUT, stopping")

    # ArduCopter keeps the motors shut down for ARMING_DELAY_SEC after arming (config.h, motors.cpp:
    # ap.in_arming_delay; THROW mode aside): with MOT_SPOOL_TIME twice, ArduCopter SITL lifts off
    # 2.55-2.57 s after arming whatever thrust is commanded
    ARMING_DELAY_S = 2.0

    def _advance_spool(self, armed: bool, wants_thrust: bool) -> None:
        """AP_MotorsMulticopter's spool states (strict mode), one control period: shut down
        while disarmed and for ARMING_DELAY_S after arming; then arming spools to ground idle
        over MOT_SPOOL_TIME; on the ground a positive thrust spools on to THROTTLE_UNLIMITED over
        MOT_SPOOL_TIME; airborne stays unlimited; landed without thrust spools back down."""
        if not armed:
            self._spool = 0.0
            self._armed_for_s = 0.0
            return
        if self.strict and self._armed_for_s < self.ARMING_DELAY_S:
            self._armed_for_s += self.dt_s
            self._spool = 0.0
            return
        step = self.dt_s / self.spool_time_s
        if self._spool < 1.0:
            self._spool = min(1.0, self._spool + step)
        elif not self.commander.landed or wants_thrust:
            self._spool = min(2.0, self._spool + step) if self.commander.landed else 2.0
        else:
            self._spool = max(1.0, self._spool - step)

    def _guided_apply(self, est: "StateEstimate", tick: bool) -> None:
        """Fly GUIDED's attitude target (or the timeout's level hold). ``tick``: a control period
        (the climb-rate loop advances); False: a new target applied at once between periods."""
        v, c, g = self.vehicle, self.commander, self.guided
        if g.state == _G_TIMEOUT:
            roll = pitch = 0.0
            yaw, ff, rate_mode, use_thrust, value = g.hold_yaw, None, False, False, 0.0
        else:
            roll, pitch, yaw, ff = g.roll, g.pitch, g.yaw, g.ff
            rate_mode, use_thrust, value = g.rate_mode, g.use_thrust, g.value
        h = -est.z_m
        if c.landed and not value > 0.0:
            v.set_motors_idle()  # on the ground only a positive thrust / climb rate takes off
            self.thrust_cmd = 0.0
            self._climb.reset(h)
            return
        if self.strict and c.landed and self._spool < 2.0:
            # mode_guided.cpp angle_control_run: landed with a positive thrust -> zero throttle
            # while the motors spool to THROTTLE_UNLIMITED (MOT_SPOOL_TIME), then take-off
            v.set_motors_idle()
            self.thrust_cmd = 0.0
            self._climb.reset(h)
            return
        if use_thrust:
            thrust = value
            if self.angle_boost:  # AC_AttitudeControl_Multi::get_throttle_boosted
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
                                        self.mass_kg)
        else:
            thrust = self.thrust_cmd  # the loop's output of this period
        if rate_mode:
            p, q, r = ff if ff is not None else (0.0, 0.0, 0.0)
            v.set_rate_target(p, q, r, thrust)
        elif self.strict:
            # the vehicle's ArduPilotYaw shapes the yaw towards q with the body yaw rate as
            # feed-forward; a control period without a new target only updates the thrust (the
            # desired attitude restarts from q only when a message arrives)
            if tick and v.mode is CommandMode.ATTITUDE:
                v.set_collective_thrust(thrust)
            else:
                v.set_attitude_target(roll, pitch, yaw, thrust, ff[2] if ff is not None else 0.0)
        else:
            yr = v.attitude.yaw_rate_from_angle(yaw, v.body.euler_rad[2])
            if ff is not None:
                yr += ff[2]  # body yaw rate as feed-forward (ArduPilot input_quaternion)
            v.set_attitude_target(roll, pitch, yaw, thrust, yr)
        self.thrust_cmd = thrust

    def attitude_target(self, ms: int) -> Any:
        c, g = self.commander, self.guided
        if c.armed and c.mode is CopterMode.GUIDED and g.state not in (_G_HOLD, _G_POS, _G_TAKEOFF):
            yaw = g.hold_yaw if g.state == _G_TIMEOUT else g.yaw
            roll, pitch = (0.0, 0.0) if g.state == _G_TIMEOUT else (g.roll, g.pitch)
            return mavlink.MAVLink_attitude_target_message(ms, g.type_mask & 0xFF,
                                                           euler_to_quaternion(roll, pitch, yaw),
                                                           0.0, 0.0, 0.0, self.thrust_cmd)
        return super().attitude_target(ms)

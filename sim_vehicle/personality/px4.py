"""The PX4 personality (the default): a PX4 v1.15 quadrotor as MAVSDK and QGC see it.

- HEARTBEAT autopilot 12, base_mode CUSTOM_MODE_ENABLED | STABILIZE (+ GUIDED, + AUTO outside
  OFFBOARD, + SAFETY_ARMED), custom_mode = main << 16 | sub << 24 (:mod:`link.wire.modes`).
- DO_SET_MODE param2 main, param3 sub; OFFBOARD only while setpoints stream (the
  :class:`~sim_vehicle.personality.px4_commander.Commander`); NAV_TAKEOFF flies AUTO.TAKEOFF to
  param7 (m AMSL; NaN or lower than MIS_TAKEOFF_ALT above the vehicle: MIS_TAKEOFF_ALT, as PX4);
  DO_REPOSITION flies to the point and holds it in HOLD; DO_ORBIT flies ORBIT (POSCTL sub-mode 1)
  around its centre (sim_vehicle/orbit.py), also commanded on the ground (ORBIT prevents arming;
  armed, the circle above is a take-off), with ORBIT_EXECUTION_STATUS while it flies.
- SET_POSITION_TARGET_LOCAL_NED (LOCAL_NED, BODY_NED) and SET_POSITION_TARGET_GLOBAL_INT as PX4
  reads them (:mod:`sim_vehicle.personality.position_target`): proof of life like any setpoint,
  flown in OFFBOARD by the onboard position controller (the Autopilot TAKEOFF/LAND/RTL use;
  landed, it takes off once the target asks to go up); POSITION_TARGET_LOCAL_NED echoes its
  references.
- SET_ATTITUDE_TARGET by type_mask: attitude with yaw angle when the yaw-rate bit is set (MAVSDK's
  mask 7), attitude with body_yaw_rate when it is clear (our mask 3), body rates when the attitude
  bit is set; SET_ACTUATOR_CONTROL_TARGET group 0 (torques + thrust). Every valid setpoint is proof
  of life for OFFBOARD; it is flown only in OFFBOARD. A setpoint that ignores thrust (bit 64) is
  not a setpoint (PX4 PR #27627); a q that is not a rotation is unusable.
- Parameters bytewise; COM_OF_LOSS_T, COM_OBL_RC_ACT, COM_DISARM_*, MIS_TAKEOFF_ALT, MPC_LAND_SPEED,
  RTL_RETURN_ALT / RTL_DESCEND_ALT / RTL_LAND_DELAY / RTL_MIN_DIST / RTL_CONE_ANG (AUTO.RTL, also by
  MAV_CMD_NAV_RETURN_TO_LAUNCH), MPC_Z_V_AUTO_UP / MPC_Z_V_AUTO_DN (RTL's climb and descent) and
  MPC_LAND_ALT1 / MPC_LAND_ALT2 (LAND fast above ALT1, at MPC_LAND_SPEED below ALT2); with ``strict_attitude`` PX4's yaw tracking and yaw-rate loop and their MC_*
  parameters (px4_attitude.py); with ``strict_streams`` PX4's stream rates per link (px4_streams.py).
- MAV_CMD_PREFLIGHT_CALIBRATION: PX4's gyro, accelerometer, magnetometer and level calibrations with
  their STATUSTEXTs, over sim time, results in CAL_GYRO0_* / CAL_ACC0_* / CAL_MAG0_* /
  SENS_BOARD_X_OFF, Y_OFF (sim_vehicle/calibration.py; the emulator plays the person turning the
  vehicle: calibration_person.py); arming is denied while one runs.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING, Any

from link.transport import mavlink
from link.wire.frames import euler_to_quaternion, quaternion_to_euler
from sim_vehicle import streams
from sim_vehicle.autopilot import PositionTarget
from sim_vehicle.calibration import CALIBRATION_PARAM_DEFAULTS, Px4Calibration
from sim_vehicle.calibration_person import ImuSample
from sim_vehicle.geofence import FenceLimits
from sim_vehicle.gps import ned_to_geodetic
from sim_vehicle.mission_executor import ExecutorConfig
from sim_vehicle.orbit import Orbit, command_centre
from sim_vehicle.param_table import BYTEWISE, Apply, ParameterTable, ParamSpec, ParamType
from sim_vehicle.personality.base import (
    BASE_CAPABILITIES,
    IDENTITY_Q,
    IGN_ATTITUDE,
    IGN_PITCH_RATE,
    IGN_ROLL_RATE,
    IGN_THRUST,
    IGN_YAW_RATE,
    THRUST_BODY_SET,
    Personality,
    SetpointVerdict,
)
from sim_vehicle.personality.common import CommandResult, FlightMode, Severity, as_int, clamp01, finite
from sim_vehicle.personality import position_target as pt
from sim_vehicle.personality.px4_attitude import Px4Attitude
from sim_vehicle.personality.px4_commander import Commander, CommanderConfig

if TYPE_CHECKING:
    from controllers.types import StateEstimate
    from sim_vehicle.server_config import SimServerConfig
    from sim_vehicle.vehicle import SimVehicle

__all__ = ["Px4Personality", "OffboardSetpoint"]

_FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # "PX4 v1.15.0, official"


class OffboardSetpoint:
    """The latest valid offboard setpoint (kind: 'att_yaw', 'att_rate', 'rate', 'torque',
    'position'): a, b, c are roll, pitch, yaw (rad), body rates p, q, r (rad/s) or normalised
    torques; thrust 0..1; ``target`` the PositionTarget of a 'position' setpoint (flown by the
    Autopilot)."""

    __slots__ = ("kind", "a", "b", "c", "thrust", "yaw_rate", "type_mask", "target")

    def __init__(self) -> None:
        self.kind = ""
        self.a = self.b = self.c = self.thrust = 0.0
        self.yaw_rate: float | None = None
        self.type_mask = 0
        self.target = None


class Px4Personality(Personality):
    """PX4: see the module docstring. ``setpoint`` is the latest valid offboard setpoint."""

    name = "px4"
    mav_autopilot = mavlink.MAV_AUTOPILOT_PX4
    capabilities = BASE_CAPABILITIES | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    flight_sw_version = _FLIGHT_SW_VERSION
    param_encoding = BYTEWISE
    streams_unprompted = True
    flies_actuator_targets = True

    def __init__(self, config: "SimServerConfig", vehicle: "SimVehicle") -> None:
        super().__init__(config, vehicle)
        self.commander = Commander(CommanderConfig(
            offboard_loss_timeout_s=config.offboard_loss_timeout_s, takeoff_alt_m=config.takeoff_alt_m,
            offboard_loss_action=config.offboard_loss_action, px4_mode_after_disarm=config.px4_mode_after_disarm,
            hover_thrust_norm=self.hover_thrust_norm))
        # low battery (commander_params / battery_params: BAT_LOW_THR, BAT_CRIT_THR,
        # BAT_EMERGEN_THR as remaining fractions; COM_LOW_BAT_ACT 0 warn, 2 land at critical,
        # 3 RTL at critical and land at emergency)
        self.bat_thr = (0.15, 0.07, 0.05)
        self.low_bat_act = 0
        self.setpoint = OffboardSetpoint()
        self._sp_applied = False
        # strict attitude: PX4's yaw tracking and yaw-rate loop (px4_attitude.py); else the
        # emulator's own convention (body yaw rate tracked, yaw_tracking.BodyRateYaw)
        self.attitude = Px4Attitude(vehicle) if config.strict_attitude else None
        # geofence (geofence_params.c): GF_ACTION 0 none, 1 warning, 2 Hold, 3 Return, 4 Terminate,
        # 5 Land; GF_MAX_HOR_DIST / GF_MAX_VER_DIST m (0 = off)
        self.gf_action, self.gf_max_hor_m, self.gf_max_ver_m = 2, 0.0, 0.0
        self.reload_limits()
        self.orbit = Orbit()  # MAV_CMD_DO_ORBIT's circle (ORBIT mode)
        self.calibration = Px4Calibration()  # MAV_CMD_PREFLIGHT_CALIBRATION's worker
        self._table: ParameterTable | None = None  # where the calibrations write (bind_parameters)

    # ---- parameters -----------------------------------------------------------------------
    def parameter_specs(self, sim_specs: list[ParamSpec]) -> list[ParamSpec]:
        a, R, I = self.autopilot.config, ParamType.REAL32, ParamType.INT32
        rtl = [  # PX4's RTL parameters, ranges and defaults (rtl_params.c, v1.15)
            ParamSpec("RTL_RETURN_ALT", R, a.rtl_return_alt_m, 0.0, 150.0,
                      "m", "RTL: return altitude above home (reduced near home by RTL_CONE_ANG)"),
            ParamSpec("RTL_DESCEND_ALT", R, a.rtl_descend_alt_m, 2.0, 100.0, "m",
                      "RTL: descend to this altitude above home, then RTL_LAND_DELAY, then land"),
            ParamSpec("RTL_LAND_DELAY", R, a.rtl_land_delay_s, -1.0, 300.0, "s",
                      "RTL: hover this long at RTL_DESCEND_ALT before landing (-1: never land)"),
            ParamSpec("RTL_MIN_DIST", R, a.rtl_min_dist_m, 0.5, 100.0, "m",
                      "RTL: within this distance of home the return altitude follows the cone"),
            ParamSpec("RTL_CONE_ANG", I, int(a.rtl_cone_deg), 0, 90, "deg",
                      "RTL: half angle of the return-altitude cone above home (0: no cone)",
                      choices=(0, 25, 45, 65, 80, 90)),
            # the auto modes' vertical speeds and land profile (mc_pos_control_params.c, v1.15)
            ParamSpec("MPC_Z_V_AUTO_UP", R, a.rtl_climb_speed_m_s, 0.5, 8.0, "m/s",
                      "Auto: climb speed (RTL's climb to the return altitude)"),
            ParamSpec("MPC_Z_V_AUTO_DN", R, a.rtl_descend_speed_m_s, 0.5, 4.0, "m/s",
                      "Auto: descent speed (RTL's descent; LAND above MPC_LAND_ALT1)"),
            ParamSpec("MPC_LAND_ALT1", R, a.land_alt1_m, 0.0, 122.0, "m",
                      "LAND: above this altitude descend at MPC_Z_V_AUTO_DN"),
            ParamSpec("MPC_LAND_ALT2", R, a.land_alt2_m, 0.0, 122.0, "m",
                      "LAND: below this altitude descend at MPC_LAND_SPEED"),
        ]
        bp = self.battery.params
        bat = [
            ParamSpec("BAT1_N_CELLS", I, bp.cells, bp.cells, bp.cells, "", "Battery: cells in series", Apply.READ_ONLY),
            ParamSpec("BAT1_CAPACITY", R, bp.capacity_mah, bp.capacity_mah, bp.capacity_mah, "mAh",
                      "Battery: capacity", Apply.READ_ONLY),
            ParamSpec("BAT_LOW_THR", R, self.bat_thr[0], 0.12, 0.5, "", "Low battery warning (remaining fraction)"),
            ParamSpec("BAT_CRIT_THR", R, self.bat_thr[1], 0.05, 0.5, "", "Critical battery (remaining fraction)"),
            ParamSpec("BAT_EMERGEN_THR", R, self.bat_thr[2], 0.03, 0.5, "", "Emergency battery (remaining fraction)"),
            ParamSpec("COM_LOW_BAT_ACT", I, self.low_bat_act, 0, 3, "",
                      "Low-battery action: 0 warning, 2 land at critical, 3 RTL at critical and land at emergency",
                      choices=(0, 2, 3)),
        ]
        mis = [  # navigator / geofence / commander (v1.15 defaults)
            ParamSpec("NAV_ACC_RAD", R, a.nav_acc_rad_m, 0.05, 200.0, "m",
                      "Mission: waypoint acceptance radius (a waypoint's param2 > 0 replaces it)"),
            ParamSpec("GF_ACTION", I, self.gf_action, 0, 5, "",
                      "Geofence breach: 0 none, 1 warning, 2 Hold, 3 Return, 4 Terminate, 5 Land"),
            ParamSpec("GF_MAX_HOR_DIST", R, self.gf_max_hor_m, 0.0, 10000.0, "m",
                      "Geofence: max horizontal distance from home (0: off)"),
            ParamSpec("GF_MAX_VER_DIST", R, self.gf_max_ver_m, 0.0, 10000.0, "m",
                      "Geofence: max altitude above home (0: off)"),
            ParamSpec("SYS_FAILURE_EN", I, 0, 0, 1, "", "Allow MAV_CMD_INJECT_FAILURE (1: enabled)"),
            ParamSpec("CA_FAILURE_MODE", I, 0, 0, 1, "", "Allow motor failures to be injected (1: yes)"),
            # the stick modes (POSCTL / ALTCTL), Mambo-sized defaults (PX4's are a 2 kg quad's)
            ParamSpec("MPC_VEL_MANUAL", R, a.target_xy_speed_m_s, 0.5, 20.0, "m/s", "POSCTL: full-stick speed"),
            ParamSpec("MPC_MAN_TILT_MAX", R, round(math.degrees(a.max_tilt_rad), 3), 1.0, 85.0, "deg",
                      "ALTCTL: full-stick tilt"),
            ParamSpec("MPC_MAN_Y_MAX", R, 150.0, 1.0, 400.0, "deg/s", "POSCTL / ALTCTL: full-stick yaw rate"),
            ParamSpec("COM_RC_LOSS_T", R, self.commander.config.rc_loss_timeout_s, 0.1, 35.0, "s",
                      "Manual control loss: POSCTL / ALTCTL return after this long without sticks"),
            # ORBIT (flight_task_orbit_params.c)
            ParamSpec("MC_ORBIT_RAD_MAX", R, self.orbit.radius_max_m, 1.0, 10000.0, "m",
                      "Orbit: largest radius DO_ORBIT accepts"),
            ParamSpec("MC_ORBIT_YAW_MOD", I, self.orbit.default_yaw, 0, 4, "",
                      "Orbit: yaw behaviour when DO_ORBIT gives none (0 front to centre, 1 initial heading, "
                      "2 uncontrolled, 3 tangent, 4 RC)"),
        ]
        cal = [ParamSpec(name, I if isinstance(v, int) else R, v, -2**31 if isinstance(v, int) else -1e6,
                         2**31 - 1 if isinstance(v, int) else 1e6, "deg" if name.startswith("SENS_BOARD") else "",
                         "Calibration result (written by MAV_CMD_PREFLIGHT_CALIBRATION, not applied)")
               for name, v in CALIBRATION_PARAM_DEFAULTS.items()]
        return sim_specs + rtl + bat + mis + cal + (self.attitude.specs() if self.attitude is not None else [])

    def bind_parameters(self, table: ParameterTable) -> None:
        self._table = table
        if self.attitude is not None:
            self.attitude.bind(table)
        setter = self.commander_setter
        table.bind("COM_OF_LOSS_T", setter(offboard_loss_timeout_s=float))
        table.bind("COM_OBL_RC_ACT", setter(offboard_loss_action=int))
        table.bind("COM_DISARM_LAND", setter(disarm_land_s=float))
        table.bind("COM_DISARM_PRFLT", setter(disarm_preflight_s=float))
        table.bind("MIS_TAKEOFF_ALT", self._set_takeoff_alt)
        table.bind("MPC_LAND_SPEED", self.set_land_speed)
        for k, name in enumerate(("BAT_LOW_THR", "BAT_CRIT_THR", "BAT_EMERGEN_THR")):
            table.bind(name, lambda v, k=k: self._set_bat_thr(k, float(v)))
        table.bind("COM_LOW_BAT_ACT", lambda v: setattr(self, "low_bat_act", int(v)))
        table.bind("NAV_ACC_RAD", lambda v: (self.autopilot.set_config(
            replace(self.autopilot.config, nav_acc_rad_m=float(v))), self.reload_limits()))
        for name, attr, conv in (("GF_ACTION", "gf_action", int), ("GF_MAX_HOR_DIST", "gf_max_hor_m", float),
                                 ("GF_MAX_VER_DIST", "gf_max_ver_m", float)):
            table.bind(name, lambda v, attr=attr, conv=conv: (setattr(self, attr, conv(v)), self.reload_limits()))
        table.bind("SYS_FAILURE_EN", lambda v: setattr(self.failures, "enabled", bool(int(v))))
        table.bind("CA_FAILURE_MODE", lambda v: setattr(self.failures, "motor_failures_allowed", bool(int(v))))
        table.bind("MPC_VEL_MANUAL", lambda v: self.set_stick_config(max_xy_speed_m_s=float(v)))
        table.bind("MPC_MAN_TILT_MAX", lambda v: self.set_stick_config(max_tilt_rad=math.radians(v)))
        table.bind("MPC_MAN_Y_MAX", lambda v: self.set_stick_config(max_yaw_rate_rad_s=math.radians(v)))
        table.bind("COM_RC_LOSS_T", self.commander_setter(rc_loss_timeout_s=float))
        table.bind("MC_ORBIT_RAD_MAX", lambda v: setattr(self.orbit, "radius_max_m", float(v)))
        table.bind("MC_ORBIT_YAW_MOD", lambda v: setattr(self.orbit, "default_yaw", int(v)))
        for name, fld in (("RTL_RETURN_ALT", "rtl_return_alt_m"), ("RTL_DESCEND_ALT", "rtl_descend_alt_m"),
                          ("RTL_LAND_DELAY", "rtl_land_delay_s"), ("RTL_MIN_DIST", "rtl_min_dist_m"),
                          ("MPC_Z_V_AUTO_UP", "rtl_climb_speed_m_s"), ("MPC_Z_V_AUTO_DN", "rtl_descend_speed_m_s"),
                          ("MPC_LAND_ALT1", "land_alt1_m"), ("MPC_LAND_ALT2", "land_alt2_m")):
            table.bind(name, lambda v, fld=fld: self.autopilot.set_config(
                replace(self.autopilot.config, **{fld: float(v)})))
        # PX4 constrains the half angle to [1, 89] deg: 0 acts as 1 deg, a cone so narrow that the
        # vehicle climbs to (almost) the full return altitude anywhere past NAV_ACC_RAD
        table.bind("RTL_CONE_ANG", lambda v: self.autopilot.set_config(
            replace(self.autopilot.config, rtl_cone_deg=max(float(v), 1.0))))

    def _set_bat_thr(self, k: int, value: float) -> None:
        thr = list(self.bat_thr)
        thr[k] = value
        if not thr[0] > thr[1] > thr[2]:
            raise ValueError("needs BAT_LOW_THR > BAT_CRIT_THR > BAT_EMERGEN_THR")
        self.bat_thr = tuple(thr)

    def battery_failsafe(self, t_s: float) -> None:
        """PX4's battery levels from the remaining charge: a warning when the level rises, and
        COM_LOW_BAT_ACT's action (taken only armed in the air, not deferred here)."""
        r = self.battery.remaining
        low, crit, emerg = self.bat_thr
        level = 3 if r <= emerg else (2 if r <= crit else (1 if r <= low else 0))
        if level > self.battery_level:
            pct = round(r * 100.0)
            if level == 1:
                self.event(Severity.WARNING, f"Low battery level ({pct} %), return advised")
            elif level == 2:
                self.event(Severity.CRITICAL, f"Critical battery level ({pct} %), land now")
            else:
                self.event(Severity.EMERGENCY, f"Emergency battery level ({pct} %), land immediately")
            act, c = self.low_bat_act, self.commander
            if level >= 2 and (act == 2 or (act == 3 and level == 3)):
                c.enter_failsafe(t_s, FlightMode.LAND, "Failsafe: battery, landing")
            elif level == 2 and act == 3:
                c.enter_failsafe(t_s, FlightMode.RTL, "Failsafe: battery, returning")
        self.battery_level = level

    def _set_takeoff_alt(self, alt_m: float) -> None:
        self.commander.set_config(replace(self.commander.config, takeoff_alt_m=alt_m))
        self.autopilot.set_config(replace(self.autopilot.config, takeoff_alt_m=alt_m))
        self.reload_limits()

    # ---- missions, geofence, failures (mission_support.py) ------------------------------------
    def executor_config(self) -> ExecutorConfig:
        """PX4's navigator: NAV_ACC_RAD (a waypoint's param2 > 0 replaces it), NAV_MC_ALT_RAD
        0.8 m, the implicit take-off to MIS_TAKEOFF_ALT, an RTL item switches to AUTO.RTL."""
        c = self.commander.config
        return ExecutorConfig(acceptance_radius_m=self.autopilot.config.nav_acc_rad_m, item_radius=True,
                              alt_radius_m=0.8, takeoff_tol_m=c.takeoff_tolerance_m,
                              implicit_takeoff_m=c.takeoff_alt_m, first_seq=0, rtl_switches_mode=True)

    def fence_limits(self) -> FenceLimits:
        return FenceLimits(max_hor_m=self.gf_max_hor_m, max_ver_m=self.gf_max_ver_m, any_inclusion=True)

    def mission_mode_active(self) -> bool:
        return self.commander.mode is FlightMode.MISSION

    def critical_battery_fraction(self) -> float:
        return self.bat_thr[1]  # BAT_CRIT_THR: an injected "battery wrong" reads just below it

    def mission_available_changed(self) -> None:
        self.commander.mission_available = self.missions.count(0) > 0

    def mission_start_command(self, t_s: float, p: tuple) -> CommandResult:
        """MAV_CMD_MISSION_START: AUTO.MISSION (param1, if a valid item, the first one flown)."""
        first = as_int(p[0]) if math.isfinite(p[0]) else None
        if first is not None and 0 <= first < self.missions.count(0):
            self.set_mission_current(first)
        out = self.commander.request_mode(t_s, FlightMode.MISSION)
        return out.result

    def mission_mode_request(self, mode: FlightMode) -> None:
        self.commander.request_mode(self.vehicle.t_s, mode)

    def needs_position(self) -> bool:
        return self.commander.mode in (FlightMode.HOLD, FlightMode.MISSION, FlightMode.RTL, FlightMode.TAKEOFF,
                                       FlightMode.ORBIT)

    def position_lost_action(self) -> None:
        self.commander.enter_failsafe(self.vehicle.t_s, FlightMode.LAND, "Failsafe: no global position, landing")

    def fence_breach_action(self, reason: str) -> None:
        """GF_ACTION: 1 warns, 2 Hold, 3 Return, 4 Terminate (motors off), 5 Land."""
        act, c, t = self.gf_action, self.commander, self.vehicle.t_s
        if act == 0:
            return
        if act == 4:
            self.event(Severity.CRITICAL, f"Geofence breached ({reason}): terminating")
            c.request_arm(t, False, force=True)
            self.sync_armed()
            return
        mode = {2: FlightMode.HOLD, 3: FlightMode.RTL, 5: FlightMode.LAND}.get(act)
        what = {2: "holding", 3: "returning", 5: "landing"}.get(act, "warning only")
        if mode is None or not c.enter_failsafe(t, mode, f"Geofence breached ({reason}), {what}"):
            self.event(Severity.CRITICAL, f"Geofence breached ({reason})")

    # ---- heartbeat and modes ----------------------------------------------------------------
    def heartbeat(self) -> Any:
        c = self.commander
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if c.mode is FlightMode.OFFBOARD:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        elif c.mode in (FlightMode.POSCTL, FlightMode.ALTCTL, FlightMode.ORBIT):
            # PX4 get_mavlink_mode_state: manual input; POSCTL and ORBIT also position-guided
            base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            if c.mode is not FlightMode.ALTCTL:
                base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        else:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        if c.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, c.custom_mode, int(c.mav_state), 3)

    def set_mode_command(self, p: tuple, t_s: float) -> CommandResult:
        """DO_SET_MODE: param2 main, param3 sub (PX4 ignores param1's flags)."""
        if as_int(p[1]) is None:
            return CommandResult.DENIED
        out = self.commander.request_mode(t_s, FlightMode.from_main_sub(p[1], p[2]))
        if self.commander.takeoff_target_m is None:
            self.autopilot.set_takeoff_altitude(None)  # a TAKEOFF by set-mode: MIS_TAKEOFF_ALT
        return out.result

    def offboard_mode_active(self) -> bool:
        return self.commander.mode is FlightMode.OFFBOARD

    def takeoff_command(self, t_s: float, p: tuple = (math.nan,) * 7) -> CommandResult:
        """MAV_CMD_NAV_TAKEOFF: AUTO.TAKEOFF to param7 (m AMSL, as PX4's navigator takes it:
        Takeoff::set_takeoff_position) but at least MIS_TAKEOFF_ALT above where the vehicle is
        ("Using minimum takeoff altitude", CRITICAL when param7 is more than 0.1 m lower, INFO
        when NaN) and never below it ("Already higher than takeoff altitude"). param5/6
        (lat/lon) are not flown: the climb is vertical."""
        h = -self.estimate().z_m
        h = h if math.isfinite(h) else 0.0
        c = self.commander
        low = h + c.config.takeoff_alt_m
        alt = p[6] - self.config.home_alt_m if math.isfinite(p[6]) else math.nan
        if not math.isfinite(alt) or alt < low:
            if not math.isfinite(alt) or alt < low - 0.1:
                text = f"Using minimum takeoff altitude: {c.config.takeoff_alt_m:.2f} m"
                self.event(Severity.INFO if not math.isfinite(alt) else Severity.CRITICAL, text)
            alt = low
        if alt < h:
            alt = h
            self.event(Severity.CRITICAL, "Already higher than takeoff altitude")
        out = c.request_takeoff(t_s, alt)
        if out.accepted:
            self.autopilot.set_takeoff_altitude(alt)
        return out.result

    def reposition_command(self, t_s: float, p: tuple, frame: int | None) -> CommandResult:
        """MAV_CMD_DO_REPOSITION (MAVSDK goto_location): fly to p5/p6/p7 (lat, lon; NaN stays)
        and hold there, yaw p4 (NaN keeps the heading), in HOLD: param2 bit 0
        (MAV_DO_REPOSITION_FLAGS_CHANGE_MODE) switches to HOLD first, otherwise the vehicle must
        be in HOLD already. Armed in the air only (DENIED otherwise); ground speed p1 not flown."""
        c = self.commander
        flags = as_int(p[1]) if math.isfinite(p[1]) else 0
        if not c.armed or c.landed or flags is None:
            return CommandResult.DENIED
        if c.mode is not FlightMode.HOLD and not flags & 1:
            return CommandResult.DENIED
        h = -self.estimate().z_m
        point = self.reposition_point(p, frame, h)
        if point is None:
            return CommandResult.DENIED
        yaw = p[3] if math.isfinite(p[3]) else self.autopilot.reference[3]
        if c.mode is not FlightMode.HOLD and not c.request_mode(t_s, FlightMode.HOLD).accepted:
            return CommandResult.TEMPORARILY_REJECTED
        self.autopilot.set_hold_target(PositionTarget(x_m=point[0], y_m=point[1], z_m=point[2], yaw_rad=yaw))
        return CommandResult.ACCEPTED

    def orbit_command(self, t_s: float, p: tuple, frame: int | None) -> CommandResult:
        """MAV_CMD_DO_ORBIT (MAVSDK do_orbit; sim_vehicle/orbit.py): ORBIT mode around p5/p6
        (lat, lon; NaN or COMMAND_INT's INT32_MAX keep the centre: where the vehicle is for a new
        orbit) at p7 m AMSL (the frame is not read, as PX4's FlightTaskOrbit; NaN keeps the
        altitude), radius p1 (sign: direction), speed p2, yaw behaviour p3. On the ground too,
        as PX4's Commander (the mode's requirements are a position, not flight): disarmed,
        ORBIT then refuses arming; armed, an orbit above the vehicle takes off. A radius outside
        [1 m, MC_ORBIT_RAD_MAX]: DENIED ("Orbit radius limit exceeded"), nothing changes."""
        c, est, cfg, orbit = self.commander, self.estimate(), self.config, self.orbit
        where = command_centre(p, frame, (cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m))
        if where is None:
            return CommandResult.DENIED
        if not orbit.radius_ok(p[0], c.mode is FlightMode.ORBIT):
            self.event(Severity.CRITICAL, "Orbit radius limit exceeded")
            return CommandResult.DENIED
        if c.mode is not FlightMode.ORBIT:
            if not c.request_mode(t_s, FlightMode.ORBIT).accepted:
                return CommandResult.TEMPORARILY_REJECTED
            orbit.activate(est.x_m, est.y_m, -est.z_m, est.yaw_rad)
        orbit.command(p[0], p[1], p[2], where[0], where[1], est.yaw_rad)
        return CommandResult.ACCEPTED

    def orbit_execution_status(self, t_s: float) -> Any:
        """ORBIT_EXECUTION_STATUS while ORBIT flies (PX4's FlightTaskOrbit publishes orbit_status
        only then, so the stream is silent otherwise): the radius signed by the direction (> 0
        clockwise), frame 0 (MAV_FRAME_GLOBAL), the centre's latitude/longitude (degE7) and the
        altitude (m AMSL) of the position setpoint the controller tracks (the vehicle's when it has
        none), time_usec since boot."""
        c = self.commander
        if c.mode is not FlightMode.ORBIT or not c.armed:
            return None
        cfg, orbit = self.config, self.orbit
        lat, lon, _ = ned_to_geodetic(orbit.cx, orbit.cy, 0.0, cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m)
        h = self.autopilot.reference[2]
        if not math.isfinite(h):
            h = -self.estimate().z_m
        return mavlink.MAVLink_orbit_execution_status_message(
            int(t_s * 1e6), math.copysign(orbit.r, orbit.v), 0, int(round(lat * 1e7)), int(round(lon * 1e7)),
            cfg.home_alt_m + h)

    def rtl_command(self, t_s: float) -> CommandResult:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH: AUTO.RTL."""
        return self.commander.request_mode(t_s, FlightMode.RTL).result

    def calibration_command(self, t_s: float, p: tuple) -> CommandResult:
        """MAV_CMD_PREFLIGHT_CALIBRATION (sim_vehicle/calibration.py)."""
        result = self.calibration.command(t_s, p, self.commander.armed)
        self._calibration_outputs()
        return result

    def step(self, est: "StateEstimate") -> None:
        """The control period, then the running calibration's IMU sample."""
        super().step(est)
        if self.calibration.busy:
            accel, mag = streams.imu_body(est, self.vehicle.accel_ned, self.config.vehicle.gravity_m_s2)
            self.calibration.step(ImuSample(self.vehicle.t_s, (est.p_rad_s, est.q_rad_s, est.r_rad_s), accel, mag,
                                            est.roll_rad, est.pitch_rad))
            self._calibration_outputs()

    def _calibration_outputs(self) -> None:
        """The calibration's texts as events, its results into the parameter table."""
        cal = self.calibration
        for severity, text in cal.events:
            self.event(severity, text)
        cal.events.clear()
        for name, value in cal.pop_results().items():
            if self._table is not None:
                self._table.update_internal(name, value)
        self.commander.calibrating = cal.busy

    def set_mode_message(self, base_mode: int, custom_mode: int, t_s: float) -> None:
        mode = FlightMode.from_custom_mode(custom_mode) if base_mode & 1 else None
        self.commander.request_mode(t_s, mode)

    # ---- setpoints --------------------------------------------------------------------------
    def parse_attitude_target(self, m: Any) -> SetpointVerdict:
        """Decode into ``setpoint``; INVALID (``setpoint`` untouched) if unusable."""
        mask = m.type_mask
        if mask & IGN_THRUST:
            return SetpointVerdict.INVALID  # a setpoint without thrust is no setpoint (and no proof of life)
        thrust = m.thrust
        if mask & THRUST_BODY_SET:
            tb = getattr(m, "thrust_body", None)
            if tb is not None:
                thrust = -tb[2]
        if not math.isfinite(thrust):
            return SetpointVerdict.INVALID
        sp = self.setpoint
        if not mask & IGN_ATTITUDE:
            w, x, y, z = m.q
            if not finite(w, x, y, z):
                return SetpointVerdict.INVALID
            n = math.sqrt(w * w + x * x + y * y + z * z)
            if not 0.9 < n < 1.1:
                return SetpointVerdict.INVALID  # not a rotation (e.g. MAVSDK's q = 0 of a rate setpoint without bit 128)
            roll, pitch, yaw = quaternion_to_euler(w / n, x / n, y / n, z / n)
            if mask & IGN_YAW_RATE:
                kind, yr = "att_yaw", None
            else:
                yr = m.body_yaw_rate
                if not math.isfinite(yr):
                    return SetpointVerdict.INVALID
                kind = "att_rate"
            sp.kind, sp.a, sp.b, sp.c, sp.yaw_rate = kind, roll, pitch, yaw, yr
        else:
            if mask & (IGN_ROLL_RATE | IGN_PITCH_RATE):
                return SetpointVerdict.INVALID  # neither attitude nor roll/pitch rates: nothing to fly
            p, q = m.body_roll_rate, m.body_pitch_rate
            r = 0.0 if mask & IGN_YAW_RATE else m.body_yaw_rate
            if not finite(p, q, r):
                return SetpointVerdict.INVALID
            sp.kind, sp.a, sp.b, sp.c, sp.yaw_rate = "rate", p, q, r, None
        sp.thrust = clamp01(thrust)
        sp.type_mask = mask
        return SetpointVerdict.ACCEPTED

    def parse_actuator_target(self, m: Any) -> SetpointVerdict:
        """Group 0: controls[0..3] = roll, pitch, yaw torque (-1..1), thrust (0..1)."""
        if m.group_mlx != 0:
            return SetpointVerdict.INVALID
        c = m.controls
        a, b, y, t = c[0], c[1], c[2], c[3]
        if not finite(a, b, y, t):
            return SetpointVerdict.INVALID
        sp = self.setpoint
        sp.kind, sp.a, sp.b, sp.c, sp.yaw_rate = "torque", a, b, y, None
        sp.thrust = clamp01(t)
        sp.type_mask = 0
        return SetpointVerdict.ACCEPTED

    def parse_position_target_local(self, m: Any) -> SetpointVerdict:
        """SET_POSITION_TARGET_LOCAL_NED (position_target.px4_local; BODY_NED by the measured heading)."""
        return self._position_verdict(pt.px4_local(m, self.estimate().yaw_rad), m.type_mask)

    def parse_position_target_global(self, m: Any) -> SetpointVerdict:
        """SET_POSITION_TARGET_GLOBAL_INT around the home the GPS reports (position_target.px4_global)."""
        cfg = self.config
        return self._position_verdict(pt.px4_global(m, (cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m)),
                                      m.type_mask)

    def _position_verdict(self, result: tuple, mask: int) -> SetpointVerdict:
        verdict, target, reason = result
        if verdict is not SetpointVerdict.ACCEPTED:
            self.warn_once(reason)
            return verdict
        sp = self.setpoint
        sp.kind, sp.target, sp.type_mask, sp.yaw_rate = "position", target, mask, None
        return verdict

    def accept_setpoint(self, est: "StateEstimate") -> bool:
        """Proof of life in any mode (PX4 publishes offboard_control_mode for every message);
        flown at once in OFFBOARD when armed."""
        c = self.commander
        c.note_setpoint(self.vehicle.t_s)
        self._sp_applied = False
        if c.mode is FlightMode.OFFBOARD and c.armed:
            self._apply_setpoint()
            if self.setpoint.kind != "position":  # a position target's thrust is the Autopilot's
                self.thrust_cmd = self.setpoint.thrust
        return True

    def _apply_setpoint(self) -> None:
        sp, v = self.setpoint, self.vehicle
        k = sp.kind
        if k == "att_yaw":
            v.set_attitude_target(sp.a, sp.b, sp.c, sp.thrust, None)
        elif k == "att_rate":
            v.set_attitude_target(sp.a, sp.b, sp.c, sp.thrust, sp.yaw_rate)
        elif k == "rate":
            v.set_rate_target(sp.a, sp.b, sp.c, sp.thrust)
        elif k == "torque":
            v.set_torque_target(sp.a, sp.b, sp.c, sp.thrust)
        # the Autopilot flies a position target (from the next period on); any other kind
        # leaves it idle in OFFBOARD
        self.autopilot.set_target(sp.target if k == "position" else None)
        self._sp_applied = True

    def sync_armed(self) -> None:
        v, c = self.vehicle, self.commander
        if v.armed != c.armed:
            v.armed = c.armed
            self._sp_applied = False
            if c.armed and c.mode is FlightMode.OFFBOARD and self.setpoint.kind:
                self._apply_setpoint()
                if self.setpoint.kind != "position":
                    self.thrust_cmd = self.setpoint.thrust

    # ---- one control period -------------------------------------------------------------------
    def command_vehicle(self, est: "StateEstimate") -> None:
        """OFFBOARD flies the setpoint; every other mode the Autopilot (TAKEOFF/HOLD/LAND)."""
        v, c = self.vehicle, self.commander
        armed = c.armed
        if v.armed != armed:
            v.armed = armed
            self._sp_applied = False
        mode = c.mode
        sp = self.setpoint
        if mode is FlightMode.OFFBOARD and armed and sp.kind and not self._sp_applied:
            self._apply_setpoint()  # before the Autopilot runs: it may fly the setpoint
        ap_mode = mode
        if mode is FlightMode.MISSION:
            ap_mode = self.fly_mission(est)  # the mission's item as a TAKEOFF/HOLD/LAND/RTL
        elif self._in_mission:
            self.leave_mission()
        if mode is FlightMode.POSCTL or mode is FlightMode.ALTCTL:
            # the sticks as a velocity (ALTCTL: tilt) target, flown as an external target
            self.autopilot.set_target(self.stick_target(mode is FlightMode.ALTCTL, est))
            ap_mode = FlightMode.OFFBOARD
        elif mode is FlightMode.ORBIT:
            self.autopilot.set_target(self.orbit.target(est.x_m, est.y_m, -est.z_m))
            ap_mode = FlightMode.OFFBOARD
        out = self.autopilot.update(ap_mode, est, self.dt_s, armed=armed, landed=c.landed,
                                    ground_contact=c.ground_contact, mass_kg=self.mass_kg,
                                    accel_up_m_s2=-v.accel_ned[2])
        if mode is FlightMode.OFFBOARD and sp.kind == "position":
            if armed:
                out.apply(v)
            self.thrust_cmd = 0.0 if out.idle or not armed else out.thrust_norm
        elif mode is FlightMode.OFFBOARD:
            if armed and self.setpoint.kind:
                if not self._sp_applied:
                    self._apply_setpoint()
                self.thrust_cmd = self.setpoint.thrust
            else:
                self.thrust_cmd = 0.0
        else:
            self._sp_applied = False
            if armed:
                out.apply(v)
            self.thrust_cmd = 0.0 if out.idle else out.thrust_norm

    def attitude_target(self, ms: int) -> Any:
        c, sp = self.commander, self.setpoint
        if c.mode is FlightMode.OFFBOARD and sp.kind and sp.kind != "position" and c.armed:
            if sp.kind in ("att_yaw", "att_rate"):
                q = euler_to_quaternion(sp.a, sp.b, sp.c)
                yr = sp.yaw_rate if sp.yaw_rate is not None else 0.0
                return mavlink.MAVLink_attitude_target_message(ms, sp.type_mask & 0xFF, q, 0.0, 0.0, yr, sp.thrust)
            if sp.kind == "rate":
                return mavlink.MAVLink_attitude_target_message(ms, IGN_ATTITUDE, IDENTITY_Q,
                                                               sp.a, sp.b, sp.c, sp.thrust)
            return mavlink.MAVLink_attitude_target_message(ms, IGN_ATTITUDE | 7, IDENTITY_Q,
                                                           0.0, 0.0, 0.0, sp.thrust)
        return super().attitude_target(ms)

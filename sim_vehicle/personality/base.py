"""What a personality is: the autopilot the emulator imitates, as one object that answers
everything that differs between autopilots (its HEARTBEAT, its modes and the commands that change
them, how it reads offboard setpoints and flies them, its parameters and their encoding, which
streams it sends unprompted). :class:`~sim_vehicle.mavlink_server.SimServer` keeps the I/O (links,
clock, parsing, the parameter and command protocols) and asks the personality; it never tests
which autopilot it is.

A personality owns its commander (arming, modes, land detector: ``commander``), drives the
vehicle's onboard controllers each control period (``step``) and keeps ``thrust_cmd``, the
normalised collective thrust it commanded last (the land detector's "low thrust" input).
"""

from __future__ import annotations

import abc
import enum
import math
from dataclasses import replace
from typing import TYPE_CHECKING, Any, Callable

from link.transport import mavlink
from link.wire.frames import euler_to_quaternion
from sim_vehicle.autopilot import Autopilot, AutopilotConfig
from sim_vehicle.battery import Battery
from sim_vehicle.gps import geodetic_to_ned
from sim_vehicle.param_table import ParameterTable, ParamSpec
from sim_vehicle.personality.common import CommandResult, Event, Severity
from sim_vehicle.personality.mission_support import MissionSupport

if TYPE_CHECKING:
    from controllers.types import StateEstimate
    from sim_vehicle.server_config import SimServerConfig
    from sim_vehicle.vehicle import SimVehicle

__all__ = ["Personality", "SetpointVerdict", "IDENTITY_Q", "IGN_ROLL_RATE", "IGN_PITCH_RATE", "IGN_YAW_RATE",
           "IGN_ALL_RATES", "THRUST_BODY_SET", "IGN_THRUST", "IGN_ATTITUDE", "BASE_CAPABILITIES"]

# SET_ATTITUDE_TARGET / ATTITUDE_TARGET type_mask bits (ATTITUDE_TARGET_TYPEMASK).
IGN_ROLL_RATE = 1
IGN_PITCH_RATE = 2
IGN_YAW_RATE = 4
IGN_ALL_RATES = IGN_ROLL_RATE | IGN_PITCH_RATE | IGN_YAW_RATE
THRUST_BODY_SET = 32
IGN_THRUST = 64
IGN_ATTITUDE = 128
IDENTITY_Q = (1.0, 0.0, 0.0, 0.0)
# MAV_PROTOCOL_CAPABILITY bits both autopilots report; each adds its parameter encoding's bit.
BASE_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)


class SetpointVerdict(enum.Enum):
    """What a personality made of one received setpoint message (the server counts and acts)."""

    ACCEPTED = "setpoints"  # a setpoint: proof of life, a lockstep period; see Personality.accept_setpoint
    INVALID = "setpoints_invalid"  # unusable (NaN, not a rotation, nothing to fly): never applied
    REJECTED = "setpoints_rejected"  # refused by the autopilot's rules (e.g. ArduPilot's partial rates)
    UNSUPPORTED = "setpoints_unsupported"  # a message this autopilot does not fly

    @property
    def counter(self) -> str:
        """The SimServer counter this verdict increments."""
        return self.value


class Personality(MissionSupport, abc.ABC):
    """The base of every personality: the shared parts (the Autopilot, thrust bookkeeping, event
    raising, parameter binding helpers); the subclass answers the rest.

    Wire identity (class attributes): ``name`` (as in ``--personality``), ``mav_autopilot``
    (HEARTBEAT.autopilot), ``capabilities`` and ``flight_sw_version`` (AUTOPILOT_VERSION),
    ``param_encoding`` (:mod:`link.wire.params` name), ``streams_unprompted`` (False: every stream
    is off until a client asks for it), ``flies_actuator_targets`` (torque setpoints).
    """

    name = ""
    mav_autopilot = mavlink.MAV_AUTOPILOT_GENERIC
    capabilities = 0
    flight_sw_version = 0
    param_encoding = "bytewise"
    streams_unprompted = True
    flies_actuator_targets = False  # SET_ACTUATOR_CONTROL_TARGET (torque setpoints)

    def __init__(self, config: "SimServerConfig", vehicle: "SimVehicle") -> None:
        self.config = config
        self.vehicle = vehicle
        vp = config.vehicle
        self.dt_s = config.sim.control_dt_s
        self.hover_thrust_norm = vp.mass_kg * vp.gravity_m_s2 / vp.max_thrust_n
        self.autopilot = Autopilot(vp.max_thrust_n, vp.gravity_m_s2,
                                   AutopilotConfig(takeoff_alt_m=config.takeoff_alt_m,
                                                   land_speed_m_s=config.land_speed_m_s))
        self.thrust_cmd = 0.0
        self.commander: Any = None  # the subclass's commander
        # the battery integrates at its own low rate (every _bat_every control periods)
        self.battery = Battery(config.battery_params)
        self.battery_level = 0  # 0 ok, 1 low, 2 critical, 3 emergency (the personality's failsafe sets it)
        self._bat_every = max(1, round(config.sim.control_rate_hz / config.battery_params.update_rate_hz))
        self._bat_n = 0
        self._hover_n = vp.mass_kg * vp.gravity_m_s2
        # the newest measurement (body-frame setpoints are rotated by its heading); None until
        # the first control period
        self.est: "StateEstimate | None" = None
        self._warned: set[str] = set()  # setpoint refusals already explained by STATUSTEXT
        self.init_missions()  # the plans, the mission executor, the geofence, injected failures

    # ---- shared helpers -----------------------------------------------------------------
    def event(self, severity: Severity, text: str) -> None:
        """Raise a STATUSTEXT-worthy event now (sim time); the server sends it."""
        self.commander.events.append(Event(self.vehicle.t_s, severity, text))

    def warn_once(self, text: str) -> None:
        """A setpoint refusal explained once (the autopilots log one per message: at 50 Hz that
        would flood the link); the counters keep the number."""
        if text and text not in self._warned and len(self._warned) < 64:
            self._warned.add(text)
            self.event(Severity.WARNING, text)

    def estimate(self) -> "StateEstimate":
        """The newest measurement (the truth before the first control period)."""
        return self.est if self.est is not None else self.vehicle.truth()

    @property
    def mass_kg(self) -> float:
        """The true mass on board now (the autopilot's learnt hover thrust uses it), kg."""
        return self.config.vehicle.mass_kg + self.vehicle.payload_kg

    def commander_setter(self, **field_conv: Callable[[float], Any]) -> Callable[[float], None]:
        """An applier writing one commander config field: ``commander_setter(disarm_land_s=float)``."""
        (name,) = field_conv
        conv = field_conv[name]
        return lambda v: self.commander.set_config(replace(self.commander.config, **{name: conv(v)}))

    def set_land_speed(self, speed_m_s: float) -> None:
        """The autopilot's LAND descent speed (m/s, > 0)."""
        self.autopilot.set_config(replace(self.autopilot.config, land_speed_m_s=speed_m_s))

    def step(self, est: "StateEstimate") -> None:
        """One control period after the physics step: the commander sees the measurement and the
        thrust commanded last period, then the personality commands the vehicle."""
        v = self.vehicle
        self.est = est
        p, q, r = est.p_rad_s, est.q_rad_s, est.r_rad_s
        rate = math.sqrt(p * p + q * q + r * r)
        self.commander.update(v.t_s, -est.z_m, est.vz_m_s, self.thrust_cmd, v.on_ground, v.crashed,
                              rate if math.isfinite(rate) else math.inf)
        self._bat_n += 1
        if self._bat_n >= self._bat_every:
            self._bat_n = 0
            self.battery.update(self._bat_every * self.dt_s, v.thrust_n, self._hover_n, v.armed)
            self.battery_failsafe(v.t_s)
        self.safety_checks(est)
        self.command_vehicle(est)

    def battery_failsafe(self, t_s: float) -> None:
        """The autopilot's low-battery checks after each battery update (sets ``battery_level``)."""

    def set_battery_remaining(self, pct: float) -> None:
        """SIM_BAT_PCT: the charge now (%, 0..100); the failsafe levels are re-evaluated from it."""
        self.battery.reset(pct * 0.01)

    # ---- what each personality answers ------------------------------------------------------
    def parameter_specs(self, sim_specs: list[ParamSpec]) -> list[ParamSpec]:
        """The parameter table's specs, given the emulator's own (``SIM_*`` and PX4 names)."""
        return sim_specs

    def bind_parameters(self, table: ParameterTable) -> None:
        """Bind this autopilot's parameters (the server binds the ``SIM_*`` ones)."""

    @abc.abstractmethod
    def heartbeat(self) -> Any:
        """This period's HEARTBEAT message."""

    def default_stream_rates_hz(self) -> dict[int, float]:
        """Streams this autopilot starts unprompted on top of (or instead of) the emulator's
        table, message id -> Hz (ArduPilot: its SRn_ groups)."""
        return {}

    def hidden_streams(self) -> frozenset[int]:
        """Message ids not sent now (ArduPilot: no position before the EKF origin; no GPS
        messages while the GPS is failed)."""
        return self.hidden_by_failures()

    def home_available(self) -> bool:
        """Whether HOME_POSITION can be answered now."""
        return True

    @abc.abstractmethod
    def set_mode_command(self, p: tuple, t_s: float) -> CommandResult:
        """MAV_CMD_DO_SET_MODE with params ``p`` (param1..7)."""

    def takeoff_command(self, t_s: float, p: tuple = (math.nan,) * 7) -> CommandResult:
        """MAV_CMD_NAV_TAKEOFF with params ``p`` (param1..7; param7 the altitude, m)."""
        return CommandResult.UNSUPPORTED

    def reposition_command(self, t_s: float, p: tuple, frame: int | None) -> CommandResult:
        """MAV_CMD_DO_REPOSITION with params ``p``; ``frame`` the COMMAND_INT frame (lat/lon in
        p[4], p[5] as degrees x 1e7), None for COMMAND_LONG (degrees)."""
        return CommandResult.UNSUPPORTED

    def reposition_point(self, p: tuple, frame: int | None, h_now_m: float) -> tuple[float, float, float] | None:
        """DO_REPOSITION's point as local NED (m) around the GPS home: lat/lon (NaN: stay), altitude
        AMSL (COMMAND_LONG, GLOBAL(_INT)) or above home (GLOBAL_RELATIVE_ALT(_INT)), NaN: keep
        ``h_now_m``; None for an unknown frame or a latitude/longitude out of range."""
        cfg, est = self.config, self.estimate()
        scale = 1e-7 if frame is not None else 1.0
        lat, lon, alt = p[4] * scale, p[5] * scale, p[6]
        if frame is not None and frame not in (0, 3, 5, 6):
            return None
        if math.isfinite(lat) and math.isfinite(lon):
            if not (abs(lat) <= 90.0 and abs(lon) <= 180.0):
                return None
            x, y, _ = geodetic_to_ned(lat, lon, cfg.home_alt_m, cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m)
        else:
            x, y = est.x_m, est.y_m
        if not math.isfinite(alt):
            h = h_now_m
        else:
            h = alt if frame in (3, 6) else alt - cfg.home_alt_m
        return x, y, -h

    def orbit_command(self, t_s: float, p: tuple, frame: int | None) -> CommandResult:
        """MAV_CMD_DO_ORBIT with params ``p`` (``frame`` as for DO_REPOSITION)."""
        return CommandResult.UNSUPPORTED

    def rtl_command(self, t_s: float) -> CommandResult:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH."""
        return CommandResult.UNSUPPORTED

    def calibration_command(self, t_s: float, p: tuple) -> CommandResult:
        """MAV_CMD_PREFLIGHT_CALIBRATION with params ``p`` (param1..7)."""
        return CommandResult.UNSUPPORTED

    @abc.abstractmethod
    def set_mode_message(self, base_mode: int, custom_mode: int, t_s: float) -> None:
        """Legacy SET_MODE."""

    def offboard_mode_active(self) -> bool:
        """Whether the mode that flies external setpoints is on (PX4 OFFBOARD, ArduPilot GUIDED)."""
        return False

    def mode_changed(self) -> None:
        """Called after a command changed the commander's mode."""

    def data_stream_ids(self, stream_id: int) -> list[int] | None:
        """Legacy REQUEST_DATA_STREAM: the message ids of that group (None: not answered)."""
        return None

    @abc.abstractmethod
    def parse_attitude_target(self, m: Any) -> SetpointVerdict:
        """Read one SET_ATTITUDE_TARGET (addressed to us, not stale)."""

    def parse_actuator_target(self, m: Any) -> SetpointVerdict:
        """Read one SET_ACTUATOR_CONTROL_TARGET (addressed to us, not stale)."""
        return SetpointVerdict.UNSUPPORTED

    def parse_position_target_local(self, m: Any) -> SetpointVerdict:
        """Read one SET_POSITION_TARGET_LOCAL_NED (addressed to us, not stale)."""
        return SetpointVerdict.UNSUPPORTED

    def parse_position_target_global(self, m: Any) -> SetpointVerdict:
        """Read one SET_POSITION_TARGET_GLOBAL_INT (addressed to us, not stale)."""
        return SetpointVerdict.UNSUPPORTED

    @abc.abstractmethod
    def accept_setpoint(self, est: "StateEstimate") -> bool:
        """Take the setpoint just parsed as ACCEPTED: proof of life, and fly it if the mode does.
        False if the current mode ignores it (counted as ``setpoints_ignored``)."""

    @abc.abstractmethod
    def command_vehicle(self, est: "StateEstimate") -> None:
        """Drive the vehicle's onboard loops for this period."""

    def sync_armed(self) -> None:
        """Arm or disarm the vehicle at once after a command (not a period later)."""
        v, c = self.vehicle, self.commander
        if v.armed != c.armed:
            v.armed = c.armed

    def orbit_execution_status(self, t_s: float) -> Any:
        """ORBIT_EXECUTION_STATUS while an orbit is flown (PX4 only), else None."""
        return None

    def position_target_local(self, ms: int) -> Any:
        """POSITION_TARGET_LOCAL_NED: what the onboard position controller tracks now (its
        references: position, velocity, acceleration feed-forward, yaw; the channels flown on an
        acceleration alone marked ignored in position and velocity), None while it does not fly
        (idle, or an attitude/rate/torque setpoint in the offboard mode): PX4 sends the stream
        only while vehicle_local_position_setpoint updates."""
        ap = self.autopilot
        if ap.out.idle or not self.commander.armed:
            return None
        x, y, h, yaw = ap.reference
        vx, vy, vz = ap.velocity_reference
        ax, ay, ah = ap.feed_forward
        dxy, dh = ap.direct_axes
        mask = 2048  # no yaw-rate reference: the yaw angle is tracked
        if dxy:
            mask |= 1 | 2 | 8 | 16
        if dh:
            mask |= 4 | 32
        return mavlink.MAVLink_position_target_local_ned_message(
            ms, mavlink.MAV_FRAME_LOCAL_NED, mask, x, y, -h, vx, vy, vz, ax, ay, -ah, yaw, 0.0)

    def attitude_target(self, ms: int) -> Any:
        """ATTITUDE_TARGET: what the attitude loop tracks now (the autopilot's own output unless a
        subclass flies an offboard target)."""
        c = self.commander
        out = self.autopilot.out
        if out.idle or not c.armed:
            return mavlink.MAVLink_attitude_target_message(ms, IGN_ALL_RATES, IDENTITY_Q, 0.0, 0.0, 0.0, 0.0)
        q = euler_to_quaternion(out.roll_rad, out.pitch_rad, out.yaw_rad)
        return mavlink.MAVLink_attitude_target_message(ms, IGN_ALL_RATES, q, 0.0, 0.0, 0.0, out.thrust_norm)

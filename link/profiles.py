"""Autopilot profiles: everything an attitude-thrust offboard app must do differently on PX4 and on
ArduPilot Copter, as one frozen data object per autopilot (no ``if autopilot == ...`` chains).

What each profile answers (facts from reference/mavlink-notes.md part 1 for PX4, part 3 for ArduPilot):

- Modes: the :class:`~link.wire.modes.ModeProfile` table (PX4 ``custom_mode = main << 16 | sub << 24``,
  OFFBOARD = 393216; ArduPilot plain numbers, GUIDED = 4, LAND = 9) and the DO_SET_MODE params
  (PX4 ``[1 | 128 if armed, main, sub]``; ArduPilot ``[1, number, 0]``). Which mode carries offboard
  setpoints (OFFBOARD / GUIDED), and the order of the start-up: PX4 needs the setpoint stream for more
  than 1 s *before* the switch and arms first; ArduPilot switches to GUIDED while disarmed, then arms.
- Telemetry: both are asked for ATTITUDE and LOCAL_POSITION_NED at the control rate with
  SET_MESSAGE_INTERVAL (:meth:`AutopilotProfile.telemetry_intervals`). PX4 streams unprompted, but
  its onboard link sends LOCAL_POSITION_NED at ~30 Hz, and a 200 Hz loop on 30 Hz samples bangs the
  thrust (issue 16); asked for 200 Hz, PX4 SITL delivers ~124 Hz (its mavlink loop's 4 ms tick).
  ArduPilot sends nothing until asked.
- Parameter encoding of integer types in the PARAM_VALUE/PARAM_SET float: PX4 bytewise, ArduPilot a
  C cast (and ArduPilot decodes a PARAM_SET by the parameter's own type, not the message's).
- Thrust in SET_ATTITUDE_TARGET: PX4 normalised collective thrust 0..1. ArduPilot: a climb-rate demand
  (0.5 holds) unless ``GUID_OPTIONS`` bit 3 (value 8) is set; the app sets the bit for the flight and
  restores the user's value afterwards (:attr:`AutopilotProfile.flight_params`), and refuses to fly
  the fixed-time altitude law on climb-rate semantics (:meth:`AutopilotProfile.require_real_thrust`).
  ArduPilot also multiplies GUIDED thrust by 1/cos(tilt) ("angle boost", ``ATC_ANGLE_BOOST`` = 1),
  which the controller's own tilt compensation already does: the flight sets it to 0 as well.
- Thrust scale: the controller thinks in newtons; :func:`thrust_scale` maps to the wire with the
  vehicle's max-thrust parameter, or its hover-thrust parameter (PX4 ``MPC_THR_HOVER``, ArduPilot
  ``MOT_THST_HOVER``) and the nominal mass: ``T_max = m g / hover``, or a user override.
- Yaw: the fixed-time yaw law yields a yaw-rate command r_c (its yaw acceleration integrated).
  What q's yaw carries is the vehicle tuning's choice (controllers.tuning, controllers.cascade.YawQ).
  *PX4*: type_mask 3, ``body_yaw_rate = r_c``; PX4 tracks the yaw in q with MC_YAW_P and takes the
  rate as a feed-forward, so q carries the measured yaw (its P term then sees no error and r_c alone
  turns the vehicle; the first round's q = integral of r_c within 0.5 rad cycled +-60 deg on SITL).
  *ArduPilot* (>= 4.2): yaw always from q, body rates a feed-forward that must be given all three or
  none (a partial set is rejected): type_mask 0, rates (0, 0, r_c), and q carries the integral of r_c
  (ArduPilot restarts its desired attitude from each q: the measured yaw there reaches only 0.6 of
  a requested rate on SITL).
- Setpoint timeout and failsafe (PX4 ``COM_OF_LOSS_T`` 1 s then ``COM_OBL_RC_ACT``; ArduPilot
  ``GUID_TIMEOUT`` 3 s then level / zero climb / hold altitude, still GUIDED and armed, no GCS-loss
  failsafe by default), and pre-arm behaviour (:class:`PrearmPolicy`: ArduPilot refuses arming until
  its EKF has a position estimate, 35-45 s after boot in SITL; retry with a bounded deadline and show
  the STATUSTEXT reasons).

:func:`select_profile` picks the profile from HEARTBEAT.autopilot (``auto``) or a user's choice, with a
reason to print and a clear error for an unsupported autopilot or vehicle type. Pure: no I/O.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

from link.wire.modes import (
    ARDUPILOT as ARDUPILOT_MODES,
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_PX4,
    PX4 as PX4_MODES,
    ModeProfile,
)
from link.wire.params import ParamEncoding

__all__ = [
    "MAV_AUTOPILOT_GENERIC", "MAV_AUTOPILOT_ARDUPILOTMEGA", "MAV_AUTOPILOT_INVALID", "MAV_AUTOPILOT_PX4",
    "AUTOPILOT_NAMES", "MULTIROTOR_TYPES", "VEHICLE_TYPE_NAMES", "ParamEncoding", "ThrustSemantics",
    "YawCarriage", "OptionBit", "FlightParam", "PrearmPolicy", "AutopilotProfile", "ThrustScale",
    "UnsupportedAutopilot", "UnsupportedSetup", "PX4", "ARDUPILOT", "PROFILES",
    "select_profile", "thrust_scale", "MSG_ATTITUDE", "MSG_ATTITUDE_QUATERNION",
    "MSG_LOCAL_POSITION_NED", "MSG_GLOBAL_POSITION_INT", "MSG_EXTENDED_SYS_STATE", "MSG_SYS_STATUS",
    "MSG_HOME_POSITION", "CONTROL_RATE",
]

MAV_AUTOPILOT_GENERIC = 0
MAV_AUTOPILOT_INVALID = 8
AUTOPILOT_NAMES: Mapping[int, str] = MappingProxyType({
    0: "GENERIC", 3: "ARDUPILOTMEGA", 4: "OPENPILOT", 8: "INVALID", 12: "PX4", 13: "SMACCMPILOT",
    14: "AUTOQUAD", 15: "ARMAZILA", 16: "AEROB", 17: "ASLUAV", 18: "SMARTAP", 19: "AIRRAILS", 20: "REFLEX",
})
# MAV_TYPE values the attitude-thrust controller can fly (collective thrust along body z).
MULTIROTOR_TYPES: Mapping[int, str] = MappingProxyType({
    2: "QUADROTOR", 3: "COAXIAL", 13: "HEXAROTOR", 14: "OCTOROTOR", 15: "TRICOPTER", 29: "DODECAROTOR",
    35: "DECAROTOR", 44: "GENERIC_MULTIROTOR",
})
VEHICLE_TYPE_NAMES: Mapping[int, str] = MappingProxyType({
    0: "GENERIC", 1: "FIXED_WING", 4: "HELICOPTER", 5: "ANTENNA_TRACKER", 6: "GCS", 7: "AIRSHIP",
    10: "GROUND_ROVER", 11: "SURFACE_BOAT", 12: "SUBMARINE", 19: "VTOL_TAILSITTER_DUOROTOR",
    20: "VTOL_TAILSITTER_QUADROTOR", 21: "VTOL_TILTROTOR", 22: "VTOL_FIXEDROTOR", 23: "VTOL_TAILSITTER",
    **MULTIROTOR_TYPES,
})

# Message ids a profile may ask for.
MSG_SYS_STATUS = 1
MSG_ATTITUDE = 30
MSG_ATTITUDE_QUATERNION = 31
MSG_LOCAL_POSITION_NED = 32
MSG_GLOBAL_POSITION_INT = 33
MSG_HOME_POSITION = 242
MSG_EXTENDED_SYS_STATE = 245
CONTROL_RATE = math.inf  # telemetry request rate placeholder: "the app's control rate"


class UnsupportedAutopilot(ValueError):
    """The vehicle's autopilot or type cannot be flown (or does not match the requested profile)."""


class UnsupportedSetup(ValueError):
    """The vehicle's configuration cannot fly this controller (e.g. climb-rate thrust semantics)."""



# ---- thrust and yaw semantics -----------------------------------------------------------------

class ThrustSemantics(str, enum.Enum):
    """What SET_ATTITUDE_TARGET.thrust means to the vehicle."""

    NORMALISED = "normalised thrust"  # collective thrust / max thrust, 0..1
    CLIMB_RATE = "climb rate"  # ArduPilot default: 0.5 holds, 1 climbs at WPNAV_SPEED_UP, 0 descends at _DN


class YawCarriage(str, enum.Enum):
    """How the fixed-time yaw law's yaw-rate command r_c reaches the vehicle in SET_ATTITUDE_TARGET.

    BODY_YAW_RATE: type_mask 3 (roll/pitch rates ignored), body_yaw_rate = r_c, q yaw = the integral
    of r_c. The bundled emulator tracks body_yaw_rate; real PX4 tracks q's yaw with r_c as feed-forward.
    QUATERNION_RATE_FF: type_mask 0 (all three rates given), rates (0, 0, r_c) as feed-forward, q yaw =
    the integral of r_c, which ArduPilot (>= 4.2) tracks.
    """

    BODY_YAW_RATE = "body_yaw_rate"
    QUATERNION_RATE_FF = "quaternion_rate_ff"

    @property
    def type_mask(self) -> int:
        """SET_ATTITUDE_TARGET.type_mask (bits 1/2/4 ignore roll/pitch/yaw rate)."""
        return 3 if self is YawCarriage.BODY_YAW_RATE else 0

    def body_rates(self, yaw_rate_cmd_rad_s: float) -> tuple[float, float, float]:
        """(body_roll_rate, body_pitch_rate, body_yaw_rate) to send (rad/s, FRD)."""
        return (0.0, 0.0, yaw_rate_cmd_rad_s)


# ---- parameters the flight changes, pre-arm policy --------------------------------------------

@dataclass(frozen=True)
class OptionBit:
    """A bit of an integer parameter that switches a behaviour on."""

    param: str
    mask: int
    doc: str = ""

    def is_set(self, value: float | None) -> bool:
        return value is not None and math.isfinite(value) and (int(value) & self.mask) == self.mask


@dataclass(frozen=True)
class FlightParam:
    """A parameter the app changes for the flight and restores afterwards: either ``set_bits`` ORed
    into the user's value (a bitmask), or a fixed ``value``. ``why`` is shown to the user."""

    name: str
    set_bits: int = 0
    value: float | None = None
    why: str = ""

    def __post_init__(self) -> None:
        if (self.set_bits != 0) == (self.value is not None):
            raise ValueError(f"{self.name}: give exactly one of set_bits or value")

    def flight_value(self, previous: float) -> float:
        """The value to write for the flight, given the one read from the vehicle."""
        if self.value is not None:
            return float(self.value)
        if not math.isfinite(previous) or previous != int(previous):
            raise ValueError(f"{self.name} = {previous!r} is not an integer bitmask")
        return float(int(previous) | self.set_bits)


@dataclass(frozen=True)
class PrearmPolicy:
    """How to arm an autopilot that refuses until its estimator is ready.

    Retry every ``retry_interval_s`` until ``deadline_s`` after the first attempt; a refusal's
    reason is the newest STATUSTEXT starting with one of ``reason_prefixes`` (shown to the user).
    """

    deadline_s: float
    retry_interval_s: float
    reason_prefixes: tuple[str, ...]
    note: str = ""

    def __post_init__(self) -> None:
        for name in ("deadline_s", "retry_interval_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")

    def is_reason(self, text: str) -> bool:
        """True if a STATUSTEXT explains an arming refusal."""
        return any(text.startswith(p) for p in self.reason_prefixes)


# ---- the profile ------------------------------------------------------------------------------

@dataclass(frozen=True)
class AutopilotProfile:
    """What an attitude-thrust offboard flight needs to know about one autopilot (see the module
    docstring). Plain data plus small pure helpers; one instance per autopilot (PX4, ARDUPILOT)."""

    name: str  # the --autopilot value
    title: str
    autopilot_ids: frozenset[int]
    modes: ModeProfile = field(repr=False)
    offboard_mode: str  # the mode that flies SET_ATTITUDE_TARGET
    hold_mode: str
    land_mode: str
    mode_before_arming: bool  # True: switch to offboard_mode while disarmed, then arm
    prestream_s: float  # setpoint stream needed before the switch (PX4 > 1 s; 0 = none)
    telemetry_requests: Mapping[int, float]  # msg id -> Hz (CONTROL_RATE = the control rate); {} = streams by itself
    param_encoding: ParamEncoding
    thrust_option: OptionBit | None  # None: thrust is always normalised
    flight_params: tuple[FlightParam, ...]
    yaw_carriage: YawCarriage
    hover_thrust_param: str  # normalised hover thrust of the (empty) vehicle
    max_thrust_params: tuple[str, ...]  # collective thrust at 1.0 in N, when the vehicle tells it
    setpoint_timeout_param: str
    setpoint_timeout_s: float  # its default
    failsafe: str  # what the vehicle does when setpoints stop (for the user)
    prearm: PrearmPolicy
    torque_setpoints: bool  # SET_ACTUATOR_CONTROL_TARGET flown in offboard_mode
    # While landed, the autopilot spools its motors up before thrust acts (ArduPilot GUIDED: lift-off
    # 2.6 s after arming on SITL); the flight waits for lift-off before its altitude law starts.
    spools_up_when_landed: bool = False
    notes: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        for mode in (self.offboard_mode, self.hold_mode, self.land_mode):
            self.modes.pair(mode)  # ValueError if the table lacks it
        for mid, hz in self.telemetry_requests.items():
            if not (isinstance(mid, int) and 0 <= mid < 2**24 and isinstance(hz, (int, float)) and hz > 0):
                raise ValueError(f"{self.name}: bad telemetry request {mid!r}: {hz!r}")
        object.__setattr__(self, "telemetry_requests", MappingProxyType(dict(self.telemetry_requests)))

    # modes
    def set_mode_params(self, mode_name: str, armed: bool) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE (param1, param2, param3) for a mode name."""
        return self.modes.set_mode_params(mode_name, armed)

    def custom_mode(self, mode_name: str) -> int:
        """HEARTBEAT.custom_mode the vehicle reports in that mode."""
        return self.modes.encode(mode_name)

    def decode_mode(self, base_mode: int, custom_mode: int) -> str:
        return self.modes.decode(base_mode, custom_mode)

    # telemetry
    def telemetry_intervals(self, control_rate_hz: float) -> dict[int, float]:
        """msg id -> rate (Hz) to request with SET_MESSAGE_INTERVAL (CONTROL_RATE replaced by
        ``control_rate_hz``); empty when the autopilot streams by itself."""
        if not (math.isfinite(control_rate_hz) and control_rate_hz > 0):
            raise ValueError(f"control_rate_hz must be a finite number > 0, got {control_rate_hz!r}")
        rate = float(control_rate_hz)
        return {mid: (rate if math.isinf(hz) else float(hz)) for mid, hz in self.telemetry_requests.items()}

    # parameters
    def encode_param(self, value: float, param_type: int) -> float:
        return self.param_encoding.encode_value(value, param_type)

    def decode_param(self, wire: float, param_type: int) -> float:
        return self.param_encoding.decode_value(wire, param_type)

    # thrust
    def thrust_semantics(self, option_value: float | None = None) -> ThrustSemantics:
        """What thrust means, given the thrust option parameter's value (ignored when there is none)."""
        if self.thrust_option is None or self.thrust_option.is_set(option_value):
            return ThrustSemantics.NORMALISED
        return ThrustSemantics.CLIMB_RATE

    def require_real_thrust(self, option_value: float | None, controller: str = "fxt") -> None:
        """UnsupportedSetup unless thrust is real normalised thrust: a thrust law (fixed-time or
        PID altitude control) fed into a climb-rate demand would close a second, unknown loop."""
        if self.thrust_semantics(option_value) is ThrustSemantics.NORMALISED:
            return
        opt = self.thrust_option
        bit = f"bit {opt.mask.bit_length() - 1} (value {opt.mask})"
        raise UnsupportedSetup(
            f"{self.title} reads SET_ATTITUDE_TARGET thrust as a climb rate ({opt.param} = {option_value!r}, "
            f"{bit} clear): the {controller} altitude law needs real thrust; set {bit} of {opt.param} "
            f"(the app does this for the flight and restores it afterwards)")

    def attitude_type_mask(self) -> int:
        return self.yaw_carriage.type_mask


PX4 = AutopilotProfile(
    name="px4",
    title="PX4",
    autopilot_ids=frozenset({MAV_AUTOPILOT_PX4}),
    modes=PX4_MODES,
    offboard_mode="OFFBOARD",
    hold_mode="HOLD",
    land_mode="LAND",
    mode_before_arming=False,
    prestream_s=1.2,  # PX4 v1.14+ enables OFFBOARD only after > 1 s of setpoints
    telemetry_requests={MSG_ATTITUDE: CONTROL_RATE, MSG_LOCAL_POSITION_NED: CONTROL_RATE,
                        MSG_EXTENDED_SYS_STATE: 5.0},
    param_encoding=ParamEncoding.BYTEWISE,
    thrust_option=None,
    flight_params=(),
    yaw_carriage=YawCarriage.BODY_YAW_RATE,
    hover_thrust_param="MPC_THR_HOVER",
    max_thrust_params=("SIM_THR_MAX_N",),
    setpoint_timeout_param="COM_OF_LOSS_T",
    setpoint_timeout_s=1.0,
    failsafe="no setpoint for COM_OF_LOSS_T (1 s) in OFFBOARD: without RC, AUTO.RTL (PX4 SITL: RTL 1.9 s "
             "after the last setpoint); with RC, the COM_OBL_RC_ACT action (default 0 = Position mode)",
    prearm=PrearmPolicy(deadline_s=10.0, retry_interval_s=1.0,
                        reason_prefixes=("Preflight Fail", "Arming denied")),
    torque_setpoints=True,
    notes=(
        "PX4 tracks q's yaw (MC_YAW_P), body_yaw_rate is a feed-forward: q carries the measured yaw",
        "thrust is passed through as given: MPC_THR_HOVER (and THR_MDL_FAC) set the scale",
        "SET_ACTUATOR_CONTROL_TARGET (--setpoint torque) is flown by the bundled emulator; PX4 releases "
        "differ in supporting it",
    ),
)

ARDUPILOT = AutopilotProfile(
    name="ardupilot",
    title="ArduPilot Copter",
    autopilot_ids=frozenset({MAV_AUTOPILOT_ARDUPILOTMEGA}),
    modes=ARDUPILOT_MODES,
    offboard_mode="GUIDED",
    hold_mode="LOITER",
    land_mode="LAND",
    mode_before_arming=True,
    prestream_s=0.0,
    telemetry_requests={
        MSG_ATTITUDE: CONTROL_RATE, MSG_ATTITUDE_QUATERNION: CONTROL_RATE, MSG_LOCAL_POSITION_NED: CONTROL_RATE,
        MSG_GLOBAL_POSITION_INT: 10.0, MSG_EXTENDED_SYS_STATE: 5.0, MSG_SYS_STATUS: 1.0,
    },
    param_encoding=ParamEncoding.C_CAST,
    thrust_option=OptionBit("GUID_OPTIONS", 8, "bit 3: SetAttitudeTarget interprets thrust as thrust"),
    flight_params=(
        FlightParam("GUID_OPTIONS", set_bits=8, why="SET_ATTITUDE_TARGET thrust as real thrust, not a climb rate"),
        FlightParam("ATC_ANGLE_BOOST", value=0.0,
                    why="the controller compensates tilt itself; ArduPilot's angle boost would do it twice"),
    ),
    yaw_carriage=YawCarriage.QUATERNION_RATE_FF,
    hover_thrust_param="MOT_THST_HOVER",
    max_thrust_params=("SIM_THR_MAX_N",),
    setpoint_timeout_param="GUID_TIMEOUT",
    setpoint_timeout_s=3.0,
    failsafe="no setpoint for GUID_TIMEOUT (3 s) in GUIDED: levels, zero climb rate, holds altitude, "
             "stays GUIDED and armed (FS_GCS_ENABLE = 0: no GCS-loss failsafe by default)",
    prearm=PrearmPolicy(deadline_s=90.0, retry_interval_s=2.0, reason_prefixes=("PreArm:", "Arm:"),
                        note="ArduPilot refuses arming until the EKF has a position estimate "
                             "(35-45 s after boot in SITL)"),
    torque_setpoints=False,
    spools_up_when_landed=True,
    notes=(
        "telemetry only on request (SET_MESSAGE_INTERVAL); LOCAL_POSITION_NED only once the EKF origin is set",
        "auto-disarms 10 s (DISARM_DELAY) after arming without take-off: send positive thrust soon after arming",
        "LAND disarms about 2 s after touchdown",
        "MOT_THST_HOVER is learnt in flight (MOT_HOVER_LEARN): read it after a hover for a good scale",
    ),
)

PROFILES: Mapping[str, AutopilotProfile] = MappingProxyType({PX4.name: PX4, ARDUPILOT.name: ARDUPILOT})
_BY_ID: Mapping[int, AutopilotProfile] = MappingProxyType(
    {aid: prof for prof in PROFILES.values() for aid in prof.autopilot_ids})


def _autopilot_label(aid: int | None) -> str:
    if aid is None:
        return "unknown (no HEARTBEAT yet)"
    return f"{aid} ({AUTOPILOT_NAMES.get(aid, 'unknown')})"


def select_profile(heartbeat_autopilot: int | None, requested: str = "auto",
                   vehicle_type: int | None = None) -> tuple[AutopilotProfile, str]:
    """The profile to fly and why (a sentence to print).

    ``requested``: "auto" (default: from HEARTBEAT.autopilot), or a profile name ("px4", "ardupilot")
    to force one. Forcing is allowed when the vehicle does not identify itself as another supported
    autopilot (e.g. GENERIC = 0); a mismatch (ArduPilot forced to px4, or the reverse) is refused,
    since each profile's thrust meaning would be wrong on the other. ``vehicle_type`` (HEARTBEAT.type),
    when given, must be a multirotor. UnsupportedAutopilot with a clear message otherwise.
    """
    req = requested.strip().lower() if isinstance(requested, str) else requested
    if req != "auto" and req not in PROFILES:
        raise UnsupportedAutopilot(
            f"unknown autopilot profile {requested!r}: choose auto, {', '.join(PROFILES)}")
    if vehicle_type is not None and vehicle_type not in MULTIROTOR_TYPES:
        raise UnsupportedAutopilot(
            f"vehicle type {vehicle_type} ({VEHICLE_TYPE_NAMES.get(vehicle_type, 'unknown')}) is not supported: "
            f"fxt flies multirotors ({', '.join(sorted(set(MULTIROTOR_TYPES.values())))})")
    detected = _BY_ID.get(heartbeat_autopilot) if heartbeat_autopilot is not None else None
    label = _autopilot_label(heartbeat_autopilot)
    if req == "auto":
        if detected is None:
            raise UnsupportedAutopilot(
                f"HEARTBEAT.autopilot {label} is not a supported autopilot (supported: "
                f"{', '.join(f'{p.title} = {min(p.autopilot_ids)}' for p in PROFILES.values())}); "
                f"if it is PX4- or ArduPilot-compatible, pass --autopilot px4|ardupilot")
        return detected, f"{detected.title} profile: HEARTBEAT.autopilot = {label}"
    chosen = PROFILES[req]
    if detected is not None and detected is not chosen:
        raise UnsupportedAutopilot(
            f"--autopilot {chosen.name} does not match the vehicle, which reports HEARTBEAT.autopilot = "
            f"{label} ({detected.title}); use --autopilot {detected.name} or auto")
    if detected is chosen:
        return chosen, f"{chosen.title} profile: requested, and HEARTBEAT.autopilot = {label} agrees"
    return chosen, f"{chosen.title} profile: forced by --autopilot {chosen.name} (HEARTBEAT.autopilot = {label})"


# ---- thrust scale ------------------------------------------------------------------------------

@dataclass(frozen=True)
class ThrustScale:
    """Newtons <-> the wire's normalised thrust: ``norm = thrust_n / max_thrust_n`` (linear, as the
    controller assumes; PX4's THR_MDL_FAC / ArduPilot's MOT_THST_EXPO must linearise the motors).
    ``source`` says where max_thrust_n came from (shown in the TUI and the flight summary);
    ``nominal_airframe`` is False when the vehicle's own figures say it is not the nominal model's
    airframe (its max thrust would hover another mass: the bundled emulator's px4-sih quadrotor)."""

    max_thrust_n: float
    source: str
    nominal_airframe: bool = True

    def __post_init__(self) -> None:
        v = self.max_thrust_n
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
            raise ValueError(f"max_thrust_n must be a finite number > 0 N, got {v!r}")

    def to_wire(self, thrust_n: float) -> float:
        """Normalised thrust for the wire, clamped to [0, 1] (NaN stays NaN: the sender refuses it)."""
        t = thrust_n / self.max_thrust_n
        return 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)

    def to_newtons(self, thrust_norm: float) -> float:
        return thrust_norm * self.max_thrust_n

    def hover_norm(self, mass_kg: float, gravity_m_s2: float = 9.81) -> float:
        """Normalised thrust that holds ``mass_kg`` in hover."""
        return mass_kg * gravity_m_s2 / self.max_thrust_n


# A max-thrust parameter whose hover thrust for the nominal mass is off the vehicle's own hover
# thrust by more than this factor belongs to another airframe (a payload moves it by < 1.5x).
AIRFRAME_MISMATCH_RATIO = 2.0


def thrust_scale(profile: AutopilotProfile, params: Mapping[str, float], *, mass_kg: float,
                 gravity_m_s2: float = 9.81, override_max_thrust_n: float | None = None) -> ThrustScale:
    """The vehicle's thrust scale: the user's override, else a max-thrust parameter the vehicle
    reports (exact), else its hover-thrust parameter with the nominal ``mass_kg``:
    ``T_max = mass_kg g / hover`` (hover measured on the empty vehicle: payload stays unknown). The
    hover-thrust parameter wins over a max-thrust one that belongs to another airframe
    (AIRFRAME_MISMATCH_RATIO; ``nominal_airframe`` False).
    ``params`` holds what was read from the vehicle (missing names are skipped).
    UnsupportedSetup if nothing usable is there, or the scale cannot lift ``mass_kg``."""
    weight = mass_kg * gravity_m_s2
    if not (math.isfinite(weight) and weight > 0):
        raise ValueError(f"mass_kg and gravity_m_s2 must give a positive weight, got {mass_kg!r}, {gravity_m_s2!r}")
    if override_max_thrust_n is not None:
        scale = ThrustScale(float(override_max_thrust_n), f"--max-thrust {override_max_thrust_n:g} N (user)")
    else:
        scale = None
        hover = params.get(profile.hover_thrust_param)
        for name in profile.max_thrust_params:
            v = params.get(name)
            if v is not None and math.isfinite(v) and v > 0:
                given = f"{name} = {v:.4g} N"
                scale = ThrustScale(float(v), f"{given} (vehicle)")
                break
        if scale is not None and hover is not None and math.isfinite(hover) and 0.05 <= hover < 1.0:
            implied = weight / scale.max_thrust_n
            if not 1.0 / AIRFRAME_MISMATCH_RATIO <= hover / implied <= AIRFRAME_MISMATCH_RATIO:
                # The max thrust is exact for the vehicle's own mass, which is not the nominal one:
                # T_max from the hover thrust keeps the normalised command m (g + v) / T_max right.
                scale = ThrustScale(
                    weight / hover, f"{profile.hover_thrust_param} = {hover:.4g} with {mass_kg * 1e3:g} g -> "
                    f"{weight / hover:.4g} N (vehicle; its {given} would hover "
                    f"{implied:.3g} for the nominal {mass_kg * 1e3:g} g: another airframe)", nominal_airframe=False)
        if scale is None:
            if hover is None or not (math.isfinite(hover) and 0.05 <= hover < 1.0):
                raise UnsupportedSetup(
                    f"no thrust scale: {profile.hover_thrust_param} = {hover!r} "
                    f"(need 0.05..1); pass --max-thrust N")
            scale = ThrustScale(weight / hover, f"{profile.hover_thrust_param} = {hover:.4g} with "
                                                f"{mass_kg * 1e3:g} g -> {weight / hover:.4g} N (vehicle)")
    if scale.max_thrust_n <= weight:
        raise UnsupportedSetup(f"thrust scale {scale.max_thrust_n:.4g} N ({scale.source}) cannot lift the "
                               f"nominal {mass_kg * 1e3:g} g ({weight:.4g} N)")
    return scale

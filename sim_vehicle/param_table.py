"""The emulator's parameter table (the MAVLink parameter protocol's data; no MAVLink here).

Each parameter has a name (<= 16 characters, the PARAM_VALUE.param_id limit), a wire type
(REAL32, INT32, INT16 or INT8, MAV_PARAM_TYPE values), a default, inclusive bounds, a unit, a doc
line and how it applies. The PX4 personality uses PX4 names where PX4 has the parameter
(COM_OF_LOSS_T, MPC_THR_HOVER, ...), the ArduPilot one ArduCopter's (GUID_OPTIONS, GUID_TIMEOUT,
MOT_THST_HOVER, ...), both ``SIM_*`` for the emulator's own.

Integer values travel in the float field in one of two encodings (mavlink-notes part 1 §3;
:mod:`link.wire.params` implements both, for both ends):

- ``bytewise`` (PX4, ``PARAM_ENCODE_BYTEWISE``): the integer's bytes are reinterpreted as a float32,
  which MAVSDK and MAVProxy decode for a vehicle whose HEARTBEAT.autopilot is PX4;
- ``c_cast`` (ArduPilot): the float of the same value; a PARAM_SET is decoded by the parameter's
  own type (ArduPilot ignores the message's param_type), truncating after a 0.01 nudge away from
  zero as ArduPilot's ``AP_Param::set_float``.

A set is bounds-checked and then handed to the parameter's applier (bound by the server); a
rejection by either leaves the value unchanged and returns the reason, which the server sends as
STATUSTEXT before answering PARAM_VALUE with the unchanged value.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Callable, Iterable, NamedTuple

from link.wire.params import INTEGER_PARAM_TYPES, PARAM_ID_MAX_LEN, ParamEncoding

__all__ = [
    "ParamType", "Apply", "ParamSpec", "SetResult", "ParameterTable",
    "sim_parameter_specs", "ardupilot_parameter_specs", "PARAM_ID_MAX_LEN", "BYTEWISE", "C_CAST",
]



class ParamType(enum.IntEnum):
    """MAV_PARAM_TYPE values of the types used."""

    INT8 = 2
    INT16 = 4
    INT32 = 6
    REAL32 = 9


BYTEWISE = ParamEncoding.BYTEWISE.value  # "bytewise": PX4
C_CAST = ParamEncoding.C_CAST.value  # "c_cast": ArduPilot
_ENCODINGS = (BYTEWISE, C_CAST)
_INT_BOUNDS = {ParamType.INT8: (-2**7, 2**7 - 1), ParamType.INT16: (-2**15, 2**15 - 1),
               ParamType.INT32: (-2**31, 2**31 - 1)}


class Apply(str, enum.Enum):
    """When a written value takes effect."""

    NOW = "at once, also in flight"
    READ_ONLY = "read-only"


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter: name, type, default, inclusive [min_value, max_value], unit, doc, apply.

    ``choices`` (integer types only) restricts the value to a set inside the bounds.
    """

    name: str
    ptype: ParamType
    default: float
    min_value: float
    max_value: float
    unit: str
    doc: str
    apply: Apply = Apply.NOW
    choices: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.name, str) and 0 < len(self.name) <= PARAM_ID_MAX_LEN
                and self.name.isascii() and self.name == self.name.strip() and "\0" not in self.name):
            raise ValueError(f"parameter name must be 1..{PARAM_ID_MAX_LEN} ASCII characters, got {self.name!r}")
        if not isinstance(self.ptype, ParamType):
            raise ValueError(f"{self.name}: ptype must be a ParamType, got {self.ptype!r}")
        for field_name in ("default", "min_value", "max_value"):
            v = getattr(self, field_name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)):
                raise ValueError(f"{self.name}: {field_name} must be a finite number, got {v!r}")
        if self.min_value > self.max_value:
            raise ValueError(f"{self.name}: min_value {self.min_value!r} > max_value {self.max_value!r}")
        if self.ptype != ParamType.REAL32:
            lo, hi = _INT_BOUNDS[self.ptype]
            for field_name in ("default", "min_value", "max_value"):
                v = getattr(self, field_name)
                if v != int(v) or not lo <= v <= hi:
                    raise ValueError(f"{self.name}: {self.ptype.name} {field_name} must be an integer in "
                                     f"[{lo}, {hi}], got {v!r}")
        elif self.choices is not None:
            raise ValueError(f"{self.name}: choices are for integer parameters")
        reason = self.check(self.default, ignore_read_only=True)
        if reason:
            raise ValueError(f"{self.name}: default {self.default!r}: {reason}")

    def check(self, value: float, *, ignore_read_only: bool = False) -> str:
        """Why ``value`` cannot be written ("" if it can)."""
        if self.apply is Apply.READ_ONLY and not ignore_read_only:
            return "read-only"
        if not (isinstance(value, (int, float)) and not isinstance(value, bool)):
            return f"not a number: {value!r}"
        if not math.isfinite(value):
            return f"not a finite number: {value!r}"
        if self.ptype != ParamType.REAL32 and value != int(value):
            return f"must be an integer, got {value:g}"
        if not self.min_value <= value <= self.max_value:
            return f"{value:g} out of range [{self.min_value:g}, {self.max_value:g}]{_unit(self.unit)}"
        if self.choices is not None and int(value) not in self.choices:
            return f"{value:g} not one of {', '.join(str(c) for c in self.choices)}"
        return ""


def _unit(unit: str) -> str:
    return f" {unit}" if unit else ""


class SetResult(NamedTuple):
    """Outcome of a write: accepted, the value now held (unchanged on rejection), why not."""

    ok: bool
    value: float
    reason: str = ""


Applier = Callable[[float], None]


class ParameterTable:
    """Parameters by name and by index (the order of the specs), with bounds-checked writes.

    ``bind(name, fn)``: ``fn(value)`` applies a value to the running system; it may raise
    ValueError to refuse it (the table value then stays unchanged). ``encoding``: how integers
    travel, ``"bytewise"`` (PX4) or ``"c_cast"`` (ArduPilot).
    """

    __slots__ = ("_specs", "_index", "_values", "_appliers", "encoding", "_encoding")

    def __init__(self, specs: Iterable[ParamSpec], *, encoding: str = BYTEWISE) -> None:
        if encoding not in _ENCODINGS:
            raise ValueError(f"encoding must be one of {', '.join(_ENCODINGS)}, got {encoding!r}")
        self.encoding = encoding
        self._encoding = ParamEncoding(encoding)
        self._specs: list[ParamSpec] = list(specs)
        self._index: dict[str, int] = {}
        for i, spec in enumerate(self._specs):
            if not isinstance(spec, ParamSpec):
                raise TypeError(f"specs must be ParamSpec, got {type(spec).__name__}")
            if spec.name in self._index:
                raise ValueError(f"duplicate parameter name {spec.name!r}")
            self._index[spec.name] = i
        self._values: list[float] = [_native(s, s.default) for s in self._specs]
        self._appliers: dict[str, Applier] = {}

    def __len__(self) -> int:
        return len(self._specs)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    @property
    def names(self) -> list[str]:
        return [s.name for s in self._specs]

    def index(self, name: str) -> int | None:
        """Index of a parameter, None if unknown."""
        return self._index.get(name)

    def spec(self, key: str | int) -> ParamSpec:
        """Spec by name or index (KeyError / IndexError if unknown)."""
        if isinstance(key, str):
            return self._specs[self._index[key]]
        if not 0 <= key < len(self._specs):
            raise IndexError(f"parameter index {key} out of range 0..{len(self._specs) - 1}")
        return self._specs[key]

    def get(self, name: str) -> float:
        """Current value (a float; integral for INT32)."""
        return self._values[self._index[name]]

    def wire(self, key: str | int) -> tuple[str, float, int, int, int]:
        """(param_id, param_value as sent, param_type, param_count, param_index) for PARAM_VALUE."""
        i = self._index[key] if isinstance(key, str) else key
        spec = self.spec(i)
        wire = self._encoding.encode_value(self._values[i], int(spec.ptype), exact=False)
        return spec.name, wire, int(spec.ptype), len(self._specs), i

    def bind(self, name: str, applier: Applier) -> None:
        if name not in self._index:
            raise KeyError(f"unknown parameter {name!r}")
        self._appliers[name] = applier

    def set(self, name: str, value: float) -> SetResult:
        """Write a value: checked against the spec, then applied; unchanged on any rejection."""
        i = self._index.get(name)
        if i is None:
            return SetResult(False, math.nan, f"unknown parameter {name!r}")
        spec = self._specs[i]
        reason = spec.check(value)
        if reason:
            return SetResult(False, self._values[i], reason)
        new = _native(spec, value)
        applier = self._appliers.get(name)
        if applier is not None:
            try:
                applier(new)
            except ValueError as exc:
                return SetResult(False, self._values[i], str(exc) or "refused")
        self._values[i] = new
        return SetResult(True, new)

    def set_wire(self, name: str, wire_value: float, wire_type: int) -> SetResult:
        """Write from a PARAM_SET: bytewise by the message's param_type, or (C-cast) by the
        parameter's own type, as ArduPilot does."""
        try:
            if self.encoding == C_CAST:
                i = self._index.get(name)
                if i is not None:
                    wire_type = int(self._specs[i].ptype)
            if not isinstance(wire_value, float):
                wire_value = float(wire_value)
            if self.encoding == C_CAST and wire_type in INTEGER_PARAM_TYPES and not math.isfinite(wire_value):
                raise ValueError(f"not a finite number: {wire_value!r}")
            value = self._encoding.decode_value(wire_value, wire_type)
        except ValueError as exc:
            i = self._index.get(name)
            return SetResult(False, self._values[i] if i is not None else math.nan, str(exc))
        return self.set(name, value)

    def update_internal(self, name: str, value: float) -> None:
        """Reflect a change made by the system itself (even to a read-only parameter); bounds
        still hold (ValueError otherwise). Appliers are not called."""
        spec = self.spec(name)
        reason = spec.check(value, ignore_read_only=True)
        if reason:
            raise ValueError(f"{name}: {reason}")
        self._values[self._index[name]] = _native(spec, value)


def _native(spec: ParamSpec, value: float) -> float:
    return float(value) if spec.ptype == ParamType.REAL32 else float(int(value))


def sim_parameter_specs(
    *,
    max_payload_kg: float,
    payload_kg: float,
    max_thrust_n: float,
    hover_thrust_norm: float,
    pos_std_m: float = 0.0,
    vel_std_m_s: float = 0.0,
    att_std_rad: float = 0.0,
    rate_std_rad_s: float = 0.0,
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
    gust_std_m_s: float = 0.0,
    offboard_loss_timeout_s: float = 1.0,
    offboard_loss_action: int = 0,
    disarm_land_s: float = 2.0,
    disarm_preflight_s: float = 10.0,
    takeoff_alt_m: float = 1.0,
    land_speed_m_s: float = 0.5,
    seed: int = 0,
    battery_pct: float = 100.0,
    control_rate_hz: int = 200,
    physics_rate_hz: int = 1000,
    system_id: int = 1,
) -> list[ParamSpec]:
    """The emulator's parameters, with the run's starting values as defaults."""
    R, I = ParamType.REAL32, ParamType.INT32
    ro = Apply.READ_ONLY
    max_payload_g = round(max_payload_kg * 1e3, 6)
    wn, we, wd = wind_ned_m_s
    return [
        ParamSpec("SIM_PAYLOAD_G", R, round(payload_kg * 1e3, 6), 0.0, max_payload_g, "g",
                  "Payload mass on board, unknown to the controller; applied at once, also in flight"),
        ParamSpec("SIM_THR_MAX_N", R, max_thrust_n, max_thrust_n, max_thrust_n, "N",
                  "Collective thrust at normalised thrust 1.0 (the wire's thrust scale)", ro),
        ParamSpec("MPC_THR_HOVER", R, hover_thrust_norm, hover_thrust_norm, hover_thrust_norm, "",
                  "Hover thrust of the empty vehicle, m g / SIM_THR_MAX_N (normalised)", ro),
        ParamSpec("COM_OF_LOSS_T", R, offboard_loss_timeout_s, 0.1, 60.0, "s",
                  "Offboard loss: no setpoint for this long in OFFBOARD triggers COM_OBL_RC_ACT"),
        ParamSpec("COM_OBL_RC_ACT", I, offboard_loss_action, 0, 5, "",
                  "Offboard-loss action: 0 Position (RTL without RC), 3 RTL, 4 Land, 5 Hold",
                  choices=(0, 3, 4, 5)),
        ParamSpec("COM_DISARM_LAND", R, disarm_land_s, -1.0, 20.0, "s",
                  "Auto-disarm this long after landing (< 0 disables)"),
        ParamSpec("COM_DISARM_PRFLT", R, disarm_preflight_s, -1.0, 60.0, "s",
                  "Auto-disarm when armed on the ground without takeoff for this long (< 0 disables)"),
        ParamSpec("MIS_TAKEOFF_ALT", R, takeoff_alt_m, 0.2, 10.0, "m",
                  "Take-off altitude above home (TAKEOFF mode, MAV_CMD_NAV_TAKEOFF)"),
        ParamSpec("MPC_LAND_SPEED", R, land_speed_m_s, 0.1, 2.0, "m/s",
                  "Descent speed in LAND mode"),
        ParamSpec("SIM_NOISE_POS", R, pos_std_m, 0.0, 1.0, "m", "Position noise std, each NED axis"),
        ParamSpec("SIM_NOISE_VEL", R, vel_std_m_s, 0.0, 2.0, "m/s", "Velocity noise std, each NED axis"),
        ParamSpec("SIM_NOISE_ATT", R, att_std_rad, 0.0, 0.2, "rad", "Attitude noise std, each Euler angle"),
        ParamSpec("SIM_NOISE_RATE", R, rate_std_rad_s, 0.0, 1.0, "rad/s", "Body-rate noise std, each axis"),
        ParamSpec("SIM_WIND_N", R, wn, -10.0, 10.0, "m/s", "Mean wind towards the north"),
        ParamSpec("SIM_WIND_E", R, we, -10.0, 10.0, "m/s", "Mean wind towards the east"),
        ParamSpec("SIM_WIND_D", R, wd, -5.0, 5.0, "m/s", "Mean wind downwards"),
        ParamSpec("SIM_GUST_STD", R, gust_std_m_s, 0.0, 5.0, "m/s", "Gust std, each axis"),
        ParamSpec("SIM_BAT_PCT", R, battery_pct, 0.0, 100.0, "%",
                  "Battery charge: setting it sets the charge now (tests the low-battery failsafe)"),
        ParamSpec("SIM_SEED", I, seed, -2**31, 2**31 - 1, "", "Seed of the noise and gust streams", ro),
        ParamSpec("SIM_RATE_HZ", I, control_rate_hz, control_rate_hz, control_rate_hz, "Hz",
                  "Control (telemetry and lockstep) rate", ro),
        ParamSpec("SIM_PHYS_HZ", I, physics_rate_hz, physics_rate_hz, physics_rate_hz, "Hz",
                  "Physics (RK4) rate", ro),
        ParamSpec("MAV_SYS_ID", I, system_id, 1, 254, "", "MAVLink system id of the vehicle", ro),
        ParamSpec("MAV_TYPE", I, 2, 2, 2, "", "MAV_TYPE: 2 = quadrotor", ro),
        ParamSpec("SYS_AUTOSTART", I, 4001, 4001, 4001, "", "Airframe id (4001 generic quadrotor)", ro),
    ]


def ardupilot_parameter_specs(
    *,
    sim_specs: Iterable[ParamSpec],
    hover_thrust_norm: float,
    arming_delay_s: float,
    guided_timeout_s: float = 3.0,
    disarm_delay_s: int = 10,
    land_speed_cm_s: int = 50,
    speed_up_cm_s: float = 250.0,
    speed_down_cm_s: float = 150.0,
    system_id: int = 1,
) -> list[ParamSpec]:
    """The ArduPilot personality's parameters: ArduCopter's names and types (GUID_OPTIONS is an
    AP_Int32, DISARM_DELAY and ATC_ANGLE_BOOST AP_Int8, LAND_SPEED AP_Int16, the rest AP_Float),
    then the ``SIM_*`` entries of ``sim_specs`` (``sim_parameter_specs``' list)."""
    R, I32, I16, I8 = ParamType.REAL32, ParamType.INT32, ParamType.INT16, ParamType.INT8
    ro = Apply.READ_ONLY
    specs = [
        ParamSpec("GUID_OPTIONS", I32, 0, 0, 255, "",
                  "Guided options bitmask; bit 3 (8): SET_ATTITUDE_TARGET thrust is thrust, else a climb rate"),
        ParamSpec("GUID_TIMEOUT", R, guided_timeout_s, 0.1, 5.0, "s",
                  "Guided: no attitude target for this long -> level, zero climb rate, hold altitude"),
        ParamSpec("MOT_THST_HOVER", R, hover_thrust_norm, hover_thrust_norm, hover_thrust_norm, "",
                  "Hover thrust of the empty vehicle, m g / SIM_THR_MAX_N (normalised; not learnt here)", ro),
        ParamSpec("ATC_ANGLE_BOOST", I8, 1, 0, 1, "",
                  "Angle boost: GUIDED thrust is divided by cos(tilt) (1 enabled, 0 disabled)", choices=(0, 1)),
        ParamSpec("DISARM_DELAY", I8, disarm_delay_s, 0, 127, "s",
                  "Auto-disarm this long after landing / arming without take-off (0 disables)"),
        ParamSpec("LAND_SPEED", I16, land_speed_cm_s, 30, 200, "cm/s", "Descent speed in LAND"),
        ParamSpec("WPNAV_SPEED_UP", R, speed_up_cm_s, 10.0, 1000.0, "cm/s",
                  "Climb rate of SET_ATTITUDE_TARGET thrust 1.0 (climb-rate semantics)"),
        ParamSpec("WPNAV_SPEED_DN", R, speed_down_cm_s, 10.0, 500.0, "cm/s",
                  "Descent rate of SET_ATTITUDE_TARGET thrust 0.0 (climb-rate semantics)"),
        ParamSpec("FS_GCS_ENABLE", I8, 0, 0, 0, "", "GCS-loss failsafe (0 disabled, ArduPilot's default)", ro),
        ParamSpec("SYSID_THISMAV", I16, system_id, 1, 255, "", "MAVLink system id of the vehicle", ro),
        ParamSpec("FRAME_CLASS", I8, 1, 1, 1, "", "Frame class: 1 = quad", ro),
        ParamSpec("SIM_EKF_READY_S", R, arming_delay_s, arming_delay_s, arming_delay_s, "s",
                  "Sim time after boot when the EKF has a position (arming refused before)", ro),
    ]
    specs.extend(s for s in sim_specs if s.name.startswith("SIM_"))
    return specs

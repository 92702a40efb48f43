"""The emulator's parameter table (the MAVLink parameter protocol's data; no MAVLink here).

Each parameter has a name (<= 16 characters, the PARAM_VALUE.param_id limit), a wire type
(REAL32 or INT32, MAV_PARAM_TYPE values), a default, inclusive bounds, a unit, a doc line and how
it applies. PX4 names are used where PX4 has the parameter (COM_OF_LOSS_T, MPC_THR_HOVER, ...),
``SIM_*`` for the emulator's own. INT32 values travel bytewise in the float field (PX4's
``PARAM_ENCODE_BYTEWISE``): the int32's four bytes are reinterpreted as a float32, which MAVSDK
and MAVProxy decode for a vehicle whose HEARTBEAT.autopilot is PX4.

A set is bounds-checked and then handed to the parameter's applier (bound by the server); a
rejection by either leaves the value unchanged and returns the reason, which the server sends as
STATUSTEXT before answering PARAM_VALUE with the unchanged value.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass
from typing import Callable, Iterable, NamedTuple

__all__ = [
    "ParamType", "Apply", "ParamSpec", "SetResult", "ParameterTable", "encode_wire", "decode_wire",
    "sim_parameter_specs", "PARAM_ID_MAX_LEN",
]

PARAM_ID_MAX_LEN = 16
_STRUCT_I = struct.Struct("<i")
_STRUCT_F = struct.Struct("<f")
_STRUCT_U = struct.Struct("<I")


class ParamType(enum.IntEnum):
    """MAV_PARAM_TYPE values of the two types used."""

    INT32 = 6
    REAL32 = 9


# Integer MAV_PARAM_TYPEs a client may put in PARAM_SET (UINT8..INT32); all decode bytewise.
_INT_WIRE_TYPES = frozenset({1, 2, 3, 4, 5, 6})


class Apply(str, enum.Enum):
    """When a written value takes effect."""

    NOW = "at once, also in flight"
    READ_ONLY = "read-only"


def encode_wire(value: float, ptype: ParamType) -> float:
    """The PARAM_VALUE.param_value float for a value: REAL32 as is, INT32 bytewise."""
    if ptype == ParamType.INT32:
        return _STRUCT_F.unpack(_STRUCT_I.pack(int(value)))[0]
    return float(value)


def decode_wire(wire: float, wire_type: int) -> float:
    """The value a PARAM_SET carries: integer types bytewise, REAL32 (or unknown) as the float."""
    if wire_type in _INT_WIRE_TYPES:
        if not isinstance(wire, float):
            wire = float(wire)
        # Negative ints are NaN bit patterns: struct keeps a quiet NaN's payload through the
        # float64 round trip, so the bytes survive (signalling-NaN patterns, |v| > 2**30 only,
        # may be quieted by the platform).
        raw = _STRUCT_U.unpack(_STRUCT_F.pack(wire))[0]
        return float(_STRUCT_I.unpack(_STRUCT_U.pack(raw))[0])
    return float(wire)


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter: name, type, default, inclusive [min_value, max_value], unit, doc, apply.

    ``choices`` (INT32 only) restricts the value to a set inside the bounds.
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
        if self.ptype == ParamType.INT32:
            for field_name in ("default", "min_value", "max_value"):
                v = getattr(self, field_name)
                if v != int(v) or not -2**31 <= v < 2**31:
                    raise ValueError(f"{self.name}: INT32 {field_name} must be an int32, got {v!r}")
        elif self.choices is not None:
            raise ValueError(f"{self.name}: choices are for INT32 parameters")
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
        if self.ptype == ParamType.INT32 and value != int(value):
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
    ValueError to refuse it (the table value then stays unchanged).
    """

    __slots__ = ("_specs", "_index", "_values", "_appliers")

    def __init__(self, specs: Iterable[ParamSpec]) -> None:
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
        return spec.name, encode_wire(self._values[i], spec.ptype), int(spec.ptype), len(self._specs), i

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
        """Write from a PARAM_SET (decodes integer types bytewise)."""
        try:
            value = decode_wire(wire_value, wire_type)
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
    return float(int(value)) if spec.ptype == ParamType.INT32 else float(value)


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
    offboard_loss_action: int = 4,
    disarm_land_s: float = 2.0,
    disarm_preflight_s: float = 10.0,
    takeoff_alt_m: float = 1.0,
    land_speed_m_s: float = 0.5,
    seed: int = 0,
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
        ParamSpec("COM_OBL_RC_ACT", I, offboard_loss_action, 4, 5, "",
                  "Offboard-loss action: 4 Land, 5 Hold", choices=(4, 5)),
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
        ParamSpec("SIM_SEED", I, seed, -2**31, 2**31 - 1, "", "Seed of the noise and gust streams", ro),
        ParamSpec("SIM_RATE_HZ", I, control_rate_hz, control_rate_hz, control_rate_hz, "Hz",
                  "Control (telemetry and lockstep) rate", ro),
        ParamSpec("SIM_PHYS_HZ", I, physics_rate_hz, physics_rate_hz, physics_rate_hz, "Hz",
                  "Physics (RK4) rate", ro),
        ParamSpec("MAV_SYS_ID", I, system_id, 1, 254, "", "MAVLink system id of the vehicle", ro),
        ParamSpec("MAV_TYPE", I, 2, 2, 2, "", "MAV_TYPE: 2 = quadrotor", ro),
        ParamSpec("SYS_AUTOSTART", I, 4001, 4001, 4001, "", "Airframe id (4001 generic quadrotor)", ro),
    ]

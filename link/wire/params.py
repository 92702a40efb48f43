"""Parameter values on the wire: how an integer parameter travels in the float ``param_value`` of
PARAM_VALUE / PARAM_SET (mavlink-notes part 1 section 3). Both ends use these: the GCS session to
encode a PARAM_SET and decode a PARAM_VALUE, the emulator's parameter table the other way round.

- bytewise (PX4, ``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``): the integer's little-endian
  bytes, zero-padded to four, read as a float32;
- C cast (ArduPilot, ``PARAM_ENCODE_C_CAST``): the float of the same value; decoding truncates
  after a 0.01 nudge away from zero, as ArduPilot's ``AP_Param::set_float``.

REAL32 (and types without an integer layout) travel as the float itself. Pure: no I/O.
"""

from __future__ import annotations

import enum
import math
import struct

__all__ = [
    "ParamEncoding", "encode_param_bytewise", "decode_param_bytewise", "encode_param_c_cast",
    "decode_param_c_cast", "INTEGER_PARAM_TYPES", "FLOAT32_MAX", "PARAM_ID_MAX_LEN",
]

PARAM_ID_MAX_LEN = 16  # PARAM_VALUE.param_id: 16 characters, NUL-terminated only when shorter
FLOAT32_MAX = 3.4028234663852886e38

# MAV_PARAM_TYPE -> struct format of the integer types (1 UINT8 .. 6 INT32; 7/8 are 64-bit, 9 REAL32).
_INT_FORMATS = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}
INTEGER_PARAM_TYPES = frozenset(_INT_FORMATS)
_INT_RANGES = {1: (0, 0xFF), 2: (-0x80, 0x7F), 3: (0, 0xFFFF), 4: (-0x8000, 0x7FFF), 5: (0, 0xFFFFFFFF),
               6: (-0x80000000, 0x7FFFFFFF)}
_F32_EXACT = 1 << 24  # float32 holds every integer up to 2**24 exactly


def _integral(value: float, param_type: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"parameter value must be a finite number, got {value!r}")
    if value != int(value):
        raise ValueError(f"{value!r} is not an integer (parameter type {param_type})")
    lo, hi = _INT_RANGES[param_type]
    if not lo <= int(value) <= hi:
        raise ValueError(f"{value!r} is out of range [{lo}, {hi}] for parameter type {param_type}")
    return int(value)


def _real(value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
        raise ValueError(f"parameter value must be a number, got {value!r}")
    if abs(value) > FLOAT32_MAX:
        raise ValueError(f"{value!r} does not fit a float32 parameter")
    return float(value)


def encode_param_bytewise(value: float, param_type: int) -> float:
    """PX4 (``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``): an integer's little-endian bytes sit
    in the float's four bytes (e.g. INT32 4001 travels as the float whose bits are 0x00000FA1).
    REAL32 as is. ValueError for a non-integral or out-of-range integer."""
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None:
        return _real(value)
    raw = struct.pack(fmt, _integral(value, param_type)).ljust(4, b"\0")
    return struct.unpack("<f", raw)[0]


def decode_param_bytewise(wire: float, param_type: int) -> float:
    """The value of a bytewise-encoded PARAM_VALUE.param_value (REAL32 / unknown types as is)."""
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None:
        return float(wire)
    return float(struct.unpack_from(fmt, struct.pack("<f", wire))[0])


def encode_param_c_cast(value: float, param_type: int, *, exact: bool = True) -> float:
    """ArduPilot (``PARAM_ENCODE_C_CAST``): an integer travels as the float of the same value.
    ValueError for a non-integral or out-of-range integer, or (``exact``, a PARAM_SET) one beyond
    2**24: float32 would round it and the vehicle would store a different value. A vehicle
    announcing its own value (``exact=False``) sends the rounded float, as ArduPilot does."""
    if param_type not in _INT_FORMATS:
        return _real(value)
    v = _integral(value, param_type)
    if exact and abs(v) > _F32_EXACT:
        raise ValueError(f"{v} cannot travel exactly as a C-cast float32 (|value| > 2**24)")
    return float(v)


def decode_param_c_cast(wire: float, param_type: int) -> float:
    """The value of a C-cast PARAM_VALUE.param_value: integer types truncate toward zero (C cast;
    ArduPilot adds 0.01 away from zero first so 7.9999 stays 8); NaN stays NaN."""
    if param_type not in _INT_FORMATS or not math.isfinite(wire):
        return float(wire)
    nudge = 0.01 if wire >= 0 else -0.01
    return float(int(wire + nudge))


class ParamEncoding(str, enum.Enum):
    """How integer parameters travel in the PARAM_* float field."""

    BYTEWISE = "bytewise"
    C_CAST = "c_cast"

    def encode_value(self, value: float, param_type: int, *, exact: bool = True) -> float:
        """The float to put on the wire for ``value`` of MAV_PARAM_TYPE ``param_type`` (``exact``:
        see :func:`encode_param_c_cast`)."""
        if self is ParamEncoding.BYTEWISE:
            return encode_param_bytewise(value, param_type)
        return encode_param_c_cast(value, param_type, exact=exact)

    def decode_value(self, wire: float, param_type: int) -> float:
        """The value a PARAM_VALUE's float carries."""
        return (decode_param_bytewise if self is ParamEncoding.BYTEWISE else decode_param_c_cast)(wire, param_type)

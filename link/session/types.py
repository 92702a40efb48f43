"""What the session's parts share: MAVLink numbers, the errors they raise and the results they
return. No I/O."""

from __future__ import annotations

from dataclasses import dataclass

from link.transport import mavlink

__all__ = [
    "Sample", "CommandResult", "SavedParam", "VehicleTimeout", "SampleTimeout", "ParamTimeout",
    "ParamRejected", "SessionClosed", "TelemetryDenied", "ArmingRefused", "RESULT_TIMEOUT", "RESULT_NAMES",
]

AUTOPILOT_COMPONENT = 1  # MAV_COMP_ID_AUTOPILOT1
MAV_AUTOPILOT_INVALID = 8
MAV_TYPE_GCS = 6
MAV_STATE_ACTIVE = 4
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_IN_PROGRESS = 5
RESULT_TIMEOUT = -1  # CommandResult.result when no final COMMAND_ACK arrived
MAV_PARAM_TYPE_REAL32 = 9
FORCE_MAGIC = 21196.0  # COMPONENT_ARM_DISARM param2 forcing (dis)arm (PX4 / ArduPilot)

MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511

MODE_REQUEST_GRACE_S = 5.0  # the mode we asked for, shown this soon after our DO_SET_MODE, is its result
SAMPLE_PAIRING_MS = 20  # LOCAL_POSITION_NED pairs with an ATTITUDE at most this far apart (ms)
RESULT_NAMES = {
    v: name[len("MAV_RESULT_"):] for v, name in
    ((k, e.name) for k, e in mavlink.enums["MAV_RESULT"].items()) if not name.endswith("ENUM_END")
}
RESULT_NAMES[RESULT_TIMEOUT] = "TIMEOUT"


class VehicleTimeout(TimeoutError):
    """No autopilot HEARTBEAT within the wait."""


class SampleTimeout(TimeoutError):
    """No state sample within the wait."""


class ParamTimeout(TimeoutError):
    """No PARAM_VALUE answer after the bounded retries. ``partial`` holds what a list fetch got."""

    def __init__(self, message: str, partial: dict[str, float] | None = None) -> None:
        super().__init__(message)
        self.partial = partial or {}


class ParamRejected(Exception):
    """The vehicle echoed a different value than the one written (the write was refused)."""

    def __init__(self, name: str, asked: float, got: float, reason_statustext: str | None) -> None:
        self.name = name
        self.asked = asked
        self.got = got
        self.reason_statustext = reason_statustext
        why = f": {reason_statustext}" if reason_statustext else ""
        super().__init__(f"parameter {name} = {asked!r} rejected, vehicle kept {got!r}{why}")


class SessionClosed(RuntimeError):
    """The session was closed while waiting."""


class TelemetryDenied(RuntimeError):
    """The vehicle refused (or never answered) a SET_MESSAGE_INTERVAL the profile needs."""

    def __init__(self, msg_id: int, rate_hz: float, result: "CommandResult") -> None:
        self.msg_id = msg_id
        self.rate_hz = rate_hz
        self.result = result
        entry = mavlink.mavlink_map.get(msg_id)
        name = entry.msgname if entry is not None else f"message {msg_id}"
        super().__init__(f"the vehicle refused to stream {name} ({msg_id}) at {rate_hz:g} Hz: "
                         f"SET_MESSAGE_INTERVAL {result.result_name} after {result.attempts} attempt(s)")


class ArmingRefused(RuntimeError):
    """Arming still refused when the pre-arm deadline passed. ``reasons``: the distinct STATUSTEXT
    reasons seen, oldest first (``reason`` the newest, or None); ``last_result`` the last answer."""

    def __init__(self, message: str, reasons: list[str], last_result: "CommandResult | None") -> None:
        super().__init__(message)
        self.reasons = reasons
        self.reason = reasons[-1] if reasons else None
        self.last_result = last_result


@dataclass(frozen=True)
class SavedParam:
    """One parameter a flight changed (:meth:`VehicleSession.apply_flight_params`): the user's
    ``previous`` value to restore, the ``flight`` value written, the MAV_PARAM_TYPE, and whether it
    had to change at all (``changed`` False: already at the flight value, nothing to restore)."""

    name: str
    previous: float
    flight: float
    param_type: int
    changed: bool
    why: str = ""


@dataclass(slots=True)
class Sample:
    """One state sample: LOCAL_POSITION_NED paired with the ATTITUDE of the same control period.

    NED position (m), velocity (m/s); ZYX Euler angles (rad); FRD body rates (rad/s);
    ``time_boot_ms`` is the vehicle clock; ``rx_monotonic`` our time.monotonic() at reception (s).
    """

    time_boot_ms: int
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float
    roll: float
    pitch: float
    yaw: float
    p: float
    q: float
    r: float
    rx_monotonic: float


@dataclass(frozen=True)
class CommandResult:
    """Final outcome of a COMMAND_LONG. ``result`` is MAV_RESULT, or RESULT_TIMEOUT (-1)."""

    command: int
    result: int
    result_name: str
    accepted: bool
    attempts: int = 1

    def __str__(self) -> str:
        return f"command {self.command}: {self.result_name} after {self.attempts} attempt(s)"

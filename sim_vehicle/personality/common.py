"""What both personalities' commanders share: the MAVLink values they put on the wire
(MAV_RESULT, MAV_LANDED_STATE, MAV_SEVERITY, MAV_STATE), the events they raise, the modes the
onboard autopilot flies (:class:`FlightMode`, as PX4 numbers them) and the land detector's
hysteresis. Pure: no MAVLink, no sockets, no clocks."""

from __future__ import annotations

import abc
import enum
import math
from typing import Any, NamedTuple

from link.wire.modes import Px4AutoSubMode, Px4MainMode, px4_custom_mode, px4_split

__all__ = [
    "FORCE_MAGIC", "FlightMode", "CommandResult", "LandedState", "Severity", "MavState", "CommandOutcome",
    "Event", "hysteresis", "check", "check_finite", "EPS", "finite", "as_int", "clamp01", "CommanderBase",
]

FORCE_MAGIC = 21196.0  # COMPONENT_ARM_DISARM param2 that forces (dis)arming, as PX4/ArduPilot

EPS = 1e-9  # sim time sums of 5 ms steps: compare hold times with a tolerance


class FlightMode(enum.Enum):
    """The modes the emulator flies, each with its PX4 (main, sub) pair."""

    HOLD = (Px4MainMode.AUTO, Px4AutoSubMode.LOITER)
    TAKEOFF = (Px4MainMode.AUTO, Px4AutoSubMode.TAKEOFF)
    LAND = (Px4MainMode.AUTO, Px4AutoSubMode.LAND)
    RTL = (Px4MainMode.AUTO, Px4AutoSubMode.RTL)
    OFFBOARD = (Px4MainMode.OFFBOARD, Px4AutoSubMode.NONE)
    MISSION = (Px4MainMode.AUTO, Px4AutoSubMode.MISSION)
    POSCTL = (Px4MainMode.POSCTL, Px4AutoSubMode.NONE)  # flown on MANUAL_CONTROL sticks
    ALTCTL = (Px4MainMode.ALTCTL, Px4AutoSubMode.NONE)
    ORBIT = (Px4MainMode.POSCTL, 1)  # PX4_CUSTOM_SUB_MODE_POSCTL_ORBIT (NAVIGATION_STATE_ORBIT)

    @property
    def main(self) -> int:
        return int(self.value[0])

    @property
    def sub(self) -> int:
        return int(self.value[1])

    @property
    def custom_mode(self) -> int:
        return px4_custom_mode(self.main, self.sub)

    @classmethod
    def from_main_sub(cls, main: float, sub: float) -> "FlightMode | None":
        """The mode of a DO_SET_MODE (param2, param3); None if unsupported. For a non-AUTO main
        mode the sub-mode byte is ignored (PX4 leaves it 0 there), except POSCTL's 1: ORBIT.
        NaN -> None."""
        if not (isinstance(main, (int, float)) and math.isfinite(main) and main == int(main)):
            return None
        m = int(main)
        if m == Px4MainMode.OFFBOARD:
            return cls.OFFBOARD
        if m == Px4MainMode.POSCTL:
            return cls.ORBIT if sub == 1 else cls.POSCTL
        if m == Px4MainMode.ALTCTL:
            return cls.ALTCTL
        if m != Px4MainMode.AUTO:
            return None
        if not (isinstance(sub, (int, float)) and math.isfinite(sub) and sub == int(sub)):
            return None
        return _AUTO_SUBS.get(int(sub))

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> "FlightMode | None":
        main, sub = px4_split(custom_mode)
        return cls.from_main_sub(main, sub)


_AUTO_SUBS = {
    Px4AutoSubMode.LOITER: FlightMode.HOLD,
    Px4AutoSubMode.TAKEOFF: FlightMode.TAKEOFF,
    Px4AutoSubMode.LAND: FlightMode.LAND,
    Px4AutoSubMode.RTL: FlightMode.RTL,
    Px4AutoSubMode.MISSION: FlightMode.MISSION,
}


class CommandResult(enum.IntEnum):
    """MAV_RESULT values."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE values (EXTENDED_SYS_STATE.landed_state)."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class Severity(enum.IntEnum):
    """MAV_SEVERITY values (STATUSTEXT.severity)."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


class MavState(enum.IntEnum):
    """MAV_STATE values (HEARTBEAT.system_status)."""

    STANDBY = 3
    ACTIVE = 4
    CRITICAL = 5


def check(cond: bool, message: str) -> None:
    if not cond:
        raise ValueError(message)


def check_finite(name: str, value: float) -> None:
    check(isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value),
           f"{name} must be a finite number, got {value!r}")



class CommandOutcome(NamedTuple):
    """Result of a request: the MAV_RESULT and, when not accepted, why (for STATUSTEXT)."""

    result: CommandResult
    reason: str = ""

    @property
    def accepted(self) -> bool:
        return self.result == CommandResult.ACCEPTED


class Event(NamedTuple):
    """Something a user should be told (one STATUSTEXT): sim time (s), MAV_SEVERITY, text."""

    t_s: float
    severity: Severity
    text: str



def hysteresis(raw: bool, state: bool, since: float | None, t_s: float,
                hold_s: float) -> tuple[float | None, bool]:
    """Rising edge delayed by hold_s, falling edge immediate: (new since, new state). A state
    already True stays True while raw holds (so arming on the ground keeps "landed")."""
    if not raw:
        return None, False
    if state:
        return since, True
    if since is None:
        since = t_s
    return since, t_s - since >= hold_s - EPS



def finite(*values: float) -> bool:
    """True if every value is finite (no NaN, no inf); scalar and allocation-free."""
    for v in values:
        if not math.isfinite(v):
            return False
    return True


def as_int(value: float) -> int | None:
    """A command param that must be an integer (message id, mode): None if NaN/inf/fractional."""
    if not math.isfinite(value) or value != int(value):
        return None
    return int(value)


def clamp01(x: float) -> float:
    """``x`` limited to [0, 1] (thrust on the wire)."""
    return 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)


class CommanderBase(abc.ABC):
    """What both commanders share: a validated, swappable ``config`` (of ``config_type``) and
    ``events``, the STATUSTEXT-worthy events raised since the last ``pop_events()``. The subclass
    defines ``reset()`` (called at construction: back to boot)."""

    __slots__ = ("config", "events", "armed", "mode", "landed", "ground_contact", "landed_state", "failsafe",
                 "has_flown", "auto_descending", "_t_arm", "_t_landed", "_ld_since", "_contact", "_crashed", "_sp_last")
    config_type: type = object
    boot_mode: Any = None
    # How the autopilot words and answers arming requests (PX4's texts; ArduPilot overrides).
    refusal = CommandResult.DENIED
    arm_denied_text = "Arming denied: {}"
    armed_text = "Armed by external command"
    not_landed_reason = "not landed"
    disarm_denied_text = "Disarming denied: {}"
    disarmed_text = "Disarmed by external command"

    def __init__(self, config: Any = None) -> None:
        self.config = config if config is not None else self.config_type()
        self._check_config(self.config)
        self.events: list[Event] = []
        self.reset()

    def reset(self) -> None:
        """Back to boot: disarmed in ``boot_mode``, landed, no events (subclasses add their own)."""
        self.armed = False
        self.mode = self.boot_mode
        self.landed = True
        self.ground_contact = True
        self.landed_state = LandedState.ON_GROUND
        self.failsafe = False
        self.has_flown = False
        # a mission's LAND / RTL item descends to land: the land detector's "commanded down"
        # (the mode alone does not say so in PX4 AUTO.MISSION / ArduPilot AUTO)
        self.auto_descending = False
        self.events.clear()
        self._t_arm = 0.0
        self._t_landed = 0.0
        self._ld_since: float | None = None
        self._contact = True
        self._crashed = False
        self._sp_last = -math.inf

    def _check_config(self, config: Any) -> None:
        name = self.config_type.__name__
        check(isinstance(config, self.config_type), f"config must be a {name}, got {type(config).__name__}")

    def set_config(self, config: Any) -> None:
        """Apply new timings at once (a parameter change)."""
        self._check_config(config)
        self.config = config

    def pop_events(self) -> list[Event]:
        out = self.events[:]
        self.events.clear()
        return out

    def _event(self, t_s: float, severity: Severity, text: str) -> None:
        self.events.append(Event(t_s, severity, text))

    # ---- offboard setpoints -------------------------------------------------------------------
    def note_setpoint(self, t_s: float) -> None:
        """An accepted offboard setpoint at sim time t_s."""
        if t_s > self._sp_last:
            self._sp_last = t_s

    @property
    def last_setpoint_t_s(self) -> float:
        """Sim time of the newest setpoint (-inf if none)."""
        return self._sp_last

    # ---- arming ------------------------------------------------------------------------------
    def request_arm(self, t_s: float, arm: bool, *, force: bool = False, payload_kg: float = 0.0,
                    max_payload_kg: float = math.inf) -> CommandOutcome:
        """Arm (pre-arm checks unless forced) or disarm (only when landed or on the ground, unless
        forced). A refusal is ``refusal`` with the reason, also raised as a STATUSTEXT."""
        self._before_request(t_s)
        if arm:
            if self.armed:
                return CommandOutcome(CommandResult.ACCEPTED)
            reason = "" if force else self._prearm_failure(t_s, payload_kg, max_payload_kg)
            if reason:
                self._event(t_s, Severity.CRITICAL, self.arm_denied_text.format(reason))
                return CommandOutcome(self.refusal, reason)
            self.armed = True
            self.has_flown = False
            self.failsafe = False
            self._t_arm = t_s
            self._t_landed = t_s
            self._event(t_s, Severity.INFO, self.armed_text)
            return CommandOutcome(CommandResult.ACCEPTED)
        if not self.armed:
            return CommandOutcome(CommandResult.ACCEPTED)
        if not (force or self.landed or self._contact):
            reason = self.not_landed_reason
            self._event(t_s, Severity.CRITICAL, self.disarm_denied_text.format(reason))
            return CommandOutcome(self.refusal, reason)
        self._disarm(t_s, self.disarmed_text)
        return CommandOutcome(CommandResult.ACCEPTED)

    def _before_request(self, t_s: float) -> None:
        """Bring time-driven state up to ``t_s`` before a request is judged."""

    @abc.abstractmethod
    def _prearm_failure(self, t_s: float, payload_kg: float, max_payload_kg: float) -> str:
        """Why arming is refused now ("" = it is not)."""

    @abc.abstractmethod
    def _disarm(self, t_s: float, text: str, severity: Severity = Severity.INFO) -> None:
        """Disarm with an event ``text`` (the commander's own rules: modes, landed state)."""

"""Mission items as the emulator stores them (one :class:`MissionItem` per MISSION_ITEM_INT), the
three plans (mission, fence, rally: :class:`MissionStore`) and each autopilot's rules for what an
upload may contain (:class:`MissionRules`: limits, commands, frames, the MAV_MISSION_RESULT of a
bad item). Pure: no sockets, no clocks; the wire protocol is :mod:`sim_vehicle.mission_protocol`.

Conventions: latitude/longitude are stored as degrees x 1e7 (int32, MISSION_ITEM_INT's x/y) for
global frames and as the raw integer for MAV_FRAME_MISSION items (PX4 rounds param5/6 there);
z is metres (AMSL for GLOBAL, above home for GLOBAL_RELATIVE_ALT). ``mission_type`` is
MAV_MISSION_TYPE (0 mission, 1 fence, 2 rally).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from link.transport import mavlink

__all__ = ["MissionType", "MissionResult", "MissionItem", "MissionRules", "MissionStore", "PX4_RULES",
           "ARDUPILOT_RULES", "GLOBAL_FRAMES", "RELATIVE_FRAMES", "FRAME_MISSION"]


class MissionType(enum.IntEnum):
    """MAV_MISSION_TYPE."""

    MISSION = 0
    FENCE = 1
    RALLY = 2
    ALL = 255


class MissionResult(enum.IntEnum):
    """MAV_MISSION_RESULT (MISSION_ACK.type)."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    INVALID_PARAM2 = 7
    INVALID_PARAM3 = 8
    INVALID_PARAM4 = 9
    INVALID_PARAM5_X = 10
    INVALID_PARAM6_Y = 11
    INVALID_PARAM7 = 12
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15


FRAME_GLOBAL, FRAME_MISSION, FRAME_REL, FRAME_GLOBAL_INT, FRAME_REL_INT = 0, 2, 3, 5, 6
FRAME_TERRAIN, FRAME_TERRAIN_INT = 10, 11
GLOBAL_FRAMES = frozenset({FRAME_GLOBAL, FRAME_REL, FRAME_GLOBAL_INT, FRAME_REL_INT})
RELATIVE_FRAMES = frozenset({FRAME_REL, FRAME_REL_INT})
_FLOAT_FRAME = {FRAME_GLOBAL_INT: FRAME_GLOBAL, FRAME_REL_INT: FRAME_REL, FRAME_TERRAIN_INT: FRAME_TERRAIN}
_INT_FRAME = {v: k for k, v in _FLOAT_FRAME.items()}

# MAV_CMD values of mission items
NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_RTL, NAV_LAND, NAV_TAKEOFF = 16, 17, 19, 20, 21, 22
NAV_DELAY, DO_JUMP, DO_CHANGE_SPEED, DO_SET_HOME, CONDITION_DELAY = 93, 177, 178, 179, 112
FENCE_RETURN, FENCE_POLY_IN, FENCE_POLY_OUT, FENCE_CIRCLE_IN, FENCE_CIRCLE_OUT = 5000, 5001, 5002, 5003, 5004
RALLY_POINT = 5100
FENCE_COMMANDS = frozenset({FENCE_RETURN, FENCE_POLY_IN, FENCE_POLY_OUT, FENCE_CIRCLE_IN, FENCE_CIRCLE_OUT})
# items with a position (lat/lon/alt) and items of frame MISSION (no position)
POSITION_COMMANDS = frozenset({NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_LAND, NAV_TAKEOFF})
NO_POSITION_COMMANDS = frozenset({NAV_RTL, NAV_DELAY, DO_JUMP, DO_CHANGE_SPEED, CONDITION_DELAY})


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One stored item (MISSION_ITEM_INT's fields; see the module docstring for units). The
    frame is kept as received in int or float flavour; ``to_message`` answers in the flavour
    asked for."""

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = 0

    @classmethod
    def from_message(cls, m) -> "MissionItem":
        """From a MISSION_ITEM_INT, or a legacy MISSION_ITEM (float degrees: x1e7, rounded;
        a non-finite or out-of-int32 x/y becomes a value :meth:`MissionRules.check` refuses)."""
        x, y = m.x, m.y
        if m.get_type() == "MISSION_ITEM":
            scale = 1e7 if m.frame != FRAME_MISSION else 1.0
            x, y = _to_int(x * scale), _to_int(y * scale)
        return cls(int(m.seq), int(m.frame), int(m.command), int(m.current), int(m.autocontinue),
                   float(m.param1), float(m.param2), float(m.param3), float(m.param4), int(x), int(y),
                   float(m.z), int(getattr(m, "mission_type", 0)))

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    def to_message(self, target_system: int, target_component: int, *, int_mode: bool = True,
                   int_frames: bool = True):
        """MISSION_ITEM_INT (``int_mode``) or the legacy float MISSION_ITEM to that target;
        ``int_frames``: MISSION_ITEM_INT carries the *_INT frames (PX4), else the frame as stored
        (ArduPilot)."""
        s = self.seq
        if int_mode:
            frame = _INT_FRAME.get(self.frame, self.frame) if int_frames else self.frame
            return mavlink.MAVLink_mission_item_int_message(
                target_system, target_component, s, frame, self.command, self.current, self.autocontinue,
                self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z, self.mission_type)
        frame = _FLOAT_FRAME.get(self.frame, self.frame)
        scale = 1e-7 if frame != FRAME_MISSION else 1.0
        return mavlink.MAVLink_mission_item_message(
            target_system, target_component, s, frame, self.command, self.current, self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, self.x * scale, self.y * scale, self.z,
            self.mission_type)


def _to_int(v: float) -> int:
    if not math.isfinite(v) or abs(v) > 2**31 - 1:
        return 2**31 - 1  # out of any latitude range: refused by MissionRules.check
    return int(round(v))


@dataclass(frozen=True, slots=True)
class MissionRules:
    """What one autopilot accepts in an upload.

    max_items: per MAV_MISSION_TYPE, the most items a MISSION_COUNT may announce (more: NO_SPACE).
    mission_commands / fence_commands / rally_commands: MAV_CMDs accepted per type (others
    UNSUPPORTED). home_item: item 0 of a mission is the home position (ArduPilot: uploaded,
    answered on download with the current home; never flown). item_seq_error: the answer to an
    item with an unexpected seq (None: ignored and re-requested, PX4; INVALID_SEQUENCE,
    ArduPilot). busy_result: the answer to a second partner's upload (PX4 ERROR, ArduPilot DENIED).
    retry_s / timeout_s: a requested item that does not come is requested again after
    ``retry_s``; the transfer is abandoned after ``timeout_s`` without a message from the partner
    (s, wall time: PX4 0.25 / 5, ArduPilot 1 / 8). cancel_on_timeout: ArduPilot then sends
    MISSION_ACK OPERATION_CANCELLED (PX4 only a STATUSTEXT). all_type: MISSION_CLEAR_ALL with
    MAV_MISSION_TYPE_ALL clears every plan (PX4; ArduPilot answers UNSUPPORTED). int_frames: a
    downloaded MISSION_ITEM_INT carries the *_INT frames (PX4), else the frame as uploaded.
    partial_writes: MISSION_WRITE_PARTIAL_LIST is served (ArduPilot; PX4 ignores it).
    circle_radius_check: a fence circle's radius must be > 0 (ArduPilot; PX4's mavlink_mission.cpp
    stores param1 unchecked: only a polygon's vertex count is checked).
    """

    max_items: dict = field(default_factory=dict)
    mission_commands: frozenset = frozenset()
    fence_commands: frozenset = FENCE_COMMANDS
    rally_commands: frozenset = frozenset({RALLY_POINT})
    home_item: bool = False
    item_seq_error: MissionResult | None = None
    busy_result: MissionResult = MissionResult.ERROR
    retry_s: float = 0.25
    timeout_s: float = 5.0
    cancel_on_timeout: bool = False
    all_type: bool = True
    int_frames: bool = True
    partial_writes: bool = False
    circle_radius_check: bool = True

    def limit(self, mission_type: int) -> int:
        return int(self.max_items.get(mission_type, 0))

    def check(self, item: MissionItem) -> MissionResult:
        """ACCEPTED, or why ``item`` is refused (the autopilot's MAV_MISSION_RESULT): a command
        of another plan (PX4: fence/rally items in a mission, ERROR), an unknown command
        (UNSUPPORTED), a frame it does not fly (UNSUPPORTED_FRAME), NaN altitude of a positioned
        item (INVALID_PARAM7), latitude/longitude out of range (INVALID_PARAM5_X / 6_Y), a polygon
        vertex count under 3 (ERROR; NaN INVALID_PARAM1) or, with ``circle_radius_check``, a
        circle radius not > 0 (INVALID_PARAM1)."""
        t, cmd = item.mission_type, item.command
        if t == MissionType.MISSION and self.home_item and item.seq == 0:
            return MissionResult.ACCEPTED  # ArduPilot: item 0 is home, overwritten by the real one
        allowed = {MissionType.MISSION: self.mission_commands, MissionType.FENCE: self.fence_commands,
                   MissionType.RALLY: self.rally_commands}.get(t, frozenset())
        if cmd not in allowed:
            if t == MissionType.MISSION and (cmd in FENCE_COMMANDS or cmd == RALLY_POINT):
                return MissionResult.ERROR  # PX4 mavlink_mission.cpp: "wrong item" hardening
            return MissionResult.UNSUPPORTED
        positioned = cmd not in NO_POSITION_COMMANDS
        if positioned:
            if item.frame not in GLOBAL_FRAMES:
                return MissionResult.UNSUPPORTED_FRAME
            if not abs(item.x) <= 900_000_000:
                return MissionResult.INVALID_PARAM5_X
            if not abs(item.y) <= 1_800_000_000:
                return MissionResult.INVALID_PARAM6_Y
            if not math.isfinite(item.z):
                return MissionResult.INVALID_PARAM7
        elif item.frame != FRAME_MISSION and item.frame not in GLOBAL_FRAMES:
            return MissionResult.UNSUPPORTED_FRAME
        if cmd in (FENCE_POLY_IN, FENCE_POLY_OUT) and not (math.isfinite(item.param1) and item.param1 >= 2.5):
            return MissionResult.INVALID_PARAM1 if not math.isfinite(item.param1) else MissionResult.ERROR
        if (self.circle_radius_check and cmd in (FENCE_CIRCLE_IN, FENCE_CIRCLE_OUT)
                and not (math.isfinite(item.param1) and item.param1 > 0)):
            return MissionResult.INVALID_PARAM1
        if cmd in (NAV_WAYPOINT, NAV_LOITER_TIME) and math.isfinite(item.param1) and item.param1 < 0:
            return MissionResult.INVALID_PARAM1  # a hold / loiter time (s) < 0; NaN is "not given"
        if cmd == DO_CHANGE_SPEED and not math.isfinite(item.param2):
            return MissionResult.INVALID_PARAM2  # the speed (m/s)
        return MissionResult.ACCEPTED


_FLOWN = frozenset({NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_RTL, NAV_LAND, NAV_TAKEOFF,
                    NAV_DELAY, DO_CHANGE_SPEED, DO_JUMP, CONDITION_DELAY, DO_SET_HOME})
# PX4: dataman's limits (DM_KEY_WAYPOINTS_OFFBOARD, DM_KEY_FENCE_POINTS, DM_KEY_SAFE_POINTS sizes)
PX4_RULES = MissionRules(
    max_items={MissionType.MISSION: 2000, MissionType.FENCE: 64, MissionType.RALLY: 8},
    mission_commands=_FLOWN, circle_radius_check=False)
# ArduPilot: storage-dependent limits (SITL-sized here), item 0 home, INVALID_SEQUENCE, DENIED when busy
ARDUPILOT_RULES = MissionRules(
    max_items={MissionType.MISSION: 700, MissionType.FENCE: 84, MissionType.RALLY: 20},
    mission_commands=_FLOWN, home_item=True, item_seq_error=MissionResult.INVALID_SEQUENCE,
    busy_result=MissionResult.DENIED, retry_s=1.0, timeout_s=8.0, cancel_on_timeout=True, all_type=False,
    int_frames=False, partial_writes=True)


class MissionStore:
    """The three plans, each a tuple of items with seq 0..n-1, replaced whole (an upload is
    committed only once complete, so a failed upload changes nothing), and the mission's current
    item. ``version[type]`` increments on every change (the executor restarts on a new mission)."""

    __slots__ = ("plans", "current", "version")

    def __init__(self) -> None:
        self.plans: dict[int, tuple[MissionItem, ...]] = {t: () for t in (0, 1, 2)}
        self.current = 0
        self.version = {0: 0, 1: 0, 2: 0}

    def items(self, mission_type: int) -> tuple[MissionItem, ...]:
        return self.plans.get(mission_type, ())

    def count(self, mission_type: int) -> int:
        return len(self.items(mission_type))

    def replace(self, mission_type: int, items: list[MissionItem] | tuple[MissionItem, ...]) -> None:
        """A new plan (items in seq order). The mission's current item is the one marked
        ``current`` (else 0; ArduPilot's first after home)."""
        self.plans[mission_type] = tuple(items)
        self.version[mission_type] += 1
        if mission_type == MissionType.MISSION:
            marked = [it.seq for it in items if it.current]
            self.current = marked[0] if marked else 0

    def clear(self, mission_type: int) -> None:
        self.replace(mission_type, ())

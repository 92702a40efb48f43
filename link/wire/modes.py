"""Flight-mode names <-> HEARTBEAT.custom_mode, as data (one table per autopilot).

PX4 packs its mode into ``custom_mode`` as ``union {uint16 reserved; uint8 main_mode; uint8 sub_mode}``,
i.e. ``custom_mode = main << 16 | sub << 24`` (PX4 ``px4_custom_mode.h``, MAVSDK ``px4_custom_mode.hpp``).
The mode is meaningful only when ``HEARTBEAT.base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1)``.
``MAV_CMD_DO_SET_MODE`` carries it as param1 = 1 (| 128 when armed), param2 = main, param3 = sub.

ArduPilot Copter (mavlink-notes part 3): ``custom_mode`` is the plain mode number (0 STABILIZE at
boot, 4 GUIDED, 5 LOITER, 6 RTL, 9 LAND, ...), DO_SET_MODE param1 = 1 (custom mode enabled; ArduPilot
ignores the armed bit, so none is sent), param2 = the number. It is the second :class:`ModeProfile`
instance below. The rest of what differs between the autopilots is in :mod:`link.profiles`.

Both ends use this module: the GCS session decodes HEARTBEATs and builds DO_SET_MODE with the
profiles, the emulator's personalities pack their own HEARTBEAT.custom_mode with the same packing.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Callable, Mapping

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12


class Px4MainMode(enum.IntEnum):
    """PX4 main modes (px4_custom_mode.h)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class Px4AutoSubMode(enum.IntEnum):
    """PX4 AUTO sub-modes (LOITER is shown as "HOLD" by PX4, QGC and MAVSDK)."""

    NONE = 0
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    RTGS = 7
    FOLLOW_TARGET = 8
    PRECLAND = 9


class CopterMode(enum.IntEnum):
    """The ArduCopter mode numbers the emulator flies or refuses by name (ArduCopter/mode.h);
    :data:`ARDUCOPTER_MODES` lists them all."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9


PX4_MAIN_MANUAL = int(Px4MainMode.MANUAL)
PX4_MAIN_ALTCTL = int(Px4MainMode.ALTCTL)
PX4_MAIN_POSCTL = int(Px4MainMode.POSCTL)
PX4_MAIN_AUTO = int(Px4MainMode.AUTO)
PX4_MAIN_ACRO = int(Px4MainMode.ACRO)
PX4_MAIN_OFFBOARD = int(Px4MainMode.OFFBOARD)
PX4_MAIN_STABILIZED = int(Px4MainMode.STABILIZED)
PX4_MAIN_RATTITUDE = int(Px4MainMode.RATTITUDE)
PX4_AUTO_READY = int(Px4AutoSubMode.READY)
PX4_AUTO_TAKEOFF = int(Px4AutoSubMode.TAKEOFF)
PX4_AUTO_LOITER = int(Px4AutoSubMode.LOITER)
PX4_AUTO_MISSION = int(Px4AutoSubMode.MISSION)
PX4_AUTO_RTL = int(Px4AutoSubMode.RTL)
PX4_AUTO_LAND = int(Px4AutoSubMode.LAND)
PX4_AUTO_RTGS = int(Px4AutoSubMode.RTGS)
PX4_AUTO_FOLLOW_TARGET = int(Px4AutoSubMode.FOLLOW_TARGET)
PX4_AUTO_PRECLAND = int(Px4AutoSubMode.PRECLAND)

# Name -> (main, sub). Names follow PX4's user-facing ones (QGC / MAVSDK FlightMode), upper case.
PX4_MODES: Mapping[str, tuple[int, int]] = MappingProxyType({
    "MANUAL": (PX4_MAIN_MANUAL, 0),
    "ALTCTL": (PX4_MAIN_ALTCTL, 0),
    "POSCTL": (PX4_MAIN_POSCTL, 0),
    "ORBIT": (PX4_MAIN_POSCTL, 1),
    "READY": (PX4_MAIN_AUTO, PX4_AUTO_READY),
    "TAKEOFF": (PX4_MAIN_AUTO, PX4_AUTO_TAKEOFF),
    "HOLD": (PX4_MAIN_AUTO, PX4_AUTO_LOITER),
    "MISSION": (PX4_MAIN_AUTO, PX4_AUTO_MISSION),
    "RTL": (PX4_MAIN_AUTO, PX4_AUTO_RTL),
    "LAND": (PX4_MAIN_AUTO, PX4_AUTO_LAND),
    "RTGS": (PX4_MAIN_AUTO, PX4_AUTO_RTGS),
    "FOLLOW": (PX4_MAIN_AUTO, PX4_AUTO_FOLLOW_TARGET),
    "PRECLAND": (PX4_MAIN_AUTO, PX4_AUTO_PRECLAND),
    "ACRO": (PX4_MAIN_ACRO, 0),
    "OFFBOARD": (PX4_MAIN_OFFBOARD, 0),
    "STABILIZED": (PX4_MAIN_STABILIZED, 0),
    "RATTITUDE": (PX4_MAIN_RATTITUDE, 0),
})


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """Pack a PX4 (main, sub) mode into HEARTBEAT.custom_mode (uint32)."""
    if not (0 <= main <= 255 and 0 <= sub <= 255):
        raise ValueError(f"PX4 main/sub mode must be 0..255, got main={main!r} sub={sub!r}")
    return (int(main) << 16) | (int(sub) << 24)


def px4_split(custom_mode: int) -> tuple[int, int]:
    """Unpack HEARTBEAT.custom_mode into PX4 (main, sub)."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


@dataclass(frozen=True)
class ModeProfile:
    """One autopilot's mode table: name <-> (DO_SET_MODE param2, param3), and the custom_mode packing.

    ``modes`` maps the display name to the DO_SET_MODE (param2, param3) pair; ``pack`` turns that pair
    into HEARTBEAT.custom_mode. ``main_only`` lists param2 values whose param3 is not part of the mode
    (PX4 leaves the sub-mode byte 0 there, but a stray value must still decode to the main mode).
    ``armed_flag``: DO_SET_MODE param1 carries MAV_MODE_FLAG_SAFETY_ARMED (128) while armed, as
    MAVSDK sends it to PX4; ArduPilot reads only the custom-mode bit, so its profile sends 1.
    """

    name: str
    autopilots: frozenset[int]
    modes: Mapping[str, tuple[int, int]]
    pack: Callable[[int, int], int]
    unpack: Callable[[int], tuple[int, int]]
    main_only: frozenset[int] = field(default=frozenset(), repr=False)
    armed_flag: bool = True
    _by_pair: Mapping[tuple[int, int], str] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        by_pair: dict[tuple[int, int], str] = {}
        for mode_name, pair in self.modes.items():
            if pair in by_pair:
                raise ValueError(f"{self.name}: modes {by_pair[pair]!r} and {mode_name!r} share {pair}")
            by_pair[pair] = mode_name
        object.__setattr__(self, "_by_pair", MappingProxyType(by_pair))

    def decode(self, base_mode: int, custom_mode: int) -> str:
        """Display name of a HEARTBEAT's mode; "UNKNOWN" if custom mode is not enabled, else a hex tag."""
        if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return "UNKNOWN"
        main, sub = self.unpack(custom_mode)
        name = self._by_pair.get((main, sub))
        if name is None and main in self.main_only:
            name = self._by_pair.get((main, 0))
        return name if name is not None else f"CUSTOM(0x{custom_mode:08x})"

    def pair(self, mode_name: str) -> tuple[int, int]:
        """DO_SET_MODE (param2, param3) for a mode name (case-insensitive); ValueError if unknown."""
        try:
            return self.modes[mode_name.upper()]
        except KeyError:
            raise ValueError(
                f"unknown {self.name} mode {mode_name!r}; known: {', '.join(sorted(self.modes))}"
            ) from None

    def encode(self, mode_name: str) -> int:
        """HEARTBEAT.custom_mode for a mode name."""
        return self.pack(*self.pair(mode_name))

    def set_mode_params(self, mode_name: str, armed: bool) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE (param1, param2, param3) as MAVSDK sends them."""
        main, sub = self.pair(mode_name)
        base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if armed and self.armed_flag else 0)
        return float(base), float(main), float(sub)


PX4 = ModeProfile(
    name="px4",
    autopilots=frozenset({MAV_AUTOPILOT_PX4}),
    modes=PX4_MODES,
    pack=px4_custom_mode,
    unpack=px4_split,
    main_only=frozenset(m for m in range(256) if m != PX4_MAIN_AUTO),
)

# ArduCopter mode numbers (ArduCopter/mode.h, ``enum class Mode::Number``).
ARDUCOPTER_MODES: Mapping[str, tuple[int, int]] = MappingProxyType({
    name: (number, 0) for name, number in (
        ("STABILIZE", 0), ("ACRO", 1), ("ALT_HOLD", 2), ("AUTO", 3), ("GUIDED", 4), ("LOITER", 5),
        ("RTL", 6), ("CIRCLE", 7), ("LAND", 9), ("DRIFT", 11), ("SPORT", 13), ("FLIP", 14),
        ("AUTOTUNE", 15), ("POSHOLD", 16), ("BRAKE", 17), ("THROW", 18), ("AVOID_ADSB", 19),
        ("GUIDED_NOGPS", 20), ("SMART_RTL", 21), ("FLOWHOLD", 22), ("FOLLOW", 23), ("ZIGZAG", 24),
        ("SYSTEMID", 25), ("AUTOROTATE", 26), ("AUTO_RTL", 27), ("TURTLE", 28),
    )
})


def ardupilot_custom_mode(number: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of an ArduPilot mode: the mode number itself (``sub`` is unused, 0)."""
    if not 0 <= number <= 0xFFFFFFFF or sub != 0:
        raise ValueError(f"ArduPilot mode number must be 0..2**32-1 with no sub-mode, got {number!r}/{sub!r}")
    return int(number)


def ardupilot_split(custom_mode: int) -> tuple[int, int]:
    """(mode number, 0) of an ArduPilot HEARTBEAT.custom_mode."""
    return int(custom_mode), 0


ARDUPILOT = ModeProfile(
    name="ardupilot",
    autopilots=frozenset({MAV_AUTOPILOT_ARDUPILOTMEGA}),
    modes=ARDUCOPTER_MODES,
    pack=ardupilot_custom_mode,
    unpack=ardupilot_split,
    armed_flag=False,
)

# Autopilot id -> profile. Unknown autopilots (incl. GENERIC) decode with the PX4 layout, as MAVSDK does.
PROFILES: Mapping[int, ModeProfile] = MappingProxyType({MAV_AUTOPILOT_PX4: PX4,
                                                        MAV_AUTOPILOT_ARDUPILOTMEGA: ARDUPILOT})


def profile_for(autopilot: int) -> ModeProfile:
    """The mode profile of a HEARTBEAT.autopilot value (PX4 layout by default)."""
    return PROFILES.get(autopilot, PX4)


def decode_mode(autopilot: int, base_mode: int, custom_mode: int) -> str:
    """Display name of a HEARTBEAT's mode for that autopilot."""
    return profile_for(autopilot).decode(base_mode, custom_mode)


"""Flies a stored mission (PX4 AUTO.MISSION, ArduPilot AUTO) with the emulator's onboard position
controller (:class:`~sim_vehicle.autopilot.Autopilot`): each item becomes one of the modes the
Autopilot already flies, so the mission is as smooth (and as limited) as TAKEOFF/HOLD/LAND/RTL.

- NAV_TAKEOFF: climb (TAKEOFF) to its altitude above home; done within ``takeoff_tol_m``.
- NAV_WAYPOINT: fly to the point (HOLD with a go-to target at the Autopilot's target speeds,
  yaw param4 deg if given, else facing the point); reached inside the acceptance radius (PX4: param2 if > 0, else
  NAV_ACC_RAD, and within NAV_MC_ALT_RAD vertically; ArduPilot: WPNAV_RADIUS, 3-D), then held
  param1 s (hold time).
- NAV_LOITER_TIME: as a waypoint, then held param1 s; NAV_LOITER_UNLIM: held for ever.
- NAV_LAND: fly to the point at the current altitude (lat/lon 0: here), then LAND; the mission is
  complete once landed. NAV_RETURN_TO_LAUNCH: RTL (``rtl_switches_mode``: PX4 leaves the mission
  for its RTL mode; ArduPilot flies it inside AUTO). Positioned items with lat = lon = 0 act
  where the vehicle is (ArduPilot's convention, PX4's for takeoff/land).
- DO_CHANGE_SPEED: param2 (m/s, > 0) becomes the horizontal speed of the following legs
  (-1 / 0: back to the default); DO_JUMP: to param1, param2 times (-1: for ever);
  NAV_DELAY / CONDITION_DELAY: hold param1 s.
- Landed at the start with a first item that is not a take-off, PX4 climbs to MIS_TAKEOFF_ALT
  first (its implicit take-off); ArduPilot refuses AUTO on the ground then (the personality).
- Mission end (no land or RTL item): hold the last point, still in the mission mode (PX4
  "Mission finished, loitering"; ArduCopter's AUTO loiters). ``reached`` is the last item
  completed and ``reached_log`` every completion in order (MISSION_ITEM_REACHED; a DO_JUMP is
  not reported), ``current`` the one flown (MISSION_CURRENT).

Pure: sim time in, Autopilot mode out; no MAVLink, no sockets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable

from sim_vehicle.autopilot import Autopilot, PositionTarget
from sim_vehicle.mission_items import (
    CONDITION_DELAY,
    DO_CHANGE_SPEED,
    DO_JUMP,
    NAV_DELAY,
    NAV_LAND,
    NAV_LOITER_TIME,
    NAV_LOITER_UNLIM,
    NAV_RTL,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
    MissionItem,
)
from sim_vehicle.personality.common import FlightMode

__all__ = ["ExecutorConfig", "MissionExecutor"]

_NAN = math.nan


@dataclass(frozen=True, slots=True)
class ExecutorConfig:
    """How one autopilot flies a mission (m, s).

    acceptance_radius_m [NAV_ACC_RAD / WPNAV_RADIUS]; item_radius: a waypoint's param2 > 0
    replaces it (PX4); alt_radius_m [NAV_MC_ALT_RAD] the vertical acceptance (None: the
    acceptance radius applies in 3-D, ArduPilot); takeoff_tol_m: a take-off is done this close
    below its altitude; implicit_takeoff_m [MIS_TAKEOFF_ALT]: landed at the start without a
    take-off item, climb this high first (None: no implicit take-off); first_seq: the first item
    flown (ArduPilot's item 0 is home); rtl_switches_mode: an RTL item ends the mission in the
    autopilot's RTL mode (PX4) instead of flying RTL inside it; announce: ArduPilot's "Mission: N
    <command>" STATUSTEXT as each item starts; face_waypoint: without a yaw (param4 NaN) a
    waypoint is flown nose first (PX4 MPC_YAW_MODE 0, ArduCopter WP_YAW_BEHAVIOR 2), unless it is
    closer than face_min_m.
    """

    acceptance_radius_m: float = 10.0
    item_radius: bool = True
    alt_radius_m: float | None = 0.8
    takeoff_tol_m: float = 0.1
    implicit_takeoff_m: float | None = 1.0
    first_seq: int = 0
    rtl_switches_mode: bool = True
    announce: bool = False
    face_waypoint: bool = True
    face_min_m: float = 1.0


_NAMES = {NAV_WAYPOINT: "WP", NAV_TAKEOFF: "Takeoff", NAV_LAND: "Land", NAV_RTL: "RTL", NAV_LOITER_TIME: "LoitTime",
          NAV_LOITER_UNLIM: "LoitUnlim", DO_CHANGE_SPEED: "ChangeSpeed", DO_JUMP: "Jump", NAV_DELAY: "Delay",
          CONDITION_DELAY: "CondDelay"}


class MissionExecutor:
    """Runs the items of one mission. ``start(items, seq)``, then ``step`` each control period
    while the mission mode is on; ``pause()`` when it is left (``current`` is kept: the mission
    resumes there). ``events`` collects (severity name, text) for STATUSTEXT; ``mode_request`` is
    a mode the personality should switch to (PX4's RTL item), taken by the personality."""

    __slots__ = ("config", "ap", "to_local", "items", "current", "reached", "reached_log", "finished", "running",
                 "events",
                 "mode_request", "landing", "_phase", "_t_hold", "_point", "_jumps", "_default_speed",
                 "_implicit")

    def __init__(self, autopilot: Autopilot, to_local: Callable[[MissionItem], tuple[float, float, float]],
                 config: ExecutorConfig | None = None) -> None:
        self.config = config if config is not None else ExecutorConfig()
        self.ap = autopilot
        self.to_local = to_local  # item -> (x north, y east, h up) m around home
        self.items: tuple[MissionItem, ...] = ()
        self.current = 0
        self.reached = -1
        self.reached_log: list[int] = []  # items completed since the caller last emptied it, in order
        self.finished = False
        self.running = False
        self.events: list[tuple[str, str]] = []
        self.mode_request: FlightMode | None = None
        self.landing = False  # the Autopilot descends to land (the land detector's "commanded down")
        self._phase = ""
        self._t_hold = 0.0
        self._point: tuple[float, float, float] | None = None
        self._jumps: dict[int, int] = {}
        self._default_speed = autopilot.config.target_xy_speed_m_s
        self._implicit = False

    def set_config(self, config: ExecutorConfig) -> None:
        self.config = config

    # ---- control -------------------------------------------------------------------------
    def load(self, items: tuple[MissionItem, ...], current: int) -> None:
        """A new mission (not yet flown): items as stored, ``current`` the item to start at."""
        self.items = items
        self.current = max(current, self.config.first_seq) if items else 0
        self.reached = -1
        self.reached_log.clear()
        self.finished = False
        self.running = False
        self.landing = False
        self._jumps = {}
        self._restore_speed()

    def set_current(self, seq: int) -> None:
        """Jump to item ``seq`` (MISSION_SET_CURRENT): flown from its start."""
        self.current = max(seq, self.config.first_seq)
        self.finished = False
        if self.running:
            self._begin(None)

    def pause(self) -> None:
        """The mission mode was left: stop flying (the Autopilot's next mode captures afresh)."""
        if self.running:
            self.running = False
            self.landing = False
            self.ap.set_hold_target(None)
            self.ap.recapture()

    def reset_after_landing(self) -> None:
        """Disarmed after a finished mission: back to its first item (PX4 resets the mission)."""
        if self.finished:
            self.load(self.items, self.config.first_seq)

    @property
    def has_items(self) -> bool:
        return len(self.items) > self.config.first_seq

    def _restore_speed(self) -> None:
        if self.ap.config.target_xy_speed_m_s != self._default_speed:
            self.ap.set_config(replace(self.ap.config, target_xy_speed_m_s=self._default_speed))

    # ---- one period ----------------------------------------------------------------------
    def step(self, t_s: float, x: float, y: float, h: float, landed: bool, dt: float) -> FlightMode:
        """The Autopilot mode for this period, from the measured position (m: x north, y east,
        h up) and the land detector."""
        if not self.running:
            self.running = True
            self._implicit = (landed and self.config.implicit_takeoff_m is not None and self.has_items
                              and not self.finished and self._item().command != NAV_TAKEOFF)
            self._begin((x, y, h))
        if self._implicit:
            target = self.config.implicit_takeoff_m or 1.0
            self.ap.set_takeoff_altitude(max(target, h + target) if landed else max(target, h))
            if h >= self.ap.takeoff_altitude_m - self.config.takeoff_tol_m:
                self._implicit = False
                self._begin((x, y, h))
            return FlightMode.TAKEOFF
        for _ in range(8):  # DO items complete at once; a few in a row in one period
            if self.finished or not self.has_items:
                return self._hold_last()
            mode = self._fly(t_s, x, y, h, landed, dt)
            if mode is not None:
                return mode
        return FlightMode.HOLD

    def _item(self) -> MissionItem:
        return self.items[min(self.current, len(self.items) - 1)]

    def _begin(self, here: tuple[float, float, float] | None) -> None:
        """Start the current item: its phase and target point."""
        self._phase = "go"
        self._t_hold = 0.0
        self._point = None
        self.landing = False
        if not self.has_items or self.finished:
            return
        it = self._item()
        if self.config.announce:
            self.events.append(("INFO", f"Mission: {it.seq} {_NAMES.get(it.command, str(it.command))}"))
        if it.command in (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LOITER_UNLIM, NAV_LAND, NAV_TAKEOFF):
            px, py, ph = self.to_local(it)
            if it.x == 0 and it.y == 0:
                ref = self.ap.reference
                px, py = (ref[0], ref[1]) if here is None else (here[0], here[1])
            self._point = (px, py, ph)
            if it.command == NAV_TAKEOFF:
                self.ap.set_takeoff_altitude(max(ph, 0.1))
            elif it.command != NAV_LAND:
                yaw = math.radians(it.param4) if math.isfinite(it.param4) else self._heading_to(px, py, here)
                self.ap.set_hold_target(PositionTarget(x_m=px, y_m=py, z_m=-ph, yaw_rad=yaw))

    def _reach(self, seq: int) -> None:
        self.reached = seq
        self.reached_log.append(seq)

    def _heading_to(self, px: float, py: float, here: tuple[float, float, float] | None) -> float:
        """The yaw (rad) that faces (px, py) from where the vehicle is (PX4 MPC_YAW_MODE 0,
        ArduCopter WP_YAW_BEHAVIOR 2: the nose towards the waypoint); NaN (hold the heading) when
        ``face_waypoint`` is off or the point is closer than ``face_min_m``."""
        if not self.config.face_waypoint:
            return _NAN
        x, y = (here[0], here[1]) if here is not None else self.ap.reference[:2]
        if math.hypot(px - x, py - y) < self.config.face_min_m:
            return _NAN
        return math.atan2(py - y, px - x)

    def _advance(self, report: bool = True) -> None:
        """The current item is complete: report it (not a DO_JUMP) and go to the next (or finish)."""
        it = self._item()
        if report:
            self._reach(it.seq)
        nxt = self.current + 1
        if nxt >= len(self.items):
            self.finished = True
            self.landing = False
            self.events.append(("INFO", "Mission finished, loitering"))
            return
        self.current = nxt
        self._begin(None)

    def _hold_last(self) -> FlightMode:
        if self._point is not None and self._phase != "held":
            self._phase = "held"
            px, py, ph = self._point
            self.ap.set_hold_target(PositionTarget(x_m=px, y_m=py, z_m=-ph))
        return FlightMode.LAND if self.landing else FlightMode.HOLD

    def _within(self, it: MissionItem, x: float, y: float, h: float) -> bool:
        px, py, ph = self._point
        c = self.config
        r = it.param2 if (c.item_radius and it.command == NAV_WAYPOINT and math.isfinite(it.param2)
                          and it.param2 > 0) else c.acceptance_radius_m
        dxy = math.hypot(x - px, y - py)
        if c.alt_radius_m is None:
            return math.hypot(dxy, h - ph) <= r
        return dxy <= r and abs(h - ph) <= c.alt_radius_m

    def _fly(self, t_s: float, x: float, y: float, h: float, landed: bool, dt: float) -> FlightMode | None:
        """This period of the current item: its Autopilot mode, or None if it completed now (the
        next one starts at once)."""
        it = self._item()
        cmd = it.command
        if cmd == NAV_TAKEOFF:
            if h >= self.ap.takeoff_altitude_m - self.config.takeoff_tol_m:
                px, py, ph = self._point
                self._point = (x, y, max(ph, h))
                self._advance()
                return None
            return FlightMode.TAKEOFF
        if cmd in (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LOITER_UNLIM):
            if self._phase == "go":
                if not self._within(it, x, y, h):
                    return FlightMode.HOLD
                self._phase = "hold"
            if cmd == NAV_LOITER_UNLIM:
                return FlightMode.HOLD
            hold_s = it.param1 if math.isfinite(it.param1) else 0.0
            self._t_hold += dt
            if self._t_hold >= hold_s - 1e-9:
                self._advance()
                return None
            return FlightMode.HOLD
        if cmd == NAV_LAND:
            px, py, ph = self._point
            if self._phase == "go":
                if math.hypot(x - px, y - py) > max(self.config.takeoff_tol_m * 2.0, 0.2) and not landed:
                    self.ap.set_hold_target(PositionTarget(x_m=px, y_m=py, z_m=-h))
                    return FlightMode.HOLD
                self._phase = "land"
            self.landing = True  # also once landed: the commander's landed-in-LAND disarm rule
            if landed and not self.finished:
                self._point = (x, y, h)
                self._reach(it.seq)
                self.finished = True
                return FlightMode.LAND
            return FlightMode.LAND
        if cmd == NAV_RTL:
            if self.config.rtl_switches_mode:
                self._reach(it.seq)
                self.finished = True
                self.mode_request = FlightMode.RTL
                return FlightMode.RTL
            self.landing = self.ap.rtl_phase == "land"
            if landed and self._phase == "rtl":
                self.landing = True
                self._reach(it.seq)
                self.finished = True
                self._point = (x, y, h)
                return FlightMode.RTL
            self._phase = "rtl"
            return FlightMode.RTL
        if cmd in (NAV_DELAY, CONDITION_DELAY):
            if self._point is None:
                self._point = (x, y, h)
                self.ap.set_hold_target(PositionTarget(x_m=x, y_m=y, z_m=-h))
            self._t_hold += dt
            if self._t_hold >= (it.param1 if math.isfinite(it.param1) else 0.0) - 1e-9:
                self._advance()
                return None
            return FlightMode.HOLD
        if cmd == DO_CHANGE_SPEED:
            v = it.param2
            if v > 0:
                self.ap.set_config(replace(self.ap.config, target_xy_speed_m_s=min(v, 20.0)))
            else:
                self._restore_speed()
            self._advance()
            return None
        if cmd == DO_JUMP:
            target, repeat = as_seq(it.param1), it.param2
            left = self._jumps.setdefault(it.seq, int(repeat) if math.isfinite(repeat) else 0)
            if target is not None and self.config.first_seq <= target < len(self.items) and left != 0:
                self._jumps[it.seq] = left - 1 if left > 0 else left
                self.current = target
                self._begin(None)
                return None
            self._advance(report=False)
            return None
        self._advance()  # a command the rules accept but nothing flies (none today)
        return None


def as_seq(v: float) -> int | None:
    return int(v) if math.isfinite(v) and v == int(v) and v >= 0 else None

"""What both personalities share around missions: the stored plans, the executor that flies the
mission, the geofence and the injected failures, and the answers the mission protocol asks for
(:mod:`sim_vehicle.mission_protocol`). Mixed into :class:`~sim_vehicle.personality.base.
Personality`; each personality says how its mission mode is called, what its parameters are and
which action a fence breach or a lost position takes (the ``*_action`` hooks)."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

from link.transport import mavlink
from sim_vehicle.failure_injection import FailedMotorsMixer, FailureInjector
from sim_vehicle.geofence import FenceLimits, Geofence
from sim_vehicle.gps import geodetic_to_ned
from sim_vehicle.manual_control import Sticks, StickConfig, altitude_mode_target, position_mode_target
from sim_vehicle.mission_executor import ExecutorConfig, MissionExecutor
from sim_vehicle.mission_items import PX4_RULES, RELATIVE_FRAMES, MissionItem, MissionRules, MissionStore, MissionType
from sim_vehicle.personality.common import CommandResult, FlightMode, Severity

if TYPE_CHECKING:
    from controllers.types import StateEstimate

__all__ = ["MissionSupport", "MISSION_STATE"]

# MISSION_STATE values (MISSION_CURRENT.mission_state)
MISSION_STATE = {"none": 1, "not_started": 2, "active": 3, "paused": 4, "complete": 5}
_NO_GPS = frozenset({mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT})
_NO_BATTERY = frozenset({mavlink.MAVLINK_MSG_ID_BATTERY_STATUS})


class MissionSupport:
    """The mission/fence/failure state of a personality (``missions``, ``mission``, ``geofence``,
    ``failures``); ``init_missions()`` at the end of the personality's construction."""

    mission_rules: MissionRules = PX4_RULES
    failure_injection = True  # MAV_CMD_INJECT_FAILURE exists (PX4; ArduPilot: UNSUPPORTED)

    # ---- set-up -----------------------------------------------------------------------------
    def init_missions(self) -> None:
        self.missions = MissionStore()
        # defaults until the subclass, constructed, calls reload_limits() with its parameters
        self.mission = MissionExecutor(self.autopilot, self.item_to_local, ExecutorConfig())
        self.geofence = Geofence(FenceLimits())
        self.failures = FailureInjector()
        self._bat_saved: float | None = None
        self._in_mission = False
        self.sticks = Sticks()  # the newest MANUAL_CONTROL (centred, never received, at boot)
        self.sticks_cfg = self.default_stick_config()
        self._gps_frozen: "StateEstimate | None" = None  # the fix an injected "GPS stuck" repeats
        self.autopilot.rtl_destination = self.rtl_destination

    def rtl_destination(self, x_m: float, y_m: float) -> tuple[float, float]:
        """Where RTL returns from (x, y) (NED m): the nearest of home and the rally points (PX4
        RTL_TYPE 0 "closest safe point"; ArduCopter with rally points, RALLY_INCL_HOME 1). Only
        the horizontal point is used: the altitudes stay RTL's own."""
        best, dist = (0.0, 0.0), math.hypot(x_m, y_m)
        for it in self.missions.items(MissionType.RALLY):
            px, py, _ = self.item_to_local(it)
            d = math.hypot(x_m - px, y_m - py)
            if d < dist:
                best, dist = (px, py), d
        return best

    # ---- manual control ---------------------------------------------------------------------
    def manual_input(self, sticks: Sticks) -> None:
        """A MANUAL_CONTROL (valid): the sticks the manual modes fly."""
        self.sticks = sticks
        self.commander.manual_t_s = sticks.t_s

    def stick_config(self) -> StickConfig:
        """Stick limits (``sticks_cfg``, the personality's stick parameters)."""
        return self.sticks_cfg

    def default_stick_config(self) -> StickConfig:
        """The Autopilot's target speeds and tilt (the Mambo's, not a 2 kg quad's)."""
        a = self.autopilot.config
        return StickConfig(max_xy_speed_m_s=a.target_xy_speed_m_s, max_up_m_s=a.target_up_speed_m_s,
                           max_down_m_s=a.target_down_speed_m_s, max_tilt_rad=a.max_tilt_rad)

    def set_stick_config(self, **change: float) -> None:
        """A stick parameter changed (a StickConfig field, SI)."""
        self.sticks_cfg = replace(self.sticks_cfg, **change)

    def stick_target(self, altitude_mode: bool, est: "StateEstimate", sticks: Sticks | None = None):
        """The PositionTarget of the manual position (or altitude) mode from the sticks."""
        s = self.sticks if sticks is None else sticks
        yaw = est.yaw_rad if math.isfinite(est.yaw_rad) else 0.0
        if altitude_mode:
            return altitude_mode_target(s, yaw, self.config.vehicle.gravity_m_s2, self.stick_config())
        return position_mode_target(s, yaw, self.stick_config())

    def executor_config(self) -> ExecutorConfig:
        """How this autopilot flies a mission (its parameters)."""
        return ExecutorConfig()

    def fence_limits(self) -> FenceLimits:
        """The geofence limits from this autopilot's parameters."""
        return FenceLimits()

    def reload_limits(self) -> None:
        """A mission or fence parameter changed."""
        self.mission.set_config(self.executor_config())
        self.geofence.limits = self.fence_limits()

    def item_to_local(self, it: MissionItem) -> tuple[float, float, float]:
        """(x north, y east, h up) m around home of a positioned item: relative frames take z
        as the height above home, the others as AMSL."""
        cfg = self.config
        x, y, _ = geodetic_to_ned(it.lat_deg, it.lon_deg, cfg.home_alt_m, cfg.home_lat_deg, cfg.home_lon_deg,
                                  cfg.home_alt_m)
        h = it.z if it.frame in RELATIVE_FRAMES else it.z - cfg.home_alt_m
        return x, y, h

    # ---- what the mission protocol asks -------------------------------------------------------
    def plan_changed(self, mission_type: int) -> None:
        """A plan was uploaded or cleared: reload the fence, restart the mission from its current
        item (a mission in flight flies the new one from there)."""
        if mission_type == MissionType.FENCE:
            self.geofence.load(self.missions.items(MissionType.FENCE), self.item_to_local)
            return
        if mission_type != MissionType.MISSION:
            return
        was_running = self.mission.running
        self.mission.load(self.missions.items(MissionType.MISSION), self.missions.current)
        if was_running:
            self.autopilot.recapture()
        self.mission_available_changed()

    def mission_available_changed(self) -> None:
        """The mission was replaced (PX4's commander needs to know whether one exists)."""

    def set_mission_current(self, seq: int) -> None:
        self.missions.current = seq
        self.mission.set_current(seq)

    def mission_reached(self) -> int:
        """The last item completed (-1: none yet)."""
        return self.mission.reached

    def pop_mission_reached(self) -> list[int]:
        """The items completed since the last call, in order (each one MISSION_ITEM_REACHED)."""
        log = self.mission.reached_log
        out = log[:]
        log.clear()
        return out

    def mission_status(self) -> tuple[int, int, int, int]:
        """(seq, total, MISSION_STATE, mission_mode) of MISSION_CURRENT."""
        ex, store = self.mission, self.missions
        n = store.count(MissionType.MISSION)
        home = 1 if self.mission_rules.home_item else 0
        total = max(0, n - home)
        if total == 0:
            return 0, 0, MISSION_STATE["none"], 2 - int(self.mission_mode_active())
        if ex.finished:
            state = "complete"
        elif ex.running:
            state = "active"
        elif ex.reached >= 0:
            state = "paused"
        else:
            state = "not_started"
        seq = ex.current if ex.items else store.current
        return seq, total, MISSION_STATE[state], 1 if self.mission_mode_active() else 2

    def mission_mode_active(self) -> bool:
        """Whether the mission mode (PX4 AUTO.MISSION, ArduPilot AUTO) is on."""
        return False

    def mission_current_streamed(self) -> bool:
        """Whether MISSION_CURRENT streams at 1 Hz (PX4 always; ArduPilot in its EXT_STAT group,
        only when the SRn_ streams run). A change is announced at once either way."""
        return True

    def mission_start_command(self, t_s: float, p: tuple) -> CommandResult:
        """MAV_CMD_MISSION_START (300)."""
        return CommandResult.UNSUPPORTED

    # ---- flying -------------------------------------------------------------------------------
    def fly_mission(self, est: "StateEstimate") -> FlightMode:
        """This period of the mission mode: the Autopilot mode to fly (the executor's)."""
        c, ex = self.commander, self.mission
        if not c.armed:
            if ex.running:
                self.leave_mission()
            ex.reset_after_landing()
            return FlightMode.HOLD
        self._in_mission = True
        mode = ex.step(self.vehicle.t_s, est.x_m, est.y_m, -est.z_m, c.landed, self.dt_s)
        c.auto_descending = ex.landing
        for sev, text in ex.events:
            self.event(Severity[sev], text)
        ex.events.clear()
        if ex.mode_request is not None:
            req, ex.mode_request = ex.mode_request, None
            self.mission_mode_request(req)
        return mode

    def leave_mission(self) -> None:
        """The mission mode was left (or the vehicle disarmed): stop the executor."""
        self._in_mission = False
        self.mission.pause()
        self.commander.auto_descending = False

    def mission_mode_request(self, mode: FlightMode) -> None:
        """An item asks for another mode (PX4's RTL item)."""

    # ---- failures and the fence, every period -------------------------------------------------
    def hidden_by_failures(self) -> frozenset[int]:
        f = self.failures
        hidden = _NO_GPS if not f.gps_ok else frozenset()
        return hidden | _NO_BATTERY if f.battery_off else hidden

    def gps_estimate(self, est: "StateEstimate") -> "StateEstimate":
        """What the GPS reports from (GPS_RAW_INT, GLOBAL_POSITION_INT): the estimate, or the one
        frozen when a "GPS stuck" failure was injected."""
        if not self.failures.gps_stuck:
            self._gps_frozen = None
            return est
        if self._gps_frozen is None:
            self._gps_frozen = est
        return self._gps_frozen

    def critical_battery_fraction(self) -> float:
        """The remaining fraction at which this autopilot's battery is critical (PX4 BAT_CRIT_THR)."""
        return 0.07

    def safety_checks(self, est: "StateEstimate") -> None:
        """Injected failures take effect; the fence is checked (armed in the air)."""
        f, b, c = self.failures, self.battery, self.commander
        if f.battery_wrong and self._bat_saved is None:
            self._bat_saved = b.remaining
            b.reset(max(0.0, self.critical_battery_fraction() - 0.01))
        elif not f.battery_wrong and self._bat_saved is not None:
            b.reset(min(1.0, max(0.0, self._bat_saved)))  # the true charge (the drain meanwhile is lost)
            self._bat_saved = None
            self.battery_level = 0
        v = self.vehicle
        off = f.motors_off
        wrapped = isinstance(v.mixer, FailedMotorsMixer)
        if off and (not wrapped or v.mixer.off != off):
            v.mixer = FailedMotorsMixer(v.mixer.inner if wrapped else v.mixer, off)
        elif not off and wrapped:
            v.mixer = v.mixer.inner
        flying = c.armed and not c.landed
        if not f.gps_ok and flying and self.needs_position():
            self.position_lost_action()
        h = -est.z_m
        if math.isfinite(h):
            reason = self.geofence.update(est.x_m, est.y_m, h, flying)
            if reason:
                self.fence_breach_action(reason)

    def fence_status(self) -> tuple[bool, bool, bool]:
        """SYS_STATUS's GEOFENCE bits: (present: a fence is configured, enabled, breached now)."""
        g = self.geofence
        lim = g.limits
        present = bool(g.polygons or g.circles or lim.max_hor_m or lim.max_ver_m)
        return present, present and lim.enabled, bool(g.breached)

    def needs_position(self) -> bool:
        """Whether the current mode flies on the position estimate (a GPS loss lands)."""
        return False

    def position_lost_action(self) -> None:
        """GPS lost while a position mode flies: land."""

    def fence_breach_action(self, reason: str) -> None:
        """A fence breach started: the configured action."""

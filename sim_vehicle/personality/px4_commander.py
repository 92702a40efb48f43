"""The PX4 personality's commander: arming, flight modes, failsafes, land detector.

Pure: no MAVLink, no sockets, no clocks. Every call takes the simulated time ``t_s`` (s), so the
whole state machine is deterministic and testable with injected time (as PX4's failsafe_test).
Integers that go on the wire (custom_mode, MAV_RESULT, MAV_LANDED_STATE, MAV_SEVERITY, MAV_STATE)
carry the MAVLink values so the server copies them without a table.

PX4 behaviour copied (reference/mavlink-notes.md, part 1 §2 and part 2 §3):

- ``custom_mode = main << 16 | sub << 24`` (OFFBOARD 6; AUTO 4 with TAKEOFF 2, LOITER 3 = HOLD,
  LAND 6). The boot mode is HOLD.
- OFFBOARD is accepted only while the setpoint stream is alive: a setpoint within the last
  ``proof_of_life_s`` (1 s) and a rate above ``min_stream_rate_hz`` (2 Hz), where a lone fresh
  setpoint counts as a starting stream (MAVSDK's set_*() then start()); otherwise
  TEMPORARILY_REJECTED (MAVSDK reports COMMAND_DENIED).
- Offboard loss: no setpoint for ``COM_OF_LOSS_T`` (1.0 s) while in OFFBOARD -> the
  ``COM_OBL_RC_ACT`` action, not deferred: 0 (PX4's default, Position mode) has no RC to fly
  with and falls back to RTL (failsafe.cpp checkModeFallback; PX4 SITL without RC measured
  AUTO.RTL; the emulator's default as PX4's), 3 RTL, 4 Land, 5 Hold.
- Disarming (also forced, also by a crash): with ``px4_mode_after_disarm`` (PX4's behaviour)
  the mode returns to the last mode the user chose that does not prevent arming
  (UserModeIntention ``_nav_state_after_disarming``: HOLD or OFFBOARD, never LAND, RTL or
  TAKEOFF), so a vehicle flown in OFFBOARD that lands and disarms reads OFFBOARD again, as PX4
  SITL showed (custom_mode 393216 disarmed after LAND), and a disarmed OFFBOARD stays OFFBOARD
  (no failsafe acts while disarmed); armed state, not the mode, says whether setpoints are
  flown. Without it (the emulator's default) a disarm leaves OFFBOARD/LAND/RTL/TAKEOFF for HOLD.
- Land detector (PX4 ``MulticopterLandDetector``): ground contact (no vertical movement
  |vz| < LNDMC_Z_VEL_MAX 0.25 m/s, near the ground, low thrust or commanded descent) held 350 ms,
  then maybe-landed (also minimal thrust, no rotation above LNDMC_ROT_MAX 20 deg/s) held 250 ms,
  then landed held 300 ms. Rising edges are delayed, falling edges immediate. A disarmed vehicle
  is landed.
- Auto-disarm ``COM_DISARM_LAND`` (2 s) after landing, ``COM_DISARM_PRFLT`` (10 s) when armed but
  never taken off; a negative value disables either.
- EXTENDED_SYS_STATE.landed_state: landed -> ON_GROUND; in the air -> TAKEOFF in TAKEOFF mode,
  LANDING in LAND mode, IN_AIR otherwise; maybe-landed but not yet landed keeps the last value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim_vehicle.personality.common import (
    EPS,
    CommandOutcome,
    CommandResult,
    CommanderBase,
    FlightMode,
    LandedState,
    MavState,
    Severity,
    check,
    check_finite,
    hysteresis,
)

__all__ = ["CommanderConfig", "Commander", "OBL_ACTION_POSITION", "OBL_ACTION_RTL", "OBL_ACTION_LAND",
           "OBL_ACTION_HOLD", "OBL_ACTIONS"]

OBL_ACTION_POSITION = 0  # COM_OBL_RC_ACT values supported here (PX4 numbering)
OBL_ACTION_RTL = 3
OBL_ACTION_LAND = 4
OBL_ACTION_HOLD = 5
OBL_ACTIONS = (OBL_ACTION_POSITION, OBL_ACTION_RTL, OBL_ACTION_LAND, OBL_ACTION_HOLD)
# the failsafe mode of each action without RC (Position mode needs sticks: RTL instead)
_OBL_MODE = {OBL_ACTION_POSITION: FlightMode.RTL, OBL_ACTION_RTL: FlightMode.RTL,
             OBL_ACTION_LAND: FlightMode.LAND, OBL_ACTION_HOLD: FlightMode.HOLD}
_OBL_TEXT = {FlightMode.RTL: "returning", FlightMode.LAND: "landing", FlightMode.HOLD: "holding"}
_MANUAL_MODES = (FlightMode.POSCTL, FlightMode.ALTCTL)
# modes that prevent arming (PX4 mode_requirements.cpp: mode_req_prevent_arming)
_PREVENT_ARMING = (FlightMode.LAND, FlightMode.RTL, FlightMode.ORBIT)
# modes that prevent arming or are take-off: never the mode after a disarm
_NOT_AFTER_DISARM = (FlightMode.LAND, FlightMode.RTL, FlightMode.TAKEOFF, FlightMode.ORBIT)

@dataclass(frozen=True, slots=True)
class CommanderConfig:
    """Timing and thresholds (PX4 parameter names in brackets; s, m, m/s, rad/s).

    offboard_loss_timeout_s [COM_OF_LOSS_T]: no setpoint for this long in OFFBOARD -> action.
    offboard_loss_action [COM_OBL_RC_ACT]: 0 = Position (RTL without RC), 3 = RTL, 4 = Land, 5 = Hold.
    proof_of_life_s, min_stream_rate_hz: OFFBOARD is available while a setpoint arrived within
        ``proof_of_life_s`` and the last setpoints came faster than ``min_stream_rate_hz``.
    disarm_land_s [COM_DISARM_LAND], disarm_preflight_s [COM_DISARM_PRFLT]: < 0 disables.
    takeoff_alt_m [MIS_TAKEOFF_ALT]; TAKEOFF switches to HOLD within ``takeoff_tolerance_m`` of it.
    land_vz_max_m_s [LNDMC_Z_VEL_MAX], land_rot_max_rad_s [LNDMC_ROT_MAX]: "not moving" bounds.
    land_low_thrust_frac [LNDMC_LOW_T_THR]: low thrust = below this fraction of the hover thrust.
    near_ground_alt_m: altitude above home under which the vehicle counts as near the ground even
        without a contact signal.
    ground_contact_s, maybe_landed_s, landed_s: the three hysteresis times (0.35, 0.25, 0.3 s).
    hover_thrust_norm [MPC_THR_HOVER]: normalised hover thrust of the empty vehicle (0..1).
    px4_mode_after_disarm: PX4's mode after a disarm (the user's last arming-capable mode) instead
        of HOLD (module docstring).
    rc_loss_timeout_s [COM_RC_LOSS_T]: POSCTL / ALTCTL need a MANUAL_CONTROL within this long;
        armed, its loss is the NAV_RCL_ACT failsafe (PX4's default 2: Return).
    """

    offboard_loss_timeout_s: float = 1.0
    offboard_loss_action: int = OBL_ACTION_POSITION
    proof_of_life_s: float = 1.0
    min_stream_rate_hz: float = 2.0
    disarm_land_s: float = 2.0
    disarm_preflight_s: float = 10.0
    takeoff_alt_m: float = 1.0
    takeoff_tolerance_m: float = 0.1
    land_vz_max_m_s: float = 0.25
    land_rot_max_rad_s: float = math.radians(20.0)
    land_low_thrust_frac: float = 0.3
    near_ground_alt_m: float = 0.1
    ground_contact_s: float = 0.35
    maybe_landed_s: float = 0.25
    landed_s: float = 0.30
    hover_thrust_norm: float = 0.5
    px4_mode_after_disarm: bool = False
    rc_loss_timeout_s: float = 0.5

    def __post_init__(self) -> None:
        for name in (
            "offboard_loss_timeout_s", "proof_of_life_s", "min_stream_rate_hz", "takeoff_alt_m", "rc_loss_timeout_s",
            "takeoff_tolerance_m", "land_vz_max_m_s", "land_rot_max_rad_s", "land_low_thrust_frac",
            "near_ground_alt_m", "hover_thrust_norm",
        ):
            v = getattr(self, name)
            check_finite(name, v)
            check(v > 0, f"{name} must be > 0, got {v!r}")
        for name in ("disarm_land_s", "disarm_preflight_s", "ground_contact_s", "maybe_landed_s", "landed_s"):
            check_finite(name, getattr(self, name))
        for name in ("ground_contact_s", "maybe_landed_s", "landed_s"):
            check(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)!r}")
        check(self.offboard_loss_action in OBL_ACTIONS,
               f"offboard_loss_action must be 0 (Position), 3 (RTL), 4 (Land) or 5 (Hold), "
               f"got {self.offboard_loss_action!r}")
        check(self.hover_thrust_norm < 1.0, f"hover_thrust_norm must be < 1, got {self.hover_thrust_norm!r}")



_RING = 3  # setpoint times kept for the stream-rate check


class Commander(CommanderBase):
    """The PX4-like state machine. Call ``update`` once per control period with measured values;
    requests (arm, mode, takeoff, land) may come at any time between updates.

    Read-only state: ``armed``, ``mode``, ``landed``, ``maybe_landed``, ``ground_contact``,
    ``landed_state``, ``failsafe`` (the offboard-loss action is active), ``has_flown`` (landed
    went False since arming), ``custom_mode``, ``mav_state``. ``events`` accumulates Events;
    ``pop_events()`` drains them.
    """

    __slots__ = (
        "maybe_landed", "_sp_times", "_sp_n", "_gc_since", "_ml_since", "_t", "_mode_after_disarm",
        "takeoff_target_m", "mission_available", "manual_t_s", "calibrating",
    )

    config_type = CommanderConfig
    boot_mode = FlightMode.HOLD

    def reset(self) -> None:
        """Back to boot: disarmed, HOLD, landed, no setpoint seen, no events."""
        super().reset()
        self.maybe_landed = True
        self._sp_times = [-math.inf] * _RING
        self._sp_n = 0
        self._gc_since: float | None = None
        self._ml_since: float | None = None
        self._t = 0.0
        self._mode_after_disarm = self.boot_mode
        # this take-off's altitude above home (m; MAV_CMD_NAV_TAKEOFF param7), None = MIS_TAKEOFF_ALT
        self.takeoff_target_m: float | None = None
        # a mission is stored (AUTO.MISSION needs one: the personality keeps this up to date)
        self.mission_available = False
        self.manual_t_s = -math.inf  # sim time of the newest MANUAL_CONTROL (POSCTL / ALTCTL need one)
        self.calibrating = False  # a sensor calibration runs: arming is denied ("Arming denied: calibrating")

    # ---- derived wire values ------------------------------------------------------------
    @property
    def custom_mode(self) -> int:
        return self.mode.custom_mode

    @property
    def mav_state(self) -> MavState:
        if self.failsafe and self.armed:
            return MavState.CRITICAL
        return MavState.ACTIVE if self.armed else MavState.STANDBY

    # ---- offboard proof of life -----------------------------------------------------------
    def note_setpoint(self, t_s: float) -> None:
        """A valid offboard setpoint arrived at sim time t_s (counts as proof of life in any mode,
        as PX4 publishes offboard_control_mode for every message)."""
        ring = self._sp_times
        ring[self._sp_n % _RING] = t_s
        self._sp_n += 1
        super().note_setpoint(t_s)

    def offboard_signal_ok(self, t_s: float) -> bool:
        """True if the setpoint stream is alive at t_s: the newest setpoint is at most
        ``proof_of_life_s`` old and the stream is faster than ``min_stream_rate_hz``: the mean
        interval of the (up to _RING) setpoints within ``proof_of_life_s`` before it is below
        1/min_stream_rate_hz. A lone setpoint counts as the start of a stream while it is younger
        than 1/min_stream_rate_hz: MAVSDK's ``set_*()`` sends one at once and then repeats it at
        20 Hz, and ``start()`` usually follows immediately."""
        c = self.config
        last = self._sp_last
        if self._sp_n == 0 or t_s - last > c.proof_of_life_s + EPS:
            return False
        period = 1.0 / c.min_stream_rate_hz
        horizon = last - c.proof_of_life_s - EPS
        recent = [ts for ts in self._sp_times if ts >= horizon]
        if len(recent) < 2:
            return t_s - last < period
        return (last - min(recent)) / (len(recent) - 1) < period

    # ---- requests -----------------------------------------------------------------------
    def _prearm_failure(self, t_s: float, payload_kg: float, max_payload_kg: float) -> str:
        if self.calibrating:
            return "calibrating"
        if self._crashed:
            return "vehicle crashed"
        if not self._contact:
            return "not on the ground"
        if not (math.isfinite(payload_kg) and 0.0 <= payload_kg <= max_payload_kg):
            return f"payload {payload_kg * 1e3:.0f} g out of limits"
        if self.mode in _PREVENT_ARMING:
            return f"in {self.mode.name} mode, switch to HOLD"
        if self.mode is FlightMode.OFFBOARD and not self.offboard_signal_ok(t_s):
            return "no offboard setpoint stream"
        if self.mode is FlightMode.MISSION and not self.mission_available:
            return "no valid mission"
        if self.mode in _MANUAL_MODES and not self.manual_ok(t_s):
            return "no manual control input"
        return ""

    def manual_ok(self, t_s: float) -> bool:
        """A MANUAL_CONTROL arrived within COM_RC_LOSS_T."""
        return t_s - self.manual_t_s <= self.config.rc_loss_timeout_s + EPS

    def request_mode(self, t_s: float, mode: FlightMode | None) -> CommandOutcome:
        """Switch mode (DO_SET_MODE). None (an unsupported mode) -> DENIED."""
        if mode is None:
            reason = "unsupported mode"
            self._event(t_s, Severity.WARNING, f"Mode change denied: {reason}")
            return CommandOutcome(CommandResult.DENIED, reason)
        if mode is self.mode:
            return CommandOutcome(CommandResult.ACCEPTED)
        if mode is FlightMode.OFFBOARD and not self.offboard_signal_ok(t_s):
            reason = "no offboard setpoint stream"
            self._event(t_s, Severity.WARNING, "Offboard not available: no setpoints")
            return CommandOutcome(CommandResult.TEMPORARILY_REJECTED, reason)
        if mode in _MANUAL_MODES and not self.manual_ok(t_s):
            self._event(t_s, Severity.WARNING, f"{mode.name} not available: no manual control input")
            return CommandOutcome(CommandResult.TEMPORARILY_REJECTED, "no manual control input")
        if mode is FlightMode.MISSION and not self.mission_available:
            self._event(t_s, Severity.WARNING, "Mission mode not available: no valid mission")
            return CommandOutcome(CommandResult.TEMPORARILY_REJECTED, "no valid mission")
        self._set_mode(t_s, mode)
        self.takeoff_target_m = None  # a TAKEOFF by set-mode climbs to MIS_TAKEOFF_ALT
        if mode not in _NOT_AFTER_DISARM:
            self._mode_after_disarm = mode
        return CommandOutcome(CommandResult.ACCEPTED)

    def request_takeoff(self, t_s: float, alt_m: float | None = None) -> CommandOutcome:
        """MAV_CMD_NAV_TAKEOFF: switch to TAKEOFF (the climb starts once armed) to ``alt_m`` (m
        above home; None = MIS_TAKEOFF_ALT), also when already in TAKEOFF (a new altitude)."""
        if self._crashed:
            self._event(t_s, Severity.CRITICAL, "Takeoff denied: vehicle crashed")
            return CommandOutcome(CommandResult.DENIED, "vehicle crashed")
        if alt_m is not None:
            check_finite("alt_m", alt_m)
        out = self.request_mode(t_s, FlightMode.TAKEOFF)
        if out.accepted:
            self.takeoff_target_m = alt_m
        return out

    @property
    def takeoff_altitude_m(self) -> float:
        """The altitude TAKEOFF switches to HOLD at (m above home)."""
        return self.takeoff_target_m if self.takeoff_target_m is not None else self.config.takeoff_alt_m

    def request_land(self, t_s: float) -> CommandOutcome:
        """MAV_CMD_NAV_LAND: switch to LAND."""
        return self.request_mode(t_s, FlightMode.LAND)

    def enter_failsafe(self, t_s: float, mode: FlightMode, text: str) -> bool:
        """A failsafe action (the low-battery one): switch to ``mode`` at once with a CRITICAL
        ``text``, if armed and in the air. Never from LAND to another mode (landing is the
        last resort) nor again into the mode it is in. True if the mode changed."""
        if not self.armed or self.landed or self.mode is mode or self.mode is FlightMode.LAND:
            return False
        self._set_mode(t_s, mode, failsafe=True)
        self._event(t_s, Severity.CRITICAL, text)
        return True

    def _set_mode(self, t_s: float, mode: FlightMode, *, failsafe: bool = False) -> None:
        self.mode = mode
        self.failsafe = failsafe
        if not failsafe:
            self._event(t_s, Severity.INFO, f"Mode changed to {mode.name}")

    def _disarm(self, t_s: float, text: str, severity: Severity = Severity.INFO) -> None:
        self.armed = False
        self.failsafe = False
        self.has_flown = False
        self._event(t_s, severity, text)
        # silent, as before and as PX4 (it announces no mode change on a disarm)
        self.mode = self._mode_after_disarm if self.config.px4_mode_after_disarm else FlightMode.HOLD
        self._set_landed(t_s, True)
        self.ground_contact = self.maybe_landed = True
        self._gc_since = self._ml_since = self._ld_since = None

    def _set_landed(self, t_s: float, landed: bool) -> None:
        if landed == self.landed:
            return
        self.landed = landed
        if landed:
            self._t_landed = t_s
            if self.armed:
                self._event(t_s, Severity.INFO, "Landing detected")
        elif self.armed:
            self.has_flown = True
            self._event(t_s, Severity.INFO, "Takeoff detected")

    # ---- the periodic step ----------------------------------------------------------------
    def update(self, t_s: float, alt_m: float, vz_m_s: float, thrust_norm: float,
               contact: bool, crashed: bool, rate_rad_s: float = 0.0) -> None:
        """One control period at sim time t_s.

        alt_m: altitude above home (m, up), vz_m_s: NED vertical velocity (m/s, down-positive),
        thrust_norm: collective thrust commanded this period (0..1), contact: the vehicle touches
        the ground, crashed: the vehicle reports a crash, rate_rad_s: body rate magnitude (rad/s).
        Non-finite measurements count as "moving / in the air" (never as landed).
        """
        c = self.config
        self._t = t_s
        self._contact = bool(contact)
        if crashed and not self._crashed:
            self._crashed = True
            if self.armed:
                self._disarm(t_s, "Crash detected: motors stopped", Severity.CRITICAL)
            else:
                self._event(t_s, Severity.CRITICAL, "Crash detected")
        # Offboard loss: checked every period, so it fires within COM_OF_LOSS_T + one period.
        if self.mode is FlightMode.OFFBOARD and t_s - self._sp_last > c.offboard_loss_timeout_s + EPS:
            if self.armed:
                mode = _OBL_MODE[c.offboard_loss_action]
                self._set_mode(t_s, mode, failsafe=True)
                self._event(t_s, Severity.CRITICAL, "Failsafe: offboard lost, " + _OBL_TEXT[mode])
            elif not c.px4_mode_after_disarm:
                self._set_mode(t_s, FlightMode.HOLD)
            # else PX4: no failsafe action while disarmed (framework.cpp: Action::None), OFFBOARD stays
        # Manual control loss in POSCTL / ALTCTL: NAV_RCL_ACT (2, Return), not deferred here.
        if self.mode in _MANUAL_MODES and self.armed and not self.manual_ok(t_s):
            self._set_mode(t_s, FlightMode.RTL, failsafe=True)
            self._event(t_s, Severity.CRITICAL, "Failsafe: manual control lost, returning")
        if not self.armed:
            self._set_landed(t_s, True)
            self.landed_state = LandedState.ON_GROUND
            return
        self._land_detector(t_s, alt_m, vz_m_s, thrust_norm, rate_rad_s)
        # TAKEOFF -> HOLD at the take-off altitude.
        if (self.mode is FlightMode.TAKEOFF and not self.landed and math.isfinite(alt_m)
                and alt_m >= self.takeoff_altitude_m - c.takeoff_tolerance_m):
            self._set_mode(t_s, FlightMode.HOLD)
            self._event(t_s, Severity.INFO, "Takeoff complete, holding")
        # Auto-disarm.
        if self.landed:
            limit = c.disarm_land_s if self.has_flown else c.disarm_preflight_s
            since = self._t_landed if self.has_flown else max(self._t_arm, self._t_landed)
            if limit >= 0 and t_s - since >= limit - EPS:
                self._disarm(t_s, "Auto-disarmed after landing" if self.has_flown
                             else "Auto-disarmed: no takeoff")
                self.landed_state = LandedState.ON_GROUND
                return
        # landed_state (PX4 mavlink EXTENDED_SYS_STATE stream).
        if self.landed:
            self.landed_state = LandedState.ON_GROUND
        elif not self.maybe_landed:
            if self.mode is FlightMode.TAKEOFF:
                self.landed_state = LandedState.TAKEOFF
            elif self.mode is FlightMode.LAND:
                self.landed_state = LandedState.LANDING
            else:
                self.landed_state = LandedState.IN_AIR

    def _land_detector(self, t_s: float, alt_m: float, vz_m_s: float, thrust_norm: float,
                       rate_rad_s: float) -> None:
        c = self.config
        finite = math.isfinite(alt_m) and math.isfinite(vz_m_s) and math.isfinite(thrust_norm)
        low_thrust = finite and thrust_norm <= c.land_low_thrust_frac * c.hover_thrust_norm
        still = finite and abs(vz_m_s) < c.land_vz_max_m_s
        near = self._contact or (finite and alt_m <= c.near_ground_alt_m)
        # "hit ground": commanded down, not moving
        in_descend = self.mode in (FlightMode.LAND, FlightMode.RTL) or self.auto_descending
        gc_raw = near and still and (low_thrust or in_descend)
        self._gc_since, self.ground_contact = hysteresis(
            gc_raw, self.ground_contact, self._gc_since, t_s, c.ground_contact_s)
        not_rotating = not (rate_rad_s > c.land_rot_max_rad_s) and math.isfinite(rate_rad_s)
        ml_raw = self.ground_contact and low_thrust and not_rotating
        self._ml_since, self.maybe_landed = hysteresis(
            ml_raw, self.maybe_landed, self._ml_since, t_s, c.maybe_landed_s)
        self._ld_since, landed = hysteresis(
            self.maybe_landed, self.landed, self._ld_since, t_s, c.landed_s)
        self._set_landed(t_s, landed)

"""The ArduPilot Copter personality's commander: ArduCopter as observed on its SITL
(reference/mavlink-notes.md part 3) and read from its source (mode.h, AP_Arming_Copter,
land_detector.cpp, mode_guided.cpp):

- custom_mode is the plain mode number; boot in STABILIZE (0). DO_SET_MODE param2 = the number.
  Unknown or unavailable modes -> FAILED. While disarmed any mode may be entered; armed, GUIDED
  and LOITER need a position estimate ("requires position").
- Arming is refused (FAILED) with "PreArm: Need Position Estimate" until the EKF is ready, here
  ``arming_delay_s`` of sim time after boot ("EKF3 IMU0 origin set" then); LAND and RTL are not
  armable modes.
- Land detector: landed ("land_complete") after ``land_detect_s`` (1 s) of ground contact, no
  vertical movement and low thrust (or LAND); cleared at once when that stops (take-off).
- Auto-disarm: DISARM_DELAY (10 s) landed while armed (on the ground after arming without
  take-off, or after landing in GUIDED); in LAND/RTL ``land_disarm_s`` after landing (about 2 s
  after touchdown in all).
- GUID_TIMEOUT (3 s) is timed here (``guided_target_stale``); what GUIDED flies is the personality's
  (:mod:`sim_vehicle.personality.ardupilot`). Pure: no MAVLink, no sockets, no clocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from link.wire.modes import CopterMode
from sim_vehicle.personality.common import (
    EPS,
    CommandOutcome,
    CommandResult,
    CommanderBase,
    LandedState,
    MavState,
    Severity,
    check,
    check_finite,
    hysteresis,
)

__all__ = ["CopterMode", "CopterConfig", "CopterCommander", "PREARM_NEED_POSITION"]


# The modes the emulator flies.
_COPTER_FLOWN = frozenset({CopterMode.STABILIZE, CopterMode.GUIDED, CopterMode.LOITER, CopterMode.RTL,
                           CopterMode.LAND, CopterMode.AUTO, CopterMode.ALT_HOLD})
_COPTER_NEEDS_POSITION = frozenset({CopterMode.GUIDED, CopterMode.LOITER, CopterMode.RTL, CopterMode.AUTO})
# AUTO arms only with AUTO_OPTIONS bit 0 (default 0: not armable)
_COPTER_NOT_ARMABLE = frozenset({CopterMode.LAND, CopterMode.RTL, CopterMode.AUTO})
PREARM_NEED_POSITION = "PreArm: Need Position Estimate"


@dataclass(frozen=True, slots=True)
class CopterConfig:
    """ArduCopter timings (parameter names in brackets; s, m, m/s).

    arming_delay_s: sim time after boot when the EKF has a position estimate (SITL: 35-45 s).
    guided_timeout_s [GUID_TIMEOUT]: GUIDED without an attitude target this long -> level, hold.
    disarm_delay_s [DISARM_DELAY]: auto-disarm after this long landed while armed (0 disables).
    land_detect_s: landed after this long on the ground (LAND_DETECTOR_TRIGGER_SEC, 1 s).
    land_disarm_s: LAND/RTL disarm this long after landing is detected.
    land_vz_max_m_s: "not descending" bound of the land detector (ArduPilot: 1 m/s).
    land_low_thrust_frac: low thrust = below this fraction of the hover thrust.
    near_ground_alt_m: altitude under which the vehicle counts as on the ground without contact.
    hover_thrust_norm [MOT_THST_HOVER]: normalised hover thrust of the empty vehicle.
    """

    arming_delay_s: float = 3.0
    guided_timeout_s: float = 3.0
    disarm_delay_s: float = 10.0
    land_detect_s: float = 1.0
    land_disarm_s: float = 1.0
    land_vz_max_m_s: float = 1.0
    land_low_thrust_frac: float = 0.3
    near_ground_alt_m: float = 0.1
    hover_thrust_norm: float = 0.5

    def __post_init__(self) -> None:
        for name in ("arming_delay_s", "disarm_delay_s", "land_detect_s", "land_disarm_s"):
            v = getattr(self, name)
            check_finite(name, v)
            check(v >= 0, f"{name} must be >= 0, got {v!r}")
        for name in ("guided_timeout_s", "land_vz_max_m_s", "land_low_thrust_frac", "near_ground_alt_m",
                     "hover_thrust_norm"):
            v = getattr(self, name)
            check_finite(name, v)
            check(v > 0, f"{name} must be > 0, got {v!r}")
        check(self.hover_thrust_norm < 1.0, f"hover_thrust_norm must be < 1, got {self.hover_thrust_norm!r}")


class CopterCommander(CommanderBase):
    """ArduCopter's arming, modes, land detector and auto-disarm; the same calling convention as
    :class:`Commander` (``update`` once per control period, requests at any time, sim time t_s).

    Read-only state: ``armed``, ``mode`` (CopterMode), ``ready`` (EKF position estimate),
    ``landed`` (land_complete), ``ground_contact``, ``landed_state``, ``failsafe`` (the battery
    failsafe acted; FS_GCS_ENABLE = 0: no GCS-loss failsafe), ``has_flown``, ``custom_mode``, ``mav_state``, ``events``.
    """

    __slots__ = ("ready", "auto_check")

    config_type = CopterConfig
    boot_mode = CopterMode.STABILIZE
    refusal = CommandResult.FAILED  # as ArduPilot answers, with the reason as STATUSTEXT
    arm_denied_text = "{}"
    armed_text = "Arming motors"
    not_landed_reason = "Disarm: not landed"
    disarm_denied_text = "{}"
    disarmed_text = "Disarming motors"

    def reset(self) -> None:
        """Back to boot: disarmed, STABILIZE, EKF not ready, landed, no events."""
        super().reset()
        self.ready = False
        # AUTO's entry check (the personality's: a mission to fly, a take-off first when landed
        # armed): returns "" or the refusal text
        self.auto_check: "Callable[[], str] | None" = None

    @property
    def custom_mode(self) -> int:
        return int(self.mode)

    @property
    def mav_state(self) -> MavState:
        if self.failsafe and self.armed:  # Copter::send_heartbeat: CRITICAL while a failsafe is on
            return MavState.CRITICAL
        return MavState.ACTIVE if self.armed else MavState.STANDBY

    def _update_ready(self, t_s: float) -> None:
        if not self.ready and t_s >= self.config.arming_delay_s - EPS:
            self.ready = True
            self._event(t_s, Severity.INFO, "EKF3 IMU0 is using GPS")
            self._event(t_s, Severity.INFO, "EKF3 IMU0 origin set")

    # ---- GUIDED attitude targets ---------------------------------------------------------
    def guided_target_stale(self, t_s: float) -> bool:
        """True once GUID_TIMEOUT has passed since the newest attitude target."""
        return t_s - self._sp_last > self.config.guided_timeout_s + EPS

    # ---- requests -----------------------------------------------------------------------
    def _before_request(self, t_s: float) -> None:
        self._update_ready(t_s)

    def _prearm_failure(self, t_s: float, payload_kg: float, max_payload_kg: float) -> str:
        if self._crashed:
            return "PreArm: Crash detected"
        if not self.ready:
            return PREARM_NEED_POSITION
        if not (math.isfinite(payload_kg) and 0.0 <= payload_kg <= max_payload_kg):
            return f"PreArm: payload {payload_kg * 1e3:.0f} g out of limits"
        if self.mode in _COPTER_NOT_ARMABLE:
            return "Arm: Mode not armable"
        if not self._contact:
            return "Arm: not on the ground"
        return ""

    def request_mode(self, t_s: float, number: float) -> CommandOutcome:
        """Switch to mode ``number`` (DO_SET_MODE param2 / SET_MODE custom_mode). FAILED for an
        unknown or unflown mode, or one that needs a position estimate while armed without one."""
        self._update_ready(t_s)
        n = int(number) if isinstance(number, (int, float)) and math.isfinite(number) and number == int(number) else None
        try:
            mode = CopterMode(n) if n is not None else None
        except ValueError:
            mode = None
        if mode is None or mode not in _COPTER_FLOWN:
            reason = f"Mode change to {mode.name if mode is not None else number!r} failed: unsupported mode"
            self._event(t_s, Severity.WARNING, reason)
            return CommandOutcome(CommandResult.FAILED, reason)
        if mode is self.mode:
            return CommandOutcome(CommandResult.ACCEPTED)
        if self.armed and mode in _COPTER_NEEDS_POSITION and not self.ready:
            reason = f"Mode change to {mode.name} failed: requires position"
            self._event(t_s, Severity.WARNING, reason)
            return CommandOutcome(CommandResult.FAILED, reason)
        if mode is CopterMode.AUTO and self.auto_check is not None:
            reason = self.auto_check()
            if reason:
                self._event(t_s, Severity.CRITICAL, reason)
                return CommandOutcome(CommandResult.FAILED, reason)
        self.mode = mode
        self._sp_last = -math.inf  # a new GUIDED starts without an attitude target
        self._event(t_s, Severity.INFO, f"Mode {mode.name}")
        return CommandOutcome(CommandResult.ACCEPTED)

    def request_land(self, t_s: float) -> CommandOutcome:
        """MAV_CMD_NAV_LAND: switch to LAND."""
        return self.request_mode(t_s, CopterMode.LAND)

    def _disarm(self, t_s: float, text: str, severity: Severity = Severity.INFO) -> None:
        self.armed = False
        self.has_flown = False
        self._event(t_s, severity, text)
        self.landed = self.ground_contact = True
        self._ld_since = None
        self.landed_state = LandedState.ON_GROUND

    # ---- the periodic step ----------------------------------------------------------------
    def update(self, t_s: float, alt_m: float, vz_m_s: float, thrust_norm: float,
               contact: bool, crashed: bool, rate_rad_s: float = 0.0) -> None:
        """One control period at sim time t_s; arguments as :meth:`Commander.update`."""
        c = self.config
        self._contact = bool(contact)
        self._update_ready(t_s)
        if crashed and not self._crashed:
            self._crashed = True
            if self.armed:
                self._disarm(t_s, "Crash: Disarming", Severity.CRITICAL)
            else:
                self._event(t_s, Severity.CRITICAL, "Crash detected")
        if not self.armed:
            self.landed = True
            self.landed_state = LandedState.ON_GROUND
            return
        finite = math.isfinite(alt_m) and math.isfinite(vz_m_s) and math.isfinite(thrust_norm)
        low_thrust = finite and thrust_norm <= c.land_low_thrust_frac * c.hover_thrust_norm
        still = finite and abs(vz_m_s) < c.land_vz_max_m_s
        near = self._contact or (finite and alt_m <= c.near_ground_alt_m)
        raw = near and still and (low_thrust or self.mode is CopterMode.LAND or self.auto_descending)
        self.ground_contact = near and still
        self._ld_since, landed = hysteresis(raw, self.landed, self._ld_since, t_s, c.land_detect_s)
        if landed != self.landed:
            self.landed = landed
            if landed:
                self._t_landed = t_s
                self._event(t_s, Severity.INFO, "Land complete")
            else:
                self.has_flown = True
        if self.landed:
            since = max(self._t_arm, self._t_landed)
            if (self.mode in (CopterMode.LAND, CopterMode.RTL) or self.auto_descending) and self.has_flown:
                if t_s - self._t_landed >= c.land_disarm_s - EPS:
                    self._disarm(t_s, "Disarming motors")
                    return
            elif c.disarm_delay_s > 0 and t_s - since >= c.disarm_delay_s - EPS:
                self._disarm(t_s, "Disarming motors (auto disarm)")
                return
            self.landed_state = LandedState.ON_GROUND
        elif self.mode is CopterMode.LAND or self.mode is CopterMode.RTL or self.auto_descending:
            self.landed_state = LandedState.LANDING
        else:
            self.landed_state = LandedState.IN_AIR

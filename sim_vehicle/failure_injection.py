"""Failure injection as PX4 offers it (MAV_CMD_INJECT_FAILURE, 420, allowed only with the
parameter SYS_FAILURE_EN = 1; DENIED otherwise), so users can test their own failsafe handling
against the emulator. param1 the FAILURE_UNIT, param2 the FAILURE_TYPE, param3 the instance.

Supported (anything else UNSUPPORTED, nothing changes):

- GPS (unit 4): OFF (1) - the receiver stops: GPS_RAW_INT and GLOBAL_POSITION_INT stop, as PX4's
  streams do when vehicle_gps_position stops, and a vehicle flying a mode that needs a position
  (Hold, Mission, RTL; ArduPilot Loiter/Auto/RTL/Guided) lands (PX4 "no position" fallback,
  ArduPilot's EKF failsafe); OK (0) - back.
- battery (unit 100): OFF (1) / WRONG (4) - the pack reads empty (remaining 0: the personality's
  low-battery failsafe acts); OK (0) - the charge it had.
- motor (unit 101): OFF (1) - motor param3 (1..4; 0 = all, as PX4's failure injector numbers them)
  produces no thrust (:class:`FailedMotorsMixer` zeroes its command after the mixer, so the
  vehicle loses control as it would); OK (0) - back.

State only; the personality applies the effects (``gps_ok``, ``battery_empty``, ``motors_off``).
"""

from __future__ import annotations

import math
from typing import Callable

from sim_vehicle.personality.common import CommandResult, Severity

__all__ = ["FailureInjector", "FailedMotorsMixer", "UNIT_GPS", "UNIT_BATTERY", "UNIT_MOTOR"]

UNIT_GPS = 4
UNIT_BATTERY = 100
UNIT_MOTOR = 101
N_MOTORS = 4
TYPE_OK, TYPE_OFF, TYPE_WRONG = 0, 1, 4


class FailureInjector:
    """``enabled`` mirrors SYS_FAILURE_EN. ``gps_ok`` / ``battery_empty`` are the injected states."""

    __slots__ = ("enabled", "gps_ok", "battery_empty", "motors_off")

    def __init__(self) -> None:
        self.enabled = False
        self.gps_ok = True
        self.battery_empty = False
        self.motors_off: frozenset[int] = frozenset()  # 0-based rotor indices with no thrust

    def inject(self, p: tuple, event: Callable[[Severity, str], None]) -> CommandResult:
        """MAV_CMD_INJECT_FAILURE with params ``p`` (param1..7); ``event(severity, text)``
        explains the outcome."""
        if not self.enabled:
            event(Severity.CRITICAL, "Failure injection disabled (SYS_FAILURE_EN = 0)")
            return CommandResult.DENIED
        unit, kind = p[0], p[1]
        if not (math.isfinite(unit) and math.isfinite(kind)):
            return CommandResult.DENIED
        unit, kind = int(unit), int(kind)
        if unit == UNIT_GPS and kind in (TYPE_OK, TYPE_OFF):
            self.gps_ok = kind == TYPE_OK
            event(Severity.WARNING if kind else Severity.INFO,
                  "Failure injection: GPS " + ("ok" if kind == 0 else "off"))
            return CommandResult.ACCEPTED
        if unit == UNIT_BATTERY and kind in (TYPE_OK, TYPE_OFF, TYPE_WRONG):
            self.battery_empty = kind != TYPE_OK
            event(Severity.WARNING if kind else Severity.INFO,
                  "Failure injection: battery " + ("ok" if kind == 0 else "empty"))
            return CommandResult.ACCEPTED
        if unit == UNIT_MOTOR and kind in (TYPE_OK, TYPE_OFF):
            inst = p[2] if math.isfinite(p[2]) else 0.0
            if inst != int(inst) or not 0 <= inst <= N_MOTORS:
                return CommandResult.DENIED
            which = set(range(N_MOTORS)) if inst == 0 else {int(inst) - 1}
            self.motors_off = frozenset(self.motors_off | which if kind == TYPE_OFF else self.motors_off - which)
            name = "all motors" if inst == 0 else f"motor {int(inst)}"
            event(Severity.WARNING if kind else Severity.INFO,
                  f"Failure injection: {name} " + ("ok" if kind == 0 else "off"))
            return CommandResult.ACCEPTED
        return CommandResult.UNSUPPORTED


class FailedMotorsMixer:
    """The vehicle's mixer with the failed rotors' thrust forced to 0 (everything else, e.g.
    ``saturated``, is the wrapped mixer's)."""

    __slots__ = ("inner", "off")

    def __init__(self, inner, off: frozenset[int]) -> None:
        self.inner = inner
        self.off = off

    def mix(self, thrust_n: float, tau_x: float, tau_y: float, tau_z: float) -> tuple[float, float, float, float]:
        t = list(self.inner.mix(thrust_n, tau_x, tau_y, tau_z))
        for i in self.off:
            t[i] = 0.0
        return t[0], t[1], t[2], t[3]

    def __getattr__(self, name: str):
        return getattr(self.inner, name)

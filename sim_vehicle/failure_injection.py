"""Failure injection as PX4 offers it (MAV_CMD_INJECT_FAILURE, 420, allowed only with the
parameter SYS_FAILURE_EN = 1; DENIED otherwise), so users can test their own failsafe handling
against the emulator. param1 the FAILURE_UNIT, param2 the FAILURE_TYPE, param3 the instance.

Supported (anything else UNSUPPORTED, nothing changes):

- GPS (unit 4): OFF (1) - the receiver stops: GPS_RAW_INT and GLOBAL_POSITION_INT stop, as PX4's
  streams do when vehicle_gps_position stops, and a vehicle flying a mode that needs a position
  (Hold, Mission, RTL; ArduPilot Loiter/Auto/RTL/Guided) lands (PX4 "no position" fallback,
  ArduPilot's EKF failsafe); STUCK (2) - they report the position of the moment of the failure
  from then on (telemetry only: the emulator's own controller keeps its true estimate, so what a
  client's failsafe detection sees is the frozen fix); OK (0) - back.
- battery (unit 100): WRONG (4) - the pack reports a charge just below the critical threshold
  (PX4's SYS_FAIL_BAT_LVL default, Critical: BAT_CRIT_THR), so the low-battery failsafe acts;
  OFF (1) - BATTERY_STATUS stops (PX4: "stops publishing the battery status entirely"); OK (0) -
  the true charge again.
- motor (unit 101): OFF (1) - motor param3 (1..4; 0 = all, as PX4's failure injector numbers them)
  produces no thrust (:class:`FailedMotorsMixer` zeroes its command after the mixer, so the
  vehicle loses control as it would); as PX4, only with CA_FAILURE_MODE = 1 (else accepted and
  no effect, a STATUSTEXT says why); OK (0) - back.

PX4 answers UNSUPPORTED for rc_signal and mavlink_signal everywhere (its failure_injection docs),
as the emulator does; GPS wrong and the sensor units, which PX4 accepts for simulators that apply
them, are UNSUPPORTED here (nothing would apply them).

State only; the personality applies the effects (``gps_ok``, ``gps_stuck``, ``battery_wrong``,
``battery_off``, ``motors_off``).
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
TYPE_OK, TYPE_OFF, TYPE_STUCK, TYPE_WRONG = 0, 1, 2, 4


class FailureInjector:
    """``enabled`` mirrors SYS_FAILURE_EN, ``motor_failures_allowed`` CA_FAILURE_MODE; the rest
    are the injected states."""

    __slots__ = ("enabled", "motor_failures_allowed", "gps_ok", "gps_stuck", "battery_wrong", "battery_off",
                 "_motors_off")

    def __init__(self) -> None:
        self.enabled = False
        self.motor_failures_allowed = False
        self.gps_ok = True
        self.gps_stuck = False
        self.battery_wrong = False
        self.battery_off = False
        self._motors_off: frozenset[int] = frozenset()  # 0-based rotor indices injected off

    @property
    def motors_off(self) -> frozenset[int]:
        """The rotors (0-based) without thrust now: injected off, and CA_FAILURE_MODE allows it."""
        return self._motors_off if self.motor_failures_allowed else frozenset()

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
        if unit == UNIT_GPS and kind in (TYPE_OK, TYPE_OFF, TYPE_STUCK):
            self.gps_ok, self.gps_stuck = kind != TYPE_OFF, kind == TYPE_STUCK
            what = {TYPE_OK: "ok", TYPE_OFF: "off", TYPE_STUCK: "stuck"}[kind]
            event(Severity.WARNING if kind else Severity.INFO, "Failure injection: GPS " + what)
            return CommandResult.ACCEPTED
        if unit == UNIT_BATTERY and kind in (TYPE_OK, TYPE_OFF, TYPE_WRONG):
            self.battery_wrong, self.battery_off = kind == TYPE_WRONG, kind == TYPE_OFF
            what = {TYPE_OK: "ok", TYPE_OFF: "off", TYPE_WRONG: "wrong (critical)"}[kind]
            event(Severity.WARNING if kind else Severity.INFO, "Failure injection: battery " + what)
            return CommandResult.ACCEPTED
        if unit == UNIT_MOTOR and kind in (TYPE_OK, TYPE_OFF):
            inst = p[2] if math.isfinite(p[2]) else 0.0
            if inst != int(inst) or not 0 <= inst <= N_MOTORS:
                return CommandResult.DENIED
            which = set(range(N_MOTORS)) if inst == 0 else {int(inst) - 1}
            off = self._motors_off
            self._motors_off = frozenset(off | which if kind == TYPE_OFF else off - which)
            name = "all motors" if inst == 0 else f"motor {int(inst)}"
            event(Severity.WARNING if kind else Severity.INFO,
                  f"Failure injection: {name} " + ("ok" if kind == 0 else "off"))
            if kind == TYPE_OFF and not self.motor_failures_allowed:
                event(Severity.WARNING, "Motor failure has no effect: CA_FAILURE_MODE is 0")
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

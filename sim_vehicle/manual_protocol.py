"""MANUAL_CONTROL (virtual sticks: MAVSDK's ManualControl plugin, QGC's joystick, MAVProxy's
``rc`` / joystick module) received by the emulator: decoded into
:class:`~sim_vehicle.manual_control.Sticks` and handed to the personality, which flies them in
its manual position / altitude modes (PX4 POSCTL / ALTCTL, ArduPilot LOITER / ALT_HOLD). An input
with an axis out of range is counted and ignored."""

from __future__ import annotations

from typing import Any, Callable

from sim_vehicle.manual_control import sticks_from_message

__all__ = ["MANUAL_HANDLERS"]


def _on_manual_control(server: Any, link: Any, m: Any) -> None:
    if m.target not in (0, server.config.system_id):
        return
    sticks = sticks_from_message(m.x, m.y, m.z, m.r, server.vehicle.t_s)
    if sticks is None:
        server.counters["manual_control_invalid"] += 1
        return
    server.counters["manual_control"] += 1
    server.personality.manual_input(sticks)


MANUAL_HANDLERS: dict[str, Callable[[Any, Any, Any], None]] = {"MANUAL_CONTROL": _on_manual_control}

"""The phases of a flight and the outcome of an operator command."""

from __future__ import annotations

import enum
import functools
from typing import Awaitable, Callable, NamedTuple


class FlightError(Exception):
    """The flight could not go on (no vehicle, arm refused, mode rejected, link lost...)."""


class ActionResult(NamedTuple):
    """Outcome of an engine command: ``ok`` and a message for the operator."""

    ok: bool
    message: str


class Phase(str, enum.Enum):
    IDLE = "idle"
    PRESTREAM = "prestream"
    SPOOL = "spool"  # armed on the ground, thrust ramping until lift-off (autopilots that spool up)
    TAKEOFF = "takeoff"
    HOVER = "hover"
    TRANSITION = "transition"
    SCENARIO = "scenario"
    LANDING = "landing"


CONTROLLED = frozenset({Phase.TAKEOFF, Phase.HOVER, Phase.TRANSITION, Phase.SCENARIO})
IN_AIR_STATES = ("IN_AIR", "TAKEOFF", "LANDING")  # landed states of a vehicle in the air


def command(action: Callable[..., Awaitable[ActionResult]]) -> Callable[..., Awaitable[ActionResult]]:
    """An operator command: its steps raise FlightError, the command returns ActionResult(False, why)."""

    @functools.wraps(action)
    async def run(*args, **kwargs) -> ActionResult:
        try:
            return await action(*args, **kwargs)
        except FlightError as exc:
            return ActionResult(False, str(exc))

    return run

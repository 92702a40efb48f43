"""Hosting a flight for a UI: a :class:`~gcs.flight.core.FlightCore` away from the UI's thread.

Two hosts answer the same :class:`FlightEngine` protocol: :class:`gcs.engine.thread.ThreadFlightEngine`
(a background thread with its own asyncio loop) and :class:`gcs.engine.process.ProcessFlightEngine`
(a child process, so rendering never shares the GIL with the 200 Hz loop). Commands return
``concurrent.futures.Future[ActionResult]``; the UI polls the snapshot, the history and the events.
"""

from __future__ import annotations

import concurrent.futures
import time
from typing import Any, Callable, Protocol

from gcs.flight.board import EngineEvent, EngineSnapshot
from gcs.scenarios import Scenario

__all__ = ["FlightEngine", "poll_snapshot"]


class FlightEngine(Protocol):
    """What the dashboard needs of a hosted flight (both hosts implement it)."""

    max_payload_g: float

    @property
    def closed(self) -> bool: ...

    @property
    def error(self) -> str | None: ...

    def start(self) -> "FlightEngine": ...

    def close(self, *, land: bool = True, timeout_s: float = ...) -> None: ...

    async def aclose(self, *, land: bool = True) -> None: ...

    def snapshot(self) -> EngineSnapshot: ...

    def history(self) -> dict[str, list[float]]: ...

    def drain_events(self) -> list[EngineEvent]: ...

    def wait_until(self, predicate: Callable[[EngineSnapshot], bool], timeout_s: float,
                   poll_s: float = 0.02) -> bool: ...

    def call(self, fn: Callable[[Any], Any]) -> concurrent.futures.Future: ...

    def arm(self) -> concurrent.futures.Future: ...

    def takeoff(self, alt_m: float = ...) -> concurrent.futures.Future: ...

    def start_scenario(self, scenario: Scenario | str) -> concurrent.futures.Future: ...

    def stop_scenario(self) -> concurrent.futures.Future: ...

    def switch_controller(self, kind: str | None = None) -> concurrent.futures.Future: ...

    def land(self) -> concurrent.futures.Future: ...

    def emergency_disarm(self) -> concurrent.futures.Future: ...

    def set_recording(self, on: bool | None = None) -> concurrent.futures.Future: ...

    def set_payload(self, value: Any) -> concurrent.futures.Future: ...


def poll_snapshot(snapshot: Callable[[], EngineSnapshot], predicate: Callable[[EngineSnapshot], bool],
                  timeout_s: float, poll_s: float = 0.02) -> bool:
    """Poll ``snapshot()`` every ``poll_s`` s until ``predicate`` holds or ``timeout_s`` s pass
    (blocking); whether it held."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate(snapshot()):
            return True
        time.sleep(poll_s)
    return predicate(snapshot())

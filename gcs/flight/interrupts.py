"""Ctrl-C / SIGTERM during ``fxt fly``: :class:`Interrupts`, the signal handler's state.

The first interrupt lands (it cancels the flight, whose ``finally`` lands and disarms); the next one
while landing says how to stop waiting; the one after that stops waiting (the vehicle keeps
landing on its own, the flight then reports how it was left). An interrupt arriving once the flight
is already landing by itself counts as the second."""

from __future__ import annotations

import asyncio
import sys
from typing import Callable, TextIO

ALREADY_LANDING = "already landing; press Ctrl-C again to stop waiting (the vehicle keeps landing on its own)"


class Interrupts:
    """Call it from the loop's signal handler. ``cancel``: what the first interrupt does (cancel the
    flight task); ``landing`` is set by the flight when it starts landing; ``stop_waiting`` is set
    by the last interrupt. Messages go to ``out`` (stderr)."""

    def __init__(self, cancel: Callable[[], object], out: TextIO | None = None) -> None:
        self._cancel = cancel
        self._out = out
        self.landing = False
        self.cancelled = False
        self.warned = False
        self.stop_waiting = asyncio.Event()

    def _print(self, text: str) -> None:
        print(f"fxt fly: {text}", file=self._out if self._out is not None else sys.stderr, flush=True)

    def __call__(self) -> None:
        if self.stop_waiting.is_set():
            return
        if not self.cancelled and not self.landing:
            self.cancelled = True
            self._cancel()
        elif not self.warned:
            self.warned = True
            self._print(ALREADY_LANDING)
        else:
            self._print("stopped waiting for the landing")
            self.stop_waiting.set()

"""The payload of a flight: the vehicle's limit, the operator's text, and the one cursor over a
scenario's payload schedule (used by ``fxt simulate``, the campaign and the flight core)."""

from __future__ import annotations

import math
from typing import Any

from sim_vehicle.params import VehicleParams


PAYLOAD_PARAM = "SIM_PAYLOAD_G"  # the bundled emulator's payload parameter, grams


def max_payload_g() -> float:
    """The bundled vehicle's payload limit (g), the bound of its SIM_PAYLOAD_G parameter."""
    return VehicleParams.mambo().max_payload_kg * 1e3


def parse_payload_g(value: Any, limit_g: float) -> float:
    """A payload entered by the operator -> grams. ValueError with a clear message when it is
    empty, not a number, NaN/Inf, negative or above ``limit_g``."""
    if isinstance(value, bool):
        raise ValueError(f"payload must be a number of grams, got {value!r}")
    if isinstance(value, str):
        text = value.strip()
        if text.lower().endswith("g"):
            text = text[:-1].strip()
        if not text:
            raise ValueError("enter a payload in grams, e.g. 20")
        try:
            grams = float(text)
        except ValueError:
            raise ValueError(f"not a number: {value.strip()!r} (enter grams, e.g. 20)") from None
    elif isinstance(value, (int, float)):
        grams = float(value)
    else:
        raise ValueError(f"payload must be a number of grams, got {value!r}")
    if math.isnan(grams):
        raise ValueError("payload must be a number, got NaN")
    if math.isinf(grams):
        raise ValueError("payload must be finite")
    if grams < 0:
        raise ValueError(f"payload cannot be negative, got {grams:g} g")
    if grams > limit_g:
        raise ValueError(f"{grams:g} g is above the vehicle's limit of {limit_g:g} g")
    return grams


class PayloadCursor:
    """Walks a scenario's payload schedule ``((t_s, grams), ...)`` forward in scenario time.

    ``due(t_s)`` returns the grams of the last change due at or before ``t_s`` that was not returned
    yet (None when none is due), so the caller applies one change per period at most; changes at or
    before ``after_s`` are skipped (they are on board at the start: :meth:`Scenario.payload_g_at`).
    """

    __slots__ = ("_times", "_grams", "_next", "_n")

    def __init__(self, schedule, after_s: float | None = None) -> None:
        events = [(float(t), float(g)) for t, g in schedule
                  if after_s is None or t > after_s]
        self._times = [t for t, _ in events]
        self._grams = [g for _, g in events]
        self._next = 0
        self._n = len(events)

    @property
    def pending(self) -> bool:
        return self._next < self._n

    def due(self, t_s: float) -> float | None:
        """The grams on board from ``t_s`` when a change fell due since the last call, else None."""
        grams = None
        times, i, n = self._times, self._next, self._n
        while i < n and times[i] <= t_s + 1e-9:
            grams = self._grams[i]
            i += 1
        self._next = i
        return grams

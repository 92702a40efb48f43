"""The flight parameters of one vehicle (the profile's ``flight_params``; ArduPilot: GUID_OPTIONS bit 3,
ATC_ANGLE_BOOST 0) held while the app controls it: :class:`FlightParamsGuard`.

Written when the app takes control (``take``: before arming or switching to the offboard mode),
restored when it gives control back (``give_back``), and never restored while the vehicle is armed:
restoring GUID_OPTIONS under a hovering ArduPilot turns its thrust into a climb-rate demand. What
is still changed (``changed``) is what the user must set by hand when the app cannot restore it."""

from __future__ import annotations

import asyncio
import math
from typing import Callable

from gcs.flight.setup import apply_flight_params, restore_flight_params
from link.profiles import AutopilotProfile
from link.session import SavedParam, VehicleSession


class FlightParamsGuard:
    """The flight parameters of ``session``'s vehicle for ``profile``; ``say`` reports each change.

    ``take()`` and ``give_back()`` are serialised, so a restore in progress finishes before a new
    take-off writes them again."""

    def __init__(self, session: VehicleSession, profile: AutopilotProfile,
                 say: Callable[[str], None] | None = None) -> None:
        self.session = session
        self.profile = profile
        self.say = say or (lambda text: None)
        self._saved: list[SavedParam] = []
        self._lock = asyncio.Lock()
        self._held = False  # the flight values are on the vehicle (take() done, no give-back since)
        self._armed_since_take = False
        self.taken = 0  # how many times the parameters were written (tests, reports)

    @property
    def changed(self) -> list[SavedParam]:
        """The parameters at their flight value now, each with the user's value to restore."""
        return [p for p in self._saved if p.changed]

    async def take(self) -> None:
        """Write the flight parameters (once; again after a give-back). Raises what
        :func:`~gcs.flight.setup.apply_flight_params` raises (ParamRejected, ParamTimeout,
        UnsupportedSetup when the vehicle would read thrust as a climb rate), the ones written undone."""
        async with self._lock:
            if self._held:
                return
            left = {p.name: p for p in self.changed}  # a failed restore: keep the user's values
            fresh = await apply_flight_params(self.session, self.profile, self.say)
            self._saved = [left.get(p.name, p) for p in fresh]
            self._held = True
            self._armed_since_take = False
            self.taken += 1

    async def give_back(self, only_if: Callable[[], bool] | None = None) -> bool:
        """Restore what :meth:`take` changed, unless the vehicle is armed (or ``only_if()``, checked
        once the lock is held, is False). True when nothing is left changed."""
        async with self._lock:
            if not self.changed:
                self._saved, self._held = [], False
                return True
            if self.session.state.armed or (only_if is not None and not only_if()):
                return False
            restored = await restore_flight_params(self.session, self._saved, self.say)
            params = self.session.state.params
            # Keep what did not come back (restore_params says which, with the value to set by hand);
            # the next take() writes them all again, keeping the user's values of these.
            self._saved = [] if restored else [p for p in self.changed
                                               if not _same(params.get(p.name), p.previous)]
            self._held = False
            return not self._saved

    async def watch(self, idle: Callable[[], bool], poll_s: float = 0.2) -> None:
        """Give the parameters back once the vehicle, armed after they were taken, is seen disarmed
        with ``idle()`` true (the app no longer controls it: landed, disarmed, or a take-off that
        never flew). Runs until cancelled."""
        while True:
            st = self.session.state
            if self.changed:
                if st.armed:
                    self._armed_since_take = True
                elif self._armed_since_take and st.connected and idle():
                    if not await self.give_back(only_if=lambda: self._armed_since_take and idle()):
                        self._armed_since_take = False  # not retried until the next flight or the quit
            await asyncio.sleep(poll_s)

    def left_text(self) -> str:
        """The parameters still changed, each with the user's value, for a report ("" if none)."""
        return ", ".join(f"{p.name} = {p.flight:g} (set it back to {p.previous:g})" for p in self.changed)


def _same(value: float | None, expected: float) -> bool:
    return value is not None and math.isclose(value, expected, rel_tol=1e-6, abs_tol=1e-9)

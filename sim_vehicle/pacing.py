"""Real-time pacing of the emulator's control periods (issue 11: a real vehicle does not replay time).

A real vehicle whose link stalls keeps flying its last command in real time; nothing on it runs
faster than real time afterwards. The emulator's event loop can stall (a busy machine, SIGSTOP),
so on waking it owes the physics the elapsed time. :class:`Pacer` says how many control periods
are owed: the server advances physics and onboard loops by all of them in sub-steps of one
control period (dt stays bounded), but sends telemetry once, for the newest period, so no client
ever sees a burst of stale samples or a vehicle that moves faster than real time.

A wake-up owing more than ``overrun_tolerance_s`` beyond its deadline is an overrun: counted
once per late wake-up (``overruns``), with the time behind (``last_behind_s``, s). A backlog
longer than ``max_backlog_s`` is cut there (the clock re-bases: physics skips the rest, counted
in ``skipped_s``), so a stopped process does not spend seconds computing its past.

Pure: the caller passes the monotonic time (s); deterministic under an injected clock.
"""

from __future__ import annotations

import math

__all__ = ["Pacer"]


class Pacer:
    """``wake(now_s) -> periods owed`` (0 = not due yet); ``next_deadline_s`` for the next sleep.

    period_s: wall time per control period (control period / speed), s.
    overrun_tolerance_s: lateness (s) of a wake-up beyond its deadline that still counts as on time.
    max_backlog_s: most wall time one wake-up may owe (s); the rest is skipped and counted.
    """

    __slots__ = ("period_s", "overrun_tolerance_s", "max_backlog_s", "next_deadline_s", "overruns",
                 "last_behind_s", "skipped_s", "_max_periods")

    def __init__(self, period_s: float, overrun_tolerance_s: float = 0.1, max_backlog_s: float = 2.0) -> None:
        for name, v in (("period_s", period_s), ("overrun_tolerance_s", overrun_tolerance_s),
                        ("max_backlog_s", max_backlog_s)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0 s, got {v!r}")
        self.period_s = float(period_s)
        self.overrun_tolerance_s = float(overrun_tolerance_s)
        self.max_backlog_s = float(max_backlog_s)
        self._max_periods = max(1, int(max_backlog_s / period_s))
        self.reset()

    def reset(self) -> None:
        """Forget the schedule: the next ``wake`` starts it (owes one period at once)."""
        self.next_deadline_s: float | None = None
        self.overruns = 0
        self.last_behind_s = 0.0
        self.skipped_s = 0.0

    def restart(self) -> None:
        """Re-base at the next ``wake`` (lockstep hands the clock back) without clearing the counts."""
        self.next_deadline_s = None

    def wake(self, now_s: float) -> int:
        """Periods owed at ``now_s`` (each deadline <= now); advances the schedule past them.
        Sets ``last_behind_s`` and counts an overrun when this wake-up is late beyond tolerance."""
        if self.next_deadline_s is None:
            self.next_deadline_s = now_s
        late = now_s - self.next_deadline_s
        if late < 0.0:
            return 0
        n = int(late / self.period_s + 1e-9) + 1  # the epsilon: a deadline hit exactly is due
        self.last_behind_s = late
        if late > self.overrun_tolerance_s:
            self.overruns += 1
        if n > self._max_periods:
            self.skipped_s += (n - self._max_periods) * self.period_s
            n = self._max_periods
            self.next_deadline_s = now_s + self.period_s
        else:
            self.next_deadline_s += n * self.period_s
        return n

    @property
    def overran(self) -> bool:
        """The last ``wake`` was late beyond tolerance."""
        return self.last_behind_s > self.overrun_tolerance_s

    def delay_s(self, now_s: float) -> float:
        """Wall time to sleep until the next deadline (>= 0)."""
        if self.next_deadline_s is None:
            return 0.0
        d = self.next_deadline_s - now_s
        return d if d > 0.0 else 0.0

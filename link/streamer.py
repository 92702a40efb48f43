"""Setpoint pacing: a real-time streamer on absolute monotonic deadlines, and a telemetry-lockstep driver.

Both call a synchronous ``produce(t) -> bool`` once per period; ``produce`` computes the setpoint and
sends it (e.g. ``session.send_attitude_target(...)``) and returns False to stop. Neither ever re-sends
an old setpoint: if ``produce`` raises, stalls, or the state stream dries up, they STOP and record why
in ``.failed``, so the vehicle's own offboard-loss failsafe (PX4 COM_OF_LOSS_T, 1 s) fires instead of
flying on a stale command (mavlink-notes part 2 section 4, "setpoint starvation masked by the SDK").
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from dataclasses import dataclass
from typing import Awaitable, Callable, Protocol

from link.precise_sleep import TimerFdSleep, precise_sleep_available

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StreamerStats:
    """Counters of one run. Period errors are |actual - nominal| intervals between produce calls (ms)."""

    periods: int  # produce() calls
    missed: int  # deadlines skipped because the loop woke up more than one period late
    period_err_p50_ms: float
    period_err_p95_ms: float
    period_err_p99_ms: float
    period_err_max_ms: float
    max_lateness_ms: float  # worst (call time - its deadline), skipped deadlines excluded
    failed: str | None
    stop_reason: str
    stalls: int = 0  # survived stalls: wake-ups or produce calls STALL_REPORT_S or more late/long
    max_stall_ms: float = 0.0  # the longest of them
    run_s: float = 0.0  # time from the first deadline to the last produce call (s)


def _percentile(sorted_vals: list[float], pct: float) -> float:
    """Nearest-rank percentile of an ascending list (nan if empty)."""
    if not sorted_vals:
        return math.nan
    rank = max(1, math.ceil(pct / 100.0 * len(sorted_vals)))
    return sorted_vals[rank - 1]


class _Ring:
    """Fixed-size float ring buffer (no allocation per sample)."""

    __slots__ = ("_buf", "_n", "_i", "_full")

    def __init__(self, n: int) -> None:
        if n < 1:
            raise ValueError(f"ring size must be >= 1, got {n}")
        self._buf = [0.0] * n
        self._n = n
        self._i = 0
        self._full = False

    def append(self, v: float) -> None:
        self._buf[self._i] = v
        self._i += 1
        if self._i == self._n:
            self._i = 0
            self._full = True

    def values(self) -> list[float]:
        """Oldest first."""
        if self._full:
            return self._buf[self._i:] + self._buf[: self._i]
        return self._buf[: self._i]

    def clear(self) -> None:
        self._i = 0
        self._full = False


class SetpointStreamer:
    """Calls ``produce(t)`` at ``rate_hz`` on absolute deadlines ``t0 + k / rate_hz`` of ``clock``.

    ``t`` passed to ``produce`` is the ideal deadline time since the start of :meth:`run` (s), so a
    reference trajectory is sampled on the grid regardless of wake-up jitter. Waiting: ``sleep`` for
    the bulk (until ``spin_s`` before the deadline), then yield to the event loop (``sleep(0)``) until
    the deadline, which absorbs the ~1 ms rounding of asyncio timers without blocking other tasks.
    Measured at 200 Hz on the 2-vCPU dev box, idle loop: spin 0.5 ms (default) -> period error p99
    0.6 ms, ~2 % CPU; spin 1 ms -> p99 0.005 ms but ~19 % CPU (the spin is a busy yield).
    A wake-up more than one period late skips the stale deadlines (counted in ``missed``); there is
    never a catch-up burst. ``precise``: sleep to each deadline on a timerfd instead (Linux; no
    spin, ~0.1 ms late at worst on an idle machine; link.precise_sleep). A produce call longer than ``stall_timeout_s`` (default two periods) or an
    exception from it stops the streamer with ``failed`` set; ``produce`` returning a falsy value
    stops it normally. ``sleep`` is injectable with ``clock`` for deterministic tests.
    """

    def __init__(
        self,
        produce: Callable[[float], bool],
        rate_hz: float = 200.0,
        *,
        clock: Callable[[], float] = time.monotonic,
        stall_timeout_s: float | None = None,
        sleep: Callable[[float], Awaitable[None]] | None = None,
        spin_s: float = 0.0005,
        history: int = 4096,
        phase_ref: Callable[[], float | None] | None = None,
        phase_lead_s: float = 0.0005,
        precise: bool = False,
    ) -> None:
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a finite positive number, got {rate_hz!r}")
        self.period_s = 1.0 / float(rate_hz)
        if stall_timeout_s is None:
            stall_timeout_s = 2.0 * self.period_s
        if not (math.isfinite(stall_timeout_s) and stall_timeout_s > 0):
            raise ValueError(f"stall_timeout_s must be finite and > 0, got {stall_timeout_s!r}")
        if not (math.isfinite(spin_s) and spin_s >= 0):
            raise ValueError(f"spin_s must be finite and >= 0, got {spin_s!r}")
        if not (math.isfinite(phase_lead_s) and 0.0 <= phase_lead_s < self.period_s):
            raise ValueError(f"phase_lead_s must be in [0, period), got {phase_lead_s!r}")
        # Phase lock (optional): ``phase_ref()`` returns the clock time at which the latest state
        # sample arrived. The deadline grid slides, by at most PHASE_STEP_S per period, until each
        # deadline falls ``phase_lead_s`` after a sample's arrival, so a setpoint answers a sample
        # ~0.5 ms old instead of up to a period old. The grid stays absolute (no sleep(dt) drift).
        self._phase_ref = phase_ref
        self.phase_lead_s = float(phase_lead_s)
        self.rate_hz = float(rate_hz)
        self.stall_timeout_s = float(stall_timeout_s)
        self.spin_s = min(float(spin_s), self.period_s)
        # precise: sleep to each deadline on a timerfd (link.precise_sleep) instead of sleeping to
        # spin_s before it and yielding in a busy loop; only with the real clock and sleep, and
        # where a timerfd exists (else the spin, as without it)
        self.precise = bool(precise) and clock is time.monotonic and sleep is None and precise_sleep_available()
        self._produce = produce
        self._clock = clock
        self._sleep = sleep if sleep is not None else asyncio.sleep
        self._errors = _Ring(history)
        self._stop = False
        self.running = False
        self.periods = 0
        self.missed = 0
        self.max_lateness_s = 0.0
        self.stalls = 0
        self.max_stall_s = 0.0
        self.run_s = 0.0
        self.failed: str | None = None
        self.exception: BaseException | None = None
        self.stop_reason = ""

    STALL_REPORT_S = 0.05  # a hiccup this long (a VM steal, a GC pause) is counted as a survived stall

    def _note_stall(self, seconds: float) -> None:
        if seconds >= self.STALL_REPORT_S:
            self.stalls += 1
            if seconds > self.max_stall_s:
                self.max_stall_s = seconds

    def stop(self) -> None:
        """Ask :meth:`run` to return before its next produce call (effective within one period)."""
        self._stop = True

    def period_errors_ms(self) -> list[float]:
        """Signed actual-minus-nominal intervals between the last produce calls (ms), oldest first."""
        return self._errors.values()

    def stats(self) -> StreamerStats:
        errs = sorted(abs(e) for e in self._errors.values())
        return StreamerStats(
            periods=self.periods,
            missed=self.missed,
            period_err_p50_ms=_percentile(errs, 50),
            period_err_p95_ms=_percentile(errs, 95),
            period_err_p99_ms=_percentile(errs, 99),
            period_err_max_ms=errs[-1] if errs else math.nan,
            max_lateness_ms=self.max_lateness_s * 1e3,
            failed=self.failed,
            stop_reason=self.stop_reason,
            stalls=self.stalls,
            max_stall_ms=self.max_stall_s * 1e3,
            run_s=self.run_s,
        )

    def _fail(self, reason: str, exc: BaseException | None = None) -> None:
        self.failed = reason
        self.exception = exc
        self.stop_reason = reason
        log.error("setpoint streamer stopped: %s", reason)

    async def run(self, duration_s: float | None = None) -> StreamerStats:
        """Stream until produce stops it, :meth:`stop`, a failure, or ``duration_s`` (s) of deadlines."""
        if self.running:
            raise RuntimeError("SetpointStreamer.run() is already running")
        if duration_s is not None and not (math.isfinite(duration_s) and duration_s >= 0):
            raise ValueError(f"duration_s must be finite and >= 0, got {duration_s!r}")
        clock, sleep, produce = self._clock, self._sleep, self._produce
        period, spin, stall = self.period_s, self.spin_s, self.stall_timeout_s
        errors = self._errors
        errors.clear()
        self._stop = False
        self.running = True
        self.periods = self.missed = self.stalls = 0
        self.max_lateness_s = self.max_stall_s = self.run_s = 0.0
        self.failed = None
        self.exception = None
        self.stop_reason = ""
        # Number of deadlines in [0, duration): k * period < duration (tolerant of float rounding).
        end_k = None if duration_s is None else math.ceil(duration_s / period - 1e-9)
        timer = None
        if self.precise:
            try:
                timer = TimerFdSleep()
                spin = 0.0
            except OSError as exc:  # no timerfd after all (seccomp, fd limit): spin as before
                log.warning("precise sleep unavailable (%s): spinning %.2f ms before each deadline", exc, spin * 1e3)
        t0 = clock()
        k = 0
        last_call = -1.0
        try:
            while True:
                if end_k is not None and k >= end_k:
                    self.stop_reason = "duration reached"
                    break
                deadline = t0 + k * period
                now = clock()
                if timer is not None:
                    if deadline > now:
                        await timer.until(deadline)
                        now = clock()
                elif deadline - now > spin:
                    await sleep(deadline - now - spin)
                    now = clock()
                while now < deadline and not self._stop:
                    await sleep(0)
                    now = clock()
                if self._stop:
                    self.stop_reason = "stop() requested"
                    break
                late = now - deadline
                self.run_s = now - t0
                if late >= period:
                    self._note_stall(late)
                    # Woke up past the next deadline(s): drop them, produce once for the current slot.
                    skip = int(late / period)
                    self.missed += skip
                    k += skip
                    late -= skip * period
                    if end_k is not None and k >= end_k:
                        self.stop_reason = "duration reached"
                        break
                if late > self.max_lateness_s:
                    self.max_lateness_s = late
                if last_call >= 0.0:
                    errors.append((now - last_call - period) * 1e3)
                last_call = now
                try:
                    ok = produce(k * period)
                except Exception as exc:  # noqa: BLE001 - any producer error stops the stream
                    self._fail(f"produce raised {type(exc).__name__}: {exc}", exc)
                    break
                self.periods += 1
                took = clock() - now
                if took > period:
                    self._note_stall(took)
                if took > stall:
                    self._fail(f"produce stalled {took * 1e3:.1f} ms > {stall * 1e3:.1f} ms")
                    break
                if not ok:
                    self.stop_reason = f"produce returned {ok!r}"
                    break
                k += 1
                if self._phase_ref is not None:
                    t0 += self._phase_correction(t0 + k * period, period)
        finally:
            self.running = False
            if timer is not None:
                timer.close()
        return self.stats()

    PHASE_GAIN = 0.1
    PHASE_STEP_S = 5e-5  # at most 0.05 ms of period change per period from the phase lock

    def _phase_correction(self, next_deadline: float, period: float) -> float:
        """How far to slide the grid so the next deadline moves towards (arrival + lead)."""
        try:
            arrival = self._phase_ref()
        except Exception:  # noqa: BLE001 - a broken reference only disables the lock
            return 0.0
        if arrival is None or not math.isfinite(arrival):
            return 0.0
        err = arrival + self.phase_lead_s - next_deadline
        err -= period * round(err / period)  # wrap into [-period/2, period/2]
        step = self.PHASE_GAIN * err
        cap = self.PHASE_STEP_S
        return cap if step > cap else (-cap if step < -cap else step)


class _SampleSource(Protocol):
    sample_count: int

    async def next_sample(self, timeout_s: float, after: int | None = None): ...


@dataclass(frozen=True)
class LockstepStats:
    periods: int  # produce() calls, one per state sample used
    skipped_samples: int  # samples that arrived while produce was busy (only the newest is used)
    failed: str | None
    stop_reason: str


class LockstepDriver:
    """Calls ``produce(t)`` once per state sample received from ``session`` (lockstep with telemetry).

    ``t`` is vehicle time since the first sample (s), from the samples' ``time_boot_ms``; the sample
    that triggered the call is ``driver.sample`` (also ``session.latest_sample``). No sample within
    ``timeout_s`` of wall time stops the driver with ``failed`` set; so do an exception from produce
    and (if given) a produce call longer than ``stall_timeout_s``. ``duration_s`` is vehicle time.
    """

    def __init__(
        self,
        session: _SampleSource,
        produce: Callable[[float], bool],
        *,
        timeout_s: float = 1.0,
        stall_timeout_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"timeout_s must be finite and > 0, got {timeout_s!r}")
        if stall_timeout_s is not None and not (math.isfinite(stall_timeout_s) and stall_timeout_s > 0):
            raise ValueError(f"stall_timeout_s must be finite and > 0, got {stall_timeout_s!r}")
        self._session = session
        self._produce = produce
        self.timeout_s = float(timeout_s)
        self.stall_timeout_s = stall_timeout_s
        self._clock = clock
        self._stop = False
        self.running = False
        self.sample = None
        self.periods = 0
        self.skipped_samples = 0
        self.failed: str | None = None
        self.exception: BaseException | None = None
        self.stop_reason = ""

    def stop(self) -> None:
        """Ask :meth:`run` to return before its next produce call."""
        self._stop = True

    def stats(self) -> LockstepStats:
        return LockstepStats(self.periods, self.skipped_samples, self.failed, self.stop_reason)

    def _fail(self, reason: str, exc: BaseException | None = None) -> None:
        self.failed = reason
        self.exception = exc
        self.stop_reason = reason
        log.error("lockstep driver stopped: %s", reason)

    async def run(self, duration_s: float | None = None) -> LockstepStats:
        if self.running:
            raise RuntimeError("LockstepDriver.run() is already running")
        if duration_s is not None and not (math.isfinite(duration_s) and duration_s >= 0):
            raise ValueError(f"duration_s must be finite and >= 0, got {duration_s!r}")
        session, produce, clock = self._session, self._produce, self._clock
        self._stop = False
        self.running = True
        self.periods = self.skipped_samples = 0
        self.failed = None
        self.exception = None
        self.stop_reason = ""
        seen = session.sample_count
        t0_ms: int | None = None
        try:
            while True:
                if self._stop:
                    self.stop_reason = "stop() requested"
                    break
                try:
                    sample = await session.next_sample(self.timeout_s, after=seen)
                except (TimeoutError, asyncio.TimeoutError):
                    self._fail(f"no state sample within {self.timeout_s:g} s")
                    break
                except Exception as exc:  # noqa: BLE001 - session closed etc.
                    self._fail(f"state stream ended: {type(exc).__name__}: {exc}", exc)
                    break
                if self._stop:
                    self.stop_reason = "stop() requested"
                    break
                count = session.sample_count
                self.skipped_samples += max(0, count - seen - 1)
                seen = count
                self.sample = sample
                if t0_ms is None:
                    t0_ms = sample.time_boot_ms
                t = (sample.time_boot_ms - t0_ms) * 1e-3
                if duration_s is not None and t >= duration_s - 1e-9:
                    self.stop_reason = "duration reached"
                    break
                started = clock()
                try:
                    ok = produce(t)
                except Exception as exc:  # noqa: BLE001
                    self._fail(f"produce raised {type(exc).__name__}: {exc}", exc)
                    break
                self.periods += 1
                if self.stall_timeout_s is not None:
                    took = clock() - started
                    if took > self.stall_timeout_s:
                        self._fail(f"produce stalled {took * 1e3:.1f} ms > {self.stall_timeout_s * 1e3:.1f} ms")
                        break
                if not ok:
                    self.stop_reason = f"produce returned {ok!r}"
                    break
        finally:
            self.running = False
        return self.stats()

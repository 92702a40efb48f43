"""SetpointStreamer / LockstepDriver: absolute deadlines, skipped deadlines, stop-on-failure.

A fake clock whose time only moves when the streamer sleeps makes these deterministic (no wall-clock
assertions): ``sleep(d)`` advances it by ``d`` plus an optional injected oversleep.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass

import pytest

from link.streamer import LockstepDriver, SetpointStreamer


class FakeTime:
    def __init__(self, t0: float = 1000.0, oversleep_s: float = 0.0003) -> None:
        self.now = t0
        self.oversleep_s = oversleep_s  # every non-zero sleep overshoots a bit, like epoll's ms rounding
        self.extra: dict[int, float] = {}  # sleep call index -> extra delay (a stalled event loop)
        self.sleeps = 0

    def clock(self) -> float:
        return self.now

    async def sleep(self, d: float) -> None:
        self.sleeps += 1
        if d > 0:
            self.now += d + self.oversleep_s
        else:
            self.now += 2e-5  # one event-loop turn
        self.now += self.extra.pop(self.sleeps, 0.0)
        await asyncio.sleep(0)


def make(produce, ft: FakeTime, rate_hz: float = 200.0, **kw) -> SetpointStreamer:
    return SetpointStreamer(produce, rate_hz, clock=ft.clock, sleep=ft.sleep, **kw)


async def test_absolute_deadlines_do_not_drift_over_1000_periods():
    ft = FakeTime(oversleep_s=0.0004)  # each bulk sleep overshoots 0.4 ms: a sleep(dt) loop would drift 0.4 s
    calls: list[tuple[float, float]] = []

    def produce(t: float) -> bool:
        calls.append((t, ft.now))
        return True

    s = make(produce, ft)
    t_start = ft.now
    st = await s.run(duration_s=5.0)
    assert st.periods == 1000 and len(calls) == 1000
    assert st.missed == 0 and st.failed is None
    # The ideal times passed to produce are the grid k/200 exactly.
    assert all(math.isclose(t, k * 0.005, abs_tol=1e-12) for k, (t, _) in enumerate(calls))
    # The 1000th call happens at its absolute deadline (+ less than a period of wake-up error): no drift.
    last_t, last_wall = calls[-1]
    assert 0.0 <= last_wall - (t_start + last_t) < 0.001
    # Every call lands on or just after its own deadline.
    assert max(w - (t_start + t) for t, w in calls) < 0.001
    assert st.period_err_max_ms < 1.0


async def test_a_30ms_stall_is_counted_as_missed_without_a_catch_up_burst():
    ft = FakeTime()
    walls: list[float] = []
    ts: list[float] = []

    def produce(t: float) -> bool:
        walls.append(ft.now)
        ts.append(t)
        return True

    ft.extra[40] = 0.030  # the event loop is blocked for 30 ms around the 40th sleep call
    s = make(produce, ft)
    st = await s.run(duration_s=1.0)
    assert st.failed is None
    assert st.missed in (5, 6)  # 30 ms at 5 ms periods
    assert st.periods + st.missed == 200
    gaps = [b - a for a, b in zip(walls, walls[1:])]
    # No catch-up burst: never three calls within one period (a burst would send the 5 skipped
    # setpoints back to back); the call right after the stall may sit close to the next grid point.
    assert all(g1 + g2 > 0.005 for g1, g2 in zip(gaps, gaps[1:]))
    assert sum(g < 0.004 for g in gaps) <= 1
    # The one long gap is the stall itself.
    assert max(gaps) > 0.030
    # produce saw the skipped slots as a jump on the grid, not as re-sent old times.
    assert all(b > a for a, b in zip(ts, ts[1:]))
    assert st.period_err_max_ms > 25.0


async def test_producer_exception_stops_within_one_period():
    ft = FakeTime()
    calls = []

    def produce(t: float) -> bool:
        calls.append(t)
        if len(calls) == 10:
            raise ZeroDivisionError("controller blew up")
        return True

    s = make(produce, ft)
    t0 = ft.now
    st = await s.run(duration_s=10.0)
    assert len(calls) == 10  # no call after the failing one: nothing stale is re-sent
    assert st.failed is not None and "ZeroDivisionError" in st.failed
    assert isinstance(s.exception, ZeroDivisionError)
    assert ft.now - t0 < 10 * 0.005 + 0.005  # returned within the failing period


async def test_producer_stall_stops_the_streamer():
    ft = FakeTime()
    n = 0

    def produce(t: float) -> bool:
        nonlocal n
        n += 1
        if n == 5:
            ft.now += 0.020  # this produce call took 20 ms (> 2 periods)
        return True

    s = make(produce, ft)
    st = await s.run(duration_s=1.0)
    assert n == 5
    assert st.failed is not None and "stalled" in st.failed


async def test_produce_false_stops_normally_and_stop_method_works():
    ft = FakeTime()
    s = make(lambda t: t < 0.05, ft)
    st = await s.run()
    assert st.failed is None and st.periods == 11 and "False" in st.stop_reason

    s2 = make(lambda t: True, ft)
    task = asyncio.create_task(s2.run())
    for _ in range(50):
        await asyncio.sleep(0)
    s2.stop()
    st2 = await asyncio.wait_for(task, 1.0)
    assert st2.failed is None and st2.stop_reason == "stop() requested" and st2.periods > 0


def test_bad_arguments_raise():
    for bad in (0, -1, math.nan, math.inf):
        with pytest.raises(ValueError):
            SetpointStreamer(lambda t: True, bad)
    with pytest.raises(ValueError):
        SetpointStreamer(lambda t: True, 100.0, stall_timeout_s=-1.0)


@pytest.mark.realtime
async def test_real_clock_smoke():
    # Real asyncio timers: only structural assertions (no timing thresholds).
    n = 0

    def produce(t: float) -> bool:
        nonlocal n
        n += 1
        return True

    st = await SetpointStreamer(produce, 500.0).run(duration_s=0.05)
    assert st.failed is None and n + st.missed == 25


@dataclass
class _S:
    time_boot_ms: int


class FakeSource:
    """Stands in for VehicleSession.next_sample / sample_count (same future-based hand-off)."""

    def __init__(self) -> None:
        self.sample_count = 0
        self.latest = None
        self._waiters: list[asyncio.Future] = []

    def push(self, tbm: int) -> None:
        self.sample_count += 1
        self.latest = _S(tbm)
        waiters, self._waiters = self._waiters, []
        for f in waiters:
            if not f.done():
                f.set_result(None)

    async def next_sample(self, timeout_s: float, after: int | None = None):
        after = self.sample_count if after is None else after
        if self.sample_count <= after:
            fut = asyncio.get_running_loop().create_future()
            self._waiters.append(fut)
            await asyncio.wait_for(fut, timeout_s)
        return self.latest


async def spin(n: int = 5) -> None:
    for _ in range(n):
        await asyncio.sleep(0)


async def test_lockstep_one_produce_per_sample_and_timeout_stops():
    src = FakeSource()
    ts: list[float] = []

    def produce(t: float) -> bool:
        ts.append(t)
        return True

    drv = LockstepDriver(src, produce, timeout_s=0.05)
    task = asyncio.create_task(drv.run())
    await asyncio.sleep(0)
    for k in range(20):
        src.push(5000 + 5 * k)
        await spin()
    st = await asyncio.wait_for(task, 2.0)
    assert ts == pytest.approx([0.005 * k for k in range(20)])
    assert st.periods == 20 and st.skipped_samples == 0
    assert st.failed is not None and "no state sample" in st.failed


async def test_lockstep_uses_newest_sample_and_counts_skipped():
    src = FakeSource()
    ts: list[float] = []
    drv = LockstepDriver(src, lambda t: ts.append(t) or len(ts) < 3, timeout_s=0.5)
    task = asyncio.create_task(drv.run())
    await spin()
    src.push(0)
    await spin()
    for tbm in (5, 10, 15):  # three samples before the driver runs again
        src.push(tbm)
    await spin()
    src.push(20)
    st = await asyncio.wait_for(task, 1.0)
    assert ts[0] == 0.0 and ts[1] == pytest.approx(0.015)
    assert st.skipped_samples >= 2 and st.failed is None


async def test_lockstep_producer_exception_stops():
    src = FakeSource()

    def produce(t: float) -> bool:
        raise RuntimeError("nope")

    drv = LockstepDriver(src, produce, timeout_s=0.5)
    task = asyncio.create_task(drv.run())
    await spin()
    src.push(1)
    st = await asyncio.wait_for(task, 1.0)
    assert st.periods == 0 and "RuntimeError" in st.failed


async def test_phase_lock_slides_deadlines_to_just_after_the_sample_arrivals():
    """With a phase reference (the latest sample's arrival time) the grid moves, by at most 0.05 ms per
    period, until each deadline falls phase_lead_s after an arrival; without one, nothing moves."""
    clock = {"t": 100.0}

    async def sleep(dt):
        clock["t"] += max(dt, 0.0) if dt > 0 else 1e-6

    period = 0.005
    arrival_offset = 0.0031  # samples arrive 3.1 ms into each of our periods

    def last_arrival():
        t = clock["t"]
        k = (t - 100.0 - arrival_offset) // period
        return 100.0 + arrival_offset + k * period

    calls = []

    def produce(t):
        calls.append(clock["t"])
        return True

    s = SetpointStreamer(produce, 200.0, clock=lambda: clock["t"], sleep=sleep, spin_s=0.0,
                         phase_ref=last_arrival, phase_lead_s=0.0005)
    await s.run(duration_s=3.0)
    phase = [((c - 100.0 - arrival_offset) % period) for c in calls[-50:]]
    assert all(abs(p - 0.0005) < 0.0002 for p in phase), phase[:5]
    gaps = [b - a for a, b in zip(calls, calls[1:])]
    assert max(abs(g - period) for g in gaps) <= 5e-5 + 2e-6  # the lock never jerks the period


@pytest.mark.parametrize("stall_s,survives", [(0.6, True), (1.2, True), (1.6, False)])
async def test_a_stall_inside_a_period_is_judged_like_one_between_periods(stall_s, survives):
    """The flight's streamer (gcs.flight.core) on PX4's COM_OF_LOSS_T: a 0.6 s SIGSTOP that lands inside
    a control period is survived, as one between two periods is (it stopped flights at a 0.5 s limit);
    only a period that took 1.5 x the vehicle's timeout stops the stream."""
    from gcs.flight.core import STALL_SHARE_OF_FAILSAFE
    from link.profiles import PX4

    ft = FakeTime()
    n = 0

    def produce(t: float) -> bool:
        nonlocal n
        n += 1
        if n == 50:
            ft.now += stall_s  # the process was stopped inside this call
        return True

    s = make(produce, ft, stall_timeout_s=STALL_SHARE_OF_FAILSAFE * PX4.setpoint_timeout_s)
    st = await s.run(duration_s=3.0)
    assert (st.failed is None) is survives, st.failed
    if survives:
        assert st.stalls >= 1 and st.max_stall_ms >= stall_s * 1e3 and n > 50

"""link.precise_sleep: deadlines slept to on a timerfd (no spin), and the streamer that uses it."""

from __future__ import annotations

import asyncio
import os
import sys
import time

import pytest

from link.precise_sleep import TimerFdSleep, precise_sleep_available
from link.streamer import SetpointStreamer

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="timerfd is Linux's")


def _open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


@linux_only
def test_a_timerfd_exists_on_linux():
    assert precise_sleep_available()


@linux_only
async def test_sleep_never_returns_before_its_deadline_and_past_deadlines_return_at_once():
    with TimerFdSleep() as s:
        for k in range(20):
            deadline = time.monotonic() + 0.0005 + 0.0001 * k
            await s.until(deadline)
            assert time.monotonic() >= deadline
        t = time.monotonic()
        await s.until(t - 1.0)  # past: one turn of the loop
        await s.sleep(0.0)
        await s.sleep(0.001)
        assert time.monotonic() >= t + 0.001


@linux_only
async def test_a_cancelled_sleep_leaves_the_sleeper_usable():
    with TimerFdSleep() as s:
        task = asyncio.ensure_future(s.until(time.monotonic() + 10.0))
        await asyncio.sleep(0.01)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        deadline = time.monotonic() + 0.002
        await asyncio.wait_for(s.until(deadline), 5.0)  # the 10 s arming was replaced
        assert time.monotonic() >= deadline


@linux_only
async def test_close_releases_the_descriptor():
    n0 = _open_fds()
    s = TimerFdSleep()
    assert _open_fds() == n0 + 1
    s.close()
    s.close()  # idempotent
    assert _open_fds() == n0
    with pytest.raises(RuntimeError):
        await s.until(time.monotonic() + 0.01)


@linux_only
async def test_the_precise_streamer_calls_produce_every_period_without_spinning_and_closes_its_timer():
    calls = []
    n0 = _open_fds()
    s = SetpointStreamer(lambda t: calls.append(t) or True, 200.0, precise=True)
    assert s.precise
    stats = await asyncio.wait_for(s.run(duration_s=0.1), 10.0)
    assert stats.periods + stats.missed == 20 and stats.failed is None
    assert calls[:3] == [0.0, 0.005, 0.01]
    assert _open_fds() == n0


def test_an_injected_clock_or_sleep_keeps_the_streamer_on_its_own_sleep():
    async def fake_sleep(dt: float) -> None:
        return None

    assert not SetpointStreamer(lambda t: True, 200.0, sleep=fake_sleep, precise=True).precise
    assert not SetpointStreamer(lambda t: True, 200.0, clock=lambda: 0.0, precise=True).precise

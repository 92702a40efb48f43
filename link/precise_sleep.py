"""Sub-millisecond sleeps on the asyncio loop: a Linux timerfd armed on an absolute deadline.

``asyncio.sleep`` wakes through ``epoll_wait``, whose timeout has a resolution of one millisecond,
rounded up: a 200 Hz loop sleeping to its deadline wakes 0-1 ms late (period error p95 ~1 ms), so
the streamer used to yield in a busy loop for the last 0.5 ms (~2 % of a core per loop; a fleet of
ten loops could not afford it). A timerfd has nanosecond resolution and wakes the same ``epoll_wait``
as a readable file descriptor, within tens of microseconds of the deadline, without spinning.

:class:`TimerFdSleep` is available where ``timerfd_create`` is (Linux, through ctypes: Python 3.11
has no os.timerfd_*); :func:`precise_sleep_available` says whether it is. One instance serves one
task at a time (one pending sleep); ``close()`` releases the descriptor.
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import math
import os
import sys
import time

__all__ = ["TimerFdSleep", "precise_sleep_available"]

_CLOCK_MONOTONIC = 1
_TFD_NONBLOCK = 0o4000
_TFD_CLOEXEC = 0o2000000
_TFD_TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


def _load_libc():
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        create, settime = libc.timerfd_create, libc.timerfd_settime
    except (OSError, AttributeError):
        return None
    create.argtypes, create.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    settime.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Itimerspec), ctypes.c_void_p]
    settime.restype = ctypes.c_int
    return libc


_LIBC = _load_libc()
# time.monotonic() must read the timerfd's clock (CLOCK_MONOTONIC) for absolute deadlines to agree
_SAME_CLOCK = time.get_clock_info("monotonic").implementation == "clock_gettime(CLOCK_MONOTONIC)"


def precise_sleep_available() -> bool:
    """Whether :class:`TimerFdSleep` can be made here (Linux with timerfd and time.monotonic on
    CLOCK_MONOTONIC)."""
    return _LIBC is not None and _SAME_CLOCK


class TimerFdSleep:
    """``await sleeper.sleep(delay_s)`` / ``await sleeper.until(deadline)``: wake at the deadline
    of ``time.monotonic()`` to within the loop's latency (tens of microseconds), not epoll's 1 ms.
    Made on (and for) the running loop; OSError where no timerfd can be made."""

    __slots__ = ("_loop", "_fd", "_spec", "_fut", "_closed")

    def __init__(self, loop: asyncio.AbstractEventLoop | None = None) -> None:
        if not precise_sleep_available():
            raise OSError("no timerfd on this system")
        fd = _LIBC.timerfd_create(_CLOCK_MONOTONIC, _TFD_NONBLOCK | _TFD_CLOEXEC)
        if fd < 0:
            err = ctypes.get_errno()
            raise OSError(err, f"timerfd_create: {os.strerror(err)}")
        self._fd = fd
        self._loop = loop if loop is not None else asyncio.get_running_loop()
        self._spec = _Itimerspec()
        self._fut: asyncio.Future | None = None
        self._closed = False
        try:
            self._loop.add_reader(fd, self._fired)
        except Exception:
            os.close(fd)
            raise

    def _fired(self) -> None:
        try:
            os.read(self._fd, 8)  # the expiration count; clears readability
        except BlockingIOError:  # re-armed since: not this deadline's wake-up
            return
        fut = self._fut
        if fut is not None and not fut.done():
            fut.set_result(None)

    def _arm(self, deadline: float) -> None:
        spec = self._spec
        sec = math.floor(deadline)
        spec.it_value.tv_sec = sec
        spec.it_value.tv_nsec = max(1, int((deadline - sec) * 1e9))  # all zeros would disarm
        if _LIBC.timerfd_settime(self._fd, _TFD_TIMER_ABSTIME, ctypes.byref(spec), None) != 0:
            err = ctypes.get_errno()
            raise OSError(err, f"timerfd_settime: {os.strerror(err)}")

    async def until(self, deadline: float) -> None:
        """Sleep until ``time.monotonic() >= deadline`` (returns at once for a past one)."""
        if self._closed:
            raise RuntimeError("TimerFdSleep is closed")
        if deadline <= time.monotonic():
            await asyncio.sleep(0)
            return
        self._fut = fut = self._loop.create_future()
        self._arm(deadline)
        try:
            await fut
        finally:
            self._fut = None

    async def sleep(self, delay_s: float) -> None:
        """Sleep ``delay_s`` seconds (0 or less: one turn of the loop, as asyncio.sleep(0))."""
        if delay_s <= 0.0:
            await asyncio.sleep(0)
            return
        await self.until(time.monotonic() + delay_s)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._loop.remove_reader(self._fd)
        except Exception:  # noqa: BLE001 - a closed loop has forgotten its readers already
            pass
        os.close(self._fd)

    def __enter__(self) -> "TimerFdSleep":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

"""The child side of :class:`gcs.engine.process.ProcessFlightEngine`: a ThreadFlightEngine behind a
pipe, at the CPU priority it was asked for (spawned: a fresh interpreter runs :func:`child_main`)."""

from __future__ import annotations

import collections
import concurrent.futures
import contextlib
import gc
import itertools
import math
import multiprocessing
import multiprocessing.connection
import os
import signal
import socket
import sys
import threading
import time
from typing import Any, Callable

from gcs.engine.thread import ThreadFlightEngine
from gcs.flight.actions import LAND_TIMEOUT_S
from gcs.flight.options import FlightOptions


PRIORITIES = ("auto", "fifo", "nice", "normal")
RT_PRIORITY = 10  # SCHED_FIFO priority of the child: low among real-time tasks (1..99)
CHILD_NICE = -10

# Commands the child accepts (ThreadFlightEngine methods returning Future[ActionResult], plus the
# generic ``submit``/``call`` of a picklable function of the FlightCore).
COMMANDS = frozenset({"arm", "takeoff", "start_scenario", "stop_scenario", "switch_controller", "land",
                       "emergency_disarm", "set_recording", "set_payload", "submit", "call"})


class _ChildServer:
    """The child's main thread: the pipe to the parent, in front of a ThreadFlightEngine (own thread)."""

    def __init__(self, conn, engine: ThreadFlightEngine, publish_hz: float) -> None:
        self.conn = conn
        self.engine = engine
        self.period_s = 1.0 / publish_hz
        self.last_hist_t = -math.inf
        self.results: collections.deque = collections.deque()  # (id, ok, payload), appended from any thread
        self.wake_r, self.wake_w = socket.socketpair()
        self.wake_w.setblocking(False)
        self.closing: threading.Thread | None = None
        self.closed = threading.Event()

    def _wake(self) -> None:
        with contextlib.suppress(OSError):  # full buffer: a wake-up is pending anyway
            self.wake_w.send(b"\0")

    def _history_delta(self) -> dict | None:
        """The points appended since the last message (history t_s is strictly increasing)."""
        board = self.engine.board
        with board.lock:  # the control period takes it too: a few index reads only
            ts = board.hist["t_s"]
            n = len(ts)
            k = 0
            last = self.last_hist_t
            while k < n and ts[n - 1 - k] > last:
                k += 1
            if not k:
                return None
            # From the right end: O(k), however long the deques are.
            out = {key: list(itertools.islice(reversed(d), k))[::-1] for key, d in board.hist.items()}
        self.last_hist_t = out["t_s"][-1]
        return out

    def _info(self) -> tuple:
        eng = self.engine
        link = eng.link
        proc = getattr(link, "proc", None)
        return (eng.closed, eng.error, proc.pid if proc is not None else None, getattr(link, "url", None))

    def _send(self, msg) -> bool:
        try:
            self.conn.send(msg)
            return True
        except (OSError, EOFError):  # the parent is gone
            return False
        except Exception as exc:  # noqa: BLE001 - unpicklable result: say so instead
            if msg[0] == "result":
                return self._send(("result", msg[1], False, RuntimeError(f"result not picklable: {exc!r}")))
            raise

    def publish(self) -> bool:
        eng = self.engine
        return self._send(("state", eng.snapshot(), self._history_delta(), eng.drain_events(), self._info()))

    def _command(self, cid: int, name: str, args: tuple, kwargs: dict) -> None:
        if name not in COMMANDS:
            self.results.append((cid, False, ValueError(f"unknown engine command {name!r}")))
            return
        try:
            fut = getattr(self.engine, name)(*args, **kwargs)
        except Exception as exc:  # noqa: BLE001 - returned to the caller
            self.results.append((cid, False, exc))
            return

        def done(f: concurrent.futures.Future) -> None:  # in the engine's thread, or here
            try:
                self.results.append((cid, True, f.result()))
            except BaseException as exc:  # noqa: BLE001 - returned to the caller
                self.results.append((cid, False, exc))
            self._wake()

        fut.add_done_callback(done)

    def _call_engine(self, cid: int, fn: Callable[[ThreadFlightEngine], Any]) -> None:
        try:
            self.results.append((cid, True, fn(self.engine)))
        except Exception as exc:  # noqa: BLE001 - returned to the caller
            self.results.append((cid, False, exc))

    def _start_close(self, land: bool, timeout_s: float) -> None:
        if self.closing is not None:
            return

        def close() -> None:
            try:
                self.engine.close(land=land, timeout_s=timeout_s)
            finally:
                self.closed.set()
                self._wake()

        # Off the main thread: snapshots keep flowing while the vehicle lands.
        self.closing = threading.Thread(target=close, name="fxt-engine-close", daemon=True)
        self.closing.start()

    def run(self) -> None:
        next_pub = time.monotonic()
        parent_alive = True
        waitables = [self.conn, self.wake_r]
        while True:
            now = time.monotonic()
            ready = multiprocessing.connection.wait(waitables, max(0.0, next_pub - now)) if parent_alive else \
                multiprocessing.connection.wait([self.wake_r], max(0.0, next_pub - now))
            if self.wake_r in ready:
                with contextlib.suppress(OSError):
                    self.wake_r.recv(4096)
            if parent_alive and self.conn in ready:
                try:
                    msg = self.conn.recv()
                except (EOFError, OSError):
                    # The parent is gone without closing: land and stop on our own.
                    parent_alive = False
                    self._start_close(True, LAND_TIMEOUT_S + 30.0)
                    continue
                kind = msg[0]
                if kind == "cmd":
                    self._command(*msg[1:])
                elif kind == "engine":
                    self._call_engine(*msg[1:])
                elif kind == "close":
                    self._start_close(*msg[1:])
            if self.results and parent_alive:
                parent_alive = self.publish()  # the state first: a done future implies a fresh snapshot
                while self.results and parent_alive:
                    cid, ok, payload = self.results.popleft()
                    parent_alive = self._send(("result", cid, ok, payload))
            if self.closed.is_set():
                if parent_alive:
                    self.publish()
                    self._send(("closed", self.engine.error))
                return
            now = time.monotonic()
            if now >= next_pub:
                if parent_alive:
                    parent_alive = self.publish()
                    if not parent_alive:
                        self._start_close(True, LAND_TIMEOUT_S + 30.0)
                next_pub += self.period_s
                if next_pub < now:  # late (e.g. a slow send): no burst to catch up
                    next_pub = now + self.period_s


def raise_priority(mode: str = "auto") -> str:
    """Ask for a better CPU priority for the calling thread (Linux: scheduling policy and nice
    value are per thread): "fifo" SCHED_FIFO at RT_PRIORITY, "nice" nice CHILD_NICE, "auto" the
    first of the two the OS permits, "normal" nothing. Threads and processes it starts later do
    not inherit it (SCHED_RESET_ON_FORK). Returns what was obtained ("SCHED_FIFO 10",
    "nice -10", or "normal: <why>")."""
    if mode not in PRIORITIES:
        raise ValueError(f"priority must be one of {', '.join(PRIORITIES)}, got {mode!r}")
    if mode == "normal":
        return "normal"
    if not sys.platform.startswith("linux"):
        return "normal: not Linux"
    reset = getattr(os, "SCHED_RESET_ON_FORK", 0)
    why = []
    if mode in ("auto", "fifo"):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO | reset, os.sched_param(RT_PRIORITY))
            return f"SCHED_FIFO {RT_PRIORITY}"
        except (OSError, AttributeError) as exc:
            why.append(f"SCHED_FIFO refused ({exc.strerror if isinstance(exc, OSError) else exc})")
    if mode in ("auto", "nice"):
        try:
            os.setpriority(os.PRIO_PROCESS, 0, CHILD_NICE)
            with contextlib.suppress(OSError, AttributeError):  # a started emulator gets nice 0 back
                os.sched_setscheduler(0, os.SCHED_OTHER | reset, os.sched_param(0))
            return f"nice {CHILD_NICE}"
        except OSError as exc:
            why.append(f"nice {CHILD_NICE} refused ({exc.strerror})")
    return "normal: " + "; ".join(why)


class ChildFlightEngine(ThreadFlightEngine):
    """The child's ThreadFlightEngine: its control thread takes the CPU priority itself, first thing,
    so nothing it starts (the emulator subprocess) ever ran with it. Hooks ThreadFlightEngine's thread
    entry point (``_thread_main``); if that hook went away the priority is reported as not set."""

    priority_mode = "normal"
    priority_got = ""

    def _thread_main(self) -> None:
        try:
            self.priority_got = raise_priority(self.priority_mode)
        except Exception as exc:  # noqa: BLE001 - never stop the flight for this
            self.priority_got = f"normal: {exc}"
        super()._thread_main()


def child_main(conn, opts: FlightOptions, engine_kwargs: dict, publish_hz: float, log_path: str | None,
                freeze_gc: bool, priority: str = "auto") -> None:
    """Entry point of the child process (spawned: a fresh interpreter)."""
    # Ctrl-C in the terminal reaches the whole foreground process group: the parent decides, the
    # child lands first. A process group of our own keeps the terminal's SIGINT/SIGQUIT/SIGTSTP
    # off the emulator subprocess too (it has its own SIGINT handler: it would shut the vehicle
    # down); SIG_IGN covers a SIGINT sent to the child's pid.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with contextlib.suppress(OSError):
        os.setpgid(0, 0)
    if log_path:
        fd = os.open(log_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o600)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        sys.stdout = os.fdopen(1, "w", buffering=1, closefd=False)
        sys.stderr = os.fdopen(2, "w", buffering=1, closefd=False)
    if priority == "auto" and opts.lockstep:
        priority = "normal"  # vehicle-paced and flat out: a real-time policy would starve the box
    # This I/O thread too: descheduled while it holds the GIL, it would hold up the control thread.
    got_io = raise_priority(priority)
    engine = ChildFlightEngine(opts, **engine_kwargs)
    engine.priority_mode = priority
    engine.start()
    got = engine.priority_got or "normal: the engine thread's priority hook did not run"
    if priority == "normal" and opts.lockstep:
        got = "normal (lockstep: paced by the vehicle)"
    engine.board.event("warning" if got.startswith("normal:") else "info",
                       f"engine process {os.getpid()}: CPU priority {got} (I/O thread: {got_io})")
    if freeze_gc:
        # Everything imported so far lives for ever: keep full collections off it, so a GC pass
        # stalls the control thread for less (as gcs.tui.app.tune_gc_for_ui does for the UI).
        gc.collect()
        gc.freeze()
    server = _ChildServer(conn, engine, publish_hz)
    try:
        server.run()
    finally:
        if server.closing is None:  # an error in the server loop: still land and stop
            server._start_close(True, LAND_TIMEOUT_S + 30.0)
        server.closed.wait(LAND_TIMEOUT_S + 40.0)
        with contextlib.suppress(Exception):
            conn.close()


# ------------------------------------------------------------------ the parent

"""The flight engine in a child process, behind the ThreadFlightEngine API (the dashboard's default).

Why: a :class:`~gcs.engine.thread.ThreadFlightEngine` runs its 200 Hz loop in a thread of the dashboard's
process, so every frame Textual renders and every GC pass of its heap holds the GIL the control
period needs (gcs.tui.bench: p95 period error +1.4..2.9 ms with the TUI). Here a real ThreadFlightEngine
runs in a process of its own (multiprocessing, 'spawn' context) and the dashboard talks to it over
a Pipe with pickled plain data:

* the child's main thread publishes, at ``publish_hz`` (20 Hz, never per period), one message with
  the latest :class:`~gcs.flight.board.EngineSnapshot`, the history points added since the last message
  and the events drained meanwhile; it also publishes right before each command's result, so once a
  command's future is done the snapshot is at least as new as the result;
* the parent's reader thread (I/O only, never Textual) keeps the latest copies, so
  :meth:`ProcessFlightEngine.snapshot`, :meth:`~ProcessFlightEngine.history` and
  :meth:`~ProcessFlightEngine.drain_events` never block on the child;
* commands return ``concurrent.futures.Future[ActionResult]`` as ThreadFlightEngine's do; the payload
  is validated in the parent (bad input: a done future, nothing sent to the child);
* the child asks the OS for a better CPU priority than the dashboard for its control thread and
  its I/O thread (``priority="auto"``, real time only: SCHED_FIFO at a low real-time priority when
  permitted, else nice -10, else as it is; never in lockstep, where the loop runs flat out and is
  paced by the vehicle; never for the emulator subprocess or helper threads it starts: reset on
  fork). Leaving the GIL is not enough on a busy 2-core box: the rendering process then takes the
  CPU the control thread wakes up for. gcs.tui.bench (hover at 200 Hz, 2 vCPUs shared with other
  work) measured the TUI adding to the p95 period error +0.07..0.28 ms with SCHED_FIFO (worst
  period error <= 0.7 ms, no missed period), +0.02..0.92 ms in a normal-priority child (p99 up to
  +2.7 ms), +0.6..2.0 ms with the thread engine (13..65 missed periods) (``fxt tui
  --engine-priority``; unprivileged users need an ``rtprio`` or ``nice`` limit, see limits.conf(5));
* the child ignores SIGINT and runs in a process group of its own (with the emulator subprocess it
  starts), so Ctrl-C (or Ctrl-Z) in the terminal never stops the flight before it lands; the
  parent asks it to land. If the parent goes away without closing (pipe EOF), the child lands and
  exits by itself;
* the child dying shows in the snapshot (status "error", not connected, not controlling) and as an
  event; pending commands fail; :meth:`~ProcessFlightEngine.close` then stops the emulator it left;
* :meth:`~ProcessFlightEngine.close` asks the child to land and stop (bounded), then terminates it
  by pid (SIGTERM, then SIGKILL).

Spawned children import the parent's main module: a script that starts one needs the usual
``if __name__ == "__main__":`` guard (``fxt`` and ``python -m gcs`` have it).

The child's stdout/stderr go to a log file (``child_log_path``; kept and named in the event when the
child dies), never to the dashboard's terminal.
"""

from __future__ import annotations

import asyncio
import atexit
import collections
import concurrent.futures
import contextlib
import itertools
import math
import multiprocessing
import multiprocessing.connection
import os
import pickle
import signal
import sys
import tempfile
import threading
import time
from typing import Any, Callable

from gcs.engine import poll_snapshot
from gcs.engine.child import PRIORITIES, child_main
from gcs.flight.actions import LAND_TIMEOUT_S
from gcs.flight.board import EVENTS_MAX, HISTORY_KEYS, HISTORY_RATE_HZ, HISTORY_S, EngineEvent, EngineSnapshot
from gcs.flight.options import FlightOptions
from gcs.flight.payload import max_payload_g, parse_payload_g
from gcs.flight.phases import ActionResult
from gcs.flight.segments import HOVER_ALT_M


__all__ = ["ProcessFlightEngine", "EngineProcessDied", "PUBLISH_HZ", "PRIORITIES"]

PUBLISH_HZ = 20.0  # snapshot + history delta + events per second, child -> parent
CLOSE_GRACE_S = 10.0  # beyond the child's own close bound, before SIGTERM
TERMINATE_WAIT_S = 3.0  # after SIGTERM, before SIGKILL


class EngineProcessDied(RuntimeError):
    """The child process running the flight engine exited without being asked to."""


def _done(result: ActionResult) -> concurrent.futures.Future:
    fut: concurrent.futures.Future = concurrent.futures.Future()
    fut.set_result(result)
    return fut


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _is_emulator(pid: int) -> bool:
    """The pid is (still) the bundled emulator: guards a kill against pid reuse."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return b"sim_vehicle" in f.read()
    except FileNotFoundError:
        return not os.path.isdir("/proc") and _pid_alive(pid)
    except OSError:
        return False


class ProcessFlightEngine:
    """A :class:`~gcs.engine.thread.ThreadFlightEngine` in a child process, with the same API as the dashboard
    uses it: ``start()``, ``close()``, ``aclose()``, ``closed``, ``error``, ``snapshot()``,
    ``history()``, ``drain_events()``, ``wait_until()``, the commands (``arm``, ``takeoff``,
    ``start_scenario``, ``stop_scenario``, ``switch_controller``, ``land``, ``emergency_disarm``,
    ``set_recording``, ``set_payload``) returning ``concurrent.futures.Future[ActionResult]``, and
    ``submit``/``call`` for picklable functions of the child's FlightCore (module-level functions,
    ``operator.attrgetter``...). ``call_engine(fn)`` runs a picklable ``fn(engine)`` on the child's
    ThreadFlightEngine, in the child's I/O thread: read-only diagnostics (tests, benchmarks).

    ``priority``: the child's CPU priority (:func:`raise_priority`: auto / fifo / nice / normal;
    what it got is an event). ``engine_kwargs``: passed to the child's ThreadFlightEngine (default ``capture_logging=True``: Python
    warnings become events). ``publish_hz``: child -> parent update rate. ``freeze_gc``: freeze the
    child's heap after start-up (shorter GC pauses of its control thread). ``child_log_path``: the
    child's stdout/stderr (default: a temporary file, removed on a clean close).

    ``link`` does not exist here (the VehicleLink lives in the child): use ThreadFlightEngine for
    in-process access to ``engine.link.server``; ``sim_pid`` and ``url`` are mirrored.
    """

    def __init__(self, opts: FlightOptions, *, engine_kwargs: dict | None = None, publish_hz: float = PUBLISH_HZ,
                 freeze_gc: bool = True, child_log_path: str | None = None, priority: str = "auto") -> None:
        if not (math.isfinite(publish_hz) and 0.5 <= publish_hz <= 200.0):
            raise ValueError(f"publish_hz must be within 0.5..200 Hz, got {publish_hz!r}")
        if priority not in PRIORITIES:
            raise ValueError(f"priority must be one of {', '.join(PRIORITIES)}, got {priority!r}")
        self.opts = opts
        self.priority = priority
        self.engine_kwargs = {"capture_logging": True, **(engine_kwargs or {})}
        self.publish_hz = float(publish_hz)
        self.freeze_gc = freeze_gc
        self.max_payload_g = max_payload_g()
        self.sim_pid: int | None = None
        self.url: str | None = None
        self.messages = 0  # state messages received
        self.commands_sent = 0  # commands that reached the pipe (validated ones only)
        self._ctx = multiprocessing.get_context("spawn")
        self._proc = None
        self._conn = None
        self._send_lock = threading.Lock()
        self._lock = threading.Lock()  # history, events, futures
        self._ids = itertools.count(1)
        self._pending: dict[int, tuple[concurrent.futures.Future, bool]] = {}
        self._hist = {k: collections.deque(maxlen=int(HISTORY_RATE_HZ * HISTORY_S)) for k in HISTORY_KEYS}
        self._events: collections.deque[EngineEvent] = collections.deque(maxlen=EVENTS_MAX)
        self._reader: threading.Thread | None = None
        self._eof = threading.Event()
        self._child_closed = False  # the child said "closed": a clean exit follows
        self._child_engine_closed = False
        self._child_error: str | None = None
        self._died: str | None = None
        self._close_sent = False
        self._log_path = child_log_path
        self._own_log = child_log_path is None
        snap = EngineSnapshot()
        snap.sim = opts.sim or opts.sim_in_process
        snap.lockstep = opts.lockstep
        snap.controller = opts.controller.value
        snap.setpoint_mode = opts.setpoint.value
        snap.max_payload_g = self.max_payload_g
        self._snap = snap

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> "ProcessFlightEngine":
        if self._proc is not None:
            raise RuntimeError("ProcessFlightEngine already started")
        if self._log_path is None:
            fd, self._log_path = tempfile.mkstemp(prefix="fxt-engine-", suffix=".log")
            os.close(fd)
        parent_conn, child_conn = self._ctx.Pipe(duplex=True)
        # Not a daemon: at interpreter exit multiprocessing waits for it (it lands first) instead
        # of terminating it; our atexit hook asks it to close before that wait.
        self._proc = self._ctx.Process(
            target=child_main, name="fxt-engine",
            args=(child_conn, self.opts, self.engine_kwargs, self.publish_hz, self._log_path, self.freeze_gc,
                  self.priority),
            daemon=False)
        self._proc.start()
        child_conn.close()  # only the child holds its end: its exit is our EOF
        self._conn = parent_conn
        self._reader = threading.Thread(target=self._read, name="fxt-engine-reader", daemon=True)
        self._reader.start()
        atexit.register(self._atexit)
        return self

    @property
    def pid(self) -> int | None:
        """The child process's pid (None before start)."""
        return self._proc.pid if self._proc is not None else None

    @property
    def exitcode(self) -> int | None:
        return self._proc.exitcode if self._proc is not None else None

    @property
    def closed(self) -> bool:
        """The engine no longer runs (closed, failed, or its process died)."""
        return self._eof.is_set() or self._child_engine_closed

    @property
    def error(self) -> str | None:
        return self._died or self._child_error

    @property
    def link(self):
        raise AttributeError("the VehicleLink lives in the engine's child process: use gcs.engine.thread.ThreadFlightEngine "
                             "(fxt tui --engine thread) for engine.link; ProcessFlightEngine mirrors sim_pid and url")

    def _read(self) -> None:
        """The reader thread: pipe -> latest copies, futures. I/O only (never the UI)."""
        conn = self._conn
        try:
            while True:
                msg = conn.recv()
                kind = msg[0]
                if kind == "state":
                    _, snap, hist, events, info = msg
                    with self._lock:
                        if hist:
                            for key, vals in hist.items():
                                d = self._hist.get(key)
                                if d is not None:
                                    d.extend(vals)
                        self._events.extend(events)
                    self._child_engine_closed, self._child_error, sim_pid, url = info
                    if sim_pid is not None:
                        self.sim_pid = sim_pid
                    if url:
                        self.url = url
                    self._snap = snap
                    self.messages += 1
                elif kind == "result":
                    _, cid, ok, payload = msg
                    with self._lock:
                        fut, is_action = self._pending.pop(cid, (None, False))
                    if fut is None:
                        continue
                    if ok:
                        fut.set_result(payload)
                    elif is_action:
                        fut.set_result(ActionResult(False, f"{type(payload).__name__}: {payload}"))
                    else:
                        fut.set_exception(payload if isinstance(payload, BaseException) else RuntimeError(payload))
                elif kind == "closed":
                    self._child_closed = True
                    self._child_error = msg[1]
        except (EOFError, OSError):
            pass
        except Exception as exc:  # noqa: BLE001 - a message we cannot read: treat as death
            self._mark_died(f"unreadable message from the engine process: {type(exc).__name__}: {exc}")
        finally:
            if not self._child_closed:
                self._mark_died(None)
            self._eof.set()
            self._fail_pending("the engine process has stopped")

    def _mark_died(self, why: str | None) -> None:
        if self._died is not None:
            return
        proc = self._proc
        if why is None:
            with contextlib.suppress(Exception):
                proc.join(1.0)
            code = proc.exitcode
            why = (f"the engine process (pid {proc.pid}) died with exit status {code}" if code is not None
                   else f"the engine process (pid {proc.pid}) stopped talking")
        tail = self._log_tail()
        text = (f"{why}: the vehicle has lost its controller (a PX4-like vehicle lands itself after 1 s "
                f"without setpoints){'; ' + tail if tail else ''}")
        if self._log_path:
            text += f" [engine log: {self._log_path}]"
        self._died = text
        snap = self._snap.copy()
        snap.status = "error"
        snap.detail = why
        snap.connected = False
        snap.controlling = False
        snap.heartbeat_age_s = math.inf
        snap.rx_rate_hz = snap.tx_rate_hz = snap.sample_rate_hz = snap.loop_rate_hz = 0.0
        snap.last_event = text
        with self._lock:
            self._events.append(EngineEvent(time.time(), "error", text))
        self._snap = snap
        self._own_log = False  # keep the log for the post-mortem

    def _log_tail(self) -> str:
        if not self._log_path:
            return ""
        with contextlib.suppress(OSError):
            with open(self._log_path, "rb") as f:
                f.seek(0, os.SEEK_END)
                f.seek(max(0, f.tell() - 400))
                return f.read().decode(errors="replace").strip().replace("\n", " | ")
        return ""

    def _fail_pending(self, why: str) -> None:
        with self._lock:
            pending = list(self._pending.values())
            self._pending.clear()
        for fut, is_action in pending:
            if fut.done():
                continue
            if is_action:
                fut.set_result(ActionResult(False, why))
            else:
                fut.set_exception(EngineProcessDied(why))

    def _send(self, msg) -> bool:
        if self._conn is None or self._eof.is_set():
            return False
        try:
            with self._send_lock:
                self._conn.send(msg)
            return True
        except (OSError, EOFError, ValueError):
            return False

    def close(self, *, land: bool = True, timeout_s: float = LAND_TIMEOUT_S + 30.0) -> None:
        """Ask the child to land first (when ``land`` and airborne) and stop, wait up to
        ``timeout_s`` + a grace, then terminate it by pid (SIGTERM, then SIGKILL); stop an
        emulator a dead child left. A first Ctrl-C while waiting is ignored (the child lands)."""
        proc = self._proc
        if proc is None:
            return
        if not self._close_sent and not self._eof.is_set():
            self._close_sent = self._send(("close", land, timeout_s))
        deadline = time.monotonic() + timeout_s + CLOSE_GRACE_S
        interrupted = False
        while proc.is_alive() and time.monotonic() < deadline:
            try:
                proc.join(min(0.2, max(0.0, deadline - time.monotonic())))
            except KeyboardInterrupt:
                if interrupted:
                    raise
                interrupted = True
                print("fxt: waiting for the engine to land and stop (Ctrl-C again to stop waiting)",
                      file=sys.stderr, flush=True)
        if proc.is_alive():
            self._mark_died(f"the engine process (pid {proc.pid}) did not stop within {timeout_s:g} s: terminated")
            proc.terminate()
            proc.join(TERMINATE_WAIT_S)
            if proc.is_alive():
                proc.kill()
                proc.join(TERMINATE_WAIT_S)
        if self._reader is not None:
            self._reader.join(2.0)
        self._stop_orphan_emulator()
        with contextlib.suppress(Exception):
            self._conn.close()
        self._fail_pending("the engine is closed")
        if self._own_log and self._log_path:
            with contextlib.suppress(OSError):
                os.unlink(self._log_path)
        atexit.unregister(self._atexit)

    def _stop_orphan_emulator(self) -> None:
        """A child that died could not stop the emulator subprocess it started: stop it here."""
        pid = self.sim_pid
        if pid is None or not self._died or not _pid_alive(pid) or not _is_emulator(pid):
            return
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGTERM)
        deadline = time.monotonic() + TERMINATE_WAIT_S
        while time.monotonic() < deadline and _pid_alive(pid) and _is_emulator(pid):
            time.sleep(0.05)
        if _pid_alive(pid) and _is_emulator(pid):
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)

    def _atexit(self) -> None:
        with contextlib.suppress(Exception):
            self.close(land=True)

    async def aclose(self, *, land: bool = True) -> None:
        import asyncio

        await asyncio.to_thread(self.close, land=land)

    # ------------------------------------------------------------------ reading (never blocks on the child)

    def snapshot(self) -> EngineSnapshot:
        """A copy of the latest snapshot the child published (<= 1/publish_hz old)."""
        return self._snap.copy()

    def history(self) -> dict[str, list[float]]:
        """The decimated series of HISTORY_KEYS (10 Hz, last 60 s of flight time), oldest first."""
        with self._lock:
            return {k: list(v) for k, v in self._hist.items()}

    def drain_events(self) -> list[EngineEvent]:
        """Events since the last call, oldest first."""
        with self._lock:
            out = list(self._events)
            self._events.clear()
        return out

    def wait_until(self, predicate: Callable[[EngineSnapshot], bool], timeout_s: float, poll_s: float = 0.02) -> bool:
        """Poll the snapshot until ``predicate`` holds (blocking; for scripts and tests)."""
        return poll_snapshot(self.snapshot, predicate, timeout_s, poll_s)

    # ------------------------------------------------------------------ commands

    def _request(self, kind: str, *fields, action: bool) -> concurrent.futures.Future:
        if self._proc is None or self.closed or self._close_sent:
            if action:
                return _done(ActionResult(False, "the engine is not running"))
            fut: concurrent.futures.Future = concurrent.futures.Future()
            fut.set_exception(EngineProcessDied("the engine is not running"))
            return fut
        fut = concurrent.futures.Future()
        cid = next(self._ids)
        with self._lock:
            self._pending[cid] = (fut, action)
        try:
            ok = self._send((kind, cid, *fields))
        except (pickle.PicklingError, TypeError, AttributeError) as exc:  # e.g. a lambda for call()
            with self._lock:
                self._pending.pop(cid, None)
            fut.set_exception(TypeError(f"cannot send {fields[0]!r} to the engine process: {exc}"))
            return fut
        if not ok:
            with self._lock:
                self._pending.pop(cid, None)
            if not fut.done():
                if action:
                    fut.set_result(ActionResult(False, "the engine is not running"))
                else:
                    fut.set_exception(EngineProcessDied("the engine is not running"))
            return fut
        self.commands_sent += 1
        if self._eof.is_set():  # died while we sent: the reader has already failed the rest
            self._fail_pending("the engine process has stopped")
        return fut

    def _command(self, name: str, *args, **kwargs) -> concurrent.futures.Future:
        return self._request("cmd", name, args, kwargs, action=True)

    def submit(self, action: Callable) -> concurrent.futures.Future:
        """Run a picklable ``action(core)`` in the child engine's loop; a future of its ActionResult."""
        return self._request("cmd", "submit", (action,), {}, action=True)

    def call(self, fn: Callable) -> concurrent.futures.Future:
        """Run a picklable ``fn(core)`` in the child engine's loop (between control periods); a
        future of its (picklable) return value, or of its exception."""
        return self._request("cmd", "call", (fn,), {}, action=False)

    def call_engine(self, fn: Callable) -> concurrent.futures.Future:
        """Run a picklable ``fn(engine)`` on the child's ThreadFlightEngine in the child's I/O thread
        (read-only diagnostics: e.g. ``operator.attrgetter("link.server.vehicle.payload_kg")``)."""
        return self._request("engine", fn, action=False)

    def arm(self) -> concurrent.futures.Future:
        return self._command("arm")

    def takeoff(self, alt_m: float = HOVER_ALT_M) -> concurrent.futures.Future:
        return self._command("takeoff", alt_m)

    def start_scenario(self, scenario) -> concurrent.futures.Future:
        return self._command("start_scenario", scenario)

    def stop_scenario(self) -> concurrent.futures.Future:
        return self._command("stop_scenario")

    def switch_controller(self, kind: str | None = None) -> concurrent.futures.Future:
        return self._command("switch_controller", kind)

    def land(self) -> concurrent.futures.Future:
        return self._command("land")

    def emergency_disarm(self) -> concurrent.futures.Future:
        return self._command("emergency_disarm")

    def set_recording(self, on: bool | None = None) -> concurrent.futures.Future:
        return self._command("set_recording", on)

    def set_payload(self, value: Any) -> concurrent.futures.Future:
        """Validate here (bad input: a done future with the message, nothing sent to the child),
        then the child writes SIM_PAYLOAD_G and waits for the vehicle's confirmation."""
        try:
            grams = parse_payload_g(value, self.max_payload_g)
        except ValueError as exc:
            return _done(ActionResult(False, str(exc)))
        return self._command("set_payload", grams)

"""A :class:`~gcs.flight.core.FlightCore` hosted in a background thread with its own asyncio loop
(``fxt tui --engine thread``, and the child of the process engine)."""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import copy
import logging
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any, Awaitable, Callable

from gcs.engine import poll_snapshot
from gcs.flight.actions import LAND_TIMEOUT_S
from gcs.flight.board import Board, EngineEvent, EngineSnapshot
from gcs.flight.control_params import FlightParamsGuard
from gcs.flight.core import FlightCore
from gcs.flight.launch import VehicleLink, open_vehicle_link
from gcs.flight.options import FlightOptions
from gcs.flight.payload import max_payload_g, parse_payload_g
from gcs.flight.phases import ActionResult, FlightError, Phase
from gcs.flight.segments import HOVER_ALT_M
from gcs.flight.setup import prepare_vehicle
from gcs.scenarios import Scenario
from link.session import ParamRejected, ParamTimeout, VehicleTimeout


log = logging.getLogger(__name__)


class _EventLogHandler(logging.Handler):
    """Python logging (warnings of link/, gcs/) -> the engine's event log, not the terminal."""

    def __init__(self, board: Board) -> None:
        super().__init__(logging.WARNING)
        self.board = board

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.board.event("error" if record.levelno >= logging.ERROR else "warning",
                             f"{record.name}: {record.getMessage()}")
        except Exception:  # noqa: BLE001 - logging must never raise
            pass


class ThreadFlightEngine:
    """A :class:`FlightCore` in a background thread with its own asyncio loop (for the dashboard).

    ``start()`` returns at once; the snapshot's ``status`` tells the connection's progress
    ("waiting for vehicle", "connected", "error"). Commands return concurrent futures of
    :class:`ActionResult` (``asyncio.wrap_future`` to await them in another loop). ``close()``
    lands first when the vehicle is airborne (``land=True``), then stops everything it started.

    ``switch_interval_s``: the interpreter's GIL switch interval while the engine runs. Python's
    default is 5 ms: a thread holding the GIL (the UI rendering) delays a waking control period by
    up to that at every hand-over, and the loop then stalls (gcs.tui.bench measured > 100 ms with
    the TUI); 0.1 ms measured best of 0.5 / 0.2 / 0.1 ms. None leaves it alone.
    """

    def __init__(self, opts: FlightOptions, *, switch_interval_s: float | None = 0.0001,
                 capture_logging: bool = False) -> None:
        self.opts = opts
        self.switch_interval_s = switch_interval_s
        self.capture_logging = capture_logging
        self.board = Board()
        self.max_payload_g = max_payload_g()
        self.core: FlightCore | None = None
        self.link: VehicleLink | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._closing: asyncio.Event | None = None
        self._close_land = True
        self._ready = threading.Event()
        self._done = threading.Event()
        self._old_switch: float | None = None
        self._log_handler: _EventLogHandler | None = None
        self._sim_log = None
        self.error: str | None = None
        with self.board.lock:
            s = self.board.snap
            s.sim = opts.sim or opts.sim_in_process
            s.lockstep = opts.lockstep
            s.controller = opts.controller.value
            s.setpoint_mode = opts.setpoint.value
            s.max_payload_g = self.max_payload_g

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> "ThreadFlightEngine":
        if self._thread is not None:
            raise RuntimeError("ThreadFlightEngine already started")
        if self.switch_interval_s is not None:
            self._old_switch = sys.getswitchinterval()
            sys.setswitchinterval(self.switch_interval_s)
        if self.capture_logging:
            self._log_handler = _EventLogHandler(self.board)
            logging.getLogger().addHandler(self._log_handler)
        self._thread = threading.Thread(target=self._thread_main, name="fxt-engine", daemon=True)
        self._thread.start()
        self._ready.wait(10.0)
        return self

    def _thread_main(self) -> None:
        loop = asyncio.new_event_loop()
        self.loop = loop
        asyncio.set_event_loop(loop)
        self._closing = asyncio.Event()
        self._ready.set()
        try:
            loop.run_until_complete(self._main())
        except BaseException as exc:  # noqa: BLE001 - reported in the snapshot
            self._status("error", f"{type(exc).__name__}: {exc}")
        finally:
            with contextlib.suppress(Exception):
                loop.run_until_complete(loop.shutdown_asyncgens())
                loop.run_until_complete(loop.shutdown_default_executor())
            loop.close()
            self._done.set()

    def _status(self, status: str, detail: str = "") -> None:
        if status == "error":
            self.error = detail
        with self.board.lock:
            self.board.snap.status = status
            self.board.snap.detail = detail
        if status == "error":
            self.board.event("error", detail)

    async def _main(self) -> None:
        opts = self.opts
        sim_err = None
        if opts.sim and not opts.sim_in_process:
            import tempfile

            # The emulator's own output must not land on the dashboard's terminal.
            self._sim_log = sim_err = tempfile.TemporaryFile()
        try:
            async with open_vehicle_link(opts, sim_stdout=subprocess.DEVNULL if sim_err else None,
                                         sim_stderr=sim_err) as link:
                self.link = link
                with self.board.lock:
                    self.board.snap.url = link.url
                session = link.session
                await self._wait_vehicle(link)
                if self._closing.is_set():
                    return
                say = lambda text: self.board.event("info", text)  # noqa: E731
                try:
                    setup = await prepare_vehicle(session, opts, say)
                except (ValueError, RuntimeError, ParamTimeout, ParamRejected) as exc:
                    self._status("error", str(exc))
                    return
                core = FlightCore(session, opts, setup.model, payload_via_param=setup.is_emulator,
                                  restart_driver=True, land_on_failure=True, live_bounds=True,
                                  board=self.board, max_payload_g_value=self.max_payload_g,
                                  thrust_scale=setup.scale, gains=setup.gains(opts))
                # Watching changes nothing on the vehicle: its flight parameters are written when the
                # dashboard takes control (arm, take-off, a scenario from the ground) and given back
                # once it is landed and disarmed, or on quit (never while armed).
                params = FlightParamsGuard(session, setup.profile, say)
                core.flight_params = params
                give_back = asyncio.ensure_future(params.watch(lambda: core.phase is Phase.IDLE))
                try:
                    await core.probe_payload()
                    core.start()
                    self.core = core
                    st = session.state
                    self._status("connected", f"vehicle {st.system_id} ({setup.profile.title}, type "
                                              f"{st.vehicle_type}) on {link.url}")
                    self.board.event("info", f"vehicle {st.system_id} found on {link.url} (mode {st.mode_name})")
                    watch = asyncio.ensure_future(self._watch_sim(link))
                    await self._closing.wait()
                    watch.cancel()
                    with contextlib.suppress(Exception):
                        if self._close_land and (core.airborne or session.state.armed):
                            self.board.event("warning", "closing: landing first")
                            await core.land_and_disarm(airborne=core.airborne)
                    await core.stop()
                finally:
                    give_back.cancel()
                    with contextlib.suppress(BaseException):
                        await give_back
                    with contextlib.suppress(Exception):
                        if not await params.give_back() and session.state.armed:
                            self.board.event("error", f"vehicle still armed: flight parameters not restored: "
                                                      f"{params.left_text()}")
        except OSError as exc:
            self._status("error", f"cannot open {opts.connect_url}: {exc}")
        finally:
            if self.error is None:
                self._status("closed")
            if self._sim_log is not None:
                self._sim_log.close()

    async def _wait_vehicle(self, link: VehicleLink) -> None:
        """Wait for the vehicle's HEARTBEAT (for ever: it may be powered later), closing aside."""
        self._status("waiting for vehicle", f"on {link.url}")
        t0 = time.monotonic()
        while not self._closing.is_set():
            try:
                await link.session.wait_vehicle(0.5)
                return
            except VehicleTimeout:
                if link.proc is not None and link.proc.poll() is not None:
                    raise FlightError(f"the bundled emulator exited with status {link.proc.returncode}"
                                      f"{self._sim_tail()}") from None
                self._status("waiting for vehicle", f"on {link.url} ({time.monotonic() - t0:.0f} s)")

    async def _watch_sim(self, link: VehicleLink) -> None:
        while link.proc is not None:
            await asyncio.sleep(0.5)
            if link.proc.poll() is not None:
                self.board.event("error", f"the bundled emulator exited with status {link.proc.returncode}"
                                          f"{self._sim_tail()}")
                return

    def _sim_tail(self) -> str:
        f = self._sim_log
        if f is None:
            return ""
        with contextlib.suppress(Exception):
            f.seek(0)
            tail = f.read()[-400:].decode(errors="replace").strip()
            if tail:
                return f": {tail}"
        return ""

    def close(self, *, land: bool = True, timeout_s: float | None = None) -> None:
        """Land first (when ``land`` and airborne), stop the loop, the emulator, the thread.
        ``timeout_s`` (default: the landing's budgets, recover_timeout_s + LAND_TIMEOUT_S, + 30 s)."""
        if self._thread is None:
            return
        if timeout_s is None:
            timeout_s = self.opts.recover_timeout_s + LAND_TIMEOUT_S + 30.0
        self._close_land = land
        if self.loop is not None and not self._done.is_set():
            with contextlib.suppress(RuntimeError):
                self.loop.call_soon_threadsafe(self._closing.set)
        self._done.wait(timeout_s)
        self._thread.join(1.0)
        if self._old_switch is not None:
            sys.setswitchinterval(self._old_switch)
            self._old_switch = None
        if self._log_handler is not None:
            logging.getLogger().removeHandler(self._log_handler)
            self._log_handler = None

    async def aclose(self, *, land: bool = True) -> None:
        await asyncio.to_thread(self.close, land=land)

    @property
    def closed(self) -> bool:
        return self._done.is_set()

    # ------------------------------------------------------------------ reading

    def snapshot(self) -> EngineSnapshot:
        """A copy of the latest values (cheap; call at 10-20 Hz)."""
        with self.board.lock:
            return copy.copy(self.board.snap)

    def history(self) -> dict[str, list[float]]:
        """The decimated series of HISTORY_KEYS (10 Hz, last 60 s of flight time), oldest first."""
        with self.board.lock:
            return {k: list(v) for k, v in self.board.hist.items()}

    def drain_events(self) -> list[EngineEvent]:
        """Events since the last call, oldest first."""
        with self.board.lock:
            out = list(self.board.events)
            self.board.events.clear()
        return out

    def wait_until(self, predicate: Callable[[EngineSnapshot], bool], timeout_s: float, poll_s: float = 0.02) -> bool:
        """Poll the snapshot until ``predicate`` holds (blocking; for scripts and tests)."""
        return poll_snapshot(self.snapshot, predicate, timeout_s, poll_s)

    # ------------------------------------------------------------------ commands

    def _done_future(self, result: ActionResult) -> concurrent.futures.Future:
        fut: concurrent.futures.Future = concurrent.futures.Future()
        fut.set_result(result)
        return fut

    def submit(self, action: Callable[[FlightCore], Awaitable[ActionResult] | ActionResult]) -> concurrent.futures.Future:
        """Run ``action(core)`` in the engine's loop; a future of its ActionResult (an error
        becomes ``ActionResult(False, ...)``)."""
        if self.loop is None or self._done.is_set() or self._closing is None or self._closing.is_set():
            return self._done_future(ActionResult(False, "the engine is not running"))

        async def run() -> ActionResult:
            core = self.core
            if core is None:
                return ActionResult(False, "not connected to a vehicle yet")
            try:
                res = action(core)
                if asyncio.iscoroutine(res) or isinstance(res, asyncio.Future):
                    res = await res
                return res if isinstance(res, ActionResult) else ActionResult(True, str(res))
            except Exception as exc:  # noqa: BLE001 - reported to the operator
                log.exception("engine action failed")
                return ActionResult(False, f"{type(exc).__name__}: {exc}")

        try:
            return asyncio.run_coroutine_threadsafe(run(), self.loop)
        except RuntimeError:
            return self._done_future(ActionResult(False, "the engine is not running"))

    def call(self, fn: Callable[[FlightCore], Any]) -> concurrent.futures.Future:
        """Run a plain function of the core in the engine's loop (between control periods)."""
        async def run():
            return fn(self.core)

        return asyncio.run_coroutine_threadsafe(run(), self.loop)

    def arm(self) -> concurrent.futures.Future:
        return self.submit(lambda c: c.arm())

    def takeoff(self, alt_m: float = HOVER_ALT_M) -> concurrent.futures.Future:
        return self.submit(lambda c: c.takeoff(alt_m))

    def start_scenario(self, scenario: Scenario | str) -> concurrent.futures.Future:
        return self.submit(lambda c: c.start_scenario(scenario))

    def stop_scenario(self) -> concurrent.futures.Future:
        return self.submit(lambda c: c.stop_scenario())

    def switch_controller(self, kind: str | None = None) -> concurrent.futures.Future:
        return self.submit(lambda c: c.switch_controller(kind))

    def land(self) -> concurrent.futures.Future:
        return self.submit(lambda c: c.land())

    def emergency_disarm(self) -> concurrent.futures.Future:
        return self.submit(lambda c: c.emergency_disarm())

    def set_recording(self, on: bool | None = None) -> concurrent.futures.Future:
        return self.submit(lambda c: c.set_recording(on))

    def set_payload(self, value: Any) -> concurrent.futures.Future:
        """Validate here (bad input: a done future with the message, nothing queued, nothing sent),
        then write SIM_PAYLOAD_G and wait for the vehicle's confirmation."""
        try:
            grams = parse_payload_g(value, self.max_payload_g)
        except ValueError as exc:
            return self._done_future(ActionResult(False, str(exc)))
        return self.submit(lambda c: c.set_payload(grams))

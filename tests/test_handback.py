"""Giving the vehicle back (issues 11 and 16): flight parameters written only when the app takes
control and restored only once the vehicle is disarmed; after a link drop LAND is re-sent until the
vehicle acknowledges it; a vehicle left armed is said loudly (exit status 3); Ctrl-C while landing
says how to stop waiting, and the next one stops waiting cleanly (exit 130).

In-process flights run against the emulator (``SimServer``) with the fault proxy between it and the
app; subprocess ones are ``fxt fly`` itself (signals) and ``fxt sim`` (SIGSTOP). Timing is never
asserted in wall time: what is checked is the order of events and the vehicle's state."""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from gcs import exit_codes
from gcs.engine.thread import ThreadFlightEngine
from gcs.flight.headless import fly_async
from gcs.flight.interrupts import ALREADY_LANDING, Interrupts
from gcs.flight.left_armed import VehicleLeft
from gcs.flight.options import FlightOptions
from gcs.scenarios import scenario_from_dict
from link.faults import FaultProxy
from sim_vehicle.mavlink_server import SimServer, SimServerConfig

FXT = [sys.executable, "-m", "gcs"]

HOVER = scenario_from_dict({
    "name": "hover-from-ground", "duration_s": 10.0, "start": "ground", "metrics_from_s": 3.0,
    "references": {"x": 0.0, "y": 0.0, "yaw": 0.0,
                   "h": {"initial": 0.0, "segments": [{"type": "quintic", "t0": 0.0, "t1": 2.0, "to": 1.0}]}},
})


def _free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---- the pieces ------------------------------------------------------------------------------------


def test_interrupts_first_cancels_second_warns_third_stops_waiting():
    cancels = []
    out = io.StringIO()
    it = Interrupts(lambda: cancels.append(1), out=out)
    it()
    assert cancels == [1] and not it.stop_waiting.is_set() and out.getvalue() == ""
    it.landing = True  # the flight's finally started landing
    it()
    assert ALREADY_LANDING in out.getvalue() and not it.stop_waiting.is_set()
    it()
    assert it.stop_waiting.is_set() and cancels == [1]  # never a second cancel
    it()  # later ones change nothing
    assert out.getvalue().count("\n") == 2


def test_interrupt_while_already_landing_by_itself_only_warns():
    cancels = []
    it = Interrupts(lambda: cancels.append(1), out=io.StringIO())
    it.landing = True  # the scenario ended: the flight lands on its own
    it()
    assert cancels == [] and it.warned and not it.stop_waiting.is_set()


def test_vehicle_left_message_names_altitude_mode_link_and_age():
    left = VehicleLeft(armed=True, h_m=1.234, mode="GUIDED", link_up=False, last_seen_s=4.25,
                       params_left="GUID_OPTIONS = 8 (set it back to 0)")
    msg = left.message()
    assert msg.splitlines()[0] == "VEHICLE STILL ARMED: h=1.23 m, mode GUIDED, link lost, last seen 4.2 s ago"
    assert "GUID_OPTIONS = 8 (set it back to 0)" in msg
    assert VehicleLeft(armed=False, h_m=0.0, mode="LAND", link_up=True, last_seen_s=0.1).message() == ""


class _FakeParamSession:
    """Just what FlightParamsGuard uses of a session: its state (armed, params) and the two calls.
    ``fail_restore``: names whose restore the vehicle does not confirm."""

    def __init__(self) -> None:
        from link.state import VehicleState

        self.state = VehicleState(armed=False, params={"GUID_OPTIONS": 0.0, "ATC_ANGLE_BOOST": 1.0})
        self.fail_restore: set[str] = set()
        self.writes: list[tuple[str, float]] = []

    async def apply_flight_params(self, profile):
        from link.session import SavedParam

        saved = []
        for name, flight in (("GUID_OPTIONS", 8.0), ("ATC_ANGLE_BOOST", 0.0)):
            previous = self.state.params[name]
            changed = previous != flight
            if changed:
                self.state.params[name] = flight
                self.writes.append((name, flight))
            saved.append(SavedParam(name, previous, flight, 9, changed))
        return saved

    async def restore_params(self, saved):
        problems = []
        for p in reversed(saved):
            if not p.changed:
                continue
            if p.name in self.fail_restore:
                problems.append(f"{p.name} not restored to {p.previous:g}: set it by hand")
                continue
            self.state.params[p.name] = p.previous
            self.writes.append((p.name, p.previous))
        return problems


async def test_flight_params_guard_never_restores_while_armed_and_keeps_the_users_values():
    from gcs.flight.control_params import FlightParamsGuard
    from link.profiles import ARDUPILOT

    s = _FakeParamSession()
    guard = FlightParamsGuard(s, ARDUPILOT)
    await guard.take()
    await guard.take()  # taking control again while holding it writes nothing
    assert s.writes == [("GUID_OPTIONS", 8.0), ("ATC_ANGLE_BOOST", 0.0)] and guard.taken == 1
    s.state.armed = True
    assert await guard.give_back() is False  # armed: left as they are
    assert s.state.params == {"GUID_OPTIONS": 8.0, "ATC_ANGLE_BOOST": 0.0}
    assert guard.left_text() == "GUID_OPTIONS = 8 (set it back to 0), ATC_ANGLE_BOOST = 0 (set it back to 1)"
    s.state.armed = False
    assert await guard.give_back(only_if=lambda: False) is False  # the host says it is not idle
    s.fail_restore = {"GUID_OPTIONS"}
    assert await guard.give_back() is False  # one not confirmed: it stays listed
    assert s.state.params == {"GUID_OPTIONS": 8.0, "ATC_ANGLE_BOOST": 1.0}
    assert guard.left_text() == "GUID_OPTIONS = 8 (set it back to 0)"
    await guard.take()  # the next flight: the user's 0 is still what is restored, not the 8 left on it
    s.fail_restore = set()
    assert await guard.give_back() is True
    assert s.state.params == {"GUID_OPTIONS": 0.0, "ATC_ANGLE_BOOST": 1.0} and guard.left_text() == ""


# ---- the dashboard: parameters only while it controls the vehicle -----------------------------------


class _ParamSpy:
    """Samples (armed, GUID_OPTIONS, ATC_ANGLE_BOOST) of the in-process emulator from a thread."""

    def __init__(self, server) -> None:
        self.server = server
        self.seen: list[tuple[bool, float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            s = self.server
            self.seen.append((bool(s.commander.armed), s.params.get("GUID_OPTIONS"), s.params.get("ATC_ANGLE_BOOST")))
            time.sleep(0.002)

    def stop(self) -> list[tuple[bool, float, float]]:
        self._stop.set()
        self._thread.join(2.0)
        return self.seen


def test_dashboard_changes_parameters_only_while_in_control_and_restores_after_the_disarm():
    eng = ThreadFlightEngine(FlightOptions(sim_in_process=True, lockstep=True, verbose=False,
                                           personality="ardupilot")).start()
    spy = None
    try:
        assert eng.wait_until(lambda s: s.status == "connected", 15), eng.snapshot().detail
        server = eng.link.server
        spy = _ParamSpy(server)
        time.sleep(0.5)  # just watching a disarmed vehicle
        assert server.params.get("GUID_OPTIONS") == 0 and server.params.get("ATC_ANGLE_BOOST") == 1
        for flight in range(2):  # twice: given back after the first, taken again for the second
            res = eng.takeoff().result(60)
            assert res.ok, res.message
            assert eng.wait_until(lambda s: s.phase == "hover" and abs(s.h_m - 1.0) < 0.05, 30)
            assert (server.params.get("GUID_OPTIONS"), server.params.get("ATC_ANGLE_BOOST")) == (8, 0)
            res = eng.land().result(30)
            assert res.ok, res.message
            assert eng.wait_until(lambda s: not s.armed and s.phase == "idle", 60), eng.snapshot().phase
            # Given back once landed and disarmed, while the dashboard keeps running.
            assert eng.wait_until(lambda s: server.params.get("GUID_OPTIONS") == 0
                                  and server.params.get("ATC_ANGLE_BOOST") == 1, 10), flight
        assert eng.core.flight_params.taken == 2
        seen = spy.stop()
    finally:
        if spy is not None:
            spy.stop()
        eng.close()
    armed = [(g, b) for a, g, b in seen if a]
    assert armed and set(armed) == {(8.0, 0.0)}  # never armed with the user's values: never restored in the air
    assert server.params.get("GUID_OPTIONS") == 0 and server.params.get("ATC_ANGLE_BOOST") == 1


def test_dashboard_quit_while_hovering_lands_then_restores():
    eng = ThreadFlightEngine(FlightOptions(sim_in_process=True, lockstep=True, verbose=False,
                                           personality="ardupilot")).start()
    try:
        assert eng.wait_until(lambda s: s.status == "connected", 15), eng.snapshot().detail
        server = eng.link.server
        res = eng.start_scenario("hover").result(60)  # a scenario from the ground takes control too
        assert res.ok, res.message
        assert eng.wait_until(lambda s: s.armed and s.h_m > 0.5, 30)
        assert server.params.get("GUID_OPTIONS") == 8
        spy = _ParamSpy(server)
    finally:
        eng.close()
    seen = spy.stop()
    assert not server.commander.armed
    assert {(g, b) for a, g, b in seen if a} <= {(8.0, 0.0)}
    assert server.params.get("GUID_OPTIONS") == 0 and server.params.get("ATC_ANGLE_BOOST") == 1


# ---- a link drop during the flight (the fault proxy between emulator and app) -------------------------


@contextlib.asynccontextmanager
async def ardupilot_rig():
    """The ArduPilot personality (GUID_TIMEOUT: holds its altitude armed, as ArduCopter does) behind
    the fault proxy; the app listens on ``url``. Yields (proxy, server, url, events [(sim t, text)])."""
    gport = _free_udp_port()
    proxy = FaultProxy(("127.0.0.1", 0), ("127.0.0.1", gport))
    await proxy.start()
    server = SimServer(SimServerConfig(mavlink_url=f"udpout:127.0.0.1:{proxy.listen_address[1]}",
                                       personality="ardupilot", arming_delay_s=0.5, land_speed_m_s=1.0))
    events: list[tuple[float, str]] = []
    server.on_event = lambda e: events.append((e.t_s, e.text))
    await server.start()
    try:
        yield proxy, server, f"udpin:127.0.0.1:{gport}", events
    finally:
        await server.stop()
        await proxy.stop()


async def _param_watch(server, seen: list) -> None:
    while True:
        seen.append((bool(server.commander.armed), server.params.get("GUID_OPTIONS"), server.vehicle.t_s))
        await asyncio.sleep(0.005)


@pytest.mark.realtime
@pytest.mark.timeout(120)
async def test_6s_link_cut_land_resent_after_it_then_disarmed_then_params_restored():
    """Issue 16 row "6 s TCP cut": LAND is sent while the link is down and lost; it must be re-sent
    once the link is back, and the parameters restored only after the disarm (never while hovering)."""
    async with ardupilot_rig() as (proxy, server, url, events):
        cut = {}

        async def cutter():
            while not (server.commander.armed and -server.vehicle.body.position_ned_m[2] > 0.8):
                await asyncio.sleep(0.01)
            await asyncio.sleep(1.0)
            cut["start"] = server.vehicle.t_s
            proxy.cut(6.0)  # both directions: nothing reaches either side
            while proxy.is_cut("to_target") or proxy.is_cut("to_client"):
                await asyncio.sleep(0.01)
            cut["end"] = server.vehicle.t_s

        seen: list = []
        watch = asyncio.ensure_future(_param_watch(server, seen))
        task = asyncio.ensure_future(cutter())
        try:
            out = await fly_async(HOVER, FlightOptions(connect_url=url, verbose=False))
        finally:
            watch.cancel()
        await task
        assert out.exit_code == exit_codes.FAILED, out.reason  # the flight failed (link lost)...
        assert out.result.summary()["vehicle_left_armed"] is False  # ...but the vehicle was brought down
        land_t = [t for t, text in events if text == "Mode LAND"]
        assert land_t and land_t[0] > cut["end"], (land_t, cut)  # LAND got through only after the cut
        assert not server.commander.armed and server.vehicle.on_ground and not server.vehicle.crashed
        # Hovering at the vehicle's own GUID_TIMEOUT hold all through the cut: never restored while armed.
        assert not [s for s in seen if s[0] and s[1] != 8.0]
        assert server.params.get("GUID_OPTIONS") == 0 and server.params.get("ATC_ANGLE_BOOST") == 1


@pytest.mark.realtime
@pytest.mark.timeout(120)
async def test_link_lost_for_longer_than_recover_timeout_leaves_params_and_says_vehicle_still_armed(capfd):
    async with ardupilot_rig() as (proxy, server, url, events):
        async def cutter():
            while not (server.commander.armed and -server.vehicle.body.position_ned_m[2] > 0.8):
                await asyncio.sleep(0.01)
            await asyncio.sleep(1.0)
            proxy.cut(12.0)

        task = asyncio.ensure_future(cutter())
        out = await fly_async(HOVER, FlightOptions(connect_url=url, verbose=False, recover_timeout_s=4.0))
        await task
        err = capfd.readouterr().err
        assert out.exit_code == exit_codes.VEHICLE_ARMED, out.reason
        assert out.result.summary()["vehicle_left_armed"] is True
        assert "VEHICLE STILL ARMED: h=" in err and "mode GUIDED, link lost, last seen" in err, err
        assert "GUID_OPTIONS = 8 (set it back to 0)" in err and "ATC_ANGLE_BOOST = 0 (set it back to 1)" in err
        assert server.commander.armed and server.params.get("GUID_OPTIONS") == 8  # not touched while armed
        assert not [t for t, text in events if text == "Mode LAND"]


# ---- subprocesses: fxt fly against fxt sim (SIGSTOP), fxt fly --sim (Ctrl-C) ------------------------


class _Proc:
    """A subprocess whose stderr lines are collected by a thread (``wait_line`` waits for one)."""

    def __init__(self, argv: list[str], **kw) -> None:
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)
        self.lines: list[str] = []
        self._cv = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            with self._cv:
                self.lines.append(line.rstrip("\n"))
                self._cv.notify_all()

    def wait_line(self, needle: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while True:
                for line in self.lines:
                    if needle in line:
                        return line
                left = deadline - time.monotonic()
                if left <= 0 or self.proc.poll() is not None and not self._reader.is_alive():
                    raise AssertionError(f"no line with {needle!r} in:\n" + "\n".join(self.lines))
                self._cv.wait(min(left, 0.1))

    def finish(self, timeout_s: float) -> tuple[int, str, str]:
        out = self.proc.stdout.read() if self.proc.wait(timeout_s) is not None else ""
        self._reader.join(5.0)
        return self.proc.returncode, out, "\n".join(self.lines)

    def kill(self) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.proc.pid, signal.SIGCONT)
            self.proc.kill()
            self.proc.wait(10)


def _fly_against_sim_with_sigstop(*fly_args: str) -> tuple[int, dict, str]:
    """``fxt fly`` against an ``fxt sim --personality ardupilot`` stopped (SIGSTOP) for 3 s while
    hovering. Returns the exit status, the JSON and fxt fly's stderr."""
    port = _free_udp_port()
    sim = _Proc([*FXT, "sim", "--mavlink", f"udpout:127.0.0.1:{port}", "--personality", "ardupilot",
                 "--arming-delay", "0.5"])
    fly = None
    try:
        fly = _Proc([*FXT, "fly", "--connect", f"udpin:127.0.0.1:{port}", "--scenario", "hover", "--duration", "20",
                     "--json", *fly_args])
        fly.wait_line("GUIDED: flying hover", 60)
        time.sleep(4.0)  # climbed and hovering
        os.kill(sim.proc.pid, signal.SIGSTOP)
        try:
            time.sleep(3.0)
        finally:
            os.kill(sim.proc.pid, signal.SIGCONT)
        code, out, err = fly.finish(120)
        return code, json.loads(out), err
    finally:
        if fly is not None:
            fly.kill()
        sim.kill()


@pytest.mark.realtime
@pytest.mark.timeout(200)
def test_emulator_sigstop_3s_landing_recovers_then_disarms_then_restores():
    """Issue 11 row "emulator SIGSTOP 3 s": LAND unanswered while the vehicle is stopped is re-sent
    until it is acknowledged; the vehicle (ArduPilot: holds on GUID_TIMEOUT) lands, disarms, then the
    parameters come back. The flight still failed (its telemetry stopped)."""
    code, summary, err = _fly_against_sim_with_sigstop()
    assert code == exit_codes.FAILED, err
    assert summary["vehicle_left_armed"] is False and summary["outcome"] == "failed"
    assert "VEHICLE STILL ARMED" not in err
    _disarmed_then_restored(err)


@pytest.mark.realtime
@pytest.mark.timeout(200)
def test_emulator_sigstop_3s_beyond_recover_timeout_exits_3_saying_vehicle_still_armed():
    code, summary, err = _fly_against_sim_with_sigstop("--recover-timeout", "1")
    assert code == exit_codes.VEHICLE_ARMED == 3, err
    assert summary["vehicle_left_armed"] is True
    line = next(ln for ln in err.splitlines() if ln.startswith("VEHICLE STILL ARMED: "))
    assert " m, mode GUIDED, link " in line and " ago" in line, line
    assert "GUID_OPTIONS = 8 (set it back to 0)" in err and "restored GUID_OPTIONS" not in err


# fxt fly --sim (ArduPilot personality), real time
_ARDUPILOT_HOVER = [*FXT, "fly", "--sim", "--personality", "ardupilot", "--scenario", "hover", "--duration", "30"]


def _fly_sim_and_interrupt() -> _Proc:
    """``fxt fly --sim`` (ArduPilot personality), real time, interrupted once while hovering."""
    fly = _Proc(_ARDUPILOT_HOVER)
    fly.wait_line("GUIDED: flying hover", 60)
    fly.wait_line("lift-off", 20)  # ArduPilot holds the motors 2 s after arming, then spools
    time.sleep(3.0)  # climbed and hovering
    fly.proc.send_signal(signal.SIGINT)
    fly.wait_line("fxt fly: landing", 30)  # LAND accepted: the vehicle is landing
    return fly


def _clean_exit(err: str) -> None:
    assert "Task was destroyed" not in err and "Traceback" not in err, err
    assert "interrupted before the flight started" not in err, err


def _disarmed_then_restored(err: str) -> None:
    assert err.index("disarmed (ON_GROUND)") < err.index("restored GUID_OPTIONS = 0, ATC_ANGLE_BOOST = 1"), err


@pytest.mark.realtime
@pytest.mark.timeout(120)
def test_ctrl_c_in_the_spool_up_zeroes_the_thrust_lands_and_disarms():
    # before lift-off the autopilot holds a positive thrust setpoint: left there, ArduPilot flies it
    # until GUID_TIMEOUT once it lets go (the app had said "on the ground", sent no LAND, and the
    # emulated vehicle took off on it and hovered in GUIDED)
    fly = _Proc(_ARDUPILOT_HOVER)
    try:
        fly.wait_line("GUIDED: flying hover", 60)
        time.sleep(1.0)  # in the 2 s ArduPilot holds the motors after arming
        fly.proc.send_signal(signal.SIGINT)
        code, _, err = fly.finish(60)
    finally:
        fly.kill()
    assert code == exit_codes.INTERRUPTED, err
    _clean_exit(err)
    assert "lift-off" not in err, err
    assert "fxt fly: landing" in err and "disarmed (ON_GROUND)" in err, err
    _disarmed_then_restored(err)


@pytest.mark.realtime
@pytest.mark.timeout(180)
def test_third_ctrl_c_while_landing_stops_waiting_cleanly_and_leaves_params_of_the_armed_vehicle():
    fly = _fly_sim_and_interrupt()
    try:
        fly.proc.send_signal(signal.SIGINT)
        fly.wait_line("already landing; press Ctrl-C again to stop waiting (the vehicle keeps landing on its own)", 10)
        fly.proc.send_signal(signal.SIGINT)
        code, _, err = fly.finish(60)
    finally:
        fly.kill()
    assert code == exit_codes.INTERRUPTED == 130, err
    _clean_exit(err)
    assert "stopped waiting for the landing" in err
    # Still landing when the app stopped: armed, so the parameters were left, and said.
    assert "VEHICLE STILL ARMED: h=" in err and "GUID_OPTIONS = 8 (set it back to 0)" in err, err
    assert "restored GUID_OPTIONS" not in err


@pytest.mark.realtime
@pytest.mark.timeout(180)
def test_second_ctrl_c_while_landing_only_warns_then_lands_disarms_and_restores():
    fly = _fly_sim_and_interrupt()
    try:
        fly.proc.send_signal(signal.SIGINT)
        code, _, err = fly.finish(90)
    finally:
        fly.kill()
    assert code == exit_codes.INTERRUPTED, err
    _clean_exit(err)
    assert "already landing; press Ctrl-C again to stop waiting" in err
    _disarmed_then_restored(err)
    assert "VEHICLE STILL ARMED" not in err

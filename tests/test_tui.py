"""The dashboard driven by Pilot (App.run_test) over a real flight engine flying the bundled emulator
in lockstep: the default ProcessFlightEngine (a child process; the emulator in it, or as its
subprocess for --sim), and the thread FlightEngine where a test needs the in-process emulator
(``engine.link.server``); plus a snapshot of a fixed screen."""

import asyncio
import concurrent.futures
import math
import operator
import os
import signal
import time

import pytest
from textual import events

from controllers.types import AxisRef, Reference, Setpoint, StateEstimate
from gcs.engine.thread import ThreadFlightEngine as FlightEngine
from gcs.flight.board import EngineSnapshot
from gcs.flight.options import FlightOptions
from gcs.flight.phases import ActionResult
from gcs.engine.process import ProcessFlightEngine
from gcs.tui.app import ConfirmScreen, FxtApp, HelpScreen, QuitScreen, ScenarioScreen
from gcs.tui.widgets import ChangeStatic, TrackingTable, render_plot

pytestmark = pytest.mark.timeout(120)

PARAM_SET_ID = 23
PAYLOAD_KG = operator.attrgetter("link.server.vehicle.payload_kg")  # read in the engine's child


async def wait_for(predicate, timeout_s: float = 30.0, pilot=None) -> bool:
    """Poll ``predicate`` while the App keeps running (bounded)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        if pilot is not None:
            await pilot.pause(0.05)
        else:
            await asyncio.sleep(0.05)
    return predicate()


_CHARS = {"question_mark": "?", "space": " "}


async def press(pilot, *keys: str) -> None:
    """Pilot.press without its wait for an idle CPU: in lockstep a thread engine keeps this process
    busy, so that wait would time out (1 s) twice per key. Same events, same dispatch."""
    app = pilot.app
    for key in keys:
        char = _CHARS.get(key, key if len(key) == 1 else None)
        event = events.Key(key, char)
        event.set_sender(app)
        app._driver.send_message(event)
        await pilot.pause(0.02)
    await pilot.pause(0.05)


def cell(app, row: str, col: str) -> str:
    return str(app.screen.query_one(TrackingTable).get_cell(row, col))


def shown(app, selector: str) -> str:
    return app.screen.query_one(selector, ChangeStatic)._shown or ""


def gone(pid: int) -> bool:
    """The process has exited (a zombie nobody reaped counts as exited)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except OSError:
        return True


@pytest.fixture(scope="module")
def flying():
    """One ProcessFlightEngine (the default of `fxt tui`) on the emulator in its child process
    (lockstep) for the module's tests, in order: each test brings the vehicle to the state it needs."""
    eng = ProcessFlightEngine(FlightOptions(sim_in_process=True, lockstep=True, verbose=False)).start()
    assert eng.wait_until(lambda s: s.status == "connected", 20)
    yield eng
    eng.close()


@pytest.fixture
def flying_thread():
    """A thread FlightEngine on the in-process emulator: its frames can be tapped here."""
    eng = FlightEngine(FlightOptions(sim_in_process=True, lockstep=True, verbose=False), capture_logging=True).start()
    assert eng.wait_until(lambda s: s.status == "connected", 15)
    yield eng
    eng.close()


async def hover(eng, settle_s: float = 0.5) -> None:
    """Hovering under the controller, settled (through the engine, not the UI)."""
    s = eng.snapshot()
    if s.phase in ("scenario", "transition"):
        await asyncio.wrap_future(eng.stop_scenario())
    if eng.snapshot().phase != "hover":
        assert await asyncio.to_thread(eng.wait_until, lambda s: not s.airborne, 30)
        assert (await asyncio.wrap_future(eng.takeoff())).ok
        assert await asyncio.to_thread(eng.wait_until, lambda s: s.phase == "hover", 30)
    t = eng.snapshot().t_s
    assert await asyncio.to_thread(eng.wait_until, lambda s: s.t_s > t + settle_s, 20)


async def on_the_ground(eng) -> None:
    if eng.snapshot().airborne:
        await asyncio.wrap_future(eng.land())
    assert await asyncio.to_thread(eng.wait_until, lambda s: not s.airborne and not s.armed, 30)


async def take_off(app, pilot, eng) -> None:
    await press(pilot, "t")
    assert await wait_for(lambda: eng.snapshot().phase == "hover", 30, pilot)
    await pilot.pause(0.3)


async def choose_scenario(app, pilot, name: str) -> None:
    await press(pilot, "s")
    await pilot.pause(0.2)
    assert isinstance(app.screen, ScenarioScreen)
    options = app.screen.query_one("#scenario-list")
    options.highlighted = [n for n, _ in app.scenarios].index(name)
    await press(pilot, "enter")


# Tests run in file order: the subprocess flight and the fixed screens first, while no other engine
# keeps this process busy; then the module's engine.


async def test_quitting_while_airborne_lands_first_and_does_not_leave_it_flying():
    eng = ProcessFlightEngine(FlightOptions(sim=True, lockstep=True, verbose=False)).start()
    try:
        assert await asyncio.to_thread(eng.wait_until, lambda s: s.status == "connected", 20)
        app = FxtApp(eng)
        async with app.run_test(size=(80, 24)) as pilot:
            await take_off(app, pilot, eng)
            await press(pilot, "q")
            await pilot.pause(0.2)
            assert isinstance(app.screen, QuitScreen)
            await press(pilot, "n")  # stay
            await pilot.pause(0.2)
            assert not isinstance(app.screen, QuitScreen) and app.is_running
            assert eng.snapshot().airborne
            await press(pilot, "q")
            await pilot.pause(0.2)
            await press(pilot, "l")  # land, then quit
            assert await wait_for(lambda: not app.is_running, 60, pilot)
        s = eng.snapshot()
        assert not s.airborne and not s.armed and s.landed_state == "ON_GROUND"
        assert s.h_m < 0.05
    finally:
        await eng.aclose()
    assert eng.exitcode == 0 and eng.error is None
    assert eng.sim_pid is not None and gone(eng.sim_pid)  # the emulator subprocess was stopped


def test_plot_renders_within_its_box_and_shows_guides():
    t = [i * 0.1 for i in range(300)]
    meas = [1.0 + 0.1 * math.sin(x) for x in t]
    out = render_plot(t, meas, [1.0] * 300, (0.05, -0.05), width=30, height=5, window_s=30.0)
    lines = out.split("\n")
    assert len(lines) == 5
    assert "$text-accent" in out and "$text-muted" in out
    assert render_plot([], [], None, (), 30, 3, 30.0).count("\n") == 2


# ---------------------------------------------------------------- snapshot of a fixed screen


class StaticEngine:
    """The engine interface with fixed data: a deterministic screen for the snapshot test."""

    def __init__(self) -> None:
        d = math.radians
        self.snap = EngineSnapshot(
            status="connected", detail="vehicle 1", url="udpin:127.0.0.1:14540", sim=True, lockstep=False,
            phase="scenario", controlling=True, airborne=True, seq=3000, t_s=21.0, scenario="paper-30g",
            scenario_t_s=12.0, scenario_duration_s=25.0,
            reference=Reference(x=AxisRef(0.0), y=AxisRef(0.0), h=AxisRef(1.1902), yaw=AxisRef(d(45.0))),
            state=StateEstimate(x_m=0.0012, y_m=-0.0008, z_m=-1.1897, vz_m_s=-0.05, roll_rad=0.001, pitch_rad=-0.002,
                                yaw_rad=d(44.98)),
            setpoint=Setpoint(e_h_m=-0.0005, e_yaw_rad=d(-0.02), e_x_m=0.0012, e_y_m=-0.0008, s_h=-0.021, s_yaw=0.004,
                              thrust_n=0.9717, thrust_norm=0.7438, roll_rad=d(0.05), pitch_rad=d(-0.08),
                              yaw_rate_rad_s=d(1.5), torque_roll_nm=math.nan, torque_pitch_nm=math.nan,
                              torque_yaw_nm=math.nan),
            eps_h=0.3125, eps_yaw=0.094, max_thrust_n=1.3064, controller="fxt",
            gains=(("altitude", (("kp", 12.0), ("ki", 36.0), ("k1", 5.0), ("k2", 4.0), ("alpha", 1.5), ("k3", 1.0),
                                 ("gamma", 0.5), ("k4", 2.0), ("epsilon", 0.3125), ("switching", "sat"))),
                   ("yaw", (("kp", 12.0), ("ki", 36.0), ("k1", 1.5), ("k2", 4.0), ("alpha", 1.5), ("k3", 0.5),
                            ("gamma", 0.5), ("k4", 2.0), ("epsilon", 0.094), ("switching", "sat")))),
            bounds={"t_star_s": 1.12, "eq13_s": 6.36, "condition_ok": True,
                    "yaw": {"t_star_s": 1.08, "eq13_s": 8.27, "condition_ok": True}},
            connected=True, system_id=1, heartbeat_age_s=0.4, armed=True, mode="OFFBOARD", landed_state="IN_AIR",
            rx_rate_hz=612.0, tx_rate_hz=201.0, sample_rate_hz=200.0, loss_pct=0.0, loop_rate_hz=200.0,
            payload_supported=True, payload_confirmed_g=30.0, max_payload_g=60.0,
        )
        t = [i * 0.1 for i in range(300)]
        self.hist = {
            "t_s": t, "h_ref_m": [1.0 + 0.2 * math.sin(0.2 * math.pi * x) for x in t],
            "h_m": [1.0 + 0.2 * math.sin(0.2 * math.pi * (x - 0.1)) for x in t],
            "yaw_ref_rad": [math.radians(45.0 if x > 10 else 0.0) for x in t],
            "yaw_rad": [math.radians(45.0 * min(1.0, max(0.0, (x - 10.0) / 1.5))) for x in t],
            "s_h": [0.05 * math.sin(x) for x in t],
        }
        for k in ("x_ref_m", "x_m", "y_ref_m", "y_m", "s_yaw", "thrust_n"):
            self.hist[k] = [0.0] * len(t)

    def snapshot(self):
        return self.snap.copy()

    def history(self):
        return self.hist

    def drain_events(self):
        return []

    def __getattr__(self, name):  # every command: refused at once
        def command(*args, **kwargs):
            fut = concurrent.futures.Future()
            fut.set_result(ActionResult(False, f"{name}: static screen"))
            return fut

        return command


def test_dashboard_snapshot_80x24(snap_compare):
    assert snap_compare(FxtApp(StaticEngine(), scenarios=[("paper-30g", "paper")]), terminal_size=(80, 24))


def test_dashboard_snapshot_120x40_light(snap_compare):
    async def light(pilot):
        pilot.app.theme = "textual-light"
        await pilot.pause()

    assert snap_compare(FxtApp(StaticEngine(), scenarios=[("paper-30g", "paper")]), terminal_size=(120, 40),
                        run_before=light)


async def test_values_change_on_screen_during_an_emulated_flight(flying):
    eng = flying
    await on_the_ground(eng)
    app = FxtApp(eng)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.pause(0.2)
        assert "IDLE" in shown(app, "#status")
        assert cell(app, "h", "ref") == "—" and abs(float(cell(app, "h", "meas"))) < 0.05  # on the ground
        await take_off(app, pilot, eng)
        assert "HOVER" in shown(app, "#status")
        assert cell(app, "h", "ref") == "1.000"
        assert abs(float(cell(app, "h", "meas")) - 1.0) < 0.02
        assert "ARMED" in shown(app, "#link") and "OFFBOARD" in shown(app, "#link")
        assert "T 0." in shown(app, "#commands") and "N" in shown(app, "#commands")
        assert "T*" in shown(app, "#controller") and "eq.13" in shown(app, "#controller")
        assert "s_z" in shown(app, "#sliding") and "±0.312" in shown(app, "#sliding")
        assert "Mode changed to OFFBOARD" in "\n".join(app.screen.query_one("#events").lines)
        await choose_scenario(app, pilot, "sine")
        refs, meas, clocks = set(), set(), set()

        def sample() -> bool:
            refs.add(cell(app, "h", "ref"))
            meas.add(cell(app, "h", "meas"))
            clocks.add(shown(app, "#status"))
            return len(refs) >= 5 and len(meas) >= 5 and len(clocks) >= 5

        assert await wait_for(sample, 30, pilot), (refs, meas)
        assert "sine" in shown(app, "#status")
        assert any(0x2800 < ord(ch) <= 0x28FF for ch in shown(app, "#plot-h"))  # the plot has dots


async def test_switching_controller_keeps_the_thrust_command_continuous(flying):
    eng = flying
    await hover(eng, settle_s=3.0)
    app = FxtApp(eng, plot_hz=20)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.pause(0.2)
        await press(pilot, "c")
        assert await wait_for(lambda: eng.snapshot().controller == "pid", 10, pilot)
        assert await wait_for(lambda: math.isfinite(eng.snapshot().switch_thrust_jump_n), 10, pilot)
        await pilot.pause(0.3)
        s = eng.snapshot()
        assert abs(s.switch_thrust_jump_n) < 1e-3  # N across the switch period: no bump
        assert abs(s.h_m - s.h_ref_m) < 0.02
        assert "pid" in shown(app, "#controller") and "pid" in shown(app, "#status")
        await press(pilot, "c")
        assert await wait_for(lambda: eng.snapshot().controller == "fxt", 10, pilot)


async def test_payload_20g_through_the_input_changes_the_emulator_mass(flying):
    eng = flying
    await on_the_ground(eng)  # SIM_PAYLOAD_G works on the ground too; an idle engine keeps the UI quick
    app = FxtApp(eng)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.pause(0.1)
        await press(pilot, "p")
        assert app.focused is app.screen.query_one("#payload-input")
        await pilot.pause(0.3)  # let the focus's select-all land before typing
        await press(pilot, "2", "0", "enter")
        assert await wait_for(lambda: "20 g" in shown(app, "#payload-value"), 10, pilot)
        assert eng.call_engine(PAYLOAD_KG).result(5) == pytest.approx(0.020)  # read back from the emulator
        assert "confirmed" in shown(app, "#payload-message") and "✓" in shown(app, "#payload-value")
        await press(pilot, "escape")
        app.screen.query_one("#preset-drop").press()
        assert await wait_for(lambda: "on board 0 g" in shown(app, "#payload-value").replace("[b]", "").replace("[/]", ""),
                              10, pilot)
        assert await wait_for(lambda: eng.call_engine(PAYLOAD_KG).result(5) == 0.0, 5, pilot)


BAD_PAYLOADS = [("abc", "not a number"), ("nan", "NaN"), ("-5", "negative"), ("75", "limit of 60 g"),
                ("", "enter a payload")]


async def _bad_payloads_on_screen(eng) -> None:
    app = FxtApp(eng)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.pause(0.1)
        for text, needle in BAD_PAYLOADS:
            await press(pilot, "p")
            assert app.focused is app.screen.query_one("#payload-input")
            await pilot.pause(0.3)  # let the focus's select-all land before typing
            await press(pilot, "ctrl+u", *text, "enter")
            await pilot.pause(0.1)
            assert needle in shown(app, "#payload-message"), text
            assert "[$text-error]" in shown(app, "#payload-message")
            await press(pilot, "escape")


async def test_bad_payload_input_shows_the_message_and_sends_no_param_set(flying_thread):
    eng = flying_thread
    frames = []

    def tap(is_tx: bool, frame: bytes) -> None:  # what the emulator receives
        if not is_tx and frame[:1] == b"\xfd" and frame[7] | (frame[8] << 8) | (frame[9] << 16) == PARAM_SET_ID:
            frames.append(frame)

    for link in eng.link.server.links:
        link.ep.tap = tap
    await on_the_ground(eng)
    before = eng.link.server.vehicle.payload_kg
    await _bad_payloads_on_screen(eng)
    await asyncio.wrap_future(eng.call(lambda core: None))
    for link in eng.link.server.links:
        link.ep.tap = None
    assert frames == []
    assert eng.link.server.vehicle.payload_kg == before


async def test_bad_payload_input_sends_nothing_to_the_process_engine(flying):
    eng = flying
    await on_the_ground(eng)
    before, sent = eng.call_engine(PAYLOAD_KG).result(5), eng.commands_sent
    await _bad_payloads_on_screen(eng)
    assert eng.commands_sent == sent  # refused in the parent: nothing crossed the pipe
    assert eng.call_engine(PAYLOAD_KG).result(5) == before


async def test_emergency_disarm_asks_first(flying):
    eng = flying
    await on_the_ground(eng)
    app = FxtApp(eng)
    async with app.run_test(size=(80, 24)) as pilot:
        await press(pilot, "a")
        assert await wait_for(lambda: eng.snapshot().armed, 10, pilot)
        await press(pilot, "k")
        await pilot.pause(0.2)
        assert isinstance(app.screen, ConfirmScreen)
        await press(pilot, "n")
        await pilot.pause(0.3)
        assert eng.snapshot().armed
        await press(pilot, "k")
        await pilot.pause(0.2)
        await press(pilot, "y")
        assert await wait_for(lambda: not eng.snapshot().armed, 10, pilot)


async def test_help_and_scenario_picker_open_and_close(flying):
    await on_the_ground(flying)
    app = FxtApp(flying)
    async with app.run_test(size=(80, 24)) as pilot:
        await press(pilot, "question_mark")
        await pilot.pause(0.2)
        assert isinstance(app.screen, HelpScreen)
        await press(pilot, "escape")
        await pilot.pause(0.2)
        await press(pilot, "s")
        await pilot.pause(0.2)
        assert isinstance(app.screen, ScenarioScreen)
        await press(pilot, "escape")
        await pilot.pause(0.2)
        assert not isinstance(app.screen, (HelpScreen, ScenarioScreen))
        assert flying.snapshot().phase == "idle"


async def test_a_dead_engine_shows_on_screen_and_quitting_needs_no_landing(tmp_path):
    eng = ProcessFlightEngine(FlightOptions(sim_in_process=True, lockstep=True, verbose=False),
                              child_log_path=str(tmp_path / "engine.log")).start()
    try:
        assert await asyncio.to_thread(eng.wait_until, lambda s: s.status == "connected", 20)
        app = FxtApp(eng)
        async with app.run_test(size=(80, 24)) as pilot:
            await take_off(app, pilot, eng)
            os.kill(eng.pid, signal.SIGKILL)
            assert await wait_for(lambda: "error" in shown(app, "#status"), 10, pilot)
            assert "died" in shown(app, "#status")
            assert await wait_for(lambda: any("died" in line for line in app.screen.query_one("#events").lines),
                                  5, pilot)
            assert eng.snapshot().airborne  # the last word of the child; nothing can land it now
            await press(pilot, "q")
            assert await wait_for(lambda: not app.is_running, 5, pilot)  # no landing dialog
    finally:
        await eng.aclose(land=True)
    assert eng.closed and "died" in eng.error

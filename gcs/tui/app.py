"""The dashboard App: panels, key bindings (shown in the footer), help, confirmations.

The App never touches the vehicle: every action is a command queued to the flight engine
(:class:`~gcs.engine.process.ProcessFlightEngine`, a child process, by default; or
:class:`~gcs.engine.thread.ThreadFlightEngine`, a thread of this process) and awaited with
``asyncio.wrap_future`` in a worker, so the UI stays live while the vehicle answers. The screen
polls ``engine.snapshot()`` at ``poll_hz`` (10 Hz) and redraws the plots from
``engine.history()`` at ``plot_hz`` (2 Hz). With the thread engine every frame Textual renders
holds the GIL the control thread needs; the process engine has no such coupling (gcs.tui.bench
measures both). An engine that died (its process killed, an error) shows in the status bar and
the events, with a notification; quitting then needs no landing (there is nothing left to land with).
"""

from __future__ import annotations

import asyncio
import gc
import time
from typing import Any

from textual import on
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.css.query import NoMatches
from textual.screen import ModalScreen
from textual.widgets import Button, Footer, Input, OptionList, Static
from textual.widgets.option_list import Option

from controllers.types import wrap_angle
from gcs.flight.actions import LAND_TIMEOUT_S
from gcs.flight.phases import ActionResult
from gcs.scenarios import builtin_names, load_scenario
from gcs.tui.widgets import (
    DEG,
    CommandsPanel,
    ControllerPanel,
    EventLog,
    LinkPanel,
    PayloadPanel,
    SlidingPanel,
    StatusBar,
    TracePlot,
    TrackingTable,
    _escape,
    _gain_line,
)


ROOMY_HEIGHT = 34  # from this many rows: the s plot and the full gains are shown

KEYS_HELP = (
    ("a", "arm (take off within 10 s or the vehicle disarms itself)"),
    ("t", "take off: OFFBOARD, quintic climb to 1.0 m, hover under the controller"),
    ("s", "start a scenario (picker): from the ground as `fxt fly`, or from the hover"),
    ("x", "stop the scenario: hold at the current reference"),
    ("c", "switch controller FxT <-> PID live (bumpless: no thrust jump)"),
    ("l", "land (LAND mode; the vehicle lands and disarms itself)"),
    ("k", "EMERGENCY DISARM (asks first): the motors stop at once"),
    ("r", "recording on/off: flight.tlog + control.csv under --log (default fxt-logs/)"),
    ("p", "payload: type grams, Enter; the value shows once the vehicle confirms it"),
    ("d", "dark / light theme"),
    ("?", "this help"),
    ("q", "quit (lands first when airborne, after asking)"),
)


class ConfirmScreen(ModalScreen[bool]):
    """Yes/no, the dangerous answer never the default."""

    BINDINGS = [Binding("escape,n", "answer(False)", "No"), Binding("y", "answer(True)", "Yes")]

    def __init__(self, title: str, text: str, yes: str, *, danger: bool = True) -> None:
        super().__init__()
        self._title, self._text, self._yes, self._danger = title, text, yes, danger

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog -danger" if self._danger else "dialog"):
            yield Static(self._title, classes="dialog-title")
            yield Static(self._text)
            with Horizontal(classes="dialog-buttons"):
                yield Button("Cancel (n)", id="no", variant="primary")
                yield Button(f"{self._yes} (y)", id="yes", variant="error" if self._danger else "success")

    def on_mount(self) -> None:
        self.query_one("#no", Button).focus()

    def action_answer(self, value: bool) -> None:
        self.dismiss(value)

    @on(Button.Pressed)
    def _pressed(self, event: Button.Pressed) -> None:
        self.dismiss(event.button.id == "yes")


class QuitScreen(ModalScreen[str]):
    """Quitting while airborne: land first, or stay."""

    BINDINGS = [Binding("escape,n", "choose('stay')", "Stay"), Binding("l,y", "choose('land')", "Land & quit")]

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog"):
            yield Static("The vehicle is airborne", classes="dialog-title")
            yield Static("Quitting would leave it without its controller. Land it first, then quit?")
            with Horizontal(classes="dialog-buttons"):
                yield Button("Stay (n)", id="stay")
                yield Button("Land, then quit (l)", id="land", variant="warning")

    def on_mount(self) -> None:
        self.query_one("#land", Button).focus()

    def action_choose(self, choice: str) -> None:
        self.dismiss(choice)

    @on(Button.Pressed)
    def _pressed(self, event: Button.Pressed) -> None:
        self.dismiss(event.button.id or "stay")


class ScenarioScreen(ModalScreen[str | None]):
    """Pick a scenario; Enter flies it, Escape cancels."""

    BINDINGS = [Binding("escape,q", "cancel", "Cancel")]

    def __init__(self, scenarios: list[tuple[str, str]]) -> None:
        super().__init__()
        self._scenarios = scenarios

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog"):
            yield Static("Start a scenario", classes="dialog-title")
            yield OptionList(*[Option(f"[b]{name}[/b]  [dim]{_escape(desc)}[/dim]", id=name)
                               for name, desc in self._scenarios], id="scenario-list")
            yield Static("[dim]From the ground it flies as `fxt fly` does; from the hover an air-start "
                         "scenario begins at t = 0, a ground-start one after its take-off.[/dim]")

    def on_mount(self) -> None:
        self.query_one(OptionList).focus()

    def action_cancel(self) -> None:
        self.dismiss(None)

    @on(OptionList.OptionSelected)
    def _selected(self, event: OptionList.OptionSelected) -> None:
        self.dismiss(event.option.id)


class HelpScreen(ModalScreen[None]):
    BINDINGS = [Binding("escape,q,question_mark", "close", "Close")]

    def __init__(self, text: str) -> None:
        super().__init__()
        self._text = text

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog"):
            yield Static("fxt tui: keys", classes="dialog-title")
            yield Static(self._text, id="help-text")

    def action_close(self) -> None:
        self.dismiss(None)


class FxtApp(App[int]):
    """The operator's screen during a flight. ``engine``: a started ProcessFlightEngine or
    ThreadFlightEngine (anything answering the gcs.engine.FlightEngine protocol)."""

    CSS_PATH = "styles.tcss"
    TITLE = "fxt"
    AUTO_FOCUS = None
    BINDINGS = [
        Binding("a", "arm", "Arm"),
        Binding("t", "takeoff", "Takeoff"),
        Binding("s", "scenario", "Scenario"),
        Binding("x", "stop_scenario", "Stop"),
        Binding("c", "switch_controller", "FxT/PID"),
        Binding("l", "land", "Land"),
        Binding("k", "disarm", "Disarm!"),
        Binding("r", "record", "Rec"),
        Binding("p", "payload", "Payload", show=False),
        Binding("d", "toggle_dark", "Theme", show=False),
        Binding("question_mark", "help", "Help"),
        Binding("q", "quit", "Quit"),
        Binding("ctrl+q", "quit", "Quit", show=False, priority=True),
        Binding("escape", "unfocus", "Unfocus", show=False),
    ]

    def __init__(self, engine: Any, *, scenarios: list[tuple[str, str]] | None = None, presets: bool | None = None,
                 poll_hz: float = 10.0, plot_hz: float = 2.0, land_timeout_s: float = LAND_TIMEOUT_S) -> None:
        super().__init__()
        self.engine = engine
        if scenarios is None:
            scenarios = [(n, load_scenario(n).description) for n in builtin_names()]
        self.scenarios = scenarios
        snap = engine.snapshot()
        self.presets = snap.sim if presets is None else presets
        self.poll_hz = poll_hz
        self.plot_hz = plot_hz
        self.land_timeout_s = land_timeout_s
        self.last_snapshot = snap
        self.quitting = False
        self.polls = 0

    def compose(self) -> ComposeResult:
        yield StatusBar("", id="status")
        with Horizontal(id="main"):
            with Vertical(id="left"):
                table = TrackingTable(id="tracking")
                table.border_title = "tracking"
                yield table
                yield TracePlot("altitude h, m  [$text-accent]━ meas[/] [$text-primary]━ ref[/]", id="plot-h",
                                spec=".2f", min_span=0.05)
                yield TracePlot("yaw ψ, °  [$text-accent]━ meas[/] [$text-primary]━ ref[/]", id="plot-yaw",
                                scale=DEG, spec=".1f", min_span=5.0)
                yield TracePlot("s_z, m/s  [$text-muted]┄ ±ε[/]", id="plot-s", spec=".2f", min_span=0.2)
                sliding = SlidingPanel("", id="sliding", classes="panel")
                sliding.border_title = "sliding variables"
                yield sliding
            with Vertical(id="right"):
                for widget, title in ((LinkPanel("", id="link", classes="panel"), "link · vehicle"),
                                      (CommandsPanel("", id="commands", classes="panel"), "commands"),
                                      (ControllerPanel("", id="controller", classes="panel"), "controller"),
                                      (PayloadPanel(presets=self.presets, id="payload", classes="panel"), "payload (g)")):
                    widget.border_title = title
                    yield widget
                log = EventLog(id="events")
                log.border_title = "events"
                yield log
        yield Footer(compact=True, show_command_palette=False)

    def on_mount(self) -> None:
        self._main = self.screen
        self._roomy(self.size.height)
        self.set_interval(1.0 / self.poll_hz, self._poll, name="poll")
        self.set_interval(1.0 / self.plot_hz, self._plots, name="plots")
        self._poll()
        self.call_after_refresh(self._plots)  # once laid out: the plots know their size

    def on_resize(self, event) -> None:
        self._roomy(event.size.height)

    def _roomy(self, height: int) -> None:
        if getattr(self, "_main", None) is not None:
            self._main.set_class(height >= ROOMY_HEIGHT, "-roomy")

    @property
    def roomy(self) -> bool:
        return self.size.height >= ROOMY_HEIGHT

    # ------------------------------------------------------------------ polling

    def _poll(self) -> None:
        try:
            self._poll_once()
        except NoMatches:  # the screen is being torn down
            pass

    def _poll_once(self) -> None:
        s = self.engine.snapshot()
        if s.status == "error" and self.last_snapshot.status != "error":
            self.notify(s.detail or "the flight engine failed", title="engine", severity="error", timeout=10)
        self.last_snapshot = s
        self.polls += 1
        q = self._main.query_one if getattr(self, "_main", None) is not None else self.query_one
        q("#status", StatusBar).show(s)
        q("#tracking", TrackingTable).show(s)
        q("#sliding", SlidingPanel).show(s)
        q("#link", LinkPanel).show(s)
        q("#commands", CommandsPanel).show(s)
        ctl = q("#controller", ControllerPanel)
        if self.roomy:
            ctl.show(s)
        else:
            ctl.show(_without_gains(s))
        q("#payload", PayloadPanel).show(s)
        log = q("#events", EventLog)
        for ev in self.engine.drain_events():
            log.add(ev)
        log.flush()

    def _plots(self) -> None:
        try:
            self._plots_once()
        except NoMatches:
            pass

    def _plots_once(self) -> None:
        h = self.engine.history()
        s = self.last_snapshot
        q = self._main.query_one
        t = h["t_s"]
        q("#plot-h", TracePlot).plot(t, h["h_m"], h["h_ref_m"])
        yaw_ref = h["yaw_ref_rad"]
        # Measured yaw wraps at +-pi, the reference does not: show the measurement beside it.
        yaw = [r + wrap_angle(m - r) if r == r else m for m, r in zip(h["yaw_rad"], yaw_ref)]
        q("#plot-yaw", TracePlot).plot(t, yaw, yaw_ref)
        if self.roomy:
            eps = s.eps_h
            guides = (eps, -eps) if eps == eps else ()
            q("#plot-s", TracePlot).plot(t, h["s_h"], None, guides)

    # ------------------------------------------------------------------ actions

    def _log(self, text: str, level: str = "info") -> None:
        self._main.query_one("#events", EventLog).note(text, level)

    async def _await(self, label: str, fut) -> ActionResult:
        try:
            res = await asyncio.wrap_future(fut)
        except Exception as exc:  # noqa: BLE001 - shown, never fatal for the UI
            res = ActionResult(False, f"{type(exc).__name__}: {exc}")
        self._log(f"{label}: {res.message}", "info" if res.ok else "error")
        if not res.ok:
            self.notify(res.message, title=label, severity="error", timeout=4)
        return res

    def _run(self, label: str, fut) -> None:
        self.run_worker(self._await(label, fut), group="actions")

    def action_arm(self) -> None:
        self._run("arm", self.engine.arm())

    def action_takeoff(self) -> None:
        self._run("take off", self.engine.takeoff())

    def action_stop_scenario(self) -> None:
        self._run("stop", self.engine.stop_scenario())

    def action_switch_controller(self) -> None:
        self._run("switch", self.engine.switch_controller())

    def action_land(self) -> None:
        self._run("land", self.engine.land())

    def action_record(self) -> None:
        self._run("recording", self.engine.set_recording())

    def action_scenario(self) -> None:
        def chosen(name: str | None) -> None:
            if name:
                self._run(f"scenario {name}", self.engine.start_scenario(name))

        self.push_screen(ScenarioScreen(self.scenarios), chosen)

    def action_disarm(self) -> None:
        def confirmed(yes: bool | None) -> None:
            if yes:
                self._run("EMERGENCY DISARM", self.engine.emergency_disarm())
            else:
                self._log("emergency disarm cancelled")

        airborne = self.last_snapshot.airborne
        text = ("The motors stop at once. [b]The vehicle is airborne: it will fall.[/b]" if airborne
                else "The motors stop at once.")
        self.push_screen(ConfirmScreen("EMERGENCY DISARM?", text, "Disarm now"), confirmed)

    def action_payload(self) -> None:
        self._main.query_one("#payload-input", Input).focus()

    def action_unfocus(self) -> None:
        self.set_focus(None)

    def action_toggle_dark(self) -> None:
        self.theme = "textual-light" if self.current_theme.dark else "textual-dark"

    def action_help(self) -> None:
        self.push_screen(HelpScreen(self._help_text()))

    def _help_text(self) -> str:
        lines = [f"[b]{k:>2}[/b]  {_escape(v)}" for k, v in KEYS_HELP]
        s = self.last_snapshot
        lines.append("")
        lines.append(f"[b]controller {s.controller}[/b] ({s.setpoint_mode} setpoints)")
        for channel, pairs in s.gains:
            lines.append(f"  {channel}: {_gain_line(pairs)}")
        b = s.bounds or {}
        if b.get("message"):
            lines.append(f"  [dim]{_escape(b['message'])}[/dim]")
        elif b.get("note"):
            lines.append(f"  [dim]{_escape(b['note'])}[/dim]")
        return "\n".join(lines)

    # ------------------------------------------------------------------ payload

    def _send_payload(self, value: Any) -> None:
        panel = self._main.query_one("#payload", PayloadPanel)
        fut = self.engine.set_payload(value)
        if fut.done() and not fut.result().ok:
            panel.message(fut.result().message, False)  # validated here: nothing was sent
            self._log(f"payload: {fut.result().message}", "error")
            return
        panel.message(f"sending {value} g, waiting for the vehicle…", True)

        async def wait() -> None:
            res = await self._await("payload", fut)
            panel.message(res.message, res.ok)

        self.run_worker(wait(), group="payload")

    @on(Input.Submitted, "#payload-input")
    def _payload_submitted(self, event: Input.Submitted) -> None:
        self._send_payload(event.value)

    @on(Button.Pressed, ".preset")
    def _preset(self, event: Button.Pressed) -> None:
        bid = event.button.id or ""
        self._send_payload(0 if bid == "preset-drop" else int(bid.removeprefix("preset-")))

    # ------------------------------------------------------------------ quitting

    async def action_quit(self) -> None:
        if self.quitting:
            return
        if self.engine.snapshot().airborne and not self._engine_gone():
            self.push_screen(QuitScreen(), self._quit_choice)
        else:
            self.exit(0)

    def _engine_gone(self) -> bool:
        """The engine stopped (failed, or its process died): no command can land the vehicle."""
        return getattr(self.engine, "closed", False) is True

    def _quit_choice(self, choice: str | None) -> None:
        if choice == "land":
            self.run_worker(self._land_then_quit(), group="quit", exclusive=True)

    async def _land_then_quit(self) -> None:
        self.quitting = True
        res = await self._await("land", self.engine.land())
        if not res.ok:
            self.quitting = False
            return
        self._log("landing: quitting once the vehicle is on the ground and disarmed", "warning")
        deadline = time.monotonic() + self.land_timeout_s
        while time.monotonic() < deadline:
            if not self.engine.snapshot().airborne or self._engine_gone():
                self.exit(0)
                return
            await asyncio.sleep(0.1)
        self.quitting = False
        self.notify("the vehicle did not land in time: still running", severity="error")


def tune_gc_for_ui() -> None:
    """The cyclic GC stops every thread while it runs, and a Textual app's heap makes full
    collections long: gcs.tui.bench measured stalls of the control thread up to 100-140 ms with
    the defaults, 7 ms with this. Freeze what exists (startup objects are never collected) and
    collect the young generation less often."""

    gc.collect()
    gc.freeze()
    gc.set_threshold(20000, 50, 1000)


def _without_gains(s):
    """The snapshot without its gains table (the compact layout shows them in the help)."""
    c = s.copy()
    c.gains = ()
    return c

"""The dashboard for a fleet (``fxt tui --vehicles N``, issue 15): the single-vehicle screen for the
selected vehicle, above it a fleet overview with one row per vehicle (mode, armed, altitude error,
yaw error, payload, link).

Keys: ``1``..``9`` or ``tab`` / ``shift+tab`` select the vehicle the panels, plots and keys show and
act on; ``A`` toggles "all vehicles": while it is on, every command key (arm, take off, scenario,
stop, controller, land, disarm, recording) asks for a confirmation and then goes to every vehicle.
The payload always acts on the selected vehicle. Quitting lands every airborne vehicle first.

Each vehicle has its own flight engine (``gcs.engine``: its own 200 Hz loop, its own session);
events of every vehicle go to the one event log, prefixed with the vehicle's system id.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import time
from typing import Any, Sequence

from textual.binding import Binding

from gcs.flight.board import EngineEvent, EngineSnapshot
from gcs.flight.phases import ActionResult
from gcs.tui.app import ConfirmScreen, FxtApp, QuitScreen
from gcs.tui.widgets import DASH, DEG, ChangeStatic, EventLog, fmt

__all__ = ["FleetApp", "FleetPanel", "AllEngines", "combine_results"]

FLEET_KEYS_HELP = (
    ("1-9", "select vehicle 1..9 of the fleet (tab / shift+tab: next / previous)"),
    ("A", "all vehicles on/off: command keys then ask, and act on every vehicle"),
)


class FleetPanel(ChangeStatic):
    """One row per vehicle: system id, mode, armed, altitude error, yaw error, payload, link; the
    selected row marked."""

    def show(self, snaps: Sequence[EngineSnapshot], selected: int, all_mode: bool) -> None:
        head = (f"[b]{'':2}{'sys':>4} {'phase':<10} {'mode':<10} {'armed':<6} {'e_h mm':>7} {'e_ψ °':>6} "
                f"{'payload':>8} {'link':<10}[/b]")
        rows = [head]
        for i, s in enumerate(snaps):
            mark = "▶ " if i == selected else ("* " if all_mode else "  ")
            link = ("[$text-success]up[/]" if s.connected else "[$text-error]lost[/]") if s.status == "connected" \
                else f"[$text-warning]{s.status[:10]}[/]"
            pay = f"{fmt(s.payload_confirmed_g, 'g')} g" if s.payload_confirmed_g is not None else DASH
            armed = "[b $text-warning]ARMED[/]" if s.armed else "no"
            row = (f"{mark}{s.system_id or i + 1:>4} {s.phase.upper()[:10]:<10} {s.mode[:10]:<10} {armed:<6} "
                   f"{fmt(s.e_h_m, '.1f', 1e3):>7} {fmt(s.e_yaw_rad, '.2f', DEG):>6} {pay:>8} {link}")
            rows.append(f"[reverse]{row}[/reverse]" if i == selected else row)
        title = "[b $text-error]ALL VEHICLES[/] — command keys act on every vehicle (A: off)" if all_mode else \
            "keys act on the selected vehicle (1-9 / tab to select, A: all)"
        rows.append(f"[dim]{title}[/dim]" if not all_mode else title)
        self.set("\n".join(rows))


def combine_results(label: str, futures: list[concurrent.futures.Future]) -> concurrent.futures.Future:
    """One future for a command sent to every vehicle: ok when every vehicle's is, the messages joined."""
    out: concurrent.futures.Future = concurrent.futures.Future()
    results: list[ActionResult | None] = [None] * len(futures)
    left = [len(futures)]

    def done(i: int, fut: concurrent.futures.Future) -> None:
        try:
            results[i] = fut.result()
        except Exception as exc:  # noqa: BLE001 - reported in the combined message
            results[i] = ActionResult(False, f"{type(exc).__name__}: {exc}")
        left[0] -= 1
        if left[0] == 0 and not out.done():
            ok = all(r is not None and r.ok for r in results)
            msg = "; ".join(f"vehicle {k + 1}: {r.message}" for k, r in enumerate(results) if r is not None)
            out.set_result(ActionResult(ok, msg))

    if not futures:
        out.set_result(ActionResult(True, "no vehicles"))
    for i, f in enumerate(futures):
        f.add_done_callback(lambda fut, i=i: done(i, fut))
    return out


class _Deferred:
    """A command for every vehicle, not yet sent: the App asks first."""

    def __init__(self, engines: Sequence[Any], name: str, args: tuple, kwargs: dict) -> None:
        self.engines, self.name, self.args, self.kwargs = engines, name, args, kwargs

    def send(self, label: str) -> concurrent.futures.Future:
        return combine_results(label, [getattr(e, self.name)(*self.args, **self.kwargs) for e in self.engines])


class AllEngines:
    """Stands for every engine while "all vehicles" is on: commands become :class:`_Deferred`; the
    snapshot, history and payload are the selected vehicle's."""

    def __init__(self, engines: Sequence[Any], selected: Any) -> None:
        self._engines = engines
        self._selected = selected

    def snapshot(self):
        return self._selected.snapshot()

    def history(self):
        return self._selected.history()

    def drain_events(self):
        return []

    def set_payload(self, *args, **kwargs):
        return self._selected.set_payload(*args, **kwargs)

    @property
    def closed(self) -> bool:
        return all(getattr(e, "closed", False) is True for e in self._engines)

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)

        def command(*args, **kwargs):
            return _Deferred(self._engines, name, args, kwargs)

        return command


class FleetApp(FxtApp):
    """The dashboard over several engines (one per vehicle); ``engines[i]`` is vehicle i."""

    BINDINGS = FxtApp.BINDINGS + [
        *[Binding(str(k), f"select({k - 1})", f"V{k}", show=False) for k in range(1, 10)],
        Binding("tab", "select_next(1)", "Next", show=False, priority=True),
        Binding("shift+tab", "select_next(-1)", "Prev", show=False, priority=True),
        Binding("A", "toggle_all", "All"),
    ]

    def __init__(self, engines: Sequence[Any], **kwargs) -> None:
        if not engines:
            raise ValueError("a fleet dashboard needs at least one engine")
        self.engines = list(engines)
        self.selected = 0
        self.all_mode = False
        self.fleet_snapshots: list[EngineSnapshot] = [e.snapshot() for e in self.engines]
        super().__init__(self.engines[0], **kwargs)

    @property
    def engine(self):  # what every inherited panel and key reads
        sel = self.engines[self.selected]
        return AllEngines(self.engines, sel) if self.all_mode else sel

    @engine.setter
    def engine(self, value) -> None:  # FxtApp.__init__ assigns the first engine
        pass

    def compose(self):
        panel = FleetPanel("", id="fleet", classes="panel")
        panel.border_title = f"fleet · {len(self.engines)} vehicles"
        yield panel
        yield from super().compose()

    def _poll_once(self) -> None:
        self.fleet_snapshots = [e.snapshot() for e in self.engines]
        q = self._main.query_one if getattr(self, "_main", None) is not None else self.query_one
        q("#fleet", FleetPanel).show(self.fleet_snapshots, self.selected, self.all_mode)
        # every vehicle's events into the one log (the inherited poll drains the selected one's)
        log = q("#events", EventLog)
        for i, e in enumerate(self.engines):
            if i != self.selected:
                for ev in e.drain_events():
                    log.add(EngineEvent(ev.t_wall, ev.level, f"[{self._sid(i)}] {ev.text}"))
        sel = self.engines[self.selected]
        for ev in sel.drain_events():
            log.add(EngineEvent(ev.t_wall, ev.level, f"[{self._sid(self.selected)}] {ev.text}"))
        super()._poll_once()

    def _sid(self, i: int) -> int:
        s = self.fleet_snapshots[i] if i < len(self.fleet_snapshots) else None
        return s.system_id if s is not None and s.system_id else i + 1

    # ---- selection and "all" --------------------------------------------------------------
    def action_select(self, index: int) -> None:
        if 0 <= index < len(self.engines):
            self.selected = index
            self._log(f"vehicle {self._sid(index)} selected")
            self._poll()
            self._plots()

    def action_select_next(self, step: int) -> None:
        self.action_select((self.selected + step) % len(self.engines))

    def action_toggle_all(self) -> None:
        self.all_mode = not self.all_mode
        self._log("all vehicles: command keys ask, then act on every vehicle" if self.all_mode
                  else "keys act on the selected vehicle again", "warning" if self.all_mode else "info")
        self._poll()

    def _run(self, label: str, fut) -> None:
        if not isinstance(fut, _Deferred):
            super()._run(label, fut)
            return

        def confirmed(yes: bool | None) -> None:
            if yes:
                super(FleetApp, self)._run(f"{label} (all)", fut.send(label))
            else:
                self._log(f"{label} (all) cancelled")

        self.push_screen(ConfirmScreen(f"{label.upper()} on all {len(self.engines)} vehicles?",
                                       f"'{label}' goes to every vehicle of the fleet.", f"{label} all"), confirmed)

    def action_disarm(self) -> None:
        if not self.all_mode:
            super().action_disarm()
            return
        self._run("EMERGENCY DISARM", self.engine.emergency_disarm())

    def _help_text(self) -> str:
        lines = [f"[b]{k:>3}[/b]  {v}" for k, v in FLEET_KEYS_HELP]
        return "\n".join(lines) + "\n\n" + super()._help_text()

    # ---- quitting: every airborne vehicle lands first ---------------------------------------
    def _airborne(self) -> list[Any]:
        return [e for e in self.engines if e.snapshot().airborne and getattr(e, "closed", False) is not True]

    async def action_quit(self) -> None:
        if self.quitting:
            return
        if self._airborne():
            self.push_screen(QuitScreen(), self._quit_choice)
        else:
            self.exit(0)

    async def _land_then_quit(self) -> None:
        self.quitting = True
        airborne = self._airborne()
        res = await self._await("land (all airborne)", combine_results("land", [e.land() for e in airborne]))
        if not res.ok:
            self.quitting = False
            return
        deadline = time.monotonic() + self.land_timeout_s
        while time.monotonic() < deadline:
            if not self._airborne():
                self.exit(0)
                return
            await asyncio.sleep(0.1)
        self.quitting = False
        self.notify("not every vehicle landed in time: still running", severity="error")


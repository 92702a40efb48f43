"""Benchmark (not a test): does the dashboard disturb the 200 Hz control loop?

``bench_tui_loop(quick)`` flies the bundled emulator (a subprocess, real time) three times in the
same run: through a :class:`~gcs.engine.process.ProcessFlightEngine` (the engine in a child
process, ``fxt tui``'s default) at the CPU priority ``fxt tui`` asks for ("process": SCHED_FIFO
when permitted, see ``loop_priority_process``), through one at normal priority ("process_normal":
what an unprivileged user gets), and through a :class:`~gcs.engine.thread.ThreadFlightEngine` (a thread of this
process, ``fxt tui --engine thread``). Each flight takes off, hovers, and measures the loop's period error
(|actual - nominal| interval between control periods, ms) and missed periods over equal windows:
without the TUI, then with the TUI running headless (``App.run_test``: polling at 10 Hz, plots at
2 Hz, a help screen opened and closed every second). The deltas (TUI - no TUI) are per engine;
the issue's target is a p95 growth <= 0.5 ms. This process is tuned as ``fxt tui`` tunes it
(``gcs.tui.app.tune_gc_for_ui``; the thread engine sets its 0.1 ms GIL switch interval).

``save_flight_screenshot(path)`` exports the dashboard in flight as SVG (docs/tui.svg).
"""

from __future__ import annotations

import asyncio
import math
import os
import sys
import time

from gcs.engine.process import ProcessFlightEngine
from gcs.engine.thread import ThreadFlightEngine
from gcs.flight.options import FlightOptions


P95_TARGET_MS = 0.5  # the issue: p95 period error grows by at most this with the TUI running
# name -> (engine kind, child CPU priority)
ENGINE_KINDS = {"process": ("process", "auto"), "process_normal": ("process", "normal"), "thread": ("thread", None)}


def _percentile(sorted_vals: list[float], pct: float) -> float:
    """Nearest-rank percentile, as link.streamer's statistics (nan if empty)."""
    if not sorted_vals:
        return math.nan
    rank = max(1, math.ceil(pct / 100.0 * len(sorted_vals)))
    return sorted_vals[rank - 1]


# Module-level (picklable): they also run in the process engine's child.


def _mark(core) -> tuple:
    d = core.driver
    return id(d), d.periods, d.missed, core.loop_restarts


def _period_errors(core) -> list[float]:
    return core.driver.period_errors_ms()


def _window(engine, run) -> dict:
    """Run ``run()`` and return the period errors the control loop had meanwhile."""
    d0, n0, m0, r0 = engine.call(_mark).result(5)
    engine.drain_events()
    t0 = time.monotonic()
    extra = run()
    wall = time.monotonic() - t0
    d1, n1, m1, r1 = engine.call(_mark).result(5)
    errs = engine.call(_period_errors).result(5)
    restarts = r1 - r0
    if d1 != d0:  # the loop stalled and was restarted: measure what the new one ran
        n0 = m0 = 0
    n = min(n1 - n0, len(errs))
    vals = sorted(abs(e) for e in errs[len(errs) - n:])
    why = [e.text for e in engine.drain_events() if "control loop" in e.text or "stopped" in e.text]
    return {"p50": _percentile(vals, 50), "p95": _percentile(vals, 95), "p99": _percentile(vals, 99),
            "max": vals[-1] if vals else math.nan, "periods": n, "missed": m1 - m0,
            "rate_hz": (n1 - n0) / wall if wall > 0 else math.nan, "extra": extra, "restarts": restarts,
            "why": why[:3]}


def _tui(engine, window_s: float) -> int:
    """The dashboard headless for ``window_s`` with some interaction; the number of UI polls."""
    from gcs.tui.app import FxtApp, HelpScreen

    async def main() -> int:
        app = FxtApp(engine)
        async with app.run_test(size=(120, 40)) as pilot:
            t_end = time.monotonic() + window_s
            k = 0
            while time.monotonic() < t_end:
                await asyncio.sleep(0.5)
                if k % 2 == 0:
                    app.push_screen(HelpScreen(app._help_text()))
                elif isinstance(app.screen, HelpScreen):
                    app.pop_screen()
                k += 1
            polls = app.polls
            await pilot.pause(0.05)
        return polls

    return asyncio.run(main())


def _make_engine(name: str):
    kind, priority = ENGINE_KINDS[name]
    opts = FlightOptions(sim=True, lockstep=False, verbose=False)
    if kind == "process":
        return ProcessFlightEngine(opts, priority=priority).start()
    return ThreadFlightEngine(opts, capture_logging=True).start()


def _fly(kind: str, window_s: float) -> tuple[dict, dict, bool, str]:
    """One real-time flight with the ``kind`` engine: the no-TUI and TUI windows, landed?, and the
    CPU priority the engine got."""
    from gcs.tui.app import tune_gc_for_ui

    engine = _make_engine(kind)
    priority = "as this process (thread)"
    try:
        if not engine.wait_until(lambda s: s.status == "connected", 30):
            raise RuntimeError(f"{kind} engine: no vehicle: {engine.snapshot().detail}")
        res = engine.takeoff().result(30)
        if not res.ok:
            raise RuntimeError(f"{kind} engine: take-off failed: {res.message}")
        engine.wait_until(lambda s: s.phase == "hover", 30)
        tune_gc_for_ui()
        time.sleep(2.0)
        for ev in engine.drain_events():
            if "CPU priority" in ev.text:
                priority = ev.text.split("CPU priority ", 1)[1]
        no_tui = _window(engine, lambda: time.sleep(window_s))
        tui = _window(engine, lambda: _tui(engine, window_s))
        land = engine.land().result(30)
        engine.wait_until(lambda s: not s.airborne, 30)
    finally:
        engine.close()
    return no_tui, tui, bool(land.ok), priority


def bench_tui_loop(quick: bool, engines: tuple[str, ...] = tuple(ENGINE_KINDS)) -> dict:
    """Period error p50/p95/p99 and missed periods of the real-time 200 Hz loop without the TUI
    and with it, for each engine kind (same run), and the deltas TUI - no TUI per engine."""
    window_s = 5.0 if quick else 15.0
    out: dict = {"tui_bench_window_s": window_s, "p95_delta_target_ms": P95_TARGET_MS}
    for kind in engines:
        if kind not in ENGINE_KINDS:
            raise ValueError(f"engine must be one of {', '.join(ENGINE_KINDS)}, got {kind!r}")
        no_tui, tui, landed, priority = _fly(kind, window_s)
        out[f"loop_priority_{kind}"] = priority
        for name, w in ((f"no_tui_{kind}", no_tui), (f"tui_{kind}", tui)):
            for p in ("p50", "p95", "p99", "max"):
                out[f"loop_period_err_{p}_ms_{name}"] = w[p]
            out[f"loop_periods_{name}"] = w["periods"]
            out[f"loop_missed_{name}"] = w["missed"]
            out[f"loop_rate_hz_{name}"] = w["rate_hz"]
            out[f"loop_restarts_{name}"] = w["restarts"]
            if w["why"]:
                out[f"loop_stops_{name}"] = "; ".join(w["why"])
        for p in ("p50", "p95", "p99"):
            out[f"loop_period_err_{p}_delta_ms_{kind}"] = tui[p] - no_tui[p]
        out[f"loop_missed_delta_{kind}"] = tui["missed"] - no_tui["missed"]
        out[f"tui_polls_per_s_{kind}"] = tui["extra"] / window_s
        out[f"tui_landed_{kind}"] = landed
        out[f"p95_delta_within_target_{kind}"] = bool(tui["p95"] - no_tui["p95"] <= P95_TARGET_MS)
    return out


def save_flight_screenshot(path: str = "docs/tui.svg", *, size: tuple[int, int] = (120, 36),
                           scenario: str = "paper-30g", at_s: float = 12.0) -> str:
    """Fly ``scenario`` from the ground on the in-process emulator (lockstep), export the dashboard
    as SVG once the scenario clock passes ``at_s``, land, and return the path."""
    import os

    from gcs.tui.app import FxtApp

    engine = ThreadFlightEngine(FlightOptions(sim_in_process=True, lockstep=True, verbose=False), capture_logging=True).start()

    async def main() -> None:
        app = FxtApp(engine)
        async with app.run_test(size=size) as pilot:
            await asyncio.to_thread(engine.wait_until, lambda s: s.status == "connected", 20)
            res = await asyncio.wrap_future(engine.start_scenario(scenario))
            if not res.ok:
                raise RuntimeError(res.message)
            await asyncio.to_thread(engine.wait_until, lambda s: (s.scenario_t_s or 0.0) >= at_s, 120)
            await pilot.pause(0.6)  # a few polls and a plot redraw
            parent = os.path.dirname(os.path.abspath(path))
            os.makedirs(parent, exist_ok=True)
            app.save_screenshot(os.path.basename(path), path=parent)

    try:
        asyncio.run(main())
    finally:
        engine.close()
    return path


if __name__ == "__main__":  # pragma: no cover - python -m gcs.tui.bench [--quick] [--engine NAME] | --screenshot PATH
    import json

    if "--screenshot" in sys.argv:
        print(save_flight_screenshot(sys.argv[sys.argv.index("--screenshot") + 1]))
    else:
        kinds = (sys.argv[sys.argv.index("--engine") + 1],) if "--engine" in sys.argv else tuple(ENGINE_KINDS)
        print(json.dumps(bench_tui_loop("--quick" in sys.argv, kinds), indent=2))

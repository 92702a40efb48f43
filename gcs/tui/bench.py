"""Benchmark (not a test): does the dashboard disturb the 200 Hz control loop?

``bench_tui_loop(quick)`` flies the bundled emulator (a subprocess, real time) through a
FlightEngine, hovers, and measures the loop's period error (|actual - nominal| interval between
control periods, ms) over equal windows in the same run: without the TUI, with the TUI running
headless (``App.run_test``: polling at 10 Hz, plots at 2 Hz, a help screen opened and closed every
second), with the TUI again but Python's default 5 ms GIL switch interval instead of the engine's
0.1 ms, and without the TUI once more (drift check). The process is tuned as ``fxt tui`` tunes it
(``gcs.tui.app.tune_gc_for_ui``).

``save_flight_screenshot(path)`` exports the dashboard in flight as SVG (docs/tui.svg).
"""

from __future__ import annotations

import asyncio
import math
import sys
import time

from gcs.engine import FlightEngine, FlightOptions


def _percentile(sorted_vals: list[float], pct: float) -> float:
    """Nearest-rank percentile, as link.streamer's statistics (nan if empty)."""
    if not sorted_vals:
        return math.nan
    rank = max(1, math.ceil(pct / 100.0 * len(sorted_vals)))
    return sorted_vals[rank - 1]


def _window(engine: FlightEngine, run) -> dict:
    """Run ``run()`` and return the period errors the control loop had meanwhile."""
    def mark(core):
        return core.driver, core.driver.periods, core.driver.missed, core.loop_restarts

    d0, n0, m0, r0 = engine.call(mark).result(5)
    engine.drain_events()
    t0 = time.monotonic()
    extra = run()
    wall = time.monotonic() - t0
    d1, n1, m1, r1 = engine.call(mark).result(5)
    errs = engine.call(lambda core: core.driver.period_errors_ms()).result(5)
    restarts = r1 - r0
    if d1 is not d0:  # the loop stalled and was restarted: measure what the new one ran
        n0 = m0 = 0
    n = min(n1 - n0, len(errs))
    vals = sorted(abs(e) for e in errs[len(errs) - n:])
    why = [e.text for e in engine.drain_events() if "control loop" in e.text or "stopped" in e.text]
    return {"p50": _percentile(vals, 50), "p95": _percentile(vals, 95), "p99": _percentile(vals, 99),
            "max": vals[-1] if vals else math.nan, "periods": n, "missed": m1 - m0,
            "rate_hz": (n1 - n0) / wall if wall > 0 else math.nan, "extra": extra, "restarts": restarts,
            "why": why[:3]}


def _tui(engine: FlightEngine, window_s: float) -> int:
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


def bench_tui_loop(quick: bool) -> dict:
    """Period error p50/p95/p99 of the real-time 200 Hz loop with the TUI running and without
    (the process set up as ``fxt tui`` sets it up: 0.1 ms GIL switch interval, tuned GC)."""
    from gcs.tui.app import tune_gc_for_ui

    window_s = 5.0 if quick else 15.0
    engine = FlightEngine(FlightOptions(sim=True, lockstep=False, verbose=False), capture_logging=True).start()
    switch = engine.switch_interval_s
    try:
        if not engine.wait_until(lambda s: s.status == "connected", 30):
            raise RuntimeError(f"no vehicle: {engine.snapshot().detail}")
        res = engine.takeoff().result(30)
        if not res.ok:
            raise RuntimeError(f"take-off failed: {res.message}")
        engine.wait_until(lambda s: s.phase == "hover", 30)
        tune_gc_for_ui()
        time.sleep(2.0)
        no_tui = _window(engine, lambda: time.sleep(window_s))
        tui = _window(engine, lambda: _tui(engine, window_s))
        sys.setswitchinterval(0.005)
        try:
            tui_5ms = _window(engine, lambda: _tui(engine, window_s))
        finally:
            if switch is not None:
                sys.setswitchinterval(switch)
        no_tui_2 = _window(engine, lambda: time.sleep(window_s))
        land = engine.land().result(30)
        engine.wait_until(lambda s: not s.airborne, 30)
    finally:
        engine.close()
    out = {"tui_bench_window_s": window_s, "gil_switch_interval_ms": (switch or sys.getswitchinterval()) * 1e3}
    for name, w in (("no_tui", no_tui), ("tui", tui), ("tui_switch5ms", tui_5ms), ("no_tui_after", no_tui_2)):
        for p in ("p50", "p95", "p99"):
            out[f"loop_period_err_{p}_ms_{name}"] = w[p]
        out[f"loop_period_err_max_ms_{name}"] = w["max"]
        out[f"loop_missed_{name}"] = w["missed"]
        out[f"loop_rate_hz_{name}"] = w["rate_hz"]
        out[f"loop_restarts_{name}"] = w["restarts"]
        if w["why"]:
            out[f"loop_stops_{name}"] = "; ".join(w["why"])
    out["loop_period_err_p95_delta_ms"] = tui["p95"] - no_tui["p95"]
    out["loop_period_err_p99_delta_ms"] = tui["p99"] - no_tui["p99"]
    out["loop_period_err_p95_delta_ms_switch5ms"] = tui_5ms["p95"] - no_tui["p95"]
    out["tui_polls_per_s"] = tui["extra"] / window_s
    out["tui_landed"] = bool(land.ok)
    return out


def save_flight_screenshot(path: str = "docs/tui.svg", *, size: tuple[int, int] = (120, 36),
                           scenario: str = "paper-30g", at_s: float = 12.0) -> str:
    """Fly ``scenario`` from the ground on the in-process emulator (lockstep), export the dashboard
    as SVG once the scenario clock passes ``at_s``, land, and return the path."""
    import os

    from gcs.tui.app import FxtApp

    engine = FlightEngine(FlightOptions(sim_in_process=True, lockstep=True, verbose=False), capture_logging=True).start()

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


if __name__ == "__main__":  # pragma: no cover - python -m gcs.tui.bench [--quick] | --screenshot PATH
    import json

    if "--screenshot" in sys.argv:
        print(save_flight_screenshot(sys.argv[sys.argv.index("--screenshot") + 1]))
    else:
        print(json.dumps(bench_tui_loop("--quick" in sys.argv), indent=2))

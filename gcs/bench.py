"""``fxt bench``: speed measurements, side by side in one run (these VMs are noisy: compare ratios).

Benchmarks measure; they never decide a test's outcome. Each figure is printed in a table and, with
``--json``, as one JSON object.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import statistics
import subprocess
import sys
import time
from dataclasses import replace
from typing import Callable

import numpy as np

from controllers.cascade import Cascade
from controllers.types import AxisRef, Reference, StateEstimate
from gcs.bench_link import bench_codec, bench_lockstep, bench_loop, bench_memory
from gcs.scenarios import load_scenario
from gcs.simulate import run_simulation
from sim_vehicle.params import VehicleParams
from sim_vehicle.physics import RigidBody


def _percentile(values: list[float], q: float) -> float:
    if not values:
        return math.nan
    return float(np.percentile(np.asarray(values), q))


def _time_calls(fn: Callable[[], object], n: int, repeats: int = 5) -> list[float]:
    """Per-call times (us) of ``fn``, measured in batches to keep timer overhead out."""
    per_call = []
    batch = max(1, n // 50)
    for _ in range(repeats):
        for _ in range(50):
            t0 = time.perf_counter_ns()
            for _ in range(batch):
                fn()
            per_call.append((time.perf_counter_ns() - t0) / batch / 1000.0)
    return per_call


def bench_cascade(quick: bool) -> dict:
    """One cascade step (FxT altitude + yaw + position PID -> attitude setpoint), and the same
    altitude law written with numpy on scalars, to show why the hot path avoids it."""
    cascade = Cascade()
    st = StateEstimate(z_m=-0.98, vz_m_s=0.01, roll_rad=0.01, pitch_rad=-0.02, yaw_rad=0.1, p_rad_s=0.01, r_rad_s=0.02)
    ref = Reference(h=AxisRef(1.0, 0.0, 0.0), yaw=AxisRef(0.1, 0.0, 0.0))
    dt = 0.005
    n = 5_000 if quick else 20_000
    times = _time_calls(lambda: cascade.step(st, ref, dt), n)

    kp, ki, k1, k2, a, k3, gm, k4, eps = 12.0, 36.0, 5.0, 4.0, 1.5, 1.0, 0.5, 2.0, 0.3125
    integ = np.zeros(1)

    def numpy_step() -> float:
        e = np.float64(st.h_m - ref.h.pos)
        ed = np.float64(st.vh_m_s)
        integ[0] += e * dt
        s = kp * e + ed + ki * integ[0]
        sw = k1 * np.clip(s / eps, -1.0, 1.0) + k4 * s + k2 * np.abs(s) ** a * np.sign(s) + k3 * np.abs(s) ** gm * np.sign(s)
        v = -kp * ed - ki * e - sw
        c = max(np.cos(st.roll_rad) * np.cos(st.pitch_rad), np.cos(np.radians(35.0)))
        thrust = np.clip(0.069 * (9.81 + v) / c, 0.0, 1.3064)
        att = np.array([st.roll_rad, st.pitch_rad, st.yaw_rad])
        rot = np.array([[np.cos(att[2]), -np.sin(att[2])], [np.sin(att[2]), np.cos(att[2])]])
        acc = rot @ np.array([-(st.x_m * 4.0), -(st.y_m * 4.0)])
        return float(thrust + acc[0])

    np_times = _time_calls(numpy_step, n // 4)
    out = {
        "cascade_step_us_p50": _percentile(times, 50),
        "cascade_step_us_p99": _percentile(times, 99),
        "numpy_step_us_p50": _percentile(np_times, 50),
        "numpy_step_us_p99": _percentile(np_times, 99),
    }
    out["numpy_over_cascade_ratio"] = out["numpy_step_us_p50"] / out["cascade_step_us_p50"]
    try:  # RotorPy's SE3Control, only if it happens to be installed (never a dependency)
        from rotorpy.controllers.quadrotor_control import SE3Control  # type: ignore
        from rotorpy.vehicles.crazyflie_params import quad_params  # type: ignore

        se3 = SE3Control(quad_params)
        state = {"x": np.zeros(3), "v": np.zeros(3), "q": np.array([0, 0, 0, 1.0]), "w": np.zeros(3)}
        flat = {"x": np.zeros(3), "x_dot": np.zeros(3), "x_ddot": np.zeros(3), "x_dddot": np.zeros(3),
                "x_ddddot": np.zeros(3), "yaw": 0.0, "yaw_dot": 0.0}
        r_times = _time_calls(lambda: se3.update(0.0, state, flat), 1000, repeats=2)
        out["rotorpy_se3_us_p50"] = _percentile(r_times, 50)
    except Exception:  # noqa: BLE001 - optional comparison only
        out["rotorpy_se3_us_p50"] = None
    return out


def bench_sim(quick: bool) -> dict:
    """In-process closed loop (1 kHz physics, 200 Hz control) real-time factor, beside the bare
    physics-step ceiling (physics alone at 1 kHz with constant rotor commands)."""
    from dataclasses import replace

    def shortened(sc, duration_s: float):
        # a scenario validates that its step events lie before its end: drop the later ones
        return replace(sc, duration_s=duration_s,
                       step_events=tuple(e for e in sc.step_events if e.t_s < duration_s))

    duration = 5.0 if quick else 25.0
    scenario = shortened(load_scenario("paper-30g"), duration)
    # Warm-up, not timed: the first run also pays one-off costs (the bounds quadrature behind the
    # report is computed once per gain set and cached; imports; caches), which are not the loop.
    run_simulation(shortened(scenario, 4.0))

    # The ceiling is the same vehicle as the one flown (the scenario's payload, whose yaw ripple
    # the physics evaluates every step), hovering in flight with constant rotor commands.
    params = VehicleParams.mambo()
    payload_kg = scenario.payload_g_at(0.0) / 1000.0
    body = RigidBody(params, payload_kg=payload_kg)
    cmd = ((params.mass_kg + payload_kg) * params.gravity_m_s2 / 4.0,) * 4
    body.reset(z_m=-100.0, rotor_thrusts_n=cmd)  # in flight: a body resting on the ground skips the RK4
    n = 2000 if quick else 10000

    # Closed-loop runs and ceiling runs alternate, so that both see the same load on a shared
    # machine (their ratio is the figure that matters); the best of each is reported.
    runs = []
    body_runs = []
    for _ in range(2 if quick else 3):
        t0 = time.perf_counter()
        run_simulation(scenario)
        runs.append(duration / (time.perf_counter() - t0))
        t0 = time.perf_counter()
        for _ in range(n):
            body.step(0.001, cmd)
        body_runs.append(n * 0.001 / (time.perf_counter() - t0))
    sim_rtf = max(runs)
    ceiling = max(body_runs)
    return {
        "sim_rtf": sim_rtf,
        "sim_rtf_median": statistics.median(runs),
        "physics_rtf_ceiling": ceiling,
        "physics_step_us": 1e3 / ceiling,  # one 1 ms step takes 1 ms / ceiling: in us, 1e3 / ceiling
        "sim_over_ceiling_pct": 100.0 * sim_rtf / ceiling,
    }


def _run_core(quick: bool, *, env_changes: dict, pythonpath: str | None, campaign: bool) -> dict:
    """gcs/bench_core.py in a fresh interpreter (its own imports, JIT state and caches), in a
    scratch directory so that ``-m gcs`` finds the tree under test, not the current directory's."""
    import tempfile

    script = os.path.join(os.path.dirname(os.path.abspath(__file__)), "bench_core.py")
    env = dict(os.environ, **env_changes)
    if pythonpath is not None:
        env["PYTHONPATH"] = pythonpath
    argv = [a for a, on in (("--quick", quick), ("--campaign", campaign), ("--start", True)) if on]
    code = f"import runpy, sys; sys.argv = [{script!r}, *{argv!r}]; runpy.run_path({script!r}, run_name='__main__')"
    with tempfile.TemporaryDirectory(prefix="fxt-bench-core-") as cwd:
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=cwd,
                              timeout=3600)
    if proc.returncode != 0:
        raise RuntimeError(f"bench_core failed: {proc.stderr[-800:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def bench_core(quick: bool, baseline: str | None = None, campaign: bool | None = None) -> dict:
    """The compiled core beside a reference, in the same run (issue 14): physics step, cascade step,
    in-process real-time factor, batch vehicle-steps/s, fxt simulate's first and cached start and,
    unless quick, the paper campaign and robustness Monte Carlo. The reference (``_before``) is
    ``baseline`` (another fxt checkout, e.g. the pure-Python core before issue 14; campaign included)
    or else the same kernels interpreted (NUMBA_DISABLE_JIT=1; no campaign: it would take an hour)."""
    campaign = (not quick) if campaign is None else campaign
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    now = _run_core(quick, env_changes={}, pythonpath=root + os.pathsep + os.environ.get("PYTHONPATH", ""),
                    campaign=campaign)
    if baseline:
        before = _run_core(quick, env_changes={}, pythonpath=os.path.abspath(baseline), campaign=campaign)
        label = f"baseline {os.path.abspath(baseline)}"
    else:
        before = _run_core(quick, env_changes={"NUMBA_DISABLE_JIT": "1"}, pythonpath=root, campaign=False)
        label = "the same kernels interpreted (NUMBA_DISABLE_JIT=1)"
    out: dict = {"core_reference": label}
    for key, value in now.items():
        out[f"core_{key}"] = value
        if key in before:
            out[f"core_{key}_before"] = before[key]
    return out


def _bench_codec(quick: bool) -> dict:
    return bench_codec(quick)


def _bench_loop(quick: bool) -> dict:
    return bench_loop(quick)


def _bench_lockstep(quick: bool) -> dict:
    return bench_lockstep(quick)


def _bench_memory(quick: bool) -> dict:
    return bench_memory(quick)


def _bench_tui(quick: bool) -> dict:
    from gcs.tui.bench import bench_tui_loop

    return bench_tui_loop(quick)


BENCHES: dict[str, Callable[[bool], dict]] = {
    "cascade": bench_cascade,
    "sim": bench_sim,
    "codec": _bench_codec,
    "loop": _bench_loop,
    "lockstep": _bench_lockstep,
    "memory": _bench_memory,
    "tui": _bench_tui,
    "load": lambda quick: bench_load(quick),  # the CLI passes --load-flights / --load-hogs
    "core": lambda quick: bench_core(quick),  # the CLI passes --baseline
    "fleet": lambda quick: _bench_fleet(quick),  # issue 15; the CLI passes --fleet-vehicles
}
DEFAULT_BENCHES = ("cascade", "sim", "codec", "loop", "lockstep", "memory")  # tui, load, core, fleet: on request (--only)


def format_core(results: dict) -> list[str]:
    """The core figures side by side: now, the reference, and now/reference or reference/now
    (whichever is the speed-up: times shrink, rates grow)."""
    lines = [f"core: now beside {results.get('core_reference')}",
             f"  {'figure':32s} {'now':>12s} {'before':>12s} {'speed-up':>9s}"]
    for key, value in results.items():
        if not key.startswith("core_") or key.endswith("_before") or key == "core_reference":
            continue
        before = results.get(f"{key}_before")
        name = key[len("core_"):]
        timed = name.endswith(("_us", "_s", "_per_s")) or name.startswith("sim_rtf")  # counts get no speed-up
        if timed and isinstance(value, (int, float)) and isinstance(before, (int, float)) and value and before:
            rate = name.endswith("_per_s") or name.startswith("sim_rtf")
            speed = value / before if rate else before / value
            lines.append(f"  {name:32s} {value:12.3f} {before:12.3f} {speed:8.1f}x")
        elif isinstance(value, float) and not isinstance(before, (int, float)):
            lines.append(f"  {name:32s} {value:12.3f} {'-':>12s}")
        else:
            shown = "-" if before is None else (f"{before:g}" if isinstance(before, float) else before)
            lines.append(f"  {name:32s} {value if not isinstance(value, float) else f'{value:g}'!s:>12} {shown!s:>12}")
    return lines


def _bench_fleet(quick: bool, vehicles: int | None = None) -> dict:
    from gcs.bench_fleet import bench_fleet

    return bench_fleet(quick, vehicles)


def format_table(results: dict) -> str:
    lines = [f"{'figure':34s} value"]
    if "core_reference" in results:
        lines.extend(format_core(results))
    for key, value in results.items():
        if key.startswith("core_"):
            continue
        if key == "load_per_flight":
            lines.append(format_load_flights(value))
        elif key == "fleet_per_vehicle":
            from gcs.bench_fleet import format_fleet_rows

            lines.append(format_fleet_rows(value))
        elif isinstance(value, float):
            lines.append(f"{key:34s} {value:12.3f}")
        elif isinstance(value, dict):  # e.g. per-scenario figures
            inner = ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in value.items())
            lines.append(f"{key:34s} {inner}")
        else:
            lines.append(f"{key:34s} {value!s:>12}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------------------
# Load: real-time flights on a busy machine (issue 11). A benchmark: it reports, it never passes or fails.

LOAD_SCENARIOS = ("paper-30g", "step")  # alternating, flight 1 first
HOG_CODE = "while 1: pass"


def load_flight_record(index: int, scenario: str, returncode: int | None, stdout: str, stderr: str,
                       hogs: int = 0) -> dict:
    """One load flight's figures from its ``fxt fly --sim --json`` run: outcome (ok / crashed / diverged /
    failed from the JSON; "refused" when no JSON came: the flight never started; "timeout"), the abort reason
    (the last "error:" line on stderr), the altitude's max |error| (altitude.max_abs_m, m)."""
    summary = None
    try:
        summary = json.loads(stdout) if stdout.strip() else None
    except ValueError:
        summary = None
    errors = [line.split("error:", 1)[1].strip() for line in stderr.splitlines() if "error:" in line]
    if returncode is None:
        outcome = "timeout"
    elif isinstance(summary, dict):
        outcome = str(summary.get("outcome", "failed"))
    else:
        outcome = "refused"
    altitude = summary.get("altitude") if isinstance(summary, dict) else None
    excursion = altitude.get("max_abs_m") if isinstance(altitude, dict) else None
    step = _altitude_step_m(scenario)
    if step and isinstance(altitude, dict):
        # the error of a step scenario is the step itself by design: its excursion is the overshoot
        over = altitude.get("overshoot_pct")
        excursion = abs(step) * over / 100.0 if isinstance(over, (int, float)) else excursion
    return {"flight": index, "scenario": scenario, "hogs": hogs, "outcome": outcome, "exit": returncode,
            "reason": errors[-1] if errors and outcome != "ok" else "",
            "max_excursion_m": float(excursion) if isinstance(excursion, (int, float)) else None}


def _altitude_step_m(scenario: str) -> float | None:
    """The size (m) of the altitude step of a scenario whose altitude error is that step by design
    (its quality limits switch the altitude max off: ``step``), else None."""
    from gcs.flight.quality import limits_for

    try:
        sc = load_scenario(scenario)
    except ValueError:
        return None
    if limits_for(sc).altitude_max_m is not None:
        return None
    for e in sc.step_events:
        if e.axis == "h":
            return e.to_value - e.from_value
    return None


def aggregate_load(records: list[dict]) -> dict:
    """Totals of the loaded flights (hogs > 0): counts per kind, the largest altitude excursion (m) of any,
    and the load's own cost: the largest excursion beyond the idle baseline flight of the same scenario
    (hogs == 0, flown first in the same run; None without one). The step scenario's overshoot is ~60 mm
    by design, idle; the cost says what the load added to it."""
    loaded = [r for r in records if r.get("hogs", 1) > 0]
    excursions = [r["max_excursion_m"] for r in loaded if r["max_excursion_m"] is not None]
    idle = {r["scenario"]: r["max_excursion_m"] for r in records
            if r.get("hogs", 1) == 0 and r["outcome"] == "ok" and r["max_excursion_m"] is not None}
    costs = [r["max_excursion_m"] - idle[r["scenario"]] for r in loaded
             if r["max_excursion_m"] is not None and r["scenario"] in idle]
    return {
        "load_flights": len(loaded),
        "load_ok": sum(r["outcome"] == "ok" for r in loaded),
        "load_crashes": sum(r["outcome"] == "crashed" for r in loaded),
        "load_aborts": sum(r["outcome"] in ("failed", "diverged", "timeout") for r in loaded),
        "load_refused": sum(r["outcome"] == "refused" for r in loaded),
        "load_max_excursion_m": max(excursions) if excursions else None,
        "load_idle_excursion_m": idle or None,
        "load_cost_max_m": max(costs) if costs else None,
    }


def format_load_flights(records: list[dict]) -> str:
    """The per-flight table of the load benchmark (the idle baseline flights first, hogs 0)."""
    idle = {r["scenario"]: r["max_excursion_m"] for r in records
            if r.get("hogs", 1) == 0 and r["outcome"] == "ok" and r["max_excursion_m"] is not None}
    lines = [f"{'flight':>6s}  {'scenario':10s} {'hogs':>4s} {'outcome':9s} {'max exc. mm':>11s} {'vs idle mm':>10s}"
             "  abort reason   (a step scenario's excursion: its overshoot beyond the step)"]
    for r in records:
        exc = "-" if r["max_excursion_m"] is None else f"{r['max_excursion_m'] * 1e3:11.0f}"
        base = idle.get(r["scenario"])
        cost = ("-" if r["max_excursion_m"] is None or base is None or r.get("hogs", 1) == 0
                else f"{(r['max_excursion_m'] - base) * 1e3:+10.0f}")
        lines.append(f"{r['flight']:6d}  {r['scenario']:10s} {r.get('hogs', '?')!s:>4s} {r['outcome']:9s} {exc:>11s} "
                     f"{cost:>10s}  {r['reason'] or '-'}")
    return "\n".join(lines)


def _stop_group(proc: subprocess.Popen, grace_s: float) -> None:
    """End a process we started in its own session (and what it started), by its id: SIGTERM, then SIGKILL."""
    if proc.poll() is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(grace_s)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def _fly_load_flight(index: int, scenario: str, hogs: int) -> dict:
    """One real-time ``fxt fly --sim --json`` flight in its own session, bounded in time."""
    timeout_s = load_scenario(scenario).duration_s + 120.0
    proc = subprocess.Popen([sys.executable, "-m", "gcs", "fly", "--sim", "--scenario", scenario, "--json"],
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout_s)
        code: int | None = proc.returncode
    except subprocess.TimeoutExpired:
        _stop_group(proc, 30.0)
        out, err = proc.communicate()
        code = None
    finally:
        _stop_group(proc, 30.0)
    return load_flight_record(index, scenario, code, out, err, hogs=hogs)


def fly_under_load(flights: int, hogs: int, say: Callable[[str], None] | None = None,
                   baseline: bool = True) -> list[dict]:
    """Fly ``flights`` real-time ``fxt fly --sim --json`` flights one after the other (scenarios
    LOAD_SCENARIOS alternating) while ``hogs`` busy-loop processes run; with ``baseline``, first one idle
    flight of each scenario (hogs 0) to measure the load's cost against. The hogs are started here and
    ended here, by PID, whatever happens."""
    records = []
    index = 0
    if baseline and hogs > 0:
        for scenario in LOAD_SCENARIOS[:flights]:
            index += 1
            records.append(_fly_load_flight(index, scenario, 0))
            if say:
                say(f"idle baseline flight {index} ({scenario}): {records[-1]['outcome']}")
    hog_procs: list[subprocess.Popen] = []
    try:
        for _ in range(hogs):
            hog_procs.append(subprocess.Popen([sys.executable, "-c", HOG_CODE], stdin=subprocess.DEVNULL,
                                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        for i in range(flights):
            scenario = LOAD_SCENARIOS[i % len(LOAD_SCENARIOS)]
            index += 1
            records.append(_fly_load_flight(index, scenario, hogs))
            if say:
                r = records[-1]
                say(f"load flight {i + 1}/{flights} ({scenario}, {hogs} hogs): {r['outcome']}")
    finally:
        for hog in hog_procs:
            hog.kill()
            hog.wait()
    return records


def bench_load(quick: bool, flights: int | None = None, hogs: int = 3, baseline: bool = True) -> dict:
    """``--only load``: real-time flights with CPU hogs (after an idle baseline flight per scenario);
    per-flight records and totals."""
    n = flights if flights is not None else (2 if quick else 4)
    records = fly_under_load(n, hogs, say=lambda text: print(text, file=sys.stderr, flush=True), baseline=baseline)
    return {"load_per_flight": records, "load_hogs": hogs, **aggregate_load(records)}

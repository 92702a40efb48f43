"""The core's speed figures (issue 14), measured through public interfaces only, so that the very same
script times the compiled core, the same kernels interpreted (``NUMBA_DISABLE_JIT=1``) or another
checkout of fxt (``fxt bench --baseline DIR``: e.g. the pure-Python core before issue 14), in a
subprocess each: ``python gcs/bench_core.py [--quick] [--campaign]`` prints one JSON object.

Figures: physics step (us), cascade step (us), in-process closed-loop real-time factor (the compiled
closed loop, and beside it the per-period loop the MAVLink paths fly), vehicle-steps
per second in batch (the compiled batch kernel where it exists, else the scalar step's rate), and
optionally the paper campaign's wall time (tasks, and tasks with figures) and the robustness Monte
Carlo's runs per second. Benchmarks measure; they never decide a test's outcome.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time


def _best_per_call(fn, n: int, repeats: int) -> float:
    """Best over ``repeats`` of the mean time of ``n`` calls (us): the least disturbed on a shared machine."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def physics_figures(quick: bool) -> dict:
    import numpy as np

    from sim_vehicle import physics as P
    from sim_vehicle.params import VehicleParams

    params = VehicleParams.mambo()
    body = P.RigidBody(params, payload_kg=0.03)
    cmd = ((params.mass_kg + 0.03) * params.gravity_m_s2 / 4.0,) * 4
    body.reset(z_m=-100.0, rotor_thrusts_n=cmd)  # in flight: a resting body skips the RK4
    n = 2_000 if quick else 10_000
    out = {"physics_step_us": _best_per_call(lambda: body.step(0.001, cmd), n, 5)}
    if hasattr(P, "rigid_body_step_batch"):
        vehicles = 1024
        s = np.tile(body.state_array, (vehicles, 1))
        k = np.tile(body.constants_array, (vehicles, 1))
        P.set_step_constants(k[0], 0.001, params.motor_tau_s)
        k[:] = k[0]
        c = np.tile(np.asarray(cmd), (vehicles, 1))
        steps = 20 if quick else 100
        per_call = _best_per_call(lambda: P.rigid_body_step_batch(s, k, 0.001, c), steps, 3)
        out["batch_vehicle_steps_per_s"] = vehicles / per_call * 1e6
        out["batch_vehicles"] = vehicles
    else:  # no batch form: one vehicle after the other
        out["batch_vehicle_steps_per_s"] = 1e6 / out["physics_step_us"]
        out["batch_vehicles"] = 1
    return out


def cascade_figures(quick: bool) -> dict:
    from controllers.cascade import Cascade
    from controllers.types import AxisRef, Reference, StateEstimate

    cascade = Cascade()
    st = StateEstimate(z_m=-0.98, vz_m_s=0.01, roll_rad=0.01, pitch_rad=-0.02, yaw_rad=0.1, p_rad_s=0.01, r_rad_s=0.02)
    ref = Reference(h=AxisRef(1.0, 0.0, 0.0), yaw=AxisRef(0.1, 0.0, 0.0))
    return {"cascade_step_us": _best_per_call(lambda: cascade.step(st, ref, 0.005), 2_000 if quick else 10_000, 5)}


def sim_figures(quick: bool) -> dict:
    """``run_simulation`` of paper-30g as real-time factors (best of a few runs, after a warm-up:
    bounds quadrature cache, first calls, the JIT): ``sim_rtf`` the default loop (the compiled
    closed loop where the tree has one), and, where the tree has both, ``sim_rtf_stepped`` the
    per-period loop (ControlPeriod.tick + SimVehicle.step from Python, as the MAVLink paths),
    runs of the two alternating so that both see the same load."""
    import inspect

    from gcs.scenarios import load_scenario
    from gcs.simulate import run_simulation

    scenario = load_scenario("paper-30g")
    loops = {"sim_rtf": {}}
    if "loop" in inspect.signature(run_simulation).parameters:
        loops = {"sim_rtf": {"loop": "compiled"}, "sim_rtf_stepped": {"loop": "stepped"}}
    best = dict.fromkeys(loops, float("inf"))
    for kw in loops.values():
        run_simulation(scenario, **kw)  # warm-up
    for _ in range(3 if quick else 5):
        for name, kw in loops.items():
            t0 = time.perf_counter()
            run_simulation(scenario, **kw)
            best[name] = min(best[name], time.perf_counter() - t0)
    out = {name: scenario.duration_s / b for name, b in best.items()}
    if "sim_rtf_stepped" in out:
        out["sim_compiled_over_stepped"] = out["sim_rtf"] / out["sim_rtf_stepped"]
    return out


def _fxt(*argv: str, env: dict | None = None, timeout: float = 1800) -> tuple[float, str]:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "gcs", *argv], capture_output=True, text=True, env=env,
                          timeout=timeout)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"fxt {' '.join(argv)} exited {proc.returncode}: {proc.stderr[-500:]}")
    return wall, proc.stdout


def start_figures() -> dict:
    """``fxt simulate --scenario paper-30g`` wall time: with an empty JIT cache (first start: the
    kernels compile) and again with the cache it left (a cached start)."""
    with tempfile.TemporaryDirectory(prefix="fxt-bench-jit-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        first, _ = _fxt("simulate", "--scenario", "paper-30g", "--json", env=env)
        cached = min(_fxt("simulate", "--scenario", "paper-30g", "--json", env=env)[0] for _ in range(2))
    return {"simulate_first_start_s": first, "simulate_cached_start_s": cached}


def campaign_figures(quick: bool) -> dict:
    """The paper campaign's tasks (and with its figures), and the robustness Monte Carlo's rate."""
    out = {}
    with tempfile.TemporaryDirectory(prefix="fxt-bench-campaign-") as tmp:
        _, stdout = _fxt("campaign", "--preset", "smoke" if quick else "paper", "--out", os.path.join(tmp, "p"),
                         "--json", "--no-progress")
        rep = json.loads(stdout)
        out["campaign_preset"] = "smoke" if quick else "paper"
        out["campaign_tasks"] = rep["tasks"]
        out["campaign_tasks_wall_s"] = rep["tasks_wall_s"]
        out["campaign_figures_wall_s"] = rep["figures_wall_s"]
        out["campaign_wall_s"] = rep["wall_s"]
        n = 4 if quick else 10
        _, stdout = _fxt("campaign", "--preset", "robustness", "--monte-carlo", str(n), "--out",
                         os.path.join(tmp, "r"), "--json", "--no-progress", "--no-figures")
        rep = json.loads(stdout)
        out["robustness_tasks"] = rep["tasks"]
        out["robustness_runs_per_s"] = rep["tasks"] / rep["tasks_wall_s"]
    return out


def measure(quick: bool, campaign: bool, start: bool) -> dict:
    out = {}
    out.update(physics_figures(quick))
    out.update(cascade_figures(quick))
    out.update(sim_figures(quick))
    if start:
        out.update(start_figures())
    if campaign:
        out.update(campaign_figures(quick))
    return out


def main(argv: list[str]) -> int:
    quick = "--quick" in argv
    print(json.dumps(measure(quick, "--campaign" in argv, "--start" in argv)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

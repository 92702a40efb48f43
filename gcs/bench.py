"""``fxt bench``: speed measurements, side by side in one run (these VMs are noisy: compare ratios).

Benchmarks measure; they never decide a test's outcome. Each figure is printed in a table and, with
``--json``, as one JSON object.
"""

from __future__ import annotations

import math
import statistics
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
}
DEFAULT_BENCHES = ("cascade", "sim", "codec", "loop", "lockstep", "memory")  # tui: on request (--only tui)


def format_table(results: dict) -> str:
    lines = [f"{'figure':34s} value"]
    for key, value in results.items():
        if isinstance(value, float):
            lines.append(f"{key:34s} {value:12.3f}")
        else:
            lines.append(f"{key:34s} {value!s:>12}")
    return "\n".join(lines)

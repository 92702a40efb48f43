"""The one task function of a campaign: task spec -> metrics row (plus, optionally, the log).

``run_task(task)`` is pure: module-level, picklable arguments and result, no clocks, no files,
randomness only from the spec's seed. So the local process pool, a Dask cluster and a serial run
give identical rows for the same specs (tests/test_campaign.py checks it).

Row columns are flat and carry their units in their names, in the units the report prints (mm,
deg, s, N/s), so that report.md formats the very numbers that metrics.csv holds.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace

import numpy as np

from controllers import metrics as M
from controllers.cascade import CascadeGains
from controllers.fixed_time import FixedTimeGains
from controllers.pid import PidGains
from gcs.campaign.evidence import comparison_reaching
from gcs.campaign.presets import CONTROLLER_LABELS, FlightBatch, FlightTask, ReachingTask
from gcs.scenarios import load_scenario, scenario_from_dict
from gcs.simulate import SimulationSpec, run_simulations, simulate_spec
from sim_vehicle.params import NoiseConfig, SimConfig, VehicleParams

__all__ = ["TaskResult", "run_task", "run_batch", "resolve_scenario", "build_plant", "TRACE_COLUMNS",
           "FLIGHT_METRIC_COLUMNS"]

# Log columns returned with ``keep_trace`` (the figures' inputs).
TRACE_COLUMNS = (
    "t_s", "h_ref_m", "h_m", "e_h_m", "yaw_ref_rad", "yaw_rad", "e_yaw_rad", "x_ref_m", "x_m", "y_ref_m", "y_m",
    "e_x_m", "e_y_m", "roll_rad", "pitch_rad", "s_h", "thrust_n", "roll_sp_rad", "pitch_sp_rad", "yaw_rate_sp_rad_s",
    "torque_roll_nm", "torque_pitch_nm", "torque_yaw_nm", "thrust_saturated",
)

# Metric columns of a flight row (units in the names); None where undefined.
FLIGHT_METRIC_COLUMNS = (
    "alt_rms_mm", "alt_max_abs_mm", "alt_iae_m_s", "alt_ise_m2_s", "alt_itae_m_s2", "alt_settle_s",
    "alt_overshoot_pct", "alt_sse_mm", "alt_sag_mm", "alt_recovery_s",
    "yaw_rms_deg", "yaw_max_abs_deg", "yaw_iae_rad_s", "yaw_settle_s", "yaw_overshoot_pct", "yaw_sse_deg",
    "xy_rms_mm", "xy_max_mm",
    "thrust_tv_n_per_s", "torque_yaw_tv_mnm_per_s", "thrust_hf_power_frac", "thrust_hf_rms_mn", "thrust_chatter_hz",
    "thrust_effort_n2s", "thrust_sat_duty", "reaching_time_s",
    "t_star_s", "eq13_s", "polyakov_s", "bound_condition_ok", "rho_min", "d_sup", "yaw_t_star_s", "yaw_eq13_s",
)

CHATTER_MIN_HF_FRAC = 0.05  # below this fraction of power above 5 Hz there is no chattering to date
REACH_SETTLE_BAND_M = 0.02  # error settling band of the full-plant evidence (reported beside reaching)


@dataclass
class TaskResult:
    """What a worker sends back: the row (JSON-ready scalars) and, if asked, the log columns."""

    row: dict
    trace: dict | None = None


def _f(x) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _scaled(x, k: float) -> float | None:
    return None if x is None else _f(x * k)


# ---- scenario and plant ----------------------------------------------------------------------------


def _parsed(task: FlightTask):
    """A task's JSON scenario, parsed and checked."""
    return scenario_from_dict(json.loads(task.scenario), source=f"task {task.task_id}")


def resolve_scenario(task: FlightTask, load=load_scenario, parse=_parsed):
    """The Scenario a flight task flies: built-in (``load(name)``) or JSON (``parse(task)``), with
    the task's payload schedule and duration."""
    if task.scenario.lstrip().startswith("{"):
        sc = parse(task)
    else:
        sc = load(task.scenario)
    changes: dict = {}
    if task.payload_schedule is not None:
        changes["payload_schedule"] = tuple(task.payload_schedule)
    if task.duration_s is not None:
        d = float(task.duration_s)
        changes["duration_s"] = d
        # A shortened run drops the step events it never reaches and ends the others' windows at its end.
        events = tuple(replace(e, until_s=None) if e.until_s is not None and e.until_s >= d else e
                       for e in sc.step_events if e.t_s < d)
        if events != sc.step_events:
            changes["step_events"] = events
        if sc.payload_event_t_s is not None and sc.payload_event_t_s >= d:
            changes["payload_event_t_s"] = None
    if task.family == "paper":
        changes["name"] = f"paper-{task.payload_g:g}g"
    return replace(sc, **changes) if changes else sc


def build_plant(task: FlightTask):
    """(VehicleParams, SimConfig, NominalModel) of a task.

    The plant takes the perturbations; the controller's model stays the nominal 69 g Mambo and
    only learns the wire scales the vehicle publishes (its thrust and torque at 1.0), as a GCS
    reading the emulator's parameters would (DESIGN.md: the controller never reads the truth).
    """
    base = VehicleParams.mambo()
    p = task.plant_dict
    changes: dict = {}
    if "motor_tau_s" in p:
        changes["motor_tau_s"] = float(p["motor_tau_s"])
    if "max_thrust_x_hover" in p:
        changes["rotor_max_thrust_n"] = float(p["max_thrust_x_hover"]) * base.hover_thrust_n / 4.0
    if "jzz_scale" in p:
        changes["jzz_kg_m2"] = base.jzz_kg_m2 * float(p["jzz_scale"])
    if "torque_coeff_scale" in p:
        changes["torque_coeff_m"] = base.torque_coeff_m * float(p["torque_coeff_scale"])
    params = replace(base, **changes) if changes else base
    noise = NoiseConfig.scaled(task.noise_scale) if task.noise_scale > 0 else NoiseConfig()
    cfg: dict = {"seed": int(task.seed), "noise": noise}
    if "delay_samples" in p:
        cfg["sensor_delay_samples"] = int(round(p["delay_samples"]))
    config = SimConfig(**cfg)
    nominal = base.nominal()
    published = params.nominal()
    model = replace(
        nominal,
        max_thrust_n=published.max_thrust_n,
        max_torque_roll_nm=published.max_torque_roll_nm,
        max_torque_pitch_nm=published.max_torque_pitch_nm,
        max_torque_yaw_nm=published.max_torque_yaw_nm,
        yaw_torque_limit_nm=min(nominal.yaw_torque_limit_nm, 0.9 * published.max_torque_yaw_nm),
    )
    return params, config, model


def _gains(task: FlightTask):
    if task.pid_pole is None:
        return None
    p = float(task.pid_pole)
    return CascadeGains(altitude_pid=PidGains.from_poles(p, p, p))


def _spec(task: FlightTask, scenario) -> SimulationSpec:
    """The in-process flight of a task."""
    params, config, model = build_plant(task)
    return SimulationSpec.of(scenario, controller=task.controller, setpoint=task.setpoint, params=params,
                             config=config, model=model, gains=_gains(task))


def _fly(task: FlightTask, scenario):
    if task.transport == "mavlink":
        from gcs.flight import headless  # the MAVLink stack and the emulator's server: only for --mavlink

        return headless.fly_scenario(scenario, controller=task.controller, setpoint=task.setpoint, seed=task.seed,
                            lockstep=True)
    return simulate_spec(_spec(task, scenario))


# ---- rows ----------------------------------------------------------------------------------------


def _base_row(task) -> dict:
    row = {"task_id": task.task_id, "group": task.group}
    if isinstance(task, FlightTask):
        p = task.plant_dict
        row.update({
            "kind": "flight", "family": task.family, "controller": task.controller,
            "controller_label": CONTROLLER_LABELS[task.controller], "payload_g": float(task.payload_g),
            "setpoint": task.setpoint, "transport": task.transport, "seed": task.seed,
            "noise_scale": float(task.noise_scale),
            "motor_tau_ms": 1000.0 * float(p.get("motor_tau_s", 0.020)),
            "delay_samples": int(round(p.get("delay_samples", 1))),
            "max_thrust_x_hover": _f(p.get("max_thrust_x_hover", 4 * 0.3266 / (0.069 * 9.81))),
            "jzz_scale": float(p.get("jzz_scale", 1.0)),
            "torque_coeff_scale": float(p.get("torque_coeff_scale", 1.0)),
            "pid_pole": _f(task.pid_pole),
        })
    else:
        row.update({"kind": "reaching", "family": "comparison", "law": task.law, "switching": task.switching,
                    "payload_g": float(task.payload_g), "s0": float(task.s0)})
    for k, v in task.tags:
        row[k] = v
    return row


def _chatter(columns: dict, t0: float) -> dict:
    t = np.asarray(columns["t_s"], dtype=float)
    w = t >= t0
    thrust = np.asarray(columns["thrust_n"], dtype=float)[w]
    tw = t[w]
    frac, power = M.power_above_hz(tw, thrust, 5.0)
    freq = M.chattering_frequency_hz(tw, thrust, 2.0) if _f(frac) is not None and frac >= CHATTER_MIN_HF_FRAC else None
    return {
        "thrust_hf_rms_mn": _scaled(math.sqrt(power) if _f(power) is not None else None, 1000.0),
        "thrust_chatter_hz": _f(freq),
        "thrust_effort_n2s": _f(M.effort_l2(tw, thrust)),
    }


def _flight_metrics_row(result) -> dict:
    m = result.metrics
    alt, yaw, pos = m["altitude"], m["yaw"], m["position"]
    b = result.bounds or {}
    by = b.get("yaw") or {}
    row = {
        "outcome": result.outcome,
        "alt_rms_mm": _scaled(alt["rms_m"], 1000.0), "alt_max_abs_mm": _scaled(alt["max_abs_m"], 1000.0),
        "alt_iae_m_s": _f(alt["iae"]), "alt_ise_m2_s": _f(alt["ise"]), "alt_itae_m_s2": _f(alt["itae"]),
        "alt_settle_s": _f(alt["settle_s"]), "alt_overshoot_pct": _f(alt["overshoot_pct"]),
        "alt_sse_mm": _scaled(alt["sse_m"], 1000.0), "alt_sag_mm": _scaled(alt["sag_m"], 1000.0),
        "alt_recovery_s": _f(alt["recovery_s"]),
        "yaw_rms_deg": _f(yaw["rms_deg"]), "yaw_max_abs_deg": _f(yaw["max_abs_deg"]), "yaw_iae_rad_s": _f(yaw["iae"]),
        "yaw_settle_s": _f(yaw["settle_s"]), "yaw_overshoot_pct": _f(yaw["overshoot_pct"]),
        "yaw_sse_deg": _f(yaw["sse_deg"]),
        "xy_rms_mm": _scaled(pos["xy_rms_m"], 1000.0), "xy_max_mm": _scaled(pos["xy_max_m"], 1000.0),
        "thrust_tv_n_per_s": _f(m["thrust_tv_n_per_s"]),
        "torque_yaw_tv_mnm_per_s": _scaled(m["torque_yaw_tv_nm_per_s"], 1000.0),
        "thrust_hf_power_frac": _f(m["thrust_hf_power_frac"]), "thrust_sat_duty": _f(m["thrust_saturation_duty"]),
        "reaching_time_s": _f(m["reaching_time_s"]),
        "t_star_s": _f(b.get("t_star_s")), "eq13_s": _f(b.get("eq13_s")), "polyakov_s": _f(b.get("polyakov_s")),
        "bound_condition_ok": b.get("condition_ok"), "rho_min": _f(b.get("rho_min")), "d_sup": _f(b.get("d_sup")),
        "yaw_t_star_s": _f(by.get("t_star_s")), "yaw_eq13_s": _f(by.get("eq13_s")),
    }
    row.update(_chatter(result.columns, float(m["metrics_from_s"])) if len(result.columns["t_s"]) >= 8 else
               {"thrust_hf_rms_mn": None, "thrust_chatter_hz": None, "thrust_effort_n2s": None})
    return row


# The metric that must exist for a noise-free run to count as a success, per scenario family.
_HEADLINE = {"step": "alt_settle_s", "c2-step": "alt_settle_s", "yaw-step": "yaw_settle_s",
             "payload-attach": "alt_recovery_s", "payload-drop": "alt_recovery_s", "paper": "alt_settle_s"}
SSE_LIMIT_MM = 5.0  # |mean altitude error over the last 2 s| beyond this: did not converge
SSE_LIMIT_DEG = 1.0  # the same for yaw


def _failure(row: dict) -> tuple[bool, str]:
    """failed = crashed or diverged; or the mean error over the last 2 s beyond 5 mm / 1 deg (did
    not converge: robust to sensor noise); or, without noise, the family's headline metric
    undefined (not settled/recovered by the end). With noise, settling and recovery are measured
    on the noisy measured altitude, whose excursions cross a 1 cm band: undefined there is not a
    failure."""
    if row["outcome"] != "ok":
        return True, row["outcome"]
    sse, sse_yaw = row.get("alt_sse_mm"), row.get("yaw_sse_deg")
    if sse is not None and abs(sse) > SSE_LIMIT_MM:
        return True, f"did not converge: mean altitude error over the last 2 s {sse:.1f} mm"
    if sse_yaw is not None and abs(sse_yaw) > SSE_LIMIT_DEG:
        return True, f"did not converge: mean yaw error over the last 2 s {sse_yaw:.2f} deg"
    key = _HEADLINE.get(row["family"])
    if key is not None and row.get(key) is None and not row.get("noise_scale"):
        return True, f"{key} undefined (not settled by the end)"
    return False, ""


def _reach_on_plant(result, scenario, row: dict) -> dict:
    """Full-plant evidence: s0 at the step, first arrival (|s| <= eps, or a zero crossing for the
    literal sgn), thrust saturation before arrival, and the separate error settling time."""
    cols = result.columns
    t = np.asarray(cols["t_s"], dtype=float)
    s = np.asarray(cols["s_h"], dtype=float)
    sat = np.asarray(cols["thrust_saturated"], dtype=float)
    ev = scenario.step_event("h")
    out = {"reach_s0": None, "reach_s": None, "reach_target": None, "reach_sat_duty": None, "reach_saturated": None,
           "reach_err_settle_s": None}
    idx0 = np.flatnonzero(t >= ev.t_s - 1e-9)
    if idx0.size == 0:
        return out
    i0 = int(idx0[0])
    s0 = float(s[i0])
    eps = FixedTimeGains.altitude_default().epsilon
    sgn = row["controller"] == "fxt-sgn"
    out["reach_s0"] = s0
    out["reach_target"] = "zero crossing" if sgn else f"|s| <= {eps:g}"
    if sgn:
        hit = np.flatnonzero(s[i0:] * math.copysign(1.0, s0) <= 0.0)
    else:
        hit = np.flatnonzero(np.abs(s[i0:]) <= eps)
    if hit.size:
        j = i0 + int(hit[0])
        out["reach_s"] = float(t[j] - t[i0])
        out["reach_sat_duty"] = float(np.mean(sat[i0:j + 1] != 0)) if j > i0 else 0.0
        out["reach_saturated"] = bool(np.any(sat[i0:j + 1] != 0))
    h = np.asarray(cols["h_m"], dtype=float)
    out["reach_err_settle_s"] = _f(M.settling_time(t, h, ev.to_value, REACH_SETTLE_BAND_M, ev.t_s))
    return out


def run_flight(task: FlightTask) -> TaskResult:
    scenario = resolve_scenario(task)
    return flight_result(task, scenario, _fly(task, scenario))


def flight_result(task: FlightTask, scenario, result, extra: dict | None = None) -> TaskResult:
    """A flown task's row (metrics, failure, the reach-step figures; ``extra`` columns appended)
    and its trace when the task keeps one: one flight or one vehicle of a fleet flight alike."""
    row = _base_row(task)
    row.update(_flight_metrics_row(result))
    if task.controller == "pid":
        # PID tuned has no sliding surface: its logged s_h is a reparametrisation of the PID state
        # (e' + (kp/kd) e + (ki/kd) I), so a "reaching time" of it compares nothing.
        row["reaching_time_s"] = None
    row["failed"], row["failure_reason"] = _failure(row)
    if task.family == "reach-step":
        row.update(_reach_on_plant(result, scenario, row))
    if extra:
        row.update(extra)
    trace = None
    if task.keep_trace:
        trace = {k: np.asarray(result.columns[k], dtype=float).copy() for k in TRACE_COLUMNS if k in result.columns}
    return TaskResult(row=row, trace=trace)


def run_reaching(task: ReachingTask) -> TaskResult:
    row = _base_row(task)
    row.update(comparison_reaching(task.law, task.switching, task.s0, payload_g=task.payload_g, ts_s=task.ts_s,
                                   tau_s=task.tau_s, t_max_s=task.t_max_s))
    row["outcome"] = "ok"
    row["failed"], row["failure_reason"] = False, ""
    return TaskResult(row=row)


def run_batch(batch: FlightBatch) -> list[TaskResult]:
    """The rows of a batch's tasks, each the row ``run_task`` gives it alone: the scenarios are
    loaded once per batch and the flights flown by ``run_simulations`` (one compiled call for all
    that share a control grid). A task that fails gets its error row as alone; if the batch's
    flight itself raises, every task is run alone."""
    loaded: dict = {}

    def load(name: str):
        if name not in loaded:
            loaded[name] = load_scenario(name)
        return loaded[name]

    def parse(task: FlightTask):  # a JSON scenario: parsed and checked once per text
        if task.scenario not in loaded:
            loaded[task.scenario] = _parsed(task)
        return replace(loaded[task.scenario], source=f"task {task.task_id}")

    prepared: dict[int, tuple] = {}
    results: list[TaskResult | None] = [None] * len(batch.tasks)
    for i, task in enumerate(batch.tasks):
        try:
            scenario = resolve_scenario(task, load, parse)
            prepared[i] = (scenario, _spec(task, scenario))
        except Exception:  # noqa: BLE001 - run alone below: it reports its own error row
            results[i] = run_task(task)
    index = sorted(prepared)
    try:
        flown = run_simulations([prepared[i][1] for i in index])
    except Exception:  # noqa: BLE001 - alone, each task reports its own error (or row)
        flown = [None] * len(index)
    for i, result in zip(index, flown):
        task = batch.tasks[i]
        try:
            results[i] = run_task(task) if result is None else flight_result(task, prepared[i][0], result)
        except Exception:  # noqa: BLE001
            results[i] = run_task(task)
    return results  # type: ignore[return-value]


def run_task(task) -> TaskResult | list[TaskResult]:
    """Run one task spec (FlightTask or ReachingTask) and return its row (and trace if asked);
    a FlightBatch gives its tasks' rows, in order (:func:`run_batch`).

    An exception inside a flight becomes a row with outcome "error" and the message, so one bad
    task does not lose a whole campaign; the CLI reports such rows and exits 1.
    """
    if isinstance(task, FlightBatch):
        return run_batch(task)
    try:
        if isinstance(task, FlightTask):
            return run_flight(task)
        if isinstance(task, ReachingTask):
            return run_reaching(task)
        raise TypeError(f"not a campaign task: {type(task).__name__}")
    except Exception as exc:  # noqa: BLE001 - reported in the row, counted by the CLI
        row = _base_row(task) if isinstance(task, (FlightTask, ReachingTask)) else {"task_id": repr(task)}
        row.update({"outcome": "error", "failed": True, "failure_reason": f"{type(exc).__name__}: {exc}"})
        return TaskResult(row=row)

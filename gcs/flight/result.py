"""What a flight reports: :class:`SimulationResult` (log columns, metrics, bounds, outcome: the JSON
of ``fxt simulate`` and ``fxt fly``), and its construction from a flown :class:`FlightCore`."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from controllers.model import NominalModel
from gcs.control_log import ControlLog, finite_or_none
from gcs.flight.core import FlightCore
from gcs.flight_metrics import compute_flight_metrics
from gcs.flight.quality import flight_verdict
from gcs.flight.summary import bounds_summary
from gcs.scenarios import Scenario
from link.streamer import SetpointStreamer


@dataclass
class SimulationResult:
    """One flight: its scenario, controller, setpoint mode, outcome, log columns, metrics and bounds."""

    scenario: Scenario
    controller: str
    setpoint_mode: str
    outcome: str  # how the flight ended: "ok" (completed), "crashed", "diverged" or "failed"
    columns: dict[str, np.ndarray]
    metrics: dict
    bounds: dict
    extra: dict = field(default_factory=dict)

    @property
    def verdict(self):
        """The flight's quality verdict (gcs.flight.quality): ok / degraded / failed with reasons."""
        return flight_verdict(self.metrics, self.scenario, None if self.outcome == "ok" else self.outcome)

    def summary(self) -> dict:
        """The JSON object of ``fxt simulate --json`` (and the core of ``fxt fly --json``): ``outcome``
        is the verdict (ok / degraded / failed), ``reasons`` why, ``failure`` how an incomplete flight
        ended (crashed, diverged, failed) or None."""
        verdict = self.verdict
        out = {
            "scenario": self.scenario.name,
            "controller": self.controller,
            "setpoint": self.setpoint_mode,
            "payload_g": self.scenario.payload_g_at(0.0),
            "payload_schedule": [[t, g] for t, g in self.scenario.payload_schedule],
            "duration_s": self.scenario.duration_s,
            **self.metrics,
            "bounds": self.bounds,
            "outcome": verdict.outcome,
            "reasons": list(verdict.reasons),
            "failure": None if self.outcome == "ok" else self.outcome,
        }
        out.update(self.extra)
        return out


@dataclass
class FlightOutcome:
    """What ``fxt fly`` reports: the result, its exit status, why it failed, the vehicle's STATUSTEXTs."""

    result: SimulationResult
    exit_code: int
    reason: str = ""
    events: list[str] = field(default_factory=list)


def result_from_core(core: FlightCore, scenario: Scenario, model: NominalModel, session, wall_s: float,
                     exit_code: int, reason: str) -> SimulationResult:
    """The result of a flight flown by ``core`` (metrics over the part flown when it failed)."""
    run = core.run or core.last_run
    if run is not None:
        run.log.close()
        columns = run.log.columns()
        flown_s = run.flown_s
        diverged = run.diverged
    else:
        columns = ControlLog().columns()
        flown_s = 0.0
        diverged = False
    flown = flown_part(scenario, flown_s) if exit_code else scenario
    metrics = compute_flight_metrics(columns, flown)
    # the hand-over to the vehicle's own LAND (judged: PX4 starts it from the measured acceleration)
    metrics["landing"] = {"climb_m": core.land_climb_m, "descent_m_s": core.land_descent_m_s}
    # the vehicle's estimate against its own velocity and our thrust (gcs.flight.estimate_check)
    metrics["estimate"] = {**core.estimate_check.summary(), "scenario_max_jump_m": core.scenario_jump_m,
                           "scenario_max_jump_h_m": core.scenario_jump_h_m}
    # the take-off climb before an air-start scenario (its metrics begin after it)
    peak, target = core.takeoff_peak_m, core.takeoff_target_m
    metrics["takeoff"] = {"target_m": target, "peak_m": peak,
                          "overshoot_m": None if peak is None or target is None else max(0.0, peak - target)}
    if core.crashed:
        outcome = "crashed"
    elif diverged:
        outcome = "diverged"
    elif exit_code:
        outcome = "failed"
    else:
        outcome = "ok"
    driver = core.driver
    st = driver.stats()
    if isinstance(driver, SetpointStreamer):
        # the driver's own run time: it starts before the flight (proof-of-life setpoints)
        loop = {"mode": "realtime", "rate_hz": st.periods / st.run_s if st.run_s > 0 else None,
                "stalls": st.stalls, "max_stall_ms": st.max_stall_ms,
                "period_p50_ms": finite_or_none(st.period_err_p50_ms), "period_p95_ms": finite_or_none(st.period_err_p95_ms),
                "period_p99_ms": finite_or_none(st.period_err_p99_ms), "period_max_ms": finite_or_none(st.period_err_max_ms),
                "missed": st.missed, "periods": st.periods}
    else:
        loop = {"mode": "lockstep", "rate_hz": st.periods / wall_s if wall_s > 0 else None,
                "period_p50_ms": None, "period_p99_ms": None, "missed": st.skipped_samples, "periods": st.periods}
    ls = session.stats
    extra = {
        "loop": loop,
        "link": {"tx": ls.tx_msgs, "rx": ls.rx_msgs, "lost": ls.lost, "bad": ls.bad_frames,
                 "loss_pct": ls.loss_pct(), "refused_setpoints": session.refused_setpoints,
                 "signing": session.endpoint.signing_enabled,
                 "signing_rejected": ls.signing_rejected, "unsigned_rejected": ls.unsigned_rejected,
                 "invalid_samples": session.state.invalid_samples},
        "flown_s": flown_s,
    }
    if reason:
        extra["error"] = reason
    kind = core.cascade.kind
    return SimulationResult(
        scenario=scenario, controller=kind.value, setpoint_mode=core.mode.value, outcome=outcome,
        columns=columns, metrics=metrics, bounds=bounds_summary(kind, core.cascade.gains, model, scenario),
        extra=extra,
    )


def flown_part(scenario: Scenario, flown_s: float) -> Scenario:
    """The scenario cut to what an interrupted flight flew (possibly nothing: still in the climb),
    without the step and payload events it never reached."""
    duration = max(flown_s, scenario.metrics_from_s + 1e-3)
    events = tuple(e for e in scenario.step_events if e.t_s < duration)
    events = tuple(dataclasses.replace(e, until_s=None) if e.until_s is not None and e.until_s > duration else e
                   for e in events)
    payload_t = scenario.payload_event_t_s
    return dataclasses.replace(scenario, duration_s=duration, step_events=events,
                               payload_event_t_s=payload_t if payload_t is not None and payload_t < duration else None)

"""``fxt simulate``: the in-process closed loop (controllers + emulator physics, no sockets).

Same cascade (``gcs.offboard.OffboardController``), same vehicle (``sim_vehicle.SimVehicle``) and
same metrics (``gcs.flight_metrics``) as the MAVLink path; only the transport is missing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from controllers.cascade import ControllerKind
from controllers.types import Setpoint, SetpointMode
from gcs.control_log import ControlLog
from gcs.flight_metrics import compute_flight_metrics
from gcs.offboard import OffboardController
from gcs.report import bounds_summary
from gcs.scenarios import Scenario
from sim_vehicle.params import SimConfig, VehicleParams
from sim_vehicle.vehicle import SimVehicle


@dataclass
class SimulationResult:
    scenario: Scenario
    controller: str
    setpoint_mode: str
    outcome: str  # "ok", "crashed" or "diverged"
    columns: dict[str, np.ndarray]
    metrics: dict
    bounds: dict
    extra: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """The JSON object of ``fxt simulate --json`` (and the core of ``fxt fly --json``)."""
        out = {
            "scenario": self.scenario.name,
            "controller": self.controller,
            "setpoint": self.setpoint_mode,
            "payload_g": self.scenario.payload_g_at(0.0),
            "payload_schedule": [[t, g] for t, g in self.scenario.payload_schedule],
            "duration_s": self.scenario.duration_s,
            **self.metrics,
            "bounds": self.bounds,
            "outcome": self.outcome,
        }
        out.update(self.extra)
        return out


def apply_setpoint(vehicle: SimVehicle, sp: Setpoint) -> None:
    """Hand a cascade setpoint to the emulated vehicle as the MAVLink server would after decoding."""
    if sp.mode is SetpointMode.ATTITUDE:
        vehicle.set_attitude_target(sp.roll_rad, sp.pitch_rad, sp.yaw_rad, sp.thrust_norm, sp.yaw_rate_rad_s)
    else:
        vehicle.set_torque_target(sp.torque_roll_norm, sp.torque_pitch_norm, sp.torque_yaw_norm, sp.thrust_norm)


def make_vehicle(scenario: Scenario, params: VehicleParams, config: SimConfig) -> SimVehicle:
    """The emulated vehicle at the scenario's start: on the ground, or hovering at the first reference."""
    vehicle = SimVehicle(params, config, payload_kg=scenario.payload_g_at(0.0) / 1000.0)
    if scenario.start == "air":
        ref0 = scenario.references.sample(0.0)
        # Rotors start at the thrust the controller believes hovers (nominal mass): the payload is
        # unknown to it, so an airborne start with payload begins with a sag, as in control-spec §4.
        vehicle.place_in_air(ref0.x.pos, ref0.y.pos, ref0.h.pos, ref0.yaw.pos,
                             rotor_thrust_total_n=params.nominal().hover_thrust_n)
    vehicle.armed = True
    return vehicle


def run_simulation(
    scenario: Scenario,
    *,
    controller: ControllerKind | str = ControllerKind.FXT,
    setpoint: SetpointMode | str = SetpointMode.ATTITUDE,
    params: VehicleParams | None = None,
    config: SimConfig | None = None,
    csv_path: str | None = None,
    rate_hz: float | None = None,
) -> SimulationResult:
    """Fly ``scenario`` in process and return its log, metrics, bounds and outcome."""
    params = params or VehicleParams.mambo()
    config = config or SimConfig()
    if rate_hz is not None and rate_hz != config.control_rate_hz:
        config = replace(config, control_rate_hz=rate_hz)
    kind = ControllerKind(controller)
    log = ControlLog(csv_path)
    ctl = OffboardController(
        scenario, model=params.nominal(), kind=kind, mode=setpoint,
        rate_hz=config.control_rate_hz, log=log,
    )
    vehicle = make_vehicle(scenario, params, config)
    dt = 1.0 / config.control_rate_hz
    n_periods = int(round(scenario.duration_s / dt))
    schedule = list(scenario.payload_schedule)
    next_event = 1 if schedule and schedule[0][0] <= 0.0 else 0
    outcome = "ok"
    # bound methods hoisted out of the loop (it runs at the control rate)
    tick, measure, step, body = ctl.tick, vehicle.measure, vehicle.step, vehicle.body
    n_events = len(schedule)
    try:
        for k in range(n_periods):
            t = k * dt
            while next_event < n_events and schedule[next_event][0] <= t + 1e-9:
                grams = schedule[next_event][1]
                vehicle.payload_kg = grams / 1000.0
                ctl.payload_g = grams
                next_event += 1
            sp = tick(t, measure())
            apply_setpoint(vehicle, sp)
            step(dt)
            if body.crashed:  # = vehicle.crashed
                outcome = "crashed"
                break
            if ctl.diverged:
                outcome = "diverged"
                break
    finally:
        log.close()
    columns = log.columns()
    metrics = compute_flight_metrics(columns, scenario)
    return SimulationResult(
        scenario=scenario,
        controller=kind.value,
        setpoint_mode=SetpointMode(setpoint).value,
        outcome=outcome,
        columns=columns,
        metrics=metrics,
        bounds=bounds_summary(kind, ctl.cascade.gains, params.nominal(), scenario),
    )


def default_config(seed: int = 0, noise_scale: float = 0.0) -> SimConfig:
    """The emulator configuration used by ``fxt simulate`` (noise scaled from the defaults)."""
    if not (math.isfinite(noise_scale) and noise_scale >= 0.0):
        raise ValueError(f"noise scale must be >= 0, got {noise_scale!r}")
    return SimConfig(seed=seed)

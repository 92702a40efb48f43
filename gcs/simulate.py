"""``fxt simulate``: the in-process closed loop (controllers + emulator physics, no sockets).

Same control period (:class:`gcs.flight.period.ControlPeriod`), same vehicle
(``sim_vehicle.SimVehicle``) and same metrics (``gcs.flight_metrics``) as the MAVLink path; only
the transport is missing. The campaign runs its flights through :func:`run_simulation` too.

Two loops fly it, with the same results (tests/test_closed_loop.py): ``loop="compiled"`` (the
default) runs every period inside one compiled call (:mod:`gcs.flight.closed_loop`, on the same
kernels); ``loop="stepped"`` steps ``period.tick`` and ``vehicle.step`` from Python once per
period, as the MAVLink paths do. Where the compiled loop does not apply (see
:mod:`gcs.flight.closed_loop`) the stepped one flies.
"""

from __future__ import annotations

from dataclasses import replace

from controllers.cascade import CascadeGains, ControllerKind
from controllers.model import NominalModel
from controllers.types import Setpoint, SetpointMode
from gcs.control_log import ControlLog, write_csv
from gcs.flight.closed_loop import fly_compiled
from gcs.flight.payload import PayloadCursor
from gcs.flight.period import ControlPeriod
from gcs.flight.result import SimulationResult
from gcs.flight_metrics import compute_flight_metrics
from gcs.flight.summary import bounds_summary
from gcs.scenarios import Scenario
from sim_vehicle.params import SimConfig, VehicleParams
from sim_vehicle.vehicle import SimVehicle

__all__ = ["run_simulation", "SimulationResult", "apply_setpoint", "make_vehicle"]


def apply_setpoint(vehicle: SimVehicle, sp: Setpoint) -> None:
    """Hand a cascade setpoint to the emulated vehicle as the MAVLink server would after decoding."""
    if sp.mode is SetpointMode.ATTITUDE:
        vehicle.set_attitude_target(sp.roll_rad, sp.pitch_rad, sp.yaw_rad, sp.thrust_norm, sp.yaw_rate_rad_s)
    else:
        vehicle.set_torque_target(sp.torque_roll_norm, sp.torque_pitch_norm, sp.torque_yaw_norm, sp.thrust_norm)


def make_vehicle(scenario: Scenario, params: VehicleParams, config: SimConfig,
                 model: NominalModel | None = None) -> SimVehicle:
    """The emulated vehicle at the scenario's start: on the ground, or hovering at the first reference."""
    model = model if model is not None else params.nominal()
    vehicle = SimVehicle(params, config, payload_kg=scenario.payload_g_at(0.0) / 1000.0)
    if scenario.start == "air":
        ref0 = scenario.references.sample(0.0)
        # Rotors start at the thrust the controller believes hovers (its nominal model): the payload
        # is unknown to it, so an airborne start with payload begins with a sag, as in control-spec §4.
        vehicle.place_in_air(ref0.x.pos, ref0.y.pos, ref0.h.pos, ref0.yaw.pos,
                             rotor_thrust_total_n=min(model.hover_thrust_n, params.max_thrust_n))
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
    model: NominalModel | None = None,
    gains: CascadeGains | None = None,
    loop: str = "compiled",
) -> SimulationResult:
    """Fly ``scenario`` in process and return its log, metrics, bounds and outcome.

    ``model``: the controller's nominal model (default ``params.nominal()``; the robustness
    campaign gives the nominal Mambo on a perturbed plant); ``gains``: the cascade's gains
    (default: the tuned ones); ``loop``: "compiled" (one kernel call; the stepped loop where it
    does not apply) or "stepped" (one Python iteration per control period)."""
    if loop not in ("compiled", "stepped"):
        raise ValueError(f"loop must be 'compiled' or 'stepped', got {loop!r}")
    params = params or VehicleParams.mambo()
    config = config or SimConfig()
    if rate_hz is not None and rate_hz != config.control_rate_hz:
        config = replace(config, control_rate_hz=rate_hz)
    model = model if model is not None else params.nominal()
    kind = ControllerKind(controller)
    dt = 1.0 / config.control_rate_hz

    def build(log: ControlLog) -> tuple[ControlPeriod, SimVehicle]:
        period = ControlPeriod.with_cascade(scenario, model=model, kind=kind, mode=setpoint, gains=gains,
                                            rate_hz=config.control_rate_hz, log=log)
        return period, make_vehicle(scenario, params, config, model)

    flown = None
    if loop == "compiled":
        period, vehicle = build(ControlLog())
        flown = fly_compiled(period, vehicle, scenario.payload_schedule, _periods(scenario, dt), dt)
    if flown is not None:
        outcome, columns = flown.outcome, flown.columns
        if csv_path is not None:
            write_csv(csv_path, columns)
    else:  # fresh objects: a compiled attempt that stopped has used its own up
        log = ControlLog(csv_path)
        period, vehicle = build(log)
        try:
            outcome = _fly(period, vehicle, scenario, dt)
        finally:
            log.close()
        columns = log.columns()
    return SimulationResult(
        scenario=scenario,
        controller=kind.value,
        setpoint_mode=SetpointMode(setpoint).value,
        outcome=outcome,
        columns=columns,
        metrics=compute_flight_metrics(columns, scenario),
        bounds=bounds_summary(kind, period.cascade.gains, model, scenario),
    )


def _periods(scenario: Scenario, dt: float) -> int:
    """How many control periods of ``dt`` s the scenario lasts."""
    return int(round(scenario.duration_s / dt))


def _fly(period: ControlPeriod, vehicle: SimVehicle, scenario: Scenario, dt: float) -> str:
    """The stepped loop: one control period and one vehicle step of ``dt`` s at a time; the outcome."""
    payload = PayloadCursor(scenario.payload_schedule, after_s=0.0)
    # bound methods hoisted out of the loop (it runs at the control rate)
    tick, measure, step, body, due = period.tick, vehicle.measure, vehicle.step, vehicle.body, payload.due
    for k in range(_periods(scenario, dt)):
        t = k * dt
        grams = due(t)
        if grams is not None:
            vehicle.payload_kg = grams / 1000.0
            period.payload_g = grams
        apply_setpoint(vehicle, tick(t, measure()))
        step(dt)
        if body.crashed:  # = vehicle.crashed
            return "crashed"
        if period.diverged:
            return "diverged"
    return "ok"

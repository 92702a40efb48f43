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

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

from controllers.cascade import CascadeGains, ControllerKind
from controllers.model import NominalModel
from controllers.types import Setpoint, SetpointMode
from gcs.control_log import ControlLog, write_csv
from gcs.flight.closed_loop import fly_compiled, fly_compiled_batch
from gcs.flight.payload import PayloadCursor
from gcs.flight.period import ControlPeriod
from gcs.flight.result import SimulationResult
from gcs.flight_metrics import compute_flight_metrics
from gcs.flight.summary import bounds_summary
from gcs.scenarios import Scenario
from sim_vehicle.params import SimConfig, VehicleParams
from sim_vehicle.vehicle import SimVehicle

__all__ = ["run_simulation", "run_simulations", "simulate_spec", "SimulationSpec", "SimulationResult", "apply_setpoint",
           "make_vehicle"]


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


@dataclass(frozen=True)
class SimulationSpec:
    """One in-process flight, as :func:`run_simulation`'s arguments (see there), with the
    defaults filled in: the unit :func:`run_simulations` flies in batches."""

    scenario: Scenario
    controller: ControllerKind = ControllerKind.FXT
    setpoint: SetpointMode = SetpointMode.ATTITUDE
    params: VehicleParams = field(default_factory=VehicleParams.mambo)
    config: SimConfig = field(default_factory=SimConfig)
    model: NominalModel | None = None  # None: params.nominal()
    gains: CascadeGains | None = None

    @classmethod
    def of(cls, scenario: Scenario, *, controller: ControllerKind | str = ControllerKind.FXT,
           setpoint: SetpointMode | str = SetpointMode.ATTITUDE, params: VehicleParams | None = None,
           config: SimConfig | None = None, rate_hz: float | None = None, model: NominalModel | None = None,
           gains: CascadeGains | None = None) -> "SimulationSpec":
        """From run_simulation's keyword arguments (``rate_hz`` overrides the config's control rate)."""
        params = params or VehicleParams.mambo()
        config = config or SimConfig()
        if rate_hz is not None and rate_hz != config.control_rate_hz:
            config = replace(config, control_rate_hz=rate_hz)
        return cls(scenario, ControllerKind(controller), SetpointMode(setpoint), params, config,
                   model if model is not None else params.nominal(), gains)

    @property
    def dt(self) -> float:
        """The control period (s)."""
        return 1.0 / self.config.control_rate_hz

    @property
    def periods(self) -> int:
        """How many control periods the scenario lasts."""
        return _periods(self.scenario, self.dt)

    def build(self, log: ControlLog) -> tuple[ControlPeriod, SimVehicle]:
        """A fresh control period (with its cascade) and vehicle at the scenario's start."""
        period = ControlPeriod.with_cascade(self.scenario, model=self.model, kind=self.controller,
                                            mode=self.setpoint, gains=self.gains,
                                            rate_hz=self.config.control_rate_hz, log=log)
        return period, make_vehicle(self.scenario, self.params, self.config, self.model)

    def result(self, outcome: str, columns: dict) -> SimulationResult:
        """The flight's result from its outcome and log columns."""
        return SimulationResult(
            scenario=self.scenario,
            controller=self.controller.value,
            setpoint_mode=self.setpoint.value,
            outcome=outcome,
            columns=columns,
            metrics=compute_flight_metrics(columns, self.scenario),
            bounds=bounds_summary(self.controller, self.gains or CascadeGains(), self.model, self.scenario),
        )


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
    spec = SimulationSpec.of(scenario, controller=controller, setpoint=setpoint, params=params, config=config,
                             rate_hz=rate_hz, model=model, gains=gains)
    return simulate_spec(spec, csv_path=csv_path, loop=loop)


def simulate_spec(spec: SimulationSpec, *, csv_path: str | None = None, loop: str = "compiled") -> SimulationResult:
    """:func:`run_simulation` of a :class:`SimulationSpec`."""
    if loop not in ("compiled", "stepped"):
        raise ValueError(f"loop must be 'compiled' or 'stepped', got {loop!r}")
    flown = None
    if loop == "compiled":
        period, vehicle = spec.build(ControlLog())
        flown = fly_compiled(period, vehicle, spec.scenario.payload_schedule, spec.periods, spec.dt)
    if flown is None:
        return _run_stepped(spec, csv_path)
    if csv_path is not None:
        write_csv(csv_path, flown.columns)
    return spec.result(flown.outcome, flown.columns)


def run_simulations(specs: Sequence[SimulationSpec]) -> list[SimulationResult]:
    """Fly every spec, the ones that share a control grid (duration and rate) in one compiled call
    each (gcs.flight.closed_loop.fly_compiled_batch); each result is the one run_simulation gives
    for that spec (a flight the compiled loop does not fly goes through the stepped loop alone)."""
    results: list[SimulationResult | None] = [None] * len(specs)
    grids: dict[tuple[int, float], list[int]] = {}
    for i, spec in enumerate(specs):
        grids.setdefault((spec.periods, spec.dt), []).append(i)
    for (n, dt), index in grids.items():
        flights = []
        for i in index:
            period, vehicle = specs[i].build(ControlLog())
            flights.append((period, vehicle, specs[i].scenario.payload_schedule))
        for i, flown in zip(index, fly_compiled_batch(flights, n, dt)):
            results[i] = _run_stepped(specs[i], None) if flown is None else specs[i].result(flown.outcome,
                                                                                          flown.columns)
    return results  # type: ignore[return-value]


def _run_stepped(spec: SimulationSpec, csv_path: str | None) -> SimulationResult:
    """The stepped loop on fresh objects (a compiled attempt that stopped has used its own up)."""
    log = ControlLog(csv_path)
    period, vehicle = spec.build(log)
    try:
        outcome = _fly(period, vehicle, spec.scenario, spec.dt)
    finally:
        log.close()
    return spec.result(outcome, log.columns())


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

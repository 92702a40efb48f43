"""The headless flight of ``fxt fly`` over MAVLink (no argparse: :mod:`gcs.cli.fly` parses the flags).

The flight: wait for the vehicle, choose its autopilot profile (``--autopilot``, default from
HEARTBEAT.autopilot: ``link.profiles``) and say why, ask for the telemetry it needs, read its thrust
scale, set the parameters the flight needs (ArduPilot: GUID_OPTIONS bit 3, ATC_ANGLE_BOOST 0), reach
the offboard mode armed (PX4: stream setpoints > 1 s, arm, OFFBOARD; ArduPilot: GUIDED, then arm with
the pre-arm retry), take off under the controller, fly the scenario, land, disarm, restore the
parameters. Ctrl-C at any point lands first (a second says how to stop waiting, a third stops
waiting: :mod:`gcs.flight.interrupts`). After a link drop the landing re-sends LAND until the vehicle
answers again (``recover_timeout_s``). The parameters are restored only once the vehicle is
disarmed; a vehicle left armed (or unknown: link lost) is said loudly on stderr
(``VEHICLE STILL ARMED ...``, :mod:`gcs.flight.left_armed`), ``"vehicle_left_armed"`` in the JSON,
exit status 3 (130 still when interrupted). The flight itself is
``gcs.flight.core.FlightCore`` (the same phases, driver and cascade the dashboard flies, here on this
process's main loop); its control period is the one ``fxt simulate`` runs (``Cascade.step`` on the
scenario's references, logged by ``ControlLog``). Pacing is ``link.streamer`` (absolute deadlines in
real time, or one setpoint per telemetry sample in lockstep)."""

from __future__ import annotations

import asyncio
import os
import sys
import time
from typing import Callable

from controllers.types import SetpointMode
from gcs import exit_codes
from gcs.flight.control_params import FlightParamsGuard
from gcs.flight.core import FlightCore
from gcs.flight.interrupts import Interrupts
from gcs.flight.left_armed import VehicleLeft
from gcs.flight.launch import open_vehicle_link
from gcs.flight.options import FlightOptions
from gcs.flight.phases import FlightError, Phase
from gcs.flight.result import FlightOutcome, SimulationResult, result_from_core
from gcs.flight.setup import prepare_vehicle
from gcs.scenarios import Scenario
from link.profiles import UnsupportedAutopilot, UnsupportedSetup
from link.session import ParamRejected, ParamTimeout, SampleTimeout, TelemetryDenied, VehicleSession


class SetupFailed(Exception):
    """The flight could not be prepared (unsupported autopilot or setup, telemetry refused, no
    position estimate, a flight parameter not written); ``exit_code`` 1, or 2 for a flag the vehicle
    cannot fly (``--setpoint torque`` on ArduPilot)."""

    def __init__(self, message: str, exit_code: int = 1) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def _say(opts: FlightOptions, text: str) -> None:
    if opts.verbose:
        print(f"fxt fly{opts.label}: {text}", file=sys.stderr, flush=True)


async def _fly_with_session(session: VehicleSession, scenario: Scenario, opts: FlightOptions,
                            *, payload_via_param: bool, interrupts: Interrupts | None = None,
                            on_phase: Callable[[Phase], None] | None = None) -> FlightOutcome:
    state = await session.wait_vehicle(opts.vehicle_timeout_s)
    _say(opts, f"vehicle {state.system_id} found (autopilot {state.autopilot}, type {state.vehicle_type}, "
               f"mode {state.mode_name})")
    say = lambda text: _say(opts, text)  # noqa: E731
    try:
        setup = await prepare_vehicle(session, opts, say)
    except UnsupportedSetup as exc:
        # A flag the chosen autopilot cannot fly (--setpoint torque on ArduPilot) is bad usage.
        bad_flag = opts.setpoint == SetpointMode.TORQUE.value and not session.profile.torque_setpoints
        raise SetupFailed(str(exc), exit_codes.USAGE if bad_flag else exit_codes.FAILED) from None
    except (UnsupportedAutopilot, TelemetryDenied) as exc:
        raise SetupFailed(str(exc)) from None
    profile = setup.profile
    if session.sample_count == 0:
        wait_s = profile.prearm.deadline_s
        say(f"waiting up to {wait_s:g} s for the vehicle's position estimate (LOCAL_POSITION_NED)")
        try:
            await session.next_sample(wait_s, after=0)
        except SampleTimeout as exc:
            raise SetupFailed(f"{exc}: no position estimate (LOCAL_POSITION_NED with ATTITUDE)") from None
    params = FlightParamsGuard(session, profile, say)
    try:
        await params.take()
    except (UnsupportedSetup, ParamRejected, ParamTimeout) as exc:
        raise SetupFailed(str(exc)) from None
    outcome = None
    try:
        outcome = await _fly_prepared(session, scenario, opts, setup, payload_via_param=payload_via_param,
                                      interrupts=interrupts, on_phase=on_phase)
    finally:
        # After the disarm (the flight's own finally), on success, failure or interrupt; never while
        # the vehicle is armed (GUID_OPTIONS restored under a hovering ArduPilot makes thrust a climb rate).
        had_changes = bool(params.changed)
        restored = await params.give_back()
        if had_changes and not restored and not session.state.armed:
            say("warning: some parameters were not restored (see above)")
    return _report_left(session, outcome, params)


def _report_left(session: VehicleSession, outcome: FlightOutcome, params: FlightParamsGuard) -> FlightOutcome:
    """Say loudly (stderr, whatever the verbosity) when the vehicle is left armed; exit status 3
    unless interrupted; ``vehicle_left_armed`` in the result."""
    left = VehicleLeft.of(session, params.left_text())
    outcome.result.extra["vehicle_left_armed"] = left.armed
    if left.armed:
        print(left.message(), file=sys.stderr, flush=True)
        if outcome.exit_code != exit_codes.INTERRUPTED:
            outcome.exit_code = exit_codes.VEHICLE_ARMED
            if not outcome.reason:
                outcome.reason = "vehicle left armed"
    return outcome


async def _fly_prepared(session: VehicleSession, scenario: Scenario, opts: FlightOptions, setup,
                        *, payload_via_param: bool, interrupts: Interrupts | None = None,
                        on_phase: Callable[[Phase], None] | None = None) -> FlightOutcome:
    model = setup.model
    profile = setup.profile
    csv_path = os.path.join(opts.log_dir, "control.csv") if opts.log_dir else None
    core = FlightCore(session, opts, model, payload_via_param=payload_via_param and setup.is_emulator,
                      scenario_csv=csv_path, say=lambda text: _say(opts, text), thrust_scale=setup.scale,
                      gains=setup.gains(opts), on_phase=on_phase)
    if core.payload_via_param:
        await core.probe_payload()
    # One driver for the whole flight: proof of life, take-off, the scenario, the hold before LAND.
    core.start()
    wall0 = time.monotonic()
    reason = ""
    exit_code = exit_codes.OK

    def announce() -> None:
        _say(opts, f"{profile.offboard_mode}: flying {scenario.name} for {scenario.duration_s:g} s "
                   f"({opts.controller.value}, {opts.setpoint.value} setpoints, {'lockstep' if opts.lockstep else 'real time'})")

    try:
        await core.fly_from_ground(scenario, announce=announce)
        await core.wait_scenario_end()
    except FlightError as exc:
        reason = str(exc)
        exit_code = exit_codes.FAILED
        _say(opts, f"error: {reason}")
    except asyncio.CancelledError:
        # Ctrl-C / SIGTERM: land first. Consume the cancel so the landing's awaits run.
        task = asyncio.current_task()
        if task is not None:
            task.uncancel()
        reason = "interrupted"
        exit_code = exit_codes.INTERRUPTED
        _say(opts, "interrupted: landing")
    finally:
        flight_wall_s = time.monotonic() - wall0
        if interrupts is not None:
            interrupts.landing = True  # from now on Ctrl-C only says how to stop waiting, then stops it
        await core.land_and_disarm(airborne=core.offboard_confirmed and not core.handed_over,
                                   stop=interrupts.stop_waiting if interrupts is not None else None)
        await core.stop()

    if core.crashed and exit_code == exit_codes.OK:
        exit_code, reason = exit_codes.FAILED, "vehicle reported a crash"
    result = result_from_core(core, scenario, model, session, flight_wall_s, exit_code, reason)
    result.extra["vehicle"] = setup.report()
    result.extra["loop"]["held_periods"] = core.held_periods
    run = core.run or core.last_run
    result.extra["loop"]["envelope_clamped_periods"] = run.period.clamped_periods if run is not None else 0
    if exit_code == exit_codes.OK and result.verdict.outcome != "ok":
        reasons = "; ".join(result.verdict.reasons)
        _say(opts, f"flight {result.verdict.outcome}: {reasons}")
        if not opts.accept_degraded:
            exit_code, reason = exit_codes.DEGRADED, f"flight {result.verdict.outcome}: {reasons}"
    return FlightOutcome(result, exit_code, reason, list(core.statustexts))


async def fly_async(scenario: Scenario, opts: FlightOptions, *, interrupts: Interrupts | None = None) -> FlightOutcome:
    """Connect (or start the bundled emulator), fly, land; always clean up what was started.
    ``interrupts``: the signal handler's state (``fxt fly``), for the second and third Ctrl-C."""
    async with open_vehicle_link(opts, sim_payload_g=scenario.payload_g_at(0.0),
                                 say=lambda text: _say(opts, text)) as link:
        return await _fly_with_session(link.session, scenario, opts,
                                       payload_via_param=opts.sim or opts.sim_in_process, interrupts=interrupts)


def fly_scenario(scenario: Scenario, *, controller: str = "fxt", setpoint: str = "attitude", seed: int = 0,
                 lockstep: bool = True, noise: float = 0.0, log_dir: str | None = None,
                 personality: str = "px4") -> SimulationResult:
    """Fly ``scenario`` against the bundled emulator over loopback MAVLink (for campaigns and tests),
    as PX4 (default) or ArduPilot (``personality``)."""
    opts = FlightOptions(sim=True, lockstep=lockstep, controller=controller, setpoint=setpoint, seed=seed,
                         noise=noise, log_dir=log_dir, verbose=False, personality=personality)
    return asyncio.run(fly_async(scenario, opts)).result

"""``fxt fly``: the headless offboard application over MAVLink.

The flight: wait for the vehicle, choose its autopilot profile (``--autopilot``, default from
HEARTBEAT.autopilot: ``link.profiles``) and say why, ask for the telemetry it needs, read its thrust
scale, set the parameters the flight needs (ArduPilot: GUID_OPTIONS bit 3, ATC_ANGLE_BOOST 0), reach
the offboard mode armed (PX4: stream setpoints > 1 s, arm, OFFBOARD; ArduPilot: GUIDED, then arm with
the pre-arm retry), take off under the controller, fly the scenario, land, disarm, restore the
parameters. Ctrl-C at any point lands first (and still restores). The flight itself is
``gcs.engine.FlightCore`` (the same phases, driver and cascade the dashboard flies, here on this
process's main loop); its control period is the one ``fxt simulate`` runs (``Cascade.step`` on the
scenario's references, logged by ``ControlLog``). Pacing is ``link.streamer`` (absolute deadlines in
real time, or one setpoint per telemetry sample in lockstep).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field

from controllers.model import NominalModel
from controllers.types import SetpointMode
from gcs.engine import (  # noqa: F401 - re-exported: the flight pieces fxt fly and the engine share
    LAND_TIMEOUT_S,
    PRESTREAM_S,
    STALE_SAMPLE_S,
    TAKEOFF_S,
    TAKEOFF_SETTLE_S,
    FlightCore,
    FlightError,
    FlightOptions,
    apply_flight_params,
    nominal_model_from_vehicle,
    open_vehicle_link,
    prepare_vehicle,
    restore_flight_params,
    signing_config,
    sim_argv,
    takeoff_scenario,
)
from gcs.flight_metrics import compute_flight_metrics
from gcs.report import bounds_summary, format_summary
from gcs.scenarios import Scenario
from gcs.simulate import SimulationResult
from link.profiles import UnsupportedAutopilot, UnsupportedSetup
from link.session import ParamRejected, ParamTimeout, SampleTimeout, TelemetryDenied, VehicleSession, VehicleTimeout
from link.streamer import SetpointStreamer

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class SetupFailed(Exception):
    """The flight could not be prepared (unsupported autopilot or setup, telemetry refused, no
    position estimate, a flight parameter not written); ``exit_code`` 1, or 2 for a flag the vehicle
    cannot fly (``--setpoint torque`` on ArduPilot)."""

    def __init__(self, message: str, exit_code: int = 1) -> None:
        super().__init__(message)
        self.exit_code = exit_code


@dataclass
class FlightOutcome:
    result: SimulationResult
    exit_code: int
    reason: str = ""
    events: list[str] = field(default_factory=list)


def _say(opts: FlightOptions, text: str) -> None:
    if opts.verbose:
        print(f"fxt fly: {text}", file=sys.stderr, flush=True)


async def _fly_with_session(session: VehicleSession, scenario: Scenario, opts: FlightOptions,
                            *, payload_via_param: bool) -> FlightOutcome:
    state = await session.wait_vehicle(opts.vehicle_timeout_s)
    _say(opts, f"vehicle {state.system_id} found (autopilot {state.autopilot}, type {state.vehicle_type}, "
               f"mode {state.mode_name})")
    say = lambda text: _say(opts, text)  # noqa: E731
    try:
        setup = await prepare_vehicle(session, opts, say)
    except UnsupportedSetup as exc:
        # A flag the chosen autopilot cannot fly (--setpoint torque on ArduPilot) is bad usage.
        bad_flag = opts.setpoint == SetpointMode.TORQUE.value and not session.profile.torque_setpoints
        raise SetupFailed(str(exc), EXIT_USAGE if bad_flag else EXIT_FAILED) from None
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
    try:
        saved = await apply_flight_params(session, profile, say)
    except (UnsupportedSetup, ParamRejected, ParamTimeout) as exc:
        raise SetupFailed(str(exc)) from None
    try:
        return await _fly_prepared(session, scenario, opts, setup, payload_via_param=payload_via_param)
    finally:
        # After the disarm (the flight's own finally), on success, failure or interrupt.
        restored = await restore_flight_params(session, saved, say)
        if saved and any(p.changed for p in saved) and not restored:
            say("warning: some parameters were not restored (see above)")


async def _fly_prepared(session: VehicleSession, scenario: Scenario, opts: FlightOptions, setup,
                        *, payload_via_param: bool) -> FlightOutcome:
    model = setup.model
    profile = setup.profile
    csv_path = os.path.join(opts.log_dir, "control.csv") if opts.log_dir else None
    core = FlightCore(session, opts, model, payload_via_param=payload_via_param and setup.is_emulator,
                      scenario_csv=csv_path, say=lambda text: _say(opts, text), thrust_scale=setup.scale)
    if core.payload_via_param:
        await core.probe_payload()
    # One driver for the whole flight: proof of life, take-off, the scenario, the hold before LAND.
    core.start()
    wall0 = time.monotonic()
    reason = ""
    exit_code = EXIT_OK

    def announce() -> None:
        _say(opts, f"{profile.offboard_mode}: flying {scenario.name} for {scenario.duration_s:g} s "
                   f"({opts.controller}, {opts.setpoint} setpoints, {'lockstep' if opts.lockstep else 'real time'})")

    try:
        await core.fly_from_ground(scenario, announce=announce)
        await core.wait_scenario_end()
    except FlightError as exc:
        reason = str(exc)
        exit_code = EXIT_FAILED
        _say(opts, f"error: {reason}")
    except asyncio.CancelledError:
        # Ctrl-C / SIGTERM: land first. Consume the cancel so the landing's awaits run.
        task = asyncio.current_task()
        if task is not None:
            task.uncancel()
        reason = "interrupted"
        exit_code = EXIT_INTERRUPTED
        _say(opts, "interrupted: landing")
    finally:
        flight_wall_s = time.monotonic() - wall0
        await core.land_and_disarm(airborne=core.offboard_confirmed)
        await core.stop()

    if core.crashed and exit_code == EXIT_OK:
        exit_code, reason = EXIT_FAILED, "vehicle reported a crash"
    result = _result(core, scenario, model, session, flight_wall_s, exit_code, reason)
    result.extra["vehicle"] = {
        "autopilot_profile": profile.name, "profile_reason": setup.reason,
        "max_thrust_n": setup.scale.max_thrust_n, "thrust_scale_source": setup.scale.source,
        "offboard_mode": profile.offboard_mode, "setpoint_timeout_param": profile.setpoint_timeout_param,
    }
    return FlightOutcome(result, exit_code, reason, list(core.statustexts))


def _result(core: FlightCore, scenario: Scenario, model: NominalModel, session, wall_s: float,
            exit_code: int, reason: str) -> SimulationResult:
    run = core.run or core.last_run
    if run is not None:
        run.log.close()
        columns = run.log.columns()
        flown_s = run.flown_s
        diverged = run.diverged
    else:
        from gcs.control_log import ControlLog

        columns = ControlLog().columns()
        flown_s = 0.0
        diverged = False
    flown = _flown_part(scenario, flown_s) if exit_code else scenario
    metrics = compute_flight_metrics(columns, flown)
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
        loop = {"mode": "realtime", "rate_hz": st.periods / wall_s if wall_s > 0 else None,
                "period_p50_ms": _num(st.period_err_p50_ms), "period_p95_ms": _num(st.period_err_p95_ms),
                "period_p99_ms": _num(st.period_err_p99_ms), "period_max_ms": _num(st.period_err_max_ms),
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


def _flown_part(scenario: Scenario, flown_s: float) -> Scenario:
    """The scenario cut to what an interrupted flight flew (possibly nothing: still in the climb),
    without the step and payload events it never reached."""
    duration = max(flown_s, scenario.metrics_from_s + 1e-3)
    events = tuple(e for e in scenario.step_events if e.t_s < duration)
    events = tuple(dataclasses.replace(e, until_s=None) if e.until_s is not None and e.until_s > duration else e
                   for e in events)
    payload_t = scenario.payload_event_t_s
    return dataclasses.replace(scenario, duration_s=duration, step_events=events,
                               payload_event_t_s=payload_t if payload_t is not None and payload_t < duration else None)


def _num(x):
    return float(x) if x is not None and math.isfinite(x) else None


async def fly_async(scenario: Scenario, opts: FlightOptions) -> FlightOutcome:
    """Connect (or start the bundled emulator), fly, land; always clean up what was started."""
    async with open_vehicle_link(opts, sim_payload_g=scenario.payload_g_at(0.0),
                                 say=lambda text: _say(opts, text)) as link:
        return await _fly_with_session(link.session, scenario, opts,
                                       payload_via_param=opts.sim or opts.sim_in_process)


def fly_scenario(scenario: Scenario, *, controller: str = "fxt", setpoint: str = "attitude", seed: int = 0,
                 lockstep: bool = True, noise: float = 0.0, log_dir: str | None = None,
                 personality: str = "px4") -> SimulationResult:
    """Fly ``scenario`` against the bundled emulator over loopback MAVLink (for campaigns and tests),
    as PX4 (default) or ArduPilot (``personality``)."""
    opts = FlightOptions(sim=True, lockstep=lockstep, controller=controller, setpoint=setpoint, seed=seed,
                         noise=noise, log_dir=log_dir, verbose=False, personality=personality)
    return asyncio.run(fly_async(scenario, opts)).result


def add_fly_arguments(p: argparse.ArgumentParser) -> None:
    from gcs.cli import positive_float

    p.add_argument("--connect", default="udpin:0.0.0.0:14540", metavar="URL",
                   help="vehicle connection (pymavlink syntax: udpin:0.0.0.0:14540 (default), udpout:HOST:PORT, "
                        "tcp:HOST:PORT, tcpin:..., or a serial device with --baud)")
    p.add_argument("--baud", type=int, default=None, help="serial baud rate")
    p.add_argument("--sim", action="store_true", help="start the bundled emulator on loopback and fly it")
    p.add_argument("--lockstep", action="store_true",
                   help="with --sim: one control period per telemetry sample (fast, deterministic)")
    p.add_argument("--rate", type=positive_float, default=200.0, help="control rate, Hz (default 200)")
    p.add_argument("--log", default=None, metavar="DIR", help="write DIR/flight.tlog and DIR/control.csv")
    p.add_argument("--signing-key-file", default=None, metavar="FILE",
                   help="MAVLink 2 signing key (64 hex characters or 32 raw bytes): sign everything sent and "
                        "reject unsigned or badly signed telemetry; with --sim the emulator uses the same key")
    p.add_argument("--vehicle-timeout", type=positive_float, default=15.0, metavar="S",
                   help="how long to wait for the vehicle's heartbeat (default 15 s)")
    p.add_argument("--autopilot", choices=("auto", "px4", "ardupilot"), default="auto",
                   help="autopilot profile: auto (default: from HEARTBEAT.autopilot), px4, ardupilot (forcing one "
                        "is refused if the vehicle reports the other)")
    p.add_argument("--max-thrust", type=positive_float, default=None, metavar="N",
                   help="the vehicle's collective thrust at full throttle, N (default: read from the vehicle: "
                        "SIM_THR_MAX_N, else MPC_THR_HOVER / MOT_THST_HOVER with the nominal 69 g)")
    p.add_argument("--personality", choices=("px4", "ardupilot"), default="px4",
                   help="with --sim: the bundled emulator behaves like PX4 (default) or ArduPilot Copter")


def run_fly(args: argparse.Namespace) -> int:
    from gcs.cli import UsageError, check_link_args, scenario_from_args

    scenario = scenario_from_args(args)
    check_link_args(args)
    if args.payload_schedule and not args.sim:
        raise UsageError("--payload-schedule needs --sim (on a real vehicle the payload is physical)")
    if args.personality != "px4" and not args.sim:
        raise UsageError("--personality needs --sim (it chooses the bundled emulator's autopilot)")
    if args.setpoint == "torque" and "ardupilot" in (args.autopilot, args.personality if args.sim else ""):
        raise UsageError("--setpoint torque: ArduPilot does not fly SET_ACTUATOR_CONTROL_TARGET; use attitude")
    opts = FlightOptions(connect_url=args.connect, sim=args.sim, lockstep=args.lockstep,
                         controller=args.controller, setpoint=args.setpoint, rate_hz=args.rate, seed=args.seed,
                         noise=args.noise, log_dir=args.log, vehicle_timeout_s=args.vehicle_timeout, baud=args.baud,
                         signing_key_file=args.signing_key_file, autopilot=args.autopilot,
                         max_thrust_n=args.max_thrust, personality=args.personality)
    loop = asyncio.new_event_loop()
    task = loop.create_task(fly_async(scenario, opts))
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, task.cancel)
    try:
        outcome = loop.run_until_complete(_shielded(task))
    except VehicleTimeout as exc:
        print(f"fxt fly: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except SetupFailed as exc:
        print(f"fxt fly: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except asyncio.CancelledError:
        print("fxt fly: interrupted before the flight started", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as exc:
        print(f"fxt fly: error: cannot open {opts.connect_url}: {exc}", file=sys.stderr)
        return EXIT_FAILED
    finally:
        loop.close()
    summary = outcome.result.summary()
    if args.json:
        print(json.dumps(summary, indent=2, allow_nan=False))
    else:
        print(format_summary(summary))
        if opts.log_dir:
            print(f"logs: {opts.log_dir}/flight.tlog, {opts.log_dir}/control.csv")
    return outcome.exit_code


async def _shielded(task: asyncio.Task):
    """Await the flight; a cancel (Ctrl-C) reaches the flight, which lands before returning."""
    return await task

"""``fxt fly``: its flags and entry point (the flight itself: :mod:`gcs.flight.headless`)."""

from __future__ import annotations

import argparse
import asyncio
import concurrent.futures
import contextlib
import signal
import sys

from gcs import exit_codes
from controllers.tuning import PRESETS
from gcs.cli.common import (
    UsageError,
    nonnegative_float,
    positive_int,
    options_from_args,
    positive_float,
    print_summary,
    scenario_from_args,
)
from gcs.flight.formation import FORMATIONS
from gcs.flight.headless import SetupFailed, fly_async
from gcs.flight.interrupts import Interrupts
from gcs.flight.setup import load_tuning
from link.session import VehicleTimeout


def add_fly_arguments(p: argparse.ArgumentParser) -> None:
    """``fly``'s own flags (the shared ones come from common.flight_flags and common.link_flags)."""
    p.add_argument("--log", default=None, metavar="DIR", help="write DIR/flight.tlog and DIR/control.csv")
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
    p.add_argument("--tuning", default="auto", metavar="NAME|FILE",
                   help="vehicle tuning: auto (default: the bundled emulator's Mambo, else the SITL-identified "
                        "preset of the autopilot), a preset (" + ", ".join(sorted(PRESETS)) + ") or a JSON file "
                        "(controllers/tuning.py fields)")
    p.add_argument("--thrust-ceiling", type=positive_float, default=0.9, metavar="X",
                   help="never command more than this normalised collective thrust (default 0.9; 0.2..1)")
    p.add_argument("--accept-degraded", action="store_true",
                   help="exit 0 for a flight that completed but missed its quality limits (default: exit 4)")
    f = p.add_argument_group("several vehicles (PX4 multi-instance conventions: system id 1+i, port 14540+i)")
    f.add_argument("--sysid", type=positive_int, default=None, metavar="S",
                   help="fly the vehicle with system id S (one of several on the link, e.g. the GCS port 14550 or "
                        "`fxt sim --vehicles N`; default: the first autopilot heard); with --vehicles, the first id")
    f.add_argument("--vehicles", type=positive_int, default=1, metavar="N",
                   help="a fleet flight: fly the scenario on N vehicles at once (vehicle i: system id S+i on "
                        "--connect's port + i; with --sim one emulator serves them all), each with its own 200 Hz "
                        "loop, in formation; --json reports each vehicle and the fleet's worst case")
    f.add_argument("--formation", choices=FORMATIONS, default="line",
                   help="the fleet's slots (default line, to the east), centred on the scenario's x/y")
    f.add_argument("--spacing", type=positive_float, default=2.0, metavar="M",
                   help="distance between neighbouring slots, m (default 2)")
    f.add_argument("--spawn", default=None, metavar="JSON|FILE",
                   help="each vehicle's local-frame origin (where it booted) in the fleet frame: a JSON list of "
                        "[N, E] m (default: its slot, where --sim spawns it)")
    p.add_argument("--loop-spin", type=nonnegative_float, default=None, metavar="MS",
                   help="busy-wait of the real-time loop before each deadline, ms (default: none, each deadline "
                        "is slept to on a timerfd where Linux has one; else 0.5 for one vehicle, 0 in a fleet flight)")
    p.add_argument("--recover-timeout", type=nonnegative_float, default=60.0, metavar="S",
                   help="after a link drop, keep re-sending LAND until the vehicle acknowledges it for up to S s "
                        "(default 60); a vehicle left armed is reported (VEHICLE STILL ARMED) with exit status 3")


def _check_fly_args(args: argparse.Namespace) -> None:
    if args.tuning != "auto":
        try:
            load_tuning(args.tuning)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    if args.payload_schedule and not args.sim:
        raise UsageError("--payload-schedule needs --sim (on a real vehicle the payload is physical)")
    if args.personality != "px4" and not args.sim:
        raise UsageError("--personality needs --sim (it chooses the bundled emulator's autopilot)")
    if args.setpoint == "torque" and "ardupilot" in (args.autopilot, args.personality if args.sim else ""):
        raise UsageError("--setpoint torque: ArduPilot does not fly SET_ACTUATOR_CONTROL_TARGET; use attitude")


def _fleet_plan(args: argparse.Namespace):
    """The FleetPlan of --vehicles/--formation/--spacing/--payload-g/--spawn/--sysid, or None for one vehicle."""
    fleet_only = [flag for flag, on in (("--formation", args.formation != "line"), ("--spacing", args.spacing != 2.0),
                                        ("--spawn", args.spawn is not None)) if on]
    if args.vehicles == 1:
        if fleet_only:
            raise UsageError(f"{fleet_only[0]} is for a fleet flight (--vehicles N > 1)")
        if args.sim and args.sysid not in (None, 1):
            raise UsageError("--sysid with --sim: the bundled emulator is system 1")
        return None
    from gcs.flight.fleet import FleetPlan
    from sim_vehicle.fleet import parse_spawn

    if args.sim and args.sysid not in (None, 1):
        raise UsageError("--sysid with --sim: the bundled emulator's vehicles are systems 1..N")
    if args.payload_schedule:
        raise UsageError("--payload-schedule is for one vehicle; a fleet takes --payload-g G0,G1,...")
    spawn = None
    if args.spawn is not None:
        try:
            spawn = tuple((p[0], p[1]) for p in parse_spawn(args.spawn))
        except ValueError as exc:
            raise UsageError(f"--spawn: {exc}") from None
    try:
        return FleetPlan(vehicles=args.vehicles, formation=args.formation, spacing_m=args.spacing,
                         payloads_g=args.payload_g, spawn_ne=spawn, first_system_id=args.sysid or 1)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def run_fly(args: argparse.Namespace) -> int:
    scenario = scenario_from_args(args)
    _check_fly_args(args)
    plan = _fleet_plan(args)
    try:
        opts = options_from_args(args, vehicle_timeout_s=args.vehicle_timeout, autopilot=args.autopilot,
                                 max_thrust_n=args.max_thrust, personality=args.personality, tuning=args.tuning,
                                 thrust_ceiling=args.thrust_ceiling, accept_degraded=args.accept_degraded,
                                 recover_timeout_s=args.recover_timeout,
                                 target_system=args.sysid if plan is None else None,
                                 spin_s=None if args.loop_spin is None else args.loop_spin * 1e-3)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if plan is not None:
        return _run_fleet(scenario, opts, plan, args.json)
    loop, task = _flight_on_new_loop(lambda interrupts: fly_async(scenario, opts, interrupts=interrupts))
    try:
        outcome = loop.run_until_complete(_shielded(task))
    except VehicleTimeout as exc:
        print(f"fxt fly: error: {exc}", file=sys.stderr)
        return exit_codes.FAILED
    except SetupFailed as exc:
        print(f"fxt fly: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except asyncio.CancelledError:
        print("fxt fly: interrupted before the flight started", file=sys.stderr)
        return exit_codes.INTERRUPTED
    except OSError as exc:
        print(f"fxt fly: error: cannot open {opts.connect_url}: {exc}", file=sys.stderr)
        return exit_codes.FAILED
    finally:
        _close_loop(loop)
    notes = [f"logs: {opts.log_dir}/flight.tlog, {opts.log_dir}/control.csv"] if opts.log_dir else []
    print_summary(outcome.result.summary(), args.json, *notes)
    return outcome.exit_code


FLEET_GIL_SWITCH_S = 0.0005  # sys.setswitchinterval during a fleet flight (Python's default: 5 ms)


def _flight_on_new_loop(make_flight):
    """A new event loop with ``make_flight(interrupts)`` as its task. The first Ctrl-C / SIGTERM lands
    (cancels the flight, whose finally lands); while landing the next says how to stop waiting, the
    one after stops waiting (gcs.flight.interrupts)."""
    loop = asyncio.new_event_loop()
    interrupts = Interrupts(lambda: task.cancel())
    task = loop.create_task(make_flight(interrupts))
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, interrupts)
    return loop, task


def _run_fleet(scenario, opts, plan, as_json: bool) -> int:
    """``fxt fly --vehicles N``: every vehicle's flight on this loop; the fleet's report."""
    import json

    import gc

    from gcs.flight.fleet import fly_fleet_async, format_fleet_summary
    from gcs.scenarios import ScenarioError

    # N flights allocate N times the messages: keep the cyclic GC's full passes off everything imported
    # so far (as the dashboard's engine process does), so a collection stalls the loops for less
    gc.collect()
    gc.freeze()

    loop, task = _flight_on_new_loop(lambda interrupts: fly_fleet_async(scenario, opts, plan, interrupts=interrupts))
    # N flights end together, and each computes its metrics in the loop's executor: one worker, and a
    # short GIL switch interval, so those threads never hold the N control loops off for 5 ms slices
    loop.set_default_executor(concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="fxt-fleet"))
    sys.setswitchinterval(FLEET_GIL_SWITCH_S)
    try:
        outcome = loop.run_until_complete(_shielded(task))
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None
    except asyncio.CancelledError:
        print("fxt fly: interrupted before the flight started", file=sys.stderr)
        return exit_codes.INTERRUPTED
    except OSError as exc:
        print(f"fxt fly: error: cannot open the vehicles' links ({opts.connect_url} + i): {exc}", file=sys.stderr)
        return exit_codes.FAILED
    finally:
        _close_loop(loop)
    summary = outcome.summary()
    if as_json:
        print(json.dumps(summary, indent=2, allow_nan=False))
    else:
        print(format_fleet_summary(summary))
        if opts.log_dir:
            print(f"logs: {opts.log_dir}/vehicle-S/flight.tlog, control.csv")
    return outcome.exit_code


def _close_loop(loop: asyncio.AbstractEventLoop) -> None:
    """Finish whatever the flight left on the loop (none expected) so nothing is destroyed pending."""
    leftover = asyncio.all_tasks(loop)
    for t in leftover:
        t.cancel()
    with contextlib.suppress(Exception):
        if leftover:
            loop.run_until_complete(asyncio.gather(*leftover, return_exceptions=True))
        loop.run_until_complete(loop.shutdown_asyncgens())
    loop.close()


async def _shielded(task: asyncio.Task):
    """Await the flight; a cancel (Ctrl-C) reaches the flight, which lands before returning."""
    return await task

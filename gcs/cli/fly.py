"""``fxt fly``: its flags and entry point (the flight itself: :mod:`gcs.flight.headless`)."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import sys

from gcs import exit_codes
from controllers.tuning import PRESETS
from gcs.cli.common import (
    UsageError,
    nonnegative_float,
    options_from_args,
    positive_float,
    print_summary,
    scenario_from_args,
)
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


def run_fly(args: argparse.Namespace) -> int:
    scenario = scenario_from_args(args)
    _check_fly_args(args)
    try:
        opts = options_from_args(args, vehicle_timeout_s=args.vehicle_timeout, autopilot=args.autopilot,
                                 max_thrust_n=args.max_thrust, personality=args.personality, tuning=args.tuning,
                                 thrust_ceiling=args.thrust_ceiling, accept_degraded=args.accept_degraded,
                                 recover_timeout_s=args.recover_timeout)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    loop = asyncio.new_event_loop()
    interrupts = Interrupts(lambda: task.cancel())
    task = loop.create_task(fly_async(scenario, opts, interrupts=interrupts))
    # The first Ctrl-C / SIGTERM lands (cancels the flight, whose finally lands); while landing the
    # next says how to stop waiting, the one after stops waiting (gcs.flight.interrupts).
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, interrupts)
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

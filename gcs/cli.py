"""The ``fxt`` command line: one entry, a subcommand per job.

Exit status: 0 on success, 2 on bad usage (argparse's convention, also for values it cannot check,
such as an unknown scenario), 1 on a failed flight (crash, divergence, vehicle lost).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2

CONTROLLERS = ("fxt", "fxt-sgn", "fxt-sigmoid", "pid", "pid-matched")
SETPOINT_MODES = ("attitude", "torque")


from sim_vehicle.cli import finite_float, nonnegative_float, nonnegative_int, positive_float  # noqa: E402,F401


class UsageError(Exception):
    """A flag value that is well-formed for argparse but wrong for the job (exit 2)."""


def add_flight_arguments(p: argparse.ArgumentParser) -> None:
    """Flags shared by ``simulate`` and ``fly``: what to fly and with which controller."""
    p.add_argument("--scenario", default="paper-30g",
                   help="built-in scenario name or path to a scenario .json (default: paper-30g); "
                        "`fxt scenarios` lists them")
    p.add_argument("--controller", choices=CONTROLLERS, default="fxt",
                   help="altitude/yaw law (default: fxt = fixed-time SMC with a sat boundary layer)")
    p.add_argument("--setpoint", choices=SETPOINT_MODES, default="attitude",
                   help="attitude: SET_ATTITUDE_TARGET with body yaw rate (default); torque: normalised torques")
    p.add_argument("--payload-g", type=nonnegative_float, default=None,
                   help="payload on board from take-off, grams (overrides the scenario's)")
    p.add_argument("--payload-schedule", default=None, metavar="T:G,T:G",
                   help="payload G grams from time T s, e.g. '0:0,5:30' (replaces the scenario's schedule)")
    p.add_argument("--duration", type=positive_float, default=None, help="flight duration, s (default: the scenario's)")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="random seed of noise and gusts (default 0)")
    p.add_argument("--noise", type=nonnegative_float, default=0.0,
                   help="sensor noise scale: 1.0 = 3 mm / 0.03 m/s / 0.2 deg / 0.5 deg/s std (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object with the metrics")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fxt",
        description="Fixed-time sliding-mode altitude/yaw offboard control over MAVLink, "
                    "with a bundled Parrot-Mambo-sized vehicle emulator.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("simulate", help="in-process closed loop of a scenario (no sockets)",
                       description="Fly a scenario in process: controllers + emulator physics, no MAVLink.")
    add_flight_arguments(p)
    p.add_argument("--csv", default=None, metavar="PATH", help="write the control-loop log as CSV")
    p.add_argument("--rate", type=positive_float, default=200.0, help="control rate, Hz (default 200)")

    sub.add_parser("scenarios", help="list the built-in scenarios")

    try:
        from sim_vehicle.cli import add_sim_arguments
    except ImportError:  # pragma: no cover - the emulator package is part of this distribution
        add_sim_arguments = None
    if add_sim_arguments is not None:
        p = sub.add_parser("sim", help="run the MAVLink vehicle emulator (PX4-like)",
                           description="Serve the emulated Parrot-Mambo-sized quadrotor over MAVLink 2.")
        add_sim_arguments(p)

    try:
        from gcs.fly import add_fly_arguments
    except ImportError:
        add_fly_arguments = None
    if add_fly_arguments is not None:
        p = sub.add_parser("fly", help="headless offboard flight over MAVLink",
                           description="Fly a scenario over MAVLink against a vehicle (or the bundled emulator).")
        add_flight_arguments(p)
        add_fly_arguments(p)

    from gcs.tui.cli import add_tui_arguments

    p = sub.add_parser("tui", help="the Textual dashboard: live references, errors, commands, payload",
                       description="Fly and watch a vehicle (or the bundled emulator with --sim) in a terminal dashboard.")
    add_tui_arguments(p)

    from gcs.campaign.cli import add_campaign_arguments

    p = sub.add_parser("campaign", help="scenario x controller x payload matrix with a report and figures",
                       description="Run a campaign (the paper's protocol, robustness sweeps, Monte Carlo) and write "
                                   "report.md, metrics.csv, metrics.json and figures.")
    add_campaign_arguments(p)

    from gcs.proxy import add_proxy_arguments

    p = sub.add_parser("proxy", help="UDP fault-injection proxy (loss, latency, jitter, reorder, corruption, cuts)",
                       description="Forward UDP between a vehicle and an app, injecting faults per direction.")
    add_proxy_arguments(p)

    try:
        from gcs.bench import add_bench_arguments
    except ImportError:
        add_bench_arguments = None
    if add_bench_arguments is not None:
        p = sub.add_parser("bench", help="benchmarks (speed, not correctness)")
        add_bench_arguments(p)
    return parser


def scenario_from_args(args: argparse.Namespace):
    """Load the scenario and apply --payload-g, --payload-schedule and --duration (UsageError on bad values)."""
    from gcs.scenarios import load_scenario, parse_payload_schedule
    from sim_vehicle.params import VehicleParams

    try:
        scenario = load_scenario(args.scenario)
    except (ValueError, OSError) as exc:
        raise UsageError(str(exc)) from None
    max_g = VehicleParams.mambo().max_payload_kg * 1000.0
    schedule = list(scenario.payload_schedule)
    if args.payload_schedule is not None:
        try:
            schedule = list(parse_payload_schedule(args.payload_schedule))
        except ValueError as exc:
            raise UsageError(f"--payload-schedule: {exc}") from None
    if args.payload_g is not None:
        schedule = [(t, g) for t, g in schedule if t > 0.0]
        schedule.insert(0, (0.0, args.payload_g))
    for t, g in schedule:
        if g > max_g:
            raise UsageError(f"payload {g:g} g exceeds the vehicle's limit of {max_g:g} g")
    changes = {"payload_schedule": tuple(schedule)}
    if args.duration is not None:
        changes["duration_s"] = args.duration
    try:
        return replace(scenario, **changes)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def check_link_args(args: argparse.Namespace) -> None:
    """The link flags shared by ``fly`` and ``tui`` (UsageError on a bad value or combination):
    --lockstep needs --sim, --connect must parse, --rate must divide the physics rate, the signing
    key file must be readable and valid."""
    from gcs.engine import signing_config
    from link.transport import parse_url

    if args.lockstep and not args.sim:
        raise UsageError("--lockstep needs --sim (a real vehicle runs in real time)")
    if not args.sim:
        try:
            parse_url(args.connect, args.baud)
        except ValueError as exc:
            raise UsageError(f"--connect: {exc}") from None
    if not float(args.rate).is_integer() or 1000 % int(args.rate) != 0:
        raise UsageError(f"--rate must divide 1000 Hz (e.g. 100, 200, 250, 500), got {args.rate:g}")
    if args.signing_key_file:
        try:
            signing_config(args.signing_key_file)
        except (OSError, ValueError) as exc:
            raise UsageError(f"--signing-key-file: {exc}") from None


def sim_config_from_args(args: argparse.Namespace, rate_hz: float = 200.0):
    from sim_vehicle.params import NoiseConfig, SimConfig

    if not float(rate_hz).is_integer() or 1000 % int(rate_hz) != 0:
        raise UsageError(f"--rate must divide the 1000 Hz physics rate (e.g. 100, 200, 250, 500), got {rate_hz:g}")
    noise = NoiseConfig.scaled(args.noise) if args.noise > 0 else NoiseConfig()
    return SimConfig(seed=args.seed, noise=noise, control_rate_hz=int(rate_hz))


def cmd_simulate(args: argparse.Namespace) -> int:
    from gcs.report import format_summary
    from gcs.simulate import run_simulation

    scenario = scenario_from_args(args)
    config = sim_config_from_args(args, args.rate)
    result = run_simulation(scenario, controller=args.controller, setpoint=args.setpoint,
                            config=config, csv_path=args.csv)
    summary = result.summary()
    if args.json:
        print(json.dumps(summary, indent=2, allow_nan=False))
    else:
        print(format_summary(summary))
        if args.csv:
            print(f"control-loop log: {args.csv}")
    return EXIT_OK if result.outcome == "ok" else EXIT_FAILED


def cmd_scenarios(args: argparse.Namespace) -> int:
    from gcs.scenarios import builtin_names, load_scenario

    for name in builtin_names():
        sc = load_scenario(name)
        print(f"{name:16s} {sc.duration_s:5.1f} s  {sc.description}")
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handlers = {"simulate": cmd_simulate, "scenarios": cmd_scenarios}
    try:
        if args.command == "sim":
            from sim_vehicle.cli import run_sim
            return run_sim(args)
        if args.command == "fly":
            from gcs.fly import run_fly
            return run_fly(args)
        if args.command == "tui":
            from gcs.tui.cli import run_tui
            return run_tui(args)
        if args.command == "proxy":
            from gcs.proxy import run_proxy
            return run_proxy(args)
        if args.command == "campaign":
            from gcs.campaign.cli import run_campaign
            return run_campaign(args)
        if args.command == "bench":
            from gcs.bench import run_bench
            return run_bench(args)
        return handlers[args.command](args)
    except UsageError as exc:
        parser.exit(EXIT_USAGE, f"fxt {args.command}: error: {exc}\n")
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

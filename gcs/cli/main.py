"""The ``fxt`` command line: one entry, a subcommand per job, each bound to its runner with
``set_defaults(run=...)``.

Exit status (:mod:`gcs.exit_codes`): 0 on success, 2 on bad usage (argparse's convention, also for
values it cannot check, such as an unknown scenario), 1 on a failed flight (crash, divergence,
vehicle lost), 3 when ``fxt fly`` ends with the vehicle still armed (or its state unknown: link lost;
said on stderr as ``VEHICLE STILL ARMED ...``, ``"vehicle_left_armed": true`` in ``--json``), 130
when interrupted.

Only the chosen subcommand's module is imported (``fxt simulate`` does not load the dashboard, the
campaign engine or the benchmarks: ~0.7 s of a start); ``fxt --help`` lists them all from the table.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from dataclasses import dataclass

from gcs import exit_codes

DESCRIPTION = ("Fixed-time sliding-mode altitude/yaw offboard control over MAVLink, "
               "with a bundled Parrot-Mambo-sized vehicle emulator.")


@dataclass(frozen=True)
class Command:
    """One subcommand: its module under gcs.cli, the functions there that add its arguments and
    run it, the shared flag groups it takes (``flight``, ``link``), its help and description."""

    module: str
    adders: tuple[str, ...]
    runner: str
    help: str
    description: str | None = None
    parents: tuple[str, ...] = ()


COMMANDS: dict[str, Command] = {
    "simulate": Command("simulate", ("add_simulate_arguments",), "run_simulate",
                        "in-process closed loop of a scenario (no sockets)",
                        "Fly a scenario in process: controllers + emulator physics, no MAVLink.", ("flight",)),
    "scenarios": Command("simulate", (), "run_scenarios", "list the built-in scenarios"),
    "sim": Command("sim", ("add_sim_arguments",), "run_sim", "run the MAVLink vehicle emulator (PX4-like)",
                   "Serve the emulated Parrot-Mambo-sized quadrotor over MAVLink 2."),
    "fly": Command("fly", ("add_fly_arguments",), "run_fly", "headless offboard flight over MAVLink",
                   "Fly a scenario over MAVLink against a vehicle (or the bundled emulator).", ("flight", "link")),
    "tui": Command("tui", ("add_tui_arguments", "add_fleet_tui_arguments"), "run_tui",
                   "the Textual dashboard: live references, errors, commands, payload",
                   "Fly and watch a vehicle (or the bundled emulator with --sim) in a terminal dashboard.", ("link",)),
    "campaign": Command("campaign", ("add_campaign_arguments",), "run_campaign",
                        "scenario x controller x payload matrix with a report and figures",
                        "Run a campaign (the paper's protocol, robustness sweeps, Monte Carlo) and write "
                        "report.md, metrics.csv, metrics.json and figures."),
    "proxy": Command("proxy", ("add_proxy_arguments",), "run_proxy",
                     "UDP fault-injection proxy (loss, latency, jitter, reorder, corruption, cuts)",
                     "Forward UDP between a vehicle and an app, injecting faults per direction."),
    "ident": Command("ident", ("add_ident_arguments",), "run_ident",
                     "identify an autopilot: fly a fixed step script and record the responses",
                     "Fly gcs/ident's fixed input script (yaw, yaw-rate, altitude and roll steps, "
                     "offboard loss, LAND) against PX4 or ArduPilot and write a CSV (real time)."),
    "bench": Command("bench", ("add_bench_arguments",), "run_bench", "benchmarks (speed, not correctness)"),
}


def _chosen(argv: list[str]) -> str | None:
    """The subcommand named on the command line (its first word that is not an option)."""
    for word in argv:
        if not word.startswith("-"):
            return word if word in COMMANDS else None
    return None


def build_parser(only: str | None = None, *, full: bool = True) -> argparse.ArgumentParser:
    """The parser: every subcommand with its arguments (``full``), or only ``only``'s (the others
    listed with their help, their modules not imported)."""
    parser = argparse.ArgumentParser(prog="fxt", description=DESCRIPTION)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    shared: dict[str, argparse.ArgumentParser] = {}
    for name, cmd in COMMANDS.items():
        if not full and name != only:
            sub.add_parser(name, help=cmd.help, description=cmd.description, add_help=False)
            continue
        if cmd.parents and not shared:
            from gcs.cli.common import flight_flags, link_flags

            shared = {"flight": flight_flags(), "link": link_flags()}
        module = importlib.import_module(f"gcs.cli.{cmd.module}")
        p = sub.add_parser(name, parents=[shared[k] for k in cmd.parents], help=cmd.help,
                           description=cmd.description)
        for adder in cmd.adders:
            getattr(module, adder)(p)
        p.set_defaults(run=getattr(module, cmd.runner))
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    only = _chosen(argv)
    parser = build_parser(only, full=False)
    args = parser.parse_args(argv)
    from gcs.cli.common import UsageError

    try:
        return args.run(args)
    except UsageError as exc:
        parser.exit(exit_codes.USAGE, f"fxt {args.command}: error: {exc}\n")
    except KeyboardInterrupt:
        return exit_codes.INTERRUPTED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

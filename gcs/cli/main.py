"""The ``fxt`` command line: one entry, a subcommand per job, each bound to its runner with
``set_defaults(run=...)``.

Exit status (:mod:`gcs.exit_codes`): 0 on success, 2 on bad usage (argparse's convention, also for
values it cannot check, such as an unknown scenario), 1 on a failed flight (crash, divergence,
vehicle lost), 3 when ``fxt fly`` ends with the vehicle still armed (or its state unknown: link lost;
said on stderr as ``VEHICLE STILL ARMED ...``, ``"vehicle_left_armed": true`` in ``--json``), 130
when interrupted.
"""

from __future__ import annotations

import argparse
import sys

from gcs import exit_codes
from gcs.cli import bench, campaign, fly, ident, proxy, sim, simulate, tui
from gcs.cli.common import UsageError, flight_flags, link_flags


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fxt",
        description="Fixed-time sliding-mode altitude/yaw offboard control over MAVLink, "
                    "with a bundled Parrot-Mambo-sized vehicle emulator.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    flight, link = flight_flags(), link_flags()

    p = sub.add_parser("simulate", parents=[flight], help="in-process closed loop of a scenario (no sockets)",
                       description="Fly a scenario in process: controllers + emulator physics, no MAVLink.")
    simulate.add_simulate_arguments(p)
    p.set_defaults(run=simulate.run_simulate)

    p = sub.add_parser("scenarios", help="list the built-in scenarios")
    p.set_defaults(run=simulate.run_scenarios)

    p = sub.add_parser("sim", help="run the MAVLink vehicle emulator (PX4-like)",
                       description="Serve the emulated Parrot-Mambo-sized quadrotor over MAVLink 2.")
    sim.add_sim_arguments(p)
    p.set_defaults(run=sim.run_sim)

    p = sub.add_parser("fly", parents=[flight, link], help="headless offboard flight over MAVLink",
                       description="Fly a scenario over MAVLink against a vehicle (or the bundled emulator).")
    fly.add_fly_arguments(p)
    p.set_defaults(run=fly.run_fly)

    p = sub.add_parser("tui", parents=[link],
                       help="the Textual dashboard: live references, errors, commands, payload",
                       description="Fly and watch a vehicle (or the bundled emulator with --sim) in a terminal dashboard.")
    tui.add_tui_arguments(p)
    tui.add_fleet_tui_arguments(p)
    p.set_defaults(run=tui.run_tui)

    p = sub.add_parser("campaign", help="scenario x controller x payload matrix with a report and figures",
                       description="Run a campaign (the paper's protocol, robustness sweeps, Monte Carlo) and write "
                                   "report.md, metrics.csv, metrics.json and figures.")
    campaign.add_campaign_arguments(p)
    p.set_defaults(run=campaign.run_campaign)

    p = sub.add_parser("proxy", help="UDP fault-injection proxy (loss, latency, jitter, reorder, corruption, cuts)",
                       description="Forward UDP between a vehicle and an app, injecting faults per direction.")
    proxy.add_proxy_arguments(p)
    p.set_defaults(run=proxy.run_proxy)

    p = sub.add_parser("ident", help="identify an autopilot: fly a fixed step script and record the responses",
                       description="Fly gcs/ident's fixed input script (yaw, yaw-rate, altitude and roll steps, "
                                   "offboard loss, LAND) against PX4 or ArduPilot and write a CSV (real time).")
    ident.add_ident_arguments(p)
    p.set_defaults(run=ident.run_ident)

    p = sub.add_parser("bench", help="benchmarks (speed, not correctness)")
    bench.add_bench_arguments(p)
    p.set_defaults(run=bench.run_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except UsageError as exc:
        parser.exit(exit_codes.USAGE, f"fxt {args.command}: error: {exc}\n")
    except KeyboardInterrupt:
        return exit_codes.INTERRUPTED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

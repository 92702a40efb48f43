"""``fxt simulate`` and ``fxt scenarios``: flags and entry points (the loop: :mod:`gcs.simulate`)."""

from __future__ import annotations

import argparse

from gcs import exit_codes
from gcs.cli.common import print_summary, rate_flag, scenario_from_args, sim_config_from_args
from gcs.scenarios import builtin_names, load_scenario
from gcs.simulate import run_simulation


def add_simulate_arguments(p: argparse.ArgumentParser) -> None:
    """``simulate``'s own flags (the shared ones come from common.flight_flags)."""
    p.add_argument("--csv", default=None, metavar="PATH", help="write the control-loop log as CSV")
    rate_flag(p)


def run_simulate(args: argparse.Namespace) -> int:
    scenario = scenario_from_args(args)
    config = sim_config_from_args(args)
    result = run_simulation(scenario, controller=args.controller, setpoint=args.setpoint,
                            config=config, csv_path=args.csv)
    print_summary(result.summary(), args.json, *([f"control-loop log: {args.csv}"] if args.csv else []))
    return exit_codes.OK if result.outcome == "ok" else exit_codes.FAILED


def run_scenarios(args: argparse.Namespace) -> int:
    for name in builtin_names():
        sc = load_scenario(name)
        print(f"{name:16s} {sc.duration_s:5.1f} s  {sc.description}")
    return exit_codes.OK

"""``fxt bench``: flags and entry point (the benchmarks: :mod:`gcs.bench`)."""

from __future__ import annotations

import argparse
import json
import os
import platform

from gcs import exit_codes
from gcs.cli.common import UsageError, nonnegative_int, positive_int


def add_bench_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="shorter runs (about 20 s in all)")
    p.add_argument("--json", action="store_true", help="print one JSON object with every figure")
    p.add_argument("--only", default=None,
                   help="comma-separated subset of cascade,sim,codec,loop,lockstep,memory,tui,load,core,fleet "
                        "(default: all but tui, which adds a headless dashboard run, load, core and fleet; core: "
                        "the compiled core beside a reference, with the paper campaign unless --quick)")
    p.add_argument("--baseline", default=None, metavar="DIR",
                   help="core: the reference is this fxt checkout (e.g. the pure-Python core before issue 14) "
                        "instead of the same kernels interpreted")
    p.add_argument("--load-flights", type=positive_int, default=None, metavar="N",
                   help="load: real-time `fxt fly --sim` flights, paper-30g and step alternating, one after "
                        "the other (default 4; 2 with --quick)")
    p.add_argument("--load-hogs", type=nonnegative_int, default=3, metavar="K",
                   help="load: CPU busy-loop processes running during the flights (default 3)")
    p.add_argument("--no-load-baseline", dest="load_baseline", action="store_false",
                   help="load: skip the idle flight of each scenario flown first (the baseline the load's "
                        "cost is measured against)")
    p.add_argument("--fleet-vehicles", type=positive_int, default=None, metavar="N",
                   help="fleet: vehicles of the real-time fleet flight (default 10; 4 with --quick)")


def run_bench(args: argparse.Namespace) -> int:
    # imported here: the benchmarks pull in the emulator, the MAVLink stack and every path they time,
    # which `fxt simulate` and the other commands need not load (their start-up is measured)
    from gcs.bench import BENCHES, DEFAULT_BENCHES, _bench_fleet, bench_core, bench_load, format_table

    selected = list(DEFAULT_BENCHES)
    if args.only:
        selected = [s.strip() for s in args.only.split(",") if s.strip()]
        unknown = [s for s in selected if s not in BENCHES]
        if unknown:
            raise UsageError(f"unknown benchmark(s) {unknown}; choose from {sorted(BENCHES)}")
    results: dict = {}
    for name in selected:
        if name == "load":
            results.update(bench_load(args.quick, flights=args.load_flights, hogs=args.load_hogs,
                                      baseline=args.load_baseline))
        elif name == "core":
            results.update(bench_core(args.quick, baseline=args.baseline))
        elif name == "fleet":
            results.update(_bench_fleet(args.quick, args.fleet_vehicles))
        else:
            results.update(BENCHES[name](args.quick))
    results["machine"] = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpu, Python {platform.python_version()}"
    if args.json:
        print(json.dumps(results, indent=2, default=lambda x: None))
    else:
        print(format_table(results))
    return exit_codes.OK

"""``fxt campaign``: run a preset's task matrix, then write metrics.csv/json, figures and report.md.

Exit status: 0 on success, 2 on bad usage (unknown preset, N <= 0, unreachable scheduler: all
detected before any work starts), 1 if a task raised an error (its row says which). Failed flights
inside a robustness sweep are data, not errors.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time

from gcs import exit_codes
from gcs.campaign.executors import CampaignSetupError, make_executor
from gcs.campaign.outputs import ProgressBar, prepare_out, write_outputs
from gcs.campaign.presets import PRESETS, build_preset
from gcs.cli.common import nonnegative_int, positive_float, positive_int


def add_campaign_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``fxt campaign`` (registered by gcs.cli)."""
    p.add_argument("--preset", choices=PRESETS, default="paper",
                   help="paper: 4 controllers x 0/10/20/30 g x the paper's scenarios, chattering, tuning check and "
                        "fixed-time evidence (default); robustness: sweeps of lag, delay, thrust limit, yaw inertia, "
                        "torque coefficient, noise; smoke: a reduced paper preset")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output directory for report.md, metrics.csv, metrics.json and the PNG figures "
                        "(default: ./campaign-PRESET)")
    p.add_argument("--monte-carlo", type=positive_int, default=None, metavar="N",
                   help="add N joint random samples of the robustness ranges (mean +- std and failure rates)")
    p.add_argument("--workers", type=positive_int, default=None, metavar="N",
                   help="local worker processes (default: the CPUs available; 1 = in this process)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="send the tasks to this Dask distributed scheduler instead (pip install 'fxt[cluster]'; "
                        "the workers need fxt installed); results equal local runs for the same seeds")
    p.add_argument("--scheduler-timeout", type=positive_float, default=10.0, metavar="S",
                   help="seconds to wait for the Dask scheduler before giving up (default 10)")
    p.add_argument("--seed", type=nonnegative_int, default=0,
                   help="base seed of the noisy runs and the Monte Carlo draws (default 0)")
    p.add_argument("--setpoint", choices=("attitude", "torque"), default="attitude",
                   help="setpoint mode of every flight (default attitude)")
    p.add_argument("--mavlink", action="store_true",
                   help="fly the matrix through the bundled emulator over loopback MAVLink in lockstep "
                        "(gcs.flight.headless.fly_scenario) instead of in process; nominal plant only")
    p.add_argument("--vehicles", type=positive_int, default=1, metavar="N",
                   help="with --mavlink: fly each scenario's payload variants as one fleet flight of up to N "
                        "vehicles (one emulator process, fxt fly --vehicles), instead of one after the other")
    p.add_argument("--batch", type=positive_int, default=16, metavar="N",
                   help="run the in-process flights that share a scenario in batches of up to N, one pool or "
                        "Dask task and one compiled call per batch: the same rows, less overhead per task "
                        "(default 16; 1: one task each)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures (report and metrics only)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar on stderr (default: a bar on a terminal, otherwise a line per "
                        "tenth of the tasks with an ETA)")
    p.add_argument("--json", action="store_true", help="print one JSON object with the outputs and timings")


def run_campaign(args: argparse.Namespace) -> int:
    """Run ``fxt campaign`` from parsed arguments (see add_campaign_arguments); returns the exit status."""
    t_start = time.perf_counter()
    try:
        preset = build_preset(args.preset, monte_carlo=args.monte_carlo, seed=args.seed, mavlink=args.mavlink,
                              setpoint=args.setpoint)
        out = prepare_out(args.out, args.preset)
        workers = args.workers
        if args.vehicles > 1 and not args.mavlink:
            raise ValueError("--vehicles needs --mavlink (fleet flights go over MAVLink)")
        executor = make_executor(workers, args.scheduler, args.scheduler_timeout)
        if args.batch > 1:
            from gcs.campaign.batch import BatchingExecutor

            executor = BatchingExecutor(executor, args.batch)
        if args.vehicles > 1:
            from gcs.campaign.fleet import FleetCampaignExecutor

            executor = FleetCampaignExecutor(executor, args.vehicles)
    except (ValueError, CampaignSetupError) as exc:  # CampaignUsageError is a ValueError too
        print(f"fxt campaign: error: {exc}", file=sys.stderr)
        return exit_codes.USAGE
    tasks = list(preset.tasks)
    # a bar on a terminal, a line per tenth of the tasks elsewhere (CI logs), none with --no-progress
    show = ("bar" if sys.stderr.isatty() else "lines") if args.progress is None else \
        ("bar" if args.progress else "off")
    try:
        with ProgressBar(show, len(tasks), f"{preset.name}: {len(tasks)} tasks") as bar:
            results = executor.run(tasks, bar.advance)
    finally:
        executor.close()
    t_tasks = time.perf_counter() - t_start
    info = {
        "preset": preset.name, "description": preset.description, "tasks": len(tasks), "executor": executor.description,
        "seed": args.seed, "setpoint": args.setpoint, "transport": ("mavlink (lockstep)" + (f", fleets of up to {args.vehicles}" if args.vehicles > 1 else "")
                      if args.mavlink else "in-process"),
        "monte_carlo": preset.monte_carlo, "tasks_wall_s": t_tasks, "python": platform.python_version(),
    }
    written = write_outputs(out, preset, tasks, results, info, figures=not args.no_figures)
    total = time.perf_counter() - t_start
    errors = [r.row for r in results if r.row.get("outcome") == "error"]
    failed = sum(1 for r in results if r.row.get("failed"))
    if args.json:
        print(json.dumps({"out": str(out), "report": written["report"], "csv": written["csv"], "json": written["json"],
                          "figures": written["figures"], "tasks": len(tasks), "errors": len(errors),
                          "failed_runs": failed, "tasks_wall_s": round(t_tasks, 3),
                          "figures_wall_s": round(written["info"]["figures_wall_s"], 3), "wall_s": round(total, 3),
                          "executor": executor.description}, indent=2))
    else:
        print(f"fxt campaign {preset.name}: {len(tasks)} tasks on {executor.description} in {t_tasks:.1f} s; "
              f"figures and report {written['info']['figures_wall_s']:.1f} s; total {total:.1f} s")
        print(f"report:  {written['report']}")
        print(f"metrics: {written['csv']}, {written['json']}")
        if written["figures"]:
            print(f"figures: {', '.join(written['figures'])}")
        if failed:
            print(f"{failed} run(s) failed (crashed, diverged or did not settle): see report.md")
    if errors:
        for r in errors[:10]:
            print(f"fxt campaign: task {r['task_id']} raised {r.get('failure_reason')}", file=sys.stderr)
        return exit_codes.FAILED
    return exit_codes.OK

"""``fxt campaign``: run a preset's task matrix, then write metrics.csv/json, figures and report.md.

Exit status: 0 on success, 2 on bad usage (unknown preset, N <= 0, unreachable scheduler, no
``gcs.fly.fly_scenario`` for --mavlink: all detected before any work starts), 1 if a task raised
an error (its row says which). Failed flights inside a robustness sweep are data, not errors.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

from gcs.campaign.presets import PRESETS, build_preset

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2

__all__ = ["add_campaign_arguments", "run_campaign", "main", "load_fly_scenario", "CampaignUsageError"]


class CampaignUsageError(ValueError):
    """Bad usage found before any work (exit status 2)."""


from sim_vehicle.cli import nonnegative_int, positive_float, positive_int  # noqa: E402  (shared value types)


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
                        "(gcs.fly.fly_scenario) instead of in process; nominal plant only")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures (report and metrics only)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar on stderr (default: when stderr is a terminal)")
    p.add_argument("--json", action="store_true", help="print one JSON object with the outputs and timings")


def load_fly_scenario():
    """``gcs.fly.fly_scenario``: the MAVLink path (lockstep through the bundled emulator) for --mavlink."""
    from gcs.fly import fly_scenario

    return fly_scenario


def _prepare_out(path: str | None, preset: str) -> Path:
    out = Path(path if path else f"campaign-{preset}").expanduser()
    if out.exists() and not out.is_dir():
        raise CampaignUsageError(f"--out {out} exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".fxt-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise CampaignUsageError(f"cannot write to --out {out}: {exc}") from None
    return out


class _Progress:
    """A rich progress bar on stderr (or nothing)."""

    def __init__(self, enabled: bool, total: int, description: str) -> None:
        self._bar = None
        if enabled:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, \
                TimeRemainingColumn

            self._bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                                 TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(),
                                 console=Console(stderr=True), transient=False)
            self._task = self._bar.add_task(description, total=total)

    def __enter__(self):
        if self._bar is not None:
            self._bar.start()
        return self

    def advance(self, n: int = 1) -> None:
        if self._bar is not None:
            self._bar.advance(self._task, n)

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.stop()


def _traces(tasks, results) -> dict:
    out = {}
    for t, r in zip(tasks, results):
        if r.trace is not None and getattr(t, "group", "") == "matrix":
            out[(t.family, t.controller, float(t.payload_g))] = r.trace
    return out


def write_outputs(out: Path, preset, tasks, results, info: dict, figures: bool = True) -> dict:
    """metrics.csv, metrics.json, figures and report.md; returns the paths and timings."""
    from gcs.campaign import report as R

    t0 = time.perf_counter()
    rows = [r.row for r in results]
    csv_path, json_path, md_path = out / "metrics.csv", out / "metrics.json", out / "report.md"
    R.write_csv(csv_path, rows)
    rows_back = R.read_csv(csv_path)  # the report formats exactly what the CSV holds
    names: list[str] = []
    if figures:
        names = make_figures(out, rows_back, _traces(tasks, results), info.get("setpoint", "attitude"))
    info = dict(info, figures_wall_s=time.perf_counter() - t0)
    R.write_json(json_path, info, rows)
    md_path.write_text(R.build_report(rows_back, info, names), encoding="utf-8")
    info["figures_wall_s"] = time.perf_counter() - t0
    return {"csv": str(csv_path), "json": str(json_path), "report": str(md_path), "figures": names, "info": info}


def make_figures(out: Path, rows: list[dict], traces: dict, setpoint: str = "attitude") -> list[str]:
    from gcs.campaign import figures as F
    from gcs.campaign import report as R

    names: list[str] = []
    matrix = [r for r in rows if r.get("group") == "matrix"]
    controllers = list(dict.fromkeys(r["controller"] for r in matrix))
    payloads = sorted({r["payload_g"] for r in matrix})
    for p in payloads:
        paper = {c: traces[("paper", c, p)] for c in controllers if ("paper", c, p) in traces}
        if paper and ("fxt" in paper or "pid" in paper):
            names.append(F.paper_figure(out, p, paper, setpoint))
    if matrix:
        names.append(F.summary_figure(out, rows, controllers, payloads))
        names.append(F.steps_figure(out, traces, controllers, payloads))
        heavy = max(payloads)
        chatter = {c: traces[("paper", c, heavy)] for c in controllers if ("paper", c, heavy) in traces}
        names.append(F.chattering_figure(out, rows, chatter, controllers))
    if any(r.get("group") == "evidence" for r in rows):
        names.append(F.evidence_figure(out, rows))
    costs = R.tuning_costs(rows)
    if costs:
        names.append(F.tuning_figure(out, costs))
    robust_controllers = list(dict.fromkeys(r["controller"] for r in rows if r.get("group") in ("sweep", "montecarlo")))
    for fn in (F.robustness_figure, F.monte_carlo_figure):
        name = fn(out, rows, robust_controllers)
        if name:
            names.append(name)
    return names


def run_campaign(args: argparse.Namespace) -> int:
    """Run ``fxt campaign`` from parsed arguments (see add_campaign_arguments); returns the exit status."""
    from gcs.campaign.executors import CampaignSetupError, make_executor

    t_start = time.perf_counter()
    try:
        preset = build_preset(args.preset, monte_carlo=args.monte_carlo, seed=args.seed, mavlink=args.mavlink,
                              setpoint=args.setpoint)
        out = _prepare_out(args.out, args.preset)
        workers = args.workers
        executor = make_executor(workers, args.scheduler, args.scheduler_timeout)
    except (ValueError, CampaignSetupError) as exc:  # CampaignUsageError is a ValueError too
        print(f"fxt campaign: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    tasks = list(preset.tasks)
    show = sys.stderr.isatty() if args.progress is None else bool(args.progress)
    try:
        with _Progress(show, len(tasks), f"{preset.name}: {len(tasks)} tasks") as bar:
            results = executor.run(tasks, bar.advance)
    finally:
        executor.close()
    t_tasks = time.perf_counter() - t_start
    info = {
        "preset": preset.name, "description": preset.description, "tasks": len(tasks), "executor": executor.description,
        "seed": args.seed, "setpoint": args.setpoint, "transport": "mavlink (lockstep)" if args.mavlink else "in-process",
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
        return EXIT_FAILED
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """Standalone entry (``python -m gcs.campaign``); ``fxt campaign`` is the same through gcs.cli."""
    parser = argparse.ArgumentParser(prog="fxt campaign", description=__doc__.splitlines()[0])
    add_campaign_arguments(parser)
    return run_campaign(parser.parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

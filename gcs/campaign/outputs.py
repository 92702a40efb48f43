"""What a campaign writes: the output folder, metrics.csv/json, figures and report.md; its progress bar."""

from __future__ import annotations

import time
from pathlib import Path

from gcs.campaign import figures as F
from gcs.campaign import report as R


class CampaignUsageError(ValueError):
    """Bad usage found before any work (exit status 2)."""


def prepare_out(path: str | None, preset: str) -> Path:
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


class ProgressLines:
    """Progress as plain lines on a stream that is not a terminal (CI logs, ``| tee``): one line per
    tenth of the tasks (and the last), each with the count, the elapsed time and an ETA from the mean
    rate so far. ``clock`` returns seconds (injected by tests)."""

    def __init__(self, total: int, description: str, stream=None, clock=time.monotonic, parts: int = 10) -> None:
        import sys

        self._stream = stream if stream is not None else sys.stderr
        self._clock = clock
        self._total = max(0, int(total))
        self._description = description
        self._every = max(1, -(-self._total // max(1, parts)))  # ceil(total / parts)
        self._done = 0
        self._t0 = clock()

    def advance(self, n: int = 1) -> None:
        before, self._done = self._done, self._done + n
        if self._done // self._every == before // self._every and self._done < self._total:
            return
        elapsed = self._clock() - self._t0
        left = self._total - self._done
        eta = f"eta {elapsed / self._done * left:.0f} s" if self._done and left > 0 else "done"
        print(f"{self._description}: {self._done}/{self._total} ({100.0 * self._done / max(1, self._total):.0f} %), "
              f"{elapsed:.0f} s, {eta}", file=self._stream, flush=True)


class ProgressBar:
    """A rich progress bar on stderr (``mode`` "bar"), plain lines (``"lines"``, for logs), or nothing."""

    def __init__(self, mode: str | bool, total: int, description: str) -> None:
        self._bar = None
        self._lines = None
        mode = {True: "bar", False: "off"}.get(mode, mode)  # the old boolean form
        if mode == "lines":
            self._lines = ProgressLines(total, description)
        elif mode == "bar":
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, \
                TimeRemainingColumn

            self._bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                                 TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(),
                                 console=Console(stderr=True), transient=False)
            self._task = self._bar.add_task(description, total=total)
        elif mode != "off":
            raise ValueError(f"progress mode {mode!r}: bar, lines or off")

    def __enter__(self):
        if self._bar is not None:
            self._bar.start()
        return self

    def advance(self, n: int = 1) -> None:
        if self._bar is not None:
            self._bar.advance(self._task, n)
        elif self._lines is not None:
            self._lines.advance(n)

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


def figure_jobs(out: Path, rows: list[dict], traces: dict, setpoint: str = "attitude") -> list[tuple]:
    """The report's figures as (function name in gcs.campaign.figures, args) jobs, in report order;
    each job gets only the rows and traces its figure draws."""
    jobs: list[tuple] = []
    matrix = [r for r in rows if r.get("group") == "matrix"]
    controllers = list(dict.fromkeys(r["controller"] for r in matrix))
    payloads = sorted({r["payload_g"] for r in matrix})
    for p in payloads:
        paper = {c: traces[("paper", c, p)] for c in controllers if ("paper", c, p) in traces}
        if paper and ("fxt" in paper or "pid" in paper):
            jobs.append(("paper_figure", (out, p, paper, setpoint)))
    if matrix:
        jobs.append(("summary_figure", (out, rows, controllers, payloads)))
        steps = {k: v for k, v in traces.items() if k[0] != "paper"}
        jobs.append(("steps_figure", (out, steps, controllers, payloads)))
        heavy = max(payloads)
        chatter = {c: traces[("paper", c, heavy)] for c in controllers if ("paper", c, heavy) in traces}
        jobs.append(("chattering_figure", (out, rows, chatter, controllers)))
    if any(r.get("group") == "evidence" for r in rows):
        jobs.append(("evidence_figure", (out, rows)))
    costs = R.tuning_costs(rows)
    if costs:
        jobs.append(("tuning_figure", (out, costs)))
    robust_controllers = list(dict.fromkeys(r["controller"] for r in rows if r.get("group") in ("sweep", "montecarlo")))
    if robust_controllers:
        for name in ("robustness_figure", "monte_carlo_figure"):
            jobs.append((name, (out, rows, robust_controllers)))
    return jobs


def run_figure_job(job: tuple) -> str | None:
    name, args = job
    return getattr(F, name)(*args)


def make_figures(out: Path, rows: list[dict], traces: dict, setpoint: str = "attitude",
                 workers: int | None = None) -> list[str]:
    """Draw the report's figures, ``workers`` processes at a time (default: the CPUs available;
    1 = in this process). Each figure is independent, so they render side by side on a pool
    (matplotlib's drawing is the cost: ~1-2 s a figure) and the names come back in report order."""
    from gcs.campaign.executors import default_workers

    jobs = figure_jobs(out, rows, traces, setpoint)
    workers = default_workers() if workers is None else workers
    workers = max(1, min(workers, len(jobs)))
    if workers == 1:
        names = [run_figure_job(j) for j in jobs]
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # spawn, as the task pool: no fork of a process that holds threads; longest (paper) first
        with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            names = list(pool.map(run_figure_job, jobs))
    return [n for n in names if n]

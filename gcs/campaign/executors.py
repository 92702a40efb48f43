"""Where a campaign's tasks run: in this process, a local process pool, or a Dask cluster.

All three run the same pure ``gcs.campaign.tasks.run_task`` on the same specs (a FlightBatch of
gcs.campaign.batch is one spec: one pool or Dask task) and return the results in task order, so a
campaign's rows do not depend on where it ran. Dask is optional (``pip install 'fxt[cluster]'``)
and imported only when a scheduler address is given.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Protocol

from gcs.campaign.tasks import TaskResult, run_task

__all__ = ["CampaignSetupError", "Executor", "SerialExecutor", "LocalExecutor", "DaskExecutor", "make_executor",
           "default_workers"]

Progress = Callable[[int], None]  # called with the number of tasks just finished


def _tasks_in(result) -> int:
    """How many tasks a result finishes: a FlightBatch's is the list of its tasks' results."""
    return len(result) if isinstance(result, list) else 1


class CampaignSetupError(ValueError):
    """The executor cannot be set up (bad worker count, Dask missing, scheduler unreachable)."""


class Executor(Protocol):
    description: str

    def run(self, tasks: Sequence, progress: Progress | None = None) -> list[TaskResult]: ...

    def close(self) -> None: ...


def default_workers() -> int:
    """The CPUs this process may use (affinity-aware), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _order(tasks: Sequence) -> list[int]:
    """Longest first, so the pool does not end waiting on one long task."""
    return sorted(range(len(tasks)), key=lambda i: -float(getattr(tasks[i], "cost_s", 1.0)))


class SerialExecutor:
    """Every task in this process, in order (``--workers 1``; also what tests monkeypatch)."""

    description = "serial (this process)"

    def run(self, tasks: Sequence, progress: Progress | None = None) -> list[TaskResult]:
        out = []
        for t in tasks:
            out.append(run_task(t))
            if progress:
                progress(_tasks_in(out[-1]))
        return out

    def close(self) -> None:
        pass


class LocalExecutor:
    """A ProcessPoolExecutor of ``workers`` fresh interpreters (spawn: the same start-up as a
    Dask worker, and no fork of a process that holds threads)."""

    def __init__(self, workers: int) -> None:
        if not (isinstance(workers, int) and workers > 0):
            raise CampaignSetupError(f"--workers must be an integer > 0, got {workers!r}")
        self.workers = workers
        self.description = f"local process pool, {workers} workers"

    def run(self, tasks: Sequence, progress: Progress | None = None) -> list[TaskResult]:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        results: list[TaskResult | None] = [None] * len(tasks)
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx) as pool:
            futures = {pool.submit(run_task, tasks[i]): i for i in _order(tasks)}
            for fut in as_completed(futures):
                results[futures[fut]] = fut.result()
                if progress:
                    progress(_tasks_in(results[futures[fut]]))
        return results  # type: ignore[return-value]

    def close(self) -> None:
        pass


class DaskExecutor:
    """The same tasks on a Dask distributed cluster (``distributed.Client(address)``).

    Connecting happens here, so an unreachable scheduler is reported before any work starts. The
    workers must have fxt installed (the same version: they import gcs.campaign.tasks).
    """

    def __init__(self, address: str, timeout_s: float = 10.0) -> None:
        try:
            from distributed import Client
        except ImportError:
            raise CampaignSetupError(
                "--scheduler needs Dask distributed: pip install 'fxt[cluster]' (dask[distributed])"
            ) from None
        if not isinstance(address, str) or "://" not in address:
            raise CampaignSetupError(f"--scheduler must be an address like tcp://HOST:PORT, got {address!r}")
        try:
            self.client = Client(address, timeout=timeout_s, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise CampaignSetupError(f"cannot reach the Dask scheduler at {address} within {timeout_s:g} s: "
                                     f"{type(exc).__name__}: {exc}") from None
        n = self._n_workers()
        if n == 0:  # tasks would wait forever: say so now
            try:
                self.client.wait_for_workers(1, timeout=timeout_s)
            except (TimeoutError, OSError):
                self.client.close()
                raise CampaignSetupError(f"the Dask scheduler at {address} has no workers (waited {timeout_s:g} s); "
                                         "start some with: dask worker " + address) from None
            n = self._n_workers()
        self.description = f"Dask cluster at {address} ({n} workers)"

    def _n_workers(self) -> int:
        try:
            return len(self.client.scheduler_info(n_workers=-1).get("workers", {}))
        except TypeError:  # older distributed: no n_workers argument
            return len(self.client.scheduler_info().get("workers", {}))

    def run(self, tasks: Sequence, progress: Progress | None = None) -> list[TaskResult]:
        from distributed import as_completed

        import uuid

        run_id = uuid.uuid4().hex[:12]
        order = _order(tasks)
        futures = [self.client.submit(run_task, tasks[i], pure=False, key=f"fxt-campaign-{run_id}-{i}") for i in order]
        index = {f.key: i for f, i in zip(futures, order)}
        results: list[TaskResult | None] = [None] * len(tasks)
        for fut in as_completed(futures, loop=self.client.loop):  # not the default client: we set none
            results[index[fut.key]] = fut.result()
            if progress:
                progress(_tasks_in(results[index[fut.key]]))
        return results  # type: ignore[return-value]

    def close(self) -> None:
        self.client.close()


def make_executor(workers: int | None = None, scheduler: str | None = None,
                  scheduler_timeout_s: float = 10.0) -> Executor:
    """Dask if ``scheduler`` is given, else a local pool of ``workers`` (default: the CPUs), or
    this process for ``workers == 1``. Raises CampaignSetupError before any work on bad input."""
    if workers is not None and not (isinstance(workers, int) and workers > 0):
        raise CampaignSetupError(f"--workers must be an integer > 0, got {workers!r}")
    if scheduler:
        return DaskExecutor(scheduler, scheduler_timeout_s)
    n = workers if workers is not None else default_workers()
    return SerialExecutor() if n == 1 else LocalExecutor(n)

"""``fxt campaign --batch N``: the in-process flights that share a scenario run as batches of up to
N, one batch per pool or Dask task (issue 14).

A batch (:class:`gcs.campaign.presets.FlightBatch`) loads its scenario once and flies its flights
in one compiled call (gcs.simulate.run_simulations: gcs.flight.closed_loop.run_closed_loop_batch,
vehicle after vehicle, each on its own arrays), so its rows are those of the tasks run alone. What
it saves is per-task overhead: the scenario load and check, a pool or Dask submission and its
pickling, a kernel call from Python. :class:`BatchingExecutor` wraps another executor the way the
fleet executor does: it hands it batches (and every other task as it is) and returns one result
per original task, in order.
"""

from __future__ import annotations

from collections.abc import Sequence

from gcs.campaign.presets import FlightBatch, FlightTask
from gcs.campaign.tasks import TaskResult

__all__ = ["BatchingExecutor", "batch_tasks"]


def _key(task: FlightTask) -> tuple:
    """Tasks with the same key fly the same references on the same control grid."""
    return (task.scenario, task.duration_s)


def batch_tasks(tasks: Sequence, size: int) -> tuple[list, list[list[int]]]:
    """(items to run, the task indices behind each item): in-process FlightTasks that share a
    scenario and duration in FlightBatches of up to ``size``, in task order; every other task
    (MAVLink flights, reaching comparisons, a lone flight) as it is."""
    if not (isinstance(size, int) and size >= 1):
        raise ValueError(f"--batch must be an integer >= 1, got {size!r}")
    by_key: dict[tuple, list[int]] = {}
    singles: list[int] = []
    for i, t in enumerate(tasks):
        if isinstance(t, FlightTask) and t.transport == "inprocess" and size > 1:
            by_key.setdefault(_key(t), []).append(i)
        else:
            singles.append(i)
    groups = [idx[k:k + size] for idx in by_key.values() for k in range(0, len(idx), size)]
    groups += [[i] for i in singles]
    groups.sort(key=lambda g: g[0])
    items = [FlightBatch(tuple(tasks[i] for i in g)) if len(g) > 1 else tasks[g[0]] for g in groups]
    return items, groups


class BatchingExecutor:
    """Batches for the in-process flights that share a scenario, ``inner`` runs them (see the module
    docstring); one result per task, in task order."""

    def __init__(self, inner, size: int) -> None:
        batch_tasks([], size)  # validates size
        self.inner = inner
        self.size = size
        self.description = f"{inner.description}, in-process flights in batches of up to {size}"

    def run(self, tasks: Sequence, progress=None) -> list[TaskResult]:
        items, groups = batch_tasks(tasks, self.size)
        results: list[TaskResult | None] = [None] * len(tasks)
        for g, r in zip(groups, self.inner.run(items, progress)):  # a batch's result: its tasks' list
            for i, one in zip(g, r if isinstance(r, list) else [r]):
                results[i] = one
        return results  # type: ignore[return-value]

    def close(self) -> None:
        self.inner.close()

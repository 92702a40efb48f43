"""Campaign batches (gcs.campaign.batch, ``fxt campaign --batch N``): the in-process flights that
share a scenario run as one task and one compiled call, and every row is the row of the task run
alone (compared exactly: the batch flies the same kernels on the same inputs)."""

import json
from dataclasses import replace

import pytest

from gcs.campaign.batch import BatchingExecutor, batch_tasks
from gcs.campaign.executors import SerialExecutor
from gcs.campaign.presets import FlightBatch, FlightTask, ReachingTask, build_preset
from gcs.campaign.tasks import run_batch, run_task


def _same(a, b) -> bool:
    return json.dumps(a.row, sort_keys=True, default=repr) == json.dumps(b.row, sort_keys=True, default=repr)


def _sample():
    paper = build_preset("paper").tasks
    flights = [t for t in paper if isinstance(t, FlightTask)]
    # the paper matrix (payloads x controllers, one scenario), derived JSON scenarios, a noisy run
    return ([t for t in flights if t.family == "paper"][:6] + [t for t in flights if t.family == "reach-step"][:4]
            + [t for t in flights if t.noise_scale > 0][:2])


def test_a_batch_gives_each_task_its_own_row():
    tasks = _sample()
    alone = [run_task(t) for t in tasks]
    together = run_batch(FlightBatch(tuple(tasks)))
    assert len(together) == len(tasks)
    assert all(_same(a, b) for a, b in zip(alone, together))
    assert [r.row["task_id"] for r in together] == [t.task_id for t in tasks]


def test_traces_and_error_rows_are_those_of_the_task_alone():
    good = replace(_sample()[0], keep_trace=True)
    bad = replace(good, task_id="bad", plant=(("max_thrust_x_hover", 0.5),))  # VehicleParams: cannot hover
    alone = [run_task(good), run_task(bad)]
    together = run_batch(FlightBatch((good, bad)))
    assert together[1].row["outcome"] == "error" and _same(alone[1], together[1])
    assert _same(alone[0], together[0])
    assert alone[0].trace.keys() == together[0].trace.keys()
    assert all((alone[0].trace[k] == together[0].trace[k]).all() for k in alone[0].trace)


def test_tasks_are_batched_by_scenario_and_size_and_others_pass_through():
    flights = _sample()
    reaching = ReachingTask(task_id="r", group="evidence", law="fxt", switching="sat", s0=1.0)
    mavlink = replace(flights[0], task_id="m", transport="mavlink")
    tasks = [*flights, reaching, mavlink]
    items, groups = batch_tasks(tasks, 4)
    assert sorted(i for g in groups for i in g) == list(range(len(tasks)))
    for item, g in zip(items, groups):
        if isinstance(item, FlightBatch):
            assert 1 < len(item.tasks) <= 4 and len({(t.scenario, t.duration_s) for t in item.tasks}) == 1
            assert list(item.tasks) == [tasks[i] for i in g]
        else:
            assert len(g) == 1 and item is tasks[g[0]]
    assert any(item is reaching for item in items) and any(item is mavlink for item in items)
    items1, _ = batch_tasks(tasks, 1)
    assert items1 == tasks
    with pytest.raises(ValueError, match="--batch"):
        batch_tasks(tasks, 0)


def test_the_batching_executor_returns_one_row_per_task_in_order_and_counts_tasks():
    tasks = _sample() + [ReachingTask(task_id="r", group="evidence", law="linear", switching="sat", s0=1.0)]
    done = []
    rows = BatchingExecutor(SerialExecutor(), 5).run(tasks, done.append)
    assert [r.row["task_id"] for r in rows] == [t.task_id for t in tasks]
    assert sum(done) == len(tasks)
    assert all(_same(a, b) for a, b in zip(rows, SerialExecutor().run(tasks)))

"""``fxt campaign --mavlink --vehicles N`` (issue 15): a scenario's payload variants flown as one fleet
flight over MAVLink (one emulator process serving N vehicles, N loops on one event loop, lockstep)
instead of one flight after the other.

:class:`FleetCampaignExecutor` wraps another executor: the MAVLink flight tasks that differ only in
their payload (same scenario family, controller, setpoint, seed, duration) are flown together, up
to N at a time, each vehicle in its slot of a line; every other task goes to the wrapped executor.
Each vehicle's result becomes its task's row exactly as a single flight's does
(:mod:`gcs.campaign.tasks`), plus the fleet's ``fleet_vehicles``, ``fleet_system_id`` and the
smallest inter-vehicle distance of its flight.
"""

from __future__ import annotations

import asyncio
from collections import defaultdict
from typing import Sequence

from gcs.campaign.presets import FlightTask
from gcs.campaign.tasks import TaskResult, _base_row, flight_result, resolve_scenario
from gcs.flight.fleet import FleetPlan, fly_fleet_async
from gcs.flight.options import FlightOptions

__all__ = ["FleetCampaignExecutor", "fleet_groups"]


def _key(task: FlightTask) -> tuple:
    return (task.family, task.scenario if task.family != "paper" else "paper", task.controller, task.setpoint,
            task.seed, task.duration_s, task.noise_scale, task.plant, task.pid_pole)


def fleet_groups(tasks: Sequence, vehicles: int) -> tuple[list[list[int]], list[int]]:
    """(groups of task indices flown together, indices of the other tasks). A group holds MAVLink
    flight tasks that differ only in payload, at most ``vehicles`` of them; a lone task stays single."""
    by_key: dict[tuple, list[int]] = defaultdict(list)
    others: list[int] = []
    for i, t in enumerate(tasks):
        if isinstance(t, FlightTask) and t.transport == "mavlink" and t.pid_pole is None:
            by_key[_key(t)].append(i)
        else:
            others.append(i)
    groups: list[list[int]] = []
    for idx in by_key.values():
        for k in range(0, len(idx), vehicles):
            chunk = idx[k:k + vehicles]
            if len(chunk) > 1:
                groups.append(chunk)
            else:
                others.extend(chunk)
    return groups, sorted(others)


def _row(task: FlightTask, scenario, result, system_id: int, n: int, fleet: dict) -> TaskResult:
    return flight_result(task, scenario, result, {"fleet_vehicles": n, "fleet_system_id": system_id,
                                                  "fleet_min_separation_m": fleet.get("min_separation_m")})


def _error_row(task: FlightTask, reason: str) -> TaskResult:
    row = _base_row(task)
    row.update({"outcome": "error", "failed": True, "failure_reason": reason})
    return TaskResult(row=row)


def fly_group(tasks: list[FlightTask]) -> list[TaskResult]:
    """One fleet flight of ``tasks`` (payload variants): one row per task."""
    scenarios = [resolve_scenario(t) for t in tasks]
    t0 = tasks[0]
    opts = FlightOptions(sim=True, lockstep=True, controller=t0.controller, setpoint=t0.setpoint, seed=t0.seed,
                         verbose=False)
    plan = FleetPlan(vehicles=len(tasks), formation="line", spacing_m=2.0)
    try:
        out = asyncio.run(fly_fleet_async(scenarios[0], opts, plan, per_vehicle=scenarios))
    except Exception as exc:  # noqa: BLE001 - every task of the group gets the error in its row
        return [_error_row(t, f"fleet flight: {type(exc).__name__}: {exc}") for t in tasks]
    results = []
    for t, sc, rep in zip(tasks, scenarios, out.vehicles):
        if rep.outcome is None:
            results.append(_error_row(t, f"fleet vehicle {rep.system_id}: {rep.error}"))
        else:
            results.append(_row(t, sc, rep.outcome.result, rep.system_id, len(tasks), out.distances))
    return results


class FleetCampaignExecutor:
    """Fleet flights for the payload variants, ``inner`` for the rest (see the module docstring)."""

    def __init__(self, inner, vehicles: int) -> None:
        if not (isinstance(vehicles, int) and vehicles >= 2):
            raise ValueError(f"--vehicles must be >= 2 for fleet flights, got {vehicles!r}")
        self.inner = inner
        self.vehicles = vehicles
        self.description = f"fleet flights of up to {vehicles} vehicles over MAVLink; others on {inner.description}"

    def run(self, tasks: Sequence, progress=None) -> list[TaskResult]:
        groups, others = fleet_groups(tasks, self.vehicles)
        results: list[TaskResult | None] = [None] * len(tasks)
        for g in groups:
            for i, r in zip(g, fly_group([tasks[i] for i in g])):
                results[i] = r
            if progress:
                progress(len(g))
        if others:
            for i, r in zip(others, self.inner.run([tasks[i] for i in others], progress)):
                results[i] = r
        return results  # type: ignore[return-value]

    def close(self) -> None:
        self.inner.close()


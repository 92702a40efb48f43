"""A fleet flight (``fxt fly --vehicles N``, issue 15): one scenario flown by N vehicles at once, each in
its formation slot with its own payload, each with its own flight (the same
:func:`gcs.flight.headless._fly_with_session` a single ``fxt fly`` runs: its own session, 200 Hz
loop, cascade, log) as a task on this one event loop.

Vehicle i follows the PX4 multi-instance convention: system id ``first_system_id + i``, reached on
``--connect``'s port + i (14540 + i). With ``--sim`` one bundled emulator process serves the N
vehicles (``fxt sim --vehicles N``), spawned in their formation slots. The report holds every
vehicle's summary, the fleet's worst case of the main figures (which vehicle), and the
inter-vehicle distances: the smallest separation while all are airborne, the formation error (how
far each pair's distance strays from its slots' distance) while all fly the scenario.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import math
import os
import random
import socket
import subprocess
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable

from gcs import exit_codes
from gcs.flight.formation import FORMATIONS, formation_slots, nominal_distances, vehicle_scenario
from gcs.flight.headless import SetupFailed, _fly_with_session, _say
from gcs.flight.interrupts import Interrupts
from gcs.flight.launch import VehicleLink, _close_link, server_config, sim_argv
from gcs.flight.options import FlightOptions
from gcs.flight.phases import Phase
from gcs.flight.result import FlightOutcome
from gcs.flight.setup import signing_config
from gcs.scenarios import Scenario
from gcs.tlog import TlogWriter
from link.precise_sleep import precise_sleep_available
from link.session import VehicleSession, VehicleTimeout
from sim_vehicle.cli import start_sim_subprocess
from sim_vehicle.fleet import MAX_VEHICLES, instance_url

__all__ = ["FleetPlan", "FleetOutcome", "VehicleReport", "fly_fleet_async", "WORST_METRICS"]

# (summary path, label): the fleet's worst case is the largest value over the vehicles
WORST_METRICS = (
    (("altitude", "rms_m"), "altitude_rms_m"),
    (("altitude", "max_abs_m"), "altitude_max_abs_m"),
    (("yaw", "rms_deg"), "yaw_rms_deg"),
    (("position", "xy_rms_m"), "xy_rms_m"),
    (("loop", "period_p95_ms"), "loop_period_p95_ms"),
    (("loop", "period_p99_ms"), "loop_period_p99_ms"),
    (("link", "loss_pct"), "link_loss_pct"),
)
# exit status of the fleet: the most serious of the vehicles'
_SEVERITY = {exit_codes.OK: 0, exit_codes.DEGRADED: 1, exit_codes.FAILED: 2, exit_codes.USAGE: 3,
             exit_codes.VEHICLE_ARMED: 4, exit_codes.INTERRUPTED: 5}
FLEET_SPIN_S = 0.0  # each fleet loop's busy-wait before its deadline where no timerfd (a single flight: 0.5 ms)
_AIRBORNE_M = 0.5  # distances are taken while every vehicle is above this altitude
_SAMPLE_S = 0.05  # of vehicle time between two distance samples
_MAX_GAP_MS = 30  # a position is interpolated only between two samples at most this far apart
_HISTORY_MAX = 4096  # samples kept per vehicle (lockstep clocks of one emulator stay < 1 s apart)
_POLL_S = 0.02  # of wall time between two distance passes (the samples are recorded as they arrive)


@dataclass(frozen=True)
class FleetPlan:
    """Who flies where: ``vehicles`` N, the ``formation`` (line, grid, circle) with neighbours
    ``spacing_m`` apart, ``payloads_g`` per vehicle (None: the scenario's), ``spawn_ne`` each vehicle's
    local-frame origin in the fleet frame (None: its slot, where ``--sim`` spawns it), the first
    vehicle's system id."""

    vehicles: int
    formation: str = "line"
    spacing_m: float = 2.0
    payloads_g: tuple[float, ...] | None = None
    spawn_ne: tuple[tuple[float, float], ...] | None = None
    first_system_id: int = 1

    def __post_init__(self) -> None:
        n = self.vehicles
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_VEHICLES:
            raise ValueError(f"--vehicles must be 1..{MAX_VEHICLES}, got {n!r}")
        if self.formation not in FORMATIONS:
            raise ValueError(f"--formation must be one of {', '.join(FORMATIONS)}, got {self.formation!r}")
        formation_slots(self.formation, n, self.spacing_m)  # checks the spacing
        if self.payloads_g is not None and len(self.payloads_g) not in (1, n):
            raise ValueError(f"--payload-g: {len(self.payloads_g)} values for {n} vehicles "
                             f"(give one value, or one per vehicle)")
        if self.spawn_ne is not None and len(self.spawn_ne) != n:
            raise ValueError(f"--spawn: {len(self.spawn_ne)} positions for {n} vehicles (one per vehicle)")
        s = self.first_system_id
        if isinstance(s, bool) or not isinstance(s, int) or not 1 <= s <= 255 - n:
            raise ValueError(f"--sysid {s!r}: system ids {s}..{s + n - 1} must be within 1..254")

    @property
    def slots(self) -> list[tuple[float, float]]:
        return formation_slots(self.formation, self.vehicles, self.spacing_m)

    @property
    def spawns(self) -> list[tuple[float, float]]:
        return list(self.spawn_ne) if self.spawn_ne is not None else self.slots

    def payload_g(self, i: int, scenario: Scenario) -> float | None:
        if self.payloads_g is None:
            return None
        return self.payloads_g[0] if len(self.payloads_g) == 1 else self.payloads_g[i]


@dataclass
class VehicleReport:
    """One vehicle of a fleet flight: its id, slot, spawn and what its flight reported (or why not)."""

    system_id: int
    slot_ne: tuple[float, float]
    spawn_ne: tuple[float, float]
    outcome: FlightOutcome | None = None
    error: str = ""
    exit_code: int = exit_codes.OK

    def summary(self) -> dict:
        head = {"system_id": self.system_id, "slot_ne_m": list(self.slot_ne), "spawn_ne_m": list(self.spawn_ne),
                "exit_code": self.exit_code}
        if self.outcome is None:
            return {**head, "outcome": "failed", "error": self.error}
        return {**head, **self.outcome.result.summary()}


@dataclass
class FleetOutcome:
    """The fleet flight: every vehicle's report, the distances, the exit status (the most serious)."""

    scenario: Scenario
    plan: FleetPlan
    vehicles: list[VehicleReport]
    distances: dict = field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        return max((v.exit_code for v in self.vehicles), key=lambda c: _SEVERITY.get(c, 2), default=exit_codes.OK)

    def worst(self) -> dict:
        out: dict[str, Any] = {}
        summaries = [(v.system_id, v.summary()) for v in self.vehicles]
        for path, label in WORST_METRICS:
            best = None
            for sid, s in summaries:
                val: Any = s
                for k in path:
                    val = val.get(k) if isinstance(val, dict) else None
                if isinstance(val, (int, float)) and math.isfinite(val) and (best is None or val > best[0]):
                    best = (float(val), sid)
            out[label] = None if best is None else {"value": best[0], "system_id": best[1]}
        return out

    def summary(self) -> dict:
        vehicles = [v.summary() for v in self.vehicles]
        outcomes = [v.get("outcome") for v in vehicles]
        fleet_outcome = "failed" if "failed" in outcomes else "degraded" if "degraded" in outcomes else "ok"
        return {
            "fleet": {
                "scenario": self.scenario.name, "vehicles": self.plan.vehicles, "formation": self.plan.formation,
                "spacing_m": self.plan.spacing_m, "outcome": fleet_outcome, "exit_code": self.exit_code,
                "worst": self.worst(), **self.distances,
            },
            "vehicles": vehicles,
        }


def format_fleet_summary(summary: dict) -> str:
    """The readable form: one row per vehicle, then the fleet's worst case and distances."""
    f = summary["fleet"]

    def num(v, scale=1.0, fmt="{:.1f}"):
        return "-" if not isinstance(v, (int, float)) else fmt.format(v * scale)

    lines = [f"fleet of {f['vehicles']} ({f['formation']}, {f['spacing_m']:g} m): {f['scenario']} -> {f['outcome']}",
             f"{'sysid':>5} {'payload':>8} {'outcome':>9} {'alt rms':>9} {'yaw rms':>8} {'xy rms':>8} {'loop p95':>9}"]
    for v in summary["vehicles"]:
        lines.append(f"{v['system_id']:>5} {num(v.get('payload_g'), 1, '{:.0f}') + ' g':>8} {v.get('outcome', '?'):>9} "
                     f"{num((v.get('altitude') or {}).get('rms_m'), 1e3) + ' mm':>9} "
                     f"{num((v.get('yaw') or {}).get('rms_deg'), 1, '{:.2f}') + '°':>8} "
                     f"{num((v.get('position') or {}).get('xy_rms_m'), 1e3) + ' mm':>8} "
                     f"{num((v.get('loop') or {}).get('period_p95_ms'), 1, '{:.2f}') + ' ms':>9}"
                     + (f"  {v['error']}" if v.get("error") else ""))
    w = f["worst"]
    parts = [f"{k} {d['value']:.4g} (vehicle {d['system_id']})" for k, d in w.items() if d]
    lines.append("worst: " + ", ".join(parts))
    if f.get("min_separation_m") is not None:
        line = (f"min separation {f['min_separation_m']:.2f} m (vehicles {f['min_separation_pair'][0]} and "
                f"{f['min_separation_pair'][1]}, {f['distance_samples']} samples while all airborne)")
        if f.get("formation_error_rms_m") is not None:
            line += (f"; formation error rms {f['formation_error_rms_m'] * 1e3:.0f} mm, max "
                     f"{f['formation_error_max_m'] * 1e3:.0f} mm over {f['formation_samples']} samples while all "
                     f"flew the scenario")
        lines.append(line)
    return "\n".join(lines)


# ---- links ------------------------------------------------------------------------------------

def _vehicle_opts(opts: FlightOptions, plan: FleetPlan, i: int, url: str) -> FlightOptions:
    sid = plan.first_system_id + i
    log_dir = os.path.join(opts.log_dir, f"vehicle-{sid}") if opts.log_dir else None
    # N loops on one event loop: each sleeps to its deadlines on a timerfd (spin_s None), or, where
    # there is none, does not busy-wait (N spins of 0.5 ms would fill the period)
    spin = opts.spin_s if opts.spin_s is not None else (None if precise_sleep_available() else FLEET_SPIN_S)
    return replace(opts, connect_url=url, target_system=sid, label=f" [vehicle {sid}]", log_dir=log_dir,
                   spin_s=spin)


def free_udp_port_block(n: int) -> int:
    """The first of ``n`` consecutive loopback UDP ports free right now (for one emulator's N vehicles)."""
    for _ in range(50):
        base = random.randint(20000, 60000 - n)
        socks = []
        try:
            for i in range(n):
                sk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(sk)
                sk.bind(("127.0.0.1", base + i))
            return base
        except OSError:
            continue
        finally:
            for sk in socks:
                sk.close()
    raise OSError("no free block of UDP ports")


async def _open_sessions(opts: FlightOptions, plan: FleetPlan) -> tuple[list[VehicleSession], list[str]]:
    """One session per vehicle, on --connect's port + i; with the bundled emulator on loopback, N
    consecutive free ports (retried elsewhere when one is taken)."""
    n = plan.vehicles
    for attempt in range(40):
        if opts.launches_emulator:
            base = random.randint(20000, 60000 - n)
            urls = [f"udpin:127.0.0.1:{base + i}" for i in range(n)]
        else:
            urls = [instance_url(opts.connect_url, i) for i in range(n)]
        sessions: list[VehicleSession] = []
        try:
            for i, url in enumerate(urls):
                s = VehicleSession(url, baud=opts.baud, signing=signing_config(opts.signing_key_file),
                                   target_system=plan.first_system_id + i)
                sessions.append(s)
                await s.start()
            return sessions, urls
        except OSError:
            for s in sessions:
                with contextlib.suppress(Exception):
                    await s.close()
            if not opts.launches_emulator or attempt == 39:
                raise
    raise OSError("no free block of UDP ports")  # pragma: no cover


@contextlib.asynccontextmanager
async def open_fleet_links(opts: FlightOptions, plan: FleetPlan, payloads_g: list[float],
                           say: Callable[[str], None] | None = None):
    """The N sessions (and their .tlog files) and, with ``--sim``, one emulator process (or the
    in-process fleet) serving all N; yields the :class:`VehicleLink` list; always cleans up."""
    sessions, urls = await _open_sessions(opts, plan)
    links = [VehicleLink(s, u) for s, u in zip(sessions, urls)]
    proc: subprocess.Popen | None = None
    fleet = None
    try:
        if opts.log_dir:
            for i, link in enumerate(links):
                d = os.path.join(opts.log_dir, f"vehicle-{plan.first_system_id + i}")
                os.makedirs(d, exist_ok=True)
                link.tlog = TlogWriter(os.path.join(d, "flight.tlog"))
                link.session.endpoint.tap = link.tlog.tap
        if opts.launches_emulator:
            base_port = sessions[0].endpoint.local_address[1]
            spawn = json.dumps([[round(n, 6), round(e, 6)] for n, e in plan.spawns])
            grams = ",".join(f"{g:g}" for g in payloads_g)
            launch = opts.launch(base_port, payloads_g[0])
            if opts.sim_in_process:
                from sim_vehicle.fleet import FleetServer, fleet_config

                cfg = fleet_config(server_config(launch), plan.vehicles, payloads_kg=[g * 1e-3 for g in payloads_g],
                                   spawn_ned=[(n, e, 0.0) for n, e in plan.spawns])
                fleet = FleetServer(cfg)
                await fleet.start()
                if say:
                    say(f"started {plan.vehicles} emulated vehicles in process -> ports {base_port}..")
            else:
                argv = sim_argv(launch) + ["--vehicles", str(plan.vehicles), "--payload-g", grams, "--spawn", spawn]
                proc = start_sim_subprocess(argv, stdin=subprocess.DEVNULL)
                if say:
                    say(f"started the bundled emulator with {plan.vehicles} vehicles (pid {proc.pid}) -> "
                        f"ports {base_port}..{base_port + plan.vehicles - 1}")
        yield links
    finally:
        for link in links:
            await _close_link(link)
        if fleet is not None:
            with contextlib.suppress(Exception):
                await fleet.stop()
        if proc is not None:
            proc.terminate()
            try:
                await asyncio.to_thread(proc.wait, 5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


# ---- distances --------------------------------------------------------------------------------

def _position_at(hist: collections.deque, at: int) -> tuple[tuple[float, float, float], bool] | None:
    """The position at vehicle time ``at`` (ms), linear between the two samples around it (dropping
    the ones before them), and whether the vehicle flew the scenario at both; None when no two
    samples at most _MAX_GAP_MS apart bracket it."""
    while len(hist) > 1 and hist[1][0] <= at:
        hist.popleft()
    t0, p0, f0 = hist[0]
    if t0 == at:
        return p0, f0
    if t0 > at or len(hist) < 2:
        return None
    t1, p1, f1 = hist[1]
    if t1 - t0 > _MAX_GAP_MS:
        return None
    w = (at - t0) / (t1 - t0)
    return (p0[0] + w * (p1[0] - p0[0]), p0[1] + w * (p1[1] - p0[1]), p0[2] + w * (p1[2] - p0[2])), f0 and f1


class _DistanceMeter:
    """Inter-vehicle distances in the fleet frame (spawn + local): the smallest separation while
    every vehicle is airborne (take-off and landing included: that is when they may collide), the
    formation error while every vehicle flies the scenario (each lands when its own flight ends)."""

    def __init__(self, sessions: list[VehicleSession], plan: FleetPlan) -> None:
        self.sessions = sessions
        self.spawns = plan.spawns
        self.nominal = nominal_distances(plan.slots)
        self.ids = [plan.first_system_id + i for i in range(plan.vehicles)]
        self.samples = 0
        self.formation_samples = 0
        self.min_sep = math.inf
        self.min_pair: tuple[int, int] | None = None
        self.err_sq = 0.0
        self.err_n = 0
        self.err_max = 0.0
        # every sample each vehicle reported (vehicle ms, fleet-frame position, flying the scenario),
        # oldest first: a poll of the newest one alone misses samples when the event loop is late,
        # and the nearest of the ones seen could lie 15 ms from the instant compared
        self._history: list[collections.deque] = [collections.deque(maxlen=_HISTORY_MAX) for _ in sessions]
        self._in_scenario = [False] * len(sessions)
        self._last_ms: int | None = None  # vehicle time (ms) of the last distance sample
        self._shared_clock: bool | None = None

    def phase_hook(self, k: int) -> Callable[[Phase], None]:
        """The ``on_phase`` hook of vehicle k's flight."""
        def on_phase(phase: Phase) -> None:
            self._in_scenario[k] = phase is Phase.SCENARIO
        return on_phase

    def attach(self) -> None:
        """Record each session's every sample from its reader (``on_sample``); detach() undoes it."""
        for k, (s, (n0, e0)) in enumerate(zip(self.sessions, self.spawns)):
            hist = self._history[k]

            def record(smp, k=k, hist=hist, n0=n0, e0=e0) -> None:
                if not hist or smp.time_boot_ms > hist[-1][0]:
                    hist.append((smp.time_boot_ms, (n0 + smp.x, e0 + smp.y, -smp.z), self._in_scenario[k]))
            s.on_sample = record

    def detach(self) -> None:
        for s in self.sessions:
            s.on_sample = None

    def sample(self) -> None:
        """Take one distance sample per _SAMPLE_S of vehicle time, at instants every vehicle has
        passed, from each vehicle's position interpolated at that instant between the two samples
        around it. Vehicles of one emulator share its clock, and in lockstep each advances at its
        own pace (their clocks 0.3-0.9 s apart at any moment): comparing the newest positions
        compared different instants. Separate autopilots (clocks apart by their boot times) fly in
        real time: their newest positions are compared, one sample per _SAMPLE_S of the first one's
        clock."""
        if any(not hist for hist in self._history):
            return
        ts = [hist[-1][0] for hist in self._history]
        if self._shared_clock is None:
            self._shared_clock = max(ts) - min(ts) < 1000
        step_ms = int(_SAMPLE_S * 1e3)
        if not self._shared_clock:
            newest = [hist[-1] for hist in self._history]
            for hist in self._history:  # only the newest is compared here
                while len(hist) > 1:
                    hist.popleft()
            if self._last_ms is None or not 0 <= ts[0] - self._last_ms < step_ms:
                self._last_ms = ts[0]
                self._add([p for _, p, _ in newest], all(f for _, _, f in newest))
            return
        horizon = min(ts)
        if self._last_ms is None:
            self._last_ms = horizon - step_ms
        while self._last_ms + step_ms <= horizon:
            self._last_ms += step_ms
            at = self._last_ms
            pts, formation = [], True
            for hist in self._history:
                got = _position_at(hist, at)
                if got is None:
                    pts = None
                    break
                pts.append(got[0])
                formation = formation and got[1]
            if pts is not None:
                self._add(pts, formation)

    def _add(self, pts: list[tuple[float, float, float]], formation: bool) -> None:
        """One distance sample from positions of one instant, taken while every vehicle is airborne;
        ``formation``: every vehicle flew the scenario then."""
        if any(h < _AIRBORNE_M for _, _, h in pts):
            return
        self.samples += 1
        self.formation_samples += formation
        for (i, j), d0 in self.nominal.items():
            d = math.dist(pts[i], pts[j])
            if d < self.min_sep:
                self.min_sep, self.min_pair = d, (self.ids[i], self.ids[j])
            if formation:
                e = abs(d - d0)
                self.err_sq += e * e
                self.err_n += 1
                self.err_max = max(self.err_max, e)

    async def run(self) -> None:
        while True:
            self.sample()
            await asyncio.sleep(_POLL_S)

    def report(self) -> dict:
        if len(self.sessions) < 2:
            return {}
        if not self.samples:
            return {"min_separation_m": None, "min_separation_pair": None, "formation_error_rms_m": None,
                    "formation_error_max_m": None, "distance_samples": 0, "formation_samples": 0}
        rms = math.sqrt(self.err_sq / self.err_n) if self.err_n else None
        return {"min_separation_m": self.min_sep, "min_separation_pair": list(self.min_pair),
                "formation_error_rms_m": rms, "formation_error_max_m": self.err_max if self.err_n else None,
                "distance_samples": self.samples, "formation_samples": self.formation_samples}


# ---- the flight -------------------------------------------------------------------------------

async def _fly_one(link: VehicleLink, scenario: Scenario, opts: FlightOptions, report: VehicleReport,
                   interrupts: Interrupts | None, on_phase: Callable[[Phase], None] | None = None) -> None:
    try:
        out = await _fly_with_session(link.session, scenario, opts, payload_via_param=opts.launches_emulator,
                                      interrupts=interrupts, on_phase=on_phase)
        report.outcome = out
        report.exit_code = out.exit_code
    except VehicleTimeout as exc:
        report.error, report.exit_code = str(exc), exit_codes.FAILED
    except SetupFailed as exc:
        report.error, report.exit_code = str(exc), exc.exit_code
    except asyncio.CancelledError:
        report.error, report.exit_code = "interrupted before the flight started", exit_codes.INTERRUPTED
    except Exception as exc:  # one vehicle's failure must not take the others down
        report.error, report.exit_code = f"{type(exc).__name__}: {exc}", exit_codes.FAILED
    if report.error:
        _say(opts, f"error: {report.error}")


async def fly_fleet_async(scenario: Scenario, opts: FlightOptions, plan: FleetPlan, *,
                          interrupts: Interrupts | None = None,
                          per_vehicle: list[Scenario] | None = None) -> FleetOutcome:
    """Fly ``scenario`` with the fleet ``plan``: N flights on this loop, one emulator with ``--sim``.
    ``per_vehicle``: each vehicle's own variant of the scenario instead (a campaign's payload
    variants), in its slot all the same. ValueError (bad usage) for a vehicle whose references leave
    the envelope."""
    slots, spawns = plan.slots, plan.spawns
    bases = per_vehicle if per_vehicle is not None else [scenario] * plan.vehicles
    if len(bases) != plan.vehicles:
        raise ValueError(f"{len(bases)} scenarios for {plan.vehicles} vehicles")
    scenarios = [vehicle_scenario(bases[i], slots[i], spawns[i], plan.payload_g(i, scenario))
                 for i in range(plan.vehicles)]
    payloads = [s.payload_g_at(0.0) for s in scenarios]
    reports = [VehicleReport(plan.first_system_id + i, slots[i], spawns[i]) for i in range(plan.vehicles)]
    say = (lambda text: _say(opts, text))
    async with open_fleet_links(opts, plan, payloads, say=say) as links:
        meter = _DistanceMeter([link.session for link in links], plan)
        meter.attach()
        meter_task = asyncio.create_task(meter.run(), name="fxt-fleet-distances")
        tasks = [asyncio.create_task(_fly_one(link, scenarios[i], _vehicle_opts(opts, plan, i, link.url), reports[i],
                                              interrupts, meter.phase_hook(i)), name=f"fxt-fleet-vehicle-{reports[i].system_id}")
                 for i, link in enumerate(links)]
        try:
            try:
                await asyncio.wait(tasks)
            except asyncio.CancelledError:  # Ctrl-C: every flight lands (each consumes its own cancel)
                task = asyncio.current_task()
                if task is not None:
                    task.uncancel()
                for t in tasks:
                    t.cancel()
                await asyncio.wait(tasks)
        finally:
            meter_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await meter_task
            meter.detach()
    return FleetOutcome(scenario, plan, reports, meter.report())

"""Many emulated vehicles in one process (``fxt sim --vehicles N``, issue 15), as PX4 SITL runs several
instances: instance k has system id k + 1 and its own offboard/API link on port 14540 + k
(``px4 -i k``); one GCS link (14550) carries every vehicle, each sending as its own system id.

A :class:`FleetServer` owns N :class:`~sim_vehicle.mavlink_server.SimServer` (each with its own
physics, personality, parameters such as ``SIM_PAYLOAD_G``, seed and links) and drives them from one
clock task and one housekeeping task, so N vehicles cost one timer on the event loop, not 2N. Each
vehicle's local NED frame has its origin where it spawned (as a PX4 EKF origin at boot); its geodetic
home is shifted by the spawn offset, so GLOBAL_POSITION_INT / HOME_POSITION place the vehicles
apart in one world. Optional vehicle-vehicle collision detection (``collision_radius_m`` > 0): two
vehicles closer than that, not both on the ground, each report ``Collision with vehicle S``
(STATUSTEXT, CRITICAL) once per contact.
"""

from __future__ import annotations

import asyncio
import collections
import json
import math
import os
import time
from dataclasses import dataclass, replace
from typing import Callable, Sequence

from link.transport import MavEndpoint, parse_url
from sim_vehicle.mavlink_server import SimServer, run_until_stopped
from sim_vehicle.personality.common import Event, Severity
from sim_vehicle.server_config import SimServerConfig

__all__ = ["FleetConfig", "FleetServer", "fleet_config", "instance_url", "parse_spawn", "serve_fleet",
           "PX4_OFFBOARD_PORT", "PX4_GCS_PORT", "MAX_VEHICLES"]

PX4_OFFBOARD_PORT = 14540  # instance k: 14540 + k (PX4's mavlink "onboard" link, px4 -i k)
PX4_GCS_PORT = 14550
MAX_VEHICLES = 64
_EARTH_R_M = 6378137.0
_HOUSEKEEPING_S = 0.01
_COLLISION_CHECK_S = 0.02
_YIELD_AFTER_S = 0.002  # one clock turn longer than this yields to the links between vehicles


def instance_url(url: str, k: int) -> str:
    """``url`` with its port moved by ``k`` (instance k of the PX4 convention: 14540 -> 14540 + k).
    ValueError for a serial link (one device cannot carry several instances) or a port past 65535."""
    u = parse_url(url)
    if u.scheme == "serial":
        raise ValueError(f"{url}: a serial link cannot be given to several vehicles (use udp or tcp)")
    if k == 0:
        return url
    if not u.port:
        raise ValueError(f"{url}: port 0 (ephemeral) cannot be numbered per vehicle; give a port")
    port = u.port + k
    if port > 65535:
        raise ValueError(f"{url}: instance {k} would need port {port} > 65535")
    return str(replace(u, port=port))


def parse_spawn(text: str) -> tuple[tuple[float, float, float], ...]:
    """Spawn positions from JSON (the text, or a file holding it): ``[[N, E], [N, E, D], ...]`` in m,
    a common NED frame. ValueError with the reason."""
    raw = text
    if not text.lstrip().startswith("["):
        try:
            with open(text, encoding="utf-8") as f:
                raw = f.read(1 << 20)
        except OSError as exc:
            raise ValueError(f"spawn positions: not a JSON list and not a readable file: {exc}") from None
    try:
        data = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise ValueError(f"spawn positions: bad JSON: {exc}") from None
    if not isinstance(data, list) or not data:
        raise ValueError("spawn positions: expected a non-empty JSON list of [N, E] or [N, E, D] (m)")
    out = []
    for i, p in enumerate(data):
        if not (isinstance(p, list) and len(p) in (2, 3)
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in p)):
            raise ValueError(f"spawn positions: entry {i} must be [N, E] or [N, E, D] finite numbers (m), got {p!r}")
        if any(abs(v) > 10000 for v in p):
            raise ValueError(f"spawn positions: entry {i} is more than 10 km from the origin: {p!r}")
        out.append((float(p[0]), float(p[1]), float(p[2]) if len(p) == 3 else 0.0))
    return tuple(out)


def _shift_home(cfg: SimServerConfig, north_m: float, east_m: float) -> dict[str, float]:
    lat = cfg.home_lat_deg + math.degrees(north_m / _EARTH_R_M)
    lon = cfg.home_lon_deg + math.degrees(east_m / (_EARTH_R_M * math.cos(math.radians(cfg.home_lat_deg))))
    return {"home_lat_deg": lat, "home_lon_deg": ((lon + 180.0) % 360.0) - 180.0}


@dataclass(frozen=True)
class FleetConfig:
    """N vehicles: their server configs (each with its own system id and offboard link, no GCS link of
    its own), their spawn points (m, NED, one common frame), the one GCS link all share (or None) and
    the collision radius (m; 0 = no detection)."""

    vehicles: tuple[SimServerConfig, ...]
    spawn_ned: tuple[tuple[float, float, float], ...]
    gcs_url: str | None = None
    collision_radius_m: float = 0.0

    def __post_init__(self) -> None:
        n = len(self.vehicles)
        if not 1 <= n <= MAX_VEHICLES:
            raise ValueError(f"a fleet has 1..{MAX_VEHICLES} vehicles, got {n}")
        if len(self.spawn_ned) != n:
            raise ValueError(f"{len(self.spawn_ned)} spawn positions for {n} vehicles (one per vehicle)")
        ids = [c.system_id for c in self.vehicles]
        if len(set(ids)) != n:
            raise ValueError(f"system ids must differ, got {ids}")
        endpoints: dict[tuple, str] = {}
        urls = [(f"vehicle {c.system_id}", c.mavlink_url) for c in self.vehicles]
        if self.gcs_url is not None:
            urls.append(("the GCS link", self.gcs_url))
        for who, url in urls:
            u = parse_url(url)
            if u.scheme == "serial":
                key: tuple = ("serial", u.device)
            elif u.scheme in ("udpin", "tcpin"):
                key = ("listen", u.port)  # one bind per port
            else:
                key = ("send", u.host, u.port)  # two vehicles into one app port
            if key in endpoints and key[-1]:
                raise ValueError(f"port clash: {who} ({url}) and {endpoints[key]} use the same "
                                 f"{'device' if key[0] == 'serial' else 'port'}")
            endpoints[key] = f"{who} ({url})"
        for c in self.vehicles:
            if c.gcs_url is not None:
                raise ValueError(f"vehicle {c.system_id}: in a fleet the GCS link is the fleet's (gcs_url)")
        r = self.collision_radius_m
        if not (isinstance(r, (int, float)) and math.isfinite(r) and 0 <= r <= 100):
            raise ValueError(f"collision radius must be in [0, 100] m, got {r!r}")


def fleet_config(base: SimServerConfig, n: int, *, instance: int = 0,
                 payloads_kg: Sequence[float] | None = None,
                 spawn_ned: Sequence[tuple[float, float, float]] | None = None, spacing_m: float = 2.0,
                 gcs_url: str | None = None, collision_radius_m: float = 0.0) -> FleetConfig:
    """Vehicles ``instance`` .. ``instance + n - 1`` of ``base``: instance k gets system id k + 1, the
    offboard link ``base.mavlink_url`` with its port + k, seed + k, ``payloads_kg[i]`` (one value per
    vehicle, or None: base's), spawn ``spawn_ned[i]`` (else a line to the east, ``spacing_m`` apart).
    ValueError for a bad count, list length, port or id."""
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_VEHICLES:
        raise ValueError(f"--vehicles must be 1..{MAX_VEHICLES}, got {n!r}")
    if isinstance(instance, bool) or not isinstance(instance, int) or instance < 0:
        raise ValueError(f"--instance must be an integer >= 0, got {instance!r}")
    if instance + n > 254:
        raise ValueError(f"instances {instance}..{instance + n - 1} need system ids up to {instance + n} > 254")
    if payloads_kg is None:
        payloads_kg = [base.payload_kg] * n
    if len(payloads_kg) != n:
        raise ValueError(f"{len(payloads_kg)} payloads for {n} vehicles (give one value, or one per vehicle)")
    if spawn_ned is None:
        if not (math.isfinite(spacing_m) and 0 <= spacing_m <= 1000):
            raise ValueError(f"--spawn-spacing must be in [0, 1000] m, got {spacing_m!r}")
        spawn_ned = [(0.0, (instance + i) * spacing_m, 0.0) for i in range(n)]
    if len(spawn_ned) != n:
        raise ValueError(f"{len(spawn_ned)} spawn positions for {n} vehicles (one per vehicle)")
    vehicles = []
    for i in range(n):
        k = instance + i
        north, east, _ = spawn_ned[i]
        logs = os.path.join(base.flight_log_dir, f"vehicle-{k + 1}") if base.flight_log_dir else None
        vehicles.append(replace(base, system_id=k + 1, mavlink_url=instance_url(base.mavlink_url, k), gcs_url=None,
                                flight_log_dir=logs,
                                payload_kg=float(payloads_kg[i]), sim=replace(base.sim, seed=base.sim.seed + k),
                                **_shift_home(base, north, east)))
    return FleetConfig(tuple(vehicles), tuple(tuple(map(float, p)) for p in spawn_ned), gcs_url,
                       float(collision_radius_m))


class FleetServer:
    """N emulated vehicles on the running event loop: ``await start()`` ... ``await stop()`` (or
    ``request_stop()`` / every vehicle's duration reached: ``await wait()`` returns then).
    ``servers[i]`` is vehicle i's :class:`SimServer`; ``on_event(server, Event)`` gets every event;
    ``counters`` holds the fleet's own counts (collisions)."""

    def __init__(self, config: FleetConfig, *, on_event: Callable[[SimServer, Event], None] | None = None,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        if not isinstance(config, FleetConfig):
            raise ValueError(f"config must be a FleetConfig, got {type(config).__name__}")
        self.config = config
        self._monotonic = monotonic
        self.gcs_endpoint: MavEndpoint | None = None
        if config.gcs_url is not None:
            first = config.vehicles[0]
            self.gcs_endpoint = MavEndpoint(config.gcs_url, source_system=first.system_id,
                                            source_component=first.component_id, signing=first.signing)
        self.servers: list[SimServer] = []
        for c in config.vehicles:
            server = SimServer(c, monotonic=monotonic, gcs_endpoint=self.gcs_endpoint)
            if on_event is not None:
                server.on_event = (lambda e, _srv=server: on_event(_srv, e))
            self.servers.append(server)
        self.counters: dict[str, int] = collections.defaultdict(int)
        self._contacts: set[tuple[int, int]] = set()
        self._tasks: list[asyncio.Task] = []
        self._stopped: asyncio.Event | None = None
        self._halted = False
        self._running = False

    def __len__(self) -> int:
        return len(self.servers)

    @property
    def running(self) -> bool:
        return self._running

    def open_links(self) -> None:
        """Open every link (the shared GCS link first); on any failure close what was opened and raise."""
        opened: list = []
        try:
            if self.gcs_endpoint is not None:
                self.gcs_endpoint.open()
                opened.append(self.gcs_endpoint)
            for s in self.servers:
                s.open_links()
                opened.append(s)
        except Exception:
            for o in opened:
                if isinstance(o, SimServer):
                    for link in o.links:
                        if link.name != "gcs":
                            link.ep.close()
                    o.links = []
                else:
                    o.close()
            raise

    async def start(self, *, clock: bool = True) -> None:
        if self._running:
            raise RuntimeError("FleetServer already started")
        loop = asyncio.get_running_loop()
        self.open_links()
        self._stopped = asyncio.Event()
        for s in self.servers:
            await s.start(clock=False, housekeeping=False)
        if self.gcs_endpoint is not None:
            self.gcs_endpoint.attach(loop, self._on_gcs_messages)
        self._running = True
        self._tasks = [loop.create_task(self._housekeeping(), name="fxt-fleet-housekeeping")]
        if clock:
            self._tasks.append(loop.create_task(self._clock(), name="fxt-fleet-clock"))
        if self.config.collision_radius_m > 0:
            self._tasks.append(loop.create_task(self._collisions(), name="fxt-fleet-collisions"))

    def _on_gcs_messages(self, msgs: list) -> None:
        """The shared GCS link: every vehicle sees every message (each answers only what is addressed
        to it or to all, as PX4 instances behind one QGC port do)."""
        for s in self.servers:
            link = s.gcs_link
            if link is not None:
                s.handle_messages(link, msgs)

    def request_stop(self) -> None:
        self._halted = True
        for s in self.servers:
            s.request_stop()
        if self._stopped is not None:
            self._stopped.set()

    async def wait(self) -> None:
        if self._stopped is not None:
            await self._stopped.wait()

    async def stop(self) -> None:
        self.request_stop()
        tasks, self._tasks = self._tasks, []
        for t in tasks:
            t.cancel()
        for t in tasks:
            try:
                await t
            except (asyncio.CancelledError, Exception):
                pass
        for s in self.servers:
            await s.stop()
        if self.gcs_endpoint is not None:
            self.gcs_endpoint.close()
        self._running = False

    async def __aenter__(self) -> "FleetServer":
        await self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.stop()

    # ---- the one clock and housekeeping ------------------------------------------------------
    async def _clock(self) -> None:
        mono = self._monotonic
        sleep = asyncio.sleep
        servers = self.servers
        # Independent vehicles (separate SITL instances) do not tick in step: spread their control
        # periods over one period, so their telemetry (and the app's loops phase-locked to it) do not
        # all fall on the same instant.
        now = mono()
        for i, s in enumerate(servers):
            s.pacer.next_deadline_s = now + s.pacer.period_s * i / len(servers)
        while not self._halted:
            t_turn = mono()
            due = t_turn + 0.05
            live = 0
            for s in servers:
                if s._halted:
                    continue
                live += 1
                now = mono()
                d = s.clock_step(now)
                if now + d < due:
                    due = now + d
                if mono() - t_turn > _YIELD_AFTER_S:
                    # a catch-up after a stall: let the links be read between vehicles, or N vehicles'
                    # owed periods would block the loop (and every vehicle's setpoints) at once
                    await sleep(0)
                    t_turn = mono()
            if live == 0:  # every vehicle reached its duration
                self.request_stop()
                return
            await sleep(max(0.0, due - mono()))

    async def _housekeeping(self) -> None:
        while True:
            now = time.monotonic()
            for s in self.servers:
                s.housekeep(now)
            await asyncio.sleep(_HOUSEKEEPING_S)

    # ---- collisions --------------------------------------------------------------------------
    def positions_ned(self) -> list[tuple[float, float, float]]:
        """Each vehicle's true position in the fleet's common frame (spawn + local), m."""
        out = []
        for s, (n0, e0, d0) in zip(self.servers, self.config.spawn_ned):
            b = s.vehicle.truth()
            out.append((n0 + b.x_m, e0 + b.y_m, d0 + b.z_m))
        return out

    def check_collisions(self) -> list[tuple[int, int, float]]:
        """New contacts (i, j, distance m) since the last call; each reported on both vehicles."""
        r = self.config.collision_radius_m
        if r <= 0:
            return []
        pos = self.positions_ned()
        grounded = [s.vehicle.on_ground for s in self.servers]
        new = []
        n = len(pos)
        for i in range(n):
            pi = pos[i]
            for j in range(i + 1, n):
                pj = pos[j]
                d = math.sqrt((pi[0] - pj[0]) ** 2 + (pi[1] - pj[1]) ** 2 + (pi[2] - pj[2]) ** 2)
                key = (i, j)
                if d < r and not (grounded[i] and grounded[j]):
                    if key not in self._contacts:
                        self._contacts.add(key)
                        new.append((i, j, d))
                elif d > 1.5 * r:
                    self._contacts.discard(key)
        for i, j, d in new:
            self.counters["collisions"] += 1
            a, b = self.servers[i], self.servers[j]
            for me, other in ((a, b), (b, a)):
                me.counters["collisions"] += 1
                me._event(Severity.CRITICAL, f"Collision with vehicle {other.config.system_id} ({d:.2f} m)")
                me._flush_events()
        return new

    async def _collisions(self) -> None:
        while True:
            self.check_collisions()
            await asyncio.sleep(_COLLISION_CHECK_S)


async def serve_fleet(config: FleetConfig, *, on_event: Callable[[SimServer, Event], None] | None = None,
                      handle_signals: bool = True,
                      on_started: Callable[[FleetServer], None] | None = None) -> FleetServer:
    """Run a fleet until SIGINT/SIGTERM, ``request_stop()`` or every vehicle's duration; the stopped
    fleet (counters readable)."""
    return await run_until_stopped(FleetServer(config, on_event=on_event), handle_signals=handle_signals,
                                   on_started=on_started)

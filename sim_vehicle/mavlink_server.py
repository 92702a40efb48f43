"""The emulator served over MAVLink 2: one vehicle (sysid 1, compid 1) on one or two links, PX4-like by
default (its personality, :mod:`sim_vehicle.personality`, says which autopilot it imitates).

``SimServer`` owns a ``SimVehicle``, its personality (the autopilot imitated: its commander for
arming, modes, failsafe and land detector, its ``Autopilot`` for TAKEOFF/HOLD/LAND) and the
``ParameterTable``, and talks through
``link.transport.MavEndpoint`` (non-blocking sockets on the asyncio loop). What a client sees is
what reference/mavlink-notes.md ("Checklist for the emulator") asks of a vehicle:

- HEARTBEAT at 1 Hz wall time as a PX4 quadrotor (type 2, autopilot 12), base_mode with
  CUSTOM_MODE_ENABLED (+ SAFETY_ARMED), custom_mode = main << 16 | sub << 24.
- Telemetry streamed unprompted, per link: ATTITUDE, ATTITUDE_QUATERNION and LOCAL_POSITION_NED
  every control period, in that order with the same time_boot_ms (sim time, ms), from
  ``SimVehicle.measure()`` (noisy, delayed); EXTENDED_SYS_STATE, SYS_STATUS, ATTITUDE_TARGET,
  GLOBAL_POSITION_INT and HOME_POSITION at lower rates. SET_MESSAGE_INTERVAL (0 = default,
  -1 = off) and REQUEST_MESSAGE are honoured.
- Commands (COMMAND_LONG and COMMAND_INT): 400 arm/disarm (param1 only; param2 21196 forces),
  176 DO_SET_MODE (param2 main, param3 sub), 22 takeoff, 21 land, 185 flight termination, 511,
  512 (incl. AUTOPILOT_VERSION 148 and HOME_POSITION 242), 520, 410, 246 (DENIED armed, else
  UNSUPPORTED). Target system 0 or ours, component 0 or ours; NaN in unused params is fine. The
  COMMAND_ACK goes back on the link it came from, addressed to the sender.
- Parameters: PARAM_REQUEST_LIST (paced), PARAM_REQUEST_READ by name or index, PARAM_SET always
  answered with PARAM_VALUE (a rejection is explained in STATUSTEXT and leaves the value).
  MAVFTP requests are NAKed so MAVProxy falls back to the parameter protocol at once.
- Setpoints: SET_ATTITUDE_TARGET by type_mask (attitude with yaw angle when the yaw-rate bit is
  set, e.g. MAVSDK's mask 7; attitude with body_yaw_rate when it is clear, our default mask 3;
  body rates when the attitude bit is set) and SET_ACTUATOR_CONTROL_TARGET group 0 (torques +
  thrust), SET_POSITION_TARGET_LOCAL_NED and SET_POSITION_TARGET_GLOBAL_INT (position, velocity,
  acceleration, yaw, as each personality reads them; flown by the onboard position controller,
  echoed as POSITION_TARGET_LOCAL_NED). Every valid setpoint is proof of life for OFFBOARD; it
  is applied only in OFFBOARD.
  Non-finite or unusable setpoints are counted and never applied. One controller per vehicle:
  in OFFBOARD/GUIDED, setpoints from a second (sysid, compid) are refused (STATUSTEXT once). A setpoint that ignores thrust
  (bit 64) is not a setpoint (PX4 PR #27627).
- Missions: the mission, fence and rally plans over the mission protocol, AUTO.MISSION / AUTO,
  the geofence and MAV_CMD_INJECT_FAILURE (sim_vehicle/mission_protocol.py and what it uses);
  MANUAL_CONTROL sticks for POSCTL / ALTCTL (ArduPilot LOITER / ALT_HOLD; manual_protocol.py).
- Flight logs: each armed period recorded as a .tlog (flight_recorder.py, flight_log.py) and served
  over the log protocol (LOG_REQUEST_LIST / DATA / END, LOG_ERASE; log_protocol.py).
- Time: real time paces control periods on absolute monotonic deadlines (period / speed) and
  never replays missed time in bursts: after a stall the owed periods run in one-period sub-steps
  (physics follows real time on the last command) with telemetry for the newest only, counted as
  overruns (one STATUSTEXT per run of late wake-ups, SYS_STATUS errors_count1; sim_vehicle/pacing.py);
  lockstep advances exactly one control period per received setpoint and then sends that
  period's telemetry, and free-runs in (paced) real time after ``lockstep_idle_s`` of wall time
  without setpoints, so failsafes and disarmed idling still progress.

What differs between autopilots (HEARTBEAT, modes, setpoint interpretation, parameters, which
streams start unprompted) is the personality's (:mod:`sim_vehicle.personality`: ``px4`` by default,
``ardupilot`` with ``fxt sim --personality ardupilot``); this module keeps the I/O.
"""

from __future__ import annotations

import asyncio
import collections
import dataclasses
import logging
import math
import time
from typing import Any, Callable

from link.transport import MavEndpoint, mavlink
from sim_vehicle import streams
from sim_vehicle.command_protocol import CommandProtocol
from sim_vehicle.flight_log import DirectoryLogStore, LogStore, MemoryLogStore
from sim_vehicle.flight_recorder import FlightRecorder
from sim_vehicle.log_protocol import LOG_HANDLERS, LogService, log_rules_for
from sim_vehicle.mavftp import ftp_reply
from sim_vehicle.manual_protocol import MANUAL_HANDLERS
from sim_vehicle.mission_protocol import MISSION_HANDLERS, MissionProtocol
from sim_vehicle.pacing import Pacer
from sim_vehicle.px4_streams import PX4_NORMAL_RATES_HZ, PX4_ONBOARD_RATES_HZ, Px4StreamSchedule
from sim_vehicle.param_bindings import build_parameter_table
from sim_vehicle.personality.base import SetpointVerdict
from sim_vehicle.personality.common import Event, Severity
from sim_vehicle.personality.registry import make_personality
from sim_vehicle.server_config import DEFAULT_STREAM_RATES_HZ, PERSONALITIES, STREAM_ORDER, SimServerConfig
from sim_vehicle.vehicle import SimVehicle

__all__ = ["SimServerConfig", "SimServer", "SharedEndpointView", "serve", "DEFAULT_STREAM_RATES_HZ", "PERSONALITIES"]

log = logging.getLogger(__name__)

_ID_ATT = mavlink.MAVLINK_MSG_ID_ATTITUDE  # 30
_ID_ATTQ = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION  # 31
_ID_LPOS = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED  # 32
_ID_GPOS = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT  # 33
_ID_ATT_TGT = mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET  # 83
_ID_EXT = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE  # 245
_ID_SYS = mavlink.MAVLINK_MSG_ID_SYS_STATUS  # 1
_ID_HOME = mavlink.MAVLINK_MSG_ID_HOME_POSITION  # 242
_ID_HB = mavlink.MAVLINK_MSG_ID_HEARTBEAT  # 0
_ID_VERSION = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION  # 148
_ID_GPS = mavlink.MAVLINK_MSG_ID_GPS_RAW_INT  # 24
_ID_VFR = mavlink.MAVLINK_MSG_ID_VFR_HUD  # 74
_ID_ALT = mavlink.MAVLINK_MSG_ID_ALTITUDE  # 141
_ID_BAT = mavlink.MAVLINK_MSG_ID_BATTERY_STATUS  # 147
_ID_POS_TGT = mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED  # 85
_ID_IMU = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU  # 105
_ID_ORBIT = mavlink.MAVLINK_MSG_ID_ORBIT_EXECUTION_STATUS  # 360
_NOT_BUILT = object()  # _send_streams' cache marker (a builder may return None: nothing to send)

# MAV_CMD values handled.
_PARAMS_PER_BURST = 4  # PARAM_REQUEST_LIST pacing: this many per housekeeping period and link
_HOUSEKEEPING_S = 0.01


def _param_id(raw) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\0", 1)[0]


# ---- one link ---------------------------------------------------------------------------------

class SharedEndpointView:
    """One vehicle's side of an endpoint several vehicles share (the fleet's GCS link, as PX4 SITL
    instances share 14550): sends as this vehicle's (sysid, compid) with its own sequence numbers;
    everything else is the endpoint's."""

    __slots__ = ("_ep", "_sys", "_comp", "_seq")

    def __init__(self, ep: MavEndpoint, system_id: int, component_id: int) -> None:
        self._ep = ep
        self._sys = system_id
        self._comp = component_id
        self._seq = 0

    def send(self, msg: Any) -> bool:
        mav = self._ep.mav
        saved = (mav.srcSystem, mav.srcComponent, mav.seq)
        mav.srcSystem, mav.srcComponent, mav.seq = self._sys, self._comp, self._seq
        try:
            return self._ep.send(msg)
        finally:
            self._seq = mav.seq
            mav.srcSystem, mav.srcComponent, mav.seq = saved

    def __getattr__(self, name: str) -> Any:
        return getattr(self._ep, name)


class _Link:
    """One endpoint plus its own stream intervals (in control periods; 0 = off) and param queue."""

    __slots__ = ("name", "ep", "every", "param_queue", "n_peers", "listening", "px4")

    def __init__(self, name: str, ep: MavEndpoint, every: dict[int, int],
                 px4: dict[int, Px4StreamSchedule] | None = None) -> None:
        self.name = name
        self.ep = ep
        self.every = every
        self.px4 = px4  # strict PX4 streams: PX4's schedule per stream instead of ``every``
        self.param_queue: collections.deque[int] = collections.deque()
        self.n_peers = 0
        self.listening = ep.url.scheme in ("udpin", "tcpin")


# ---- the server -------------------------------------------------------------------------------

class SimServer(MissionProtocol, CommandProtocol):
    """The emulated vehicle on MAVLink. ``await start()``, then it runs on the event loop until
    ``await stop()`` (or ``request_stop()`` / the configured duration; ``await wait()`` returns
    then). ``tick()`` advances one control period by hand (tests, lockstep).

    ``personality`` answers everything autopilot-specific (:class:`~sim_vehicle.personality.base.
    Personality`); ``commander`` and ``autopilot`` are its commander and onboard autopilot.
    ``on_event(Event)`` is called for every STATUSTEXT-worthy event (CLI printing).
    ``counters`` holds plain counts (ticks, setpoints, setpoints_invalid, commands, ...).
    """

    def __init__(self, config: SimServerConfig | None = None, *,
                 on_event: Callable[[Event], None] | None = None,
                 monotonic: Callable[[], float] = time.monotonic,
                 gcs_endpoint: MavEndpoint | None = None) -> None:
        self.config = cfg = config if config is not None else SimServerConfig()
        # a GCS link shared with other vehicles (sim_vehicle.fleet): opened, attached and closed by its
        # owner, which hands this server the messages; we send on it as our own system id
        self._shared_gcs = gcs_endpoint
        if not isinstance(cfg, SimServerConfig):
            raise ValueError(f"config must be a SimServerConfig, got {type(cfg).__name__}")
        self.on_event = on_event
        self.vehicle = SimVehicle(cfg.vehicle, cfg.sim, payload_kg=float(cfg.payload_kg))
        self.dt_s = cfg.sim.control_dt_s
        self.personality = persona = make_personality(cfg, self.vehicle)
        self.hover_thrust_norm = persona.hover_thrust_norm
        self.commander = persona.commander
        self.autopilot = persona.autopilot
        self.params = build_parameter_table(cfg, self.vehicle, persona)
        self.counters: dict[str, int] = collections.defaultdict(int)
        self._last_sp_stamp_ms = 0
        self.links: list[_Link] = []
        self._tick_n = 0
        self._est = self.vehicle.measure()
        # the offboard/API link's starting rates (Hz); the GCS link's come from _link_rates
        self._rates = dict(DEFAULT_STREAM_RATES_HZ) if persona.streams_unprompted else {
            mid: 0.0 for mid in DEFAULT_STREAM_RATES_HZ}
        self._rates.update(persona.default_stream_rates_hz())
        self._rates.update(cfg.stream_rates_hz or {})
        self._tasks: list[asyncio.Task] = []
        self._stopped: asyncio.Event | None = None  # created in start(), on the running loop
        self._running = False
        self._halted = False  # stop requested or duration reached: the clock no longer advances
        self._last_sp_wall = -math.inf
        self._next_hb_wall = 0.0
        self._statustext_id = 0
        self._load = streams.LoadMeter()
        self._monotonic = monotonic  # the real-time clock (s); injectable for tests
        self.pacer = Pacer(self.dt_s / cfg.speed)
        self._overrunning = False
        self._controller: tuple[int, int] | None = None  # (sysid, compid) flying the offboard mode
        self._warned_second_source = False
        self.flight_logs: LogStore = (DirectoryLogStore(cfg.flight_log_dir, cfg.flight_log_cap_bytes)
                                      if cfg.flight_log_dir else MemoryLogStore(cfg.flight_log_cap_bytes))
        self.recorder = FlightRecorder(self.flight_logs, system_id=cfg.system_id, component_id=cfg.component_id,
                                       boot_unix_s=time.time())
        self._log_error: str | None = None
        self.log_service = LogService(self.flight_logs, log_rules_for(persona.name),
                                      send=lambda link, msg: link.ep.send(msg),
                                      armed=lambda: self.commander.armed,
                                      warn=lambda link, text: self._send_statustext(link, Severity.ERROR, text))

    @property
    def _sp(self) -> Any:
        """The latest offboard setpoint the PX4 personality flies (for diagnostics and tests)."""
        return self.personality.setpoint

    # ---- lifecycle ------------------------------------------------------------------------
    @property
    def running(self) -> bool:
        return self._running

    @property
    def local_addresses(self) -> list[tuple[str, int] | None]:
        """Bound (host, port) of each link (useful with port 0)."""
        return [link.ep.local_address for link in self.links]

    def open_links(self) -> None:
        """Open the endpoints (also done by ``start``); OSError / ValueError with a clear message."""
        if self.links:
            return
        cfg = self.config
        urls = [("mavlink", cfg.mavlink_url)] + ([("gcs", cfg.gcs_url)] if cfg.gcs_url else [])
        links: list[_Link] = []
        try:
            for name, url in urls:
                ep = MavEndpoint(url, source_system=cfg.system_id, source_component=cfg.component_id,
                                 signing=cfg.signing)
                ep.open()
                links.append(_Link(name, ep, self._default_every(name), self._px4_schedules(name)))
        except Exception:
            for link in links:
                link.ep.close()
            raise
        if self._shared_gcs is not None:
            view = SharedEndpointView(self._shared_gcs, cfg.system_id, cfg.component_id)
            links.append(_Link("gcs", view, self._default_every("gcs"), self._px4_schedules("gcs")))
        self.links = links

    @property
    def gcs_link(self) -> "_Link | None":
        """The link named gcs (own or shared), if any."""
        for link in self.links:
            if link.name == "gcs":
                return link
        return None

    def _px4_schedules(self, link_name: str) -> dict[int, Px4StreamSchedule] | None:
        """Strict PX4 streams: the ONBOARD mode's rates on the offboard link, NORMAL on the GCS
        link (px4_streams.py); None otherwise. Not in lockstep: there the clock advances one control
        period per setpoint, and every period carries its sample (a lockstep vehicle has no rates)."""
        if not (self.config.strict_streams and self.personality.name == "px4") or self.config.lockstep:
            return None
        return {mid: Px4StreamSchedule(hz) for mid, hz in self._px4_default_rates(link_name).items()}

    def _px4_default_rates(self, link_name: str) -> dict[int, float]:
        return dict(PX4_NORMAL_RATES_HZ if link_name == "gcs" else PX4_ONBOARD_RATES_HZ)

    def _link_rates(self, link_name: str = "mavlink") -> dict[int, float]:
        """A link's default stream rates (Hz): PX4's GCS link runs the NORMAL mode's rates (a GCS
        behind a radio, as QGC and MAVProxy expect: ~60 msg/s, not the control rate) also where
        the schedule is not PX4's (lockstep, strict_streams off); every other link ``_rates``."""
        if link_name == "gcs" and self.personality.name == "px4":
            rates = {mid: 0.0 for mid in DEFAULT_STREAM_RATES_HZ}
            rates.update(PX4_NORMAL_RATES_HZ)
            return rates
        return self._rates

    def _default_every(self, link_name: str = "mavlink") -> dict[int, int]:
        return {mid: self._periods(hz) for mid, hz in self._link_rates(link_name).items()}

    def _periods(self, hz: float) -> int:
        """A stream rate (Hz) as 'every N control periods' (0 = off)."""
        if hz <= 0:
            return 0
        if math.isinf(hz):
            return 1
        return max(1, round(self.config.sim.control_rate_hz / hz))

    async def start(self, *, clock: bool = True, housekeeping: bool = True) -> None:
        """Open the links, attach them to the running loop and start the clock. With
        ``clock=False`` only heartbeats and parameter streaming run by themselves: time advances
        by ``tick()`` calls (and, in lockstep, by received setpoints). With ``housekeeping=False``
        not even those: the owner (a fleet) calls ``wake`` / ``housekeep`` itself."""
        if self._running:
            raise RuntimeError("SimServer already started")
        loop = asyncio.get_running_loop()
        self.open_links()
        self._stopped = asyncio.Event()
        for link in self.links:
            if not isinstance(link.ep, SharedEndpointView):
                link.ep.attach(loop, lambda msgs, link=link: self.handle_messages(link, msgs))
        self._running = True
        self._next_hb_wall = time.monotonic()
        self._send_heartbeat()
        self._tasks = []
        if housekeeping:
            self._tasks.append(loop.create_task(self._housekeeping(), name="fxt-sim-housekeeping"))
        if clock:
            self._tasks.append(loop.create_task(self._clock(), name="fxt-sim-clock"))
        log.info("fxt sim: serving on %s", ", ".join(str(link.ep.url) for link in self.links))

    def request_stop(self) -> None:
        """Ask the server to stop (safe from a signal handler); ``wait()`` returns."""
        self._halted = True
        if self._stopped is not None:
            self._stopped.set()

    async def wait(self) -> None:
        """Until ``request_stop()`` or the duration is reached."""
        if self._stopped is None:
            return
        await self._stopped.wait()

    async def stop(self) -> None:
        """Stop the clock, detach and close every link. Idempotent."""
        self._halted = True
        if self._stopped is not None:
            self._stopped.set()
        tasks, self._tasks = self._tasks, []
        for t in tasks:
            t.cancel()
        for t in tasks:
            try:
                await t
            except (asyncio.CancelledError, Exception):  # shutdown: the tasks only sleep and send
                pass
        self._running = False
        self.recorder.close()
        for link in self.links:
            if not isinstance(link.ep, SharedEndpointView):
                link.ep.close()
        self.links = []

    async def __aenter__(self) -> "SimServer":
        await self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.stop()

    # ---- the clock ------------------------------------------------------------------------
    async def _clock(self) -> None:
        sleep = asyncio.sleep
        mono = self._monotonic
        while not self._halted:
            await sleep(self.clock_step(mono()))

    def clock_step(self, now_s: float) -> float:
        """One turn of the clock at monotonic ``now_s`` (s): in lockstep while setpoints drive it,
        nothing; else ``wake``. Returns the wall time (s) until the next turn is due."""
        cfg = self.config
        if cfg.lockstep:
            idle = now_s - self._last_sp_wall
            if idle < cfg.lockstep_idle_s:
                self.pacer.restart()  # setpoints drive the clock; re-check when they may have stopped
                return cfg.lockstep_idle_s - idle
        self.wake(now_s)
        return self.pacer.delay_s(self._monotonic())

    def wake(self, now_s: float) -> int:
        """One wake-up of the real-time clock at monotonic time ``now_s`` (s): advance every control
        period owed (:class:`~sim_vehicle.pacing.Pacer`) in sub-steps of one period. On time (a
        few periods per wake-up at speed > 1) each sends its telemetry; a late wake-up sends
        telemetry only for the newest period (no burst of stale samples). A late wake-up is an overrun (counted, STATUSTEXT once per run of
        late wake-ups). Returns the periods advanced."""
        pacer = self.pacer
        skipped = pacer.skipped_s
        n = pacer.wake(now_s)
        if n == 0:
            return 0
        if pacer.overran:
            self.counters["overruns"] += 1
            if not self._overrunning:
                self._overrunning = True
                lost = pacer.skipped_s - skipped
                self._event(Severity.WARNING, f"Emulator overrun: {pacer.last_behind_s * 1e3:.0f} ms late"
                            + (f", {lost:.1f} s skipped" if lost > 0 else ""))
        else:
            self._overrunning = False
        late = pacer.overran  # a catch-up: only its newest period is news to a client
        for i in range(n):
            if self._halted:
                break
            self.tick(telemetry=not late or i == n - 1)
        return n

    async def _housekeeping(self) -> None:
        while True:
            self.housekeep(time.monotonic())
            await asyncio.sleep(_HOUSEKEEPING_S)

    def housekeep(self, now_s: float) -> None:
        """The heartbeat when due, the mission protocol's timers and a burst of a requested parameter
        list (every 10 ms)."""
        if now_s >= self._next_hb_wall:
            self._send_heartbeat()
        self._mission_housekeeping(now_s)
        self.log_service.housekeep()
        for link in self.links:
            q = link.param_queue
            for _ in range(min(_PARAMS_PER_BURST, len(q))):
                self._send_param(link, q.popleft())

    # ---- one control period ---------------------------------------------------------------
    def tick(self, telemetry: bool = True) -> None:
        """Advance one control period: physics, measurement, personality (commander, command),
        telemetry (unless ``telemetry`` is False: a silent catch-up sub-step of ``wake``)."""
        w0 = time.perf_counter()
        v = self.vehicle
        v.step(self.dt_s)
        self._tick_n += 1
        self.counters["ticks"] += 1
        t = v.t_s
        est = v.measure()
        self._est = est
        self.personality.step(est)
        fault = self.config.estimate_fault
        if fault is not None and t >= fault[0]:
            # reported, not flown: the vehicle's own loops keep the true estimate (config docstring)
            est = dataclasses.replace(est, roll_rad=est.roll_rad + fault[1])
        if telemetry and self.links:
            self._send_streams(t, est)
        self._mission_tick(t)
        self._flush_events()
        self._record(t, est)  # after the events: a disarm's STATUSTEXT is the log's last frame
        d = self.config.duration_s
        if d is not None and t >= d - 1e-9:
            self.request_stop()
        self._load.add(time.perf_counter() - w0)

    def _record(self, t: float, est) -> None:
        """The flight log's period: a log from arming to disarming (sim_vehicle/flight_recorder.py)."""
        armed = self.commander.armed
        rec = self.recorder
        if armed or rec.log is not None:
            ms = int(round(t * 1000.0)) & 0xFFFFFFFF
            rec.step(t, armed, lambda mid: self._build_recorded(mid, ms, est))
            err = rec.error
            if err and err != self._log_error:  # a full or unwritable disk: said once, the vehicle flies on
                self._log_error = err
                self._event(Severity.WARNING, f"Flight log stopped: {err}")

    def _build_recorded(self, mid: int, ms: int, est) -> Any:
        if mid == _ID_HB:
            return self.personality.heartbeat()
        return None if mid in self.personality.hidden_streams() else self._build(mid, ms, est)

    # ---- events / STATUSTEXT ---------------------------------------------------------------
    def _event(self, severity: Severity, text: str) -> None:
        self.personality.event(severity, text)

    def _flush_events(self) -> None:
        events = self.commander.events
        if not events:
            return
        batch = events[:]
        events.clear()
        self.recorder.begin_if_armed(self.vehicle.t_s, self.commander.armed)
        for e in batch:
            self.counters["events"] += 1
            for link in self.links:
                self._send_statustext(link, e.severity, e.text)
            for msg in streams.statustext_messages(e.severity, e.text, self._statustext_id % 65535 + 1):
                self.recorder.record(msg)
            if self.on_event is not None:
                try:
                    self.on_event(e)
                except Exception:  # a printing callback must not stop the vehicle
                    log.exception("on_event callback failed")

    def _send_statustext(self, link: _Link, severity: int, text: str) -> None:
        chunk_id = self._statustext_id % 65535 + 1
        msgs = streams.statustext_messages(severity, text, chunk_id)
        if len(msgs) > 1:
            self._statustext_id = chunk_id
        for msg in msgs:
            link.ep.send(msg)

    # ---- telemetry --------------------------------------------------------------------------
    def _send_heartbeat(self) -> None:
        self._next_hb_wall = time.monotonic() + self.config.heartbeat_period_s
        msg = self.personality.heartbeat()
        for link in self.links:
            link.ep.send(msg)
        self.counters["heartbeats"] += 1

    def _send_streams(self, t: float, est) -> None:
        n = self._tick_n - 1  # phase 0 at the first period: every stream starts at once
        ms = int(round(t * 1000.0)) & 0xFFFFFFFF
        cache: dict[int, object] = {}
        hidden = self.personality.hidden_streams()
        for link in self.links:
            every = link.every
            ep = link.ep
            px4 = link.px4
            for mid in STREAM_ORDER:
                if px4 is not None:
                    sched = px4.get(mid)
                    send = sched is not None and sched.due(t)
                else:
                    k = every.get(mid, 0)
                    send = k and n % k == 0
                if send and mid not in hidden:
                    msg = cache.get(mid, _NOT_BUILT)
                    if msg is _NOT_BUILT:
                        msg = cache[mid] = self._build(mid, ms, est)
                    if msg is not None:
                        ep.send(msg)

    def _build(self, mid: int, ms: int, est) -> Any:
        if mid == _ID_ATT:
            return streams.attitude(ms, est)
        if mid == _ID_ATTQ:
            return streams.attitude_quaternion(ms, est)
        if mid == _ID_LPOS:
            return streams.local_position(ms, est)
        if mid == _ID_GPOS:  # the GPS's own estimate (frozen while an injected GPS failure is "stuck")
            return streams.global_position(ms, self.personality.gps_estimate(est), self.config)
        if mid == _ID_ATT_TGT:
            return self.personality.attitude_target(ms)
        if mid == _ID_EXT:
            return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED,
                                                              int(self.commander.landed_state))
        if mid == _ID_SYS:
            return self._sys_status()
        if mid == _ID_HOME:
            return self._home_position()
        if mid == _ID_GPS:
            return streams.gps_raw_int(self.vehicle.t_s, self.personality.gps_estimate(est), self.config,
                                       self.config.gps)
        if mid == _ID_VFR:
            return streams.vfr_hud(est, self.config, self.personality.thrust_cmd)
        if mid == _ID_ALT:
            return streams.altitude(self.vehicle.t_s, est, self.config)
        if mid == _ID_BAT:
            p = self.personality
            return streams.battery_status(p.battery, p.battery_level)
        if mid == _ID_POS_TGT:
            return self.personality.position_target_local(ms)
        if mid == _ID_IMU:
            v = self.vehicle
            return streams.highres_imu(v.t_s, est, v.accel_ned, self.config.vehicle.gravity_m_s2, self.config)
        if mid == _ID_ORBIT:
            return self.personality.orbit_execution_status(self.vehicle.t_s)
        raise KeyError(mid)

    def _sys_status(self) -> Any:
        p = self.personality
        return streams.sys_status(self._load.permille(), self.links[0].ep.stats if self.links else None,
                                  overruns=self.counters["overruns"], battery=p.battery,
                                  battery_level=p.battery_level, fence=p.fence_status(),
                                  gps_ok=p.failures.gps_ok)

    def _home_position(self) -> Any:
        return streams.home_position(self.config, self.vehicle.t_s)

    def _autopilot_version(self) -> Any:
        p = self.personality
        return streams.autopilot_version(p.capabilities, p.flight_sw_version)

    # ---- receiving ------------------------------------------------------------------------
    def handle_messages(self, link: _Link, msgs: list) -> None:
        """Handle a batch from one link (the endpoint's reader callback)."""
        if link.listening:
            n = len(link.ep.peers)
            if n > link.n_peers:  # a new client: greet it now rather than at the next 1 Hz beat
                link.ep.send(self.personality.heartbeat())
            link.n_peers = n
        for m in msgs:
            handler = _HANDLERS.get(m.get_type())
            if handler is None:
                continue
            try:
                handler(self, link, m)
            except Exception:  # one bad message must not stop the vehicle
                self.counters["handler_errors"] += 1
                log.exception("error handling %s", m.get_type())

    def _for_us(self, target_system: int, target_component: int) -> bool:
        return (target_system in (0, self.config.system_id)
                and target_component in (0, self.config.component_id))

    # setpoints
    def _on_set_attitude_target(self, link: _Link, m) -> None:
        if not self._for_us(m.target_system, m.target_component):
            self.counters["setpoints_not_for_us"] += 1
            return
        if not self._from_controller(m) or self._stale(m.time_boot_ms):
            return
        self._setpoint_verdict(self.personality.parse_attitude_target(m))

    def _on_set_actuator_control_target(self, link: _Link, m) -> None:
        if not self._for_us(m.target_system, m.target_component):
            self.counters["setpoints_not_for_us"] += 1
            return
        if not self.personality.flies_actuator_targets:
            self.counters["setpoints_unsupported"] += 1
            return
        if not self._from_controller(m) or (m.group_mlx == 0 and self._stale(m.time_usec // 1000)):
            return
        self._setpoint_verdict(self.personality.parse_actuator_target(m))

    def _on_set_position_target_local_ned(self, link: _Link, m) -> None:
        self._on_position_target(m, self.personality.parse_position_target_local)

    def _on_set_position_target_global_int(self, link: _Link, m) -> None:
        self._on_position_target(m, self.personality.parse_position_target_global)

    def _on_position_target(self, m, parse: Callable[[Any], SetpointVerdict]) -> None:
        """SET_POSITION_TARGET_*: as the other setpoints (addressed to us, one controller, not
        stale), then the personality's reading; a refusal it explains is sent at once."""
        if not self._for_us(m.target_system, m.target_component):
            self.counters["setpoints_not_for_us"] += 1
            return
        if not self._from_controller(m) or self._stale(m.time_boot_ms):
            return
        self._setpoint_verdict(parse(m))
        self._flush_events()

    def _from_controller(self, m) -> bool:
        """One controller per vehicle (issue 11): while the offboard mode (PX4 OFFBOARD, ArduPilot
        GUIDED) is active, the first (sysid, compid) whose setpoint arrives is in control; setpoints
        from any other source are rejected (not applied, no proof of life, no lockstep period;
        setpoints get no COMMAND_ACK), counted, with one STATUSTEXT (the first such source) per
        controller session, so a flood of sources cannot flood the links. Outside that mode any
        source may stream (proof of life before the switch)."""
        src = (m.get_srcSystem(), m.get_srcComponent())
        if not self.personality.offboard_mode_active():
            self._controller = None
            self._warned_second_source = False
            return True
        if self._controller is None:
            self._controller = src
            return True
        if src == self._controller:
            return True
        self.counters["setpoints_second_source"] += 1
        if not self._warned_second_source:
            self._warned_second_source = True
            self._event(Severity.WARNING, f"Offboard: second setpoint source {src[0]}/{src[1]} ignored")
            self._flush_events()
        return False

    def _setpoint_verdict(self, verdict: SetpointVerdict) -> None:
        if verdict is SetpointVerdict.ACCEPTED:
            self._accept_setpoint()
        else:
            self.counters[verdict.counter] += 1

    def _stale(self, stamp_ms: int) -> bool:
        """True (and counted) for a setpoint older than one already applied: a reordered datagram
        must not replace a newer command. Stamps come from the sender (ours: the time_boot_ms of
        the telemetry sample the setpoint answers); 0 means unstamped. A stamp more than 1 s older
        is a new sender's clock, not reordering, and restarts the sequence."""
        if stamp_ms <= 0:
            return False
        last = self._last_sp_stamp_ms
        if last - 1000 < stamp_ms < last:
            self.counters["setpoints_stale"] += 1
            return True
        self._last_sp_stamp_ms = stamp_ms
        return False

    def _accept_setpoint(self) -> None:
        """A usable setpoint: counted, handed to the personality, then a lockstep period."""
        self.counters["setpoints"] += 1
        if not self.personality.accept_setpoint(self._est):
            self.counters["setpoints_ignored"] += 1
        self._lockstep_period()

    def _lockstep_period(self) -> None:
        """Lockstep: a received setpoint advances one control period."""
        if self.config.lockstep and self._running and not self._halted:
            self._last_sp_wall = time.monotonic()
            self.tick()

    def _send_param(self, link: _Link, index: int) -> None:
        name, value, ptype, count, idx = self.params.wire(index)
        link.ep.send(mavlink.MAVLink_param_value_message(name.encode("ascii"), value, ptype, count, idx))

    def _on_param_request_list(self, link: _Link, m) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        link.param_queue.clear()
        link.param_queue.extend(range(len(self.params)))

    def _on_param_request_read(self, link: _Link, m) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        if m.param_index >= 0:
            index = m.param_index if m.param_index < len(self.params) else None
        else:
            index = self.params.index(_param_id(m.param_id))
        if index is None:
            self.counters["param_unknown"] += 1
            return
        self._send_param(link, index)

    def _on_param_set(self, link: _Link, m) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        name = _param_id(m.param_id)
        index = self.params.index(name)
        if index is None:
            self.counters["param_unknown"] += 1
            self._event(Severity.WARNING, f"Param {name} unknown")
            self._flush_events()
            return
        res = self.params.set_wire(name, m.param_value, m.param_type)
        if not res.ok:
            self.counters["param_rejected"] += 1
            self._event(Severity.WARNING, f"{name}: {res.reason}")
        self._flush_events()
        for lk in self.links:  # PX4 announces the (possibly unchanged) value on every link
            self._send_param(lk, index)

    # misc
    def _on_ftp(self, link: _Link, m) -> None:
        if m.target_system not in (0, self.config.system_id):
            return
        link.ep.send(ftp_reply(m))

    def _on_ping(self, link: _Link, m) -> None:
        if m.target_system == 0 and m.target_component == 0:  # a ping request
            link.ep.send(mavlink.MAVLink_ping_message(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent()))

    def _on_timesync(self, link: _Link, m) -> None:
        if m.tc1 == 0:  # a request: answer with our (sim) clock in ns
            link.ep.send(mavlink.MAVLink_timesync_message(int(self.vehicle.t_s * 1e9), m.ts1))


_HANDLERS: dict[str, Callable[[SimServer, _Link, object], None]] = {
    "SET_ATTITUDE_TARGET": SimServer._on_set_attitude_target,
    "SET_ACTUATOR_CONTROL_TARGET": SimServer._on_set_actuator_control_target,
    "SET_POSITION_TARGET_LOCAL_NED": SimServer._on_set_position_target_local_ned,
    "SET_POSITION_TARGET_GLOBAL_INT": SimServer._on_set_position_target_global_int,
    "COMMAND_LONG": SimServer._on_command_long,
    "COMMAND_INT": SimServer._on_command_int,
    "SET_MODE": SimServer._on_set_mode,
    "REQUEST_DATA_STREAM": SimServer._on_request_data_stream,
    "PARAM_REQUEST_LIST": SimServer._on_param_request_list,
    "PARAM_REQUEST_READ": SimServer._on_param_request_read,
    "PARAM_SET": SimServer._on_param_set,
    "FILE_TRANSFER_PROTOCOL": SimServer._on_ftp,
    "PING": SimServer._on_ping,
    "TIMESYNC": SimServer._on_timesync,
    **MISSION_HANDLERS,
    **MANUAL_HANDLERS,
    **LOG_HANDLERS,
}


async def serve(config: SimServerConfig | None = None, *, on_event: Callable[[Event], None] | None = None,
                handle_signals: bool = True,
                on_started: Callable[[SimServer], None] | None = None) -> SimServer:
    """Run a SimServer until SIGINT/SIGTERM (when ``handle_signals``), ``request_stop()`` or the
    duration; ``on_started(server)`` runs once the links are open. Returns the stopped server
    (its counters and vehicle stay readable)."""
    return await run_until_stopped(SimServer(config, on_event=on_event), handle_signals=handle_signals,
                                   on_started=on_started)


async def run_until_stopped(server: Any, *, handle_signals: bool = True,
                            on_started: Callable[[Any], None] | None = None) -> Any:
    """Start ``server`` (a SimServer or a fleet: start / request_stop / wait / stop), run it until
    SIGINT/SIGTERM (when ``handle_signals``), ``request_stop()`` or its duration, stop it; return it."""
    import signal

    await server.start()
    if on_started is not None:
        on_started(server)
    loop = asyncio.get_running_loop()
    installed = []
    if handle_signals:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, server.request_stop)
                installed.append(sig)
            except (NotImplementedError, RuntimeError, ValueError):  # not the main thread / Windows
                pass
    try:
        await server.wait()
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
        await server.stop()
    return server

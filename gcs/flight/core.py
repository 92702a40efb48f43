"""One flight of one connected vehicle, on the running asyncio loop: :class:`FlightCore`.

It owns the one setpoint driver of the session (``link.streamer``: absolute deadlines in real time,
one period per telemetry sample in lockstep) and the one :class:`~controllers.cascade.Cascade`
every phase flies with, so a phase change or a controller switch never resets what the laws have
learnt. ``fxt fly`` runs it in its main loop (:mod:`gcs.flight.headless`), the dashboard in an
engine (:mod:`gcs.engine`); its scenario period is :class:`gcs.flight.period.ControlPeriod`, the
one ``fxt simulate`` runs.

Phases (:class:`~gcs.flight.phases.Phase`): IDLE (nothing sent) -> PRESTREAM (level zero-thrust
setpoints: PX4 needs a stream > 1 s before OFFBOARD) -> TAKEOFF (quintic climb under the
controller) -> HOVER (hold a reference) <-> TRANSITION (quintic move to a scenario's start) ->
SCENARIO -> HOVER ... -> LANDING (LAND accepted: the vehicle lands itself, nothing sent) -> IDLE
once disarmed. A scenario started from the ground flies from t = 0 exactly as ``fxt fly`` does (an
air-start one after a climb to its h(0)); started while hovering, an air-start scenario begins at
t = 0 and a ground-start one at its ``metrics_from_s`` (the end of its take-off), each after a
transition from the current hold."""

from __future__ import annotations

import asyncio
import collections
import contextlib
import math
import time
from typing import Callable

from controllers.cascade import Cascade, CascadeGains, ControllerKind
from controllers.model import NominalModel
from controllers.references import ReferenceTrajectory
from controllers.types import Reference, Setpoint, SetpointMode, StateEstimate
from gcs.control_log import ControlLog
from gcs.flight.actions import FlightActions
from gcs.flight.board import Board
from gcs.flight.controller_info import boundary_layers, gains_table
from gcs.flight.estimate_check import EstimateCheck
from gcs.flight.options import FlightOptions
from gcs.flight.payload import PAYLOAD_PARAM, PayloadCursor, max_payload_g
from gcs.flight.period import ControlPeriod
from gcs.flight.phases import CONTROLLED, IN_AIR_STATES, FlightError, Phase
from gcs.flight.segments import hold_reference
from gcs.flight.summary import bounds_summary
from gcs.flight.wire import fill_state, send_idle, send_setpoint, statustext_text
from gcs.flight_metrics import compute_flight_metrics
from gcs.scenarios import Scenario, scenario_from_dict
from gcs.tlog import TlogWriter
from link.profiles import PX4, AutopilotProfile, ThrustScale, thrust_scale
from link.session import ParamTimeout, SessionClosed, VehicleSession
from link.streamer import LockstepDriver, SetpointStreamer


STALL_DRAIN_S = 0.1  # after a stall of ours, stale samples are held (not failed on) this long (s)
STALE_SAMPLE_S = 0.5  # no fresh telemetry for this long while flying -> stop sending, fail
HOUSEKEEPING_HZ = 10.0
LAND_CLIMB_UNTIL_DROP_M = 0.2  # the climb after LAND is measured until the vehicle is this far below
# ATTITUDE_TARGET echo (another controller): its thrust matches one of the last ECHO_WINDOW we sent
# (a float32 round trip is ~1e-7), once ECHO_LEARN housekeeping ticks have shown that the autopilot
# echoes ours; ECHO_MISSES of the last ECHO_MISS_WINDOW ticks (2 s) with a thrust we never sent are
# someone else's, if a later HEARTBEAT still says the offboard mode (a failsafe echoes its own
# thrust before its mode shows: that is a mode change, handed over as such).
ECHO_WINDOW, ECHO_TOLERANCE, ECHO_LEARN, ECHO_MISS_WINDOW, ECHO_MISSES = 64, 1e-4, 5, 20, 8
# A stall of our own loop is survived, counted and reported (loop.stalls), and the next period acts on
# a fresh sample, whether it fell between two control periods or inside one (a SIGSTOP or a VM hiccup
# lands in either): the vehicle's mode says whether its failsafe acted meanwhile (PX4 COM_OF_LOSS_T
# 1 s, ArduPilot GUID_TIMEOUT 3 s), and a mode change is a hand-over. A period that itself took this
# share of the setpoint timeout stops the flight: the failsafe has acted beyond doubt by then. (At 0.5
# a 0.6 s stall stopped the flight when it hit inside a period and was survived between two.)
STALL_SHARE_OF_FAILSAFE = 1.5
MAX_SAMPLE_DT_S = 0.1  # the laws integrate at most this much time between two samples
# the estimate is checked against the thrust only this high above the take-off point (m): lower,
# the ground's reaction and ground effect are not in the check's model
ESTIMATE_CHECK_MIN_H_M = 0.15
ESTIMATE_ECHO_FRESH_S = 0.5  # the autopilot's thrust echo (ATTITUDE_TARGET) is used while this recent (s)
_NAN = math.nan


class SampleClock:
    """How old a telemetry sample is, by the vehicle's own clock (time_boot_ms), not by when it was
    received: samples buffered in the socket during a stall of ours look fresh by receive time.

    ``offset`` tracks min(receive time - vehicle time), the fastest delivery seen, allowed to creep
    up by ``drift_per_s`` (clock-rate difference) so it follows the vehicle's clock. Seconds."""

    __slots__ = ("offset", "_last_rx", "drift_per_s")

    def __init__(self, drift_per_s: float = 2e-4) -> None:
        self.offset: float | None = None
        self._last_rx = 0.0
        self.drift_per_s = drift_per_s

    def update(self, boot_s: float, rx_s: float) -> None:
        d = rx_s - boot_s
        off = self.offset
        if off is None or d < off or d < off - 1.0:
            self.offset = d
        else:
            self.offset = min(d, off + self.drift_per_s * max(0.0, rx_s - self._last_rx))
        self._last_rx = rx_s

    def age(self, boot_s: float, now_s: float) -> float:
        """Seconds since the vehicle took the sample (0 when unknown)."""
        return 0.0 if self.offset is None else now_s - self.offset - boot_s


class ScenarioRun:
    """One scenario being flown from its time ``offset_s``: its control period (on the core's
    cascade; the log has the columns of ``fxt simulate``) and its payload schedule."""

    __slots__ = ("scenario", "period", "offset_s", "t0", "payload", "flown_s", "done")

    def __init__(self, scenario: Scenario, period: ControlPeriod, offset_s: float, t0: float | None) -> None:
        self.scenario = scenario
        self.period = period
        self.offset_s = offset_s
        self.t0 = t0  # driver time of the scenario's first period (None until it runs)
        self.payload = PayloadCursor(scenario.payload_schedule, after_s=offset_s)
        self.flown_s = 0.0
        self.done = False

    @property
    def log(self) -> ControlLog:
        return self.period.log

    @property
    def diverged(self) -> bool:
        return self.period.diverged

    @property
    def payload_g(self) -> float:
        return self.period.payload_g

    @payload_g.setter
    def payload_g(self, grams: float) -> None:
        self.period.payload_g = grams


class FlightCore(FlightActions):
    """The flight state machine of one connected vehicle, on the running asyncio loop.

    ``model`` is the controller's nominal copy (never the payload). ``payload_via_param``: the
    vehicle is the bundled emulator, whose SIM_PAYLOAD_G carries scenario payload changes.
    ``scenario_csv``: also stream the scenario log to this CSV (``fxt fly --log``).
    ``restart_driver``: restart the setpoint driver after it stops on a failure (the dashboard),
    instead of leaving it stopped (``fxt fly``, whose flight then fails). ``land_on_failure``:
    command LAND when control stops on a failure while airborne (the dashboard; ``fxt fly`` lands
    in its own ``finally``). ``live_bounds``: keep T* / eq. 13 in the snapshot for the payload on
    board (computed off the control loop). ``say``: progress lines (``fxt fly``'s stderr).
    The autopilot profile is the session's (``session.profile``, set by :func:`prepare_vehicle`):
    start-up order, offboard mode, setpoint form; ``thrust_scale`` is shown in the snapshot.
    """

    def __init__(self, session: VehicleSession, opts: FlightOptions, model: NominalModel, *,
                 payload_via_param: bool, scenario_csv: str | None = None, restart_driver: bool = False,
                 land_on_failure: bool = False, live_bounds: bool = False, driver_stall_timeout_s: float | None = None,
                 say: Callable[[str], None] | None = None, board: "Board | None" = None,
                 max_payload_g_value: float | None = None, thrust_scale: ThrustScale | None = None,
                 gains: CascadeGains | None = None, on_phase: Callable[[Phase], None] | None = None) -> None:
        self.session = session
        self.on_phase = on_phase
        self.opts = opts
        self.model = model
        self.payload_via_param = payload_via_param
        self.scenario_csv = scenario_csv
        self.restart_driver = restart_driver
        self.land_on_failure = land_on_failure
        self.live_bounds = live_bounds
        self.driver_stall_timeout_s = driver_stall_timeout_s
        self.say = say
        self.board = board if board is not None else Board()
        self.max_payload_g = max_payload_g() if max_payload_g_value is None else float(max_payload_g_value)
        self.mode = SetpointMode(opts.setpoint)
        kind = ControllerKind(opts.controller)
        self.fxt_kind = kind if kind.is_fixed_time else ControllerKind.FXT  # what "switch" returns to
        self.cascade = Cascade(model, kind, self.mode, gains)
        self.profile: AutopilotProfile = getattr(session, "profile", PX4)
        self.thrust_scale = thrust_scale  # where model.max_thrust_n came from (shown in the snapshot)
        self.dt = 1.0 / opts.rate_hz
        self._sample_clock = SampleClock()
        self._last_sample = None  # the sample the last computed setpoint answered
        self._last_sp: Setpoint | None = None  # ... and that setpoint (re-sent until a new sample)
        self._last_boot_ms: int | None = None
        # the estimate against itself and the thrust we command (one per flight: see _set_phase)
        self.estimate_check = EstimateCheck(model.mass_kg)
        self.scenario_jump_m = self.scenario_jump_h_m = 0.0  # the estimate's jumps while the scenario flew (m)
        self.held_periods = 0  # periods that re-sent the last setpoint for want of a new sample
        self._seen_armed = False  # a HEARTBEAT said armed since control began
        self._stalls_seen = 0  # the driver's survived stalls already answered by a drain window
        self._drain_until = -math.inf
        # z (NED, m) of the take-off point when the vehicle's estimate there was off the origin (PX4
        # SIH's height estimate drifts by metres on the ground after some flights): altitudes are
        # then flown above it, not into the ground
        self.ground_z_m = 0.0
        # Climb after LAND was requested (m; None: no LAND yet): the altitude then, and the most above it.
        self._land_h0: float | None = None
        self.land_climb_m: float | None = None
        self.land_descent_m_s: float | None = None  # climb rate (down +) when LAND was requested
        # the take-off climb (m above the take-off point): its final reference and the highest seen
        self.takeoff_target_m: float | None = None
        self.takeoff_peak_m: float | None = None
        self._armed_by_us = False  # our arm was accepted (and no disarm seen since)
        # Another controller (issue 11): the thrusts we sent lately, against the autopilot's
        # ATTITUDE_TARGET echo of the thrust it follows (PX4 and the emulator echo it exactly).
        self._recent_thrusts: collections.deque[float] = collections.deque(maxlen=ECHO_WINDOW)
        self._echo_seen = 0
        self._echo_matched = 0
        self._echo_misses: collections.deque[bool] = collections.deque(maxlen=ECHO_MISS_WINDOW)
        self._echo_suspect_hb: float | None = None  # the last HEARTBEAT's time when the echo turned foreign
        self._controlled_since: float | None = None  # monotonic time control began (housekeeping)
        self._spool_t0: float | None = None
        self.handed_over = False  # the vehicle left our control (disarmed, a pilot took over): never LAND over it
        self.lockstep = opts.lockstep
        self.phase = Phase.IDLE
        self.t = 0.0  # driver time of the last period (s)
        self._st = StateEstimate()
        self._ref: Reference | None = None  # the reference of the last controlled period
        self._hold = Reference()
        self._seg_refs: ReferenceTrajectory | None = None
        self._seg_t0: float | None = None
        self._seg_duration = 0.0
        self._seg_then: Callable[[float], None] | None = None
        self.run: ScenarioRun | None = None
        self.last_run: ScenarioRun | None = None
        self.failure: str | None = None
        self.crashed = False
        self.statustexts: collections.deque[str] = collections.deque(maxlen=1000)
        self.changed = asyncio.Event()  # set on every phase change, failure or scenario end
        self.driver: SetpointStreamer | LockstepDriver | None = None
        self.loop_restarts = 0
        self.payload_supported: bool | None = None
        self.payload_pending_g: float | None = None
        self.offboard_confirmed = False
        self._landing_requested = False
        self._switch_probe: float | None = None
        self._epoch = 0  # bumped by land / emergency disarm: pending take-offs give up
        self.last_switch_jump_n = _NAN
        self._rec_log: ControlLog | None = None
        self._rec_tlog: TlogWriter | None = None
        self.recording_dir: str | None = None
        self._stopping = False
        self._tasks: list[asyncio.Task] = []
        self._driver_task: asyncio.Task | None = None
        self._unsub: Callable[[], None] | None = None
        self._next_hist_t = -math.inf
        self._prev = {"armed": None, "mode": None, "landed": None, "connected": None}
        self._rate_mark = (time.monotonic(), 0, 0, 0)
        self._bounds_key: tuple | None = None
        self._eps = boundary_layers(self.cascade.kind, self.cascade)
        self._set_controller_info()

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Subscribe to STATUSTEXT, start the driver (for the whole session) and housekeeping."""
        loop = asyncio.get_running_loop()
        self._unsub = self.session.subscribe("STATUSTEXT", self._on_statustext)
        self._driver_task = loop.create_task(self._drive(), name="fxt-driver")
        self._tasks = [self._driver_task, loop.create_task(self._housekeeping(), name="fxt-housekeeping")]
        with self.board.lock:
            s = self.board.snap
            s.setpoint_mode = self.mode.value
            s.max_thrust_n = self.model.max_thrust_n
            s.autopilot_profile = self.profile.title
            if self.thrust_scale is not None:
                s.thrust_scale_source = self.thrust_scale.source
            s.max_payload_g = self.max_payload_g
            s.lockstep = self.lockstep

    async def probe_payload(self) -> None:
        """Learn whether the vehicle has SIM_PAYLOAD_G (and its value)."""
        if not self.payload_via_param:
            self.payload_supported = False
            return
        try:
            await self.session.param_get(PAYLOAD_PARAM, timeout_s=0.5, retries=2)
            self.payload_supported = True
        except (ParamTimeout, SessionClosed, RuntimeError):
            self.payload_supported = False

    async def stop(self) -> None:
        """Stop the driver and the housekeeping (no landing: see :meth:`land_and_disarm`)."""
        self._stopping = True
        if self.driver is not None:
            self.driver.stop()
        if self._driver_task is not None:
            with contextlib.suppress(Exception, asyncio.CancelledError):
                await asyncio.wait_for(asyncio.shield(self._driver_task), 3.0)
        for t in self._tasks:
            if not t.done():
                t.cancel()
        for t in self._tasks:
            with contextlib.suppress(BaseException):
                await t
        if self._unsub is not None:
            self._unsub()
        with contextlib.suppress(Exception):
            self._tick_housekeeping()  # the final state, for whoever reads the snapshot after
        self._stop_recording()
        if self.run is not None:
            self.run.log.close()

    # ------------------------------------------------------------------ state

    @property
    def controlling(self) -> bool:
        return self.phase in CONTROLLED

    @property
    def airborne(self) -> bool:
        st = self.session.state
        return (self.phase in CONTROLLED or self.phase is Phase.LANDING
                or (st.armed and st.landed_state in IN_AIR_STATES))

    def _set_phase(self, phase: Phase) -> None:
        if phase in CONTROLLED and self.phase not in CONTROLLED:
            self._last_sample = self._last_sp = None  # nothing from an earlier flight is re-sent
            self._last_boot_ms = None
            self._seen_armed = False
            self.estimate_check = EstimateCheck(self.model.mass_kg)
            self.scenario_jump_m = self.scenario_jump_h_m = 0.0
        self.phase = phase
        self.changed.set()
        self.board.phase(phase, phase in CONTROLLED, self.airborne)
        if self.on_phase is not None:
            self.on_phase(phase)

    def _check_epoch(self, epoch: int) -> None:
        """An action awaiting the vehicle gives up once land / emergency disarm superseded it."""
        if epoch != self._epoch:
            raise FlightError("cancelled by a later land or disarm command")

    def _event(self, level: str, text: str) -> None:
        self.board.event(level, text)

    def _say(self, text: str) -> None:
        if self.say is not None:
            self.say(text)

    # ------------------------------------------------------------------ the control period

    def _produce(self, t: float) -> bool:
        """One period (the driver's produce): never raises on expected conditions, never blocks."""
        self.t = t
        ph = self.phase
        if ph is Phase.IDLE:
            return True
        sample = self.session.latest_sample
        if ph not in CONTROLLED or sample is None:
            self._uncontrolled_period(ph, t, sample)
            return True
        if not self._vehicle_still_ours(sample):
            return True
        if sample is self._last_sample:
            # No new information: re-send what answered the last sample, do not integrate again.
            if self._last_sp is not None:
                self.held_periods += 1
                send_setpoint(self.session, self.mode, self._last_sp, profile=self.profile)
            return True
        self._control_period(t, sample)
        return True

    def _uncontrolled_period(self, ph: Phase, t: float, sample) -> None:
        """PRESTREAM: level zero-thrust proof of life. SPOOL: the thrust ramp. LANDING: the vehicle
        lands itself and ignores offboard setpoints outside OFFBOARD; in lockstep level zero-thrust
        ones only keep its clock running at lockstep speed."""
        yaw = sample.yaw if sample is not None else 0.0
        h0 = self._land_h0
        if ph is Phase.LANDING and sample is not None and h0 is not None:
            climb = -sample.z - h0
            if climb < -LAND_CLIMB_UNTIL_DROP_M:
                # descending for good: measured no further (PX4 SIH's height estimate drifts up to
                # 1.5 m once on the ground, truth unmoved: ULog), a climb is the hand-over's
                self._land_h0 = None
            elif climb > self.land_climb_m:
                self.land_climb_m = climb
        if ph is Phase.SPOOL:
            self._spool_period(t, sample)
        elif ph is Phase.PRESTREAM or (ph is Phase.LANDING and self.lockstep):
            send_idle(self.session, self.mode, yaw, profile=self.profile)

    def _vehicle_still_ours(self, sample) -> bool:
        """False (and control stopped) when the vehicle disarmed without us, left the offboard mode
        without us (a pilot, another GCS, its failsafe: checked every period, so not one more
        setpoint period follows the HEARTBEAT that shows it) or its telemetry is stale."""
        st = self.session.state
        if st.armed:
            self._seen_armed = True
        elif self._seen_armed and self.offboard_confirmed:
            # armed, then not: a disarm we did not command (a kill switch, another GCS, a crash).
            # (Not before the first armed HEARTBEAT: PX4 sends it at 1 Hz, after the arm ACK.)
            self._hand_over("the vehicle disarmed (not by us): stopped sending setpoints")
            return False
        if (self.offboard_confirmed and st.mode_name != self.profile.offboard_mode
                and not self._landing_requested):
            self._hand_over(f"vehicle left {self.profile.offboard_mode} (now {st.mode_name}): "
                            f"it is someone else's now, nothing more sent or commanded")
            return False
        if not self.lockstep:
            now = time.monotonic()
            clock = self._sample_clock
            if sample is not self._last_sample:
                clock.update(sample.time_boot_ms * 1e-3, sample.rx_monotonic)
            # age by the vehicle's clock: samples buffered during a stall of ours are old, not fresh
            if max(clock.age(sample.time_boot_ms * 1e-3, now), now - sample.rx_monotonic) > STALE_SAMPLE_S:
                driver = self.driver
                stalls = getattr(driver, "stalls", 0)
                if stalls != self._stalls_seen:
                    # our own stall just ended: the fresh samples are still in the socket, behind
                    # the ones buffered meanwhile; hold for STALL_DRAIN_S while the reader drains them
                    self._stalls_seen = stalls
                    self._drain_until = now + STALL_DRAIN_S
                if now < self._drain_until:
                    if self._last_sp is not None:
                        self.held_periods += 1
                        send_setpoint(self.session, self.mode, self._last_sp, profile=self.profile)
                    return False
                self._fail_control(f"no fresh telemetry for {STALE_SAMPLE_S:g} s: stopped sending setpoints")
                return False
        return True

    def _control_period(self, t: float, sample) -> None:
        """A new sample under control: the reference of the phase, the cascade, the setpoint out."""
        st = fill_state(self._st, sample, self.ground_z_m)
        dt = self._sample_dt(sample)
        if not self._estimate_consistent(sample, st):
            return
        ph = self.phase
        if ph is Phase.TAKEOFF:
            h = -st.z_m
            if self.takeoff_peak_m is None or h > self.takeoff_peak_m:
                self.takeoff_peak_m = h
        if ph is Phase.TAKEOFF or ph is Phase.TRANSITION:
            if self._seg_t0 is None:
                self._seg_t0 = t  # a segment's time starts at its first period
            ts = t - self._seg_t0
            if ts >= self._seg_duration - 1e-9:
                then = self._seg_then
                if then is not None:
                    then(t)
                else:
                    self._enter_hover(self._seg_refs.sample(self._seg_duration))
                ph = self.phase
            else:
                ref = self._seg_refs.sample(ts)
        if ph is Phase.SCENARIO:
            run = self.run
            if run.t0 is None:
                run.t0 = t  # the scenario's first period is its t = offset_s
            ts = t - run.t0 + run.offset_s
            if ts >= run.scenario.duration_s - 1e-9:
                self._end_scenario()
                ph = self.phase
            else:
                run.flown_s = ts
                if run.payload.pending:
                    self._apply_payload(run, ts)
                sp = run.period.tick(ts, st, dt)  # the control period every path flies
                if run.period.diverged:
                    self._fail_control("altitude error beyond 3 m: diverged")
                    return
                ref = run.period.last_ref
        if ph is Phase.HOVER:
            ref = self._hold
        elif ph not in CONTROLLED:
            return  # a transition above left control (e.g. failed)
        if ph is not Phase.SCENARIO:
            sp = self.cascade.step(st, ref, dt)
        self._ref = ref
        self._last_sample = sample
        self._last_sp = sp
        send_setpoint(self.session, self.mode, sp, profile=self.profile)
        self._recent_thrusts.append(sp.thrust_norm)
        if self._switch_probe is not None:
            self._report_switch(sp)
        rec = self._rec_log
        if rec is not None:
            rec.append(t, ref, st, sp, self.board.payload_g)
        run = self.run
        self.board.publish(t, ref, st, sp, None if run is None or run.t0 is None else t - run.t0 + run.offset_s)

    def _estimate_consistent(self, sample, st: StateEstimate) -> bool:
        """Check the estimate against its own velocity and the thrust sent since the last sample
        (gcs.flight.estimate_check); False (control stopped, LAND) when the vehicle cannot be
        doing what its estimate says. Not near the ground: its reaction force is not in the model."""
        check = self.estimate_check
        last = self._last_sp
        # not in the take-off climb either: it starts on the ground, and the height that says the
        # vehicle has left it is the estimate under test (PX4 SITL, first flight of a boot: the
        # estimate rose 0.1 m in 1.2 s after arming with zero thrust, and the check failed the flight)
        if last is None or self.phase is Phase.TAKEOFF or -st.z_m < ESTIMATE_CHECK_MIN_H_M:
            check.reset()
            return True
        # the thrust the autopilot says it flies (its ATTITUDE_TARGET echo, while fresh), else ours: a
        # vehicle that left our control (a mode change its 1 Hz HEARTBEAT shows later) flies its own
        vs = self.session.state
        thrust_n = last.thrust_n
        if sample.rx_monotonic - vs.attitude_target_rx_monotonic < ESTIMATE_ECHO_FRESH_S:
            thrust_n = vs.attitude_target_thrust * self.model.max_thrust_n
        finding = check.update(sample.time_boot_ms * 1e-3, (sample.x, sample.y, sample.z),
                               (sample.vx, sample.vy, sample.vz), sample.roll, sample.pitch, sample.yaw,
                               thrust_n)
        if self.phase is Phase.SCENARIO:
            # judged in the scenario only: PX4 SITL SIH's height estimate is corrected by 0.15-0.6 m
            # as its take-off climb ends, in most flights (in the hover after it: reported)
            self.scenario_jump_m = max(self.scenario_jump_m, check.jump_v_m)
            self.scenario_jump_h_m = max(self.scenario_jump_h_m, check.jump_h_m)
        if finding is None:
            return True
        if finding.kind == "jump":
            self._event("warning", f"estimate: {finding.text}")
            return True
        self._fail_control(f"vehicle estimate inconsistent with the thrust: {finding.text}")
        return False

    # The spool-up ramp, x the nominal hover thrust: from SPOOL_FROM to SPOOL_KNEE in SPOOL_KNEE_S,
    # then SPOOL_SLOPE_PER_S up to the thrust ceiling. ArduPilot holds a landed vehicle while it
    # spools (mode_guided.cpp) and lets go 2.5-4 s after arming: a ramp that had reached the 0.9
    # ceiling (2.3x hover) by then shot ArduCopter SITL up at 3.6 m/s and 0.69 m past its 1 m take-off.
    # Slow above hover, it lets go near the thrust that hovers; a vehicle heavier than nominal (its
    # payload unknown) lifts further up the ramp (30 g on the Mambo: 1.43x, 3.2 s).
    SPOOL_FROM, SPOOL_KNEE, SPOOL_KNEE_S, SPOOL_SLOPE_PER_S = 0.8, 1.1, 1.5, 0.2

    def _spool_period(self, t: float, sample) -> None:
        """Level setpoints, thrust ramping up from 0.8 x the nominal hover thrust (fast to 1.1 x,
        then slowly, up to the thrust ceiling): positive thrust makes the autopilot spool up and
        declare itself flying, and a vehicle heavier than nominal lifts somewhere on the way; the
        law has not started."""
        if self._spool_t0 is None:
            self._spool_t0 = t
        ts = t - self._spool_t0
        if ts < self.SPOOL_KNEE_S:
            share = self.SPOOL_FROM + (self.SPOOL_KNEE - self.SPOOL_FROM) * ts / self.SPOOL_KNEE_S
        else:
            share = self.SPOOL_KNEE + self.SPOOL_SLOPE_PER_S * (ts - self.SPOOL_KNEE_S)
        thrust = min(self.cascade.gains.thrust_ceiling_norm, self.model.hover_thrust_norm * share)
        yaw = sample.yaw if sample is not None else 0.0
        send_setpoint(self.session, self.mode, Setpoint(self.mode, thrust * self.model.max_thrust_n, thrust,
                                                        0.0, 0.0, yaw, 0.0), profile=self.profile)
        self._recent_thrusts.append(thrust)

    def _sample_dt(self, sample) -> float:
        """Time the laws integrate over: the vehicle-clock interval since the last sample used, within
        [half a period, MAX_SAMPLE_DT_S]; one period when unknown (first sample, lockstep)."""
        boot = sample.time_boot_ms
        last = self._last_boot_ms
        self._last_boot_ms = boot
        if last is None or self.lockstep:
            return self.dt
        dt = (boot - last) * 1e-3
        if dt < 0.5 * self.dt:
            return self.dt if dt <= 0.0 else 0.5 * self.dt
        return MAX_SAMPLE_DT_S if dt > MAX_SAMPLE_DT_S else dt

    def _hand_over(self, reason: str) -> None:
        """The vehicle is no longer ours (disarmed, another mode): stop at once, send nothing more,
        command nothing (no LAND over a pilot)."""
        self.handed_over = True
        self._fail_control(reason)

    def _apply_payload(self, run: ScenarioRun, ts: float) -> None:
        grams = run.payload.due(ts)
        if grams is None:
            return
        if self.payload_via_param:
            self.session.send_param_set_nowait(PAYLOAD_PARAM, grams)
        run.payload_g = grams

    def _enter_hover(self, ref: Reference) -> None:
        self._hold = hold_reference(ref)
        self._seg_then = None
        self._set_phase(Phase.HOVER)

    def _start_segment(self, refs: ReferenceTrajectory, duration_s: float, phase: Phase,
                       then: Callable[[float], None] | None) -> None:
        if phase is Phase.TAKEOFF:
            # the climb's overshoot is judged (metrics "takeoff"): an air-start scenario's metrics
            # begin after it, and ArduCopter's spool-up once made it 0.69 m on a 1 m climb
            self.takeoff_target_m = refs.sample(duration_s).h.pos
            self.takeoff_peak_m = None
        self._seg_refs = refs
        self._seg_t0 = None  # set by the segment's first period
        self._seg_duration = duration_s
        self._seg_then = then
        self._set_phase(phase)

    def _begin_scenario(self, scenario: Scenario, offset_s: float, t0: float | None = None) -> None:
        if self.run is not None:
            self.run.log.close()
        # rows spill to disk (the CSV, or a temporary one): a long flight's memory stays flat
        period = ControlPeriod(scenario, self.cascade, rate_hz=self.opts.rate_hz,
                               log=ControlLog(self.scenario_csv, keep_rows=False),
                               payload_g=scenario.payload_g_at(offset_s))
        self.run = ScenarioRun(scenario, period, offset_s, t0)
        self.board.payload_g = self.run.payload_g
        self.board.scenario(scenario, offset_s)
        self._set_phase(Phase.SCENARIO)

    def _end_scenario(self) -> None:
        run = self.run
        run.done = True
        self.last_run = run
        self.run = None
        self._enter_hover(run.scenario.references.sample(run.scenario.duration_s))
        self.board.scenario(None, 0.0, finished=True)
        self._event("info", f"scenario {run.scenario.name} finished; holding")
        run.log.flush()
        asyncio.get_running_loop().call_soon(self._report_metrics, run)

    def _report_metrics(self, run: ScenarioRun) -> None:
        async def report() -> None:
            def metrics() -> dict:
                return compute_flight_metrics(run.log.columns(), run.scenario)

            try:
                m = await asyncio.get_running_loop().run_in_executor(None, metrics)
            except Exception as exc:  # noqa: BLE001 - a report, never a reason to stop
                self._event("warning", f"{run.scenario.name}: metrics failed: {exc}")
                return
            alt, yaw = m.get("altitude", {}), m.get("yaw", {})

            def mm(v):
                return "n/a" if v is None else f"{v * 1e3:.2f}"

            def deg(v):
                return "n/a" if v is None else f"{v:.2f}"

            self._event("info", f"{run.scenario.name}: altitude rms {mm(alt.get('rms_m'))} mm, max "
                                f"{mm(alt.get('max_abs_m'))} mm; yaw rms {deg(yaw.get('rms_deg'))} deg")

        if not self._stopping:
            self._tasks.append(asyncio.get_running_loop().create_task(report()))

    def _retire_run(self) -> ScenarioRun | None:
        """Stop the scenario in flight (if any), its log flushed; it becomes ``last_run``."""
        run = self.run
        if run is not None:
            run.log.flush()
            self.last_run = run
            self.run = None
            self.board.scenario(None, 0.0)
        return run

    def _fail_control(self, reason: str) -> None:
        """Stop sending (the vehicle's offboard-loss failsafe takes over), record why."""
        was_airborne = self.phase in CONTROLLED
        self.failure = reason
        self._retire_run()
        self._set_phase(Phase.IDLE)
        self._event("error", f"control stopped: {reason}")
        if self.land_on_failure and was_airborne and not self._stopping and not self.handed_over:
            self._tasks.append(asyncio.get_running_loop().create_task(self._land_after_failure()))

    async def _land_after_failure(self) -> None:
        with contextlib.suppress(Exception):
            if self.session.state.connected:
                res = await self.session.land()
                self._event("warning" if res.accepted else "error",
                            "LAND commanded after the failure" if res.accepted
                            else f"LAND after the failure refused ({res.result_name})")
                if res.accepted:
                    self._set_phase(Phase.LANDING)

    def _report_switch(self, sp: Setpoint) -> None:
        before = self._switch_probe
        self._switch_probe = None
        jump = sp.thrust_n - before
        self.last_switch_jump_n = jump
        self.board.switch_jump(jump)
        self._event("info", f"controller now {self.cascade.kind.value}: thrust {before:.4f} -> {sp.thrust_n:.4f} N "
                            f"({jump * 1e3:+.2f} mN)")

    # ------------------------------------------------------------------ driver and housekeeping

    def _make_driver(self, produce: Callable[[float], bool]):
        if self.lockstep:
            return LockstepDriver(self.session, produce, timeout_s=2.0)
        # A stall longer than this stops the stream (the vehicle's failsafe then acts); two periods,
        # the streamer's own default, and a fixed 100 ms aborted flights on a loaded VM's hiccups.
        stall = (self.driver_stall_timeout_s if self.driver_stall_timeout_s is not None
                 else STALL_SHARE_OF_FAILSAFE * self.profile.setpoint_timeout_s)
        session = self.session

        def last_arrival() -> float | None:  # phase-lock the deadlines to the telemetry's arrivals
            latest = session.latest_sample
            return latest.rx_monotonic if latest is not None else None

        # no --loop-spin: sleep to each deadline on a timerfd (link.precise_sleep; the streamer
        # spins its default 0.5 ms where there is none); a given spin is used as it is
        spin_s = self.opts.spin_s
        wait = {"precise": True} if spin_s is None else {"spin_s": spin_s}
        return SetpointStreamer(produce, rate_hz=self.opts.rate_hz, stall_timeout_s=stall, phase_ref=last_arrival,
                                **wait)

    async def _drive(self) -> None:
        """The one driver of the session; restarted after a failure when ``restart_driver``."""
        t_base = 0.0
        while not self._stopping:
            if t_base == 0.0:
                produce = self._produce
            else:
                def produce(t: float, _base=t_base, _produce=self._produce) -> bool:
                    return _produce(t + _base)  # flight time stays monotonic across restarts
            driver = self._make_driver(produce)
            self.driver = driver
            await driver.run()
            if self._stopping:
                return
            t_base = self.t + self.dt
            reason = driver.failed or driver.stop_reason
            if self.phase in CONTROLLED or self.phase is Phase.PRESTREAM:
                self._fail_control(f"setpoint stream stopped: {reason}")
            if not self.restart_driver:
                self.changed.set()
                return
            self.loop_restarts += 1
            if self.loop_restarts <= 3 or self.loop_restarts % 100 == 0:
                self._event("warning", f"control loop stopped ({reason}); restarting")
            with contextlib.suppress(Exception):
                await self.session.next_sample(1.0)
            await asyncio.sleep(0)

    @property
    def driver_running(self) -> bool:
        return self._driver_task is not None and not self._driver_task.done()

    def _on_statustext(self, msg) -> None:
        text = statustext_text(msg)
        self.statustexts.append(text)
        if "crash" in text.lower():
            self.crashed = True
        own = f"second setpoint source {self.session.source_system}/{self.session.source_component} ignored"
        if own in text and self.phase in CONTROLLED:
            # the bundled emulator keeps the first source in control and refuses ours
            self._hand_over("the vehicle ignores our setpoints: another controller is in control of it; "
                            "stopped sending ours")
        sev = getattr(msg, "severity", 6)
        self._event("error" if sev <= 3 else "warning" if sev == 4 else "info", f"vehicle: {text}")

    async def _housekeeping(self) -> None:
        period = 1.0 / HOUSEKEEPING_HZ
        if self.live_bounds:
            self._refresh_bounds()
        while True:
            with contextlib.suppress(Exception):
                self._tick_housekeeping()
            await asyncio.sleep(period)

    def _tick_housekeeping(self) -> None:
        now = time.monotonic()
        session = self.session
        st = session.state
        prev = self._prev
        # Vehicle state changes -> events.
        if prev["connected"] is not None and st.connected != prev["connected"]:
            self._event("info" if st.connected else "error", "link restored" if st.connected
                        else f"link lost: no HEARTBEAT for {session.link_timeout_s:g} s")
        if prev["armed"] is not None and st.armed != prev["armed"]:
            self._event("info", "armed" if st.armed else "disarmed")
        if not st.armed and prev["armed"]:
            self._armed_by_us = False
        if prev["mode"] is not None and st.mode_name != prev["mode"]:
            self._event("info", f"mode {st.mode_name}")
        if prev["landed"] is not None and st.landed_state != prev["landed"]:
            self._event("info", f"landed state {st.landed_state}")
        prev.update(connected=st.connected, armed=st.armed, mode=st.mode_name, landed=st.landed_state)
        # Conditions that end our control.
        if self.phase in CONTROLLED:
            if not st.connected:
                self._fail_control("vehicle link lost: stopped sending setpoints")
            elif (self.offboard_confirmed and st.mode_name != self.profile.offboard_mode
                  and not self._landing_requested):
                self._hand_over(f"vehicle left {self.profile.offboard_mode} (now {st.mode_name}): "
                                f"it is someone else's now, nothing more sent or commanded")
            else:
                self._check_other_controller(now)
        else:
            self._controlled_since = None
            self._echo_matched = 0
            self._echo_misses.clear()
            self._echo_suspect_hb = None
        if self.phase is Phase.LANDING and not st.armed:
            self._set_phase(Phase.IDLE)
        if self.live_bounds:
            self._refresh_bounds()
        self._publish_vehicle_state(now)

    def _check_other_controller(self, now: float) -> None:
        """Under control: hand the vehicle over (stop, command nothing) when another controller
        shows, rather than fight it: its setpoints seen on our link, or the autopilot's
        ATTITUDE_TARGET echo no longer one of our recent thrusts after it had been echoing ours."""
        st = self.session.state
        if self._controlled_since is None:
            self._controlled_since = now
            self._echo_seen = st.attitude_target_count
        src = st.foreign_setpoints_since(self._controlled_since)
        if src is not None:
            self._hand_over(f"another controller (system {src[0]}, component {src[1]}) is sending the "
                            f"vehicle setpoints: stopped sending ours (two controllers would fight)")
            return
        if st.attitude_target_count == self._echo_seen or not self._recent_thrusts:
            return
        self._echo_seen = st.attitude_target_count
        echo = st.attitude_target_thrust
        ours = any(abs(echo - x) <= ECHO_TOLERANCE for x in self._recent_thrusts)
        self._echo_misses.append(not ours)
        if ours:
            self._echo_matched += 1
        elif self._echo_matched >= ECHO_LEARN and sum(self._echo_misses) >= ECHO_MISSES:
            # (a window, not a streak: two streams interleaved make the echo alternate.) Another
            # controller only if a HEARTBEAT newer than the suspicion still says the offboard mode:
            # a failsafe's own thrust is echoed before its mode shows (PX4 sends HEARTBEAT at 1 Hz).
            hb = st.last_heartbeat_monotonic
            if self._echo_suspect_hb is None:
                self._echo_suspect_hb = hb
            elif hb > self._echo_suspect_hb and st.mode_name == self.profile.offboard_mode:
                self._hand_over(f"the vehicle follows thrust {echo:.3f}, none of ours (last {self._recent_thrusts[-1]:.3f}) "
                                f"in {st.mode_name}: another controller is flying it; stopped sending ours")
            return
        self._echo_suspect_hb = None

    def _publish_vehicle_state(self, now: float) -> None:
        """Vehicle, link and loop fields (10 Hz; rates over about 1 s)."""
        session = self.session
        st = session.state
        ls = session.stats
        t0, rx0, tx0, n0 = self._rate_mark
        dt = now - t0
        rates = None
        if dt >= 1.0:
            rates = ((ls.rx_msgs - rx0) / dt, (ls.tx_msgs - tx0) / dt, (session.sample_count - n0) / dt)
            self._rate_mark = (now, ls.rx_msgs, ls.tx_msgs, session.sample_count)
        driver = self.driver
        board = self.board
        with board.lock:
            s = board.snap
            s.phase = self.phase.value
            s.controlling = self.phase in CONTROLLED
            s.airborne = self.airborne
            s.connected = st.connected
            s.system_id = st.system_id
            s.heartbeat_age_s = st.heartbeat_age_s(now)
            s.armed = st.armed
            s.mode = st.mode_name
            s.landed_state = st.landed_state
            s.rx_msgs = ls.rx_msgs
            s.tx_msgs = ls.tx_msgs
            s.lost = ls.lost
            s.loss_pct = ls.loss_pct()
            s.bad_frames = ls.bad_frames
            s.signing = bool(session.endpoint.signing_enabled)
            s.signing_rejected = ls.signing_rejected
            s.unsigned_rejected = ls.unsigned_rejected
            s.refused_setpoints = session.refused_setpoints
            if rates is not None:
                s.rx_rate_hz, s.tx_rate_hz, s.sample_rate_hz = rates
                s.loop_rate_hz = rates[2] if self.lockstep else (1.0 / self.dt if self.driver_running else 0.0)
            s.loop_missed = getattr(driver, "missed", getattr(driver, "skipped_samples", 0)) if driver else 0
            s.loop_restarts = self.loop_restarts
            s.payload_supported = self.payload_supported
            s.payload_confirmed_g = st.params.get(PAYLOAD_PARAM) if self.payload_supported else None
            s.payload_pending_g = self.payload_pending_g
            if not s.controlling:
                # Not flying under the controller: show the telemetry, no references or commands.
                s.state = fill_state(StateEstimate(), st, self.ground_z_m)
                s.reference = s.setpoint = None
                s.t_s = self.t
                board._history(self.t, s)

    def _refresh_bounds(self) -> None:
        payload = self.board.snap.payload_confirmed_g
        key = (self.cascade.kind, round(payload if payload is not None else 0.0, 3))
        if key == self._bounds_key:
            return
        self._bounds_key = key
        kind, grams = key
        cascade_gains, model = self.cascade.gains, self.model

        def compute() -> dict:
            sc = scenario_from_dict({"name": "payload-on-board", "duration_s": 1.0, "start": "ground",
                                     "payload_schedule": [[0.0, grams]], "references": {}})
            return bounds_summary(kind, cascade_gains, model, sc)

        async def run() -> None:
            try:
                b = await asyncio.get_running_loop().run_in_executor(None, compute)
            except Exception as exc:  # noqa: BLE001
                b = {"message": f"bounds unavailable: {exc}"}
            if self._bounds_key == key:
                self.board.set_bounds(b)

        self._tasks.append(asyncio.get_running_loop().create_task(run()))
        self._tasks = [t for t in self._tasks if not t.done()]

    def _set_controller_info(self) -> None:
        kind = self.cascade.kind
        self._eps = boundary_layers(kind, self.cascade)
        self.board.controller(kind.value, gains_table(kind, self.cascade), self._eps)

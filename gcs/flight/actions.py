"""The operator's commands of a flight (arm, take off, fly a scenario, switch controller, land,
disarm, payload, recording), as a mixin of :class:`gcs.flight.core.FlightCore`.

Error style: a step that cannot go on raises :class:`FlightError`; a command (what the UI sends)
returns an :class:`ActionResult`, converting FlightError once, in :func:`gcs.flight.phases.command`;
the engines turn any other exception of a command into ``ActionResult(False, ...)``."""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import time
from typing import TYPE_CHECKING, Any, Awaitable, Callable

from controllers.cascade import ControllerKind
from controllers.types import AxisRef, Reference
from gcs.control_log import ControlLog
from gcs.flight.payload import PAYLOAD_PARAM, parse_payload_g
from gcs.flight.phases import CONTROLLED, IN_AIR_STATES, ActionResult, FlightError, Phase
from gcs.flight.phases import command
from gcs.flight.segments import (
    HOVER_ALT_M,
    TAKEOFF_S,
    move_references,
    takeoff_references,
    takeoff_scenario,
    transition_time_s,
)
from gcs.scenarios import Scenario, load_scenario
from gcs.tlog import TlogWriter
from link.session import ArmingRefused, ParamRejected, ParamTimeout, SessionClosed

if TYPE_CHECKING:
    from gcs.flight.control_params import FlightParamsGuard


FOREIGN_SETPOINT_RECENT_S = 2.0  # another source's setpoints this recent block a flight from starting
OFFBOARD_WAIT_S = 3.0  # HEARTBEAT is 1 Hz: the mode change shows within about a second
LAND_TIMEOUT_S = 60.0


async def wait_for(predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.02,
                   stop: asyncio.Event | None = None) -> bool:
    """Poll ``predicate`` every ``poll_s`` s for up to ``timeout_s`` s (or until ``stop`` is set);
    whether it held."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not (stop is not None and stop.is_set()):
        if predicate():
            return True
        await asyncio.sleep(min(poll_s, max(0.0, deadline - time.monotonic())))
    return predicate()


def _held(condition: bool, since: list[float], hold_s: float) -> bool:
    """Whether ``condition`` has held for ``hold_s`` s of monotonic time, over successive calls
    (``since`` keeps when it began; cleared when it fails)."""
    if not condition:
        since.clear()
        return False
    now = time.monotonic()
    if not since:
        since.append(now)
    return now - since[0] >= hold_s


async def _unless_stopped(aw: Awaitable[Any], stop: asyncio.Event | None) -> Any:
    """``await aw``, or None as soon as ``stop`` is set (``aw`` is then cancelled)."""
    if stop is None:
        return await aw
    task = asyncio.ensure_future(aw)
    stopper = asyncio.ensure_future(stop.wait())
    try:
        await asyncio.wait({task, stopper}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        stopper.cancel()
        if not task.done():
            task.cancel()
            with contextlib.suppress(BaseException):
                await task
    return None if task.cancelled() else task.result()


class FlightActions:
    """The commands of :class:`gcs.flight.core.FlightCore` (which holds the state they use).

    ``flight_params``: set by a host that changes the vehicle's flight parameters only when it takes
    control (the dashboard): arming and entering the offboard mode write them first, and a failed
    attempt that leaves the vehicle disarmed gives them back. None (``fxt fly``): the host writes
    them itself before the flight."""

    flight_params: "FlightParamsGuard | None" = None

    async def _take_control(self) -> None:
        """The flight parameters before anything arms or flies (FlightError when they cannot be set)."""
        guard = self.flight_params
        if guard is None:
            return
        try:
            await guard.take()
        except (ValueError, RuntimeError, ParamRejected, ParamTimeout) as exc:
            raise FlightError(f"flight parameters not set: {exc}") from None

    async def _control_not_taken(self) -> None:
        """Taking control failed: give the parameters back if the vehicle stayed disarmed."""
        guard = self.flight_params
        if guard is not None and not self.session.state.armed:
            with contextlib.suppress(Exception):
                await guard.give_back()

    async def _wait_prestream(self) -> None:
        t_start = self.t
        self._set_phase(Phase.PRESTREAM)
        prestream_s = self.profile.prestream_s
        ok = await wait_for(lambda: self.t - t_start >= prestream_s or not self.driver_running, 10.0)
        if not self.driver_running:
            raise FlightError(f"setpoint stream stopped: {self.driver.failed or self.driver.stop_reason}")
        if not ok:
            raise FlightError("could not stream setpoints before the mode switch")

    async def enter_offboard(self) -> None:
        """Reach the profile's offboard mode armed, and see the vehicle report it (FlightError).

        PX4: stream proof of life for ``prestream_s`` (> 1 s), arm, switch to OFFBOARD. ArduPilot
        (``mode_before_arming``): switch to GUIDED while disarmed, then arm with the pre-arm retry
        (its reasons shown as they come), then fly at once (it disarms itself 10 s after arming
        without a take-off). Idle setpoints stream meanwhile (the lockstep clock keeps running)."""
        session = self.session
        prof = self.profile
        off = prof.offboard_mode
        if self.phase in CONTROLLED:
            raise FlightError("already flying under the controller")
        if not session.state.connected:
            raise FlightError("no vehicle link")
        self.failure = None
        self._landing_requested = False
        self.offboard_confirmed = False
        self.handed_over = False
        epoch = self._epoch
        try:
            await self._take_control()
            self._check_epoch(epoch)
            if prof.mode_before_arming:
                self._set_phase(Phase.PRESTREAM)
                await self._switch_to_offboard(epoch)
                if not session.state.armed:
                    await self._arm_with_retry(epoch)
            else:
                await self._wait_prestream()
                self._check_epoch(epoch)
                if not session.state.armed:
                    res = await session.arm()
                    self._check_epoch(epoch)
                    if not res.accepted:
                        why = session.state.last_flag_text or (self.statustexts[-1] if self.statustexts else "")
                        raise FlightError(f"arm refused ({res.result_name}){': ' + why if why else ''}")
                    self._armed_by_us = True
                    self._say("armed")
                await self._switch_to_offboard(epoch)
        except BaseException:
            if self.phase is Phase.PRESTREAM and epoch == self._epoch:
                self._set_phase(Phase.IDLE)
            await self._control_not_taken()
            raise
        if session.state.mode_name != off:
            raise FlightError(f"vehicle left {off} while arming (mode {session.state.mode_name})")
        self.offboard_confirmed = True

    async def _switch_to_offboard(self, epoch: int) -> None:
        session = self.session
        off = self.profile.offboard_mode
        if session.state.mode_name == off:
            return
        res = await session.start_offboard()
        self._check_epoch(epoch)
        if not res.accepted:
            raise FlightError(f"{off} mode rejected ({res.result_name})")
        if not await wait_for(lambda: session.state.mode_name == off, OFFBOARD_WAIT_S):
            raise FlightError(f"vehicle did not report {off} (mode {session.state.mode_name})")
        self._check_epoch(epoch)
        self._say(f"mode {off}")

    async def _arm_with_retry(self, epoch: int) -> None:
        policy = self.profile.prearm

        def show(text: str) -> None:
            self._say(f"arming refused: {text} (retrying for up to {policy.deadline_s:g} s)")
            self._event("warning", f"arming refused: {text}")

        try:
            await self.session.arm_with_retry(policy, on_reason=show)
        except ArmingRefused as exc:
            raise FlightError(str(exc)) from None
        self._armed_by_us = True
        self._check_epoch(epoch)
        self._say("armed")

    def _on_ground_ready(self) -> str | None:
        """Why a flight cannot start from here (None: it can)."""
        st = self.session.state
        if self.phase in CONTROLLED:
            return None
        if self.phase is Phase.LANDING:
            return "landing: wait until the vehicle is on the ground"
        if self.phase is Phase.PRESTREAM:
            return "already preparing a flight"
        other = self._another_controller()
        if other is not None:
            return other
        if st.armed and st.landed_state in IN_AIR_STATES:
            return f"the vehicle is airborne under its own control (mode {st.mode_name}): land it first"
        return None

    GROUND_Z_TOLERANCE_M = 0.05  # an estimate this close to the origin on the ground is the origin

    def _set_ground(self) -> None:
        """Before a take-off from the ground: altitudes above the take-off point when the vehicle's
        height estimate there is off the origin by more than GROUND_Z_TOLERANCE_M (said once)."""
        st = self.session.state
        s = self.session.latest_sample
        if s is None or (st.armed and st.landed_state in IN_AIR_STATES):
            return
        self.ground_z_m = s.z if abs(s.z) > self.GROUND_Z_TOLERANCE_M else 0.0
        if self.ground_z_m:
            self._say(f"the vehicle's altitude estimate on the ground is {-s.z:.2f} m: altitudes are flown "
                      f"above the take-off point")

    def _another_controller(self) -> str | None:
        """Why another controller seems to fly the vehicle (None: no sign of one). One controller per
        vehicle: its setpoints seen on our link lately, or the vehicle armed in the offboard mode
        by someone else (PX4 leaves OFFBOARD within a second once setpoints stop)."""
        st = self.session.state
        src = st.foreign_setpoints_since(time.monotonic() - FOREIGN_SETPOINT_RECENT_S)
        if src is not None:
            return (f"another controller (system {src[0]}, component {src[1]}) is sending this vehicle "
                    f"setpoints: stop it first (two controllers would fight)")
        if st.armed and st.mode_name == self.profile.offboard_mode and not self._armed_by_us:
            return (f"the vehicle is armed in {st.mode_name} already: another controller is flying it "
                    f"(stop it, or disarm the vehicle, first)")
        return None

    def _current_pose_ref(self, h: float | None = None) -> Reference:
        s = self.session.latest_sample
        if s is None:
            return Reference(h=AxisRef(0.0 if h is None else h))
        return Reference(AxisRef(s.x), AxisRef(s.y), AxisRef(self.ground_z_m - s.z if h is None else h), AxisRef(s.yaw))

    async def arm(self) -> ActionResult:
        st = self.session.state
        if not st.connected:
            return ActionResult(False, "no vehicle link")
        if st.armed:
            return ActionResult(True, "already armed")
        try:
            await self._take_control()
        except FlightError as exc:
            return ActionResult(False, str(exc))
        res = await self.session.arm()
        if res.accepted:
            self._armed_by_us = True
            return ActionResult(True, "armed (take off within 10 s or the vehicle disarms)")
        await self._control_not_taken()
        why = st.last_flag_text or (self.statustexts[-1] if self.statustexts else "")
        return ActionResult(False, f"arm refused ({res.result_name}){': ' + why if why else ''}")

    @command
    async def takeoff(self, alt_m: float = HOVER_ALT_M) -> ActionResult:
        """Arm if needed, OFFBOARD, quintic climb to ``alt_m`` over TAKEOFF_S, then hover there."""
        if not (isinstance(alt_m, (int, float)) and math.isfinite(alt_m) and 0.2 <= alt_m <= 5.0):
            return ActionResult(False, f"take-off altitude must be in [0.2, 5] m, got {alt_m!r}")
        if self.phase in CONTROLLED:
            return ActionResult(False, f"already flying ({self.phase.value})")
        why = self._on_ground_ready()
        if why:
            return ActionResult(False, why)
        self._set_ground()
        await self.enter_offboard()
        refs = takeoff_references(self._current_pose_ref(), float(alt_m), TAKEOFF_S)
        self.cascade.reset()
        self._start_segment(refs, TAKEOFF_S, Phase.TAKEOFF, None)
        return ActionResult(True, f"taking off to {alt_m:g} m")

    async def _set_payload_for(self, grams: float) -> None:
        """Make the emulator carry ``grams`` before a scenario (FlightError when it does not)."""
        if not self.payload_via_param or not self.payload_supported:
            return
        confirmed = self.session.state.params.get(PAYLOAD_PARAM)
        if confirmed is not None and abs(confirmed - grams) < 1e-6:
            return
        res = await self.set_payload(grams)
        if not res.ok:
            raise FlightError(res.message)

    async def fly_from_ground(self, scenario: Scenario, *, announce: Callable[[], None] | None = None) -> None:
        """``fxt fly``'s flight: OFFBOARD from the ground, then the scenario from t = 0 (an air-start
        one after a climb to its h(0) and a settle), with fresh laws as ``fxt simulate`` starts
        them. FlightError if it cannot start."""
        why = self._on_ground_ready()
        if why or self.phase in CONTROLLED:
            raise FlightError(why or f"already flying ({self.phase.value})")
        await self._set_payload_for(scenario.payload_g_at(0.0))
        self._set_ground()
        await self.enter_offboard()
        if announce is not None:
            announce()
        self.cascade.reset()
        if self.profile.spools_up_when_landed:
            # the law (a ground start's scenario, an air start's climb) starts with the vehicle free:
            # started at arming it wound up against ArduCopter's spool-up (the 1 m climb overshot 0.69 m)
            await self._spool_up()
            self.cascade.reset()  # nothing learnt against a vehicle that could not yet lift
        if scenario.start == "air":
            climb = takeoff_scenario(scenario)

            def then(t: float) -> None:
                self.cascade.reset()  # an air start begins with fresh laws, as in fxt simulate
                self._begin_scenario(scenario, 0.0, t)

            self._start_segment(climb.references, climb.duration_s, Phase.TAKEOFF, then)
        else:
            self._begin_scenario(scenario, 0.0)

    LIFTOFF_TIMEOUT_S = 8.0

    async def _spool_up(self) -> None:
        """Thrust ramps up (core's SPOOL phase) until the vehicle says it flies (landed state) or is
        seen to lift (3 cm, or climbing at 0.1 m/s), so the scenario's clock and the altitude law
        start with the vehicle free: ArduPilot spools 2.6 s after arming, and a law started at
        arming wound up and overshot the take-off by 0.6 m (issue 16). FlightError on timeout."""
        session = self.session
        s0 = session.latest_sample
        h0 = -s0.z if s0 is not None else 0.0
        self._spool_t0 = None
        self._set_phase(Phase.SPOOL)

        def lifted() -> bool:
            st = session.state
            s = session.latest_sample
            return (st.landed_state in IN_AIR_STATES
                    or (s is not None and (-s.z - h0 > 0.03 or -s.vz > 0.1)))

        t0 = time.monotonic()
        ok = await wait_for(lifted, self.LIFTOFF_TIMEOUT_S)
        if not ok:
            raise FlightError(f"no lift-off {self.LIFTOFF_TIMEOUT_S:g} s after the thrust came up "
                              f"(landed state {session.state.landed_state})")
        self._say(f"lift-off {time.monotonic() - t0:.2f} s after the spool-up began: the altitude law starts now")

    SETTLE_MAX_S, SETTLE_HOLD_S = 2.0, 0.3
    # The descent LAND is handed over in (m/s, s, m): the middle third of a quintic descent, where
    # the climb rate is ~HANDOVER_DESCENT_M_S down and the commanded acceleration near zero, at the
    # first instant the vehicle follows it steadily (HANDOVER_STEADY_*), at the window's end if it
    # never does; below HANDOVER_MIN_H_M it is handed over from the hover.
    # 0.7 m/s: PX4's MPC_LAND_SPEED, and the margin against its LAND starting from its noisy
    # acceleration estimate (ULog: a trajectory starting at 2.8 m/s^2 up from a 0.25 m/s descent
    # climbed 0.56 m; at 0.7 m/s down the same start turns ~0.3 m/s up, a 1-sigma one not at all)
    HANDOVER_DESCENT_M_S, HANDOVER_DESCENT_S, HANDOVER_MIN_H_M = 0.7, 1.5, 0.7
    # of the descent's duration: up to its middle, where the reference speeds the descent up (after
    # it the reference brakes, up to +1 m/s^2 at 0.65: handed over there PX4 climbed 1.28 m)
    HANDOVER_WINDOW = (0.3, 0.5)
    # steady: climb rate within 0.15 m/s of the reference's and the law not pushing up (at most
    # 0.3 m/s^2), for 0.05 s (PX4 SIH's 3 Hz thrust cycle moves it by +-1.5 m/s^2). PX4's LAND starts from the measured acceleration: handed over
    # while the law braked a descent 0.15 m/s too fast (thrust 0.40 -> 0.54) it climbed 0.18 m
    HANDOVER_STEADY_V_M_S, HANDOVER_STEADY_A_M_S2, HANDOVER_STEADY_S = 0.15, 0.3, 0.05

    async def _settle_before_land(self) -> None:
        """Hover until the vehicle is steady (|climb rate| < 0.1 m/s and the law asks < 1 m/s^2 for
        0.3 s; at most 2 s), then descend and hand LAND over in the descent (see
        :meth:`_descend_for_land`). PX4's LAND starts its jerk-limited descent from the measured
        acceleration: handed over in an upward half-cycle it climbed up to 7 m first (issue 16)."""
        since: list[float] = []
        await wait_for(lambda: self.phase is not Phase.HOVER or self._steady(since), self.SETTLE_MAX_S, poll_s=0.01)
        if self.phase is Phase.HOVER and self._hold.h.pos >= self.HANDOVER_MIN_H_M:
            await self._descend_for_land()

    def _steady(self, since: list[float]) -> bool:
        """Climb rate and the law's acceleration small for SETTLE_HOLD_S (``since``: when it began)."""
        s = self.session.latest_sample
        sp = self.cascade.last_setpoint
        if s is None or sp is None:
            return False
        return _held(abs(s.vz) < 0.1 and abs(sp.v_h_m_s2) < 1.0, since, self.SETTLE_HOLD_S)

    async def _descend_for_land(self) -> None:
        """Fly a quintic descent and return in HANDOVER_WINDOW once the vehicle follows it steadily
        (descending at up to HANDOVER_DESCENT_M_S, the law not pushing up; at the window's end,
        the descent's middle, if it never does), the setpoints still streaming: LAND is sent from there. PX4 SIH's
        acceleration estimate scatters by ~0.9 m/s^2 (1 sigma) even at a steady thrust, and its LAND
        starts from it: from a hover that climbed 0.15-1.1 m (ULog), from a 0.4 m/s descent the
        initial velocity absorbs up to ~2.5 sigma of it."""
        t_total = self.HANDOVER_DESCENT_S
        drop = self.HANDOVER_DESCENT_M_S * t_total / 1.875  # the quintic's peak speed is 1.875 drop / T
        start = self._hold
        target = Reference(AxisRef(start.x.pos), AxisRef(start.y.pos), AxisRef(start.h.pos - drop),
                           AxisRef(start.yaw.pos))
        self._start_segment(move_references(start, target, t_total), t_total, Phase.TRANSITION, None)
        lo, hi = (f * t_total for f in self.HANDOVER_WINDOW)
        since: list[float] = []

        def ready() -> bool:
            if self.phase is not Phase.TRANSITION:
                return True
            if self._seg_t0 is None:
                return False
            into = self.t - self._seg_t0
            return into >= hi or (into >= lo and self._steady_descent(since))

        await wait_for(ready, t_total + 2.0, poll_s=0.002)

    def _steady_descent(self, since: list[float]) -> bool:
        """The vehicle follows the descent: its climb rate near the reference's and the law's
        acceleration not upward, for HANDOVER_STEADY_S (``since``: when it began)."""
        s, sp, ref = self.session.latest_sample, self.cascade.last_setpoint, self._ref
        if s is None or sp is None or ref is None:
            return False
        return _held(abs(-s.vz - ref.h.vel) < self.HANDOVER_STEADY_V_M_S
                     and sp.v_h_m_s2 <= self.HANDOVER_STEADY_A_M_S2, since, self.HANDOVER_STEADY_S)

    @command
    async def start_scenario(self, scenario: Scenario | str) -> ActionResult:
        """Fly a scenario: from the ground as ``fxt fly`` does, or from the current hover (air-start
        ones at t = 0, ground-start ones at their metrics_from_s), after a transition; bumpless."""
        if isinstance(scenario, str):
            try:
                scenario = load_scenario(scenario)
            except ValueError as exc:
                raise FlightError(str(exc)) from None
        if self.phase is Phase.TAKEOFF:
            return ActionResult(False, "taking off: start the scenario once hovering")
        if self.phase not in CONTROLLED:
            await self.fly_from_ground(scenario)
            return ActionResult(True, f"flying {scenario.name} from the ground ({scenario.duration_s:g} s)")
        if self.phase is Phase.SCENARIO or self.phase is Phase.TRANSITION:
            self.stop_scenario()
        offset = 0.0 if scenario.start == "air" else scenario.metrics_from_s
        await self._set_payload_for(scenario.payload_g_at(offset))
        if self.phase is not Phase.HOVER:
            return ActionResult(False, f"no longer hovering ({self.phase.value})")
        target = scenario.references.sample(offset)
        start = self._hold
        duration = transition_time_s(start, target)

        def then(t: float) -> None:
            self._begin_scenario(scenario, offset, t)

        self._start_segment(move_references(start, target, duration), duration, Phase.TRANSITION, then)
        where = "t = 0" if offset == 0 else f"t = {offset:g} s (after its take-off)"
        return ActionResult(True, f"flying {scenario.name} from {where} after a {duration:.1f} s transition")

    def stop_scenario(self) -> ActionResult:
        """Hold at the current reference (positions), under the controller."""
        if self.phase not in (Phase.SCENARIO, Phase.TRANSITION):
            return ActionResult(False, "no scenario running")
        run = self._retire_run()
        if run is not None:
            msg = f"scenario {run.scenario.name} stopped at t = {run.flown_s:.2f} s; holding"
        else:
            msg = "transition stopped; holding"
        self._enter_hover(self._ref if self._ref is not None else self._hold)
        self._event("info", msg)
        return ActionResult(True, msg)

    def switch_controller(self, kind: ControllerKind | str | None = None) -> ActionResult:
        """Swap the altitude/yaw laws live (Cascade.switch_controller: bumpless). None toggles FxT <-> PID."""
        old = self.cascade.kind
        if kind is None:
            kind = ControllerKind.PID if old.is_fixed_time else self.fxt_kind
        try:
            kind = ControllerKind(kind)
        except ValueError:
            return ActionResult(False, f"unknown controller {kind!r}")
        if kind is old:
            return ActionResult(True, f"already flying {kind.value}")
        last = self.cascade.last_setpoint
        ref = self._ref if self._ref is not None else self._hold
        if self.phase in CONTROLLED and last is not None:
            self._switch_probe = last.thrust_n
        self.cascade.switch_controller(kind, self._st, ref)
        if kind.is_fixed_time:
            self.fxt_kind = kind
        self._set_controller_info()
        if self.live_bounds:
            self._refresh_bounds()
        return ActionResult(True, f"controller {old.value} -> {kind.value}")

    async def land(self) -> ActionResult:
        """Hold, then LAND while still streaming (OFFBOARD never rests on a stale setpoint); once
        accepted, stop sending: the vehicle lands itself."""
        st = self.session.state
        if self.phase is Phase.LANDING:
            return ActionResult(True, "already landing")
        self._epoch += 1
        spooling = self.phase is Phase.SPOOL
        if spooling:
            # armed with a positive thrust in the autopilot: ArduPilot flies that last setpoint until
            # GUID_TIMEOUT once it lets the vehicle go (Ctrl-C in the spool-up: the emulator took off on
            # it and hovered in GUIDED with no LAND sent). Zero thrust from now on, and LAND.
            self._set_phase(Phase.PRESTREAM)
        elif self.phase is Phase.PRESTREAM:
            self._set_phase(Phase.IDLE)
        if not spooling and self.phase not in CONTROLLED and not (st.armed and st.landed_state in IN_AIR_STATES):
            return ActionResult(True, "on the ground")
        if not st.connected:
            return ActionResult(False, "no vehicle link")
        if self.phase in (Phase.SCENARIO, Phase.TRANSITION):
            self.stop_scenario()
        elif self.phase is Phase.TAKEOFF:
            self._enter_hover(self._ref if self._ref is not None else self._hold)
        if self.phase is Phase.HOVER and not self.lockstep:
            await self._settle_before_land()
        self._landing_requested = True
        s = self.session.latest_sample
        if s is not None:
            self._land_h0, self.land_climb_m, self.land_descent_m_s = -s.z, 0.0, s.vz
        res = await self.session.land()
        if not res.accepted:
            self._landing_requested = False
            return ActionResult(False, f"LAND refused ({res.result_name})")
        self._set_phase(Phase.LANDING)
        self._say("landing")
        return ActionResult(True, "landing")

    async def land_and_disarm(self, *, airborne: bool = True, timeout_s: float = LAND_TIMEOUT_S,
                              recover_timeout_s: float | None = None, stop: asyncio.Event | None = None) -> bool:
        """Land (when ``airborne``), wait for the vehicle to be on the ground and disarmed (disarming it
        there if it does not itself). True when disarmed.

        The link may be down or the vehicle stalled: LAND (the profile's) is then re-sent until the
        vehicle acknowledges it once it answers again, for up to ``recover_timeout_s`` (default
        ``opts.recover_timeout_s``); the landing and the disarm then have ``timeout_s``, link drops
        meanwhile waited out within it. ``stop`` set (a third Ctrl-C): stop waiting at once."""
        session = self.session
        st = session.state
        recover_s = self.opts.recover_timeout_s if recover_timeout_s is None else recover_timeout_s
        need_land = airborne
        if not need_land and self.phase is not Phase.LANDING:
            self._set_phase(Phase.IDLE)
        reach_by = time.monotonic() + recover_s  # LAND acknowledged by then, or give up
        land_by: float | None = None  # landed and disarmed by then
        attempts = 0
        while not (stop is not None and stop.is_set()):
            if st.connected and not st.armed:
                break
            now = time.monotonic()
            if not need_land and land_by is None:
                land_by = now + timeout_s
            deadline = reach_by if land_by is None else land_by
            if now >= deadline:
                break
            if not st.connected:
                await wait_for(lambda: st.connected, deadline - now, poll_s=0.05, stop=stop)
                continue
            if need_land:
                attempts += 1
                res = await _unless_stopped(self._land_once(), stop)
                if self.phase is not Phase.LANDING:
                    self._set_phase(Phase.IDLE)  # no setpoints into a mode that may be ignoring them
                if res is None:
                    break
                if res.ok:
                    need_land = False
                    if attempts > 1:
                        self._say(f"{res.message} (LAND acknowledged after {attempts} attempts)")
                elif attempts == 1 or attempts % 5 == 0:
                    self._say(f"{res.message}: re-sending LAND for up to {max(0.0, reach_by - now):.0f} s more")
                if not res.ok:
                    await wait_for(lambda: False, 0.25, stop=stop)  # a refusal comes at once: do not flood
                continue
            # LAND acknowledged (or not needed): wait for the ground, a disarm, or a link drop.
            on_ground = await wait_for(lambda: not st.connected or not st.armed or st.landed_state == "ON_GROUND",
                                       deadline - now, poll_s=0.05, stop=stop)
            if not on_ground or not st.connected or not st.armed:
                continue
            if await wait_for(lambda: not st.armed or not st.connected, 3.0, poll_s=0.05, stop=stop):
                continue  # disarmed itself (or the link dropped: wait for it above)
            if st.landed_state == "ON_GROUND" and not (stop is not None and stop.is_set()):
                with contextlib.suppress(Exception):
                    await _unless_stopped(session.disarm(), stop)
                # Its HEARTBEAT (1 Hz) shows the disarm.
                await wait_for(lambda: not st.armed or not st.connected, 2.0, poll_s=0.05, stop=stop)
        if self.phase is not Phase.IDLE and (self.phase is not Phase.LANDING or not st.armed):
            self._set_phase(Phase.IDLE)
        self._say(f"{'disarmed' if not st.armed else 'still armed!'} ({st.landed_state})")
        return not st.armed

    async def _land_once(self) -> ActionResult:
        try:
            return await self.land()
        except Exception as exc:  # noqa: BLE001 - a failed attempt, retried
            return ActionResult(False, f"LAND not sent ({type(exc).__name__}: {exc})")

    async def emergency_disarm(self) -> ActionResult:
        """Force disarm at once (MAV_CMD_COMPONENT_ARM_DISARM with 21196): the motors stop."""
        self._epoch += 1
        self._retire_run()
        self._set_phase(Phase.IDLE)
        self._event("error", "EMERGENCY DISARM (forced)")
        if not self.session.state.connected:
            return ActionResult(False, "no vehicle link: cannot disarm")
        res = await self.session.disarm(force=True)
        return ActionResult(res.accepted, "disarmed (forced)" if res.accepted
                            else f"forced disarm refused ({res.result_name})")

    async def set_payload(self, grams: Any) -> ActionResult:
        """Validated (nothing sent on bad input), written, shown only once the vehicle echoes it."""
        try:
            grams = parse_payload_g(grams, self.max_payload_g)
        except ValueError as exc:
            return ActionResult(False, str(exc))
        if not self.payload_supported:
            return ActionResult(False, f"the vehicle has no {PAYLOAD_PARAM} parameter: its payload is physical")
        if not self.session.state.connected:
            return ActionResult(False, "no vehicle link")
        self.payload_pending_g = grams
        try:
            got = await self.session.param_set(PAYLOAD_PARAM, grams, timeout_s=0.5, retries=3)
        except ParamRejected as exc:
            return ActionResult(False, f"vehicle refused {grams:g} g"
                                + (f": {exc.reason_statustext}" if exc.reason_statustext else f" (kept {exc.got:g} g)"))
        except ParamTimeout:
            return ActionResult(False, f"no confirmation from the vehicle for {grams:g} g")
        except (SessionClosed, RuntimeError, ValueError) as exc:
            return ActionResult(False, f"payload not set: {exc}")
        finally:
            self.payload_pending_g = None
        self.board.payload_g = got
        if self.run is not None:
            self.run.payload_g = got
        self._event("info", f"payload {got:g} g confirmed by the vehicle")
        return ActionResult(True, f"payload {got:g} g confirmed")

    def set_recording(self, on: bool | None = None) -> ActionResult:
        """Record ``DIR/tui-<time>/flight.tlog`` (every frame) and ``control.csv`` (every period)."""
        if on is None:
            on = self._rec_log is None
        if not on:
            if self._rec_log is None:
                return ActionResult(True, "not recording")
            where = self.recording_dir
            self._stop_recording()
            self._event("info", f"recording stopped: {where}")
            return ActionResult(True, f"recording saved in {where}")
        if self._rec_log is not None:
            return ActionResult(True, f"already recording to {self.recording_dir}")
        base = self.opts.log_dir or "fxt-logs"
        stamp = time.strftime("%Y%m%d-%H%M%S")
        path = os.path.join(base, f"tui-{stamp}")
        n = 1
        while os.path.exists(path):
            n += 1
            path = os.path.join(base, f"tui-{stamp}-{n}")
        try:
            os.makedirs(path)
            tlog = TlogWriter(os.path.join(path, "flight.tlog"))
            rec = ControlLog(os.path.join(path, "control.csv"), keep_rows=False)
        except OSError as exc:
            return ActionResult(False, f"cannot record in {path}: {exc}")
        self._rec_tlog, self._rec_log, self.recording_dir = tlog, rec, path
        self.session.endpoint.tap = tlog.tap
        self.board.recording(True, path)
        self._event("info", f"recording to {path}")
        return ActionResult(True, f"recording to {path}")

    def _stop_recording(self) -> None:
        if self._rec_tlog is not None:
            if self.session.endpoint.tap == self._rec_tlog.tap:
                self.session.endpoint.tap = None
            self._rec_tlog.close()
        if self._rec_log is not None:
            self._rec_log.close()
        self._rec_tlog = self._rec_log = None
        self.board.recording(False, self.recording_dir)

    async def wait_scenario_end(self) -> None:
        """Until the scenario in flight ends (return) or the flight fails (FlightError)."""
        session = self.session
        lost = asyncio.ensure_future(session.link_lost.wait())
        try:
            while True:
                if self.failure:
                    raise FlightError(self.failure)
                if lost.done() or not session.state.connected:
                    raise FlightError("vehicle link lost: stopped sending setpoints")
                if not self.driver_running:
                    d = self.driver
                    raise FlightError(f"setpoint stream stopped: {d.failed or d.stop_reason}")
                if self.last_run is not None and self.last_run.done and self.run is None \
                        and self.phase is Phase.HOVER:
                    return
                if self.phase not in CONTROLLED:
                    raise FlightError(f"control ended ({self.phase.value})")
                self.changed.clear()
                changed = asyncio.ensure_future(self.changed.wait())
                try:
                    await asyncio.wait({changed, lost}, timeout=0.25, return_when=asyncio.FIRST_COMPLETED)
                finally:
                    changed.cancel()
        finally:
            lost.cancel()

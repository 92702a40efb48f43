"""The GCS / offboard side of one MAVLink vehicle, on asyncio: :class:`VehicleSession`, the front
object that owns the endpoint and the reader and holds one part per MAVLink service
(``telemetry``, ``commands``, ``params``, ``offboard``; :mod:`link.session.telemetry` ...).
Its older flat methods (``arm``, ``param_set``, ``send_attitude_target`` ...) are thin delegates.

One reader (the endpoint's ``loop.add_reader`` callback) decodes every message, updates the
:class:`~link.state.VehicleState` snapshot, assembles state samples and dispatches to subscribers;
nothing else touches the socket (mavlink-notes part 2 section 4: ``recv_match`` in several places
loses messages, a blocking receive stalls the loop). Commands, parameters and setpoints are sent
without blocking; the request/response protocols (COMMAND_LONG/ACK, PARAM_*) wait on futures the
reader resolves.

Wire conventions: the vehicle is (target_system, 1). What differs between autopilots comes from
``session.profile`` (:class:`link.profiles.AutopilotProfile`; PX4 until the app sets another, e.g.
from :meth:`VehicleSession.select_profile`): the mode names and DO_SET_MODE params, which mode flies
offboard setpoints (OFFBOARD / GUIDED), the integer parameter encoding in PARAM_VALUE.param_value
(PX4 bytewise, ArduPilot C cast), the telemetry to request, the pre-arm retry policy and the
parameters a flight changes and restores. Setpoints: SET_ATTITUDE_TARGET (q from ZYX Euler,
normalised thrust 0..1, optional body rates) or SET_ACTUATOR_CONTROL_TARGET group 0 (normalised
torques -1..1, thrust 0..1; only where the profile flies them). Our own ids default to 246/191
(MAV_COMP_ID_ONBOARD_COMPUTER); 255/190 is QGC's address, which MAVSDK drops.
"""

from __future__ import annotations

import asyncio
import inspect
import logging
import math
import time
from typing import Any, Callable

from link.profiles import (
    PX4 as PX4_PROFILE,
    AutopilotProfile,
    FlightParam,
    PrearmPolicy,
    select_profile as _select_profile,
)
from link.session.commands import Commands
from link.session.offboard import Offboard
from link.session.params import Params
from link.session.telemetry import Telemetry
from link.session.types import (
    AUTOPILOT_COMPONENT,
    MAV_AUTOPILOT_INVALID,
    MAV_STATE_ACTIVE,
    MAV_TYPE_GCS,
    CommandResult,
    Sample,
    SavedParam,
    SessionClosed,
)
from link.state import TelemetryLimits, VehicleState
from link.transport import LinkStats, MavEndpoint, SigningConfig, parse_url

log = logging.getLogger("link.session")

__all__ = ["VehicleSession"]


# Setpoint messages: seen from a source that is not us, they mean another controller (issue 11).
FOREIGN_SETPOINT_TYPES = frozenset((
    "SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
    "SET_ACTUATOR_CONTROL_TARGET",
))


class VehicleSession:
    """One vehicle over one MAVLink endpoint. Use ``async with VehicleSession(url) as s:``.

    ``state`` is the live :class:`VehicleState` (take ``state.copy()`` to keep one); ``latest_sample``
    the last valid :class:`Sample` and ``sample_count`` how many were emitted. ``on_sample`` (a
    callable or None) is called synchronously from the reader for each sample: keep it short.
    ``link_lost`` / ``link_restored`` are asyncio.Events toggled by the HEARTBEAT watchdog.
    ``offboard_lost`` is set when a vehicle HEARTBEAT shows it left OFFBOARD (its own failsafe, a pilot,
    or our own land/hold request) and cleared when it reports OFFBOARD again: an offboard loop waits on it
    so it stops at once instead of streaming into a mode that ignores it (and never resumes by itself).
    """

    def __init__(
        self,
        url: str,
        *,
        source_system: int = 246,
        source_component: int = 191,
        baud: int | None = None,
        signing: SigningConfig | None = None,
        target_system: int | None = None,
        heartbeat_hz: float = 1.0,
        link_timeout_s: float = 3.0,
        limits: TelemetryLimits | None = None,
        heartbeat_type: int = MAV_TYPE_GCS,
    ) -> None:
        for name, v in (("source_system", source_system), ("source_component", source_component)):
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 255:
                raise ValueError(f"{name} must be an integer 1..255, got {v!r}")
        if (source_system, source_component) == (255, 190):
            raise ValueError("255/190 is QGroundControl's address (MAVSDK drops it); pick another id")
        if target_system is not None and (not isinstance(target_system, int) or not 1 <= target_system <= 255):
            raise ValueError(f"target_system must be None or 1..255, got {target_system!r}")
        if not (math.isfinite(heartbeat_hz) and heartbeat_hz >= 0):
            raise ValueError(f"heartbeat_hz must be finite and >= 0 (0 = none), got {heartbeat_hz!r}")
        if not (math.isfinite(link_timeout_s) and link_timeout_s > 0):
            raise ValueError(f"link_timeout_s must be finite and > 0, got {link_timeout_s!r}")
        parse_url(url, baud)  # a bad URL fails here with the transport's clear message
        self.url = url
        self.source_system = source_system
        self.source_component = source_component
        self.heartbeat_hz = float(heartbeat_hz)
        self.link_timeout_s = float(link_timeout_s)
        self.heartbeat_type = heartbeat_type
        self._want_system = target_system
        self._ep = MavEndpoint(url, source_system=source_system, source_component=source_component,
                               baud=baud, signing=signing)
        self._limits = limits or TelemetryLimits()
        self.state = VehicleState()
        self._mode_requested = (-math.inf, -1)  # (monotonic, custom_mode) of our last DO_SET_MODE
        self._profile: AutopilotProfile = PX4_PROFILE
        self._profile_set = False  # False: decode modes by HEARTBEAT.autopilot; True: by the profile
        # Counters (plain ints, read them any time).
        self._target: int | None = None
        self._target_comp = AUTOPILOT_COMPONENT
        self._started = False
        self._closed = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._hk_task: asyncio.Task | None = None
        self._subs: dict[str | None, tuple[Callable, ...]] = {}
        self.callback_errors = 0
        self._offboard_mode = PX4_PROFILE.offboard_mode
        # The parts, one per MAVLink service (as MAVSDK's System holds one plugin per service).
        self.telemetry = Telemetry(self)
        self.commands = Commands(self)
        self.params = Params(self)
        self.offboard = Offboard(self)
        t, c, p = self.telemetry, self.commands, self.params
        self._handlers = {
            "HEARTBEAT": t._on_heartbeat,
            "ATTITUDE": t._on_attitude,
            "ATTITUDE_QUATERNION": t._on_attitude_quaternion,
            "LOCAL_POSITION_NED": t._on_local_position,
            "EXTENDED_SYS_STATE": t._on_extended_sys_state,
            "COMMAND_ACK": c._on_command_ack,
            "PARAM_VALUE": p._on_param_value,
            "STATUSTEXT": t._on_statustext,
            "ATTITUDE_TARGET": t._on_attitude_target,
        }

    @property
    def stats(self) -> LinkStats:
        """The endpoint's link counters (bytes, messages, loss, signing rejections...)."""
        return self._ep.stats

    @property
    def endpoint(self) -> MavEndpoint:
        return self._ep

    @property
    def target_system(self) -> int | None:
        """The vehicle's system id (None until its first HEARTBEAT unless given)."""
        return self._target

    @property
    def profile(self) -> AutopilotProfile:
        """The autopilot profile the session speaks (PX4 until set)."""
        return self._profile

    @profile.setter
    def profile(self, profile: AutopilotProfile) -> None:
        """Speak ``profile`` from now on: mode names, parameter encoding (the parameters already read
        are decoded again with it), the offboard mode ``offboard_lost`` watches, torque setpoints."""
        if not isinstance(profile, AutopilotProfile):
            raise TypeError(f"profile must be an AutopilotProfile, got {profile!r}")
        self._profile = profile
        self._profile_set = True
        self._offboard_mode = profile.offboard_mode
        self.offboard.use_profile(profile)
        self.params.redecode(profile)
        st = self.state
        if st.last_heartbeat_monotonic > 0.0:
            st.mode_name = profile.decode_mode(st.base_mode, st.custom_mode)

    def select_profile(self, requested: str = "auto") -> tuple[AutopilotProfile, str]:
        """Pick the profile from the vehicle's HEARTBEAT (``auto``) or ``requested`` (px4, ardupilot),
        set it, and return it with the reason to show. UnsupportedAutopilot (a ValueError with a clear
        message) for an unsupported or mismatching autopilot or a non-multirotor; RuntimeError before
        the first HEARTBEAT."""
        self._require_target()
        st = self.state
        profile, reason = _select_profile(st.autopilot, requested, st.vehicle_type)
        self.profile = profile
        return profile, reason

    async def start(self) -> "VehicleSession":
        """Open the endpoint, attach the reader, start the heartbeat / link watchdog task."""
        if self._closed:
            raise SessionClosed("session is closed")
        if self._started:
            return self
        self._loop = asyncio.get_running_loop()
        self._ep.open()
        self._ep.attach(self._loop, self._on_messages)
        self._started = True
        self._hk_task = self._loop.create_task(self._housekeeping(), name=f"fxt-link-{self.url}")
        return self

    async def close(self) -> None:
        """Stop the tasks, detach and close the endpoint, wake every waiter with SessionClosed."""
        if self._closed:
            return
        self._closed = True
        if self._hk_task is not None:
            self._hk_task.cancel()
            try:
                await self._hk_task
            except (asyncio.CancelledError, Exception):  # noqa: BLE001
                pass
        if self._started:
            try:
                self._ep.detach()
            finally:
                self._ep.close()
        exc = SessionClosed(f"session on {self.url} closed")
        self.telemetry.close(exc)
        self.params.close(exc)
        self.commands.close()

    async def __aenter__(self) -> "VehicleSession":
        return await self.start()

    async def __aexit__(self, *exc_info) -> None:
        await self.close()

    def _require_open(self) -> None:
        if self._closed:
            raise SessionClosed(f"session on {self.url} is closed")
        if not self._started:
            raise RuntimeError("VehicleSession.start() has not been called")

    def _require_target(self) -> int:
        self._require_open()
        if self._target is None:
            raise RuntimeError(f"no vehicle on {self.url} yet: await wait_vehicle() first")
        return self._target

    def subscribe(self, msg_type: str | None, callback: Callable[[Any], Any]) -> Callable[[], None]:
        """Call ``callback(msg)`` for every received message of ``msg_type`` (None: every message).

        Runs in the reader: keep it short. Exceptions are caught, counted (``callback_errors``) and
        logged; a coroutine returned by the callback is scheduled as a task. Returns unsubscribe().
        """
        key = msg_type.upper() if msg_type is not None else None
        self._subs[key] = self._subs.get(key, ()) + (callback,)

        def unsubscribe() -> None:
            cbs = list(self._subs.get(key, ()))
            if callback in cbs:
                cbs.remove(callback)
                if cbs:
                    self._subs[key] = tuple(cbs)
                else:
                    self._subs.pop(key, None)

        return unsubscribe

    def _callback_failed(self, what: str) -> None:
        self.callback_errors += 1
        n = self.callback_errors
        if n <= 10 or n % 1000 == 0:
            log.exception("%s raised (error #%d); the reader continues", what, n)

    def _on_messages(self, msgs: list) -> None:
        """The one reader: called by the endpoint with the messages of one readable event."""
        now = time.monotonic()
        handlers = self._handlers
        subs = self._subs
        target = self._target
        tcomp = self._target_comp
        for msg in msgs:
            mtype = msg.get_type()
            handler = handlers.get(mtype)
            if handler is not None and (
                (msg.get_srcSystem() == target and msg.get_srcComponent() == tcomp) or mtype == "HEARTBEAT"
            ):
                try:
                    handler(msg, now)
                except Exception:  # noqa: BLE001 - a malformed message must not kill the reader
                    log.exception("handling %s failed", mtype)
                target = self._target
            elif mtype in FOREIGN_SETPOINT_TYPES:
                self.telemetry._on_foreign_setpoint(msg, now)
            if subs:
                for key in (mtype, None):
                    cbs = subs.get(key)
                    if cbs:
                        for cb in cbs:
                            try:
                                res = cb(msg)
                                if res is not None and inspect.isawaitable(res):
                                    asyncio.ensure_future(res)
                            except Exception:  # noqa: BLE001
                                self._callback_failed(f"subscriber {cb!r} for {key or '*'}")

    def _flag(self, text: str, now: float) -> None:
        st = self.state
        st.last_flag_text = text
        st.last_flag_monotonic = now

    def _send_heartbeat(self) -> bool:
        ep = self._ep
        if ep.url.scheme in ("udpin", "tcpin") and not ep.peers:
            return False  # nobody to send to yet: do not inflate tx_errors once a second
        msg = ep.mav.heartbeat_encode(self.heartbeat_type, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE)
        return ep.send(msg)

    async def _housekeeping(self) -> None:
        """Our HEARTBEAT at heartbeat_hz, and the vehicle-HEARTBEAT watchdog (link loss)."""
        hb_period = 1.0 / self.heartbeat_hz if self.heartbeat_hz > 0 else math.inf
        tick = min(0.1, self.link_timeout_s / 10.0, hb_period)
        next_hb = time.monotonic()
        while True:
            now = time.monotonic()
            if now >= next_hb:
                self._send_heartbeat()
                next_hb += hb_period
                if next_hb <= now:
                    next_hb = now + hb_period
            self.telemetry._check_link(now)
            await asyncio.sleep(tick)

    # ------------------------------------------------------------------ the parts' state, as before

    @property
    def latest_sample(self) -> Sample | None:
        return self.telemetry.latest_sample

    @property
    def sample_count(self) -> int:
        return self.telemetry.sample_count

    @property
    def on_sample(self) -> Callable[[Sample], Any] | None:
        return self.telemetry.on_sample

    @on_sample.setter
    def on_sample(self, hook: Callable[[Sample], Any] | None) -> None:
        self.telemetry.on_sample = hook

    @property
    def link_lost(self) -> asyncio.Event:
        return self.telemetry.link_lost

    @property
    def link_restored(self) -> asyncio.Event:
        return self.telemetry.link_restored

    @property
    def offboard_lost(self) -> asyncio.Event:
        return self.telemetry.offboard_lost

    @property
    def refused_setpoints(self) -> int:
        return self.offboard.refused_setpoints

    @property
    def sent_setpoints(self) -> int:
        return self.offboard.sent_setpoints

    @property
    def param_rejections(self) -> int:
        return self.params.param_rejections

    # ------------------------------------------------------------------ delegates to the parts

    async def wait_vehicle(self, timeout_s: float = 10.0) -> VehicleState:
        """:meth:`Telemetry.wait_vehicle`."""
        return await self.telemetry.wait_vehicle(timeout_s)

    async def next_sample(self, timeout_s: float, after: int | None = None) -> Sample:
        """:meth:`Telemetry.next_sample`."""
        return await self.telemetry.next_sample(timeout_s, after)

    async def command_long(self, command: int, params: tuple[float, ...] = (0.0,) * 7, *, timeout_s: float = 0.5,
                           retries: int = 3, in_progress_timeout_s: float = 3.0) -> CommandResult:
        """:meth:`Commands.command_long`."""
        return await self.commands.command_long(command, params, timeout_s=timeout_s, retries=retries,
                                                in_progress_timeout_s=in_progress_timeout_s)

    async def arm(self) -> CommandResult:
        """:meth:`Commands.arm`."""
        return await self.commands.arm()

    async def disarm(self, force: bool = False) -> CommandResult:
        """:meth:`Commands.disarm`."""
        return await self.commands.disarm(force)

    async def set_mode_px4(self, main: int, sub: int = 0) -> CommandResult:
        """:meth:`Commands.set_mode_px4`."""
        return await self.commands.set_mode_px4(main, sub)

    async def set_mode(self, mode_name: str) -> CommandResult:
        """:meth:`Commands.set_mode`."""
        return await self.commands.set_mode(mode_name)

    async def start_offboard(self) -> CommandResult:
        """:meth:`Commands.start_offboard`."""
        return await self.commands.start_offboard()

    async def hold(self) -> CommandResult:
        """:meth:`Commands.hold`."""
        return await self.commands.hold()

    async def land(self) -> CommandResult:
        """:meth:`Commands.land`."""
        return await self.commands.land()

    async def takeoff(self, alt_m: float) -> CommandResult:
        """:meth:`Commands.takeoff`."""
        return await self.commands.takeoff(alt_m)

    async def set_message_interval(self, msg_id: int, rate_hz: float) -> CommandResult:
        """:meth:`Commands.set_message_interval`."""
        return await self.commands.set_message_interval(msg_id, rate_hz)

    async def request_telemetry(self, rate_hz: float) -> dict[int, CommandResult]:
        """:meth:`Commands.request_telemetry`."""
        return await self.commands.request_telemetry(rate_hz)

    async def arm_with_retry(self, policy: PrearmPolicy | None = None, *,
                             on_reason: Callable[[str], Any] | None = None) -> CommandResult:
        """:meth:`Commands.arm_with_retry`."""
        return await self.commands.arm_with_retry(policy, on_reason=on_reason)

    async def param_get(self, name: str, timeout_s: float = 1.0, retries: int = 3) -> float:
        """:meth:`Params.param_get`."""
        return await self.params.param_get(name, timeout_s, retries)

    async def param_set(self, name: str, value: float, timeout_s: float = 1.0, retries: int = 3, *,
                        param_type: int | None = None) -> float:
        """:meth:`Params.param_set`."""
        return await self.params.param_set(name, value, timeout_s, retries, param_type=param_type)

    def send_param_set_nowait(self, name: str, value: float) -> bool:
        """:meth:`Params.send_param_set_nowait`."""
        return self.params.send_param_set_nowait(name, value)

    async def param_list(self, timeout_s: float = 10.0, *, idle_s: float = 0.5) -> dict[str, float]:
        """:meth:`Params.param_list`."""
        return await self.params.param_list(timeout_s, idle_s=idle_s)

    async def apply_flight_params(self, profile: AutopilotProfile | None = None, *,
                                  params: tuple[FlightParam, ...] | None = None,
                                  timeout_s: float = 1.0, retries: int = 3) -> list[SavedParam]:
        """:meth:`Params.apply_flight_params`."""
        return await self.params.apply_flight_params(profile, params=params, timeout_s=timeout_s, retries=retries)

    async def restore_params(self, saved: list[SavedParam], *, timeout_s: float = 1.0,
                             retries: int = 3) -> list[str]:
        """:meth:`Params.restore_params`."""
        return await self.params.restore_params(saved, timeout_s=timeout_s, retries=retries)

    def send_attitude_target(self, roll: float, pitch: float, yaw: float, thrust_norm: float,
                             body_yaw_rate: float | None = None, *, time_boot_ms: int | None = None,
                             type_mask: int | None = None,
                             body_rates: tuple[float, float, float] | None = None) -> bool:
        """:meth:`Offboard.send_attitude_target`."""
        return self.offboard.send_attitude_target(roll, pitch, yaw, thrust_norm, body_yaw_rate, time_boot_ms=time_boot_ms,
                                                  type_mask=type_mask, body_rates=body_rates)

    def send_actuator_controls(self, tau_roll: float, tau_pitch: float, tau_yaw: float, thrust: float, *,
                               time_usec: int | None = None) -> bool:
        """:meth:`Offboard.send_actuator_controls`."""
        return self.offboard.send_actuator_controls(tau_roll, tau_pitch, tau_yaw, thrust, time_usec=time_usec)

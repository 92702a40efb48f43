"""The GCS / offboard side of one MAVLink vehicle, on asyncio.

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
import struct
import time
from dataclasses import dataclass
from typing import Any, Callable

from link.profiles import (
    PX4 as PX4_PROFILE,
    AutopilotProfile,
    FlightParam,
    PrearmPolicy,
    UnsupportedSetup,
    decode_param_bytewise,
    encode_param_bytewise,
    select_profile as _select_profile,
)
from link.px4_modes import (
    PX4_AUTO_TAKEOFF,
    PX4_MAIN_AUTO,
    decode_mode,
)
from link.state import TelemetryLimits, VehicleState, landed_state_name
from link.transport import LinkStats, MavEndpoint, SigningConfig, mavlink, parse_url

log = logging.getLogger(__name__)

__all__ = [
    "VehicleSession", "Sample", "CommandResult", "VehicleTimeout", "SampleTimeout", "ParamTimeout",
    "ParamRejected", "SessionClosed", "TelemetryDenied", "ArmingRefused", "SavedParam", "RESULT_TIMEOUT",
    "decode_param_value", "encode_param_value",
]

AUTOPILOT_COMPONENT = 1  # MAV_COMP_ID_AUTOPILOT1
MAV_AUTOPILOT_INVALID = 8
MAV_TYPE_GCS = 6
MAV_STATE_ACTIVE = 4
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_IN_PROGRESS = 5
RESULT_TIMEOUT = -1  # CommandResult.result when no final COMMAND_ACK arrived
MAV_PARAM_TYPE_REAL32 = 9
FORCE_MAGIC = 21196.0  # COMPONENT_ARM_DISARM param2 forcing (dis)arm (PX4 / ArduPilot)

MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511

MODE_REQUEST_GRACE_S = 5.0  # the mode we asked for, shown this soon after our DO_SET_MODE, is its result
SAMPLE_PAIRING_MS = 20  # LOCAL_POSITION_NED pairs with an ATTITUDE at most this far apart (ms)
PARAM_ID_MAXLEN = 16
_FLOAT32_MAX = 3.4028234663852886e38
_RESULT_NAMES = {
    v: name[len("MAV_RESULT_"):] for v, name in
    ((k, e.name) for k, e in mavlink.enums["MAV_RESULT"].items()) if not name.endswith("ENUM_END")
}
_RESULT_NAMES[RESULT_TIMEOUT] = "TIMEOUT"



class VehicleTimeout(TimeoutError):
    """No autopilot HEARTBEAT within the wait."""


class SampleTimeout(TimeoutError):
    """No state sample within the wait."""


class ParamTimeout(TimeoutError):
    """No PARAM_VALUE answer after the bounded retries. ``partial`` holds what a list fetch got."""

    def __init__(self, message: str, partial: dict[str, float] | None = None) -> None:
        super().__init__(message)
        self.partial = partial or {}


class ParamRejected(Exception):
    """The vehicle echoed a different value than the one written (the write was refused)."""

    def __init__(self, name: str, asked: float, got: float, reason_statustext: str | None) -> None:
        self.name = name
        self.asked = asked
        self.got = got
        self.reason_statustext = reason_statustext
        why = f": {reason_statustext}" if reason_statustext else ""
        super().__init__(f"parameter {name} = {asked!r} rejected, vehicle kept {got!r}{why}")


class SessionClosed(RuntimeError):
    """The session was closed while waiting."""


class TelemetryDenied(RuntimeError):
    """The vehicle refused (or never answered) a SET_MESSAGE_INTERVAL the profile needs."""

    def __init__(self, msg_id: int, rate_hz: float, result: "CommandResult") -> None:
        self.msg_id = msg_id
        self.rate_hz = rate_hz
        self.result = result
        entry = mavlink.mavlink_map.get(msg_id)
        name = entry.msgname if entry is not None else f"message {msg_id}"
        super().__init__(f"the vehicle refused to stream {name} ({msg_id}) at {rate_hz:g} Hz: "
                         f"SET_MESSAGE_INTERVAL {result.result_name} after {result.attempts} attempt(s)")


class ArmingRefused(RuntimeError):
    """Arming still refused when the pre-arm deadline passed. ``reasons``: the distinct STATUSTEXT
    reasons seen, oldest first (``reason`` the newest, or None); ``last_result`` the last answer."""

    def __init__(self, message: str, reasons: list[str], last_result: "CommandResult | None") -> None:
        super().__init__(message)
        self.reasons = reasons
        self.reason = reasons[-1] if reasons else None
        self.last_result = last_result


@dataclass(frozen=True)
class SavedParam:
    """One parameter a flight changed (:meth:`VehicleSession.apply_flight_params`): the user's
    ``previous`` value to restore, the ``flight`` value written, the MAV_PARAM_TYPE, and whether it
    had to change at all (``changed`` False: already at the flight value, nothing to restore)."""

    name: str
    previous: float
    flight: float
    param_type: int
    changed: bool
    why: str = ""


@dataclass(slots=True)
class Sample:
    """One state sample: LOCAL_POSITION_NED paired with the ATTITUDE of the same control period.

    NED position (m), velocity (m/s); ZYX Euler angles (rad); FRD body rates (rad/s);
    ``time_boot_ms`` is the vehicle clock; ``rx_monotonic`` our time.monotonic() at reception (s).
    """

    time_boot_ms: int
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float
    roll: float
    pitch: float
    yaw: float
    p: float
    q: float
    r: float
    rx_monotonic: float


@dataclass(frozen=True)
class CommandResult:
    """Final outcome of a COMMAND_LONG. ``result`` is MAV_RESULT, or RESULT_TIMEOUT (-1)."""

    command: int
    result: int
    result_name: str
    accepted: bool
    attempts: int = 1

    def __str__(self) -> str:
        return f"command {self.command}: {self.result_name} after {self.attempts} attempt(s)"


def decode_param_value(value: float, param_type: int) -> float:
    """PARAM_VALUE.param_value -> the parameter's numeric value, PX4 bytewise for integer types
    (the session itself decodes with ``session.profile``)."""
    return decode_param_bytewise(value, param_type)


def encode_param_value(value: float, param_type: int) -> float:
    """The float to put on the wire for ``value`` of ``param_type``, PX4 bytewise for integers.

    ValueError for a non-integral value of an integer type or one out of the type's range.
    """
    return encode_param_bytewise(value, param_type)


def _f32(value: float) -> float:
    return struct.unpack("<f", struct.pack("<f", value))[0]


def _validate_param_name(name: Any) -> bytes:
    if not isinstance(name, str) or not name:
        raise ValueError(f"parameter name must be a non-empty string, got {name!r}")
    if len(name) > PARAM_ID_MAXLEN:
        raise ValueError(f"parameter name {name!r} is longer than {PARAM_ID_MAXLEN} characters")
    try:
        return name.encode("ascii")
    except UnicodeEncodeError:
        raise ValueError(f"parameter name {name!r} is not ASCII") from None


def _validate_param_value(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"parameter {name}: value must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"parameter {name}: value must be finite, got {value!r}")
    if abs(value) > _FLOAT32_MAX:
        raise ValueError(f"parameter {name}: {value!r} does not fit a float32")
    return value


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler (rad) -> unit quaternion (w, x, y, z), as MAVSDK's offboard set_attitude."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


class _ParamReply:
    __slots__ = ("value", "param_type", "index", "count")

    def __init__(self, value: float, param_type: int, index: int, count: int) -> None:
        self.value = value
        self.param_type = param_type
        self.index = index
        self.count = count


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
        self.latest_sample: Sample | None = None
        self.sample_count = 0
        self.on_sample: Callable[[Sample], Any] | None = None
        self.link_lost = asyncio.Event()
        self.link_restored = asyncio.Event()
        self.offboard_lost = asyncio.Event()
        self._mode_requested = (-math.inf, -1)  # (monotonic, custom_mode) of our last DO_SET_MODE
        self._profile: AutopilotProfile = PX4_PROFILE
        self._profile_set = False  # False: decode modes by HEARTBEAT.autopilot; True: by the profile
        self._offboard_mode = PX4_PROFILE.offboard_mode
        self._torque_ok = PX4_PROFILE.torque_setpoints
        self._statustext_count = 0  # STATUSTEXTs received (the deque keeps the newest 100)
        # Counters (plain ints, read them any time).
        self.refused_setpoints = 0
        self.sent_setpoints = 0
        self.callback_errors = 0
        self.param_rejections = 0
        self._target: int | None = None
        self._target_comp = AUTOPILOT_COMPONENT
        self._vehicle_seen = asyncio.Event()
        self._ever_lost = False
        self._started = False
        self._closed = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._hk_task: asyncio.Task | None = None
        self._subs: dict[str | None, tuple[Callable, ...]] = {}
        self._sample_waiters: list[asyncio.Future] = []
        self._cmd_pending: dict[int, asyncio.Queue] = {}
        self._cmd_locks: dict[int, asyncio.Lock] = {}
        self._param_waiters: dict[str, list[asyncio.Future]] = {}
        self._param_types: dict[str, int] = {}
        self._param_wire: dict[str, float] = {}  # PARAM_VALUE.param_value as received (re-decoded on a new profile)
        self._param_collectors: list[Callable[[str, _ParamReply], None]] = []
        self._nowait_expect: dict[str, float] = {}
        # Sample assembly (see _on_attitude / _on_local_position).
        self._att_tbm: int | None = None
        self._att_ok = False
        self._bad_tbm: int | None = None
        self._handlers = {
            "HEARTBEAT": self._on_heartbeat,
            "ATTITUDE": self._on_attitude,
            "ATTITUDE_QUATERNION": self._on_attitude_quaternion,
            "LOCAL_POSITION_NED": self._on_local_position,
            "EXTENDED_SYS_STATE": self._on_extended_sys_state,
            "COMMAND_ACK": self._on_command_ack,
            "PARAM_VALUE": self._on_param_value,
            "STATUSTEXT": self._on_statustext,
        }

    # ------------------------------------------------------------------ lifecycle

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
        self._torque_ok = profile.torque_setpoints
        st = self.state
        for name, wire in self._param_wire.items():
            st.params[name] = profile.decode_param(wire, self._param_types[name])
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
        for fut in self._sample_waiters:
            if not fut.done():
                fut.set_exception(exc)
        self._sample_waiters.clear()
        for futs in self._param_waiters.values():
            for fut in futs:
                if not fut.done():
                    fut.set_exception(exc)
        self._param_waiters.clear()
        for q in self._cmd_pending.values():
            q.put_nowait(None)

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

    async def wait_vehicle(self, timeout_s: float = 10.0) -> VehicleState:
        """Wait for the first HEARTBEAT of an autopilot (compid 1); VehicleTimeout names the URL."""
        self._require_open()
        if not self._vehicle_seen.is_set():
            try:
                await asyncio.wait_for(self._vehicle_seen.wait(), timeout_s)
            except (TimeoutError, asyncio.TimeoutError):
                raise VehicleTimeout(self._no_vehicle_message(timeout_s)) from None
        return self.state.copy()

    def _no_vehicle_message(self, timeout_s: float) -> str:
        who = f"system {self._want_system}" if self._want_system is not None else "any system"
        u = self._ep.url
        hint = ""
        if u.scheme == "udpin":
            hint = f" (udpin: the vehicle must send to port {u.port} first)"
        elif u.scheme in ("udpout", "tcp"):
            hint = f" (is the vehicle listening on {u.host}:{u.port}?)"
        ls = self._ep.stats
        why = ""
        if ls.signing_rejected or ls.unsigned_rejected:
            why = (f"; {ls.unsigned_rejected} unsigned and {ls.signing_rejected} badly signed, replayed or too old "
                   f"frames rejected by signing: do both ends use the same key?")
        return (f"no autopilot HEARTBEAT (component 1, {who}) on {self.url} within {timeout_s:g} s"
                f"{hint}; {ls.rx_msgs} messages received{why}")

    # ------------------------------------------------------------------ reader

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

    def _on_heartbeat(self, msg, now: float) -> None:
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if self._target is None:
            if comp != AUTOPILOT_COMPONENT or msg.autopilot == MAV_AUTOPILOT_INVALID:
                return
            if self._want_system is not None and src != self._want_system:
                return
            self._target = src
            self.state.system_id = src
            self.state.component_id = comp
            log.info("vehicle %d/%d found on %s (autopilot %d, type %d)", src, comp, self.url,
                     msg.autopilot, msg.type)
            buf = msg.get_msgbuf()
            if not self._ep.signing_enabled and buf[0] == mavlink.PROTOCOL_MARKER_V2 \
                    and buf[2] & mavlink.MAVLINK_IFLAG_SIGNED:
                # It signs, we do not: it will most likely drop every command and setpoint we send.
                self._flag("the vehicle signs its messages but signing is off here: it will ignore our "
                           "unsigned commands (give the same signing key)", now)
                log.warning("vehicle %d on %s signs its messages but this session has no signing key: "
                            "its commands and setpoints will most likely be rejected", src, self.url)
            self._send_heartbeat()  # let a udpin/tcpin peer see us at once, not up to 1 s later
        elif src != self._target or comp != self._target_comp:
            return
        st = self.state
        st.last_heartbeat_monotonic = now
        st.autopilot = msg.autopilot
        st.vehicle_type = msg.type
        st.system_status = msg.system_status
        st.base_mode = msg.base_mode
        st.custom_mode = msg.custom_mode
        st.armed = bool(msg.base_mode & 128)
        prev_mode = st.mode_name
        if self._profile_set:
            st.mode_name = self._profile.decode_mode(msg.base_mode, msg.custom_mode)
        else:
            st.mode_name = decode_mode(msg.autopilot, msg.base_mode, msg.custom_mode)
        if st.mode_name != prev_mode:
            off = self._offboard_mode
            if st.mode_name == off:
                self.offboard_lost.clear()
            elif prev_mode == off:
                self.offboard_lost.set()
                t_req, mode_req = self._mode_requested
                if msg.custom_mode == mode_req and now - t_req < MODE_REQUEST_GRACE_S:
                    log.info("vehicle %d on %s left %s (now %s, as requested)", src, self.url, off, st.mode_name)
                else:  # its failsafe, a pilot, another GCS
                    self._flag(f"vehicle left {off} (now {st.mode_name})", now)
                    log.warning("vehicle %d on %s left %s (now %s)", src, self.url, off, st.mode_name)
        if not st.connected:
            st.connected = True
            if self._ever_lost:
                self.link_lost.clear()
                self.link_restored.set()
                self._flag("link restored", now)
                log.warning("link to vehicle %d on %s restored", src, self.url)
        self._vehicle_seen.set()

    def _check_link(self, now: float) -> None:
        st = self.state
        if st.connected and now - st.last_heartbeat_monotonic > self.link_timeout_s:
            st.connected = False
            self._ever_lost = True
            self.link_restored.clear()
            self.link_lost.set()
            self._flag(f"link lost: no HEARTBEAT for {self.link_timeout_s:g} s", now)
            log.warning("link to vehicle on %s lost (no HEARTBEAT for %.1f s)", self.url,
                        now - st.last_heartbeat_monotonic)

    def _invalid(self, tbm: int, what: str, now: float) -> None:
        # One count per sample (time_boot_ms), however many of its messages are bad.
        if tbm != self._bad_tbm:
            self._bad_tbm = tbm
            st = self.state
            st.invalid_samples += 1
            self._flag(f"invalid {what} at time_boot_ms={tbm}: sample discarded", now)
            if st.invalid_samples <= 10 or st.invalid_samples % 1000 == 0:
                log.warning("invalid %s telemetry at time_boot_ms=%d discarded (%d so far)", what, tbm,
                            st.invalid_samples)

    def _on_attitude(self, msg, now: float) -> None:
        tbm = msg.time_boot_ms
        a = self._limits.max_angle_rad
        w = self._limits.max_rate_rad_s
        roll, pitch, yaw = msg.roll, msg.pitch, msg.yaw
        p, q, r = msg.rollspeed, msg.pitchspeed, msg.yawspeed
        self._att_tbm = tbm
        # abs(nan) <= a is False and abs(inf) > a: one comparison per field rejects NaN, Inf and range.
        if not (abs(roll) <= a and abs(pitch) <= a and abs(yaw) <= a
                and abs(p) <= w and abs(q) <= w and abs(r) <= w):
            self._att_ok = False
            self._invalid(tbm, "ATTITUDE", now)
            return
        self._att_ok = True
        st = self.state
        st.roll = roll
        st.pitch = pitch
        st.yaw = yaw
        st.p = p
        st.q = q
        st.r = r

    def _on_attitude_quaternion(self, msg, now: float) -> None:
        q1, q2, q3, q4 = msg.q1, msg.q2, msg.q3, msg.q4
        n2 = q1 * q1 + q2 * q2 + q3 * q3 + q4 * q4
        if not abs(n2 - 1.0) <= 2.0 * self._limits.quat_norm_tol:
            self._invalid(msg.time_boot_ms, "ATTITUDE_QUATERNION", now)
            return
        self.state.quaternion = (q1, q2, q3, q4)

    def _on_local_position(self, msg, now: float) -> None:
        tbm = msg.time_boot_ms
        pm = self._limits.max_pos_m
        vm = self._limits.max_vel_m_s
        x, y, z, vx, vy, vz = msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz
        if not (abs(x) <= pm and abs(y) <= pm and abs(z) <= pm
                and abs(vx) <= vm and abs(vy) <= vm and abs(vz) <= vm):
            self._invalid(tbm, "LOCAL_POSITION_NED", now)
            return
        st = self.state
        st.x = x
        st.y = y
        st.z = z
        st.vx = vx
        st.vy = vy
        st.vz = vz
        att = self._att_tbm
        # LOCAL_POSITION_NED closes the sample; it needs a good ATTITUDE of the same period.
        if att is None or not self._att_ok or abs(tbm - att) > SAMPLE_PAIRING_MS:
            return
        st.time_boot_ms = tbm
        s = Sample(tbm, x, y, z, vx, vy, vz, st.roll, st.pitch, st.yaw, st.p, st.q, st.r, now)
        self.latest_sample = s
        self.sample_count += 1
        if self._sample_waiters:
            waiters, self._sample_waiters = self._sample_waiters, []
            for fut in waiters:
                if not fut.done():
                    fut.set_result(None)
        cb = self.on_sample
        if cb is not None:
            try:
                cb(s)
            except Exception:  # noqa: BLE001
                self._callback_failed("on_sample hook")

    def _on_extended_sys_state(self, msg, now: float) -> None:
        self.state.landed_state = landed_state_name(msg.landed_state)

    def _on_statustext(self, msg, now: float) -> None:
        text = msg.text
        if isinstance(text, (bytes, bytearray)):
            text = bytes(text).split(b"\0", 1)[0].decode("utf-8", "replace")
        self.state.statustext.append((now, msg.severity, text))
        self._statustext_count += 1

    def _on_command_ack(self, msg, now: float) -> None:
        # Accept an ACK addressed to us or broadcast (MAVSDK's rule); 0 = not filled in.
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts not in (0, self.source_system) or tc not in (0, self.source_component):
            return
        q = self._cmd_pending.get(msg.command)
        if q is not None:
            q.put_nowait(msg.result)

    def _on_param_value(self, msg, now: float) -> None:
        name = msg.param_id
        if isinstance(name, (bytes, bytearray)):
            name = bytes(name).split(b"\0", 1)[0].decode("ascii", "replace")
        ptype = msg.param_type
        wire = msg.param_value
        value = self._profile.decode_param(wire, ptype)
        self.state.params[name] = value
        self._param_types[name] = ptype
        self._param_wire[name] = wire
        reply = _ParamReply(value, ptype, msg.param_index, msg.param_count)
        futs = self._param_waiters.pop(name, None)
        if futs:
            for fut in futs:
                if not fut.done():
                    fut.set_result(reply)
        for collect in self._param_collectors:
            collect(name, reply)
        expect = self._nowait_expect.pop(name, None)
        if expect is not None and not self._param_matches(value, expect):
            self.param_rejections += 1
            self._flag(f"parameter {name} = {expect!r} rejected, vehicle kept {value!r}", now)
            log.warning("parameter %s = %r rejected by the vehicle (it reports %r)", name, expect, value)

    # ------------------------------------------------------------------ housekeeping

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
            self._check_link(now)
            await asyncio.sleep(tick)

    # ------------------------------------------------------------------ samples

    async def next_sample(self, timeout_s: float, after: int | None = None) -> Sample:
        """The newest sample once ``sample_count > after`` (default: the count now, i.e. the next one).

        Passing the ``sample_count`` you last consumed never misses a sample that arrived meanwhile.
        SampleTimeout after ``timeout_s``; SessionClosed if the session closes.
        """
        if after is None:
            after = self.sample_count
        if self.sample_count > after:
            return self.latest_sample
        self._require_open()
        fut = asyncio.get_running_loop().create_future()
        self._sample_waiters.append(fut)
        try:
            await asyncio.wait_for(fut, timeout_s)
        except (TimeoutError, asyncio.TimeoutError):
            raise SampleTimeout(f"no state sample from {self.url} within {timeout_s:g} s") from None
        finally:
            if not fut.done() or fut.cancelled():
                try:
                    self._sample_waiters.remove(fut)
                except ValueError:
                    pass
        return self.latest_sample

    # ------------------------------------------------------------------ commands

    async def command_long(
        self,
        command: int,
        params: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        *,
        timeout_s: float = 0.5,
        retries: int = 3,
        in_progress_timeout_s: float = 3.0,
    ) -> CommandResult:
        """Send COMMAND_LONG to the vehicle and wait for its final COMMAND_ACK.

        Resends after ``timeout_s`` without an ACK (``retries`` times, confirmation +1 each time);
        IN_PROGRESS extends the wait by ``in_progress_timeout_s`` without resending. Commands with
        the same id are serialised. Never raises for a refusal: see ``CommandResult.accepted``.
        """
        target = self._require_target()
        if len(params) > 7:
            raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
        if not 0 <= retries <= 255:
            raise ValueError(f"retries must be 0..255, got {retries!r}")
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        lock = self._cmd_locks.get(command)
        if lock is None:
            lock = self._cmd_locks[command] = asyncio.Lock()
        loop = asyncio.get_running_loop()
        async with lock:
            q: asyncio.Queue = asyncio.Queue()
            self._cmd_pending[command] = q
            attempts = 0
            in_progress = False
            try:
                for confirmation in range(retries + 1):
                    msg = mavlink.MAVLink_command_long_message(
                        target, self._target_comp, command, confirmation, *p)
                    self._ep.send(msg)
                    attempts += 1
                    deadline = loop.time() + timeout_s
                    while True:
                        remaining = deadline - loop.time()
                        if remaining <= 0:
                            break
                        try:
                            result = await asyncio.wait_for(q.get(), remaining)
                        except (TimeoutError, asyncio.TimeoutError):
                            break
                        if result is None:
                            raise SessionClosed(f"session on {self.url} closed")
                        if result == MAV_RESULT_IN_PROGRESS:
                            in_progress = True
                            deadline = loop.time() + in_progress_timeout_s
                            continue
                        return CommandResult(command, result, _RESULT_NAMES.get(result, str(result)),
                                             result == MAV_RESULT_ACCEPTED, attempts)
                    if in_progress:
                        break  # being executed: resending could restart it
            finally:
                self._cmd_pending.pop(command, None)
        log.warning("command %d to %d on %s: no final ACK after %d attempt(s)", command, target,
                    self.url, attempts)
        return CommandResult(command, RESULT_TIMEOUT, "TIMEOUT", False, attempts)

    async def arm(self) -> CommandResult:
        return await self.command_long(MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))

    async def disarm(self, force: bool = False) -> CommandResult:
        return await self.command_long(MAV_CMD_COMPONENT_ARM_DISARM, (0.0, FORCE_MAGIC if force else 0.0))

    async def set_mode_px4(self, main: int, sub: int = 0) -> CommandResult:
        """MAV_CMD_DO_SET_MODE with PX4 main/sub modes (param1 = custom-mode flag | armed flag)."""
        if not (isinstance(main, int) and 0 <= main <= 255 and isinstance(sub, int) and 0 <= sub <= 255):
            raise ValueError(f"PX4 main/sub mode must be integers 0..255, got {main!r}/{sub!r}")
        base = 1 | (128 if self.state.armed else 0)
        self._mode_requested = (time.monotonic(), (main << 16) | (sub << 24))
        return await self.command_long(MAV_CMD_DO_SET_MODE, (float(base), float(main), float(sub)))

    async def set_mode(self, mode_name: str) -> CommandResult:
        """MAV_CMD_DO_SET_MODE to a mode of the profile's table ("OFFBOARD", "HOLD", "GUIDED", ...;
        case-insensitive), with the profile's params (PX4 ``[1 | 128 if armed, main, sub]``,
        ArduPilot ``[1, number, 0]``). ValueError (nothing sent) for a mode the profile lacks."""
        prof = self._profile
        params = prof.set_mode_params(mode_name, self.state.armed)
        self._require_target()
        self._mode_requested = (time.monotonic(), prof.custom_mode(mode_name))
        return await self.command_long(MAV_CMD_DO_SET_MODE, params)

    async def start_offboard(self) -> CommandResult:
        """Switch to the profile's offboard mode (PX4 OFFBOARD: refused, TEMPORARILY_REJECTED, unless
        setpoints already stream; ArduPilot GUIDED: switch while disarmed, then arm)."""
        return await self.set_mode(self._profile.offboard_mode)

    async def hold(self) -> CommandResult:
        """The profile's position hold (PX4 HOLD, ArduPilot LOITER)."""
        return await self.set_mode(self._profile.hold_mode)

    async def land(self) -> CommandResult:
        """The profile's LAND mode."""
        return await self.set_mode(self._profile.land_mode)

    async def takeoff(self, alt_m: float) -> CommandResult:
        """Take off to ``alt_m`` (m above home): MIS_TAKEOFF_ALT, then MAV_CMD_NAV_TAKEOFF (as MAVSDK).

        Raises ParamRejected / ParamTimeout if the altitude cannot be set. Falls back to
        DO_SET_MODE AUTO.TAKEOFF if the vehicle answers NAV_TAKEOFF with UNSUPPORTED.
        """
        if isinstance(alt_m, bool) or not isinstance(alt_m, (int, float)) or not (math.isfinite(alt_m) and alt_m > 0):
            raise ValueError(f"takeoff altitude must be a finite positive number of metres, got {alt_m!r}")
        await self.param_set("MIS_TAKEOFF_ALT", float(alt_m))
        nan = math.nan
        res = await self.command_long(MAV_CMD_NAV_TAKEOFF, (nan, nan, nan, nan, nan, nan, nan))
        if res.result_name == "UNSUPPORTED":
            res = await self.set_mode_px4(PX4_MAIN_AUTO, PX4_AUTO_TAKEOFF)
        return res

    async def set_message_interval(self, msg_id: int, rate_hz: float) -> CommandResult:
        """MAV_CMD_SET_MESSAGE_INTERVAL: ``rate_hz`` > 0, 0 = the vehicle's default, < 0 = stop."""
        if not math.isfinite(rate_hz):
            raise ValueError(f"rate_hz must be finite, got {rate_hz!r}")
        interval = 1e6 / rate_hz if rate_hz > 0 else (0.0 if rate_hz == 0 else -1.0)
        return await self.command_long(MAV_CMD_SET_MESSAGE_INTERVAL, (float(msg_id), interval))

    async def request_telemetry(self, rate_hz: float) -> dict[int, CommandResult]:
        """Ask for the streams the profile needs (``profile.telemetry_intervals(rate_hz)``, ``rate_hz``
        the control rate): one SET_MESSAGE_INTERVAL each, in order. Nothing for PX4 (it streams by
        itself). TelemetryDenied at the first one refused or unanswered. Returns msg id -> result."""
        results: dict[int, CommandResult] = {}
        for msg_id, hz in self._profile.telemetry_intervals(rate_hz).items():
            res = await self.set_message_interval(msg_id, hz)
            results[msg_id] = res
            if not res.accepted:
                raise TelemetryDenied(msg_id, hz, res)
        return results

    async def arm_with_retry(self, policy: PrearmPolicy | None = None, *,
                             on_reason: Callable[[str], Any] | None = None) -> CommandResult:
        """Arm, retrying while the vehicle refuses (ArduPilot until its EKF is ready).

        ``policy`` (default the profile's ``prearm``): an attempt every ``retry_interval_s`` until
        ``deadline_s`` after the first. STATUSTEXTs for which ``policy.is_reason(text)`` are collected;
        ``on_reason(text)`` is called once per new distinct reason, as it arrives (to show the user).
        Returns the accepted CommandResult. ArmingRefused (with the reasons, the newest in its
        message) when the deadline passes, or at once if the vehicle answers UNSUPPORTED.
        """
        policy = policy if policy is not None else self._profile.prearm
        self._require_target()
        loop = asyncio.get_running_loop()
        deadline = loop.time() + policy.deadline_s
        reasons: list[str] = []
        seen = self._statustext_count

        def collect() -> None:
            nonlocal seen
            new = self._statustext_count - seen
            seen = self._statustext_count
            if new <= 0:
                return
            st = self.state.statustext
            for _, _, text in list(st)[-min(new, len(st)):]:
                if not policy.is_reason(text):
                    continue
                if text in reasons:  # a repeat: keep it once, as the newest
                    reasons.remove(text)
                    reasons.append(text)
                    continue
                reasons.append(text)
                if on_reason is not None:
                    try:
                        on_reason(text)
                    except Exception:  # noqa: BLE001 - a display hook must not stop arming
                        self._callback_failed("arm_with_retry on_reason hook")

        attempts = 0
        res: CommandResult | None = None
        while True:
            attempts += 1
            t_attempt = loop.time()
            res = await self.arm()
            if res.accepted:
                collect()
                return res
            # The reason comes just before the refusal, or just after it: look once more shortly.
            await asyncio.sleep(min(0.05, policy.retry_interval_s))
            collect()
            if res.result == MAV_RESULT_UNSUPPORTED or loop.time() >= deadline:
                break
            end = min(t_attempt + policy.retry_interval_s, deadline)
            while True:  # show reasons while waiting, not only at the next attempt
                left = end - loop.time()
                if left <= 0:
                    break
                await asyncio.sleep(min(0.1, left))
                collect()
            self._require_open()
        why = f": {reasons[-1]}" if reasons else " (the vehicle gave no reason)"
        if res.result == MAV_RESULT_UNSUPPORTED:
            msg = f"the vehicle does not support arming by COMMAND_LONG ({res.result_name})"
        else:
            msg = (f"arming refused for {policy.deadline_s:g} s ({attempts} attempt(s), last answer "
                   f"{res.result_name}){why}")
            if policy.note:
                msg += f" [{policy.note}]"
        raise ArmingRefused(msg, reasons, res)

    # ------------------------------------------------------------------ parameters

    @staticmethod
    def _param_matches(got: float, asked: float) -> bool:
        a = _f32(asked)
        return got == a or math.isclose(got, a, rel_tol=2e-7, abs_tol=1e-30)

    def _param_future(self, name: str) -> asyncio.Future:
        fut = asyncio.get_running_loop().create_future()
        self._param_waiters.setdefault(name, []).append(fut)
        return fut

    def _drop_param_future(self, name: str, fut: asyncio.Future) -> None:
        futs = self._param_waiters.get(name)
        if futs and fut in futs:
            futs.remove(fut)
            if not futs:
                del self._param_waiters[name]

    async def _param_request(self, name: str, send: Callable[[], bool], timeout_s: float,
                             retries: int) -> _ParamReply:
        for _ in range(retries + 1):
            fut = self._param_future(name)
            send()
            try:
                return await asyncio.wait_for(fut, timeout_s)
            except (TimeoutError, asyncio.TimeoutError):
                self._drop_param_future(name, fut)
        raise ParamTimeout(f"no PARAM_VALUE for {name} from {self.url} after {retries + 1} request(s) "
                           f"of {timeout_s:g} s")

    async def param_get(self, name: str, timeout_s: float = 1.0, retries: int = 3) -> float:
        """Read one parameter (PARAM_REQUEST_READ by name); ParamTimeout after the retries."""
        pid = _validate_param_name(name)
        target = self._require_target()

        def send() -> bool:
            return self._ep.send(mavlink.MAVLink_param_request_read_message(target, self._target_comp, pid, -1))

        return (await self._param_request(name, send, timeout_s, retries)).value

    async def param_set(self, name: str, value: float, timeout_s: float = 1.0, retries: int = 3, *,
                        param_type: int | None = None) -> float:
        """Write a parameter and confirm it from the PARAM_VALUE echo; returns the confirmed value.

        Validates first (ValueError, nothing sent): name 1..16 ASCII chars, a finite number that fits
        the parameter's type. The type comes from ``param_type``, an earlier read, or a read now.
        An echo with another value raises ParamRejected (with the STATUSTEXT that explained it, if any).
        """
        pid = _validate_param_name(name)
        value = _validate_param_value(name, value)
        target = self._require_target()
        ptype = param_type if param_type is not None else self._param_types.get(name)
        if ptype is None:
            await self.param_get(name, timeout_s, retries)
            ptype = self._param_types[name]
        prof = self._profile
        wire = prof.encode_param(value, ptype)
        asked = prof.decode_param(wire, ptype)
        sent_at = time.monotonic()

        def send() -> bool:
            return self._ep.send(mavlink.MAVLink_param_set_message(target, self._target_comp, pid, wire, ptype))

        reply = await self._param_request(name, send, timeout_s, retries)
        if self._param_matches(reply.value, asked):
            return reply.value
        self.param_rejections += 1
        reason = self._statustext_since(sent_at)
        if reason is None:  # PX4 may explain the refusal just after the echo
            await asyncio.sleep(0.1)
            reason = self._statustext_since(sent_at)
        self._flag(f"parameter {name} = {value!r} rejected, vehicle kept {reply.value!r}", time.monotonic())
        raise ParamRejected(name, value, reply.value, reason)

    def _statustext_since(self, t: float) -> str | None:
        """Text of the newest STATUSTEXT if it arrived at or after monotonic time ``t``."""
        st = self.state.statustext
        if st and st[-1][0] >= t:
            return st[-1][2]
        return None

    def send_param_set_nowait(self, name: str, value: float) -> bool:
        """Send PARAM_SET without waiting (scheduled payload changes on the control loop).

        Validated like :meth:`param_set` (ValueError, nothing sent). The type is the one learnt from an
        earlier read (REAL32 if the parameter was never read: read integer parameters first). The echo
        is checked by the reader: a mismatch increments ``param_rejections`` and sets
        ``state.last_flag_text``.
        """
        pid = _validate_param_name(name)
        value = _validate_param_value(name, value)
        target = self._require_target()
        ptype = self._param_types.get(name, MAV_PARAM_TYPE_REAL32)
        prof = self._profile
        wire = prof.encode_param(value, ptype)
        self._nowait_expect[name] = prof.decode_param(wire, ptype)
        return self._ep.send(mavlink.MAVLink_param_set_message(target, self._target_comp, pid, wire, ptype))

    async def param_list(self, timeout_s: float = 10.0, *, idle_s: float = 0.5) -> dict[str, float]:
        """Fetch every parameter (PARAM_REQUEST_LIST, then re-read missing indices).

        Returns name -> value. ParamTimeout (with ``partial``) if incomplete after ``timeout_s``.
        """
        target = self._require_target()
        loop = asyncio.get_running_loop()
        by_index: dict[int, str] = {}
        got: dict[str, float] = {}
        count: list[int] = [-1]
        progress = asyncio.Event()

        def collect(name: str, reply: _ParamReply) -> None:
            got[name] = reply.value
            if 0 <= reply.index < 65535:
                by_index[reply.index] = name
            if reply.count > 0:
                count[0] = reply.count
            progress.set()

        def complete() -> bool:
            return count[0] >= 0 and len(by_index) >= count[0]

        self._param_collectors.append(collect)
        deadline = loop.time() + timeout_s
        try:
            self._ep.send(mavlink.MAVLink_param_request_list_message(target, self._target_comp))
            while not complete():
                remaining = deadline - loop.time()
                if remaining <= 0:
                    break
                progress.clear()
                try:
                    await asyncio.wait_for(progress.wait(), min(idle_s, remaining))
                    continue
                except (TimeoutError, asyncio.TimeoutError):
                    pass
                # Idle: ask for what is missing, by index (or the whole list if nothing came yet).
                if count[0] < 0:
                    self._ep.send(mavlink.MAVLink_param_request_list_message(target, self._target_comp))
                    continue
                for idx in [i for i in range(count[0]) if i not in by_index][:32]:
                    self._ep.send(mavlink.MAVLink_param_request_read_message(
                        target, self._target_comp, b"", idx))
        finally:
            self._param_collectors.remove(collect)
        if not complete():
            n = max(count[0], 0)
            raise ParamTimeout(f"parameter list from {self.url} incomplete after {timeout_s:g} s: "
                               f"{len(by_index)}/{n if n else '?'} received", dict(got))
        return dict(got)

    async def apply_flight_params(self, profile: AutopilotProfile | None = None, *,
                                  params: tuple[FlightParam, ...] | None = None,
                                  timeout_s: float = 1.0, retries: int = 3) -> list[SavedParam]:
        """Write the parameters a flight needs (``profile.flight_params``, default the session's
        profile; ArduPilot: GUID_OPTIONS |= 8, ATC_ANGLE_BOOST = 0), reading each one's value and type
        first. Returns what to give :meth:`restore_params` afterwards (in the order applied). A
        parameter already at its flight value is not written (``changed`` False). If one fails
        (ParamTimeout, ParamRejected, ValueError), the ones already written are restored before the
        error is raised."""
        prof = profile if profile is not None else self._profile
        todo = prof.flight_params if params is None else params
        saved: list[SavedParam] = []
        try:
            for fp in todo:
                previous = await self.param_get(fp.name, timeout_s, retries)
                ptype = self._param_types[fp.name]
                flight = fp.flight_value(previous)
                changed = not self._param_matches(previous, flight)
                if changed:
                    await self.param_set(fp.name, flight, timeout_s, retries, param_type=ptype)
                saved.append(SavedParam(fp.name, previous, flight, ptype, changed, fp.why))
        except BaseException:
            if saved:
                problems = await self.restore_params(saved, timeout_s=timeout_s, retries=retries)
                for p in problems:
                    log.warning("while undoing flight parameters: %s", p)
            raise
        return saved

    async def restore_params(self, saved: list[SavedParam], *, timeout_s: float = 1.0,
                             retries: int = 3) -> list[str]:
        """Write back the user's values of what :meth:`apply_flight_params` changed (last first).
        Tries every one and never raises for a parameter: returns the problems (empty = all restored),
        each a sentence naming the parameter and the value to set by hand."""
        problems: list[str] = []
        for sp in reversed(saved):
            if not sp.changed:
                continue
            try:
                await self.param_set(sp.name, sp.previous, timeout_s, retries, param_type=sp.param_type)
            except (ParamTimeout, ParamRejected, ValueError, RuntimeError) as exc:
                problems.append(f"{sp.name} not restored to {sp.previous:g} ({exc}): set it by hand")
        return problems

    # ------------------------------------------------------------------ setpoints (hot path)

    def _refuse(self, what: str, values: tuple) -> bool:
        self.refused_setpoints += 1
        n = self.refused_setpoints
        self._flag(f"refused {what} setpoint {values!r}", time.monotonic())
        if n <= 10 or n % 1000 == 0:
            log.warning("refused %s setpoint %r (NaN/Inf or out of range; %d refused)", what, values, n)
        return False

    def send_attitude_target(self, roll: float, pitch: float, yaw: float, thrust_norm: float,
                             body_yaw_rate: float | None = None, *, time_boot_ms: int | None = None,
                             type_mask: int | None = None,
                             body_rates: tuple[float, float, float] | None = None) -> bool:
        """SET_ATTITUDE_TARGET: q from ZYX Euler (rad), collective thrust 0..1, optional body rates (rad/s, FRD).

        Rates: ``body_yaw_rate`` alone gives (0, 0, r) with type_mask 3 (roll/pitch rates ignored: the
        bundled emulator tracks r); ``body_rates`` = (p, q, r) sends all three with type_mask 0 (ArduPilot:
        q's attitude with the rates as feed-forward, all three or none); neither: type_mask 7, yaw
        tracked from q. ``type_mask`` (0..255) overrides the default mask (ValueError if out of range,
        or if both rate arguments are given). NaN/Inf or thrust outside [0, 1] is refused before encoding
        (returns False, ``refused_setpoints`` += 1). ``time_boot_ms`` defaults to that of the latest state
        sample, the one this setpoint answers, so the vehicle can drop a reordered, older setpoint.
        Returns True when the frame was written.
        """
        m = math
        if body_rates is not None:
            if body_yaw_rate is not None:
                raise ValueError("give body_yaw_rate or body_rates, not both")
            rr, pr, yr = body_rates
            if not (m.isfinite(roll) and m.isfinite(pitch) and m.isfinite(yaw) and 0.0 <= thrust_norm <= 1.0
                    and m.isfinite(rr) and m.isfinite(pr) and m.isfinite(yr)):
                return self._refuse("attitude", (roll, pitch, yaw, thrust_norm, body_rates))
            mask = 0
        elif not (m.isfinite(roll) and m.isfinite(pitch) and m.isfinite(yaw) and 0.0 <= thrust_norm <= 1.0
                  and (body_yaw_rate is None or m.isfinite(body_yaw_rate))):
            return self._refuse("attitude", (roll, pitch, yaw, thrust_norm, body_yaw_rate))
        elif body_yaw_rate is None:
            mask, rr, pr, yr = 7, 0.0, 0.0, 0.0
        else:
            mask, rr, pr, yr = 3, 0.0, 0.0, body_yaw_rate
        if type_mask is not None:
            if type_mask.__class__ is not int or not 0 <= type_mask <= 255:
                raise ValueError(f"type_mask must be an integer 0..255, got {type_mask!r}")
            mask = type_mask
        target = self._target
        if target is None or self._closed:
            return False
        hr, hp, hy = 0.5 * roll, 0.5 * pitch, 0.5 * yaw
        cr, sr = m.cos(hr), m.sin(hr)
        cp, sp = m.cos(hp), m.sin(hp)
        cy, sy = m.cos(hy), m.sin(hy)
        q = [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
             cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]
        if time_boot_ms is None:
            latest = self.latest_sample
            time_boot_ms = latest.time_boot_ms if latest is not None else 0
        msg = mavlink.MAVLink_set_attitude_target_message(
            time_boot_ms, target, self._target_comp, mask, q, rr, pr, yr, thrust_norm)
        if self._ep.send(msg):
            self.sent_setpoints += 1
            return True
        return False

    def send_actuator_controls(self, tau_roll: float, tau_pitch: float, tau_yaw: float, thrust: float, *,
                               time_usec: int | None = None) -> bool:
        """SET_ACTUATOR_CONTROL_TARGET group 0: controls[0..3] = roll, pitch, yaw torque (-1..1), thrust (0..1).

        Non-finite or out-of-range values are refused before encoding (False, ``refused_setpoints`` += 1).
        UnsupportedSetup if the profile does not fly torque setpoints (ArduCopter ignores this message:
        every setpoint would be lost and the vehicle left on its GUIDED timeout).
        """
        if not self._torque_ok:
            raise UnsupportedSetup(f"{self._profile.title} does not fly SET_ACTUATOR_CONTROL_TARGET "
                                   f"(torque setpoints): use attitude setpoints")
        if not (-1.0 <= tau_roll <= 1.0 and -1.0 <= tau_pitch <= 1.0 and -1.0 <= tau_yaw <= 1.0
                and 0.0 <= thrust <= 1.0):
            return self._refuse("actuator", (tau_roll, tau_pitch, tau_yaw, thrust))
        target = self._target
        if target is None or self._closed:
            return False
        if time_usec is None:  # stamped with the answered sample's time, as send_attitude_target
            latest = self.latest_sample
            time_usec = latest.time_boot_ms * 1000 if latest is not None else 0
        msg = mavlink.MAVLink_set_actuator_control_target_message(
            time_usec, 0, target, self._target_comp,
            [tau_roll, tau_pitch, tau_yaw, thrust, 0.0, 0.0, 0.0, 0.0])
        if self._ep.send(msg):
            self.sent_setpoints += 1
            return True
        return False

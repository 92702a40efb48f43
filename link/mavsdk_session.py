"""MAVSDK v4 backend (the native ``mavsdk.asyncio`` binding) with the VehicleSession interface.

Use it to fly through MAVSDK instead of our own MAVLink endpoint (e.g. to check the app against an
independent client library). The interface matches :class:`link.session.VehicleSession` where MAVSDK
allows; what it cannot do raises :class:`BackendUnsupported` with the reason.

Mapping (our call -> MAVSDK -> what goes on the wire):

==============================  =====================================  ==========================================
VehicleSession                  MAVSDK v4                              Wire / notes
==============================  =====================================  ==========================================
start()                         Mavsdk(cfg).add_any_connection(url)    URL converted: ``udpin:H:P`` ->
                                                                       ``udpin://H:P``, ``tcp:`` -> ``tcpout://``,
                                                                       serial ``DEV`` + baud -> ``serial://DEV:B``
wait_vehicle(t)                 first_autopilot(t)                     first HEARTBEAT of compid 1
state.connected, link_lost      System.is_connected_state()            MAVSDK's 3 s heartbeat timeout (fixed)
state.armed / mode_name         Telemetry armed / flight_mode          HEARTBEAT base_mode / custom_mode
state.landed_state              Telemetry landed_state                 EXTENDED_SYS_STATE
state x..vz / Sample            Telemetry position_velocity_ned        LOCAL_POSITION_NED
state roll..yaw                 Telemetry attitude_euler               ATTITUDE (deg -> rad here)
state p, q, r                   Telemetry attitude_angular_vel_body    ATTITUDE rates
state.quaternion                Telemetry attitude_quaternion          ATTITUDE_QUATERNION
state.statustext                Telemetry status_text                  STATUSTEXT (severity = 7 - type)
arm() / disarm()                Action arm / disarm                    COMMAND_LONG 400 p1 = 1 / 0
disarm(force=True)              Action kill                            400 p1 = 0, p2 = 21196
start_offboard()                Offboard start                         176 [1|129, 6, 0]; NO_SETPOINT_SET if no
                                                                       setpoint was set first
hold()                          Action hold                            176 [.., 4, 3]
land()                          Action land                            MAV_CMD_NAV_LAND (21)
takeoff(alt_m)                  Action set_takeoff_altitude, takeoff   MIS_TAKEOFF_ALT, MAV_CMD_NAV_TAKEOFF (22)
set_mode_px4(main, sub)         only the four pairs above              others: BackendUnsupported
command_long(...)               (none)                                 BackendUnsupported
param_get / param_set           Param get/set_param_float / _int       PARAM_*; type tried float then int; the
                                                                       value is read back and compared
param_list()                    Param get_all_params                   PARAM_REQUEST_LIST
send_attitude_target(...)       Offboard set_attitude (deg)            SET_ATTITUDE_TARGET, **type_mask 7 always**
send_actuator_controls(...)     Offboard set_actuator_control          SET_ACTUATOR_CONTROL_TARGET group 0
subscribe(msg_type, cb)         (none: no raw messages)                BackendUnsupported
stats                           (none)                                 LinkStats with tx_msgs = setpoints given
                                                                       to MAVSDK, rx_msgs = telemetry updates
==============================  =====================================  ==========================================

Yaw through MAVSDK: ``set_attitude`` always sends type_mask 7 (ignore all body rates), so the vehicle
tracks the quaternion's yaw ANGLE and ``body_yaw_rate`` cannot reach it. When ``body_yaw_rate`` is given
we integrate it here into a yaw-angle setpoint, ``yaw_sp += body_yaw_rate * dt`` (dt from the
``time_boot_ms`` of consecutive calls when given, else from the monotonic clock, clamped to 0..50 ms),
starting from the measured yaw (and restarting from it after a pause of more than 0.25 s). The
vehicle's own yaw-angle loop (PX4 MC_YAW_P) then closes the loop on that angle, so the fixed-time yaw
law is no longer the only yaw loop: expect extra lag compared with the native backend.

Stale setpoints: MAVSDK re-sends the last offboard setpoint every 50 ms (20 Hz) on its own thread, so a
crashed or stalled producer never trips PX4's offboard-loss failsafe (COM_OF_LOSS_T; MAVSDK #2346).
Countermeasure here: a watchdog task checks the age of the last send_* call while offboard is active;
beyond ``setpoint_timeout_s`` (default 0.3 s) it calls ``Offboard.stop()`` (which stops MAVSDK's
re-sending and switches to HOLD), counts ``watchdog_trips`` and sets ``state.last_flag_text``.

Other differences: MAVSDK reports TEMPORARILY_REJECTED and DENIED both as COMMAND_DENIED (mapped to
MAV_RESULT DENIED, 2); its commands time out after 4 x 0.5 s; ``time_boot_ms`` of a Sample comes from
the ATTITUDE timestamp (position has none) and samples are emitted on each position update.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from typing import Any, Callable

from link.session import (
    RESULT_TIMEOUT,
    CommandResult,
    ParamRejected,
    ParamTimeout,
    Sample,
    SampleTimeout,
    SessionClosed,
    VehicleTimeout,
)
from link.session.params import to_float32, validate_param_name, validate_param_value
from link.session.telemetry import publish_sample
from link.state import TelemetryLimits, VehicleState
from link.transport import LinkStats, parse_url

log = logging.getLogger(__name__)

__all__ = ["MavsdkSession", "BackendUnsupported", "to_mavsdk_url"]

_CMD_ARM_DISARM = 400
_CMD_DO_SET_MODE = 176
_CMD_NAV_LAND = 21
_CMD_NAV_TAKEOFF = 22
YAW_RESTART_GAP_S = 0.25
YAW_MAX_DT_S = 0.05

_FLIGHT_MODE_NAMES = {
    "UNKNOWN": "UNKNOWN", "READY": "READY", "TAKEOFF": "TAKEOFF", "HOLD": "HOLD", "MISSION": "MISSION",
    "RETURN_TO_LAUNCH": "RTL", "LAND": "LAND", "OFFBOARD": "OFFBOARD", "FOLLOW_ME": "FOLLOW",
    "MANUAL": "MANUAL", "ALTCTL": "ALTCTL", "POSCTL": "POSCTL", "ACRO": "ACRO",
    "STABILIZED": "STABILIZED", "RATTITUDE": "RATTITUDE",
}
_LANDED_NAMES = {"UNKNOWN": "UNDEFINED", "ON_GROUND": "ON_GROUND", "IN_AIR": "IN_AIR",
                 "TAKING_OFF": "TAKEOFF", "LANDING": "LANDING"}


class BackendUnsupported(RuntimeError):
    """The MAVSDK backend cannot do this (MAVSDK v4 has no API for it)."""


def to_mavsdk_url(url: str, baud: int | None = None) -> str:
    """pymavlink-style connection string -> MAVSDK v4 URL (``udpin://``, ``udpout://``, ``tcpout://``...)."""
    if "://" in url:
        return url  # already MAVSDK style
    u = parse_url(url, baud)
    if u.scheme == "serial":
        return f"serial://{u.device}:{u.baud}"
    scheme = {"udpin": "udpin", "udpout": "udpout", "tcp": "tcpout", "tcpin": "tcpin"}[u.scheme]
    host = u.host or "0.0.0.0"
    if ":" in host:
        host = f"[{host}]"
    return f"{scheme}://{host}:{u.port}"


def _result_from_error(command: int, err: BaseException | None) -> CommandResult:
    """MAVSDK Action/Offboard result -> CommandResult (MAV_RESULT codes where they exist)."""
    if err is None:
        return CommandResult(command, 0, "ACCEPTED", True)
    res = getattr(err, "result", None)
    name = getattr(res, "name", str(res))
    if name.startswith("COMMAND_DENIED"):
        return CommandResult(command, 2, "DENIED", False)
    if name == "TIMEOUT":
        return CommandResult(command, RESULT_TIMEOUT, "TIMEOUT", False)
    if name == "UNSUPPORTED":
        return CommandResult(command, 3, "UNSUPPORTED", False)
    return CommandResult(command, 4, f"FAILED ({name})", False)


class MavsdkSession:
    """VehicleSession-like wrapper over MAVSDK v4 (``mavsdk.asyncio``). ``async with MavsdkSession(url)``."""

    def __init__(
        self,
        url: str,
        *,
        source_system: int = 246,
        source_component: int = 191,
        baud: int | None = None,
        setpoint_timeout_s: float = 0.3,
        limits: TelemetryLimits | None = None,
    ) -> None:
        for name, v in (("source_system", source_system), ("source_component", source_component)):
            if not isinstance(v, int) or not 1 <= v <= 255:
                raise ValueError(f"{name} must be an integer 1..255, got {v!r}")
        if (source_system, source_component) == (255, 190):
            raise ValueError("255/190 is QGroundControl's address (MAVSDK drops it); pick another id")
        if not (math.isfinite(setpoint_timeout_s) and setpoint_timeout_s > 0):
            raise ValueError(f"setpoint_timeout_s must be finite and > 0, got {setpoint_timeout_s!r}")
        self.url = url
        self.mavsdk_url = to_mavsdk_url(url, baud)
        self.source_system = source_system
        self.source_component = source_component
        self.setpoint_timeout_s = float(setpoint_timeout_s)
        self._limits = limits or TelemetryLimits()
        self.state = VehicleState()
        self.latest_sample: Sample | None = None
        self.sample_count = 0
        self.on_sample: Callable[[Sample], Any] | None = None
        self.link_lost = asyncio.Event()
        self.link_restored = asyncio.Event()
        self.refused_setpoints = 0
        self.sent_setpoints = 0
        self.watchdog_trips = 0
        self.callback_errors = 0
        self.param_rejections = 0
        self._stats = LinkStats()
        self._mavsdk = None
        self._system = None
        self._action = self._offboard = self._offboard_raw = self._param = self._telemetry = None
        self._tasks: list[asyncio.Task] = []
        self._sample_waiters: list[asyncio.Future] = []
        self._started = self._closed = False
        self._ever_lost = False
        self._offboard_active = False
        self._last_setpoint_monotonic = 0.0
        self._att_ok = False
        self._att_tbm = 0
        self._yaw_sp: float | None = None
        self._yaw_last_t = 0.0
        self._yaw_last_tbm = 0

    # ------------------------------------------------------------------ lifecycle

    @property
    def stats(self) -> LinkStats:
        return self._stats

    @property
    def target_system(self) -> int | None:
        return self.state.system_id or None

    async def start(self) -> "MavsdkSession":
        if self._closed:
            raise SessionClosed("session is closed")
        if self._started:
            return self
        try:
            from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        except ImportError as e:  # pragma: no cover - mavsdk is a declared dependency
            raise BackendUnsupported(f"the MAVSDK backend needs mavsdk>=4 (mavsdk.asyncio): {e}") from e
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        cfg.system_id = self.source_system
        cfg.component_id = self.source_component
        self._mavsdk = Mavsdk(cfg)
        await self._mavsdk.add_any_connection(self.mavsdk_url)
        self._started = True
        return self

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            try:
                await t
            except (asyncio.CancelledError, Exception):  # noqa: BLE001
                pass
        self._tasks.clear()
        exc = SessionClosed(f"session on {self.url} closed")
        for fut in self._sample_waiters:
            if not fut.done():
                fut.set_exception(exc)
        self._sample_waiters.clear()
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None

    async def __aenter__(self) -> "MavsdkSession":
        return await self.start()

    async def __aexit__(self, *exc_info) -> None:
        await self.close()

    def _require_system(self):
        if self._closed:
            raise SessionClosed(f"session on {self.url} is closed")
        if self._system is None:
            raise RuntimeError(f"no vehicle on {self.url} yet: await wait_vehicle() first")
        return self._system

    async def wait_vehicle(self, timeout_s: float = 10.0) -> VehicleState:
        """Wait for MAVSDK's first autopilot; VehicleTimeout naming the URL otherwise."""
        if not self._started:
            raise RuntimeError("MavsdkSession.start() has not been called")
        if self._system is None:
            system = await self._mavsdk.first_autopilot(timeout_s=timeout_s)
            if system is None:
                raise VehicleTimeout(f"no autopilot HEARTBEAT (component 1) on {self.url} "
                                     f"(MAVSDK {self.mavsdk_url}) within {timeout_s:g} s")
            self._attach(system)
            sysid = await system.get_system_id()
            st = self.state
            st.system_id, st.component_id = sysid, 1
            st.connected = True
            st.last_heartbeat_monotonic = time.monotonic()
            try:  # MAVSDK's own enums -> MAV_AUTOPILOT / MAV_TYPE values
                ap = getattr(await system.autopilot_type(), "name", "")
                st.autopilot = {"PX4": 12, "ARDUPILOT": 3, "GENERIC": 0}.get(ap, 0)
                vt = getattr(await system.vehicle_type(), "name", "")
                st.vehicle_type = {"MULTICOPTER": 2, "FIXED_WING": 1, "ROVER": 10, "SUBMARINE": 12}.get(vt, 0)
            except Exception:  # noqa: BLE001 - informative only
                pass
        return self.state.copy()

    def _attach(self, system) -> None:
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.param import ParamAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        self._system = system
        self._action = ActionAsync(system)
        self._offboard = OffboardAsync(system)
        self._offboard_raw = self._offboard._plugin  # sync calls: set_* only queue a message
        self._param = ParamAsync(system)
        tel = self._telemetry = TelemetryAsync(system)
        pumps = [
            (tel.subscribe_attitude_euler(), self._on_euler),
            (tel.subscribe_attitude_angular_velocity_body(), self._on_rates),
            (tel.subscribe_attitude_quaternion(), self._on_quaternion),
            (tel.subscribe_position_velocity_ned(), self._on_position),
            (tel.subscribe_armed(), self._on_armed),
            (tel.subscribe_flight_mode(), self._on_flight_mode),
            (tel.subscribe_landed_state(), self._on_landed),
            (tel.subscribe_status_text(), self._on_status_text),
            (system.is_connected_state(), self._on_connected),
        ]
        loop = asyncio.get_running_loop()
        for agen, fn in pumps:
            self._tasks.append(loop.create_task(self._pump(agen, fn)))
        self._tasks.append(loop.create_task(self._watchdog()))

    async def _pump(self, agen, fn: Callable[[Any], None]) -> None:
        try:
            async for item in agen:
                self._stats.rx_msgs += 1
                self._stats.last_rx_monotonic = time.monotonic()
                try:
                    fn(item)
                except Exception:  # noqa: BLE001
                    self.callback_errors += 1
                    log.exception("handling MAVSDK telemetry %r failed", item)
        except asyncio.CancelledError:
            raise
        except Exception:  # noqa: BLE001
            log.exception("MAVSDK subscription ended")

    # ------------------------------------------------------------------ telemetry -> state

    def _flag(self, text: str) -> None:
        self.state.last_flag_text = text
        self.state.last_flag_monotonic = time.monotonic()

    def _invalid(self, what: str) -> None:
        st = self.state
        st.invalid_samples += 1
        self._flag(f"invalid {what} telemetry discarded")

    def _on_euler(self, e) -> None:
        a = self._limits.max_angle_rad
        roll, pitch, yaw = math.radians(e.roll_deg), math.radians(e.pitch_deg), math.radians(e.yaw_deg)
        if not (abs(roll) <= a and abs(pitch) <= a and abs(yaw) <= a):
            self._att_ok = False
            self._invalid("attitude")
            return
        st = self.state
        st.roll, st.pitch, st.yaw = roll, pitch, yaw
        self._att_ok = True
        self._att_tbm = int(e.timestamp_us // 1000) if e.timestamp_us else self._att_tbm

    def _on_rates(self, w) -> None:
        m = self._limits.max_rate_rad_s
        if not (abs(w.roll_rad_s) <= m and abs(w.pitch_rad_s) <= m and abs(w.yaw_rad_s) <= m):
            self._att_ok = False
            self._invalid("angular velocity")
            return
        st = self.state
        st.p, st.q, st.r = w.roll_rad_s, w.pitch_rad_s, w.yaw_rad_s

    def _on_quaternion(self, q) -> None:
        n2 = q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z
        if not abs(n2 - 1.0) <= 2.0 * self._limits.quat_norm_tol:
            self._invalid("quaternion")
            return
        self.state.quaternion = (q.w, q.x, q.y, q.z)

    def _on_position(self, pv) -> None:
        p, v = pv.position, pv.velocity
        pm, vm = self._limits.max_pos_m, self._limits.max_vel_m_s
        x, y, z = p.north_m, p.east_m, p.down_m
        vx, vy, vz = v.north_m_s, v.east_m_s, v.down_m_s
        if not (abs(x) <= pm and abs(y) <= pm and abs(z) <= pm
                and abs(vx) <= vm and abs(vy) <= vm and abs(vz) <= vm):
            self._invalid("position")
            return
        st = self.state
        st.x, st.y, st.z, st.vx, st.vy, st.vz = x, y, z, vx, vy, vz
        if not self._att_ok:
            return
        st.time_boot_ms = self._att_tbm
        s = Sample(self._att_tbm, x, y, z, vx, vy, vz, st.roll, st.pitch, st.yaw, st.p, st.q, st.r,
                   time.monotonic())
        publish_sample(self, s, self._hook_failed)

    def _hook_failed(self) -> None:
        self.callback_errors += 1
        log.exception("on_sample hook raised")

    def _on_armed(self, armed: bool) -> None:
        self.state.armed = bool(armed)
        self.state.last_heartbeat_monotonic = time.monotonic()  # armed comes from each HEARTBEAT

    def _on_flight_mode(self, mode) -> None:
        name = getattr(mode, "name", str(mode))
        self.state.mode_name = _FLIGHT_MODE_NAMES.get(name, name)
        self.state.last_heartbeat_monotonic = time.monotonic()

    def _on_landed(self, ls) -> None:
        name = getattr(ls, "name", str(ls))
        self.state.landed_state = _LANDED_NAMES.get(name, name)

    def _on_status_text(self, t) -> None:
        severity = 7 - int(getattr(t, "type", 1))  # MAVSDK StatusTextType counts up from DEBUG
        self.state.statustext.append((time.monotonic(), severity, t.text))

    def _on_connected(self, connected: bool) -> None:
        st = self.state
        if connected and not st.connected:
            st.connected = True
            if self._ever_lost:
                self.link_lost.clear()
                self.link_restored.set()
                self._flag("link restored")
        elif not connected and st.connected:
            st.connected = False
            self._ever_lost = True
            self.link_restored.clear()
            self.link_lost.set()
            self._flag("link lost: MAVSDK reports the vehicle disconnected (3 s without HEARTBEAT)")

    async def next_sample(self, timeout_s: float, after: int | None = None) -> Sample:
        """Same contract as VehicleSession.next_sample."""
        if after is None:
            after = self.sample_count
        if self.sample_count > after:
            return self.latest_sample
        if self._closed:
            raise SessionClosed(f"session on {self.url} is closed")
        fut = asyncio.get_running_loop().create_future()
        self._sample_waiters.append(fut)
        try:
            await asyncio.wait_for(fut, timeout_s)
        except (TimeoutError, asyncio.TimeoutError):
            raise SampleTimeout(f"no state sample from {self.url} within {timeout_s:g} s") from None
        finally:
            if fut in self._sample_waiters:
                self._sample_waiters.remove(fut)
        return self.latest_sample

    def subscribe(self, msg_type: str | None, callback: Callable[[Any], Any]) -> Callable[[], None]:
        raise BackendUnsupported("the MAVSDK backend has no raw MAVLink messages; use the native "
                                 "VehicleSession (link.session) to subscribe to messages")

    # ------------------------------------------------------------------ commands

    async def _action_call(self, command: int, coro_fn) -> CommandResult:
        self._require_system()
        try:
            await coro_fn()
        except Exception as e:  # noqa: BLE001 - ActionError / OffboardError carry the result
            if not hasattr(e, "result"):
                raise
            res = _result_from_error(command, e)
            log.warning("MAVSDK command %d: %s (%s)", command, res.result_name, e)
            return res
        return _result_from_error(command, None)

    async def command_long(self, command: int, params: tuple[float, ...] = (), **_: Any) -> CommandResult:
        raise BackendUnsupported(f"MAVSDK v4 has no generic COMMAND_LONG; command {command} needs the "
                                 "native VehicleSession")

    async def arm(self) -> CommandResult:
        return await self._action_call(_CMD_ARM_DISARM, lambda: self._action.arm())

    async def disarm(self, force: bool = False) -> CommandResult:
        if force:
            return await self._action_call(_CMD_ARM_DISARM, lambda: self._action.kill())
        return await self._action_call(_CMD_ARM_DISARM, lambda: self._action.disarm())

    async def start_offboard(self) -> CommandResult:
        res = await self._action_call(_CMD_DO_SET_MODE, lambda: self._offboard.start())
        if res.accepted:
            self._offboard_active = True
            self._last_setpoint_monotonic = max(self._last_setpoint_monotonic, time.monotonic())
        return res

    async def stop_offboard(self) -> CommandResult:
        """Offboard.stop(): stops MAVSDK's setpoint re-sending and switches to HOLD."""
        self._offboard_active = False
        return await self._action_call(_CMD_DO_SET_MODE, lambda: self._offboard.stop())

    async def hold(self) -> CommandResult:
        if self._offboard_active:
            return await self.stop_offboard()
        return await self._action_call(_CMD_DO_SET_MODE, lambda: self._action.hold())

    async def land(self) -> CommandResult:
        self._offboard_active = False
        return await self._action_call(_CMD_NAV_LAND, lambda: self._action.land())

    async def takeoff(self, alt_m: float) -> CommandResult:
        if isinstance(alt_m, bool) or not isinstance(alt_m, (int, float)) or not (math.isfinite(alt_m) and alt_m > 0):
            raise ValueError(f"takeoff altitude must be a finite positive number of metres, got {alt_m!r}")
        res = await self._action_call(_CMD_NAV_TAKEOFF, lambda: self._action.set_takeoff_altitude(float(alt_m)))
        if not res.accepted:
            return res
        return await self._action_call(_CMD_NAV_TAKEOFF, lambda: self._action.takeoff())

    async def set_mode_px4(self, main: int, sub: int = 0) -> CommandResult:
        if (main, sub) == (6, 0):
            return await self.start_offboard()
        if (main, sub) == (4, 3):
            return await self.hold()
        if (main, sub) == (4, 6):
            return await self.land()
        raise BackendUnsupported(f"MAVSDK v4 cannot select PX4 mode {main}/{sub} directly; "
                                 "use the native VehicleSession")

    # ------------------------------------------------------------------ parameters

    async def _get_typed(self, name: str) -> tuple[float, bool]:
        """(value, is_int): MAVSDK needs the type, so try float first, then int on WRONG_TYPE."""
        from mavsdk.asyncio.plugins.param import ParamError

        try:
            return float(await self._param.get_param_float(name)), False
        except ParamError as e:
            if e.result.name not in ("WRONG_TYPE", "TYPE_MISMATCH"):
                raise ParamTimeout(f"MAVSDK param get {name} on {self.url}: {e.result.name}") from e
        try:
            return float(await self._param.get_param_int(name)), True
        except ParamError as e:
            raise ParamTimeout(f"MAVSDK param get {name} on {self.url}: {e.result.name}") from e

    async def param_get(self, name: str, timeout_s: float = 1.0, retries: int = 3) -> float:
        """MAVSDK Param get. MAVSDK's own timeout and retries apply (0.5 s x 5), not ours."""
        validate_param_name(name)
        self._require_system()
        value, _ = await self._get_typed(name)
        self.state.params[name] = value
        return value

    async def param_set(self, name: str, value: float, timeout_s: float = 1.0, retries: int = 3, *,
                        param_type: int | None = None) -> float:
        """Validate (ValueError, nothing sent), set through MAVSDK, read back, compare (ParamRejected)."""
        validate_param_name(name)
        value = validate_param_value(name, value)
        self._require_system()
        from mavsdk.asyncio.plugins.param import ParamError

        current, is_int = await self._get_typed(name)
        if param_type is not None:
            is_int = param_type in (1, 2, 3, 4, 5, 6)
        if is_int and value != int(value):
            raise ValueError(f"parameter {name} is an integer, got {value!r}")
        try:
            if is_int:
                await self._param.set_param_int(name, int(value))
            else:
                await self._param.set_param_float(name, value)
        except ParamError as e:
            self.param_rejections += 1
            raise ParamRejected(name, value, current, f"MAVSDK: {e.result.name}") from e
        got, _ = await self._get_typed(name)
        self.state.params[name] = got
        f32 = to_float32(value)
        if not (got == f32 or math.isclose(got, f32, rel_tol=2e-7, abs_tol=1e-30)):
            self.param_rejections += 1
            reason = self.state.statustext[-1][2] if self.state.statustext else None
            raise ParamRejected(name, value, got, reason)
        return got

    async def param_list(self, timeout_s: float = 10.0, **_: Any) -> dict[str, float]:
        self._require_system()
        allp = await asyncio.wait_for(self._param.get_all_params(), timeout_s)
        out = {p.name: float(p.value) for p in allp.float_params}
        out.update({p.name: float(p.value) for p in allp.int_params})
        self.state.params.update(out)
        return out

    def send_param_set_nowait(self, name: str, value: float) -> bool:
        """Validated, then a background MAVSDK set (float); failures are flagged in state.last_flag_text."""
        validate_param_name(name)
        value = validate_param_value(name, value)
        self._require_system()

        async def job():
            try:
                await self.param_set(name, value)
            except Exception as e:  # noqa: BLE001
                self._flag(f"parameter {name} = {value!r} failed: {e}")
                log.warning("background param set %s failed: %s", name, e)

        self._tasks.append(asyncio.get_running_loop().create_task(job()))
        return True

    # ------------------------------------------------------------------ setpoints

    def _refuse(self, what: str, values: tuple) -> bool:
        self.refused_setpoints += 1
        self._flag(f"refused {what} setpoint {values!r}")
        if self.refused_setpoints <= 10:
            log.warning("refused %s setpoint %r (NaN/Inf or out of range)", what, values)
        return False

    def _yaw_from_rate(self, rate: float, time_boot_ms: int) -> float:
        now = time.monotonic()
        if self._yaw_sp is None or now - self._yaw_last_t > YAW_RESTART_GAP_S:
            self._yaw_sp = self.state.yaw
            dt = 0.0
        elif time_boot_ms and self._yaw_last_tbm:
            dt = (time_boot_ms - self._yaw_last_tbm) * 1e-3
        else:
            dt = now - self._yaw_last_t
        dt = min(max(dt, 0.0), YAW_MAX_DT_S)
        yaw = self._yaw_sp + rate * dt
        yaw = (yaw + math.pi) % (2.0 * math.pi) - math.pi
        self._yaw_sp = yaw
        self._yaw_last_t = now
        self._yaw_last_tbm = time_boot_ms
        return yaw

    def send_attitude_target(self, roll: float, pitch: float, yaw: float, thrust_norm: float,
                             body_yaw_rate: float | None = None, *, time_boot_ms: int = 0) -> bool:
        """Offboard.set_attitude (type_mask 7); ``body_yaw_rate`` is integrated into the yaw angle."""
        m = math
        if not (m.isfinite(roll) and m.isfinite(pitch) and m.isfinite(yaw) and 0.0 <= thrust_norm <= 1.0
                and (body_yaw_rate is None or m.isfinite(body_yaw_rate))):
            return self._refuse("attitude", (roll, pitch, yaw, thrust_norm, body_yaw_rate))
        if self._offboard_raw is None or self._closed:
            return False
        from mavsdk.asyncio.plugins.offboard import Attitude

        if body_yaw_rate is not None:
            yaw = self._yaw_from_rate(body_yaw_rate, time_boot_ms)
        else:
            self._yaw_sp = None
        try:
            self._offboard_raw.set_attitude(Attitude(m.degrees(roll), m.degrees(pitch), m.degrees(yaw),
                                                     float(thrust_norm)))
        except Exception as e:  # noqa: BLE001 - OffboardError
            self._stats.tx_errors += 1
            log.warning("MAVSDK set_attitude failed: %s", e)
            return False
        self._setpoint_sent()
        return True

    def send_actuator_controls(self, tau_roll: float, tau_pitch: float, tau_yaw: float, thrust: float, *,
                               time_usec: int = 0) -> bool:
        """Offboard.set_actuator_control, group 0 = [roll, pitch, yaw, thrust, NaN x 4]."""
        if not (-1.0 <= tau_roll <= 1.0 and -1.0 <= tau_pitch <= 1.0 and -1.0 <= tau_yaw <= 1.0
                and 0.0 <= thrust <= 1.0):
            return self._refuse("actuator", (tau_roll, tau_pitch, tau_yaw, thrust))
        if self._offboard_raw is None or self._closed:
            return False
        if not hasattr(self._offboard_raw, "set_actuator_control"):
            raise BackendUnsupported("this MAVSDK build has no Offboard.set_actuator_control; use the native "
                                     "VehicleSession for --setpoint torque")
        from mavsdk.asyncio.plugins.offboard import ActuatorControl, ActuatorControlGroup

        nan = math.nan
        group = ActuatorControlGroup([float(tau_roll), float(tau_pitch), float(tau_yaw), float(thrust),
                                      nan, nan, nan, nan])
        try:
            self._offboard_raw.set_actuator_control(ActuatorControl([group]))
        except Exception as e:  # noqa: BLE001
            self._stats.tx_errors += 1
            log.warning("MAVSDK set_actuator_control failed: %s", e)
            return False
        self._setpoint_sent()
        return True

    def _setpoint_sent(self) -> None:
        self.sent_setpoints += 1
        self._stats.tx_msgs += 1
        self._last_setpoint_monotonic = time.monotonic()

    async def _watchdog(self) -> None:
        """Stop offboard when our producer stops (MAVSDK would keep re-sending its last setpoint)."""
        tick = min(0.05, self.setpoint_timeout_s / 4.0)
        while True:
            await asyncio.sleep(tick)
            if not self._offboard_active:
                continue
            age = time.monotonic() - self._last_setpoint_monotonic
            if age > self.setpoint_timeout_s:
                self.watchdog_trips += 1
                self._offboard_active = False
                self._flag(f"setpoint watchdog: no setpoint for {age * 1e3:.0f} ms, offboard stopped")
                log.error("no setpoint for %.0f ms: stopping MAVSDK offboard (it would re-send the last one)",
                          age * 1e3)
                try:
                    await self._offboard.stop()
                except Exception as e:  # noqa: BLE001
                    log.error("Offboard.stop() failed: %s", e)

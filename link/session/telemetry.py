"""The session's telemetry part: the vehicle's HEARTBEAT (discovery, mode, link watchdog, offboard
loss), state samples (ATTITUDE paired with LOCAL_POSITION_NED of the same period, range-checked),
EXTENDED_SYS_STATE and STATUSTEXT. Its handlers run in the session's one reader."""

from __future__ import annotations

import asyncio
import logging
from typing import TYPE_CHECKING, Any, Callable

from link.session.types import (
    AUTOPILOT_COMPONENT,
    MAV_AUTOPILOT_INVALID,
    MODE_REQUEST_GRACE_S,
    SAMPLE_PAIRING_MS,
    Sample,
    SampleTimeout,
    VehicleTimeout,
)
from link.state import VehicleState, landed_state_name
from link.transport import mavlink
from link.wire.modes import decode_mode

if TYPE_CHECKING:
    from link.session.vehicle import VehicleSession

log = logging.getLogger("link.session")

MAV_TYPE_GCS = 6
MAX_OTHER_SOURCES = 16  # other controllers / ground stations remembered (a flood of ids cannot grow it)

__all__ = ["Telemetry", "publish_sample"]


def publish_sample(holder: Any, sample: Sample, hook_failed: Callable[[], None]) -> None:
    """Make ``sample`` the holder's newest (``latest_sample``, ``sample_count``), wake the futures
    in its ``_sample_waiters`` and call its ``on_sample`` hook; ``hook_failed()`` runs (inside the
    except block) when the hook raises. Shared by both session backends."""
    holder.latest_sample = sample
    holder.sample_count += 1
    if holder._sample_waiters:
        waiters, holder._sample_waiters = holder._sample_waiters, []
        for fut in waiters:
            if not fut.done():
                fut.set_result(None)
    cb = holder.on_sample
    if cb is not None:
        try:
            cb(sample)
        except Exception:  # noqa: BLE001 - a display hook must not stop the reader
            hook_failed()


class Telemetry:
    """State of the vehicle as received. ``latest_sample`` is the last valid :class:`Sample`,
    ``sample_count`` how many were emitted; ``on_sample`` (a callable or None) is called from the
    reader for each one: keep it short. ``link_lost`` / ``link_restored`` are asyncio.Events toggled
    by the HEARTBEAT watchdog; ``offboard_lost`` is set when the vehicle leaves the profile's offboard
    mode and cleared when it reports it again."""

    def __init__(self, session: "VehicleSession") -> None:
        self._s = session
        self._limits = session._limits
        self.latest_sample: Sample | None = None
        self.sample_count = 0
        self.on_sample: Callable[[Sample], Any] | None = None
        self.link_lost = asyncio.Event()
        self.link_restored = asyncio.Event()
        self.offboard_lost = asyncio.Event()
        self._statustext_count = 0  # STATUSTEXTs received (the deque keeps the newest 100)
        self._vehicle_seen = asyncio.Event()
        self._ever_lost = False
        self._sample_waiters: list[asyncio.Future] = []
        # Sample assembly (see _on_attitude / _on_local_position).
        self._att_tbm: int | None = None
        self._att_ok = False
        self._bad_tbm: int | None = None

    @property
    def statustext_count(self) -> int:
        """STATUSTEXTs received so far (``state.statustext`` keeps the newest 100)."""
        return self._statustext_count

    def close(self, exc: BaseException) -> None:
        """Wake every sample waiter with ``exc``."""
        for fut in self._sample_waiters:
            if not fut.done():
                fut.set_exception(exc)
        self._sample_waiters.clear()

    async def wait_vehicle(self, timeout_s: float = 10.0) -> VehicleState:
        """Wait for the first HEARTBEAT of an autopilot (compid 1); VehicleTimeout names the URL."""
        self._s._require_open()
        if not self._vehicle_seen.is_set():
            try:
                await asyncio.wait_for(self._vehicle_seen.wait(), timeout_s)
            except (TimeoutError, asyncio.TimeoutError):
                raise VehicleTimeout(self._no_vehicle_message(timeout_s)) from None
        return self._s.state.copy()

    def _no_vehicle_message(self, timeout_s: float) -> str:
        who = f"system {self._s._want_system}" if self._s._want_system is not None else "any system"
        u = self._s._ep.url
        hint = ""
        if u.scheme == "udpin":
            hint = f" (udpin: the vehicle must send to port {u.port} first)"
        elif u.scheme in ("udpout", "tcp"):
            hint = f" (is the vehicle listening on {u.host}:{u.port}?)"
        ls = self._s._ep.stats
        why = ""
        if ls.signing_rejected or ls.unsigned_rejected:
            why = (f"; {ls.unsigned_rejected} unsigned and {ls.signing_rejected} badly signed, replayed or too old "
                   f"frames rejected by signing: do both ends use the same key?")
        return (f"no autopilot HEARTBEAT (component 1, {who}) on {self._s.url} within {timeout_s:g} s"
                f"{hint}; {ls.rx_msgs} messages received{why}")

    def _on_heartbeat(self, msg, now: float) -> None:
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if self._s._target is None:
            if comp != AUTOPILOT_COMPONENT or msg.autopilot == MAV_AUTOPILOT_INVALID:
                return
            if self._s._want_system is not None and src != self._s._want_system:
                return
            self._s._target = src
            self._s.state.system_id = src
            self._s.state.component_id = comp
            log.info("vehicle %d/%d found on %s (autopilot %d, type %d)", src, comp, self._s.url,
                     msg.autopilot, msg.type)
            buf = msg.get_msgbuf()
            if not self._s._ep.signing_enabled and buf[0] == mavlink.PROTOCOL_MARKER_V2 \
                    and buf[2] & mavlink.MAVLINK_IFLAG_SIGNED:
                # It signs, we do not: it will most likely drop every command and setpoint we send.
                self._s._flag("the vehicle signs its messages but signing is off here: it will ignore our "
                           "unsigned commands (give the same signing key)", now)
                log.warning("vehicle %d on %s signs its messages but this session has no signing key: "
                            "its commands and setpoints will most likely be rejected", src, self._s.url)
            self._s._send_heartbeat()  # let a udpin/tcpin peer see us at once, not up to 1 s later
        elif src != self._s._target or comp != self._s._target_comp:
            if msg.type == MAV_TYPE_GCS and (src, comp) != (self._s.source_system, self._s.source_component):
                others = self._s.state.other_gcs
                if (src, comp) in others or len(others) < MAX_OTHER_SOURCES:
                    others[(src, comp)] = now
            return
        st = self._s.state
        st.last_heartbeat_monotonic = now
        st.autopilot = msg.autopilot
        st.vehicle_type = msg.type
        st.system_status = msg.system_status
        st.base_mode = msg.base_mode
        st.custom_mode = msg.custom_mode
        st.armed = bool(msg.base_mode & 128)
        prev_mode = st.mode_name
        if self._s._profile_set:
            st.mode_name = self._s._profile.decode_mode(msg.base_mode, msg.custom_mode)
        else:
            st.mode_name = decode_mode(msg.autopilot, msg.base_mode, msg.custom_mode)
        if st.mode_name != prev_mode:
            off = self._s._offboard_mode
            if st.mode_name == off:
                self.offboard_lost.clear()
            elif prev_mode == off:
                self.offboard_lost.set()
                t_req, mode_req = self._s._mode_requested
                if msg.custom_mode == mode_req and now - t_req < MODE_REQUEST_GRACE_S:
                    log.info("vehicle %d on %s left %s (now %s, as requested)", src, self._s.url, off, st.mode_name)
                else:  # its failsafe, a pilot, another GCS
                    self._s._flag(f"vehicle left {off} (now {st.mode_name})", now)
                    log.warning("vehicle %d on %s left %s (now %s)", src, self._s.url, off, st.mode_name)
        if not st.connected:
            st.connected = True
            if self._ever_lost:
                self.link_lost.clear()
                self.link_restored.set()
                self._s._flag("link restored", now)
                log.warning("link to vehicle %d on %s restored", src, self._s.url)
        self._vehicle_seen.set()

    def _check_link(self, now: float) -> None:
        st = self._s.state
        if st.connected and now - st.last_heartbeat_monotonic > self._s.link_timeout_s:
            st.connected = False
            self._ever_lost = True
            self.link_restored.clear()
            self.link_lost.set()
            self._s._flag(f"link lost: no HEARTBEAT for {self._s.link_timeout_s:g} s", now)
            log.warning("link to vehicle on %s lost (no HEARTBEAT for %.1f s)", self._s.url,
                        now - st.last_heartbeat_monotonic)

    def _invalid(self, tbm: int, what: str, now: float) -> None:
        # One count per sample (time_boot_ms), however many of its messages are bad.
        if tbm != self._bad_tbm:
            self._bad_tbm = tbm
            st = self._s.state
            st.invalid_samples += 1
            self._s._flag(f"invalid {what} at time_boot_ms={tbm}: sample discarded", now)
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
        st = self._s.state
        st.roll, st.pitch, st.yaw, st.p, st.q, st.r = roll, pitch, yaw, p, q, r

    def _on_attitude_quaternion(self, msg, now: float) -> None:
        q1, q2, q3, q4 = msg.q1, msg.q2, msg.q3, msg.q4
        n2 = q1 * q1 + q2 * q2 + q3 * q3 + q4 * q4
        if not abs(n2 - 1.0) <= 2.0 * self._limits.quat_norm_tol:
            self._invalid(msg.time_boot_ms, "ATTITUDE_QUATERNION", now)
            return
        self._s.state.quaternion = (q1, q2, q3, q4)

    def _on_local_position(self, msg, now: float) -> None:
        tbm = msg.time_boot_ms
        pm = self._limits.max_pos_m
        vm = self._limits.max_vel_m_s
        x, y, z, vx, vy, vz = msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz
        if not (abs(x) <= pm and abs(y) <= pm and abs(z) <= pm
                and abs(vx) <= vm and abs(vy) <= vm and abs(vz) <= vm):
            self._invalid(tbm, "LOCAL_POSITION_NED", now)
            return
        st = self._s.state
        st.x, st.y, st.z, st.vx, st.vy, st.vz = x, y, z, vx, vy, vz
        att = self._att_tbm
        # LOCAL_POSITION_NED closes the sample; it needs a good ATTITUDE of the same period.
        if att is None or not self._att_ok or abs(tbm - att) > SAMPLE_PAIRING_MS:
            return
        st.time_boot_ms = tbm
        s = Sample(tbm, x, y, z, vx, vy, vz, st.roll, st.pitch, st.yaw, st.p, st.q, st.r, now)
        publish_sample(self, s, self._hook_failed)

    def _hook_failed(self) -> None:
        self._s._callback_failed("on_sample hook")

    def _on_extended_sys_state(self, msg, now: float) -> None:
        self._s.state.landed_state = landed_state_name(msg.landed_state)

    def _on_attitude_target(self, msg, now: float) -> None:
        thrust = msg.thrust
        if abs(thrust) <= 1.0:  # also False for NaN
            st = self._s.state
            st.attitude_target_thrust = thrust
            st.attitude_target_count += 1
            st.attitude_target_rx_monotonic = now

    def _on_foreign_setpoint(self, msg, now: float) -> None:
        """A setpoint on our link from a source that is not the vehicle: ours echoed by a router are
        skipped; another source's, addressed to our vehicle (or to all), is another controller."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        s = self._s
        if src == (s.source_system, s.source_component):
            return
        target = s._target
        tsys = getattr(msg, "target_system", 0)
        if target is not None and tsys not in (0, target):
            return
        others = s.state.foreign_setpoint_sources
        if (src in others or len(others) < MAX_OTHER_SOURCES) and s.state.note_foreign_setpoint(src, now):
            log.warning("setpoints from another source %d/%d on %s", src[0], src[1], s.url)

    def _on_statustext(self, msg, now: float) -> None:
        text = msg.text
        if isinstance(text, (bytes, bytearray)):
            text = bytes(text).split(b"\0", 1)[0].decode("utf-8", "replace")
        self._s.state.statustext.append((now, msg.severity, text))
        self._statustext_count += 1

    async def next_sample(self, timeout_s: float, after: int | None = None) -> Sample:
        """The newest sample once ``sample_count > after`` (default: the count now, i.e. the next one).

        Passing the ``sample_count`` you last consumed never misses a sample that arrived meanwhile.
        SampleTimeout after ``timeout_s``; SessionClosed if the session closes.
        """
        if after is None:
            after = self.sample_count
        if self.sample_count > after:
            return self.latest_sample
        self._s._require_open()
        fut = asyncio.get_running_loop().create_future()
        self._sample_waiters.append(fut)
        try:
            await asyncio.wait_for(fut, timeout_s)
        except (TimeoutError, asyncio.TimeoutError):
            raise SampleTimeout(f"no state sample from {self._s.url} within {timeout_s:g} s") from None
        finally:
            if not fut.done() or fut.cancelled():
                try:
                    self._sample_waiters.remove(fut)
                except ValueError:
                    pass
        return self.latest_sample

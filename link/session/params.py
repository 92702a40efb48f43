"""The session's parameter part: PARAM_REQUEST_READ / PARAM_SET / PARAM_REQUEST_LIST with bounded
retries, values decoded with the session profile's encoding (:mod:`link.wire.params`), fire-and-forget
writes checked on their echo, and the parameters a flight changes and restores."""

from __future__ import annotations

import asyncio
import logging
import math
import struct
import time
from typing import TYPE_CHECKING, Any, Callable

from link.profiles import AutopilotProfile, FlightParam
from link.session.types import MAV_PARAM_TYPE_REAL32, ParamRejected, ParamTimeout, SavedParam
from link.transport import mavlink
from link.wire.params import FLOAT32_MAX, PARAM_ID_MAX_LEN

if TYPE_CHECKING:
    from link.session.vehicle import VehicleSession

log = logging.getLogger("link.session")

__all__ = ["Params", "validate_param_name", "validate_param_value", "to_float32"]


def to_float32(value: float) -> float:
    """``value`` rounded to float32, as it travels in ``param_value``."""
    return struct.unpack("<f", struct.pack("<f", value))[0]


def validate_param_name(name: Any) -> bytes:
    """The PARAM_* param_id bytes of ``name``; ValueError unless 1..16 ASCII characters."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"parameter name must be a non-empty string, got {name!r}")
    if len(name) > PARAM_ID_MAX_LEN:
        raise ValueError(f"parameter name {name!r} is longer than {PARAM_ID_MAX_LEN} characters")
    try:
        return name.encode("ascii")
    except UnicodeEncodeError:
        raise ValueError(f"parameter name {name!r} is not ASCII") from None


def validate_param_value(name: str, value: Any) -> float:
    """``value`` as a float that fits float32; ValueError for a non-number, NaN/Inf or overflow."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"parameter {name}: value must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"parameter {name}: value must be finite, got {value!r}")
    if abs(value) > FLOAT32_MAX:
        raise ValueError(f"parameter {name}: {value!r} does not fit a float32")
    return value


class _ParamReply:
    __slots__ = ("value", "param_type", "index", "count")

    def __init__(self, value: float, param_type: int, index: int, count: int) -> None:
        self.value = value
        self.param_type = param_type
        self.index = index
        self.count = count


class Params:
    """The vehicle's parameters. ``param_rejections`` counts writes the vehicle refused."""

    def __init__(self, session: "VehicleSession") -> None:
        self._s = session
        self.param_rejections = 0
        self._param_waiters: dict[str, list[asyncio.Future]] = {}
        self._param_types: dict[str, int] = {}
        self._param_wire: dict[str, float] = {}  # PARAM_VALUE.param_value as received (re-decoded on a new profile)
        self._param_collectors: list[Callable[[str, _ParamReply], None]] = []
        self._nowait_expect: dict[str, float] = {}

    def param_type(self, name: str) -> int | None:
        """The MAV_PARAM_TYPE learnt from the vehicle for ``name`` (None before a read)."""
        return self._param_types.get(name)

    def redecode(self, profile: AutopilotProfile) -> None:
        """Decode every value read so far again with ``profile``'s encoding (into ``state.params``)."""
        params = self._s.state.params
        for name, wire in self._param_wire.items():
            params[name] = profile.decode_param(wire, self._param_types[name])

    def close(self, exc: BaseException) -> None:
        """Wake every parameter waiter with ``exc``."""
        for futs in self._param_waiters.values():
            for fut in futs:
                if not fut.done():
                    fut.set_exception(exc)
        self._param_waiters.clear()

    @staticmethod
    def _param_matches(got: float, asked: float) -> bool:
        a = to_float32(asked)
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
        raise ParamTimeout(f"no PARAM_VALUE for {name} from {self._s.url} after {retries + 1} request(s) "
                           f"of {timeout_s:g} s")

    async def param_get(self, name: str, timeout_s: float = 1.0, retries: int = 3) -> float:
        """Read one parameter (PARAM_REQUEST_READ by name); ParamTimeout after the retries."""
        pid = validate_param_name(name)
        target = self._s._require_target()

        def send() -> bool:
            return self._s._ep.send(mavlink.MAVLink_param_request_read_message(target, self._s._target_comp, pid, -1))

        return (await self._param_request(name, send, timeout_s, retries)).value

    async def param_set(self, name: str, value: float, timeout_s: float = 1.0, retries: int = 3, *,
                        param_type: int | None = None) -> float:
        """Write a parameter and confirm it from the PARAM_VALUE echo; returns the confirmed value.

        Validates first (ValueError, nothing sent): name 1..16 ASCII chars, a finite number that fits
        the parameter's type. The type comes from ``param_type``, an earlier read, or a read now.
        An echo with another value raises ParamRejected (with the STATUSTEXT that explained it, if any).
        """
        pid = validate_param_name(name)
        value = validate_param_value(name, value)
        target = self._s._require_target()
        ptype = param_type if param_type is not None else self._param_types.get(name)
        if ptype is None:
            await self.param_get(name, timeout_s, retries)
            ptype = self._param_types[name]
        prof = self._s._profile
        wire = prof.encode_param(value, ptype)
        asked = prof.decode_param(wire, ptype)
        sent_at = time.monotonic()

        def send() -> bool:
            return self._s._ep.send(mavlink.MAVLink_param_set_message(target, self._s._target_comp, pid, wire, ptype))

        reply = await self._param_request(name, send, timeout_s, retries)
        if self._param_matches(reply.value, asked):
            return reply.value
        self.param_rejections += 1
        reason = self._statustext_since(sent_at)
        if reason is None:  # PX4 may explain the refusal just after the echo
            await asyncio.sleep(0.1)
            reason = self._statustext_since(sent_at)
        self._s._flag(f"parameter {name} = {value!r} rejected, vehicle kept {reply.value!r}", time.monotonic())
        raise ParamRejected(name, value, reply.value, reason)

    def _statustext_since(self, t: float) -> str | None:
        """Text of the newest STATUSTEXT if it arrived at or after monotonic time ``t``."""
        st = self._s.state.statustext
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
        pid = validate_param_name(name)
        value = validate_param_value(name, value)
        target = self._s._require_target()
        ptype = self._param_types.get(name, MAV_PARAM_TYPE_REAL32)
        prof = self._s._profile
        wire = prof.encode_param(value, ptype)
        self._nowait_expect[name] = prof.decode_param(wire, ptype)
        return self._s._ep.send(mavlink.MAVLink_param_set_message(target, self._s._target_comp, pid, wire, ptype))

    async def param_list(self, timeout_s: float = 10.0, *, idle_s: float = 0.5) -> dict[str, float]:
        """Fetch every parameter (PARAM_REQUEST_LIST, then re-read missing indices).

        Returns name -> value. ParamTimeout (with ``partial``) if incomplete after ``timeout_s``.
        """
        target = self._s._require_target()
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
            self._s._ep.send(mavlink.MAVLink_param_request_list_message(target, self._s._target_comp))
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
                    self._s._ep.send(mavlink.MAVLink_param_request_list_message(target, self._s._target_comp))
                    continue
                for idx in [i for i in range(count[0]) if i not in by_index][:32]:
                    self._s._ep.send(mavlink.MAVLink_param_request_read_message(
                        target, self._s._target_comp, b"", idx))
        finally:
            self._param_collectors.remove(collect)
        if not complete():
            n = max(count[0], 0)
            raise ParamTimeout(f"parameter list from {self._s.url} incomplete after {timeout_s:g} s: "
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
        prof = profile if profile is not None else self._s._profile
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

    def _on_param_value(self, msg, now: float) -> None:
        name = msg.param_id
        if isinstance(name, (bytes, bytearray)):
            name = bytes(name).split(b"\0", 1)[0].decode("ascii", "replace")
        ptype = msg.param_type
        wire = msg.param_value
        value = self._s._profile.decode_param(wire, ptype)
        self._s.state.params[name] = value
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
            self._s._flag(f"parameter {name} = {expect!r} rejected, vehicle kept {value!r}", now)
            log.warning("parameter %s = %r rejected by the vehicle (it reports %r)", name, expect, value)

"""The session's command part: COMMAND_LONG with its COMMAND_ACK (retries, IN_PROGRESS, one
command id at a time), and the commands a flight sends: arm, modes by the profile's names, take-off,
message intervals, arming with the profile's pre-arm retry policy."""

from __future__ import annotations

import asyncio
import logging
import math
import time
from typing import TYPE_CHECKING, Any, Callable

from link.profiles import PrearmPolicy
from link.session.types import (
    FORCE_MAGIC,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_IN_PROGRESS,
    MAV_RESULT_UNSUPPORTED,
    RESULT_NAMES,
    RESULT_TIMEOUT,
    ArmingRefused,
    CommandResult,
    SessionClosed,
    TelemetryDenied,
)
from link.transport import mavlink
from link.wire.modes import PX4_AUTO_TAKEOFF, PX4_MAIN_AUTO, px4_custom_mode

if TYPE_CHECKING:
    from link.session.vehicle import VehicleSession

log = logging.getLogger("link.session")

__all__ = ["Commands"]


class Commands:
    """Commands to the vehicle (its component 1); each waits for the final COMMAND_ACK and never
    raises for a refusal (see ``CommandResult.accepted``)."""

    def __init__(self, session: "VehicleSession") -> None:
        self._s = session
        self._cmd_pending: dict[int, asyncio.Queue] = {}
        self._cmd_locks: dict[int, asyncio.Lock] = {}

    def close(self) -> None:
        """Wake every command waiting for its ACK (it raises SessionClosed)."""
        for q in self._cmd_pending.values():
            q.put_nowait(None)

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
        target = self._s._require_target()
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
                        target, self._s._target_comp, command, confirmation, *p)
                    self._s._ep.send(msg)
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
                            raise SessionClosed(f"session on {self._s.url} closed")
                        if result == MAV_RESULT_IN_PROGRESS:
                            in_progress = True
                            deadline = loop.time() + in_progress_timeout_s
                            continue
                        return CommandResult(command, result, RESULT_NAMES.get(result, str(result)),
                                             result == MAV_RESULT_ACCEPTED, attempts)
                    if in_progress:
                        break  # being executed: resending could restart it
            finally:
                self._cmd_pending.pop(command, None)
        log.warning("command %d to %d on %s: no final ACK after %d attempt(s)", command, target,
                    self._s.url, attempts)
        return CommandResult(command, RESULT_TIMEOUT, "TIMEOUT", False, attempts)

    async def arm(self) -> CommandResult:
        return await self.command_long(MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))

    async def disarm(self, force: bool = False) -> CommandResult:
        return await self.command_long(MAV_CMD_COMPONENT_ARM_DISARM, (0.0, FORCE_MAGIC if force else 0.0))

    async def set_mode_px4(self, main: int, sub: int = 0) -> CommandResult:
        """MAV_CMD_DO_SET_MODE with PX4 main/sub modes (param1 = custom-mode flag | armed flag)."""
        if not (isinstance(main, int) and 0 <= main <= 255 and isinstance(sub, int) and 0 <= sub <= 255):
            raise ValueError(f"PX4 main/sub mode must be integers 0..255, got {main!r}/{sub!r}")
        base = 1 | (128 if self._s.state.armed else 0)
        self._s._mode_requested = (time.monotonic(), px4_custom_mode(main, sub))
        return await self.command_long(MAV_CMD_DO_SET_MODE, (float(base), float(main), float(sub)))

    async def set_mode(self, mode_name: str) -> CommandResult:
        """MAV_CMD_DO_SET_MODE to a mode of the profile's table ("OFFBOARD", "HOLD", "GUIDED", ...;
        case-insensitive), with the profile's params (PX4 ``[1 | 128 if armed, main, sub]``,
        ArduPilot ``[1, number, 0]``). ValueError (nothing sent) for a mode the profile lacks."""
        prof = self._s._profile
        params = prof.set_mode_params(mode_name, self._s.state.armed)
        self._s._require_target()
        self._s._mode_requested = (time.monotonic(), prof.custom_mode(mode_name))
        return await self.command_long(MAV_CMD_DO_SET_MODE, params)

    async def start_offboard(self) -> CommandResult:
        """Switch to the profile's offboard mode (PX4 OFFBOARD: refused, TEMPORARILY_REJECTED, unless
        setpoints already stream; ArduPilot GUIDED: switch while disarmed, then arm)."""
        return await self.set_mode(self._s._profile.offboard_mode)

    async def hold(self) -> CommandResult:
        """The profile's position hold (PX4 HOLD, ArduPilot LOITER)."""
        return await self.set_mode(self._s._profile.hold_mode)

    async def land(self) -> CommandResult:
        """The profile's LAND mode."""
        return await self.set_mode(self._s._profile.land_mode)

    async def takeoff(self, alt_m: float) -> CommandResult:
        """Take off to ``alt_m`` (m above home): MIS_TAKEOFF_ALT, then MAV_CMD_NAV_TAKEOFF (as MAVSDK).

        Raises ParamRejected / ParamTimeout if the altitude cannot be set. Falls back to
        DO_SET_MODE AUTO.TAKEOFF if the vehicle answers NAV_TAKEOFF with UNSUPPORTED.
        """
        if isinstance(alt_m, bool) or not isinstance(alt_m, (int, float)) or not (math.isfinite(alt_m) and alt_m > 0):
            raise ValueError(f"takeoff altitude must be a finite positive number of metres, got {alt_m!r}")
        await self._s.params.param_set("MIS_TAKEOFF_ALT", float(alt_m))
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
        for msg_id, hz in self._s._profile.telemetry_intervals(rate_hz).items():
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
        policy = policy if policy is not None else self._s._profile.prearm
        self._s._require_target()
        loop = asyncio.get_running_loop()
        deadline = loop.time() + policy.deadline_s
        reasons: list[str] = []
        seen = self._s.telemetry.statustext_count

        def collect() -> None:
            nonlocal seen
            new = self._s.telemetry.statustext_count - seen
            seen = self._s.telemetry.statustext_count
            if new <= 0:
                return
            st = self._s.state.statustext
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
                        self._s._callback_failed("arm_with_retry on_reason hook")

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
            self._s._require_open()
        why = f": {reasons[-1]}" if reasons else " (the vehicle gave no reason)"
        if res.result == MAV_RESULT_UNSUPPORTED:
            msg = f"the vehicle does not support arming by COMMAND_LONG ({res.result_name})"
        else:
            msg = (f"arming refused for {policy.deadline_s:g} s ({attempts} attempt(s), last answer "
                   f"{res.result_name}){why}")
            if policy.note:
                msg += f" [{policy.note}]"
        raise ArmingRefused(msg, reasons, res)

    def _on_command_ack(self, msg, now: float) -> None:
        # Accept an ACK addressed to us or broadcast (MAVSDK's rule); 0 = not filled in.
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts not in (0, self._s.source_system) or tc not in (0, self._s.source_component):
            return
        q = self._cmd_pending.get(msg.command)
        if q is not None:
            q.put_nowait(msg.result)

"""The emulator's mission microservice (MAVLink mission protocol, MISSION_INT flavour, with the
legacy float MISSION_ITEM / MISSION_REQUEST answered as the autopilots answer them), as a part of
:class:`~sim_vehicle.mavlink_server.SimServer`, for the three plans (mission, fence, rally):

- Upload: MISSION_COUNT -> MISSION_REQUEST_INT seq 0 .. n-1 (each MISSION_ITEM_INT answered by
  the next request) -> MISSION_ACK. An item is checked by the personality's
  :class:`~sim_vehicle.mission_items.MissionRules` (bad command, frame, NaN altitude,
  latitude out of range: that MAV_MISSION_RESULT, the transfer ends); the plan is replaced only
  when the last item arrived (a failed or abandoned upload changes nothing; ArduPilot itself
  writes items as they come). Count over the plan's limit: NO_SPACE; a second partner while a
  transfer runs: PX4 ERROR, ArduPilot DENIED; an item with an unexpected seq: PX4 ignores it,
  ArduPilot answers INVALID_SEQUENCE; an unknown mission_type: PX4 INVALID, ArduPilot
  UNSUPPORTED. A request that goes unanswered is repeated (PX4 after 0.25 s, ArduPilot 1 s) and
  the transfer abandoned after the partner's silence (PX4 5 s: "Operation timeout"; ArduPilot
  8 s: MISSION_ACK OPERATION_CANCELLED). Count 0 clears the plan.
- Download: MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT (-> MISSION_ITEM_INT) ...
  -> MISSION_ACK from the partner. PX4 serves the items in order (the expected seq or a repeat of
  the last, anything else ERROR and the transfer ends); ArduPilot answers any seq in range (else
  INVALID_SEQUENCE) and serves item 0 as the home position. A legacy MISSION_REQUEST is answered
  with a float MISSION_ITEM (ArduPilot adds a one-time "got MISSION_REQUEST; use
  MISSION_REQUEST_INT!" warning).
- ArduPilot's MISSION_WRITE_PARTIAL_LIST (start..end re-uploaded in place; PX4 ignores it).
- PX4 keeps a download open until the partner's MISSION_ACK or the 5 s timeout (MAVProxy sends
  none): a MISSION_COUNT, MISSION_CLEAR_ALL or MISSION_SET_CURRENT meanwhile is refused as busy,
  as PX4 does; a new MISSION_REQUEST_LIST from the same partner is served.
- MISSION_CLEAR_ALL (ACK ACCEPTED; PX4 also for MAV_MISSION_TYPE_ALL), MISSION_SET_CURRENT and
  MAV_CMD_DO_SET_MISSION_CURRENT (seq in range, else PX4's "WPM: WP CURR CMD: Not in list" /
  DENIED), MAV_CMD_MISSION_START (the personality's mission mode), MISSION_CURRENT at 1 Hz of
  sim time on every link (seq, total, mission_state, mission_mode) and at once on a change,
  MISSION_ITEM_REACHED as items complete (PX4 repeats the last one with MISSION_CURRENT, 10 times).
- MAV_CMD_INJECT_FAILURE (SYS_FAILURE_EN) is answered here too (:mod:`sim_vehicle.failure_injection`).

Transfers are timed on the wall clock (the partner's timers are), mission progress on sim time.
"""

from __future__ import annotations

import time
from typing import Any, Callable

from link.transport import mavlink
from sim_vehicle.mission_items import MissionItem, MissionResult, MissionType
from sim_vehicle.personality.common import CommandResult, Severity, as_int

__all__ = ["MissionProtocol", "MISSION_HANDLERS", "CMD_DO_SET_MISSION_CURRENT", "CMD_MISSION_START",
           "CMD_INJECT_FAILURE"]

CMD_MISSION_START = 300
CMD_DO_SET_MISSION_CURRENT = 224
CMD_INJECT_FAILURE = 420
_ID_MISSION_CURRENT = mavlink.MAVLINK_MSG_ID_MISSION_CURRENT  # 42
_CURRENT_PERIOD_S = 1.0  # MISSION_CURRENT (sim time)
_REACHED_REPEATS = 10  # PX4 repeats the last MISSION_ITEM_REACHED this many times
_TEXT_REPEAT_S = 1.0  # the same refusal STATUSTEXT at most this often (s, wall time)


class _Transfer:
    """One transfer in progress: "up" (receiving items) or "down" (serving them) of one plan with
    one partner (sysid, compid) on one link; ``seq`` the next item expected / to serve."""

    __slots__ = ("kind", "link", "partner", "mission_type", "count", "seq", "items", "last_recv", "last_sent")

    def __init__(self, kind: str, link: Any, partner: tuple[int, int], mission_type: int, count: int,
                 now: float) -> None:
        self.kind = kind
        self.link = link
        self.partner = partner
        self.mission_type = mission_type
        self.count = count
        self.seq = 0
        self.items: list[MissionItem] = []
        self.last_recv = now
        self.last_sent = now


class MissionProtocol:
    """Mixed into SimServer (uses its links, personality, config, events). The plans live in the
    personality (``personality.missions``), which flies them."""

    _xfer: _Transfer | None = None
    _last_upload: tuple[tuple[int, int], int, int] | None = None  # (partner, type, last seq) of the last upload
    _mission_next_current_t = 0.0
    _mission_sent: tuple[int, int, int] | None = None  # (seq, total, state) last sent or seen
    _reached_sent: int = -1
    _reached_repeats = 0
    _legacy_warned = False
    _mission_texts: dict[str, float] | None = None  # refusal text -> wall time last sent

    # ---- helpers ---------------------------------------------------------------------------
    def _mission_for_us(self, m) -> bool:
        return self._for_us(m.target_system, m.target_component)

    @staticmethod
    def _src(m) -> tuple[int, int]:
        return m.get_srcSystem(), m.get_srcComponent()

    def _mission_ack(self, link: Any, to: tuple[int, int], result: MissionResult, mission_type: int) -> None:
        link.ep.send(mavlink.MAVLink_mission_ack_message(to[0], to[1], int(result), int(mission_type) & 0xFF))

    def _mission_text(self, severity: Severity, text: str) -> None:
        """A STATUSTEXT for a refused request, the same text at most once a second (wall time):
        a client (or a fuzzer) repeating a bad request must not flood the links."""
        now = time.monotonic()
        sent = self._mission_texts
        if sent is None:
            sent = self._mission_texts = {}
        if now - sent.get(text, -1e9) < _TEXT_REPEAT_S:
            return
        if len(sent) > 64:
            sent.clear()
        sent[text] = now
        self._event(severity, text)
        self._flush_events()

    def _rules(self):
        return self.personality.mission_rules

    def _store(self):
        return self.personality.missions

    def _known_type(self, mission_type: int) -> bool:
        return mission_type in (MissionType.MISSION, MissionType.FENCE, MissionType.RALLY)

    def _bad_type(self, link: Any, m) -> None:
        res = MissionResult.INVALID if self.personality.name == "px4" else MissionResult.UNSUPPORTED
        self._mission_ack(link, self._src(m), res, m.mission_type)

    def _plan_request(self, link: Any, m) -> tuple[tuple[int, int], int, Any] | None:
        """(sender, mission_type, rules) of a request that names one plan; None (answered) if it
        is not for us or names an unknown plan."""
        if not self._mission_for_us(m):
            return None
        t = int(m.mission_type)
        if not self._known_type(t):
            self._bad_type(link, m)
            return None
        return self._src(m), t, self._rules()

    def _send_request(self, x: _Transfer) -> None:
        x.last_sent = time.monotonic()
        x.link.ep.send(mavlink.MAVLink_mission_request_int_message(x.partner[0], x.partner[1], x.seq,
                                                                    x.mission_type))

    def _end_transfer(self) -> None:
        self._xfer = None

    # ---- upload ----------------------------------------------------------------------------
    def _on_mission_count(self, link: Any, m) -> None:
        head = self._plan_request(link, m)
        if head is None:
            return
        src, t, rules = head
        now = time.monotonic()
        x = self._xfer
        if x is not None:
            if x.kind == "up" and x.partner == src and x.mission_type == t:
                x.last_recv = now
                if rules.item_seq_error is None:  # PX4
                    if x.seq == 0:
                        self._send_request(x)  # our first request was lost: ask again
                    else:
                        self._mission_text(Severity.CRITICAL, "WPM: REJ. CMD: Busy")
                        self._mission_ack(link, src, MissionResult.ERROR, t)
                    return
                self._end_transfer()  # ArduPilot: the same partner may restart its upload
            else:
                self._mission_ack(link, src, rules.busy_result, t)
                return
        if m.count > rules.limit(t):
            self._mission_ack(link, src, MissionResult.NO_SPACE, t)
            if rules.home_item:
                self._mission_text(Severity.WARNING, f"Only {rules.limit(t)} items are supported")
            return
        if m.count == 0:
            self._store().clear(t)
            self._plan_changed(t)
            self._mission_ack(link, src, MissionResult.ACCEPTED, t)
            return
        x = self._xfer = _Transfer("up", link, src, t, int(m.count), now)
        self._send_request(x)

    def _on_mission_item_int(self, link: Any, m) -> None:
        self._mission_item(link, m)

    def _on_mission_item(self, link: Any, m) -> None:
        self._mission_item(link, m)

    def _mission_item(self, link: Any, m) -> None:
        if not self._mission_for_us(m):
            return
        src, t, rules = self._src(m), int(m.mission_type), self._rules()
        x = self._xfer
        if x is None or x.kind != "up" or x.partner != src:
            last = self._last_upload
            if x is None and last == (src, t, m.seq):
                # the partner missed our final ACK and sent the last item again (PX4 re-ACKs)
                self._mission_ack(link, src, MissionResult.ACCEPTED, t)
                return
            if x is None:
                self._mission_text(Severity.CRITICAL, "IGN MISSION_ITEM: No transfer")
            self._mission_ack(link, src, MissionResult.ERROR if x is None else rules.busy_result, t)
            return
        x.last_recv = time.monotonic()
        if t != x.mission_type:
            self._mission_ack(link, src, MissionResult.ERROR, t)  # "Unexpected mission type"
            return
        if m.seq != x.seq:
            if rules.item_seq_error is not None:
                self._mission_ack(link, src, rules.item_seq_error, t)
            return  # PX4 ignores it; the retry timer asks for the expected one again
        item = MissionItem.from_message(m)
        result = rules.check(item)
        if result != MissionResult.ACCEPTED:
            self._end_transfer()
            self._mission_ack(link, src, result, t)
            self._mission_text(Severity.CRITICAL, f"Mission item {m.seq} rejected: {result.name}")
            return
        if item.seq < len(x.items):
            x.items[item.seq] = item  # a partial write replaces an existing item
        else:
            x.items.append(item)
        x.seq += 1
        if x.seq < x.count:
            self._send_request(x)
            return
        self._end_transfer()
        self._store().replace(t, x.items)
        self._last_upload = (src, t, x.count - 1)
        self._plan_changed(t)
        self._mission_ack(link, src, MissionResult.ACCEPTED, t)

    def _on_mission_write_partial_list(self, link: Any, m) -> None:
        """ArduPilot's partial upload (MAVProxy's ``wp update`` / ``wp move``): items start..end
        are requested and replace those of the plan, committed when the last one came; a range
        outside the plan is ERROR ("Flight plan update rejected"). PX4 ignores the message."""
        if not self._rules().partial_writes:
            return
        head = self._plan_request(link, m)
        if head is None:
            return
        src, t, rules = head
        if self._xfer is not None:
            self._mission_ack(link, src, rules.busy_result, t)
            return
        n = self._store().count(t)
        start, end = int(m.start_index), int(m.end_index)
        if not (0 <= start <= end < n):
            self._mission_text(Severity.WARNING, "Flight plan update rejected")
            self._mission_ack(link, src, MissionResult.ERROR, t)
            return
        x = self._xfer = _Transfer("up", link, src, t, end + 1, time.monotonic())
        x.items = list(self._store().items(t))
        x.seq = start
        self._send_request(x)

    def _plan_changed(self, mission_type: int) -> None:
        """A plan was replaced: the personality reloads it (fence) or restarts it (mission)."""
        self.personality.plan_changed(mission_type)
        self._flush_events()
        if mission_type == MissionType.MISSION:
            self._mission_sent = None  # announce the new current item at once

    # ---- download --------------------------------------------------------------------------
    def _download_count(self, t: int) -> int:
        n = self._store().count(t)
        if t == MissionType.MISSION and self._rules().home_item and n == 0:
            return 1  # ArduPilot's mission always holds home as item 0
        return n

    def _on_mission_request_list(self, link: Any, m) -> None:
        head = self._plan_request(link, m)
        if head is None:
            return
        src, t, rules = head
        x = self._xfer
        # PX4 serves a new list to the same partner for the same plan, or once the last one was
        # served completely (its "maybe_completed": the partner never sent the final ACK)
        again = x is not None and x.kind == "down" and x.partner == src and (x.mission_type == t or x.seq >= x.count)
        if x is not None and not again:
            if rules.item_seq_error is None:
                self._mission_text(Severity.INFO, "Mission download request ignored, already active")
            else:
                self._mission_ack(link, src, MissionResult.DENIED, t)
            return
        count = self._download_count(t)
        if rules.item_seq_error is None:  # PX4 keeps a download state; ArduPilot serves any request
            self._xfer = _Transfer("down", link, src, t, count, time.monotonic()) if count else None
        link.ep.send(mavlink.MAVLink_mission_count_message(src[0], src[1], count, t))

    def _on_mission_request_int(self, link: Any, m) -> None:
        self._mission_request(link, m, int_mode=True)

    def _on_mission_request(self, link: Any, m) -> None:
        if self._rules().home_item and not self._legacy_warned:
            self._legacy_warned = True
            self._mission_text(Severity.WARNING, "got MISSION_REQUEST; use MISSION_REQUEST_INT!")
        self._mission_request(link, m, int_mode=False)

    def _mission_request(self, link: Any, m, *, int_mode: bool) -> None:
        if not self._mission_for_us(m):
            return
        src, t, rules = self._src(m), int(m.mission_type), self._rules()
        x = self._xfer
        if rules.item_seq_error is not None:  # ArduPilot: stateless, any item in range
            if x is not None and x.kind == "up":
                self._mission_ack(link, src, MissionResult.DENIED, t)
                return
            if not self._known_type(t):
                self._bad_type(link, m)
                return
            if m.seq >= self._download_count(t):
                self._mission_ack(link, src, MissionResult.INVALID_SEQUENCE, t)
                return
            if x is not None and x.partner == src:
                x.last_recv = time.monotonic()
            link.ep.send(self._item_for_download(t, m.seq).to_message(src[0], src[1], int_mode=int_mode,
                                                                   int_frames=rules.int_frames))
            return
        # PX4: only within a download from this partner, in order (or the last one again)
        if x is None:
            return  # "Silently ignore this as some OSDs have buggy mission protocol implementations"
        if x.partner != src:
            self._mission_text(Severity.CRITICAL, "WPM: REJ. CMD: partner id mismatch")
            return
        if x.kind != "down":
            self._mission_text(Severity.CRITICAL, "WPM: REJ. CMD: Busy")
            return
        if t != x.mission_type:
            return
        x.last_recv = time.monotonic()
        if m.seq == x.seq and x.seq < x.count:
            x.seq += 1
        elif m.seq != x.seq - 1 or m.seq >= x.count:
            self._end_transfer()
            self._mission_ack(link, src, MissionResult.ERROR, t)
            self._mission_text(Severity.CRITICAL, "WPM: REJ. CMD: Req. WP was unexpected")
            return
        link.ep.send(self._item_for_download(t, m.seq).to_message(src[0], src[1], int_mode=int_mode,
                                                                   int_frames=rules.int_frames))

    def _item_for_download(self, t: int, seq: int) -> MissionItem:
        if t == MissionType.MISSION and seq == 0 and self._rules().home_item:
            c = self.config  # ArduPilot: item 0 is the home position (absolute altitude)
            return MissionItem(0, 0, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, int(round(c.home_lat_deg * 1e7)),
                               int(round(c.home_lon_deg * 1e7)), float(c.home_alt_m), 0)
        return self._store().items(t)[seq]

    def _on_mission_ack(self, link: Any, m) -> None:
        if not self._mission_for_us(m):
            return
        x = self._xfer
        if x is None or x.partner != self._src(m) or x.mission_type != m.mission_type:
            return
        if x.kind == "down" or m.type == MissionResult.OPERATION_CANCELLED:
            self._end_transfer()  # download done (whatever the result), or the partner cancelled

    # ---- clear, current --------------------------------------------------------------------
    def _on_mission_clear_all(self, link: Any, m) -> None:
        if not self._mission_for_us(m):
            return
        src, t, rules = self._src(m), int(m.mission_type), self._rules()
        x = self._xfer
        if x is not None and rules.item_seq_error is None:
            # PX4 clears only when idle, also after a download the partner never ACKed (MAVProxy's
            # "wp list"), until the 5 s protocol timeout
            self._mission_text(Severity.CRITICAL, "WPM: IGN CLEAR CMD: Busy")
            return
        if x is not None and x.kind == "up":
            self._mission_ack(link, src, MissionResult.ERROR, t)  # ArduPilot: not while receiving
            return
        if t == MissionType.ALL and rules.all_type:
            types = (MissionType.MISSION, MissionType.FENCE, MissionType.RALLY)
        elif self._known_type(t):
            types = (t,)
        else:
            self._mission_ack(link, src, MissionResult.UNSUPPORTED if rules.home_item else MissionResult.ERROR, t)
            return
        for tt in types:
            self._store().clear(tt)
            self._plan_changed(tt)
        self._mission_ack(link, src, MissionResult.ACCEPTED, t)

    def _set_current(self, seq: int | None) -> bool:
        store = self._store()
        n = self._download_count(MissionType.MISSION) if store.count(MissionType.MISSION) else 0
        if seq is None or not 0 <= seq < n:
            return False
        self.personality.set_mission_current(seq)
        self._mission_sent = None
        self._send_mission_current()
        return True

    def _on_mission_set_current(self, link: Any, m) -> None:
        if not self._mission_for_us(m):
            return
        if self._xfer is not None and self._rules().item_seq_error is None:  # PX4: only when idle
            self._mission_text(Severity.CRITICAL, "WPM: IGN WP CURR CMD: Busy")
            return
        if not self._set_current(int(m.seq)):
            self._mission_text(Severity.CRITICAL, "WPM: WP CURR CMD: Not in list")

    # ---- commands (before the CommandProtocol's) -------------------------------------------
    def _execute(self, link: Any, command: int, p: tuple) -> tuple[CommandResult, Callable[[], Any] | None]:
        if command == CMD_DO_SET_MISSION_CURRENT:
            ok = self._set_current(as_int(p[0]))
            return (CommandResult.ACCEPTED if ok else CommandResult.DENIED), None
        if command == CMD_MISSION_START:
            return self.personality.mission_start_command(self.vehicle.t_s, p), None
        if command == CMD_INJECT_FAILURE:
            if not self.personality.failure_injection:
                return CommandResult.UNSUPPORTED, None
            return self.personality.failures.inject(p, self._event), None
        return super()._execute(link, command, p)  # type: ignore[misc]

    def _one_shot(self, mid: int) -> Callable[[], object] | None:
        if mid == _ID_MISSION_CURRENT:
            return self._mission_current_message
        return super()._one_shot(mid)  # type: ignore[misc]

    # ---- periodic --------------------------------------------------------------------------
    def _mission_current_message(self) -> Any:
        seq, total, state, mode = self.personality.mission_status()
        return mavlink.MAVLink_mission_current_message(seq, total, state, mode)

    def _send_mission_current(self) -> None:
        msg = self._mission_current_message()
        self._mission_sent = (msg.seq, msg.total, msg.mission_state)
        for lk in self.links:
            lk.ep.send(msg)

    def _mission_tick(self, t_s: float) -> None:
        """After each control period: MISSION_ITEM_REACHED for each newly completed item, and
        MISSION_CURRENT at 1 Hz of sim time or at once when it changed."""
        if not self.links:
            return
        for reached in self.personality.pop_mission_reached():
            self._reached_sent = reached
            self._reached_repeats = 0
            msg = mavlink.MAVLink_mission_item_reached_message(reached)
            for lk in self.links:
                lk.ep.send(msg)
        seq, total, state, _ = self.personality.mission_status()
        if self._mission_sent is None and total == 0 and not self.personality.mission_current_streamed():
            self._mission_sent = (seq, total, state)  # ArduPilot with SRn_ 0: silent until a mission exists
        due = t_s >= self._mission_next_current_t - 1e-9 and self.personality.mission_current_streamed()
        if due or self._mission_sent != (seq, total, state):
            self._mission_next_current_t = t_s + _CURRENT_PERIOD_S
            self._send_mission_current()
            if due and self.personality.name == "px4" and self._reached_sent >= 0 \
                    and self._reached_repeats < _REACHED_REPEATS:
                self._reached_repeats += 1
                msg = mavlink.MAVLink_mission_item_reached_message(self._reached_sent)
                for lk in self.links:
                    lk.ep.send(msg)

    def _mission_housekeeping(self, now: float) -> None:
        """Wall-clock timers of a transfer: repeat an unanswered request, abandon a silent one."""
        x = self._xfer
        if x is None:
            return
        rules = self._rules()
        if now - x.last_recv > rules.timeout_s:
            self._end_transfer()
            if x.kind == "up" and rules.cancel_on_timeout:
                self._mission_ack(x.link, x.partner, MissionResult.OPERATION_CANCELLED, x.mission_type)
            elif x.kind == "up" or rules.item_seq_error is None:
                self._mission_text(Severity.CRITICAL, "Operation timeout")
            return
        if x.kind == "up" and now - x.last_sent > rules.retry_s:
            self._send_request(x)


MISSION_HANDLERS: dict[str, Callable[[Any, Any, Any], None]] = {
    "MISSION_COUNT": MissionProtocol._on_mission_count,
    "MISSION_ITEM_INT": MissionProtocol._on_mission_item_int,
    "MISSION_ITEM": MissionProtocol._on_mission_item,
    "MISSION_REQUEST_LIST": MissionProtocol._on_mission_request_list,
    "MISSION_REQUEST_INT": MissionProtocol._on_mission_request_int,
    "MISSION_REQUEST": MissionProtocol._on_mission_request,
    "MISSION_ACK": MissionProtocol._on_mission_ack,
    "MISSION_CLEAR_ALL": MissionProtocol._on_mission_clear_all,
    "MISSION_SET_CURRENT": MissionProtocol._on_mission_set_current,
    "MISSION_WRITE_PARTIAL_LIST": MissionProtocol._on_mission_write_partial_list,
}

"""MAVLink's log protocol served from the emulator's flight logs (:mod:`sim_vehicle.flight_log`),
as PX4's ``mavlink_log_handler.cpp`` and ArduPilot's ``AP_Logger_MAVLinkLogTransfer.cpp`` serve
theirs (MAVSDK's LogFiles, QGroundControl's log download, MAVProxy's ``log`` module):

- LOG_REQUEST_LIST (start, end) -> one LOG_ENTRY per log (id, num_logs, last_log_num, time_utc,
  size) from ``start`` to ``end`` clamped to the logs there are, oldest first, as of the request
  (a log being recorded is listed with its size then, and served up to it). PX4 numbers logs from
  0, ArduPilot from 1. No logs: one LOG_ENTRY with id 0 and num_logs 0 (the message's definition;
  ArduPilot and PX4 before its 2024 rewrite, which answers nothing then).
- LOG_REQUEST_DATA (id, ofs, count) -> LOG_DATA of 90 bytes (fewer at the end of the log) from
  ``ofs`` until ``ofs + count`` or the end; a request at or past the end (or for 0 bytes) is
  answered with one LOG_DATA of count 0. PX4 serves only after a listing, from that listing; an
  unknown id is ignored. A new request replaces the one being served.
- LOG_REQUEST_END stops the listing or data being sent; LOG_ERASE deletes every log (the one being
  recorded too: PX4's logger then writes into a deleted file; here that log ends).
- ArduPilot answers none of them while armed ("Disarm for log download", once); PX4 serves while
  armed.

Each link has its own transfer (PX4 runs a log handler per MAVLink instance). Answers are paced
by the server's housekeeping (every 10 ms): 10 LOG_ENTRY and 40 LOG_DATA per link (ArduPilot SITL
sends 40 per update; MAVSDK asks for 128 at a time because a burst of a whole log overflows a
Linux UDP receive buffer): ~360 kB/s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from link.transport import mavlink
from sim_vehicle.flight_log import FlightLog, LogStore

__all__ = ["LogRules", "PX4_LOG_RULES", "ARDUPILOT_LOG_RULES", "LogService", "LOG_HANDLERS",
           "LOG_DATA_LEN", "log_rules_for"]

LOG_DATA_LEN = 90  # LOG_DATA.data
_ENTRIES_PER_BURST = 10
_DATA_PER_BURST = 40
_PAD = bytes(LOG_DATA_LEN)


@dataclass(frozen=True)
class LogRules:
    """What differs between the autopilots: the first log id, whether listing is needed before
    data, whether an armed vehicle refuses the protocol."""

    first_id: int
    data_needs_list: bool
    refuse_armed: bool


PX4_LOG_RULES = LogRules(first_id=0, data_needs_list=True, refuse_armed=False)
ARDUPILOT_LOG_RULES = LogRules(first_id=1, data_needs_list=False, refuse_armed=True)


def log_rules_for(personality_name: str) -> LogRules:
    return ARDUPILOT_LOG_RULES if personality_name == "ardupilot" else PX4_LOG_RULES


class _Listing:
    """The logs as of one LOG_REQUEST_LIST: (log, size, time_utc) per id."""

    __slots__ = ("logs", "sizes", "times")

    def __init__(self, logs: list[FlightLog]) -> None:
        self.logs = logs
        self.sizes = [log.size for log in logs]
        self.times = [log.time_utc for log in logs]


class _Transfer:
    """One link's state: its listing, the entries still to send, the data being sent."""

    __slots__ = ("listing", "entries", "last_id", "data_id", "data_idx", "ofs", "end", "data_due")

    def __init__(self) -> None:
        self.listing: _Listing | None = None
        self.entries: list[int] = []  # ids still to list
        self.last_id = 0
        self.data_due = False
        self.data_id = self.data_idx = self.ofs = self.end = 0

    def stop(self) -> None:
        self.entries = []
        self.data_due = False


class LogService:
    """The log protocol of one vehicle. ``handle(name, link, m)`` for a LOG_* message,
    ``housekeep()`` every housekeeping period sends what is due. ``send(link, msg)`` writes on a
    link, ``armed()`` says whether the vehicle is armed, ``warn(link, text)`` sends a STATUSTEXT."""

    def __init__(self, store: LogStore, rules: LogRules, *, send: Callable[[Any, Any], Any],
                 armed: Callable[[], bool], warn: Callable[[Any, str], None]) -> None:
        self.store = store
        self.rules = rules
        self._send = send
        self._armed = armed
        self._warn = warn
        self._transfers: dict[int, tuple[Any, _Transfer]] = {}  # id(link) -> (link, transfer)
        self._warned_armed = False
        self.counters = {"log_entries": 0, "log_data": 0, "log_erase": 0, "log_refused_armed": 0}

    # ---- requests -----------------------------------------------------------------------
    def _transfer(self, link: Any) -> _Transfer:
        got = self._transfers.get(id(link))
        if got is None or got[0] is not link:
            got = self._transfers[id(link)] = (link, _Transfer())
        return got[1]

    def _refused(self, link: Any) -> bool:
        if not (self.rules.refuse_armed and self._armed()):
            self._warned_armed = False
            return False
        self.counters["log_refused_armed"] += 1
        if not self._warned_armed:
            self._warned_armed = True
            self._warn(link, "Disarm for log download")
        return True

    def request_list(self, link: Any, start: int, end: int) -> None:
        if self._refused(link):
            return
        x = self._transfer(link)
        x.stop()
        x.listing = listing = _Listing(self.store.logs())
        n = len(listing.logs)
        if n == 0:
            x.entries, x.last_id = [-1], 0  # the "no logs" entry
            return
        first = self.rules.first_id
        hi = min(int(end), first + n - 1)
        lo = min(max(int(start), first), hi)
        x.entries, x.last_id = list(range(lo, hi + 1)), hi

    def request_data(self, link: Any, log_id: int, ofs: int, count: int) -> None:
        if self._refused(link):
            return
        x = self._transfer(link)
        if x.listing is None:
            if self.rules.data_needs_list:
                return  # PX4: "Log request with no list requested"
            x.listing = _Listing(self.store.logs())
        idx = int(log_id) - self.rules.first_id
        if not 0 <= idx < len(x.listing.logs):
            x.stop()
            return
        x.entries = []  # a data request ends a listing
        size = x.listing.sizes[idx]
        x.data_id, x.data_idx, x.ofs = int(log_id), idx, int(ofs)
        x.end = min(size, int(ofs) + int(count))
        x.data_due = True

    def request_end(self, link: Any) -> None:
        if self._refused(link):
            return
        self._transfer(link).stop()

    def erase(self, link: Any) -> None:
        if self._refused(link):
            return
        self.counters["log_erase"] += 1
        self._transfers.clear()
        self.store.erase()

    # ---- sending --------------------------------------------------------------------------
    def housekeep(self) -> None:
        for link, x in list(self._transfers.values()):
            if x.entries:
                self._send_entries(link, x)
            elif x.data_due:
                self._send_data(link, x)

    def _send_entries(self, link: Any, x: _Transfer) -> None:
        listing = x.listing
        n = len(listing.logs)
        batch, x.entries = x.entries[:_ENTRIES_PER_BURST], x.entries[_ENTRIES_PER_BURST:]
        for log_id in batch:
            if log_id < 0:
                msg = mavlink.MAVLink_log_entry_message(0, 0, 0, 0, 0)
            else:
                i = log_id - self.rules.first_id
                msg = mavlink.MAVLink_log_entry_message(log_id, n, x.last_id, listing.times[i] & 0xFFFFFFFF,
                                                        listing.sizes[i] & 0xFFFFFFFF)
            self._send(link, msg)
            self.counters["log_entries"] += 1

    def _send_data(self, link: Any, x: _Transfer) -> None:
        log = x.listing.logs[x.data_idx]
        for _ in range(_DATA_PER_BURST):
            n = max(0, min(LOG_DATA_LEN, x.end - x.ofs))
            data = log.read(x.ofs, n) if n else b""
            self._send(link, mavlink.MAVLink_log_data_message(x.data_id, x.ofs & 0xFFFFFFFF, len(data),
                                                              data + _PAD[len(data):]))
            self.counters["log_data"] += 1
            x.ofs += len(data)
            if len(data) < LOG_DATA_LEN or x.ofs >= x.end:
                x.data_due = False
                return


# ---- the server's handlers ------------------------------------------------------------------
def _for_us(server: Any, m: Any) -> bool:
    return server._for_us(m.target_system, m.target_component)


def _on_request_list(server: Any, link: Any, m: Any) -> None:
    if _for_us(server, m):
        server.log_service.request_list(link, m.start, m.end)


def _on_request_data(server: Any, link: Any, m: Any) -> None:
    if _for_us(server, m):
        server.log_service.request_data(link, m.id, m.ofs, m.count)


def _on_request_end(server: Any, link: Any, m: Any) -> None:
    if _for_us(server, m):
        server.log_service.request_end(link)


def _on_erase(server: Any, link: Any, m: Any) -> None:
    if _for_us(server, m):
        server.log_service.erase(link)


LOG_HANDLERS: dict[str, Callable[[Any, Any, Any], None]] = {
    "LOG_REQUEST_LIST": _on_request_list,
    "LOG_REQUEST_DATA": _on_request_data,
    "LOG_REQUEST_END": _on_request_end,
    "LOG_ERASE": _on_erase,
}

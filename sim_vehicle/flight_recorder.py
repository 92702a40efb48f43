"""Each armed period recorded as a flight log (:mod:`sim_vehicle.flight_log`), as PX4 logs by
default (SDLOG_MODE 0: from arming until disarming) and ArduPilot does (LOG_DISARMED 0).

What is recorded is what a ground station would see of the vehicle: the telemetry streams at
PX4's NORMAL-mode rates (the GCS link's, ~50 msg/s: :data:`~sim_vehicle.px4_streams.PX4_NORMAL_RATES_HZ`,
those the personality hides left out, e.g. the GPS after an injected GPS failure), HEARTBEAT at
1 Hz and every STATUSTEXT, each frame as MAVLink 2 from the vehicle's (sysid, compid),
stamped with the vehicle's clock as UNIX time (the server's boot time + sim time: wall time in
real time, consistent with the frames' ``time_boot_ms`` in lockstep or at ``--speed``).
"""

from __future__ import annotations

import struct
from typing import Any, Callable, Mapping

from link.transport import mavlink
from sim_vehicle.flight_log import FlightLog, LogStore
from sim_vehicle.px4_streams import PX4_NORMAL_RATES_HZ
from sim_vehicle.server_config import STREAM_ORDER

__all__ = ["FlightRecorder", "RECORDED_RATES_HZ"]

_PACK_US = struct.Struct(">Q").pack
# what is recorded, in the order of one period: HEARTBEAT at 1 Hz of the log's (the vehicle's) clock,
# then the streams at PX4's NORMAL-mode rates
RECORDED_RATES_HZ: Mapping[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    **{mid: PX4_NORMAL_RATES_HZ[mid] for mid in STREAM_ORDER if mid in PX4_NORMAL_RATES_HZ},
}


class FlightRecorder:
    """``step`` once per control period (starts a log at the arming, ends it at the disarm, records
    the streams due); ``record`` a frame sent outside the streams (STATUSTEXT)."""

    def __init__(self, store: LogStore, *, system_id: int, component_id: int, boot_unix_s: float,
                 rates_hz: Mapping[int, float] | None = None) -> None:
        self.store = store
        self.boot_unix_s = float(boot_unix_s)
        self._mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        rates = RECORDED_RATES_HZ if rates_hz is None else rates_hz
        self._rates = [(mid, 1.0 / float(hz)) for mid, hz in rates.items() if hz > 0]  # (id, interval s)
        self._next: list[float] = []  # each stream's next due time (sim s)
        self._next_any = 0.0
        self.log: FlightLog | None = None
        self._no_log = False  # the store could not begin this armed period's log
        self._t_s = 0.0
        self.frames = 0
        self.dropped = 0  # frames a full log (or a bad field) did not take

    @property
    def recording(self) -> bool:
        return self.log is not None and self.log.open

    @property
    def error(self) -> str | None:
        """Why the log stopped or could not start (a directory store's OSError), else None."""
        return getattr(self.log, "error", None) or getattr(self.store, "error", None)

    def begin_if_armed(self, t_s: float, armed: bool) -> None:
        """Start a log at the arming (also between periods: the arming's STATUSTEXT is its first frame)."""
        self._t_s = t_s
        if armed and self.log is None and not self._no_log:
            self.log = self.store.begin(self.boot_unix_s + t_s)
            self._no_log = self.log is None
            self._next = [t_s] * len(self._rates)  # every stream from the arming on
            self._next_any = t_s

    def step(self, t_s: float, armed: bool, build: Callable[[int], Any]) -> None:
        """One control period at sim time ``t_s``; ``build(msg_id)`` makes a stream's message (None:
        nothing to record, e.g. a stream the personality hides). Each stream is due every interval
        of sim time (a late period sends it once and the schedule restarts there)."""
        self.begin_if_armed(t_s, armed)
        if not armed:
            self._no_log = False
            if self.log is not None:
                self.log.close()
                self.log = None
        if t_s + 1e-9 < self._next_any or not self.recording:
            return  # most periods: nothing due
        nxt = self._next
        for i, (mid, iv) in enumerate(self._rates):
            due = nxt[i]
            if t_s + 1e-9 >= due:
                nxt[i] = due + iv if t_s - due < iv else t_s + iv
                msg = build(mid)
                if msg is not None:
                    self._write(msg)
        self._next_any = min(nxt)

    def record(self, msg: Any) -> None:
        if self.recording:
            self._write(msg)

    def close(self) -> None:
        """End the log being recorded (shutdown)."""
        if self.log is not None:
            self.log.close()
            self.log = None

    def _write(self, msg: Any) -> None:
        mav = self._mav
        try:
            frame = msg.pack(mav)
        except Exception:  # a field out of range: that frame is not recorded
            self.dropped += 1
            return
        mav.seq = (mav.seq + 1) & 0xFF
        t_unix = self.boot_unix_s + self._t_s
        if self.log.append(_PACK_US(int(t_unix * 1e6)) + frame, t_unix):
            self.frames += 1
        else:
            self.dropped += 1

"""A .tlog writer: every frame sent and received, as MAVProxy/QGC record them.

Format (mavlink-notes part 1 §3): each record is an 8-byte big-endian uint64 of microseconds since
the Unix epoch followed by the raw MAVLink frame. pymavlink's ``mavlogdump.py`` and MAVExplorer read
it. Records are buffered and flushed (to the OS, which keeps them through a kill) at least every ``flush_interval_s``, so a killed
run loses at most about a second; a partial last record is skipped by readers.

SETUP_SIGNING frames (which carry a key) are never written.
"""

from __future__ import annotations

import os
import struct
import time

_PACK_US = struct.Struct(">Q").pack
_SETUP_SIGNING_ID = 256


def _msg_id(frame: bytes) -> int:
    if frame[:1] == b"\xfd" and len(frame) >= 10:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16)
    if frame[:1] == b"\xfe" and len(frame) >= 6:
        return frame[5]
    return -1


class TlogWriter:
    """Append frames with a wall-clock timestamp; use as ``endpoint.tap`` via :meth:`tap`."""

    __slots__ = ("path", "_f", "_last_flush", "flush_interval_s", "frames")

    def __init__(self, path: str | os.PathLike, flush_interval_s: float = 0.5) -> None:
        self.path = os.fspath(path)
        parent = os.path.dirname(self.path)
        if parent:
            os.makedirs(parent, exist_ok=True)
        self._f = open(self.path, "wb", buffering=1 << 16)
        self._last_flush = time.monotonic()
        self.flush_interval_s = flush_interval_s
        self.frames = 0

    def tap(self, is_tx: bool, frame: bytes) -> None:
        if self._f is None or _msg_id(frame) == _SETUP_SIGNING_ID:
            return
        self._f.write(_PACK_US(time.time_ns() // 1000) + frame)
        self.frames += 1
        now = time.monotonic()
        if now - self._last_flush >= self.flush_interval_s:
            self.flush(now)

    def flush(self, now: float | None = None) -> None:
        if self._f is not None:
            # flush, no fsync: the page cache survives a killed process, and an fsync (4-12 ms
            # measured on these VMs) would stall the 5 ms control period.
            self._f.flush()
        self._last_flush = time.monotonic() if now is None else now

    def close(self) -> None:
        if self._f is not None:
            self.flush()
            self._f.close()
            self._f = None

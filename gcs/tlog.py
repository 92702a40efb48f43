"""A .tlog writer: every frame sent and received, as MAVProxy/QGC record them.

Format (mavlink-notes part 1 §3): each record is an 8-byte big-endian uint64 of microseconds since
the Unix epoch followed by the raw MAVLink frame. pymavlink's ``mavlogdump.py`` and MAVExplorer read
it. :meth:`TlogWriter.tap` (called by the endpoint for every frame, inside the UDP reader) only stamps
the frame and queues it; a writer thread (:mod:`gcs.log_writer`) writes and flushes it to the OS at least
every ``flush_interval_s``, so a killed run loses at most about a second and a full or failing disk
never reaches the link (the log stops, reported once). A partial last record is skipped by readers.

SETUP_SIGNING frames (which carry a key) are never written.
"""

from __future__ import annotations

import os
import struct
import time
from typing import IO, Callable

from gcs.log_writer import DEFAULT_MAX_QUEUED, LogWriter

_PACK_US = struct.Struct(">Q").pack
_SETUP_SIGNING_ID = 256


def _msg_id(frame: bytes) -> int:
    if frame[:1] == b"\xfd" and len(frame) >= 10:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16)
    if frame[:1] == b"\xfe" and len(frame) >= 6:
        return frame[5]
    return -1


def _write_records(f: IO[bytes], batch: list) -> None:
    f.write(b"".join(_PACK_US(t_us) + frame for t_us, frame in batch))


class TlogWriter:
    """Append frames with a wall-clock timestamp; use as ``endpoint.tap`` via :meth:`tap`.

    Opening the file happens here (OSError on a bad path); writing happens on the writer thread."""

    __slots__ = ("path", "_writer", "frames")

    def __init__(self, path: str | os.PathLike, flush_interval_s: float = 0.5, *,
                 max_queued: int = DEFAULT_MAX_QUEUED, report: Callable[[str], None] | None = None,
                 opener: Callable[[str], IO[bytes]] | None = None) -> None:
        self.path = os.fspath(path)
        parent = os.path.dirname(self.path)
        if parent:
            os.makedirs(parent, exist_ok=True)
        f = (opener or _open_binary)(self.path)
        self._writer = LogWriter(self.path, f, _write_records, flush_interval_s=flush_interval_s,
                                 max_queued=max_queued, report=report, what="tlog")
        self.frames = 0

    @property
    def flush_interval_s(self) -> float:
        return self._writer.flush_interval_s

    @property
    def error(self) -> OSError | None:
        """The disk error that stopped this log, if any."""
        return self._writer.error

    @property
    def dropped(self) -> int:
        """Frames dropped because the writer fell behind."""
        return self._writer.dropped

    def tap(self, is_tx: bool, frame: bytes) -> None:
        if _msg_id(frame) == _SETUP_SIGNING_ID:
            return
        self._writer.put((time.time_ns() // 1000, frame))
        self.frames += 1

    def flush(self, now: float | None = None) -> None:
        """Wait until every frame tapped so far is written and flushed to the OS (not for the control path)."""
        self._writer.sync()

    def close(self) -> None:
        self._writer.close()


def _open_binary(path: str) -> IO[bytes]:
    return open(path, "wb", buffering=1 << 16)

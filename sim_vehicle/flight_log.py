"""The emulator's flight logs: where they are kept (in memory or in a directory) and how big they
may grow. :mod:`sim_vehicle.flight_recorder` writes them, :mod:`sim_vehicle.log_protocol` serves
them over MAVLink's log protocol.

A log is a MAVLink telemetry log (``.tlog``, as MAVProxy and QGroundControl write them): records of
an 8-byte big-endian UNIX time in microseconds followed by one MAVLink 2 frame. It is not a ULog (the
emulator has no ULog writer) whatever name a client saves it under; ``mavlogdump.py``,
``mavflighttime.py`` and pymavlink's ``mavutil.mavlink_connection(path)`` read it.

- :class:`MemoryLogStore`: the logs of this run, at most ``cap_bytes`` together (default 16 MiB,
  about 3 h of armed flight at ~1.4 kB/s): a full store drops its oldest finished log; a log that alone
  reaches the cap stops growing (``truncated``). A cap of 0 keeps no logs (recording off).
- :class:`DirectoryLogStore`: ``DIR/YYYY-MM-DD/HH_MM_SS.tlog`` (PX4's layout, ``log/<date>/<time>.ulg``,
  in UTC of the log's start), so the logs of earlier runs are served too, as PX4 SITL serves its
  rootfs's ``log/``; each log at most ``cap_bytes``. Only files of that pattern are listed and
  erased. Records are buffered and written at least every ``flush_interval_s`` of log time
  (and before anyone reads); a write error stops that log (``error`` says why), the vehicle flies on.

A log's ``time_utc`` is the UNIX time (s) of its last record, as PX4 and ArduPilot list a log file
by its modification time.
"""

from __future__ import annotations

import abc
import datetime
import os
import re
from typing import Iterable

__all__ = ["FlightLog", "MemoryLog", "FileLog", "LogStore", "MemoryLogStore", "DirectoryLogStore",
           "DEFAULT_CAP_BYTES"]

DEFAULT_CAP_BYTES = 16 * 1024 * 1024
_DATE_DIR = re.compile(r"^\d{4}-\d{2}-\d{2}$")
_LOG_FILE = re.compile(r"^\d{2}_\d{2}_\d{2}(_\d+)?\.tlog$")


class FlightLog(abc.ABC):
    """One log: ``size`` bytes, ``time_utc`` (s), ``read(ofs, n)``; the recorder ``append``s records
    and ``close``s it at the disarm."""

    def __init__(self, time_utc: int) -> None:
        self.time_utc = int(time_utc)
        self.open = True
        self.truncated = False

    @property
    @abc.abstractmethod
    def size(self) -> int:
        """Bytes recorded so far."""

    @abc.abstractmethod
    def read(self, ofs: int, n: int) -> bytes:
        """Up to ``n`` bytes from offset ``ofs`` (fewer at the end, none past it)."""

    @abc.abstractmethod
    def append(self, record: bytes, t_unix_s: float) -> bool:
        """Add one record stamped ``t_unix_s``; False if the log does not take it (full, closed)."""

    def close(self) -> None:
        self.open = False


class MemoryLog(FlightLog):
    """A log held in a bytearray; its store accounts the bytes."""

    def __init__(self, time_utc: int, store: "MemoryLogStore") -> None:
        super().__init__(time_utc)
        self.data = bytearray()
        self._store = store

    @property
    def size(self) -> int:
        return len(self.data)

    def read(self, ofs: int, n: int) -> bytes:
        return bytes(self.data[ofs:ofs + n])

    def append(self, record: bytes, t_unix_s: float) -> bool:
        if not self.open or self.truncated:
            return False
        if not self._store.make_room(self, len(record)):
            self.truncated = True
            return False
        self.data += record
        self.time_utc = int(t_unix_s)
        return True


class FileLog(FlightLog):
    """A log file; while open, records are buffered and written every ``flush_interval_s``."""

    def __init__(self, path: str, time_utc: int, size: int, *, cap_bytes: int = DEFAULT_CAP_BYTES,
                 flush_interval_s: float = 0.5, writing: bool = False) -> None:
        super().__init__(time_utc)
        self.path = path
        self.open = writing
        self.cap_bytes = cap_bytes
        self.flush_interval_s = flush_interval_s
        self.error: str | None = None
        self._written = size  # bytes in the file
        self._buf = bytearray()  # and not yet
        self._next_flush = None
        self._f = None
        if writing:
            self._f = open(path, "xb")  # never overwrite a log

    @property
    def size(self) -> int:
        return self._written + len(self._buf)

    def read(self, ofs: int, n: int) -> bytes:
        self.flush()
        try:
            with open(self.path, "rb") as f:
                f.seek(ofs)
                return f.read(max(0, min(n, self._written - ofs)))
        except OSError:
            return b""

    def append(self, record: bytes, t_unix_s: float) -> bool:
        if not self.open or self.truncated or self._f is None:
            return False
        if self.size + len(record) > self.cap_bytes:
            self.truncated = True
            return False
        self._buf += record
        self.time_utc = int(t_unix_s)
        if self._next_flush is None:
            self._next_flush = t_unix_s + self.flush_interval_s
        elif t_unix_s >= self._next_flush:
            self.flush()
            self._next_flush = t_unix_s + self.flush_interval_s
        return True

    def flush(self) -> None:
        if self._f is None or not self._buf:
            return
        try:
            self._f.write(self._buf)
            self._f.flush()
            self._written += len(self._buf)
        except OSError as exc:  # a full or failing disk ends this log, not the flight
            self._fail(exc)
        self._buf.clear()

    def close(self) -> None:
        if self._f is not None:
            self.flush()
            try:
                self._f.close()
                os.utime(self.path, (self.time_utc, self.time_utc))  # listed by its last record's time
            except OSError as exc:
                self._fail(exc)
            self._f = None
        super().close()

    def _fail(self, exc: OSError) -> None:
        self.error = f"{self.path}: {exc.strerror or exc}"
        self._buf.clear()
        try:
            self._written = os.path.getsize(self.path)
            if self._f is not None:
                self._f.close()
        except OSError:
            pass
        self._f = None
        self.open = False


class LogStore(abc.ABC):
    """Where logs live: ``logs()`` oldest first (the one being recorded included), ``begin`` a new
    one, ``erase`` them all."""

    @abc.abstractmethod
    def logs(self) -> list[FlightLog]:
        """Every log, oldest first."""

    @abc.abstractmethod
    def begin(self, start_unix_s: float) -> FlightLog | None:
        """A new open log starting at ``start_unix_s``; None if one cannot be created."""

    @abc.abstractmethod
    def erase(self) -> None:
        """Delete the logs (LOG_ERASE)."""


class MemoryLogStore(LogStore):
    """This run's logs in memory, ``cap_bytes`` in all."""

    def __init__(self, cap_bytes: int = DEFAULT_CAP_BYTES) -> None:
        if isinstance(cap_bytes, bool) or not isinstance(cap_bytes, int) or cap_bytes < 0:
            raise ValueError(f"cap_bytes must be an integer >= 0 (0: no logs), got {cap_bytes!r}")
        self.cap_bytes = cap_bytes
        self._logs: list[MemoryLog] = []
        self.total_bytes = 0

    def logs(self) -> list[FlightLog]:
        return list(self._logs)

    def begin(self, start_unix_s: float) -> FlightLog | None:
        if self.cap_bytes == 0:
            return None  # flight logs off
        log = MemoryLog(int(start_unix_s), self)
        self._logs.append(log)
        return log

    def make_room(self, log: MemoryLog, n: int) -> bool:
        """Room for ``n`` more bytes of ``log`` (counted as taken): the oldest other finished logs
        are dropped while needed; False if the cap is reached anyway."""
        while self.total_bytes + n > self.cap_bytes:
            victim = next((x for x in self._logs if x is not log and not x.open), None)
            if victim is None:
                return False
            self._logs.remove(victim)
            self.total_bytes -= victim.size
        self.total_bytes += n
        return True

    def erase(self) -> None:
        for log in self._logs:
            log.close()
        self._logs = []
        self.total_bytes = 0


class DirectoryLogStore(LogStore):
    """Logs as files under ``root`` (created when needed)."""

    def __init__(self, root: str | os.PathLike, cap_bytes: int = DEFAULT_CAP_BYTES, *,
                 flush_interval_s: float = 0.5) -> None:
        if isinstance(cap_bytes, bool) or not isinstance(cap_bytes, int) or cap_bytes < 0:
            raise ValueError(f"cap_bytes must be an integer >= 0 (0: no new logs), got {cap_bytes!r}")
        self.root = os.fspath(root)
        self.cap_bytes = cap_bytes
        self.flush_interval_s = flush_interval_s
        self._open: FileLog | None = None
        self.error: str | None = None

    def _files(self) -> Iterable[str]:
        try:
            dates = sorted(d for d in os.listdir(self.root) if _DATE_DIR.match(d))
        except OSError:
            return []
        out = []
        for d in dates:
            sub = os.path.join(self.root, d)
            try:
                names = sorted(n for n in os.listdir(sub) if _LOG_FILE.match(n))
            except OSError:
                continue
            out.extend(os.path.join(sub, n) for n in names if os.path.isfile(os.path.join(sub, n)))
        return out

    def logs(self) -> list[FlightLog]:
        cur = self._open if self._open is not None and self._open.open else None
        if cur is not None:
            cur.flush()
        out: list[FlightLog] = []
        for path in self._files():
            if cur is not None and path == cur.path:
                out.append(cur)
                continue
            try:
                st = os.stat(path)
            except OSError:
                continue
            out.append(FileLog(path, int(st.st_mtime), int(st.st_size)))
        return out

    def begin(self, start_unix_s: float) -> FlightLog | None:
        if self.cap_bytes == 0:
            return None  # recording off (the directory's logs are still served)
        start = datetime.datetime.fromtimestamp(int(start_unix_s), datetime.timezone.utc)
        sub = os.path.join(self.root, start.strftime("%Y-%m-%d"))
        stem = start.strftime("%H_%M_%S")
        try:
            os.makedirs(sub, exist_ok=True)
            for k in range(1000):
                path = os.path.join(sub, f"{stem}.tlog" if k == 0 else f"{stem}_{k}.tlog")
                try:
                    self._open = FileLog(path, int(start_unix_s), 0, cap_bytes=self.cap_bytes,
                                         flush_interval_s=self.flush_interval_s, writing=True)
                    return self._open
                except FileExistsError:
                    continue
        except OSError as exc:
            self.error = f"{sub}: {exc.strerror or exc}"
        return None

    def erase(self) -> None:
        if self._open is not None:
            self._open.close()
            self._open = None
        for path in self._files():
            try:
                os.remove(path)
            except OSError:
                pass
        try:
            for d in os.listdir(self.root):
                if _DATE_DIR.match(d):
                    try:
                        os.rmdir(os.path.join(self.root, d))  # only if empty: other files stay
                    except OSError:
                        pass
        except OSError:
            pass

"""A log file written off the control path: a bounded queue drained by one writer thread.

The producers (the control period, the UDP reader's tap) only append an item to a deque, which never
blocks and never touches the disk. The thread encodes and writes the items and flushes the file to the OS
at least every ``flush_interval_s`` (no fsync: the page cache survives a killed process, and an fsync
would only slow the thread). A full queue drops items: counted (``dropped``) and reported once at
close. A disk error (ENOSPC, EIO, EROFS ...) stops this log: reported once, naming the path, and
``error`` holds it and ``unwritten`` the items not known to be in the file (some may be: a buffer can
fail half-written); the producers go on, their items are
discarded from then on.
"""

from __future__ import annotations

import atexit
import collections
import logging
import threading
import time
import weakref
from typing import IO, Any, Callable

log = logging.getLogger(__name__)

#: About 50 s of 200 Hz control rows, or 25 s of a 400 frame/s link: a stalled disk, not a slow one.
DEFAULT_MAX_QUEUED = 10_000
_WAKE_S = 0.1  # the thread writes queued items this often (and flushes every flush_interval_s)

_live: "weakref.WeakSet[LogWriter]" = weakref.WeakSet()


@atexit.register
def _close_all() -> None:  # an interpreter exit without close() still writes what was queued
    for writer in list(_live):
        writer.close()


class LogWriter:
    """Write ``write_batch(file, items)`` on a thread for items given to :meth:`put`.

    ``file`` is opened by the caller (so a bad path raises in the caller, before anything runs) and is
    owned by the writer from then on (closed by :meth:`close`); or it is a function that opens it, called
    on the writer thread (for a file nobody asked for, which must not cost the caller a disk access). ``report(text)`` gets the one-line
    reports (default: this module's logger, at error level for a disk error)."""

    def __init__(self, path: str, file: IO[Any] | Callable[[], IO[Any]], write_batch: Callable[[IO[Any], list], None], *,
                 flush_interval_s: float = 0.5, max_queued: int = DEFAULT_MAX_QUEUED,
                 report: Callable[[str], None] | None = None, what: str = "log",
                 after_error: str = "the flight goes on without it") -> None:
        if max_queued < 1:
            raise ValueError(f"max_queued must be >= 1, got {max_queued}")
        self.path = path
        self.what = what
        self.after_error = after_error  # the end of the one-line disk-error report
        self.flush_interval_s = float(flush_interval_s)
        self.max_queued = int(max_queued)
        self.dropped = 0
        self.written = 0
        self.error: OSError | None = None
        self.unwritten: list = []  # after a disk error: the items not known to be in the file
        self._batch: list = []
        self._unflushed: list = []  # written into the file's buffer since the last successful flush
        self._file: IO[Any] | None = None if callable(file) else file
        self._open = file if callable(file) else None
        self._write_batch = write_batch
        self._report = report if report is not None else log.error
        self._queue: collections.deque = collections.deque()
        self._stopped = False  # set by a disk error or close(): put() discards
        self._wake = threading.Event()
        self._cond = threading.Condition()
        self._requested = 0  # sync() tickets asked / served
        self._served = 0
        self._closing = False
        self._thread = threading.Thread(target=self._run, name=f"fxt-{what}-writer", daemon=True)
        self._thread.start()
        _live.add(self)

    # -- producer side (any thread; cheap, never blocks, never raises) -----------------------------------------
    def put(self, item: Any) -> None:
        if self._stopped:
            return
        queue = self._queue
        if len(queue) >= self.max_queued:
            self.dropped += 1
            return
        queue.append(item)

    @property
    def stopped(self) -> bool:
        """True once a disk error stopped this log (or it was closed)."""
        return self._stopped

    def sync(self, timeout_s: float = 10.0) -> bool:
        """Wait until everything put before this call is written and flushed (False on timeout or
        when the log is stopped). Not for the control path: for reading the file back."""
        with self._cond:
            self._requested += 1
            ticket = self._requested
            self._wake.set()
            return self._cond.wait_for(
                lambda: self._served >= ticket or not self._thread.is_alive(), timeout_s) and self.error is None

    def close(self, timeout_s: float = 10.0) -> None:
        """Write what is queued, flush, close the file; report dropped items once. Idempotent."""
        _live.discard(self)
        with self._cond:
            if self._closing:
                return
            self._closing = True
            self._wake.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout_s)
        self._stopped = True
        if self.dropped:
            self._report(f"{self.what} {self.path}: {self.dropped} records dropped (the writer fell behind)")

    # -- the writer thread ------------------------------------------------------------------------------------
    def _run(self) -> None:
        last_flush = time.monotonic()
        if self._open is not None:
            try:
                self._file = self._open()
                name = getattr(self._file, "name", None)
                if isinstance(name, str):  # a file created here (a temporary one): report its real path
                    self.path = name
            except OSError as exc:
                self._fail(exc)
        while True:
            self._wake.wait(min(_WAKE_S, self.flush_interval_s))
            self._wake.clear()
            with self._cond:
                requested, closing = self._requested, self._closing
            if self._file is not None:
                try:
                    self._drain()
                    now = time.monotonic()
                    if closing or requested > self._served or now - last_flush >= self.flush_interval_s:
                        self._file.flush()
                        self._unflushed = []
                        last_flush = now
                    if closing:
                        self._file.close()
                        self._file = None
                except OSError as exc:
                    self._fail(exc)
            with self._cond:
                self._served = requested
                self._cond.notify_all()
            if closing:
                return

    def _drain(self) -> None:
        queue = self._queue
        while queue:
            self._batch = batch = [queue.popleft() for _ in range(min(len(queue), 512))]
            self._write_batch(self._file, batch)
            self._unflushed += batch
            self._batch = []
            self.written += len(batch)

    def _fail(self, exc: OSError) -> None:
        self.error = exc
        self._stopped = True
        self.unwritten = self._unflushed + self._batch + list(self._queue)
        self._batch, self._unflushed = [], []
        self._queue.clear()
        f, self._file = self._file, None
        if f is not None:
            try:
                f.close()  # may raise again while flushing its buffer: the log is stopped either way
            except OSError:
                pass
        reason = exc.strerror or str(exc)
        self._report(f"{self.what} stopped: cannot write {self.path}: {reason} (errno {exc.errno}); "
                     f"{self.after_error}")

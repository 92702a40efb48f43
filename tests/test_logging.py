"""Logging never touches the control path: the control CSV and the .tlog are written by a writer thread
from a bounded queue; a disk error (a fake file raising ENOSPC / EIO / EROFS, no real disk filling) stops
that log once, reported in one line with its path, and the producer never sees it; a full queue drops rows,
counted and reported, and never blocks; without --log nothing touches the disk from the caller's thread.
"""

from __future__ import annotations

import asyncio
import errno
import io
import logging
import os
import threading

import pytest

from controllers.types import AxisRef, Reference, Setpoint, StateEstimate
from gcs import control_log, tlog
from gcs.control_log import ControlLog, read_csv
from gcs.log_writer import LogWriter
from gcs.tlog import TlogWriter

FRAME = bytes([0xFD, 9, 0, 0, 0, 1, 1, 0, 0, 0]) + bytes(9) + bytes(2)  # a HEARTBEAT-sized v2 frame


class FailingFile(io.RawIOBase):
    """A file whose writes succeed for ``ok_bytes`` bytes, then raise OSError(code) (a full disk ...)."""

    def __init__(self, code: int = errno.ENOSPC, ok_bytes: int = 0, sink: str | None = None) -> None:
        self.code, self.ok_bytes, self.bytes = code, ok_bytes, 0
        self.sink = open(sink, "wb", buffering=0) if sink else None  # where the accepted bytes land
        self.writer_threads: set[str] = set()

    def writable(self) -> bool:
        return True

    def write(self, data) -> int:
        self.writer_threads.add(threading.current_thread().name)
        if self.bytes + len(data) > self.ok_bytes:
            raise OSError(self.code, os.strerror(self.code))
        self.bytes += len(data)
        if self.sink is not None:
            self.sink.write(data)
        return len(data)

    def flush(self) -> None:
        if self.bytes > self.ok_bytes:
            raise OSError(self.code, os.strerror(self.code))


def _row_args(t: float):
    return (t, Reference(h=AxisRef(1.0)), StateEstimate(z_m=-1.0), Setpoint(thrust_norm=0.5), 0.0)


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EIO, errno.EROFS])
def test_tlog_disk_error_stops_the_log_once_and_the_tap_never_raises(tmp_path, code):
    reports: list[str] = []
    failing = FailingFile(code, ok_bytes=100)
    writer = TlogWriter(tmp_path / "flight.tlog", report=reports.append, opener=lambda p: failing)
    for _ in range(5000):
        writer.tap(False, FRAME)  # must never raise, whatever the disk does
    writer.flush()
    for _ in range(5000):
        writer.tap(True, FRAME)
    writer.close()
    assert writer.error is not None and writer.error.errno == code
    assert len(reports) == 1, reports
    assert str(tmp_path / "flight.tlog") in reports[0] and os.strerror(code) in reports[0]
    assert "MainThread" not in failing.writer_threads  # the disk is touched by the writer thread only


def test_control_csv_disk_full_keeps_the_flight_metrics_whole(tmp_path):
    reports: list[str] = []
    path = tmp_path / "control.csv"
    log = ControlLog(path, keep_rows=False, report=reports.append,
                     opener=lambda p: io.TextIOWrapper(FailingFile(errno.ENOSPC, ok_bytes=0), newline=""))
    for i in range(400):
        log.append(*_row_args(i * 0.005))
        if i == 10:
            log.flush()  # the writer meets the full disk here
    log.close()
    assert len(reports) == 1 and str(path) in reports[0] and "No space left" in reports[0]
    t = log.columns()["t_s"]
    # the rows the writer held and those after the failure stay in memory: the flight's metrics stay whole
    assert len(t) == 400 and t[-1] == pytest.approx(399 * 0.005) and (t[1:] > t[:-1]).all()


def test_read_only_directory_at_run_time_is_one_report(tmp_path):
    reports: list[str] = []
    log = ControlLog(tmp_path / "control.csv", keep_rows=True, report=reports.append,
                     opener=lambda p: io.TextIOWrapper(FailingFile(errno.EROFS, ok_bytes=10 ** 9), newline=""))
    log.append(*_row_args(0.0))
    log.flush()
    log._writer._fail(OSError(errno.EROFS, os.strerror(errno.EROFS)))  # the directory went read-only
    for i in range(1, 100):
        log.append(*_row_args(i * 0.005))
    log.close()
    assert len(reports) == 1 and "Read-only file system" in reports[0]
    assert len(log.columns()["t_s"]) == 100


def test_a_full_queue_drops_counted_and_never_blocks(tmp_path):
    release = threading.Event()
    reports: list[str] = []

    def stuck_disk(f, batch):
        release.wait(10)  # a disk that does not answer
        f.write(b"x" * len(batch))

    writer = LogWriter(str(tmp_path / "x.bin"), open(tmp_path / "x.bin", "wb"), stuck_disk, max_queued=50,
                       report=reports.append, what="test log")
    for i in range(1000):  # returns at once although nothing can be written
        writer.put(i)
    assert writer.dropped >= 1000 - 50 - 512  # at most one batch in the writer's hands, 50 queued
    release.set()
    writer.close()
    assert writer.dropped + writer.written == 1000
    assert len(reports) == 1 and f"{writer.dropped} records dropped" in reports[0]
    assert os.path.getsize(tmp_path / "x.bin") == writer.written


def test_rows_reach_the_file_through_the_writer_thread(tmp_path):
    path = tmp_path / "control.csv"
    threads: set[str] = set()

    def opener(p):
        f = open(p, "w", newline="")
        real_write = f.write

        def write(s):
            threads.add(threading.current_thread().name)
            return real_write(s)

        f.write = write
        return f

    log = ControlLog(path, keep_rows=False, opener=opener)
    for i in range(300):
        log.append(*_row_args(i * 0.005))
    threads.clear()  # the header was written by the constructor, before the flight
    log.flush()
    assert len(read_csv(path)["t_s"]) == 300  # flushed to the OS: another reader sees every row
    log.close()
    assert threads and "MainThread" not in threads


def test_without_log_a_full_temporary_disk_keeps_every_row_in_memory(monkeypatch):
    reports: list[str] = []
    monkeypatch.setattr(control_log, "_open_text",
                        lambda p: io.TextIOWrapper(FailingFile(errno.ENOSPC, ok_bytes=2000, sink=p), newline=""))
    log = ControlLog(keep_rows=False, report=reports.append)
    for i in range(1000):
        log.append(*_row_args(i * 0.005))
        if i % 100 == 0:
            log.flush()
    log.close()
    t = log.columns()["t_s"]
    assert len(reports) == 1 and "temporary control log" in reports[0] and "kept in memory" in reports[0]
    assert len(t) == 1000 and t[-1] == pytest.approx(999 * 0.005) and (t[1:] > t[:-1]).all()


def test_without_log_the_spill_file_is_opened_off_the_callers_thread(monkeypatch):
    opened_by: list[str] = []
    real_open = control_log._open_text

    def spy(path):
        opened_by.append(threading.current_thread().name)
        return real_open(path)

    monkeypatch.setattr(control_log, "_open_text", spy)
    log = ControlLog(keep_rows=False)
    for i in range(50):
        log.append(*_row_args(i * 0.005))
    assert len(log.columns()["t_s"]) == 50
    log.close()
    assert opened_by and "MainThread" not in opened_by


@pytest.mark.timeout(120)
def test_full_disk_flight_completes_with_one_clear_error_per_log(tmp_path, monkeypatch, caplog):
    """A lockstep flight logging to a disk that is full after 4 kB: it lands normally (exit 0), each log
    is reported once naming its file, and the flight's metrics cover the whole scenario."""
    from gcs.flight.headless import fly_async
    from gcs.flight.options import FlightOptions
    from gcs.scenarios import load_scenario
    from dataclasses import replace

    monkeypatch.setattr(control_log, "_open_text",
                        lambda p: io.TextIOWrapper(FailingFile(errno.ENOSPC, ok_bytes=4096), newline=""))
    monkeypatch.setattr(tlog, "_open_binary", lambda p: io.BufferedWriter(FailingFile(errno.ENOSPC, ok_bytes=4096)))
    scenario = replace(load_scenario("hover"), duration_s=4.0)
    caplog.set_level(logging.ERROR, logger="gcs.log_writer")
    out = asyncio.run(fly_async(scenario, FlightOptions(sim=True, lockstep=True, sim_in_process=True,
                                                        log_dir=str(tmp_path), verbose=False)))
    assert out.exit_code == 0, out.reason
    msgs = [r.getMessage() for r in caplog.records if r.name == "gcs.log_writer"]
    assert len([m for m in msgs if "flight.tlog" in m and "No space left" in m]) == 1, msgs
    assert len([m for m in msgs if "control.csv" in m and "No space left" in m]) == 1, msgs
    assert out.result.summary()["outcome"] == "ok"

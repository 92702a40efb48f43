"""The control-loop log: one row per control period, kept in memory and/or streamed to CSV.

``keep_rows=False`` keeps nothing in memory (the rows go to the CSV, a temporary one if no path is
given, and ``columns()`` reads them back), so a long flight's memory stays flat.

The control period only queues the row: a writer thread (:mod:`gcs.log_writer`) formats and writes it
and flushes the CSV to the OS at least every 0.5 s, so a killed run loses at most about 1 s and a slow,
full or failing disk never stalls the period. A disk error stops the CSV (reported once, with its path);
the rows from then on stay in memory so the flight's metrics stay whole.

The same columns serve ``fxt simulate`` and ``fxt fly`` and feed ``gcs.flight_metrics``.
"""

from __future__ import annotations

import csv
import math
import os
import tempfile
from pathlib import Path
from typing import IO, Callable

import numpy as np

from controllers.types import Reference, Setpoint, StateEstimate
from gcs.log_writer import DEFAULT_MAX_QUEUED, LogWriter

COLUMNS: tuple[str, ...] = (
    "t_s",
    "h_ref_m", "h_m", "e_h_m", "vh_ref_m_s", "vh_m_s",
    "yaw_ref_rad", "yaw_rad", "e_yaw_rad",
    "x_ref_m", "x_m", "y_ref_m", "y_m", "e_x_m", "e_y_m",
    "roll_rad", "pitch_rad",
    "s_h", "s_yaw", "v_h_m_s2", "v_yaw_rad_s2",
    "thrust_n", "thrust_norm", "roll_sp_rad", "pitch_sp_rad", "yaw_rate_sp_rad_s",
    "torque_roll_nm", "torque_pitch_nm", "torque_yaw_nm",
    "thrust_saturated", "yaw_saturated", "payload_g",
)


class ControlLog:
    """Append-only rows of floats; ``columns()`` gives numpy arrays keyed by column name.

    ``opener(path)`` opens the CSV for writing (tests inject a failing disk); ``report(text)`` gets the
    one-line reports of the writer (default: logged)."""

    __slots__ = ("_rows", "_writer", "_path", "_temp", "_count", "_spill_failed")

    def __init__(self, csv_path: str | os.PathLike | None = None, flush_interval_s: float = 0.5, *,
                 keep_rows: bool = True, max_queued: int = DEFAULT_MAX_QUEUED,
                 report: Callable[[str], None] | None = None,
                 opener: Callable[[str], IO[str]] | None = None) -> None:
        self._rows: list[tuple[float, ...]] | None = [] if keep_rows else None
        self._writer: LogWriter | None = None
        self._count = 0
        self._temp = csv_path is None and not keep_rows
        self._spill_failed = False
        self._path: str | None = None
        open_csv = opener or _open_text
        if self._temp:
            # nobody asked for this file: created on the writer thread, not by the caller's period
            def open_spill() -> IO[str]:
                fd, self._path = tempfile.mkstemp(prefix="fxt-control-", suffix=".csv")
                os.close(fd)
                return _with_header(open_csv(self._path))

            self._writer = LogWriter("(temporary control CSV)", open_spill, _write_rows,
                                     flush_interval_s=flush_interval_s, max_queued=max_queued, report=report,
                                     what="temporary control log", after_error="the flight goes on, its rows kept in memory")
        elif csv_path is not None:
            path = Path(csv_path)
            if path.parent and not path.parent.exists():
                path.parent.mkdir(parents=True, exist_ok=True)
            self._path = os.fspath(path)
            self._writer = LogWriter(self._path, _with_header(open_csv(self._path)), _write_rows,
                                     flush_interval_s=flush_interval_s, max_queued=max_queued, report=report,
                                     what="control log")

    def __len__(self) -> int:
        return self._count

    def __del__(self) -> None:
        if getattr(self, "_temp", False) and self._path:
            try:
                os.unlink(self._path)
            except OSError:
                pass

    @property
    def flush_interval_s(self) -> float:
        return self._writer.flush_interval_s if self._writer is not None else 0.5

    @property
    def error(self) -> OSError | None:
        """The disk error that stopped the CSV, if any."""
        return self._writer.error if self._writer is not None else None

    @property
    def dropped(self) -> int:
        """Rows not written to the CSV because the writer fell behind."""
        return self._writer.dropped if self._writer is not None else 0

    def append(self, t_s: float, ref: Reference, st: StateEstimate, sp: Setpoint, payload_g: float) -> None:
        h = ref.h
        row = (  # -z_m, -vz_m_s: st.h_m and st.vh_m_s without the property calls (hot path)
            t_s,
            h.pos, -st.z_m, sp.e_h_m, h.vel, -st.vz_m_s,
            ref.yaw.pos, st.yaw_rad, sp.e_yaw_rad,
            ref.x.pos, st.x_m, ref.y.pos, st.y_m, sp.e_x_m, sp.e_y_m,
            st.roll_rad, st.pitch_rad,
            sp.s_h, sp.s_yaw, sp.v_h_m_s2, sp.v_yaw_rad_s2,
            sp.thrust_n, sp.thrust_norm, sp.roll_rad, sp.pitch_rad, sp.yaw_rate_rad_s,
            sp.torque_roll_nm, sp.torque_pitch_nm, sp.torque_yaw_nm,
            1.0 if sp.thrust_saturated else 0.0, 1.0 if sp.yaw_saturated else 0.0, payload_g,
        )
        self._count += 1
        writer = self._writer
        if writer is not None:
            if writer.error is not None and self._rows is None:
                self._rows = []  # the CSV stopped: keep the rest in memory, the metrics need them
                self._spill_failed = True
            writer.put(row)
        if self._rows is not None:
            self._rows.append(row)

    def flush(self, now: float | None = None) -> None:
        """Wait until every row so far is written and flushed to the OS (not for the control period)."""
        if self._writer is not None:
            self._writer.sync()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()

    def columns(self) -> dict[str, np.ndarray]:
        if self._writer is not None and (self._rows is None or self._spill_failed):  # spilled: read it back
            self.flush()
            parts = []
            if self._path is not None and self._count:
                written = _read_back(self._path)
                if written is not None and "t_s" in written:
                    parts.append(written)
            # what the writer held when the disk failed, then what came after (t_s increases: drop
            # rows the file already holds)
            rows = list(self._writer.unwritten) + (self._rows or [])
            last_t = parts[0]["t_s"][-1] if parts and len(parts[0]["t_s"]) else -math.inf
            rows = [r for r in rows if r[0] > last_t]
            if rows:
                data = np.asarray(rows, dtype=float)
                parts.append({name: data[:, i] for i, name in enumerate(COLUMNS)})
            if not parts:
                return {name: np.zeros(0) for name in COLUMNS}
            return {name: np.concatenate([p.get(name, np.zeros(0)) for p in parts]) for name in COLUMNS}
        if not self._rows:
            return {name: np.zeros(0) for name in COLUMNS}
        data = np.asarray(self._rows, dtype=float)
        return {name: data[:, i] for i, name in enumerate(COLUMNS)}


def _read_back(path: str) -> dict[str, np.ndarray] | None:
    """The rows a stopped or finished CSV holds, or None when nothing readable reached it (not even the
    header: the disk was full from the start, or the file is gone)."""
    try:
        return read_csv(path)
    except (OSError, StopIteration, ValueError):
        return None


def _open_text(path: str) -> IO[str]:
    return open(path, "w", newline="", buffering=1 << 16)


def _with_header(f: IO[str]) -> IO[str]:
    csv.writer(f).writerow(COLUMNS)
    return f


def _write_rows(f: IO[str], batch: list) -> None:
    csv.writer(f).writerows(batch)


def write_csv(path: str | os.PathLike, columns: dict[str, np.ndarray]) -> None:
    """Write whole log columns (a flight already flown, e.g. by the compiled closed loop) as the
    CSV a ControlLog streams: the same header, the same float formatting."""
    path = Path(path)
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    rows = np.column_stack([np.asarray(columns[name], dtype=float) for name in COLUMNS]).tolist()
    with _with_header(_open_text(os.fspath(path))) as f:
        _write_rows(f, rows)


def read_csv(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a control-loop CSV back into columns (tolerates a last line cut by a kill)."""
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        rows = []
        for rec in reader:
            if len(rec) != len(header):
                break  # a partial last line from a killed run
            try:
                rows.append([float(x) for x in rec])
            except ValueError:
                break
    data = np.asarray(rows, dtype=float).reshape(-1, len(header))
    return {name: data[:, i] for i, name in enumerate(header)}


def finite_or_none(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None

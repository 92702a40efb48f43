"""The control-loop log: one row per control period, kept in memory and/or streamed to CSV.

``keep_rows=False`` keeps nothing in memory (the rows go to the CSV, a temporary one if no path is
given, and ``columns()`` reads them back), so a long flight's memory stays flat.

The same columns serve ``fxt simulate`` and ``fxt fly`` and feed ``gcs.flight_metrics``. The CSV
is flushed to the OS at least once a second, so a killed run loses at most about 1 s.
"""

from __future__ import annotations

import csv
import io
import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from controllers.types import Reference, Setpoint, StateEstimate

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
    """Append-only rows of floats; ``columns()`` gives numpy arrays keyed by column name."""

    __slots__ = ("_rows", "_csv_file", "_csv", "_last_flush", "flush_interval_s", "_path", "_temp", "_count")

    def __init__(self, csv_path: str | os.PathLike | None = None, flush_interval_s: float = 0.5, *,
                 keep_rows: bool = True) -> None:
        self._rows: list[tuple[float, ...]] | None = [] if keep_rows else None
        self._csv_file: io.TextIOWrapper | None = None
        self._csv = None
        self._last_flush = time.monotonic()
        self.flush_interval_s = flush_interval_s
        self._count = 0
        self._temp = False
        self._path: str | None = None
        if csv_path is None and not keep_rows:
            fd, csv_path = tempfile.mkstemp(prefix="fxt-control-", suffix=".csv")
            os.close(fd)
            self._temp = True
        if csv_path is not None:
            path = Path(csv_path)
            if path.parent and not path.parent.exists():
                path.parent.mkdir(parents=True, exist_ok=True)
            self._path = os.fspath(path)
            self._csv_file = open(path, "w", newline="", buffering=1 << 16)
            self._csv = csv.writer(self._csv_file)
            self._csv.writerow(COLUMNS)

    def __len__(self) -> int:
        return self._count

    def __del__(self) -> None:
        if getattr(self, "_temp", False) and self._path:
            try:
                os.unlink(self._path)
            except OSError:
                pass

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
        if self._rows is not None:
            self._rows.append(row)
        if self._csv is not None:
            self._csv.writerow(row)
            now = time.monotonic()
            if now - self._last_flush >= self.flush_interval_s:
                self.flush(now)

    def flush(self, now: float | None = None) -> None:
        if self._csv_file is not None:
            # flush, no fsync: the page cache survives a killed process, and an fsync (4-12 ms
            # measured on these VMs) would stall the 5 ms control period.
            self._csv_file.flush()
        self._last_flush = time.monotonic() if now is None else now

    def close(self) -> None:
        if self._csv_file is not None:
            self.flush()
            self._csv_file.close()
            self._csv_file = None
            self._csv = None

    def columns(self) -> dict[str, np.ndarray]:
        if self._rows is None and self._path is not None:  # spilled to disk: read it back
            self.flush()
            return read_csv(self._path) if self._count else {name: np.zeros(0) for name in COLUMNS}
        if not self._rows:
            return {name: np.zeros(0) for name in COLUMNS}
        data = np.asarray(self._rows, dtype=float)
        return {name: data[:, i] for i, name in enumerate(COLUMNS)}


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

"""Step-response figures of an identification recording (gcs/ident/mavlink_run.py's CSV or the
emulator run's columns): delay, rise time, overshoot, steady state per phase of the script.

All times in s from the step, angles rad (yaw relative to the step's start), heights m.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass

import numpy as np

from gcs.ident.script import ALT_STEP_M, PHASES, ROLL_STEP_RAD, YAW_RATE_STEP_RAD_S, YAW_STEP_RAD


@dataclass
class Recording:
    """Time series of one identification flight (t in s from the script's t = 0)."""

    t_att: np.ndarray
    roll: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray
    t_pos: np.ndarray
    h: np.ndarray
    modes: list[tuple[float, int]]
    t_land: float | None
    t_script0_shift: float = 0.0

    @property
    def att_rate_hz(self) -> float:
        return _rate(self.t_att)

    @property
    def pos_rate_hz(self) -> float:
        return _rate(self.t_pos)


def _rate(t: np.ndarray) -> float:
    w = (t > 0.0) & (t < 29.0)
    tt = t[w]
    return float((tt.size - 1) / (tt[-1] - tt[0])) if tt.size > 2 else math.nan


def load_csv(path: str) -> Recording:
    """Read mavlink_run's CSV. Rows before 'script start' carry the previous clock: they are
    dropped (t < 0 can only come from the climb)."""
    att, pos, modes = [], [], []
    t_land = None
    started = False
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            kind = row["kind"]
            if kind == "event" and row["a"] == "script start":
                started = True
                continue
            if not started:
                continue
            t = float(row["t_s"])
            if kind == "att":
                att.append((t, float(row["a"]), float(row["c"]), float(row["f"])))
            elif kind == "pos":
                pos.append((t, -float(row["c"])))
            elif kind == "mode":
                modes.append((t, int(row["a"])))
            elif kind == "event" and row["a"] == "land":
                t_land = t
    a = np.asarray(att, float)
    p = np.asarray(pos, float)
    return Recording(a[:, 0], a[:, 1], np.unwrap(a[:, 2]), a[:, 3], p[:, 0], p[:, 1], modes, t_land)


def step_figures(t: np.ndarray, y: np.ndarray, t_step: float, t_end: float, y0: float, size: float) -> dict:
    """Delay (to 10 %), rise (10-90 %), overshoot (% of size), settling (5 % band) and final value
    (mean over the last 0.5 s, as a fraction of size) of a step of ``size`` from ``y0`` at t_step."""
    w = (t >= t_step) & (t < t_end)
    tt, yy = t[w] - t_step, (y[w] - y0) / size
    out = {"delay_s": None, "rise_s": None, "overshoot_pct": None, "settle_s": None, "final": None}
    if tt.size < 5:
        return out
    i10 = np.flatnonzero(yy >= 0.1)
    i90 = np.flatnonzero(yy >= 0.9)
    if i10.size:
        out["delay_s"] = float(tt[i10[0]])
    if i10.size and i90.size:
        out["rise_s"] = float(tt[i90[0]] - tt[i10[0]])
    out["overshoot_pct"] = float(max(0.0, (yy.max() - 1.0) * 100.0))
    outside = np.flatnonzero(np.abs(yy - 1.0) > 0.05)
    out["settle_s"] = float(tt[outside[-1]]) if outside.size and outside[-1] + 1 < tt.size else (0.0 if not outside.size else None)
    last = tt >= tt[-1] - 0.5
    out["final"] = float(np.mean(yy[last]))
    return out


def _phase(name: str) -> tuple[float, float]:
    for n, t0, t1 in PHASES:
        if n == name:
            return t0, t1
    raise KeyError(name)


def _at(t: np.ndarray, y: np.ndarray, t0: float) -> float:
    return float(np.interp(t0, t, y))


def figures(rec: Recording) -> dict:
    """The comparison figures of one recording (see the module docstring)."""
    out: dict = {"att_rate_hz": rec.att_rate_hz, "pos_rate_hz": rec.pos_rate_hz}
    t0, t1 = _phase("yaw_step")
    out["yaw_step"] = step_figures(rec.t_att, rec.yaw, t0, t1, _at(rec.t_att, rec.yaw, t0), YAW_STEP_RAD)
    t0, t1 = _phase("rate_step")
    out["yaw_rate_step"] = step_figures(rec.t_att, rec.yaw_rate, t0, t1, 0.0, YAW_RATE_STEP_RAD_S)
    t0, t1 = _phase("alt_step")
    out["alt_step"] = step_figures(rec.t_pos, rec.h, t0, t1, _at(rec.t_pos, rec.h, t0), ALT_STEP_M)
    t0, t1 = _phase("roll_step")
    out["roll_step"] = step_figures(rec.t_att, rec.roll, t0, t1, _at(rec.t_att, rec.roll, t0), ROLL_STEP_RAD)
    t0, t1 = _phase("offboard_loss")
    after = [(t, m) for t, m in rec.modes if t >= t0]
    out["offboard_loss"] = {
        "mode_change_after_s": float(after[0][0] - t0) if after else None,
        "mode_after": after[0][1] if after else None,
        "h_change_m": float(np.max(rec.h[(rec.t_pos >= t0) & (rec.t_pos < t1)]) - _at(rec.t_pos, rec.h, t0)),
    }
    if rec.t_land is not None:
        w = (rec.t_pos >= rec.t_land) & (rec.t_pos < rec.t_land + 8.0)
        out["land"] = {"climb_m": float(np.max(rec.h[w]) - _at(rec.t_pos, rec.h, rec.t_land)) if w.any() else None}
    return out

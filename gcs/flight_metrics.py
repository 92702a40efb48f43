"""The metrics object of one flight, shared by ``fxt simulate`` and ``fxt fly``.

``compute_flight_metrics(columns, scenario)`` reads the control-loop log columns (SI, rad; errors
e = measured - reference) and returns a JSON-ready dict (floats, or None where a metric is
undefined or not applicable). Definitions (window W = samples with t >= scenario.metrics_from_s):

altitude (e = e_h_m, m):
  rms_m, max_abs_m   sample RMS and max |e| over W.
  iae, ise, itae     int |e| dt (m s), int e^2 dt (m^2 s), int (t - metrics_from_s)|e| dt (m s^2)
                     over W, trapezoidal.
  settle_s           2 % settling time of h_m on the scenario's "h" step event: time from the
                     event until |h - to| stays <= 0.02 |to - from| (interpolated), within
                     [t_s, until_s]; 0 if never outside, None if not settled by until_s/the end
                     or no such event.
  overshoot_pct      max excursion of h_m beyond `to` in the step direction, % of |to - from|,
                     over the same window (>= 0).
  sse_m              mean of e_h_m over the last 2 s of the log (signed).
  sag_m, recovery_s  after scenario.payload_event_t_s: max |e_h_m|, and the time until |e_h_m|
                     stays <= 1 cm (0 if it never left, None if not back by the end); None when
                     the scenario has no payload event.
yaw (e = e_yaw_rad, wrapped; reported in degrees except IAE):
  rms_deg, max_abs_deg over W; iae (rad s) over W; settle_s / overshoot_pct on the "yaw" step
  event as for altitude, with yaw measured as to + wrap(yaw_rad - to) so that wrapping at
  +-pi cannot fake an error; sse_deg over the last 2 s.
position: xy_rms_m = sqrt(mean(e_x^2 + e_y^2)), xy_max_m = max sqrt(e_x^2 + e_y^2), over W.
thrust_tv_n_per_s          total variation of thrust_n over W per second.
torque_yaw_tv_nm_per_s     total variation of torque_yaw_nm over W per second.
thrust_hf_power_frac       fraction of the (linearly detrended, Hann-windowed) spectral power of
                           thrust_n over W above 5 Hz: chattering indicator.
thrust_saturation_duty     fraction of samples of W with thrust_saturated set.
oscillation                the strongest sustained oscillation of thrust_norm (>= 0.5 Hz) and of
                           the wrapped yaw error (>= 0.1 Hz) over W: thrust_hz, thrust_amplitude_norm,
                           yaw_hz, yaw_amplitude_deg (controllers.verdict.oscillations): limit cycles.
reaching_time_s            first time |s_h| <= eps (default 0.3125 m/s, the boundary layer) at or
                           after t0, minus t0; t0 = the "h" step event's time if it is at or after
                           metrics_from_s, else metrics_from_s. None if never reached.
metrics_from_s             the window start used.

Columns needed: t_s, e_h_m (and h_m for settling/overshoot). Any other missing column leaves its
metrics None rather than failing, so partial logs (e.g. a real vehicle without x/y) still report.
"""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from controllers import metrics as M
from controllers.verdict import oscillations
from gcs.scenarios import Scenario

SSE_WINDOW_S = 2.0
SETTLE_BAND_FRAC = 0.02
RECOVERY_BAND_M = 0.01
HF_CUTOFF_HZ = 5.0
DEFAULT_EPS_S_H = 0.3125


def _f(x) -> float | None:
    """JSON-clean float: nan/inf/None -> None."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.arctan2(np.sin(a), np.cos(a))


def _altitude_metrics(t: np.ndarray, w: np.ndarray, t0: float, col, scenario: Scenario) -> dict:
    e_h, h, tw = col("e_h_m"), col("h_m"), t[w]
    alt: dict = {
        "rms_m": _f(M.rms(e_h[w])),
        "max_abs_m": _f(M.max_abs(e_h[w])),
        "iae": _f(M.iae(tw, e_h[w])),
        "ise": _f(M.ise(tw, e_h[w])),
        "itae": _f(M.itae(tw, e_h[w], t0)),
        "settle_s": None,
        "overshoot_pct": None,
        "sse_m": _f(M.steady_state_error(t, e_h, SSE_WINDOW_S)),
        "sag_m": None,
        "recovery_s": None,
    }
    ev = scenario.step_event("h")
    if ev is not None and h is not None:
        band = SETTLE_BAND_FRAC * abs(ev.to_value - ev.from_value)
        alt["settle_s"] = _f(M.settling_time(t, h, ev.to_value, band, ev.t_s, ev.until_s))
        alt["overshoot_pct"] = _f(M.overshoot_pct(t, h, ev.from_value, ev.to_value, ev.t_s, ev.until_s))
    if scenario.payload_event_t_s is not None:
        sag, rec = M.sag_and_recovery(t, e_h, scenario.payload_event_t_s, RECOVERY_BAND_M)
        alt["sag_m"], alt["recovery_s"] = _f(sag), _f(rec)
    return alt


def _yaw_metrics(t: np.ndarray, w: np.ndarray, e_yaw: np.ndarray | None, col, scenario: Scenario) -> dict:
    """``e_yaw``: the wrapped yaw error (rad), or None."""
    out: dict = dict.fromkeys(("rms_deg", "max_abs_deg", "iae", "settle_s", "overshoot_pct", "sse_deg"))
    if e_yaw is not None:
        deg = 180.0 / math.pi
        out["rms_deg"] = _f(M.rms(e_yaw[w]) * deg)
        out["max_abs_deg"] = _f(M.max_abs(e_yaw[w]) * deg)
        out["iae"] = _f(M.iae(t[w], e_yaw[w]))
        out["sse_deg"] = _f(M.steady_state_error(t, e_yaw, SSE_WINDOW_S) * deg)
    yaw = col("yaw_rad")
    ev = scenario.step_event("yaw")
    if ev is not None and yaw is not None:
        y_eq = ev.to_value + _wrap(yaw - ev.to_value)
        band = SETTLE_BAND_FRAC * abs(ev.to_value - ev.from_value)
        out["settle_s"] = _f(M.settling_time(t, y_eq, ev.to_value, band, ev.t_s, ev.until_s))
        out["overshoot_pct"] = _f(M.overshoot_pct(t, y_eq, ev.from_value, ev.to_value, ev.t_s, ev.until_s))
    return out


def compute_flight_metrics(
    columns: Mapping[str, np.ndarray], scenario: Scenario, eps_s_h: float = DEFAULT_EPS_S_H
) -> dict:
    """Metrics of one flight (see the module docstring for every definition)."""
    for key in ("t_s", "e_h_m"):
        if key not in columns:
            raise ValueError(f"flight log lacks the column {key!r}")
    t = np.asarray(columns["t_s"], dtype=float)
    n = t.size

    def col(name: str) -> np.ndarray | None:
        if name not in columns:
            return None
        a = np.asarray(columns[name], dtype=float).ravel()
        if a.size != n:
            raise ValueError(f"column {name!r} has {a.size} samples, t_s has {n}")
        return a

    t0 = float(scenario.metrics_from_s)
    w = t >= t0
    tw = t[w]
    e_yaw = col("e_yaw_rad")
    if e_yaw is not None:
        e_yaw = _wrap(e_yaw)

    pos = {"xy_rms_m": None, "xy_max_m": None}
    e_x, e_y = col("e_x_m"), col("e_y_m")
    if e_x is not None and e_y is not None:
        r = np.hypot(e_x[w], e_y[w])
        pos["xy_rms_m"] = _f(M.rms(r))
        pos["xy_max_m"] = _f(M.max_abs(r))

    thrust = col("thrust_n")
    thrust_norm = col("thrust_norm")
    torque = col("torque_yaw_nm")
    sat = col("thrust_saturated")
    s_h = col("s_h")
    ev_h = scenario.step_event("h")
    t_reach0 = ev_h.t_s if ev_h is not None and ev_h.t_s >= t0 else t0
    return {
        "altitude": _altitude_metrics(t, w, t0, col, scenario),
        "yaw": _yaw_metrics(t, w, e_yaw, col, scenario),
        "position": pos,
        "thrust_tv_n_per_s": _f(M.total_variation_per_s(tw, thrust[w])) if thrust is not None else None,
        "torque_yaw_tv_nm_per_s": _f(M.total_variation_per_s(tw, torque[w])) if torque is not None else None,
        "thrust_hf_power_frac": _f(M.power_above_hz(tw, thrust[w], HF_CUTOFF_HZ)[0]) if thrust is not None else None,
        "thrust_saturation_duty": _f(M.saturation_duty(sat[w])) if sat is not None else None,
        "reaching_time_s": _f(M.first_entry_time(t, s_h, eps_s_h, t_reach0)) if s_h is not None else None,
        "oscillation": (oscillations(tw, thrust_norm[w], e_yaw[w] if e_yaw is not None else np.zeros(tw.size))
                        if thrust_norm is not None else dict.fromkeys(("thrust_hz", "thrust_amplitude_norm",
                                                                      "yaw_hz", "yaw_amplitude_deg"))),
        "metrics_from_s": t0,
    }

"""Figures reported beside a run: reaching-time bounds for the gains in use, readable summaries."""

from __future__ import annotations

import math

from controllers.bounds import altitude_uncertainty, reaching_bounds, yaw_uncertainty
from controllers.cascade import SWITCHING, CascadeGains, ControllerKind
from controllers.model import NominalModel
from gcs.scenarios import Scenario


def _num(x: float | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def bounds_summary(kind: ControllerKind, gains: CascadeGains, model: NominalModel, scenario: Scenario) -> dict:
    """T* (quadrature), eq. 13 and Polyakov's bound for the altitude and yaw laws in use.

    The uncertainty (rho_min, d_sup) is that of the heaviest payload the scenario carries, which the
    controller does not know; the bound is what Theorem 1 promises for that case, while unsaturated.
    """
    max_payload_kg = max((g for _, g in scenario.payload_schedule), default=0.0) / 1000.0
    if not kind.is_fixed_time:
        note = "no reaching-time bound: a linear law converges only asymptotically"
        return {"t_star_s": None, "eq13_s": None, "polyakov_s": None, "condition_ok": None, "note": note,
                "yaw": {"t_star_s": None, "eq13_s": None, "condition_ok": None}}
    sw = SWITCHING[kind]
    rho_h, d_h = altitude_uncertainty(model.mass_kg, max_payload_kg, model.gravity_m_s2)
    rho_y, d_y = yaw_uncertainty(max_payload_kg)
    alt = reaching_bounds(gains.altitude_fxt.with_switching(sw), rho_h, d_h)
    yaw = reaching_bounds(gains.yaw_fxt.with_switching(sw), rho_y, d_y)
    out = {
        "t_star_s": _num(alt.t_star_s),
        "eq13_s": _num(alt.eq13_s),
        "polyakov_s": _num(alt.polyakov_s),
        "condition_ok": bool(alt.condition_ok),
        "rho_min": _num(alt.rho_min),
        "d_sup": _num(alt.d_sup),
        "yaw": {
            "t_star_s": _num(yaw.t_star_s),
            "eq13_s": _num(yaw.eq13_s),
            "polyakov_s": _num(yaw.polyakov_s),
            "condition_ok": bool(yaw.condition_ok),
            "rho_min": _num(yaw.rho_min),
            "d_sup": _num(yaw.d_sup),
        },
    }
    messages = [m for m in (alt.message, yaw.message) if m]
    if messages:
        out["message"] = "; ".join(messages)
    return out


def _fmt(x, unit: str = "", digits: int = 3) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, float):
        return f"{x:.{digits}f}{unit}"
    return f"{x}{unit}"


def format_summary(summary: dict) -> str:
    """A readable multi-line summary of a run's metrics object."""
    alt = summary.get("altitude", {})
    yaw = summary.get("yaw", {})
    b = summary.get("bounds", {})
    lines = [
        f"scenario {summary['scenario']}  controller {summary['controller']}  setpoint {summary.get('setpoint')}  "
        f"payload {summary['payload_g']:g} g  duration {summary['duration_s']:g} s  outcome {summary['outcome'].upper()}",
        "altitude: rms {} mm, max |e| {} mm, settle {} s, overshoot {} %, sse {} mm, sag {} mm".format(
            _fmt(None if alt.get("rms_m") is None else alt["rms_m"] * 1000, digits=2),
            _fmt(None if alt.get("max_abs_m") is None else alt["max_abs_m"] * 1000, digits=2),
            _fmt(alt.get("settle_s"), digits=2), _fmt(alt.get("overshoot_pct"), digits=1),
            _fmt(None if alt.get("sse_m") is None else alt["sse_m"] * 1000, digits=3),
            _fmt(None if alt.get("sag_m") is None else alt["sag_m"] * 1000, digits=2),
        ),
        "yaw:      rms {} deg, max |e| {} deg, settle {} s".format(
            _fmt(yaw.get("rms_deg"), digits=3), _fmt(yaw.get("max_abs_deg"), digits=3), _fmt(yaw.get("settle_s"), digits=2)
        ),
        "effort:   thrust TV {} N/s, saturation duty {}".format(
            _fmt(summary.get("thrust_tv_n_per_s"), digits=3), _fmt(summary.get("thrust_saturation_duty"), digits=3)
        ),
        "bounds:   T* {} s, eq. 13 {} s, rho_min*k1 >= d_sup: {}".format(
            _fmt(b.get("t_star_s"), digits=3), _fmt(b.get("eq13_s"), digits=3), b.get("condition_ok")
        ),
    ]
    if b.get("message"):
        lines.append(f"          {b['message']}")
    for reason in summary.get("reasons") or ():
        lines.append(f"{summary['outcome']}: {reason}")
    if "loop" in summary:
        lp = summary["loop"]
        lines.append("loop:     {} Hz, period p50 {} ms, p99 {} ms, missed {}".format(
            _fmt(lp.get("rate_hz"), digits=2), _fmt(lp.get("period_p50_ms"), digits=3),
            _fmt(lp.get("period_p99_ms"), digits=3), lp.get("missed")))
    if "link" in summary:
        lk = summary["link"]
        lines.append(f"link:     tx {lk.get('tx')}, rx {lk.get('rx')}, lost {lk.get('lost')}, bad {lk.get('bad')}")
    return "\n".join(lines)

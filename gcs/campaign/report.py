"""metrics.csv, metrics.json and report.md of a campaign.

The report is generated from the rows *read back from metrics.csv* (floats are written with
``repr``, so they round-trip exactly): every number in a table is one CSV cell formatted, or an
aggregate (count, mean, std, ratio) computed from CSV cells, never a typed-in figure. Tables a
test can parse are preceded by ``<!-- table:NAME -->`` and laid out by the column specs below.
"""

from __future__ import annotations

import csv
import json
import math
import statistics
from pathlib import Path

from controllers.cascade import CascadeGains
from controllers.fixed_time import FixedTimeGains
from gcs.campaign.presets import CONTROLLER_LABELS, NOMINAL_PLANT, PLANT_KEYS, ROBUSTNESS_RANGES
from sim_vehicle.params import NoiseConfig, SimConfig, VehicleParams


LEADING_COLUMNS = ("task_id", "group", "kind", "family", "controller", "controller_label", "payload_g", "outcome",
                   "failed", "failure_reason")
DASH = "–"

# (header, family, column, digits): one cell = that column of the matrix row (family, controller, payload).
SUMMARY_TABLE = (
    ("step settle (s)", "step", "alt_settle_s", 2),
    ("step overshoot (%)", "step", "alt_overshoot_pct", 1),
    ("sag (mm)", "payload-attach", "alt_sag_mm", 1),
    ("sine RMS (mm)", "sine", "alt_rms_mm", 3),
    ("paper RMS (mm)", "paper", "alt_rms_mm", 3),
    ("thrust TV (N/s)", "step", "thrust_tv_n_per_s", 2),
    ("t_reach (s)", "step", "reaching_time_s", 3),
    ("T* (s)", "step", "t_star_s", 3),
)
DETAIL_TABLE = (
    ("step IAE (m s)", "step", "alt_iae_m_s", 4),
    ("C² settle (s)", "c2-step", "alt_settle_s", 2),
    ("C² max err (mm)", "c2-step", "alt_max_abs_mm", 1),
    ("sine 0.5 Hz RMS (mm)", "sine-0.5hz", "alt_rms_mm", 3),
    ("recovery (s)", "payload-attach", "alt_recovery_s", 2),
    ("drop jump (mm)", "payload-drop", "alt_sag_mm", 1),
    ("paper max err (mm)", "paper", "alt_max_abs_mm", 1),
    ("paper yaw RMS (deg)", "paper", "yaw_rms_deg", 3),
    ("yaw-step settle (s)", "yaw-step", "yaw_settle_s", 2),
    ("yaw-step OS (%)", "yaw-step", "yaw_overshoot_pct", 1),
    ("raw step yaw max err (deg)", "step", "yaw_max_abs_deg", 2),
    ("paper thrust TV (N/s)", "paper", "thrust_tv_n_per_s", 3),
)
# Comparisons for wins/ties/losses (lower is better): (label, family, column, digits, absolute resolution).
COMPARISONS = (
    ("raw step settle (s)", "step", "alt_settle_s", 2, 0.02),
    ("raw step overshoot (%)", "step", "alt_overshoot_pct", 1, 0.5),
    ("raw step IAE (m s)", "step", "alt_iae_m_s", 4, 0.0005),
    ("C² step max err (mm)", "c2-step", "alt_max_abs_mm", 1, 0.1),
    ("0.2 Hz sine RMS (mm)", "sine", "alt_rms_mm", 3, 0.01),
    ("0.5 Hz sine RMS (mm)", "sine-0.5hz", "alt_rms_mm", 3, 0.01),
    ("paper RMS (mm)", "paper", "alt_rms_mm", 3, 0.01),
    ("paper yaw RMS (deg)", "paper", "yaw_rms_deg", 3, 0.002),
    ("attach sag (mm)", "payload-attach", "alt_sag_mm", 1, 0.1),
    ("attach recovery (s)", "payload-attach", "alt_recovery_s", 2, 0.02),
    ("drop jump (mm)", "payload-drop", "alt_sag_mm", 1, 0.1),
    ("yaw step settle (s)", "yaw-step", "yaw_settle_s", 2, 0.02),
    ("raw step thrust TV (N/s)", "step", "thrust_tv_n_per_s", 2, 0.01),
    ("paper thrust TV (N/s)", "paper", "thrust_tv_n_per_s", 3, 0.002),
)
TIE_REL = 0.05  # a difference within 5 % (or within the metric's resolution) is a tie
CHATTER_TABLE = (
    ("TV step 0 g (N/s)", "matrix", "step", 0.0, "thrust_tv_n_per_s", 2),
    ("TV paper 30 g (N/s)", "matrix", "paper", 30.0, "thrust_tv_n_per_s", 2),
    ("TV noisy sine 0 g (N/s)", "noisy", "sine", 0.0, "thrust_tv_n_per_s", 2),
    ("TV noisy sine 30 g (N/s)", "noisy", "sine", 30.0, "thrust_tv_n_per_s", 2),
    ("HF power paper 30 g", "matrix", "paper", 30.0, "thrust_hf_power_frac", 3),
    ("chatter freq paper 30 g (Hz)", "matrix", "paper", 30.0, "thrust_chatter_hz", 1),
    ("HF RMS paper 30 g (mN)", "matrix", "paper", 30.0, "thrust_hf_rms_mn", 2),
    ("RMS noisy sine 30 g (mm)", "noisy", "sine", 30.0, "alt_rms_mm", 2),
    ("RMS clean sine 30 g (mm)", "matrix", "sine", 30.0, "alt_rms_mm", 2),
)
TUNING_SCENARIOS = (("step", 0.0), ("step", 30.0), ("c2-step", 30.0), ("payload-attach", 30.0))
ROBUST_TABLE = (
    ("step settle (s)", "step", "alt_settle_s", 2),
    ("step OS (%)", "step", "alt_overshoot_pct", 1),
    ("attach sag (mm)", "payload-attach", "alt_sag_mm", 1),
    ("attach recovery (s)", "payload-attach", "alt_recovery_s", 2),
    ("yaw settle (s)", "yaw-step", "yaw_settle_s", 2),
    ("step thrust TV (N/s)", "step", "thrust_tv_n_per_s", 2),
)


# ---- CSV / JSON -------------------------------------------------------------------------------------


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return str(v)


def parse_cell(text: str):
    """A CSV cell back to a value: "" -> None, true/false -> bool, numbers -> float, else str."""
    if text == "":
        return None
    if text in ("true", "false"):
        return text == "true"
    try:
        return float(text)
    except ValueError:
        return text


def columns_of(rows: list[dict]) -> list[str]:
    cols = list(LEADING_COLUMNS)
    seen = set(cols)
    for r in rows:
        for k in r:
            if k not in seen:
                seen.add(k)
                cols.append(k)
    return cols


def write_csv(path: Path, rows: list[dict]) -> None:
    cols = columns_of(rows)
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow([_cell(r.get(c)) for c in cols])


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        return [{k: parse_cell(v) for k, v in rec.items()} for rec in reader]


def _json_clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _json_clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_clean(x) for x in v]
    return v


def write_json(path: Path, info: dict, rows: list[dict]) -> None:
    path.write_text(json.dumps(_json_clean({"campaign": info, "rows": rows}), indent=1, allow_nan=False) + "\n",
                    encoding="utf-8")


# ---- formatting ------------------------------------------------------------------------------------


def fmt(v, digits: int) -> str:
    """One number as the report prints it; None (undefined) as a dash."""
    if v is None or isinstance(v, str):
        return DASH
    if isinstance(v, bool):
        return "yes" if v else "no"
    v = float(v)
    if not math.isfinite(v):
        return DASH
    return f"{v:.{digits}f}"


def _table(name: str, header: list[str], body: list[list[str]]) -> list[str]:
    lines = [f"<!-- table:{name} -->", "| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return lines + [""]


def _label(c: str) -> str:
    return CONTROLLER_LABELS.get(c, c)


def matrix_index(rows: list[dict]) -> dict:
    return {(r["family"], r["controller"], r["payload_g"]): r for r in rows if r.get("group") == "matrix"}


def _present(rows: list[dict], group: str, key: str) -> list:
    return list(dict.fromkeys(r[key] for r in rows if r.get("group") == group and r.get(key) is not None))


def matrix_table_rows(rows: list[dict], spec) -> tuple[list[str], list[list[str]]]:
    """Header and body of a controller x payload table (also used by the tests to parse it back)."""
    idx = matrix_index(rows)
    controllers = _present(rows, "matrix", "controller")
    payloads = sorted(_present(rows, "matrix", "payload_g"))
    header = ["controller", "payload (g)"] + [h for h, *_ in spec]
    body = []
    for c in controllers:
        for p in payloads:
            cells = [_label(c), fmt(p, 0)]
            for _, fam, col, d in spec:
                cells.append(fmt(idx.get((fam, c, p), {}).get(col), d))
            body.append(cells)
    return header, body


# ---- analyses ----------------------------------------------------------------------------------------


def compare(a, b, resolution: float) -> str | None:
    """'win' if a (FxT) is lower than b by more than 5 % and the resolution, 'loss' for the
    reverse, 'tie' otherwise; None if either is undefined."""
    if a is None or b is None:
        return None
    a, b = float(a), float(b)
    tol = max(TIE_REL * max(abs(a), abs(b)), resolution)
    if abs(a - b) <= tol:
        return "tie"
    return "win" if a < b else "loss"


def wtl_table(rows: list[dict], ours: str, theirs: str) -> tuple[list[str], list[list[str]], dict]:
    idx = matrix_index(rows)
    payloads = sorted(_present(rows, "matrix", "payload_g"))
    header = ["metric (lower is better)"] + [f"{p:g} g" for p in payloads]
    body, counts = [], {"win": 0, "tie": 0, "loss": 0}
    for label, fam, col, d, res in COMPARISONS:
        cells, any_defined = [label], False
        for p in payloads:
            a = idx.get((fam, ours, p), {}).get(col)
            b = idx.get((fam, theirs, p), {}).get(col)
            verdict = compare(a, b, res)
            if verdict is None:
                cells.append(DASH)
                continue
            any_defined = True
            counts[verdict] += 1
            cells.append(f"{verdict} {fmt(a, d)} vs {fmt(b, d)}")
        if any_defined:
            body.append(cells)
    return header, body, counts


def tuning_costs(rows: list[dict]) -> list[dict]:
    """Cost of each tuning candidate: mean over TUNING_SCENARIOS of ITAE / ITAE of FxT-sat."""
    tun = [r for r in rows if r.get("group") == "tuning"]
    ref = {(r["family"], r["payload_g"]): r.get("alt_itae_m_s2") for r in tun if r["controller"] == "fxt"}
    cands: dict = {}
    for r in tun:
        key = ("fxt", None) if r["controller"] == "fxt" else ("pid", r.get("pid_pole"))
        cands.setdefault(key, {})[(r["family"], r["payload_g"])] = r
    out = []
    for (c, pole), by in sorted(cands.items(), key=lambda kv: (kv[0][0] != "pid", kv[0][1] or 0)):
        noisy = by.get(("noisy-sine", 30.0), {})
        ratios, items, failed = [], {}, False
        for fam, p in TUNING_SCENARIOS:
            r = by.get((fam, p))
            if r is None or ref.get((fam, p)) in (None, 0.0):
                continue
            if r.get("failed") or r.get("alt_itae_m_s2") is None:
                failed = True
                continue
            items[(fam, p)] = r["alt_itae_m_s2"]
            ratios.append(r["alt_itae_m_s2"] / ref[(fam, p)])
        if ratios:
            out.append({"controller": c, "pid_pole": pole, "cost": (math.inf if failed else sum(ratios) / len(ratios)),
                        "itae": items, "n": len(ratios), "noisy_tv_n_per_s": noisy.get("thrust_tv_n_per_s"),
                        "noisy_rms_mm": noisy.get("alt_rms_mm")})
    return out


def mean_std(values: list[float]) -> tuple[float | None, float | None]:
    vals = [float(v) for v in values if v is not None]
    if not vals:
        return None, None
    return statistics.fmean(vals), (statistics.stdev(vals) if len(vals) > 1 else 0.0)


# ---- the report --------------------------------------------------------------------------------------

ERRATA_APPLIED = (
    ("E3/E6", "positive-feedback integral gains of eqs. 3 and 6 (and the missing inertia in 6) corrected",
     "controllers/pid.py, controllers/attitude.py"),
    ("E5", "eq. 5a (identically zero) and the missing m/Xi_z normalisation: tilt from the desired acceleration",
     "controllers/outer_loop.py"),
    ("E8/E9/E12", "sliding surface s = kp e + e' + ki I; reference feed-forward y_r'' added; stray k_psi1 removed",
     "controllers/fixed_time.py"),
    ("E10", "exponents validated 0 < gamma < 1 < alpha; rho_min k1 >= d_sup checked and reported",
     "controllers/fixed_time.py, controllers/bounds.py"),
    ("E11/E13", "reaching time reported as the exact quadrature T* beside eq. 13, gains scaled by rho_min",
     "controllers/bounds.py"),
    ("E1/E2/E4", "body-rate Euler equations, ZYX kinematics, measured yaw used consistently",
     "sim_vehicle/physics.py, controllers/cascade.py"),
    ("E15", "the paper gives no FxT gains: the gains below are the project's own (control-spec §4)", "—"),
)


def _gains_lines() -> list[str]:
    g = CascadeGains()
    lines = []
    for name, fx in (("altitude", g.altitude_fxt), ("yaw", g.yaw_fxt)):
        lines.append(f"- FxT {name} (acceleration units): kp {fx.kp:g}, ki {fx.ki:g}, k1 {fx.k1:g}, k2 {fx.k2:g}, "
                     f"alpha {fx.alpha:g}, k3 {fx.k3:g}, gamma {fx.gamma:g}, k4 {fx.k4:g}, eps {fx.epsilon:g} "
                     f"(layer slope k1/eps + k4 = {fx.layer_gain:g} 1/s). FxT-sat uses sat(s/eps), FxT-sgn the "
                     f"literal sgn(s) of the paper.")
    for name, pg in (("altitude", g.altitude_pid), ("yaw", g.yaw_pid)):
        lines.append(f"- PID tuned {name}: Kp {pg.kp:g}, Kd {pg.kd:g}, Ki {pg.ki:g}.")
    for name, fx in (("altitude", g.altitude_fxt), ("yaw", g.yaw_fxt)):
        m = FixedTimeGains.pid_matched(fx)
        lines.append(f"- PID matched {name}: the FxT law linearised in its layer (k1 = k2 = k3 = 0, k4 = {m.k4:g}), "
                     f"i.e. Kp {fx.ki + m.k4 * fx.kp:g}, Kd {fx.kp + m.k4:g}, Ki {m.k4 * fx.ki:g}.")
    pos = g.position
    lines.append(f"- x/y position PID (all controllers): Kp {pos.kp:g}, Kd {pos.kd:g}, Ki {pos.ki:g}; "
                 f"tilt limit {math.degrees(g.max_tilt_rad):g} deg.")
    lines.append("- All laws share the same reference feed-forward, tilt compensation, thrust saturation and "
                 "conditional-integration anti-windup, and see only the nominal 69 g model (the payload is unknown).")
    return lines


def _assumption_lines() -> list[str]:
    p = VehicleParams.mambo()
    c = SimConfig()
    n1 = NoiseConfig.scaled(1.0)
    return [
        f"- Vehicle: {p.mass_kg * 1000:g} g nominal, J_zz {p.jzz_kg_m2:g} kg m²; payload at the centre of mass, "
        f"inertia +{p.payload_inertia_frac_per_kg * 0.03 * 100:g} % per 30 g, yaw bias "
        f"{p.payload_yaw_bias_nm_per_kg * 0.03:g} N m and ripple {p.payload_yaw_ripple_nm_per_kg * 0.03:g} N m at "
        f"{p.payload_yaw_ripple_hz:g} Hz per 30 g.",
        f"- Motor lag: first order, tau_m = {p.motor_tau_s * 1000:g} ms on every rotor.",
        f"- Measurement delay: {c.sensor_delay_samples} control period(s) ({c.control_rate_hz} Hz control, "
        f"{c.physics_rate_hz} Hz RK4 physics, {c.onboard_rate_hz} Hz onboard attitude/rate loop).",
        f"- Thrust limit: {p.max_thrust_n:.3f} N = {p.max_thrust_n / p.hover_thrust_n:.2f} x the 69 g hover thrust "
        f"({p.max_thrust_n / (p.hover_thrust_n * 99 / 69):.2f} x with 30 g).",
        f"- Noise: none in the matrix runs; the noisy runs use scale 1 = {n1.pos_std_m * 1000:g} mm, "
        f"{n1.vel_std_m_s:g} m/s, {math.degrees(n1.att_std_rad):g} deg, {math.degrees(n1.rate_std_rad_s):g} deg/s "
        "(standard deviations).",
        "- Setpoints: attitude + body yaw rate + thrust (the FxT yaw law's acceleration integrated to a yaw-rate "
        "command) unless the campaign was run with --setpoint torque.",
    ]


def _figure_lines(figures: list[str]) -> list[str]:
    return [f"![{name}]({name})" for name in figures]


def _paper_sections(rows: list[dict], lines: list[str]) -> None:
    idx = matrix_index(rows)
    controllers = _present(rows, "matrix", "controller")
    payloads = sorted(_present(rows, "matrix", "payload_g"))

    lines += ["## Summary: FxT vs PID by payload", "",
              "Raw step 0.5 → 1.0 m (settling to 2 %, overshoot, thrust total variation, reaching time of |s_h| ≤ "
              "eps after the step vs the bound T* for that payload), payload attach in hover (sag; the 0 g row has no "
              "event), 0.2 Hz sinusoid and paper protocol (RMS altitude error). PID tuned has no sliding surface, "
              "so no reaching time. The bound T* holds only while thrust is unsaturated; the raw step saturates it.", ""]
    header, body = matrix_table_rows(rows, SUMMARY_TABLE)
    lines += _table("summary", header, body)
    lines += ["More metrics (IAE, C² step, 0.5 Hz sinusoid, recovery to 1 cm, payload drop, yaw):", ""]
    header, body = matrix_table_rows(rows, DETAIL_TABLE)
    lines += _table("details", header, body)

    lines += ["## Where FxT wins, ties and loses", "",
              f"A cell is a win when FxT-sat is lower by more than {TIE_REL * 100:g} % and more than the metric's "
              "resolution, a loss for the reverse, a tie otherwise; the numbers are FxT-sat vs the baseline.", ""]
    for theirs in ("pid", "pid-matched", "fxt-sgn"):
        if "fxt" not in controllers or theirs not in controllers:
            continue
        header, body, counts = wtl_table(rows, "fxt", theirs)
        total = sum(counts.values())
        lines += [f"### FxT-sat vs {_label(theirs)}", "",
                  f"FxT-sat wins {counts['win']}, ties {counts['tie']} and loses {counts['loss']} of {total} "
                  f"comparisons.", ""]
        lines += _table(f"wtl-{theirs}", header, body)

    # chattering
    crow = {(r["group"], r["family"], r["controller"], r["payload_g"]): r for r in rows
            if r.get("group") in ("matrix", "noisy")}
    spec = [s for s in CHATTER_TABLE if any((s[1], s[2], c, s[3]) in crow for c in controllers)]
    if spec:
        lines += ["## Chattering", "",
                  "Thrust command total variation per second, fraction of its spectral power above 5 Hz, dominant "
                  "frequency above 2 Hz (shown only where that fraction is ≥ 5 %) and the RMS of the part above 5 Hz; "
                  "noisy runs: sensor noise scale 1 on the 0.2 Hz sinusoid.", ""]
        body = []
        for c in controllers:
            body.append([_label(c)] + [fmt(crow.get((g, f, c, p), {}).get(col), d) for _, g, f, p, col, d in spec])
        lines += _table("chattering", ["controller"] + [s[0] for s in spec], body)

    # bounds
    fx = [idx.get(("step", "fxt", p)) for p in payloads]
    if any(fx):
        lines += ["## Reaching-time bounds for the gains in use", "",
                  "Altitude channel of FxT-sat, uncertainty of the payload carried (rho_min = m0/(m0 + m_p), "
                  "d_sup = (1 - rho_min)(g + 0.5 m/s²)); T* is the exact quadrature, eq. 13 the paper's bound with "
                  "rho_min-scaled gains (E11), Polyakov (a) the two-term Lemma 1 bound.", ""]
        body = []
        for p, r in zip(payloads, fx):
            if r is None:
                continue
            body.append([fmt(p, 0), fmt(r.get("rho_min"), 3), fmt(r.get("d_sup"), 2), fmt(r.get("t_star_s"), 3),
                         fmt(r.get("eq13_s"), 2), fmt(r.get("polyakov_s"), 2), fmt(r.get("bound_condition_ok"), 0),
                         fmt(r.get("yaw_t_star_s"), 3), fmt(r.get("yaw_eq13_s"), 2)])
        lines += _table("bounds", ["payload (g)", "rho_min", "d_sup (m/s²)", "T* (s)", "eq. 13 (s)", "Polyakov (a) (s)",
                                   "rho_min k1 ≥ d_sup", "yaw T* (s)", "yaw eq. 13 (s)"], body)


def _evidence_section(rows: list[dict], lines: list[str]) -> None:
    comp = [r for r in rows if r.get("group") == "evidence" and r.get("kind") == "reaching"]
    plant = [r for r in rows if r.get("group") == "evidence" and r.get("family") == "reach-step"]
    if not comp and not plant:
        return
    lines += ["## Fixed-time evidence", ""]
    if comp:
        _evidence_comparison(comp, lines)
    if plant:
        _evidence_plant(plant, lines)


def _evidence_comparison(comp: list[dict], lines: list[str]) -> None:
    """The comparison-system runs: reaching time against |s0|, with T* and eq. 13."""
    tstar = next((r["t_star_s"] for r in comp if r.get("t_star_s") is not None), None)
    eq13 = next((r["eq13_s"] for r in comp if r.get("eq13_s") is not None), None)
    allow = next((r["allowance_s"] for r in comp if r.get("allowance_s") is not None), None)
    lines += ["Comparison system s' = rho u + d_sup sgn(s0) with the law's command sampled at 200 Hz and lagged "
              "by 20 ms, rho = rho_min and d_sup of the 30 g payload (the worst case of Theorem 1). "
              f"T* = {fmt(tstar, 3)} s, eq. 13 = {fmt(eq13, 2)} s, sampling + lag allowance Ts + tau_m = "
              f"{fmt(allow, 3)} s. Measured reaching time in s (ideal continuous, unlagged in parentheses); "
              "'*' = lag-limited: the first arrival came by overshoot and s left the layer again, so that run "
              "is outside the range where the continuous analysis applies.", ""]
    s0s = sorted({r["s0"] for r in comp})
    combos = [(sw, law) for sw in ("sgn", "sat") for law in ("fxt", "linear", "finite")
              if any(r["switching"] == sw and r["law"] == law for r in comp)]
    by = {(r["switching"], r["law"], r["s0"]): r for r in comp}
    body = []
    for s0 in s0s:
        cells = [f"{s0:.3g}"]
        for sw, law in combos:
            r = by.get((sw, law, s0))
            if r is None:
                cells.append(DASH)
            elif r.get("inside_at_start"):
                cells.append("inside")
            else:
                cells.append(f"{fmt(r.get('reach_s'), 3)} ({fmt(r.get('reach_ideal_s'), 3)})"
                             + ("*" if r.get("lag_limited") else ""))
        body.append(cells)
    lines += _table("evidence-comparison", ["s0 (m/s)"] + [f"{sw} {law}" for sw, law in combos], body)
    for sw in ("sgn", "sat"):
        ok = [r for r in comp if r["switching"] == sw and r["law"] == "fxt" and not r.get("lag_limited")
              and not r.get("inside_at_start") and r.get("reach_s") is not None]
        if not ok or tstar is None:
            continue
        worst = max(ok, key=lambda r: r["reach_s"])
        span = (min(r["s0"] for r in ok), max(r["s0"] for r in ok))
        decades = math.log10(span[1] / span[0]) if span[0] > 0 else 0.0
        within = all(r["reach_s"] <= tstar + (allow or 0.0) for r in ok)
        lagged = [r["s0"] for r in comp if r["switching"] == sw and r["law"] == "fxt" and r.get("lag_limited")]
        lin = [r for r in comp if r["switching"] == sw and r["law"] == "linear" and r.get("reach_s") is not None
               and not r.get("inside_at_start")]
        fin = [r for r in comp if r["switching"] == sw and r["law"] == "finite" and r.get("reach_s") is not None
               and not r.get("inside_at_start")]
        text = (f"- {sw}: over |s0| = {span[0]:.3g}–{span[1]:.3g} m/s ({decades:.1f} decades, lag-stable runs) the "
                f"FxT law's measured reaching time never exceeded {fmt(worst['reach_s'], 3)} s (at s0 = "
                f"{worst['s0']:.3g}), {'within' if within else 'NOT within'} T* + Ts + tau_m = "
                f"{fmt(tstar + (allow or 0.0), 3)} s.")
        if lagged:
            text += f" From s0 = {min(lagged):.3g} m/s up the sampled, lagged loop is lag-limited."
        if lin and fin:
            lmax = max(lin, key=lambda r: r["s0"])
            fmax = max(fin, key=lambda r: r["s0"])
            text += (f" Controls at s0 = {lmax['s0']:.3g}: linear-only {fmt(lmax['reach_s'], 3)} s, "
                     f"finite-time-only {fmt(fmax['reach_s'], 3)} s (they keep growing with s0).")
        lines.append(text)
    lines.append("")


def _evidence_plant(plant: list[dict], lines: list[str]) -> None:
    """The full-plant raw steps: |s0|, reaching, saturation, settling, yaw coupling."""
    lines += ["Full plant (in-process simulation, 30 g on board, raw altitude steps from a 2 m hover): |s0| is the "
              "measured sliding variable right after the step; reaching is to |s| ≤ eps for the sat laws and the "
              "first zero crossing for the literal sgn. 'saturated' = thrust hit its limit before arrival (share of "
              "the reaching phase in brackets): then arrival is set by gravity or the thrust limit, not by the FxT "
              "terms, and Theorem 1 does not apply. The error settling time (|e| ≤ 2 cm for good) is reported "
              "separately from the reaching time.", ""]
    body = []
    for r in sorted(plant, key=lambda r: (r["controller"], r.get("step_m") or 0.0)):
        sat = r.get("reach_saturated")
        s0 = abs(r["reach_s0"]) if r.get("reach_s0") is not None else None
        reach = "inside layer" if r.get("reach_s") == 0.0 else fmt(r.get("reach_s"), 3)
        body.append([_label(r["controller"]), fmt(r.get("step_m"), 3), fmt(s0, 3), reach,
                     (DASH if sat is None else ("yes" if sat else "no")) + (f" ({fmt(r.get('reach_sat_duty'), 2)})"
                                                                             if sat else ""),
                     fmt(r.get("reach_err_settle_s"), 2), fmt(r.get("yaw_max_abs_deg"), 2), r.get("outcome") or DASH,
                     fmt(r.get("t_star_s"), 3)])
    lines += _table("evidence-plant", ["controller", "step (m)", "\\|s0\\| (m/s)", "reaching (s)", "saturated",
                                       "error settle 2 cm (s)", "yaw max err (deg)", "outcome", "T* (s)"], body)
    unsat = [r for r in plant if r.get("controller") == "fxt" and r.get("reach_saturated") is False
             and r.get("reach_s") is not None and r["reach_s"] > 0]
    sat = [r for r in plant if r.get("controller") == "fxt" and r.get("reach_saturated")]
    if unsat:
        w = max(unsat, key=lambda r: r["reach_s"])
        lines.append(f"- FxT-sat, unsaturated steps: longest reaching {fmt(w['reach_s'], 3)} s (|s0| = "
                     f"{fmt(abs(w['reach_s0']), 3)} m/s) against T* = {fmt(w.get('t_star_s'), 3)} s.")
    if sat:
        lines.append(f"- FxT-sat: {len(sat)} of {len([r for r in plant if r.get('controller') == 'fxt'])} steps "
                     "saturated the thrust before arrival; those are marked hollow in the figure and are no "
                     "evidence for or against the fixed-time claim.")
    yaw = [r for r in plant if r.get("yaw_max_abs_deg") is not None]
    if yaw:
        w = max(yaw, key=lambda r: r["yaw_max_abs_deg"])
        lines.append(f"- Coupling: the large steps also move yaw, up to {fmt(w['yaw_max_abs_deg'], 2)} deg "
                     f"({_label(w['controller'])}, step {fmt(w.get('step_m'), 3)} m), although the yaw reference is "
                     "constant: while thrust saturates, yaw loses authority (see also 'raw step yaw max err').")
    lines.append("")


def _tuning_section(rows: list[dict], lines: list[str]) -> list[dict]:
    costs = tuning_costs(rows)
    if not costs:
        return costs
    lines += ["## PID tuning check (is the baseline fair?)", "",
              "Cost = mean over the runs below of ITAE(run) / ITAE(FxT-sat on the same run), so FxT-sat scores 1 by "
              "construction and a PID below 1 beats it on this cost. Altitude PID poles (l + p)^3; 'PID tuned' is "
              "p = 9. Runs: " + ", ".join(f"{f} {p:g} g" for f, p in TUNING_SCENARIOS) + ".", ""]
    body = []
    for c in costs:
        name = "FxT-sat" if c["controller"] == "fxt" else f"PID p = {c['pid_pole']:g}"
        body.append([name, fmt(c["cost"], 3)] + [fmt(c["itae"].get(k), 5) for k in TUNING_SCENARIOS]
                    + [fmt(c.get("noisy_tv_n_per_s"), 2), fmt(c.get("noisy_rms_mm"), 2)])
    lines += _table("tuning", ["law", "cost"] + [f"ITAE {f} {p:g} g (m s²)" for f, p in TUNING_SCENARIOS]
                    + ["noisy sine 30 g thrust TV (N/s)", "noisy sine 30 g RMS (mm)"], body)
    pids = [c for c in costs if c["controller"] == "pid" and math.isfinite(c["cost"])]
    if pids:
        best = min(pids, key=lambda c: c["cost"])
        tuned = next((c for c in pids if c["pid_pole"] == 9.0), None)
        text = f"- The best PID on this cost has p = {best['pid_pole']:g} (cost {fmt(best['cost'], 3)})"
        if tuned is not None:
            text += f"; the campaign's PID tuned (p = 9) scores {fmt(tuned['cost'], 3)}"
            if best["pid_pole"] != 9.0:
                text += (", so the baseline used above is not the best on this cost: where FxT-sat wins against "
                         "PID tuned, the margin over the best PID on this cost may be smaller")
                if best.get("noisy_tv_n_per_s") is not None and tuned.get("noisy_tv_n_per_s") is not None:
                    text += (f"; the price of the faster PID is noise: thrust TV on the noisy sinusoid "
                             f"{fmt(best['noisy_tv_n_per_s'], 2)} N/s against {fmt(tuned['noisy_tv_n_per_s'], 2)} N/s "
                             "(not part of the cost)")
        fx = next((c for c in costs if c["controller"] == "fxt"), None)
        text += "."
        if fx is not None and best["cost"] < fx["cost"]:
            text += f" On this cost alone, a PID (p = {best['pid_pole']:g}) beats FxT-sat."
        lines += [text, "", "The yaw PID (poles (l + 7)^3) is taken from control-spec §4 and not re-checked here.", ""]
    return costs


def robust_cell(r: dict | None, col: str, digits: int) -> str:
    """A sweep cell: the value; the outcome word if the run crashed/diverged; FAIL if undefined in
    a failed run; a dash if undefined otherwise (e.g. settling under sensor noise)."""
    if r is None:
        return DASH
    if r.get("outcome") not in (None, "ok"):
        return str(r["outcome"])
    v = r.get(col)
    if v is None:
        return "FAIL" if r.get("failed") else DASH
    return fmt(v, digits)


MC_METRICS = (("step", "alt_iae_m_s", 4, "step IAE (m s)"), ("step", "alt_overshoot_pct", 1, "step OS (%)"),
              ("payload-attach", "alt_sag_mm", 1, "attach sag (mm)"),
              ("payload-attach", "alt_iae_m_s", 4, "attach IAE (m s)"),
              ("yaw-step", "yaw_iae_rad_s", 4, "yaw-step IAE (rad s)"),
              ("step", "thrust_tv_n_per_s", 2, "step thrust TV (N/s)"))


def _robustness_sections(rows: list[dict], lines: list[str]) -> None:
    sweep = [r for r in rows if r.get("group") == "sweep"]
    mc = [r for r in rows if r.get("group") == "montecarlo"]
    controllers = list(dict.fromkeys(r["controller"] for r in sweep + mc))
    if sweep:
        lines += ["## Robustness sweeps", "",
                  "One parameter at a time around the nominal plant (the controller keeps its nominal model; it "
                  "learns only the thrust and torque scales the vehicle publishes). Runs: raw step at 0 g, 30 g "
                  "attach in hover, 0.5 rad yaw step at 0 g. 'crashed'/'diverged': the run ended so; 'FAIL': the "
                  "metric is undefined in a failed run (not settled or recovered by the end, or a mean error over "
                  "the last 2 s beyond 5 mm / 1 deg); '–': undefined in a run that converged. Settling and recovery "
                  "are measured on the measured altitude and yaw: with sensor noise their 2 % / 1 cm bands are a few "
                  "noise standard deviations wide, so those two metrics mean little in the noise sweep.", ""]
        nominal = {(r["family"], r["controller"]): r for r in sweep if r.get("sweep_param") == "nominal"}
        params = [p for p in dict.fromkeys(r["sweep_param"] for r in sweep) if p != "nominal"]
        for param in params:
            values = sorted({r["sweep_value"] for r in sweep if r["sweep_param"] == param} | {NOMINAL_PLANT[param]})
            lines += [f"### {param}: {PLANT_KEYS.get(param, 'sensor noise scale (1 = 3 mm, 0.03 m/s, 0.2 deg, 0.5 deg/s)')}", ""]
            body = []
            for v in values:
                for c in controllers:
                    cells = [fmt(v, 3) + (" (nominal)" if math.isclose(v, NOMINAL_PLANT[param]) else ""), _label(c)]
                    for _, fam, col, d in ROBUST_TABLE:
                        if math.isclose(v, NOMINAL_PLANT[param]):
                            r = nominal.get((fam, c))
                        else:
                            r = next((x for x in sweep if x["sweep_param"] == param and x["family"] == fam
                                      and x["controller"] == c and math.isclose(x["sweep_value"], v)), None)
                        cells.append(robust_cell(r, col, d))
                    body.append(cells)
            lines += _table(f"sweep-{param}", ["value", "controller"] + [h for h, *_ in ROBUST_TABLE], body)
    if mc:
        n = len({r["mc_sample"] for r in mc})
        ranges = ", ".join(f"{k} {lo:g}–{hi:g}" for k, (lo, hi) in ROBUSTNESS_RANGES.items())
        lines += ["## Monte Carlo", "",
                  f"{n} plants drawn uniformly from: {ranges} (delay uniform on the integers); the same plants and "
                  "noise seeds for every controller. Mean ± sample standard deviation over the runs that did not "
                  "fail; failure rate over all runs of that scenario (failed = crashed, diverged, or a mean error "
                  "over the last 2 s beyond 5 mm / 1 deg; settling times are not used because most draws are noisy). "
                  "Runs: " + ", ".join(f"{f} ({p:g} g)" for f, p in
                                       (("step", 0), ("payload-attach", 30), ("yaw-step", 0))) + ".", ""]
        body = []
        for c in controllers:
            for fam, col, d, label in MC_METRICS:
                runs = [r for r in mc if r["controller"] == c and r["family"] == fam]
                if not runs:
                    continue
                fails = sum(1 for r in runs if r.get("failed"))
                m, s = mean_std([r.get(col) for r in runs if not r.get("failed")])
                body.append([_label(c), label, f"{fmt(m, d)} ± {fmt(s, d)}", f"{fails}/{len(runs)}",
                             fmt(100.0 * fails / len(runs), 1)])
        lines += _table("montecarlo", ["controller", "metric", "mean ± std", "failed", "failure rate (%)"], body)
        worst = {}
        for c in controllers:
            runs = [r for r in mc if r["controller"] == c]
            worst[c] = (sum(1 for r in runs if r.get("failed")), len(runs))
        lines += ["Failure rate over all Monte Carlo runs: " + "; ".join(
            f"{_label(c)} {f}/{n} ({fmt(100.0 * f / n, 1)} %)" for c, (f, n) in worst.items()) + ".", ""]


def build_report(rows: list[dict], info: dict, figures: list[str]) -> str:
    """report.md text from the CSV rows, the run information and the figure file names."""
    lines = [f"# fxt campaign: {info.get('preset')}", "",
             f"{info.get('description', '')}", "",
             f"- Tasks: {len(rows)} ({info.get('executor')}); wall time {info.get('tasks_wall_s', 0):.1f} s for the "
             f"tasks, {info.get('figures_wall_s', 0):.1f} s for figures and report (timings, not metrics).",
             f"- Seed {info.get('seed')}; transport {info.get('transport')}; setpoints {info.get('setpoint')}.",
             "- Every number in the tables below is a cell of metrics.csv (same row, same column, rounded for "
             "display) or a count/mean/ratio of such cells.", ""]
    errors = [r for r in rows if r.get("outcome") == "error"]
    failed = [r for r in rows if r.get("failed") and r.get("outcome") != "error"]
    if errors:
        lines += [f"**{len(errors)} task(s) raised an error** (rows with outcome 'error'):", ""]
        lines += [f"- {r['task_id']}: {r.get('failure_reason')}" for r in errors[:20]] + [""]
    if failed:
        groups = {}
        for r in failed:
            groups.setdefault(r["group"], []).append(r)
        lines.append("Failed runs (crashed, diverged, or not settled/recovered): "
                     + "; ".join(f"{g}: {len(v)}" for g, v in groups.items()) + ".")
        for r in [r for r in failed if r["group"] in ("matrix", "evidence", "tuning", "noisy")][:20]:
            lines.append(f"- {r['task_id']}: {r.get('failure_reason')}")
        lines.append("")
    if any(r.get("group") == "matrix" for r in rows):
        _paper_sections(rows, lines)
    _evidence_section(rows, lines)
    _tuning_section(rows, lines)
    _robustness_sections(rows, lines)
    lines += ["## Gains", ""] + _gains_lines() + [""]
    lines += ["## Assumptions", ""] + _assumption_lines() + [""]
    lines += ["## Errata applied (control-spec §1)", "", "| # | correction | where |", "|---|---|---|"]
    lines += [f"| {e} | {what} | {where} |" for e, what, where in ERRATA_APPLIED] + [""]
    if figures:
        lines += ["## Figures", ""] + _figure_lines(figures) + [""]
    return "\n".join(lines)


__all__ = ["build_report", "compare", "columns_of", "fmt", "matrix_table_rows", "parse_cell", "read_csv",
           "tuning_costs", "write_csv", "write_json", "wtl_table", "SUMMARY_TABLE", "DETAIL_TABLE", "COMPARISONS"]

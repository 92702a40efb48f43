"""PNG figures of a campaign (matplotlib, Agg backend; offline, never on the hot path).

Every figure is drawn from the rows (and, for time histories, the logged traces) of the same
campaign; nothing is typed in. Functions return the file names they wrote (relative to ``out``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from gcs.campaign.presets import CONTROLLER_LABELS, NOMINAL_PLANT


COLORS = {"fxt": "#1f5fbf", "fxt-sgn": "#d62728", "pid": "#e08a00", "pid-matched": "#2ca02c", "fxt-sigmoid": "#9467bd"}
DPI = 110


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 10, "axes.grid": True, "grid.alpha": 0.3, "axes.titlesize": 11,
                         "legend.fontsize": 9, "figure.titlesize": 13})
    return plt


def _num(v) -> float:
    return float("nan") if v is None else float(v)


def _label(c: str) -> str:
    return CONTROLLER_LABELS.get(c, c)


def _min_span(ax, data: list[np.ndarray], span: float) -> None:
    """Keep flat signals (x = y = 0 exactly) from being scaled to 1e-16 noise."""
    vals = np.concatenate([np.asarray(d, dtype=float).ravel() for d in data if len(d)]) if data else np.zeros(1)
    vals = vals[np.isfinite(vals)]
    if vals.size == 0:
        return
    lo, hi = float(vals.min()), float(vals.max())
    if hi - lo < 1e-9:  # constant (x = y = 0 exactly): show it flat in a readable range
        mid = 0.5 * (hi + lo)
        ax.set_ylim(mid - span, mid + span)
    ax.ticklabel_format(axis="y", useOffset=False, style="plain")


def _save(fig, out: Path, name: str) -> str:
    fig.savefig(out / name, dpi=DPI, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return name


# ---- the paper's four panels -----------------------------------------------------------------------


def paper_figure(out: Path, payload_g: float, traces: dict[str, dict], setpoint: str = "attitude") -> str:
    """Position, attitude, tracking errors and control inputs of the paper protocol at one payload,
    FxT-sat and PID tuned overlaid (the paper's Figs. 4-7 / 8-11 / 12-15 in one sheet)."""
    plt = _plt()
    fig, axes = plt.subplots(4, 3, figsize=(15, 13), sharex=True)
    deg = 180.0 / math.pi
    shown = [c for c in ("fxt", "pid") if c in traces]
    ref = traces[shown[0]]
    t = ref["t_s"]
    rows = ("Position", "Attitude", "Tracking errors", "Control inputs")
    for c in shown:
        tr = traces[c]
        kw = dict(color=COLORS[c], lw=1.3, label=_label(c))
        tt = tr["t_s"]
        axes[0, 0].plot(tt, 1000 * tr["x_m"], **kw)
        axes[0, 1].plot(tt, 1000 * tr["y_m"], **kw)
        axes[0, 2].plot(tt, tr["h_m"], **kw)
        axes[1, 0].plot(tt, deg * tr["roll_rad"], **kw)
        axes[1, 1].plot(tt, deg * tr["pitch_rad"], **kw)
        axes[1, 2].plot(tt, deg * tr["yaw_rad"], **kw)
        axes[2, 0].plot(tt, 1000 * tr["e_x_m"], **kw)
        axes[2, 0].plot(tt, 1000 * tr["e_y_m"], color=COLORS[c], lw=1.0, ls=":")
        axes[2, 1].plot(tt, 1000 * tr["e_h_m"], **kw)
        axes[2, 2].plot(tt, deg * tr["e_yaw_rad"], **kw)
        axes[3, 0].plot(tt, tr["thrust_n"], **kw)
        if setpoint == "torque":
            axes[3, 1].plot(tt, 1e3 * tr["torque_roll_nm"], **kw)
            axes[3, 1].plot(tt, 1e3 * tr["torque_pitch_nm"], color=COLORS[c], lw=1.0, ls=":")
        else:
            axes[3, 1].plot(tt, deg * tr["roll_sp_rad"], **kw)
            axes[3, 1].plot(tt, deg * tr["pitch_sp_rad"], color=COLORS[c], lw=1.0, ls=":")
        axes[3, 2].plot(tt, 1e3 * tr["torque_yaw_nm"], **kw)
    rk = dict(color="k", lw=1.0, ls="--", label="reference")
    axes[0, 0].plot(t, 1000 * ref["x_ref_m"], **rk)
    axes[0, 1].plot(t, 1000 * ref["y_ref_m"], **rk)
    axes[0, 2].plot(t, ref["h_ref_m"], **rk)
    axes[1, 2].plot(t, deg * ref["yaw_ref_rad"], **rk)
    titles = [["x (mm)", "y (mm)", "altitude h (m)"],
              ["roll (deg)", "pitch (deg)", "yaw (deg)"],
              ["e_x (solid), e_y (dotted) (mm)", "e_h = h - h_ref (mm)", "e_yaw (deg)"],
              ["thrust command (N)",
               "roll (solid) / pitch (dotted) torque (mN m)" if setpoint == "torque"
               else "roll (solid) / pitch (dotted) setpoint (deg)",
               "yaw torque command J_zz0 v_yaw (mN m)"]]
    for i in range(4):
        for j in range(3):
            ax = axes[i, j]
            ax.set_title(titles[i][j])
            lines = [ln.get_ydata() for ln in ax.get_lines()]
            _min_span(ax, lines, {0: 0.5, 1: 0.5, 2: 0.5, 3: 0.05}[i] if (i, j) != (0, 2) else 0.05)
        axes[i, 0].set_ylabel(rows[i], fontsize=12, fontweight="bold")
    for j in range(3):
        axes[3, j].set_xlabel("t (s)")
    axes[0, 2].legend(loc="lower right")
    fig.suptitle(f"Paper protocol with {payload_g:g} g on board (unknown to the controller): "
                 f"FxT-sat vs PID tuned, {setpoint} setpoints")
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    return _save(fig, out, f"paper_{payload_g:g}g.png")


# ---- summary, chattering, steps -----------------------------------------------------------------


def summary_figure(out: Path, rows: list[dict], controllers: list[str], payloads: list[float]) -> str:
    plt = _plt()
    panels = [("step", "alt_settle_s", "raw step: 2 % settling time (s)", False),
              ("step", "alt_overshoot_pct", "raw step: overshoot (%)", False),
              ("sine", "alt_rms_mm", "0.2 Hz sinusoid: RMS error (mm)", False),
              ("payload-attach", "alt_sag_mm", "payload attach: sag (mm)", False),
              ("step", "thrust_tv_n_per_s", "raw step: thrust total variation (N/s, log)", True),
              ("step", "reaching_time_s", "raw step: reaching time (s); T* as black bars", False)]
    fig, axes = plt.subplots(2, 3, figsize=(15, 8.5))
    index = {(r.get("family"), r.get("controller"), r.get("payload_g")): r for r in rows if r.get("group") == "matrix"}
    width = 0.8 / max(1, len(controllers))
    x = np.arange(len(payloads))
    for ax, (fam, col, title, logy) in zip(axes.ravel(), panels):
        for k, c in enumerate(controllers):
            vals = [_num(index.get((fam, c, p), {}).get(col)) for p in payloads]
            ax.bar(x + (k - (len(controllers) - 1) / 2) * width, vals, width, color=COLORS[c], label=_label(c))
        if col == "reaching_time_s":
            tstar = [_num(index.get((fam, "fxt", p), {}).get("t_star_s")) for p in payloads]
            ax.hlines(tstar, x - 0.45, x + 0.45, colors="k", lw=2.0, label="T* (bound)")
        ax.set_xticks(x, [f"{p:g} g" for p in payloads])
        ax.set_title(title)
        if logy:
            ax.set_yscale("log")
    axes[0, 0].legend(loc="upper left")
    axes[1, 2].legend(loc="upper left", fontsize=8)
    fig.suptitle("FxT vs PID by payload (missing bar: not defined, e.g. no sag at 0 g, no surface for PID tuned)")
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    return _save(fig, out, "summary_metrics.png")


def chattering_figure(out: Path, rows: list[dict], traces: dict[str, dict], controllers: list[str],
                      window: tuple[float, float] = (3.5, 4.5)) -> str:
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(16, 5))
    ax = axes[0]
    for c in controllers:
        tr = traces.get(c)
        if tr is None:
            continue
        m = (tr["t_s"] >= window[0]) & (tr["t_s"] <= window[1])
        ax.plot(tr["t_s"][m], tr["thrust_n"][m], color=COLORS[c], lw=1.2, label=_label(c))
    ax.set_title(f"thrust command in hover, paper 30 g, t = {window[0]:g}-{window[1]:g} s")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("thrust (N)")
    ax.legend(loc="upper right")
    cases = [("matrix", "step", 0.0, "step 0 g"), ("matrix", "paper", 30.0, "paper 30 g"),
             ("noisy", "sine", 0.0, "sine 0 g noisy"), ("noisy", "sine", 30.0, "sine 30 g noisy")]
    index = {(r.get("group"), r.get("family"), r.get("controller"), r.get("payload_g")): r for r in rows}
    cases = [cs for cs in cases if any((cs[0], cs[1], c, cs[2]) in index for c in controllers)]
    x = np.arange(len(cases))
    width = 0.8 / max(1, len(controllers))
    for col, axx, title in (("thrust_tv_n_per_s", axes[1], "thrust total variation (N/s, log)"),
                            ("thrust_hf_power_frac", axes[2], "fraction of thrust power above 5 Hz")):
        for k, c in enumerate(controllers):
            vals = [_num(index.get((g, f, c, p), {}).get(col)) for g, f, p, _ in cases]
            axx.bar(x + (k - (len(controllers) - 1) / 2) * width, vals, width, color=COLORS[c], label=_label(c))
        axx.set_xticks(x, [lab for *_, lab in cases])
        axx.set_title(title)
    axes[1].set_yscale("log")
    axes[2].set_ylim(0, 1)
    fig.suptitle("Chattering: the literal sgn limit-cycles through the 20 ms motor lag; noise (scale 1) adds to all")
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    return _save(fig, out, "chattering.png")


def steps_figure(out: Path, traces: dict[tuple[str, str, float], dict], controllers: list[str],
                 payloads: list[float]) -> str:
    plt = _plt()
    shown = [p for p in (payloads[0], payloads[-1]) if any(("step", c, p) in traces for c in controllers)]
    attach = [p for p in payloads if any(("payload-attach", c, p) in traces for c in controllers)]
    ncol = len(shown) + (1 if attach else 0)
    fig, axes = plt.subplots(1, max(1, ncol), figsize=(5.3 * max(1, ncol), 4.5), squeeze=False)
    axes = axes[0]
    for ax, p in zip(axes, shown):
        ref = None
        for c in controllers:
            tr = traces.get(("step", c, p))
            if tr is None:
                continue
            ref = tr
            m = (tr["t_s"] >= 4.5) & (tr["t_s"] <= 8.0)
            ax.plot(tr["t_s"][m], tr["h_m"][m], color=COLORS[c], lw=1.3, label=_label(c))
        if ref is not None:
            m = (ref["t_s"] >= 4.5) & (ref["t_s"] <= 8.0)
            ax.plot(ref["t_s"][m], ref["h_ref_m"][m], "k--", lw=1.0, label="reference")
            ax.axhspan(0.99, 1.01, color="0.85", zorder=0, label="2 % band")
        ax.set_title(f"raw step 0.5 -> 1.0 m, {p:g} g")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("h (m)")
        ax.legend(loc="lower right")
    if attach:
        ax = axes[-1]
        p = attach[-1]
        for c in controllers:
            tr = traces.get(("payload-attach", c, p))
            if tr is None:
                continue
            m = (tr["t_s"] >= 4.5) & (tr["t_s"] <= 7.5)
            ax.plot(tr["t_s"][m], 1000 * tr["e_h_m"][m], color=COLORS[c], lw=1.3, label=_label(c))
        ax.axhspan(-10, 10, color="0.9", zorder=0, label="1 cm recovery band")
        ax.set_title(f"+{p:g} g attached at t = 5 s in hover")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("e_h (mm)")
        ax.legend(loc="lower right")
    fig.tight_layout()
    return _save(fig, out, "steps.png")


# ---- fixed-time evidence ------------------------------------------------------------------------

LAW_STYLE = {"fxt": ("#1f5fbf", "o", "FxT (all terms)"), "linear": ("#7f7f7f", "s", "linear only (k1 phi + k4 s)"),
             "finite": ("#9467bd", "^", "finite-time only (k1 phi + k3 |s|^gamma)")}


def evidence_figure(out: Path, rows: list[dict]) -> str:
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(17, 5.6))
    comp = [r for r in rows if r.get("group") == "evidence" and r.get("kind") == "reaching"]
    tstar = next((r["t_star_s"] for r in comp if r.get("t_star_s") is not None), None)
    eq13 = next((r["eq13_s"] for r in comp if r.get("eq13_s") is not None), None)
    allowance = next((r["allowance_s"] for r in comp if r.get("allowance_s") is not None), 0.025)
    for ax, sw in zip(axes[:2], ("sgn", "sat")):
        for law, (color, marker, label) in LAW_STYLE.items():
            pts = sorted((r for r in comp if r["switching"] == sw and r["law"] == law and not r.get("inside_at_start")),
                         key=lambda r: r["s0"])
            if not pts:
                continue
            s0 = np.array([r["s0"] for r in pts])
            meas = np.array([_num(r.get("reach_s")) for r in pts])
            ideal = np.array([_num(r.get("reach_ideal_s")) for r in pts])
            lagl = np.array([bool(r.get("lag_limited")) for r in pts])
            ax.plot(s0, ideal, color=color, lw=1.0, ls="--")
            ax.plot(s0[~lagl], meas[~lagl], color=color, marker=marker, lw=1.5, label=label)
            if lagl.any():
                ax.plot(s0[lagl], meas[lagl], color=color, marker="x", ls="none", ms=9, mew=2)
        if tstar is not None:
            ax.axhline(tstar, color="k", lw=1.5, label=f"T* = {tstar:.3f} s (quadrature)")
            ax.axhline(tstar + allowance, color="k", lw=1.0, ls=":", label=f"T* + Ts + tau_m = {tstar + allowance:.3f} s")
        if eq13 is not None:
            ax.axhline(eq13, color="#8c564b", lw=1.5, ls="-.", label=f"eq. 13 = {eq13:.2f} s")
        ax.plot([], [], "kx", ms=9, mew=2, label="lag-limited (leaves the layer again)")
        ax.plot([], [], "k--", lw=1.0, label="continuous, unlagged (dashed)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("|s0| (m/s)")
        ax.set_ylabel("reaching time (s)")
        target = "s crosses 0" if sw == "sgn" else "|s| <= eps = 0.3125 m/s"
        ax.set_title(f"comparison system, {sw}: 200 Hz ZOH, 20 ms lag, 30 g worst case\nreached: {target}")
        ax.legend(loc="upper left", fontsize=7.5)
    ax = axes[2]
    plant = [r for r in rows if r.get("group") == "evidence" and r.get("family") == "reach-step"
             and r.get("reach_s") is not None and r.get("reach_s0") is not None]
    for c in ("fxt", "fxt-sgn", "pid-matched"):
        pts = sorted((r for r in plant if r["controller"] == c and r["reach_s"] > 0), key=lambda r: abs(r["reach_s0"]))
        if not pts:
            continue
        s0 = np.array([abs(r["reach_s0"]) for r in pts])
        t = np.array([r["reach_s"] for r in pts])
        sat = np.array([bool(r.get("reach_saturated")) for r in pts])
        ax.plot(s0[~sat], t[~sat], "o", color=COLORS[c], ms=7, label=f"{_label(c)}, unsaturated")
        ax.plot(s0[sat], t[sat], "o", color=COLORS[c], mfc="none", ms=8, mew=1.6, label=f"{_label(c)}, thrust saturated")
    tstar_plant = next((r["t_star_s"] for r in plant if r.get("controller") == "fxt" and r.get("t_star_s")), None)
    if tstar_plant is not None:
        ax.axhline(tstar_plant, color="k", lw=1.5, label=f"T* = {tstar_plant:.3f} s")
        ax.axhline(tstar_plant + allowance + 0.005, color="k", lw=1.0, ls=":", label="T* + tau_m + 2 Ts")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("|s0| (m/s) after a raw altitude step")
    ax.set_ylabel("reaching time (s)")
    ax.set_title("full plant (in-process sim), 30 g, raw steps\nsat laws: |s| <= eps; sgn: zero crossing")
    ax.legend(loc="upper left", fontsize=7.5)
    fig.suptitle("Fixed-time evidence: reaching time against |s0| (control-spec §5.6)")
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    return _save(fig, out, "fixed_time_evidence.png")


def tuning_figure(out: Path, table: list[dict]) -> str:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    pid = [r for r in table if r["controller"] == "pid"]
    fxt = [r for r in table if r["controller"] == "fxt"]
    ax.plot([r["pid_pole"] for r in pid], [r["cost"] for r in pid], "o-", color=COLORS["pid"],
            label="PID, poles (l + p)^3")
    if fxt:
        ax.axhline(fxt[0]["cost"], color=COLORS["fxt"], lw=1.5, label="FxT-sat (= 1 by construction)")
    ax.axvline(9.0, color="0.5", ls=":", label="PID tuned: p = 9 (control-spec §4)")
    ax.set_xlabel("PID pole p (rad/s)")
    ax.set_ylabel("cost: mean ITAE relative to FxT-sat")
    ax.set_title("PID tuning check on the campaign's cost")
    ax.legend()
    fig.tight_layout()
    return _save(fig, out, "tuning.png")


# ---- robustness ----------------------------------------------------------------------------------

ROBUST_METRICS = (("step", "alt_settle_s", "step settle (s)"), ("payload-attach", "alt_sag_mm", "attach sag (mm)"),
                  ("yaw-step", "yaw_settle_s", "yaw-step settle (s)"), ("step", "thrust_tv_n_per_s", "step thrust TV (N/s)"))


def robustness_figure(out: Path, rows: list[dict], controllers: list[str]) -> str | None:
    sweep = [r for r in rows if r.get("group") == "sweep"]
    params = [p for p in dict.fromkeys(r["sweep_param"] for r in sweep) if p != "nominal"]
    if not params:
        return None
    plt = _plt()
    nominal = {(r["family"], r["controller"]): r for r in sweep if r["sweep_param"] == "nominal"}

    fig, axes = plt.subplots(len(params), len(ROBUST_METRICS), figsize=(4.2 * len(ROBUST_METRICS), 2.8 * len(params)),
                             squeeze=False)
    for i, param in enumerate(params):
        for j, (fam, col, title) in enumerate(ROBUST_METRICS):
            ax = axes[i, j]
            for c in controllers:
                pts = [r for r in sweep if r["sweep_param"] == param and r["family"] == fam and r["controller"] == c]
                if (fam, c) in nominal:
                    nr = dict(nominal[(fam, c)])
                    nr["sweep_value"] = NOMINAL_PLANT[param]
                    pts.append(nr)
                pts.sort(key=lambda r: r["sweep_value"])
                xs = [r["sweep_value"] for r in pts]
                ys = [float("nan") if r.get("failed") else _num(r.get(col)) for r in pts]
                ax.plot(xs, ys, "o-", color=COLORS[c], label=_label(c), ms=4)
                fx = [r["sweep_value"] for r in pts if r.get("failed")]
                if fx:
                    ax.plot(fx, [0.0] * len(fx), "x", color=COLORS[c], ms=9, mew=2)
            ax.set_title(title, fontsize=9)
            ax.set_xlabel(param, fontsize=9)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Robustness sweeps, one parameter at a time (x on the axis: failed run; no point: metric undefined)")
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    return _save(fig, out, "robustness_sweeps.png")


MC_FIGURE_METRICS = (("step", "alt_iae_m_s", "step IAE (m s)"), ("payload-attach", "alt_sag_mm", "attach sag (mm)"),
                     ("yaw-step", "yaw_iae_rad_s", "yaw-step IAE (rad s)"))


def monte_carlo_figure(out: Path, rows: list[dict], controllers: list[str]) -> str | None:
    mc = [r for r in rows if r.get("group") == "montecarlo"]
    if not mc:
        return None
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    for ax, (fam, col, title) in zip(axes, MC_FIGURE_METRICS):
        data = [[r[col] for r in mc if r["family"] == fam and r["controller"] == c and not r.get("failed")
                 and r.get(col) is not None] for c in controllers]
        bp = ax.boxplot(data, patch_artist=True)
        ax.set_xticks(range(1, len(controllers) + 1), [_label(c) for c in controllers], fontsize=8)
        for patch, c in zip(bp["boxes"], controllers):
            patch.set_facecolor(COLORS[c])
            patch.set_alpha(0.6)
        ax.set_title(f"{title} (successful runs)")
    fig.suptitle(f"Monte Carlo over the robustness ranges ({len({r['mc_sample'] for r in mc})} plants)")
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    return _save(fig, out, "montecarlo.png")

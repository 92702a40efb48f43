"""The dashboard's panels. Each takes an :class:`~gcs.flight.board.EngineSnapshot` (or the decimated
history) in ``show(...)`` and repaints only when its text changed. Colours are theme variables
($text-accent, $text-primary, $text-success, ...) so dark and light themes both read well.

Units on screen: m, degrees, N, g; the engine's values are SI and radians (DESIGN.md: degrees only
on screen).
"""

from __future__ import annotations

import collections
import math
import time

from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical, VerticalScroll
from textual.widgets import Button, DataTable, Input, Static

from gcs.flight.board import EngineEvent, EngineSnapshot

DEG = 180.0 / math.pi
DASH = "—"


def fmt(v: float | None, spec: str = ".3f", scale: float = 1.0) -> str:
    """A number for the screen, or a dash when it is unknown (None/NaN)."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return DASH
    return format(v * scale, spec)


class ChangeStatic(Static):
    """A Static that skips repaints when the new content equals the shown one."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._shown: str | None = None

    def set(self, markup: str) -> None:
        if markup != self._shown:
            self._shown = markup
            self.update(markup)


class StatusBar(ChangeStatic):
    """One line: link status, phase, scenario clock, controller, payload, recording."""

    def show(self, s: EngineSnapshot) -> None:
        if s.status != "connected":
            color = "$text-error" if s.status == "error" else "$text-warning"
            self.set(f"[b {color}]{s.status}[/] {s.detail}")
            return
        phase = s.phase.upper()
        pcol = "$text-success" if s.controlling else "$text-warning" if s.phase in ("prestream", "landing") else "$text-muted"
        parts = [f"[b {pcol}]{phase}[/]"]
        if s.scenario:
            parts.append(f"[b]{s.scenario}[/] t={fmt(s.scenario_t_s, '.1f')}/{fmt(s.scenario_duration_s, '.0f')} s")
        parts.append(f"ctrl [b]{s.controller}[/]")
        pay = fmt(s.payload_confirmed_g, 'g') + " g" if s.payload_confirmed_g is not None else "payload n/a"
        parts.append(pay)
        if s.recording:
            parts.append("[b $text-error]● REC[/]")
        if s.lockstep:
            parts.append("[$text-muted]lockstep[/]")
        self.set("  ".join(parts))


class TrackingTable(DataTable):
    """References against measured values and the errors (e = measured - reference)."""

    ROWS = (("h", "h  m", 1.0, ".3f"), ("yaw", "ψ  °", DEG, ".2f"), ("x", "x  m", 1.0, ".3f"),
            ("y", "y  m", 1.0, ".3f"))

    def __init__(self, **kwargs) -> None:
        super().__init__(cursor_type="none", zebra_stripes=False, show_cursor=False, **kwargs)
        self.can_focus = False

    def on_mount(self) -> None:
        self.add_column("", key="axis", width=5)
        for key, label in (("ref", "ref"), ("meas", "meas"), ("err", "err")):
            self.add_column(label, key=key, width=9)
        for key, label, _, _ in self.ROWS:
            self.add_row(label, DASH, DASH, DASH, key=key)
        self._cells: dict[tuple[str, str], str] = {}

    def show(self, s: EngineSnapshot) -> None:
        values = {
            "h": (s.h_ref_m, s.h_m, s.e_h_m),
            "yaw": (s.yaw_ref_rad, s.yaw_rad, s.e_yaw_rad),
            "x": (s.x_ref_m, s.x_m, s.e_x_m),
            "y": (s.y_ref_m, s.y_m, s.e_y_m),
        }
        for key, _, scale, spec in self.ROWS:
            for col, v in zip(("ref", "meas", "err"), values[key]):
                text = fmt(v, "+" + spec if col == "err" else spec, scale)
                if self._cells.get((key, col)) != text:
                    self._cells[(key, col)] = text
                    self.update_cell(key, col, text)


# Braille dot bits of a 2x4 cell: [column][row].
_BRAILLE = ((0x01, 0x02, 0x04, 0x40), (0x08, 0x10, 0x20, 0x80))


class TracePlot(ChangeStatic):
    """A light line plot of a measured series against its reference over a sliding window, drawn in
    braille dots (2 x 4 per character cell); optional dotted guide lines (e.g. +-eps).

    Each dot column spans window / (2 x width) seconds; the measured trace covers the min..max of
    the samples in it (joined to the previous column), so oscillations stay visible when decimated.
    """

    LABEL_W = 7

    def __init__(self, title: str, *, scale: float = 1.0, spec: str = ".2f", min_span: float = 0.1,
                 window_s: float = 30.0, **kwargs) -> None:
        super().__init__("", **kwargs)
        self.border_title = title
        self.scale = scale
        self.spec = spec
        self.min_span = min_span
        self.window_s = window_s

    def plot(self, t: list[float], meas: list[float], ref: list[float] | None = None,
             guides: tuple[float, ...] = ()) -> None:
        w = max(self.content_size.width - self.LABEL_W, 4)
        h = max(self.content_size.height, 1)
        self.set(render_plot(t, meas, ref, guides, w, h, self.window_s, self.scale, self.spec, self.min_span))


def _finite(v: float) -> bool:
    return v == v and v not in (math.inf, -math.inf)


def _bin_columns(t, meas, ref, guides, dw: int, window_s: float, scale: float):
    """Per braille dot column: the (min, max) of the measurement and the last reference inside the
    window, the scaled guides, and the value range they span (lo, hi)."""
    t_start = t[-1] - window_s
    cols_meas: list[tuple[float, float] | None] = [None] * dw
    cols_ref: list[float | None] = [None] * dw
    lo, hi = math.inf, -math.inf
    k = (dw - 1) / window_s
    for i in range(len(t)):
        ti = t[i]
        if ti < t_start:
            continue
        c = int((ti - t_start) * k)
        v = meas[i] * scale
        if _finite(v):
            cur = cols_meas[c]
            cols_meas[c] = (v, v) if cur is None else (min(cur[0], v), max(cur[1], v))
            lo, hi = min(lo, v), max(hi, v)
        if ref is not None:
            r = ref[i] * scale
            if _finite(r):
                cols_ref[c] = r
                lo, hi = min(lo, r), max(hi, r)
    gvals = [g * scale for g in guides if _finite(g)]
    for g in gvals:
        lo, hi = min(lo, g), max(hi, g)
    return cols_meas, cols_ref, gvals, lo, hi


def _markup_rows(layers, width: int, height: int, labels: dict, spec: str, label_w: int) -> list[str]:
    """The plot's text lines: a value label, then runs of braille cells styled by their top layer
    (measurement over reference over guide)."""
    styles = ("$text-accent", "$text-primary", "$text-muted")
    lines = []
    for r in range(height):
        lab = labels.get(r)
        text = [f"[$text-muted]{format(lab, spec):>{label_w - 1}}[/] " if lab is not None else " " * label_w]
        run_style, run = None, []
        base = r * width
        for c in range(width):
            m, f, g = layers[0][base + c], layers[1][base + c], layers[2][base + c]
            bits = m | f | g
            style = styles[0] if m else styles[1] if f else styles[2] if g else None
            ch = chr(0x2800 + bits) if bits else " "
            if style != run_style:
                if run:
                    text.append(f"[{run_style}]{''.join(run)}[/]" if run_style else "".join(run))
                run_style, run = style, []
            run.append(ch)
        if run:
            text.append(f"[{run_style}]{''.join(run)}[/]" if run_style else "".join(run))
        lines.append("".join(text))
    return lines


def render_plot(t: list[float], meas: list[float], ref: list[float] | None, guides: tuple[float, ...],
                width: int, height: int, window_s: float, scale: float = 1.0, spec: str = ".2f",
                min_span: float = 0.1) -> str:
    """The plot as Textual markup: ``height`` lines of a ``TracePlot.LABEL_W``-wide value label
    and ``width`` braille cells (pure function: testable without a terminal)."""
    label_w = TracePlot.LABEL_W
    if not t:
        return "\n".join([" " * label_w + "[$text-muted]no data yet[/]"] + [""] * (height - 1))
    dw, dh = 2 * width, 4 * height
    cols_meas, cols_ref, gvals, lo, hi = _bin_columns(t, meas, ref, guides, dw, window_s, scale)
    if not _finite(lo) or not _finite(hi):
        return "\n".join([" " * label_w + "[$text-muted]no data[/]"] + [""] * (height - 1))
    span = hi - lo
    if span < min_span:
        mid = 0.5 * (hi + lo)
        span = min_span
        lo, hi = mid - 0.5 * span, mid + 0.5 * span
    pad = 0.08 * span
    lo, hi = lo - pad, hi + pad
    ky = (dh - 1) / (hi - lo)

    def row(v: float) -> int:
        return min(dh - 1, max(0, int(round((hi - v) * ky))))

    # Layers of dot bits per cell: 0 meas, 1 ref, 2 guide.
    layers = [[0] * (width * height) for _ in range(3)]

    def dot(layer: list[int], x: int, y: int) -> None:
        layer[(y >> 2) * width + (x >> 1)] |= _BRAILLE[x & 1][y & 3]

    def trace(layer: list[int], spans) -> None:
        prev: int | None = None
        for x, sp in enumerate(spans):
            if sp is None:
                prev = None
                continue
            a, b = row(sp[1]), row(sp[0])  # top row (larger value), bottom row
            if prev is not None:
                a, b = min(a, prev), max(b, prev)
            for y in range(a, b + 1):
                dot(layer, x, y)
            prev = row(0.5 * (sp[0] + sp[1]))

    for g in gvals:
        y = row(g)
        for x in range(0, dw, 3):
            dot(layers[2], x, y)
    trace(layers[1], [None if r is None else (r, r) for r in cols_ref])
    trace(layers[0], cols_meas)
    labels = {0: hi - pad, height - 1: lo + pad}
    if height >= 5:
        labels[height // 2] = 0.5 * (hi + lo)
    lines = _markup_rows(layers, width, height, labels, spec, label_w)
    return "\n".join(lines)


def gauge(s: float, eps: float, width: int) -> str:
    """A horizontal gauge of s over [-3 eps, 3 eps] with the boundary layer [-eps, eps] marked."""
    if not _finite(eps) or eps <= 0:
        eps = 1.0 if not _finite(s) else max(abs(s), 1e-6)
        layer = False
    else:
        layer = True
    width = max(width, 9)
    half = (width - 1) // 2
    cells = ["─"] * width
    k = half / (3.0 * eps)
    if layer:
        cells[half - int(round(eps * k))] = "├"
        cells[half + int(round(eps * k))] = "┤"
    cells[half] = "┼"
    if _finite(s):
        x = half + int(round(s * k))
        inside = abs(s) <= eps
        mark = "●" if 0 <= x < width else ("◀" if x < 0 else "▶")
        x = min(max(x, 0), width - 1)
        col = "$text-success" if inside or not layer else "$text-warning"
        left, right = "".join(cells[:x]), "".join(cells[x + 1:])
        return f"[$text-muted]{left}[/][b {col}]{mark}[/][$text-muted]{right}[/]"
    return f"[$text-muted]{''.join(cells)}[/]"


class SlidingPanel(ChangeStatic):
    """s_z and s_psi against their boundary layers +-eps (sat / sigmoid laws)."""

    def show(self, s: EngineSnapshot) -> None:
        gw = max(self.content_size.width - 24, 9)
        lines = []
        for name, v, eps, unit in (("s_z", s.s_h, s.eps_h, "m/s"), ("s_ψ", s.s_yaw, s.eps_yaw, "rad/s")):
            inside = _finite(v) and _finite(eps) and abs(v) <= eps
            tag = "" if not _finite(v) else ("[$text-success]in[/] " if inside else
                                              "[$text-warning]out[/]" if _finite(eps) else "   ")
            eps_txt = f"±{fmt(eps, '.3g')}" if _finite(eps) else "no layer"
            lines.append(f"{name} {fmt(v, '+.3f'):>7} {gauge(v, eps, gw)} {tag} [$text-muted]{eps_txt}[/]")
        self.set("\n".join(lines))


class CommandsPanel(ChangeStatic):
    """Thrust (N and normalised), yaw rate or torques, roll/pitch setpoints."""

    def show(self, s: EngineSnapshot) -> None:
        sat = " [b $text-warning]SAT[/]" if s.thrust_saturated else ""
        l1 = f"T {fmt(s.thrust_n, '.3f')} N  {fmt(s.thrust_norm, '.3f')} of {fmt(s.max_thrust_n, '.2f')} N{sat}"
        if s.setpoint_mode == "torque":
            l2 = (f"τ {fmt(s.torque_roll_nm, '+.4f', 1e3)} {fmt(s.torque_pitch_nm, '+.4f', 1e3)} "
                  f"{fmt(s.torque_yaw_nm, '+.4f', 1e3)} mN·m")
        else:
            ysat = " [b $text-warning]SAT[/]" if s.yaw_saturated else ""
            l2 = f"r_cmd {fmt(s.yaw_rate_sp_rad_s, '+.1f', DEG)} °/s{ysat}"
        l3 = f"φ_sp {fmt(s.roll_sp_rad, '+.2f', DEG)}°  θ_sp {fmt(s.pitch_sp_rad, '+.2f', DEG)}°"
        self.set("\n".join((l1, l2, l3)))


_GAIN_NAMES = {"alpha": "α", "gamma": "γ", "epsilon": "ε"}


def _gain_line(pairs: tuple) -> str:
    out = []
    for name, v in pairs:
        if name in ("switching", "integral_limit", "output_min", "output_max", "derivative_filter_hz"):
            continue
        out.append(f"{_GAIN_NAMES.get(name, name)} {v:g}" if isinstance(v, (int, float)) else f"{name} {v}")
    return " ".join(out)


class ControllerPanel(ChangeStatic):
    """The law in use, its gains, and T* (quadrature) beside eq. 13 for those gains."""

    def show(self, s: EngineSnapshot) -> None:
        lines = []
        b = s.bounds or {}
        kind = s.controller or "?"
        fixed = kind.startswith("fxt") or kind == "pid-matched"
        lines.append(f"[b]{kind}[/]  [$text-muted]{s.setpoint_mode} setpoints[/]")
        if b.get("t_star_s") is not None:
            ok = b.get("condition_ok")
            okt = "[$text-success]ρk1≥d ✓[/]" if ok else "[$text-error]ρk1<d ✗[/]"
            y = b.get("yaw", {}) or {}
            lines.append(f"z: T* {fmt(b.get('t_star_s'), '.2f')} s  eq.13 {fmt(b.get('eq13_s'), '.2f')} s {okt}")
            lines.append(f"ψ: T* {fmt(y.get('t_star_s'), '.2f')} s  eq.13 {fmt(y.get('eq13_s'), '.2f')} s")
        elif b:
            lines.append(f"[$text-muted]{b.get('note') or b.get('message') or 'no bound'}[/]")
        elif fixed:
            lines.append("[$text-muted]T*: computing…[/]")
        for channel, pairs in s.gains:
            lines.append(f"[$text-muted]{'z' if channel == 'altitude' else 'ψ'}:[/] {_gain_line(pairs)}")
        jump = s.switch_thrust_jump_n
        if _finite(jump):
            lines.append(f"[$text-muted]last switch: ΔT {jump * 1e3:+.2f} mN[/]")
        self.set("\n".join(lines))


class LinkPanel(ChangeStatic):
    """Link and vehicle state."""

    def show(self, s: EngineSnapshot) -> None:
        if s.connected:
            link = "[b $text-success]LINK[/]"
        elif s.status == "connected":
            link = "[b $text-error]LINK LOST[/]"
        else:
            link = f"[b $text-warning]{s.status.upper()}[/]"
        hb = fmt(s.heartbeat_age_s, ".1f") + " s" if _finite(s.heartbeat_age_s) else DASH
        sign = "[$text-success]signed[/]" if s.signing else "[$text-muted]unsigned[/]"
        armed = "[b $text-error]ARMED[/]" if s.armed else "[$text-success]disarmed[/]"
        l1 = f"{link} hb {hb}  {sign}"
        l2 = f"{armed} [b]{s.mode}[/] {s.landed_state}"
        l3 = f"rx {s.rx_rate_hz:.0f}/s tx {s.tx_rate_hz:.0f}/s loss {s.loss_pct:.1f}%"
        extra = [f"bad {s.bad_frames}"]
        if s.signing_rejected or s.unsigned_rejected:
            extra.append(f"sig-rej {s.signing_rejected + s.unsigned_rejected}")
        if s.refused_setpoints:
            extra.append(f"refused {s.refused_setpoints}")
        extra.append(f"loop {s.loop_rate_hz:.0f} Hz")
        if s.loop_missed:
            extra.append(f"missed {s.loop_missed}")
        l4 = " ".join(extra)
        self.set("\n".join((l1, l2, l3, l4)))


class PayloadPanel(Vertical):
    """The payload read back from the vehicle, an input in grams, presets and a drop (with --sim)."""

    PRESETS = (0, 10, 20, 30)

    def __init__(self, *, presets: bool, **kwargs) -> None:
        super().__init__(**kwargs)
        self.presets = presets

    def compose(self) -> ComposeResult:
        yield ChangeStatic(DASH, id="payload-value")
        with Horizontal(id="payload-row"):
            yield Input(placeholder="grams", id="payload-input", compact=True, max_length=16)
            if self.presets:
                for g in self.PRESETS:
                    yield Button(f"{g}", id=f"preset-{g}", compact=True, classes="preset")
                yield Button("drop", id="preset-drop", compact=True, variant="warning", classes="preset")
        yield ChangeStatic("", id="payload-message")

    def show(self, s: EngineSnapshot) -> None:
        value = self.query_one("#payload-value", ChangeStatic)
        if s.payload_supported is False:
            value.set("[$text-muted]vehicle has no SIM_PAYLOAD_G: payload is physical[/]")
            return
        conf = s.payload_confirmed_g
        pend = s.payload_pending_g
        # Only the vehicle's PARAM_VALUE echo is shown as on board (✓ = confirmed by the vehicle).
        txt = f"on board [b]{fmt(conf, 'g')} g[/] [$text-success]✓[/]" if conf is not None else "on board ?"
        if pend is not None:
            txt += f" [$text-warning]setting {pend:g} g…[/]"
        else:
            txt += f" [$text-muted](max {s.max_payload_g:g} g)[/]"
        value.set(txt)

    def message(self, text: str, ok: bool) -> None:
        col = "$text-success" if ok else "$text-error"
        self.query_one("#payload-message", ChangeStatic).set(f"[{col}]{_escape(text)}[/]")


def _escape(text: str) -> str:
    return text.replace("[", r"\[")


class EventLog(VerticalScroll):
    """STATUSTEXT and engine events, newest last (wrapped, theme colours, last 200 kept)."""

    MAX_LINES = 200

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.can_focus = False
        self._lines: collections.deque[str] = collections.deque(maxlen=self.MAX_LINES)
        self._dirty = False

    def compose(self) -> ComposeResult:
        yield ChangeStatic("", id="events-text")

    def add(self, ev: EngineEvent) -> None:
        col = {"error": "$text-error", "warning": "$text-warning"}.get(ev.level, "$text")
        stamp = time.strftime("%H:%M:%S", time.localtime(ev.t_wall))
        self._lines.append(f"[$text-muted]{stamp}[/] [{col}]{_escape(ev.text)}[/]")
        self._dirty = True

    def note(self, text: str, level: str = "info") -> None:
        self.add(EngineEvent(time.time(), level, text))
        self.flush()

    def flush(self) -> None:
        """Show what was added (once per poll, not once per line)."""
        if not self._dirty:
            return
        self._dirty = False
        self.query_one("#events-text", ChangeStatic).set("\n".join(self._lines))
        self.call_after_refresh(self.scroll_end, animate=False)

    @property
    def lines(self) -> list[str]:
        return list(self._lines)

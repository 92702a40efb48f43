"""Composable per-axis references: value, first and second derivative, as plain floats.

An axis reference is ``initial`` plus a sum of segments. Each segment adds a (pos, vel, acc)
contribution that is exactly zero before its start, so segments compose by addition and a
reference built from them is as smooth as its least smooth segment:

- ``QuinticStep`` and ``Waypoints``: C^2 (the 10-15-6 quintic has zero velocity and acceleration
  at both ends), the profile the paper's C^2 references need (control-spec §4(c), "q").
- ``Step``: a raw step (position jumps; its derivatives are impulses and are reported as 0).
- ``Ramp``: C^0 (velocity jumps at both ends, acceleration reported as 0).
- ``Sine``: smooth on [t0, t1]; after t1 it holds its value at t1 with zero velocity, so position
  stays continuous but velocity jumps at t0 (unless cos(phase) = 0) and at t1.

Units are those of the axis (m for x, y, h; rad for yaw). Yaw references are not wrapped: the
controller wraps the error (types.wrap_angle). ``sample`` runs at 200 Hz on the hot path, so it
uses plain floats and ``math`` only.

``from_spec`` builds an axis from plain data (scenario JSON files); its "to" values are absolute
targets, converted to deltas from the level reached after the preceding segments (in list order).
"""

from __future__ import annotations

import bisect
import itertools
import math
from dataclasses import dataclass, field
from typing import Any, Union

import numpy as np

from controllers.types import AxisRef, Reference

_ZERO3 = (0.0, 0.0, 0.0)
# AxisRef(p, v, a) runs the NamedTuple's Python-level __new__, which is tuple.__new__(AxisRef,
# (p, v, a)); calling that directly builds the same object in half the time (200 Hz hot path).
_tuple_new = tuple.__new__
_chain = itertools.chain.from_iterable


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _finite(name: str, v: Any) -> None:
    if not (_is_number(v) and math.isfinite(v)):
        raise ValueError(f"{name} must be a finite number, got {v!r}")


def _time(name: str, v: Any) -> None:
    if not (_is_number(v) and math.isfinite(v) and v >= 0):
        raise ValueError(f"{name} must be a finite time >= 0 s, got {v!r}")


def _interval(cls: str, t0: Any, t1: Any) -> None:
    _time(f"{cls}.t0_s", t0)
    _time(f"{cls}.t1_s", t1)
    if not t1 > t0:
        raise ValueError(f"{cls}.t1_s must be > t0_s, got t0_s={t0!r}, t1_s={t1!r}")


def _quintic(t: float, t0: float, t1: float, delta: float) -> tuple[float, float, float]:
    """10-15-6 quintic from 0 to ``delta`` over [t0, t1]: C^2, zero vel/acc at both ends."""
    if t <= t0:
        return _ZERO3
    if t >= t1:
        return (delta, 0.0, 0.0)
    d = t1 - t0
    u = (t - t0) / d
    u2 = u * u
    return (
        delta * u2 * u * (10.0 + u * (-15.0 + 6.0 * u)),
        delta / d * 30.0 * u2 * (1.0 + u * (-2.0 + u)),
        delta / (d * d) * 60.0 * u * (1.0 + u * (-3.0 + 2.0 * u)),
    )


@dataclass(frozen=True, slots=True)
class Step:
    """Raw step of ``delta`` at ``t_s`` (s). Velocity and acceleration are reported as 0."""

    t_s: float
    delta: float

    def __post_init__(self) -> None:
        _time("Step.t_s", self.t_s)
        _finite("Step.delta", self.delta)

    def eval(self, t: float) -> tuple[float, float, float]:
        return (self.delta, 0.0, 0.0) if t >= self.t_s else _ZERO3

    def final(self) -> float:
        """Contribution once the segment is over."""
        return self.delta


@dataclass(frozen=True, slots=True)
class QuinticStep:
    """C^2 move of ``delta`` over [t0_s, t1_s] with the 10-15-6 quintic profile."""

    t0_s: float
    t1_s: float
    delta: float

    def __post_init__(self) -> None:
        _interval("QuinticStep", self.t0_s, self.t1_s)
        _finite("QuinticStep.delta", self.delta)

    def eval(self, t: float) -> tuple[float, float, float]:
        # the two constant ends without the call (_quintic returns the same there)
        if t <= self.t0_s:
            return _ZERO3
        if t >= self.t1_s:
            return (self.delta, 0.0, 0.0)
        return _quintic(t, self.t0_s, self.t1_s, self.delta)

    def final(self) -> float:
        return self.delta


@dataclass(frozen=True, slots=True)
class Ramp:
    """Linear move of ``delta`` over [t0_s, t1_s] (C^0: velocity delta/(t1-t0) inside, 0 outside)."""

    t0_s: float
    t1_s: float
    delta: float

    def __post_init__(self) -> None:
        _interval("Ramp", self.t0_s, self.t1_s)
        _finite("Ramp.delta", self.delta)

    def eval(self, t: float) -> tuple[float, float, float]:
        if t <= self.t0_s:
            return _ZERO3
        if t >= self.t1_s:
            return (self.delta, 0.0, 0.0)
        rate = self.delta / (self.t1_s - self.t0_s)
        return (rate * (t - self.t0_s), rate, 0.0)

    def final(self) -> float:
        return self.delta


@dataclass(frozen=True, slots=True)
class Sine:
    """``amplitude * w(t) * sin(2 pi freq_hz (t - t0_s) + phase_rad)`` on [t0_s, t1_s].

    Zero before t0_s. With ``taper_s = 0`` (w = 1) it holds its value at t1_s afterwards, so the
    position stays continuous but the velocity jumps at t0_s and t1_s (and the position at t0_s
    when sin(phase_rad) != 0). With ``taper_s > 0`` the envelope w rises 0 -> 1 over the first
    taper_s and falls back to 0 over the last (quintic 10-15-6 profiles): the reference is C^2
    throughout, as the control law's proof assumes (bounded r', r''), and it ends where it began.
    """

    t0_s: float
    t1_s: float
    amplitude: float
    freq_hz: float
    phase_rad: float = 0.0
    taper_s: float = 0.0
    _omega: float = field(init=False, repr=False, compare=False)
    _hold: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _interval("Sine", self.t0_s, self.t1_s)
        _finite("Sine.amplitude", self.amplitude)
        _finite("Sine.phase_rad", self.phase_rad)
        if not (_is_number(self.freq_hz) and math.isfinite(self.freq_hz) and self.freq_hz > 0):
            raise ValueError(f"Sine.freq_hz must be a finite number > 0, got {self.freq_hz!r}")
        if not (_is_number(self.taper_s) and math.isfinite(self.taper_s)
                and 0.0 <= self.taper_s <= 0.5 * (self.t1_s - self.t0_s)):
            raise ValueError(f"Sine.taper_s must be in [0, (t1_s - t0_s)/2], got {self.taper_s!r}")
        omega = 2.0 * math.pi * self.freq_hz
        object.__setattr__(self, "_omega", omega)
        hold = 0.0 if self.taper_s > 0.0 else self.amplitude * math.sin(
            omega * (self.t1_s - self.t0_s) + self.phase_rad)
        object.__setattr__(self, "_hold", hold)

    def _envelope(self, t: float) -> tuple[float, float, float]:
        """w, w', w'' of the taper (1, 0, 0 in the middle)."""
        T = self.taper_s
        if T <= 0.0:
            return 1.0, 0.0, 0.0
        if t < self.t0_s + T:
            u, sign = (t - self.t0_s) / T, 1.0
        elif t > self.t1_s - T:
            u, sign = (self.t1_s - t) / T, -1.0
        else:
            return 1.0, 0.0, 0.0
        u2 = u * u
        w = u2 * u * (10.0 - 15.0 * u + 6.0 * u2)
        dw = 30.0 * u2 * (1.0 - u) * (1.0 - u) / T * sign
        ddw = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (T * T)
        return w, dw, ddw

    def eval(self, t: float) -> tuple[float, float, float]:
        if t < self.t0_s:
            return _ZERO3
        if t > self.t1_s:
            return (self._hold, 0.0, 0.0)
        om = self._omega
        arg = om * (t - self.t0_s) + self.phase_rad
        s = math.sin(arg)
        c = math.cos(arg)
        a = self.amplitude
        if self.taper_s <= 0.0:
            return (a * s, a * om * c, -a * om * om * s)
        w, dw, ddw = self._envelope(t)
        return (a * w * s, a * (dw * s + w * om * c), a * (ddw * s + 2.0 * dw * om * c - w * om * om * s))

    def final(self) -> float:
        return self._hold


@dataclass(frozen=True, slots=True)
class Waypoints:
    """Quintic (C^2) moves between successive ``points`` ((t_s, value), ...), times increasing.

    The values are levels; the contribution is ``value(t) - points[0] value``, i.e. zero before
    the first point and relative to the first point's level, so on an axis whose level at the
    first time equals that value the sum follows the points exactly. The reference stops
    (velocity and acceleration 0) at every point.
    """

    points: tuple[tuple[float, float], ...]
    _times: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _values: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        try:
            pts = tuple((p[0], p[1]) for p in self.points if len(p) == 2)
            ok = len(pts) == len(self.points)
        except (TypeError, IndexError, KeyError):
            ok = False
        if not ok:
            raise ValueError(f"Waypoints.points must be a sequence of (t_s, value) pairs, got {self.points!r}")
        if len(pts) < 2:
            raise ValueError(f"Waypoints.points needs at least 2 points, got {len(pts)}")
        for i, (t, v) in enumerate(pts):
            _time(f"Waypoints.points[{i}] time", t)
            _finite(f"Waypoints.points[{i}] value", v)
            if i and not t > pts[i - 1][0]:
                raise ValueError(
                    f"Waypoints.points[{i}] time must be > the previous one ({pts[i - 1][0]!r}), got {t!r}"
                )
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "_times", tuple(float(p[0]) for p in pts))
        object.__setattr__(self, "_values", tuple(float(p[1]) for p in pts))

    def eval(self, t: float) -> tuple[float, float, float]:
        times = self._times
        if t <= times[0]:
            return _ZERO3
        values = self._values
        if t >= times[-1]:
            return (values[-1] - values[0], 0.0, 0.0)
        i = bisect.bisect_right(times, t) - 1
        p, v, a = _quintic(t, times[i], times[i + 1], values[i + 1] - values[i])
        return (p + values[i] - values[0], v, a)

    def final(self) -> float:
        return self._values[-1] - self._values[0]


Segment = Union[Step, QuinticStep, Ramp, Sine, Waypoints]
_SEGMENT_TYPES = (Step, QuinticStep, Ramp, Sine, Waypoints)


# column blocks of ReferenceTrajectory.sample_grid (each: pos, vel, acc), in Reference's field order
GRID_X, GRID_Y, GRID_H, GRID_YAW = 0, 3, 6, 9


def _window(seg: Segment) -> tuple[float, float]:
    """(start, end) (s) of a segment: its eval is (0, 0, 0) for t < start and the constant
    (final, 0, 0) for t > end."""
    if isinstance(seg, Step):
        return seg.t_s, seg.t_s
    if isinstance(seg, Waypoints):
        return seg._times[0], seg._times[-1]
    return seg.t0_s, seg.t1_s


@dataclass(frozen=True, slots=True)
class AxisTrajectory:
    """One axis: ``initial`` plus the sum of ``segments`` (units of the axis)."""

    initial: float = 0.0
    segments: tuple[Segment, ...] = ()
    # sample() cache (derived, not compared): outside [_start, _end] the reference is constant,
    # so it returns the AxisRef the full sum gives there, computed once.
    _start: float = field(init=False, repr=False, compare=False)
    _end: float = field(init=False, repr=False, compare=False)
    _before: AxisRef = field(init=False, repr=False, compare=False)
    _after: AxisRef = field(init=False, repr=False, compare=False)
    _evals: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _finite("AxisTrajectory.initial", self.initial)
        segs = tuple(self.segments)
        for i, s in enumerate(segs):
            if not isinstance(s, _SEGMENT_TYPES):
                raise ValueError(f"AxisTrajectory.segments[{i}] is not a segment: {s!r}")
        object.__setattr__(self, "segments", segs)
        object.__setattr__(self, "_evals", tuple(s.eval for s in segs))
        windows = [_window(s) for s in segs]
        object.__setattr__(self, "_start", min((w[0] for w in windows), default=math.inf))
        object.__setattr__(self, "_end", max((w[1] for w in windows), default=-math.inf))
        object.__setattr__(self, "_before", self._sum(-math.inf))
        object.__setattr__(self, "_after", self._sum(math.inf))

    def _sum(self, t: float) -> AxisRef:
        p = self.initial
        v = 0.0
        a = 0.0
        for ev in self._evals:
            dp, dv, da = ev(t)
            p += dp
            v += dv
            a += da
        return _tuple_new(AxisRef, (p, v, a))

    def sample(self, t: float) -> AxisRef:
        """Reference at time ``t`` (s): (pos, vel, acc)."""
        if t > self._end:
            return self._after
        if t < self._start:
            return self._before
        return self._sum(t)

    def sample_grid(self, times: np.ndarray) -> np.ndarray:
        """``sample`` at each of the increasing ``times`` (s) as an (n, 3) array of (pos, vel, acc),
        value for value what ``sample`` returns, in a fraction of the calls: every segment's
        contribution is constant outside its closed window, so between two successive window
        ends the sum is the same for every t and is computed once there (a raw Step's window is
        the single instant t_s, which splits the gap it falls in)."""
        times = np.asarray(times, dtype=float)
        out = np.empty((len(times), 3))
        if not len(times):
            return out
        windows = [_window(seg) for seg in self.segments]
        inside = np.zeros(len(times), dtype=bool)
        for w0, w1 in windows:
            inside |= (times >= w0) & (times <= w1)
        tl = times.tolist()
        sample = self.sample
        idx = np.flatnonzero(inside)
        if idx.size:  # one flat conversion of the AxisRefs (row by row costs more than the samples)
            out[idx] = np.fromiter(_chain([sample(tl[i]) for i in idx.tolist()]), float, 3 * idx.size).reshape(-1, 3)
        # outside every window: one sample per run of equal "window ends at or before t"
        ends = np.sort(np.array([w for pair in windows for w in pair], dtype=float))
        gap = np.searchsorted(ends, times, side="right")
        outside = np.flatnonzero(~inside)
        if outside.size:
            keys = gap[outside]
            starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
            bounds = np.r_[starts, outside.size]
            firsts = outside[starts].tolist()
            out[outside] = np.repeat(np.array([sample(tl[i]) for i in firsts]), np.diff(bounds), axis=0)
        return out

    def final_value(self) -> float:
        """Level once every segment is over."""
        return self.initial + sum(s.final() for s in self.segments)


def constant(value: float) -> AxisTrajectory:
    return AxisTrajectory(value, ())


def yaw_step(t_s: float, to_rad: float, initial_rad: float = 0.0, duration_s: float = 0.0) -> AxisTrajectory:
    """Yaw step from ``initial_rad`` to ``to_rad`` at ``t_s``: raw if ``duration_s`` is 0, else a
    C^2 quintic over [t_s, t_s + duration_s]."""
    delta = to_rad - initial_rad
    seg: Segment = Step(t_s, delta) if duration_s == 0 else QuinticStep(t_s, t_s + duration_s, delta)
    return AxisTrajectory(initial_rad, (seg,))


def yaw_ramp(t0_s: float, t1_s: float, to_rad: float, initial_rad: float = 0.0) -> AxisTrajectory:
    """Linear yaw move from ``initial_rad`` to ``to_rad`` over [t0_s, t1_s]."""
    return AxisTrajectory(initial_rad, (Ramp(t0_s, t1_s, to_rad - initial_rad),))


@dataclass(frozen=True, slots=True)
class ReferenceTrajectory:
    """References of all four axes: x, y north/east (m, NED), altitude h (m, up), yaw (rad)."""

    x: AxisTrajectory = AxisTrajectory()
    y: AxisTrajectory = AxisTrajectory()
    h: AxisTrajectory = AxisTrajectory()
    yaw: AxisTrajectory = AxisTrajectory()

    def __post_init__(self) -> None:
        for name in ("x", "y", "h", "yaw"):
            if not isinstance(getattr(self, name), AxisTrajectory):
                raise ValueError(f"ReferenceTrajectory.{name} must be an AxisTrajectory")

    def sample(self, t: float) -> Reference:
        return Reference(self.x.sample(t), self.y.sample(t), self.h.sample(t), self.yaw.sample(t))

    def sample_grid(self, times: np.ndarray) -> np.ndarray:
        """``sample`` at each of the increasing ``times`` (s): an (n, 12) array, columns GRID_X,
        GRID_Y, GRID_H, GRID_YAW + (0 pos, 1 vel, 2 acc), the same values (AxisTrajectory.sample_grid)."""
        return np.hstack([self.x.sample_grid(times), self.y.sample_grid(times), self.h.sample_grid(times),
                          self.yaw.sample_grid(times)])

    @classmethod
    def from_spec(cls, obj: Any, where: str = "references") -> "ReferenceTrajectory":
        """From ``{"x": spec, "y": spec, "h": spec, "yaw": spec}`` (each optional, default 0)."""
        if not isinstance(obj, dict):
            raise ValueError(f"{where}: must be an object with keys x, y, h, yaw, got {obj!r}")
        unknown = sorted(set(obj) - {"x", "y", "h", "yaw"})
        if unknown:
            raise ValueError(f"{where}.{unknown[0]}: unknown axis (allowed: x, y, h, yaw)")
        return cls(**{k: from_spec(v, where=f"{where}.{k}") for k, v in obj.items()})


# ---------------------------------------------------------------------------------------------
# Plain-data specs

_SEG_KEYS = {
    "step": ({"t"}, {"to", "delta"}),
    "quintic": ({"t0", "t1"}, {"to", "delta"}),
    "ramp": ({"t0", "t1"}, {"to", "delta"}),
    "sine": ({"t0", "t1", "amplitude", "freq_hz"}, set()),
    "waypoints": ({"points"}, set()),
}
_SEG_OPTIONAL = {"sine": {"phase_rad", "taper_s"}}


def _num(d: dict, key: str, where: str, scale: float = 1.0) -> float:
    v = d[key]
    if not (_is_number(v) and math.isfinite(v)):
        raise ValueError(f"{where}.{key}: must be a finite number, got {v!r}")
    return float(v) * scale


def _deg_flag(d: dict, where: str, default: bool) -> bool:
    v = d.get("deg", default)
    if not isinstance(v, bool):
        raise ValueError(f"{where}.deg: must be true or false, got {v!r}")
    return v


def from_spec(obj: Any, where: str = "axis") -> AxisTrajectory:
    """Build an axis from plain data (see the module docstring).

    ``obj`` is a number (a constant) or ``{"initial": v, "deg": bool, "segments": [...]}``. Each
    segment is ``{"type": ..., ...}``:

    - ``step``: t, and to (absolute) or delta;
    - ``quintic`` / ``ramp``: t0, t1, and to or delta;
    - ``sine``: t0, t1, amplitude, freq_hz, optional phase_rad (always radians);
    - ``waypoints``: points [[t, value], ...] (absolute levels; the first must equal the level
      reached so far, which keeps position continuous).

    ``"deg": true`` (top level, or per segment to override) means initial/to/delta/amplitude/
    waypoint values are in degrees and are converted to radians (for yaw). Unknown keys or types,
    non-finite numbers and t1 <= t0 raise ValueError naming the field (prefixed by ``where``).
    """
    if _is_number(obj):
        if not math.isfinite(obj):
            raise ValueError(f"{where}: must be a finite number, got {obj!r}")
        return AxisTrajectory(float(obj), ())
    if not isinstance(obj, dict):
        raise ValueError(f"{where}: must be a number or an object with initial/segments, got {obj!r}")
    unknown = sorted(set(obj) - {"initial", "segments", "deg"})
    if unknown:
        raise ValueError(f"{where}.{unknown[0]}: unknown key (allowed: initial, segments, deg)")
    deg = _deg_flag(obj, where, False)
    initial = _num(obj, "initial", where, math.radians(1.0) if deg else 1.0) if "initial" in obj else 0.0
    specs = obj.get("segments", [])
    if not isinstance(specs, (list, tuple)):
        raise ValueError(f"{where}.segments: must be a list, got {specs!r}")
    level = initial
    segments: list[Segment] = []
    for i, spec in enumerate(specs):
        w = f"{where}.segments[{i}]"
        seg = _segment_from_spec(spec, w, level, deg)
        segments.append(seg)
        level += seg.final()
    return AxisTrajectory(initial, tuple(segments))


def _segment_from_spec(spec: Any, w: str, level: float, deg_default: bool) -> Segment:
    if not isinstance(spec, dict):
        raise ValueError(f"{w}: must be an object with a 'type', got {spec!r}")
    kind = spec.get("type")
    if kind not in _SEG_KEYS:
        raise ValueError(f"{w}.type: unknown segment type {kind!r} (known: {', '.join(sorted(_SEG_KEYS))})")
    required, one_of = _SEG_KEYS[kind]
    allowed = {"type", "deg"} | required | one_of | _SEG_OPTIONAL.get(kind, set())
    unknown = sorted(set(spec) - allowed)
    if unknown:
        raise ValueError(f"{w}.{unknown[0]}: unknown key for a {kind} segment (allowed: {', '.join(sorted(allowed))})")
    missing = sorted(required - set(spec))
    if missing:
        raise ValueError(f"{w}.{missing[0]}: missing (a {kind} segment needs {', '.join(sorted(required))})")
    if one_of:
        given = one_of & set(spec)
        if len(given) != 1:
            raise ValueError(f"{w}.to: give exactly one of 'to' (absolute) or 'delta'")
    scale = math.radians(1.0) if _deg_flag(spec, w, deg_default) else 1.0
    times = {k: _num(spec, k, w) for k in ("t", "t0", "t1") if k in spec}
    for k, v in times.items():
        if v < 0:
            raise ValueError(f"{w}.{k}: must be a time >= 0 s, got {v!r}")
    if "t1" in times and not times["t1"] > times["t0"]:
        raise ValueError(f"{w}.t1: must be > t0 (got t0={times['t0']!r}, t1={times['t1']!r})")

    def delta() -> float:
        return _num(spec, "to", w, scale) - level if "to" in spec else _num(spec, "delta", w, scale)

    if kind == "step":
        return Step(times["t"], delta())
    if kind == "quintic":
        return QuinticStep(times["t0"], times["t1"], delta())
    if kind == "ramp":
        return Ramp(times["t0"], times["t1"], delta())
    if kind == "sine":
        freq = _num(spec, "freq_hz", w)
        if freq <= 0:
            raise ValueError(f"{w}.freq_hz: must be > 0, got {freq!r}")
        phase = _num(spec, "phase_rad", w) if "phase_rad" in spec else 0.0
        taper = _num(spec, "taper_s", w) if "taper_s" in spec else 0.0
        return Sine(times["t0"], times["t1"], _num(spec, "amplitude", w, scale), freq, phase, taper)
    # waypoints
    pts = spec["points"]
    if not isinstance(pts, (list, tuple)) or len(pts) < 2:
        raise ValueError(f"{w}.points: must be a list of at least 2 [t, value] pairs, got {pts!r}")
    out: list[tuple[float, float]] = []
    for j, p in enumerate(pts):
        pw = f"{w}.points[{j}]"
        if not isinstance(p, (list, tuple)) or len(p) != 2:
            raise ValueError(f"{pw}: must be a [t, value] pair, got {p!r}")
        t, v = p
        if not (_is_number(t) and math.isfinite(t) and t >= 0):
            raise ValueError(f"{pw}: time must be a finite number >= 0, got {t!r}")
        if not (_is_number(v) and math.isfinite(v)):
            raise ValueError(f"{pw}: value must be a finite number, got {v!r}")
        if out and not t > out[-1][0]:
            raise ValueError(f"{pw}: times must increase (got {t!r} after {out[-1][0]!r})")
        out.append((float(t), float(v) * scale))
    if abs(out[0][1] - level) > 1e-9 * max(1.0, abs(level)):
        raise ValueError(
            f"{w}.points[0]: value {out[0][1] / scale!r} must equal the level reached so far "
            f"({level / scale!r}); add a step/quintic before the waypoints to get there"
        )
    return Waypoints(tuple(out))

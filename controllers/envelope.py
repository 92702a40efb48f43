"""The flight envelope: where references may take the vehicle (pure: no I/O, no clocks).

Limits on the reference, in SI with h up (m) and x, y north/east (m, NED) measured from the start point
(x = y = 0): altitude h in [h_min_m, h_max_m], horizontal distance sqrt(x^2 + y^2) <= radius_m, vertical
speed |dh/dt| <= vz_max_m_s, horizontal speed |(dx/dt, dy/dt)| <= vxy_max_m_s, and the tilt the horizontal
reference acceleration asks for, atan(|(d2x/dt2, d2y/dt2)| / g), <= tilt_max_rad. Yaw is unrestricted.

Two uses: :func:`check_trajectory` when a scenario is loaded (the first violation, as an
:class:`EnvelopeError` naming the axis, the quantity, the time and the limit) and :meth:`FlightEnvelope.clamp`
on every control period (200 Hz: plain floats; the reference object itself is returned when inside).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from controllers.references import GRID_H, GRID_X, GRID_Y, GRID_YAW, ReferenceTrajectory
from controllers.types import AxisRef, Reference

_G_M_S2 = 9.81
_CHECK_DT_S = 0.005  # the control period: the run-time clamp covers anything finer
_CHECK_MAX_SAMPLES = 200_000
_INSIDE = 1.0 - 1e-12  # scaled vectors land a rounding error inside their limit, never on the far side  # a very long scenario is checked on a coarser grid (plus its breakpoints)


class EnvelopeError(ValueError):
    """A reference that leaves the flight envelope (a ValueError: bad usage, exit status 2)."""


@dataclass(frozen=True)
class FlightEnvelope:
    """Limits on references (SI, h up; horizontal distance from the start point x = y = 0).

    Defaults are for the Mambo model (69 g, 1.31 N): a small indoor/near-field vehicle. h_min_m = 0 allows a
    reference that starts on the ground. tilt_max_rad bounds the horizontal reference acceleration to
    g * tan(tilt_max_rad); it is at most the cascade's own tilt clamp (25 deg by default)."""

    h_min_m: float = 0.0
    h_max_m: float = 10.0
    radius_m: float = 20.0
    vz_max_m_s: float = 3.0
    vxy_max_m_s: float = 5.0
    tilt_max_rad: float = math.radians(25.0)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)):
                raise ValueError(f"FlightEnvelope.{f.name} must be a finite number, got {v!r}")
        if not 0.0 <= self.h_min_m < self.h_max_m:
            raise ValueError(f"FlightEnvelope needs 0 <= h_min_m < h_max_m, got {self.h_min_m!r}, {self.h_max_m!r}")
        for name in ("radius_m", "vz_max_m_s", "vxy_max_m_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"FlightEnvelope.{name} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 < self.tilt_max_rad < math.pi / 2:
            raise ValueError(f"FlightEnvelope.tilt_max_rad must be in (0, pi/2), got {self.tilt_max_rad!r}")
        object.__setattr__(self, "_axy_max", _G_M_S2 * math.tan(self.tilt_max_rad))

    @classmethod
    def mambo(cls) -> "FlightEnvelope":
        """The defaults, for the bundled Mambo-sized emulator."""
        return cls()

    @property
    def axy_max_m_s2(self) -> float:
        """The horizontal reference acceleration the tilt limit allows, g * tan(tilt_max_rad) (m/s^2)."""
        return self._axy_max  # type: ignore[attr-defined]

    def violation(self, ref: Reference) -> str | None:
        """The first limit ``ref`` breaks, as "axis: quantity ... > limit" text, or None when inside."""
        h = ref.h
        if h.pos < self.h_min_m:
            return f"h: altitude {h.pos:g} m is below h_min_m = {self.h_min_m:g} m"
        if h.pos > self.h_max_m:
            return f"h: altitude {h.pos:g} m is above h_max_m = {self.h_max_m:g} m"
        if abs(h.vel) > self.vz_max_m_s:
            return f"h: vertical speed {abs(h.vel):g} m/s exceeds vz_max_m_s = {self.vz_max_m_s:g} m/s"
        x, y = ref.x, ref.y
        r = math.hypot(x.pos, y.pos)
        if r > self.radius_m:
            return f"x/y: horizontal distance {r:g} m from the start exceeds radius_m = {self.radius_m:g} m"
        v = math.hypot(x.vel, y.vel)
        if v > self.vxy_max_m_s:
            return f"x/y: horizontal speed {v:g} m/s exceeds vxy_max_m_s = {self.vxy_max_m_s:g} m/s"
        a = math.hypot(x.acc, y.acc)
        if a > self.axy_max_m_s2:
            return (f"x/y: horizontal acceleration {a:g} m/s^2 needs a tilt of "
                    f"{math.degrees(math.atan(a / _G_M_S2)):.1f} deg > tilt_max_rad = "
                    f"{self.tilt_max_rad:g} rad ({math.degrees(self.tilt_max_rad):.1f} deg)")
        return None

    def clamp(self, ref: Reference) -> tuple[Reference, bool]:
        """``ref`` brought inside the envelope, and whether anything changed.

        Inside: ``(ref, False)``, the same object (no allocation on the 200 Hz path). Outside: a new
        Reference: h clamped to [h_min_m, h_max_m] (holding there: vel = acc = 0), the vertical speed to
        +-vz_max_m_s; x, y projected onto the radius_m circle (holding there: vel = acc = 0), the horizontal
        speed and acceleration scaled down to their limits (direction kept); yaw untouched."""
        h, x, y = ref.h, ref.x, ref.y
        hp = h.pos
        h_ok = self.h_min_m <= hp <= self.h_max_m and abs(h.vel) <= self.vz_max_m_s
        r = math.hypot(x.pos, y.pos)
        v = math.hypot(x.vel, y.vel)
        a = math.hypot(x.acc, y.acc)
        xy_ok = r <= self.radius_m and v <= self.vxy_max_m_s and a <= self.axy_max_m_s2
        if h_ok and xy_ok:
            return ref, False
        if not h_ok:
            if hp < self.h_min_m or hp > self.h_max_m:
                h = AxisRef(min(max(hp, self.h_min_m), self.h_max_m), 0.0, 0.0)
            else:
                h = AxisRef(hp, math.copysign(self.vz_max_m_s, h.vel), h.acc)
        if not xy_ok:
            if r > self.radius_m:
                k = self.radius_m / r * _INSIDE
                x, y = AxisRef(x.pos * k, 0.0, 0.0), AxisRef(y.pos * k, 0.0, 0.0)
            else:
                kv = self.vxy_max_m_s / v * _INSIDE if v > self.vxy_max_m_s else 1.0
                ka = self.axy_max_m_s2 / a * _INSIDE if a > self.axy_max_m_s2 else 1.0
                x = AxisRef(x.pos, x.vel * kv, x.acc * ka)
                y = AxisRef(y.pos, y.vel * kv, y.acc * ka)
        return Reference(x, y, h, ref.yaw), True

    def surely_inside(self, grid: np.ndarray) -> np.ndarray:
        """Per row of ``grid`` (ReferenceTrajectory.sample_grid's layout): True where the row is
        inside every limit by a relative margin of 1e-9, so that neither :meth:`clamp` nor
        :meth:`violation` can find fault with it (the margin keeps the last-bit differences
        between numpy's hypot and math's out of the decision). False rows need those methods."""
        m = 1.0 - 1e-9
        h = grid[:, GRID_H]
        r = np.hypot(grid[:, GRID_X], grid[:, GRID_Y])
        v = np.hypot(grid[:, GRID_X + 1], grid[:, GRID_Y + 1])
        a = np.hypot(grid[:, GRID_X + 2], grid[:, GRID_Y + 2])
        h_lo = self.h_min_m + 1e-9 * max(1.0, abs(self.h_min_m))
        return ((h >= h_lo) & (h <= self.h_max_m * m) & (np.abs(grid[:, GRID_H + 1]) <= self.vz_max_m_s * m)
                & (r <= self.radius_m * m) & (v <= self.vxy_max_m_s * m) & (a <= self.axy_max_m_s2 * m))

    def clamp_grid(self, grid: np.ndarray) -> int:
        """:meth:`clamp` applied in place to every row of ``grid`` (ReferenceTrajectory.sample_grid's
        layout); returns how many rows changed. Rows :meth:`surely_inside` are left alone, the
        others go through :meth:`clamp` itself, so the values are its own."""
        if not len(grid):
            return 0
        clamped = 0
        for i in np.flatnonzero(~self.surely_inside(grid)).tolist():
            out, changed = self.clamp(_reference_of_row(grid[i].tolist()))
            if changed:
                clamped += 1
                grid[i] = [*out.x, *out.y, *out.h, *out.yaw]
        return clamped


def _reference_of_row(row: list[float]) -> Reference:
    """A Reference from one row of ReferenceTrajectory.sample_grid."""
    return Reference(AxisRef(*row[GRID_X:GRID_X + 3]), AxisRef(*row[GRID_Y:GRID_Y + 3]),
                     AxisRef(*row[GRID_H:GRID_H + 3]), AxisRef(*row[GRID_YAW:GRID_YAW + 3]))


def _breakpoints(refs: ReferenceTrajectory) -> list[float]:
    out: list[float] = []
    for axis in (refs.x, refs.y, refs.h):
        for seg in axis.segments:
            for name in ("t_s", "t0_s", "t1_s"):
                t = getattr(seg, name, None)
                if isinstance(t, float | int):
                    out.append(float(t))
            for p in getattr(seg, "points", ()) or ():  # waypoints: (t_s, value) pairs
                if isinstance(p, tuple | list) and p and isinstance(p[0], float | int):
                    out.append(float(p[0]))
    return out


def check_trajectory(refs: ReferenceTrajectory, duration_s: float, envelope: FlightEnvelope) -> None:
    """Raise :class:`EnvelopeError` at the first time in [0, duration_s] where ``refs`` leaves ``envelope``
    (sampled every control period, and at every segment's start and end)."""
    n = int(min(math.ceil(duration_s / _CHECK_DT_S), _CHECK_MAX_SAMPLES))
    times = [duration_s * i / n for i in range(n + 1)] if n > 0 else [0.0]
    for t in _breakpoints(refs):
        if 0.0 <= t <= duration_s:
            times += [t, min(t + 1e-9, duration_s)]
    times = sorted(set(times))
    # sampled on the grid at once (the same values as sample(t)); only the rows not surely inside
    # are judged by violation() itself, in time order, so the first violation is the one reported
    t = np.array(times)
    grid = np.zeros((len(times), 12))  # yaw is unrestricted: not sampled
    for axis, first in ((refs.x, GRID_X), (refs.y, GRID_Y), (refs.h, GRID_H)):
        grid[:, first:first + 3] = axis.sample_grid(t)
    for i in np.flatnonzero(~envelope.surely_inside(grid)).tolist():
        why = envelope.violation(refs.sample(times[i]))
        if why is not None:
            raise EnvelopeError(f"references.{why} at t = {times[i]:g} s (flight envelope)")

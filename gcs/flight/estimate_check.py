"""Is the vehicle's state estimate consistent with itself and with the thrust we command?

The control law trusts the autopilot's estimate. When that estimate goes wrong the flight can look
fine to the law and to every error metric, since they measure the estimate, not the vehicle. Seen
on PX4 SITL (SIH) after ~20 flights of one boot: a roll estimate of -45 deg on a level vehicle,
the law commanding zero thrust for seconds while the estimate said the vehicle held 1.2 m; a
height estimate that dropped 0.47 m within 0.26 s while its own vertical velocity stayed ~0.

Two checks, over a sliding window of the vehicle's own clock:

- **kinematics**: the position must move as the estimate's own velocity says. ``|dp - int v dt|``
  over the window beyond ``jump_m`` (height) or ``jump_h_m`` (horizontal) is a jump of the estimate
  (an estimator reset, a fault). The flight is judged (``estimate.max_jump_m``, ``max_jump_h_m``),
  not stopped: the law sees a false error step and recovers.
- **dynamics**: the velocity must change as the commanded thrust along the estimated attitude
  says. Over the window, ``dv = k F + g T e_z`` with ``F = int R(q) (0, 0, -T/m) dt`` (the
  thrust's own velocity change for the nominal mass m) and ``k`` the thrust's effectiveness, unknown
  but constant: the payload the controller does not know about and a thrust scale that is off
  (``k`` is fitted, within [k_min, k_max]). What ``k`` cannot explain, beyond
  ``accel_margin_m_s2 * T`` for disturbances, drag and the autopilot's lag, means the estimate is
  not the vehicle's: a vehicle that does not fall while commanded zero thrust, or does not
  accelerate sideways while its estimate says it is tilted 45 deg. The flight is failed and
  handed to the autopilot's LAND.

Pure: ``update(...)`` per new sample, ``reset()`` when the vehicle is on or near the ground (the
ground's reaction force is not in the model). NED position and velocity (m, m/s), ZYX Euler
attitude (rad), vehicle time (s), collective thrust (N) over the nominal mass (kg).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

__all__ = ["EstimateCheckLimits", "EstimateCheck", "EstimateFinding"]

_G = 9.80665


@dataclass(frozen=True, slots=True)
class EstimateCheckLimits:
    """window_s: the span each check looks back over (s); jump_m, jump_h_m: height and horizontal
    position moved beyond their velocity's integral (m; a GPS-aided horizontal estimate is
    corrected in position by tens of cm: PX4 SITL SIH 0.25-0.5 m within 1 s in every flight); k_min, k_max: the thrust effectiveness allowed (true over nominal
    thrust-to-mass: 0.55 is a vehicle 1.8x heavier than the controller believes, e.g. the 69 g
    Mambo with 55 g on board; 1.4 one 30 % lighter, or a thrust scale 40 % low. A wider range hides
    more: a zero-thrust estimate that does not fall is caught after (1 - 0.7 / k_max) of the window);
    accel_margin_m_s2: mean acceleration allowed beyond that for
    disturbances, drag and the autopilot's lag (m/s^2); max_gap_s: a gap between samples longer
    than this restarts the window."""

    window_s: float = 1.0
    jump_m: float = 0.25
    jump_h_m: float = 1.0
    k_min: float = 0.55
    k_max: float = 1.4
    accel_margin_m_s2: float = 0.3 * _G
    max_gap_s: float = 0.25

    def __post_init__(self) -> None:
        for name in ("window_s", "jump_m", "jump_h_m", "k_min", "k_max", "accel_margin_m_s2", "max_gap_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if self.k_min > self.k_max:
            raise ValueError(f"k_min must be <= k_max, got {self.k_min!r} > {self.k_max!r}")


@dataclass(frozen=True, slots=True)
class EstimateFinding:
    """kind: "jump" (kinematics) or "dynamics"; size: the discrepancy (m or m/s); limit: what
    was allowed; text: one sentence for a user."""

    kind: str
    size: float
    limit: float
    text: str


class EstimateCheck:
    """Feed every new sample with the thrust commanded since the previous one; findings out."""

    def __init__(self, mass_kg: float, limits: EstimateCheckLimits | None = None) -> None:
        if not (math.isfinite(mass_kg) and mass_kg > 0):
            raise ValueError(f"mass_kg must be > 0, got {mass_kg!r}")
        self.mass_kg = float(mass_kg)
        self.limits = limits or EstimateCheckLimits()
        # per sample: (t, x, y, z, vx, vy, vz, cumulative int v dt (3), cumulative F (3): the
        # thrust's velocity change int R(q) (0, 0, -T/m) dt)
        self._hist: collections.deque = collections.deque()
        self._last: tuple | None = None
        self.max_jump_m = 0.0  # height
        self.max_jump_h_m = 0.0  # horizontal
        self.jump_v_m = self.jump_h_m = 0.0  # the latest window's, for a caller's per-phase figures
        self.jumps = 0
        self._in_jump = False
        self.max_dynamics_ratio = 0.0  # discrepancy over its tolerance, the worst seen (1 = at the limit)
        self.samples = 0

    def reset(self) -> None:
        """Forget the window (on the ground, after a gap); the figures seen so far stay."""
        self._hist.clear()
        self._last = None
        self._in_jump = False
        self.jump_v_m = self.jump_h_m = 0.0

    def update(self, t_s: float, pos_ned_m: tuple[float, float, float], vel_ned_m_s: tuple[float, float, float],
               roll_rad: float, pitch_rad: float, yaw_rad: float, thrust_n: float) -> EstimateFinding | None:
        """One new sample at vehicle time ``t_s``; ``thrust_n`` the collective thrust commanded
        over the interval that ends here. A finding the first time a check fails (a jump is
        reported once per jump, dynamics at every sample while it lasts)."""
        x, y, z = pos_ned_m
        vx, vy, vz = vel_ned_m_s
        # one sum instead of nine isfinite calls: NaN or Inf anywhere makes it non-finite (the link
        # range-checks telemetry, so finite values cannot overflow it)
        if not math.isfinite(t_s + x + y + z + vx + vy + vz + roll_rad + pitch_rad + yaw_rad + thrust_n):
            return None
        lim = self.limits
        last = self._last
        if last is not None:
            dt = t_s - last[0]
            if dt <= 0.0:
                return None  # the same sample again, or the clock went back: nothing to learn
            if dt > lim.max_gap_s:
                self.reset()
                last = None
        if last is None:
            entry = (t_s, x, y, z, vx, vy, vz, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        else:
            dt = t_s - last[0]
            # trapezoid for the velocity's integral; the thrust held over the interval (what we sent)
            # along the attitude at its end (the autopilot tracks it within tens of ms)
            f = thrust_n / self.mass_kg
            cr, sr = math.cos(roll_rad), math.sin(roll_rad)
            cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
            cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
            # body z axis in NED (ZYX Euler); the thrust points along -z_body
            zbn = cr * sp * cy + sr * sy
            zbe = cr * sp * sy - sr * cy
            zbd = cr * cp
            entry = (t_s, x, y, z, vx, vy, vz,
                     last[7] + 0.5 * (vx + last[4]) * dt,
                     last[8] + 0.5 * (vy + last[5]) * dt,
                     last[9] + 0.5 * (vz + last[6]) * dt,
                     last[10] - f * zbn * dt,
                     last[11] - f * zbe * dt,
                     last[12] - f * zbd * dt)
        hist = self._hist
        hist.append(entry)
        self._last = entry
        self.samples += 1
        while len(hist) > 2 and entry[0] - hist[1][0] >= lim.window_s:
            hist.popleft()
        first = hist[0]
        span = entry[0] - first[0]
        if span < 0.5 * lim.window_s:
            return None
        finding = None
        # kinematics: displacement against the integrated velocity, vertical and horizontal apart
        # (a GPS-aided horizontal estimate is corrected in position by tens of cm: PX4 SITL SIH
        # 0.25-0.5 m within 1 s in every flight; the height is not)
        dn = entry[1] - first[1] - (entry[7] - first[7])
        de = entry[2] - first[2] - (entry[8] - first[8])
        jump_v = abs(entry[3] - first[3] - (entry[9] - first[9]))
        jump_h = math.sqrt(dn * dn + de * de)
        self.jump_v_m, self.jump_h_m = jump_v, jump_h
        if jump_v > self.max_jump_m:
            self.max_jump_m = jump_v
        if jump_h > self.max_jump_h_m:
            self.max_jump_h_m = jump_h
        over = jump_v > lim.jump_m or jump_h > lim.jump_h_m
        if over:
            if not self._in_jump:
                self._in_jump = True
                self.jumps += 1
                axis, size, allowed = (("height", jump_v, lim.jump_m) if jump_v / lim.jump_m >= jump_h / lim.jump_h_m
                                       else ("horizontal position", jump_h, lim.jump_h_m))
                finding = EstimateFinding(
                    "jump", size, allowed,
                    f"the {axis} estimate moved {size:.2f} m more than its own velocity says over "
                    f"{span:.1f} s (an estimator reset or fault)")
        elif jump_v < 0.5 * lim.jump_m and jump_h < 0.5 * lim.jump_h_m:
            self._in_jump = False
        # dynamics: velocity change against the thrust along the estimated attitude, for the best
        # effectiveness k in [k_min, k_max] (least squares: k = (dv - g T e_z) . F / |F|^2)
        dvn, dve, dvd = entry[4] - first[4], entry[5] - first[5], entry[6] - first[6]
        fn, fe, fd = entry[10] - first[10], entry[11] - first[11], entry[12] - first[12]
        rd = dvd - _G * span
        ff = fn * fn + fe * fe + fd * fd
        k = (dvn * fn + dve * fe + rd * fd) / ff if ff > 0.0 else lim.k_min
        k = lim.k_min if k < lim.k_min else (lim.k_max if k > lim.k_max else k)
        mn, me, md = dvn - k * fn, dve - k * fe, rd - k * fd
        miss = math.sqrt(mn * mn + me * me + md * md)
        tol = lim.accel_margin_m_s2 * span
        ratio = miss / tol
        if ratio > self.max_dynamics_ratio:
            self.max_dynamics_ratio = ratio
        if ratio > 1.0:
            pred = (k * fn, k * fe, k * fd + _G * span)
            finding = EstimateFinding(
                "dynamics", miss, tol,
                f"the estimate does not move as the commanded thrust must move the vehicle (a failed estimator, "
                f"or a vehicle not flying our thrust): over {span:.1f} s "
                f"its velocity changed by ({dvn:+.1f}, {dve:+.1f}, {dvd:+.1f}) m/s NED, the thrust along "
                f"its attitude makes ({pred[0]:+.1f}, {pred[1]:+.1f}, {pred[2]:+.1f}) m/s at best (thrust "
                f"effectiveness {k:.2f} of nominal; {miss:.1f} m/s apart, {tol:.1f} allowed)")
        return finding

    def summary(self) -> dict:
        """The ``estimate`` block of a flight's metrics."""
        return {"max_jump_m": self.max_jump_m, "max_jump_h_m": self.max_jump_h_m, "jumps": self.jumps,
                "max_dynamics_ratio": self.max_dynamics_ratio, "samples": self.samples}

"""Fixed-time integral sliding-mode law (FxT) for one second-order channel.

Channel ``y'' = f1 + v + d`` (acceleration units: m/s^2 for altitude h, rad/s^2 for yaw), error
``e = y - y_r`` (measured minus reference), ``I = int e dt``.

    s = kp*e + e_dot + ki*I                                                  (eq. 8, E8)
    v = y_r'' - f1 - kp*e_dot - ki*e
        - [k1*phi(s) + k4*s + k2*|s|^alpha*sgn(s) + k3*|s|^gamma*sgn(s)]     (eq. 9, E9/E12)

so that ``s' = -[...] + d`` (E12). The printed eq. 9 lacks the reference feed-forward y_r'' and
9b carries a stray constant k_psi1 (E9). ``phi`` is selectable: ``sat(s/eps)`` (boundary layer,
default: practical fixed time, no relay limit cycle through the motor lag), ``sgn`` (the paper as
written) or ``s/(|s|+eps)``. Only the reaching phase is fixed-time; on s = 0 the error obeys
e'' + kp e' + ki e = 0 (control-spec §0). Bounds on the reaching time: controllers.bounds.

Anti-windup: conditional integration, as in controllers.pid (control-spec §2.1).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace

from controllers import laws as L

_law_update = L.law_update

__all__ = ["SwitchingFunction", "FixedTimeGains", "FixedTimeSMC"]

_INF = math.inf


class SwitchingFunction(str, enum.Enum):
    """The discontinuous term's shape phi(s)."""

    SAT = "sat"  # sat(s/eps): linear slope 1/eps inside |s| < eps (default)
    SGN = "sgn"  # sgn(s): the paper as written; chatters through the 20 ms lag (control-spec §3)
    SIGMOID = "sigmoid"  # s/(|s| + eps): smooth, weaker rejection


_SW_CODE = {SwitchingFunction.SAT: 0, SwitchingFunction.SGN: 1, SwitchingFunction.SIGMOID: 2}


@dataclass(frozen=True, slots=True)
class FixedTimeGains:
    """Gains of the FxT law, in acceleration units of the channel.

    kp (1/s), ki (1/s^2): sliding surface s = kp e + e' + ki I (surface poles: roots of
        l^2 + kp l + ki). k1: discontinuous gain (dominates d: needs rho_min*k1 >= d_sup).
    k2, alpha > 1: high-power term (independence of the initial condition). k3, 0 < gamma < 1:
        low-power term (finite time near s = 0). k4: linear term. epsilon (units of s, e.g. m/s):
        boundary-layer width of SAT / SIGMOID (slope k1/eps + k4 inside the layer).
    """

    kp: float
    ki: float
    k1: float
    k2: float
    alpha: float
    k3: float
    gamma: float
    k4: float
    epsilon: float
    switching: SwitchingFunction = SwitchingFunction.SAT

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "k1", "k2", "alpha", "k3", "gamma", "k4", "epsilon"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
        for name in ("kp", "ki"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0 (a Hurwitz sliding surface), got {getattr(self, name)!r}")
        for name in ("k1", "k2", "k3", "k4"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not 0.0 < self.gamma < 1.0:
            raise ValueError(
                f"gamma must satisfy 0 < gamma < 1 (E10: gamma = 0 duplicates the sgn term, gamma < 0 "
                f"is singular), got {self.gamma!r}"
            )
        if not self.alpha > 1.0:
            raise ValueError(f"alpha must be > 1 (E10: 0 < gamma < 1 < alpha), got {self.alpha!r}")
        if not self.epsilon > 0:
            raise ValueError(f"epsilon must be > 0, got {self.epsilon!r}")
        try:
            sw = SwitchingFunction(self.switching)
        except ValueError:
            raise ValueError(
                f"switching must be one of {[m.value for m in SwitchingFunction]}, got {self.switching!r}"
            ) from None
        if sw is not self.switching:
            object.__setattr__(self, "switching", sw)

    @classmethod
    def altitude_default(cls) -> "FixedTimeGains":
        """control-spec §4 altitude gains (m/s^2 units): surface poles -6, -6, K_layer = 18 1/s."""
        return cls(kp=12.0, ki=36.0, k1=5.0, k2=4.0, alpha=1.5, k3=1.0, gamma=0.5, k4=2.0, epsilon=0.3125)

    @classmethod
    def yaw_default(cls) -> "FixedTimeGains":
        """control-spec §4 yaw gains (rad/s^2 units)."""
        return cls(kp=12.0, ki=36.0, k1=1.5, k2=4.0, alpha=1.5, k3=0.5, gamma=0.5, k4=2.0, epsilon=0.094)

    @classmethod
    def pid_matched(cls, base: "FixedTimeGains") -> "FixedTimeGains":
        """The FxT law linearised inside its layer: k1 = k2 = k3 = 0, k4 = k1/eps + k4 of base.

        For the altitude defaults k4 = 18, i.e. PID Kp 252, Kd 30, Ki 648 (control-spec §4).
        """
        return replace(base, k1=0.0, k2=0.0, k3=0.0, k4=base.k1 / base.epsilon + base.k4)

    def time_scaled(self, factor: float) -> "FixedTimeGains":
        """The same law made ``factor`` times slower (factor > 1) or faster (< 1).

        For a vehicle whose channel responds slower than the nominal model (PX4's yaw-rate loop on
        a SIH quad: ~0.35 s lag and 0.1 s delay against the Mambo's 0.07 s): with t' = factor t,
        e(t') follows the nominal e(t) when s scales as 1/factor and v as 1/factor^2, i.e.
        kp/f, ki/f^2, k1/f^2, k2 f^(alpha-2), k3 f^(gamma-2), k4/f, epsilon/f.
        """
        f = float(factor)
        if not (math.isfinite(f) and f > 0.0):
            raise ValueError(f"time-scale factor must be a finite number > 0, got {factor!r}")
        return replace(self, kp=self.kp / f, ki=self.ki / f ** 2, k1=self.k1 / f ** 2,
                       k2=self.k2 * f ** (self.alpha - 2.0), k3=self.k3 * f ** (self.gamma - 2.0),
                       k4=self.k4 / f, epsilon=self.epsilon / f)

    def with_switching(self, switching: SwitchingFunction | str) -> "FixedTimeGains":
        return replace(self, switching=SwitchingFunction(switching))

    @property
    def layer_gain(self) -> float:
        """Slope of the reaching law at s = 0 for SAT/SIGMOID, k1/eps + k4 (1/s), ignoring gamma."""
        return self.k1 / self.epsilon + self.k4


class FixedTimeSMC(L.LawState):
    """The FxT law of one channel (module docstring). Plain floats on the hot path.

    After ``update``: ``s`` (with the I used in this step's output), ``integral`` (after this
    step's integration), ``saturated``, ``v_unclamped``.
    """

    __slots__ = (
        "gains", "_kp", "_ki", "_k1", "_k2", "_alpha", "_k3", "_gamma", "_k4", "_eps", "_inv_eps",
        "_sw",
    )

    def __init__(self, gains: FixedTimeGains, integral0: float = 0.0) -> None:
        if not isinstance(gains, FixedTimeGains):
            raise TypeError(f"gains must be FixedTimeGains, got {type(gains).__name__}")
        self.gains = gains
        self._kp = float(gains.kp)
        self._ki = float(gains.ki)
        self._k1 = float(gains.k1)
        self._k2 = float(gains.k2)
        self._alpha = float(gains.alpha)
        self._k3 = float(gains.k3)
        self._gamma = float(gains.gamma)
        self._k4 = float(gains.k4)
        self._eps = float(gains.epsilon)
        self._inv_eps = 1.0 / self._eps
        self._sw = _SW_CODE[gains.switching]
        # the compiled law's constants and state (controllers.laws): update() runs law_update
        self._g, self._st = L.new_law_arrays()
        g = self._g
        g[L.G_KIND] = L.LAW_FXT
        g[L.G_F_KP], g[L.G_F_KI], g[L.G_F_K1], g[L.G_F_K2] = self._kp, self._ki, self._k1, self._k2
        g[L.G_F_ALPHA], g[L.G_F_K3], g[L.G_F_GAMMA], g[L.G_F_K4] = self._alpha, self._k3, self._gamma, self._k4
        g[L.G_F_EPS], g[L.G_F_INV_EPS], g[L.G_F_SW] = self._eps, self._inv_eps, float(self._sw)
        self.reset(integral0)

    def reset(self, integral0: float = 0.0) -> None:
        """Clear the state and start the integral at ``integral0`` (report it: I(0) =
        -(kp e0 + e0')/ki removes the reaching phase, control-spec §2.1)."""
        if not math.isfinite(integral0):
            raise ValueError(f"integral0 must be finite, got {integral0!r}")
        self._st[:] = 0.0
        self.integral = float(integral0)

    def switching_term(self, s: float) -> float:
        """k1 phi(s) + k4 s + k2 |s|^alpha sgn s + k3 |s|^gamma sgn s (acceleration units): the
        compiled kernel ``controllers.laws.fxt_switching``, the very term ``update`` uses."""
        return L.fxt_switching(self._g, s)

    def update(
        self,
        e: float,
        e_dot: float,
        ref_acc: float,
        dt: float,
        v_min: float = -_INF,
        v_max: float = _INF,
        f1: float = 0.0,
    ) -> float:
        """One control period: return v clamped to [v_min, v_max] (acceleration units).

        e = y - y_r, e_dot = y' - y_r' (from the estimator's velocity: never differentiate the
        measurement), ref_acc = y_r'', dt > 0 (s), f1 the known drift of the channel. Inputs must
        be finite. The law itself is the compiled kernel ``controllers.laws.law_update``:
        s = kp e + e' + ki I, v = ref_acc - f1 - kp e' - ki e - switching_term(s), clamped, and
        I integrates e unless the clamp is active and integrating would deepen it.
        """
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt!r}")
        return _law_update(self._g, self._st, e, e_dot, 1.0, ref_acc, dt, v_min, v_max, f1)

    def bumpless_init(self, v_target: float, e: float, e_dot: float, ref_acc: float, f1: float = 0.0) -> None:
        """Set the integral so that the next ``update`` with these inputs returns ``v_target``.

        Solves switching_term(s) = ref_acc - f1 - kp e_dot - ki e - v_target for s by bisection
        (the term is non-decreasing in s), then I = (s - kp e - e_dot)/ki. If the target needs
        more than a bounded switching term can give (k2 = k3 = k4 = 0: |term| <= k1), the
        nearest reachable value is used; with SGN and only k1 the solution is s ~ 0 where the
        term jumps, so v_target is reproduced only to within k1.
        """
        for name, x in (("v_target", v_target), ("e", e), ("e_dot", e_dot), ("ref_acc", ref_acc), ("f1", f1)):
            if not math.isfinite(x):
                raise ValueError(f"{name} must be finite, got {x!r}")
        r = ref_acc - f1 - self._kp * e_dot - self._ki * e - v_target
        s = self._solve_s(r)
        self.integral = (s - self._kp * e - e_dot) / self._ki
        self.s = s

    def _solve_s(self, r: float) -> float:
        if r == 0.0:
            return 0.0
        sign = 1.0 if r > 0.0 else -1.0
        target = abs(r)
        f = self.switching_term  # odd in s, so solve for |s| and restore the sign
        if self._k2 == 0.0 and self._k3 == 0.0 and self._k4 == 0.0:
            # Bounded term: at most k1 (reached at |s| >= eps for SAT, approached for SIGMOID).
            if self._k1 == 0.0:
                return 0.0
            if self._sw == 0 and target >= self._k1:
                return sign * self._eps
            if self._sw == 1:
                return sign * 1e-12 * self._eps
            target = min(target, self._k1 * (1.0 - 1e-12))
        lo, hi = 0.0, max(self._eps, 1.0)
        n = 0
        while f(hi) < target:
            lo = hi
            hi *= 2.0
            n += 1
            if n > 2000:  # cannot happen with a finite target and an unbounded term
                raise ValueError(f"cannot reach a switching term of {r!r}")
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if mid == lo or mid == hi:
                break
            if f(mid) < target:
                lo = mid
            else:
                hi = mid
        return sign * 0.5 * (lo + hi)

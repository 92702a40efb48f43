"""Reaching-time bounds of the FxT law (control-spec §1.2) and the uncertainty they need.

Set-up: s' = rho(t) v_sw + d with rho in [rho_min, 1], |d| <= d_sup and
v_sw = -(k1 sgn s + k4 s + k2 |s|^alpha sgn s + k3 |s|^gamma sgn s). With k~ = rho_min k and
kappa = rho_min k1 - d_sup >= 0, d|s|/dt <= -(kappa + k4~|s| + k2~|s|^alpha + k3~|s|^gamma), so
the reaching time of s = 0 is at most the exact quadrature

    T* = int_0^inf dsig / (kappa + k4~ sig + k2~ sig^alpha + k3~ sig^gamma).

Closed forms, all >= T* (so all valid, and looser): Polyakov's Lemma 1 on eq. 18, (a) =
1/(k3~(1-gamma)) + 1/(k2~(alpha-1)); the split (b) = min over c > 0 of min{c/kappa,
c^(1-gamma)/(k3~(1-gamma))} + c^(1-alpha)/(k2~(alpha-1)); the exact two-term bound of
Aldana-Lopez et al. (2019) for the k2/k3 terms alone; and the paper's eq. 13, 1/kappa +
1/(k2~(alpha-1)) + 1/(k3~(1-gamma)), the loosest (E11: gains scaled by rho_min). With the SAT
boundary layer the time to enter |s| <= eps is int_eps^inf(...) < T* ("practical" fixed time).
The bounds hold only while the actuator is unsaturated; sampling and lag add ~tau_m + 2 Ts.

Nothing here runs on the hot path.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from controllers.fixed_time import FixedTimeGains, SwitchingFunction
from controllers.jit import kernel
from controllers.quadrature import integrate_half_line

__all__ = [
    "ReachingBounds",
    "reaching_bounds",
    "altitude_uncertainty",
    "yaw_uncertainty",
    "reaching_time_measured",
    "simulate_reaching",
]


@dataclass(frozen=True)
class ReachingBounds:
    """Reaching-time bounds (s) for one channel's gains under (rho_min, d_sup).

    t_star_s: exact quadrature T* (inf when no fixed-time bound exists: condition fails, or
        k2 = 0, or kappa = k3 = 0).
    eq13_s: the paper's eq. 13 with rho_min-scaled gains; inf when kappa = 0 (or k2 or k3 = 0),
        nan when kappa < 0 (the printed formula is then negative or meaningless).
    polyakov_s: (a); two_term_s: Aldana-Lopez exact bound for the k2/k3 terms; split_s: (b)
        with the optimal c. These are inf when the condition fails (no bound holds then).
    rho_min, d_sup: the uncertainty used; kappa = rho_min*k1 - d_sup (units of s').
    condition_ok: rho_min*k1 >= d_sup. message: a one-line human-readable verdict.
    """

    t_star_s: float
    eq13_s: float
    polyakov_s: float
    two_term_s: float
    split_s: float
    rho_min: float
    d_sup: float
    kappa: float
    condition_ok: bool
    message: str


def _inv(x: float) -> float:
    return math.inf if x <= 0.0 else 1.0 / x


def _t_star(kappa: float, k4: float, k2: float, alpha: float, k3: float, gamma: float) -> float:
    if kappa < 0.0 or k2 <= 0.0 or (kappa == 0.0 and k3 <= 0.0):
        return math.inf

    def f(sig: float) -> float:
        return 1.0 / (kappa + k4 * sig + k2 * sig**alpha + k3 * sig**gamma)

    # Near 0 the integrand may be sig^-gamma (kappa = 0), at infinity sig^-alpha: tanh-sinh on each half.
    return integrate_half_line(f)


def _split(kappa: float, k2: float, alpha: float, k3: float, gamma: float) -> float:
    """(b): min over c > 0 of min{A c, C c^(1-gamma)} + B c^(1-alpha), in closed form."""
    if k2 <= 0.0:
        return math.inf
    b = 1.0 / (k2 * (alpha - 1.0))
    best = math.inf
    if kappa > 0.0:  # A c + B c^(1-alpha): minimum at c = (B (alpha-1) / A)^(1/alpha)
        a = 1.0 / kappa
        c = (b * (alpha - 1.0) / a) ** (1.0 / alpha)
        best = min(best, a * c + b * c ** (1.0 - alpha))
    if k3 > 0.0:  # C c^(1-gamma) + B c^(1-alpha): minimum at c^(alpha-gamma) = B(alpha-1)/(C(1-gamma))
        cc = 1.0 / (k3 * (1.0 - gamma))
        c = (b * (alpha - 1.0) / (cc * (1.0 - gamma))) ** (1.0 / (alpha - gamma))
        best = min(best, cc * c ** (1.0 - gamma) + b * c ** (1.0 - alpha))
    return best


def _two_term(k2: float, alpha: float, k3: float, gamma: float) -> float:
    """Least uniform bound for y' = -a y^p - b y^q (Aldana-Lopez et al. 2019), a = k3, b = k2."""
    if k2 <= 0.0 or k3 <= 0.0:
        return math.inf
    a, p, bb, q = k3, gamma, k2, alpha
    m = (1.0 - p) / (q - p)
    return math.pi * (a / bb) ** m / (a * (q - p) * math.sin(math.pi * m))


def reaching_bounds(
    gains: FixedTimeGains, rho_min: float = 1.0, d_sup: float = 0.0, *, units: str = "m/s^2"
) -> ReachingBounds:
    """All reaching-time bounds for ``gains`` under input-gain factor rho in [rho_min, 1] and
    |d| <= d_sup (units of s', e.g. m/s^2 for altitude, rad/s^2 for yaw: ``units`` is only used
    in the message). The boundary-layer choice (SAT/SGN/SIGMOID) does not enter: these are the
    bounds of the ideal sgn law, which the SAT law's entry into its layer also satisfies."""
    if not isinstance(gains, FixedTimeGains):
        raise TypeError(f"gains must be FixedTimeGains, got {type(gains).__name__}")
    if not (isinstance(rho_min, (int, float)) and math.isfinite(rho_min) and 0.0 < rho_min <= 1.0):
        raise ValueError(f"rho_min must be in (0, 1], got {rho_min!r}")
    if not (isinstance(d_sup, (int, float)) and math.isfinite(d_sup) and d_sup >= 0.0):
        raise ValueError(f"d_sup must be a finite number >= 0, got {d_sup!r}")
    g = gains
    k1, k2, k3, k4 = (rho_min * g.k1, rho_min * g.k2, rho_min * g.k3, rho_min * g.k4)
    kappa = k1 - d_sup
    ok = kappa >= 0.0
    t_star = _t_star(kappa, k4, k2, g.alpha, k3, g.gamma)
    if kappa < 0.0:
        eq13 = math.nan
        pol = two = split = math.inf
    else:
        eq13 = _inv(kappa) + _inv(k2 * (g.alpha - 1.0)) + _inv(k3 * (1.0 - g.gamma))
        pol = _inv(k3 * (1.0 - g.gamma)) + _inv(k2 * (g.alpha - 1.0))
        two = _two_term(k2, g.alpha, k3, g.gamma)
        split = _split(kappa, k2, g.alpha, k3, g.gamma)
    if ok:
        msg = (
            f"rho_min*k1 = {k1:.3g} >= d_sup = {d_sup:.3g} {units}: T* = {t_star:.3g} s "
            f"(eq. 13: {eq13:.3g} s, Polyakov (a): {pol:.3g} s)"
        )
        if math.isinf(t_star):
            msg += "; no fixed-time bound: " + (
                "k2 = 0 (no high-power term)" if g.k2 == 0 else "kappa = 0 and k3 = 0"
            )
    else:
        msg = (
            f"rho_min*k1 = {k1:.3g} < d_sup = {d_sup:.3g} {units}: the sgn gain does not dominate "
            f"the disturbance (no reaching-time bound; s only reaches a ball); raise k1 to at least "
            f"d_sup/rho_min = {d_sup / rho_min:.3g} {units}"
        )
    return ReachingBounds(
        t_star_s=t_star, eq13_s=eq13, polyakov_s=pol, two_term_s=two, split_s=split,
        rho_min=float(rho_min), d_sup=float(d_sup), kappa=kappa, condition_ok=ok, message=msg,
    )


def altitude_uncertainty(
    nominal_mass_kg: float, max_payload_kg: float, gravity: float = 9.81, v_eq_max: float = 0.5
) -> tuple[float, float]:
    """(rho_min, d_sup) of the altitude channel for an unknown payload up to max_payload_kg.

    The controller thrusts T = m0 (g + v), so the true m h'' = T - m g gives
    h'' = rho v + (rho - 1) g with rho = m0/(m0 + m_p): input gain rho and d = (rho - 1)(g + v_eq)
    (control-spec §4), bounded by d_sup = (1 - rho_min)(g + v_eq_max) for |v_eq| <= v_eq_max
    (m/s^2). 69 g + 30 g: rho_min = 0.697, d_sup = 3.12 m/s^2.
    """
    for name, v in (("nominal_mass_kg", nominal_mass_kg), ("gravity", gravity)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    for name, v in (("max_payload_kg", max_payload_kg), ("v_eq_max", v_eq_max)):
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
    rho = nominal_mass_kg / (nominal_mass_kg + max_payload_kg)
    return rho, (1.0 - rho) * (gravity + v_eq_max)


def yaw_uncertainty(
    max_payload_kg: float,
    nominal_jzz_kg_m2: float = 1.0e-4,
    jzz_increase_per_30g: float = 0.10,
    torque_coeff_loss: float = 0.15,
    bias_nm_per_30g: float = 5.0e-5,
    ripple_nm_per_30g: float = 2.0e-5,
    v_eq_max: float = 0.5,
) -> tuple[float, float]:
    """(rho_min, d_sup) of the yaw channel (rad/s^2), with the control-spec §4 assumptions.

    Assumptions (§4 "yaw payload per 30 g", scaled linearly with the payload): J_zz grows by 10 %
    per 30 g, the payload adds a 5e-5 N m bias and a 2e-5 N m ripple per 30 g; plus a 15 % loss of
    the rotor torque coefficient (the §4 robustness range is +/-30 %). This decomposition is my
    reading: it reproduces the §4 figures exactly (30 g: rho_min = 0.85/1.1 = 0.773,
    d_sup = 7e-5/1.1e-4 + (1 - 0.773) * 0.5 = 0.750 rad/s^2). So
    rho_min = (1 - loss)/(1 + dJ), d_sup = (bias + ripple)/J_zz,true + (1 - rho_min) v_eq_max.
    """
    for name, v in (("nominal_jzz_kg_m2", nominal_jzz_kg_m2),):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    for name, v in (
        ("max_payload_kg", max_payload_kg), ("jzz_increase_per_30g", jzz_increase_per_30g),
        ("bias_nm_per_30g", bias_nm_per_30g), ("ripple_nm_per_30g", ripple_nm_per_30g),
        ("v_eq_max", v_eq_max),
    ):
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
    if not (math.isfinite(torque_coeff_loss) and 0.0 <= torque_coeff_loss < 1.0):
        raise ValueError(f"torque_coeff_loss must be in [0, 1), got {torque_coeff_loss!r}")
    n = max_payload_kg / 0.030
    j_true = nominal_jzz_kg_m2 * (1.0 + jzz_increase_per_30g * n)
    rho = (1.0 - torque_coeff_loss) * nominal_jzz_kg_m2 / j_true
    d_sup = (bias_nm_per_30g + ripple_nm_per_30g) * n / j_true + (1.0 - rho) * v_eq_max
    return rho, d_sup


def reaching_time_measured(t: Sequence[float], s: Sequence[float], eps: float, t0: float = 0.0) -> float:
    """Reaching time (s) in a logged run: t_entry - t0, where t_entry is the first sample time
    >= t0 with |s| <= eps (first entry into the layer; a later exit is not considered).
    nan if s never enters. t must be increasing."""
    import numpy as np

    ta = np.asarray(t, dtype=float)
    sa = np.asarray(s, dtype=float)
    if ta.shape != sa.shape or ta.ndim != 1:
        raise ValueError(f"t and s must be 1-D of the same length, got {ta.shape} and {sa.shape}")
    if not eps >= 0:
        raise ValueError(f"eps must be >= 0, got {eps!r}")
    idx = np.flatnonzero((ta >= t0) & (np.abs(sa) <= eps))
    return float(ta[idx[0]] - t0) if idx.size else math.nan


_LAWS = ("fxt", "linear", "finite")


def simulate_reaching(
    gains: FixedTimeGains,
    s0: float,
    rho: float = 1.0,
    d: float = 0.0,
    dt: float = 1e-4,
    law: str = "fxt",
    *,
    d_opposing: float = 0.0,
    s_target: float | None = None,
    t_max: float = 60.0,
) -> float:
    """Reaching time (s) of the reduced dynamics s' = rho v_sw(s) + d + d_opposing sgn(s) from s(0) = s0.

    v_sw = -(switching terms): "fxt" all of them, "linear" only k1 phi(s) + k4 s, "finite" only
    k1 phi(s) + k3 |s|^gamma sgn s (the controls of control-spec §5.6); phi per gains.switching.
    d: a constant disturbance; d_opposing: one that always pushes away from s = 0 (the worst case
    for a bound d_sup: ``d_opposing=d_sup``).
    Reached when |s| <= s_target (default: eps for SAT/SIGMOID, 0 for SGN: the first zero
    crossing), with linear interpolation inside the step. Explicit Euler at dt, with the step
    shortened to a 1 % relative change of s when |s| > 1 (so huge |s0| stay accurate).
    Returns inf if not reached within t_max. The integration is the compiled kernel ``reaching_time``.
    """
    if law not in _LAWS:
        raise ValueError(f"law must be one of {_LAWS}, got {law!r}")
    if callable(d):
        raise TypeError("d must be a number (a disturbance opposing s is d_opposing=...)")
    if not (math.isfinite(s0) and dt > 0 and t_max > 0 and math.isfinite(rho) and rho > 0):
        raise ValueError("s0 must be finite; dt, t_max and rho > 0")
    g = gains
    if s_target is None:
        s_target = 0.0 if g.switching is SwitchingFunction.SGN else g.epsilon
    k2 = g.k2 if law == "fxt" else 0.0
    k3 = g.k3 if law in ("fxt", "finite") else 0.0
    k4 = g.k4 if law in ("fxt", "linear") else 0.0
    sw = {SwitchingFunction.SAT: 0.0, SwitchingFunction.SGN: 1.0}.get(g.switching, 2.0)
    return reaching_time(float(g.k1), float(k2), float(k3), float(k4), float(g.alpha), float(g.gamma),
                         float(g.epsilon), sw, float(rho), float(d), float(d_opposing), float(s0), float(dt),
                         float(s_target), float(t_max))


@kernel("float64(" + ", ".join(["float64"] * 15) + ")", lazy=True)
def reaching_time(k1, k2, k3, k4, alpha, gamma, eps, sw, rho, d, d_opposing, s0, dt, s_target, t_max):
    """simulate_reaching's integration (sw: 0 SAT, 1 SGN, 2 SIGMOID)."""
    t = 0.0
    s = s0
    if abs(s) <= s_target:
        return 0.0
    sign0 = 1.0 if s > 0 else -1.0
    while t < t_max:
        a = abs(s)
        if a == 0.0:
            term = 0.0
        else:
            if sw == 0.0:
                ph = s / eps
                ph = ph if ph < 1.0 else 1.0  # min(1, x) then max(-1, .), as Python's min/max
                ph = ph if ph > -1.0 else -1.0
            elif sw == 1.0:
                ph = math.copysign(1.0, s)
            else:
                ph = s / (a + eps)
            term = k1 * ph + k4 * s + math.copysign(k2 * a ** alpha + k3 * a ** gamma, s)
        r = -rho * term + (d + d_opposing * math.copysign(1.0, s))
        h = dt
        if a > 1.0 and abs(r) * h > 0.01 * a:
            h = 0.01 * a / abs(r)
        s_new = s + h * r
        # Reached: inside the target band, or crossed through zero.
        if abs(s_new) <= s_target or s_new * sign0 < 0.0:
            boundary = sign0 * s_target
            frac = (s - boundary) / (s - s_new) if s != s_new else 1.0
            frac = frac if frac > 0.0 else 0.0
            return t + h * (frac if frac < 1.0 else 1.0)
        t += h
        s = s_new
    return math.inf

"""Fixed-time evidence: reaching time against |s0| (control-spec §5.6), honestly set up.

Comparison system (the set-up of tests/test_fixed_time_property.py): the sliding variable of the
altitude channel obeys s' = rho u_lag + d with the law's switching command u = -[k1 phi(s) + k4 s
+ k2 |s|^alpha sgn s + k3 |s|^gamma sgn s] sampled every Ts = 5 ms (zero-order hold) and passed
through the 20 ms first-order motor lag, rho = rho_min of the 30 g payload and d = d_sup pushing s
away from the surface all the time (the worst case of Theorem 1). Reached: s crosses 0 (sgn) or
|s| <= eps (sat). Theorem 1 bounds the continuous, unlagged system by T*; sampling and lag may
add about Ts + tau_m. Beyond some |s0| the high-power term's gain k2 alpha |s|^(alpha-1) exceeds
what the lagged loop tolerates: the first arrival then comes early by overshoot and s leaves the
layer again; such runs are flagged ``lag_limited`` rather than counted as evidence.

Controls: the same set-up with only k1 phi + k4 s ("linear": T grows like log s0) and only
k1 phi + k3 |s|^gamma ("finite": T grows like s0^(1-gamma)).

The full plant (the in-process simulation with a 30 g payload and raw altitude steps) is
measured in gcs.campaign.tasks: there thrust saturates for large steps and arrival is then set by
gravity or the thrust limit, not by the FxT terms (flagged ``reach_saturated``).
"""

from __future__ import annotations

import math
from dataclasses import replace

from controllers.bounds import altitude_uncertainty, reaching_bounds, simulate_reaching
from controllers.fixed_time import FixedTimeGains, FixedTimeSMC, SwitchingFunction
from controllers.jit import kernel
from controllers.laws import fxt_switching


__all__ = ["comparison_reaching", "law_gains", "sampled_lagged_reaching"]

POST_ARRIVAL_WINDOW_S = 1.0  # how long s is watched after the first arrival (lag-limited check)
SUBSTEPS = 50  # plant integration steps per control period (as in the property test)


def law_gains(law: str, switching: str):
    """The altitude gains of control-spec §4 reduced to ``law`` ("fxt", "linear", "finite")."""
    g = FixedTimeGains.altitude_default().with_switching(switching)
    if law == "linear":
        return replace(g, k2=0.0, k3=0.0)
    if law == "finite":
        return replace(g, k2=0.0, k4=0.0)
    if law != "fxt":
        raise ValueError(f"law must be fxt, linear or finite, got {law!r}")
    return g


def sampled_lagged_reaching(gains, s0: float, rho: float, d_sup: float, *, target: float, ts_s: float = 0.005,
                            tau_s: float = 0.020, t_max_s: float = 400.0) -> tuple[float, float]:
    """(first arrival time s, max |s| over the POST_ARRIVAL_WINDOW_S after it) of the comparison
    system from s(0) = s0 > 0; arrival: s <= target (target 0: the zero crossing). (inf, nan) if
    not reached within t_max_s. Explicit Euler at ts/50 with a backward-Euler lag, as the test."""
    law = FixedTimeSMC(gains)
    return lagged_reaching(law._g, float(s0), float(rho), float(d_sup), float(target), float(ts_s), float(tau_s),
                           float(t_max_s), SUBSTEPS, POST_ARRIVAL_WINDOW_S)


@kernel("UniTuple(float64, 2)(float64[::1], float64, float64, float64, float64, float64, float64, float64, int64, "
        "float64)", lazy=True)
def lagged_reaching(g, s0, rho, d_sup, target, ts_s, tau_s, t_max_s, substeps, post_window_s):
    """sampled_lagged_reaching's simulation, compiled: the law's switching term (fxt_switching on
    its constants ``g``) held over each period, ``substeps`` Euler steps of the lagged plant."""
    s = s0
    u = 0.0
    t = 0.0
    h = ts_s / substeps
    a = h / (tau_s + h)
    sign0 = math.copysign(1.0, s0)
    push = d_sup * sign0
    arrived = False
    arrival = math.inf
    post = 0.0
    while t < t_max_s:
        u_cmd = -fxt_switching(g, s)  # held over the period (ZOH)
        for _ in range(substeps):
            u += a * (u_cmd - u)
            s += h * (rho * u + push)
            t += h
            if not arrived:
                if s * sign0 <= target:
                    arrival = t
                    arrived = True
            else:
                x = abs(s)
                post = x if x > post else post  # max(post, |s|), as Python's max
        if arrived and t >= arrival + post_window_s:
            return arrival, post
    return (math.inf, math.nan) if not arrived else (arrival, post)


def comparison_reaching(law: str, switching: str, s0: float, *, payload_g: float = 30.0, ts_s: float = 0.005,
                        tau_s: float = 0.020, t_max_s: float = 400.0) -> dict:
    """One point of the evidence: measured (sampled, lagged) and ideal (continuous) reaching time,
    the post-arrival excursion, and T*/eq. 13 of the full law for the same uncertainty."""
    gains = law_gains(law, switching)
    rho, d_sup = altitude_uncertainty(0.069, payload_g / 1000.0)
    full = reaching_bounds(law_gains("fxt", switching), rho, d_sup)
    target = 0.0 if gains.switching is SwitchingFunction.SGN else gains.epsilon
    reach, post = sampled_lagged_reaching(gains, s0, rho, d_sup, target=target, ts_s=ts_s, tau_s=tau_s,
                                          t_max_s=t_max_s)
    sign0 = math.copysign(1.0, s0)
    ideal = simulate_reaching(gains, s0, rho, d_sup * sign0, dt=1e-4, law="fxt",
                              s_target=target, t_max=t_max_s)

    def fin(x):
        return float(x) if math.isfinite(x) else None

    inside = s0 <= target
    return {
        "reach_target": "zero crossing" if target == 0.0 else f"|s| <= {target:g}",
        "reach_s": 0.0 if inside else fin(reach),
        "reach_ideal_s": 0.0 if inside else fin(ideal),
        "post_arrival_max_abs_s": None if inside else fin(post),
        # s leaves the boundary layer again after arriving: outside the lag-stable range
        "lag_limited": bool(not inside and math.isfinite(post) and post > gains.epsilon),
        "inside_at_start": bool(inside),
        "t_star_s": fin(full.t_star_s), "eq13_s": fin(full.eq13_s), "polyakov_s": fin(full.polyakov_s),
        "allowance_s": ts_s + tau_s,
        "rho_min": float(rho), "d_sup": float(d_sup),
    }

"""Reaching-time bounds (control-spec §1.2, §4(b)) and the fixed-time demonstration."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from controllers.bounds import (
    ReachingBounds,
    altitude_uncertainty,
    reaching_bounds,
    reaching_time_measured,
    simulate_reaching,
    yaw_uncertainty,
)
from controllers.fixed_time import FixedTimeGains, SwitchingFunction

ALT = FixedTimeGains.altitude_default()
YAW = FixedTimeGains.yaw_default()
RHO_A, D_A = altitude_uncertainty(0.069, 0.030)


def test_uncertainty_figures_of_control_spec_section_4():
    assert RHO_A == pytest.approx(0.697, abs=5e-4)
    assert D_A == pytest.approx(3.12, abs=5e-3)
    assert D_A == pytest.approx((1 - 0.069 / 0.099) * (9.81 + 0.5))
    assert altitude_uncertainty(0.069, 0.0) == (1.0, 0.0)
    rho_y, d_y = yaw_uncertainty(0.030)
    assert rho_y == pytest.approx(0.773, abs=5e-4)
    assert d_y == pytest.approx(0.75, abs=5e-3)
    # More payload, more uncertainty.
    r10, d10 = altitude_uncertainty(0.069, 0.010)
    assert r10 > RHO_A and d10 < D_A
    with pytest.raises(ValueError):
        altitude_uncertainty(0.0, 0.03)
    with pytest.raises(ValueError):
        yaw_uncertainty(-0.01)


# §4(b): eq. 13, Polyakov (a), two-term exact, split (b), T*. The yaw 30 g row is computed with
# the rounded (0.773, 0.75) its label gives (with the unrounded yaw_uncertainty() it reads 8.27).
TABLE = [
    (ALT, 1.0, 0.0, 2.70, 2.50, 1.57, 0.70, 0.47),
    (ALT, RHO_A, D_A, 6.36, 3.59, 2.25, 2.13, 1.12),
    (YAW, 1.0, 0.0, 5.17, 4.50, 2.22, 1.04, 0.66),
    (YAW, 0.773, 0.75, 8.26, 5.82, 2.87, 1.90, 1.08),
]


@pytest.mark.parametrize("gains, rho, d, eq13, pol, two, split, tstar", TABLE)
def test_bounds_reproduce_the_reference_table(gains, rho, d, eq13, pol, two, split, tstar):
    b = reaching_bounds(gains, rho, d)
    assert isinstance(b, ReachingBounds) and b.condition_ok
    assert round(b.eq13_s, 2) == pytest.approx(eq13)
    assert round(b.polyakov_s, 2) == pytest.approx(pol)
    assert round(b.two_term_s, 2) == pytest.approx(two)
    assert round(b.split_s, 2) == pytest.approx(split)
    assert round(b.t_star_s, 2) == pytest.approx(tstar)
    # Every closed form is an upper bound of the exact T*, and eq. 13 is the loosest.
    assert b.t_star_s <= b.split_s <= b.eq13_s
    assert b.t_star_s <= b.two_term_s <= b.polyakov_s <= b.eq13_s
    assert b.kappa == pytest.approx(rho * gains.k1 - d)
    assert "T* =" in b.message


def test_closed_forms_dominate_t_star_over_random_gains():
    rng = np.random.default_rng(0)
    for _ in range(40):
        g = FixedTimeGains(
            kp=10, ki=25, k1=float(rng.uniform(0.5, 10)), k2=float(rng.uniform(0.1, 10)),
            alpha=float(rng.uniform(1.1, 3.0)), k3=float(rng.uniform(0.1, 5)),
            gamma=float(rng.uniform(0.1, 0.9)), k4=float(rng.uniform(0, 5)), epsilon=0.1,
        )
        rho = float(rng.uniform(0.5, 1.0))
        d = float(rng.uniform(0, 0.99)) * rho * g.k1
        b = reaching_bounds(g, rho, d)
        tol = 1e-9 * b.t_star_s
        assert b.t_star_s <= b.split_s + tol
        assert b.t_star_s <= b.two_term_s + tol
        assert b.two_term_s <= b.polyakov_s + tol
        assert b.split_s <= b.eq13_s + tol
        assert b.polyakov_s <= b.eq13_s + tol


def test_condition_failure_is_reported_clearly():
    b = reaching_bounds(ALT, 0.5, 3.12)
    assert not b.condition_ok and b.kappa < 0
    assert math.isinf(b.t_star_s) and math.isnan(b.eq13_s)
    assert math.isinf(b.polyakov_s) and math.isinf(b.split_s)
    assert "rho_min*k1 = 2.5 < d_sup = 3.12 m/s^2" in b.message
    assert "raise k1 to at least d_sup/rho_min = 6.24" in b.message
    # Borderline kappa = 0: eq. 13 blows up, T* (thanks to the k3 term) does not.
    b0 = reaching_bounds(ALT, 1.0, 5.0)
    assert b0.condition_ok and math.isinf(b0.eq13_s) and math.isfinite(b0.t_star_s)
    assert "rad/s^2" in reaching_bounds(YAW, 0.5, 1.0, units="rad/s^2").message


def test_no_fixed_time_bound_without_the_high_power_term():
    g = FixedTimeGains(kp=12, ki=36, k1=5, k2=0.0, alpha=1.5, k3=1, gamma=0.5, k4=2, epsilon=0.3)
    b = reaching_bounds(g)
    assert math.isinf(b.t_star_s) and math.isinf(b.polyakov_s) and "k2 = 0" in b.message


def test_invalid_uncertainty_rejected():
    with pytest.raises(ValueError, match="rho_min"):
        reaching_bounds(ALT, 0.0, 0.0)
    with pytest.raises(ValueError, match="rho_min"):
        reaching_bounds(ALT, 1.5, 0.0)
    with pytest.raises(ValueError, match="d_sup"):
        reaching_bounds(ALT, 1.0, -1.0)


def test_reaching_time_measured():
    t = np.linspace(0.0, 1.0, 101)
    s = 2.0 - 4.0 * t  # |s| <= 0.5 from t = 0.375
    assert reaching_time_measured(t, s, 0.5) == pytest.approx(0.38)
    assert reaching_time_measured(t, s, 0.5, t0=0.2) == pytest.approx(0.18)
    assert math.isnan(reaching_time_measured(t, np.full_like(t, 3.0), 0.5))
    assert reaching_time_measured(t, s, 0.5, t0=0.45) == pytest.approx(0.0)  # inside at t0
    assert math.isnan(reaching_time_measured(t, s, 0.5, t0=0.9))  # left the band before t0
    with pytest.raises(ValueError):
        reaching_time_measured(t, s[:-1], 0.5)


def _comparison_time(gains, rho, d, s0):
    """Exact reaching time of |s|' = -(kappa + k4~|s| + k2~|s|^a + k3~|s|^g) from s0 (sgn law)."""
    k = rho * gains.k1 - d

    def f(x):
        return 1.0 / (k + rho * (gains.k4 * x + gains.k2 * x**gains.alpha + gains.k3 * x**gains.gamma))

    return quad(f, 0.0, s0, limit=200)[0]


S0S = [1e-2, 1e-1, 1.0, 1e1, 1e2, 1e3, 1e4]


def test_fixed_time_reaching_is_bounded_by_t_star_over_six_decades():
    b = reaching_bounds(ALT, RHO_A, D_A)
    sgn = ALT.with_switching(SwitchingFunction.SGN)
    times = []
    for s0 in S0S:
        for sign in (1.0, -1.0):
            t_sgn = simulate_reaching(sgn, sign * s0, rho=RHO_A, d_opposing=D_A)
            t_sat = simulate_reaching(ALT, sign * s0, rho=RHO_A, d_opposing=D_A)  # to |s| <= eps
            assert t_sgn <= b.t_star_s + 2e-3
            assert t_sat <= t_sgn
            # The worst case is the comparison system itself: ODE and quadrature agree.
            assert t_sgn == pytest.approx(_comparison_time(ALT, RHO_A, D_A, s0), rel=0.02, abs=2e-3)
        times.append(t_sgn)
    assert times == sorted(times)
    assert times[-1] > 0.95 * b.t_star_s  # and the bound is tight: it plateaus just below T*


def test_linear_and_finite_time_controls_grow_with_the_initial_condition():
    lin = [simulate_reaching(ALT, s0, rho=RHO_A, d_opposing=D_A, law="linear") for s0 in (1e1, 1e2, 1e4)]
    assert lin[0] < lin[1] < lin[2]
    assert lin[2] > 3.0 * lin[0]
    assert lin[2] > 5.0 * reaching_bounds(ALT, RHO_A, D_A).t_star_s
    fin = [simulate_reaching(ALT, s0, rho=RHO_A, d_opposing=D_A, law="finite", t_max=200) for s0 in (1.0, 1e2)]
    assert fin[1] > 5.0 * fin[0]  # ~ s0^(1-gamma)


def test_simulate_reaching_edge_cases():
    assert simulate_reaching(ALT, 0.1) == 0.0  # already inside the layer
    # k1 too small for the disturbance with only a linear law: a ball is reached, not the layer.
    g = FixedTimeGains(kp=12, ki=36, k1=1.0, k2=0.0, alpha=1.5, k3=0.0, gamma=0.5, k4=1.0, epsilon=0.1)
    assert math.isinf(simulate_reaching(g, 5.0, d_opposing=3.0, t_max=5.0))
    with pytest.raises(ValueError, match="law"):
        simulate_reaching(ALT, 1.0, law="quadratic")

"""The fixed-time property, shown honestly on a sampled, lagged, disturbed sliding variable.

Plant of the comparison system: s' = rho * u + d, where u is the law's switching command sampled at
200 Hz (zero-order hold) and passed through the 20 ms first-order motor lag, rho = rho_min of the
30 g payload and d the worst-case disturbance pushing s away from the surface. "Reached" is the
first time s reaches or crosses 0. Theorem 1 bounds this by T* for the continuous, unlagged system;
sampling and lag may add about one period plus the lag, no more (control-spec §1.2 caveats).
"""

import math

import pytest

from controllers.bounds import altitude_uncertainty, reaching_bounds
from controllers.fixed_time import FixedTimeGains, FixedTimeSMC, SwitchingFunction

TS = 0.005  # control period (s)
TAU_M = 0.020  # motor lag (s)
SUBSTEPS = 50  # plant integration steps per control period


def reaching_time(law: FixedTimeSMC, s0: float, rho: float, d_sup: float, t_max: float = 60.0) -> float:
    s, u_lagged, t = s0, 0.0, 0.0
    h = TS / SUBSTEPS
    alpha = h / (TAU_M + h)
    sign0 = math.copysign(1.0, s0)
    while t < t_max:
        u_cmd = -law.switching_term(s)  # held over the period
        for _ in range(SUBSTEPS):
            u_lagged += alpha * (u_cmd - u_lagged)
            s += h * (rho * u_lagged + d_sup * sign0)  # worst case: d pushes away from the surface
            t += h
            if s * sign0 <= 0.0:
                return t
    return math.inf


@pytest.fixture(scope="module")
def case_30g():
    gains = FixedTimeGains.altitude_default().with_switching(SwitchingFunction.SGN)
    rho, d_sup = altitude_uncertainty(0.069, 0.030)
    bounds = reaching_bounds(gains, rho, d_sup)
    assert bounds.condition_ok
    return gains, rho, d_sup, bounds


S0_DECADES = [1e-3, 1e-2, 1e-1, 1.0, 10.0, 40.0]  # 4.6 decades, all inside the lag-stable range


@pytest.mark.parametrize("s0", S0_DECADES)
def test_fixed_time_law_reaches_within_t_star_plus_one_period_and_the_lag(case_30g, s0):
    gains, rho, d_sup, bounds = case_30g
    t_reach = reaching_time(FixedTimeSMC(gains), s0, rho, d_sup)
    assert t_reach <= bounds.t_star_s + TS + TAU_M
    # and from the other side of the surface too
    assert reaching_time(FixedTimeSMC(gains), -s0, rho, d_sup) <= bounds.t_star_s + TS + TAU_M


def test_reaching_time_plateaus_while_the_linear_law_keeps_growing(case_30g):
    gains, rho, d_sup, bounds = case_30g
    fxt_times = [reaching_time(FixedTimeSMC(gains), s0, rho, d_sup) for s0 in S0_DECADES]
    # the fixed-time law's time saturates: the last decade adds little
    assert fxt_times[-1] - fxt_times[-3] < 0.5 * bounds.t_star_s
    linear = FixedTimeGains(kp=gains.kp, ki=gains.ki, k1=gains.k1, k2=0.0, alpha=gains.alpha, k3=0.0,
                            gamma=gains.gamma, k4=gains.k4, epsilon=gains.epsilon, switching=SwitchingFunction.SGN)
    lin_times = [reaching_time(FixedTimeSMC(linear), s0, rho, d_sup) for s0 in (1.0, 10.0, 100.0, 1000.0)]
    assert all(b > a + 0.5 for a, b in zip(lin_times, lin_times[1:])), lin_times  # ~log(s0) growth
    assert lin_times[-1] > 3.0 * bounds.t_star_s

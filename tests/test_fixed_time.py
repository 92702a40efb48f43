"""FixedTimeSMC: gains, switching shapes, the law, anti-windup, bumpless switch, closed loop."""

from __future__ import annotations

import math
import random

import pytest

from controllers.fixed_time import FixedTimeGains, FixedTimeSMC, SwitchingFunction
from controllers.pid import PidAxis, PidGains

G = 9.81
M0 = 0.069  # the controller's nominal mass (kg)
T_MAX = 2.0 * M0 * G  # control-spec §4 thrust range (N)


def _gains(**kw: float) -> FixedTimeGains:
    base = dict(kp=12.0, ki=36.0, k1=5.0, k2=4.0, alpha=1.5, k3=1.0, gamma=0.5, k4=2.0, epsilon=0.3125)
    base.update(kw)
    return FixedTimeGains(**base)


# ---- gains ------------------------------------------------------------------------------------

@pytest.mark.parametrize(
    "bad, match",
    [
        (dict(kp=0.0), "kp"), (dict(kp=-1.0), "kp"), (dict(ki=0.0), "ki"), (dict(kp=math.nan), "kp"),
        (dict(ki=math.inf), "ki"), (dict(k1=-0.1), "k1"), (dict(k2=-1.0), "k2"), (dict(k3=-1.0), "k3"),
        (dict(k4=-1.0), "k4"), (dict(gamma=0.0), "gamma"), (dict(gamma=-0.5), "gamma"),
        (dict(gamma=1.0), "gamma"), (dict(alpha=1.0), "alpha"), (dict(alpha=0.5), "alpha"),
        (dict(epsilon=0.0), "epsilon"), (dict(epsilon=math.nan), "epsilon"), (dict(switching="relay"), "switching"),
    ],
)
def test_gain_validation_rejects_bad_values(bad, match):
    with pytest.raises(ValueError, match=match):
        _gains(**bad)


def test_default_gains_are_the_control_spec_ones():
    a = FixedTimeGains.altitude_default()
    assert (a.kp, a.ki, a.k1, a.k2, a.alpha, a.k3, a.gamma, a.k4, a.epsilon) == (
        12, 36, 5.0, 4.0, 1.5, 1.0, 0.5, 2.0, 0.3125)
    assert a.switching is SwitchingFunction.SAT
    assert a.layer_gain == pytest.approx(18.0)
    y = FixedTimeGains.yaw_default()
    assert (y.k1, y.k3, y.epsilon) == (1.5, 0.5, 0.094)
    m = FixedTimeGains.pid_matched(a)
    assert (m.k1, m.k2, m.k3, m.k4) == (0.0, 0.0, 0.0, pytest.approx(18.0))
    assert (m.kp, m.ki) == (12, 36)
    s = a.with_switching("sgn")
    assert s.switching is SwitchingFunction.SGN and a.switching is SwitchingFunction.SAT
    assert _gains(switching="sigmoid").switching is SwitchingFunction.SIGMOID


# ---- switching shapes -----------------------------------------------------------------------

def _k1_only(sw: SwitchingFunction) -> FixedTimeSMC:
    return FixedTimeSMC(_gains(k2=0.0, k3=0.0, k4=0.0, k1=2.0, epsilon=0.5, switching=sw))


def test_sat_shape_is_linear_in_the_layer_and_k1_outside():
    c = _k1_only(SwitchingFunction.SAT)
    assert c.switching_term(0.25) == pytest.approx(1.0)  # k1 * s/eps
    assert c.switching_term(-0.1) == pytest.approx(-0.4)
    assert c.switching_term(0.5) == pytest.approx(2.0)
    assert c.switching_term(7.0) == pytest.approx(2.0)
    assert c.switching_term(-7.0) == pytest.approx(-2.0)
    assert c.switching_term(0.0) == 0.0


def test_sgn_shape_is_a_relay():
    c = _k1_only(SwitchingFunction.SGN)
    assert c.switching_term(1e-9) == 2.0
    assert c.switching_term(-1e-9) == -2.0
    assert c.switching_term(100.0) == 2.0
    assert c.switching_term(0.0) == 0.0


def test_sigmoid_shape():
    c = _k1_only(SwitchingFunction.SIGMOID)
    assert c.switching_term(0.5) == pytest.approx(1.0)  # k1 * eps/(2 eps)
    assert c.switching_term(-1.5) == pytest.approx(-1.5)
    assert 1.99 < c.switching_term(1e3) < 2.0


@pytest.mark.parametrize("sw", list(SwitchingFunction))
def test_full_switching_term_is_odd_and_monotone(sw):
    c = FixedTimeSMC(_gains(switching=sw))
    xs = [x / 100.0 for x in range(-500, 501)]
    vals = [c.switching_term(x) for x in xs]
    assert all(b >= a for a, b in zip(vals, vals[1:]))
    for x in (0.01, 0.3, 1.0, 42.0):
        assert c.switching_term(-x) == pytest.approx(-c.switching_term(x))
    # Far from the surface the power terms dominate: k2 |s|^alpha.
    assert c.switching_term(100.0) == pytest.approx(5 + 200 + 4 * 1000 + 10, rel=1e-5)


# ---- the law ---------------------------------------------------------------------------------

def test_update_matches_eq9_with_feed_forward():
    g = _gains()
    c = FixedTimeSMC(g, integral0=0.01)
    e, ed, ra, f1 = 0.2, -0.3, 0.7, -0.4
    v = c.update(e, ed, ra, 0.005, f1=f1)
    s = 12 * e + ed + 36 * 0.01
    sw = 5 * min(1.0, s / 0.3125) + 2 * s + 4 * abs(s) ** 1.5 + 1 * abs(s) ** 0.5
    assert c.s == pytest.approx(s)
    assert v == pytest.approx(ra - f1 - 12 * ed - 36 * e - sw)
    assert c.integral == pytest.approx(0.01 + e * 0.005)
    assert not c.saturated and c.v_unclamped == v


def test_sign_above_the_reference_commands_down():
    c = FixedTimeSMC(FixedTimeGains.altitude_default())
    assert c.update(0.1, 0.0, 0.0, 0.005) < 0  # h above h_r -> decelerate
    c.reset()
    assert c.update(-0.1, 0.0, 0.0, 0.005) > 0


def test_anti_windup_freezes_the_integral_when_integrating_would_deepen_saturation():
    c = FixedTimeSMC(FixedTimeGains.altitude_default())
    # Far below the reference (e < 0): wants a large climb, clamped high.
    v = c.update(-2.0, 0.0, 0.0, 0.005, v_min=-G, v_max=9.81)
    assert v == 9.81 and c.saturated and c.v_unclamped > 9.81
    assert c.integral == 0.0
    for _ in range(100):
        c.update(-2.0, 0.0, 0.0, 0.005, v_min=-G, v_max=9.81)
    assert c.integral == 0.0
    # Clamped high while e > 0 (unwinding direction): integrates.
    c.reset(integral0=-1.0)
    c.update(0.05, 0.0, 0.0, 0.005, v_min=-G, v_max=1.0)
    assert c.saturated and c.integral == pytest.approx(-1.0 + 0.05 * 0.005)
    # Clamped low and e > 0: frozen; e < 0: integrates.
    c.reset()
    c.update(2.0, 0.0, 0.0, 0.005, v_min=-G, v_max=9.81)
    assert c.saturated and c.integral == 0.0
    c.reset(integral0=1.0)
    c.update(-0.05, 0.0, 0.0, 0.005, v_min=-1.0, v_max=9.81)
    assert c.saturated and c.integral == pytest.approx(1.0 - 0.05 * 0.005)
    # Unclamped: integrates.
    c.reset()
    c.update(0.01, 0.0, 0.0, 0.005, v_min=-G, v_max=9.81)
    assert not c.saturated and c.integral == pytest.approx(0.01 * 0.005)


def test_bad_dt_and_integral_rejected():
    c = FixedTimeSMC(FixedTimeGains.altitude_default())
    with pytest.raises(ValueError, match="dt"):
        c.update(0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="integral0"):
        c.reset(math.nan)
    with pytest.raises(TypeError):
        FixedTimeSMC(PidGains.altitude_tuned())  # type: ignore[arg-type]


CASES = [(0.3, -0.2, 0.1, 0.0), (-1.5, 0.8, 0.0, 0.2), (0.0, 0.0, 0.0, 0.0)]


@pytest.mark.parametrize("sw", [SwitchingFunction.SAT, SwitchingFunction.SIGMOID])
@pytest.mark.parametrize("v_target", [-9.0, -1.0, 0.0, 0.3, 4.0, 50.0])
def test_bumpless_init_reproduces_v_target(sw, v_target):
    c = FixedTimeSMC(FixedTimeGains.altitude_default().with_switching(sw))
    for e, ed, ra, f1 in CASES:
        c.bumpless_init(v_target, e, ed, ra, f1)
        assert c.update(e, ed, ra, 0.005, f1=f1) == pytest.approx(v_target, abs=1e-9)


@pytest.mark.parametrize("v_target", [-9.0, -1.0, 0.0, 0.3, 4.0, 50.0])
def test_bumpless_init_with_sgn_is_exact_outside_the_relay_gap(v_target):
    """The sgn term jumps by 2 k1 at s = 0: targets needing a term inside (-k1, k1) minus {0}
    are reproduced to within k1, the others exactly."""
    c = FixedTimeSMC(FixedTimeGains.altitude_default().with_switching("sgn"))
    for e, ed, ra, f1 in CASES:
        needed = ra - f1 - 12 * ed - 36 * e - v_target
        c.bumpless_init(v_target, e, ed, ra, f1)
        v = c.update(e, ed, ra, 0.005, f1=f1)
        if needed == 0.0 or abs(needed) > 5.0:
            assert v == pytest.approx(v_target, abs=1e-9)
        else:
            assert abs(v - v_target) <= 5.0


def test_bumpless_init_with_a_bounded_term_gets_as_close_as_possible():
    c = FixedTimeSMC(_gains(k2=0.0, k3=0.0, k4=0.0))  # |switching term| <= k1 = 5
    c.bumpless_init(1.0, 0.0, 0.0, 0.0)  # needs term = -1: inside the layer, exact
    assert c.update(0.0, 0.0, 0.0, 0.005) == pytest.approx(1.0)
    c.bumpless_init(20.0, 0.0, 0.0, 0.0)  # needs term = -20: only -5 is available
    assert c.update(0.0, 0.0, 0.0, 0.005) == pytest.approx(5.0)


def test_bumpless_switch_from_pid_has_no_jump():
    pid = PidAxis(PidGains.altitude_tuned())
    for k in range(40):
        v_pid = pid.update(-0.2 + 0.004 * k, 0.3, 0.0, 0.005)
    fxt = FixedTimeSMC(FixedTimeGains.altitude_default())
    e, ed = -0.2 + 0.004 * 40, 0.3
    v_pid = pid.update(e, ed, 0.0, 0.005)
    fxt.bumpless_init(v_pid, e, ed, 0.0)
    assert fxt.update(e, ed, 0.0, 0.005) == pytest.approx(v_pid)


def test_pid_matched_equals_the_equivalent_pid_step_by_step():
    """The FxT law with k1..k3 = 0 is a PID: Kp = ki + K kp, Kd = kp + K, Ki = K ki."""
    fx = FixedTimeSMC(FixedTimeGains.pid_matched(FixedTimeGains.altitude_default()))
    pg = PidGains.from_surface(12.0, 36.0, 18.0)
    assert (pg.kp, pg.kd, pg.ki) == (pytest.approx(252.0), pytest.approx(30.0), pytest.approx(648.0))
    pid = PidAxis(pg)
    rng = random.Random(3)
    for _ in range(500):
        e, ed, ra = rng.uniform(-1, 1), rng.uniform(-2, 2), rng.uniform(-1, 1)
        a = fx.update(e, ed, ra, 0.005, v_min=-G, v_max=8.0, f1=0.1)
        b = pid.update(e, ed, ra, 0.005, v_min=-G, v_max=8.0, f1=0.1)
        assert a == pytest.approx(b, rel=1e-12, abs=1e-12)
        assert fx.saturated == pid.saturated
        assert fx.integral == pytest.approx(pid.integral, abs=1e-12)


def test_sat_law_inside_its_layer_is_pid_matched():
    """k2 = k3 = 0: for |s| < eps the sat law is linear with K = k1/eps + k4 (control-spec §3)."""
    base = _gains(k2=0.0, k3=0.0)
    fx = FixedTimeSMC(base)
    mt = FixedTimeSMC(FixedTimeGains.pid_matched(base))
    rng = random.Random(5)
    n_inside = 0
    for _ in range(300):
        e, ed = rng.uniform(-0.01, 0.01), rng.uniform(-0.1, 0.1)
        a = fx.update(e, ed, 0.0, 0.005)
        b = mt.update(e, ed, 0.0, 0.005)
        assert abs(fx.s) < base.epsilon
        n_inside += 1
        assert a == pytest.approx(b, rel=1e-12, abs=1e-12)
    assert n_inside == 300


# ---- closed loop on a lagged double integrator -----------------------------------------------

def run_altitude(gains, rho=0.697, t_end=6.0, step=0.5, rate=200.0, lag=0.02, sub=5):
    """The controller thrusts T = m0 (g + v) into a plant of mass m0/rho, so h'' = rho (g + v) - g:
    an unknown ~30 % input-gain loss plus the matching gravity mismatch (rho = 0.697 is 30 g on
    69 g, control-spec §4). 20 ms first-order thrust lag, ZOH at 200 Hz, one-sample measurement
    delay, thrust in [0, T_max]. Hover at 0.5 m on nominal thrust, raw step to 0.5 + step."""
    dt = 1.0 / rate
    h_ = dt / sub
    m = M0 / rho
    c = FixedTimeSMC(gains)
    h, vh, t_act = 0.5, 0.0, M0 * G
    meas = (h, vh)
    href = 0.5 + step
    ts, hs, thr, ss = [], [], [], []
    v_max = T_MAX / M0 - G
    for k in range(int(t_end * rate)):
        mh, mv = meas  # one-sample delay
        meas = (h, vh)
        v = c.update(mh - href, mv, 0.0, dt, v_min=-G, v_max=v_max)
        t_cmd = min(T_MAX, max(0.0, M0 * (G + v)))
        for _ in range(sub):
            t_act += (t_cmd - t_act) * h_ / lag
            vh += (t_act / m - G) * h_
            h += vh * h_
        ts.append((k + 1) * dt)
        hs.append(h)
        thr.append(t_cmd)
        ss.append(c.s)
    return ts, hs, thr, ss


def _tv(x: list[float], duration: float) -> float:
    return sum(abs(b - a) for a, b in zip(x, x[1:])) / duration


def test_fxt_sat_tracks_a_step_with_30_percent_gain_loss_and_no_steady_state_error():
    ts, hs, thr, ss = run_altitude(FixedTimeGains.altitude_default())
    final = hs[-200:]  # last second
    assert max(abs(x - 1.0) for x in final) < 1e-3
    assert max(hs) < 1.0 + 0.5 * 0.3  # overshoot < 30 %
    # Settles within 2 cm in a few seconds.
    late = [t for t, x in zip(ts, hs) if abs(x - 1.0) > 0.02]
    assert late and late[-1] < 3.0
    # Hover thrust of the true mass is found: T -> m g = m0 g / rho.
    assert thr[-1] == pytest.approx(M0 * G / 0.697, rel=1e-3)


def test_sgn_chatters_and_sat_does_not():
    _, hs_sat, thr_sat, _ = run_altitude(FixedTimeGains.altitude_default())
    _, hs_sgn, thr_sgn, _ = run_altitude(FixedTimeGains.altitude_default().with_switching("sgn"))
    tv_sat = _tv(thr_sat, 6.0)
    tv_sgn = _tv(thr_sgn, 6.0)
    assert tv_sgn >= 10.0 * tv_sat
    # The relay keeps switching in steady state: thrust swings by a large fraction of hover.
    tail = thr_sgn[-200:]
    assert max(tail) - min(tail) > 0.2 * M0 * G
    tail_sat = thr_sat[-200:]
    assert max(tail_sat) - min(tail_sat) < 0.01 * M0 * G

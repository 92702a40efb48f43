"""PidGains / PidAxis: validation, pole placement, the law, anti-windup, filter, closed loop."""

from __future__ import annotations

import math

import pytest

from controllers.pid import PidAxis, PidGains


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(kp=-1.0), "kp"), (dict(ki=math.nan), "ki"), (dict(kd=math.inf), "kd"),
        (dict(integral_limit=0.0), "integral_limit"), (dict(integral_limit=math.nan), "integral_limit"),
        (dict(output_min=1.0, output_max=1.0), "output_min"), (dict(output_min=2.0, output_max=1.0), "output_min"),
        (dict(output_max=math.nan), "output_max"), (dict(derivative_filter_hz=0.0), "derivative_filter_hz"),
        (dict(derivative_filter_hz=-5.0), "derivative_filter_hz"),
    ],
)
def test_gain_validation(kw, match):
    base = dict(kp=1.0, ki=1.0, kd=1.0)
    base.update(kw)
    with pytest.raises(ValueError, match=match):
        PidGains(**base)


def test_pole_placement_and_named_gains():
    a = PidGains.altitude_tuned()
    assert (a.kp, a.kd, a.ki) == (pytest.approx(243), pytest.approx(27), pytest.approx(729))
    y = PidGains.yaw_tuned()
    assert (y.kp, y.kd, y.ki) == (pytest.approx(147), pytest.approx(21), pytest.approx(343))
    c = PidGains.from_poles(2.0, 3 + 4j, 3 - 4j)  # (l+2)(l^2+6l+25) = l^3 + 8 l^2 + 37 l + 50
    assert (c.kd, c.kp, c.ki) == (pytest.approx(8), pytest.approx(37), pytest.approx(50))
    with pytest.raises(ValueError, match="conjugate"):
        PidGains.from_poles(2.0, 3 + 4j, 3 + 4j)
    with pytest.raises(ValueError, match="positive real part"):
        PidGains.from_poles(-1.0, 2.0, 3.0)
    m = PidGains.from_surface(12, 36, 18)
    assert (m.kp, m.kd, m.ki) == (252, 30, 648)
    p = PidGains.position_default()
    assert p.output_max < math.inf and p.output_min == -p.output_max
    assert p.with_limits(output_max=2.0).output_max == 2.0 and p.output_max == 4.5


def test_update_is_eq3_corrected_negative_feedback():
    ax = PidAxis(PidGains(kp=4.0, ki=2.0, kd=3.0), integral0=0.5)
    v = ax.update(0.2, -0.1, 0.7, 0.01, f1=0.3)
    assert v == pytest.approx(0.7 - 0.3 - 4 * 0.2 - 3 * (-0.1) - 2 * 0.5)
    assert ax.integral == pytest.approx(0.5 + 0.2 * 0.01)
    assert ax.s == pytest.approx(-0.1 + (4 / 3) * 0.2 + (2 / 3) * 0.5)
    # Above the reference -> negative command (E3: the printed law is positive feedback).
    ax.reset()
    assert ax.update(1.0, 0.0, 0.0, 0.01) < 0
    pd = PidAxis(PidGains(kp=1.0, ki=0.0, kd=0.0))
    pd.update(0.3, 0.0, 0.0, 0.01)
    assert pd.s == 0.3  # no kd: the surface is e


def test_anti_windup_and_limits():
    g = PidGains(kp=10.0, ki=5.0, kd=1.0, integral_limit=0.05, output_min=-2.0, output_max=3.0)
    ax = PidAxis(g)
    for _ in range(50):  # far below the reference: clamped high, e < 0 -> frozen
        v = ax.update(-1.0, 0.0, 0.0, 0.01)
    assert v == 3.0 and ax.saturated and ax.v_unclamped == pytest.approx(10.0) and ax.integral == 0.0
    v = ax.update(-1.0, 0.0, 0.0, 0.01, v_max=1.0)  # per-call limit tighter than output_max
    assert v == 1.0
    for _ in range(50):  # far above: clamped low, e > 0 -> frozen
        assert ax.update(1.0, 0.0, 0.0, 0.01) == -2.0
    assert ax.integral == 0.0
    for _ in range(1000):  # unclamped: integrates, but |I| <= integral_limit
        ax.update(0.01, 0.0, 0.0, 0.01)
    assert ax.integral == pytest.approx(0.05)
    ax.reset(integral0=-0.3)
    assert ax.integral == pytest.approx(-0.05)  # clipped
    with pytest.raises(ValueError, match="dt"):
        ax.update(0.0, 0.0, 0.0, -0.01)


def test_derivative_filter_when_no_rate_is_given():
    dt = 0.005
    ax = PidAxis(PidGains(kp=0.0, ki=0.0, kd=1.0, derivative_filter_hz=20.0))
    assert ax.update(0.0, None, 0.0, dt) == 0.0  # first sample: no rate yet
    v = 0.0
    for k in range(1, 200):
        v = ax.update(0.5 * k * dt, None, 0.0, dt)  # e ramps at 0.5 /s
    assert ax.e_dot == pytest.approx(0.5, rel=1e-6)
    assert v == pytest.approx(-0.5, rel=1e-6)
    # The filter smooths an alternating (noise) component: unfiltered it passes at full size.
    raw = PidAxis(PidGains(kp=0.0, ki=0.0, kd=1.0))
    filt = PidAxis(PidGains(kp=0.0, ki=0.0, kd=1.0, derivative_filter_hz=5.0))
    amp_raw = amp_f = 0.0
    for k in range(400):
        e = 1e-3 * (1 if k % 2 else -1)
        r, f = raw.update(e, None, 0.0, dt), filt.update(e, None, 0.0, dt)
        if k > 200:
            amp_raw, amp_f = max(amp_raw, abs(r)), max(amp_f, abs(f))
    assert amp_f < 0.1 * amp_raw


def test_bumpless_init():
    ax = PidAxis(PidGains.altitude_tuned())
    ax.bumpless_init(1.7, 0.1, -0.2, 0.3, 0.05)
    assert ax.update(0.1, -0.2, 0.3, 0.005, f1=0.05) == pytest.approx(1.7)
    ax.bumpless_init(-0.4, 0.2, None, 0.0)
    assert ax.update(0.2, None, 0.0, 0.005) == pytest.approx(-0.4)


def _step(gains, rate=200.0, lag=0.02, t_end=15.0, sub=5):
    """1 m step on x'' = u_lag (20 ms first-order lag), one-sample measurement delay."""
    dt = 1.0 / rate
    h = dt / sub
    ax = PidAxis(gains)
    x = v = u = 0.0
    meas = (0.0, 0.0)
    xs = []
    for _ in range(int(t_end * rate)):
        mx, mv = meas
        meas = (x, v)
        c = ax.update(mx - 1.0, mv, 0.0, dt)
        for _ in range(sub):
            u += (c - u) * h / lag
            v += u * h
            x += v * h
        xs.append(x)
    return xs, dt


def test_position_default_settles_a_1m_step_without_10_percent_overshoot():
    xs, dt = _step(PidGains.position_default())
    assert max(xs) < 1.10
    late = [k * dt for k, x in enumerate(xs) if abs(x - 1.0) > 0.02]
    assert late[-1] < 6.0
    assert abs(xs[-1] - 1.0) < 0.02  # the slow integral pole (-0.026) creeps the last 1-2 %


def test_altitude_tuned_pid_is_stable_with_lag_and_delay():
    xs, dt = _step(PidGains.altitude_tuned(), t_end=4.0)
    assert abs(xs[-1] - 1.0) < 1e-3
    assert max(xs) < 1.4

"""Metrics on analytic signals with known answers."""

import math

import numpy as np
import pytest

from controllers import metrics as M

DT = 1e-3


def test_integrals_and_rms():
    t = np.arange(0.0, 2.0 + DT / 2, DT)
    e = np.full_like(t, -0.5)
    assert M.iae(t, e) == pytest.approx(1.0)
    assert M.ise(t, e) == pytest.approx(0.5)
    assert M.itae(t, e, t0=0.0) == pytest.approx(0.5 * 2.0 ** 2 / 2)  # int_0^2 0.5 t dt
    assert M.itae(t, e, t0=1.0) == pytest.approx(0.25, rel=1e-3)
    s = np.sin(2 * math.pi * t)
    assert M.rms(s) == pytest.approx(1 / math.sqrt(2), rel=1e-3)
    assert M.rms(s, t) == pytest.approx(1 / math.sqrt(2), rel=1e-6)
    assert M.max_abs(-3 * s) == pytest.approx(3.0, rel=1e-6)
    assert M.effort_l2(t, 2 + s) == pytest.approx(1.0, rel=1e-4)  # int_0^2 sin^2 = 1


def test_first_order_settling_time_is_tau_ln50():
    tau = 0.3
    t = np.arange(0.0, 5.0, DT)
    y = 1.0 - np.exp(-t / tau)
    assert M.settling_time(t, y, 1.0, 0.02, 0.0) == pytest.approx(tau * math.log(50), abs=1e-5)
    # shifted event: measured from the event time
    y2 = np.where(t < 1.0, 0.0, 1.0 - np.exp(-(t - 1.0) / tau))
    assert M.settling_time(t, y2, 1.0, 0.02, 1.0) == pytest.approx(tau * math.log(50), abs=1e-5)
    assert M.settling_time(t, np.ones_like(t), 1.0, 0.02, 0.0) == 0.0
    assert math.isnan(M.settling_time(t, y * 0.5, 1.0, 0.02, 0.0))  # never gets there
    assert math.isnan(M.settling_time(t, y, 1.0, 0.02, 10.0))  # empty window


def test_overshoot_of_second_order_response():
    zeta, wn = 0.3, 5.0
    wd = wn * math.sqrt(1 - zeta ** 2)
    t = np.arange(0.0, 6.0, DT)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2) * np.sin(wd * t))
    expected = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2))
    assert M.overshoot_pct(t, 0.5 + 0.5 * y, 0.5, 1.0, 0.0) == pytest.approx(expected, rel=1e-3)
    # downward step: overshoot measured in the step's direction
    assert M.overshoot_pct(t, 1.0 - 0.5 * y, 1.0, 0.5, 0.0) == pytest.approx(expected, rel=1e-3)
    # first-order response never overshoots
    assert M.overshoot_pct(t, 1 - np.exp(-t), 0.0, 1.0, 0.0) == 0.0
    assert math.isnan(M.overshoot_pct(t, y, 1.0, 1.0, 0.0))


def test_sse_sag_recovery():
    t = np.arange(0.0, 10.0, DT)
    e = np.where(t < 5.0, 0.0, -0.03 * np.exp(-(t - 5.0) / 0.2))
    sag, rec = M.sag_and_recovery(t, e, 5.0, band_abs=0.01)
    assert sag == pytest.approx(0.03, rel=1e-6)
    assert rec == pytest.approx(0.2 * math.log(3.0), abs=1e-5)
    assert M.sag_and_recovery(t, np.zeros_like(t), 5.0) == (0.0, 0.0)
    assert math.isnan(M.sag_and_recovery(t, e - 0.02, 5.0)[1])
    assert all(math.isnan(v) for v in M.sag_and_recovery(t, e, 11.0))
    assert M.steady_state_error(t, e + 0.004, 2.0) == pytest.approx(0.004, abs=1e-9)


def test_total_variation_of_sine_is_4Af():
    A, f = 0.3, 2.0
    t = np.arange(0.0, 5.0 + DT / 2, DT)
    assert M.total_variation_per_s(t, A * np.sin(2 * math.pi * f * t)) == pytest.approx(4 * A * f, rel=1e-4)


def test_power_above_5hz_and_chattering_frequency():
    t = np.arange(0.0, 10.0, 0.005)  # 200 Hz
    frac10, p10 = M.power_above_hz(t, 0.2 * np.sin(2 * math.pi * 10 * t))
    assert frac10 == pytest.approx(1.0, abs=1e-3)
    assert p10 == pytest.approx(0.02, rel=0.05)  # mean square of 0.2 sin
    frac1, _ = M.power_above_hz(t, np.sin(2 * math.pi * 1 * t) + 0.5 * t)  # trend removed
    assert frac1 < 1e-3
    u = 0.68 + 0.3 * np.sin(2 * math.pi * 0.1 * t) + 0.05 * np.sin(2 * math.pi * 10.3 * t)
    assert M.chattering_frequency_hz(t, u) == pytest.approx(10.3, abs=0.03)
    # non-uniform sampling is resampled
    tj = np.sort(t + np.random.default_rng(0).uniform(-1e-3, 1e-3, t.size))
    assert M.chattering_frequency_hz(tj, np.sin(2 * math.pi * 10.3 * tj)) == pytest.approx(10.3, abs=0.05)
    assert M.power_above_hz(t, np.full_like(t, 3.0)) == (0.0, 0.0)


def test_duty_and_reaching():
    assert M.saturation_duty([0, 1, 1, 0]) == 0.5
    t = np.arange(0.0, 3.0, DT)
    s = 2.0 * np.exp(-t)
    assert M.first_entry_time(t, s, 0.5, 0.0) == pytest.approx(math.log(4.0), abs=DT)
    assert M.first_entry_time(t, s, 0.5, 2.0) == 0.0
    assert math.isnan(M.first_entry_time(t, s + 1.0, 0.5, 0.0))


@pytest.mark.parametrize("n", [0, 1])
def test_short_data_gives_nan_not_errors(n):
    t = np.arange(n, dtype=float)
    x = np.ones(n)
    for v in (M.iae(t, x), M.ise(t, x), M.itae(t, x), M.total_variation_per_s(t, x), M.effort_l2(t, x),
              M.chattering_frequency_hz(t, x), *M.power_above_hz(t, x)):
        assert math.isnan(v)
    if n == 0:
        for v in (M.rms(x), M.max_abs(x), M.saturation_duty(x), M.steady_state_error(t, x, 2.0),
                  M.settling_time(t, x, 1.0, 0.1, 0.0), M.overshoot_pct(t, x, 0.0, 1.0, 0.0),
                  M.first_entry_time(t, x, 1.0)):
            assert math.isnan(v)


def test_mismatched_lengths_raise():
    with pytest.raises(ValueError, match="lengths"):
        M.iae([0.0, 1.0], [1.0])

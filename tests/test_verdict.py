"""The flight-quality verdict (controllers/verdict.py): ok / degraded / failed with reasons."""

import math

import numpy as np
import pytest

from controllers.verdict import DEGRADED, FAILED, OK, QualityLimits, judge, oscillations


def _metrics(**over):
    m = {
        "altitude": {"rms_m": 0.0003, "max_abs_m": 0.002, "overshoot_pct": None, "settle_s": None},
        "yaw": {"rms_deg": 0.02, "max_abs_deg": 0.05, "overshoot_pct": None, "settle_s": None},
        "thrust_saturation_duty": 0.0,
        "oscillation": {"thrust_hz": 0.9, "thrust_amplitude_norm": 0.005, "yaw_hz": 1.5, "yaw_amplitude_deg": 0.02},
    }
    for k, v in over.items():
        if isinstance(v, dict):
            m[k] = {**m[k], **v}
        else:
            m[k] = v
    return m


def test_a_clean_flight_is_ok():
    v = judge(_metrics(), QualityLimits())
    assert v.outcome == OK and v.reasons == () and v.ok


def test_a_failure_is_failed_whatever_the_metrics():
    v = judge(_metrics(), QualityLimits(), failure="crashed")
    assert v.outcome == FAILED and v.reasons == ("crashed",)


def test_px4_sitl_first_round_flight_is_degraded_with_every_reason():
    # the figures issue 16 measured on PX4 SIH hover: rms 25 mm, yaw 37 deg, 65 % saturated,
    # thrust banging 0 <-> 1 at 2.2 Hz, yaw swinging at 0.28 Hz
    m = _metrics(altitude={"rms_m": 0.025, "max_abs_m": 0.676}, yaw={"rms_deg": 37.0},
                 thrust_saturation_duty=0.65,
                 oscillation={"thrust_hz": 2.2, "thrust_amplitude_norm": 0.64, "yaw_hz": 0.28, "yaw_amplitude_deg": 55.0})
    v = judge(m, QualityLimits())
    assert v.outcome == DEGRADED
    text = " | ".join(v.reasons)
    for word in ("altitude rms 25 mm > 10 mm", "altitude max |e| 676 mm", "yaw rms 37 deg > 1 deg",
                 "thrust saturated 65 % of the time", "thrust limit cycle 64 % thrust > 5 % thrust at 2.20 Hz",
                 "yaw limit cycle 55 deg > 2 deg at 0.28 Hz"):
        assert word in text, (word, text)


def test_overrides_switch_checks_off_and_reject_unknown_keys():
    m = _metrics(altitude={"rms_m": 0.07, "max_abs_m": 0.5, "overshoot_pct": 14.0, "settle_s": 1.2},
                 thrust_saturation_duty=0.04)
    assert judge(m, QualityLimits()).outcome == DEGRADED
    step = QualityLimits().with_overrides({"altitude_rms_m": None, "altitude_max_m": None,
                                           "thrust_saturation_duty": 0.1})
    assert judge(m, step).outcome == OK
    with pytest.raises(ValueError, match="unknown quality key"):
        QualityLimits().with_overrides({"altitude_rms": 1})
    with pytest.raises(ValueError, match="finite number >= 0 or null"):
        QualityLimits().with_overrides({"yaw_rms_deg": -1})
    with pytest.raises(ValueError, match="finite number >= 0 or null"):
        QualityLimits(yaw_rms_deg=math.nan)


def test_an_unsettled_step_is_degraded():
    m = _metrics(altitude={"overshoot_pct": 30.0, "settle_s": None})
    v = judge(m, QualityLimits())
    assert v.outcome == DEGRADED and "altitude step did not settle" in v.reasons[0]
    assert judge(m, QualityLimits(require_settled=False)).outcome == OK


def test_oscillations_see_a_limit_cycle_not_a_transient():
    t = np.arange(0.0, 20.0, 0.005)
    bang = (np.sin(2 * math.pi * 2.2 * t) > 0).astype(float)  # thrust 0 <-> 1
    cycle = np.radians(60.0) * np.sin(2 * math.pi * 0.28 * t)
    o = oscillations(t, bang, cycle)
    assert o["thrust_hz"] == pytest.approx(2.2, abs=0.06) and o["thrust_amplitude_norm"] > 0.5
    assert o["yaw_hz"] == pytest.approx(0.28, abs=0.06) and o["yaw_amplitude_deg"] > 50.0
    # a 0.5 rad yaw step settling in ~1 s (second-order, 10 % overshoot) is no limit cycle
    wn, z = 4.0, 0.6
    wd = wn * math.sqrt(1 - z * z)
    step_err = -0.5 * np.exp(-z * wn * t) * (np.cos(wd * t) + z / math.sqrt(1 - z * z) * np.sin(wd * t))
    hover = 0.53 + 0.02 * np.exp(-t)  # a thrust transient
    o = oscillations(t, hover, step_err)
    assert o["thrust_amplitude_norm"] < 0.01 and o["yaw_amplitude_deg"] < QualityLimits().yaw_cycle_deg


def test_oscillations_of_a_too_short_log_are_none():
    o = oscillations(np.arange(3) * 0.005, np.zeros(3), np.zeros(3))
    assert o == {"thrust_hz": None, "thrust_amplitude_norm": None, "yaw_hz": None, "yaw_amplitude_deg": None}

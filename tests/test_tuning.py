"""Vehicle tunings (controllers/tuning.py) and time-scaled gains."""

import math
from dataclasses import replace

import pytest

from controllers.cascade import CascadeGains, YawQ
from controllers.fixed_time import FixedTimeGains
from controllers.pid import PidGains
from controllers.tuning import MAMBO, PRESETS, PX4_SIH, VehicleTuning


def test_time_scaling_moves_the_surface_poles_and_keeps_the_shape():
    g = FixedTimeGains.yaw_default()
    s = g.time_scaled(4.0)
    # surface l^2 + kp l + ki: poles -6, -6 -> -1.5, -1.5
    assert s.kp == pytest.approx(3.0) and s.ki == pytest.approx(2.25)
    assert s.layer_gain == pytest.approx(g.layer_gain / 4.0)
    assert (s.alpha, s.gamma, s.switching) == (g.alpha, g.gamma, g.switching)
    assert g.time_scaled(1.0) == g
    p = PidGains.yaw_tuned().time_scaled(2.0)
    assert (p.kp, p.kd, p.ki) == pytest.approx((147 / 4, 21 / 2, 343 / 8))
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError):
            g.time_scaled(bad)
        with pytest.raises(ValueError):
            PidGains.yaw_tuned().time_scaled(bad)


def test_the_mambo_tuning_is_the_nominal_design():
    assert MAMBO.gains() == CascadeGains()


def test_a_tuning_sets_the_carriage_and_slows_only_its_channels():
    g = PX4_SIH.gains()
    base = CascadeGains()
    assert g.yaw_q is YawQ.MEASURED and g.yaw_rate_loop_kp == 2.9 and g.yaw_accel_limit_rad_s2 == 2.0
    yaw_fxt, yaw_pid = base.yaw_fxt.time_scaled(3.0), base.yaw_pid.time_scaled(3.0)  # and half the yaw ki
    assert g.yaw_fxt == replace(yaw_fxt, ki=0.5 * yaw_fxt.ki) and g.yaw_pid == replace(yaw_pid, ki=0.5 * yaw_pid.ki)
    slow = base.altitude_fxt.time_scaled(1.3)  # and its integral action doubled, its layer 1.5x wider
    assert g.altitude_fxt == replace(slow, ki=2.0 * slow.ki, epsilon=1.5 * slow.epsilon)
    assert g.altitude_pid == replace(base.altitude_pid.time_scaled(1.3), ki=2.0 * base.altitude_pid.time_scaled(1.3).ki)
    assert g.position == base.position and g.attitude == base.attitude
    assert set(PRESETS) >= {"mambo", "px4-sih"}


def test_tunings_from_json_objects_are_validated():
    t = VehicleTuning.from_mapping({"name": "mine", "yaw_q": "integrated", "yaw_time_scale": 2}, "mine.json")
    assert t.yaw_q is YawQ.INTEGRATED and t.source == "mine.json"
    assert VehicleTuning.from_mapping(t.as_dict()) == t
    for bad, word in (({"name": "x", "yaw_tme_scale": 2}, "unknown tuning key"), ({"yaw_time_scale": 2}, "needs a name"),
                      ({"name": "x", "yaw_time_scale": 0}, "> 0"), ({"name": "x", "altitude_integral_scale": -1}, "> 0"),
                      ({"name": "x", "altitude_layer_scale": float("nan")}, "> 0"), ({"name": "x", "yaw_q": "sideways"}, "sideways"),
                      ({"name": "x", "yaw_accel_limit_rad_s2": -1}, "> 0 or null"), ([], "JSON object")):
        with pytest.raises(ValueError, match=word):
            VehicleTuning.from_mapping(bad, "f.json")

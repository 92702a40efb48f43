"""References: C^2 quintic, finite-difference consistency, composition, from_spec errors."""

import math

import pytest

from controllers.references import (
    AxisTrajectory, QuinticStep, Ramp, ReferenceTrajectory, Sine, Step, Waypoints, from_spec, yaw_ramp, yaw_step,
)
from controllers.types import AxisRef, Reference


def fd_check(axis, t, h=1e-5, tol_v=1e-6, tol_a=1e-4):
    """Central differences of pos agree with vel, of vel with acc."""
    p_plus, p_minus = axis.sample(t + h), axis.sample(t - h)
    mid = axis.sample(t)
    assert (p_plus.pos - p_minus.pos) / (2 * h) == pytest.approx(mid.vel, abs=tol_v)
    assert (p_plus.vel - p_minus.vel) / (2 * h) == pytest.approx(mid.acc, abs=tol_a)


def test_quintic_is_c2_at_both_ends():
    ax = AxisTrajectory(0.5, (QuinticStep(5.0, 6.2, 0.5),))
    for t_edge, level in ((5.0, 0.5), (6.2, 1.0)):
        for dt in (1e-7, -1e-7):
            r = ax.sample(t_edge + dt)
            assert r.pos == pytest.approx(level, abs=1e-9)
            assert r.vel == pytest.approx(0.0, abs=1e-5)
            assert r.acc == pytest.approx(0.0, abs=1e-4)
    mid = ax.sample(5.6)
    assert mid.pos == pytest.approx(0.75)  # symmetric profile: half way at mid time
    assert mid.vel == pytest.approx(1.875 * 0.5 / 1.2)  # peak velocity 15/8 * delta / T
    assert mid.acc == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("t", [0.3, 1.1, 2.0, 2.9, 5.5, 8.5, 12.0])
def test_derivatives_match_finite_differences(t):
    ax = AxisTrajectory(0.0, (
        QuinticStep(0.0, 3.0, 1.0),
        Sine(5.0, 20.0, 0.2, 0.1, 0.3),
        Waypoints(((8.0, 0.0), (10.0, 0.4), (13.0, -0.1))),
    ))
    fd_check(ax, t)


def test_step_ramp_sine_semantics():
    assert AxisTrajectory(1.0, (Step(2.0, 0.5),)).sample(1.999) == AxisRef(1.0, 0.0, 0.0)
    assert AxisTrajectory(1.0, (Step(2.0, 0.5),)).sample(2.0).pos == 1.5
    r = AxisTrajectory(0.0, (Ramp(1.0, 3.0, 2.0),)).sample(2.0)
    assert (r.pos, r.vel) == pytest.approx((1.0, 1.0))
    s = Sine(8.0, 20.0, 0.2, 0.1)
    ax = AxisTrajectory(1.0, (s,))
    assert ax.sample(7.9) == AxisRef(1.0, 0.0, 0.0)
    hold = 1.0 + 0.2 * math.sin(2 * math.pi * 0.1 * 12.0)
    assert ax.sample(20.0).pos == pytest.approx(hold)
    assert ax.sample(23.0) == AxisRef(pytest.approx(hold), 0.0, 0.0)  # holds its t1 value
    assert ax.final_value() == pytest.approx(hold)


def test_waypoints_pass_through_points_and_stop():
    ax = AxisTrajectory(0.2, (Waypoints(((1.0, 0.2), (2.0, 1.0), (4.0, 0.5))),))
    for t, v in ((1.0, 0.2), (2.0, 1.0), (4.0, 0.5), (9.0, 0.5)):
        r = ax.sample(t)
        assert r.pos == pytest.approx(v)
        assert r.vel == pytest.approx(0.0, abs=1e-12)
    assert ax.final_value() == pytest.approx(0.5)


def test_reference_trajectory_and_yaw_helpers():
    ref = ReferenceTrajectory(h=AxisTrajectory(1.0), yaw=yaw_step(5.0, 0.5))
    r = ref.sample(6.0)
    assert isinstance(r, Reference)
    assert r.h.pos == 1.0 and r.yaw.pos == 0.5 and r.x.pos == 0.0
    assert yaw_step(5.0, 1.0, duration_s=2.0).sample(6.0).pos == pytest.approx(0.5)
    assert yaw_ramp(0.0, 2.0, 1.0).sample(1.0).vel == pytest.approx(0.5)


def test_from_spec_absolute_targets_and_degrees():
    ax = from_spec({"initial": 1.0, "segments": [
        {"type": "quintic", "t0": 0, "t1": 3, "to": 2.0},
        {"type": "step", "t": 5, "to": 1.0},
        {"type": "ramp", "t0": 6, "t1": 7, "delta": 0.5},
        {"type": "waypoints", "points": [[8, 1.5], [9, 3.0]]},
    ]})
    assert ax.sample(4.0).pos == pytest.approx(2.0)
    assert ax.sample(5.5).pos == pytest.approx(1.0)
    assert ax.sample(7.5).pos == pytest.approx(1.5)
    assert ax.final_value() == pytest.approx(3.0)
    yaw = from_spec({"deg": True, "segments": [{"type": "quintic", "t0": 5, "t1": 7, "to": 45},
                                               {"type": "quintic", "t0": 14, "t1": 16, "to": 0}]})
    assert yaw.sample(10.0).pos == pytest.approx(math.pi / 4)
    assert yaw.sample(16.0).pos == pytest.approx(0.0, abs=1e-12)
    assert from_spec(0.7).sample(3.0) == AxisRef(0.7, 0.0, 0.0)


@pytest.mark.parametrize("spec, field", [
    ({"segments": [{"type": "quintic", "t0": 3, "t1": 3, "to": 1}]}, "segments[0].t1"),
    ({"segments": [{"type": "quintic", "t0": 3, "t1": 2, "to": 1}]}, "segments[0].t1"),
    ({"segments": [{"type": "step", "t": 1, "to": float("nan")}]}, "segments[0].to"),
    ({"segments": [{"type": "step", "t": 1, "to": 1, "speed": 2}]}, "segments[0].speed"),
    ({"segments": [{"type": "spline", "t": 1}]}, "segments[0].type"),
    ({"segments": [{"type": "sine", "t0": 0, "t1": 1, "amplitude": 1}]}, "segments[0].freq_hz"),
    ({"segments": [{"type": "sine", "t0": 0, "t1": 1, "amplitude": 1, "freq_hz": 0}]}, "segments[0].freq_hz"),
    ({"segments": [{"type": "step", "t": 1}]}, "segments[0].to"),
    ({"segments": [{"type": "step", "t": -1, "to": 1}]}, "segments[0].t"),
    ({"segments": [{"type": "waypoints", "points": [[0, 0], [0, 1]]}]}, "segments[0].points[1]"),
    ({"segments": [{"type": "waypoints", "points": [[0, 5], [1, 1]]}]}, "segments[0].points[0]"),
    ({"initial": float("inf")}, "axis.initial"),
    ({"inital": 1.0}, "axis.inital"),
])
def test_from_spec_errors_name_the_field(spec, field):
    with pytest.raises(ValueError, match=field.replace("[", r"\[").replace("]", r"\]").replace(".", r"\.")):
        from_spec(spec)


def test_segment_validation():
    with pytest.raises(ValueError, match="t1_s"):
        QuinticStep(2.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="delta"):
        Step(1.0, float("nan"))
    with pytest.raises(ValueError, match="freq_hz"):
        Sine(0.0, 1.0, 1.0, -1.0)
    with pytest.raises(ValueError, match="at least 2"):
        Waypoints(((0.0, 1.0),))


def test_tapered_sine_is_c2_and_ends_where_it_began():
    from controllers.references import Sine

    s = Sine(8.0, 20.0, 0.2, 0.1, 0.0, taper_s=1.0)
    h = 1e-6
    for t in (8.0, 8.5, 9.0, 14.0, 19.0, 19.5, 20.0):
        p, v, a = s.eval(t)
        # derivatives agree with finite differences, also across the taper's joints
        assert v == pytest.approx((s.eval(t + h)[0] - s.eval(t - h)[0]) / (2 * h), abs=1e-5)
        assert a == pytest.approx((s.eval(t + h)[1] - s.eval(t - h)[1]) / (2 * h), abs=1e-3)
    assert s.eval(8.0) == (0.0, 0.0, 0.0) and s.eval(20.5) == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="taper_s"):
        Sine(0.0, 1.0, 0.1, 1.0, 0.0, taper_s=0.6)

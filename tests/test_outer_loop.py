"""tilt_from_acceleration: corrected eqs. 4-5 (E4, E5) in NED."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.outer_loop import MIN_VERTICAL_FRACTION, tilt_from_acceleration

G = 9.81
TILT = math.radians(25)


def test_level_for_zero_horizontal_command():
    assert tilt_from_acceleration(0.0, 0.0, 0.0, 0.7, G, TILT) == (0.0, 0.0, False)


def test_signs_ned():
    r, p, lim = tilt_from_acceleration(1.0, 0.0, 0.0, 0.0, G, TILT)
    assert p < 0 and r == pytest.approx(0.0) and not lim  # north: nose down
    r, p, _ = tilt_from_acceleration(0.0, 1.0, 0.0, 0.0, G, TILT)
    assert r > 0 and p == pytest.approx(0.0)  # east: roll right
    # Facing east (yaw 90 deg), north is to the left: roll left; east is ahead: nose down.
    r, p, _ = tilt_from_acceleration(1.0, 0.0, 0.0, math.pi / 2, G, TILT)
    assert r < 0 and p == pytest.approx(0.0, abs=1e-12)
    r, p, _ = tilt_from_acceleration(0.0, 1.0, 0.0, math.pi / 2, G, TILT)
    assert p < 0 and r == pytest.approx(0.0, abs=1e-12)


def test_small_angle_form():
    r, p, _ = tilt_from_acceleration(0.05, -0.03, 0.0, 0.4, G, TILT)
    c, s = math.cos(0.4), math.sin(0.4)
    assert p == pytest.approx(-(0.05 * c - 0.03 * s) / G, rel=1e-3)
    assert r == pytest.approx((-0.03 * c - 0.05 * s) / G, rel=1e-3)


def _thrust_direction(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """Unit thrust direction -z_body in NED for ZYX Euler angles."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    zb = (cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr)
    return (-zb[0], -zb[1], -zb[2])


@settings(max_examples=300, deadline=None)
@given(
    ax=st.floats(-6, 6), ay=st.floats(-6, 6), v_up=st.floats(-5, 10),
    yaw=st.floats(-math.pi, math.pi),
)
def test_thrust_points_along_the_demanded_specific_force(ax, ay, v_up, yaw):
    r, p, lim = tilt_from_acceleration(ax, ay, v_up, yaw, G, TILT)
    az = G + v_up
    # Tilt never exceeds the limit.
    assert math.acos(min(1.0, math.cos(r) * math.cos(p))) <= TILT + 1e-9
    # Horizontal scaled (altitude priority), vertical kept.
    h = math.hypot(ax, ay)
    hmax = az * math.tan(TILT)
    assert lim == (h > hmax)
    k = hmax / h if lim else 1.0
    want = (ax * k, ay * k, -az)  # NED: up is -z
    n = math.sqrt(want[0] ** 2 + want[1] ** 2 + want[2] ** 2)
    got = _thrust_direction(r, p, yaw)
    for g_, w_ in zip(got, want):
        assert g_ == pytest.approx(w_ / n, abs=1e-9)


def test_limit_keeps_the_direction_and_flags():
    r, p, lim = tilt_from_acceleration(30.0, 0.0, 0.0, 0.0, G, TILT)
    assert lim and r == pytest.approx(0.0) and p == pytest.approx(-TILT)
    # Less vertical demand, less horizontal authority (altitude has priority).
    _, p2, lim2 = tilt_from_acceleration(4.0, 0.0, -6.0, 0.0, G, TILT)
    assert lim2 and p2 == pytest.approx(-TILT)


def test_free_fall_command_levels():
    assert tilt_from_acceleration(3.0, 2.0, -G, 0.3, G, TILT) == (0.0, 0.0, True)
    assert tilt_from_acceleration(3.0, 2.0, -2 * G, 0.3, G, TILT) == (0.0, 0.0, True)
    v = -(1 - MIN_VERTICAL_FRACTION) * G + 0.01
    assert tilt_from_acceleration(0.1, 0.0, v, 0.0, G, TILT)[1] < 0
    assert tilt_from_acceleration(1.0, 0.0, math.nan, 0.0, G, TILT) == (0.0, 0.0, True)


def test_invalid_arguments():
    with pytest.raises(ValueError, match="max_tilt_rad"):
        tilt_from_acceleration(0, 0, 0, 0, G, 0.0)
    with pytest.raises(ValueError, match="max_tilt_rad"):
        tilt_from_acceleration(0, 0, 0, 0, G, math.pi / 2)
    with pytest.raises(ValueError, match="gravity"):
        tilt_from_acceleration(0, 0, 0, 0, 0.0, TILT)

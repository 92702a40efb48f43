"""Mixer: exact inverse of the rotor map inside the limits, PX4-like priorities outside."""

from __future__ import annotations

import dataclasses

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_vehicle.mixer import Mixer, mix, unmix
from sim_vehicle.params import VehicleParams

P = VehicleParams.mambo()
TMIN, TMAX = P.rotor_min_thrust_n, P.rotor_max_thrust_n
HOVER = P.hover_thrust_n
EPS = 1e-12


def in_range(rotors) -> bool:
    return all(TMIN - EPS <= t <= TMAX + EPS for t in rotors)


def test_hover_is_four_equal_rotors():
    assert mix(HOVER, 0.0, 0.0, 0.0, P) == pytest.approx((HOVER / 4,) * 4, rel=1e-12)


def test_torque_signs_select_the_right_rotors():
    t1, t2, t3, t4 = mix(HOVER, 1e-3, 0.0, 0.0, P)  # roll right: left rotors D1, D4 harder
    assert t1 == t4 > t2 == t3
    t1, t2, t3, t4 = mix(HOVER, 0.0, 1e-3, 0.0, P)  # nose up: front rotors D1, D2 harder
    assert t1 == t2 > t3 == t4
    t1, t2, t3, t4 = mix(HOVER, 0.0, 0.0, 1e-4, P)  # yaw right: spin +1 rotors D1, D3 harder
    assert t1 == t3 > t2 == t4
    flipped = dataclasses.replace(P, rotor_spin=(-1, 1, -1, 1))
    t1, t2, t3, t4 = mix(HOVER, 0.0, 0.0, 1e-4, flipped)
    assert t2 == t4 > t1 == t3
    assert unmix((t1, t2, t3, t4), flipped)[3] == pytest.approx(1e-4, rel=1e-9)


@settings(max_examples=300, deadline=None)
@given(
    thrust=st.floats(0.3, 1.0),
    tx=st.floats(-4e-3, 4e-3),
    ty=st.floats(-4e-3, 4e-3),
    tz=st.floats(-2e-4, 2e-4),
)
def test_round_trip_inside_the_limits(thrust, tx, ty, tz):
    m = Mixer(P)
    rotors = m.mix(thrust, tx, ty, tz)
    assert not m.saturated
    back = unmix(rotors, P)
    assert back == pytest.approx((thrust, tx, ty, tz), rel=1e-9, abs=1e-15)


@settings(max_examples=500, deadline=None)
@given(
    thrust=st.floats(-1.0, 3.0),
    tx=st.floats(-0.2, 0.2),
    ty=st.floats(-0.2, 0.2),
    tz=st.floats(-0.02, 0.02),
)
def test_output_always_within_rotor_limits(thrust, tx, ty, tz):
    assert in_range(mix(thrust, tx, ty, tz, P))


def test_yaw_is_cut_before_roll_pitch_and_thrust():
    m = Mixer(P)
    tx, ty, tz = 5e-3, -3e-3, 0.01  # tz far beyond the 1.5e-3 N m maximum
    rotors = m.mix(HOVER, tx, ty, tz)
    assert m.saturated and in_range(rotors)
    thrust, bx, by, bz = unmix(rotors, P)
    assert (thrust, bx, by) == pytest.approx((HOVER, tx, ty), rel=1e-9)
    assert 0.0 < bz < tz
    assert max(rotors) == pytest.approx(TMAX) or min(rotors) == pytest.approx(TMIN)


def test_collective_shifts_so_roll_pitch_fit():
    m = Mixer(P)
    tau = 0.01
    # near full thrust: the collective comes down, roll is kept
    thrust, bx, by, bz = unmix(m.mix(P.max_thrust_n, tau, 0.0, 0.0), P)
    assert m.saturated
    assert bx == pytest.approx(tau, rel=1e-9) and by == pytest.approx(0.0, abs=1e-15)
    assert thrust < P.max_thrust_n
    # at zero thrust: the collective goes up so the roll torque still exists
    rotors = m.mix(0.0, tau, 0.0, 0.0)
    assert min(rotors) == pytest.approx(TMIN)
    assert unmix(rotors, P)[1] == pytest.approx(tau, rel=1e-9)


def test_too_much_roll_pitch_is_scaled_keeping_its_direction():
    m = Mixer(P)
    tx, ty = 0.05, -0.03  # beyond the 0.028 N m available
    rotors = m.mix(HOVER, tx, ty, 1e-4)
    assert m.saturated and in_range(rotors)
    _, bx, by, bz = unmix(rotors, P)
    assert bx / by == pytest.approx(tx / ty, rel=1e-9)
    assert abs(bx) < tx
    assert bz == pytest.approx(0.0, abs=1e-12)  # no headroom left for yaw
    assert max(rotors) == pytest.approx(TMAX) and min(rotors) == pytest.approx(TMIN)


def test_max_torques_are_reachable():
    mid = 2.0 * (TMIN + TMAX)  # every rotor at mid-range
    _, bx, _, _ = unmix(mix(mid, P.max_torque_roll_nm, 0.0, 0.0, P), P)
    assert bx == pytest.approx(P.max_torque_roll_nm, rel=1e-9)
    _, _, _, bz = unmix(mix(mid, 0.0, 0.0, -P.max_torque_yaw_nm, P), P)
    assert bz == pytest.approx(-P.max_torque_yaw_nm, rel=1e-9)


def test_custom_floor_and_bad_floor():
    assert mix(0.0, 0.0, 0.0, 0.0, P, rotor_min_thrust_n=0.0) == (0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        Mixer(P, rotor_min_thrust_n=1.0)

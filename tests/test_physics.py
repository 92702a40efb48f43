"""Rigid-body physics of the emulator: equilibria, exact solutions, invariants, signs, ground."""

from __future__ import annotations

import dataclasses
import math

import pytest

from sim_vehicle.params import VehicleParams
from sim_vehicle.physics import RigidBody

G = 9.81
DT = 0.001
NO_DRAG = dataclasses.replace(VehicleParams.mambo(), linear_drag_n_per_m_s=0.0)


def fly(body: RigidBody, cmd, seconds: float, dt: float = DT) -> None:
    for _ in range(round(seconds / dt)):
        body.step(dt, cmd)


def airborne(params=VehicleParams.mambo(), payload_kg=0.0, z_m=-10.0, thrust_each=None, **kw) -> RigidBody:
    body = RigidBody(params, payload_kg=payload_kg, payload_yaw_effects=False)
    w = body.mass_kg * params.gravity_m_s2 / 4 if thrust_each is None else thrust_each
    body.reset(z_m=z_m, rotor_thrusts_n=(w,) * 4, **kw)
    return body


def qnorm(body: RigidBody) -> float:
    return math.sqrt(sum(c * c for c in body.quaternion))


# ---- equilibria and exact solutions ------------------------------------------------------------

@pytest.mark.parametrize("payload_kg", [0.0, 0.01, 0.03])
def test_hover_thrust_equal_to_weight_holds_altitude(payload_kg):
    body = airborne(payload_kg=payload_kg, z_m=-1.0)
    w = (0.069 + payload_kg) * G / 4
    for _ in range(20):  # 2 s
        fly(body, (w, w, w, w), 0.1)
        assert abs(body.position_ned_m[2] + 1.0) < 1e-3
    assert body.body_rates_rad_s == (0.0, 0.0, 0.0)
    assert abs(body.position_ned_m[0]) < 1e-12 and abs(body.position_ned_m[1]) < 1e-12


def test_free_fall_matches_the_closed_form():
    body = airborne(NO_DRAG, z_m=-100.0, thrust_each=0.0)
    for k in range(1, 11):
        fly(body, (0.0,) * 4, 0.1)
        t = 0.1 * k
        expected_drop = 0.5 * G * t * t
        drop = body.position_ned_m[2] + 100.0
        assert drop == pytest.approx(expected_drop, rel=1e-6)
        assert body.velocity_ned_m_s[2] == pytest.approx(G * t, rel=1e-6)
        assert body.t_s == pytest.approx(t, abs=1e-9)


def test_drag_slows_a_fall_towards_terminal_velocity():
    prm = dataclasses.replace(VehicleParams.mambo(), linear_drag_n_per_m_s=0.05)
    body = airborne(prm, z_m=-1000.0, thrust_each=0.0)
    fly(body, (0.0,) * 4, 2.0)
    k = 0.05 / 0.069
    expected = G / k * (1.0 - math.exp(-k * 2.0))  # linear drag: v(t) = g/k (1 - e^{-kt})
    assert body.velocity_ned_m_s[2] == pytest.approx(expected, rel=1e-6)


def test_constant_roll_torque_integrates_exactly():
    body = airborne(NO_DRAG, z_m=-100.0)
    w = body.mass_kg * G / 4
    d = 0.001
    cmd = (w + d, w - d, w - d, w + d)  # tau_x = xy * 4d, no thrust change
    body.reset(z_m=-100.0, rotor_thrusts_n=cmd)
    fly(body, cmd, 0.2)
    alpha = 0.04412 * 4 * d / 5.82857e-5
    p, q, r = body.body_rates_rad_s
    assert p == pytest.approx(alpha * 0.2, rel=1e-9)
    assert abs(q) < 1e-12 and abs(r) < 1e-12
    assert body.euler_rad[0] == pytest.approx(0.5 * alpha * 0.2 ** 2, rel=1e-6)


def test_motor_lag_is_first_order():
    body = RigidBody(NO_DRAG)
    body.reset(z_m=-100.0)
    tau = NO_DRAG.motor_tau_s
    fly(body, (0.2,) * 4, tau)
    assert body.rotor_thrusts_n[0] == pytest.approx(0.2 * (1 - math.exp(-1.0)), rel=1e-9)
    fly(body, (0.2,) * 4, 10 * tau)
    assert body.rotor_thrusts_n[0] == pytest.approx(0.2, rel=1e-4)


def test_rotor_commands_are_limited():
    body = airborne(z_m=-100.0, thrust_each=0.0)
    fly(body, (5.0, -1.0, float("nan"), 0.1), 1.0)
    t1, t2, t3, t4 = body.rotor_thrusts_n
    assert t1 == pytest.approx(0.3266, rel=1e-6)
    assert t2 == 0.0 and t3 == 0.0
    assert t4 == pytest.approx(0.1, rel=1e-6)


# ---- invariants --------------------------------------------------------------------------------

def test_zero_input_hover_has_no_rotation_no_drift_and_unit_quaternion():
    body = airborne(z_m=-5.0, yaw_rad=0.7)
    w = body.mass_kg * G / 4
    fly(body, (w,) * 4, 5.0)
    assert body.body_rates_rad_s == (0.0, 0.0, 0.0)
    x, y, z = body.position_ned_m
    assert abs(x) < 1e-12 and abs(y) < 1e-12 and abs(z + 5.0) < 1e-9
    roll, pitch, yaw = body.euler_rad
    assert abs(roll) < 1e-12 and abs(pitch) < 1e-12 and yaw == pytest.approx(0.7, abs=1e-12)
    assert qnorm(body) == pytest.approx(1.0, abs=1e-14)


def test_torque_free_tumble_conserves_energy_momentum_and_unit_quaternion():
    body = airborne(NO_DRAG, z_m=-1000.0, thrust_each=0.0)
    body.set_body_rates(3.0, -2.0, 5.0)
    jx, jy, jz = body.inertia_kg_m2

    def invariants():
        p, q, r = body.body_rates_rad_s
        return (jx * p * p + jy * q * q + jz * r * r,
                math.sqrt((jx * p) ** 2 + (jy * q) ** 2 + (jz * r) ** 2))

    e0, h0 = invariants()
    fly(body, (0.0,) * 4, 2.0)
    e1, h1 = invariants()
    assert e1 == pytest.approx(e0, rel=1e-6)
    assert h1 == pytest.approx(h0, rel=1e-6)
    assert qnorm(body) == pytest.approx(1.0, abs=1e-12)
    # the angular momentum is fixed in the world frame too
    assert body.body_rates_rad_s != (3.0, -2.0, 5.0)


# ---- axis signs (NED/FRD) ----------------------------------------------------------------------

def test_positive_roll_torque_rolls_right_and_then_moves_east():
    body = airborne(z_m=-10.0)
    w = body.mass_kg * G / 4
    d = 0.002
    fly(body, (w + d, w - d, w - d, w + d), 0.1)  # left rotors (D1, D4) harder
    assert body.body_rates_rad_s[0] > 0.0
    assert body.euler_rad[0] > 0.0
    fly(body, (w * 1.1,) * 4, 0.3)
    assert body.velocity_ned_m_s[1] > 0.0  # east
    assert abs(body.velocity_ned_m_s[0]) < 1e-9


def test_nose_down_pitch_accelerates_north():
    body = airborne(z_m=-10.0)
    w = body.mass_kg * G / 4
    d = 0.002
    fly(body, (w - d, w - d, w + d, w + d), 0.1)  # rear rotors harder -> nose down
    assert body.body_rates_rad_s[1] < 0.0
    assert body.euler_rad[1] < 0.0
    fly(body, (w * 1.1,) * 4, 0.3)
    assert body.velocity_ned_m_s[0] > 0.0  # north
    assert abs(body.velocity_ned_m_s[1]) < 1e-9


@pytest.mark.parametrize("spin, sign", [((1, -1, 1, -1), 1.0), ((-1, 1, -1, 1), -1.0)])
def test_yaw_torque_follows_the_rotor_spin(spin, sign):
    prm = dataclasses.replace(VehicleParams.mambo(), rotor_spin=spin)
    body = airborne(prm, z_m=-10.0)
    w = body.mass_kg * G / 4
    d = 0.01
    cmd = (w + d, w - d, w + d, w - d)  # diagonal D1/D3 harder
    body.reset(z_m=-10.0, rotor_thrusts_n=cmd)
    fly(body, cmd, 0.1)
    r = body.body_rates_rad_s[2]
    expected = sign * 2.41e-3 * 4 * d / 1.0e-4 * 0.1
    assert r == pytest.approx(expected, rel=1e-9)
    assert math.copysign(1.0, body.euler_rad[2]) == sign


def test_payload_yaw_disturbance_turns_the_vehicle_right():
    body = RigidBody(NO_DRAG, payload_kg=0.03, payload_yaw_effects=True)
    w = body.mass_kg * G / 4
    body.reset(z_m=-10.0, rotor_thrusts_n=(w,) * 4)
    fly(body, (w,) * 4, 1.0)
    # bias 5e-5 N m on J_zz * 1.1: r(1 s) = bias/J + ripple integral (1.5 Hz: full cycles + 1/2)
    jz = 1.0e-4 * 1.1
    ripple = 2e-5 / jz * (1 - math.cos(2 * math.pi * 1.5)) / (2 * math.pi * 1.5)
    assert body.body_rates_rad_s[2] == pytest.approx(5e-5 / jz + ripple, rel=1e-3)


# ---- payload ----------------------------------------------------------------------------------

def test_payload_change_changes_acceleration_at_once():
    body = airborne(NO_DRAG, z_m=-10.0)
    w = 0.069 * G / 4
    fly(body, (w,) * 4, 0.5)
    assert body.accel_ned_m_s2[2] == pytest.approx(0.0, abs=1e-12)
    body.payload_kg = 0.03
    assert body.mass_kg == pytest.approx(0.099)
    assert body.accel_ned_m_s2[2] == pytest.approx(G * 0.03 / 0.099, rel=1e-9)
    assert body.inertia_kg_m2[2] == pytest.approx(1.1e-4, rel=1e-9)
    body.step(DT, (w,) * 4)
    assert body.velocity_ned_m_s[2] == pytest.approx(G * 0.03 / 0.099 * DT, rel=1e-6)
    body.payload_kg = 0.0
    assert body.accel_ned_m_s2[2] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("bad", [-0.001, 0.061, float("nan"), float("inf"), "0.01"])
def test_bad_payload_raises_and_changes_nothing(bad):
    body = RigidBody(payload_kg=0.02)
    with pytest.raises(ValueError):
        body.payload_kg = bad
    assert body.payload_kg == 0.02 and body.mass_kg == pytest.approx(0.089)


# ---- ground ------------------------------------------------------------------------------------

def test_rests_on_the_ground_until_thrust_exceeds_weight_then_lifts_off():
    body = RigidBody()
    assert body.on_ground and body.position_ned_m[2] == 0.0
    w = body.mass_kg * G / 4
    d = 0.003
    fly(body, (w * 0.95 + d, w * 0.95 - d, w * 0.95 - d, w * 0.95 + d), 1.0)  # roll torque, too weak
    assert body.on_ground
    assert body.position_ned_m == (0.0, 0.0, 0.0)
    assert body.velocity_ned_m_s == (0.0, 0.0, 0.0)
    assert body.euler_rad == (0.0, 0.0, 0.0)
    fly(body, (w * 1.2,) * 4, 0.5)
    assert not body.on_ground
    assert body.position_ned_m[2] < -0.01
    assert not body.crashed


def test_never_below_ground_and_gentle_landing_is_not_a_crash():
    body = airborne(z_m=-0.5)
    w = body.mass_kg * G / 4
    for _ in range(3000):
        body.step(DT, (w * 0.9,) * 4)  # descend at ~1 m/s^2: touchdown at ~1 m/s
        assert body.position_ned_m[2] <= 0.0
    assert body.on_ground and not body.crashed
    assert body.velocity_ned_m_s == (0.0, 0.0, 0.0)


def test_hard_impact_sets_crashed():
    body = airborne(z_m=-1.0, thrust_each=0.0)
    fly(body, (0.0,) * 4, 1.0)  # 1 m fall: ~4.4 m/s at impact
    assert body.on_ground and body.crashed
    assert body.position_ned_m[2] == 0.0
    body.reset()
    assert not body.crashed


def test_tilted_touchdown_sets_crashed():
    body = airborne(z_m=-0.002, thrust_each=0.0, roll_rad=math.radians(70))
    fly(body, (0.0,) * 4, 0.1)
    assert body.on_ground and body.crashed
    body = airborne(z_m=-0.002, thrust_each=0.0, roll_rad=math.radians(30))
    fly(body, (0.0,) * 4, 0.1)
    assert body.on_ground and not body.crashed
    assert body.euler_rad[:2] == (0.0, 0.0)  # levelled on the ground


def test_step_rejects_a_bad_dt():
    body = RigidBody()
    for bad in (0.0, -0.001, float("nan")):
        with pytest.raises(ValueError):
            body.step(bad, (0.0,) * 4)

"""SimVehicle: onboard loop modes, arming, ground, payload, sensors, wind, determinism, validation."""

from __future__ import annotations

import dataclasses
import math
import statistics

import pytest

from controllers.model import NominalModel
from sim_vehicle.params import NoiseConfig, SimConfig, VehicleParams, WindConfig
from sim_vehicle.vehicle import CommandMode, SimVehicle

G = 9.81
TS = 0.005  # control period
P = VehicleParams.mambo()
HOVER_NORM = P.hover_thrust_n / P.max_thrust_n
QUIET = SimConfig(payload_yaw_effects=False)


def run(v: SimVehicle, seconds: float) -> None:
    for _ in range(round(seconds / TS)):
        v.step(TS)


def hovering(config: SimConfig = QUIET, payload_kg: float = 0.0, z_m: float = -1.0) -> SimVehicle:
    v = SimVehicle(P, config, payload_kg=payload_kg)
    w = (P.mass_kg + payload_kg) * G / 4
    v.reset(z_m=z_m, rotor_thrusts_n=(w,) * 4)
    v.armed = True
    return v


# ---- parameters --------------------------------------------------------------------------------

def test_mambo_figures():
    p = VehicleParams.mambo()
    assert p.max_thrust_n == pytest.approx(1.3064)
    assert p.max_torque_roll_nm == pytest.approx(2 * 0.04412 * (0.3266 - 0.0065))
    assert p.max_torque_yaw_nm == pytest.approx(2 * 2.41e-3 * (0.3266 - 0.0065))
    n = p.nominal()
    assert isinstance(n, NominalModel)
    assert n.mass_kg == 0.069 and n.max_thrust_n == p.max_thrust_n
    assert p.inertia_kg_m2(0.03)[2] == pytest.approx(1.1e-4)


@pytest.mark.parametrize("change", [
    {"mass_kg": -0.069}, {"mass_kg": float("nan")}, {"jzz_kg_m2": 0.0}, {"motor_tau_s": float("inf")},
    {"rotor_min_thrust_n": 0.5}, {"rotor_spin": (1, 1, -1, -1)}, {"linear_drag_n_per_m_s": -0.1},
    {"mass_kg": 0.2},  # heavier than the rotors can lift
])
def test_bad_vehicle_params_raise(change):
    with pytest.raises(ValueError):
        dataclasses.replace(VehicleParams.mambo(), **change)


@pytest.mark.parametrize("kwargs", [
    {"onboard_rate_hz": 300}, {"control_rate_hz": 300}, {"physics_rate_hz": 0}, {"physics_rate_hz": 1000.0},
    {"sensor_delay_samples": -1}, {"seed": 1.5}, {"payload_yaw_effects": 1},
])
def test_bad_sim_config_raises(kwargs):
    with pytest.raises(ValueError):
        SimConfig(**kwargs)


@pytest.mark.parametrize("make", [
    lambda: NoiseConfig(pos_std_m=-0.1), lambda: NoiseConfig(att_std_rad=float("nan")),
    lambda: WindConfig(mean_ned_m_s=(1.0, 2.0)), lambda: WindConfig(mean_ned_m_s=(0.0, float("nan"), 0.0)),
    lambda: WindConfig(gust_std_m_s=-1.0), lambda: WindConfig(gust_tau_s=0.0),
])
def test_bad_noise_and_wind_raise(make):
    with pytest.raises(ValueError):
        make()


# ---- arming and the ground ---------------------------------------------------------------------

def test_disarmed_rotors_stop_armed_idle_spins_and_stays_on_ground():
    v = SimVehicle(P, QUIET)
    assert not v.armed and v.on_ground and v.mode is CommandMode.IDLE
    v.set_attitude_target(0.0, 0.0, 0.0, 0.8, 0.0)  # latched, but disarmed
    run(v, 0.3)
    assert v.rotor_thrusts_n == (0.0, 0.0, 0.0, 0.0) and v.on_ground
    v.set_motors_idle()
    v.armed = True
    run(v, 0.3)
    assert v.rotor_thrusts_n == pytest.approx((P.rotor_min_thrust_n,) * 4, rel=1e-6)
    assert v.on_ground and v.truth().z_m == 0.0


def test_takes_off_with_attitude_thrust_and_disarm_drops_the_command():
    v = SimVehicle(P, QUIET)
    v.armed = True
    v.set_attitude_target(0.0, 0.0, 0.0, 1.3 * HOVER_NORM, 0.0)
    run(v, 1.0)
    s = v.truth()
    assert not v.on_ground and s.h_m > 0.3 and not v.crashed
    assert abs(s.roll_rad) < 1e-6 and abs(s.pitch_rad) < 1e-6
    v.armed = False
    assert v.mode is CommandMode.IDLE
    run(v, 2.0)  # falls from > 1 m with stopped rotors
    assert v.on_ground and v.crashed
    assert v.truth().z_m == 0.0


# ---- onboard attitude loop ---------------------------------------------------------------------

def test_attitude_mode_holds_level_hover_at_hover_thrust():
    v = hovering()
    v.set_attitude_target(0.0, 0.0, 0.0, HOVER_NORM, 0.0)
    run(v, 2.0)
    s = v.truth()
    assert abs(s.z_m + 1.0) < 1e-3
    assert abs(s.roll_rad) < 1e-6 and abs(s.pitch_rad) < 1e-6 and abs(s.yaw_rad) < 1e-6
    assert math.hypot(s.x_m, s.y_m) < 1e-6


def test_attitude_mode_holds_level_with_payload_yaw_disturbance():
    v = hovering(SimConfig(), payload_kg=0.03)
    v.set_attitude_target(0.0, 0.0, 0.0, (0.099 * G) / P.max_thrust_n, 0.0)
    run(v, 3.0)
    s = v.truth()
    assert abs(s.roll_rad) < 1e-3 and abs(s.pitch_rad) < 1e-3
    assert abs(s.r_rad_s) < 0.02  # the yaw-rate loop's integral holds the bias
    assert abs(s.z_m + 1.0) < 0.01


def test_tracks_a_10_degree_roll_command_and_moves_east():
    v = hovering()
    target = math.radians(10.0)
    v.set_attitude_target(target, 0.0, 0.0, HOVER_NORM / math.cos(target), 0.0)
    run(v, 0.25)
    assert v.truth().roll_rad > 0.8 * target
    run(v, 0.5)
    s = v.truth()
    assert s.roll_rad == pytest.approx(target, abs=math.radians(0.5))
    assert abs(s.pitch_rad) < 1e-3
    assert s.vy_m_s > 0.5 and abs(s.vx_m_s) < 0.05
    assert abs(s.z_m + 1.0) < 0.05  # tilt-compensated thrust


def test_nose_down_pitch_command_flies_north():
    v = hovering()
    v.set_attitude_target(0.0, math.radians(-8.0), 0.0, HOVER_NORM / math.cos(math.radians(8.0)), 0.0)
    run(v, 1.0)
    s = v.truth()
    assert s.pitch_rad == pytest.approx(math.radians(-8.0), abs=math.radians(0.5))
    assert s.vx_m_s > 0.5 and abs(s.vy_m_s) < 0.05


def test_yaw_angle_tracked_when_no_rate_is_given():
    v = hovering()
    v.set_attitude_target(0.0, 0.0, math.radians(45.0), HOVER_NORM, None)
    run(v, 3.0)
    s = v.truth()
    assert s.yaw_rad == pytest.approx(math.radians(45.0), abs=math.radians(1.0))
    assert abs(s.roll_rad) < 1e-3


def test_yaw_rate_tracked_and_quaternion_yaw_ignored():
    v = hovering()
    v.set_attitude_target(0.0, 0.0, 2.0, HOVER_NORM, 0.5)
    run(v, 2.0)
    assert v.truth().r_rad_s == pytest.approx(0.5, abs=0.02)
    v.set_attitude_target(0.0, 0.0, 2.0, HOVER_NORM, -0.3)
    run(v, 1.5)
    assert v.truth().r_rad_s == pytest.approx(-0.3, abs=0.02)


def test_rate_mode_tracks_body_rates():
    v = hovering()
    v.set_rate_target(0.0, 0.0, 1.0, HOVER_NORM)
    run(v, 1.5)
    assert v.truth().r_rad_s == pytest.approx(1.0, abs=0.03)
    v.set_rate_target(0.4, -0.3, 0.0, HOVER_NORM)
    run(v, 0.3)
    s = v.truth()
    assert s.p_rad_s == pytest.approx(0.4, abs=0.05)
    assert s.q_rad_s == pytest.approx(-0.3, abs=0.05)
    assert v.mode is CommandMode.RATE


def test_torque_mode_applies_torques_with_the_right_sign():
    for axis, attr in enumerate(("p_rad_s", "q_rad_s", "r_rad_s")):
        for sign in (1.0, -1.0):
            v = hovering()
            tau = [0.0, 0.0, 0.0]
            tau[axis] = 0.1 * sign
            v.set_torque_target(*tau, HOVER_NORM)
            run(v, 0.1)
            s = v.truth()
            assert getattr(s, attr) * sign > 0.0
            others = [getattr(s, a) for a in ("p_rad_s", "q_rad_s", "r_rad_s") if a != attr]
            assert max(abs(o) for o in others) < 1e-6 * abs(getattr(s, attr)) + 1e-12
    # magnitude: 0.1 of the max roll torque on Jxx, through the 20 ms lag
    v = hovering()
    v.set_torque_target(0.1, 0.0, 0.0, HOVER_NORM)
    run(v, 0.2)
    alpha = 0.1 * P.max_torque_roll_nm / P.jxx_kg_m2
    assert v.truth().p_rad_s == pytest.approx(alpha * (0.2 - P.motor_tau_s), rel=0.05)


# ---- payload -----------------------------------------------------------------------------------

def test_payload_setter_changes_acceleration_at_once():
    v = hovering(dataclasses.replace(QUIET))
    v.set_attitude_target(0.0, 0.0, 0.0, HOVER_NORM, 0.0)
    run(v, 0.5)
    assert v.accel_ned[2] == pytest.approx(0.0, abs=1e-9)
    v.payload_kg = 0.03
    assert v.payload_kg == 0.03
    assert v.accel_ned[2] == pytest.approx(G * 0.03 / 0.099, rel=1e-6)
    run(v, 0.5)
    assert v.truth().vz_m_s > 1.0  # sinks: the onboard loop knows nothing of altitude


@pytest.mark.parametrize("bad", [-0.01, 0.07, float("nan"), None, True])
def test_bad_payload_raises_and_changes_nothing(bad):
    v = SimVehicle(P, QUIET, payload_kg=0.01)
    with pytest.raises(ValueError):
        v.payload_kg = bad
    assert v.payload_kg == 0.01
    with pytest.raises(ValueError):
        SimVehicle(P, QUIET, payload_kg=0.5)


# ---- sensors, wind, determinism ----------------------------------------------------------------

def test_measure_is_one_control_period_late():
    v = hovering()
    v.set_torque_target(0.0, 0.0, 0.0, 1.2 * HOVER_NORM)  # climbing: z changes every period
    truths, measured = [], []
    for _ in range(20):
        truths.append(v.truth())
        measured.append(v.measure())
        v.step(TS)
    assert measured[0] == truths[0]  # the line starts with the first sample
    for k in range(1, 20):
        assert measured[k] == truths[k - 1]
        assert measured[k] != truths[k]


def test_no_delay_and_longer_delays():
    for delay in (0, 3):
        v = hovering(SimConfig(sensor_delay_samples=delay, payload_yaw_effects=False))
        v.set_torque_target(0.0, 0.0, 0.0, 1.2 * HOVER_NORM)
        truths, measured = [], []
        for _ in range(10):
            truths.append(v.truth())
            measured.append(v.measure())
            v.step(TS)
        assert measured[9] == truths[9 - delay]


def test_noise_has_the_configured_spread_and_is_seeded():
    noise = NoiseConfig(pos_std_m=0.003, vel_std_m_s=0.03, att_std_rad=0.01, rate_std_rad_s=0.05)
    v = hovering(SimConfig(noise=noise, seed=7, payload_yaw_effects=False))
    v.set_attitude_target(0.0, 0.0, 0.0, HOVER_NORM, 0.0)
    samples = [v.measure() for _ in range(3000)]  # the vehicle does not move: truth is constant
    for attr, std in (("z_m", 0.003), ("vx_m_s", 0.03), ("roll_rad", 0.01), ("r_rad_s", 0.05)):
        vals = [getattr(s, attr) for s in samples]
        assert statistics.pstdev(vals) == pytest.approx(std, rel=0.1)
    assert abs(statistics.fmean(s.z_m for s in samples) + 1.0) < 0.0005
    assert v.truth().z_m == -1.0  # noise never touches the truth


def _trajectory(seed: int) -> list[tuple[float, ...]]:
    cfg = SimConfig(
        noise=NoiseConfig(pos_std_m=0.003, vel_std_m_s=0.02, att_std_rad=0.005, rate_std_rad_s=0.02),
        wind=WindConfig(mean_ned_m_s=(0.5, -0.3, 0.0), gust_std_m_s=0.5, gust_tau_s=0.5),
        seed=seed,
    )
    v = hovering(cfg, payload_kg=0.02)
    out = []
    for k in range(200):
        m = v.measure()
        # a crude closed loop on the noisy measurement so noise feeds back into the trajectory
        v.set_attitude_target(0.1 * m.vy_m_s, -0.1 * m.vx_m_s, 0.0,
                              (0.089 * G - 0.5 * m.vz_m_s) / P.max_thrust_n, None)
        v.step(TS)
        s = v.truth()
        out.append((m.z_m, m.roll_rad, s.x_m, s.y_m, s.z_m, s.yaw_rad, *v.rotor_thrusts_n))
    return out


def test_same_seed_same_trajectory_other_seed_differs():
    a, b, c = _trajectory(3), _trajectory(3), _trajectory(4)
    assert a == b
    assert a != c


def test_mean_wind_blows_a_hovering_vehicle_downwind():
    v = hovering(SimConfig(wind=WindConfig(mean_ned_m_s=(0.0, 2.0, 0.0)), payload_yaw_effects=False))
    v.set_attitude_target(0.0, 0.0, 0.0, HOVER_NORM, 0.0)
    assert v.wind_ned_m_s == (0.0, 2.0, 0.0)
    run(v, 2.0)
    s = v.truth()
    assert s.vy_m_s > 0.2 and s.y_m > 0.2 and abs(s.vx_m_s) < 1e-6


def test_gusts_vary_with_the_configured_spread():
    v = SimVehicle(P, SimConfig(wind=WindConfig(gust_std_m_s=1.0, gust_tau_s=0.2), seed=1))
    seen = []
    for _ in range(4000):
        v.step(TS)
        seen.append(v.wind_ned_m_s[0])
    assert statistics.pstdev(seen) == pytest.approx(1.0, rel=0.25)


# ---- bad input ---------------------------------------------------------------------------------

@pytest.mark.parametrize("call", [
    lambda v: v.set_attitude_target(float("nan"), 0.0, 0.0, 0.5, 0.0),
    lambda v: v.set_attitude_target(0.0, 0.0, 0.0, float("inf"), 0.0),
    lambda v: v.set_attitude_target(0.0, 0.0, 0.0, 0.5, float("nan")),
    lambda v: v.set_attitude_target(0.0, 0.0, "0", 0.5, 0.0),
    lambda v: v.set_rate_target(0.0, float("-inf"), 0.0, 0.5),
    lambda v: v.set_torque_target(0.0, 0.0, float("nan"), 0.5),
    lambda v: v.set_torque_target(0.0, 0.0, 0.0, None),
])
def test_bad_commands_raise_and_change_nothing(call):
    v = hovering()
    v.set_rate_target(0.1, 0.2, 0.3, 0.4)
    before = (v.mode, v._cmd)
    with pytest.raises(ValueError):
        call(v)
    assert (v.mode, v._cmd) == before


@pytest.mark.parametrize("dt", [0.0, -0.005, 0.0015, float("nan"), float("inf")])
def test_step_rejects_non_multiples_of_the_physics_step(dt):
    v = hovering()
    with pytest.raises(ValueError):
        v.step(dt)
    assert v.t_s == 0.0


def test_commands_are_clamped_and_time_is_exact():
    v = hovering()
    v.set_torque_target(5.0, -5.0, 0.0, 2.0)
    assert v._cmd == (1.0, -1.0, 0.0, 1.0)
    v.set_motors_idle()
    for _ in range(1000):
        v.step(TS)
    assert v.t_s == 5.0


def test_place_in_air_starts_an_exact_hover_and_keeps_time():
    v = SimVehicle(P, QUIET, payload_kg=0.02)
    v.armed = True
    run(v, 0.1)
    v.place_in_air(1.0, -2.0, 1.5, 0.3)
    assert v.t_s == pytest.approx(0.1) and v.armed and not v.on_ground
    s = v.measure()
    assert (s.x_m, s.y_m, s.z_m, s.yaw_rad) == pytest.approx((1.0, -2.0, -1.5, 0.3))
    assert v.thrust_n == pytest.approx(0.089 * G)
    v.set_attitude_target(0.0, 0.0, 0.3, v.thrust_n / P.max_thrust_n, None)
    run(v, 1.0)
    assert v.truth().z_m == pytest.approx(-1.5, abs=1e-6)
    # the nominal-hover start of a scenario: the unknown payload makes it sink
    v.place_in_air(0.0, 0.0, 1.0, rotor_thrust_total_n=P.hover_thrust_n)
    v.set_attitude_target(0.0, 0.0, 0.0, HOVER_NORM, 0.0)
    run(v, 0.5)
    assert v.truth().vz_m_s > 0.5
    for bad in ({"h_m": 0.0}, {"h_m": float("nan")}, {"h_m": 1.0, "rotor_thrust_total_n": 5.0}):
        with pytest.raises(ValueError):
            v.place_in_air(0.0, 0.0, **bad)

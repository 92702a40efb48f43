"""The vehicle's estimate checked against itself and the commanded thrust (gcs.flight.estimate_check):
PX4 SITL's estimator was seen to report a -45 deg roll on a level vehicle, and the law flew zero
thrust on it for seconds while every error metric looked fine."""

from __future__ import annotations

import asyncio
import math

import pytest

from gcs.flight.estimate_check import EstimateCheck, EstimateCheckLimits
from gcs.flight.headless import fly_async
from gcs.flight.options import FlightOptions
from gcs.scenarios import load_scenario
from sim_vehicle.cli import parse_estimate_fault
from sim_vehicle.server_config import SimServerConfig

M = 0.069  # nominal mass, kg
G = 9.80665
DT = 0.008  # PX4 SITL's 125 Hz samples


def feed(check, n, *, thrust_n, roll=0.0, pitch=0.0, yaw=0.0, pos=(0.0, 0.0, -1.0), vel=(0.0, 0.0, 0.0),
         accel=(0.0, 0.0, 0.0), t0=0.0, jump_at=None, jump=(0.0, 0.0, 0.0)):
    """n samples of a vehicle moving with constant acceleration ``accel`` (NED); the findings."""
    found = []
    for i in range(n):
        t = t0 + i * DT
        p = [pos[k] + vel[k] * (t - t0) + 0.5 * accel[k] * (t - t0) ** 2 for k in range(3)]
        if jump_at is not None and t - t0 >= jump_at:
            p = [p[k] + jump[k] for k in range(3)]
        v = [vel[k] + accel[k] * (t - t0) for k in range(3)]
        f = check.update(t, tuple(p), tuple(v), roll, pitch, yaw, thrust_n)
        if f is not None:
            found.append(f)
    return found


def test_a_consistent_hover_climb_and_free_fall_raise_nothing():
    check = EstimateCheck(M)
    assert feed(check, 400, thrust_n=M * G) == []                                    # hover
    assert feed(check, 400, thrust_n=M * (G + 2.0), accel=(0, 0, -2.0), t0=4.0) == []  # climbing at 2 m/s^2
    assert feed(check, 125, thrust_n=0.0, accel=(0, 0, G), t0=8.0) == []             # falling at g, no thrust
    # banked 20 deg at hover thrust / cos: accelerates east at g tan(20 deg)
    roll = math.radians(20.0)
    assert feed(check, 250, thrust_n=M * G / math.cos(roll), roll=roll, accel=(0, G * math.tan(roll), 0),
                t0=10.0) == []
    assert check.max_dynamics_ratio < 0.05 and check.jumps == 0


def test_an_unknown_payload_is_not_an_inconsistency():
    # 30 g on the 69 g Mambo (the paper's case) and 55 g: the law commands more thrust, the vehicle holds
    for payload in (0.030, 0.055):
        check = EstimateCheck(M)
        assert feed(check, 400, thrust_n=(M + payload) * G) == []
        assert check.max_dynamics_ratio < 0.05


def test_zero_thrust_without_falling_is_caught_within_a_window():
    check = EstimateCheck(M)
    feed(check, 200, thrust_n=M * G)
    found = feed(check, 200, thrust_n=0.0, t0=200 * DT)  # the estimate holds 1 m with no thrust
    assert found and found[0].kind == "dynamics"
    first_t = None
    check2 = EstimateCheck(M)
    feed(check2, 200, thrust_n=M * G)
    for i in range(200):
        if check2.update(1.6 + i * DT, (0.0, 0.0, -1.0), (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0) is not None:
            first_t = i * DT
            break
    # k up to 1.4 explains the first part (a lighter vehicle than nominal), 0.3 g more the rest
    assert first_t is not None and first_t < 0.7


def test_a_tilted_estimate_on_a_vehicle_that_does_not_accelerate_is_caught():
    check = EstimateCheck(M)
    found = feed(check, 250, thrust_n=M * G, roll=math.radians(-45.0))
    assert found and found[0].kind == "dynamics" and "apart" in found[0].text
    assert check.max_dynamics_ratio > 2.0


def test_a_height_jump_is_reported_once_and_judged_not_failed():
    check = EstimateCheck(M)
    found = feed(check, 400, thrust_n=M * G, jump_at=1.5, jump=(0.0, 0.0, 0.47))  # PX4 SITL: 0.47 m drop
    assert [f.kind for f in found] == ["jump"] and "height" in found[0].text
    assert check.jumps == 1 and 0.45 < check.max_jump_m < 0.5
    s = check.summary()
    assert s["jumps"] == 1 and s["samples"] == 400


def test_gps_sized_horizontal_corrections_pass_and_a_large_one_is_a_jump():
    # PX4 SITL SIH's GPS-aided horizontal estimate is corrected by 0.25-0.5 m within 1 s in every flight
    check = EstimateCheck(M)
    assert feed(check, 400, thrust_n=M * G, jump_at=1.5, jump=(0.3, 0.4, 0.0)) == []
    assert 0.45 < check.max_jump_h_m < 0.55 and check.max_jump_m < 0.01
    found = feed(EstimateCheck(M), 400, thrust_n=M * G, jump_at=1.5, jump=(1.2, 0.0, 0.0))
    assert [f.kind for f in found] == ["jump"] and "horizontal" in found[0].text


def test_gaps_nan_and_repeated_samples_restart_or_are_ignored():
    check = EstimateCheck(M)
    feed(check, 100, thrust_n=M * G)
    n = check.samples
    assert check.update(100 * DT - DT, (0, 0, -1.0), (0, 0, 0), 0, 0, 0, M * G) is None  # clock went back
    assert check.update(2.0, (math.nan, 0, -1.0), (0, 0, 0), 0, 0, 0, M * G) is None
    assert check.samples == n
    # a 1 s gap, then zero thrust for 0.4 s: the window restarted, too short to judge
    assert feed(check, 50, thrust_n=0.0, t0=3.0) == []
    check.reset()
    assert feed(check, 50, thrust_n=0.0, t0=10.0) == []


def test_bad_limits_and_fault_arguments_are_refused():
    with pytest.raises(ValueError):
        EstimateCheckLimits(window_s=0.0)
    with pytest.raises(ValueError):
        EstimateCheckLimits(k_min=2.0, k_max=1.0)
    with pytest.raises(ValueError):
        EstimateCheck(0.0)
    assert parse_estimate_fault("8:-45") == (8.0, math.radians(-45.0))
    for bad in ("8", "x:1", "-1:10", "1:200", "nan:1"):
        with pytest.raises(Exception):
            parse_estimate_fault(bad)
    with pytest.raises(ValueError):
        SimServerConfig(estimate_fault=(1.0, 4.0))


def test_a_flight_on_a_failed_attitude_estimate_is_failed_and_landed():
    # the emulator reports a 45 deg roll from sim time 10 s on while the vehicle flies level:
    # fxt stops the law, commands LAND and reports why (before this check it reported "ok")
    opts = FlightOptions(sim=True, lockstep=True, verbose=False, noise=1.0,
                         sim_extra_args=("--estimate-fault", "10:-45"))
    out = asyncio.run(asyncio.wait_for(fly_async(load_scenario("hover"), opts), 180))
    s = out.result.summary()
    assert s["outcome"] == "failed" and out.exit_code == 1
    assert "vehicle estimate inconsistent" in s["error"], s.get("error")
    assert s["vehicle_left_armed"] is False


def test_a_normal_lockstep_flight_has_a_clean_estimate_block():
    opts = FlightOptions(sim=True, lockstep=True, verbose=False, noise=1.0)
    out = asyncio.run(asyncio.wait_for(fly_async(load_scenario("paper-30g"), opts), 180))
    s = out.result.summary()
    e = s["estimate"]
    assert e["samples"] > 1000 and e["jumps"] == 0 and e["max_jump_m"] < 0.05
    assert e["max_dynamics_ratio"] < 0.3
    assert s["failure"] is None

"""PX4's sensor calibrations (sim_vehicle/calibration.py) and the emulated person turning the vehicle
(sim_vehicle/calibration_person.py), stepped with injected sim time: the texts in PX4's order,
the parameters written, cancel, the refusals and motion."""

import math

import pytest

from sim_vehicle.calibration import (
    CANCELLED,
    CalibrationKind,
    Px4Calibration,
    accel_offset_scale,
    calibration_request,
    is_cancel,
    sphere_fit,
)
from sim_vehicle.calibration_person import SIDE_DIRECTIONS, CalibrationPerson, ImuSample
from sim_vehicle.personality.common import CommandResult, Severity

G = 9.80665
DT = 0.005  # the emulator's control period (s)
MAG = (0.2177, 0.0114, 0.4277)
GYRO, ACCEL, MAGNETO, LEVEL = (1, 0, 0, 0, 0, 0, 0), (0, 0, 0, 0, 1, 0, 0), (0, 1, 0, 0, 0, 0, 0), (0, 0, 0, 0, 2, 0, 0)
CANCEL = (0,) * 7


def at_rest(t, gyro=(0.0, 0.0, 0.0), roll=0.0, pitch=0.0):
    return ImuSample(t, gyro, (0.0, 0.0, -G), MAG, roll, pitch)


def run(cal, t=0.0, until=400.0, sample=at_rest):
    """Step ``cal`` every DT until it is idle (or ``until``); the end time."""
    while cal.busy and t < until:
        t += DT
        cal.step(sample(t))
    return t


def texts(cal):
    return [t for _, t in cal.events]


def test_requests_decode_as_px4s_commander():
    assert calibration_request(GYRO) is CalibrationKind.GYRO
    assert calibration_request(ACCEL) is CalibrationKind.ACCEL
    assert calibration_request(MAGNETO) is CalibrationKind.MAG
    assert calibration_request(LEVEL) is CalibrationKind.LEVEL
    assert calibration_request(CANCEL) is CommandResult.ACCEPTED  # idle: "RC calibration ended"
    assert calibration_request((0, 0, 1, 0, 0, 0, 0)) is CommandResult.UNSUPPORTED  # baro: not emulated
    assert calibration_request((0, 0, 0, 0, 4, 0, 0)) is CommandResult.UNSUPPORTED  # quick accel
    assert is_cancel(CANCEL) and is_cancel((0, 0, 0, 0, 0, 0, 1)) and not is_cancel(GYRO)
    assert is_cancel((math.nan,) * 7)  # unused params


def test_gyro_sends_px4s_texts_and_writes_the_measured_offsets():
    cal = Px4Calibration()
    bias = (0.002, -0.001, 0.003)
    assert cal.command(0.0, GYRO, armed=False) is CommandResult.ACCEPTED
    assert texts(cal) == ["[cal] calibration started: 2 gyro"]  # raised with the command
    t = run(cal, sample=lambda t: at_rest(t, gyro=bias))
    assert 1.9 < t < 2.1
    assert texts(cal) == (["[cal] calibration started: 2 gyro"] + [f"[cal] progress <{p}>" for p in range(0, 101, 10)]
                          + ["[cal] calibration done: gyro"])
    assert all(s is Severity.INFO for s, _ in cal.events)
    res = cal.pop_results()
    assert [res[f"CAL_GYRO0_{a}OFF"] for a in "XYZ"] == pytest.approx(bias)
    assert res["CAL_GYRO0_ID"] == 1310988 and cal.pop_results() == {}


def test_rejected_while_armed_or_busy_and_cancelled_by_all_zero_params():
    cal = Px4Calibration()
    assert cal.command(0.0, GYRO, armed=True) is CommandResult.TEMPORARILY_REJECTED
    assert not cal.busy and cal.events == []
    cal.command(0.0, ACCEL, armed=False)
    run(cal, until=1.0)
    assert cal.command(1.0, GYRO, armed=False) is CommandResult.TEMPORARILY_REJECTED
    assert texts(cal)[-1] == "command denied during calibration: 241"
    assert cal.command(1.0, CANCEL, armed=False) is CommandResult.ACCEPTED
    assert not cal.busy
    assert cal.events[-1] == (Severity.CRITICAL, CANCELLED)
    assert cal.pop_results() == {}  # nothing written
    assert cal.command(1.1, CANCEL, armed=False) is CommandResult.ACCEPTED  # idle: nothing to cancel


def test_gyro_motion_retries_then_fails():
    cal = Px4Calibration()
    cal.command(0.0, GYRO, armed=False)
    # a vehicle spinning up: the recent samples' median is far from the window's mean
    run(cal, sample=lambda t: at_rest(t, gyro=(0.05 * t, 0.0, 0.0)))
    out = texts(cal)
    assert out.count("motion, retrying..") == 20
    assert out[-2:] == ["ERROR: Motion during calibration", "[cal] calibration failed: gyro"]
    assert cal.events[-1][0] is Severity.CRITICAL
    assert cal.pop_results() == {}


def test_accelerometer_six_sides_turned_by_the_person():
    cal = Px4Calibration()
    cal.command(0.0, ACCEL, armed=False)
    t = run(cal)
    out = texts(cal)
    assert out[-1] == "[cal] calibration done: accel"
    assert 20.0 < t < 60.0  # seconds per side, as a person turning a vehicle
    detected = [x.split()[1] for x in out if x.endswith("orientation detected")]
    assert detected[::2] == ["down", "back", "left", "front", "up", "right"]  # the person's order, each twice
    assert out[1:3] == ["[cal] pending: back front left right up down", "[cal] hold vehicle still on a pending side"]
    assert "[cal] back side done, rotate to a different side" in out
    assert "[cal] down side result: [0.000 0.000 -9.807]" in out
    res = cal.pop_results()
    assert [res[f"CAL_ACC0_{a}OFF"] for a in "XYZ"] == pytest.approx([0.0] * 3, abs=1e-6)
    assert [res[f"CAL_ACC0_{a}SCALE"] for a in "XYZ"] == pytest.approx([1.0] * 3, abs=1e-6)


def test_accelerometer_offsets_and_scales_follow_px4s_formula():
    bias, k = (0.3, -0.2, 0.1), (1.02, 0.98, 1.01)
    refs = {s: tuple(k[i] * d[i] * G + bias[i] for i in range(3)) for s, d in SIDE_DIRECTIONS.items()}
    off, scale = accel_offset_scale(refs)
    assert off == pytest.approx(bias)
    assert scale == pytest.approx([1 / x for x in k])


def test_accelerometer_never_at_rest_fails_on_px4s_timeout():
    cal = Px4Calibration()
    cal.command(0.0, ACCEL, armed=False)
    shaken = lambda t: ImuSample(t, (0.0, 0.0, 0.0), (3.0 * math.sin(7.0 * t), 0.0, -G), MAG, 0.0, 0.0)
    t = run(cal, sample=shaken)
    assert 89.0 < t < 92.0
    assert texts(cal)[-2:] == ["[cal] calibration failed: reading sensor", "[cal] calibration failed: accel"]


def test_magnetometer_rotated_on_each_side_fits_the_field():
    cal = Px4Calibration()
    cal.command(0.0, MAGNETO, armed=False)
    run(cal)
    out = texts(cal)
    assert out[-2:] == ["[cal] progress <100>", "[cal] calibration done: mag"]
    assert out.count("[cal] Rotate vehicle") == 6
    assert "[cal] down side calibration: progress <16>" in out
    res = cal.pop_results()
    assert [res[f"CAL_MAG0_{a}OFF"] for a in "XYZ"] == pytest.approx([0.0] * 3, abs=1e-6)
    assert res["CAL_MAG0_XSCALE"] == 1.0 and res["CAL_MAG0_ID"] == 197388


def test_magnetometer_without_rotation_fails():
    person = CalibrationPerson(spin_rad_s=0.0)  # a person who never rotates the vehicle
    cal = Px4Calibration(person=person)
    cal.command(0.0, MAGNETO, armed=False)
    run(cal)
    assert texts(cal)[-2:] == ["Failed: This calibration requires rotation.", "[cal] calibration failed: mag"]


def test_sphere_fit_finds_a_hard_iron_offset():
    c = (0.1, -0.05, 0.2)
    pts = [(c[0] + 0.45 * math.cos(a) * math.cos(b), c[1] + 0.45 * math.sin(a) * math.cos(b), c[2] + 0.45 * math.sin(b))
           for a in range(0, 360, 30) for b in (-60, 0, 60)]
    centre, radius = sphere_fit(pts)
    assert centre == pytest.approx(c, abs=1e-9) and radius == pytest.approx(0.45, abs=1e-9)


def test_level_writes_the_mean_roll_and_pitch_in_degrees():
    cal = Px4Calibration()
    cal.command(0.0, LEVEL, armed=False)
    run(cal, sample=lambda t: at_rest(t, roll=math.radians(1.5), pitch=math.radians(-0.5)))
    out = texts(cal)
    assert out[0] == "[cal] calibration started: 2 level" and out[-2:] == ["[cal] progress <100>",
                                                                          "[cal] calibration done: level"]
    res = cal.pop_results()
    assert res["SENS_BOARD_X_OFF"] == pytest.approx(1.5) and res["SENS_BOARD_Y_OFF"] == pytest.approx(-0.5)


def test_level_motion_fails_after_50_tries():
    cal = Px4Calibration()
    cal.command(0.0, LEVEL, armed=False)
    t = run(cal, sample=lambda t: at_rest(t, roll=math.radians(2.0) * math.sin(5.0 * t)))
    assert 24.0 < t < 26.0  # 50 tries of 0.5 s
    assert texts(cal)[-2:] == ["motion during calibration", "[cal] calibration failed: level"]
    assert cal.pop_results() == {}


def test_the_person_turns_a_quarter_turn_after_a_delay():
    p = CalibrationPerson(delay_s=0.5, turn_s=1.0)
    p.hear(0.0, "[cal] calibration started: 2 accel")
    p.hear(0.0, "[cal] down side done, rotate to a different side")
    rest = ImuSample(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, -G), MAG, 0.0, 0.0)
    assert p.view(rest._replace(t_s=0.4)).accel_m_s2 == pytest.approx((0.0, 0.0, -G))
    mid = p.view(rest._replace(t_s=1.0))
    assert math.hypot(*mid.gyro_rad_s) == pytest.approx(math.pi / 2)  # a quarter turn in 1 s
    assert p.view(rest._replace(t_s=2.0)).accel_m_s2 == pytest.approx((G, 0.0, 0.0), abs=1e-9)  # tail down
    assert not p.moving

"""The emulator's autopilot yaw models (sim_vehicle/yaw_tracking.py) and the cascade's yaw carriage."""

import math

import pytest

from controllers.cascade import Cascade, CascadeGains, YawQ
from controllers.types import AxisRef, Reference, StateEstimate
from sim_vehicle.vehicle import SimVehicle
from sim_vehicle.yaw_tracking import ArduPilotYaw, ArduPilotYawParams, BodyRateYaw, Px4Yaw, Px4YawParams, sqrt_controller


def test_body_rate_yaw_tracks_the_rate_and_the_angle_only_without_one():
    m = BodyRateYaw(kp_per_s=4.0, max_rate_rad_s=3.0)
    assert m.update(1.0, 0.25, 0.0, 0.002) == 0.25
    assert m.update(0.1, None, 0.0, 0.002) == pytest.approx(0.4)
    assert m.update(3.0, None, 0.0, 0.002) == 3.0  # clamped


def test_px4_tracks_q_yaw_with_p_and_the_rate_as_feed_forward():
    m = Px4Yaw()
    # small error: MC_YAW_P * e (the yaw weight is compensated), plus the feed-forward
    assert m.update(0.01, None, 0.0, 0.002) == pytest.approx(2.8 * 0.01, rel=1e-3)
    assert m.update(0.01, 0.5, 0.0, 0.002) == pytest.approx(0.5 + 2.8 * 0.01, rel=1e-3)
    # q equal to the measured yaw: the rate alone turns the vehicle
    assert m.update(0.3, 0.5, 0.3, 0.002) == pytest.approx(0.5)
    # a large error saturates at MC_YAWRATE_MAX (200 deg/s); the yaw weight bends the P curve
    assert m.update(3.0, 0.0, 0.0, 0.002) == pytest.approx(math.radians(200.0))
    assert Px4Yaw(Px4YawParams(yaw_weight=1.0)).update(1.0, None, 0.0, 0.002) == pytest.approx(2.8 * 2 * math.sin(0.5))
    with pytest.raises(ValueError):
        Px4YawParams(yaw_weight=0.0)


def test_sqrt_controller_is_linear_near_zero_and_sqrt_far_away():
    assert sqrt_controller(0.01, 6.67, 4.7, 0.0025) == pytest.approx(0.0667, rel=1e-3)
    far = sqrt_controller(1.0, 6.67, 4.7, 0.0025)
    lin = 4.7 / 6.67 ** 2
    assert far == pytest.approx(math.sqrt(2 * 4.7 * (1.0 - lin / 2)))
    assert sqrt_controller(1e-4, 6.67, 4.7, 0.0025) <= 1e-4 / 0.0025 + 1e-12  # never overshoots in dt


def test_ardupilot_shapes_a_yaw_step_with_its_acceleration_limit():
    p = ArduPilotYawParams()
    m = ArduPilotYaw(p)
    m.reset(0.0)
    m.new_setpoint(1.0)
    dt = 0.0025
    target_rates = []
    for _ in range(400):  # 1 s at 400 Hz, the vehicle held at yaw 0: the target moves alone
        m.update(1.0, 0.0, 0.0, dt)
        target_rates.append(m._target_rate)
    accels = [abs(b - a) / dt for a, b in zip(target_rates, target_rates[1:])]
    assert max(accels) <= p.accel_max_rad_s2 * (1 + 1e-9)
    assert m._target == pytest.approx(1.0, abs=0.02)  # settles on the desired yaw
    # a feed-forward rate advances the desired yaw between setpoints (input_quaternion)
    m = ArduPilotYaw(p)
    m.reset(0.0)
    m.new_setpoint(0.0)
    for _ in range(400):
        m.update(0.0, 0.5, 0.0, dt)
    assert m._desired == pytest.approx(0.5, rel=1e-6)


def test_the_vehicle_uses_its_yaw_model_and_refuses_a_non_model():
    v = SimVehicle()
    assert isinstance(v.yaw_tracking, BodyRateYaw)
    v.yaw_tracking = Px4Yaw()
    with pytest.raises(TypeError):
        v.yaw_tracking = object()


def _hover_cascade(**gains):
    c = Cascade(gains=CascadeGains(**gains))
    st = StateEstimate(z_m=-1.0, yaw_rad=0.2)
    ref = Reference(h=AxisRef(1.0), yaw=AxisRef(0.5))
    return c, st, ref


def test_q_carries_the_measured_yaw_or_the_integrated_command_within_its_band():
    c, st, ref = _hover_cascade()
    assert c.step(st, ref, 0.005).yaw_rad == 0.2
    c, st, ref = _hover_cascade(yaw_q=YawQ.INTEGRATED, yaw_q_band_rad=0.05)
    ys = [c.step(st, ref, 0.005).yaw_rad for _ in range(400)]  # vehicle stuck at 0.2 rad
    assert ys[0] == pytest.approx(0.2, abs=1e-3)
    assert max(ys) == pytest.approx(0.25, abs=1e-9)  # never more than the band ahead
    assert CascadeGains(yaw_q="integrated").yaw_q is YawQ.INTEGRATED
    with pytest.raises(ValueError):
        CascadeGains(yaw_q_band_rad=0.0)
    with pytest.raises(ValueError):
        CascadeGains(yaw_accel_limit_rad_s2=-1.0)


def test_the_yaw_acceleration_bound_follows_the_gains():
    c, st, ref = _hover_cascade(yaw_accel_limit_rad_s2=2.0)
    sp = c.step(st, ref, 0.005)
    assert abs(sp.v_yaw_rad_s2) <= 2.0 + 1e-12

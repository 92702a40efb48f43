"""The PX4 personality's strict attitude: PX4's yaw model and yaw-rate loop as MC_* parameters."""

from __future__ import annotations

import pytest

from sim_vehicle.mavlink_server import SimServer, SimServerConfig
from sim_vehicle.param_table import ParamType
from sim_vehicle.params import VehicleParams
from sim_vehicle.rate_loop import Px4YawRateLoop
from sim_vehicle.vehicle import SimVehicle
from sim_vehicle.yaw_tracking import BodyRateYaw, Px4Yaw


def test_strict_attitude_is_the_default_and_selects_px4s_models():
    plain = SimServer(SimServerConfig(strict_attitude=False))
    assert isinstance(plain.vehicle.yaw_tracking, BodyRateYaw) and plain.vehicle.yaw_rate_loop is None
    assert plain.params.index("MC_YAW_P") is None
    assert isinstance(SimServer(SimServerConfig()).vehicle.yaw_tracking, Px4Yaw)  # strict unless asked
    server = SimServer(SimServerConfig(strict_attitude=True, vehicle=VehicleParams.px4_sih()))
    v = server.vehicle
    assert isinstance(v.yaw_tracking, Px4Yaw) and isinstance(v.yaw_rate_loop, Px4YawRateLoop)
    assert server.params.get("MC_YAW_P") == pytest.approx(2.8)
    assert server.params.get("MC_YAWRATE_P") == pytest.approx(0.2)  # PX4's defaults on the SIH airframe
    assert server.params.get("MC_YAW_TQ_CUTOFF") == pytest.approx(2.0)
    assert server.params.get("MC_YAWRATE_MAX") == pytest.approx(200.0)
    assert v.yaw_rate_loop.scale_nm == pytest.approx(0.4)  # 4 Q_MAX: PX4's allocator normalisation
    assert server.params.set_wire("MC_YAWRATE_P", 0.3, ParamType.REAL32).ok
    assert v.yaw_rate_loop.params.rate_p == pytest.approx(0.3)
    assert server.params.set_wire("MC_YAWRATE_MAX", 90.0, ParamType.REAL32).ok
    assert v.yaw_tracking.params.yawrate_max_rad_s == pytest.approx(1.5708, abs=1e-4)
    assert not server.params.set_wire("MC_YAW_WEIGHT", 0.0, ParamType.REAL32).ok  # out of (0, 1]: refused
    assert v.yaw_tracking.params.yaw_weight == pytest.approx(0.4)


def _yaw_rate_step(vehicle: SimVehicle) -> list[float]:
    vehicle.place_in_air(0.0, 0.0, 1.0)
    vehicle.armed = True
    hover = vehicle.body.mass_kg * vehicle.params.gravity_m_s2 / vehicle.params.max_thrust_n
    out = []
    for _ in range(100):  # 0.5 s
        vehicle.set_attitude_target(0.0, 0.0, 0.0, hover, 1.0)
        vehicle.step(0.005)
        out.append(vehicle.body.state().r_rad_s)
    return out


def test_the_mambo_owners_tune_keeps_todays_closed_loop_yaw_rate():
    """On the Mambo the PX4 rate loop is tuned to the emulator's own yaw-rate loop: a 1 rad/s body
    rate step follows today's response within 2 % of the step at every period."""
    today = _yaw_rate_step(SimVehicle())
    strict = SimServer(SimServerConfig(strict_attitude=True)).vehicle
    strict.yaw_tracking = BodyRateYaw()  # the rate loop alone: the body rate as the reference
    px4 = _yaw_rate_step(strict)
    assert max(abs(a - b) for a, b in zip(today, px4)) < 0.02
    assert max(px4) > 0.95  # and it does track the step

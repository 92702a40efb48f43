"""The PX4 personality's strict streams: PX4's default rates per link and its scheduling quantisation."""

from __future__ import annotations

import pytest

from link.transport import mavlink
from offline_server import offline_server
from sim_vehicle.personality.common import CommandResult
from sim_vehicle.px4_streams import Px4StreamSchedule

ATT, LPOS = mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED



def _server(**cfg):
    return offline_server(**{"strict_streams": False, **cfg})


def _rate(link, kind: str, seconds: float) -> float:
    return sum(m.get_type() == kind for m in link.ep.sent) / seconds


def test_schedule_quantises_a_200_hz_request_to_pxs_loop():
    s = Px4StreamSchedule(200.0)
    n = sum(s.due(k * 0.005) for k in range(2000))  # 10 s of 5 ms control periods
    assert n / 10.0 == pytest.approx(125.0, abs=1.0)  # SITL: 124.4 Hz
    s = Px4StreamSchedule(30.0)
    assert sum(s.due(k * 0.005) for k in range(2000)) / 10.0 == pytest.approx(30.0, abs=0.5)
    s.set_rate(0.0)
    assert not any(s.due(10.0 + k * 0.005) for k in range(100))


def test_strict_px4_streams_onboard_and_normal_defaults_and_message_interval():
    server = _server(strict_streams=True)
    for _ in range(400):  # 2 s
        server.tick()
    onboard, gcs = server.links
    assert _rate(onboard, "LOCAL_POSITION_NED", 2.0) == pytest.approx(30.0, abs=1.0)  # the 30 Hz of issue 16
    assert _rate(onboard, "ATTITUDE", 2.0) == pytest.approx(100.0, abs=2.0)
    assert _rate(gcs, "ATTITUDE", 2.0) == pytest.approx(15.0, abs=1.0)
    assert _rate(gcs, "LOCAL_POSITION_NED", 2.0) == pytest.approx(1.0, abs=0.5)
    assert server._set_message_interval(onboard, LPOS, 5000.0) is CommandResult.ACCEPTED
    assert server._set_message_interval(gcs, ATT, -1.0) is CommandResult.ACCEPTED
    onboard.ep.sent.clear()
    gcs.ep.sent.clear()
    for _ in range(400):
        server.tick()
    assert _rate(onboard, "LOCAL_POSITION_NED", 2.0) == pytest.approx(125.0, abs=2.0)  # per link, quantised
    assert _rate(gcs, "ATTITUDE", 2.0) == 0.0
    assert _rate(gcs, "LOCAL_POSITION_NED", 2.0) == pytest.approx(1.0, abs=0.5)  # the other link unchanged
    assert server._set_message_interval(onboard, LPOS, 0.0) is CommandResult.ACCEPTED  # back to the default
    onboard.ep.sent.clear()
    for _ in range(400):
        server.tick()
    assert _rate(onboard, "LOCAL_POSITION_NED", 2.0) == pytest.approx(30.0, abs=1.0)


def test_without_strict_streams_the_emulator_streams_at_the_control_rate():
    server = _server()
    assert server.links[0].px4 is None
    for _ in range(200):
        server.tick()
    assert _rate(server.links[0], "LOCAL_POSITION_NED", 1.0) == 200.0


def test_highres_imu_onboard_at_50_hz_and_set_rate_imu_as_mavsdk_asks():
    """PX4's ONBOARD mode streams HIGHRES_IMU at 50 Hz (NORMAL not at all); MAVSDK's
    telemetry.set_rate_imu(200) is a SET_MESSAGE_INTERVAL for it (ACCEPTED, PX4's loop makes
    it 125 Hz). At rest: specific force -g along body z, no rotation, Earth's field, the ISA
    pressure of the home's altitude."""
    imu = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU
    server = _server(strict_streams=True)
    for _ in range(400):  # 2 s
        server.tick()
    onboard, gcs = server.links
    assert _rate(onboard, "HIGHRES_IMU", 2.0) == pytest.approx(50.0, abs=1.0)
    assert _rate(gcs, "HIGHRES_IMU", 2.0) == 0.0
    m = [x for x in onboard.ep.sent if x.get_type() == "HIGHRES_IMU"][-1]
    assert (m.xacc, m.yacc, m.zacc) == pytest.approx((0.0, 0.0, -9.81), abs=0.01)
    assert max(abs(m.xgyro), abs(m.ygyro), abs(m.zgyro)) < 0.01
    assert m.zmag == pytest.approx(0.43, abs=0.01) and m.abs_pressure == pytest.approx(955.0, abs=2.0)
    assert m.pressure_alt == pytest.approx(488.0, abs=0.1) and m.time_usec == pytest.approx(2e6, abs=3e4)
    assert server._set_message_interval(onboard, imu, 1e6 / 200.0) is CommandResult.ACCEPTED
    assert server._set_message_interval(gcs, imu, 1e6 / 10.0) is CommandResult.ACCEPTED
    onboard.ep.sent.clear()
    gcs.ep.sent.clear()
    for _ in range(400):
        server.tick()
    assert _rate(onboard, "HIGHRES_IMU", 2.0) == pytest.approx(125.0, abs=2.0)
    assert _rate(gcs, "HIGHRES_IMU", 2.0) == pytest.approx(10.0, abs=0.5)
    lenient = _server()  # the emulator's own schedule: only on request
    assert lenient._set_message_interval(lenient.links[0], imu, 1e6 / 20.0) is CommandResult.ACCEPTED
    for _ in range(200):
        lenient.tick()
    assert _rate(lenient.links[0], "HIGHRES_IMU", 1.0) == pytest.approx(20.0, abs=1.0)

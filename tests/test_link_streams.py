"""Stream sets per link: PX4's GCS link at the NORMAL mode's rates whatever the schedule (also in
lockstep and on the lenient model), the offboard/API link at the control rate or PX4's ONBOARD
rates; ArduPilot's SRn_ groups streamed from boot (MAVSDK asks only REQUEST_MESSAGE), changed per
link by REQUEST_DATA_STREAM and SET_MESSAGE_INTERVAL; REQUEST_MESSAGE for every streamed message.
Simulated time on capture links (no sockets)."""

from __future__ import annotations

import math

import pytest

from link.transport import mavlink
from offline_server import FakeMsg, offline_server
from sim_vehicle.mavlink_server import SimServer, SimServerConfig
from sim_vehicle.personality.common import CommandResult
from sim_vehicle.px4_streams import PX4_NORMAL_RATES_HZ
from sim_vehicle.server_config import DEFAULT_STREAM_RATES_HZ

DT = 0.005




def _server(**cfg) -> SimServer:
    return offline_server(per_link_rates=True, **cfg)


def _rates(server, link: int, seconds: float) -> dict[str, float]:
    out: dict[str, float] = {}
    for m in server.links[link].ep.sent:
        out[m.get_type()] = out.get(m.get_type(), 0.0) + 1.0 / seconds
    return out


def _run(server, seconds: float) -> None:
    for lk in server.links:
        lk.ep.sent.clear()
    for _ in range(int(round(seconds / DT))):
        server.tick()


@pytest.mark.parametrize("cfg", [{"lockstep": True}, {"strict_streams": False}, {}],
                         ids=["lockstep", "lenient", "strict"])
def test_px4_gcs_link_runs_normal_mode_rates_whatever_the_schedule(cfg):
    server = _server(**cfg)
    _run(server, 4.0)
    gcs, api = _rates(server, 1, 4.0), _rates(server, 0, 4.0)
    for mid, hz in PX4_NORMAL_RATES_HZ.items():
        name = mavlink.mavlink_map[mid].msgname
        if mid in (mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, mavlink.MAVLINK_MSG_ID_ORBIT_EXECUTION_STATUS):
            assert name not in gcs  # disarmed: the position controller flies nothing to report
            continue
        assert gcs.get(name, 0.0) == pytest.approx(hz, abs=max(0.3, 0.05 * hz)), name
    assert sum(gcs.values()) < 60.0  # ~50 msg/s (MAVProxy on --gcs saw ~620 with the control-rate streams)
    if cfg:  # lockstep / lenient: the API link carries every control period's sample
        assert api["LOCAL_POSITION_NED"] == pytest.approx(200.0, abs=1.0)
    else:  # PX4's ONBOARD mode
        assert api["LOCAL_POSITION_NED"] == pytest.approx(30.0, abs=1.0)


def test_set_message_interval_default_on_the_gcs_link_is_its_own_default():
    server = _server(lockstep=True)
    gcs = server.links[1]
    att = mavlink.MAVLINK_MSG_ID_ATTITUDE
    assert server._set_message_interval(gcs, att, 1e6 / 50.0) is CommandResult.ACCEPTED
    _run(server, 2.0)
    assert _rates(server, 1, 2.0)["ATTITUDE"] == pytest.approx(50.0, abs=1.0)
    assert server._set_message_interval(gcs, att, 0.0) is CommandResult.ACCEPTED  # back to NORMAL's 15 Hz
    _run(server, 2.0)
    assert _rates(server, 1, 2.0)["ATTITUDE"] == pytest.approx(15.0, abs=1.0)
    assert _rates(server, 0, 2.0)["ATTITUDE"] == pytest.approx(200.0, abs=1.0)  # the API link untouched


def test_ardupilot_streams_its_sr_groups_from_boot_on_every_link():
    server = _server(personality="ardupilot", arming_delay_s=0.5, strict_streams=False)
    _run(server, 4.0)
    for link in (0, 1):
        r = _rates(server, link, 4.0)
        for name in ("GLOBAL_POSITION_INT", "GPS_RAW_INT", "SYS_STATUS", "ATTITUDE", "VFR_HUD", "BATTERY_STATUS"):
            assert r.get(name, 0.0) == pytest.approx(4.0, abs=0.3), (link, name)
        assert r.get("LOCAL_POSITION_NED", 0.0) > 0.0  # once the EKF origin is set (0.5 s)
    assert server.params.get("SR0_POSITION") == 4 and not server.params.set("SR0_POSITION", 10).ok


def test_ardupilot_request_data_stream_and_message_interval_change_one_link():
    server = _server(personality="ardupilot", arming_delay_s=0.0, strict_streams=False)
    api, gcs = server.links
    m = mavlink.MAVLink_request_data_stream_message(1, 1, 6, 20, 1)  # POSITION at 20 Hz
    server._on_request_data_stream(gcs, m)
    assert server._set_message_interval(api, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1.0) is CommandResult.ACCEPTED
    _run(server, 2.0)
    ra, rg = _rates(server, 0, 2.0), _rates(server, 1, 2.0)
    assert rg["GLOBAL_POSITION_INT"] == pytest.approx(20.0, abs=0.5) and ra["GLOBAL_POSITION_INT"] == pytest.approx(4.0, abs=0.5)
    assert "ATTITUDE" not in ra and rg["ATTITUDE"] == pytest.approx(4.0, abs=0.5)
    server._on_request_data_stream(gcs, mavlink.MAVLink_request_data_stream_message(1, 1, 0, 0, 0))  # all off
    _run(server, 1.0)
    assert not {"GLOBAL_POSITION_INT", "ATTITUDE", "SYS_STATUS"} & set(_rates(server, 1, 1.0))


def test_ardupilot_stream_rate_zero_is_the_bare_firmware_and_bad_rates_are_refused():
    server = _server(personality="ardupilot", ardupilot_stream_rate_hz=0)
    _run(server, 1.0)
    assert set(_rates(server, 0, 1.0)) <= {"HEARTBEAT", "STATUSTEXT"}
    for bad in (math.nan, -1.0, 51.0, True):
        with pytest.raises(ValueError):
            SimServerConfig(ardupilot_stream_rate_hz=bad)


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_request_message_answers_every_streamed_message(personality):
    server = _server(personality=personality, arming_delay_s=0.0)
    server.tick()  # the EKF origin (ArduPilot) is set
    api = server.links[0]
    for mid in DEFAULT_STREAM_RATES_HZ:
        if mid in (mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, mavlink.MAVLINK_MSG_ID_ORBIT_EXECUTION_STATUS):
            continue  # only while the position controller flies (test_position_targets.py, test_orbit.py)
        n = len(api.ep.sent)
        server._command(api, FakeMsg(), 512, (float(mid),) + (math.nan,) * 6)
        out = api.ep.sent[n:]
        assert out[0].get_type() == "COMMAND_ACK" and out[0].result == 0, mid
        assert out[1].get_msgId() == mid

"""MAV_CMD_NAV_TAKEOFF with its altitude (param7) in both personalities, in simulated time: PX4 takes
param7 as AMSL and raises it to MIS_TAKEOFF_ALT above the vehicle (NaN: MIS_TAKEOFF_ALT), as its
navigator does, so MAVProxy's ``takeoff 3`` (param7 = 3, lat/lon 0) climbs to MIS_TAKEOFF_ALT on PX4
too; ArduPilot takes it relative to home in GUIDED (Mode::do_user_takeoff) and refuses it elsewhere,
disarmed, in the air or downwards."""

from __future__ import annotations

import math

import pytest

from link.wire.modes import CopterMode
from sim_vehicle.personality.common import CommandResult, FlightMode

from test_position_targets import MASK_POS_YAW, _cmd, _server, _stream, _truth, local

DT = 0.005


def _fly(server, seconds, until=None):
    peak = 0.0
    for _ in range(int(round(seconds / DT))):
        server.tick()
        peak = max(peak, _truth(server).h_m)
        if until is not None and until():
            break
    return peak


def _mavproxy_takeoff(alt):
    return (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, alt)  # mavproxy_cmdlong.cmd_takeoff: param1..6 = 0


@pytest.mark.parametrize("param7_above_home, expected, text", [
    (2.5, 2.5, None),
    (math.nan, 1.0, "Using minimum takeoff altitude: 1.00 m"),  # MIS_TAKEOFF_ALT (the emulator's 1 m)
    (0.5, 1.0, "Using minimum takeoff altitude: 1.00 m"),  # below MIS_TAKEOFF_ALT: raised
])
def test_px4_takeoff_param7_is_amsl_with_mis_takeoff_alt_as_the_minimum(param7_above_home, expected, text):
    server, link = _server()
    p7 = server.config.home_alt_m + param7_above_home
    assert _cmd(server, link, 22, *(math.nan,) * 6, p7) is CommandResult.ACCEPTED
    assert _cmd(server, link, 400, 1.0) is CommandResult.ACCEPTED
    _fly(server, 15.0, until=lambda: server.commander.mode is FlightMode.HOLD)
    assert server.commander.mode is FlightMode.HOLD
    _fly(server, 4.0)
    tr = _truth(server)
    assert tr.h_m == pytest.approx(expected, abs=0.05) and math.hypot(tr.x_m, tr.y_m) < 0.05
    if text:
        assert text in server.events
    else:
        assert not any(e.startswith("Using minimum") for e in server.events)


def test_px4_mavproxy_takeoff_3_is_3_m_amsl_so_px4_climbs_to_mis_takeoff_alt():
    server, link = _server()
    assert server.params.set("MIS_TAKEOFF_ALT", 2.0).ok
    assert _cmd(server, link, 400, 1.0) is CommandResult.ACCEPTED
    assert _cmd(server, link, 22, *_mavproxy_takeoff(3.0)) is CommandResult.ACCEPTED
    _fly(server, 15.0, until=lambda: server.commander.mode is FlightMode.HOLD)
    _fly(server, 3.0)
    assert _truth(server).h_m == pytest.approx(2.0, abs=0.05)
    assert "Using minimum takeoff altitude: 2.00 m" in server.events


def test_px4_set_mode_takeoff_after_a_param7_takeoff_uses_mis_takeoff_alt_again():
    server, link = _server()
    assert _cmd(server, link, 22, *(math.nan,) * 6, server.config.home_alt_m + 2.0) is CommandResult.ACCEPTED
    assert _cmd(server, link, 176, 1.0, 4.0, 3.0) is CommandResult.ACCEPTED  # HOLD
    assert _cmd(server, link, 176, 1.0, 4.0, 2.0) is CommandResult.ACCEPTED  # AUTO.TAKEOFF by set-mode
    assert server.commander.takeoff_altitude_m == pytest.approx(1.0)
    assert server.autopilot.takeoff_altitude_m == pytest.approx(1.0)


def _ardupilot(**cfg):
    server, link = _server(personality="ardupilot", **cfg)
    for _ in range(40):
        server.tick()
    return server, link


def test_ardupilot_guided_takeoff_climbs_to_param7_then_holds_and_takes_targets():
    server, link = _ardupilot()
    assert _cmd(server, link, 176, 1.0, float(CopterMode.GUIDED)) is CommandResult.ACCEPTED
    assert _cmd(server, link, 400, 1.0) is CommandResult.ACCEPTED
    assert _cmd(server, link, 22, *_mavproxy_takeoff(2.0)) is CommandResult.ACCEPTED  # MAVProxy `takeoff 2`
    peak = _fly(server, 12.0)
    tr = _truth(server)
    assert tr.h_m == pytest.approx(2.0, abs=0.05) and peak < 2.1 and math.hypot(tr.x_m, tr.y_m) < 0.05
    assert server.commander.armed and server.commander.mode is CopterMode.GUIDED
    # a second take-off in the air: FAILED ("can't takeoff again")
    assert _cmd(server, link, 22, *_mavproxy_takeoff(3.0)) is CommandResult.FAILED
    _stream(server, link, local(MASK_POS_YAW, x=1.0, z=-1.0), 6.0)  # in the air: targets are flown
    tr = _truth(server)
    assert math.dist((tr.x_m, tr.y_m, tr.z_m), (1.0, 0.0, -1.0)) < 0.05


@pytest.mark.parametrize("setup, p7", [
    ("disarmed", 2.0), ("stabilize", 2.0), ("downwards", 0.0), ("nan", math.nan),
])
def test_ardupilot_takeoff_refusals(setup, p7):
    server, link = _ardupilot()
    if setup != "stabilize":
        assert _cmd(server, link, 176, 1.0, float(CopterMode.GUIDED)) is CommandResult.ACCEPTED
    if setup != "disarmed":
        assert _cmd(server, link, 400, 1.0) is CommandResult.ACCEPTED
    assert _cmd(server, link, 22, *_mavproxy_takeoff(p7)) is CommandResult.FAILED
    _fly(server, 1.0)
    assert server.vehicle.on_ground


# ---- MAV_CMD_DO_REPOSITION --------------------------------------------------------------------------

class _Int:
    """A COMMAND_INT's sender and frame (SimServer._command reads them)."""

    def __init__(self, frame: int) -> None:
        self.frame = frame

    def get_type(self) -> str:
        return "COMMAND_INT"

    def get_srcSystem(self) -> int:
        return 255

    def get_srcComponent(self) -> int:
        return 190


def _reposition_int(server, link, lat, lon, alt, frame=6, flags=1.0, yaw=math.nan) -> CommandResult:
    n = len(link.ep.sent)
    server._command(link, _Int(frame), 192, (-1.0, flags, 0.0, yaw, lat * 1e7, lon * 1e7, alt))
    return CommandResult(next(m for m in link.ep.sent[n:] if m.get_type() == "COMMAND_ACK").result)


def _point(server, north, east):
    from sim_vehicle.gps import ned_to_geodetic
    cfg = server.config
    lat, lon, _ = ned_to_geodetic(north, east, 0.0, cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m)
    return lat, lon


def test_px4_reposition_goes_to_the_point_and_holds_in_hold():
    server, link = _server()
    lat, lon = _point(server, 3.0, -2.0)
    assert _cmd(server, link, 192, -1.0, 1.0, 0.0, math.nan, lat, lon, 500.0) is CommandResult.DENIED  # landed
    assert _cmd(server, link, 22) is CommandResult.ACCEPTED and _cmd(server, link, 400, 1.0) is CommandResult.ACCEPTED
    _fly(server, 10.0, until=lambda: server.commander.mode is FlightMode.HOLD)
    # COMMAND_LONG: degrees and AMSL (MAVSDK goto_location); yaw 1 rad
    alt = server.config.home_alt_m + 2.0
    assert _cmd(server, link, 192, -1.0, 1.0, 0.0, 1.0, lat, lon, alt) is CommandResult.ACCEPTED
    _fly(server, 10.0)
    tr = _truth(server)
    assert math.dist((tr.x_m, tr.y_m, tr.h_m), (3.0, -2.0, 2.0)) < 0.05 and tr.yaw_rad == pytest.approx(1.0, abs=0.03)
    assert server.commander.mode is FlightMode.HOLD
    # COMMAND_INT relative altitude, NaN lat/lon: stay, climb
    assert _reposition_int(server, link, math.nan, math.nan, 3.0) is CommandResult.ACCEPTED
    _fly(server, 6.0)
    tr = _truth(server)
    assert math.dist((tr.x_m, tr.y_m, tr.h_m), (3.0, -2.0, 3.0)) < 0.05


def test_px4_reposition_outside_hold_needs_the_change_mode_flag():
    server, link = _server()
    assert _cmd(server, link, 22) is CommandResult.ACCEPTED and _cmd(server, link, 400, 1.0) is CommandResult.ACCEPTED
    _fly(server, 1.0)
    assert server.commander.mode is FlightMode.TAKEOFF
    lat, lon = _point(server, 1.0, 0.0)
    assert _cmd(server, link, 192, -1.0, 0.0, 0.0, math.nan, lat, lon, math.nan) is CommandResult.DENIED
    assert _cmd(server, link, 192, -1.0, 1.0, 0.0, math.nan, lat, lon, math.nan) is CommandResult.ACCEPTED
    assert server.commander.mode is FlightMode.HOLD


def test_ardupilot_reposition_switches_to_guided_and_goes_there():
    server, link = _ardupilot()
    assert _cmd(server, link, 176, 1.0, float(CopterMode.GUIDED)) is CommandResult.ACCEPTED
    assert _cmd(server, link, 400, 1.0) is CommandResult.ACCEPTED
    assert _cmd(server, link, 22, *_mavproxy_takeoff(1.5)) is CommandResult.ACCEPTED
    _fly(server, 8.0)
    assert _cmd(server, link, 176, 1.0, float(CopterMode.LOITER)) is CommandResult.ACCEPTED
    lat, lon = _point(server, -2.0, 2.0)
    assert _cmd(server, link, 192, -1.0, 1.0, 0.0, math.nan, lat, lon, 2.0) is CommandResult.UNSUPPORTED  # LONG
    assert _reposition_int(server, link, lat, lon, 2.0, flags=0.0) is CommandResult.DENIED  # not GUIDED
    assert _reposition_int(server, link, 0.0, 0.0, 2.0) is CommandResult.DENIED  # 0/0 sanitised
    assert _reposition_int(server, link, lat, lon, 2.0) is CommandResult.ACCEPTED
    assert server.commander.mode is CopterMode.GUIDED
    _fly(server, 8.0)
    tr = _truth(server)
    assert math.dist((tr.x_m, tr.y_m, tr.h_m), (-2.0, 2.0, 2.0)) < 0.05

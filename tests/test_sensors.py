"""The emulator's GPS, battery and their streams (GPS_RAW_INT, GLOBAL_POSITION_INT, HOME_POSITION,
BATTERY_STATUS, SYS_STATUS, VFR_HUD, ALTITUDE), the low-battery failsafes of both personalities,
REQUEST_MESSAGE / SET_MESSAGE_INTERVAL for them, and bad values refused. Simulated time only
(``SimServer.tick()`` on capture links, no sockets)."""

from __future__ import annotations

import math

import pytest

from controllers.types import StateEstimate
from link.transport import mavlink
from link.wire.modes import CopterMode
from sim_vehicle.battery import Battery, BatteryParams, cell_ocv_v
from sim_vehicle.gps import EARTH_RADIUS_M, GpsParams
from offline_server import FakeMsg, offline_server
from sim_vehicle.mavlink_server import SimServer, SimServerConfig
from sim_vehicle.personality.common import CommandResult, FlightMode

DT = 0.005
GPS, VFR, ALT, BAT = 24, 74, 141, 147




def _server(**cfg) -> SimServer:
    return offline_server(record_events=True, **{"strict_streams": False, **cfg})


def _cmd(server, command, *p, link=0):
    lk = server.links[link]
    params = tuple(p) + (math.nan,) * (7 - len(p))
    n = len(lk.ep.sent)
    server._command(lk, FakeMsg(), command, params)
    out = lk.ep.sent[n:]
    ack = next(m for m in out if m.get_type() == "COMMAND_ACK")
    return CommandResult(ack.result), out


def _ticks(server, seconds):
    for _ in range(int(round(seconds / DT))):
        server.tick()


def _of(server, kind, link=0):
    return [m for m in server.links[link].ep.sent if m.get_type() == kind]


def _texts(server):
    return [e.text for e in server.events]


# ---- GPS and position ----------------------------------------------------------------------------

def test_gps_raw_int_global_position_and_home_agree_around_a_configured_home():
    home = (-33.8568, 151.2153, 20.0)
    server = _server(home_lat_deg=home[0], home_lon_deg=home[1], home_alt_m=home[2])
    _ticks(server, 0.5)
    assert len(_of(server, "GPS_RAW_INT")) == 5 and len(_of(server, "GLOBAL_POSITION_INT")) == 5  # streamed
    est = StateEstimate(x_m=100.0, y_m=-50.0, z_m=-10.0)
    gps, gpos = server._build(GPS, 500, est), server._build(33, 500, est)
    lat = home[0] + math.degrees(100.0 / EARTH_RADIUS_M)
    lon = home[1] + math.degrees(-50.0 / (EARTH_RADIUS_M * math.cos(math.radians(home[0]))))
    assert gps.fix_type == 3 and gps.satellites_visible == 12 and (gps.eph, gps.epv) == (80, 120)
    assert gps.h_acc == 500 and gps.v_acc == 800
    assert gps.lat == pytest.approx(lat * 1e7, abs=3) and gps.lon == pytest.approx(lon * 1e7, abs=3)
    assert gpos.lat == pytest.approx(gps.lat, abs=3) and gpos.lon == pytest.approx(gps.lon, abs=3)
    assert gps.alt == pytest.approx(30000, abs=30) and gpos.alt == pytest.approx(30000, abs=30)
    assert gpos.relative_alt == pytest.approx(10000, abs=30)
    home_msg = server._home_position()
    assert (home_msg.latitude, home_msg.longitude, home_msg.altitude) == (-338568000, 1512153000, 20000)


def test_gps_cog_is_unknown_when_still_and_the_course_when_moving():
    server = _server()
    _ticks(server, 0.2)
    assert _of(server, "GPS_RAW_INT")[-1].cog == 65535
    msg = server._build(GPS, 0, StateEstimate(vx_m_s=1.0, vy_m_s=1.0))  # north-east at 1.4 m/s
    assert msg.cog == pytest.approx(4500, abs=50) and msg.vel == pytest.approx(141, abs=3)
    nan = StateEstimate(x_m=math.nan, vx_m_s=math.inf, z_m=math.nan)  # a bad estimate still packs
    for mid in (GPS, VFR, ALT, 33):
        server._build(mid, 0, nan).pack(mavlink.MAVLink(None))


def test_vfr_hud_and_altitude():
    server = _server(home_alt_m=400.0)
    _ticks(server, 0.2)
    assert _of(server, "VFR_HUD") and _of(server, "ALTITUDE")
    est = StateEstimate(z_m=-2.0, vz_m_s=-0.5, yaw_rad=math.radians(90.0))
    hud, alt = server._build(VFR, 0, est), server._build(ALT, 0, est)
    assert hud.climb == pytest.approx(0.5)
    assert hud.alt == pytest.approx(402.0, abs=0.05) and hud.heading == 90 and 0 <= hud.throttle <= 100
    assert hud.groundspeed == hud.airspeed
    assert alt.altitude_amsl == pytest.approx(402.0, abs=0.05)
    assert alt.altitude_relative == pytest.approx(2.0, abs=0.05) == alt.altitude_local


# ---- the battery model ---------------------------------------------------------------------------

def test_battery_current_from_thrust_voltage_sag_and_drain():
    p = BatteryParams.mambo()
    b = Battery(p)
    assert b.voltage_v == pytest.approx(4.2 - p.avionics_current_a * p.internal_resistance_ohm, abs=1e-6)
    w = 0.069 * 9.81
    b.update(1.0, w, w, True)  # one second of hover
    assert b.current_a == pytest.approx(p.avionics_current_a + p.hover_current_a)
    rested = cell_ocv_v(b.remaining)
    assert b.voltage_v == pytest.approx(rested - b.current_a * p.internal_resistance_ohm, abs=1e-6)  # sag
    heavy = Battery(p)
    heavy.update(1.0, w * 1.5, w, True)  # a payload: 1.5^1.5 x the hover current
    assert heavy.current_a == pytest.approx(p.avionics_current_a + p.hover_current_a * 1.5 ** 1.5)
    assert heavy.voltage_v < b.voltage_v and heavy.remaining < b.remaining < 1.0
    # ~9 minutes of hover empties 660 mAh
    b = Battery(p)
    for _ in range(540):
        b.update(1.0, w, w, True)
    assert b.remaining == pytest.approx(0.0, abs=0.02)
    b.update(1.0, math.nan, w, True)  # a NaN thrust never makes a NaN battery
    assert all(math.isfinite(x) for x in (b.remaining, b.voltage_v, b.current_a, b.consumed_mah))
    idle = Battery(p)
    idle.update(60.0, w, w, False)  # disarmed: avionics only
    assert idle.current_a == p.avionics_current_a


def test_battery_streams_and_sys_status_agree_and_drain_in_flight():
    server = _server(stream_rates_hz={BAT: 10.0, mavlink.MAVLINK_MSG_ID_SYS_STATUS: 10.0})
    assert _cmd(server, 22)[0] is CommandResult.ACCEPTED
    assert _cmd(server, 400, 1.0)[0] is CommandResult.ACCEPTED
    _ticks(server, 5.0)
    bat, sys = _of(server, "BATTERY_STATUS")[-1], _of(server, "SYS_STATUS")[-1]
    assert bat.type == mavlink.MAV_BATTERY_TYPE_LIPO and bat.voltages[0] < 4200 and bat.voltages[1] == 65535
    assert bat.current_battery == pytest.approx(440, abs=80)  # ~4.4 A in hover (cA)
    assert 0 < bat.current_consumed < 10 and bat.battery_remaining == 99
    assert bat.charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_OK
    assert sys.voltage_battery == pytest.approx(bat.voltages[0], abs=20)
    assert sys.current_battery == pytest.approx(bat.current_battery, abs=30) and sys.battery_remaining == 99
    assert sys.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_SENSOR_BATTERY


# ---- streams per request ---------------------------------------------------------------------------

@pytest.mark.parametrize("mid, kind", [(GPS, "GPS_RAW_INT"), (VFR, "VFR_HUD"), (ALT, "ALTITUDE"),
                                       (BAT, "BATTERY_STATUS")])
@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_request_message_answers_every_new_stream(mid, kind, personality):
    server = _server(personality=personality)
    res, out = _cmd(server, 512, float(mid))
    assert res is CommandResult.ACCEPTED and [m.get_type() for m in out][:2] == ["COMMAND_ACK", kind]


def test_set_message_interval_for_the_new_streams_and_bad_values():
    server = _server()
    assert _cmd(server, 511, float(BAT), 1e5)[0] is CommandResult.ACCEPTED  # 10 Hz
    assert _cmd(server, 511, float(GPS), -1.0)[0] is CommandResult.ACCEPTED  # off
    for bad in ((float(BAT), math.nan), (math.nan, 1e5), (float(BAT), -5.0), (999999.0, 1e5)):
        assert _cmd(server, 511, *bad)[0] is CommandResult.DENIED
    server.links[0].ep.sent.clear()
    _ticks(server, 1.0)
    assert len(_of(server, "BATTERY_STATUS")) == 10 and not _of(server, "GPS_RAW_INT")


def test_strict_px4_rates_of_the_new_streams_per_link():
    server = _server(strict_streams=True)
    _ticks(server, 4.0)

    def rate(kind, link):
        return len(_of(server, kind, link)) / 4.0

    assert rate("GPS_RAW_INT", 0) == pytest.approx(10.0, abs=0.5) and rate("GPS_RAW_INT", 1) == pytest.approx(1.0, abs=0.3)
    assert rate("VFR_HUD", 0) == pytest.approx(10.0, abs=0.5) and rate("VFR_HUD", 1) == pytest.approx(4.0, abs=0.3)
    assert rate("ALTITUDE", 0) == pytest.approx(10.0, abs=0.5) and rate("ALTITUDE", 1) == pytest.approx(1.0, abs=0.3)
    assert rate("BATTERY_STATUS", 0) == pytest.approx(0.5, abs=0.25) == rate("BATTERY_STATUS", 1)


# ---- low-battery failsafes --------------------------------------------------------------------------

def _px4_hovering(**cfg):
    server = _server(**cfg)
    assert _cmd(server, 22)[0] is CommandResult.ACCEPTED
    assert _cmd(server, 400, 1.0)[0] is CommandResult.ACCEPTED
    _ticks(server, 5.0)
    assert server.commander.mode is FlightMode.HOLD and not server.commander.landed
    return server


def test_px4_low_battery_warns_by_default_and_com_low_bat_act_3_returns_then_lands():
    server = _px4_hovering()
    assert server.params.set("SIM_BAT_PCT", 10.0).ok
    _ticks(server, 0.2)
    assert any(t.startswith("Low battery level") for t in _texts(server))
    assert server.commander.mode is FlightMode.HOLD and server.personality.battery_level == 1  # 0: warn only
    assert _of(server, "SYS_STATUS")[-1].battery_remaining == 10
    server = _px4_hovering()
    assert server.params.set("COM_LOW_BAT_ACT", 3).ok
    assert server.params.set("SIM_BAT_PCT", 6.0).ok
    _ticks(server, 0.2)
    assert server.commander.mode is FlightMode.RTL and server.commander.failsafe
    assert "Failsafe: battery, returning" in _texts(server)
    assert server.personality.heartbeat().system_status == mavlink.MAV_STATE_CRITICAL
    assert server.params.set("SIM_BAT_PCT", 4.0).ok
    _ticks(server, 0.2)
    assert server.commander.mode is FlightMode.LAND and "Failsafe: battery, landing" in _texts(server)
    server.links[0].ep.sent.clear()
    server.links[0].every[BAT] = 1
    server.tick()
    assert _of(server, "BATTERY_STATUS")[-1].charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY
    _ticks(server, 10.0)
    assert not server.commander.armed and not server.vehicle.crashed  # landed and disarmed


def test_px4_com_low_bat_act_2_lands_at_critical_and_thresholds_stay_ordered():
    server = _px4_hovering()
    assert server.params.set("COM_LOW_BAT_ACT", 2).ok
    assert not server.params.set("COM_LOW_BAT_ACT", 1).ok  # not a PX4 value here
    assert not server.params.set("BAT_CRIT_THR", 0.2).ok  # would be above BAT_LOW_THR
    assert server.params.set("SIM_BAT_PCT", 7.0).ok
    _ticks(server, 0.2)
    assert server.commander.mode is FlightMode.LAND


def test_ardupilot_low_voltage_held_batt_low_timer_triggers_batt_fs_low_act_rtl():
    server = _server(personality="ardupilot", arming_delay_s=0.2)
    _ticks(server, 0.3)
    assert _cmd(server, 176, 1.0, float(CopterMode.GUIDED))[0] is CommandResult.ACCEPTED
    assert _cmd(server, 400, 1.0)[0] is CommandResult.ACCEPTED
    server.vehicle.place_in_air(0.0, 0.0, 2.0)
    _ticks(server, 1.0)
    assert server.params.get("BATT_LOW_VOLT") == pytest.approx(3.5)  # 3.5 V per cell, 1S
    assert server.params.set("BATT_FS_LOW_ACT", 2).ok
    assert server.params.set("SIM_BAT_PCT", 15.0).ok  # ~3.71 V at rest, ~3.45 V in hover
    _ticks(server, 9.0)
    assert server.commander.mode is CopterMode.GUIDED  # BATT_LOW_TIMER (10 s) not yet over
    _ticks(server, 1.5)
    assert server.commander.mode is CopterMode.RTL and server.commander.failsafe
    assert any(t.startswith("Battery 1 is low 3.") for t in _texts(server))
    assert server.personality.heartbeat().system_status == mavlink.MAV_STATE_CRITICAL


# ---- bad values --------------------------------------------------------------------------------------

@pytest.mark.parametrize("bad", [{"cells": 0}, {"cells": 1.5}, {"capacity_mah": math.nan}, {"hover_current_a": -1.0},
                                 {"start_remaining": 0.0}, {"start_remaining": math.inf}, {"avionics_current_a": math.nan}])
def test_battery_params_refuse_bad_values(bad):
    with pytest.raises(ValueError):
        BatteryParams(**bad)


@pytest.mark.parametrize("bad", [{"fix_type": 9}, {"satellites": -1}, {"hdop": math.nan}, {"rate_hz": 0.0},
                                 {"vdop": 1000.0}])
def test_gps_params_refuse_bad_values(bad):
    with pytest.raises(ValueError):
        GpsParams(**bad)


def test_bad_battery_parameter_values_change_nothing():
    server = _server()
    before = server.personality.battery.remaining
    for value in (math.nan, math.inf, -1.0, 150.0):
        assert not server.params.set("SIM_BAT_PCT", value).ok
    assert server.personality.battery.remaining == before and server.params.get("SIM_BAT_PCT") == 100.0
    assert not server.params.set("BAT1_CAPACITY", 1000.0).ok  # the pack is the configuration's
    with pytest.raises(ValueError):
        SimServerConfig(battery="big")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        SimServerConfig(gps=None)  # type: ignore[arg-type]


def test_cli_home_flag():
    import argparse

    from sim_vehicle.cli import add_sim_arguments, config_from_args

    p = argparse.ArgumentParser()
    add_sim_arguments(p)
    cfg = config_from_args(p.parse_args(["--home=-35.363261,149.165230,584"]))
    assert (cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m) == (-35.363261, 149.16523, 584.0)
    assert config_from_args(p.parse_args([])).home_lat_deg == pytest.approx(47.397742)
    for bad in ("91,0", "1", "nan,2", "1,2,3,4", "0,200"):
        with pytest.raises(SystemExit):
            p.parse_args(["--home", bad])

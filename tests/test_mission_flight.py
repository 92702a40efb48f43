"""Missions flown by the emulator in simulated time (``SimServer.tick()``, no sockets): PX4
AUTO.MISSION and ArduPilot AUTO take off, fly the waypoints within their acceptance radius, hold,
land and disarm, with MISSION_ITEM_REACHED and MISSION_CURRENT as they go; the geofence's action
on a breach; injected GPS and battery failures."""

import math

import pytest

from link.wire.modes import CopterMode
from sim_vehicle.gps import ned_to_geodetic
from sim_vehicle.mission_items import MissionResult
from sim_vehicle.personality.common import CommandResult, FlightMode
from tests.offline_server import offline_server
from tests.test_mission_protocol import Wire, cmd, item, upload

HOME = (47.397742, 8.545594, 488.0)
DT = 0.005


def at(x, y):
    lat, lon, _ = ned_to_geodetic(x, y, 0.0, *HOME)
    return lat, lon


def fly(server, seconds, until=None):
    track = []
    for _ in range(int(round(seconds / DT))):
        server.tick()
        tr = server.vehicle.truth()
        track.append((server.vehicle.t_s, tr.x_m, tr.y_m, tr.h_m))
        if until is not None and until():
            break
    return track


def reached(server):
    """The MISSION_ITEM_REACHED seqs in order, repeats (PX4 sends each up to 10 more times) folded."""
    out = []
    for m in server.links[0].ep.sent:
        if m.get_type() == "MISSION_ITEM_REACHED" and (not out or out[-1] != m.seq):
            out.append(m.seq)
    return out


def waypoints(first_seq=0):
    """Take off to 2 m, 3 m north, 3 m east of that, back over home, land."""
    s = first_seq
    return [item(s, 22, alt=2.0), item(s + 1, 16, 6, *at(3.0, 0.0), 2.0, p2=0.3),
            item(s + 2, 16, 6, *at(3.0, 3.0), 2.5, p1=1.0, p2=0.3), item(s + 3, 16, 6, *at(0.0, 0.0), 2.0, p2=0.3),
            item(s + 4, 21, 6, 0.0, 0.0, 0.0)]


def mavlink_item(seq, cmd, p1=0.0, p2=0.0):
    """An item of frame MISSION (no position: DO_JUMP, DO_CHANGE_SPEED, ...)."""
    return item(seq, cmd, 2, 0.0, 0.0, 0.0, p1=p1, p2=p2)


def near_track(track, x, y, tol):
    return min(math.hypot(s[1] - x, s[2] - y) for s in track) < tol


def test_px4_flies_a_mission_and_lands():
    server = offline_server(record_events=True)
    wire = Wire()
    assert cmd(server, 176, 1, 4, 4) is CommandResult.TEMPORARILY_REJECTED  # no mission yet
    assert upload(server, wire, waypoints()) == MissionResult.ACCEPTED
    assert cmd(server, 176, 1, 4, 4) is CommandResult.ACCEPTED
    assert server.commander.mode is FlightMode.MISSION
    hb = server.personality.heartbeat()
    assert hb.custom_mode == (4 << 16) | (4 << 24)
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    track = fly(server, 120.0, until=lambda: not server.commander.armed)
    assert not server.commander.armed and server.vehicle.on_ground and not server.vehicle.crashed
    assert reached(server)[:5] == [0, 1, 2, 3, 4]
    assert max(s[3] for s in track) == pytest.approx(2.5, abs=0.3)
    assert near_track(track, 3.0, 0.0, 0.3) and near_track(track, 3.0, 3.0, 0.3)
    assert math.hypot(track[-1][1], track[-1][2]) < 0.5  # landed at home
    cur = [m for m in server.links[0].ep.sent if m.get_type() == "MISSION_CURRENT"]
    assert {m.seq for m in cur} >= {0, 1, 2, 3, 4} and all(m.total == 5 for m in cur)
    assert cur[-1].mission_state in (2, 5)


def test_ardupilot_flies_a_mission_in_auto():
    server = offline_server(personality="ardupilot", record_events=True, arming_delay_s=0.0)
    wire = Wire()
    items = [item(0, 16, 0, *HOME)] + waypoints(1)  # item 0: home
    assert upload(server, wire, items) == MissionResult.ACCEPTED
    assert cmd(server, 176, 1, int(CopterMode.GUIDED)) is CommandResult.ACCEPTED
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    assert cmd(server, 176, 1, int(CopterMode.AUTO)) is CommandResult.ACCEPTED
    track = fly(server, 120.0, until=lambda: not server.commander.armed)
    assert not server.commander.armed and server.vehicle.on_ground and not server.vehicle.crashed
    assert reached(server)[:5] == [1, 2, 3, 4, 5]
    # WPNAV_RADIUS 2 m: the waypoints count as reached from 2 m away
    assert near_track(track, 3.0, 3.0, 2.0)
    texts = [e.text for e in server.events]
    assert "Mission: 1 Takeoff" in texts and "Mission: 5 Land" in texts


def test_ardupilot_auto_refused_on_the_ground_without_takeoff():
    server = offline_server(personality="ardupilot", arming_delay_s=0.0)
    wire = Wire()
    assert cmd(server, 176, 1, int(CopterMode.AUTO)) is CommandResult.FAILED  # no mission
    items = [item(0, 16, 0, *HOME), item(1, 16, 6, *at(3.0, 0.0), 2.0)]
    assert upload(server, wire, items) == MissionResult.ACCEPTED
    assert cmd(server, 176, 1, int(CopterMode.GUIDED)) is CommandResult.ACCEPTED
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    assert cmd(server, 176, 1, int(CopterMode.AUTO)) is CommandResult.FAILED
    assert server.commander.mode is CopterMode.GUIDED


def test_px4_geofence_breach_holds():
    server = offline_server(record_events=True)
    wire = Wire()
    assert server.params.set("GF_MAX_HOR_DIST", 2.0).ok
    mission = [item(0, 22, alt=2.0), item(1, 16, 6, *at(5.0, 0.0), 2.0, p2=0.3)]
    assert upload(server, wire, mission) == MissionResult.ACCEPTED
    assert cmd(server, 176, 1, 4, 4) is CommandResult.ACCEPTED
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    track = fly(server, 30.0, until=lambda: server.commander.mode is FlightMode.HOLD)
    assert server.commander.mode is FlightMode.HOLD  # GF_ACTION 2
    assert any("Geofence breached" in e.text for e in server.events)
    fly(server, 5.0)
    tr = server.vehicle.truth()
    assert 1.9 < math.hypot(tr.x_m, tr.y_m) < 3.0  # stopped just outside, never at 5 m
    assert max(s[1] for s in track) < 3.0


def test_ardupilot_fence_polygon_breach_rtl():
    server = offline_server(personality="ardupilot", record_events=True, arming_delay_s=0.0)
    wire = Wire()
    d = 2.0
    corners = ((d, d), (d, -d), (-d, -d), (-d, d))
    poly = [item(i, 5001, 5, *at(a, b), 0.0, 1, p1=4.0) for i, (a, b) in enumerate(corners)]
    assert upload(server, wire, poly, 1) == MissionResult.ACCEPTED
    assert server.params.set("FENCE_ENABLE", 1).ok
    items = [item(0, 16, 0, *HOME), item(1, 22, alt=2.0), item(2, 16, 6, *at(5.0, 0.0), 2.0)]
    assert upload(server, wire, items) == MissionResult.ACCEPTED
    assert cmd(server, 176, 1, int(CopterMode.GUIDED)) is CommandResult.ACCEPTED
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    assert cmd(server, 176, 1, int(CopterMode.AUTO)) is CommandResult.ACCEPTED
    fly(server, 30.0, until=lambda: server.commander.mode is CopterMode.RTL)
    assert server.commander.mode is CopterMode.RTL  # FENCE_ACTION 1
    assert any(e.text.startswith("Fence Breached") for e in server.events)


def test_px4_failure_injection_needs_sys_failure_en_gps_off_lands():
    server = offline_server(record_events=True)
    assert cmd(server, 420, 4, 1, 0) is CommandResult.DENIED  # SYS_FAILURE_EN 0
    assert server.personality.failures.gps_ok
    assert server.params.set("SYS_FAILURE_EN", 1).ok
    assert cmd(server, 420, 31337, 1, 0) is CommandResult.UNSUPPORTED
    assert cmd(server, 420, 104, 1, 0) is CommandResult.UNSUPPORTED  # rc_signal: PX4 rejects it too
    assert cmd(server, 420, 105, 1, 0) is CommandResult.UNSUPPORTED  # mavlink_signal
    assert cmd(server, 22) is CommandResult.ACCEPTED
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    fly(server, 10.0, until=lambda: server.commander.mode is FlightMode.HOLD)
    assert cmd(server, 420, 4, 1, 0) is CommandResult.ACCEPTED  # GPS off
    fly(server, 1.0)
    assert server.commander.mode is FlightMode.LAND
    mark = len(server.links[0].ep.sent)
    fly(server, 1.0)
    kinds = {m.get_type() for m in server.links[0].ep.sent[mark:]}
    assert "GPS_RAW_INT" not in kinds and "GLOBAL_POSITION_INT" not in kinds
    assert cmd(server, 420, 4, 0, 0) is CommandResult.ACCEPTED  # back
    mark = len(server.links[0].ep.sent)
    fly(server, 1.0)
    assert "GLOBAL_POSITION_INT" in {m.get_type() for m in server.links[0].ep.sent[mark:]}
    assert cmd(server, 420, 4, 4, 0) is CommandResult.UNSUPPORTED  # wrong: not emulated


def test_px4_gps_stuck_freezes_the_reported_fix():
    server = offline_server()
    assert server.params.set("SYS_FAILURE_EN", 1).ok
    assert cmd(server, 22) is CommandResult.ACCEPTED
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    fly(server, 10.0, until=lambda: server.commander.mode is FlightMode.HOLD)
    assert cmd(server, 420, 4, 2, 0) is CommandResult.ACCEPTED  # stuck: the same fix from now on
    fly(server, 0.5)
    mark = len(server.links[0].ep.sent)
    server.vehicle.place_in_air(3.0, 0.0, 1.0)  # 3 m north (HOLD flies it back); the GPS does not say so
    track = fly(server, 0.5)
    gpos = [m for m in server.links[0].ep.sent[mark:] if m.get_type() == "GLOBAL_POSITION_INT"]
    assert min(s[1] for s in track) > 2.0  # the vehicle was 2-3 m north all along
    assert len(gpos) > 1 and len({(m.lat, m.lon) for m in gpos}) == 1
    assert abs(gpos[0].lat - int(round(HOME[0] * 1e7))) < 20  # reported: still (about) over home
    assert cmd(server, 420, 4, 0, 0) is CommandResult.ACCEPTED
    mark = len(server.links[0].ep.sent)
    fly(server, 1.0, until=lambda: any(m.get_type() == "GLOBAL_POSITION_INT" for m in server.links[0].ep.sent[mark:]))
    g = [m for m in server.links[0].ep.sent[mark:] if m.get_type() == "GLOBAL_POSITION_INT"][0]
    lat_true = at(server.vehicle.truth().x_m, 0.0)[0]
    assert abs(g.lat - lat_true * 1e7) < 50 and g.lat - HOME[0] * 1e7 > 90  # the live fix again, north


def test_px4_battery_failure_wrong_is_critical_and_off_stops_its_status():
    server = offline_server(record_events=True)
    assert server.params.set("SYS_FAILURE_EN", 1).ok
    assert server.params.set("COM_LOW_BAT_ACT", 2).ok
    assert cmd(server, 22) is CommandResult.ACCEPTED
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    fly(server, 10.0, until=lambda: server.commander.mode is FlightMode.HOLD)
    assert cmd(server, 420, 100, 4, 0) is CommandResult.ACCEPTED  # wrong: just below BAT_CRIT_THR
    fly(server, 2.0)
    assert 0.05 < server.personality.battery.remaining < 0.07
    assert server.commander.mode is FlightMode.LAND  # COM_LOW_BAT_ACT 2: land at critical
    assert cmd(server, 420, 100, 0, 0) is CommandResult.ACCEPTED
    fly(server, 0.5)
    assert server.personality.battery.remaining > 0.5
    assert cmd(server, 420, 100, 1, 0) is CommandResult.ACCEPTED  # off: BATTERY_STATUS stops
    mark = len(server.links[0].ep.sent)
    fly(server, 2.0)
    assert "BATTERY_STATUS" not in {m.get_type() for m in server.links[0].ep.sent[mark:]}
    assert cmd(server, 420, 100, 0, 0) is CommandResult.ACCEPTED
    mark = len(server.links[0].ep.sent)
    fly(server, 2.0)
    assert "BATTERY_STATUS" in {m.get_type() for m in server.links[0].ep.sent[mark:]}


def test_ardupilot_has_no_inject_failure():
    server = offline_server(personality="ardupilot")
    assert cmd(server, 420, 4, 1, 0) is CommandResult.UNSUPPORTED


def test_px4_motor_failure_stops_that_rotor_and_the_vehicle_comes_down():
    server = offline_server(record_events=True)
    assert server.params.set("SYS_FAILURE_EN", 1).ok
    assert cmd(server, 22) is CommandResult.ACCEPTED
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    fly(server, 10.0, until=lambda: server.commander.mode is FlightMode.HOLD)
    assert cmd(server, 420, 101, 1, 7) is CommandResult.DENIED  # no motor 7
    assert cmd(server, 420, 101, 1, 1) is CommandResult.ACCEPTED  # CA_FAILURE_MODE 0: no effect
    fly(server, 1.0)
    assert server.vehicle.rotor_commands_n[0] > 0.0 and server.commander.mode is FlightMode.HOLD
    assert any("CA_FAILURE_MODE" in e.text for e in server.events)
    assert server.params.set("CA_FAILURE_MODE", 1).ok  # now motor 1 stops
    track = fly(server, 5.0, until=lambda: server.vehicle.on_ground)
    assert server.vehicle.rotor_commands_n[0] == 0.0
    assert server.vehicle.on_ground and min(s[3] for s in track) < 0.05  # it could not stay up
    assert cmd(server, 420, 101, 0, 1) is CommandResult.ACCEPTED
    server.tick()
    assert server.vehicle.mixer.__class__.__name__ == "Mixer"


def test_px4_rtl_item_switches_to_return_and_do_jump_repeats():
    server = offline_server(record_events=True)
    wire = Wire()
    # take off, A, B, jump back to A once (A, B again), then RTL
    mission = [item(0, 22, alt=2.0), item(1, 16, 6, *at(2.0, 0.0), 2.0, p2=0.3),
               item(2, 16, 6, *at(2.0, 2.0), 2.0, p2=0.3),
               mavlink_item(3, 177, p1=1.0, p2=1.0), item(4, 20, 2, 0.0, 0.0, 0.0)]
    assert upload(server, wire, mission) == MissionResult.ACCEPTED
    assert cmd(server, 300, 0.0, 0.0) is CommandResult.ACCEPTED  # MAV_CMD_MISSION_START
    assert server.commander.mode is FlightMode.MISSION
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    fly(server, 60.0, until=lambda: server.commander.mode is FlightMode.RTL)
    assert server.commander.mode is FlightMode.RTL
    assert reached(server) == [0, 1, 2, 1, 2, 4]  # the jump (3, not reported) flew 1 and 2 once more
    track = fly(server, 120.0, until=lambda: not server.commander.armed)
    assert not server.commander.armed and math.hypot(track[-1][1], track[-1][2]) < 0.3


def test_px4_mission_without_takeoff_item_takes_off_to_mis_takeoff_alt_first():
    server = offline_server()
    wire = Wire()
    assert upload(server, wire, [item(0, 16, 6, *at(2.0, 0.0), 1.5, p2=0.3)]) == MissionResult.ACCEPTED
    assert cmd(server, 176, 1, 4, 4) is CommandResult.ACCEPTED
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    track = fly(server, 30.0, until=lambda: server.personality.mission.finished)
    climb = [s for s in track if s[3] < 0.9]
    assert max(abs(s[1]) for s in climb) < 0.1  # straight up to MIS_TAKEOFF_ALT (1 m) first
    assert server.personality.mission.finished and server.commander.mode is FlightMode.MISSION
    fly(server, 3.0)
    tr = server.vehicle.truth()
    assert math.hypot(tr.x_m - 2.0, tr.y_m) < 0.3 and abs(tr.h_m - 1.5) < 0.2  # holds the last point


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_rtl_returns_to_the_nearest_rally_point(personality):
    server = offline_server(personality=personality, arming_delay_s=0.0)
    wire = Wire()
    rally = [item(0, 5100, 6, *at(6.0, 3.0), 5.0, mission_type=2),
             item(1, 5100, 6, *at(-20.0, 0.0), 5.0, mission_type=2)]
    assert upload(server, wire, rally, 2) == MissionResult.ACCEPTED
    if personality == "px4":
        assert cmd(server, 22) is CommandResult.ACCEPTED
        assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
        fly(server, 10.0, until=lambda: server.commander.mode is FlightMode.HOLD)
    else:
        assert cmd(server, 176, 1, int(CopterMode.GUIDED)) is CommandResult.ACCEPTED
        assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
        assert cmd(server, 22, 0, 0, 0, 0, 0, 0, 1.0) is CommandResult.ACCEPTED
        fly(server, 10.0, until=lambda: server.vehicle.truth().h_m > 0.95)
    server.vehicle.place_in_air(6.0, 0.0, 1.0)  # 6 m from home, 3 m from the first rally point
    assert cmd(server, 20) is CommandResult.ACCEPTED
    track = fly(server, 200.0, until=lambda: not server.commander.armed)
    assert not server.commander.armed and not server.vehicle.crashed
    assert math.hypot(track[-1][1] - 6.0, track[-1][2] - 3.0) < 0.3  # landed at the rally point


def test_px4_mission_replaced_in_flight_flies_the_new_one():
    """PX4 accepts an upload while it flies a mission (no DENIED): the new mission is flown
    from its current item (0), its take-off already done."""
    server = offline_server()
    wire = Wire()
    assert upload(server, wire, [item(0, 22, alt=2.0), item(1, 16, 6, *at(4.0, 0.0), 2.0, p2=0.3),
                                 item(2, 16, 6, *at(8.0, 0.0), 2.0, p2=0.3)]) == MissionResult.ACCEPTED
    assert cmd(server, 176, 1, 4, 4) is CommandResult.ACCEPTED
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    fly(server, 30.0, until=lambda: server.personality.mission.current == 1 and server.vehicle.truth().x_m > 1.0)
    new = [item(0, 22, alt=2.0), item(1, 16, 6, *at(0.0, 3.0), 2.0, p2=0.3), item(2, 21, 6, 0.0, 0.0, 0.0)]
    assert upload(server, wire, new) == MissionResult.ACCEPTED
    assert server.commander.mode is FlightMode.MISSION
    track = fly(server, 60.0, until=lambda: not server.commander.armed)
    assert not server.commander.armed
    assert near_track(track, 0.0, 3.0, 0.3) and max(s[1] for s in track) < 3.0  # never went on to 4 / 8 m north
    assert math.hypot(track[-1][1], track[-1][2] - 3.0) < 0.5

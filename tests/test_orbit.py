"""MAV_CMD_DO_ORBIT on the PX4 personality (sim_vehicle/orbit.py, PX4's FlightTaskOrbit), sent as
MAVSDK's do_orbit sends it (COMMAND_INT, frame GLOBAL_RELATIVE_ALT with an AMSL altitude) and
flown in simulated time (``SimServer.tick()``, no sockets): ORBIT mode (POSCTL main mode, sub-mode
ORBIT), the approach to the circle, the circle itself at its radius, speed, direction, altitude
and yaw behaviour; DO_ORBIT on the ground (PX4 switches to ORBIT there too, which prevents arming;
armed, it takes off to the circle); ORBIT_EXECUTION_STATUS while orbiting; the refusals."""

import math

import pytest

from link.transport import mavlink
from sim_vehicle.gps import ned_to_geodetic
from sim_vehicle.orbit import Orbit
from sim_vehicle.personality.common import CommandResult, FlightMode
from tests.offline_server import offline_server
from tests.test_mission_protocol import Wire, cmd, send, sent

DT = 0.005
ORBIT_CUSTOM_MODE = 3 << 16 | 1 << 24  # PX4_CUSTOM_MAIN_MODE_POSCTL, PX4_CUSTOM_SUB_MODE_POSCTL_ORBIT


def orbit_int(server, wire, radius, speed, yaw_behaviour, x, y, h_above_home):
    """DO_ORBIT as MAVSDK's ActionImpl::do_orbit_async packs it; its COMMAND_ACK result."""
    cfg = server.config
    lat, lon, _ = ned_to_geodetic(x, y, 0.0, cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m)
    mark = len(server.links[0].ep.sent)
    send(server, wire, mavlink.MAVLink_command_int_message(
        1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, 34, 0, 0, radius, speed, float(yaw_behaviour), math.nan,
        int(round(lat * 1e7)), int(round(lon * 1e7)), cfg.home_alt_m + h_above_home))
    (ack,) = sent(server, kind="COMMAND_ACK", since=mark)
    assert ack.command == 34
    return CommandResult(ack.result)


def flying(**cfg):
    server = offline_server(**cfg)
    assert cmd(server, 22) is CommandResult.ACCEPTED
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    for _ in range(int(8.0 / DT)):
        server.tick()
        if server.commander.mode is FlightMode.HOLD:
            break
    assert server.commander.mode is FlightMode.HOLD and not server.commander.landed
    return server


def fly(server, seconds):
    track = []
    for _ in range(int(round(seconds / DT))):
        server.tick()
        tr = server.vehicle.truth()
        track.append((server.vehicle.t_s, tr.x_m, tr.y_m, tr.h_m, tr.yaw_rad))
    return track


def test_do_orbit_flies_the_circle_clockwise_nose_to_the_centre_then_rtl():
    server = flying()
    wire = Wire()
    cx, cy = 12.0, -9.0  # 15 m away: an approach first
    assert orbit_int(server, wire, 4.0, 1.5, 0, cx, cy, 3.0) is CommandResult.ACCEPTED
    assert server.commander.mode is FlightMode.ORBIT
    hb = sent(server, kind="HEARTBEAT")[-1]  # right after the ACK
    assert hb.custom_mode == ORBIT_CUSTOM_MODE
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_GUIDED_ENABLED and hb.base_mode & mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    track = fly(server, 45.0)
    on = [s for s in track if not server.personality.orbit.approaching and s[0] > track[0][0] + 25.0]
    assert on, "never reached the circle"
    radii = [math.hypot(s[1] - cx, s[2] - cy) for s in on]
    assert min(radii) > 3.6 and max(radii) < 4.4  # radius 4 m
    assert all(abs(s[3] - 3.0) < 0.3 for s in on)  # at the centre's altitude (AMSL in, above home here)
    a, b = on[0], on[-1]
    angle = lambda s: math.atan2(s[2] - cy, s[1] - cx)
    swept = 0.0
    for p, q in zip(on, on[1:]):
        swept += math.atan2(math.sin(angle(q) - angle(p)), math.cos(angle(q) - angle(p)))
    assert swept > 0.0  # from north to east: clockwise seen from above
    speed = abs(swept) * 4.0 / (b[0] - a[0])
    assert speed == pytest.approx(1.5, abs=0.1)
    for s in on[::200]:  # nose to the centre (yaw behaviour 0)
        want = math.atan2(cy - s[2], cx - s[1])
        assert abs(math.atan2(math.sin(s[4] - want), math.cos(s[4] - want))) < math.radians(10.0)
    assert cmd(server, 20) is CommandResult.ACCEPTED and server.commander.mode is FlightMode.RTL


def test_do_orbit_negative_radius_is_counter_clockwise_and_a_new_command_changes_the_running_orbit():
    server = flying()
    wire = Wire()
    here = server.vehicle.truth()
    assert orbit_int(server, wire, -3.0, 1.0, 1, here.x_m + 3.0, here.y_m, 1.0) is CommandResult.ACCEPTED
    heading = server.vehicle.truth().yaw_rad
    track = fly(server, 25.0)
    orb = server.personality.orbit
    assert not orb.approaching and orb.v == pytest.approx(-1.0)
    cx, cy = orb.cx, orb.cy
    last = track[-2000:]
    swept = sum(math.atan2(math.sin(b - a), math.cos(b - a)) for a, b in zip(
        [math.atan2(s[2] - cy, s[1] - cx) for s in last], [math.atan2(s[2] - cy, s[1] - cx) for s in last[1:]]))
    assert swept < 0.0  # counter-clockwise
    assert all(abs(math.atan2(math.sin(s[4] - heading), math.cos(s[4] - heading))) < math.radians(5.0)
               for s in last)  # yaw behaviour 1: the heading when commanded
    # a second DO_ORBIT while orbiting: NaN radius keeps it, the speed changes (limited to sqrt(2 r))
    assert orbit_int(server, wire, math.nan, 5.0, math.nan, cx, cy, 1.0) is CommandResult.ACCEPTED
    assert orb.r == pytest.approx(3.0) and orb.v == pytest.approx(-math.sqrt(6.0))


def test_do_orbit_disarmed_on_the_ground_switches_to_orbit_which_prevents_arming():
    """PX4's Commander accepts DO_ORBIT whenever ORBIT's requirements hold (a position), on the
    ground too; ORBIT has mode_req_prevent_arming (mode_requirements.cpp)."""
    server = offline_server(record_events=True)
    wire = Wire()
    assert orbit_int(server, wire, 5.0, 1.0, 0, 10.0, 0.0, 5.0) is CommandResult.ACCEPTED
    assert server.commander.mode is FlightMode.ORBIT
    assert cmd(server, 400, 1.0) is server.commander.refusal
    assert "Arming denied: in ORBIT mode, switch to HOLD" in [e.text for e in server.events]
    fly(server, 1.0)
    assert sent(server, kind="ORBIT_EXECUTION_STATUS") == []  # nothing flown, nothing reported
    assert cmd(server, 176, 1, 4, 3) is CommandResult.ACCEPTED and cmd(server, 400, 1.0) is CommandResult.ACCEPTED


def test_do_orbit_armed_on_the_ground_takes_off_to_the_circle():
    """Armed and landed, the orbit's setpoint above the vehicle is a take-off (FlightTask
    _checkTakeoff); with the altitude kept (NaN: the vehicle's own) it stays on the ground and
    COM_DISARM_PRFLT disarms it."""
    server = offline_server()
    wire = Wire()
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    fly(server, 0.5)
    here = server.vehicle.truth()
    assert orbit_int(server, wire, 3.0, 1.0, 0, here.x_m + 3.0, here.y_m, 3.0) is CommandResult.ACCEPTED
    track = fly(server, 30.0)
    assert server.commander.armed and not server.commander.landed
    orb = server.personality.orbit
    last = track[-1000:]
    assert all(abs(s[3] - 3.0) < 0.3 for s in last)
    assert all(abs(math.hypot(s[1] - orb.cx, s[2] - orb.cy) - 3.0) < 0.4 for s in last)
    server = offline_server(record_events=True)
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    fly(server, 0.5)
    assert orbit_int(server, wire, 3.0, 1.0, 0, 3.0, 0.0, math.nan) is CommandResult.ACCEPTED
    track = fly(server, 11.0)
    assert max(s[3] for s in track) < 0.05 and not server.commander.armed
    assert server.commander.mode is FlightMode.HOLD and "Auto-disarmed: no takeoff" in [e.text for e in server.events]


def test_orbit_execution_status_streams_while_orbiting_at_px4s_rates():
    """PX4: ORBIT_EXECUTION_STATUS at 5 Hz on the ONBOARD link, 2 Hz on the NORMAL (GCS) link, only
    while FlightTaskOrbit publishes orbit_status; REQUEST_MESSAGE has nothing to send otherwise."""
    server = offline_server(per_link_rates=True)
    wire = Wire()
    assert cmd(server, 22) is CommandResult.ACCEPTED and cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    fly(server, 8.0)
    assert sent(server, 0, "ORBIT_EXECUTION_STATUS") == sent(server, 1, "ORBIT_EXECUTION_STATUS") == []
    assert cmd(server, 512, float(mavlink.MAVLINK_MSG_ID_ORBIT_EXECUTION_STATUS)) is CommandResult.DENIED
    cx, cy = 4.0, 0.0
    assert orbit_int(server, wire, -4.0, 1.0, 0, cx, cy, 2.0) is CommandResult.ACCEPTED
    marks = [len(server.links[i].ep.sent) for i in (0, 1)]
    fly(server, 10.0)
    onboard = sent(server, 0, "ORBIT_EXECUTION_STATUS", marks[0])
    normal = sent(server, 1, "ORBIT_EXECUTION_STATUS", marks[1])
    assert len(onboard) == pytest.approx(50, abs=1) and len(normal) == pytest.approx(20, abs=1)
    cfg = server.config
    lat, lon, _ = ned_to_geodetic(cx, cy, 0.0, cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m)
    m = onboard[-1]
    assert m.radius == pytest.approx(-4.0) and m.frame == mavlink.MAV_FRAME_GLOBAL  # counter-clockwise
    assert (m.x, m.y) == (int(round(lat * 1e7)), int(round(lon * 1e7)))
    assert m.z == pytest.approx(cfg.home_alt_m + 2.0, abs=0.05)  # the setpoint's altitude, AMSL
    assert m.time_usec == pytest.approx(server.vehicle.t_s * 1e6, abs=0.25e6)
    assert cmd(server, 20) is CommandResult.ACCEPTED  # RTL: the orbit ends, so does the stream
    mark = len(server.links[0].ep.sent)
    fly(server, 2.0)
    assert sent(server, 0, "ORBIT_EXECUTION_STATUS", mark) == []


def test_do_orbit_refused_outside_the_radius_limits():
    wire = Wire()
    server = flying()
    assert orbit_int(server, wire, 0.5, 1.0, 0, 10.0, 0.0, 5.0) is CommandResult.DENIED
    assert server.params.set("MC_ORBIT_RAD_MAX", 50.0).ok
    assert orbit_int(server, wire, 60.0, 1.0, 0, 10.0, 0.0, 5.0) is CommandResult.DENIED
    assert server.commander.mode is FlightMode.HOLD
    server = offline_server(personality="ardupilot")
    assert orbit_int(server, wire, 5.0, 1.0, 0, 10.0, 0.0, 5.0) is CommandResult.UNSUPPORTED


def test_orbit_limits_the_centripetal_acceleration_and_starts_as_px4():
    orb = Orbit()
    orb.activate(1.0, 2.0, 3.0, 0.5)
    assert (orb.cx, orb.cy, orb.h, orb.r, orb.v) == (1.0, 2.0, 3.0, 1.0, 1.0)  # centre here, 1 m, 1 m/s
    assert orb.command(2.0, 9.0, math.nan, None, math.nan, 0.0)
    assert orb.v == pytest.approx(2.0)  # sqrt(2 m/s^2 * 2 m)
    assert not orb.command(2000.0, 1.0, math.nan, None, math.nan, 0.0) and orb.r == 2.0  # > MC_ORBIT_RAD_MAX

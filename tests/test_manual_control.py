"""Manual position / altitude modes with MANUAL_CONTROL sticks, in simulated time on a
socket-less server: PX4 POSCTL / ALTCTL (refused without stick input; the stick loss failsafe),
ArduPilot LOITER / ALT_HOLD; out-of-range input ignored."""

import math

import pytest

from link.transport import mavlink
from link.wire.modes import CopterMode
from sim_vehicle.personality.common import CommandResult, FlightMode
from tests.offline_server import offline_server
from tests.test_mission_protocol import Wire, cmd

DT = 0.005


def sticks(server, wire, x=0, y=0, z=500, r=0):
    server.handle_messages(server.links[0], [wire(mavlink.MAVLink_manual_control_message(1, x, y, z, r, 0))])


def fly_sticks(server, wire, seconds, **axes):
    """Tick for ``seconds`` of sim time, sending the sticks at 50 Hz (every 4th period)."""
    track = []
    for k in range(int(round(seconds / DT))):
        if k % 4 == 0 and axes.get("send", True):
            sticks(server, wire, **{a: v for a, v in axes.items() if a != "send"})
        server.tick()
        tr = server.vehicle.truth()
        track.append((server.vehicle.t_s, tr.x_m, tr.y_m, tr.h_m, tr.vx_m_s))
    return track


def test_px4_posctl_needs_sticks_climbs_flies_holds_and_fails_safe_when_they_stop():
    server = offline_server(record_events=True)
    wire = Wire()
    assert cmd(server, 176, 1, 3, 0) is CommandResult.TEMPORARILY_REJECTED  # no manual control input
    fly_sticks(server, wire, 0.2)
    assert cmd(server, 176, 1, 3, 0) is CommandResult.ACCEPTED
    assert server.commander.mode is FlightMode.POSCTL
    hb = server.personality.heartbeat()
    assert hb.custom_mode == 3 << 16 and hb.base_mode & mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    fly_sticks(server, wire, 2.0)  # throttle centred: stays on the ground
    assert server.vehicle.truth().h_m < 0.05
    track = fly_sticks(server, wire, 3.0, z=900)  # climb
    assert track[-1][3] > 1.0
    track = fly_sticks(server, wire, 3.0)  # centred: holds the altitude
    h = [s[3] for s in track[-200:]]
    assert max(h) - min(h) < 0.1
    track = fly_sticks(server, wire, 3.0, x=1000)  # full forward: north at up to 2 m/s
    assert track[-1][1] > 2.0 and max(s[4] for s in track) < 2.3
    track = fly_sticks(server, wire, 4.0)  # centred: brakes and holds
    assert abs(track[-1][4]) < 0.1
    x_hold = track[-1][1]
    fly_sticks(server, wire, 0.4, send=False)
    assert server.commander.mode is FlightMode.POSCTL  # within COM_RC_LOSS_T
    fly_sticks(server, wire, 0.3, send=False)
    assert server.commander.mode is FlightMode.RTL  # NAV_RCL_ACT: Return
    assert any("manual control lost" in e.text for e in server.events)
    assert x_hold > 2.0


def test_px4_altctl_tilts_with_the_stick_and_holds_altitude():
    server = offline_server()
    wire = Wire()
    fly_sticks(server, wire, 0.1)
    assert cmd(server, 176, 1, 2, 0) is CommandResult.ACCEPTED
    assert server.commander.mode is FlightMode.ALTCTL
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    fly_sticks(server, wire, 3.0, z=900)
    track = fly_sticks(server, wire, 1.0, y=600)  # right: accelerates east, no position hold
    assert track[-1][2] > 0.2 and server.vehicle.truth().vy_m_s > 0.5
    assert abs(track[-1][3] - track[0][3]) < 0.2  # throttle centred: the altitude is held


def test_ardupilot_loiter_and_alt_hold_with_sticks():
    server = offline_server(personality="ardupilot", arming_delay_s=0.0)
    wire = Wire()
    fly_sticks(server, wire, 0.1)
    assert cmd(server, 176, 1, int(CopterMode.ALT_HOLD)) is CommandResult.ACCEPTED
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    track = fly_sticks(server, wire, 3.0, z=900)  # throttle up takes off
    assert track[-1][3] > 1.0
    assert cmd(server, 176, 1, int(CopterMode.LOITER)) is CommandResult.ACCEPTED
    track = fly_sticks(server, wire, 3.0, x=1000)
    assert track[-1][1] > 2.0
    track = fly_sticks(server, wire, 3.0)
    assert abs(track[-1][4]) < 0.1  # LOITER with centred sticks holds


def test_out_of_range_sticks_are_ignored():
    server = offline_server()
    wire = Wire()
    sticks(server, wire, x=2000)
    sticks(server, wire, z=-5)
    assert server.counters["manual_control_invalid"] == 2 and server.counters["manual_control"] == 0
    assert cmd(server, 176, 1, 3, 0) is CommandResult.TEMPORARILY_REJECTED
    assert math.isinf(server.personality.sticks.t_s)


def test_stick_parameters_scale_the_sticks_and_bad_values_are_refused():
    server = offline_server()
    wire = Wire()
    assert server.params.set("MPC_VEL_MANUAL", 1.0).ok
    assert not server.params.set("MPC_VEL_MANUAL", math.nan).ok
    assert not server.params.set("MPC_VEL_MANUAL", 0.0).ok
    fly_sticks(server, wire, 0.1)
    assert cmd(server, 176, 1, 3, 0) is CommandResult.ACCEPTED
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    fly_sticks(server, wire, 3.0, z=900)
    track = fly_sticks(server, wire, 4.0, x=1000)
    steady = [s[4] for s in track[-200:]]  # the last second
    assert abs(sum(steady) / len(steady) - 1.0) < 0.1  # full stick: MPC_VEL_MANUAL
    ap = offline_server(personality="ardupilot")
    assert ap.params.set("LOIT_SPEED", 150).ok and ap.personality.stick_config().max_xy_speed_m_s == 1.5
    assert ap.params.set("ANGLE_MAX", 1500).ok
    assert ap.personality.stick_config().max_tilt_rad == pytest.approx(math.radians(15.0))

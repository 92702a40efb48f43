"""RTL in both personalities, flown by the emulator's onboard position controller in simulated time
(``SimServer.tick()``, no sockets): the return altitude rules of PX4 and ArduCopter, climb before
return, the return home, PX4's descend/delay stage, ArduPilot's loiter, landing and disarm;
MAV_CMD_NAV_RETURN_TO_LAUNCH and set-mode RTL; PX4's offboard-loss default ending in RTL."""

from __future__ import annotations

import math

import pytest

from sim_vehicle.autopilot import Autopilot, AutopilotConfig, ardupilot_return_altitude
from sim_vehicle.command_protocol import CMD_NAV_RETURN_TO_LAUNCH
from sim_vehicle.mavlink_server import SimServer, SimServerConfig
from sim_vehicle.personality.common import CommandResult, FlightMode
from link.wire.modes import CopterMode

PX4_AUTO_RTL = 84148224  # custom_mode of AUTO.RTL: 4 << 16 | 5 << 24
DT = 0.005


class _Capture:
    stats = None

    def __init__(self) -> None:
        self.sent: list = []

    def send(self, msg) -> bool:
        self.sent.append(msg)
        return True


class _Link:
    name = "mavlink"
    px4 = None

    def __init__(self) -> None:
        self.ep = _Capture()
        self.every: dict[int, int] = {}


class _Msg:
    def get_srcSystem(self) -> int:
        return 255

    def get_srcComponent(self) -> int:
        return 190


def _server(**cfg) -> tuple[SimServer, _Link]:
    cfg.setdefault("mavlink_url", "udpin:127.0.0.1:0")
    server = SimServer(SimServerConfig(**cfg))
    link = _Link()
    server.links = [link]
    server.events: list = []  # type: ignore[attr-defined]
    server.on_event = server.events.append
    return server, link


def _cmd(server, link, command, *p) -> CommandResult:
    params = tuple(p) + (math.nan,) * (7 - len(p))
    n = len(link.ep.sent)
    server._command(link, _Msg(), command, params)
    ack = next(m for m in link.ep.sent[n:] if m.get_type() == "COMMAND_ACK")
    return CommandResult(ack.result)


def _fly(server, seconds, until=None):
    """Tick for up to ``seconds`` of sim time, recording (t, x, y, h, rtl phase)."""
    track = []
    for _ in range(int(round(seconds / DT))):
        server.tick()
        tr = server.vehicle.truth()
        track.append((server.vehicle.t_s, tr.x_m, tr.y_m, tr.h_m, server.autopilot.rtl_phase))
        if until is not None and until():
            break
    return track


def _texts(server) -> list[str]:
    return [e.text for e in server.events]


# ---- the return-altitude rules --------------------------------------------------------------------

def test_px4_return_altitude_cone_and_never_down():
    ap = Autopilot(1.31, config=AutopilotConfig())  # RTL_RETURN_ALT 60, RTL_MIN_DIST 10, cone 45, NAV_ACC_RAD 10
    assert ap.return_altitude(3.0, 4.0, 1.0) == pytest.approx(10.0)  # within NAV_ACC_RAD: twice the distance
    assert ap.return_altitude(30.0, 40.0, 1.0) == pytest.approx(60.0)  # far: RTL_RETURN_ALT
    assert ap.return_altitude(0.1, 0.0, 1.0) == pytest.approx(1.0)  # never descends to return
    assert ap.return_altitude(300.0, 0.0, 80.0) == pytest.approx(80.0)  # above RTL_RETURN_ALT: current altitude


def test_ardupilot_return_altitude_follows_compute_return_target():
    # far from home: RTL_ALT (15 m), at least the current altitude + RTL_CLIMB_MIN
    assert ardupilot_return_altitude(1000.0, 10.0, 15.0) == pytest.approx(15.0)
    assert ardupilot_return_altitude(1000.0, 30.0, 15.0) == pytest.approx(30.0)
    assert ardupilot_return_altitude(1000.0, 10.0, 15.0, climb_min_m=10.0) == pytest.approx(20.0)
    # near home the cone (slope 3) lowers it, but never below h + RTL_ABS_MIN_CLIMB (2.5 m)
    assert ardupilot_return_altitude(10.0, 5.0, 50.0) == pytest.approx(30.0)
    assert ardupilot_return_altitude(0.1, 1.0, 15.0) == pytest.approx(3.5)
    assert ardupilot_return_altitude(10.0, 5.0, 50.0, cone_slope=0.4) == pytest.approx(50.0)  # too shallow: no cone


def test_autopilot_config_validates_the_rtl_stage_parameters():
    for bad in ({"rtl_descend_alt_m": 0.0}, {"rtl_descend_speed_m_s": math.nan}, {"rtl_land_delay_s": math.inf},
                {"rtl_land_delay_s": math.nan}):
        with pytest.raises(ValueError):
            AutopilotConfig(**bad)
    assert AutopilotConfig(rtl_land_delay_s=-1.0).rtl_land_delay_s == -1.0  # hover for ever


# ---- PX4 ----------------------------------------------------------------------------------------

def _px4_in_air_at(x, y, h, **cfg):
    """Armed, taken off to 1 m in AUTO.TAKEOFF, then moved to (x, y, h) at rest (HOLD)."""
    server, link = _server(**cfg)
    assert _cmd(server, link, 22) is CommandResult.ACCEPTED
    assert _cmd(server, link, 400, 1.0) is CommandResult.ACCEPTED
    _fly(server, 6.0, until=lambda: server.commander.mode is FlightMode.HOLD)
    assert server.commander.mode is FlightMode.HOLD and not server.commander.landed
    server.vehicle.place_in_air(x, y, h)
    return server, link


def test_px4_rtl_command_climbs_first_returns_lands_and_disarms():
    server, link = _px4_in_air_at(3.0, 4.0, 1.0)
    assert _cmd(server, link, CMD_NAV_RETURN_TO_LAUNCH) is CommandResult.ACCEPTED
    assert server.commander.mode is FlightMode.RTL
    hb = [m for m in link.ep.sent if m.get_type() == "HEARTBEAT"][-1]  # sent right after the ACK
    assert hb.custom_mode == PX4_AUTO_RTL
    track = _fly(server, 80.0, until=lambda: not server.commander.armed)
    assert not server.commander.armed and not server.vehicle.crashed and server.vehicle.on_ground
    # within NAV_ACC_RAD the return altitude is twice the distance: 10 m, reached before leaving
    peak = max(track, key=lambda s: s[3])
    assert peak[3] == pytest.approx(10.0, abs=0.4)
    climb = [s for s in track if s[4] == "climb"]
    assert climb and max(math.hypot(s[1] - 3.0, s[2] - 4.0) for s in climb) < 0.3  # vertical climb
    ret = [s for s in track if s[4] == "return"]
    assert min(s[3] for s in ret) > 9.5  # the return leg at the return altitude
    t, x, y, h, _ = track[-1]
    assert math.hypot(x, y) < 0.3 and h < 0.05  # landed at home
    texts = _texts(server)
    assert "Landing detected" in texts and "Auto-disarmed after landing" in texts
    assert server.commander.mode is FlightMode.HOLD  # a disarm leaves RTL (the emulator's default)


def test_px4_rtl_descend_alt_and_land_delay():
    server, link = _px4_in_air_at(12.0, 0.0, 1.0)
    for name, value in (("RTL_RETURN_ALT", 4.0), ("RTL_DESCEND_ALT", 2.0), ("RTL_LAND_DELAY", 1.0)):
        assert server.params.set(name, value).ok
    assert _cmd(server, link, 176, 1.0, 4.0, 5.0) is CommandResult.ACCEPTED  # set-mode AUTO.RTL
    track = _fly(server, 60.0, until=lambda: not server.commander.armed)
    assert not server.commander.armed and not server.vehicle.crashed
    phases = [s[4] for s in track]
    order = [p for i, p in enumerate(phases) if i == 0 or phases[i - 1] != p]
    assert order == ["climb", "return", "descend", "delay", "land"]
    assert max(s[3] for s in track) == pytest.approx(4.0, abs=0.25)  # past RTL_MIN_DIST: RTL_RETURN_ALT
    delay = [s for s in track if s[4] == "delay"]
    assert len(delay) * DT == pytest.approx(1.0, abs=2 * DT)  # RTL_LAND_DELAY
    assert all(abs(s[3] - 2.0) < 0.3 for s in delay) and all(math.hypot(s[1], s[2]) < 0.3 for s in delay)


def test_px4_rtl_land_delay_minus_one_hovers_and_rtl_is_not_armable():
    server, link = _px4_in_air_at(0.5, 0.0, 1.0)
    assert server.params.set("RTL_LAND_DELAY", -1.0).ok
    assert _cmd(server, link, CMD_NAV_RETURN_TO_LAUNCH) is CommandResult.ACCEPTED
    _fly(server, 10.0)
    tr = server.vehicle.truth()
    assert server.commander.armed and server.autopilot.rtl_phase == "delay" and tr.h_m == pytest.approx(1.0, abs=0.1)
    # on the ground in RTL, arming is refused (PX4: RTL prevents arming)
    server, link = _server()
    assert _cmd(server, link, 176, 1.0, 4.0, 5.0) is CommandResult.ACCEPTED
    assert _cmd(server, link, 400, 1.0) is CommandResult.DENIED


def test_px4_offboard_loss_default_is_position_mode_ending_in_rtl():
    cfg = SimServerConfig()
    assert cfg.offboard_loss_action == 0
    server, _ = _server()
    assert server.commander.config.offboard_loss_action == 0
    assert server.params.get("COM_OBL_RC_ACT") == 0


# ---- ArduPilot ------------------------------------------------------------------------------------

def test_ardupilot_rtl_climbs_returns_loiters_lands_and_disarms():
    server, link = _server(personality="ardupilot", arming_delay_s=0.2)
    _fly(server, 0.3)
    assert _cmd(server, link, 176, 1.0, float(CopterMode.GUIDED)) is CommandResult.ACCEPTED
    assert _cmd(server, link, 400, 1.0) is CommandResult.ACCEPTED
    assert server.params.set("RTL_ALT", 400.0).ok  # 4 m (default 15 m)
    server.vehicle.place_in_air(3.0, 4.0, 1.0)
    assert _cmd(server, link, CMD_NAV_RETURN_TO_LAUNCH) is CommandResult.ACCEPTED
    assert server.commander.mode is CopterMode.RTL
    hb = [m for m in link.ep.sent if m.get_type() == "HEARTBEAT"][-1]
    assert hb.custom_mode == 6
    track = _fly(server, 60.0, until=lambda: not server.commander.armed)
    assert not server.commander.armed and not server.vehicle.crashed and server.vehicle.on_ground
    assert max(s[3] for s in track) == pytest.approx(4.0, abs=0.25)  # RTL_ALT (the cone allows 15 m here)
    climb = [s for s in track if s[4] == "climb"]
    assert climb and max(math.hypot(s[1] - 3.0, s[2] - 4.0) for s in climb) < 0.3
    loiter = [s for s in track if s[4] == "delay"]
    assert len(loiter) * DT == pytest.approx(5.0, abs=2 * DT)  # RTL_LOIT_TIME 5000 ms above home
    assert all(abs(s[3] - 4.0) < 0.3 and math.hypot(s[1], s[2]) < 0.3 for s in loiter)
    t, x, y, h, _ = track[-1]
    assert math.hypot(x, y) < 0.3 and h < 0.05
    assert "Land complete" in _texts(server) and "Disarming motors" in _texts(server)


def test_ardupilot_rtl_near_home_climbs_the_minimum_and_mode_six_is_rtl():
    server, link = _server(personality="ardupilot", arming_delay_s=0.2)
    _fly(server, 0.3)
    assert _cmd(server, link, 176, 1.0, float(CopterMode.GUIDED)) is CommandResult.ACCEPTED
    assert _cmd(server, link, 400, 1.0) is CommandResult.ACCEPTED
    server.vehicle.place_in_air(0.05, 0.0, 1.0)
    assert _cmd(server, link, 176, 1.0, 6.0) is CommandResult.ACCEPTED
    track = _fly(server, 12.0)
    # cone slope 3 at 5 cm from home: h + RTL_ABS_MIN_CLIMB = 3.5 m, not RTL_ALT's 15 m
    assert max(s[3] for s in track) == pytest.approx(3.5, abs=0.25)


def test_px4_offboard_loss_by_default_returns_lands_and_disarms():
    """Setpoints stop in OFFBOARD: after COM_OF_LOSS_T the default action (Position, no RC) flies
    AUTO.RTL: back over home from where the flight drifted, land, disarm."""
    from link.transport import mavlink

    server, link = _server(strict_attitude=False)
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    q = (1.0, 0.0, 0.0, 0.0)

    def setpoint(thrust, pitch_q=0.0):
        m = mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 3, (q[0], 0.0, pitch_q, 0.0), 0.0, 0.0, 0.0, thrust)
        server._on_set_attitude_target(link, mav.decode(bytearray(m.pack(mav))))
        server.tick()

    hover = server.hover_thrust_norm
    for _ in range(20):
        setpoint(0.0)
    assert _cmd(server, link, 176, 1.0, 6.0, 0.0) is CommandResult.ACCEPTED
    assert _cmd(server, link, 400, 1.0) is CommandResult.ACCEPTED
    for _ in range(200):  # 1 s climbing, slightly nose-down: it drifts north
        setpoint(hover * 1.2, -0.01)
    for _ in range(100):
        setpoint(hover)
    tr = server.vehicle.truth()
    assert tr.h_m > 0.3 and server.commander.mode is FlightMode.OFFBOARD
    track = _fly(server, 40.0, until=lambda: not server.commander.armed)
    assert "Failsafe: offboard lost, returning" in _texts(server)
    assert not server.commander.armed and not server.vehicle.crashed and server.vehicle.on_ground
    assert "Auto-disarmed after landing" in _texts(server)
    assert "land" in {s[4] for s in track}
    t, x, y, h, _ = track[-1]
    assert math.hypot(x, y) < 0.3


# ---- PX4's auto speeds: the MAVSDK mission example's RTL after mission ----------------------------

def test_px4_land_speed_follows_mpc_land_alt1_alt2():
    ap = Autopilot(1.31, config=AutopilotConfig(land_speed_m_s=0.5))  # MPC_LAND_ALT1 10, ALT2 5, Z_V_AUTO_DN 1.5
    assert [ap.land_speed(h) for h in (0.0, 5.0, 7.5, 10.0, 40.0)] == pytest.approx([0.5, 0.5, 1.0, 1.5, 1.5])
    ap.set_config(AutopilotConfig(land_speed_m_s=0.5, land_alt1_m=2.0, land_alt2_m=4.0))  # ALT1 raised to ALT2
    assert [ap.land_speed(h) for h in (3.9, 4.1)] == pytest.approx([0.5, 1.5])


def test_px4_rtl_after_a_mavsdk_mission_climbs_returns_and_lands_at_px4_auto_speeds():
    """MAVSDK's set_return_to_launch_after_mission(True) appends a NAV_RETURN_TO_LAUNCH item
    (mission_impl.cpp); the MAVSDK-Python mission example's three 25 m waypoints end ~47 m from
    home, past RTL_MIN_DIST: PX4 climbs to RTL_RETURN_ALT (60 m) at MPC_Z_V_AUTO_UP (3 m/s),
    returns at MPC_XY_CRUISE (5 m/s, the mission's DO_CHANGE_SPEED 10 m/s reset), descends at
    MPC_Z_V_AUTO_DN to RTL_DESCEND_ALT (30 m) and lands at MPC_Z_V_AUTO_DN above MPC_LAND_ALT1
    (10 m), MPC_LAND_SPEED below MPC_LAND_ALT2 (5 m). At the Mambo's take-off climb (0.5 m/s),
    1 m/s return and 0.5 m/s landing from 30 m the RTL took 200 s (the example, waiting for the
    landing, outlasted a 200 s run)."""
    from tests.offline_server import offline_server
    from tests.test_mission_protocol import Wire, item, upload

    server = offline_server()
    link, wire = server.links[0], Wire()
    pts = ((47.39803986, 8.54557254), (47.39803622, 8.54501464), (47.39782562, 8.54500928))
    items = []
    for lat, lon in pts:  # as MAVSDK packs them: waypoint (hold 0, radius NaN), then the speed
        items.append(item(len(items), 16, 6, lat, lon, 25.0, p1=0.0, p2=math.nan))
        items.append(item(len(items), 178, 2, 0.0, 0.0, math.nan, p1=1.0, p2=10.0))
    items.append(item(len(items), 20, 2, 0.0, 0.0, 0.0, p1=math.nan, p2=math.nan))
    assert upload(server, wire, items) == 0
    assert _cmd(server, link, 400, 1.0) is CommandResult.ACCEPTED
    assert _cmd(server, link, 300, 0.0, 0.0) is CommandResult.ACCEPTED  # MAV_CMD_MISSION_START
    track = _fly(server, 120.0, until=lambda: server.commander.mode is FlightMode.RTL)
    assert server.commander.mode is FlightMode.RTL
    t0 = server.vehicle.t_s
    track = _fly(server, 150.0, until=lambda: not server.commander.armed)
    assert not server.commander.armed and not server.vehicle.crashed and server.vehicle.on_ground
    assert server.vehicle.t_s - t0 < 100.0  # PX4's speeds: ~80 s from 47 m away at 25 m
    t, x, y, h, _ = track[-1]
    assert math.hypot(x, y) < 0.3

    def rate(phase, lo, hi, axis):
        """The mean speed (m/s) of ``phase`` while h is within (lo, hi): vertical or horizontal."""
        seg = [s for s in track if s[4] == phase and lo < s[3] < hi]
        a, b = seg[len(seg) // 4], seg[-len(seg) // 4]  # the middle half: not the ramps
        d = abs(b[3] - a[3]) if axis == "v" else math.hypot(b[1] - a[1], b[2] - a[2])
        return d / (b[0] - a[0])

    assert max(s[3] for s in track) == pytest.approx(60.0, abs=0.5)  # RTL_RETURN_ALT
    assert rate("climb", 26.0, 59.0, "v") == pytest.approx(3.0, abs=0.15)  # MPC_Z_V_AUTO_UP
    assert rate("return", 59.0, 61.0, "h") == pytest.approx(5.0, abs=0.3)  # MPC_XY_CRUISE
    assert rate("descend", 31.0, 59.0, "v") == pytest.approx(1.5, abs=0.1)  # MPC_Z_V_AUTO_DN
    assert rate("land", 11.0, 29.0, "v") == pytest.approx(1.5, abs=0.1)  # above MPC_LAND_ALT1
    assert rate("land", 0.5, 4.5, "v") == pytest.approx(0.5, abs=0.05)  # MPC_LAND_SPEED below ALT2

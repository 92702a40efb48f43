"""Offboard position / velocity / acceleration setpoints (SET_POSITION_TARGET_LOCAL_NED and
SET_POSITION_TARGET_GLOBAL_INT) in both personalities, flown by the emulator's onboard position
controller in simulated time (``SimServer.handle_messages`` + ``tick()``, no sockets; one setpoint
per control period, as a 200 Hz offboard loop): proof of life for PX4's OFFBOARD switch (MAVSDK's
offboard_position_ned / velocity_ned / velocity_body flows), the type_mask semantics, frames, the
geodetic conversion, the POSITION_TARGET_LOCAL_NED echo, ArduPilot GUIDED's combinations and
timeout, and the refusals (counted, explained once)."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mav

from sim_vehicle.autopilot import PositionTarget
from sim_vehicle.gps import geodetic_to_ned, ned_to_geodetic
from sim_vehicle.mavlink_server import SimServer, SimServerConfig
from sim_vehicle.personality.common import CommandResult, FlightMode
from sim_vehicle.personality.position_target import (
    FORCE_SET, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED, FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, IGN_ACC, IGN_POS,
    IGN_VEL, IGN_X, IGN_YAW, IGN_YAW_RATE,
)
from link.wire.modes import CopterMode

DT = 0.005
# MAVSDK's masks (offboard_impl.cpp): position + yaw, velocity + yaw, body velocity + yaw rate
MASK_POS_YAW = IGN_VEL | IGN_ACC | IGN_YAW_RATE  # 3576
MASK_VEL_YAW = IGN_POS | IGN_ACC | IGN_YAW_RATE  # 2503
MASK_VEL_YAWRATE = IGN_POS | IGN_ACC | IGN_YAW  # 1479
MASK_ACC = IGN_POS | IGN_VEL | IGN_YAW_RATE
MASK_POS_VEL_YAW = IGN_ACC | IGN_YAW_RATE


class _Capture:
    stats = None
    peers = ()

    def __init__(self) -> None:
        self.sent: list = []

    def send(self, msg) -> bool:
        self.sent.append(msg)
        return True


class _Link:
    name = "mavlink"
    px4 = None
    listening = False
    n_peers = 0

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
    cfg.setdefault("arming_delay_s", 0.1)
    server = SimServer(SimServerConfig(**cfg))
    link = _Link()
    server.links = [link]
    server.events = []  # type: ignore[attr-defined]
    server.on_event = lambda e: server.events.append(e.text)
    return server, link


def _cmd(server, link, command, *p) -> CommandResult:
    params = tuple(p) + (math.nan,) * (7 - len(p))
    n = len(link.ep.sent)
    server._command(link, _Msg(), command, params)
    ack = next(m for m in link.ep.sent[n:] if m.get_type() == "COMMAND_ACK")
    return CommandResult(ack.result)


def local(mask, x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0, ax=0.0, ay=0.0, az=0.0, yaw=0.0, yaw_rate=0.0,
          frame=FRAME_LOCAL_NED, src=(255, 190)):
    m = mav.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, x, y, z, vx, vy, vz, ax, ay, az,
                                                          yaw, yaw_rate)
    m._header.srcSystem, m._header.srcComponent = src
    return m


def glob(mask, lat_int, lon_int, alt, frame=6, yaw=0.0):
    m = mav.MAVLink_set_position_target_global_int_message(0, 1, 1, frame, mask, lat_int, lon_int, alt,
                                                           0, 0, 0, 0, 0, 0, yaw, 0)
    m._header.srcSystem, m._header.srcComponent = 255, 190
    return m


def _stream(server, link, msg, seconds: float) -> None:
    """One setpoint then one control period, for ``seconds`` of sim time (``msg`` may be a callable)."""
    for _ in range(int(round(seconds / DT))):
        server.handle_messages(link, [msg() if callable(msg) else msg])
        server.tick()


def _px4_offboard(server, link, first):
    """MAVSDK's offboard flow: arm, set a first setpoint, stream it, start OFFBOARD."""
    assert _cmd(server, link, 400, 1.0) is CommandResult.ACCEPTED
    _stream(server, link, first, 0.2)
    assert _cmd(server, link, 176, 1.0, 6.0, 0.0) is CommandResult.ACCEPTED
    assert server.commander.mode is FlightMode.OFFBOARD


def _truth(server):
    return server.vehicle.truth()


# ---- PX4 OFFBOARD ---------------------------------------------------------------------------------

def test_px4_offboard_refused_without_setpoints_then_accepted_with_position_setpoints():
    server, link = _server()
    assert _cmd(server, link, 400, 1.0) is CommandResult.ACCEPTED
    assert _cmd(server, link, 176, 1.0, 6.0, 0.0) is CommandResult.TEMPORARILY_REJECTED
    assert "Offboard not available: no setpoints" in server.events
    _stream(server, link, local(MASK_POS_YAW), 0.2)
    assert _cmd(server, link, 176, 1.0, 6.0, 0.0) is CommandResult.ACCEPTED  # proof of life


def test_px4_position_ned_takes_off_and_reaches_position_and_yaw():
    server, link = _server()
    _px4_offboard(server, link, local(MASK_POS_YAW))  # (0, 0, 0): stays on the ground
    _stream(server, link, local(MASK_POS_YAW), 1.0)
    assert server.vehicle.on_ground and server.personality.thrust_cmd == 0.0
    _stream(server, link, local(MASK_POS_YAW, x=3.0, y=-2.0, z=-2.0, yaw=math.pi / 2), 10.0)
    tr = _truth(server)
    assert math.dist((tr.x_m, tr.y_m, tr.z_m), (3.0, -2.0, -2.0)) < 0.05
    assert tr.yaw_rad == pytest.approx(math.pi / 2, abs=0.03)
    assert math.hypot(tr.vx_m_s, tr.vy_m_s) < 0.05 and not server.vehicle.crashed


def test_px4_far_position_is_flown_at_the_speed_limit_not_as_a_step():
    server, link = _server()
    _px4_offboard(server, link, local(MASK_POS_YAW, z=-1.0))
    _stream(server, link, local(MASK_POS_YAW, z=-1.0), 4.0)
    speeds = []
    for _ in range(int(12.0 / DT)):
        server.handle_messages(link, [local(MASK_POS_YAW, x=20.0, z=-1.0)])
        server.tick()
        speeds.append(_truth(server).vx_m_s)
    limit = server.autopilot.config.target_xy_speed_m_s
    cruise = speeds[int(3.0 / DT):int(9.0 / DT)]
    assert min(cruise) == pytest.approx(limit, abs=0.03) and max(cruise) == pytest.approx(limit, abs=0.03)
    # the reference's acceleration ends in a step (no jerk limit): up to ~10 % over for a moment
    assert max(speeds) < 1.15 * limit
    assert _truth(server).x_m == pytest.approx(20.0, abs=0.1)


def test_px4_velocity_ned_reaches_the_velocity():
    server, link = _server()
    _px4_offboard(server, link, local(MASK_VEL_YAW, vz=-1.0))  # climb: takes off
    _stream(server, link, local(MASK_VEL_YAW, vz=-1.0), 1.5)
    _stream(server, link, local(MASK_VEL_YAW, vx=1.0, vy=-0.5, vz=-0.2, yaw=0.3), 4.0)
    tr = _truth(server)
    assert (tr.vx_m_s, tr.vy_m_s, tr.vz_m_s) == pytest.approx((1.0, -0.5, -0.2), abs=0.03)
    assert tr.yaw_rad == pytest.approx(0.3, abs=0.03)


def test_px4_velocity_body_is_rotated_by_the_heading_and_flies_the_yaw_rate():
    server, link = _server()
    _px4_offboard(server, link, local(MASK_POS_YAW, z=-1.5, yaw=math.pi / 2))
    _stream(server, link, local(MASK_POS_YAW, z=-1.5, yaw=math.pi / 2), 6.0)  # facing east
    _stream(server, link, local(MASK_VEL_YAWRATE, vx=1.0, frame=FRAME_BODY_NED), 4.0)
    tr = _truth(server)
    assert (tr.vx_m_s, tr.vy_m_s, tr.vz_m_s) == pytest.approx((0.0, 1.0, 0.0), abs=0.03)  # forward = east
    _stream(server, link, local(MASK_VEL_YAWRATE, yaw_rate=0.4, frame=FRAME_BODY_NED), 3.0)
    tr = _truth(server)
    assert tr.r_rad_s == pytest.approx(0.4, abs=0.03)
    assert math.hypot(tr.vx_m_s, tr.vy_m_s) < 0.05


def test_px4_acceleration_setpoint_is_flown_open_loop():
    server, link = _server()
    _px4_offboard(server, link, local(MASK_POS_YAW, z=-1.5))
    _stream(server, link, local(MASK_POS_YAW, z=-1.5), 6.0)
    v0 = _truth(server).vx_m_s
    _stream(server, link, local(MASK_ACC, ax=1.0, az=0.0), 1.5)
    tr = _truth(server)
    # 1 m/s^2 north (after the ~0.2 s tilt-up), no vertical acceleration: the altitude holds
    assert tr.vx_m_s - v0 == pytest.approx(1.5, abs=0.25)
    assert abs(tr.vz_m_s) < 0.1


def test_px4_position_with_velocity_feed_forward_tracks_a_moving_target():
    server, link = _server()
    _px4_offboard(server, link, local(MASK_POS_YAW, z=-1.0))
    _stream(server, link, local(MASK_POS_YAW, z=-1.0), 4.0)
    t0 = server.vehicle.t_s

    def moving():  # a point moving east at 0.5 m/s, position and velocity given
        t = server.vehicle.t_s - t0
        return local(MASK_POS_VEL_YAW, y=0.5 * t, z=-1.0, vy=0.5)
    _stream(server, link, moving, 8.0)
    tr = _truth(server)
    assert tr.y_m == pytest.approx(0.5 * (server.vehicle.t_s - t0), abs=0.05)
    assert tr.vy_m_s == pytest.approx(0.5, abs=0.03)


def test_px4_nan_in_a_used_field_is_not_given_and_the_mask_bit_is_the_same():
    # PX4 turns each ignore bit into NaN and tests finiteness: x/y NaN with vx/vy given flies velocity
    server, link = _server()
    _px4_offboard(server, link, local(MASK_VEL_YAW, vz=-1.0))
    _stream(server, link, local(MASK_VEL_YAW, vz=-1.0), 1.5)
    nan = math.nan
    _stream(server, link, local(IGN_ACC | IGN_YAW_RATE, x=nan, y=nan, z=nan, vx=0.5), 3.0)
    tr = _truth(server)
    assert tr.vx_m_s == pytest.approx(0.5, abs=0.03) and server.counters["setpoints_invalid"] == 0


def test_px4_global_int_relative_altitude_goes_to_the_point_the_gps_reports():
    server, link = _server()
    cfg = server.config
    lat, lon, _ = ned_to_geodetic(4.0, -3.0, 0.0, cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m)
    target = glob(MASK_POS_YAW, round(lat * 1e7), round(lon * 1e7), 2.0)
    _px4_offboard(server, link, target)
    _stream(server, link, target, 10.0)
    tr = _truth(server)
    assert math.dist((tr.x_m, tr.y_m, tr.h_m), (4.0, -3.0, 2.0)) < 0.05
    # AMSL frame: the same point
    amsl = glob(MASK_POS_YAW, round(lat * 1e7), round(lon * 1e7), cfg.home_alt_m + 1.0, frame=5)
    _stream(server, link, amsl, 5.0)
    assert _truth(server).h_m == pytest.approx(1.0, abs=0.05)


def test_both_personalities_advertise_position_targets():
    for personality in ("px4", "ardupilot"):
        server, _ = _server(personality=personality)
        caps = server._autopilot_version().capabilities
        assert caps & mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        assert caps & mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT


def test_geodetic_round_trip():
    x, y, z = geodetic_to_ned(*ned_to_geodetic(123.4, -56.7, -8.9, 47.4, 8.5, 488.0), 47.4, 8.5, 488.0)
    assert (x, y, z) == pytest.approx((123.4, -56.7, -8.9), abs=1e-6)


@pytest.mark.parametrize("msg, counter, text", [
    (local(MASK_POS_YAW, z=-1.0, frame=FRAME_LOCAL_OFFSET_NED), "setpoints_rejected",
     "SET_POSITION_TARGET_LOCAL_NED coordinate frame 7 unsupported"),
    (local(MASK_POS_YAW, x=math.nan, z=-1.0), "setpoints_invalid", "SET_POSITION_TARGET_LOCAL_NED invalid"),
    (local(IGN_POS | IGN_VEL | FORCE_SET | IGN_YAW_RATE, az=-1.0), "setpoints_rejected",
     "SET_POSITION_TARGET_LOCAL_NED force not supported"),
    (local(0xFFF), "setpoints_invalid", "SET_POSITION_TARGET_LOCAL_NED invalid"),
    (local(MASK_POS_YAW | IGN_X, z=-1.0), "setpoints_invalid", "SET_POSITION_TARGET_LOCAL_NED invalid"),
    (local(MASK_POS_YAW, z=-1.0, frame=FRAME_BODY_NED), "setpoints_invalid",  # no body positions on PX4
     "SET_POSITION_TARGET_LOCAL_NED invalid"),
    (glob(MASK_POS_YAW, 473977420, 85455940, 1.0, frame=11), "setpoints_rejected",
     "SET_POSITION_TARGET_GLOBAL_INT: no terrain altitude"),
    (glob(MASK_POS_YAW, 473977420, 85455940, 1.0, frame=2), "setpoints_rejected",
     "SET_POSITION_TARGET_GLOBAL_INT invalid coordinate frame 2"),
])
def test_px4_bad_position_targets_are_refused_counted_explained_once_and_no_proof_of_life(msg, counter, text):
    server, link = _server()
    assert _cmd(server, link, 400, 1.0) is CommandResult.ACCEPTED
    _stream(server, link, msg, 0.5)
    assert server.counters[counter] == 100 and server.counters["setpoints"] == 0
    assert sum(e.startswith(text) for e in server.events) == 1, server.events  # one, not one per message
    assert _cmd(server, link, 176, 1.0, 6.0, 0.0) is CommandResult.TEMPORARILY_REJECTED


def test_position_target_refuses_inf_and_unpaired_or_missing_axes():
    with pytest.raises(ValueError):
        PositionTarget(x_m=math.inf, y_m=0.0, z_m=0.0)
    with pytest.raises(ValueError):
        PositionTarget(x_m=1.0, z_m=0.0)  # x without y
    with pytest.raises(ValueError):
        PositionTarget(x_m=1.0, y_m=1.0)  # nothing for z
    assert PositionTarget(vx_m_s=0.0, vy_m_s=0.0, az_m_s2=0.0).wants_up(0.0) is False


def test_px4_a_second_source_is_refused_in_offboard():
    server, link = _server()
    _px4_offboard(server, link, local(MASK_POS_YAW, z=-1.0))
    _stream(server, link, local(MASK_POS_YAW, z=-1.0), 4.0)
    for _ in range(200):
        server.handle_messages(link, [local(MASK_POS_YAW, x=5.0, z=-1.0, src=(7, 1))])
        server.handle_messages(link, [local(MASK_POS_YAW, z=-1.0)])
        server.tick()
    assert server.counters["setpoints_second_source"] == 200
    assert abs(_truth(server).x_m) < 0.05
    assert sum("second setpoint source 7/1" in e for e in server.events) == 1


def test_px4_position_target_echo_while_flying_and_none_when_idle():
    server, link = _server()
    pid = mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED
    link.every[pid] = 1
    assert _cmd(server, link, 512, float(pid)) is CommandResult.DENIED  # nothing flown yet
    _px4_offboard(server, link, local(MASK_POS_YAW, z=-1.0))
    _stream(server, link, local(MASK_POS_YAW, x=1.0, y=2.0, z=-1.0, yaw=0.2), 8.0)
    echo = [m for m in link.ep.sent if m.get_type() == "POSITION_TARGET_LOCAL_NED"][-1]
    assert (echo.x, echo.y, echo.z, echo.yaw) == pytest.approx((1.0, 2.0, -1.0, 0.2), abs=1e-3)
    assert echo.coordinate_frame == FRAME_LOCAL_NED and not echo.type_mask & IGN_POS
    assert _cmd(server, link, 512, float(pid)) is CommandResult.ACCEPTED
    _stream(server, link, local(MASK_ACC, az=0.0), 0.1)  # acceleration only: positions ignored
    echo = [m for m in link.ep.sent if m.get_type() == "POSITION_TARGET_LOCAL_NED"][-1]
    assert echo.type_mask & IGN_POS == IGN_POS


# ---- ArduPilot GUIDED -----------------------------------------------------------------------------

def _guided_in_air(**cfg):
    server, link = _server(personality="ardupilot", **cfg)
    for _ in range(40):
        server.tick()
    assert _cmd(server, link, 176, 1.0, float(CopterMode.GUIDED)) is CommandResult.ACCEPTED
    assert _cmd(server, link, 400, 1.0) is CommandResult.ACCEPTED
    server.vehicle.place_in_air(0.0, 0.0, 1.0)
    return server, link


def test_ardupilot_guided_position_target():
    server, link = _guided_in_air()
    _stream(server, link, local(MASK_POS_YAW, x=2.0, y=1.0, z=-1.5, yaw=-0.5), 8.0)
    tr = _truth(server)
    assert math.dist((tr.x_m, tr.y_m, tr.z_m), (2.0, 1.0, -1.5)) < 0.05
    assert tr.yaw_rad == pytest.approx(-0.5, abs=0.03)


def test_ardupilot_body_offset_frame_is_relative_to_the_vehicle_and_its_heading():
    server, link = _guided_in_air()
    _stream(server, link, local(MASK_POS_YAW, z=-1.0, yaw=math.pi / 2), 4.0)  # face east at (0, 0)
    server.handle_messages(link, [local(MASK_POS_YAW | IGN_YAW, x=2.0, frame=FRAME_BODY_OFFSET_NED)])
    for _ in range(int(6.0 / DT)):  # one message: a position target does not time out
        server.tick()
    tr = _truth(server)
    assert (tr.x_m, tr.y_m, tr.h_m) == pytest.approx((0.0, 2.0, 1.0), abs=0.05)  # 2 m forward = east


def test_ardupilot_velocity_target_stops_after_guid_timeout():
    server, link = _guided_in_air()
    _stream(server, link, local(MASK_VEL_YAW, vx=1.0), 3.0)
    assert _truth(server).vx_m_s == pytest.approx(1.0, abs=0.03)
    for _ in range(int(6.0 / DT)):  # silence: GUID_TIMEOUT (3 s), then stop
        server.tick()
    tr = _truth(server)
    assert math.hypot(tr.vx_m_s, tr.vy_m_s) < 0.03 and tr.h_m == pytest.approx(1.0, abs=0.1)
    assert "Guided: no velocity target for GUID_TIMEOUT, stopping" in server.events
    assert server.commander.mode is CopterMode.GUIDED and server.commander.armed


@pytest.mark.parametrize("msg, counter", [
    (local(IGN_VEL | IGN_YAW_RATE, x=1.0, z=-1.0), "setpoints_rejected"),  # position + acceleration
    (local(MASK_POS_YAW, x=1.0, z=-1.0, frame=2), "setpoints_rejected"),  # MAV_FRAME_MISSION
    (local(MASK_POS_YAW, x=math.nan, z=-1.0), "setpoints_invalid"),
    (local(MASK_VEL_YAW, vx=1.0, yaw=math.inf), "setpoints_invalid"),
    (glob(MASK_POS_YAW, 950000000, 0, 1.0), "setpoints_rejected"),  # latitude > 90 deg
])
def test_ardupilot_bad_targets_are_refused_and_guided_holds(msg, counter):
    # ArduCopter stops (mode_guided.init(true)) on a refused target; a NaN it would fly as NaN
    # (no check): the emulator refuses it and stops too
    server, link = _guided_in_air()
    _stream(server, link, local(MASK_VEL_YAW, vx=1.0), 2.0)
    _stream(server, link, msg, 3.0)
    assert server.counters[counter] == 600
    tr = _truth(server)
    assert math.hypot(tr.vx_m_s, tr.vy_m_s) < 0.05  # mode_guided.init(true): stopped, holding


def test_ardupilot_targets_are_ignored_outside_guided_and_do_not_take_off():
    server, link = _server(personality="ardupilot")
    for _ in range(40):
        server.tick()
    _stream(server, link, local(MASK_POS_YAW, z=-2.0), 0.5)  # STABILIZE: ignored
    assert server.counters["setpoints_ignored"] == 100
    assert _cmd(server, link, 176, 1.0, float(CopterMode.GUIDED)) is CommandResult.ACCEPTED
    assert _cmd(server, link, 400, 1.0) is CommandResult.ACCEPTED
    _stream(server, link, local(MASK_POS_YAW, z=-2.0), 2.0)  # GUIDED on the ground: needs NAV_TAKEOFF
    assert server.vehicle.on_ground and server.personality.thrust_cmd == 0.0

"""The mission microservice (sim_vehicle/mission_protocol.py) driven message by message on a
socket-less server: upload / download / clear round trips for the three plans on both
personalities, the error ACKs of each autopilot, and bad input that changes nothing."""

import math

import pytest

from link.transport import mavlink
from sim_vehicle.mission_items import MissionResult
from sim_vehicle.personality.common import CommandResult
from tests.offline_server import FakeMsg, offline_server

GCS = (255, 190)
LAT0, LON0 = 47.397742, 8.545594


class Wire:
    """Packs messages as a GCS at 255/190 would send them, so the server sees real sources."""

    def __init__(self):
        self.tx = mavlink.MAVLink(None, srcSystem=GCS[0], srcComponent=GCS[1])
        self.tx.robust_parsing = True
        self.rx = mavlink.MAVLink(None)

    def __call__(self, msg):
        return self.rx.decode(bytearray(msg.pack(self.tx)))


def sent(server, link=0, kind=None, since=0):
    out = server.links[link].ep.sent[since:]
    return [m for m in out if kind is None or m.get_type() == kind]


def send(server, wire, msg, link=0):
    server.handle_messages(server.links[link], [wire(msg)])


def item(seq, cmd=16, frame=6, lat=LAT0, lon=LON0, alt=2.0, mission_type=0, p1=0.0, p2=0.0, p4=math.nan):
    return mavlink.MAVLink_mission_item_int_message(1, 1, seq, frame, cmd, 0, 1, p1, p2, 0.0, p4,
                                                    int(round(lat * 1e7)), int(round(lon * 1e7)), alt, mission_type)


def upload(server, wire, items, mission_type=0):
    """Answer the server's requests until its ACK; returns the ACK type."""
    mark = len(server.links[0].ep.sent)
    send(server, wire, mavlink.MAVLink_mission_count_message(1, 1, len(items), mission_type))
    for _ in range(len(items) + 1):
        new = sent(server, since=mark)
        mark += len(new)
        acks = [m for m in new if m.get_type() == "MISSION_ACK"]
        if acks:
            return acks[-1].type
        reqs = [m for m in new if m.get_type() == "MISSION_REQUEST_INT"]
        assert reqs, f"no request or ACK: {[m.get_type() for m in new]}"
        assert reqs[-1].mission_type == mission_type and (reqs[-1].target_system, reqs[-1].target_component) == GCS
        send(server, wire, items[reqs[-1].seq])
    raise AssertionError("upload did not end")


def download(server, wire, mission_type=0, legacy=False):
    mark = len(server.links[0].ep.sent)
    send(server, wire, mavlink.MAVLink_mission_request_list_message(1, 1, mission_type))
    (count,) = sent(server, kind="MISSION_COUNT", since=mark)
    got = []
    for seq in range(count.count):
        mark = len(server.links[0].ep.sent)
        req = (mavlink.MAVLink_mission_request_message if legacy else mavlink.MAVLink_mission_request_int_message)
        send(server, wire, req(1, 1, seq, mission_type))
        (it,) = sent(server, kind="MISSION_ITEM" if legacy else "MISSION_ITEM_INT", since=mark)
        got.append(it)
    send(server, wire, mavlink.MAVLink_mission_ack_message(1, 1, 0, mission_type))
    return got


def cmd(server, command, *p):
    """A COMMAND_LONG from the GCS; its MAV_RESULT."""
    link = server.links[0]
    n = len(link.ep.sent)
    server._command(link, FakeMsg(), command, tuple(p) + (math.nan,) * (7 - len(p)))
    return CommandResult(next(m for m in link.ep.sent[n:] if m.get_type() == "COMMAND_ACK").result)


def fence_items():
    d = 1e-4  # ~11 m
    poly = [item(i, 5001, 5, LAT0 + a, LON0 + b, 0.0, 1, p1=4.0)
            for i, (a, b) in enumerate(((d, d), (d, -d), (-d, -d), (-d, d)))]
    return poly + [item(4, 5004, 5, LAT0 + d / 2, LON0, 0.0, 1, p1=2.0)]


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
@pytest.mark.parametrize("mission_type", [0, 1, 2])
def test_upload_download_clear_round_trip(personality, mission_type):
    server = offline_server(personality=personality)
    wire = Wire()
    if mission_type == 0:
        items = [item(0, 22, alt=2.0), item(1, p2=0.5), item(2, lat=LAT0 + 2e-5), item(3, 21)]
    elif mission_type == 1:
        items = fence_items()
    else:
        items = [item(0, 5100, 6, mission_type=2), item(1, 5100, 6, LAT0 + 1e-5, mission_type=2)]
    assert upload(server, wire, items, mission_type) == MissionResult.ACCEPTED
    assert server.personality.missions.count(mission_type) == len(items)
    back = download(server, wire, mission_type)
    assert len(back) == len(items)
    for a, b in zip(items, back):
        if personality == "ardupilot" and mission_type == 0 and a.seq == 0:
            assert (b.x, b.y, b.z, b.frame) == (int(round(LAT0 * 1e7)), int(round(LON0 * 1e7)), 488.0, 0)  # home
            continue
        assert (b.seq, b.command, b.frame, b.x, b.y, b.mission_type) == (a.seq, a.command, a.frame, a.x, a.y,
                                                                         mission_type)
        assert b.z == pytest.approx(a.z) and b.param1 == pytest.approx(a.param1)
    legacy = download(server, wire, mission_type, legacy=True)  # MISSION_REQUEST: float MISSION_ITEM
    assert legacy[-1].x == pytest.approx(items[-1].x * 1e-7, abs=1e-6)
    mark = len(server.links[0].ep.sent)
    send(server, wire, mavlink.MAVLink_mission_clear_all_message(1, 1, mission_type))
    (ack,) = sent(server, kind="MISSION_ACK", since=mark)
    assert ack.type == MissionResult.ACCEPTED and ack.mission_type == mission_type
    assert server.personality.missions.count(mission_type) == 0
    n = download(server, wire, mission_type)
    assert len(n) == (1 if personality == "ardupilot" and mission_type == 0 else 0)


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_bad_items_refused_with_their_ack_and_nothing_changes(personality):
    server = offline_server(personality=personality)
    wire = Wire()
    good = [item(0, 22), item(1)]
    assert upload(server, wire, good) == MissionResult.ACCEPTED
    before = server.personality.missions.items(0)
    cases = [
        ([item(0, 22), item(1, alt=math.nan)], MissionResult.INVALID_PARAM7),
        ([item(0, 22), item(1, frame=1)], MissionResult.UNSUPPORTED_FRAME),
        ([item(0, 22), item(1, cmd=31337)], MissionResult.UNSUPPORTED),
        ([item(0, 22), item(1, lat=95.0)], MissionResult.INVALID_PARAM5_X),
    ]
    for items, want in cases:
        seq0 = item(0, 22)  # ArduPilot's item 0 (home) is never checked: the bad one is item 1
        assert upload(server, wire, [seq0] + items[1:]) == want
        assert server.personality.missions.items(0) == before
    # a fence polygon with 2 vertices
    bad_fence = [item(0, 5001, 5, mission_type=1, p1=2.0), item(1, 5001, 5, mission_type=1, p1=2.0)]
    assert upload(server, wire, bad_fence, 1) == MissionResult.ERROR
    assert server.personality.missions.count(1) == 0
    # count over the limit, an unknown mission type
    mark = len(server.links[0].ep.sent)
    send(server, wire, mavlink.MAVLink_mission_count_message(1, 1, 65000, 0))
    send(server, wire, mavlink.MAVLink_mission_count_message(1, 1, 3, 7))
    acks = sent(server, kind="MISSION_ACK", since=mark)
    assert [a.type for a in acks] == [MissionResult.NO_SPACE,
                                      MissionResult.INVALID if personality == "px4" else MissionResult.UNSUPPORTED]
    assert server.personality.missions.items(0) == before
    # download: a seq out of range
    mark = len(server.links[0].ep.sent)
    send(server, wire, mavlink.MAVLink_mission_request_list_message(1, 1, 0))
    send(server, wire, mavlink.MAVLink_mission_request_int_message(1, 1, 9, 0))
    acks = sent(server, kind="MISSION_ACK", since=mark)
    assert [a.type for a in acks] == [MissionResult.ERROR if personality == "px4" else MissionResult.INVALID_SEQUENCE]
    assert not sent(server, kind="MISSION_ITEM_INT", since=mark)


def test_out_of_sequence_item_px4_ignores_ardupilot_acks_invalid_sequence():
    for personality, want in (("px4", []), ("ardupilot", [MissionResult.INVALID_SEQUENCE])):
        server = offline_server(personality=personality)
        wire = Wire()
        mark = len(server.links[0].ep.sent)
        send(server, wire, mavlink.MAVLink_mission_count_message(1, 1, 2, 0))
        send(server, wire, item(1))  # expected 0
        assert [a.type for a in sent(server, kind="MISSION_ACK", since=mark)] == want
        send(server, wire, item(0, 22))
        send(server, wire, item(1))
        assert sent(server, kind="MISSION_ACK")[-1].type == MissionResult.ACCEPTED
        assert server.personality.missions.count(0) == 2


def test_second_partner_refused_while_uploading():
    for personality, want in (("px4", MissionResult.ERROR), ("ardupilot", MissionResult.DENIED)):
        server = offline_server(personality=personality)
        wire, other = Wire(), Wire()
        other.tx = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
        send(server, wire, mavlink.MAVLink_mission_count_message(1, 1, 2, 0))
        mark = len(server.links[0].ep.sent)
        send(server, other, mavlink.MAVLink_mission_count_message(1, 1, 1, 0))
        (ack,) = sent(server, kind="MISSION_ACK", since=mark)
        assert ack.type == want and (ack.target_system, ack.target_component) == (200, 1)


def test_retry_then_timeout_abandons_the_upload():
    for personality in ("px4", "ardupilot"):
        server = offline_server(personality=personality)
        wire = Wire()
        rules = server.personality.mission_rules
        send(server, wire, mavlink.MAVLink_mission_count_message(1, 1, 2, 0))
        x = server._xfer
        mark = len(server.links[0].ep.sent)
        server._mission_housekeeping(x.last_sent + rules.retry_s + 0.01)  # one retry
        reqs = sent(server, kind="MISSION_REQUEST_INT", since=mark)
        assert [r.seq for r in reqs] == [0]
        server._mission_housekeeping(x.last_recv + rules.timeout_s + 0.01)
        assert server._xfer is None
        acks = sent(server, kind="MISSION_ACK", since=mark)
        assert [a.type for a in acks] == ([MissionResult.OPERATION_CANCELLED] if personality == "ardupilot" else [])
        assert server.personality.missions.count(0) == 0


def test_set_current_and_capabilities():
    server = offline_server()
    wire = Wire()
    assert upload(server, wire, [item(0, 22), item(1), item(2)]) == MissionResult.ACCEPTED
    mark = len(server.links[0].ep.sent)
    send(server, wire, mavlink.MAVLink_mission_set_current_message(1, 1, 2))
    cur = sent(server, kind="MISSION_CURRENT", since=mark)
    assert cur and cur[-1].seq == 2 and cur[-1].total == 3
    mark = len(server.links[0].ep.sent)
    for _ in range(5):  # not in the list: unchanged, explained once (not a STATUSTEXT per request)
        send(server, wire, mavlink.MAVLink_mission_set_current_message(1, 1, 7))
    assert server.personality.missions.current == 2
    texts = [m.text for m in sent(server, kind="STATUSTEXT", since=mark)]
    assert texts == ["WPM: WP CURR CMD: Not in list"]
    caps = server._autopilot_version().capabilities
    for bit in (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT, mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE,
                mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY):
        assert caps & bit


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_wrong_type_item_nan_speed_and_bad_current_change_nothing(personality):
    server = offline_server(personality=personality)
    wire = Wire()
    assert upload(server, wire, [item(0, 22), item(1), item(2)]) == MissionResult.ACCEPTED
    before = server.personality.missions.items(0)
    # an item of another plan inside a mission upload: ERROR, the upload goes on and completes
    mark = len(server.links[0].ep.sent)
    send(server, wire, mavlink.MAVLink_mission_count_message(1, 1, 2, 0))
    send(server, wire, item(0, 5100, mission_type=2))
    assert [a.type for a in sent(server, kind="MISSION_ACK", since=mark)] == [MissionResult.ERROR]
    send(server, wire, item(0, 22))
    send(server, wire, item(1))
    assert sent(server, kind="MISSION_ACK")[-1].type == MissionResult.ACCEPTED
    assert server.personality.missions.count(0) == 2
    assert upload(server, wire, [item(0, 22), item(1), item(2)]) == MissionResult.ACCEPTED
    before = server.personality.missions.items(0)
    # DO_CHANGE_SPEED with a NaN speed
    bad = mavlink.MAVLink_mission_item_int_message(1, 1, 1, 2, 178, 0, 1, 1.0, math.nan, -1.0, 0.0, 0, 0, 0.0, 0)
    assert upload(server, wire, [item(0, 22), bad]) == MissionResult.INVALID_PARAM2
    assert server.personality.missions.items(0) == before
    # a current item out of range: refused, the current one kept
    server.personality.set_mission_current(1)
    assert cmd(server, 224, 9.0) is CommandResult.DENIED
    assert cmd(server, 224, math.nan) is CommandResult.DENIED
    assert server.personality.missions.current == 1
    assert cmd(server, 224, 2.0) is CommandResult.ACCEPTED and server.personality.missions.current == 2


def test_ardupilot_partial_write_replaces_a_range_and_px4_ignores_it():
    for personality in ("ardupilot", "px4"):
        server = offline_server(personality=personality)
        wire = Wire()
        items = [item(0, 16, 0), item(1, 22), item(2), item(3), item(4, 21)]
        assert upload(server, wire, items) == MissionResult.ACCEPTED
        mark = len(server.links[0].ep.sent)
        send(server, wire, mavlink.MAVLink_mission_write_partial_list_message(1, 1, 2, 3, 0))
        reqs = sent(server, kind="MISSION_REQUEST_INT", since=mark)
        if personality == "px4":
            assert reqs == [] and not sent(server, kind="MISSION_ACK", since=mark)
            continue
        assert [r.seq for r in reqs] == [2]
        send(server, wire, item(2, alt=7.0))
        send(server, wire, item(3, alt=8.0))
        assert sent(server, kind="MISSION_ACK", since=mark)[-1].type == MissionResult.ACCEPTED
        stored = server.personality.missions.items(0)
        assert [it.z for it in stored] == [2.0, 2.0, 7.0, 8.0, 2.0] and stored[4].command == 21
        mark = len(server.links[0].ep.sent)
        send(server, wire, mavlink.MAVLink_mission_write_partial_list_message(1, 1, 3, 9, 0))  # past the end
        assert [a.type for a in sent(server, kind="MISSION_ACK", since=mark)] == [MissionResult.ERROR]
        assert server.personality.missions.items(0) == stored


def _mavsdk_example_fence(lat=LAT0, lon=LON0):
    """What MAVSDK's geofence example uploads: a 4-vertex inclusion polygon ~11 m around home and,
    as "no circle", an inclusion circle of radius 0 at 0, 0 (geofence_impl.cpp packs both)."""
    d = 1e-4
    corners = ((-d, -d), (d, -d), (d, d), (-d, d))
    poly = [item(i, 5001, 5, lat + a, lon + b, 0.0, 1, p1=4.0) for i, (a, b) in enumerate(corners)]
    return poly + [item(4, 5003, 5, 0.0, 0.0, 0.0, 1, p1=0.0)]


def test_px4_accepts_a_zero_radius_fence_circle_and_inside_one_inclusion_area_is_inside():
    """PX4 stores a fence circle's radius unchecked (mavlink_mission.cpp checks only a polygon's
    vertex count) and is inside the fence when inside any inclusion area (geofence.cpp), so the
    MAVSDK example's fence is accepted and home, inside its polygon, is not a breach; ArduPilot
    refuses the circle (radius not > 0) and needs every inclusion area to contain the vehicle."""
    server = offline_server()
    wire = Wire()
    assert upload(server, wire, _mavsdk_example_fence(), 1) == MissionResult.ACCEPTED
    assert server.personality.missions.count(1) == 5
    fence = server.personality.geofence
    assert fence.check(0.0, 0.0, 2.0) == ""  # inside the polygon, outside the empty circle
    assert fence.check(20.0, 0.0, 2.0) == "inclusion polygon"  # outside both inclusion areas
    got = download(server, wire, 1)
    assert [(m.command, m.param1) for m in got][-1] == (5003, 0.0)
    server = offline_server(personality="ardupilot")
    assert upload(server, wire, _mavsdk_example_fence(), 1) == MissionResult.INVALID_PARAM1
    assert server.personality.missions.count(1) == 0
    ok = _mavsdk_example_fence()[:4] + [item(4, 5003, 5, LAT0, LON0, 0.0, 1, p1=3.0)]
    assert upload(server, wire, ok, 1) == MissionResult.ACCEPTED
    assert server.params.set("FENCE_ENABLE", 1).ok
    fence = server.personality.geofence
    assert fence.check(0.0, 0.0, 2.0) == "" and fence.check(6.0, 0.0, 2.0) == "inclusion circle"  # every one

"""Missions with the clients themselves over loopback UDP: a pymavlink script (a QGC WPL 110 file
read by pymavlink's MAVWPLoader, uploaded the way pymavlink tools do it, downloaded, cleared; a
fence the same way) and MAVProxy's ``wp load`` / ``wp list`` / ``wp clear`` against both
personalities. The emulator runs on the test's event loop; the blocking pymavlink client runs in a
thread."""

import asyncio
import math
import os
import sys
import time

import pytest
from pymavlink import mavutil, mavwp

from sim_vehicle.mavlink_server import SimServer, SimServerConfig
from tests.mavproxy_harness import Proxy

pytestmark = pytest.mark.timeout(120)

WPL = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t47.397742\t8.545594\t488.0\t1
1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t2.0\t1
2\t0\t3\t16\t0\t0.3\t0\t0\t47.3977690\t8.5455940\t2.0\t1
3\t0\t3\t16\t0\t0.3\t0\t0\t47.3977690\t8.5456340\t2.0\t1
4\t0\t3\t21\t0\t0\t0\t0\t0\t0\t0\t1
"""

FENCE_WPL = """QGC WPL 110
0\t0\t5\t5003\t30\t0\t0\t0\t47.397742\t8.545594\t0\t1
1\t0\t5\t5004\t5\t0\t0\t0\t47.3978\t8.5456\t0\t1
"""
RALLY_WPL = """QGC WPL 110
0\t0\t3\t5100\t0\t0\t0\t0\t47.3978\t8.5456\t10\t1
"""


async def until(pred, timeout=10.0):
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while not pred():
        assert loop.time() < deadline, "timed out"
        await asyncio.sleep(0.05)


def _client(port):
    c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190)
    c.mav.heartbeat_send(6, 8, 0, 0, 0)
    assert c.wait_heartbeat(timeout=10) is not None
    return c


def _upload(c, msgs, mission_type=0):
    c.mav.mission_count_send(1, 1, len(msgs), mission_type)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        m = c.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], blocking=True, timeout=1)
        if m is None:
            continue
        if m.get_type() == "MISSION_ACK":
            return m.type
        w = msgs[m.seq]
        c.mav.mission_item_int_send(1, 1, m.seq, w.frame, w.command, w.current, w.autocontinue, w.param1,
                                    w.param2, w.param3, w.param4, int(round(w.x * 1e7)), int(round(w.y * 1e7)),
                                    w.z, mission_type)
    raise AssertionError("no MISSION_ACK")


def _download(c, mission_type=0):
    c.mav.mission_request_list_send(1, 1, mission_type)
    cnt = c.recv_match(type="MISSION_COUNT", blocking=True, timeout=5)
    assert cnt is not None
    out = []
    for seq in range(cnt.count):
        c.mav.mission_request_int_send(1, 1, seq, mission_type)
        m = c.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=5)
        assert m is not None and m.seq == seq
        out.append(m)
    c.mav.mission_ack_send(1, 1, 0, mission_type)
    return out


def _pymavlink_session(port, wpl_path, personality):
    c = _client(port)
    loader = mavwp.MAVWPLoader()
    n = loader.load(str(wpl_path))
    msgs = [loader.wp(i) for i in range(n)]
    assert _upload(c, msgs) == 0
    back = _download(c)
    assert len(back) == n
    for a, b in zip(msgs[1:], back[1:]):
        assert b.command == a.command and b.x == int(round(a.x * 1e7)) and b.y == int(round(a.y * 1e7))
        assert b.z == pytest.approx(a.z)
    # a NaN altitude on a waypoint: refused with INVALID_PARAM7, the stored mission unchanged
    bad = list(msgs)
    w = bad[2]
    bad[2] = type(w)(w.target_system, w.target_component, w.seq, w.frame, w.command, 0, 1, w.param1, w.param2,
                     w.param3, w.param4, w.x, w.y, math.nan, 0)
    assert _upload(c, bad) == 12  # MAV_MISSION_INVALID_PARAM7
    assert len(_download(c)) == n
    # fence: a circle inclusion around home
    fence = [mavutil.mavlink.MAVLink_mission_item_message(1, 1, 0, 0, 5003, 0, 1, 50.0, 0, 0, 0, 47.397742,
                                                          8.545594, 0.0, 1)]
    assert _upload(c, fence, 1) == 0
    f = _download(c, 1)
    assert len(f) == 1 and f[0].command == 5003 and f[0].param1 == pytest.approx(50.0)
    c.mav.mission_clear_all_send(1, 1, 0)
    ack = c.recv_match(type="MISSION_ACK", blocking=True, timeout=5)
    assert ack is not None and ack.type == 0
    assert len(_download(c)) == (1 if personality == "ardupilot" else 0)
    c.close()


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
async def test_pymavlink_mission_and_fence_round_trip(tmp_path, personality):
    wpl = tmp_path / "mission.txt"
    wpl.write_text(WPL)
    server = SimServer(SimServerConfig(mavlink_url="udpin:127.0.0.1:0", personality=personality))
    await server.start()
    try:
        port = server.local_addresses[0][1]
        await asyncio.to_thread(_pymavlink_session, port, wpl, personality)
        assert server.personality.missions.count(1) == 1
    finally:
        await server.stop()


@pytest.mark.realtime
@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
async def test_mavproxy_wp_load_list_clear(tmp_path, personality):
    pytest.importorskip("MAVProxy", reason="MAVProxy is not installed")
    (tmp_path / "mission.txt").write_text(WPL)
    (tmp_path / "fence.txt").write_text(FENCE_WPL)
    (tmp_path / "rally.txt").write_text(RALLY_WPL)
    server = SimServer(SimServerConfig(mavlink_url="udpin:127.0.0.1:0", personality=personality,
                                       ardupilot_stream_rate_hz=4.0))
    await server.start()
    port = server.local_addresses[0][1]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpout:127.0.0.1:{port}",
        f"--logfile={tmp_path / 'run.tlog'}", "--default-modules=log,wp,fence,rally,mode,cmdlong,misc",
        stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT,
        cwd=tmp_path, env=env)
    mp = Proxy(proc)
    try:
        await mp.expect("Detected vehicle 1:1")
        mark = len(mp.lines)
        await mp.cmd("wp load mission.txt")
        await mp.expect("Loaded 5 waypoints", start=mark)
        await mp.expect("Sent all 5 waypoints", start=mark)
        await until(lambda: server.personality.missions.count(0) == 5)
        assert [it.command for it in server.personality.missions.items(0)] == [16, 22, 16, 16, 21]
        # fence and rally plans: MAVProxy's fence / rally modules (MISSION_INT with their mission_type)
        mark = len(mp.lines)
        await mp.cmd("fence load fence.txt")
        await mp.expect("Sent all 2 fence items", start=mark)
        await mp.expect("TYPE_FENCE: ACCEPTED", start=mark)
        assert [it.command for it in server.personality.missions.items(1)] == [5003, 5004]
        mark = len(mp.lines)
        await mp.cmd("rally load rally.txt")
        await mp.expect("TYPE_RALLY: ACCEPTED", start=mark)
        assert server.personality.missions.count(2) == 1
        # downloads last: MAVProxy never ACKs one, and PX4 then refuses uploads and clears for 5 s
        mark = len(mp.lines)
        await mp.cmd("wp list")
        await mp.expect("Saved 5 waypoints", start=mark)
        mark = len(mp.lines)
        await mp.cmd("fence list")
        await mp.expect("Saved 2 fence items", start=mark)
        if personality == "ardupilot":
            await mp.cmd("wp clear")
            await until(lambda: server.personality.missions.count(0) == 0)
        assert not any("fence breach" in line for line in mp.lines)  # SYS_STATUS: the fence is healthy
    finally:
        await mp.close()
        await server.stop()


def _qgc_connect(port):
    """What QGroundControl does on connect, as a script: each answer must come (no timeout)."""
    c = _client(port)
    mav = c.mav
    # AUTOPILOT_VERSION (capabilities decide MISSION_INT), PROTOCOL_VERSION and component metadata
    # (a clean DENIED is fine), then all parameters, then the three plans, then home
    mav.command_long_send(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)
    ver = c.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=5)
    assert ver is not None and ver.capabilities & mavutil.mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    for mid in (300, 397):
        mav.command_long_send(1, 1, 512, 0, mid, 0, 0, 0, 0, 0, 0)
        ack = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack is not None and ack.command == 512
    mav.param_request_list_send(1, 1)
    seen, total = set(), None
    deadline = time.monotonic() + 20
    while (total is None or len(seen) < total) and time.monotonic() < deadline:
        p = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=2)
        if p is not None:
            seen.add(p.param_index)
            total = p.param_count
    assert total and len(seen) == total, (len(seen), total)
    counts = [len(_download(c, t)) for t in (0, 1, 2)]
    assert counts == [0, 0, 0]
    mav.command_long_send(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0)
    assert c.recv_match(type="HOME_POSITION", blocking=True, timeout=5) is not None
    kinds = set()
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and not {"GPS_RAW_INT", "SYS_STATUS", "VFR_HUD", "BATTERY_STATUS",
                                               "GLOBAL_POSITION_INT", "MISSION_CURRENT"} <= kinds:
        m = c.recv_match(blocking=True, timeout=1)
        if m is not None:
            kinds.add(m.get_type())
    assert {"GPS_RAW_INT", "SYS_STATUS", "VFR_HUD", "BATTERY_STATUS", "GLOBAL_POSITION_INT",
            "MISSION_CURRENT"} <= kinds, kinds
    c.close()


async def test_qgc_like_connect_sequence_on_the_gcs_link_completes():
    server = SimServer(SimServerConfig(mavlink_url="udpin:127.0.0.1:0", gcs_url="udpin:127.0.0.1:0"))
    await server.start()
    try:
        await asyncio.to_thread(_qgc_connect, server.local_addresses[1][1])
    finally:
        await server.stop()

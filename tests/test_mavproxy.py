"""MAVProxy (a real GCS, driven non-interactively through stdin) against the emulator: it
connects, fetches the parameters (MAVFTP is NAKed, so it falls back to PARAM_REQUEST_LIST at
once), shows and sets SIM_PAYLOAD_G (a rejection comes back as STATUSTEXT), arms and disarms;
on the emulator's GCS link, a 60 s flight shows 0 % loss in MAVProxy's ``link``."""

import asyncio
import os
import re
import sys

import pytest

pytest.importorskip("MAVProxy", reason="MAVProxy is not installed")

from sim_vehicle.mavlink_server import SimServer, SimServerConfig  # noqa: E402
from tests.mavproxy_harness import Proxy  # noqa: E402

pytestmark = pytest.mark.timeout(90)


@pytest.mark.realtime
async def test_mavproxy_shows_and_sets_payload_arms_and_disarms(tmp_path):
    # COM_OBL_RC_ACT 4, not the default 0: a non-zero INT32 shows the bytewise decoding
    server = SimServer(SimServerConfig(mavlink_url="udpin:127.0.0.1:0", offboard_loss_action=4))
    await server.start()
    port = server.local_addresses[0][1]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpout:127.0.0.1:{port}",
        f"--logfile={tmp_path / 'run.tlog'}", "--default-modules=log,param,arm,mode,cmdlong,misc,ftp",
        stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT,
        cwd=tmp_path, env=env)
    mp = Proxy(proc)
    try:
        await mp.expect("Detected vehicle 1:1")
        await mp.expect(f"Received {len(server.params)} parameters")
        mark = len(mp.lines)
        await mp.cmd("param show SIM_PAYLOAD_G")
        line = await mp.expect("SIM_PAYLOAD_G", start=mark)
        assert float(line.split()[-1]) == 0.0
        await mp.cmd("param show COM_OBL_RC_ACT")  # INT32, bytewise encoded: MAVProxy decodes it
        assert (await mp.expect("COM_OBL_RC_ACT", start=mark)).split()[-1] == "4"

        mark = len(mp.lines)
        await mp.cmd("param set SIM_PAYLOAD_G 25")
        await mp.expect("Payload set to 25 g", start=mark)
        assert server.vehicle.payload_kg == pytest.approx(0.025)
        await mp.cmd("param show SIM_PAYLOAD_G")
        assert float((await mp.expect("SIM_PAYLOAD_G    ", start=mark)).split()[-1]) == 25.0

        mark = len(mp.lines)
        await mp.cmd("param set SIM_PAYLOAD_G 500")
        await mp.expect("out of range", start=mark)
        assert server.vehicle.payload_kg == pytest.approx(0.025)

        await mp.cmd("param set COM_OBL_RC_ACT 5")  # an INT32 write, bytewise on the wire
        for _ in range(200):
            if server.commander.config.offboard_loss_action == 5:
                break
            await asyncio.sleep(0.02)
        assert server.commander.config.offboard_loss_action == 5

        mark = len(mp.lines)
        await mp.cmd("arm throttle")
        await mp.expect("ARMED", start=mark)
        assert server.commander.armed and server.vehicle.armed
        mark = len(mp.lines)
        await mp.cmd("disarm")  # MAVProxy addresses this to component 0
        await mp.expect("DISARMED", start=mark)
        assert not server.commander.armed
        assert (tmp_path / "run.tlog").stat().st_size > 0
    finally:
        await mp.close()
        await server.stop()


async def _mavproxy(port, tmp_path, modules="log,param,arm,mode,cmdlong,misc,ftp"):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpout:127.0.0.1:{port}",
        f"--logfile={tmp_path / 'run.tlog'}", f"--default-modules={modules}",
        stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT,
        cwd=tmp_path, env=env)
    return Proxy(proc)


_LINK = re.compile(r"link \S+ (OK|DOWN) \((\d+) packets, \d+ bytes, [-\d.]+s delay, (\d+) lost, ([\d.]+)% loss")


async def _link_stats(mp):
    mark = len(mp.lines)
    await mp.cmd("link")
    m = _LINK.search(await mp.expect("% loss", start=mark))
    assert m, mp.lines[mark:]
    return m.group(1), int(m.group(2)), int(m.group(3)), float(m.group(4))


@pytest.mark.realtime
@pytest.mark.timeout(180)
async def test_mavproxy_link_shows_no_loss_on_the_gcs_link_in_a_60_s_flight(tmp_path):
    """Issue 13's acceptance: MAVProxy on PX4's GCS link (the NORMAL mode's streams, ~50 msg/s)
    while the vehicle takes off and holds for 60 s under its own autopilot; the offboard link
    beside it carries the ONBOARD mode's streams to nobody."""
    server = SimServer(SimServerConfig(mavlink_url="udpin:127.0.0.1:0", gcs_url="udpin:127.0.0.1:0"))
    await server.start()
    gcs_port = server.local_addresses[1][1]
    mp = await _mavproxy(gcs_port, tmp_path)
    try:
        await mp.expect("Detected vehicle 1:1")
        await mp.expect(f"Received {len(server.params)} parameters", timeout=30)
        mark = len(mp.lines)
        await mp.cmd("arm throttle")
        await mp.expect("ARMED", start=mark)
        await mp.cmd("takeoff 3")
        await mp.expect("NAV_TAKEOFF: ACCEPTED", start=mark)
        _, n0, lost0, _ = await _link_stats(mp)
        loop = asyncio.get_running_loop()
        t0, heights = loop.time(), []
        while loop.time() - t0 < 60.0:
            await asyncio.sleep(1.0)
            heights.append(server.vehicle.truth().h_m)
            assert server.commander.armed, "the vehicle landed or disarmed mid-flight"
        status, n1, lost1, pct = await _link_stats(mp)
        assert max(heights) > 0.8 and min(heights[10:]) > 0.8  # took off and held
        rate = (n1 - n0) / 60.0
        print(f"MAVProxy link over 60 s of flight: {n1 - n0} packets ({rate:.1f}/s), "
              f"{lost1 - lost0} lost; overall {pct:.1f}% loss")
        assert status == "OK" and 30 < rate < 120  # PX4's NORMAL-mode rates, not the control rate
        assert lost1 == 0 and pct == 0.0
    finally:
        await mp.close()
        await server.stop()

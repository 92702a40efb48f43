"""MAVProxy (a real GCS, driven non-interactively through stdin) against the emulator: it
connects, fetches the parameters (MAVFTP is NAKed, so it falls back to PARAM_REQUEST_LIST at
once), shows and sets SIM_PAYLOAD_G (a rejection comes back as STATUSTEXT), arms and disarms."""

import asyncio
import os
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

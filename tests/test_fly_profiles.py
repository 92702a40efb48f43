"""`fxt fly` with autopilot profiles (issue 8): the same controllers fly the emulator's PX4 and
ArduPilot personalities (lockstep), the profile choice is printed, ArduPilot's GUID_OPTIONS /
ATC_ANGLE_BOOST are set for the flight and restored afterwards (also when interrupted), clear errors
for an unsupported autopilot or a flag the autopilot cannot fly; the dashboard engine shows the
profile and the thrust scale's source."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import subprocess
import sys

import pytest

from gcs.engine.thread import ThreadFlightEngine as FlightEngine
from gcs.flight.options import FlightOptions
from gcs.exit_codes import INTERRUPTED as EXIT_INTERRUPTED
from gcs.flight.headless import SetupFailed, fly_async
from gcs.scenarios import load_scenario
from link.transport import MavEndpoint, mavlink
from sim_vehicle.mavlink_server import SimServer, SimServerConfig

FXT = [sys.executable, "-m", "gcs"]


def fly_cli(*argv: str, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([*FXT, "fly", *argv], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def both_flights():
    common = ["--sim", "--lockstep", "--scenario", "paper-20g", "--json"]
    return fly_cli(*common, "--personality", "ardupilot"), fly_cli(*common, "--personality", "px4")


def test_paper20g_flies_on_ardupilot_and_px4_with_altitude_metrics_within_20pct(both_flights):
    ap, px4 = both_flights
    assert ap.returncode == 0, ap.stderr
    assert px4.returncode == 0, px4.stderr
    a, p = json.loads(ap.stdout), json.loads(px4.stdout)
    assert a["outcome"] == p["outcome"] == "ok"
    assert a["vehicle"]["autopilot_profile"] == "ardupilot" and p["vehicle"]["autopilot_profile"] == "px4"
    assert a["vehicle"]["offboard_mode"] == "GUIDED" and p["vehicle"]["offboard_mode"] == "OFFBOARD"
    assert a["link"]["refused_setpoints"] == 0 and a["loop"]["periods"] >= 5000
    for key in ("rms_m", "max_abs_m", "iae"):
        assert a["altitude"][key] == pytest.approx(p["altitude"][key], rel=0.20), key
    assert a["altitude"]["rms_m"] < 0.01  # and it is tracking, not merely equally bad
    assert a["yaw"]["max_abs_deg"] < 1.0  # yaw carried in q (integrated command) + rate feed-forward


def test_fly_prints_the_profile_the_thrust_scale_and_the_parameter_changes(both_flights):
    ap, px4 = both_flights
    assert "ArduPilot Copter profile: HEARTBEAT.autopilot = 3 (ARDUPILOTMEGA)" in ap.stderr
    assert "PX4 profile: HEARTBEAT.autopilot = 12 (PX4)" in px4.stderr
    assert "thrust scale 1.306 N: SIM_THR_MAX_N" in ap.stderr
    assert "GUID_TIMEOUT (3 s)" in ap.stderr and "COM_OF_LOSS_T (1 s)" in px4.stderr  # the failsafe
    assert "set GUID_OPTIONS 0 -> 8 for the flight" in ap.stderr
    assert "set ATC_ANGLE_BOOST 1 -> 0 for the flight" in ap.stderr
    assert "restored GUID_OPTIONS = 0, ATC_ANGLE_BOOST = 1" in ap.stderr
    # ArduPilot's order: GUIDED while disarmed, then arm; PX4's: arm (after the prestream), then OFFBOARD.
    assert ap.stderr.index("mode GUIDED\n") < ap.stderr.index("fxt fly: armed\n") < ap.stderr.index("disarmed")
    assert px4.stderr.index("fxt fly: armed\n") < px4.stderr.index("mode OFFBOARD\n")
    assert "GUID_OPTIONS" not in px4.stderr


# ---- in process: read the emulator's parameters back ------------------------------------------------

def _server(**cfg) -> SimServer:
    cfg.setdefault("personality", "ardupilot")
    cfg.setdefault("arming_delay_s", 0.5)
    return SimServer(SimServerConfig(mavlink_url="udpin:127.0.0.1:0", lockstep=True, **cfg))


def _opts(server: SimServer, **kw) -> FlightOptions:
    port = server.local_addresses[0][1]
    return FlightOptions(connect_url=f"udpout:127.0.0.1:{port}", lockstep=True, verbose=False, **kw)


async def test_guid_options_restored_after_the_flight_read_back_from_the_emulator():
    server = _server(payload_kg=0.02)
    await server.start()
    server.params.set("GUID_OPTIONS", 1)  # the user's own bit
    seen: set[tuple[float, float]] = set()

    async def watch():
        while True:
            if server.commander.armed:
                seen.add((server.params.get("GUID_OPTIONS"), server.params.get("ATC_ANGLE_BOOST")))
            await asyncio.sleep(0.01)

    w = asyncio.ensure_future(watch())
    try:
        scenario = dataclasses.replace(load_scenario("hover"), duration_s=4.0)
        out = await fly_async(scenario, _opts(server, max_thrust_n=1.3064))
    finally:
        w.cancel()
        await server.stop()
    assert out.exit_code == 0, out.reason
    assert seen == {(9.0, 0.0)}  # while armed: bit 3 added to the user's value, no angle boost
    assert server.params.get("GUID_OPTIONS") == 1 and server.params.get("ATC_ANGLE_BOOST") == 1
    v = out.result.summary()["vehicle"]
    assert v["thrust_scale_source"] == "--max-thrust 1.3064 N (user)" and v["max_thrust_n"] == 1.3064


async def test_interrupted_flight_lands_disarms_and_restores():
    server = _server()
    await server.start()
    try:
        task = asyncio.ensure_future(fly_async(load_scenario("hover"), _opts(server)))
        for _ in range(3000):
            if server.commander.armed and -server.vehicle.body.position_ned_m[2] > 0.5:
                break
            await asyncio.sleep(0.005)
        assert -server.vehicle.body.position_ned_m[2] > 0.5  # flying under the controller
        assert server.params.get("GUID_OPTIONS") == 8
        task.cancel()
        out = await task
        assert out.exit_code == EXIT_INTERRUPTED
        assert not server.commander.armed and server.vehicle.on_ground
        assert server.params.get("GUID_OPTIONS") == 0 and server.params.get("ATC_ANGLE_BOOST") == 1
    finally:
        await server.stop()


async def test_unsupported_autopilot_is_a_clear_error_before_anything_is_sent():
    ep = MavEndpoint("udpin:127.0.0.1:0", source_system=1, source_component=1)
    ep.open()
    got = []
    ep.attach(asyncio.get_running_loop(), got.extend)

    async def beat():
        while True:
            if ep.peers:  # OPENPILOT quadrotor
                ep.send(ep.mav.heartbeat_encode(2, mavlink.MAV_AUTOPILOT_OPENPILOT, 0x51, 0, 3))
            await asyncio.sleep(0.05)

    b = asyncio.ensure_future(beat())
    try:
        host, port = ep.local_address
        opts = FlightOptions(connect_url=f"udpout:{host}:{port}", verbose=False, vehicle_timeout_s=3.0)
        with pytest.raises(SetupFailed, match=r"HEARTBEAT.autopilot 4 \(OPENPILOT\) is not a supported autopilot"):
            await fly_async(load_scenario("hover"), opts)
    finally:
        b.cancel()
        ep.detach()
        ep.close()
    sent = {m.get_type() for m in got}
    assert sent <= {"HEARTBEAT"}, sent  # no command, parameter or setpoint


def test_cli_profile_errors_and_usage():
    proc = fly_cli("--sim", "--personality", "ardupilot", "--autopilot", "px4", "--scenario", "hover", timeout=60)
    assert proc.returncode == 1
    assert "--autopilot px4 does not match the vehicle" in proc.stderr and "use --autopilot ardupilot" in proc.stderr
    proc = fly_cli("--sim", "--personality", "ardupilot", "--setpoint", "torque", timeout=60)
    assert proc.returncode == 2 and "ArduPilot does not fly SET_ACTUATOR_CONTROL_TARGET" in proc.stderr
    proc = fly_cli("--personality", "ardupilot", timeout=60)
    assert proc.returncode == 2 and "--personality needs --sim" in proc.stderr
    proc = fly_cli("--autopilot", "inav", timeout=60)
    assert proc.returncode == 2


def test_dashboard_engine_flies_ardupilot_and_shows_the_profile_and_thrust_scale():
    """Connecting changes nothing on the vehicle (issue 16, "fxt tui --connect"): GUID_OPTIONS /
    ATC_ANGLE_BOOST are written when the dashboard takes control (the take-off) and restored on quit."""
    eng = FlightEngine(FlightOptions(sim_in_process=True, lockstep=True, verbose=False,
                                     personality="ardupilot")).start()
    try:
        assert eng.wait_until(lambda s: s.status == "connected", 15), eng.snapshot().detail
        s = eng.snapshot()
        assert s.autopilot_profile == "ArduPilot Copter" and s.thrust_scale_source.startswith("SIM_THR_MAX_N")
        server = eng.link.server
        assert server.params.get("GUID_OPTIONS") == 0 and server.params.get("ATC_ANGLE_BOOST") == 1
        res = eng.takeoff().result(60)
        assert res.ok, res.message
        assert server.params.get("GUID_OPTIONS") == 8 and server.params.get("ATC_ANGLE_BOOST") == 0
        assert eng.wait_until(lambda s: s.phase == "hover" and abs(s.h_m - 1.0) < 0.05, 30)
        assert eng.snapshot().mode == "GUIDED"
    finally:
        eng.close()
    assert server.params.get("GUID_OPTIONS") == 0 and server.params.get("ATC_ANGLE_BOOST") == 1

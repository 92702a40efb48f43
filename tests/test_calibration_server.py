"""MAV_CMD_PREFLIGHT_CALIBRATION over real MAVLink on 127.0.0.1: the emulator's PX4 personality
(ACK, STATUSTEXTs over sim time, the parameters written, cancel, arming denied while calibrating),
its ArduPilot personality, and MAVSDK 4's own calibration plugin as a client."""

import asyncio
import contextlib
import math

import pytest

from link.transport import mavlink
from tests.test_sim_server import make, teardown, ticks

R = mavlink
CAL = 241
GYRO, LEVEL, ACCEL, MAG = (1.0,), (0.0, 0.0, 0.0, 0.0, 2.0), (0.0, 0.0, 0.0, 0.0, 1.0), (0.0, 1.0)
ZEROS = (0.0,) * 7


def statustexts(client, start=0):
    return [m.text for m in client.msgs[start:] if m.get_type() == "STATUSTEXT"]


async def read_param(client, name):
    mark = len(client.msgs)
    client.send(client.mav.param_request_read_encode(1, 1, name.encode(), -1))
    m = await client.wait_for("PARAM_VALUE", lambda m: m.param_id == name, start=mark)
    return m.param_value


async def test_px4_gyro_calibration_acks_reports_progress_and_writes_offsets():
    server, client = await make()
    try:
        mark = len(client.msgs)
        ack = await client.command(CAL, *GYRO)
        assert ack.result == R.MAV_RESULT_ACCEPTED
        await client.wait_for("STATUSTEXT", lambda m: m.text == "[cal] calibration started: 2 gyro", start=mark)
        # arming is denied while the calibration runs
        assert (await client.command(400, 1.0)).result == R.MAV_RESULT_DENIED
        await client.wait_for("STATUSTEXT", lambda m: m.text == "Arming denied: calibrating")
        await ticks(server, int(2.1 / server.dt_s))
        await client.wait_for("STATUSTEXT", lambda m: m.text == "[cal] calibration done: gyro", start=mark)
        got = statustexts(client, mark)
        cal = [t for t in got if t.startswith("[cal]")]
        assert cal[0] == "[cal] calibration started: 2 gyro" and cal[-1] == "[cal] calibration done: gyro"
        assert [t for t in cal if "progress" in t] == [f"[cal] progress <{p}>" for p in range(0, 101, 10)]
        assert server.params.get("CAL_GYRO0_ID") == 1310988
        assert await read_param(client, "CAL_GYRO0_XOFF") == pytest.approx(0.0, abs=1e-6)
        assert (await client.command(400, 1.0)).result == R.MAV_RESULT_ACCEPTED  # free again
        assert (await client.command(CAL, *GYRO)).result == R.MAV_RESULT_TEMPORARILY_REJECTED  # armed
        await client.command(400, 0.0)
    finally:
        await teardown(server, client)


async def test_px4_cancel_and_level_results_over_the_link():
    server, client = await make()
    try:
        assert (await client.command(CAL, *ACCEL)).result == R.MAV_RESULT_ACCEPTED
        await ticks(server, 100)
        assert (await client.command(CAL, *MAG)).result == R.MAV_RESULT_TEMPORARILY_REJECTED  # busy
        mark = len(client.msgs)
        assert (await client.command(CAL, *ZEROS)).result == R.MAV_RESULT_ACCEPTED
        m = await client.wait_for("STATUSTEXT", lambda m: m.text == "[cal] calibration cancelled", start=mark)
        assert m.severity == R.MAV_SEVERITY_CRITICAL
        assert not server.personality.calibration.busy
        # level: the emulated vehicle sits level on the ground
        mark = len(client.msgs)
        assert (await client.command(CAL, *LEVEL)).result == R.MAV_RESULT_ACCEPTED
        await ticks(server, int(0.6 / server.dt_s))
        await client.wait_for("STATUSTEXT", lambda m: m.text == "[cal] calibration done: level", start=mark)
        assert abs(await read_param(client, "SENS_BOARD_X_OFF")) < 0.1
        assert abs(await read_param(client, "SENS_BOARD_Y_OFF")) < 0.1
        assert (await client.command(CAL, 0.0, 0.0, 1.0)).result == R.MAV_RESULT_UNSUPPORTED  # baro: not emulated
    finally:
        await teardown(server, client)


async def test_px4_accelerometer_calibration_completes_with_the_emulated_person():
    server, client = await make()
    try:
        mark = len(client.msgs)
        assert (await client.command(CAL, *ACCEL)).result == R.MAV_RESULT_ACCEPTED
        for _ in range(60):
            await ticks(server, 200)
            if not server.personality.calibration.busy:
                break
        got = [t for t in statustexts(client, mark) if t.startswith("[cal]")]
        assert got[-1] == "[cal] calibration done: accel", got[-5:]
        assert sum(t.endswith("side done, rotate to a different side") for t in got) == 12
        # the emulator's gravity (its airframe's g) against PX4's CONSTANTS_ONE_G: a scale just off 1
        g = server.config.vehicle.gravity_m_s2
        assert await read_param(client, "CAL_ACC0_ZSCALE") == pytest.approx(9.80665 / g, abs=1e-5)
    finally:
        await teardown(server, client)


async def test_ardupilot_answers_as_ardupilot():
    server, client = await make(personality="ardupilot")
    try:
        assert (await client.command(CAL, *GYRO)).result == R.MAV_RESULT_ACCEPTED
        mark = len(client.msgs)
        assert (await client.command(CAL, *LEVEL)).result == R.MAV_RESULT_ACCEPTED
        m = await client.wait_for("STATUSTEXT", lambda m: m.text.startswith("Trim OK: roll="), start=mark)
        assert m.severity == R.MAV_SEVERITY_INFO
        assert (await client.command(CAL, *MAG)).result == R.MAV_RESULT_UNSUPPORTED  # ArduPilot: DO_START_MAG_CAL
        assert (await client.command(CAL, *ACCEL)).result == R.MAV_RESULT_UNSUPPORTED  # not emulated
        server.commander.request_arm(server.vehicle.t_s, True, force=True)
        mark = len(client.msgs)
        assert (await client.command(CAL, *GYRO)).result == R.MAV_RESULT_FAILED
        await client.wait_for("STATUSTEXT", lambda m: m.text == "Disarm to allow calibration", start=mark)
    finally:
        await teardown(server, client)


@pytest.mark.realtime
@pytest.mark.timeout(120)
async def test_mavsdk4_calibration_plugin_runs_gyro_and_level():
    pytest.importorskip("mavsdk.asyncio", reason="MAVSDK 4 native binding (mavsdk.asyncio) not installed")
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.calibration import CalibrationAsync, CalibrationResult

    from sim_vehicle.mavlink_server import SimServer, SimServerConfig

    server = SimServer(SimServerConfig(mavlink_url="udpin:127.0.0.1:0", speed=2.0))
    await server.start()
    port = server.local_addresses[0][1]
    try:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as m:
            await m.add_any_connection(f"udpout://127.0.0.1:{port}")
            system = await m.first_autopilot(timeout_s=10.0)
            assert system is not None
            cal = CalibrationAsync(system)
            for calibrate in (cal.calibrate_gyro, cal.calibrate_level_horizon):
                results, values = [], []
                async with contextlib.aclosing(calibrate()) as stream:
                    async for result, data in stream:  # NEXT with progress, then SUCCESS
                        results.append(result)
                        if data is not None and data.has_progress:
                            values.append(data.progress)
                assert results[-1] == CalibrationResult.SUCCESS, (calibrate.__name__, results)
                assert values and values[-1] == pytest.approx(1.0), values
            assert server.params.get("CAL_GYRO0_ID") == 1310988
            assert math.isfinite(server.params.get("SENS_BOARD_X_OFF"))
    finally:
        await server.stop()
    await asyncio.sleep(0)

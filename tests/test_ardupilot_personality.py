"""The emulator's ArduPilot Copter personality over MAVLink on loopback UDP (mavlink-notes part 3):
heartbeat and modes, arming refused until the EKF is ready, telemetry only on request, GUIDED
SET_ATTITUDE_TARGET semantics (GUID_OPTIONS, rejections, yaw from q), GUID_TIMEOUT, LAND, auto-disarm,
C-cast parameters, driven by a raw MavEndpoint (and once by VehicleSession) with the app's ArduPilot
profile (link.profiles) where the app would use it."""

import argparse
import asyncio
import math

import pytest

from link.profiles import ARDUPILOT, PX4, thrust_scale
from link.session import VehicleSession
from link.transport import MavEndpoint, mavlink
from sim_vehicle.cli import add_sim_arguments, config_from_args
from link.wire.frames import euler_to_quaternion
from link.wire.modes import CopterMode
from sim_vehicle.mavlink_server import SimServer, SimServerConfig

NAN = math.nan
DT = 0.005
GUIDED, LAND, STABILIZE = 4, 9, 0
THROTTLE_IGNORE, ATTITUDE_IGNORE = 64, 128


class Client:
    """A GCS-side endpoint that records everything it receives."""

    def __init__(self, port: int):
        self.ep = MavEndpoint(f"udpout:127.0.0.1:{port}", source_system=245, source_component=190)
        self.ep.open()
        self.msgs: list = []
        self.ep.attach(asyncio.get_running_loop(), self.msgs.extend)
        self.mav = self.ep.mav

    def send(self, msg):
        assert self.ep.send(msg)

    def of(self, mtype, start=0):
        return [m for m in self.msgs[start:] if m.get_type() == mtype]

    async def wait_for(self, mtype, pred=lambda m: True, timeout=3.0, start=0):
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        i = start
        while True:
            while i < len(self.msgs):
                m = self.msgs[i]
                i += 1
                if m.get_type() == mtype and pred(m):
                    return m
            if loop.time() > deadline:
                raise AssertionError(f"no {mtype} within {timeout} s")
            await asyncio.sleep(0.002)

    async def command(self, cmd, *params, timeout=2.0):
        p = list(params) + [NAN] * (7 - len(params))
        mark = len(self.msgs)
        self.send(self.mav.command_long_encode(1, 1, cmd, 0, *p))
        return await self.wait_for("COMMAND_ACK", lambda m: m.command == cmd, timeout, start=mark)

    async def set_mode(self, mode_name, armed=False):
        return await self.command(mavlink.MAV_CMD_DO_SET_MODE, *ARDUPILOT.set_mode_params(mode_name, armed))

    async def param(self, name, value=None, ptype=mavlink.MAV_PARAM_TYPE_REAL32, wire=None):
        """Read (value None) or write a parameter; the PARAM_VALUE answer."""
        mark = len(self.msgs)
        if value is None and wire is None:
            self.send(self.mav.param_request_read_encode(1, 1, name.encode(), -1))
        else:
            self.send(self.mav.param_set_encode(1, 1, name.encode(),
                                                ARDUPILOT.encode_param(value, ptype) if wire is None else wire, ptype))
        return await self.wait_for("PARAM_VALUE", lambda m: m.param_id == name, start=mark)

    def setpoint(self, thrust, roll=0.0, pitch=0.0, yaw=0.0, type_mask=7, rates=(0.0, 0.0, 0.0), q=None):
        q = euler_to_quaternion(roll, pitch, yaw) if q is None else q
        self.send(self.mav.set_attitude_target_encode(0, 1, 1, type_mask, q, *rates, thrust))

    def close(self):
        self.ep.close()


async def make(lockstep=True, **cfg):
    """A started ArduPilot-personality server (manual clock) plus a client that has said hello."""
    cfg.setdefault("mavlink_url", "udpin:127.0.0.1:0")
    cfg.setdefault("personality", "ardupilot")
    cfg.setdefault("arming_delay_s", 0.0)
    # protocol mechanics on the lenient model (streams at the control rate, the emulator's own yaw
    # convention); the autopilots' strict structure has its own tests (test_px4_attitude,
    # test_px4_streams, test_sitl_fixtures) and is the default everywhere else
    cfg.setdefault("strict_attitude", False)
    cfg.setdefault("strict_streams", False)
    server = SimServer(SimServerConfig(lockstep=lockstep, **cfg))
    await server.start(clock=False)
    client = Client(server.local_addresses[0][1])
    client.send(client.mav.heartbeat_encode(6, 8, 0, 0, 0))  # teaches udpin our address
    await client.wait_for("HEARTBEAT")
    return server, client


async def ticks(server, n):
    """Manual clock, in small batches so the client drains its socket."""
    for k in range(n):
        server.tick()
        if k % 20 == 19:
            await asyncio.sleep(0)


async def fly(server, client, n, thrust, **kw):
    """Lockstep: n setpoints, each advancing one control period (or counted as rejected)."""
    for _ in range(n):
        mark = server.counters["ticks"] + server.counters["setpoints_rejected"] + server.counters["setpoints_invalid"]
        client.setpoint(thrust, **kw)
        for i in range(2000):
            if (server.counters["ticks"] + server.counters["setpoints_rejected"]
                    + server.counters["setpoints_invalid"]) > mark:
                break
            await asyncio.sleep(0 if i < 50 else 0.001)  # loopback: usually readable at once
        else:
            raise AssertionError("setpoint not handled")


def h_of(server):
    return -server.vehicle.body.position_ned_m[2]


def vh_of(server):
    return -server.vehicle.body.velocity_ned_m_s[2]


async def guided_armed(server, client):
    assert (await client.set_mode("GUIDED")).result == mavlink.MAV_RESULT_ACCEPTED
    await ticks(server, 1)
    assert (await client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)).result == mavlink.MAV_RESULT_ACCEPTED


async def climb_to(server, client, h_target):
    """Climb-rate semantics (GUID_OPTIONS 0): 0.75 up to h_target, then 0.5 holds."""
    while h_of(server) < h_target:
        await fly(server, client, 10, 0.75)
    await fly(server, client, 200, 0.5)


# ---- heartbeat, modes, arming -------------------------------------------------------------------

async def test_heartbeat_and_mode_switching_as_ardupilot():
    server, client = await make(arming_delay_s=5.0)
    try:
        hb = client.of("HEARTBEAT")[0]
        assert (hb.autopilot, hb.type, hb.base_mode, hb.custom_mode) == (3, 2, 0x59, STABILIZE)
        assert ARDUPILOT.decode_mode(hb.base_mode, hb.custom_mode) == "STABILIZE"
        # The profile's DO_SET_MODE [1, 4] (no armed bit), as ArduPilot expects.
        assert ARDUPILOT.set_mode_params("GUIDED", armed=True) == (1.0, 4.0, 0.0)
        mark = len(client.msgs)
        assert (await client.set_mode("GUIDED")).result == mavlink.MAV_RESULT_ACCEPTED
        hb = await client.wait_for("HEARTBEAT", start=mark)
        assert hb.custom_mode == ARDUPILOT.custom_mode("GUIDED") == 4
        assert ARDUPILOT.decode_mode(hb.base_mode, hb.custom_mode) == "GUIDED"
        # Unknown mode numbers fail; without the custom-mode flag the command is denied.
        assert (await client.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 42)).result == mavlink.MAV_RESULT_FAILED
        assert (await client.command(mavlink.MAV_CMD_DO_SET_MODE, 0, 9)).result == mavlink.MAV_RESULT_DENIED
        # PX4's OFFBOARD packing means nothing here: main mode 6 is RTL (6), not OFFBOARD.
        assert (await client.command(mavlink.MAV_CMD_DO_SET_MODE, *PX4.set_mode_params("OFFBOARD", False))
                ).result == mavlink.MAV_RESULT_ACCEPTED
        assert server.commander.mode is CopterMode.RTL
        assert (await client.set_mode("LAND")).result == mavlink.MAV_RESULT_ACCEPTED
        mark = len(client.msgs)
        server._send_heartbeat()
        assert (await client.wait_for("HEARTBEAT", start=mark)).custom_mode == LAND
        # LAND is not armable (and the EKF is not ready either).
        ack = await client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == mavlink.MAV_RESULT_FAILED
    finally:
        client.close()
        await server.stop()


async def test_arming_refused_with_prearm_reason_until_the_ekf_is_ready():
    server, client = await make(arming_delay_s=1.0)
    try:
        await client.set_mode("GUIDED")
        mark = len(client.msgs)
        ack = await client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == mavlink.MAV_RESULT_FAILED  # 4, as ArduPilot answers
        st = await client.wait_for("STATUSTEXT", start=mark)
        assert st.text == "PreArm: Need Position Estimate" and ARDUPILOT.prearm.is_reason(st.text)
        assert not server.commander.armed
        await ticks(server, 150)  # 0.75 s: still not ready
        assert (await client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)).result == mavlink.MAV_RESULT_FAILED
        mark = len(client.msgs)
        await ticks(server, 60)  # past 1.0 s
        await client.wait_for("STATUSTEXT", lambda m: m.text == "EKF3 IMU0 origin set", start=mark)
        mark = len(client.msgs)
        assert (await client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)).result == mavlink.MAV_RESULT_ACCEPTED
        hb = await client.wait_for("HEARTBEAT", start=mark)
        assert hb.base_mode == 0x59 | 0x80 and hb.custom_mode == GUIDED
    finally:
        client.close()
        await server.stop()


async def test_force_arm_before_ready_but_position_modes_refused_while_armed():
    server, client = await make(arming_delay_s=10.0)
    try:
        ack = await client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        mark = len(client.msgs)
        assert (await client.set_mode("LOITER")).result == mavlink.MAV_RESULT_FAILED
        st = await client.wait_for("STATUSTEXT", start=mark)
        assert "requires position" in st.text
        assert server.commander.mode is CopterMode.STABILIZE
    finally:
        client.close()
        await server.stop()


async def test_auto_disarm_after_arming_without_takeoff():
    server, client = await make()
    try:
        pv = await client.param("DISARM_DELAY", 2, mavlink.MAV_PARAM_TYPE_INT8)
        assert pv.param_value == 2.0
        await guided_armed(server, client)
        await ticks(server, 380)  # 1.9 s on the ground, armed, no thrust
        assert server.commander.armed
        await ticks(server, 30)
        assert not server.commander.armed
    finally:
        client.close()
        await server.stop()


# ---- telemetry and parameters -------------------------------------------------------------------

async def test_telemetry_only_after_set_message_interval_and_local_position_after_ekf():
    # SRn_ at 0: ArduCopter's compiled defaults (the emulator's default streams them at 4 Hz)
    server, client = await make(arming_delay_s=1.0, ardupilot_stream_rate_hz=0)
    try:
        await ticks(server, 100)
        await asyncio.sleep(0.05)
        got = {m.get_type() for m in client.msgs}
        assert got <= {"HEARTBEAT", "STATUSTEXT"}, got  # nothing streamed unprompted
        intervals = ARDUPILOT.telemetry_intervals(200.0)
        assert intervals[30] == intervals[31] == intervals[32] == 200.0
        ack = await client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 1e6 / 50.0)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert (await client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 1e6 / 200.0)).result == 0
        mark = len(client.msgs)
        await ticks(server, 60)  # t = 0.8 s: EKF not ready
        await asyncio.sleep(0.05)
        assert 14 <= len(client.of("ATTITUDE", mark)) <= 16  # 50 Hz
        assert not client.of("LOCAL_POSITION_NED", mark) and not client.of("ATTITUDE_QUATERNION", mark)
        mark = len(client.msgs)
        await ticks(server, 100)  # past 1.0 s
        await asyncio.sleep(0.05)
        lpos = client.of("LOCAL_POSITION_NED", mark)
        assert 55 <= len(lpos) <= 61  # 200 Hz from t = 1.0 s
        # -1 stops a stream again.
        await client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1)
        mark = len(client.msgs)
        await ticks(server, 40)
        await asyncio.sleep(0.05)
        assert not client.of("ATTITUDE", mark) and client.of("LOCAL_POSITION_NED", mark)
    finally:
        client.close()
        await server.stop()


async def test_request_data_stream_and_home_position_need_the_ekf():
    server, client = await make(arming_delay_s=0.5, ardupilot_stream_rate_hz=0)  # firmware defaults
    try:
        ack = await client.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 242)
        assert ack.result != mavlink.MAV_RESULT_ACCEPTED  # no home before the EKF origin
        # MAVProxy / DroneKit style: REQUEST_DATA_STREAM EXTRA1 (10) at 20 Hz starts ATTITUDE.
        client.send(client.mav.request_data_stream_encode(1, 1, 10, 20, 1))
        await asyncio.sleep(0.05)
        mark = len(client.msgs)
        await ticks(server, 200)  # 1 s
        await asyncio.sleep(0.05)
        assert 19 <= len(client.of("ATTITUDE", mark)) <= 21 and not client.of("GLOBAL_POSITION_INT", mark)
        client.send(client.mav.request_data_stream_encode(1, 1, 10, 20, 0))  # stop
        await asyncio.sleep(0.05)
        mark = len(client.msgs)
        await ticks(server, 40)
        await asyncio.sleep(0.05)
        assert not client.of("ATTITUDE", mark)
        mark = len(client.msgs)
        assert (await client.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 242)).result == mavlink.MAV_RESULT_ACCEPTED
        await client.wait_for("HOME_POSITION", start=mark)
    finally:
        client.close()
        await server.stop()


async def test_parameters_are_c_cast_and_typed_like_arducopter():
    server, client = await make()
    try:
        pv = await client.param("GUID_OPTIONS")
        assert (pv.param_type, pv.param_value) == (mavlink.MAV_PARAM_TYPE_INT32, 0.0)
        pv = await client.param("DISARM_DELAY")
        assert (pv.param_type, pv.param_value) == (mavlink.MAV_PARAM_TYPE_INT8, 10.0)  # C cast, not bytewise
        pv = await client.param("LAND_SPEED")
        assert (pv.param_type, pv.param_value) == (mavlink.MAV_PARAM_TYPE_INT16, 50.0)
        pv = await client.param("GUID_TIMEOUT")
        assert (pv.param_type, pv.param_value) == (mavlink.MAV_PARAM_TYPE_REAL32, 3.0)
        # Write GUID_OPTIONS = 8 the ArduPilot way: echoed as 8.0 and applied.
        pv = await client.param("GUID_OPTIONS", 8, mavlink.MAV_PARAM_TYPE_INT32)
        assert pv.param_value == 8.0 and ARDUPILOT.decode_param(pv.param_value, pv.param_type) == 8
        assert server.personality.guid_options == 8
        # PX4's bytewise 8 is a denormal float: ArduPilot reads 0 (the pitfall the profile avoids).
        wire = PX4.encode_param(8, mavlink.MAV_PARAM_TYPE_INT32)
        pv = await client.param("GUID_OPTIONS", wire=wire, ptype=mavlink.MAV_PARAM_TYPE_INT32)
        assert pv.param_value == 0.0 and server.personality.guid_options == 0
        # ArduPilot decodes by the parameter's own type, whatever param_type the PARAM_SET says.
        pv = await client.param("GUID_OPTIONS", wire=8.0, ptype=mavlink.MAV_PARAM_TYPE_REAL32)
        assert (pv.param_type, pv.param_value) == (mavlink.MAV_PARAM_TYPE_INT32, 8.0)
        # An out-of-range write is refused, explained, and the old value echoed.
        mark = len(client.msgs)
        pv = await client.param("GUID_TIMEOUT", 9.0)
        assert pv.param_value == 3.0
        assert "out of range" in (await client.wait_for("STATUSTEXT", start=mark)).text
        # The thrust scale the app derives from MOT_THST_HOVER matches the vehicle's true one.
        hover = (await client.param("MOT_THST_HOVER")).param_value
        tmax = (await client.param("SIM_THR_MAX_N")).param_value
        scale = thrust_scale(ARDUPILOT, {"MOT_THST_HOVER": hover}, mass_kg=server.config.vehicle.mass_kg)
        assert scale.max_thrust_n == pytest.approx(tmax, rel=1e-6)
        assert "MOT_THST_HOVER" in scale.source
    finally:
        client.close()
        await server.stop()


# ---- GUIDED semantics ----------------------------------------------------------------------------

async def test_setpoints_ignored_outside_guided_but_lockstep_advances():
    server, client = await make()
    try:
        assert (await client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)).result == 0  # armed in STABILIZE
        t0 = server.counters["ticks"]
        await fly(server, client, 100, 1.0)
        assert server.counters["ticks"] - t0 == 100
        assert server.counters["setpoints_ignored"] == 100
        assert h_of(server) < 0.01  # full thrust ignored: still on the ground
    finally:
        client.close()
        await server.stop()


async def test_climb_rate_semantics_without_guid_options_bit_3():
    server, client = await make()
    try:
        await guided_armed(server, client)
        await fly(server, client, 100, 0.5)  # 0.5 = hold: no take-off
        assert h_of(server) < 0.01 and server.commander.landed
        await fly(server, client, 400, 0.75)  # climb at (0.75 - 0.5) * 2 * 2.5 m/s
        h0 = h_of(server)
        await fly(server, client, 100, 0.75)
        assert (h_of(server) - h0) / 0.5 == pytest.approx(1.25, abs=0.15)
        await fly(server, client, 400, 0.5)  # 0.5 holds the altitude
        h0 = h_of(server)
        await fly(server, client, 200, 0.5)
        assert abs(h_of(server) - h0) < 0.02
        await fly(server, client, 300, 0.25)  # descend at 0.5 * 1.5 m/s
        h0 = h_of(server)
        await fly(server, client, 100, 0.25)
        assert (h0 - h_of(server)) / 0.5 == pytest.approx(0.75, abs=0.1)
    finally:
        client.close()
        await server.stop()


async def test_guid_options_8_makes_thrust_real_thrust_with_angle_boost():
    server, client = await make(stream_rates_hz={83: math.inf})
    try:
        await client.param("GUID_OPTIONS", 8, mavlink.MAV_PARAM_TYPE_INT32)
        await guided_armed(server, client)
        hover = server.hover_thrust_norm
        await fly(server, client, 200, 0.6)  # above hover: accelerates up, (0.6 T - m g) / m
        accel = (0.6 - hover) * server.config.vehicle.max_thrust_n / server.config.vehicle.mass_kg
        assert vh_of(server) > 0.6 * accel  # ~1.6 m/s after 1 s (a climb-rate demand of 0.6 gives 0.5 m/s)
        v0 = vh_of(server)
        await fly(server, client, 100, 0.5 * hover)  # below hover: decelerates
        assert vh_of(server) < v0 - 0.5
        # Angle boost: the thrust sent to the rotors is divided by cos(roll) ...
        mark = len(client.msgs)
        await fly(server, client, 3, hover, roll=0.3)
        tgt = client.of("ATTITUDE_TARGET", mark)[-1]
        assert tgt.thrust == pytest.approx(hover / math.cos(0.3), rel=1e-3)
        # ... unless ATC_ANGLE_BOOST = 0 (what the app sets: its own law compensates tilt).
        await client.param("ATC_ANGLE_BOOST", 0, mavlink.MAV_PARAM_TYPE_INT8)
        mark = len(client.msgs)
        await fly(server, client, 3, hover, roll=0.3)
        assert client.of("ATTITUDE_TARGET", mark)[-1].thrust == pytest.approx(hover, rel=1e-6)
    finally:
        client.close()
        await server.stop()


async def test_guid_timeout_levels_zeroes_climb_and_holds_altitude_in_guided():
    server, client = await make()
    try:
        await client.param("GUID_OPTIONS", 8, mavlink.MAV_PARAM_TYPE_INT32)
        await client.param("GUID_TIMEOUT", 1.0)
        await guided_armed(server, client)
        hover = server.hover_thrust_norm
        await fly(server, client, 100, 0.65)
        await fly(server, client, 40, hover * 1.02, roll=0.1)  # climbing ~1.3 m/s, rolled 0.1 rad
        assert vh_of(server) > 0.8
        await ticks(server, 180)  # 0.9 s without setpoints: the last target still flies
        assert server.vehicle.body.euler_rad[0] == pytest.approx(0.1, abs=0.02)
        mark = len(client.msgs)
        await ticks(server, 40)  # past GUID_TIMEOUT
        st = await client.wait_for("STATUSTEXT", start=mark)
        assert "GUID_TIMEOUT" in st.text
        await ticks(server, 600)  # 3 s: braked to zero climb, level, holding
        h0 = h_of(server)
        await ticks(server, 200)
        assert abs(h_of(server) - h0) < 0.02 and abs(vh_of(server)) < 0.05
        assert abs(server.vehicle.body.euler_rad[0]) < 0.01
        mark = len(client.msgs)
        server._send_heartbeat()
        hb = await client.wait_for("HEARTBEAT", start=mark)
        assert hb.custom_mode == GUIDED and hb.base_mode & 0x80  # still GUIDED and armed
    finally:
        client.close()
        await server.stop()


async def test_rejected_setpoints_and_accepted_masks():
    server, client = await make()
    try:
        await guided_armed(server, client)
        t0 = server.counters["ticks"]
        await fly(server, client, 1, 0.5, type_mask=7 | THROTTLE_IGNORE)
        await fly(server, client, 1, 0.5, q=(0.5, 0.0, 0.0, 0.0))  # not unit length
        await fly(server, client, 1, 0.5, type_mask=3, rates=(0.0, 0.0, 0.2))  # PX4's mask: yaw rate alone
        assert server.counters["setpoints_rejected"] == 3 and server.counters["ticks"] == t0
        await fly(server, client, 1, 0.5, type_mask=ATTITUDE_IGNORE | 7, q=(0.0, 0.0, 0.0, 0.0))  # rate mode
        await fly(server, client, 1, 0.5, type_mask=0, rates=(0.0, 0.0, 0.2))  # all three rates: feed-forward
        await fly(server, client, 1, 0.5, q=(1.0 + 5e-4, 0.0, 0.0, 0.0))  # within ArduPilot's 1e-3
        assert server.counters["setpoints_rejected"] == 3 and server.counters["ticks"] == t0 + 3
        # SET_ACTUATOR_CONTROL_TARGET is not an ArduCopter setpoint.
        client.send(client.mav.set_actuator_control_target_encode(0, 0, 1, 1, [0.0, 0.0, 0.0, 0.5] + [0.0] * 4))
        for _ in range(200):
            if server.counters["setpoints_unsupported"]:
                break
            await asyncio.sleep(0.001)
        assert server.counters["setpoints_unsupported"] == 1 and server.counters["ticks"] == t0 + 3
    finally:
        client.close()
        await server.stop()


async def test_yaw_from_q_and_body_rates_as_feed_forward():
    server, client = await make()
    try:
        await guided_armed(server, client)
        await climb_to(server, client, 0.6)

        def yaw():
            return server.vehicle.body.euler_rad[2]

        await fly(server, client, 400, 0.5, yaw=0.4)  # yaw angle from q
        assert yaw() == pytest.approx(0.4, abs=0.01)
        # A yaw ramp at 0.5 rad/s carried in q: with the rate as feed-forward it lags less.
        lags = []
        for mask in (7, 0):
            start = yaw()
            for k in range(1, 201):
                await fly(server, client, 1, 0.5, yaw=start + 0.5 * k * DT, type_mask=mask, rates=(0.0, 0.0, 0.5))
            lags.append(start + 0.5 * 200 * DT - yaw())
            await fly(server, client, 200, 0.5, yaw=start + 0.5)
        assert lags[0] > 0.03 and lags[1] < 0.5 * lags[0]
    finally:
        client.close()
        await server.stop()


async def test_land_descends_and_disarms_after_touchdown():
    server, client = await make()
    try:
        await guided_armed(server, client)
        await climb_to(server, client, 0.8)
        assert (await client.command(mavlink.MAV_CMD_NAV_LAND)).result == mavlink.MAV_RESULT_ACCEPTED
        assert server.commander.mode is CopterMode.LAND
        await ticks(server, 400)
        assert -vh_of(server) == pytest.approx(0.5, abs=0.05)  # LAND_SPEED 50 cm/s
        touchdown = None
        for _ in range(2000):
            await ticks(server, 1)
            if touchdown is None and server.vehicle.on_ground:
                touchdown = server.vehicle.t_s
            if not server.commander.armed:
                break
        assert touchdown is not None and not server.commander.armed
        assert 1.5 <= server.vehicle.t_s - touchdown <= 3.0
    finally:
        client.close()
        await server.stop()


# ---- with the app's session and the CLI ------------------------------------------------------------

@pytest.mark.realtime
async def test_vehicle_session_sees_ardupilot_and_needs_requests_for_samples():
    server = SimServer(SimServerConfig(mavlink_url="udpin:127.0.0.1:0", personality="ardupilot",
                                       ardupilot_stream_rate_hz=0,  # the firmware's SRn_ defaults
                                       arming_delay_s=1.0, speed=4.0))
    await server.start()
    port = server.local_addresses[0][1]
    try:
        async with VehicleSession(f"udpout:127.0.0.1:{port}") as s:
            st = await s.wait_vehicle(3.0)
            assert (st.autopilot, st.mode_name) == (3, "STABILIZE")
            res = await s.command_long(mavlink.MAV_CMD_DO_SET_MODE, ARDUPILOT.set_mode_params("GUIDED", False))
            assert res.accepted
            for _ in range(100):
                if s.state.mode_name == "GUIDED":
                    break
                await asyncio.sleep(0.01)
            assert s.state.mode_name == "GUIDED"
            await asyncio.sleep(0.1)
            assert s.sample_count == 0  # nothing streamed unprompted
            for mid, hz in ARDUPILOT.telemetry_intervals(50.0).items():
                assert (await s.set_message_interval(mid, hz)).accepted
            # Arm with the profile's retry policy: refused with the PreArm reason, then accepted.
            reasons = []
            for _ in range(40):
                res = await s.arm()
                if res.accepted:
                    break
                reasons += [t for _, _, t in s.state.statustext if ARDUPILOT.prearm.is_reason(t)]
                await asyncio.sleep(0.05)
            assert res.accepted and "PreArm: Need Position Estimate" in reasons
            sample = await s.next_sample(2.0)  # LOCAL_POSITION_NED flows once the EKF is ready
            assert sample.z == pytest.approx(0.0, abs=0.05)
    finally:
        await server.stop()


def test_cli_personality_flags():
    p = argparse.ArgumentParser()
    add_sim_arguments(p)
    cfg = config_from_args(p.parse_args(["--personality", "ardupilot", "--arming-delay", "0.5"]))
    assert (cfg.personality, cfg.arming_delay_s) == ("ardupilot", 0.5)
    cfg = config_from_args(p.parse_args(["--personality", "ardupilot"]))
    assert cfg.arming_delay_s == 3.0
    assert config_from_args(p.parse_args([])).personality == "px4"
    with pytest.raises(ValueError, match="arming-delay"):
        config_from_args(p.parse_args(["--arming-delay", "2"]))
    with pytest.raises(SystemExit):
        p.parse_args(["--personality", "inav"])
    with pytest.raises(ValueError, match="personality"):
        SimServerConfig(personality="inav")

"""The emulator over MAVLink on loopback UDP: heartbeat, commands, modes, parameters, streams,
setpoints, failsafe timing and lockstep (in-process server, ephemeral ports, bounded waits)."""

import asyncio
import math
import struct

import pytest

from link.transport import MavEndpoint, SigningConfig, mavlink
from sim_vehicle.cli import add_sim_arguments, config_from_args, parse_noise, run_sim, start_sim_subprocess
from link.wire.frames import euler_to_quaternion, quaternion_to_euler
from link.wire.params import decode_param_bytewise as decode_wire
from link.wire.params import encode_param_bytewise as encode_wire
from sim_vehicle.mavlink_server import SimServer, SimServerConfig
from sim_vehicle.param_table import ParamType
from sim_vehicle.personality.common import FlightMode, LandedState

NAN = math.nan
HOLD = 50593792
OFFBOARD = 393216
R = mavlink  # MAV_RESULT_*


class Client:
    """A GCS-side endpoint that records everything it receives."""

    def __init__(self, port: int, sysid: int = 245, compid: int = 190, signing=None):
        self.ep = MavEndpoint(f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=compid,
                              signing=signing)
        self.ep.open()
        self.msgs: list = []
        self.ep.attach(asyncio.get_running_loop(), self.msgs.extend)
        self.mav = self.ep.mav

    def send(self, msg):
        assert self.ep.send(msg)

    def of(self, mtype):
        return [m for m in self.msgs if m.get_type() == mtype]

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

    async def command(self, cmd, *params, target=(1, 1), timeout=2.0):
        p = list(params) + [NAN] * (7 - len(params))
        mark = len(self.msgs)
        self.send(self.mav.command_long_encode(target[0], target[1], cmd, 0, *p))
        return await self.wait_for("COMMAND_ACK", lambda m: m.command == cmd, timeout, start=mark)

    def setpoint(self, thrust, roll=0.0, pitch=0.0, yaw=0.0, type_mask=7, yaw_rate=0.0, target=(1, 1)):
        q = euler_to_quaternion(roll, pitch, yaw)
        self.send(self.mav.set_attitude_target_encode(0, target[0], target[1], type_mask, q, 0.0, 0.0,
                                                      yaw_rate, thrust))

    def close(self):
        self.ep.close()


async def make(clock=False, **cfg):
    """A started server on an ephemeral udpin port plus a client that has said hello."""
    cfg.setdefault("mavlink_url", "udpin:127.0.0.1:0")
    # protocol mechanics on the lenient model (streams at the control rate, the emulator's own yaw
    # convention); the autopilots' strict structure has its own tests (test_px4_attitude,
    # test_px4_streams, test_sitl_fixtures) and is the default everywhere else
    cfg.setdefault("strict_attitude", False)
    cfg.setdefault("strict_streams", False)
    server = SimServer(SimServerConfig(**cfg), on_event=None)
    events = []
    server.on_event = events.append
    await server.start(clock=clock)
    port = server.local_addresses[0][1]
    client = Client(port)
    client.send(client.mav.heartbeat_encode(6, 8, 0, 0, 0))  # teaches udpin our address
    await asyncio.sleep(0.02)
    server.events = events
    return server, client


async def teardown(server, client):
    client.close()
    await server.stop()


async def ticks(server, n):
    """Manual clock, in small batches so the client drains its socket (no loopback drops)."""
    for k in range(n):
        server.tick()
        if k % 20 == 19:
            await asyncio.sleep(0)


async def stream_and_tick(server, client, n, thrust, **kw):
    """Manual clock: one setpoint, then one tick, n times (setpoint handling is asynchronous)."""
    for _ in range(n):
        mark = server.counters["setpoints"]
        client.setpoint(thrust, **kw)
        for _ in range(200):
            if server.counters["setpoints"] > mark:
                break
            await asyncio.sleep(0.001)
        server.tick()


# ---- pure helpers ------------------------------------------------------------------------------

def test_quaternion_conversions_match_mavsdk():
    q = euler_to_quaternion(math.radians(5), math.radians(-3), math.radians(90))
    assert q == pytest.approx((0.7054, 0.0493, 0.0123, 0.7070), abs=2e-4)  # MAVSDK observation
    for angles in ((0.1, -0.2, 3.0), (-0.5, 0.4, -2.0), (0.0, 0.0, 0.0)):
        assert quaternion_to_euler(*euler_to_quaternion(*angles)) == pytest.approx(angles, abs=1e-12)


def test_param_wire_encoding_is_bytewise_for_int32():
    f = encode_wire(4001, ParamType.INT32)
    assert struct.pack("<f", f) == struct.pack("<i", 4001)
    assert decode_wire(f, ParamType.INT32) == 4001
    assert decode_wire(encode_wire(-7, ParamType.INT32), 6) == -7
    assert decode_wire(0.25, ParamType.REAL32) == 0.25


def test_server_config_validation():
    with pytest.raises(ValueError):
        SimServerConfig(speed=0.0)
    with pytest.raises(ValueError):
        SimServerConfig(payload_kg=0.5)
    with pytest.raises(ValueError):
        SimServerConfig(stream_rates_hz={9999: 1.0})
    with pytest.raises(ValueError):
        SimServerConfig(duration_s=math.nan)


# ---- heartbeat and commands ------------------------------------------------------------------

async def test_heartbeat_is_px4_quadrotor_with_mode_packing_and_armed_bit():
    server, client = await make()
    try:
        hb = await client.wait_for("HEARTBEAT", lambda m: m.get_srcSystem() == 1)
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
        assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        assert hb.base_mode & 1 and not hb.base_mode & 128
        assert hb.custom_mode == HOLD
        ack = await client.command(400, 1.0, target=(1, 0))  # MAVProxy-style target component 0
        assert ack.result == R.MAV_RESULT_ACCEPTED
        assert (ack.target_system, ack.target_component) == (245, 190)  # addressed to the sender
        assert (ack.get_srcSystem(), ack.get_srcComponent()) == (1, 1)
        hb = await client.wait_for("HEARTBEAT", lambda m: m.base_mode & 128)
        assert server.vehicle.armed
        text = await client.wait_for("STATUSTEXT", lambda m: "Armed" in m.text)
        assert text.severity == mavlink.MAV_SEVERITY_INFO
        ack = await client.command(400, 0.0)
        assert ack.result == R.MAV_RESULT_ACCEPTED and not server.commander.armed and not server.vehicle.armed
        for bad in (NAN, 0.5, 2.0):
            assert (await client.command(400, bad)).result == R.MAV_RESULT_DENIED
        assert not server.commander.armed
    finally:
        await teardown(server, client)


async def test_commands_for_other_targets_are_ignored_and_unknown_ones_unsupported():
    server, client = await make()
    try:
        with pytest.raises(AssertionError):
            await client.command(400, 1.0, target=(2, 1), timeout=0.3)
        with pytest.raises(AssertionError):
            await client.command(400, 1.0, target=(1, 5), timeout=0.3)
        assert not server.commander.armed
        assert (await client.command(400, 1.0, target=(0, 0))).result == R.MAV_RESULT_ACCEPTED
        assert (await client.command(246, 1.0)).result == R.MAV_RESULT_DENIED  # reboot while armed
        await client.command(400, 0.0)
        assert (await client.command(246, 1.0)).result == R.MAV_RESULT_UNSUPPORTED
        assert (await client.command(31000)).result == R.MAV_RESULT_UNSUPPORTED
    finally:
        await teardown(server, client)


async def test_do_set_mode_offboard_needs_a_setpoint_stream():
    server, client = await make(lockstep=True)
    try:
        ack = await client.command(176, 1.0, 6.0, 0.0)
        assert ack.result == R.MAV_RESULT_TEMPORARILY_REJECTED
        assert server.commander.mode is FlightMode.HOLD
        await client.wait_for("STATUSTEXT", lambda m: "Offboard" in m.text)
        for _ in range(10):  # lockstep: each setpoint is also one 5 ms period
            client.setpoint(0.0)
        await client.wait_for("LOCAL_POSITION_NED", lambda m: m.time_boot_ms >= 50)
        mark = len(client.msgs)
        ack = await client.command(176, 129.0, 6.0, 0.0)  # armed bit in param1 is ignored
        assert ack.result == R.MAV_RESULT_ACCEPTED and server.commander.mode is FlightMode.OFFBOARD
        hb = await client.wait_for("HEARTBEAT", start=mark)  # the first heartbeat after the ACK
        assert hb.custom_mode == OFFBOARD
        ack = await client.command(176, 1.0, 4.0, 3.0)  # MAVSDK's Offboard.stop(): Hold
        assert ack.result == R.MAV_RESULT_ACCEPTED and server.commander.mode is FlightMode.HOLD
        for bad in ((1.0, 1.0, 0.0), (1.0, NAN, 0.0)):  # MANUAL, NaN
            assert (await client.command(176, *bad)).result == R.MAV_RESULT_DENIED
        # AUTO.MISSION without a mission uploaded (tests/test_mission_flight.py flies one), POSCTL
        # without MANUAL_CONTROL sticks (tests/test_manual_control.py)
        for later in ((1.0, 4.0, 4.0), (1.0, 3.0, 0.0)):
            assert (await client.command(176, *later)).result == R.MAV_RESULT_TEMPORARILY_REJECTED
    finally:
        await teardown(server, client)


async def test_request_message_autopilot_version_home_and_denied():
    server, client = await make()
    try:
        mark = len(client.msgs)
        ack = await client.command(512, 148.0)
        assert ack.result == R.MAV_RESULT_ACCEPTED
        ver = await client.wait_for("AUTOPILOT_VERSION", start=mark)
        assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        ack = await client.command(512, 242.0)
        assert ack.result == R.MAV_RESULT_ACCEPTED
        home = await client.wait_for("HOME_POSITION", start=mark)
        assert home.latitude == round(47.397742e7)
        assert (await client.command(410)).result == R.MAV_RESULT_ACCEPTED  # MAVProxy's GET_HOME_POSITION
        assert (await client.command(512, 9999.0)).result == R.MAV_RESULT_DENIED
        assert (await client.command(512, NAN)).result == R.MAV_RESULT_DENIED
    finally:
        await teardown(server, client)


async def test_set_message_interval_per_link():
    server, client = await make()
    try:
        def count(mtype, since):
            return sum(1 for m in client.msgs[since:] if m.get_type() == mtype)

        async def settle(ms):
            await client.wait_for("LOCAL_POSITION_NED", lambda m: m.time_boot_ms == ms, start=mark)
            await asyncio.sleep(0.05)  # the lower-rate messages of that period follow LOCAL_POSITION_NED

        mark = len(client.msgs)
        await ticks(server, 80)
        await settle(400)
        assert count("ATTITUDE", mark) == 80 and count("EXTENDED_SYS_STATE", mark) == 2  # 200 Hz, 5 Hz
        assert (await client.command(511, 30.0, -1.0)).result == R.MAV_RESULT_ACCEPTED  # off
        assert (await client.command(511, 245.0, 1e6)).result == R.MAV_RESULT_ACCEPTED  # 1 Hz
        mark = len(client.msgs)
        await ticks(server, 200)
        await settle(1400)
        assert count("ATTITUDE", mark) == 0 and count("ATTITUDE_QUATERNION", mark) == 200
        assert count("EXTENDED_SYS_STATE", mark) == 1
        assert (await client.command(511, 30.0, 0.0)).result == R.MAV_RESULT_ACCEPTED  # default again
        mark = len(client.msgs)
        await ticks(server, 10)
        await settle(1450)
        assert count("ATTITUDE", mark) == 10
        assert (await client.command(511, 9999.0, 1e6)).result == R.MAV_RESULT_DENIED
        assert (await client.command(511, 30.0, -5.0)).result == R.MAV_RESULT_DENIED
    finally:
        await teardown(server, client)


# ---- parameters ------------------------------------------------------------------------------

async def test_param_list_read_and_set_with_rejections():
    server, client = await make()
    try:
        n = len(server.params)
        client.send(client.mav.param_request_list_encode(1, 1))
        for _ in range(300):
            if len(client.of("PARAM_VALUE")) >= n:
                break
            await asyncio.sleep(0.01)
        values = {m.param_id: m for m in client.of("PARAM_VALUE")}
        assert len(values) == n and {m.param_index for m in values.values()} == set(range(n))
        assert all(m.param_count == n for m in values.values())
        for name in ("SIM_PAYLOAD_G", "SIM_THR_MAX_N", "MPC_THR_HOVER", "COM_OF_LOSS_T", "COM_DISARM_LAND",
                     "MIS_TAKEOFF_ALT", "SIM_NOISE_POS", "SIM_NOISE_ATT", "SIM_WIND_N", "SIM_WIND_E",
                     "SIM_GUST_STD", "SYS_AUTOSTART"):
            assert name in values
        assert values["SIM_THR_MAX_N"].param_value == pytest.approx(server.vehicle.params.max_thrust_n, rel=1e-6)
        assert values["MPC_THR_HOVER"].param_value == pytest.approx(0.069 * 9.81 / 1.3064, rel=1e-4)
        assert decode_wire(values["SYS_AUTOSTART"].param_value, values["SYS_AUTOSTART"].param_type) == 4001

        async def read(name=b"", index=-1):
            mark = len(client.msgs)
            client.send(client.mav.param_request_read_encode(1, 1, name, index))
            return await client.wait_for("PARAM_VALUE", start=mark)

        assert (await read(b"COM_OF_LOSS_T")).param_value == pytest.approx(1.0)
        by_index = await read(index=values["MIS_TAKEOFF_ALT"].param_index)
        assert by_index.param_id == "MIS_TAKEOFF_ALT"

        async def set_param(name, value, ptype=mavlink.MAV_PARAM_TYPE_REAL32):
            mark = len(client.msgs)
            client.send(client.mav.param_set_encode(1, 1, name.encode(), value, ptype))
            return await client.wait_for("PARAM_VALUE", lambda m: m.param_id == name, start=mark), mark

        pv, _ = await set_param("SIM_PAYLOAD_G", 20.0)
        assert pv.param_value == pytest.approx(20.0) and server.vehicle.payload_kg == pytest.approx(0.020)
        pv, mark = await set_param("SIM_PAYLOAD_G", 500.0)
        assert pv.param_value == pytest.approx(20.0) and server.vehicle.payload_kg == pytest.approx(0.020)
        st = await client.wait_for("STATUSTEXT", lambda m: "SIM_PAYLOAD_G" in m.text, start=mark)
        assert "range" in st.text and st.severity == mavlink.MAV_SEVERITY_WARNING
        pv, _ = await set_param("SIM_PAYLOAD_G", NAN)
        assert pv.param_value == pytest.approx(20.0)
        pv, mark = await set_param("SIM_THR_MAX_N", 2.0)
        assert pv.param_value == pytest.approx(server.vehicle.params.max_thrust_n, rel=1e-6)
        await client.wait_for("STATUSTEXT", lambda m: "read-only" in m.text, start=mark)
        pv, _ = await set_param("COM_OF_LOSS_T", 0.5)
        assert server.commander.config.offboard_loss_timeout_s == pytest.approx(0.5)
        # INT32 travels bytewise, both ways.
        pv, _ = await set_param("COM_OBL_RC_ACT", encode_wire(5, ParamType.INT32), mavlink.MAV_PARAM_TYPE_INT32)
        assert pv.param_type == mavlink.MAV_PARAM_TYPE_INT32 and decode_wire(pv.param_value, 6) == 5
        assert server.commander.config.offboard_loss_action == 5
        pv, _ = await set_param("COM_OBL_RC_ACT", encode_wire(2, ParamType.INT32), mavlink.MAV_PARAM_TYPE_INT32)
        assert decode_wire(pv.param_value, 6) == 5 and server.commander.config.offboard_loss_action == 5
        pv, _ = await set_param("SIM_WIND_N", 1.5)
        assert server.vehicle.wind_ned_m_s[0] == pytest.approx(1.5)
        pv, _ = await set_param("SIM_GUST_STD", 0.5)
        assert pv.param_value == pytest.approx(0.5)
        await ticks(server, 200)
        assert server.vehicle.wind_ned_m_s[1] != 0.0  # gusts now blow on every axis
        pv, _ = await set_param("SIM_NOISE_POS", 0.01)
        assert server.vehicle.sensors.noise.pos_std_m == pytest.approx(0.01)
        mark = len(client.msgs)
        client.send(client.mav.param_set_encode(1, 1, b"NO_SUCH_PARAM", 1.0, 9))
        await client.wait_for("STATUSTEXT", lambda m: "NO_SUCH_PARAM" in m.text, start=mark)
    finally:
        await teardown(server, client)


async def test_payload_param_applies_in_flight():
    server, client = await make(lockstep=True)
    try:
        hover = server.hover_thrust_norm
        for _ in range(10):
            client.setpoint(hover)
        await client.wait_for("LOCAL_POSITION_NED", lambda m: m.time_boot_ms >= 50)
        assert (await client.command(176, 1.0, 6.0, 0.0)).result == R.MAV_RESULT_ACCEPTED
        assert (await client.command(400, 1.0)).result == R.MAV_RESULT_ACCEPTED
        for _ in range(100):
            client.setpoint(hover * 1.3)
        await client.wait_for("LOCAL_POSITION_NED", lambda m: m.z < -0.1)
        client.send(client.mav.param_set_encode(1, 1, b"SIM_PAYLOAD_G", 30.0, 9))
        await client.wait_for("PARAM_VALUE", lambda m: m.param_id == "SIM_PAYLOAD_G" and m.param_value == 30.0)
        assert server.vehicle.payload_kg == pytest.approx(0.030) and not server.vehicle.on_ground
        await client.wait_for("STATUSTEXT", lambda m: "Payload" in m.text)
    finally:
        await teardown(server, client)


async def test_mavftp_is_nakked_for_a_quick_fallback():
    server, client = await make()
    try:
        payload = list(struct.pack("<HBBBBBBI", 7, 0, 4, 0, 0, 0, 0, 0)) + [0] * (251 - 12)
        client.send(client.mav.file_transfer_protocol_encode(0, 1, 1, payload))
        m = await client.wait_for("FILE_TRANSFER_PROTOCOL")
        seq, _, opcode, size, req_opcode = struct.unpack("<HBBBB", bytes(m.payload[:6]))
        assert (m.target_system, m.target_component) == (245, 190)
        assert (seq, opcode, size, req_opcode, m.payload[12]) == (8, 129, 1, 4, 10)  # NAK FileNotFound
    finally:
        await teardown(server, client)


# ---- setpoints ---------------------------------------------------------------------------------

async def test_lockstep_advances_exactly_one_period_per_setpoint_and_orders_the_sample():
    server, client = await make(lockstep=True, lockstep_idle_s=30.0)
    try:
        t0 = server.vehicle.t_s
        stamps = []
        for k in range(20):
            mark = len(client.msgs)
            client.setpoint(0.0)
            lpos = await client.wait_for("LOCAL_POSITION_NED", start=mark)
            sample = [m for m in client.msgs[mark:] if m.get_type() in
                      ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED")]
            assert [m.get_type() for m in sample] == ["ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED"]
            assert len({m.time_boot_ms for m in sample}) == 1
            stamps.append(lpos.time_boot_ms)
        assert [b - a for a, b in zip(stamps, stamps[1:])] == [5] * 19
        assert server.vehicle.t_s - t0 == pytest.approx(20 * 0.005, abs=1e-12)
        assert server.counters["setpoints"] == 20
    finally:
        await teardown(server, client)


async def test_nonfinite_and_unusable_setpoints_are_counted_and_never_applied():
    server, client = await make(lockstep=True, lockstep_idle_s=30.0)
    try:
        t0 = server.vehicle.t_s
        client.setpoint(NAN)
        client.send(client.mav.set_attitude_target_encode(0, 1, 1, 7, (NAN, 0, 0, 0), 0, 0, 0, 0.5))
        client.send(client.mav.set_attitude_target_encode(0, 1, 1, 7, (0, 0, 0, 0), 0, 0, 0, 0.5))  # q = 0
        client.send(client.mav.set_attitude_target_encode(0, 1, 1, 3, (1, 0, 0, 0), 0, 0, math.inf, 0.5))
        client.send(client.mav.set_attitude_target_encode(0, 1, 1, 64 | 7, (1, 0, 0, 0), 0, 0, 0, 0.5))
        client.send(client.mav.set_actuator_control_target_encode(0, 0, 1, 1, [NAN, 0, 0, 0.5, 0, 0, 0, 0]))
        client.send(client.mav.set_actuator_control_target_encode(0, 1, 1, 1, [0, 0, 0, 0.5, 0, 0, 0, 0]))
        client.setpoint(0.5, target=(3, 1))
        for _ in range(200):
            if server.counters["setpoints_invalid"] >= 7:
                break
            await asyncio.sleep(0.002)
        assert server.counters["setpoints_invalid"] == 7
        assert server.counters["setpoints_not_for_us"] == 1
        assert server.counters["setpoints"] == 0 and server.vehicle.t_s == t0  # no lockstep tick
        assert server.commander.last_setpoint_t_s == -math.inf  # no proof of life
    finally:
        await teardown(server, client)


async def _arm_offboard(server, client, n=20):
    await stream_and_tick(server, client, n, 0.0)
    assert (await client.command(176, 1.0, 6.0, 0.0)).result == R.MAV_RESULT_ACCEPTED
    assert (await client.command(400, 1.0)).result == R.MAV_RESULT_ACCEPTED


async def test_type_mask_selects_yaw_angle_or_yaw_rate_and_torque_mode():
    server, client = await make()
    try:
        hover = server.hover_thrust_norm
        await _arm_offboard(server, client)
        await stream_and_tick(server, client, 200, hover * 1.2, type_mask=7)  # climb off the ground
        # MAVSDK set_attitude: mask 7, the onboard loop tracks the yaw angle of q.
        await stream_and_tick(server, client, 300, hover, yaw=0.5, type_mask=7)
        tru = server.vehicle.truth()
        assert tru.yaw_rad == pytest.approx(0.5, abs=0.05) and abs(tru.r_rad_s) < 0.2
        # Our default: mask 3, yaw-rate bit clear: track body_yaw_rate, q's yaw ignored.
        await stream_and_tick(server, client, 200, hover, yaw=-2.0, type_mask=3, yaw_rate=0.6)
        tru = server.vehicle.truth()
        assert tru.r_rad_s == pytest.approx(0.6, abs=0.1)
        assert server.vehicle.mode.value == "attitude"
        # Torque mode (SET_ACTUATOR_CONTROL_TARGET group 0): positive yaw torque spins up yaw rate.
        r0 = server.vehicle.truth().r_rad_s
        for _ in range(40):
            mark = server.counters["setpoints"]
            client.send(client.mav.set_actuator_control_target_encode(0, 0, 1, 1, [0, 0, 0.3, hover, 0, 0, 0, 0]))
            while server.counters["setpoints"] == mark:
                await asyncio.sleep(0.001)
            server.tick()
        assert server.vehicle.mode.value == "torque" and server.vehicle.truth().r_rad_s > r0 + 0.5
    finally:
        await teardown(server, client)


async def test_setpoints_are_not_applied_outside_offboard():
    server, client = await make()
    try:
        await stream_and_tick(server, client, 20, 0.0)
        assert (await client.command(400, 1.0)).result == R.MAV_RESULT_ACCEPTED  # armed in HOLD
        await stream_and_tick(server, client, 100, 0.9)
        assert server.vehicle.on_ground and server.vehicle.mode.value == "idle"
    finally:
        await teardown(server, client)


@pytest.mark.realtime
async def test_offboard_loss_lands_and_disarms_within_px4_timing():
    # COM_OBL_RC_ACT 4 (Land): this pins LAND's trajectory; the default (0, RTL without RC) is
    # flown in test_rtl.py
    server, client = await make(clock=True, lockstep=True, speed=20.0, offboard_loss_action=4)
    try:
        hover = server.hover_thrust_norm
        await asyncio.sleep(0.05)  # free-running until the first setpoint
        for _ in range(20):
            client.setpoint(0.0)
        await client.wait_for("LOCAL_POSITION_NED", lambda m: m.time_boot_ms >= 100)
        assert (await client.command(176, 1.0, 6.0, 0.0)).result == R.MAV_RESULT_ACCEPTED
        assert (await client.command(400, 1.0)).result == R.MAV_RESULT_ACCEPTED
        mark = len(client.msgs)
        for _ in range(150):  # 0.75 s climbing, then 0.5 s at hover
            client.setpoint(hover * 1.25)
        for _ in range(100):
            client.setpoint(hover)
        await client.wait_for("EXTENDED_SYS_STATE", lambda m: m.landed_state == LandedState.IN_AIR, start=mark)
        await asyncio.sleep(0.05)
        t_last = server.commander.last_setpoint_t_s
        assert server.vehicle.truth().h_m > 0.3
        # Setpoints stop: after lockstep_idle_s of wall time the server free-runs (at 20x here).
        for _ in range(400):
            if not server.commander.armed:
                break
            await asyncio.sleep(0.01)
        ev = {e.text: e.t_s for e in server.events}
        t_fs = ev["Failsafe: offboard lost, landing"]
        assert 1.0 - 1e-9 < t_fs - t_last <= 1.0 + 0.005 + 1e-9
        assert "Landing detected" in ev and "Auto-disarmed after landing" in ev
        assert ev["Auto-disarmed after landing"] - ev["Landing detected"] == pytest.approx(2.0, abs=0.006)
        assert not server.vehicle.crashed and server.vehicle.on_ground and not server.commander.armed
        ms_fs = round(t_fs * 1000)
        lpos = client.of("LOCAL_POSITION_NED")
        v_fs = -next(m.vz for m in lpos if m.time_boot_ms == ms_fs)
        h_peak = max(-m.z for m in lpos if m.time_boot_ms >= ms_fs)
        # LAND starts from the vehicle's upward velocity (PX4 FlightTaskAuto): it stops at 1 m/s^2
        # (after at most 0.5 s of jerk-limited transition), then MPC_LAND_SPEED 0.5 m/s + detector
        assert ev["Landing detected"] - t_fs < max(v_fs, 0.0) / 1.0 + 0.5 + h_peak / 0.5 + 3.0
        st = await client.wait_for("STATUSTEXT", lambda m: "Failsafe" in m.text)
        assert st.severity == mavlink.MAV_SEVERITY_CRITICAL
    finally:
        await teardown(server, client)


async def test_takeoff_hold_land_commands_fly_the_onboard_autopilot():
    server, client = await make()
    try:
        assert (await client.command(22, NAN, NAN, NAN, NAN, NAN, NAN, NAN)).result == R.MAV_RESULT_ACCEPTED
        assert server.commander.mode is FlightMode.TAKEOFF
        assert (await client.command(400, 1.0)).result == R.MAV_RESULT_ACCEPTED
        await ticks(server, 200 * 4)
        assert server.commander.mode is FlightMode.HOLD
        assert server.vehicle.truth().h_m == pytest.approx(1.0, abs=0.05)
        await ticks(server, 200 * 2)
        tru = server.vehicle.truth()
        assert tru.h_m == pytest.approx(1.0, abs=0.03) and math.hypot(tru.x_m, tru.y_m) < 0.05
        assert (await client.command(21)).result == R.MAV_RESULT_ACCEPTED
        await ticks(server, 200 * 8)
        assert not server.commander.armed and not server.vehicle.crashed and server.vehicle.on_ground
        texts = [e.text for e in server.events]
        assert "Takeoff complete, holding" in texts and "Auto-disarmed after landing" in texts
    finally:
        await teardown(server, client)


async def test_two_links_have_their_own_streams_and_share_events():
    server = SimServer(SimServerConfig(mavlink_url="udpin:127.0.0.1:0", gcs_url="udpin:127.0.0.1:0",
                                       strict_streams=False))
    await server.start(clock=False)
    a = Client(server.local_addresses[0][1])
    b = Client(server.local_addresses[1][1], sysid=255, compid=230)
    try:
        for c in (a, b):
            c.send(c.mav.heartbeat_encode(6, 8, 0, 0, 0))
        await a.wait_for("HEARTBEAT")  # greeted at once on first contact
        await b.wait_for("HEARTBEAT")
        assert (await a.command(511, 30.0, -1.0)).result == R.MAV_RESULT_ACCEPTED
        mark_a, mark_b = len(a.msgs), len(b.msgs)
        await ticks(server, 10)
        await a.wait_for("LOCAL_POSITION_NED", lambda m: m.time_boot_ms == 50, start=mark_a)
        await b.wait_for("ATTITUDE", start=mark_b)
        await asyncio.sleep(0.05)
        assert not [m for m in a.msgs[mark_a:] if m.get_type() == "ATTITUDE"]
        # the GCS link at PX4's NORMAL rates (ATTITUDE 15 Hz), also on the lenient model
        assert len([m for m in b.msgs[mark_b:] if m.get_type() == "ATTITUDE"]) == 1
        assert len([m for m in a.msgs[mark_a:] if m.get_type() == "ATTITUDE_QUATERNION"]) == 10
        mark_a = len(a.msgs)
        ack = await b.command(400, 1.0)
        assert ack.result == R.MAV_RESULT_ACCEPTED and (ack.target_system, ack.target_component) == (255, 230)
        await a.wait_for("STATUSTEXT", lambda m: "Armed" in m.text, start=mark_a)  # events on every link
        await asyncio.sleep(0.05)
        assert not [m for m in a.msgs[mark_a:] if m.get_type() == "COMMAND_ACK"]  # the ACK went to b only
    finally:
        a.close()
        b.close()
        await server.stop()


async def test_signing_rejects_unsigned_commands_and_signs_replies():
    key = bytes(range(32))
    server = SimServer(SimServerConfig(mavlink_url="udpin:127.0.0.1:0", signing=SigningConfig(key)))
    await server.start(clock=False)
    port = server.local_addresses[0][1]
    plain = Client(port)
    signed = Client(port, sysid=246, signing=SigningConfig(key, link_id=1))
    try:
        plain.send(plain.mav.heartbeat_encode(6, 8, 0, 0, 0))
        with pytest.raises(AssertionError):
            await plain.command(400, 1.0, timeout=0.3)
        assert not server.commander.armed
        assert server.links[0].ep.stats.unsigned_rejected >= 2
        signed.send(signed.mav.heartbeat_encode(6, 8, 0, 0, 0))
        ack = await signed.command(400, 1.0)
        assert ack.result == R.MAV_RESULT_ACCEPTED and ack.get_signed() and server.commander.armed
    finally:
        plain.close()
        signed.close()
        await server.stop()


# ---- lifecycle and CLI ------------------------------------------------------------------------

@pytest.mark.realtime
async def test_duration_stops_the_server_and_realtime_clock_runs():
    server = SimServer(SimServerConfig(mavlink_url="udpin:127.0.0.1:0", speed=50.0, duration_s=0.5))
    await server.start()
    await asyncio.wait_for(server.wait(), 5.0)
    await server.stop()
    assert server.vehicle.t_s == pytest.approx(0.5, abs=0.006) and not server.running


def test_cli_flags_and_usage_errors(capsys):
    import argparse

    p = argparse.ArgumentParser()
    add_sim_arguments(p)
    args = p.parse_args(["--mavlink", "udpin:127.0.0.1:0", "--payload-g", "20", "--wind", "1,2",
                         "--noise", "1", "--speed", "5", "--lockstep", "--rate", "100", "--seed", "3"])
    cfg = config_from_args(args)
    assert cfg.payload_kg == pytest.approx(0.02) and cfg.sim.wind.mean_ned_m_s == (1.0, 2.0, 0.0)
    assert cfg.sim.noise.pos_std_m == pytest.approx(0.003) and cfg.lockstep and cfg.speed == 5.0
    assert cfg.sim.control_rate_hz == 100 and cfg.sim.seed == 3
    assert parse_noise("0.1,0.2,0.3,0.4") == (0.1, 0.2, 0.3, 0.4)
    for bad in (["--speed", "0"], ["--rate", "300"], ["--wind", "1"], ["--noise", "1,2"], ["--payload-g", "-1"]):
        with pytest.raises(SystemExit) as exc:
            p.parse_args(bad)
        assert exc.value.code == 2
    assert run_sim(p.parse_args(["--payload-g", "100"])) == 2
    assert run_sim(p.parse_args(["--mavlink", "bogus:1"])) == 2
    assert "error" in capsys.readouterr().err


@pytest.mark.realtime
def test_subprocess_starts_and_stops_cleanly_on_sigterm():
    import subprocess
    import time

    proc = start_sim_subprocess(["--mavlink", "udpin:127.0.0.1:0"], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()  # the banner: the server is up
        assert "fxt sim: vehicle 1/1" in line, line + proc.stderr.read()
        time.sleep(0.2)
        proc.terminate()
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "stopped at" in out


async def test_a_second_setpoint_source_is_refused_while_offboard():
    """One controller per vehicle (issue 11): in OFFBOARD the first source in control flies; another
    (sysid, compid) is rejected with one STATUSTEXT, never applied, never proof of life."""
    server, client = await make()
    other = Client(server.local_addresses[0][1], sysid=246, compid=191)
    other.send(other.mav.heartbeat_encode(6, 8, 0, 0, 0))
    try:
        await stream_and_tick(server, client, 20, 0.0)
        await stream_and_tick(server, other, 5, 0.0)  # outside OFFBOARD any source is proof of life
        assert (await client.command(400, 1.0)).result == R.MAV_RESULT_ACCEPTED
        assert (await client.command(176, 1.0, 6.0, 0.0)).result == R.MAV_RESULT_ACCEPTED
        await stream_and_tick(server, client, 10, 0.3)
        assert server.personality.setpoint.thrust == pytest.approx(0.3)
        for _ in range(5):
            other.setpoint(0.9)
        text = await client.wait_for("STATUSTEXT", lambda m: "second setpoint source" in m.text)
        assert text.text == "Offboard: second setpoint source 246/191 ignored"
        await asyncio.sleep(0.05)
        assert server.counters["setpoints_second_source"] == 5
        assert server.personality.setpoint.thrust == pytest.approx(0.3)  # never applied
        assert not [a for a in other.of("COMMAND_ACK") if a.target_system == 246]  # setpoints get no ACK
        assert sum("second setpoint source" in m.text for m in client.of("STATUSTEXT")) == 1  # once
        await stream_and_tick(server, client, 3, 0.35)
        assert server.personality.setpoint.thrust == pytest.approx(0.35)  # the controller still flies
    finally:
        other.close()
        await teardown(server, client)


def test_vehicle_preset_flag_selects_the_airframe():
    parser = __import__("argparse").ArgumentParser()
    add_sim_arguments(parser)
    cfg = config_from_args(parser.parse_args(["--vehicle", "px4-sih"]))
    assert cfg.vehicle.mass_kg == 1.0 and cfg.vehicle.rotor_max_thrust_n == 5.0
    assert cfg.vehicle.angular_drag_nm_per_rad_s == 0.025
    assert config_from_args(parser.parse_args([])).vehicle.mass_kg == pytest.approx(0.069)
    with pytest.raises(SystemExit):
        parser.parse_args(["--vehicle", "x500"])
    with pytest.raises(ValueError, match="vehicle must be one of"):
        __import__("sim_vehicle.params", fromlist=["VehicleParams"]).VehicleParams.preset("x500")

"""VehicleSession against a small scripted PX4-like fake vehicle on loopback UDP.

The fake vehicle is a MavEndpoint (udpin on an ephemeral port, sysid 1 / compid 1) attached to the
same event loop; each test scripts what it answers. Timeouts are short so the file runs in seconds.
"""

from __future__ import annotations

import asyncio
import math
import struct
import time

import pytest

from link.wire.modes import px4_custom_mode
from link.session import (
    RESULT_TIMEOUT,
    ParamRejected,
    ParamTimeout,
    SampleTimeout,
    VehicleSession,
    VehicleTimeout,
)
from link.transport import MavEndpoint, mavlink
from link.wire.params import decode_param_bytewise as decode_param_value
from link.wire.params import encode_param_bytewise as encode_param_value

INT32 = mavlink.MAV_PARAM_TYPE_INT32
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32


class FakeVehicle:
    """PX4-like responder: HEARTBEAT, COMMAND_ACK, PARAM_* and scripted telemetry."""

    def __init__(self, sysid: int = 1, compid: int = 1) -> None:
        self.ep = MavEndpoint("udpin:127.0.0.1:0", source_system=sysid, source_component=compid)
        self.base_mode = 1  # custom mode enabled, disarmed
        self.custom_mode = px4_custom_mode(4, 3)  # HOLD
        self.autopilot = mavlink.MAV_AUTOPILOT_PX4
        self.received: list = []
        self.commands: list = []  # COMMAND_LONG messages, in order
        self.ignore: dict[int, int] = {}  # command -> how many sends to ignore before answering
        self.results: dict[int, list[int]] = {}  # command -> results to answer, in order (last repeats)
        self.ack_target: tuple[int, int] | None = None  # override ACK target (sys, comp)
        self.params: dict[str, tuple[float, int]] = {"MPC_THR_HOVER": (0.5, REAL32), "COM_OBL_RC_ACT": (4, INT32)}
        self.reject: dict[str, str | None] = {}  # param -> STATUSTEXT explaining the refusal (or None)
        self.param_sets: list = []
        self.drop_param_reads = 0
        self._hb_task: asyncio.Task | None = None

    @property
    def url(self) -> str:
        host, port = self.ep.local_address
        return f"udpout:{host}:{port}"

    async def __aenter__(self) -> "FakeVehicle":
        self.ep.open()
        self.ep.attach(asyncio.get_running_loop(), self._on_messages)
        return self

    async def __aexit__(self, *exc) -> None:
        self.stop_heartbeats()
        self.ep.detach()
        self.ep.close()

    # -- sending
    def heartbeat(self) -> None:
        self.ep.send(self.ep.mav.heartbeat_encode(2, self.autopilot, self.base_mode, self.custom_mode, 4))

    def start_heartbeats(self, period_s: float = 0.05) -> None:
        async def beat():
            while True:
                self.heartbeat()
                await asyncio.sleep(period_s)

        self.stop_heartbeats()
        self._hb_task = asyncio.get_running_loop().create_task(beat())

    def stop_heartbeats(self) -> None:
        if self._hb_task is not None:
            self._hb_task.cancel()
            self._hb_task = None

    def send_sample(self, tbm: int, *, att_tbm: int | None = None, roll=0.01, pitch=-0.02, yaw=0.3,
                    p=0.1, q=0.2, r=0.3, x=1.0, y=2.0, z=-1.5, vx=0.1, vy=0.2, vz=-0.3) -> None:
        mav = self.ep.mav
        t_att = tbm if att_tbm is None else att_tbm
        self.ep.send(mav.attitude_encode(t_att, roll, pitch, yaw, p, q, r))
        cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
        self.ep.send(mav.attitude_quaternion_encode(t_att, cy, 0.0, 0.0, sy, p, q, r))
        self.ep.send(mav.local_position_ned_encode(tbm, x, y, z, vx, vy, vz))

    def _param_value(self, name: str) -> None:
        value, ptype = self.params[name]
        names = sorted(self.params)
        wire = encode_param_value(value, ptype)
        self.ep.send(self.ep.mav.param_value_encode(name.encode(), wire, ptype, len(names), names.index(name)))

    # -- receiving
    def _on_messages(self, msgs: list) -> None:
        for m in msgs:
            self.received.append(m)
            t = m.get_type()
            if t == "COMMAND_LONG":
                self._on_command(m)
            elif t == "PARAM_REQUEST_READ":
                if self.drop_param_reads > 0:
                    self.drop_param_reads -= 1
                    continue
                name = m.param_id
                if m.param_index >= 0:
                    name = sorted(self.params)[m.param_index]
                if name in self.params:
                    self._param_value(name)
            elif t == "PARAM_REQUEST_LIST":
                for name in sorted(self.params):
                    self._param_value(name)
            elif t == "PARAM_SET":
                self.param_sets.append(m)
                name = m.param_id
                if name not in self.params:
                    continue
                if name in self.reject:
                    if self.reject[name]:
                        self.ep.send(self.ep.mav.statustext_encode(4, self.reject[name].encode()))
                else:
                    self.params[name] = (decode_param_value(m.param_value, m.param_type), m.param_type)
                self._param_value(name)

    def _on_command(self, m) -> None:
        self.commands.append(m)
        cmd = m.command
        if self.ignore.get(cmd, 0) > 0:
            self.ignore[cmd] -= 1
            return
        results = self.results.get(cmd, [0])
        result = results.pop(0) if len(results) > 1 else results[0]
        ts, tc = self.ack_target or (m.get_srcSystem(), m.get_srcComponent())
        self.ep.send(self.ep.mav.command_ack_encode(cmd, result, 0, 0, ts, tc))
        if cmd == 400 and result == 0:
            self.base_mode = (self.base_mode | 128) if m.param1 == 1 else (self.base_mode & ~128)
        if cmd == 176 and result == 0:
            self.custom_mode = px4_custom_mode(int(m.param2), int(m.param3))


async def until(cond, timeout_s: float = 2.0, step_s: float = 0.005) -> None:
    """Wait (event-loop time, bounded) until cond() is true."""
    async def poll():
        while not cond():
            await asyncio.sleep(step_s)

    await asyncio.wait_for(poll(), timeout_s)


async def connected_pair(**session_kw):
    """A started fake vehicle and a session that has seen its HEARTBEAT."""
    fv = FakeVehicle()
    await fv.__aenter__()
    s = VehicleSession(fv.url, **session_kw)
    await s.start()
    await until(lambda: fv.ep.peers)  # the vehicle learnt our address from our first HEARTBEAT
    fv.heartbeat()
    await s.wait_vehicle(2.0)
    return fv, s


@pytest.fixture
async def pair():
    fv, s = await connected_pair()
    try:
        yield fv, s
    finally:
        await s.close()
        await fv.__aexit__()


# --------------------------------------------------------------------------------------- discovery / state

async def test_wait_vehicle_decodes_heartbeat_state(pair):
    fv, s = pair
    st = s.state
    assert s.target_system == 1 and st.connected
    assert st.autopilot == 12 and st.vehicle_type == 2
    assert st.mode_name == "HOLD" and not st.armed
    fv.base_mode = 1 | 128
    fv.custom_mode = 393216
    fv.heartbeat()
    fv.ep.send(fv.ep.mav.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_IN_AIR))
    await until(lambda: s.state.landed_state == "IN_AIR")
    assert s.state.armed and s.state.mode_name == "OFFBOARD"
    fv.custom_mode = px4_custom_mode(4, 6)
    fv.heartbeat()
    await until(lambda: s.state.mode_name == "LAND")
    snap = s.state.copy()
    fv.base_mode = 1
    fv.heartbeat()
    await until(lambda: not s.state.armed)
    assert snap.armed  # copies are independent snapshots


async def test_wait_vehicle_timeout_names_the_url():
    s = VehicleSession("udpin:127.0.0.1:0")
    async with s:
        with pytest.raises(VehicleTimeout, match="udpin:127.0.0.1:0"):
            await s.wait_vehicle(0.1)


async def test_only_an_autopilot_component_is_taken_as_the_vehicle():
    async with FakeVehicle(sysid=7, compid=100) as camera:
        s = VehicleSession(camera.url)
        async with s:
            await until(lambda: camera.ep.peers)
            camera.heartbeat()  # compid 100: not an autopilot
            with pytest.raises(VehicleTimeout):
                await s.wait_vehicle(0.1)
            assert s.target_system is None


@pytest.mark.realtime
async def test_link_loss_and_restore_detected():
    fv, s = await connected_pair(link_timeout_s=0.3)
    try:
        fv.start_heartbeats(0.03)
        await asyncio.sleep(0.1)
        assert s.state.connected and not s.link_lost.is_set()
        fv.stop_heartbeats()
        await asyncio.wait_for(s.link_lost.wait(), 2.0)
        assert not s.state.connected and "link lost" in s.state.last_flag_text
        assert s.state.heartbeat_age_s(time.monotonic()) > 0.3
        fv.start_heartbeats(0.03)
        await asyncio.wait_for(s.link_restored.wait(), 2.0)
        assert s.state.connected and not s.link_lost.is_set()
    finally:
        await s.close()
        await fv.__aexit__()


# --------------------------------------------------------------------------------------- commands

async def test_arm_accepted_and_state_follows(pair):
    fv, s = pair
    res = await s.arm()
    assert res.accepted and res.result_name == "ACCEPTED" and res.attempts == 1
    fv.heartbeat()
    await until(lambda: s.state.armed)
    assert fv.commands[-1].command == 400 and fv.commands[-1].param1 == 1


@pytest.mark.realtime
async def test_command_retried_when_first_send_ignored(pair):
    fv, s = pair
    fv.ignore[176] = 2
    res = await s.set_mode_px4(6)
    assert res.accepted and res.attempts == 3
    sent = [c for c in fv.commands if c.command == 176]
    assert [c.confirmation for c in sent] == [0, 1, 2]  # confirmation increments on resend
    assert (sent[0].param2, sent[0].param3) == (6, 0)


async def test_command_timeout_after_bounded_retries(pair):
    fv, s = pair
    fv.ignore[400] = 100
    res = await s.command_long(400, (1.0,), timeout_s=0.03, retries=2)
    assert not res.accepted and res.result == RESULT_TIMEOUT and res.result_name == "TIMEOUT"
    assert res.attempts == 3 and len([c for c in fv.commands if c.command == 400]) == 3


async def test_denied_and_temporarily_rejected_mapping(pair):
    fv, s = pair
    fv.results[176] = [mavlink.MAV_RESULT_TEMPORARILY_REJECTED]
    res = await s.start_offboard()
    assert not res.accepted and res.result == 1 and res.result_name == "TEMPORARILY_REJECTED"
    fv.results[400] = [mavlink.MAV_RESULT_DENIED]
    res = await s.arm()
    assert not res.accepted and res.result_name == "DENIED" and res.attempts == 1


async def test_in_progress_extends_the_wait_without_resending(pair):
    fv, s = pair
    fv.results[22] = [mavlink.MAV_RESULT_IN_PROGRESS, mavlink.MAV_RESULT_IN_PROGRESS]
    # IN_PROGRESS then nothing: the wait is extended, no resend, final TIMEOUT.
    res = await s.command_long(22, timeout_s=0.03, retries=3, in_progress_timeout_s=0.1)
    assert res.result_name == "TIMEOUT" and len([c for c in fv.commands if c.command == 22]) == 1


async def test_ack_for_another_command_or_gcs_is_ignored(pair):
    fv, s = pair
    fv.ack_target = (99, 1)  # ACK addressed to some other GCS
    res = await s.command_long(400, (1.0,), timeout_s=0.03, retries=1)
    assert res.result_name == "TIMEOUT"


# --------------------------------------------------------------------------------------- parameters

async def test_param_get_decodes_bytewise_int(pair):
    fv, s = pair
    assert await s.param_get("MPC_THR_HOVER", timeout_s=0.2) == pytest.approx(0.5)
    assert await s.param_get("COM_OBL_RC_ACT", timeout_s=0.2) == 4.0
    assert s.state.params["COM_OBL_RC_ACT"] == 4.0


async def test_param_get_retries_then_times_out(pair):
    fv, s = pair
    fv.drop_param_reads = 1
    assert await s.param_get("MPC_THR_HOVER", timeout_s=0.05, retries=2) == pytest.approx(0.5)
    with pytest.raises(ParamTimeout, match="NO_SUCH"):
        await s.param_get("NO_SUCH", timeout_s=0.03, retries=1)


async def test_param_set_confirmed_by_echo(pair):
    fv, s = pair
    got = await s.param_set("MPC_THR_HOVER", 0.45, timeout_s=0.2)
    assert got == pytest.approx(0.45, rel=1e-6)
    assert fv.params["MPC_THR_HOVER"][0] == pytest.approx(0.45, rel=1e-6)
    # An INT32 is written with the type learnt from the read, bytewise.
    assert await s.param_set("COM_OBL_RC_ACT", 5, timeout_s=0.2) == 5.0
    m = fv.param_sets[-1]
    assert m.param_type == INT32 and struct.pack("<f", m.param_value) == struct.pack("<i", 5)


async def test_param_set_rejected_when_vehicle_echoes_old_value(pair):
    fv, s = pair
    fv.reject["MPC_THR_HOVER"] = "MPC_THR_HOVER: value out of range"
    with pytest.raises(ParamRejected) as ei:
        await s.param_set("MPC_THR_HOVER", 0.95, timeout_s=0.2)
    e = ei.value
    assert e.name == "MPC_THR_HOVER" and e.asked == 0.95 and e.got == pytest.approx(0.5)
    assert e.reason_statustext == "MPC_THR_HOVER: value out of range"
    assert s.param_rejections == 1


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, "abc", None, True, 1e39])
async def test_param_set_validation_sends_nothing(pair, value):
    fv, s = pair
    before = s.stats.tx_msgs
    with pytest.raises(ValueError):
        await s.param_set("MPC_THR_HOVER", value)
    with pytest.raises(ValueError):
        s.send_param_set_nowait("MPC_THR_HOVER", value)
    await asyncio.sleep(0.02)
    assert fv.param_sets == [] and s.stats.tx_msgs == before


async def test_param_name_validation(pair):
    fv, s = pair
    with pytest.raises(ValueError, match="16"):
        await s.param_set("A_VERY_LONG_PARAM_NAME", 1.0)
    with pytest.raises(ValueError):
        await s.param_get("")
    with pytest.raises(ValueError):  # integer parameter, non-integral value: nothing sent
        await s.param_set("COM_OBL_RC_ACT", 4.5, param_type=INT32)
    assert fv.param_sets == []


async def test_param_set_nowait_flags_a_rejection(pair):
    fv, s = pair
    await s.param_get("MPC_THR_HOVER", timeout_s=0.2)
    fv.reject["MPC_THR_HOVER"] = None
    assert s.send_param_set_nowait("MPC_THR_HOVER", 0.7)
    await until(lambda: s.param_rejections == 1)
    assert "MPC_THR_HOVER" in s.state.last_flag_text


async def test_param_list(pair):
    fv, s = pair
    params = await s.param_list(timeout_s=1.0, idle_s=0.05)
    assert params == {"COM_OBL_RC_ACT": 4.0, "MPC_THR_HOVER": pytest.approx(0.5)}


# --------------------------------------------------------------------------------------- samples

async def test_sample_assembly_and_invalid_samples_discarded(pair):
    fv, s = pair
    got = []
    s.on_sample = got.append
    fv.send_sample(1000)
    smp = await s.next_sample(1.0, after=0)
    assert (smp.time_boot_ms, smp.x, smp.z, smp.vz) == (1000, 1.0, -1.5, pytest.approx(-0.3))
    assert smp.roll == pytest.approx(0.01) and smp.r == pytest.approx(0.3) and smp.rx_monotonic > 0
    assert s.state.quaternion[0] == pytest.approx(math.cos(0.15))
    n0 = s.sample_count
    fv.send_sample(1005, roll=math.nan)  # NaN attitude: discarded, counted once
    fv.send_sample(1010, z=math.inf)  # Inf position
    fv.send_sample(1015, vx=500.0)  # out of range velocity
    fv.send_sample(1020, yaw=4.0)  # |angle| > pi
    fv.send_sample(1025)
    await until(lambda: s.sample_count == n0 + 1)
    assert s.latest_sample.time_boot_ms == 1025
    assert s.state.invalid_samples == 4 and "discarded" in s.state.last_flag_text
    assert [g.time_boot_ms for g in got] == [1000, 1025]
    assert s.state.roll == pytest.approx(0.01)  # state keeps the last valid values
    # LOCAL_POSITION_NED without an ATTITUDE of the same period emits nothing.
    fv.send_sample(1100, att_tbm=1000)
    fv.send_sample(1110, att_tbm=1095)  # within 20 ms: paired
    await until(lambda: s.latest_sample.time_boot_ms == 1110)
    assert s.sample_count == n0 + 2


async def test_next_sample_timeout(pair):
    fv, s = pair
    with pytest.raises(SampleTimeout):
        await s.next_sample(0.05)


async def test_subscriber_exception_does_not_kill_the_reader(pair):
    fv, s = pair
    seen = []

    def bad(msg):
        raise RuntimeError("subscriber bug")

    unsub = s.subscribe("ATTITUDE", bad)
    s.subscribe(None, lambda m: seen.append(m.get_type()))
    fv.send_sample(2000)
    await until(lambda: s.latest_sample is not None and s.latest_sample.time_boot_ms == 2000)
    assert s.callback_errors >= 1 and "LOCAL_POSITION_NED" in seen
    unsub()
    fv.send_sample(2005)
    await until(lambda: s.latest_sample.time_boot_ms == 2005)
    assert s.callback_errors == 1


# --------------------------------------------------------------------------------------- setpoints

async def test_attitude_setpoint_encoding_and_refusal(pair):
    fv, s = pair
    assert s.send_attitude_target(math.radians(5), math.radians(-3), math.radians(90), 0.6, None)
    assert s.send_attitude_target(0.0, 0.0, 0.0, 0.5, 0.25, time_boot_ms=1234)
    for bad in [(math.nan, 0, 0, 0.5, None), (0, 0, 0, 1.2, None), (0, 0, 0, -0.1, None),
                (0, math.inf, 0, 0.5, None), (0, 0, 0, 0.5, math.nan), (0, 0, 0, math.nan, 0.0)]:
        assert not s.send_attitude_target(*bad)
    assert s.refused_setpoints == 6
    await until(lambda: len([m for m in fv.received if m.get_type() == "SET_ATTITUDE_TARGET"]) == 2)
    a, b = [m for m in fv.received if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert a.type_mask == 7 and a.thrust == pytest.approx(0.6)
    # Same q as MAVSDK's set_attitude for (5, -3, 90) deg (observed, mavlink-notes part 1).
    assert list(a.q) == pytest.approx([0.7054, 0.0493, 0.0123, 0.7070], abs=1e-4)
    assert (a.target_system, a.target_component) == (1, 1)
    assert b.type_mask == 3 and b.body_yaw_rate == pytest.approx(0.25) and b.time_boot_ms == 1234


async def test_actuator_setpoint_encoding_and_refusal(pair):
    fv, s = pair
    assert s.send_actuator_controls(0.1, -0.2, 0.05, 0.55)
    assert not s.send_actuator_controls(1.5, 0, 0, 0.5)
    assert not s.send_actuator_controls(0, 0, math.nan, 0.5)
    assert not s.send_actuator_controls(0, 0, 0, 1.01)
    assert s.refused_setpoints == 3
    await until(lambda: any(m.get_type() == "SET_ACTUATOR_CONTROL_TARGET" for m in fv.received))
    m = next(m for m in fv.received if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET")
    assert m.group_mlx == 0 and m.controls[:4] == pytest.approx([0.1, -0.2, 0.05, 0.55])


def test_bad_constructor_arguments():
    with pytest.raises(ValueError):
        VehicleSession("udpin:0.0.0.0:14540", source_system=255, source_component=190)
    with pytest.raises(ValueError):
        VehicleSession("nonsense://x")
    with pytest.raises(ValueError):
        VehicleSession("udpin:0.0.0.0:14540", link_timeout_s=0)


def test_bytewise_param_roundtrip():
    for ptype, v in [(INT32, -5), (INT32, 123456), (mavlink.MAV_PARAM_TYPE_UINT8, 200),
                     (mavlink.MAV_PARAM_TYPE_INT16, -300), (REAL32, 0.25)]:
        assert decode_param_value(encode_param_value(v, ptype), ptype) == v
    with pytest.raises(ValueError):
        encode_param_value(300, mavlink.MAV_PARAM_TYPE_UINT8)


async def test_lockstep_driver_with_a_vehicle_that_steps_per_setpoint():
    """One state sample per received setpoint (the emulator's lockstep mode): one produce per sample."""
    from link.streamer import LockstepDriver

    fv, s = await connected_pair()
    try:
        tbm = [10_000]

        def on_vehicle(msgs):
            for m in msgs:
                if m.get_type() == "SET_ATTITUDE_TARGET":
                    tbm[0] += 5
                    fv.send_sample(tbm[0], z=-0.001 * (tbm[0] - 10_000))

        fv.ep.detach()
        fv.ep.attach(asyncio.get_running_loop(), on_vehicle)
        ts: list[float] = []

        def produce(t: float) -> bool:
            ts.append(t)
            smp = s.latest_sample
            return s.send_attitude_target(0.0, 0.0, 0.0, min(1.0, 0.5 - smp.z), None)

        fv.send_sample(tbm[0])  # the first sample starts the chain
        drv = LockstepDriver(s, produce, timeout_s=1.0)
        st = await drv.run(duration_s=0.25)
        assert st.failed is None and st.stop_reason == "duration reached"
        assert st.periods == 50 and st.skipped_samples == 0
        assert ts == pytest.approx([0.005 * k for k in range(50)])
    finally:
        await s.close()
        await fv.__aexit__()


# --------------------------------------------------------------------------------------- the bundled emulator

async def test_native_session_flies_the_emulator_in_lockstep():
    """Session + LockstepDriver against sim_vehicle's MAVLink server: arm, OFFBOARD, climb to 0.5 m, land."""
    mavlink_server = pytest.importorskip("sim_vehicle.mavlink_server")
    from link.streamer import LockstepDriver

    async with VehicleSession("udpin:127.0.0.1:0") as s:
        host, port = s.endpoint.local_address
        cfg = mavlink_server.SimServerConfig(mavlink_url=f"udpout:{host}:{port}", lockstep=True)
        async with mavlink_server.SimServer(cfg) as server:
            st = await s.wait_vehicle(5.0)
            assert st.autopilot == 12 and st.mode_name == "HOLD" and not st.armed
            hover = await s.param_get("MPC_THR_HOVER")
            assert 0.1 < hover < 0.9
            with pytest.raises(ParamRejected):
                await s.param_set("SIM_PAYLOAD_G", 1e4)  # beyond the emulator's bound: refused, unchanged
            assert (await s.arm()).accepted
            offboard: list = []
            h_ref = 0.5

            def produce(t: float) -> bool:
                smp = s.latest_sample
                h, vh = -smp.z, -smp.vz
                ref = h_ref * min(1.0, max(0.0, (t - 1.5) / 1.0))
                thrust = min(1.0, max(0.0, hover * (1.0 + 2.0 * (ref - h) - 1.5 * vh)))
                if t >= 1.2 and not offboard:  # PX4 wants ~1 s of setpoints before OFFBOARD
                    offboard.append(asyncio.ensure_future(s.start_offboard()))
                return s.send_attitude_target(0.0, 0.0, 0.0, thrust, 0.0)

            drv = LockstepDriver(s, produce, timeout_s=2.0)
            res = await drv.run(duration_s=5.0)
            assert res.failed is None and res.periods >= 900
            assert (await offboard[0]).accepted
            assert server.commander.mode.name == "OFFBOARD"
            assert -s.latest_sample.z == pytest.approx(h_ref, abs=0.1)
            assert (await s.land()).accepted
            assert s.state.invalid_samples == 0 and s.refused_setpoints == 0



"""VehicleSession speaking an autopilot profile (link.profiles): modes, parameter encoding, telemetry
requests, arming with the pre-arm retry, the flight parameters set and restored, and the setpoint
forms, against the emulator's ArduPilot and PX4 personalities (and a tiny scripted vehicle where a
refusal or the exact frame matters), on loopback UDP."""

from __future__ import annotations

import asyncio
import math

import pytest

from link.profiles import ARDUPILOT, PX4, FlightParam, PrearmPolicy, UnsupportedAutopilot, UnsupportedSetup
from link.session import (
    ArmingRefused,
    AttitudeTarget,
    ParamRejected,
    SavedParam,
    TelemetryDenied,
    TorqueTarget,
    VehicleSession,
)
from link.transport import MavEndpoint, mavlink
from link.wire.modes import CopterMode
from sim_vehicle.mavlink_server import SimServer, SimServerConfig

INT32 = mavlink.MAV_PARAM_TYPE_INT32


async def until(cond, timeout_s: float = 3.0, step_s: float = 0.005) -> None:
    async def poll():
        while not cond():
            await asyncio.sleep(step_s)

    await asyncio.wait_for(poll(), timeout_s)


class Sim:
    """A real-time emulator (fast clock) and a session that has seen its HEARTBEAT."""

    def __init__(self, personality: str = "ardupilot", arming_delay_s: float = 0.0, speed: float = 4.0, **cfg):
        self.server = SimServer(SimServerConfig(mavlink_url="udpin:127.0.0.1:0", personality=personality,
                                                arming_delay_s=arming_delay_s, speed=speed,
                                                heartbeat_period_s=0.1, **cfg))
        self.session: VehicleSession | None = None

    async def __aenter__(self):
        await self.server.start()
        port = self.server.local_addresses[0][1]
        self.session = VehicleSession(f"udpout:127.0.0.1:{port}")
        await self.session.start()
        await self.session.wait_vehicle(3.0)
        return self.server, self.session

    async def __aexit__(self, *exc):
        await self.session.close()
        await self.server.stop()


class Scripted:
    """A vehicle that sends HEARTBEATs, answers every COMMAND_LONG with ``results`` (per command,
    default ACCEPTED) and records what it receives."""

    def __init__(self, autopilot: int = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, vehicle_type: int = 2):
        self.ep = MavEndpoint("udpin:127.0.0.1:0", source_system=1, source_component=1)
        self.autopilot = autopilot
        self.vehicle_type = vehicle_type
        self.results: dict[tuple[int, int], int] = {}  # (command, param1 as int) -> MAV_RESULT
        self.received: list = []

    async def __aenter__(self):
        self.ep.open()
        self.ep.attach(asyncio.get_running_loop(), self._on)
        host, port = self.ep.local_address
        s = self.session = VehicleSession(f"udpout:{host}:{port}")
        await s.start()
        await until(lambda: self.ep.peers)
        self.heartbeat()
        await s.wait_vehicle(2.0)
        return self, s

    async def __aexit__(self, *exc):
        await self.session.close()
        self.ep.detach()
        self.ep.close()

    def heartbeat(self):
        self.ep.send(self.ep.mav.heartbeat_encode(self.vehicle_type, self.autopilot, 0x59, 0, 3))

    def of(self, mtype):
        return [m for m in self.received if m.get_type() == mtype]

    def _on(self, msgs):
        for m in msgs:
            self.received.append(m)
            if m.get_type() == "COMMAND_LONG":
                res = self.results.get((m.command, int(m.param1)), 0)
                self.ep.send(self.ep.mav.command_ack_encode(m.command, res, 0, 0, m.get_srcSystem(),
                                                            m.get_srcComponent()))


# ---- profile choice and modes -----------------------------------------------------------------------

@pytest.mark.realtime
async def test_select_profile_from_heartbeat_sets_modes_and_offboard_mode():
    async with Sim() as (server, s):
        assert s.profile is PX4  # until the app chooses
        profile, reason = s.select_profile()
        assert profile is ARDUPILOT and s.profile is ARDUPILOT
        assert "ArduPilot" in reason and "HEARTBEAT.autopilot = 3" in reason
        assert s.state.mode_name == "STABILIZE"
        with pytest.raises(UnsupportedAutopilot, match="--autopilot px4 does not match"):
            s.select_profile("px4")
        assert s.profile is ARDUPILOT  # a refused choice changes nothing
        with pytest.raises(ValueError, match="unknown ardupilot mode 'OFFBOARD'"):
            await s.set_mode("OFFBOARD")  # nothing sent
        assert (await s.start_offboard()).accepted  # GUIDED, while disarmed
        assert server.commander.mode is CopterMode.GUIDED
        await until(lambda: s.state.mode_name == "GUIDED")
        assert not s.offboard_lost.is_set()
        # Leaving GUIDED is what offboard_lost watches on ArduPilot; our own LAND is not flagged.
        s.state.last_flag_text = ""
        assert (await s.land()).accepted and server.commander.mode is CopterMode.LAND
        await until(s.offboard_lost.is_set)
        assert s.state.mode_name == "LAND" and s.state.last_flag_text == ""
        # A mode change we did not ask for is flagged with the profile's offboard mode name.
        assert (await s.set_mode("guided")).accepted
        await until(lambda: not s.offboard_lost.is_set())
        server.commander.mode = CopterMode.LOITER  # the pilot's switch
        await until(s.offboard_lost.is_set)
        assert "left GUIDED (now LOITER)" in s.state.last_flag_text
        assert (await s.hold()).accepted  # LOITER is ArduPilot's hold


async def test_forced_profile_decodes_modes_of_a_generic_autopilot():
    async with Scripted(autopilot=mavlink.MAV_AUTOPILOT_GENERIC) as (fv, s):
        with pytest.raises(UnsupportedAutopilot, match="not a supported autopilot"):
            s.select_profile()
        profile, reason = s.select_profile("ardupilot")
        assert profile is ARDUPILOT and "forced by --autopilot ardupilot" in reason
        fv.ep.send(fv.ep.mav.heartbeat_encode(2, 0, 0x59, 4, 3))
        await until(lambda: s.state.mode_name == "GUIDED")  # ArduPilot numbering, not PX4 packing
        res = await s.set_mode("GUIDED")
        assert res.accepted
        m = fv.of("COMMAND_LONG")[-1]
        assert (m.command, m.param1, m.param2, m.param3) == (176, 1.0, 4.0, 0.0)


async def test_unsupported_vehicle_type_is_refused():
    async with Scripted(vehicle_type=mavlink.MAV_TYPE_FIXED_WING) as (fv, s):
        with pytest.raises(UnsupportedAutopilot, match="FIXED_WING"):
            s.select_profile()
        assert s.profile is PX4


# ---- parameters -----------------------------------------------------------------------------------

@pytest.mark.realtime
async def test_parameters_use_the_profile_encoding():
    async with Sim() as (server, s):
        # Read as PX4 (bytewise), ArduPilot's C-cast INT8 10 decodes to nonsense ...
        assert await s.param_get("DISARM_DELAY") != 10.0
        # ... and a bytewise 8 lands as 0: the write is refused by the echo check.
        with pytest.raises(ParamRejected):
            await s.param_set("GUID_OPTIONS", 8)
        assert server.params.get("GUID_OPTIONS") == 0
        s.select_profile()
        assert s.state.params["DISARM_DELAY"] == 10.0  # what was read is decoded again
        assert await s.param_set("GUID_OPTIONS", 8) == 8.0
        assert server.params.get("GUID_OPTIONS") == 8 and s.state.params["GUID_OPTIONS"] == 8.0
        assert await s.param_get("LAND_SPEED") == 50.0
        # The non-blocking write (scheduled changes on the control loop) encodes the same way.
        assert s.send_param_set_nowait("GUID_OPTIONS", 9)
        await until(lambda: server.params.get("GUID_OPTIONS") == 9)
        await asyncio.sleep(0.05)
        assert s.param_rejections == 1  # only the PX4-encoded write above


@pytest.mark.realtime
async def test_apply_flight_params_and_restore_the_users_values():
    async with Sim() as (server, s):
        s.select_profile()
        server.params.set("GUID_OPTIONS", 1)  # the user's own bit stays set
        saved = await s.apply_flight_params()
        assert [(p.name, p.previous, p.flight, p.changed) for p in saved] == [
            ("GUID_OPTIONS", 1.0, 9.0, True), ("ATC_ANGLE_BOOST", 1.0, 0.0, True)]
        assert saved[0].param_type == INT32 and saved[0].why
        assert server.params.get("GUID_OPTIONS") == 9 and server.params.get("ATC_ANGLE_BOOST") == 0
        ARDUPILOT.require_real_thrust(s.state.params["GUID_OPTIONS"])  # real thrust now
        assert await s.restore_params(saved) == []
        assert server.params.get("GUID_OPTIONS") == 1 and server.params.get("ATC_ANGLE_BOOST") == 1
        # Already at the flight value: nothing written, nothing to restore.
        server.params.set("GUID_OPTIONS", 8)
        saved = await s.apply_flight_params(params=(ARDUPILOT.flight_params[0],))
        assert saved == [SavedParam("GUID_OPTIONS", 8.0, 8.0, INT32, False, saved[0].why)]
        server.params.set("GUID_OPTIONS", 0)
        assert await s.restore_params(saved) == [] and server.params.get("GUID_OPTIONS") == 0
        # PX4 changes nothing.
        assert await s.apply_flight_params(PX4) == []


@pytest.mark.realtime
async def test_a_failed_flight_param_undoes_the_ones_already_written():
    async with Sim() as (server, s):
        s.select_profile()
        bad = (ARDUPILOT.flight_params[0], FlightParam("GUID_TIMEOUT", value=9.0, why="out of range"))
        with pytest.raises(ParamRejected, match="GUID_TIMEOUT"):
            await s.apply_flight_params(params=bad)
        assert server.params.get("GUID_OPTIONS") == 0  # restored
        # A restore that cannot happen is reported, not raised.
        saved = [SavedParam("GUID_TIMEOUT", 9.0, 3.0, mavlink.MAV_PARAM_TYPE_REAL32, True)]
        problems = await s.restore_params(saved)
        assert len(problems) == 1 and "GUID_TIMEOUT not restored to 9" in problems[0]


# ---- telemetry and arming ----------------------------------------------------------------------------

@pytest.mark.realtime
async def test_request_telemetry_starts_the_ardupilot_streams():
    async with Sim(ardupilot_stream_rate_hz=0) as (server, s):  # SRn_ 0: ArduCopter's compiled defaults
        await asyncio.sleep(0.1)
        assert s.sample_count == 0  # ArduPilot streams nothing until asked
        s.select_profile()
        results = await s.request_telemetry(50.0)
        assert set(results) == set(ARDUPILOT.telemetry_requests) and all(r.accepted for r in results.values())
        sample = await s.next_sample(2.0)
        assert sample.z == pytest.approx(0.0, abs=0.05)


async def test_request_telemetry_denied_is_a_clear_error():
    async with Scripted() as (fv, s):
        s.select_profile()
        fv.results[(511, 32)] = mavlink.MAV_RESULT_DENIED
        with pytest.raises(TelemetryDenied, match=r"LOCAL_POSITION_NED \(32\) at 50 Hz: SET_MESSAGE_INTERVAL DENIED"):
            await s.request_telemetry(50.0)


@pytest.mark.realtime
async def test_arm_with_retry_shows_the_prearm_reason_then_arms():
    async with Sim(arming_delay_s=2.0) as (server, s):  # 0.5 s of wall time at speed 4
        s.select_profile()
        assert (await s.set_mode("GUIDED")).accepted  # ArduPilot: the mode before arming
        shown = []
        res = await s.arm_with_retry(PrearmPolicy(deadline_s=5.0, retry_interval_s=0.1,
                                                  reason_prefixes=ARDUPILOT.prearm.reason_prefixes),
                                     on_reason=shown.append)
        assert res.accepted and server.commander.armed
        assert shown == ["PreArm: Need Position Estimate"]  # shown once, however many refusals


@pytest.mark.realtime
async def test_arm_with_retry_gives_up_at_the_deadline_with_the_newest_reason():
    async with Sim(arming_delay_s=120.0) as (server, s):
        s.select_profile()
        await s.set_mode("GUIDED")
        policy = PrearmPolicy(deadline_s=0.4, retry_interval_s=0.1, reason_prefixes=("PreArm:",), note="EKF")
        with pytest.raises(ArmingRefused) as ei:
            await s.arm_with_retry(policy)
        err = ei.value
        assert err.reason == "PreArm: Need Position Estimate" and err.reasons == [err.reason]
        assert "arming refused for 0.4 s" in str(err) and "Need Position Estimate" in str(err)
        assert err.last_result.result_name == "FAILED" and not server.commander.armed


async def test_arm_with_retry_stops_at_once_when_unsupported():
    async with Scripted() as (fv, s):
        fv.results[(400, 1)] = mavlink.MAV_RESULT_UNSUPPORTED
        with pytest.raises(ArmingRefused, match="does not support arming"):
            await s.arm_with_retry(PrearmPolicy(deadline_s=30.0, retry_interval_s=5.0, reason_prefixes=("x",)))
        assert len(fv.of("COMMAND_LONG")) == 1


# ---- setpoints ------------------------------------------------------------------------------------

async def test_attitude_target_forms_on_the_wire():
    async with Scripted() as (fv, s):
        fv.ep.send(fv.ep.mav.attitude_encode(4242, 0, 0, 0, 0, 0, 0))
        fv.ep.send(fv.ep.mav.local_position_ned_encode(4242, 0, 0, 0, 0, 0, 0))
        await s.next_sample(2.0, after=0)
        assert s.send_attitude_target(0.1, 0.0, 0.3, 0.5, type_mask=0, body_rates=(0.0, 0.0, 0.2))
        assert s.send_attitude_target(0.1, 0.0, 0.3, 0.5, 0.2)
        assert s.send_attitude_target(0.1, 0.0, 0.3, 0.5)
        assert s.send_attitude_target(0.1, 0.0, 0.3, 0.5, body_rates=(0.01, -0.02, 0.2))
        assert s.send_attitude_target(0.1, 0.0, 0.3, 0.5, 0.2, type_mask=7)
        with pytest.raises(ValueError, match="not both"):
            s.send_attitude_target(0.1, 0.0, 0.3, 0.5, 0.2, body_rates=(0.0, 0.0, 0.2))
        with pytest.raises(ValueError, match="type_mask"):
            s.send_attitude_target(0.1, 0.0, 0.3, 0.5, type_mask=256)
        assert not s.send_attitude_target(0.1, 0.0, 0.3, 0.5, body_rates=(0.0, math.nan, 0.2))
        assert s.refused_setpoints == 1
        await until(lambda: len(fv.of("SET_ATTITUDE_TARGET")) == 5)
        got = [(m.type_mask, round(m.body_roll_rate, 6), round(m.body_pitch_rate, 6), round(m.body_yaw_rate, 6))
               for m in fv.of("SET_ATTITUDE_TARGET")]
        assert got == [(0, 0.0, 0.0, 0.2), (3, 0.0, 0.0, 0.2), (7, 0.0, 0.0, 0.0), (0, 0.01, -0.02, 0.2),
                       (7, 0.0, 0.0, 0.2)]
        assert all(m.time_boot_ms == 4242 for m in fv.of("SET_ATTITUDE_TARGET"))
        q = fv.of("SET_ATTITUDE_TARGET")[0].q
        assert q[3] == pytest.approx(math.cos(0.05) * math.sin(0.15), abs=1e-6)


async def test_offboard_send_applies_the_profiles_yaw_carriage():
    """session.offboard.send(target) picks the type_mask and rates itself: PX4 mask 3 with
    body_yaw_rate, ArduPilot mask 0 with the rates (0, 0, r) as feed-forward; torques per profile."""
    async with Scripted() as (fv, s):
        target = AttitudeTarget(0.1, -0.05, 0.3, 0.5, yaw_rate_rad_s=0.2)
        assert s.offboard.send(target)  # the PX4 profile until one is selected
        assert s.offboard.send(TorqueTarget(0.1, -0.1, 0.05, 0.5))
        s.select_profile()  # the scripted vehicle is ArduPilot
        assert s.offboard.send(target)
        with pytest.raises(UnsupportedSetup, match="does not fly SET_ACTUATOR_CONTROL_TARGET"):
            s.offboard.send(TorqueTarget(0.0, 0.0, 0.0, 0.5))
        assert not s.offboard.send(AttitudeTarget(0.1, 0.0, 0.3, 1.5))  # thrust out of range: refused
        assert s.refused_setpoints == 1 and s.offboard.sent_setpoints == s.sent_setpoints == 3
        with pytest.raises(TypeError, match="AttitudeTarget or a TorqueTarget"):
            s.offboard.send((0.1, 0.0, 0.3, 0.5))
        await until(lambda: len(fv.of("SET_ATTITUDE_TARGET")) == 2 and len(fv.of("SET_ACTUATOR_CONTROL_TARGET")) == 1)
        got = [(m.type_mask, round(m.body_roll_rate, 6), round(m.body_pitch_rate, 6), round(m.body_yaw_rate, 6),
                round(m.thrust, 6)) for m in fv.of("SET_ATTITUDE_TARGET")]
        assert got == [(3, 0.0, 0.0, 0.2, 0.5), (0, 0.0, 0.0, 0.2, 0.5)]
        controls = fv.of("SET_ACTUATOR_CONTROL_TARGET")[0].controls
        assert [round(c, 6) for c in controls[:4]] == [0.1, -0.1, 0.05, 0.5]


async def test_torque_setpoints_refused_where_the_profile_has_none():
    async with Scripted() as (fv, s):
        assert s.send_actuator_controls(0.0, 0.0, 0.0, 0.5)  # PX4 profile
        s.select_profile()
        with pytest.raises(UnsupportedSetup, match="ArduPilot Copter does not fly SET_ACTUATOR_CONTROL_TARGET"):
            s.send_actuator_controls(0.0, 0.0, 0.0, 0.5)
        await until(lambda: len(fv.of("SET_ACTUATOR_CONTROL_TARGET")) == 1)


@pytest.mark.realtime
async def test_ardupilot_guided_flies_the_mask_0_setpoint():
    """The profile's setpoint form (type_mask 0, all three rates) is accepted by the ArduPilot
    personality in GUIDED with real thrust, and takes off."""
    async with Sim(lockstep=False) as (server, s):
        s.select_profile()
        await s.request_telemetry(50.0)
        saved = await s.apply_flight_params()
        await s.set_mode("GUIDED")
        await s.arm_with_retry()
        n = 0
        while -server.vehicle.body.position_ned_m[2] < 0.05 and n < 400:
            sample = await s.next_sample(2.0)
            s.send_attitude_target(0.0, 0.0, sample.yaw, 0.75, type_mask=ARDUPILOT.attitude_type_mask(),
                                   body_rates=ARDUPILOT.yaw_carriage.body_rates(0.0))
            n += 1
        assert -server.vehicle.body.position_ned_m[2] >= 0.05
        assert server.counters["setpoints_rejected"] == 0
        await s.disarm(force=True)
        assert await s.restore_params(saved) == []
        assert server.params.get("GUID_OPTIONS") == 0

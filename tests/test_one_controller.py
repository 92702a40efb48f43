"""One controller per vehicle (issue 11), seen from the app: it refuses to start when another
controller is flying the vehicle, and during a flight it hands the vehicle over (stops, commands
nothing) rather than fight another controller: one whose setpoints it sees on its link, or one
that the autopilot follows instead of us (its ATTITUDE_TARGET echo stops being our thrust).

Flights are real time against the emulator on udpin (several clients, as PX4's MAVLink ports);
what is asserted is who flies and what each app says, never wall time."""

from __future__ import annotations

import asyncio
import time

import pytest

from gcs.flight.headless import fly_async
from gcs.flight.options import FlightOptions
from gcs.scenarios import scenario_from_dict
from link.session import VehicleSession
from link.transport import MavEndpoint
from sim_vehicle.mavlink_server import SimServer, SimServerConfig

HOVER = scenario_from_dict({
    "name": "hover-from-ground", "duration_s": 8.0, "start": "ground", "metrics_from_s": 3.0,
    "references": {"x": 0.0, "y": 0.0, "yaw": 0.0,
                   "h": {"initial": 0.0, "segments": [{"type": "quintic", "t0": 0.0, "t1": 2.0, "to": 1.0}]}},
})


async def _when(predicate, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached")
        await asyncio.sleep(0.01)


def _airborne_in_offboard(server: SimServer) -> bool:
    c = server.commander
    return c.armed and c.mode.name == "OFFBOARD" and server.vehicle.body.position_ned_m[2] < -0.8


async def _emulator() -> tuple[SimServer, str]:
    server = SimServer(SimServerConfig(mavlink_url="udpin:127.0.0.1:0"))
    server.events = []
    server.on_event = lambda e: server.events.append(e.text)
    await server.start()
    return server, f"udpout:127.0.0.1:{server.local_addresses[0][1]}"


def _opts(url: str) -> FlightOptions:
    return FlightOptions(connect_url=url, verbose=False, accept_degraded=True)


# ---- the session sees other controllers -------------------------------------------------------------


async def test_the_session_records_another_sources_setpoints_to_its_vehicle_and_other_ground_stations():
    """Via a router (MAVProxy, mavlink-router) every GCS sees the others' traffic: a stream of
    setpoints from another source to our vehicle (or to all) is another controller; one stray frame,
    ours echoed back, and setpoints for another vehicle are not. Another GCS's HEARTBEAT is noted."""
    vehicle = MavEndpoint("udpin:127.0.0.1:0", source_system=1, source_component=1)
    vehicle.open()
    got: list = []
    vehicle.attach(asyncio.get_running_loop(), got.extend)
    port = vehicle.local_address[1]
    async with VehicleSession(f"udpout:127.0.0.1:{port}") as s:
        await _when(lambda: got, 5.0)  # the session's heartbeat taught the vehicle its address
        vehicle.send(vehicle.mav.heartbeat_encode(2, 12, 1, 0, 3))
        await s.wait_vehicle(5.0)
        app_port = s._ep.local_address[1]
        router = {sysid: MavEndpoint(f"udpout:127.0.0.1:{app_port}", source_system=sysid, source_component=comp)
                  for sysid, comp in ((77, 190), (246, 191), (88, 190))}
        for ep in router.values():
            ep.open()
        sp = dict(time_boot_ms=0, type_mask=7, q=[1, 0, 0, 0], body_roll_rate=0, body_pitch_rate=0,
                  body_yaw_rate=0, thrust=0.5)
        router[246].send(router[246].mav.set_attitude_target_encode(target_system=1, target_component=1, **sp))  # ours
        router[88].send(router[88].mav.set_attitude_target_encode(target_system=2, target_component=1, **sp))  # not our vehicle
        router[77].send(router[77].mav.heartbeat_encode(6, 8, 0, 0, 0))  # another ground station
        await asyncio.sleep(0.2)
        assert s.state.foreign_setpoint_sources == {}
        assert list(s.state.other_gcs) == [(77, 190)]
        t0 = time.monotonic()
        router[77].send(router[77].mav.set_attitude_target_encode(target_system=1, target_component=1, **sp))
        await _when(lambda: (77, 190) in s.state.foreign_setpoint_sources, 5.0)
        assert s.state.foreign_setpoints_since(t0) is None  # one stray frame (a fuzzer's) is no controller
        for _ in range(5):  # a stream is
            router[77].send(router[77].mav.set_attitude_target_encode(target_system=1, target_component=1, **sp))
        await _when(lambda: s.state.foreign_setpoints_since(t0) is not None, 5.0)
        assert s.state.foreign_setpoints_since(t0) == (77, 190)
        assert s.state.foreign_setpoints_since(time.monotonic() + 1.0) is None
        for ep in router.values():
            ep.close()
    vehicle.close()


# ---- flights -------------------------------------------------------------------------------------------


@pytest.mark.realtime
@pytest.mark.timeout(90)
async def test_a_second_fxt_fly_on_a_flying_vehicle_refuses_to_start_and_the_first_flies_on():
    """Two `fxt fly` on one emulator, same default ids: the second sees the vehicle armed in
    OFFBOARD by someone else and refuses (exit 1, nothing armed, nothing switched); the first's
    flight completes."""
    server, url = await _emulator()
    try:
        first = asyncio.create_task(fly_async(HOVER, _opts(url)))
        await _when(lambda: _airborne_in_offboard(server))
        second = await fly_async(HOVER, _opts(url))
        assert second.exit_code == 1
        assert "another controller is flying it" in second.reason, second.reason
        out = await first
        assert out.exit_code == 0, out.reason
        assert out.result.outcome in ("ok", "degraded")
        assert not server.vehicle.crashed
    finally:
        await server.stop()


@pytest.mark.realtime
@pytest.mark.timeout(90)
async def test_a_controller_under_our_own_ids_is_caught_by_the_attitude_target_echo_and_we_hand_over():
    """A rogue source using our system/component ids (the emulator cannot tell it from us, PX4
    neither) streams its own thrust: the autopilot's ATTITUDE_TARGET echo is no longer one of ours,
    and the app stops streaming and commands nothing (no LAND over the other controller)."""
    server, url = await _emulator()
    rogue = None
    try:
        flight = asyncio.create_task(fly_async(HOVER, _opts(url)))
        await _when(lambda: _airborne_in_offboard(server))
        await asyncio.sleep(1.0)  # the app has learnt that the vehicle echoes its thrust
        rogue = MavEndpoint(f"udpout:127.0.0.1:{server.local_addresses[0][1]}", source_system=246,
                            source_component=191)
        rogue.open()

        async def stream():  # 5 s of the rogue's thrust, then it stops (and the vehicle's failsafe lands it)
            for _ in range(2500):
                rogue.send(rogue.mav.set_attitude_target_encode(
                    time_boot_ms=0, target_system=1, target_component=1, type_mask=7, q=[1, 0, 0, 0],
                    body_roll_rate=0, body_pitch_rate=0, body_yaw_rate=0, thrust=0.52))
                await asyncio.sleep(0.002)

        streamer = asyncio.create_task(stream())
        out = await asyncio.wait_for(flight, 60.0)
        events = list(server.events)
        streamer.cancel()
        assert out.exit_code == 1
        assert "another controller is flying it" in out.reason, out.reason
        # we commanded no LAND over it: the vehicle left OFFBOARD only by its own failsafe, once the
        # rogue had stopped too
        landing = [e for e in events if "LAND" in e.upper() or e.startswith(("Mode changed", "Failsafe"))]
        assert landing[0] == "Mode changed to OFFBOARD" and landing[1].startswith("Failsafe: offboard lost"), events
    finally:
        if rogue is not None:
            rogue.close()
        await server.stop()



# ---- another GCS acts on the vehicle mid-flight (lockstep: counts in vehicle periods) ---------------


class Spy:
    """What the emulator received from the app (246/191) after another GCS acted: control setpoints
    (thrust > 0, not the idle ones that keep a lockstep clock running) and commands, from the first
    HEARTBEAT that shows the new state on."""

    def __init__(self, server: SimServer, changed) -> None:
        self.active = False  # set when the other GCS acts
        self.after_hb: float | None = None
        self.setpoints_after = 0
        self.commands_after: list[int] = []
        send_heartbeat, accept, command = server._send_heartbeat, server._accept_setpoint, server._command
        from_controller = server._from_controller
        source = [(0, 0.0)]

        def controller(m) -> bool:  # every setpoint passes here first: its source and thrust
            source[0] = (m.get_srcSystem(), getattr(m, "thrust", 0.0))
            return from_controller(m)

        def heartbeat() -> None:
            send_heartbeat()
            if self.active and self.after_hb is None and changed():
                self.after_hb = server.vehicle.t_s

        def setpoint() -> None:
            accept()
            if self.after_hb is not None and source[0][0] == 246 and source[0][1] > 0.0:
                self.setpoints_after += 1

        def on_command(link, m, cmd, params) -> None:
            if self.after_hb is not None and m.get_srcSystem() == 246:
                self.commands_after.append(cmd)
            command(link, m, cmd, params)

        server._send_heartbeat, server._accept_setpoint, server._command = heartbeat, setpoint, on_command
        server._from_controller = controller


async def _lockstep_flight_then(act, changed, *, pilot_lands: bool = False):
    """Fly HOVER in lockstep; 5 s into it another GCS (77/190) does ``act(endpoint)``; ``changed(server)``
    says when the vehicle shows it. ``pilot_lands``: that GCS then lands the vehicle itself, streaming
    level zero-thrust setpoints (ignored outside OFFBOARD) to keep the lockstep clock running."""
    server = SimServer(SimServerConfig(mavlink_url="udpin:127.0.0.1:0", lockstep=True))
    await server.start()
    other = None
    pilot = None
    try:
        url = f"udpout:127.0.0.1:{server.local_addresses[0][1]}"
        spy = Spy(server, lambda: changed(server))
        flight = asyncio.create_task(fly_async(HOVER, FlightOptions(connect_url=url, lockstep=True, verbose=False)))
        await _when(lambda: _airborne_in_offboard(server) and server.vehicle.t_s > 5.0)
        other = MavEndpoint(url, source_system=77, source_component=190)
        other.open()
        spy.active = True
        act(other)
        if pilot_lands:
            async def land_it(ep=other):
                await _when(lambda: spy.after_hb is not None)
                ep.send(ep.mav.command_long_encode(1, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0))  # NAV_LAND
                while not flight.done():
                    ep.send(ep.mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.0))
                    await asyncio.sleep(0.002)
            pilot = asyncio.create_task(land_it())
        out = await asyncio.wait_for(flight, 60.0)
        return out, spy, server
    finally:
        if pilot is not None:
            pilot.cancel()
        if other is not None:
            other.close()
        await server.stop()


@pytest.mark.timeout(90)
async def test_a_force_disarm_by_another_gcs_stops_our_setpoints_within_50_ms():
    """Issue 11: a second GCS force-disarms (21196) mid-flight: the vehicle falls, and the app sends
    no control setpoint more than 50 ms (10 periods) after the HEARTBEAT that says disarmed, and no
    LAND or other command; it reports the disarm."""
    def act(ep):
        ep.send(ep.mav.command_long_encode(1, 1, 400, 0, 0.0, 21196.0, 0, 0, 0, 0, 0))

    out, spy, server = await _lockstep_flight_then(act, lambda srv: not srv.commander.armed)
    assert spy.after_hb is not None, "the vehicle never reported the disarm"
    assert spy.setpoints_after <= 10, spy.setpoints_after
    assert spy.commands_after == [], spy.commands_after
    assert out.exit_code == 1 and "disarmed (not by us)" in out.reason, out.reason


@pytest.mark.timeout(90)
async def test_a_mode_change_by_another_gcs_is_a_takeover_and_nothing_is_commanded_after_it():
    """Issue 11: a second GCS switches the vehicle to HOLD mid-flight: the app stops streaming
    (within 10 periods of the HEARTBEAT showing HOLD) and commands nothing (no LAND over the pilot),
    then waits while the pilot lands it."""
    def act(ep):
        # DO_SET_MODE: custom mode enabled, PX4 main mode AUTO (4), sub mode LOITER (3) = HOLD
        ep.send(ep.mav.command_long_encode(1, 1, 176, 0, 1.0, 4.0, 3.0, 0, 0, 0, 0))

    out, spy, server = await _lockstep_flight_then(act, lambda srv: srv.commander.mode.name != "OFFBOARD",
                                                   pilot_lands=True)
    assert spy.after_hb is not None, "the vehicle never reported the mode change"
    assert spy.setpoints_after <= 10, spy.setpoints_after
    assert spy.commands_after == [], spy.commands_after
    assert out.exit_code == 1 and "left OFFBOARD" in out.reason, out.reason
    assert not server.commander.armed  # the pilot landed it

"""MAVSDK (v4, native binding, ``mavsdk.asyncio``) as an independent client of ``fxt sim``.

The emulator listens on an ephemeral udpin port and MAVSDK connects with ``udpout://`` (it then
sends heartbeats from the start, so the emulator learns its address). The emulator runs in
real time at 2x: MAVSDK's own timers (20 Hz setpoint re-sending, 0.5 s command timeouts, 3 s
heartbeat timeout) run on the wall clock.
"""

import asyncio
import contextlib
import math

import pytest

mavsdk = pytest.importorskip("mavsdk.asyncio", reason="MAVSDK 4 native binding (mavsdk.asyncio) not installed")

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync  # noqa: E402

from sim_vehicle.mavlink_server import SimServer, SimServerConfig  # noqa: E402

pytestmark = pytest.mark.timeout(120)

SPEED = 2.0


class Latest:
    """Keeps the newest value of a MAVSDK telemetry subscription (a background task)."""

    def __init__(self, gen):
        self.value = None
        self.count = 0
        self._gen = gen
        self._task = asyncio.get_running_loop().create_task(self._run())

    async def _run(self):
        async for v in self._gen:
            self.value = v
            self.count += 1

    async def until(self, pred, timeout=10.0, what="condition"):
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while not (self.value is not None and pred(self.value)):
            if loop.time() > deadline:
                raise AssertionError(f"timed out waiting for {what}; last value {self.value}")
            await asyncio.sleep(0.01)
        return self.value

    async def close(self):
        self._task.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await self._task
        with contextlib.suppress(Exception):
            await self._gen.aclose()


@pytest.mark.realtime
async def test_mavsdk_discovers_arms_flies_offboard_stops_lands_and_disarms():
    server = SimServer(SimServerConfig(mavlink_url="udpin:127.0.0.1:0", speed=SPEED))
    await server.start()
    port = server.local_addresses[0][1]
    subs = []
    try:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as m:
            await m.add_any_connection(f"udpout://127.0.0.1:{port}")
            system = await m.first_autopilot(timeout_s=10.0)
            assert system is not None, "MAVSDK did not discover the emulator as an autopilot"
            assert await system.has_autopilot()
            tel, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

            pv = Latest(tel.subscribe_position_velocity_ned())
            att = Latest(tel.subscribe_attitude_euler())
            armed = Latest(tel.subscribe_armed())
            mode = Latest(tel.subscribe_flight_mode())
            landed = Latest(tel.subscribe_landed_state())
            subs += [pv, att, armed, mode, landed]
            await pv.until(lambda v: True, what="position/velocity NED")
            await att.until(lambda v: True, what="attitude")
            await armed.until(lambda v: v is False, what="disarmed")
            await mode.until(lambda v: v == FlightMode.HOLD, what="HOLD at boot")
            await landed.until(lambda v: v == LandedState.ON_GROUND, what="on ground")

            hover = server.hover_thrust_norm
            await action.arm()
            await armed.until(lambda v: v is True, what="armed")
            await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, hover))
            await offboard.start()
            await mode.until(lambda v: v == FlightMode.OFFBOARD, timeout=5.0, what="OFFBOARD")

            async def fly(h_ref, seconds_sim, climb=None):
                """Simple altitude loop over MAVSDK set_attitude (hover thrust + PD), at ~25 Hz."""
                t_end = server.vehicle.t_s + seconds_sim
                errors = []
                while server.vehicle.t_s < t_end:
                    p = pv.value
                    h, vh = -p.position.down_m, -p.velocity.down_m_s
                    if climb is not None:
                        thrust = climb
                    else:
                        thrust = hover + 0.15 * (h_ref - h) - 0.12 * vh
                        errors.append(h - h_ref)
                    await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, min(max(thrust, 0.2), 0.9)))
                    await asyncio.sleep(0.04)
                return errors

            await fly(None, 0.6, climb=hover * 1.15)  # leave the ground
            await landed.until(lambda v: v == LandedState.IN_AIR, what="in air")
            await fly(0.8, 3.0)  # settle
            errors = await fly(0.8, 3.0)  # hold altitude a few seconds
            assert len(errors) > 20
            assert max(abs(e) for e in errors) < 0.15, max(abs(e) for e in errors)
            e = att.value
            assert abs(e.roll_deg) < 5 and abs(e.pitch_deg) < 5
            assert server.commander.mode.name == "OFFBOARD" and not server.commander.failsafe

            await offboard.stop()  # MAVSDK switches to Hold
            await mode.until(lambda v: v == FlightMode.HOLD, timeout=5.0, what="HOLD after offboard stop")
            await asyncio.sleep(1.0 / SPEED)
            assert -pv.value.position.down_m > 0.5  # the emulator's autopilot holds it up

            await action.land()
            await mode.until(lambda v: v == FlightMode.LAND, timeout=5.0, what="LAND")
            await landed.until(lambda v: v == LandedState.LANDING, timeout=5.0, what="LANDING")
            await landed.until(lambda v: v == LandedState.ON_GROUND, timeout=20.0, what="landed")
            await action.disarm()
            await armed.until(lambda v: v is False, timeout=5.0, what="disarmed")
            assert not server.vehicle.crashed and server.vehicle.on_ground
            assert math.isfinite(pv.value.position.north_m)
            assert server.counters["setpoints_invalid"] == 0
            for s in subs:
                await s.close()
            subs.clear()
    finally:
        for s in subs:
            await s.close()
        await server.stop()


@contextlib.asynccontextmanager
async def emulator_and_mavsdk():
    """A real-time (SPEED x) emulator on an ephemeral udpin port and MAVSDK connected to it:
    yields (server, system, subs); the Latest subscriptions put in ``subs`` are closed after."""
    server = SimServer(SimServerConfig(mavlink_url="udpin:127.0.0.1:0", speed=SPEED))
    await server.start()
    subs: list = []
    try:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as m:
            await m.add_any_connection(f"udpout://127.0.0.1:{server.local_addresses[0][1]}")
            system = await m.first_autopilot(timeout_s=10.0)
            assert system is not None, "MAVSDK did not discover the emulator as an autopilot"
            try:
                yield server, system, subs
            finally:  # the subscriptions end while MAVSDK still runs
                for s in subs:
                    await s.close()
                subs.clear()
    finally:
        for s in subs:
            await s.close()
        await server.stop()


@pytest.mark.realtime
async def test_mavsdk_uploads_and_flies_a_mission_then_geofence_and_failure_plugins():
    """MAVSDK's Mission plugin (MISSION_INT protocol, AUTO.MISSION via start_mission): upload,
    download, fly to the end (a land item), disarm; its Geofence plugin uploads a polygon; its
    Failure plugin is refused until SYS_FAILURE_EN = 1."""
    from mavsdk.asyncio.plugins.failure import FailureAsync, FailureType, FailureUnit
    from mavsdk.asyncio.plugins.geofence import FenceType, GeofenceAsync, GeofenceData, Point, Polygon
    from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan

    from sim_vehicle.gps import ned_to_geodetic

    async with emulator_and_mavsdk() as (server, system, subs):
        home = (server.config.home_lat_deg, server.config.home_lon_deg, server.config.home_alt_m)
        nan = float("nan")

        def wp(x, y, action=MissionItem.VehicleAction.NONE):
            lat, lon, _ = ned_to_geodetic(x, y, 0.0, *home)
            return MissionItem(lat, lon, 2.0, 1.0, False, nan, nan, MissionItem.CameraAction.NONE, nan, nan, 0.3,
                               nan, nan, action)

        tel, action, mission = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)
        armed = Latest(tel.subscribe_armed())
        mode = Latest(tel.subscribe_flight_mode())
        subs += [armed, mode]
        await armed.until(lambda v: v is False, what="disarmed")
        plan = MissionPlan([wp(2.0, 0.0), wp(2.0, 2.0), wp(0.0, 0.0, MissionItem.VehicleAction.LAND)])
        await mission.set_return_to_launch_after_mission(False)
        await mission.upload_mission(plan)
        assert server.personality.missions.count(0) >= 3
        back = await mission.download_mission()
        assert len(back.mission_items) == 3
        assert back.mission_items[1].latitude_deg == pytest.approx(plan.mission_items[1].latitude_deg, abs=1e-6)

        fence = GeofenceAsync(system)
        corners = ((20, 20), (20, -20), (-20, -20), (-20, 20))
        pts = [Point(*ned_to_geodetic(a, b, 0.0, *home)[:2]) for a, b in corners]
        await fence.upload_geofence(GeofenceData([Polygon(pts, FenceType.INCLUSION)], []))
        assert server.personality.missions.count(1) == 4

        failure = FailureAsync(system)
        with pytest.raises(Exception):
            await failure.inject(FailureUnit.SENSOR_GPS, FailureType.OFF, 0)  # SYS_FAILURE_EN = 0
        assert server.personality.failures.gps_ok

        await action.arm()
        await armed.until(lambda v: v is True, what="armed")
        await mission.start_mission()
        await mode.until(lambda v: v == FlightMode.MISSION, timeout=5.0, what="MISSION")
        await armed.until(lambda v: v is False, timeout=60.0, what="disarmed after the land item")
        assert not server.vehicle.crashed and server.vehicle.on_ground
        items = server.personality.missions.items(0)
        assert items[-1].command == 21  # MAVSDK's LAND vehicle action: a NAV_LAND item, the last
        assert server.personality.mission_reached() == len(items) - 1


@pytest.mark.realtime
async def test_mavsdk_manual_control_flies_position_mode():
    """MAVSDK's ManualControl plugin (its manual_control example's calls): sticks streamed,
    start_position_control (POSCTL) accepted once they flow, forward stick flies north, and
    stopping the sticks is PX4's manual-control-loss failsafe (Return)."""
    from mavsdk.asyncio.plugins.manual_control import ManualControlAsync

    async with emulator_and_mavsdk() as (server, system, subs):
        tel, action, manual = TelemetryAsync(system), ActionAsync(system), ManualControlAsync(system)
        mode = Latest(tel.subscribe_flight_mode())
        armed = Latest(tel.subscribe_armed())
        subs += [mode, armed]
        await armed.until(lambda v: v is False, what="disarmed")
        await action.set_takeoff_altitude(1.5)
        await action.arm()
        await action.takeoff()
        await mode.until(lambda v: v == FlightMode.HOLD, timeout=20.0, what="HOLD after take-off")

        async def sticks(x, seconds):
            end = asyncio.get_running_loop().time() + seconds
            while asyncio.get_running_loop().time() < end:
                await manual.set_manual_control_input(x, 0.0, 0.5, 0.0)
                await asyncio.sleep(0.05)

        await sticks(0.0, 0.3)
        await manual.start_position_control()
        await mode.until(lambda v: v == FlightMode.POSCTL, timeout=5.0, what="POSCTL")
        x0 = server.vehicle.truth().x_m
        await sticks(1.0, 2.0)
        assert server.vehicle.truth().x_m - x0 > 1.0
        await sticks(0.0, 1.0)
        await mode.until(lambda v: v == FlightMode.RETURN_TO_LAUNCH, timeout=5.0, what="RTL after the sticks stop")


QGC_PLAN = """{
  "fileType": "Plan", "groundStation": "QGroundControl", "version": 1,
  "geoFence": {"circles": [{"circle": {"center": [47.397742, 8.545594], "radius": 30}, "inclusion": true,
                            "version": 1}], "polygons": [], "version": 2},
  "mission": {"cruiseSpeed": 2, "firmwareType": 12, "hoverSpeed": 2, "vehicleType": 2, "version": 2,
              "plannedHomePosition": [47.397742, 8.545594, 488],
              "items": [
                {"autoContinue": true, "command": 22, "doJumpId": 1, "frame": 3, "type": "SimpleItem",
                 "params": [0, 0, 0, null, 47.397742, 8.545594, 2]},
                {"autoContinue": true, "command": 16, "doJumpId": 2, "frame": 3, "type": "SimpleItem",
                 "params": [0, 0.3, 0, null, 47.39776, 8.545594, 2]},
                {"autoContinue": true, "command": 21, "doJumpId": 3, "frame": 3, "type": "SimpleItem",
                 "params": [0, 0, 0, null, 47.397742, 8.545594, 0]}]},
  "rallyPoints": {"points": [[47.39780, 8.54560, 10]], "version": 2}
}"""


@pytest.mark.realtime
async def test_mavsdk_mission_raw_imports_a_qgc_plan_and_round_trips_all_three_plans():
    """MAVSDK's MissionRaw plugin as its mission_import example uses it: a QGroundControl .plan
    with a mission, a geofence and a rally point, uploaded and downloaded again; then
    set_current_mission_item shows in the mission progress (MISSION_CURRENT)."""
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync

    async with emulator_and_mavsdk() as (server, system, subs):
        raw = MissionRawAsync(system)
        plan = await raw.import_qgroundcontrol_mission_from_string(QGC_PLAN)
        assert len(plan.mission_items) >= 3 and plan.geofence_items and plan.rally_items
        await raw.upload_mission(plan.mission_items)
        await raw.upload_geofence(plan.geofence_items)
        await raw.upload_rally_points(plan.rally_items)
        store = server.personality.missions
        assert (store.count(0), store.count(1), store.count(2)) == (len(plan.mission_items),
                                                                   len(plan.geofence_items), 1)
        assert [it.command for it in store.items(1)] == [5003]
        back = await raw.download_mission()
        assert [(b.command, b.x, b.y) for b in back] == [(a.command, a.x, a.y) for a in plan.mission_items]
        fence = await raw.download_geofence()
        assert fence[0].param1 == pytest.approx(30.0)
        rally = await raw.download_rallypoints()
        assert len(rally) == 1 and rally[0].command == 5100
        progress = Latest(raw.subscribe_mission_progress())
        await raw.set_current_mission_item(1)
        await progress.until(lambda p: p.current == 1 and p.total == len(plan.mission_items),
                             what="mission progress at item 1")
        await progress.close()
        await raw.clear_mission()
        assert store.count(0) == 0


@pytest.mark.realtime
async def test_mavsdk_geofence_breach_in_a_mission_holds():
    """A geofence uploaded by MAVSDK's Geofence plugin is enforced: a mission flying out of the
    inclusion polygon is stopped by GF_ACTION (2, Hold), which MAVSDK's telemetry shows, with the
    breach as a STATUSTEXT."""
    from mavsdk.asyncio.plugins.geofence import FenceType, GeofenceAsync, GeofenceData, Point, Polygon
    from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan

    from sim_vehicle.gps import ned_to_geodetic

    async with emulator_and_mavsdk() as (server, system, subs):
        home = (server.config.home_lat_deg, server.config.home_lon_deg, server.config.home_alt_m)
        nan = float("nan")
        tel, action, mission, fence = (TelemetryAsync(system), ActionAsync(system), MissionAsync(system),
                                       GeofenceAsync(system))
        mode = Latest(tel.subscribe_flight_mode())
        text = Latest(tel.subscribe_status_text())
        subs += [mode, text]
        corners = ((2, 2), (2, -2), (-2, -2), (-2, 2))
        pts = [Point(*ned_to_geodetic(a, b, 0.0, *home)[:2]) for a, b in corners]
        await fence.upload_geofence(GeofenceData([Polygon(pts, FenceType.INCLUSION)], []))
        lat, lon, _ = ned_to_geodetic(6.0, 0.0, 0.0, *home)
        wp = MissionItem(lat, lon, 1.5, 1.0, False, nan, nan, MissionItem.CameraAction.NONE, nan, nan, 0.3,
                         nan, nan, MissionItem.VehicleAction.NONE)
        await mission.set_return_to_launch_after_mission(False)
        await mission.upload_mission(MissionPlan([wp]))
        await action.arm()
        await mission.start_mission()
        await mode.until(lambda v: v == FlightMode.MISSION, timeout=5.0, what="MISSION")
        await mode.until(lambda v: v == FlightMode.HOLD, timeout=30.0, what="HOLD on the breach")
        await text.until(lambda t: "Geofence breached" in t.text, timeout=5.0, what="breach STATUSTEXT")
        assert server.vehicle.truth().x_m < 4.0  # stopped near the fence, never at the 6 m waypoint

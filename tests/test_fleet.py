"""Many vehicles (issue 15): the multi-vehicle emulator (``fxt sim --vehicles N``), one of many by
system id (``fxt fly --sysid``), fleet flights in formation (``fxt fly --vehicles N``), and the bad
input of each. Loopback only; flights in lockstep (no wall-clock assertions)."""

from __future__ import annotations

import asyncio
import collections
import json
import math
import subprocess
import sys

import pytest

from gcs.flight.fleet import FleetPlan, fly_fleet_async
from gcs.flight.formation import formation_slots, vehicle_scenario
from gcs.flight.options import FlightOptions
from gcs.scenarios import load_scenario
from link.session import VehicleSession
from link.transport import MavEndpoint
from sim_vehicle.fleet import FleetConfig, FleetServer, fleet_config, instance_url, parse_spawn
from sim_vehicle.server_config import SimServerConfig


def run(coro, timeout=60.0):
    return asyncio.run(asyncio.wait_for(coro, timeout))


# ---- configuration ------------------------------------------------------------------------------

def test_fleet_config_follows_px4_instance_conventions():
    base = SimServerConfig(mavlink_url="udpout:127.0.0.1:14540", payload_kg=0.0)
    cfg = fleet_config(base, 3, payloads_kg=[0.0, 0.01, 0.02], gcs_url="udpout:127.0.0.1:14550")
    assert [c.system_id for c in cfg.vehicles] == [1, 2, 3]
    assert [c.mavlink_url for c in cfg.vehicles] == [f"udpout:127.0.0.1:{14540 + i}" for i in range(3)]
    assert [c.payload_kg for c in cfg.vehicles] == [0.0, 0.01, 0.02]
    assert [c.sim.seed for c in cfg.vehicles] == [0, 1, 2]
    assert all(c.gcs_url is None for c in cfg.vehicles) and cfg.gcs_url == "udpout:127.0.0.1:14550"
    assert cfg.spawn_ned == ((0.0, 0.0, 0.0), (0.0, 2.0, 0.0), (0.0, 4.0, 0.0))
    # the geodetic homes are the spawn points: 2 m east apart
    lon = [c.home_lon_deg for c in cfg.vehicles]
    east_m = (lon[1] - lon[0]) * math.pi / 180 * 6378137.0 * math.cos(math.radians(base.home_lat_deg))
    assert east_m == pytest.approx(2.0, rel=1e-6)
    assert cfg.vehicles[0].home_lat_deg == pytest.approx(base.home_lat_deg)
    one = fleet_config(base, 1, instance=4)
    assert one.vehicles[0].system_id == 5 and one.vehicles[0].mavlink_url.endswith(":14544")


@pytest.mark.parametrize("kwargs, match", [
    ({"n": 0}, "--vehicles"),
    ({"n": 2, "payloads_kg": [0.0, 0.0, 0.0]}, "3 payloads for 2"),
    ({"n": 2, "spawn_ned": [(0.0, 0.0, 0.0)]}, "1 spawn positions for 2"),
    ({"n": 11, "gcs_url": "udpout:127.0.0.1:14550"}, "port clash"),
    ({"n": 2, "instance": 253}, "system ids up to"),
])
def test_fleet_config_refuses_bad_input(kwargs, match):
    base = SimServerConfig(mavlink_url="udpout:127.0.0.1:14540")
    n = kwargs.pop("n")
    with pytest.raises(ValueError, match=match):
        fleet_config(base, n, **kwargs)


def test_instance_urls_and_spawn_parsing(tmp_path):
    assert instance_url("udpin:0.0.0.0:14540", 3) == "udpin:0.0.0.0:14543"
    with pytest.raises(ValueError, match="serial"):
        instance_url("/dev/ttyUSB0", 1)
    with pytest.raises(ValueError, match="65535"):
        instance_url("udpout:127.0.0.1:65535", 1)
    assert parse_spawn("[[0, 0], [1, 2, -0.5]]") == ((0.0, 0.0, 0.0), (1.0, 2.0, -0.5))
    f = tmp_path / "spawn.json"
    f.write_text("[[3, 4]]")
    assert parse_spawn(str(f)) == ((3.0, 4.0, 0.0),)
    for bad in ("[]", "[[1]]", "[[1, \"a\"]]", "[[1e9, 0]]", "[[1, 2]", str(tmp_path / "missing.json")):
        with pytest.raises(ValueError, match="spawn positions"):
            parse_spawn(bad)
    with pytest.raises(ValueError, match="system ids must differ"):
        c = SimServerConfig(mavlink_url="udpout:127.0.0.1:1")
        FleetConfig((c, SimServerConfig(mavlink_url="udpout:127.0.0.1:2")), ((0, 0, 0), (0, 1, 0)))


# ---- the emulator: one process, N vehicles, one shared GCS link -----------------------------------

def test_shared_gcs_link_carries_every_vehicle_and_each_answers_for_itself():
    async def main():
        gcs = MavEndpoint("udpin:127.0.0.1:0", source_system=255, source_component=190)
        gcs.open()
        app = MavEndpoint("udpin:127.0.0.1:0", source_system=246, source_component=191)
        app.open()
        try:
            base = SimServerConfig(mavlink_url=f"udpout:127.0.0.1:{app.local_address[1]}")
            cfg = fleet_config(base, 3, payloads_kg=[0.0, 0.01, 0.02],
                               gcs_url=f"udpout:127.0.0.1:{gcs.local_address[1]}")
            async with FleetServer(cfg) as fleet:
                await asyncio.sleep(0.3)
                got = gcs.receive()
                beats = collections.Counter(m.get_srcSystem() for m in got if m.get_type() == "HEARTBEAT")
                assert set(beats) == {1, 2, 3}
                seqs = [m.get_seq() for m in got if m.get_srcSystem() == 2]
                assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # vehicle 2's own sequence
                # the app's port (vehicle 1's offboard link) hears vehicle 1 only
                assert {m.get_srcSystem() for m in app.receive()} == {1}
                # a parameter read addressed to system 2 on the shared link: only vehicle 2 answers
                gcs.send(gcs.mav.param_request_read_encode(2, 1, b"SIM_PAYLOAD_G", -1))
                await asyncio.sleep(0.2)
                answers = [(m.get_srcSystem(), m.param_value) for m in gcs.receive() if m.get_type() == "PARAM_VALUE"]
                assert answers == [(2, pytest.approx(10.0))]
                assert [s.vehicle.payload_kg for s in fleet.servers] == [0.0, 0.01, 0.02]
        finally:
            gcs.close()
            app.close()

    run(main())


def test_a_session_picks_its_vehicle_by_system_id_on_the_shared_link():
    async def main():
        port_probe = MavEndpoint("udpin:127.0.0.1:0", source_system=1, source_component=1)
        port_probe.open()
        port = port_probe.local_address[1]
        port_probe.close()
        cfg = fleet_config(SimServerConfig(mavlink_url="udpout:127.0.0.1:9"), 3,
                           payloads_kg=[0.0, 0.01, 0.02], gcs_url=f"udpout:127.0.0.1:{port}")
        async with FleetServer(cfg):
            async with VehicleSession(f"udpin:127.0.0.1:{port}", target_system=3) as s:
                state = await s.wait_vehicle(5.0)
                assert state.system_id == 3
                assert await s.param_get("SIM_PAYLOAD_G") == pytest.approx(20.0)

    run(main())


def test_collisions_are_reported_once_per_contact_on_both_vehicles():
    async def main():
        app = MavEndpoint("udpin:127.0.0.1:0", source_system=246, source_component=191)
        app.open()
        try:
            cfg = fleet_config(SimServerConfig(mavlink_url=f"udpout:127.0.0.1:{app.local_address[1]}"), 2,
                               spacing_m=1.0, collision_radius_m=0.3)
            fleet = FleetServer(cfg)
            await fleet.start(clock=False)
            try:
                a, b = fleet.servers
                a.vehicle.place_in_air(0.0, 0.5, 1.0)   # fleet frame: E 0.5
                b.vehicle.place_in_air(0.0, -0.4, 1.0)  # fleet frame: E 0.6
                assert [(i, j) for i, j, _ in fleet.check_collisions()] == [(0, 1)]
                assert fleet.check_collisions() == []  # still in contact: said once
                b.vehicle.place_in_air(0.0, 0.5, 1.0)  # apart again (1.5 m), then back
                fleet.check_collisions()
                b.vehicle.place_in_air(0.0, -0.45, 1.0)
                assert len(fleet.check_collisions()) == 1
                assert fleet.counters["collisions"] == 2 and b.counters["collisions"] == 2
                await asyncio.sleep(0.1)
                texts = [m.text for m in app.receive() if m.get_type() == "STATUSTEXT"]
                assert any(t.startswith("Collision with vehicle 2") for t in texts)
                # on the ground side by side is no collision
                a.vehicle.reset(0.0, 0.0, 0.0)
                b.vehicle.reset(0.0, -0.9, 0.0)
                assert fleet.check_collisions() == []
            finally:
                await fleet.stop()
        finally:
            app.close()

    run(main())


def _sim(*argv, timeout=30):
    return subprocess.run([sys.executable, "-m", "sim_vehicle", *argv], capture_output=True, text=True,
                          timeout=timeout)


def test_fxt_sim_vehicles_runs_and_refuses_bad_input():
    r = _sim("--vehicles", "3", "--duration", "0.2", "--payload-g", "0,10,20", "--mavlink", "udpout:127.0.0.1:24540",
             "--gcs", "udpout:127.0.0.1:24550")
    assert r.returncode == 0, r.stderr
    assert "3 PX4-like vehicles" in r.stdout and "vehicle 3/1 on udpout:127.0.0.1:24542" in r.stdout
    assert "payload 20 g" in r.stdout
    for argv, msg in ((("--vehicles", "0"), "must be an integer > 0"),
                      (("--vehicles", "2", "--payload-g", "1,2,3"), "3 values for 2 vehicles"),
                      (("--payload-g", "1,2"), "a list needs --vehicles"),
                      (("--vehicles", "2", "--payload-g", "1,abc"), "not a number"),
                      (("--vehicles", "11", "--gcs", "udpout:127.0.0.1:14550"), "port clash"),
                      (("--vehicles", "2", "--spawn", "[[0,0]]"), "1 positions for 2"),
                      (("--vehicles", "2", "--mavlink", "/dev/ttyUSB0"), "serial")):
        r = _sim(*argv, "--duration", "0.1")
        assert r.returncode == 2, (argv, r.stdout, r.stderr)
        assert msg in r.stderr, (argv, r.stderr)


def test_single_vehicle_sim_is_unchanged():
    r = _sim("--duration", "0.1", "--mavlink", "udpout:127.0.0.1:24560")
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("fxt sim: vehicle 1/1 (PX4-like quadrotor)")


# ---- formations ---------------------------------------------------------------------------------

def test_formation_slots_and_vehicle_references():
    assert formation_slots("line", 3, 2.0) == [(0.0, -2.0), (0.0, 0.0), (0.0, 2.0)]
    circle = formation_slots("circle", 6, 1.5)
    assert math.dist(circle[0], circle[1]) == pytest.approx(1.5)
    grid = formation_slots("grid", 4, 2.0)
    assert sorted(grid) == [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)]
    with pytest.raises(ValueError, match="spacing"):
        formation_slots("line", 2, 0.0)
    rot = load_scenario("formation-rotate")
    slot = (0.0, 2.0)
    s = vehicle_scenario(rot, slot, slot, payload_g=20.0)
    assert s.payload_g_at(0.0) == 20.0
    r0, r1 = s.references.sample(0.0), s.references.sample(12.0)  # before and after the 90 deg turn
    assert (r0.x.pos, r0.y.pos) == pytest.approx((0.0, 0.0))
    assert (r1.x.pos, r1.y.pos) == pytest.approx((-2.0, -2.0))  # slot (0, 2) turned to (-2, 0), minus spawn
    # the feed-forward is the derivative of the position
    t, h = 8.0, 1e-5
    d = (s.references.sample(t + h).x.pos - s.references.sample(t - h).x.pos) / (2 * h)
    assert s.references.sample(t).x.vel == pytest.approx(d, rel=1e-4)
    moved = vehicle_scenario(load_scenario("formation-translate"), slot, (0.0, 0.0))
    assert moved.references.sample(10.0).x.pos == pytest.approx(2.0)
    assert moved.references.sample(10.0).y.pos == pytest.approx(2.0)


def test_fleet_plan_refuses_bad_input():
    for kwargs, match in (({"vehicles": 0}, "--vehicles"), ({"vehicles": 2, "payloads_g": (1.0, 2.0, 3.0)}, "3 values"),
                          ({"vehicles": 2, "formation": "vee"}, "--formation"),
                          ({"vehicles": 2, "spawn_ne": ((0.0, 0.0),)}, "1 positions"),
                          ({"vehicles": 2, "first_system_id": 254}, "within 1..254"),
                          ({"vehicles": 2, "spacing_m": 0.01}, "spacing")):
        with pytest.raises(ValueError, match=match):
            FleetPlan(**kwargs)


def _fly(*argv, timeout=60):
    return subprocess.run([sys.executable, "-m", "gcs", "fly", *argv], capture_output=True, text=True, timeout=timeout)


def test_fxt_fly_fleet_flags_refuse_bad_input():
    for argv, msg in ((("--sim", "--vehicles", "2", "--payload-g", "0,10,20"), "3 values for 2 vehicles"),
                      (("--sim", "--payload-g", "0,10"), "a list needs fly --vehicles"),
                      (("--sim", "--formation", "grid"), "--formation is for a fleet flight"),
                      (("--sim", "--vehicles", "2", "--sysid", "3"), "systems 1..N"),
                      (("--sim", "--vehicles", "2", "--spawn", "[[0,0]]"), "1 positions for 2"),
                      (("--sim", "--vehicles", "0"), "must be an integer > 0"),
                      (("--sim", "--vehicles", "2", "--payload-schedule", "0:0,5:30"), "--payload-schedule is for one")):
        r = _fly(*argv)
        assert r.returncode == 2, (argv, r.stdout, r.stderr)
        assert msg in r.stderr, (argv, r.stderr)


# ---- a fleet flight in lockstep ------------------------------------------------------------------

def test_three_vehicle_lockstep_fleet_flight_reports_each_vehicle_and_the_worst_case():
    scenario = load_scenario("formation-translate")
    from dataclasses import replace

    scenario = replace(scenario, duration_s=10.0)  # the move north (4-9 s) and a second of hold
    opts = FlightOptions(sim=True, lockstep=True, verbose=False, noise=1.0)
    plan = FleetPlan(vehicles=3, formation="line", spacing_m=2.0, payloads_g=(0.0, 10.0, 20.0))
    out = run(fly_fleet_async(scenario, opts, plan), timeout=240)
    s = json.loads(json.dumps(out.summary(), allow_nan=False))
    f, vs = s["fleet"], s["vehicles"]
    # every flight completes; on a loaded machine a lockstep landing can climb > 0.1 m after LAND (the
    # same happens to a single `fxt fly --sim --lockstep`), which grades the flight degraded (exit 4)
    assert f["outcome"] in ("ok", "degraded") and f["exit_code"] in (0, 4) and out.exit_code == f["exit_code"]
    assert f["outcome"] == ("degraded" if any(v["outcome"] == "degraded" for v in vs) else "ok")
    assert [v["system_id"] for v in vs] == [1, 2, 3]
    assert [v["payload_g"] for v in vs] == [0.0, 10.0, 20.0]
    assert [v["slot_ne_m"] for v in vs] == [[0.0, -2.0], [0.0, 0.0], [0.0, 2.0]]
    for v in vs:
        assert v["failure"] is None and v["flown_s"] == pytest.approx(10.0, abs=0.05), v
        assert v["altitude"]["rms_m"] < 0.05
        assert v["position"]["xy_rms_m"] < 0.10
        assert v["loop"]["mode"] == "lockstep" and v["loop"]["periods"] > 1000
    # the fleet's worst case is the largest per-vehicle figure, with its vehicle
    worst = f["worst"]["altitude_rms_m"]
    assert worst["value"] == max(v["altitude"]["rms_m"] for v in vs)
    assert worst["system_id"] == max(vs, key=lambda v: v["altitude"]["rms_m"])["system_id"]
    # the formation held while translating: neighbours stay ~2 m apart
    assert f["distance_samples"] > 50
    assert 1.7 < f["min_separation_m"] <= 2.05
    # the formation error is taken at common instants while every vehicle flies the scenario (one
    # sample per 50 ms of its 10 s): mismatched instants gave 40-140 mm, and the landings (each vehicle
    # lands when its own flight ends, in lockstep at different vehicle times) up to 220 mm
    assert 190 <= f["formation_samples"] <= 201 and f["formation_samples"] < f["distance_samples"]
    assert f["formation_error_rms_m"] < 0.01 and f["formation_error_max_m"] < 0.03  # ~5 / 15 mm


def test_tui_and_campaign_fleet_flags_refuse_bad_input(tmp_path):
    for argv, msg in ((("tui", "--sim", "--vehicles", "2", "--payload-g", "1,2,3"), "3 values for 2 vehicles"),
                      (("tui", "--vehicles", "2", "--payload-g", "10"), "--payload-g needs --sim"),
                      (("tui", "--sim", "--payload-g", "10"), "--payload-g is for --sim --vehicles N"),
                      (("campaign", "--preset", "smoke", "--vehicles", "2", "--out", str(tmp_path / "c")),
                       "--vehicles needs --mavlink")):
        r = subprocess.run([sys.executable, "-m", "gcs", *argv], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, (argv, r.stdout, r.stderr)
        assert msg in r.stderr, (argv, r.stderr)


def test_campaign_groups_only_payload_variants_over_mavlink():
    from gcs.campaign.fleet import fleet_groups
    from gcs.campaign.presets import FlightTask

    def task(i, payload, transport="mavlink", controller="fxt", family="step"):
        return FlightTask(task_id=f"t{i}", group="g", family=family, scenario=family, controller=controller,
                          payload_g=payload, payload_schedule=((0.0, payload),), transport=transport)

    tasks = [task(0, 0.0), task(1, 10.0), task(2, 20.0), task(3, 30.0), task(4, 0.0, controller="pid"),
             task(5, 10.0, transport="inprocess"), task(6, 0.0, family="hover")]
    groups, others = fleet_groups(tasks, 3)
    assert groups == [[0, 1, 2]]  # 3 at most; the fourth payload alone is a single flight
    assert others == [3, 4, 5, 6]

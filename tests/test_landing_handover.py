"""The hand-over to the vehicle's own LAND (issue 16): PX4 starts its LAND descent from its
measured acceleration, which scatters by ~0.9 m/s^2 on PX4 SIH even at a steady thrust; handed
over from a hover it climbed 0.15-1.1 m. fxt hands LAND over in the middle of a quintic descent
(up to 0.7 m/s down, the law not pushing up), measures the climb after the request
(``landing.climb_m``) and judges it (> 0.1 m: degraded)."""

from __future__ import annotations

import pytest

from controllers.verdict import QualityLimits, judge
from gcs.flight.headless import fly_async
from gcs.flight.options import FlightOptions
from gcs.scenarios import scenario_from_dict
from sim_vehicle.mavlink_server import SimServer, SimServerConfig

HOVER = scenario_from_dict({
    "name": "hover-from-ground", "duration_s": 6.0, "start": "ground", "metrics_from_s": 3.0,
    "references": {"x": 0.0, "y": 0.0, "yaw": 0.0,
                   "h": {"initial": 0.0, "segments": [{"type": "quintic", "t0": 0.0, "t1": 2.0, "to": 1.0}]}},
})


def test_a_climb_after_land_beyond_the_limit_is_a_degraded_flight():
    limits = QualityLimits()
    assert judge({"landing": {"climb_m": 0.05}}, limits).outcome == "ok"
    v = judge({"landing": {"climb_m": 0.72}}, limits)
    assert v.outcome == "degraded" and v.reasons == ("climb after LAND 0.72 m > 0.1 m",)
    assert judge({"landing": {"climb_m": None}}, limits).outcome == "ok"  # no LAND: nothing to judge


@pytest.mark.realtime
@pytest.mark.timeout(90)
async def test_land_is_handed_over_descending_and_the_vehicle_does_not_climb():
    server = SimServer(SimServerConfig(mavlink_url="udpin:127.0.0.1:0"))
    await server.start()
    try:
        url = f"udpout:127.0.0.1:{server.local_addresses[0][1]}"
        out = await fly_async(HOVER, FlightOptions(connect_url=url, verbose=False, accept_degraded=True))
    finally:
        await server.stop()
    assert out.exit_code == 0, out.reason
    landing = out.result.summary()["landing"]
    assert 0.3 <= landing["descent_m_s"] <= 0.85, landing  # handed over in the descent (up to 0.7 m/s)
    assert landing["climb_m"] < 0.02, landing
    assert not server.vehicle.crashed and not server.commander.armed

"""Altitudes above the take-off point when the vehicle's height estimate on the ground is off the
origin (PX4 SIH's drifts by metres on the ground after ~15 min of flights: ULog, estimate -2.31 m,
truth 0.002 m). Flown against the origin, a 1 m hover from such a vehicle is a descent into the
ground; PX4 then lands and disarms it."""

from __future__ import annotations

import pytest

import sim_vehicle.streams as streams
from gcs.flight.headless import fly_async
from gcs.flight.options import FlightOptions
from gcs.scenarios import scenario_from_dict
from link.transport import mavlink
from sim_vehicle.mavlink_server import SimServer, SimServerConfig

HOVER = scenario_from_dict({
    "name": "hover-from-ground", "duration_s": 6.0, "start": "ground", "metrics_from_s": 3.0,
    "references": {"x": 0.0, "y": 0.0, "yaw": 0.0,
                   "h": {"initial": 0.0, "segments": [{"type": "quintic", "t0": 0.0, "t1": 2.0, "to": 1.0}]}},
})
DRIFT_M = 2.3  # the estimate says 2.3 m up while the vehicle sits on the ground


@pytest.mark.timeout(90)
async def test_a_drifted_height_estimate_on_the_ground_flies_altitudes_above_the_take_off_point(monkeypatch):
    def drifted(ms, est):
        return mavlink.MAVLink_local_position_ned_message(ms, est.x_m, est.y_m, est.z_m - DRIFT_M,
                                                          est.vx_m_s, est.vy_m_s, est.vz_m_s)

    monkeypatch.setattr(streams, "local_position", drifted)
    server = SimServer(SimServerConfig(mavlink_url="udpin:127.0.0.1:0", lockstep=True))
    await server.start()
    heights = []
    try:
        url = f"udpout:127.0.0.1:{server.local_addresses[0][1]}"
        said = []
        import gcs.flight.headless as headless
        monkeypatch.setattr(headless, "_say", lambda opts, text: said.append(text))
        accept = server._accept_setpoint

        def spy():
            accept()
            heights.append(-server.vehicle.body.position_ned_m[2])

        server._accept_setpoint = spy
        out = await fly_async(HOVER, FlightOptions(connect_url=url, lockstep=True, verbose=False))
    finally:
        await server.stop()
    assert out.exit_code == 0, out.reason
    assert any("altitude estimate on the ground is 2.30 m" in t for t in said), said
    assert max(heights) == pytest.approx(1.0, abs=0.05)  # the true vehicle hovered 1 m above ground
    assert out.result.summary()["altitude"]["rms_m"] < 0.005

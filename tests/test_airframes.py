"""Flying the emulator's other airframe (``fxt sim --vehicle px4-sih``, PX4 SITL's 1 kg SIH quad) with
``fxt fly``: the app must take the thrust scale from the vehicle's hover thrust and the tuning of the
airframe, not the Mambo's (with SIM_THR_MAX_N = 20 N and the Mambo's 69 g it commanded 3 % thrust)."""

from __future__ import annotations

import asyncio
from dataclasses import replace

from gcs.flight.headless import fly_async
from gcs.flight.options import FlightOptions
from gcs.scenarios import load_scenario


def test_fly_on_the_px4_sih_airframe_uses_its_hover_thrust_and_tuning():
    scenario = replace(load_scenario("hover"), duration_s=6.0)
    opts = FlightOptions(sim=True, lockstep=True, verbose=False, noise=1.0, sim_extra_args=("--vehicle", "px4-sih"))
    out = asyncio.run(asyncio.wait_for(fly_async(scenario, opts), 180))
    s = out.result.summary()
    v = s["vehicle"]
    assert v["tuning"]["name"] == "px4-sih"
    assert "MPC_THR_HOVER" in v["thrust_scale_source"] and "another airframe" in v["thrust_scale_source"]
    assert out.exit_code == 0 and s["outcome"] == "ok", s["reasons"]
    assert s["altitude"]["rms_m"] < 0.01 and s["yaw"]["rms_deg"] < 1.0


def test_the_px4_sih_airframe_holds_the_yaw_step_overshoot_target():
    # the emulator's px4-sih airframe reproduces PX4 SITL's yaw step (tests/test_sitl_fixtures.py):
    # with the yaw law 4x slower and its full integral it overshot 18.4 % (PX4 SITL 16-18.5 %);
    # the px4-sih tuning's 3x and half ki give 11.5 % (PX4 SITL: FxT 6.8 %, PID 11.3 %)
    opts = FlightOptions(sim=True, lockstep=True, verbose=False, noise=1.0, sim_extra_args=("--vehicle", "px4-sih"),
                         accept_degraded=True)
    out = asyncio.run(asyncio.wait_for(fly_async(load_scenario("yaw-step"), opts), 240))
    s = out.result.summary()
    assert s["vehicle"]["tuning"]["name"] == "px4-sih"
    assert s["yaw"]["overshoot_pct"] < 15.0 and abs(s["yaw"]["sse_deg"]) < 0.3
    assert out.exit_code == 0 and s["outcome"] == "ok", s["reasons"]

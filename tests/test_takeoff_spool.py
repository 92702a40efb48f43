"""Take-off on an autopilot that holds a landed vehicle while it spools up (ArduCopter: the motors stay
shut down ARMING_DELAY_SEC = 2 s after arming, then MOT_SPOOL_TIME twice; SITL lifts off 2.55 s
after arming). The altitude law must start with the vehicle free, for air-start scenarios too: started
at arming it wound up against the held vehicle, and ArduCopter SITL overshot a 1 m climb by 0.41 and
0.69 m (the emulator's ArduPilot personality: 0.21 m)."""

from __future__ import annotations

import asyncio
from dataclasses import replace

from gcs.flight.headless import fly_async
from gcs.flight.options import FlightOptions
from gcs.scenarios import load_scenario


def _fly(name: str, **kw):
    scenario = replace(load_scenario(name), duration_s=6.0)
    opts = FlightOptions(sim=True, lockstep=True, verbose=False, noise=1.0, personality="ardupilot", **kw)
    return asyncio.run(asyncio.wait_for(fly_async(scenario, opts), 180))


def test_an_air_start_climb_on_a_spooling_autopilot_does_not_overshoot():
    out = _fly("hover")
    s = out.result.summary()
    t = s["takeoff"]
    assert t["target_m"] == 1.0
    assert t["overshoot_m"] < 0.03, t
    assert out.exit_code == 0 and s["outcome"] == "ok", s["reasons"]


def test_the_takeoff_overshoot_is_judged():
    # the verdict reads the take-off block: a flight whose climb overshot is degraded
    from gcs.flight.quality import flight_verdict

    out = _fly("hover")
    metrics = dict(out.result.metrics)
    metrics["takeoff"] = dict(metrics["takeoff"], overshoot_m=0.21)
    v = flight_verdict(metrics, out.result.scenario, None)
    assert v.outcome == "degraded" and any("take-off overshoot" in r for r in v.reasons)

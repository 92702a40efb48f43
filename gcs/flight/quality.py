"""The quality limits each scenario is judged against (controllers.verdict), and the verdict of a
flight's summary.

Defaults are the targets a good flight meets on the bundled emulator and on PX4/ArduPilot SITL
(issue 16): altitude rms <= 10 mm and max <= 40 mm, yaw rms <= 1 deg, thrust saturated < 1 % of the
time, no thrust or yaw limit cycle, every scenario step settled. A scenario whose protocol makes a
check meaningless switches it off by name (a raw step is a large altitude error by design).
"""

from __future__ import annotations

from typing import Any, Mapping

from controllers.verdict import QualityLimits, Verdict, judge
from gcs.scenarios import Scenario

DEFAULT_LIMITS = QualityLimits()

# Scenario name -> overrides (QualityLimits field names; None switches a check off).
_BUILTIN: dict[str, dict[str, Any]] = {
    # a raw 0.5 m altitude step: the error is the step itself, and the thrust saturates while it climbs
    "step": {"altitude_rms_m": None, "altitude_max_m": None, "thrust_saturation_duty": 0.10},
    # a raw 0.5 rad yaw step: the yaw error is the step itself, and its decay (a few seconds on a
    # slow autopilot yaw, ArduCopter SITL: 2.1 deg at 0.1 Hz) reads as low-frequency power
    "yaw-step": {"yaw_rms_deg": None, "yaw_max_deg": None, "yaw_cycle_deg": 5.0},
    "hover": {"altitude_rms_m": 0.005},
}


def limits_for(scenario: Scenario) -> QualityLimits:
    """The limits ``scenario`` is judged against: the defaults with the scenario's overrides (a
    scenario file's ``"quality"`` object, else the built-in table above)."""
    own = getattr(scenario, "quality", None)
    overrides: Mapping[str, Any] = own if own else _BUILTIN.get(scenario.name, {})
    return DEFAULT_LIMITS.with_overrides(overrides)


def flight_verdict(metrics: Mapping[str, Any], scenario: Scenario, failure: str | None) -> Verdict:
    """ok / degraded / failed for a flight's metrics (``failure``: why it did not complete)."""
    return judge(metrics, limits_for(scenario), failure)

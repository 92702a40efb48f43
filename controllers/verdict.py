"""Flight-quality verdict: ok / degraded / failed, with the reasons.

A flight that ends without a crash is not automatically good: on PX4 SITL the first round's app
reported "ok" with 37 deg rms yaw and the thrust banging 0 <-> 100 % (issue 16). ``judge`` reads a
flight's metrics (the dict of ``gcs.flight_metrics.compute_flight_metrics``) against
``QualityLimits`` and returns a ``Verdict``:

* failed   the flight did not complete (``failure`` given: crashed, diverged, link lost, ...);
* degraded it completed, but at least one limit was exceeded (each reason names the metric,
  its value and the limit);
* ok       every check that applies passed.

Limits are per scenario (a raw step saturates the thrust by design, a yaw step has a large yaw
rms by definition): a scenario file may carry a ``"quality"`` object whose keys are the field
names below; ``None`` (JSON null) switches a check off. Metrics that are None (not measured,
e.g. no step event) skip their check.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from controllers.metrics import dominant_oscillation

OK = "ok"
DEGRADED = "degraded"
FAILED = "failed"


# Reference-driven thrust changes live below these (the `sine` scenario's 0.2 Hz: 0.025 of full
# thrust): a limit cycle of the loop sits above.
THRUST_CYCLE_MIN_HZ = 0.5
YAW_CYCLE_MIN_HZ = 0.1


def _limit(name: str, value: Any) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ValueError(f"quality limit {name} must be a finite number >= 0 or null, got {value!r}")
    return float(value)


@dataclass(frozen=True, slots=True)
class QualityLimits:
    """Limits of a good flight; None disables a check. Units in the names.

    altitude_rms_m, altitude_max_m     |e_h| over the metrics window (m).
    altitude_overshoot_pct             overshoot of the scenario's altitude step (%).
    yaw_rms_deg, yaw_max_deg           |e_yaw| over the window (deg).
    yaw_overshoot_pct                  overshoot of the scenario's yaw step (%).
    thrust_saturation_duty             share of the window's samples with the thrust saturated (0..1).
    thrust_cycle_norm                  amplitude of the strongest sustained thrust oscillation at
                                       >= THRUST_CYCLE_MIN_HZ (normalised thrust, 0..1): a limit
                                       cycle (PX4 SITL with 30 Hz position samples: 0.64 at 2.2 Hz;
                                       the literal sgn law: 0.42 at 10 Hz; the emulator's sat law:
                                       <= 0.006).
    yaw_cycle_deg                      amplitude of the strongest sustained yaw-error oscillation at
                                       >= YAW_CYCLE_MIN_HZ (deg): a yaw limit cycle (PX4 SITL: ~60 at
                                       0.28 Hz; the emulator's yaw step transient: 0.8).
    require_settled                    a scenario step event must settle (2 % band) in its window.
    land_climb_m                       climb after LAND was requested (m; ``landing.climb_m``): PX4
                                       starts its descent from the measured acceleration.
    estimate_jump_m, estimate_jump_h_m the vehicle's height / horizontal position estimate moved
                                       beyond its own velocity's integral over 1 s while the
                                       scenario flew (m; ``estimate.scenario_max_jump_m`` /
                                       ``scenario_max_jump_h_m``): an estimator reset or fault the
                                       error metrics cannot see (a GPS-aided horizontal estimate
                                       is corrected by tens of cm: 1 m). The take-off's are only
                                       reported: PX4 SITL corrects its height by 0.15-0.6 m there.
    takeoff_overshoot_m                how far the take-off climb before an air-start scenario
                                       went past its final height (m; ``takeoff.overshoot_m``).
    """

    altitude_rms_m: float | None = 0.010
    altitude_max_m: float | None = 0.040
    altitude_overshoot_pct: float | None = 35.0
    yaw_rms_deg: float | None = 1.0
    yaw_max_deg: float | None = None
    yaw_overshoot_pct: float | None = 15.0
    thrust_saturation_duty: float | None = 0.01
    thrust_cycle_norm: float | None = 0.05
    yaw_cycle_deg: float | None = 2.0
    require_settled: bool = True
    land_climb_m: float | None = 0.10
    estimate_jump_m: float | None = 0.25
    estimate_jump_h_m: float | None = 1.0
    takeoff_overshoot_m: float | None = 0.10

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name != "require_settled":
                _limit(f.name, getattr(self, f.name))
        if not isinstance(self.require_settled, bool):
            raise ValueError(f"quality require_settled must be true or false, got {self.require_settled!r}")

    def with_overrides(self, overrides: Mapping[str, Any]) -> "QualityLimits":
        """These limits with a scenario's ``"quality"`` object applied (unknown keys: ValueError)."""
        if not isinstance(overrides, Mapping):
            raise ValueError(f"quality must be an object, got {type(overrides).__name__}")
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ValueError(f"unknown quality key(s) {', '.join(unknown)}; known: {', '.join(sorted(names))}")
        return dataclasses.replace(self, **dict(overrides))

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True, slots=True)
class Verdict:
    """outcome: ok / degraded / failed; reasons: one sentence per failed check (empty when ok)."""

    outcome: str
    reasons: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return self.outcome == OK


def oscillations(t_s, thrust_norm, e_yaw_rad) -> dict[str, float | None]:
    """The ``oscillation`` block of a flight's metrics, over the samples given (the metrics window).

    thrust_hz / thrust_amplitude_norm: the strongest thrust oscillation at >= THRUST_CYCLE_MIN_HZ;
    yaw_hz / yaw_amplitude_deg: the strongest yaw-error oscillation at >= YAW_CYCLE_MIN_HZ (the
    error wrapped to +-180 deg first). None where the log is too short.
    """
    e = np.degrees(np.arctan2(np.sin(np.asarray(e_yaw_rad, float)), np.cos(np.asarray(e_yaw_rad, float))))
    f_t, a_t = dominant_oscillation(t_s, thrust_norm, THRUST_CYCLE_MIN_HZ)
    f_y, a_y = dominant_oscillation(t_s, e, YAW_CYCLE_MIN_HZ)

    def clean(x: float) -> float | None:
        return float(x) if math.isfinite(x) else None

    return {"thrust_hz": clean(f_t), "thrust_amplitude_norm": clean(a_t),
            "yaw_hz": clean(f_y), "yaw_amplitude_deg": clean(a_y)}


def _get(metrics: Mapping[str, Any], *path: str) -> float | None:
    node: Any = metrics
    for key in path:
        if not isinstance(node, Mapping) or key not in node:
            return None
        node = node[key]
    if isinstance(node, bool) or not isinstance(node, (int, float)) or not math.isfinite(node):
        return None
    return float(node)


# (metric path, limit field, unit label, scale from the metric's unit to the label's)
_CHECKS: tuple[tuple[tuple[str, ...], str, str, float], ...] = (
    (("altitude", "rms_m"), "altitude_rms_m", "mm", 1e3),
    (("altitude", "max_abs_m"), "altitude_max_m", "mm", 1e3),
    (("altitude", "overshoot_pct"), "altitude_overshoot_pct", "%", 1.0),
    (("yaw", "rms_deg"), "yaw_rms_deg", "deg", 1.0),
    (("yaw", "max_abs_deg"), "yaw_max_deg", "deg", 1.0),
    (("yaw", "overshoot_pct"), "yaw_overshoot_pct", "%", 1.0),
    (("thrust_saturation_duty",), "thrust_saturation_duty", "% of the time", 100.0),
    (("oscillation", "thrust_amplitude_norm"), "thrust_cycle_norm", "% thrust", 100.0),
    (("oscillation", "yaw_amplitude_deg"), "yaw_cycle_deg", "deg", 1.0),
    (("landing", "climb_m"), "land_climb_m", "m", 1.0),
    (("estimate", "scenario_max_jump_m"), "estimate_jump_m", "m", 1.0),
    (("estimate", "scenario_max_jump_h_m"), "estimate_jump_h_m", "m", 1.0),
    (("takeoff", "overshoot_m"), "takeoff_overshoot_m", "m", 1.0),
)

_NAMES = {
    "altitude_rms_m": "altitude rms", "altitude_max_m": "altitude max |e|",
    "altitude_overshoot_pct": "altitude overshoot", "yaw_rms_deg": "yaw rms",
    "yaw_max_deg": "yaw max |e|", "yaw_overshoot_pct": "yaw overshoot",
    "thrust_saturation_duty": "thrust saturated", "thrust_cycle_norm": "thrust limit cycle",
    "yaw_cycle_deg": "yaw limit cycle", "land_climb_m": "climb after LAND",
    "estimate_jump_m": "height estimate jump", "estimate_jump_h_m": "horizontal position estimate jump",
    "takeoff_overshoot_m": "take-off overshoot",
}


def judge(metrics: Mapping[str, Any], limits: QualityLimits, failure: str | None = None) -> Verdict:
    """The verdict of one flight (see the module docstring).

    ``failure`` is why the flight did not complete (None if it did); it makes the verdict failed
    whatever the metrics say. The thrust/yaw limit-cycle checks read the ``oscillation`` block
    (``thrust_hz``, ``thrust_amplitude_norm``, ``yaw_hz``, ``yaw_amplitude_deg``).
    """
    if failure:
        return Verdict(FAILED, (str(failure),))
    reasons: list[str] = []
    for path, field_name, unit, scale in _CHECKS:
        limit = getattr(limits, field_name)
        value = _get(metrics, *path)
        if limit is None or value is None or not value > limit:
            continue
        text = f"{_NAMES[field_name]} {value * scale:.3g} {unit} > {limit * scale:.3g} {unit}"
        freq = _get(metrics, "oscillation", "thrust_hz" if field_name == "thrust_cycle_norm" else "yaw_hz")
        if field_name in ("thrust_cycle_norm", "yaw_cycle_deg") and freq is not None:
            text += f" at {freq:.2f} Hz"
        reasons.append(text)
    if limits.require_settled:
        for axis in ("altitude", "yaw"):
            block = metrics.get(axis) if isinstance(metrics, Mapping) else None
            # overshoot_pct is measured only when the scenario has a step event on the axis
            if isinstance(block, Mapping) and block.get("overshoot_pct") is not None and block.get("settle_s") is None:
                reasons.append(f"{axis} step did not settle (2 % band) in its window")
    return Verdict(DEGRADED if reasons else OK, tuple(reasons))

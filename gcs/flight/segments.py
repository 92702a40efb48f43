"""Reference segments flown between scenarios: the take-off climb and the C^2 transitions from a
hold to a scenario's start (quintic moves of every axis)."""

from __future__ import annotations

import math

from controllers.references import AxisTrajectory, QuinticStep, ReferenceTrajectory
from controllers.types import AxisRef, Reference, wrap_angle
from gcs.scenarios import Scenario, scenario_from_dict


TAKEOFF_S = 3.0  # quintic climb (air-start scenarios, and the take-off action)
TAKEOFF_SETTLE_S = 2.0  # hold after a scenario's climb before its t = 0
HOVER_ALT_M = 1.0  # the take-off action's altitude
TRANSITION_MIN_S = 1.0
TRANSITION_SPEED_M_S = 0.5  # peak reference speed of a transition (quintic peak = 1.875 delta / T)
TRANSITION_YAW_RATE_RAD_S = math.radians(60.0)


def takeoff_scenario(target: Scenario) -> Scenario:
    """A ground-start climb to the target scenario's first reference, flown before an air-start scenario."""
    ref0 = target.references.sample(0.0)
    h0 = ref0.h.pos
    return scenario_from_dict({
        "name": f"takeoff-for-{target.name}",
        "description": "climb to the scenario's start",
        "duration_s": TAKEOFF_S + TAKEOFF_SETTLE_S,
        "start": "ground",
        "payload_schedule": [[0.0, target.payload_g_at(0.0)]],
        "metrics_from_s": 0.0,
        "references": {
            "x": ref0.x.pos, "y": ref0.y.pos,
            "h": {"initial": 0.0, "segments": [{"type": "quintic", "t0": 0.0, "t1": TAKEOFF_S, "to": h0}]},
            "yaw": ref0.yaw.pos,
        },
    })


def _move(a: float, b: float, duration_s: float) -> AxisTrajectory:
    return AxisTrajectory(a, (QuinticStep(0.0, duration_s, b - a),) if b != a else ())


def move_references(start: Reference, target: Reference, duration_s: float) -> ReferenceTrajectory:
    """C^2 quintic moves of every axis from ``start`` to ``target`` (positions) over ``duration_s``;
    yaw takes the short way round (the controller wraps the error, so 2 pi apart is the same)."""
    yaw_to = start.yaw.pos + wrap_angle(target.yaw.pos - start.yaw.pos)
    return ReferenceTrajectory(
        x=_move(start.x.pos, target.x.pos, duration_s), y=_move(start.y.pos, target.y.pos, duration_s),
        h=_move(start.h.pos, target.h.pos, duration_s), yaw=_move(start.yaw.pos, yaw_to, duration_s),
    )


def transition_time_s(start: Reference, target: Reference) -> float:
    """Duration of a move that keeps the quintic's peak speed within the transition limits."""
    dxy = math.hypot(target.x.pos - start.x.pos, target.y.pos - start.y.pos)
    dh = abs(target.h.pos - start.h.pos)
    dyaw = abs(wrap_angle(target.yaw.pos - start.yaw.pos))
    return max(TRANSITION_MIN_S, 1.875 * max(dxy, dh) / TRANSITION_SPEED_M_S,
               1.875 * dyaw / TRANSITION_YAW_RATE_RAD_S)


def hold_reference(ref: Reference) -> Reference:
    """The same positions, at rest."""
    return Reference(AxisRef(ref.x.pos), AxisRef(ref.y.pos), AxisRef(ref.h.pos), AxisRef(ref.yaw.pos))


def takeoff_references(start: Reference, alt_m: float, duration_s: float = TAKEOFF_S) -> ReferenceTrajectory:
    """Climb from ``start`` (h clamped at the ground) to ``alt_m`` over ``duration_s``, x, y and yaw held."""
    return ReferenceTrajectory(x=_move(start.x.pos, start.x.pos, duration_s),
                               y=_move(start.y.pos, start.y.pos, duration_s),
                               h=_move(max(start.h.pos, 0.0), float(alt_m), duration_s),
                               yaw=_move(start.yaw.pos, start.yaw.pos, duration_s))

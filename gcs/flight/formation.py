"""Formations of a fleet flight (issue 15): the slots of a line, grid or circle, and each vehicle's
references in its own local frame.

The fleet frame is NED with its origin at the formation's centre at t = 0. Vehicle i has a slot
``o_i`` (N, E, m) and spawned at ``s_i`` (the origin of its local frame, as a PX4 EKF origin at
boot). The scenario's x/y references move the formation's centre c(t); its optional
``formation_rotation`` turns the formation by theta(t) about the centre. So vehicle i flies, in its
own frame::

    p_i(t) = c(t) + R(theta(t)) o_i - s_i

with the velocity and acceleration of that motion (the feed-forward). Altitude and yaw are the
scenario's. The fleet's vehicles spawn in their slots with ``fxt fly --sim``, so p_i(0) = c(0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from controllers.envelope import FlightEnvelope, check_trajectory
from controllers.references import AxisTrajectory, ReferenceTrajectory
from controllers.types import AxisRef, Reference
from gcs.scenarios import Scenario, ScenarioError

__all__ = ["FORMATIONS", "formation_slots", "FormationReference", "vehicle_scenario", "nominal_distances"]

FORMATIONS = ("line", "grid", "circle")
_ZERO = AxisTrajectory()


def formation_slots(kind: str, n: int, spacing_m: float) -> list[tuple[float, float]]:
    """N slots (north, east, m), neighbours ``spacing_m`` apart, centred on 0: a ``line`` to the east,
    a ``grid`` (rows of ceil(sqrt N) to the east, one row behind the other to the north) or a
    ``circle``."""
    if kind not in FORMATIONS:
        raise ValueError(f"formation must be one of {', '.join(FORMATIONS)}, got {kind!r}")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"a formation needs at least one vehicle, got {n!r}")
    if not (isinstance(spacing_m, (int, float)) and math.isfinite(spacing_m) and 0.2 <= spacing_m <= 50):
        raise ValueError(f"--spacing must be in [0.2, 50] m, got {spacing_m!r}")
    if kind == "line":
        pts = [(0.0, i * spacing_m) for i in range(n)]
    elif kind == "grid":
        cols = math.ceil(math.sqrt(n))
        pts = [(float(i // cols) * spacing_m, float(i % cols) * spacing_m) for i in range(n)]
    else:
        if n == 1:
            return [(0.0, 0.0)]
        r = spacing_m / (2.0 * math.sin(math.pi / n))
        return [(r * math.cos(2 * math.pi * i / n), r * math.sin(2 * math.pi * i / n)) for i in range(n)]
    cn = sum(p[0] for p in pts) / n
    ce = sum(p[1] for p in pts) / n
    return [(p[0] - cn, p[1] - ce) for p in pts]


def nominal_distances(slots: list[tuple[float, float]]) -> dict[tuple[int, int], float]:
    """Pairwise slot distances (m): what a rigid formation keeps."""
    return {(i, j): math.dist(slots[i], slots[j]) for i in range(len(slots)) for j in range(i + 1, len(slots))}


@dataclass(frozen=True)
class FormationReference(ReferenceTrajectory):
    """A vehicle's references in its local frame: the scenario's (``x``/``y`` = the formation centre)
    plus its slot turned by ``rotation`` (rad), minus its spawn point (module docstring)."""

    slot_ne: tuple[float, float] = (0.0, 0.0)
    spawn_ne: tuple[float, float] = (0.0, 0.0)
    rotation: AxisTrajectory = _ZERO

    def sample(self, t: float) -> Reference:
        cx = self.x.sample(t)
        cy = self.y.sample(t)
        th = self.rotation.sample(t)
        c, s = math.cos(th.pos), math.sin(th.pos)
        on, oe = self.slot_ne
        rn, re = c * on - s * oe, s * on + c * oe  # R(theta) o
        w, dw = th.vel, th.acc
        # d/dt R o = w J R o; d2/dt2 = dw J R o - w^2 R o  (J: +90 deg)
        vn, ve = -w * re, w * rn
        an, ae = -dw * re - w * w * rn, dw * rn - w * w * re
        return Reference(AxisRef(cx.pos + rn - self.spawn_ne[0], cx.vel + vn, cx.acc + an),
                         AxisRef(cy.pos + re - self.spawn_ne[1], cy.vel + ve, cy.acc + ae),
                         self.h.sample(t), self.yaw.sample(t))


def vehicle_scenario(scenario: Scenario, slot_ne: tuple[float, float], spawn_ne: tuple[float, float],
                     payload_g: float | None = None, envelope: FlightEnvelope | None = None) -> Scenario:
    """``scenario`` as flown by the vehicle in ``slot_ne`` that spawned at ``spawn_ne`` (fleet frame,
    m), with ``payload_g`` on board from take-off (None: the scenario's schedule). ScenarioError when
    the vehicle's references leave the flight envelope."""
    r = scenario.references
    rotation = scenario.formation_rotation or _ZERO
    refs = FormationReference(x=r.x, y=r.y, h=r.h, yaw=r.yaw, slot_ne=tuple(map(float, slot_ne)),
                              spawn_ne=tuple(map(float, spawn_ne)), rotation=rotation)
    changes: dict = {"references": refs}
    if payload_g is not None:
        changes["payload_schedule"] = ((0.0, float(payload_g)),) + tuple(
            (t, g) for t, g in scenario.payload_schedule if t > 0.0)
    out = replace(scenario, **changes)
    try:
        check_trajectory(out.references, out.duration_s, envelope or FlightEnvelope.mambo())
    except ValueError as exc:
        raise ScenarioError(f"{scenario.name}, slot N {slot_ne[0]:g} E {slot_ne[1]:g} m: {exc}") from None
    return out

"""One control period of the offboard application, shared by ``fxt simulate`` and ``fxt fly``.

``OffboardController.tick(t, state)`` samples the scenario's references, steps the cascade and logs
the row. The in-process runner and the MAVLink runner differ only in where the state comes from and
where the setpoint goes, so both paths fly exactly the same code.
"""

from __future__ import annotations

import math

from controllers.cascade import Cascade, CascadeGains, ControllerKind
from controllers.model import NominalModel
from controllers.types import Setpoint, SetpointMode, StateEstimate
from gcs.control_log import ControlLog
from gcs.scenarios import Scenario

DIVERGED_ALTITUDE_ERROR_M = 3.0


class OffboardController:
    """Scenario references + cascade + log for one flight."""

    __slots__ = ("scenario", "cascade", "log", "dt", "payload_g", "diverged", "_refs")

    def __init__(
        self,
        scenario: Scenario,
        *,
        model: NominalModel | None = None,
        kind: ControllerKind | str = ControllerKind.FXT,
        mode: SetpointMode | str = SetpointMode.ATTITUDE,
        gains: CascadeGains | None = None,
        rate_hz: float = 200.0,
        log: ControlLog | None = None,
    ) -> None:
        if not (math.isfinite(rate_hz) and 10.0 <= rate_hz <= 1000.0):
            raise ValueError(f"control rate must be in [10, 1000] Hz, got {rate_hz!r}")
        self.scenario = scenario
        self.cascade = Cascade(model, kind, mode, gains)
        self.log = log if log is not None else ControlLog()
        self.dt = 1.0 / rate_hz
        self.payload_g = scenario.payload_g_at(0.0)
        self.diverged = False
        self._refs = scenario.references

    def tick(self, t_s: float, state: StateEstimate) -> Setpoint:
        """Compute and log the setpoint for scenario time ``t_s`` from the latest state estimate."""
        ref = self._refs.sample(t_s)
        sp = self.cascade.step(state, ref, self.dt)
        if not (abs(sp.e_h_m) < DIVERGED_ALTITUDE_ERROR_M) and t_s >= self.scenario.metrics_from_s:
            self.diverged = True  # also catches NaN
        self.log.append(t_s, ref, state, sp, self.payload_g)
        return sp

"""The one control period of a scenario, flown by every path: ``fxt simulate``, the campaign,
``fxt fly`` and the dashboard (:class:`gcs.flight.core.FlightCore`).

``ControlPeriod.tick(t, state)`` samples the scenario's references, steps the cascade, flags a
divergence and logs the row. The paths differ only in where the state comes from and where the
setpoint goes, so all of them fly exactly this code.
"""

from __future__ import annotations

from controllers.cascade import Cascade, CascadeGains, ControllerKind
from controllers.envelope import FlightEnvelope
from controllers.model import NominalModel
from controllers.types import Reference, Setpoint, SetpointMode, StateEstimate
from gcs.control_log import ControlLog
from gcs.scenarios import Scenario


DIVERGED_ALTITUDE_ERROR_M = 3.0
MIN_RATE_HZ, MAX_RATE_HZ = 10.0, 1000.0


class ControlPeriod:
    """Scenario references + a cascade + the log, for one scenario flown from its own time 0.

    ``cascade`` is shared, not owned: the flight core hands in the one it flies every phase with,
    so starting a scenario never resets what the laws have learnt. ``payload_g`` is what the log's
    payload column carries (the caller updates it when the payload changes)."""

    __slots__ = ("scenario", "cascade", "log", "dt", "payload_g", "diverged", "last_ref", "_refs", "_metrics_from_s",
                 "envelope", "clamped_periods")

    def __init__(self, scenario: Scenario, cascade: Cascade, *, rate_hz: float = 200.0,
                 log: ControlLog | None = None, payload_g: float | None = None) -> None:
        if not (MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ):  # also refuses NaN
            raise ValueError(f"control rate must be in [{MIN_RATE_HZ:g}, {MAX_RATE_HZ:g}] Hz, got {rate_hz!r}")
        self.scenario = scenario
        self.cascade = cascade
        self.log = log if log is not None else ControlLog()
        self.dt = 1.0 / rate_hz
        self.payload_g = scenario.payload_g_at(0.0) if payload_g is None else payload_g
        self.diverged = False
        self.last_ref: Reference | None = None  # the reference of the last tick
        self._refs = scenario.references
        self._metrics_from_s = scenario.metrics_from_s
        # scenarios are checked against the envelope when loaded; at run time a reference outside
        # it (a hand-made Scenario, a transition) is clamped, counted and reported, never flown
        self.envelope = FlightEnvelope.mambo()
        self.clamped_periods = 0

    @classmethod
    def with_cascade(cls, scenario: Scenario, *, model: NominalModel | None = None,
                     kind: ControllerKind | str = ControllerKind.FXT,
                     mode: SetpointMode | str = SetpointMode.ATTITUDE, gains: CascadeGains | None = None,
                     rate_hz: float = 200.0, log: ControlLog | None = None) -> "ControlPeriod":
        """A period with a fresh cascade of its own (``model``: the controller's nominal copy)."""
        return cls(scenario, Cascade(model, kind, mode, gains), rate_hz=rate_hz, log=log)

    def tick(self, t_s: float, state: StateEstimate, dt: float | None = None) -> Setpoint:
        """Compute and log the setpoint for scenario time ``t_s`` from the latest state estimate;
        ``dt`` (s) the time since the previous sample (default one period)."""
        ref, clamped = self.envelope.clamp(self._refs.sample(t_s))
        if clamped:
            self.clamped_periods += 1
        self.last_ref = ref
        sp = self.cascade.step(state, ref, self.dt if dt is None else dt)
        if not (abs(sp.e_h_m) < DIVERGED_ALTITUDE_ERROR_M) and t_s >= self._metrics_from_s:
            self.diverged = True  # also catches NaN
        self.log.append(t_s, ref, state, sp, self.payload_g)
        return sp

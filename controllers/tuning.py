"""Vehicle tunings: how the nominal cascade is adapted to the vehicle that flies it.

The paper's gains are designed for the Mambo model's fast channels (20 ms motor lag, a 15 1/s
yaw-rate loop). A real autopilot's channels are slower and shaped: PX4's yaw-rate loop on the SIH
quad lags ~0.35 s after a ~0.1 s delay, ArduPilot shapes the yaw with ATC_INPUT_TC and
ATC_ACCEL_Y_MAX. The laws stay the paper's (same structure, same switching, same bounds
machinery); a tuning only

* makes a channel's law slower by a time-scale factor (FixedTimeGains/PidGains.time_scaled),
* strengthens the altitude law's integral action (ki) and widens the FxT boundary layer (epsilon):
  more rejection of slow errors (an estimator's low-frequency wander) with no more gain at a
  vehicle's limit-cycle frequency,
* sets the yaw carriage: what q's yaw carries (YawQ), the yaw-rate loop gain the lead term
  assumes (1/s) and the yaw-acceleration bound (rad/s^2) the vehicle follows.

Each preset records where its figures come from (identification steps, gcs/ident).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

from controllers.cascade import CascadeGains, YawQ


@dataclass(frozen=True, slots=True)
class VehicleTuning:
    """name: the preset's name. source: one line on how the figures were obtained.
    yaw_q: what q's yaw carries. yaw_rate_loop_kp_per_s: the vehicle's yaw-rate loop as the lead
    term assumes it (1/s; 0 = no lead). yaw_accel_limit_rad_s2: the yaw-acceleration bound (None =
    the nominal model's). yaw_time_scale, altitude_time_scale: slow-down factors (>= 1 slower).
    altitude_integral_scale: factor on the altitude laws' ki (FxT surface and PID), after the time
    scaling. altitude_layer_scale: factor on the altitude FxT's boundary layer epsilon (the slope
    k1/epsilon inside it falls by the same factor). yaw_integral_scale: factor on the yaw laws' ki
    (FxT surface and PID), after the time scaling."""

    name: str
    source: str
    yaw_q: YawQ = YawQ.MEASURED
    yaw_rate_loop_kp_per_s: float = 15.0
    yaw_accel_limit_rad_s2: float | None = None
    yaw_time_scale: float = 1.0
    altitude_time_scale: float = 1.0
    altitude_integral_scale: float = 1.0
    altitude_layer_scale: float = 1.0
    yaw_integral_scale: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "yaw_q", YawQ(self.yaw_q))
        for name in ("yaw_time_scale", "altitude_time_scale", "altitude_integral_scale", "altitude_layer_scale",
                     "yaw_integral_scale"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"tuning {name} must be a finite number > 0, got {v!r}")
        v = self.yaw_rate_loop_kp_per_s
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
            raise ValueError(f"tuning yaw_rate_loop_kp_per_s must be a finite number >= 0, got {v!r}")
        a = self.yaw_accel_limit_rad_s2
        if a is not None and (isinstance(a, bool) or not isinstance(a, (int, float)) or not (math.isfinite(a) and a > 0)):
            raise ValueError(f"tuning yaw_accel_limit_rad_s2 must be a finite number > 0 or null, got {a!r}")

    def gains(self, base: CascadeGains | None = None) -> CascadeGains:
        """``base`` (default: the nominal gains) adapted to this vehicle."""
        b = base if base is not None else CascadeGains()
        return dataclasses.replace(
            b,
            yaw_q=self.yaw_q,
            yaw_rate_loop_kp=float(self.yaw_rate_loop_kp_per_s),
            yaw_accel_limit_rad_s2=self.yaw_accel_limit_rad_s2,
            yaw_fxt=_scaled_fxt(b.yaw_fxt.time_scaled(self.yaw_time_scale), self.yaw_integral_scale, 1.0),
            yaw_pid=_scaled_integral(b.yaw_pid.time_scaled(self.yaw_time_scale), self.yaw_integral_scale),
            altitude_fxt=_scaled_fxt(b.altitude_fxt.time_scaled(self.altitude_time_scale),
                                       self.altitude_integral_scale, self.altitude_layer_scale),
            altitude_pid=_scaled_integral(b.altitude_pid.time_scaled(self.altitude_time_scale),
                                          self.altitude_integral_scale),
        )

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any], source: str = "<file>") -> "VehicleTuning":
        """A tuning from a JSON object (the field names above); unknown keys are an error."""
        if not isinstance(d, Mapping):
            raise ValueError(f"{source}: a tuning must be a JSON object")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"{source}: unknown tuning key(s) {', '.join(unknown)}; known: {', '.join(sorted(names))}")
        if "name" not in d:
            raise ValueError(f"{source}: a tuning needs a name")
        try:
            return cls(**{"source": source, **dict(d)})
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{source}: {exc}") from None

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["yaw_q"] = self.yaw_q.value
        return d


def _scaled_fxt(g, integral_scale: float, layer_scale: float):
    if integral_scale == 1.0 and layer_scale == 1.0:
        return g
    return dataclasses.replace(g, ki=g.ki * integral_scale, epsilon=g.epsilon * layer_scale)


def _scaled_integral(g, integral_scale: float):
    return g if integral_scale == 1.0 else dataclasses.replace(g, ki=g.ki * integral_scale)


MAMBO = VehicleTuning(
    "mambo", "the nominal design: the bundled emulator's Mambo (15 1/s yaw-rate loop, 20 ms motor lag)")
PX4_SIH = VehicleTuning(
    "px4-sih",
    "PX4 SITL SIH quad (PX4 main 2026-03), gcs/ident steps: yaw-rate step 0.5 rad/s with q = measured yaw "
    "rises in 0.59 s after 0.12 s; yaw-angle step through q overshoots 31 %; thrust cycles at 3.7 Hz with "
    "the nominal altitude law; hover altitude rms (EKF estimate, which wanders below 0.5 Hz) 7.3-8.2 mm "
    "with the altitude ki as scaled, 3.4-5.2 mm at 2x ki (thrust cycle up to 6 %: 1.5x boundary layer "
    "keeps it at 2-4 %, hover 4.1-4.6 mm, paper-30g 4.9-5.1 mm); PID hover 4.6-6.8 -> 3.7-4.2 mm at 2x ki; "
    "raw 0.5 rad yaw step: the surface's integral (a critically damped PID surface overshoots 13.5 % on its "
    "own) behind PX4's lagging rate loop overshot 16-18.5 % at 4x slower, 0.5x ki and 3x slower: FxT 6.8 %, "
    "PID 11.3 % (the emulator's px4-sih airframe: 18.4 -> 11.5 %)",
    yaw_q=YawQ.MEASURED, yaw_rate_loop_kp_per_s=2.9, yaw_accel_limit_rad_s2=2.0,
    yaw_time_scale=3.0, yaw_integral_scale=0.5,
    altitude_time_scale=1.3, altitude_integral_scale=2.0, altitude_layer_scale=1.5)

MAMBO_ARDUPILOT = VehicleTuning(
    "mambo-ardupilot",
    "the bundled emulator's Mambo behind its ArduPilot personality: q carries the integrated yaw-rate "
    "command (ArduPilot advances q by the feed-forward and shapes towards it), the law's yaw "
    "acceleration kept under ATC_ACCEL_Y_MAX (4.7 rad/s^2) with margin, the yaw law 1.2x slower "
    "(raw 0.5 rad yaw step: 10.6 % overshoot, 15.6 % at 1.0x)",
    yaw_q=YawQ.INTEGRATED, yaw_rate_loop_kp_per_s=15.0, yaw_accel_limit_rad_s2=3.5, yaw_time_scale=1.2)
ARDUCOPTER_SITL = VehicleTuning(
    "arducopter-sitl",
    "ArduCopter 4.7 SITL quad, gcs/ident steps: a 0.5 rad q-yaw step rises in 0.41 s after 0.31 s (12 % "
    "overshoot); q = the measured yaw reaches only 0.6 of a yaw-rate request, so q carries the "
    "integrated command; ATC_ACCEL_Y_MAX 4.7 rad/s^2; raw 0.5 rad yaw step with the full yaw integral: "
    "FxT 12.1-12.8 %, PID 13.6-16.7 % (target 15); with 0.6x the yaw ki: FxT 10.4 %, PID 8.4-9.8 % "
    "(paper-30g yaw rms PID 0.45 -> 0.55 deg)",
    yaw_q=YawQ.INTEGRATED, yaw_rate_loop_kp_per_s=5.0, yaw_accel_limit_rad_s2=3.5,
    yaw_time_scale=3.0, yaw_integral_scale=0.6, altitude_time_scale=1.0)

PRESETS: dict[str, VehicleTuning] = {t.name: t for t in (MAMBO, MAMBO_ARDUPILOT, PX4_SIH, ARDUCOPTER_SITL)}

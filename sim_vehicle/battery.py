"""The emulator's battery: a LiPo pack drained by the rotors' thrust, for BATTERY_STATUS, SYS_STATUS
and the autopilots' low-battery failsafes. Scalar math, updated at its own low rate (never per
physics step).

- Current (A) = avionics + hover current * (T / T_hover)^1.5: momentum theory's induced power
  P ~ T^1.5 at a constant voltage; T_hover is the empty vehicle's weight, so a payload draws more.
  Armed only (disarmed: avionics only).
- Charge by coulomb counting: remaining = 1 - consumed / capacity, clamped to [0, 1].
- Voltage (V) = cells * OCV(remaining) - current * internal resistance (the sag under load), with a
  typical LiPo open-circuit curve per cell (4.20 V full, 3.27 V empty).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

__all__ = ["BatteryParams", "Battery", "cell_ocv_v"]

# LiPo open-circuit voltage per cell (V) against the remaining charge (0..1).
_SOC = (0.0, 0.05, 0.10, 0.20, 0.30, 0.40, 0.50, 0.60, 0.70, 0.80, 0.90, 1.00)
_OCV = (3.27, 3.61, 3.69, 3.73, 3.77, 3.79, 3.82, 3.87, 3.92, 3.97, 4.06, 4.20)


def cell_ocv_v(remaining: float) -> float:
    """Open-circuit cell voltage (V) at ``remaining`` charge (0..1, clamped)."""
    r = 0.0 if not remaining > 0.0 else (1.0 if remaining > 1.0 else remaining)
    i = bisect.bisect_right(_SOC, r) - 1
    if i >= len(_SOC) - 1:
        return _OCV[-1]
    f = (r - _SOC[i]) / (_SOC[i + 1] - _SOC[i])
    return _OCV[i] + f * (_OCV[i + 1] - _OCV[i])


def _finite_pos(name: str, v: object) -> None:
    if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {v!r}")


@dataclass(frozen=True, slots=True)
class BatteryParams:
    """The pack (SI units, capacity in mAh as on the label).

    cells: series cells (1..14). capacity_mah: usable capacity (mAh). internal_resistance_ohm:
    the pack's resistance (ohm, the voltage sag per A). hover_current_a: current at the empty
    vehicle's hover thrust (A). avionics_current_a: the rest of the vehicle (A, >= 0).
    start_remaining: charge at boot (0..1]. update_rate_hz: how often the model integrates (Hz).
    """

    cells: int = 1
    capacity_mah: float = 660.0
    internal_resistance_ohm: float = 0.06
    hover_current_a: float = 4.4
    avionics_current_a: float = 0.25
    start_remaining: float = 1.0
    update_rate_hz: float = 20.0

    def __post_init__(self) -> None:
        if isinstance(self.cells, bool) or not isinstance(self.cells, int) or not 1 <= self.cells <= 14:
            raise ValueError(f"cells must be an integer 1..14, got {self.cells!r}")
        for name in ("capacity_mah", "internal_resistance_ohm", "hover_current_a", "update_rate_hz"):
            _finite_pos(name, getattr(self, name))
        a = self.avionics_current_a
        if not (isinstance(a, (int, float)) and math.isfinite(a) and a >= 0):
            raise ValueError(f"avionics_current_a must be a finite number >= 0, got {a!r}")
        r = self.start_remaining
        if not (isinstance(r, (int, float)) and math.isfinite(r) and 0.0 < r <= 1.0):
            raise ValueError(f"start_remaining must be in (0, 1], got {r!r}")

    @classmethod
    def mambo(cls) -> "BatteryParams":
        """Parrot Mambo: 1S 660 mAh; ~4.4 A in hover (about 9 minutes of hover)."""
        return cls()

    @classmethod
    def quad_4s(cls) -> "BatteryParams":
        """A 1 kg-class quadrotor (the px4-sih preset): 4S 5000 mAh, ~12 A in hover (~25 min)."""
        return cls(cells=4, capacity_mah=5000.0, internal_resistance_ohm=0.02, hover_current_a=12.0,
                   avionics_current_a=0.5)

    @classmethod
    def for_mass(cls, mass_kg: float) -> "BatteryParams":
        """The default pack of a vehicle of ``mass_kg`` (kg): the Mambo's under 0.2 kg, else 4S."""
        return cls.mambo() if mass_kg < 0.2 else cls.quad_4s()


class Battery:
    """The pack's state: ``remaining`` (0..1), ``consumed_mah``, ``current_a``, ``voltage_v``,
    ``cell_v`` (loaded cell voltage). ``update`` integrates one interval."""

    __slots__ = ("params", "remaining", "consumed_mah", "current_a", "voltage_v", "cell_v")

    def __init__(self, params: BatteryParams) -> None:
        if not isinstance(params, BatteryParams):
            raise ValueError(f"params must be BatteryParams, got {type(params).__name__}")
        self.params = params
        self.reset(params.start_remaining)

    def reset(self, remaining: float) -> None:
        """Charge set to ``remaining`` (0..1], no load."""
        if not (isinstance(remaining, (int, float)) and math.isfinite(remaining) and 0.0 <= remaining <= 1.0):
            raise ValueError(f"remaining must be in [0, 1], got {remaining!r}")
        p = self.params
        self.remaining = float(remaining)
        self.consumed_mah = (1.0 - self.remaining) * p.capacity_mah
        self.current_a = p.avionics_current_a
        self._voltage()

    def _voltage(self) -> None:
        p = self.params
        ocv = cell_ocv_v(self.remaining)
        self.cell_v = max(0.0, ocv - self.current_a * p.internal_resistance_ohm / p.cells)
        self.voltage_v = self.cell_v * p.cells

    def update(self, dt_s: float, thrust_n: float, hover_thrust_n: float, armed: bool) -> None:
        """Integrate ``dt_s`` (s) at collective thrust ``thrust_n`` (N); ``hover_thrust_n`` the
        empty vehicle's weight (N). A non-finite thrust counts as hover (never NaN state)."""
        p = self.params
        i = p.avionics_current_a
        if armed:
            ratio = thrust_n / hover_thrust_n if hover_thrust_n > 0 else 0.0
            if not math.isfinite(ratio):
                ratio = 1.0
            if ratio > 0.0:
                i += p.hover_current_a * ratio * math.sqrt(ratio)
        self.current_a = i
        self.consumed_mah += i * dt_s / 3.6  # A s -> mAh
        rem = 1.0 - self.consumed_mah / p.capacity_mah
        self.remaining = 0.0 if rem < 0.0 else (1.0 if rem > 1.0 else rem)
        self._voltage()

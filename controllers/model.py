"""The controller's nominal model of the vehicle.

The controller gets this copy and never reads the plant's true parameters (DESIGN.md): a payload
is unknown to it. Defaults are the Parrot Mambo of reference/mambo-params.md at the 69 g of the
brief, with the published (63 g) inertia kept as a stated assumption.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def _require(cond: bool, message: str) -> None:
    if not cond:
        raise ValueError(message)


def require_positive(name: str, value: float) -> None:
    _require(isinstance(value, (int, float)) and math.isfinite(value) and value > 0,
             f"{name} must be a finite number > 0, got {value!r}")


def require_nonnegative(name: str, value: float) -> None:
    _require(isinstance(value, (int, float)) and math.isfinite(value) and value >= 0,
             f"{name} must be a finite number >= 0, got {value!r}")


@dataclass(frozen=True, slots=True)
class NominalModel:
    """Nominal rigid-body and actuator figures the controller designs with.

    mass_kg: nominal take-off mass (kg), no payload.
    gravity_m_s2: g (m/s^2).
    jxx/jyy/jzz_kg_m2: principal inertia (kg m^2).
    max_thrust_n: collective thrust at normalised thrust 1.0 (N); the wire scale.
    max_torque_roll/pitch/yaw_nm: torque at normalised torque 1.0 (N m); the wire scale of
        torque mode.
    yaw_torque_limit_nm: the yaw law's own saturation (N m), below the vehicle's maximum so that
        the mixer keeps thrust authority (control-spec §4).
    tilt_floor_rad: thrust tilt compensation divides by max(cos(phi)cos(theta), cos(floor)).
    """

    mass_kg: float = 0.069
    gravity_m_s2: float = 9.81
    jxx_kg_m2: float = 5.82857e-5
    jyy_kg_m2: float = 7.16914e-5
    jzz_kg_m2: float = 1.0e-4
    max_thrust_n: float = 4 * 0.3266
    max_torque_roll_nm: float = 0.0282
    max_torque_pitch_nm: float = 0.0282
    max_torque_yaw_nm: float = 1.55e-3
    yaw_torque_limit_nm: float = 8.0e-4
    tilt_floor_rad: float = math.radians(35.0)

    def __post_init__(self) -> None:
        for name in (
            "mass_kg", "gravity_m_s2", "jxx_kg_m2", "jyy_kg_m2", "jzz_kg_m2", "max_thrust_n",
            "max_torque_roll_nm", "max_torque_pitch_nm", "max_torque_yaw_nm", "yaw_torque_limit_nm",
        ):
            require_positive(name, getattr(self, name))
        _require(0.0 <= self.tilt_floor_rad < math.pi / 2,
                 f"tilt_floor_rad must be in [0, pi/2), got {self.tilt_floor_rad!r}")
        _require(self.max_thrust_n > self.mass_kg * self.gravity_m_s2,
                 "max_thrust_n must exceed the nominal weight, or the vehicle cannot hover")

    @property
    def hover_thrust_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2

    @property
    def hover_thrust_norm(self) -> float:
        return self.hover_thrust_n / self.max_thrust_n

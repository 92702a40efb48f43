"""Plain data exchanged by the control math: state estimates, references, setpoints.

Frames (DESIGN.md): NED world, FRD body, ZYX Euler angles (roll phi, pitch theta, yaw psi) in
radians. Altitude ``h = -z_NED`` is the only up-positive quantity. These are mutable slotted
dataclasses, not frozen ones, because one is built every 5 ms on the hot path and a frozen
dataclass's ``__init__`` goes through ``object.__setattr__`` for every field.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple


@dataclass(slots=True)
class StateEstimate:
    """What the controller knows of the vehicle (estimated, possibly delayed and noisy).

    Position and velocity in NED (m, m/s), attitude as ZYX Euler angles (rad), body rates
    about FRD axes (rad/s).
    """

    x_m: float = 0.0
    y_m: float = 0.0
    z_m: float = 0.0
    vx_m_s: float = 0.0
    vy_m_s: float = 0.0
    vz_m_s: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    p_rad_s: float = 0.0
    q_rad_s: float = 0.0
    r_rad_s: float = 0.0

    @property
    def h_m(self) -> float:
        """Altitude above the NED origin, up-positive (m)."""
        return -self.z_m

    @property
    def vh_m_s(self) -> float:
        """Climb rate, up-positive (m/s)."""
        return -self.vz_m_s

    def is_finite(self) -> bool:
        return all(math.isfinite(getattr(self, name)) for name in self.__slots__)

    def copy(self) -> "StateEstimate":
        return StateEstimate(
            self.x_m, self.y_m, self.z_m, self.vx_m_s, self.vy_m_s, self.vz_m_s,
            self.roll_rad, self.pitch_rad, self.yaw_rad, self.p_rad_s, self.q_rad_s, self.r_rad_s,
        )


class AxisRef(NamedTuple):
    """One axis of a reference: value, first and second time derivative (SI units of the axis)."""

    pos: float
    vel: float = 0.0
    acc: float = 0.0


ZERO_REF = AxisRef(0.0, 0.0, 0.0)


@dataclass(slots=True)
class Reference:
    """References for one instant: x, y north/east (m, NED), altitude h (m, up), yaw (rad)."""

    x: AxisRef = ZERO_REF
    y: AxisRef = ZERO_REF
    h: AxisRef = ZERO_REF
    yaw: AxisRef = ZERO_REF


class SetpointMode(str, enum.Enum):
    """How the offboard side commands the vehicle (DESIGN.md, "Data flow")."""

    ATTITUDE = "attitude"  # roll/pitch attitude + body yaw rate + normalised thrust (SET_ATTITUDE_TARGET)
    TORQUE = "torque"  # normalised body torques + thrust (SET_ACTUATOR_CONTROL_TARGET)


@dataclass(slots=True)
class Setpoint:
    """One control period's command plus the controller's internal signals for logs and UI.

    Attitude mode uses ``roll_rad``, ``pitch_rad``, ``yaw_rad`` (carried in q), ``yaw_rate_rad_s``
    and ``thrust_norm``. Torque mode uses ``torque_*_norm`` and ``thrust_norm``. Both modes fill
    the physical values (N, N m) so a log or a UI can show them.
    """

    mode: SetpointMode = SetpointMode.ATTITUDE
    thrust_n: float = 0.0
    thrust_norm: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    torque_roll_nm: float = 0.0
    torque_pitch_nm: float = 0.0
    torque_yaw_nm: float = 0.0
    torque_roll_norm: float = 0.0
    torque_pitch_norm: float = 0.0
    torque_yaw_norm: float = 0.0
    # Diagnostics (not sent): errors e = measured - reference, sliding variables, accelerations.
    e_h_m: float = 0.0
    e_yaw_rad: float = 0.0
    e_x_m: float = 0.0
    e_y_m: float = 0.0
    s_h: float = 0.0
    s_yaw: float = 0.0
    v_h_m_s2: float = 0.0  # altitude law's commanded vertical acceleration (up)
    v_yaw_rad_s2: float = 0.0  # yaw law's commanded yaw acceleration
    thrust_saturated: bool = False
    yaw_saturated: bool = False

    def is_finite(self) -> bool:
        return all(
            math.isfinite(v)
            for v in (
                self.thrust_n, self.thrust_norm, self.roll_rad, self.pitch_rad, self.yaw_rad,
                self.yaw_rate_rad_s, self.torque_roll_norm, self.torque_pitch_norm, self.torque_yaw_norm,
            )
        )


def wrap_angle(a: float) -> float:
    """Wrap an angle to (-pi, pi] (rad)."""
    return math.atan2(math.sin(a), math.cos(a))

"""PX4's yaw-rate loop (src/lib/rate_control/rate_control.cpp, src/modules/mc_rate_control), the
emulator's onboard model of it for the PX4 personality's strict attitude mode.

PX4 computes a normalised torque (-1..1) from the rate error e = r_sp - r (rad/s):

    u = K (P e + I_state - D r_dot) + FF r_sp,   I_state += K I e i_factor dt, |I_state| <= MC_YR_INT_LIM

with i_factor = max(0, 1 - (e / 400 deg/s)^2) (less integration on large errors) and no
integration while the output saturates in the error's direction (the allocator's saturation
flags); the yaw output then passes a first-order low-pass at MC_YAW_TQ_CUTOFF (0 = off). The
control allocator scales its yaw column so that u = 1 moves every rotor by its full thrust range
(ControlAllocationPseudoInverse: ``_mix.col(2) /= _mix.col(2).max()``), so the physical yaw torque
is u times 4 c (T_max - T_min) (N m, c the rotor's reaction-torque coefficient): the vehicle's
``yaw_torque_per_unit_nm``. Rates rad/s, FRD (+ yaws right).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controllers.model import require_nonnegative, require_positive

__all__ = ["Px4YawRateParams", "Px4YawRateLoop", "yaw_torque_per_unit_nm"]

_I_FACTOR_RATE = math.radians(400.0)  # rate_control.cpp: i_factor's error scale


def yaw_torque_per_unit_nm(vehicle) -> float:
    """N m of yaw torque per unit of PX4's normalised yaw command on ``vehicle`` (VehicleParams)."""
    return 4.0 * vehicle.torque_coeff_m * (vehicle.rotor_max_thrust_n - vehicle.rotor_min_thrust_n)


@dataclass(frozen=True, slots=True)
class Px4YawRateParams:
    """PX4 defaults (mc_rate_control_params.c): rate_p [MC_YAWRATE_P], rate_i [MC_YAWRATE_I],
    rate_d [MC_YAWRATE_D], rate_k [MC_YAWRATE_K], rate_ff [MC_YAWRATE_FF] (normalised torque per
    rad/s, per rad, per rad/s^2, per rad/s), int_lim [MC_YR_INT_LIM] (normalised),
    tq_cutoff_hz [MC_YAW_TQ_CUTOFF] (Hz, 0 = no filter)."""

    rate_p: float = 0.2
    rate_i: float = 0.1
    rate_d: float = 0.0
    rate_k: float = 1.0
    rate_ff: float = 0.0
    int_lim: float = 0.30
    tq_cutoff_hz: float = 2.0

    def __post_init__(self) -> None:
        require_positive("rate_k", self.rate_k)
        for name in ("rate_p", "rate_i", "rate_d", "rate_ff", "int_lim", "tq_cutoff_hz"):
            require_nonnegative(name, getattr(self, name))

    @classmethod
    def tuned_for(cls, jzz_kg_m2: float, torque_per_unit_nm: float, kp_per_s: float, ki_per_s2: float) -> "Px4YawRateParams":
        """The gains a PX4 owner would set to give a yaw-rate loop of kp (1/s) and ki (1/s^2) on a
        vehicle of yaw inertia jzz (kg m^2): P = jzz kp / scale, I = jzz ki / scale, no filter
        (the emulator's own yaw-rate loop, expressed in PX4's normalised units)."""
        require_positive("torque_per_unit_nm", torque_per_unit_nm)
        return cls(rate_p=jzz_kg_m2 * kp_per_s / torque_per_unit_nm,
                   rate_i=jzz_kg_m2 * ki_per_s2 / torque_per_unit_nm, tq_cutoff_hz=0.0)


class Px4YawRateLoop:
    """``update(r_sp, r, dt) -> yaw torque`` (N m); ``reset()`` clears the integral, filter and
    derivative (PX4 resets the integrator while landed)."""

    __slots__ = ("params", "scale_nm", "_i", "_lp", "_r_prev", "_kp", "_ki", "_kd", "_ff", "_ilim", "_tc")

    def __init__(self, params: Px4YawRateParams, torque_per_unit_nm: float) -> None:
        require_positive("torque_per_unit_nm", torque_per_unit_nm)
        self.params = params
        self.scale_nm = float(torque_per_unit_nm)
        k = params.rate_k
        self._kp, self._ki, self._kd = k * params.rate_p, k * params.rate_i, k * params.rate_d
        self._ff = params.rate_ff
        self._ilim = params.int_lim
        self._tc = 1.0 / (2.0 * math.pi * params.tq_cutoff_hz) if params.tq_cutoff_hz > 0.0 else 0.0
        self.reset()

    def reset(self) -> None:
        self._i = 0.0
        self._lp = 0.0
        self._r_prev: float | None = None

    def update(self, r_sp: float, r: float, dt: float) -> float:
        e = r_sp - r
        r_dot = 0.0 if self._r_prev is None else (r - self._r_prev) / dt
        self._r_prev = r
        u = self._kp * e + self._i - self._kd * r_dot + self._ff * r_sp
        # integrate unless the output saturates in the error's direction
        if not ((u >= 1.0 and e > 0.0) or (u <= -1.0 and e < 0.0)):
            f = 1.0 - (e / _I_FACTOR_RATE) ** 2
            i = self._i + self._ki * (f if f > 0.0 else 0.0) * e * dt
            lim = self._ilim
            self._i = lim if i > lim else (-lim if i < -lim else i)
        u = 1.0 if u > 1.0 else (-1.0 if u < -1.0 else u)
        if self._tc > 0.0:
            self._lp += dt / (dt + self._tc) * (u - self._lp)
            u = self._lp
        return u * self.scale_nm

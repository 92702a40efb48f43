"""Mixer: collective thrust and body torques -> four rotor thrusts, with PX4-like priorities.

Inverse of the rotor map of sim_vehicle/params.py (X layout, D1 FL, D2 FR, D3 RR, D4 RL):

    T_i = T/4 + a_i tau_x/(4 xy) + b_i tau_y/(4 xy) + s_i tau_z/(4 c)
    a = (1, -1, -1, 1)   b = (1, 1, -1, -1)   s = rotor_spin = +-(1, -1, 1, -1)

The three sign vectors and (1, 1, 1, 1) are orthogonal, so the map is exact while no rotor
saturates. When the demand does not fit in [rotor_min_thrust_n, rotor_max_thrust_n]:

1. roll/pitch come first: if their spread alone exceeds the range, both are scaled down by the
   same factor (the torque direction is kept);
2. then the collective: shifted (down from the top, up from the bottom) just enough that
   roll/pitch fit, otherwise kept;
3. yaw last: its authority is cut to whatever headroom remains.

``unmix`` is the forward rotor map (thrusts -> T, tau) used by the physics, for tests.
"""

from __future__ import annotations

import numpy as np

from controllers.jit import kernel
from sim_vehicle.params import VehicleParams

__all__ = ["mix", "unmix", "Mixer"]


class Mixer:
    """The mixer with its constants cached (what the onboard loop calls at 500 Hz).

    ``mix`` returns the rotor thrusts (N); afterwards ``saturated`` tells whether any demand was
    cut (roll/pitch scaled, collective shifted or yaw reduced).
    """

    __slots__ = ("_q_xy", "_q_c", "_s", "_tmin", "_tmax", "_xy", "_c", "saturated", "constants")

    def __init__(self, params: VehicleParams, rotor_min_thrust_n: float | None = None) -> None:
        self._xy = params.arm_xy_m
        self._c = params.torque_coeff_m
        self._q_xy = 0.25 / params.arm_xy_m
        self._q_c = 0.25 / params.torque_coeff_m
        self._s = float(params.rotor_spin[0])
        self._tmax = params.rotor_max_thrust_n
        tmin = params.rotor_min_thrust_n if rotor_min_thrust_n is None else float(rotor_min_thrust_n)
        if not 0.0 <= tmin < self._tmax:
            raise ValueError(f"rotor_min_thrust_n must be in [0, {self._tmax}) N, got {rotor_min_thrust_n!r}")
        self._tmin = tmin
        self.saturated = False
        # the compiled mixer's constants (M_*)
        self.constants = np.array([self._q_xy, self._q_c, self._s, self._tmin, self._tmax])

    def mix(self, thrust_n: float, tau_x: float, tau_y: float, tau_z: float) -> tuple[float, float, float, float]:
        """Rotor thrusts D1..D4 (N) for collective ``thrust_n`` (N) and FRD torques (N m)
        (the compiled kernel ``mixer_mix``)."""
        u1, u2, u3, u4, sat = mixer_mix(self.constants, thrust_n, tau_x, tau_y, tau_z)
        self.saturated = sat != 0.0
        return (u1, u2, u3, u4)

    def unmix(self, t1: float, t2: float, t3: float, t4: float) -> tuple[float, float, float, float]:
        """(thrust_n, tau_x, tau_y, tau_z) produced by rotor thrusts D1..D4 (N)."""
        xy = self._xy
        return (
            t1 + t2 + t3 + t4,
            xy * (t1 - t2 - t3 + t4),
            xy * (t1 + t2 - t3 - t4),
            self._c * self._s * (t1 - t2 + t3 - t4),
        )


M_Q_XY, M_Q_C, M_S, M_TMIN, M_TMAX = range(5)


@kernel("UniTuple(float64, 5)(float64[::1], float64, float64, float64, float64)")
def mixer_mix(m, thrust_n, tau_x, tau_y, tau_z):
    """Mixer.mix, compiled: (u1, u2, u3, u4, saturated 1.0/0.0) for the constants ``m`` (M_*)."""
    tmin = m[M_TMIN]
    tmax = m[M_TMAX]
    rx = tau_x * m[M_Q_XY]
    ry = tau_y * m[M_Q_XY]
    # roll/pitch parts of each rotor: r1 = rx + ry, r2 = -rx + ry, r3 = -r1, r4 = -r2
    r1 = rx + ry
    r2 = ry - rx
    a1 = r1 if r1 >= 0.0 else -r1
    a2 = r2 if r2 >= 0.0 else -r2
    half = a1 if a1 > a2 else a2  # max_i |r_i|; the spread over the rotors is 2 * half
    hspan = 0.5 * (tmax - tmin)
    sat = 0.0
    if half > hspan:
        k = hspan / half
        r1 *= k
        r2 *= k
        half = hspan
        sat = 1.0
    # collective per rotor, shifted so that every u + r_i fits (|r_i| <= half)
    u = 0.25 * thrust_n
    lo = tmin + half
    hi = tmax - half
    if u < lo:
        u = lo
        sat = 1.0
    elif u > hi:
        u = hi
        sat = 1.0
    u1 = u + r1
    u2 = u + r2
    u3 = u - r1
    u4 = u - r2
    # yaw last: rotors 1, 3 get +Y and rotors 2, 4 get -Y (s = sgn * (1, -1, 1, -1)),
    # cut to the headroom left: Y > 0 needs u1, u3 + Y <= max and u2, u4 - Y >= min
    yy = tau_z * m[M_Q_C] * m[M_S]
    if yy > 0.0:
        top = u1 if u1 > u3 else u3
        bot = u2 if u2 < u4 else u4
        lim = tmax - top
        if bot - tmin < lim:
            lim = bot - tmin
        if yy > lim:
            yy = lim if lim > 0.0 else 0.0
            sat = 1.0
    elif yy < 0.0:
        top = u2 if u2 > u4 else u4
        bot = u1 if u1 < u3 else u3
        lim = tmax - top
        if bot - tmin < lim:
            lim = bot - tmin
        if -yy > lim:
            yy = -lim if lim > 0.0 else 0.0
            sat = 1.0
    return (u1 + yy, u2 - yy, u3 + yy, u4 - yy, sat)


def mix(thrust_n: float, tau_x: float, tau_y: float, tau_z: float, params: VehicleParams,
        rotor_min_thrust_n: float | None = None) -> tuple[float, float, float, float]:
    """Rotor thrusts D1..D4 (N) for collective thrust (N) and FRD torques (N m), with the
    saturation priorities of the module docstring. ``rotor_min_thrust_n`` overrides the
    params' armed idle (None = params)."""
    return Mixer(params, rotor_min_thrust_n).mix(thrust_n, tau_x, tau_y, tau_z)


def unmix(rotor_thrusts_n: tuple[float, float, float, float], params: VehicleParams) -> tuple[float, float, float, float]:
    """(thrust_n, tau_x, tau_y, tau_z) (N, N m, FRD) produced by rotor thrusts D1..D4 (N)."""
    t1, t2, t3, t4 = rotor_thrusts_n
    return Mixer(params).unmix(t1, t2, t3, t4)

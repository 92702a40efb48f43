"""6-DOF rigid-body quadrotor: four lagged rotors, gravity, linear drag, ground contact.

Equations (paper eq. 1 corrected by errata E1/E2 of control-spec.md), NED world, FRD body,
unit quaternion q = (w, x, y, z) rotating body vectors into the world:

    p_dot     = v
    m v_dot   = R(q) (0, 0, -T) + m g e3 - drag (v - wind)         T = T1 + T2 + T3 + T4
    q_dot     = 1/2 q (x) (0, p, q, r)                              body rates (E1, E2)
    J w_dot   = -w x J w + tau                                      constant diagonal J (E1)

with the rotor torques of sim_vehicle/params.py (tau_x = xy (T1 - T2 - T3 + T4), tau_y =
xy (T1 + T2 - T3 - T4), tau_z = c sum(s_i T_i)) plus the payload's yaw disturbance. Rotor
thrusts follow their commands (clamped to [0, rotor_max_thrust_n]) through a first-order lag
discretised exactly per step; the rigid body sees each rotor's exact mean thrust over the step
(held constant through the step's fixed-step RK4).

One implementation, compiled (issue 14): the step is the kernel ``rigid_body_step`` on a float64
state array and a constants array (layouts ``S_*`` and ``K_*`` below), compiled by numba
(``controllers.jit``); ``RigidBody`` owns one such pair and ``rigid_body_step_batch`` advances N
vehicles held as the rows of (N, S_LEN) and (N, K_LEN) arrays with that same kernel. One 1 ms step
costs ~0.5 us through ``RigidBody.step`` (~9 us when it was interpreted Python).

Ground: the plane z = 0 (NED, so the vehicle flies at z < 0). The vehicle starts resting on it.
While resting, position is held, velocity and rates are zero and roll/pitch are levelled
(yaw is kept); it lifts off in the first step whose mean thrust exceeds the weight. A touchdown
(z crossing 0 in flight) lands it again; a touchdown faster than ``crash_speed_m_s`` or tilted
more than ``crash_tilt_rad`` sets the latched ``crashed`` flag (the body still rests on the
ground and may lift off again; what a crash means is the caller's business).
"""

from __future__ import annotations

import math

import numpy as np

from controllers.jit import kernel
from controllers.types import StateEstimate
from sim_vehicle.params import VehicleParams

__all__ = ["RigidBody", "CRASH_SPEED_M_S", "CRASH_TILT_RAD", "rigid_body_step", "rigid_body_step_batch",
           "rigid_body_advance", "truth_vector", "quaternion_euler", "S_LEN", "K_LEN"]

CRASH_SPEED_M_S = 2.0  # touchdown faster than this (m/s, any direction) is a crash
CRASH_TILT_RAD = math.radians(60.0)  # touchdown tilted more than this is a crash

_TWO_PI = 2.0 * math.pi
_COS_CRASH_TILT = math.cos(CRASH_TILT_RAD)

# ---- state array layout (float64): truth, integrated by the kernel -----------------------------
S_X, S_Y, S_Z, S_VX, S_VY, S_VZ = 0, 1, 2, 3, 4, 5  # position (m, NED), velocity (m/s, NED)
S_QW, S_QX, S_QY, S_QZ = 6, 7, 8, 9  # unit quaternion body FRD -> world NED
S_P, S_Q, S_R = 10, 11, 12  # body rates (rad/s, FRD)
S_T1, S_T2, S_T3, S_T4 = 13, 14, 15, 16  # lagged rotor thrusts (N)
S_TIME, S_ON_GROUND, S_CRASHED = 17, 18, 19  # s; 1.0/0.0 flags
S_LEN = 20

# ---- constants array layout (float64): set by the owner, read by the kernel ------------------
K_TMAX, K_XY, K_CS, K_KDW, K_G, K_WEIGHT = 0, 1, 2, 3, 4, 5
K_AX, K_AY, K_AZ, K_BX, K_BY, K_BZ, K_INV_MASS, K_KD = 6, 7, 8, 9, 10, 11, 12, 13  # mass-dependent
K_PAYLOAD, K_YBIAS, K_YRIPPLE, K_YW, K_YAW_FX = 14, 15, 16, 17, 18  # payload yaw disturbance
K_WIND_N, K_WIND_E, K_WIND_D = 19, 20, 21  # wind (m/s, NED)
K_LAG_DT, K_LAG_A, K_LAG_MEAN = 22, 23, 24  # the rotor lag discretised for the step dt
K_HDT, K_QH, K_QF, K_S6, K_SX, K_SQ = 25, 26, 27, 28, 29, 30  # RK4 stage sizes for that dt
K_LEN = 31


def _finite(name: str, value: float) -> float:
    if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


@kernel("void(float64[::1], float64[::1], float64, float64, float64, float64, float64)")
def rigid_body_step(s, k, dt, c1, c2, c3, c4):
    """Advance the state ``s`` by ``dt`` s with rotor commands c1..c4 (N): RigidBody.step's
    physics. ``k`` must hold the step constants of this ``dt`` (``set_step_constants``)."""
    tmax = k[K_TMAX]
    # `not (c > 0)` also catches NaN
    if not c1 > 0.0:
        c1 = 0.0
    elif c1 > tmax:
        c1 = tmax
    if not c2 > 0.0:
        c2 = 0.0
    elif c2 > tmax:
        c2 = tmax
    if not c3 > 0.0:
        c3 = 0.0
    elif c3 > tmax:
        c3 = tmax
    if not c4 > 0.0:
        c4 = 0.0
    elif c4 > tmax:
        c4 = tmax
    a = k[K_LAG_A]
    mf = k[K_LAG_MEAN]
    # exact first-order lag: T(t) = c + (T0 - c) exp(-t/tau)
    e = s[S_T1] - c1
    m1 = c1 + e * mf
    s[S_T1] = c1 + e * a
    e = s[S_T2] - c2
    m2 = c2 + e * mf
    s[S_T2] = c2 + e * a
    e = s[S_T3] - c3
    m3 = c3 + e * mf
    s[S_T3] = c3 + e * a
    e = s[S_T4] - c4
    m4 = c4 + e * mf
    s[S_T4] = c4 + e * a

    t0 = s[S_TIME]
    s[S_TIME] = t0 + dt
    thrust = m1 + m2 + m3 + m4
    if s[S_ON_GROUND] != 0.0:
        if thrust <= k[K_WEIGHT]:
            return  # resting: held by the ground (state already levelled and still)
        s[S_ON_GROUND] = 0.0

    xy = k[K_XY]
    tx = xy * (m1 - m2 - m3 + m4)
    ty = xy * (m1 + m2 - m3 - m4)
    tz = k[K_CS] * (m1 - m2 + m3 - m4)
    if k[K_PAYLOAD] > 0.0 and k[K_YAW_FX] != 0.0:
        # control-spec §4: bias + ripple per payload, evaluated at mid-step
        tz += k[K_YBIAS] + k[K_YRIPPLE] * math.sin(k[K_YW] * (t0 + 0.5 * dt))

    p = s[S_P]
    q = s[S_Q]
    r = s[S_R]
    kw = k[K_KDW]
    if kw != 0.0:
        # angular damper (SIH_KDW) on the rates at the start of the step: its time constant
        # J/kw (> 1 s for SIH) is a thousand physics steps, so holding it over a step is exact enough
        tx -= kw * p
        ty -= kw * q
        tz -= kw * r
    bx = k[K_BX]
    by = k[K_BY]
    bz = k[K_BZ]
    kd = k[K_KD]
    ax = k[K_AX] * tx
    ay = k[K_AY] * ty
    az = k[K_AZ] * tz
    tm = thrust * k[K_INV_MASS]  # specific thrust (m/s^2)
    # Translational derivative, thrust direction -R e3 = -(2(xz + wy), 2(yz - wx), 1 - 2(x^2 + y^2)):
    #   v' = n2 (xz + wy, yz - wx, 0) + tm2 (0, 0, x^2 + y^2) + g e3 + kd (wind - v)
    # with the constant parts folded once per step. A stage velocity is v + h k_prev, so its drag
    # term is kd (wind - v) - kd h k_prev (d0 - kd h k_prev), and the position update needs no stage
    # velocities: x1 = x + dt v + dt^2/6 (k1 + k2 + k3).
    n2 = -2.0 * tm
    tm2 = 2.0 * tm
    # Quaternion derivative q' = 1/2 q (x) w: the 1/2 is folded into the stage step sizes qh, qf.
    hdt = k[K_HDT]
    qh = k[K_QH]
    qf = k[K_QF]
    s6 = k[K_S6]
    sx = k[K_SX]
    sq = k[K_SQ]
    kdh = kd * hdt
    kdf = kd * dt

    vx = s[S_VX]
    vy = s[S_VY]
    vz = s[S_VZ]
    dx0 = kd * (k[K_WIND_N] - vx)
    dy0 = kd * (k[K_WIND_E] - vy)
    dz0 = k[K_G] - tm + kd * (k[K_WIND_D] - vz)
    qw = s[S_QW]
    qx = s[S_QX]
    qy = s[S_QY]
    qz = s[S_QZ]

    # ---- stage 1 (at the start)
    k1vx = n2 * (qx * qz + qw * qy) + dx0
    k1vy = n2 * (qy * qz - qw * qx) + dy0
    k1vz = tm2 * (qx * qx + qy * qy) + dz0
    k1qw = -(qx * p + qy * q + qz * r)
    k1qx = qw * p + qy * r - qz * q
    k1qy = qw * q + qz * p - qx * r
    k1qz = qw * r + qx * q - qy * p
    k1p = ax + bx * q * r
    k1q = ay + by * p * r
    k1r = az + bz * p * q

    # ---- stage 2 (mid-point with k1)
    a2w = qw + qh * k1qw
    a2x = qx + qh * k1qx
    a2y = qy + qh * k1qy
    a2z = qz + qh * k1qz
    p2 = p + hdt * k1p
    q2 = q + hdt * k1q
    r2 = r + hdt * k1r
    k2vx = n2 * (a2x * a2z + a2w * a2y) + dx0 - kdh * k1vx
    k2vy = n2 * (a2y * a2z - a2w * a2x) + dy0 - kdh * k1vy
    k2vz = tm2 * (a2x * a2x + a2y * a2y) + dz0 - kdh * k1vz
    k2qw = -(a2x * p2 + a2y * q2 + a2z * r2)
    k2qx = a2w * p2 + a2y * r2 - a2z * q2
    k2qy = a2w * q2 + a2z * p2 - a2x * r2
    k2qz = a2w * r2 + a2x * q2 - a2y * p2
    k2p = ax + bx * q2 * r2
    k2q = ay + by * p2 * r2
    k2r = az + bz * p2 * q2

    # ---- stage 3 (mid-point with k2)
    a3w = qw + qh * k2qw
    a3x = qx + qh * k2qx
    a3y = qy + qh * k2qy
    a3z = qz + qh * k2qz
    p3 = p + hdt * k2p
    q3 = q + hdt * k2q
    r3 = r + hdt * k2r
    k3vx = n2 * (a3x * a3z + a3w * a3y) + dx0 - kdh * k2vx
    k3vy = n2 * (a3y * a3z - a3w * a3x) + dy0 - kdh * k2vy
    k3vz = tm2 * (a3x * a3x + a3y * a3y) + dz0 - kdh * k2vz
    k3qw = -(a3x * p3 + a3y * q3 + a3z * r3)
    k3qx = a3w * p3 + a3y * r3 - a3z * q3
    k3qy = a3w * q3 + a3z * p3 - a3x * r3
    k3qz = a3w * r3 + a3x * q3 - a3y * p3
    k3p = ax + bx * q3 * r3
    k3q = ay + by * p3 * r3
    k3r = az + bz * p3 * q3

    # ---- stage 4 (end point with k3)
    a4w = qw + qf * k3qw
    a4x = qx + qf * k3qx
    a4y = qy + qf * k3qy
    a4z = qz + qf * k3qz
    p4 = p + dt * k3p
    q4 = q + dt * k3q
    r4 = r + dt * k3r
    k4vx = n2 * (a4x * a4z + a4w * a4y) + dx0 - kdf * k3vx
    k4vy = n2 * (a4y * a4z - a4w * a4x) + dy0 - kdf * k3vy
    k4vz = tm2 * (a4x * a4x + a4y * a4y) + dz0 - kdf * k3vz
    k4qw = -(a4x * p4 + a4y * q4 + a4z * r4)
    k4qx = a4w * p4 + a4y * r4 - a4z * q4
    k4qy = a4w * q4 + a4z * p4 - a4x * r4
    k4qz = a4w * r4 + a4x * q4 - a4y * p4
    k4p = ax + bx * q4 * r4
    k4q = ay + by * p4 * r4
    k4r = az + bz * p4 * q4

    s[S_X] += dt * vx + sx * (k1vx + k2vx + k3vx)
    s[S_Y] += dt * vy + sx * (k1vy + k2vy + k3vy)
    z = s[S_Z] + dt * vz + sx * (k1vz + k2vz + k3vz)
    vx += s6 * (k1vx + 2.0 * (k2vx + k3vx) + k4vx)
    vy += s6 * (k1vy + 2.0 * (k2vy + k3vy) + k4vy)
    vz += s6 * (k1vz + 2.0 * (k2vz + k3vz) + k4vz)
    qw += sq * (k1qw + 2.0 * (k2qw + k3qw) + k4qw)
    qx += sq * (k1qx + 2.0 * (k2qx + k3qx) + k4qx)
    qy += sq * (k1qy + 2.0 * (k2qy + k3qy) + k4qy)
    qz += sq * (k1qz + 2.0 * (k2qz + k3qz) + k4qz)
    s[S_P] = p + s6 * (k1p + 2.0 * (k2p + k3p) + k4p)
    s[S_Q] = q + s6 * (k1q + 2.0 * (k2q + k3q) + k4q)
    s[S_R] = r + s6 * (k1r + 2.0 * (k2r + k3r) + k4r)
    # RK4 drifts off the unit sphere by O(dt^5) per step: project back. 1/sqrt(n2) to
    # first order about 1, exact to O((1 - n2)^2) ~ 1e-24 here.
    n = 1.5 - 0.5 * (qw * qw + qx * qx + qy * qy + qz * qz)
    qw *= n
    qx *= n
    qy *= n
    qz *= n
    s[S_VX] = vx
    s[S_VY] = vy
    s[S_VZ] = vz

    if z < 0.0:
        s[S_Z] = z
        s[S_QW] = qw
        s[S_QX] = qx
        s[S_QY] = qy
        s[S_QZ] = qz
        return
    # touchdown: judge the impact, then rest on the ground
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy)
    if speed > CRASH_SPEED_M_S or cos_tilt < _COS_CRASH_TILT:
        s[S_CRASHED] = 1.0
    s[S_Z] = 0.0
    s[S_VX] = 0.0
    s[S_VY] = 0.0
    s[S_VZ] = 0.0
    s[S_P] = 0.0
    s[S_Q] = 0.0
    s[S_R] = 0.0
    # level roll/pitch, keep the heading
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    s[S_QW] = math.cos(0.5 * yaw)
    s[S_QX] = 0.0
    s[S_QY] = 0.0
    s[S_QZ] = math.sin(0.5 * yaw)
    s[S_ON_GROUND] = 1.0


@kernel("void(float64[::1], float64[::1], float64, int64, float64, float64, float64, float64)", lazy=True)
def rigid_body_advance(s, k, dt, n, c1, c2, c3, c4):
    """``n`` steps of ``rigid_body_step`` with the same rotor commands."""
    for _ in range(n):
        rigid_body_step(s, k, dt, c1, c2, c3, c4)


@kernel("void(float64[:, ::1], float64[:, ::1], float64, float64[:, ::1])", lazy=True)
def rigid_body_step_batch(s, k, dt, cmd):
    """One step of ``dt`` s for each of N vehicles: row i of ``s`` (N, S_LEN) and ``k`` (N, K_LEN)
    with the rotor commands ``cmd[i]`` (N, 4); the very kernel ``RigidBody.step`` calls."""
    for i in range(s.shape[0]):
        rigid_body_step(s[i], k[i], dt, cmd[i, 0], cmd[i, 1], cmd[i, 2], cmd[i, 3])


@kernel("UniTuple(float64, 3)(float64, float64, float64, float64)")
def quaternion_euler(qw, qx, qy, qz):
    """ZYX Euler angles (roll, pitch, yaw) (rad) of the unit quaternion (w, x, y, z), body FRD to
    world NED: the one conversion of the truth, the onboard loop and the measurement."""
    sp = 2.0 * (qw * qy - qz * qx)
    if sp > 1.0:
        sp = 1.0
    elif sp < -1.0:
        sp = -1.0
    return (math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy)), math.asin(sp),
            math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz)))


@kernel("void(float64[::1], float64[::1])")
def truth_vector(s, out):
    """The true state of ``s`` as a StateEstimate's 12 fields in order (``out``: x, y, z (m, NED),
    vx, vy, vz (m/s), roll, pitch, yaw (rad, ZYX), p, q, r (rad/s)): RigidBody.fill_state, and
    what the compiled closed loop samples each control period."""
    out[0] = s[S_X]
    out[1] = s[S_Y]
    out[2] = s[S_Z]
    out[3] = s[S_VX]
    out[4] = s[S_VY]
    out[5] = s[S_VZ]
    out[6], out[7], out[8] = quaternion_euler(s[S_QW], s[S_QX], s[S_QY], s[S_QZ])
    out[9] = s[S_P]
    out[10] = s[S_Q]
    out[11] = s[S_R]


def set_step_constants(k, dt: float, tau_s: float) -> None:
    """Write the rotor-lag discretisation and the RK4 stage sizes for a step of ``dt`` s into one
    vehicle's constants array ``k`` (a K_LEN vector, or a row of a batch)."""
    if not dt > 0.0:
        raise ValueError(f"dt must be > 0 s, got {dt!r}")
    a = math.exp(-dt / tau_s)
    k[K_LAG_DT] = dt
    k[K_LAG_A] = a
    k[K_LAG_MEAN] = tau_s / dt * (1.0 - a)  # mean of exp(-t/tau) over [0, dt]
    # RK4 stage sizes: half step (velocity, rates), quarter and half step (quaternion, whose
    # derivative's 1/2 is folded in), dt/6 and the position and quaternion weights
    s6 = dt / 6.0
    k[K_HDT] = 0.5 * dt
    k[K_QH] = 0.25 * dt
    k[K_QF] = 0.5 * dt
    k[K_S6] = s6
    k[K_SX] = s6 * dt
    k[K_SQ] = 0.5 * s6



class RigidBody:
    """The vehicle's true state and its integrator.

    ``step(dt, rotor_cmd_n)`` advances by ``dt`` seconds with four commanded rotor thrusts (N).
    The state is read through properties (truth; nothing here is noisy or delayed). It lives in
    the float64 array ``state_array`` (layout ``S_*``) beside the constants ``constants_array``
    (``K_*``), which the compiled kernel ``rigid_body_step`` advances.
    """

    __slots__ = ("params", "_yaw_fx", "_s", "_k", "_payload", "_mass", "_jxx", "_jyy", "_jzz", "_tau",
                 "_lag_dt", "_kstep", "_tv")

    def __init__(self, params: VehicleParams = VehicleParams.mambo(), payload_kg: float = 0.0,
                 payload_yaw_effects: bool = True) -> None:
        if not isinstance(params, VehicleParams):
            raise TypeError(f"params must be VehicleParams, got {type(params).__name__}")
        self.params = params
        self._s = np.zeros(S_LEN)
        self._k = k = np.zeros(K_LEN)
        k[K_G] = params.gravity_m_s2
        k[K_XY] = params.arm_xy_m
        k[K_CS] = params.torque_coeff_m * params.rotor_spin[0]  # spin is +-(1, -1, 1, -1)
        k[K_TMAX] = params.rotor_max_thrust_n
        k[K_KDW] = params.angular_drag_nm_per_rad_s
        k[K_YW] = _TWO_PI * params.payload_yaw_ripple_hz
        self._tau = params.motor_tau_s
        self._lag_dt = -1.0
        self._kstep = rigid_body_step
        self._tv = np.zeros(12)  # fill_state's buffer (truth_vector)
        self.payload_yaw_effects = payload_yaw_effects
        self._payload = 0.0
        self._set_mass(0.0)
        self.payload_kg = payload_kg
        self.reset()

    @property
    def state_array(self) -> np.ndarray:
        """The state (layout S_*), the array the kernel integrates in place (read-only use)."""
        return self._s

    @property
    def constants_array(self) -> np.ndarray:
        """The kernel's constants (layout K_*; read-only use)."""
        return self._k

    @property
    def payload_yaw_effects(self) -> bool:
        """Whether the payload's yaw bias and ripple (control-spec §4) act on the body."""
        return self._yaw_fx

    @payload_yaw_effects.setter
    def payload_yaw_effects(self, value: bool) -> None:
        self._yaw_fx = bool(value)
        self._k[K_YAW_FX] = 1.0 if self._yaw_fx else 0.0

    @property
    def wind_n(self) -> float:
        """Wind (m/s, NED north), set by the owner."""
        return self._k.item(K_WIND_N)

    @wind_n.setter
    def wind_n(self, value: float) -> None:
        self._k[K_WIND_N] = value

    @property
    def wind_e(self) -> float:
        return self._k.item(K_WIND_E)

    @wind_e.setter
    def wind_e(self, value: float) -> None:
        self._k[K_WIND_E] = value

    @property
    def wind_d(self) -> float:
        return self._k.item(K_WIND_D)

    @wind_d.setter
    def wind_d(self, value: float) -> None:
        self._k[K_WIND_D] = value

    # ---- set-up -------------------------------------------------------------------------
    def reset(self, x_m: float = 0.0, y_m: float = 0.0, z_m: float = 0.0, yaw_rad: float = 0.0,
              vx_m_s: float = 0.0, vy_m_s: float = 0.0, vz_m_s: float = 0.0,
              rotor_thrusts_n: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
              roll_rad: float = 0.0, pitch_rad: float = 0.0, t_s: float = 0.0) -> None:
        """Place the vehicle: position (m, NED), ZYX attitude (rad), velocity (m/s), rotor
        thrusts (N), at rest (zero body rates). ``z_m >= 0`` puts it on the ground (velocity and
        roll/pitch then ignored). Sets the time to ``t_s`` (s), clears the crash flag; keeps
        the payload and the wind."""
        vals = [_finite(n, v) for n, v in (
            ("x_m", x_m), ("y_m", y_m), ("z_m", z_m), ("yaw_rad", yaw_rad), ("vx_m_s", vx_m_s),
            ("vy_m_s", vy_m_s), ("vz_m_s", vz_m_s), ("roll_rad", roll_rad), ("pitch_rad", pitch_rad))]
        x, y, z, yaw, vx, vy, vz, roll, pitch = vals
        t_s = _finite("t_s", t_s)
        rt = tuple(rotor_thrusts_n)
        if len(rt) != 4:
            raise ValueError(f"rotor_thrusts_n needs 4 values, got {rotor_thrusts_n!r}")
        tmax = self._k.item(K_TMAX)
        rt = [min(max(_finite("rotor_thrusts_n", t), 0.0), tmax) for t in rt]
        s = self._s
        s[S_X], s[S_Y] = x, y
        s[S_P] = s[S_Q] = s[S_R] = 0.0
        s[S_T1:S_T4 + 1] = rt
        s[S_TIME] = t_s
        s[S_CRASHED] = 0.0
        if z >= 0.0:
            s[S_Z] = 0.0
            s[S_ON_GROUND] = 1.0
            s[S_VX] = s[S_VY] = s[S_VZ] = 0.0
            roll = pitch = 0.0
        else:
            s[S_Z] = z
            s[S_ON_GROUND] = 0.0
            s[S_VX], s[S_VY], s[S_VZ] = vx, vy, vz
        cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
        cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
        cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
        s[S_QW] = cr * cp * cy + sr * sp * sy
        s[S_QX] = sr * cp * cy - cr * sp * sy
        s[S_QY] = cr * sp * cy + sr * cp * sy
        s[S_QZ] = cr * cp * sy - sr * sp * cy

    def set_body_rates(self, p_rad_s: float, q_rad_s: float, r_rad_s: float) -> None:
        """Set the body rates (rad/s, FRD) of a vehicle in flight (for tests and scenarios)."""
        p, q, r = (_finite(n, v) for n, v in (("p", p_rad_s), ("q", q_rad_s), ("r", r_rad_s)))
        if not self.on_ground:
            self._s[S_P:S_R + 1] = (p, q, r)

    def _set_mass(self, payload_kg: float) -> None:
        prm = self.params
        k = self._k
        self._payload = payload_kg
        self._mass = prm.mass_kg + payload_kg
        inv_mass = 1.0 / self._mass
        k[K_PAYLOAD] = payload_kg
        k[K_INV_MASS] = inv_mass
        k[K_WEIGHT] = self._mass * prm.gravity_m_s2
        jxx, jyy, jzz = prm.inertia_kg_m2(payload_kg)
        self._jxx, self._jyy, self._jzz = jxx, jyy, jzz
        # Euler's equations, diagonal J: p' = ax tau_x + bx q r, etc.
        k[K_AX], k[K_AY], k[K_AZ] = 1.0 / jxx, 1.0 / jyy, 1.0 / jzz
        k[K_BX], k[K_BY], k[K_BZ] = (jyy - jzz) / jxx, (jzz - jxx) / jyy, (jxx - jyy) / jzz
        k[K_YBIAS] = payload_kg * prm.payload_yaw_bias_nm_per_kg
        k[K_YRIPPLE] = payload_kg * prm.payload_yaw_ripple_nm_per_kg
        k[K_KD] = prm.linear_drag_n_per_m_s * inv_mass  # drag per unit mass (1/s)

    def constants_with_payload(self, payload_kg: float) -> np.ndarray:
        """A copy of the constants array as it would be with ``payload_kg`` on board (the same
        validation as setting ``payload_kg``); this body is left as it was. The compiled closed
        loop applies a scenario's payload changes by copying such rows in."""
        old = self._payload
        self.payload_kg = payload_kg
        out = self._k.copy()
        self._set_mass(old)
        return out

    @property
    def payload_kg(self) -> float:
        """Payload on board (kg); mass and inertia change at the instant it is set."""
        return self._payload

    @payload_kg.setter
    def payload_kg(self, value: float) -> None:
        v = _finite("payload_kg", value)
        if not 0.0 <= v <= self.params.max_payload_kg:
            raise ValueError(
                f"payload_kg must be in [0, {self.params.max_payload_kg}] kg, got {value!r}")
        self._set_mass(v)

    # ---- integration --------------------------------------------------------------------
    def step(self, dt: float, rotor_cmd_n: tuple[float, float, float, float]) -> None:
        """Advance ``dt`` seconds (> 0) with the four rotor thrust commands (N, D1..D4).

        Commands are clamped to [0, rotor_max_thrust_n]; NaN is treated as 0. Fixed-step RK4
        with the rotors' mean thrusts over the step held constant (kernel ``rigid_body_step``).
        """
        c1, c2, c3, c4 = rotor_cmd_n
        if dt != self._lag_dt:
            set_step_constants(self._k, dt, self._tau)
            self._lag_dt = dt
        self._kstep(self._s, self._k, dt, c1, c2, c3, c4)

    def _prepare(self, dt: float) -> None:
        """Make the constants array hold the step constants of ``dt`` (before a compiled caller
        runs rigid_body_step itself)."""
        if dt != self._lag_dt:
            set_step_constants(self._k, dt, self._tau)
            self._lag_dt = dt

    def advance(self, dt: float, n: int, rotor_cmd_n: tuple[float, float, float, float]) -> None:
        """``n`` steps of ``dt`` s with the same rotor commands (one kernel call)."""
        c1, c2, c3, c4 = rotor_cmd_n
        if dt != self._lag_dt:
            set_step_constants(self._k, dt, self._tau)
            self._lag_dt = dt
        rigid_body_advance(self._s, self._k, float(dt), int(n), float(c1), float(c2), float(c3), float(c4))

    # ---- read-only truth ----------------------------------------------------------------
    def onboard_view(self) -> tuple:
        """(qw, qx, qy, qz, p, q, r) as floats: what the onboard loop reads each period."""
        return tuple(self._s[S_QW:S_R + 1].tolist())

    @property
    def t_s(self) -> float:
        """Time integrated since the last reset (s)."""
        return self._s.item(S_TIME)

    @property
    def position_ned_m(self) -> tuple[float, float, float]:
        return tuple(self._s[S_X:S_Z + 1].tolist())

    @property
    def velocity_ned_m_s(self) -> tuple[float, float, float]:
        return tuple(self._s[S_VX:S_VZ + 1].tolist())

    @property
    def quaternion(self) -> tuple[float, float, float, float]:
        """Unit quaternion (w, x, y, z), body FRD to world NED."""
        return tuple(self._s[S_QW:S_QZ + 1].tolist())

    @property
    def body_rates_rad_s(self) -> tuple[float, float, float]:
        return tuple(self._s[S_P:S_R + 1].tolist())

    @property
    def euler_rad(self) -> tuple[float, float, float]:
        """ZYX Euler angles (roll, pitch, yaw) (rad)."""
        return quaternion_euler(*self._s[S_QW:S_QZ + 1].tolist())

    @property
    def rotor_thrusts_n(self) -> tuple[float, float, float, float]:
        """Actual (lagged) thrust of D1..D4 at the end of the last step (N)."""
        return tuple(self._s[S_T1:S_T4 + 1].tolist())

    @property
    def thrust_n(self) -> float:
        """Actual collective thrust (N)."""
        t1, t2, t3, t4 = self._s[S_T1:S_T4 + 1].tolist()
        return t1 + t2 + t3 + t4

    @property
    def mass_kg(self) -> float:
        """True mass including payload (kg)."""
        return self._mass

    @property
    def inertia_kg_m2(self) -> tuple[float, float, float]:
        """True principal inertia including payload (kg m^2)."""
        return (self._jxx, self._jyy, self._jzz)

    @property
    def on_ground(self) -> bool:
        return self._s.item(S_ON_GROUND) != 0.0

    @property
    def crashed(self) -> bool:
        """Latched: a touchdown was too fast or too tilted since the last reset."""
        return self._s.item(S_CRASHED) != 0.0

    @property
    def accel_ned_m_s2(self) -> tuple[float, float, float]:
        """Acceleration (m/s^2, NED) with the current rotor thrusts; zero while resting."""
        if self.on_ground:
            return (0.0, 0.0, 0.0)
        _x, _y, _z, vx, vy, vz, qw, qx, qy, qz, _p, _q, _r, t1, t2, t3, t4 = self._s[:S_T4 + 1].tolist()
        k = self._k
        inv_mass = k.item(K_INV_MASS)
        tm = (t1 + t2 + t3 + t4) * inv_mass
        kd = self.params.linear_drag_n_per_m_s * inv_mass
        return (
            -tm * 2.0 * (qx * qz + qw * qy) - kd * (vx - k.item(K_WIND_N)),
            -tm * 2.0 * (qy * qz - qw * qx) - kd * (vy - k.item(K_WIND_E)),
            k.item(K_G) - tm * (1.0 - 2.0 * (qx * qx + qy * qy)) - kd * (vz - k.item(K_WIND_D)),
        )

    def fill_state(self, out: StateEstimate) -> StateEstimate:
        """Write the true state into ``out`` (no allocation on the hot path) and return it
        (kernel ``truth_vector``, the same conversion the compiled closed loop makes)."""
        tv = self._tv
        truth_vector(self._s, tv)
        (out.x_m, out.y_m, out.z_m, out.vx_m_s, out.vy_m_s, out.vz_m_s, out.roll_rad, out.pitch_rad, out.yaw_rad,
         out.p_rad_s, out.q_rad_s, out.r_rad_s) = tv.tolist()
        return out

    def state(self) -> StateEstimate:
        """A new StateEstimate of the true state."""
        return self.fill_state(StateEstimate())

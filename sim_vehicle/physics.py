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
(held constant through the step's fixed-step RK4). Plain floats and ``math`` only: one 1 ms
step costs ~9 us on this project's 2-core server (CPython 3.11).

Ground: the plane z = 0 (NED, so the vehicle flies at z < 0). The vehicle starts resting on it.
While resting, position is held, velocity and rates are zero and roll/pitch are levelled
(yaw is kept); it lifts off in the first step whose mean thrust exceeds the weight. A touchdown
(z crossing 0 in flight) lands it again; a touchdown faster than ``crash_speed_m_s`` or tilted
more than ``crash_tilt_rad`` sets the latched ``crashed`` flag (the body still rests on the
ground and may lift off again; what a crash means is the caller's business).
"""

from __future__ import annotations

import math

from controllers.types import StateEstimate
from sim_vehicle.params import VehicleParams

__all__ = ["RigidBody", "CRASH_SPEED_M_S", "CRASH_TILT_RAD"]

CRASH_SPEED_M_S = 2.0  # touchdown faster than this (m/s, any direction) is a crash
CRASH_TILT_RAD = math.radians(60.0)  # touchdown tilted more than this is a crash

_TWO_PI = 2.0 * math.pi


def _finite(name: str, value: float) -> float:
    if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


class RigidBody:
    """The vehicle's true state and its integrator.

    ``step(dt, rotor_cmd_n)`` advances by ``dt`` seconds with four commanded rotor thrusts (N).
    The state is read through properties (truth; nothing here is noisy or delayed).
    """

    __slots__ = (
        "params", "payload_yaw_effects",
        # state
        "_x", "_y", "_z", "_vx", "_vy", "_vz", "_qw", "_qx", "_qy", "_qz", "_p", "_q", "_r",
        "_t1", "_t2", "_t3", "_t4", "_time", "_on_ground", "_crashed", "_payload",
        # wind (NED, m/s), set by the owner
        "wind_n", "wind_e", "wind_d",
        # derived constants
        "_mass", "_inv_mass", "_weight", "_jxx", "_jyy", "_jzz", "_ax", "_ay", "_az",
        "_bx", "_by", "_bz", "_drag", "_kdw", "_g", "_xy", "_cs", "_tmax", "_tau", "_lag_dt", "_lag_a",
        "_lag_mean", "_ybias", "_yripple", "_yw", "_kd", "_step_k", "_dt_k",
    )

    def __init__(self, params: VehicleParams = VehicleParams.mambo(), payload_kg: float = 0.0,
                 payload_yaw_effects: bool = True) -> None:
        if not isinstance(params, VehicleParams):
            raise TypeError(f"params must be VehicleParams, got {type(params).__name__}")
        self.params = params
        self.payload_yaw_effects = bool(payload_yaw_effects)
        self._g = params.gravity_m_s2
        self._xy = params.arm_xy_m
        self._cs = params.torque_coeff_m * params.rotor_spin[0]  # spin is +-(1, -1, 1, -1)
        self._tmax = params.rotor_max_thrust_n
        self._tau = params.motor_tau_s
        self._drag = params.linear_drag_n_per_m_s
        self._kdw = params.angular_drag_nm_per_rad_s
        self._yw = _TWO_PI * params.payload_yaw_ripple_hz
        self._lag_dt = -1.0
        self._lag_a = 0.0
        self._lag_mean = 0.0
        self._dt_k = (0.0,) * 6
        self.wind_n = self.wind_e = self.wind_d = 0.0
        self._payload = 0.0
        self._set_mass(0.0)
        self.payload_kg = payload_kg
        self.reset()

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
        rt = [min(max(_finite("rotor_thrusts_n", t), 0.0), self._tmax) for t in rt]
        self._x, self._y = x, y
        self._p = self._q = self._r = 0.0
        self._t1, self._t2, self._t3, self._t4 = rt
        self._time = t_s
        self._crashed = False
        if z >= 0.0:
            self._z = 0.0
            self._on_ground = True
            self._vx = self._vy = self._vz = 0.0
            roll = pitch = 0.0
        else:
            self._z = z
            self._on_ground = False
            self._vx, self._vy, self._vz = vx, vy, vz
        cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
        cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
        cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
        self._qw = cr * cp * cy + sr * sp * sy
        self._qx = sr * cp * cy - cr * sp * sy
        self._qy = cr * sp * cy + sr * cp * sy
        self._qz = cr * cp * sy - sr * sp * cy

    def set_body_rates(self, p_rad_s: float, q_rad_s: float, r_rad_s: float) -> None:
        """Set the body rates (rad/s, FRD) of a vehicle in flight (for tests and scenarios)."""
        p, q, r = (_finite(n, v) for n, v in (("p", p_rad_s), ("q", q_rad_s), ("r", r_rad_s)))
        if not self._on_ground:
            self._p, self._q, self._r = p, q, r

    def _set_mass(self, payload_kg: float) -> None:
        prm = self.params
        self._payload = payload_kg
        self._mass = prm.mass_kg + payload_kg
        self._inv_mass = 1.0 / self._mass
        self._weight = self._mass * prm.gravity_m_s2
        jxx, jyy, jzz = prm.inertia_kg_m2(payload_kg)
        self._jxx, self._jyy, self._jzz = jxx, jyy, jzz
        # Euler's equations, diagonal J: p' = ax tau_x + bx q r, etc.
        self._ax, self._ay, self._az = 1.0 / jxx, 1.0 / jyy, 1.0 / jzz
        self._bx, self._by, self._bz = (jyy - jzz) / jxx, (jzz - jxx) / jyy, (jxx - jyy) / jzz
        self._ybias = payload_kg * prm.payload_yaw_bias_nm_per_kg
        self._yripple = payload_kg * prm.payload_yaw_ripple_nm_per_kg
        self._kd = self._drag * self._inv_mass  # drag per unit mass (1/s)
        # step()'s mass-dependent constants in one tuple: one load and an unpack instead of ten
        # attribute loads per step
        self._step_k = (self._ax, self._ay, self._az, self._bx, self._by, self._bz,
                        self._inv_mass, self._kd)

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
        with the rotors' mean thrusts over the step held constant.
        """
        c1, c2, c3, c4 = rotor_cmd_n
        tmax = self._tmax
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
        if dt != self._lag_dt:
            if not dt > 0.0:
                raise ValueError(f"dt must be > 0 s, got {dt!r}")
            a = math.exp(-dt / self._tau)
            self._lag_dt = dt
            self._lag_a = a
            self._lag_mean = self._tau / dt * (1.0 - a)  # mean of exp(-t/tau) over [0, dt]
            # RK4 stage sizes: half step (velocity, rates), quarter and half step (quaternion,
            # whose derivative's 1/2 is folded in), dt/6 and the position and quaternion weights
            s6 = dt / 6.0
            self._dt_k = (0.5 * dt, 0.25 * dt, 0.5 * dt, s6, s6 * dt, 0.5 * s6)
        a = self._lag_a
        mf = self._lag_mean
        # exact first-order lag: T(t) = c + (T0 - c) exp(-t/tau)
        e = self._t1 - c1
        m1 = c1 + e * mf
        self._t1 = c1 + e * a
        e = self._t2 - c2
        m2 = c2 + e * mf
        self._t2 = c2 + e * a
        e = self._t3 - c3
        m3 = c3 + e * mf
        self._t3 = c3 + e * a
        e = self._t4 - c4
        m4 = c4 + e * mf
        self._t4 = c4 + e * a

        t0 = self._time
        self._time = t0 + dt
        thrust = m1 + m2 + m3 + m4
        if self._on_ground:
            if thrust <= self._weight:
                return  # resting: held by the ground (state already levelled and still)
            self._on_ground = False

        xy = self._xy
        tx = xy * (m1 - m2 - m3 + m4)
        ty = xy * (m1 + m2 - m3 - m4)
        tz = self._cs * (m1 - m2 + m3 - m4)
        if self._payload > 0.0 and self.payload_yaw_effects:
            # control-spec §4: bias + ripple per payload, evaluated at mid-step
            tz += self._ybias + self._yripple * math.sin(self._yw * (t0 + 0.5 * dt))

        kw = self._kdw
        if kw:
            # angular damper (SIH_KDW) on the rates at the start of the step: its time constant
            # J/kw (> 1 s for SIH) is a thousand physics steps, so holding it over a step is exact enough
            tx -= kw * self._p
            ty -= kw * self._q
            tz -= kw * self._r
        jax, jay, jaz, bx, by, bz, inv_mass, kd = self._step_k
        ax, ay, az = jax * tx, jay * ty, jaz * tz
        tm = thrust * inv_mass  # specific thrust (m/s^2)
        # Translational derivative, thrust direction -R e3 = -(2(xz + wy), 2(yz - wx), 1 - 2(x^2 + y^2)):
        #   v' = n2 (xz + wy, yz - wx, 0) + tm2 (0, 0, x^2 + y^2) + g e3 + kd (wind - v)
        # with the constant parts folded once per step (this method is the simulator's hot spot).
        # A stage velocity is v + h k_prev, so its drag term is kd (wind - v) - kd h k_prev
        # (d0 - kd h k_prev), and the position update needs no stage velocities:
        # x1 = x + dt v + dt^2/6 (k1 + k2 + k3).
        n2 = -2.0 * tm
        tm2 = 2.0 * tm
        # Quaternion derivative q' = 1/2 q (x) w: the 1/2 is folded into the stage step sizes qh, qf.
        hdt, qh, qf, s, sx, sq = self._dt_k
        kdh = kd * hdt
        kdf = kd * dt

        vx, vy, vz = self._vx, self._vy, self._vz
        dx0 = kd * (self.wind_n - vx)
        dy0 = kd * (self.wind_e - vy)
        dz0 = self._g - tm + kd * (self.wind_d - vz)
        qw, qx, qy, qz = self._qw, self._qx, self._qy, self._qz
        p, q, r = self._p, self._q, self._r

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

        self._x += dt * vx + sx * (k1vx + k2vx + k3vx)
        self._y += dt * vy + sx * (k1vy + k2vy + k3vy)
        z = self._z + dt * vz + sx * (k1vz + k2vz + k3vz)
        vx += s * (k1vx + 2.0 * (k2vx + k3vx) + k4vx)
        vy += s * (k1vy + 2.0 * (k2vy + k3vy) + k4vy)
        vz += s * (k1vz + 2.0 * (k2vz + k3vz) + k4vz)
        qw += sq * (k1qw + 2.0 * (k2qw + k3qw) + k4qw)
        qx += sq * (k1qx + 2.0 * (k2qx + k3qx) + k4qx)
        qy += sq * (k1qy + 2.0 * (k2qy + k3qy) + k4qy)
        qz += sq * (k1qz + 2.0 * (k2qz + k3qz) + k4qz)
        self._p = p + s * (k1p + 2.0 * (k2p + k3p) + k4p)
        self._q = q + s * (k1q + 2.0 * (k2q + k3q) + k4q)
        self._r = r + s * (k1r + 2.0 * (k2r + k3r) + k4r)
        # RK4 drifts off the unit sphere by O(dt^5) per step: project back. 1/sqrt(n2) to
        # first order about 1, exact to O((1 - n2)^2) ~ 1e-24 here.
        n = 1.5 - 0.5 * (qw * qw + qx * qx + qy * qy + qz * qz)
        qw *= n
        qx *= n
        qy *= n
        qz *= n
        self._vx, self._vy, self._vz = vx, vy, vz

        if z < 0.0:
            self._z = z
            self._qw, self._qx, self._qy, self._qz = qw, qx, qy, qz
            return
        # touchdown: judge the impact, then rest on the ground
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy)
        if speed > CRASH_SPEED_M_S or cos_tilt < _COS_CRASH_TILT:
            self._crashed = True
        self._z = 0.0
        self._vx = self._vy = self._vz = 0.0
        self._p = self._q = self._r = 0.0
        # level roll/pitch, keep the heading
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        self._qw, self._qx, self._qy, self._qz = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
        self._on_ground = True

    # ---- read-only truth ----------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Time integrated since the last reset (s)."""
        return self._time

    @property
    def position_ned_m(self) -> tuple[float, float, float]:
        return (self._x, self._y, self._z)

    @property
    def velocity_ned_m_s(self) -> tuple[float, float, float]:
        return (self._vx, self._vy, self._vz)

    @property
    def quaternion(self) -> tuple[float, float, float, float]:
        """Unit quaternion (w, x, y, z), body FRD to world NED."""
        return (self._qw, self._qx, self._qy, self._qz)

    @property
    def body_rates_rad_s(self) -> tuple[float, float, float]:
        return (self._p, self._q, self._r)

    @property
    def euler_rad(self) -> tuple[float, float, float]:
        """ZYX Euler angles (roll, pitch, yaw) (rad)."""
        qw, qx, qy, qz = self._qw, self._qx, self._qy, self._qz
        sp = 2.0 * (qw * qy - qz * qx)
        if sp > 1.0:
            sp = 1.0
        elif sp < -1.0:
            sp = -1.0
        return (
            math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy)),
            math.asin(sp),
            math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz)),
        )

    @property
    def rotor_thrusts_n(self) -> tuple[float, float, float, float]:
        """Actual (lagged) thrust of D1..D4 at the end of the last step (N)."""
        return (self._t1, self._t2, self._t3, self._t4)

    @property
    def thrust_n(self) -> float:
        """Actual collective thrust (N)."""
        return self._t1 + self._t2 + self._t3 + self._t4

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
        return self._on_ground

    @property
    def crashed(self) -> bool:
        """Latched: a touchdown was too fast or too tilted since the last reset."""
        return self._crashed

    @property
    def accel_ned_m_s2(self) -> tuple[float, float, float]:
        """Acceleration (m/s^2, NED) with the current rotor thrusts; zero while resting."""
        if self._on_ground:
            return (0.0, 0.0, 0.0)
        qw, qx, qy, qz = self._qw, self._qx, self._qy, self._qz
        tm = (self._t1 + self._t2 + self._t3 + self._t4) * self._inv_mass
        kd = self._drag * self._inv_mass
        return (
            -tm * 2.0 * (qx * qz + qw * qy) - kd * (self._vx - self.wind_n),
            -tm * 2.0 * (qy * qz - qw * qx) - kd * (self._vy - self.wind_e),
            self._g - tm * (1.0 - 2.0 * (qx * qx + qy * qy)) - kd * (self._vz - self.wind_d),
        )

    def fill_state(self, out: StateEstimate) -> StateEstimate:
        """Write the true state into ``out`` (no allocation on the hot path) and return it."""
        qw, qx, qy, qz = self._qw, self._qx, self._qy, self._qz
        sp = 2.0 * (qw * qy - qz * qx)
        if sp > 1.0:
            sp = 1.0
        elif sp < -1.0:
            sp = -1.0
        out.x_m = self._x
        out.y_m = self._y
        out.z_m = self._z
        out.vx_m_s = self._vx
        out.vy_m_s = self._vy
        out.vz_m_s = self._vz
        out.roll_rad = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
        out.pitch_rad = math.asin(sp)
        out.yaw_rad = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        out.p_rad_s = self._p
        out.q_rad_s = self._q
        out.r_rad_s = self._r
        return out

    def state(self) -> StateEstimate:
        """A new StateEstimate of the true state."""
        return self.fill_state(StateEstimate())


_COS_CRASH_TILT = math.cos(CRASH_TILT_RAD)

"""Attitude loops: roll/pitch PID to torque (eq. 6 corrected, E6) and a yaw-rate loop.

Roll and pitch (FRD body, ZYX Euler angles, e = measured - reference):

    tau_phi   = Jxx * (phi_r''   - kp*e_phi   - kd*e_phi_dot   - ki*int e_phi)      (E6)
    tau_theta = Jyy * (theta_r'' - kp*e_theta - kd*e_theta_dot - ki*int e_theta)

The paper's eq. 6 has the same sign problem as eq. 3 and no inertia although it outputs torques
(E6). Positive roll torque rolls right, positive pitch torque pitches the nose up (FRD).

Rates: e_dot is taken from the gyro (p for roll, q for pitch), never from differentiated angles.
This is the small-angle approximation of the Euler rates: exactly, phi' = p + (q sin(phi) +
r cos(phi)) tan(theta) and theta' = q cos(phi) - r sin(phi) (W(phi, theta) of E2), so the damping
term is off by O(tilt * rate) while the vehicle tilts and yaws at once. PX4 and the Parrot
Simulink model make the same choice; the attitude references here are held (phi_r' = phi_r'' = 0).

Yaw (attitude-thrust mode, DESIGN.md): a rate loop ``tau_psi = Jzz*(kp_r (r_r - r) + ki_r int
(r_r - r))`` with conditional-integration anti-windup tracks the body yaw rate the offboard
fixed-time law commands; ``yaw_rate_from_angle`` gives the optional "track q's yaw" mode
``r_r = kp_psi * wrap(psi_r - psi)``, clamped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controllers import laws as L
from controllers.jit import kernel
from controllers.laws import law_update
from controllers.pid import PidAxis, PidGains
from controllers.types import StateEstimate

__all__ = ["AttitudeGains", "AttitudeController"]

_INF = math.inf

# constants of the compiled attitude loop (attitude_update's c)
A_MAX_TILT, A_MAX_RATE, A_LO_X, A_HI_X, A_LO_Y, A_HI_Y, A_LO_Z, A_HI_Z, A_JXX, A_JYY, A_JZZ = range(11)
A_LEN = 11


def _default_tilt_pid() -> PidGains:
    return PidGains(kp=250.0, ki=25.0, kd=28.0, integral_limit=2.0)


@dataclass(frozen=True, slots=True)
class AttitudeGains:
    """Gains of the onboard attitude loops.

    roll, pitch: PidGains in angular-acceleration units (kp 1/s^2, kd 1/s, ki 1/s^3), multiplied
        by Jxx/Jyy to give N m.
    yaw_rate_kp (1/s), yaw_rate_ki (1/s^2): yaw-rate loop, times Jzz to give N m.
    yaw_angle_kp (1/s): yaw angle error -> yaw-rate command for the "track q's yaw" case.
    max_yaw_rate_rad_s: clamp on the yaw-rate command (rad/s).
    max_tilt_rad: clamp on the roll and pitch references (rad), in (0, pi/2).
    """

    roll: PidGains = field(default_factory=_default_tilt_pid)
    pitch: PidGains = field(default_factory=_default_tilt_pid)
    yaw_rate_kp: float = 15.0
    yaw_rate_ki: float = 30.0
    yaw_angle_kp: float = 4.0
    max_yaw_rate_rad_s: float = 3.0
    max_tilt_rad: float = math.radians(35.0)

    def __post_init__(self) -> None:
        for name in ("roll", "pitch"):
            if not isinstance(getattr(self, name), PidGains):
                raise ValueError(f"{name} must be PidGains, got {type(getattr(self, name)).__name__}")
        for name in ("yaw_rate_kp", "yaw_angle_kp", "max_yaw_rate_rad_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        v = self.yaw_rate_ki
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ValueError(f"yaw_rate_ki must be a finite number >= 0, got {v!r}")
        t = self.max_tilt_rad
        if not (isinstance(t, (int, float)) and 0.0 < t < math.pi / 2):
            raise ValueError(f"max_tilt_rad must be in (0, pi/2), got {t!r}")

    @classmethod
    def default(cls) -> "AttitudeGains":
        """Tuned for the Mambo (model.py inertia, 20 ms motor lag, 200..1000 Hz loop).

        Roll/pitch kp 250, kd 28, ki 25: a 10 deg tilt step overshoots ~1 % and settles to 2 %
        in ~0.3 s at 200..1000 Hz with a 20 ms lag and one-sample delay; it stays stable with a
        40 ms lag (~11 % overshoot). The small ki only trims a torque bias (CoM offset); a larger
        one puts a slow zero near the origin and overshoots raw steps. Yaw rate kp 15 (1/s):
        with the 20 ms lag the rate loop has zeta ~ 0.9 and a bandwidth well above the offboard
        yaw law's surface poles (-6).
        """
        return cls()


class AttitudeController:
    """Onboard roll/pitch attitude loop and yaw-rate loop (torques in N m, FRD).

    ``update`` returns (tau_x, tau_y, tau_z); ``update_values`` is the same on plain floats.
    The sub-loops are exposed as ``roll_axis``, ``pitch_axis`` (PidAxis on the angle) and
    ``yaw_rate_axis`` (PidAxis on e = r - r_r with kd = 0) for logs; ``saturated`` is
    (roll, pitch, yaw) after the last update.
    """

    __slots__ = (
        "gains", "jxx", "jyy", "jzz", "roll_axis", "pitch_axis", "yaw_rate_axis",
        "_max_tilt", "_max_rate", "_kpsi", "_tl_key", "_ag", "_ast", "_c",
    )

    def __init__(self, gains: AttitudeGains, jxx: float, jyy: float, jzz: float) -> None:
        if not isinstance(gains, AttitudeGains):
            raise TypeError(f"gains must be AttitudeGains, got {type(gains).__name__}")
        for name, v in (("jxx", jxx), ("jyy", jyy), ("jzz", jzz)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0 (kg m^2), got {v!r}")
        self.gains = gains
        self.jxx = float(jxx)
        self.jyy = float(jyy)
        self.jzz = float(jzz)
        self.roll_axis = PidAxis(gains.roll)
        self.pitch_axis = PidAxis(gains.pitch)
        # e = r - r_r, so v = -kp e - ki int e = kp (r_r - r) + ki int (r_r - r).
        self.yaw_rate_axis = PidAxis(PidGains(kp=gains.yaw_rate_kp, ki=gains.yaw_rate_ki, kd=0.0))
        self._max_tilt = float(gains.max_tilt_rad)
        self._max_rate = float(gains.max_yaw_rate_rad_s)
        self._kpsi = float(gains.yaw_angle_kp)
        # the compiled loop's arrays: the three axes' constants and states as rows (the PidAxis
        # objects read and write them), and the loop's own constants (A_*)
        self._ag = np.zeros((3, L.G_LEN))
        self._ast = np.zeros((3, L.L_LEN))
        for row, axis in enumerate((self.roll_axis, self.pitch_axis, self.yaw_rate_axis)):
            axis.bind(self._ag[row], self._ast[row])
        self._c = np.zeros(A_LEN)
        self._c[A_MAX_TILT] = self._max_tilt
        self._c[A_MAX_RATE] = self._max_rate
        self._c[A_JXX], self._c[A_JYY], self._c[A_JZZ] = self.jxx, self.jyy, self.jzz
        self._tl_key: tuple | None = None  # the torque_limits that the A_LO_X.. window was computed for

    @property
    def saturated(self) -> tuple[bool, bool, bool]:
        """(roll, pitch, yaw) clamped in the last update."""
        sat = self._ast[:, L.L_SATURATED].tolist()
        return (sat[0] != 0.0, sat[1] != 0.0, sat[2] != 0.0)

    def reset(self) -> None:
        self.roll_axis.reset()
        self.pitch_axis.reset()
        self.yaw_rate_axis.reset()

    def yaw_rate_from_angle(self, yaw_r: float, yaw: float) -> float:
        """Yaw-rate command (rad/s) to track the yaw angle yaw_r: kp_psi * wrap(yaw_r - yaw), clamped."""
        err = yaw_r - yaw
        if err > math.pi or err <= -math.pi:
            err = math.atan2(math.sin(err), math.cos(err))
        r = self._kpsi * err
        m = self._max_rate
        return m if r > m else (-m if r < -m else r)

    def update(
        self,
        roll_r: float,
        pitch_r: float,
        yaw_rate_r: float,
        state: StateEstimate,
        dt: float,
        torque_limits: tuple[float, float, float] = (_INF, _INF, _INF),
    ) -> tuple[float, float, float]:
        """One period: references (rad, rad, rad/s), the state estimate, dt (s) -> torques (N m).

        The references are clamped to max_tilt_rad and max_yaw_rate_rad_s; torques to
        +/- torque_limits (N m, each > 0), with anti-windup in every loop.
        """
        return self.update_values(
            roll_r, pitch_r, yaw_rate_r, state.roll_rad, state.pitch_rad,
            state.p_rad_s, state.q_rad_s, state.r_rad_s, dt, torque_limits,
        )

    def _set_limits(self, torque_limits: tuple[float, float, float]) -> None:
        # The acceleration window of each PidAxis.update call, combined with the axis's own
        # output clamp exactly as PidAxis.update combines them (cached: the limits rarely change).
        lx, ly, lz = torque_limits
        out = []
        for axis, lim, j in ((self.roll_axis, lx, self.jxx), (self.pitch_axis, ly, self.jyy),
                             (self.yaw_rate_axis, lz, self.jzz)):
            v_min, v_max = -lim / j, lim / j
            out.append(v_min if v_min > axis._omin else axis._omin)
            out.append(v_max if v_max < axis._omax else axis._omax)
        self._c[A_LO_X:A_HI_Z + 1] = out
        self._tl_key = tuple(torque_limits)

    def update_values(
        self,
        roll_r: float,
        pitch_r: float,
        yaw_rate_r: float,
        roll: float,
        pitch: float,
        p: float,
        q: float,
        r: float,
        dt: float,
        torque_limits: tuple[float, float, float] = (_INF, _INF, _INF),
    ) -> tuple[float, float, float]:
        """``update`` on plain floats: the measured roll, pitch (rad) and body rates p, q, r
        (rad/s) instead of a StateEstimate (the onboard loop calls this at 500 Hz)."""
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt!r}")
        key = self._tl_key
        if torque_limits is not key and torque_limits != key:
            self._set_limits(torque_limits)
        return attitude_update(self._ag, self._ast, self._c, roll_r, pitch_r, yaw_rate_r, roll, pitch, p, q, r, dt)


@kernel("UniTuple(float64, 3)(float64[:, ::1], float64[:, ::1], float64[::1], float64, float64, float64, float64, "
        "float64, float64, float64, float64, float64)")
def attitude_update(g, st, c, roll_r, pitch_r, yaw_rate_r, roll, pitch, p, q, r, dt):
    """AttitudeController.update_values, compiled: the three axes' laws (rows of ``g``/``st``,
    controllers.laws.law_update) with the loop's constants ``c`` (A_*) -> torques (N m)."""
    mt = c[A_MAX_TILT]
    roll_r = mt if roll_r > mt else (-mt if roll_r < -mt else roll_r)
    pitch_r = mt if pitch_r > mt else (-mt if pitch_r < -mt else pitch_r)
    mr = c[A_MAX_RATE]
    yaw_rate_r = mr if yaw_rate_r > mr else (-mr if yaw_rate_r < -mr else yaw_rate_r)
    # Small-angle Euler rates: phi' ~ p, theta' ~ q (see the module docstring); e_dot from the gyro.
    ex = roll - roll_r
    if ex > math.pi or ex <= -math.pi:  # roll near +/-pi (inverted): keep the short way round
        ex = math.atan2(math.sin(ex), math.cos(ex))
    vx = law_update(g[0], st[0], ex, p, 1.0, 0.0, dt, c[A_LO_X], c[A_HI_X], 0.0)
    vy = law_update(g[1], st[1], pitch - pitch_r, q, 1.0, 0.0, dt, c[A_LO_Y], c[A_HI_Y], 0.0)
    # yaw rate: e = r - r_r, e_dot = 0 and kd = 0 by construction (so no D term and s = e)
    vz = law_update(g[2], st[2], r - yaw_rate_r, 0.0, 1.0, 0.0, dt, c[A_LO_Z], c[A_HI_Z], 0.0)
    return (c[A_JXX] * vx, c[A_JYY] * vy, c[A_JZZ] * vz)

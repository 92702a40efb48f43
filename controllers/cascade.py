"""The offboard control cascade: position PID -> tilt, altitude law -> thrust, yaw law -> yaw command.

One object, one ``step(state, reference, dt) -> Setpoint`` per control period, in either setpoint mode
of DESIGN.md:

* ``attitude``: roll/pitch references from the position loop, the yaw law's angular acceleration
  integrated into a body yaw-rate command, collective thrust normalised by the nominal maximum;
* ``torque``: the paper-exact alternative, where the roll/pitch PID of eq. 6 (corrected, E6) also
  runs here and the yaw law's output is a torque.

Altitude and yaw laws share one interface (``update(e, e_dot, ref_acc, dt, v_min, v_max, f1)``),
so the fixed-time law and its PID baselines swap without touching this file.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from controllers import laws as L
from controllers.attitude import AttitudeController, AttitudeGains, attitude_update
from controllers.fixed_time import FixedTimeGains, FixedTimeSMC, SwitchingFunction
from controllers.jit import kernel
from controllers.laws import law_update
from controllers.model import NominalModel
from controllers.outer_loop import tilt_kernel
from controllers.pid import PidAxis, PidGains
from controllers.types import Reference, Setpoint, SetpointMode, StateEstimate


class ControllerKind(str, enum.Enum):
    """The altitude/yaw law flown. The x/y position loop is the same PID for all."""

    FXT = "fxt"  # fixed-time SMC, sat boundary layer (default)
    FXT_SGN = "fxt-sgn"  # fixed-time SMC with the literal sgn of the paper
    FXT_SIGMOID = "fxt-sigmoid"  # fixed-time SMC with s/(|s|+eps)
    PID = "pid"  # PID tuned on the same cost (control-spec §4)
    PID_MATCHED = "pid-matched"  # the FxT law linearised inside its boundary layer

    @property
    def is_fixed_time(self) -> bool:
        return self in (ControllerKind.FXT, ControllerKind.FXT_SGN, ControllerKind.FXT_SIGMOID)


class YawQ(str, enum.Enum):
    """What the attitude setpoint's q carries as yaw (CascadeGains.yaw_q)."""

    MEASURED = "measured"
    INTEGRATED = "integrated"


_INTEGRATED = YawQ.INTEGRATED

# module-level alias: looking an Enum member up on its class costs ~0.15 us on the hot path
_ATTITUDE = SetpointMode.ATTITUDE

SWITCHING = {
    ControllerKind.FXT: SwitchingFunction.SAT,
    ControllerKind.FXT_SGN: SwitchingFunction.SGN,
    ControllerKind.FXT_SIGMOID: SwitchingFunction.SIGMOID,
}


@dataclass(frozen=True, slots=True)
class CascadeGains:
    """All gains of the cascade. Altitude/yaw gains in acceleration units (control-spec §4)."""

    altitude_fxt: FixedTimeGains = field(default_factory=FixedTimeGains.altitude_default)
    yaw_fxt: FixedTimeGains = field(default_factory=FixedTimeGains.yaw_default)
    altitude_pid: PidGains = field(default_factory=PidGains.altitude_tuned)
    yaw_pid: PidGains = field(default_factory=PidGains.yaw_tuned)
    position: PidGains = field(default_factory=PidGains.position_default)
    attitude: AttitudeGains = field(default_factory=AttitudeGains.default)
    max_tilt_rad: float = math.radians(25.0)
    max_yaw_rate_rad_s: float = math.radians(200.0)
    # Proportional gain (1/s) of the vehicle's yaw-rate loop that the attitude mode assumes for its
    # lead term: sending r_int + v/k_r makes the rate-loop error decay on its own, so the yaw law
    # sees psi'' = v instead of v filtered by the rate loop (which limit-cycles). 0 disables it.
    yaw_rate_loop_kp: float = 15.0
    # Tracking anti-windup of the integrated yaw-rate command (rad/s): it stays within this band of
    # the measured body rate. When the mixer has no yaw authority (thrust saturated) the rate loop
    # cannot follow, and an unbounded integral would wind up to a large yaw rate (-118 deg/s seen
    # with 2 deg of yaw error); 1 rad/s is where the emulator's rate loop saturates its yaw torque.
    yaw_rate_track_band_rad_s: float = 1.0
    # The yaw-acceleration bound of the attitude mode (rad/s^2); None: the nominal model's yaw
    # torque limit over Jzz. An autopilot that shapes the yaw itself needs its own (ArduPilot's
    # ATC_ACCEL_Y_MAX): a law that asks for more than the vehicle follows winds up and cycles.
    yaw_accel_limit_rad_s2: float | None = None
    # What q's yaw carries (YawQ): the measured yaw (the vehicle's yaw P loop then sees no error and
    # the body yaw rate alone turns it: PX4, whose q tracking is P + feed-forward), or the integral
    # of the yaw-rate command (ArduPilot, which advances q by the feed-forward rate between
    # setpoints and shapes towards it), kept within yaw_q_band_rad of the measured yaw.
    yaw_q: YawQ = YawQ.MEASURED
    yaw_q_band_rad: float = 0.1
    # Collective-thrust ceiling as a fraction of max_thrust_n (the altitude law saturates there, with
    # its anti-windup): a real vehicle is never left with a full-thrust setpoint on the wire (a
    # killed app's last setpoint is what the autopilot flies until its failsafe, issue 16).
    thrust_ceiling_norm: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.thrust_ceiling_norm) and 0.0 < self.thrust_ceiling_norm <= 1.0):
            raise ValueError(f"thrust_ceiling_norm must be in (0, 1], got {self.thrust_ceiling_norm!r}")
        object.__setattr__(self, "yaw_q", YawQ(self.yaw_q))  # accepts the value's text too
        if self.yaw_accel_limit_rad_s2 is not None and not (
                math.isfinite(self.yaw_accel_limit_rad_s2) and self.yaw_accel_limit_rad_s2 > 0.0):
            raise ValueError(f"yaw_accel_limit_rad_s2 must be > 0 or None, got {self.yaw_accel_limit_rad_s2!r}")
        if not (math.isfinite(self.yaw_q_band_rad) and self.yaw_q_band_rad > 0.0):
            raise ValueError(f"yaw_q_band_rad must be > 0, got {self.yaw_q_band_rad!r}")
        if not (0.0 < self.max_tilt_rad < math.radians(60.0)):
            raise ValueError(f"max_tilt_rad must be in (0, 60 deg), got {self.max_tilt_rad!r}")
        if not (math.isfinite(self.max_yaw_rate_rad_s) and self.max_yaw_rate_rad_s > 0.0):
            raise ValueError(f"max_yaw_rate_rad_s must be > 0, got {self.max_yaw_rate_rad_s!r}")
        if not (math.isfinite(self.yaw_rate_track_band_rad_s) and self.yaw_rate_track_band_rad_s > 0.0):
            raise ValueError(f"yaw_rate_track_band_rad_s must be > 0, got {self.yaw_rate_track_band_rad_s!r}")
        if not (math.isfinite(self.yaw_rate_loop_kp) and self.yaw_rate_loop_kp >= 0.0):
            raise ValueError(f"yaw_rate_loop_kp must be >= 0, got {self.yaw_rate_loop_kp!r}")


def make_laws(kind: ControllerKind, gains: CascadeGains) -> tuple[FixedTimeSMC | PidAxis, FixedTimeSMC | PidAxis]:
    """Build the (altitude, yaw) laws of one controller kind."""
    kind = ControllerKind(kind)
    if kind.is_fixed_time:
        sw = SWITCHING[kind]
        return (FixedTimeSMC(gains.altitude_fxt.with_switching(sw)),
                FixedTimeSMC(gains.yaw_fxt.with_switching(sw)))
    if kind is ControllerKind.PID_MATCHED:
        return (FixedTimeSMC(FixedTimeGains.pid_matched(gains.altitude_fxt)),
                FixedTimeSMC(FixedTimeGains.pid_matched(gains.yaw_fxt)))
    return PidAxis(gains.altitude_pid), PidAxis(gains.yaw_pid)


# ---- the compiled step's arrays ----------------------------------------------------------------
# constants (C_*), read once from the model and gains
(C_G, C_MASS, C_TMAX, C_TCAP, C_COS_FLOOR, C_TAN_MAX_TILT, C_JZZ, C_JXX_JYY, C_R_MAX, C_R_BAND, C_A_LIM,
 C_YAW_TLIM, C_KR, C_TQ_ROLL, C_TQ_PITCH, C_TQ_YAW, C_YAW_Q_INT, C_YAW_Q_BAND, C_TORQUE_MODE) = range(19)
C_LEN = 19
# state (CS_*): the integrated yaw-rate command, and the yaw carried in q (YawQ.INTEGRATED)
CS_YAW_RATE_CMD, CS_YAW_INT, CS_HAS_YAW_INT = 0, 1, 2
CS_LEN = 3
# law rows of the (4, G_LEN) constants and (4, L_LEN) states
ROW_ALTITUDE, ROW_YAW, ROW_POS_X, ROW_POS_Y = 0, 1, 2, 3
# outputs (O_*): Setpoint's fields after ``mode``, in its order
O_LEN = 22
O_THRUST_SAT, O_YAW_SAT = 20, 21


class Cascade:
    """Position PID -> tilt, altitude law -> thrust, yaw law -> yaw command (DESIGN.md data flow).

    ``model`` is the controller's nominal copy of the vehicle: it never sees the payload.
    ``model`` and ``gains`` are fixed at construction (``step`` uses figures derived from them).
    The step is the compiled kernel ``cascade_step`` on this object's arrays; the law objects
    (``altitude``, ``yaw``, ``pos_x``, ``pos_y``, ``attitude``) keep their state in them.
    """

    __slots__ = (
        "model", "gains", "kind", "mode", "altitude", "yaw", "pos_x", "pos_y", "attitude",
        "_last", "_c", "_cs", "_lg", "_ls", "_out", "_tq_lims",
    )

    def __init__(
        self,
        model: NominalModel | None = None,
        kind: ControllerKind | str = ControllerKind.FXT,
        mode: SetpointMode | str = SetpointMode.ATTITUDE,
        gains: CascadeGains | None = None,
    ) -> None:
        self.model = model or NominalModel()
        self.gains = gains or CascadeGains()
        self.kind = ControllerKind(kind)
        self.mode = SetpointMode(mode)
        self._lg = np.zeros((4, L.G_LEN))
        self._ls = np.zeros((4, L.L_LEN))
        self._cs = np.zeros(CS_LEN)
        self._out = np.zeros(O_LEN)
        self._set_laws(*make_laws(self.kind, self.gains))
        self.pos_x = PidAxis(self.gains.position)
        self.pos_y = PidAxis(self.gains.position)
        self.pos_x.bind(self._lg[ROW_POS_X], self._ls[ROW_POS_X])
        self.pos_y.bind(self._lg[ROW_POS_Y], self._ls[ROW_POS_Y])
        self.attitude = AttitudeController(
            self.gains.attitude, self.model.jxx_kg_m2, self.model.jyy_kg_m2, self.model.jzz_kg_m2
        )
        m = self.model
        gn = self.gains
        self._tq_lims = (m.max_torque_roll_nm, m.max_torque_pitch_nm, m.max_torque_yaw_nm)
        self.attitude._set_limits(self._tq_lims)  # the torque mode's window, once
        c = self._c = np.zeros(C_LEN)
        c[C_G] = m.gravity_m_s2
        c[C_MASS] = m.mass_kg
        c[C_TMAX] = m.max_thrust_n
        c[C_TCAP] = m.max_thrust_n * gn.thrust_ceiling_norm
        c[C_COS_FLOOR] = math.cos(m.tilt_floor_rad)
        c[C_TAN_MAX_TILT] = math.tan(gn.max_tilt_rad)
        c[C_JZZ] = m.jzz_kg_m2
        c[C_JXX_JYY] = m.jxx_kg_m2 - m.jyy_kg_m2
        c[C_R_MAX] = gn.max_yaw_rate_rad_s
        c[C_R_BAND] = gn.yaw_rate_track_band_rad_s
        a_lim = gn.yaw_accel_limit_rad_s2
        c[C_A_LIM] = m.yaw_torque_limit_nm / m.jzz_kg_m2 if a_lim is None else a_lim  # attitude mode's bound
        c[C_YAW_TLIM] = m.yaw_torque_limit_nm
        c[C_KR] = gn.yaw_rate_loop_kp
        c[C_TQ_ROLL], c[C_TQ_PITCH], c[C_TQ_YAW] = self._tq_lims
        c[C_YAW_Q_INT] = 1.0 if gn.yaw_q is _INTEGRATED else 0.0
        c[C_YAW_Q_BAND] = gn.yaw_q_band_rad
        c[C_TORQUE_MODE] = 0.0 if self.mode is _ATTITUDE else 1.0
        self._last: Setpoint | None = None

    def _set_laws(self, altitude, yaw) -> None:
        altitude.bind(self._lg[ROW_ALTITUDE], self._ls[ROW_ALTITUDE])
        yaw.bind(self._lg[ROW_YAW], self._ls[ROW_YAW])
        self.altitude, self.yaw = altitude, yaw

    @property
    def yaw_rate_cmd(self) -> float:
        """The integrated yaw-rate command (rad/s) of the attitude mode."""
        return self._cs.item(CS_YAW_RATE_CMD)

    @yaw_rate_cmd.setter
    def yaw_rate_cmd(self, value: float) -> None:
        self._cs[CS_YAW_RATE_CMD] = value

    @property
    def yaw_int(self) -> float | None:
        """The integrated yaw-rate command carried in q (rad; YawQ.INTEGRATED), None before the first step."""
        cs = self._cs
        return cs.item(CS_YAW_INT) if cs.item(CS_HAS_YAW_INT) != 0.0 else None

    @yaw_int.setter
    def yaw_int(self, value: float | None) -> None:
        cs = self._cs
        cs[CS_HAS_YAW_INT] = 0.0 if value is None else 1.0
        cs[CS_YAW_INT] = 0.0 if value is None else value

    def reset(self, yaw_rate_rad_s: float = 0.0) -> None:
        """Forget integrators and the integrated yaw-rate command."""
        for law in (self.altitude, self.yaw, self.pos_x, self.pos_y):
            law.reset()
        self.attitude.reset()
        self.yaw_rate_cmd = yaw_rate_rad_s
        self.yaw_int = None
        self._last = None

    @property
    def last_setpoint(self) -> Setpoint | None:
        return self._last

    def switch_controller(self, kind: ControllerKind | str, state: StateEstimate, ref: Reference) -> None:
        """Swap the altitude/yaw laws live without a jump in thrust or yaw command (bumpless).

        The new laws' integrals are chosen so that, for the current errors, they command the same
        accelerations as the old ones did in the last period.
        """
        kind = ControllerKind(kind)
        altitude, yaw = make_laws(kind, self.gains)
        last = self._last
        if last is not None:
            altitude.bumpless_init(last.v_h_m_s2, state.h_m - ref.h.pos, state.vh_m_s - ref.h.vel, ref.h.acc)
            e_yaw, e_yaw_dot, f1 = self._yaw_errors(state, ref)
            yaw.bumpless_init(last.v_yaw_rad_s2, e_yaw, e_yaw_dot, ref.yaw.acc, f1)
        self.kind = kind
        self._set_laws(altitude, yaw)

    def _yaw_errors(self, st: StateEstimate, ref: Reference) -> tuple[float, float, float]:
        cr, sr = math.cos(st.roll_rad), math.sin(st.roll_rad)
        cp = max(math.cos(st.pitch_rad), 1e-3)
        yaw_rate = (st.q_rad_s * sr + st.r_rad_s * cr) / cp  # psi' from body rates (E2, W matrix row 3)
        e = math.atan2(math.sin(st.yaw_rad - ref.yaw.pos), math.cos(st.yaw_rad - ref.yaw.pos))
        m = self.model
        f1 = (m.jxx_kg_m2 - m.jyy_kg_m2) * st.p_rad_s * st.q_rad_s / m.jzz_kg_m2  # phi_psi1 (§2.2)
        return e, yaw_rate - ref.yaw.vel, f1

    def step(self, st: StateEstimate, ref: Reference, dt: float) -> Setpoint:
        """One control period: state estimate, references, dt (s) -> the setpoint (a new object).

        The computation is the compiled kernel ``cascade_step`` (one call per period).
        """
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt!r}")
        h_pos, h_vel, h_acc = ref.h
        yaw_pos, yaw_vel, yaw_acc = ref.yaw
        x_pos, x_vel, x_acc = ref.x
        y_pos, y_vel, y_acc = ref.y
        att = self.attitude
        out = self._out
        cascade_step(self._c, self._cs, self._lg, self._ls, att._ag, att._ast, att._c, out,
                     st.x_m, st.y_m, st.z_m, st.vx_m_s, st.vy_m_s, st.vz_m_s, st.roll_rad, st.pitch_rad, st.yaw_rad,
                     st.p_rad_s, st.q_rad_s, st.r_rad_s, h_pos, h_vel, h_acc, yaw_pos, yaw_vel, yaw_acc,
                     x_pos, x_vel, x_acc, y_pos, y_vel, y_acc, dt)
        o = out.tolist()
        sp = Setpoint(self.mode, *o[:O_THRUST_SAT], o[O_THRUST_SAT] != 0.0, o[O_YAW_SAT] != 0.0)
        self._last = sp
        return sp


@kernel("void(float64[::1], float64[::1], float64[:, ::1], float64[:, ::1], float64[:, ::1], float64[:, ::1], "
        "float64[::1], float64[::1], " + ", ".join(["float64"] * 25) + ")")
def cascade_step(c, cs, lg, ls, ag, ast, ac, out, x, y, z, vx, vy, vz, roll, pitch, yaw, p, q, r,
                 h_pos, h_vel, h_acc, yaw_pos, yaw_vel, yaw_acc, x_pos, x_vel, x_acc, y_pos, y_vel, y_acc, dt):
    """Cascade.step, compiled: constants ``c`` (C_*), state ``cs`` (CS_*), the laws' rows
    ``lg``/``ls`` (ROW_*), the attitude loop's arrays (torque mode), the state estimate and the
    references -> ``out`` (O_*: the Setpoint's fields after its mode)."""
    g = c[C_G]
    mass = c[C_MASS]
    tmax = c[C_TMAX]
    tcap = c[C_TCAP]
    cr = math.cos(roll)
    cpitch = math.cos(pitch)

    # Altitude (control-spec §2.1): v is the commanded vertical acceleration (up); the thrust
    # that produces it is m0 (g + v) / max(cos phi cos theta, cos floor), saturated to [0, Tmax].
    tilt_cos = cr * cpitch
    if c[C_COS_FLOOR] > tilt_cos:
        tilt_cos = c[C_COS_FLOOR]
    e_h = -z - h_pos  # h = -z (NED)
    v_h = law_update(lg[ROW_ALTITUDE], ls[ROW_ALTITUDE], e_h, -vz - h_vel, 1.0, h_acc, dt, -g,
                     tcap * tilt_cos / mass - g, 0.0)
    thrust_n = mass * (g + v_h) / tilt_cos
    if 0.0 > thrust_n:
        thrust_n = 0.0
    if tcap < thrust_n:
        thrust_n = tcap

    # Position (eq. 3 corrected, E3) -> desired horizontal acceleration -> tilt (eqs. 4-5, E4/E5),
    # limited so altitude keeps priority.
    e_x = x - x_pos
    e_y = y - y_pos
    ax = law_update(lg[ROW_POS_X], ls[ROW_POS_X], e_x, vx - x_vel, 1.0, x_acc, dt, -math.inf, math.inf, 0.0)
    ay = law_update(lg[ROW_POS_Y], ls[ROW_POS_Y], e_y, vy - y_vel, 1.0, y_acc, dt, -math.inf, math.inf, 0.0)
    roll_r, pitch_r, _limited = tilt_kernel(ax, ay, v_h, yaw, g, c[C_TAN_MAX_TILT])

    # Yaw (§2.2): the law computes a yaw angular acceleration command.
    sr = math.sin(roll)
    cp = 1e-3 if 1e-3 > cpitch else cpitch
    e_yaw_dot = (q * sr + r * cr) / cp - yaw_vel  # psi' from body rates (E2)
    d = yaw - yaw_pos
    e_yaw = math.atan2(math.sin(d), math.cos(d))
    f1 = c[C_JXX_JYY] * p * q / c[C_JZZ]  # phi_psi1 (§2.2)
    if c[C_TORQUE_MODE] == 0.0:
        # Integrate the acceleration into the body yaw-rate command that the vehicle's fast
        # yaw-rate loop tracks (DESIGN.md): the fixed-time law, not an onboard yaw-angle loop,
        # closes the yaw loop. Clamp the rate and stop pushing the law further into the clamp.
        r_max = c[C_R_MAX]
        a_lim = c[C_A_LIM]
        r_cmd = cs[CS_YAW_RATE_CMD]
        band = c[C_R_BAND]
        lo = r - band
        hi = r + band
        if lo < -r_max:
            lo = -r_max
        if r_max < hi:
            hi = r_max
        v_yaw = law_update(lg[ROW_YAW], ls[ROW_YAW], e_yaw, e_yaw_dot, 1.0, yaw_acc, dt,
                           0.0 if r_cmd <= lo else -a_lim, 0.0 if r_cmd >= hi else a_lim, f1)
        r_cmd = r_cmd + v_yaw * dt
        if r_cmd < lo:
            r_cmd = lo
        if hi < r_cmd:
            r_cmd = hi
        cs[CS_YAW_RATE_CMD] = r_cmd
        kr = c[C_KR]
        r_sp = r_cmd + (v_yaw / kr if kr > 0.0 else 0.0)
        if r_sp < -r_max:
            r_sp = -r_max
        if r_max < r_sp:
            r_sp = r_max
        tau_z = c[C_JZZ] * v_yaw
        yaw_q = yaw
        if c[C_YAW_Q_INT] != 0.0:
            # q's yaw for YawQ.INTEGRATED: the integral of the yaw-rate command from the measured
            # yaw, kept within the band of the measured yaw (wrapped, rad)
            yi = yaw if cs[CS_HAS_YAW_INT] == 0.0 else cs[CS_YAW_INT] + r_cmd * dt
            d = yi - yaw
            if d > math.pi or d <= -math.pi:
                d = math.atan2(math.sin(d), math.cos(d))
            qb = c[C_YAW_Q_BAND]
            if d > qb:
                d = qb
            elif d < -qb:
                d = -qb
            yi = yaw + d
            if yi > math.pi or yi <= -math.pi:
                yi = math.atan2(math.sin(yi), math.cos(yi))
            cs[CS_YAW_INT] = yi
            cs[CS_HAS_YAW_INT] = 1.0
            yaw_q = yi
        tau_x = 0.0
        tau_y = 0.0
        out[4] = yaw_q
        out[5] = r_sp
        out[9] = 0.0
        out[10] = 0.0
        out[11] = 0.0
    else:
        # tau_psi = Jzz0 cos(theta)/cos(phi) v (§2.2, E9 without the stray k_psi1 bias).
        gain = c[C_JZZ] * cp / (1e-3 if 1e-3 > cr else cr)
        a_lim = c[C_YAW_TLIM] / gain
        v_yaw = law_update(lg[ROW_YAW], ls[ROW_YAW], e_yaw, e_yaw_dot, 1.0, yaw_acc, dt, -a_lim, a_lim, f1)
        tau_x, tau_y, _tz = attitude_update(ag, ast, ac, roll_r, pitch_r, 0.0, roll, pitch, p, q, r, dt)
        tau_z = gain * v_yaw
        out[4] = yaw
        out[5] = 0.0
        out[9] = tau_x / c[C_TQ_ROLL]
        out[10] = tau_y / c[C_TQ_PITCH]
        out[11] = tau_z / c[C_TQ_YAW]
    out[0] = thrust_n
    out[1] = thrust_n / tmax
    out[2] = roll_r
    out[3] = pitch_r
    out[6] = tau_x
    out[7] = tau_y
    out[8] = tau_z
    out[12] = e_h
    out[13] = e_yaw
    out[14] = e_x
    out[15] = e_y
    out[16] = ls[ROW_ALTITUDE, L.L_S]
    out[17] = ls[ROW_YAW, L.L_S]
    out[18] = v_h
    out[19] = v_yaw
    out[O_THRUST_SAT] = ls[ROW_ALTITUDE, L.L_SATURATED]
    out[O_YAW_SAT] = ls[ROW_YAW, L.L_SATURATED]

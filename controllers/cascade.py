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

from controllers.attitude import AttitudeController, AttitudeGains
from controllers.fixed_time import FixedTimeGains, FixedTimeSMC, SwitchingFunction
from controllers.model import NominalModel
from controllers.outer_loop import tilt_from_acceleration_unchecked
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


class Cascade:
    """Position PID -> tilt, altitude law -> thrust, yaw law -> yaw command (DESIGN.md data flow).

    ``model`` is the controller's nominal copy of the vehicle: it never sees the payload.
    ``model`` and ``gains`` are fixed at construction (``step`` uses figures derived from them).
    """

    __slots__ = (
        "model", "gains", "kind", "mode", "altitude", "yaw", "pos_x", "pos_y", "attitude",
        "yaw_rate_cmd", "_cos_floor", "_last",
        # constants of step(), read from model and gains once (attribute chains cost on the hot path)
        "_g", "_mass", "_tmax", "_jzz", "_jxx_jyy", "_tan_max_tilt", "_r_max", "_r_band", "_a_lim",
        "_yaw_tlim", "_kr", "_tq_lims", "_tq_roll", "_tq_pitch", "_tq_yaw",
        "_yaw_q_integrated", "_yaw_q_band", "yaw_int", "_tcap",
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
        self.altitude, self.yaw = make_laws(self.kind, self.gains)
        self.pos_x = PidAxis(self.gains.position)
        self.pos_y = PidAxis(self.gains.position)
        self.attitude = AttitudeController(
            self.gains.attitude, self.model.jxx_kg_m2, self.model.jyy_kg_m2, self.model.jzz_kg_m2
        )
        m = self.model
        self._cos_floor = math.cos(m.tilt_floor_rad)
        self._g = m.gravity_m_s2
        self._mass = m.mass_kg
        self._tmax = m.max_thrust_n
        self._tcap = m.max_thrust_n * self.gains.thrust_ceiling_norm
        self._jzz = m.jzz_kg_m2
        self._jxx_jyy = m.jxx_kg_m2 - m.jyy_kg_m2
        self._tan_max_tilt = math.tan(self.gains.max_tilt_rad)
        self._r_max = self.gains.max_yaw_rate_rad_s
        self._r_band = self.gains.yaw_rate_track_band_rad_s
        self._yaw_tlim = m.yaw_torque_limit_nm
        a_lim = self.gains.yaw_accel_limit_rad_s2
        self._a_lim = m.yaw_torque_limit_nm / m.jzz_kg_m2 if a_lim is None else a_lim  # attitude mode's bound
        self._yaw_q_integrated = self.gains.yaw_q is _INTEGRATED
        self._yaw_q_band = self.gains.yaw_q_band_rad
        self.yaw_int: float | None = None  # the integrated yaw-rate command carried in q (rad)
        self._kr = self.gains.yaw_rate_loop_kp
        self._tq_roll = m.max_torque_roll_nm
        self._tq_pitch = m.max_torque_pitch_nm
        self._tq_yaw = m.max_torque_yaw_nm
        self._tq_lims = (m.max_torque_roll_nm, m.max_torque_pitch_nm, m.max_torque_yaw_nm)
        self.yaw_rate_cmd = 0.0
        self._last: Setpoint | None = None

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
        self.kind, self.altitude, self.yaw = kind, altitude, yaw

    def _yaw_errors(self, st: StateEstimate, ref: Reference) -> tuple[float, float, float]:
        cr, sr = math.cos(st.roll_rad), math.sin(st.roll_rad)
        cp = max(math.cos(st.pitch_rad), 1e-3)
        yaw_rate = (st.q_rad_s * sr + st.r_rad_s * cr) / cp  # psi' from body rates (E2, W matrix row 3)
        e = math.atan2(math.sin(st.yaw_rad - ref.yaw.pos), math.cos(st.yaw_rad - ref.yaw.pos))
        m = self.model
        f1 = (m.jxx_kg_m2 - m.jyy_kg_m2) * st.p_rad_s * st.q_rad_s / m.jzz_kg_m2  # phi_psi1 (§2.2)
        return e, yaw_rate - ref.yaw.vel, f1

    def _integrate_yaw_q(self, yaw: float, r_cmd: float, dt: float) -> float:
        """q's yaw for YawQ.INTEGRATED: the integral of the yaw-rate command from the measured yaw,
        kept within the band of the measured yaw (wrapped, rad)."""
        yi = self.yaw_int
        yi = yaw if yi is None else yi + r_cmd * dt
        d = yi - yaw
        if d > math.pi or d <= -math.pi:
            d = math.atan2(math.sin(d), math.cos(d))
        band = self._yaw_q_band
        if d > band:
            d = band
        elif d < -band:
            d = -band
        yi = yaw + d
        if yi > math.pi or yi <= -math.pi:
            yi = math.atan2(math.sin(yi), math.cos(yi))
        self.yaw_int = yi
        return yi

    def step(self, st: StateEstimate, ref: Reference, dt: float) -> Setpoint:
        """One control period: state estimate, references, dt (s) -> the setpoint (a new object).

        Hot path (200 Hz and up): constants are cached in __init__, the roll/pitch cosines are
        shared by the altitude and yaw laws, and min/max are written as comparisons (same
        results, NaN included).
        """
        g = self._g
        mass = self._mass
        tmax = self._tmax
        tcap = self._tcap
        roll = st.roll_rad
        pitch = st.pitch_rad
        cr = math.cos(roll)
        cpitch = math.cos(pitch)
        h_pos, h_vel, h_acc = ref.h
        yaw_pos, yaw_vel, yaw_acc = ref.yaw

        # Altitude (control-spec §2.1): v is the commanded vertical acceleration (up); the thrust
        # that produces it is m0 (g + v) / max(cos phi cos theta, cos floor), saturated to [0, Tmax].
        tilt_cos = cr * cpitch
        if self._cos_floor > tilt_cos:
            tilt_cos = self._cos_floor
        altitude = self.altitude
        e_h = -st.z_m - h_pos  # h = -z (NED)
        v_h = altitude.update(e_h, -st.vz_m_s - h_vel, h_acc, dt, -g, tcap * tilt_cos / mass - g)
        thrust_n = mass * (g + v_h) / tilt_cos
        if 0.0 > thrust_n:
            thrust_n = 0.0
        if tcap < thrust_n:
            thrust_n = tcap

        # Position (eq. 3 corrected, E3) -> desired horizontal acceleration -> tilt (eqs. 4-5, E4/E5),
        # limited so altitude keeps priority.
        x_pos, x_vel, x_acc = ref.x
        y_pos, y_vel, y_acc = ref.y
        e_x = st.x_m - x_pos
        e_y = st.y_m - y_pos
        ax = self.pos_x.update(e_x, st.vx_m_s - x_vel, x_acc, dt)
        ay = self.pos_y.update(e_y, st.vy_m_s - y_vel, y_acc, dt)
        roll_r, pitch_r, _tilt_limited = tilt_from_acceleration_unchecked(
            ax, ay, v_h, st.yaw_rad, g, self._tan_max_tilt)

        # Yaw (§2.2): the law computes a yaw angular acceleration command (errors as _yaw_errors).
        sr = math.sin(roll)
        cp = 1e-3 if 1e-3 > cpitch else cpitch
        e_yaw_dot = (st.q_rad_s * sr + st.r_rad_s * cr) / cp - yaw_vel  # psi' from body rates (E2)
        d = st.yaw_rad - yaw_pos
        e_yaw = math.atan2(math.sin(d), math.cos(d))
        f1 = self._jxx_jyy * st.p_rad_s * st.q_rad_s / self._jzz  # phi_psi1 (§2.2)
        yaw = self.yaw
        mode = self.mode
        if mode is _ATTITUDE:
            # Integrate the acceleration into the body yaw-rate command that the vehicle's fast
            # yaw-rate loop tracks (DESIGN.md): the fixed-time law, not an onboard yaw-angle loop,
            # closes the yaw loop. Clamp the rate and stop pushing the law further into the clamp.
            r_max = self._r_max
            a_lim = self._a_lim
            r_cmd = self.yaw_rate_cmd
            band = self._r_band
            lo = st.r_rad_s - band
            hi = st.r_rad_s + band
            if lo < -r_max:
                lo = -r_max
            if r_max < hi:
                hi = r_max
            v_yaw = yaw.update(e_yaw, e_yaw_dot, yaw_acc, dt,
                               0.0 if r_cmd <= lo else -a_lim, 0.0 if r_cmd >= hi else a_lim, f1)
            r_cmd = r_cmd + v_yaw * dt
            if r_cmd < lo:
                r_cmd = lo
            if hi < r_cmd:
                r_cmd = hi
            self.yaw_rate_cmd = r_cmd
            kr = self._kr
            r_sp = r_cmd + (v_yaw / kr if kr > 0.0 else 0.0)
            if r_sp < -r_max:
                r_sp = -r_max
            if r_max < r_sp:
                r_sp = r_max
            tau_z = self._jzz * v_yaw
            yaw_q = st.yaw_rad
            if self._yaw_q_integrated:
                yaw_q = self._integrate_yaw_q(st.yaw_rad, r_cmd, dt)
            sp = Setpoint(mode, thrust_n, thrust_n / tmax, roll_r, pitch_r, yaw_q, r_sp,
                          0.0, 0.0, tau_z, 0.0, 0.0, 0.0)
        else:
            # tau_psi = Jzz0 cos(theta)/cos(phi) v (§2.2, E9 without the stray k_psi1 bias).
            gain = self._jzz * cp / (1e-3 if 1e-3 > cr else cr)
            a_lim = self._yaw_tlim / gain
            v_yaw = yaw.update(e_yaw, e_yaw_dot, yaw_acc, dt, -a_lim, a_lim, f1)
            tau_x, tau_y, _ = self.attitude.update(roll_r, pitch_r, 0.0, st, dt, self._tq_lims)
            tau_z = gain * v_yaw
            sp = Setpoint(mode, thrust_n, thrust_n / tmax, roll_r, pitch_r, st.yaw_rad, 0.0,
                          tau_x, tau_y, tau_z,
                          tau_x / self._tq_roll, tau_y / self._tq_pitch, tau_z / self._tq_yaw)
        sp.e_h_m = e_h
        sp.e_yaw_rad = e_yaw
        sp.e_x_m = e_x
        sp.e_y_m = e_y
        sp.s_h = altitude.s
        sp.s_yaw = yaw.s
        sp.v_h_m_s2 = v_h
        sp.v_yaw_rad_s2 = v_yaw
        sp.thrust_saturated = altitude.saturated
        sp.yaw_saturated = yaw.saturated
        self._last = sp
        return sp

"""The emulator's own simple position controller for the non-offboard modes (TAKEOFF, HOLD, LAND).

Not the controller under study: a PX4-like stand-in so the vehicle can take off, hold and land by
itself (MAVSDK ``action.takeoff()/hold()/land()``, and the offboard-loss failsafe). Built from the
project's PID channel (``controllers.pid.PidAxis``, e = measured - reference, output a commanded
acceleration) and the outer loop's tilt mapping (``controllers.outer_loop.tilt_from_acceleration``,
corrected eqs. 4-5, E4/E5); the result drives ``SimVehicle.set_attitude_target`` with a yaw angle
(the onboard yaw loop holds it).

- x, y (NED) and altitude h = -z (up) each get a PID: x/y -> north/east acceleration, h -> vertical
  acceleration v_up. Thrust = m_hat (g + v_up) / (cos(phi) cos(theta)) with the tilt floored, where
  m_hat is the mass the caller passes (the emulator passes its true mass: PX4's hover-thrust
  estimator, MPC_USE_HTE, once converged).
- TAKEOFF: the altitude reference climbs at ``climb_speed_m_s`` from where the vehicle is to
  ``takeoff_alt_m`` above home (h = 0), x/y/yaw held where the climb started; the commander switches
  to HOLD near the top.
- HOLD: hold the position and yaw captured on entry (after TAKEOFF: the take-off altitude).
- LAND: the altitude reference descends at PX4's land speed (FlightTaskAuto::_getLandSpeed:
  ``land_speed_m_s`` [MPC_LAND_SPEED] below ``land_alt2_m`` [MPC_LAND_ALT2], ``rtl_descend_speed_m_s``
  [MPC_Z_V_AUTO_DN] above ``land_alt1_m`` [MPC_LAND_ALT1], linear in between; kept within ``land_lead_m`` below the
  vehicle so the error stays bounded at touchdown), its smoothed trajectory starting from the
  measured vertical velocity and acceleration as PX4's FlightTaskAuto does (jerk-limited by
  ``land_jerk_m_s3``, MPC_JERK_AUTO): entering LAND while accelerating upward climbs first; once the land detector reports ground contact,
  the thrust ramps to zero over ``land_ramp_s`` so maybe-landed / landed can follow.
- RTL (PX4 RTL::calculate_return_alt_from_cone_half_angle, cone 45 deg; to home, or to what
  ``rtl_destination`` chooses, e.g. the nearest rally point): climb to the return
  altitude (never down: ``rtl_return_alt_m`` far from home, less inside the RTL_MIN_DIST cone,
  twice the distance within NAV_ACC_RAD) at ``rtl_climb_speed_m_s``, fly home at ``rtl_speed_m_s``
  (accelerating and braking at ``target_accel_m_s2``), descend at
  ``rtl_descend_speed_m_s`` to ``rtl_descend_alt_m`` if above it (RTL_DESCEND_ALT), hover
  ``rtl_land_delay_s`` (RTL_LAND_DELAY; < 0 hovers for ever), then land as LAND does. A
  personality with another rule for the return altitude (ArduPilot's RTL_ALT and cone slope) sets
  ``Autopilot.return_altitude_rule``.
- External targets (OFFBOARD / GUIDED position, velocity and acceleration setpoints,
  :class:`PositionTarget`, set by ``set_target``): per axis (x/y together, h) the most
  significant quantity given is flown, the rest is feed-forward: a position moves the reference
  towards it at ``target_xy_speed_m_s`` / ``target_up_speed_m_s`` / ``target_down_speed_m_s``
  (accelerating and braking at ``target_accel_m_s2``, so a far target is not a step into the
  tilt limit), a velocity is ramped to at ``target_accel_m_s2`` and integrated into the
  position reference (kept within ``target_lead_m`` of the vehicle), an acceleration alone goes
  straight to the tilt/thrust mapping; a given velocity / acceleration rides along a position as
  feed-forward. Yaw: the given angle, else the given rate integrated, else held. Landed, a
  target is flown only once it asks to leave the ground (PX4 mc_pos_control's offboard
  ``want_takeoff``: position above, velocity or acceleration up) and only if
  ``targets_take_off`` (ArduPilot GUIDED needs MAV_CMD_NAV_TAKEOFF first). HOLD flies a
  ``set_hold_target`` position the same way (PX4's DO_REPOSITION).
- Idle (rotors at the armed idle) when disarmed, or landed in HOLD/LAND/RTL.

Capture happens whenever the controller becomes active or the mode changes, so every mode starts
from the vehicle's current state (no jump from a stale reference).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

from controllers.model import require_positive
from controllers.outer_loop import tilt_from_acceleration
from controllers.pid import PidAxis, PidGains
from controllers.types import StateEstimate
from sim_vehicle.personality.common import FlightMode

__all__ = ["AutopilotConfig", "AutopilotOutput", "Autopilot", "ardupilot_return_altitude", "NO_DESCEND_ALT_M",
           "PositionTarget", "TAKEOFF_WANT_MARGIN_M"]

# rtl_descend_alt_m for an autopilot without PX4's descend stage (ArduPilot lands from the return altitude)
NO_DESCEND_ALT_M = 1.0e6
# a landed vehicle takes a position target as a take-off request once it is this far above (m):
# PX4 takes any height above, but sensor noise on the ground must not start a take-off here
TAKEOFF_WANT_MARGIN_M = 0.1
_NAN = math.nan


def _altitude_gains() -> PidGains:
    # Triple pole at -2.5 rad/s: kd 7.5, kp 18.75, ki 15.6; the integral trims a residual
    # hover-thrust error of up to ki * 0.2 = 3 m/s^2.
    return PidGains.from_poles(2.5, 2.5, 2.5, integral_limit=0.2, output_min=-6.0, output_max=5.0)


@dataclass(frozen=True, slots=True)
class AutopilotConfig:
    """Gains and speeds (SI units).

    takeoff_alt_m [MIS_TAKEOFF_ALT]: take-off altitude above home (m).
    climb_speed_m_s: take-off climb rate (m/s). land_speed_m_s [MPC_LAND_SPEED] (m/s).
    land_lead_m: how far the descending reference may run below the vehicle (m).
    land_ramp_s: thrust ramp-down after ground contact (s).
    vertical_accel_m_s2: the climb/descent speed reference ramps at this rate (m/s^2), so a mode
        start is not a velocity step.
    max_tilt_rad: tilt limit of the position loop (rad). tilt_floor_rad: thrust tilt compensation
        divides by max(cos(phi) cos(theta), cos(tilt_floor_rad)).
    xy_gains, z_gains: PID gains of the horizontal and vertical channels.
    rtl_return_alt_m [RTL_RETURN_ALT] (m above home), rtl_min_dist_m [RTL_MIN_DIST] (m),
    rtl_cone_deg [RTL_CONE_ANG] (deg), nav_acc_rad_m [NAV_ACC_RAD] (m): PX4's return altitude;
    rtl_speed_m_s [MPC_XY_CRUISE]: ground speed of the return leg (m/s; PX4's RTL resets the
    cruise speed to it, whatever a mission's DO_CHANGE_SPEED set); home_tol_m: "at home" radius (m).
    rtl_climb_speed_m_s [MPC_Z_V_AUTO_UP]: RTL's climb to the return altitude (m/s).
    rtl_descend_alt_m [RTL_DESCEND_ALT] (m above home), rtl_descend_speed_m_s [MPC_Z_V_AUTO_DN]
    (m/s; also LAND's speed above land_alt1_m), rtl_land_delay_s [RTL_LAND_DELAY] (s; < 0: hover
    above home, never land). land_alt1_m [MPC_LAND_ALT1], land_alt2_m [MPC_LAND_ALT2]: LAND
    descends at rtl_descend_speed_m_s above land_alt1_m, at land_speed_m_s below land_alt2_m
    (m above home; PX4 raises ALT1 to ALT2 when set lower).
    land_jerk_m_s3 [MPC_JERK_AUTO]: jerk limit of LAND's vertical trajectory (m/s^3).
    target_xy_speed_m_s [MPC_XY_VEL_MAX / WPNAV_SPEED], target_up_speed_m_s [MPC_Z_VEL_MAX_UP /
    WPNAV_SPEED_UP], target_down_speed_m_s [MPC_Z_VEL_MAX_DN / WPNAV_SPEED_DN]: how fast the
    reference runs towards an external position target (m/s; the Mambo's, not a 2 kg quad's);
    target_accel_m_s2: its acceleration and braking, and the ramp of velocity targets (m/s^2);
    target_lead_m: a velocity target's integrated position stays this close to the vehicle (m).
    """

    takeoff_alt_m: float = 1.0
    climb_speed_m_s: float = 0.5
    land_speed_m_s: float = 0.5
    land_lead_m: float = 0.3
    land_ramp_s: float = 0.5
    vertical_accel_m_s2: float = 1.0
    max_tilt_rad: float = math.radians(20.0)
    tilt_floor_rad: float = math.radians(35.0)
    xy_gains: PidGains = field(default_factory=PidGains.position_default)
    z_gains: PidGains = field(default_factory=_altitude_gains)
    land_jerk_m_s3: float = 4.0
    rtl_return_alt_m: float = 60.0
    rtl_min_dist_m: float = 10.0
    rtl_cone_deg: float = 45.0
    nav_acc_rad_m: float = 10.0
    rtl_speed_m_s: float = 5.0
    home_tol_m: float = 0.2
    rtl_climb_speed_m_s: float = 3.0
    rtl_descend_alt_m: float = 30.0
    rtl_descend_speed_m_s: float = 1.5
    rtl_land_delay_s: float = 0.0
    land_alt1_m: float = 10.0
    land_alt2_m: float = 5.0
    target_xy_speed_m_s: float = 2.0
    target_up_speed_m_s: float = 1.0
    target_down_speed_m_s: float = 0.7
    target_accel_m_s2: float = 2.0
    target_lead_m: float = 0.5

    def __post_init__(self) -> None:
        for name in ("takeoff_alt_m", "climb_speed_m_s", "land_speed_m_s", "land_lead_m", "land_ramp_s",
                     "vertical_accel_m_s2", "rtl_return_alt_m", "rtl_min_dist_m", "rtl_cone_deg",
                     "nav_acc_rad_m", "rtl_speed_m_s", "home_tol_m", "land_jerk_m_s3", "rtl_descend_alt_m",
                     "rtl_climb_speed_m_s",
                     "rtl_descend_speed_m_s", "target_xy_speed_m_s", "target_up_speed_m_s",
                     "target_down_speed_m_s", "target_accel_m_s2", "target_lead_m"):
            require_positive(name, getattr(self, name))
        d = self.rtl_land_delay_s
        if not (isinstance(d, (int, float)) and not isinstance(d, bool) and math.isfinite(d)):
            raise ValueError(f"rtl_land_delay_s must be a finite number (s, < 0 = never land), got {d!r}")
        for name in ("land_alt1_m", "land_alt2_m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be a finite altitude >= 0 (m), got {v!r}")
        for name in ("max_tilt_rad", "tilt_floor_rad"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 < v < math.pi / 2):
                raise ValueError(f"{name} must be in (0, pi/2) rad, got {v!r}")
        for name in ("xy_gains", "z_gains"):
            if not isinstance(getattr(self, name), PidGains):
                raise ValueError(f"{name} must be PidGains, got {type(getattr(self, name)).__name__}")


def ardupilot_return_altitude(dist_m: float, h_m: float, rtl_alt_m: float, climb_min_m: float = 0.0,
                              cone_slope: float = 3.0) -> float:
    """ArduCopter's RTL return altitude (mode_rtl.cpp compute_return_target, home as target), m
    above home: at least RTL_ALT (never under RTL_ALT_MIN 2 m) and the current altitude plus
    RTL_CLIMB_MIN; a cone slope >= RTL_MIN_CONE_SLOPE (0.5) lowers it near home to
    max(dist * slope, h + RTL_ABS_MIN_CLIMB 2.5 m), but never under the current altitude.
    dist_m: horizontal distance to home (m), h_m: altitude (m)."""
    target = max(h_m + max(0.0, climb_min_m), max(rtl_alt_m, 2.0))
    if cone_slope >= 0.5:
        target = max(h_m, min(target, max(dist_m * cone_slope, h_m + 2.5)))
    return target


def _given(v: float) -> bool:
    return v - v == 0.0  # finite (NaN = not given; inf is refused by PositionTarget)


@dataclass(frozen=True, slots=True)
class PositionTarget:
    """An external setpoint in the local NED frame (home at 0, 0, 0; SI): position (m), velocity
    (m/s), acceleration (m/s^2, without gravity: 0 hovers), yaw (rad) and yaw rate (rad/s). NaN =
    not given (as PX4's trajectory_setpoint); inf is refused. x and y come in pairs (both given
    or neither), and each axis (x/y, z) needs one of position, velocity or acceleration (PX4
    PositionControl::_inputValid): ValueError otherwise."""

    x_m: float = _NAN
    y_m: float = _NAN
    z_m: float = _NAN
    vx_m_s: float = _NAN
    vy_m_s: float = _NAN
    vz_m_s: float = _NAN
    ax_m_s2: float = _NAN
    ay_m_s2: float = _NAN
    az_m_s2: float = _NAN
    yaw_rad: float = _NAN
    yaw_rate_rad_s: float = _NAN

    def __post_init__(self) -> None:
        for name in self.__slots__:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isinf(v):
                raise ValueError(f"{name} must be a finite number or NaN (not given), got {v!r}")
        for a, b in (("x_m", "y_m"), ("vx_m_s", "vy_m_s"), ("ax_m_s2", "ay_m_s2")):
            if _given(getattr(self, a)) != _given(getattr(self, b)):
                raise ValueError(f"{a} and {b} must be given together")
        if not (_given(self.x_m) or _given(self.vx_m_s) or _given(self.ax_m_s2)):
            raise ValueError("x/y need a position, velocity or acceleration")
        if not (_given(self.z_m) or _given(self.vz_m_s) or _given(self.az_m_s2)):
            raise ValueError("z needs a position, velocity or acceleration")

    def wants_up(self, h_m: float) -> bool:
        """Whether this target asks a landed vehicle at altitude ``h_m`` (m, up) to take off
        (PX4 mc_pos_control, offboard: position above, velocity up or acceleration up)."""
        return ((_given(self.z_m) and -self.z_m > h_m + TAKEOFF_WANT_MARGIN_M)
                or (_given(self.vz_m_s) and self.vz_m_s < 0.0) or (_given(self.az_m_s2) and self.az_m_s2 < 0.0))


class AutopilotOutput:
    """One period's command: ``idle`` (rotors at idle) or an attitude target (rad) + thrust (0..1)."""

    __slots__ = ("idle", "roll_rad", "pitch_rad", "yaw_rad", "thrust_norm")

    def __init__(self) -> None:
        self.idle = True
        self.roll_rad = 0.0
        self.pitch_rad = 0.0
        self.yaw_rad = 0.0
        self.thrust_norm = 0.0

    def apply(self, vehicle) -> None:
        """Send this command to a SimVehicle."""
        if self.idle:
            vehicle.set_motors_idle()
        else:
            vehicle.set_attitude_target(self.roll_rad, self.pitch_rad, self.yaw_rad, self.thrust_norm, None)


class Autopilot:
    """TAKEOFF / HOLD / LAND position controller. ``update`` once per control period."""

    __slots__ = (
        "config", "gravity", "max_thrust_n", "out", "_px", "_py", "_pz", "_mode", "_active",
        "_x_ref", "_y_ref", "_h_ref", "_yaw_ref", "_vh_ref", "_ramp", "_from_takeoff",
        "_cos_floor", "_rtl_phase", "_rtl_alt", "_ah_ref", "_a_up", "_prev_vh", "_rtl_t",
        "return_altitude_rule", "targets_take_off", "_target", "_tgt", "_vx_ref", "_vy_ref", "_ff", "_xy_speed",
        "_direct", "_takeoff_alt", "_hold_target", "_hold_fresh", "rtl_destination", "_rtl_dest",
    )

    def __init__(self, max_thrust_n: float, gravity_m_s2: float = 9.81,
                 config: AutopilotConfig | None = None) -> None:
        require_positive("max_thrust_n", max_thrust_n)
        require_positive("gravity_m_s2", gravity_m_s2)
        self.config = config if config is not None else AutopilotConfig()
        if not isinstance(self.config, AutopilotConfig):
            raise ValueError(f"config must be an AutopilotConfig, got {type(self.config).__name__}")
        self.gravity = float(gravity_m_s2)
        self.max_thrust_n = float(max_thrust_n)
        self.out = AutopilotOutput()
        self._px = PidAxis(self.config.xy_gains)
        self._py = PidAxis(self.config.xy_gains)
        self._pz = PidAxis(self.config.z_gains)
        self._cos_floor = math.cos(self.config.tilt_floor_rad)
        # (x_m, y_m, h_m) -> return altitude (m above home); None = PX4's (return_altitude)
        self.return_altitude_rule: Callable[[float, float, float], float] | None = None
        # (x_m, y_m) -> the (x, y) RTL returns to (NED m; None = home, 0/0): the nearest rally
        # point or home (PX4 RTL_TYPE 0, ArduCopter with rally points)
        self.rtl_destination: Callable[[float, float], tuple[float, float]] | None = None
        self._rtl_dest = (0.0, 0.0)
        # whether a landed vehicle takes off for an external target that asks to (PX4 yes;
        # ArduPilot GUIDED no: it needs MAV_CMD_NAV_TAKEOFF)
        self.targets_take_off = True
        self._target: PositionTarget | None = None
        # HOLD's go-to target (PX4 DO_REPOSITION) and whether it was set for the coming capture
        self._hold_target: PositionTarget | None = None
        self._hold_fresh = False
        self.reset()

    def reset(self) -> None:
        self._px.reset()
        self._py.reset()
        self._pz.reset()
        self._mode: FlightMode | None = None
        self._active = False
        self._x_ref = self._y_ref = self._h_ref = self._yaw_ref = self._vh_ref = 0.0
        self._ramp = 1.0
        self._from_takeoff = False
        self._rtl_phase = "climb"
        self._rtl_alt = 0.0
        self._rtl_t = 0.0  # time hovered above home before landing (s)
        self._ah_ref = 0.0  # LAND's reference vertical acceleration (m/s^2, up)
        self._a_up = 0.0  # measured vertical acceleration, low-passed (m/s^2, up)
        self._prev_vh: float | None = None
        # external targets: the target's position, extrapolated with its velocity between
        # messages (x, y, h), the horizontal velocity reference, the acceleration feed-forward
        # (x, y, h up), the reference's speed towards a horizontal position target, and which
        # channels (x/y, h) fly the target's acceleration directly
        self._tgt = [0.0, 0.0, 0.0]
        self._vx_ref = self._vy_ref = 0.0
        self._ff = [0.0, 0.0, 0.0]
        self._xy_speed = 0.0
        self._direct = [False, False]
        self._takeoff_alt: float | None = None  # this take-off's altitude (m above home); None = config
        self.out.idle = True
        self.out.thrust_norm = 0.0

    def set_config(self, config: AutopilotConfig) -> None:
        """New speeds/altitudes at once (a parameter change); gains changes reset the PIDs."""
        if not isinstance(config, AutopilotConfig):
            raise ValueError(f"config must be an AutopilotConfig, got {type(config).__name__}")
        old = self.config
        self.config = config
        if config.xy_gains != old.xy_gains:
            self._px = PidAxis(config.xy_gains)
            self._py = PidAxis(config.xy_gains)
        if config.z_gains != old.z_gains:
            self._pz = PidAxis(config.z_gains)
        self._cos_floor = math.cos(config.tilt_floor_rad)

    @property
    def rtl_phase(self) -> str:
        """RTL's phase: "climb", "return", "descend", "delay" or "land" (the last RTL flown)."""
        return self._rtl_phase

    @property
    def reference(self) -> tuple[float, float, float, float]:
        """Current (x_m, y_m, h_m, yaw_rad) reference (NED x/y, h up)."""
        return self._x_ref, self._y_ref, self._h_ref, self._yaw_ref

    @property
    def target(self) -> PositionTarget | None:
        """The external target flown in OFFBOARD (None: none, OFFBOARD idles)."""
        return self._target

    @property
    def velocity_reference(self) -> tuple[float, float, float]:
        """Current (vx, vy, vz) velocity reference (m/s, NED)."""
        return self._vx_ref, self._vy_ref, -self._vh_ref

    @property
    def feed_forward(self) -> tuple[float, float, float]:
        """The acceleration feed-forward (north, east, up; m/s^2) of the target flown (else 0)."""
        return self._ff[0], self._ff[1], self._ff[2]

    @property
    def direct_axes(self) -> tuple[bool, bool]:
        """Whether x/y and h fly the target's acceleration alone (no position/velocity loop)."""
        return self._direct[0], self._direct[1]

    @property
    def target_active(self) -> bool:
        """Whether the last update flew the external target (not idle on the ground)."""
        return self._active and self._mode is FlightMode.OFFBOARD

    def set_target(self, target: PositionTarget | None) -> None:
        """The external target flown in OFFBOARD from now on (None: idle in OFFBOARD). A new
        target restarts its extrapolation from the given position."""
        if target is not None and not isinstance(target, PositionTarget):
            raise ValueError(f"target must be a PositionTarget or None, got {type(target).__name__}")
        self._target = target
        if target is not None:
            tg = self._tgt
            if _given(target.x_m):
                tg[0], tg[1] = target.x_m, target.y_m
            if _given(target.z_m):
                tg[2] = -target.z_m

    def recapture(self) -> None:
        """Start the next update afresh from the vehicle's state (a mission handing the HOLD it
        flew to a user's HOLD, which holds where it starts)."""
        self._active = False

    def set_hold_target(self, target: PositionTarget | None) -> None:
        """A position HOLD flies to and holds (PX4's DO_REPOSITION), from now on while in HOLD;
        the next entry into HOLD by any other way forgets it (HOLD holds where it starts)."""
        if target is not None and not (isinstance(target, PositionTarget) and _given(target.x_m)
                                       and _given(target.z_m)):
            raise ValueError("a hold target needs a position (x, y, z)")
        self._hold_target = target
        self._hold_fresh = target is not None
        if target is not None:
            self._tgt[0], self._tgt[1], self._tgt[2] = target.x_m, target.y_m, -target.z_m

    @property
    def takeoff_altitude_m(self) -> float:
        """The altitude TAKEOFF climbs to (m above home): this take-off's, else MIS_TAKEOFF_ALT."""
        return self._takeoff_alt if self._takeoff_alt is not None else self.config.takeoff_alt_m

    def set_takeoff_altitude(self, alt_m: float | None) -> None:
        """This take-off's altitude (m above home, > 0; None = the configured takeoff_alt_m)."""
        if alt_m is not None:
            require_positive("alt_m", alt_m)
        self._takeoff_alt = None if alt_m is None else float(alt_m)

    def _capture(self, mode: FlightMode, est: StateEstimate) -> None:
        prev = self._mode if self._active else None
        self._px.reset()
        self._py.reset()
        self._pz.reset()
        self._ramp = 1.0
        h = -est.z_m
        if mode is FlightMode.HOLD and prev is FlightMode.TAKEOFF:
            # Keep the take-off column and altitude (the switch happens just below the top).
            self._h_ref = self.takeoff_altitude_m
        else:
            self._x_ref, self._y_ref, self._yaw_ref = est.x_m, est.y_m, est.yaw_rad
            self._h_ref = h
        self._vh_ref = 0.0
        self._ah_ref = 0.0
        self._vx_ref = self._vy_ref = self._xy_speed = 0.0
        self._ff[0] = self._ff[1] = self._ff[2] = 0.0
        self._direct[0] = self._direct[1] = False
        if mode is FlightMode.OFFBOARD:
            # a target flown from here: start from the vehicle's motion, not from rest
            self._vx_ref, self._vy_ref, self._vh_ref = est.vx_m_s, est.vy_m_s, -est.vz_m_s
        if mode is FlightMode.LAND:
            # FlightTaskAuto: the trajectory starts from the vehicle's velocity and acceleration
            self._vh_ref = -est.vz_m_s
            self._ah_ref = self._a_up
        self._mode = mode
        self._active = True
        if mode is FlightMode.RTL:
            self._rtl_phase = "climb"
            self._rtl_t = 0.0
            dest = self.rtl_destination(est.x_m, est.y_m) if self.rtl_destination is not None else (0.0, 0.0)
            self._rtl_dest = dest if math.isfinite(dest[0]) and math.isfinite(dest[1]) else (0.0, 0.0)
            rule = self.return_altitude_rule or self.return_altitude
            alt = rule(est.x_m - self._rtl_dest[0], est.y_m - self._rtl_dest[1], h)  # the cone around the destination
            self._rtl_alt = alt if math.isfinite(alt) and alt >= h else h  # never descends to return

    def return_altitude(self, x_m: float, y_m: float, h_m: float) -> float:
        """PX4's RTL return altitude above home (m) from (x, y) (m, NED, home at 0, 0) at altitude
        h_m (m): constrained to [h_m, RTL_RETURN_ALT] (RTL never descends to return)."""
        c = self.config
        d = math.hypot(x_m, y_m)
        top = c.rtl_return_alt_m
        if d <= c.nav_acc_rad_m:
            alt = 2.0 * d
        else:
            alt = top
            if d <= c.rtl_min_dist_m:
                alt = min(d / math.tan(math.radians(min(max(c.rtl_cone_deg, 1.0), 89.0))), alt)
            alt = max(alt, 2.0 * c.nav_acc_rad_m)
        return min(max(alt, h_m), max(top, h_m))

    def land_speed(self, h_m: float) -> float:
        """LAND's descent speed (m/s) at altitude ``h_m`` above home (PX4
        FlightTaskAuto::_getLandSpeed: math::gradual(h, MPC_LAND_ALT2, MPC_LAND_ALT1,
        MPC_LAND_SPEED, MPC_Z_V_AUTO_DN), ALT1 raised to ALT2 if set lower)."""
        c = self.config
        lo = c.land_alt2_m
        hi = max(c.land_alt1_m, lo)
        slow, fast = c.land_speed_m_s, c.rtl_descend_speed_m_s
        if not math.isfinite(h_m) or h_m <= lo:
            return slow
        if h_m >= hi:
            return fast
        return slow + (fast - slow) * (h_m - lo) / (hi - lo)

    def _advance_reference(self, mode: FlightMode, est: StateEstimate, dt: float, ground_contact: bool) -> None:
        """Move the mode's references one period: TAKEOFF's climb, RTL's climb / return / descent,
        LAND's jerk-limited descent (and the thrust ramp-down after ground contact), HOLD holds."""
        c = self.config
        h = -est.z_m
        dv = c.vertical_accel_m_s2 * dt
        if mode is FlightMode.TAKEOFF:
            target = self.takeoff_altitude_m
            # Climb speed ramps up, and down again over the last stretch (v^2 = 2 a d).
            to_go = target - self._h_ref
            v_max = min(c.climb_speed_m_s, math.sqrt(2.0 * c.vertical_accel_m_s2 * to_go)) if to_go > 0 else 0.0
            vr = min(self._vh_ref + dv, v_max)
            self._vh_ref = vr
            self._h_ref = min(target, self._h_ref + vr * dt)
        elif mode is FlightMode.RTL and self._rtl_phase != "land":
            if self._rtl_phase == "descend":
                # down to RTL_DESCEND_ALT at the auto descent speed (ramped), then the delay
                to_go = self._h_ref - c.rtl_descend_alt_m
                v_max = min(c.rtl_descend_speed_m_s, math.sqrt(2.0 * c.vertical_accel_m_s2 * to_go)) \
                    if to_go > 0 else 0.0
                self._vh_ref = max(self._vh_ref - dv, -v_max)
                self._h_ref = max(c.rtl_descend_alt_m, self._h_ref + self._vh_ref * dt)
                if self._h_ref <= c.rtl_descend_alt_m + 1e-6:
                    self._rtl_phase = "delay"
            elif self._rtl_phase == "delay":
                self._vh_ref = 0.0
                self._rtl_t += dt
                if c.rtl_land_delay_s >= 0.0 and self._rtl_t >= c.rtl_land_delay_s - 1e-9:
                    self._rtl_phase = "land"
            elif self._rtl_phase == "climb":
                to_go = self._rtl_alt - self._h_ref
                v_max = min(c.rtl_climb_speed_m_s, math.sqrt(2.0 * c.vertical_accel_m_s2 * to_go)) \
                    if to_go > 0 else 0.0
                self._vh_ref = min(self._vh_ref + dv, v_max)
                self._h_ref = min(self._rtl_alt, self._h_ref + self._vh_ref * dt)
                if self._h_ref >= self._rtl_alt - 1e-6 and h >= self._rtl_alt - 0.1:
                    self._rtl_phase = "return"
            else:
                # the return leg: towards the destination at rtl_speed_m_s, accelerating and
                # braking at target_accel_m_s2 (v^2 = 2 a d), the reference's velocity flown too
                self._vh_ref = 0.0
                px, py = self._rtl_dest
                ex, ey = px - self._x_ref, py - self._y_ref
                d = math.hypot(ex, ey)
                acc = c.target_accel_m_s2
                s = min(self._xy_speed + acc * dt, c.rtl_speed_m_s, math.sqrt(2.0 * acc * d))
                step = min(s * dt, d)
                if d > 0.0 and step < d:
                    self._xy_speed = step / dt
                    self._x_ref += ex / d * step
                    self._y_ref += ey / d * step
                    self._vx_ref, self._vy_ref = ex / d * self._xy_speed, ey / d * self._xy_speed
                else:
                    self._x_ref, self._y_ref = px, py
                    self._vx_ref = self._vy_ref = self._xy_speed = 0.0
                    if math.hypot(est.x_m - px, est.y_m - py) < c.home_tol_m:
                        self._rtl_phase = "descend" if self._h_ref > c.rtl_descend_alt_m else "delay"
        elif mode is FlightMode.LAND or mode is FlightMode.RTL:
            # jerk-limited towards the descent at land_speed: decelerate at vertical_accel_m_s2
            # while above it, from whatever acceleration the trajectory started with
            speed = self.land_speed(h)
            a_want = -c.vertical_accel_m_s2 if self._vh_ref > -speed else 0.0
            dj = c.land_jerk_m_s3 * dt
            a = self._ah_ref
            a = a - dj if a_want < a - dj else (a + dj if a_want > a + dj else a_want)
            self._ah_ref = a
            vr = max(self._vh_ref + a * dt, -speed)
            self._vh_ref = vr
            self._h_ref = max(self._h_ref + vr * dt, h - c.land_lead_m)
            if ground_contact:
                self._ramp = max(0.0, self._ramp - dt / c.land_ramp_s)
        else:
            self._vh_ref = 0.0

    def _advance_target(self, t: PositionTarget, est: StateEstimate, dt: float) -> None:
        """Move the references one period towards the target ``t`` (module docstring)."""
        c, tg, ff = self.config, self._tgt, self._ff
        acc = c.target_accel_m_s2
        v0x, v0y, v0h = self._vx_ref, self._vy_ref, self._vh_ref
        dv = acc * dt
        # ---- horizontal: position, else velocity, else acceleration
        vtx = t.vx_m_s if _given(t.vx_m_s) else 0.0
        vty = t.vy_m_s if _given(t.vy_m_s) else 0.0
        ff[0], ff[1] = (t.ax_m_s2, t.ay_m_s2) if _given(t.ax_m_s2) else (0.0, 0.0)
        self._direct[0] = False
        if _given(t.x_m):
            tg[0] += vtx * dt  # the target moves with its own velocity between messages
            tg[1] += vty * dt
            ex, ey = tg[0] - self._x_ref, tg[1] - self._y_ref
            d = math.hypot(ex, ey)
            s = min(self._xy_speed + dv, c.target_xy_speed_m_s, math.sqrt(2.0 * acc * d))
            step = min(s * dt, d)
            self._xy_speed = step / dt
            ux, uy = (ex / d, ey / d) if d > 0.0 else (0.0, 0.0)
            self._x_ref += ux * step + vtx * dt
            self._y_ref += uy * step + vty * dt
            self._vx_ref = ux * self._xy_speed + vtx
            self._vy_ref = uy * self._xy_speed + vty
        elif _given(t.vx_m_s):
            ex, ey = vtx - self._vx_ref, vty - self._vy_ref
            d = math.hypot(ex, ey)
            k = 1.0 if d <= dv else dv / d
            self._vx_ref += k * ex
            self._vy_ref += k * ey
            lead = c.target_lead_m
            self._x_ref = min(max(self._x_ref + self._vx_ref * dt, est.x_m - lead), est.x_m + lead)
            self._y_ref = min(max(self._y_ref + self._vy_ref * dt, est.y_m - lead), est.y_m + lead)
        else:  # acceleration only: no position / velocity feedback; references follow the vehicle
            self._direct[0] = True
            self._x_ref, self._y_ref, self._vx_ref, self._vy_ref = est.x_m, est.y_m, est.vx_m_s, est.vy_m_s
        # ---- vertical (h up)
        vth = -t.vz_m_s if _given(t.vz_m_s) else 0.0
        ff[2] = -t.az_m_s2 if _given(t.az_m_s2) else 0.0
        self._direct[1] = False
        h = -est.z_m
        if _given(t.z_m):
            tg[2] += vth * dt
            e = tg[2] - self._h_ref
            vc = self._vh_ref - vth  # the reference's own closing speed (signed, up)
            v_max = c.target_up_speed_m_s if e > 0.0 else c.target_down_speed_m_s
            want = math.copysign(min(v_max, math.sqrt(2.0 * acc * abs(e))), e)
            vc = min(vc + dv, want) if want > vc else max(vc - dv, want)
            step = vc * dt
            if step * e > 0.0 and abs(step) >= abs(e):  # arrives this period
                step, vc = e, e / dt
            self._h_ref += step + vth * dt
            self._vh_ref = vc + vth
        elif _given(t.vz_m_s):
            vr = self._vh_ref
            self._vh_ref = min(vr + dv, vth) if vth > vr else max(vr - dv, vth)
            lead = c.target_lead_m
            self._h_ref = min(max(self._h_ref + self._vh_ref * dt, h - lead), h + lead)
        else:
            self._direct[1] = True
            self._h_ref, self._vh_ref = h, -est.vz_m_s
        # the reference's own acceleration rides along as feed-forward, so the vehicle does not
        # lag the reference while it speeds up and overshoot the speed limit catching up
        lim = 2.0 * acc
        if not self._direct[0]:
            ff[0] += min(max((self._vx_ref - v0x) / dt, -lim), lim)
            ff[1] += min(max((self._vy_ref - v0y) / dt, -lim), lim)
        if not self._direct[1]:
            ff[2] += min(max((self._vh_ref - v0h) / dt, -lim), lim)
        # ---- yaw: the angle, else the rate integrated, else held
        if _given(t.yaw_rad):
            self._yaw_ref = t.yaw_rad
        elif _given(t.yaw_rate_rad_s):
            y = self._yaw_ref + t.yaw_rate_rad_s * dt
            self._yaw_ref = math.atan2(math.sin(y), math.cos(y)) if abs(y) > math.pi else y

    def update(self, mode: FlightMode, est: StateEstimate, dt: float, *, armed: bool, landed: bool,
               ground_contact: bool, mass_kg: float, accel_up_m_s2: float | None = None) -> AutopilotOutput:
        """One period: the command for ``mode`` from the measured state ``est``.

        armed/landed/ground_contact come from the commander; mass_kg is the hover-thrust mass
        estimate (kg); accel_up_m_s2 the vehicle's vertical acceleration as its estimator has it
        (m/s^2, up; None: differentiated from est's climb rate). OFFBOARD (not flown here)
        returns idle and forgets the capture. A non-finite estimate holds the previous command
        (never applies NaN).
        """
        out = self.out
        vh_meas = -est.vz_m_s
        # measured vertical acceleration, 25 ms low-pass, in every mode (LAND starts from it). An
        # autopilot's estimator has it from the accelerometer: differentiating a noisy climb rate
        # (0.03 m/s per sample) gave ~3 m/s^2 of noise, and LANDs that climbed 0.2-0.9 m at random
        if accel_up_m_s2 is not None and math.isfinite(accel_up_m_s2):
            self._a_up += dt / (dt + 0.025) * (accel_up_m_s2 - self._a_up)
        elif math.isfinite(vh_meas) and self._prev_vh is not None:
            self._a_up += dt / (dt + 0.025) * ((vh_meas - self._prev_vh) / dt - self._a_up)
        if math.isfinite(vh_meas):
            self._prev_vh = vh_meas
        target = self._target if mode is FlightMode.OFFBOARD else (
            self._hold_target if mode is FlightMode.HOLD else None)
        if (not armed or (mode is FlightMode.OFFBOARD and target is None)
                or (landed and mode in (FlightMode.HOLD, FlightMode.LAND, FlightMode.RTL))
                or (landed and target is not None  # on the ground: idle until the target asks up
                    and not (self.targets_take_off and target.wants_up(-est.z_m)))):
            self._active = False
            out.idle = True
            out.thrust_norm = 0.0
            return out
        if not est.is_finite():
            return out
        if not self._active or mode is not self._mode:
            if mode is FlightMode.HOLD and target is not None and not self._hold_fresh:
                self._hold_target = target = None  # a HOLD entered since: holds where it starts
            self._hold_fresh = False
            self._capture(mode, est)
        c = self.config
        h = -est.z_m
        vh = -est.vz_m_s
        g = self.gravity
        if target is None:
            self._advance_reference(mode, est, dt, ground_contact)
            v_up = self._pz.update(h - self._h_ref, vh - self._vh_ref, 0.0, dt, -g, math.inf)
            # the reference moves (has a velocity) only on RTL's return leg
            vxr, vyr = (self._vx_ref, self._vy_ref) if mode is FlightMode.RTL else (0.0, 0.0)
            ax = self._px.update(est.x_m - self._x_ref, est.vx_m_s - vxr, 0.0, dt)
            ay = self._py.update(est.y_m - self._y_ref, est.vy_m_s - vyr, 0.0, dt)
        else:
            self._advance_target(target, est, dt)
            ff = self._ff
            if self._direct[1]:
                v_up = ff[2] if ff[2] > -g else -g
            else:
                v_up = self._pz.update(h - self._h_ref, vh - self._vh_ref, ff[2], dt, -g, math.inf)
            if self._direct[0]:
                ax, ay = ff[0], ff[1]  # tilt_from_acceleration limits them to the tilt budget
            else:
                ax = self._px.update(est.x_m - self._x_ref, est.vx_m_s - self._vx_ref, ff[0], dt)
                ay = self._py.update(est.y_m - self._y_ref, est.vy_m_s - self._vy_ref, ff[1], dt)
        roll, pitch, _ = tilt_from_acceleration(ax, ay, v_up, est.yaw_rad, g, c.max_tilt_rad)
        tilt = math.cos(est.roll_rad) * math.cos(est.pitch_rad)
        if tilt < self._cos_floor:
            tilt = self._cos_floor
        thrust = mass_kg * (g + v_up) / tilt / self.max_thrust_n * self._ramp
        out.idle = False
        out.roll_rad = roll
        out.pitch_rad = pitch
        out.yaw_rad = self._yaw_ref
        out.thrust_norm = 0.0 if thrust < 0.0 else (1.0 if thrust > 1.0 else thrust)
        return out

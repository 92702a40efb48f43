"""How the emulated autopilot turns an attitude setpoint's yaw (q) and body yaw rate into the yaw-rate
reference of its rate loop: one small model per autopilot, run in the onboard loop (500 Hz).

The first round's emulator tracked ``body_yaw_rate`` and ignored q's yaw, which neither PX4 nor
ArduPilot does: a controller that relied on it limit-cycled by +-60 deg on both SITLs (issue 16).
Each model here follows its autopilot's source (cited per class); angles rad, rates rad/s, FRD
body yaw rate ~ world yaw rate (the models work on the heading, as the autopilots do in level
flight; the tilt coupling of the full quaternion laws is below 1 % at the tilts flown here).

``update(yaw_sp, yaw_rate_ff, yaw, dt) -> yaw-rate reference``; ``yaw_rate_ff`` is None when the
setpoint's yaw-rate bit is set (no feed-forward). ``reset(yaw)`` on arming, mode changes and
while on the ground. ``new_setpoint(yaw_sp)`` when a new SET_ATTITUDE_TARGET arrives (ArduPilot
restarts its desired attitude from it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controllers.jit import kernel
from controllers.model import require_nonnegative, require_positive

__all__ = ["BodyRateYaw", "Px4YawParams", "Px4Yaw", "ArduPilotYawParams", "ArduPilotYaw", "sqrt_controller"]


def _wrap(a: float) -> float:
    if a > math.pi or a <= -math.pi:
        return math.atan2(math.sin(a), math.cos(a))
    return a


def _clamp(v: float, lim: float) -> float:
    return -lim if v < -lim else (lim if v > lim else v)


class BodyRateYaw:
    """The bundled emulator's own convention: the body yaw rate is tracked as the reference, q's yaw
    only when no rate is given (then ``kp_rad_s * wrap(yaw_sp - yaw)``, clamped)."""

    __slots__ = ("kp", "max_rate")

    def __init__(self, kp_per_s: float = 4.0, max_rate_rad_s: float = 3.0) -> None:
        require_positive("kp_per_s", kp_per_s)
        require_positive("max_rate_rad_s", max_rate_rad_s)
        self.kp = float(kp_per_s)
        self.max_rate = float(max_rate_rad_s)

    def reset(self, yaw: float) -> None:
        pass

    def new_setpoint(self, yaw_sp: float) -> None:
        pass

    def update(self, yaw_sp: float, yaw_rate_ff: float | None, yaw: float, dt: float) -> float:
        if yaw_rate_ff is not None:
            return yaw_rate_ff
        return body_rate_yaw(self.kp, self.max_rate, yaw_sp, yaw)


@kernel("float64(float64, float64, float64, float64)")
def body_rate_yaw(kp, max_rate, yaw_sp, yaw):
    """BodyRateYaw's rate reference without a feed-forward: kp * wrap(yaw_sp - yaw), clamped
    to +-max_rate (compiled: the vehicle's compiled step calls it too)."""
    e = yaw_sp - yaw
    if e > math.pi or e <= -math.pi:
        e = math.atan2(math.sin(e), math.cos(e))
    r = kp * e
    return -max_rate if r < -max_rate else (max_rate if r > max_rate else r)


@dataclass(frozen=True, slots=True)
class Px4YawParams:
    """PX4 mc_att_control defaults (mc_att_control_params.c, PX4 main 2026-03).

    yaw_p [MC_YAW_P] (1/s), yaw_weight [MC_YAW_WEIGHT] (0..1), yawrate_max_rad_s [MC_YAWRATE_MAX,
    200 deg/s]."""

    yaw_p: float = 2.8
    yaw_weight: float = 0.4
    yawrate_max_rad_s: float = math.radians(200.0)

    def __post_init__(self) -> None:
        require_positive("yaw_p", self.yaw_p)
        require_positive("yawrate_max_rad_s", self.yawrate_max_rad_s)
        if not (isinstance(self.yaw_weight, (int, float)) and 0.0 < self.yaw_weight <= 1.0):
            raise ValueError(f"yaw_weight must be in (0, 1], got {self.yaw_weight!r}")


class Px4Yaw:
    """PX4's AttitudeControl::update, yaw part (src/modules/mc_att_control/AttitudeControl):
    the delta-yaw angle e = wrap(yaw_sp - yaw) is scaled by the yaw weight w, turned into the
    quaternion error 2 sin(w e / 2), multiplied by MC_YAW_P / w (setProportionalGain compensates the
    weight), plus the yaw-rate feed-forward (``yaw_sp_move_rate`` = body_yaw_rate when its
    type_mask bit is clear), then limited to +-MC_YAWRATE_MAX. PX4 tracks q's yaw: the rate is
    only a feed-forward."""

    __slots__ = ("params", "_gain", "_w", "_max")

    def __init__(self, params: Px4YawParams | None = None) -> None:
        self.params = params or Px4YawParams()
        self._w = self.params.yaw_weight
        self._gain = self.params.yaw_p / self._w
        self._max = self.params.yawrate_max_rad_s

    def reset(self, yaw: float) -> None:
        pass

    def new_setpoint(self, yaw_sp: float) -> None:
        pass

    def update(self, yaw_sp: float, yaw_rate_ff: float | None, yaw: float, dt: float) -> float:
        e = _wrap(yaw_sp - yaw)
        r = self._gain * 2.0 * math.sin(0.5 * self._w * e)
        if yaw_rate_ff is not None:
            r += yaw_rate_ff
        return _clamp(r, self._max)


def sqrt_controller(error: float, p: float, second_ord_lim: float, dt: float) -> float:
    """ArduPilot's sqrt_controller (libraries/AP_Math/control.cpp): a rate that brings ``error`` to
    zero with deceleration ``second_ord_lim``, linear (gain p) near zero, never overshooting in dt."""
    if second_ord_lim <= 0.0:
        rate = error * p
    else:
        linear = second_ord_lim / (p * p)
        if error > linear:
            rate = math.sqrt(2.0 * second_ord_lim * (error - 0.5 * linear))
        elif error < -linear:
            rate = -math.sqrt(2.0 * second_ord_lim * (-error - 0.5 * linear))
        else:
            rate = error * p
    if dt > 0.0:
        lim = abs(error) / dt
        rate = _clamp(rate, lim)
    return rate


@dataclass(frozen=True, slots=True)
class ArduPilotYawParams:
    """ArduCopter 4.7 defaults (AC_AttitudeControl_Multi).

    input_tc [ATC_INPUT_TC] (s), accel_max_rad_s2 [ATC_ACCEL_Y_MAX, 27000 cdeg/s^2],
    ang_yaw_p [ATC_ANG_YAW_P] (1/s), rate_max_rad_s [ATC_RATE_Y_MAX; 0 there means the 200 deg/s
    limit the MAVLink input gets in GUIDED]."""

    input_tc: float = 0.15
    accel_max_rad_s2: float = math.radians(270.0)
    ang_yaw_p: float = 4.5
    rate_max_rad_s: float = math.radians(200.0)

    def __post_init__(self) -> None:
        require_positive("input_tc", self.input_tc)
        require_nonnegative("accel_max_rad_s2", self.accel_max_rad_s2)
        require_positive("ang_yaw_p", self.ang_yaw_p)
        require_positive("rate_max_rad_s", self.rate_max_rad_s)


class ArduPilotYaw:
    """ArduPilot's input_quaternion + attitude_controller_run_quat, yaw part (AC_AttitudeControl.cpp):

    * the desired yaw is the setpoint's, advanced every loop by the feed-forward rate (ArduPilot
      rotates ``attitude_desired_quat`` in place by ``ang_vel * dt``);
    * the target yaw rate moves towards ff + sqrt_controller(desired - target, 1/ATC_INPUT_TC,
      ATC_ACCEL_Y_MAX), limited to +-rate max and in its change to ATC_ACCEL_Y_MAX * dt
      (input_shaping_angle); the target yaw integrates it;
    * the rate reference is ATC_ANG_YAW_P * (target - yaw) + target rate, limited.
    """

    __slots__ = ("params", "_desired", "_target", "_target_rate", "_p", "_tc_inv", "_amax", "_rmax")

    def __init__(self, params: ArduPilotYawParams | None = None) -> None:
        self.params = params or ArduPilotYawParams()
        p = self.params
        self._p = p.ang_yaw_p
        self._tc_inv = 1.0 / max(p.input_tc, 0.01)
        self._amax = p.accel_max_rad_s2
        self._rmax = p.rate_max_rad_s
        self.reset(0.0)

    def reset(self, yaw: float) -> None:
        self._desired = yaw
        self._target = yaw
        self._target_rate = 0.0

    def new_setpoint(self, yaw_sp: float) -> None:
        self._desired = yaw_sp

    def update(self, yaw_sp: float, yaw_rate_ff: float | None, yaw: float, dt: float) -> float:
        ff = _clamp(yaw_rate_ff, self._rmax) if yaw_rate_ff is not None else 0.0
        err = _wrap(self._desired - self._target)
        want = _clamp(ff + sqrt_controller(err, self._tc_inv, self._amax, dt), self._rmax)
        step = self._amax * dt
        tr = self._target_rate
        tr = tr - step if want < tr - step else (tr + step if want > tr + step else want)
        self._target_rate = tr
        self._target = _wrap(self._target + tr * dt)
        self._desired = _wrap(self._desired + ff * dt)
        return _clamp(self._p * _wrap(self._target - yaw) + tr, self._rmax)

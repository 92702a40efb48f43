"""The session's offboard part: attitude-thrust and torque setpoints, checked before encoding (the
200 Hz path: scalar math, no allocation beyond the message). :meth:`Offboard.send` takes an
:class:`AttitudeTarget` or :class:`TorqueTarget` and applies the session profile's yaw carriage
itself (PX4 and the emulator: type_mask 3 with body_yaw_rate; ArduPilot: type_mask 0 with the rates
(0, 0, r) as feed-forward), so a caller never picks a type_mask."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

from link.profiles import AutopilotProfile, UnsupportedSetup, YawCarriage
from link.transport import mavlink
from link.wire.frames import euler_to_quaternion

if TYPE_CHECKING:
    from link.session.vehicle import VehicleSession

log = logging.getLogger("link.session")

__all__ = ["Offboard", "AttitudeTarget", "TorqueTarget"]


@dataclass(frozen=True, slots=True)
class AttitudeTarget:
    """An attitude-thrust setpoint: ZYX Euler angles (rad; ``yaw_rad`` is what q carries, e.g. the
    integrated yaw-rate command), collective thrust normalised 0..1, and the body yaw-rate command
    (rad/s, FRD, positive clockwise seen from above)."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust_norm: float
    yaw_rate_rad_s: float = 0.0


@dataclass(frozen=True, slots=True)
class TorqueTarget:
    """A torque setpoint (SET_ACTUATOR_CONTROL_TARGET group 0): roll, pitch, yaw torques normalised
    -1..1 and thrust 0..1."""

    roll_norm: float
    pitch_norm: float
    yaw_norm: float
    thrust_norm: float


class Offboard:
    """Setpoints to the vehicle. ``sent_setpoints`` counts frames written, ``refused_setpoints`` the
    ones refused before encoding (NaN/Inf or out of range)."""

    def __init__(self, session: "VehicleSession") -> None:
        self._s = session
        self._ep = session.endpoint
        self._telemetry = session.telemetry
        self.refused_setpoints = 0
        self.sent_setpoints = 0
        self.use_profile(session.profile)

    def use_profile(self, profile: AutopilotProfile) -> None:
        """Fly ``profile``'s conventions from now on (yaw carriage, whether torque setpoints fly)."""
        self._carriage = profile.yaw_carriage
        self._torque_ok = profile.torque_setpoints
        self._profile_title = profile.title

    def send(self, target: AttitudeTarget | TorqueTarget) -> bool:
        """Send one setpoint the way the session's profile wants it; True when the frame was written.
        Refused values return False (``refused_setpoints`` += 1); a TorqueTarget raises
        UnsupportedSetup where the profile does not fly torque setpoints."""
        if target.__class__ is AttitudeTarget:
            if self._carriage is YawCarriage.BODY_YAW_RATE:
                return self.send_attitude_target(target.roll_rad, target.pitch_rad, target.yaw_rad,
                                                 target.thrust_norm, target.yaw_rate_rad_s)
            carriage = self._carriage
            return self.send_attitude_target(target.roll_rad, target.pitch_rad, target.yaw_rad, target.thrust_norm,
                                             type_mask=carriage.type_mask,
                                             body_rates=carriage.body_rates(target.yaw_rate_rad_s))
        if target.__class__ is TorqueTarget:
            return self.send_actuator_controls(target.roll_norm, target.pitch_norm, target.yaw_norm,
                                               target.thrust_norm)
        raise TypeError(f"send takes an AttitudeTarget or a TorqueTarget, got {target!r}")

    def _refuse(self, what: str, values: tuple) -> bool:
        self.refused_setpoints += 1
        n = self.refused_setpoints
        self._s._flag(f"refused {what} setpoint {values!r}", time.monotonic())
        if n <= 10 or n % 1000 == 0:
            log.warning("refused %s setpoint %r (NaN/Inf or out of range; %d refused)", what, values, n)
        return False

    def send_attitude_target(self, roll: float, pitch: float, yaw: float, thrust_norm: float,
                             body_yaw_rate: float | None = None, *, time_boot_ms: int | None = None,
                             type_mask: int | None = None,
                             body_rates: tuple[float, float, float] | None = None) -> bool:
        """SET_ATTITUDE_TARGET: q from ZYX Euler (rad), collective thrust 0..1, optional body rates (rad/s, FRD).

        Rates: ``body_yaw_rate`` alone gives (0, 0, r) with type_mask 3 (roll/pitch rates ignored: the
        bundled emulator tracks r); ``body_rates`` = (p, q, r) sends all three with type_mask 0 (ArduPilot:
        q's attitude with the rates as feed-forward, all three or none); neither: type_mask 7, yaw
        tracked from q. ``type_mask`` (0..255) overrides the default mask (ValueError if out of range,
        or if both rate arguments are given). NaN/Inf or thrust outside [0, 1] is refused before encoding
        (returns False, ``refused_setpoints`` += 1). ``time_boot_ms`` defaults to that of the latest state
        sample, the one this setpoint answers, so the vehicle can drop a reordered, older setpoint.
        Returns True when the frame was written.
        """
        m = math
        if body_rates is not None:
            if body_yaw_rate is not None:
                raise ValueError("give body_yaw_rate or body_rates, not both")
            rr, pr, yr = body_rates
            if not (m.isfinite(roll) and m.isfinite(pitch) and m.isfinite(yaw) and 0.0 <= thrust_norm <= 1.0
                    and m.isfinite(rr) and m.isfinite(pr) and m.isfinite(yr)):
                return self._refuse("attitude", (roll, pitch, yaw, thrust_norm, body_rates))
            mask = 0
        elif not (m.isfinite(roll) and m.isfinite(pitch) and m.isfinite(yaw) and 0.0 <= thrust_norm <= 1.0
                  and (body_yaw_rate is None or m.isfinite(body_yaw_rate))):
            return self._refuse("attitude", (roll, pitch, yaw, thrust_norm, body_yaw_rate))
        elif body_yaw_rate is None:
            mask, rr, pr, yr = 7, 0.0, 0.0, 0.0
        else:
            mask, rr, pr, yr = 3, 0.0, 0.0, body_yaw_rate
        if type_mask is not None:
            if type_mask.__class__ is not int or not 0 <= type_mask <= 255:
                raise ValueError(f"type_mask must be an integer 0..255, got {type_mask!r}")
            mask = type_mask
        target = self._s._target
        if target is None or self._s._closed:
            return False
        q = euler_to_quaternion(roll, pitch, yaw)
        if time_boot_ms is None:
            latest = self._telemetry.latest_sample
            time_boot_ms = latest.time_boot_ms if latest is not None else 0
        msg = mavlink.MAVLink_set_attitude_target_message(
            time_boot_ms, target, self._s._target_comp, mask, q, rr, pr, yr, thrust_norm)
        if self._ep.send(msg):
            self.sent_setpoints += 1
            return True
        return False

    def send_actuator_controls(self, tau_roll: float, tau_pitch: float, tau_yaw: float, thrust: float, *,
                               time_usec: int | None = None) -> bool:
        """SET_ACTUATOR_CONTROL_TARGET group 0: controls[0..3] = roll, pitch, yaw torque (-1..1), thrust (0..1).

        Non-finite or out-of-range values are refused before encoding (False, ``refused_setpoints`` += 1).
        UnsupportedSetup if the profile does not fly torque setpoints (ArduCopter ignores this message:
        every setpoint would be lost and the vehicle left on its GUIDED timeout).
        """
        if not self._torque_ok:
            raise UnsupportedSetup(f"{self._profile_title} does not fly SET_ACTUATOR_CONTROL_TARGET "
                                   f"(torque setpoints): use attitude setpoints")
        if not (-1.0 <= tau_roll <= 1.0 and -1.0 <= tau_pitch <= 1.0 and -1.0 <= tau_yaw <= 1.0
                and 0.0 <= thrust <= 1.0):
            return self._refuse("actuator", (tau_roll, tau_pitch, tau_yaw, thrust))
        target = self._s._target
        if target is None or self._s._closed:
            return False
        if time_usec is None:  # stamped with the answered sample's time, as send_attitude_target
            latest = self._telemetry.latest_sample
            time_usec = latest.time_boot_ms * 1000 if latest is not None else 0
        msg = mavlink.MAVLink_set_actuator_control_target_message(
            time_usec, 0, target, self._s._target_comp,
            [tau_roll, tau_pitch, tau_yaw, thrust, 0.0, 0.0, 0.0, 0.0])
        if self._ep.send(msg):
            self.sent_setpoints += 1
            return True
        return False

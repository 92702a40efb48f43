"""ArduPilot's answer to MAV_CMD_PREFLIGHT_CALIBRATION (GCS_MAVLINK::handle_command_preflight_calibration,
libraries/GCS_MAVLink/GCS_Common.cpp; AP_InertialSensor::calibrate_trim), where it is small.

ArduPilot calibrates synchronously and answers when done, with no "[cal]" progress texts (so
MAVSDK's calibration plugin, which waits for PX4's texts, never sees an end against ArduPilot):

- armed: "Disarm to allow calibration" (NOTICE), FAILED.
- param1 = 1, gyro: ACCEPTED (ArduPilot averages the gyros while the main loop waits; the emulated
  gyro has no bias and the emulator keeps no INS_GYROFFS_* parameters, so nothing is written).
- param3 = 1, baro: "Updating barometer calibration", "Barometer calibration complete", ACCEPTED.
- param5 = 2, level trim: within 5 s of the previous one TEMPORARILY_REJECTED; else the trim from
  the accelerometer's reading ("Trim OK: roll=.. pitch=.. yaw=..", deg; over 10 deg "trim over
  maximum of 10 degrees", FAILED). AHRS_TRIM_X/Y are not in the emulator's table: not written.
- param5 = 76 or param2 = 76 (force-save an existing calibration): ACCEPTED.
- param2 = 1 (compass): UNSUPPORTED, as ArduPilot (its compass calibration is MAV_CMD_DO_START_MAG_CAL).
- param5 = 1 (the 3D accelerometer calibration: ArduPilot ACCEPTS and then asks for each side over
  MAV_CMD_ACCELCAL_VEHICLE_POS) and param5 = 4 (simple accel cal) are not emulated: UNSUPPORTED,
  with a STATUSTEXT saying so. Everything else UNSUPPORTED, as ArduPilot.
"""

from __future__ import annotations

import math
from typing import Callable

from sim_vehicle.personality.common import CommandResult, Severity

__all__ = ["ArduPilotCalibration"]

_TRIM_LIMIT_DEG = 10.0  # HAL_INS_TRIM_LIMIT_DEG
_RECAL_S = 5.0  # calibrate_trim / simple_accel_cal refuse within 5 s of the last accel calibration


def _int(v: float) -> int:
    return int(v) if math.isfinite(v) else 0


class ArduPilotCalibration:
    """The command's answers; ``last_trim_t_s`` is the sim time of the last level trim (s)."""

    __slots__ = ("last_trim_t_s",)

    def __init__(self) -> None:
        self.last_trim_t_s = -math.inf

    def command(self, t_s: float, p: tuple, armed: bool, accel_body_m_s2: tuple[float, float, float],
                say: Callable[[Severity, str], None]) -> CommandResult:
        """MAV_CMD_PREFLIGHT_CALIBRATION with params ``p`` at sim time ``t_s``; ``accel_body_m_s2``
        the accelerometer's specific force now (body FRD, m/s^2); ``say`` raises a STATUSTEXT."""
        if armed:
            say(Severity.NOTICE, "Disarm to allow calibration")
            return CommandResult.FAILED
        if p[0] == 1.0:
            return CommandResult.ACCEPTED
        if p[2] == 1.0:
            say(Severity.INFO, "Updating barometer calibration")
            say(Severity.INFO, "Barometer calibration complete")
            return CommandResult.ACCEPTED
        x = _int(p[4])
        if x == 2:
            return self._trim(t_s, accel_body_m_s2, say)
        if x in (1, 4):
            say(Severity.WARNING, "fxt sim: this accelerometer calibration is not emulated")
            return CommandResult.UNSUPPORTED
        if x == 76 or p[1] == 76.0:
            return CommandResult.ACCEPTED
        return CommandResult.UNSUPPORTED

    def _trim(self, t_s: float, a: tuple[float, float, float],
              say: Callable[[Severity, str], None]) -> CommandResult:
        if t_s - self.last_trim_t_s < _RECAL_S:
            return CommandResult.TEMPORARILY_REJECTED
        self.last_trim_t_s = t_s
        ax, ay, az = a
        pitch = math.atan2(ax, math.hypot(ay, az))
        roll = math.atan2(-ay, -az)
        if max(abs(roll), abs(pitch)) > math.radians(_TRIM_LIMIT_DEG):
            say(Severity.INFO, "trim over maximum of 10 degrees")
            return CommandResult.FAILED
        say(Severity.INFO, f"Trim OK: roll={math.degrees(roll):.2f} pitch={math.degrees(pitch):.2f} yaw=0.00")
        return CommandResult.ACCEPTED

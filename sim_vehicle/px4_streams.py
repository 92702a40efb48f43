"""PX4's telemetry streams per link, for the PX4 personality's strict streams (SimServerConfig.strict_streams).

Default rates: PX4's mavlink module (src/modules/mavlink/mavlink_main.cpp,
``configure_streams_to_default``): the offboard/API link runs the ONBOARD mode (SITL starts it
with ``-m onboard``), the GCS link the NORMAL mode. Rates of the streams the emulator sends (Hz).

Scheduling (MavlinkStream::update): the mavlink loop wakes every ``loop_s`` (on SITL with SIH
the lockstep scheduler rounds its 2.5 ms sleep up to the 4 ms simulation step); a stream of
interval I is sent at a wake-up when dt = t - last_sent > I - 0.3 * main_loop_delay (2.5 ms at
SITL's data rate), and last_sent then advances by I when dt < 1.5 I, else to t. So a 200 Hz
request (5 ms) arrives every 8 ms (125 Hz; SITL measured 124.4 Hz) and 30 Hz stays 30 Hz on
average. The emulator runs this schedule on PX4's virtual loop grid and sends a stream at the
first control period at or after its virtual send time.
"""

from __future__ import annotations

import math

from link.transport import mavlink

__all__ = ["PX4_ONBOARD_RATES_HZ", "PX4_NORMAL_RATES_HZ", "Px4StreamSchedule", "PX4_LOOP_S", "PX4_MAIN_LOOP_DELAY_S"]

_M = mavlink
PX4_ONBOARD_RATES_HZ = {
    _M.MAVLINK_MSG_ID_ATTITUDE: 100.0,
    _M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    _M.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
    _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    _M.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    _M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    _M.MAVLINK_MSG_ID_GPS_RAW_INT: 10.0,  # "unlimited": every fix, at the emulator's GPS rate
    _M.MAVLINK_MSG_ID_VFR_HUD: 10.0,
    _M.MAVLINK_MSG_ID_ALTITUDE: 10.0,
    _M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    _M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 10.0,
    _M.MAVLINK_MSG_ID_HIGHRES_IMU: 50.0,
    _M.MAVLINK_MSG_ID_ORBIT_EXECUTION_STATUS: 5.0,  # (sent only while an orbit is flown)
}
PX4_NORMAL_RATES_HZ = {  # (no HIGHRES_IMU: NORMAL mode does not stream it)
    _M.MAVLINK_MSG_ID_ATTITUDE: 15.0,
    _M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0,
    _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    _M.MAVLINK_MSG_ID_ATTITUDE_TARGET: 2.0,
    _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    _M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    _M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    _M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    _M.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    _M.MAVLINK_MSG_ID_ALTITUDE: 1.0,
    _M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    _M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 1.0,
    _M.MAVLINK_MSG_ID_ORBIT_EXECUTION_STATUS: 2.0,
}
PX4_LOOP_S = 0.004  # the mavlink loop's wake-up period on SITL SIH (s)
PX4_MAIN_LOOP_DELAY_S = 0.0025  # MAIN_LOOP_DELAY * 1000 / datarate at SITL's 4 MB/s, clamped (s)


class Px4StreamSchedule:
    """One stream on one link: ``due(t_s)`` once per control period says whether PX4 would have
    sent it since the previous period. ``interval_s`` None = off."""

    __slots__ = ("interval_s", "_last", "_next_loop", "_pending")

    def __init__(self, rate_hz: float) -> None:
        self.interval_s: float | None = None
        self.set_rate(rate_hz)

    def set_rate(self, rate_hz: float) -> None:
        """A new rate (Hz; <= 0 = off); the stream restarts (sent at the next wake-up)."""
        self.interval_s = 1.0 / rate_hz if rate_hz > 0 and math.isfinite(rate_hz) else None
        self._last: float | None = None
        self._next_loop: float | None = None
        self._pending = False

    def due(self, t_s: float) -> bool:
        iv = self.interval_s
        if iv is None:
            return False
        if self._next_loop is None:
            self._next_loop = math.floor(t_s / PX4_LOOP_S) * PX4_LOOP_S
        thr = iv - 0.3 * PX4_MAIN_LOOP_DELAY_S
        v = self._next_loop
        while v <= t_s + 1e-9:
            last = self._last
            if last is None:
                self._last = v
                self._pending = True
            else:
                dt = v - last
                if dt > thr:
                    self._last = last + iv if dt < 1.5 * iv else v
                    self._pending = True
            v += PX4_LOOP_S
        self._next_loop = v
        if self._pending:
            self._pending = False
            return True
        return False

"""The emulator's command protocol (COMMAND_LONG / COMMAND_INT with their COMMAND_ACK, SET_MODE,
SET_MESSAGE_INTERVAL, REQUEST_MESSAGE, REQUEST_DATA_STREAM), as a part of :class:`SimServer`: the
personality decides what a command does, this part decodes, answers and keeps the streams' rates."""

from __future__ import annotations

import math
from typing import Any, Callable

from link.transport import mavlink
from sim_vehicle.personality.common import FORCE_MAGIC, CommandResult, Severity, as_int
from sim_vehicle.px4_streams import Px4StreamSchedule
from sim_vehicle.server_config import DEFAULT_STREAM_RATES_HZ

_ID_HB = mavlink.MAVLINK_MSG_ID_HEARTBEAT  # 0
_ID_VERSION = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION  # 148
_ID_POS_TGT = mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED  # 85
_ID_ORBIT = mavlink.MAVLINK_MSG_ID_ORBIT_EXECUTION_STATUS  # 360
CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_DO_REPOSITION = 192
CMD_DO_ORBIT = 34
CMD_DO_FLIGHTTERMINATION = 185
CMD_PREFLIGHT_CALIBRATION = 241
CMD_PREFLIGHT_REBOOT_SHUTDOWN = 246
CMD_COMPONENT_ARM_DISARM = 400
CMD_GET_HOME_POSITION = 410
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
# Commands whose accepted result changes armed state or mode: a HEARTBEAT follows the ACK at once.
_STATE_COMMANDS = frozenset({CMD_COMPONENT_ARM_DISARM, CMD_DO_SET_MODE, CMD_NAV_TAKEOFF, CMD_NAV_LAND,
                             CMD_NAV_RETURN_TO_LAUNCH, CMD_DO_REPOSITION, CMD_DO_ORBIT,
                             CMD_DO_FLIGHTTERMINATION})


class CommandProtocol:
    """Mixed into SimServer (uses its links, personality, config and stream tables)."""

    # commands
    def _on_command_long(self, link: Any, m) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self._command(link, m, m.command, params)

    def _on_command_int(self, link: Any, m) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        params = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
        self._command(link, m, m.command, params)

    def _command(self, link: Any, m, command: int, p: tuple) -> None:
        """Execute, ACK to the sender on its link, then any reply message and a HEARTBEAT showing
        the new state."""
        self.counters["commands"] += 1
        mode_before = self.commander.mode
        if command in (CMD_DO_REPOSITION, CMD_DO_ORBIT):  # COMMAND_INT (lat/lon x 1e7, its frame) or _LONG
            frame = getattr(m, "frame", None)  # COMMAND_LONG has none
            act = self.personality.reposition_command if command == CMD_DO_REPOSITION else self.personality.orbit_command
            result, reply = act(self.vehicle.t_s, p, frame), None
        else:
            result, reply = self._execute(link, command, p)
        if self.commander.mode is not mode_before:
            self.personality.mode_changed()
        self.personality.sync_armed()  # arming/disarming acts at once, not a period later
        link.ep.send(mavlink.MAVLink_command_ack_message(command, int(result), 0, 0,
                                                         m.get_srcSystem(), m.get_srcComponent()))
        msg = reply() if reply is not None else None  # None: nothing to send now (an idle target)
        if msg is not None:
            link.ep.send(msg)  # ACK first, then the message
        if command in _STATE_COMMANDS and result == CommandResult.ACCEPTED:
            self._send_heartbeat()  # the new armed state/mode in the first heartbeat after the ACK
        self._flush_events()

    def _execute(self, link: Any, command: int, p: tuple) -> tuple[CommandResult, Callable[[], Any] | None]:
        """(MAV_RESULT, builder of the message to send after the ACK or None) of one command."""
        c, v, t = self.commander, self.vehicle, self.vehicle.t_s
        persona = self.personality
        if command == CMD_COMPONENT_ARM_DISARM:
            arm = p[0]
            if arm != 1.0 and arm != 0.0:
                return CommandResult.DENIED, None
            return c.request_arm(t, arm == 1.0, force=p[1] == FORCE_MAGIC, payload_kg=v.payload_kg,
                                 max_payload_kg=self.config.vehicle.max_payload_kg).result, None
        if command == CMD_DO_SET_MODE:
            return persona.set_mode_command(p, t), None
        if command == CMD_NAV_TAKEOFF:
            return persona.takeoff_command(t, p), None
        if command == CMD_NAV_LAND:
            return c.request_land(t).result, None
        if command == CMD_NAV_RETURN_TO_LAUNCH:
            return persona.rtl_command(t), None
        if command == CMD_DO_FLIGHTTERMINATION:
            return self._terminate(p[0]), None
        if command == CMD_SET_MESSAGE_INTERVAL:
            return self._set_message_interval(link, p[0], p[1]), None
        if command == CMD_REQUEST_MESSAGE:
            mid = as_int(p[0])
            build = self._one_shot(mid) if mid is not None else None
            return (CommandResult.DENIED, None) if build is None else (CommandResult.ACCEPTED, build)
        if command == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            if p[0] == 1.0:
                return CommandResult.ACCEPTED, self._autopilot_version
            return CommandResult.DENIED, None
        if command == CMD_GET_HOME_POSITION:
            if not persona.home_available():
                return CommandResult.FAILED, None
            return CommandResult.ACCEPTED, self._home_position
        if command == CMD_PREFLIGHT_CALIBRATION:
            return persona.calibration_command(t, p), None
        if command == CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            return (CommandResult.DENIED if c.armed else CommandResult.UNSUPPORTED), None
        return CommandResult.UNSUPPORTED, None

    def _terminate(self, param1: float) -> CommandResult:
        """MAV_CMD_DO_FLIGHTTERMINATION: param1 > 0.5 stops the motors at once, in the air too."""
        if param1 > 0.5:
            c = self.commander
            if c.armed:
                c.request_arm(self.vehicle.t_s, False, force=True)
                self._event(Severity.CRITICAL, "Flight termination: motors stopped")
            return CommandResult.ACCEPTED
        return CommandResult.ACCEPTED if math.isfinite(param1) else CommandResult.DENIED

    def _one_shot(self, mid: int) -> Callable[[], object] | None:
        if mid in self.personality.hidden_streams():
            return None
        if mid == _ID_VERSION:
            return self._autopilot_version
        if mid == _ID_HB:
            return self.personality.heartbeat
        if mid == _ID_POS_TGT and self.personality.position_target_local(0) is None:
            return None  # the position controller flies nothing now: no target to report
        if mid == _ID_ORBIT and self.personality.orbit_execution_status(0.0) is None:
            return None  # no orbit flown: nothing to report
        if mid in DEFAULT_STREAM_RATES_HZ:
            return lambda: self._build(mid, int(round(self.vehicle.t_s * 1000.0)) & 0xFFFFFFFF, self._est)
        return None

    def _set_message_interval(self, link: Any, mid_f: float, interval_us: float) -> CommandResult:
        mid = as_int(mid_f)
        if mid is None or mid not in DEFAULT_STREAM_RATES_HZ or not math.isfinite(interval_us):
            return CommandResult.DENIED
        if link.px4 is not None:
            if interval_us == 0:
                hz = self._px4_default_rates(link.name).get(mid, 0.0)
            elif interval_us == -1:
                hz = 0.0
            elif interval_us > 0:
                hz = 1e6 / interval_us
            else:
                return CommandResult.DENIED
            link.px4.setdefault(mid, Px4StreamSchedule(0.0)).set_rate(hz)
            return CommandResult.ACCEPTED
        if interval_us == 0:
            link.every[mid] = self._periods(self._link_rates(link.name).get(mid, 0.0))
        elif interval_us == -1:
            link.every[mid] = 0
        elif interval_us > 0:
            link.every[mid] = max(1, round(interval_us * 1e-6 * self.config.sim.control_rate_hz))
        else:
            return CommandResult.DENIED
        return CommandResult.ACCEPTED

    def _on_set_mode(self, link: Any, m) -> None:
        """Legacy SET_MODE (some GCS mode commands): custom_mode carries the PX4 mode (ArduPilot:
        the mode number)."""
        if m.target_system not in (0, self.config.system_id):
            return
        self.personality.set_mode_message(m.base_mode, m.custom_mode, self.vehicle.t_s)
        self._send_heartbeat()
        self._flush_events()

    def _on_request_data_stream(self, link: Any, m) -> None:
        """Legacy REQUEST_DATA_STREAM (MAVProxy, DroneKit; ArduPilot only): start/stop a group of
        streams at req_message_rate Hz on this link."""
        if not self._for_us(m.target_system, m.target_component):
            return
        mids = self.personality.data_stream_ids(m.req_stream_id)
        if not mids:
            return
        every = self._periods(float(m.req_message_rate)) if m.start_stop and m.req_message_rate > 0 else 0
        for mid in mids:
            link.every[mid] = every

    # parameters

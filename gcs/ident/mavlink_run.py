"""Fly the identification script (gcs/ident/script.py) against a MAVLink autopilot and record it.

An independent client on plain pymavlink (not fxt's own session), so what it records is the
autopilot's behaviour, not ours. Real time, blocking, one thread: a measurement tool, run by hand
(``fxt ident --connect udpin:0.0.0.0:14540 --autopilot px4 --out px4.csv``).

Sequence: wait for HEARTBEAT; ask for ATTITUDE, LOCAL_POSITION_NED at 200 Hz (SET_MESSAGE_INTERVAL);
PX4: stream idle setpoints 1.5 s, arm, OFFBOARD; ArduPilot: GUID_OPTIONS bit 3 (thrust is thrust),
GUIDED, arm (retried while the EKF settles). A take-off climb under the script's PD to 1.5 m, then
the script's phases at 100 Hz, then LAND (recorded 8 s: the hand-over), then wait for the disarm.
CSV rows: t_s (monotonic from the script's t = 0), the vehicle's time_boot_ms, message kind and
fields; commands are logged as kind "cmd".
"""

from __future__ import annotations

import csv
import sys
import time

from pymavlink import mavutil

from controllers.types import StateEstimate
from gcs.ident.script import HOVER_H_M, SCRIPT_END_S, IdentScript, fill_from_telemetry
from link.wire.frames import euler_to_quaternion

PX4_OFFBOARD = (6, 0)
PX4_LAND = (4, 6)
AP_GUIDED = 4
AP_LAND = 9
RATE_HZ = 100.0


class Recorder:
    def __init__(self, path: str) -> None:
        self._f = open(path, "w", newline="")
        self._w = csv.writer(self._f)
        self._w.writerow(["t_s", "boot_ms", "kind", "a", "b", "c", "d", "e", "f", "g"])
        self.t0 = time.monotonic()

    def row(self, kind: str, boot_ms, *vals) -> None:
        vals = list(vals) + [""] * (7 - len(vals))
        self._w.writerow([f"{time.monotonic() - self.t0:.4f}", boot_ms, kind, *vals])

    def close(self) -> None:
        self._f.close()


class Link:
    def __init__(self, url: str, rec: Recorder) -> None:
        self.m = mavutil.mavlink_connection(url, source_system=250, source_component=191, autoreconnect=True)
        self.rec = rec
        self.st = StateEstimate()
        self.mode = None
        self.armed = False
        self.landed = None
        self.have_pos = False
        self.have_att = False
        self.texts: list[str] = []

    def pump(self, timeout: float = 0.0) -> None:
        """Handle messages for ``timeout`` s (at least what is already buffered)."""
        end = time.monotonic() + timeout
        while True:
            remaining = end - time.monotonic()
            msg = self.m.recv_match(blocking=True, timeout=remaining) if remaining > 0 else self.m.recv_match(blocking=False)
            if msg is None:
                return
            self._on(msg)

    def _on(self, msg) -> None:
        t = msg.get_type()
        st = self.st
        if t == "ATTITUDE":
            fill_from_telemetry(st, msg)
            self.have_att = True
            self.rec.row("att", msg.time_boot_ms, msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed)
        elif t == "LOCAL_POSITION_NED":
            fill_from_telemetry(st, msg)
            self.have_pos = True
            self.rec.row("pos", msg.time_boot_ms, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
        elif t == "HEARTBEAT" and msg.get_srcComponent() == 1:
            self.armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if msg.custom_mode != self.mode:
                self.rec.row("mode", "", msg.custom_mode, int(self.armed))
            self.mode = msg.custom_mode
        elif t == "EXTENDED_SYS_STATE":
            self.landed = msg.landed_state
        elif t == "ATTITUDE_TARGET":
            self.rec.row("att_target", msg.time_boot_ms, msg.thrust, msg.body_yaw_rate, *msg.q[:4])
        elif t == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(errors="replace")
            self.texts.append(text)
            self.rec.row("text", "", text.replace(",", ";"))
            print("vehicle:", text, file=sys.stderr)

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.m.mav.command_long_send(self.m.target_system, self.m.target_component, cmd, 0, *p)

    def interval(self, msg_id: int, hz: float) -> None:
        self.command(mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)

    def attitude(self, roll: float, pitch: float, yaw: float, rate: float | None, thrust: float, ap: bool) -> None:
        q = list(euler_to_quaternion(roll, pitch, yaw))
        if ap:
            mask, rates = 0, (0.0, 0.0, rate if rate is not None else 0.0)
        elif rate is None:
            mask, rates = 7, (0.0, 0.0, 0.0)
        else:
            mask, rates = 3, (0.0, 0.0, rate)
        boot = int((time.monotonic() - self.rec.t0) * 1000) & 0xFFFFFFFF
        self.m.mav.set_attitude_target_send(boot, self.m.target_system, self.m.target_component, mask, q, *rates, thrust)
        self.rec.row("cmd", "", roll, pitch, yaw, "" if rate is None else rate, thrust)


def _set_mode(link: Link, ap: bool, mode) -> None:
    if ap:
        link.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, mode)
    else:
        link.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, mode[0], mode[1])


def _px4_mode(main: int, sub: int) -> int:
    return (main << 16) | (sub << 24)


def _connect(link: Link, ap: bool, hover: float | None) -> float:
    """Wait for the vehicle, ask for the streams, read the hover thrust; returns it."""
    print("waiting for a heartbeat...", file=sys.stderr)
    link.m.wait_heartbeat(timeout=60)
    for mid in (30, 32):  # ATTITUDE, LOCAL_POSITION_NED
        link.interval(mid, 200.0)
    link.interval(245, 10.0)  # EXTENDED_SYS_STATE
    link.interval(83, 50.0)  # ATTITUDE_TARGET
    if hover is None:
        name = b"MOT_THST_HOVER" if ap else b"MPC_THR_HOVER"
        link.m.mav.param_request_read_send(link.m.target_system, link.m.target_component, name, -1)
        msg = link.m.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
        hover = float(msg.param_value) if msg is not None else (0.39 if ap else 0.5)
    print(f"hover thrust {hover:.3f}", file=sys.stderr)
    if ap:
        link.m.mav.param_set_send(link.m.target_system, link.m.target_component, b"GUID_OPTIONS", 8.0,
                                  mavutil.mavlink.MAV_PARAM_TYPE_INT32)
        time.sleep(0.5)
    t_wait = time.monotonic() + 120
    while not (link.have_att and link.have_pos) and time.monotonic() < t_wait:
        link.pump(0.2)
        link.interval(32, 200.0)
    return hover


def _take_control(link: Link, ap: bool, yaw0: float) -> bool:
    """ArduPilot: GUIDED, then arm (retried while its EKF settles). PX4: stream 1.5 s, arm, OFFBOARD."""
    if ap:
        _set_mode(link, True, AP_GUIDED)
        deadline = time.monotonic() + 120
        while not link.armed and time.monotonic() < deadline:
            link.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            link.pump(2.0)
    else:
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            link.attitude(0.0, 0.0, yaw0, None, 0.0, False)
            link.pump(0.01)
        link.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        for _ in range(50):
            link.attitude(0.0, 0.0, yaw0, None, 0.0, False)
            link.pump(0.01)
        _set_mode(link, False, PX4_OFFBOARD)
    if not link.armed:
        link.pump(1.0)
    return link.armed


def _climb(link: Link, script: IdentScript, ap: bool, yaw0: float, h_ground: float) -> None:
    """Climb under the script's PD, the reference ramping from the ground to HOVER_H_M in 4 s."""
    dt = 1.0 / RATE_HZ
    t_start = next_t = time.monotonic()
    while time.monotonic() - t_start < 7.0:
        script.h0 = h_ground + min(HOVER_H_M, HOVER_H_M * (time.monotonic() - t_start) / 4.0)
        cmd = script.command(0.0, link.st)
        link.attitude(cmd.roll_rad, cmd.pitch_rad, yaw0, None, cmd.thrust_norm, ap)
        next_t += dt
        link.pump(max(0.0, next_t - time.monotonic()))
    script.h0 = h_ground + HOVER_H_M


def _fly_script(link: Link, script: IdentScript, ap: bool) -> None:
    """The script's phases at RATE_HZ, from the script's t = 0 (the recorder's time base)."""
    rec = link.rec
    rec.t0 = next_t = time.monotonic()
    rec.row("event", "", "script start", script.h0 - HOVER_H_M)
    dt = 1.0 / RATE_HZ
    while time.monotonic() - rec.t0 < SCRIPT_END_S:
        cmd = script.command(time.monotonic() - rec.t0, link.st)
        if cmd.send:
            link.attitude(cmd.roll_rad, cmd.pitch_rad, cmd.yaw_rad, cmd.yaw_rate_rad_s, cmd.thrust_norm, ap)
        next_t += dt
        link.pump(max(0.0, next_t - time.monotonic()))


def _hold_then_land(link: Link, script: IdentScript, ap: bool) -> None:
    """Retake control after the loss (PX4 may be in a failsafe mode now), hover 4 s, LAND, wait for
    the disarm (recorded: the hand-over)."""
    def hold() -> None:
        cmd = script.command(SCRIPT_END_S, link.st)
        link.attitude(cmd.roll_rad, cmd.pitch_rad, cmd.yaw_rad, None, cmd.thrust_norm, ap)
        link.pump(0.01)

    if not ap:
        for _ in range(150):
            hold()
        _set_mode(link, False, PX4_OFFBOARD)
    t_hold = time.monotonic() + 4.0
    while time.monotonic() < t_hold:
        hold()
    link.rec.row("event", "", "land")
    _set_mode(link, ap, AP_LAND if ap else PX4_LAND)
    t_end = time.monotonic() + 40
    while link.armed and time.monotonic() < t_end:
        link.pump(0.5)


def run(url: str, autopilot: str, out: str, hover: float | None) -> int:
    """The whole identification flight (module docstring); 0 when it ended disarmed."""
    ap = autopilot == "ardupilot"
    rec = Recorder(out)
    link = Link(url, rec)
    hover = _connect(link, ap, hover)
    if not (link.have_att and link.have_pos):
        print("no ATTITUDE/LOCAL_POSITION_NED", file=sys.stderr)
        return 1
    x0, y0, yaw0 = link.st.x_m, link.st.y_m, link.st.yaw_rad
    h_ground = -link.st.z_m
    if not _take_control(link, ap, yaw0):
        print("arming failed", file=sys.stderr)
        return 1
    rec.row("event", "", "armed")
    script = IdentScript(hover, x0, y0, yaw0, h_ground + HOVER_H_M)
    _climb(link, script, ap, yaw0, h_ground)
    _fly_script(link, script, ap)
    _hold_then_land(link, script, ap)
    rec.row("event", "", "disarmed" if not link.armed else "still armed")
    rec.close()
    print("done", "(disarmed)" if not link.armed else "(STILL ARMED)", file=sys.stderr)
    return 0 if not link.armed else 1

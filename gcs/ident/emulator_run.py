"""Fly the identification script (gcs/ident/script.py) on the bundled emulator, in process.

The same IdentScript and the same sequence as ``mavlink_run`` (take control, climb under the
script's PD, the script's phases at 100 Hz, retake control, LAND, wait for the disarm), against a
:class:`~sim_vehicle.mavlink_server.SimServer` with its personality's onboard models: every
setpoint, command and parameter write is a real MAVLink message object handed to the server's
handlers, and the recording is built from the telemetry the server streams (its stream rates and
SET_MESSAGE_INTERVAL quantisation included), only without sockets and on the simulated clock
(deterministic, faster than real time). The result is the ``Recording`` that ``analysis.figures``
reads, so the emulator's figures compare with the SITL fixtures' (tests/test_sitl_fixtures.py).

Times in s from the script's t = 0 (sim time from time_boot_ms); angles rad; h up.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from controllers.types import StateEstimate
from gcs.ident.analysis import Recording
from gcs.ident.script import HOVER_H_M, SCRIPT_END_S, IdentScript, fill_from_telemetry
from link.transport import mavlink
from link.wire.frames import euler_to_quaternion
from sim_vehicle.mavlink_server import SimServer, SimServerConfig, _Link
from sim_vehicle.params import VehicleParams

__all__ = ["run_emulator", "ident_config"]

RATE_HZ = 100.0  # the runner's setpoint rate, as mavlink_run
_PX4_OFFBOARD = (6.0, 0.0)
_PX4_LAND = (4.0, 6.0)
_AP_GUIDED = 4.0
_AP_LAND = 9.0


def ident_config(personality: str = "px4", vehicle: str = "px4-sih", **overrides) -> SimServerConfig:
    """The emulator as the SITL was run: the autopilot's strict attitude and streams, the SITL's
    vehicle preset, PX4's offboard-loss action without RC (COM_OBL_RC_ACT 0), PX4's mode after a
    disarm and a short ArduPilot EKF start."""
    cfg = SimServerConfig(mavlink_url="udpout:127.0.0.1:9", personality=personality,
                          vehicle=VehicleParams.preset(vehicle), strict_attitude=True, strict_streams=True,
                          arming_delay_s=1.0, offboard_loss_action=0,
                          px4_mode_after_disarm=True)
    return replace(cfg, **overrides)


class _CaptureEndpoint:
    """Stands in for the server's MavEndpoint: keeps what it sends (no sockets)."""

    stats = None

    class url:  # noqa: N801 - the attribute the server reads
        scheme = "udpout"

    def __init__(self) -> None:
        self.sent: list = []

    def send(self, msg) -> bool:
        self.sent.append(msg)
        return True


class _Runner:
    """The client side: one MAVLink encoder (sysid 250, compid 191 as mavlink_run), the latest
    state from the streamed telemetry, and the recording."""

    def __init__(self, server: SimServer, ardupilot: bool) -> None:
        self.server = server
        self.ap = ardupilot
        self.ep = _CaptureEndpoint()
        self.link = _Link("mavlink", self.ep, server._default_every(), server._px4_schedules("mavlink"))
        server.links = [self.link]
        self.mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=191)
        self.st = StateEstimate()
        self.t0_s = 0.0
        self.recording = False
        self.att: list[tuple[float, float, float, float]] = []
        self.pos: list[tuple[float, float]] = []
        self.modes: list[tuple[float, int]] = []
        self.mode: int | None = None
        self.armed = False
        self.have_att = self.have_pos = False

    # ---- to the vehicle -------------------------------------------------------------------
    def _send(self, msg) -> None:
        msg.pack(self.mav)  # sets the header: source system/component as on the wire
        self.server.handle_messages(self.link, [msg])

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self._send(self.mav.command_long_encode(1, 1, cmd, 0, *p))

    def attitude(self, roll: float, pitch: float, yaw: float, rate: float | None, thrust: float) -> None:
        """mavlink_run's masks: ArduPilot 0 (rates, yaw rate as given), PX4 7 (yaw angle only) or
        3 (body yaw rate as feed-forward)."""
        q = euler_to_quaternion(roll, pitch, yaw)
        if self.ap:
            mask, r = 0, (rate if rate is not None else 0.0)
        else:
            mask, r = (7, 0.0) if rate is None else (3, rate)
        boot = int(self.server.vehicle.t_s * 1000.0) & 0xFFFFFFFF
        self._send(self.mav.set_attitude_target_encode(boot, 1, 1, mask, q, 0.0, 0.0, r, thrust))

    # ---- from the vehicle -----------------------------------------------------------------
    def tick(self, n: int = 1) -> None:
        """Advance n control periods, reading what the server streamed after each."""
        server, sent = self.server, self.ep.sent
        for _ in range(n):
            server.tick()
            for m in sent:
                self._on(m)
            sent.clear()
            hb = server.personality.heartbeat()
            self.armed = bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if hb.custom_mode != self.mode:
                self.mode = hb.custom_mode
                if self.recording:
                    self.modes.append((server.vehicle.t_s - self.t0_s, hb.custom_mode))

    def _on(self, m) -> None:
        kind = m.get_type()
        st = self.st
        if kind == "ATTITUDE":
            fill_from_telemetry(st, m)
            self.have_att = True
            if self.recording:
                self.att.append((m.time_boot_ms * 1e-3 - self.t0_s, m.roll, m.yaw, m.yawspeed))
        elif kind == "LOCAL_POSITION_NED":
            fill_from_telemetry(st, m)
            self.have_pos = True
            if self.recording:
                self.pos.append((m.time_boot_ms * 1e-3 - self.t0_s, -m.z))

    def fly(self, seconds: float, command) -> None:
        """``command()`` (sends or not) at RATE_HZ for ``seconds`` of sim time."""
        per = max(1, round(1.0 / RATE_HZ / self.server.dt_s))
        for _ in range(max(1, round(seconds * RATE_HZ))):
            command()
            self.tick(per)


def run_emulator(config: SimServerConfig | None = None, *, land_wait_s: float = 40.0) -> Recording:
    """The identification flight on a SimServer built from ``config`` (default ``ident_config()``)."""
    cfg = config if config is not None else ident_config()
    server = SimServer(cfg)
    ap = cfg.personality == "ardupilot"
    r = _Runner(server, ap)
    for mid in (30, 32):  # ATTITUDE, LOCAL_POSITION_NED at 200 Hz, as mavlink_run asks
        r.command(511, mid, 1e6 / 200.0)
    r.command(511, 245, 1e6 / 10.0)
    hover = server.hover_thrust_norm
    if ap:
        msg = r.mav.param_set_encode(1, 1, b"GUID_OPTIONS", 8.0, mavlink.MAV_PARAM_TYPE_INT32)
        r._send(msg)
    for _ in range(120):  # ArduPilot sends no position before its EKF origin (arming_delay_s)
        r.tick(round(0.5 / server.dt_s))
        if r.have_att and r.have_pos:
            break
    if not (r.have_att and r.have_pos):
        raise RuntimeError("the emulator streams no ATTITUDE/LOCAL_POSITION_NED")
    x0, y0, yaw0 = r.st.x_m, r.st.y_m, r.st.yaw_rad
    h_ground = -r.st.z_m
    if ap:
        r.command(176, 1.0, _AP_GUIDED)
        for _ in range(60):  # arming is refused until the EKF has a position (arming_delay_s)
            if r.armed:
                break
            r.command(400, 1.0)
            r.tick(round(2.0 / server.dt_s))
    else:
        r.fly(1.5, lambda: r.attitude(0.0, 0.0, yaw0, None, 0.0))
        r.command(400, 1.0)
        r.fly(0.5, lambda: r.attitude(0.0, 0.0, yaw0, None, 0.0))
        r.command(176, 1.0, *_PX4_OFFBOARD)
    r.tick(1)
    if not r.armed:
        raise RuntimeError("the emulator did not arm")
    script = IdentScript(hover, x0, y0, yaw0, h_ground + HOVER_H_M)
    clock = {"t": 0.0}

    def climb() -> None:
        script.h0 = h_ground + min(HOVER_H_M, HOVER_H_M * clock["t"] / 4.0)
        clock["t"] += 1.0 / RATE_HZ
        cmd = script.command(0.0, r.st)
        r.attitude(cmd.roll_rad, cmd.pitch_rad, yaw0, None, cmd.thrust_norm)

    r.fly(7.0, climb)
    script.h0 = h_ground + HOVER_H_M
    r.t0_s = server.vehicle.t_s
    r.recording = True

    def phase() -> None:
        cmd = script.command(server.vehicle.t_s - r.t0_s, r.st)
        if cmd.send:
            r.attitude(cmd.roll_rad, cmd.pitch_rad, cmd.yaw_rad, cmd.yaw_rate_rad_s, cmd.thrust_norm)

    r.fly(SCRIPT_END_S, phase)

    def hold() -> None:
        cmd = script.command(SCRIPT_END_S, r.st)
        r.attitude(cmd.roll_rad, cmd.pitch_rad, cmd.yaw_rad, None, cmd.thrust_norm)

    if not ap:  # retake control after the loss (PX4 is in its failsafe mode now)
        r.fly(1.5, hold)
        r.command(176, 1.0, *_PX4_OFFBOARD)
    r.fly(4.0, hold)
    t_land = server.vehicle.t_s - r.t0_s
    if ap:
        r.command(176, 1.0, _AP_LAND)
    else:
        r.command(176, 1.0, *_PX4_LAND)
    per_s = round(1.0 / server.dt_s)
    for _ in range(int(land_wait_s)):
        if not r.armed:
            break
        r.tick(per_s)
    a = np.asarray(r.att, float)
    p = np.asarray(r.pos, float)
    return Recording(a[:, 0], a[:, 1], np.unwrap(a[:, 2]), a[:, 3], p[:, 0], p[:, 1], r.modes, t_land)


def _main() -> None:  # pragma: no cover - a manual tool: python -m gcs.ident.emulator_run
    import json
    import sys

    from gcs.ident.analysis import figures

    personality = sys.argv[1] if len(sys.argv) > 1 else "px4"
    vehicle = sys.argv[2] if len(sys.argv) > 2 else ("px4-sih" if personality == "px4" else "mambo")
    print(json.dumps(figures(run_emulator(ident_config(personality, vehicle))), indent=1, default=str))


if __name__ == "__main__":  # pragma: no cover
    _main()

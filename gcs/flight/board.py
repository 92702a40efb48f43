"""The board: the lock-protected slot a flight's control period publishes to and a UI reads from.

Control fields are those of the last control period; vehicle and link fields are refreshed by the
core's housekeeping (10 Hz). History: decimated ring buffers by flight time (10 Hz x 60 s)."""

from __future__ import annotations

import collections
import copy
import math
import threading
import time
from dataclasses import dataclass
from typing import NamedTuple

from controllers.types import Reference, Setpoint, SetpointMode, StateEstimate
from gcs.flight.payload import max_payload_g
from gcs.flight.phases import Phase
from gcs.scenarios import Scenario


HISTORY_RATE_HZ = 10.0
HISTORY_S = 60.0
EVENTS_MAX = 200
_NAN = math.nan

# Decimated series kept for the plots (flight time t_s, SI units and rad).
HISTORY_KEYS = ("t_s", "h_ref_m", "h_m", "yaw_ref_rad", "yaw_rad", "x_ref_m", "x_m", "y_ref_m", "y_m",
                "s_h", "s_yaw", "thrust_n")


class EngineEvent(NamedTuple):
    """One line of the event log: wall time (time.time()), level (info/warning/error), text."""

    t_wall: float
    level: str
    text: str


@dataclass(slots=True)
class EngineSnapshot:
    """A plain copy of what the dashboard shows. SI units, radians; altitude h up-positive.

    Control fields are those of the last control period (NaN before the first); vehicle and link
    fields are refreshed at 10 Hz (rates at 1 Hz).
    """

    # engine
    status: str = "starting"  # starting / waiting for vehicle / connected / closed / error
    detail: str = ""
    url: str = ""
    sim: bool = False
    lockstep: bool = False
    phase: str = Phase.IDLE.value
    controlling: bool = False
    airborne: bool = False
    seq: int = 0  # control periods published
    t_s: float = 0.0  # flight time of the driver (s): vehicle time in lockstep
    # scenario
    scenario: str | None = None
    scenario_t_s: float = _NAN
    scenario_duration_s: float = _NAN
    scenarios_flown: int = 0
    # references, measurements, errors (e = measured - reference)
    h_ref_m: float = _NAN
    h_m: float = _NAN
    vh_m_s: float = _NAN
    yaw_ref_rad: float = _NAN
    yaw_rad: float = _NAN
    x_ref_m: float = _NAN
    x_m: float = _NAN
    y_ref_m: float = _NAN
    y_m: float = _NAN
    roll_rad: float = _NAN
    pitch_rad: float = _NAN
    e_h_m: float = _NAN
    e_yaw_rad: float = _NAN
    e_x_m: float = _NAN
    e_y_m: float = _NAN
    # sliding variables and their boundary layers (NaN eps: no layer, e.g. sgn or PID)
    s_h: float = _NAN
    s_yaw: float = _NAN
    eps_h: float = _NAN
    eps_yaw: float = _NAN
    # commands
    setpoint_mode: str = SetpointMode.ATTITUDE.value
    thrust_n: float = _NAN
    thrust_norm: float = _NAN
    max_thrust_n: float = _NAN
    thrust_scale_source: str = ""  # where max_thrust_n came from (link.profiles.ThrustScale.source)
    autopilot_profile: str = ""  # the link.profiles profile flown (PX4, ArduPilot Copter)
    roll_sp_rad: float = _NAN
    pitch_sp_rad: float = _NAN
    yaw_rate_sp_rad_s: float = _NAN
    torque_roll_nm: float = _NAN
    torque_pitch_nm: float = _NAN
    torque_yaw_nm: float = _NAN
    thrust_saturated: bool = False
    yaw_saturated: bool = False
    # controller
    controller: str = ""
    gains: tuple = ()  # (("altitude", (("kp", 12.0), ...)), ("yaw", (...)))
    bounds: dict | None = None  # gcs.flight.summary.bounds_summary for the confirmed payload
    switch_thrust_jump_n: float = _NAN  # thrust change across the last live controller switch
    # vehicle and link
    connected: bool = False
    system_id: int = 0
    heartbeat_age_s: float = math.inf
    armed: bool = False
    mode: str = "UNKNOWN"
    landed_state: str = "UNDEFINED"
    rx_msgs: int = 0
    tx_msgs: int = 0
    rx_rate_hz: float = 0.0
    tx_rate_hz: float = 0.0
    sample_rate_hz: float = 0.0
    lost: int = 0
    loss_pct: float = 0.0
    bad_frames: int = 0
    signing: bool = False
    signing_rejected: int = 0
    unsigned_rejected: int = 0
    refused_setpoints: int = 0
    # loop
    loop_rate_hz: float = 0.0
    loop_missed: int = 0
    loop_restarts: int = 0
    # payload (confirmed = the vehicle's PARAM_VALUE echo)
    payload_supported: bool | None = None
    payload_confirmed_g: float | None = None
    payload_pending_g: float | None = None
    max_payload_g: float = 0.0
    # recording
    recording: bool = False
    recording_dir: str | None = None
    last_event: str = ""

    def copy(self) -> "EngineSnapshot":
        return copy.copy(self)


class Board:
    """The lock-protected slot the control period publishes to and the UI reads from."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.snap = EngineSnapshot()
        self.hist = {k: collections.deque(maxlen=int(HISTORY_RATE_HZ * HISTORY_S)) for k in HISTORY_KEYS}
        self.events: collections.deque[EngineEvent] = collections.deque(maxlen=EVENTS_MAX)
        self.payload_g = 0.0  # what the logs' payload column carries
        self._next_hist_t = -math.inf
        self._hist_dt = 1.0 / HISTORY_RATE_HZ

    def event(self, level: str, text: str) -> None:
        with self.lock:
            self.events.append(EngineEvent(time.time(), level, text))
            self.snap.last_event = text

    def _history(self, t: float, s: EngineSnapshot) -> None:
        # Decimated by flight time (10 Hz), so lockstep runs fill the window in vehicle time.
        if t < self._next_hist_t:
            return
        nxt = self._next_hist_t + self._hist_dt
        self._next_hist_t = nxt if nxt > t else t + self._hist_dt
        h = self.hist
        h["t_s"].append(t)
        h["h_ref_m"].append(s.h_ref_m)
        h["h_m"].append(s.h_m)
        h["yaw_ref_rad"].append(s.yaw_ref_rad)
        h["yaw_rad"].append(s.yaw_rad)
        h["x_ref_m"].append(s.x_ref_m)
        h["x_m"].append(s.x_m)
        h["y_ref_m"].append(s.y_ref_m)
        h["y_m"].append(s.y_m)
        h["s_h"].append(s.s_h)
        h["s_yaw"].append(s.s_yaw)
        h["thrust_n"].append(s.thrust_n)

    def publish(self, t: float, ref: Reference, st: StateEstimate, sp: Setpoint, scenario_t_s: float | None) -> None:
        """One control period's values (hot path: attribute stores under an uncontended lock);
        ``scenario_t_s``: the scenario's own time (None: no scenario running)."""
        with self.lock:
            s = self.snap
            s.seq += 1
            s.t_s = t
            s.h_ref_m = ref.h.pos
            s.h_m = -st.z_m
            s.vh_m_s = -st.vz_m_s
            s.yaw_ref_rad = ref.yaw.pos
            s.yaw_rad = st.yaw_rad
            s.x_ref_m = ref.x.pos
            s.x_m = st.x_m
            s.y_ref_m = ref.y.pos
            s.y_m = st.y_m
            s.roll_rad = st.roll_rad
            s.pitch_rad = st.pitch_rad
            s.e_h_m = sp.e_h_m
            s.e_yaw_rad = sp.e_yaw_rad
            s.e_x_m = sp.e_x_m
            s.e_y_m = sp.e_y_m
            s.s_h = sp.s_h
            s.s_yaw = sp.s_yaw
            s.thrust_n = sp.thrust_n
            s.thrust_norm = sp.thrust_norm
            s.roll_sp_rad = sp.roll_rad
            s.pitch_sp_rad = sp.pitch_rad
            s.yaw_rate_sp_rad_s = sp.yaw_rate_rad_s
            s.torque_roll_nm = sp.torque_roll_nm
            s.torque_pitch_nm = sp.torque_pitch_nm
            s.torque_yaw_nm = sp.torque_yaw_nm
            s.thrust_saturated = sp.thrust_saturated
            s.yaw_saturated = sp.yaw_saturated
            if scenario_t_s is not None:
                s.scenario_t_s = scenario_t_s
            self._history(t, s)

    def scenario(self, scenario: Scenario | None, offset_s: float, *, finished: bool = False) -> None:
        with self.lock:
            s = self.snap
            s.scenario = scenario.name if scenario is not None else None
            s.scenario_duration_s = scenario.duration_s if scenario is not None else _NAN
            s.scenario_t_s = offset_s if scenario is not None else _NAN
            if finished:
                s.scenarios_flown += 1

    def phase(self, phase: Phase, controlling: bool, airborne: bool) -> None:
        with self.lock:
            s = self.snap
            s.phase = phase.value
            s.controlling = controlling
            s.airborne = airborne

    def controller(self, kind: str, gains: tuple, eps: tuple[float, float]) -> None:
        with self.lock:
            s = self.snap
            s.controller = kind
            s.gains = gains
            s.eps_h, s.eps_yaw = eps

    def set_bounds(self, bounds: dict) -> None:
        with self.lock:
            self.snap.bounds = bounds

    def switch_jump(self, jump_n: float) -> None:
        with self.lock:
            self.snap.switch_thrust_jump_n = jump_n

    def recording(self, on: bool, where: str | None) -> None:
        with self.lock:
            self.snap.recording = on
            self.snap.recording_dir = where

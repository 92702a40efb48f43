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
from typing import Any, NamedTuple

from controllers.types import AxisRef, Reference, Setpoint, SetpointMode, StateEstimate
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


def _view(part: str, name: str, sign: float = 1.0, missing: Any = _NAN) -> property:
    """A read-only field of the snapshot's ``part`` (state, reference or setpoint); an axis of the
    reference reads its position; ``missing`` when the part is absent."""

    def get(snap: "EngineSnapshot"):
        obj = getattr(snap, part)
        if obj is None:
            return missing
        value = getattr(obj, name)
        if isinstance(value, AxisRef):
            value = value.pos
        return value * sign if sign != 1.0 else value

    return property(get, doc=f"{part}.{name}" + (" (sign flipped: up-positive)" if sign < 0 else ""))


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
    # the last control period as the controller saw it: copies of its own types. state: also the
    # telemetry while not flying under the controller (None before any); reference, setpoint:
    # None then. The flat read-only views below (h_m, e_h_m, thrust_n ...) read them, NaN when absent.
    state: StateEstimate | None = None
    reference: Reference | None = None
    setpoint: Setpoint | None = None
    # boundary layers of the sliding variables (NaN eps: no layer, e.g. sgn or PID)
    eps_h: float = _NAN
    eps_yaw: float = _NAN
    # commands
    setpoint_mode: str = SetpointMode.ATTITUDE.value
    max_thrust_n: float = _NAN
    thrust_scale_source: str = ""  # where max_thrust_n came from (link.profiles.ThrustScale.source)
    autopilot_profile: str = ""  # the link.profiles profile flown (PX4, ArduPilot Copter)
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
        return copy.copy(self)  # state, reference and setpoint are never changed once published

    # flat views for the UI and the history (SI units, rad; e = measured - reference)
    h_m = _view("state", "z_m", -1.0)
    vh_m_s = _view("state", "vz_m_s", -1.0)
    yaw_rad = _view("state", "yaw_rad")
    x_m = _view("state", "x_m")
    y_m = _view("state", "y_m")
    roll_rad = _view("state", "roll_rad")
    pitch_rad = _view("state", "pitch_rad")
    h_ref_m = _view("reference", "h")
    yaw_ref_rad = _view("reference", "yaw")
    x_ref_m = _view("reference", "x")
    y_ref_m = _view("reference", "y")
    e_h_m = _view("setpoint", "e_h_m")
    e_yaw_rad = _view("setpoint", "e_yaw_rad")
    e_x_m = _view("setpoint", "e_x_m")
    e_y_m = _view("setpoint", "e_y_m")
    s_h = _view("setpoint", "s_h")
    s_yaw = _view("setpoint", "s_yaw")
    thrust_n = _view("setpoint", "thrust_n")
    thrust_norm = _view("setpoint", "thrust_norm")
    roll_sp_rad = _view("setpoint", "roll_rad")
    pitch_sp_rad = _view("setpoint", "pitch_rad")
    yaw_rate_sp_rad_s = _view("setpoint", "yaw_rate_rad_s")
    torque_roll_nm = _view("setpoint", "torque_roll_nm")
    torque_pitch_nm = _view("setpoint", "torque_pitch_nm")
    torque_yaw_nm = _view("setpoint", "torque_yaw_nm")
    thrust_saturated = _view("setpoint", "thrust_saturated", missing=False)
    yaw_saturated = _view("setpoint", "yaw_saturated", missing=False)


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
        for key in HISTORY_KEYS[1:]:
            h[key].append(getattr(s, key))

    def publish(self, t: float, ref: Reference, st: StateEstimate, sp: Setpoint, scenario_t_s: float | None) -> None:
        """One control period's values (hot path: three stores under an uncontended lock; ``st``
        is the caller's working copy, so it is copied); ``scenario_t_s``: the scenario's own
        time (None: no scenario running)."""
        state = st.copy()
        with self.lock:
            s = self.snap
            s.seq += 1
            s.t_s = t
            s.state, s.reference, s.setpoint = state, ref, sp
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

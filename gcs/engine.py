"""The flight engine: one vehicle session, the setpoint driver and the control cascade, driven by
commands (arm, take off, fly a scenario, switch controller, land, ...), publishing a snapshot.

Two layers:

* :class:`FlightCore` runs on the current asyncio loop. It owns the one setpoint driver of the
  session (``link.streamer``: absolute deadlines in real time, one period per telemetry sample in
  lockstep) and the one :class:`~controllers.cascade.Cascade` every phase flies with, so a phase
  change or a controller switch never resets what the laws have learnt. ``fxt fly`` runs it in its
  main loop (``gcs.fly``); its control period is the same code ``fxt simulate`` runs
  (``Cascade.step`` on the scenario's references, logged with ``ControlLog``).
* :class:`FlightEngine` runs a FlightCore in a background thread with its own event loop, for the
  dashboard (``gcs.tui``): the UI never runs in the thread of the control loop, so rendering never
  delays a period. UI commands are queued into the engine's loop (``run_coroutine_threadsafe``)
  and return ``concurrent.futures.Future[ActionResult]`` (``asyncio.wrap_future`` to await them);
  the UI polls :meth:`FlightEngine.snapshot` (a plain copy taken under a lock that the control
  period holds for a few microseconds), :meth:`FlightEngine.history` (decimated ring buffers,
  10 Hz x 60 s) and :meth:`FlightEngine.drain_events` (a bounded deque).

Phases (:class:`Phase`): IDLE (nothing sent) -> PRESTREAM (level zero-thrust setpoints: PX4 needs
a stream > 1 s before OFFBOARD) -> TAKEOFF (quintic climb under the controller) -> HOVER (hold a
reference) <-> TRANSITION (quintic move to a scenario's start) -> SCENARIO -> HOVER ... -> LANDING
(LAND accepted: the vehicle lands itself, nothing sent) -> IDLE once disarmed. A scenario started
from the ground flies from t = 0 exactly as ``fxt fly`` does (an air-start one after a climb to its
h(0)); started while hovering, an air-start scenario begins at t = 0 and a ground-start one at its
``metrics_from_s`` (the end of its take-off), each after a transition from the current hold.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import concurrent.futures
import contextlib
import copy
import dataclasses
import enum
import logging
import math
import os
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any, Awaitable, Callable, NamedTuple

from controllers.cascade import Cascade, ControllerKind, make_laws
from controllers.model import NominalModel
from controllers.references import AxisTrajectory, QuinticStep, ReferenceTrajectory
from controllers.types import AxisRef, Reference, Setpoint, SetpointMode, StateEstimate, wrap_angle
from gcs.control_log import ControlLog
from gcs.offboard import DIVERGED_ALTITUDE_ERROR_M
from gcs.scenarios import Scenario, load_scenario, scenario_from_dict
from gcs.tlog import TlogWriter
from link.profiles import (
    PX4,
    AutopilotProfile,
    ThrustScale,
    UnsupportedSetup,
    YawCarriage,
    YawTargetIntegrator,
    thrust_scale,
)
from link.session import (
    ArmingRefused,
    ParamRejected,
    ParamTimeout,
    SavedParam,
    SessionClosed,
    VehicleSession,
    VehicleTimeout,
)
from link.streamer import LockstepDriver, SetpointStreamer

log = logging.getLogger(__name__)

__all__ = [
    "FlightOptions", "FlightError", "ActionResult", "Phase", "EngineEvent", "EngineSnapshot",
    "FlightCore", "FlightEngine", "VehicleLink", "open_vehicle_link", "takeoff_scenario", "sim_argv",
    "sim_argv_for_payload", "signing_config", "parse_payload_g", "nominal_model_from_vehicle",
    "send_setpoint", "send_idle", "fill_state", "max_payload_g", "PAYLOAD_PARAM", "HISTORY_KEYS",
    "model_from_vehicle", "SIM_ARMING_DELAY_S", "VehicleSetup", "prepare_vehicle", "apply_flight_params",
    "restore_flight_params",
]

PRESTREAM_S = 1.2  # PX4 enables OFFBOARD only after > 1 s of setpoints (link.profiles.PX4.prestream_s)
SIM_ARMING_DELAY_S = 0.75  # the bundled ArduPilot personality's EKF start-up with --sim (SITL: 35-45 s)
TAKEOFF_S = 3.0  # quintic climb (air-start scenarios, and the take-off action)
TAKEOFF_SETTLE_S = 2.0  # hold after a scenario's climb before its t = 0
HOVER_ALT_M = 1.0  # the take-off action's altitude
STALE_SAMPLE_S = 0.5  # no fresh telemetry for this long while flying -> stop sending, fail
LAND_TIMEOUT_S = 60.0
OFFBOARD_WAIT_S = 3.0  # HEARTBEAT is 1 Hz: the mode change shows within about a second
TRANSITION_MIN_S = 1.0
TRANSITION_SPEED_M_S = 0.5  # peak reference speed of a transition (quintic peak = 1.875 delta / T)
TRANSITION_YAW_RATE_RAD_S = math.radians(60.0)
HISTORY_RATE_HZ = 10.0
HISTORY_S = 60.0
EVENTS_MAX = 200
HOUSEKEEPING_HZ = 10.0
ENGINE_STALL_TIMEOUT_S = 0.1  # the engine tolerates a 100 ms hiccup; the vehicle's failsafe is 1 s
PAYLOAD_PARAM = "SIM_PAYLOAD_G"
THRUST_PARAM = "SIM_THR_MAX_N"
_NAN = math.nan

# Decimated series kept for the plots (flight time t_s, SI units and rad).
HISTORY_KEYS = ("t_s", "h_ref_m", "h_m", "yaw_ref_rad", "yaw_rad", "x_ref_m", "x_m", "y_ref_m", "y_m",
                "s_h", "s_yaw", "thrust_n")


class FlightError(Exception):
    """The flight could not go on (no vehicle, arm refused, mode rejected, link lost...)."""


@dataclass
class FlightOptions:
    """How to reach the vehicle and fly it (``fxt fly`` and ``fxt tui``).

    sim: start the bundled emulator as a subprocess on loopback; sim_in_process: run it in this
    process instead, on the engine's loop (tests, screenshots: no second interpreter).
    """

    connect_url: str = "udpin:0.0.0.0:14540"
    sim: bool = False
    lockstep: bool = False
    controller: str = "fxt"
    setpoint: str = "attitude"
    rate_hz: float = 200.0
    seed: int = 0
    noise: float = 0.0
    log_dir: str | None = None
    vehicle_timeout_s: float = 15.0
    baud: int | None = None
    verbose: bool = True
    sim_extra_args: tuple[str, ...] = ()
    signing_key_file: str | None = None
    sim_in_process: bool = False
    autopilot: str = "auto"  # link.profiles.select_profile: auto (from HEARTBEAT.autopilot), px4, ardupilot
    max_thrust_n: float | None = None  # thrust scale override (N); None: from the vehicle's parameters
    personality: str = "px4"  # with sim: the bundled emulator's personality (px4, ardupilot)


class ActionResult(NamedTuple):
    """Outcome of an engine command: ``ok`` and a message for the operator."""

    ok: bool
    message: str


class Phase(str, enum.Enum):
    IDLE = "idle"
    PRESTREAM = "prestream"
    TAKEOFF = "takeoff"
    HOVER = "hover"
    TRANSITION = "transition"
    SCENARIO = "scenario"
    LANDING = "landing"


CONTROLLED = frozenset({Phase.TAKEOFF, Phase.HOVER, Phase.TRANSITION, Phase.SCENARIO})
_IN_AIR_STATES = ("IN_AIR", "TAKEOFF", "LANDING")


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
    bounds: dict | None = None  # gcs.report.bounds_summary for the confirmed payload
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


# ------------------------------------------------------------------ shared flight pieces


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def max_payload_g() -> float:
    """The bundled vehicle's payload limit (g), the bound of its SIM_PAYLOAD_G parameter."""
    from sim_vehicle.params import VehicleParams

    return VehicleParams.mambo().max_payload_kg * 1e3


def parse_payload_g(value: Any, limit_g: float) -> float:
    """A payload entered by the operator -> grams. ValueError with a clear message when it is
    empty, not a number, NaN/Inf, negative or above ``limit_g``."""
    if isinstance(value, bool):
        raise ValueError(f"payload must be a number of grams, got {value!r}")
    if isinstance(value, str):
        text = value.strip()
        if text.lower().endswith("g"):
            text = text[:-1].strip()
        if not text:
            raise ValueError("enter a payload in grams, e.g. 20")
        try:
            grams = float(text)
        except ValueError:
            raise ValueError(f"not a number: {value.strip()!r} (enter grams, e.g. 20)") from None
    elif isinstance(value, (int, float)):
        grams = float(value)
    else:
        raise ValueError(f"payload must be a number of grams, got {value!r}")
    if math.isnan(grams):
        raise ValueError("payload must be a number, got NaN")
    if math.isinf(grams):
        raise ValueError("payload must be finite")
    if grams < 0:
        raise ValueError(f"payload cannot be negative, got {grams:g} g")
    if grams > limit_g:
        raise ValueError(f"{grams:g} g is above the vehicle's limit of {limit_g:g} g")
    return grams


def takeoff_scenario(target: Scenario) -> Scenario:
    """A ground-start climb to the target scenario's first reference, flown before an air-start scenario."""
    ref0 = target.references.sample(0.0)
    h0 = ref0.h.pos
    return scenario_from_dict({
        "name": f"takeoff-for-{target.name}",
        "description": "climb to the scenario's start",
        "duration_s": TAKEOFF_S + TAKEOFF_SETTLE_S,
        "start": "ground",
        "payload_schedule": [[0.0, target.payload_g_at(0.0)]],
        "metrics_from_s": 0.0,
        "references": {
            "x": ref0.x.pos, "y": ref0.y.pos,
            "h": {"initial": 0.0, "segments": [{"type": "quintic", "t0": 0.0, "t1": TAKEOFF_S, "to": h0}]},
            "yaw": ref0.yaw.pos,
        },
    })


def _move(a: float, b: float, duration_s: float) -> AxisTrajectory:
    return AxisTrajectory(a, (QuinticStep(0.0, duration_s, b - a),) if b != a else ())


def move_references(start: Reference, target: Reference, duration_s: float) -> ReferenceTrajectory:
    """C^2 quintic moves of every axis from ``start`` to ``target`` (positions) over ``duration_s``;
    yaw takes the short way round (the controller wraps the error, so 2 pi apart is the same)."""
    yaw_to = start.yaw.pos + wrap_angle(target.yaw.pos - start.yaw.pos)
    return ReferenceTrajectory(
        x=_move(start.x.pos, target.x.pos, duration_s), y=_move(start.y.pos, target.y.pos, duration_s),
        h=_move(start.h.pos, target.h.pos, duration_s), yaw=_move(start.yaw.pos, yaw_to, duration_s),
    )


def transition_time_s(start: Reference, target: Reference) -> float:
    """Duration of a move that keeps the quintic's peak speed within the transition limits."""
    dxy = math.hypot(target.x.pos - start.x.pos, target.y.pos - start.y.pos)
    dh = abs(target.h.pos - start.h.pos)
    dyaw = abs(wrap_angle(target.yaw.pos - start.yaw.pos))
    return max(TRANSITION_MIN_S, 1.875 * max(dxy, dh) / TRANSITION_SPEED_M_S,
               1.875 * dyaw / TRANSITION_YAW_RATE_RAD_S)


def hold_reference(ref: Reference) -> Reference:
    """The same positions, at rest."""
    return Reference(AxisRef(ref.x.pos), AxisRef(ref.y.pos), AxisRef(ref.h.pos), AxisRef(ref.yaw.pos))


def fill_state(st: StateEstimate, s) -> StateEstimate:
    """Copy a link ``Sample`` (NED, FRD, ZYX Euler) into a StateEstimate in place."""
    st.x_m, st.y_m, st.z_m = s.x, s.y, s.z
    st.vx_m_s, st.vy_m_s, st.vz_m_s = s.vx, s.vy, s.vz
    st.roll_rad, st.pitch_rad, st.yaw_rad = s.roll, s.pitch, s.yaw
    st.p_rad_s, st.q_rad_s, st.r_rad_s = s.p, s.q, s.r
    return st


def send_setpoint(session: VehicleSession, mode: SetpointMode, sp: Setpoint, *,
                  profile: AutopilotProfile | None = None, yaw_q_rad: float | None = None) -> bool:
    """SET_ATTITUDE_TARGET (attitude + yaw-rate command) or SET_ACTUATOR_CONTROL_TARGET (torques).

    Attitude: q carries ``yaw_q_rad`` (the integrated yaw-rate command, :class:`YawTargetIntegrator`;
    default ``sp.yaw_rad``) and the rates and type_mask follow the profile's yaw carriage (PX4 and
    the emulator: mask 3, body_yaw_rate; ArduPilot: mask 0, rates (0, 0, r) as feed-forward)."""
    if mode is SetpointMode.ATTITUDE:
        yaw = sp.yaw_rad if yaw_q_rad is None else yaw_q_rad
        carriage = profile.yaw_carriage if profile is not None else YawCarriage.BODY_YAW_RATE
        if carriage is YawCarriage.BODY_YAW_RATE:
            return session.send_attitude_target(sp.roll_rad, sp.pitch_rad, yaw, sp.thrust_norm, sp.yaw_rate_rad_s)
        return session.send_attitude_target(sp.roll_rad, sp.pitch_rad, yaw, sp.thrust_norm,
                                            type_mask=carriage.type_mask,
                                            body_rates=carriage.body_rates(sp.yaw_rate_rad_s))
    return session.send_actuator_controls(sp.torque_roll_norm, sp.torque_pitch_norm, sp.torque_yaw_norm,
                                          sp.thrust_norm)


def send_idle(session: VehicleSession, mode: SetpointMode, yaw_rad: float, *,
              profile: AutopilotProfile | None = None) -> bool:
    """Level, zero thrust: proof of life for the OFFBOARD switch; the motors stay at idle."""
    if mode is SetpointMode.ATTITUDE:
        carriage = profile.yaw_carriage if profile is not None else YawCarriage.BODY_YAW_RATE
        if carriage is YawCarriage.BODY_YAW_RATE:
            return session.send_attitude_target(0.0, 0.0, yaw_rad, 0.0, 0.0)
        return session.send_attitude_target(0.0, 0.0, yaw_rad, 0.0, type_mask=carriage.type_mask,
                                            body_rates=carriage.body_rates(0.0))
    return session.send_actuator_controls(0.0, 0.0, 0.0, 0.0)


def statustext_text(msg) -> str:
    text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(errors="replace")
    return text.rstrip("\x00")


async def model_from_vehicle(session: VehicleSession, profile: AutopilotProfile | None = None, *,
                             override_max_thrust_n: float | None = None) -> tuple[NominalModel, ThrustScale, bool]:
    """The controller's nominal model with the vehicle's thrust scale (:func:`link.profiles.thrust_scale`:
    the override, else the profile's max-thrust parameter (the emulator's SIM_THR_MAX_N), else its
    hover-thrust parameter (PX4 MPC_THR_HOVER, ArduPilot MOT_THST_HOVER) with the nominal mass), the
    scale, and whether the vehicle is the bundled emulator (it has SIM_THR_MAX_N). UnsupportedSetup
    when no scale can be found (pass --max-thrust)."""
    profile = profile if profile is not None else session.profile
    model = NominalModel()
    params: dict[str, float] = {}
    for name in dict.fromkeys((THRUST_PARAM, *profile.max_thrust_params, profile.hover_thrust_param)):
        try:
            params[name] = await session.param_get(name, timeout_s=0.5, retries=1)
        except (ParamTimeout, ValueError):  # no such parameter on this vehicle
            pass
    scale = thrust_scale(profile, params, mass_kg=model.mass_kg, gravity_m_s2=model.gravity_m_s2,
                         override_max_thrust_n=override_max_thrust_n)
    return dataclasses.replace(model, max_thrust_n=scale.max_thrust_n), scale, THRUST_PARAM in params


async def nominal_model_from_vehicle(session: VehicleSession) -> tuple[NominalModel, bool]:
    """The controller's nominal model with the vehicle's thrust scale when it tells one (else the
    nominal 1.31 N); the flag says it is the bundled emulator (with its SIM_* parameters)."""
    try:
        model, _, is_emulator = await model_from_vehicle(session)
    except ValueError:  # UnsupportedSetup: no usable thrust parameter
        return NominalModel(), False
    return model, is_emulator


@dataclass
class VehicleSetup:
    """What :func:`prepare_vehicle` learnt: the profile (and why), the controller's nominal model
    with the vehicle's thrust scale, and whether the vehicle is the bundled emulator."""

    profile: AutopilotProfile
    reason: str
    model: NominalModel
    scale: ThrustScale
    is_emulator: bool


async def prepare_vehicle(session: VehicleSession, opts: FlightOptions,
                          say: Callable[[str], None] | None = None) -> VehicleSetup:
    """After the first HEARTBEAT: choose the profile (``opts.autopilot``; sets ``session.profile``),
    ask for the telemetry it needs (ArduPilot streams only on request), read the thrust scale
    (``opts.max_thrust_n`` overrides). Raises UnsupportedAutopilot / UnsupportedSetup (ValueError),
    TelemetryDenied, with messages for the user."""
    say = say or (lambda text: None)
    profile, reason = session.select_profile(opts.autopilot)
    say(reason)
    if SetpointMode(opts.setpoint) is SetpointMode.TORQUE and not profile.torque_setpoints:
        raise UnsupportedSetup(f"{profile.title} does not fly torque setpoints (SET_ACTUATOR_CONTROL_TARGET): "
                               f"use --setpoint attitude")
    if profile.telemetry_requests:
        n = len(profile.telemetry_requests)
        await session.request_telemetry(opts.rate_hz)
        say(f"requested {n} telemetry streams (SET_MESSAGE_INTERVAL; control rate {opts.rate_hz:g} Hz)")
    model, scale, is_emulator = await model_from_vehicle(session, profile, override_max_thrust_n=opts.max_thrust_n)
    say(f"thrust scale {scale.max_thrust_n:.4g} N: {scale.source}")
    say(f"if setpoints stop: {profile.failsafe}")
    return VehicleSetup(profile, reason, model, scale, is_emulator)


async def apply_flight_params(session: VehicleSession, profile: AutopilotProfile,
                              say: Callable[[str], None] | None = None) -> list[SavedParam]:
    """Write the profile's flight parameters (ArduPilot: GUID_OPTIONS |= 8, ATC_ANGLE_BOOST = 0),
    then require real thrust semantics; on any failure the ones written are restored and the
    error (ParamRejected, ParamTimeout, UnsupportedSetup...) raised. Returns what to restore."""
    say = say or (lambda text: None)
    saved = await session.apply_flight_params(profile)
    for p in saved:
        if p.changed:
            say(f"set {p.name} {p.previous:g} -> {p.flight:g} for the flight, restored afterwards ({p.why})")
    opt = profile.thrust_option
    if opt is not None:
        try:
            profile.require_real_thrust(session.state.params.get(opt.param))
        except ValueError:
            for problem in await session.restore_params(saved):
                say(f"warning: {problem}")
            raise
    return saved


async def restore_flight_params(session: VehicleSession, saved: list[SavedParam],
                                say: Callable[[str], None] | None = None) -> bool:
    """Restore what :func:`apply_flight_params` changed; True when all were restored (each problem
    said, with the value to set by hand)."""
    say = say or (lambda text: None)
    changed = [p for p in saved if p.changed]
    if not changed:
        return True
    problems = await session.restore_params(saved)
    for problem in problems:
        say(f"warning: {problem}")
    if not problems:
        say("restored " + ", ".join(f"{p.name} = {p.previous:g}" for p in changed))
    return not problems


def sim_argv_for_payload(payload_g: float, opts: FlightOptions, port: int) -> list[str]:
    """The bundled emulator's command line, payload ``payload_g`` on board at start."""
    argv = ["--mavlink", f"udpout:127.0.0.1:{port}", "--payload-g", f"{payload_g:g}",
            "--seed", str(opts.seed), "--rate", str(int(opts.rate_hz)), "--quiet"]
    if opts.noise > 0:
        argv += ["--noise", f"{opts.noise:g}"]
    if opts.lockstep:
        argv.append("--lockstep")
    if opts.signing_key_file:
        argv += ["--signing-key", opts.signing_key_file]
    if opts.personality != "px4":
        argv += ["--personality", opts.personality, "--arming-delay", f"{SIM_ARMING_DELAY_S:g}"]
    return argv + list(opts.sim_extra_args)


def sim_argv(scenario: Scenario, opts: FlightOptions, port: int) -> list[str]:
    """The bundled emulator's command line for this flight."""
    return sim_argv_for_payload(scenario.payload_g_at(0.0), opts, port)


def signing_config(key_file: str | None):
    """MAVLink 2 signing from a key file (64 hex chars or 32 raw bytes), with the outgoing timestamp
    persisted beside it so a restart after more than 60 s still links. None: signing off."""
    if not key_file:
        return None
    from link.transport import SigningConfig

    return SigningConfig.from_key_file(key_file, timestamp_file=key_file + ".gcs-timestamp")


@dataclass
class VehicleLink:
    """What :func:`open_vehicle_link` opened: the session, and the emulator it started if any."""

    session: VehicleSession
    url: str
    proc: subprocess.Popen | None = None
    server: Any = None  # sim_vehicle.mavlink_server.SimServer when in process
    tlog: TlogWriter | None = None


@contextlib.asynccontextmanager
async def open_vehicle_link(opts: FlightOptions, *, sim_payload_g: float = 0.0,
                            say: Callable[[str], None] | None = None, sim_stdout=None, sim_stderr=None):
    """Open the session (and ``DIR/flight.tlog`` with ``opts.log_dir``), start the bundled emulator
    when asked (subprocess, or in process), yield a :class:`VehicleLink`; always clean up."""
    url = opts.connect_url
    if opts.sim or opts.sim_in_process:
        url = f"udpin:127.0.0.1:{free_udp_port()}"
    session = VehicleSession(url, baud=opts.baud, signing=signing_config(opts.signing_key_file))
    link = VehicleLink(session, url)
    try:
        await session.start()
        if opts.log_dir:
            os.makedirs(opts.log_dir, exist_ok=True)
            link.tlog = TlogWriter(os.path.join(opts.log_dir, "flight.tlog"))
            session.endpoint.tap = link.tlog.tap
        if opts.sim or opts.sim_in_process:
            port = session.endpoint.local_address[1]
            argv = sim_argv_for_payload(sim_payload_g, opts, port)
            if opts.sim_in_process:
                from sim_vehicle.cli import add_sim_arguments, config_from_args
                from sim_vehicle.mavlink_server import SimServer

                parser = argparse.ArgumentParser(add_help=False)
                add_sim_arguments(parser)  # the same flags as the subprocess: the same vehicle
                link.server = SimServer(config_from_args(parser.parse_args(argv)))
                await link.server.start()
                if say:
                    say(f"started the bundled emulator in process -> {url}")
            else:
                from sim_vehicle.cli import start_sim_subprocess

                link.proc = start_sim_subprocess(argv, stdin=subprocess.DEVNULL, stdout=sim_stdout,
                                                 stderr=sim_stderr)
                if say:
                    say(f"started the bundled emulator (pid {link.proc.pid}) -> {url}")
        yield link
    finally:
        with contextlib.suppress(Exception):
            await session.close()
        if link.tlog is not None:
            link.tlog.close()
        if link.server is not None:
            with contextlib.suppress(Exception):
                await link.server.stop()
        if link.proc is not None:
            link.proc.terminate()
            try:
                await asyncio.to_thread(link.proc.wait, 5)
            except subprocess.TimeoutExpired:
                link.proc.kill()
                link.proc.wait()


async def _wait_for(predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        await asyncio.sleep(poll_s)
    return predicate()


def _gains_table(kind: ControllerKind, cascade: Cascade) -> tuple:
    """((channel, ((name, value), ...)), ...) of the altitude and yaw laws flown by ``kind``."""
    out = []
    for channel, law in zip(("altitude", "yaw"), make_laws(kind, cascade.gains)):
        g = law.gains
        pairs = []
        for f in dataclasses.fields(g):
            v = getattr(g, f.name)
            if isinstance(v, enum.Enum):
                v = v.value
            if isinstance(v, float) and math.isinf(v):
                continue  # unbounded limits say nothing
            if f.name == "derivative_filter_hz" and v is None:
                continue
            pairs.append((f.name, v))
        out.append((channel, tuple(pairs)))
    return tuple(out)


def _layers(kind: ControllerKind, cascade: Cascade) -> tuple[float, float]:
    """Boundary-layer widths (eps) of the laws of ``kind``; NaN where there is none."""
    out = []
    for law in (cascade.altitude, cascade.yaw):
        g = law.gains
        sw = getattr(g, "switching", None)
        eps = getattr(g, "epsilon", None)
        if eps is None or getattr(sw, "value", sw) == "sgn" or (getattr(g, "k1", 0.0) == 0.0):
            out.append(_NAN)
        else:
            out.append(float(eps))
    return out[0], out[1]


class _Run:
    """One scenario being flown: its log (same columns as ``fxt simulate``), payload schedule."""

    __slots__ = ("scenario", "refs", "log", "offset_s", "t0", "schedule", "next_payload", "payload_g",
                 "flown_s", "diverged", "done", "metrics_from_s")

    def __init__(self, scenario: Scenario, log: ControlLog, offset_s: float, t0: float | None) -> None:
        self.scenario = scenario
        self.refs = scenario.references
        self.log = log
        self.offset_s = offset_s
        self.t0 = t0
        self.schedule = [(t, g) for t, g in scenario.payload_schedule if t > offset_s]
        self.next_payload = 0
        self.payload_g = scenario.payload_g_at(offset_s)
        self.flown_s = 0.0
        self.diverged = False
        self.done = False
        self.metrics_from_s = scenario.metrics_from_s


class FlightCore:
    """The flight state machine of one connected vehicle, on the running asyncio loop.

    ``model`` is the controller's nominal copy (never the payload). ``payload_via_param``: the
    vehicle is the bundled emulator, whose SIM_PAYLOAD_G carries scenario payload changes.
    ``scenario_csv``: also stream the scenario log to this CSV (``fxt fly --log``).
    ``restart_driver``: restart the setpoint driver after it stops on a failure (the dashboard),
    instead of leaving it stopped (``fxt fly``, whose flight then fails). ``land_on_failure``:
    command LAND when control stops on a failure while airborne (the dashboard; ``fxt fly`` lands
    in its own ``finally``). ``live_bounds``: keep T* / eq. 13 in the snapshot for the payload on
    board (computed off the control loop). ``say``: progress lines (``fxt fly``'s stderr).
    The autopilot profile is the session's (``session.profile``, set by :func:`prepare_vehicle`):
    start-up order, offboard mode, setpoint form; ``thrust_scale`` is shown in the snapshot.
    """

    def __init__(self, session: VehicleSession, opts: FlightOptions, model: NominalModel, *,
                 payload_via_param: bool, scenario_csv: str | None = None, restart_driver: bool = False,
                 land_on_failure: bool = False, live_bounds: bool = False, driver_stall_timeout_s: float | None = None,
                 say: Callable[[str], None] | None = None, board: "_Board | None" = None,
                 max_payload_g_value: float | None = None, thrust_scale: ThrustScale | None = None) -> None:
        self.session = session
        self.opts = opts
        self.model = model
        self.payload_via_param = payload_via_param
        self.scenario_csv = scenario_csv
        self.restart_driver = restart_driver
        self.land_on_failure = land_on_failure
        self.live_bounds = live_bounds
        self.driver_stall_timeout_s = driver_stall_timeout_s
        self.say = say
        self.board = board if board is not None else _Board()
        self.max_payload_g = max_payload_g() if max_payload_g_value is None else float(max_payload_g_value)
        self.mode = SetpointMode(opts.setpoint)
        kind = ControllerKind(opts.controller)
        self.fxt_kind = kind if kind.is_fixed_time else ControllerKind.FXT  # what "switch" returns to
        self.cascade = Cascade(model, kind, self.mode)
        self.profile: AutopilotProfile = getattr(session, "profile", PX4)
        self.thrust_scale = thrust_scale  # where model.max_thrust_n came from (shown in the snapshot)
        self._yaw_q = YawTargetIntegrator()  # q's yaw: the integral of the yaw law's rate command
        self.dt = 1.0 / opts.rate_hz
        self.lockstep = opts.lockstep
        self.phase = Phase.IDLE
        self.t = 0.0  # driver time of the last period (s)
        self._st = StateEstimate()
        self._ref: Reference | None = None  # the reference of the last controlled period
        self._hold = Reference()
        self._seg_refs: ReferenceTrajectory | None = None
        self._seg_t0: float | None = None
        self._seg_duration = 0.0
        self._seg_then: Callable[[float], None] | None = None
        self.run: _Run | None = None
        self.last_run: _Run | None = None
        self.failure: str | None = None
        self.crashed = False
        self.statustexts: collections.deque[str] = collections.deque(maxlen=1000)
        self.changed = asyncio.Event()  # set on every phase change, failure or scenario end
        self.driver: SetpointStreamer | LockstepDriver | None = None
        self.loop_restarts = 0
        self.payload_supported: bool | None = None
        self.payload_pending_g: float | None = None
        self.offboard_confirmed = False
        self._landing_requested = False
        self._switch_probe: float | None = None
        self._epoch = 0  # bumped by land / emergency disarm: pending take-offs give up
        self.last_switch_jump_n = _NAN
        self._rec_log: ControlLog | None = None
        self._rec_tlog: TlogWriter | None = None
        self.recording_dir: str | None = None
        self._stopping = False
        self._tasks: list[asyncio.Task] = []
        self._driver_task: asyncio.Task | None = None
        self._unsub: Callable[[], None] | None = None
        self._next_hist_t = -math.inf
        self._prev = {"armed": None, "mode": None, "landed": None, "connected": None}
        self._rate_mark = (time.monotonic(), 0, 0, 0)
        self._bounds_key: tuple | None = None
        self._eps = _layers(self.cascade.kind, self.cascade)
        self._set_controller_info()

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Subscribe to STATUSTEXT, start the driver (for the whole session) and housekeeping."""
        loop = asyncio.get_running_loop()
        self._unsub = self.session.subscribe("STATUSTEXT", self._on_statustext)
        self._driver_task = loop.create_task(self._drive(), name="fxt-driver")
        self._tasks = [self._driver_task, loop.create_task(self._housekeeping(), name="fxt-housekeeping")]
        with self.board.lock:
            s = self.board.snap
            s.setpoint_mode = self.mode.value
            s.max_thrust_n = self.model.max_thrust_n
            s.autopilot_profile = self.profile.title
            if self.thrust_scale is not None:
                s.thrust_scale_source = self.thrust_scale.source
            s.max_payload_g = self.max_payload_g
            s.lockstep = self.lockstep

    async def probe_payload(self) -> None:
        """Learn whether the vehicle has SIM_PAYLOAD_G (and its value)."""
        if not self.payload_via_param:
            self.payload_supported = False
            return
        try:
            await self.session.param_get(PAYLOAD_PARAM, timeout_s=0.5, retries=2)
            self.payload_supported = True
        except (ParamTimeout, SessionClosed, RuntimeError):
            self.payload_supported = False

    async def stop(self) -> None:
        """Stop the driver and the housekeeping (no landing: see :meth:`land_and_disarm`)."""
        self._stopping = True
        if self.driver is not None:
            self.driver.stop()
        if self._driver_task is not None:
            with contextlib.suppress(Exception, asyncio.CancelledError):
                await asyncio.wait_for(asyncio.shield(self._driver_task), 3.0)
        for t in self._tasks:
            if not t.done():
                t.cancel()
        for t in self._tasks:
            with contextlib.suppress(BaseException):
                await t
        if self._unsub is not None:
            self._unsub()
        with contextlib.suppress(Exception):
            self._tick_housekeeping()  # the final state, for whoever reads the snapshot after
        self._stop_recording()
        if self.run is not None:
            self.run.log.close()

    # ------------------------------------------------------------------ state

    @property
    def controlling(self) -> bool:
        return self.phase in CONTROLLED

    @property
    def airborne(self) -> bool:
        st = self.session.state
        return (self.phase in CONTROLLED or self.phase is Phase.LANDING
                or (st.armed and st.landed_state in _IN_AIR_STATES))

    def _set_phase(self, phase: Phase) -> None:
        self.phase = phase
        self.changed.set()
        self.board.phase(phase, phase in CONTROLLED, self.airborne)

    def _check_epoch(self, epoch: int) -> None:
        """An action awaiting the vehicle gives up once land / emergency disarm superseded it."""
        if epoch != self._epoch:
            raise FlightError("cancelled by a later land or disarm command")

    def _event(self, level: str, text: str) -> None:
        self.board.event(level, text)

    def _say(self, text: str) -> None:
        if self.say is not None:
            self.say(text)

    # ------------------------------------------------------------------ the control period

    def _produce(self, t: float) -> bool:
        """One period (the driver's produce): never raises on expected conditions, never blocks."""
        self.t = t
        ph = self.phase
        if ph is Phase.IDLE:
            return True
        session = self.session
        sample = session.latest_sample
        if ph is Phase.LANDING:
            # The vehicle lands itself and ignores offboard setpoints outside OFFBOARD; in lockstep
            # these level zero-thrust ones only keep its clock running at lockstep speed.
            if self.lockstep:
                send_idle(session, self.mode, sample.yaw if sample is not None else 0.0, profile=self.profile)
            return True
        if ph is Phase.PRESTREAM or sample is None:
            if ph is Phase.PRESTREAM:
                send_idle(session, self.mode, sample.yaw if sample is not None else 0.0, profile=self.profile)
            return True
        if not self.lockstep and time.monotonic() - sample.rx_monotonic > STALE_SAMPLE_S:
            self._fail_control(f"no fresh telemetry for {STALE_SAMPLE_S:g} s: stopped sending setpoints")
            return True
        st = fill_state(self._st, sample)
        cascade = self.cascade
        if ph is Phase.TAKEOFF or ph is Phase.TRANSITION:
            if self._seg_t0 is None:
                self._seg_t0 = t  # a segment's time starts at its first period
            ts = t - self._seg_t0
            if ts >= self._seg_duration - 1e-9:
                then = self._seg_then
                if then is not None:
                    then(t)
                else:
                    self._enter_hover(self._seg_refs.sample(self._seg_duration))
                ph = self.phase
            else:
                ref = self._seg_refs.sample(ts)
        if ph is Phase.SCENARIO:
            run = self.run
            if run.t0 is None:
                run.t0 = t  # the scenario's first period is its t = offset_s
            ts = t - run.t0 + run.offset_s
            if ts >= run.scenario.duration_s - 1e-9:
                self._end_scenario()
                ph = self.phase
            else:
                # The period of gcs.offboard.OffboardController.tick, on the engine's one cascade.
                run.flown_s = ts
                if run.schedule and run.next_payload < len(run.schedule):
                    self._apply_payload_schedule(run, ts)
                ref = run.refs.sample(ts)
                sp = cascade.step(st, ref, self.dt)
                if not (abs(sp.e_h_m) < DIVERGED_ALTITUDE_ERROR_M) and ts >= run.metrics_from_s:
                    run.diverged = True  # also catches NaN
                    self._fail_control("altitude error beyond 3 m: diverged")
                    return True
                run.log.append(ts, ref, st, sp, run.payload_g)
        if ph is Phase.HOVER:
            ref = self._hold
        elif ph not in CONTROLLED:
            return True  # a transition above left control (e.g. failed)
        if ph is not Phase.SCENARIO:
            sp = cascade.step(st, ref, self.dt)
        self._ref = ref
        send_setpoint(session, self.mode, sp, profile=self.profile,
                      yaw_q_rad=self._yaw_q.step(st.yaw_rad, sp.yaw_rate_rad_s, self.dt))
        if self._switch_probe is not None:
            self._report_switch(sp)
        rec = self._rec_log
        if rec is not None:
            rec.append(t, ref, st, sp, self.board.payload_g)
        self.board.publish(t, ref, st, sp, self)
        return True

    def _apply_payload_schedule(self, run: _Run, ts: float) -> None:
        sched = run.schedule
        while run.next_payload < len(sched) and sched[run.next_payload][0] <= ts + 1e-9:
            grams = sched[run.next_payload][1]
            if self.payload_via_param:
                self.session.send_param_set_nowait(PAYLOAD_PARAM, grams)
            run.payload_g = grams
            run.next_payload += 1

    def _enter_hover(self, ref: Reference) -> None:
        self._hold = hold_reference(ref)
        self._seg_then = None
        self._set_phase(Phase.HOVER)

    def _start_segment(self, refs: ReferenceTrajectory, duration_s: float, phase: Phase,
                       then: Callable[[float], None] | None) -> None:
        self._seg_refs = refs
        self._seg_t0 = None  # set by the segment's first period
        self._seg_duration = duration_s
        self._seg_then = then
        self._set_phase(phase)

    def _begin_scenario(self, scenario: Scenario, offset_s: float, t0: float | None = None) -> None:
        if self.run is not None:
            self.run.log.close()
        # rows spill to disk (the CSV, or a temporary one): a long flight's memory stays flat
        self.run = _Run(scenario, ControlLog(self.scenario_csv, keep_rows=False), offset_s, t0)
        self.board.payload_g = self.run.payload_g
        self.board.scenario(scenario, offset_s)
        self._set_phase(Phase.SCENARIO)

    def _end_scenario(self) -> None:
        run = self.run
        run.done = True
        self.last_run = run
        self.run = None
        self._enter_hover(run.refs.sample(run.scenario.duration_s))
        self.board.scenario(None, 0.0, finished=True)
        self._event("info", f"scenario {run.scenario.name} finished; holding")
        run.log.flush()
        asyncio.get_running_loop().call_soon(self._report_metrics, run)

    def _report_metrics(self, run: _Run) -> None:
        async def report() -> None:
            from gcs.flight_metrics import compute_flight_metrics

            def metrics() -> dict:
                return compute_flight_metrics(run.log.columns(), run.scenario)

            try:
                m = await asyncio.get_running_loop().run_in_executor(None, metrics)
            except Exception as exc:  # noqa: BLE001 - a report, never a reason to stop
                self._event("warning", f"{run.scenario.name}: metrics failed: {exc}")
                return
            alt, yaw = m.get("altitude", {}), m.get("yaw", {})

            def mm(v):
                return "n/a" if v is None else f"{v * 1e3:.2f}"

            def deg(v):
                return "n/a" if v is None else f"{v:.2f}"

            self._event("info", f"{run.scenario.name}: altitude rms {mm(alt.get('rms_m'))} mm, max "
                                f"{mm(alt.get('max_abs_m'))} mm; yaw rms {deg(yaw.get('rms_deg'))} deg")

        if not self._stopping:
            self._tasks.append(asyncio.get_running_loop().create_task(report()))

    def _fail_control(self, reason: str) -> None:
        """Stop sending (the vehicle's offboard-loss failsafe takes over), record why."""
        was_airborne = self.phase in CONTROLLED
        self.failure = reason
        if self.run is not None:
            self.last_run = self.run
            self.run.log.flush()
            self.run = None
            self.board.scenario(None, 0.0)
        self._set_phase(Phase.IDLE)
        self._event("error", f"control stopped: {reason}")
        if self.land_on_failure and was_airborne and not self._stopping:
            self._tasks.append(asyncio.get_running_loop().create_task(self._land_after_failure()))

    async def _land_after_failure(self) -> None:
        with contextlib.suppress(Exception):
            if self.session.state.connected:
                res = await self.session.land()
                self._event("warning" if res.accepted else "error",
                            "LAND commanded after the failure" if res.accepted
                            else f"LAND after the failure refused ({res.result_name})")
                if res.accepted:
                    self._set_phase(Phase.LANDING)

    def _report_switch(self, sp: Setpoint) -> None:
        before = self._switch_probe
        self._switch_probe = None
        jump = sp.thrust_n - before
        self.last_switch_jump_n = jump
        self.board.switch_jump(jump)
        self._event("info", f"controller now {self.cascade.kind.value}: thrust {before:.4f} -> {sp.thrust_n:.4f} N "
                            f"({jump * 1e3:+.2f} mN)")

    # ------------------------------------------------------------------ driver and housekeeping

    def _make_driver(self, produce: Callable[[float], bool]):
        if self.lockstep:
            return LockstepDriver(self.session, produce, timeout_s=2.0)
        # A stall longer than this stops the stream (the vehicle's 1 s failsafe then acts); two periods,
        # the streamer's own default, aborted flights on a loaded VM's ordinary 10-30 ms hiccups.
        stall = self.driver_stall_timeout_s if self.driver_stall_timeout_s is not None else ENGINE_STALL_TIMEOUT_S
        session = self.session

        def last_arrival() -> float | None:  # phase-lock the deadlines to the telemetry's arrivals
            latest = session.latest_sample
            return latest.rx_monotonic if latest is not None else None

        return SetpointStreamer(produce, rate_hz=self.opts.rate_hz, stall_timeout_s=stall, phase_ref=last_arrival)

    async def _drive(self) -> None:
        """The one driver of the session; restarted after a failure when ``restart_driver``."""
        t_base = 0.0
        while not self._stopping:
            if t_base == 0.0:
                produce = self._produce
            else:
                def produce(t: float, _base=t_base, _produce=self._produce) -> bool:
                    return _produce(t + _base)  # flight time stays monotonic across restarts
            driver = self._make_driver(produce)
            self.driver = driver
            await driver.run()
            if self._stopping:
                return
            t_base = self.t + self.dt
            reason = driver.failed or driver.stop_reason
            if self.phase in CONTROLLED or self.phase is Phase.PRESTREAM:
                self._fail_control(f"setpoint stream stopped: {reason}")
            if not self.restart_driver:
                self.changed.set()
                return
            self.loop_restarts += 1
            if self.loop_restarts <= 3 or self.loop_restarts % 100 == 0:
                self._event("warning", f"control loop stopped ({reason}); restarting")
            with contextlib.suppress(Exception):
                await self.session.next_sample(1.0)
            await asyncio.sleep(0)

    @property
    def driver_running(self) -> bool:
        return self._driver_task is not None and not self._driver_task.done()

    def _on_statustext(self, msg) -> None:
        text = statustext_text(msg)
        self.statustexts.append(text)
        if "crash" in text.lower():
            self.crashed = True
        sev = getattr(msg, "severity", 6)
        self._event("error" if sev <= 3 else "warning" if sev == 4 else "info", f"vehicle: {text}")

    async def _housekeeping(self) -> None:
        period = 1.0 / HOUSEKEEPING_HZ
        if self.live_bounds:
            self._refresh_bounds()
        while True:
            with contextlib.suppress(Exception):
                self._tick_housekeeping()
            await asyncio.sleep(period)

    def _tick_housekeeping(self) -> None:
        now = time.monotonic()
        session = self.session
        st = session.state
        prev = self._prev
        # Vehicle state changes -> events.
        if prev["connected"] is not None and st.connected != prev["connected"]:
            self._event("info" if st.connected else "error", "link restored" if st.connected
                        else f"link lost: no HEARTBEAT for {session.link_timeout_s:g} s")
        if prev["armed"] is not None and st.armed != prev["armed"]:
            self._event("info", "armed" if st.armed else "disarmed")
        if prev["mode"] is not None and st.mode_name != prev["mode"]:
            self._event("info", f"mode {st.mode_name}")
        if prev["landed"] is not None and st.landed_state != prev["landed"]:
            self._event("info", f"landed state {st.landed_state}")
        prev.update(connected=st.connected, armed=st.armed, mode=st.mode_name, landed=st.landed_state)
        # Conditions that end our control.
        if self.phase in CONTROLLED:
            if not st.connected:
                self._fail_control("vehicle link lost: stopped sending setpoints")
            elif (self.offboard_confirmed and st.mode_name != self.profile.offboard_mode
                  and not self._landing_requested):
                self._fail_control(f"vehicle left {self.profile.offboard_mode} (now {st.mode_name})")
        if self.phase is Phase.LANDING and not st.armed:
            self._set_phase(Phase.IDLE)
        if self.live_bounds:
            self._refresh_bounds()
        self.board.housekeeping(self, now)

    def _refresh_bounds(self) -> None:
        payload = self.board.snap.payload_confirmed_g
        key = (self.cascade.kind, round(payload if payload is not None else 0.0, 3))
        if key == self._bounds_key:
            return
        self._bounds_key = key
        kind, grams = key
        cascade_gains, model = self.cascade.gains, self.model

        def compute() -> dict:
            from gcs.report import bounds_summary

            sc = scenario_from_dict({"name": "payload-on-board", "duration_s": 1.0, "start": "ground",
                                     "payload_schedule": [[0.0, grams]], "references": {}})
            return bounds_summary(kind, cascade_gains, model, sc)

        async def run() -> None:
            try:
                b = await asyncio.get_running_loop().run_in_executor(None, compute)
            except Exception as exc:  # noqa: BLE001
                b = {"message": f"bounds unavailable: {exc}"}
            if self._bounds_key == key:
                self.board.set_bounds(b)

        self._tasks.append(asyncio.get_running_loop().create_task(run()))
        self._tasks = [t for t in self._tasks if not t.done()]

    def _set_controller_info(self) -> None:
        kind = self.cascade.kind
        self._eps = _layers(kind, self.cascade)
        self.board.controller(kind.value, _gains_table(kind, self.cascade), self._eps)

    # ------------------------------------------------------------------ actions

    async def _wait_prestream(self) -> None:
        t_start = self.t
        self._set_phase(Phase.PRESTREAM)
        prestream_s = self.profile.prestream_s
        ok = await _wait_for(lambda: self.t - t_start >= prestream_s or not self.driver_running, 10.0)
        if not self.driver_running:
            raise FlightError(f"setpoint stream stopped: {self.driver.failed or self.driver.stop_reason}")
        if not ok:
            raise FlightError("could not stream setpoints before the mode switch")

    async def enter_offboard(self) -> None:
        """Reach the profile's offboard mode armed, and see the vehicle report it (FlightError).

        PX4: stream proof of life for ``prestream_s`` (> 1 s), arm, switch to OFFBOARD. ArduPilot
        (``mode_before_arming``): switch to GUIDED while disarmed, then arm with the pre-arm retry
        (its reasons shown as they come), then fly at once (it disarms itself 10 s after arming
        without a take-off). Idle setpoints stream meanwhile (the lockstep clock keeps running)."""
        session = self.session
        prof = self.profile
        off = prof.offboard_mode
        if self.phase in CONTROLLED:
            raise FlightError("already flying under the controller")
        if not session.state.connected:
            raise FlightError("no vehicle link")
        self.failure = None
        self._landing_requested = False
        self.offboard_confirmed = False
        self._yaw_q.reset()
        epoch = self._epoch
        try:
            if prof.mode_before_arming:
                self._set_phase(Phase.PRESTREAM)
                await self._switch_to_offboard(epoch)
                if not session.state.armed:
                    await self._arm_with_retry(epoch)
            else:
                await self._wait_prestream()
                self._check_epoch(epoch)
                if not session.state.armed:
                    res = await session.arm()
                    self._check_epoch(epoch)
                    if not res.accepted:
                        why = session.state.last_flag_text or (self.statustexts[-1] if self.statustexts else "")
                        raise FlightError(f"arm refused ({res.result_name}){': ' + why if why else ''}")
                    self._say("armed")
                await self._switch_to_offboard(epoch)
        except BaseException:
            if self.phase is Phase.PRESTREAM and epoch == self._epoch:
                self._set_phase(Phase.IDLE)
            raise
        if session.state.mode_name != off:
            raise FlightError(f"vehicle left {off} while arming (mode {session.state.mode_name})")
        self.offboard_confirmed = True

    async def _switch_to_offboard(self, epoch: int) -> None:
        session = self.session
        off = self.profile.offboard_mode
        if session.state.mode_name == off:
            return
        res = await session.start_offboard()
        self._check_epoch(epoch)
        if not res.accepted:
            raise FlightError(f"{off} mode rejected ({res.result_name})")
        if not await _wait_for(lambda: session.state.mode_name == off, OFFBOARD_WAIT_S):
            raise FlightError(f"vehicle did not report {off} (mode {session.state.mode_name})")
        self._check_epoch(epoch)
        self._say(f"mode {off}")

    async def _arm_with_retry(self, epoch: int) -> None:
        policy = self.profile.prearm

        def show(text: str) -> None:
            self._say(f"arming refused: {text} (retrying for up to {policy.deadline_s:g} s)")
            self._event("warning", f"arming refused: {text}")

        try:
            await self.session.arm_with_retry(policy, on_reason=show)
        except ArmingRefused as exc:
            raise FlightError(str(exc)) from None
        self._check_epoch(epoch)
        self._say("armed")

    def _on_ground_ready(self) -> str | None:
        """Why a flight cannot start from here (None: it can)."""
        st = self.session.state
        if self.phase in CONTROLLED:
            return None
        if self.phase is Phase.LANDING:
            return "landing: wait until the vehicle is on the ground"
        if self.phase is Phase.PRESTREAM:
            return "already preparing a flight"
        if st.armed and st.landed_state in _IN_AIR_STATES:
            return f"the vehicle is airborne under its own control (mode {st.mode_name}): land it first"
        return None

    def _current_pose_ref(self, h: float | None = None) -> Reference:
        s = self.session.latest_sample
        if s is None:
            return Reference(h=AxisRef(0.0 if h is None else h))
        return Reference(AxisRef(s.x), AxisRef(s.y), AxisRef(-s.z if h is None else h), AxisRef(s.yaw))

    async def arm(self) -> ActionResult:
        st = self.session.state
        if not st.connected:
            return ActionResult(False, "no vehicle link")
        if st.armed:
            return ActionResult(True, "already armed")
        res = await self.session.arm()
        if res.accepted:
            return ActionResult(True, "armed (take off within 10 s or the vehicle disarms)")
        why = st.last_flag_text or (self.statustexts[-1] if self.statustexts else "")
        return ActionResult(False, f"arm refused ({res.result_name}){': ' + why if why else ''}")

    async def takeoff(self, alt_m: float = HOVER_ALT_M) -> ActionResult:
        """Arm if needed, OFFBOARD, quintic climb to ``alt_m`` over TAKEOFF_S, then hover there."""
        if not (isinstance(alt_m, (int, float)) and math.isfinite(alt_m) and 0.2 <= alt_m <= 5.0):
            return ActionResult(False, f"take-off altitude must be in [0.2, 5] m, got {alt_m!r}")
        if self.phase in CONTROLLED:
            return ActionResult(False, f"already flying ({self.phase.value})")
        why = self._on_ground_ready()
        if why:
            return ActionResult(False, why)
        try:
            await self.enter_offboard()
        except FlightError as exc:
            return ActionResult(False, str(exc))
        start = self._current_pose_ref()
        target = Reference(start.x, start.y, AxisRef(float(alt_m)), start.yaw)
        refs = ReferenceTrajectory(x=_move(start.x.pos, start.x.pos, TAKEOFF_S),
                                   y=_move(start.y.pos, start.y.pos, TAKEOFF_S),
                                   h=_move(max(start.h.pos, 0.0), target.h.pos, TAKEOFF_S),
                                   yaw=_move(start.yaw.pos, start.yaw.pos, TAKEOFF_S))
        self.cascade.reset()
        self._start_segment(refs, TAKEOFF_S, Phase.TAKEOFF, None)
        return ActionResult(True, f"taking off to {alt_m:g} m")

    async def _set_payload_for(self, grams: float) -> str | None:
        """Make the emulator carry ``grams`` before a scenario; the error, or None."""
        if not self.payload_via_param or not self.payload_supported:
            return None
        confirmed = self.session.state.params.get(PAYLOAD_PARAM)
        if confirmed is not None and abs(confirmed - grams) < 1e-6:
            return None
        res = await self.set_payload(grams)
        return None if res.ok else res.message

    async def fly_from_ground(self, scenario: Scenario, *, announce: Callable[[], None] | None = None) -> None:
        """``fxt fly``'s flight: OFFBOARD from the ground, then the scenario from t = 0 (an air-start
        one after a climb to its h(0) and a settle), with fresh laws as ``fxt simulate`` starts
        them. FlightError if it cannot start."""
        why = self._on_ground_ready()
        if why or self.phase in CONTROLLED:
            raise FlightError(why or f"already flying ({self.phase.value})")
        err = await self._set_payload_for(scenario.payload_g_at(0.0))
        if err:
            raise FlightError(err)
        await self.enter_offboard()
        if announce is not None:
            announce()
        self.cascade.reset()
        if scenario.start == "air":
            climb = takeoff_scenario(scenario)

            def then(t: float) -> None:
                self.cascade.reset()  # an air start begins with fresh laws, as in fxt simulate
                self._begin_scenario(scenario, 0.0, t)

            self._start_segment(climb.references, climb.duration_s, Phase.TAKEOFF, then)
        else:
            self._begin_scenario(scenario, 0.0)

    async def start_scenario(self, scenario: Scenario | str) -> ActionResult:
        """Fly a scenario: from the ground as ``fxt fly`` does, or from the current hover (air-start
        ones at t = 0, ground-start ones at their metrics_from_s), after a transition; bumpless."""
        if isinstance(scenario, str):
            try:
                scenario = load_scenario(scenario)
            except ValueError as exc:
                return ActionResult(False, str(exc))
        if self.phase is Phase.TAKEOFF:
            return ActionResult(False, "taking off: start the scenario once hovering")
        if self.phase not in CONTROLLED:
            try:
                await self.fly_from_ground(scenario)
            except FlightError as exc:
                return ActionResult(False, str(exc))
            return ActionResult(True, f"flying {scenario.name} from the ground ({scenario.duration_s:g} s)")
        if self.phase is Phase.SCENARIO or self.phase is Phase.TRANSITION:
            self.stop_scenario()
        offset = 0.0 if scenario.start == "air" else scenario.metrics_from_s
        err = await self._set_payload_for(scenario.payload_g_at(offset))
        if err:
            return ActionResult(False, err)
        if self.phase is not Phase.HOVER:
            return ActionResult(False, f"no longer hovering ({self.phase.value})")
        target = scenario.references.sample(offset)
        start = self._hold
        duration = transition_time_s(start, target)

        def then(t: float) -> None:
            self._begin_scenario(scenario, offset, t)

        self._start_segment(move_references(start, target, duration), duration, Phase.TRANSITION, then)
        where = "t = 0" if offset == 0 else f"t = {offset:g} s (after its take-off)"
        return ActionResult(True, f"flying {scenario.name} from {where} after a {duration:.1f} s transition")

    def stop_scenario(self) -> ActionResult:
        """Hold at the current reference (positions), under the controller."""
        if self.phase not in (Phase.SCENARIO, Phase.TRANSITION):
            return ActionResult(False, "no scenario running")
        run = self.run
        if run is not None:
            run.log.flush()
            self.last_run = run
            self.run = None
            self.board.scenario(None, 0.0)
            msg = f"scenario {run.scenario.name} stopped at t = {run.flown_s:.2f} s; holding"
        else:
            msg = "transition stopped; holding"
        self._enter_hover(self._ref if self._ref is not None else self._hold)
        self._event("info", msg)
        return ActionResult(True, msg)

    def switch_controller(self, kind: ControllerKind | str | None = None) -> ActionResult:
        """Swap the altitude/yaw laws live (Cascade.switch_controller: bumpless). None toggles FxT <-> PID."""
        old = self.cascade.kind
        if kind is None:
            kind = ControllerKind.PID if old.is_fixed_time else self.fxt_kind
        try:
            kind = ControllerKind(kind)
        except ValueError:
            return ActionResult(False, f"unknown controller {kind!r}")
        if kind is old:
            return ActionResult(True, f"already flying {kind.value}")
        last = self.cascade.last_setpoint
        ref = self._ref if self._ref is not None else self._hold
        if self.phase in CONTROLLED and last is not None:
            self._switch_probe = last.thrust_n
        self.cascade.switch_controller(kind, self._st, ref)
        if kind.is_fixed_time:
            self.fxt_kind = kind
        self._set_controller_info()
        if self.live_bounds:
            self._refresh_bounds()
        return ActionResult(True, f"controller {old.value} -> {kind.value}")

    async def land(self) -> ActionResult:
        """Hold, then LAND while still streaming (OFFBOARD never rests on a stale setpoint); once
        accepted, stop sending: the vehicle lands itself."""
        st = self.session.state
        if self.phase is Phase.LANDING:
            return ActionResult(True, "already landing")
        self._epoch += 1
        if self.phase is Phase.PRESTREAM:
            self._set_phase(Phase.IDLE)
        if self.phase not in CONTROLLED and not (st.armed and st.landed_state in _IN_AIR_STATES):
            return ActionResult(True, "on the ground")
        if not st.connected:
            return ActionResult(False, "no vehicle link")
        if self.phase in (Phase.SCENARIO, Phase.TRANSITION):
            self.stop_scenario()
        elif self.phase is Phase.TAKEOFF:
            self._enter_hover(self._ref if self._ref is not None else self._hold)
        self._landing_requested = True
        res = await self.session.land()
        if not res.accepted:
            self._landing_requested = False
            return ActionResult(False, f"LAND refused ({res.result_name})")
        self._set_phase(Phase.LANDING)
        self._say("landing")
        return ActionResult(True, "landing")

    async def land_and_disarm(self, *, airborne: bool = True, timeout_s: float = LAND_TIMEOUT_S) -> bool:
        """Land (when ``airborne``), wait for the vehicle to be on the ground and disarmed (disarming it
        there if it does not itself). True when disarmed."""
        session = self.session
        with contextlib.suppress(Exception):
            if airborne and session.state.connected:
                await self.land()
        if self.phase is not Phase.LANDING:
            self._set_phase(Phase.IDLE)
        if not session.state.connected:
            return not session.state.armed
        with contextlib.suppress(Exception):
            if session.state.armed:
                landed = await _wait_for(lambda: not session.state.armed or session.state.landed_state == "ON_GROUND",
                                         timeout_s, poll_s=0.05)
                if landed and session.state.armed:
                    await _wait_for(lambda: not session.state.armed, 3.0, poll_s=0.05)
                if session.state.armed and session.state.landed_state == "ON_GROUND":
                    await session.disarm()
        if self.phase is Phase.LANDING and not session.state.armed:
            self._set_phase(Phase.IDLE)
        self._say(f"{'disarmed' if not session.state.armed else 'still armed!'} ({session.state.landed_state})")
        return not session.state.armed

    async def emergency_disarm(self) -> ActionResult:
        """Force disarm at once (MAV_CMD_COMPONENT_ARM_DISARM with 21196): the motors stop."""
        self._epoch += 1
        if self.run is not None:
            self.last_run = self.run
            self.run.log.flush()
            self.run = None
            self.board.scenario(None, 0.0)
        self._set_phase(Phase.IDLE)
        self._event("error", "EMERGENCY DISARM (forced)")
        if not self.session.state.connected:
            return ActionResult(False, "no vehicle link: cannot disarm")
        res = await self.session.disarm(force=True)
        return ActionResult(res.accepted, "disarmed (forced)" if res.accepted
                            else f"forced disarm refused ({res.result_name})")

    async def set_payload(self, grams: Any) -> ActionResult:
        """Validated (nothing sent on bad input), written, shown only once the vehicle echoes it."""
        try:
            grams = parse_payload_g(grams, self.max_payload_g)
        except ValueError as exc:
            return ActionResult(False, str(exc))
        if not self.payload_supported:
            return ActionResult(False, f"the vehicle has no {PAYLOAD_PARAM} parameter: its payload is physical")
        if not self.session.state.connected:
            return ActionResult(False, "no vehicle link")
        self.payload_pending_g = grams
        try:
            got = await self.session.param_set(PAYLOAD_PARAM, grams, timeout_s=0.5, retries=3)
        except ParamRejected as exc:
            return ActionResult(False, f"vehicle refused {grams:g} g"
                                + (f": {exc.reason_statustext}" if exc.reason_statustext else f" (kept {exc.got:g} g)"))
        except ParamTimeout:
            return ActionResult(False, f"no confirmation from the vehicle for {grams:g} g")
        except (SessionClosed, RuntimeError, ValueError) as exc:
            return ActionResult(False, f"payload not set: {exc}")
        finally:
            self.payload_pending_g = None
        self.board.payload_g = got
        if self.run is not None:
            self.run.payload_g = got
        self._event("info", f"payload {got:g} g confirmed by the vehicle")
        return ActionResult(True, f"payload {got:g} g confirmed")

    def set_recording(self, on: bool | None = None) -> ActionResult:
        """Record ``DIR/tui-<time>/flight.tlog`` (every frame) and ``control.csv`` (every period)."""
        if on is None:
            on = self._rec_log is None
        if not on:
            if self._rec_log is None:
                return ActionResult(True, "not recording")
            where = self.recording_dir
            self._stop_recording()
            self._event("info", f"recording stopped: {where}")
            return ActionResult(True, f"recording saved in {where}")
        if self._rec_log is not None:
            return ActionResult(True, f"already recording to {self.recording_dir}")
        base = self.opts.log_dir or "fxt-logs"
        stamp = time.strftime("%Y%m%d-%H%M%S")
        path = os.path.join(base, f"tui-{stamp}")
        n = 1
        while os.path.exists(path):
            n += 1
            path = os.path.join(base, f"tui-{stamp}-{n}")
        try:
            os.makedirs(path)
            tlog = TlogWriter(os.path.join(path, "flight.tlog"))
            rec = ControlLog(os.path.join(path, "control.csv"), keep_rows=False)
        except OSError as exc:
            return ActionResult(False, f"cannot record in {path}: {exc}")
        self._rec_tlog, self._rec_log, self.recording_dir = tlog, rec, path
        self.session.endpoint.tap = tlog.tap
        self.board.recording(True, path)
        self._event("info", f"recording to {path}")
        return ActionResult(True, f"recording to {path}")

    def _stop_recording(self) -> None:
        if self._rec_tlog is not None:
            if self.session.endpoint.tap == self._rec_tlog.tap:
                self.session.endpoint.tap = None
            self._rec_tlog.close()
        if self._rec_log is not None:
            self._rec_log.close()
        self._rec_tlog = self._rec_log = None
        self.board.recording(False, self.recording_dir)

    async def wait_scenario_end(self) -> None:
        """Until the scenario in flight ends (return) or the flight fails (FlightError)."""
        session = self.session
        lost = asyncio.ensure_future(session.link_lost.wait())
        try:
            while True:
                if self.failure:
                    raise FlightError(self.failure)
                if lost.done() or not session.state.connected:
                    raise FlightError("vehicle link lost: stopped sending setpoints")
                if not self.driver_running:
                    d = self.driver
                    raise FlightError(f"setpoint stream stopped: {d.failed or d.stop_reason}")
                if self.last_run is not None and self.last_run.done and self.run is None \
                        and self.phase is Phase.HOVER:
                    return
                if self.phase not in CONTROLLED:
                    raise FlightError(f"control ended ({self.phase.value})")
                self.changed.clear()
                changed = asyncio.ensure_future(self.changed.wait())
                try:
                    await asyncio.wait({changed, lost}, timeout=0.25, return_when=asyncio.FIRST_COMPLETED)
                finally:
                    changed.cancel()
        finally:
            lost.cancel()


class _Board:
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

    def publish(self, t: float, ref: Reference, st: StateEstimate, sp: Setpoint, core: FlightCore) -> None:
        """One control period's values (hot path: attribute stores under an uncontended lock)."""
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
            run = core.run
            if run is not None and run.t0 is not None:
                s.scenario_t_s = t - run.t0 + run.offset_s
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

    def housekeeping(self, core: FlightCore, now: float) -> None:
        """Vehicle, link and loop fields (10 Hz; rates over about 1 s)."""
        session = core.session
        st = session.state
        ls = session.stats
        t0, rx0, tx0, n0 = core._rate_mark
        dt = now - t0
        rates = None
        if dt >= 1.0:
            rates = ((ls.rx_msgs - rx0) / dt, (ls.tx_msgs - tx0) / dt, (session.sample_count - n0) / dt)
            core._rate_mark = (now, ls.rx_msgs, ls.tx_msgs, session.sample_count)
        driver = core.driver
        with self.lock:
            s = self.snap
            s.phase = core.phase.value
            s.controlling = core.phase in CONTROLLED
            s.airborne = core.airborne
            s.connected = st.connected
            s.system_id = st.system_id
            s.heartbeat_age_s = st.heartbeat_age_s(now)
            s.armed = st.armed
            s.mode = st.mode_name
            s.landed_state = st.landed_state
            s.rx_msgs = ls.rx_msgs
            s.tx_msgs = ls.tx_msgs
            s.lost = ls.lost
            s.loss_pct = ls.loss_pct()
            s.bad_frames = ls.bad_frames
            s.signing = bool(session.endpoint.signing_enabled)
            s.signing_rejected = ls.signing_rejected
            s.unsigned_rejected = ls.unsigned_rejected
            s.refused_setpoints = session.refused_setpoints
            if rates is not None:
                s.rx_rate_hz, s.tx_rate_hz, s.sample_rate_hz = rates
                s.loop_rate_hz = rates[2] if core.lockstep else (1.0 / core.dt if core.driver_running else 0.0)
            s.loop_missed = getattr(driver, "missed", getattr(driver, "skipped_samples", 0)) if driver else 0
            s.loop_restarts = core.loop_restarts
            s.payload_supported = core.payload_supported
            s.payload_confirmed_g = st.params.get(PAYLOAD_PARAM) if core.payload_supported else None
            s.payload_pending_g = core.payload_pending_g
            if not s.controlling:
                # Not flying under the controller: show the telemetry, no references.
                s.h_m, s.vh_m_s, s.yaw_rad, s.x_m, s.y_m = -st.z, -st.vz, st.yaw, st.x, st.y
                s.roll_rad, s.pitch_rad = st.roll, st.pitch
                s.h_ref_m = s.yaw_ref_rad = s.x_ref_m = s.y_ref_m = _NAN
                s.e_h_m = s.e_yaw_rad = s.e_x_m = s.e_y_m = _NAN
                s.s_h = s.s_yaw = _NAN
                s.thrust_n = s.thrust_norm = s.roll_sp_rad = s.pitch_sp_rad = s.yaw_rate_sp_rad_s = _NAN
                s.torque_roll_nm = s.torque_pitch_nm = s.torque_yaw_nm = _NAN
                s.t_s = core.t
                self._history(core.t, s)


# ------------------------------------------------------------------ the threaded engine


class _EventLogHandler(logging.Handler):
    """Python logging (warnings of link/, gcs/) -> the engine's event log, not the terminal."""

    def __init__(self, board: _Board) -> None:
        super().__init__(logging.WARNING)
        self.board = board

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.board.event("error" if record.levelno >= logging.ERROR else "warning",
                             f"{record.name}: {record.getMessage()}")
        except Exception:  # noqa: BLE001 - logging must never raise
            pass


class FlightEngine:
    """A :class:`FlightCore` in a background thread with its own asyncio loop (for the dashboard).

    ``start()`` returns at once; the snapshot's ``status`` tells the connection's progress
    ("waiting for vehicle", "connected", "error"). Commands return concurrent futures of
    :class:`ActionResult` (``asyncio.wrap_future`` to await them in another loop). ``close()``
    lands first when the vehicle is airborne (``land=True``), then stops everything it started.

    ``switch_interval_s``: the interpreter's GIL switch interval while the engine runs. Python's
    default is 5 ms: a thread holding the GIL (the UI rendering) delays a waking control period by
    up to that at every hand-over, and the loop then stalls (gcs.tui.bench measured > 100 ms with
    the TUI); 0.1 ms measured best of 0.5 / 0.2 / 0.1 ms. None leaves it alone.
    """

    def __init__(self, opts: FlightOptions, *, switch_interval_s: float | None = 0.0001,
                 capture_logging: bool = False) -> None:
        self.opts = opts
        self.switch_interval_s = switch_interval_s
        self.capture_logging = capture_logging
        self.board = _Board()
        self.max_payload_g = max_payload_g()
        self.core: FlightCore | None = None
        self.link: VehicleLink | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._closing: asyncio.Event | None = None
        self._close_land = True
        self._ready = threading.Event()
        self._done = threading.Event()
        self._old_switch: float | None = None
        self._log_handler: _EventLogHandler | None = None
        self._sim_log = None
        self.error: str | None = None
        with self.board.lock:
            s = self.board.snap
            s.sim = opts.sim or opts.sim_in_process
            s.lockstep = opts.lockstep
            s.controller = opts.controller
            s.setpoint_mode = opts.setpoint
            s.max_payload_g = self.max_payload_g

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> "FlightEngine":
        if self._thread is not None:
            raise RuntimeError("FlightEngine already started")
        if self.switch_interval_s is not None:
            self._old_switch = sys.getswitchinterval()
            sys.setswitchinterval(self.switch_interval_s)
        if self.capture_logging:
            self._log_handler = _EventLogHandler(self.board)
            logging.getLogger().addHandler(self._log_handler)
        self._thread = threading.Thread(target=self._thread_main, name="fxt-engine", daemon=True)
        self._thread.start()
        self._ready.wait(10.0)
        return self

    def _thread_main(self) -> None:
        loop = asyncio.new_event_loop()
        self.loop = loop
        asyncio.set_event_loop(loop)
        self._closing = asyncio.Event()
        self._ready.set()
        try:
            loop.run_until_complete(self._main())
        except BaseException as exc:  # noqa: BLE001 - reported in the snapshot
            self._status("error", f"{type(exc).__name__}: {exc}")
        finally:
            with contextlib.suppress(Exception):
                loop.run_until_complete(loop.shutdown_asyncgens())
                loop.run_until_complete(loop.shutdown_default_executor())
            loop.close()
            self._done.set()

    def _status(self, status: str, detail: str = "") -> None:
        if status == "error":
            self.error = detail
        with self.board.lock:
            self.board.snap.status = status
            self.board.snap.detail = detail
        if status == "error":
            self.board.event("error", detail)

    async def _main(self) -> None:
        opts = self.opts
        sim_err = None
        if opts.sim and not opts.sim_in_process:
            import tempfile

            # The emulator's own output must not land on the dashboard's terminal.
            self._sim_log = sim_err = tempfile.TemporaryFile()
        try:
            async with open_vehicle_link(opts, sim_stdout=subprocess.DEVNULL if sim_err else None,
                                         sim_stderr=sim_err) as link:
                self.link = link
                with self.board.lock:
                    self.board.snap.url = link.url
                session = link.session
                await self._wait_vehicle(link)
                if self._closing.is_set():
                    return
                say = lambda text: self.board.event("info", text)  # noqa: E731
                try:
                    setup = await prepare_vehicle(session, opts, say)
                    saved = await apply_flight_params(session, setup.profile, say)
                except (ValueError, RuntimeError, ParamTimeout, ParamRejected) as exc:
                    self._status("error", str(exc))
                    return
                core = FlightCore(session, opts, setup.model, payload_via_param=setup.is_emulator,
                                  restart_driver=True, land_on_failure=True, live_bounds=True,
                                  driver_stall_timeout_s=ENGINE_STALL_TIMEOUT_S, board=self.board,
                                  max_payload_g_value=self.max_payload_g, thrust_scale=setup.scale)
                try:
                    await core.probe_payload()
                    core.start()
                    self.core = core
                    st = session.state
                    self._status("connected", f"vehicle {st.system_id} ({setup.profile.title}, type "
                                              f"{st.vehicle_type}) on {link.url}")
                    self.board.event("info", f"vehicle {st.system_id} found on {link.url} (mode {st.mode_name})")
                    watch = asyncio.ensure_future(self._watch_sim(link))
                    await self._closing.wait()
                    watch.cancel()
                    with contextlib.suppress(Exception):
                        if self._close_land and (core.airborne or session.state.armed):
                            self.board.event("warning", "closing: landing first")
                            await core.land_and_disarm(airborne=core.airborne)
                    await core.stop()
                finally:
                    with contextlib.suppress(Exception):
                        await restore_flight_params(session, saved, say)
        except OSError as exc:
            self._status("error", f"cannot open {opts.connect_url}: {exc}")
        finally:
            if self.error is None:
                self._status("closed")
            if self._sim_log is not None:
                self._sim_log.close()

    async def _wait_vehicle(self, link: VehicleLink) -> None:
        """Wait for the vehicle's HEARTBEAT (for ever: it may be powered later), closing aside."""
        self._status("waiting for vehicle", f"on {link.url}")
        t0 = time.monotonic()
        while not self._closing.is_set():
            try:
                await link.session.wait_vehicle(0.5)
                return
            except VehicleTimeout:
                if link.proc is not None and link.proc.poll() is not None:
                    raise FlightError(f"the bundled emulator exited with status {link.proc.returncode}"
                                      f"{self._sim_tail()}") from None
                self._status("waiting for vehicle", f"on {link.url} ({time.monotonic() - t0:.0f} s)")

    async def _watch_sim(self, link: VehicleLink) -> None:
        while link.proc is not None:
            await asyncio.sleep(0.5)
            if link.proc.poll() is not None:
                self.board.event("error", f"the bundled emulator exited with status {link.proc.returncode}"
                                          f"{self._sim_tail()}")
                return

    def _sim_tail(self) -> str:
        f = self._sim_log
        if f is None:
            return ""
        with contextlib.suppress(Exception):
            f.seek(0)
            tail = f.read()[-400:].decode(errors="replace").strip()
            if tail:
                return f": {tail}"
        return ""

    def close(self, *, land: bool = True, timeout_s: float = LAND_TIMEOUT_S + 30.0) -> None:
        """Land first (when ``land`` and airborne), stop the loop, the emulator, the thread."""
        if self._thread is None:
            return
        self._close_land = land
        if self.loop is not None and not self._done.is_set():
            with contextlib.suppress(RuntimeError):
                self.loop.call_soon_threadsafe(self._closing.set)
        self._done.wait(timeout_s)
        self._thread.join(1.0)
        if self._old_switch is not None:
            sys.setswitchinterval(self._old_switch)
            self._old_switch = None
        if self._log_handler is not None:
            logging.getLogger().removeHandler(self._log_handler)
            self._log_handler = None

    async def aclose(self, *, land: bool = True) -> None:
        await asyncio.to_thread(self.close, land=land)

    @property
    def closed(self) -> bool:
        return self._done.is_set()

    # ------------------------------------------------------------------ reading

    def snapshot(self) -> EngineSnapshot:
        """A copy of the latest values (cheap; call at 10-20 Hz)."""
        with self.board.lock:
            return copy.copy(self.board.snap)

    def history(self) -> dict[str, list[float]]:
        """The decimated series of HISTORY_KEYS (10 Hz, last 60 s of flight time), oldest first."""
        with self.board.lock:
            return {k: list(v) for k, v in self.board.hist.items()}

    def drain_events(self) -> list[EngineEvent]:
        """Events since the last call, oldest first."""
        with self.board.lock:
            out = list(self.board.events)
            self.board.events.clear()
        return out

    def wait_until(self, predicate: Callable[[EngineSnapshot], bool], timeout_s: float, poll_s: float = 0.02) -> bool:
        """Poll the snapshot until ``predicate`` holds (blocking; for scripts and tests)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate(self.snapshot()):
                return True
            time.sleep(poll_s)
        return predicate(self.snapshot())

    # ------------------------------------------------------------------ commands

    def _done_future(self, result: ActionResult) -> concurrent.futures.Future:
        fut: concurrent.futures.Future = concurrent.futures.Future()
        fut.set_result(result)
        return fut

    def submit(self, action: Callable[[FlightCore], Awaitable[ActionResult] | ActionResult]) -> concurrent.futures.Future:
        """Run ``action(core)`` in the engine's loop; a future of its ActionResult (an error
        becomes ``ActionResult(False, ...)``)."""
        if self.loop is None or self._done.is_set() or self._closing is None or self._closing.is_set():
            return self._done_future(ActionResult(False, "the engine is not running"))

        async def run() -> ActionResult:
            core = self.core
            if core is None:
                return ActionResult(False, "not connected to a vehicle yet")
            try:
                res = action(core)
                if asyncio.iscoroutine(res) or isinstance(res, asyncio.Future):
                    res = await res
                return res if isinstance(res, ActionResult) else ActionResult(True, str(res))
            except Exception as exc:  # noqa: BLE001 - reported to the operator
                log.exception("engine action failed")
                return ActionResult(False, f"{type(exc).__name__}: {exc}")

        try:
            return asyncio.run_coroutine_threadsafe(run(), self.loop)
        except RuntimeError:
            return self._done_future(ActionResult(False, "the engine is not running"))

    def call(self, fn: Callable[[FlightCore], Any]) -> concurrent.futures.Future:
        """Run a plain function of the core in the engine's loop (between control periods)."""
        async def run():
            return fn(self.core)

        return asyncio.run_coroutine_threadsafe(run(), self.loop)

    def arm(self) -> concurrent.futures.Future:
        return self.submit(lambda c: c.arm())

    def takeoff(self, alt_m: float = HOVER_ALT_M) -> concurrent.futures.Future:
        return self.submit(lambda c: c.takeoff(alt_m))

    def start_scenario(self, scenario: Scenario | str) -> concurrent.futures.Future:
        return self.submit(lambda c: c.start_scenario(scenario))

    def stop_scenario(self) -> concurrent.futures.Future:
        return self.submit(lambda c: c.stop_scenario())

    def switch_controller(self, kind: str | None = None) -> concurrent.futures.Future:
        return self.submit(lambda c: c.switch_controller(kind))

    def land(self) -> concurrent.futures.Future:
        return self.submit(lambda c: c.land())

    def emergency_disarm(self) -> concurrent.futures.Future:
        return self.submit(lambda c: c.emergency_disarm())

    def set_recording(self, on: bool | None = None) -> concurrent.futures.Future:
        return self.submit(lambda c: c.set_recording(on))

    def set_payload(self, value: Any) -> concurrent.futures.Future:
        """Validate here (bad input: a done future with the message, nothing queued, nothing sent),
        then write SIM_PAYLOAD_G and wait for the vehicle's confirmation."""
        try:
            grams = parse_payload_g(value, self.max_payload_g)
        except ValueError as exc:
            return self._done_future(ActionResult(False, str(exc)))
        return self.submit(lambda c: c.set_payload(grams))

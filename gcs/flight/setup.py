"""Preparing a connected vehicle for a flight: its autopilot profile, telemetry, thrust scale,
the flight parameters (written, then restored), and the signing key."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import os
from dataclasses import dataclass
from typing import Callable

from controllers.cascade import CascadeGains
from controllers.model import NominalModel
from controllers.tuning import PRESETS, VehicleTuning
from controllers.types import SetpointMode
from gcs.flight.options import FlightOptions
from link.profiles import AutopilotProfile, ThrustScale, UnsupportedSetup, thrust_scale
from link.session import ParamTimeout, SavedParam, VehicleSession
from link.transport import SigningConfig


THRUST_PARAM = "SIM_THR_MAX_N"  # the bundled emulator's collective thrust at full throttle, N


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


@dataclass
class VehicleSetup:
    """What :func:`prepare_vehicle` learnt: the profile (and why), the controller's nominal model
    with the vehicle's thrust scale, and whether the vehicle is the bundled emulator."""

    profile: AutopilotProfile
    reason: str
    model: NominalModel
    scale: ThrustScale
    is_emulator: bool
    tuning: VehicleTuning = PRESETS["mambo"]
    telemetry_rate_hz: float | None = None  # state samples per second measured after the requests

    def gains(self, opts: FlightOptions) -> CascadeGains:
        """The cascade's gains for this vehicle: the tuning's, under the flight's thrust ceiling."""
        return dataclasses.replace(self.tuning.gains(), thrust_ceiling_norm=float(opts.thrust_ceiling))

    def report(self) -> dict:
        """The ``vehicle`` block of ``fxt fly --json``."""
        return {
            "autopilot_profile": self.profile.name, "profile_reason": self.reason,
            "max_thrust_n": self.scale.max_thrust_n, "thrust_scale_source": self.scale.source,
            "offboard_mode": self.profile.offboard_mode, "setpoint_timeout_param": self.profile.setpoint_timeout_param,
            "tuning": self.tuning.as_dict(), "telemetry_rate_hz": self.telemetry_rate_hz,
        }


def load_tuning(spec: str) -> VehicleTuning:
    """A tuning by preset name or from a JSON file (ValueError with a message for the user)."""
    if spec in PRESETS:
        return PRESETS[spec]
    if not os.path.isfile(spec):
        raise ValueError(f"--tuning: no preset or file {spec!r} (presets: {', '.join(sorted(PRESETS))})")
    try:
        with open(spec, encoding="utf-8") as f:
            text = f.read(100_000)
        data = json.loads(text)
    except (OSError, ValueError) as exc:
        raise ValueError(f"--tuning {spec}: {exc}") from None
    return VehicleTuning.from_mapping(data, spec)


def auto_tuning(profile: AutopilotProfile, is_emulator: bool, nominal_airframe: bool = True) -> VehicleTuning:
    """The tuning for a vehicle nobody named: the bundled emulator's Mambo (behind its PX4 or
    ArduPilot personality), else the SITL-identified preset of its autopilot (a real airframe needs
    its own: identify it with ``fxt ident`` and pass a tuning file). The emulator flying another
    airframe than the Mambo (``fxt sim --vehicle px4-sih``) gets its autopilot's SITL preset."""
    mambo = is_emulator and nominal_airframe
    if profile.name == "ardupilot":
        return PRESETS["mambo-ardupilot" if mambo else "arducopter-sitl"]
    return PRESETS["mambo" if mambo else "px4-sih"]


async def measure_sample_rate(session: VehicleSession, window_s: float = 1.0) -> float:
    """State samples per second over ``window_s`` (the rate the control loop can act on)."""
    n0 = session.sample_count
    await asyncio.sleep(window_s)
    return (session.sample_count - n0) / window_s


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
    tuning = auto_tuning(profile, is_emulator, scale.nominal_airframe) if opts.tuning == "auto" else load_tuning(opts.tuning)
    say(f"tuning {tuning.name}: {tuning.source}")
    rate = None
    if not opts.lockstep and session.sample_count:
        # lockstep: the vehicle's clock only runs on our setpoints, there is no rate to measure yet
        rate = await measure_sample_rate(session)
        slow = "  (slower than the control loop: periods without a new sample hold the last setpoint)" \
            if rate < 0.95 * opts.rate_hz else ""
        say(f"telemetry: {rate:.0f} state samples/s (control rate {opts.rate_hz:g} Hz){slow}")
    for src in sorted(session.state.other_gcs):
        say(f"note: another ground station is on this link (system {src[0]}, component {src[1]}): "
            f"it can command the vehicle too; the flight stops if it sends setpoints or takes over")
    say(f"if setpoints stop: {profile.failsafe}")
    return VehicleSetup(profile, reason, model, scale, is_emulator, tuning, rate)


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


def signing_config(key_file: str | None):
    """MAVLink 2 signing from a key file (64 hex chars or 32 raw bytes), with the outgoing timestamp
    persisted beside it so a restart after more than 60 s still links. None: signing off."""
    if not key_file:
        return None

    return SigningConfig.from_key_file(key_file, timestamp_file=key_file + ".gcs-timestamp")

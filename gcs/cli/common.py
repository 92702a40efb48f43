"""What the commands share: the usage error, argparse value types, flag groups (argparse
``parents=``) and the one translation of parsed flags into typed options."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from dataclasses import replace

from controllers.cascade import ControllerKind
from controllers.types import SetpointMode
from gcs.flight.options import FlightOptions, check_control_rate
from gcs.flight.payload import max_payload_g
from gcs.flight.summary import format_summary
from gcs.scenarios import Scenario, load_scenario, parse_payload_schedule
from link.transport import SigningConfig, parse_url
from link.transport.signing import key_file_mode_warning
from sim_vehicle.cli import (  # the project's one set of argparse value types
    finite_float,
    parse_payloads,
    nonnegative_float,
    nonnegative_int,
    positive_float,
    positive_int,
)
from sim_vehicle.params import NoiseConfig, SimConfig

__all__ = ["UsageError", "CONTROLLERS", "SETPOINT_MODES", "finite_float", "nonnegative_float", "nonnegative_int",
           "positive_float", "positive_int", "flight_flags", "link_flags", "scenario_from_args",
           "check_link_args", "check_log_dir", "control_rate_from_args", "sim_config_from_args", "options_from_args",
           "print_summary"]

CONTROLLERS = tuple(k.value for k in ControllerKind)
SETPOINT_MODES = tuple(m.value for m in SetpointMode)
DEFAULT_CONNECT = "udpin:0.0.0.0:14540"


class UsageError(Exception):
    """A flag value that is well-formed for argparse but wrong for the job (exit 2)."""


def flight_flags() -> argparse.ArgumentParser:
    """Flags shared by ``simulate`` and ``fly``: what to fly and with which controller."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--scenario", default="paper-30g",
                   help="built-in scenario name or path to a scenario .json (default: paper-30g); "
                        "`fxt scenarios` lists them")
    p.add_argument("--controller", choices=CONTROLLERS, default="fxt",
                   help="altitude/yaw law (default: fxt = fixed-time SMC with a sat boundary layer)")
    p.add_argument("--setpoint", choices=SETPOINT_MODES, default="attitude",
                   help="attitude: SET_ATTITUDE_TARGET with body yaw rate (default); torque: normalised torques")
    p.add_argument("--payload-g", type=parse_payloads, default=None, metavar="G|G0,G1,...",
                   help="payload on board from take-off, grams (overrides the scenario's); a fleet flight "
                        "(fly --vehicles N) takes one per vehicle, e.g. 0,10,20,30")
    p.add_argument("--payload-schedule", default=None, metavar="T:G,T:G",
                   help="payload G grams from time T s, e.g. '0:0,5:30' (replaces the scenario's schedule)")
    p.add_argument("--duration", type=positive_float, default=None, help="flight duration, s (default: the scenario's)")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="random seed of noise and gusts (default 0)")
    p.add_argument("--noise", type=nonnegative_float, default=0.0,
                   help="sensor noise scale: 1.0 = 3 mm / 0.03 m/s / 0.2 deg / 0.5 deg/s std (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object with the metrics")
    return p


def rate_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rate", type=positive_float, default=200.0, help="control rate, Hz (default 200)")


def link_flags() -> argparse.ArgumentParser:
    """Flags shared by ``fly`` and ``tui``: how to reach the vehicle (or the bundled emulator)."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--connect", default=DEFAULT_CONNECT, metavar="URL",
                   help="vehicle connection (pymavlink syntax: udpin:0.0.0.0:14540 (default), udpout:HOST:PORT, "
                        "tcp:HOST:PORT, tcpin:..., or a serial device with --baud)")
    p.add_argument("--baud", type=int, default=None, help="serial baud rate")
    p.add_argument("--sim", action="store_true",
                   help="start the bundled emulator on loopback and fly it (the dashboard then offers payload "
                        "presets and a drop)")
    p.add_argument("--lockstep", action="store_true",
                   help="with --sim: one control period per telemetry sample (faster than real time, deterministic)")
    p.add_argument("--signing-key-file", default=None, metavar="FILE",
                   help="MAVLink 2 signing key (64 hex characters or 32 raw bytes): sign everything sent and "
                        "reject unsigned or badly signed telemetry; with --sim the emulator uses the same key")
    p.add_argument("--signing-key-raw", action="store_true",
                   help="the key file is exactly 32 raw bytes, even if they look like hex characters (without "
                        "this flag a 32-character hex-looking file is refused as ambiguous)")
    rate_flag(p)
    return p


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """Load the scenario and apply --payload-g, --payload-schedule and --duration (UsageError on bad values)."""
    try:
        scenario = load_scenario(args.scenario)
    except (ValueError, OSError) as exc:
        raise UsageError(str(exc)) from None
    max_g = max_payload_g()
    schedule = list(scenario.payload_schedule)
    if args.payload_schedule is not None:
        try:
            schedule = list(parse_payload_schedule(args.payload_schedule))
        except ValueError as exc:
            raise UsageError(f"--payload-schedule: {exc}") from None
    payloads = args.payload_g
    if payloads is not None:
        if len(payloads) > 1 and int(getattr(args, "vehicles", 1) or 1) == 1:
            raise UsageError(f"--payload-g: {len(payloads)} values for one vehicle (a list needs fly --vehicles N)")
        for g in payloads:
            if g > max_g:
                raise UsageError(f"payload {g:g} g exceeds the vehicle's limit of {max_g:g} g")
        schedule = [(t, g) for t, g in schedule if t > 0.0]
        schedule.insert(0, (0.0, payloads[0]))
    for t, g in schedule:
        if g > max_g:
            raise UsageError(f"payload {g:g} g exceeds the vehicle's limit of {max_g:g} g")
    changes = {"payload_schedule": tuple(schedule)}
    if args.duration is not None:
        changes["duration_s"] = args.duration
    try:
        return replace(scenario, **changes)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def control_rate_from_args(args: argparse.Namespace) -> int:
    """--rate as whole Hz dividing the physics rate (UsageError otherwise)."""
    try:
        return check_control_rate(args.rate)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def check_link_args(args: argparse.Namespace) -> None:
    """The link flags shared by ``fly`` and ``tui`` (UsageError on a bad value or combination):
    --lockstep needs --sim, --connect must parse, --rate must divide the physics rate, the signing
    key file must be readable and valid."""
    if args.lockstep and not args.sim:
        raise UsageError("--lockstep needs --sim (a real vehicle runs in real time)")
    if not args.sim:
        try:
            parse_url(args.connect, args.baud)
        except ValueError as exc:
            raise UsageError(f"--connect: {exc}") from None
    control_rate_from_args(args)
    if args.signing_key_raw and not args.signing_key_file:
        raise UsageError("--signing-key-raw needs --signing-key-file")
    if args.signing_key_file:
        try:
            SigningConfig.from_key_file(args.signing_key_file, raw=args.signing_key_raw)
        except (OSError, ValueError) as exc:
            raise UsageError(f"--signing-key-file: {exc}") from None
        warn_key_file_mode(args.signing_key_file)


_mode_warned: set[str] = set()


def warn_key_file_mode(path: str) -> None:
    """On stderr, once per file and process: the key file is readable by its group or by everyone."""
    warning = key_file_mode_warning(path)
    if warning and os.path.realpath(path) not in _mode_warned:
        _mode_warned.add(os.path.realpath(path))
        print(f"fxt: {warning}", file=sys.stderr)


def check_log_dir(path: str) -> None:
    """``--log DIR`` must name a directory this process can create files in (UsageError naming DIR
    otherwise: DIR is a file, under a file, in /proc, read-only ...). Checked by writing and removing a
    probe file; directories created for the probe are removed again, so a refused DIR changes nothing."""
    created: list[str] = []
    try:
        missing, parent = [], os.path.abspath(path)
        while not os.path.isdir(parent):
            if os.path.lexists(parent):
                kind = "is not a directory" if parent == os.path.abspath(path) else f"is under a file ({parent})"
                raise UsageError(f"--log {path}: {kind}")
            missing.append(parent)
            parent = os.path.dirname(parent)
        for d in reversed(missing):
            os.mkdir(d)
            created.append(d)
        with tempfile.TemporaryFile(dir=path, prefix=".fxt-probe-"):
            pass
    except OSError as exc:
        raise UsageError(f"--log {path}: cannot write there: {exc.strerror or exc}") from None
    finally:
        for d in reversed(created):
            try:
                os.rmdir(d)
            except OSError:
                pass


def sim_config_from_args(args: argparse.Namespace) -> SimConfig:
    """The in-process emulator's configuration of ``fxt simulate`` (--seed, --noise, --rate)."""
    noise = NoiseConfig.scaled(args.noise) if args.noise > 0 else NoiseConfig()
    return SimConfig(seed=args.seed, noise=noise, control_rate_hz=control_rate_from_args(args))


def options_from_args(args: argparse.Namespace, **extra) -> FlightOptions:
    """FlightOptions from the link and control flags of ``fly`` / ``tui`` (checked first: UsageError);
    ``extra``: the command's own options (``verbose``, ``autopilot`` ...)."""
    check_link_args(args)
    if args.log:
        check_log_dir(args.log)
    if args.signing_key_raw and args.sim:  # the bundled emulator reads the same file the same way
        extra["sim_extra_args"] = (*extra.get("sim_extra_args", ()), "--signing-key-raw")
    return FlightOptions(connect_url=args.connect, sim=args.sim, lockstep=args.lockstep,
                         controller=args.controller, setpoint=args.setpoint, rate_hz=args.rate, seed=args.seed,
                         noise=args.noise, log_dir=args.log, baud=args.baud,
                         signing_key_file=args.signing_key_file, **extra)


def print_summary(summary: dict, as_json: bool, *notes: str) -> None:
    """A flight's summary on stdout: one JSON object (``--json``), or the readable form and ``notes``."""
    if as_json:
        print(json.dumps(summary, indent=2, allow_nan=False))
        return
    print(format_summary(summary))
    for note in notes:
        print(note)

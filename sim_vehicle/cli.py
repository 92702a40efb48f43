"""``fxt sim`` / ``python -m sim_vehicle``: run the MAVLink vehicle emulator.

``add_sim_arguments(parser)`` adds the flags, ``run_sim(args)`` runs until Ctrl-C / SIGTERM / the
``--duration`` and returns the exit status (0 ok, 1 runtime failure such as a port in use, 2 bad
usage). ``config_from_args(args)`` builds the ``SimServerConfig`` (for ``fxt fly --sim`` in the same
process: ``SimServer(config_from_args(args))`` with ``await start()`` / ``await stop()``), and
``start_sim_subprocess(argv)`` starts the emulator as a child process. ``--personality ardupilot``
makes it an ArduPilot Copter (``--arming-delay S``: EKF ready after S s of sim time).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import subprocess
import sys
from typing import Sequence

from sim_vehicle.params import VEHICLE_PRESETS

__all__ = ["add_sim_arguments", "run_sim", "config_from_args", "fleet_config_from_args", "start_sim_subprocess",
           "parse_wind", "parse_noise", "NOISE_UNIT", "EXIT_OK", "EXIT_FAILED", "EXIT_USAGE"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2

# --noise 1.0 means these standard deviations (m, m/s, rad, rad/s), as `fxt simulate --noise`.
NOISE_UNIT = (0.003, 0.03, math.radians(0.2), math.radians(0.5))


def finite_float(text: str) -> float:
    """argparse type: a finite float (the project's CLIs share these value types)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def positive_float(text: str) -> float:
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return value


def nonnegative_float(text: str) -> float:
    value = finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


def nonnegative_int(text: str) -> int:
    value = integer(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def positive_int(text: str) -> int:
    value = integer(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be an integer > 0, got {text!r}")
    return value


def _rate(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value <= 0 or 1000 % value != 0:
        raise argparse.ArgumentTypeError(
            f"must divide the 1000 Hz physics rate (e.g. 100, 200, 250, 500), got {text!r}")
    return value


def parse_wind(text: str) -> tuple[float, float, float]:
    """'N,E[,D]' mean wind (m/s, NED; (2, 0) blows towards the north)."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) not in (2, 3):
        raise argparse.ArgumentTypeError(f"expected 'N,E' or 'N,E,D' in m/s, got {text!r}")
    values = [finite_float(p) for p in parts]
    if any(abs(v) > 10.0 for v in values[:2]) or (len(values) == 3 and abs(values[2]) > 5.0):
        raise argparse.ArgumentTypeError(f"wind must be within 10 m/s (N, E) and 5 m/s (D), got {text!r}")
    return (values[0], values[1], values[2] if len(values) == 3 else 0.0)


def parse_estimate_fault(text: str) -> tuple[float, float]:
    """``T:ROLL_DEG`` -> (T s, roll rad): T >= 0, |ROLL_DEG| <= 180."""
    parts = str(text).split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        at_s, roll_deg = float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected T:ROLL_DEG (e.g. 8:-45), got {text!r}") from None
    if not (math.isfinite(at_s) and at_s >= 0 and math.isfinite(roll_deg) and abs(roll_deg) <= 180):
        raise argparse.ArgumentTypeError(f"T must be >= 0 s and ROLL_DEG within +-180, got {text!r}")
    return at_s, math.radians(roll_deg)


def parse_noise(text: str) -> tuple[float, float, float, float]:
    """A scale of NOISE_UNIT ('1.0' = 3 mm, 0.03 m/s, 0.2 deg, 0.5 deg/s) or four stds
    'pos,vel,att,rate' in m, m/s, rad, rad/s."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) == 1:
        k = nonnegative_float(parts[0])
        return tuple(k * u for u in NOISE_UNIT)  # type: ignore[return-value]
    if len(parts) == 4:
        values = tuple(nonnegative_float(p) for p in parts)
        return values  # type: ignore[return-value]
    raise argparse.ArgumentTypeError(f"expected a scale or 'pos,vel,att,rate' standard deviations, got {text!r}")


def parse_home(text: str) -> tuple[float, float, float]:
    """'LAT,LON[,ALT]' home (deg, deg, m AMSL; ALT default 488 m, PX4 SITL's)."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) not in (2, 3):
        raise argparse.ArgumentTypeError(f"expected 'LAT,LON' or 'LAT,LON,ALT' (deg, deg, m), got {text!r}")
    lat, lon = finite_float(parts[0]), finite_float(parts[1])
    alt = finite_float(parts[2]) if len(parts) == 3 else 488.0
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and -500.0 <= alt <= 9000.0):
        raise argparse.ArgumentTypeError(f"home must be lat -90..90, lon -180..180, alt -500..9000 m, got {text!r}")
    return lat, lon, alt


def parse_payloads(text: str) -> tuple[float, ...]:
    """'G' or 'G0,G1,...' payloads in grams (each finite, >= 0)."""
    parts = [p.strip() for p in str(text).split(",")]
    if not all(parts):
        raise argparse.ArgumentTypeError(f"expected grams, or a comma-separated list of grams, got {text!r}")
    return tuple(nonnegative_float(p) for p in parts)


def add_sim_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``fxt sim``."""
    g = parser.add_argument_group("links")
    g.add_argument("--mavlink", default="udpout:127.0.0.1:14540", metavar="URL",
                   help="offboard/API link (default udpout:127.0.0.1:14540, like PX4 SITL; "
                        "udpin:0.0.0.0:14540 to listen, tcpin:..., tcp:..., or a serial device)")
    g.add_argument("--gcs", default=None, metavar="URL",
                   help="optional second link for a ground station, e.g. udpout:127.0.0.1:14550")
    g.add_argument("--baud", type=int, default=None, help="serial baud rate (default 115200)")
    g.add_argument("--signing-key-file", "--signing-key", dest="signing_key", default=None, metavar="FILE",
                   help="MAVLink 2 signing key file (64 hex characters or 32 raw bytes): sign and require "
                        "signatures on every link")
    g.add_argument("--signing-key-raw", action="store_true",
                   help="the key file is exactly 32 raw bytes, even if they look like hex characters")
    a = parser.add_argument_group("autopilot personality")
    a.add_argument("--vehicle", choices=VEHICLE_PRESETS, default="mambo",
                   help="the emulated airframe: mambo (69 g Parrot-Mambo model, default), px4-sih (PX4 SITL's "
                        "1 kg SIH quadrotor)")
    a.add_argument("--personality", choices=("px4", "ardupilot"), default="px4",
                   help="which autopilot to behave like (default px4): PX4 (HEARTBEAT autopilot 12, OFFBOARD, "
                        "streams unprompted, bytewise parameters) or ArduPilot Copter (autopilot 3, GUIDED, "
                        "telemetry only on SET_MESSAGE_INTERVAL, GUID_OPTIONS thrust semantics, C-cast parameters, "
                        "arming refused until the EKF is ready)")
    a.add_argument("--arming-delay", type=nonnegative_float, default=None, metavar="S",
                   help="with --personality ardupilot: seconds of simulated time after boot until the EKF has a "
                        "position and arming is allowed (default 3; ArduPilot's SITL needs 35-45)")
    v = parser.add_argument_group("vehicle and world")
    v.add_argument("--payload-g", type=parse_payloads, default=(0.0,), metavar="G|G0,G1,...",
                   help="payload on board at start, grams (default 0; the SIM_PAYLOAD_G parameter changes it in "
                        "flight); with --vehicles N one value for all or one per vehicle, e.g. 0,10,20,30")
    v.add_argument("--seed", type=integer, default=0, help="seed of the noise and gust streams (default 0)")
    v.add_argument("--wind", type=parse_wind, default=(0.0, 0.0, 0.0), metavar="N,E[,D]",
                   help="mean wind in m/s, NED (default calm)")
    v.add_argument("--gust-std", type=nonnegative_float, default=0.0, metavar="M_S",
                   help="gust standard deviation per axis, m/s (default 0)")
    v.add_argument("--noise", type=parse_noise, default=(0.0, 0.0, 0.0, 0.0), metavar="SCALE|P,V,A,R",
                   help="sensor noise: a scale (1.0 = 3 mm, 0.03 m/s, 0.2 deg, 0.5 deg/s std) or four stds "
                        "in m, m/s, rad, rad/s (default 0)")
    v.add_argument("--estimate-fault", type=parse_estimate_fault, default=None, metavar="T:ROLL_DEG",
                   help="from sim time T s on, report an attitude ROLL_DEG of roll off the true one while the "
                        "vehicle flies level (telemetry and flight log only), as PX4 SITL's estimator was seen "
                        "to fail: for testing a client's estimate checks (default off)")
    v.add_argument("--home", type=parse_home, default=None, metavar="LAT,LON[,ALT]",
                   help="geodetic home of the NED origin (GPS, GLOBAL_POSITION_INT, HOME_POSITION; "
                        "default PX4 SITL's 47.397742,8.545594,488)")
    f = parser.add_argument_group("several vehicles (PX4 SITL multi-instance conventions)")
    f.add_argument("--vehicles", type=positive_int, default=1, metavar="N",
                   help="emulate N vehicles in this process (default 1): vehicle i has system id 1+i and its "
                        "offboard link on --mavlink's port + i (14540+i); --gcs is one link carrying them all")
    f.add_argument("--instance", type=nonnegative_int, default=0, metavar="I",
                   help="the first vehicle is instance I (default 0): system id I+1, port + I, as px4 -i I")
    f.add_argument("--spawn-spacing", type=nonnegative_float, default=2.0, metavar="M",
                   help="vehicles spawn on a line to the east, M m apart (default 2); each local frame's "
                        "origin is its spawn point, its geodetic home shifted accordingly")
    f.add_argument("--spawn", default=None, metavar="JSON|FILE",
                   help="spawn positions instead: a JSON list (or a file holding it) of [N, E] or [N, E, D] in m, "
                        "one per vehicle, e.g. '[[0,0],[0,3],[3,0]]'")
    f.add_argument("--collision-radius", type=nonnegative_float, default=0.0, metavar="M",
                   help="report two vehicles closer than M m (not both on the ground) as a collision in "
                        "STATUSTEXT (default 0: off)")
    lg = parser.add_argument_group("flight logs (served over MAVLink's log protocol)")
    lg.add_argument("--flight-logs", default=None, metavar="DIR",
                    help="keep each armed period's flight log (a MAVLink .tlog of what the vehicle sends a ground "
                         "station, not a ULog) as DIR/YYYY-MM-DD/HH_MM_SS.tlog and serve DIR's logs, earlier runs' "
                         "too (default: in memory, this run's only); with --vehicles N, DIR/vehicle-S")
    lg.add_argument("--flight-log-cap-mb", type=nonnegative_float, default=16.0, metavar="MB",
                    help="at most MB MiB of flight logs in memory in all, or per log file (default 16: ~3 h armed; "
                         "0: record none)")
    t = parser.add_argument_group("time")
    t.add_argument("--speed", type=positive_float, default=1.0,
                   help="real-time factor of the paced clock (default 1.0)")
    t.add_argument("--lockstep", action="store_true",
                   help="advance one control period per received setpoint (free-runs after 0.5 s without)")
    t.add_argument("--rate", type=_rate, default=200, help="control (telemetry) rate, Hz (default 200)")
    t.add_argument("--duration", type=positive_float, default=None, metavar="S",
                   help="stop after S seconds of simulated time (default: run until Ctrl-C)")
    parser.add_argument("--quiet", action="store_true", help="print nothing but errors")


def config_from_args(args: argparse.Namespace):
    """The SimServerConfig of parsed ``fxt sim`` flags (ValueError with a clear message)."""
    from link.transport import SigningConfig, parse_url
    from sim_vehicle.mavlink_server import SimServerConfig
    from sim_vehicle.params import NoiseConfig, SimConfig, VehicleParams, WindConfig

    vehicle = VehicleParams.preset(getattr(args, "vehicle", "mambo") or "mambo")
    payloads = _payloads_g(args, vehicle)
    if len(payloads) > 1:
        raise ValueError(f"--payload-g: {len(payloads)} values for one vehicle (a list needs --vehicles)")
    payload_g = payloads[0]
    baud = getattr(args, "baud", None)
    mav_url = getattr(args, "mavlink", "udpout:127.0.0.1:14540")
    gcs_url = getattr(args, "gcs", None)
    for flag, url in (("--mavlink", mav_url), ("--gcs", gcs_url)):
        if url is not None:
            try:
                parse_url(url, baud)
            except ValueError as exc:
                raise ValueError(f"{flag}: {exc}") from None
    pos, vel, att, rate = getattr(args, "noise", (0.0, 0.0, 0.0, 0.0))
    wind = WindConfig(tuple(getattr(args, "wind", (0.0, 0.0, 0.0))), float(getattr(args, "gust_std", 0.0)))
    sim = SimConfig(control_rate_hz=int(getattr(args, "rate", 200)),
                    noise=NoiseConfig(pos, vel, att, rate), wind=wind, seed=int(getattr(args, "seed", 0)))
    personality = getattr(args, "personality", "px4") or "px4"
    arming_delay = getattr(args, "arming_delay", None)
    if arming_delay is not None and personality != "ardupilot":
        raise ValueError("--arming-delay is for --personality ardupilot (the PX4 personality arms at once)")
    signing = None
    key_file = getattr(args, "signing_key", None)
    if key_file:
        try:
            # the outgoing timestamp is persisted beside the key, so a restart after > 60 s still links
            signing = SigningConfig.from_key_file(key_file, timestamp_file=key_file + ".sim-timestamp",
                                                  raw=bool(getattr(args, "signing_key_raw", False)))
        except (OSError, ValueError) as exc:
            raise ValueError(f"--signing-key: {exc}") from None
    cap_mb = float(getattr(args, "flight_log_cap_mb", 16.0))
    return SimServerConfig(
        flight_log_dir=getattr(args, "flight_logs", None) or None,
        flight_log_cap_bytes=0 if cap_mb == 0 else max(1024, int(cap_mb * 1024 * 1024)),
        mavlink_url=mav_url, gcs_url=gcs_url, vehicle=vehicle, sim=sim, payload_kg=payload_g * 1e-3,
        speed=float(getattr(args, "speed", 1.0)), lockstep=bool(getattr(args, "lockstep", False)),
        duration_s=getattr(args, "duration", None), signing=signing, personality=personality,
        arming_delay_s=3.0 if arming_delay is None else float(arming_delay),
        estimate_fault=getattr(args, "estimate_fault", None),
        **_home_fields(getattr(args, "home", None)),
    )


def _payloads_g(args: argparse.Namespace, vehicle) -> tuple[float, ...]:
    raw = getattr(args, "payload_g", (0.0,))
    payloads = tuple(raw) if isinstance(raw, (tuple, list)) else (float(raw or 0.0),)
    max_g = vehicle.max_payload_kg * 1e3
    for g in payloads:
        if not 0.0 <= g <= max_g:
            raise ValueError(f"--payload-g must be in [0, {max_g:g}] g, got {g:g}")
    return payloads


def fleet_config_from_args(args: argparse.Namespace):
    """The FleetConfig of ``fxt sim --vehicles N`` / ``--instance I`` (ValueError with a clear message):
    vehicle i is instance I + i (system id I+i+1, --mavlink's port + I + i), --payload-g one value or one per
    vehicle, spawn on a --spawn-spacing line or at --spawn, one shared --gcs link."""
    from sim_vehicle.fleet import fleet_config, parse_spawn
    from sim_vehicle.params import VehicleParams

    n = int(getattr(args, "vehicles", 1) or 1)
    vehicle = VehicleParams.preset(getattr(args, "vehicle", "mambo") or "mambo")
    payloads = _payloads_g(args, vehicle)
    if len(payloads) not in (1, n):
        raise ValueError(f"--payload-g: {len(payloads)} values for {n} vehicles (give one value, or one per vehicle)")
    if len(payloads) == 1:
        payloads = payloads * n
    single = argparse.Namespace(**{**vars(args), "payload_g": (payloads[0],), "gcs": None})
    base = config_from_args(single)
    spawn = None
    if getattr(args, "spawn", None):
        spawn = parse_spawn(args.spawn)
        if len(spawn) != n:
            raise ValueError(f"--spawn: {len(spawn)} positions for {n} vehicles (one per vehicle)")
    gcs = getattr(args, "gcs", None)
    return fleet_config(base, n, instance=int(getattr(args, "instance", 0) or 0),
                        payloads_kg=[g * 1e-3 for g in payloads], spawn_ned=spawn,
                        spacing_m=float(getattr(args, "spawn_spacing", 2.0)), gcs_url=gcs,
                        collision_radius_m=float(getattr(args, "collision_radius", 0.0) or 0.0))


def _is_fleet(args: argparse.Namespace) -> bool:
    return (int(getattr(args, "vehicles", 1) or 1) > 1 or int(getattr(args, "instance", 0) or 0) > 0
            or bool(getattr(args, "spawn", None)) or float(getattr(args, "collision_radius", 0.0) or 0.0) > 0)


def _home_fields(home: tuple[float, float, float] | None) -> dict[str, float]:
    if home is None:
        return {}
    return {"home_lat_deg": home[0], "home_lon_deg": home[1], "home_alt_m": home[2]}


def _print_event(event) -> None:
    print(f"[{event.t_s:9.3f} s] {event.severity.name:<8s} {event.text}", flush=True)


def run_sim(args: argparse.Namespace) -> int:
    """Run the emulator until Ctrl-C / SIGTERM / --duration; the exit status."""
    fleet = _is_fleet(args)
    try:
        config = fleet_config_from_args(args) if fleet else config_from_args(args)
    except ValueError as exc:
        print(f"fxt sim: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    from link.transport.signing import key_file_mode_warning

    quiet = bool(getattr(args, "quiet", False))
    warning = key_file_mode_warning(args.signing_key) if getattr(args, "signing_key", None) else None
    if warning and not quiet:  # quiet: started by fxt fly/tui --sim, which already warned about the same file
        print(f"fxt sim: {warning}", file=sys.stderr)
    try:
        return asyncio.run(_main_fleet(config, quiet) if fleet else _main(config, quiet))
    except OSError as exc:
        print(f"fxt sim: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:  # Ctrl-C before the signal handlers were installed
        return EXIT_OK


async def _main(config, quiet: bool) -> int:
    from sim_vehicle.mavlink_server import serve

    def banner(server) -> None:
        if quiet:
            return
        links = ", ".join(f"{link.ep.url} (local {_addr(link.ep.local_address)})" for link in server.links)
        mode = "lockstep" if config.lockstep else f"real time x{config.speed:g}"
        who = ("ArduPilot-Copter-like quadrotor, EKF ready after "
               f"{config.arming_delay_s:g} s" if config.personality == "ardupilot" else "PX4-like quadrotor")
        print(f"fxt sim: vehicle 1/1 ({who}) on {links}; payload {config.payload_kg * 1e3:g} g; "
              f"{mode} at {config.sim.control_rate_hz} Hz", flush=True)

    server = await serve(config, on_event=None if quiet else _print_event, on_started=banner)
    if not quiet:
        c = server.counters
        print(f"fxt sim: stopped at t = {server.vehicle.t_s:.3f} s sim ({c['ticks']} periods, "
              f"{c['setpoints']} setpoints, {c['setpoints_invalid']} invalid, {c['commands']} commands)",
              flush=True)
    return EXIT_OK


async def _main_fleet(config, quiet: bool) -> int:
    from sim_vehicle.fleet import serve_fleet

    def banner(fleet) -> None:
        if quiet:
            return
        first = config.vehicles[0]
        mode = "lockstep" if first.lockstep else f"real time x{first.speed:g}"
        who = "ArduPilot-Copter-like" if first.personality == "ardupilot" else "PX4-like"
        gcs = (f"; GCS link {fleet.gcs_endpoint.url} (local {_addr(fleet.gcs_endpoint.local_address)}) "
               f"carries all" if fleet.gcs_endpoint is not None else "")
        collide = (f"; collisions reported within {config.collision_radius_m:g} m"
                   if config.collision_radius_m > 0 else "")
        print(f"fxt sim: {len(fleet)} {who} vehicles, {mode} at {first.sim.control_rate_hz} Hz{gcs}{collide}",
              flush=True)
        for s, (n, e, d) in zip(fleet.servers, config.spawn_ned):
            c = s.config
            print(f"fxt sim:   vehicle {c.system_id}/{c.component_id} on {s.links[0].ep.url} "
                  f"(local {_addr(s.links[0].ep.local_address)}); payload {c.payload_kg * 1e3:g} g; "
                  f"spawn N {n:g} E {e:g} D {d:g} m", flush=True)

    def on_event(server, event) -> None:
        print(f"[{event.t_s:9.3f} s] vehicle {server.config.system_id}: {event.severity.name:<8s} {event.text}",
              flush=True)

    fleet = await serve_fleet(config, on_event=None if quiet else on_event, on_started=banner)
    if not quiet:
        for s in fleet.servers:
            c = s.counters
            print(f"fxt sim: vehicle {s.config.system_id} stopped at t = {s.vehicle.t_s:.3f} s sim ({c['ticks']} "
                  f"periods, {c['setpoints']} setpoints, {c['commands']} commands, {c['overruns']} overruns, "
                  f"{c['collisions']} collisions)", flush=True)
    return EXIT_OK


def _addr(addr) -> str:
    return "?" if addr is None else f"{addr[0]}:{addr[1]}"


def start_sim_subprocess(argv: Sequence[str] = (), **popen_kwargs) -> subprocess.Popen:
    """Start ``python -m sim_vehicle ARGV`` with this interpreter (e.g. ``["--mavlink",
    "udpout:127.0.0.1:14540", "--lockstep", "--quiet"]``). Stop it with ``proc.terminate()``
    (SIGTERM: clean shutdown) and ``proc.wait()``."""
    cmd = [sys.executable, "-m", "sim_vehicle", *[str(a) for a in argv]]
    return subprocess.Popen(cmd, **popen_kwargs)

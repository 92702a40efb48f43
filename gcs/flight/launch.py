"""Opening the link of a flight: the session (and its .tlog), and the bundled emulator when asked,
started from a typed :class:`~gcs.flight.options.LaunchConfig`: in process from its server config
directly, as a subprocess from argv (built only here, at the process boundary)."""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import subprocess
from dataclasses import dataclass
from typing import Any, Callable

from gcs.flight.options import FlightOptions, LaunchConfig
from gcs.flight.options import Personality
from gcs.flight.setup import signing_config
from gcs.tlog import TlogWriter
from link.session import VehicleSession
from link.transport import SigningConfig
from sim_vehicle.cli import start_sim_subprocess
from sim_vehicle.mavlink_server import SimServer, SimServerConfig
from sim_vehicle.params import NoiseConfig, SimConfig, VehicleParams


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sim_argv(launch: LaunchConfig) -> list[str]:
    """The bundled emulator's command line (``fxt sim`` flags) for ``launch``."""
    argv = ["--mavlink", f"udpout:127.0.0.1:{launch.port}", "--payload-g", f"{launch.payload_g:g}",
            "--seed", str(launch.seed), "--rate", str(int(launch.rate_hz)), "--quiet"]
    if launch.noise > 0:
        argv += ["--noise", f"{launch.noise:g}"]
    if launch.lockstep:
        argv.append("--lockstep")
    if launch.signing_key_file:
        argv += ["--signing-key", launch.signing_key_file]
    if launch.personality is not Personality.PX4:
        argv += ["--personality", launch.personality.value]
    if launch.arming_delay_s is not None:
        argv += ["--arming-delay", f"{launch.arming_delay_s:g}"]
    return argv + list(launch.extra_args)


def server_config(launch: LaunchConfig) -> SimServerConfig:
    """The in-process emulator's configuration: the same vehicle :func:`sim_argv` describes."""
    if launch.extra_args:
        raise ValueError("extra emulator flags apply to the subprocess emulator only")
    vehicle = VehicleParams.mambo()
    max_g = vehicle.max_payload_kg * 1e3
    if not 0.0 <= launch.payload_g <= max_g:
        raise ValueError(f"payload must be in [0, {max_g:g}] g, got {launch.payload_g:g}")
    noise = NoiseConfig.scaled(launch.noise) if launch.noise > 0 else NoiseConfig()
    signing = None
    if launch.signing_key_file:
        signing = SigningConfig.from_key_file(launch.signing_key_file,
                                              timestamp_file=launch.signing_key_file + ".sim-timestamp")
    extra = {} if launch.arming_delay_s is None else {"arming_delay_s": launch.arming_delay_s}
    return SimServerConfig(
        mavlink_url=f"udpout:127.0.0.1:{launch.port}", vehicle=vehicle,
        sim=SimConfig(control_rate_hz=int(launch.rate_hz), noise=noise, seed=launch.seed),
        payload_kg=launch.payload_g * 1e-3, lockstep=launch.lockstep, signing=signing,
        personality=launch.personality.value, **extra)


@dataclass
class VehicleLink:
    """What :func:`open_vehicle_link` opened: the session, and the emulator it started if any."""

    session: VehicleSession
    url: str
    proc: subprocess.Popen | None = None
    server: Any = None  # sim_vehicle.mavlink_server.SimServer when in process
    tlog: TlogWriter | None = None


async def _start_emulator(link: VehicleLink, opts: FlightOptions, launch: LaunchConfig,
                          say: Callable[[str], None] | None, sim_stdout, sim_stderr) -> None:
    if opts.sim_in_process:
        link.server = SimServer(server_config(launch))
        await link.server.start()
        if say:
            say(f"started the bundled emulator in process -> {link.url}")
        return
    link.proc = start_sim_subprocess(sim_argv(launch), stdin=subprocess.DEVNULL, stdout=sim_stdout,
                                     stderr=sim_stderr)
    if say:
        say(f"started the bundled emulator (pid {link.proc.pid}) -> {link.url}")


async def _close_link(link: VehicleLink) -> None:
    with contextlib.suppress(Exception):
        await link.session.close()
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


@contextlib.asynccontextmanager
async def open_vehicle_link(opts: FlightOptions, *, sim_payload_g: float = 0.0,
                            say: Callable[[str], None] | None = None, sim_stdout=None, sim_stderr=None):
    """Open the session (and ``DIR/flight.tlog`` with ``opts.log_dir``), start the bundled emulator
    when asked (subprocess, or in process) with ``sim_payload_g`` grams on board, yield a
    :class:`VehicleLink`; always clean up."""
    url = opts.connect_url
    if opts.launches_emulator:
        url = f"udpin:127.0.0.1:{free_udp_port()}"
    session = VehicleSession(url, baud=opts.baud, signing=signing_config(opts.signing_key_file),
                             target_system=opts.target_system)
    link = VehicleLink(session, url)
    try:
        await session.start()
        if opts.log_dir:
            os.makedirs(opts.log_dir, exist_ok=True)
            link.tlog = TlogWriter(os.path.join(opts.log_dir, "flight.tlog"))
            session.endpoint.tap = link.tlog.tap
        if opts.launches_emulator:
            launch = opts.launch(session.endpoint.local_address[1], sim_payload_g)
            await _start_emulator(link, opts, launch, say, sim_stdout, sim_stderr)
        yield link
    finally:
        await _close_link(link)

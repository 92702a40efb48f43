"""``fxt fly``: the headless offboard application over MAVLink.

The flight: wait for the vehicle, stream setpoints before the mode switch (PX4 needs a stream for
> 1 s), arm, switch to OFFBOARD, take off under the controller, fly the scenario, land, disarm.
Ctrl-C at any point lands first. The control period itself is ``gcs.offboard.OffboardController``,
the same code ``fxt simulate`` runs; pacing is ``link.streamer`` (absolute deadlines in real time,
or one setpoint per telemetry sample in lockstep).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from controllers.cascade import ControllerKind
from controllers.model import NominalModel
from controllers.types import SetpointMode, StateEstimate
from gcs.control_log import ControlLog
from gcs.flight_metrics import compute_flight_metrics
from gcs.offboard import OffboardController
from gcs.report import bounds_summary, format_summary
from gcs.scenarios import Scenario, scenario_from_dict
from gcs.simulate import SimulationResult
from gcs.tlog import TlogWriter
from link.session import VehicleSession, VehicleTimeout
from link.streamer import LockstepDriver, SetpointStreamer

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130

PRESTREAM_S = 1.2  # PX4 enables OFFBOARD only after > 1 s of setpoints
TAKEOFF_S = 3.0  # quintic climb to the scenario's first reference (air-start scenarios)
TAKEOFF_SETTLE_S = 2.0
STALE_SAMPLE_S = 0.5  # no fresh telemetry for this long while flying -> stop sending, fail
LAND_TIMEOUT_S = 60.0


class FlightError(Exception):
    """The flight could not go on (no vehicle, arm refused, mode rejected, link lost...)."""


@dataclass
class FlightOptions:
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


@dataclass
class _Phase:
    name: str = "prestream"  # prestream -> takeoff -> fly -> hold -> done
    t_start: float = 0.0


@dataclass
class FlightOutcome:
    result: SimulationResult
    exit_code: int
    reason: str = ""
    events: list[str] = field(default_factory=list)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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


def _fill_state(st: StateEstimate, s) -> StateEstimate:
    st.x_m, st.y_m, st.z_m = s.x, s.y, s.z
    st.vx_m_s, st.vy_m_s, st.vz_m_s = s.vx, s.vy, s.vz
    st.roll_rad, st.pitch_rad, st.yaw_rad = s.roll, s.pitch, s.yaw
    st.p_rad_s, st.q_rad_s, st.r_rad_s = s.p, s.q, s.r
    return st


class Flight:
    """One offboard flight of a scenario against a connected vehicle session."""

    def __init__(self, session: VehicleSession, scenario: Scenario, opts: FlightOptions,
                 model: NominalModel, *, payload_via_param: bool) -> None:
        self.session = session
        self.scenario = scenario
        self.opts = opts
        self.model = model
        self.payload_via_param = payload_via_param
        self.mode = SetpointMode(opts.setpoint)
        self.kind = ControllerKind(opts.controller)
        csv_path = os.path.join(opts.log_dir, "control.csv") if opts.log_dir else None
        self.log = ControlLog(csv_path)
        self.ctl = OffboardController(scenario, model=model, kind=self.kind, mode=self.mode,
                                      rate_hz=opts.rate_hz, log=self.log)
        self.takeoff_ctl = (OffboardController(takeoff_scenario(scenario), model=model, kind=self.kind,
                                               mode=self.mode, rate_hz=opts.rate_hz, log=ControlLog())
                            if scenario.start == "air" else None)
        self.phase = _Phase()
        self.state = StateEstimate()
        self.flown_s = 0.0
        self._schedule = [(t, g) for t, g in scenario.payload_schedule if t > 0.0]
        self._next_payload = 0
        self.failed: str | None = None
        self.crashed = False
        self.done = asyncio.Event()
        self.holding = asyncio.Event()
        self.driver: SetpointStreamer | LockstepDriver | None = None

    # -- the control period -------------------------------------------------------------------
    def _send(self, sp) -> bool:
        if self.mode is SetpointMode.ATTITUDE:
            return self.session.send_attitude_target(sp.roll_rad, sp.pitch_rad, sp.yaw_rad, sp.thrust_norm,
                                                     sp.yaw_rate_rad_s)
        return self.session.send_actuator_controls(sp.torque_roll_norm, sp.torque_pitch_norm, sp.torque_yaw_norm,
                                                   sp.thrust_norm)

    def produce(self, t: float) -> bool:
        ph = self.phase
        sample = self.session.latest_sample
        if ph.name == "prestream" or sample is None:
            # Level, zero thrust: proof of life for the OFFBOARD switch; the motors stay at idle.
            if self.mode is SetpointMode.ATTITUDE:
                return self.session.send_attitude_target(0.0, 0.0, sample.yaw if sample else 0.0, 0.0, 0.0) or True
            return self.session.send_actuator_controls(0.0, 0.0, 0.0, 0.0) or True
        if ph.name == "done":
            return False
        if not self.opts.lockstep and time.monotonic() - sample.rx_monotonic > STALE_SAMPLE_S:
            self.failed = f"no fresh telemetry for {STALE_SAMPLE_S:g} s: stopped sending setpoints"
            self.done.set()
            return False
        st = _fill_state(self.state, sample)
        if ph.name == "takeoff":
            ts = max(0.0, t - ph.t_start)
            if ts >= self.takeoff_ctl.scenario.duration_s - 1e-9:
                self.phase = ph = _Phase("fly", t)
            else:
                return self._send(self.takeoff_ctl.tick(ts, st)) or True
        if ph.name == "fly":
            ts = max(0.0, t - ph.t_start)
            self.flown_s = ts
            if ts >= self.scenario.duration_s - 1e-9:
                self.phase = _Phase("hold", t)
                self.holding.set()
            else:
                self._apply_payload_schedule(ts)
                sp = self.ctl.tick(ts, st)
                if self.ctl.diverged:
                    self.failed = "altitude error beyond 3 m: diverged"
                    self.done.set()
                    return False
                return self._send(sp) or True
        # hold: keep the controller on the final reference, unlogged, until LAND takes over
        ref = self.ctl.scenario.references.sample(self.scenario.duration_s)
        sp = self.ctl.cascade.step(st, ref, self.ctl.dt)
        return self._send(sp) or True

    def _apply_payload_schedule(self, ts: float) -> None:
        while self._next_payload < len(self._schedule) and self._schedule[self._next_payload][0] <= ts + 1e-9:
            grams = self._schedule[self._next_payload][1]
            if self.payload_via_param:
                self.session.send_param_set_nowait("SIM_PAYLOAD_G", grams)
            self.ctl.payload_g = grams
            self._next_payload += 1

    def start_flying(self, t_now: float) -> None:
        self.phase = _Phase("takeoff" if self.takeoff_ctl else "fly", t_now)


async def _wait_for(predicate, timeout_s: float, poll_s: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        await asyncio.sleep(poll_s)
    return predicate()


def _say(opts: FlightOptions, text: str) -> None:
    if opts.verbose:
        print(f"fxt fly: {text}", file=sys.stderr, flush=True)


async def _fly_with_session(session: VehicleSession, scenario: Scenario, opts: FlightOptions,
                            *, payload_via_param: bool) -> FlightOutcome:
    state = await session.wait_vehicle(opts.vehicle_timeout_s)
    _say(opts, f"vehicle {state.system_id} found (autopilot {state.autopilot}, type {state.vehicle_type}, "
               f"mode {state.mode_name})")
    model = NominalModel()
    with contextlib.suppress(Exception):
        thr_max = await session.param_get("SIM_THR_MAX_N", timeout_s=0.5, retries=1)
        if math.isfinite(thr_max) and thr_max > model.mass_kg * model.gravity_m_s2:
            model = dataclasses.replace(model, max_thrust_n=float(thr_max))
    flight = Flight(session, scenario, opts, model, payload_via_param=payload_via_param)
    events: list[str] = []

    def on_statustext(msg) -> None:
        text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(errors="replace")
        text = text.rstrip("\x00")
        events.append(text)
        if "crash" in text.lower():
            flight.crashed = True

    session.subscribe("STATUSTEXT", on_statustext)

    # One driver for the whole flight: the same produce() streams proof of life, flies, then holds.
    timing = {"t": 0.0}

    def produce(t: float) -> bool:
        timing["t"] = t
        return flight.produce(t)

    if opts.lockstep:
        driver = LockstepDriver(session, produce, timeout_s=2.0)
    else:
        driver = SetpointStreamer(produce, rate_hz=opts.rate_hz)
    flight.driver = driver
    wall0 = time.monotonic()
    driver_task = asyncio.create_task(driver.run())
    reason = ""
    exit_code = EXIT_OK
    flying_started = False
    waiters: set[asyncio.Task] = set()
    try:
        if not await _wait_for(lambda: timing["t"] >= PRESTREAM_S or driver_task.done(), 10.0):
            raise FlightError("could not stream setpoints before the mode switch")
        if driver_task.done():
            raise FlightError(f"setpoint stream stopped: {driver.failed or driver.stop_reason}")
        res = await session.arm()
        if not res.accepted:
            why = session.state.last_flag_text or (events[-1] if events else "")
            raise FlightError(f"arm refused ({res.result_name}){': ' + why if why else ''}")
        _say(opts, "armed")
        res = await session.start_offboard()
        if not res.accepted:
            raise FlightError(f"OFFBOARD mode rejected ({res.result_name})")
        if not await _wait_for(lambda: session.state.mode_name == "OFFBOARD", 3.0):
            raise FlightError(f"vehicle did not report OFFBOARD (mode {session.state.mode_name})")
        _say(opts, f"OFFBOARD: flying {scenario.name} for {scenario.duration_s:g} s "
                   f"({opts.controller}, {opts.setpoint} setpoints, {'lockstep' if opts.lockstep else 'real time'})")
        # the scenario's t = 0 is the next control period
        flight.start_flying(timing["t"] + 1.0 / opts.rate_hz)
        flying_started = True
        flown = asyncio.create_task(flight.holding.wait())
        failed = asyncio.create_task(flight.done.wait())
        lost = asyncio.create_task(session.link_lost.wait())
        waiters = {flown, failed, lost}
        done, _ = await asyncio.wait(waiters | {driver_task}, return_when=asyncio.FIRST_COMPLETED)
        if lost in done or not session.state.connected:
            raise FlightError("vehicle link lost: stopped sending setpoints")
        if flight.failed:
            raise FlightError(flight.failed)
        if driver_task in done:
            raise FlightError(f"setpoint stream stopped: {driver.failed or driver.stop_reason}")
        if session.state.mode_name != "OFFBOARD":
            raise FlightError(f"vehicle left OFFBOARD during the flight (now {session.state.mode_name})")
    except FlightError as exc:
        reason = str(exc)
        exit_code = EXIT_FAILED
        _say(opts, f"error: {reason}")
    except asyncio.CancelledError:
        # Ctrl-C / SIGTERM: land first. Consume the cancel so the landing's awaits run.
        task = asyncio.current_task()
        if task is not None:
            task.uncancel()
        reason = "interrupted"
        exit_code = EXIT_INTERRUPTED
        _say(opts, "interrupted: landing")
    finally:
        for w in waiters:
            w.cancel()
        flight_wall_s = time.monotonic() - wall0
        await _land_and_disarm(session, flight, driver, driver_task, opts, airborne=flying_started)
        flight.log.close()

    if flight.crashed and exit_code == EXIT_OK:
        exit_code, reason = EXIT_FAILED, "vehicle reported a crash"
    result = _result(flight, scenario, model, driver, session, flight_wall_s, exit_code, reason)
    return FlightOutcome(result, exit_code, reason, events)


async def _land_and_disarm(session, flight: Flight, driver, driver_task, opts: FlightOptions, *, airborne: bool) -> None:
    """LAND while still streaming (so OFFBOARD is never left on a stale setpoint), then stop and wait
    for the vehicle to land and disarm."""
    with contextlib.suppress(Exception):
        if airborne and session.state.connected:
            if flight.phase.name not in ("hold", "done"):
                flight.phase = _Phase("hold", 0.0)
            res = await session.land()
            if res.accepted:
                _say(opts, "landing")
    flight.phase = _Phase("done", 0.0)
    driver.stop()
    with contextlib.suppress(Exception):
        await asyncio.wait_for(driver_task, 3.0)
    if not driver_task.done():
        driver_task.cancel()
    if not session.state.connected:
        return
    with contextlib.suppress(Exception):
        if session.state.armed:
            landed = await _wait_for(lambda: not session.state.armed or session.state.landed_state == "ON_GROUND",
                                     LAND_TIMEOUT_S, poll_s=0.05)
            if landed and session.state.armed:
                await _wait_for(lambda: not session.state.armed, 3.0, poll_s=0.05)
            if session.state.armed and session.state.landed_state == "ON_GROUND":
                await session.disarm()
    _say(opts, f"{'disarmed' if not session.state.armed else 'still armed!'} ({session.state.landed_state})")


def _result(flight: Flight, scenario: Scenario, model: NominalModel, driver, session, wall_s: float,
            exit_code: int, reason: str) -> SimulationResult:
    columns = flight.log.columns()
    # An interrupted flight keeps the scenario's definitions; metrics over what was flown (None where
    # the log is too short for a metric).
    metrics = compute_flight_metrics(columns, scenario)
    if flight.crashed:
        outcome = "crashed"
    elif flight.ctl.diverged:
        outcome = "diverged"
    elif exit_code:
        outcome = "failed"
    else:
        outcome = "ok"
    if isinstance(driver, SetpointStreamer):
        st = driver.stats()
        loop = {"mode": "realtime", "rate_hz": st.periods / wall_s if wall_s > 0 else None,
                "period_p50_ms": _num(st.period_err_p50_ms), "period_p95_ms": _num(st.period_err_p95_ms),
                "period_p99_ms": _num(st.period_err_p99_ms), "period_max_ms": _num(st.period_err_max_ms),
                "missed": st.missed, "periods": st.periods}
    else:
        st = driver.stats()
        loop = {"mode": "lockstep", "rate_hz": st.periods / wall_s if wall_s > 0 else None,
                "period_p50_ms": None, "period_p99_ms": None, "missed": st.skipped_samples, "periods": st.periods}
    ls = session.stats
    extra = {
        "loop": loop,
        "link": {"tx": ls.tx_msgs, "rx": ls.rx_msgs, "lost": ls.lost, "bad": ls.bad_frames,
                 "loss_pct": ls.loss_pct(), "refused_setpoints": session.refused_setpoints,
                 "signing": session.endpoint.signing_enabled,
                 "signing_rejected": ls.signing_rejected, "unsigned_rejected": ls.unsigned_rejected,
                 "invalid_samples": session.state.invalid_samples},
        "flown_s": flight.flown_s,
    }
    if reason:
        extra["error"] = reason
    return SimulationResult(
        scenario=scenario, controller=flight.kind.value, setpoint_mode=flight.mode.value, outcome=outcome,
        columns=columns, metrics=metrics, bounds=bounds_summary(flight.kind, flight.ctl.cascade.gains, model, scenario),
        extra=extra,
    )


def _num(x):
    return float(x) if x is not None and math.isfinite(x) else None


def sim_argv(scenario: Scenario, opts: FlightOptions, port: int) -> list[str]:
    """The bundled emulator's command line for this flight."""
    argv = ["--mavlink", f"udpout:127.0.0.1:{port}", "--payload-g", f"{scenario.payload_g_at(0.0):g}",
            "--seed", str(opts.seed), "--rate", str(int(opts.rate_hz)), "--quiet"]
    if opts.noise > 0:
        argv += ["--noise", f"{opts.noise:g}"]
    if opts.lockstep:
        argv.append("--lockstep")
    if opts.signing_key_file:
        argv += ["--signing-key", opts.signing_key_file]
    return argv + list(opts.sim_extra_args)


def signing_config(key_file: str | None):
    """MAVLink 2 signing from a key file (64 hex chars or 32 raw bytes), with the outgoing timestamp
    persisted beside it so a restart after more than 60 s still links. None: signing off."""
    if not key_file:
        return None
    from link.transport import SigningConfig

    return SigningConfig.from_key_file(key_file, timestamp_file=key_file + ".gcs-timestamp")


async def fly_async(scenario: Scenario, opts: FlightOptions) -> FlightOutcome:
    """Connect (or start the bundled emulator), fly, land; always clean up what was started."""
    tlog = None
    proc: subprocess.Popen | None = None
    url = opts.connect_url
    if opts.sim:
        url = f"udpin:127.0.0.1:{_free_udp_port()}"
    session = VehicleSession(url, baud=opts.baud, signing=signing_config(opts.signing_key_file))
    try:
        await session.start()
        if opts.log_dir:
            Path(opts.log_dir).mkdir(parents=True, exist_ok=True)
            tlog = TlogWriter(os.path.join(opts.log_dir, "flight.tlog"))
            session.endpoint.tap = tlog.tap
        if opts.sim:
            from sim_vehicle.cli import start_sim_subprocess

            port = session.endpoint.local_address[1]
            proc = start_sim_subprocess(sim_argv(scenario, opts, port), stdin=subprocess.DEVNULL)
            _say(opts, f"started the bundled emulator (pid {proc.pid}) -> {url}")
        return await _fly_with_session(session, scenario, opts, payload_via_param=opts.sim)
    finally:
        with contextlib.suppress(Exception):
            await session.close()
        if tlog is not None:
            tlog.close()
        if proc is not None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def fly_scenario(scenario: Scenario, *, controller: str = "fxt", setpoint: str = "attitude", seed: int = 0,
                 lockstep: bool = True, noise: float = 0.0, log_dir: str | None = None) -> SimulationResult:
    """Fly ``scenario`` against the bundled emulator over loopback MAVLink (for campaigns and tests)."""
    opts = FlightOptions(sim=True, lockstep=lockstep, controller=controller, setpoint=setpoint, seed=seed,
                         noise=noise, log_dir=log_dir, verbose=False)
    return asyncio.run(fly_async(scenario, opts)).result


def add_fly_arguments(p: argparse.ArgumentParser) -> None:
    from gcs.cli import positive_float

    p.add_argument("--connect", default="udpin:0.0.0.0:14540", metavar="URL",
                   help="vehicle connection (pymavlink syntax: udpin:0.0.0.0:14540 (default), udpout:HOST:PORT, "
                        "tcp:HOST:PORT, tcpin:..., or a serial device with --baud)")
    p.add_argument("--baud", type=int, default=None, help="serial baud rate")
    p.add_argument("--sim", action="store_true", help="start the bundled emulator on loopback and fly it")
    p.add_argument("--lockstep", action="store_true",
                   help="with --sim: one control period per telemetry sample (fast, deterministic)")
    p.add_argument("--rate", type=positive_float, default=200.0, help="control rate, Hz (default 200)")
    p.add_argument("--log", default=None, metavar="DIR", help="write DIR/flight.tlog and DIR/control.csv")
    p.add_argument("--signing-key-file", default=None, metavar="FILE",
                   help="MAVLink 2 signing key (64 hex characters or 32 raw bytes): sign everything sent and "
                        "reject unsigned or badly signed telemetry; with --sim the emulator uses the same key")
    p.add_argument("--vehicle-timeout", type=positive_float, default=15.0, metavar="S",
                   help="how long to wait for the vehicle's heartbeat (default 15 s)")


def run_fly(args: argparse.Namespace) -> int:
    from gcs.cli import UsageError, scenario_from_args
    from link.transport import parse_url

    scenario = scenario_from_args(args)
    if args.lockstep and not args.sim:
        raise UsageError("--lockstep needs --sim (a real vehicle runs in real time)")
    if args.payload_schedule and not args.sim:
        raise UsageError("--payload-schedule needs --sim (on a real vehicle the payload is physical)")
    if not args.sim:
        try:
            parse_url(args.connect, args.baud)
        except ValueError as exc:
            raise UsageError(f"--connect: {exc}") from None
    if not float(args.rate).is_integer() or 1000 % int(args.rate) != 0:
        raise UsageError(f"--rate must divide 1000 Hz (e.g. 100, 200, 250, 500), got {args.rate:g}")
    if args.signing_key_file:
        try:
            signing_config(args.signing_key_file)
        except (OSError, ValueError) as exc:
            raise UsageError(f"--signing-key-file: {exc}") from None
    opts = FlightOptions(connect_url=args.connect, sim=args.sim, lockstep=args.lockstep,
                         controller=args.controller, setpoint=args.setpoint, rate_hz=args.rate, seed=args.seed,
                         noise=args.noise, log_dir=args.log, vehicle_timeout_s=args.vehicle_timeout, baud=args.baud,
                         signing_key_file=args.signing_key_file)
    loop = asyncio.new_event_loop()
    task = loop.create_task(fly_async(scenario, opts))
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, task.cancel)
    try:
        outcome = loop.run_until_complete(_shielded(task))
    except VehicleTimeout as exc:
        print(f"fxt fly: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except asyncio.CancelledError:
        print("fxt fly: interrupted before the flight started", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as exc:
        print(f"fxt fly: error: cannot open {opts.connect_url}: {exc}", file=sys.stderr)
        return EXIT_FAILED
    finally:
        loop.close()
    summary = outcome.result.summary()
    if args.json:
        print(json.dumps(summary, indent=2, allow_nan=False))
    else:
        print(format_summary(summary))
        if opts.log_dir:
            print(f"logs: {opts.log_dir}/flight.tlog, {opts.log_dir}/control.csv")
    return outcome.exit_code


async def _shielded(task: asyncio.Task):
    """Await the flight; a cancel (Ctrl-C) reaches the flight, which lands before returning."""
    return await task

"""``fxt tui``: its flags and entry point (the dashboard: :mod:`gcs.tui.app`)."""

from __future__ import annotations

import argparse
import sys

from gcs import exit_codes
from gcs.cli.common import (
    CONTROLLERS,
    SETPOINT_MODES,
    UsageError,
    nonnegative_float,
    nonnegative_int,
    options_from_args,
    parse_payloads,
    positive_int,
)
from gcs.engine import FlightEngine
from gcs.engine.process import PRIORITIES, ProcessFlightEngine
from gcs.engine.thread import ThreadFlightEngine
from gcs.flight.options import FlightOptions

ENGINES = ("process", "thread")


def add_tui_arguments(p: argparse.ArgumentParser) -> None:
    """``tui``'s own flags (the link ones come from common.link_flags)."""
    p.add_argument("--controller", choices=CONTROLLERS, default="fxt",
                   help="altitude/yaw law at start (default fxt); 'c' switches FxT <-> PID in flight")
    p.add_argument("--setpoint", choices=SETPOINT_MODES, default="attitude",
                   help="attitude: SET_ATTITUDE_TARGET with body yaw rate (default); torque: normalised torques")
    p.add_argument("--log", default=None, metavar="DIR",
                   help="where 'r' records (DIR/tui-<time>/flight.tlog and control.csv; default fxt-logs)")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="with --sim: noise and gust seed (default 0)")
    p.add_argument("--noise", type=nonnegative_float, default=0.0,
                   help="with --sim: sensor noise scale (1.0 = 3 mm / 0.03 m/s / 0.2 deg / 0.5 deg/s std)")
    p.add_argument("--engine", choices=ENGINES, default="process",
                   help="process: the flight engine runs in a child process, so rendering never shares the "
                        "GIL with the 200 Hz loop (default); thread: in a thread of the dashboard's process")
    p.add_argument("--engine-priority", choices=PRIORITIES, default="auto",
                   help="CPU priority of the engine process: fifo (SCHED_FIFO 10), nice (-10), auto (the first "
                        "the OS permits; default), normal. Unprivileged users need an rtprio or nice limit "
                        "(limits.conf); the event log says what was obtained")


def add_fleet_tui_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicles", type=positive_int, default=1, metavar="N",
                   help="a fleet: N vehicles (system id 1+i on --connect's port + i, PX4's multi-instance "
                        "convention; with --sim one emulator process serves all), a fleet overview above the "
                        "selected vehicle's panels; 1-9 / tab select, A acts on all (asks first)")
    p.add_argument("--payload-g", type=parse_payloads, default=None, metavar="G|G0,G1,...",
                   help="with --sim --vehicles N: each vehicle's payload at start, grams (one value or one per vehicle)")


def make_engine(opts: FlightOptions, kind: str = "process", priority: str = "auto") -> FlightEngine:
    """A started flight engine of ``kind``: "process" (a child process at CPU ``priority``) or
    "thread" (a thread of this process; ``priority`` does not apply)."""
    if kind == "process":
        return ProcessFlightEngine(opts, priority=priority).start()
    if kind == "thread":
        return ThreadFlightEngine(opts, capture_logging=True).start()
    raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {kind!r}")


def run_tui(args: argparse.Namespace) -> int:
    """Run the dashboard until the operator quits; the engine lands the vehicle first if it is
    still airborne (e.g. the App crashed, or Ctrl-C before the screen was up: with the process
    engine the child ignores SIGINT and lands before it stops). Exit status 0, or 1 when the
    engine failed."""
    # textual loads for this command only (the other commands and the emulator start faster)
    from gcs.tui.app import FxtApp, tune_gc_for_ui

    opts = options_from_args(args, verbose=False)
    if getattr(args, "vehicles", 1) > 1:
        return _run_fleet_tui(args, opts)
    if getattr(args, "payload_g", None) is not None:
        raise UsageError("--payload-g is for --sim --vehicles N (one vehicle: 'p' in the dashboard)")
    engine = make_engine(opts, args.engine, args.engine_priority)
    tune_gc_for_ui()
    try:
        FxtApp(engine).run()
    except KeyboardInterrupt:  # before Textual owns the terminal (it reads Ctrl-C as a key)
        pass
    finally:
        snap = engine.snapshot()
        if (snap.airborne or snap.armed) and not engine.closed:
            print("fxt tui: landing before exit…", file=sys.stderr, flush=True)
        engine.close(land=True)
    if engine.error:
        print(f"fxt tui: error: {engine.error}", file=sys.stderr)
        return exit_codes.FAILED
    if engine.snapshot().airborne:
        print("fxt tui: error: the vehicle did not land", file=sys.stderr)
        return exit_codes.FAILED
    return exit_codes.OK


def _run_fleet_tui(args: argparse.Namespace, opts: FlightOptions) -> int:
    """``fxt tui --vehicles N``: one engine per vehicle (vehicle i on --connect's port + i, system id
    1 + i); with --sim one emulator process (``fxt sim --vehicles N``) serves them all."""
    import dataclasses
    import subprocess

    from gcs.flight.fleet import free_udp_port_block
    from gcs.flight.launch import sim_argv
    from gcs.tui.app import tune_gc_for_ui
    from gcs.tui.fleet import FleetApp
    from sim_vehicle.cli import start_sim_subprocess
    from sim_vehicle.fleet import instance_url

    n = args.vehicles
    payloads = list(args.payload_g or (0.0,))
    if len(payloads) not in (1, n):
        raise UsageError(f"--payload-g: {len(payloads)} values for {n} vehicles (give one value, or one per vehicle)")
    if args.payload_g is not None and not args.sim:
        raise UsageError("--payload-g needs --sim (on real vehicles the payload is physical)")
    if len(payloads) == 1:
        payloads *= n
    proc = None
    if args.sim:
        base = free_udp_port_block(n)
        urls = [f"udpin:127.0.0.1:{base + i}" for i in range(n)]
        launch = opts.launch(base, payloads[0])
        argv = sim_argv(launch) + ["--vehicles", str(n), "--payload-g", ",".join(f"{g:g}" for g in payloads)]
        proc = start_sim_subprocess(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
    else:
        try:
            urls = [instance_url(opts.connect_url, i) for i in range(n)]
        except ValueError as exc:
            raise UsageError(f"--connect: {exc}") from None
    engines = []
    try:
        for i, url in enumerate(urls):
            o = dataclasses.replace(opts, sim=False, lockstep=opts.lockstep, connect_url=url, target_system=1 + i,
                                    label=f" [vehicle {i + 1}]")
            engines.append(make_engine(o, args.engine, args.engine_priority))
        tune_gc_for_ui()
        try:
            FleetApp(engines).run()
        except KeyboardInterrupt:
            pass
    finally:
        for e in engines:
            snap = e.snapshot()
            if (snap.airborne or snap.armed) and not e.closed:
                print(f"fxt tui: landing vehicle {snap.system_id or '?'} before exit…", file=sys.stderr, flush=True)
        for e in engines:
            e.close(land=True)
        if proc is not None:
            proc.terminate()
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    errors = [e.error for e in engines if e.error]
    for err in errors:
        print(f"fxt tui: error: {err}", file=sys.stderr)
    if errors or any(e.snapshot().airborne for e in engines):
        return exit_codes.FAILED
    return exit_codes.OK

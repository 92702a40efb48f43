"""``fxt tui``: flags and entry point. ``gcs.cli`` registers them; see :mod:`gcs.tui.app`."""

from __future__ import annotations

import argparse
import sys

ENGINES = ("process", "thread")
ENGINE_PRIORITIES = ("auto", "fifo", "nice", "normal")  # gcs.engine_process.PRIORITIES


def add_tui_arguments(p: argparse.ArgumentParser) -> None:
    from gcs.cli import CONTROLLERS, SETPOINT_MODES, nonnegative_float, nonnegative_int, positive_float

    p.add_argument("--connect", default="udpin:0.0.0.0:14540", metavar="URL",
                   help="vehicle connection (pymavlink syntax: udpin:0.0.0.0:14540 (default), udpout:HOST:PORT, "
                        "tcp:HOST:PORT, tcpin:..., or a serial device with --baud)")
    p.add_argument("--baud", type=int, default=None, help="serial baud rate")
    p.add_argument("--sim", action="store_true",
                   help="start the bundled emulator on loopback (payload presets and drop appear)")
    p.add_argument("--lockstep", action="store_true",
                   help="with --sim: one control period per telemetry sample (faster than real time; for tests)")
    p.add_argument("--signing-key-file", default=None, metavar="FILE",
                   help="MAVLink 2 signing key (64 hex characters or 32 raw bytes); with --sim the emulator "
                        "uses the same key")
    p.add_argument("--controller", choices=CONTROLLERS, default="fxt",
                   help="altitude/yaw law at start (default fxt); 'c' switches FxT <-> PID in flight")
    p.add_argument("--setpoint", choices=SETPOINT_MODES, default="attitude",
                   help="attitude: SET_ATTITUDE_TARGET with body yaw rate (default); torque: normalised torques")
    p.add_argument("--rate", type=positive_float, default=200.0, help="control rate, Hz (default 200)")
    p.add_argument("--log", default=None, metavar="DIR",
                   help="where 'r' records (DIR/tui-<time>/flight.tlog and control.csv; default fxt-logs)")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="with --sim: noise and gust seed (default 0)")
    p.add_argument("--noise", type=nonnegative_float, default=0.0,
                   help="with --sim: sensor noise scale (1.0 = 3 mm / 0.03 m/s / 0.2 deg / 0.5 deg/s std)")
    p.add_argument("--engine", choices=ENGINES, default="process",
                   help="process: the flight engine runs in a child process, so rendering never shares the "
                        "GIL with the 200 Hz loop (default); thread: in a thread of the dashboard's process")
    p.add_argument("--engine-priority", choices=ENGINE_PRIORITIES, default="auto",
                   help="CPU priority of the engine process: fifo (SCHED_FIFO 10), nice (-10), auto (the first "
                        "the OS permits; default), normal. Unprivileged users need an rtprio or nice limit "
                        "(limits.conf); the event log says what was obtained")


def options_from_args(args: argparse.Namespace):
    """FlightOptions from the flags; UsageError (exit 2) on a bad combination."""
    from gcs.cli import check_link_args
    from gcs.engine import FlightOptions

    check_link_args(args)
    return FlightOptions(connect_url=args.connect, sim=args.sim, lockstep=args.lockstep, controller=args.controller,
                         setpoint=args.setpoint, rate_hz=args.rate, seed=args.seed, noise=args.noise,
                         log_dir=args.log, baud=args.baud, verbose=False, signing_key_file=args.signing_key_file)


def make_engine(opts, kind: str = "process", priority: str = "auto"):
    """A started flight engine of ``kind``: "process" (gcs.engine_process.ProcessFlightEngine, a
    child process at CPU ``priority``) or "thread" (gcs.engine.FlightEngine, a thread of this
    process; ``priority`` does not apply)."""
    if kind == "process":
        from gcs.engine_process import ProcessFlightEngine

        return ProcessFlightEngine(opts, priority=priority).start()
    if kind == "thread":
        from gcs.engine import FlightEngine

        return FlightEngine(opts, capture_logging=True).start()
    raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {kind!r}")


def run_tui(args: argparse.Namespace) -> int:
    """Run the dashboard until the operator quits; the engine lands the vehicle first if it is
    still airborne (e.g. the App crashed, or Ctrl-C before the screen was up: with the process
    engine the child ignores SIGINT and lands before it stops). Exit status 0, or 1 when the
    engine failed."""
    from gcs.tui.app import FxtApp, tune_gc_for_ui

    opts = options_from_args(args)
    engine = make_engine(opts, getattr(args, "engine", "process"), getattr(args, "engine_priority", "auto"))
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
        return 1
    if engine.snapshot().airborne:
        print("fxt tui: error: the vehicle did not land", file=sys.stderr)
        return 1
    return 0

"""``fxt tui``: its flags and entry point (the dashboard: :mod:`gcs.tui.app`)."""

from __future__ import annotations

import argparse
import sys

from gcs import exit_codes
from gcs.cli.common import CONTROLLERS, SETPOINT_MODES, nonnegative_float, nonnegative_int, options_from_args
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

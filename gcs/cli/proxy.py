"""``fxt proxy``: flags and entry point (the proxy: :mod:`gcs.proxy`, the faults: ``link.faults``)."""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys

from gcs import exit_codes
from gcs.proxy import counters_line, serve_proxy
from link.faults import TO_CLIENT, TO_TARGET, FaultSpec, parse_address

_SPEC_HELP = ("faults as key=value,...: loss=PCT, latency=MS, jitter=MS (uniform +-), reorder=PCT, "
              "reorder-ms=MS, dup=PCT, corrupt=PCT, bits=N (1..N bits flipped), nan=PCT (a float field set to "
              "NaN/Inf with a valid CRC), cut=START+DURATION (s after the proxy starts)")


def add_proxy_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``fxt proxy``."""
    p.add_argument("--listen", required=True, metavar="HOST:PORT",
                   help="where the clients (e.g. the vehicle, udpout) send to; 'udpin:HOST:PORT' also accepted")
    p.add_argument("--target", required=True, metavar="HOST:PORT",
                   help="where to forward to (e.g. the app listening with udpin); 'udpout:HOST:PORT' also accepted")
    p.add_argument("--both", default="", metavar="SPEC", help=f"faults in both directions; {_SPEC_HELP}")
    p.add_argument("--to-target", default="", metavar="SPEC", help="faults from the clients to the target")
    p.add_argument("--to-client", default="", metavar="SPEC", help="faults from the target back to the clients")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault decisions (default 0)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds (default: Ctrl-C)")
    p.add_argument("--stats-every", type=float, default=5.0, metavar="S",
                   help="print the counters every S seconds (default 5; 0 = never)")
    p.add_argument("--json", action="store_true", help="print the final counters as one JSON object")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors (and --json)")


def specs_from_args(args: argparse.Namespace) -> dict[str, FaultSpec]:
    """{direction: FaultSpec} of the parsed flags (ValueError with a clear message)."""
    try:
        both = FaultSpec.parse(args.both or "")
    except ValueError as exc:
        raise ValueError(f"--both: {exc}") from None
    out = {}
    for d, flag, text in ((TO_TARGET, "--to-target", args.to_target), (TO_CLIENT, "--to-client", args.to_client)):
        try:
            out[d] = FaultSpec.parse(text or "", base=both)
        except ValueError as exc:
            raise ValueError(f"{flag}: {exc}") from None
    return out


def _check_args(args: argparse.Namespace) -> tuple[tuple[str, int], tuple[str, int], dict[str, FaultSpec]]:
    try:
        listen = parse_address(args.listen, listening=True)
    except ValueError as exc:
        raise ValueError(f"--listen: {exc}") from None
    try:
        target = parse_address(args.target, listening=False)
    except ValueError as exc:
        raise ValueError(f"--target: {exc}") from None
    specs = specs_from_args(args)
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ValueError(f"--duration must be a finite number > 0 s, got {args.duration!r}")
    if not (math.isfinite(args.stats_every) and args.stats_every >= 0):
        raise ValueError(f"--stats-every must be a finite number >= 0 s, got {args.stats_every!r}")
    return listen, target, specs


def run_proxy(args: argparse.Namespace) -> int:
    """Run the proxy until Ctrl-C / SIGTERM / --duration; the exit status."""
    try:
        listen, target, specs = _check_args(args)
    except ValueError as exc:
        print(f"fxt proxy: error: {exc}", file=sys.stderr)
        return exit_codes.USAGE
    try:
        proxy = asyncio.run(serve_proxy(listen, target, specs, seed=args.seed, quiet=args.quiet,
                                        duration_s=args.duration, stats_every_s=args.stats_every))
    except OSError as exc:
        print(f"fxt proxy: error: {exc}", file=sys.stderr)
        return exit_codes.FAILED
    except KeyboardInterrupt:
        return exit_codes.OK
    if not args.quiet:
        print(counters_line(proxy), flush=True)
    if args.json:
        print(json.dumps(proxy.snapshot(), indent=2))
    return exit_codes.OK


def main(argv: list[str] | None = None) -> int:
    """``fxt proxy`` alone (tests)."""
    p = argparse.ArgumentParser(prog="fxt proxy", description="UDP fault-injection proxy for MAVLink links.")
    add_proxy_arguments(p)
    return run_proxy(p.parse_args(argv))

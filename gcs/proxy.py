"""``fxt proxy``: a UDP fault-injection proxy between a vehicle and a ground station/offboard app.

Example: the emulator sends to 14541, the proxy forwards to the app on 14540 with 20 % loss and
50 +- 25 ms of jitter on what the app sends back (the setpoints), and a 2 s cut of everything at t = 10 s::

    fxt sim --mavlink udpout:127.0.0.1:14541 &
    fxt proxy --listen 127.0.0.1:14541 --target 127.0.0.1:14540 \\
              --to-client loss=20,latency=50,jitter=25 --both cut=10+2
    fxt fly --connect udpin:127.0.0.1:14540 --scenario hover

``--to-target`` applies to datagrams from the listen side's clients to the target, ``--to-client`` to
the replies, ``--both`` to both (a per-direction flag overrides its keys). Exit status 0, 2 on bad usage,
1 when the addresses cannot be bound/resolved. ``--json`` prints the counters at the end.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import signal
import sys

from link.faults import DIRECTIONS, TO_CLIENT, TO_TARGET, FaultProxy, FaultSpec, parse_address

__all__ = ["add_proxy_arguments", "run_proxy", "specs_from_args"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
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


def _line(proxy: FaultProxy) -> str:
    parts = []
    for d in DIRECTIONS:
        s = proxy.stats[d]
        parts.append(f"{d}: in {s.received} out {s.forwarded} lost {s.lost} cut {s.cut} dup {s.duplicated} "
                     f"corrupt {s.corrupted} nan {s.poisoned} reorder {s.reordered}")
    return f"[{proxy.elapsed_s:8.1f} s] " + " | ".join(parts)


async def _main(args: argparse.Namespace, listen, target, specs) -> FaultProxy:
    proxy = FaultProxy(listen, target, to_target=specs[TO_TARGET], to_client=specs[TO_CLIENT], seed=args.seed)
    await proxy.start()
    quiet = args.quiet
    if not quiet:
        la = proxy.listen_address
        print(f"fxt proxy: {la[0]}:{la[1]} -> {target[0]}:{target[1]}; to_target: {specs[TO_TARGET].describe()}; "
              f"to_client: {specs[TO_CLIENT].describe()}; seed {args.seed}", flush=True)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    installed = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
            loop.add_signal_handler(sig, stop.set)
            installed.append(sig)
    try:
        deadline = None if args.duration is None else loop.time() + args.duration
        every = args.stats_every
        next_print = loop.time() + every if every > 0 else math.inf
        while not stop.is_set():
            now = loop.time()
            wake = min(next_print, deadline if deadline is not None else math.inf, now + 1.0)
            with contextlib.suppress(asyncio.TimeoutError, TimeoutError):
                await asyncio.wait_for(stop.wait(), max(0.0, wake - now))
            now = loop.time()
            if deadline is not None and now >= deadline:
                break
            if now >= next_print:
                if not quiet:
                    print(_line(proxy), flush=True)
                next_print += every
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
        await proxy.stop()
    return proxy


def run_proxy(args: argparse.Namespace) -> int:
    """Run the proxy until Ctrl-C / SIGTERM / --duration; the exit status."""
    try:
        listen, target, specs = _check_args(args)
    except ValueError as exc:
        print(f"fxt proxy: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        proxy = asyncio.run(_main(args, listen, target, specs))
    except OSError as exc:
        print(f"fxt proxy: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        return EXIT_OK
    if not args.quiet:
        print(_line(proxy), flush=True)
    if args.json:
        print(json.dumps(proxy.snapshot(), indent=2))
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """``python -m gcs.proxy`` (until the ``fxt proxy`` subcommand is wired)."""
    p = argparse.ArgumentParser(prog="fxt proxy", description="UDP fault-injection proxy for MAVLink links.")
    add_proxy_arguments(p)
    return run_proxy(p.parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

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

import asyncio
import contextlib
import math
import signal

from link.faults import DIRECTIONS, TO_CLIENT, TO_TARGET, FaultProxy, FaultSpec

__all__ = ["serve_proxy", "counters_line"]


def counters_line(proxy: FaultProxy) -> str:
    parts = []
    for d in DIRECTIONS:
        s = proxy.stats[d]
        parts.append(f"{d}: in {s.received} out {s.forwarded} lost {s.lost} cut {s.cut} dup {s.duplicated} "
                     f"corrupt {s.corrupted} nan {s.poisoned} reorder {s.reordered}")
    return f"[{proxy.elapsed_s:8.1f} s] " + " | ".join(parts)


async def serve_proxy(listen: tuple[str, int], target: tuple[str, int], specs: dict[str, FaultSpec], *,
                      seed: int = 0, quiet: bool = False, duration_s: float | None = None,
                      stats_every_s: float = 5.0) -> FaultProxy:
    """Forward until Ctrl-C / SIGTERM / ``duration_s``, printing the counters every ``stats_every_s``
    (0: never); the proxy (stopped), with its final counters."""
    proxy = FaultProxy(listen, target, to_target=specs[TO_TARGET], to_client=specs[TO_CLIENT], seed=seed)
    await proxy.start()
    if not quiet:
        la = proxy.listen_address
        print(f"fxt proxy: {la[0]}:{la[1]} -> {target[0]}:{target[1]}; to_target: {specs[TO_TARGET].describe()}; "
              f"to_client: {specs[TO_CLIENT].describe()}; seed {seed}", flush=True)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    installed = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
            loop.add_signal_handler(sig, stop.set)
            installed.append(sig)
    try:
        deadline = None if duration_s is None else loop.time() + duration_s
        every = stats_every_s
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
                    print(counters_line(proxy), flush=True)
                next_print += every
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
        await proxy.stop()
    return proxy

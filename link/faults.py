"""A seeded UDP fault-injection proxy for MAVLink links (tests and ``fxt proxy``).

::

    client (e.g. the emulator, udpout)  ->  [listen]  FaultProxy  ->  [target] (e.g. the app, udpin)
                                        <-            (per client upstream socket)  <-

Datagrams from a client arriving on the ``listen`` address are forwarded to ``target`` ("to_target"
direction) from an upstream socket of that client's own, so the target sees one peer per client and its
replies go back to the right client ("to_client" direction), as through a NAT. Each direction has its own
:class:`FaultSpec`: loss %, latency +- jitter (uniform), reordering (a datagram held back so later ones
overtake it), duplication, corruption (random bit flips: the CRC then fails), NaN/Inf poisoning (one float
field of a decodable MAVLink frame rewritten with a valid CRC: models a broken producer, which only
signing can tell from a good frame) and a cut window (everything dropped for T seconds). Specs can be
swapped while running (``proxy.to_target = FaultSpec(...)``) and :meth:`FaultProxy.cut` starts a cut now.

Every decision comes from a ``random.Random`` per direction seeded from ``seed``, so a run over the same
datagram sequence is reproducible. Times are the event loop's monotonic clock (wall time): latency is
real, so tests that assert timing should measure in the vehicle's simulated time.
Counters per direction are in ``proxy.stats[direction]`` (:class:`DirectionStats`).
"""

from __future__ import annotations

import asyncio
import logging
import math
import random
import socket
from dataclasses import asdict, dataclass, fields
from typing import Any

from link.transport import mavlink, parse_url

__all__ = ["FaultSpec", "DirectionStats", "FaultProxy", "parse_address", "DIRECTIONS", "TO_TARGET", "TO_CLIENT"]

log = logging.getLogger(__name__)

TO_TARGET = "to_target"
TO_CLIENT = "to_client"
DIRECTIONS = (TO_TARGET, TO_CLIENT)

MAX_CLIENTS = 16  # upstream sockets (one per client address; least recently heard closed first)
MAX_IN_FLIGHT = 20000  # delayed datagrams per direction; beyond it they are dropped (counted as overflow)
MAX_DATAGRAMS_PER_WAKEUP = 256
_POISON_VALUES = (math.nan, math.inf, -math.inf)


def _pct(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 <= v <= 100.0):
        raise ValueError(f"FaultSpec.{name} must be a percentage in [0, 100], got {v!r}")
    return float(v)


def _nonneg(name: str, v: Any, unit: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"FaultSpec.{name} must be a finite number >= 0 {unit}, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class FaultSpec:
    """Faults of one direction. Percentages are per datagram, in [0, 100]; times in ms or s as named.

    The delay of a datagram is uniform in ``latency_ms +- jitter_ms`` (clamped at 0), plus ``reorder_ms``
    for the ``reorder_pct`` held back. ``cut_start_s``/``cut_duration_s``: a window, in seconds after the
    proxy started, in which every datagram is dropped (None: no scheduled cut).
    """

    loss_pct: float = 0.0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    reorder_pct: float = 0.0
    reorder_ms: float = 20.0
    duplicate_pct: float = 0.0
    corrupt_pct: float = 0.0
    corrupt_bits: int = 1  # bits flipped in a corrupted datagram: 1..corrupt_bits, uniformly
    nan_pct: float = 0.0
    cut_start_s: float | None = None
    cut_duration_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("loss_pct", "reorder_pct", "duplicate_pct", "corrupt_pct", "nan_pct"):
            object.__setattr__(self, name, _pct(name, getattr(self, name)))
        for name in ("latency_ms", "jitter_ms", "reorder_ms"):
            object.__setattr__(self, name, _nonneg(name, getattr(self, name), "ms"))
        object.__setattr__(self, "cut_duration_s", _nonneg("cut_duration_s", self.cut_duration_s, "s"))
        if self.cut_start_s is not None:
            object.__setattr__(self, "cut_start_s", _nonneg("cut_start_s", self.cut_start_s, "s"))
        b = self.corrupt_bits
        if isinstance(b, bool) or not isinstance(b, int) or not 1 <= b <= 64:
            raise ValueError(f"FaultSpec.corrupt_bits must be an integer 1..64, got {b!r}")

    @property
    def clean(self) -> bool:
        """True when this spec changes nothing."""
        return self == FaultSpec()

    # "loss=20,latency=50,jitter=25,reorder=5,dup=1,corrupt=0.5,bits=3,nan=1,cut=3+2"
    _KEYS = {
        "loss": ("loss_pct", "%"), "latency": ("latency_ms", "ms"), "delay": ("latency_ms", "ms"),
        "jitter": ("jitter_ms", "ms"), "reorder": ("reorder_pct", "%"), "reorder-ms": ("reorder_ms", "ms"),
        "dup": ("duplicate_pct", "%"), "duplicate": ("duplicate_pct", "%"), "corrupt": ("corrupt_pct", "%"),
        "bits": ("corrupt_bits", ""), "nan": ("nan_pct", "%"), "cut": ("cut", "s"),
    }

    @classmethod
    def parse(cls, text: str, base: "FaultSpec | None" = None) -> "FaultSpec":
        """Parse 'key=value,...' (keys: loss %, latency ms, jitter ms, reorder %, reorder-ms ms, dup %,
        corrupt %, bits n, nan %, cut START+DURATION s; a matching unit suffix is allowed, e.g.
        'latency=50ms'). Keys not given keep ``base``'s values. ValueError with a clear message."""
        if not isinstance(text, str):
            raise ValueError(f"fault spec must be a string, got {type(text).__name__}")
        values = {f.name: getattr(base or cls(), f.name) for f in fields(cls)}
        for item in (s.strip() for s in text.split(",")):
            if not item:
                continue
            key, eq, raw = item.partition("=")
            key = key.strip().lower()
            raw = raw.strip()
            if not eq or key not in cls._KEYS:
                raise ValueError(f"bad fault {item!r}: expected key=value with key one of "
                                 f"{', '.join(sorted(cls._KEYS))} (e.g. 'loss=20,latency=50,jitter=25,cut=3+2')")
            name, unit = cls._KEYS[key]
            if name == "cut":
                start, plus, dur = raw.removesuffix("s").partition("+")
                if not plus:
                    raise ValueError(f"bad fault {item!r}: expected cut=START+DURATION in seconds, e.g. cut=3+2")
                values["cut_start_s"] = cls._number(item, start.strip().removesuffix("s"))
                values["cut_duration_s"] = cls._number(item, dur.strip())
                continue
            if unit and raw.lower().endswith(unit):
                raw = raw[: -len(unit)].strip()
            if name == "corrupt_bits":
                try:
                    values[name] = int(raw)
                except ValueError:
                    raise ValueError(f"bad fault {item!r}: bits must be an integer 1..64") from None
            else:
                values[name] = cls._number(item, raw)
        return cls(**values)

    @staticmethod
    def _number(item: str, raw: str) -> float:
        try:
            v = float(raw)
        except ValueError:
            raise ValueError(f"bad fault {item!r}: {raw!r} is not a number") from None
        if not math.isfinite(v):
            raise ValueError(f"bad fault {item!r}: {raw!r} is not finite")
        return v

    def describe(self) -> str:
        """A short human-readable summary ('clean' when nothing is injected)."""
        parts = []
        if self.loss_pct:
            parts.append(f"loss {self.loss_pct:g} %")
        if self.latency_ms or self.jitter_ms:
            parts.append(f"latency {self.latency_ms:g} +- {self.jitter_ms:g} ms")
        if self.reorder_pct:
            parts.append(f"reorder {self.reorder_pct:g} % (+{self.reorder_ms:g} ms)")
        if self.duplicate_pct:
            parts.append(f"duplicate {self.duplicate_pct:g} %")
        if self.corrupt_pct:
            parts.append(f"corrupt {self.corrupt_pct:g} % (1..{self.corrupt_bits} bits)")
        if self.nan_pct:
            parts.append(f"NaN/Inf {self.nan_pct:g} %")
        if self.cut_start_s is not None and self.cut_duration_s > 0:
            parts.append(f"cut {self.cut_start_s:g}..{self.cut_start_s + self.cut_duration_s:g} s")
        return ", ".join(parts) if parts else "clean"


@dataclass(slots=True)
class DirectionStats:
    """Counters of one direction (datagrams unless named)."""

    received: int = 0  # datagrams that entered the proxy in this direction
    forwarded: int = 0  # datagrams written out (duplicates included)
    bytes_in: int = 0
    bytes_out: int = 0
    lost: int = 0  # dropped by loss_pct
    cut: int = 0  # dropped inside a cut window
    duplicated: int = 0
    corrupted: int = 0
    poisoned: int = 0  # a float field rewritten to NaN/Inf with a valid CRC
    reordered: int = 0  # held back by reorder_ms
    delayed: int = 0  # sent later than received (latency, jitter or reorder)
    overflow: int = 0  # dropped because MAX_IN_FLIGHT delayed datagrams were pending
    send_errors: int = 0
    in_flight: int = 0  # delayed datagrams not sent yet

    def snapshot(self) -> dict:
        return asdict(self)


def parse_address(text: str, *, listening: bool) -> tuple[str, int]:
    """'HOST:PORT' (or a pymavlink 'udpin:'/'udpout:'/'udp:' URL) -> (host, port). An empty host means
    all interfaces for the listen side. ValueError with a clear message."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    s = text.strip()
    if s.split(":", 1)[0].lower() not in ("udp", "udpin", "udpout"):
        s = ("udpin:" if listening else "udpout:") + s
    u = parse_url(s)
    if u.scheme not in ("udpin", "udpout"):
        raise ValueError(f"{text!r}: the fault proxy is UDP only")
    if not listening and u.port == 0:
        raise ValueError(f"{text!r}: the target needs a port in 1..65535")
    return (u.host, u.port)


class _Client:
    __slots__ = ("addr", "sock", "last_heard")

    def __init__(self, addr: tuple[str, int], sock: socket.socket, now: float) -> None:
        self.addr = addr
        self.sock = sock
        self.last_heard = now


class FaultProxy:
    """The proxy. ``await proxy.start()`` (binds; ``listen_address`` then holds the real port), run the
    loop, ``await proxy.stop()`` (or ``async with FaultProxy(...)``). Thread: the event loop's only."""

    def __init__(self, listen: str | tuple[str, int], target: str | tuple[str, int], *,
                 to_target: FaultSpec | None = None, to_client: FaultSpec | None = None, seed: int = 0) -> None:
        self._listen = listen if isinstance(listen, tuple) else parse_address(listen, listening=True)
        self._target_cfg = target if isinstance(target, tuple) else parse_address(target, listening=False)
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ValueError(f"seed must be an integer, got {seed!r}")
        self.seed = seed
        self._specs = {TO_TARGET: to_target or FaultSpec(), TO_CLIENT: to_client or FaultSpec()}
        for d, s in self._specs.items():
            if not isinstance(s, FaultSpec):
                raise ValueError(f"{d} must be a FaultSpec, got {type(s).__name__}")
        self._rng = {TO_TARGET: random.Random(2 * seed), TO_CLIENT: random.Random(2 * seed + 1)}
        self.stats = {d: DirectionStats() for d in DIRECTIONS}
        self._cuts: dict[str, float] = {TO_TARGET: -math.inf, TO_CLIENT: -math.inf}  # manual cut end
        self._loop: asyncio.AbstractEventLoop | None = None
        self._sock: socket.socket | None = None
        self._target: tuple | None = None
        self._family = socket.AF_INET
        self._clients: dict[tuple[str, int], _Client] = {}
        self._by_fd: dict[int, _Client] = {}
        self._t0 = 0.0
        self._elapsed_at_stop = 0.0
        self._handles: set[asyncio.TimerHandle] = set()
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._packer = mavlink.MAVLink(None)

    # ---- specs ----------------------------------------------------------------------------
    @property
    def to_target(self) -> FaultSpec:
        return self._specs[TO_TARGET]

    @to_target.setter
    def to_target(self, spec: FaultSpec) -> None:
        self.set_spec(TO_TARGET, spec)

    @property
    def to_client(self) -> FaultSpec:
        return self._specs[TO_CLIENT]

    @to_client.setter
    def to_client(self, spec: FaultSpec) -> None:
        self.set_spec(TO_CLIENT, spec)

    def set_spec(self, direction: str, spec: FaultSpec) -> None:
        """Replace one direction's faults (takes effect for the next datagram)."""
        self._check_direction(direction)
        if not isinstance(spec, FaultSpec):
            raise ValueError(f"spec must be a FaultSpec, got {type(spec).__name__}")
        self._specs[direction] = spec

    @staticmethod
    def _check_direction(direction: str) -> None:
        if direction not in DIRECTIONS:
            raise ValueError(f"direction must be one of {DIRECTIONS}, got {direction!r}")

    def cut(self, duration_s: float, direction: str | None = None) -> None:
        """Drop everything in ``direction`` (None: both) for ``duration_s`` seconds from now."""
        if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s) and duration_s >= 0):
            raise ValueError(f"cut duration must be a finite number >= 0 s, got {duration_s!r}")
        now = self._now()
        for d in DIRECTIONS if direction is None else (direction,):
            self._check_direction(d)
            self._cuts[d] = now + float(duration_s)

    def is_cut(self, direction: str) -> bool:
        """True if ``direction`` is inside a cut (manual or scheduled) now."""
        return self._in_cut(direction, self._now())

    # ---- lifecycle ------------------------------------------------------------------------
    @property
    def listen_address(self) -> tuple[str, int] | None:
        """The bound listen (host, port) once started."""
        if self._sock is None:
            return None
        a = self._sock.getsockname()
        return (a[0], a[1])

    @property
    def clients(self) -> list[tuple[str, int]]:
        return list(self._clients)

    @property
    def elapsed_s(self) -> float:
        """Seconds since start() (the clock of scheduled cuts)."""
        if self._loop is None:
            return self._elapsed_at_stop
        return self._now() - self._t0

    async def start(self) -> "FaultProxy":
        if self._loop is not None:
            raise RuntimeError("FaultProxy already started")
        loop = asyncio.get_running_loop()
        host, port = self._target_cfg
        try:
            infos = socket.getaddrinfo(host, port, socket.AF_UNSPEC, socket.SOCK_DGRAM)
        except socket.gaierror as e:
            raise OSError(e.errno, f"cannot resolve target {host!r}: {e.strerror}") from None
        infos.sort(key=lambda i: 0 if i[0] == socket.AF_INET else 1)
        self._family, self._target = infos[0][0], infos[0][4]
        lhost, lport = self._listen
        fam = socket.AF_INET6 if ":" in lhost else socket.AF_INET
        s = socket.socket(fam, socket.SOCK_DGRAM)
        try:
            s.setblocking(False)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            s.bind((lhost, lport))
        except OSError as e:
            s.close()
            raise OSError(e.errno, f"cannot listen on {lhost}:{lport}: {e.strerror or e}") from None
        self._sock = s
        self._loop = loop
        self._t0 = loop.time()
        loop.add_reader(s.fileno(), self._on_listen_readable)
        return self

    async def stop(self) -> None:
        """Close every socket; delayed datagrams still pending are discarded. Idempotent."""
        loop = self._loop
        if loop is not None:
            self._elapsed_at_stop = loop.time() - self._t0
        for h in list(self._handles):
            h.cancel()
        self._handles.clear()
        for st in self.stats.values():
            st.in_flight = 0
        if loop is not None and self._sock is not None:
            loop.remove_reader(self._sock.fileno())
            self._sock.close()
        self._sock = None
        for c in list(self._clients.values()):
            self._close_client(c)
        self._loop = None

    async def __aenter__(self) -> "FaultProxy":
        return await self.start()

    async def __aexit__(self, *exc: Any) -> None:
        await self.stop()

    def _now(self) -> float:
        loop = self._loop
        if loop is None:
            try:
                loop = asyncio.get_running_loop()
            except RuntimeError:
                import time

                return time.monotonic()
        return loop.time()

    # ---- clients --------------------------------------------------------------------------
    def _client_for(self, addr: tuple[str, int], now: float) -> _Client | None:
        c = self._clients.get(addr)
        if c is not None:
            c.last_heard = now
            return c
        if len(self._clients) >= MAX_CLIENTS:
            oldest = min(self._clients.values(), key=lambda x: x.last_heard)
            self._close_client(oldest)
        try:
            s = socket.socket(self._family, socket.SOCK_DGRAM)
            s.setblocking(False)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            s.bind(("::" if self._family == socket.AF_INET6 else "0.0.0.0", 0))
        except OSError as e:
            log.warning("fault proxy: cannot open an upstream socket for %s: %s", addr, e)
            return None
        c = _Client(addr, s, now)
        self._clients[addr] = c
        self._by_fd[s.fileno()] = c
        self._loop.add_reader(s.fileno(), self._on_upstream_readable, c)
        return c

    def _close_client(self, c: _Client) -> None:
        self._clients.pop(c.addr, None)
        fd = c.sock.fileno()
        self._by_fd.pop(fd, None)
        if self._loop is not None and fd >= 0:
            self._loop.remove_reader(fd)
        c.sock.close()

    # ---- the data path --------------------------------------------------------------------
    def _on_listen_readable(self) -> None:
        sock = self._sock
        now = self._now()
        for _ in range(MAX_DATAGRAMS_PER_WAKEUP):
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:  # ICMP port unreachable etc.: keep going
                log.debug("fault proxy: recvfrom: %s", e)
                return
            c = self._client_for((addr[0], addr[1]), now)
            if c is None:
                continue
            self._handle(TO_TARGET, data, c.sock, self._target, now)

    def _on_upstream_readable(self, c: _Client) -> None:
        now = self._now()
        for _ in range(MAX_DATAGRAMS_PER_WAKEUP):
            try:
                data, _addr = c.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:
                log.debug("fault proxy: upstream recvfrom: %s", e)
                return
            self._handle(TO_CLIENT, data, self._sock, c.addr, now)

    def _in_cut(self, direction: str, now: float) -> bool:
        if now < self._cuts[direction]:
            return True
        spec = self._specs[direction]
        if spec.cut_start_s is not None and spec.cut_duration_s > 0:
            t = now - self._t0
            return spec.cut_start_s <= t < spec.cut_start_s + spec.cut_duration_s
        return False

    def _handle(self, direction: str, data: bytes, sock: socket.socket, dest: Any, now: float) -> None:
        st = self.stats[direction]
        st.received += 1
        st.bytes_in += len(data)
        spec = self._specs[direction]
        rng = self._rng[direction]
        if self._in_cut(direction, now):
            st.cut += 1
            return
        if spec.clean:
            self._send(st, sock, data, dest)
            return
        # One draw per fault kind, always in this order, so a run is reproducible for a given seed
        # whatever the outcome of the earlier draws.
        r_loss, r_nan, r_corrupt, r_dup, r_reorder = (rng.random() * 100.0 for _ in range(5))
        jitter = rng.uniform(-spec.jitter_ms, spec.jitter_ms) if spec.jitter_ms else 0.0
        if r_loss < spec.loss_pct:
            st.lost += 1
            return
        if r_nan < spec.nan_pct:
            poisoned = self._poison(data, rng)
            if poisoned is not None:
                data = poisoned
                st.poisoned += 1
        if r_corrupt < spec.corrupt_pct and data:
            buf = bytearray(data)
            for _ in range(rng.randint(1, spec.corrupt_bits)):
                i = rng.randrange(len(buf) * 8)
                buf[i >> 3] ^= 1 << (i & 7)
            data = bytes(buf)
            st.corrupted += 1
        delay_ms = max(0.0, spec.latency_ms + jitter)
        if r_reorder < spec.reorder_pct:
            delay_ms += spec.reorder_ms
            st.reordered += 1
        copies = 2 if r_dup < spec.duplicate_pct else 1
        if copies == 2:
            st.duplicated += 1
        for _ in range(copies):
            if delay_ms <= 0.0:
                self._send(st, sock, data, dest)
            else:
                self._send_later(st, delay_ms * 1e-3, sock, data, dest)

    def _send_later(self, st: DirectionStats, delay_s: float, sock: socket.socket, data: bytes, dest: Any) -> None:
        if st.in_flight >= MAX_IN_FLIGHT:
            st.overflow += 1
            return
        st.in_flight += 1
        st.delayed += 1
        handle: list[asyncio.TimerHandle] = []

        def fire() -> None:
            self._handles.discard(handle[0])
            st.in_flight -= 1
            if sock.fileno() >= 0:  # its client may have been evicted meanwhile
                self._send(st, sock, data, dest)

        h = self._loop.call_later(delay_s, fire)
        handle.append(h)
        self._handles.add(h)

    @staticmethod
    def _send(st: DirectionStats, sock: socket.socket, data: bytes, dest: Any) -> None:
        try:
            n = sock.sendto(data, dest)
        except OSError as e:  # full buffer, unreachable: a lost datagram, never an exception
            st.send_errors += 1
            log.debug("fault proxy: sendto %s: %s", dest, e)
            return
        st.forwarded += 1
        st.bytes_out += n

    def _poison(self, data: bytes, rng: random.Random) -> bytes | None:
        """One float field of the datagram's (single) known MAVLink frame set to NaN/+-Inf, re-packed with a
        valid CRC (unsigned: a signed link will reject it). None if there is nothing to poison."""
        p = self._parser
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = mavlink.HEADER_LEN_V1 + 2
        p.have_prefix_error = False
        try:
            msgs = p.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - anything undecodable is forwarded untouched
            return None
        good = [m for m in msgs if m._header.msgId >= 0]
        if len(good) != 1:
            return None
        m = good[0]
        floats = [(n, t) for n, t in zip(m.fieldnames, m.fieldtypes) if t in ("float", "double")]
        if not floats:
            return None
        name, _ = floats[rng.randrange(len(floats))]
        value = _POISON_VALUES[rng.randrange(len(_POISON_VALUES))]
        cur = getattr(m, name)
        if isinstance(cur, (list, tuple)):
            cur = list(cur)
            cur[rng.randrange(len(cur))] = value
            setattr(m, name, cur)
        else:
            setattr(m, name, value)
        hdr = m._header
        pk = self._packer
        pk.srcSystem, pk.srcComponent, pk.seq = hdr.srcSystem, hdr.srcComponent, hdr.seq
        try:
            return bytes(m.pack(pk))
        except Exception:  # noqa: BLE001
            return None

    def snapshot(self) -> dict:
        """{'elapsed_s', 'clients', 'to_target': {...}, 'to_client': {...}} of the counters."""
        return {"elapsed_s": self.elapsed_s, "clients": len(self._clients),
                **{d: self.stats[d].snapshot() for d in DIRECTIONS}}

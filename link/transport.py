"""One MAVLink 2 endpoint for both ends of the link (the GCS/offboard app and the bundled emulator).

Connection strings, non-blocking sockets/serial, robust parsing, MAVLink 2 signing done in the spec's order,
sequence-gap loss accounting and UDP peer learning live here once, so both ends get the same fixes for the
pymavlink pitfalls listed in reference/mavlink-notes.md part 2:

- Robust parsing: pymavlink's parser with ``robust_parsing=True`` (strict mode loses the good message that
  precedes a bad one). Each UDP datagram is parsed in isolation (a truncated frame cannot swallow the next
  datagram), and after a frame with a bad CRC whose declared length is evidently wrong (no frame marker
  follows it) the parser re-scans from the byte after its marker, so a corrupted length byte does not eat
  the frames behind it. BAD_DATA and ``UNKNOWN_<id>`` never reach the caller (pymavlink checks neither CRC
  nor signature of unknown ids), they are only counted.
- Signing: pymavlink's ``check_signature`` stores the stream timestamp before checking the HMAC, so one forged
  future-timestamp frame blocks a legit stream forever. We parse with a key-less parser and verify each
  frame ourselves: HMAC first (``hmac.compare_digest``), then the replay window per (sysid, compid, link_id),
  and only a correctly signed frame may raise the local timestamp. Unsigned frames are dropped unless their
  msg id is in ``SigningConfig.allow_unsigned``. Outgoing timestamps are max(clock, stored + 1) and persisted.
  An endpoint WITHOUT a key accepts signed frames unchecked (as MAVLink's C library and pymavlink do): a
  receiver that does not require signing has no means and no reason to reject them.
- Loss accounting per (sysid, compid) that reordering and duplicates cannot inflate.
- Values are not checked: NaN/Inf in decoded float fields pass through unchanged; the session layer flags them.

Message objects are pymavlink's (``msg.get_type()``, ``msg.get_srcSystem()``, fields as attributes). With
signing on, ``msg.get_signed()`` is True for authenticated messages; messages admitted unsigned through
``allow_unsigned`` have ``get_signed() == False`` and do not count as link liveness
(``LinkStats.last_rx_monotonic``) nor teach a UDP peer address.

udpin learns a peer address only from a datagram that carried an accepted (with signing: authenticated)
message, so a stray host sending junk gets no telemetry; learned peers expire after ``peer_expiry_s`` and the
table is bounded (least recently heard evicted). Use ``ep.mav`` only to build/pack messages: parsing with it
would bring back pymavlink's flawed signature check. An endpoint is meant for one thread (the event loop);
an exception raised by the ``attach`` callback propagates to the loop's exception handler.
"""

from __future__ import annotations

import os

# Pitfall "MAVLINK20 unset before import": mavutil would otherwise load the MAVLink 1 dialect. We import the
# v2.0 dialect directly, but set the variable too so any mavutil imported later (e.g. a tlog reader) agrees.
os.environ["MAVLINK20"] = "1"

import errno  # noqa: E402
import hashlib  # noqa: E402
import hmac  # noqa: E402
import logging  # noqa: E402
import math  # noqa: E402
import re  # noqa: E402
import select  # noqa: E402
import socket  # noqa: E402
import time  # noqa: E402
from dataclasses import asdict, dataclass, field  # noqa: E402
from typing import Any, Callable  # noqa: E402

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

__all__ = [
    "mavlink",
    "EndpointUrl",
    "parse_url",
    "SigningConfig",
    "LinkStats",
    "MavEndpoint",
    "signing_timestamp_now",
]

log = logging.getLogger(__name__)

# --- limits (bounded work per call and bounded tables, so a flood cannot starve the loop or grow memory) ---
MAX_DATAGRAMS_PER_CALL = 256  # UDP datagrams drained per receive()/reader callback
MAX_STREAM_READS_PER_CALL = 16  # stream chunks drained per connection per call
STREAM_READ_CHUNK = 4096  # small chunks bound the cost of a parser re-scan after a corrupt frame
MAX_UDP_PEERS = 8  # learned udpin peers (least recently heard evicted first)
MAX_TCP_CLIENTS = 8  # tcpin clients; further connections are closed at once
MAX_TX_BUFFER = 256 * 1024  # per stream connection; whole messages are dropped beyond it
MAX_SIGNING_STREAMS = 64  # replay-window table (only frames with a valid HMAC can add streams)
MAX_SEQ_STREAMS = 256  # loss-accounting table
TCP_RECONNECT_S = 1.0  # tcp client: delay before reconnecting after the connection is lost
DEFAULT_SERIAL_BAUD = 115200  # pymavlink's default

# --- MAVLink 2 signing constants (mavlink.io guide/message_signing) ---
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z
SIGNING_UNITS_PER_S = 100_000  # timestamps count 10 us units
NEW_STREAM_MAX_AGE = 60 * SIGNING_UNITS_PER_S  # a new stream may be at most 60 s behind our timestamp
_TS_FILE_RESERVE = SIGNING_UNITS_PER_S  # persisted value runs 1 s ahead, so a crash cannot make us reuse one
_TS_PERSIST_PERIOD_S = 1.0

_STX_V1 = mavlink.PROTOCOL_MARKER_V1  # 0xFE
_STX_V2 = mavlink.PROTOCOL_MARKER_V2  # 0xFD
_IFLAG_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
_SIG_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN  # 13 = link_id(1) + timestamp(6) + signature(6)
_ID_BAD = mavlink.MAVLINK_MSG_ID_BAD_DATA
_ID_UNKNOWN = mavlink.MAVLINK_MSG_ID_UNKNOWN
_PARSER_IDLE_EXPECTED = mavlink.HEADER_LEN_V1 + 2  # pymavlink's reset value of MAVLink.expected_length

_SEQ_WINDOW = 128  # backwards seq jumps up to this are reorders/duplicates, not ~255 lost
_GAP_MASK = (1 << (_SEQ_WINDOW + 1)) - 1


def signing_timestamp_now() -> int:
    """Current wall-clock time as a MAVLink signing timestamp (10 us units since 2015-01-01 UTC)."""
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * SIGNING_UNITS_PER_S)


# =====================================================================================================
# Connection strings
# =====================================================================================================


@dataclass(frozen=True)
class EndpointUrl:
    """A parsed connection string. Network schemes set host/port, 'serial' sets device/baud."""

    scheme: str  # 'udpin' | 'udpout' | 'tcp' | 'tcpin' | 'serial'
    host: str | None
    port: int | None
    device: str | None  # serial device path
    baud: int | None

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"{self.device},{self.baud}"
        host = f"[{self.host}]" if self.host and ":" in self.host else self.host
        return f"{self.scheme}:{host}:{self.port}"


_SCHEME_ALIASES = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp", "tcpout": "tcp",
                   "tcpin": "tcpin"}
_UNSUPPORTED_SCHEMES = {"udpbcast", "mcast", "ws", "wss", "wsserver", "serial_flowcontrol", "raw", "file"}
_USAGE = ("expected 'udpin:HOST:PORT', 'udpout:HOST:PORT', 'udp:HOST:PORT' (= udpin), 'tcp:HOST:PORT', "
          "'tcpin:HOST:PORT' or a serial device such as '/dev/ttyUSB0' or '/dev/ttyUSB0,57600'")


def _check_baud(baud: Any, url: str) -> int:
    if isinstance(baud, bool):
        raise ValueError(f"bad baud rate {baud!r} for {url!r}: expected a positive integer")
    try:
        value = int(baud)
    except (TypeError, ValueError):
        raise ValueError(f"bad baud rate {baud!r} for {url!r}: expected a positive integer") from None
    if value <= 0 or (isinstance(baud, float) and value != baud):
        raise ValueError(f"bad baud rate {baud!r} for {url!r}: expected a positive integer")
    return value


def _serial_url(device: str, url_baud: str | None, baud: int | None, url: str) -> EndpointUrl:
    if not device:
        raise ValueError(f"bad connection string {url!r}: empty serial device; {_USAGE}")
    if url_baud is not None:
        b = _check_baud(url_baud, url)
    elif baud is not None:
        b = baud
    else:
        b = DEFAULT_SERIAL_BAUD
    return EndpointUrl("serial", None, None, device, b)


def parse_url(url: str, baud: int | None = None) -> EndpointUrl:
    """Parse a pymavlink-style connection string (MAVSDK's 'scheme://' spelling is accepted too).

    'udpin:0.0.0.0:14540' binds; 'udpout:127.0.0.1:14540' sends to that address; 'udp:' means udpin;
    'tcp:HOST:PORT' connects; 'tcpin:0.0.0.0:5760' listens; a device path ('/dev/ttyUSB0', 'COM3') is a
    serial port whose baud comes from ',57600' in the string, else from `baud`, else 115200.
    An empty host in udpin/tcpin means all interfaces; port 0 there means an ephemeral port.
    IPv6 hosts go in brackets: 'udpin:[::1]:14540'. Raises ValueError with a clear message.
    """
    if not isinstance(url, str):
        raise ValueError(f"connection string must be a str, got {type(url).__name__}")
    s = url.strip()
    if not s:
        raise ValueError(f"empty connection string; {_USAGE}")
    if baud is not None:
        baud = _check_baud(baud, s)
    if s.startswith("/") or re.fullmatch(r"(?i)COM\d+(,.*)?", s):
        device, sep, b = s.partition(",")
        return _serial_url(device.strip(), b.strip() if sep else None, baud, s)
    scheme, sep, rest = s.partition(":")
    if not sep:
        raise ValueError(f"bad connection string {s!r}: no scheme; {_USAGE}")
    scheme = scheme.lower()
    if rest.startswith("//"):
        rest = rest[2:]
    if scheme == "serial":
        # 'serial:/dev/ttyUSB0:57600' or MAVSDK's 'serial:///dev/ttyUSB0:57600'; a ',57600' suffix also works.
        device, b = rest, None
        if "," in rest:
            device, _, b = rest.partition(",")
        else:
            head, colon, tail = rest.rpartition(":")
            if colon and tail.isdigit():
                device, b = head, tail
        return _serial_url(device.strip(), b.strip() if b is not None else None, baud, s)
    if scheme in _UNSUPPORTED_SCHEMES:
        raise ValueError(f"connection scheme {scheme!r} in {s!r} is not supported; {_USAGE}")
    canonical = _SCHEME_ALIASES.get(scheme)
    if canonical is None:
        raise ValueError(f"unknown connection scheme {scheme!r} in {s!r}; {_USAGE}")
    if rest.startswith("["):
        host, bracket, port_s = rest[1:].partition("]")
        if not bracket or not port_s.startswith(":"):
            raise ValueError(f"bad connection string {s!r}: expected {canonical}:[IPV6]:PORT")
        port_s = port_s[1:]
    else:
        host, colon, port_s = rest.rpartition(":")
        if not colon:
            raise ValueError(f"bad connection string {s!r}: missing port; expected {canonical}:HOST:PORT")
        if ":" in host:
            raise ValueError(f"bad connection string {s!r}: put an IPv6 host in brackets, e.g. "
                             f"{canonical}:[::1]:14540")
    host = host.strip()
    port_s = port_s.strip()
    if not port_s.isdigit() or not 0 <= int(port_s) <= 65535:
        raise ValueError(f"bad port {port_s!r} in {s!r}: expected an integer 0..65535")
    port = int(port_s)
    listening = canonical in ("udpin", "tcpin")
    if not host:
        if not listening:
            raise ValueError(f"bad connection string {s!r}: {canonical} needs a host to send to")
        host = "0.0.0.0"
    if port == 0 and not listening:
        raise ValueError(f"bad connection string {s!r}: {canonical} needs a port in 1..65535")
    return EndpointUrl(canonical, host, port, None, None)


# =====================================================================================================
# Signing configuration
# =====================================================================================================


@dataclass(frozen=True)
class SigningConfig:
    """MAVLink 2 signing: a 32-byte secret key (never shown in repr), our outgoing link id, an optional file
    that persists the outgoing timestamp across restarts, and the msg ids accepted unsigned."""

    key: bytes = field(repr=False)
    link_id: int = 0
    timestamp_file: str | None = None
    allow_unsigned: frozenset[int] = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})

    def __post_init__(self) -> None:
        key = self.key
        if isinstance(key, (bytearray, memoryview)):
            key = bytes(key)
            object.__setattr__(self, "key", key)
        if not isinstance(key, bytes):
            raise ValueError(f"signing key must be bytes, got {type(key).__name__}")
        if len(key) != 32:
            raise ValueError(f"signing key must be exactly 32 bytes, got {len(key)}")
        if isinstance(self.link_id, bool) or not isinstance(self.link_id, int) or not 0 <= self.link_id <= 255:
            raise ValueError(f"signing link_id must be an integer 0..255, got {self.link_id!r}")
        if self.timestamp_file is not None:
            object.__setattr__(self, "timestamp_file", os.fspath(self.timestamp_file))
        ids = frozenset(self.allow_unsigned)
        for i in ids:
            if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < (1 << 24):
                raise ValueError(f"allow_unsigned must hold MAVLink msg ids (0..16777215), got {i!r}")
        object.__setattr__(self, "allow_unsigned", ids)

    @staticmethod
    def from_key_file(path: str | os.PathLike, link_id: int = 0,
                      timestamp_file: str | None = None) -> "SigningConfig":
        """Read a key file holding 64 hex characters (surrounding whitespace ignored) or 32 raw bytes."""
        with open(path, "rb") as f:
            data = f.read(4096)
        if len(data) == 32:
            key = data
        else:
            text = data.strip()
            try:
                key = bytes.fromhex(text.decode("ascii")) if len(text) == 64 else b""
            except (UnicodeDecodeError, ValueError):
                key = b""
            if len(key) != 32:
                raise ValueError(f"signing key file {os.fspath(path)!r} must hold 64 hex characters or "
                                 f"32 raw bytes (found {len(data)} bytes)")
        return SigningConfig(key=key, link_id=link_id, timestamp_file=timestamp_file)


# =====================================================================================================
# Link statistics
# =====================================================================================================


@dataclass(slots=True)
class LinkStats:
    """Plain counters of one endpoint (cheap to copy; `snapshot()` returns a dict incl. loss_pct)."""

    tx_msgs: int = 0
    tx_bytes: int = 0
    tx_errors: int = 0  # write errors, full buffers, no peer yet, unpackable messages
    rx_msgs: int = 0  # messages returned to the caller
    rx_bytes: int = 0  # all bytes read, good or bad
    bad_frames: int = 0  # frames failing CRC/length/flags checks, and truncated frames
    unknown_msgs: int = 0  # frames of msg ids unknown to the dialect (dropped)
    signing_rejected: int = 0  # signed frames with a wrong HMAC, replayed or too-old timestamps
    unsigned_rejected: int = 0  # unsigned frames while signing is on (ids not in allow_unsigned)
    lost: int = 0  # sequence-gap loss, robust to reordering and duplicates, summed over streams
    duplicates: int = 0  # repeated (or too-late-to-place) sequence numbers
    reordered: int = 0  # late packets that filled a gap counted as lost before
    last_rx_monotonic: float = 0.0  # time.monotonic() of the last good (authenticated) message, 0 if none
    junk_bytes: int = 0  # bytes skipped while hunting for a frame start (noise)
    peer_rejected: int = 0  # datagrams/connections from addresses outside allowed_peers

    def loss_pct(self) -> float:
        """Percentage of packets lost: lost / (lost + unique received) * 100, 0 when nothing was received."""
        expected = self.lost + self.rx_msgs - self.duplicates
        return 100.0 * self.lost / expected if expected > 0 and self.lost > 0 else 0.0

    def snapshot(self) -> dict:
        d = asdict(self)
        d["loss_pct"] = self.loss_pct()
        return d


# =====================================================================================================
# Internals: one stream connection (tcp client, tcpin client, serial port)
# =====================================================================================================


class _StreamConn:
    __slots__ = ("fd", "sock", "serial", "addr", "parser", "txbuf", "connecting", "writer_on")

    def __init__(self, fd: int, sock: socket.socket | None, serial_port: Any, addr: tuple[str, int],
                 parser: Any, connecting: bool = False) -> None:
        self.fd = fd
        self.sock = sock
        self.serial = serial_port
        self.addr = addr
        self.parser = parser
        self.txbuf = bytearray()
        self.connecting = connecting
        self.writer_on = False

    def read(self, n: int) -> bytes:
        if self.sock is not None:
            return self.sock.recv(n)
        return os.read(self.fd, n)

    def write(self, data: bytes | bytearray | memoryview) -> int:
        if self.sock is not None:
            return self.sock.send(data)
        return os.write(self.fd, data)

    def close(self) -> None:
        try:
            if self.sock is not None:
                self.sock.close()
            elif self.serial is not None:
                self.serial.close()
        except OSError:
            pass


def _new_parser() -> Any:
    p = mavlink.MAVLink(None, 0, 0)
    p.robust_parsing = True  # strict mode raises and loses the good message decoded before a bad one
    return p


def _reset_parser(p: Any, data: bytes | bytearray = b"") -> None:
    p.buf = bytearray(data)
    p.buf_index = 0
    p.expected_length = _PARSER_IDLE_EXPECTED
    p.have_prefix_error = False


def _addr2(addr: Any) -> tuple[str, int]:
    return (addr[0], addr[1])


# =====================================================================================================
# The endpoint
# =====================================================================================================


class MavEndpoint:
    """One MAVLink 2 endpoint (udpin, udpout, tcp, tcpin or serial) with non-blocking I/O.

    Build messages with ``ep.mav.<name>_encode(...)`` and send them with ``ep.send(msg)``
    (``ep.mav.<name>_send(...)`` also goes through ``ep.send``). Poll ``ep.receive()`` or
    ``ep.attach(loop, on_messages)`` to get the good messages in arrival order.

    ``allowed_peers``: numeric (host, port) pairs allowed to talk to us (port 0 = any port of that host);
    datagrams/connections from anyone else are dropped and counted in ``stats.peer_rejected``.
    """

    def __init__(self, url: str, *, source_system: int, source_component: int, baud: int | None = None,
                 signing: SigningConfig | None = None, peer_expiry_s: float = 10.0,
                 allowed_peers: set[tuple[str, int]] | None = None) -> None:
        self.url: EndpointUrl = parse_url(url, baud)
        for name, value, lo in (("source_system", source_system, 1), ("source_component", source_component, 0)):
            if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= 255:
                raise ValueError(f"{name} must be an integer {lo}..255, got {value!r}")
        if signing is not None and not isinstance(signing, SigningConfig):
            raise ValueError(f"signing must be a SigningConfig or None, got {type(signing).__name__}")
        if isinstance(peer_expiry_s, bool) or not isinstance(peer_expiry_s, (int, float)) \
                or math.isnan(peer_expiry_s) or peer_expiry_s <= 0:
            raise ValueError(f"peer_expiry_s must be > 0 s, got {peer_expiry_s!r}")
        self._allowed: set[tuple[str, int]] | None = None
        self._allowed_raw = None
        if allowed_peers is not None:
            raw = set()
            for p in allowed_peers:
                if not (isinstance(p, tuple) and len(p) == 2 and isinstance(p[0], str) and isinstance(p[1], int)
                        and not isinstance(p[1], bool) and 0 <= p[1] <= 65535):
                    raise ValueError(f"allowed_peers entries must be (host: str, port: int 0..65535), got {p!r}")
                raw.add(p)
            self._allowed_raw = raw
        self.stats = LinkStats()
        # Optional observer of every good frame, for .tlog recording: tap(is_tx, frame_bytes).
        # Called synchronously, so it must be cheap and must not raise.
        self.tap: Callable[[bool, bytes], None] | None = None
        self._signing = signing
        self._peer_expiry_s = float(peer_expiry_s)

        # The codec/packer the users see. Keys live in mav.signing (outgoing part only); incoming frames are
        # parsed by separate key-less parsers and verified by _verify(), never by pymavlink's check_signature.
        self.mav = mavlink.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        self.mav.send = self._mav_send  # so ep.mav.heartbeat_send(...) also takes our send path
        self._hmac_base = None
        self._sig_streams: dict[tuple[int, int, int], int] = {}
        self._ts_file = None
        self._ts_persisted = 0
        self._ts_next_persist = 0.0
        self._ts_warned = False
        if signing is not None:
            sig = self.mav.signing
            sig.secret_key = signing.key
            sig.sign_outgoing = True
            sig.link_id = signing.link_id
            self._hmac_base = hashlib.sha256(signing.key)
            self._ts_file = signing.timestamp_file
            stored = self._read_timestamp_file()
            sig.timestamp = max(signing_timestamp_now(), stored + 1 if stored is not None else 0)

        self._dgram_parser = _new_parser()
        self._seq: dict[tuple[int, int], list[int]] = {}  # (sys, comp) -> [last_seq, gap_bits, rx, lost]
        self._sock: socket.socket | None = None  # udp socket or tcpin listener
        self._target: tuple[str, int] | None = None  # udpout destination
        self._udp_peers: dict[tuple[str, int], float] = {}  # udpin learned peers -> last heard (monotonic)
        self._conns: list[_StreamConn] = []
        self._loop = None
        self._on_messages: Callable[[list], None] | None = None
        self._reconnect_handle = None
        self._reconnect_at = 0.0
        self._tcp_addr = None  # resolved tcp client destination (family, sockaddr)
        self._opened = False
        self._closed = False

    def __repr__(self) -> str:
        return (f"MavEndpoint({str(self.url)!r}, sys={self.mav.srcSystem}, comp={self.mav.srcComponent}, "
                f"signing={'on' if self._signing else 'off'}, open={self._opened and not self._closed})")

    def __enter__(self) -> "MavEndpoint":
        self.open()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ------------------------------------------------------------------ open / close
    def open(self) -> None:
        """Bind/connect the non-blocking socket(s) or open the serial port. OSError with a clear message."""
        if self._opened:
            raise RuntimeError(f"{self.url} is already open")
        if self._closed:
            raise RuntimeError(f"{self.url} was closed; create a new MavEndpoint")
        u = self.url
        try:
            if self._allowed_raw is not None:
                self._allowed = {(self._resolve_numeric(h), p) for h, p in self._allowed_raw}
            if u.scheme in ("udpin", "udpout"):
                self._open_udp()
                if self._allowed is not None and self._target is not None:
                    self._allowed.add(self._target)  # udpout always hears its own target
            elif u.scheme == "tcpin":
                self._open_tcpin()
            elif u.scheme == "tcp":
                self._connect_tcp(initial=True)
            else:
                self._open_serial()
        except OSError as e:
            self._close_fds()
            raise OSError(e.errno, f"cannot open {u}: {e.strerror or e}") from e
        self._opened = True

    def close(self) -> None:
        """Detach, close every fd and persist the signing timestamp. Idempotent."""
        if self._closed:
            return
        self.detach()
        self._close_fds()
        if self._signing is not None and self._ts_file is not None and self._opened:
            self._persist_timestamp(self.mav.signing.timestamp)
        self._closed = True

    def _close_fds(self) -> None:
        for c in self._conns:
            c.close()
        self._conns = []
        if self._sock is not None:
            try:
                self._sock.close()
            except OSError:
                pass
            self._sock = None

    @staticmethod
    def _resolve_numeric(host: str) -> str:
        if host in ("", "0.0.0.0", "::"):
            return host
        try:
            return socket.getaddrinfo(host, None)[0][4][0]
        except socket.gaierror as e:
            raise OSError(e.errno, f"cannot resolve {host!r}: {e.strerror}") from None

    @staticmethod
    def _addrinfo(host: str, port: int, socktype: int, passive: bool) -> tuple:
        flags = socket.AI_PASSIVE if passive else 0
        try:
            infos = socket.getaddrinfo(host, port, socket.AF_UNSPEC, socktype, 0, flags)
        except socket.gaierror as e:
            raise OSError(e.errno, f"cannot resolve {host!r}: {e.strerror}") from None
        # Prefer IPv4 (the MAVLink world's default) when a name resolves to both.
        infos.sort(key=lambda i: 0 if i[0] == socket.AF_INET else 1)
        return infos[0]

    def _open_udp(self) -> None:
        u = self.url
        passive = u.scheme == "udpin"
        family, _, _, _, sockaddr = self._addrinfo(u.host, u.port, socket.SOCK_DGRAM, passive)
        s = socket.socket(family, socket.SOCK_DGRAM)
        self._sock = s
        s.setblocking(False)
        try:  # room for bursts; best effort
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        except OSError:
            pass
        if passive:
            # No SO_REUSEADDR: two UDP listeners sharing a port would silently split the traffic.
            s.bind(sockaddr)
        else:
            self._target = _addr2(sockaddr)
            # udpout also receives replies on this socket (bound to an ephemeral port by the first sendto;
            # bind now so local_address is known and replies can arrive before we send).
            s.bind(("::" if family == socket.AF_INET6 else "0.0.0.0", 0))

    def _open_tcpin(self) -> None:
        u = self.url
        family, _, _, _, sockaddr = self._addrinfo(u.host, u.port, socket.SOCK_STREAM, True)
        s = socket.socket(family, socket.SOCK_STREAM)
        self._sock = s
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # restart without waiting out TIME_WAIT
        s.setblocking(False)
        s.bind(sockaddr)
        s.listen(MAX_TCP_CLIENTS)

    def _connect_tcp(self, initial: bool = False) -> None:
        u = self.url
        if self._tcp_addr is None:
            family, _, _, _, sockaddr = self._addrinfo(u.host, u.port, socket.SOCK_STREAM, False)
            self._tcp_addr = (family, sockaddr)
        family, sockaddr = self._tcp_addr
        try:
            s = socket.socket(family, socket.SOCK_STREAM)
        except OSError as e:  # e.g. out of file descriptors
            if initial:
                raise
            log.warning("%s: cannot create socket for reconnect: %s", u, e)
            self._schedule_reconnect()
            return
        s.setblocking(False)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # small frames must not wait for Nagle
        err = s.connect_ex(sockaddr)
        if err not in (0, errno.EINPROGRESS, errno.EWOULDBLOCK):
            s.close()
            if initial:
                raise OSError(err, os.strerror(err))
            log.debug("tcp reconnect to %s failed: %s", u, os.strerror(err))
            self._schedule_reconnect()
            return
        conn = _StreamConn(s.fileno(), s, None, _addr2(sockaddr), _new_parser(), connecting=err != 0)
        self._add_conn(conn)

    def _open_serial(self) -> None:
        try:
            import serial  # pyserial, imported lazily: only serial links need it
        except ImportError:
            raise RuntimeError("serial connections need pyserial: pip install pyserial") from None
        u = self.url
        try:
            port = serial.Serial(port=u.device, baudrate=u.baud, timeout=0, write_timeout=0)
        except serial.SerialException as e:
            eno = getattr(e, "errno", None) or 5  # EIO when pyserial gives none
            raise OSError(eno, str(e)) from None
        fd = port.fileno()
        os.set_blocking(fd, False)
        self._add_conn(_StreamConn(fd, None, port, (u.device, u.baud), _new_parser()))

    # ------------------------------------------------------------------ asyncio integration
    def attach(self, loop: Any, on_messages: Callable[[list], None]) -> None:
        """Register every fd with ``loop.add_reader``; ``on_messages(list_of_msgs)`` gets each non-empty batch."""
        if not self._opened or self._closed:
            raise RuntimeError(f"{self.url}: open() before attach()")
        if self._loop is not None:
            self.detach()
        if loop is None:
            import asyncio  # only when asked to find the loop itself

            loop = asyncio.get_running_loop()
        self._loop = loop
        self._on_messages = on_messages
        if self._sock is not None:
            loop.add_reader(self._sock.fileno(), self._on_sock_readable)
        for c in self._conns:
            self._register(c)
        if self.url.scheme == "tcp" and not self._conns:
            self._schedule_reconnect()

    def detach(self) -> None:
        """Remove every reader/writer from the loop (the endpoint stays open; poll receive() instead)."""
        loop = self._loop
        if loop is None:
            return
        if self._sock is not None:
            loop.remove_reader(self._sock.fileno())
        for c in self._conns:
            loop.remove_reader(c.fd)
            if c.writer_on:
                loop.remove_writer(c.fd)
                c.writer_on = False
        if self._reconnect_handle is not None:
            self._reconnect_handle.cancel()
            self._reconnect_handle = None
        self._loop = None
        self._on_messages = None

    def _deliver(self, msgs: list) -> None:
        if msgs and self._on_messages is not None:
            self._tap_rx(msgs)
            self._on_messages(msgs)

    def _tap_rx(self, msgs: list) -> None:
        tap = self.tap
        if tap is not None:
            for m in msgs:
                tap(False, bytes(m.get_msgbuf()))

    def _on_sock_readable(self) -> None:
        out: list = []
        if self.url.scheme == "tcpin":
            self._accept_clients()
        else:
            self._drain_udp(out)
        self._deliver(out)

    def _on_conn_readable(self, conn: _StreamConn) -> None:
        out: list = []
        self._drain_conn(conn, out)
        self._deliver(out)

    def _on_conn_writable(self, conn: _StreamConn) -> None:
        self._flush(conn)

    def _register(self, conn: _StreamConn) -> None:
        if self._loop is not None:
            self._loop.add_reader(conn.fd, self._on_conn_readable, conn)
            self._update_writer(conn)

    def _update_writer(self, conn: _StreamConn) -> None:
        loop = self._loop
        if loop is None:
            return
        want = conn.connecting or bool(conn.txbuf)
        if want and not conn.writer_on:
            loop.add_writer(conn.fd, self._on_conn_writable, conn)
            conn.writer_on = True
        elif not want and conn.writer_on:
            loop.remove_writer(conn.fd)
            conn.writer_on = False

    def _add_conn(self, conn: _StreamConn) -> None:
        self._conns.append(conn)
        self._register(conn)

    def _drop_conn(self, conn: _StreamConn, why: str) -> None:
        if conn not in self._conns:
            return
        log.info("%s: connection %s closed (%s)", self.url, conn.addr, why)
        if self._loop is not None:
            self._loop.remove_reader(conn.fd)
            if conn.writer_on:
                self._loop.remove_writer(conn.fd)
        conn.writer_on = False
        self._conns.remove(conn)
        conn.close()
        if self.url.scheme == "tcp" and not self._closed:
            self._schedule_reconnect()

    def _schedule_reconnect(self) -> None:
        self._reconnect_at = time.monotonic() + TCP_RECONNECT_S
        if self._loop is not None and self._reconnect_handle is None:
            self._reconnect_handle = self._loop.call_later(TCP_RECONNECT_S, self._reconnect_cb)

    def _reconnect_cb(self) -> None:
        self._reconnect_handle = None
        if not self._closed and not self._conns:
            self._connect_tcp()

    def _maybe_reconnect(self) -> None:
        if self.url.scheme == "tcp" and not self._conns and self._opened and not self._closed \
                and time.monotonic() >= self._reconnect_at and self._reconnect_handle is None:
            self._connect_tcp()

    # ------------------------------------------------------------------ sending
    def _mav_send(self, mavmsg: Any, force_mavlink1: bool = False) -> None:
        self.send(mavmsg)

    def send(self, msg: Any) -> bool:
        """Pack (and sign when signing is on) `msg` and write it without blocking.

        Returns False and counts tx_errors on a write error, a full buffer, when no peer is known yet (udpin
        before the first datagram, tcpin without clients) or when the message cannot be packed.
        """
        if not self._opened or self._closed:
            self.stats.tx_errors += 1
            return False
        mav = self.mav
        if self._signing is not None:
            now = signing_timestamp_now()
            if now > mav.signing.timestamp:
                mav.signing.timestamp = now  # outgoing timestamp = max(clock, last + 1)
        try:
            buf = msg.pack(mav)
        except Exception as e:  # struct.error / IndexError / TypeError on out-of-range or malformed fields
            self.stats.tx_errors += 1
            log.warning("%s: cannot pack %s: %s", self.url, getattr(msg, "get_type", lambda: msg)(), e)
            return False
        mav.seq = (mav.seq + 1) & 0xFF
        ok = self._write(buf)
        if ok:
            self.stats.tx_msgs += 1
            if self.tap is not None:
                self.tap(True, bytes(buf))
        if self._ts_file is not None:
            ts = mav.signing.timestamp
            if ts >= self._ts_persisted or time.monotonic() >= self._ts_next_persist:
                self._persist_timestamp(ts + _TS_FILE_RESERVE)
        return ok

    def send_raw(self, data: bytes) -> bool:
        """Write already-framed bytes (counted as one message) to every destination, without blocking."""
        if not self._opened or self._closed:
            self.stats.tx_errors += 1
            return False
        ok = self._write(bytes(data))
        if ok:
            self.stats.tx_msgs += 1
        return ok

    def _write(self, buf: bytes) -> bool:
        scheme = self.url.scheme
        st = self.stats
        if scheme == "udpout":
            return self._sendto(buf, self._target)
        if scheme == "udpin":
            peers = self._live_peers()
            if not peers:
                st.tx_errors += 1
                return False
            ok = True
            for addr in peers:
                ok = self._sendto(buf, addr) and ok
            return ok
        self._maybe_reconnect()
        if not self._conns:
            st.tx_errors += 1
            return False
        ok = True
        for conn in list(self._conns):
            ok = self._queue(conn, buf) and ok
        return ok

    def _sendto(self, buf: bytes, addr: tuple[str, int] | None) -> bool:
        try:
            n = self._sock.sendto(buf, addr)
        except OSError as e:  # BlockingIOError when the socket buffer is full: drop, never block
            self.stats.tx_errors += 1
            log.debug("%s: sendto %s failed: %s", self.url, addr, e)
            return False
        self.stats.tx_bytes += n
        return True

    def _queue(self, conn: _StreamConn, buf: bytes) -> bool:
        if conn.connecting and not self._check_connected(conn):
            if conn not in self._conns:
                self.stats.tx_errors += 1
                return False
        if len(conn.txbuf) + len(buf) > MAX_TX_BUFFER:
            self.stats.tx_errors += 1  # drop whole messages so the byte stream stays frame-aligned
            return False
        conn.txbuf += buf
        if not conn.connecting:
            self._flush(conn)
        return conn in self._conns

    def _flush(self, conn: _StreamConn) -> None:
        if conn.connecting and not self._check_connected(conn):
            return
        while conn.txbuf:
            try:
                n = conn.write(conn.txbuf)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:
                self.stats.tx_errors += 1
                self._drop_conn(conn, f"write: {e}")
                return
            if n <= 0:
                break
            self.stats.tx_bytes += n
            del conn.txbuf[:n]
        self._update_writer(conn)

    def _check_connected(self, conn: _StreamConn) -> bool:
        """Non-blocking check whether a pending TCP connect finished; drops the connection if it failed."""
        try:
            poller = select.poll()  # poll, not select: no FD_SETSIZE limit
            poller.register(conn.fd, select.POLLOUT)
            ready = bool(poller.poll(0))
        except (AttributeError, OSError):  # no poll() on this platform
            ready = bool(select.select([], [conn.fd], [], 0)[1])
        if not ready:
            return False
        err = conn.sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
        if err:
            self._drop_conn(conn, f"connect: {os.strerror(err)}")
            return False
        conn.connecting = False
        log.info("%s: connected", self.url)
        self._update_writer(conn)
        return True

    # ------------------------------------------------------------------ signing timestamp persistence
    def _read_timestamp_file(self) -> int | None:
        path = self._ts_file
        if path is None:
            return None
        try:
            with open(path, "r", encoding="ascii") as f:
                value = int(f.read(64).strip())
            return value if value >= 0 else None
        except FileNotFoundError:
            return None
        except (OSError, ValueError, UnicodeDecodeError) as e:
            log.warning("ignoring unreadable signing timestamp file %r: %s", path, e)
            return None

    def _persist_timestamp(self, value: int) -> None:
        """Atomic write (temp file + os.replace). No fsync: it can stall for tens of ms on SD cards; after a
        power cut the clock (or the previous file) still bounds the timestamp from below."""
        path = self._ts_file
        self._ts_persisted = value
        self._ts_next_persist = time.monotonic() + _TS_PERSIST_PERIOD_S
        tmp = f"{path}.tmp{os.getpid()}"
        try:
            with open(tmp, "w", encoding="ascii") as f:
                f.write(f"{value}\n")
            os.replace(tmp, path)
        except OSError as e:
            if not self._ts_warned:
                log.warning("cannot persist signing timestamp to %r: %s", path, e)
                self._ts_warned = True

    # ------------------------------------------------------------------ receiving
    def receive(self) -> list:
        """Drain what is readable now (bounded per call), return the good messages in arrival order."""
        out: list = []
        if not self._opened or self._closed:
            return out
        if self.url.scheme in ("udpin", "udpout"):
            self._drain_udp(out)
            self._tap_rx(out)
            return out
        if self.url.scheme == "tcpin":
            self._accept_clients()
        else:
            self._maybe_reconnect()
        for conn in list(self._conns):
            self._drain_conn(conn, out)
        self._tap_rx(out)
        return out

    def _allowed_addr(self, addr: tuple[str, int]) -> bool:
        allowed = self._allowed
        return allowed is None or addr in allowed or (addr[0], 0) in allowed

    def _drain_udp(self, out: list) -> None:
        sock = self._sock
        st = self.stats
        learn = self.url.scheme == "udpin"
        for _ in range(MAX_DATAGRAMS_PER_CALL):
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:  # e.g. ICMP errors reported on some platforms; keep the link alive
                log.debug("%s: recvfrom: %s", self.url, e)
                return
            st.rx_bytes += len(data)
            addr = _addr2(addr)
            if self._allowed is not None and not self._allowed_addr(addr):
                st.peer_rejected += 1
                continue
            p = self._dgram_parser
            n = len(data)
            # Fast path: the usual datagram holds exactly one frame; decode it without the byte-wise
            # state machine (same checks: pymavlink's decode verifies length, CRC and header).
            b0 = data[0] if n else 0
            if b0 == _STX_V2 and n >= 12 and not data[2] & ~_IFLAG_SIGNED \
                    and n == data[1] + (25 if data[2] & _IFLAG_SIGNED else 12):
                single = True
            else:
                single = b0 == _STX_V1 and n >= 8 and n == data[1] + 8
            if single:
                try:
                    m = p.decode(bytearray(data))
                except mavlink.MAVError:
                    st.bad_frames += 1
                    continue
                mid = m._header.msgId
                if mid < 0:
                    st.unknown_msgs += 1
                    continue
                r = self._accept(m)
                if r:
                    out.append(m)
                    if r == 2 and learn:
                        self._learn_peer(addr)
                continue
            _reset_parser(p)  # each datagram in isolation: no truncated frame carries over
            authenticated = self._feed(p, data, out)
            if p.buf_len() > 0:
                self._resync_leftover(p, out)
            if authenticated and learn:
                self._learn_peer(addr)

    def _resync_leftover(self, p: Any, out: list) -> None:
        """A datagram ended inside a frame: count it as truncated and re-scan its remaining bytes
        (< 280 bytes, so this is bounded) for frames hidden behind a corrupt header."""
        guard = 0
        while p.buf_len() > 0 and guard < 300:
            guard += 1
            self.stats.bad_frames += 1
            rest = bytes(p.buf[p.buf_index + 1:])
            i = _find_stx(rest)
            _reset_parser(p)
            if i < 0:
                self.stats.junk_bytes += len(rest)
                break
            self.stats.junk_bytes += i
            self._feed(p, rest[i:], out, resync=True)
        _reset_parser(p)

    def _accept_clients(self) -> None:
        for _ in range(MAX_TCP_CLIENTS + 1):
            try:
                s, addr = self._sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:
                log.debug("%s: accept: %s", self.url, e)
                return
            addr = _addr2(addr)
            if self._allowed is not None and not self._allowed_addr(addr):
                self.stats.peer_rejected += 1
                s.close()
                continue
            if len(self._conns) >= MAX_TCP_CLIENTS:
                log.warning("%s: refusing client %s: already %d clients", self.url, addr, MAX_TCP_CLIENTS)
                s.close()
                continue
            s.setblocking(False)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            log.info("%s: client %s connected", self.url, addr)
            self._add_conn(_StreamConn(s.fileno(), s, None, addr, _new_parser()))

    def _drain_conn(self, conn: _StreamConn, out: list) -> None:
        if conn.connecting and not self._check_connected(conn):
            return
        st = self.stats
        for _ in range(MAX_STREAM_READS_PER_CALL):
            try:
                data = conn.read(STREAM_READ_CHUNK)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:
                self._drop_conn(conn, f"read: {e}")
                return
            if not data:
                if conn.sock is not None:  # EOF on a socket: peer closed
                    self._drop_conn(conn, "closed by peer")
                return
            st.rx_bytes += len(data)
            self._feed(conn.parser, data, out)  # stream parsing: partial frames wait for more bytes
            if len(data) < STREAM_READ_CHUNK:
                return

    # ------------------------------------------------------------------ parsing and acceptance
    def _feed(self, p: Any, data: bytes, out: list, resync: bool = False) -> bool:
        """Parse `data` with parser `p`; append accepted messages to `out`. Returns True when at least one
        authenticated message (any good message when signing is off) was accepted."""
        st = self.stats
        authenticated = False
        p.buf.extend(data)
        while True:
            buf, i0 = p.buf, p.buf_index
            if i0 < len(buf) and buf[i0] != _STX_V2 and buf[i0] != _STX_V1:
                # Noise before the next frame marker: skip it in C (pymavlink's robust parser walks it one
                # byte per Python loop iteration, which made random floods ~5x more expensive).
                j = _find_stx(buf, i0)
                if j < 0:
                    j = len(buf)
                st.junk_bytes += j - i0
                p.buf_index = j
                p.expected_length = _PARSER_IDLE_EXPECTED
            m = p.parse_char(b"")
            if m is None:
                break
            mid = m._header.msgId
            if mid >= 0:
                resync = False  # back in step with the frames
                r = self._accept(m)
                if r:
                    out.append(m)
                    if r == 2:
                        authenticated = True
            elif mid == _ID_BAD:
                reason = m.reason
                if reason.startswith("Bad prefix"):
                    st.junk_bytes += len(m.data)
                else:
                    if not resync:
                        st.bad_frames += 1
                    # A bad frame not followed by a frame marker most likely had a corrupt length byte and
                    # swallowed bytes of the next frame: re-scan from the byte after its marker.
                    if p.buf_len() > 0 and p.buf[p.buf_index] not in (_STX_V1, _STX_V2):
                        _reset_parser(p, bytes(m.data[1:]) + bytes(p.buf[p.buf_index:]))
                        resync = True
            else:
                if not resync:
                    st.unknown_msgs += 1  # unknown ids bypass CRC and signature checks: never delivered
        if p.buf_index > 65536:
            # pymavlink only frees its buffer when it is fully consumed; a stream that always ends in a
            # partial frame would grow it without bound
            del p.buf[:p.buf_index]
            p.buf_index = 0
        return authenticated

    def _accept(self, m: Any) -> int:
        """0 = drop, 1 = accept unauthenticated (allow_unsigned), 2 = accept (authenticated or signing off)."""
        st = self.stats
        result = 2
        if self._signing is not None:
            buf = m._msgbuf
            if buf[0] == _STX_V2 and buf[2] & _IFLAG_SIGNED:
                if not self._verify(buf, m):
                    st.signing_rejected += 1
                    return 0
            elif m._header.msgId in self._signing.allow_unsigned:
                result = 1
            else:
                st.unsigned_rejected += 1
                return 0
        st.rx_msgs += 1
        if result == 2:
            st.last_rx_monotonic = time.monotonic()
        self._track_seq(m._header.srcSystem, m._header.srcComponent, m._header.seq)
        return result

    def _verify(self, buf: bytearray, m: Any) -> bool:
        """MAVLink 2 signature check in the spec's order: HMAC first, then the replay window; only a correctly
        signed frame updates the stream table and may raise our timestamp."""
        if len(buf) < mavlink.HEADER_LEN_V2 + 2 + _SIG_LEN:
            return False
        h = self._hmac_base.copy()
        h.update(buf[:-6])  # key + header + payload + CRC + link_id + timestamp
        if not hmac.compare_digest(h.digest()[:6], bytes(buf[-6:])):
            return False
        link_id = buf[-13]
        ts = int.from_bytes(buf[-12:-6], "little")
        hdr = m._header
        key = (hdr.srcSystem, hdr.srcComponent, link_id)
        streams = self._sig_streams
        sig = self.mav.signing
        last = streams.get(key)
        if last is not None:
            if ts <= last:
                return False  # replay (or reordered signed frame; the spec rejects both)
        else:
            local = max(sig.timestamp, signing_timestamp_now())
            if ts + NEW_STREAM_MAX_AGE < local:
                return False  # a new stream more than 60 s behind us
            if len(streams) >= MAX_SIGNING_STREAMS:
                streams.pop(next(iter(streams)))
        streams[key] = ts
        if ts > sig.timestamp:
            sig.timestamp = ts
        m._signed = True
        m._link_id = link_id
        return True

    def _track_seq(self, sysid: int, compid: int, seq: int) -> None:
        """Sequence-gap loss per (sysid, compid): forward gaps count as lost, a late packet filling a counted
        gap un-counts it (gap bitmap over the last 128 seqs), other backward jumps are duplicates."""
        key = (sysid, compid)
        s = self._seq.get(key)
        st = self.stats
        if s is None:
            if len(self._seq) >= MAX_SEQ_STREAMS:
                self._seq.pop(next(iter(self._seq)))
            self._seq[key] = [seq, 0, 1, 0]
            return
        s[2] += 1
        d = (seq - s[0]) & 0xFF
        if d == 0:
            st.duplicates += 1
        elif d < _SEQ_WINDOW:
            if d == 1:
                s[1] = (s[1] << 1) & _GAP_MASK
            else:
                # bits 1..d-1 (relative to the new last seq) mark the skipped sequence numbers
                s[1] = ((s[1] << d) | (((1 << (d - 1)) - 1) << 1)) & _GAP_MASK
                st.lost += d - 1
                s[3] += d - 1
            s[0] = seq
        else:
            bit = 1 << (256 - d)
            if s[1] & bit:
                s[1] ^= bit
                st.lost -= 1
                s[3] -= 1
                st.reordered += 1
            else:
                st.duplicates += 1

    def stream_stats(self) -> dict[tuple[int, int], dict[str, int]]:
        """Per (sysid, compid) stream: {'rx': messages, 'lost': sequence-gap loss}."""
        return {k: {"rx": v[2], "lost": v[3]} for k, v in self._seq.items()}

    # ------------------------------------------------------------------ peers
    def _learn_peer(self, addr: tuple[str, int]) -> None:
        peers = self._udp_peers
        if addr in peers:
            del peers[addr]  # re-insert: dict order = least recently heard first
        elif len(peers) >= MAX_UDP_PEERS:
            self._expire_peers()
            if len(peers) >= MAX_UDP_PEERS:
                peers.pop(next(iter(peers)))
        peers[addr] = time.monotonic()

    def _expire_peers(self) -> None:
        cutoff = time.monotonic() - self._peer_expiry_s
        peers = self._udp_peers
        while peers:
            addr = next(iter(peers))
            if peers[addr] >= cutoff:
                break
            del peers[addr]

    def _live_peers(self) -> list[tuple[str, int]]:
        self._expire_peers()
        return list(self._udp_peers)

    @property
    def signing_enabled(self) -> bool:
        """True when this endpoint signs what it sends and requires signatures on what it accepts."""
        return self._signing is not None

    @property
    def peers(self) -> list[tuple[str, int]]:
        """Known remote addresses: udpin's learned live peers (most recent first), udpout's target, the
        connected tcp server / tcpin clients, or [(device, baud)] for serial."""
        scheme = self.url.scheme
        if not self._opened or self._closed:
            return []
        if scheme == "udpin":
            return self._live_peers()[::-1]
        if scheme == "udpout":
            return [self._target] if self._target else []
        return [c.addr for c in self._conns if not c.connecting]

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The bound local (host, port) of the socket (useful with port 0), None for serial or unopened."""
        if self._sock is not None:
            return _addr2(self._sock.getsockname())
        if self._conns and self._conns[0].sock is not None:
            return _addr2(self._conns[0].sock.getsockname())
        return None

    @property
    def fds(self) -> list[int]:
        """The file descriptors in use (for custom event loops)."""
        fds = [self._sock.fileno()] if self._sock is not None else []
        return fds + [c.fd for c in self._conns]


def _find_stx(data: bytes | bytearray, start: int = 0) -> int:
    a = data.find(_STX_V2, start)
    b = data.find(_STX_V1, start)
    if a < 0:
        return b
    if b < 0:
        return a
    return min(a, b)


"""The endpoint: one MAVLink 2 link (udpin, udpout, tcp, tcpin or serial) on non-blocking sockets,
with UDP peer learning and bounded work per call; parsing, signing and loss accounting come from
:mod:`link.transport.framing`, :mod:`link.transport.signing` and :mod:`link.transport.stats`."""

from __future__ import annotations

import errno
import logging
import math
import os
import select
import socket
import time
from typing import Any, Callable

from pymavlink.dialects.v20 import common as mavlink

from link.transport.framing import IFLAG_SIGNED, STX_V2, FrameReader, new_parser
from link.transport.signing import Signer, SigningConfig
from link.transport.stats import LinkStats, SequenceTracker
from link.transport.urls import EndpointUrl, parse_url

__all__ = ["MavEndpoint", "MAX_DATAGRAMS_PER_CALL", "MAX_STREAM_READS_PER_CALL", "STREAM_READ_CHUNK",
           "MAX_UDP_PEERS", "MAX_TCP_CLIENTS", "MAX_TX_BUFFER", "TCP_RECONNECT_S"]

log = logging.getLogger("link.transport")

# Limits: bounded work per call and bounded tables, so a flood cannot starve the loop or grow memory.
MAX_DATAGRAMS_PER_CALL = 256  # UDP datagrams drained per receive()/reader callback
MAX_STREAM_READS_PER_CALL = 16  # stream chunks drained per connection per call
STREAM_READ_CHUNK = 4096  # small chunks bound the cost of a parser re-scan after a corrupt frame
MAX_UDP_PEERS = 8  # learned udpin peers (least recently heard evicted first)
MAX_TCP_CLIENTS = 8  # tcpin clients; further connections are closed at once
MAX_TX_BUFFER = 256 * 1024  # per stream connection; whole messages are dropped beyond it
TCP_RECONNECT_S = 1.0  # tcp client: delay before reconnecting after the connection is lost
_STX_V2, _IFLAG_SIGNED = STX_V2, IFLAG_SIGNED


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


def _addr2(addr: Any) -> tuple[str, int]:
    return (addr[0], addr[1])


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
        # Called synchronously, so it must be cheap (queue the frame, never write it here); one that raises
        # is detached once, reported, and the link goes on (a recorder must never blind the reader).
        self.tap: Callable[[bool, bytes], None] | None = None
        self._peer_expiry_s = float(peer_expiry_s)

        # The codec/packer the users see. Keys live in mav.signing (outgoing part only); incoming frames are
        # parsed by separate key-less parsers and verified by the Signer, never by pymavlink's check_signature.
        self.mav = mavlink.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        self.mav.send = self._mav_send  # so ep.mav.heartbeat_send(...) also takes our send path
        self._signer = Signer(signing, self.mav.signing) if signing is not None else None
        self._reader = FrameReader(self.stats, self._accept)
        self._seq = SequenceTracker(self.stats)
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
                f"signing={'on' if self._signer else 'off'}, open={self._opened and not self._closed})")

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
        if self._signer is not None and self._opened:
            self._signer.close()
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
        conn = _StreamConn(s.fileno(), s, None, _addr2(sockaddr), new_parser(), connecting=err != 0)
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
        self._add_conn(_StreamConn(fd, None, port, (u.device, u.baud), new_parser()))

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
            try:
                for m in msgs:
                    tap(False, bytes(m.get_msgbuf()))
            except Exception as exc:
                self._detach_tap(tap, exc)

    def _tap_tx(self, buf) -> None:
        tap = self.tap
        if tap is not None:
            try:
                tap(True, bytes(buf))
            except Exception as exc:
                self._detach_tap(tap, exc)

    def _detach_tap(self, tap, exc: Exception) -> None:
        if self.tap is tap:
            self.tap = None
        log.error("%s: frame recorder failed and was detached (the link goes on): %s: %s",
                  self.url, type(exc).__name__, exc)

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
        signer = self._signer
        if signer is not None:
            signer.before_send()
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
                self._tap_tx(buf)
        if signer is not None:
            signer.after_send()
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
            if self._reader.datagram(data, out) and learn:
                self._learn_peer(addr)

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
            self._add_conn(_StreamConn(s.fileno(), s, None, addr, new_parser()))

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
            self._reader.feed(conn.parser, data, out)  # stream parsing: partial frames wait for more bytes
            if len(data) < STREAM_READ_CHUNK:
                return

    # ------------------------------------------------------------------ acceptance
    def _accept(self, m: Any) -> int:
        """0 = drop, 1 = accept unauthenticated (allow_unsigned), 2 = accept (authenticated or signing off)."""
        st = self.stats
        result = 2
        if self._signer is not None:
            buf = m._msgbuf
            if buf[0] == _STX_V2 and buf[2] & _IFLAG_SIGNED:
                if not self._signer.verify(buf, m):
                    st.signing_rejected += 1
                    return 0
            elif m._header.msgId in self._signer.config.allow_unsigned:
                result = 1
            else:
                st.unsigned_rejected += 1
                return 0
        st.rx_msgs += 1
        if result == 2:
            st.last_rx_monotonic = time.monotonic()
        self._seq.track(m._header.srcSystem, m._header.srcComponent, m._header.seq)
        return result

    def stream_stats(self) -> dict[tuple[int, int], dict[str, int]]:
        """Per (sysid, compid) stream: {'rx': messages, 'lost': sequence-gap loss}."""
        return self._seq.streams()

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
        return self._signer is not None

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

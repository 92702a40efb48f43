"""Connection strings (pymavlink's forms): ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``,
``tcpin:HOST:PORT`` and serial devices, parsed into an :class:`EndpointUrl` with a clear error."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

__all__ = ["EndpointUrl", "parse_url", "DEFAULT_SERIAL_BAUD"]

DEFAULT_SERIAL_BAUD = 115200  # pymavlink's default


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

"""MAVLink 2 signing (mavlink.io guide/message_signing), done in the spec's order: pymavlink's
``check_signature`` stores the stream timestamp before checking the HMAC, so one forged
future-timestamp frame would block a legit stream forever. :class:`Signer` verifies each signed frame
itself (HMAC first, with ``hmac.compare_digest``, then the replay window per (sysid, compid, link_id);
only a correctly signed frame may raise the local timestamp) and keeps the outgoing timestamp at
max(clock, last + 1), persisted ahead of use so a restart never reuses one."""

from __future__ import annotations

import hashlib
import hmac
import logging
import os
import time
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["SigningConfig", "Signer", "key_file_mode_warning", "signing_timestamp_now", "SIGNING_EPOCH_UNIX_S", "SIGNING_UNITS_PER_S",
           "NEW_STREAM_MAX_AGE", "MAX_SIGNING_STREAMS"]

log = logging.getLogger("link.transport")

SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z
SIGNING_UNITS_PER_S = 100_000  # timestamps count 10 us units
NEW_STREAM_MAX_AGE = 60 * SIGNING_UNITS_PER_S  # a new stream may be at most 60 s behind our timestamp
MAX_SIGNING_STREAMS = 64  # replay-window table (only frames with a valid HMAC can add streams)
_TS_FILE_RESERVE = SIGNING_UNITS_PER_S  # persisted value runs 1 s ahead, so a crash cannot make us reuse one
_TS_PERSIST_PERIOD_S = 1.0
_SIG_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN  # 13 = link_id(1) + timestamp(6) + signature(6)


def signing_timestamp_now() -> int:
    """Current wall-clock time as a MAVLink signing timestamp (10 us units since 2015-01-01 UTC)."""
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * SIGNING_UNITS_PER_S)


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
                      timestamp_file: str | None = None, *, raw: bool | None = None) -> "SigningConfig":
        """Read a key file: 64 hex characters (surrounding whitespace ignored) or 32 raw bytes.

        ``raw=None`` (what runs after the command line was checked): 64 hex characters, else exactly 32
        bytes taken raw. ``raw=False`` (the command-line check without ``--signing-key-raw``): as None,
        but 32 bytes that all look like hex digits are refused as ambiguous (most likely half of a hex
        key, never a random raw key). ``raw=True`` (``--signing-key-raw``): exactly 32 bytes, taken raw."""
        name = os.fspath(path)
        with open(path, "rb") as f:
            data = f.read(4096)
        if raw:
            if len(data) != 32:
                raise ValueError(f"signing key file {name!r} must be exactly 32 raw bytes with --signing-key-raw "
                                 f"(found {len(data)} bytes)")
            return SigningConfig(key=data, link_id=link_id, timestamp_file=timestamp_file)
        text = data.strip()
        key = b""
        if len(text) == 64:
            try:
                key = bytes.fromhex(text.decode("ascii"))
            except (UnicodeDecodeError, ValueError):
                key = b""
        if len(key) != 32 and len(data) == 32:
            if raw is False and all(c in _HEX_DIGITS for c in data):
                raise ValueError(f"signing key file {name!r} holds 32 hex characters: a key is 64 hex characters "
                                 f"(or 32 raw bytes: say so with --signing-key-raw)")
            key = data
        if len(key) != 32:
            raise ValueError(f"signing key file {name!r} must hold 64 hex characters or "
                             f"32 raw bytes (found {len(data)} bytes)")
        return SigningConfig(key=key, link_id=link_id, timestamp_file=timestamp_file)


_HEX_DIGITS = frozenset(b"0123456789abcdefABCDEF")


def key_file_mode_warning(path: str | os.PathLike) -> str | None:
    """A warning when the key file can be read by its group or by others (POSIX mode bits), else None."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None  # reading it reports the problem
    if mode & 0o044:
        who = " and ".join(w for bit, w in ((0o040, "its group"), (0o004, "everyone")) if mode & bit)
        return (f"warning: signing key file {os.fspath(path)} is readable by {who} (mode {mode & 0o777:04o}); "
                f"chmod 600 it")
    return None


class Signer:
    """One endpoint's signing state: the outgoing part lives in pymavlink's ``mav.signing`` (the packer
    signs with it), the incoming replay table and the timestamp file here."""

    def __init__(self, config: SigningConfig, mav_signing: Any) -> None:
        self.config = config
        self._sig = sig = mav_signing
        sig.secret_key = config.key
        sig.sign_outgoing = True
        sig.link_id = config.link_id
        self._hmac_base = hashlib.sha256(config.key)
        self._sig_streams: dict[tuple[int, int, int], int] = {}
        self._ts_file = config.timestamp_file
        self._ts_persisted = 0
        self._ts_next_persist = 0.0
        self._ts_warned = False
        stored = self._read_timestamp_file()
        sig.timestamp = max(signing_timestamp_now(), stored + 1 if stored is not None else 0)

    def __len__(self) -> int:
        """Streams in the replay table (bounded by MAX_SIGNING_STREAMS)."""
        return len(self._sig_streams)

    def before_send(self) -> None:
        """Outgoing timestamp = max(clock, last + 1) (the packer adds the + 1)."""
        now = signing_timestamp_now()
        if now > self._sig.timestamp:
            self._sig.timestamp = now

    def after_send(self) -> None:
        """Persist the timestamp ahead of use, at most once a period unless it caught up."""
        if self._ts_file is not None:
            ts = self._sig.timestamp
            if ts >= self._ts_persisted or time.monotonic() >= self._ts_next_persist:
                self._persist_timestamp(ts + _TS_FILE_RESERVE)

    def close(self) -> None:
        """Persist the timestamp reached (an endpoint that was opened calls this once)."""
        if self._ts_file is not None:
            self._persist_timestamp(self._sig.timestamp)

    def verify(self, buf: bytearray, m: Any) -> bool:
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
        sig = self._sig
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

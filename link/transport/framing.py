"""Robust MAVLink parsing on top of pymavlink's parser (``robust_parsing=True``: strict mode loses the
good message that precedes a bad one). Each UDP datagram is parsed in isolation (a truncated frame
cannot swallow the next datagram); after a frame with a bad CRC whose declared length is evidently
wrong (no frame marker follows it) the parser re-scans from the byte after its marker, so a corrupted
length byte does not eat the frames behind it. BAD_DATA and ``UNKNOWN_<id>`` frames never reach the
caller (pymavlink checks neither CRC nor signature of unknown ids): they are only counted."""

from __future__ import annotations

from typing import Any, Callable

from pymavlink.dialects.v20 import common as mavlink

from link.transport.stats import LinkStats

__all__ = ["FrameReader", "new_parser", "STX_V1", "STX_V2", "IFLAG_SIGNED"]

STX_V1 = mavlink.PROTOCOL_MARKER_V1  # 0xFE
STX_V2 = mavlink.PROTOCOL_MARKER_V2  # 0xFD
IFLAG_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
_ID_BAD = mavlink.MAVLINK_MSG_ID_BAD_DATA
_PARSER_IDLE_EXPECTED = mavlink.HEADER_LEN_V1 + 2  # pymavlink's reset value of MAVLink.expected_length
_STX_V1, _STX_V2, _IFLAG_SIGNED = STX_V1, STX_V2, IFLAG_SIGNED


def new_parser() -> Any:
    """A key-less pymavlink parser in robust mode (signatures are checked by the Signer, not by it)."""
    p = mavlink.MAVLink(None, 0, 0)
    p.robust_parsing = True  # strict mode raises and loses the good message decoded before a bad one
    return p


def _reset_parser(p: Any, data: bytes | bytearray = b"") -> None:
    p.buf = bytearray(data)
    p.buf_index = 0
    p.expected_length = _PARSER_IDLE_EXPECTED
    p.have_prefix_error = False


def _find_stx(data: bytes | bytearray, start: int = 0) -> int:
    a = data.find(_STX_V2, start)
    b = data.find(_STX_V1, start)
    if a < 0:
        return b
    if b < 0:
        return a
    return min(a, b)


class FrameReader:
    """Bytes in, accepted messages out. ``accept(msg)`` decides each decoded message: 0 = drop,
    1 = accept unauthenticated, 2 = accept (authenticated, or signing off)."""

    def __init__(self, stats: LinkStats, accept: Callable[[Any], int]) -> None:
        self._stats = stats
        self._accept = accept
        self._dgram_parser = new_parser()

    def datagram(self, data: bytes, out: list) -> bool:
        """Parse one UDP datagram in isolation; True if it carried an authenticated message."""
        st = self._stats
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
                return False
            if m._header.msgId < 0:
                st.unknown_msgs += 1
                return False
            r = self._accept(m)
            if r:
                out.append(m)
            return r == 2
        _reset_parser(p)  # each datagram in isolation: no truncated frame carries over
        authenticated = self.feed(p, data, out)
        if p.buf_len() > 0:
            self._resync_leftover(p, out)
        return authenticated

    def _resync_leftover(self, p: Any, out: list) -> None:
        """A datagram ended inside a frame: count it as truncated and re-scan its remaining bytes
        (< 280 bytes, so this is bounded) for frames hidden behind a corrupt header."""
        guard = 0
        while p.buf_len() > 0 and guard < 300:
            guard += 1
            self._stats.bad_frames += 1
            rest = bytes(p.buf[p.buf_index + 1:])
            i = _find_stx(rest)
            _reset_parser(p)
            if i < 0:
                self._stats.junk_bytes += len(rest)
                break
            self._stats.junk_bytes += i
            self.feed(p, rest[i:], out, resync=True)
        _reset_parser(p)

    def feed(self, p: Any, data: bytes, out: list, resync: bool = False) -> bool:
        """Parse `data` with parser `p`; append accepted messages to `out`. Returns True when at least one
        authenticated message (any good message when signing is off) was accepted."""
        st = self._stats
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

"""MAVFTP (FILE_TRANSFER_PROTOCOL) answered with NAKs, so MAVProxy and QGC fall back to the
parameter protocol at once instead of timing out on a file list."""

from __future__ import annotations

from typing import Any

from link.transport import mavlink

__all__ = ["ftp_reply"]

_FTP_TERMINATE, _FTP_RESET = 1, 2
_FTP_ACK, _FTP_NAK = 128, 129
_FTP_ERR_FAIL, _FTP_ERR_NOT_FOUND = 1, 10
_FTP_NOT_FOUND_OPS = frozenset({3, 4, 6, 11, 13, 14, 15})  # list/open/create/remove/crc ops


def ftp_reply(request: Any) -> Any:
    """The FILE_TRANSFER_PROTOCOL answer to ``request``: ACK for terminate/reset, else a NAK
    (file not found for the file operations, fail otherwise), addressed to the sender."""
    payload = bytes(request.payload)
    seq = payload[0] | (payload[1] << 8)
    session, opcode = payload[2], payload[3]
    if opcode in (_FTP_TERMINATE, _FTP_RESET):
        reply_op, size, data = _FTP_ACK, 0, b""
    else:
        reply_op, size = _FTP_NAK, 1
        data = bytes([_FTP_ERR_NOT_FOUND if opcode in _FTP_NOT_FOUND_OPS else _FTP_ERR_FAIL])
    hdr = bytes([(seq + 1) & 0xFF, ((seq + 1) >> 8) & 0xFF, session, reply_op, size, opcode, 0, 0,
                 0, 0, 0, 0])
    body = (hdr + data).ljust(251, b"\0")
    return mavlink.MAVLink_file_transfer_protocol_message(0, request.get_srcSystem(), request.get_srcComponent(),
                                                          list(body))

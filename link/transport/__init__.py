"""One MAVLink 2 endpoint for both ends of the link (the GCS/offboard app and the bundled emulator),
one job per module: :mod:`.urls` (connection strings), :mod:`.endpoint` (sockets, peers, bounded I/O),
:mod:`.framing` (robust parsing), :mod:`.signing` (MAVLink 2 signing), :mod:`.stats` (counters, loss).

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

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from link.transport.endpoint import (  # noqa: E402
    MAX_DATAGRAMS_PER_CALL,
    MAX_STREAM_READS_PER_CALL,
    MAX_TCP_CLIENTS,
    MAX_TX_BUFFER,
    MAX_UDP_PEERS,
    STREAM_READ_CHUNK,
    TCP_RECONNECT_S,
    MavEndpoint,
)
from link.transport.signing import (  # noqa: E402
    MAX_SIGNING_STREAMS,
    NEW_STREAM_MAX_AGE,
    SIGNING_EPOCH_UNIX_S,
    SIGNING_UNITS_PER_S,
    SigningConfig,
    signing_timestamp_now,
)
from link.transport.stats import MAX_SEQ_STREAMS, LinkStats  # noqa: E402
from link.transport.urls import DEFAULT_SERIAL_BAUD, EndpointUrl, parse_url  # noqa: E402

__all__ = [
    "mavlink",
    "EndpointUrl",
    "parse_url",
    "SigningConfig",
    "LinkStats",
    "MavEndpoint",
    "signing_timestamp_now",
    "MAX_DATAGRAMS_PER_CALL", "MAX_STREAM_READS_PER_CALL", "STREAM_READ_CHUNK", "MAX_UDP_PEERS",
    "MAX_TCP_CLIENTS", "MAX_TX_BUFFER", "MAX_SIGNING_STREAMS", "MAX_SEQ_STREAMS", "TCP_RECONNECT_S",
    "DEFAULT_SERIAL_BAUD", "SIGNING_EPOCH_UNIX_S", "SIGNING_UNITS_PER_S", "NEW_STREAM_MAX_AGE",
]

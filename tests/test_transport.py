"""link.transport: connection strings, UDP/TCP/serial endpoints, robust parsing, signing, loss accounting.

Loopback 127.0.0.1 only, ephemeral ports, every wait bounded. UDP on loopback keeps datagram order, so a
rejection test sends its frames and then a frame that must be accepted: once that one arrived, the
earlier ones have been processed.
"""

from __future__ import annotations

import asyncio
import os
import select
import socket
import time

import pytest

from link import transport
from link.transport import signing as transport_signing
from link.transport import (
    EndpointUrl,
    LinkStats,
    MavEndpoint,
    SigningConfig,
    mavlink,
    parse_url,
    signing_timestamp_now,
)

KEY = bytes(range(32))
OTHER_KEY = bytes(range(100, 132))


# ----------------------------------------------------------------------------------------------- helpers
def drain(ep: MavEndpoint, n: int, timeout: float = 3.0) -> list:
    """Receive until `n` messages arrived or `timeout` passed."""
    got: list = []
    deadline = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < deadline:
        select.select(ep.fds, [], [], 0.02)
        got += ep.receive()
    return got


def heartbeat(ep: MavEndpoint):
    return ep.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0, 3)


def raw_frame(msg, sysid=1, compid=1, seq=0, key=None, ts=None, link_id=0) -> bytes:
    """Pack `msg` with a bare pymavlink packer (optionally signed with `key` at timestamp `ts`)."""
    packer = mavlink.MAVLink(None, sysid, compid)
    packer.seq = seq
    if key is not None:
        packer.signing.secret_key = key
        packer.signing.sign_outgoing = True
        packer.signing.link_id = link_id
        packer.signing.timestamp = signing_timestamp_now() if ts is None else ts
    return msg.pack(packer)


def hb_msg():
    return mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3)


def att_msg(t=0):
    return mavlink.MAVLink_attitude_message(t, 0.1, -0.2, 0.3, 0.0, 0.0, 0.0)


@pytest.fixture
def udp_rx():
    """A udpin receiver on an ephemeral port, plus a raw UDP socket to inject datagrams into it."""
    rx = MavEndpoint("udpin:127.0.0.1:0", source_system=1, source_component=1)
    rx.open()
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield rx, raw, ("127.0.0.1", rx.local_address[1])
    raw.close()
    rx.close()


def make_signed_rx(key=KEY, **kw):
    rx = MavEndpoint("udpin:127.0.0.1:0", source_system=1, source_component=1,
                     signing=SigningConfig(key), **kw)
    rx.open()
    return rx


# ----------------------------------------------------------------------------------------------- parse_url
@pytest.mark.parametrize("url,baud,expected", [
    ("udpin:0.0.0.0:14540", None, EndpointUrl("udpin", "0.0.0.0", 14540, None, None)),
    ("udp:127.0.0.1:14550", None, EndpointUrl("udpin", "127.0.0.1", 14550, None, None)),
    ("udpout:127.0.0.1:14540", None, EndpointUrl("udpout", "127.0.0.1", 14540, None, None)),
    ("udpin://:14540", None, EndpointUrl("udpin", "0.0.0.0", 14540, None, None)),
    ("tcp:localhost:5760", None, EndpointUrl("tcp", "localhost", 5760, None, None)),
    ("tcpin:0.0.0.0:5760", None, EndpointUrl("tcpin", "0.0.0.0", 5760, None, None)),
    ("udpin:[::1]:14540", None, EndpointUrl("udpin", "::1", 14540, None, None)),
    ("/dev/ttyUSB0", 57600, EndpointUrl("serial", None, None, "/dev/ttyUSB0", 57600)),
    ("/dev/ttyUSB0,921600", 57600, EndpointUrl("serial", None, None, "/dev/ttyUSB0", 921600)),
    ("/dev/ttyACM0", None, EndpointUrl("serial", None, None, "/dev/ttyACM0", 115200)),
    ("serial:///dev/ttyUSB0:57600", None, EndpointUrl("serial", None, None, "/dev/ttyUSB0", 57600)),
    ("  udpout:10.0.0.2:14550 ", None, EndpointUrl("udpout", "10.0.0.2", 14550, None, None)),
])
def test_parse_url_good(url, baud, expected):
    assert parse_url(url, baud) == expected


@pytest.mark.parametrize("url,baud,match", [
    ("", None, "empty"),
    ("udpin:0.0.0.0", None, "port"),
    ("udpin:0.0.0.0:99999", None, "port"),
    ("udpin:0.0.0.0:abc", None, "port"),
    ("udpout::14540", None, "host"),
    ("udpout:127.0.0.1:0", None, "port"),
    ("bogus:1.2.3.4:5", None, "unknown connection scheme"),
    ("mcast:239.0.0.1:14550", None, "not supported"),
    ("localhost:14550", None, "unknown connection scheme"),
    ("udpin:fe80::1:14540", None, "brackets"),
    ("/dev/ttyUSB0,fast", None, "baud"),
    ("/dev/ttyUSB0", -5, "baud"),
    ("14550", None, "no scheme"),
])
def test_parse_url_bad(url, baud, match):
    with pytest.raises(ValueError, match=match):
        parse_url(url, baud)


def test_endpoint_rejects_bad_ids_and_expiry():
    with pytest.raises(ValueError, match="source_system"):
        MavEndpoint("udpin:127.0.0.1:0", source_system=0, source_component=1)
    with pytest.raises(ValueError, match="source_component"):
        MavEndpoint("udpin:127.0.0.1:0", source_system=1, source_component=256)
    with pytest.raises(ValueError, match="peer_expiry_s"):
        MavEndpoint("udpin:127.0.0.1:0", source_system=1, source_component=1, peer_expiry_s=float("nan"))


def test_open_error_is_clear_oserror():
    a = MavEndpoint("udpin:127.0.0.1:0", source_system=1, source_component=1)
    a.open()
    try:
        b = MavEndpoint(f"udpin:127.0.0.1:{a.local_address[1]}", source_system=1, source_component=1)
        with pytest.raises(OSError, match=r"cannot open udpin:127\.0\.0\.1"):
            b.open()
    finally:
        a.close()


# ----------------------------------------------------------------------------------------------- UDP
def test_udp_round_trip_heartbeat_both_ways():
    vehicle = MavEndpoint("udpin:127.0.0.1:0", source_system=1, source_component=1)
    vehicle.open()
    gcs = MavEndpoint(f"udpout:127.0.0.1:{vehicle.local_address[1]}", source_system=245, source_component=190)
    gcs.open()
    try:
        # udpin knows nobody yet: the write is refused and counted, never blocks
        assert vehicle.send(heartbeat(vehicle)) is False
        assert vehicle.stats.tx_errors == 1
        assert gcs.send(heartbeat(gcs))
        [m] = drain(vehicle, 1)
        assert m.get_type() == "HEARTBEAT" and (m.get_srcSystem(), m.get_srcComponent()) == (245, 190)
        assert m.get_msgbuf()[0] == 0xFD  # MAVLink 2 framing
        assert vehicle.peers == [("127.0.0.1", gcs.local_address[1])]
        assert vehicle.send(heartbeat(vehicle))
        vehicle.mav.heartbeat_send(2, 12, 0, 0, 0, 3)  # the pymavlink *_send path goes through send() too
        got = drain(gcs, 2)
        assert [(x.get_type(), x.get_srcSystem(), x.get_srcComponent(), x.autopilot) for x in got] == \
            [("HEARTBEAT", 1, 1, 12)] * 2
        assert [x.get_seq() for x in got] == [1, 2]  # the refused send still used seq 0
        assert vehicle.stats.tx_msgs == 2 and gcs.stats.rx_msgs == 2 and gcs.stats.last_rx_monotonic > 0
    finally:
        vehicle.close()
        gcs.close()


def test_robust_parsing_good_bad_good_in_one_datagram(udp_rx):
    rx, raw, addr = udp_rx
    bad = bytearray(raw_frame(att_msg(2), seq=1))
    bad[-1] ^= 0xFF  # CRC broken
    raw.sendto(raw_frame(att_msg(1), seq=0) + bytes(bad) + raw_frame(att_msg(3), seq=2), addr)
    got = drain(rx, 2)
    assert [m.time_boot_ms for m in got] == [1, 3]
    assert rx.stats.bad_frames == 1


def test_truncated_datagram_does_not_eat_the_next(udp_rx):
    rx, raw, addr = udp_rx
    raw.sendto(raw_frame(att_msg(1))[:20], addr)  # a frame cut short
    raw.sendto(raw_frame(att_msg(2), seq=1), addr)
    got = drain(rx, 1)
    assert [m.time_boot_ms for m in got] == [2]
    assert rx.stats.bad_frames == 1
    # a long frame cut short: a stream parser would wait for its ~270 bytes and hold the next datagram
    ftp = mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, [7] * 251)
    raw.sendto(raw_frame(ftp, seq=2)[:30], addr)
    raw.sendto(raw_frame(att_msg(3), seq=3), addr)
    got = drain(rx, 1)
    assert [m.time_boot_ms for m in got] == [3]
    assert rx.stats.bad_frames == 2


def test_corrupt_length_byte_does_not_eat_following_frame(udp_rx):
    rx, raw, addr = udp_rx
    bad = bytearray(raw_frame(att_msg(1)))
    bad[1] = 60  # declared payload length far too long: it would swallow the next frame
    raw.sendto(bytes(bad) + raw_frame(att_msg(2), seq=1) + raw_frame(att_msg(3), seq=2), addr)
    got = drain(rx, 2)
    assert [m.time_boot_ms for m in got] == [2, 3]
    assert rx.stats.bad_frames >= 1


def test_unknown_msg_id_dropped_and_counted(udp_rx):
    rx, raw, addr = udp_rx
    # an unsigned frame of msgid 0x123456 with CRC 0 (pymavlink checks neither for unknown ids)
    unknown = bytes([0xFD, 2, 0, 0, 0, 7, 7, 0x56, 0x34, 0x12, 0xAA, 0xBB, 0, 0])
    raw.sendto(unknown, addr)
    raw.sendto(raw_frame(att_msg(5)), addr)
    got = drain(rx, 1)
    assert [m.get_type() for m in got] == ["ATTITUDE"]
    assert rx.stats.unknown_msgs == 1 and rx.stats.rx_msgs == 1
    assert rx.peers == [("127.0.0.1", raw.getsockname()[1])]


def test_random_garbage_is_counted_not_delivered(udp_rx):
    rx, raw, addr = udp_rx
    import random

    rnd = random.Random(1)
    for _ in range(50):
        raw.sendto(bytes(rnd.randrange(256) for _ in range(rnd.randrange(1, 300))), addr)
    raw.sendto(raw_frame(att_msg(9)), addr)
    got = drain(rx, 1)
    assert got and got[-1].get_type() == "ATTITUDE" and got[-1].time_boot_ms == 9
    assert all(not m.get_type().startswith(("UNKNOWN", "BAD")) for m in got)
    assert rx.stats.junk_bytes > 0


# ----------------------------------------------------------------------------------------------- loss
def _send_seqs(raw, addr, seqs, sysid=1):
    for s in seqs:
        raw.sendto(raw_frame(att_msg(s), sysid=sysid, seq=s % 256), addr)


@pytest.mark.parametrize("seqs,lost,dups,reordered", [
    ([0, 1, 3, 2, 4, 5], 0, 0, 1),  # one adjacent swap
    ([0, 1, 2, 2, 3, 4], 0, 1, 0),  # one duplicate
    ([0, 1, 2, 13, 14], 10, 0, 0),  # a real 10-packet gap
    (list(range(250, 256)) + list(range(0, 6)), 0, 0, 0),  # wrap-around, nothing lost
    ([253, 254, 255, 10, 11], 10, 0, 0),  # gap across the wrap (0..9 lost)
    ([0, 5, 3, 1, 2, 4, 6], 0, 0, 4),  # heavy reordering, everything arrives
    ([0, 1, 2, 3, 1, 4], 0, 1, 0),  # an old duplicate is not a 253-packet gap
])
def test_loss_accounting(udp_rx, seqs, lost, dups, reordered):
    rx, raw, addr = udp_rx
    _send_seqs(raw, addr, seqs)
    assert len(drain(rx, len(seqs))) == len(seqs)
    s = rx.stats
    assert (s.lost, s.duplicates, s.reordered) == (lost, dups, reordered)
    assert rx.stream_stats()[(1, 1)]["lost"] == lost


def test_loss_is_per_stream_and_pct(udp_rx):
    rx, raw, addr = udp_rx
    _send_seqs(raw, addr, [0, 1, 2, 3], sysid=1)
    _send_seqs(raw, addr, [100, 101, 103], sysid=2)  # interleaved streams do not disturb each other
    _send_seqs(raw, addr, [4, 5], sysid=1)
    assert len(drain(rx, 9)) == 9
    assert rx.stats.lost == 1
    assert rx.stream_stats() == {(1, 1): {"rx": 6, "lost": 0}, (2, 1): {"rx": 3, "lost": 1}}
    assert rx.stats.loss_pct() == pytest.approx(100.0 * 1 / 10)
    snap = rx.stats.snapshot()
    assert snap["lost"] == 1 and snap["loss_pct"] == pytest.approx(10.0)
    assert LinkStats().loss_pct() == 0.0


# ----------------------------------------------------------------------------------------------- signing
def test_signed_link_accepted_and_framed_as_signed_mavlink2():
    rx = make_signed_rx()
    tx = MavEndpoint(f"udpout:127.0.0.1:{rx.local_address[1]}", source_system=245, source_component=190,
                     signing=SigningConfig(KEY, link_id=3))
    tx.open()
    try:
        for i in range(20):
            assert tx.send(att_msg(i))
        got = drain(rx, 20)
        assert [m.time_boot_ms for m in got] == list(range(20))
        assert all(m.get_signed() and m.get_link_id() == 3 for m in got)
        buf = got[0].get_msgbuf()
        assert buf[0] == 0xFD and buf[2] & 1 and len(buf) == 10 + buf[1] + 2 + 13
        assert rx.stats.signing_rejected == 0 and rx.stats.unsigned_rejected == 0
        # and back: the vehicle signs its replies, the GCS verifies them
        assert rx.send(heartbeat(rx))
        [m] = drain(tx, 1)
        assert m.get_signed()
    finally:
        rx.close()
        tx.close()


def test_unsigned_rejected_radio_status_allowed(udp_rx):
    rx = make_signed_rx()
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    addr = ("127.0.0.1", rx.local_address[1])
    try:
        raw.sendto(raw_frame(hb_msg()), addr)  # unsigned HEARTBEAT: rejected
        raw.sendto(raw_frame(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)), addr)
        radio = mavlink.MAVLink_radio_status_message(200, 190, 100, 10, 20, 0, 0)
        raw.sendto(raw_frame(radio, sysid=51, compid=68), addr)  # unsigned RADIO_STATUS: allowed
        got = drain(rx, 1)
        assert [m.get_type() for m in got] == ["RADIO_STATUS"]
        assert got[0].get_signed() is False
        assert rx.stats.unsigned_rejected == 2
        # an unauthenticated message is not liveness and teaches no peer address
        assert rx.stats.last_rx_monotonic == 0.0 and rx.peers == []
    finally:
        raw.close()
        rx.close()


def test_wrong_key_rejected():
    rx = make_signed_rx()
    bad = MavEndpoint(f"udpout:127.0.0.1:{rx.local_address[1]}", source_system=9, source_component=1,
                      signing=SigningConfig(OTHER_KEY))
    good = MavEndpoint(f"udpout:127.0.0.1:{rx.local_address[1]}", source_system=245, source_component=190,
                       signing=SigningConfig(KEY))
    bad.open()
    good.open()
    try:
        for _ in range(10):
            bad.send(heartbeat(bad))
        good.send(att_msg(1))
        got = drain(rx, 1)
        assert [m.get_type() for m in got] == ["ATTITUDE"]
        assert rx.stats.signing_rejected == 10
    finally:
        for e in (rx, bad, good):
            e.close()


def test_tampered_signature_block_rejected():
    """Flips in the 13-byte signature block are not covered by the CRC: only our HMAC check catches them."""
    rx = make_signed_rx()
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    addr = ("127.0.0.1", rx.local_address[1])
    try:
        t0 = signing_timestamp_now()
        for i, pos in enumerate((-1, -6, -8, -13)):  # signature, timestamp, link id
            f = bytearray(raw_frame(att_msg(i), key=KEY, ts=t0 + i, seq=i))
            f[pos] ^= 0x01
            raw.sendto(bytes(f), addr)
        raw.sendto(raw_frame(att_msg(50), key=KEY, ts=t0 + 10, seq=10), addr)
        got = drain(rx, 1)
        assert [m.time_boot_ms for m in got] == [50]
        assert rx.stats.signing_rejected == 4
    finally:
        raw.close()
        rx.close()


def test_replay_rejected():
    rx = make_signed_rx()
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    addr = ("127.0.0.1", rx.local_address[1])
    try:
        t0 = signing_timestamp_now()
        frames = [raw_frame(att_msg(i), key=KEY, ts=t0 + i, seq=i) for i in range(5)]
        for f in frames:
            raw.sendto(f, addr)
        assert len(drain(rx, 5)) == 5
        for f in frames:  # captured and replayed
            raw.sendto(f, addr)
        raw.sendto(raw_frame(att_msg(99), key=KEY, ts=t0 + 100, seq=5), addr)
        got = drain(rx, 1)
        assert [m.time_boot_ms for m in got] == [99]
        assert rx.stats.signing_rejected == 5
    finally:
        raw.close()
        rx.close()


def test_new_stream_too_old_rejected_30s_ok():
    rx = make_signed_rx()
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    addr = ("127.0.0.1", rx.local_address[1])
    try:
        now = signing_timestamp_now()
        raw.sendto(raw_frame(att_msg(1), sysid=7, key=KEY, ts=now - 90 * 100_000), addr)  # 90 s behind
        raw.sendto(raw_frame(att_msg(2), sysid=8, key=KEY, ts=now - 30 * 100_000), addr)  # 30 s behind
        got = drain(rx, 1)
        assert [(m.get_srcSystem(), m.time_boot_ms) for m in got] == [(8, 2)]
        assert rx.stats.signing_rejected == 1
    finally:
        raw.close()
        rx.close()


def test_forged_future_frame_does_not_poison_the_legit_stream():
    rx = make_signed_rx()
    tx = MavEndpoint(f"udpout:127.0.0.1:{rx.local_address[1]}", source_system=245, source_component=190,
                     signing=SigningConfig(KEY))
    tx.open()
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        future = signing_timestamp_now() + 3600 * 100_000
        # the attacker spoofs the legit stream (245, 190, link 0) with a +1 h timestamp and a bad HMAC
        raw.sendto(raw_frame(hb_msg(), sysid=245, compid=190, key=OTHER_KEY, ts=future),
                   ("127.0.0.1", rx.local_address[1]))
        time.sleep(0.01)
        for i in range(50):
            tx.send(att_msg(i))
        got = drain(rx, 50)
        assert len(got) == 50 and all(m.get_type() == "ATTITUDE" for m in got)
        assert rx.stats.signing_rejected == 1
        assert rx.mav.signing.timestamp < future  # our timestamp was not raised by the forged frame
    finally:
        raw.close()
        rx.close()
        tx.close()


def test_receiver_without_key_accepts_signed_frames(udp_rx):
    rx, raw, addr = udp_rx
    raw.sendto(raw_frame(att_msg(4), key=OTHER_KEY), addr)
    got = drain(rx, 1)
    assert [m.time_boot_ms for m in got] == [4]


def test_unknown_id_with_signing_on_is_dropped():
    rx = make_signed_rx()
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    addr = ("127.0.0.1", rx.local_address[1])
    try:
        raw.sendto(bytes([0xFD, 2, 0, 0, 0, 7, 7, 0x56, 0x34, 0x12, 0xAA, 0xBB, 0, 0]), addr)
        raw.sendto(raw_frame(att_msg(1), key=KEY), addr)
        got = drain(rx, 1)
        assert [m.get_type() for m in got] == ["ATTITUDE"] and rx.stats.unknown_msgs == 1
    finally:
        raw.close()
        rx.close()


def test_keys_never_in_repr():
    cfg = SigningConfig(KEY)
    ep = MavEndpoint("udpin:127.0.0.1:0", source_system=1, source_component=1, signing=cfg)
    for text in (repr(cfg), str(cfg), repr(ep)):
        assert KEY.hex() not in text and repr(KEY) not in text and "key=" not in text


def test_signing_config_validation_and_key_file(tmp_path):
    with pytest.raises(ValueError, match="32 bytes"):
        SigningConfig(b"short")
    with pytest.raises(ValueError, match="link_id"):
        SigningConfig(KEY, link_id=256)
    hexfile = tmp_path / "k.hex"
    hexfile.write_text(KEY.hex().upper() + "\n")
    rawfile = tmp_path / "k.bin"
    rawfile.write_bytes(OTHER_KEY)
    badfile = tmp_path / "k.bad"
    badfile.write_text("not a key")
    assert SigningConfig.from_key_file(hexfile).key == KEY
    cfg = SigningConfig.from_key_file(rawfile, link_id=2, timestamp_file=str(tmp_path / "ts"))
    assert (cfg.key, cfg.link_id, cfg.timestamp_file) == (OTHER_KEY, 2, str(tmp_path / "ts"))
    with pytest.raises(ValueError, match="64 hex characters"):
        SigningConfig.from_key_file(badfile)
    assert mavlink.MAVLINK_MSG_ID_RADIO_STATUS in SigningConfig(KEY).allow_unsigned


def test_timestamp_persistence_across_restart(tmp_path, monkeypatch):
    """A sender whose clock is stuck (no RTC) must not reuse timestamps after a restart."""
    stuck = signing_timestamp_now()
    monkeypatch.setattr(transport_signing, "signing_timestamp_now", lambda: stuck)
    tsfile = str(tmp_path / "ts")
    rx = make_signed_rx()
    url = f"udpout:127.0.0.1:{rx.local_address[1]}"
    try:
        first = MavEndpoint(url, source_system=245, source_component=190,
                            signing=SigningConfig(KEY, timestamp_file=tsfile))
        first.open()
        for i in range(30):
            first.send(att_msg(i))
        assert len(drain(rx, 30)) == 30
        first.close()
        assert int(open(tsfile).read()) >= stuck + 30

        # without the file the restarted sender would start at the stuck clock again: replays, rejected
        amnesiac = MavEndpoint(url, source_system=245, source_component=190, signing=SigningConfig(KEY))
        amnesiac.open()
        amnesiac.send(att_msg(100))
        amnesiac.close()

        again = MavEndpoint(url, source_system=245, source_component=190,
                            signing=SigningConfig(KEY, timestamp_file=tsfile))
        again.open()
        for i in range(5):
            again.send(att_msg(200 + i))
        got = drain(rx, 5)
        assert [m.time_boot_ms for m in got] == [200, 201, 202, 203, 204]
        assert rx.stats.signing_rejected == 1
        again.close()
    finally:
        rx.close()


def test_outgoing_timestamp_follows_the_clock_after_idle(monkeypatch):
    """pymavlink alone adds +1 per message and ignores the clock; a peer restarted after > 60 s idle
    would then reject us as a too-old new stream."""
    clock = [signing_timestamp_now()]
    monkeypatch.setattr(transport_signing, "signing_timestamp_now", lambda: clock[0])
    tx = MavEndpoint("udpout:127.0.0.1:9", source_system=245, source_component=190, signing=SigningConfig(KEY))
    tx.open()
    try:
        tx.send(att_msg())
        clock[0] += 90 * 100_000  # 90 s idle
        rx = make_signed_rx()  # a freshly restarted peer
        try:
            tx._target = ("127.0.0.1", rx.local_address[1])
            tx.send(att_msg(7))
            got = drain(rx, 1)
            assert [m.time_boot_ms for m in got] == [7]
        finally:
            rx.close()
    finally:
        tx.close()


# ----------------------------------------------------------------------------------------------- peers
@pytest.mark.realtime
def test_udpin_peer_table_bounded_expiring_and_allow_list(udp_rx):
    rx, raw, addr = udp_rx
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(12)]
    try:
        for s in socks:
            s.sendto(raw_frame(hb_msg()), addr)
        drain(rx, 12)
        assert len(rx.peers) == transport.MAX_UDP_PEERS
        assert rx.peers[0] == ("127.0.0.1", socks[-1].getsockname()[1])  # most recent first
        # a stray host sending junk is not learned
        raw.sendto(b"\x00junk", addr)
        drain(rx, 1, timeout=0.1)
        assert ("127.0.0.1", raw.getsockname()[1]) not in rx.peers
    finally:
        for s in socks:
            s.close()

    short = MavEndpoint("udpin:127.0.0.1:0", source_system=1, source_component=1, peer_expiry_s=0.05)
    short.open()
    try:
        raw.sendto(raw_frame(hb_msg()), ("127.0.0.1", short.local_address[1]))
        assert drain(short, 1) and len(short.peers) == 1
        time.sleep(0.15)
        assert short.peers == []
        assert short.send(heartbeat(short)) is False
    finally:
        short.close()

    stray = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stray.bind(("127.0.0.1", 0))
    guarded = MavEndpoint("udpin:127.0.0.1:0", source_system=1, source_component=1,
                          allowed_peers={("127.0.0.1", raw.getsockname()[1])})
    guarded.open()
    try:
        gaddr = ("127.0.0.1", guarded.local_address[1])
        stray.sendto(raw_frame(hb_msg()), gaddr)
        raw.sendto(raw_frame(att_msg(3)), gaddr)
        got = drain(guarded, 1)
        assert [m.get_type() for m in got] == ["ATTITUDE"]
        assert guarded.stats.peer_rejected == 1 and guarded.peers == [("127.0.0.1", raw.getsockname()[1])]
    finally:
        stray.close()
        guarded.close()


# ----------------------------------------------------------------------------------------------- TCP
def test_tcp_tcpin_round_trip_two_clients():
    server = MavEndpoint("tcpin:127.0.0.1:0", source_system=1, source_component=1)
    server.open()
    port = server.local_address[1]
    clients = [MavEndpoint(f"tcp:127.0.0.1:{port}", source_system=245 + i, source_component=190)
               for i in range(2)]
    try:
        for c in clients:
            c.open()
            assert c.send(heartbeat(c))  # may be queued until the non-blocking connect completes
        got = []
        deadline = time.monotonic() + 3
        while len(got) < 2 and time.monotonic() < deadline:
            for c in clients:
                c.receive()  # lets a pending connect finish and flush
            got += drain(server, 2 - len(got), timeout=0.05)
        assert sorted(m.get_srcSystem() for m in got) == [245, 246]
        assert len(server.peers) == 2
        for i in range(3):
            assert server.send(att_msg(i))
        for c in clients:
            assert [m.time_boot_ms for m in drain(c, 3)] == [0, 1, 2]
        # a client that goes away is dropped cleanly
        clients[0].close()
        deadline = time.monotonic() + 3
        while len(server.peers) > 1 and time.monotonic() < deadline:
            drain(server, 1, timeout=0.05)
        assert len(server.peers) == 1
        assert server.send(att_msg(9))
        assert [m.time_boot_ms for m in drain(clients[1], 1)] == [9]
    finally:
        for c in clients:
            c.close()
        server.close()


def test_tcp_stream_split_across_reads():
    server = MavEndpoint("tcpin:127.0.0.1:0", source_system=1, source_component=1)
    server.open()
    s = socket.create_connection(("127.0.0.1", server.local_address[1]), timeout=2)
    try:
        data = b"".join(raw_frame(att_msg(i), seq=i) for i in range(5))
        s.sendall(data[:17])
        drain(server, 1, timeout=0.1)
        s.sendall(data[17:])
        assert [m.time_boot_ms for m in drain(server, 5)] == list(range(5))
        assert server.stats.bad_frames == 0
    finally:
        s.close()
        server.close()


def test_tcp_connect_refused_is_send_error_not_exception():
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # nothing listens there now
    c = MavEndpoint(f"tcp:127.0.0.1:{port}", source_system=245, source_component=190)
    try:
        c.open()
    except OSError:
        return  # refused synchronously: also a clear error
    try:
        deadline = time.monotonic() + 2
        while c._conns and time.monotonic() < deadline:
            c.receive()
            time.sleep(0.01)
        assert c.send(heartbeat(c)) is False and c.stats.tx_errors >= 1
    finally:
        c.close()


# ----------------------------------------------------------------------------------------------- serial
def test_serial_via_pty():
    pytest.importorskip("serial")
    master, slave = os.openpty()
    path = os.ttyname(slave)
    ep = MavEndpoint(path, source_system=1, source_component=1, baud=57600)
    try:
        ep.open()
        os.write(master, raw_frame(att_msg(1)) + raw_frame(att_msg(2), seq=1))
        assert [m.time_boot_ms for m in drain(ep, 2)] == [1, 2]
        assert ep.peers == [(path, 57600)]
        assert ep.send(heartbeat(ep))
        r, _, _ = select.select([master], [], [], 2)
        assert r
        p = mavlink.MAVLink(None)
        p.robust_parsing = True
        [m] = p.parse_buffer(os.read(master, 1024))
        assert m.get_type() == "HEARTBEAT"
    finally:
        ep.close()
        os.close(master)
        os.close(slave)


# ----------------------------------------------------------------------------------------------- asyncio
@pytest.mark.realtime
async def test_attach_delivers_without_blocking_the_loop():
    rx = MavEndpoint("udpin:127.0.0.1:0", source_system=1, source_component=1)
    rx.open()
    tx = MavEndpoint(f"udpout:127.0.0.1:{rx.local_address[1]}", source_system=245, source_component=190)
    tx.open()
    batches: list[int] = []
    received: list = []
    done = asyncio.Event()
    ticks = 0

    def on_messages(msgs):
        batches.append(len(msgs))
        received.extend(msgs)
        if len(received) >= 2000:
            done.set()

    async def ticker():
        nonlocal ticks
        while True:
            await asyncio.sleep(0.005)
            ticks += 1

    rx.attach(asyncio.get_running_loop(), on_messages)
    t = asyncio.create_task(ticker())
    try:
        for i in range(1000):  # a burst larger than one callback may take
            tx.send(att_msg(i))
        await asyncio.sleep(0.02)
        ticks_after_burst = ticks
        assert ticks_after_burst >= 1  # the ticker ran while the burst was being drained
        for i in range(1000, 2000):
            tx.send(att_msg(i))
            if i % 100 == 0:
                await asyncio.sleep(0.006)
        await asyncio.wait_for(done.wait(), 5)
        assert [m.time_boot_ms for m in received] == list(range(2000))
        assert max(batches) <= transport.MAX_DATAGRAMS_PER_CALL
        assert ticks > ticks_after_burst
    finally:
        t.cancel()
        rx.detach()
        rx.close()
        tx.close()


async def test_tcp_attach_round_trip():
    loop = asyncio.get_running_loop()
    server = MavEndpoint("tcpin:127.0.0.1:0", source_system=1, source_component=1)
    server.open()
    client = MavEndpoint(f"tcp:127.0.0.1:{server.local_address[1]}", source_system=245, source_component=190)
    client.open()
    at_server: list = []
    at_client: list = []
    server.attach(loop, at_server.extend)
    client.attach(loop, at_client.extend)
    try:
        client.send(heartbeat(client))  # queued, flushed by the loop's writer once connected
        for _ in range(300):
            if at_server:
                break
            await asyncio.sleep(0.01)
        assert [m.get_srcSystem() for m in at_server] == [245]
        server.send(att_msg(5))
        for _ in range(300):
            if at_client:
                break
            await asyncio.sleep(0.01)
        assert [m.time_boot_ms for m in at_client] == [5]
    finally:
        client.close()
        server.close()


def test_a_failing_recorder_tap_is_detached_once_and_the_link_goes_on(udp_rx, caplog):
    """A .tlog on a full disk used to raise inside the reader and blind the session: now the tap is
    detached with one report and every message is still delivered."""
    rx, raw, addr = udp_rx
    calls = []

    def full_disk_tap(is_tx, frame):
        calls.append(is_tx)
        raise OSError(28, "No space left on device")

    rx.tap = full_disk_tap
    with caplog.at_level("ERROR", logger="link.transport"):
        for i in range(5):
            raw.sendto(raw_frame(att_msg(i), seq=i), addr)
        got = drain(rx, 5)
    assert [m.time_boot_ms for m in got] == [0, 1, 2, 3, 4]
    assert rx.tap is None and len(calls) == 1
    reports = [r for r in caplog.records if "recorder failed" in r.getMessage()]
    assert len(reports) == 1 and "No space left" in reports[0].getMessage()

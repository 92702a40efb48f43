"""Seeded, bounded fuzzing of both MAVLink ports during a flight (mavlink-notes part 2 §2 and §5.8-9).

Generators: random bytes, random bytes behind a frame marker, 1-8 bit flips of valid frames (unsigned
MAVLink 2, signed, MAVLink 1), truncations, length/flag tampering, valid-CRC random payloads of known
message ids, NaN/Inf in real payloads (CRC fixed) and splices. Volume: 36,000 datagrams per port, as much
as 60 s of the link's real traffic (~600 messages/s), sent faster, while the app flies the emulator in
lockstep. Checks: no exception escapes (event loop handler, logged errors, handler/callback error
counters), no phantom vehicle, no state change on either side, bounded memory and tables, the flight
completes as without the fuzz. The valid-CRC frames use ids other than the two real ends': impersonating
them with well-formed frames is an attack that only signing stops, checked by the signed-link test below.
"""

from __future__ import annotations

import asyncio
import logging
import math
import random
import socket
import struct
import time
import gc
import sys

import pytest

from gcs.flight.headless import fly_async
from gcs.flight.options import FlightOptions
from gcs.scenarios import scenario_from_dict
from link.session import VehicleSession
from link.transport import (
    MAX_SEQ_STREAMS,
    MAX_SIGNING_STREAMS,
    MAX_UDP_PEERS,
    MavEndpoint,
    SigningConfig,
    mavlink,
)
from sim_vehicle.mavlink_server import SimServer, SimServerConfig

FUZZ_DATAGRAMS_PER_PORT = 36_000
VEHICLE_IDS = (1, 1)
APP_IDS = (246, 191)

HOVER = scenario_from_dict({
    "name": "fuzzed-hover", "duration_s": 30.0, "start": "ground", "metrics_from_s": 3.0,
    "references": {"x": 0.0, "y": 0.0, "yaw": 0.0,
                   "h": {"initial": 0.0, "segments": [{"type": "quintic", "t0": 0.0, "t1": 2.0, "to": 1.0}]}},
})


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Fuzzer:
    """Seeded datagram generator. ``next()`` returns one datagram; ``kinds`` counts what was generated."""

    MSG_CLASSES = [c for _, c in sorted(mavlink.mavlink_map.items())]

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)
        self.kinds: dict[str, int] = {}
        self._seq = 0
        key = bytes(self.rng.randrange(256) for _ in range(32))
        self.templates = self._templates(key)
        self._gens = [
            (self.random_bytes, 2), (self.random_behind_marker, 2), (self.bit_flips, 4), (self.truncated, 2),
            (self.tampered_header, 2), (self.valid_crc_random_payload, 4), (self.nan_payload, 2), (self.splice, 1),
        ]
        self._weights = [w for _, w in self._gens]

    def _ids(self) -> tuple[int, int]:
        while True:
            ids = (self.rng.randrange(256), self.rng.randrange(256))
            if ids not in (VEHICLE_IDS, APP_IDS):
                return ids

    def _templates(self, key: bytes) -> list[bytes]:
        """Valid frames of both ends' traffic, from other ids and to other targets (they are well-formed
        messages: acted on, they must be harmless)."""
        out = []
        for signed in (False, True):
            for v1 in (False, True):
                if signed and v1:
                    continue
                m = mavlink.MAVLink(None, srcSystem=42, srcComponent=1)
                if v1:
                    m.WIRE_PROTOCOL_VERSION = "1.0"
                if signed:
                    m.signing.secret_key = key
                    m.signing.sign_outgoing = True
                    m.signing.timestamp = 1
                msgs = [
                    mavlink.MAVLink_heartbeat_message(2, 12, 1, 0, 4, 3),
                    mavlink.MAVLink_attitude_message(1000, 0.1, -0.1, 1.0, 0.0, 0.0, 0.0),
                    mavlink.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -1.0, 0.0, 0.0, 0.0),
                    mavlink.MAVLink_command_long_message(99, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
                    mavlink.MAVLink_set_attitude_target_message(0, 99, 1, 3, [1, 0, 0, 0], 0, 0, 0, 0.5),
                    mavlink.MAVLink_param_value_message(b"SIM_PAYLOAD_G", 5.0, 9, 30, 0),
                    mavlink.MAVLink_statustext_message(6, b"fuzz", 0, 0),
                ]
                for msg in msgs:
                    out.append(bytes(msg.pack(m)))
                    m.seq = (m.seq + 1) & 0xFF
        return out

    def next(self) -> bytes:
        gen = self.rng.choices(self._gens, self._weights)[0][0]
        self.kinds[gen.__name__] = self.kinds.get(gen.__name__, 0) + 1
        return gen()

    def random_bytes(self) -> bytes:
        return self.rng.randbytes(self.rng.randint(1, 300))

    def random_behind_marker(self) -> bytes:
        return bytes([self.rng.choice((0xFD, 0xFE))]) + self.rng.randbytes(self.rng.randint(0, 280))

    def bit_flips(self) -> bytes:
        buf = bytearray(self.rng.choice(self.templates))
        for _ in range(self.rng.randint(1, 8)):
            i = self.rng.randrange(len(buf) * 8)
            buf[i >> 3] ^= 1 << (i & 7)
        return bytes(buf)

    def truncated(self) -> bytes:
        t = self.rng.choice(self.templates)
        return t[: self.rng.randrange(1, len(t))]

    def tampered_header(self) -> bytes:
        buf = bytearray(self.rng.choice(self.templates))
        field = self.rng.choice((1, 2, 3)) if buf[0] == 0xFD else 1  # length, incompat, compat flags
        buf[field] = self.rng.randrange(256)
        return bytes(buf)

    def valid_crc_random_payload(self) -> bytes:
        cls = self.rng.choice(self.MSG_CLASSES)
        size = cls.unpacker.size
        payload = self.rng.randbytes(self.rng.randint(1, size))  # MAVLink 2 may trim trailing zeros
        sysid, compid = self._ids()
        self._seq = (self._seq + 1) & 0xFF
        hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, self._seq, sysid, compid,
                          cls.id & 0xFFFF, cls.id >> 16)
        crc = mavlink.x25crc(hdr[1:] + payload)
        crc.accumulate(bytes([cls.crc_extra]))
        return hdr + payload + struct.pack("<H", crc.crc)

    def nan_payload(self) -> bytes:
        sysid, compid = self._ids()
        m = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        bad = self.rng.choice((math.nan, math.inf, -math.inf, 1e38))
        msg = self.rng.choice([
            mavlink.MAVLink_attitude_message(5, bad, 0.0, 0.0, 0.0, bad, 0.0),
            mavlink.MAVLink_local_position_ned_message(5, 0.0, bad, bad, 0.0, 0.0, 0.0),
            mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 3, [bad, 0, 0, 0], 0, 0, bad, bad),
            mavlink.MAVLink_command_long_message(1, 1, 400, 0, bad, bad, bad, bad, bad, bad, bad),
            mavlink.MAVLink_param_set_message(1, 1, b"SIM_PAYLOAD_G", bad, 9),
        ])
        return bytes(msg.pack(m))

    def splice(self) -> bytes:
        a, b = self.rng.choice(self.templates), self.rng.choice(self.templates)
        return a[: self.rng.randrange(1, len(a))] + b


def test_fuzzer_is_seeded_and_covers_every_generator():
    a, b = Fuzzer(1), Fuzzer(1)
    da = [a.next() for _ in range(2000)]
    assert da == [b.next() for _ in range(2000)]
    assert set(a.kinds) == {g.__name__ for g, _ in a._gens}
    # The valid-CRC generator really produces frames a parser accepts.
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    ok = 0
    for _ in range(300):
        msgs = p.parse_buffer(Fuzzer(ok + 7).valid_crc_random_payload()) or []
        ok += sum(1 for m in msgs if m.get_type() != "BAD_DATA")
    assert ok >= 250


class _Errors(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


@pytest.mark.realtime
@pytest.mark.timeout(150)
def _wire_bits(wire: tuple) -> tuple:
    """A PARAM_VALUE's fields with the float as its bytes (NaN-safe)."""
    return tuple(struct.pack("<f", v) if isinstance(v, float) else v for v in wire)


async def test_fuzz_both_ports_during_a_flight(monkeypatch):
    loop = asyncio.get_running_loop()
    loop_errors: list[dict] = []
    loop.set_exception_handler(lambda _loop, ctx: loop_errors.append(ctx))
    errors = _Errors()
    logging.getLogger().addHandler(errors)
    sessions: list[VehicleSession] = []
    real_start = VehicleSession.start

    async def start(self):
        sessions.append(self)
        return await real_start(self)

    monkeypatch.setattr(VehicleSession, "start", start)
    gport = free_udp_port()
    events: list[tuple[float, str]] = []
    server = SimServer(SimServerConfig(mavlink_url=f"udpout:127.0.0.1:{gport}", lockstep=True, land_speed_m_s=1.0),
                       on_event=lambda e: events.append((e.t_s, e.text)))
    await server.start()
    params_before = [server.params.wire(i) for i in range(len(server.params))]
    vport = server.local_addresses[0][1]
    report: dict = {}

    async def fuzz() -> None:
        while not any(text == "Mode changed to OFFBOARD" for _, text in events):
            await asyncio.sleep(0.01)
        await asyncio.sleep(0.5)
        fz = Fuzzer(2024)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        sent = {"app": 0, "vehicle": 0}
        bytes_sent = {"app": 0, "vehicle": 0}
        mem_quarter = None
        try:
            for i in range(FUZZ_DATAGRAMS_PER_PORT):
                for name, port in (("app", gport), ("vehicle", vport)):
                    d = fz.next()
                    try:
                        s.sendto(d, ("127.0.0.1", port))
                        sent[name] += 1
                        bytes_sent[name] += len(d)
                    except BlockingIOError:
                        pass
                if i % 40 == 39:
                    await asyncio.sleep(0.001)  # let the readers drain: stay below the socket buffers
                if i == FUZZ_DATAGRAMS_PER_PORT // 4:
                    gc.collect()
                    mem_quarter = sys.getallocatedblocks()
            await asyncio.sleep(0.2)
            gc.collect()
            report.update(mem_quarter=mem_quarter, mem_end=sys.getallocatedblocks(),
                          sent=sent, bytes=bytes_sent, kinds=dict(fz.kinds), t_sim_end=server.vehicle.t_s)
        finally:
            s.close()

    t_wall = time.monotonic()
    fuzz_task = asyncio.create_task(fuzz())
    try:
        out = await fly_async(HOVER, FlightOptions(connect_url=f"udpin:127.0.0.1:{gport}", lockstep=True,
                                                   verbose=False))
        flight_end_sim = server.vehicle.t_s
        await asyncio.wait_for(fuzz_task, 60)
        vstats = server.links[0].ep.stats
        counters = dict(server.counters)
        params_after = [server.params.wire(i) for i in range(len(server.params))]
    finally:
        logging.getLogger().removeHandler(errors)
        await server.stop()
    wall = time.monotonic() - t_wall

    # The whole fuzz ran during the flight, and the flight went on as if nothing happened.
    assert report["sent"]["app"] >= 0.99 * FUZZ_DATAGRAMS_PER_PORT
    assert report["sent"]["vehicle"] >= 0.99 * FUZZ_DATAGRAMS_PER_PORT
    assert report["t_sim_end"] < flight_end_sim, "the flight ended before the fuzz did"
    assert out.exit_code == 0, out.reason
    assert out.result.outcome == "ok"
    assert out.result.summary()["altitude"]["rms_m"] < 0.01
    # No exception escaped anywhere.
    assert loop_errors == []
    assert [r.getMessage() for r in errors.records] == []
    assert counters.get("handler_errors", 0) == 0
    (session,) = sessions
    assert session.callback_errors == 0
    # No phantom vehicle; nothing of the fuzz changed either side's state.
    assert session.target_system == 1 and session.state.system_id == 1
    assert session.state.invalid_samples == 0
    # compared as wire bytes: an INT32 parameter is sent bytewise in the float (PX4), and -1
    # (CAL_GYRO0_ROT's default) is a NaN there, which never equals itself
    assert [_wire_bits(p) for p in params_after] == [_wire_bits(p) for p in params_before]
    assert all(server.personality.missions.count(t) == 0 for t in (0, 1, 2))  # no plan was stored
    texts = [t for _, t in events]
    assert texts.count("Armed by external command") == 1
    assert [t for t in texts if t.startswith("Mode changed")] == ["Mode changed to OFFBOARD", "Mode changed to LAND"]
    # Refusals of what the fuzz asked for are fine (a random SET_MODE, a NaN parameter); nothing else.
    expected = ("Armed by external command", "Mode changed to", "Takeoff detected", "Landing detected",
                "Auto-disarmed after landing", "Mode change denied:", "SIM_PAYLOAD_G: ", "Param ",
                "Offboard: second setpoint source",  # fuzzed setpoints from other sources: refused
                "Emulator overrun",  # the fuzz load may delay the emulator's clock: reported, not hidden
                # the mission protocol's refusals of fuzzed mission messages (PX4's texts), and the
                # timeout of an upload a fuzzed MISSION_COUNT started and nobody continued
                "WPM: ", "IGN MISSION_ITEM: ", "Mission item ", "Mission download request ignored",
                "Operation timeout")
    unexpected = sorted({t for t in texts if not t.startswith(expected)})
    assert unexpected == [], unexpected
    # The fuzz reached both parsers, which rejected it and kept their tables bounded.
    ep = session.endpoint
    assert ep.stats.bad_frames > 5000 and vstats.bad_frames > 5000
    assert ep.stats.unknown_msgs > 100 and vstats.unknown_msgs > 100
    assert ep.stats.rx_bytes > 0.9 * report["bytes"]["app"]
    assert vstats.rx_bytes > 0.9 * report["bytes"]["vehicle"]
    assert len(ep._seq) <= MAX_SEQ_STREAMS and len(ep._udp_peers) <= MAX_UDP_PEERS
    # Memory: 27,000 more datagrams per port after the first quarter leave (almost) nothing behind
    # (allocated blocks; the flight's own growth, its control log, is ~10 per period).
    assert report["mem_end"] - report["mem_quarter"] < 60_000, report
    print(f"fuzz: {report['sent']} datagrams, {report['kinds']}, wall {wall:.1f} s, "
          f"allocated blocks +{report['mem_end'] - report['mem_quarter']}; app bad {ep.stats.bad_frames} unknown "
          f"{ep.stats.unknown_msgs} junk {ep.stats.junk_bytes} B; vehicle bad {vstats.bad_frames} unknown "
          f"{vstats.unknown_msgs} junk {vstats.junk_bytes} B; events {len(texts)}")


async def test_fuzz_on_a_signed_link_delivers_nothing_but_allowed_radio_status():
    """With signing on, nothing of the fuzz reaches the application, not even well-formed frames carrying
    the vehicle's own ids; only RADIO_STATUS may pass unsigned, and it does not count as link liveness."""
    key = bytes(range(32))
    rx = MavEndpoint("udpin:127.0.0.1:0", source_system=246, source_component=191, signing=SigningConfig(key))
    rx.open()
    port = rx.local_address[1]
    fz = Fuzzer(99)
    fz._ids = lambda: VEHICLE_IDS  # impersonate the vehicle
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    got: list = []
    try:
        for i in range(12_000):
            s.sendto(fz.next(), ("127.0.0.1", port))
            if i % 50 == 49:
                await asyncio.sleep(0)
                got += rx.receive()
        await asyncio.sleep(0.05)
        got += rx.receive()
        st = rx.stats
        assert {m.get_type() for m in got} <= {"RADIO_STATUS"}
        assert all(not m.get_signed() for m in got)
        assert st.last_rx_monotonic == 0.0  # unauthenticated: no liveness
        assert rx.peers == []  # and no telemetry to the stray host
        assert st.unsigned_rejected > 2000 and st.bad_frames > 2000
        assert len(rx._signer) <= MAX_SIGNING_STREAMS
    finally:
        s.close()
        rx.close()

"""MAVLink 2 signing end to end: the app (VehicleSession / fly) and the emulator (SimServer) with one key.

The matrix of mavlink-notes part 2 §1 and §5.1-7, on both ends: signed frames accepted; unsigned, wrong-key,
replayed and too-old frames rejected and counted; RADIO_STATUS admitted unsigned without changing state or
counting as liveness; unknown ids never acted on; one forged future-timestamp frame cannot block the legit
stream (pymavlink's timestamp-before-HMAC flaw); a restart after more than 60 s, or with a clock that went
back, still links thanks to the persisted outgoing timestamp. An attacker here is a raw UDP socket.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import socket
import subprocess
import sys

import pytest
from pymavlink import mavutil

import link.transport as transport
import link.transport.signing as transport_signing
from gcs.flight.headless import fly_async
from gcs.flight.options import FlightOptions
from gcs.scenarios import scenario_from_dict
from link.session import VehicleSession, VehicleTimeout
from link.transport import SigningConfig, mavlink, signing_timestamp_now
from sim_vehicle.mavlink_server import SimServer, SimServerConfig

KEY = bytes.fromhex("3f1e2d3c4b5a69788796a5b4c3d2e1f00f1e2d3c4b5a69788796a5b4c3d2e1f0")
WRONG_KEY = bytes(32)
ONE_HOUR = 3600 * 100_000  # signing timestamp units (10 us)
S = 100_000
GCS_IDS = (246, 191)
ARM, DISARM = 1.0, 0.0

HOVER = scenario_from_dict({
    "name": "signed-hover", "duration_s": 4.0, "start": "ground", "metrics_from_s": 3.0,
    "references": {"x": 0.0, "y": 0.0, "yaw": 0.0,
                   "h": {"initial": 0.0, "segments": [{"type": "quintic", "t0": 0.0, "t1": 2.0, "to": 1.0}]}},
})


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def frame(msg, sysid: int, compid: int, *, key: bytes | None = None, link_id: int = 0, ts: int | None = None,
          seq: int = 0) -> bytes:
    """One packed frame as an attacker (or a replaying recorder) would send it."""
    m = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    m.seq = seq
    if key is not None:
        m.signing.secret_key = key
        m.signing.sign_outgoing = True
        m.signing.link_id = link_id
        m.signing.timestamp = signing_timestamp_now() if ts is None else ts
    return bytes(msg.pack(m))


def arm_msg(value: float):
    return mavlink.MAVLink_command_long_message(1, 1, 400, 0, value, 0, 0, 0, 0, 0, 0)


class Attacker:
    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)

    def send(self, data: bytes, addr) -> None:
        self.sock.sendto(data, addr)

    def heard(self) -> int:
        n = 0
        while True:
            try:
                self.sock.recv(4096)
                n += 1
            except BlockingIOError:
                return n

    def close(self) -> None:
        self.sock.close()


async def _until(pred, timeout_s: float = 3.0) -> bool:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while loop.time() < end:
        if pred():
            return True
        await asyncio.sleep(0.01)
    return pred()


async def _pair(tmp_path, *, ts_file: str | None = None):
    gport = free_udp_port()
    server = SimServer(SimServerConfig(mavlink_url=f"udpout:127.0.0.1:{gport}", signing=SigningConfig(KEY)))
    await server.start()
    session = VehicleSession(f"udpin:127.0.0.1:{gport}",
                             signing=SigningConfig(KEY, timestamp_file=ts_file or str(tmp_path / "gcs.ts")))
    await session.start()
    await session.wait_vehicle(5.0)
    return server, session


async def test_vehicle_side_signing_matrix(tmp_path):
    server, session = await _pair(tmp_path)
    atk = Attacker()
    vst = server.links[0].ep.stats
    vaddr = ("127.0.0.1", server.local_addresses[0][1])
    cmd = server.commander
    try:
        def delta(name, before):
            return getattr(vst, name) - before

        # 1. Unsigned COMMAND_LONG arm: rejected, counted, not armed.
        u0 = vst.unsigned_rejected
        atk.send(frame(arm_msg(ARM), *GCS_IDS), vaddr)
        assert await _until(lambda: delta("unsigned_rejected", u0) == 1)
        assert not cmd.armed
        # 2. Correct format, wrong key: rejected.
        s0 = vst.signing_rejected
        atk.send(frame(arm_msg(ARM), *GCS_IDS, key=WRONG_KEY), vaddr)
        assert await _until(lambda: delta("signing_rejected", s0) == 1)
        assert not cmd.armed
        # 3. Right key, but a new stream 90 s in the past: too old; 30 s: within the 60 s window.
        s0 = vst.signing_rejected
        atk.send(frame(arm_msg(ARM), *GCS_IDS, key=KEY, link_id=5, ts=signing_timestamp_now() - 90 * S), vaddr)
        assert await _until(lambda: delta("signing_rejected", s0) == 1)
        assert not cmd.armed
        atk.send(frame(arm_msg(ARM), *GCS_IDS, key=KEY, link_id=6, ts=signing_timestamp_now() - 30 * S), vaddr)
        assert await _until(lambda: cmd.armed)
        assert (await session.disarm()).accepted and not cmd.armed
        # 4. The legit, signed session: accepted. Its arm frame is recorded for a replay.
        sent: list[bytes] = []
        session.endpoint.tap = lambda is_tx, f: sent.append(f) if is_tx and f[7] == 76 else None
        assert (await session.arm()).accepted and cmd.armed
        assert (await session.disarm()).accepted and not cmd.armed
        arm_frame = next(f for f in sent if f[10:14] == b"\x00\x00\x80\x3f")  # param1 = 1.0
        # 5. Replay of the recorded, correctly signed arm: rejected (timestamp not newer than the stream's).
        s0 = vst.signing_rejected
        atk.send(arm_frame, vaddr)
        assert await _until(lambda: delta("signing_rejected", s0) == 1)
        assert not cmd.armed
        # 6. One forged frame on the legit stream with a timestamp an hour ahead: rejected (bad HMAC)...
        s0 = vst.signing_rejected
        atk.send(frame(arm_msg(ARM), *GCS_IDS, key=WRONG_KEY, link_id=0, ts=signing_timestamp_now() + ONE_HOUR),
                 vaddr)
        assert await _until(lambda: delta("signing_rejected", s0) == 1)
        # ...and it did not poison the stream: the legit session's next command still works.
        assert (await session.arm()).accepted and cmd.armed
        assert (await session.disarm()).accepted
        # 7. RADIO_STATUS is admitted unsigned (the spec's example), and changes nothing.
        delivered: list[bytes] = []
        server.links[0].ep.tap = lambda is_tx, f: None if is_tx else delivered.append(f)
        atk.send(frame(mavlink.MAVLink_radio_status_message(200, 180, 90, 10, 5, 0, 0), *GCS_IDS), vaddr)
        assert await _until(lambda: any(f[7] == 109 for f in delivered))
        # 8. Unknown message ids (which pymavlink lets through unchecked) are dropped, signed or not.
        k0 = vst.unknown_msgs
        unknown = bytes([0xFD, 4, 0, 0, 0, 246, 191, 0x56, 0x34, 0x12]) + b"\x01\x02\x03\x04" + b"\x00\x00"
        atk.send(unknown, vaddr)
        atk.send(bytes([0xFD, 4, 1, 0, 0, 246, 191, 0x56, 0x34, 0x12]) + b"\x01\x02\x03\x04" + bytes(15), vaddr)
        assert await _until(lambda: delta("unknown_msgs", k0) == 2)
        assert not cmd.armed and cmd.mode.name == "HOLD"
        assert atk.heard() == 0  # the vehicle (udpout) talks to its GCS only
    finally:
        atk.close()
        await session.close()
        await server.stop()


async def test_gcs_side_rejects_forged_telemetry_and_survives_a_poisoning_frame(tmp_path):
    server, session = await _pair(tmp_path)
    atk = Attacker()
    gaddr = ("127.0.0.1", session.endpoint.local_address[1])
    st, ls = session.state, session.stats
    try:
        assert await _until(lambda: session.sample_count > 20)
        recorded: list[bytes] = []
        session.endpoint.tap = lambda is_tx, f: recorded.append(f) if not is_tx and f[7] == 0 else None
        assert await _until(lambda: recorded, 3.0)  # a real, signed vehicle HEARTBEAT
        session.endpoint.tap = None
        armed_offboard = mavlink.MAVLink_heartbeat_message(2, 12, 128 | 1, 6 << 16, 4, 3)
        crazy = mavlink.MAVLink_local_position_ned_message(1, 100.0, 100.0, -50.0, 0, 0, 0)
        u0, s0 = ls.unsigned_rejected, ls.signing_rejected
        atk.send(frame(armed_offboard, 1, 1), gaddr)  # unsigned
        atk.send(frame(crazy, 1, 1), gaddr)
        atk.send(frame(armed_offboard, 1, 1, key=WRONG_KEY), gaddr)  # wrong key
        atk.send(recorded[0], gaddr)  # replay of a genuine heartbeat
        assert await _until(lambda: ls.unsigned_rejected - u0 == 2 and ls.signing_rejected - s0 == 2)
        assert not st.armed and st.mode_name != "OFFBOARD"
        assert abs(session.latest_sample.x) < 1.0
        # A forged frame claiming the vehicle's stream with a timestamp an hour ahead, then the real stream:
        # with pymavlink's own check this blocks the telemetry for an hour; here it keeps flowing.
        s0 = ls.signing_rejected
        atk.send(frame(crazy, 1, 1, key=WRONG_KEY, link_id=0, ts=signing_timestamp_now() + ONE_HOUR), gaddr)
        assert await _until(lambda: ls.signing_rejected == s0 + 1)
        n = session.sample_count
        assert await _until(lambda: session.sample_count > n + 50)
        assert ls.signing_rejected == s0 + 1  # the legit frames after it were all accepted
        # The attacker was never learned as a peer: no telemetry, no setpoints sent to it.
        assert atk.sock.getsockname() not in session.endpoint.peers
        assert atk.heard() == 0
        assert st.connected and session.target_system == 1
    finally:
        atk.close()
        await session.close()
        await server.stop()


async def test_wrong_key_on_the_app_is_a_clear_error(tmp_path):
    gport = free_udp_port()
    server = SimServer(SimServerConfig(mavlink_url=f"udpout:127.0.0.1:{gport}", signing=SigningConfig(KEY)))
    await server.start()
    session = VehicleSession(f"udpin:127.0.0.1:{gport}", signing=SigningConfig(WRONG_KEY))
    await session.start()
    try:
        with pytest.raises(VehicleTimeout, match="rejected by signing.*same key"):
            await session.wait_vehicle(1.5)
        assert session.stats.signing_rejected > 50 and session.stats.rx_msgs == 0
    finally:
        await session.close()
        await server.stop()


async def test_app_without_a_key_warns_that_the_signing_vehicle_will_ignore_it(tmp_path):
    gport = free_udp_port()
    server = SimServer(SimServerConfig(mavlink_url=f"udpout:127.0.0.1:{gport}", signing=SigningConfig(KEY)))
    await server.start()
    session = VehicleSession(f"udpin:127.0.0.1:{gport}")
    await session.start()
    try:
        await session.wait_vehicle(3.0)  # a receiver without a key accepts signed frames (as pymavlink/C)
        assert "signing is off here" in session.state.last_flag_text
        res = await session.command_long(400, (1.0,), timeout_s=0.2, retries=1)
        assert res.result_name == "TIMEOUT" and not server.commander.armed
        assert server.links[0].ep.stats.unsigned_rejected >= 2
    finally:
        await session.close()
        await server.stop()


@pytest.mark.timeout(60)
async def test_signed_flight_counts_injected_frames_in_the_json_link_stats_and_never_leaks_the_key(tmp_path, caplog):
    caplog.set_level(logging.DEBUG)
    key_file = tmp_path / "fxt.key"
    key_file.write_text(KEY.hex() + "\n")
    gport = free_udp_port()
    server = SimServer(SimServerConfig(mavlink_url=f"udpout:127.0.0.1:{gport}", lockstep=True, land_speed_m_s=1.0,
                                       signing=SigningConfig.from_key_file(key_file)))
    await server.start()
    atk = Attacker()
    stop = asyncio.Event()

    async def inject() -> None:  # unsigned and wrong-key telemetry at the app's port during the flight
        i = 0
        while not stop.is_set():
            hb = mavlink.MAVLink_heartbeat_message(2, 12, 1, 0, 4, 3)
            atk.send(frame(hb, 1, 1, seq=i & 255), ("127.0.0.1", gport))
            atk.send(frame(hb, 1, 1, key=WRONG_KEY, seq=i & 255), ("127.0.0.1", gport))
            i += 1
            await asyncio.sleep(0.02)

    task = asyncio.create_task(inject())
    log_dir = tmp_path / "logs"
    try:
        out = await fly_async(HOVER, FlightOptions(connect_url=f"udpin:127.0.0.1:{gport}", lockstep=True,
                                                   signing_key_file=str(key_file), log_dir=str(log_dir),
                                                   verbose=False))
    finally:
        stop.set()
        await task
        atk.close()
        await server.stop()
    assert out.exit_code == 0, out.reason
    summary = out.result.summary()
    link = json.loads(json.dumps(summary))["link"]  # what `fxt fly --json` prints
    assert link["signing"] is True
    assert link["unsigned_rejected"] > 10 and link["signing_rejected"] > 10
    vst = server.counters
    assert vst["setpoints"] > 700
    # The outgoing timestamp was persisted beside the key (so a restart after > 60 s still links).
    ts_file = str(key_file) + ".gcs-timestamp"
    assert int(open(ts_file).read()) > signing_timestamp_now() - 60 * S
    # The key is in no log line, no output, no frame; every frame of the tlog is signed, none is SETUP_SIGNING.
    text = "\n".join(r.getMessage() for r in caplog.records) + repr(summary)
    assert KEY.hex() not in text and KEY.hex().upper() not in text
    raw = (log_dir / "flight.tlog").read_bytes()
    assert KEY not in raw and KEY.hex().encode() not in raw
    mlog = mavutil.mavlink_connection(str(log_dir / "flight.tlog"))
    n = 0
    while (m := mlog.recv_match()) is not None:
        if m.get_type() == "BAD_DATA":
            continue
        n += 1
        buf = m.get_msgbuf()
        assert buf[0] == 0xFD and buf[2] & 1, m.get_type()  # signed MAVLink 2
        assert m.get_msgId() != 256  # SETUP_SIGNING
    assert n > 2000


def test_fxt_fly_sim_with_a_signing_key_file_end_to_end(tmp_path):
    key_file = tmp_path / "raw.key"
    key_file.write_bytes(KEY)  # 32 raw bytes work as well as 64 hex characters
    proc = subprocess.run([sys.executable, "-m", "gcs", "fly", "--sim", "--lockstep", "--scenario", "hover",
                           "--duration", "3", "--signing-key-file", str(key_file), "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    link = json.loads(proc.stdout)["link"]
    assert link["signing"] is True and link["rx"] > 1000 and link["signing_rejected"] == 0
    assert KEY.hex() not in proc.stdout + proc.stderr


def test_fxt_sim_accepts_signing_key_file():
    import argparse

    from sim_vehicle.cli import add_sim_arguments

    p = argparse.ArgumentParser()
    add_sim_arguments(p)
    assert p.parse_args(["--signing-key-file", "k"]).signing_key == "k"


async def test_restart_after_more_than_60s_and_with_a_clock_that_went_back(tmp_path, monkeypatch):
    """The outgoing timestamp is persisted. Here the app talks first (udpout to a listening vehicle, which
    answers only peers it has authenticated): a restart links after 90 s of silence, and also with a clock
    2 minutes behind (no RTC, an NTP step). Without the file that last restart is taken for a replay, and
    since the vehicle never hears a valid frame it never answers: no link until the clock catches up."""
    offset = {"s": 0.0}
    real_now = transport.signing_timestamp_now
    monkeypatch.setattr(transport_signing, "signing_timestamp_now", lambda: real_now() + int(offset["s"] * S))
    ts_file = str(tmp_path / "gcs.ts")
    vport = free_udp_port()
    server = SimServer(SimServerConfig(mavlink_url=f"udpin:127.0.0.1:{vport}", signing=SigningConfig(KEY)))
    await server.start()
    vst = server.links[0].ep.stats
    url = f"udpout:127.0.0.1:{vport}"

    async def session_links(signing: SigningConfig) -> bool:
        s = VehicleSession(url, signing=signing)
        await s.start()
        try:
            await s.wait_vehicle(2.5)
            return (await s.arm()).accepted and (await s.disarm()).accepted
        except VehicleTimeout:
            return False
        finally:
            await s.close()

    try:
        assert await session_links(SigningConfig(KEY, timestamp_file=ts_file))
        stored = int(open(ts_file).read())
        offset["s"] = 90.0  # restart 90 s later
        assert await session_links(SigningConfig(KEY, timestamp_file=ts_file))
        assert int(open(ts_file).read()) > stored
        offset["s"] = -120.0  # restart with the clock 2 minutes behind: the persisted value carries it
        assert await session_links(SigningConfig(KEY, timestamp_file=ts_file))
        r0 = vst.signing_rejected
        assert not await session_links(SigningConfig(KEY))  # control: the same restart without the file
        assert vst.signing_rejected > r0 and not server.commander.armed
    finally:
        await server.stop()


def test_corrupt_timestamp_file_falls_back_to_the_clock(tmp_path, caplog):
    ts = tmp_path / "gcs.ts"
    ts.write_text("not a number\n")
    ep = transport.MavEndpoint("udpout:127.0.0.1:9", source_system=246, source_component=191,
                               signing=SigningConfig(KEY, timestamp_file=str(ts)))
    assert "ignoring unreadable signing timestamp file" in caplog.text
    assert abs(ep.mav.signing.timestamp - signing_timestamp_now()) < 10 * S
    ep.open()
    ep.close()
    assert int(ts.read_text()) >= ep.mav.signing.timestamp  # rewritten with a good value
    assert os.path.getsize(ts) < 64


# ------------------------------------------------------------------------------------------------
# Ambiguous and exposed key files (issue 11)
# ------------------------------------------------------------------------------------------------

HEXISH_32 = b"0123456789abcdef0123456789ABCDEF"  # 32 bytes that read as hex: half a hex key, or a raw key?


def test_a_32_character_hex_looking_file_is_ambiguous_unless_said_raw(tmp_path):
    key = tmp_path / "k"
    key.write_bytes(HEXISH_32)
    with pytest.raises(ValueError, match="32 hex characters.*--signing-key-raw"):
        SigningConfig.from_key_file(key, raw=False)
    assert SigningConfig.from_key_file(key, raw=True).key == HEXISH_32
    assert SigningConfig.from_key_file(key).key == HEXISH_32  # after the command line said so
    key.write_bytes(KEY)  # a real raw key (not all hex digits) is not ambiguous
    assert SigningConfig.from_key_file(key, raw=False).key == KEY
    key.write_text(KEY.hex() + "\n")
    assert SigningConfig.from_key_file(key, raw=False).key == KEY
    with pytest.raises(ValueError, match="exactly 32 raw bytes with --signing-key-raw"):
        SigningConfig.from_key_file(key, raw=True)  # 65 bytes are not raw


def _cli(argv, capsys):
    import gcs.cli.main as cli

    try:
        code = cli.main(argv)
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


@pytest.mark.parametrize("command", [["fly", "--sim"], ["tui", "--sim"], ["sim", "--quiet", "--duration", "0.01"]])
def test_the_cli_refuses_the_ambiguous_file_without_the_flag(tmp_path, capsys, command):
    key = tmp_path / "k"
    key.write_bytes(HEXISH_32)
    key.chmod(0o600)
    code, err = _cli([*command, "--signing-key-file", str(key)], capsys)
    assert code == 2 and "--signing-key-raw" in err and "Traceback" not in err, err
    assert not list(tmp_path.glob("k.*-timestamp"))  # nothing written


def test_signing_key_raw_without_a_key_file_is_a_usage_error(capsys):
    code, err = _cli(["fly", "--sim", "--signing-key-raw"], capsys)
    assert code == 2 and "--signing-key-raw needs --signing-key-file" in err, err


def test_fxt_fly_sim_with_signing_key_raw_flies_signed_end_to_end(tmp_path):
    key_file = tmp_path / "raw.key"
    key_file.write_bytes(HEXISH_32)
    key_file.chmod(0o600)
    proc = subprocess.run([sys.executable, "-m", "gcs", "fly", "--sim", "--lockstep", "--scenario", "hover",
                           "--duration", "3", "--signing-key-file", str(key_file), "--signing-key-raw", "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    link = json.loads(proc.stdout)["link"]
    assert link["signing"] is True and link["rx"] > 1000 and link["signing_rejected"] == 0
    assert "warning" not in proc.stderr  # mode 0600: nothing to say


@pytest.mark.parametrize("mode, warned", [(0o600, False), (0o400, False), (0o640, True), (0o604, True),
                                          (0o666, True)])
def test_a_group_or_world_readable_key_file_is_warned_about_once(tmp_path, capsys, monkeypatch, mode, warned):
    import gcs.cli.common as common

    monkeypatch.setattr(common, "_mode_warned", set())
    key = tmp_path / "k"
    key.write_text(KEY.hex())
    key.chmod(mode)
    ns = argparse.Namespace(lockstep=True, sim=True, connect="", baud=None, rate=200.0,
                            signing_key_file=str(key), signing_key_raw=False)
    common.check_link_args(ns)
    common.check_link_args(ns)  # a second check (the TUI re-reads options) does not repeat it
    err = capsys.readouterr().err
    assert err.count("warning: signing key file") == (1 if warned else 0), err
    if warned:
        assert str(key) in err and f"{mode:04o}" in err and "chmod 600" in err

"""Flight logs over MAVLink's log protocol (sim_vehicle/log_protocol.py, flight_recorder.py,
flight_log.py), on a socket-less server in simulated time with pymavlink's messages: an armed
period is recorded as a .tlog, listed (PX4 from id 0, ArduPilot from 1), downloaded in MAVSDK's
chunks and parsed back as the recording; requests past the end, unknown ids, LOG_REQUEST_END,
LOG_ERASE, ArduPilot's refusal while armed, the memory cap and the directory store."""

import os
import struct

import pytest
from pymavlink import mavutil

from link.transport import mavlink
from sim_vehicle.flight_log import DirectoryLogStore, MemoryLogStore
from sim_vehicle.log_protocol import LOG_DATA_LEN
from sim_vehicle.personality.common import CommandResult
from tests.offline_server import offline_server
from tests.test_mission_protocol import Wire, cmd, send, sent

DT = 0.005
MAVSDK_CHUNK = 128 * LOG_DATA_LEN  # MAVSDK's LogFiles asks for this much at a time


def run(server, seconds, until=None):
    for _ in range(int(round(seconds / DT))):
        server.tick()
        if until is not None and until():
            return


def fly_once(server, hover_s=3.0):
    """Arm, take off, hover, land until disarmed: one armed period."""
    assert cmd(server, 22, *([float("nan")] * 6), server.config.home_alt_m + 2.0) is CommandResult.ACCEPTED
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    run(server, 6.0 + hover_s)
    assert cmd(server, 21) is CommandResult.ACCEPTED
    run(server, 60.0, until=lambda: not server.commander.armed)
    assert not server.commander.armed


def pump(server, rounds=2000):
    for _ in range(rounds):
        server.housekeep(0.0)


def entries(server, wire, start=0, end=0xFFFF, link=0):
    mark = len(server.links[link].ep.sent)
    send(server, wire, mavlink.MAVLink_log_request_list_message(1, 1, start, end), link)
    pump(server, 5)
    return sent(server, link, "LOG_ENTRY", mark)


def data(server, wire, log_id, ofs, count, link=0):
    mark = len(server.links[link].ep.sent)
    send(server, wire, mavlink.MAVLink_log_request_data_message(1, 1, log_id, ofs, count), link)
    pump(server, 1 + count // (40 * LOG_DATA_LEN) + 1 if count < 1 << 24 else 4000)
    return sent(server, link, "LOG_DATA", mark)


def download(server, wire, entry):
    """As MAVSDK's LogFiles: chunk after chunk, each checked for ofs/count."""
    out = bytearray()
    while len(out) < entry.size:
        want = min(MAVSDK_CHUNK, entry.size - len(out))
        got = data(server, wire, entry.id, len(out), want)
        assert [m.ofs for m in got] == list(range(len(out), len(out) + want, LOG_DATA_LEN))
        assert all(m.count == LOG_DATA_LEN for m in got[:-1]) and 0 < got[-1].count <= LOG_DATA_LEN
        for m in got:
            out += bytes(m.data[:m.count])
    return bytes(out)


def parse_tlog(blob, tmp_path):
    path = tmp_path / "dl.tlog"
    path.write_bytes(blob)
    mlog = mavutil.mavlink_connection(str(path))
    msgs = []
    while (m := mlog.recv_match()) is not None:
        msgs.append((m._timestamp, m))
    return msgs


def test_px4_serves_an_armed_period_as_a_tlog(tmp_path):
    server = offline_server()
    wire = Wire()
    run(server, 1.0)
    none = entries(server, wire)  # nothing recorded while disarmed: the "no logs" entry
    assert [(e.id, e.num_logs, e.last_log_num, e.size) for e in none] == [(0, 0, 0, 0)]
    t_arm = server.vehicle.t_s
    fly_once(server)
    t_disarm = server.vehicle.t_s
    run(server, 2.0)  # disarmed again: no new log
    (e,) = entries(server, wire)
    log = server.flight_logs.logs()[0]
    assert (e.id, e.num_logs, e.last_log_num, e.size) == (0, 1, 0, log.size)
    boot = server.recorder.boot_unix_s
    assert e.time_utc == int(boot + t_disarm) or e.time_utc == int(boot + t_disarm) - 1  # the last record's
    blob = download(server, wire, e)
    assert blob == log.read(0, log.size)
    msgs = parse_tlog(blob, tmp_path)
    assert len(msgs) == server.recorder.frames > 0
    stamps = [t for t, _ in msgs]
    assert stamps == sorted(stamps)
    assert stamps[0] == pytest.approx(boot + t_arm, abs=0.05) and stamps[-1] <= boot + t_disarm + 1e-3
    kinds = {m.get_type() for _, m in msgs}
    assert {"HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "SYS_STATUS", "STATUSTEXT"} <= kinds
    assert all(m.get_srcSystem() == 1 and m.get_srcComponent() == 1 for _, m in msgs)
    beats = [m for _, m in msgs if m.get_type() == "HEARTBEAT"]  # 1 Hz of the vehicle's clock
    assert len(beats) == pytest.approx(t_disarm - t_arm, abs=1.0)
    assert all(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED for m in beats)
    assert msgs[0][1].get_type() == msgs[-1][1].get_type() == "STATUSTEXT"  # from the arming to the disarm
    assert msgs[0][1].text.startswith("Armed") and "disarm" in msgs[-1][1].text.lower()
    # the frames' own clock (time_boot_ms) agrees with the record stamps, and the flight is in it
    for t, m in msgs:
        if m.get_type() == "ATTITUDE":
            assert boot + m.time_boot_ms * 1e-3 == pytest.approx(t, abs=1e-3)
    alts = [m.relative_alt * 1e-3 for _, m in msgs if m.get_type() == "GLOBAL_POSITION_INT"]
    assert max(alts) == pytest.approx(2.0, abs=0.3)
    rate = sum(1 for _, m in msgs if m.get_type() == "ATTITUDE") / (t_disarm - t_arm)
    assert rate == pytest.approx(15.0, rel=0.1)  # PX4's NORMAL-mode rate, not the control rate


def test_requests_past_the_end_unknown_ids_end_and_erase():
    server = offline_server()
    wire = Wire()
    fly_once(server, hover_s=0.5)
    fly_once(server, hover_s=0.5)
    es = entries(server, wire)
    assert [(e.id, e.num_logs, e.last_log_num) for e in es] == [(0, 2, 1), (1, 2, 1)]
    assert [(e.id, e.last_log_num) for e in entries(server, wire, 1, 5)] == [(1, 1)]  # clamped
    size = es[1].size
    # a count that is not a multiple of 90: the last LOG_DATA carries the rest
    got = data(server, wire, 1, 90, 100)
    assert [(m.id, m.ofs, m.count) for m in got] == [(1, 90, 90), (1, 180, 10)]
    # the end of the log: the last LOG_DATA is short; at or past the end: one LOG_DATA of count 0
    tail = data(server, wire, 1, size - 5, 1000)
    assert [(m.ofs, m.count) for m in tail] == [(size - 5, 5)]
    for ofs in (size, size + 1000):
        assert [(m.ofs, m.count) for m in data(server, wire, 1, ofs, 90)] == [(ofs, 0)]
    assert data(server, wire, 7, 0, 90) == []  # no such log: ignored
    # LOG_REQUEST_END stops a transfer mid-way
    mark = len(server.links[0].ep.sent)
    send(server, wire, mavlink.MAVLink_log_request_data_message(1, 1, 0, 0, 0xFFFFFFFF))
    pump(server, 1)
    send(server, wire, mavlink.MAVLink_log_request_end_message(1, 1))
    pump(server, 100)
    assert len(sent(server, 0, "LOG_DATA", mark)) == 40  # one burst, then nothing
    send(server, wire, mavlink.MAVLink_log_erase_message(1, 1))
    assert server.flight_logs.logs() == []
    assert [(e.id, e.num_logs) for e in entries(server, wire)] == [(0, 0)]


def test_px4_needs_a_listing_before_data_and_serves_the_log_being_recorded():
    server = offline_server()
    wire = Wire()
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    run(server, 2.0)
    assert data(server, wire, 0, 0, 90) == []  # PX4: no listing yet, no data
    (e,) = entries(server, wire)  # the log being recorded, at its size now
    assert e.num_logs == 1 and e.size > 0
    run(server, 2.0)
    got = data(server, wire, 0, 0, 1 << 20)
    assert sum(m.count for m in got) == e.size  # served up to the listed size


def test_ardupilot_numbers_logs_from_one_and_refuses_while_armed():
    server = offline_server(personality="ardupilot", arming_delay_s=0.0, record_events=True)
    wire = Wire()
    run(server, 0.5)
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    run(server, 1.0)
    assert entries(server, wire) == []
    texts = [m.text for m in sent(server, 0, "STATUSTEXT")]
    assert texts.count("Disarm for log download") == 1
    assert entries(server, wire) == [] and [m.text for m in sent(server, 0, "STATUSTEXT")].count(
        "Disarm for log download") == 1  # said once
    assert cmd(server, 400, 0.0) is CommandResult.ACCEPTED
    run(server, 0.1)
    (e,) = entries(server, wire)
    assert (e.id, e.num_logs, e.last_log_num) == (1, 1, 1) and e.size > 0
    got = data(server, wire, 1, 0, 180)  # ArduPilot serves data without a listing too
    assert [(m.id, m.ofs, m.count) for m in got] == [(1, 0, 90), (1, 90, 90)]
    assert data(server, wire, 0, 0, 90) == []  # id 0 is not a log there


def test_logs_are_served_on_the_link_that_asked():
    server = offline_server()
    wire = Wire()
    fly_once(server, hover_s=0.5)
    assert entries(server, wire, link=1)[0].num_logs == 1
    assert sent(server, 0, "LOG_ENTRY") == []


def test_memory_store_is_capped():
    store = MemoryLogStore(cap_bytes=1000)
    rec = bytes(100)
    a = store.begin(1.0)
    assert all(a.append(rec, 2.0) for _ in range(6))
    a.close()
    b = store.begin(3.0)
    assert all(b.append(rec, 4.0) for _ in range(6))  # the oldest finished log makes room
    assert store.logs() == [b] and store.total_bytes == 600
    assert [b.append(rec, 5.0) for _ in range(5)] == [True] * 4 + [False]  # alone at the cap: truncated
    assert b.truncated and store.total_bytes == 1000


def test_recorder_memory_is_bounded_in_a_long_flight():
    server = offline_server(flight_log_cap_bytes=20_000)
    assert cmd(server, 22, *([float("nan")] * 6), server.config.home_alt_m + 2.0) is CommandResult.ACCEPTED
    assert cmd(server, 400, 1.0) is CommandResult.ACCEPTED
    run(server, 30.0)  # ~1.4 kB/s: the cap is reached after ~15 s
    assert server.commander.armed
    log = server.flight_logs.logs()[0]
    assert log.truncated and log.size <= 20_000 and server.recorder.dropped > 0


def test_directory_store_persists_across_runs_and_erases_only_its_logs(tmp_path):
    root = tmp_path / "logs"
    server = offline_server(flight_log_dir=str(root))
    fly_once(server, hover_s=0.5)
    server.recorder.close()
    files = sorted(p.relative_to(root).as_posix() for p in root.rglob("*.tlog"))
    assert len(files) == 1 and len(files[0].split("/")) == 2  # DIR/YYYY-MM-DD/HH_MM_SS.tlog
    blob = (root / files[0]).read_bytes()
    (t_us,) = struct.unpack(">Q", blob[:8])
    assert abs(t_us * 1e-6 - server.recorder.boot_unix_s) < 60
    (root / "notes.txt").write_text("mine")
    later = offline_server(flight_log_dir=str(root))  # a new run serves the earlier run's log
    wire = Wire()
    (e,) = entries(later, wire)
    assert e.size == len(blob) and e.time_utc == int(os.stat(root / files[0]).st_mtime)
    assert download(later, wire, e) == blob
    send(later, wire, mavlink.MAVLink_log_erase_message(1, 1))
    assert list(root.rglob("*.tlog")) == [] and (root / "notes.txt").read_text() == "mine"


def test_directory_store_names_do_not_collide(tmp_path):
    store = DirectoryLogStore(tmp_path, cap_bytes=4096)
    a, b = store.begin(1_700_000_000.2), store.begin(1_700_000_000.7)
    assert a.path != b.path and os.path.basename(b.path) == "22_13_20_1.tlog"
    assert a.append(bytes(10), 1_700_000_001.0) and not a.append(bytes(5000), 1_700_000_001.0)
    a.close()
    b.close()
    assert [log.size for log in store.logs()] == [10, 0]


def test_cli_flags_and_a_fleet_gets_a_directory_per_vehicle(tmp_path):
    import argparse

    from sim_vehicle.cli import add_sim_arguments, config_from_args, fleet_config_from_args

    p = argparse.ArgumentParser()
    add_sim_arguments(p)
    cfg = config_from_args(p.parse_args(["--flight-logs", str(tmp_path), "--flight-log-cap-mb", "2"]))
    assert cfg.flight_log_dir == str(tmp_path) and cfg.flight_log_cap_bytes == 2 * 1024 * 1024
    assert config_from_args(p.parse_args([])).flight_log_dir is None
    fleet = fleet_config_from_args(p.parse_args(["--vehicles", "2", "--flight-logs", str(tmp_path)]))
    assert [v.flight_log_dir for v in fleet.vehicles] == [str(tmp_path / "vehicle-1"), str(tmp_path / "vehicle-2")]


def test_an_unwritable_log_directory_is_reported_once_and_the_vehicle_flies_on(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    server = offline_server(flight_log_dir=str(blocker / "logs"), record_events=True)
    fly_once(server, hover_s=0.5)
    stopped = [e for e in server.events if e.text.startswith("Flight log stopped")]
    assert len(stopped) == 1 and not server.vehicle.crashed
    assert server.flight_logs.logs() == []


def test_a_cap_of_zero_records_nothing():
    server = offline_server(flight_log_cap_bytes=0)
    wire = Wire()
    fly_once(server, hover_s=0.5)
    assert server.recorder.frames == 0 and server.flight_logs.logs() == []
    assert [(e.id, e.num_logs) for e in entries(server, wire)] == [(0, 0)]

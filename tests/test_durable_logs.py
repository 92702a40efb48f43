"""Durable logs: `fxt fly --log DIR` killed with SIGKILL mid-flight loses at most about 1 s of flight.tlog and
control.csv (both are flushed and fsync'd every 0.5 s), and what is left still reads: mavlogdump.py and
pymavlink read the partial tlog (even cut inside a record), read_csv the CSV (even cut inside a line).

The app runs as a subprocess against the in-process emulator in real time (kill -9 is about wall time);
only that subprocess is killed, by its pid.
"""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time

import pytest
from pymavlink import mavutil

from gcs.control_log import read_csv
from sim_vehicle.mavlink_server import SimServer, SimServerConfig

MAVLOGDUMP = shutil.which("mavlogdump.py", path=os.path.dirname(sys.executable)) or shutil.which("mavlogdump.py")
SCENARIO = {
    "name": "killed-hover", "duration_s": 20.0, "start": "ground", "metrics_from_s": 3.0,
    "references": {"x": 0.0, "y": 0.0, "yaw": 0.0,
                   "h": {"initial": 0.0, "segments": [{"type": "quintic", "t0": 0.0, "t1": 2.0, "to": 1.0}]}},
}
FLY_FOR_S = 3.0  # of scenario time before the kill


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def tlog_records(path: str) -> list[tuple[int, bytes]]:
    """(timestamp_us, frame) of every complete record of a tlog, parsed independently of pymavlink."""
    data = open(path, "rb").read()
    out, i = [], 0
    while i + 8 + 12 <= len(data):
        ts = struct.unpack_from(">Q", data, i)[0]
        j = i + 8
        if data[j] == 0xFD:
            n = 12 + data[j + 1] + (13 if data[j + 2] & 1 else 0)
        elif data[j] == 0xFE:
            n = 8 + data[j + 1]
        else:
            raise AssertionError(f"no frame marker at offset {j}")
        if j + n > len(data):
            break  # a partial last record
        out.append((ts, data[j:j + n]))
        i = j + n
    return out


@pytest.fixture(scope="module")
def killed_flight(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("killed")
    scenario_file = tmp / "killed-hover.json"
    scenario_file.write_text(json.dumps(SCENARIO))
    log_dir = tmp / "logs"

    async def run():
        gport = free_udp_port()
        marks: dict[str, float] = {}

        def on_event(e) -> None:
            if e.text == "Mode changed to OFFBOARD" and "offboard_mono" not in marks:
                marks["offboard_mono"] = time.monotonic()

        server = SimServer(SimServerConfig(mavlink_url=f"udpout:127.0.0.1:{gport}"), on_event=on_event)
        accept = server._accept_setpoint

        def spy() -> None:  # when the app's setpoints arrive: its first climbing one is scenario t = 0
            accept()
            now = time.monotonic()
            if server._sp.thrust > 0.0 and "first_thrust_mono" not in marks:
                marks["first_thrust_mono"] = now
            marks["last_sp_mono"] = now

        server._accept_setpoint = spy
        await server.start()
        proc = subprocess.Popen(
            [sys.executable, "-m", "gcs", "fly", "--connect", f"udpin:127.0.0.1:{gport}", "--scenario",
             str(scenario_file), "--log", str(log_dir)],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            deadline = time.monotonic() + 60
            while "offboard_mono" not in marks:
                assert proc.poll() is None, proc.stderr.read().decode()
                assert time.monotonic() < deadline, "the flight did not start"
                await asyncio.sleep(0.01)
            while time.monotonic() < marks["offboard_mono"] + FLY_FOR_S:
                await asyncio.sleep(0.01)
            marks["kill_wall"] = time.time()
            marks["kill_mono"] = time.monotonic()
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10)
            marks["stderr"] = proc.stderr.read().decode(errors="replace")
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            proc.stderr.close()
            await server.stop()
        return marks

    # A loaded machine can make `fxt fly` abort by itself before the kill (its real-time streamer stops on a
    # single produce call > 2 periods, e.g. a 15 ms fsync of these very logs: see the xfail test below).
    # Such a run does not test kill -9, so it is repeated, a bounded number of times.
    for attempt in range(3):
        shutil.rmtree(log_dir, ignore_errors=True)
        marks = asyncio.run(run())
        if marks["kill_mono"] - marks["last_sp_mono"] < 0.2:
            break
    marks["attempts"] = attempt + 1
    return log_dir, marks


@pytest.mark.realtime  # wall-clock timing
def test_kill_9_loses_at_most_about_a_second_of_tlog(killed_flight):
    log_dir, marks = killed_flight
    recs = tlog_records(str(log_dir / "flight.tlog"))
    assert len(recs) > 1000
    last_s = recs[-1][0] * 1e-6
    lost_s = marks["kill_wall"] - last_s
    print(f"tlog: {lost_s:.3f} s lost")
    assert lost_s <= 1.0, f"tlog ends {lost_s:.2f} s before the kill"
    types = {f[7] | f[8] << 8 | f[9] << 16 for _, f in recs if f[0] == 0xFD}
    assert {0, 30, 32, 82} <= types  # heartbeats, telemetry and our own SET_ATTITUDE_TARGET


@pytest.mark.realtime  # wall-clock timing
def test_kill_9_loses_at_most_about_a_second_of_control_csv(killed_flight):
    log_dir, marks = killed_flight
    cols = read_csv(log_dir / "control.csv")
    t = cols["t_s"]
    assert len(t) > 100
    # What the app demonstrably flew: from its first climbing setpoint (the CSV's t = 0, a ground start) to
    # its last one before the kill, as the vehicle received them (real time: t tracks the wall clock).
    # Measured this way a starved process (a loaded machine) does not count as log loss.
    assert marks["kill_mono"] - marks["last_sp_mono"] < 0.2, marks["stderr"]
    flown_s = marks["last_sp_mono"] - marks["first_thrust_mono"]
    lost_s = flown_s - t[-1]
    print(f"csv: {lost_s:.3f} s lost")
    assert lost_s <= 1.0, f"control.csv ends {lost_s:.2f} s before the kill"
    assert all(b > a for a, b in zip(t, t[1:]))  # whole rows, in order


@pytest.mark.realtime  # wall-clock timing
def test_partial_tlog_reads_with_mavlogdump_even_cut_inside_a_record(killed_flight, tmp_path):
    log_dir, _ = killed_flight
    src = log_dir / "flight.tlog"
    recs = tlog_records(str(src))
    cut = tmp_path / "cut.tlog"
    data = src.read_bytes()
    cut.write_bytes(data[: len(data) - len(recs[-1][1]) // 2])  # the last record torn in two
    assert MAVLOGDUMP, "mavlogdump.py not installed"
    for path, n_expected in ((src, len(recs)), (cut, len(recs) - 1)):
        proc = subprocess.run([sys.executable, MAVLOGDUMP, "--types", "HEARTBEAT,SET_ATTITUDE_TARGET", str(path)],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert proc.stdout.count("HEARTBEAT") >= 2 and proc.stdout.count("SET_ATTITUDE_TARGET") > 100
        mlog = mavutil.mavlink_connection(str(path))
        n = 0
        while mlog.recv_match() is not None:
            n += 1
        assert n >= n_expected - 1  # pymavlink reads every complete record


@pytest.mark.realtime  # wall-clock timing
def test_csv_cut_inside_a_line_still_reads(killed_flight, tmp_path):
    log_dir, _ = killed_flight
    text = (log_dir / "control.csv").read_text()
    cut = tmp_path / "cut.csv"
    cut.write_text(text[: len(text) - 7])
    full, part = read_csv(log_dir / "control.csv"), read_csv(cut)
    assert len(part["t_s"]) == len(full["t_s"]) - 1


@pytest.mark.realtime  # wall-clock timing
@pytest.mark.timeout(60)
async def test_a_slow_disk_does_not_abort_a_logged_flight(tmp_path, monkeypatch):
    from gcs.flight.headless import fly_async
    from gcs.flight.options import FlightOptions
    from gcs.scenarios import scenario_from_dict

    real_fsync = os.fsync

    def slow_fsync(fd):  # an SD card / a busy disk
        time.sleep(0.015)
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", slow_fsync)
    gport = free_udp_port()
    server = SimServer(SimServerConfig(mavlink_url=f"udpout:127.0.0.1:{gport}", land_speed_m_s=1.0))
    await server.start()
    try:
        scenario = scenario_from_dict(dict(SCENARIO, duration_s=4.0))
        out = await fly_async(scenario, FlightOptions(connect_url=f"udpin:127.0.0.1:{gport}", log_dir=str(tmp_path),
                                                      verbose=False))
    finally:
        await server.stop()
    assert out.exit_code == 0, out.reason

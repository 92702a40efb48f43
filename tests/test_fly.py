"""`fxt fly` over loopback MAVLink against the bundled emulator (lockstep: fast, deterministic)."""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from pymavlink import mavutil

from gcs.control_log import read_csv
from gcs.flight.headless import fly_scenario
from gcs.scenarios import load_scenario
from gcs.simulate import run_simulation

FXT = [sys.executable, "-m", "gcs"]


@pytest.fixture(scope="module")
def paper30_flight(tmp_path_factory):
    log_dir = tmp_path_factory.mktemp("fly")
    proc = subprocess.run(
        [*FXT, "fly", "--sim", "--lockstep", "--scenario", "paper-30g", "--json", "--log", str(log_dir)],
        capture_output=True, text=True, timeout=180,
    )
    return proc, log_dir


def test_fly_sim_lockstep_paper30g_completes_and_lands(paper30_flight):
    proc, _ = paper30_flight
    assert proc.returncode == 0, proc.stderr
    obj = json.loads(proc.stdout)
    assert obj["outcome"] == "ok"
    assert obj["loop"]["mode"] == "lockstep" and obj["loop"]["periods"] >= 5000
    assert obj["link"]["lost"] == 0 and obj["link"]["bad"] == 0 and obj["link"]["rx"] > 15000
    for key in ("rate_hz", "period_p50_ms", "period_p99_ms", "missed"):
        assert key in obj["loop"]
    for key in ("tx", "rx", "lost", "bad"):
        assert key in obj["link"]
    assert "disarmed" in proc.stderr


def test_fly_metrics_agree_with_simulate(paper30_flight):
    """Same controller, same physics, same seed; the MAVLink path adds only float32 quantisation of the
    wire fields and the vehicle's idle thrust before take-off. Tolerance: 10 % of the in-process value or
    0.3 mm, whichever is larger (the figures agree to better than 1 % in practice)."""
    proc, _ = paper30_flight
    fly = json.loads(proc.stdout)["altitude"]
    sim = run_simulation(load_scenario("paper-30g")).summary()["altitude"]
    for key in ("rms_m", "max_abs_m", "iae"):
        assert fly[key] == pytest.approx(sim[key], rel=0.10, abs=3e-4), key
    assert abs(fly["sse_m"] - sim["sse_m"]) < 5e-4
    assert fly["settle_s"] == pytest.approx(sim["settle_s"], abs=0.05)


def test_fly_logs_a_tlog_mavlogdump_reads_and_the_control_csv(paper30_flight):
    _, log_dir = paper30_flight
    tlog = os.path.join(log_dir, "flight.tlog")
    mlog = mavutil.mavlink_connection(tlog)
    types = {}
    while True:
        m = mlog.recv_match()
        if m is None:
            break
        types[m.get_type()] = types.get(m.get_type(), 0) + 1
    assert types.get("HEARTBEAT", 0) >= 2
    assert types.get("SET_ATTITUDE_TARGET", 0) >= 5000  # our own setpoints are recorded too
    assert types.get("LOCAL_POSITION_NED", 0) >= 5000
    cols = read_csv(os.path.join(log_dir, "control.csv"))
    assert len(cols["t_s"]) == 5000


def test_fly_scenario_api_runs_torque_mode():
    scenario = load_scenario("paper-10g")
    from dataclasses import replace

    result = fly_scenario(replace(scenario, duration_s=8.0), setpoint="torque")
    assert result.outcome == "ok"
    assert result.summary()["altitude"]["rms_m"] < 0.01


def test_fly_without_a_vehicle_times_out_with_exit_1():
    proc = subprocess.run([*FXT, "fly", "--connect", "udpin:127.0.0.1:0", "--vehicle-timeout", "1"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert "no vehicle" in proc.stderr.lower() or "heartbeat" in proc.stderr.lower()


@pytest.mark.parametrize("argv, needle", [
    (["--lockstep"], "--lockstep needs --sim"),
    (["--payload-schedule", "0:0,5:10"], "needs --sim"),
    (["--connect", "bogus:thing"], "--connect"),
    (["--sim", "--rate", "300"], "--rate"),
])
def test_fly_bad_usage_exits_2(argv, needle):
    proc = subprocess.run([*FXT, "fly", *argv], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert needle in proc.stderr


@pytest.mark.realtime  # wall-clock timing
def test_ctrl_c_mid_flight_lands_and_disarms_first():
    proc = subprocess.Popen([*FXT, "fly", "--sim", "--scenario", "hover", "--duration", "30"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stderr.readline, "")), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not any("OFFBOARD" in ln for ln in lines):
            time.sleep(0.1)
        assert any("OFFBOARD" in ln for ln in lines), lines
        time.sleep(3.0)  # airborne in the take-off climb
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
        reader.join(timeout=5)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    seen = "".join(lines)
    assert proc.returncode == 130, seen
    assert "interrupted: landing" in seen
    assert "disarmed (ON_GROUND)" in seen

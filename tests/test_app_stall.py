"""Issue 11: a stall of the app itself (SIGSTOP of ``fxt fly``, a laptop's hiccup) shorter than the
vehicle's offboard timeout is survived: after it the freshest samples still sit in the socket
behind the ones buffered meanwhile (old by the vehicle's clock), and the app holds its last setpoint
while its reader drains them instead of stopping for stale telemetry. Subprocesses on loopback;
asserted: the outcome, the stall counted, the altitude excursion, never the wall time."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

FXT = [sys.executable, "-m", "gcs"]


def _free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.realtime
@pytest.mark.timeout(120)
def test_a_0_6_s_stall_of_the_app_is_survived_and_costs_under_10_cm():
    port = _free_udp_port()
    sim = subprocess.Popen(FXT + ["sim", "--mavlink", f"udpin:127.0.0.1:{port}"], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    fly = None
    try:
        assert "fxt sim" in sim.stdout.readline()
        fly = subprocess.Popen(FXT + ["fly", "--connect", f"udpout:127.0.0.1:{port}", "--scenario", "hover",
                                      "--json", "--accept-degraded"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        os.set_blocking(fly.stderr.fileno(), False)
        err = b""
        deadline = time.monotonic() + 60
        while b": flying " not in err:
            assert fly.poll() is None and time.monotonic() < deadline, err.decode(errors="replace")
            time.sleep(0.05)
            err += fly.stderr.read() or b""
        time.sleep(8.0)  # well into the hover's metrics window
        os.kill(fly.pid, signal.SIGSTOP)
        time.sleep(0.6)
        os.kill(fly.pid, signal.SIGCONT)
        os.set_blocking(fly.stderr.fileno(), True)
        out, rest = fly.communicate(timeout=90)
        err += rest
    finally:
        for p in (fly, sim):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
    assert fly.returncode == 0, err.decode(errors="replace")[-2000:]
    d = json.loads(out)
    assert d["loop"]["stalls"] >= 1 and d["loop"]["max_stall_ms"] >= 500.0, d["loop"]
    assert d["altitude"]["max_abs_m"] < 0.10, d["altitude"]

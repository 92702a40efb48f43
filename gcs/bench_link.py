"""Benchmarks of the MAVLink path: codec ceiling vs our link, the real-time 200 Hz loop vs a naive
``asyncio.sleep(dt)`` loop, lockstep periods per second, and memory of a long ``fxt fly --sim``.

All against the bundled emulator on loopback, started and stopped here (by its pid)."""

from __future__ import annotations

import asyncio
import math
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np

from controllers.types import StateEstimate
from gcs.flight.headless import fly_scenario
from gcs.flight.period import ControlPeriod
from gcs.scenarios import load_scenario
from link.session import VehicleSession
from link.streamer import SetpointStreamer
from link.transport import MavEndpoint, mavlink
from sim_vehicle.cli import start_sim_subprocess


def _pct(values, q) -> float:
    if len(values) == 0:
        return math.nan
    return float(np.percentile(np.asarray(values, dtype=float), q))


def bench_codec(quick: bool) -> dict:
    """pymavlink's encode+decode ceiling (msgs/s) beside our link's end-to-end telemetry handling:
    datagrams through a real udp socket pair into ``VehicleSession``'s reader (state + samples)."""
    n = 5000 if quick else 20000
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = [mavlink.MAVLink_attitude_message(i, 0.01, -0.02, 0.3, 0.0, 0.0, 0.1) for i in range(200)]
    best = 0.0
    for _ in range(3):
        rx = mavlink.MAVLink(None)
        rx.robust_parsing = True
        t0 = time.perf_counter()
        for i in range(n):
            buf = msgs[i % 200].pack(mav)
            rx.parse_buffer(buf)
        best = max(best, n / (time.perf_counter() - t0))

    async def link_rate() -> float:
        session = VehicleSession("udpin:127.0.0.1:0")
        await session.start()
        port = session.endpoint.local_address[1]
        vehicle = MavEndpoint(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
        vehicle.open()
        hb = vehicle.mav.heartbeat_encode(2, 12, 1, 0, 3)
        vehicle.send(hb)
        await session.wait_vehicle(5.0)
        rx0 = session.stats.rx_msgs
        t0 = time.perf_counter()
        sent = 0
        for i in range(n // 3):
            ms = i * 5
            vehicle.send(vehicle.mav.attitude_encode(ms, 0.01, -0.02, 0.3, 0.0, 0.0, 0.1))
            vehicle.send(vehicle.mav.attitude_quaternion_encode(ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
            vehicle.send(vehicle.mav.local_position_ned_encode(ms, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0))
            sent += 3
            if i % 20 == 0:
                await asyncio.sleep(0)  # let the reader drain (socket buffers are finite)
        deadline = time.perf_counter() + 5.0
        while session.stats.rx_msgs - rx0 < sent and time.perf_counter() < deadline:
            await asyncio.sleep(0.001)
        elapsed = time.perf_counter() - t0
        got = session.stats.rx_msgs - rx0
        vehicle.close()
        await session.close()
        return got / elapsed

    link = asyncio.run(link_rate())
    return {"codec_decode_msgs_per_s": best, "link_decode_msgs_per_s": link,
            "link_over_codec_pct": 100.0 * link / best}


def _start_sim(port: int, *, lockstep: bool) -> subprocess.Popen:
    argv = ["--mavlink", f"udpout:127.0.0.1:{port}", "--quiet"]
    if lockstep:
        argv.append("--lockstep")
    return start_sim_subprocess(argv, stdin=subprocess.DEVNULL)


def _stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


async def _hover_loop(duration_s: float, *, naive: bool) -> dict:
    """Fly hover on the emulator in real time, OFFBOARD, and time the 200 Hz loop."""
    session = VehicleSession("udpin:127.0.0.1:0")
    await session.start()
    proc = _start_sim(session.endpoint.local_address[1], lockstep=False)
    try:
        await session.wait_vehicle(15.0)
        await session.request_telemetry(200.0)  # as fxt fly does (PX4's default rates are ~30 Hz)
        scenario = replace(load_scenario("hover"), duration_s=1e6)
        ctl = ControlPeriod.with_cascade(scenario)
        st = StateEstimate()
        latencies: list[float] = []
        times: list[float] = []
        last = [None]

        def produce(t: float) -> bool:
            now = time.monotonic()
            times.append(now)
            s = session.latest_sample
            if s is None:
                return session.send_attitude_target(0.0, 0.0, 0.0, 0.0, 0.0) or True
            if s is not last[0]:  # the latency of the setpoint that answers a new sample
                latencies.append((now - s.rx_monotonic) * 1e3)
                last[0] = s
            st.x_m, st.y_m, st.z_m, st.vx_m_s, st.vy_m_s, st.vz_m_s = s.x, s.y, s.z, s.vx, s.vy, s.vz
            st.roll_rad, st.pitch_rad, st.yaw_rad, st.p_rad_s, st.q_rad_s, st.r_rad_s = (
                s.roll, s.pitch, s.yaw, s.p, s.q, s.r)
            sp = ctl.tick(t, st)
            return session.send_attitude_target(sp.roll_rad, sp.pitch_rad, sp.yaw_rad, sp.thrust_norm,
                                                sp.yaw_rate_rad_s) or True

        if naive:
            async def run_naive() -> None:
                t0 = time.monotonic()
                while time.monotonic() - t0 < duration_s:
                    produce(time.monotonic() - t0)
                    await asyncio.sleep(0.005)
            await run_naive()
            missed = None
        else:
            streamer = SetpointStreamer(produce, 200.0, phase_ref=lambda: (
                session.latest_sample.rx_monotonic if session.latest_sample is not None else None))
            await streamer.run(duration_s)
            missed = streamer.missed
        ctl.log.close()
    finally:
        await session.close()
        _stop(proc)
    periods = np.diff(np.asarray(times)) * 1e3
    err = np.abs(periods - 5.0)
    wall = times[-1] - times[0] if len(times) > 1 else math.nan
    return {
        "rate_hz": (len(times) - 1) / wall,
        "err_p50": _pct(err, 50), "err_p95": _pct(err, 95), "err_p99": _pct(err, 99),
        "err_max": float(err.max()) if len(err) else math.nan,
        "lat_p50": _pct(latencies, 50), "lat_p99": _pct(latencies, 99), "missed": missed,
    }


def bench_loop(quick: bool) -> dict:
    """The real-time 200 Hz offboard loop (absolute deadlines) beside a naive sleep(dt) loop, same run."""
    duration = 5.0 if quick else 20.0
    ours = asyncio.run(_hover_loop(duration, naive=False))
    naive = asyncio.run(_hover_loop(duration, naive=True))
    out = {
        "loop_rate_hz": ours["rate_hz"],
        "loop_rate_err_pct": 100.0 * abs(ours["rate_hz"] - 200.0) / 200.0,
        "loop_period_err_p50_ms": ours["err_p50"],
        "loop_period_err_p95_ms": ours["err_p95"],
        "loop_period_err_p99_ms": ours["err_p99"],
        "loop_period_err_max_ms": ours["err_max"],
        "loop_missed": ours["missed"],
        "latency_p50_ms": ours["lat_p50"],
        "latency_p99_ms": ours["lat_p99"],
        "naive_rate_hz": naive["rate_hz"],
        "naive_period_err_p50_ms": naive["err_p50"],
        "naive_period_err_p95_ms": naive["err_p95"],
        "naive_period_err_p99_ms": naive["err_p99"],
        "naive_period_err_max_ms": naive["err_max"],
    }
    out["naive_over_loop_p99_ratio"] = out["naive_period_err_p99_ms"] / max(out["loop_period_err_p99_ms"], 1e-6)
    return out


def bench_lockstep(quick: bool) -> dict:
    """Control periods per second of a lockstep flight (fxt fly --sim --lockstep), in flight only."""
    duration = 10.0 if quick else 25.0
    scenario = replace(load_scenario("paper-30g"), duration_s=duration)
    t0 = time.perf_counter()
    result = fly_scenario(scenario)
    wall = time.perf_counter() - t0
    loop = result.extra["loop"]
    return {"lockstep_periods_per_s": loop["rate_hz"], "lockstep_flight_wall_s": wall,
            "lockstep_outcome": result.outcome}


def bench_memory(quick: bool) -> dict:
    """Peak memory (RSS) of ``fxt fly --sim`` over a real-time flight, and its growth in the second
    half (it must be flat), sampled from /proc of the process we started."""
    duration = 20 if quick else 60
    cmd = [sys.executable, "-m", "gcs", "fly", "--sim", "--scenario", "hover", "--duration", str(duration)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
    samples: list[tuple[float, float]] = []
    t0 = time.monotonic()
    try:
        while proc.poll() is None and time.monotonic() - t0 < duration + 60:
            try:
                with open(f"/proc/{proc.pid}/status") as f:
                    for line in f:
                        if line.startswith("VmRSS:"):
                            samples.append((time.monotonic() - t0, int(line.split()[1]) / 1024.0))
                            break
            except OSError:
                break
            time.sleep(0.5)
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=30)
    if not samples:
        return {"memory_peak_mb": None, "memory_growth_mb": None}
    rss = np.asarray([m for _, m in samples])
    # growth: steady flight only (skip start-up, take-off, and the landing tail)
    t = np.asarray([s for s, _ in samples])
    sel = (t > 10.0) & (t < duration + 4.0)
    steady = rss[sel] if sel.sum() >= 4 else rss
    half = len(steady) // 2
    growth = float(np.median(steady[half:]) - np.median(steady[:half])) if half else 0.0
    return {"memory_peak_mb": float(rss.max()), "memory_growth_mb": growth, "memory_flight_s": duration}

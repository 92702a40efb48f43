"""``fxt bench --only fleet`` (issue 15): how many vehicles one core flies at 200 Hz.

Three measurements, one after the other:

1. The emulator's cost per vehicle: N airborne vehicles of one :class:`~sim_vehicle.fleet.FleetServer`
   ticked in process (physics, onboard loops, telemetry packed and sent to a loopback sink), as CPU
   microseconds per vehicle and control period -> emulated vehicles per core at the control rate.
2. A real-time fleet flight, as users run it: one emulator process (``fxt sim --vehicles N``) and
   one app process (``fxt fly --vehicles N --connect ...``), payloads cycling 0, 10, 20, 30 g; the CPU
   of each process (``os.wait4``) over the wall time -> vehicles per core of each side and of both;
   every vehicle's loop period error p95 and altitude rms.
3. Single-vehicle real-time flights of the same scenario for each payload: each fleet vehicle's
   altitude rms over the single-vehicle figure for its payload.

The acceptance figures of issue 15 (loop period error p95 <= 1 ms on every vehicle, altitude rms
within 20 % of the single-vehicle figure) are reported beside, as booleans; a benchmark never
decides a test's outcome. Run it at normal priority on a machine that is otherwise quiet, and say
how loaded it was (the ``load_average`` figure).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time

__all__ = ["bench_fleet", "emulator_cost_us", "FLEET_PAYLOADS_G"]

FLEET_PAYLOADS_G = (0.0, 10.0, 20.0, 30.0)
_SCENARIO = "paper-30g"  # the paper's protocol; --payload-g sets each vehicle's payload


def emulator_cost_us(n: int, periods: int = 1000) -> float:
    """CPU microseconds per vehicle and control period of a fleet of ``n`` airborne vehicles (telemetry to
    a loopback sink), measured with process time."""
    from sim_vehicle.mavlink_server import SimServer
    from sim_vehicle.server_config import SimServerConfig

    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    port = sink.getsockname()[1]
    try:
        servers = []
        for i in range(n):  # every vehicle sends to the one sink: the cost is the sending, not who listens
            srv = SimServer(SimServerConfig(mavlink_url=f"udpout:127.0.0.1:{port}", system_id=i + 1))
            srv.open_links()
            srv.vehicle.place_in_air(0.0, 0.0, 1.0)
            srv.vehicle.armed = True
            servers.append(srv)
        thrust = servers[0].hover_thrust_norm
        t0 = time.process_time()
        for k in range(periods):
            for srv in servers:
                srv.vehicle.set_attitude_target(0.0, 0.0, 0.0, thrust)
                srv.tick()
            if k % 50 == 0:
                try:
                    while True:
                        sink.recv(65536)
                except BlockingIOError:
                    pass
        cpu = time.process_time() - t0
        for srv in servers:
            for link in srv.links:
                link.ep.close()
        return cpu / (n * periods) * 1e6
    finally:
        sink.close()


def _wait_rusage(proc: subprocess.Popen, timeout_s: float) -> float:
    """Wait for ``proc`` (ours) and return its CPU seconds (user + system)."""
    deadline = time.monotonic() + timeout_s
    while True:
        pid, status, ru = os.wait4(proc.pid, os.WNOHANG)
        if pid == proc.pid:
            proc.returncode = os.waitstatus_to_exitcode(status)
            return ru.ru_utime + ru.ru_stime
        if time.monotonic() > deadline:
            proc.kill()
        time.sleep(0.05)


def fleet_flight(n: int, payloads_g: tuple[float, ...], scenario: str = _SCENARIO, noise: float = 1.0,
                 duration_s: float | None = None) -> dict:
    """One real-time fleet flight (emulator process + app process); the per-vehicle figures and the
    CPU of each process."""
    from gcs.flight.fleet import free_udp_port_block

    base = free_udp_port_block(n)
    grams = ",".join(f"{payloads_g[i % len(payloads_g)]:g}" for i in range(n))
    emu_cmd = [sys.executable, "-m", "sim_vehicle", "--vehicles", str(n), "--mavlink", f"udpout:127.0.0.1:{base}",
               "--payload-g", grams, "--noise", f"{noise:g}", "--quiet"]
    app_cmd = [sys.executable, "-m", "gcs", "fly", "--vehicles", str(n), "--connect", f"udpin:127.0.0.1:{base}",
               "--scenario", scenario, "--payload-g", grams, "--json", "--accept-degraded"]
    if duration_s is not None:
        app_cmd += ["--duration", f"{duration_s:g}"]
    # the app listens first (udpin), then the emulator sends to it
    # each in its own session, as two terminals would start them (with autogroup scheduling a session
    # shares its CPU among its processes)
    app = subprocess.Popen(app_cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                           text=True, start_new_session=True)
    time.sleep(1.5)
    emu = subprocess.Popen(emu_cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           start_new_session=True)
    t0 = time.monotonic()
    try:
        out = app.stdout.read() if app.stdout else ""
        app_cpu = _wait_rusage(app, 300.0)
        wall = time.monotonic() - t0
    finally:
        emu.terminate()
        emu_cpu = _wait_rusage(emu, 10.0)
    try:
        summary = json.loads(out)
    except json.JSONDecodeError:
        return {"error": f"fleet flight printed no JSON (exit {app.returncode})"}
    return {"summary": summary, "app_cpu_s": app_cpu, "emulator_cpu_s": emu_cpu, "wall_s": wall}


def single_flight(payload_g: float, scenario: str = _SCENARIO, noise: float = 1.0,
                  duration_s: float | None = None) -> dict:
    cmd = [sys.executable, "-m", "gcs", "fly", "--sim", "--scenario", scenario, "--payload-g", f"{payload_g:g}",
           "--noise", f"{noise:g}", "--json", "--accept-degraded"]
    if duration_s is not None:
        cmd += ["--duration", f"{duration_s:g}"]
    r = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=300,
                       start_new_session=True)
    try:
        return json.loads(r.stdout)
    except json.JSONDecodeError:
        return {"error": f"single flight printed no JSON (exit {r.returncode})"}


def bench_fleet(quick: bool, vehicles: int | None = None) -> dict:
    """``--only fleet``: emulator cost per vehicle, a real-time fleet flight, single-vehicle references."""
    n = vehicles if vehicles is not None else (4 if quick else 10)
    duration = 12.0 if quick else None
    rate_hz = 200.0
    out: dict = {"fleet_vehicles": n, "fleet_scenario": _SCENARIO, "load_average_1m_before": os.getloadavg()[0]}
    us = emulator_cost_us(n, 300 if quick else 1000)
    out["fleet_emulator_us_per_vehicle_period"] = us
    out["fleet_emulator_vehicles_per_core_200hz"] = 1e6 / (us * rate_hz)
    say = lambda text: print(text, file=sys.stderr, flush=True)  # noqa: E731
    say(f"fleet bench: emulator {us:.0f} us per vehicle and period; flying {n} vehicles in real time ...")
    fl = fleet_flight(n, FLEET_PAYLOADS_G, duration_s=duration)
    if "error" in fl:
        out["fleet_error"] = fl["error"]
        return out
    wall = fl["wall_s"]
    out["fleet_wall_s"] = wall
    out["fleet_app_cpu_s"] = fl["app_cpu_s"]
    out["fleet_emulator_cpu_s"] = fl["emulator_cpu_s"]
    out["fleet_app_vehicles_per_core"] = n * wall / fl["app_cpu_s"] if fl["app_cpu_s"] > 0 else None
    out["fleet_flight_emulator_vehicles_per_core"] = n * wall / fl["emulator_cpu_s"] if fl["emulator_cpu_s"] else None
    both = fl["app_cpu_s"] + fl["emulator_cpu_s"]
    out["fleet_vehicles_per_core_both"] = n * wall / both if both > 0 else None
    vs = fl["summary"]["vehicles"]
    singles: dict[float, dict] = {}
    for g in sorted({v.get("payload_g", 0.0) for v in vs}):
        say(f"fleet bench: single-vehicle reference flight with {g:g} g ...")
        singles[g] = single_flight(g, duration_s=duration)
    per = []
    for v in vs:
        single = singles.get(v.get("payload_g", 0.0), {})
        rms = (v.get("altitude") or {}).get("rms_m")
        ref = (single.get("altitude") or {}).get("rms_m")
        per.append({"system_id": v["system_id"], "payload_g": v.get("payload_g"), "outcome": v.get("outcome"),
                    "loop_p95_ms": (v.get("loop") or {}).get("period_p95_ms"),
                    "loop_p99_ms": (v.get("loop") or {}).get("period_p99_ms"),
                    "alt_rms_mm": rms * 1e3 if rms is not None else None,
                    "single_alt_rms_mm": ref * 1e3 if ref is not None else None,
                    "single_loop_p95_ms": (single.get("loop") or {}).get("period_p95_ms"),
                    "alt_rms_ratio": rms / ref if rms is not None and ref else None,
                    # why a vehicle did not grade ok: its failure, else its verdict's reasons
                    "why": v.get("failure") or v.get("error") or "; ".join(v.get("reasons") or ())})
    out["fleet_per_vehicle"] = per
    p95 = [p["loop_p95_ms"] for p in per if p["loop_p95_ms"] is not None]
    ratios = [p["alt_rms_ratio"] for p in per if p["alt_rms_ratio"] is not None]
    out["fleet_loop_p95_ms_max"] = max(p95) if p95 else None
    out["fleet_alt_rms_ratio_max"] = max(ratios) if ratios else None
    out["fleet_alt_rms_ratio_min"] = min(ratios) if ratios else None
    out["fleet_acceptance_loop_p95_le_1ms"] = bool(p95) and len(p95) == n and max(p95) <= 1.0
    out["fleet_acceptance_alt_rms_within_20pct"] = bool(ratios) and len(ratios) == n and \
        all(0.8 <= r <= 1.2 for r in ratios)
    out["fleet_min_separation_m"] = fl["summary"]["fleet"].get("min_separation_m")
    out["load_average_1m_after"] = os.getloadavg()[0]
    return out


def format_fleet_rows(rows: list[dict]) -> str:
    lines = [f"  {'sysid':>5} {'payload':>7} {'outcome':>9} {'p95 ms':>7} {'p99 ms':>7} {'alt rms':>8} "
             f"{'single':>8} {'ratio':>6}"]

    def f(v, fmt):
        return "-" if v is None else fmt.format(v)

    for r in rows:
        lines.append(f"  {r['system_id']:>5} {f(r['payload_g'], '{:.0f} g'):>7} {r['outcome'] or '-':>9} "
                     f"{f(r['loop_p95_ms'], '{:.2f}'):>7} {f(r['loop_p99_ms'], '{:.2f}'):>7} "
                     f"{f(r['alt_rms_mm'], '{:.2f} mm'):>8} {f(r['single_alt_rms_mm'], '{:.2f} mm'):>8} "
                     f"{f(r['alt_rms_ratio'], '{:.2f}'):>6}"
                     + (f"  {r['why']}" if r.get("why") and r.get("outcome") != "ok" else ""))
    return "\n".join(lines)


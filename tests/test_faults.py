"""Fault injection (link/faults.py, `fxt proxy`) and the failsafes it exercises.

Unit tests drive the proxy with raw MavEndpoints; the flights put the proxy between the in-process
emulator (``SimServer``, client side) and the app (``fly_async``, target side), so ``to_vehicle`` faults
hit the setpoints and ``to_app`` faults the telemetry. Timing is asserted in the emulator's simulated
time (``vehicle.t_s``, commander.last_setpoint_t_s, Event.t_s), never in wall time; lockstep where the
fault does not depend on wall-clock latency.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field, replace

import numpy as np
import pytest

from gcs.flight.headless import fly_async
from gcs.flight.options import FlightOptions
from gcs.scenarios import scenario_from_dict
from link.faults import TO_CLIENT, TO_TARGET, FaultProxy, FaultSpec, parse_address
from link.session import VehicleSession
from link.transport import MavEndpoint, mavlink
from sim_vehicle.personality.common import FlightMode
from sim_vehicle.mavlink_server import SimServer, SimServerConfig

# A ground-start hover: quintic climb to 1.0 m over 0-2 s (no separate take-off phase), metrics after 3 s.
HOVER = scenario_from_dict({
    "name": "hover-from-ground", "duration_s": 8.0, "start": "ground", "metrics_from_s": 3.0,
    "references": {"x": 0.0, "y": 0.0, "yaw": 0.0,
                   "h": {"initial": 0.0, "segments": [{"type": "quintic", "t0": 0.0, "t1": 2.0, "to": 1.0}]}},
})


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ------------------------------------------------------------------------------------------------
# FaultSpec
# ------------------------------------------------------------------------------------------------


def test_fault_spec_parse_units_base_and_errors():
    s = FaultSpec.parse("loss=20, latency=50ms, jitter=25, reorder=5%, dup=1, corrupt=0.5, bits=3, nan=2, cut=3+2")
    assert (s.loss_pct, s.latency_ms, s.jitter_ms, s.reorder_pct, s.duplicate_pct) == (20, 50, 25, 5, 1)
    assert (s.corrupt_pct, s.corrupt_bits, s.nan_pct, s.cut_start_s, s.cut_duration_s) == (0.5, 3, 2, 3, 2)
    assert "loss 20 %" in s.describe() and "cut 3..5 s" in s.describe()
    assert FaultSpec.parse("").clean and FaultSpec.parse("").describe() == "clean"
    assert FaultSpec.parse("jitter=5", base=s).loss_pct == 20  # per-direction flags override --both
    for bad, needle in [("loss=120", "percentage"), ("loss=-1", "percentage"), ("latency=abc", "not a number"),
                        ("jitter=nan", "not finite"), ("cut=3", r"START\+DURATION"), ("bogus=1", "key one of"),
                        ("loss", "key=value"), ("bits=0", "1..64"), ("bits=2.5", "integer")]:
        with pytest.raises(ValueError, match=needle):
            FaultSpec.parse(bad)
    with pytest.raises(ValueError):
        FaultSpec(latency_ms=math.inf)
    assert parse_address("udpin:0.0.0.0:14550", listening=True) == ("0.0.0.0", 14550)
    assert parse_address("127.0.0.1:14540", listening=False) == ("127.0.0.1", 14540)
    for bad in ("", "127.0.0.1", "tcp:1.2.3.4:5", "1.2.3.4:99999"):
        with pytest.raises(ValueError):
            parse_address(bad, listening=False)


# ------------------------------------------------------------------------------------------------
# The proxy on raw endpoints
# ------------------------------------------------------------------------------------------------


@contextlib.asynccontextmanager
async def raw_pair(*, to_target: FaultSpec | None = None, to_client: FaultSpec | None = None, seed: int = 0):
    """(proxy, client udpout endpoint -> proxy, target udpin endpoint, received-by-target list)."""
    target = MavEndpoint("udpin:127.0.0.1:0", source_system=2, source_component=1)
    target.open()
    proxy = FaultProxy(("127.0.0.1", 0), ("127.0.0.1", target.local_address[1]),
                       to_target=to_target, to_client=to_client, seed=seed)
    await proxy.start()
    client = MavEndpoint(f"udpout:127.0.0.1:{proxy.listen_address[1]}", source_system=1, source_component=1)
    client.open()
    got: list = []
    target.attach(asyncio.get_running_loop(), got.extend)
    try:
        yield proxy, client, target, got
    finally:
        target.close()
        client.close()
        await proxy.stop()


async def _send_attitudes(ep: MavEndpoint, n: int, burst: int = 25) -> None:
    for i in range(n):
        ep.send(ep.mav.attitude_encode(i, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
        if i % burst == burst - 1:
            await asyncio.sleep(0.002)  # stay far below the socket buffers


async def _settle(proxy: FaultProxy, extra_s: float = 0.05) -> None:
    for _ in range(400):
        if all(s.in_flight == 0 for s in proxy.stats.values()):
            break
        await asyncio.sleep(0.01)
    await asyncio.sleep(extra_s)


async def test_clean_proxy_is_transparent_both_ways_with_one_upstream_per_client():
    async with raw_pair() as (proxy, client, target, got):
        other = MavEndpoint(f"udpout:127.0.0.1:{proxy.listen_address[1]}", source_system=3, source_component=1)
        other.open()
        try:
            await _send_attitudes(client, 100)
            other.send(other.mav.heartbeat_encode(2, 12, 0, 0, 4))
            await _settle(proxy)
            assert len(got) == 101 and target.stats.lost == 0
            assert len(target.peers) == 2 and len(proxy.clients) == 2  # the target sees one peer per client
            target.send(target.mav.heartbeat_encode(6, 8, 0, 0, 4))  # udpin replies to both peers...
            await asyncio.sleep(0.05)
            assert [m.get_type() for m in client.receive()] == ["HEARTBEAT"]  # ...each via its own socket
            assert [m.get_type() for m in other.receive()] == ["HEARTBEAT"]
        finally:
            other.close()
    st = proxy.stats
    assert st[TO_TARGET].received == st[TO_TARGET].forwarded == 101
    assert st[TO_CLIENT].forwarded == 2 and st[TO_TARGET].lost == st[TO_TARGET].cut == 0


async def _loss_run(seed: int, spec: FaultSpec, n: int = 2000):
    async with raw_pair(to_target=spec, seed=seed) as (proxy, client, target, got):
        await _send_attitudes(client, n)
        await _settle(proxy)
        return proxy.stats[TO_TARGET], target.stats, [m.time_boot_ms for m in got]


async def test_loss_is_seeded_and_the_receiver_reports_it_within_2_percent():
    spec = FaultSpec(loss_pct=20.0)
    a, rx, kept = await _loss_run(7, spec)
    b, _, kept2 = await _loss_run(7, spec)
    c, _, kept3 = await _loss_run(8, spec)
    assert a.lost == b.lost and kept == kept2  # same seed, same datagrams: the same ones dropped
    assert kept3 != kept
    assert 17.0 <= 100.0 * a.lost / a.received <= 23.0
    injected = 100.0 * a.lost / a.received
    # Sequence-gap accounting finds the dropped ones, except leading/trailing ones no gap reveals.
    assert a.lost - 4 <= rx.lost <= a.lost
    assert abs(rx.loss_pct() - injected) <= 2.0


@pytest.mark.realtime
async def test_jitter_reordering_and_duplicates_never_inflate_reported_loss():
    # 20 % loss + 5 +- 4 ms jitter at ~12 kmsg/s reorders heavily; 10 % duplicates on top.
    spec = FaultSpec(loss_pct=20.0, latency_ms=5.0, jitter_ms=4.0, duplicate_pct=10.0, reorder_pct=5.0, reorder_ms=3.0)
    st, rx, kept = await _loss_run(3, spec)
    assert st.duplicated > 100 and st.reordered > 50
    assert kept != sorted(kept)  # really out of order
    true_loss = 100.0 * st.lost / st.received
    assert rx.reordered > 100 and rx.duplicates >= st.duplicated
    assert rx.lost <= st.lost + 2  # a few of the first, late frames can only be called duplicates
    assert abs(rx.loss_pct() - true_loss) <= 2.0


@pytest.mark.realtime
async def test_latency_never_delivers_early():
    async with raw_pair(to_target=FaultSpec(latency_ms=40.0, jitter_ms=10.0)) as (proxy, client, target, got):
        loop = asyncio.get_running_loop()
        arrivals: list[float] = []
        target.attach(loop, lambda msgs: arrivals.extend(loop.time() for _ in msgs))
        t_sent = loop.time()
        client.send(client.mav.heartbeat_encode(2, 12, 0, 0, 4))
        await _settle(proxy)
        assert len(arrivals) == 1 and arrivals[0] - t_sent >= 0.030 - 1e-3  # >= latency - jitter


async def test_corruption_is_counted_as_bad_frames_and_never_delivered_damaged():
    async with raw_pair(to_target=FaultSpec(corrupt_pct=30.0, corrupt_bits=3), seed=5) as (proxy, client, target, got):
        await _send_attitudes(client, 1000)
        await _settle(proxy)
        st = proxy.stats[TO_TARGET]
        assert st.corrupted > 200
        # Every corrupted datagram is rejected (the CRC covers all but the start marker; a CRC-16 collision,
        # ~2^-16 per frame, is the only way through), the others all arrive.
        assert abs(len(got) - (1000 - st.corrupted)) <= 1
        assert target.stats.bad_frames > 0.5 * st.corrupted
        for m in got:  # what was delivered is exactly what was sent
            assert (m.roll, m.yaw) == pytest.approx((0.1, 0.3)) and 0 <= m.time_boot_ms < 1000


async def test_nan_poisoning_keeps_a_valid_crc_and_the_session_discards_the_samples():
    """NaN/Inf written into real telemetry with the CRC fixed (only signing can tell it from a good frame):
    the session discards and counts the sample, keeps the last valid state, and never hands NaN on."""
    port = free_udp_port()
    session = VehicleSession(f"udpin:127.0.0.1:{port}", heartbeat_hz=0.0)
    await session.start()
    proxy = FaultProxy(("127.0.0.1", 0), ("127.0.0.1", port), to_target=FaultSpec(nan_pct=50.0), seed=2)
    await proxy.start()
    veh = MavEndpoint(f"udpout:127.0.0.1:{proxy.listen_address[1]}", source_system=1, source_component=1)
    veh.open()
    try:
        veh.send(veh.mav.heartbeat_encode(2, 12, 1, 0, 4))
        await session.wait_vehicle(2.0)
        for k in range(200):
            ms = 5 * k
            veh.send(veh.mav.attitude_encode(ms, 0.01, -0.02, 0.5, 0.0, 0.0, 0.0))
            veh.send(veh.mav.local_position_ned_encode(ms, 0.1, 0.2, -1.0, 0.0, 0.0, 0.0))
            if k % 20 == 19:
                await asyncio.sleep(0.002)
        await _settle(proxy)
        poisoned = proxy.stats[TO_TARGET].poisoned
        assert poisoned > 100 and session.stats.bad_frames == 0  # valid CRCs: the transport cannot tell
        st = session.state
        assert 0 < st.invalid_samples <= poisoned and "invalid" in st.last_flag_text
        assert 0 < session.sample_count <= 200 - st.invalid_samples
        s = session.latest_sample
        vals = (s.x, s.y, s.z, s.vx, s.vy, s.vz, s.roll, s.pitch, s.yaw, s.p, s.q, s.r)
        assert all(math.isfinite(v) for v in vals)
        assert (s.z, s.yaw) == pytest.approx((-1.0, 0.5))
    finally:
        veh.close()
        await proxy.stop()
        await session.close()


@pytest.mark.realtime
async def test_cut_drops_one_direction_only_then_traffic_resumes():
    async with raw_pair() as (proxy, client, target, got):
        client.send(client.mav.heartbeat_encode(2, 12, 0, 0, 4))
        await _settle(proxy)
        proxy.cut(0.3, TO_CLIENT)  # replies cut, requests still pass
        assert proxy.is_cut(TO_CLIENT) and not proxy.is_cut(TO_TARGET)
        await _send_attitudes(client, 20)
        for _ in range(20):
            target.send(target.mav.heartbeat_encode(6, 8, 0, 0, 4))
        await _settle(proxy)
        assert len(got) == 21 and client.receive() == []
        assert proxy.stats[TO_CLIENT].cut == 20
        while proxy.is_cut(TO_CLIENT):
            await asyncio.sleep(0.02)
        target.send(target.mav.heartbeat_encode(6, 8, 0, 0, 4))
        await _settle(proxy)
        assert [m.get_type() for m in client.receive()] == ["HEARTBEAT"]


@pytest.mark.realtime
async def test_scheduled_cut_window_from_the_spec():
    async with raw_pair(to_target=FaultSpec(cut_start_s=0.0, cut_duration_s=0.25)) as (proxy, client, target, got):
        await _send_attitudes(client, 10)
        await _settle(proxy)
        assert got == [] and proxy.stats[TO_TARGET].cut == 10
        while proxy.elapsed_s < 0.3:
            await asyncio.sleep(0.02)
        await _send_attitudes(client, 10)
        await _settle(proxy)
        assert len(got) == 10


@pytest.mark.realtime
def test_fxt_proxy_cli_forwards_counts_and_rejects_bad_usage(tmp_path):
    bad = subprocess.run([sys.executable, "-m", "gcs", "proxy", "--listen", "127.0.0.1:0", "--target", "127.0.0.1:9",
                          "--to-client", "loss=150"], capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "--to-client" in bad.stderr and "percentage" in bad.stderr
    bad = subprocess.run([sys.executable, "-m", "gcs", "proxy", "--listen", "127.0.0.1:0", "--target", "nowhere"],
                         capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "--target" in bad.stderr

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.2)
    listen = free_udp_port()
    proc = subprocess.Popen([sys.executable, "-m", "gcs", "proxy", "--listen", f"127.0.0.1:{listen}", "--target",
                             f"127.0.0.1:{rx.getsockname()[1]}", "--to-target", "dup=100", "--duration", "3",
                             "--json", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        n_rx = 0
        deadline = time.monotonic() + 15.0
        while n_rx == 0 and time.monotonic() < deadline:  # until the proxy has bound its port
            tx.sendto(b"\xfd hello", ("127.0.0.1", listen))
            with contextlib.suppress(socket.timeout):
                while True:
                    rx.recv(100)
                    n_rx += 1
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        rx.close()
        tx.close()
    assert proc.returncode == 0, err
    stats = json.loads(out)
    assert n_rx >= 2 and stats["to_target"]["duplicated"] >= 1
    assert stats["to_target"]["forwarded"] == 2 * (stats["to_target"]["received"] - stats["to_target"]["cut"])


# ------------------------------------------------------------------------------------------------
# Flights through the proxy: emulator (client) <-> proxy <-> app (target)
# ------------------------------------------------------------------------------------------------


@dataclass
class Rig:
    proxy: FaultProxy
    server: SimServer
    url: str
    events: list = field(default_factory=list)  # (sim t_s, text, last_setpoint_t_s)

    def event_t(self, prefix: str) -> list[float]:
        return [t for t, text, _ in self.events if text.startswith(prefix)]


@contextlib.asynccontextmanager
async def flight_rig(*, lockstep: bool, to_vehicle: FaultSpec | None = None, to_app: FaultSpec | None = None,
                     seed: int = 0, **server_kw):
    gport = free_udp_port()
    proxy = FaultProxy(("127.0.0.1", 0), ("127.0.0.1", gport), to_target=to_app, to_client=to_vehicle, seed=seed)
    await proxy.start()
    server = SimServer(SimServerConfig(mavlink_url=f"udpout:127.0.0.1:{proxy.listen_address[1]}",
                                       lockstep=lockstep, land_speed_m_s=1.0, **server_kw))
    rig = Rig(proxy, server, f"udpin:127.0.0.1:{gport}")
    server.on_event = lambda e: rig.events.append((e.t_s, e.text, server.commander.last_setpoint_t_s))
    await server.start()
    try:
        yield rig
    finally:
        await server.stop()
        await proxy.stop()


async def _when(predicate, timeout_s: float = 30.0, poll_s: float = 0.005) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached")
        await asyncio.sleep(poll_s)


def _offboard_since(rig: Rig, t_fly: float) -> bool:
    c = rig.server.commander
    return c.mode is FlightMode.OFFBOARD and rig.server.vehicle.t_s >= rig.event_t("Mode changed to OFFBOARD")[0] + t_fly \
        if rig.event_t("Mode changed to OFFBOARD") else False


@pytest.fixture(scope="module")
def lossy_hover():
    """20 % loss and 50 +- 25 ms jitter on every setpoint, real time (latency is wall-clock by nature)."""

    async def run():
        async with flight_rig(lockstep=False, to_vehicle=FaultSpec(loss_pct=20.0, latency_ms=50.0, jitter_ms=25.0),
                              seed=11) as rig:
            # 20 % loss and 50 +- 25 ms on every setpoint: the flight completes, its verdict is honest
            # ("degraded": ~4 cm rms is not a good hover), and that is not this test's subject
            out = await fly_async(HOVER, FlightOptions(connect_url=rig.url, verbose=False, accept_degraded=True))
            vlink = rig.server.links[0].ep.stats.snapshot()
            return out, rig.proxy.snapshot(), vlink, list(rig.events)

    return asyncio.run(run())


@pytest.mark.realtime
@pytest.mark.timeout(90)
def test_20pct_loss_and_jitter_on_setpoints_hover_without_failsafe(lossy_hover):
    out, proxy, vlink, events = lossy_hover
    texts = [e[1] for e in events]
    assert out.exit_code == 0, out.reason
    assert out.result.outcome == "ok"
    assert not any(t.startswith("Failsafe") for t in texts), texts  # offboard never lost
    assert texts.count("Mode changed to OFFBOARD") == 1
    st = proxy["to_client"]
    injected = 100.0 * st["lost"] / st["received"]
    assert 17.0 <= injected <= 23.0 and st["delayed"] > 1000
    # The vehicle's own loss accounting (seq gaps, robust to the jitter's reordering) within +-2 %.
    assert vlink["reordered"] > 100
    assert abs(vlink["loss_pct"] - injected) <= 2.0
    alt = out.result.summary()["altitude"]
    assert alt["rms_m"] < 0.10 and alt["max_abs_m"] < 0.25  # bounded: no divergence, no crash


@pytest.mark.realtime
@pytest.mark.timeout(90)
def test_20pct_loss_and_jitter_on_setpoints_hover_altitude_rms_below_7cm(lossy_hover):
    """Met because the vehicle drops a reordered setpoint older than one it applied (the app stamps
    each with the time_boot_ms of the sample it answers): the jitter no longer replays stale commands
    (~10.6 cm rms when it did). With it: 4-5.7 cm in real time on the 2-core VMs (2026-12-21; 5 cm
    failed 2 of 3 full-suite runs that day), so the limit sits between the two."""
    out, proxy, vlink, _ = lossy_hover
    rms = out.result.summary()["altitude"]["rms_m"]
    assert rms < 0.07, rms


@pytest.mark.realtime
@pytest.mark.timeout(60)
async def test_setpoint_cut_2s_failsafe_lands_disarms_and_the_app_flags_it():
    async with flight_rig(lockstep=True) as rig:
        async def cutter():
            await _when(lambda: _offboard_since(rig, 3.0))
            rig.proxy.cut(2.0, TO_CLIENT)

        task = asyncio.create_task(cutter())
        out = await fly_async(HOVER, FlightOptions(connect_url=rig.url, lockstep=True, verbose=False))
        await task
        await _when(lambda: not rig.server.commander.armed, 20.0)
        fs = [(t, last) for t, text, last in rig.events if text.startswith("Failsafe: offboard lost")]
        assert len(fs) == 1
        t_fs, last_sp = fs[0]
        assert 0.9 <= t_fs - last_sp <= 1.1  # COM_OF_LOSS_T = 1.0 s, in simulated time
        assert rig.server.commander.mode is not FlightMode.OFFBOARD
        # The vehicle never went back to OFFBOARD after the failsafe (nobody resumed blindly)...
        assert [t for t in rig.event_t("Mode changed to OFFBOARD") if t > t_fs] == []
        assert rig.event_t("Landing detected") and rig.event_t("Auto-disarmed")
        assert not rig.server.vehicle.crashed
        # ...and the app flagged the flight as failed because of it.
        assert out.exit_code == 1 and "OFFBOARD" in out.reason, out.reason
        assert out.result.outcome == "failed"


@pytest.mark.realtime
@pytest.mark.timeout(60)
async def test_app_stops_streaming_once_the_vehicle_reports_it_left_offboard():
    """After the failsafe the app must not fly on into a mode that ignores it: its control setpoints stop once
    a HEARTBEAT shows the new mode (counted as the vehicle received them after that heartbeat went out).
    Level zero-thrust ones may follow in lockstep: they only keep the emulator's clock at lockstep speed."""
    async with flight_rig(lockstep=True) as rig:
        server = rig.server
        seen = {"n": 0}
        send_heartbeat = server._send_heartbeat
        accept = server._accept_setpoint

        def heartbeat_spy() -> None:
            send_heartbeat()
            if "hb" not in seen and rig.event_t("Failsafe"):
                seen["hb"] = server.vehicle.t_s  # the first heartbeat that says LAND

        def setpoint_spy() -> None:
            accept()
            sp = server._sp
            if "hb" in seen and (sp.thrust > 0.0 or abs(sp.a) > 1e-6 or abs(sp.b) > 1e-6):
                seen["n"] += 1  # a control setpoint, not an idle one

        server._send_heartbeat = heartbeat_spy
        server._accept_setpoint = setpoint_spy

        async def cutter():
            await _when(lambda: _offboard_since(rig, 2.0))
            rig.proxy.cut(1.5, TO_CLIENT)

        task = asyncio.create_task(cutter())
        out = await fly_async(HOVER, FlightOptions(connect_url=rig.url, lockstep=True, verbose=False))
        await task
        assert out.exit_code == 1 and "OFFBOARD" in out.reason, out.reason
        # Without the check the app would fly the remaining ~5 s of scenario (~1000 setpoints).
        assert "hb" in seen and seen["n"] <= 300


@pytest.mark.realtime
@pytest.mark.timeout(60)
async def test_app_stops_sending_and_reports_when_the_telemetry_link_is_cut():
    async with flight_rig(lockstep=True) as rig:
        sent_at_cut = {}

        async def cutter():
            await _when(lambda: _offboard_since(rig, 3.0))
            rig.proxy.cut(4.0, TO_TARGET)
            sent_at_cut["n"] = rig.server.counters["setpoints"]

        task = asyncio.create_task(cutter())
        out = await fly_async(HOVER, FlightOptions(connect_url=rig.url, lockstep=True, verbose=False))
        await task
        assert out.exit_code == 1 and ("telemetry" in out.reason or "state sample" in out.reason
                                       or "link lost" in out.reason), out.reason
        # Setpoints stop with the telemetry (no blind streaming), so the vehicle's failsafe lands it.
        await _when(lambda: not rig.server.commander.armed, 20.0)
        assert rig.server.counters["setpoints"] - sent_at_cut["n"] <= 2
        assert len(rig.event_t("Failsafe: offboard lost")) == 1 and rig.event_t("Auto-disarmed")
        n = rig.server.counters["setpoints"]
        while rig.proxy.is_cut(TO_TARGET):  # the link comes back: the app, which gave up, sends nothing
            await asyncio.sleep(0.05)
        await asyncio.sleep(0.3)
        assert rig.server.counters["setpoints"] == n


@pytest.mark.realtime
@pytest.mark.timeout(60)
@pytest.mark.parametrize("crash_at", [
    800,  # 4 s into the flight
    pytest.param(200, id="before-the-metrics-window"),  # 1 s: the result must still be computed and reported
])
async def test_setpoint_producer_crash_stops_sending_within_one_period(monkeypatch, crash_at):
    from controllers.cascade import Cascade

    real_step = Cascade.step
    calls = {"n": 0, "sent_before": None}
    rig_box = {}

    def step(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == crash_at:  # the controller raises inside the setpoint producer
            calls["sent_before"] = rig_box["rig"].server.counters["setpoints"]
            raise RuntimeError("controller bug")
        return real_step(self, *args, **kwargs)

    monkeypatch.setattr(Cascade, "step", step)
    async with flight_rig(lockstep=True) as rig:
        rig_box["rig"] = rig
        out = await fly_async(HOVER, FlightOptions(connect_url=rig.url, lockstep=True, verbose=False))
        assert out.exit_code == 1 and "controller bug" in out.reason, out.reason
        assert rig.server.counters["setpoints"] == calls["sent_before"]  # not one setpoint after the crash
        # The app then commands LAND (or, had that failed, the vehicle's failsafe would): down and disarmed.
        await _when(lambda: not rig.server.commander.armed, 20.0)
        assert rig.event_t("Mode changed to LAND") or rig.event_t("Failsafe")
        assert rig.event_t("Auto-disarmed") and not rig.server.vehicle.crashed


@pytest.mark.realtime
@pytest.mark.timeout(90)
async def test_invalid_telemetry_discarded_output_finite_then_persistent_invalid_triggers_failsafe():
    """5 % of telemetry frames poisoned with NaN/Inf (valid CRC): samples discarded and flagged, commands finite
    and within limits, the flight unaffected. Then 100 %: the app stops sending within 1 s and the vehicle's
    offboard-loss failsafe follows (real time: the app judges staleness on its clock)."""
    async with flight_rig(lockstep=False, to_app=FaultSpec(nan_pct=5.0), seed=4) as rig:
        mark = {}

        async def poison_all():
            await _when(lambda: _offboard_since(rig, 5.0), 60.0)
            mark["t"] = rig.server.vehicle.t_s
            rig.proxy.to_target = FaultSpec(nan_pct=100.0)

        task = asyncio.create_task(poison_all())
        out = await fly_async(HOVER, FlightOptions(connect_url=rig.url, verbose=False))
        await task
        link = out.result.extra["link"]
        assert link["invalid_samples"] > 20 and link["refused_setpoints"] == 0
        assert out.exit_code == 1 and "telemetry" in out.reason, out.reason
        cols = out.result.columns
        thrust = cols["thrust_norm"]
        assert np.all(np.isfinite(thrust)) and thrust.min() >= 0.0 and thrust.max() <= 1.0
        for name in ("roll_sp_rad", "pitch_sp_rad", "yaw_rate_sp_rad_s"):
            assert np.all(np.isfinite(cols[name])), name
        partial = (cols["t_s"] >= 3.0) & (cols["t_s"] < 4.5)
        assert np.max(np.abs(cols["e_h_m"][partial])) < 0.05  # 5 % invalid samples: no visible effect
        await _when(lambda: not rig.server.commander.armed, 30.0)
        # Down it goes: the app's LAND after the failure, or else the vehicle's own offboard-loss failsafe;
        # either way within COM_OF_LOSS_T of the last setpoint, which came within 1 s of the bad telemetry.
        t_land, text, last_sp = next(e for e in rig.events if e[0] > mark["t"] and (
            e[1].startswith("Failsafe") or e[1] == "Mode changed to LAND"))
        assert last_sp - mark["t"] <= 1.0, text
        assert t_land - last_sp <= 1.1, text
        assert len(rig.event_t("Failsafe")) <= 1 and rig.event_t("Auto-disarmed")
        assert not rig.server.vehicle.crashed


async def test_session_offboard_lost_event_tells_a_failsafe_from_our_own_mode_change():
    port = free_udp_port()
    session = VehicleSession(f"udpin:127.0.0.1:{port}", heartbeat_hz=0.0)
    await session.start()
    veh = MavEndpoint(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    veh.open()
    offboard, land = 6 << 16, (4 << 16) | (6 << 24)

    async def heartbeat(custom_mode: int) -> None:
        veh.send(veh.mav.heartbeat_encode(2, 12, 1 | 128, custom_mode, 4))
        await asyncio.sleep(0.05)

    try:
        await heartbeat(offboard)
        await session.wait_vehicle(2.0)
        assert not session.offboard_lost.is_set()
        await heartbeat(land)  # the vehicle's own failsafe
        assert session.offboard_lost.is_set() and "left OFFBOARD (now LAND)" in session.state.last_flag_text
        await heartbeat(offboard)
        assert not session.offboard_lost.is_set()
        session.state.last_flag_text = ""

        async def ack_land() -> None:  # a vehicle accepting our DO_SET_MODE
            for _ in range(100):
                for m in veh.receive():
                    if m.get_type() == "COMMAND_LONG":
                        veh.send(veh.mav.command_ack_encode(m.command, 0, 0, 0, 246, 191))
                        return
                await asyncio.sleep(0.01)

        task = asyncio.create_task(ack_land())
        assert (await session.land()).accepted
        await task
        await heartbeat(land)  # what we asked for: the event is set, but it is no anomaly
        assert session.offboard_lost.is_set() and session.state.last_flag_text == ""
    finally:
        veh.close()
        await session.close()

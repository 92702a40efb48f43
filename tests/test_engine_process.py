"""ProcessFlightEngine: a real FlightEngine in a spawned child process behind the same API, flying
the bundled emulator in lockstep (in the child's process, or as the child's subprocess)."""

import math
import operator
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from pymavlink import mavutil

from gcs.flight.options import FlightOptions
from gcs.flight.phases import ActionResult
from gcs.engine.process import EngineProcessDied, ProcessFlightEngine

pytestmark = pytest.mark.timeout(120)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def gone(pid: int) -> bool:
    """The process has exited (a zombie nobody reaped counts as exited)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except OSError:
        return True


def wait_gone(pid: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if gone(pid):
            return True
        time.sleep(0.05)
    return gone(pid)


def same(a: list, b: list) -> bool:
    return len(a) == len(b) and all(x == y or (x != x and y != y) for x, y in zip(a, b))


def hover(eng) -> None:
    if eng.snapshot().phase != "hover":
        assert eng.wait_until(lambda s: not s.airborne, 30)
        res = eng.takeoff().result(20)
        assert res.ok, res.message
    assert eng.wait_until(lambda s: s.phase == "hover", 30), eng.snapshot().phase
    t = eng.snapshot().t_s
    assert eng.wait_until(lambda s: s.t_s > t + 1.0, 20)


@pytest.fixture(scope="module")
def engine():
    eng = ProcessFlightEngine(FlightOptions(sim_in_process=True, lockstep=True, verbose=False)).start()
    assert eng.wait_until(lambda s: s.status == "connected", 20), eng.snapshot().detail
    yield eng
    eng.close()


def test_the_parent_mirrors_the_childs_snapshot_history_and_events(engine):
    assert engine.pid != os.getpid()
    hover(engine)
    events = engine.drain_events()
    # Lockstep runs flat out, paced by the vehicle: no real-time priority for it.
    assert "lockstep" in priority_event(events)
    if sys.platform.startswith("linux"):
        assert all(policy(int(t)) == os.SCHED_OTHER for t in os.listdir(f"/proc/{engine.pid}/task"))
    s = engine.snapshot()
    assert s.status == "connected" and s.phase == "hover" and s.controlling and s.armed
    assert abs(s.h_m - 1.0) < 0.02 and s.h_ref_m == 1.0
    assert math.isfinite(s.thrust_n) and s.controller == "fxt"
    seq = s.seq
    assert engine.wait_until(lambda s: s.seq > seq, 5)  # published continuously
    # The parent's history (built from deltas) is the child's own, point for point.
    child = engine.call(operator.attrgetter("board.hist")).result(5)
    t_last = child["t_s"][-1]
    assert engine.wait_until(lambda s: engine.history()["t_s"][-1] >= t_last, 5)
    mine = engine.history()
    n = len(child["t_s"])
    assert n > 10
    for key, vals in child.items():
        assert same(mine[key][:n], list(vals)), key
    assert all(b > a for a, b in zip(mine["t_s"], mine["t_s"][1:]))
    texts = [e.text for e in events]
    assert any("Mode changed to OFFBOARD" in t for t in texts), texts


def test_commands_return_futures_and_bad_payloads_never_reach_the_child(engine):
    sent = engine.commands_sent
    for bad, needle in (("abc", "not a number"), ("nan", "NaN"), ("-5", "negative"), ("75", "limit of 60 g"),
                        ("", "enter a payload"), (True, "number of grams")):
        fut = engine.set_payload(bad)
        assert fut.done()  # validated in the parent: nothing queued
        res = fut.result()
        assert isinstance(res, ActionResult) and not res.ok and needle in res.message, (bad, res)
    assert engine.commands_sent == sent
    payload_kg = operator.attrgetter("link.server.vehicle.payload_kg")
    assert engine.call_engine(payload_kg).result(5) == 0.0
    res = engine.set_payload("20 g").result(15)
    assert res.ok, res.message
    assert engine.wait_until(lambda s: s.payload_confirmed_g == 20.0, 5)  # the vehicle's echo
    assert engine.call_engine(payload_kg).result(5) == pytest.approx(0.020)  # the emulator's mass
    assert engine.set_payload(0).result(15).ok
    assert engine.call_engine(payload_kg).result(5) == 0.0
    # Refusals come back as results; unpicklable functions and unknown attributes as errors.
    assert not engine.start_scenario("no-such-scenario").result(10).ok
    with pytest.raises(TypeError, match="pickle"):
        engine.call(lambda core: core.phase).result(5)
    assert engine.call(operator.attrgetter("phase.value")).result(5) == engine.snapshot().phase
    with pytest.raises(AttributeError, match="child process"):
        engine.link


@pytest.mark.realtime  # wall-clock timing
def test_sigint_does_not_kill_the_child_and_close_lands_first(engine):
    hover(engine)
    os.kill(engine.pid, signal.SIGINT)  # as Ctrl-C in the terminal would
    time.sleep(0.3)
    seq = engine.snapshot().seq
    assert engine.wait_until(lambda s: s.seq > seq + 20, 10)
    assert engine.exitcode is None and engine.snapshot().phase == "hover"
    engine.close()  # airborne: lands, then stops
    s = engine.snapshot()
    assert not s.airborne and not s.armed and s.landed_state == "ON_GROUND" and s.h_m < 0.05
    assert s.status == "closed" and engine.closed and engine.error is None
    assert engine.exitcode == 0
    assert not engine.arm().result(1).ok  # closed: refused at once


def test_child_death_is_reported_and_close_stops_the_emulator_it_left(tmp_path):
    log = tmp_path / "engine.log"  # kept after a death, for the post-mortem
    eng = ProcessFlightEngine(FlightOptions(sim=True, lockstep=True, verbose=False), child_log_path=str(log)).start()
    try:
        assert eng.wait_until(lambda s: s.status == "connected", 20), eng.snapshot().detail
        hover(eng)
        sim_pid = eng.sim_pid
        assert sim_pid is not None and not gone(sim_pid)
        # A process group of its own (the emulator with it): the terminal's Ctrl-C reaches neither.
        assert os.getpgid(eng.pid) == eng.pid != os.getpgid(0) and os.getpgid(sim_pid) == eng.pid
        slow = eng.call(operator.attrgetter("phase"))  # may or may not be answered before the kill
        os.kill(eng.pid, signal.SIGKILL)
        assert eng.wait_until(lambda s: s.status == "error", 10)
        s = eng.snapshot()
        assert not s.connected and not s.controlling and "died" in s.detail
        assert eng.closed and "died" in eng.error and str(log) in eng.error
        assert any(e.level == "error" and "died" in e.text for e in eng.drain_events())
        assert slow.done()
        res = eng.land().result(1)
        assert not res.ok and "not running" in res.message
        with pytest.raises(EngineProcessDied):
            eng.call(operator.attrgetter("phase")).result(1)
        assert not gone(sim_pid)  # orphaned: nobody stopped it yet
    finally:
        eng.close(timeout_s=5)
    assert wait_gone(sim_pid, 5)


def test_the_child_lands_and_exits_when_the_parent_dies_without_closing(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(textwrap.dedent(f"""
        import os, sys
        from gcs.flight.options import FlightOptions
        from gcs.engine.process import ProcessFlightEngine

        if __name__ == "__main__":
            eng = ProcessFlightEngine(FlightOptions(sim_in_process=True, lockstep=True, verbose=False,
                                                    log_dir={str(tmp_path)!r}),
                                      child_log_path={str(tmp_path / "engine.log")!r}).start()
            assert eng.wait_until(lambda s: s.status == "connected", 20)
            assert eng.takeoff().result(20).ok
            assert eng.wait_until(lambda s: s.phase == "hover", 30)
            print(eng.pid, flush=True)
            os._exit(0)  # no close, no atexit: the child sees its pipe close
    """))
    out = subprocess.run([sys.executable, str(script)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    child = int(out.stdout.split()[-1])
    assert wait_gone(child, 60)
    # The vehicle's own telemetry, as recorded by the child: on the ground and disarmed at the end.
    mlog = mavutil.mavlink_connection(str(tmp_path / "flight.tlog"))
    landed = armed = None
    while (m := mlog.recv_match(type=["EXTENDED_SYS_STATE", "HEARTBEAT"])) is not None:
        if m.get_srcSystem() != 1:
            continue
        if m.get_type() == "EXTENDED_SYS_STATE":
            landed = m.landed_state
        else:
            armed = bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert landed == mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND
    assert armed is False


RESET_ON_FORK = getattr(os, "SCHED_RESET_ON_FORK", 0)


def policy(tid: int) -> int:
    return os.sched_getscheduler(tid) & ~RESET_ON_FORK


def priority_event(events) -> str:
    texts = [e.text for e in events if "CPU priority" in e.text]
    assert len(texts) == 1, texts
    return texts[0].split("CPU priority ", 1)[1]


@pytest.mark.realtime  # wall-clock timing
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread scheduling is Linux's")
def test_a_real_time_child_takes_the_cpu_priority_and_its_emulator_does_not():
    eng = ProcessFlightEngine(FlightOptions(sim=True, lockstep=False, verbose=False)).start()
    try:
        assert eng.wait_until(lambda s: s.status == "connected", 20), eng.snapshot().detail
        assert eng.sim_pid is not None
        got = priority_event(eng.drain_events())
        tids = [int(t) for t in os.listdir(f"/proc/{eng.pid}/task")]
        if got.startswith("SCHED_FIFO"):  # permitted (root, or an rtprio limit): control + I/O threads
            assert sum(policy(t) == os.SCHED_FIFO for t in tids) >= 2, got
        elif got.startswith("nice"):
            assert sum(os.getpriority(os.PRIO_PROCESS, t) < 0 for t in tids) >= 2, got
        else:
            assert got.startswith("normal:") and all(policy(t) == os.SCHED_OTHER for t in tids), got
        # Nothing the child started inherited it.
        assert policy(eng.sim_pid) == os.SCHED_OTHER and os.getpriority(os.PRIO_PROCESS, eng.sim_pid) == 0
    finally:
        eng.close()


def test_bad_options_fail_at_construction():
    with pytest.raises(ValueError, match="publish_hz"):
        ProcessFlightEngine(FlightOptions(), publish_hz=0.0)
    with pytest.raises(ValueError, match="priority"):
        ProcessFlightEngine(FlightOptions(), priority="high")
    eng = ProcessFlightEngine(FlightOptions(sim_in_process=True))
    assert eng.snapshot().status == "starting" and eng.snapshot().sim
    assert not eng.takeoff().result(1).ok  # not started: refused at once
    eng.close()  # never started: nothing to do

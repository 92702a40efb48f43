"""The flight engine without the UI: a FlightEngine (its own thread and loop) flying the bundled
emulator in process, in lockstep (fast, deterministic vehicle time)."""

import csv
import math
import os
import time

import pytest
from pymavlink import mavutil

from gcs.engine.thread import ThreadFlightEngine as FlightEngine
from gcs.flight.options import FlightOptions
from gcs.flight.payload import parse_payload_g

PARAM_SET_ID = 23


def _msg_id(frame: bytes) -> int:
    if frame[:1] == b"\xfd":
        return frame[7] | (frame[8] << 8) | (frame[9] << 16)
    return frame[5] if frame[:1] == b"\xfe" else -1


class ParamSetCounter:
    """Counts PARAM_SET frames as the emulator receives them (the vehicle's side of the link)."""

    def __init__(self, server) -> None:
        self.count = 0
        for link in server.links:
            link.ep.tap = self.tap

    def tap(self, is_tx: bool, frame: bytes) -> None:
        if not is_tx and _msg_id(frame) == PARAM_SET_ID:
            self.count += 1


@pytest.fixture(scope="module")
def engine(tmp_path_factory):
    opts = FlightOptions(sim_in_process=True, lockstep=True, verbose=False,
                         log_dir=str(tmp_path_factory.mktemp("rec")))
    eng = FlightEngine(opts).start()
    assert eng.wait_until(lambda s: s.status == "connected", 15), eng.snapshot().detail
    yield eng
    eng.close()


def hovering(eng) -> None:
    """Bring the vehicle to a settled hover under the controller (from wherever it is)."""
    s = eng.snapshot()
    if s.phase in ("scenario", "transition"):
        assert eng.stop_scenario().result(5).ok
    if eng.snapshot().phase not in ("hover", "takeoff"):
        assert eng.wait_until(lambda s: not s.airborne, 30)
        res = eng.takeoff().result(20)
        assert res.ok, res.message
    assert eng.wait_until(lambda s: s.phase == "hover", 30)
    t = eng.snapshot().t_s
    assert eng.wait_until(lambda s: s.t_s > t + 1.0, 20)  # settle 1 s of vehicle time


@pytest.mark.parametrize("text, needle", [
    ("", "enter a payload"), ("abc", "not a number"), ("nan", "NaN"), ("inf", "finite"),
    ("-5", "negative"), ("61", "above the vehicle's limit of 60 g"), (True, "number"), (None, "number"),
])
def test_parse_payload_rejects_bad_input_with_a_clear_message(text, needle):
    with pytest.raises(ValueError, match=needle):
        parse_payload_g(text, 60.0)


@pytest.mark.parametrize("text, grams", [("20", 20.0), (" 12.5 g", 12.5), ("0", 0.0), (60, 60.0), ("6e1", 60.0)])
def test_parse_payload_accepts_grams(text, grams):
    assert parse_payload_g(text, 60.0) == grams


def test_takeoff_climbs_to_one_metre_and_holds_under_the_controller(engine):
    hovering(engine)
    s = engine.snapshot()
    assert s.armed and s.mode == "OFFBOARD" and s.controlling and s.airborne
    assert s.h_ref_m == 1.0 and abs(s.h_m - 1.0) < 0.02
    assert 0.5 < s.thrust_norm < 0.9 and s.thrust_n == pytest.approx(s.thrust_norm * s.max_thrust_n)
    hist = engine.history()
    assert len(hist["t_s"]) >= 10 and max(hist["h_m"]) > 0.9
    assert all(b >= a for a, b in zip(hist["t_s"], hist["t_s"][1:]))  # decimated by flight time
    assert s.bounds and s.bounds["t_star_s"] > 0 and s.bounds["eq13_s"] > s.bounds["t_star_s"]


def test_payload_20g_changes_the_emulators_mass_once_confirmed(engine):
    hovering(engine)
    server = engine.link.server
    res = engine.set_payload("20").result(10)
    assert res.ok, res.message
    assert server.vehicle.payload_kg == pytest.approx(0.020)
    assert engine.wait_until(lambda s: s.payload_confirmed_g == 20.0, 5)
    res = engine.set_payload(0).result(10)
    assert res.ok and server.vehicle.payload_kg == 0.0


@pytest.mark.parametrize("bad", ["abc", "nan", "-1", "999", "", "inf"])
def test_bad_payload_inputs_send_no_param_set(engine, bad):
    counter = ParamSetCounter(engine.link.server)
    before = engine.link.server.vehicle.payload_kg
    fut = engine.set_payload(bad)
    assert fut.done()  # refused at once, nothing was queued
    res = fut.result()
    assert not res.ok and res.message
    engine.call(lambda core: None).result(5)  # a round trip through the engine's loop
    assert counter.count == 0
    assert engine.link.server.vehicle.payload_kg == before


def test_live_controller_switch_keeps_the_thrust_continuous(engine):
    hovering(engine)
    for kind in ("pid", "fxt"):
        before = engine.snapshot().seq
        res = engine.switch_controller().result(5)
        assert res.ok and kind in res.message
        assert engine.wait_until(lambda s: s.seq > before + 20 and s.controller == kind, 10)
        s = engine.snapshot()
        assert abs(s.switch_thrust_jump_n) < 1e-3  # N: one period's change, no bump
        assert abs(s.h_m - 1.0) < 0.02


def test_scenario_from_the_hover_runs_then_holds(engine):
    hovering(engine)
    res = engine.start_scenario("yaw-step").result(10)
    assert res.ok, res.message
    assert engine.wait_until(lambda s: s.scenario == "yaw-step" and s.scenario_t_s > 6.0, 60)
    s = engine.snapshot()
    assert s.yaw_ref_rad == pytest.approx(0.5) and abs(s.e_yaw_rad) < 0.05
    res = engine.stop_scenario().result(5)
    assert res.ok and "stopped" in res.message
    assert engine.wait_until(lambda s: s.phase == "hover" and s.scenario is None, 5)
    assert engine.start_scenario("no-such-scenario").result(5).ok is False


@pytest.mark.realtime  # wall-clock timing
def test_recording_writes_a_tlog_and_the_control_csv(engine):
    hovering(engine)
    res = engine.set_recording(True).result(5)
    assert res.ok
    where = engine.snapshot().recording_dir
    t = engine.snapshot().t_s
    assert engine.wait_until(lambda s: s.t_s > t + 1.0, 20)
    time.sleep(1.2)  # HEARTBEAT is 1 Hz of wall time (lockstep runs faster than that)
    assert engine.set_recording(False).result(5).ok
    assert not engine.snapshot().recording
    with open(os.path.join(where, "control.csv")) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) >= 150 and abs(float(rows[-1]["h_m"]) - 1.0) < 0.05
    mlog = mavutil.mavlink_connection(os.path.join(where, "flight.tlog"))
    types = set()
    while (m := mlog.recv_match()) is not None:
        types.add(m.get_type())
    assert {"HEARTBEAT", "SET_ATTITUDE_TARGET", "LOCAL_POSITION_NED"} <= types


def test_land_then_emergency_disarm_on_the_ground(engine):
    hovering(engine)
    res = engine.land().result(10)
    assert res.ok, res.message
    assert engine.wait_until(lambda s: not s.armed and s.landed_state == "ON_GROUND" and s.phase == "idle", 60)
    assert engine.link.server.vehicle.on_ground
    assert engine.arm().result(5).ok
    assert engine.wait_until(lambda s: s.armed, 5)
    res = engine.emergency_disarm().result(5)
    assert res.ok
    assert engine.wait_until(lambda s: not s.armed, 5)


def test_close_while_airborne_lands_first():
    eng = FlightEngine(FlightOptions(sim_in_process=True, lockstep=True, verbose=False)).start()
    try:
        assert eng.wait_until(lambda s: s.status == "connected", 15)
        assert eng.takeoff().result(20).ok
        assert eng.wait_until(lambda s: s.phase == "hover", 30)
        server = eng.link.server
    finally:
        eng.close(land=True)
    s = eng.snapshot()
    assert not s.armed and s.landed_state == "ON_GROUND" and not s.airborne
    assert server.vehicle.on_ground and not math.isnan(s.h_m)

"""The emulator's real-time clock never replays missed time in bursts (issue 11), under an injected clock."""

from __future__ import annotations

import pytest

from sim_vehicle.mavlink_server import SimServer, SimServerConfig
from sim_vehicle.pacing import Pacer


def test_pacer_owes_the_elapsed_periods_and_counts_one_overrun_per_late_wake():
    p = Pacer(0.005, overrun_tolerance_s=0.05, max_backlog_s=2.0)
    assert p.wake(10.0) == 1  # the schedule starts now
    assert p.wake(10.001) == 0 and p.delay_s(10.001) == pytest.approx(0.004)
    assert p.wake(10.0051) == 1 and p.overruns == 0
    assert p.wake(10.680) == 135  # a 0.67 s stall: 675 ms owed -> 135 periods, once
    assert p.overruns == 1 and p.last_behind_s == pytest.approx(0.67, abs=1e-3)
    assert p.wake(10.6801) == 0  # nothing more is owed: no burst afterwards
    assert p.overruns == 1


def test_pacer_cuts_a_backlog_beyond_its_bound_and_reports_the_skip():
    p = Pacer(0.005, max_backlog_s=1.0)
    p.wake(0.0)
    assert p.wake(3.0) == 200  # 1 s of physics at most
    assert p.skipped_s == pytest.approx(2.0, abs=0.01)
    assert p.wake(3.001) == 0 and p.wake(3.005) == 1


def test_pacer_rejects_bad_periods():
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            Pacer(bad)


class _FakeEndpoint:
    """Counts what the server would send (no sockets)."""

    stats = None

    def __init__(self) -> None:
        self.sent: list = []

    def send(self, msg) -> None:
        self.sent.append(msg)


def test_a_stalled_server_advances_physics_by_the_stall_in_bounded_steps_and_sends_one_sample():
    clock = [100.0]
    server = SimServer(SimServerConfig(), monotonic=lambda: clock[0])
    from sim_vehicle.mavlink_server import _Link

    ep = _FakeEndpoint()
    link = _Link.__new__(_Link)
    link.name, link.ep, link.every, link.param_queue, link.n_peers, link.listening = (
        "mavlink", ep, server._default_every(), [], 0, False)
    link.px4 = None
    server.links = [link]
    # on time: one period, one sample per wake-up
    for _ in range(20):
        server.wake(clock[0])
        clock[0] += 0.005
    n_att = sum(m.get_type() == "ATTITUDE" for m in ep.sent)
    assert n_att == 20 and server.counters["overruns"] == 0
    t_before = server.vehicle.t_s
    ticks_before = server.counters["ticks"]
    ep.sent.clear()
    clock[0] += 0.67  # the event loop stalls 0.67 s
    n = server.wake(clock[0])
    assert n == 135
    assert server.vehicle.t_s - t_before == pytest.approx(0.675, abs=1e-9)  # the state follows real time
    # ... in sub-steps of one control period each (tick() steps dt_s): dt stays bounded
    assert server.counters["ticks"] - ticks_before == 135
    assert sum(m.get_type() == "ATTITUDE" for m in ep.sent) == 1  # no burst of stale samples
    texts = [bytes(m.text).decode() if not isinstance(m.text, str) else m.text
             for m in ep.sent if m.get_type() == "STATUSTEXT"]
    assert len(texts) == 1 and "overrun" in texts[0] and "670 ms" in texts[0]
    assert server.counters["overruns"] == 1
    ep.sent.clear()
    clock[0] += 0.3  # still late on the next wake-up: counted, but the STATUSTEXT is once per burst
    server.wake(clock[0])
    assert server.counters["overruns"] == 2
    assert not [m for m in ep.sent if m.get_type() == "STATUSTEXT"]
    sys_status = server._sys_status()
    assert sys_status.errors_count1 == 2

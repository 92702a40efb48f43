"""The fleet dashboard (issue 15): the overview rows, the vehicle selector, and commands to the
selected vehicle or, after a confirmation, to all."""

from __future__ import annotations

import concurrent.futures

from controllers.types import AxisRef, Reference, Setpoint, StateEstimate
from gcs.flight.board import EngineEvent, EngineSnapshot
from gcs.flight.phases import ActionResult
from gcs.tui.fleet import FleetApp, combine_results


class FakeEngine:
    """Fixed snapshot per vehicle; records the commands it gets."""

    def __init__(self, sid: int, payload_g: float) -> None:
        self.calls: list[str] = []
        self.events = [EngineEvent(0.0, "info", f"hello from {sid}")]
        self.snap = EngineSnapshot(
            status="connected", detail=f"vehicle {sid}", url=f"udpin:127.0.0.1:{14539 + sid}", sim=True,
            phase="hover", controlling=True, airborne=True, connected=True, system_id=sid, armed=True,
            mode="OFFBOARD", landed_state="IN_AIR", payload_supported=True, payload_confirmed_g=payload_g,
            max_payload_g=60.0, controller="fxt",
            reference=Reference(x=AxisRef(0.0), y=AxisRef(0.0), h=AxisRef(1.0), yaw=AxisRef(0.0)),
            state=StateEstimate(z_m=-1.0 - 0.001 * sid),
            setpoint=Setpoint(e_h_m=0.001 * sid, e_yaw_rad=0.0, e_x_m=0.0, e_y_m=0.0, s_h=0.0, s_yaw=0.0,
                              thrust_n=0.7, thrust_norm=0.5, roll_rad=0.0, pitch_rad=0.0, yaw_rate_rad_s=0.0,
                              torque_roll_nm=float("nan"), torque_pitch_nm=float("nan"),
                              torque_yaw_nm=float("nan")),
        )
        self.hist = {k: [0.0, 0.1] for k in ("t_s", "h_ref_m", "h_m", "yaw_ref_rad", "yaw_rad", "s_h", "x_ref_m",
                                               "x_m", "y_ref_m", "y_m", "s_yaw", "thrust_n")}
        self.closed = False

    def snapshot(self):
        return self.snap.copy()

    def history(self):
        return self.hist

    def drain_events(self):
        out, self.events = self.events, []
        return out

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)

        def command(*args, **kwargs):
            self.calls.append(name)
            fut = concurrent.futures.Future()
            fut.set_result(ActionResult(True, f"{name} ok"))
            return fut

        return command


def _text(app, selector) -> str:
    return str(app.screen.query_one(selector).render())


async def test_overview_selector_and_commands_to_one_or_all():
    engines = [FakeEngine(i + 1, 10.0 * i) for i in range(3)]
    app = FleetApp(engines, scenarios=[("hover", "hover")])
    async with app.run_test(size=(120, 44)) as pilot:
        await pilot.pause(0.2)
        fleet = _text(app, "#fleet")
        rows = [r for r in fleet.splitlines() if "OFFBOARD" in r]
        assert len(rows) == 3 and "20 g" in rows[2] and "ARMED" in rows[0]
        assert "3.0" in rows[2]  # vehicle 3's altitude error, mm
        assert rows[0].lstrip().startswith("▶")
        events = "\n".join(app.screen.query_one("#events").lines)
        assert "[1] hello from 1" in events and "[3] hello from 3" in events
        # select vehicle 2: the keys act on it alone
        await pilot.press("2")
        await pilot.pause(0.1)
        assert [r for r in _text(app, "#fleet").splitlines() if "OFFBOARD" in r][1].lstrip().startswith("▶")
        await pilot.press("l")
        await pilot.pause(0.1)
        assert [e.calls for e in engines] == [[], ["land"], []]
        await pilot.press("tab")
        await pilot.pause(0.1)
        assert app.selected == 2
        # all vehicles: the command asks first; "n" sends nothing, "y" sends it to every vehicle
        await pilot.press("A")
        await pilot.pause(0.1)
        assert "ALL VEHICLES" in _text(app, "#fleet")
        await pilot.press("t")
        await pilot.pause(0.1)
        await pilot.press("n")
        await pilot.pause(0.1)
        assert [e.calls for e in engines] == [[], ["land"], []]
        await pilot.press("t")
        await pilot.pause(0.1)
        await pilot.press("y")
        await pilot.pause(0.2)
        assert [e.calls for e in engines] == [["takeoff"], ["land", "takeoff"], ["takeoff"]]
        await pilot.press("A")
        await pilot.pause(0.1)
        assert "ALL VEHICLES" not in _text(app, "#fleet")


def test_combined_result_is_ok_only_when_every_vehicle_is():
    good, bad = concurrent.futures.Future(), concurrent.futures.Future()
    out = combine_results("arm", [good, bad])
    good.set_result(ActionResult(True, "armed"))
    assert not out.done()
    bad.set_result(ActionResult(False, "refused"))
    r = out.result(1)
    assert not r.ok and "vehicle 1: armed" in r.message and "vehicle 2: refused" in r.message

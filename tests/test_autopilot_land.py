"""The emulator's LAND starts from the measured vertical velocity and acceleration (PX4 FlightTaskAuto)."""

from __future__ import annotations

from controllers.types import StateEstimate
from sim_vehicle.autopilot import Autopilot
from sim_vehicle.personality.common import FlightMode

DT = 0.005


def _est(h: float, vh: float) -> StateEstimate:
    st = StateEstimate()
    st.z_m, st.vz_m_s = -h, -vh
    return st


def _land_refs(accel_up: float, v0: float, steps: int = 200) -> list[float]:
    ap = Autopilot(1.31)
    h, vh = 1.0, v0
    for _ in range(40):  # 0.2 s of OFFBOARD flight accelerating at accel_up
        vh += accel_up * DT
        h += vh * DT
        ap.update(FlightMode.OFFBOARD, _est(h, vh), DT, armed=True, landed=False, ground_contact=False,
                  mass_kg=0.069)
    refs = []
    for _ in range(steps):  # LAND: the vehicle follows its reference exactly
        ap.update(FlightMode.LAND, _est(h, vh), DT, armed=True, landed=False, ground_contact=False,
                  mass_kg=0.069)
        refs.append(ap.reference[2])
        h, vh = ap.reference[2], ap._vh_ref
    return refs


def test_land_entered_while_accelerating_up_climbs_first():
    refs = _land_refs(accel_up=3.0, v0=0.2, steps=2000)
    assert max(refs) - refs[0] > 0.1  # the hand-over climbs (issue 16: up to 7.2 m on PX4)
    assert refs[-1] < refs[0]  # then descends


def test_land_from_a_steady_hover_does_not_climb():
    refs = _land_refs(accel_up=0.0, v0=0.0)
    assert max(refs) - refs[0] < 1e-9 and refs[-1] < refs[0] - 0.1

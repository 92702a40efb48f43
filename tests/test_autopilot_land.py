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


def _noisy_hover_land_climb(seed: int, with_accel: bool) -> float:
    """LAND from a steady hover measured with the noisy estimator's climb rate (0.03 m/s std per
    sample, fxt sim --noise 1): the highest reference above the start (m)."""
    import random

    rng = random.Random(seed)
    ap = Autopilot(1.31)
    kw = {"accel_up_m_s2": 0.0} if with_accel else {}

    def est() -> StateEstimate:
        return _est(1.0 + rng.gauss(0.0, 0.003), rng.gauss(0.0, 0.03))

    for _ in range(200):
        ap.update(FlightMode.OFFBOARD, est(), DT, armed=True, landed=False, ground_contact=False,
                  mass_kg=0.069, **kw)
    refs = []
    for _ in range(400):
        ap.update(FlightMode.LAND, est(), DT, armed=True, landed=False, ground_contact=False, mass_kg=0.069, **kw)
        refs.append(ap.reference[2])
    return max(refs) - 1.0


def test_land_starts_from_the_estimators_acceleration_not_a_differentiated_noisy_climb_rate():
    # the personalities pass the vehicle's acceleration (an autopilot's estimator has it from the
    # accelerometer); differentiating the noisy climb rate made LAND climb 0.2-0.9 m at random
    assert max(_noisy_hover_land_climb(seed, with_accel=True) for seed in range(20)) < 0.02
    assert max(_noisy_hover_land_climb(seed, with_accel=False) for seed in range(20)) > 0.1

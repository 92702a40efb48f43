"""The flight envelope (controllers.envelope): the load-time check of a scenario's references and the pure
run-time clamp."""

from __future__ import annotations

import math

import pytest

from controllers.envelope import EnvelopeError, FlightEnvelope, check_trajectory
from controllers.references import AxisTrajectory, QuinticStep, ReferenceTrajectory, Sine, Step, constant
from controllers.types import AxisRef, Reference

ENV = FlightEnvelope.mambo()


def ref(h=AxisRef(1.0), x=AxisRef(0.0), y=AxisRef(0.0), yaw=AxisRef(0.3)) -> Reference:
    return Reference(x=x, y=y, h=h, yaw=yaw)


def test_defaults_are_the_mambo_limits():
    assert (ENV.h_min_m, ENV.h_max_m, ENV.radius_m, ENV.vz_max_m_s, ENV.vxy_max_m_s) == (0.0, 10.0, 20.0, 3.0, 5.0)
    assert ENV.axy_max_m_s2 == pytest.approx(9.81 * math.tan(math.radians(25.0)))


@pytest.mark.parametrize("kwargs", [dict(h_min_m=-1.0), dict(h_max_m=0.0), dict(radius_m=0.0),
                                    dict(vz_max_m_s=math.nan), dict(vxy_max_m_s=-1.0), dict(tilt_max_rad=2.0),
                                    dict(h_max_m=True)])
def test_bad_envelopes_are_refused(kwargs):
    with pytest.raises(ValueError):
        FlightEnvelope(**kwargs)


def test_inside_is_returned_unchanged_and_unallocated():
    r = ref(h=AxisRef(0.0, 0.5, 1.0), x=AxisRef(3.0, 1.0, 0.5), yaw=AxisRef(1e3))  # yaw is unrestricted
    out, clamped = ENV.clamp(r)
    assert out is r and clamped is False


@pytest.mark.parametrize("h, expect", [(AxisRef(-1.0, -0.2, 0.1), AxisRef(0.0, 0.0, 0.0)),
                                       (AxisRef(1e9, 3.0, 0.0), AxisRef(10.0, 0.0, 0.0)),
                                       (AxisRef(2.0, -7.0, 0.4), AxisRef(2.0, -3.0, 0.4))])
def test_altitude_and_vertical_speed_are_clamped(h, expect):
    r = ref(h=h)
    out, clamped = ENV.clamp(r)
    assert clamped and out.h == expect and out.yaw == r.yaw and out.x == r.x and r.h == h  # input untouched


def test_far_away_is_projected_onto_the_radius_and_held():
    out, clamped = ENV.clamp(ref(x=AxisRef(1e6, 9.0, 2.0), y=AxisRef(1e6, 0.0, 0.0)))
    assert clamped
    assert math.hypot(out.x.pos, out.y.pos) == pytest.approx(20.0)
    assert out.x.pos == pytest.approx(out.y.pos)  # direction kept
    assert (out.x.vel, out.x.acc, out.y.vel, out.y.acc) == (0.0, 0.0, 0.0, 0.0)


def test_horizontal_speed_and_tilt_are_scaled_keeping_direction():
    out, clamped = ENV.clamp(ref(x=AxisRef(1.0, 6.0, 30.0), y=AxisRef(0.0, 8.0, 40.0)))
    assert clamped
    assert math.hypot(out.x.vel, out.y.vel) == pytest.approx(5.0)
    assert math.hypot(out.x.acc, out.y.acc) == pytest.approx(ENV.axy_max_m_s2)
    assert out.x.vel / out.y.vel == pytest.approx(6.0 / 8.0) and out.x.pos == 1.0
    assert ENV.violation(out) is None


def test_clamp_result_is_always_inside():
    for h in (-5.0, 0.0, 5.0, 50.0):
        for x in (-100.0, 0.0, 19.0, 100.0):
            for v in (-20.0, 0.0, 20.0):
                out, _ = ENV.clamp(ref(h=AxisRef(h, v, v), x=AxisRef(x, v, 10 * v), y=AxisRef(-x, v, v)))
                assert ENV.violation(out) is None, out


def test_a_custom_envelope_applies_its_own_limits():
    tight = FlightEnvelope(h_max_m=2.0, radius_m=1.0)
    assert tight.clamp(ref(h=AxisRef(3.0)))[0].h.pos == 2.0
    assert ENV.clamp(ref(h=AxisRef(3.0)))[1] is False


def traj(h=None, x=None) -> ReferenceTrajectory:
    return ReferenceTrajectory(h=h or constant(1.0), x=x or constant(0.0))


def test_check_passes_the_paper_like_references():
    h = AxisTrajectory(0.0, (QuinticStep(0.0, 3.0, 1.0), Sine(8.0, 20.0, 0.2, 0.1)))
    check_trajectory(traj(h=h), 25.0, ENV)


@pytest.mark.parametrize("trajectory, needle", [
    (traj(h=constant(-1.0)), "h_min_m = 0"),
    (traj(h=AxisTrajectory(1.0, (Step(5.0, 1e9),))), "h_max_m = 10"),
    (traj(h=AxisTrajectory(0.5, (QuinticStep(1.0, 1.5, 5.0),))), "vz_max_m_s = 3"),
    (traj(x=AxisTrajectory(0.0, (Step(2.0, 1e6),))), "radius_m = 20"),
    (traj(x=AxisTrajectory(0.0, (QuinticStep(0.0, 6.0, 18.0),))), "vxy_max_m_s = 5"),
    (traj(x=AxisTrajectory(0.0, (QuinticStep(0.0, 1.0, 1.0),))), "tilt_max_rad"),
])
def test_check_names_the_field_and_the_limit(trajectory, needle):
    with pytest.raises(EnvelopeError) as info:
        check_trajectory(trajectory, 10.0, ENV)
    assert needle in str(info.value) and "references." in str(info.value)


def test_a_step_after_the_end_of_the_flight_is_not_checked():
    check_trajectory(traj(h=AxisTrajectory(1.0, (Step(20.0, 50.0),))), 10.0, ENV)
    with pytest.raises(EnvelopeError):
        check_trajectory(traj(h=AxisTrajectory(1.0, (Step(20.0, 50.0),))), 20.0, ENV)


def test_the_control_period_clamps_a_reference_outside_the_envelope_and_counts_it():
    from controllers.types import AxisRef, Reference, StateEstimate
    from gcs.flight.period import ControlPeriod
    from gcs.scenarios import scenario_from_dict

    period = ControlPeriod.with_cascade(scenario_from_dict(
        {"name": "hold", "duration_s": 5.0, "start": "air", "references": {"h": 1.0}}))

    class Far:  # a trajectory the loader never saw (hand-made, or a bug): 1 km up
        def sample(self, t):
            return Reference(h=AxisRef(1000.0))

    period._refs = Far()
    period.tick(0.0, StateEstimate(z_m=-1.0))
    assert period.clamped_periods == 1 and period.last_ref.h.pos == period.envelope.h_max_m
    assert period.log.columns()["h_ref_m"][-1] == period.envelope.h_max_m  # what was flown is logged

"""References sampled on a time grid (ReferenceTrajectory.sample_grid, FlightEnvelope.clamp_grid,
the grid form of check_trajectory): value for value what the per-instant calls give, because the
compiled closed loop and the scenario check use the grid forms (issue 14)."""

import math

import numpy as np
import pytest

from controllers.envelope import EnvelopeError, FlightEnvelope, _reference_of_row, check_trajectory
from controllers.references import (GRID_H, GRID_X, GRID_Y, GRID_YAW, AxisTrajectory, QuinticStep, Ramp,
                                    ReferenceTrajectory, Sine, Step, Waypoints, constant)

DT = 0.005


def _rows(refs, times):
    out = []
    for t in times:
        r = refs.sample(t)
        out.append([*r.x, *r.y, *r.h, *r.yaw])
    return np.array(out)


def _mixed_axis(level: float) -> AxisTrajectory:
    # windows that touch, overlap, fall between grid points (a raw step at 2.0025 s) and leave gaps
    return AxisTrajectory(level, (
        QuinticStep(0.0, 3.0, 1.0), Step(2.0025, 0.1), Ramp(3.0, 4.0, -0.2), Sine(3.5, 9.0, 0.2, 0.3, 0.4),
        Sine(10.0, 14.0, 0.1, 0.5, 0.0, taper_s=1.0), Waypoints(((15.0, 0.0), (16.0, 0.3), (17.5, -0.1))),
        Step(19.0, -0.05)))


@pytest.mark.parametrize("n", [0, 1, 4000])
def test_grid_samples_are_the_per_instant_samples(n):
    refs = ReferenceTrajectory(x=_mixed_axis(0.0), y=constant(0.3), h=_mixed_axis(1.0), yaw=_mixed_axis(-0.5))
    times = np.arange(n) * DT
    grid = refs.sample_grid(times)
    assert grid.shape == (n, 12)
    assert np.array_equal(grid, _rows(refs, times.tolist()).reshape(n, 12))


def test_grid_on_an_irregular_grid_including_every_window_end():
    axis = _mixed_axis(0.0)
    ends = sorted({w for s in axis.segments for w in (getattr(s, "t_s", None), getattr(s, "t0_s", None),
                                                      getattr(s, "t1_s", None)) if w is not None})
    times = np.array(sorted({*np.linspace(-1.0, 21.0, 777).tolist(), *ends, *(e + 1e-9 for e in ends)}))
    want = np.array([list(axis.sample(t)) for t in times.tolist()])
    assert np.array_equal(axis.sample_grid(times), want)


def test_clamp_grid_is_clamp_row_by_row():
    env = FlightEnvelope.mambo()
    far = ReferenceTrajectory(x=AxisTrajectory(0.0, (Ramp(1.0, 3.0, 30.0),)),
                              y=AxisTrajectory(0.0, (Sine(0.0, 8.0, 3.0, 1.0),)),
                              h=AxisTrajectory(0.0, (QuinticStep(0.0, 2.0, 12.0), Step(5.0, -20.0))), yaw=constant(1.0))
    times = (np.arange(2000) * DT).tolist()
    grid = far.sample_grid(np.array(times))
    count = env.clamp_grid(grid)
    want, changed = [], 0
    for t in times:
        r, c = env.clamp(far.sample(t))
        changed += c
        want.append([*r.x, *r.y, *r.h, *r.yaw])
    assert count == changed > 0
    assert np.array_equal(grid, np.array(want))


def test_surely_inside_never_passes_a_row_clamp_would_change():
    env = FlightEnvelope.mambo()
    rng = np.random.default_rng(5)
    grid = rng.normal(0.0, 1.0, (5000, 12)) * np.array([8, 3, 5, 8, 3, 5, 4, 2, 1, 1, 1, 1])
    grid[:, GRID_H] = np.abs(grid[:, GRID_H])
    grid[:100, GRID_H] = env.h_max_m  # on the limit: inside, but not surely
    grid[100:200, GRID_X + 1] = env.vxy_max_m_s
    sure = env.surely_inside(grid)
    for i in range(len(grid)):
        ref = _reference_of_row(grid[i].tolist())
        if sure[i]:
            assert env.clamp(ref) == (ref, False) and env.violation(ref) is None
    assert not sure[:200].any()


@pytest.mark.parametrize("traj, needle", [
    (ReferenceTrajectory(h=AxisTrajectory(1.0, (QuinticStep(2.0, 9.0, 9.5),))), "h: altitude"),
    (ReferenceTrajectory(h=constant(1.0), x=AxisTrajectory(0.0, (Ramp(4.0, 5.0, 6.0),))), "x/y: horizontal speed"),
    (ReferenceTrajectory(h=AxisTrajectory(1.0, (Step(7.0012, 9.5),))), "h: altitude"),
])
def test_check_reports_the_first_violation_at_its_time(traj, needle):
    env = FlightEnvelope.mambo()
    with pytest.raises(EnvelopeError) as err:
        check_trajectory(traj, 10.0, env)
    assert needle in str(err.value)
    # the reported instant is the first one, per instant, on the same times
    t_reported = float(str(err.value).split(" at t = ")[1].split(" s")[0])
    n = int(math.ceil(10.0 / 0.005))
    ends = {7.0012, 2.0, 9.0, 4.0, 5.0}
    times = sorted({10.0 * i / n for i in range(n + 1)} | ends | {e + 1e-9 for e in ends})
    first = next(t for t in times if env.violation(traj.sample(t)) is not None)
    assert t_reported == pytest.approx(first, abs=1e-6)


def test_grid_columns_follow_the_reference_fields():
    refs = ReferenceTrajectory(x=constant(1.0), y=constant(2.0), h=constant(3.0), yaw=constant(4.0))
    row = refs.sample_grid(np.array([0.0]))[0]
    assert (row[GRID_X], row[GRID_Y], row[GRID_H], row[GRID_YAW]) == (1.0, 2.0, 3.0, 4.0)

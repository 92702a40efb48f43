"""The compiled closed loop (gcs.flight.closed_loop, ``run_simulation(loop="compiled")``) flies
what the stepped loop (``loop="stepped"``: ControlPeriod.tick + SimVehicle.step once per period,
as the MAVLink paths do) flies.

Tolerances asserted: every log column within 1e-9 relative (observed: bit-identical, both loops
call the same kernels on the same float64 values in the same order; no fast-math), every metric
within 1e-6 relative, the same outcome (ok, crashed, diverged) at the same period.
"""

import dataclasses
import math

import numpy as np
import pytest

from controllers import jit
from controllers.cascade import C_TMAX, CascadeGains
from controllers.references import ReferenceTrajectory, constant
from gcs.control_log import COLUMNS, read_csv
from gcs.flight.closed_loop import fly_compiled, supports
from gcs.flight.period import ControlPeriod
from gcs.scenarios import load_scenario
from gcs.simulate import _fly, make_vehicle, run_simulation
from sim_vehicle.params import NoiseConfig, SimConfig, VehicleParams, WindConfig

pytestmark = pytest.mark.skipif(not jit.COMPILED, reason="numba not compiling here: the stepped loop flies")

COLUMN_REL = 1e-9
METRIC_REL = 1e-6


def _assert_columns_agree(a: dict, b: dict) -> None:
    assert list(a) == list(COLUMNS) and list(b) == list(COLUMNS)
    for name in COLUMNS:
        x, y = np.asarray(a[name]), np.asarray(b[name])
        assert x.shape == y.shape, name
        both_nan = np.isnan(x) & np.isnan(y)
        tol = COLUMN_REL * np.maximum(np.abs(x), np.abs(y))
        assert np.all(both_nan | (np.abs(x - y) <= tol)), (name, np.max(np.abs(x - y)))


def _assert_metrics_agree(a, b, path="metrics") -> None:
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for key in a:
            _assert_metrics_agree(a[key], b[key], f"{path}.{key}")
    elif isinstance(a, float) and isinstance(b, float):
        assert math.isclose(a, b, rel_tol=METRIC_REL, abs_tol=1e-12), (path, a, b)
    else:
        assert a == b, (path, a, b)


def _both(scenario, **kw):
    fast = run_simulation(scenario, loop="compiled", **kw)
    slow = run_simulation(scenario, loop="stepped", **kw)
    assert fast.outcome == slow.outcome
    _assert_columns_agree(fast.columns, slow.columns)
    _assert_metrics_agree(fast.metrics, slow.metrics)
    assert fast.bounds == slow.bounds
    return fast


def _with_payload(scenario, grams):
    rest = tuple(e for e in scenario.payload_schedule if e[0] > 0.0)
    return dataclasses.replace(scenario, payload_schedule=((0.0, float(grams)),) + rest)


@pytest.mark.parametrize("controller", ["fxt", "fxt-sgn", "fxt-sigmoid", "pid", "pid-matched"])
@pytest.mark.parametrize("grams", [0, 30])
def test_paper_scenario_agrees_for_every_controller_and_payload(controller, grams):
    res = _both(_with_payload(load_scenario("paper-30g"), grams), controller=controller)
    assert len(res.columns["t_s"]) == 5000


@pytest.mark.parametrize("name", ["payload-attach", "payload-drop", "step", "yaw-step", "sine", "c2-step"])
@pytest.mark.parametrize("setpoint", ["attitude", "torque"])
def test_builtin_scenarios_agree_in_both_setpoint_modes(name, setpoint):
    res = _both(load_scenario(name), setpoint=setpoint)
    if name.startswith("payload"):  # the change is flown (and logged) at 5 s in both
        g = res.columns["payload_g"]
        t = res.columns["t_s"]
        assert g[0] != g[-1] and t[np.flatnonzero(g != g[0])[0]] == pytest.approx(5.0)


@pytest.mark.parametrize("delay", [0, 1, 3])
@pytest.mark.parametrize("controller", ["fxt", "pid"])
def test_noisy_delayed_sensors_agree(delay, controller):
    config = SimConfig(noise=NoiseConfig.scaled(1.0), sensor_delay_samples=delay, seed=7)
    _both(load_scenario("payload-attach"), controller=controller, config=config)


def test_noise_on_each_group_alone_agrees():
    for noise in (NoiseConfig(pos_std_m=0.003), NoiseConfig(vel_std_m_s=0.03), NoiseConfig(att_std_rad=0.01),
                  NoiseConfig(rate_std_rad_s=0.01)):
        _both(load_scenario("yaw-step"), config=SimConfig(noise=noise, seed=3))


def test_other_rates_agree():
    _both(load_scenario("step"), config=SimConfig(control_rate_hz=100, physics_rate_hz=1000, onboard_rate_hz=250))
    _both(load_scenario("step"), rate_hz=500)


def test_a_crash_is_detected_at_the_same_period():
    """A thrust ceiling below the hover thrust: the vehicle falls 1 m and touches down too fast."""
    res = _both(load_scenario("hover"), gains=CascadeGains(thrust_ceiling_norm=0.3))
    assert res.outcome == "crashed" and len(res.columns["t_s"]) < 400


def test_a_divergence_is_detected_at_the_same_period():
    """Unable to lift off under a 3.5 m reference: |e_h| >= 3 m once the metrics window opens."""
    hover = load_scenario("hover")
    high = dataclasses.replace(hover, start="ground", references=ReferenceTrajectory(h=constant(3.5)))
    res = _both(high, gains=CascadeGains(thrust_ceiling_norm=0.4))
    assert res.outcome == "diverged" and res.columns["t_s"][-1] == pytest.approx(hover.metrics_from_s)


def test_the_csv_is_the_stepped_loops_csv(tmp_path):
    sc = load_scenario("payload-attach")
    run_simulation(sc, loop="compiled", csv_path=tmp_path / "fast.csv")
    run_simulation(sc, loop="stepped", csv_path=tmp_path / "slow.csv")
    assert (tmp_path / "fast.csv").read_text() == (tmp_path / "slow.csv").read_text()
    assert list(read_csv(tmp_path / "fast.csv")) == list(COLUMNS)


def test_gusts_fall_back_to_the_stepped_loop():
    """The compiled loop has no gust model: such a vehicle says so and the stepped loop flies it."""
    sc = load_scenario("hover")
    config = SimConfig(wind=WindConfig(gust_std_m_s=0.5))
    params = VehicleParams.mambo()
    vehicle = make_vehicle(sc, params, config)
    assert not supports(vehicle)
    period = ControlPeriod.with_cascade(sc, model=params.nominal())
    assert fly_compiled(period, vehicle, sc.payload_schedule, 10, 0.005) is None
    assert run_simulation(sc, config=config).outcome == run_simulation(sc, config=config, loop="stepped").outcome


def test_a_non_finite_setpoint_stops_the_kernel_and_the_stepped_loop_raises():
    """The vehicle refuses a non-finite setpoint with ValueError; the kernel stops there (None) so
    that run_simulation flies the stepped loop, which raises that very error."""
    sc = load_scenario("hover")
    params = VehicleParams.mambo()
    config = SimConfig()

    def poisoned():
        period = ControlPeriod.with_cascade(sc, model=params.nominal())
        period.cascade._c[C_TMAX] = math.nan  # thrust_norm = thrust / nan
        return period, make_vehicle(sc, params, config)

    period, vehicle = poisoned()
    assert fly_compiled(period, vehicle, sc.payload_schedule, 100, 0.005) is None
    period, vehicle = poisoned()
    with pytest.raises(ValueError, match="finite"):
        _fly(period, vehicle, sc, 0.005)


def test_unknown_loop_is_refused():
    with pytest.raises(ValueError, match="loop"):
        run_simulation(load_scenario("hover"), loop="fast")


def test_a_batch_flies_each_flight_as_alone():
    """run_simulations (one run_closed_loop_batch call per control grid) gives each spec the
    result simulate_spec gives it alone, including crashes, noise, torque mode, payload changes and
    a vehicle the compiled loop does not fly (gusts: the stepped loop)."""
    from gcs.simulate import SimulationSpec, run_simulations, simulate_spec

    attach = load_scenario("payload-attach")
    specs = [
        SimulationSpec.of(attach),
        SimulationSpec.of(attach, controller="pid", setpoint="torque"),
        SimulationSpec.of(_with_payload(attach, 20), config=SimConfig(noise=NoiseConfig.scaled(1.0), seed=4)),
        SimulationSpec.of(load_scenario("hover"), gains=CascadeGains(thrust_ceiling_norm=0.3)),  # crashes
        SimulationSpec.of(load_scenario("step"), config=SimConfig(wind=WindConfig(gust_std_m_s=0.3))),
        SimulationSpec.of(load_scenario("step"), rate_hz=100),
    ]
    together = run_simulations(specs)
    for spec, res in zip(specs, together):
        alone = simulate_spec(spec)
        assert res.outcome == alone.outcome
        _assert_columns_agree(res.columns, alone.columns)
        _assert_metrics_agree(res.metrics, alone.metrics)
    assert together[3].outcome == "crashed"

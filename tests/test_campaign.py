"""`fxt campaign`: a reduced preset end to end, the report's numbers against metrics.csv, Dask equals
local, bad arguments rejected before any work, the MAVLink hook, and the pieces the campaign rests on
(deterministic picklable tasks, a nominal controller on a perturbed plant, the fixed-time evidence)."""

import argparse
import json
import pickle
import re
import struct
from dataclasses import replace

import pytest

from gcs.campaign import report as R
from gcs.cli.campaign import add_campaign_arguments, run_campaign
from gcs.campaign.evidence import comparison_reaching
from gcs.campaign.presets import CONTROLLER_LABELS, FlightTask, build_preset, monte_carlo_tasks
from gcs.campaign.tasks import build_plant, run_task


def _args(*argv):
    p = argparse.ArgumentParser()
    add_campaign_arguments(p)
    return p.parse_args(list(argv))


def _table(md: str, name: str) -> tuple[list[str], list[list[str]]]:
    """Header and body cells of the markdown table tagged ``<!-- table:name -->``."""
    lines = md.split(f"<!-- table:{name} -->\n", 1)[1].splitlines()
    rows = []
    for line in lines:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]
        rows.append(cells)
    return rows[0], rows[2:]


def _same(cell: str, value, digits: int) -> bool:
    if value is None:
        return cell == R.DASH
    return cell == f"{float(value):.{digits}f}"


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke")
    code = run_campaign(_args("--preset", "smoke", "--out", str(out), "--workers", "2", "--no-progress"))
    return code, out


def test_reduced_preset_writes_report_metrics_and_legible_figures(smoke):
    code, out = smoke
    assert code == 0
    tasks = build_preset("smoke").tasks
    rows = R.read_csv(out / "metrics.csv")
    assert [r["task_id"] for r in sorted(rows, key=lambda r: r["task_id"])] == sorted(t.task_id for t in tasks)
    assert all(r["outcome"] == "ok" for r in rows)
    # evidence steps may leave yaw unconverged (a finding, reported); the comparison matrix must not fail
    assert not [r["task_id"] for r in rows if r["failed"] and r["group"] != "evidence"]
    data = json.loads((out / "metrics.json").read_text())
    assert len(data["rows"]) == len(tasks) and data["campaign"]["preset"] == "smoke"
    md = (out / "report.md").read_text()
    for name in ("paper_0g.png", "paper_30g.png", "summary_metrics.png", "chattering.png", "steps.png",
                 "fixed_time_evidence.png", "tuning.png"):
        png = (out / name).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n", name
        width, height = struct.unpack(">II", png[16:24])
        assert width >= 700 and height >= 400, (name, width, height)
        assert f"]({name})" in md
    for section in ("## Summary: FxT vs PID by payload", "## Where FxT wins, ties and loses", "## Fixed-time evidence",
                    "## Gains", "## Assumptions", "## Errata applied", "## Chattering"):
        assert section in md


def test_every_summary_and_detail_number_equals_metrics_csv(smoke):
    _, out = smoke
    rows = R.read_csv(out / "metrics.csv")
    idx = R.matrix_index(rows)
    md = (out / "report.md").read_text()
    labels = {v: k for k, v in CONTROLLER_LABELS.items()}
    checked = 0
    for name, spec in (("summary", R.SUMMARY_TABLE), ("details", R.DETAIL_TABLE)):
        header, body = _table(md, name)
        assert header[2:] == [h for h, *_ in spec]
        assert len(body) == 4  # 2 controllers x 2 payloads
        for cells in body:
            controller, payload = labels[cells[0]], float(cells[1])
            for cell, (_, fam, col, digits) in zip(cells[2:], spec):
                value = idx.get((fam, controller, payload), {}).get(col)
                assert _same(cell, value, digits), (name, cells[0], payload, col, cell, value)
                checked += cell != R.DASH
    assert checked >= 20
    # the FxT-sat row at 30 g really is the raw-step row of the CSV
    header, body = _table(md, "summary")
    fxt30 = next(c for c in body if c[0] == "FxT-sat" and c[1] == "30")
    step = next(r for r in rows if r["task_id"] == "matrix/step/fxt/30g")
    assert fxt30[header.index("step settle (s)")] == f"{step['alt_settle_s']:.2f}"
    assert fxt30[header.index("T* (s)")] == f"{step['t_star_s']:.3f}"


def test_chattering_and_bounds_tables_equal_metrics_csv(smoke):
    _, out = smoke
    rows = R.read_csv(out / "metrics.csv")
    md = (out / "report.md").read_text()
    labels = {v: k for k, v in CONTROLLER_LABELS.items()}
    by = {(r["group"], r["family"], r["controller"], r["payload_g"]): r for r in rows}
    header, body = _table(md, "chattering")
    spec = {s[0]: s[1:] for s in R.CHATTER_TABLE}
    for cells in body:
        for head, cell in zip(header[1:], cells[1:]):
            group, fam, payload, col, digits = spec[head]
            assert _same(cell, by.get((group, fam, labels[cells[0]], payload), {}).get(col), digits), (head, cell)
    header, body = _table(md, "bounds")
    for cells in body:
        step = by[("matrix", "step", "fxt", float(cells[0]))]
        assert cells[header.index("T* (s)")] == f"{step['t_star_s']:.3f}"
        assert cells[header.index("eq. 13 (s)")] == f"{step['eq13_s']:.2f}"


def test_wins_ties_losses_are_computed_from_the_csv(smoke):
    _, out = smoke
    rows = R.read_csv(out / "metrics.csv")
    idx = R.matrix_index(rows)
    md = (out / "report.md").read_text()
    header, body = _table(md, "wtl-pid")
    spec = {label: (fam, col, d, res) for label, fam, col, d, res in R.COMPARISONS}
    counts = {"win": 0, "tie": 0, "loss": 0}
    for cells in body:
        fam, col, d, res = spec[cells[0]]
        for cell, head in zip(cells[1:], header[1:]):
            payload = float(head.split()[0])
            a = idx.get((fam, "fxt", payload), {}).get(col)
            b = idx.get((fam, "pid", payload), {}).get(col)
            if cell == R.DASH:
                assert a is None or b is None
                continue
            verdict, x, _vs, y = cell.split()
            assert verdict == R.compare(a, b, res)
            assert (x, y) == (f"{a:.{d}f}", f"{b:.{d}f}")
            counts[verdict] += 1
    n = sum(counts.values())
    assert f"wins {counts['win']}, ties {counts['tie']} and loses {counts['loss']} of {n}" in md


def test_dask_local_cluster_gives_metrics_identical_to_the_local_pool(smoke, tmp_path):
    distributed = pytest.importorskip("distributed")
    _, local_out = smoke
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        code = run_campaign(_args("--preset", "smoke", "--out", str(tmp_path), "--scheduler", cluster.scheduler_address,
                                  "--no-figures", "--no-progress"))
    assert code == 0
    assert (tmp_path / "metrics.csv").read_text() == (local_out / "metrics.csv").read_text()


@pytest.mark.parametrize("argv, message", [
    (["--preset", "bogus"], "invalid choice"),
    (["--monte-carlo", "0"], "must be an integer > 0"),
    (["--monte-carlo", "-3"], "must be an integer > 0"),
    (["--workers", "0"], "must be an integer > 0"),
])
def test_bad_arguments_are_usage_errors(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        _args(*argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_unreachable_scheduler_fails_before_any_work(tmp_path, capsys):
    out = tmp_path / "out"
    code = run_campaign(_args("--preset", "smoke", "--out", str(out), "--scheduler", "tcp://127.0.0.1:1",
                              "--scheduler-timeout", "1"))
    assert code == 2
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:1" in capsys.readouterr().err
    assert not (out / "metrics.csv").exists() and not (out / "report.md").exists()


def test_robustness_with_mavlink_is_refused(tmp_path, capsys):
    assert run_campaign(_args("--preset", "robustness", "--mavlink", "--out", str(tmp_path))) == 2
    assert "--mavlink flies the nominal emulator" in capsys.readouterr().err


def test_mavlink_flag_flies_every_flight_through_fly_scenario(tmp_path, monkeypatch, capsys):
    from gcs.simulate import run_simulation

    calls = []

    def fly_scenario(scenario, *, controller, setpoint, seed, lockstep=True):
        calls.append((scenario.name, controller, setpoint, seed, lockstep))
        return run_simulation(replace(scenario, duration_s=min(scenario.duration_s, 6.0)), controller=controller,
                              setpoint=setpoint)

    monkeypatch.setattr("gcs.flight.headless.fly_scenario", fly_scenario)
    code = run_campaign(_args("--preset", "smoke", "--mavlink", "--out", str(tmp_path), "--workers", "1",
                              "--no-figures", "--progress"))
    assert code == 0
    assert "tasks" in capsys.readouterr().err  # the progress bar went to stderr
    rows = R.read_csv(tmp_path / "metrics.csv")
    flights = [r for r in rows if r["kind"] == "flight"]
    assert flights and all(r["transport"] == "mavlink" for r in flights)
    assert len(calls) == len(flights) and all(c[4] is True for c in calls)
    assert not any(r["group"] in ("noisy", "tuning") for r in rows)  # those need the in-process plant


def test_tasks_are_picklable_and_deterministic_from_their_seed():
    task = FlightTask(task_id="t", group="g", family="sine", scenario="sine", controller="fxt", payload_g=30.0,
                      payload_schedule=((0.0, 30.0),), duration_s=4.0, seed=7, noise_scale=1.0)
    clone = pickle.loads(pickle.dumps(task))
    assert clone == task
    a, b = run_task(task).row, run_task(clone).row
    assert a == b and a["outcome"] == "ok"
    other = run_task(replace(task, seed=8)).row
    assert other["alt_rms_mm"] != a["alt_rms_mm"]  # the seed drives the noise


def test_perturbed_plant_keeps_the_controllers_nominal_model():
    t = FlightTask(task_id="t", group="g", family="step", scenario="step",
                   plant=(("jzz_scale", 1.3), ("max_thrust_x_hover", 1.3), ("motor_tau_s", 0.04), ("delay_samples", 3)))
    params, config, model = build_plant(t)
    assert params.jzz_kg_m2 == pytest.approx(1.3e-4) and model.jzz_kg_m2 == pytest.approx(1.0e-4)
    assert params.max_thrust_n == pytest.approx(1.3 * 0.069 * 9.81)
    assert model.max_thrust_n == params.max_thrust_n  # the wire scale the vehicle publishes
    assert model.mass_kg == 0.069 and params.motor_tau_s == 0.04 and config.sensor_delay_samples == 3


def test_explicit_model_runner_equals_run_simulation_on_the_nominal_plant():
    from gcs.scenarios import load_scenario
    from gcs.simulate import run_simulation
    from sim_vehicle.params import SimConfig, VehicleParams

    sc = replace(load_scenario("payload-attach"), duration_s=7.0)
    p, c = VehicleParams.mambo(), SimConfig()
    ours = run_simulation(sc, controller="fxt", setpoint="attitude", params=p, config=c, model=p.nominal())
    ref = run_simulation(sc, controller="fxt", setpoint="attitude", params=p, config=c)
    assert ours.outcome == ref.outcome == "ok"
    assert ours.metrics == ref.metrics and ours.bounds == ref.bounds


def test_monte_carlo_flies_the_same_plants_for_every_controller():
    tasks = monte_carlo_tasks(3, seed=5)
    by_sample = {}
    for t in tasks:
        key = dict(t.tags)["mc_sample"]
        by_sample.setdefault(key, set()).add((t.plant, t.noise_scale, t.seed))
    assert sorted(by_sample) == [0, 1, 2] and all(len(v) == 1 for v in by_sample.values())
    assert monte_carlo_tasks(3, seed=5) == tasks and monte_carlo_tasks(3, seed=6) != tasks
    for t in tasks:
        p = t.plant_dict
        assert 0.010 <= p["motor_tau_s"] <= 0.040 and 1.3 <= p["max_thrust_x_hover"] <= 2.5
        assert p["delay_samples"] in (0, 1, 2, 3) and 0.7 <= p["jzz_scale"] <= 1.3
    with pytest.raises(ValueError):
        monte_carlo_tasks(0)
    with pytest.raises(ValueError, match="unknown preset"):
        build_preset("bogus")


def test_fixed_time_evidence_plateaus_below_the_bound_while_the_linear_control_grows():
    near = comparison_reaching("fxt", "sgn", 1.0)
    far = comparison_reaching("fxt", "sgn", 31.6)
    assert near["t_star_s"] == pytest.approx(1.12, abs=0.01) and near["eq13_s"] == pytest.approx(6.36, abs=0.01)
    for r in (near, far):
        assert not r["lag_limited"] and r["reach_s"] <= r["t_star_s"] + r["allowance_s"]
    lin = comparison_reaching("linear", "sgn", 1000.0)
    assert lin["reach_s"] > 4.0 * near["t_star_s"]
    huge = comparison_reaching("fxt", "sgn", 1000.0)
    assert huge["lag_limited"]  # arrives by overshoot through the lag: flagged, not counted


def test_progress_lines_for_logs_say_count_elapsed_and_eta():
    import io

    from gcs.campaign.outputs import ProgressLines

    now = [100.0]
    out = io.StringIO()
    lines = ProgressLines(25, "paper: 25 tasks", stream=out, clock=lambda: now[0])
    for _ in range(25):
        now[0] += 2.0  # 2 s per task
        lines.advance(1)
    printed = out.getvalue().splitlines()
    assert len(printed) == 9  # every 3 tasks (ceil(25/10)), and the last
    assert printed[0] == "paper: 25 tasks: 3/25 (12 %), 6 s, eta 44 s"
    assert printed[-1] == "paper: 25 tasks: 25/25 (100 %), 50 s, done"


def test_campaign_not_on_a_terminal_prints_progress_lines(tmp_path, capsys):
    code = run_campaign(_args("--preset", "smoke", "--out", str(tmp_path), "--workers", "1", "--no-figures"))
    assert code == 0
    err = capsys.readouterr().err  # stderr is captured here: not a terminal
    assert "eta" in err and err.rstrip().endswith("done")

"""`fxt bench` runs and reports its figures (a smoke test: speed itself is never asserted)."""

import json
import subprocess
import sys

import pytest


def test_bench_quick_cascade_reports_the_documented_keys():
    proc = subprocess.run([sys.executable, "-m", "gcs", "bench", "--quick", "--only", "cascade", "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    obj = json.loads(proc.stdout)
    for key in ("cascade_step_us_p50", "cascade_step_us_p99", "numpy_step_us_p50", "machine"):
        assert key in obj
    assert obj["cascade_step_us_p50"] > 0


def test_bench_unknown_subset_is_a_usage_error():
    proc = subprocess.run([sys.executable, "-m", "gcs", "bench", "--only", "warp"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2 and "unknown benchmark" in proc.stderr


# ---------------------------------------------------------------------------------------------------------
# The load benchmark's records and report (no flights, no hogs: its parsing and aggregation only)


def _fly_json(outcome: str, max_abs_m: float) -> str:
    return json.dumps({"scenario": "step", "outcome": outcome, "altitude": {"max_abs_m": max_abs_m, "rms_m": 0.01}})


def test_load_records_classify_outcomes_and_take_the_altitude_excursion():
    from gcs.bench import load_flight_record

    ok = load_flight_record(1, "paper-30g", 0, _fly_json("ok", 0.0421), "fxt fly: landing\n")
    assert ok == {"flight": 1, "scenario": "paper-30g", "hogs": 0, "outcome": "ok", "exit": 0, "reason": "",
                  "max_excursion_m": 0.0421}
    crash = load_flight_record(2, "step", 1, _fly_json("crashed", 0.9),
                               "fxt fly: error: vehicle reported a crash\n")
    assert crash["outcome"] == "crashed" and crash["reason"] == "vehicle reported a crash"
    abort = load_flight_record(3, "paper-30g", 1, _fly_json("failed", 0.2),
                               "x\nfxt fly: error: produce stalled 155 ms > 100 ms\n")
    assert abort["outcome"] == "failed" and abort["reason"] == "produce stalled 155 ms > 100 ms"
    refused = load_flight_record(4, "step", 1, "", "fxt fly: error: no thrust scale: MPC_THR_HOVER = None\n")
    assert refused["outcome"] == "refused" and refused["max_excursion_m"] is None
    assert "no thrust scale" in refused["reason"]
    timeout = load_flight_record(5, "step", None, "not json", "")
    assert timeout["outcome"] == "timeout" and timeout["max_excursion_m"] is None
    # the step scenario's error is its 0.5 m step by design: its excursion is the overshoot beyond it
    step = load_flight_record(6, "step", 0, json.dumps({"outcome": "ok", "altitude": {"max_abs_m": 0.5,
                                                                                      "overshoot_pct": 1.2}}), "")
    assert step["max_excursion_m"] == pytest.approx(0.006)


def test_load_totals_and_table():
    from gcs.bench import aggregate_load, format_load_flights, format_table, load_flight_record

    records = [load_flight_record(1, "paper-30g", 0, _fly_json("ok", 0.03), "", hogs=3),
               load_flight_record(2, "step", 1, _fly_json("crashed", 0.7), "fxt fly: error: vehicle reported a crash",
                                  hogs=3),
               load_flight_record(3, "paper-30g", 1, _fly_json("failed", 0.2), "fxt fly: error: link lost", hogs=3),
               load_flight_record(4, "step", 1, "", "fxt fly: error: no thrust scale", hogs=3),
               load_flight_record(5, "step", None, "", "", hogs=3)]
    totals = aggregate_load(records)
    assert totals == {"load_flights": 5, "load_ok": 1, "load_crashes": 1, "load_aborts": 2, "load_refused": 1,
                      "load_max_excursion_m": 0.7, "load_idle_excursion_m": None, "load_cost_max_m": None}
    assert aggregate_load([])["load_max_excursion_m"] is None
    table = format_load_flights(records)
    lines = table.splitlines()
    assert len(lines) == 6 and "abort reason" in lines[0]
    assert lines[2].split()[:5] == ["2", "step", "3", "crashed", "700"] and lines[2].endswith("vehicle reported a crash")
    assert lines[4].split()[4] == "-"  # no excursion from a refused flight
    full = format_table({"load_per_flight": records, "load_hogs": 3, **totals})
    assert table in full and "load_crashes" in full


def test_load_cost_is_measured_against_the_idle_flight_of_the_same_scenario():
    from gcs.bench import aggregate_load, format_load_flights, load_flight_record

    def step_json(overshoot_pct):
        return json.dumps({"outcome": "ok", "altitude": {"max_abs_m": 0.5, "overshoot_pct": overshoot_pct}})

    records = [load_flight_record(1, "paper-30g", 0, _fly_json("ok", 0.004), ""),
               load_flight_record(2, "step", 0, step_json(12.0), ""),  # 60 mm idle: the step's own overshoot
               load_flight_record(3, "paper-30g", 0, _fly_json("ok", 0.009), "", hogs=3),
               load_flight_record(4, "step", 0, step_json(12.4), "", hogs=3)]
    totals = aggregate_load(records)
    assert totals["load_flights"] == 2 and totals["load_ok"] == 2  # the idle flights are not load flights
    assert totals["load_max_excursion_m"] == pytest.approx(0.062)
    assert totals["load_idle_excursion_m"] == pytest.approx({"paper-30g": 0.004, "step": 0.060})
    assert totals["load_cost_max_m"] == pytest.approx(0.005)  # paper-30g: 9 - 4 mm; step: 62 - 60 mm
    lines = format_load_flights(records).splitlines()
    assert lines[1].split()[2] == "0" and lines[1].split()[5] == "-"  # an idle flight has no cost
    assert lines[4].split()[5] == "+2"


def test_load_flags_are_checked():
    proc = subprocess.run([sys.executable, "-m", "gcs", "bench", "--only", "load", "--load-flights", "0"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--load-flights" in proc.stderr


def test_core_figures_are_printed_side_by_side_with_the_speed_up():
    from gcs.bench import format_table

    table = format_table({"core_reference": "the same kernels interpreted", "core_physics_step_us": 0.5,
                          "core_physics_step_us_before": 10.0, "core_sim_rtf": 200.0, "core_sim_rtf_before": 50.0,
                          "core_batch_vehicles": 1024, "machine": "x"})
    lines = table.splitlines()
    assert "now beside the same kernels interpreted" in lines[1]
    assert any(line.split()[:1] == ["physics_step_us"] and line.endswith("20.0x") for line in lines)
    assert any(line.split()[:1] == ["sim_rtf"] and line.endswith("4.0x") for line in lines)


def test_core_sim_figures_time_the_compiled_and_the_stepped_loop_in_one_run():
    """fxt bench --only core reports the compiled closed loop's real-time factor beside the
    per-period loop's, measured alternately in the same process (figures, not assertions on speed)."""
    from gcs.bench import format_table
    from gcs.bench_core import sim_figures

    fig = sim_figures(quick=True)
    assert set(fig) == {"sim_rtf", "sim_rtf_stepped", "sim_compiled_over_stepped"}
    assert all(v > 0 for v in fig.values())
    table = format_table({"core_reference": "r", **{f"core_{k}": v for k, v in fig.items()},
                          "core_sim_rtf_stepped_before": fig["sim_rtf_stepped"] / 2})
    assert any(line.split()[:1] == ["sim_rtf_stepped"] and line.endswith("2.0x") for line in table.splitlines())

"""`fxt simulate`: the in-process closed loop, its JSON, its CSV, and its command line."""

import json
import math
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from gcs.cli.main import main
from gcs.control_log import read_csv
from gcs.scenarios import builtin_names, load_scenario
from gcs.simulate import run_simulation


def _run_cli(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def paper30(tmp_path_factory):
    csv_path = tmp_path_factory.mktemp("p30") / "run.csv"
    result = run_simulation(load_scenario("paper-30g"), csv_path=str(csv_path))
    return result, csv_path


def test_paper_30g_default_controller_flies_with_zero_steady_state_error(paper30):
    result, _ = paper30
    summary = result.summary()
    assert summary["outcome"] == "ok"
    assert summary["controller"] == "fxt"
    assert summary["payload_g"] == 30.0
    assert abs(summary["altitude"]["sse_m"]) < 0.005
    assert summary["altitude"]["rms_m"] < 0.02
    assert summary["yaw"]["rms_deg"] < 2.0
    assert summary["bounds"]["condition_ok"] is True
    # T* for 30 g with the default gains, control-spec §4(b)
    assert summary["bounds"]["t_star_s"] == pytest.approx(1.12, abs=0.01)
    assert summary["bounds"]["eq13_s"] == pytest.approx(6.36, abs=0.01)


def test_json_agrees_with_a_hand_check_of_the_csv(paper30):
    result, csv_path = paper30
    cols = read_csv(csv_path)
    t = cols["t_s"]
    assert len(t) == len(result.columns["t_s"]) == 5000
    assert np.allclose(np.diff(t), 0.005)
    sel = t >= 3.0
    e_h = cols["h_m"][sel] - cols["h_ref_m"][sel]
    assert np.allclose(e_h, cols["e_h_m"][sel], atol=1e-9)
    alt = result.summary()["altitude"]
    assert alt["rms_m"] == pytest.approx(math.sqrt(np.mean(e_h**2)), rel=1e-3)
    assert alt["max_abs_m"] == pytest.approx(np.max(np.abs(e_h)), rel=1e-6)
    last = t >= t[-1] - 2.0
    assert alt["sse_m"] == pytest.approx(np.mean(cols["e_h_m"][last]), abs=1e-6)
    thrust = cols["thrust_n"][sel]
    tv = np.sum(np.abs(np.diff(thrust))) / (t[sel][-1] - t[sel][0])
    assert result.summary()["thrust_tv_n_per_s"] == pytest.approx(tv, rel=0.05)
    # the payload was on board from take-off and logged
    assert np.all(cols["payload_g"] == 30.0)


def test_literal_sgn_chatters_at_least_ten_times_more_than_the_boundary_layer(paper30):
    sat_tv = paper30[0].summary()["thrust_tv_n_per_s"]
    sgn = run_simulation(load_scenario("paper-30g"), controller="fxt-sgn").summary()
    # it completes, but the verdict calls the chattering what it is (issue 16: no "ok" for a cycle)
    assert sgn["failure"] is None and sgn["outcome"] == "degraded"
    assert any(r.startswith("thrust limit cycle") for r in sgn["reasons"]), sgn["reasons"]
    assert sgn["thrust_tv_n_per_s"] >= 10.0 * sat_tv
    assert paper30[0].summary()["outcome"] == "ok" and paper30[0].summary()["reasons"] == []


@pytest.mark.parametrize("name", builtin_names())
def test_every_builtin_scenario_flies_ok_with_the_default_controller(name):
    scenario = load_scenario(name)
    result = run_simulation(replace(scenario, duration_s=min(scenario.duration_s, 12.0)))
    alt = result.summary()["altitude"]
    assert result.outcome == "ok", result.summary()
    assert result.summary()["outcome"] == "ok", result.summary()["reasons"]  # the quality verdict too
    assert abs(alt["sse_m"]) < 0.005
    assert alt["rms_m"] < 0.15


@pytest.mark.parametrize("controller", ["fxt", "fxt-sgn", "fxt-sigmoid", "pid", "pid-matched"])
@pytest.mark.parametrize("setpoint", ["attitude", "torque"])
def test_every_controller_and_setpoint_mode_tracks_the_step(controller, setpoint):
    result = run_simulation(load_scenario("step"), controller=controller, setpoint=setpoint)
    alt = result.summary()["altitude"]
    assert result.outcome == "ok"
    assert alt["settle_s"] is not None and alt["settle_s"] < 3.0
    assert abs(alt["sse_m"]) < 0.005


def test_payload_attach_sags_and_recovers():
    result = run_simulation(load_scenario("payload-attach"))
    alt = result.summary()["altitude"]
    assert result.outcome == "ok"
    assert 0.002 < alt["sag_m"] < 0.1
    assert alt["recovery_s"] is not None and alt["recovery_s"] < 3.0


def test_cli_json_object_has_the_documented_keys(capsys):
    code, out, _ = _run_cli(capsys, "simulate", "--scenario", "hover", "--duration", "4", "--json")
    assert code == 0
    obj = json.loads(out)
    for key in ("scenario", "controller", "payload_g", "duration_s", "altitude", "yaw", "thrust_tv_n_per_s",
                "bounds", "outcome"):
        assert key in obj
    for key in ("rms_m", "max_abs_m", "settle_s", "overshoot_pct", "sse_m", "sag_m"):
        assert key in obj["altitude"]
    for key in ("rms_deg", "max_abs_deg", "settle_s"):
        assert key in obj["yaw"]
    for key in ("t_star_s", "eq13_s", "condition_ok"):
        assert key in obj["bounds"]
    assert obj["duration_s"] == 4.0 and obj["outcome"] == "ok"


def test_cli_payload_schedule_applies_and_is_logged(capsys, tmp_path):
    csv_path = tmp_path / "log.csv"
    code, out, _ = _run_cli(capsys, "simulate", "--scenario", "hover", "--duration", "6",
                            "--payload-schedule", "0:0,3:20", "--csv", str(csv_path), "--json")
    assert code == 0
    cols = read_csv(csv_path)
    t, payload = cols["t_s"], cols["payload_g"]
    assert np.all(payload[t < 3.0] == 0.0) and np.all(payload[t >= 3.0] == 20.0)
    assert json.loads(out)["payload_schedule"] == [[0.0, 0.0], [3.0, 20.0]]


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--scenario", "nope"], "nope"),
        (["--controller", "lqr"], "invalid choice"),
        (["--payload-g", "-5"], "must be >= 0"),
        (["--payload-g", "nan"], "must be finite"),
        (["--payload-g", "abc"], "not a number"),
        (["--payload-g", "10000"], "exceeds"),
        (["--duration", "0"], "must be > 0"),
        (["--payload-schedule", "5:x"], "payload-schedule"),
        (["--setpoint", "rates"], "invalid choice"),
        (["--seed", "-1"], "must be >= 0"),
    ],
)
def test_cli_bad_values_exit_2_with_a_clear_message(argv, needle):
    proc = subprocess.run([sys.executable, "-m", "gcs", "simulate", *argv], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert needle in proc.stderr
    assert proc.stdout == ""


def test_yaw_rate_command_does_not_wind_up_while_thrust_saturates():
    """A raw 0.5 m step with 30 g saturates thrust, so the mixer has no yaw authority for a while; the
    integrated yaw-rate command stays within a band of the measured rate (tracking anti-windup) instead
    of winding up to > 120 deg/s and throwing the heading 8 deg off."""
    scenario = replace(load_scenario("step"), payload_schedule=((0.0, 30.0),))
    cols = run_simulation(scenario).columns
    assert np.max(cols["thrust_saturated"]) == 1.0  # the case this test is about
    assert np.degrees(np.max(np.abs(cols["e_yaw_rad"]))) < 4.0

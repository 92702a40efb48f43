"""Scenario library: built-ins, payload schedules, user files, errors; flight metrics on a synthetic log."""

import json
import math

import numpy as np
import pytest

from gcs.flight_metrics import compute_flight_metrics
from gcs.scenarios import ScenarioError, builtin_names, load_scenario, parse_payload_schedule

BUILTINS = {"paper-10g", "paper-20g", "paper-30g", "hover", "step", "sine", "yaw-step", "payload-attach",
            "payload-drop", "c2-step"}


def test_all_builtins_load():
    assert BUILTINS <= set(builtin_names())
    for name in builtin_names():
        s = load_scenario(name)
        assert s.name == name
        assert s.duration_s > s.metrics_from_s >= 0
        r = s.references.sample(s.duration_s)
        assert all(math.isfinite(v) for ax in (r.x, r.y, r.h, r.yaw) for v in ax)


@pytest.mark.parametrize("g", [10, 20, 30])
def test_paper_scenarios(g):
    s = load_scenario(f"paper-{g}g")
    assert s.start == "ground" and s.duration_s == 25.0 and s.metrics_from_s == 3.0
    assert s.payload_g_at(0.0) == g and s.payload_g_at(24.0) == g
    ref = s.references
    assert ref.sample(0.0).h.pos == 0.0
    assert ref.sample(1.5).h.pos == pytest.approx(0.5)
    assert ref.sample(3.0).h.pos == pytest.approx(1.0)
    assert ref.sample(10.5).h.pos == pytest.approx(1.2)  # 1 + 0.2 sin(2 pi 0.1 * 2.5)
    # the 1 s C2 taper at each end of the sine: back to 1.0 m, at rest, from 20 s
    assert ref.sample(22.0).h == pytest.approx((1.0, 0.0, 0.0))
    assert ref.sample(8.0).h == pytest.approx((1.0, 0.0, 0.0))
    assert ref.sample(6.0).yaw.pos == pytest.approx(math.radians(22.5))
    assert ref.sample(10.0).yaw.pos == pytest.approx(math.radians(45))
    assert ref.sample(17.0).yaw.pos == pytest.approx(0.0, abs=1e-12)
    assert ref.sample(12.0).x.pos == 0.0 and ref.sample(12.0).y.pos == 0.0
    assert s.step_event("h").to_value == 1.0
    assert s.step_event("yaw").to_value == pytest.approx(math.pi / 4)
    assert s.payload_event_t_s is None


def test_other_builtins_values():
    step = load_scenario("step")
    assert step.start == "air" and step.initial_altitude_m == 0.5
    assert step.references.sample(4.999).h.pos == 0.5 and step.references.sample(5.0).h.pos == 1.0
    sine = load_scenario("sine")
    assert sine.references.sample(1.25).h.pos == pytest.approx(1.3)  # 1 + 0.3 sin(0.4 pi 1.25)
    assert load_scenario("yaw-step").references.sample(6.0).yaw.pos == 0.5
    att, drop = load_scenario("payload-attach"), load_scenario("payload-drop")
    assert (att.payload_g_at(4.9), att.payload_g_at(5.0)) == (0.0, 30.0)
    assert (drop.payload_g_at(0.0), drop.payload_g_at(5.1)) == (30.0, 0.0)
    assert att.payload_event_t_s == 5.0
    c2 = load_scenario("c2-step")
    assert c2.references.sample(5.6).h.pos == pytest.approx(0.75)


def test_parse_payload_schedule():
    assert parse_payload_schedule("0:10,5:30") == ((0.0, 10.0), (5.0, 30.0))
    assert parse_payload_schedule("20") == ((0.0, 20.0),)
    for bad, msg in (("0:10,abc", "bad entry"), ("0:x", "bad number"), ("5:-3", "negative"),
                     ("0:nan", "non-finite"), ("5:10,2:0", "increase"), ("", "expected"), ("1:2:3", "bad entry")):
        with pytest.raises(ScenarioError, match=msg):
            parse_payload_schedule(bad)


def test_user_json_file_loads(tmp_path):
    spec = {
        "description": "climb with waypoints", "duration_s": 12, "start": "air", "metrics_from_s": 1,
        "payload_schedule": [[0, 0], [4, 15]],
        "references": {"h": {"initial": 0.8, "segments": [{"type": "waypoints", "points": [[1, 0.8], [3, 1.4]]}]},
                       "yaw": {"deg": True, "segments": [{"type": "step", "t": 6, "to": 30}]}},
        "step_event": {"axis": "yaw", "t_s": 6, "from": 0, "to": 30, "deg": True},
        "payload_event_t_s": 4,
    }
    p = tmp_path / "climb.json"
    p.write_text(json.dumps(spec))
    s = load_scenario(str(p))
    assert s.name == "climb"
    assert s.references.sample(5.0).h.pos == pytest.approx(1.4)
    assert s.payload_g_at(4.5) == 15.0
    assert s.step_event("yaw").to_value == pytest.approx(math.radians(30))


@pytest.mark.parametrize("patch, msg", [
    ({"duration_s": -1}, "duration_s"),
    ({"start": "water"}, "start"),
    ({"colour": "red"}, "unknown key 'colour'"),
    ({"payload_schedule": [[0, 10], [0, 20]]}, "increase"),
    ({"references": {"h": {"segments": [{"type": "quintic", "t0": 2, "t1": 1, "to": 1}]}}}, r"references\.h\.segments\[0\]\.t1"),
    ({"references": {"z": 1.0}}, r"references\.z"),
    ({"references": {"h": 0.0}}, "h\\(0\\) > 0"),
    ({"step_events": [{"axis": "roll", "t_s": 1, "from": 0, "to": 1}]}, "axis"),
    ({"metrics_from_s": 99}, "metrics_from_s"),
])
def test_bad_files_give_clear_errors(tmp_path, patch, msg):
    spec = {"name": "x", "duration_s": 10, "start": "air", "references": {"h": 1.0}}
    spec.update(patch)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(spec))
    with pytest.raises(ScenarioError, match=msg) as info:
        load_scenario(p)
    assert str(p) in str(info.value)


def test_unknown_name_lists_available_and_file_errors(tmp_path):
    with pytest.raises(ScenarioError, match="available: .*paper-10g"):
        load_scenario("papr-10g")
    with pytest.raises(ScenarioError, match="not found"):
        load_scenario(str(tmp_path / "missing.json"))
    p = tmp_path / "broken.json"
    p.write_text('{"duration_s": 10,')
    with pytest.raises(ScenarioError, match="invalid JSON at line 1"):
        load_scenario(p)
    assert issubclass(ScenarioError, ValueError)


def synthetic_log(scenario, dt=0.005, tau=0.3):
    """A first-order follower of the reference (lag tau) plus a payload sag; enough to check wiring."""
    t = np.arange(0.0, scenario.duration_s + dt / 2, dt)
    ref = [scenario.references.sample(float(x)) for x in t]
    h_ref = np.array([r.h.pos for r in ref])
    yaw_ref = np.array([r.yaw.pos for r in ref])
    h = np.empty_like(t)
    yaw = np.empty_like(t)
    h[0], yaw[0] = h_ref[0], yaw_ref[0]
    a = dt / tau
    for k in range(1, t.size):
        h[k] = h[k - 1] + a * (h_ref[k - 1] - h[k - 1])
        yaw[k] = yaw[k - 1] + a * (yaw_ref[k - 1] - yaw[k - 1])
    z = np.zeros_like(t)
    thrust = 0.68 + 0.01 * np.sin(2 * math.pi * 10 * t)
    return {
        "t_s": t, "h_ref_m": h_ref, "h_m": h, "e_h_m": h - h_ref, "yaw_ref_rad": yaw_ref, "yaw_rad": yaw,
        "e_yaw_rad": yaw - yaw_ref, "x_ref_m": z, "x_m": z + 0.01, "y_ref_m": z, "y_m": z, "e_x_m": z + 0.01,
        "e_y_m": z, "s_h": (h - h_ref) * 10, "s_yaw": z, "thrust_n": thrust, "thrust_norm": thrust / 1.31,
        "torque_yaw_nm": z, "yaw_rate_sp_rad_s": z, "thrust_saturated": (t < 4.0).astype(float),
        "yaw_saturated": z, "payload_g": np.array([scenario.payload_g_at(float(x)) for x in t]),
    }


def test_flight_metrics_on_step_scenario():
    s = load_scenario("step")
    m = compute_flight_metrics(synthetic_log(s), s)
    assert set(m) == {"altitude", "yaw", "position", "thrust_tv_n_per_s", "torque_yaw_tv_nm_per_s",
                      "thrust_hf_power_frac", "thrust_saturation_duty", "reaching_time_s", "metrics_from_s",
                      "oscillation"}
    assert set(m["oscillation"]) == {"thrust_hz", "thrust_amplitude_norm", "yaw_hz", "yaw_amplitude_deg"}
    alt = m["altitude"]
    assert set(alt) == {"rms_m", "max_abs_m", "iae", "ise", "itae", "settle_s", "overshoot_pct", "sse_m",
                        "sag_m", "recovery_s"}
    assert alt["settle_s"] == pytest.approx(0.3 * math.log(50), abs=0.01)  # first-order follower
    assert alt["overshoot_pct"] == 0.0
    assert alt["iae"] == pytest.approx(0.5 * 0.3, rel=0.02)  # int of 0.5 exp(-t/tau)
    assert alt["max_abs_m"] == pytest.approx(0.5, abs=1e-9)
    assert alt["sag_m"] is None and alt["recovery_s"] is None
    assert m["position"]["xy_rms_m"] == pytest.approx(0.01)
    assert m["thrust_hf_power_frac"] == pytest.approx(1.0, abs=1e-3)
    assert m["thrust_tv_n_per_s"] == pytest.approx(0.4, rel=0.01)
    assert m["thrust_saturation_duty"] == 0.0  # saturation only before metrics_from (5 s)
    assert m["reaching_time_s"] == pytest.approx(0.3 * math.log(0.5 * 10 / 0.3125), abs=0.01)
    assert m["yaw"]["settle_s"] is None and m["metrics_from_s"] == 5.0
    json.dumps(m, allow_nan=False)  # JSON clean


def test_flight_metrics_paper_and_payload():
    s = load_scenario("paper-10g")
    m = compute_flight_metrics(synthetic_log(s), s)
    assert m["yaw"]["settle_s"] is not None and m["yaw"]["settle_s"] > 2.0  # quintic over 5-7 s plus lag
    assert m["altitude"]["settle_s"] is not None
    att = load_scenario("payload-attach")
    log = synthetic_log(att)
    t = log["t_s"]
    log["e_h_m"] = np.where(t < 5.0, 0.0, -0.0134 * np.exp(-(t - 5.0) / 0.2))
    m = compute_flight_metrics(log, att)
    assert m["altitude"]["sag_m"] == pytest.approx(0.0134, rel=1e-6)
    assert m["altitude"]["recovery_s"] == pytest.approx(0.2 * math.log(1.34), abs=1e-3)
    partial = {k: log[k] for k in ("t_s", "e_h_m", "h_m")}
    m = compute_flight_metrics(partial, att)
    assert m["thrust_tv_n_per_s"] is None and m["position"]["xy_rms_m"] is None
    json.dumps(m, allow_nan=False)


# ------------------------------------------------------------------------------------------------
# Flight envelope and bounded parsing (issue 11)
# ------------------------------------------------------------------------------------------------

USER = {"name": "mine", "duration_s": 15.0, "start": "air", "references": {"h": 1.0}}


def _write(tmp_path, obj_or_text) -> str:
    path = tmp_path / "mine.json"
    path.write_text(obj_or_text if isinstance(obj_or_text, str) else json.dumps(obj_or_text))
    return str(path)


@pytest.mark.parametrize("refs, needle", [
    ({"h": 1.0, "x": 1e6}, "radius_m = 20"),
    ({"h": -1.0}, "h_min_m = 0"),
    ({"h": 1e9}, "h_max_m = 10"),
    ({"h": {"initial": 0.5, "segments": [{"type": "ramp", "t0": 1, "t1": 1.1, "to": 3.0}]}}, "vz_max_m_s = 3"),
    ({"h": 1.0, "y": {"initial": 0, "segments": [{"type": "ramp", "t0": 1, "t1": 2, "to": 10}]}}, "vxy_max_m_s = 5"),
    ({"h": 1.0, "x": {"initial": 0, "segments": [{"type": "quintic", "t0": 1, "t1": 2, "to": 2}]}}, "tilt_max_rad"),
])
def test_references_outside_the_envelope_are_refused_naming_the_field_and_limit(tmp_path, refs, needle):
    with pytest.raises(ScenarioError) as info:
        load_scenario(_write(tmp_path, {**USER, "start": "ground", "references": refs}))
    assert needle in str(info.value) and "references." in str(info.value) and "mine.json" in str(info.value)


def test_an_air_start_must_be_reachable_by_its_take_off_climb(tmp_path):
    from gcs.flight.segments import TAKEOFF_S, takeoff_scenario
    from gcs.scenarios import AIR_START_CLIMB_S

    assert TAKEOFF_S == AIR_START_CLIMB_S
    ok = load_scenario(_write(tmp_path, {**USER, "references": {"h": 4.5}}))
    takeoff_scenario(ok)  # the climb the flight builds passes the envelope too
    with pytest.raises(ScenarioError, match="climb at up to 3.125 m/s > vz_max_m_s = 3"):
        load_scenario(_write(tmp_path, {**USER, "references": {"h": 5.0}}))


def test_a_custom_envelope_is_applied_by_the_loader(tmp_path):
    from controllers.envelope import FlightEnvelope

    path = _write(tmp_path, {**USER, "references": {"h": 12.0}})
    custom = FlightEnvelope(h_max_m=15.0, vz_max_m_s=8.0)
    assert load_scenario(path, envelope=custom).initial_altitude_m == 12.0
    with pytest.raises(ScenarioError, match="h_max_m = 10"):
        load_scenario(path)


def test_a_ground_start_at_zero_altitude_is_inside():
    assert load_scenario("paper-30g").references.h.sample(0.0).pos == 0.0  # loads: h_ref >= 0 is allowed


def test_deep_nesting_is_a_clear_error_not_a_recursion_error(tmp_path):
    for text in ["[" * 100_000, '{"a": ' * 100_000, json.dumps({**USER, "description": "[" * 100_000})[:-1] + "[]}"]:
        path = _write(tmp_path, text)
        with pytest.raises(ScenarioError, match="nested deeper than 32|JSON"):
            load_scenario(path)
    # brackets inside strings do not count
    assert load_scenario(_write(tmp_path, {**USER, "description": "[[[" * 1000 + '\\"'})).name == "mine"


def test_an_oversized_file_is_refused_before_parsing(tmp_path):
    from gcs.scenarios import MAX_FILE_BYTES

    path = _write(tmp_path, json.dumps(USER)[:-1] + ', "description": "' + "x" * MAX_FILE_BYTES + '"}')
    with pytest.raises(ScenarioError, match="larger than"):
        load_scenario(path)


@pytest.mark.parametrize("command", [["simulate"], ["fly", "--sim"]])
@pytest.mark.parametrize("content", [json.dumps({**USER, "references": {"h": 1.0, "x": 1e6}}), "[" * 100_000])
def test_the_cli_exits_2_on_such_files(tmp_path, capsys, command, content):
    import gcs.cli.main as cli

    path = _write(tmp_path, content)
    try:
        code = cli.main([*command, "--scenario", path])
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and "mine.json" in err and "Traceback" not in err, err

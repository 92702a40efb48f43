"""Bad input everywhere a user types something: CLI flags, parameter values, the payload field, config files.

Each must give a clear error (naming what was wrong) and change nothing: exit status 2 and no log
directory or timestamp file created for the CLI; no PARAM_SET on the wire for values refused locally; for
values only the vehicle can refuse, the vehicle's value read back unchanged (mavlink-notes part 2 §5.19).
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import socket

import pytest

import gcs.cli.main as cli
from gcs.scenarios import ScenarioError, load_scenario
from link.session import ParamRejected, ParamTimeout, VehicleSession
from link.transport import mavlink
from sim_vehicle.mavlink_server import SimServer, SimServerConfig

PARAM_SET_ID = 23


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_cli(argv: list[str], capsys) -> tuple[int, str]:
    try:
        code = cli.main(argv)
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    return code, err


# ------------------------------------------------------------------------------------------------
# CLI flags
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("flags, needle", [
    (["--rate", "abc"], "--rate"),
    (["--rate", "0"], "--rate"),
    (["--rate", "333"], "--rate must divide 1000"),
    (["--duration", "-1"], "--duration"),
    (["--duration", "nan"], "--duration"),
    (["--payload-g", "-5"], "--payload-g"),
    (["--payload-g", "10000"], "limit"),
    (["--payload-g", "nan"], "--payload-g"),
    (["--payload-g", "abc"], "--payload-g"),
    (["--payload-schedule", "0:10,5:abc"], "--payload-schedule"),
    (["--controller", "lqr"], "--controller"),
    (["--scenario", "no-such-scenario"], "no-such-scenario"),
    (["--connect", "bogus:1"], "--connect"),
    (["--connect", "udpout:127.0.0.1"], "--connect"),
    (["--signing-key-file", "/nonexistent/fxt.key"], "--signing-key-file"),
    (["--vehicle-timeout", "0"], "--vehicle-timeout"),
])
def test_fxt_fly_bad_flags_exit_2_with_a_clear_message_and_touch_nothing(flags, needle, capsys, tmp_path):
    log_dir = tmp_path / "logs"
    argv = ["fly", "--log", str(log_dir)] + flags
    if "--connect" not in flags:
        argv.append("--sim")
    code, err = run_cli(argv, capsys)
    assert code == 2, err
    assert needle in err, err
    assert "Traceback" not in err
    assert not log_dir.exists()


def test_fxt_fly_malformed_signing_key_files(capsys, tmp_path):
    for name, content in [("short.key", b"abcd"), ("bad-hex.key", b"zz" * 32), ("long.key", b"\x01" * 33),
                          ("empty.key", b"")]:
        key = tmp_path / name
        key.write_bytes(content)
        code, err = run_cli(["fly", "--sim", "--signing-key-file", str(key)], capsys)
        assert code == 2 and "--signing-key-file" in err and "64 hex characters or 32 raw bytes" in err, err
        assert key.read_bytes() == content  # the file is left alone
        assert not (tmp_path / (name + ".gcs-timestamp")).exists()  # and no timestamp file appears


def _log_path(kind: str, tmp_path) -> str:
    plain = tmp_path / "a-file"
    plain.write_text("keep me")
    if kind == "file":
        return str(plain)
    if kind == "under-file":
        return str(plain / "logs")
    if kind == "proc":
        return "/proc/fxt-logs"
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    # root ignores the mode bits: a read-only mount (sysfs) is the read-only directory it cannot write in
    return str(ro / "logs") if os.geteuid() != 0 else "/sys/fxt-logs"


@pytest.mark.parametrize("command", [["fly", "--sim"], ["tui", "--sim"]])
@pytest.mark.parametrize("kind", ["file", "under-file", "proc", "read-only"])
def test_a_log_dir_that_cannot_be_one_is_a_usage_error_naming_it(kind, command, capsys, tmp_path, monkeypatch):
    import gcs.flight.launch as launch

    def no_connect(*a, **k):
        raise AssertionError("connected before checking --log")

    monkeypatch.setattr(launch, "VehicleSession", no_connect)
    path = _log_path(kind, tmp_path)
    code, err = run_cli([*command, "--log", path], capsys)
    assert code == 2, err
    assert f"--log {path}" in err and "udpin" not in err and "Traceback" not in err, err
    assert (tmp_path / "a-file").read_text() == "keep me"
    assert not os.path.exists(path) or kind == "file"


@pytest.mark.parametrize("flags, needle", [
    (["--payload-g", "-5"], "--payload-g"),
    (["--payload-g", "10000"], "--payload-g"),
    (["--payload-g", "nan"], "--payload-g"),
    (["--payload-g", "abc"], "--payload-g"),
    (["--rate", "333"], "--rate"),
    (["--mavlink", "udpout:nohost"], "--mavlink"),
    (["--wind", "99,0"], "--wind"),
    (["--noise", "-1"], "--noise"),
    (["--speed", "0"], "--speed"),
])
def test_fxt_sim_bad_flags_exit_2(flags, needle, capsys):
    code, err = run_cli(["sim", "--quiet"] + flags, capsys)
    assert code == 2, err
    assert needle in err and "Traceback" not in err, err


def test_fxt_sim_malformed_signing_key_exits_2(capsys, tmp_path):
    key = tmp_path / "k"
    key.write_text("not a key")
    code, err = run_cli(["sim", "--quiet", "--signing-key", str(key)], capsys)
    assert code == 2 and "signing" in err and "64 hex characters" in err, err


@pytest.mark.parametrize("flags, needle", [
    (["--listen", "127.0.0.1", "--target", "127.0.0.1:14540"], "--listen"),
    (["--listen", "127.0.0.1:0", "--target", "127.0.0.1:0"], "--target"),
    (["--listen", "127.0.0.1:0", "--target", "127.0.0.1:9", "--both", "loss=abc"], "--both"),
    (["--listen", "127.0.0.1:0", "--target", "127.0.0.1:9", "--to-target", "jitter=-5"], "--to-target"),
    (["--listen", "127.0.0.1:0", "--target", "127.0.0.1:9", "--duration", "nan"], "--duration"),
])
def test_fxt_proxy_bad_flags_exit_2(flags, needle, capsys):
    from gcs.cli.proxy import main

    code = main(flags)
    err = capsys.readouterr().err
    assert code == 2 and needle in err, err


# ------------------------------------------------------------------------------------------------
# Malformed config files (scenarios)
# ------------------------------------------------------------------------------------------------

GOOD = {"name": "mine", "duration_s": 5.0, "start": "ground", "references": {"h": 1.0}}


@pytest.mark.parametrize("content, needle", [
    ("{not json", "JSON"),
    ("[1, 2]", "JSON object"),
    (json.dumps({**GOOD, "duration_s": "abc"}), "duration_s"),
    (json.dumps({**GOOD, "duration_s": -1}), "duration_s"),
    ('{"name": "mine", "duration_s": NaN, "start": "ground", "references": {"h": 1.0}}', "duration_s"),
    (json.dumps({**GOOD, "start": "sky"}), "start"),
    (json.dumps({**GOOD, "bogus": 1}), "bogus"),
    (json.dumps({k: v for k, v in GOOD.items() if k != "references"}), "references"),
    (json.dumps({**GOOD, "payload_schedule": [[0, -5]]}), "payload"),
    (json.dumps({**GOOD, "references": {"h": {"initial": 0, "segments": [{"type": "warp"}]}}}), "warp"),
])
def test_malformed_scenario_files_are_clear_errors_and_left_alone(content, needle, capsys, tmp_path):
    path = tmp_path / "mine.json"
    path.write_text(content)
    with pytest.raises(ScenarioError) as info:
        load_scenario(str(path))
    assert needle.lower() in str(info.value).lower(), str(info.value)
    log_dir = tmp_path / "logs"
    for sub in (["simulate"], ["fly", "--sim", "--log", str(log_dir)]):
        code, err = run_cli([*sub, "--scenario", str(path)], capsys)
        assert code == 2 and "mine.json" in err and "Traceback" not in err, err
    assert path.read_text() == content and not log_dir.exists()


# ------------------------------------------------------------------------------------------------
# Parameter values against the emulator (read back to prove nothing changed)
# ------------------------------------------------------------------------------------------------


@pytest.fixture
async def vehicle():
    gport = free_udp_port()
    session = VehicleSession(f"udpin:127.0.0.1:{gport}")
    await session.start()  # listening first: the vehicle's first HEARTBEAT finds it
    server = SimServer(SimServerConfig(mavlink_url=f"udpout:127.0.0.1:{gport}", payload_kg=0.010))
    await server.start()
    await session.wait_vehicle(5.0)
    sets: list[bytes] = []
    server.links[0].ep.tap = lambda is_tx, f: sets.append(f) if not is_tx and f[7] == PARAM_SET_ID else None
    try:
        yield server, session, sets
    finally:
        await session.close()
        await server.stop()


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, "abc", "20", None, True, [20]])
async def test_payload_values_refused_locally_send_nothing(vehicle, value):
    server, session, sets = vehicle
    with pytest.raises(ValueError, match="SIM_PAYLOAD_G"):
        await session.param_set("SIM_PAYLOAD_G", value)
    with pytest.raises(ValueError):
        session.send_param_set_nowait("SIM_PAYLOAD_G", value)
    await asyncio.sleep(0.05)
    assert sets == []  # no PARAM_SET reached the vehicle
    assert await session.param_get("SIM_PAYLOAD_G") == pytest.approx(10.0)
    assert server.vehicle.payload_kg == pytest.approx(0.010)


@pytest.mark.parametrize("grams", [-5.0, 10_000.0])  # -5 g; 10 kg, far above the 69 g vehicle's limit
async def test_payload_out_of_range_rejected_by_the_vehicle_and_unchanged(vehicle, grams):
    server, session, sets = vehicle
    with pytest.raises(ParamRejected) as info:
        await session.param_set("SIM_PAYLOAD_G", grams)
    assert info.value.got == pytest.approx(10.0)
    assert info.value.reason_statustext and "SIM_PAYLOAD_G" in info.value.reason_statustext
    assert session.param_rejections == 1 and "rejected" in session.state.last_flag_text
    assert await session.param_get("SIM_PAYLOAD_G") == pytest.approx(10.0)
    assert server.vehicle.payload_kg == pytest.approx(0.010)


def test_the_payload_field_validator_rejects_before_anything_is_sent():
    """The operator's payload input (dashboard and engine) goes through one validator first."""
    engine = pytest.importorskip("gcs.flight.payload")
    parse = engine.parse_payload_g
    limit = engine.max_payload_g()
    for bad, needle in [("-5", "negative"), ("10000", "limit"), ("10 kg", "not a number"), ("nan", "NaN"),
                        ("abc", "not a number"), ("", "enter"), ("inf", "finite"), (True, "number")]:
        with pytest.raises(ValueError, match=needle):
            parse(bad, limit)
    assert parse(" 20 g ", limit) == 20.0 and parse(0, limit) == 0.0


@pytest.mark.parametrize("name, value, kind", [
    ("COM_OF_LOSS_T", 100.0, ParamRejected),  # range 0.1..60 s
    ("COM_OF_LOSS_T", -1.0, ParamRejected),
    ("COM_OBL_RC_ACT", 9, ParamRejected),  # 4 = land, 5 = hold only
    ("COM_OBL_RC_ACT", 4.5, ValueError),  # an INT32 parameter: refused locally, not rounded
    ("SIM_SEED", 7, ParamRejected),  # read-only
    ("MPC_LAND_SPEED", 1e39, ValueError),  # does not fit a float32
])
async def test_other_bad_parameter_values_change_nothing(vehicle, name, value, kind):
    server, session, sets = vehicle
    before = await session.param_get(name)
    n_sets = len(sets)
    with pytest.raises(kind):
        await session.param_set(name, value)
    if kind is ValueError:
        assert len(sets) == n_sets
    assert await session.param_get(name) == before
    assert server.params.get(name) == before


async def test_bad_parameter_names(vehicle):
    server, session, sets = vehicle
    for bad in ("", "A" * 17, "NAMÉ", 42):
        with pytest.raises(ValueError):
            await session.param_set(bad, 1.0)
    with pytest.raises(ParamTimeout, match="NO_SUCH_PARAM"):  # unknown to the vehicle: bounded retries
        await session.param_set("NO_SUCH_PARAM", 1.0, timeout_s=0.2, retries=1)
    assert server.counters["param_unknown"] >= 1 and sets == []


async def test_raw_param_set_from_another_gcs_with_nan_or_garbage_is_refused(vehicle):
    """Another GCS skipping validation: NaN, Inf and an INT32 byte pattern for a REAL32 parameter."""
    server, session, _ = vehicle
    ep = session.endpoint
    for wire, ptype in [(math.nan, 9), (math.inf, 9), (-math.inf, 9), (1e38, 9), (float("nan"), 6)]:
        ep.send(mavlink.MAVLink_param_set_message(1, 1, b"SIM_PAYLOAD_G", wire, ptype))
        await asyncio.sleep(0.05)
        assert server.vehicle.payload_kg == pytest.approx(0.010)
    assert await session.param_get("SIM_PAYLOAD_G") == pytest.approx(10.0)
    assert server.counters["param_rejected"] >= 4

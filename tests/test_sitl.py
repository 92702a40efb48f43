"""Opt-in flights on the real autopilots' SITL (issue 16): ``python3 -m pytest -m sitl`` with

* ``FXT_PX4_SITL=<PX4 build>/rootfs`` (PX4 SITL with the SIH quadrotor, built as
  ../shared/reference/sitl-build.md says), and/or
* ``FXT_ARDUCOPTER=<ardupilot>/build/sitl/bin/arducopter`` (its defaults file is found beside the
  source tree, Tools/autotest/default_params/copter.parm, or set ``FXT_ARDUCOPTER_DEFAULTS``).

Each test starts the SITL itself (PX4 in a fresh working directory; ArduCopter with ``--wipe``),
flies ``fxt fly`` as a user would (a subprocess, real time, the auto profile and tuning) and asserts
the targets of issue 16; without the variables the tests skip, saying why. They take minutes (the
ArduCopter EKF needs ~40 s after boot). PX4 uses host-wide lock files (/tmp/px4_lock-0): one PX4
instance 0 at a time on a machine, and its offboard link is UDP 14540: nothing else may use it.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.sitl, pytest.mark.realtime]

PX4_ROOTFS = os.environ.get("FXT_PX4_SITL")
ARDUCOPTER = os.environ.get("FXT_ARDUCOPTER")

# Targets (issue 16), per scenario: altitude rms / max (m), yaw rms (deg), yaw-step overshoot (%),
# thrust saturated share after take-off.
TARGETS = {
    "hover": {"alt_rms": 0.005, "yaw_rms": 1.0},
    "paper-30g": {"alt_rms": 0.010, "alt_max": 0.040, "yaw_rms": 1.0},
    "yaw-step": {"yaw_overshoot": 15.0},
}


def _fly(connect: str, scenario: str, controller: str, timeout_s: float = 240.0) -> dict:
    cmd = [sys.executable, "-m", "gcs", "fly", "--connect", connect, "--scenario", scenario,
           "--controller", controller, "--json", "--accept-degraded", "--vehicle-timeout", "60"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout)


def _check(summary: dict, scenario: str) -> None:
    t = TARGETS[scenario]
    alt, yaw = summary["altitude"], summary["yaw"]
    why = json.dumps({"altitude": alt, "yaw": yaw, "reasons": summary["reasons"]})
    if "alt_rms" in t:
        assert alt["rms_m"] <= t["alt_rms"], why
    if "alt_max" in t:
        assert alt["max_abs_m"] <= t["alt_max"], why
    if "yaw_rms" in t:
        assert yaw["rms_deg"] <= t["yaw_rms"], why
    if "yaw_overshoot" in t:
        assert yaw["overshoot_pct"] is not None and yaw["overshoot_pct"] <= t["yaw_overshoot"], why
    assert summary["thrust_saturation_duty"] < 0.01, why
    assert summary["failure"] is None, why


class _Sitl:
    """A SITL process started and ended by its PID."""

    def __init__(self, argv: list[str], cwd: str, env: dict[str, str]) -> None:
        self.log = open(os.path.join(cwd, "sitl.log"), "w")
        self.proc = subprocess.Popen(argv, cwd=cwd, env=env, stdout=self.log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.log.close()


@pytest.fixture(scope="module")
def px4():
    if not PX4_ROOTFS:
        pytest.skip("set FXT_PX4_SITL=<PX4 build>/rootfs to fly PX4 SITL (SIH)")
    rootfs = Path(PX4_ROOTFS)
    build = rootfs.parent
    binary = build / "bin" / "px4"
    if not binary.exists():
        pytest.skip(f"no PX4 binary at {binary}")
    work = tempfile.mkdtemp(prefix="fxt-px4-")
    env = dict(os.environ, PX4_SIM_MODEL="sihsim_quadx", PX4_SIMULATOR="sihsim", HEADLESS="1")
    sitl = _Sitl([str(binary), "-d", "-w", work, str(build / "etc")], work, env)
    time.sleep(10.0)  # boot, EKF
    yield "udpin:0.0.0.0:14540"
    sitl.stop()
    shutil.rmtree(work, ignore_errors=True)


@pytest.fixture(scope="module")
def arducopter():
    if not ARDUCOPTER:
        pytest.skip("set FXT_ARDUCOPTER=<ardupilot>/build/sitl/bin/arducopter to fly ArduCopter SITL")
    binary = Path(ARDUCOPTER)
    defaults = os.environ.get("FXT_ARDUCOPTER_DEFAULTS") or str(
        binary.parents[3] / "Tools" / "autotest" / "default_params" / "copter.parm")
    if not binary.exists() or not os.path.exists(defaults):
        pytest.skip(f"no ArduCopter binary {binary} or defaults {defaults}")
    work = tempfile.mkdtemp(prefix="fxt-arducopter-")
    sitl = _Sitl([str(binary), "--model", "quad", "--speedup", "1", "-I0", "--wipe", "--defaults", defaults],
                 work, dict(os.environ))
    time.sleep(2.0)
    yield "tcp:127.0.0.1:5760"
    sitl.stop()
    shutil.rmtree(work, ignore_errors=True)


@pytest.mark.timeout(1800)
@pytest.mark.parametrize("controller", ["fxt", "pid"])
@pytest.mark.parametrize("scenario", ["hover", "paper-30g", "yaw-step"])
def test_px4_sitl_meets_the_targets(px4, scenario, controller):
    _check(_fly(px4, scenario, controller), scenario)


@pytest.mark.timeout(1800)
@pytest.mark.parametrize("controller", ["fxt", "pid"])
@pytest.mark.parametrize("scenario", ["hover", "paper-30g", "yaw-step"])
def test_arducopter_sitl_meets_the_targets(arducopter, scenario, controller):
    _check(_fly(arducopter, scenario, controller), scenario)

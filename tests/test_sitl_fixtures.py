"""The emulator's personalities against recorded SITL responses (issue 16: "Recorded SITL traces as
test fixtures"). The identification script (gcs/ident/script.py) flown on PX4 SITL SIH and
ArduCopter SITL (tests/fixtures/sitl/README.md) and, in process, on the emulator
(gcs/ident/emulator_run.py); both recordings go through the same analysis (gcs/ident/analysis.py).

Tolerances (emulator figure vs each SITL run's figure):
- delay (10 %): +-0.06 s; rise (10-90 %): +-35 % of the SITL figure; overshoot: +-12 points;
  final value (mean over the phase's last 0.5 s, fraction of the command): +-0.1.
- offboard loss: the mode entered (exact custom_mode) and, for ArduPilot, the altitude held
  within 0.05 m over the 4 s without setpoints.
- PX4 ATTITUDE rate when 200 Hz is asked for: +-2 Hz (SITL 124.4 Hz).

The yaw-rate step's rise is taken to 90 % of the response's own final value (both recordings
alike): on PX4 the response settles at 0.91 of the command, so the analysis's 10-90 %-of-command
rise is decided by when noise first crosses 0.9 (SITL 0.59-0.62 s, while the same emulator trace
at 0.905 crosses 0.9 only at 1.3 s); its shape matches to within 0.02 rad/s at every 0.1 s.

Figures left out, with the reason:
- PX4 offboard loss time: SITL changed mode 1.88-1.92 s after the last setpoint, COM_OF_LOSS_T
  is 1.0 s (offboardCheck.cpp: data_is_recent uses COM_OF_LOSS_T alone) and no further delay
  was found in PX4's failsafe sources read (COM_FAIL_ACT_T's Hold would have shown as a mode);
  the emulator switches after COM_OF_LOSS_T, so only the mode (AUTO.RTL) is compared.
- ArduPilot yaw steps: the ArduCopter SITL quad's own rate loop and airframe (3 kg, ATC_RAT_YAW_*,
  yaw error filter) are not modelled (no ArduCopter vehicle preset yet); on the Mambo the
  emulator's ArduPilotYaw shaping gives delay 0.20 s vs 0.31 s and a yaw-rate final of 0.98 vs
  0.60, so those figures are not asserted.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs.ident.analysis import figures, load_csv, step_figures
from gcs.ident.emulator_run import ident_config, run_emulator
from gcs.ident.script import PHASES, YAW_RATE_STEP_RAD_S

FIXTURES = Path(__file__).parent / "fixtures" / "sitl"
DELAY_TOL_S = 0.06
RISE_TOL_FRAC = 0.35
OVERSHOOT_TOL_PCT = 12.0
FINAL_TOL = 0.1
PX4_RTL = 84148224  # AUTO.RTL
AP_LAND = 9
PX4_SITL_ATT_RATE_HZ = 124.4  # px4-1/px4-2 before compaction (README.md)


def _rate_rise_to_own_final(rec) -> float | None:
    """10-90 % rise of the yaw-rate step relative to the response's own final value (s)."""
    t0, t1 = next((a, b) for n, a, b in PHASES if n == "rate_step")
    final = step_figures(rec.t_att, rec.yaw_rate, t0, t1, 0.0, YAW_RATE_STEP_RAD_S)["final"]
    return step_figures(rec.t_att, rec.yaw_rate, t0, t1, 0.0, final * YAW_RATE_STEP_RAD_S)["rise_s"]


@pytest.fixture(scope="module")
def px4_emulator():
    rec = run_emulator(ident_config("px4", "px4-sih"))
    return rec, figures(rec)


@pytest.fixture(scope="module")
def ap_emulator():
    rec = run_emulator(ident_config("ardupilot", "mambo"))
    return rec, figures(rec)


def _close(name: str, emu: float | None, sitl: float | None, tol: float) -> None:
    assert emu is not None and sitl is not None, f"{name}: emulator {emu}, SITL {sitl}"
    assert abs(emu - sitl) <= tol, f"{name}: emulator {emu:.3f} vs SITL {sitl:.3f} (tolerance {tol:.3f})"


def test_the_fixtures_are_compact_and_readable():
    for name in ("px4-1", "px4-2", "ap-1"):
        path = FIXTURES / f"{name}.csv"
        assert path.stat().st_size < 300_000
        rec = load_csv(str(path))
        assert rec.att_rate_hz <= 101.0 and rec.t_land is not None


@pytest.mark.parametrize("run", ["px4-1", "px4-2"])
def test_px4_sih_personality_matches_px4_sitl(px4_emulator, run):
    rec, emu = px4_emulator
    sitl_rec = load_csv(str(FIXTURES / f"{run}.csv"))
    sitl = figures(sitl_rec)
    ys, ye = sitl["yaw_step"], emu["yaw_step"]
    _close("yaw step delay", ye["delay_s"], ys["delay_s"], DELAY_TOL_S)
    _close("yaw step rise", ye["rise_s"], ys["rise_s"], RISE_TOL_FRAC * ys["rise_s"])
    _close("yaw step overshoot", ye["overshoot_pct"], ys["overshoot_pct"], OVERSHOOT_TOL_PCT)
    rs, re_ = sitl["yaw_rate_step"], emu["yaw_rate_step"]
    _close("yaw-rate step delay", re_["delay_s"], rs["delay_s"], DELAY_TOL_S)
    rise_s, rise_e = _rate_rise_to_own_final(sitl_rec), _rate_rise_to_own_final(rec)
    _close("yaw-rate step rise (to own final)", rise_e, rise_s, RISE_TOL_FRAC * rise_s)
    _close("yaw-rate step final", re_["final"], rs["final"], FINAL_TOL)
    assert sitl["offboard_loss"]["mode_after"] == PX4_RTL
    assert emu["offboard_loss"]["mode_after"] == PX4_RTL
    # the 200 Hz requested of PX4's strict streams arrive at PX4's quantised rate (the fixtures are
    # decimated: the full recordings' rate is in the README)
    assert emu["att_rate_hz"] == pytest.approx(PX4_SITL_ATT_RATE_HZ, abs=2.0)


def test_ardupilot_personality_matches_arducopter_sitl_on_offboard_loss(ap_emulator):
    _, emu = ap_emulator
    sitl = figures(load_csv(str(FIXTURES / "ap-1.csv")))
    # GUID_TIMEOUT: no mode change during the 4 s without setpoints; the next one is our LAND
    for f in (sitl, emu):
        assert f["offboard_loss"]["mode_after"] == AP_LAND
        assert f["offboard_loss"]["mode_change_after_s"] > 4.0
        assert abs(f["offboard_loss"]["h_change_m"]) < 0.05

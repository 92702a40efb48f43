"""The PX4-like commander: every transition, with injected sim time (no clocks, no MAVLink)."""

import math

import pytest

from link.wire.modes import px4_custom_mode as pack_custom_mode
from link.wire.modes import px4_split as unpack_custom_mode
from sim_vehicle.personality.common import CommandResult, FlightMode, LandedState, MavState, Severity
from sim_vehicle.personality.px4_commander import Commander, CommanderConfig

DT = 0.005
HOVER = 0.53


def make(**cfg):
    return Commander(CommanderConfig(hover_thrust_norm=HOVER, **cfg))


def ground(c, t, thrust=0.02):
    """One period sitting on the ground."""
    c.update(t, 0.0, 0.0, thrust, True, False)


def air(c, t, alt=1.0, vz=0.0, thrust=HOVER):
    c.update(t, alt, vz, thrust, False, False)


def stream(c, t0, t1, rate_hz=50.0):
    t = t0
    while t <= t1 + 1e-12:
        c.note_setpoint(t)
        t += 1.0 / rate_hz
    return t


def run(c, t0, t1, fn, **kw):
    """Call fn(c, t, **kw) every period over [t0, t1); returns t1."""
    n = round((t1 - t0) / DT)
    for k in range(n):
        fn(c, t0 + k * DT, **kw)
    return t0 + n * DT


def texts(c):
    return [e.text for e in c.pop_events()]


# ---- custom_mode packing ---------------------------------------------------------------------

def test_custom_mode_packing_matches_px4():
    assert FlightMode.OFFBOARD.custom_mode == 393216 == 0x00060000
    assert FlightMode.HOLD.custom_mode == 50593792 == 0x03040000
    assert FlightMode.TAKEOFF.custom_mode == pack_custom_mode(4, 2) == 0x02040000
    assert FlightMode.LAND.custom_mode == pack_custom_mode(4, 6)
    assert unpack_custom_mode(0x06040000) == (4, 6)
    for mode in FlightMode:
        assert FlightMode.from_custom_mode(mode.custom_mode) is mode


def test_mode_from_do_set_mode_params():
    assert FlightMode.from_main_sub(6, 0) is FlightMode.OFFBOARD
    assert FlightMode.from_main_sub(6, math.nan) is FlightMode.OFFBOARD  # sub ignored for non-AUTO
    assert FlightMode.from_main_sub(4, 3) is FlightMode.HOLD
    assert FlightMode.from_main_sub(4, 6) is FlightMode.LAND
    assert FlightMode.from_main_sub(4, 2) is FlightMode.TAKEOFF
    assert FlightMode.from_main_sub(4, 4) is FlightMode.MISSION
    assert FlightMode.from_main_sub(3, 0) is FlightMode.POSCTL
    assert FlightMode.from_main_sub(2, 0) is FlightMode.ALTCTL
    assert FlightMode.from_main_sub(1, 0) is None  # MANUAL: not flown
    assert FlightMode.from_main_sub(math.nan, 0) is None
    assert FlightMode.from_main_sub(6.5, 0) is None
    with pytest.raises(ValueError):
        pack_custom_mode(256, 0)


def test_boot_state():
    c = make()
    assert not c.armed and c.mode is FlightMode.HOLD and c.landed
    assert c.landed_state is LandedState.ON_GROUND and c.mav_state is MavState.STANDBY


def test_config_validation():
    with pytest.raises(ValueError):
        CommanderConfig(offboard_loss_timeout_s=math.nan)
    with pytest.raises(ValueError):
        CommanderConfig(offboard_loss_timeout_s=0.0)
    with pytest.raises(ValueError):
        CommanderConfig(offboard_loss_action=1)
    with pytest.raises(ValueError):
        CommanderConfig(hover_thrust_norm=1.2)
    with pytest.raises(ValueError):
        CommanderConfig(landed_s=-0.1)


# ---- arming ----------------------------------------------------------------------------------

def test_arm_and_disarm_on_ground():
    c = make()
    ground(c, 0.0)
    assert c.request_arm(0.0, True).accepted
    assert c.armed and c.mav_state is MavState.ACTIVE
    assert "Armed by external command" in texts(c)
    assert c.request_arm(0.01, True).accepted  # already armed: accepted, no change
    ground(c, 0.01)
    assert c.landed  # arming on the ground keeps "landed" (no false takeoff)
    assert c.request_arm(0.02, False).accepted
    assert not c.armed
    assert c.request_arm(0.03, False).accepted  # already disarmed


def test_prearm_checks():
    c = make()
    c.update(0.0, 0.5, 0.0, 0.0, False, False)  # not touching the ground
    out = c.request_arm(0.0, True)
    assert out.result is CommandResult.DENIED and "ground" in out.reason and not c.armed
    ground(c, 0.01)
    out = c.request_arm(0.01, True, payload_kg=0.08, max_payload_kg=0.06)
    assert out.result is CommandResult.DENIED and "payload" in out.reason
    out = c.request_arm(0.01, True, payload_kg=math.nan, max_payload_kg=0.06)
    assert out.result is CommandResult.DENIED
    assert c.request_arm(0.01, True, force=True).accepted  # forced arming skips checks
    evs = c.pop_events()
    assert any(e.severity == Severity.CRITICAL and e.text.startswith("Arming denied") for e in evs)


def test_arming_denied_after_crash():
    c = make()
    c.update(0.0, 0.0, 0.0, 0.0, True, True)
    assert c.request_arm(0.0, True).result is CommandResult.DENIED
    assert any("Crash" in t for t in texts(c))


def test_arming_denied_in_land_mode_and_in_offboard_without_stream():
    c = make()
    ground(c, 0.0)
    assert c.request_land(0.0).accepted and c.mode is FlightMode.LAND
    assert c.request_arm(0.0, True).result is CommandResult.DENIED
    assert c.request_mode(0.0, FlightMode.HOLD).accepted
    stream(c, 0.0, 0.2)
    assert c.request_mode(0.2, FlightMode.OFFBOARD).accepted
    # Stream is stale (no update yet ran the failsafe): arming in OFFBOARD is denied.
    out = c.request_arm(1.5, True)
    assert out.result is CommandResult.DENIED and "offboard" in out.reason
    # Stream stops: not armed, so the loss just falls back to HOLD (the emulator's default; PX4
    # keeps OFFBOARD while disarmed: see the px4_mode_after_disarm test).
    c.update(2.0, 0.0, 0.0, 0.0, True, False)
    assert c.mode is FlightMode.HOLD and not c.failsafe


def test_disarm_in_flight_denied_unless_forced():
    c = make()
    ground(c, 0.0)
    c.request_arm(0.0, True)
    air(c, 0.1)
    assert not c.landed
    out = c.request_arm(0.1, False)
    assert out.result is CommandResult.DENIED and c.armed
    assert c.request_arm(0.1, False, force=True).accepted and not c.armed


def test_crash_in_flight_disarms():
    c = make()
    ground(c, 0.0)
    c.request_arm(0.0, True)
    air(c, 0.1)
    c.update(0.2, 0.0, 0.0, HOVER, True, True)
    assert not c.armed
    assert any("Crash" in e.text and e.severity == Severity.CRITICAL for e in c.pop_events())


# ---- offboard --------------------------------------------------------------------------------

def test_offboard_rejected_without_stream_accepted_with_one():
    c = make()
    out = c.request_mode(0.0, FlightMode.OFFBOARD)
    assert out.result is CommandResult.TEMPORARILY_REJECTED and c.mode is FlightMode.HOLD
    c.note_setpoint(0.0)  # a lone setpoint starts a stream only while younger than 0.5 s
    assert c.request_mode(0.6, FlightMode.OFFBOARD).result is CommandResult.TEMPORARILY_REJECTED
    assert c.offboard_signal_ok(0.45)  # MAVSDK: set_attitude() then start() at once
    stream(c, 0.1, 0.3, rate_hz=20.0)
    assert c.offboard_signal_ok(0.3)
    assert c.request_mode(0.3, FlightMode.OFFBOARD).accepted
    assert c.mode is FlightMode.OFFBOARD and c.custom_mode == 393216


def test_offboard_needs_recent_and_fast_stream():
    c = make()
    stream(c, 0.0, 1.0, rate_hz=1.5)  # too slow (below 2 Hz)
    assert not c.offboard_signal_ok(1.0)
    c = make()
    stream(c, 0.0, 1.0, rate_hz=2.5)
    assert c.offboard_signal_ok(1.0)
    t_last = c.last_setpoint_t_s
    assert c.offboard_signal_ok(t_last + 0.99)
    assert not c.offboard_signal_ok(t_last + 1.01)  # older than 1 s
    assert c.request_mode(t_last + 1.5, FlightMode.OFFBOARD).result is CommandResult.TEMPORARILY_REJECTED
    c = make()
    c.note_setpoint(0.0)
    c.note_setpoint(0.6)  # two setpoints 0.6 s apart: 1.7 Hz
    assert not c.offboard_signal_ok(0.61)
    c.note_setpoint(1.05)  # within 1 s before the newest: 0.6, 1.05 (2.2 Hz)
    assert c.offboard_signal_ok(1.06)


def _flying_offboard(**cfg):
    c = make(**cfg)
    ground(c, 0.0)
    t = stream(c, 0.0, 0.5)
    assert c.request_mode(0.5, FlightMode.OFFBOARD).accepted
    assert c.request_arm(0.5, True).accepted
    t = 0.5
    while t < 3.0:
        c.note_setpoint(t)
        air(c, t, alt=min(1.0, t - 0.5))
        t += DT
    c.pop_events()
    return c, t


@pytest.mark.parametrize("action, mode", [(None, FlightMode.RTL), (4, FlightMode.LAND)])
def test_offboard_loss_switches_within_timeout_plus_one_period(action, mode):
    """The default (COM_OBL_RC_ACT 0, PX4's, no RC) ends in RTL; 4 lands."""
    c, t = _flying_offboard(**({} if action is None else {"offboard_loss_action": action}))
    last = c.last_setpoint_t_s
    while c.mode is FlightMode.OFFBOARD:
        air(c, t)
        t += DT
        assert t < last + 5.0
    t_switch = t - DT
    assert 1.0 <= t_switch - last <= 1.0 + DT + 1e-9
    assert c.mode is mode and c.failsafe and c.mav_state is MavState.CRITICAL
    assert any("Failsafe: offboard lost" in e.text and e.severity == Severity.CRITICAL for e in c.pop_events())


def test_offboard_loss_timeout_and_hold_action_configurable():
    c, t = _flying_offboard(offboard_loss_timeout_s=0.5, offboard_loss_action=5)
    last = c.last_setpoint_t_s
    while c.mode is FlightMode.OFFBOARD:
        air(c, t)
        t += DT
    assert t - DT - last <= 0.5 + DT + 1e-9
    assert c.mode is FlightMode.HOLD and c.failsafe


def test_setpoints_keep_offboard_alive():
    c, t = _flying_offboard()
    for _ in range(1000):
        c.note_setpoint(t)
        air(c, t)
        t += DT
    assert c.mode is FlightMode.OFFBOARD and not c.failsafe


def test_user_mode_change_clears_failsafe():
    c, t = _flying_offboard()
    run(c, t, t + 1.1, air)
    assert c.failsafe
    assert c.request_mode(t + 1.2, FlightMode.HOLD).accepted and not c.failsafe


# ---- land detector and auto-disarm -------------------------------------------------------------

def test_land_detector_stages_and_auto_disarm_after_landing():
    c, t = _flying_offboard(offboard_loss_action=4)  # LAND (the default, Position, ends in RTL)
    run(c, t, t + 1.1, air)  # failsafe -> LAND
    t += 1.1
    assert c.mode is FlightMode.LAND and c.landed_state is LandedState.LANDING
    # Descending at 0.5 m/s: not "still", so no ground contact.
    t = run(c, t, t + 1.0, air, alt=0.5, vz=0.5, thrust=0.45)
    assert not c.ground_contact and not c.landed
    # Touchdown: commanded descent, no vertical movement -> ground contact after 350 ms.
    t_touch = t
    t = run(c, t, t + 0.345, ground, thrust=0.45)
    assert not c.ground_contact
    t = run(c, t, t + 0.01, ground, thrust=0.45)
    assert c.ground_contact and not c.maybe_landed
    # Thrust still high: never maybe-landed.
    t = run(c, t, t + 1.0, ground, thrust=0.45)
    assert not c.maybe_landed
    # Thrust to idle: maybe-landed after 250 ms, landed 300 ms later.
    t_idle = t
    t = run(c, t, t + 0.245, ground)
    assert not c.maybe_landed
    t = run(c, t, t + 0.01, ground)
    assert c.maybe_landed and not c.landed
    assert c.landed_state is LandedState.LANDING  # maybe-landed keeps the last value
    t = run(c, t, t_idle + 0.545, ground)
    assert not c.landed
    t = run(c, t, t + 0.01, ground)
    assert c.landed and c.landed_state is LandedState.ON_GROUND and c.armed
    t_landed = t - DT
    assert 0.55 - 1e-9 <= t_landed - t_idle <= 0.55 + DT + 1e-9
    assert t_touch < t_idle
    # Auto-disarm COM_DISARM_LAND = 2 s after landing; mode back to HOLD for the next flight.
    t = run(c, t, t_landed + 1.99, ground)
    assert c.armed
    t = run(c, t, t_landed + 2.01, ground)
    assert not c.armed and c.mode is FlightMode.HOLD and not c.failsafe
    evs = texts(c)
    assert "Landing detected" in evs and "Auto-disarmed after landing" in evs


def test_low_thrust_landing_in_offboard_disarms():
    c, t = _flying_offboard()
    for _ in range(round(2.0 / DT)):  # keep streaming: the user lands by cutting thrust
        c.note_setpoint(t)
        ground(c, t, thrust=0.0)
        t += DT
    assert c.landed and c.armed and c.mode is FlightMode.OFFBOARD
    for _ in range(round(1.2 / DT)):
        c.note_setpoint(t)
        ground(c, t, thrust=0.0)
        t += DT
    assert not c.armed


def test_moving_or_rotating_or_nonfinite_is_not_landed():
    c = make()
    ground(c, 0.0)
    c.request_arm(0.0, True)
    air(c, 0.005, alt=0.5, thrust=0.6)
    assert not c.landed and c.landed_state is LandedState.IN_AIR
    t = run(c, 0.01, 2.0, lambda c, t: c.update(t, 0.0, 0.3, 0.0, True, False))  # vz above 0.25
    assert not c.ground_contact
    run(c, t, t + 2.0, lambda c, t: c.update(t, 0.0, 0.0, 0.0, True, False, 1.0))  # spinning 57 deg/s
    assert c.ground_contact and not c.maybe_landed
    run(c, t + 2.0, t + 4.0, lambda c, t: c.update(t, math.nan, math.nan, 0.0, False, False))
    assert not c.ground_contact and not c.landed


def test_preflight_auto_disarm_when_never_taking_off():
    c = make(disarm_preflight_s=10.0)
    ground(c, 0.0)
    c.request_arm(0.0, True)
    t = run(c, 0.0, 9.99, ground)
    assert c.armed
    run(c, t, 10.02, ground)
    assert not c.armed and "Auto-disarmed: no takeoff" in texts(c)


def test_negative_disarm_times_disable_auto_disarm():
    c = make(disarm_preflight_s=-1.0, disarm_land_s=-1.0)
    ground(c, 0.0)
    c.request_arm(0.0, True)
    run(c, 0.0, 30.0, ground)
    assert c.armed


# ---- takeoff and land commands ---------------------------------------------------------------

def test_takeoff_mode_climbs_then_holds():
    c = make(takeoff_alt_m=1.0)
    ground(c, 0.0)
    assert c.request_takeoff(0.0).accepted and c.mode is FlightMode.TAKEOFF
    c.request_arm(0.0, True)
    ground(c, 0.005)
    assert c.landed_state is LandedState.ON_GROUND
    air(c, 0.01, alt=0.2, vz=-0.5, thrust=0.6)
    assert not c.landed and c.landed_state is LandedState.TAKEOFF and c.has_flown
    air(c, 0.5, alt=0.85, vz=-0.5, thrust=0.6)
    assert c.mode is FlightMode.TAKEOFF
    air(c, 0.6, alt=0.91, vz=-0.2, thrust=0.55)
    assert c.mode is FlightMode.HOLD and c.landed_state is LandedState.IN_AIR
    evs = texts(c)
    assert "Takeoff detected" in evs and "Takeoff complete, holding" in evs
    assert c.request_land(0.7).accepted
    air(c, 0.705, alt=0.8, vz=0.5, thrust=0.45)
    assert c.landed_state is LandedState.LANDING


def test_takeoff_denied_after_crash_and_mode_none_denied():
    c = make()
    c.update(0.0, 0.0, 0.0, 0.0, True, True)
    assert c.request_takeoff(0.0).result is CommandResult.DENIED
    assert c.request_mode(0.0, None).result is CommandResult.DENIED


def test_mode_change_events_and_same_mode_is_silent():
    c = make()
    assert c.request_mode(0.0, FlightMode.HOLD).accepted
    assert texts(c) == []
    c.request_mode(0.0, FlightMode.LAND)
    assert texts(c) == ["Mode changed to LAND"]


def test_event_texts_fit_statustext():
    c, t = _flying_offboard()
    run(c, t, t + 1.2, air)
    c.request_arm(t + 1.2, False)
    for e in c.events:
        assert len(e.text) <= 50, e.text


def test_reset_restores_boot_state():
    c, _ = _flying_offboard()
    c.reset()
    assert not c.armed and c.mode is FlightMode.HOLD and c.landed and c.last_setpoint_t_s == -math.inf


def test_offboard_loss_without_rc_returns_and_disarm_restores_the_users_mode():
    """COM_OBL_RC_ACT 0 (PX4's default, Position mode) has no RC: RTL, like PX4 SITL; 3 is RTL too.
    A disarm leaves the failsafe mode (for HOLD by default)."""
    for action in (0, 3):
        c, t = _flying_offboard(offboard_loss_action=action)
        t_last = c.last_setpoint_t_s
        t = run(c, t, t_last + 1.1, air)
        assert c.mode is FlightMode.RTL and c.failsafe
        assert "Failsafe: offboard lost, returning" in texts(c)
        assert c.request_arm(t, False, force=True).accepted
        assert not c.armed and c.mode is FlightMode.HOLD  # the emulator's default: a disarm leaves RTL
    c = make()
    ground(c, 0.0)
    assert c.request_mode(0.0, FlightMode.RTL).accepted
    assert c.request_arm(0.0, True).result is CommandResult.DENIED  # RTL prevents arming


def test_px4_mode_after_disarm_returns_to_the_users_mode_like_px4():
    """PX4's UserModeIntention: a disarm returns to the last arming-capable mode the user chose
    (OFFBOARD after an OFFBOARD flight, also after LAND/RTL; PX4 SITL showed 393216 disarmed), and
    nothing acts on a lost stream while disarmed."""
    c, t = _flying_offboard(px4_mode_after_disarm=True)
    assert c.request_arm(t, False, force=True).accepted
    assert not c.armed and c.mode is FlightMode.OFFBOARD
    c.update(t + 2.0, 0.0, 0.0, 0.0, True, False)  # the stream is long gone: still OFFBOARD
    assert c.mode is FlightMode.OFFBOARD and not c.failsafe
    c, t = _flying_offboard(px4_mode_after_disarm=True, offboard_loss_action=0)
    t = run(c, t, c.last_setpoint_t_s + 1.1, air)
    assert c.mode is FlightMode.RTL
    assert c.request_arm(t, False, force=True).accepted
    assert c.mode is FlightMode.OFFBOARD
    c = make(px4_mode_after_disarm=True)
    ground(c, 0.0)
    assert c.request_mode(0.0, FlightMode.TAKEOFF).accepted and c.request_arm(0.0, True).accepted
    assert c.request_arm(0.0, False).accepted and c.mode is FlightMode.HOLD  # take-off is never restored

"""link.profiles: each autopilot profile's mode switching, telemetry requests, parameter encoding,
thrust semantics and scale, yaw carriage and selection, checked against the frames recorded in
reference/mavlink-notes.md (part 1: PX4 / MAVSDK; part 3: ArduPilot Copter SITL)."""

import math
import struct

import pytest

from link.profiles import (
    ARDUPILOT,
    PROFILES,
    PX4,
    FlightParam,
    ParamEncoding,
    ThrustScale,
    ThrustSemantics,
    UnsupportedAutopilot,
    UnsupportedSetup,
    YawCarriage,
    select_profile,
    thrust_scale,
)
from link.transport import mavlink
from link.wire.modes import decode_mode
from link.wire.params import decode_param_bytewise, decode_param_c_cast, encode_param_bytewise, encode_param_c_cast

INT8, INT16, INT32, UINT32, REAL32 = 2, 4, 6, 5, 9


# ---- modes --------------------------------------------------------------------------------------

def test_px4_mode_switching_matches_mavsdk_frames():
    # Offboard.start() sends [1 | 129, 6, 0], Offboard.stop() Hold [129, 4, 3] (part 1, observed).
    assert PX4.set_mode_params("OFFBOARD", armed=False) == (1.0, 6.0, 0.0)
    assert PX4.set_mode_params("OFFBOARD", armed=True) == (129.0, 6.0, 0.0)
    assert PX4.set_mode_params("HOLD", armed=True) == (129.0, 4.0, 3.0)
    assert PX4.custom_mode("OFFBOARD") == 393216 == 0x00060000
    assert PX4.custom_mode("HOLD") == 50593792 == 0x03040000
    assert PX4.decode_mode(1, 393216) == "OFFBOARD" and PX4.decode_mode(0, 393216) == "UNKNOWN"
    assert (PX4.offboard_mode, PX4.land_mode, PX4.hold_mode) == ("OFFBOARD", "LAND", "HOLD")
    assert not PX4.mode_before_arming and PX4.prestream_s > 1.0  # stream > 1 s, arm, then OFFBOARD


def test_ardupilot_mode_switching_matches_sitl_frames():
    # DO_SET_MODE param1 = 1 (custom mode), param2 = the number; no armed bit (part 3).
    assert ARDUPILOT.set_mode_params("GUIDED", armed=False) == (1.0, 4.0, 0.0)
    assert ARDUPILOT.set_mode_params("GUIDED", armed=True) == (1.0, 4.0, 0.0)
    assert ARDUPILOT.set_mode_params("land", armed=True) == (1.0, 9.0, 0.0)
    assert [ARDUPILOT.custom_mode(m) for m in ("STABILIZE", "AUTO", "GUIDED", "LOITER", "RTL", "LAND")] == \
        [0, 3, 4, 5, 6, 9]
    # HEARTBEAT base_mode 0x59 disarmed / 0xD9 armed, custom_mode the plain number.
    assert ARDUPILOT.decode_mode(0x59, 0) == "STABILIZE" and ARDUPILOT.decode_mode(0xD9, 4) == "GUIDED"
    assert ARDUPILOT.decode_mode(0x59, 99).startswith("CUSTOM")
    assert decode_mode(3, 0x59, 4) == "GUIDED"  # what the session decodes for autopilot 3
    assert decode_mode(12, 1, 393216) == "OFFBOARD"
    assert ARDUPILOT.offboard_mode == "GUIDED" and ARDUPILOT.mode_before_arming and ARDUPILOT.prestream_s == 0
    with pytest.raises(ValueError, match="unknown ardupilot mode"):
        ARDUPILOT.set_mode_params("OFFBOARD", armed=False)


def test_command_long_frames_carry_the_profile_params():
    mav = mavlink.MAVLink(None, srcSystem=246, srcComponent=191)
    for profile, mode, armed, expect in ((PX4, "OFFBOARD", True, (129.0, 6.0, 0.0)),
                                         (PX4, "HOLD", True, (129.0, 4.0, 3.0)),
                                         (ARDUPILOT, "GUIDED", True, (1.0, 4.0, 0.0))):
        msg = mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                      *profile.set_mode_params(mode, armed), 0, 0, 0, 0)
        back = mav.parse_char(msg.pack(mav))
        assert (back.command, back.param1, back.param2, back.param3) == (176, *expect)


# ---- telemetry -----------------------------------------------------------------------------------

def test_telemetry_requests():
    # PX4 streams unprompted, but its onboard link sends LOCAL_POSITION_NED at ~30 Hz: ask for the rate
    assert PX4.telemetry_intervals(200.0) == {30: 200.0, 32: 200.0, 245: 5.0}
    ap = ARDUPILOT.telemetry_intervals(250.0)
    assert ap[30] == ap[31] == ap[32] == 250.0  # the control rate: ATTITUDE, _QUATERNION, LOCAL_POSITION_NED
    assert ap[33] == 10.0 and 245 in ap
    with pytest.raises(ValueError):
        ARDUPILOT.telemetry_intervals(0.0)


# ---- parameter encoding ----------------------------------------------------------------------------

def test_px4_int32_bytewise_vs_ardupilot_c_cast():
    wire = PX4.encode_param(4001, INT32)
    assert struct.pack("<f", wire) == struct.pack("<i", 4001)  # bytes of the int in the float
    assert PX4.decode_param(wire, INT32) == 4001
    assert ARDUPILOT.encode_param(8, INT32) == 8.0
    assert ARDUPILOT.decode_param(8.0, INT32) == 8
    # The same float means different values to each: the profile must match the vehicle.
    assert ARDUPILOT.decode_param(PX4.encode_param(8, INT32), INT32) == 0  # a denormal, cast to 0
    assert PX4.decode_param(8.0, INT32) == struct.unpack("<i", struct.pack("<f", 8.0))[0] == 1090519040
    # Negative and narrow types.
    assert decode_param_bytewise(encode_param_bytewise(-7, INT32), INT32) == -7
    assert decode_param_bytewise(encode_param_bytewise(-1, INT8), INT8) == -1
    assert decode_param_c_cast(encode_param_c_cast(-300, INT16), INT16) == -300
    assert decode_param_c_cast(7.9999, INT32) == 8  # ArduPilot nudges by 0.01 before the cast
    # REAL32 is the float itself in both.
    for enc in ParamEncoding:
        assert enc.encode_value(0.25, REAL32) == 0.25 and enc.decode_value(0.25, REAL32) == 0.25


@pytest.mark.parametrize("enc", [encode_param_bytewise, encode_param_c_cast])
@pytest.mark.parametrize("value,ptype", [(1.5, INT32), (128, INT8), (-1, UINT32), (math.nan, INT32),
                                         (math.inf, REAL32), (1e39, REAL32), (True, INT32)])
def test_param_encoding_refuses_unrepresentable_values(enc, value, ptype):
    with pytest.raises(ValueError):
        enc(value, ptype)


def test_c_cast_refuses_integers_a_float32_would_round():
    assert encode_param_bytewise(2**24 + 1, INT32) != 0  # bytewise carries every int32
    with pytest.raises(ValueError, match="2\\*\\*24"):
        encode_param_c_cast(2**24 + 1, INT32)


# ---- thrust semantics and scale ----------------------------------------------------------------------

def test_thrust_semantics_and_the_flight_parameters():
    assert PX4.thrust_semantics(None) is ThrustSemantics.NORMALISED
    PX4.require_real_thrust(None)  # nothing to set on PX4
    assert ARDUPILOT.thrust_semantics(0) is ThrustSemantics.CLIMB_RATE
    assert ARDUPILOT.thrust_semantics(8) is ARDUPILOT.thrust_semantics(9) is ThrustSemantics.NORMALISED
    assert ARDUPILOT.thrust_semantics(4) is ThrustSemantics.CLIMB_RATE
    with pytest.raises(UnsupportedSetup, match="climb rate"):
        ARDUPILOT.require_real_thrust(0, controller="fxt")
    ARDUPILOT.require_real_thrust(8)
    # The app ORs bit 3 into the user's GUID_OPTIONS and turns angle boost off, restoring both after.
    fp = {p.name: p for p in ARDUPILOT.flight_params}
    assert fp["GUID_OPTIONS"].flight_value(0) == 8 and fp["GUID_OPTIONS"].flight_value(3) == 11
    assert fp["GUID_OPTIONS"].flight_value(8) == 8
    assert fp["ATC_ANGLE_BOOST"].flight_value(1) == 0
    assert ARDUPILOT.thrust_semantics(fp["GUID_OPTIONS"].flight_value(0)) is ThrustSemantics.NORMALISED
    assert PX4.flight_params == ()
    with pytest.raises(ValueError):
        fp["GUID_OPTIONS"].flight_value(2.5)
    with pytest.raises(ValueError):
        FlightParam("X", set_bits=1, value=0.0)


def test_thrust_scale_from_max_thrust_hover_or_override():
    m = 0.069
    hover = m * 9.81 / 1.31  # the emulator's MPC_THR_HOVER / MOT_THST_HOVER
    s = thrust_scale(PX4, {"MPC_THR_HOVER": hover}, mass_kg=m)
    assert s.max_thrust_n == pytest.approx(1.31) and "MPC_THR_HOVER" in s.source
    s = thrust_scale(ARDUPILOT, {"MOT_THST_HOVER": 0.39}, mass_kg=m)
    assert s.max_thrust_n == pytest.approx(m * 9.81 / 0.39) and s.hover_norm(m) == pytest.approx(0.39)
    # A max-thrust parameter is exact and wins over the hover estimate; a user override wins over both.
    s = thrust_scale(ARDUPILOT, {"MOT_THST_HOVER": 0.39, "SIM_THR_MAX_N": 1.31}, mass_kg=m)
    assert s.max_thrust_n == 1.31 and "SIM_THR_MAX_N" in s.source
    s = thrust_scale(ARDUPILOT, {"SIM_THR_MAX_N": 1.31}, mass_kg=m, override_max_thrust_n=2.0)
    assert s.max_thrust_n == 2.0 and "user" in s.source
    assert s.nominal_airframe
    # Newtons -> wire, clamped.
    assert s.to_wire(1.0) == 0.5 and s.to_wire(-1.0) == 0.0 and s.to_wire(5.0) == 1.0
    assert s.to_newtons(0.5) == 1.0
    # A max-thrust parameter of another airframe loses: `fxt sim --vehicle px4-sih` (1 kg, 20 N, hover 0.49)
    # would be flown at 0.069 kg x g / 20 N = 3 % thrust (it never left the ground, then climbed 81 m)
    s = thrust_scale(PX4, {"SIM_THR_MAX_N": 20.0, "MPC_THR_HOVER": 0.4905}, mass_kg=m)
    assert not s.nominal_airframe and "another airframe" in s.source and "MPC_THR_HOVER" in s.source
    assert s.hover_norm(m) == pytest.approx(0.4905)
    with pytest.raises(UnsupportedSetup, match="pass --max-thrust"):
        thrust_scale(PX4, {}, mass_kg=m)
    with pytest.raises(UnsupportedSetup, match="cannot lift"):
        thrust_scale(PX4, {}, mass_kg=m, override_max_thrust_n=0.5)
    with pytest.raises(ValueError):
        ThrustScale(math.nan, "x")


# ---- yaw -------------------------------------------------------------------------------------------

def test_yaw_carriage_per_profile():
    # PX4 (bundled emulator): roll/pitch rates ignored, body_yaw_rate carries the law's yaw rate.
    assert PX4.yaw_carriage is YawCarriage.BODY_YAW_RATE and PX4.attitude_type_mask() == 3
    # ArduPilot: yaw from q, all three body rates given as feed-forward (a partial set is rejected).
    assert ARDUPILOT.yaw_carriage is YawCarriage.QUATERNION_RATE_FF and ARDUPILOT.attitude_type_mask() == 0
    assert ARDUPILOT.yaw_carriage.body_rates(0.3) == (0.0, 0.0, 0.3)
    assert not ARDUPILOT.torque_setpoints and PX4.torque_setpoints


# ---- selection ---------------------------------------------------------------------------------------

def test_select_profile_from_heartbeat_and_by_request():
    prof, why = select_profile(12)
    assert prof is PX4 and "HEARTBEAT.autopilot = 12" in why
    prof, why = select_profile(3, "auto", vehicle_type=2)
    assert prof is ARDUPILOT and "ARDUPILOTMEGA" in why
    prof, why = select_profile(3, "ArduPilot")
    assert prof is ARDUPILOT and "agrees" in why
    prof, why = select_profile(0, "px4")  # GENERIC: the user may force a profile
    assert prof is PX4 and "forced" in why
    assert set(PROFILES) == {"px4", "ardupilot"}


@pytest.mark.parametrize("autopilot,requested,vehicle_type,match", [
    (0, "auto", None, "not a supported autopilot"),
    (8, "auto", None, "INVALID"),
    (None, "auto", None, "no HEARTBEAT"),
    (3, "px4", None, "does not match"),
    (12, "ardupilot", None, "does not match"),
    (12, "inav", None, "unknown autopilot profile"),
    (12, "auto", 1, "FIXED_WING"),
    (3, "auto", 10, "GROUND_ROVER"),
])
def test_select_profile_errors_are_clear(autopilot, requested, vehicle_type, match):
    with pytest.raises(UnsupportedAutopilot, match=match):
        select_profile(autopilot, requested, vehicle_type)


def test_profiles_are_frozen_data():
    with pytest.raises(Exception):
        PX4.name = "x"  # type: ignore[misc]
    with pytest.raises(TypeError):
        ARDUPILOT.telemetry_requests[30] = 1.0  # type: ignore[index]
    assert ARDUPILOT.setpoint_timeout_param == "GUID_TIMEOUT" and ARDUPILOT.setpoint_timeout_s == 3.0
    assert PX4.setpoint_timeout_param == "COM_OF_LOSS_T" and PX4.setpoint_timeout_s == 1.0
    assert (PX4.hover_thrust_param, ARDUPILOT.hover_thrust_param) == ("MPC_THR_HOVER", "MOT_THST_HOVER")
    assert ARDUPILOT.prearm.is_reason("PreArm: Need Position Estimate")
    assert not ARDUPILOT.prearm.is_reason("EKF3 IMU0 origin set")
    assert ARDUPILOT.prearm.deadline_s >= 45.0  # SITL needs 35-45 s

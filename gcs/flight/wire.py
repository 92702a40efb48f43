"""The two adapters between the link and the controller's types: a telemetry sample (NED, FRD,
ZYX Euler) -> :class:`~controllers.types.StateEstimate`, and a :class:`~controllers.types.Setpoint`
-> the session's setpoint message for the profile's yaw carriage."""

from __future__ import annotations

from controllers.types import Setpoint, SetpointMode, StateEstimate
from link.profiles import AutopilotProfile, YawCarriage
from link.session import VehicleSession


def fill_state(st: StateEstimate, s, ground_z_m: float = 0.0) -> StateEstimate:
    """Copy a link ``Sample`` (NED, FRD, ZYX Euler) into a StateEstimate in place; z relative to
    ``ground_z_m`` (the take-off point's z, when the vehicle's estimate there was not 0)."""
    st.x_m, st.y_m, st.z_m = s.x, s.y, s.z - ground_z_m
    st.vx_m_s, st.vy_m_s, st.vz_m_s = s.vx, s.vy, s.vz
    st.roll_rad, st.pitch_rad, st.yaw_rad = s.roll, s.pitch, s.yaw
    st.p_rad_s, st.q_rad_s, st.r_rad_s = s.p, s.q, s.r
    return st


def send_setpoint(session: VehicleSession, mode: SetpointMode, sp: Setpoint, *,
                  profile: AutopilotProfile | None = None) -> bool:
    """SET_ATTITUDE_TARGET (attitude + yaw-rate command) or SET_ACTUATOR_CONTROL_TARGET (torques).

    Attitude: q carries ``sp.yaw_rad`` (what the cascade's yaw carriage chose: the measured yaw or
    the integrated yaw-rate command, controllers.cascade.YawQ) and the rates and type_mask follow
    the profile (PX4 and the emulator: mask 3, body_yaw_rate; ArduPilot: mask 0, rates (0, 0, r)
    as feed-forward)."""
    if mode is SetpointMode.ATTITUDE:
        yaw = sp.yaw_rad
        carriage = profile.yaw_carriage if profile is not None else YawCarriage.BODY_YAW_RATE
        if carriage is YawCarriage.BODY_YAW_RATE:
            return session.send_attitude_target(sp.roll_rad, sp.pitch_rad, yaw, sp.thrust_norm, sp.yaw_rate_rad_s)
        return session.send_attitude_target(sp.roll_rad, sp.pitch_rad, yaw, sp.thrust_norm,
                                            type_mask=carriage.type_mask,
                                            body_rates=carriage.body_rates(sp.yaw_rate_rad_s))
    return session.send_actuator_controls(sp.torque_roll_norm, sp.torque_pitch_norm, sp.torque_yaw_norm,
                                          sp.thrust_norm)


def send_idle(session: VehicleSession, mode: SetpointMode, yaw_rad: float, *,
              profile: AutopilotProfile | None = None) -> bool:
    """Level, zero thrust: proof of life for the OFFBOARD switch; the motors stay at idle."""
    if mode is SetpointMode.ATTITUDE:
        carriage = profile.yaw_carriage if profile is not None else YawCarriage.BODY_YAW_RATE
        if carriage is YawCarriage.BODY_YAW_RATE:
            return session.send_attitude_target(0.0, 0.0, yaw_rad, 0.0, 0.0)
        return session.send_attitude_target(0.0, 0.0, yaw_rad, 0.0, type_mask=carriage.type_mask,
                                            body_rates=carriage.body_rates(0.0))
    return session.send_actuator_controls(0.0, 0.0, 0.0, 0.0)


def statustext_text(msg) -> str:
    text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(errors="replace")
    return text.rstrip("\x00")

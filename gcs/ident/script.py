"""The fixed input script that identifies an autopilot's attitude/thrust behaviour (issue 16).

The same script flies PX4 SITL, ArduCopter SITL and the bundled emulator's personalities, so their
responses can be compared (tests/fixtures/sitl/, tests/test_sitl_fixtures.py). It is deliberately
simple and independent of the controller under study: an altitude PD and an x/y PD of its own
keep the vehicle in place while the steps run.

Phases (t in s from the first airborne hover; ``PHASES``): hover, yaw-angle step +0.5 rad (q only,
no rate feed-forward), back to 0, yaw-rate step 0.5 rad/s (q = measured yaw, rate as
feed-forward), rate back to 0, altitude step +0.3 m, roll step 5 deg, setpoints stopped
(offboard loss), then the runner hands over to LAND.

Angles rad, NED/FRD as everywhere; h up. ``command(t, state)`` is pure apart from the heading it
latches when the yaw-rate test ends (held from there on).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controllers.types import StateEstimate

YAW_STEP_RAD = 0.5
YAW_RATE_STEP_RAD_S = 0.5
ALT_STEP_M = 0.3
ROLL_STEP_RAD = math.radians(5.0)
HOVER_H_M = 1.5

# (name, start s, end s)
PHASES: tuple[tuple[str, float, float], ...] = (
    ("hover", 0.0, 4.0),
    ("yaw_step", 4.0, 9.0),
    ("yaw_back", 9.0, 14.0),
    ("rate_step", 14.0, 16.0),
    ("rate_stop", 16.0, 20.0),
    ("alt_step", 20.0, 25.0),
    ("roll_step", 25.0, 26.0),
    ("roll_back", 26.0, 29.0),
    ("offboard_loss", 29.0, 33.0),
)
SCRIPT_END_S = PHASES[-1][2]


def fill_from_telemetry(st: StateEstimate, m) -> None:
    """Copy an ATTITUDE or LOCAL_POSITION_NED message into ``st`` (both runners read the vehicle so)."""
    if m.get_type() == "ATTITUDE":
        st.roll_rad, st.pitch_rad, st.yaw_rad = m.roll, m.pitch, m.yaw
        st.p_rad_s, st.q_rad_s, st.r_rad_s = m.rollspeed, m.pitchspeed, m.yawspeed
    else:
        st.x_m, st.y_m, st.z_m, st.vx_m_s, st.vy_m_s, st.vz_m_s = m.x, m.y, m.z, m.vx, m.vy, m.vz


def phase_at(t: float) -> str:
    for name, t0, t1 in PHASES:
        if t0 <= t < t1:
            return name
    return "end"


@dataclass(slots=True)
class IdentCommand:
    """One setpoint: attitude (rad), yaw rate feed-forward (rad/s, None = ignore), thrust 0..1;
    ``send`` False in the offboard-loss phase (the runner sends nothing)."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    yaw_rate_rad_s: float | None
    thrust_norm: float
    phase: str
    send: bool = True


class IdentScript:
    """``command(t, st)`` for t >= 0 s from the first hover; ``hover_thrust_norm`` is the vehicle's
    hover thrust (MPC_THR_HOVER, MOT_THST_HOVER, or the emulator's), ``yaw0`` the heading to hold."""

    KP_H, KD_H = 4.0, 3.0  # 1/s^2, 1/s: wn 2 rad/s, zeta 0.75
    KP_XY, KD_XY = 1.0, 1.6
    MAX_TILT = math.radians(10.0)
    G = 9.81

    def __init__(self, hover_thrust_norm: float, x0: float, y0: float, yaw0: float, h0: float = HOVER_H_M) -> None:
        if not 0.05 < hover_thrust_norm < 0.95:
            raise ValueError(f"hover thrust must be in (0.05, 0.95), got {hover_thrust_norm!r}")
        self.hover = hover_thrust_norm
        self.x0, self.y0, self.yaw0, self.h0 = x0, y0, yaw0, h0
        self._yaw_q: float | None = None

    def h_ref(self, t: float) -> float:
        return self.h0 + (ALT_STEP_M if 20.0 <= t < 25.0 else 0.0)

    def command(self, t: float, st: StateEstimate) -> IdentCommand:
        ph = phase_at(t)
        # altitude PD -> thrust (tilt compensated)
        a_up = self.KP_H * (self.h_ref(t) - st.h_m) - self.KD_H * st.vh_m_s
        tilt = max(math.cos(st.roll_rad) * math.cos(st.pitch_rad), 0.8)
        thrust = min(0.95, max(0.05, self.hover * (1.0 + a_up / self.G) / tilt))
        # x/y PD -> level-frame accelerations -> roll/pitch at the current heading
        ax = self.KP_XY * (self.x0 - st.x_m) - self.KD_XY * st.vx_m_s
        ay = self.KP_XY * (self.y0 - st.y_m) - self.KD_XY * st.vy_m_s
        c, s = math.cos(st.yaw_rad), math.sin(st.yaw_rad)
        pitch = -math.atan((c * ax + s * ay) / self.G)
        roll = math.atan((-s * ax + c * ay) / self.G)
        pitch = max(-self.MAX_TILT, min(self.MAX_TILT, pitch))
        roll = max(-self.MAX_TILT, min(self.MAX_TILT, roll))
        if ph in ("roll_step",):
            roll = ROLL_STEP_RAD
        # yaw
        rate: float | None = None
        yaw = self.yaw0
        if ph == "yaw_step":
            yaw = self.yaw0 + YAW_STEP_RAD
        elif ph in ("rate_step", "rate_stop"):
            rate = YAW_RATE_STEP_RAD_S if ph == "rate_step" else 0.0
            # q = the measured yaw: a pure rate request to PX4 (its P term sees no error)
            yaw = st.yaw_rad
        elif ph in ("alt_step", "roll_step", "roll_back", "offboard_loss", "end"):
            # hold the heading where the rate test left it
            if self._yaw_q is None:
                self._yaw_q = st.yaw_rad
            yaw = self._yaw_q
        yaw = math.atan2(math.sin(yaw), math.cos(yaw))
        return IdentCommand(roll, pitch, yaw, rate, thrust, ph, send=ph != "offboard_loss")

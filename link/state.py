"""The GCS-side snapshot of one vehicle, and the telemetry plausibility limits.

Conventions: NED position (m) and velocity (m/s) as in LOCAL_POSITION_NED; ZYX Euler angles (rad) and
FRD body rates p, q, r (rad/s) as in ATTITUDE; quaternion (w, x, y, z) as in ATTITUDE_QUATERNION.
Nothing here converts to altitude: ``h = -z`` is the consumer's business.
"""

from __future__ import annotations

import collections
import copy as _copy
import math
from dataclasses import dataclass, field

LANDED_STATE_NAMES: dict[int, str] = {
    0: "UNDEFINED",
    1: "ON_GROUND",
    2: "IN_AIR",
    3: "TAKEOFF",
    4: "LANDING",
}

STATUSTEXT_MAXLEN = 100


def landed_state_name(value: int) -> str:
    """MAV_LANDED_STATE value -> short name ("ON_GROUND", "IN_AIR", ...)."""
    return LANDED_STATE_NAMES.get(value, f"LANDED_STATE({value})")


@dataclass(frozen=True)
class TelemetryLimits:
    """Bounds beyond which a telemetry value is treated as corrupt and its sample discarded.

    Angles: ATTITUDE gives roll/yaw in [-pi, pi] and pitch in [-pi/2, pi/2]; the small slack absorbs
    float32 rounding of pi (float32(pi) > math.pi). Rates: a 2000 deg/s gyro saturates at 34.9 rad/s.
    """

    max_angle_rad: float = math.pi + 1e-5
    max_rate_rad_s: float = 50.0
    max_pos_m: float = 1.0e4
    max_vel_m_s: float = 100.0
    quat_norm_tol: float = 1e-2

    def __post_init__(self) -> None:
        for name in ("max_angle_rad", "max_rate_rad_s", "max_pos_m", "max_vel_m_s", "quat_norm_tol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"TelemetryLimits.{name} must be a finite positive number, got {v!r}")


FOREIGN_STREAM_MIN = 5  # setpoints in a row that make another source a controller (PX4 wants > 2 Hz)


@dataclass
class VehicleState:
    """What the session knows about its vehicle; updated in place by the one reader.

    Take :meth:`copy` for a consistent snapshot to keep or hand to another task.
    Kinematic fields hold the last *valid* values (invalid samples never land here).
    """

    connected: bool = False
    system_id: int = 0
    component_id: int = 0
    last_heartbeat_monotonic: float = 0.0  # time.monotonic() of the last HEARTBEAT (0: never)
    autopilot: int = 0  # MAV_AUTOPILOT (12 = PX4)
    vehicle_type: int = 0  # MAV_TYPE (2 = quadrotor)
    system_status: int = 0  # MAV_STATE
    armed: bool = False
    base_mode: int = 0
    custom_mode: int = 0
    mode_name: str = "UNKNOWN"
    landed_state: str = "UNDEFINED"
    time_boot_ms: int = 0  # vehicle clock of the last accepted telemetry sample (ms)
    # LOCAL_POSITION_NED (m, m/s)
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0
    # ATTITUDE: ZYX Euler (rad) and FRD body rates (rad/s)
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    p: float = 0.0
    q: float = 0.0
    r: float = 0.0
    quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # (w, x, y, z)
    params: dict[str, float] = field(default_factory=dict)
    statustext: collections.deque = field(
        default_factory=lambda: collections.deque(maxlen=STATUSTEXT_MAXLEN)
    )  # (monotonic_t, severity, text), newest last
    invalid_samples: int = 0  # telemetry samples discarded: NaN/Inf or out of TelemetryLimits
    last_flag_text: str = ""  # last anomaly the session flagged (invalid sample, param rejected, ...)
    last_flag_monotonic: float = 0.0
    # ATTITUDE_TARGET: the setpoint the autopilot is following (PX4 echoes the thrust it was sent)
    attitude_target_thrust: float = math.nan
    attitude_target_count: int = 0
    attitude_target_rx_monotonic: float = -math.inf  # our time.monotonic() when the last one arrived (s)
    # Other controllers on this link: (sysid, compid) -> (monotonic time last seen, how many in a
    # row, none more than 1 s apart) for setpoints
    # (SET_ATTITUDE_TARGET, SET_POSITION_TARGET_*, SET_ACTUATOR_CONTROL_TARGET) addressed to our vehicle
    # from a source that is not us, and HEARTBEATs of other ground stations (MAV_TYPE_GCS).
    foreign_setpoint_sources: dict = field(default_factory=dict)
    other_gcs: dict = field(default_factory=dict)

    def foreign_setpoints_since(self, t_monotonic: float) -> tuple[int, int] | None:
        """The (sysid, compid) of another source that streams our vehicle setpoints (at least
        FOREIGN_STREAM_MIN of them, none more than 1 s apart) and sent one at or after
        ``t_monotonic`` (the most recent such source), or None. A stray frame is not a controller."""
        best = None
        for src, (t, n) in self.foreign_setpoint_sources.items():
            if n >= FOREIGN_STREAM_MIN and t >= t_monotonic and (best is None or t > best[1]):
                best = (src, t)
        return None if best is None else best[0]

    def note_foreign_setpoint(self, src: tuple[int, int], now: float) -> bool:
        """Count a setpoint from another source (``foreign_setpoint_sources[src] = (last time,
        run length)``, the run restarting after a 1 s gap); True when it is new."""
        last = self.foreign_setpoint_sources.get(src)
        n = 1 if last is None or now - last[0] > 1.0 else last[1] + 1
        self.foreign_setpoint_sources[src] = (now, n)
        return last is None

    def heartbeat_age_s(self, now: float) -> float:
        """Seconds since the last HEARTBEAT at monotonic time ``now``; inf if none was ever seen."""
        if self.last_heartbeat_monotonic <= 0.0:
            return math.inf
        return now - self.last_heartbeat_monotonic

    @property
    def h(self) -> float:
        """Altitude above the NED origin, up-positive (m): ``-z``."""
        return -self.z

    def copy(self) -> "VehicleState":
        """An independent snapshot (params and statustext copied too)."""
        new = _copy.copy(self)
        new.params = dict(self.params)
        new.foreign_setpoint_sources = dict(self.foreign_setpoint_sources)
        new.other_gcs = dict(self.other_gcs)
        new.statustext = collections.deque(self.statustext, maxlen=self.statustext.maxlen)
        return new

"""How ``fxt sim`` runs: :class:`SimServerConfig` (validated at construction) and the default
telemetry stream rates."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

from link.transport import SigningConfig, mavlink
from sim_vehicle.battery import BatteryParams
from sim_vehicle.flight_log import DEFAULT_CAP_BYTES
from sim_vehicle.gps import GpsParams
from sim_vehicle.params import SimConfig, VehicleParams
from sim_vehicle.personality.registry import PERSONALITY_CLASSES

__all__ = ["SimServerConfig", "DEFAULT_STREAM_RATES_HZ", "STREAM_ORDER", "PERSONALITIES", "INF_RATE"]

PERSONALITIES = tuple(PERSONALITY_CLASSES)  # ("px4", "ardupilot")
INF_RATE = math.inf  # "every control period"

# Default stream rates (Hz, sim time); inf = every control period. The first three are the
# state sample (DESIGN.md data flow); the GCS treats LOCAL_POSITION_NED as its end.
DEFAULT_STREAM_RATES_HZ: Mapping[int, float] = {
    mavlink.MAVLINK_MSG_ID_ATTITUDE: INF_RATE,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: INF_RATE,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: INF_RATE,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.2,
    # sensors at their own low rates (PX4's ONBOARD-mode rates; GPS_RAW_INT at the fix rate)
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 10.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 10.0,
    mavlink.MAVLINK_MSG_ID_ALTITUDE: 10.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    # what the onboard position controller tracks (sent only while it flies)
    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 10.0,
    # while an orbit is flown (PX4's ONBOARD-mode rate)
    mavlink.MAVLINK_MSG_ID_ORBIT_EXECUTION_STATUS: 5.0,
    # on request (SET_MESSAGE_INTERVAL, MAVSDK's set_rate_imu); PX4's ONBOARD mode streams it at 50 Hz
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: 0.0,
}
STREAM_ORDER = tuple(DEFAULT_STREAM_RATES_HZ)  # the send order within one control period


@dataclass(frozen=True)
class SimServerConfig:
    """How ``fxt sim`` runs.

    mavlink_url: the offboard/API link (default as PX4 SITL: ``udpout:127.0.0.1:14540``);
    gcs_url: optional second link (e.g. ``udpout:127.0.0.1:14550``).
    vehicle, sim: the plant and simulation parameters; payload_kg on board at start (kg).
    speed: real-time factor (> 0) of the paced clock. lockstep: one control period per setpoint;
    lockstep_idle_s: wall time without setpoints after which lockstep free-runs (s).
    duration_s: stop after this much sim time (None = run until stopped).
    system_id/component_id: our MAVLink address. signing: MAVLink 2 signing on every link.
    heartbeat_period_s: HEARTBEAT period (wall time, s). stream_rates_hz: overrides of
    DEFAULT_STREAM_RATES_HZ (msg id -> Hz; inf = every period, 0 = off).
    home_*: the geodetic home the NED origin maps to (PX4 SITL's default, Zurich; deg, deg, m AMSL):
    GPS_RAW_INT, GLOBAL_POSITION_INT and HOME_POSITION share it. gps: the receiver (GpsParams).
    battery: the pack (BatteryParams; None = BatteryParams.for_mass of the vehicle).
    flight_log_dir: where each armed period's flight log (a .tlog: sim_vehicle/flight_log.py) is
    kept and served from over the log protocol, with the logs of earlier runs (None: in memory,
    this run's only); flight_log_cap_bytes: at most this much in memory in all, or per log file
    (0: no flight logs are recorded).
    estimate_fault: (at_s, roll_rad): from sim time at_s on, the attitude the vehicle reports
    (telemetry and flight log) is off by roll_rad of roll while the vehicle flies level on its true
    state, as PX4 SITL's estimator was seen to fail after many flights of one boot (a -45 deg roll
    estimate on a level vehicle); for testing a client's estimate checks (None: off).
    ardupilot_stream_rate_hz: ArduPilot only: the SRn_ stream groups' rate from boot on every link
    (Hz, 0..50; 4 = MAVProxy's streamrate, what ArduPilot SITL users see; 0 = ArduCopter's
    compiled defaults: nothing until asked).
    offboard_loss_timeout_s, takeoff_alt_m, land_speed_m_s: starting COM_OF_LOSS_T,
    MIS_TAKEOFF_ALT, MPC_LAND_SPEED (ArduPilot: LAND_SPEED). offboard_loss_action: PX4's starting
    COM_OBL_RC_ACT: 0 Position (PX4's default; without RC it ends in RTL, as PX4 SITL does), 3 RTL,
    4 Land, 5 Hold. px4_mode_after_disarm: PX4's mode after a disarm (the user's last
    arming-capable mode, e.g. OFFBOARD again, as PX4 SITL does) instead of HOLD (the default).
    personality: "px4" (default) or "ardupilot" (see the module docstring).
    arming_delay_s: ArduPilot only: sim time after boot until the EKF has a position estimate and
    arming is allowed (s, >= 0; ArduPilot SITL needs 35-45 s).
    strict_attitude: the personality flies its autopilot's attitude structure (PX4: Px4Yaw and
    PX4's yaw-rate loop with MC_* parameters; ArduPilot: ArduPilotYaw and the spool-up while
    landed) instead of the emulator's own convention (default True: a controller that only works
    on the lenient model must fail here as it fails on the real autopilots, issue 16).
    strict_streams: PX4: the stream rates of PX4's mavlink module per link (ONBOARD mode on the
    offboard link, NORMAL on the GCS link, SET_MESSAGE_INTERVAL quantised to PX4's loop) instead
    of every stream at the control rate (default True; never in lockstep, whose clock is the
    setpoints: every period carries its sample).
    """

    mavlink_url: str = "udpout:127.0.0.1:14540"
    gcs_url: str | None = None
    vehicle: VehicleParams = field(default_factory=VehicleParams.mambo)
    sim: SimConfig = field(default_factory=SimConfig)
    payload_kg: float = 0.0
    speed: float = 1.0
    lockstep: bool = False
    # long enough that a loaded machine's stall of the app (GC, CPU contention) does not make the
    # emulator free-run mid-flight and break lockstep's determinism; short enough for failsafes
    lockstep_idle_s: float = 0.5
    duration_s: float | None = None
    system_id: int = 1
    component_id: int = 1
    signing: SigningConfig | None = None
    heartbeat_period_s: float = 1.0
    stream_rates_hz: Mapping[int, float] | None = None
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    offboard_loss_timeout_s: float = 1.0
    takeoff_alt_m: float = 1.0
    land_speed_m_s: float = 0.5
    personality: str = "px4"
    arming_delay_s: float = 3.0
    strict_attitude: bool = True
    strict_streams: bool = True
    offboard_loss_action: int = 0
    px4_mode_after_disarm: bool = False
    ardupilot_stream_rate_hz: float = 4.0
    gps: GpsParams = field(default_factory=GpsParams)
    battery: BatteryParams | None = None
    flight_log_dir: str | None = None
    flight_log_cap_bytes: int = DEFAULT_CAP_BYTES
    estimate_fault: tuple[float, float] | None = None

    @property
    def battery_params(self) -> BatteryParams:
        """The pack flown: ``battery`` or the vehicle's default."""
        return self.battery if self.battery is not None else BatteryParams.for_mass(self.vehicle.mass_kg)

    def __post_init__(self) -> None:
        f = self.estimate_fault
        if f is not None and not (len(f) == 2 and all(isinstance(x, (int, float)) and math.isfinite(x) for x in f)
                                  and f[0] >= 0 and abs(f[1]) <= math.pi):
            raise ValueError(f"estimate_fault must be (at_s >= 0, roll_rad within +-pi), got {f!r}")
        r = self.ardupilot_stream_rate_hz
        if not (isinstance(r, (int, float)) and not isinstance(r, bool) and math.isfinite(r) and 0 <= r <= 50):
            raise ValueError(f"ardupilot_stream_rate_hz must be in [0, 50] Hz, got {r!r}")
        if not isinstance(self.gps, GpsParams):
            raise ValueError(f"gps must be GpsParams, got {type(self.gps).__name__}")
        if self.battery is not None and not isinstance(self.battery, BatteryParams):
            raise ValueError(f"battery must be BatteryParams or None, got {type(self.battery).__name__}")
        if self.offboard_loss_action not in (0, 3, 4, 5) or isinstance(self.offboard_loss_action, bool):
            raise ValueError(f"offboard_loss_action must be 0, 3, 4 or 5 (COM_OBL_RC_ACT), "
                             f"got {self.offboard_loss_action!r}")
        for name in ("strict_attitude", "strict_streams", "px4_mode_after_disarm"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        if self.flight_log_dir is not None and (not isinstance(self.flight_log_dir, str) or not self.flight_log_dir):
            raise ValueError(f"flight_log_dir must be a directory path or None, got {self.flight_log_dir!r}")
        c = self.flight_log_cap_bytes
        if isinstance(c, bool) or not isinstance(c, int) or not (c == 0 or c >= 1024):
            raise ValueError(f"flight_log_cap_bytes must be 0 (no flight logs) or an integer >= 1024, got {c!r}")
        if self.personality not in PERSONALITIES:
            raise ValueError(f"personality must be one of {', '.join(PERSONALITIES)}, got {self.personality!r}")
        a = self.arming_delay_s
        if not (isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) and a >= 0):
            raise ValueError(f"arming_delay_s must be a finite number >= 0 s, got {a!r}")
        if not isinstance(self.mavlink_url, str) or not self.mavlink_url.strip():
            raise ValueError(f"mavlink_url must be a connection string, got {self.mavlink_url!r}")
        if self.gcs_url is not None and (not isinstance(self.gcs_url, str) or not self.gcs_url.strip()):
            raise ValueError(f"gcs_url must be a connection string or None, got {self.gcs_url!r}")
        if not isinstance(self.vehicle, VehicleParams):
            raise ValueError(f"vehicle must be VehicleParams, got {type(self.vehicle).__name__}")
        if not isinstance(self.sim, SimConfig):
            raise ValueError(f"sim must be SimConfig, got {type(self.sim).__name__}")
        p = self.payload_kg
        if not (isinstance(p, (int, float)) and math.isfinite(p) and 0.0 <= p <= self.vehicle.max_payload_kg):
            raise ValueError(f"payload must be in [0, {self.vehicle.max_payload_kg * 1e3:g}] g, got "
                             f"{p * 1e3 if isinstance(p, (int, float)) else p!r} g")
        for name in ("speed", "lockstep_idle_s", "heartbeat_period_s", "offboard_loss_timeout_s",
                     "takeoff_alt_m", "land_speed_m_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if self.duration_s is not None and not (isinstance(self.duration_s, (int, float))
                                                and math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"duration_s must be > 0 s or None, got {self.duration_s!r}")
        for name in ("system_id", "component_id"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 254:
                raise ValueError(f"{name} must be an integer 1..254, got {v!r}")
        for mid, hz in (self.stream_rates_hz or {}).items():
            if mid not in DEFAULT_STREAM_RATES_HZ:
                raise ValueError(f"stream_rates_hz: message id {mid!r} is not a stream "
                                 f"(streams: {sorted(DEFAULT_STREAM_RATES_HZ)})")
            if not (isinstance(hz, (int, float)) and not math.isnan(hz) and hz >= 0):
                raise ValueError(f"stream_rates_hz[{mid}] must be >= 0 Hz (inf = every period), got {hz!r}")
        for name, lo, hi in (("home_lat_deg", -90, 90), ("home_lon_deg", -180, 180), ("home_alt_m", -500, 9000)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"{name} must be in [{lo}, {hi}], got {v!r}")

"""How to reach a vehicle and fly it (``fxt fly``, ``fxt tui``), and how to launch the bundled emulator.

Enumerated choices are enums (``str`` enums, so they compare equal to their command-line spelling);
a bad value raises ValueError at construction, before anything is opened.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from controllers.cascade import ControllerKind
from controllers.types import SetpointMode
from link.profiles import PX4


PHYSICS_RATE_HZ = 1000  # the emulator's fixed RK4 step: a control period is a whole number of steps


class Autopilot(str, enum.Enum):
    """Which autopilot profile to fly (``link.profiles``): AUTO reads it from HEARTBEAT.autopilot."""

    AUTO = "auto"
    PX4 = "px4"
    ARDUPILOT = "ardupilot"


class Personality(str, enum.Enum):
    """Which autopilot the bundled emulator imitates."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"


def check_control_rate(rate_hz: float) -> int:
    """The control rate as whole Hz dividing the emulator's physics rate (ValueError otherwise);
    the one place this rule is checked on the GCS side."""
    if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and float(rate_hz).is_integer()
            and rate_hz > 0 and PHYSICS_RATE_HZ % int(rate_hz) == 0):
        raise ValueError(f"--rate must divide {PHYSICS_RATE_HZ} Hz, the physics rate (e.g. 100, 200, 250, 500), "
                         f"got {rate_hz:g}")
    return int(rate_hz)


@dataclass(frozen=True)
class LaunchConfig:
    """The bundled emulator of a flight (``--sim``): typed, turned into argv only at the subprocess
    boundary (:func:`gcs.flight.launch.sim_argv`).

    payload_g: on board at start, grams; rate_hz: its control (telemetry) rate; noise: the sensor
    noise scale (1.0 = the default standard deviations); signing_key_file: the same key as the GCS;
    arming_delay_s: the ArduPilot personality's EKF start-up (None: the emulator's default);
    extra_args: more ``fxt sim`` flags, verbatim (subprocess only)."""

    port: int
    payload_g: float = 0.0
    seed: int = 0
    rate_hz: int = 200
    noise: float = 0.0
    lockstep: bool = False
    signing_key_file: str | None = None
    personality: Personality = Personality.PX4
    arming_delay_s: float | None = None
    extra_args: tuple[str, ...] = ()


@dataclass
class FlightOptions:
    """How to reach the vehicle and fly it (``fxt fly`` and ``fxt tui``).

    Link: connect_url, baud, signing_key_file, vehicle_timeout_s, log_dir. Control: controller,
    setpoint, rate_hz (Hz), autopilot, max_thrust_n (thrust scale override, N; None: from the
    vehicle's parameters), tuning (the vehicle tuning: controllers.tuning), thrust_ceiling, accept_degraded.
    target_system: the vehicle's system id (None: the first autopilot heard); label: prefix of
    progress lines. Emulator launch: sim (start the bundled emulator as a subprocess on
    loopback), sim_in_process (run it in this process instead, on the engine's loop: tests,
    screenshots), lockstep, seed, noise, personality, sim_extra_args.
    """

    connect_url: str = "udpin:0.0.0.0:14540"
    sim: bool = False
    lockstep: bool = False
    controller: ControllerKind = ControllerKind.FXT
    setpoint: SetpointMode = SetpointMode.ATTITUDE
    rate_hz: float = 200.0
    seed: int = 0
    noise: float = 0.0
    log_dir: str | None = None
    vehicle_timeout_s: float = 15.0
    baud: int | None = None
    verbose: bool = True
    sim_extra_args: tuple[str, ...] = field(default_factory=tuple)
    signing_key_file: str | None = None
    sim_in_process: bool = False
    autopilot: Autopilot = Autopilot.AUTO
    max_thrust_n: float | None = None
    personality: Personality = Personality.PX4
    tuning: str = "auto"  # a controllers.tuning preset name, a tuning JSON file, or auto (from the vehicle)
    thrust_ceiling: float = 0.9  # collective thrust never commanded above this (normalised, 0..1]
    accept_degraded: bool = False  # exit 0 for a degraded (not failed) flight
    # After a link drop, how long the landing re-sends LAND until the vehicle acknowledges it, s
    # (``fxt fly --recover-timeout``); the landing itself then has LAND_TIMEOUT_S.
    recover_timeout_s: float = 60.0
    # The vehicle's system id when several share the link (``--sysid``; None: the first autopilot heard).
    target_system: int | None = None
    label: str = ""  # prefixed to progress lines (a fleet's " [vehicle 2]")
    # The real-time loop's busy-wait before each deadline, s (None: none, the deadlines are slept to
    # on a timerfd where there is one, else link.streamer's default spin; a fleet of loops on one
    # event loop spins less, or the spins would fill the period).
    spin_s: float | None = None

    def __post_init__(self) -> None:
        ts = self.target_system
        if ts is not None and (isinstance(ts, bool) or not isinstance(ts, int) or not 1 <= ts <= 254):
            raise ValueError(f"--sysid must be an integer 1..254, got {ts!r}")
        sp = self.spin_s
        if sp is not None and not (isinstance(sp, (int, float)) and math.isfinite(sp) and 0 <= sp <= 0.005):
            shown = f"{sp * 1e3:.6g}" if isinstance(sp, (int, float)) else repr(sp)
            raise ValueError(f"--loop-spin must be in [0, 5] ms, got {shown}")
        if not (isinstance(self.thrust_ceiling, (int, float)) and math.isfinite(self.thrust_ceiling)
                and 0.2 <= self.thrust_ceiling <= 1.0):
            raise ValueError(f"--thrust-ceiling must be in [0.2, 1], got {self.thrust_ceiling!r}")
        self.controller = ControllerKind(self.controller)
        self.setpoint = SetpointMode(self.setpoint)
        self.autopilot = Autopilot(self.autopilot)
        self.personality = Personality(self.personality)

    @property
    def launches_emulator(self) -> bool:
        return self.sim or self.sim_in_process

    def launch(self, port: int, payload_g: float = 0.0) -> LaunchConfig:
        """The bundled emulator for this flight, sending to ``port`` on loopback."""
        ardupilot = self.personality is Personality.ARDUPILOT
        return LaunchConfig(port=port, payload_g=payload_g, seed=self.seed, rate_hz=int(self.rate_hz),
                            noise=self.noise, lockstep=self.lockstep, signing_key_file=self.signing_key_file,
                            personality=self.personality,
                            arming_delay_s=SIM_ARMING_DELAY_S if ardupilot else None,
                            extra_args=tuple(self.sim_extra_args))


SIM_ARMING_DELAY_S = 0.75  # the bundled ArduPilot personality's EKF start-up with --sim (SITL: 35-45 s)

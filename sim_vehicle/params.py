"""Parameters of the emulated vehicle (the plant's truth) and of the simulation.

Sources: reference/mambo-params.md (MathWorks asbQuadcopter "Mambo" model) and control-spec §4
(assumptions). Frames: NED world, FRD body (x forward, y right, z down).

Rotor layout (body FRD, per-axis arm offset ``xy = d*sqrt(2)/2``, d = 62.4 mm)::

        front (+x)
    D1 (+xy, -xy)   D2 (+xy, +xy)        D1 front-left,  spin +1
                X                         D2 front-right, spin -1
    D4 (-xy, -xy)   D3 (-xy, +xy)        D3 rear-right,  spin +1
                                          D4 rear-left,   spin -1

Each rotor's thrust ``T_i >= 0`` acts along -z_body (up). With the rotor positions above,
``r_i x (0, 0, -T_i)`` gives

    tau_x = xy (T1 - T2 - T3 + T4)      left rotors harder -> roll right (+p)
    tau_y = xy (T1 + T2 - T3 - T4)      front rotors harder -> nose up (+q)
    tau_z = c  (s1 T1 + s2 T2 + s3 T3 + s4 T4),   s = rotor_spin = (1, -1, 1, -1)

with ``c = k/b = torque_coeff_m`` (Cq r / Ct = 2.41 mm). ``rotor_spin`` is the sign of each
rotor's reaction torque about body +z: with the default, rotors 1 and 3 turn counter-clockwise
seen from above, so their drag reaction turns the body clockwise seen from above (yaw right,
+r), and ``tau_z = c (T1 - T2 + T3 - T4)`` (control-spec §2.2). The physics and the mixer both
read ``rotor_spin``, so flipping it to (-1, 1, -1, 1) only swaps which diagonal speeds up for a
yaw command; the FRD torque convention seen from outside is unchanged. The rotor plane sits
15.9 mm above the centre of mass; a thrust along the body z axis through that offset makes no
moment, so the offset is not modelled.

Assumptions (stated, not published): mass 69 g (the brief) with the published 63 g inertia;
a 20 ms first-order motor lag (the Simulink model has none); a small isotropic linear drag; a
payload rigidly fixed at the centre of mass that grows the whole inertia by 10 % per 30 g and,
on yaw, adds a 5e-5 N m bias and a 2e-5 N m ripple at 1.5 Hz per 30 g (control-spec §4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from controllers.model import NominalModel, require_nonnegative, require_positive

__all__ = ["VehicleParams", "NoiseConfig", "WindConfig", "SimConfig", "VEHICLE_PRESETS"]

VEHICLE_PRESETS = ("mambo", "px4-sih")  # VehicleParams.preset names (fxt sim --vehicle)

_PAYLOAD_REF_KG = 0.030  # control-spec §4 quotes the payload effects per 30 g
_NOMINAL_YAW_LIMIT_NM = NominalModel().yaw_torque_limit_nm  # the yaw law's headroom with 30 g


def _require(cond: bool, message: str) -> None:
    if not cond:
        raise ValueError(message)


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """True physical parameters of the emulated quadrotor (SI units).

    mass_kg: take-off mass without payload (kg). gravity_m_s2 (m/s^2).
    jxx/jyy/jzz_kg_m2: principal inertia without payload (kg m^2), FRD axes.
    arm_xy_m: per-axis offset of each rotor from the centre of mass (m).
    rotor_max_thrust_n / rotor_min_thrust_n: per-rotor thrust limits while armed (N); the
        minimum is the armed idle (the motor command floor 10/500 of the Simulink map); a
        disarmed vehicle's rotors are stopped (0 N).
    torque_coeff_m: reaction torque per newton of thrust, c = k/b (m).
    motor_tau_s: first-order time constant of thrust following its command (s).
    rotor_spin: sign of each rotor's reaction torque about body +z (see the module docstring);
        must be +-(1, -1, 1, -1).
    linear_drag_n_per_m_s: isotropic linear drag, force = -drag * (v - wind) (N per m/s).
    max_payload_kg: the heaviest payload the emulator accepts (kg).
    payload_inertia_frac_per_kg: relative growth of every principal inertia per kg of payload
        (1/kg); 0.1/0.03 = +10 % per 30 g.
    payload_yaw_bias_nm_per_kg / payload_yaw_ripple_nm_per_kg: yaw disturbance torque per kg of
        payload (N m/kg): bias + ripple * sin(2 pi f t); 5e-5 and 2e-5 N m per 30 g.
    payload_yaw_ripple_hz: frequency f of the ripple (Hz).
    angular_drag_nm_per_rad_s: first-order angular damper, torque = -drag * body rate (N m per
        rad/s, each axis; SIH_KDW); 0 for the Mambo model.
    """

    mass_kg: float = 0.069
    gravity_m_s2: float = 9.81
    jxx_kg_m2: float = 5.82857e-5
    jyy_kg_m2: float = 7.16914e-5
    jzz_kg_m2: float = 1.0e-4
    arm_xy_m: float = 0.04412
    rotor_max_thrust_n: float = 0.3266
    rotor_min_thrust_n: float = 0.0065
    torque_coeff_m: float = 2.41e-3
    motor_tau_s: float = 0.020
    rotor_spin: tuple[int, int, int, int] = (1, -1, 1, -1)
    linear_drag_n_per_m_s: float = 0.01
    max_payload_kg: float = 0.060
    payload_inertia_frac_per_kg: float = 0.10 / _PAYLOAD_REF_KG
    payload_yaw_bias_nm_per_kg: float = 5.0e-5 / _PAYLOAD_REF_KG
    payload_yaw_ripple_nm_per_kg: float = 2.0e-5 / _PAYLOAD_REF_KG
    payload_yaw_ripple_hz: float = 1.5
    angular_drag_nm_per_rad_s: float = 0.0

    def __post_init__(self) -> None:
        for name in (
            "mass_kg", "gravity_m_s2", "jxx_kg_m2", "jyy_kg_m2", "jzz_kg_m2", "arm_xy_m",
            "rotor_max_thrust_n", "torque_coeff_m", "motor_tau_s",
        ):
            require_positive(name, getattr(self, name))
        for name in (
            "rotor_min_thrust_n", "linear_drag_n_per_m_s", "max_payload_kg",
            "payload_inertia_frac_per_kg", "payload_yaw_bias_nm_per_kg",
            "payload_yaw_ripple_nm_per_kg", "payload_yaw_ripple_hz", "angular_drag_nm_per_rad_s",
        ):
            require_nonnegative(name, getattr(self, name))
        _require(self.rotor_min_thrust_n < self.rotor_max_thrust_n,
                 f"rotor_min_thrust_n ({self.rotor_min_thrust_n!r}) must be < rotor_max_thrust_n "
                 f"({self.rotor_max_thrust_n!r})")
        spin = tuple(self.rotor_spin)
        _require(spin in ((1, -1, 1, -1), (-1, 1, -1, 1)),
                 f"rotor_spin must be (1, -1, 1, -1) or (-1, 1, -1, 1) (diagonal pairs turn the same "
                 f"way), got {self.rotor_spin!r}")
        object.__setattr__(self, "rotor_spin", spin)
        _require(self.max_thrust_n > self.mass_kg * self.gravity_m_s2,
                 f"4 x rotor_max_thrust_n ({self.max_thrust_n:.4g} N) must exceed the weight "
                 f"({self.mass_kg * self.gravity_m_s2:.4g} N), or the vehicle cannot hover")

    @classmethod
    def mambo(cls) -> "VehicleParams":
        """The Parrot-Mambo-sized default: 69 g, published 63 g inertia, 20 ms motor lag."""
        return cls()

    @classmethod
    def px4_sih(cls) -> "VehicleParams":
        """PX4 SITL's SIH quadrotor (simulator_sih/sih_params.c defaults, airframe 10040_sihsim_quadx):
        mass 1 kg (SIH_MASS), inertia 0.025/0.025/0.030 kg m^2 (SIH_IXX/IYY/IZZ), 5 N per rotor
        (SIH_T_MAX), reaction torque 0.1 N m at full thrust (SIH_Q_MAX: c = Q_MAX/T_MAX = 0.02 m),
        lever 0.2 m per axis (SIH_L_ROLL/PITCH), rotor lag 0.05 s (SIH_T_TAU), linear drag 1.0 N
        per m/s (SIH_KDV), angular damper 0.025 N m per rad/s (SIH_KDW). SIH's rotors stop at a
        zero command (no armed idle thrust). Payload effects per kg as the Mambo model's."""
        return cls(mass_kg=1.0, jxx_kg_m2=0.025, jyy_kg_m2=0.025, jzz_kg_m2=0.030, arm_xy_m=0.2,
                   rotor_max_thrust_n=5.0, rotor_min_thrust_n=0.0, torque_coeff_m=0.02, motor_tau_s=0.05,
                   linear_drag_n_per_m_s=1.0, angular_drag_nm_per_rad_s=0.025, max_payload_kg=0.5)

    @classmethod
    def preset(cls, name: str) -> "VehicleParams":
        """A vehicle by name (``VEHICLE_PRESETS``: mambo, px4-sih); ValueError for another name."""
        makers = {"mambo": cls.mambo, "px4-sih": cls.px4_sih}
        if name not in makers:
            raise ValueError(f"vehicle must be one of {', '.join(VEHICLE_PRESETS)}, got {name!r}")
        return makers[name]()

    # ---- derived figures ----------------------------------------------------------------
    @property
    def max_thrust_n(self) -> float:
        """Collective thrust with every rotor at its maximum (N); the wire's thrust 1.0."""
        return 4.0 * self.rotor_max_thrust_n

    @property
    def max_torque_roll_nm(self) -> float:
        """Largest roll torque, two rotors at max and two at min (N m); torque-mode scale."""
        return 2.0 * self.arm_xy_m * (self.rotor_max_thrust_n - self.rotor_min_thrust_n)

    @property
    def max_torque_pitch_nm(self) -> float:
        """Largest pitch torque (N m); equal to roll for the X layout."""
        return 2.0 * self.arm_xy_m * (self.rotor_max_thrust_n - self.rotor_min_thrust_n)

    @property
    def max_torque_yaw_nm(self) -> float:
        """Largest yaw torque, one diagonal at max and the other at min (N m)."""
        return 2.0 * self.torque_coeff_m * (self.rotor_max_thrust_n - self.rotor_min_thrust_n)

    @property
    def hover_thrust_n(self) -> float:
        """Weight without payload (N)."""
        return self.mass_kg * self.gravity_m_s2

    def inertia_kg_m2(self, payload_kg: float = 0.0) -> tuple[float, float, float]:
        """Principal inertia with ``payload_kg`` on board (kg m^2)."""
        k = 1.0 + self.payload_inertia_frac_per_kg * payload_kg
        return (self.jxx_kg_m2 * k, self.jyy_kg_m2 * k, self.jzz_kg_m2 * k)

    def nominal(self) -> NominalModel:
        """The controller's own copy: nominal mass and inertia, no payload, this vehicle's
        thrust and torque scales (DESIGN.md: the controller never reads the plant's truth)."""
        return NominalModel(
            mass_kg=self.mass_kg,
            gravity_m_s2=self.gravity_m_s2,
            jxx_kg_m2=self.jxx_kg_m2,
            jyy_kg_m2=self.jyy_kg_m2,
            jzz_kg_m2=self.jzz_kg_m2,
            max_thrust_n=self.max_thrust_n,
            max_torque_roll_nm=self.max_torque_roll_nm,
            max_torque_pitch_nm=self.max_torque_pitch_nm,
            max_torque_yaw_nm=self.max_torque_yaw_nm,
            yaw_torque_limit_nm=min(_NOMINAL_YAW_LIMIT_NM, 0.9 * self.max_torque_yaw_nm),
        )


@dataclass(frozen=True, slots=True)
class NoiseConfig:
    """Standard deviations of the Gaussian noise on measured states (default: none).

    pos_std_m (m, each NED axis), vel_std_m_s (m/s, each axis), att_std_rad (rad, each Euler
    angle), rate_std_rad_s (rad/s, each body rate).
    """

    pos_std_m: float = 0.0
    vel_std_m_s: float = 0.0
    att_std_rad: float = 0.0
    rate_std_rad_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("pos_std_m", "vel_std_m_s", "att_std_rad", "rate_std_rad_s"):
            require_nonnegative(name, getattr(self, name))

    @property
    def is_zero(self) -> bool:
        return not (self.pos_std_m or self.vel_std_m_s or self.att_std_rad or self.rate_std_rad_s)

    @classmethod
    def scaled(cls, scale: float) -> "NoiseConfig":
        """``scale`` times a typical small-drone estimator: 3 mm, 0.03 m/s (the noisy runs of
        control-spec §4), 0.2 deg, 0.5 deg/s."""
        require_nonnegative("noise scale", scale)
        return cls(3e-3 * scale, 0.03 * scale, math.radians(0.2) * scale, math.radians(0.5) * scale)


@dataclass(frozen=True, slots=True)
class WindConfig:
    """Wind: a mean velocity plus a first-order Gauss-Markov gust on each axis (default calm).

    mean_ned_m_s: mean air velocity in NED (m/s); (2, 0, 0) blows towards the north.
    gust_std_m_s: stationary standard deviation of the gust on each axis (m/s).
    gust_tau_s: correlation time of the gust (s).
    """

    mean_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    gust_tau_s: float = 1.0

    def __post_init__(self) -> None:
        mean = tuple(self.mean_ned_m_s)
        _require(len(mean) == 3, f"mean_ned_m_s must have 3 components (N, E, D), got {self.mean_ned_m_s!r}")
        for i, v in enumerate(mean):
            _require(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v),
                     f"mean_ned_m_s[{i}] must be a finite number, got {v!r}")
        object.__setattr__(self, "mean_ned_m_s", tuple(float(v) for v in mean))
        require_nonnegative("gust_std_m_s", self.gust_std_m_s)
        require_positive("gust_tau_s", self.gust_tau_s)

    @property
    def is_calm(self) -> bool:
        return self.gust_std_m_s == 0.0 and not any(self.mean_ned_m_s)


@dataclass(frozen=True, slots=True)
class SimConfig:
    """How the simulation runs.

    physics_rate_hz: RK4 step rate (Hz). onboard_rate_hz: the onboard attitude/rate loop (Hz).
    control_rate_hz: the offboard control period the sensors are sampled at (Hz). Both must
        divide physics_rate_hz exactly.
    sensor_delay_samples: measurement delay in control periods (0 = none, 1 = Parrot's
        ``sensordelay = 1``).
    noise, wind: see NoiseConfig, WindConfig. seed: seeds every random stream (int).
    payload_yaw_effects: apply the payload's yaw bias and ripple torque (control-spec §4).
    """

    physics_rate_hz: int = 1000
    control_rate_hz: int = 200
    onboard_rate_hz: int = 500
    sensor_delay_samples: int = 1
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    wind: WindConfig = field(default_factory=WindConfig)
    seed: int = 0
    payload_yaw_effects: bool = True

    def __post_init__(self) -> None:
        for name in ("physics_rate_hz", "control_rate_hz", "onboard_rate_hz"):
            v = getattr(self, name)
            _require(_is_int(v) and v > 0, f"{name} must be an integer > 0 (Hz), got {v!r}")
        _require(self.physics_rate_hz % self.onboard_rate_hz == 0,
                 f"onboard_rate_hz ({self.onboard_rate_hz}) must divide physics_rate_hz "
                 f"({self.physics_rate_hz}) exactly")
        _require(self.physics_rate_hz % self.control_rate_hz == 0,
                 f"control_rate_hz ({self.control_rate_hz}) must divide physics_rate_hz "
                 f"({self.physics_rate_hz}) exactly")
        _require(_is_int(self.sensor_delay_samples) and 0 <= self.sensor_delay_samples <= 1000,
                 f"sensor_delay_samples must be an integer in [0, 1000], got {self.sensor_delay_samples!r}")
        _require(isinstance(self.noise, NoiseConfig),
                 f"noise must be a NoiseConfig, got {type(self.noise).__name__}")
        _require(isinstance(self.wind, WindConfig),
                 f"wind must be a WindConfig, got {type(self.wind).__name__}")
        _require(_is_int(self.seed), f"seed must be an integer, got {self.seed!r}")
        _require(isinstance(self.payload_yaw_effects, bool),
                 f"payload_yaw_effects must be a bool, got {self.payload_yaw_effects!r}")

    @property
    def physics_dt_s(self) -> float:
        return 1.0 / self.physics_rate_hz

    @property
    def control_dt_s(self) -> float:
        return 1.0 / self.control_rate_hz

    @property
    def onboard_dt_s(self) -> float:
        return 1.0 / self.onboard_rate_hz

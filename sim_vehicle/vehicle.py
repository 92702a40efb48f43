"""The emulated vehicle without MAVLink: physics + onboard flight controller + sensors + wind.

``SimVehicle`` is what the MAVLink server and the in-process simulation both drive::

    v = SimVehicle(payload_kg=0.02)
    v.armed = True
    v.set_attitude_target(0.0, 0.0, 0.0, 0.6, yaw_rate_rad_s=0.0)
    for _ in range(200):                 # one second at the 200 Hz control rate
        est = v.measure()                # noisy, delayed StateEstimate
        ...                              # offboard controller -> next set_*_target
        v.step(0.005)

Onboard loop (PX4-like, at ``SimConfig.onboard_rate_hz`` on the true state): the latched command
selects the mode:

* attitude (``set_attitude_target``): roll/pitch attitude PID and yaw-rate loop of
  ``controllers.attitude`` (eq. 6 corrected, E6); the yaw-rate reference is the command's body
  yaw rate, or, when that is None, ``yaw_rate_from_angle`` of the command's yaw;
* rate (``set_rate_target``): body-rate P+I loops on p, q, r;
* torque (``set_torque_target``): normalised torques straight to the mixer (the paper-exact path);
* idle (``set_motors_idle``, or nothing commanded): rotors at the armed idle thrust.

Then the PX4-like mixer (sim_vehicle/mixer.py) and the rotors. A disarmed vehicle's rotors are
stopped. The onboard loop knows only the nominal inertia (no payload) and resets its integrators
while the vehicle rests on the ground (as PX4 does while landed).
"""

from __future__ import annotations

import enum
import math
import numbers
import random

import numpy as np

from controllers.attitude import AttitudeController, AttitudeGains, attitude_update
from controllers.jit import kernel
from controllers.pid import PidAxis, PidGains
from controllers.types import StateEstimate
from sim_vehicle.mixer import Mixer, mixer_mix
from sim_vehicle.params import SimConfig, VehicleParams
from sim_vehicle.physics import (S_ON_GROUND, S_P, S_Q, S_QW, S_QX, S_QY, S_QZ, S_R, RigidBody, quaternion_euler,
                                 rigid_body_step)
from sim_vehicle.sensors import Sensors
from sim_vehicle.yaw_tracking import BodyRateYaw, body_rate_yaw

__all__ = ["SimVehicle", "CommandMode"]


class CommandMode(str, enum.Enum):
    """Which latched command the onboard loop is flying."""

    IDLE = "idle"
    ATTITUDE = "attitude"
    RATE = "rate"
    TORQUE = "torque"


# module-level aliases: looking an Enum member up on its class costs ~0.2 us on the hot path
_IDLE = CommandMode.IDLE
_ATTITUDE = CommandMode.ATTITUDE
_RATE = CommandMode.RATE
_TORQUE = CommandMode.TORQUE


def _num(name: str, value: object) -> float:
    """``value`` as a finite float, else ValueError (bool and str are not numbers here)."""
    if type(value) is float:  # fast path: the setters run at the control rate
        if value - value == 0.0:  # false for inf and nan
            return value
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return v


def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else (hi if v > hi else v)


class SimVehicle:
    """Physics (``sim_vehicle.physics.RigidBody``) plus onboard loop, sensors and wind.

    Attributes/properties: ``t_s`` (simulated time, s), ``armed`` (bool), ``payload_kg``,
    ``mode`` (CommandMode), ``on_ground``, ``crashed``, ``rotor_thrusts_n``, ``thrust_n``,
    ``accel_ned``, ``wind_ned_m_s``; ``body`` is the RigidBody (truth, read-only use),
    ``params`` and ``config`` the frozen parameters.
    """

    __slots__ = (
        "params", "config", "body", "attitude", "mixer", "sensors", "_armed", "_mode",
        "_cmd", "_yaw_rate_cmd", "_rotor_cmd", "_steps", "_phys_dt", "_onboard_dt", "_ratio",
        "_rate_hz", "_tlim", "_max_thrust", "_idle_cmd", "_zero_cmd",
        "_rate_p", "_rate_q", "_rate_r", "_wind_rng", "_gust", "_gust_a", "_gust_b",
        "_wind_mean", "_gusty", "_jnom", "_step_dt", "_step_n", "_yaw_tracking", "_yaw_rate_loop", "_v", "_rotor",
        "compiled_step",
    )

    def __init__(self, params: VehicleParams = VehicleParams.mambo(), config: SimConfig = SimConfig(),
                 payload_kg: float = 0.0) -> None:
        if not isinstance(params, VehicleParams):
            raise TypeError(f"params must be VehicleParams, got {type(params).__name__}")
        if not isinstance(config, SimConfig):
            raise TypeError(f"config must be SimConfig, got {type(config).__name__}")
        self.params = params
        self.config = config
        self.body = RigidBody(params, payload_kg=payload_kg,
                              payload_yaw_effects=config.payload_yaw_effects)
        gains = AttitudeGains.default()
        # the flight controller knows the nominal vehicle only (no payload)
        self.attitude = AttitudeController(gains, params.jxx_kg_m2, params.jyy_kg_m2, params.jzz_kg_m2)
        # how the attitude setpoint's yaw and yaw rate become the rate loop's reference: the
        # emulator's own convention unless a personality sets its autopilot's (yaw_tracking.py)
        self._yaw_tracking = BodyRateYaw(gains.yaw_angle_kp, gains.max_yaw_rate_rad_s)
        # the yaw-rate loop of the attitude mode: the attitude controller's own unless a
        # personality sets its autopilot's (sim_vehicle.rate_loop)
        self._yaw_rate_loop = None
        # body-rate loops of the rate mode: the attitude PID's damping gain as the rate P gain
        # (the cascade form of kp e + kd e_dot), a small integral to trim torque biases
        self._rate_p = PidAxis(PidGains(kp=gains.roll.kd, ki=gains.roll.kd, kd=0.0))
        self._rate_q = PidAxis(PidGains(kp=gains.pitch.kd, ki=gains.pitch.kd, kd=0.0))
        self._rate_r = PidAxis(PidGains(kp=gains.yaw_rate_kp, ki=gains.yaw_rate_ki, kd=0.0))
        self.mixer = Mixer(params)
        self.sensors = Sensors(config.noise, config.sensor_delay_samples, config.seed)
        self._rate_hz = config.physics_rate_hz
        self._phys_dt = 1.0 / config.physics_rate_hz
        self._onboard_dt = 1.0 / config.onboard_rate_hz
        self._ratio = config.physics_rate_hz // config.onboard_rate_hz
        self._tlim = (params.max_torque_roll_nm, params.max_torque_pitch_nm, params.max_torque_yaw_nm)
        self._max_thrust = params.max_thrust_n
        self._jnom = (params.jxx_kg_m2, params.jyy_kg_m2, params.jzz_kg_m2)
        self._idle_cmd = (params.rotor_min_thrust_n,) * 4
        self._zero_cmd = (0.0, 0.0, 0.0, 0.0)
        # the compiled step (vehicle_advance): its command vector (V_*), the rotor commands it
        # carries between calls (+ the mixer's saturation), and the attitude loop's torque window
        self._v = np.zeros(V_LEN)
        self._v[V_YT_KP], self._v[V_YT_MAX] = gains.yaw_angle_kp, gains.max_yaw_rate_rad_s
        self._v[V_MAX_THRUST] = params.max_thrust_n
        self._v[V_LX], self._v[V_LY], self._v[V_LZ] = self._tlim
        self._v[V_IDLE] = params.rotor_min_thrust_n
        self._rotor = np.zeros(5)
        self.attitude._set_limits(self._tlim)
        # False: always the interpreted loop (the agreement test flies both)
        self.compiled_step = True
        # wind: mean + first-order Gauss-Markov gust per axis, exact discretisation at the
        # onboard rate: g <- a g + b N(0, 1), a = exp(-dt/tau), b = std sqrt(1 - a^2)
        w = config.wind
        self._wind_mean = w.mean_ned_m_s
        self._gusty = w.gust_std_m_s > 0.0
        a = math.exp(-self._onboard_dt / w.gust_tau_s)
        self._gust_a = a
        self._gust_b = w.gust_std_m_s * math.sqrt(1.0 - a * a)
        self._armed = False
        self._step_dt = -1.0  # step()'s last validated dt_s and its number of physics steps
        self._step_n = 0
        self.reset()

    # ---- set-up -------------------------------------------------------------------------
    def reset(self, x_m: float = 0.0, y_m: float = 0.0, z_m: float = 0.0, yaw_rad: float = 0.0,
              rotor_thrusts_n: tuple[float, float, float, float] | None = None) -> None:
        """Back to t = 0, disarmed, idle command, sensors and wind restarted from the seed.

        The vehicle rests on the ground at (x, y) unless ``z_m < 0`` (NED: in the air, at rest,
        level); ``rotor_thrusts_n`` (N) sets the rotors' initial thrust (default 0). The payload
        is kept.
        """
        self.body.reset(x_m=x_m, y_m=y_m, z_m=z_m, yaw_rad=yaw_rad,
                        rotor_thrusts_n=rotor_thrusts_n or (0.0, 0.0, 0.0, 0.0))
        self._steps = 0
        self._armed = False
        self._mode = _IDLE
        self._cmd = (0.0, 0.0, 0.0, 0.0)
        self._yaw_rate_cmd: float | None = 0.0
        self._rotor_cmd = self._zero_cmd
        self._reset_loops()
        self.sensors.reset()
        self._wind_rng = random.Random(f"fxt-wind-{self.config.seed}")
        self._gust = [0.0, 0.0, 0.0]
        if self._gusty:
            # start the gust in its stationary distribution
            std = self.config.wind.gust_std_m_s
            self._gust = [self._wind_rng.gauss(0.0, std) for _ in range(3)]
        self._apply_wind()

    def place_in_air(self, x_m: float, y_m: float, h_m: float, yaw_rad: float = 0.0,
                     rotor_thrust_total_n: float | None = None) -> None:
        """Put the vehicle at rest, level, at altitude ``h_m`` > 0 (m, up; z = -h) over (x, y)
        (m, NED) with heading ``yaw_rad``, the rotors already at ``rotor_thrust_total_n`` (N,
        split evenly; default the true weight including payload, i.e. an exact hover).

        For airborne scenario starts. Keeps the time, arming and latched command; resets the
        onboard loops and empties the sensor delay line (no samples from before the move)."""
        x = _num("x_m", x_m)
        y = _num("y_m", y_m)
        h = _num("h_m", h_m)
        yaw = _num("yaw_rad", yaw_rad)
        if not h > 0.0:
            raise ValueError(f"h_m must be > 0 (above the ground), got {h_m!r}")
        body = self.body
        total = body.mass_kg * self.params.gravity_m_s2 if rotor_thrust_total_n is None \
            else _num("rotor_thrust_total_n", rotor_thrust_total_n)
        if not 0.0 <= total <= self._max_thrust:
            raise ValueError(f"rotor_thrust_total_n must be in [0, {self._max_thrust}] N, got {total!r}")
        # t_s kept: the payload ripple's phase stays continuous
        body.reset(x_m=x, y_m=y, z_m=-h, yaw_rad=yaw, rotor_thrusts_n=(0.25 * total,) * 4, t_s=body.t_s)
        self._rotor_cmd = body.rotor_thrusts_n
        self._reset_loops()
        self.sensors.clear()

    def _reset_loops(self) -> None:
        self.attitude.reset()
        self._yaw_tracking.reset(self.body.euler_rad[2])
        if self._yaw_rate_loop is not None:
            self._yaw_rate_loop.reset()
        self._rate_p.reset()
        self._rate_q.reset()
        self._rate_r.reset()

    def _apply_wind(self) -> None:
        b = self.body
        mn, me, md = self._wind_mean
        g = self._gust
        b.wind_n = mn + g[0]
        b.wind_e = me + g[1]
        b.wind_d = md + g[2]

    # ---- properties ---------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Simulated time since reset (s)."""
        return self._steps / self._rate_hz

    @property
    def armed(self) -> bool:
        """Armed rotors spin (idle thrust with no command); disarmed rotors are stopped.
        Disarming also drops the latched command (back to idle)."""
        return self._armed

    @armed.setter
    def armed(self, value: bool) -> None:
        if not isinstance(value, bool):
            raise ValueError(f"armed must be a bool, got {value!r}")
        if value != self._armed:
            self._armed = value
            self._reset_loops()
            if not value:
                self._mode = _IDLE

    @property
    def mode(self) -> CommandMode:
        return self._mode

    @property
    def payload_kg(self) -> float:
        """Payload on board (kg), unknown to the onboard loop. Setting it changes the true mass
        and inertia at once; outside [0, max_payload_kg] raises ValueError and changes nothing."""
        return self.body.payload_kg

    @payload_kg.setter
    def payload_kg(self, value: float) -> None:
        self.body.payload_kg = _num("payload_kg", value)  # validates the range

    @property
    def on_ground(self) -> bool:
        return self.body.on_ground

    @property
    def crashed(self) -> bool:
        return self.body.crashed

    @property
    def rotor_thrusts_n(self) -> tuple[float, float, float, float]:
        """Actual (lagged) rotor thrusts D1..D4 (N)."""
        return self.body.rotor_thrusts_n

    @property
    def rotor_commands_n(self) -> tuple[float, float, float, float]:
        """The rotor thrusts the mixer last commanded (N)."""
        return self._rotor_cmd

    @property
    def thrust_n(self) -> float:
        """Actual collective thrust (N)."""
        return self.body.thrust_n

    @property
    def accel_ned(self) -> tuple[float, float, float]:
        """True acceleration (m/s^2, NED) with the current rotor thrusts."""
        return self.body.accel_ned_m_s2

    @property
    def wind_ned_m_s(self) -> tuple[float, float, float]:
        """Air velocity now (mean + gust) (m/s, NED)."""
        b = self.body
        return (b.wind_n, b.wind_e, b.wind_d)

    @property
    def yaw_tracking(self):
        """The autopilot's yaw-setpoint model (sim_vehicle.yaw_tracking): BodyRateYaw (default),
        Px4Yaw or ArduPilotYaw. Setting it resets it to the current heading."""
        return self._yaw_tracking

    @yaw_tracking.setter
    def yaw_tracking(self, model) -> None:
        for name in ("reset", "new_setpoint", "update"):
            if not callable(getattr(model, name, None)):
                raise TypeError(f"yaw_tracking needs reset/new_setpoint/update, got {type(model).__name__}")
        model.reset(self.body.euler_rad[2])
        self._yaw_tracking = model

    @property
    def yaw_rate_loop(self):
        """The attitude mode's yaw-rate loop: None (the attitude controller's PI, default) or an
        object with ``reset()`` and ``update(r_sp, r, dt) -> yaw torque (N m)`` (e.g.
        sim_vehicle.rate_loop.Px4YawRateLoop). Setting it resets it."""
        return self._yaw_rate_loop

    @yaw_rate_loop.setter
    def yaw_rate_loop(self, loop) -> None:
        if loop is not None:
            for name in ("reset", "update"):
                if not callable(getattr(loop, name, None)):
                    raise TypeError(f"yaw_rate_loop needs reset/update, got {type(loop).__name__}")
            loop.reset()
        self._yaw_rate_loop = loop

    # ---- commands (latched until replaced) ----------------------------------------------
    def set_attitude_target(self, roll_rad: float, pitch_rad: float, yaw_rad: float, thrust_norm: float,
                            yaw_rate_rad_s: float | None = None) -> None:
        """Track roll/pitch (rad) and, if ``yaw_rate_rad_s`` is None, the yaw angle ``yaw_rad``,
        else the body yaw rate (rad/s, ``yaw_rad`` ignored); collective thrust ``thrust_norm``
        in [0, 1] of max_thrust_n (clamped). Non-finite input raises ValueError, nothing changes."""
        if (type(roll_rad) is float and type(pitch_rad) is float and type(yaw_rad) is float
                and type(thrust_norm) is float and type(yaw_rate_rad_s) is float
                and (roll_rad - roll_rad) + (pitch_rad - pitch_rad) + (yaw_rad - yaw_rad)
                + (thrust_norm - thrust_norm) + (yaw_rate_rad_s - yaw_rate_rad_s) == 0.0):
            # fast path (called at the control rate): five finite floats (x - x is nan for inf
            # and nan, and a nan makes the sum nan)
            r, p, y, yr = roll_rad, pitch_rad, yaw_rad, yaw_rate_rad_s
            t = 0.0 if thrust_norm < 0.0 else (1.0 if thrust_norm > 1.0 else thrust_norm)
        else:
            r = _num("roll_rad", roll_rad)
            p = _num("pitch_rad", pitch_rad)
            y = _num("yaw_rad", yaw_rad)
            t = _clamp(_num("thrust_norm", thrust_norm), 0.0, 1.0)
            yr = None if yaw_rate_rad_s is None else _num("yaw_rate_rad_s", yaw_rate_rad_s)
        if self._mode is not _ATTITUDE:
            self._reset_loops()
        self._cmd = (r, p, y, t)
        self._yaw_rate_cmd = yr
        self._mode = _ATTITUDE
        self._yaw_tracking.new_setpoint(y)

    def set_collective_thrust(self, thrust_norm: float) -> None:
        """A new collective thrust (0..1, clamped) for the latched attitude/rate/torque command,
        leaving its angles and the yaw model's setpoint as they are (no new setpoint)."""
        t = _clamp(_num("thrust_norm", thrust_norm), 0.0, 1.0)
        c0, c1, c2, _ = self._cmd
        self._cmd = (c0, c1, c2, t)

    def set_rate_target(self, p_rad_s: float, q_rad_s: float, r_rad_s: float, thrust_norm: float) -> None:
        """Track body rates (rad/s, FRD) with collective thrust ``thrust_norm`` in [0, 1]
        (clamped) (MAVSDK set_attitude_rate)."""
        p = _num("p_rad_s", p_rad_s)
        q = _num("q_rad_s", q_rad_s)
        r = _num("r_rad_s", r_rad_s)
        t = _clamp(_num("thrust_norm", thrust_norm), 0.0, 1.0)
        if self._mode is not _RATE:
            self._reset_loops()
        self._cmd = (p, q, r, t)
        self._mode = _RATE

    def set_torque_target(self, tau_roll_norm: float, tau_pitch_norm: float, tau_yaw_norm: float,
                          thrust_norm: float) -> None:
        """Body torques normalised by the vehicle's max torques (each clamped to [-1, 1], FRD:
        + rolls right, + pitches nose up, + yaws right) and thrust in [0, 1], straight to the
        mixer with no onboard loop (SET_ACTUATOR_CONTROL_TARGET)."""
        a = _clamp(_num("tau_roll_norm", tau_roll_norm), -1.0, 1.0)
        b = _clamp(_num("tau_pitch_norm", tau_pitch_norm), -1.0, 1.0)
        c = _clamp(_num("tau_yaw_norm", tau_yaw_norm), -1.0, 1.0)
        t = _clamp(_num("thrust_norm", thrust_norm), 0.0, 1.0)
        self._cmd = (a, b, c, t)
        self._mode = _TORQUE

    def set_motors_idle(self) -> None:
        """Rotors at the armed idle thrust (stopped if disarmed)."""
        self._mode = _IDLE
        self._reset_loops()

    # ---- simulation ---------------------------------------------------------------------
    def step(self, dt_s: float) -> None:
        """Advance ``dt_s`` seconds, a whole number (>= 1) of physics steps.

        The onboard loop runs every ``physics_rate_hz / onboard_rate_hz`` physics steps on the
        true state; wind gusts update at the same instants."""
        if dt_s == self._step_dt and type(dt_s) is float:
            n = self._step_n  # the same period as last time (every call, at the control rate)
        else:
            n_f = _num("dt_s", dt_s) * self._rate_hz
            n = round(n_f)
            if n < 1 or abs(n_f - n) > 1e-6 * n:
                raise ValueError(
                    f"dt_s must be a positive multiple of the physics step {self._phys_dt!r} s, got {dt_s!r}")
            self._step_dt = dt_s
            self._step_n = n
        mode = self._mode
        if mode is not _RATE and self.period_is_compiled:
            # the default vehicle (no personality, no gusts, not in rate mode): the whole period in
            # one call of the compiled kernel, which runs the same onboard loop as _onboard
            self._advance_compiled(n, mode)
            return
        bstep = self.body.step
        onboard = self._onboard
        dt = self._phys_dt
        ratio = self._ratio
        gusty = self._gusty
        k = self._steps
        for _ in range(n):
            if k % ratio == 0:
                if gusty:
                    self._update_gust()
                onboard()
            bstep(dt, self._rotor_cmd)
            k += 1
        self._steps = k

    @property
    def period_is_compiled(self) -> bool:
        """Whether ``step`` runs the compiled period (vehicle_advance) in the attitude, torque and
        idle modes: the default vehicle, no gusts, no personality's yaw tracking or rate loop,
        ``compiled_step`` on. The compiled closed loop (gcs.flight.closed_loop) needs it too."""
        return (self.compiled_step and not self._gusty and self._yaw_rate_loop is None
                and type(self._yaw_tracking) is BodyRateYaw)

    def _advance_compiled(self, n: int, mode: CommandMode) -> None:
        body = self.body
        body._prepare(self._phys_dt)
        v = self._v
        rotor = self._rotor
        c0, c1, c2, thrust_norm = self._cmd
        yr = self._yaw_rate_cmd
        code = _OB_OFF if not self._armed else _OB_CODE[mode]
        v[:V_HAS_YAW_RATE + 1] = (code, c0, c1, c2, thrust_norm, 0.0 if yr is None else yr, 0.0 if yr is None else 1.0)
        rotor[:4] = self._rotor_cmd
        k0 = self._steps
        self._steps = vehicle_advance(body._s, body._k, self.attitude._ag, self.attitude._ast, self.attitude._c,
                                      self.mixer.constants, v, rotor, k0, n, self._ratio, self._phys_dt,
                                      self._onboard_dt)
        if (-k0) % self._ratio < n:  # the onboard loop ran: its rotor commands and mixer flag
            r = rotor.tolist()
            self._rotor_cmd = (r[0], r[1], r[2], r[3])
            if code >= _OB_ATTITUDE:
                self.mixer.saturated = r[4] != 0.0

    def _update_gust(self) -> None:
        gauss = self._wind_rng.gauss
        a, b = self._gust_a, self._gust_b
        g = self._gust
        g[0] = a * g[0] + b * gauss(0.0, 1.0)
        g[1] = a * g[1] + b * gauss(0.0, 1.0)
        g[2] = a * g[2] + b * gauss(0.0, 1.0)
        self._apply_wind()

    def _onboard(self) -> None:
        """One onboard period: command -> torques -> mixer -> rotor commands."""
        if not self._armed:
            self._rotor_cmd = self._zero_cmd
            return
        mode = self._mode
        if mode is _IDLE:
            self._rotor_cmd = self._idle_cmd
            return
        c0, c1, c2, thrust_norm = self._cmd
        if mode is _TORQUE:
            lx, ly, lz = self._tlim
            self._rotor_cmd = self.mixer.mix(thrust_norm * self._max_thrust, c0 * lx, c1 * ly, c2 * lz)
            return
        body = self.body
        if body.on_ground:
            self._reset_loops()  # no integrator wind-up against the ground
        # The loops read the true state straight off the body (its Euler angles: quaternion_euler):
        # no StateEstimate to fill at 500 Hz.
        qw, qx, qy, qz, bp, bq, br = body.onboard_view()
        if mode is _ATTITUDE:
            att = self.attitude
            roll, pitch, yaw = quaternion_euler(qw, qx, qy, qz)
            yr = self._yaw_tracking.update(c2, self._yaw_rate_cmd, yaw, self._onboard_dt)
            tx, ty, tz = att.update_values(c0, c1, yr, roll, pitch, bp, bq, br, self._onboard_dt, self._tlim)
            if self._yaw_rate_loop is not None:
                lz = self._tlim[2]
                tz = self._yaw_rate_loop.update(yr, br, self._onboard_dt)
                tz = lz if tz > lz else (-lz if tz < -lz else tz)
        else:  # rate mode, e = measured - reference
            dt = self._onboard_dt
            lx, ly, lz = self._tlim
            jxx, jyy, jzz = self._jnom
            tx = jxx * self._rate_p.update(bp - c0, 0.0, 0.0, dt, -lx / jxx, lx / jxx)
            ty = jyy * self._rate_q.update(bq - c1, 0.0, 0.0, dt, -ly / jyy, ly / jyy)
            tz = jzz * self._rate_r.update(br - c2, 0.0, 0.0, dt, -lz / jzz, lz / jzz)
        self._rotor_cmd = self.mixer.mix(thrust_norm * self._max_thrust, tx, ty, tz)

    # ---- measurements -------------------------------------------------------------------
    def measure(self) -> StateEstimate:
        """Noisy sample of the truth now, returned ``sensor_delay_samples`` calls late (call once
        per control period)."""
        return self.sensors.sample(self.body.state(), owned=True)

    def truth(self) -> StateEstimate:
        """The true state now (a new object)."""
        return self.body.state()


# ---- the compiled step -------------------------------------------------------------------------
# command vector of vehicle_advance (V_*)
(V_MODE, V_C0, V_C1, V_C2, V_THRUST, V_YAW_RATE, V_HAS_YAW_RATE, V_YT_KP, V_YT_MAX, V_MAX_THRUST,
 V_LX, V_LY, V_LZ, V_IDLE) = range(14)
V_LEN = 14
_OB_OFF, _OB_IDLE, _OB_ATTITUDE, _OB_TORQUE = 0.0, 1.0, 2.0, 3.0
_OB_CODE = {_IDLE: _OB_IDLE, _ATTITUDE: _OB_ATTITUDE, _TORQUE: _OB_TORQUE}


@kernel("int64(float64[::1], float64[::1], float64[:, ::1], float64[:, ::1], float64[::1], float64[::1], "
        "float64[::1], float64[::1], int64, int64, int64, float64, float64)")
def vehicle_advance(s, k, ag, ast, ac, mx, v, rotor, steps, n, ratio, dt, onboard_dt):
    """SimVehicle.step for the default vehicle (BodyRateYaw, the attitude controller's own yaw-rate
    loop, no gusts; off, idle, attitude or torque command): ``n`` physics steps of ``dt`` with the
    onboard loop every ``ratio`` steps (as _onboard: attitude_update, body_rate_yaw, mixer_mix),
    on the body's arrays ``s``/``k``, the attitude loop's ``ag``/``ast``/``ac``, the mixer's ``mx``
    and the command ``v`` (V_*); ``rotor`` carries the rotor commands (and [4] the mixer's
    saturation). Returns the new step count."""
    mode = v[V_MODE]
    for _ in range(n):
        if steps % ratio == 0:
            if mode == _OB_OFF:
                rotor[0] = rotor[1] = rotor[2] = rotor[3] = 0.0
            elif mode == _OB_IDLE:
                rotor[0] = rotor[1] = rotor[2] = rotor[3] = v[V_IDLE]
            elif mode == _OB_TORQUE:
                u1, u2, u3, u4, sat = mixer_mix(mx, v[V_THRUST] * v[V_MAX_THRUST], v[V_C0] * v[V_LX],
                                                v[V_C1] * v[V_LY], v[V_C2] * v[V_LZ])
                rotor[0], rotor[1], rotor[2], rotor[3], rotor[4] = u1, u2, u3, u4, sat
            else:
                if s[S_ON_GROUND] != 0.0:
                    ast[:, :] = 0.0  # no integrator wind-up against the ground (AttitudeController.reset)
                roll, pitch, yaw = quaternion_euler(s[S_QW], s[S_QX], s[S_QY], s[S_QZ])
                if v[V_HAS_YAW_RATE] != 0.0:
                    yr = v[V_YAW_RATE]
                else:
                    yr = body_rate_yaw(v[V_YT_KP], v[V_YT_MAX], v[V_C2], yaw)
                tx, ty, tz = attitude_update(ag, ast, ac, v[V_C0], v[V_C1], yr, roll, pitch, s[S_P], s[S_Q], s[S_R],
                                             onboard_dt)
                u1, u2, u3, u4, sat = mixer_mix(mx, v[V_THRUST] * v[V_MAX_THRUST], tx, ty, tz)
                rotor[0], rotor[1], rotor[2], rotor[3], rotor[4] = u1, u2, u3, u4, sat
        rigid_body_step(s, k, dt, rotor[0], rotor[1], rotor[2], rotor[3])
        steps += 1
    return steps

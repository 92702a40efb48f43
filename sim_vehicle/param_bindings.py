"""The emulator's parameter table for one server: the ``SIM_*`` parameters (payload, sensor
noise, wind) bound to the vehicle, and the personality's own (PX4 or ArduPilot names, encoding)."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

from sim_vehicle.param_table import ParameterTable, sim_parameter_specs
from sim_vehicle.params import NoiseConfig, WindConfig
from sim_vehicle.personality.common import Severity
from sim_vehicle.sensors import Sensors

if TYPE_CHECKING:
    from sim_vehicle.personality.base import Personality
    from sim_vehicle.server_config import SimServerConfig
    from sim_vehicle.vehicle import SimVehicle

__all__ = ["build_parameter_table", "EnvironmentKnobs"]


class EnvironmentKnobs:
    """Sensor noise and wind changed in flight (SIM_NOISE_*, SIM_WIND_*, SIM_GUST_STD): the
    current configurations, each change validated and applied to the vehicle at once."""

    def __init__(self, vehicle: "SimVehicle", noise: NoiseConfig, wind: WindConfig) -> None:
        self.vehicle = vehicle
        self._noise = noise
        self._wind = wind

    def set_noise(self, fld: str, value: float) -> None:
        """SIM_NOISE_*: a new NoiseConfig at once. Uses ``SimVehicle.set_noise`` when it exists;
        otherwise swaps in new ``Sensors`` (its public constructor: the delay line and the noise
        stream restart, so one sample comes without delay)."""
        v = self.vehicle
        noise = replace(self._noise, **{fld: value})  # validates (ValueError -> rejected)
        setter = getattr(v, "set_noise", None)
        if setter is not None:
            setter(noise)
        else:
            v.sensors = Sensors(noise, v.config.sensor_delay_samples, v.config.seed)
        self._noise = noise

    def set_wind(self, *, axis: int | None = None, value: float = 0.0, gust_std: float | None = None) -> None:
        """SIM_WIND_* / SIM_GUST_STD: a new WindConfig at once. Uses ``SimVehicle.set_wind`` when it
        exists; otherwise updates the vehicle's wind state (the gust keeps its current value and
        relaxes to the new statistics); a SimVehicle without either refuses the change."""
        v = self.vehicle
        cur = self._wind
        mean = list(cur.mean_ned_m_s)
        if axis is not None:
            mean[axis] = value
        wind = WindConfig(tuple(mean), cur.gust_std_m_s if gust_std is None else gust_std, cur.gust_tau_s)
        setter = getattr(v, "set_wind", None)
        if setter is not None:
            setter(wind)
        else:
            try:
                a = math.exp(-v.config.onboard_dt_s / wind.gust_tau_s)
                _ = (v._wind_mean, v._gust_a, v._gust_b, v._gusty)  # all present, or refuse
                v._wind_mean = wind.mean_ned_m_s
                v._gust_a = a
                v._gust_b = wind.gust_std_m_s * math.sqrt(1.0 - a * a)
                v._gusty = wind.gust_std_m_s > 0.0
                v._apply_wind()
            except AttributeError:
                raise ValueError("wind changes are not supported by this SimVehicle") from None
        self._wind = wind


def build_parameter_table(config: "SimServerConfig", vehicle: "SimVehicle",
                          personality: "Personality") -> ParameterTable:
    """The table a server answers PARAM_* from, every parameter bound to what it changes."""
    vp, sc = config.vehicle, config.sim
    seed = sc.seed if -2**31 <= sc.seed < 2**31 else sc.seed & 0x7FFFFFFF
    specs = sim_parameter_specs(
        max_payload_kg=vp.max_payload_kg, payload_kg=config.payload_kg, max_thrust_n=vp.max_thrust_n,
        hover_thrust_norm=personality.hover_thrust_norm,
        pos_std_m=sc.noise.pos_std_m, vel_std_m_s=sc.noise.vel_std_m_s, att_std_rad=sc.noise.att_std_rad,
        rate_std_rad_s=sc.noise.rate_std_rad_s, wind_ned_m_s=sc.wind.mean_ned_m_s,
        gust_std_m_s=sc.wind.gust_std_m_s, offboard_loss_timeout_s=config.offboard_loss_timeout_s,
        offboard_loss_action=config.offboard_loss_action,
        takeoff_alt_m=config.takeoff_alt_m, land_speed_m_s=config.land_speed_m_s, seed=seed,
        battery_pct=round(config.battery_params.start_remaining * 100.0, 6),
        control_rate_hz=sc.control_rate_hz, physics_rate_hz=sc.physics_rate_hz, system_id=config.system_id,
    )
    table = ParameterTable(personality.parameter_specs(specs), encoding=personality.param_encoding)

    def payload(g: float) -> None:
        vehicle.payload_kg = g * 1e-3  # validated setter: ValueError leaves it unchanged
        personality.event(Severity.NOTICE, f"Payload set to {g:g} g")

    table.bind("SIM_PAYLOAD_G", payload)

    def battery(pct: float) -> None:
        personality.set_battery_remaining(pct)
        personality.event(Severity.NOTICE, f"Battery set to {pct:g} %")

    table.bind("SIM_BAT_PCT", battery)
    personality.bind_parameters(table)
    knobs = EnvironmentKnobs(vehicle, sc.noise, sc.wind)
    for name, fld in (("SIM_NOISE_POS", "pos_std_m"), ("SIM_NOISE_VEL", "vel_std_m_s"),
                      ("SIM_NOISE_ATT", "att_std_rad"), ("SIM_NOISE_RATE", "rate_std_rad_s")):
        table.bind(name, lambda v, fld=fld: knobs.set_noise(fld, v))
    for name, axis in (("SIM_WIND_N", 0), ("SIM_WIND_E", 1), ("SIM_WIND_D", 2)):
        table.bind(name, lambda v, axis=axis: knobs.set_wind(axis=axis, value=v))
    table.bind("SIM_GUST_STD", lambda v: knobs.set_wind(gust_std=v))
    return table

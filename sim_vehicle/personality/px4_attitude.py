"""The PX4 personality's strict attitude mode: PX4's yaw tracking (mc_att_control: MC_YAW_P,
MC_YAW_WEIGHT, MC_YAWRATE_MAX) and yaw-rate loop (mc_rate_control: MC_YAWRATE_P/I/D/K,
MC_YR_INT_LIM, MC_YAW_TQ_CUTOFF) on the vehicle, each a parameter of the personality's table.

Defaults: PX4's own (Px4YawParams, Px4YawRateParams) on the PX4 SIH airframe
(``VehicleParams.px4_sih()``), whose gains PX4 ships; on any other vehicle the yaw-rate gains a
PX4 owner would tune to it, i.e. the emulator's own yaw-rate loop (controllers.attitude gains)
in PX4's normalised units with no torque filter, so the Mambo keeps its closed-loop yaw-rate
behaviour and only the yaw tracking becomes PX4's.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

from controllers.attitude import AttitudeGains
from sim_vehicle.param_table import ParamSpec, ParamType
from sim_vehicle.params import VehicleParams
from sim_vehicle.rate_loop import Px4YawRateLoop, Px4YawRateParams, yaw_torque_per_unit_nm
from sim_vehicle.yaw_tracking import Px4Yaw, Px4YawParams

if TYPE_CHECKING:
    from sim_vehicle.param_table import ParameterTable
    from sim_vehicle.vehicle import SimVehicle

__all__ = ["Px4Attitude", "default_rate_params"]


def default_rate_params(vehicle: VehicleParams) -> Px4YawRateParams:
    """PX4's defaults on the SIH airframe, else the owner's tune for ``vehicle`` (module docstring)."""
    if vehicle == VehicleParams.px4_sih():
        return Px4YawRateParams()
    g = AttitudeGains.default()
    return Px4YawRateParams.tuned_for(vehicle.jzz_kg_m2, yaw_torque_per_unit_nm(vehicle), g.yaw_rate_kp,
                                      g.yaw_rate_ki)


# parameter name -> (model, field, wire unit factor: wire value * factor = field value)
_FIELDS = {
    "MC_YAW_P": ("yaw", "yaw_p", 1.0),
    "MC_YAW_WEIGHT": ("yaw", "yaw_weight", 1.0),
    "MC_YAWRATE_MAX": ("yaw", "yawrate_max_rad_s", math.pi / 180.0),
    "MC_YAWRATE_P": ("rate", "rate_p", 1.0),
    "MC_YAWRATE_I": ("rate", "rate_i", 1.0),
    "MC_YAWRATE_D": ("rate", "rate_d", 1.0),
    "MC_YAWRATE_K": ("rate", "rate_k", 1.0),
    "MC_YAWRATE_FF": ("rate", "rate_ff", 1.0),
    "MC_YR_INT_LIM": ("rate", "int_lim", 1.0),
    "MC_YAW_TQ_CUTOFF": ("rate", "tq_cutoff_hz", 1.0),
}
# PX4's ranges (mc_att_control_params.c, mc_rate_control_params.c)
_RANGES = {
    "MC_YAW_P": (0.0, 5.0, "1/s", "Yaw P gain (angle error -> rate)"),
    "MC_YAW_WEIGHT": (0.0, 1.0, "", "Yaw weight in the attitude error (reduced yaw gain)"),
    "MC_YAWRATE_MAX": (0.0, 1800.0, "deg/s", "Max yaw rate"),
    "MC_YAWRATE_P": (0.0, 1.0, "", "Yaw rate P gain (normalised torque per rad/s)"),
    "MC_YAWRATE_I": (0.0, 2.0, "", "Yaw rate I gain"),
    "MC_YAWRATE_D": (0.0, 0.5, "", "Yaw rate D gain"),
    "MC_YAWRATE_K": (0.01, 5.0, "", "Yaw rate controller gain (scales P, I, D)"),
    "MC_YAWRATE_FF": (0.0, 1.0, "", "Yaw rate feed-forward"),
    "MC_YR_INT_LIM": (0.0, 1.0, "", "Yaw rate integrator limit (normalised torque)"),
    "MC_YAW_TQ_CUTOFF": (0.0, 10.0, "Hz", "Yaw torque low-pass cutoff (0 = off)"),
}


class Px4Attitude:
    """The current PX4 yaw parameters, applied to a SimVehicle (``apply``) on every change."""

    def __init__(self, vehicle: "SimVehicle") -> None:
        self.vehicle = vehicle
        self.yaw = Px4YawParams()
        self.rate = default_rate_params(vehicle.params)
        self.apply()

    def apply(self) -> None:
        v = self.vehicle
        v.yaw_tracking = Px4Yaw(self.yaw)
        v.yaw_rate_loop = Px4YawRateLoop(self.rate, yaw_torque_per_unit_nm(v.params))

    def specs(self) -> list[ParamSpec]:
        out = []
        for name, (model, fld, factor) in _FIELDS.items():
            lo, hi, unit, doc = _RANGES[name]
            value = getattr(getattr(self, model), fld) / factor
            out.append(ParamSpec(name, ParamType.REAL32, round(value, 6), lo, max(hi, value), unit, doc))
        return out

    def set(self, name: str, value: float) -> None:
        """A parameter change (validated by the dataclass: ValueError leaves everything as it was)."""
        model, fld, factor = _FIELDS[name]
        new = replace(getattr(self, model), **{fld: float(value) * factor})
        setattr(self, model, new)
        self.apply()

    def bind(self, table: "ParameterTable") -> None:
        for name in _FIELDS:
            table.bind(name, lambda v, name=name: self.set(name, v))

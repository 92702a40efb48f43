"""One MAVLink vehicle seen from the GCS / offboard side: :class:`VehicleSession` and its parts
(``session.telemetry``, ``session.commands``, ``session.params``, ``session.offboard``)."""

from link.session.offboard import AttitudeTarget, Offboard, TorqueTarget
from link.session.params import Params
from link.session.commands import Commands
from link.session.telemetry import Telemetry
from link.session.types import (
    RESULT_TIMEOUT,
    ArmingRefused,
    CommandResult,
    ParamRejected,
    ParamTimeout,
    Sample,
    SampleTimeout,
    SavedParam,
    SessionClosed,
    TelemetryDenied,
    VehicleTimeout,
)
from link.session.vehicle import VehicleSession

__all__ = [
    "VehicleSession", "Sample", "CommandResult", "VehicleTimeout", "SampleTimeout", "ParamTimeout",
    "ParamRejected", "SessionClosed", "TelemetryDenied", "ArmingRefused", "SavedParam", "RESULT_TIMEOUT",
    "AttitudeTarget", "TorqueTarget", "Telemetry", "Commands", "Params", "Offboard",
]

"""Personalities by name (``--personality``): the one place that lists them."""

from __future__ import annotations

from typing import TYPE_CHECKING

from sim_vehicle.personality.ardupilot import ArduPilotPersonality
from sim_vehicle.personality.base import Personality
from sim_vehicle.personality.px4 import Px4Personality

if TYPE_CHECKING:
    from sim_vehicle.server_config import SimServerConfig
    from sim_vehicle.vehicle import SimVehicle

__all__ = ["PERSONALITY_CLASSES", "make_personality"]

PERSONALITY_CLASSES: dict[str, type[Personality]] = {
    Px4Personality.name: Px4Personality,
    ArduPilotPersonality.name: ArduPilotPersonality,
}


def make_personality(config: "SimServerConfig", vehicle: "SimVehicle") -> Personality:
    """The personality ``config.personality`` names, flying ``vehicle``."""
    return PERSONALITY_CLASSES[config.personality](config, vehicle)

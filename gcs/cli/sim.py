"""``fxt sim``: the bundled vehicle emulator.

Its flags and runner are ``sim_vehicle.cli``'s, the same ones ``python -m sim_vehicle`` (the
subprocess :mod:`gcs.flight.launch` starts) parses, so both spell the emulator identically;
``sim_vehicle`` cannot import ``gcs``, so it keeps them.
"""

from __future__ import annotations

from sim_vehicle.cli import add_sim_arguments, run_sim

__all__ = ["add_sim_arguments", "run_sim"]

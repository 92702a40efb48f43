"""Project-wide test options: tests marked ``sitl`` need a real autopilot SITL and run only when
asked for (``-m sitl``); everything else runs by default (``-m "not realtime"`` is the fast suite)."""

import pytest


def pytest_collection_modifyitems(config, items):
    if "sitl" in (config.getoption("-m") or ""):
        return
    skip = pytest.mark.skip(reason="needs a real autopilot SITL: run with -m sitl")
    for item in items:
        if "sitl" in item.keywords:
            item.add_marker(skip)

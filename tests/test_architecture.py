"""The dependency direction of DESIGN.md, checked by importing each package in a fresh interpreter."""

import json
import subprocess
import sys

import pytest

PROJECT = ("controllers", "sim_vehicle", "link", "gcs")

# For each package: which of the project's packages (and textual) it must never pull in.
FORBIDDEN = {
    "controllers": {"sim_vehicle", "link", "gcs", "textual", "pymavlink", "mavsdk", "asyncio"},
    "link": {"controllers", "sim_vehicle", "gcs", "textual"},
    "sim_vehicle": {"gcs", "textual", "link.session", "link.streamer", "link.mavsdk_session"},
    "gcs": {"textual"},  # gcs.tui alone may import textual
}


def _modules_after_import(module: str) -> set[str]:
    code = (
        "import importlib, json, pkgutil, sys\n"
        f"pkg = importlib.import_module({module!r})\n"
        "for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + '.'):\n"
        "    if info.name.startswith('gcs.tui') or info.name.endswith('__main__'):\n"
        "        continue\n"
        "    importlib.import_module(info.name)\n"
        "print(json.dumps(sorted(sys.modules)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize("package", PROJECT)
def test_package_imports_respect_dependency_direction(package):
    loaded = _modules_after_import(package)
    for forbidden in FORBIDDEN[package]:
        offenders = sorted(m for m in loaded if m == forbidden or m.startswith(forbidden + "."))
        assert not offenders, f"{package} (all its modules) pulled in {offenders}"

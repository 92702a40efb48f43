"""The dependency direction of DESIGN.md, checked by importing each package in a fresh interpreter,
and the import graph of the project's modules (built from their source with ``ast``): acyclic,
nothing imports the CLI."""

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

PROJECT = ("controllers", "sim_vehicle", "link", "gcs")

# For each package: which of the project's packages (and textual) it must never pull in.
FORBIDDEN = {
    "controllers": {"sim_vehicle", "link", "gcs", "textual", "pymavlink", "mavsdk", "asyncio"},
    "link": {"controllers", "sim_vehicle", "gcs", "textual"},
    "sim_vehicle": {"gcs", "textual", "link.session", "link.streamer"},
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


# ------------------------------------------------------------------ the import graph, from the source

ROOT = Path(__file__).resolve().parent.parent


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _project_modules() -> dict[str, Path]:
    out = {}
    for package in PROJECT:
        for path in sorted((ROOT / package).rglob("*.py")):
            out[_module_name(path)] = path
    return out


MODULES = _project_modules()


def _imported(module: str, path: Path) -> set[str]:
    """The project modules ``module`` imports anywhere in its source (module level and inside
    functions): ``from P import N`` counts as P.N when that is a module, else as P. Imports under
    ``if TYPE_CHECKING:`` are annotations only and never run, so they are no edge."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    typing_only = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If)
                   and isinstance(node.test, (ast.Name, ast.Attribute))
                   and getattr(node.test, "id", getattr(node.test, "attr", "")) == "TYPE_CHECKING"
                   for stmt in node.body for n in ast.walk(stmt)}
    out: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        else:
            continue
        for name in names:
            while name and name not in MODULES:  # a name inside a module -> the module
                name = name.rpartition(".")[0]
            if name and name != module:
                out.add(name)
    return out


GRAPH = {m: _imported(m, p) for m, p in MODULES.items()}


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as [a, b, ..., a], or None (iterative DFS, white/grey/black)."""
    colour = dict.fromkeys(graph, 0)
    for start in sorted(graph):
        if colour[start]:
            continue
        stack = [(start, iter(sorted(graph[start])))]
        colour[start] = 1
        path = [start]
        while stack:
            node, children = stack[-1]
            child = next(children, None)
            if child is None:
                colour[node] = 2
                stack.pop()
                path.pop()
            elif colour.get(child, 2) == 1:
                return path[path.index(child):] + [child]
            elif colour.get(child, 2) == 0:
                colour[child] = 1
                path.append(child)
                stack.append((child, iter(sorted(graph[child]))))
    return None


def test_the_import_graph_sees_the_whole_project():
    assert {"gcs.cli.main", "gcs.flight.core", "link.session", "sim_vehicle.mavlink_server"} <= set(MODULES)
    assert "gcs.flight.period" in GRAPH["gcs.simulate"]  # module-level edge
    assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycles_between_project_modules():
    cycle = _find_cycle(GRAPH)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_nothing_imports_the_cli():
    """gcs/cli holds all argparse and is the top: only itself and ``python -m gcs`` import it."""
    offenders = sorted(f"{m} imports {sorted(n for n in deps if n == 'gcs.cli' or n.startswith('gcs.cli.'))}"
                       for m, deps in GRAPH.items()
                       if not (m == "gcs.cli" or m.startswith("gcs.cli.") or m == "gcs.__main__")
                       and any(n == "gcs.cli" or n.startswith("gcs.cli.") for n in deps))
    assert not offenders, offenders


def test_argparse_lives_in_the_cli():
    allowed = ("gcs.cli", "sim_vehicle.cli", "sim_vehicle.__main__")  # sim_vehicle cannot import gcs
    users = sorted(m for m, p in MODULES.items() if "import argparse" in p.read_text(encoding="utf-8")
                   and not any(m == a or m.startswith(a + ".") for a in allowed))
    assert not users, users


def test_sim_vehicle_uses_only_the_wire_and_transport_of_link():
    offenders = sorted(f"{m} imports {n}" for m, deps in GRAPH.items() if m.startswith("sim_vehicle")
                       for n in deps if n.startswith("link")
                       and not any(n == p or n.startswith(p + ".") for p in ("link.wire", "link.transport")))
    assert not offenders, offenders


def test_a_subcommand_imports_only_its_own_module():
    """``fxt simulate`` / ``fxt scenarios`` start without the dashboard, the campaign engine, the
    benchmarks or the flight CLI (their imports cost ~0.7 s of every start)."""
    code = ("import contextlib, io, sys\nfrom gcs.cli.main import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n    rc = main(['scenarios'])\n"
            "print(rc, ' '.join(sorted(m for m in sys.modules if m.startswith(('gcs.cli.', 'textual', 'gcs.campaign', 'dask')))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True).stdout.split()
    assert out[0] == "0"
    assert set(out[1:]) <= {"gcs.cli.main", "gcs.cli.simulate", "gcs.cli.common"}, out

"""The tree drawn by its own imports: which package and which wing of fleet/ may import which (README, "What is
in the box").

Every import statement counts, those inside functions too (the CLI imports lazily).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("planner", "mocap", "sim_backend", "fleet", "viz", "tello", "common")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(package: str) -> dict[str, set[str]]:
    """Every module file of `package` (path from the root) → the dotted names it imports (module and module.name)."""
    out = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        names = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level:
                raise AssertionError(f"{path}: relative import (the rules read absolute ones)")
        out[path.relative_to(ROOT).as_posix()] = names
    return out


def offenders(package: str, forbidden: str, allowed: frozenset[str] | set[str] = frozenset()) -> dict[str, list[str]]:
    """Modules of `package` (but `allowed`) that import `forbidden` or anything under it."""
    bad = {}
    for module, names in imports_of(package).items():
        hits = sorted(n for n in names if n == forbidden or n.startswith(forbidden + "."))
        if hits and module not in allowed:
            bad[module] = hits
    return bad


def module_graph() -> dict[str, set[str]]:
    """Project module → the project modules it imports (a `from pkg import name` of a submodule counts as that
    submodule)."""
    modules = {_module_name(p) for package in PACKAGES for p in (ROOT / package).rglob("*.py")}
    graph = {}
    for package in PACKAGES:
        for path, names in imports_of(package).items():
            graph[_module_name(ROOT / path)] = {n for n in names if n in modules} | {
                n.rpartition(".")[0] for n in names if n not in modules and n.rpartition(".")[0] in modules
            }
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def wing(name: str) -> str:
    return f"fleet/{name}/"


def in_wing(name: str) -> set[str]:
    return {m for m in imports_of("fleet") if m.startswith(wing(name))}


def test_imports_the_scan_sees_lazy_imports():
    assert "sim_backend.tello_sim" in imports_of("fleet")["fleet/commands/calibrate.py"]  # inside a function
    assert "tello.sdk.format_rc" in imports_of("fleet")["fleet/node/rc_sender.py"]


def test_imports_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_imports_no_import_cycles():
    assert cycles(module_graph()) == []


def test_imports_the_node_never_imports_the_hub():
    bad = {m: hits for m, hits in offenders("fleet", "fleet.hub").items() if m.startswith(wing("node"))}
    assert bad == {}


def test_imports_hub_and_node_import_neither_the_offline_wing_nor_the_simulator():
    flight = in_wing("hub") | in_wing("node")
    for forbidden in ("fleet.offline", "sim_backend", "fleet.commands"):
        assert {m: h for m, h in offenders("fleet", forbidden).items() if m in flight} == {}, forbidden


def test_imports_the_wire_imports_no_wing():
    for forbidden in ("fleet.hub", "fleet.node", "fleet.offline", "fleet.commands", "sim_backend"):
        assert {m: h for m, h in offenders("fleet", forbidden).items() if m.startswith(wing("wire"))} == {}, forbidden


def test_imports_nothing_outside_the_commands_imports_them():
    for package in PACKAGES:
        bad = offenders(package, "fleet.commands", {m for m in imports_of(package) if m.startswith(wing("commands"))})
        assert bad == {}, package


def test_imports_only_commands_and_offline_tools_import_the_simulator():
    allowed = {m for m in imports_of("fleet") if m.startswith((wing("commands"), wing("offline")))}
    assert offenders("fleet", "sim_backend", allowed) == {}


def test_imports_the_flight_path_loads_no_simulator_module():
    code = (
        "import sys, fleet.hub.manager, fleet.node.process, fleet.node.rc_sender, fleet.hub.drone_link, "
        "fleet.hub.console, fleet.commands.fly, fleet.commands.planner, fleet.commands.dryrun, tello.sdk; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'sim_backend'))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]"


def test_imports_the_neutral_packages_import_no_runtime():
    for package in ("tello", "common"):
        for forbidden in ("fleet", "sim_backend", "mocap"):
            assert offenders(package, forbidden) == {}, (package, forbidden)
    assert offenders("common", "planner") == {}


def test_imports_mocap_imports_nothing_of_planner():
    assert offenders("mocap", "planner") == {}


def test_imports_sim_backend_imports_nothing_of_fleet():
    assert offenders("sim_backend", "fleet") == {}

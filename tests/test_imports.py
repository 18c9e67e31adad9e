"""The tree drawn by its own imports: which package may import which (README, "What is in the box").

Every import statement counts, those inside functions too (the CLI imports lazily).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# the commands that start simulations: the batch simulator, simulated Tellos, the comparison, calibrate --sim,
# and replay's re-flight in the batch simulator (--resim) and replanning of a batch run's recording
SIMULATING_COMMANDS = {
    "fleet/commands/sim.py",
    "fleet/commands/sim_tellos.py",
    "fleet/commands/compare.py",
    "fleet/commands/calibrate.py",
    "fleet/resim.py",
    "fleet/batch_replay.py",
}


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


def test_imports_the_scan_sees_lazy_imports():
    assert offenders("fleet", "sim_backend").keys() == SIMULATING_COMMANDS  # all of them import it, in functions
    assert "tello.sdk.format_rc" in imports_of("fleet")["fleet/rc_sender.py"]


def test_imports_fleet_uses_the_simulator_only_in_the_commands_that_start_simulations():
    assert offenders("fleet", "sim_backend", SIMULATING_COMMANDS) == {}


def test_imports_the_flight_path_loads_no_simulator_module():
    code = (
        "import sys, fleet.manager, fleet.planner_node, fleet.rc_sender, fleet.drone_link, fleet.console, "
        "fleet.commands.fly, fleet.commands.planner, fleet.commands.dryrun, tello.sdk; "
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

"""The planner's pure core (fleet.node.core) does no I/O: no sockets, zenoh, threads or clocks but perf_counter."""

from __future__ import annotations

import ast
from pathlib import Path

import fleet.node.core

SHELL_ONLY = {
    "socket",
    "zenoh",
    "threading",
    "select",
    "selectors",
    "subprocess",
    "fleet.wire.bus",
    "fleet.node.rc_sender",
    "fleet.wire.beacon",
    "fleet.node.process",
}


def test_the_core_imports_no_io_and_reads_no_clock_but_perf_counter():
    tree = ast.parse(Path(fleet.node.core.__file__).read_text())
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert not {m for m in imported if m.split(".")[0] in SHELL_ONLY or m in SHELL_ONLY}
    clocks = {
        n.attr
        for n in ast.walk(tree)
        if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id == "time"
    }
    assert clocks == {"perf_counter"}

"""One run of a sweep, as a Dask task: flown single-threaded (numba's threads = 1 in the task, so a row holds the
same bits on any worker), measured with the batch simulator's own report, and returned as one flat row.

A row: the run's identity (run_id, scenario, method, preset, robots, duration_s, seed, code_version), GRF's
effective parameters (grf rows), every scalar of the run's summary (a shape phase's as phase<i>_<key>), a few
step-table columns sampled every SERIES_DT_S seconds (<name>_series) and the TIMING columns, which differ from
one run of the same spec to the next.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import os
import socket
import time
from pathlib import Path
from typing import Any

from common.errors import InputError
from fleet.offline.sweep.grid import RunSpec, as_text

SERIES = ("entering_rate", "coverage_rate", "d_min", "order")
SERIES_DT_S = 1.0
TIMING = ("wall_s", "realtime_factor", "plan_ms_median", "task_s", "worker")
IDENTITY = ("run_id", "scenario", "method", "preset", "robots", "duration_s", "seed", "code_version")


class CodeMismatch(InputError):
    """A worker runs other code than the sweep's client: its rows would not be the sweep's."""


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """12 hex digits of the SHA-256 of what a run's numbers depend on: the files of planner, sim_backend and common,
    this module, and the versions of numpy, scipy and numba."""
    import numba
    import numpy
    import scipy

    import common
    import planner
    import sim_backend

    digest = hashlib.sha256()
    for package in (planner, sim_backend, common):
        root = Path(package.__file__ or "").parent
        for path in sorted(p for p in root.rglob("*") if p.is_file() and "__pycache__" not in p.parts):
            digest.update(f"{package.__name__}/{path.relative_to(root).as_posix()}\0".encode())
            digest.update(path.read_bytes())
    digest.update(Path(__file__).read_bytes())
    digest.update(f"numpy {numpy.__version__} scipy {scipy.__version__} numba {numba.__version__}".encode())
    return digest.hexdigest()[:12]


def run(spec: RunSpec) -> dict[str, Any]:
    """Fly and measure one run; its row. CodeMismatch when this worker's code is not the sweep's."""
    start = time.perf_counter()
    import numba

    numba.set_num_threads(1)  # thread-local: the task's thread plans alone, whatever the worker's cores
    if spec.code_version != code_version():
        raise CodeMismatch(
            f"worker {socket.gethostname()} runs tello-fleet code {code_version()}, the sweep's is "
            f"{spec.code_version}: install the same tello-fleet (and numpy, scipy, numba) on every worker"
        )
    from sim_backend import batch, methods, report, scenarios

    scenario = scenarios.build(spec.scenario, robots=spec.robots, seed=spec.seed, duration=spec.duration)
    method = methods.for_scenario(spec.method, scenario, spec.preset, as_text(spec.overrides))
    trace = batch.run(scenario, method)
    table = report.step_table(scenario, trace, method.k)
    summary = report.summarise(scenario, method.name, trace, table)
    row: dict[str, Any] = dict(zip(IDENTITY, _identity(spec), strict=True))
    if method.name == "grf":
        row.update(dataclasses.asdict(method.params))
    for key, value in summary.items():
        if key == "phases":
            for i, phase in enumerate(value):
                row.update({f"phase{i}_{k}": v for k, v in phase.items()})
        elif key not in row and key not in TIMING:
            row[key] = value
    every = max(1, round(SERIES_DT_S / scenario.dt))
    row["series_dt_s"] = every * scenario.dt
    for name in SERIES:
        row[f"{name}_series"] = [float(x) for x in table[name][every - 1 :: every]]
    row.update({k: summary[k] for k in TIMING if k in summary})
    row["task_s"] = time.perf_counter() - start
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return row


def _identity(spec: RunSpec) -> tuple[Any, ...]:
    return (
        spec.run_id,
        spec.scenario,
        spec.method,
        spec.preset,
        spec.robots,
        spec.duration,
        spec.seed,
        spec.code_version,
    )

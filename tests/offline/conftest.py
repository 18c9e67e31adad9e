"""The local run of the tests' 20-run sweep (tests/offline/sweeping.py), made once a session and read by the tests
that compare a cluster's rows with it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest
import sweeping


@dataclass(frozen=True)
class LocalSweep:
    out: Path
    stdout: str
    rows: dict[str, str]


@pytest.fixture(scope="session")
def local_sweep(tmp_path_factory) -> LocalSweep:
    out = tmp_path_factory.mktemp("sweep") / "local"
    done = sweeping.cli([*sweeping.SWEEP, "--out", str(out)])
    assert done.returncode == 0, done.stderr
    return LocalSweep(out, done.stdout, sweeping.rows(out))

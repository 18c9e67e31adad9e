"""The output directory, checked before take-off: it exists (or can be made), is writable, and has free space."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from planner.errors import InputError


def check_out_dir(path: Path, min_free_mb: float) -> Path:
    """`path`, created if needed; InputError naming the directory when it cannot be written or has less than
    min_free_mb free."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".write-test-"):
            pass
    except OSError as exc:
        raise InputError(f"output directory {str(path)!r} is not writable: {exc.strerror or exc}") from None
    free_mb = shutil.disk_usage(path).free / 2**20
    if free_mb < min_free_mb:
        raise InputError(
            f"output directory {str(path)!r} has {free_mb:.0f} MB free, below failsafe.out_min_free_mb "
            f"= {min_free_mb:g} MB"
        )
    if not os.access(path, os.W_OK | os.X_OK):
        raise InputError(f"output directory {str(path)!r} is not writable")
    return path

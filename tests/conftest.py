"""Test-session setup: processes are spawned, never forked (a forked child of a zenoh process hangs)."""

import multiprocessing
import os

multiprocessing.set_start_method("spawn", force=True)
os.environ.setdefault("MPLBACKEND", "Agg")

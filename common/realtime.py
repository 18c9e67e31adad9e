"""Settle a fleet process for its steady state (the manager, a planner, the simulated drones)."""

from __future__ import annotations

import gc
import sys

# A thread that wakes (a mocap frame, a dealt state) waits for the GIL at most about this long while another thread
# of the process computes (CPython's default is 5 ms: the manager's frame thread queued behind the recording
# flush, the console and the link threads for 15-25 ms at p99).
SWITCH_INTERVAL_S = 0.0005


def settle() -> None:
    """Collect and freeze what start-up built (later collections do not scan it: a full one took 25-45 ms
    mid-flight) and shorten the GIL's switch interval to SWITCH_INTERVAL_S."""
    gc.collect()
    gc.freeze()
    sys.setswitchinterval(SWITCH_INTERVAL_S)

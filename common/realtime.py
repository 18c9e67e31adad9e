"""Settle a fleet process for its steady state (the manager, a planner, the simulated drones)."""

from __future__ import annotations

import gc
import sys

# A thread that wakes (a mocap frame, a dealt state) waits for the GIL at most about this long per thread computing
# ahead of it (CPython's default is 5 ms, half the old p99 target). With the GIL hogs of the sixth session gone
# (fleet.hub.flight_log, viz.rrd.any_rows) 0.5, 2 and 5 ms measured alike in the latency bench: this bounds the worst
# case, it does not move the typical one.
SWITCH_INTERVAL_S = 0.0005


def settle() -> None:
    """Freeze what start-up built (later collections do not scan it: a full one took 25-45 ms mid-flight) and
    shorten the GIL's switch interval to SWITCH_INTERVAL_S.

    No collection first: the manager settles as its drones take off, with mocap frames arriving, and a full
    collection of its ≈ 190 000 start-up objects held the GIL 0.23 s (it freed none): the frames bunched up
    behind it and the mocap rate watchdog fired (72 Hz, 145 Hz) at every take-off. A freeze only moves the
    objects aside."""
    gc.freeze()
    sys.setswitchinterval(SWITCH_INTERVAL_S)

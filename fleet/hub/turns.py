"""Whose turn a mocap frame is: the manager deals the frames to the drones' planners round-robin.

Each planner plans at the control rate on the frames dealt to it (fleet/turn/<drone>), so zenoh sends a frame
to the ⌈N·rate / frame rate⌉ planners whose turn it is instead of to all N: on a 2-core host the fan-out of
every 120 Hz frame to 10 planner processes (a wake-up of each one's receive threads, one write per client on the
hub) cost about 0.2 ms before the last one had it, and most of them did not plan on it.

Drone i of N gets every S-th frame, S = round(frame rate / control rate) ≥ 1 (the frame rate from the mocap
clock's timestamps), on frames c ≡ ⌊i·S/N⌋ (mod S) of the count c of frames dealt: the N drones are spread
evenly over the S frames of a period, at most ⌈N/S⌉ on any one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from planner.errors import InputError

SMOOTHING = 0.1  # weight of a new frame interval in the running mean of the frame interval
HYSTERESIS = 0.25  # frames per turn: a new S needs an estimate this far past the half-way point
MAX_GAP_S = 1.0  # a longer interval (a pause, a restarted clock) is not a frame interval


@dataclass
class TurnDealer:
    """Deals mocap frames to `drones` planners running at `control_hz` (module docstring)."""

    drones: int
    control_hz: float
    interval_s: float | None = None  # running mean of the mocap frame interval [s]
    frames_per_turn: int = 1  # S (1 until a frame interval is known)
    _count: int = 0
    _last_t: float | None = None
    _slots: dict[int, tuple[tuple[int, ...], ...]] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if self.drones < 1:
            raise InputError(f"turns: need at least one drone, got {self.drones}")
        if not (math.isfinite(self.control_hz) and self.control_hz > 0):
            raise InputError(f"turns: the control rate must be a positive number of Hz, got {self.control_hz!r}")

    def deal(self, timestamp: float) -> tuple[int, ...]:
        """The drones (indices) whose turn the next frame is, given its mocap timestamp [s].

        S follows the running frame interval, moving only when its estimate is HYSTERESIS past half-way to
        another integer (the first estimate is taken as it is), so a dropped frame does not reshuffle the turns.
        """
        if self._last_t is not None and 0.0 < timestamp - self._last_t < MAX_GAP_S:
            dt = timestamp - self._last_t
            first = self.interval_s is None
            self.interval_s = dt if self.interval_s is None else self.interval_s + SMOOTHING * (dt - self.interval_s)
            estimate = 1.0 / (self.interval_s * self.control_hz)
            if first or abs(estimate - self.frames_per_turn) > 0.5 + HYSTERESIS:
                self.frames_per_turn = max(1, round(estimate))
        self._last_t = timestamp
        s = self.frames_per_turn
        slots = self._slots.get(s)
        if slots is None:
            slots = self._slots[s] = tuple(
                tuple(i for i in range(self.drones) if i * s // self.drones == slot) for slot in range(s)
            )
        self._count += 1
        return slots[self._count % s]

"""Mocap watchdogs, pure: frame rate in a band, per-body age, latency, over a sliding window of receive times.

Feed it every frame (`frame`), evaluate it on a timer (`evaluate`, ≥ 10 Hz: when the mocap stops there are no
frames to trigger anything). Each condition is reported once when it becomes true and once when it clears, as
a WatchdogEvent; the caller publishes and logs them. Nothing is armed before the first frame, and the rate
check only once a whole window has passed since it (the pre-flight covers a mocap that never starts).
"""

from __future__ import annotations

import collections
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fleet.wire.messages import WatchdogEvent, WatchdogKind
from planner.errors import InputError

TEXT_PREFIX = "mocap watchdog "  # how describe()'s line of a RATE, BODY_AGE or LATENCY event begins


def describe(ev: WatchdogEvent, drones: Sequence[str], names: Mapping[int, str]) -> str:
    """An event as the line logged and recorded for it, e.g. 'mocap watchdog RATE raised: 72 (limit 80)';
    drones: drone names by id, names: rigid-body names by streaming id."""
    if ev.kind is WatchdogKind.UNKNOWN_BODY:
        return f"mocap: rigid body {ev.subject} ({names.get(ev.subject, 'unnamed')}) is not in the drone map: ignored"
    subject = f" {drones[ev.subject]}" if ev.kind is WatchdogKind.BODY_AGE else ""
    state = "raised" if ev.active else "cleared"
    return f"{TEXT_PREFIX}{ev.kind.name}{subject} {state}: {ev.value:.4g} (limit {ev.limit:.4g})"


@dataclass(frozen=True)
class WatchdogConfig:
    """Limits of the mocap watchdogs."""

    rate_band_hz: tuple[float, float] = (80.0, 140.0)  # acceptable frame rate [Hz]
    window_s: float = 1.0  # sliding window for rate and latency [s]
    max_age_s: float = 0.1  # a configured body unseen for longer is stale [s]
    max_latency_s: float = 0.02  # median mid-exposure -> transmit latency limit [s]

    def __post_init__(self) -> None:
        lo, hi = self.rate_band_hz
        if not 0 <= lo < hi:
            raise InputError(f"WatchdogConfig.rate_band_hz must be 0 <= low < high, got {self.rate_band_hz}")
        for name in ("window_s", "max_age_s", "max_latency_s"):
            if not getattr(self, name) > 0:
                raise InputError(f"WatchdogConfig.{name} must be positive, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class Readings:
    """What the watchdog measured at one evaluation (NaN = not measurable yet)."""

    rate_hz: float  # frames per second over the window (NaN until a window has passed)
    latency_s: float  # median latency over the window (NaN if no frame in it)
    age_s: npt.NDArray[np.float64]  # (N,) time since each drone's body was last tracked [s] (inf before any frame)


class MocapWatchdog:
    """Rate / age / latency watchdog over N configured bodies; time is passed in (monotonic ns)."""

    def __init__(self, n_drones: int, config: WatchdogConfig = WatchdogConfig()) -> None:
        self.config = config
        self._window: collections.deque[tuple[int, float]] = collections.deque()
        self._first_ns: int | None = None
        self._last_seen = np.full(n_drones, np.nan)
        self._active: dict[tuple[WatchdogKind, int], bool] = {}

    def frame(self, recv_ns: int, latency_s: float, seen: npt.NDArray[np.bool_]) -> None:
        """Record a frame received at `recv_ns` with its latency [s]; seen (N,) marks the tracked bodies."""
        if self._first_ns is None:
            self._first_ns = recv_ns
            self._last_seen[:] = recv_ns  # a body's age counts from the stream's start
        self._window.append((recv_ns, latency_s))
        self._last_seen[np.asarray(seen, dtype=bool)] = recv_ns

    def readings(self, now_ns: int) -> Readings:
        """Rate, latency and body ages as of `now_ns` (drops frames older than the window)."""
        window_ns = int(self.config.window_s * 1e9)
        while self._window and self._window[0][0] <= now_ns - window_ns:
            self._window.popleft()
        if self._first_ns is None:
            return Readings(float("nan"), float("nan"), np.full(self._last_seen.shape, np.inf))
        armed = now_ns - self._first_ns >= window_ns
        rate = len(self._window) / self.config.window_s if armed else float("nan")
        lats = [lat for _, lat in self._window if lat == lat]  # NaN: the frame carried no stamps
        latency = float(np.median(lats)) if lats else float("nan")
        return Readings(rate, latency, (now_ns - self._last_seen) * 1e-9)

    def evaluate(self, now_ns: int) -> tuple[Readings, list[WatchdogEvent]]:
        """Readings at `now_ns` and an event for every condition that changed since the last evaluation."""
        r = self.readings(now_ns)
        cfg = self.config
        lo, hi = cfg.rate_band_hz
        events: list[WatchdogEvent] = []

        def update(kind: WatchdogKind, subject: int, bad: bool, value: float, limit: float) -> None:
            if self._active.get((kind, subject), False) != bad:
                self._active[(kind, subject)] = bad
                events.append(WatchdogEvent(kind, bad, subject, value, limit, now_ns))

        if not np.isnan(r.rate_hz):
            update(WatchdogKind.RATE, -1, not lo <= r.rate_hz <= hi, r.rate_hz, lo if r.rate_hz < lo else hi)
        if not np.isnan(r.latency_s):
            update(WatchdogKind.LATENCY, -1, r.latency_s > cfg.max_latency_s, r.latency_s, cfg.max_latency_s)
        if self._first_ns is not None:
            for i, age in enumerate(r.age_s):
                update(WatchdogKind.BODY_AGE, i, bool(age > cfg.max_age_s), float(age), cfg.max_age_s)
        return r, events

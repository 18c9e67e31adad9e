"""Mocap watchdogs, pure: frame rate in a band, per-body age, latency, over a sliding window of receive times.

Feed it every frame (`frame`), evaluate it on a timer (`evaluate`, ≥ 10 Hz: when the mocap stops there are no
frames to trigger anything). Each condition is reported once when it becomes true and once when it clears, as
a WatchdogEvent; the caller publishes and logs them. Nothing is armed before the first frame, and the rate
check only once a whole window has passed since it (the pre-flight covers a mocap that never starts).
"""

from __future__ import annotations

import collections
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fleet.wire.messages import WatchdogEvent, WatchdogKind
from planner.errors import InputError

TEXT_PREFIX = "mocap watchdog "  # how describe()'s line of a RATE, BODY_AGE, LATENCY or IDENTITY event begins


def describe(ev: WatchdogEvent, drones: Sequence[str], names: Mapping[int, str]) -> str:
    """An event as the line logged and recorded for it, e.g. 'mocap watchdog RATE raised: 72 (limit 80)';
    drones: drone names by id, names: rigid-body names by streaming id."""
    if ev.kind is WatchdogKind.UNKNOWN_BODY:
        return f"mocap: rigid body {ev.subject} ({names.get(ev.subject, 'unnamed')}) is not in the drone map: ignored"
    subject = f" {drones[ev.subject]}" if ev.kind in (WatchdogKind.BODY_AGE, WatchdogKind.IDENTITY) else ""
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


@dataclass(frozen=True)
class IdentityConfig:
    """When the body feeding a drone is trusted to be that drone (IdentityWatch).

    jump_m, max_speed, cap_m : a body further than min(jump_m + max_speed · Δt, cap_m) [m] from where its drone
                               was seen Δt [s] before has jumped (a drone does not move that fast)
    confirm_s                : after a doubt, the drone's body back where the drone was trusted last and moving
                               on without a jump this long [s] confirms it again
    pending_s                : the mocap announced new model definitions and has not read them this long [s]:
                               every drone's identity is in doubt
    """

    jump_m: float = 0.1
    max_speed: float = 1.5
    cap_m: float = 0.3
    confirm_s: float = 0.5
    pending_s: float = 0.25

    def __post_init__(self) -> None:
        for name in ("jump_m", "max_speed", "cap_m", "confirm_s", "pending_s"):
            if not getattr(self, name) > 0:
                raise InputError(f"IdentityConfig.{name} must be positive, got {getattr(self, name)!r}")

    def allowed(self, dt_s: float) -> float:
        """How far [m] a drone may be seen from where it was dt_s [s] before."""
        return min(self.jump_m + self.max_speed * max(dt_s, 0.0), self.cap_m)


BodyKey = tuple[int, str]  # (source id, name) of a rigid body


@dataclass
class _Track:
    """One drone's identity state (IdentityWatch)."""

    key: BodyKey | None = None  # the body that fed it last
    seen: tuple[npt.NDArray[np.float64], int] | None = None  # its last sighting (position, ns)
    trusted: tuple[npt.NDArray[np.float64], int] | None = None  # the last sighting trusted to be this drone
    doubt: str | None = None  # why its identity is in doubt (None: trusted)
    anchored: bool = False  # in doubt: the body's track since began where the drone was trusted last
    confirm_since: int | None = None  # ns since the anchored track runs without a jump


class IdentityWatch:
    """Is the body that feeds each drone still that drone? Pure; times are passed in (ns).

    A drone's identity falls in doubt when the body mapped to it changes (another streaming id or name: a
    renumbered, re-created or renamed rigid body), when its body jumps (further than IdentityConfig.allowed
    from its last sighting: stale names, another drone's pose), or when the source's new model definitions are
    overdue. While in doubt the drone's pose is not trusted; the doubt clears once its body is seen again where
    the drone was trusted last and moves on without a jump for confirm_s. Frames whose names may be stale
    (models pending) are trusted for no drone.
    """

    def __init__(self, drones: Sequence[str], config: IdentityConfig = IdentityConfig()) -> None:
        self.config = config
        self._drones = tuple(drones)
        self._tracks = [_Track() for _ in self._drones]
        self._pending_since: int | None = None

    def doubts(self) -> dict[int, str]:
        """Drone index -> why its identity is in doubt, for the drones in doubt now."""
        return {i: t.doubt for i, t in enumerate(self._tracks) if t.doubt is not None}

    def judge(
        self,
        now_ns: int,
        keys: Sequence[BodyKey | None],
        positions: npt.NDArray[np.float64],
        seen: npt.NDArray[np.bool_],
        pending: bool = False,
    ) -> tuple[npt.NDArray[np.bool_], list[tuple[int, bool, str, float]]]:
        """One frame: each drone's body key (None: no body of it in the frame), position (n, 3) and whether it
        was tracked with a sane pose. Returns which drones' poses are trusted, and the changes of doubt as
        (drone, raised, text, distance [m] or 0)."""
        trust = np.zeros(len(self._tracks), dtype=bool)
        events: list[tuple[int, bool, str, float]] = []
        if pending:
            self._pending_since = now_ns if self._pending_since is None else self._pending_since
            if now_ns - self._pending_since > self.config.pending_s * 1e9:
                text = f"new model definitions announced, not read within {self.config.pending_s:g} s"
                for i, track in enumerate(self._tracks):
                    if track.doubt is None:
                        events.append(self._raise(i, text, 0.0))
            return trust, events
        self._pending_since = None
        for i, track in enumerate(self._tracks):
            key = keys[i]
            if key is None or not seen[i]:
                continue
            p = positions[i]
            events += self._sighting(i, track, key, p, now_ns)
            trust[i] = track.doubt is None
            track.key, track.seen = key, (p.copy(), now_ns)
            if trust[i]:
                track.trusted = (p.copy(), now_ns)
        return trust, events

    def _moved(self, since: tuple[npt.NDArray[np.float64], int] | None, p: npt.NDArray[np.float64], now: int) -> float:
        """How much further than allowed [m] p is from `since` (≤ 0: within; -inf with nothing to compare)."""
        if since is None:
            return -math.inf
        d = float(np.linalg.norm(p - since[0]))
        return d - self.config.allowed((now - since[1]) * 1e-9)

    def _sighting(
        self, i: int, track: _Track, key: BodyKey, p: npt.NDArray[np.float64], now: int
    ) -> list[tuple[int, bool, str, float]]:
        events = []
        changed = track.key is not None and key != track.key
        jump = self._moved(track.seen, p, now)
        if track.doubt is None:
            if changed:
                assert track.key is not None
                events.append(self._raise(i, f"rigid body {_body(track.key)} → {_body(key)}", 0.0))
            elif jump > 0:
                d = float(np.linalg.norm(p - track.seen[0]))  # type: ignore[index]
                events.append(self._raise(i, f"body jumped {d:.2f} m{self._onto(i, p)}", d))
            if track.doubt is None:
                return events
        if changed or (track.anchored and jump > 0):
            track.anchored, track.confirm_since = False, None
        if not track.anchored and self._moved(track.trusted, p, now) <= 0:
            track.anchored, track.confirm_since = True, now
        if track.anchored and now - track.confirm_since >= self.config.confirm_s * 1e9:  # type: ignore[operator]
            events.append((i, False, f"identity confirmed again ({track.doubt})", 0.0))
            track.doubt, track.anchored, track.confirm_since = None, False, None
        return events

    def _raise(self, i: int, text: str, distance: float) -> tuple[int, bool, str, float]:
        track = self._tracks[i]
        track.doubt, track.anchored, track.confirm_since = text, False, None
        return i, True, text, distance

    def _onto(self, i: int, p: npt.NDArray[np.float64]) -> str:
        """', onto drone j's pose' when p is where another drone was trusted last."""
        for j, other in enumerate(self._tracks):
            if j != i and other.trusted is not None and np.linalg.norm(p - other.trusted[0]) <= self.config.jump_m:
                return f", onto {self._drones[j]}'s pose"
        return ""


def _body(key: BodyKey) -> str:
    return f"{key[0]} '{key[1]}'" if key[1] else str(key[0])

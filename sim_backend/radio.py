"""A Wi-Fi link in user space for the simulated Tellos: delay, jitter, loss and bursts, per direction.

This machine's kernel has no netem, so the simulator impairs its own datagrams. A `LinkSpec` is
`delay=MS,jitter=MS,loss=P[,burst=N]`: each datagram is delayed by delay ± jitter (uniform, never below 0) and
lost with probability P; with burst N the losses come in runs of mean length N (a two-state Gilbert chain with
the same long-run loss P). A link keeps datagram order (one radio queue): a datagram is never delivered
before the one sent ahead of it. `Radio` holds the datagrams in flight and hands out the due ones.
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass, fields
from typing import Generic, TypeVar

import numpy as np

from planner.errors import InputError

Item = TypeVar("Item")

PRESETS = {"typical": "delay=40,jitter=20,loss=0.03", "bad": "delay=80,jitter=40,loss=0.10", "none": ""}
MAX_DELAY_MS = 5000.0


@dataclass(frozen=True)
class LinkSpec:
    """One direction of a link: delay and jitter [ms], loss probability, mean burst length [datagrams]."""

    delay: float = 0.0
    jitter: float = 0.0
    loss: float = 0.0
    burst: float = 1.0

    def __post_init__(self) -> None:
        if not (0 <= self.delay <= MAX_DELAY_MS and 0 <= self.jitter <= MAX_DELAY_MS):
            raise InputError(
                f"link delay and jitter must be within 0..{MAX_DELAY_MS:g} ms, got {self.delay:g}, {self.jitter:g}"
            )
        if not 0 <= self.loss < 1:
            raise InputError(f"link loss must be within [0, 1), got {self.loss:g}")
        if not 1 <= self.burst <= 1000:
            raise InputError(f"link burst must be within 1..1000 datagrams, got {self.burst:g}")

    @property
    def ideal(self) -> bool:
        return self.delay == 0 and self.jitter == 0 and self.loss == 0

    @property
    def mean_delay_s(self) -> float:
        return self.delay / 1000.0


def parse_spec(text: str) -> LinkSpec:
    """`typical`, `bad`, `none` or `delay=MS,jitter=MS,loss=P[,burst=N]`; InputError naming the bad item."""
    text = PRESETS.get(text.strip(), text.strip())
    known = {f.name for f in fields(LinkSpec)}
    values: dict[str, float] = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        key, eq, raw = item.partition("=")
        if not eq or key not in known:
            raise InputError(
                f"link {text!r}: {item!r} is not key=value with key in {sorted(known)} (or one of {', '.join(PRESETS)})"
            )
        try:
            values[key] = float(raw)
        except ValueError:
            raise InputError(f"link {text!r}: {key} must be a number, got {raw!r}") from None
        if not math.isfinite(values[key]):
            raise InputError(f"link {text!r}: {key} must be finite, got {raw!r}")
    return LinkSpec(**values)


def parse_link(text: str) -> tuple[str | None, str, LinkSpec]:
    """`[NAME:][up:|down:]SPEC` → (drone name or None for all, 'up' / 'down' / 'both', spec). `up` is towards
    the drone (commands, rc), `down` from it (replies, state)."""
    parts = text.split(":")
    if len(parts) > 3:
        raise InputError(f"link {text!r} is not of the form [NAME:][up:|down:]SPEC")
    spec = parse_spec(parts[-1])
    name, direction = None, "both"
    for part in parts[:-1]:
        if part in ("up", "down"):
            direction = part
        elif part and name is None:
            name = part
        else:
            raise InputError(f"link {text!r}: {part!r} is neither a drone name nor up/down")
    return name, direction, spec


class Link:
    """One direction of one drone's radio: decides each datagram's fate (lost, or its delivery time)."""

    def __init__(self, spec: LinkSpec, rng: np.random.Generator) -> None:
        self.spec, self._rng = spec, rng
        self._bad = False  # Gilbert chain state: in a loss burst
        self._last_due = -math.inf
        # bad → good with 1/burst per datagram; good → bad chosen so that the stationary loss is `loss`
        self._p_exit = 1.0 / spec.burst
        self._p_enter = spec.loss * self._p_exit / (1.0 - spec.loss) if spec.loss < 1 else 1.0
        self.sent = self.lost = 0

    def due(self, now: float) -> float | None:
        """When a datagram sent at `now` [s] arrives, or None when it is lost."""
        self.sent += 1
        s = self.spec
        if s.loss > 0:
            if s.burst <= 1:
                lost = self._rng.random() < s.loss
            else:
                self._bad = self._rng.random() >= self._p_exit if self._bad else self._rng.random() < self._p_enter
                lost = self._bad
            if lost:
                self.lost += 1
                return None
        delay = s.delay + (self._rng.uniform(-s.jitter, s.jitter) if s.jitter else 0.0)
        at = max(now + max(0.0, delay) / 1000.0, self._last_due)  # one queue: order kept
        self._last_due = at
        return at


class Radio(Generic[Item]):
    """Datagrams in flight: `push(link, now, item)` schedules (or drops) one, `pop_due(now)` the arrived ones."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, Item]] = []
        self._seq = itertools.count()

    def push(self, link: Link, now: float, item: Item) -> bool:
        """Send `item` over `link` at `now`; False when the link loses it."""
        at = link.due(now)
        if at is None:
            return False
        self.schedule(at, item)
        return True

    def schedule(self, at: float, item: Item) -> None:
        """Deliver `item` at `at` (a time `Link.due` gave)."""
        heapq.heappush(self._heap, (at, next(self._seq), item))

    def next_due(self) -> float:
        return self._heap[0][0] if self._heap else math.inf

    def pop_due(self, now: float) -> list[Item]:
        out = []
        while self._heap and self._heap[0][0] <= now:
            out.append(heapq.heappop(self._heap)[2])
        return out

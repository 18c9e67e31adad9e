"""The hub's beat: how a planner knows that the manager it was started for is alive, and when it is not.

The manager draws a random instance id per flight, passes it to every planner it spawns (`--hub-id`) and
publishes a `HubBeat` on fleet/hub/<id> every BEAT_S while its flight loop ticks. A planner serves only that
id: it watches that key (a beat of another instance is refused), gates its rc on a fresh beat and, once no
beat came for LOSS_S (a dead, hung or stopped manager), lands its drone itself and exits — so a new `fly`
on the same endpoint never inherits an old one's planners, and a dead manager never leaves drones hovering.
"""

from __future__ import annotations

import logging
import secrets
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from planner.errors import InputError

log = logging.getLogger(__name__)

BEAT_S = 0.05  # the manager beats this often
LOSS_S = 0.8  # no beat this long: the hub is lost (within 1 s; 0.5 s fired falsely on an overloaded host)
STALL_S = 0.25  # a gap this long between two checks is this process's own stall, not the hub's silence
FIRST_BEAT_S = 30.0  # a planner that never heard its hub this long after its start gives up
ID_BYTES = 8


def new_instance_id() -> str:
    """A fresh hub instance id (16 hex digits)."""
    return secrets.token_hex(ID_BYTES)


def check_instance_id(text: str) -> str:
    """`text` if it is a hub instance id (16 hex digits), else InputError naming it."""
    try:
        ok = len(text) == 2 * ID_BYTES and bytes.fromhex(text).hex() == text.lower()
    except ValueError:
        ok = False
    if not ok:
        raise InputError(f"hub instance id {text!r} must be {2 * ID_BYTES} hex digits")
    return text.lower()


@dataclass(frozen=True)
class HubBeat:
    """One beat: the hub instance id, a sequence number and the publish stamp [ns, the hub's monotonic clock]."""

    instance: str
    seq: int
    stamp_ns: int

    VERSION = 1
    _FMT = struct.Struct("<B8sQq")

    def encode(self) -> bytes:
        return self._FMT.pack(self.VERSION, bytes.fromhex(self.instance), self.seq & (2**64 - 1), self.stamp_ns)

    @classmethod
    def decode(cls, payload: Any) -> HubBeat:
        data = bytes(payload)
        if len(data) != cls._FMT.size:
            raise InputError(f"hub beat must be {cls._FMT.size} bytes, got {len(data)}")
        version, instance, seq, stamp = cls._FMT.unpack(data)
        if version != cls.VERSION:
            raise InputError(f"hub beat version {version} is not {cls.VERSION}")
        return cls(instance.hex(), seq, stamp)


class Beacon:
    """The manager's side: a thread putting a HubBeat every BEAT_S while `healthy()` (e.g. the loop ticks)."""

    def __init__(self, session: Any, instance: str, healthy: Callable[[], bool] = lambda: True) -> None:
        from fleet.wire import bus

        self.instance = check_instance_id(instance)
        self._pub = session.declare_publisher(bus.key_hub(self.instance))
        self._healthy = healthy
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="hub-beacon", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        seq = 0
        while not self._stop.wait(BEAT_S):
            if self._healthy():
                seq += 1
                try:
                    self._pub.put(HubBeat(self.instance, seq, time.monotonic_ns()).encode())
                except Exception as exc:  # noqa: BLE001 - the session closing under us
                    log.debug("hub beat not sent: %s", exc)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self._pub.undeclare()


class HubWatch:
    """The planner's side: the age of its hub's latest beat (a beat of another instance is counted, refused)."""

    def __init__(self, session: Any, instance: str, clock: Callable[[], float] = time.monotonic) -> None:
        from fleet.wire import bus

        self.instance = check_instance_id(instance)
        self._clock = clock
        self.started = clock()
        self.last = -float("inf")
        self.beats = self.refused = 0
        # a long tick of this process (a new shape's tables) holds back the beats that arrived meanwhile: silence
        # counts only from when it could listen again (`_heard_from`), checked by every fresh() / lost() call
        self._checked = self._heard_from = self.started
        self._sub = session.declare_subscriber(bus.key_hub(self.instance), self._on_beat)

    def _on_beat(self, sample: Any) -> None:
        try:
            beat = HubBeat.decode(sample.payload)
        except InputError:
            self.refused += 1
            return
        if beat.instance != self.instance:
            self.refused += 1
            return
        self.beats += 1
        self.last = self._clock()

    def _silence(self) -> tuple[float, float]:
        """(now, how long the hub has been silent while this process could hear it)."""
        now = self._clock()
        if now - self._checked > STALL_S:  # this process was busy: the beats of that time may still be queued
            self._heard_from = now
        self._checked = now
        return now, now - max(self.last, self._heard_from)

    def listening(self, busy_since: float) -> None:
        """The caller's work since `busy_since` [clock s] is done (a tick that built a new shape's tables): if it took
        longer than STALL_S, silence counts from now (its thread may be the one zenoh delivers the beats on)."""
        now = self._clock()
        if now - busy_since > STALL_S:
            self._heard_from = now

    def fresh(self) -> bool:
        """A beat came within LOSS_S (of the time this process could hear one)."""
        return self._silence()[1] < LOSS_S

    def lost(self) -> str | None:
        """Why the hub counts as gone (no beat for LOSS_S after one, or none at all for FIRST_BEAT_S), else None."""
        now, silent = self._silence()
        if self.beats and silent >= LOSS_S:
            return f"no beat of hub {self.instance} for {silent:.2f} s"
        if not self.beats and now - self.started >= FIRST_BEAT_S:
            return f"no beat of hub {self.instance} within {FIRST_BEAT_S:g} s of the start"
        return None

    def close(self) -> None:
        self._sub.undeclare()

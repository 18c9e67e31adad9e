"""Our receive path for djitellopy: the UDP 8889 (replies) and 8890 (state) readers, feeding djitellopy's own
structures, so that no datagram can stop reception.

djitellopy 2.5.0 runs one class-level thread per port that ends on the first exception (a non-ASCII state
datagram, DJITelloPy#214) and queues every datagram from a drone's IP as a reply. `install()` runs before the
first `Tello()`: it binds 8889 itself, hands the socket to djitellopy as its `client_socket` (djitellopy sends
every command through it) and sets `threads_initialized`, so djitellopy's own receivers never start; our two
threads read instead. The package itself is not changed.

A datagram is accepted only from a registered drone's exact address (IP and port), within MAX_DATAGRAM bytes,
as printable ASCII; a state datagram must parse as the SDK's full state string with every field in its range
(then djitellopy's `drones[ip]['state']` gets djitellopy's own parse of it); a reply must come while a command
is outstanding for that drone (`expect`) and look like an answer to that command (`ok`/`error…` to a control
command, a number to `battery?`), else it is a stray. Each drop is counted per drone and kind (`RxCounters`).
"""

from __future__ import annotations

import logging
import re
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from planner.errors import InputError
from tello.sdk import StateReport, parse_state

log = logging.getLogger(__name__)

MAX_DATAGRAM = 1024  # a Tello reply or state string is well below this (djitellopy reads 1024)
RECV_BYTES = 65536  # read whole datagrams, so an oversized one is seen as such, not truncated into a valid one
CONTROL_PORT, STATE_PORT = 8889, 8890
DROP_KINDS = ("foreign", "oversize", "corrupt", "range", "stray")
# SDK 2.0 state ranges (units as on the wire); generous, but a forged value beyond them is refused
_RANGES: dict[str, tuple[float, float]] = {
    "pitch": (-180, 180),
    "roll": (-180, 180),
    "yaw": (-180, 180),
    "vgx": (-1000, 1000),
    "vgy": (-1000, 1000),
    "vgz": (-1000, 1000),
    "templ": (-40, 150),
    "temph": (-40, 150),
    "tof": (-100, 10000),
    "h": (-1000, 3000),
    "bat": (0, 100),
    "baro": (-1000.0, 10000.0),
    "time": (0, 100000),
    "agx": (-20000.0, 20000.0),
    "agy": (-20000.0, 20000.0),
    "agz": (-20000.0, 20000.0),
}
_PRINTABLE = re.compile(rb"^[\x20-\x7e]*\r?\n?$")
_NUMBER = re.compile(r"^-?\d+(\.\d+)?[a-z]*$")


@dataclass
class RxCounters:
    """Per drone: datagrams accepted and dropped (by kind: DROP_KINDS)."""

    states: int = 0
    replies: int = 0
    dropped: dict[str, int] = field(default_factory=lambda: dict.fromkeys(DROP_KINDS, 0))
    last_state_at: float = -float("inf")  # monotonic [s]
    last_heard_at: float = -float("inf")  # any accepted datagram [s]
    state: StateReport | None = None
    state_prev: StateReport | None = None  # the one before `state` and when it came
    state_prev_at: float = -float("inf")
    motor_since: float = -float("inf")  # when the motor time last changed [monotonic s]

    def as_dict(self) -> dict[str, Any]:
        return {"states": self.states, "replies": self.replies, "dropped": dict(self.dropped)}


def check_state(data: bytes) -> StateReport:
    """The StateReport of a state datagram; InputError naming the field when it is malformed or out of range."""
    report = parse_state(data)
    for name, (lo, hi) in _RANGES.items():
        value = getattr(report, name)
        if not lo <= value <= hi:
            raise InputError(f"tello state: field {name!r}={value} out of range {lo}..{hi}")
    return report


def plausible_reply(command: str, text: str) -> bool:
    """Whether `text` can be a Tello's answer to `command` (reads: a number or `error`; else ok/error)."""
    low = text.strip().lower()
    if low.startswith("error"):
        return True
    if command.endswith("?"):
        return bool(_NUMBER.match(low)) or command in ("sn?", "sdk?", "wifi?")
    return low == "ok"


class _Drone:
    def __init__(self, address: tuple[str, int]) -> None:
        self.address = address
        self.counters = RxCounters()
        self.expecting: str | None = None  # the command whose reply is awaited


class TelloRx:
    """The receivers (one per process, like djitellopy's): `register` each drone, `expect` before a command."""

    def __init__(
        self, clock: Callable[[], float] = time.monotonic, ports: tuple[int, int] = (CONTROL_PORT, STATE_PORT)
    ) -> None:
        """ports: (control, state) to bind — a real Tello replies to the sender's port and sends its state to
        8890; a dry run uses free ones, so that it needs no fixed port of the host."""
        from djitellopy import tello as dj

        self._dj = dj
        self._clock = clock
        self._lock = threading.Lock()
        self.arrived = threading.Condition(self._lock)  # notified on every accepted reply
        self._drones: dict[str, _Drone] = {}
        self._stop = threading.Event()
        if dj.threads_initialized:
            raise RuntimeError("djitellopy's receivers already run in this process (a Tello() before TelloRx)")
        ctl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        state = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            ctl.bind(("", ports[0]))
            state.bind(("", ports[1]))
        except OSError:
            ctl.close()
            state.close()
            raise
        for s in (ctl, state):
            s.settimeout(0.2)  # the threads look at the stop flag this often
        self._ctl, self._state = ctl, state
        dj.client_socket = ctl
        dj.threads_initialized = True  # djitellopy's Tello() now binds nothing and starts no thread
        self.ports = (ctl.getsockname()[1], state.getsockname()[1])
        self._threads = [
            threading.Thread(target=self._loop, args=(s, h), name=f"tello-rx-{n}", daemon=True)
            for s, h, n in ((ctl, self._on_reply, "control"), (state, self._on_state, "state"))
        ]
        for t in self._threads:
            t.start()

    def register(self, address: tuple[str, int]) -> None:
        """Accept datagrams from this drone (host, control port): its state and replies come from there."""
        with self._lock:
            self._drones[address[0]] = _Drone((address[0], int(address[1])))
            self._dj.drones.setdefault(address[0], {"responses": [], "state": {}})

    def counters(self, host: str) -> RxCounters:
        return self._drones[host].counters

    def expect(self, host: str, command: str | None) -> None:
        """A reply to `command` is awaited from `host` now (None: no more): clears djitellopy's reply queue."""
        with self._lock:
            self._drones[host].expecting = command
            self._dj.drones.setdefault(host, {"responses": [], "state": {}})["responses"].clear()

    def wait_reply(self, host: str, timeout_s: float) -> str | None:
        """The reply to the outstanding command within timeout_s (taken off djitellopy's queue), else None."""
        deadline = self._clock() + timeout_s
        with self._lock:
            queue = self._dj.drones.setdefault(host, {"responses": [], "state": {}})["responses"]
            while not queue:
                left = deadline - self._clock()
                if left <= 0 or self._stop.is_set():
                    return None
                self.arrived.wait(left)
            self._drones[host].expecting = None
            return queue.pop(0).decode("ascii").strip()

    def close(self) -> None:
        """Stop both threads and close the sockets (djitellopy's client_socket with them)."""
        self._stop.set()
        for t in self._threads:
            t.join(1.0)
        self._ctl.close()
        self._state.close()
        self._dj.threads_initialized = False
        with self._lock:
            self.arrived.notify_all()

    # --- the threads ---
    def _loop(self, sock: socket.socket, handle: Callable[[bytes, tuple[str, int]], None]) -> None:
        while not self._stop.is_set():
            try:
                data, addr = sock.recvfrom(RECV_BYTES)
            except TimeoutError:
                continue
            except OSError as exc:
                if self._stop.is_set():
                    return
                log.debug("tello rx: %s", exc)  # e.g. ICMP unreachable of an earlier send: keep reading
                time.sleep(0.001)
                continue
            try:
                handle(data, addr)
            except Exception:  # nothing a datagram does may end reception
                log.exception("tello rx: datagram from %s dropped", addr)

    def _source(self, data: bytes, addr: tuple[str, int]) -> _Drone | None:
        drone = self._drones.get(addr[0])
        if drone is None:
            return None  # not a drone of ours (djitellopy drops these too)
        c = drone.counters
        if addr[1] != drone.address[1]:
            c.dropped["foreign"] += 1
        elif len(data) > MAX_DATAGRAM:
            c.dropped["oversize"] += 1
        elif not _PRINTABLE.match(data):
            c.dropped["corrupt"] += 1
        else:
            return drone
        return None

    def _on_state(self, data: bytes, addr: tuple[str, int]) -> None:
        drone = self._source(data, addr)
        if drone is None:
            return
        c = drone.counters
        try:
            report = check_state(data)
        except InputError as exc:
            c.dropped["range" if "range" in str(exc) else "corrupt"] += 1
            return
        now = self._clock()
        parsed = self._dj.Tello.parse_state(data.decode("ascii"))
        with self._lock:
            if c.state is None or report.time != c.state.time:
                c.motor_since = now
            c.state_prev, c.state_prev_at, c.state = c.state, c.last_state_at, report
            c.states += 1
            c.last_state_at = c.last_heard_at = now
            slot = self._dj.drones.get(addr[0])  # gone after the Tello's end()
            if slot is not None:
                slot["state"] = parsed

    def _on_reply(self, data: bytes, addr: tuple[str, int]) -> None:
        drone = self._source(data, addr)
        if drone is None:
            return
        with self._lock:
            c = drone.counters
            text = data.decode("ascii")
            if drone.expecting is None or not plausible_reply(drone.expecting, text):
                c.dropped["stray"] += 1
                return
            c.replies += 1
            c.last_heard_at = self._clock()
            drone.expecting = None  # one reply per command
            slot = self._dj.drones.get(addr[0])
            if slot is not None:
                slot["responses"].append(data)
            self.arrived.notify_all()

"""Simulated Tellos on UDP: one socket per drone on its own loopback address, SDK 2.0 text, state at 10 Hz.

Each drone i listens on (127.0.0.(2+i), base_port + i) (or an ephemeral port when base_port is 0), answers the
sender of each command from that socket, and sends its state string from the same socket to the host's state
port (default 127.0.0.1:8890) once it received `command` — so unmodified djitellopy, pointed at the drone with
`Tello(host)` and `t.address = (host, port)`, matches replies and state by source address as it does for real
Tellos. One thread runs a selector loop over all sockets and the world's physics (`SimTellos.serve`).

Faults per drone: `loss` (probability that a received datagram is dropped), `silent_after` (seconds after the
start when the drone stops answering and sending state, as if out of Wi-Fi range, for `silent_for` seconds; it
keeps flying its last rc until the command timeout lands it), `garbage` (probability that a reply is replaced
by the non-ASCII bytes real firmware sometimes sends, DJITelloPy#214) and a start `battery` level;
the world and the fake mocap of
`tello-fleet sim-tellos` take the others (`Faults`, `StreamFaults`). Fault times are simulator seconds.

The radio (`links`, sim_backend.radio): per drone and direction, delay, jitter and (burst) loss of every datagram,
commands and rc on the way up, replies and state on the way down.

`on_rc(drone index, receive ns, sticks)` (optional) hears of every rc datagram a drone accepts, stamped on the
time.monotonic_ns() clock when it reached the drone — the kernel's arrival stamp of the datagram (SO_TIMESTAMPNS,
so a busy loop does not make it late) plus the radio's delay — the far end of the fleet's latency path (mocap
frame → rc at the drone).
"""

from __future__ import annotations

import logging
import math
import selectors
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from planner.errors import InputError
from sim_backend.radio import Link, LinkSpec, Radio
from sim_backend.tello_model import Await
from sim_backend.world import World
from tello.sdk import MAX_DATAGRAM, parse_command

log = logging.getLogger(__name__)

STATE_PERIOD = 0.1  # s, the Tello's 10 Hz state stream
MAX_CATCHUP_S = 0.05  # simulated seconds of physics per loop turn at most (then sockets get their turn)
MAX_READS_PER_WAKE = 64  # datagrams read from one socket before physics gets its turn
SO_TIMESTAMPNS = 35  # Linux: a datagram's kernel arrival time (CLOCK_REALTIME) in its ancillary data
_STAMPED = sys.platform.startswith("linux")
_TIMESPEC = struct.Struct("qq")


HOSTILE_KINDS = ("non-ascii", "truncated", "out-of-range", "oversized", "empty", "stray-reply")
MOCAP = "mocap"  # the fault target naming the fake Motive stream, not a drone


def _window(after: float | None, duration: float, what: str) -> tuple[float, float] | None:
    """[after, after + duration) [s], or None when `after` is None; InputError naming `what` if it is no window."""
    if after is not None and not (after >= 0 and duration > 0):
        raise InputError(f"fault {what}_after must be ≥ 0 s and {what}_for > 0 s, got {after}, {duration}")
    return None if after is None else (after, after + duration)


@dataclass(frozen=True)
class Faults:
    """Faults injected into one simulated drone."""

    loss: float = 0.0  # probability that a received datagram is dropped
    silent_after: float | None = None  # s after the start when the drone stops answering (None: never) …
    silent_for: float = math.inf  # … for this long [s]
    garbage: float = 0.0  # probability that a reply is replaced by non-ASCII bytes (real firmware, DJITelloPy#214)
    hostile: float = 0.0  # hostile datagrams per second sent from the drone's own address (HOSTILE_KINDS)
    battery: float = 100.0  # start battery [%]
    untracked_after: float | None = None  # s from which the mocap loses the drone's body (None: never) …
    untracked_for: float = math.inf  # … for this long [s]
    drift_vx: float = 0.0  # world velocity [m/s] the drone drifts by while off the floor (wind, a bad IMU) …
    drift_vy: float = 0.0  # … and its y part …
    drift_after: float = 0.0  # … from this time on [s]

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss <= 1.0:
            raise InputError(f"fault loss must be within 0..1, got {self.loss}")
        if self.silent_after is not None and not (self.silent_after >= 0 and self.silent_for > 0):
            raise InputError(
                f"fault silent_after must be ≥ 0 s and silent_for > 0 s, got {self.silent_after}, {self.silent_for}"
            )
        if not 0.0 <= self.hostile <= 10000.0:
            raise InputError(f"fault hostile must be within 0..10000 datagrams/s, got {self.hostile}")
        if not 0.0 <= self.garbage <= 1.0:
            raise InputError(f"fault garbage must be within 0..1, got {self.garbage}")
        if not 0.0 <= self.battery <= 100.0:
            raise InputError(f"fault battery must be within 0..100 %, got {self.battery}")
        if not (math.isfinite(self.drift_vx) and math.isfinite(self.drift_vy) and self.drift_after >= 0):
            raise InputError(
                f"fault drift_vx, drift_vy must be finite and drift_after ≥ 0 s, got "
                f"{self.drift_vx}, {self.drift_vy}, {self.drift_after}"
            )
        _window(self.untracked_after, self.untracked_for, "untracked")

    @property
    def untracked(self) -> tuple[float, float] | None:
        """The window [t0, t1) [s] in which the mocap does not track the drone's body, or None."""
        return _window(self.untracked_after, self.untracked_for, "untracked")


@dataclass(frozen=True)
class StreamFaults:
    """Faults of the mocap stream (target MOCAP), times [s]: no frame for pause_for from pause_after on; what a
    Motive user does to the rigid bodies mid-stream (bodies by their drone number k, body id k): the streaming
    ids of swap_a and swap_b exchanged at swap_after, body `recreate` re-created under a new id at
    recreate_after, body `rename` renamed '<name>-renamed' at rename_after for rename_for."""

    pause_after: float | None = None
    pause_for: float = math.inf
    swap_after: float | None = None
    swap_a: float = 1
    swap_b: float = 2
    recreate_after: float | None = None
    recreate: float = 1
    rename_after: float | None = None
    rename: float = 1
    rename_for: float = math.inf

    def __post_init__(self) -> None:
        _window(self.pause_after, self.pause_for, "pause")
        _window(self.rename_after, self.rename_for, "rename")
        for name in ("swap_after", "recreate_after"):
            if getattr(self, name) is not None and not getattr(self, name) >= 0:
                raise InputError(f"fault {name} must be ≥ 0 s, got {getattr(self, name)}")
        for name in ("swap_a", "swap_b", "recreate", "rename"):
            if not (getattr(self, name) >= 1 and float(getattr(self, name)).is_integer()):
                raise InputError(f"fault {name} must be a drone number ≥ 1, got {getattr(self, name)}")
        if self.swap_after is not None and self.swap_a == self.swap_b:
            raise InputError(f"fault swap_a and swap_b must differ, got {self.swap_a:g} twice")

    @property
    def pause(self) -> tuple[float, float] | None:
        """The window [t0, t1) [s] without frames, or None."""
        return _window(self.pause_after, self.pause_for, "pause")

    def model_changes(self, bodies: list[tuple[int, str]]) -> list[tuple[float, dict[int, int], dict[int, str]]]:
        """The rigid-body changes as (t [s], {body id: new streaming id}, {body id: new name}), in time order;
        InputError naming a body number the world does not have."""
        names = dict(bodies)
        out: list[tuple[float, dict[int, int], dict[int, str]]] = []

        def body(value: float, key: str) -> int:
            if int(value) not in names:
                raise InputError(f"fault mocap:{key}={value:g}: no body {value:g} (have 1..{len(names)})")
            return int(value)

        if self.swap_after is not None:
            a, b = body(self.swap_a, "swap_a"), body(self.swap_b, "swap_b")
            out.append((self.swap_after, {a: b, b: a}, {}))
        if self.recreate_after is not None:
            k = body(self.recreate, "recreate")
            out.append((self.recreate_after, {k: max(names) + 100 + k}, {}))
        if self.rename_after is not None:
            k = body(self.rename, "rename")
            out.append((self.rename_after, {}, {k: f"{names[k]}-renamed"}))
            if math.isfinite(self.rename_for):
                out.append((self.rename_after + self.rename_for, {}, {k: names[k]}))
        return sorted(out, key=lambda c: c[0])


def parse_fault(text: str) -> tuple[str, Faults | StreamFaults]:
    """`NAME:key=value[,key=value]` -> (NAME, its faults): a drone's Faults, StreamFaults for NAME = MOCAP; the keys
    are their fields."""
    name, sep, spec = text.partition(":")
    if not sep or not name or not spec:
        raise InputError(f"fault {text!r} is not of the form NAME:key=value[,key=value]")
    kind = StreamFaults if name == MOCAP else Faults
    known = {f.name for f in fields(kind)}
    values: dict[str, float] = {}
    for item in spec.split(","):
        key, eq, raw = item.partition("=")
        if not eq or key not in known:
            raise InputError(f"fault {text!r}: {item!r} is not key=value with key in {sorted(known)}")
        try:
            values[key] = float(raw)
        except ValueError:
            raise InputError(f"fault {text!r}: {key} must be a number, got {raw!r}") from None
    return name, kind(**values)


@dataclass(frozen=True)
class Endpoint:
    """Where a simulated drone listens."""

    name: str
    host: str
    port: int


@dataclass
class DroneCounters:
    """What one simulated drone saw (mutated by the server thread only)."""

    received: int = 0
    lost: int = 0  # dropped by the loss fault or while silent
    malformed: int = 0  # answered `error`, nothing changed
    replies: int = 0
    states: int = 0


def drone_host(i: int) -> str:
    """Loopback address of drone i (127.0.0.2, 127.0.0.3, …)."""
    if not 0 <= i < 253:
        raise InputError(f"at most 253 simulated drones fit on 127.0.0.2..254, got index {i}")
    return f"127.0.0.{2 + i}"


class SimTellos:
    """The UDP endpoints of a `World`'s drones. Use as a context manager; `serve` runs the loop."""

    def __init__(
        self,
        world: World,
        base_port: int = 0,
        state_addr: tuple[str, int] = ("127.0.0.1", 8890),
        faults: Mapping[str, Faults] | None = None,
        clock: Callable[[], float] = time.monotonic,
        seed: int = 0,
        on_rc: Callable[[int, int, tuple[int, ...]], None] | None = None,
        links: Mapping[str, tuple[LinkSpec, LinkSpec]] | None = None,
    ) -> None:
        faults = dict(faults or {})
        unknown = set(faults) - set(world.names)
        if unknown:
            raise InputError(f"faults given for unknown drones {sorted(unknown)} (have {list(world.names)})")
        if not 0 <= base_port <= 65535 - len(world.names):
            raise InputError(f"base_port must be within 0..{65535 - len(world.names)}, got {base_port}")
        self.world = world
        self.state_addr = state_addr
        self.faults = [faults.get(name, Faults()) for name in world.names]
        links = dict(links or {})
        unknown = set(links) - set(world.names) - {"*"}
        if unknown:
            raise InputError(f"links given for unknown drones {sorted(unknown)} (have {list(world.names)})")
        both = [links.get(name, links.get("*", (LinkSpec(), LinkSpec()))) for name in world.names]
        link_rng = np.random.default_rng(seed + 1)
        self._up = [None if up.ideal else Link(up, link_rng) for up, _ in both]
        self._down = [None if down.ideal else Link(down, link_rng) for _, down in both]
        self._radio: Radio[tuple[Any, ...]] = Radio()  # ("up" | "down", the handler's arguments…)
        self.counters = [DroneCounters() for _ in world.names]
        self._clock = clock
        self._on_rc = on_rc
        self._t0 = clock() - world.t  # server clock -> world time offset
        self._rng = np.random.default_rng(seed)
        self._base_port = base_port
        self._socks: list[socket.socket] = []
        self._selector: selectors.BaseSelector | None = None
        self._sdk = [False] * len(world.names)
        self._waiting: list[tuple[tuple[str, int], Await] | None] = [None] * len(world.names)
        self._next_state = 0.0
        self._controller: list[tuple[str, int] | None] = [None] * len(world.names)  # who sent `command`
        self.hostile_sent = [dict.fromkeys(HOSTILE_KINDS, 0) for _ in world.names]
        self.endpoints: list[Endpoint] = []

    # --- lifetime ---
    def __enter__(self) -> SimTellos:
        self._selector = selectors.DefaultSelector()
        try:
            for i, name in enumerate(self.world.names):
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._socks.append(sock)
                port = self._base_port + i if self._base_port else 0
                try:
                    sock.bind((drone_host(i), port))
                except OSError as exc:
                    raise InputError(f"simulated drone {name!r}: cannot bind {drone_host(i)}:{port}: {exc}") from None
                sock.setblocking(False)
                if _STAMPED:
                    sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
                self._selector.register(sock, selectors.EVENT_READ, i)
                self.endpoints.append(Endpoint(name, *sock.getsockname()))
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._selector is not None:
            self._selector.close()
            self._selector = None
        for sock in self._socks:
            sock.close()
        self._socks = []

    def now(self) -> float:
        """World time for the server clock's present."""
        return self._clock() - self._t0

    def serve(self, stop: threading.Event) -> None:
        """Run until `stop` is set: datagrams, physics, state stream (the event is checked every physics period)."""
        if self._selector is None:
            raise RuntimeError("SimTellos.serve called outside its context")
        while not stop.is_set():
            self.serve_once()

    def serve_once(self) -> None:
        """One turn of the loop: wait at most one physics period for datagrams, then catch physics up."""
        assert self._selector is not None
        timeout = max(0.0, min(self.world.t + self.world.dt - self.now(), self._radio.next_due() - self._clock()))
        for key, _ in self._selector.select(timeout):
            self._drain(key.fileobj, key.data)  # type: ignore[arg-type]
        for item in self._radio.pop_due(self._clock()):
            if item[0] == "up":
                self._handle(*item[1:])
            else:
                self._transmit(*item[1:])
        self._catch_up()
        self._settle()
        if self.world.t >= self._next_state:
            self._next_state += STATE_PERIOD
            if self._next_state <= self.world.t:  # fell behind (or first state): restart the 10 Hz grid from now
                self._next_state = self.world.t + STATE_PERIOD
            self._send_states()

    # --- internals ---
    def _catch_up(self) -> None:
        """Physics up to now, but at most MAX_CATCHUP_S per call: a starved process (an overloaded host) keeps
        answering datagrams between chunks instead of spiralling into ever longer catch-ups."""
        self.world.step_to(min(self.now(), self.world.t + MAX_CATCHUP_S))

    def _silent(self, i: int) -> bool:
        f = self.faults[i]
        return f.silent_after is not None and f.silent_after <= self.now() < f.silent_after + f.silent_for

    def _drain(self, sock: socket.socket, i: int) -> None:
        for _ in range(MAX_READS_PER_WAKE):
            try:
                data, ancillary, _flags, addr = sock.recvmsg(MAX_DATAGRAM + 1, 64)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # e.g. ICMP port unreachable reported on the socket
                log.debug("drone %s: recv error %s", self.world.names[i], exc)
                continue
            arrived_ns = _arrival_ns(ancillary)
            up = self._up[i]
            if up is None:
                self._handle(sock, i, data, addr, arrived_ns)
                continue
            now = self._clock()
            due = up.due(now)
            if due is None:
                self.counters[i].lost += 1
            else:  # it reaches the drone the radio's delay after it reached the antenna
                self._radio.schedule(due, ("up", sock, i, data, addr, arrived_ns + round((due - now) * 1e9)))

    def _handle(self, sock: socket.socket, i: int, data: bytes, addr: tuple[str, int], recv_ns: int) -> None:
        """A datagram that reached drone i at recv_ns [monotonic ns]."""
        counters = self.counters[i]
        counters.received += 1
        if self._silent(i) or self._rng.random() < self.faults[i].loss:
            counters.lost += 1
            return
        try:
            cmd = parse_command(data)
        except InputError as exc:
            counters.malformed += 1
            log.debug("drone %s: refused %r: %s", self.world.names[i], data[:64], exc)
            self._reply(sock, i, "error", addr)
            return
        if cmd.word == "rc" and self._on_rc is not None:
            self._on_rc(i, recv_ns, cmd.args)  # type: ignore[arg-type]
        reply = self.world.command(i, cmd)
        if cmd.word == "command":
            self._sdk[i] = True
            self._controller[i] = addr
        if isinstance(reply, Await):
            self._waiting[i] = (addr, reply)
        elif reply is not None:
            self._reply(sock, i, reply, addr)

    def _reply(self, sock: socket.socket, i: int, text: str, addr: tuple[str, int]) -> None:
        data = text.encode("ascii")
        if self.faults[i].garbage and self._rng.random() < self.faults[i].garbage:
            data = b"\xcc\x18\x01\xb9\x88V\x00\xe2\x07\x00\x00\x00\x00"  # as DJITelloPy#214 reports
        self.counters[i].replies += 1
        self._out(sock, i, data, addr)

    def _out(self, sock: socket.socket, i: int, data: bytes, addr: tuple[str, int]) -> None:
        down = self._down[i]
        if down is None:
            self._transmit(sock, i, data, addr)
        elif not self._radio.push(down, self._clock(), ("down", sock, i, data, addr)):
            self.counters[i].lost += 1

    def _transmit(self, sock: socket.socket, i: int, data: bytes, addr: tuple[str, int]) -> None:
        try:
            sock.sendto(data, addr)
        except OSError as exc:
            log.debug("drone %s: datagram to %s failed: %s", self.world.names[i], addr, exc)

    def _settle(self) -> None:
        for i, waiting in enumerate(self._waiting):
            if waiting is None:
                continue
            addr, kind = waiting
            reply = self.world.settle(i, kind)
            if reply is not None:
                self._waiting[i] = None
                if not self._silent(i):
                    self._reply(self._socks[i], i, reply, addr)

    def _send_states(self) -> None:
        for i, sock in enumerate(self._socks):
            if not self._sdk[i] or self._silent(i):
                continue
            self.counters[i].states += 1
            report = self.world.report(i).encode()
            self._out(sock, i, report, self.state_addr)
            if self.faults[i].hostile:
                self._send_hostile(sock, i, report)

    def _send_hostile(self, sock: socket.socket, i: int, report: bytes) -> None:
        """The hostile fault: datagrams a receiver must drop, from the drone's own address, on the wire."""
        for _ in range(self._rng.poisson(self.faults[i].hostile * STATE_PERIOD)):
            kind = HOSTILE_KINDS[int(self._rng.integers(len(HOSTILE_KINDS)))]
            to = self.state_addr
            if kind == "non-ascii":
                data = bytes(self._rng.integers(128, 256, int(self._rng.integers(1, 200)), dtype=np.uint8))
            elif kind == "truncated":
                data = report[: int(self._rng.integers(1, len(report) - 40))]
            elif kind == "out-of-range":
                data = report.replace(b";bat:", b";bat:9", 1).replace(b";h:", b";h:77777", 1)
            elif kind == "oversized":
                data = report * 20
            elif kind == "empty":
                data = b""
            else:
                controller = self._controller[i]
                if controller is None:
                    continue
                data, to = (b"ok" if self._rng.random() < 0.5 else b"error"), controller
            self.hostile_sent[i][kind] += 1
            try:
                sock.sendto(data, to)
            except OSError:
                pass


def _arrival_ns(ancillary: list[tuple[int, int, bytes]]) -> int:
    """A received datagram's kernel arrival stamp on the time.monotonic_ns() clock (now, when there is none)."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(data)
            return sec * 1_000_000_000 + nsec - (time.time_ns() - time.monotonic_ns())
    return time.monotonic_ns()


def start_in_thread(sim: SimTellos) -> tuple[threading.Thread, threading.Event]:
    """Serve an opened `SimTellos` from a daemon thread; set the event and join the thread to stop it."""
    stop = threading.Event()
    thread = threading.Thread(target=sim.serve, args=(stop,), name="sim-tellos", daemon=True)
    thread.start()
    return thread, stop

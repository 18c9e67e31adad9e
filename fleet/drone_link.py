"""The drone link: the one process on a host that owns djitellopy `Tello` objects, for the session commands.

djitellopy binds UDP 8889 (replies) and 8890 (state) on all interfaces in its first `Tello()`, so only one
process per host can use it; the planners send rc over their own sockets (`fleet.rc_sender`). The link works
for real and simulated drones alike: a drone is (name, host, port) and the link sets `tello.address` to
(host, port) — a real Tello is (its IP, 8889), a simulated one is its `sim-tellos` endpoint — without
changing djitellopy (it matches replies and state by the sender's IP, which is the drone's own address).

Commands: connect (`command`, then wait for the first state packet), takeoff, land, emergency (sent at once,
never waiting behind another command), battery and state (from the 10 Hz state stream). A keep-alive thread
asks each connected drone `battery?` when the link has sent it nothing for `keepalive_s` (default 5 s, well
inside the Tello's 15 s auto-land). Every failure names the drone and its address.
"""

from __future__ import annotations

import ipaddress
import logging
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

from planner.errors import InputError

log = logging.getLogger(__name__)

STATE_WAIT_S = 1.0  # connect waits this long for the first state packet (as djitellopy's connect does)


@dataclass(frozen=True)
class DroneAddress:
    """A drone the link talks to: a real Tello (IP, 8889) or a simulated one (127.0.0.k, its port)."""

    name: str
    host: str
    port: int = 8889

    def __str__(self) -> str:
        return f"drone {self.name!r} at {self.host}:{self.port}"


class DroneLinkError(RuntimeError):
    """One or more drones failed a command; `failures` maps each drone's name to its message."""

    def __init__(self, failures: dict[str, str]) -> None:
        super().__init__("; ".join(failures.values()))
        self.failures = failures

    def __reduce__(self) -> tuple[type, tuple[dict[str, str]]]:
        """Pickle by the failures (a dry run's error crosses a process pool)."""
        return type(self), (self.failures,)


@dataclass(frozen=True)
class LinkStatus:
    """What the link knows about one drone."""

    name: str
    host: str
    port: int
    connected: bool
    flying: bool
    battery: int | None  # % from the state stream (or the last `battery?`), None before any
    keepalive_failures: int  # consecutive keep-alives without an answer


class _Drone:
    """Mutable per-drone record, guarded by `lock` (one command in flight per drone)."""

    def __init__(self, address: DroneAddress, tello: Any) -> None:
        self.address = address
        self.tello = tello
        self.lock = threading.Lock()
        self.connected = False
        self.last_sent = -float("inf")
        self.battery: int | None = None
        self.keepalive_failures = 0


class DroneLink:
    """Session commands for a set of drones through djitellopy (`with DroneLink(drones) as link: …`).

    Methods taking `*names` act on those drones (all when none are given) in parallel and raise
    `DroneLinkError` listing every drone that failed, after all have been tried.
    timeout_s: reply timeout of connect / keep-alive [whole s]; retries: djitellopy's tries per command.
    """

    def __init__(
        self,
        drones: Sequence[DroneAddress],
        timeout_s: int = 3,
        retries: int = 2,
        keepalive_s: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        names = [d.name for d in drones]
        if not drones or len(set(names)) != len(names):
            raise InputError(f"drone link needs unique drone names, got {names}")
        for d in drones:
            try:
                ipaddress.ip_address(d.host)
            except ValueError:
                raise InputError(f"{d}: the host must be an IP literal (djitellopy matches replies by IP)") from None
        hosts = [d.host for d in drones]
        if len(set(hosts)) != len(hosts):
            raise InputError(f"drone link needs one IP per drone (djitellopy matches replies by IP), got {hosts}")
        if not (isinstance(timeout_s, int) and timeout_s >= 1) or retries < 1 or not 0 < keepalive_s < 15:
            raise InputError(
                f"drone link: timeout_s must be a whole number ≥ 1, retries ≥ 1, keepalive_s in (0, 15); "
                f"got {timeout_s!r}, {retries!r}, {keepalive_s!r}"
            )
        from djitellopy import Tello  # heavy (PyAV); only the link process needs it

        self.timeout_s, self.keepalive_s = timeout_s, keepalive_s
        self._clock = clock
        self._drones: dict[str, _Drone] = {}
        for d in drones:
            try:
                tello = Tello(d.host, retry_count=retries)
            except OSError as exc:
                self._end_all()
                raise DroneLinkError({d.name: f"{d}: cannot bind djitellopy's UDP 8889 ({exc}); is another "
                                      "drone link running on this host?"}) from None
            tello.address = (d.host, d.port)
            self._drones[d.name] = _Drone(d, tello)
        self._pool = ThreadPoolExecutor(max_workers=len(drones), thread_name_prefix="drone-link")
        self._stop = threading.Event()
        self._keepalive = threading.Thread(target=self._keepalive_loop, name="drone-link-keepalive", daemon=True)
        self._keepalive.start()

    # --- lifetime ---
    def __enter__(self) -> DroneLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Land the drones that are flying (once, in parallel), stop the keep-alive and release djitellopy."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._keepalive.join(timeout=self.timeout_s + 1.0)
        flying = [n for n, d in self._drones.items() if d.tello.is_flying]
        try:
            if flying:
                self.land(*flying)
        except DroneLinkError as exc:
            log.error("drone link closing: %s", exc)
        finally:
            self._pool.shutdown(wait=True)
            self._end_all()

    def _end_all(self) -> None:
        for d in self._drones.values():
            d.tello.is_flying = False  # close() already tried to land; end() would try again
            d.tello.end()

    # --- commands ---
    def connect(self, *names: str) -> None:
        """Enter SDK mode (`command`) and wait for the first state packet."""
        self._each(names, self._connect_one)

    def takeoff(self, *names: str) -> None:
        """Take off and wait for the drone's `ok` (djitellopy waits up to 20 s)."""
        self._each(names, lambda d: self._checked(d, d.tello.takeoff))

    def land(self, *names: str) -> None:
        """Land and wait for the drone's `ok`."""
        self._each(names, lambda d: self._checked(d, d.tello.land))

    def emergency(self, *names: str) -> None:
        """Stop the motors now: sent at once to each drone without waiting for a command in flight or a reply."""
        failures = {}
        for d in self._select(names):
            try:
                d.tello.emergency()
                d.last_sent = self._clock()
            except OSError as exc:
                failures[d.address.name] = f"{d.address}: emergency not sent: {exc}"
        if failures:
            raise DroneLinkError(failures)

    def state(self, name: str) -> dict[str, int | float | str]:
        """The latest state packet of a drone, parsed by djitellopy (empty before the first one)."""
        return dict(self._select((name,))[0].tello.get_current_state())

    def battery(self, name: str) -> int:
        """Battery [%] from the state stream, or from the last keep-alive `battery?`."""
        d = self._select((name,))[0]
        bat = d.tello.get_current_state().get("bat", d.battery)
        if bat is None:
            raise DroneLinkError({name: f"{d.address}: no battery reading yet (not connected?)"})
        return int(bat)

    def status(self) -> dict[str, LinkStatus]:
        out = {}
        for name, d in self._drones.items():
            bat = d.tello.get_current_state().get("bat", d.battery)
            out[name] = LinkStatus(name, d.address.host, d.address.port, d.connected, bool(d.tello.is_flying),
                                   None if bat is None else int(bat), d.keepalive_failures)
        return out

    # --- internals ---
    def _select(self, names: Iterable[str]) -> list[_Drone]:
        names = list(names) or list(self._drones)
        unknown = [n for n in names if n not in self._drones]
        if unknown:
            raise InputError(f"drone link: unknown drone(s) {unknown} (have {list(self._drones)})")
        return [self._drones[n] for n in names]

    def _each(self, names: Sequence[str], fn: Callable[[_Drone], None]) -> None:
        drones = self._select(names)
        futures = {d.address.name: self._pool.submit(self._locked, d, fn) for d in drones}
        failures = {name: str(f.exception()) for name, f in futures.items() if f.exception() is not None}
        if failures:
            raise DroneLinkError(failures)

    def _locked(self, d: _Drone, fn: Callable[[_Drone], None]) -> None:
        with d.lock:
            try:
                fn(d)
            finally:
                d.last_sent = self._clock()

    def _checked(self, d: _Drone, call: Callable[[], object]) -> None:
        from djitellopy import TelloException

        try:
            call()
        except (TelloException, OSError) as exc:
            raise RuntimeError(f"{d.address}: {exc}") from None

    def _connect_one(self, d: _Drone) -> None:
        from djitellopy import TelloException

        try:
            d.tello.send_control_command("command", timeout=self.timeout_s)
        except (TelloException, OSError) as exc:
            raise RuntimeError(f"{d.address}: no 'ok' to 'command' within {self.timeout_s} s: {exc}") from None
        deadline = self._clock() + STATE_WAIT_S
        while not d.tello.get_current_state() and self._clock() < deadline:
            time.sleep(0.05)
        if not d.tello.get_current_state():
            raise RuntimeError(f"{d.address}: answered 'command' but sent no state packet within {STATE_WAIT_S} s "
                               "(is UDP 8890 free on this host and reachable from the drone?)")
        d.connected = True

    def _keepalive_one(self, d: _Drone) -> None:
        if not d.lock.acquire(blocking=False):
            return  # a command is in flight: that keeps the drone alive
        try:
            reply = d.tello.send_command_with_return("battery?", timeout=self.timeout_s)
            d.last_sent = self._clock()
            try:
                d.battery = int(reply)
                d.keepalive_failures = 0
            except ValueError:
                d.keepalive_failures += 1
                log.warning("%s: keep-alive 'battery?' got %r", d.address, reply)
        except OSError as exc:
            d.keepalive_failures += 1
            log.warning("%s: keep-alive failed: %s", d.address, exc)
        finally:
            d.lock.release()

    def _keepalive_loop(self) -> None:
        period = min(1.0, self.keepalive_s / 2)
        while not self._stop.wait(period):
            due = [d for d in self._drones.values() if d.connected and self._clock() - d.last_sent >= self.keepalive_s]
            for d in due:
                self._pool.submit(self._keepalive_one, d)

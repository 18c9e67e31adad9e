"""The drone link: the one process on a host that owns djitellopy `Tello` objects, for the session commands.

djitellopy binds UDP 8889 (replies) and 8890 (state) on all interfaces, so only one process per host can use
it; the planners send rc over their own sockets (`fleet.node.rc_sender`). The link works for real and simulated
drones alike: a drone is (name, host, port) and the link sets `tello.address` to (host, port) — a real Tello is
(its IP, 8889), a simulated one is its `sim-tellos` endpoint. Reception is ours (`fleet.hub.tello_rx`: no datagram
can stop it, a reply is taken only while its command is outstanding); commands go out through djitellopy.

Commands are confirmed by the drone's state, not by one reply, and re-sent while unconfirmed (a lost datagram
costs at most RESEND_S): connect sends `command` every REPLY_S until an `ok` (for connect_s) and waits for
state; takeoff is done once the state shows the drone up (height ≥ AIRBORNE_CM, motor time running) and
no longer climbing, or its `ok` with the drone up; land is done once the state shows it on the ground
(height ≤ GROUND_CM and the motor time stopped for MOTOR_STOP_S, or its `ok` with the drone down); it is
given up only when the drone's link has been silent for give_up_s. A keep-alive thread asks each connected
drone `battery?` when the link has sent it nothing for `keepalive_s` (default 5 s, well inside the Tello's
15 s auto-land). Every failure names the drone and its address.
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

STATE_WAIT_S = 3.0  # connect waits this long for the first state packet after the ok (djitellopy: 1 s)
REPLY_S = 0.5  # one try of a command waits this long for its reply
RESEND_S = 1.0  # takeoff / land re-sent this often while the state does not confirm them
AIRBORNE_CM = 30  # the state's height at or above this: off the ground
GROUND_CM = 10  # at or below this: on the ground (with the motors stopped)
MOTOR_STOP_S = 1.5  # the state's motor time (whole seconds) unchanged this long: the motors are off
TAKEOFF_SENDS = 3  # a drone whose state shows no take-off after this many sends has refused it
TAKEOFF_S = 20.0  # a take-off not confirmed within this fails (djitellopy's own take-off timeout)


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
    timeout_s: how long connect keeps trying `command` [s]; retries: kept for callers (tries are by time now);
    give_up_s: land gives up on a drone whose link has been silent this long [s]; ports: the UDP (control,
    state) ports our receivers bind (fleet.hub.tello_rx; a real Tello's are 8889 and 8890).
    """

    def __init__(
        self,
        drones: Sequence[DroneAddress],
        timeout_s: float = 5.0,
        retries: int = 2,
        keepalive_s: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
        give_up_s: float = 10.0,
        ports: tuple[int, int] = (8889, 8890),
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
        if not 0 < timeout_s <= 60 or retries < 1 or not 0 < keepalive_s < 15 or not 0 < give_up_s <= 600:
            raise InputError(
                f"drone link: timeout_s must be within (0, 60] s, retries ≥ 1, keepalive_s in (0, 15), give_up_s in "
                f"(0, 600]; got {timeout_s!r}, {retries!r}, {keepalive_s!r}, {give_up_s!r}"
            )
        from djitellopy import Tello  # heavy (PyAV); only the link process needs it

        from fleet.hub.tello_rx import TelloRx

        self.timeout_s, self.keepalive_s, self.give_up_s = timeout_s, keepalive_s, give_up_s
        self._clock = clock
        self._drones: dict[str, _Drone] = {}
        try:
            self.rx = TelloRx(clock, ports)
        except OSError as exc:
            raise DroneLinkError(
                {
                    d.name: f"{d}: cannot bind UDP {ports[0]}/{ports[1]} ({exc}); is another drone link running on "
                    "this host?"
                    for d in drones
                }
            ) from None
        for d in drones:
            tello = Tello(d.host, retry_count=retries)
            tello.address = (d.host, d.port)
            self.rx.register(tello.address)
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
        """Land the drones that may be up (in parallel, until confirmed or silent), stop the keep-alive, release
        djitellopy and the receivers."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._keepalive.join(timeout=REPLY_S + 1.5)
        up = [n for n in self._drones if not self.on_ground(n) and self.link_age(n) < self.give_up_s]
        try:
            if up:
                self.land(*up)
        except DroneLinkError as exc:
            log.error("drone link closing: %s", exc)
        finally:
            self._pool.shutdown(wait=True)
            self._end_all()

    def _end_all(self) -> None:
        for d in self._drones.values():
            d.tello.is_flying = False  # close() already landed what it could; end() would try again
            d.tello.end()
        self.rx.close()

    # --- commands ---
    def connect(self, *names: str) -> None:
        """Enter SDK mode (`command`, re-sent every REPLY_S for timeout_s) and wait for the first state packet."""
        self._each(names, self._connect_one)

    def takeoff(self, *names: str) -> None:
        """Take off, confirmed by the state (re-sent every RESEND_S while the drone shows no sign of it)."""
        self._each(names, self._takeoff_one)

    def land(self, *names: str, cut: Callable[[], bool] | None = None) -> None:
        """Land, re-sent every RESEND_S until the state shows the drone on the ground; fails for a drone whose
        link stays silent give_up_s. `cut()` true (a second Ctrl-C): `emergency` instead, once."""
        self._each(names, lambda d: self._land_one(d, cut))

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

    def link_age(self, name: str) -> float:
        """Seconds since the drone's latest valid state packet (inf before any)."""
        d = self._select((name,))[0]
        return self._clock() - self.rx.counters(d.address.host).last_state_at

    def on_ground(self, name: str) -> bool:
        """The state shows the drone on the ground with its motors stopped (False before any state)."""
        c = self.rx.counters(self._select((name,))[0].address.host)
        return c.state is not None and c.state.h <= GROUND_CM and self._clock() - c.motor_since >= MOTOR_STOP_S

    def airborne(self, name: str) -> bool:
        """The state shows the drone up (height ≥ AIRBORNE_CM)."""
        c = self.rx.counters(self._select((name,))[0].address.host)
        return c.state is not None and c.state.h >= AIRBORNE_CM

    def rx_counts(self) -> dict[str, dict[str, Any]]:
        """Per drone: datagrams accepted and dropped by kind (fleet.hub.tello_rx)."""
        return {n: self.rx.counters(d.address.host).as_dict() for n, d in self._drones.items()}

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
            out[name] = LinkStatus(
                name,
                d.address.host,
                d.address.port,
                d.connected,
                not self.on_ground(name),
                None if bat is None else int(bat),
                d.keepalive_failures,
            )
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

    def _send(self, d: _Drone, command: str) -> None:
        """Send one command through djitellopy's socket, its reply awaited from now on."""
        self.rx.expect(d.address.host, command)
        try:
            d.tello.send_command_without_return(command)
        except OSError as exc:
            log.warning("%s: %r not sent: %s", d.address, command, exc)
        d.last_sent = self._clock()

    def _exchange(self, d: _Drone, command: str, timeout_s: float = REPLY_S) -> str | None:
        self._send(d, command)
        return self.rx.wait_reply(d.address.host, timeout_s)

    def _connect_one(self, d: _Drone) -> None:
        deadline = self._clock() + self.timeout_s
        tries, reply = 0, None
        while reply != "ok" and self._clock() < deadline:
            reply = self._exchange(d, "command")
            tries += 1
        if reply != "ok":
            c = self.rx.counters(d.address.host)
            heard = sum(c.dropped.values()) + c.states + c.replies
            raise RuntimeError(
                f"{d.address}: no 'ok' to 'command' in {tries} tries over {self.timeout_s:g} s"
                + (f" (last reply {reply!r})" if reply else " (no reply)")
                + (f"; {heard} datagrams from it dropped: {c.dropped}" if heard else "")
            )
        c = self.rx.counters(d.address.host)
        state_deadline = self._clock() + STATE_WAIT_S
        while c.state is None and self._clock() < state_deadline:
            time.sleep(0.05)
        if c.state is None:
            raise RuntimeError(
                f"{d.address}: answered 'command' but sent no state packet within {STATE_WAIT_S} s "
                "(is UDP 8890 free on this host and reachable from the drone?)"
            )
        d.connected = True

    def _takeoff_one(self, d: _Drone) -> None:
        c = self.rx.counters(d.address.host)
        motor0 = c.state.time if c.state is not None else None

        def started() -> bool:  # any sign of a take-off in the state
            s = c.state
            return s is not None and (s.time != motor0 or s.h > GROUND_CM or s.vgz != 0)

        t0 = self._clock()
        ok_seen = False
        sends, errors = 0, list[str]()
        while self._clock() - t0 < TAKEOFF_S:
            if not started():
                if sends >= TAKEOFF_SENDS:  # its state never moved: refused (low battery …) or not listening
                    raise RuntimeError(
                        f"{d.address}: no take-off after {sends} 'takeoff' over {sends * RESEND_S:g} s"
                        + (f" (replies {errors[-3:]})" if errors else " (no reply)")
                    )
                self._send(d, "takeoff")  # again: the last one (or its effect) was lost
                sends += 1
            wait_until = self._clock() + RESEND_S
            while self._clock() < wait_until:
                reply = self.rx.wait_reply(d.address.host, 0.1)
                if reply is not None and reply.lower().startswith("error"):
                    errors.append(reply)  # one `error` may be a stray: only the state decides
                ok_seen = ok_seen or reply == "ok"
                s, prev = c.state, c.state_prev
                if (
                    s is not None
                    and s.h >= AIRBORNE_CM
                    and (ok_seen or (s.vgz == 0 and prev is not None and prev.vgz == 0 and prev.h >= AIRBORNE_CM))
                ):
                    d.tello.is_flying = True
                    self.rx.expect(d.address.host, None)
                    return
        raise RuntimeError(f"{d.address}: take-off not confirmed by its state within {TAKEOFF_S:g} s")

    def _land_one(self, d: _Drone, cut: Callable[[], bool] | None) -> None:
        name = d.address.name
        last_send = -float("inf")
        cut_sent = False
        while True:
            if self.on_ground(name):
                d.tello.is_flying = False
                self.rx.expect(d.address.host, None)
                return
            age = self.link_age(name)
            if age >= self.give_up_s:
                raise RuntimeError(f"{d.address}: not confirmed landed, its link silent for {age:.1f} s")
            if cut is not None and cut() and not cut_sent:
                cut_sent = True
                d.tello.emergency()
                log.warning("%s: emergency sent", d.address)
            if not cut_sent and self._clock() - last_send >= RESEND_S:
                last_send = self._clock()
                self._send(d, "land")
            reply = self.rx.wait_reply(d.address.host, 0.1)
            if reply is not None and reply.lower().startswith("error"):
                log.debug("%s: 'land' answered %r", d.address, reply)

    def _keepalive_one(self, d: _Drone) -> None:
        if not d.lock.acquire(blocking=False):
            return  # a command is in flight: that keeps the drone alive
        try:
            reply = self._exchange(d, "battery?", 1.0)
            try:
                d.battery = int(reply or "")
                d.keepalive_failures = 0
            except ValueError:
                d.keepalive_failures += 1
                log.warning("%s: keep-alive 'battery?' got %r", d.address, reply)
        finally:
            d.lock.release()

    def _keepalive_loop(self) -> None:
        period = min(1.0, self.keepalive_s / 2)
        while not self._stop.wait(period):
            due = [d for d in self._drones.values() if d.connected and self._clock() - d.last_sent >= self.keepalive_s]
            for d in due:
                self._pool.submit(self._keepalive_one, d)

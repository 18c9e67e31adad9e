"""The planner's own rc socket: `rc a b c d` datagrams to one drone, rate limited, sent only while enabled.

rc has no reply, so each per-drone planner process sends rc over its own ephemeral UDP socket while the one
drone-link process owns djitellopy (ports 8889/8890) for the session commands. Anything the drone answers on
this socket (e.g. `error Not joystick` for rc while landed) is drained and counted, never mixed into the
drone link's reply queue.

Link delay (with `probe`, as the planner uses it): while the gate is open, `battery?` goes out every PROBE_S
on the same socket; the round trip to
its numeric reply is sampled and `one_way_s()` is half the median of the last RTT_SAMPLES (the planner plans
for when its rc lands, fleet.node.process). A reply after PROBE_TIMEOUT_S is not sampled.

The `enabled` gate is set by the planner from the fleet's mode messages (flying and under planner control).
A Tello keeps executing its last rc, so closing the gate sends one `rc 0 0 0 0` if the last rc sent moved
the drone.
"""

from __future__ import annotations

import ipaddress
import logging
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from common.addresses import AddressError, parse_ip, parse_port
from planner.errors import InputError
from tello.sdk import format_rc

log = logging.getLogger(__name__)

MAX_DRAIN = 16  # replies read per send
PROBE_S = 1.0  # a `battery?` round trip is measured this often while the gate is open
PROBE_TIMEOUT_S = 0.8  # a reply later than this is not counted as the probe's
RTT_SAMPLES = 9  # the one-way estimate is half the median of this many round trips


@dataclass
class RcStats:
    """Counters of one sender."""

    sent: int = 0
    rate_limited: int = 0  # dropped: closer than 1/max_rate_hz to the previous datagram
    gated: int = 0  # dropped: the gate was closed
    replies: int = 0  # datagrams the drone sent back, probe answers aside (rc normally gets none)
    last_reply: str = ""
    probes: int = 0  # `battery?` round trips started …
    rtt_samples: int = 0  # … and measured


class RcSender:
    """Sends one drone's rc sticks from the planner process.

    address     : the drone's (host, port) — a real Tello's 8889 or a simulated drone's endpoint
    max_rate_hz : at most this many datagrams per second; faster calls are dropped (the next one goes out)
    bind_host   : local address; default 127.0.0.1 for a loopback drone, else all interfaces (Wi-Fi)
    probe       : measure the link's round trip with `battery?` every PROBE_S (see `one_way_s`)
    """

    def __init__(
        self,
        address: tuple[str, int],
        max_rate_hz: float = 30.0,
        bind_host: str | None = None,
        clock: Callable[[], float] = time.monotonic,
        probe: bool = False,
    ) -> None:
        if not 0 < max_rate_hz <= 1000:
            raise InputError(f"RcSender max_rate_hz must be within (0, 1000], got {max_rate_hz}")
        try:
            self.address = (parse_ip(address[0]), parse_port(address[1]))
        except AddressError as exc:
            raise InputError(f"RcSender address {address!r}: {exc}") from None
        loopback = ipaddress.ip_address(self.address[0]).is_loopback
        self.min_interval = 1.0 / max_rate_hz
        self.stats = RcStats()
        self._clock = clock
        self._lock = threading.Lock()
        self._enabled = False
        self._last_sent_at = -float("inf")
        self._last_rc: tuple[int, int, int, int] = (0, 0, 0, 0)
        self._probe = probe
        self._probe_at = -float("inf")  # when the outstanding probe went out (-inf: none)
        self._last_probe = -float("inf")
        self._rtts: list[float] = []
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((bind_host if bind_host is not None else ("127.0.0.1" if loopback else ""), 0))
            self._sock.setblocking(False)
        except OSError:
            self._sock.close()
            raise

    def __enter__(self) -> RcSender:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the gate (sending a final zero rc if needed) and the socket."""
        try:
            self.set_enabled(False)
        finally:
            self._sock.close()

    @property
    def enabled(self) -> bool:
        return self._enabled

    def set_enabled(self, flag: bool) -> None:
        """Open or close the gate; closing it after a moving rc sends `rc 0 0 0 0` at once."""
        with self._lock:
            if self._enabled and not flag and any(self._last_rc):
                self._send_locked((0, 0, 0, 0))
            self._enabled = bool(flag)

    def send(self, rc: Sequence[int]) -> bool:
        """Send sticks a b c d (each −100…100) if the gate is open and the rate allows; True if sent."""
        values = tuple(int(v) for v in rc)
        if len(values) != 4 or any(not -100 <= v <= 100 for v in values):
            raise InputError(f"rc sticks must be 4 integers within −100..100, got {tuple(rc)}")
        with self._lock:
            self._drain_locked()
            if not self._enabled:
                self.stats.gated += 1
                return False
            if self._clock() - self._last_sent_at < self.min_interval:
                self.stats.rate_limited += 1
                return False
            sent = self._send_locked(values)
            now = self._clock()
            if sent and self._probe and now - self._last_probe >= PROBE_S:
                self._last_probe = now
                try:
                    self._sock.sendto(b"battery?", self.address)
                    self._probe_at = now
                    self.stats.probes += 1
                except OSError:
                    pass
            return sent

    def one_way_s(self) -> float:
        """Estimated one-way delay to the drone [s]: half the median measured round trip (0 before 3 samples)."""
        with self._lock:
            rtts = sorted(self._rtts)
        return rtts[len(rtts) // 2] / 2 if len(rtts) >= 3 else 0.0

    def send_command(self, word: str) -> bool:
        """Send one SDK command (e.g. `land`) past the gate and the rate limit, its reply drained later; True if
        sent. The planner lands its drone this way when its hub is gone (fleet.wire.beacon)."""
        with self._lock:
            self._drain_locked()
            try:
                self._sock.sendto(word.encode("ascii"), self.address)
            except OSError as exc:
                log.warning("%r to %s:%d failed: %s", word, *self.address, exc)
                return False
            self._last_rc = (0, 0, 0, 0)  # land / emergency end any stick motion
            return True

    def _send_locked(self, values: tuple[int, int, int, int]) -> bool:
        try:
            self._sock.sendto(format_rc(*values), self.address)
        except OSError as exc:
            log.warning("rc to %s:%d failed: %s", *self.address, exc)
            return False
        self._last_sent_at = self._clock()
        self._last_rc = values
        self.stats.sent += 1
        return True

    def _drain_locked(self) -> None:
        for _ in range(MAX_DRAIN):
            try:
                data = self._sock.recv(1024)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP errors of an earlier datagram
                continue
            rtt = self._clock() - self._probe_at
            if data.strip().isdigit() and rtt <= PROBE_TIMEOUT_S:  # the probe's answer, not the drone's to rc
                self._probe_at = -float("inf")
                self._rtts = [*self._rtts[-(RTT_SAMPLES - 1) :], rtt]
                self.stats.rtt_samples += 1
                continue
            self.stats.replies += 1
            self.stats.last_reply = data[:64].decode("ascii", "replace")

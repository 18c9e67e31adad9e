"""What every Motive stand-in shares: the command socket, its clients, the answers to commands, the frame schedule.

It answers NAT_CONNECT and NAT_DISCOVERY with NAT_SERVERINFO (only a connect makes a unicast client), echo
requests, requests for the last frame. A subclass says what is served — `server_info`, the NAT_MODELDEF packet,
the answer to a NAT_REQUEST command —
and when and what the next frame is (`_due`, `_emit`). Unicast frames go from the command socket to every client
that connected; a client stays while it sends anything (keep-alives) and is dropped after `client_timeout_s` of
silence or on NAT_DISCONNECT. Multicast frames go to (multicast_group, data_port) through the interface of `host`.
No packet, however malformed, raises out of the server: malformed ones are counted by kind and skipped.
"""

from __future__ import annotations

import logging
import select
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable

from mocap import natnet
from mocap.errors import MocapInputError

log = logging.getLogger(__name__)


class NatNetServer:
    """The command side of a NatNet server on a background thread (start/stop, or a context manager)."""

    def __init__(
        self,
        *,
        host: str,
        command_port: int,
        data_port: int,
        multicast_group: str | None,
        clock: Callable[[], float],
        client_timeout_s: float,
    ) -> None:
        natnet.parse_ipv4(host, "host")
        if multicast_group is not None:
            natnet.parse_ipv4(multicast_group, "multicast_group", multicast=True)
        if not (0 < data_port < 65536 or (data_port == 0 and multicast_group is None)):
            raise MocapInputError(f"data_port must be 1..65535 (0 allowed for unicast), got {data_port}")
        self._clock = clock
        self._client_timeout_s = client_timeout_s
        self._group = multicast_group
        self._data_port = data_port
        self._clients: dict[tuple[str, int], float] = {}  # address -> last heard, on `clock`
        self._clients_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_frame = b""
        self.first_connect: float | None = None  # when the first NAT_CONNECT came, on `clock`
        self.frames_sent = 0
        self.malformed: Counter[str] = Counter()
        self.error: BaseException | None = None
        self._command = _bound_socket(host, command_port, "host, command_port")
        self._data: socket.socket | None = None
        try:
            if multicast_group is not None:
                self._data = _bound_socket(host, 0, "host")
                self._data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(host))
                self._data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
                self._data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        except BaseException:
            self._close_sockets()
            raise

    # ------------------------------------------------------------ what a subclass serves

    def _server_info_packet(self) -> bytes:
        raise NotImplementedError

    def _modeldef_packet(self) -> bytes:
        raise NotImplementedError

    def _answer(self, payload: bytes, command: str) -> bytes:
        """The reply to a NAT_REQUEST (`payload` as received, `command` its text up to the first NUL)."""
        raise NotImplementedError

    def _due(self, now: float) -> float | None:
        """When the next frame is due on `clock`, None when there is none (yet)."""
        raise NotImplementedError

    def _emit(self, now: float) -> None:
        """Send the frame that is due (see `_send_frame`)."""
        raise NotImplementedError

    def _prepare(self) -> None:
        """Checks before the thread starts (a subclass may raise MocapInputError)."""

    # ------------------------------------------------------------ public

    @property
    def host(self) -> str:
        return str(self._command.getsockname()[0])

    @property
    def command_port(self) -> int:
        """The bound command port (the real one when 0 was asked for)."""
        return int(self._command.getsockname()[1])

    @property
    def data_port(self) -> int:
        """The port multicast frames go to (advertised in NAT_SERVERINFO)."""
        return self._data_port

    @property
    def clients(self) -> tuple[tuple[str, int], ...]:
        """Addresses of the unicast clients being streamed to."""
        with self._clients_lock:
            return tuple(self._clients)

    def start(self) -> None:
        """Serve on a background thread until stop()."""
        if self._thread is not None:
            return
        self._prepare()
        self._thread = threading.Thread(target=self._run, name="natnet-server", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop serving, join the thread and close the sockets (the server cannot be restarted)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._close_sockets()

    def __enter__(self) -> NatNetServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------ serving

    def _close_sockets(self) -> None:
        for sock in (self._command, self._data):
            if sock is not None:
                sock.close()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                now = self._clock()
                due = self._due(now)
                if due is not None and now >= due:
                    self._emit(now)
                    self._expire_clients(now)
                    continue
                wait = 0.05 if due is None else min(due - now, 0.05)
                readable, _, _ = select.select([self._command], [], [], wait)
                if readable:
                    self._drain()
        except Exception as exc:  # a broken source: stop streaming, keep the reason for the owner
            log.exception("NatNet server stopped")
            self.error = exc

    def _drain(self) -> None:
        for _ in range(64):  # bounded: back to the frame schedule after this many
            try:
                packet, addr = self._command.recvfrom(65536, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. an ICMP port-unreachable from a client that went away
                continue
            self._handle(packet, addr, self._clock())

    def _reply(self, packet: bytes, addr: tuple[str, int]) -> None:
        try:
            self._command.sendto(packet, addr)
        except OSError as exc:
            log.debug("reply to %s failed: %s", addr, exc)

    def _handle(self, packet: bytes, addr: tuple[str, int], now: float) -> None:
        try:
            message_id, payload = natnet.decode_header(packet)
            content = None
            if message_id == natnet.NAT_ECHOREQUEST:
                content = natnet.decode_echo_request(payload)
        except natnet.NatNetDecodeError as exc:
            self.malformed[exc.kind] += 1
            log.debug("malformed packet from %s: %s", addr, exc)
            return
        with self._clients_lock:
            if addr in self._clients or (message_id == natnet.NAT_CONNECT and self._group is None):
                self._clients[addr] = now
            if message_id == natnet.NAT_DISCONNECT:
                self._clients.pop(addr, None)
        if message_id == natnet.NAT_CONNECT:
            if self.first_connect is None:
                self.first_connect = now
            self._reply(self._server_info_packet(), addr)
        elif message_id == natnet.NAT_DISCOVERY:  # NatNetLib looks for servers first; Motive answers as to a connect
            self._reply(self._server_info_packet(), addr)
        elif message_id == natnet.NAT_REQUEST_MODELDEF:
            self._reply(self._modeldef_packet(), addr)
        elif message_id == natnet.NAT_ECHOREQUEST:
            self._reply(natnet.encode_echo_response(content, time.monotonic_ns()), addr)  # type: ignore[arg-type]
        elif message_id == natnet.NAT_REQUEST_FRAMEOFDATA:
            if self._last_frame:
                self._reply(self._last_frame, addr)
        elif message_id == natnet.NAT_REQUEST:
            self._reply(self._answer(payload, natnet.decode_request(payload)), addr)

    def _expire_clients(self, now: float) -> None:
        with self._clients_lock:
            silent = [addr for addr, seen in self._clients.items() if now - seen > self._client_timeout_s]
            for addr in silent:
                del self._clients[addr]
        for addr in silent:
            log.info("dropped client %s, silent for %.1f s", addr, self._client_timeout_s)

    def _targets(self) -> tuple[list[tuple[str, int]], socket.socket]:
        if self._group is not None:
            return [(self._group, self._data_port)], self._data  # type: ignore[return-value]
        return list(self.clients), self._command

    def _send_frame(self, packet: bytes, targets: list[tuple[str, int]], sock: socket.socket) -> None:
        self._last_frame = bytes(packet)
        for addr in targets:
            try:
                sock.sendto(packet, addr)
            except OSError as exc:
                log.debug("frame to %s failed: %s", addr, exc)
        self.frames_sent += bool(targets)


def _bound_socket(host: str, port: int, option: str) -> socket.socket:
    """A UDP socket bound to (host, port), or MocapInputError naming the options."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((host, port))
    except (OSError, OverflowError) as exc:
        sock.close()
        raise MocapInputError(f"cannot bind UDP {host}:{port} ({option}): {exc}") from None
    return sock

"""A NatNet client: handshake, model definitions, and frames of data in the world frame on a receive thread.

Unicast (multicast_group None): frames arrive on the command socket that sent NAT_CONNECT, and the client sends
NAT_KEEPALIVE every `keepalive_s` so the server keeps streaming. Multicast: a data socket bound to
(multicast_group, data_port) joins the group on the interface of `local_ip`. One receive thread, started by
connect() and joined by close(), reads both sockets; requests wait for their replies from it, and start()
attaches the frame callback. A frame whose params say "tracked models changed" makes the client ask for the
model definitions again (without blocking its thread; `models()` says a re-read is pending until they come), and
it re-reads them every MODELS_REFRESH_S anyway. Malformed packets are counted by kind and skipped, frames carrying
bytes beyond their end-of-data tag (a newer server's extension) are read and counted. A server of an unknown minor
version is read with the nearest known layout (one warning names it); an unknown major is refused. `on_packet`
(optional) hears of every datagram sent and received, raw, for recording (mocap.capture).
"""

from __future__ import annotations

import logging
import math
import select
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import cast

from mocap import natnet
from mocap.axes import check_up_axis, frame_to_world
from mocap.errors import MocapInputError

log = logging.getLogger(__name__)

Callback = Callable[[natnet.FrameOfData, int], None]
# on_packet(sent, datagram, (source ip, port), (destination ip, port), wall-clock ns): sent is True for what the
# client sent, False for what it received.
PacketHook = Callable[[bool, bytes, tuple[str, int], tuple[str, int], int], None]
_RESEND_S = 0.5  # a request is sent again after this long without a reply
MODELS_CHANGED = 0x02  # frame params bit: the tracked models changed (re-read the model definitions)
MODELS_RETRY_S = 0.2  # a re-read of the model definitions is asked again after this long without the reply
MODELS_REFRESH_S = 2.0  # the model definitions are re-read this often anyway (a frame with the bit may be lost)
RECV_BUFFER_BYTES = 0x100000  # SO_RCVBUF of the NatNet sockets: ≈ 3 s of 120 Hz frames if the reader is starved


@dataclass(frozen=True)
class ClientStats:
    """Counters since the client was made: datagrams, decoded frames, malformed packets by kind, frame-number
    gaps and the frames they missed, packets ignored (replies nobody waits for, frames before connect())."""

    packets: int = 0
    frames: int = 0
    malformed: dict[str, int] = field(default_factory=dict)
    gaps: int = 0
    missed_frames: int = 0
    ignored: int = 0
    callback_errors: int = 0
    extended_frames: int = 0  # frames with bytes beyond the end-of-data tag, read all the same
    models_changed: int = 0  # frames whose params said the tracked models changed
    model_reads: int = 0  # model definitions read (at connect, announced changes, the periodic re-read)


@dataclass
class _Pending:
    """A request waiting for the reply with message id `reply_id`."""

    reply_id: int
    done: threading.Event = field(default_factory=threading.Event)
    value: object = None
    recv_ns: int = 0


class NatNetClient:
    """Receives rigid bodies from Motive (or the fake server) and hands them on in the Z-up world frame."""

    def __init__(
        self,
        server_ip: str = "127.0.0.1",
        *,
        local_ip: str = "127.0.0.1",
        command_port: int = natnet.DEFAULT_COMMAND_PORT,
        data_port: int = natnet.DEFAULT_DATA_PORT,
        multicast_group: str | None = None,
        up_axis: str = "y",
        keepalive_s: float = 1.0,
        on_packet: PacketHook | None = None,
    ) -> None:
        natnet.parse_ipv4(server_ip, "server_ip")
        natnet.parse_ipv4(local_ip, "local_ip")
        if multicast_group is not None:
            natnet.parse_ipv4(multicast_group, "multicast_group", multicast=True)
        if not (keepalive_s > 0 and math.isfinite(keepalive_s)):
            raise MocapInputError(f"keepalive_s must be positive and finite, got {keepalive_s}")
        self._server = (server_ip, command_port)
        self._multicast = multicast_group is not None
        self._up_axis = check_up_axis(up_axis)
        self._keepalive_s = keepalive_s
        self._on_packet = on_packet
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pending: dict[int, _Pending] = {}
        self._callback: Callback | None = None
        self._latest: tuple[natnet.FrameOfData, int] | None = None
        self._last_number: int | None = None
        self._counts: Counter[str] = Counter()
        self._malformed: Counter[str] = Counter()
        self._foreign_hosts: set[str] = set()
        self._callback_failed = False
        self._info: natnet.ServerInfo | None = None
        self._version: natnet.Version | None = None
        self._models: dict[int, str] = {}  # rigid body id -> name, the latest model definitions
        self._models_pending = False  # a frame said the models changed; their definitions are not in yet
        self._models_bit = False  # the latest frame's "tracked models changed" bit
        self._models_asked = -math.inf  # monotonic [s] of the last NAT_REQUEST_MODELDEF sent without waiting
        self._command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._data: socket.socket | None = None
        try:
            self._command.bind((local_ip, 0))
            if multicast_group is not None:
                self._data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._data.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self._data.bind((multicast_group, data_port))
                membership = socket.inet_aton(multicast_group) + socket.inet_aton(local_ip)
                self._data.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
            for sock in filter(None, (self._command, self._data)):  # as NaturalPoint's PacketClient does
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER_BYTES)
        except OSError as exc:
            self._close_sockets()
            raise MocapInputError(f"local_ip {local_ip}: cannot open the NatNet sockets: {exc}") from None

    # ------------------------------------------------------------ public

    @property
    def local_address(self) -> tuple[str, int]:
        """(ip, port) of the command socket, where unicast frames arrive."""
        host, port = self._command.getsockname()
        return str(host), int(port)

    @property
    def server_info(self) -> natnet.ServerInfo | None:
        return self._info

    def connect(self, timeout: float = 2.0) -> natnet.ServerInfo:
        """NAT_CONNECT -> NAT_SERVERINFO (starting the receive thread); TimeoutError if the server stays silent."""
        self._ensure_thread()
        reply, _ = self._request(natnet.encode_connect(natnet.SUPPORTED_VERSIONS[-1]), natnet.NAT_SERVERINFO, timeout)
        info = cast(natnet.ServerInfo, reply)
        layout = self._layout(info)  # MocapInputError for an unknown major
        if layout != info.version:
            log.warning(
                "%s streams NatNet %d.%d, which this client does not know; reading it as NatNet %d.%d",
                info.name,
                *info.version,
                *layout,
            )
        if info.is_multicast != self._multicast:
            modes = ("unicast", "multicast")
            log.warning(
                "%s streams %s; this client listens %s", info.name, modes[info.is_multicast], modes[self._multicast]
            )
        with self._lock:
            self._info, self._version = info, layout
        return info

    @staticmethod
    def _layout(info: natnet.ServerInfo) -> natnet.Version:
        try:
            return natnet.layout_version(info.version)
        except natnet.NatNetDecodeError as exc:
            raise MocapInputError(f"{info.name}: {exc}") from None

    def request(self, command: str, timeout: float = 1.0) -> bytes | None:
        """NAT_REQUEST `command` -> the NAT_RESPONSE payload (4 bytes: an int32 or float32, else a string), None
        when the server answers NAT_UNRECOGNIZED_REQUEST; TimeoutError when it answers neither."""
        self._require_connected()
        reply, _ = self._request(
            natnet.encode_request(command), (natnet.NAT_RESPONSE, natnet.NAT_UNRECOGNIZED_REQUEST), timeout
        )
        return cast("bytes | None", reply)

    def model_definitions(self, timeout: float = 2.0) -> dict[int, str]:
        """NAT_REQUEST_MODELDEF -> {rigid body id: name}."""
        self._require_connected()
        reply, _ = self._request(natnet.encode_packet(natnet.NAT_REQUEST_MODELDEF), natnet.NAT_MODELDEF, timeout)
        return self._set_models(cast(tuple[natnet.RigidBodyDescription, ...], reply))

    def models(self) -> tuple[dict[int, str], bool]:
        """The latest model definitions read ({rigid body id: name}) and whether a re-read announced by the
        stream is still pending (then names may be stale)."""
        with self._lock:
            return dict(self._models), self._models_pending

    def _set_models(self, bodies: tuple[natnet.RigidBodyDescription, ...]) -> dict[int, str]:
        models = {b.id: b.name for b in bodies}
        with self._lock:
            self._models, self._models_pending = models, False
            self._models_asked = time.monotonic()  # the periodic re-read counts from the latest read
            self._counts["model_reads"] += 1
        return dict(models)

    def echo(self, timeout: float = 1.0) -> tuple[int, int, int]:
        """NAT_ECHOREQUEST round trip: (sent, server clock [ticks], received); sent and received are monotonic ns."""
        self._require_connected()
        sent = time.monotonic_ns()
        reply, recv_ns = self._request(natnet.encode_echo_request(sent), natnet.NAT_ECHORESPONSE, timeout)
        _, ticks = cast(tuple[int, int], reply)
        return sent, ticks, recv_ns

    def start(self, callback: Callback) -> None:
        """Call `callback(frame, recv_ns)` from the receive thread for every frame (world frame, monotonic ns)."""
        self._require_connected()
        self._callback = callback

    def latest(self) -> tuple[natnet.FrameOfData, int] | None:
        """The newest frame (world frame) and its receive time [monotonic ns], None before the first."""
        return self._latest

    @property
    def stats(self) -> ClientStats:
        with self._lock:
            return ClientStats(malformed=dict(self._malformed), **self._counts)

    def latency_s(self, frame: natnet.FrameOfData) -> float:
        """Server-side latency [s]: camera mid-exposure to transmit; NaN without a clock or stamps."""
        frequency = self._info.clock_frequency if self._info else 0
        if frequency <= 0 or not 0 < frame.camera_mid_exposure <= frame.transmit_timestamp:
            return math.nan
        return (frame.transmit_timestamp - frame.camera_mid_exposure) / frequency

    def close(self) -> None:
        """Tell a unicast server goodbye, stop and join the receive thread, close the sockets."""
        if self._thread is not None:
            if self._version is not None and not self._multicast:
                self._send(natnet.encode_packet(natnet.NAT_DISCONNECT))
            self._stop.set()
            self._thread.join(timeout=5.0)
            self._thread = None
        self._close_sockets()

    def __enter__(self) -> NatNetClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------ requests

    def _require_connected(self) -> None:
        if self._version is None:
            raise RuntimeError("NatNetClient: call connect() first")

    def _ensure_thread(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="natnet-client", daemon=True)
            self._thread.start()

    def _send(self, packet: bytes) -> None:
        try:
            self._command.sendto(packet, self._server)
        except OSError as exc:
            log.debug("send to %s:%d failed: %s", *self._server, exc)
            return
        if self._on_packet is not None:
            self._on_packet(True, packet, self.local_address, self._server, time.time_ns())

    def _request(self, packet: bytes, reply_id: int | tuple[int, ...], timeout: float) -> tuple[object, int]:
        """Send `packet` (again every _RESEND_S) until the reply (of one of the ids) arrives; (decoded reply,
        receive ns)."""
        ids = reply_id if isinstance(reply_id, tuple) else (reply_id,)
        reply_id = ids[0]
        pending = _Pending(reply_id)
        with self._lock:
            for i in ids:
                self._pending[i] = pending
        deadline = time.monotonic() + timeout
        try:
            while True:
                self._send(packet)
                left = deadline - time.monotonic()
                if pending.done.wait(max(0.0, min(_RESEND_S, left))):
                    return pending.value, pending.recv_ns
                if left <= _RESEND_S:
                    name = natnet.MESSAGE_NAMES[reply_id]
                    raise TimeoutError(f"no {name} from {self._server[0]}:{self._server[1]} within {timeout} s")
        finally:
            with self._lock:
                for i in ids:
                    self._pending.pop(i, None)

    # ------------------------------------------------------------ receive thread

    def _close_sockets(self) -> None:
        for sock in (self._command, self._data):
            if sock is not None:
                sock.close()

    def _run(self) -> None:
        sockets = [s for s in (self._command, self._data) if s is not None]
        next_keepalive = time.monotonic() + self._keepalive_s
        while not self._stop.is_set():
            readable, _, _ = select.select(sockets, [], [], 0.05)
            for sock in readable:
                try:
                    packet, source = sock.recvfrom(65536)
                except OSError:  # e.g. ICMP port-unreachable while the server is down
                    continue
                recv_ns = time.monotonic_ns()
                if source[0] != self._server[0]:  # NatNet has no authentication: at least only the server's host
                    self._foreign(source)
                    continue
                if self._on_packet is not None:
                    self._on_packet(False, packet, source, sock.getsockname(), time.time_ns())
                self._handle(packet, recv_ns)
            if not self._multicast and self._version is not None and time.monotonic() >= next_keepalive:
                self._send(natnet.encode_keepalive())
                next_keepalive = time.monotonic() + self._keepalive_s

    def _handle(self, packet: bytes, recv_ns: int) -> None:
        with self._lock:
            self._counts["packets"] += 1
        try:
            message_id, payload = natnet.decode_header(packet)
            if message_id == natnet.NAT_FRAMEOFDATA:
                if self._version is None:
                    self._count("ignored")
                else:
                    self._on_frame(natnet.decode_frame(payload, self._version), recv_ns)
                return
            with self._lock:
                pending = self._pending.get(message_id)
            if pending is None:
                if message_id == natnet.NAT_MODELDEF and self._version is not None:  # a re-read we asked for
                    descriptions = natnet.decode_payload(message_id, payload, self._version)
                    self._set_models(cast(tuple[natnet.RigidBodyDescription, ...], descriptions))
                else:
                    self._count("ignored")
                return
            if message_id in (natnet.NAT_RESPONSE, natnet.NAT_UNRECOGNIZED_REQUEST):
                pending.value = payload if message_id == natnet.NAT_RESPONSE else None
            else:
                pending.value = natnet.decode_payload(message_id, payload, self._version)
            pending.recv_ns = recv_ns
            pending.done.set()
        except natnet.NatNetDecodeError as exc:
            with self._lock:
                self._malformed[exc.kind] += 1
            log.debug("malformed packet: %s", exc)

    def _watch_models(self, frame: natnet.FrameOfData) -> None:
        """Ask for the model definitions again when the frame says they changed (and again every MODELS_RETRY_S
        until they come), and every MODELS_REFRESH_S anyway; never waits for the reply."""
        now = time.monotonic()
        changed = bool(frame.params & MODELS_CHANGED)
        with self._lock:
            if changed:
                self._counts["models_changed"] += 1
            # a change sets the bit on a run of frames: its first frame received starts the re-read
            self._models_pending |= changed and not self._models_bit
            self._models_bit = changed
            pending = self._models_pending
            due = now - self._models_asked >= (MODELS_RETRY_S if pending else MODELS_REFRESH_S)
            if due:
                self._models_asked = now
        if due:
            self._send(natnet.encode_packet(natnet.NAT_REQUEST_MODELDEF))

    def _foreign(self, source: tuple[str, int]) -> None:
        """A datagram from another host than the server: counted (malformed kind foreign_source), the first of each
        host logged (a forgery, or a `server` that is not the address Motive streams from)."""
        with self._lock:
            self._malformed["foreign_source"] += 1
            first = source[0] not in self._foreign_hosts
            self._foreign_hosts.add(source[0])
        if first:
            log.warning("NatNet: dropped a datagram from %s:%d, not the server %s", *source, self._server[0])

    def _count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._counts[name] += n

    def _on_frame(self, frame: natnet.FrameOfData, recv_ns: int) -> None:
        frame = frame_to_world(frame, self._up_axis)
        self._watch_models(frame)
        with self._lock:
            last = self._last_number
            if last is not None and frame.frame_number > last + 1:
                self._counts["gaps"] += 1
                self._counts["missed_frames"] += frame.frame_number - last - 1
            self._last_number = frame.frame_number
            self._counts["frames"] += 1
            self._counts["extended_frames"] += frame.extension_bytes > 0
            self._latest = (frame, recv_ns)
            callback = self._callback
        if callback is None:
            return
        try:
            callback(frame, recv_ns)
        except Exception:
            self._count("callback_errors")
            if not self._callback_failed:
                self._callback_failed = True
                log.exception("NatNetClient callback failed (further failures are only counted)")

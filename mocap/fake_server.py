"""A Motive stand-in: answers NatNet commands and streams the rigid bodies of a pose source as NAT_FRAMEOFDATA.

It answers NAT_CONNECT (every form, the bare header too) with NAT_SERVERINFO, NAT_REQUEST_MODELDEF with
NAT_MODELDEF, NAT_ECHOREQUEST with NAT_ECHORESPONSE and NAT_REQUEST_FRAMEOFDATA with the last frame; NAT_REQUEST
commands get NAT_UNRECOGNIZED_REQUEST (none is implemented) and what only servers send is ignored. Unicast
frames go from the command socket to every client that connected; a client stays while it sends anything
(keep-alives) and is dropped after `client_timeout_s` of silence or on NAT_DISCONNECT. Multicast frames go to
(multicast_group, data_port) through the interface of `host`.

Time t [s] counts from start() on `clock`, or from `t0` on it; the frame timestamp is t and the source is sampled
at t. Camera and transmit stamps are time.monotonic_ns() with clock frequency 1e9, so latency is measurable on one
host. Each tracked body also carries a marker set and labeled markers at MARKER_OFFSETS, as Motive streams them.
`on_frame(frame number, transmit ns)` (optional) hears of every frame sent, with the transmit stamp it carries: the
moment it went to the socket, after its encoding (natnet.stamp_transmit).
"""

from __future__ import annotations

import logging
import math
import select
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from mocap import natnet
from mocap.axes import check_up_axis, world_from_stream, world_to_stream
from mocap.errors import MocapInputError

log = logging.getLogger(__name__)

CLOCK_FREQUENCY = 1_000_000_000  # stamps are time.monotonic_ns()
MOTIVE_VERSIONS = {(3, 0): (2, 0, 0, 0), (3, 1): (2, 1, 0, 0), (4, 0): (3, 0, 0, 0), (4, 1): (3, 1, 0, 0)}
# Marker positions in the body frame [m]: an asymmetric pattern of four, as a rigid body needs.
MARKER_OFFSETS = np.array([[0.06, 0.0, 0.02], [-0.04, 0.05, 0.02], [-0.04, -0.05, 0.02], [0.0, 0.03, 0.04]])
MARKER_SIZE = 0.014  # [m]
_RESYNC_S = 0.25  # behind schedule by more than this (a stalled process): skip the lost frame numbers


class PoseSource(Protocol):
    """Where the fake server's rigid bodies come from."""

    def bodies(self) -> Sequence[tuple[int, str]]:
        """(Motive streaming id, name) of every body, fixed for the server's life."""
        ...

    def sample(
        self, t: float
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
        """At t [s]: ids (n,), positions (n, 3) [m, Z-up world], quaternions (n, 4) xyzw, tracked (n,)."""
        ...


@dataclass(frozen=True)
class Faults:
    """Injected faults: Gaussian position noise [m] per axis, the probability a frame is dropped, bodies losing
    tracking over [t0, t1) [s], a stream pause over [t0, t1) [s] (frame numbers run on), the RNG seed."""

    noise_std: float = 0.0
    drop_rate: float = 0.0
    lose_tracking: Mapping[int, tuple[float, float]] = field(default_factory=dict)
    pause: tuple[float, float] | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if not (self.noise_std >= 0 and math.isfinite(self.noise_std)):
            raise MocapInputError(f"Faults.noise_std must be a finite number >= 0, got {self.noise_std}")
        if not 0 <= self.drop_rate < 1:
            raise MocapInputError(f"Faults.drop_rate must be in [0, 1), got {self.drop_rate}")
        windows = [(f"lose_tracking[{k}]", w) for k, w in self.lose_tracking.items()]
        for name, (t0, t1) in windows + ([("pause", self.pause)] if self.pause else []):
            if not t0 < t1:
                raise MocapInputError(f"Faults.{name} must be a window (t0, t1) with t0 < t1, got ({t0}, {t1})")


def _inside(window: tuple[float, float] | None, t: float) -> bool:
    return window is not None and window[0] <= t < window[1]


class FakeNatNetServer:
    """Serves `source` as Motive would (see the module docstring); ports 0 pick free ones, read them back."""

    def __init__(
        self,
        source: PoseSource,
        *,
        host: str = "127.0.0.1",
        command_port: int = natnet.DEFAULT_COMMAND_PORT,
        data_port: int = natnet.DEFAULT_DATA_PORT,
        rate_hz: float = 120.0,
        version: natnet.Version = (4, 1),
        multicast_group: str | None = None,
        up_axis: str = "y",
        faults: Faults = Faults(),
        clock: Callable[[], float] = time.monotonic,
        t0: float | None = None,
        client_timeout_s: float = 5.0,
        on_frame: Callable[[int, int], None] | None = None,
    ) -> None:
        version = tuple(version)  # type: ignore[assignment]
        if version not in natnet.SUPPORTED_VERSIONS:
            supported = ", ".join(f"{a}.{b}" for a, b in natnet.SUPPORTED_VERSIONS)
            raise MocapInputError(f"version must be one of {supported}; got {version}")
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise MocapInputError(f"rate_hz must be positive and finite, got {rate_hz}")
        natnet.parse_ipv4(host, "host")
        if multicast_group is not None:
            natnet.parse_ipv4(multicast_group, "multicast_group", multicast=True)
        if not (0 < data_port < 65536 or (data_port == 0 and multicast_group is None)):
            raise MocapInputError(f"data_port must be 1..65535 (0 allowed for unicast), got {data_port}")
        self._source = source
        self._bodies = tuple((int(i), str(name)) for i, name in source.bodies())
        self._names = dict(self._bodies)
        if len(self._names) != len(self._bodies):
            raise MocapInputError(f"PoseSource.bodies: ids must be unique, got {[i for i, _ in self._bodies]}")
        self.version: natnet.Version = version
        self.rate_hz = float(rate_hz)
        self.up_axis = check_up_axis(up_axis)
        self.faults = faults
        self._clock, self._t0 = clock, t0
        self._client_timeout_s = client_timeout_s
        self._on_frame = on_frame
        self._group = multicast_group
        self._data_port = data_port
        self._rng = np.random.default_rng(faults.seed)
        self._clients: dict[tuple[str, int], float] = {}  # address -> last heard, on `clock`
        self._clients_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_frame = b""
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
            descriptions = [
                natnet.RigidBodyDescription(i, name, markers=tuple(map(tuple, MARKER_OFFSETS.tolist())))
                for i, name in self._bodies
            ]
            self._modeldef = natnet.encode_modeldef(descriptions, version)
            self._server_info = natnet.encode_server_info(self.server_info)
        except BaseException:
            self._close_sockets()
            raise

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
    def server_info(self) -> natnet.ServerInfo:
        return natnet.ServerInfo(
            name="tello-fleet fake-mocap",
            app_version=MOTIVE_VERSIONS[self.version],  # type: ignore[arg-type]
            natnet_version=(*self.version, 0, 0),  # type: ignore[arg-type]
            clock_frequency=CLOCK_FREQUENCY,
            data_port=self._data_port,
            is_multicast=self._group is not None,
            multicast_group=self._group or "0.0.0.0",
        )

    @property
    def clients(self) -> tuple[tuple[str, int], ...]:
        """Addresses of the unicast clients being streamed to."""
        with self._clients_lock:
            return tuple(self._clients)

    def start(self) -> None:
        """Check the source once, then serve on a background thread until stop()."""
        if self._thread is not None:
            return
        _check_sample(self._source.sample(0.0))
        self._thread = threading.Thread(target=self._run, name="fake-natnet", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop serving, join the thread and close the sockets (the server cannot be restarted)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._close_sockets()

    def __enter__(self) -> FakeNatNetServer:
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
        period = 1.0 / self.rate_hz
        t0 = self._clock() if self._t0 is None else self._t0
        k = max(0, math.floor((self._clock() - t0) / period))  # the frame due now (0 when t0 is start())
        try:
            while not self._stop.is_set():
                now = self._clock()
                due = t0 + k * period
                if now >= due:
                    if now - due > _RESYNC_S:
                        k = int((now - t0) / period)
                    self._emit(k, k * period)
                    self._expire_clients(now)
                    k += 1
                    continue
                readable, _, _ = select.select([self._command], [], [], min(due - now, 0.05))
                if readable:
                    self._drain()
        except Exception as exc:  # a broken source: stop streaming, keep the reason for the owner
            log.exception("fake NatNet server stopped")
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
            message_id, content = natnet.decode_packet(packet, self.version)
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
            self._reply(self._server_info, addr)
        elif message_id == natnet.NAT_REQUEST_MODELDEF:
            self._reply(self._modeldef, addr)
        elif message_id == natnet.NAT_ECHOREQUEST:
            self._reply(natnet.encode_echo_response(content, time.monotonic_ns()), addr)  # type: ignore[arg-type]
        elif message_id == natnet.NAT_REQUEST_FRAMEOFDATA:
            if self._last_frame:
                self._reply(self._last_frame, addr)
        elif message_id == natnet.NAT_REQUEST:  # no commands are implemented
            self._reply(natnet.encode_packet(natnet.NAT_UNRECOGNIZED_REQUEST), addr)

    def _expire_clients(self, now: float) -> None:
        with self._clients_lock:
            silent = [addr for addr, seen in self._clients.items() if now - seen > self._client_timeout_s]
            for addr in silent:
                del self._clients[addr]
        for addr in silent:
            log.info("dropped client %s, silent for %.1f s", addr, self._client_timeout_s)

    def _emit(self, frame_number: int, t: float) -> None:
        f = self.faults
        mid_exposure = time.monotonic_ns()
        ids, p, q, tracked = _check_sample(self._source.sample(t))
        if f.noise_std > 0:
            p = p + self._rng.normal(0.0, f.noise_std, p.shape)
        lost = np.array([_inside(f.lose_tracking.get(i), t) for i in ids.tolist()], dtype=bool)
        tracked = tracked & ~lost
        dropped = f.drop_rate > 0 and self._rng.random() < f.drop_rate
        if dropped or _inside(f.pause, t):
            return
        packet = self._packet(frame_number, t, ids, p, q, tracked, mid_exposure)
        if self._group is not None:
            targets: list[tuple[str, int]] = [(self._group, self._data_port)]
            sock = self._data
        else:
            targets, sock = list(self.clients), self._command
        transmit = time.monotonic_ns()  # stamped as the frame goes out, after its encoding
        natnet.stamp_transmit(packet, self.version, transmit)
        self._last_frame = bytes(packet)
        for addr in targets:
            try:
                sock.sendto(packet, addr)  # type: ignore[union-attr]
            except OSError as exc:
                log.debug("frame to %s failed: %s", addr, exc)
        self.frames_sent += bool(targets)
        if targets and self._on_frame is not None:
            self._on_frame(frame_number, transmit)

    def _packet(
        self,
        frame_number: int,
        t: float,
        ids: npt.NDArray[np.int64],
        p: npt.NDArray[np.float64],
        q: npt.NDArray[np.float64],
        tracked: npt.NDArray[np.bool_],
        mid_exposure: int,
    ) -> bytearray:
        """Encode one frame: poses in the streaming frame, untracked bodies at zero without markers (its transmit
        stamp is written when it is sent)."""
        markers = p[:, None, :] + np.einsum("nij,mj->nmi", _rotations(q), MARKER_OFFSETS)
        p, q = world_to_stream(p, q, self.up_axis)
        markers = markers @ world_from_stream(self.up_axis)  # rows: stream = world @ R
        p[~tracked], q[~tracked] = 0.0, (0.0, 0.0, 0.0, 1.0)
        error = self.faults.noise_std
        bodies, marker_sets, labeled = [], [], []
        for i, pi, qi, mi, ok in zip(ids.tolist(), p.tolist(), q.tolist(), markers.tolist(), tracked.tolist()):
            bodies.append(natnet.RigidBody(i, tuple(pi), tuple(qi), error, ok))  # type: ignore[arg-type]
            points = tuple(map(tuple, mi)) if ok else ()
            marker_sets.append((self._names.get(i, str(i)), points))
            labeled += [(((i & 0x7FFF) << 16) | (k + 1), m, MARKER_SIZE, 0x04, error) for k, m in enumerate(points)]
        marker_sets.append(("all", tuple(m for _, points in marker_sets for m in points)))
        extras = natnet.FrameExtras(tuple(marker_sets), labeled_markers=tuple(labeled))  # type: ignore[arg-type]
        frame = natnet.FrameOfData(frame_number, tuple(bodies), t, mid_exposure, time.monotonic_ns())
        return bytearray(natnet.encode_frame(frame, self.version, extras))


def _rotations(q: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(n, 3, 3) rotation matrices of quaternions (n, 4) xyzw."""
    return Rotation.from_quat(q).as_matrix() if len(q) else np.zeros((0, 3, 3))


def _check_sample(sample: tuple[object, object, object, object]) -> tuple[
    npt.NDArray[np.int64], npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.bool_]
]:
    """The source's arrays, shapes and finiteness checked."""
    ids, p, q, tracked = (np.asarray(a) for a in sample)
    n = len(ids)
    if ids.shape != (n,) or p.shape != (n, 3) or q.shape != (n, 4) or tracked.shape != (n,):
        raise MocapInputError(
            "PoseSource.sample must give ids (n,), positions (n, 3), quaternions (n, 4), tracked (n,); "
            f"got {ids.shape}, {p.shape}, {q.shape}, {tracked.shape}"
        )
    if not (np.isfinite(p).all() and np.isfinite(q).all()):
        raise MocapInputError("PoseSource.sample gave non-finite positions or quaternions")
    return ids.astype(np.int64), p.astype(float), q.astype(float), tracked.astype(bool)


def _bound_socket(host: str, port: int, option: str) -> socket.socket:
    """A UDP socket bound to (host, port), or MocapInputError naming the options."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((host, port))
    except (OSError, OverflowError) as exc:
        sock.close()
        raise MocapInputError(f"cannot bind UDP {host}:{port} ({option}): {exc}") from None
    return sock

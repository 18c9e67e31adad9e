"""A Motive stand-in: answers NatNet commands and streams the rigid bodies of a pose source as NAT_FRAMEOFDATA.

It answers NAT_CONNECT (every form, the bare header too) with NAT_SERVERINFO, NAT_REQUEST_MODELDEF with
NAT_MODELDEF, NAT_ECHOREQUEST with NAT_ECHORESPONSE and NAT_REQUEST_FRAMEOFDATA with the last frame; of the
NAT_REQUEST commands it answers those NaturalPoint's sample clients send at connect as Motive does (FrameRate,
AnalogSamplesPerMocapFrame) and any other with NAT_UNRECOGNIZED_REQUEST; what only servers send is ignored and
no packet, however malformed, raises out of it (malformed ones are counted by kind). Unicast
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
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from mocap import natnet
from mocap.axes import check_up_axis, world_from_stream, world_to_stream
from mocap.errors import MocapInputError
from mocap.server import NatNetServer

log = logging.getLogger(__name__)

CLOCK_FREQUENCY = 1_000_000_000  # stamps are time.monotonic_ns()
MOTIVE_VERSIONS = {
    (3, 0): (2, 0, 0, 0),
    (3, 1): (2, 1, 0, 0),
    (4, 0): (3, 0, 0, 0),
    (4, 1): (3, 1, 0, 0),
    (4, 2): (3, 2, 0, 0),
}
# Marker positions in the body frame [m]: an asymmetric pattern of four, as a rigid body needs.
MARKER_OFFSETS = np.array([[0.06, 0.0, 0.02], [-0.04, 0.05, 0.02], [-0.04, -0.05, 0.02], [0.0, 0.03, 0.04]])
MARKER_SIZE = 0.014  # [m]
_RESYNC_S = 0.25  # behind schedule by more than this (a stalled process): skip the lost frame numbers
MODELS_CHANGED = 0x02  # frame params bit 1: the tracked models changed
MODELS_CHANGED_S = 0.1  # how long after a model change the frames carry that bit [s]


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
class ModelChange:
    """What a Motive user does to the rigid bodies while streaming, at t [s]: `ids` renumbers bodies (source id
    -> the streaming id from now on: two ids exchanged are a swap, a new one a re-created body) and `names`
    renames them (source id -> name). Later changes apply on top of earlier ones."""

    t: float
    ids: Mapping[int, int] = field(default_factory=dict)
    names: Mapping[int, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Faults:
    """Injected faults: Gaussian position noise [m] per axis, the probability a frame is dropped, bodies losing
    tracking over [t0, t1) [s], a stream pause over [t0, t1) [s] (frame numbers run on), the RNG seed, and
    changes of the rigid bodies (`ModelChange`, as Motive streams them: the frames of the next
    MODELS_CHANGED_S carry the "tracked models changed" bit and NAT_MODELDEF answers the new definitions)."""

    noise_std: float = 0.0
    drop_rate: float = 0.0
    lose_tracking: Mapping[int, tuple[float, float]] = field(default_factory=dict)
    pause: tuple[float, float] | None = None
    seed: int = 0
    model_changes: tuple[ModelChange, ...] = ()

    def __post_init__(self) -> None:
        if not (self.noise_std >= 0 and math.isfinite(self.noise_std)):
            raise MocapInputError(f"Faults.noise_std must be a finite number >= 0, got {self.noise_std}")
        if not 0 <= self.drop_rate < 1:
            raise MocapInputError(f"Faults.drop_rate must be in [0, 1), got {self.drop_rate}")
        windows = [(f"lose_tracking[{k}]", w) for k, w in self.lose_tracking.items()]
        for name, (t0, t1) in windows + ([("pause", self.pause)] if self.pause else []):
            if not t0 < t1:
                raise MocapInputError(f"Faults.{name} must be a window (t0, t1) with t0 < t1, got ({t0}, {t1})")
        for k, change in enumerate(self.model_changes):
            if not (change.t >= 0 and math.isfinite(change.t)):
                raise MocapInputError(f"Faults.model_changes[{k}].t must be a time ≥ 0 s, got {change.t}")


def _inside(window: tuple[float, float] | None, t: float) -> bool:
    return window is not None and window[0] <= t < window[1]


class FakeNatNetServer(NatNetServer):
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
        self._source = source
        self._bodies = tuple((int(i), str(name)) for i, name in source.bodies())
        self._names = dict(self._bodies)
        if len(self._names) != len(self._bodies):
            raise MocapInputError(f"PoseSource.bodies: ids must be unique, got {[i for i, _ in self._bodies]}")
        self.version: natnet.Version = version
        self.rate_hz = float(rate_hz)
        self.up_axis = check_up_axis(up_axis)
        self.faults = faults
        self._t0 = t0
        self._k: int | None = None  # the number of the next frame, set when the thread starts
        self._on_frame = on_frame
        self._rng = np.random.default_rng(faults.seed)
        self._stream_ids = {i: i for i, _ in self._bodies}  # source id -> streaming id, as changed by faults
        self._changes = sorted(faults.model_changes, key=lambda c: c.t)
        self._changed_at = -math.inf  # t [s] of the latest model change applied
        super().__init__(
            host=host,
            command_port=command_port,
            data_port=data_port,
            multicast_group=multicast_group,
            clock=clock,
            client_timeout_s=client_timeout_s,
        )
        try:
            self._modeldef = self._encode_modeldef()
            self._server_info = natnet.encode_server_info(self.server_info)
            self._unrecognized = natnet.encode_unrecognized(self.server_info)
            self._responses = {
                natnet.REQUEST_FRAME_RATE: natnet.encode_response(self.rate_hz),
                natnet.REQUEST_ANALOG_SAMPLES: natnet.encode_response(0),
            }
        except BaseException:
            self._close_sockets()
            raise

    @property
    def server_info(self) -> natnet.ServerInfo:
        return natnet.ServerInfo(
            name="tello-fleet fake-mocap",
            app_version=MOTIVE_VERSIONS[self.version],
            natnet_version=(*self.version, 0, 0),
            clock_frequency=CLOCK_FREQUENCY,
            data_port=self._data_port,
            is_multicast=self._group is not None,
            multicast_group=self._group or "0.0.0.0",
        )

    def __enter__(self) -> FakeNatNetServer:
        self.start()
        return self

    # ------------------------------------------------------------ what is served

    def _server_info_packet(self) -> bytes:
        return self._server_info

    def _modeldef_packet(self) -> bytes:
        return self._modeldef

    def _answer(self, payload: bytes, command: str) -> bytes:
        return self._responses.get(command, self._unrecognized)

    def _encode_modeldef(self) -> bytes:
        """NAT_MODELDEF of the bodies as they stand: their streaming ids and names."""
        markers = tuple(map(tuple, MARKER_OFFSETS.tolist()))
        descriptions = [
            natnet.RigidBodyDescription(self._stream_ids[i], self._names[i], markers=markers) for i, _ in self._bodies
        ]
        return natnet.encode_modeldef(descriptions, self.version)

    def _apply_model_changes(self, t: float) -> None:
        """Apply the model changes due by t (the definitions answered from now on are the new ones)."""
        while self._changes and self._changes[0].t <= t:
            change = self._changes.pop(0)
            self._stream_ids.update({int(k): int(v) for k, v in change.ids.items() if k in self._stream_ids})
            self._names.update({int(k): str(v) for k, v in change.names.items() if k in self._names})
            ids = list(self._stream_ids.values())
            if len(set(ids)) != len(ids):
                raise MocapInputError(f"model change at t = {change.t:g} s leaves two bodies with one id: {ids}")
            self._modeldef = self._encode_modeldef()
            self._changed_at = change.t
            log.info("models changed at t = %.3f s: ids %s, names %s", t, self._stream_ids, self._names)

    def _prepare(self) -> None:
        _check_sample(self._source.sample(0.0))

    def _due(self, now: float) -> float:
        period = 1.0 / self.rate_hz
        if self._k is None:
            if self._t0 is None:
                self._t0 = now
            self._k = max(0, math.floor((now - self._t0) / period))  # the frame due now (0 when t0 is start())
        due = self._t0 + self._k * period  # type: ignore[operator]
        if now - due > _RESYNC_S:  # behind schedule (a stalled process): skip the lost frame numbers
            self._k = int((now - self._t0) / period)  # type: ignore[operator]
            due = self._t0 + self._k * period  # type: ignore[operator]
        return due

    def _emit(self, now: float) -> None:
        k = self._k
        assert k is not None
        self._k = k + 1
        t = k / self.rate_hz
        f = self.faults
        mid_exposure = time.monotonic_ns()
        self._apply_model_changes(t)
        ids, p, q, tracked = _check_sample(self._source.sample(t))
        if f.noise_std > 0:
            p = p + self._rng.normal(0.0, f.noise_std, p.shape)
        lost = np.array([_inside(f.lose_tracking.get(i), t) for i in ids.tolist()], dtype=bool)
        tracked = tracked & ~lost
        dropped = f.drop_rate > 0 and self._rng.random() < f.drop_rate
        if dropped or _inside(f.pause, t):
            return
        params = MODELS_CHANGED if t - self._changed_at < MODELS_CHANGED_S else 0
        packet = self._packet(k, t, ids, p, q, tracked, mid_exposure, params)
        targets, sock = self._targets()
        transmit = time.monotonic_ns()  # stamped as the frame goes out, after its encoding
        natnet.stamp_transmit(packet, self.version, transmit)
        self._send_frame(bytes(packet), targets, sock)
        if targets and self._on_frame is not None:
            self._on_frame(k, transmit)

    def _packet(
        self,
        frame_number: int,
        t: float,
        ids: npt.NDArray[np.int64],
        p: npt.NDArray[np.float64],
        q: npt.NDArray[np.float64],
        tracked: npt.NDArray[np.bool_],
        mid_exposure: int,
        params: int = 0,
    ) -> bytearray:
        """Encode one frame: poses in the streaming frame, untracked bodies at zero without markers (its transmit
        stamp is written when it is sent)."""
        markers = p[:, None, :] + np.einsum("nij,mj->nmi", _rotations(q), MARKER_OFFSETS)
        p, q = world_to_stream(p, q, self.up_axis)
        markers = markers @ world_from_stream(self.up_axis)  # rows: stream = world @ R
        p[~tracked], q[~tracked] = 0.0, (0.0, 0.0, 0.0, 1.0)
        error = self.faults.noise_std
        bodies, marker_sets, labeled = [], [], []
        for source_id, pi, qi, mi, ok in zip(
            ids.tolist(), p.tolist(), q.tolist(), markers.tolist(), tracked.tolist(), strict=True
        ):
            i = self._stream_ids.get(source_id, source_id)
            bodies.append(natnet.RigidBody(i, tuple(pi), tuple(qi), error, ok))
            points = tuple(map(tuple, mi)) if ok else ()
            marker_sets.append((self._names.get(source_id, str(i)), points))
            labeled += [(((i & 0x7FFF) << 16) | (k + 1), m, MARKER_SIZE, 0x04, error) for k, m in enumerate(points)]
        marker_sets.append(("all", tuple(m for _, points in marker_sets for m in points)))
        extras = natnet.FrameExtras(tuple(marker_sets), labeled_markers=tuple(labeled))
        frame = natnet.FrameOfData(frame_number, tuple(bodies), t, mid_exposure, time.monotonic_ns(), params=params)
        return bytearray(natnet.encode_frame(frame, self.version, extras))


def _rotations(q: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(n, 3, 3) rotation matrices of quaternions (n, 4) xyzw."""
    return Rotation.from_quat(q).as_matrix() if len(q) else np.zeros((0, 3, 3))


def _check_sample(
    sample: tuple[object, object, object, object],
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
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

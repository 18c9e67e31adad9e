"""NatNet (OptiTrack Motive) as a `FrameSource`: mocap.client's frames, named by the latest model definitions.

Every rigid body Motive streams is in the frame (untracked ones with tracked False); ids are Motive's streaming
ids and names come from the model definitions the client read last. When the stream announces that the tracked
models changed, the client re-reads them and the frames in between carry `models_pending` (their names may be
stale). Latency is Motive's camera mid-exposure → transmit, on its clock.
"""

from __future__ import annotations

from mocap import natnet
from mocap.client import NatNetClient
from mocap.errors import MocapInputError
from mocap.frame_source import Body, Frame, FrameCallback, SourceSpec, SourceStats


class NatNetSource:
    """A `FrameSource` over a NatNetClient (unicast, or multicast to spec.multicast_group)."""

    kind = "natnet"

    def __init__(self, spec: SourceSpec) -> None:
        self._spec = spec
        self.client = NatNetClient(
            spec.server,
            local_ip=spec.interface,
            command_port=spec.command_port,
            data_port=spec.data_port,
            multicast_group=spec.multicast_group,
            up_axis=spec.up_axis,
        )

    def describe(self) -> str:
        return f"Motive at {self._spec.server}:{self._spec.command_port}"

    def connect(self, timeout: float = 2.0) -> None:
        try:
            self.client.connect(timeout)
            self.client.model_definitions(timeout)
        except (TimeoutError, OSError) as exc:
            raise MocapInputError(f"mocap: {self.describe()} did not answer: {exc or type(exc).__name__}") from None

    def bodies(self) -> dict[int, str]:
        return self.client.models()[0]

    def start(self, callback: FrameCallback) -> None:
        self.client.start(lambda raw, recv_ns: callback(self.frame(raw), recv_ns))

    def frame(self, raw: natnet.FrameOfData) -> Frame:
        """A decoded NatNet frame (world frame) as a neutral Frame, named by the latest model definitions."""
        names, pending = self.client.models()
        bodies = tuple(
            Body(b.id, names.get(b.id, ""), b.position, b.quaternion, b.tracking_valid) for b in raw.rigid_bodies
        )
        return Frame(raw.frame_number, bodies, raw.timestamp, self.client.latency_s(raw), pending)

    def latest(self) -> tuple[Frame, int] | None:
        raw = self.client.latest()
        return None if raw is None else (self.frame(raw[0]), raw[1])

    @property
    def stats(self) -> SourceStats:
        s = self.client.stats
        return SourceStats(s.frames, s.missed_frames, sum(s.malformed.values()))

    def close(self) -> None:
        self.client.close()

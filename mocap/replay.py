"""Replays a NatNet capture (mocap.capture) as a Motive stand-in: its frames, as recorded, at recorded timing.

Connects and model-definition requests are answered from the capture's own packets: its NAT_SERVERINFO (with the
connection fields — data port, multicast, group — rewritten to where this server streams), its NAT_MODELDEF,
and the replies it holds to NAT_REQUEST commands. What the capture lacks is made up as Motive would send it: a
NAT_SERVERINFO of `version` (an error without one), rigid-body descriptions of the bodies of its first frame
(named by id), FrameRate from the frames' median interval, AnalogSamplesPerMocapFrame 0, anything else
NAT_UNRECOGNIZED_REQUEST.

The timeline starts `lead_s` after the first NAT_CONNECT (before it nobody listens to a unicast server); a
multicast one that hears none starts `MULTICAST_WAIT_S` after start() all the same (its clients need not
connect). With `loop` it starts over one median interval after the last frame, frame numbers as recorded.
"""

from __future__ import annotations

import dataclasses
import statistics
import time
from collections.abc import Callable

from mocap import natnet
from mocap.capture import Capture
from mocap.errors import MocapInputError
from mocap.server import NatNetServer

MULTICAST_WAIT_S = 2.0


class ReplayNatNetServer(NatNetServer):
    """Streams `capture`'s frames (see the module docstring); ports 0 pick free ones, read them back."""

    def __init__(
        self,
        capture: Capture,
        *,
        host: str = "127.0.0.1",
        command_port: int = natnet.DEFAULT_COMMAND_PORT,
        data_port: int = natnet.DEFAULT_DATA_PORT,
        multicast_group: str | None = None,
        loop: bool = False,
        version: natnet.Version | None = None,
        lead_s: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
        client_timeout_s: float = 5.0,
    ) -> None:
        super().__init__(
            host=host,
            command_port=command_port,
            data_port=data_port,
            multicast_group=multicast_group,
            clock=clock,
            client_timeout_s=client_timeout_s,
        )
        try:
            self.capture = capture
            self.loop = loop
            self._lead_s = lead_s
            self.info = self._info(capture, version)
            self.layout = natnet.layout_version(self.info.natnet_version)
            self._server_info = natnet.encode_server_info(self.info)
            times = [f.t for f in capture.frames]
            self._offsets = [t - times[0] for t in times]
            gaps = [b - a for a, b in zip(times, times[1:], strict=False) if b > a]
            self.interval_s = statistics.median(gaps) if gaps else 1.0 / 120.0
            self._modeldef = self._captured(natnet.NAT_MODELDEF) or self._made_up_modeldef()
            self._responses = capture.responses()
            self._unrecognized = self._captured(natnet.NAT_UNRECOGNIZED_REQUEST) or natnet.encode_unrecognized(
                self.info
            )
            self._made_up = {
                natnet.REQUEST_FRAME_RATE: natnet.encode_response(1.0 / self.interval_s),
                natnet.REQUEST_ANALOG_SAMPLES: natnet.encode_response(0),
            }
        except BaseException:
            self._close_sockets()
            raise
        self._start: float | None = None
        self._started: float | None = None  # when the thread began, on `clock`
        self._next = 0  # index of the next frame
        self._round = 0  # loops done
        self.finished = False  # every frame sent (never, with loop)

    def _info(self, capture: Capture, version: natnet.Version | None) -> natnet.ServerInfo:
        packet = self._captured(natnet.NAT_SERVERINFO, capture)
        if packet is not None:
            info = natnet.decode_server_info(natnet.decode_header(packet)[1])
        elif version is not None:
            info = natnet.ServerInfo("tello-fleet replay", (0, 0, 0, 0), (*version, 0, 0), 0)
        else:
            raise MocapInputError(
                f"{capture.path}: no NAT_SERVERINFO in the capture to tell its NatNet version; "
                "give the version (fake-mocap --natnet-version)"
            )
        return dataclasses.replace(
            info,
            data_port=self._data_port,
            is_multicast=self._group is not None,
            multicast_group=self._group or "0.0.0.0",
        )

    def _captured(self, message_id: int, capture: Capture | None = None) -> bytes | None:
        """The first packet with this id the capture's server sent."""
        capture = capture or self.capture
        for d in capture.datagrams:
            if d.message_id == message_id and (capture.server is None or d.src == capture.server):
                return d.data
        return None

    def _made_up_modeldef(self) -> bytes:
        for d in self.capture.frames:
            try:
                frame = natnet.decode_frame(natnet.decode_header(d.data)[1], self.layout)
            except natnet.NatNetDecodeError:
                continue
            bodies = [natnet.RigidBodyDescription(b.id, str(b.id)) for b in frame.rigid_bodies]
            return natnet.encode_modeldef(bodies, self.layout)
        return natnet.encode_modeldef([], self.layout)

    @property
    def frames(self) -> int:
        """Frames in one pass of the capture."""
        return len(self._offsets)

    # ------------------------------------------------------------ what is served

    def _server_info_packet(self) -> bytes:
        return self._server_info

    def _modeldef_packet(self) -> bytes:
        return self._modeldef

    def _answer(self, payload: bytes, command: str) -> bytes:
        if payload in self._responses:
            return self._responses[payload]
        for asked, reply in self._responses.items():
            if natnet.decode_request(asked) == command:
                return reply
        return self._made_up.get(command, self._unrecognized)

    def _due(self, now: float) -> float | None:
        if self._start is None:
            self._started = now if self._started is None else self._started
            origin = self.first_connect
            if origin is None and self._group is not None and now >= self._started + MULTICAST_WAIT_S:
                origin = now
            if origin is None:
                return None
            self._start = origin + self._lead_s
        if self._next >= len(self._offsets):
            if not self.loop:
                self.finished = True
                return None
            self._next, self._round = 0, self._round + 1
        period = self._offsets[-1] + self.interval_s
        return self._start + self._round * period + self._offsets[self._next]

    def _emit(self, now: float) -> None:
        packet = self.capture.frames[self._next].data
        self._next += 1
        targets, sock = self._targets()
        self._send_frame(packet, targets, sock)

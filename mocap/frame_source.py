"""The mocap seam: a neutral frame of rigid bodies and the `FrameSource` protocol every mocap system implements.

A `Frame` is what the fleet reads from any motion-capture system: its rigid bodies (the source's id, the name
the system gives it, position [m] and orientation (x, y, z, w) in the Z-up world frame, tracked or not), the
source's timestamp [s] and latency [s] (NaN where the system does not measure it). `mocap.kinds` names the
implementations (NatNet, libmotioncapture) and opens one from a `SourceSpec`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Protocol

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class Body:
    """One rigid body of a frame: the source's id for it, its name ('' when the source has none yet), position
    [m] and quaternion (x, y, z, w, body → world) in the Z-up world frame, and whether it was tracked."""

    id: int
    name: str
    position: Vec3
    quaternion: Quat = (0.0, 0.0, 0.0, 1.0)
    tracked: bool = True


@dataclass(frozen=True, slots=True)
class Frame:
    """One frame of a mocap source.

    number         : the source's frame number (a count of frames where the system has none)
    bodies         : the rigid bodies; a source that lists only tracked ones leaves the others out
    timestamp      : [s] on the source's clock (for the velocity filter; differences matter, not the origin)
    latency_s      : capture → transmit as the source measures it [s]; NaN when unknown
    models_pending : the source announced that its rigid bodies changed and their new names are not read yet:
                     the names in this frame may be stale
    """

    number: int
    bodies: tuple[Body, ...]
    timestamp: float
    latency_s: float = math.nan
    models_pending: bool = False


@dataclass(frozen=True)
class SourceStats:
    """Counters of a source since it was made: frames handed on, frames it knows were missed (gaps in the
    frame numbers; 0 where the system numbers no frames) and malformed packets skipped."""

    frames: int = 0
    missed: int = 0
    malformed: int = 0


FrameCallback = Callable[[Frame, int], None]  # (frame, receipt time [ns, time.monotonic_ns()])


class FrameSource(Protocol):
    """A connected mocap system handing on frames from its own thread."""

    kind: str  # the name it has in mocap.kinds.KINDS

    def connect(self, timeout: float = 2.0) -> None:
        """Reach the system (MocapInputError naming it and its address when it does not answer in time)."""
        ...

    def bodies(self) -> dict[int, str]:
        """The rigid bodies the system knows now: id -> name."""
        ...

    def start(self, callback: FrameCallback) -> None:
        """Call `callback(frame, recv_ns)` from the source's thread for every frame from now on."""
        ...

    def latest(self) -> tuple[Frame, int] | None:
        """The newest frame and its receipt time [ns, monotonic], None before the first."""
        ...

    @property
    def stats(self) -> SourceStats: ...

    def describe(self) -> str:
        """One line naming the system and where it is, for messages."""
        ...

    def close(self) -> None:
        """Stop handing on frames and release everything (no callback runs after it returns)."""
        ...


@dataclass(frozen=True)
class SourceSpec:
    """How to reach a mocap system, whatever its kind (`mocap.kinds`).

    kind            : a key of mocap.kinds.KINDS ('natnet', 'libmotioncapture')
    server          : the mocap host's IPv4 address
    interface       : this computer's address on the mocap network
    command_port    : NatNet's command port (libmotioncapture's optitrack: port_command)
    data_port       : NatNet's data port (multicast)
    multicast_group : the NatNet group to join, None for unicast
    up_axis         : the streamed up axis, 'y' (Motive's default) or 'z'; poses are turned into the Z-up world
    system          : libmotioncapture's backend (optitrack, vicon, qualisys, vrpn, nokov, mock, …)
    options         : more libmotioncapture settings, passed on as they are (strings)
    """

    kind: str = "natnet"
    server: str = "127.0.0.1"
    interface: str = "127.0.0.1"
    command_port: int = 1510
    data_port: int = 1511
    multicast_group: str | None = None
    up_axis: str = "y"
    system: str = "optitrack"
    options: Mapping[str, str] = field(default_factory=dict)

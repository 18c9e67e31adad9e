"""The mocap systems the fleet reads, by name: `KINDS` maps a `[mocap] kind` to the factory of its `FrameSource`.

`check(spec)` refuses, in one line naming it, a kind this package does not know or a libmotioncapture backend the
installed motioncapture lacks (the lab config calls it at load); `open_source(spec)` makes the source (not yet
connected).
"""

from __future__ import annotations

from collections.abc import Callable

from mocap.errors import MocapInputError
from mocap.frame_source import FrameSource, SourceSpec


def _natnet(spec: SourceSpec) -> FrameSource:
    from mocap.natnet_source import NatNetSource

    return NatNetSource(spec)


def _libmotioncapture(spec: SourceSpec) -> FrameSource:
    from mocap.lmc import LibMotionCaptureSource

    return LibMotionCaptureSource(spec)


def _check_libmotioncapture(spec: SourceSpec) -> None:
    from mocap.lmc import check_system

    check_system(spec.system)


# kind -> (factory, check at load)
KINDS: dict[str, tuple[Callable[[SourceSpec], FrameSource], Callable[[SourceSpec], None]]] = {
    "natnet": (_natnet, lambda spec: None),
    "libmotioncapture": (_libmotioncapture, _check_libmotioncapture),
}


def check(spec: SourceSpec) -> None:
    """MocapInputError naming the problem when `spec` cannot be opened on this installation."""
    if spec.kind not in KINDS:
        raise MocapInputError(f"kind {spec.kind!r} is not one of {', '.join(KINDS)}")
    KINDS[spec.kind][1](spec)


def open_source(spec: SourceSpec) -> FrameSource:
    """The FrameSource of `spec` (connect() it next)."""
    check(spec)
    return KINDS[spec.kind][0](spec)

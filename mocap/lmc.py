"""libmotioncapture (the `motioncapture` package: Vicon, Qualisys, VRPN, NOKOV, OptiTrack, a mock) as a
`FrameSource`, read in a worker process of its own.

Why a process: the package's `connect` holds the GIL while it blocks (its optitrack backend waits for Motive's
answer with no timeout; its vicon backend retries for ever), and `waitForNextFrame` cannot be interrupted — in
the manager's process either would freeze every thread, the failsafes included. The worker (`python -m
mocap.lmc`) gets its `SourceSpec` on stdin (JSON, versioned), connects, and writes one record per frame on stdout
(the codec below); `connect` waits for its "ready" record at most `timeout`, `close` kills it, and the kernel
kills it when the process that started it dies.

What the Python binding gives (motioncapture 1.1, measured): per frame a dict name -> rigid body with position
and rotation, nothing more — no tracked flag (the optitrack backend lists only bodies Motive marked
tracking-valid: an untracked body is absent), no frame number, no timestamp and no latency (the C++ library has
them, the binding does not export them). So a frame here is stamped on its receipt by the worker (its
timestamp is that time in seconds, its latency NaN), numbered by a count (frames lost on the wire are not
counted), and a body's id is the order in which its name was first seen. Poses come in the system's streaming
frame and are turned into the Z-up world by `up_axis`.
"""

from __future__ import annotations

import functools
import importlib.util
import json
import logging
import math
import os
import select
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import IO, Any

from mocap.axes import check_up_axis, stream_to_world
from mocap.errors import MocapInputError
from mocap.frame_source import Body, Frame, FrameCallback, SourceSpec, SourceStats

log = logging.getLogger(__name__)

SPEC_VERSION = 1  # the worker's stdin contract
RECORD_VERSION = 1  # the worker's stdout records
# libmotioncapture's backends by the name `motioncapture.connect` takes -> its C++ class (libmotioncapture's
# motioncapture.cpp); a wheel holds those it was built with, seen by their type names in the extension.
BACKENDS = {
    "mock": "MotionCaptureMock",
    "optitrack": "MotionCaptureOptitrack",
    "optitrack_closed_source": "MotionCaptureOptitrackClosedSource",
    "vicon": "MotionCaptureVicon",
    "qualisys": "MotionCaptureQualisys",
    "vrpn": "MotionCaptureVrpn",
    "nokov": "MotionCaptureNokov",
    "motionanalysis": "MotionCaptureMotionAnalysis",
    "fzmotion": "MotionCaptureFZMotion",
}
_HEADER = struct.Struct("<IBBHq")  # record length (after this field), version, type, body count, worker ns
_BODY = struct.Struct("<7d")  # x y z qx qy qz qw in the streaming frame
_READY, _FRAME, _ERROR = 0, 1, 2
_NAME_MAX = 255


# ------------------------------------------------------------------------------------------ what is installed


@functools.cache
def installed() -> tuple[str, frozenset[str]]:
    """(the motioncapture version, the backends its extension was built with); MocapInputError naming the
    package when it is not installed."""
    spec = importlib.util.find_spec("motioncapture")
    if spec is None or spec.origin is None:
        raise MocapInputError(
            "kind 'libmotioncapture' needs the motioncapture package, which is not installed "
            "(pip install motioncapture)"
        )
    import motioncapture

    binary = Path(spec.origin).read_bytes()
    names = frozenset(
        system for system, cls in BACKENDS.items() if f"libmotioncapture{len(cls)}{cls}E".encode() in binary
    )
    return str(getattr(motioncapture, "__version__", "?")), names


def check_system(system: str) -> str:
    """`system` if the installed motioncapture has that backend, else MocapInputError naming it and the ones it
    has."""
    version, names = installed()
    if system not in names:
        raise MocapInputError(
            f"{system!r} is not a backend of the installed motioncapture {version} (it has: {', '.join(sorted(names))})"
        )
    return system


def connect_config(spec: SourceSpec) -> dict[str, str]:
    """The `motioncapture.connect` settings of a spec: hostname, interface_ip and port_command (the optitrack
    backend's names; the others read hostname) under spec.options."""
    base = {"hostname": spec.server, "interface_ip": spec.interface, "port_command": str(spec.command_port)}
    return {**base, **{str(k): str(v) for k, v in spec.options.items()}}


# ------------------------------------------------------------------------------------------ the record codec


def encode_record(
    kind: int, stamp_ns: int, bodies: Sequence[tuple[str, tuple[float, ...]]] = (), text: str = ""
) -> bytes:
    """One worker record: ready, a frame of (name, 7 pose values) bodies stamped at stamp_ns, or an error text."""
    payload = b""
    if kind == _FRAME:
        for name, pose in bodies:
            raw = name.encode("utf-8")[:_NAME_MAX]
            payload += bytes([len(raw)]) + raw + _BODY.pack(*pose)
    elif kind == _ERROR:
        payload = text.encode("utf-8", "replace")[:4000]
    header = _HEADER.pack(_HEADER.size - 4 + len(payload), RECORD_VERSION, kind, len(bodies), stamp_ns)
    return header + payload


def read_records(stream: IO[bytes]) -> Iterator[tuple[int, int, list[tuple[str, tuple[float, ...]]] | str]]:
    """(type, stamp ns, bodies or error text) for every record on `stream` until it ends; MocapInputError on a
    record that does not parse (a version this reader does not know, a cut or inconsistent one)."""
    while True:
        head = _read_exactly(stream, _HEADER.size)
        if head is None:
            return
        length, version, kind, count, stamp = _HEADER.unpack(head)
        if version != RECORD_VERSION or kind not in (_READY, _FRAME, _ERROR):
            raise MocapInputError(f"libmotioncapture worker: record version {version} type {kind} is not known")
        payload = _read_exactly(stream, length - (_HEADER.size - 4))
        if payload is None:
            raise MocapInputError("libmotioncapture worker: a record cut short")
        if kind == _ERROR:
            yield kind, stamp, payload.decode("utf-8", "replace")
            continue
        bodies, off = [], 0
        for _ in range(count if kind == _FRAME else 0):
            if off >= len(payload) or off + 1 + payload[off] + _BODY.size > len(payload):
                raise MocapInputError("libmotioncapture worker: record.bodies: shorter than its count")
            n = payload[off]
            name = payload[off + 1 : off + 1 + n].decode("utf-8", "replace")
            bodies.append((name, _BODY.unpack_from(payload, off + 1 + n)))
            off += 1 + n + _BODY.size
        if off != len(payload):
            raise MocapInputError("libmotioncapture worker: record: bytes left after its bodies")
        yield kind, stamp, bodies


def _read_exactly(stream: IO[bytes], n: int) -> bytes | None:
    data = b""
    while len(data) < n:
        chunk = stream.read(n - len(data))
        if not chunk:
            return None
        data += chunk
    return data


# ------------------------------------------------------------------------------------------ the source


class LibMotionCaptureSource:
    """A `FrameSource` over libmotioncapture's `spec.system` backend, in a worker process (module docstring)."""

    kind = "libmotioncapture"

    def __init__(self, spec: SourceSpec) -> None:
        check_system(spec.system)
        check_up_axis(spec.up_axis)
        self._spec = spec
        self._proc: subprocess.Popen[bytes] | None = None
        self._records: Iterator[Any] | None = None
        self._thread: threading.Thread | None = None
        self._callback: FrameCallback | None = None
        self._lock = threading.Lock()
        self._ids: dict[str, int] = {}
        self._latest: tuple[Frame, int] | None = None
        self._frames = self._errors = 0
        self._stopping = False

    def describe(self) -> str:
        return f"libmotioncapture {self._spec.system} at {self._spec.server}"

    def connect(self, timeout: float = 2.0) -> None:
        """Start the worker and wait for it to connect; MocapInputError when it does not within `timeout`."""
        spec = {**asdict(self._spec), "options": dict(self._spec.options), "version": SPEC_VERSION}
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "mocap.lmc", str(os.getpid())],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        assert self._proc.stdin is not None and self._proc.stdout is not None
        self._proc.stdin.write(json.dumps(spec).encode() + b"\n")
        self._proc.stdin.close()
        ready, _, _ = select.select([self._proc.stdout], [], [], timeout)
        if not ready:
            self.close()
            raise MocapInputError(f"mocap: {self.describe()} did not answer within {timeout:g} s")
        self._records = read_records(self._proc.stdout)
        first = next(self._records, None)
        if first is None or first[0] != _READY:
            err = first[2] if first is not None and first[0] == _ERROR else self._stderr()
            self.close()
            raise MocapInputError(f"mocap: {self.describe()}: {err or 'the worker ended'}")
        self._thread = threading.Thread(target=self._read, name="libmotioncapture", daemon=True)
        self._thread.start()

    def bodies(self) -> dict[int, str]:
        with self._lock:
            return {i: name for name, i in self._ids.items()}

    def start(self, callback: FrameCallback) -> None:
        self._callback = callback

    def latest(self) -> tuple[Frame, int] | None:
        return self._latest

    @property
    def stats(self) -> SourceStats:
        return SourceStats(self._frames, 0, self._errors)

    def close(self) -> None:
        self._stopping = True
        self._callback = None
        proc = self._proc
        if proc is not None and proc.poll() is None:
            proc.send_signal(signal.SIGKILL)  # blocked in C++ (connect, waitForNextFrame): nothing else stops it
            proc.wait(5.0)
        if self._thread is not None:
            self._thread.join(5.0)
        if proc is not None:
            for pipe in (proc.stdout, proc.stderr):
                if pipe is not None:
                    pipe.close()

    def _stderr(self) -> str:
        if self._proc is None or self._proc.stderr is None:
            return ""
        try:
            self._proc.wait(2.0)
            lines = self._proc.stderr.read().decode("utf-8", "replace").strip().splitlines()
        except (subprocess.TimeoutExpired, OSError, ValueError):
            return ""
        return lines[-1] if lines else ""

    def _read(self) -> None:
        assert self._records is not None
        try:
            for kind, stamp, content in self._records:
                if kind == _ERROR:
                    log.error("mocap: %s: %s", self.describe(), content)
                    continue
                self._on_frame(stamp, content)
        except MocapInputError as exc:
            self._errors += 1
            log.error("mocap: %s", exc)
        if not self._stopping:
            log.error("mocap: %s: the worker ended (%s)", self.describe(), self._stderr() or "no reason given")

    def _on_frame(self, stamp_ns: int, rows: list[tuple[str, tuple[float, ...]]]) -> None:
        bodies: tuple[Body, ...] = ()
        if rows:
            p, q = stream_to_world([r[1][:3] for r in rows], [r[1][3:] for r in rows], self._spec.up_axis)
            finite = [all(math.isfinite(v) for v in r[1]) for r in rows]
            with self._lock:
                ids = [self._ids.setdefault(name, len(self._ids) + 1) for name, _ in rows]
            bodies = tuple(
                Body(i, name, tuple(pi), tuple(qi), ok)
                for i, (name, _), pi, qi, ok in zip(ids, rows, p.tolist(), q.tolist(), finite, strict=True)
            )
        frame = Frame(self._frames, bodies, stamp_ns * 1e-9)
        self._frames += 1
        self._latest = (frame, stamp_ns)
        callback = self._callback
        if callback is not None:
            try:
                callback(frame, stamp_ns)
            except Exception:
                log.exception("libmotioncapture frame callback failed")


# ------------------------------------------------------------------------------------------ the worker


def _worker(parent: int) -> int:
    """Read a SourceSpec from stdin, connect, write records to stdout until killed (or the parent is gone)."""
    _die_with_parent(parent)
    out = sys.stdout.buffer
    try:
        raw = json.loads(sys.stdin.readline())
        if raw.pop("version", None) != SPEC_VERSION:
            raise MocapInputError(f"spec version is not {SPEC_VERSION}")
        spec = SourceSpec(**raw)
        import motioncapture

        mc = motioncapture.connect(spec.system, connect_config(spec))
    except Exception as exc:  # noqa: BLE001 - reported to the parent as one record
        out.write(encode_record(_ERROR, time.monotonic_ns(), text=f"{type(exc).__name__}: {exc}"))
        out.flush()
        return 2
    out.write(encode_record(_READY, time.monotonic_ns()))
    out.flush()
    while True:
        mc.waitForNextFrame()
        stamp = time.monotonic_ns()
        rows = []
        for name, rb in mc.rigidBodies.items():
            r = rb.rotation
            x, y, z = (float(v) for v in rb.position)
            rows.append((str(name), (x, y, z, float(r.x), float(r.y), float(r.z), float(r.w))))
        out.write(encode_record(_FRAME, stamp, rows))
        out.flush()


def _die_with_parent(parent: int) -> None:
    """SIGKILL from the kernel when the parent dies (Linux), and a watch of the parent where that is missing."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:  # it died before the line above
        os._exit(3)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(3)

    threading.Thread(target=watch, daemon=True).start()


if __name__ == "__main__":
    sys.exit(_worker(int(sys.argv[1])))
